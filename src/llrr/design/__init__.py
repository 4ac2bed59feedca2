"""Design tools: LMI gains (cvxpy) and the GA excitation trajectory (pymoo)."""

from .excitation import (
    ExcitationError, ExcitationProblem, ExcitationResult, optimise_excitation, stacked_condition_number,
)
from .lmi import (
    CalibrationDesign, Certificate, InfeasibleLMIError, ObserverDesign, calibration_lmi, inertia_norm_bound,
    mdot_norm_bound, observer_lmi,
)

__all__ = [
    "ExcitationError", "ExcitationProblem", "ExcitationResult", "optimise_excitation", "stacked_condition_number", "CalibrationDesign",
    "Certificate", "InfeasibleLMIError", "ObserverDesign", "calibration_lmi", "inertia_norm_bound", "mdot_norm_bound",
    "observer_lmi",
]
