"""The one place ``llrr live`` touches the estimator: build it, step it, read its validity.

Everything else in :mod:`llrr.live` goes through :class:`Feed`, so a change of the estimator's interface is a
change here only.  Two interfaces of :class:`llrr.online.OnlineEstimator` are supported, detected once:

* ``step(t, q, tau_a, dq=None) -> (estimate, valid)`` (llrr 0.x);
* ``step(q, dq, tau_a, t) -> (estimate, valid)`` with the attributes ``display`` (the low-passed biofeedback
  estimate, NaN when invalid) and ``reason`` (why an estimate is invalid, ``""`` when valid).

Without ``display`` the raw estimate is shown; without ``reason`` it is derived here with the estimator's own
rules (rejected sample, warm-up after a start or a gap, beyond the physical bound).
"""

from __future__ import annotations

import inspect
from dataclasses import dataclass, field

import numpy as np

from ..estimators import CalibrationResult
from ..model import RobotModel
from ..online import OnlineEstimator
from ..parameters import Parameters

__all__ = ["Feed", "FeedSetup", "build_feed", "method_names"]

WARMUP = "warm-up"
REJECTED = "rejected sample"
BOUND = "beyond physical bound"


def method_names() -> list[str]:
    """The estimator names ``llrr estimate --method`` accepts (the same source)."""
    try:  # the estimator registry, where there is one
        from ..estimators import registry  # type: ignore[attr-defined]

        return list(registry.names())
    except ImportError:
        from ..cli import Method

        return [m.value for m in Method]


class Feed:
    """One streaming estimator behind a fixed interface: ``step(t, q, dq, tau_a) -> (estimate, display, valid,
    reason)``; ``dq`` may be None (differentiated from q)."""

    def __init__(self, estimator):
        self.est = estimator
        names = list(inspect.signature(estimator.step).parameters)
        self._time_first = bool(names) and names[0] == "t"  # step(t, q, tau_a, dq) vs step(q, dq, tau_a, t)
        self._has_display = hasattr(estimator, "display")
        self._has_reason = hasattr(estimator, "reason")
        self.sample_period = float(getattr(estimator, "sample_period", 1e-3))
        self._gap = float(getattr(estimator, "gap_factor", 3.0)) * self.sample_period
        self._warmup = float(getattr(estimator, "warmup_s", 0.25))
        self._last_t = None
        self._valid_from = np.inf
        self._rejected = int(getattr(estimator, "n_rejected", 0))
        self.method = getattr(estimator, "method", "?")

    @property
    def n_rejected(self) -> int:
        return int(getattr(self.est, "n_rejected", 0))

    def step(self, t: float, q, dq, tau_a):
        est = self.est
        if self._time_first:
            estimate, valid = est.step(t, q, tau_a, dq)
        else:
            estimate, valid = est.step(q, dq, tau_a, t)
        display = est.display if self._has_display else estimate
        if self._has_reason:
            reason = est.reason if not valid else ""
        else:
            reason = "" if valid else self._reason(t, estimate)
        if not self._has_reason and self._rejected == self.n_rejected:  # accepted: the same restart rule
            if self._last_t is None or t - self._last_t > self._gap:
                self._valid_from = t + self._warmup
            self._last_t = t
        self._rejected = self.n_rejected
        return estimate, display, bool(valid), reason

    def _reason(self, t, estimate) -> str:
        if self.n_rejected != self._rejected:
            return REJECTED
        if self._last_t is None or t - self._last_t > self._gap or t < self._valid_from:
            return WARMUP
        return BOUND


@dataclass
class FeedSetup:
    """What :func:`build_feed` made: the feed and what the session log's sidecar needs to be re-estimated
    offline with ``llrr estimate`` (the same nominal model, subject, robot and sample period)."""

    feed: Feed
    method: str
    nominal: Parameters
    subject: dict
    robot: str
    sample_period: float
    warnings: list = field(default_factory=list)

    def sidecar(self) -> dict:
        return {"subject": {k: v for k, v in self.subject.items() if v is not None}, "robot": self.robot,
                "sample_period_s": self.sample_period, "time_unit": "s", "nominal_parameters": self.nominal.to_dict(),
                "live": {"method": self.method}}


def build_feed(method: str, *, calibration=None, nominal: Parameters | None = None, subject=None, robot=None,
               sample_period: float | None = None) -> FeedSetup:
    """The estimator ``llrr estimate --method METHOD [--calibration CAL]`` would use, streaming.

    ``nominal``: the nominal parameters (the recording's, ``--height/--mass``); default: the calibration's.
    The same rules as :func:`llrr.workflows.estimate_recording`: IID/INDO without a calibration use the nominal
    model (then equal to ID/NDO), ID/NDO ignore a calibration; both with a warning.
    """
    from ..workflows import ROBOT_NAME, check_calibration_matches

    m = method.upper()
    allowed = method_names()
    if m not in [a.upper() for a in allowed]:
        raise ValueError(f"--method {method!r}: allowed {', '.join(allowed)}")
    cal = None
    if calibration is not None:
        cal = calibration if isinstance(calibration, CalibrationResult) else CalibrationResult.load(calibration)
    subject = dict(subject or {})
    if nominal is None:
        p = (cal.metadata.get("nominal_parameters") if cal is not None else None)
        if not p:
            raise ValueError("no model: pass --calibration CAL.json (from `llrr calibrate`), or --height and --mass")
        nominal = Parameters.from_dict(p)
        subject = dict(cal.metadata.get("subject") or {})
    robot = robot or (cal.metadata.get("robot") if cal is not None else None) or ROBOT_NAME
    dt = sample_period or (cal.settings.get("sample_period_s") if cal is not None else None) or 1e-3
    warnings = []
    two_phase = m.startswith("I") and m[1:] in [a.upper() for a in allowed]
    if cal is not None and two_phase:
        check_calibration_matches(cal, subject, robot, dt)

        def make():
            return OnlineEstimator.from_calibration(cal, method=m, sample_period=dt)
    else:
        if two_phase:
            warnings.append(f"no --calibration: {m} uses the nominal model (it then equals {m[1:]})")
        elif cal is not None:
            warnings.append(f"{m} uses the nominal model; the calibration is ignored (use I{m} to apply it)")
        model = RobotModel.from_parameters(nominal)

        def make():
            return OnlineEstimator.from_model(model, method=m, sample_period=dt)
    warm = Feed(make())  # compile (or load) the step before the first sample arrives: no 2 s stall then
    z = np.zeros(3)
    warm.step(0.0, z, z, z)
    return FeedSetup(Feed(make()), m, nominal, subject, robot, float(dt), warnings)
