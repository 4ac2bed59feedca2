r"""The dynamics backend protocol, numerical base parameters and per-link physical consistency.

A backend is a frozen object: a robot's kinematics and link parameters, and the functions of one state
``(n,)`` or a stack ``(N, n)`` that every estimator, calibrator and plant needs (docs/conventions.md,
"Robots and dynamics backends")::

    M(q) ddq + h(q, dq) = tau,       h = C(q, dq) dq + G(q)
    Y(q, dq, ddq) beta = tau         (base parameters beta = K theta, theta the standard ones)
    Yp(q, dq) beta = p = M dq,       d/dt(Yp beta) + Yb(q, dq) beta = tau,   Yb beta = G - C^T dq

Base parameters (Gautier and Khalil 1990; Gautier 1991): the standard regressor's columns at generic
states span a space of dimension ``n_base``; the QR decomposition with column pivoting of regressors stacked
at random states picks ``n_base`` independent columns (the base set) and expresses the others in them,
``Y_std = Y_base K`` with ``K = [1 | R1^-1 R2] P^T``, so that ``beta = K theta``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Protocol, runtime_checkable

import numpy as np

from ..robot import STD_NAMES, RobotError, pseudo_inertia

__all__ = [
    "DynamicsBackend",
    "BaseSet",
    "Consistency",
    "numerical_base",
    "physical_consistency",
    "BASE_SAMPLES",
    "BASE_RANK_TOL",
]

#: random states stacked to find the base set (rows: BASE_SAMPLES x n, against 10 n columns)
BASE_SAMPLES = 40
#: a column is independent while its pivot exceeds this fraction of the first (columns scaled to unit norm)
BASE_RANK_TOL = 1e-8


@runtime_checkable
class DynamicsBackend(Protocol):
    """What llrr asks of a robot's dynamics (module docstring).  Shapes: one state ``(n,)`` gives
    ``(n, n)``/``(n,)``/``(n, n_base)``, a stack ``(N, n)`` gives ``(N, n, n)``/``(N, n)``/``(N, n, n_base)``."""

    name: str

    @property
    def n(self) -> int: ...

    @property
    def joint_names(self) -> tuple: ...

    @property
    def n_base(self) -> int: ...

    @property
    def base(self) -> np.ndarray:
        """The backend's own base parameters beta (n_base,)."""

    @property
    def base_map(self) -> np.ndarray:
        """K (n_base, 10 n): beta = K theta for standard link parameters theta (n, 10) flattened."""

    def mass_matrix(self, q) -> np.ndarray: ...

    def bias(self, q, dq) -> np.ndarray:
        """h = C(q, dq) dq + G(q)."""

    def gravity(self, q) -> np.ndarray: ...

    def coriolis_transpose(self, q, dq) -> np.ndarray:
        """C(q, dq)^T dq = d/dq (1/2 dq^T M(q) dq) at fixed dq (momentum observers)."""

    def inverse_dynamics(self, q, dq, ddq) -> np.ndarray: ...

    def regressor(self, q, dq, ddq) -> np.ndarray:
        """Y in base parameters: Y beta = M ddq + h."""

    def momentum_regressor(self, q, dq) -> tuple[np.ndarray, np.ndarray]:
        """(Yp, Yb): Yp beta = M dq and d/dt(Yp beta) + Yb beta = Y beta (Yb beta = G - C^T dq)."""

    def base_parameters(self, links=None) -> np.ndarray:
        """beta of standard link parameters (n, 10) (default: the backend's own)."""

    def with_base_parameters(self, beta) -> "DynamicsBackend":
        """The same robot with base parameters beta (e.g. a calibration's)."""

    def physical_consistency(self, links=None) -> "Consistency": ...


# ----------------------------------------------------------------------------
# numerical base parameters
# ----------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class BaseSet:
    """A set of base parameters: ``beta = K theta`` and ``Y_base = Y_std[:, index]``.

    Attributes
    ----------
    index : ndarray of int, shape (n_base,)
        The standard parameters (columns of the standard regressor) that lead each base parameter.
    K : ndarray, shape (n_base, n_std)
        beta = K theta; ``K[:, index]`` is the identity.
    names : tuple of str
        ``"Iyy[thigh]"``: the leading standard parameter of each base parameter (its regrouped form:
        :meth:`expression`).
    """

    index: np.ndarray
    K: np.ndarray
    names: tuple

    def __post_init__(self):
        for a in (self.index, self.K):
            a.setflags(write=False)
        object.__setattr__(self, "_pinv", np.linalg.pinv(self.K))

    @property
    def n_base(self) -> int:
        return int(self.index.shape[0])

    def parameters(self, theta) -> np.ndarray:
        """beta = K theta of standard parameters (n, 10) or (10 n,)."""
        return self.K @ np.asarray(theta, dtype=float).reshape(-1)

    def standard(self, beta, theta0) -> np.ndarray:
        """The standard parameters nearest ``theta0`` (least squares) whose base parameters are ``beta``:
        ``theta0 + K^+ (beta - K theta0)``; flat (10 n,)."""
        t0 = np.asarray(theta0, dtype=float).reshape(-1)
        return t0 + self._pinv @ (np.asarray(beta, dtype=float) - self.K @ t0)

    def expression(self, b: int, std_names, digits: int = 6) -> str:
        """Base parameter ``b`` as a sum of standard ones, e.g. ``Iyy[thigh] + 0.177*m[shank]``."""
        terms = []
        for j in np.flatnonzero(np.abs(self.K[b]) > 1e-12 * max(1.0, float(np.max(np.abs(self.K[b]))))):
            k = self.K[b, j]
            terms.append(std_names[j] if j == self.index[b] else f"{k:+.{digits}g}*{std_names[j]}")
        return " ".join(terms).replace(" +", " + ").replace(" -", " - ")


