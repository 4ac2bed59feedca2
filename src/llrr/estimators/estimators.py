"""The four interaction-torque estimators and the online calibrator.

Each estimator is an object with state; it is used either

* streaming, ``est.step(q, dq, tau_a)`` once per sample (a 1 kHz loop), or
* batch, ``est.run(recording)`` over a whole log (fresh state; the streaming
  state is left untouched).

Both paths call the same compiled step kernel, so they agree exactly.  Every
estimator takes one :class:`~llrr.model.RobotModel` (rigid body, armature,
friction); the kernels get its flat arrays, built once.

==========  ============================================================  =========
method      estimate                                                      equations
==========  ============================================================  =========
ID          M(chi0) ddq + C + G + F(dq) - tau_a, ddq by differentiation   2
NDO         disturbance observer with L = Y M^-1, p = Y dq, Y = X^-1      6-8
IID         calibrate chi_hat (Riani), then ID with chi_hat              20-21
INDO        calibrate chi_hat (Riani), then NDO with chi_hat             22-23
==========  ============================================================  =========
"""

from __future__ import annotations

import numpy as np

from .._jit import loop_jit
from ..model import RobotModel
from ..dynamics import N3, N_BASE
from .kernels import (
    ACC_SIZE, CAL_CHI, CAL_GAMMA, CAL_P, CAL_R_SIZE, CAL_SIZE, FST_SIZE, NDO_SIZE, PAIR_SIZE, RAW, Z_STARTED, Z_Z,
    cal_batch, cal_step, id_batch, id_step, ndo_batch, ndo_step,
)
from .registry import MethodSpec, make_estimator, register
from .results import CalibrationResult, EstimateResult

__all__ = [
    "InverseDynamicsEstimator",
    "DisturbanceObserver",
    "OnlineCalibrator",
    "TwoPhaseEstimator",
    "IID",
    "INDO",
    "PAPER_X",
    "PAPER_ALPHA",
    "PAPER_K0",
    "make_estimator",
    "calibrated_model",
    "noise_options",
    "session_noise_options",
    "valid_samples",
    "WARMUP_S",
]

#: NDO design of Section 6.4 (errata E9): X = 0.0028 I, so Y = X^-1 ~ 357 I.
PAPER_X = 0.0028
#: calibration design of Section 6.3: alpha = 1, K0 = 0.0212 I9.
PAPER_ALPHA = 1.0
PAPER_K0 = 0.0212


def _model(model) -> RobotModel:
    if not isinstance(model, RobotModel):
        hint = " (the model of any robot: make_estimator(method, chain_model) builds a method's n-joint version)" \
            if type(model).__name__ == "ChainModel" else ""
        raise TypeError(f"model: expected a llrr.RobotModel (e.g. RobotModel.from_parameters(p)), got "
                        f"{type(model).__name__}{hint}")
    return model


def _vec(name, v, n=3):
    a = np.ascontiguousarray(v, dtype=float)
    if a.shape != (n,):
        raise ValueError(f"{name}: expected shape ({n},), got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name}: must be finite, got {a}")
    return a


def observer_gain(Y) -> np.ndarray:
    """The NDO gain Y = X^-1 as a contiguous SPD 3x3 matrix (a positive scalar means Y I)."""
    Y = np.asarray(Y, dtype=float)
    Y = Y * np.eye(3) if Y.ndim == 0 else Y
    if Y.shape != (3, 3) or not np.all(np.isfinite(Y)) or not np.allclose(Y, Y.T) \
            or np.linalg.eigvalsh(Y).min() <= 0:
        raise ValueError("Y must be a positive scalar or a symmetric positive definite 3x3 matrix")
    return np.ascontiguousarray(Y)


def _period(v) -> float:
    if not v > 0:
        raise ValueError(f"sample_period = {v}: must be > 0 s")
    return float(v)


def butterworth2(cutoff_hz, dt, name="cutoff_hz") -> np.ndarray:
    """Biquad coefficients [b0, b1, b2, a1, a2] of a 2nd-order Butterworth low-pass.

    ``None`` gives the identity filter (raw signal).  Designed with
    :func:`scipy.signal.butter` (bilinear transform with pre-warping).
    """
    if cutoff_hz is None:
        return RAW.copy()
    nyq = 0.5 / dt
    if not 0 < cutoff_hz < nyq:
        raise ValueError(f"{name} = {cutoff_hz}: must be in (0, {nyq:g}) Hz, or None for no filter")
    from scipy.signal import butter

    b, a = butter(2, cutoff_hz, fs=1.0 / dt)
    return np.array([b[0], b[1], b[2], a[1], a[2]])


