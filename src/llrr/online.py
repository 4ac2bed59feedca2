"""Streaming estimator for a live 1 kHz control loop (robot side).

``OnlineEstimator.step(q, dq, tau_a, t) -> (estimate, valid)`` for any registered method
(``llrr.estimators.registry``; two-phase methods run their estimation phase, IID -> ID and
INDO -> NDO, on the calibrated model):

* a sample with a NaN/inf value, or whose timestamp is not newer than the last
  accepted one (stale, repeated), is rejected: the estimate is flagged invalid
  and the estimator's state is left untouched;
* a timestamp gap larger than ``gap_factor`` sample periods restarts the estimator
  (its estimate from 0) and the estimate stays invalid for ``warmup_s`` (250 ms) while it
  re-converges; likewise at start;
* an estimate that is not finite or beyond 1.5x the actuator limits is invalid;
* :attr:`reason` says why an estimate is not valid; :attr:`display` is the biofeedback output
  (the estimate through :class:`llrr.estimators.BiofeedbackFilter`, NaN when not valid);
* no array is allocated per sample: three compiled calls (the checks of the sample, the estimator's
  step, the checks of the estimate with the display filter) write into buffers owned by the objects.

With clean, uniformly sampled data it returns exactly what the batch estimators return
(same kernels, nominal sample period).
"""

from __future__ import annotations

import numpy as np
from numba import njit

from .estimators.estimators import PAPER_X, PHYSICAL_BOUND, WARMUP_S, _model, _period, calibrated_model, noise_options
from .estimators.plausibility import PlausibilityMonitor
from .estimators.output import DEFAULT_DISPLAY_CUTOFF_HZ, DEFAULT_DISPLAY_ORDER, BiofeedbackFilter, sos_step
from .estimators.registry import get as method_spec, make_estimator
from .estimators.results import CalibrationResult

__all__ = ["OnlineEstimator"]


# state: [t_last, have_last, q_last(3), valid_from_t]
_ST = 6
#: the reasons an estimate is not valid (:attr:`OnlineEstimator.reason`)
#: (a rejected sample is non-finite, or not newer than the last accepted one)
REASONS = ("rejected sample", "warm-up", "beyond the physical bound", "")


@njit(cache=True, nogil=True)
def _online_check(dt, gap, warmup, st, t, q, tau_a, dq, has_dq, dqb):
    """Validate one sample; returns 0 (rejected), 1 (accepted), 2 (accepted, restart the estimator),
    3 (restart, no velocity yet).  ``dqb`` gets the velocity (measured, or differenced)."""
    ok = np.isfinite(t)
    for j in range(3):
        ok = ok and np.isfinite(q[j]) and np.isfinite(tau_a[j])
        if has_dq:
            ok = ok and np.isfinite(dq[j])
    if not ok:
        return 0
    have = st[1] != 0.0
    if have and t <= st[0]:
        return 0  # stale or repeated sample
    restart = (not have) or (t - st[0] > gap * dt)
    if restart:
        st[5] = t + warmup
    if has_dq:
        for j in range(3):
            dqb[j] = dq[j]
    elif not restart:
        for j in range(3):
            dqb[j] = (q[j] - st[2 + j]) / (t - st[0])
    st[0] = t
    st[1] = 1.0
    for j in range(3):
        st[2 + j] = q[j]
    if restart:
        return 2 if has_dq else 3
    return 1


@njit(cache=True, nogil=True)
def _online_post(st, t, bound, e, sos, zi, fst, disp):
    """After the estimator's step: 0 warm-up, 1 beyond the bound (or not finite), 2 valid; the display filter
    steps with the verdict."""
    if t < st[5]:
        code = 0
    elif abs(e[0]) <= bound[0] and abs(e[1]) <= bound[1] and abs(e[2]) <= bound[2]:
        code = 2
    else:  # a non-finite estimate, or one beyond the physical bound, is never valid
        code = 1
    sos_step(sos, zi, fst, e, code == 2, disp)
    return code


