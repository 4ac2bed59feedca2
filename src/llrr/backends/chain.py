r"""The ``chain`` backend: compiled n-joint recursions (RNEA, CRBA, momentum, regressors) over any tree of
revolute joints, from a URDF (through Pinocchio), a :class:`~llrr.robot.Robot` or the paper's
:class:`~llrr.parameters.Parameters`.

The kernels (``llrr.backends.chain_kernels``) are numba-compiled, sized by n at run time and allocation
free: each takes the model's four flat arrays (:meth:`ChainBackend.kernel_arrays`) and caller-owned
buffers (:meth:`ChainBackend.workspace`).  This module is the Python-level API, like ``llrr.dynamics``'s:
pure functions of one state ``(n,)`` or a stack ``(N, n)``.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Optional

import numpy as np

from ..parameters import Parameters
from ..robot import Chain, Robot, chain_from_parameters, chain_from_pinocchio
from . import chain_kernels as K
from .base import BaseSet, Consistency, numerical_base, physical_consistency, standard_names

__all__ = ["ChainBackend"]


def _states(n, *arrays, names):
    out = []
    shape = None
    for a, name in zip(arrays, names):
        a = np.ascontiguousarray(a, dtype=float)
        if a.ndim not in (1, 2) or a.shape[-1] != n:
            raise ValueError(f"{name}: expected shape ({n},) or (N, {n}) (one column per joint), got {a.shape}")
        if shape is not None and a.shape != shape:
            raise ValueError(f"{name}: shape {a.shape} does not match {names[0]}'s {shape}")
        shape = a.shape
        out.append(a)
    return [np.atleast_2d(a) for a in out], out[0].ndim == 1


def _one(n, *arrays) -> bool:
    """Whether every array is one state: a C-contiguous float64 ndarray of shape (n,) (the fast path of a single
    call from Python: the kernel itself, no stacking; anything else goes through :func:`_states`)."""
    for a in arrays:
        if type(a) is not np.ndarray or a.shape != (n,) or a.dtype != np.float64 or not a.flags.c_contiguous:
            return False
    return True


@dataclass(frozen=True, eq=False)
class ChainBackend:
    """Dynamics of a :class:`~llrr.robot.Chain` by compiled recursions (``llrr.backends.chain_kernels``).

    Parameters
    ----------
    chain : Chain
        Kinematic tree, standard link parameters and gravity.
    basis : BaseSet, optional
        Its base parameters; default: found numerically (QR with column pivoting of the standard regressor
        stacked at random states drawn from ``numpy.random.default_rng(seed)``).  The base set depends on the
        kinematics only: :meth:`with_links` and :meth:`with_base_parameters` keep it.
    seed : int
        Seed of the base set's random states.
    """

    chain: Chain
    basis: Optional[BaseSet] = None
    seed: int = 0
    name: str = field(default="chain", init=False)

    def __post_init__(self):
        c = self.chain
        geo = np.empty((c.n, K.GEO))
        geo[:, K.GEO_R:K.GEO_R + 9] = c.rotation.reshape(c.n, 9)
        geo[:, K.GEO_P:K.GEO_P + 3] = c.translation
        geo[:, K.GEO_AX:K.GEO_AX + 3] = c.axis
        arrays = (np.ascontiguousarray(c.parent, dtype=np.int64), geo, np.ascontiguousarray(c.inertia, dtype=float),
                  np.ascontiguousarray(c.gravity, dtype=float))
        for a in arrays:
            a.setflags(write=False)
        object.__setattr__(self, "_arrays", arrays)
        if self.basis is None:
            basis = numerical_base(self.standard_regressor, c.n, c.link_names, np.random.default_rng(self.seed))
            object.__setattr__(self, "basis", basis)

    # ------------------------------------------------------------------ builders
    @classmethod
    def from_robot(cls, robot: Robot, height: Optional[float] = None, mass: Optional[float] = None, *,
                   allow_out_of_range: bool = False, seed: int = 0) -> "ChainBackend":
        """The robot with its subject (:meth:`Robot.body`)."""
        return cls(robot.body(height, mass, allow_out_of_range=allow_out_of_range), seed=seed)

    @classmethod
    def from_pinocchio(cls, model, gravity=None, *, seed: int = 0) -> "ChainBackend":
        """From a Pinocchio ``Model`` of revolute joints (gravity: the model's unless given)."""
        return cls(chain_from_pinocchio(model, gravity=gravity), seed=seed)

    @classmethod
    def from_parameters(cls, params: Parameters, *, seed: int = 0) -> "ChainBackend":
        """The paper's planar chain (:func:`llrr.robot.chain_from_parameters`)."""
        return cls(chain_from_parameters(params), seed=seed)

    def with_links(self, links) -> "ChainBackend":
        """The same kinematics (and base set) with other standard link parameters (n, 10)."""
        return dataclasses.replace(self, chain=self.chain.with_inertia(links), basis=self.basis)

    def with_base_parameters(self, beta) -> "ChainBackend":
        """The same robot with base parameters ``beta``: the standard parameters nearest the current ones
        that have them (:meth:`BaseSet.standard`); every dynamic quantity depends on beta only."""
        beta = np.asarray(beta, dtype=float)
        if beta.shape != (self.n_base,):
            raise ValueError(f"beta: expected shape ({self.n_base},), got {beta.shape}")
        return self.with_links(self.basis.standard(beta, self.chain.inertia))

    # ------------------------------------------------------------------ description
    @property
    def n(self) -> int:
        return self.chain.n

    @property
    def joint_names(self) -> tuple:
        return self.chain.joint_names

    @property
    def n_base(self) -> int:
        return self.basis.n_base

    @property
    def base_map(self) -> np.ndarray:
        """K (n_base, 10 n): beta = K theta."""
        return self.basis.K

    @property
    def base_names(self) -> tuple:
        return self.basis.names

    @property
    def standard_names(self) -> tuple:
        return standard_names(self.chain.link_names)

    @property
    def links(self) -> np.ndarray:
        """Standard link parameters (n, 10)."""
        return self.chain.inertia

    @property
    def base(self) -> np.ndarray:
        """The base parameters of the backend's own links."""
        return self.basis.parameters(self.chain.inertia)

    def base_parameters(self, links=None) -> np.ndarray:
        """beta = K theta of standard link parameters (n, 10) (default: the backend's own)."""
        return self.base if links is None else self.basis.parameters(links)

    def physical_consistency(self, links=None) -> Consistency:
        """Per-link pseudo-inertia test of ``links`` (default: the backend's own)."""
        return physical_consistency(self.chain.inertia if links is None else links, self.chain.link_names)

    def kernel_arrays(self) -> tuple:
        """``(parent, geo, theta, g)``: the model as the kernels take it (read-only)."""
        return self._arrays

    def workspace(self) -> tuple[np.ndarray, np.ndarray]:
        """Fresh scratch buffers ``(ws (n, WS), blk (12, 10))`` for the ``*_into`` kernels."""
        return np.empty((self.n, K.WS)), np.empty((K.BLK_ROWS, 10))

    # ------------------------------------------------------------------ dynamics
    def mass_matrix(self, q) -> np.ndarray:
        """M(q) by the CRBA; (n, n) or (N, n, n)."""
        parent, geo, theta, _ = self._arrays
        if _one(self.n, q):
            out = np.empty((self.n, self.n))
            K.crba_into(parent, geo, theta, q, np.empty((self.n, K.WS)), out)
            return out
        (q,), single = _states(self.n, q, names=("q",))
        out = np.empty((q.shape[0], self.n, self.n))
        K.crba_batch(parent, geo, theta, q, np.empty((self.n, K.WS)), out)
        return out[0] if single else out

    def bias(self, q, dq) -> np.ndarray:
        """h = C(q, dq) dq + G(q) = RNEA(q, dq, 0); (n,) or (N, n)."""
        parent, geo, theta, g = self._arrays
        if _one(self.n, q, dq):
            out = np.empty(self.n)
            K.bias_into(parent, geo, theta, g, q, dq, np.empty((self.n, K.WS)), out)
            return out
        (q, dq), single = _states(self.n, q, dq, names=("q", "dq"))
        out = np.empty_like(q)
        K.bias_batch(parent, geo, theta, g, q, dq, np.empty((self.n, K.WS)), out)
        return out[0] if single else out

    def gravity(self, q) -> np.ndarray:
        """G(q) = RNEA(q, 0, 0); (n,) or (N, n)."""
        parent, geo, theta, g = self._arrays
        if _one(self.n, q):
            out = np.empty(self.n)
            K.gravity_into(parent, geo, theta, g, q, np.empty((self.n, K.WS)), out)
            return out
        (q,), single = _states(self.n, q, names=("q",))
        out = np.empty_like(q)
        K.gravity_batch(parent, geo, theta, g, q, np.empty((self.n, K.WS)), out)
        return out[0] if single else out

    def inverse_dynamics(self, q, dq, ddq) -> np.ndarray:
        """tau = M ddq + C dq + G by the RNEA; (n,) or (N, n)."""
        parent, geo, theta, g = self._arrays
        if _one(self.n, q, dq, ddq):
            out = np.empty(self.n)
            K.rnea_into(parent, geo, theta, g, q, dq, ddq, np.empty((self.n, K.WS)), out)
            return out
        (q, dq, ddq), single = _states(self.n, q, dq, ddq, names=("q", "dq", "ddq"))
        out = np.empty_like(q)
        K.rnea_batch(parent, geo, theta, g, q, dq, ddq, np.empty((self.n, K.WS)), out)
        return out[0] if single else out

    def momentum(self, q, dq) -> tuple[np.ndarray, np.ndarray]:
        r"""``(p, C^T dq)``: the generalized momentum :math:`M\dot q` and :math:`C^T\dot q`, O(n)."""
        parent, geo, theta, g = self._arrays
        if _one(self.n, q, dq):
            p, ct = np.empty(self.n), np.empty(self.n)
            K.momentum_into(parent, geo, theta, g, q, dq, np.empty((self.n, K.WS)), p, ct)
            return p, ct
        (q, dq), single = _states(self.n, q, dq, names=("q", "dq"))
        p = np.empty_like(q)
        ct = np.empty_like(q)
        K.momentum_batch(parent, geo, theta, g, q, dq, np.empty((self.n, K.WS)), p, ct)
        return (p[0], ct[0]) if single else (p, ct)

    def coriolis_transpose(self, q, dq) -> np.ndarray:
        r""":math:`C(q,\dot q)^T\dot q = \partial_q(\tfrac12\dot q^TM\dot q)`; (n,) or (N, n)."""
        return self.momentum(q, dq)[1]

    def kinetic_energy(self, q, dq) -> np.ndarray:
        r""":math:`T = \tfrac12 \dot q^T p` [J]; scalar or (N,)."""
        p, _ = self.momentum(q, dq)
        return 0.5 * np.sum(np.asarray(dq, dtype=float) * p, axis=-1)

    # ------------------------------------------------------------------ regressors
    def standard_regressor(self, q, dq, ddq) -> np.ndarray:
        """Y_std (n, 10 n) or (N, n, 10 n): Y_std theta = tau (Pinocchio's ``computeJointTorqueRegressor``)."""
        parent, geo, _, g = self._arrays
        ws, blk = self.workspace()
        if _one(self.n, q, dq, ddq):
            out = np.empty((self.n, 10 * self.n))
            K.regressor_into(parent, geo, g, q, dq, ddq, ws, blk, out)
            return out
        (q, dq, ddq), single = _states(self.n, q, dq, ddq, names=("q", "dq", "ddq"))
        out = np.empty((q.shape[0], self.n, 10 * self.n))
        K.regressor_batch(parent, geo, g, q, dq, ddq, ws, blk, out)
        return out[0] if single else out

    def regressor(self, q, dq, ddq) -> np.ndarray:
        """Y (n, n_base) or (N, n, n_base): Y beta = tau."""
        parent, geo, _, g = self._arrays
        ws, blk = self.workspace()
        if _one(self.n, q, dq, ddq):
            full, out = np.empty((self.n, 10 * self.n)), np.empty((self.n, self.n_base))
            K.regressor_into(parent, geo, g, q, dq, ddq, ws, blk, full)
            K.select_into(full, self.basis.index, out)
            return out
        (q, dq, ddq), single = _states(self.n, q, dq, ddq, names=("q", "dq", "ddq"))
        out = np.empty((q.shape[0], self.n, self.n_base))
        K.base_regressor_batch(parent, geo, g, self.basis.index, q, dq, ddq, ws, blk,
                               np.empty((self.n, 10 * self.n)), out)
        return out[0] if single else out

    def standard_momentum_regressor(self, q, dq) -> tuple[np.ndarray, np.ndarray]:
        """``(Yp, Yb)`` in standard parameters, each (n, 10 n) or (N, n, 10 n)."""
        parent, geo, _, g = self._arrays
        (q, dq), single = _states(self.n, q, dq, names=("q", "dq"))
        Yp = np.empty((q.shape[0], self.n, 10 * self.n))
        Yb = np.empty_like(Yp)
        ws, blk = self.workspace()
        K.momentum_regressor_batch(parent, geo, g, q, dq, ws, blk, Yp, Yb)
        return (Yp[0], Yb[0]) if single else (Yp, Yb)

    def momentum_regressor(self, q, dq) -> tuple[np.ndarray, np.ndarray]:
        r"""``(Yp, Yb)`` in base parameters, each (n, n_base) or (N, n, n_base):
        :math:`Y_p\beta = M\dot q`, :math:`Y_b\beta = G - C^T\dot q`, so that
        :math:`\tfrac{d}{dt}(Y_p\beta) + Y_b\beta = \tau` (no joint acceleration needed)."""
        parent, geo, _, g = self._arrays
        (q, dq), single = _states(self.n, q, dq, names=("q", "dq"))
        Yp = np.empty((q.shape[0], self.n, self.n_base))
        Yb = np.empty_like(Yp)
        ws, blk = self.workspace()
        S = np.empty((2, self.n, 10 * self.n))
        K.base_momentum_regressor_batch(parent, geo, g, self.basis.index, q, dq, ws, blk, S[0], S[1], Yp, Yb)
        return (Yp[0], Yb[0]) if single else (Yp, Yb)

    def __repr__(self) -> str:
        return f"ChainBackend(n={self.n}, joints={list(self.joint_names)}, n_base={self.n_base})"