def _signals(recording, n_joints: int = 3, model_name: str = "the paper's chain"):
    """q, dq, tau_a of a recording as contiguous (N, n) float arrays of one length, n = ``n_joints`` the model's
    joint count (the compiled loops do not check their indices, so a log whose channels differ in length or whose
    joint count is not the model's is refused here)."""
    q = np.ascontiguousarray(recording.q, dtype=float)
    dq = recording.dq
    if dq is None:
        raise ValueError("recording has no joint velocity dq; differentiate q when loading it (llrr.io.load_recording)")
    dq = np.ascontiguousarray(dq, dtype=float)
    tau = np.ascontiguousarray(recording.tau_a, dtype=float)
    n = np.asarray(recording.time).shape[0]
    for name, x in (("q", q), ("dq", dq), ("tau_a", tau)):
        if x.ndim == 2 and x.shape[0] == n and x.shape[1] != n_joints:
            raise ValueError(f"recording {name} has {x.shape[1]} joint columns, but the model ({model_name}) has "
                             f"{n_joints} joints: a log of another robot")
        if x.shape != (n, n_joints):
            raise ValueError(f"recording {name} has shape {x.shape}; expected ({n}, {n_joints}) like its {n} time "
                             "stamps")
    return q, dq, tau


def _check_dt(recording, dt):
    rec_dt = recording.sample_period
    if np.isfinite(rec_dt) and abs(rec_dt - dt) > 1e-6 * dt:
        raise ValueError(f"recording sample period {rec_dt} s differs from the estimator's {dt} s")


#: one warm-up rule for batch runs and the streaming OnlineEstimator: the estimate of the first WARMUP_S
#: seconds of a log (and after a gap, in streaming) is not shown while the observer converges [s].
#: The paper's NDO has a time constant of up to M11 / Y = 16.5 / 357 = 46 ms at the hip: 0.25 s is 5 of them
#: (the estimate then within 1 % of a step)
WARMUP_S = 0.25


#: an interaction torque beyond this multiple of the actuator limits is not physical: the robot could not
#: have held the patient (it would be back-driven); such an estimate is invalid
PHYSICAL_BOUND = 1.5


def valid_samples(recording, tau_hat, saturation=None) -> np.ndarray:
    """Which estimates may be shown: finite, within the physical bound, measured (not interpolated), after
    the warm-up."""
    t = np.ascontiguousarray(recording.time, dtype=float)
    n = t.shape[0]
    m = np.shape(tau_hat)[1] if np.ndim(tau_hat) == 2 else 3  # joints
    bound = np.full(m, np.inf) if saturation is None else \
        np.broadcast_to(PHYSICAL_BOUND * np.asarray(saturation, dtype=float), (m,)).copy()
    interp = getattr(recording, "interpolated", None)
    interp = np.zeros(0, dtype=np.bool_) if interp is None else np.ascontiguousarray(interp, dtype=np.bool_)
    tau_hat = np.ascontiguousarray(tau_hat, dtype=float)
    if tau_hat.shape != (n, m) or interp.shape not in ((0,), (n,)):
        raise ValueError(f"tau_hat {tau_hat.shape} and interpolated {interp.shape} must be ({n}, {m}) and ({n},) "
                         f"like the {n} time stamps")
    ok = np.empty(n, dtype=np.bool_)
    _valid_into(t, tau_hat, bound, WARMUP_S, interp, ok)
    return ok


@loop_jit
def _valid_into(t, tau_hat, bound, warmup, interp, ok):
    """The rule of :func:`valid_samples` in one compiled pass (every method, every session checks it)."""
    if t.shape[0] == 0:
        return
    start = t[0] + warmup
    for k in range(t.shape[0]):
        good = t[k] >= start and not (interp.shape[0] > 0 and interp[k])
        for j in range(tau_hat.shape[1]):
            x = tau_hat[k, j]
            if not (np.isfinite(x) and abs(x) <= bound[j]):
                good = False
        ok[k] = good