class OnlineEstimator:
    """Validated streaming interaction-torque estimator for any registered method.

    Build it from a calibration with :meth:`from_calibration` (the calibrated model, and the
    calibration log's sensor noise for the momentum observers), or from a model with
    :meth:`from_model`.

    Attributes
    ----------
    estimate : (3,) ndarray
        Last estimate [N m] (overwritten by every step; NaN until the first one).
    valid : bool
        Whether :attr:`estimate` is currently trustworthy.
    reason : str
        Why it is not ("" when valid).
    display : (3,) ndarray
        The biofeedback output [N m], NaN when not valid.
    n_rejected : int
        Samples rejected so far (NaN, stale).
    """

    def __init__(self, model, method: str = "NDO", sample_period: float = 1e-3,
                 Y=1.0 / PAPER_X, gap_factor: float = 3.0, warmup_s: float = WARMUP_S,
                 display_order: int = DEFAULT_DISPLAY_ORDER, display_cutoff_hz: float | None = DEFAULT_DISPLAY_CUTOFF_HZ,
                 **options):
        self.model = _model(model)
        spec = method_spec(method)
        self.method = spec.name
        self.sample_period = _period(sample_period)
        self.estimator = make_estimator(spec.stream_name, self.model, self.sample_period, strict=False, Y=Y,
                                        **options)
        self._bound = PHYSICAL_BOUND * np.asarray(self.model.saturation, dtype=float)
        self.display_filter = BiofeedbackFilter(self.sample_period, display_order, display_cutoff_hz)
        self.gap_factor = float(gap_factor)
        self.warmup_s = float(warmup_s)
        self._dqb = np.zeros(3)
        self._nodq = np.zeros(3)
        self.plausibility = PlausibilityMonitor.for_estimator(self.estimator)  # issue 18: llrr estimate's check
        self.reset()

    @property
    def Y(self):
        return getattr(self.estimator, "Y", None)

    @classmethod
    def from_model(cls, model, method="NDO", **kw) -> "OnlineEstimator":
        return cls(model, method, **kw)

    @classmethod
    def from_calibration(cls, calibration, method="INDO", **kw) -> "OnlineEstimator":
        """From a :class:`CalibrationResult` or its JSON file (one calibration per user, validated on load)."""
        cal = calibration if isinstance(calibration, CalibrationResult) else CalibrationResult.load(calibration)
        kw.setdefault("sample_period", cal.settings.get("sample_period_s", 1e-3))
        if method_spec(method).model == "calibrated":
            for k, v in noise_options(cal).items():
                kw.setdefault(k, v)
        return cls(calibrated_model(cal), method, **kw)

    def reset(self) -> None:
        self._st = np.zeros(_ST)
        self.plausibility.reset()
        self.estimator.reset()
        self.display_filter.reset()
        self.estimate = np.full(3, np.nan)
        self.display = self.display_filter.output
        self.valid = False
        self.reason = REASONS[1]
        self.n_rejected = 0

    def step(self, q, dq, tau_a, t: float):
        """Process one sample (``dq`` may be None: q is differenced); returns ``(estimate, valid)``."""
        has = dq is not None
        code = _online_check(self.sample_period, self.gap_factor, self.warmup_s, self._st, t, q, tau_a,
                             dq if has else self._nodq, has, self._dqb)
        if code != 1:
            if code == 0 or code == 3:  # rejected, or restarted without a velocity yet
                self.n_rejected += code == 0
                self.valid = False
                self.reason = REASONS[0] if code == 0 else REASONS[1]
                self.display_filter.step(self.estimate, False)
                return self.estimate, False
            self.estimator.reset()
        self.estimate = e = self.estimator.step(q, self._dqb, tau_a)
        f = self.display_filter
        if self.plausibility.step(t, q, self._dqb, tau_a, has):  # issue 18: an implausible stream stays invalid
            f.step(e, False)
            self.valid, self.reason = False, self.plausibility.reason
            return e, False
        v = _online_post(self._st, t, self._bound, e, f.sos, f._zi, f._st, f.output)
        self.reason = REASONS[v + 1 if v < 2 else 3]
        self.valid = v == 2
        return e, self.valid
