r"""What the momentum-based observers (GMO, KF, STO) share: the angle filter, the momentum
terms, the sensor-noise settings and the object that runs a compiled kernel.

The generalized momentum :math:`p = M(q)\dot q` obeys

.. math:: \dot p = \tau_a + \tau_{int} - \beta(q, \dot q), \qquad \beta = G - C^T\dot q + F(\dot q)

(:func:`llrr.model.momentum_terms_vc_into`), which needs neither the joint acceleration nor the
inverse of M: an observer of :math:`\tau_{int}` only compares the measured momentum with the
integral of the known torques.

**Angle filter** (input stage, on by default).  Under the paper's 40 dB the joint angle's noise
(about 0.01 rad) moves the gravity term of :math:`\beta` by about 2 N m at the hip, sample to
sample; the velocity's is 0.003 rad/s.  Per joint, a scalar Kalman filter estimates the angle from
the measured angle (measurement noise :math:`\sigma_q^2`) and the integral of the measured velocity
(trapezoid rule; process noise :math:`(T_s\sigma_{\dot q})^2` a sample), started at the first angle
with variance :math:`\sigma_q^2`.  Its gain is kept at or above :math:`T_s/\tau_{max}`
(``angle_tau_max_s``, 5 s) so that a biased velocity cannot make the angle drift away.  With an
exact angle (``sigma_q = 0``) it passes the angle through.

**Near zero velocity** (joints whose model has Coulomb friction, as for the NDO, docs/conventions.md): the
Coulomb term of :math:`\beta` takes the sign of the velocity low-passed over 30 ms
(:func:`llrr.model.coulomb_sign_filter`), and a stuck joint's estimate is held within the +-F_c that the data
allow (:func:`llrr.model.stiction_hold`); on release the observer's torque state continues from the held value.

State of every momentum kernel (``st``): ``[q_hat(3), P_q(3), dq_prev(3), started, vf(3), vf_started,
held(3), stuck(3), method state...]`` (the ``M_*`` table below; a method's own state starts at ``AF_SIZE``).
"""

from __future__ import annotations

import numpy as np
from numba import njit

from .._jit import loop_jit

from ..dynamics import N3
from ..model import HOLD_SIZE, SIGN_FILTER_SIZE, RobotModel, coulomb_sign_filter, momentum_terms_vc_into, stiction_hold
from .results import EstimateResult

__all__ = ["AF_SIZE", "MomentumEstimator", "momentum_output", "sensor_noise", "white_noise_sigma", "DEFAULT_SIGMA_Q",
           "DEFAULT_SIGMA_DQ"]

# ----------------------------------------------------------------------------
# layout tables (docs/conventions.md, "Packed arrays"); module-level ints are compile-time constants to numba
# ----------------------------------------------------------------------------
#: the shared part of every momentum kernel's state ``st`` (AF_SIZE,); the method's own state follows
M_QHAT = 0  # the angle filter's estimate q_hat (N3) [rad]
M_PQ = M_QHAT + N3  # its variance P_q (N3) [rad^2]
M_DQ_PREV = M_PQ + N3  # the previous velocity (N3), the trapezoid rule's [rad/s]
M_STARTED = M_DQ_PREV + N3  # 1.0 once the angle filter has started
M_VF = M_STARTED + 1  # the Coulomb term's filtered velocity (SIGN_FILTER_SIZE: vf (N3), started)
M_HOLD = M_VF + SIGN_FILTER_SIZE  # the stiction output stage (HOLD_SIZE: held (N3), stuck (N3))
AF_SIZE = M_HOLD + HOLD_SIZE  # 20

#: the input stage's vector ``v`` (V_SIZE,)
V_FREE = 0  # free scratch (N3): the KF's measurement variances
V_P = V_FREE + N3  # the measured momentum p = M(q_hat) dq (N3) [N m s]
V_U = V_P + N3  # u = tau_a - beta (N3) [N m]
V_QHAT = V_U + N3  # the filtered angle q_hat (N3) [rad]
V_SIZE = V_QHAT + N3  # 12
#: default sensor noise when neither a calibration nor the user gives one: the paper's 40 dB on the
#: squat (docs/estimators.md; ``llrr.estimators.sensor_noise`` measures it from a recording)
DEFAULT_SIGMA_Q = 0.01  # rad
DEFAULT_SIGMA_DQ = 0.003  # rad/s
#: the angle filter never averages over longer than this [s]
ANGLE_TAU_MAX_S = 5.0
#: parameter vector of the angle filter ``par`` (AF_PAR,)
AP_R = 0  # measurement noise sigma_q^2 (N3) [rad^2]
AP_Q = AP_R + N3  # process noise (Ts sigma_dq)^2 a sample (N3) [rad^2]
AP_K_MIN = AP_Q + N3  # the gain's floor Ts / tau_max
AP_ON = AP_K_MIN + 1  # 1.0: the filter is on; 0.0: the angle passes through
AF_PAR = AP_ON + 1  # 8


