"""Log formats: a TOML that maps a user's file to llrr's recording (docs/log-formats.md).

A format file says where each signal of a log is and in which unit and convention: the time column and its unit,
each joint's angle (unit, sign, zero offset), its velocity (or none: then it is derived from the angle and the log
gives no valid estimate, docs/recordings.md "A log without velocity"), its torque or motor current (currents go
through the robot's drive gains, as for llrr's own logs), optional target angle and velocity, the delimiter,
and whether the file has a header (columns by name) or not (columns by index, counted from ``index_base``).

:func:`read_log` converts a file once, at the edge, into llrr's own columns in SI (``time, q1..qn, dq1..dqn,
tau_a1..tau_an`` or ``i1..in``, ``q1_d..``, ``dq1_d..``), with the file's line number of every row; everything else
(jitter, gaps, resampling, ranges, limits, the robot's own sign and zero offset) is :func:`llrr.io.load_recording`'s,
unchanged.  A row that cannot be read (a wrong number of fields, a value that is not a number) is refused with its
line number, or dropped and counted (``drop_bad_rows``).

Built-in formats (:func:`builtin_formats`): ``llrr`` (llrr's own columns, docs/recordings.md: read as without a
format) and ``ur-csv`` (the Universal Robots logs of ../shared/datasets/ur10e: no header, time [s], q1..q6 [rad],
dq1..dq6 [rad/s], motor currents i1..i6 [A]).
"""

from __future__ import annotations

import csv
import io as _io
import tomllib
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Annotated, Literal, Optional, Union

import numpy as np
from pydantic import (AfterValidator, BaseModel, ConfigDict, Field, StrictBool, StrictInt, StrictStr, ValidationError,
                      field_validator)

from .io import RecordingError

__all__ = ["LogFormat", "FormatError", "load_format", "builtin_formats", "read_log", "ReadLog", "LLRR_FORMAT"]

#: the name of llrr's own format (docs/recordings.md): the file is read as it is, without a format
LLRR_FORMAT = "llrr"
#: seconds per unit of the time column
TIME_SCALE = {"s": 1.0, "ms": 1e-3, "us": 1e-6}
#: radians per unit of an angle column
ANGLE_SCALE = {"rad": 1.0, "deg": np.pi / 180.0}
#: rad/s per unit of a velocity column
VELOCITY_SCALE = {"rad/s": 1.0, "deg/s": np.pi / 180.0, "rpm": 2.0 * np.pi / 60.0}
#: N m per unit of a torque column
TORQUE_SCALE = {"N m": 1.0, "N mm": 1e-3}
#: A per unit of a current column
CURRENT_SCALE = {"A": 1.0, "mA": 1e-3}


class FormatError(RecordingError):
    """A format file is malformed, or does not fit the robot or the log; the message names the file and field."""


