import numpy as np
import pytest

import llrr
from llrr.estimators import (
    CalibrationFileError, CalibrationResult, DisturbanceObserver, InverseDynamicsEstimator,
    OnlineCalibrator, make_estimator,
)
from llrr.simulation import Scenario, load_scenario, simulate

P = llrr.Parameters.table2()
CHI = llrr.base_parameters(P)
CHI0 = llrr.base_parameters(P.with_bsip_uncertainty(0.2))
FV = P.viscous_friction
MODEL = llrr.RobotModel.from_parameters(P)
MODEL0 = llrr.RobotModel.from_parameters(P.with_bsip_uncertainty(0.2))
CHI_31 = np.array([10.0395, 148.2095, 3.8878, 3.177, 74.6555, 0.5428, 0.7223, 0.7091, 16.2991])
CHI_29 = np.array([10.0418, 148.1905, 3.8831, 3.2052, 74.6331, 0.5343, 0.7208, 0.6976, 16.2432])


@pytest.fixture(scope="module")
def cal_clean():
    return simulate(load_scenario("calibration").with_overrides(snr_db=None))


@pytest.fixture(scope="module")
def cal_noisy():
    return simulate(load_scenario("calibration"))


@pytest.fixture(scope="module")
def press_noisy():
    return simulate(load_scenario("leg_press"))


@pytest.fixture(scope="module")
def press_clean():
    return simulate(load_scenario("leg_press").with_overrides(snr_db=None))


def test_calibration_paper_settings_noise_free_within_2pct_in_25s(cal_clean):
    res = OnlineCalibrator(MODEL0, alpha=1.0, K0=0.0212).run(cal_clean)
    # every one of the nine parameters within 2 % of the true chi, and it stays there, before 25 s
    assert np.all(np.isfinite(res.convergence_time_s))
    assert res.convergence_time_s.max() < 25.0
    assert np.abs(res.relative_error).max() < 0.02
    i25 = np.searchsorted(res.time_history, 25.0)
    assert np.abs(res.chi_history[i25:] / CHI - 1).max() < 0.02
    # the starting point really was eq. 30 (28-44 % off)
    assert np.abs(res.initial_relative_error).min() > 0.27


def test_calibration_under_40db_reports_per_parameter_errors_like_eq31(cal_noisy):
    res = OnlineCalibrator(MODEL0).run(cal_noisy)
    err = res.relative_error
    np.testing.assert_allclose(err, res.chi_hat / CHI - 1, rtol=0, atol=1e-14)  # relative to the true plant's chi
    paper_err = CHI_31 / CHI_29 - 1  # eq. 31 vs eq. 29: at most 1.7 %
    # ours: the gravity and proximal parameters as good as the paper's worst, the ankle ones within 10 %
    assert np.abs(err[[0, 1, 2, 3, 4, 8]]).max() < np.abs(paper_err).max()
    assert np.abs(err).max() < 0.10
    # and a large improvement on the +20 % BSIP start
    assert np.abs(err).mean() < 0.1 * np.abs(res.initial_relative_error).mean()


def test_raw_differentiation_under_noise_collapses(cal_noisy):
    # errata E12b: without the regression filter the differentiated noise biases chi towards 0
    res = OnlineCalibrator(MODEL0, filter_hz=None, pairing="backward").run(cal_noisy)
    assert res.relative_error[0] < -0.5


@pytest.mark.slow
def test_calibration_stays_bounded_when_the_robot_stands_still(cal_clean):
    still = Scenario.from_dict({
        "name": "still", "duration_s": 60.0, "trajectory": {"kind": "sum_of_sines", "offset_deg": [0, -90, 90],
        "amplitude_deg": [[0], [0], [0]], "frequency": [[0.1], [0.1], [0.1]]}, "rom": {"enforce": False},
        "sensors": {"snr_db": 40.0},
    })
    rec = simulate(still)
    cal = OnlineCalibrator(MODEL0, k_max=1e3)
    for k in range(cal_clean.n_samples):
        cal.step(cal_clean.q[k], cal_clean.dq[k], cal_clean.tau_a[k])
    chi_after_excitation = cal.chi_hat.copy()
    cal.mark_discontinuity()  # a new log starts
    kmax_seen = 0.0
    for k in range(rec.n_samples):
        cal.step(rec.q[k], rec.dq[k], rec.tau_a[k])
        if k % 5000 == 0:
            ev = np.linalg.eigvalsh(cal.K)
            assert ev.min() > 0  # symmetric positive definite
            kmax_seen = max(kmax_seen, ev.max())
    assert kmax_seen <= 1e3 * (1 + 1e-9)  # bounded by k_max, no wind-up
    assert np.all(np.isfinite(cal.chi_hat))
    # standing still at q = (0, -90, 90) deg only chi2 and chi9 are excited (c1 = c123 = 1, c12 = 0):
    # they stay put, and nothing drifts away
    assert np.abs(cal.chi_hat / chi_after_excitation - 1)[[1, 8]].max() < 0.01
    assert np.abs(cal.chi_hat - chi_after_excitation).max() < 0.5 * np.abs(chi_after_excitation).max()