@njit(cache=True, nogil=True, inline="always")
def angle_filter_into(par, st, q, dq, dt, qh):
    """The angle filter (module docstring); writes the filtered angle into ``qh``."""
    if par[AP_ON] == 0.0:
        for j in range(N3):
            qh[j] = q[j]
        return
    if st[M_STARTED] == 0.0:
        for j in range(N3):
            st[M_QHAT + j] = q[j]
            st[M_PQ + j] = par[AP_R + j]
            st[M_DQ_PREV + j] = dq[j]
        st[M_STARTED] = 1.0
    else:
        for j in range(N3):
            st[M_QHAT + j] += 0.5 * dt * (dq[j] + st[M_DQ_PREV + j])
            st[M_PQ + j] += par[AP_Q + j]
            st[M_DQ_PREV + j] = dq[j]
            r = par[AP_R + j]
            pj = st[M_PQ + j]
            k = pj / (pj + r) if pj + r > 0.0 else 1.0
            if k < par[AP_K_MIN]:
                k = par[AP_K_MIN]
            st[M_QHAT + j] += k * (q[j] - st[M_QHAT + j])
            st[M_PQ + j] = (1.0 - k) * pj
    for j in range(N3):
        qh[j] = st[M_QHAT + j]


@njit(cache=True, nogil=True, inline="always")
def momentum_input_into(chi, jp, par, st, q, dq, tau_a, dt, M, v):
    """Angle filter, then ``M`` = M(q_hat) and ``v`` (the ``V_*`` table): the momentum p, ``tau_a - beta`` and
    q_hat (``V_FREE`` is free scratch)."""
    angle_filter_into(par, st, q, dq, dt, v[V_QHAT:V_QHAT + N3])
    coulomb_sign_filter(jp, dq, dt, st[M_VF:M_VF + SIGN_FILTER_SIZE])
    momentum_terms_vc_into(chi, jp, v[V_QHAT:V_QHAT + N3], dq, st[M_VF:M_VF + N3], M, v[V_P:V_P + N3],
                           v[V_U:V_U + N3])  # Coulomb at the filtered dq
    for j in range(N3):
        v[V_U + j] = tau_a[j] - v[V_U + j]


@njit(cache=True, nogil=True, inline="always")
def angle_predict_into(par, st, q, dq, dt, qh):
    """The angle filter's time update alone, for a sample whose angle was not measured (interpolated between two
    measured samples, which the filter has used or will use: no new information); writes ``qh``.  With the filter
    off, or not started yet, :func:`angle_filter_into` (the angle passed through, or the start)."""
    if par[AP_ON] == 0.0 or st[M_STARTED] == 0.0:
        angle_filter_into(par, st, q, dq, dt, qh)
        return
    for j in range(N3):
        st[M_QHAT + j] += 0.5 * dt * (dq[j] + st[M_DQ_PREV + j])  # q_hat += Ts (dq + dq_prev) / 2
        st[M_PQ + j] += par[AP_Q + j]  # P_q += (Ts sigma_dq)^2
        st[M_DQ_PREV + j] = dq[j]
        qh[j] = st[M_QHAT + j]


@njit(cache=True, nogil=True, inline="always")
def momentum_input_interpolated_into(chi, jp, par, st, q, dq, tau_a, dt, M, v):
    """:func:`momentum_input_into` for a sample whose inputs are interpolated: the angle filter predicts only
    (:func:`angle_predict_into`); ``v`` as there (its momentum ``v[V_P:]`` is then no measurement either)."""
    angle_predict_into(par, st, q, dq, dt, v[V_QHAT:V_QHAT + N3])
    coulomb_sign_filter(jp, dq, dt, st[M_VF:M_VF + SIGN_FILTER_SIZE])
    momentum_terms_vc_into(chi, jp, v[V_QHAT:V_QHAT + N3], dq, st[M_VF:M_VF + N3], M, v[V_P:V_P + N3],
                           v[V_U:V_U + N3])
    for j in range(N3):
        v[V_U + j] = tau_a[j] - v[V_U + j]


#: a row of the input stage ``X`` (INPUT_SIZE,), :func:`momentum_input_into`'s values of one sample
IN_M = 0  # M, row-major (N3 x N3)
IN_V = IN_M + N3 * N3  # v (V_SIZE)
INPUT_SIZE = IN_V + V_SIZE  # 21


