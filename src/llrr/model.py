r"""One model object for the robot + subject: rigid body, rotor inertia and joint friction.

The model of every controller, plant, calibrator and estimator in llrr::

    tau_a + tau_int = M(chi, q) ddq + C(chi, q, dq) + G(chi, q)      rigid body (eq. 10)
                    + diag(armature) ddq                              rotor inertia
                    + F_v dq + F_c s(dq) + offset                     joint friction

with ``s(dq) = tanh(dq / coulomb_velocity)``, a smooth sign: a model, not a
stiction law (the plants have real stick-slip; docs/conventions.md).  The
model is linear in its identifiable parameters

    theta = [chi (9), armature (3), F_v (3), F_c (3), offset (3)]    (21,)

with the regressor ``Y(q, dq, ddq) = [W | diag(ddq) | diag(dq) | diag(s(dq)) | I]``.
The hip's rotor inertia enters only ``M_11``, exactly like chi_1: its column
equals chi_1's, so it is not separately identifiable and a fit folds it into
chi_1 (:data:`IDENTIFIABLE_GROUPS` leaves it out).

:class:`RobotModel` is frozen; compiled kernels take the two flat arrays of
:meth:`RobotModel.kernel_arrays` (``chi`` (9,) and ``joint`` (JOINT_SIZE,)),
built once.  A new joint term is added here (:func:`joint_torque`, the layout, the regressor
column) and as a momentum-form column in ``estimators/batch_calibration.py``; only the kernels of
this module read the joint array's layout.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np
from numba import njit

from ._jit import loop_jit
from .dynamics import (
    N_BASE, _chi, _coriolis_from_trig, _dM_coefficients, _kinetic_gradient, _mass_from_trig, _states, _trig, base_parameters, trig_from, dynamics_terms_into, regressor, solve_spd3_into,
)
from .parameters import Parameters, ParameterError

__all__ = [
    "RobotModel",
    "JOINT_SIZE",
    "THETA_NAMES",
    "THETA_GROUPS",
    "IDENTIFIABLE_GROUPS",
    "model_terms_into",
    "model_terms_trig_into",
    "model_forward_trig_into",
    "joint_torque",
    "stiction_hold",
    "coulomb_sign_filter",
    "joint_torque_vc",
    "model_terms_vc_into",
    "momentum_terms_vc_into",
    "ModelError",
]

JOINTS = ("hip", "knee", "ankle")
#: layout of the flat joint array of the kernels
J_FV, J_FC, J_OFF, J_ARM, J_VS, J_VH, J_TF = 0, 3, 6, 9, 12, 13, 14
JOINT_SIZE = 15
#: the state of :func:`coulomb_sign_filter` (SIGN_FILTER_SIZE,)
VF_V = 0  # the filtered velocity (3) [rad/s]
VF_STARTED = VF_V + 3  # 1.0 once started
SIGN_FILTER_SIZE = VF_STARTED + 1  # 4
#: the state of :func:`stiction_hold` (HOLD_SIZE,)
H_HELD = 0  # the value a stick holds (3) [N m]
H_STUCK = H_HELD + 3  # 0.0 moving; >= 1.0 held (1 + consecutive fast samples)
HOLD_SIZE = H_STUCK + 3  # 6

THETA_GROUPS = {
    "chi": slice(0, 9),
    "armature": slice(9, 12),
    "viscous": slice(12, 15),
    "coulomb": slice(15, 18),
    "offset": slice(18, 21),
}
N_THETA = 21
THETA_NAMES = (
    [f"chi{i + 1}" for i in range(9)]
    + [f"armature_{j}" for j in JOINTS]
    + [f"viscous_{j}" for j in JOINTS]
    + [f"coulomb_{j}" for j in JOINTS]
    + [f"offset_{j}" for j in JOINTS]
)
THETA_UNITS = (["(eq. 11)"] * 9 + ["kg m^2"] * 3 + ["N m s/rad"] * 3 + ["N m"] * 3 + ["N m"] * 3)
#: the identifiable columns of Y: everything but the hip's armature (folded into chi_1)
IDENTIFIABLE_GROUPS = ("chi", "armature", "viscous", "coulomb", "offset")
UNIDENTIFIABLE = ("armature_hip",)

#: default width of the smooth sign of the Coulomb term [rad/s]
COULOMB_VELOCITY = 1e-3
#: default speed below which a joint with Coulomb friction is taken as stuck by the observers [rad/s]
STICTION_VELOCITY = 0.01
#: time constant of the velocity whose sign the observers give the Coulomb term [s]
COULOMB_SIGN_FILTER_S = 0.03
#: a held joint is released after this many consecutive samples above the stiction velocity
#: (one noisy sample must not release it)
STICK_RELEASE_SAMPLES = 5.0
#: while moving, the value a stick will hold follows the estimate with this factor per sample
#: (an exponential mean over ~20 samples, so that one noisy sample is not frozen for a whole stick)
HOLD_SMOOTHING = 0.05


class ModelError(ParameterError):
    """A model is malformed or physically impossible."""


def _vec3(name, v, *, nonneg=True):
    try:
        a = np.array(v, dtype=float).reshape(-1) if np.ndim(v) else np.full(3, float(v))
    except (TypeError, ValueError, OverflowError):
        raise ModelError(f"{name}: expected 3 numbers (hip, knee, ankle), got {v!r}"[:200]) from None
    if a.shape != (3,):
        raise ModelError(f"{name}: expected 3 numbers (hip, knee, ankle), got {v!r}")
    for i, x in enumerate(a):
        if not np.isfinite(x):
            raise ModelError(f"{name}[{i}] ({JOINTS[i]}) = {x}: must be finite")
        if nonneg and x < 0:
            raise ModelError(f"{name}[{i}] ({JOINTS[i]}) = {x}: must be >= 0")
    a.setflags(write=False)
    return a


# ----------------------------------------------------------------------------
# compiled joint terms: the only place that reads the joint array's layout
# ----------------------------------------------------------------------------
@njit(cache=True, nogil=True, inline="always")
def joint_torque(jp, j, dqj):
    """Friction + offset torque of joint ``j`` at velocity ``dqj`` [N m] (no armature)."""
    return joint_torque_vc(jp, j, dqj, dqj)


@njit(cache=True, nogil=True, inline="always")
def joint_torque_vc(jp, j, dqj, vcj):
    """:func:`joint_torque` with the Coulomb term at the velocity ``vcj`` (an observer's filtered velocity,
    :func:`coulomb_sign_filter`) and the viscous term at ``dqj``."""
    f = jp[J_FV + j] * dqj + jp[J_OFF + j]
    fc = jp[J_FC + j]
    if fc != 0.0:  # the paper's model has none: skip the tanh in the 1 kHz loops
        f += fc * np.tanh(vcj / jp[J_VS])
    return f


@njit(cache=True, nogil=True, inline="always")
def model_terms_into(chi, jp, q, dq, M, h):
    """Whole-model ``M`` (rigid body + armature) into ``M`` and ``C + G + friction + offset`` into ``h``.

    The body of :func:`llrr.dynamics.dynamics_terms_into` written out, with the joint terms
    (:func:`joint_torque`) unrolled and the Coulomb tanh only when the model has Coulomb friction: this
    is the innermost function of every 1 kHz loop, and each call layer and branch in it measured
    about 40 % of its cost (docs/benchmarks.md).
    """
    model_terms_trig_vc_into(chi, jp, _trig(q), dq, dq, M, h)


@njit(cache=True, nogil=True, inline="always")
def model_terms_vc_into(chi, jp, q, dq, vc, M, h):
    """:func:`model_terms_into` with the Coulomb term at the velocity ``vc`` (:func:`joint_torque_vc`)."""
    model_terms_trig_vc_into(chi, jp, _trig(q), dq, vc, M, h)


@njit(cache=True, nogil=True, inline="always")
def model_terms_trig_into(chi, jp, tr, dq, M, h):
    """:func:`model_terms_into` at the angles whose trigonometry ``tr`` is (``llrr.dynamics.trig_from``)."""
    model_terms_trig_vc_into(chi, jp, tr, dq, dq, M, h)


@njit(cache=True, nogil=True, inline="always")
def model_terms_trig_vc_into(chi, jp, tr, dq, vc, M, h):
    """:func:`model_terms_trig_into` with the Coulomb term at the velocity ``vc``."""
    c1, c12, c123, c2, s2, c3, s3, c23, s23 = tr
    _mass_from_trig(chi, c2, c3, c23, M)
    _coriolis_from_trig(chi, s2, s3, s23, dq, h)
    g3 = chi[8] * c123
    g2 = chi[4] * c12 + g3
    h[0] += chi[1] * c1 + g2 + jp[J_FV] * dq[0] + jp[J_OFF]
    h[1] += g2 + jp[J_FV + 1] * dq[1] + jp[J_OFF + 1]
    h[2] += g3 + jp[J_FV + 2] * dq[2] + jp[J_OFF + 2]
    M[0, 0] += jp[J_ARM]
    M[1, 1] += jp[J_ARM + 1]
    M[2, 2] += jp[J_ARM + 2]
    if jp[J_FC] != 0.0 or jp[J_FC + 1] != 0.0 or jp[J_FC + 2] != 0.0:
        vs = jp[J_VS]
        for j in range(3):
            h[j] += jp[J_FC + j] * np.tanh(vc[j] / vs)


@njit(cache=True, nogil=True, inline="always")
def momentum_terms_into(chi, jp, q, dq, M, p, beta):
    """:func:`momentum_terms_vc_into` with the Coulomb term at ``dq``."""
    momentum_terms_vc_into(chi, jp, q, dq, dq, M, p, beta)


@njit(cache=True, nogil=True, inline="always")
def momentum_terms_vc_into(chi, jp, q, dq, vc, M, p, beta):
    r"""Whole-model ``M`` (armature included), the generalized momentum ``p = M dq`` and its drift
    :math:`\beta = G - C^T\dot q + F(\dot q)`, so that :math:`\dot p = \tau_a + \tau_{int} - \beta`.

    From :math:`\dot M = C + C^T` and :math:`C\dot q = \dot M\dot q - \tfrac12\partial_q(\dot q^TM\dot q)`
    (:func:`llrr.dynamics._coriolis_from_trig`): :math:`C^T\dot q = \tfrac12\partial_q(\dot q^TM\dot q)`,
    which for this chain has no hip component.  One evaluation of the trigonometry, no regressor.
    The Coulomb term of F is taken at ``vc`` (:func:`joint_torque_vc`).
    """
    c1, c12, c123, c2, s2, c3, s3, c23, s23 = _trig(q)
    _mass_from_trig(chi, c2, c3, c23, M)
    for j in range(3):
        M[j, j] += jp[J_ARM + j]
    w1 = dq[0]
    w2 = dq[1]
    w3 = dq[2]
    for i in range(3):
        p[i] = M[i, 0] * w1 + M[i, 1] * w2 + M[i, 2] * w3
    # C^T dq = 1/2 d/dq (dq^T M dq) (the armature is constant)
    a11, a12, a13, b11, b12, b13, b22, b23 = _dM_coefficients(chi, s2, s3, s23)
    qd2q, qd3q = _kinetic_gradient(a11, a12, a13, b11, b12, b13, b22, b23, w1, w2, w3)
    g3 = chi[8] * c123
    g2 = chi[4] * c12 + g3
    beta[0] = chi[1] * c1 + g2 + joint_torque_vc(jp, 0, w1, vc[0])
    beta[1] = g2 - 0.5 * qd2q + joint_torque_vc(jp, 1, w2, vc[1])
    beta[2] = g3 - 0.5 * qd3q + joint_torque_vc(jp, 2, w3, vc[2])


@njit(cache=True, nogil=True, inline="always")
def coulomb_sign_filter(jp, dq, dt, vf):
    """The velocity whose sign an observer's Coulomb term takes: ``vf`` = [filtered velocity (3), started],
    a first-order low-pass of ``dq`` with the model's ``coulomb_sign_filter_s``, started at the first
    velocity seen.  The observers evaluate their model with the Coulomb term at ``vf[0:3]``
    (:func:`model_terms_vc_into`, :func:`momentum_terms_vc_into`).
    """
    if vf[VF_STARTED] == 0.0:
        for j in range(3):
            vf[VF_V + j] = dq[j]
        vf[VF_STARTED] = 1.0
    a = dt / (jp[J_TF] + dt)
    for j in range(3):
        vf[VF_V + j] += a * (dq[j] - vf[VF_V + j])


@njit(cache=True, nogil=True, inline="always")
def stiction_hold(jp, dq, st, out):
    """Observer output stage for joints that may be stuck (only joints whose model has Coulomb friction).

    While ``|dq_j|`` is below the stiction velocity, joint j's friction torque is only known
    to lie within ``+-F_c``: the true interaction torque is within ``out_j +- F_c`` of the
    raw estimate, and the estimate is held at its last moving value, clipped to that
    interval.  ``st`` = [held (3), stuck (3)].  Returns, per joint, the correction added to
    ``out`` on leaving a stuck phase (0 otherwise; at most F_c); a held joint is released after
    :data:`STICK_RELEASE_SAMPLES` consecutive samples above the stiction velocity so that the caller can restart its state
    from the held value.
    """
    c0 = 0.0
    c1 = 0.0
    c2 = 0.0
    for j in range(3):
        fc = jp[J_FC + j]
        corr = 0.0
        if fc > 0.0 and np.isfinite(out[j]):  # a non-finite estimate passes through: it is never held
            slow = abs(dq[j]) < jp[J_VH]
            if slow:
                st[H_STUCK + j] = 1.0
            elif st[H_STUCK + j] != 0.0:
                st[H_STUCK + j] += 1.0  # consecutive fast samples while held
                if st[H_STUCK + j] > STICK_RELEASE_SAMPLES:
                    # restart from the held value, within the +-F_c the friction leaves open
                    corr = min(max(st[H_HELD + j] - out[j], -fc), fc)
                    out[j] += corr
                    st[H_STUCK + j] = 0.0
            if st[H_STUCK + j] != 0.0:
                held = st[H_HELD + j]
                if held < out[j] - fc:
                    held = out[j] - fc
                elif held > out[j] + fc:
                    held = out[j] + fc
                st[H_HELD + j] = held
                out[j] = held
            elif corr == 0.0:
                # what a stick will hold: the recent mean
                st[H_HELD + j] += HOLD_SMOOTHING * (out[j] - st[H_HELD + j])
            else:
                st[H_HELD + j] = out[j]
        if j == 0:
            c0 = corr
        elif j == 1:
            c1 = corr
        else:
            c2 = corr
    return c0, c1, c2


@njit(cache=True, nogil=True, inline="always")
def model_forward_into(chi, jp, q, dq, tau, M, h, ddq):
    """ddq = M^-1 (tau - C - G - F(dq)) of the whole model (armature in M); ``M``, ``h`` scratch."""
    model_forward_trig_into(chi, jp, _trig(q), dq, tau, M, h, ddq)


@njit(cache=True, nogil=True, inline="always")
def model_forward_trig_into(chi, jp, tr, dq, tau, M, h, ddq):
    """:func:`model_forward_into` at the angles whose trigonometry ``tr`` is (``llrr.dynamics.trig_from``)."""
    model_terms_trig_into(chi, jp, tr, dq, M, h)
    for j in range(3):
        h[j] = tau[j] - h[j]
    solve_spd3_into(M, h, ddq)


@loop_jit
def _joint_regressor_batch(jp, dq, ddq, out):
    """Columns 9..20 of Y (armature, viscous, Coulomb, offset) for each sample."""
    vs = jp[J_VS]
    for k in range(dq.shape[0]):
        for j in range(3):
            out[k, j, 9 + j] = ddq[k, j]
            out[k, j, 12 + j] = dq[k, j]
            out[k, j, 15 + j] = np.tanh(dq[k, j] / vs)
            out[k, j, 18 + j] = 1.0


@loop_jit
def _model_torque_batch(chi, jp, q, dq, ddq, M, h, out):
    for k in range(q.shape[0]):
        model_terms_into(chi, jp, q[k], dq[k], M, h)
        for j in range(3):
            out[k, j] = M[j, 0] * ddq[k, 0] + M[j, 1] * ddq[k, 1] + M[j, 2] * ddq[k, 2] + h[j]


@loop_jit
def _model_mass_batch(chi, jp, q, h, z, out):
    for k in range(q.shape[0]):
        model_terms_into(chi, jp, q[k], z, out[k], h)


@dataclass(frozen=True, eq=False)
class RobotModel:
    """Frozen robot + subject model: base parameters, rotor inertia, joint friction.

    Attributes
    ----------
    chi : (9,) base inertial parameters (eq. 11)
    viscous : (3,) F_v [N m s/rad]
    coulomb : (3,) F_c [N m] (kinetic Coulomb level)
    offset : (3,) constant joint torque offset [N m] (e.g. a torque-sensor or current offset)
    armature : (3,) rotor inertia reflected to each joint [kg m^2]
    coulomb_velocity : width of the smooth sign [rad/s]
    stiction_velocity : below this measured speed a joint with Coulomb friction may be stuck, and its
        friction torque is then only known to lie within +-F_c (the observers hold their estimate) [rad/s]
    coulomb_sign_filter_s : the observers give the Coulomb term the sign of the measured velocity
        low-passed with this time constant (0: the raw velocity) [s]: a joint creeping by stick-slip has
        its friction at the breakaway level in the direction of its mean motion, sticks included
    saturation : (3,) actuator limits [N m]
    gravity : g0 [m/s^2] (chi_2, chi_5, chi_9 contain it)
    """

    chi: np.ndarray
    viscous: np.ndarray
    coulomb: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(3))
    offset: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(3))
    armature: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(3))
    coulomb_velocity: float = COULOMB_VELOCITY
    stiction_velocity: float = STICTION_VELOCITY
    coulomb_sign_filter_s: float = COULOMB_SIGN_FILTER_S
    saturation: np.ndarray = dataclasses.field(default_factory=lambda: np.array([768.458, 371.377, 102.689]))
    gravity: float = 9.8

    def __post_init__(self):
        s = object.__setattr__
        chi = np.array(self.chi, dtype=float)
        if chi.shape != (N_BASE,) or not np.all(np.isfinite(chi)):
            raise ModelError(f"chi: expected 9 finite numbers (base parameters of eq. 11), got {self.chi!r}")
        chi.setflags(write=False)
        s(self, "chi", chi)
        s(self, "viscous", _vec3("viscous", self.viscous))
        s(self, "coulomb", _vec3("coulomb", self.coulomb))
        s(self, "offset", _vec3("offset", self.offset, nonneg=False))
        s(self, "armature", _vec3("armature", self.armature))
        s(self, "saturation", _vec3("saturation", self.saturation))
        if not np.all(self.saturation > 0):
            raise ModelError(f"saturation = {self.saturation.tolist()}: actuator limits must be > 0 [N m]")
        vs = self.coulomb_velocity
        if not (isinstance(vs, (int, float, np.floating)) and np.isfinite(vs) and vs > 0):
            raise ModelError(f"coulomb_velocity = {vs!r}: must be a number > 0 [rad/s]")
        s(self, "coulomb_velocity", float(vs))
        vh = self.stiction_velocity
        if not (isinstance(vh, (int, float, np.floating)) and np.isfinite(vh) and vh >= 0):
            raise ModelError(f"stiction_velocity = {vh!r}: must be a number >= 0 [rad/s]")
        s(self, "stiction_velocity", float(vh))
        tf = self.coulomb_sign_filter_s
        if not (isinstance(tf, (int, float, np.floating)) and np.isfinite(tf) and 0 <= tf <= 10):
            raise ModelError(f"coulomb_sign_filter_s = {tf!r}: must be a number in [0, 10] s")
        s(self, "coulomb_sign_filter_s", float(tf))
        s(self, "gravity", float(self.gravity))
        jp = np.empty(JOINT_SIZE)
        jp[J_FV:J_FV + 3] = self.viscous
        jp[J_FC:J_FC + 3] = self.coulomb
        jp[J_OFF:J_OFF + 3] = self.offset
        jp[J_ARM:J_ARM + 3] = self.armature
        jp[J_VS] = self.coulomb_velocity
        jp[J_VH] = self.stiction_velocity
        jp[J_TF] = self.coulomb_sign_filter_s
        jp.setflags(write=False)
        s(self, "_joint", jp)

    # ------------------------------------------------------------------ builders
    @classmethod
    def from_parameters(cls, p: Parameters, *, coulomb=0.0, offset=0.0, armature=0.0,
                        coulomb_velocity: float = COULOMB_VELOCITY) -> "RobotModel":
        """The model of a :class:`~llrr.parameters.Parameters` set (paper: Coulomb, offset, armature 0)."""
        return cls(chi=base_parameters(p), viscous=p.viscous_friction, coulomb=coulomb, offset=offset,
                   armature=armature, coulomb_velocity=coulomb_velocity, saturation=p.saturation,
                   gravity=p.gravity)

    def replace(self, **changes) -> "RobotModel":
        return dataclasses.replace(self, **changes)

    # ------------------------------------------------------------------ theta
    @property
    def theta(self) -> np.ndarray:
        """[chi (9), armature (3), viscous (3), coulomb (3), offset (3)], shape (21,)."""
        return np.concatenate([self.chi, self.armature, self.viscous, self.coulomb, self.offset])

    def with_theta(self, theta) -> "RobotModel":
        th = np.asarray(theta, dtype=float)
        if th.shape != (N_THETA,):
            raise ModelError(f"theta: expected shape ({N_THETA},), got {th.shape}")
        g = THETA_GROUPS
        return self.replace(chi=th[g["chi"]], armature=th[g["armature"]], viscous=th[g["viscous"]],
                            coulomb=th[g["coulomb"]], offset=th[g["offset"]])

    # ------------------------------------------------------------------ kernels
    def kernel_arrays(self) -> tuple[np.ndarray, np.ndarray]:
        """``(chi, joint)``: the flat float64 arrays every compiled kernel takes (read-only)."""
        return self.chi, self._joint

    # ------------------------------------------------------------------ evaluation
    def regressor(self, q, dq, ddq) -> np.ndarray:
        """Y(q, dq, ddq) with ``Y theta`` = the model torque; (3, 21) or (N, 3, 21)."""
        (q, dq, ddq), single = _states(q, dq, ddq, names=("q", "dq", "ddq"))
        out = np.zeros((q.shape[0], 3, N_THETA))
        out[:, :, :N_BASE] = regressor(q, dq, ddq)
        _joint_regressor_batch(self._joint, dq, ddq, out)
        return out[0] if single else out

    def torque(self, q, dq, ddq) -> np.ndarray:
        """Total joint torque ``tau_a + tau_int`` the model needs for the motion; (3,) or (N, 3)."""
        (q, dq, ddq), single = _states(q, dq, ddq, names=("q", "dq", "ddq"))
        out = np.empty_like(q)
        _model_torque_batch(self.chi, self._joint, q, dq, ddq, np.empty((3, 3)), np.empty(3), out)
        return out[0] if single else out

    def friction(self, dq) -> np.ndarray:
        """Friction + offset torque at ``dq``; (3,) or (N, 3)."""
        (dq,), single = _states(dq, names=("dq",))
        out = dq * self.viscous + self.coulomb * np.tanh(dq / self.coulomb_velocity) + self.offset
        return out[0] if single else out

    def mass_matrix(self, q) -> np.ndarray:
        """M(chi, q) + diag(armature); (3, 3) or (N, 3, 3)."""
        (q,), single = _states(q, names=("q",))
        out = np.empty((q.shape[0], 3, 3))
        _model_mass_batch(self.chi, self._joint, q, np.empty(3), np.zeros(3), out)
        return out[0] if single else out

    def min_mass_eigenvalue(self, q) -> tuple[float, np.ndarray]:
        """Smallest eigenvalue of M over the configurations ``q`` (N, 3) and where it occurs."""
        q = np.atleast_2d(np.asarray(q, dtype=float))
        ev = np.linalg.eigvalsh(self.mass_matrix(q))[:, 0]
        k = int(np.argmin(ev))
        return float(ev[k]), q[k]

    # ------------------------------------------------------------------ io
    def to_dict(self) -> dict:
        return {
            "chi": self.chi.tolist(),
            "viscous": self.viscous.tolist(),
            "coulomb": self.coulomb.tolist(),
            "offset": self.offset.tolist(),
            "armature": self.armature.tolist(),
            "coulomb_velocity": self.coulomb_velocity,
            "stiction_velocity": self.stiction_velocity,
            "coulomb_sign_filter_s": self.coulomb_sign_filter_s,
            "saturation": self.saturation.tolist(),
            "gravity": self.gravity,
        }

    @classmethod
    def from_dict(cls, d: dict) -> "RobotModel":
        if not isinstance(d, dict):
            raise ModelError(f"model: expected an object with fields chi, viscous, ...; got {type(d).__name__}")
        known = {f.name for f in dataclasses.fields(cls)}
        extra = set(d) - known
        if extra:
            raise ModelError(f"model: unknown field(s) {sorted(extra)}; known: {sorted(known)}")
        if "chi" not in d or "viscous" not in d:
            raise ModelError("model: fields 'chi' and 'viscous' are required")
        try:
            return cls(**d)
        except (TypeError, ValueError) as exc:
            if isinstance(exc, ModelError):
                raise
            raise ModelError(f"model: {exc}") from None

    def __eq__(self, other):
        if not isinstance(other, RobotModel):
            return NotImplemented
        return self.to_dict() == other.to_dict()

    def __repr__(self):
        return "RobotModel(" + ", ".join(f"{k}={v}" for k, v in self.to_dict().items()) + ")"


def as_model(model_or_chi, viscous=None) -> RobotModel:
    """Accept a :class:`RobotModel`, or (deprecated form) ``chi`` plus a viscous friction vector."""
    if isinstance(model_or_chi, RobotModel):
        if viscous is not None:
            raise TypeError("pass either a RobotModel or chi with viscous friction, not both")
        return model_or_chi
    if viscous is None:
        raise TypeError("expected a RobotModel (llrr.RobotModel.from_parameters(p)); got chi without friction")
    return RobotModel(chi=_chi(model_or_chi), viscous=viscous)
