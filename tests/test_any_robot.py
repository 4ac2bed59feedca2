"""Any robot through the whole product (issue 19): a newcomer's four-joint log through calibrate, estimate and
live with no code of their own, and a robot added from a URDF + TOML without touching ``src/``."""

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

from llrr.cli import app
from llrr.robot import load_robot
from llrr.simulation.chain_plant import simulate_chain

from test_robot import write_robot

runner = CliRunner()
JOINT_TERMS = {"coulomb_nm": 0.5, "armature": 0.02}


def _newcomers_log(rec, robot, path):
    """The log as the newcomer's exoskeleton writes it: columns named after its joints, motor currents [A], no
    sidecar and no ground truth."""
    d = {"time": rec.time}
    for prefix, x in (("q", rec.q), ("dq", rec.dq), ("current", rec.tau_a / robot.actuation.drive_gain)):
        for j, name in enumerate(robot.joint_names):
            d[f"{prefix}_{name}"] = x[:, j]
    pd.DataFrame(d).to_csv(path, index=False, float_format="%.17g")
    return path


def _estimates(path, n):
    e = pd.read_csv(path)
    return e[[f"tau_int_hat{j}" for j in range(1, n + 1)]].to_numpy(), e["valid"].to_numpy(dtype=bool)


@pytest.mark.slow
def test_a_newcomers_four_joint_log_runs_through_calibrate_estimate_and_live(tmp_path):
    rb = load_robot("exo4")
    cal = simulate_chain({"robot": "exo4", "duration_s": 20.0, "seed": 1, "interaction_nm": 0.0, **JOINT_TERMS})
    ses = simulate_chain({"robot": "exo4", "duration_s": 8.0, "seed": 2, "interaction_nm": [8.0, 6.0, 5.0, 2.0],
                          **JOINT_TERMS})
    cal_log = _newcomers_log(cal, rb, tmp_path / "calibration.csv")
    ses_log = _newcomers_log(ses, rb, tmp_path / "session.csv")

    r = runner.invoke(app, ["calibrate", str(cal_log), "--robot", "exo4", "--out", str(tmp_path / "cal.json")])
    assert r.exit_code == 0, r.output
    r = runner.invoke(app, ["estimate", str(ses_log), "--robot", "exo4", "--calibration", str(tmp_path / "cal.json"),
                            "--method", "KF", "--out", str(tmp_path / "est.csv")])
    assert r.exit_code == 0, r.output
    est, valid = _estimates(tmp_path / "est.csv", 4)
    assert valid.mean() > 0.95
    mae = np.abs(est[valid] - ses.tau_int[valid]).mean(axis=0)
    rms = np.sqrt(np.mean(ses.tau_int ** 2, axis=0))
    # measured (2026-12-18): MAE 0.13 / 0.10 / 0.07 / 0.18 N m against RMS 1.6 / 2.0 / 0.8 / 0.34 N m; the ankle's
    # 0.5 N m Coulomb friction (1.5x its RMS torque) is only known within +-F_c while it sticks
    assert np.all(mae[:3] < 0.15 * rms[:3]), (mae, rms)
    assert mae[3] < 0.7 * rms[3], (mae, rms)

    # live replays the same log through the same estimator: the numbers it shows as valid are llrr estimate's
    log = tmp_path / "live.csv"
    r = runner.invoke(app, ["live", "--robot", "exo4", "--calibration", str(tmp_path / "cal.json"), "--method", "KF",
                            "--replay", str(ses_log), "--speed", "50", "--port", "0", "--log", str(log)])
    assert r.exit_code == 0, r.output
    shown, shown_valid = _estimates(log, 4)
    assert shown.shape == est.shape and shown_valid.mean() > 0.95
    both = shown_valid & valid
    np.testing.assert_array_equal(shown[both], est[both])
    page = pd.read_csv(log, nrows=1)
    assert [c for c in page.columns if c.startswith("tau_int_hat")] == [f"tau_int_hat{j}" for j in range(1, 5)]


