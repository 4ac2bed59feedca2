"""Streaming estimator for a live 1 kHz control loop (robot side).

``OnlineEstimator.step(t, q, tau_a[, dq]) -> (estimate, valid)``:

* a sample with a NaN/inf value, or whose timestamp is not newer than the last
  accepted one (stale, repeated), is rejected: the estimate is flagged invalid
  and the observer state is left untouched;
* a timestamp gap larger than ``gap_factor`` sample periods restarts the
  differentiators and the observer (its estimate from 0) and the estimate stays
  invalid for ``warmup_s`` (250 ms) while it re-converges; likewise at start;
* an estimate that is not finite or beyond 1.5x the actuator limits is invalid;
* the whole step, checks included, is one compiled call writing into buffers
  owned by the object: no array is allocated per sample.

With clean, uniformly sampled data it returns exactly what the batch
estimators return (same kernels, nominal sample period).
"""

from __future__ import annotations

import numpy as np
from numba import njit

from .estimators.estimators import PAPER_X, PHYSICAL_BOUND, WARMUP_S, _model, _period, calibrated_model, observer_gain
from .estimators.kernels import ACC_SIZE, NDO_SIZE, RAW, id_step, ndo_step
from .estimators.results import CalibrationResult

__all__ = ["OnlineEstimator"]


# state: [t_last, have_last, q_last(3), valid_from_t]
_ST = 6


@njit(cache=True, nogil=True)
def _online_step(kind, chi, jp, Y, dt, gap, warmup, bound, st, t, q, tau_a, dq, has_dq, acc, z, M, h, r, w, ddq, dqb,
                 out):
    """One validated sample; returns 0 (rejected), 1 (accepted, warming up) or 2 (valid estimate)."""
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
        for i in range(acc.shape[0]):
            acc[i] = 0.0
        for i in range(3, z.shape[0]):
            z[i] = 0.0  # the observer restarts (its estimate from 0, its stiction and velocity stages afresh)
        st[5] = t + warmup
    if has_dq:
        for j in range(3):
            dqb[j] = dq[j]
    else:
        if restart:
            for j in range(3):
                dqb[j] = 0.0
        else:
            for j in range(3):
                dqb[j] = (q[j] - st[2 + j]) / (t - st[0])
    st[0] = t
    st[1] = 1.0
    for j in range(3):
        st[2 + j] = q[j]
    if restart and not has_dq:
        return 1  # no velocity yet
    if kind == 0:
        id_step(chi, jp, q, dqb, tau_a, acc, dt, RAW, M, h, ddq, out)
    else:
        ndo_step(chi, jp, Y, q, dqb, tau_a, z, dt, M, h, r, w, out)
    if t < st[5]:
        return 1
    for j in range(3):
        if not (abs(out[j]) <= bound[j]):
            return 1  # a non-finite estimate, or one beyond the physical bound, is never valid
    return 2


class OnlineEstimator:
    """Validated streaming interaction-torque estimator (ID or NDO kernel).

    Build it from a calibration (IID/INDO: the calibrated chi_hat) with
    :meth:`from_calibration`, or from a model with :meth:`from_model`.

    Attributes
    ----------
    estimate : (3,) ndarray
        Last estimate [N m] (overwritten by every step; NaN until the first valid one).
    valid : bool
        Whether :attr:`estimate` is currently trustworthy.
    n_rejected : int
        Samples rejected so far (NaN, stale).
    """

    def __init__(self, model, method: str = "NDO", sample_period: float = 1e-3,
                 Y=1.0 / PAPER_X, gap_factor: float = 3.0, warmup_s: float = WARMUP_S):
        self.model = _model(model)
        self.chi, self._jp = self.model.kernel_arrays()
        self._bound = PHYSICAL_BOUND * np.asarray(self.model.saturation, dtype=float)
        m = method.upper()
        if m not in ("ID", "NDO", "IID", "INDO"):
            raise ValueError(f"method = {method!r}: allowed ID, NDO, IID, INDO")
        self.method = m
        self._kind = 0 if m in ("ID", "IID") else 1
        self.Y = observer_gain(Y)
        self.sample_period = _period(sample_period)
        self.gap_factor = float(gap_factor)
        self.warmup_s = float(warmup_s)
        self._M = np.empty((3, 3))
        self._h = np.empty(3)
        self._r = np.empty(3)
        self._w = np.empty(3)
        self._ddq = np.empty(3)
        self._dqb = np.empty(3)
        self._nodq = np.zeros(3)
        self.reset()

    @classmethod
    def from_model(cls, model, method="NDO", **kw) -> "OnlineEstimator":
        return cls(model, method, **kw)

    @classmethod
    def from_calibration(cls, calibration, method="INDO", **kw) -> "OnlineEstimator":
        """From a :class:`CalibrationResult` or its JSON file (one calibration per user, validated on load)."""
        cal = calibration if isinstance(calibration, CalibrationResult) else CalibrationResult.load(calibration)
        kw.setdefault("sample_period", cal.settings.get("sample_period_s", 1e-3))
        return cls(calibrated_model(cal), method, **kw)

    def reset(self) -> None:
        self._st = np.zeros(_ST)
        self._acc = np.zeros(ACC_SIZE)
        self.z = np.zeros(NDO_SIZE)
        self.estimate = np.full(3, np.nan)
        self.valid = False
        self.n_rejected = 0

    def step(self, t: float, q, tau_a, dq=None):
        """Process one sample; returns ``(estimate, valid)`` (the array is reused)."""
        has = dq is not None
        code = _online_step(self._kind, self.chi, self._jp, self.Y, self.sample_period, self.gap_factor,
                          self.warmup_s, self._bound, self._st, float(t), q, tau_a, dq if has else self._nodq, has, self._acc,
                          self.z, self._M, self._h, self._r, self._w, self._ddq, self._dqb, self.estimate)
        if code == 0:
            self.n_rejected += 1
        self.valid = code == 2
        return self.estimate, self.valid