def _prepare(recording, dt):
    """Validated signals of a recording and an output buffer: q, dq, tau_a, out (N, 3)."""
    q, dq, tau = _signals(recording)
    _check_dt(recording, dt)
    return q, dq, tau, np.empty((q.shape[0], 3))


class InverseDynamicsEstimator:
    r"""Saadatzi's inverse-dynamics estimator (eq. 2, consistent form, errata E6).

    .. math:: \hat\tau_{int} = \hat M(\chi, q)\ddot q + \hat C(\chi, q, \dot q) + \hat G(\chi, q) + F_v\dot q - \tau_a

    with :math:`\ddot q` the backward difference of the measured :math:`\dot q`
    (raw, as in the paper; ``accel_cutoff_hz`` adds a 2nd-order Butterworth low-pass).

    Parameters
    ----------
    model : RobotModel used (nominal for ID, calibrated for IID)
    sample_period : float [s]
    accel_cutoff_hz : float or None
    """

    method = "ID"

    def __init__(self, model: RobotModel, sample_period: float = 1e-3, accel_cutoff_hz: float | None = None):
        self.model = _model(model)
        self.chi, self._jp = self.model.kernel_arrays()
        self.sample_period = _period(sample_period)
        self.accel_cutoff_hz = accel_cutoff_hz
        self._lp = butterworth2(accel_cutoff_hz, self.sample_period, "accel_cutoff_hz")
        self._M = np.empty((3, 3))
        self._h = np.empty(3)
        self.reset()

    def reset(self) -> None:
        """Forget all samples seen."""
        self.acc_state = np.zeros(ACC_SIZE)
        self.ddq = np.zeros(3)  # last acceleration used [rad/s^2]
        self.estimate = np.zeros(3)  # last tau_int_hat [N m]

    def step(self, q, dq, tau_a) -> np.ndarray:
        """One sample; returns ``self.estimate`` (overwritten at the next step)."""
        id_step(self.chi, self._jp, q, dq, tau_a, self.acc_state, self.sample_period, self._lp,
                self._M, self._h, self.ddq, self.estimate)
        return self.estimate

    def run(self, recording, calibration=None) -> EstimateResult:
        """The whole log from a fresh state (``calibration``: the interface's; a nominal-model method ignores it)."""
        q, dq, tau, out = _prepare(recording, self.sample_period)
        n = q.shape[0]
        ddq = np.empty((n, 3))
        id_batch(self.chi, self._jp, q, dq, tau, np.zeros(ACC_SIZE), self.sample_period, self._lp, np.empty((3, 3)),
                 np.empty(3), out, ddq)
        return EstimateResult(self.method, np.asarray(recording.time), out,
                              valid_samples(recording, out, self.model.saturation), self.chi.copy(), {"ddq": ddq})


class DisturbanceObserver:
    r"""Saadatzi's / Mohammadi's nonlinear disturbance observer (eqs. 6-8).

    Observer gain :math:`L = Y\hat M^{-1}(q)` and :math:`p = Y\dot q` with
    :math:`Y = X^{-1}` symmetric positive definite (from the LMI of eq. 25), so that
    :math:`\dot{\hat\tau}_{int} = L(\tau_{int} - \hat\tau_{int})`: for a constant
    disturbance and inertia the error decays with the rates of :math:`Y\hat M^{-1}`.
    Discretised by backward Euler, stable at any gain (errata E10).

    Parameters
    ----------
    model : RobotModel used
    Y : (3, 3) or float, default ``1 / 0.0028`` (paper's X = 0.0028 I)
    sample_period : float [s]
    """

    method = "NDO"

    def __init__(self, model: RobotModel, Y=1.0 / PAPER_X, sample_period: float = 1e-3):
        self.model = _model(model)
        self.chi, self._jp = self.model.kernel_arrays()
        self.Y = observer_gain(Y)
        self.sample_period = _period(sample_period)
        self._M = np.empty((3, 3))
        self._h = np.empty(3)
        self._r = np.empty(3)
        self._w = np.empty(3)
        self.reset()

    def reset(self, z0=None) -> None:
        """Observer state z = tau_int_hat - Y dq; by default the first sample sets it so that the estimate
        starts at 0; ``z0`` gives it instead."""
        self.z = np.zeros(NDO_SIZE)
        if z0 is not None:
            self.z[Z_Z:Z_Z + N3] = _vec("z0", z0)
            self.z[Z_STARTED] = 1.0
        self.estimate = np.zeros(3)

    def step(self, q, dq, tau_a) -> np.ndarray:
        ndo_step(self.chi, self._jp, self.Y, q, dq, tau_a, self.z, self.sample_period,
                 self._M, self._h, self._r, self._w, self.estimate)
        return self.estimate

    def run(self, recording, calibration=None) -> EstimateResult:
        """The whole log from a fresh state (``calibration``: the interface's; a nominal-model method ignores it)."""
        q, dq, tau, out = _prepare(recording, self.sample_period)
        n = q.shape[0]
        ndo_batch(self.chi, self._jp, self.Y, q, dq, tau, np.zeros(NDO_SIZE), self.sample_period, np.empty((3, 3)),
                  np.empty(3), np.empty(3), np.empty(3), out)
        return EstimateResult(self.method, np.asarray(recording.time), out,
                              valid_samples(recording, out, self.model.saturation), self.chi.copy(),
                              {"Y": self.Y.copy()})