def test_the_four_joint_session_is_refused_against_the_paper_robot_and_another_robot(tmp_path):
    rb = load_robot("exo4")
    ses = simulate_chain({"robot": "exo4", "duration_s": 1.0, "seed": 2})
    log = _newcomers_log(ses, rb, tmp_path / "session.csv")
    r = runner.invoke(app, ["estimate", str(log), "--method", "KF", "--out", str(tmp_path / "est.csv")])
    assert r.exit_code == 2 and "q1" in r.output, r.output
    arm = write_robot(tmp_path / "arm")
    r = runner.invoke(app, ["estimate", str(log), "--robot", str(arm), "--method", "KF",
                            "--out", str(tmp_path / "est.csv")])
    assert r.exit_code == 2, r.output
    assert "my_arm" in r.output and "hip_flexion" in r.output, r.output
    assert not (tmp_path / "est.csv").exists()


def test_a_calibration_of_another_robot_is_refused_naming_both(tmp_path):
    cal = simulate_chain({"robot": "exo4", "duration_s": 20.0, "seed": 1, "interaction_nm": 0.0, **JOINT_TERMS})
    rec_path = tmp_path / "cal.csv"
    cal.save(rec_path)
    r = runner.invoke(app, ["calibrate", str(rec_path), "--robot", "exo4", "--out", str(tmp_path / "cal.json")])
    assert r.exit_code == 0, r.output
    arm = write_robot(tmp_path / "arm")
    two = simulate_chain({"robot": str(arm), "duration_s": 1.0, "seed": 3})
    two.save(tmp_path / "arm.csv")
    r = runner.invoke(app, ["estimate", str(tmp_path / "arm.csv"), "--robot", str(arm), "--method", "KF",
                            "--calibration", str(tmp_path / "cal.json"), "--out", str(tmp_path / "est.csv")])
    assert r.exit_code == 2, r.output
    assert "exo4" in r.output and "my_arm" in r.output, r.output


def test_a_robot_from_a_new_urdf_and_toml_simulates_calibrates_and_estimates_without_code(tmp_path):
    arm = write_robot(tmp_path / "arm")
    out = tmp_path / "out"
    r = runner.invoke(app, ["simulate", "--robot", str(arm), "--exercise", "calibration", "--duration", "15",
                            "--seed", "1", "--out", str(out / "cal.csv")])
    assert r.exit_code == 0, r.output
    r = runner.invoke(app, ["simulate", "--robot", str(arm), "--duration", "5", "--seed", "2",
                            "--out", str(out / "ses.csv")])
    assert r.exit_code == 0, r.output
    r = runner.invoke(app, ["calibrate", str(out / "cal.csv"), "--robot", str(arm), "--out", str(out / "cal.json")])
    assert r.exit_code == 0, r.output
    for method in ("GMO", "KF"):
        r = runner.invoke(app, ["estimate", str(out / "ses.csv"), "--robot", str(arm), "--calibration",
                                str(out / "cal.json"), "--method", method, "--out", str(out / f"{method}.csv")])
        assert r.exit_code == 0, r.output
        est, valid = _estimates(out / f"{method}.csv", 2)
        truth = pd.read_csv(out / "ses.csv")[["tau_int1", "tau_int2"]].to_numpy()
        assert valid.mean() > 0.9
        mae = np.abs(est[valid] - truth[valid]).mean(axis=0)
        assert np.all(mae < 0.25 * np.sqrt(np.mean(truth ** 2, axis=0))), (method, mae)