@loop_jit
def momentum_inputs_batch(chi, jp, par, st, q, dq, tau_a, dt, M, v, X):
    """:func:`momentum_input_into` for every sample, into ``X`` (n, INPUT_SIZE): M row-major, then v."""
    for k in range(q.shape[0]):
        momentum_input_into(chi, jp, par, st, q[k], dq[k], tau_a[k], dt, M, v)
        for i in range(N3):
            for j in range(N3):
                X[k, IN_M + N3 * i + j] = M[i, j]
        for i in range(V_SIZE):
            X[k, IN_V + i] = v[i]


@njit(cache=True, nogil=True, inline="always")
def load_input(X, k, M, v):
    """Sample k's input stage (:func:`momentum_inputs_batch`) into the scratch ``M``, ``v``."""
    for i in range(N3):
        for j in range(N3):
            M[i, j] = X[k, IN_M + N3 * i + j]
    for i in range(V_SIZE):
        v[i] = X[k, IN_V + i]


@njit(cache=True, nogil=True, inline="always")
def momentum_output(jp, dq, st, out):
    """The stiction output stage; returns the per-joint corrections made on release (the caller moves its
    torque state by them)."""
    return stiction_hold(jp, dq, st[M_HOLD:M_HOLD + HOLD_SIZE], out)


@njit(cache=True, nogil=True, inline="always")
def momentum_variance_into(M, s_dq2, R):
    """Variance of the measured momentum from the velocity noise, per joint:
    ``R_j = sum_k M_jk^2 sigma_dq_k^2`` (the cross-covariances are not used)."""
    for j in range(N3):
        R[j] = M[j, 0] ** 2 * s_dq2[0] + M[j, 1] ** 2 * s_dq2[1] + M[j, 2] ** 2 * s_dq2[2]


def _sigma(name, v, default):
    a = np.full(3, default, dtype=float) if v is None else np.broadcast_to(np.asarray(v, dtype=float), (3,)).copy()
    if not np.all(np.isfinite(a)) or np.any(a < 0):
        raise ValueError(f"{name} = {v!r}: must be finite and >= 0")
    return a


def white_noise_sigma(x, where=None) -> np.ndarray:
    """Per-column std of the white noise on smooth signals ``x`` (N, k) sampled fast: the second difference of
    a smooth signal is almost only noise, and for white noise ``var(x[k+1] - 2 x[k] + x[k-1]) = 6 sigma^2``; a
    robust (median absolute deviation) spread, so that a few jumps do not count.  ``where`` (N, k) bool: only
    the second differences of samples where it is true with both neighbours (0 for a column with none)."""
    x = np.asarray(x, dtype=float)
    if x.shape[0] < 4:
        return np.zeros(x.shape[1])
    d2 = x[2:] - 2.0 * x[1:-1] + x[:-2]
    if where is None:
        mad = np.median(np.abs(d2 - np.median(d2, axis=0)), axis=0)
        return 1.4826 * mad / np.sqrt(6.0)
    w = np.asarray(where, dtype=bool)
    ok = w[2:] & w[1:-1] & w[:-2]
    out = np.zeros(x.shape[1])
    for j in range(x.shape[1]):
        d = d2[ok[:, j], j]
        if d.size:
            out[j] = 1.4826 * np.median(np.abs(d - np.median(d))) / np.sqrt(6.0)
    return out


def sensor_noise(recording) -> dict:
    """Standard deviation of the white noise on q [rad] and dq [rad/s], per joint, measured from a recording
    (:func:`white_noise_sigma`); ``None`` for a missing channel or a log shorter than 5 samples."""
    out = {}
    for name in ("q", "dq"):
        x = getattr(recording, name)
        out[name] = None if x is None or len(x) < 5 else white_noise_sigma(x).tolist()
    return out


def _signals(recording):
    from .estimators import _signals as checked  # one rule for every estimator: (N, 3) channels of one length

    return checked(recording)