class OnlineCalibrator:
    r"""Riani's online parameter estimator (eq. 17, corrected), the calibration phase.

    .. math::
        \dot{\hat\Gamma} = W\hat\chi + \tfrac\alpha2(\Gamma - \hat\Gamma),\quad
        \dot{\hat\chi} = KW^T(\Gamma - \hat\Gamma) + KW^T(\tau - W\hat\chi),\quad
        \dot K = -2KW^TWK + \alpha K

    with :math:`\Gamma = \int\tau\,dt`, :math:`\tau = \tau_a - F_v\dot q` (subject relaxed).
    K is propagated in information form :math:`P = K^{-1}` (errata E8) with a floor
    ``P >= 1/k_max`` so that K stays symmetric positive definite and bounded.

    Parameters
    ----------
    model : RobotModel, the nominal model: its chi is the initial estimate (e.g. eq. 30),
        its friction is known and subtracted
    sample_period : float [s]
    alpha : float, default 1 (Section 6.3)
    K0 : float or (9, 9), default 0.0212 I (Section 6.3)
    k_max : float, default 1e3; ``inf`` gives the paper's unbounded K
    filter_hz : float or None, default 2
        Cut-off of the 2nd-order Butterworth low-pass applied in parallel to W and
        tau (errata E12b); ``None`` uses the raw differentiated acceleration.
    pairing : {"midpoint", "backward"}
        How a regression row is formed from the samples (errata E12c): the held
        torque of sample k with the forward difference of dq over [t_k, t_k+1] at
        the midpoint state (default, one sample of delay), or the paper-literal
        backward difference at sample k.
    history_every : int, samples between stored chi_hat (Fig. 4)
    """

    def __init__(self, model: RobotModel, sample_period: float = 1e-3, alpha: float = PAPER_ALPHA,
                 K0=PAPER_K0, k_max: float = 1e3, filter_hz: float | None = 2.0, pairing: str = "midpoint",
                 history_every: int = 10):
        self.model = _model(model)
        self.chi0 = np.array(self.model.chi)
        self._jp = self.model.kernel_arrays()[1]
        if not alpha > 0:
            raise ValueError(f"alpha = {alpha}: must be > 0")
        _period(sample_period)
        if not k_max > 0:
            raise ValueError(f"k_max = {k_max}: must be > 0 (inf for no bound)")
        K0 = np.asarray(K0, dtype=float)
        K0 = K0 * np.eye(9) if K0.ndim == 0 else K0
        if K0.shape != (9, 9) or not np.allclose(K0, K0.T) or np.linalg.eigvalsh(K0).min() <= 0:
            raise ValueError("K0 must be a positive scalar or a symmetric positive definite 9x9 matrix")
        self.K0 = K0
        self.alpha = float(alpha)
        self.k_max = float(k_max)
        self.sample_period = float(sample_period)
        self.filter_hz = filter_hz
        if pairing not in ("midpoint", "backward"):
            raise ValueError(f"pairing = {pairing!r}: allowed 'midpoint' or 'backward'")
        self.pairing = pairing
        self._midpoint = pairing == "midpoint"
        self.history_every = int(history_every)
        self._lp = butterworth2(filter_hz, self.sample_period, "filter_hz")
        self._decay = float(np.exp(-self.alpha * self.sample_period))
        self._p_min = 0.0 if not np.isfinite(self.k_max) else 1.0 / self.k_max
        self._W = np.empty((N3, N_BASE))
        self._ddq = np.empty(3)
        self._r = np.empty(CAL_R_SIZE)
        self._g = np.empty(N3)
        self._L = np.zeros((N_BASE, N_BASE))
        self._x = np.empty(N_BASE)
        self.reset()

    def settings(self) -> dict:
        return {"method": "online", "alpha": self.alpha, "K0": self.K0.tolist(), "k_max": self.k_max, "sample_period_s": self.sample_period,
                "filter_hz": self.filter_hz, "pairing": self.pairing}

    def _initial_state(self) -> np.ndarray:
        s = np.zeros(CAL_SIZE)
        s[CAL_CHI:CAL_CHI + N_BASE] = self.chi0
        s[CAL_P:CAL_P + N_BASE * N_BASE] = np.linalg.inv(self.K0).ravel()
        return s

    def reset(self) -> None:
        self.state = self._initial_state()
        self.pair_state = np.zeros(PAIR_SIZE)
        self.filter_state = np.zeros(FST_SIZE)
        self.gram = np.zeros((9, 9))
        self.n_samples = 0

    def mark_discontinuity(self) -> None:
        """The next sample does not follow the previous one (a gap, a new log).

        Restarts the sample pairing and the regression filters; chi_hat, K and
        Gamma~ are kept.
        """
        self.pair_state[:] = 0.0
        self.filter_state[:] = 0.0

    @property
    def chi_hat(self) -> np.ndarray:
        """Current estimate (a view into the state)."""
        return self.state[CAL_CHI:CAL_CHI + N_BASE]

    @property
    def K(self) -> np.ndarray:
        """Current gain K = P^-1 (computed on request)."""
        return np.linalg.inv(self.state[CAL_P:CAL_P + N_BASE * N_BASE].reshape(N_BASE, N_BASE))

    @property
    def gamma_tilde(self) -> np.ndarray:
        return self.state[CAL_GAMMA:CAL_GAMMA + N3]

    def step(self, q, dq, tau_a) -> np.ndarray:
        cal_step(self.state, self._jp, q, dq, tau_a, self.pair_state, self.sample_period, self._lp,
                 self.filter_state, self.alpha, self._decay, self._p_min, self._midpoint, self._W, self._ddq, self._r, self._g, self._L, self._x,
                 self.gram)
        self.n_samples += 1
        return self.chi_hat

    def run(self, recording, chi_true=None, tolerance: float = 0.02) -> CalibrationResult:
        """Calibrate on a whole recording (subject relaxed) and summarise."""
        q, dq, tau = _signals(recording)
        _check_dt(recording, self.sample_period)
        n = q.shape[0]
        state = self._initial_state()
        gram = np.zeros((9, 9))
        every = max(1, self.history_every)
        hist = np.empty(((n + every - 1) // every, 9))
        cal_batch(state, self._jp, q, dq, tau, np.zeros(PAIR_SIZE), self.sample_period, self._lp,
                  np.zeros(FST_SIZE), self.alpha, self._decay, self._p_min, self._midpoint, gram, hist, every,
                  np.empty((N3, N_BASE)), np.empty(N3), np.empty(CAL_R_SIZE), np.empty(N3), np.zeros((N_BASE, N_BASE)),
                  np.empty(N_BASE))
        if chi_true is None and recording.metadata.get("chi_true") is not None:
            chi_true = recording.metadata["chi_true"]
        t_hist = np.asarray(recording.time)[::every][: hist.shape[0]]
        return summarise_calibration(self, state[CAL_CHI:CAL_CHI + N_BASE].copy(), t_hist, hist, gram, chi_true, tolerance,
                                     recording.metadata, _measured_noise(recording))


def _measured_noise(recording):
    """The sensors' noise measured from a calibration log where the joints move
    (:func:`llrr.estimators.plausibility.moving_noise`), recorded with the calibration for the observers that weigh
    it (llrr.estimators.momentum)."""
    from .plausibility import moving_noise

    dq = getattr(recording, "dq", None)
    if dq is None or len(recording.q) < 5:
        return None
    m = moving_noise(recording.time, recording.q, dq)
    return {"sigma_q": stored_noise(m["sigma_q"]), "sigma_dq": stored_noise(m["sigma_dq"])}


#: the smallest noise a calibration stores [rad, rad/s]: below any encoder's resolution; a log without any noise
#: (a noise-free simulation of a joint at rest) would otherwise store 0, which no calibration file may hold
NOISE_FLOOR = 1e-12


def stored_noise(sigma) -> list:
    return [max(float(x), NOISE_FLOOR) for x in sigma]


def noise_options(cal: CalibrationResult | None) -> dict:
    """``sigma_q``/``sigma_dq`` options from a calibration's recorded sensor noise (empty if none)."""
    sn = None if cal is None else cal.metadata.get("sensor_noise")
    if not sn or sn.get("sigma_q") is None or sn.get("sigma_dq") is None:
        return {}
    return {"sigma_q": list(sn["sigma_q"]), "sigma_dq": list(sn["sigma_dq"])}


def session_noise_options(cal: CalibrationResult | None, recording, joint_names=("hip", "knee", "ankle")) \
        -> tuple[dict, str | None]:
    """The sensor noise the momentum observers use on ``recording``: the calibration's (:func:`noise_options`) when
    the session's own, measured where its joints move, agrees within
    :data:`llrr.estimators.plausibility.NOISE_FACTOR` (3x) on every channel and joint; else the session's, with a
    warning that says so (the observers must not weigh the data with a noise the data contradict).  Returns
    ``(options, warning or None)``."""
    from .plausibility import NOISE_FACTOR, moving_noise

    opts = noise_options(cal)
    if recording.dq is None or len(recording.q) < 5:
        return opts, None
    m = moving_noise(recording.time, recording.q, recording.dq)
    mine = {"sigma_q": stored_noise(m["sigma_q"]), "sigma_dq": stored_noise(m["sigma_dq"])}
    if not opts:
        return mine, None
    worst, where = 1.0, ""
    for k in ("sigma_q", "sigma_dq"):
        if len(opts[k]) != len(mine[k]):
            raise ValueError(f"the calibration's {k} has {len(opts[k])} joints, the session {len(mine[k])}")
        for j in range(len(mine[k])):
            a, b = float(opts[k][j]), float(mine[k][j])
            r = max(a, b) / max(min(a, b), NOISE_FLOOR)
            if r > worst:
                worst, where = r, f"{k} of the {joint_names[j]}: {b:.3g} in the session, {a:.3g} in " \
                                  "the calibration log"
    if worst <= NOISE_FACTOR:
        return opts, None
    fmt = lambda v: "/".join(f"{x:.3g}" for x in v)  # noqa: E731
    return mine, (f"the session's sensor noise differs from the calibration log's by {worst:.3g}x ({where}): the "
                  f"observer uses the session's, measured on it (sigma_q {fmt(mine['sigma_q'])} rad, sigma_dq "
                  f"{fmt(mine['sigma_dq'])} rad/s); a calibration is best made with the sensors of the session")


def calibrated_model(cal: CalibrationResult, nominal: RobotModel | None = None) -> RobotModel:
    """The model a calibration gives: its identified model (batch calibration), or chi_hat with the
    nominal model's friction (online calibration; ``nominal`` defaults to the calibration's own record)."""
    m = getattr(cal, "model", None)
    if isinstance(m, dict):
        m = RobotModel.from_dict(m)
    if isinstance(m, RobotModel):
        return m
    if nominal is None:
        from ..parameters import Parameters
        from .results import CalibrationFileError

        p = cal.metadata.get("nominal_parameters")
        if not p:
            raise CalibrationFileError("the calibration has neither a model nor its nominal parameters")
        nominal = RobotModel.from_parameters(Parameters.from_dict(p))
    return nominal.replace(chi=np.asarray(cal.chi_hat, dtype=float))


def condition_number_from_gram(gram) -> float:
    """kappa_2 of a stacked matrix A from its Gram matrix A^T A: sqrt(l_max / l_min)."""
    ev = np.linalg.eigvalsh(np.asarray(gram))
    if ev[0] <= 0:
        return float("inf")
    return float(np.sqrt(ev[-1] / ev[0]))


def convergence_times(t, history, reference, tolerance):
    """Per column: first time after which |h - ref| <= tol |ref| holds until the end (NaN if never)."""
    out = np.full(history.shape[1], np.nan)
    for i in range(history.shape[1]):
        ok = np.abs(history[:, i] - reference[i]) <= tolerance * abs(reference[i])
        if ok[-1]:
            bad = np.flatnonzero(~ok)
            out[i] = t[0] if bad.size == 0 else t[min(bad[-1] + 1, len(t) - 1)]
    return out


def summarise_calibration(cal: OnlineCalibrator, chi_hat, t_hist, hist, gram, chi_true, tolerance, metadata,
                          sensor_noise_of=None):
    chi_true = None if chi_true is None else np.asarray(chi_true, dtype=float)
    ref = chi_true if chi_true is not None else chi_hat
    meta = {k: metadata[k] for k in ("subject", "true_parameters", "nominal_parameters", "seed", "llrr_version",
                                     "robot", "source") if k in metadata}
    if sensor_noise_of is not None:
        meta["sensor_noise"] = sensor_noise_of
    return CalibrationResult(
        chi_initial=cal.chi0.copy(),
        chi_hat=chi_hat,
        chi_true=chi_true,
        time_history=t_hist,
        chi_history=hist,
        convergence_time_s=convergence_times(t_hist, hist, ref, tolerance),
        condition_number=condition_number_from_gram(gram),
        tolerance=tolerance,
        settings=cal.settings(),
        metadata=meta,
    )


class TwoPhaseEstimator:
    """IID / INDO: calibrate chi_hat first (subject relaxed), then estimate with it.

    Streaming: the first ``calibration_samples`` calls of :meth:`step` feed the
    calibrator (the estimate is NaN and :attr:`valid` False); the estimator is
    then built from chi_hat and every further call returns its estimate.

    Batch: :meth:`run` with ``calibration`` a calibration recording (calibrated
    here), a :class:`CalibrationResult` (one calibration per user, requirement
    13) or ``None`` (the first ``calibration_samples`` of ``recording`` are the
    calibration phase).
    """

    method = "two-phase"
    estimator_class: type = InverseDynamicsEstimator

    def __init__(self, model: RobotModel, sample_period: float = 1e-3, calibration_duration: float = 30.0,
                 calibrator_options: dict | None = None, estimator_options: dict | None = None):
        self.model = _model(model)
        self.chi0 = np.array(self.model.chi)
        self.sample_period = float(sample_period)
        self.calibration_samples = int(round(calibration_duration / sample_period))
        self.calibrator_options = dict(calibrator_options or {})
        self.estimator_options = dict(estimator_options or {})
        self.calibrator = OnlineCalibrator(self.model, self.sample_period, **self.calibrator_options)
        self._bound = (PHYSICAL_BOUND * np.asarray(self.model.saturation, dtype=float)).tolist()
        self.reset()

    def reset(self) -> None:
        self.calibrator.reset()
        self.estimator = None
        self.n_samples = 0
        self.valid = False
        self.estimate = np.full(3, np.nan)

    def _estimator_for(self, model: RobotModel):
        return self.estimator_class(model, sample_period=self.sample_period, **self.estimator_options)

    def calibrated_model(self, cal: CalibrationResult) -> RobotModel:
        return calibrated_model(cal, self.model)

    @property
    def phase(self) -> str:
        return "calibration" if self.estimator is None else "estimation"

    def step(self, q, dq, tau_a) -> np.ndarray:
        if self.estimator is None:
            self.calibrator.step(q, dq, tau_a)
            self.n_samples += 1
            if self.n_samples >= self.calibration_samples:
                self.estimator = self._estimator_for(self.model.replace(chi=self.calibrator.chi_hat.copy()))
            return self.estimate
        self.n_samples += 1
        self.estimate = self.estimator.step(q, dq, tau_a)
        # the batch rules, sample by sample: after the warm-up, finite and within the physical bound
        e, bd = self.estimate, self._bound
        self.valid = (self.n_samples - self.calibration_samples) * self.sample_period >= WARMUP_S and \
            abs(e[0]) <= bd[0] and abs(e[1]) <= bd[1] and abs(e[2]) <= bd[2]
        return self.estimate

    def run(self, recording, calibration=None) -> EstimateResult:
        from ..simulation.recording import Recording

        if isinstance(calibration, CalibrationResult):
            cal = calibration
            rec = recording
            offset = 0
        elif isinstance(calibration, Recording):
            cal = self.calibrator.run(calibration)
            rec = recording
            offset = 0
        elif calibration is None:
            offset = self.calibration_samples
            if recording.n_samples <= offset:
                raise ValueError(f"recording has {recording.n_samples} samples, fewer than the "
                                 f"{offset} of the calibration phase")
            cal = self.calibrator.run(recording.slice(0, offset))
            rec = recording.slice(offset)
        else:
            raise TypeError("calibration must be a Recording, a CalibrationResult or None")
        est = self._estimator_for(self.calibrated_model(cal)).run(rec)
        if offset:
            n = recording.n_samples
            tau = np.full((n, 3), np.nan)
            tau[offset:] = est.tau_int_hat
            valid = np.zeros(n, bool)
            valid[offset:] = est.valid  # the estimator's own rules: warm-up, bound, interpolated samples
            return EstimateResult(self.method, np.asarray(recording.time), tau, valid, est.chi, est.internals, cal)
        return EstimateResult(self.method, est.time, est.tau_int_hat, est.valid, est.chi, est.internals, cal)


class IID(TwoPhaseEstimator):
    """Identified inverse dynamics: calibration (eq. 20) then ID with chi_hat (eq. 21)."""

    method = "IID"
    estimator_class = InverseDynamicsEstimator


class INDO(TwoPhaseEstimator):
    """Identified NDO: calibration (eq. 22) then the NDO with chi_hat (eq. 23)."""

    method = "INDO"
    estimator_class = DisturbanceObserver


def _id_factory(model, sample_period=1e-3, accel_cutoff_hz=None):
    return InverseDynamicsEstimator(model, sample_period, accel_cutoff_hz)


def _ndo_factory(model, sample_period=1e-3, Y=1.0 / PAPER_X):
    return DisturbanceObserver(model, Y, sample_period)


def _iid_factory(model, sample_period=1e-3, accel_cutoff_hz=None, calibrator_options=None, calibration_duration=30.0):
    return IID(model, sample_period, calibration_duration, calibrator_options, {"accel_cutoff_hz": accel_cutoff_hz})


def _indo_factory(model, sample_period=1e-3, Y=1.0 / PAPER_X, calibrator_options=None, calibration_duration=30.0):
    return INDO(model, sample_period, calibration_duration, calibrator_options, {"Y": Y})


_STATIC = "no dynamics of its own (one backward difference): nothing converges"
#: why the two-phase methods refuse a ChainModel
_TWO_PHASE_NOTE = ("its online calibration (Riani, eq. 17) identifies the paper's nine chi through the planar "
                   "three-joint chain's own regressor (chi-specific); an n-joint model is calibrated offline (a "
                   "batch fit of ChainModel.regressor) and ID, NDO, GMO, KF or STO run on it")
_NDO_NOTE = "exponential convergence of the NDO (Theorem 1, Mohammadi et al.)"
register(MethodSpec("ID", "inverse dynamics on the nominal model (Saadatzi)", "paper eq. 2", _id_factory,
                    model="nominal", convergence="static", convergence_note=_STATIC, paper=True, color="tab:orange",
                    any_robot="llrr.estimators.chain_observers:id_factory"))
register(MethodSpec("IID", "identified inverse dynamics: online calibration, then ID (the paper)",
                    "paper eqs. 20-21", _iid_factory, model="two-phase", convergence="exponential",
                    convergence_note="the calibration converges exponentially (Riani); the ID has no dynamics",
                    paper=True, streaming_method="ID", color="tab:blue", any_robot_note=_TWO_PHASE_NOTE))
register(MethodSpec("NDO", "nonlinear disturbance observer on the nominal model (Saadatzi)", "paper eqs. 6-8",
                    _ndo_factory, model="nominal", convergence="exponential", convergence_note=_NDO_NOTE,
                    paper=True, color="tab:red", any_robot="llrr.estimators.chain_observers:ndo_factory"))
register(MethodSpec("INDO", "identified NDO: online calibration, then the NDO (the paper)", "paper eqs. 22-23",
                    _indo_factory, model="two-phase", convergence="exponential",
                    convergence_note=_NDO_NOTE + "; the calibration exponentially (Riani)", paper=True,
                    streaming_method="NDO", color="tab:green", any_robot_note=_TWO_PHASE_NOTE))