@pytest.mark.parametrize("method", ["ID", "NDO"])
def test_true_model_no_noise_zero_steady_state_error(method, press_clean):
    est = make_estimator(method, MODEL)
    res = est.run(press_clean)
    t = press_clean.time
    # steady part of the step (5-20 s), after the transient
    win = (t > 6.0) & (t < 19.9)
    err = res.tau_int_hat[win] - press_clean.tau_int[win]
    assert np.abs(err.mean(axis=0)).max() < 0.05
    off = (t > 21.0)
    assert np.abs(res.tau_int_hat[off]).mean() < 0.05


@pytest.mark.parametrize("method", ["IID", "INDO"])
def test_two_phase_no_noise_zero_steady_state_error(method, cal_clean, press_clean):
    res = make_estimator(method, MODEL0).run(press_clean, calibration=cal_clean)
    t = press_clean.time
    win = (t > 6.0) & (t < 19.9)
    err = res.tau_int_hat[win] - press_clean.tau_int[win]
    assert np.abs(err.mean(axis=0)).max() < 0.1


def _held_still(y, d, q, n):
    """NDO on a robot held still at q while the subject pushes with d (tau_a = G - d)."""
    G = llrr.gravity(CHI, q)
    obs = DisturbanceObserver(MODEL, Y=y, sample_period=1e-3)
    return np.array([obs.step(q, np.zeros(3), G - d).copy() for _ in range(n)])


def test_ndo_step_response_matches_closed_form():
    # held still: M constant, d_hat_k = d - (I + Ts Y M^-1)^-(k+1) d  (backward Euler of d' = L (d - d_hat))
    q = np.array([0.2, -0.5, 1.6])
    M = llrr.inertia_matrix(CHI, q)
    y, n = 20.0, 3000
    d = np.array([9.8, 9.8, 0.0])
    hist = _held_still(y, d, q, n)
    A = np.linalg.inv(np.eye(3) + 1e-3 * y * np.linalg.inv(M))
    e = d.copy()
    closed = np.empty((n, 3))
    for k in range(n):
        e = A @ e
        closed[k] = d - e
    np.testing.assert_allclose(hist, closed, atol=1e-9)


def test_ndo_time_constant_matches_gain():
    # a disturbance along an eigenvector of L = Y M^-1 responds with a single time constant 1/lambda
    q = np.array([0.0, -0.3, 1.5])
    M = llrr.inertia_matrix(CHI, q)
    y = 50.0
    lam, V = np.linalg.eig(y * np.linalg.inv(M))
    for i in range(3):
        d = 10.0 * V[:, i].real / np.abs(V[:, i].real).max()
        tau = 1.0 / lam[i].real
        n = int(8 * tau / 1e-3) + 10
        hist = _held_still(y, d, q, n)
        j = int(np.argmax(np.abs(d)))
        frac = hist[:, j] / d[j]
        t63 = (np.argmax(frac >= 1 - np.exp(-1)) + 1) * 1e-3
        assert abs(t63 - tau) <= 0.02 * tau + 2e-3, (i, t63, tau)
        np.testing.assert_allclose(hist[-1], d, atol=1e-3 * 10)


def test_uncertainty_bias_of_id_ndo_removed_by_iid_indo(cal_noisy, press_noisy):
    r = press_noisy
    mae = {}
    for m in ("ID", "NDO", "IID", "INDO"):
        est = make_estimator(m, MODEL0)
        res = est.run(r, calibration=cal_noisy) if m in ("IID", "INDO") else est.run(r)
        mae[m] = np.abs(res.tau_int_hat - r.tau_int).mean(axis=0)
    # ID and NDO show the large bias of the paper (tens of N m at the hip), INDO removes it
    assert mae["ID"][0] > 20 and mae["NDO"][0] > 10
    assert np.all(mae["INDO"][:2] < 0.15 * mae["NDO"][:2])
    assert np.all(mae["IID"][:2] < mae["ID"][:2])
    assert mae["INDO"][:2].max() < 1.5


