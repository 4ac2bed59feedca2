"""Issue 20, items 3 and 5: several logs stacked into one n-joint calibration (``ChainCalibrator.run_many``), the
load-dependent Coulomb friction (``llrr.load_friction``, off by default), and the held-out validation on the UR10e's
real logs (``benchmarks/real_robot.py``; ../shared/datasets/ur10e, skipped without it): only the targets the
benchmark meets are asserted (docs/validation-real.md names the others, not met)."""

import sys
from pathlib import Path

import numpy as np
import pytest

from chain_data import synthetic_log, true_model
from llrr.chain_model import GROUPS, ChainModel
from llrr.estimators.chain_calibration import ChainCalibrator
from llrr.estimators.results import ChainCalibrationResult
from llrr.model import ModelError
from llrr.robot import load_robot

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))

import real_robot  # noqa: E402

DATA = real_robot.DEFAULT_DATA
needs_data = pytest.mark.skipif(not (DATA / "urdf" / "ur10e.urdf").is_file(),
                                reason=f"the UR10e logs are not at {DATA} (../shared/datasets/ur10e, README there)")


@pytest.fixture(scope="module")
def exo4():
    return load_robot("exo4")


def _scaled_error(res, cal, true):
    idx = [res.index(x) for x in res.fitted]
    th = true.theta
    truth = th + cal.fold @ (th[cal.dependent] - cal.nominal.theta[cal.dependent])
    scale = np.maximum(np.abs(truth[idx]), 1e-3 * np.abs(truth).max())
    return np.abs(res.model.theta[idx] - truth[idx]) / scale


def test_two_logs_stacked_recover_the_truth_with_the_rows_of_both(exo4):
    true = true_model(exo4, np.random.default_rng(4))
    a = synthetic_log(exo4, true, seed=5, snr_db=None, duration=15.0)
    b = synthetic_log(exo4, true, seed=6, snr_db=None, duration=15.0)
    cal = ChainCalibrator(ChainModel.from_robot(exo4), 1e-3, torque_timing="sample")
    res = cal.run_many([a, b], model_true=true)
    np.testing.assert_array_less(_scaled_error(res, cal, true), 1e-3)
    assert res.metadata["diagnostics"]["recordings"] == 2
    one = [cal.run(r).metadata["diagnostics"]["rows_per_joint"] for r in (a, b)]
    assert res.metadata["diagnostics"]["rows_per_joint"] == [x + y for x, y in zip(*one)]


def test_the_load_dependent_coulomb_term_is_off_by_default_and_leaves_the_layout_unchanged(exo4):
    m = ChainModel.from_robot(exo4)
    assert m.load_coulomb is None and m.groups == GROUPS and m.n_theta == m.backend.n_base + 4 * m.n
    assert "load_coulomb" not in m.to_dict() and not any(n.startswith("load_coulomb") for n in m.theta_names)
    on = m.replace(load_coulomb=np.zeros(m.n))
    assert on.n_theta == m.n_theta + m.n and on.theta_names[-m.n:] == tuple(f"load_coulomb[{j}]" for j in m.joint_names)
    assert ChainCalibrator(m, 1e-3).nominal.load_coulomb is None


def test_the_load_dependent_coulomb_term_in_the_model(exo4):
    m = ChainModel.from_robot(exo4)
    mu = np.array([0.05, 0.07, 0.0, 0.03])
    on = m.replace(load_coulomb=mu)
    rng = np.random.default_rng(0)
    q, dq, ddq = (rng.uniform(-1, 1, (20, m.n)) for _ in range(3))
    tau_rb = np.einsum("knb,b->kn", m.backend.regressor(q, dq, ddq), m.beta)
    np.testing.assert_allclose(on.torque(q, dq, ddq) - m.torque(q, dq, ddq),
                               mu * np.abs(tau_rb) * np.tanh(dq / m.coulomb_velocity), rtol=1e-10, atol=1e-10)
    np.testing.assert_allclose(np.einsum("knp,p->kn", on.regressor(q, dq, ddq), on.theta), on.torque(q, dq, ddq),
                               rtol=1e-9, atol=1e-9)
    back = ChainModel.from_dict(on.to_dict(), exo4)
    np.testing.assert_array_equal(back.load_coulomb, mu)
    with pytest.raises(ModelError, match="load-dependent Coulomb friction"):
        on.kernel_arrays()  # the compiled plants and observers do not have it: refused, never silently dropped
    with pytest.raises(ValueError, match="load_coulomb_joints: 'kne' is not a joint of robot"):
        ChainCalibrator(m, 1e-3, load_coulomb_joints=["kne"])


