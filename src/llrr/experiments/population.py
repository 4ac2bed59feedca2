"""Population studies: every method on a seeded sample of virtual subjects, on Dask (docs/population.md).

One subject = one :func:`llrr.experiments.study.run_study` (calibration, squat, leg press, every method,
the metrics and the 18 requirement checks) with a true subject, nominal model, sensor SNR and robot
friction drawn for it.  Subject ``i``'s draws come from ``numpy.random.SeedSequence(seed, spawn_key=(i,))``
(= ``SeedSequence(seed).spawn(N)[i]`` for any ``N > i``): they depend on the study's seed and the subject's
index only, so ``--subjects 8`` is a prefix of ``--subjects 16`` and the rows are the same for any number of
workers, any scheduler and any order of completion.

Each finished subject is written at once as ``OUT/rows/subject=NNNNN/part.parquet`` (temporary file, then
``os.replace``): an interrupted run keeps every finished subject, and ``resume=True`` runs only the others.
A subject whose study raises (a calibration refused, a scenario out of range) becomes rows with
``status = "failed"`` and the reason; the sweep goes on.
"""

from __future__ import annotations

import json
import math
import os
import re
import tempfile
import time
import tomllib
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Annotated, Callable

import numpy as np
from pydantic import AfterValidator, BaseModel, ConfigDict, Field, field_validator

from .._files import new_file_mode
from .._outputs import OutputError, check_output, folder_lock, lock_path, transaction
from .._version import __version__
from ..parameters import SUBJECT_HEIGHT_RANGE, SUBJECT_MAX_MASS
from ..evaluation.metrics import METRIC_NAMES
from ..evaluation.requirements import REQUIREMENTS
from ..simulation.scenario import ScenarioError, validated
from .study import StudyConfig, methods, run_study

__all__ = ["PopulationConfig", "PopulationError", "SubjectDraw", "draw_subject", "run_subject", "run_population",
           "load_population_config", "read_rows", "read_manifest", "local_cluster", "completed_subjects", "summarize",
           "PopulationSummary", "check_population_folder", "check_run_options", "check_figure", "EXERCISES", "JOINTS"]

EXERCISES = ("squat", "leg_press")
JOINTS = ("hip", "knee", "ankle")
#: Table 2's viscous friction [N m s/rad], which the drawn scale multiplies
TABLE2_VISCOUS = (100.0, 100.0, 60.0)
#: the smallest body mass the anthropometric model is used for [kg]
MIN_MASS_KG = 30.0


class PopulationError(ValueError):
    """A population configuration or output folder cannot be used; the message names it."""


def _methods() -> tuple[str, ...]:
    """Every registered method (llrr.estimators.registry): each has a row per subject and exercise."""
    return methods()


