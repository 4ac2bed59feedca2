"""Result objects of the estimators (time series + internals, ``to_pandas``)."""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .._version import __version__

__all__ = ["EstimateResult", "CalibrationResult", "CalibrationFileError"]


class CalibrationFileError(ValueError):
    """A calibration file is unreadable or belongs to another robot or subject."""


@dataclass(frozen=True, eq=False)
class EstimateResult:
    """Interaction-torque estimates over a recording.

    Attributes
    ----------
    method : str
        ``ID``, ``NDO``, ``IID`` or ``INDO``.
    time : (N,) [s]
    tau_int_hat : (N, 3) [N m]
    valid : (N,) bool
        False where the estimate must not be shown (e.g. during calibration).
    internals : dict of arrays
        Quantities worth inspecting (``ddq`` for ID, ``chi`` used, ...).
    """

    method: str
    time: np.ndarray
    tau_int_hat: np.ndarray
    valid: np.ndarray
    chi: np.ndarray
    internals: dict = field(default_factory=dict)
    calibration: "CalibrationResult | None" = None

    def to_pandas(self):
        import pandas as pd

        d = {"time": self.time}
        for i in range(3):
            d[f"tau_int_hat{i + 1}"] = self.tau_int_hat[:, i]
        d["valid"] = self.valid
        return pd.DataFrame(d)

    def to_dict(self) -> dict:
        return {
            "method": self.method,
            "time": self.time.tolist(),
            "tau_int_hat": self.tau_int_hat.tolist(),
            "valid": self.valid.tolist(),
            "chi": self.chi.tolist(),
        }


@dataclass(frozen=True, eq=False)
class CalibrationResult:
    """Outcome of the calibration phase (online parameter estimation).

    Attributes
    ----------
    chi_initial, chi_hat : (9,)
        Starting (nominal) and final estimated base parameters.
    chi_true : (9,) or None
        Ground truth (simulation only), for the per-parameter errors.
    time_history : (H,) [s] and chi_history : (H, 9)
        Decimated evolution of chi_hat (Fig. 4).
    convergence_time_s : (9,)
        Per parameter: first time after which chi_hat stays within
        ``tolerance`` (relative) of the reference (truth if known, else the final
        value); NaN if never.
    condition_number : float
        kappa_2 of the stacked regressor of the data used (eq. 27).
    """

    chi_initial: np.ndarray
    chi_hat: np.ndarray
    chi_true: np.ndarray | None
    time_history: np.ndarray
    chi_history: np.ndarray
    convergence_time_s: np.ndarray
    condition_number: float
    tolerance: float
    settings: dict
    metadata: dict = field(default_factory=dict)

    @property
    def relative_error(self) -> np.ndarray | None:
        """(chi_hat - chi_true) / chi_true per parameter, or None without truth."""
        if self.chi_true is None:
            return None
        return (self.chi_hat - self.chi_true) / self.chi_true

    @property
    def initial_relative_error(self) -> np.ndarray | None:
        if self.chi_true is None:
            return None
        return (self.chi_initial - self.chi_true) / self.chi_true

    def to_pandas(self):
        import pandas as pd

        d = {
            "parameter": [f"chi{i + 1}" for i in range(9)],
            "initial": self.chi_initial,
            "estimated": self.chi_hat,
            "convergence_time_s": self.convergence_time_s,
        }
        if self.chi_true is not None:
            d["true"] = self.chi_true
            d["initial_error_pct"] = 100 * self.initial_relative_error
            d["error_pct"] = 100 * self.relative_error
        return pd.DataFrame(d)

    def to_dict(self, history: bool = True) -> dict:
        d = {
            "format": "llrr-calibration",
            "llrr_version": __version__,
            "chi_initial": self.chi_initial.tolist(),
            "chi_hat": self.chi_hat.tolist(),
            "chi_true": None if self.chi_true is None else self.chi_true.tolist(),
            "convergence_time_s": [None if not np.isfinite(v) else float(v) for v in self.convergence_time_s],
            "condition_number": float(self.condition_number),
            "tolerance": self.tolerance,
            "settings": self.settings,
            "metadata": self.metadata,
        }
        if history:
            d["time_history"] = self.time_history.tolist()
            d["chi_history"] = self.chi_history.tolist()
        return d

    def save(self, path) -> Path:
        """JSON, written atomically."""
        from ..simulation.recording import _json_default, atomic_write

        path = Path(path)
        text = json.dumps(self.to_dict(), indent=1, default=_json_default)
        atomic_write(path, lambda tmp: tmp.write_text(text))
        return path

    @classmethod
    def from_dict(cls, d: dict) -> "CalibrationResult":
        if not isinstance(d, dict) or d.get("format") != "llrr-calibration":
            raise CalibrationFileError("not an llrr calibration file (missing 'format': 'llrr-calibration')")
        try:
            chi_hat = np.array(d["chi_hat"], dtype=float)
            chi_initial = np.array(d["chi_initial"], dtype=float)
        except (KeyError, TypeError, ValueError) as exc:
            raise CalibrationFileError(f"calibration file: bad or missing chi_hat/chi_initial ({exc})") from None
        if chi_hat.shape != (9,) or not np.all(np.isfinite(chi_hat)):
            raise CalibrationFileError(f"calibration file: chi_hat must be 9 finite numbers, got {d.get('chi_hat')!r}")
        conv = np.array([np.nan if v is None else v for v in d.get("convergence_time_s", [None] * 9)], dtype=float)
        return cls(
            chi_initial=chi_initial,
            chi_hat=chi_hat,
            chi_true=None if d.get("chi_true") is None else np.array(d["chi_true"], dtype=float),
            time_history=np.array(d.get("time_history", []), dtype=float),
            chi_history=np.array(d.get("chi_history", []), dtype=float).reshape(-1, 9),
            convergence_time_s=conv,
            condition_number=float(d.get("condition_number", np.nan)),
            tolerance=float(d.get("tolerance", 0.02)),
            settings=d.get("settings", {}),
            metadata=d.get("metadata", {}),
        )

    @classmethod
    def load(cls, path) -> "CalibrationResult":
        from .._files import read_structured

        return cls.from_dict(read_structured(path, json.loads, json.JSONDecodeError, CalibrationFileError,
                                             "calibration", "JSON"))
