r"""The ``planar3`` backend: a thin adapter over the paper's closed form (``llrr.dynamics``), the fast path.

Every number is ``llrr.dynamics``'s, bit for bit: ``M = inertia_matrix(chi, q)``,
``h = coriolis(chi, q, dq) + gravity(chi, q)``, ``Y = regressor(q, dq, ddq)``,
``(Yp, Yb) = momentum_regressor(q, dq)``, and :math:`C^T\dot q` is the expression the momentum observers
of ``llrr.model`` use (:math:`\tfrac12\partial_q(\dot q^TM\dot q)`, which has no hip component).

The base parameters are the paper's chi (eq. 11).  They are linear in the standard link parameters of the
chain written in the x-z plane (:func:`llrr.robot.chain_from_parameters`; axes -y, links along +x,
I_O about the joint origin)::

    chi1 = Iyy1 + Iyy2 + Iyy3 + l1^2 (m2 + m3) + l2^2 m3      chi2 = g0 (mcx1 + l1 m2 + l1 m3)
    chi3 = Iyy2 + Iyy3 + l2^2 m3                              chi4 = l1 mcx2 + l1 l2 m3
    chi5 = g0 (mcx2 + l2 m3)                                  chi6 = Iyy3
    chi7 = l2 mcx3        chi8 = l1 mcx3        chi9 = g0 mcx3

(A17 with Iyy_i = I_ci + m_i b_i^2 and mcx_i = m_i b_i): the constant Jacobian :attr:`Planar3Backend.base_map`.
The closed form assumes every centre of mass on its link's line (no off-axis first moment m c_z); a link
with one has no chi (:meth:`Planar3Backend.base_parameters` refuses it; the ``chain`` backend models it).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Optional

import numpy as np
from numba import njit

from .._jit import loop_jit
from ..dynamics import N_BASE, _chi, _states, base_parameters, inertia_matrix, momentum_regressor, regressor
from ..dynamics import coriolis as closed_form_coriolis
from ..dynamics import gravity as closed_form_gravity
from ..dynamics import _dM_coefficients, _kinetic_gradient, _trig  # the closed form's own C^T dq terms
from ..parameters import Parameters
from ..robot import STD_NAMES, RobotError, chain_from_parameters
from .base import Consistency, physical_consistency

__all__ = ["Planar3Backend", "paper_base_map"]

_JOINTS = ("hip", "knee", "ankle")
_LINKS = ("thigh", "shank", "foot")
_M, _MCX, _MCZ, _IYY = (STD_NAMES.index(s) for s in ("m", "mcx", "mcz", "Iyy"))


def paper_base_map(lengths, gravity: float) -> np.ndarray:
    """d chi / d theta_std (9, 30) of the module docstring, for link lengths ``(l1, l2, l3)`` [m] and g0 [m/s²]."""
    l1, l2 = float(lengths[0]), float(lengths[1])
    g = float(gravity)
    J = np.zeros((9, 30))

    def c(link, name):
        return 10 * link + {"m": _M, "mcx": _MCX, "Iyy": _IYY}[name]

    J[0, [c(0, "Iyy"), c(1, "Iyy"), c(2, "Iyy")]] = 1.0
    J[0, c(1, "m")] = l1 ** 2
    J[0, c(2, "m")] = l1 ** 2 + l2 ** 2
    J[1, c(0, "mcx")] = g
    J[1, c(1, "m")] = g * l1
    J[1, c(2, "m")] = g * l1
    J[2, [c(1, "Iyy"), c(2, "Iyy")]] = 1.0
    J[2, c(2, "m")] = l2 ** 2
    J[3, c(1, "mcx")] = l1
    J[3, c(2, "m")] = l1 * l2
    J[4, c(1, "mcx")] = g
    J[4, c(2, "m")] = g * l2
    J[5, c(2, "Iyy")] = 1.0
    J[6, c(2, "mcx")] = l2
    J[7, c(2, "mcx")] = l1
    J[8, c(2, "mcx")] = g
    return J


@njit(cache=True, nogil=True)
def coriolis_transpose_into(chi, q, dq, out):
    r""":math:`C^T\dot q = \tfrac12\partial_q(\dot q^TM\dot q)` of the closed form (as in
    ``llrr.model.momentum_terms_vc_into``): 0 for the hip, whose angle M does not depend on."""
    c1, c12, c123, c2, s2, c3, s3, c23, s23 = _trig(q)
    a11, a12, a13, b11, b12, b13, b22, b23 = _dM_coefficients(chi, s2, s3, s23)
    qd2q, qd3q = _kinetic_gradient(a11, a12, a13, b11, b12, b13, b22, b23, dq[0], dq[1], dq[2])
    out[0] = 0.0
    out[1] = 0.5 * qd2q
    out[2] = 0.5 * qd3q


@loop_jit
def _coriolis_transpose_batch(chi, q, dq, out):
    for k in range(q.shape[0]):
        coriolis_transpose_into(chi, q[k], dq[k], out[k])


@dataclass(frozen=True, eq=False)
class Planar3Backend:
    """The paper's closed form as a backend (module docstring).

    Parameters
    ----------
    params : Parameters
        The paper's link parameters (lengths, gravity; and the link inertias unless ``chi`` is given).
    chi : ndarray, shape (9,), optional
        Base parameters (default ``llrr.base_parameters(params)``); e.g. a calibration's.
    """

    params: Parameters
    chi: Optional[np.ndarray] = None
    name: str = field(default="planar3", init=False)

    def __post_init__(self):
        chi = base_parameters(self.params) if self.chi is None else _chi(self.chi).copy()
        chi.setflags(write=False)
        object.__setattr__(self, "chi", chi)
        J = paper_base_map(self.params.lengths, self.params.gravity)
        J.setflags(write=False)
        object.__setattr__(self, "_J", J)

    @classmethod
    def from_robot(cls, robot, height: Optional[float] = None, mass: Optional[float] = None, *,
                   allow_out_of_range: bool = False) -> "Planar3Backend":
        """The paper's robot with a subject (:meth:`llrr.robot.Robot.parameters_for`)."""
        return cls(robot.parameters_for(height, mass, allow_out_of_range=allow_out_of_range))

    # ------------------------------------------------------------------ description
    n = 3
    joint_names = _JOINTS
    n_base = N_BASE

    @property
    def base(self) -> np.ndarray:
        """chi (9,)."""
        return self.chi

    @property
    def base_map(self) -> np.ndarray:
        """d chi / d theta_std (9, 30): :func:`paper_base_map`."""
        return self._J

    @property
    def links(self) -> Optional[np.ndarray]:
        """Standard link parameters (3, 10) of ``params`` (None when ``chi`` was given apart from them)."""
        own = base_parameters(self.params)
        return chain_from_parameters(self.params).inertia if np.array_equal(own, self.chi) else None

    def base_parameters(self, links=None) -> np.ndarray:
        """chi of standard link parameters (3, 10) (default: the backend's own chi).

        Refuses links with an off-axis first moment (m c_z != 0): the closed form has no such term.
        """
        if links is None:
            return self.chi
        theta = np.asarray(links, dtype=float).reshape(3, 10)
        scale = np.max(np.abs(theta[:, _MCX])) + 1e-300
        for i in range(3):
            if abs(theta[i, _MCZ]) > 1e-12 * scale:
                raise RobotError(f"planar3: link {_LINKS[i]!r} has an off-axis first moment m c_z = "
                                 f"{theta[i, _MCZ]:.6g} kg m: the paper's chi cannot represent it (use the chain "
                                 "backend)")
        return self._J @ theta.reshape(-1)

    def with_base_parameters(self, beta) -> "Planar3Backend":
        return dataclasses.replace(self, chi=np.asarray(beta, dtype=float))

    def physical_consistency(self, links=None) -> Consistency:
        """Per-link pseudo-inertia test of ``links`` (default: the paper's links of ``params``)."""
        if links is None:
            links = self.links
            if links is None:
                raise RobotError("planar3: a chi given apart from link parameters has no per-link test; give "
                                 "the links (a base vector's consistency is a feasibility problem)")
        return physical_consistency(links, _LINKS)

    # ------------------------------------------------------------------ dynamics (llrr.dynamics)
    def mass_matrix(self, q) -> np.ndarray:
        return inertia_matrix(self.chi, q)

    def bias(self, q, dq) -> np.ndarray:
        return closed_form_coriolis(self.chi, q, dq) + closed_form_gravity(self.chi, q)

    def gravity(self, q) -> np.ndarray:
        return closed_form_gravity(self.chi, q)

    def coriolis(self, q, dq) -> np.ndarray:
        """C(q, dq) dq (the closed form's Coriolis and centripetal vector)."""
        return closed_form_coriolis(self.chi, q, dq)

    def coriolis_transpose(self, q, dq) -> np.ndarray:
        (q, dq), single = _states(q, dq, names=("q", "dq"))
        out = np.empty_like(q)
        _coriolis_transpose_batch(self.chi, q, dq, out)
        return out[0] if single else out

    def inverse_dynamics(self, q, dq, ddq) -> np.ndarray:
        return regressor(q, dq, ddq) @ self.chi

    def regressor(self, q, dq, ddq) -> np.ndarray:
        return regressor(q, dq, ddq)

    def momentum_regressor(self, q, dq) -> tuple[np.ndarray, np.ndarray]:
        return momentum_regressor(q, dq)

    def __repr__(self) -> str:
        return "Planar3Backend(n=3, joints=['hip', 'knee', 'ankle'], n_base=9)"