@pytest.mark.slow
def test_the_robot_benchmark_times_the_n_joint_path_and_pinocchio():
    from llrr.benchmark import run_robot_benchmark

    r = run_robot_benchmark(load_robot("exo4"), repeat=1, step_samples=200, calibration_s=10.0)
    assert r["robot"] == "exo4" and r["joints"] == 4
    assert set(r["estimators"]) == {"ID", "NDO", "GMO", "KF", "STO"}  # the methods with an n-joint version
    for v in r["estimators"].values():
        assert v["batch_samples_per_s"] > 0 and v["step_us"] > 0
    assert r["closed_loop_samples_per_s"] > 0 and r["batch_calibration_10s_s"] > 0
    assert r["pinocchio"]["crba_plus_nonlinear_effects_us"] > 0


# ---------------------------------------------------------------- the plausibility check for any robot (review r3)
@pytest.fixture(scope="module")
def exo4_logs(tmp_path_factory):
    """An exo4 calibration (30 s, relaxed subject: shorter ones fit coulomb < 0 and are refused as not physically consistent) and a 12 s session with a patient, as ``llrr simulate`` writes
    them (the session carries the truth tau_int1..4), and the calibration."""
    d = tmp_path_factory.mktemp("exo4_plaus")
    r = runner.invoke(app, ["simulate", "--robot", "exo4", "--exercise", "calibration", "--duration", "30", "--seed",
                            "1", "--out", str(d / "cal_log.csv")])
    assert r.exit_code == 0, r.output
    r = runner.invoke(app, ["calibrate", str(d / "cal_log.csv"), "--robot", "exo4", "--out", str(d / "cal.json")])
    assert r.exit_code == 0, r.output
    r = runner.invoke(app, ["simulate", "--robot", "exo4", "--duration", "12", "--seed", "2", "--out",
                            str(d / "S.csv")])
    assert r.exit_code == 0, r.output
    return d


def _variant(d, name, edit):
    """A copy of the session (and its sidecar) with ``edit(frame)`` applied."""
    import shutil

    f = pd.read_csv(d / "S.csv")
    edit(f)
    f.to_csv(d / name, index=False, float_format="%.17g")
    shutil.copy(d / "S.csv.json", d / f"{name}.json")
    return d / name


def _estimate(d, log, *extra):
    return runner.invoke(app, ["estimate", str(log), "--robot", "exo4", "--calibration", str(d / "cal.json"),
                               "--method", "KF", "--out", str(d / "est.csv"), *extra])


def _flip2(f):
    f["tau_a2"] = -f["tau_a2"]


def _dq105(f):
    for j in range(1, 5):
        f[f"dq{j}"] *= 1.05


def _swap13(f):
    for c in ("q", "dq", "tau_a"):
        f[[f"{c}1", f"{c}3"]] = f[[f"{c}3", f"{c}1"]].to_numpy()


def test_a_flipped_torque_sign_of_any_robot_is_refused_naming_the_joint(exo4_logs):
    # the review (r3): tau_a2 sign flipped gave the KF a hip_abduction MAE of 31.7 N m, 100 % valid, exit 0
    r = _estimate(exo4_logs, _variant(exo4_logs, "v_flip2.csv", _flip2))
    assert r.exit_code == 2, r.output
    assert "hip_abduction" in r.output and "'tau_a2'" in r.output and "sign flipped" in r.output, r.output


def test_a_velocity_scale_error_of_any_robot_is_refused(exo4_logs):
    # the review (r3): dq x1.05 gave 8.6x the error, shown valid
    r = _estimate(exo4_logs, _variant(exo4_logs, "v_dq105.csv", _dq105))
    assert r.exit_code == 2, r.output
    assert "scale error of the velocity" in r.output and "'dq" in r.output, r.output


def test_angles_deg_on_a_radians_log_of_any_robot_is_refused(exo4_logs):
    # the review (r3): --angles deg on the radians session gave 39.4 N m, shown valid
    r = _estimate(exo4_logs, exo4_logs / "S.csv", "--angles", "deg")
    assert r.exit_code == 2, r.output
    assert "drop --angles deg" in r.output and "knee" in r.output, r.output


