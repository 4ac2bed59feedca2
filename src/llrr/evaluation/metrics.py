r"""Accuracy metrics of an interaction-torque estimate (docs/metrics.md).

Per joint, with the error :math:`e = \hat\tau_{int} - \tau_{int}` over the N
evaluated samples and the normaliser :math:`\bar\tau = \frac1N\sum|\tau_{int}|`:

* MAE  = mean |e|                                  [N m]
* RMSE = sqrt(mean e^2)                            [N m]
* MAPE = 100 MAE / tau_bar                         [%]   (None where tau_bar = 0)
* RMSPE = 100 RMSE / tau_bar                       [%]   (None where tau_bar = 0)
* R2 = squared Pearson correlation of estimate and truth (None where either is constant)

Percentages are normalised by the mean absolute torque of the run, not sample by
sample: the subject is relaxed (tau_int = 0) for part of every exercise and at the
ankle throughout, where a per-sample ratio is undefined.  This is the
normalisation that reproduces the ratios of Tables 3 and 4 (errata E15).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .._jit import loop_jit

__all__ = ["JointMetrics", "compute_metrics", "METRIC_NAMES", "step_response", "model_torque_bias"]

METRIC_NAMES = ("MAE", "MAPE", "RMSE", "RMSPE", "R2")


def _none_if_nan(v):
    return None if v is None or not np.isfinite(v) else float(v)


@dataclass(frozen=True)
class JointMetrics:
    """The five metrics per joint (hip, knee, ankle); ``None`` where undefined."""

    MAE: tuple
    MAPE: tuple
    RMSE: tuple
    RMSPE: tuple
    R2: tuple
    n_samples: int

    def to_dict(self) -> dict:
        return {k: list(getattr(self, k)) for k in METRIC_NAMES}

    def to_pandas(self):
        import pandas as pd

        return pd.DataFrame({k: list(getattr(self, k)) for k in METRIC_NAMES}, index=["hip", "knee", "ankle"])


def compute_metrics(tau_hat, tau, valid=None, zero_tol: float = 1e-12) -> JointMetrics:
    """Metrics of ``tau_hat`` against ``tau`` (both (N, 3) [N m]) over the ``valid`` samples."""
    tau_hat = np.asarray(tau_hat, dtype=float)
    tau = np.asarray(tau, dtype=float)
    if tau_hat.shape != tau.shape or tau.ndim != 2 or tau.shape[1] != 3:
        raise ValueError(f"tau_hat {tau_hat.shape} and tau {tau.shape} must both be (N, 3)")
    ok = np.ones(tau.shape[0], dtype=np.bool_) if valid is None else np.asarray(valid, dtype=np.bool_)
    if ok.shape != (tau.shape[0],):
        raise ValueError(f"valid {ok.shape} must be ({tau.shape[0]},)")
    sums = np.zeros((9, 3))
    n, finite = _metric_sums(np.ascontiguousarray(tau_hat), np.ascontiguousarray(tau), ok, sums)
    if n == 0:
        raise ValueError("no valid samples to evaluate")
    if not finite:
        raise ValueError("tau_hat has NaN or infinite values in the evaluated samples")
    abs_e, sq_e, abs_t, _, _, s_hh, s_tt, s_ht, _ = sums
    mae = abs_e / n
    rmse = np.sqrt(sq_e / n)
    norm = abs_t / n
    out = {"MAE": [], "MAPE": [], "RMSE": [], "RMSPE": [], "R2": []}
    for j in range(3):
        out["MAE"].append(float(mae[j]))
        out["RMSE"].append(float(rmse[j]))
        if norm[j] > zero_tol:
            out["MAPE"].append(float(100 * mae[j] / norm[j]))
            out["RMSPE"].append(float(100 * rmse[j] / norm[j]))
        else:
            out["MAPE"].append(None)
            out["RMSPE"].append(None)
        if np.sqrt(s_tt[j] / n) > zero_tol and np.sqrt(s_hh[j] / n) > zero_tol:  # both standard deviations
            r2 = s_ht[j] * s_ht[j] / (s_hh[j] * s_tt[j])
            out["R2"].append(_none_if_nan(min(r2, 1.0)))
        else:
            out["R2"].append(None)
    return JointMetrics(**{k: tuple(v) for k, v in out.items()}, n_samples=int(n))


@loop_jit
def _metric_sums(th, t, ok, s):
    """Sums over the ``ok`` samples into ``s`` (9, 3): |e|, e^2, |tau|, sum tau_hat, sum tau, and the
    centred sums of tau_hat^2, tau^2, tau_hat tau (two passes: the means first, as numpy's std does).

    One compiled pass instead of numpy's masked copies and per-joint reductions: the population study
    computes these for every method, exercise and requirement experiment (docs/benchmarks.md).
    Returns (number of samples, whether every evaluated tau_hat is finite)."""
    n = 0
    finite = True
    for k in range(t.shape[0]):
        if not ok[k]:
            continue
        n += 1
        for j in range(3):
            h = th[k, j]
            if not np.isfinite(h):
                finite = False
            e = h - t[k, j]
            s[0, j] += abs(e)
            s[1, j] += e * e
            s[2, j] += abs(t[k, j])
            s[3, j] += h
            s[4, j] += t[k, j]
    if n == 0 or not finite:
        return n, finite
    for j in range(3):
        s[8, j] = s[3, j] / n  # row 8: mean of tau_hat; the mean of tau is kept in s[4] below
        s[4, j] = s[4, j] / n
    for k in range(t.shape[0]):
        if not ok[k]:
            continue
        for j in range(3):
            a = th[k, j] - s[8, j]
            b = t[k, j] - s[4, j]
            s[5, j] += a * a
            s[6, j] += b * b
            s[7, j] += a * b
    return n, finite


@dataclass(frozen=True)
class StepResponse:
    """Dynamic response of an estimate to a step of the true torque (requirements 2, 7, 8)."""

    delay_s: float  # lag that best aligns the estimate with the true torque
    settling_time_s: float  # from the step until the estimate stays within the band (inf if never)
    overshoot_pct: float  # 100 (peak - final) / step, >= 0

    def to_dict(self) -> dict:
        return {"delay_s": self.delay_s, "settling_time_s": self.settling_time_s, "overshoot_pct": self.overshoot_pct}


def _smooth(y, w, pad_lo=None, pad_hi=None):
    """Centred moving average of half-width ``w`` with the edge values repeated beyond the ends; with
    ``pad_lo``/``pad_hi`` (the part of ``w`` that lies beyond each end of ``y``) only the outputs whose
    windows overlap ``y`` by ``w - pad`` samples are returned."""
    if w <= 0:
        return y
    lo, hi = (w, w) if pad_lo is None else (pad_lo, pad_hi)
    kernel = np.ones(2 * w + 1) / (2 * w + 1)
    return np.convolve(np.pad(y, (lo, hi), mode="edge"), kernel, mode="valid")


def step_response(t, estimate, truth, t_step: float, window_s: float = 2.0, max_lag_s: float = 0.5,
                  band: float = 0.05, smooth_s: float = 0.05) -> StepResponse:
    r"""Lag, settling time and overshoot of ``estimate`` around a true step at ``t_step``.

    These quantify the *dynamics* of the estimate; its bias is judged by the
    accuracy requirements.

    * delay: the shift :math:`\ell \in [0, \text{max\_lag}]` maximising the correlation of
      ``estimate(t + l)`` with ``truth(t)`` over ``[t_step - 1 s, t_step + window]``
      (offset and gain free).
    * settling time and overshoot use the estimate smoothed by a centred (zero
      phase, so no added delay) moving average of ``2 smooth_s`` width, and its
      own levels: ``y0`` = mean over the 1 s before the step, ``y1`` = mean over the
      last 0.5 s of the window.  Settling: from the step until it stays within
      ``y1 +- band |y1 - y0|`` to the end of the window (``inf`` if it is outside
      at the end).  Overshoot: ``100 max(0, peak beyond y1) / |y1 - y0|``.
    """
    t = np.asarray(t, dtype=float)
    y = np.asarray(estimate, dtype=float)
    x = np.asarray(truth, dtype=float)
    if not (t.ndim == y.ndim == x.ndim == 1 and t.shape == y.shape == x.shape):
        raise ValueError(f"t {t.shape}, estimate {y.shape} and truth {x.shape} must be 1-D of one length")
    dt = float(np.median(np.diff(t)))
    i0 = int(np.searchsorted(t, t_step - 1.0))
    i_s = int(np.searchsorted(t, t_step))
    i1 = int(np.searchsorted(t, t_step + window_s))
    if i_s - i0 < 10 or i1 - i_s < 10:
        raise ValueError("step_response needs at least 1 s before and some samples after the step")
    max_lag = int(round(max_lag_s / dt))
    xs = x[i0:i1] - x[i0:i1].mean()
    lag = _best_lag(np.ascontiguousarray(y), xs, i0, i1, max_lag)
    w = max(0, int(round(smooth_s / dt)))
    # the smoothed estimate on [i0, i1) only: it needs y[i0 - w:i1 + w], and the edge padding only there
    lo, hi = max(0, i0 - w), min(len(y), i1 + w)
    ys = np.full(len(y), np.nan)
    ys[i0:i1] = _smooth(y[lo:hi], w, pad_lo=w - (i0 - lo), pad_hi=w - (hi - i1))
    y0 = float(ys[i0:i_s].mean())
    y1 = float(ys[max(i_s, i1 - int(round(0.5 / dt))):i1].mean())
    delta = y1 - y0
    if delta == 0:
        return StepResponse(lag * dt, float("inf"), float("inf"))
    win = ys[i_s:i1]
    outside = np.flatnonzero(np.abs(win - y1) > band * abs(delta))
    if outside.size == 0:
        settling = 0.0
    elif outside[-1] == win.size - 1:
        settling = float("inf")
    else:
        settling = float((outside[-1] + 1) * dt)
    peak = float(np.max(np.sign(delta) * (win - y1)))
    return StepResponse(lag * dt, settling, float(100 * max(0.0, peak) / abs(delta)))


@loop_jit
def _best_lag(y, xs, i0, i1, max_lag):
    """The shift L in [0, max_lag] maximising the correlation of y[i0 + L:i1 + L] with the centred ``xs``
    (the first such L; 0 if none correlates).  Compiled: 500 shifts of a 3000-sample window."""
    m = i1 - i0
    sxx = 0.0
    for i in range(m):
        sxx += xs[i] * xs[i]
    best = -np.inf
    lag = 0
    for L in range(max_lag + 1):
        if i1 + L > y.shape[0]:
            break
        mean = 0.0
        for i in range(m):
            mean += y[i0 + L + i]
        mean /= m
        syy = 0.0
        sxy = 0.0
        for i in range(m):
            d = y[i0 + L + i] - mean
            syy += d * d
            sxy += d * xs[i]
        den = np.sqrt(syy * sxx)
        c = sxy / den if den > 0 else -np.inf
        if c > best:
            best = c
            lag = L
    return lag


def model_torque_bias(model_hat, model_true, q, dq, ddq, friction: bool = False) -> np.ndarray:
    r"""RMS per joint of the torque error of a calibrated model along a motion [N m].

    Rigid body and rotor inertia: :math:`Y_{rb}(\hat\theta - \theta)`, i.e.
    ``W (chi_hat - chi) + diag(ddq) (armature_hat - armature)``, evaluated at the true
    states ``q, dq, ddq`` (N, 3); with ``friction`` the friction models' difference
    is included too (the plant's stiction is not: it has no model torque).
    """
    a = model_hat.torque(q, dq, ddq) - model_true.torque(q, dq, ddq)
    if not friction:
        a = a - (model_hat.friction(dq) - model_true.friction(dq))
    return np.sqrt(np.mean(a**2, axis=0))
