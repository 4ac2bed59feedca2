"""The real-robot model end to end: friction, stiction, rotor inertia on the compiled and the MuJoCo plant,
calibrated through the CLI, with loud failures and no non-finite estimate ever marked valid."""

import json

import numpy as np
import pandas as pd
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from typer.testing import CliRunner

from csv_helpers import write_csv

import llrr
from llrr.cli import app
from llrr.estimators import CalibrationResult, make_estimator
from llrr.estimators.batch_calibration import BatchCalibrator
from llrr.evaluation.metrics import compute_metrics, model_torque_bias
from llrr.online import OnlineEstimator
from llrr.simulation import load_scenario, simulate

runner = CliRunner()
SAT = np.array([768.458, 371.377, 102.689])
FRICTION_2PCT = (15.0, 7.0, 2.0)
ARMATURE = (0.5, 0.3, 0.1)


def _plant(name, engine="compiled", **plant):
    return load_scenario(name).with_overrides(plant={"engine": engine, **plant})


@pytest.fixture(scope="module")
def friction_logs(tmp_path_factory):
    d = tmp_path_factory.mktemp("friction")
    cal = simulate(_plant("calibration", coulomb_nm=FRICTION_2PCT))
    sq = simulate(_plant("squat", coulomb_nm=FRICTION_2PCT).with_overrides(duration=20.0))
    return d, cal.save(d / "cal.csv"), sq.save(d / "squat.csv"), cal


def test_friction_log_without_friction_identification_is_refused_naming_the_joint(friction_logs):
    d, cal, _, _ = friction_logs
    out = d / "nofric.json"
    r = runner.invoke(app, ["calibrate", str(cal), "--no-friction", "--out", str(out)])
    assert r.exit_code == 2, r.output
    text = " ".join(r.output.split())
    assert "cal.csv: joint hip: residual" in text and "sensor noise explains" in text, text
    assert not out.exists()


def test_friction_log_calibrates_and_estimates_through_the_cli(friction_logs):
    d, cal, sq, _ = friction_logs
    out = d / "fric.json"
    r = runner.invoke(app, ["calibrate", str(cal), "--out", str(out)])
    assert r.exit_code == 0, r.output
    model = json.loads(out.read_text())["model"]
    np.testing.assert_allclose(model["coulomb"], FRICTION_2PCT, rtol=0.1)
    est = d / "est.csv"
    r = runner.invoke(app, ["estimate", str(sq), "--calibration", str(out), "--out", str(est)])
    assert r.exit_code == 0, r.output
    df = pd.read_csv(est)
    assert df.valid[df.time >= 0.25].all() and not df.valid[df.time < 0.25].any()  # after the warm-up
    assert np.isfinite(df[["tau_int_hat1", "tau_int_hat2", "tau_int_hat3"]].to_numpy()).all()


def test_saturated_calibration_log_is_refused(friction_logs):
    d, cal, _, _ = friction_logs
    df = pd.read_csv(cal)
    lim = 0.8 * df.tau_a1.abs().max()
    df["tau_a1"] = df.tau_a1.clip(-lim, lim)  # what a robot at its actuator limit logs
    p = d / "clipped.csv"
    write_csv(df, p)
    (d / "clipped.csv.json").write_text((d / "cal.csv.json").read_text())
    r = runner.invoke(app, ["calibrate", str(p), "--out", str(d / "clipped.json")])
    assert r.exit_code == 2, r.output
    text = " ".join(r.output.split())
    assert "clipped.csv: joint hip" in text and "clipped" in text and "saturated actuator" in text, text
    assert not (d / "clipped.json").exists()


def test_hand_edited_negative_inertia_is_refused_when_estimating(friction_logs):
    d, cal, sq, _ = friction_logs
    good = d / "good.json"
    assert runner.invoke(app, ["calibrate", str(cal), "--out", str(good)]).exit_code == 0
    doc = json.loads(good.read_text())
    doc["chi_hat"][5] = -0.3
    doc["model"]["chi"][5] = -0.3
    bad = d / "bad.json"
    bad.write_text(json.dumps(doc))
    out = d / "never.csv"
    r = runner.invoke(app, ["estimate", str(sq), "--calibration", str(bad), "--out", str(out)])
    assert r.exit_code == 2, r.output
    assert "chi6" in r.output and "bad.json" in " ".join(r.output.split()), r.output
    assert not out.exists()
    with pytest.raises(llrr.estimators.CalibrationFileError, match="chi6"):
        OnlineEstimator.from_calibration(bad)


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(scale=st.lists(st.floats(-3.0, 3.0), min_size=9, max_size=9), coulomb=st.floats(0.0, 50.0))
def test_no_non_finite_estimate_is_ever_marked_valid(friction_logs, scale, coulomb):
    """Random (also impossible) models, built in memory past every file check: the estimate is finite or invalid."""
    _, _, _, cal_rec = friction_logs
    rec = cal_rec.slice(0, 2000)
    nominal = llrr.RobotModel.from_parameters(llrr.Parameters.table2())
    model = nominal.replace(chi=nominal.chi * np.asarray(scale), coulomb=(coulomb,) * 3)
    bound = 1.5 * model.saturation
    for m in ("ID", "NDO", "IID", "INDO"):
        res = make_estimator(m, model, calibration_duration=0.5).run(rec) if m in ("IID", "INDO") else \
            make_estimator(m, model).run(rec)
        shown = res.tau_int_hat[res.valid]
        assert np.isfinite(shown).all() and (np.abs(shown) <= bound).all()
        o = OnlineEstimator(model, method=m)
        for k in range(0, 300):
            est, valid = o.step(rec.q[k], rec.dq[k], rec.tau_a[k], rec.time[k])
            assert not valid or np.isfinite(est).all()


