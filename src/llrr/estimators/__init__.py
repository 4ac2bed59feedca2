"""Interaction-torque estimators: ID, NDO, IID, INDO and the online calibrator."""

from .estimators import (
    IID, INDO, PAPER_ALPHA, PAPER_K0, PAPER_X, DisturbanceObserver, InverseDynamicsEstimator, OnlineCalibrator,
    TwoPhaseEstimator, condition_number_from_gram, convergence_times, make_estimator,
)
from .results import CalibrationFileError, CalibrationResult, EstimateResult

__all__ = [
    "IID", "INDO", "PAPER_ALPHA", "PAPER_K0", "PAPER_X", "DisturbanceObserver", "InverseDynamicsEstimator",
    "OnlineCalibrator", "TwoPhaseEstimator", "condition_number_from_gram", "convergence_times", "make_estimator",
    "CalibrationFileError", "CalibrationResult", "EstimateResult",
]