def test_a_flipped_torque_sign_is_refused_by_calibrate_and_live_for_any_robot(exo4_logs):
    d = exo4_logs
    cal = pd.read_csv(d / "cal_log.csv")
    cal["tau_a2"] = -cal["tau_a2"]
    cal.to_csv(d / "cal_flip2.csv", index=False, float_format="%.17g")
    import shutil

    shutil.copy(d / "cal_log.csv.json", d / "cal_flip2.csv.json")
    r = runner.invoke(app, ["calibrate", str(d / "cal_flip2.csv"), "--robot", "exo4", "--out",
                            str(d / "cal_flip2.json")])
    assert r.exit_code == 2 and "hip_abduction" in r.output and "sign flipped" in r.output, r.output
    # llrr live --replay refuses it before the session opens
    log = _variant(d, "v_flip2_live.csv", _flip2)
    r = runner.invoke(app, ["live", "--robot", "exo4", "--calibration", str(d / "cal.json"), "--method", "KF",
                            "--replay", str(log), "--speed", "50", "--port", "0", "--log", str(d / "live.csv")])
    assert r.exit_code == 2 and "hip_abduction" in r.output and "sign flipped" in r.output, r.output


def test_the_live_stream_of_any_robot_turns_invalid_on_a_flipped_torque_sign(exo4_logs):
    # the live stream (UDP or replay): OnlineEstimator runs the same check on a ChainModel
    from llrr.chain_model import ChainModel
    from llrr.estimators.results import ChainCalibrationResult
    from llrr.io import load_recording
    from llrr.online import OnlineEstimator

    rb = load_robot("exo4")
    cal = ChainCalibrationResult.load(exo4_logs / "cal.json", rb)
    model = cal.model if isinstance(cal.model, ChainModel) else ChainModel.from_dict(cal.model, rb)
    results = {}
    for name, edit in (("honest", None), ("flip2", _flip2)):
        log = exo4_logs / "S.csv" if edit is None else _variant(exo4_logs, f"v_{name}_stream.csv", edit)
        rec = load_recording(log, rb)
        oe = OnlineEstimator(model, "KF", rec.sample_period)
        valid = np.zeros(rec.time.size, dtype=bool)
        for k in range(rec.time.size):
            oe.step(rec.q[k], rec.dq[k], rec.tau_a[k], float(rec.time[k]))
            valid[k] = oe.valid
        results[name] = (valid, oe.reason)
    valid, reason = results["flip2"]
    assert "hip_abduction" in reason and "wrong sign" in reason, reason
    assert not valid[rec.time > rec.time[0] + 6.0].any()  # caught within seconds, and it stays invalid
    valid, reason = results["honest"]
    assert valid[rec.time > rec.time[0] + 1.0].mean() > 0.99, reason


def test_honest_sessions_and_calibration_of_any_robot_are_not_refused(exo4_logs):
    # no false refusal: three seeds of an honest session (the fixture's calibration passed the check already)
    for seed in (3, 4, 5):
        log = exo4_logs / f"S{seed}.csv"
        r = runner.invoke(app, ["simulate", "--robot", "exo4", "--duration", "10", "--seed", str(seed), "--out",
                                str(log)])
        assert r.exit_code == 0, r.output
        r = _estimate(exo4_logs, log)
        assert r.exit_code == 0, (seed, r.output)
        from llrr.io import load_recording
        from llrr.estimators.plausibility import check_recording
        from llrr.chain_model import ChainModel

        rb = load_robot("exo4")
        v = check_recording(load_recording(log, rb), ChainModel.from_robot(rb), raise_error=False)
        assert v.code == 0, (seed, v.message)


def test_swapped_joint_columns_of_any_robot_are_refused(exo4_logs):
    # the review (r3): hip_flexion <-> knee columns swapped gave 48.7 / 44.1 N m, shown valid
    r = _estimate(exo4_logs, _variant(exo4_logs, "v_swap13.csv", _swap13))
    assert r.exit_code == 2, r.output
    assert "hip_flexion and knee" in r.output and "only exchanged" in r.output, r.output
