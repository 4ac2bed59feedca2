"""The 18 requirements of Section 2 as executed, measurable checks (docs/requirements.md).

Each :class:`Requirement` names the measured quantity, how it is measured (the
experiment that produces its evidence), the threshold and the comparison.  The
experiments (``llrr.experiments.study``) fill an *evidence* dict per method; the
checks here only turn evidence into ``{value, threshold, passed}``.  Table 5 is
built from these results, never typed in.

"Works" (requirements 14, 15, 16, 18) is made measurable with requirement 5's
accuracy level: the mean percentage error (MAPE, hip and knee unless stated)
stays at or below 22 %.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

__all__ = ["Requirement", "RequirementResult", "REQUIREMENTS", "evaluate_requirements", "WORKS_MAPE_PCT",
           "PAPER_TABLE5"]

#: accuracy level that makes "it works" measurable (requirement 5: 20-22 %)
WORKS_MAPE_PCT = 22.0


@dataclass(frozen=True)
class RequirementResult:
    value: object
    threshold: object
    passed: bool
    note: str = ""

    def to_dict(self) -> dict:
        def clean(v):
            if isinstance(v, (list, tuple)):
                return [clean(x) for x in v]
            if isinstance(v, (float, np.floating)):
                return float(v) if np.isfinite(v) else None
            return v

        return {"value": clean(self.value), "threshold": clean(self.threshold), "passed": bool(self.passed),
                "note": self.note}


@dataclass(frozen=True)
class Requirement:
    id: int
    title: str  # as in Section 2
    quantity: str  # the measured quantity and how it is measured (must appear verbatim in docs/requirements.md)
    threshold: object
    threshold_text: str  # e.g. "<= 0.5 s" (must appear verbatim in docs/requirements.md)
    check: Callable[[dict, object], RequirementResult]


def _le(key, reduce=max):
    def f(ev, thr):
        v = ev.get(key)
        if v is None:
            return RequirementResult(None, thr, False, f"no evidence '{key}'")
        val = reduce(v) if isinstance(v, (list, tuple)) else v
        val = float("inf") if val is None else float(val)
        return RequirementResult(val, thr, bool(np.isfinite(val) and val <= thr))

    return f


def _pairwise(key, op):
    def f(ev, thr):
        v = ev.get(key)
        if v is None:
            return RequirementResult(None, thr, False, f"no evidence '{key}'")
        ok = all(x is not None and np.isfinite(x) and op(x, t) for x, t in zip(v, thr))
        return RequirementResult(list(v), list(thr), bool(ok))

    return f


def _by_construction(note):
    def f(ev, thr):
        return RequirementResult(ev.get("inputs", "q, dq, tau_a"), thr, True, note)

    return f


def _finite_time(ev, thr):
    """Requirement 12 by analysis: the convergence guarantee the method is registered with
    (``llrr.estimators.registry``; the theorem in its note and in docs/estimators.md)."""
    kind = ev.get("convergence")
    if kind is None:
        return RequirementResult(None, thr, False, "no evidence 'convergence'")
    return RequirementResult(kind, thr, kind == "finite-time", ev.get("convergence_note", ""))


def _one_calibration(ev, thr):
    if not ev.get("needs_calibration", False):
        return RequirementResult("no calibration needed", thr, True,
                                 "uses the nominal model only; needs no calibration at all")
    v = ev.get("second_session_mape")
    if v is None:
        return RequirementResult(None, thr, False, "no evidence 'second_session_mape'")
    val = max(v)
    return RequirementResult(float(val), thr, bool(val <= thr),
                             "second session (new noise seed) estimated with the first session's calibration")


REQUIREMENTS: tuple[Requirement, ...] = (
    Requirement(1, "Non-dependence of additional sensors",
                "Inputs of the estimator: joint encoders and actuator torques only (true by construction).",
                "q, dq, tau_a", "inputs are q, dq, tau_a",
                _by_construction("the estimator reads q, dq (or q differentiated) and tau_a; no force sensor")),
    Requirement(2, "Low phase lag in the estimation",
                "Lag (0-0.5 s) that best correlates the estimate with the tau_int step at 5 s (squat, paper "
                "conditions), worst of hip and knee.",
                0.1, "<= 0.1 s", _le("delay_s")),
    Requirement(3, "Low sensor noise sensitivity",
                "RMSE at 40 dB minus RMSE without noise (leg press, 20 % BSIP uncertainty), mean of hip and knee.",
                1.0, "<= 1.0 N m", _le("noise_sensitivity_nm")),
    Requirement(4, "Low sensitivity to BSIPs uncertainties",
                "RMSE with 20 % BSIP uncertainty minus RMSE with the true parameters (leg press, no noise), "
                "mean of hip and knee.",
                1.0, "<= 1.0 N m", _le("bsip_sensitivity_nm")),
    Requirement(5, "Average percentage error below 20-22 % with accurate model parameters",
                "MAPE with the true parameters as the nominal model (squat, 40 dB), worst of hip and knee.",
                WORKS_MAPE_PCT, "<= 22 %", _le("accurate_model_mape")),
    Requirement(6, "Small error band",
                "95th percentile of |error| where tau_int has been constant for at least 1 s (squat, paper "
                "conditions), worst of hip and knee.",
                1.96, "<= 1.96 N m (20 % of the 9.8 N m load)", _le("error_band_nm")),
    Requirement(7, "Approximately 0.5 s of settling time or lower",
                "Time after the tau_int step until the smoothed estimate stays within 5 % of its own step, "
                "over a 2 s window (squat, paper conditions), worst of hip and knee.",
                0.5, "<= 0.5 s", _le("settling_time_s")),
    Requirement(8, "Overshoot of approximately 25 % or lower",
                "Peak overshoot of the smoothed estimate over the 2 s after the tau_int step, in % of its own "
                "step (squat, paper conditions), worst of hip and knee.",
                25.0, "<= 25 %", _le("overshoot_pct")),
    Requirement(9, "R2 >= 0.935 (hip) and >= 0.924 (knee)",
                "Squared Pearson correlation of estimate and truth (squat, paper conditions), hip and knee.",
                (0.935, 0.924), ">= (0.935, 0.924)", _pairwise("r2_hip_knee", lambda x, t: x >= t)),
    Requirement(10, "RMSPE < 8.74 % (hip) and < 10.26 % (knee)",
                "RMSPE (squat, paper conditions), hip and knee.",
                (8.74, 10.26), "< (8.74 %, 10.26 %)", _pairwise("rmspe_hip_knee", lambda x, t: x < t)),
    Requirement(11, "At most 5 % error when moving just the distal joint",
                "MAPE at the ankle when only the ankle moves (+-15 deg at 0.1 Hz) against a 9.8 N m ankle step "
                "(40 dB, 20 % BSIP uncertainty).",
                5.0, "<= 5 %", _le("distal_mape")),
    Requirement(12, "Finite-time convergence",
                "Convergence guarantee of the method (analysis; a simulation cannot tell finite-time from "
                "exponential convergence).",
                "finite-time", "finite-time guarantee", _finite_time),
    Requirement(13, "At most one calibration per user",
                "MAPE in a second squat session (new noise seed) estimated with the calibration of the first, "
                "worst of hip and knee; methods that need no calibration pass by construction.",
                WORKS_MAPE_PCT, "<= 22 %", _one_calibration),
    Requirement(14, "Works in all ROM, limits configurable",
                "MAPE on a squat whose hip and knee flexion reach to within 5 deg of the configured ROM limits "
                "(default limits 120 and 135 deg; 40 dB, 20 %), worst of hip and knee.",
                WORKS_MAPE_PCT, "<= 22 %", _le("rom_limits_mape")),
    Requirement(15, "Works with slow exercises of 1-25 repetitions per set",
                "MAPE in squats of 1 and of 25 repetitions (40 dB, 20 %), worst of hip, knee and both runs.",
                WORKS_MAPE_PCT, "<= 22 %", _le("repetitions_mape")),
    Requirement(16, "Works within 0-15 kg (hip, knee) and 0-10 kg (ankle)",
                "MAPE in leg presses with steps of 1/3, 2/3 and all of (15, 15, 10) kg x 9.8 N m/kg (40 dB, 20 %), "
                "worst of all joints and levels.",
                WORKS_MAPE_PCT, "<= 22 %", _le("force_range_mape")),
    Requirement(17, "Maximum percentage error of 1-3 %",
                "MAPE (squat, paper conditions), worst of hip and knee.",
                3.0, "<= 3 %", _le("squat_mape")),
    Requirement(18, "Works within a squat exercise",
                "MAPE (squat, paper conditions), worst of hip and knee.",
                WORKS_MAPE_PCT, "<= 22 %", _le("squat_mape")),
)

#: Table 5 as published (True = tick), for the side-by-side comparison only.
PAPER_TABLE5 = {
    "ID": [1, 0, 0, 0, 1, 0, 0, 1, 0, 0, 0, 0, 1, 1, 0, 0, 0, 0],
    "IID": [1, 1, 0, 1, 1, 1, 1, 1, 0, 0, 0, 1, 1, 1, 1, 1, 0, 1],
    "NDO": [1, 0, 1, 0, 1, 0, 0, 1, 0, 0, 0, 0, 1, 1, 0, 0, 0, 0],
    "INDO": [1, 1, 1, 1, 1, 1, 1, 1, 1, 0, 1, 1, 1, 1, 1, 1, 0, 1],
}


def evaluate_requirements(evidence: dict) -> dict:
    """``{method: {req_id: RequirementResult}}`` from ``{method: evidence dict}``."""
    return {m: {r.id: r.check(ev, r.threshold) for r in REQUIREMENTS} for m, ev in evidence.items()}