def test_the_load_dependent_coulomb_friction_is_identified_where_it_is(exo4, tmp_path):
    """A true model whose Coulomb friction grows with the transmitted torque (5 / 7 % at two joints): fitted with
    the term at every joint, its levels come back and the residual falls to a fraction of the fit without it."""
    mu = np.array([0.05, 0.07, 0.0, 0.0])
    true = true_model(exo4, np.random.default_rng(4), load_coulomb=mu)
    rec = synthetic_log(exo4, true, seed=5, snr_db=None, duration=30.0)
    nominal = ChainModel.from_robot(exo4)
    res0 = ChainCalibrator(nominal, 1e-3, torque_timing="sample").run(rec)
    cal = ChainCalibrator(nominal, 1e-3, torque_timing="sample", load_coulomb_joints=exo4.joint_names)
    res = cal.run(rec, model_true=true)
    np.testing.assert_allclose(res.model.load_coulomb, mu, atol=5e-3)
    assert np.all(res.residual_rms[:2] < 0.3 * res0.residual_rms[:2]), (res.residual_rms, res0.residual_rms)
    assert res.settings["load_coulomb_joints"] == list(exo4.joint_names)
    res.save(tmp_path / "cal.json")  # the calibration file keeps the term
    np.testing.assert_array_equal(ChainCalibrationResult.load(tmp_path / "cal.json", exo4).model.load_coulomb,
                                  res.model.load_coulomb)
    # held-out prediction on another log of the same robot: better with the term at the joints that have it
    other = synthetic_log(exo4, true, seed=7, snr_db=None, duration=30.0)
    cal0 = ChainCalibrator(nominal, 1e-3, torque_timing="sample")
    p0, y0, _ = cal0.predict(other, res0.model)
    p1, y1, _ = cal.predict(other, res.model)
    e0, e1 = np.sqrt(np.mean((p0 - y0) ** 2, axis=0)), np.sqrt(np.mean((p1 - y1) ** 2, axis=0))
    assert np.all(e1[:2] < 0.3 * e0[:2]), (e1, e0)


@needs_data
@pytest.mark.slow
def test_held_out_prediction_on_the_ur10e_meets_the_targets_it_meets():
    """Issue 20's held-out targets (benchmarks/real_robot.py): met at joints 5 and 6 (<= 1.2 N m RMS) on every
    held-out run; joint 1 (<= 10 %) on every held-out run but the point-to-point one, where the robot rests a third of
    the time (stiction, not in the model).  Not met, so not asserted (docs/validation-real.md): joints 1-4 on the
    point-to-point run, joint 2 (<= 4 %) on the 50 s excitation run, joints 3 (<= 4 %) and 4 (<= 10 %) on the 7-harmonic
    run.  The load-dependent Coulomb term is chosen by held-out error within the fit set and lowers the held-out error
    at joints 2 and 3 on every held-out run that scores them."""
    out = real_robot.run(DATA)["summary"]
    assert not set(out["fit_runs"]) & set(out["held_out_runs"])
    assert out["load_coulomb_joints"] == [2, 3]
    final, base = out["scores"]["final"], out["scores"]["base"]
    jointwise = {f"ur-20_01_22-joint_{j + 1}": j for j in range(6)}
    ptp = "ur-20_01_17-ptp_10_points"
    for run, s in final.items():
        for j in ([jointwise[run]] if run in jointwise else range(6)):
            if j in (4, 5):
                assert s["nm"][j] <= 1.2, (run, j + 1, s["nm"][j])
            if j == 0 and run != ptp:
                assert s["rel"][j] <= 0.10, (run, j + 1, s["rel"][j])
            if j in (1, 2):
                assert s["rel"][j] < base[run]["rel"][j], (run, j + 1, s["rel"][j], base[run]["rel"][j])
    worst = {r["joint"]: r["met"] for r in out["worst"]["+ load-dependent Coulomb"]}
    assert worst[5] and worst[6]
