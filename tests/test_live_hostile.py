"""Issue 18, the live part: what a hostile user (or an unlucky network) did to `llrr live` and OnlineEstimator.

Each test is one numbered case of the issue, with its numbers where practical (shorter sessions)."""

import math

import numpy as np
import pytest

from llrr.estimators.registry import make_estimator
from llrr.io import load_recording
from llrr.online import OnlineEstimator
from llrr.simulation import Recording, load_scenario, simulate


def _squat(seconds, period=1e-3):
    sc = load_scenario("squat").model_copy(update={"duration_s": seconds, "sample_period_s": period})
    return simulate(sc), sc.build().true_model


@pytest.fixture(scope="module")
def squat_1khz():
    return _squat(8.0)


def _run(o, rec, idx):
    """Stream the samples ``idx`` of ``rec``; the estimates (NaN where invalid) and the valid flags."""
    out = np.full((len(idx), 3), np.nan)
    ok = np.zeros(len(idx), bool)
    for i, k in enumerate(idx):
        e, v = o.step(rec.q[k], rec.dq[k], rec.tau_a[k], rec.time[k])
        ok[i] = v
        if v:
            out[i] = e
    return out, ok


def _mae(out, ok, truth):
    return np.abs(out[ok] - truth[ok]).mean(axis=0)


# -- case 1: the live feed never steps a sample at the calibration's period when it arrived at another -----------
def test_case1_a_500hz_robot_on_a_1khz_estimator_is_near_the_clean_run(squat_1khz):
    """A robot sending every 2 ms to a 1 kHz calibration (the issue: KF hip MAE 18.1 N m, 98 % valid): each
    sample is stepped as two periods, the first interpolated; the KF's error is that of the clean 1 kHz run."""
    rec, model = squat_1khz
    slow, _ = _squat(8.0, period=2e-3)
    clean, ok_c = _run(OnlineEstimator.from_model(model, method="KF"), rec, np.arange(rec.n_samples))
    o = OnlineEstimator.from_model(model, method="KF")
    out, ok = _run(o, slow, np.arange(slow.n_samples))
    mae_c, mae = _mae(clean, ok_c, rec.tau_int), _mae(out, ok, slow.tau_int)
    assert mae[0] <= 1.5 * mae_c[0] + 0.05 and mae[1] <= 1.5 * mae_c[1] + 0.05, (mae, mae_c)
    assert ok.mean() >= ok_c.mean() - 0.01  # the same valid share
    late = slow.time > 5.5  # past the 9.8 N m step at 5 s and the filter's lag: nothing far off is valid
    assert np.abs(out[ok & late] - slow.tau_int[ok & late]).max() <= 1.0
    assert o.n_interpolated >= slow.n_samples - 2 and "every 2 ms" in o.notice  # and said loudly, once a window


def test_case1_packet_loss_is_resampled_as_llrr_estimate_resample_does(squat_1khz, tmp_path):
    """10 % random packet loss at 1 kHz (the issue: KF hip 1.47 N m, 74 % valid): the streaming estimate of the
    samples received equals the batch estimator's on the same log put on the grid by ``load_recording(resample=
    True)`` (q, dq, tau_a linear between received samples); almost every sample stays valid."""
    rec, model = squat_1khz
    rng = np.random.default_rng(1)
    keep = np.flatnonzero(rng.random(rec.n_samples) >= 0.1)
    keep = keep[np.concatenate([[True], np.diff(keep) <= 10])]  # gaps of at most 10 periods (the gap factor)
    o = OnlineEstimator.from_model(model, method="KF")
    out, ok = _run(o, rec, keep)
    lossy = Recording(time=rec.time[keep], q=rec.q[keep], dq=rec.dq[keep], tau_a=rec.tau_a[keep],
                      metadata={"sample_period_s": 1e-3, "time_unit": "s"})
    lossy.save(tmp_path / "lossy.csv")
    grid = load_recording(tmp_path / "lossy.csv", resample=True)
    batch = make_estimator("KF", model, 1e-3).run(grid)
    row = np.rint((rec.time[keep] - rec.time[keep[0]]) / 1e-3).astype(int)
    assert (~grid.interpolated[row]).all()
    np.testing.assert_allclose(out[ok], batch.tau_int_hat[row][ok], rtol=0, atol=1e-8)
    assert (ok == batch.valid[row]).mean() > 0.999
    assert ok.mean() > 0.96 and o.n_interpolated > 0.09 * rec.n_samples


def test_timestamp_jitter_of_4_percent_changes_nothing(squat_1khz):
    """+-4 % jitter on the timestamps (a sender's clock, not its sampling; the tolerance the issue's case 14 asks
    of the calibration): every sample is still one period, the estimates bit for bit those of the clean stream."""
    rec, model = squat_1khz
    n = 3000
    ref, ok_r = _run(OnlineEstimator.from_model(model, method="KF"), rec, np.arange(n))
    jit = rec.time[:n] + 0.04e-3 * np.where(np.arange(n) % 2, 1.0, -1.0)
    o = OnlineEstimator.from_model(model, method="KF")
    out, ok = [], []
    for k in range(n):
        e, v = o.step(rec.q[k], rec.dq[k], rec.tau_a[k], jit[k])
        out.append(e.copy())
        ok.append(v)
    np.testing.assert_array_equal(np.array(ok), ok_r)
    np.testing.assert_array_equal(np.array(out)[ok_r], ref[ok_r])


def test_case1_irregular_and_early_samples_are_not_shown_as_valid(squat_1khz):
    """An interval near no multiple of the period (1.5 ms) gives an invalid estimate whose reason names it; a
    sample 0.3 ms after the last is not stepped (rejected); both cost that sample only."""
    rec, model = squat_1khz
    o = OnlineEstimator.from_model(model, method="NDO")
    for k in range(400):
        o.step(rec.q[k], rec.dq[k], rec.tau_a[k], rec.time[k])
    assert o.valid
    e, v = o.step(rec.q[400], rec.dq[400], rec.tau_a[400], rec.time[399] + 1.5e-3)
    assert not v and o.reason == "irregular interval 1.5 ms (period 1 ms)"
    t = rec.time[399] + 1.5e-3
    e, v = o.step(rec.q[401], rec.dq[401], rec.tau_a[401], t + 0.3e-3)
    assert not v and o.reason.startswith("rejected sample: interval 0.3 ms")
    e, v = o.step(rec.q[402], rec.dq[402], rec.tau_a[402], t + 1e-3)
    assert v and o.reason == ""
