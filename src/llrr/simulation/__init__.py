"""Closed-loop simulation: trajectories, interaction torque, controller, plant, sensors."""

from .interaction import KG_TO_NM, TorqueProfile, paper_step
from .recording import Recording
from .scenario import BUILTIN_SCENARIOS, Scenario, ScenarioError, load_scenario
from .simulate import measured_snr_db, noise_sigma, simulate
from .trajectories import RangeOfMotion, SumOfSines, TrajectoryError, eq28, exercise, leg_press, squat

__all__ = [
    "KG_TO_NM", "TorqueProfile", "paper_step", "Recording", "BUILTIN_SCENARIOS", "Scenario", "ScenarioError",
    "load_scenario", "measured_snr_db", "noise_sigma", "simulate", "RangeOfMotion", "SumOfSines",
    "TrajectoryError", "eq28", "exercise", "leg_press", "squat",
]
