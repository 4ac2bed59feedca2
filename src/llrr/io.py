"""Reading robot logs: validation at the boundary (docs/recordings.md).

A recording is CSV or Parquet with columns ``time, q1, q2, q3, tau_a1, tau_a2,
tau_a3`` and optionally ``dq1, dq2, dq3`` (SI, radians; ``angles="deg"`` for logs
in degrees), plus optional ground truth ``q*_true, dq*_true, tau_int*`` and a
JSON sidecar ``<file>.json`` with metadata (subject height and mass, robot,
sample period).  Every problem raises :class:`RecordingError` naming the
problem, the column and the row or time.
"""

from __future__ import annotations

import difflib
import json
from pathlib import Path

import numpy as np

from .simulation.recording import Recording

__all__ = ["RecordingError", "load_recording", "REQUIRED_COLUMNS", "OPTIONAL_COLUMNS"]

REQUIRED_COLUMNS = ["time", "q1", "q2", "q3", "tau_a1", "tau_a2", "tau_a3"]
OPTIONAL_COLUMNS = ["dq1", "dq2", "dq3"]
TRUTH = {"q_true": ["q1_true", "q2_true", "q3_true"], "dq_true": ["dq1_true", "dq2_true", "dq3_true"],
         "tau_int": ["tau_int1", "tau_int2", "tau_int3"]}
KNOWN = set(REQUIRED_COLUMNS + OPTIONAL_COLUMNS + sum(TRUTH.values(), []))

#: |q| above this [rad] in a radians file looks like degrees (no joint turns more than a full circle)
DEGREES_SUSPECT_RAD = 2 * np.pi


class RecordingError(ValueError):
    """A recording cannot be used as it is; the message says what, where and how to fix it."""


def _read_table(path: Path):
    import pandas as pd

    suffix = path.suffix.lower()
    if not path.exists():
        raise RecordingError(f"{path}: no such file")
    try:
        if suffix == ".csv":
            return pd.read_csv(path)
        if suffix == ".parquet":
            return pd.read_parquet(path)
    except Exception as exc:  # pandas raises many types for malformed files
        raise RecordingError(f"{path}: cannot be read as {suffix[1:]} ({type(exc).__name__}: {exc})") from None
    raise RecordingError(f"{path}: unsupported format {suffix!r}; use .csv or .parquet")


def _metadata(path: Path) -> dict:
    side = path.with_name(path.name + ".json")
    meta = {}
    if side.exists():
        try:
            meta = json.loads(side.read_text())
        except json.JSONDecodeError as exc:
            raise RecordingError(f"{side}: metadata sidecar is not valid JSON ({exc})") from None
    if path.suffix.lower() == ".parquet":
        try:
            import pyarrow.parquet as pq

            kv = pq.read_schema(path).metadata or {}
            if b"llrr" in kv:
                meta = {**json.loads(kv[b"llrr"]), **meta}
        except Exception:
            pass
    return meta