# ------------------------------------------------------------------------------------------ configuration
class _M(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


def _ordered(v):
    if not v[0] <= v[1]:
        raise ValueError(f"lower end {v[0]} must not exceed upper end {v[1]}")
    return v


class SubjectRanges(_M):
    """Who the subjects are: height and BMI uniform in the ranges, segments off the tables by the spreads."""

    height_m: tuple[float, float] = (1.44, 1.85)
    bmi: tuple[float, float] = (18.5, 24.8)
    mass_spread: float = Field(0.10, ge=0.0, le=0.5)  # each segment's mass: table x (1 + U(-s, s))
    com_spread: float = Field(0.05, ge=0.0, le=0.5)  # each segment's CoM fraction: table x (1 + U(-s, s))
    inertia_spread: float = Field(0.10, ge=0.0, le=0.5)  # each link's inertia: rod rule x (1 + U(-s, s))

    @field_validator("height_m")
    @classmethod
    def _height(cls, v):
        lo, hi = SUBJECT_HEIGHT_RANGE
        if not (lo <= v[0] and v[1] <= hi):
            raise ValueError(f"the robot is built for {lo}-{hi} m")
        return _ordered(v)

    @field_validator("bmi")
    @classmethod
    def _bmi(cls, v, info):
        if not (10.0 <= v[0] and v[1] <= 60.0):
            raise ValueError("allowed range is [10, 60] kg/m^2")
        v = _ordered(v)
        h = info.data.get("height_m")
        if h is not None:  # mass = bmi x height^2 must stay within the model's limits
            heaviest, lightest = v[1] * h[1] ** 2, v[0] * h[0] ** 2
            if heaviest > SUBJECT_MAX_MASS:
                raise ValueError(f"the heaviest subject ({v[1]} x {h[1]}^2 = {heaviest:.1f} kg) exceeds the "
                                 f"robot's {SUBJECT_MAX_MASS:g} kg; lower bmi[1] to <= "
                                 f"{SUBJECT_MAX_MASS / h[1] ** 2:.2f} or height_m[1]")
            if lightest < MIN_MASS_KG:
                raise ValueError(f"the lightest subject ({v[0]} x {h[0]}^2 = {lightest:.1f} kg) is below "
                                 f"{MIN_MASS_KG:g} kg")
        return v


def _range(lo: float, hi: float, unit: str = ""):
    """A ``[low, high]`` pair within ``[lo, hi]``, low <= high (the validation of every drawn range)."""

    def check(v):
        if not (lo <= v[0] and v[1] <= hi):
            raise ValueError(f"allowed range is [{lo:g}, {hi:g}]{' ' + unit if unit else ''}")
        return _ordered(v)

    return Annotated[tuple[float, float], AfterValidator(check)]


class ModelRanges(_M):
    """The nominal (controller and estimator) model: each BSIP off the truth by +-uncertainty, random sign."""

    uncertainty: _range(0.0, 0.9) = (0.2, 0.2)


class SensorRanges(_M):
    snr_db: _range(0.0, 200.0, "dB") = (30.0, 50.0)  # on q and dq, uniform


class RobotRanges(_M):
    """The robot's friction, per joint independently: viscous (known to the estimators) and Coulomb (not)."""

    viscous_scale: _range(0.0, 10.0) = (0.8, 1.2)  # x Table 2's (100, 100, 60) N m s/rad
    coulomb_nm: _range(0.0, 100.0, "N m") = (0.0, 0.5)  # kinetic Coulomb friction [N m]


class ExerciseSettings(_M):
    """Durations (the population's squat is shorter than the paper's 4 minutes; docs/population.md)."""

    calibration_s: float = Field(30.0, ge=5.0, le=600.0)  # eq. 28, subject relaxed (paper: 30 s)
    squat_repetitions: int = Field(3, ge=1, le=25)  # 12 s each (paper: 20); also requirements 5, 13
    requirements: bool = True  # the experiments behind the 18 requirement checks
    reference: bool = True  # also run `llrr reproduce`'s single subject for the report's comparison


class PopulationConfig(_M):
    """A population study (defaults: ``llrr/scenarios/population.toml``, docs/population.md)."""

    subjects: int = Field(200, ge=1, le=100_000)
    seed: int = Field(0, ge=0, le=2**63 - 1)
    subject: SubjectRanges = SubjectRanges()
    model: ModelRanges = ModelRanges()
    sensors: SensorRanges = SensorRanges()
    robot: RobotRanges = RobotRanges()
    exercises: ExerciseSettings = ExerciseSettings()

    @classmethod
    def from_dict(cls, data: dict, source: str = "population configuration") -> "PopulationConfig":
        return validated(cls, data, source, PopulationError)

    def with_overrides(self, *, subjects=None, seed=None) -> "PopulationConfig":
        d = self.model_dump()
        if subjects is not None:
            d["subjects"] = subjects
        if seed is not None:
            d["seed"] = seed
        return PopulationConfig.from_dict(d, source="command line")


def load_population_config(path=None) -> PopulationConfig:
    """The TOML at ``path``, or the defaults (``llrr/scenarios/population.toml``)."""
    if path is None:
        text = resources.files("llrr").joinpath("scenarios", "population.toml").read_text()
        return PopulationConfig.from_dict(tomllib.loads(text), source="built-in population.toml")
    from .._files import read_structured

    data = read_structured(path, tomllib.loads, tomllib.TOMLDecodeError, PopulationError, "population", "TOML")
    return PopulationConfig.from_dict(data, source=str(path))


# ------------------------------------------------------------------------------------------ one subject
@dataclass(frozen=True)
class SubjectDraw:
    """What was drawn for one subject (all from its own child seed)."""

    index: int
    height_m: float
    mass_kg: float
    bmi: float
    segment_mass_factor: tuple
    segment_com_factor: tuple
    segment_inertia_factor: tuple
    uncertainty: float
    uncertainty_signs: tuple  # 9 signs, rows m, b, I
    snr_db: float
    viscous_friction: tuple
    coulomb_nm: tuple
    scenario_seed: int

    def to_dict(self) -> dict:
        return dict(self.__dict__)


def _seed_sequence(seed: int, index: int) -> np.random.SeedSequence:
    """Subject ``index``'s seed: ``SeedSequence(seed).spawn(n)[index]`` for any n > index."""
    return np.random.SeedSequence(seed, spawn_key=(index,))


def draw_subject(cfg: PopulationConfig, index: int) -> SubjectDraw:
    """Subject ``index``'s conditions; depends on ``cfg``'s ranges, its seed and ``index`` only."""
    rng = np.random.default_rng(_seed_sequence(cfg.seed, index))
    s, r = cfg.subject, cfg.robot
    # fixed order of draws: the same seed and index give the same subject
    height = float(rng.uniform(*s.height_m))
    bmi = float(rng.uniform(*s.bmi))
    fm = 1.0 + s.mass_spread * rng.uniform(-1.0, 1.0, 3)
    fc = 1.0 + s.com_spread * rng.uniform(-1.0, 1.0, 3)
    fi = 1.0 + s.inertia_spread * rng.uniform(-1.0, 1.0, 3)
    u = float(rng.uniform(*cfg.model.uncertainty))
    signs = np.where(rng.random(9) < 0.5, -1.0, 1.0)
    snr = float(rng.uniform(*cfg.sensors.snr_db))
    visc = np.asarray(TABLE2_VISCOUS) * rng.uniform(*r.viscous_scale, 3)
    coul = rng.uniform(*r.coulomb_nm, 3)
    scenario_seed = int(rng.integers(0, 2**31 - 2000))  # the scenarios' noise seeds (the study adds offsets)
    t = lambda a: tuple(float(x) for x in a)  # noqa: E731
    return SubjectDraw(index, height, bmi * height**2, bmi, t(fm), t(fc), t(fi), u, t(signs), snr, t(visc),
                       t(coul), scenario_seed)


def study_config(cfg: PopulationConfig, d: SubjectDraw) -> StudyConfig:
    """The :class:`StudyConfig` of one subject (the study's own settings otherwise)."""
    signs = d.uncertainty_signs
    ex = cfg.exercises
    return StudyConfig(
        seed=d.scenario_seed, snr_db=d.snr_db, uncertainty=d.uncertainty, requirements=ex.requirements,
        scenario_overrides={
            "all": {
                "uncertainty_pattern": [list(signs[0:3]), list(signs[3:6]), list(signs[6:9])],
                "subject": {"model": "anthropometric", "height_m": d.height_m, "mass_kg": d.mass_kg,
                            "segment_mass_factor": list(d.segment_mass_factor),
                            "segment_com_factor": list(d.segment_com_factor),
                            "segment_inertia_factor": list(d.segment_inertia_factor)},
                "plant": {"viscous_friction": list(d.viscous_friction), "coulomb_nm": list(d.coulomb_nm)},
            },
            "calibration": {"duration_s": ex.calibration_s},
            "squat": {"trajectory": {"repetitions": ex.squat_repetitions}},
        },
    )


def _param_columns(d: SubjectDraw) -> dict:
    """The drawn conditions and the true link parameters, as row columns."""
    row = {"height_m": d.height_m, "mass_kg": d.mass_kg, "bmi": d.bmi, "uncertainty": d.uncertainty,
           "snr_db": d.snr_db, "scenario_seed": d.scenario_seed}
    for name, v in (("segment_mass_factor", d.segment_mass_factor), ("segment_com_factor", d.segment_com_factor),
                    ("segment_inertia_factor", d.segment_inertia_factor), ("viscous_friction", d.viscous_friction),
                    ("coulomb_nm", d.coulomb_nm)):
        for j, x in zip(JOINTS, v):
            row[f"{name}_{j}"] = x
    for k, (p, j) in enumerate((p, j) for p in ("m", "b", "I") for j in JOINTS):
        row[f"uncertainty_sign_{p}_{j}"] = d.uncertainty_signs[k]
    return row


def _true_params(cfg: PopulationConfig, d: SubjectDraw) -> dict:
    try:
        p = study_config(cfg, d).scenario("squat").true_parameters()
    except (ScenarioError, ValueError):
        return {}
    return {f"true_{name}_{j}": float(v) for name, arr in (("mass", p.masses), ("com", p.com),
                                                           ("inertia", p.inertia)) for j, v in zip(JOINTS, arr)}


def _columns() -> list[tuple[str, str]]:
    """Every row column and its Arrow type (the same for every subject, finished or failed)."""
    cols = [("exercise", "string"), ("method", "string"), ("status", "string"), ("reason", "string")]
    cols += [(k, "float64") for k in ("height_m", "mass_kg", "bmi", "uncertainty", "snr_db")]
    cols += [("scenario_seed", "int64")]
    for name in ("segment_mass_factor", "segment_com_factor", "segment_inertia_factor", "viscous_friction",
                 "coulomb_nm"):
        cols += [(f"{name}_{j}", "float64") for j in JOINTS]
    cols += [(f"uncertainty_sign_{p}_{j}", "float64") for p in ("m", "b", "I") for j in JOINTS]
    cols += [(f"true_{n}_{j}", "float64") for n in ("mass", "com", "inertia") for j in JOINTS]
    cols += [("calibration_error_max", "float64")]
    cols += [(f"{m}_{j}", "float64") for m in METRIC_NAMES for j in JOINTS]
    for r in REQUIREMENTS:
        for c, t in _req_value_columns(r):
            cols.append((c, t))
        cols += [(f"req{r.id:02d}_passed", "bool"), (f"req{r.id:02d}_note", "string")]
    cols += [("requirements_passed", "int64")]
    return cols


def _req_value_columns(r) -> list[tuple[str, str]]:
    if isinstance(r.threshold, tuple):
        return [(f"req{r.id:02d}_value_{j}", "float64") for j in JOINTS[:2]]
    if isinstance(r.threshold, (int, float)):
        return [(f"req{r.id:02d}_value", "float64")]
    return [(f"req{r.id:02d}_value", "string")]


def _req_columns(r, res) -> dict:
    out = {f"req{r.id:02d}_passed": bool(res.passed), f"req{r.id:02d}_note": res.note}
    cols = _req_value_columns(r)
    v = res.value
    if len(cols) == 2:
        vals = list(v) if isinstance(v, (list, tuple)) else [None, None]
        for (c, _), x in zip(cols, vals):
            out[c] = _num(x)
    elif cols[0][1] == "float64":
        out[cols[0][0]] = _num(v) if not isinstance(v, str) else None
        if isinstance(v, str):
            out[f"req{r.id:02d}_note"] = (res.note or v)
    else:
        out[cols[0][0]] = None if v is None else str(v)
    return out


def _num(x):
    if x is None or isinstance(x, str):
        return None
    return float(x)


def run_subject(cfg: PopulationConfig, index: int) -> "pd.DataFrame":  # noqa: F821
    """The rows of subject ``index`` (one per exercise x method); never raises for a failed study."""
    d = draw_subject(cfg, index)
    base = {**_param_columns(d), **_true_params(cfg, d)}
    rows = []
    try:
        res = run_study(study_config(cfg, d))
    except Exception as exc:  # noqa: BLE001 - a failed subject is a row with its reason, not a crashed sweep
        reason = f"{type(exc).__name__}: {exc}"
        rows = [{**base, "exercise": ex, "method": m, "status": "failed", "reason": reason}
                for ex in EXERCISES for m in _methods()]
    else:
        cal = res.calibration
        cal_err = None if cal.relative_error is None else float(np.max(np.abs(cal.relative_error)))
        not_run = res.extra.get("calibration_batch_error", "not run")
        for ex in EXERCISES:
            for m in _methods():
                if m not in res.metrics[ex]:  # a calibrated method whose batch calibration was refused
                    rows.append({**base, "exercise": ex, "method": m, "status": "failed",
                                 "reason": f"batch calibration refused: {not_run}", "calibration_error_max": cal_err})
                    continue
                row = {**base, "exercise": ex, "method": m, "status": "ok", "reason": "",
                       "calibration_error_max": cal_err}
                for name, vals in res.metrics[ex][m].to_dict().items():
                    for j, v in zip(JOINTS, vals):
                        row[f"{name}_{j}"] = _num(v)
                if res.requirements:
                    reqs = res.requirements[m]
                    for r in REQUIREMENTS:
                        row.update(_req_columns(r, reqs[r.id]))
                    row["requirements_passed"] = int(sum(x.passed for x in reqs.values()))
                rows.append(row)
    return _frame(rows)


def _frame(rows: list[dict]):
    import pandas as pd

    cols = _columns()
    df = pd.DataFrame(rows).reindex(columns=[c for c, _ in cols])
    for c, t in cols:
        if t == "float64":
            df[c] = df[c].astype("float64")
        elif t == "int64":
            df[c] = df[c].astype("Int64")
        elif t == "bool":
            df[c] = df[c].astype("boolean")
        else:
            df[c] = df[c].astype("string")
    return df


def _arrow_schema():
    import pyarrow as pa

    types = {"float64": pa.float64(), "int64": pa.int64(), "bool": pa.bool_(), "string": pa.string()}
    return pa.schema([(c, types[t]) for c, t in _columns()])


# ------------------------------------------------------------------------------------------ output folder
ROWS = "rows"
MANIFEST = "population.json"


def _subject_dir(out: Path, index: int) -> Path:
    return Path(out) / ROWS / f"subject={index:05d}"


def write_subject(out, index: int, df) -> Path:
    """Write one subject's rows atomically (temporary file, then ``os.replace``)."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    folder = _subject_dir(out, index)
    folder.mkdir(parents=True, exist_ok=True)
    table = pa.Table.from_pandas(df, schema=_arrow_schema(), preserve_index=False)
    fd, tmp = tempfile.mkstemp(prefix=".part.", suffix=".tmp", dir=folder)
    os.close(fd)
    try:
        pq.write_table(table, tmp)
        os.chmod(tmp, new_file_mode(folder / "part.parquet"))  # the user's umask, not mkstemp's 0600
        os.replace(tmp, folder / "part.parquet")
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    return folder / "part.parquet"


def completed_subjects(out) -> set[int]:
    """Indices of the subjects whose rows are on disk."""
    root = Path(out) / ROWS
    if not root.is_dir():
        return set()
    done = set()
    for p in root.glob("subject=*/part.parquet"):
        try:
            done.add(int(p.parent.name.split("=", 1)[1]))
        except ValueError:
            continue
    return done


def read_rows(out, check: bool = True):
    """All rows of a population folder, sorted by (subject, exercise, method).

    With ``check`` (and a manifest), every subject's drawn conditions must be those its index gives under the
    manifest's configuration: rows of two studies (another seed or ranges) are never read as one.
    """
    import pyarrow as pa
    import pyarrow.parquet as pq

    out = Path(out)
    root = out / ROWS
    parts = []
    for i in sorted(completed_subjects(out)):
        path = _subject_dir(out, i) / "part.parquet"
        try:
            t = pq.read_table(path, schema=_arrow_schema())
        except (OSError, ValueError, pa.ArrowException) as exc:
            raise PopulationError(f"{path}: not readable as a subject's rows ({exc})") from None
        parts.append(t.add_column(0, "subject", pa.array(np.full(t.num_rows, i, dtype=np.int64))))
    if not parts:
        raise PopulationError(f"{root}: no subject rows")
    df = pa.concat_tables(parts).to_pandas(types_mapper=_types_mapper)
    df = df.sort_values(["subject", "exercise", "method"], kind="mergesort").reset_index(drop=True)
    if check and (out / MANIFEST).exists():
        _check_draws(out, df, read_manifest(out))
    return df


#: the drawn conditions a subject's rows must match (exactly: the same draws give the same doubles)
_DRAWN = ("height_m", "mass_kg", "snr_db", "uncertainty", "scenario_seed")


def _check_draws(out: Path, df, cfg: "PopulationConfig") -> None:
    first = df.drop_duplicates("subject")
    for row in first.itertuples(index=False):
        d = draw_subject(cfg, int(row.subject))
        got = {k: getattr(row, k) for k in _DRAWN}
        want = {k: getattr(d, k) for k in _DRAWN}
        if any(got[k] != want[k] for k in _DRAWN):
            raise PopulationError(
                f"{_subject_dir(out, int(row.subject))}: drawn with another configuration or seed than "
                f"{out / MANIFEST} (height {got['height_m']} m, not {want['height_m']} m): the folder mixes two "
                "studies; start it again with --force, or into another folder")


def _types_mapper(t):
    import pandas as pd
    import pyarrow as pa

    return {pa.string(): pd.StringDtype(), pa.bool_(): pd.BooleanDtype(), pa.int64(): pd.Int64Dtype()}.get(t)


def _manifest(cfg: PopulationConfig) -> dict:
    return {"llrr_version": __version__, "config": cfg.model_dump(mode="json")}


class _Manifest(BaseModel):
    """``population.json``: llrr's version and the study's configuration (validated like a TOML)."""

    model_config = ConfigDict(extra="ignore", frozen=True)
    llrr_version: str
    config: PopulationConfig


def read_manifest(out) -> PopulationConfig:
    """The configuration of the population folder ``out`` (its ``population.json``)."""
    from pydantic import ValidationError

    man = Path(out) / MANIFEST
    try:
        return _Manifest.model_validate_json(man.read_bytes()).config
    except OSError as exc:
        raise PopulationError(f"{man}: unreadable ({exc.strerror or exc})") from None
    except ValidationError as exc:
        first = exc.errors()[0]
        where = ".".join(str(x) for x in first.get("loc", ())) or "the file"
        raise PopulationError(f"{man}: not an llrr population manifest ({where}: {first.get('msg')})") from None


#: what llrr writes in a population folder besides the manifest (the rows are ROWS/subject=NNNNN/part.parquet)
_OWN_FILES = ("reference.json", "report.html")


#: the temporary files llrr writes in a population folder (``tempfile``'s 8 random characters): a killed run's
_TMP_NAME = re.compile(r"\.(population\.json|reference\.json|report\.html)\.[a-z0-9_]{8}(\.json|\.html)?"
                       r"|\.report\.[a-z0-9_]{8}")
_TMP_PART = re.compile(r"\.part\.[a-z0-9_]{8}\.tmp")


def _own_entries(out: Path) -> list[Path]:
    """llrr's files in ``out``: the rows, reference and report, and temporary files a killed run left."""
    found = [out / f for f in _OWN_FILES if (out / f).is_file()]
    found += sorted((out / ROWS).glob("subject=*/part.parquet"))
    found += sorted(p for p in (out / ROWS).glob("subject=*/.part.*.tmp") if _TMP_PART.fullmatch(p.name))
    found += sorted(p for p in out.glob(".*") if p.is_file() and _TMP_NAME.fullmatch(p.name))
    return found


def check_population_folder(out, cfg: PopulationConfig, resume: bool, force: bool) -> None:
    """Refuse, before any work and without writing, an output folder the run could not use or would spoil."""
    out = Path(out)
    man = out / MANIFEST
    if out.exists() and not out.is_dir():
        raise PopulationError(f"{out}: is a file; give a folder for the population study")
    if man.exists() or man.is_symlink():
        old = read_manifest(out)
        same = {k: v for k, v in old.model_dump().items() if k != "subjects"} == \
            {k: v for k, v in cfg.model_dump().items() if k != "subjects"}
        if resume and not same:
            raise PopulationError(f"{out}: was started with another configuration ({man}); resume needs the same "
                                  "ranges and seed (only --subjects may change)")
        if not resume and not force:
            raise PopulationError(f"{out}: holds a population study already; pass --resume to continue it "
                                  "or --force to start it again")
    elif out.is_dir() and any(out.iterdir()):
        if not force:
            raise PopulationError(f"{out}: folder exists and is not a population study (no {MANIFEST}); choose "
                                  "another, empty it, or pass --force to write into it (its files are kept)")
        clash = [str(p.relative_to(out)) for p in _own_entries(out)]
        clash += [str(p.relative_to(out)) for p in (out / ROWS, out / MANIFEST) if p.exists() and not p.is_dir()]
        if clash:
            shown = ", ".join(clash[:5]) + (f" and {len(clash) - 5} more" if len(clash) > 5 else "")
            raise PopulationError(f"{out}: is not an llrr population folder (no {MANIFEST}), and a run would "
                                  f"overwrite {shown}; move them away or choose another folder")
    try:
        check_output(out / MANIFEST, kind="population manifest")
    except OutputError as exc:
        raise PopulationError(str(exc)) from None


def _prepare_folder(out: Path, cfg: PopulationConfig, resume: bool, force: bool) -> None:
    """Check the folder, then (with ``force``) remove an earlier study's own files, and write the manifest."""
    out = Path(out)
    check_population_folder(out, cfg, resume, force)
    if (out / MANIFEST).exists() and not resume:  # --force: only llrr's files go, the user's stay
        for p in _own_entries(out):
            p.unlink()
        for d in sorted((out / ROWS).glob("subject=*")):
            with _ignore(OSError):
                d.rmdir()  # empty now, unless the user put a file there
    out.mkdir(parents=True, exist_ok=True)
    _atomic_text(out / MANIFEST, json.dumps(_manifest(cfg), indent=2))


def _ignore(*exc):
    import contextlib

    return contextlib.suppress(*exc)


def _atomic_text(path: Path, text: str) -> None:
    """Write ``path`` whole (temporary file, then ``os.replace``), with the user's umask."""
    with transaction(path) as (tmp,):
        tmp.write_text(text)


def check_figure(out, figure, inputs=()) -> Path | None:
    """The overview figure's path, refused if it would overwrite an input or another output of the run."""
    if figure is None:
        return None
    out = Path(out)
    others = [(out / MANIFEST, "manifest"), (out / "report.html", "report"), (out / "reference.json", "reference"),
              (out / ROWS, "rows folder", "folder"), (lock_path(out), "lock file")]
    try:
        return check_output(figure, inputs=inputs, others=others, suffixes=(".png",), kind="figure")
    except OutputError as exc:
        raise PopulationError(str(exc)) from None


# ------------------------------------------------------------------------------------------ run options
#: local workers per core allowed: the kernels are single-threaded, more workers only contend and take memory
MAX_WORKERS_PER_CORE = 2
DEFAULT_CONNECT_TIMEOUT_S = 30.0
DEFAULT_WORKER_TIMEOUT_S = 60.0
MAX_TIMEOUT_S = 86400.0
#: how often a running sweep checks that its cluster still has a worker [s]
_POLL_S = 2.0


def cores() -> int:
    """The cores this process may run on."""
    try:
        return len(os.sched_getaffinity(0)) or 1
    except (AttributeError, OSError):  # pragma: no cover - not Linux
        return os.cpu_count() or 1


def check_run_options(workers=None, connect_timeout_s=DEFAULT_CONNECT_TIMEOUT_S,
                      worker_timeout_s=DEFAULT_WORKER_TIMEOUT_S) -> None:
    """Refuse a number of workers or a timeout outside its range (before any work)."""
    if workers is not None:
        hi = MAX_WORKERS_PER_CORE * cores()
        if isinstance(workers, bool) or not isinstance(workers, int) or not 1 <= workers <= hi:
            raise PopulationError(f"--workers {workers}: allowed 1 to {hi} ({MAX_WORKERS_PER_CORE} per core of the "
                                  f"{cores()} this machine gives llrr; more only contend for them)")
    for name, v in (("--connect-timeout", connect_timeout_s), ("--worker-timeout", worker_timeout_s)):
        if not (isinstance(v, (int, float)) and math.isfinite(v) and 0 < v <= MAX_TIMEOUT_S):
            raise PopulationError(f"{name} {v}: must be between 0 (exclusive) and {MAX_TIMEOUT_S:g} s")


# ------------------------------------------------------------------------------------------ Dask
def _numba_dispatchers():
    from ..estimators import kernels
    from ..simulation import closed_loop

    out = {}
    for mod in (closed_loop, kernels):
        for name in dir(mod):
            obj = getattr(mod, name)
            if hasattr(obj, "stats") and hasattr(obj, "signatures"):
                out[f"{mod.__name__}.{name}"] = obj
    return out


def numba_cache_report() -> dict:
    """This process's numba cache: folder, and per kernel the signatures loaded from the cache / compiled."""
    return {"cache_dir": os.environ.get("NUMBA_CACHE_DIR"),
            "kernels": {k: {"cache_hits": int(sum(d.stats.cache_hits.values())),
                            "cache_misses": int(sum(d.stats.cache_misses.values()))}
                        for k, d in _numba_dispatchers().items()}}


#: the local cluster's worker settings (Dask config).  Dask's ``distributed.nanny.pre-spawn-environ`` sets
#: ``MALLOC_TRIM_THRESHOLD_``, which also fixes glibc's mmap threshold at 128 KiB: every array of a simulation
#: is then mapped and unmapped, its pages faulted in again each time, 14 % of a subject's time
#: (docs/benchmarks.md); arrays below 256 MiB come from the heap again (Dask's trimming stays).  Dask's
#: statistical profiler samples the running task every 10 ms; the sweep does not use it.
WORKER_CONFIG = {"distributed.nanny.pre-spawn-environ.MALLOC_MMAP_THRESHOLD_": str(256 * 2**20),
                 "distributed.worker.profile.enabled": False}


def local_cluster(workers: int, processes: bool = True):
    """The local Dask cluster of :func:`run_population`: ``workers`` single-threaded worker processes on
    127.0.0.1 with :data:`WORKER_CONFIG`, no dashboard."""
    import dask
    from dask.distributed import LocalCluster

    with dask.config.set(WORKER_CONFIG):  # (threads talk in-process: no address to bind)
        return LocalCluster(n_workers=workers, threads_per_worker=1, processes=processes, dashboard_address=None,
                            **({"host": "127.0.0.1"} if processes else {}))


def warm_up() -> dict:
    """Load (or, on a cold cache, compile once) the compiled kernels a subject uses, in this process."""
    t0 = time.perf_counter()
    from ..estimators import OnlineCalibrator, make_estimator
    from ..model import RobotModel
    from ..simulation import load_scenario, simulate

    from ..estimators.batch_calibration import BatchCalibrator, CalibrationError

    sc = load_scenario("calibration").with_overrides(duration=3.0)
    rec = simulate(sc)
    b = sc.build()
    model = RobotModel.from_parameters(b.nominal_params).replace(viscous=b.true_params.viscous_friction)
    cal = OnlineCalibrator(model, b.dt).run(rec)
    for m in _methods():
        e = make_estimator(m, model)
        try:
            e.run(rec, calibration=cal)
        except TypeError:
            e.run(rec)
    try:  # also builds the batch calibration's conic problem (cvxpy) once
        BatchCalibrator(model, b.dt).run(rec)
    except (CalibrationError, ImportError):
        pass
    import pandas  # noqa: F401  (the first subject would otherwise pay the imports)
    import pyarrow  # noqa: F401
    return {"seconds": time.perf_counter() - t0, "pid": os.getpid(), **numba_cache_report()}


try:  # dask is optional: the library without it still draws subjects and reads rows
    from distributed.diagnostics.plugin import WorkerPlugin as _WorkerPlugin
except ImportError:  # pragma: no cover
    _WorkerPlugin = object


class WarmUpPlugin(_WorkerPlugin):
    """A Dask worker plugin: :func:`warm_up` once when a worker joins (not once per task), then
    ``gc.freeze()``: the worker's and the libraries' long-lived objects (Dask's, numba's dispatchers, pandas,
    cvxpy) leave the cyclic collector's generations, which every full collection would otherwise traverse
    again while a subject runs (docs/benchmarks.md)."""

    name = "llrr-warm-up"

    def __init__(self, freeze: bool = True):
        self.freeze = freeze  # False for a cluster of threads in the caller's own process

    def setup(self, worker):
        import gc

        self.report = warm_up()
        if self.freeze:
            gc.collect()
            gc.freeze()

    def teardown(self, worker):
        pass


@dataclass
class PopulationRun:
    """What :func:`run_population` did: the folder, the subjects run now and before, wall time, workers."""

    out: Path
    subjects: int
    run_now: list = field(default_factory=list)
    skipped: list = field(default_factory=list)
    failed: list = field(default_factory=list)
    wall_s: float = 0.0
    workers: int = 0
    scheduler: str = ""
    report: Path | None = None

    def to_dict(self) -> dict:
        return {"out": str(self.out), "subjects": self.subjects, "run_now": self.run_now, "skipped": self.skipped,
                "failed": self.failed, "wall_s": self.wall_s, "workers": self.workers, "scheduler": self.scheduler,
                "report": None if self.report is None else str(self.report)}


def _probe_scheduler(address: str, timeout_s: float) -> None:
    """Ask ``address`` who it is, within ``timeout_s``: a server that accepts but does not speak Dask's
    protocol would otherwise hang ``Client()`` for good (its handshake has no timeout)."""
    import asyncio
    from concurrent.futures import ThreadPoolExecutor

    from distributed.comm import connect
    from distributed.security import Security

    async def identity():
        comm = await asyncio.wait_for(connect(address, timeout=timeout_s,
                                              **Security().get_connection_args("client")), timeout_s)
        try:
            await asyncio.wait_for(comm.write({"op": "identity", "reply": True}), timeout_s)
            return await asyncio.wait_for(comm.read(), timeout_s)
        finally:
            comm.abort()

    try:  # in a thread of its own: the caller may already run an event loop
        with ThreadPoolExecutor(1) as ex:
            reply = ex.submit(asyncio.run, identity()).result()
    except (TimeoutError, asyncio.TimeoutError):
        raise PopulationError(f"{address}: no Dask scheduler answered within {timeout_s:g} s; check the address "
                              "(is a Dask scheduler listening there?) or raise --connect-timeout") from None
    except Exception as exc:  # noqa: BLE001 - a wrong address, refused connection, TLS mismatch, garbage
        raise PopulationError(f"{address}: cannot talk to a Dask scheduler ({type(exc).__name__}: {exc})") from None
    if not isinstance(reply, dict) or reply.get("type") != "Scheduler":
        kind = reply.get("type") if isinstance(reply, dict) else type(reply).__name__
        raise PopulationError(f"{address}: answered, but is not a Dask scheduler (it says {kind!r})")


def connect(scheduler, workers, processes, connect_timeout_s, worker_timeout_s):
    """(client, cluster or None) with at least one worker, or :class:`PopulationError` within the timeouts."""
    from dask.distributed import Client

    cluster = None
    if scheduler:
        _probe_scheduler(scheduler, connect_timeout_s)
        try:
            client = Client(scheduler, timeout=f"{connect_timeout_s}s")
        except (OSError, TimeoutError) as exc:
            raise PopulationError(f"{scheduler}: cannot connect to the Dask scheduler ({exc})") from None
        where = scheduler
    else:
        n = workers or cores()
        try:
            cluster = local_cluster(n, processes=processes)
            client = Client(cluster)
        except Exception as exc:  # noqa: BLE001 - no ports, no processes, no memory
            if cluster is not None:
                cluster.close()
            raise PopulationError(f"cannot start a local Dask cluster of {n} workers "
                                  f"({type(exc).__name__}: {exc})") from None
        where = "the local Dask cluster"
    try:
        client.wait_for_workers(1, timeout=worker_timeout_s)
    except (TimeoutError, OSError) as exc:
        client.close()
        if cluster is not None:
            cluster.close()
        if not isinstance(exc, TimeoutError):  # (TimeoutError is an OSError)
            raise PopulationError(f"{where}: lost while waiting for workers ({exc})") from None
        raise PopulationError(f"{where}: no Dask worker joined within {worker_timeout_s:g} s; start workers "
                              f"(dask worker {scheduler or 'ADDRESS'}) or raise --worker-timeout") from None
    return client, cluster


def _n_workers(client) -> int:
    return len(client.scheduler_info().get("workers", {}))


def run_population(cfg: PopulationConfig, out, *, workers: int | None = None, scheduler: str | None = None,
                   resume: bool = False, force: bool = False, report: bool = True, figure=None, inputs=(),
                   progress: Callable[[int, int, int], None] | None = None, processes: bool = True,
                   connect_timeout_s: float = DEFAULT_CONNECT_TIMEOUT_S,
                   worker_timeout_s: float = DEFAULT_WORKER_TIMEOUT_S, warn: Callable[[str], None] | None = None
                   ) -> PopulationRun:
    """Run (or resume) a population study into the folder ``out``.

    Every option and output path is checked before any work; the folder is then locked for this run
    (:func:`llrr._outputs.folder_lock`: a second run on it is refused, naming this one), the cluster is reached
    within the timeouts, and only then is anything written.

    Parameters
    ----------
    workers : worker processes of the local cluster (default: the machine's cores, at most
        ``MAX_WORKERS_PER_CORE`` per core); ignored with ``scheduler``.
    scheduler : address of an existing Dask scheduler (``tcp://host:port``); its workers need llrr importable.
    resume : run only the subjects without rows in ``out`` (same configuration; ``subjects`` may grow).
    report, figure : write ``out/report.html`` (and the overview PNG at ``figure``) at the end.
    inputs : files the run read (the configuration), which ``figure`` must not overwrite.
    progress : ``progress(done, total, failed)`` after each subject written (and once at the start).
    processes : local cluster of processes (default) or threads (for tests that patch the library).
    connect_timeout_s : how long the scheduler may take to answer [s].
    worker_timeout_s : how long to wait for a first worker, and how long a running sweep may have none [s].
    warn : called with a note (a lock of a killed run taken over).
    """
    from dask.distributed import wait

    out = Path(out)
    check_run_options(workers, connect_timeout_s, worker_timeout_s)
    figure = check_figure(out, figure, inputs) if report else None
    check_population_folder(out, cfg, resume, force)  # at once, before waiting for anything
    with folder_lock(out) as lock:
        if lock.previous is not None:  # a killed run: its temporary files go, its finished subjects stay
            for p in (_own_entries(out) if out.is_dir() else []):
                if p.name.startswith("."):
                    p.unlink()
            if warn is not None:
                warn(f"note: {out}: took over the stale lock of a run that ended without releasing it "
                     f"({lock.previous_text()}); its finished subjects are kept (--resume continues them)")
        check_population_folder(out, cfg, resume, force)  # again, now that no other run can change it
        done = completed_subjects(out) if resume else set()
        todo = [i for i in range(cfg.subjects) if i not in done]
        need_reference = cfg.exercises.reference and not (resume and (out / "reference.json").exists())
        run = PopulationRun(out, cfg.subjects, skipped=sorted(i for i in done if i < cfg.subjects))
        t0 = time.perf_counter()
        client, cluster = connect(scheduler, workers, processes, connect_timeout_s, worker_timeout_s)
        futures = []
        try:
            run.scheduler = client.scheduler.address
            if todo or need_reference:
                warm_up()  # compiles here once on a cold cache; the workers then load the same cache folder
                client.register_plugin(WarmUpPlugin(freeze=processes or bool(scheduler)))
            run.workers = _n_workers(client)
            _prepare_folder(out, cfg, resume, force)  # the first write: the cluster is there
            n_done, n_failed = len(run.skipped), 0
            if progress:
                progress(n_done, cfg.subjects, 0)
            if need_reference:
                ref = client.submit(_reference_task, pure=False, key="llrr-reference")
            subject_of = {}
            for i in todo:
                f = client.submit(run_subject, cfg, i, pure=False, key=f"llrr-subject-{i:05d}-{cfg.seed}")
                subject_of[f.key] = i
                futures.append(f)
            pending, idle_since = set(futures), None
            while pending:
                try:
                    finished, pending = wait(pending, timeout=_POLL_S, return_when="FIRST_COMPLETED")
                except TimeoutError:
                    finished = set()
                if not finished:  # a sweep without workers waits for ever: bounded like the start
                    if _n_workers(client) > 0:
                        idle_since = None
                    elif idle_since is None:
                        idle_since = time.monotonic()
                    elif time.monotonic() - idle_since > worker_timeout_s:
                        raise PopulationError(
                            f"{run.scheduler}: no Dask worker for {worker_timeout_s:g} s, {len(pending)} subjects "
                            f"left; the {n_done} finished ones are in {out} (continue with --resume)")
                    continue
                for f in sorted(finished, key=lambda f: subject_of[f.key]):
                    i = subject_of[f.key]
                    if f.status == "error":  # the subject's task raised (e.g. its worker was lost)
                        exc = f.exception()
                        df = _failed_frame(cfg, i, f"worker failed: {type(exc).__name__}: {exc}")
                    elif f.status == "finished":
                        df = f.result()
                    else:  # cancelled: the scheduler went away; not the subject's failure
                        raise PopulationError(
                            f"{run.scheduler}: subject {i}'s task was {f.status} (scheduler lost?); the {n_done} "
                            f"finished subjects are in {out} (continue with --resume)")
                    write_subject(out, i, df)
                    run.run_now.append(i)
                    if (df["status"] == "failed").any():
                        run.failed.append(i)
                        n_failed += 1
                    n_done += 1
                    if progress:
                        progress(n_done, cfg.subjects, n_failed)
            if need_reference:
                _atomic_text(out / "reference.json", json.dumps(ref.result(), indent=1))
        finally:
            if futures:
                client.cancel([f for f in futures if not f.done()])
            client.close()
            if cluster is not None:
                cluster.close()
        run.wall_s = time.perf_counter() - t0
        run.run_now.sort()
        run.failed.sort()
        if report:
            from .population_report import write_report

            run.report = write_report(out, figure=figure)
    return run


def _failed_frame(cfg, index, reason):
    d = draw_subject(cfg, index)
    base = _param_columns(d)
    return _frame([{**base, "exercise": ex, "method": m, "status": "failed", "reason": reason}
                   for ex in EXERCISES for m in _methods()])


def _reference_task() -> dict:
    """`llrr reproduce`'s study (the Table 2 subject, paper conditions): its metrics and verdicts."""
    res = run_study(StudyConfig())
    return {"config": res.config.model_dump(mode="json"),
            "exercises": {ex: {m: jm.to_dict() for m, jm in ms.items()} for ex, ms in res.metrics.items()},
            "requirements": {m: {str(i): r.to_dict() for i, r in rs.items()} for m, rs in res.requirements.items()}}


# ------------------------------------------------------------------------------------------ summary
def wilson_interval(k: int, n: int, confidence: float = 0.95) -> tuple[float, float]:
    """Wilson score interval of a binomial proportion k / n."""
    from statistics import NormalDist

    if n == 0:
        return (math.nan, math.nan)
    z = NormalDist().inv_cdf(0.5 + confidence / 2)
    p = k / n
    den = 1 + z**2 / n
    centre = (p + z**2 / (2 * n)) / den
    half = z * math.sqrt(p * (1 - p) / n + z**2 / (4 * n**2)) / den
    return (0.0 if k == 0 else max(0.0, centre - half), 1.0 if k == n else min(1.0, centre + half))


@dataclass
class PopulationSummary:
    """Distribution of the metrics per method and the requirement pass rates with 95 % Wilson intervals."""

    metrics: "pd.DataFrame"  # noqa: F821 - exercise, method, metric, joint, median, p05, p95, n
    pass_rates: "pd.DataFrame"  # noqa: F821 - method, requirement, passed, n, rate, ci_low, ci_high
    worst: "pd.DataFrame"  # noqa: F821 - the worst subjects per method (squat MAE at the knee)
    n_subjects: int
    n_failed: int
    failures: "pd.DataFrame"  # noqa: F821 - subject, reason

    def to_pandas(self):
        return {"metrics": self.metrics, "pass_rates": self.pass_rates, "worst": self.worst,
                "failures": self.failures}

    def to_dict(self) -> dict:
        return {"n_subjects": self.n_subjects, "n_failed": self.n_failed,
                "metrics": self.metrics.to_dict(orient="records"),
                "pass_rates": self.pass_rates.to_dict(orient="records"),
                "worst": self.worst.to_dict(orient="records"),
                "failures": self.failures.to_dict(orient="records")}


def summarize(df, n_worst: int = 5) -> PopulationSummary:
    """Summary of the rows of :func:`read_rows`."""
    import pandas as pd

    ok = df[df["status"] == "ok"]
    recs = []
    for (ex, m), g in ok.groupby(["exercise", "method"], sort=False):
        for name in ("MAE", "R2"):
            for j in JOINTS:
                v = g[f"{name}_{j}"].dropna().to_numpy(dtype=float)
                recs.append({"exercise": ex, "method": m, "metric": name, "joint": j, "n": int(v.size),
                             "median": float(np.median(v)) if v.size else math.nan,
                             "p05": float(np.percentile(v, 5)) if v.size else math.nan,
                             "p95": float(np.percentile(v, 95)) if v.size else math.nan})
    metrics = pd.DataFrame(recs, columns=["exercise", "method", "metric", "joint", "n", "median", "p05", "p95"])
    pr = []
    first = ok[ok["exercise"] == EXERCISES[0]]  # requirements are per subject x method: count each once
    for m, g in first.groupby("method", sort=False):
        for r in REQUIREMENTS:
            col = g[f"req{r.id:02d}_passed"].dropna()
            k, n = int(col.astype(bool).sum()), int(col.size)
            lo, hi = wilson_interval(k, n)
            pr.append({"method": m, "requirement": r.id, "title": r.title, "passed": k, "n": n,
                       "rate": k / n if n else math.nan, "ci_low": lo, "ci_high": hi})
    pass_rates = pd.DataFrame(pr, columns=["method", "requirement", "title", "passed", "n", "rate", "ci_low",
                                           "ci_high"])
    keep = ["subject", "method", "MAE_hip", "MAE_knee", "MAE_ankle", "R2_knee", "requirements_passed", "height_m",
            "mass_kg", "bmi", "snr_db", "uncertainty", "coulomb_nm_hip", "coulomb_nm_knee",
            "segment_mass_factor_hip", "segment_mass_factor_knee"]
    sq = ok[ok["exercise"] == EXERCISES[0]]
    worst = (sq.sort_values(["method", "MAE_knee", "subject"], ascending=[True, False, True])
             .groupby("method", sort=False).head(n_worst)[[c for c in keep if c in sq.columns]]
             .reset_index(drop=True))
    failed = df[df["status"] == "failed"].drop_duplicates("subject")[["subject", "reason"]].reset_index(drop=True)
    order = {m: i for i, m in enumerate(_methods())}  # the registry's order (the paper's four first), not alphabetic

    def by_method(t):
        return t.sort_values("method", key=lambda c: c.map(order), kind="stable").reset_index(drop=True)

    return PopulationSummary(by_method(metrics), by_method(pass_rates), by_method(worst), int(df["subject"].nunique()),
                             int(len(failed)), failed)


def reference_verdicts(out) -> dict | None:
    """``{method: {req_id: passed}}`` of the single-subject reproduction, if it was run."""
    p = Path(out) / "reference.json"
    if not p.exists():
        return None
    ref = json.loads(p.read_text())
    return {m: {int(i): bool(r["passed"]) for i, r in rs.items()} for m, rs in ref["requirements"].items()}


def reference_metrics(out) -> dict | None:
    p = Path(out) / "reference.json"
    return json.loads(p.read_text())["exercises"] if p.exists() else None