class MomentumEstimator:
    """Base of the momentum observers: the model, the angle filter and the sensor noise, a compiled
    ``_kernel`` (one sample: the input stage :func:`momentum_input_into`, then the method's update) and
    ``_batch`` (the same update over the input stage of every sample, :meth:`inputs`), so that ``run`` and
    repeated ``step`` agree exactly.  The input stage is most of an observer's cost and depends only on the
    model, the sensor noise and the log: observers with the same :meth:`input_key` share it
    (:func:`llrr.estimators.registry.run_all`).

    Subclasses set ``method``, ``STATE`` (their own state size) and ``_kernel``/``_batch``, and build
    ``self.par`` (their parameter vector) in ``__init__`` before calling :meth:`reset`.  Each method's module
    writes its own five-line batch loop: one generic loop taking the step kernel as an argument is not cached
    by numba (a function-typed argument recompiles it in every process, measured), which would cost every
    Dask worker and every ``llrr`` command a compilation.
    """

    method = "momentum"
    STATE = 0
    #: the kernel of a sample whose inputs are interpolated (:meth:`step_interpolated`); ``None``: the plain step
    _kernel_interpolated = None

    def __init__(self, model: RobotModel, sample_period: float = 1e-3, sigma_q=None, sigma_dq=None,
                 angle_filter: bool = True):
        from .estimators import _model, _period

        self.model = _model(model)
        self.chi, self._jp = self.model.kernel_arrays()
        self.sample_period = _period(sample_period)
        self.sigma_q = _sigma("sigma_q", sigma_q, DEFAULT_SIGMA_Q)
        self.sigma_dq = _sigma("sigma_dq", sigma_dq, DEFAULT_SIGMA_DQ)
        self.angle_filter = bool(angle_filter)
        dt = self.sample_period
        self.af = np.empty(AF_PAR)
        self.af[AP_R:AP_R + N3] = self.sigma_q ** 2
        self.af[AP_Q:AP_Q + N3] = (dt * self.sigma_dq) ** 2
        self.af[AP_K_MIN] = dt / ANGLE_TAU_MAX_S
        self.af[AP_ON] = 1.0 if self.angle_filter else 0.0
        self._v = np.zeros(V_SIZE)
        self._M = np.zeros((3, 3))

    def settings(self) -> dict:
        return {"sigma_q": self.sigma_q.tolist(), "sigma_dq": self.sigma_dq.tolist(),
                "angle_filter": self.angle_filter}

    def _initial_state(self) -> np.ndarray:
        return np.zeros(AF_SIZE + self.STATE)

    def reset(self) -> None:
        """Forget every sample; ``state`` is zeroed in place (:class:`llrr.OnlineEstimator` reads the KF's variances
        from it)."""
        st = getattr(self, "state", None)
        if st is None:
            self.state = self._initial_state()
        else:
            st[:] = 0.0
        self.estimate = np.zeros(3)

    def step(self, q, dq, tau_a) -> np.ndarray:
        """One sample; returns ``self.estimate`` (overwritten at the next step)."""
        self._kernel(self.chi, self._jp, self.af, self.par, self.state, q, dq, tau_a, self.sample_period,
                     self._M, self._v, self.estimate)
        return self.estimate

    def step_interpolated(self, q, dq, tau_a, tau_var) -> np.ndarray:
        """One sample whose inputs were not measured but interpolated between two measured samples (a lost
        packet, a slower sender: :class:`llrr.OnlineEstimator`); ``tau_var`` (3,) is the variance [(N m)^2] of
        the error of ``tau_a``.  The method's own treatment (docs/estimators.md, "Interpolated samples"), else
        the plain :meth:`step`."""
        if self._kernel_interpolated is None:
            return self.step(q, dq, tau_a)
        self._kernel_interpolated(self.chi, self._jp, self.af, self.par, self.state, q, dq, tau_a, tau_var,
                                  self.sample_period, self._M, self._v, self.estimate)
        return self.estimate

    def input_key(self) -> tuple:
        """What the input stage depends on besides the log: observers with the same key (GMO, KF and STO on
        one calibrated model) compute the same inputs, which :func:`llrr.estimators.registry.run_all` shares."""
        return ("momentum", self.chi.tobytes(), self._jp.tobytes(), self.af.tobytes(), self.sample_period)

    def inputs(self, recording) -> np.ndarray:
        """The input stage of every sample of ``recording`` (n, INPUT_SIZE), from a fresh state."""
        q, dq, tau = _signals(recording)
        X = np.empty((q.shape[0], INPUT_SIZE))
        momentum_inputs_batch(self.chi, self._jp, self.af, self._initial_state(), q, dq, tau, self.sample_period,
                              np.zeros((N3, N3)), np.zeros(V_SIZE), X)
        return X

    def run(self, recording, calibration=None, *, inputs: np.ndarray | None = None) -> EstimateResult:
        """The whole log from a fresh state; ``calibration`` is the interface's: these observers are built on a
        calibrated model (:func:`llrr.estimators.calibrated_model`) and take none here.  ``inputs``:
        :meth:`inputs` of this log from an observer with the same :meth:`input_key` (else computed here)."""
        from .estimators import _check_dt, valid_samples

        q, dq, tau = _signals(recording)
        _check_dt(recording, self.sample_period)
        X = self.inputs(recording) if inputs is None else inputs
        if X.shape != (q.shape[0], INPUT_SIZE):
            raise ValueError(f"inputs {X.shape}: expected ({q.shape[0]}, {INPUT_SIZE}) for this recording")
        out = np.empty((q.shape[0], 3))
        self._batch(self._jp, self.par, self._initial_state(), dq, self.sample_period, X, np.zeros((N3, N3)),
                    np.zeros(V_SIZE), out)
        return EstimateResult(self.method, np.asarray(recording.time), out,
                              valid_samples(recording, out, self.model.saturation), self.chi.copy(),
                              {"settings": self.settings()})
