"""Interaction-torque estimators (every registered method: llrr.estimators.registry), the calibrators and the
biofeedback output stage."""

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

from .batch_calibration import DEFAULT_IDENTIFY, BatchCalibrator, CalibrationError, segment_map  # noqa: E402
from .results import ROM_GRID, check_model_physics  # noqa: E402

__all__ += ["BatchCalibrator", "CalibrationError", "DEFAULT_IDENTIFY", "segment_map", "ROM_GRID",
            "check_model_physics"]

from .gmo import GeneralizedMomentumObserver  # noqa: E402
from .kf import MomentumKalmanFilter  # noqa: E402
from .momentum import sensor_noise  # noqa: E402
from .output import BiofeedbackFilter  # noqa: E402
from .estimators import calibrated_model  # noqa: E402
from .registry import MethodSpec, UnknownMethodError, names as method_names, register  # noqa: E402
from .sto import SuperTwistingObserver  # noqa: E402

__all__ += ["GeneralizedMomentumObserver", "MomentumKalmanFilter", "SuperTwistingObserver", "BiofeedbackFilter",
            "sensor_noise", "calibrated_model", "MethodSpec", "UnknownMethodError", "method_names", "register"]
