"""Streaming estimator for a live 1 kHz control loop (robot side).

``OnlineEstimator.step(q, dq, tau_a, t) -> (estimate, valid)`` for any registered method
(``llrr.estimators.registry``; two-phase methods run their estimation phase, IID -> ID and
INDO -> NDO, on the calibrated model):

* the estimator runs on its own grid, the sample period ``dt`` (the calibration's): a sample whose
  interval ``D`` from the last accepted one is within ``jitter_tolerance`` (10 %) of ``k dt`` steps the
  estimator ``k`` times, the first ``k - 1`` with the inputs interpolated linearly between the two samples
  (a resampling onto the grid, as ``llrr estimate --resample``; ``k = 1`` is the plain step); a sample whose
  interval is near no multiple (irregular timing) is stepped ``round(D / dt)`` times and its estimate is
  invalid, with a reason naming the interval; a sample sooner than ``(1 - jitter_tolerance) dt`` after the
  last one is not stepped (rejected: a faster sender is decimated); a sustained mismatch of the sender's rate and ``dt`` (a 500 Hz robot on a 1 kHz
  calibration) sets :attr:`notice`;
* a sample with a NaN/inf value, a time whose float resolution is coarser than 1 % of ``dt``
  (``|t| > 0.01 dt / eps``, 4.5e10 s at 1 kHz: Unix time is fine), a velocity beyond
  :data:`MAX_VELOCITY` (measured or differenced), or a timestamp not newer than the last accepted one
  (stale, repeated), is rejected: the estimate is flagged invalid and the estimator's state is left untouched;
* an interval longer than ``gap_factor`` sample periods restarts the estimator (its estimate from 0) and
  the estimate stays invalid for ``warmup_s`` (250 ms) while it re-converges; likewise at start, and after
  an estimate that left the physical bound (a corrupted state is never kept);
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
from .io import MAX_JOINT_VELOCITY
from .estimators.output import DEFAULT_DISPLAY_CUTOFF_HZ, DEFAULT_DISPLAY_ORDER, BiofeedbackFilter, sos_step
from .estimators.registry import get as method_spec, make_estimator
from .estimators.results import CalibrationResult

__all__ = ["OnlineEstimator", "MAX_VELOCITY", "max_time"]

#: the reasons an estimate is not valid (:attr:`OnlineEstimator.reason`); a rejected sample's reason starts
#: with ``REASONS[0]`` (non-finite, not newer, time or velocity out of range, sooner than a period)
REASONS = ("rejected sample", "warm-up", "beyond the physical bound", "")
#: a joint velocity beyond this is not a measurement of a rehabilitation robot [rad/s] (1720 deg/s; the
#: simulated exercises stay below 1.3 rad/s, a kicking human knee peaks near 20 rad/s)
MAX_VELOCITY = MAX_JOINT_VELOCITY  # one limit with llrr.io's (offline logs)
#: the time's float resolution must be finer than this fraction of the sample period
TIME_RESOLUTION = 0.01
#: accepted deviation of an interval from a multiple of the sample period (fraction of the period; as
#: ``llrr.io.load_recording``'s ``jitter_tolerance``)
JITTER_TOLERANCE = 0.1
#: intervals per verdict on the sender's rate (:attr:`OnlineEstimator.notice`)
RATE_WINDOW = 1000

# the state of the sample checks (OnlineEstimator._st): named offsets, folded by numba
T_LAST, HAVE, Q_LAST, VALID_FROM, DQ_LAST, TAU_LAST = 0, 1, 2, 5, 6, 9  # the last accepted sample
T_PREV, Q_PREV, DQ_PREV, TAU_PREV = 12, 13, 16, 19  # the one before: where an interpolation starts
STEPS, INTERVAL = 22, 23  # estimator steps of the last accepted sample, and its interval D [s]
RESTART = 24  # 1: restart at the next sample (the estimate left the physical bound)
HOLD_UNTIL = 25  # an irregular interval: invalid before this time [s]
N_INT, N_MULTI, N_EARLY, SUM_D = 26, 27, 28, 29  # the rate window's counts and summed intervals
RATE, MEAN_D = 30, 31  # the last window's verdict (0 matches, 1 slower, 2 faster, 3 irregular) and mean interval
N_IRR = 32  # irregular intervals in the rate window
_ST = 33
#: share of a rate window's intervals that makes a verdict
RATE_SHARE = 0.4
# the settings (OnlineEstimator._par)
P_DT, P_GAP, P_TOL, P_WARMUP, P_TMAX, P_VMAX = 0, 1, 2, 3, 4, 5
# what _online_check says about a sample
NONFINITE, STALE, TIME_RANGE, FAST, EARLY = -1, -2, -3, -4, -5  # rejected: the state is untouched
ONE, RESTARTED, RESTARTED_NO_DQ, IRREGULAR, MULTI = 1, 2, 3, 4, 5  # accepted (ONE: the common case, one step)
RATE_CHANGED = 16  # added to the code when the rate window's verdict changed with this sample
# what _online_post says about an estimate, and the reason each gives (HOLD's names the interval)
WARM, BEYOND, HOLD, VALID = 0, 1, 2, 3
_VERDICT = (REASONS[1], REASONS[2], "irregular interval", REASONS[3])


def max_time(sample_period: float) -> float:
    """Largest |t| [s] whose float64 resolution is finer than 1 % of ``sample_period``."""
    return TIME_RESOLUTION * float(sample_period) / np.finfo(float).eps


@njit(cache=True, nogil=True)
def _rate(par, st, d, multi, early, irregular=False):
    """Count one interval in the rate window; at its end, the verdict (RATE, MEAN_D) and a new window; returns
    RATE_CHANGED when the verdict changed, else 0."""
    if early:
        st[N_EARLY] += 1.0
    else:
        st[N_INT] += 1.0
        st[SUM_D] += d
        if multi:
            st[N_MULTI] += 1.0
        if irregular:
            st[N_IRR] += 1.0
    n = st[N_INT] + st[N_EARLY]
    if n < RATE_WINDOW:
        return 0
    old = st[RATE]
    share = RATE_SHARE * n
    st[RATE] = 1.0 if st[N_MULTI] > share else 2.0 if st[N_EARLY] > share else 3.0 if st[N_IRR] > share else 0.0
    st[MEAN_D] = st[SUM_D] / st[N_INT] if st[N_INT] > 0 else 0.0
    st[N_INT] = 0.0
    st[N_MULTI] = 0.0
    st[N_EARLY] = 0.0
    st[N_IRR] = 0.0
    st[SUM_D] = 0.0
    return RATE_CHANGED if st[RATE] != old else 0


@njit(cache=True, nogil=True)
def _online_check(par, st, t, q, tau_a, dq, has_dq, dqb):
    """Validate one sample and place it on the estimator's grid (module docstring); returns one of NONFINITE,
    STALE, TIME_RANGE, FAST, EARLY (rejected, state untouched), ONE, MULTI, IRREGULAR (``st[STEPS]`` steps),
    RESTARTED, RESTARTED_NO_DQ, plus RATE_CHANGED when the rate verdict changed.  ``dqb`` gets the velocity
    (measured, or differenced)."""
    dt = par[P_DT]
    ok = np.isfinite(t)
    for j in range(3):
        ok = ok and np.isfinite(q[j]) and np.isfinite(tau_a[j])
        if has_dq:
            ok = ok and np.isfinite(dq[j])
    if not ok:
        return NONFINITE
    if abs(t) > par[P_TMAX]:
        return TIME_RANGE
    have = st[HAVE] != 0.0
    if have and t <= st[T_LAST]:
        return STALE  # stale or repeated sample
    d = t - st[T_LAST]
    restart = (not have) or st[RESTART] != 0.0 or d > par[P_GAP] * dt
    k = 1
    if not restart:
        if d < (1.0 - par[P_TOL]) * dt:  # sooner than a period: not stepped (a faster sender is decimated)
            return EARLY + _rate(par, st, d, False, True)
        k = int(d / dt + 0.5)
    vmax = par[P_VMAX]
    if has_dq:
        for j in range(3):
            if abs(dq[j]) > vmax:
                return FAST
    elif not restart:
        for j in range(3):
            if abs(q[j] - st[Q_LAST + j]) > vmax * d:
                return FAST
    for j in range(3):  # the last accepted sample becomes the start of this interval
        st[Q_PREV + j] = st[Q_LAST + j]
        st[DQ_PREV + j] = st[DQ_LAST + j]
        st[TAU_PREV + j] = st[TAU_LAST + j]
    st[T_PREV] = st[T_LAST]
    if has_dq:
        for j in range(3):
            dqb[j] = dq[j]
    elif not restart:
        for j in range(3):
            dqb[j] = (q[j] - st[Q_LAST + j]) / d
    st[T_LAST] = t
    st[HAVE] = 1.0
    for j in range(3):
        st[Q_LAST + j] = q[j]
        st[DQ_LAST + j] = dqb[j]
        st[TAU_LAST + j] = tau_a[j]
    st[STEPS] = k
    st[INTERVAL] = d
    if restart:
        # a gap counts as an interval of several periods: a sender far slower than the period (times in ms) is said
        changed = _rate(par, st, d, True, False) if have and d > par[P_GAP] * dt else 0
        st[VALID_FROM] = t + par[P_WARMUP]
        st[RESTART] = 0.0
        st[HOLD_UNTIL] = -np.inf
        return (RESTARTED if has_dq else RESTARTED_NO_DQ) + changed
    irregular = abs(d - k * dt) > par[P_TOL] * dt
    changed = _rate(par, st, d, k > 1 and not irregular, False, irregular)
    if irregular:
        st[HOLD_UNTIL] = t
        return IRREGULAR + changed
    return (ONE if k == 1 else MULTI) + changed


@njit(cache=True, nogil=True)
def _online_substep(st, i, k, has_dq, qb, dqb, taub):
    """Inputs of sub-step ``i`` of ``k`` (1 <= i < k): linear between the interval's two samples; returns its
    time.  Without a measured velocity ``dqb`` keeps the interval's difference quotient."""
    f = i / k
    for j in range(3):
        qb[j] = st[Q_PREV + j] + f * (st[Q_LAST + j] - st[Q_PREV + j])
        taub[j] = st[TAU_PREV + j] + f * (st[TAU_LAST + j] - st[TAU_PREV + j])
        if has_dq:
            dqb[j] = st[DQ_PREV + j] + f * (st[DQ_LAST + j] - st[DQ_PREV + j])
    return st[T_PREV] + f * (st[T_LAST] - st[T_PREV])