def standard_names(link_names) -> tuple:
    """``"m[thigh]"``, ``"mcx[thigh]"``, ...: the 10 n standard parameters' names."""
    return tuple(f"{p}[{link}]" for link in link_names for p in STD_NAMES)


def numerical_base(std_regressor: Callable, n: int, link_names, rng: np.random.Generator, *,
                   samples: int = BASE_SAMPLES, rank_tol: float = BASE_RANK_TOL) -> BaseSet:
    """The base set of a chain from its standard regressor at random states (module docstring).

    Parameters
    ----------
    std_regressor : callable
        ``(q, dq, ddq)`` stacks (S, n) -> standard regressors (S, n, 10 n).
    n : int
        Number of joints.
    link_names : sequence of str
        For the parameters' names.
    rng : numpy.random.Generator
        Draws q ~ U(-pi, pi), dq ~ U(-3, 3) rad/s, ddq ~ U(-10, 10) rad/s² (explicit, seeded).
    samples, rank_tol
        :data:`BASE_SAMPLES`, :data:`BASE_RANK_TOL`.
    """
    import scipy.linalg

    if not isinstance(rng, np.random.Generator):
        raise TypeError("rng must be a numpy.random.Generator (e.g. numpy.random.default_rng(seed))")
    q = rng.uniform(-np.pi, np.pi, size=(samples, n))
    dq = rng.uniform(-3.0, 3.0, size=(samples, n))
    ddq = rng.uniform(-10.0, 10.0, size=(samples, n))
    W = np.asarray(std_regressor(q, dq, ddq)).reshape(samples * n, 10 * n)
    norms = np.linalg.norm(W, axis=0)
    live = norms > 1e-12 * max(float(norms.max()), 1e-300)
    scale = np.where(live, norms, 1.0)
    Ws = W / scale
    _, R, piv = scipy.linalg.qr(Ws, mode="economic", pivoting=True)
    d = np.abs(np.diag(R))
    rank = int(np.sum(d > rank_tol * d[0]))
    base = np.sort(piv[:rank])  # base parameters in the standard parameters' order
    # K from least squares on the stacked data: W_std = W_base K (exact for the dependent columns)
    Kb, *_ = np.linalg.lstsq(Ws[:, base], Ws, rcond=None)
    K = Kb / scale[base, None] * scale[None, :]
    K[:, base] = np.eye(rank)
    names = standard_names(link_names)
    return BaseSet(index=base.astype(np.int64), K=K, names=tuple(names[i] for i in base))


# ----------------------------------------------------------------------------
# physical consistency
# ----------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class Consistency:
    """Per-link physical consistency: the smallest eigenvalue of each link's pseudo-inertia
    (:func:`llrr.robot.pseudo_inertia`) [kg m²] and whether it is >= 0 (within round-off)."""

    link_names: tuple
    min_eigenvalue: np.ndarray
    consistent: np.ndarray

    @property
    def ok(self) -> bool:
        return bool(np.all(self.consistent))

    def check(self) -> None:
        """Raise :class:`~llrr.robot.RobotError` naming every inconsistent link."""
        bad = [f"{name} (pseudo-inertia eigenvalue {e:.4g} kg m^2)"
               for name, e, ok in zip(self.link_names, self.min_eigenvalue, self.consistent) if not ok]
        if bad:
            raise RobotError("physically inconsistent link parameters (no mass distribution has them): "
                             + "; ".join(bad))


def physical_consistency(links, link_names, rel_tol: float = 1e-12) -> Consistency:
    """Pseudo-inertia test of standard link parameters ``links`` (n, 10) (Wensing et al. 2017)."""
    links = np.asarray(links, dtype=float).reshape(-1, 10)
    ev = np.array([np.linalg.eigvalsh(pseudo_inertia(t)) for t in links])
    mins = ev[:, 0]
    ok = mins >= -rel_tol * np.max(np.abs(ev), axis=1)
    return Consistency(link_names=tuple(link_names), min_eigenvalue=mins, consistent=ok)
