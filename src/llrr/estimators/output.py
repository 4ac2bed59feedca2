"""The biofeedback output stage: a causal low-pass of any method's estimate, shown beside the raw one.

A Butterworth low-pass of configurable order and cut-off (designed by :func:`scipy.signal.butter`
as second-order sections), run sample by sample in compiled code.  Its delay at low frequencies
(group delay at 0 Hz) for order 2 is ``sqrt(2) / (2 pi f_c)``: 28 ms at the default 8 Hz, so that
every registered method still meets requirement 2's 0.1 s after the filter (the KF's own lag is
55 ms at the hip; 5 Hz would give 0.104 s; measured per method in the study: ``display`` delay and
metrics).

A sample whose raw estimate is not valid (NaN, warm-up, beyond the physical bound) gives NaN and
restarts the filter; the next valid sample starts it in the steady state of that sample (no
start-up transient).  :meth:`BiofeedbackFilter.step` and :meth:`BiofeedbackFilter.run` agree exactly.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from .._jit import loop_jit

__all__ = ["BiofeedbackFilter", "DEFAULT_DISPLAY_ORDER", "DEFAULT_DISPLAY_CUTOFF_HZ", "group_delay_s"]

DEFAULT_DISPLAY_ORDER = 2
DEFAULT_DISPLAY_CUTOFF_HZ = 8.0


@njit(cache=True, nogil=True)
def sos_step(sos, zi, st, x, ok, out):
    """One sample through the cascaded sections (direct form II transposed) for 3 channels.

    ``sos`` (n, 6) [b0 b1 b2 a0 a1 a2] with a0 = 1; ``zi`` (n, 3, 2) states; ``st[0]`` = started.
    ``ok`` False (or a non-finite x) gives NaN and a restart.
    """
    good = ok
    for j in range(3):
        good = good and np.isfinite(x[j])
    if not good:
        st[0] = 0.0
        for j in range(3):
            out[j] = np.nan
        return
    n = sos.shape[0]
    if st[0] == 0.0:  # steady state for a constant input: every section has unit DC gain
        for s in range(n):
            b0, b1, b2, a1, a2 = sos[s, 0], sos[s, 1], sos[s, 2], sos[s, 4], sos[s, 5]
            g = (b0 + b1 + b2) / (1.0 + a1 + a2)
            for j in range(3):
                xi = x[j]
                y = g * xi
                zi[s, j, 1] = b2 * xi - a2 * y
                zi[s, j, 0] = b1 * xi - a1 * y + zi[s, j, 1]
        st[0] = 1.0
    for j in range(3):
        y = x[j]
        for s in range(n):
            xi = y
            y = sos[s, 0] * xi + zi[s, j, 0]
            zi[s, j, 0] = sos[s, 1] * xi - sos[s, 4] * y + zi[s, j, 1]
            zi[s, j, 1] = sos[s, 2] * xi - sos[s, 5] * y
        out[j] = y


@loop_jit
def sos_batch(sos, zi, st, x, ok, out):
    for k in range(x.shape[0]):
        sos_step(sos, zi, st, x[k], ok[k], out[k])


def group_delay_s(order: int, cutoff_hz: float, fs: float) -> float:
    """Group delay of the filter at 0 Hz [s] (numerically, from :func:`scipy.signal.group_delay`)."""
    from scipy.signal import butter, group_delay

    b, a = butter(order, cutoff_hz, fs=fs)
    w, gd = group_delay((b, a), w=[1e-3], fs=fs)
    return float(gd[0]) / fs


class BiofeedbackFilter:
    """Causal Butterworth low-pass of a (3,) estimate stream (module docstring).

    Parameters
    ----------
    sample_period : float [s]
    order : int, 1-8, default 2
    cutoff_hz : float, default 8 Hz; ``None`` passes the estimate through (valid samples only)
    """

    def __init__(self, sample_period: float = 1e-3, order: int = DEFAULT_DISPLAY_ORDER,
                 cutoff_hz: float | None = DEFAULT_DISPLAY_CUTOFF_HZ):
        from scipy.signal import butter

        if not sample_period > 0:
            raise ValueError(f"sample_period = {sample_period}: must be > 0 s")
        fs = 1.0 / sample_period
        if not (isinstance(order, (int, np.integer)) and 1 <= order <= 8):
            raise ValueError(f"display order = {order!r}: must be an integer 1-8")
        if cutoff_hz is not None and not 0 < cutoff_hz < 0.5 * fs:
            raise ValueError(f"display cutoff_hz = {cutoff_hz}: must be in (0, {0.5 * fs:g}) Hz, or none")
        self.sample_period, self.order, self.cutoff_hz = float(sample_period), int(order), cutoff_hz
        if cutoff_hz is None:
            self.sos = np.array([[1.0, 0.0, 0.0, 1.0, 0.0, 0.0]])
        else:
            self.sos = np.ascontiguousarray(butter(self.order, cutoff_hz, fs=fs, output="sos"))
        self.reset()

    @property
    def delay_s(self) -> float:
        """Group delay at 0 Hz [s]."""
        return 0.0 if self.cutoff_hz is None else group_delay_s(self.order, self.cutoff_hz, 1.0 / self.sample_period)

    def settings(self) -> dict:
        return {"order": self.order, "cutoff_hz": self.cutoff_hz}

    def reset(self) -> None:
        self._zi = np.zeros((self.sos.shape[0], 3, 2))
        self._st = np.zeros(1)
        self.output = np.full(3, np.nan)

    def step(self, estimate, valid: bool = True) -> np.ndarray:
        """Filter one sample; returns ``self.output`` (NaN when not valid)."""
        sos_step(self.sos, self._zi, self._st, np.asarray(estimate, dtype=float), bool(valid), self.output)
        return self.output

    def run(self, estimates, valid=None) -> np.ndarray:
        """Filter a whole (N, 3) series from a fresh state (``valid`` (N,) bool, default all)."""
        x = np.ascontiguousarray(estimates, dtype=float)
        ok = np.ones(x.shape[0], bool) if valid is None else np.ascontiguousarray(valid, dtype=bool)
        out = np.empty_like(x)
        sos_batch(self.sos, np.zeros_like(self._zi), np.zeros(1), x, ok, out)
        return out