def load_recording(path, *, angles: str = "rad", resample: bool = False, jitter_tolerance: float = 0.1,
                   sample_period: float | None = None) -> Recording:
    """Load and validate a robot log.

    Parameters
    ----------
    path : str or Path
    angles : {"rad", "deg"}
        Unit of the angle (and angular velocity) columns; degrees are converted once, here.
    resample : bool
        Put a log with gaps or jitter on a uniform grid (linear interpolation)
        instead of rejecting it.
    jitter_tolerance : float
        Largest accepted deviation of a sample interval from the nominal one, as
        a fraction of it.
    sample_period : float, optional
        Nominal period [s]; default: metadata, else the median interval.
    """
    path = Path(path)
    if angles not in ("rad", "deg"):
        raise RecordingError(f"angles = {angles!r}: allowed 'rad' or 'deg'")
    df = _read_table(path)
    cols = list(df.columns)
    missing = [c for c in REQUIRED_COLUMNS if c not in cols]
    if missing:
        hints = []
        for c in missing:
            close = difflib.get_close_matches(c, [x for x in cols if x not in KNOWN], n=1, cutoff=0.6)
            hints.append(f"'{c}'" + (f" (found '{close[0]}': misspelled?)" if close else ""))
        raise RecordingError(f"{path}: missing column(s) {', '.join(hints)}; required: {', '.join(REQUIRED_COLUMNS)}")
    has_dq = [c in cols for c in OPTIONAL_COLUMNS]
    if any(has_dq) and not all(has_dq):
        absent = [c for c, h in zip(OPTIONAL_COLUMNS, has_dq) if not h]
        raise RecordingError(f"{path}: velocity columns must be all present or all absent; missing {absent}")
    if len(df) < 3:
        raise RecordingError(f"{path}: {len(df)} rows; a recording needs at least 3 samples")
    use = REQUIRED_COLUMNS + (OPTIONAL_COLUMNS if all(has_dq) else [])
    truth_cols = [c for group in TRUTH.values() for c in group if c in cols]
    for c in use + truth_cols:
        try:
            v = df[c].to_numpy(dtype=float)
        except (TypeError, ValueError):
            raise RecordingError(f"{path}: column '{c}' is not numeric") from None
        bad = np.flatnonzero(~np.isfinite(v))
        if bad.size:
            i = int(bad[0])
            t = df["time"].iloc[i] if c != "time" else "?"
            raise RecordingError(f"{path}: column '{c}' has a {'NaN' if np.isnan(v[i]) else 'infinite'} value at row "
                                 f"{i + 2} (time {t}); {bad.size} bad value(s) in all")
    meta = _metadata(path)
    t = df["time"].to_numpy(dtype=float)
    d = np.diff(t)
    nonpos = np.flatnonzero(d <= 0)
    if nonpos.size:
        i = int(nonpos[0]) + 1
        kind = "duplicated" if d[i - 1] == 0 else "non-monotonic"
        raise RecordingError(f"{path}: {kind} timestamp at row {i + 2}: time {t[i]} after {t[i - 1]}")
    dt = sample_period or meta.get("sample_period_s") or float(np.median(d))
    dev = np.abs(d - dt) / dt
    off = np.flatnonzero(dev > jitter_tolerance)
    if off.size and not resample:
        i = int(off[0]) + 1
        what = "gap" if d[i - 1] > dt else "jitter"
        raise RecordingError(
            f"{path}: {what} in the sample period at row {i + 2} (time {t[i]}): interval {d[i - 1]:.6g} s vs "
            f"nominal {dt:.6g} s (tolerance {100 * jitter_tolerance:.0f} %); {off.size} such interval(s); "
            "pass resample=True (--resample) to interpolate onto a uniform grid")
    conv = np.pi / 180 if angles == "deg" else 1.0

    def arr(names, scale=1.0):
        return np.column_stack([df[c].to_numpy(dtype=float) for c in names]) * scale

    q = arr(["q1", "q2", "q3"], conv)
    if angles == "rad":
        big = np.flatnonzero(np.abs(q).max(axis=1) > DEGREES_SUSPECT_RAD)
        if big.size:
            i = int(big[0])
            j = int(np.argmax(np.abs(q[i])))
            raise RecordingError(
                f"{path}: column 'q{j + 1}' = {q[i, j]:.4g} at row {i + 2} (time {t[i]}) looks like degrees in a "
                "radians file; pass angles='deg' (--angles deg)")
    tau = arr(["tau_a1", "tau_a2", "tau_a3"])
    dq = arr(OPTIONAL_COLUMNS, conv) if all(has_dq) else None
    truth = {k: (arr(v, conv if k != "tau_int" else 1.0) if all(c in cols for c in v) else None)
             for k, v in TRUTH.items()}
    if off.size and resample:
        grid = t[0] + dt * np.arange(int(np.floor((t[-1] - t[0]) / dt + 1e-9)) + 1)
        interp = lambda a: None if a is None else np.column_stack([np.interp(grid, t, a[:, j]) for j in range(3)])
        q, tau, dq = interp(q), interp(tau), interp(dq)
        truth = {k: interp(v) for k, v in truth.items()}
        t = grid
        meta = {**meta, "resampled": True}
    derived = dq is None
    if derived:
        dq = np.gradient(q, t, axis=0)
    meta = {**meta, "source_file": str(path), "sample_period_s": dt, "dq_derived_from_q": derived,
            "angles_unit_in_file": angles}
    return Recording(time=t, q=q, dq=dq, tau_a=tau, q_true=truth["q_true"], dq_true=truth["dq_true"],
                     tau_int=truth["tau_int"], metadata=meta)
