import re
from pathlib import Path

import numpy as np
import pytest

from llrr.evaluation.metrics import compute_metrics, step_response
from llrr.evaluation.requirements import PAPER_TABLE5, REQUIREMENTS, evaluate_requirements

DOCS = Path(__file__).resolve().parents[1] / "docs"


def test_metrics_against_hand_computed_values():
    tau = np.array([[0.0, 0, 0], [10, 10, 0], [10, 10, 0], [10, 10, 0]])
    hat = np.array([[1.0, 0, 0], [9, 10, 1], [12, 10, -1], [10, 14, 1]])
    m = compute_metrics(hat, tau)
    # hip: errors 1, -1, 2, 0 -> MAE 1, RMSE sqrt(6/4), mean|tau| = 7.5
    assert m.MAE[0] == pytest.approx(1.0)
    assert m.RMSE[0] == pytest.approx(np.sqrt(1.5))
    assert m.MAPE[0] == pytest.approx(100 * 1.0 / 7.5)
    assert m.RMSPE[0] == pytest.approx(100 * np.sqrt(1.5) / 7.5)
    r = np.corrcoef(hat[:, 0], tau[:, 0])[0, 1]
    assert m.R2[0] == pytest.approx(r * r)
    # knee: errors 0, 0, 0, 4 -> MAE 1, RMSE 2
    assert m.MAE[1] == pytest.approx(1.0) and m.RMSE[1] == pytest.approx(2.0)
    # ankle: tau = 0 everywhere -> percentages and R2 undefined
    assert m.MAE[2] == pytest.approx(0.75)
    assert m.MAPE[2] is None and m.RMSPE[2] is None and m.R2[2] is None


def test_metrics_use_only_valid_samples_and_reject_nan():
    tau = np.ones((4, 3))
    hat = np.array([[np.nan] * 3, [1, 1, 1], [2, 2, 2], [1, 1, 1]])
    m = compute_metrics(hat, tau, valid=[False, True, True, True])
    assert m.n_samples == 3 and m.MAE[0] == pytest.approx(1 / 3)
    with pytest.raises(ValueError, match="tau_hat has NaN or infinite values in the evaluated samples"):
        compute_metrics(hat, tau)


def _first_order(t, t_step, tau_c, amp=10.0, delay=0.0):
    y = np.where(t >= t_step + delay, amp * (1 - np.exp(-(t - t_step - delay) / tau_c)), 0.0)
    return y


def test_step_response_known_delay_and_settling():
    t = np.arange(0, 8, 1e-3)
    truth = np.where(t >= 5.0, 10.0, 0.0)
    # a pure delay of 80 ms: lag 0.08 s, settles at 0.08 s (+ smoothing), no overshoot
    y = np.where(t >= 5.08, 10.0, 0.0)
    r = step_response(t, y, truth, 5.0)
    assert r.delay_s == pytest.approx(0.08, abs=2e-3)
    assert r.overshoot_pct == pytest.approx(0.0, abs=1e-9)
    assert 0.08 <= r.settling_time_s <= 0.08 + 0.05 + 2e-3
    # first order, tau = 0.1 s: 5 % settling = 3 tau
    y = _first_order(t, 5.0, 0.1)
    r = step_response(t, y, truth, 5.0, smooth_s=0.0)
    assert r.settling_time_s == pytest.approx(-0.1 * np.log(0.05), abs=2e-3)


def test_step_response_known_overshoot_and_noise_band():
    t = np.arange(0, 8, 1e-3)
    truth = np.where(t >= 5.0, 10.0, 0.0)
    # second-order underdamped: overshoot exp(-pi z / sqrt(1 - z^2))
    z, wn = 0.4, 20.0
    wd = wn * np.sqrt(1 - z * z)
    s = np.clip(t - 5.0, 0, None)
    y = np.where(t >= 5.0, 10 * (1 - np.exp(-z * wn * s) * (np.cos(wd * s) + z / np.sqrt(1 - z * z) * np.sin(wd * s))), 0)
    r = step_response(t, y, truth, 5.0, smooth_s=0.0)
    assert r.overshoot_pct == pytest.approx(100 * np.exp(-np.pi * z / np.sqrt(1 - z * z)), rel=0.01)
    # known noise band: white noise of std 2 never settles into +-0.5 without smoothing
    rng = np.random.default_rng(0)
    noisy = truth + 2.0 * rng.standard_normal(t.size)
    assert step_response(t, noisy, truth, 5.0, smooth_s=0.0).settling_time_s == np.inf
    # ... and its lag is still found (no dynamics): 0
    assert step_response(t, noisy, truth, 5.0).delay_s == pytest.approx(0.0, abs=2e-3)


def test_requirement_checks_on_synthetic_evidence():
    good = {"delay_s": [0.01, 0.02], "noise_sensitivity_nm": 0.5, "bsip_sensitivity_nm": 0.1,
            "accurate_model_mape": [5.0, 6.0], "error_band_nm": 1.0, "settling_time_s": [0.2, 0.4],
            "overshoot_pct": [10, 20], "r2_hip_knee": [0.95, 0.93], "rmspe_hip_knee": [8.0, 10.0],
            "distal_mape": 4.0, "needs_calibration": True, "second_session_mape": [10, 12],
            "rom_limits_mape": [10, 20], "repetitions_mape": 21.0, "force_range_mape": 15.0, "squat_mape": [2.0, 2.5]}
    bad = dict(good, delay_s=[0.01, 0.2], settling_time_s=[0.2, float("inf")], overshoot_pct=[26, 0],
               r2_hip_knee=[0.95, 0.92], rmspe_hip_knee=[8.74, 1.0], squat_mape=[2.0, 22.5],
               second_session_mape=[10, 30])
    res = evaluate_requirements({"good": good, "bad": bad})
    g = {i: r.passed for i, r in res["good"].items()}
    b = {i: r.passed for i, r in res["bad"].items()}
    assert all(v for i, v in g.items() if i != 12)
    assert not g[12]  # finite-time convergence is not claimed by any method
    for i in (2, 7, 8, 9, 10, 13, 17, 18):
        assert not b[i], i
    assert res["bad"][7].value == float("inf")
    # a method that needs no calibration passes 13 by construction
    assert evaluate_requirements({"x": {"needs_calibration": False}})["x"][13].passed


def test_paper_table5_totals():
    assert {m: sum(v) for m, v in PAPER_TABLE5.items()} == {"ID": 5, "IID": 13, "NDO": 6, "INDO": 16}


def test_requirements_doc_matches_the_code():
    """Changing a threshold or a definition without docs/requirements.md fails here."""
    doc = (DOCS / "requirements.md").read_text()
    assert len(REQUIREMENTS) == 18
    for r in REQUIREMENTS:
        section = re.search(rf"^## {r.id}\. (.+?)(?=^## |\Z)", doc, flags=re.S | re.M)
        assert section, f"docs/requirements.md has no section '## {r.id}.'"
        text = " ".join(section.group(0).split())
        assert f"**Threshold:** `{r.threshold_text}`" in text, f"requirement {r.id}: threshold differs from the doc"
        assert f"**Measured:** {r.quantity}" in text, f"requirement {r.id}: definition differs from the doc"
