"""Dynamics backends: one small interface (:class:`DynamicsBackend`), two implementations.

* ``planar3`` (:class:`Planar3Backend`): the paper's closed form (``llrr.dynamics``), bit-identical, fast;
* ``chain`` (:class:`ChainBackend`): compiled n-joint recursions over any tree of revolute joints (a URDF
  through Pinocchio, a :class:`~llrr.robot.Robot`, or the paper's Parameters).

:func:`backend_for` picks the one for a robot.  docs/conventions.md ("Robots and dynamics backends") has
the conventions; ``llrr.backends.base`` the numerical base parameters and the per-link consistency test.
"""

from __future__ import annotations

from typing import Optional

from ..robot import Robot, RobotError
from .base import BaseSet, Consistency, DynamicsBackend, numerical_base, physical_consistency
from .chain import ChainBackend
from .planar3 import Planar3Backend

__all__ = [
    "DynamicsBackend",
    "ChainBackend",
    "Planar3Backend",
    "BaseSet",
    "Consistency",
    "numerical_base",
    "physical_consistency",
    "backend_for",
    "BACKENDS",
]

#: names of the backends
BACKENDS = ("planar3", "chain")


def backend_for(robot: Robot, height: Optional[float] = None, mass: Optional[float] = None, *,
                kind: Optional[str] = None, allow_out_of_range: bool = False) -> DynamicsBackend:
    """The dynamics of ``robot`` with its subject (default: the reference one).

    ``kind``: ``"planar3"`` (the paper's robot only; its default) or ``"chain"`` (any robot; the default of
    every robot but the paper's).
    """
    kind = kind or ("planar3" if robot.parameters is not None else "chain")
    if kind == "planar3":
        if robot.parameters is None:
            raise RobotError(f"the planar3 backend is the paper's closed form; robot {robot.name!r} needs the "
                             "chain backend")
        return Planar3Backend.from_robot(robot, height, mass, allow_out_of_range=allow_out_of_range)
    if kind == "chain":
        return ChainBackend.from_robot(robot, height, mass, allow_out_of_range=allow_out_of_range)
    raise RobotError(f"unknown backend {kind!r}: expected one of {', '.join(BACKENDS)}")
