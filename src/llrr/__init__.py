"""llrr: sensorless human-robot interaction torque estimation for a 3-DOF
lower-limb rehabilitation robot (Yepes et al., Appl. Sci. 2022, 12, 5529).

SI units and radians everywhere inside; joint order hip, knee, ankle; arrays
of samples are ``(N, 3)``.  See docs/conventions.md.
"""

from . import _numba_cache  # noqa: F401  (first: keys numba's cache by llrr's sources)
from ._version import __version__
from .parameters import Parameters, ParameterError, SubjectRangeError
from .dynamics import (
    base_parameters,
    inertia_matrix,
    coriolis,
    coriolis_matrix,
    gravity,
    regressor,
    friction,
    forward_dynamics,
    inverse_dynamics,
    kinetic_energy,
    potential_energy,
)
from .model import RobotModel
from .online import OnlineEstimator


__all__ = [
    "Parameters",
    "RobotModel",
    "ParameterError",
    "SubjectRangeError",
    "base_parameters",
    "inertia_matrix",
    "coriolis",
    "coriolis_matrix",
    "gravity",
    "regressor",
    "friction",
    "forward_dynamics",
    "inverse_dynamics",
    "kinetic_energy",
    "potential_energy",
    "OnlineEstimator",
    "__version__",
]
