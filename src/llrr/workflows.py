"""Calibrate and estimate from recorded logs: what ``llrr calibrate`` and
``llrr estimate`` do, as library functions.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ._version import __version__
from .estimators import CalibrationFileError, CalibrationResult, OnlineCalibrator, make_estimator
from .io import RecordingError, load_recording
from .model import RobotModel
from .parameters import Parameters
from .simulation.recording import Recording, atomic_write

__all__ = ["nominal_parameters", "calibrate_recording", "calibrate_simulated", "estimate_recording",
           "check_calibration_matches", "EstimationRun", "MIN_CALIBRATION_S", "ROBOT_NAME"]

#: a calibration log shorter than this cannot excite all nine parameters (eq. 28 needs ~20 s)
MIN_CALIBRATION_S = 10.0
ROBOT_NAME = "Nukawa"
SUBJECT_TOLERANCE = {"height_m": 0.01, "mass_kg": 0.5}


def nominal_parameters(recording: Recording, height=None, mass=None) -> tuple[Parameters, dict]:
    """The nominal model: the subject given on the command line, else the log's metadata."""
    meta = recording.metadata
    if height is not None or mass is not None:
        if height is None or mass is None:
            raise RecordingError("give both --height and --mass for the nominal model")
        return Parameters.from_subject(height, mass), {"height_m": height, "mass_kg": mass}
    if "nominal_parameters" in meta:
        subj = meta.get("subject", {})
        return Parameters.from_dict(meta["nominal_parameters"]), {"height_m": subj.get("height_m"),
                                                                   "mass_kg": subj.get("mass_kg")}
    subj = meta.get("subject") or {}
    if subj.get("height_m") and subj.get("mass_kg"):
        return Parameters.from_subject(subj["height_m"], subj["mass_kg"]), dict(subj)
    raise RecordingError("no subject for the nominal model: pass --height and --mass, or add "
                         "{'subject': {'height_m': ..., 'mass_kg': ...}} to the recording's JSON sidecar")


def calibrate_recording(path_or_recording, *, height=None, mass=None, angles="rad", max_condition=1e3,
                        min_duration=MIN_CALIBRATION_S, resample=False, **calibrator_options) -> CalibrationResult:
    """Identify chi_hat from a calibration-phase log (subject relaxed, exciting trajectory)."""
    rec = path_or_recording if isinstance(path_or_recording, Recording) else load_recording(
        path_or_recording, angles=angles, resample=resample)
    duration = rec.time[-1] - rec.time[0]
    if duration < min_duration:
        raise RecordingError(f"calibration log too short: {duration:.2f} s < {min_duration} s needed to excite "
                             "all nine parameters")
    p, subject = nominal_parameters(rec, height, mass)
    cal = OnlineCalibrator(RobotModel.from_parameters(p), rec.sample_period, **calibrator_options)
    res = cal.run(rec)
    if not np.isfinite(res.condition_number) or res.condition_number > max_condition:
        raise RecordingError(
            f"calibration log not exciting enough: condition number of the regressor {res.condition_number:.3g} "
            f"> {max_condition:g}; use a persistently exciting trajectory (`llrr design`)")
    meta = dict(res.metadata)
    meta.update({"subject": subject, "robot": rec.metadata.get("robot", ROBOT_NAME), "llrr_version": __version__,
                 "nominal_parameters": p.to_dict(), "source": rec.metadata.get("source_file", "in-process")})
    return CalibrationResult(res.chi_initial, res.chi_hat, res.chi_true, res.time_history, res.chi_history,
                             res.convergence_time_s, res.condition_number, res.tolerance, res.settings, meta)


def calibrate_simulated(seed=None, height=None, mass=None) -> CalibrationResult:
    """Simulate the default calibration scenario and calibrate on it."""
    from .simulation import load_scenario, simulate

    sc = load_scenario("calibration").with_overrides(seed=seed, height=height, mass=mass)
    return calibrate_recording(simulate(sc))


def check_calibration_matches(cal: CalibrationResult, subject: dict, robot: str, sample_period: float) -> None:
    """Refuse a calibration made for another subject, robot or sample period."""
    cs = cal.metadata.get("subject") or {}
    for k, tol in SUBJECT_TOLERANCE.items():
        a, b = cs.get(k), subject.get(k)
        if a is not None and b is not None and abs(a - b) > tol:
            raise CalibrationFileError(
                f"calibration is for another subject: {k} = {a} in the calibration, {b} for this recording")
    cr = cal.metadata.get("robot")
    if cr is not None and robot is not None and cr != robot:
        raise CalibrationFileError(f"calibration is for robot '{cr}', this recording is from '{robot}'")
    cdt = cal.settings.get("sample_period_s")
    if cdt is not None and abs(cdt - sample_period) > 1e-6 * cdt:
        raise CalibrationFileError(f"calibration was made at a sample period of {cdt} s, this recording has "
                                   f"{sample_period} s")


@dataclass(frozen=True)
class EstimationRun:
    """What :func:`estimate_recording` produced: the estimates, the validated recording, warnings."""

    result: "object"  # EstimateResult
    recording: Recording
    warnings: list = field(default_factory=list)

    def to_pandas(self):
        return self.result.to_pandas()


def estimate_recording(path_or_recording, *, method="INDO", calibration=None, height=None, mass=None,
                       angles="rad", out=None, plot=None, resample=False):
    """Estimate tau_int for a log; returns an :class:`EstimationRun`.

    ``out`` (CSV/Parquet) receives ``time, tau_int_hat1..3, valid``, written
    atomically; ``plot`` a PNG against the truth when the log has it.
    """
    rec = path_or_recording if isinstance(path_or_recording, Recording) else load_recording(
        path_or_recording, angles=angles, resample=resample)
    if out is not None and Path(out).suffix.lower() not in (".csv", ".parquet"):
        raise RecordingError(f"{out}: unsupported output format; use .csv or .parquet")
    p, subject = nominal_parameters(rec, height, mass)
    model = RobotModel.from_parameters(p)
    warnings = []
    m = method.upper()
    if m in ("IID", "INDO") and calibration is None:
        warnings.append(f"no --calibration: {m} uses the nominal model (it then equals {m[1:]})")
        res = make_estimator(m[1:], model, rec.sample_period).run(rec)
    elif m in ("IID", "INDO"):
        cal = calibration if isinstance(calibration, CalibrationResult) else CalibrationResult.load(calibration)
        check_calibration_matches(cal, subject, rec.metadata.get("robot", ROBOT_NAME), rec.sample_period)
        res = make_estimator(m, model, rec.sample_period).run(rec, calibration=cal)
    else:
        if calibration is not None:
            warnings.append(f"{m} uses the nominal model; the calibration is ignored (use I{m} to apply it)")
        res = make_estimator(m, model, rec.sample_period).run(rec)
    if out is not None:
        df = res.to_pandas()
        out = Path(out)

        def write(tmp):
            if out.suffix.lower() == ".csv":
                df.to_csv(tmp, index=False, float_format="%.17g")
            else:
                df.to_parquet(tmp, index=False)

        atomic_write(out, write)
    if plot is not None:
        from .experiments.figures import plot_estimate

        plot_estimate(res, plot, truth=rec.tau_int, title=f"{m} estimate of {Path(str(rec.metadata.get('source_file', '')))}")
    return EstimationRun(res, rec, warnings)