@pytest.mark.slow
def test_simulate_on_the_mujoco_plant_from_the_cli(tmp_path):
    pytest.importorskip("mujoco")
    out = tmp_path / "press.csv"
    r = runner.invoke(app, ["simulate", "--exercise", "leg-press", "--plant", "mujoco", "--out", str(out)])
    assert r.exit_code == 0, r.output
    meta = json.loads((tmp_path / "press.csv.json").read_text())
    assert meta["scenario"]["plant"]["engine"] == "mujoco"
    compiled = simulate(load_scenario("leg_press"))
    np.testing.assert_allclose(pd.read_csv(out)[["q1", "q2", "q3"]].to_numpy(), compiled.q, atol=1e-9)


def _validation(engine, **plant):
    """Batch calibration on that plant, then INDO in the squat: (torque bias hip/knee, INDO MAE)."""
    cal_rec = simulate(_plant("calibration", engine, **plant))
    sq_sc = _plant("squat", engine, **plant)
    sq = simulate(sq_sc)
    b = sq_sc.build()
    nominal = llrr.RobotModel.from_parameters(b.nominal_params)
    cal = BatchCalibrator(nominal, 1e-3).run(cal_rec)
    ind = make_estimator("INDO", nominal)
    est = ind.run(sq, calibration=cal)
    bias = model_torque_bias(ind.calibrated_model(cal), b.true_model, sq.q_true, sq.dq_true, sq.ddq_true)
    return bias, np.array(compute_metrics(est.tau_int_hat, sq.tau_int, est.valid).MAE)


@pytest.mark.slow
@pytest.mark.parametrize("engine", ["compiled", "mujoco"])
def test_friction_and_armature_plant_calibrated_model_bias_and_indo_error(engine):
    if engine == "mujoco":
        pytest.importorskip("mujoco")
    _, mae0 = _validation(engine)
    bias, mae = _validation(engine, coulomb_nm=FRICTION_2PCT, armature=ARMATURE)
    assert bias[:2].max() <= 0.3, bias
    ratio = mae / mae0
    assert ratio[:2].max() <= 1.3, (mae, mae0)


def test_step_and_run_agree_exactly_with_the_friction_stages(friction_logs):
    """The Coulomb-sign filter and the stiction hold live in the kernel state: streaming == batch, bit for bit."""
    _, _, _, cal_rec = friction_logs
    rec = cal_rec.slice(0, 5000)
    model = llrr.RobotModel.from_parameters(llrr.Parameters.table2(), coulomb=FRICTION_2PCT)
    for m in ("NDO", "ID"):
        batch = make_estimator(m, model).run(rec)
        e = make_estimator(m, model)
        stream = np.array([e.step(rec.q[k], rec.dq[k], rec.tau_a[k]).copy() for k in range(rec.n_samples)])
        np.testing.assert_array_equal(stream, batch.tau_int_hat)
        o = OnlineEstimator(model, method=m)
        online = np.array([o.step(rec.q[k], rec.dq[k], rec.tau_a[k], rec.time[k])[0].copy()
                           for k in range(rec.n_samples)])
        np.testing.assert_array_equal(online, batch.tau_int_hat)


def test_batch_and_streaming_mark_the_same_warm_up_invalid(friction_logs):
    _, _, _, cal_rec = friction_logs
    from llrr.estimators.estimators import WARMUP_S

    rec = cal_rec.slice(0, 600)
    model = llrr.RobotModel.from_parameters(llrr.Parameters.table2())
    batch = make_estimator("NDO", model).run(rec)
    o = OnlineEstimator(model, method="NDO")
    valid = np.array([o.step(rec.q[k], rec.dq[k], rec.tau_a[k], rec.time[k])[1] for k in range(rec.n_samples)])
    np.testing.assert_array_equal(valid, batch.valid)
    n = int(round(WARMUP_S / 1e-3))
    assert not valid[:n].any() and valid[n:].all()


def test_an_observer_started_mid_motion_is_converged_when_its_estimate_becomes_valid():
    """A log that starts while the robot moves (the observer's start-up transient is the largest): the first
    valid estimate is within 1 N m of the truth, and so is every later one of a clean, relaxed log."""
    rec = simulate(load_scenario("calibration").with_overrides(snr_db=None, uncertainty=0.0, duration=12.0))
    late = rec.slice(5000)  # 5 s in: eq. 28 moving fast
    model = llrr.RobotModel.from_parameters(llrr.Parameters.table2())
    for m in ("NDO", "INDO"):
        e = make_estimator(m, model)
        est = e.run(late) if m == "NDO" else e.run(late, calibration=e.calibrator.run(rec))
        err = np.abs(est.tau_int_hat - late.tau_int)[est.valid]
        assert est.valid.sum() > 0.9 * late.n_samples and err.max() < 1.0, (m, err.max())
    o = OnlineEstimator(model, method="NDO")
    errs = [np.abs(e - late.tau_int[k]).max() for k in range(2000)
            for e, v in [o.step(late.q[k], late.dq[k], late.tau_a[k], late.time[k])] if v]
    assert errs and max(errs) < 1.0