class _F(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


def _column(v):
    if isinstance(v, str) and not v:
        raise ValueError("a column's name must not be empty")
    if isinstance(v, int) and v < 0:
        raise ValueError("a column's index must be >= 0")
    return v


#: a column: its name (a file with a header) or its index (without one, counted from ``format.index_base``)
Column = Annotated[Union[StrictInt, StrictStr], AfterValidator(_column)]


class _Time(_F):
    column: Column
    unit: Literal["s", "ms", "us"] = "s"


class _Angle(_F):
    column: Column
    unit: Literal["rad", "deg"] = "rad"


class _Velocity(_F):
    column: Column
    unit: Literal["rad/s", "deg/s", "rpm"] = "rad/s"


class _Torque(_F):
    column: Column
    unit: Literal["N m", "N mm"] = "N m"


class _Current(_F):
    column: Column
    unit: Literal["A", "mA"] = "A"


class _Joint(_F):
    angle: _Angle
    sign: Literal[1, -1] = 1  # the file's positive direction against llrr's log: all of the joint's columns
    zero_offset: float = 0.0  # in the angle's unit: angle = sign * value + zero_offset
    velocity: Optional[_Velocity] = None  # None: derived from the angle (no valid estimate: no measured velocity)
    torque: Optional[_Torque] = None
    current: Optional[_Current] = None
    target_angle: Optional[_Angle] = None
    target_velocity: Optional[_Velocity] = None

    @field_validator("zero_offset")
    @classmethod
    def _finite(cls, v):
        if not np.isfinite(v):
            raise ValueError("must be a finite number")
        return v


class _Section(_F):
    name: Optional[StrictStr] = None
    description: str = ""
    delimiter: StrictStr = ","
    header: StrictBool = True
    index_base: Literal[0, 1] = 1  # header = false: columns by index, counted from 0 or 1
    sampling: Literal["regular", "irregular"] = "regular"  # irregular: resampled on the real timestamps
    sample_period_s: Optional[float] = Field(None, gt=0, le=1)

    @field_validator("delimiter")
    @classmethod
    def _one_char(cls, v):
        if len(v) != 1 or v in "\"\r\n":
            raise ValueError("must be one character (\",\", \";\", \"\\t\", \" \"), not a quote or a line break")
        return v


class _File(_F):
    format: _Section = _Section()
    time: _Time
    joints: dict[str, _Joint] = Field(min_length=1)


@dataclass(frozen=True)
class LogFormat:
    """A validated format file (:func:`load_format`): ``spec`` (the TOML's content) and ``source`` (its path or
    ``built-in (NAME)``)."""

    spec: _File
    source: str

    @property
    def name(self) -> str:
        return self.spec.format.name or Path(self.source).stem

    @property
    def irregular(self) -> bool:
        return self.spec.format.sampling == "irregular"


def _formats_dir():
    return resources.files("llrr").joinpath("formats")


def builtin_formats() -> tuple[str, ...]:
    """Names of the built-in formats, ``llrr`` first."""
    found = sorted(p.name.removesuffix(".toml") for p in _formats_dir().iterdir() if p.name.endswith(".toml"))
    return (LLRR_FORMAT, *found)


def _shown(v) -> str:
    s = repr(v)
    return s if len(s) <= 60 else s[:57] + "..."


def parse_format(text: str, source: str) -> LogFormat:
    """A :class:`LogFormat` from a TOML's text; every problem raises :class:`FormatError` naming ``source``, the
    field and its value."""
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise FormatError(f"{source}: not valid TOML ({exc})") from None
    try:
        return LogFormat(_File.model_validate(data), source)
    except ValidationError as exc:
        lines = []
        for e in exc.errors():
            loc = ".".join(str(p) for p in e["loc"]) or "(root)"
            inp = e.get("input")
            shown = "" if isinstance(inp, dict) or e["type"] == "missing" else f" = {_shown(inp)}"
            lines.append(f"field '{loc}'{shown}: {e['msg'].removeprefix('Value error, ')}")
        raise FormatError(f"{source}: invalid log format: " + "; ".join(lines)) from None


def load_format(name_or_path) -> Optional[LogFormat]:
    """A built-in format by name (:func:`builtin_formats`; ``llrr``: None, llrr's own columns) or a format file."""
    if isinstance(name_or_path, LogFormat):
        return name_or_path
    key = str(name_or_path)
    if key == LLRR_FORMAT:
        return None
    if "/" not in key and "\\" not in key and not key.endswith(".toml") and not Path(key).is_file():
        f = _formats_dir().joinpath(f"{key}.toml")
        if not f.is_file():
            raise FormatError(f"--format {key!r}: no such built-in format (built in: {', '.join(builtin_formats())}) "
                              "and no such file; give a format TOML's path (docs/log-formats.md)")
        return parse_format(f.read_text(), f"built-in format ({key})")
    path = Path(key)
    if not path.is_file():
        raise FormatError(f"--format {key}: no such file (built in: {', '.join(builtin_formats())})")
    return parse_format(path.read_text(), str(path))


@dataclass(frozen=True)
class ReadLog:
    """A file read through a format: ``frame`` (pandas, llrr's own columns in SI), ``lines`` (the file's line
    number of each of its rows, 1-based) and ``bad`` (line -> why: the unreadable rows, dropped)."""

    frame: object
    lines: np.ndarray
    bad: dict


def _joint_order(fmt: LogFormat, robot) -> tuple[str, ...]:
    names = ("hip", "knee", "ankle") if robot is None else tuple(robot.joint_names)
    given = list(fmt.spec.joints)
    unknown = [j for j in given if j not in names]
    missing = [j for j in names if j not in given]
    if unknown or missing:
        who = "the paper robot" if robot is None else f"robot {robot.name!r}"
        raise FormatError(f"{fmt.source}: field 'joints': the format's joints ({', '.join(given)}) are not those of "
                          f"{who} ({', '.join(names)}): " + "; ".join(
                              ([f"not the robot's: {', '.join(unknown)}"] if unknown else [])
                              + ([f"missing: {', '.join(missing)}"] if missing else [])))
    return names


def _split_lines(text: str, delimiter: str):
    """Each non-empty line's fields and its 1-based line number."""
    raw = text.splitlines()
    rows = csv.reader(_io.StringIO("\n".join(raw)), delimiter=delimiter, skipinitialspace=delimiter != " ")
    out, numbers = [], []
    for k, fields in enumerate(rows):
        if k < len(raw) and not raw[k].strip():
            continue
        out.append([f.strip() for f in fields])
        numbers.append(k + 1)
    return out, np.asarray(numbers, dtype=np.int64)


def read_log(path, fmt: LogFormat, robot=None, *, drop_bad_rows: bool = False) -> ReadLog:
    """Read ``path`` through ``fmt`` into llrr's columns (module docstring).  A row with the wrong number of fields
    or a non-number in a column the format reads is refused naming its line, or dropped and counted with
    ``drop_bad_rows``."""
    import pandas as pd

    path = Path(path)
    if not path.exists():
        raise RecordingError(f"{path}: no such file")
    spec, src = fmt.spec, fmt.source
    names = _joint_order(fmt, robot)
    joints = [spec.joints[j] for j in names]
    kinds = {("current" if js.current is not None else "torque" if js.torque is not None else None) for js in joints}
    for j, js in zip(names, joints):
        if (js.current is None) == (js.torque is None):
            raise FormatError(f"{src}: field 'joints.{j}': give its torque or its current (one of them, not "
                              f"{'both' if js.current is not None else 'neither'})")
    if len(kinds) > 1:
        raise FormatError(f"{src}: field 'joints': every joint logs torque or every joint logs current, not a mix")
    current = kinds == {"current"}
    if current and (robot is None or robot.actuation.kind != "current"):
        who = "the paper robot" if robot is None else f"robot {robot.name!r}"
        raise FormatError(f"{src}: field 'joints.{names[0]}.current': {who} has torque drives (no drive gains to "
                          "turn a current into a torque); give its torque column, or a current-driven robot (--robot)")
    for what in ("velocity", "target_angle", "target_velocity"):
        have = [getattr(js, what) is not None for js in joints]
        if any(have) and not all(have):
            absent = [j for j, h in zip(names, have) if not h]
            raise FormatError(f"{src}: field 'joints.{absent[0]}.{what}': given for some joints, not for "
                              f"{', '.join(absent)}: all joints or none")
    try:
        text = path.read_text(encoding="utf-8-sig")
    except UnicodeDecodeError as exc:
        raise RecordingError(f"{path}: not a text file ({exc})") from None
    rows, lines = _split_lines(text, spec.format.delimiter)
    header = None
    if spec.format.header:
        if not rows:
            raise RecordingError(f"{path}: empty file (the format {src} expects a header line)")
        header, rows, lines = rows[0], rows[1:], lines[1:]
    if not rows:
        raise RecordingError(f"{path}: no data rows")
    width = np.array([len(r) for r in rows])
    expected = len(header) if header is not None else int(np.bincount(width).argmax())  # the file's own width

    def index(col, field):
        if header is not None:
            if isinstance(col, int):
                raise FormatError(f"{src}: field '{field}' = {col!r}: the format has a header (format.header = true): "
                                  "name the column")
            if col not in header:
                import difflib

                close = difflib.get_close_matches(col, header, n=1, cutoff=0.6)
                raise FormatError(f"{src}: field '{field}' = {col!r}: no such column in {path} (columns: "
                                  f"{', '.join(header[:40])})" + (f"; '{close[0]}'?" if close else ""))
            return header.index(col)
        if isinstance(col, str):
            raise FormatError(f"{src}: field '{field}' = {col!r}: the format has no header (format.header = false): "
                              f"give the column's index (counted from {spec.format.index_base})")
        k = col - spec.format.index_base
        if not 0 <= k < expected:
            raise FormatError(f"{src}: field '{field}' = {col}: {path} has {expected} columns (indices "
                              f"{spec.format.index_base}..{expected - 1 + spec.format.index_base})")
        return k

    # (output column, file column index, scale, sign, offset, format field)
    plan = [("time", index(spec.time.column, "time.column"), TIME_SCALE[spec.time.unit], 1.0, 0.0, "time.column")]
    for i, (j, js) in enumerate(zip(names, joints), start=1):
        a = ANGLE_SCALE[js.angle.unit]
        plan.append((f"q{i}", index(js.angle.column, f"joints.{j}.angle.column"), a, js.sign, js.zero_offset * a,
                     f"joints.{j}.angle"))
        if js.velocity is not None:
            plan.append((f"dq{i}", index(js.velocity.column, f"joints.{j}.velocity.column"),
                         VELOCITY_SCALE[js.velocity.unit], js.sign, 0.0, f"joints.{j}.velocity"))
        if current:
            plan.append((f"i{i}", index(js.current.column, f"joints.{j}.current.column"),
                         CURRENT_SCALE[js.current.unit], js.sign, 0.0, f"joints.{j}.current"))
        else:
            plan.append((f"tau_a{i}", index(js.torque.column, f"joints.{j}.torque.column"),
                         TORQUE_SCALE[js.torque.unit], js.sign, 0.0, f"joints.{j}.torque"))
        if js.target_angle is not None:
            t = ANGLE_SCALE[js.target_angle.unit]
            plan.append((f"q{i}_d", index(js.target_angle.column, f"joints.{j}.target_angle.column"), t, js.sign,
                         js.zero_offset * t, f"joints.{j}.target_angle"))
        if js.target_velocity is not None:
            plan.append((f"dq{i}_d", index(js.target_velocity.column, f"joints.{j}.target_velocity.column"),
                         VELOCITY_SCALE[js.target_velocity.unit], js.sign, 0.0, f"joints.{j}.target_velocity"))
    bad = {}
    wrong = np.flatnonzero(width != expected)
    for k in wrong:
        bad[int(lines[k])] = f"{width[k]} fields where the file has {expected}"
    ok = width == expected
    grid = [r for r, g in zip(rows, ok) if g]
    kept_lines = lines[ok]
    data = {}
    for out, k, scale, sign, offset, field in plan:
        col = np.array([r[k] for r in grid], dtype=object)
        num = pd.to_numeric(pd.Series(col), errors="coerce").to_numpy(dtype=float)
        nan_text = np.array([isinstance(s, str) and s.strip().lower() in ("nan", "+nan", "-nan") for s in col])
        for m in np.flatnonzero(np.isnan(num) & ~nan_text):
            bad.setdefault(int(kept_lines[m]), f"the {field.removesuffix('.column')} column is not a number: "
                                               f"{_shown(col[m])}")
        with np.errstate(over="ignore", invalid="ignore"):
            data[out] = sign * num * scale + offset
    if bad and not drop_bad_rows:
        first = min(bad)
        raise RecordingError(f"{path}: row {first}: {bad[first]}; {len(bad)} such row(s)"
                             + _listed(bad) + "; pass --drop-bad-rows (drop_bad_rows=True) to drop and count them")
    frame = pd.DataFrame(data)
    keep = np.array([int(n) not in bad for n in kept_lines], dtype=bool)
    frame = frame[keep].reset_index(drop=True)
    return ReadLog(frame=frame, lines=kept_lines[keep], bad=bad)


def _listed(bad: dict, k: int = 10) -> str:
    rows = sorted(bad)
    return f" (rows {', '.join(map(str, rows[:k]))}{', ...' if len(rows) > k else ''})" if len(rows) > 1 else ""