@njit(cache=True, nogil=True)
def _online_post(st, t, bound, e, sos, zi, fst, disp):
    """After the estimator's step: WARM, BEYOND (or not finite: the estimator restarts at the next sample),
    HOLD (an irregular interval) or VALID; the display filter steps with the verdict."""
    if not (abs(e[0]) <= bound[0] and abs(e[1]) <= bound[1] and abs(e[2]) <= bound[2]):
        code = BEYOND  # a non-finite estimate, or one beyond the physical bound, is never valid, nor its state
        st[RESTART] = 1.0
    elif t < st[VALID_FROM]:
        code = WARM
    elif t <= st[HOLD_UNTIL]:
        code = HOLD
    else:
        code = VALID
    sos_step(sos, zi, fst, e, code == VALID, disp)
    return code


def _ms(s: float) -> str:
    return f"{1e3 * s:.4g} ms"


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
        Samples rejected so far (NaN, stale, out of range, too soon).
    n_interpolated : int
        Estimator steps made on interpolated inputs (intervals of several periods).
    n_irregular : int
        Samples whose interval was near no multiple of the period (their estimates invalid).
    notice : str
        ``""``, or what is wrong with the sender's rate against the sample period (a 500 Hz robot on a
        1 kHz calibration), judged over every :data:`RATE_WINDOW` intervals.
    """

    def __init__(self, model, method: str = "NDO", sample_period: float = 1e-3,
                 Y=1.0 / PAPER_X, gap_factor: float = 10.0, warmup_s: float = WARMUP_S,
                 display_order: int = DEFAULT_DISPLAY_ORDER, display_cutoff_hz: float | None = DEFAULT_DISPLAY_CUTOFF_HZ,
                 jitter_tolerance: float = JITTER_TOLERANCE, max_velocity: float = MAX_VELOCITY, **options):
        self.model = _model(model)
        spec = method_spec(method)
        self.method = spec.name
        self.sample_period = _period(sample_period)
        self.estimator = make_estimator(spec.stream_name, self.model, self.sample_period, strict=False, Y=Y,
                                        **options)
        self._bound = PHYSICAL_BOUND * np.asarray(self.model.saturation, dtype=float)
        self.display_filter = BiofeedbackFilter(self.sample_period, display_order, display_cutoff_hz)
        for name, v, lo, hi in (("gap_factor", gap_factor, 1.5, 1e6), ("warmup_s", warmup_s, 0.0, 3600.0),
                                ("jitter_tolerance", jitter_tolerance, 0.0, 0.5),
                                ("max_velocity", max_velocity, 0.0, 1e9)):
            ok = isinstance(v, (int, float, np.integer, np.floating)) and lo <= v <= hi
            if not ok or (v == lo and name != "warmup_s"):
                raise ValueError(f"{name} = {v!r}: must be a number in {'[' if name == 'warmup_s' else '('}"
                                 f"{lo:g}, {hi:g}]")
        self.gap_factor = float(gap_factor)
        self.warmup_s = float(warmup_s)
        self.jitter_tolerance = float(jitter_tolerance)
        self.max_velocity = float(max_velocity)
        self.max_time = max_time(self.sample_period)
        self._par = np.array([self.sample_period, self.gap_factor, self.jitter_tolerance, self.warmup_s,
                              self.max_time, self.max_velocity])
        self._dqb = np.zeros(3)
        self._nodq = np.zeros(3)
        self._qi, self._dqi, self._taui = np.zeros(3), np.zeros(3), np.zeros(3)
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
        self.n_interpolated = 0
        self.n_irregular = 0
        self.notice = ""

    def restart(self) -> None:
        """Forget the last sample (a controller that restarted its clock): the next sample restarts the
        estimator, with the warm-up; the counts stay."""
        self._st[HAVE] = 0.0

    def _rejection(self, code, t, dq) -> str:
        if code == TIME_RANGE:
            return f"{REASONS[0]}: time {t:.6g} s beyond +-{self.max_time:.3g} s (float resolution)"
        if code == FAST:
            return f"{REASONS[0]}: velocity beyond {self.max_velocity:g} rad/s" + ("" if dq is not None else
                                                                                  " (differenced)")
        if code == EARLY:
            return (f"{REASONS[0]}: interval {_ms(t - self._st[T_LAST])} shorter than the period "
                    f"{_ms(self.sample_period)}")
        return REASONS[0]

    def _say_rate(self, rate: float) -> None:
        st, dt = self._st, self.sample_period
        if rate == 1.0:
            ratio = st[MEAN_D] / dt
            self.notice = (f"samples arrive every {_ms(st[MEAN_D])} on average, the estimator's period is {_ms(dt)} "
                           "(the calibration's): " + (
                               f"most are estimated over {max(2, int(ratio + 0.5))} interpolated periods"
                               if ratio <= self.gap_factor else "each restarts the estimator (never valid)")
                           + ("; is the time in milliseconds?" if 900 < ratio < 1100 else
                              "; is the time in microseconds?" if 0.9e6 < ratio < 1.1e6 else
                              "; calibrate at the robot's rate"))
        elif rate == 2.0:
            self.notice = (f"many samples arrive sooner than the estimator's period {_ms(dt)} (the calibration's) "
                           "and are not estimated; calibrate at the robot's rate")
        elif rate == 3.0:
            self.notice = (f"many intervals (mean {_ms(st[MEAN_D])}) are near no multiple of the estimator's period "
                           f"{_ms(dt)} (the calibration's): their estimates are not shown; calibrate at the robot's "
                           "rate, or check its clock")
        else:
            self.notice = ""

    def step(self, q, dq, tau_a, t: float):
        """Process one sample (``dq`` may be None: q is differenced); returns ``(estimate, valid)``."""
        has = dq is not None
        code = _online_check(self._par, self._st, t, q, tau_a, dq if has else self._nodq, has, self._dqb)
        if code != ONE:
            return self._other(code, q, dq, tau_a, t)
        f = self.display_filter  # the common case: one step, as the batch estimators do
        self.estimate = e = self.estimator.step(q, self._dqb, tau_a)
        if self.plausibility.step(t, q, self._dqb, tau_a, has):  # issue 18: an implausible stream stays invalid
            return self._implausible(e)
        v = _online_post(self._st, t, self._bound, e, f.sos, f._zi, f._st, f.output)
        self.valid = valid = v == VALID
        self.reason = _VERDICT[v]
        return e, valid

    def _implausible(self, e):
        """The stream contradicts the model (:class:`llrr.estimators.plausibility.PlausibilityMonitor`): not shown."""
        self.display_filter.step(e, False)
        self.valid, self.reason = False, self.plausibility.reason
        return e, False

    def _other(self, code, q, dq, tau_a, t):
        """:meth:`step` for every case but one plain step: rejected, restarted, several steps, irregular."""
        st = self._st
        if code >= 8:  # the rate window's verdict changed
            code -= RATE_CHANGED
            self._say_rate(st[RATE])
        has = dq is not None
        if code < 0 or code == RESTARTED_NO_DQ:
            if code == RESTARTED_NO_DQ:  # restarted without a velocity yet: from 0 at the next sample
                self.estimator.reset()
                self.reason = REASONS[1]
            else:
                self.n_rejected += 1
                self.reason = self._rejection(code, t, dq)
            self.valid = False
            self.display_filter.step(self.estimate, False)
            return self.estimate, False
        if code == RESTARTED:
            self.estimator.reset()
        f = self.display_filter
        est = self.estimator
        k = int(st[STEPS])
        if k > 1:  # resample onto the estimator's grid: k - 1 interpolated steps, then the sample itself
            self.n_interpolated += k - 1
            qi, dqi, ti = self._qi, self._dqi, self._taui
            if not has:
                dqi[:] = self._dqb
            for i in range(1, k):
                tt = _online_substep(st, i, k, has, qi, dqi, ti)
                _online_post(st, tt, self._bound, est.step(qi, dqi, ti), f.sos, f._zi, f._st, f.output)
        self.estimate = e = est.step(q, self._dqb, tau_a)
        if self.plausibility.step(t, q, self._dqb, tau_a, has):  # the real sample, as in step()
            return self._implausible(e)
        v = _online_post(st, t, self._bound, e, f.sos, f._zi, f._st, f.output)
        if st[RESTART] != 0.0 and v != BEYOND:  # an interpolated step left the bound
            v = BEYOND
            f.step(e, False)
        if code == IRREGULAR:
            self.n_irregular += 1
        self.valid = v == VALID
        if v == HOLD:
            self.reason = f"irregular interval {_ms(st[INTERVAL])} (period {_ms(self.sample_period)})"
        else:
            self.reason = _VERDICT[v]
        return e, self.valid