def test_bias_removal_without_noise(cal_clean, press_clean):
    r = press_clean
    nd = make_estimator("NDO", MODEL0).run(r)
    ind = make_estimator("INDO", MODEL0).run(r, calibration=cal_clean)
    idd = make_estimator("ID", MODEL0).run(r)
    iid = make_estimator("IID", MODEL0).run(r, calibration=cal_clean)
    e = lambda res: np.abs(res.tau_int_hat - r.tau_int).mean(axis=0)
    assert np.all(e(ind) < 0.05 * e(nd))
    assert np.all(e(iid)[:2] < 0.05 * e(idd)[:2])


@pytest.mark.parametrize("method", ["ID", "NDO"])
def test_streaming_equals_batch(method, press_noisy):
    r = press_noisy.slice(0, 6000)
    est = make_estimator(method, MODEL0, accel_cutoff_hz=20.0 if method == "ID" else None)
    batch = est.run(r)
    stream = np.array([est.step(r.q[k], r.dq[k], r.tau_a[k]).copy() for k in range(r.n_samples)])
    np.testing.assert_array_equal(stream, batch.tau_int_hat)


@pytest.mark.parametrize("method", ["IID", "INDO"])
def test_streaming_equals_batch_two_phase(method, cal_noisy, press_noisy):
    cal_rec = cal_noisy
    r = press_noisy.slice(0, 4000)
    est = make_estimator(method, MODEL0, calibration_duration=cal_rec.n_samples * 1e-3)
    batch = est.run(r, calibration=cal_rec)
    for k in range(cal_rec.n_samples):
        out = est.step(cal_rec.q[k], cal_rec.dq[k], cal_rec.tau_a[k])
        assert np.all(np.isnan(out)) and not est.valid
    assert est.phase == "estimation"
    np.testing.assert_array_equal(est.estimator.chi, batch.chi)
    stream = np.array([est.step(r.q[k], r.dq[k], r.tau_a[k]).copy() for k in range(r.n_samples)])
    assert est.valid
    np.testing.assert_array_equal(stream, batch.tau_int_hat)


def test_calibrator_streaming_equals_batch(cal_noisy):
    r = cal_noisy.slice(0, 5000)
    cal = OnlineCalibrator(MODEL0)
    res = cal.run(r)
    for k in range(r.n_samples):
        cal.step(r.q[k], r.dq[k], r.tau_a[k])
    np.testing.assert_array_equal(cal.chi_hat, res.chi_hat)


def test_calibration_json_roundtrip_serves_a_later_session(tmp_path, cal_noisy, press_noisy):
    res = OnlineCalibrator(MODEL0).run(cal_noisy)
    path = res.save(tmp_path / "cal.json")
    back = CalibrationResult.load(path)
    np.testing.assert_array_equal(back.chi_hat, res.chi_hat)
    np.testing.assert_array_equal(back.convergence_time_s, res.convergence_time_s)
    a = make_estimator("INDO", MODEL0).run(press_noisy, calibration=res)
    b = make_estimator("INDO", MODEL0).run(press_noisy, calibration=back)
    np.testing.assert_array_equal(a.tau_int_hat, b.tau_int_hat)
    (tmp_path / "bad.json").write_text('{"x": 1}')
    with pytest.raises(CalibrationFileError, match="not an llrr calibration file"):
        CalibrationResult.load(tmp_path / "bad.json")


def test_single_recording_two_phase(cal_noisy):
    # calibration=None: the first calibration_duration seconds are the calibration phase
    est = make_estimator("INDO", MODEL0, calibration_duration=20.0)
    res = est.run(cal_noisy)
    from llrr.estimators.estimators import WARMUP_S

    w = 20000 + int(round(WARMUP_S / 1e-3))  # the estimator's own warm-up follows the calibration phase
    assert not res.valid[:w].any() and res.valid[w:].all()
    assert np.isnan(res.tau_int_hat[:20000]).all()
    assert res.calibration is not None


def test_bad_estimator_arguments():
    with pytest.raises(ValueError, match="method = 'XYZ': allowed ID, IID, NDO, INDO, GMO, KF, STO"):
        make_estimator("XYZ", MODEL0)
    with pytest.raises(TypeError, match="expected a llrr.RobotModel"):
        InverseDynamicsEstimator(CHI0)
    with pytest.raises(llrr.model.ModelError, match=r"chi: expected 9 finite numbers \(base parameters of eq. 11\), got array"):
        llrr.RobotModel(chi=CHI0[:3], viscous=FV)
    with pytest.raises(ValueError, match="Y must be a positive scalar or a symmetric positive definite 3x3 matrix"):
        DisturbanceObserver(MODEL0, Y=-1.0)
    with pytest.raises(ValueError, match=r"filter_hz = 900: must be in \(0, 500\) Hz"):
        OnlineCalibrator(MODEL0, filter_hz=900)
