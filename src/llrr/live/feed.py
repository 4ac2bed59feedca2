"""The one place ``llrr live`` touches the estimator: build it, step it, read its validity.

Everything else in :mod:`llrr.live` goes through :class:`Feed`: :class:`llrr.online.OnlineEstimator`'s
``step(q, dq, tau_a, t) -> (estimate, valid)`` with its ``display`` (the biofeedback low-pass, NaN when
invalid) and ``reason`` (why an estimate is invalid, ``""`` when valid).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..estimators import CalibrationResult
from ..estimators.registry import get as method_spec, names
from ..model import RobotModel
from ..online import REASONS, OnlineEstimator
from ..parameters import Parameters

__all__ = ["Feed", "FeedSetup", "build_feed", "method_names", "REJECTED"]

#: the reason of a sample the estimator rejected
REJECTED = REASONS[0]


def method_names() -> list[str]:
    """The estimator names ``llrr estimate --method`` accepts (the registry)."""
    return list(names())


class Feed:
    """One streaming estimator behind a fixed interface: ``step(q, dq, tau_a, t) -> (estimate, display, valid,
    reason)``; ``dq`` may be None (differentiated from q)."""

    def __init__(self, estimator: OnlineEstimator):
        self.est = estimator
        self.sample_period = float(estimator.sample_period)
        self.method = estimator.method

    @property
    def n_rejected(self) -> int:
        return int(self.est.n_rejected)

    @property
    def max_time(self) -> float:
        """Largest |time| [s] the estimator accepts (its float resolution must stay finer than 1 % of a period)."""
        return float(self.est.max_time)

    @property
    def notice(self) -> str:
        """What is wrong with the sender's rate against the estimator's period ("" when nothing)."""
        return self.est.notice

    def restart(self) -> None:
        """The controller restarted its clock: the next sample restarts the estimator (with its warm-up)."""
        self.est.restart()

    def step(self, q, dq, tau_a, t: float, lost: int | None = None):
        """``lost``: samples never received since the previous one (the sequence numbers), None if not known."""
        est = self.est
        estimate, valid = est.step(q, dq, tau_a, t, lost)
        return estimate, est.display, bool(valid), est.reason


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

    try:
        spec = method_spec(method)
    except ValueError:
        raise ValueError(f"--method {method!r}: allowed {', '.join(method_names())}") from None
    m = spec.name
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
    if cal is not None and spec.needs_calibration:
        check_calibration_matches(cal, subject, robot, dt)

        def make():
            return OnlineEstimator.from_calibration(cal, method=m, sample_period=dt)
    else:
        if spec.needs_calibration:
            warnings.append(f"no --calibration: {m} uses the nominal model"
                            + (f" (it then equals {spec.stream_name})" if spec.stream_name != m else ""))
        elif cal is not None:
            warnings.append(f"{m} uses the nominal model; the calibration is ignored (use I{m} to apply it)")
        model = RobotModel.from_parameters(nominal)

        def make():
            return OnlineEstimator.from_model(model, method=m, sample_period=dt)
    warm = Feed(make())  # compile (or load) the step before the first sample arrives: no 2 s stall then
    z = np.zeros(3)
    warm.step(z, z, z, 0.0)
    return FeedSetup(Feed(make()), m, nominal, subject, robot, float(dt), warnings)
