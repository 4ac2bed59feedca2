"""Fuzzed calibration files and recording sidecars at the CLI (docs/recordings.md, "Refusals").

Property, for every corrupted input: ``llrr estimate`` / ``llrr calibrate`` either exits 0 with a sane result
(finite estimates wherever ``valid`` is true, one row per sample; a calibration file that loads again), or
exits 2 with exactly one ``error:`` line that names the file at fault, leaving no output and no temporary
file behind. Never a traceback.

The cases come from a seeded ``numpy.random.Generator``: every run explores the same cases, and a failure
lists each violating case with its mutations; ``_corrupt(base_doc, mutations)`` rebuilds the file.

The defects these fuzzers found (13, all fixed) keep a minimal reproducer each in ``FIXED``
(``test_fixed_defect_stays_fixed``). ``KNOWN`` lists defects known and not yet fixed, which the fuzz loops
tolerate only by their exact signature: it is empty.
"""

from __future__ import annotations

import copy
import json
import math
import re
import shutil
import traceback
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from types import SimpleNamespace
from typing import Callable

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

from llrr.cli import app
from llrr.estimators import CalibrationResult
from llrr.simulation import load_scenario, simulate
from llrr.workflows import calibrate_recording

runner = CliRunner()

#: a JSON integer that no float can hold (401 digits)
HUGE_INT = 10 ** 400
#: stands for an integer literal of 5001 digits, beyond Python's int-from-string limit (4300 digits); the
#: serializer writes the digits in its place (json.dumps itself refuses such an int)
DIGITS = "__llrr_fuzz_5001_digits__"
#: values put where they do not belong
WRONG = [None, True, False, 0, -1, 0.5, -1e-9, 1e308, -1e308, math.nan, math.inf, -math.inf, "", "x", "1.0", "nan",
         [], [1.0], [1.0, 2.0, 3.0], [[1.0]], {}, {"a": 1.0}, {"chi": "x"}, HUGE_INT, DIGITS]
#: factors applied to a number that is already there
FACTORS = [-1.0, 0.0, 1e-300, 1e-6, 0.5, 1.05, 2.0, 1e6, 1e150, 1e300, math.nan, math.inf]
#: llrr_version strings (this llrr is 0.1.0): older, newer, malformed
VERSIONS = ["0.0.1", "0.1.0", "0.1", "0.1.1", "0.2", "1", "99.0.0", "0.1.0.dev1", "v0.1", "", "latest",
            "0.1.0 (patched)"]
#: values an inconsistent calibration may carry for the fields checked against the recording
MISMATCH = {("metadata", "subject", "height_m"): [1.60, 1.755, 1.90],
            ("metadata", "subject", "mass_kg"): [60.0, 75.3, 90.0],
            ("metadata", "robot"): ["OtherBot", "nukawa"],
            ("settings", "sample_period_s"): [0.002, 0.0010001, 5e-4]}
#: chi entries and what an edit may put there (coherently in chi_hat and model.chi)
CHI_VALUES = [-0.3, 0.0, 1e-12, -1e-12, 30.0, 1e308, math.nan, HUGE_INT]
CHI_FACTORS = [-1.0, 0.0, 1e-300, 1e-3, 10.0, 1e150, 1e300, 1.7e308]


# ----------------------------------------------------------------------------- fixtures
@pytest.fixture(scope="module")
def base(tmp_path_factory):
    """A calibration log (11 s) with its calibration file, and a short squat session, all from simulation."""
    d = tmp_path_factory.mktemp("fuzz")
    cal_log = simulate(load_scenario("calibration").with_overrides(duration=11.0)).save(d / "cal.csv")
    cal_json = calibrate_recording(cal_log).save(d / "cal.json")
    squat = simulate(load_scenario("squat").with_overrides(duration=1.5)).save(d / "squat.csv")
    robot_sidecar = {"subject": {"height_m": 1.75, "mass_kg": 75.0}, "robot": "Nukawa", "sample_period_s": 0.001,
                     "time_unit": "s"}
    return SimpleNamespace(
        dir=d, cal_log=cal_log, cal_json=cal_json, squat=squat, n_squat=len(pd.read_csv(squat)),
        cal_doc=json.loads(cal_json.read_text()),
        sidecars={"simulated": json.loads((d / "squat.csv.json").read_text()), "robot": robot_sidecar},
        cal_sidecars={"simulated": json.loads((d / "cal.csv.json").read_text()), "robot": robot_sidecar})


# ----------------------------------------------------------------------------- corrupting JSON
def _children(node):
    if isinstance(node, dict):
        return list(node)
    if isinstance(node, list):
        return list(range(len(node)))
    return []


def _get(doc, path):
    for k in path:
        doc = doc[k]
    return doc


def _random_path(doc, rng, stop=0.35, want=None):
    """A path into doc, shallow ones favoured (each level picks a child uniformly); ``want`` filters the end."""
    for _ in range(50):
        path, node = (), doc
        while True:
            kids = _children(node)
            if not kids or (path and rng.random() < stop):
                break
            k = kids[int(rng.integers(len(kids)))]
            path, node = path + (k,), node[k]
        if path and (want is None or want(node)):
            return path
    return None


def _is_number(x):
    return isinstance(x, (int, float)) and not isinstance(x, bool)


def _pick(rng, seq):
    return seq[int(rng.integers(len(seq)))]


def _draw(doc, rng, *, calibration: bool):
    """One random mutation, valid for the current state of doc, as a plain tuple (printed on failure)."""
    kinds = ["set", "set", "delete", "scale", "resize", "type"]
    if calibration:
        kinds += ["chi", "chi", "chi*", "version", "mismatch"]
    else:
        kinds += ["sidecar"] * 3 + ["benign"] * 2
    kind = _pick(rng, kinds)
    if kind == "benign":  # a change a valid sidecar may have: the case must still be accepted, sanely
        return _pick(rng, [("set", ("notes",), "hand-written"), ("set", ("sample_period_s",), 0.00104),
                           ("set", ("time_unit",), "s"), ("delete", ("time_unit",)), ("delete", ("robot",)),
                           ("set", ("subject", "height_m"), 1.7505), ("delete", ("sample_period_s",))])
    if kind == "chi":
        return ("chi", int(rng.integers(9)), _pick(rng, CHI_VALUES))
    if kind == "chi*":
        return ("chi*", _pick(rng, CHI_FACTORS))
    if kind == "version":
        return ("set", ("llrr_version",), _pick(rng, VERSIONS))
    if kind == "mismatch":
        path = _pick(rng, list(MISMATCH))
        return ("set", path, _pick(rng, MISMATCH[path]))
    if kind == "sidecar":  # the fields llrr reads from a sidecar
        path = _pick(rng, [("sample_period_s",), ("time_unit",), ("subject",), ("subject", "height_m"),
                           ("subject", "mass_kg"), ("robot",), ("nominal_parameters",)])
        value = _pick(rng, WRONG + ["ms", "us", "s", 0.0011, 0.002, 1e-6, 1.8, 1e-300, 500.0])
        return ("set", path, value) if rng.random() < 0.85 else ("delete", path)
    if kind == "scale":
        path = _random_path(doc, rng, want=_is_number)
        if path is not None:
            return ("scale", path, _pick(rng, FACTORS))
    if kind == "resize":
        path = _random_path(doc, rng, want=lambda x: isinstance(x, list))
        if path is not None:
            n = len(_get(doc, path))
            return ("resize", path, int(_pick(rng, [0, 1, max(n - 1, 0), n + 1, 2 * n + 3])))
    if kind == "type":  # a node of another JSON type
        path = _random_path(doc, rng)
        if path is not None:
            return ("set", path, _pick(rng, [[], {}, "x", None, 1.0, [_get(doc, path)], {"value": _get(doc, path)}]))
    path = _random_path(doc, rng)
    if path is None:
        return ("set", ("extra",), _pick(rng, WRONG))
    if kind == "delete":
        return ("delete", path)
    return ("set", path, _pick(rng, WRONG))


def _apply(doc, m):
    """Apply one mutation in place (a mutation whose target has gone is a no-op)."""
    kind = m[0]
    try:
        if kind == "chi":
            _, i, v = m
            for path in (("chi_hat",), ("model", "chi")):
                vec = _get(doc, path)
                if isinstance(vec, list) and len(vec) > i:
                    vec[i] = v
        elif kind == "chi*":
            for path in (("chi_hat",), ("model", "chi")):
                vec = _get(doc, path)
                if isinstance(vec, list):
                    vec[:] = [x * m[1] if _is_number(x) else x for x in vec]
        elif kind == "set":
            parent = _get(doc, m[1][:-1])
            if isinstance(parent, dict) or (isinstance(parent, list) and m[1][-1] < len(parent)):
                parent[m[1][-1]] = copy.deepcopy(m[2])
        elif kind == "delete":
            parent = _get(doc, m[1][:-1])
            if isinstance(parent, dict):
                parent.pop(m[1][-1], None)
            elif isinstance(parent, list) and m[1][-1] < len(parent):
                del parent[m[1][-1]]
        elif kind == "scale":
            parent = _get(doc, m[1][:-1])
            x = parent[m[1][-1]]
            if _is_number(x):
                parent[m[1][-1]] = x * m[2]
        elif kind == "resize":
            lst = _get(doc, m[1])
            if isinstance(lst, list):
                n = m[2]
                fill = copy.deepcopy(lst[-1]) if lst else 0.0
                lst[:] = lst[:n] + [copy.deepcopy(fill) for _ in range(n - len(lst))]
    except (KeyError, IndexError, TypeError, OverflowError):
        pass  # an earlier mutation removed or retyped the target (or a huge int met a float)


def _dumps(doc) -> str:
    return json.dumps(doc, indent=1).replace(json.dumps(DIGITS), "1" + "0" * 5000)


def _text_mutation(text, m):
    kind, frac = m
    k = int(frac * len(text))
    if kind == "truncate":
        return text[:k]
    if kind == "drop-char":
        return text[:k] + text[k + 1:]
    return text[:k] + "}" + text[k:]  # "insert"


def _corrupt(doc, mutations) -> str:
    """The JSON text of doc after the mutations (the reproducer of a case)."""
    doc = copy.deepcopy(doc)
    text_ops = [m for m in mutations if m[0] in ("truncate", "drop-char", "insert", "raw")]
    for m in mutations:
        if m not in text_ops:
            _apply(doc, m)
    text = _dumps(doc)
    for m in text_ops:
        text = m[1] if m[0] == "raw" else _text_mutation(text, m)
    return text


def _draw_case(doc, rng, *, calibration: bool):
    doc = copy.deepcopy(doc)
    mutations = []
    u = rng.random()
    if not calibration and u < 0.08:  # a sidecar that is not a JSON object
        return [("raw", _pick(rng, ["[1, 2]", '"x"', "3", "null", "true", "[]", "", "{"]))]
    for _ in range(int(rng.integers(1, 4))):
        m = _draw(doc, rng, calibration=calibration)
        _apply(doc, m)
        mutations.append(m)
    if rng.random() < 0.12:
        mutations.append((_pick(rng, ["truncate", "drop-char", "insert"]), float(rng.random())))
    return mutations


def _values(mutations):
    for m in mutations:
        if m[0] in ("set", "chi"):
            yield m[2]
        elif m[0] in ("scale", "chi*"):
            yield m[-1]


def _touched(mutations):
    """The top-level keys a case changed."""
    out = set()
    for m in mutations:
        if m[0] in ("set", "delete", "scale", "resize"):
            out.add(m[1][0])
        elif m[0] in ("chi", "chi*"):
            out.update({"chi_hat", "model"})
    return out


# ----------------------------------------------------------------------------- running and judging
@dataclass
class Outcome:
    args: list
    exit_code: int
    output: str
    exc: BaseException | None
    where: str = ""  # the innermost llrr frame of a traceback, "io.py:load_recording"
    problems: list = field(default_factory=list)
    target: str = ""  # which file the case corrupted: "calibration" or "sidecar"
    warnings: list = field(default_factory=list)  # Python warnings the run emitted

    @property
    def text(self):
        return " ".join(self.output.split())

    def describe(self):
        s = f"exit {self.exit_code}: {self.text[:300]}"
        if self.exc is not None:
            s += f"\n      {type(self.exc).__name__}: {self.exc} at {self.where}"
        for w in self.warnings[:2]:
            s += f"\n      {w.category.__name__}: {w.message} ({Path(w.filename).name}:{w.lineno})"
        return s


def _run(args, out: Path, named, target: str) -> Outcome:
    """Run the CLI; judge what is common to every command (exit code, the error line, no output on failure)."""
    args = [str(a) for a in args]
    with warnings.catch_warnings(record=True) as shown:  # what a user's console would show besides the output
        warnings.simplefilter("always")
        for category in (DeprecationWarning, PendingDeprecationWarning, ImportWarning, ResourceWarning):
            warnings.simplefilter("ignore", category)  # hidden by Python's default filters
        r = runner.invoke(app, args)
    exc = None if isinstance(r.exception, SystemExit) else r.exception
    o = Outcome(args, r.exit_code, r.output, exc, target=target, warnings=list(shown))
    if shown:
        o.problems.append("python warning shown")
    if exc is not None:
        frames = [f for f in traceback.extract_tb(exc.__traceback__) if "/llrr/" in f.filename.replace("\\", "/")
                  and not f.name.startswith("<")]  # not a <lambda> or <listcomp>: the function that holds it
        o.where = f"{Path(frames[-1].filename).name}:{frames[-1].name}" if frames else "?"
        o.problems.append("traceback")
    elif r.exit_code == 2:
        lines = r.output.strip().splitlines()
        if len(lines) != 1 or not lines[0].startswith("error: "):
            o.problems.append("not one error line")
        if not any(str(p) in o.text for p in named):
            o.problems.append("no path")
    elif r.exit_code != 0:
        o.problems.append(f"exit {r.exit_code}")
    if r.exit_code != 0 and out.exists():
        o.problems.append("output written")
    if list(out.parent.glob(f".{out.name}.*")):
        o.problems.append("temporary file left")
    return o


def _serious(o: Outcome):
    """Problems that make the checks of a result moot (a warning on the console does not)."""
    return [p for p in o.problems if p != "python warning shown"]


def _check_estimates(o: Outcome, out: Path, n_rows: int):
    if o.exit_code != 0 or _serious(o):
        return
    if not out.exists():
        o.problems.append("exit 0 without output")
        return
    df = pd.read_csv(out)
    tau = df[["tau_int_hat1", "tau_int_hat2", "tau_int_hat3"]].to_numpy()
    valid = df["valid"].to_numpy(dtype=bool)
    if len(df) != n_rows:
        o.problems.append(f"{len(df)} rows for {n_rows} samples")
    if not np.isfinite(tau[valid]).all():
        o.problems.append("non-finite estimate marked valid")
    elif valid.mean() < MIN_VALID:
        o.problems.append(MOSTLY_INVALID)


#: the clean files give 97 % valid estimates (all but the 50 ms warm-up); an accepted input that leaves fewer
#: than half valid is a wrong acceptance: the user gets a file of `valid = false` instead of a refusal
MIN_VALID = 0.5
MOSTLY_INVALID = "accepted, yet most estimates invalid"


def _check_calibration_file(o: Outcome, out: Path):
    """What `llrr calibrate` wrote must load again (else `llrr estimate` refuses the user's calibration)."""
    if o.exit_code != 0 or _serious(o):
        return
    try:
        CalibrationResult.load(out)
    except Exception as exc:  # noqa: BLE001 - any refusal is the finding
        o.problems.append(f"written calibration does not load: {type(exc).__name__}: {exc}")


def _copy_log(src: Path, dst: Path, sidecar_text: str) -> Path:
    shutil.copyfile(src, dst)
    dst.with_name(dst.name + ".json").write_text(sidecar_text)
    return dst


# ----------------------------------------------------------------------------- one case of each kind
def _calibration_case(b, tmp_path, name, mutations, method="INDO") -> Outcome:
    """`llrr estimate SQUAT --calibration BAD --method IID|INDO`, BAD = the calibration file corrupted."""
    bad = tmp_path / f"{name}.json"
    bad.write_text(_corrupt(b.cal_doc, mutations))
    out = tmp_path / f"{name}_est.csv"
    o = _run(["estimate", b.squat, "--calibration", bad, "--method", method, "--out", out], out, [bad], "calibration")
    _check_estimates(o, out, b.n_squat)
    if o.exit_code == 0 and not _serious(o):
        try:  # the library accepts what the CLI accepted
            CalibrationResult.load(bad)
        except Exception as exc:  # noqa: BLE001
            o.problems.append(f"CLI accepted what CalibrationResult.load refuses: {exc}")
    return o


def _sidecar_estimate_case(b, tmp_path, name, flavour, mutations, extra=("--method", "NDO")) -> Outcome:
    """`llrr estimate LOG`, LOG.json = a sidecar corrupted (the error may name LOG or LOG.json)."""
    log = _copy_log(b.squat, tmp_path / f"{name}.csv", _corrupt(b.sidecars[flavour], mutations))
    out = tmp_path / f"{name}_est.csv"
    o = _run(["estimate", log, *extra, "--out", out], out, [log], "sidecar")
    _check_estimates(o, out, b.n_squat)
    return o


def _sidecar_calibrate_case(b, tmp_path, name, flavour, mutations) -> Outcome:
    """`llrr calibrate LOG --out CAL`, LOG.json = a calibration log's sidecar corrupted."""
    log = _copy_log(b.cal_log, tmp_path / f"{name}.csv", _corrupt(b.cal_sidecars[flavour], mutations))
    out = tmp_path / f"{name}_cal.json"
    o = _run(["calibrate", log, "--out", out], out, [log], "sidecar")
    _check_calibration_file(o, out)
    return o


# ----------------------------------------------------------------------------- known defects
@dataclass(frozen=True)
class Known:
    """A defect found by these fuzzers: its signature in a fuzz case, and a minimal reproducer."""

    reason: str
    matches: Callable  # (mutations, Outcome, problem) -> bool: this defect explains that problem
    kind: str  # "calibration", "sidecar-estimate" or "sidecar-calibrate": how the reproducer runs
    flavour: str  # which sidecar the reproducer corrupts ("" for a calibration file)
    mutations: list  # the reproducer, minimal


def _reproduce(b, tmp_path, k: Known) -> Outcome:
    if k.kind == "calibration":
        return _calibration_case(b, tmp_path, "repro", k.mutations)
    if k.kind == "sidecar-estimate":
        return _sidecar_estimate_case(b, tmp_path, "repro", k.flavour, k.mutations)
    return _sidecar_calibrate_case(b, tmp_path, "repro", k.flavour, k.mutations)


def _is_huge_int(v):
    return _is_number(v) and isinstance(v, int) and abs(v) > 2 ** 1024


def _has_huge(mutations, digits: bool):
    """The case wrote an integer literal beyond float range (or, ``digits``, one of 5001 digits)."""
    return any((v == DIGITS) if digits else _is_huge_int(v) for v in _values(mutations))


def _has_extreme(mutations):
    """A value or factor whose products overflow a float (|x| >= 1e150)."""
    return any(_is_number(v) and not _is_huge_int(v) and math.isfinite(v) and abs(v) >= 1e150
               for v in _values(mutations))


def _touched_sidecar(mutations, o, keys, command=None):
    return o.target == "sidecar" and bool(_touched(mutations) & set(keys)) and (command is None or o.args[0] == command)


def _huge_traceback(target):
    def matches(m, o, p):
        return p == "traceback" and o.target == target and _has_huge(m, digits=False) and (
            isinstance(o.exc, OverflowError) or (isinstance(o.exc, TypeError) and "ufunc 'is" in str(o.exc)))
    return matches


def _digits_no_path(target):
    def matches(m, o, p):
        return p == "no path" and o.target == target and _has_huge(m, digits=True) \
            and "Exceeds the limit (4300 digits)" in o.text
    return matches


def _period_string(m, o, p):
    return p == "traceback" and o.target == "sidecar" and o.where == "io.py:load_recording" \
        and isinstance(o.exc, TypeError) \
        and any(x[:2] == ("set", ("sample_period_s",)) and isinstance(x[2], str) for x in m)


def _chi_true_traceback(m, o, p):
    if not _touched_sidecar(m, o, {"chi_true"}, "calibrate"):
        return False
    if p in ("traceback", "output written"):
        return o.where in ("results.py:to_pandas", "batch_calibration.py:run")
    return p == "no path" and "could not convert" in o.text


#: defects found by this file, not yet fixed in src/ (see the module docstring); delete an entry once fixed.
#: ``matches(mutations, outcome, problem)``: this defect explains that problem of that case.
#: defects these fuzzers found, now fixed in src/: each reproducer stays as a regression test
FIXED: dict[str, Known] = {
    "calibration-huge-json-integer": Known(
        "a calibration file holding an integer literal beyond float range ('tolerance': 1 followed by 400 zeros) "
        "ends in a traceback: TypeError 'ufunc isfinite not supported' from np.isfinite(int) in the schema "
        "validators _finite/_positive/_nonneg (src/llrr/estimators/results.py); OverflowError in "
        "Parameters.from_dict (src/llrr/parameters.py) for metadata.nominal_parameters",
        _huge_traceback("calibration"), "calibration", "", [("set", ("tolerance",), HUGE_INT)]),
    "calibration-5001-digit-integer": Known(
        "a calibration file holding an integer literal of more than 4300 digits: json.loads raises ValueError, "
        "not JSONDecodeError, which _files.read_structured does not catch; exit 2, but the message 'Exceeds the "
        "limit (4300 digits) for integer string conversion ...' does not name the file",
        _digits_no_path("calibration"), "calibration", "", [("set", ("tolerance",), DIGITS)]),
    "sidecar-huge-json-integer": Known(
        "a sidecar subject.height_m (or mass_kg) that is an integer literal beyond float range ends in a "
        "traceback: TypeError from np.isfinite(int) in io._metadata (src/llrr/io.py); OverflowError in "
        "Parameters.from_dict for a nominal_parameters entry",
        _huge_traceback("sidecar"), "sidecar-estimate", "robot", [("set", ("subject", "height_m"), HUGE_INT)]),
    "sidecar-5001-digit-integer": Known(
        "a sidecar holding an integer literal of more than 4300 digits: json.loads raises ValueError, which "
        "io._metadata does not catch (it catches JSONDecodeError); exit 2 without the sidecar's path",
        _digits_no_path("sidecar"), "sidecar-estimate", "robot", [("set", ("robot",), DIGITS)]),
    "calibration-chi-overflow": Known(
        "a calibration with chi7 = 1e308 (chi_hat and model.chi alike): M(q) overflows to inf and "
        "np.linalg.eigvalsh raises LinAlgError in RobotModel.min_mass_eigenvalue (src/llrr/model.py, called by "
        "check_model_physics in results.py); exit 2, but 'Eigenvalues did not converge' does not name the file",
        lambda m, o, p: p == "no path" and o.target == "calibration" and "Eigenvalues did not converge" in o.text,
        "calibration", "", [("chi", 6, 1e308)]),
    "numpy-overflow-warning-shown": Known(
        "extreme numbers in a calibration (chi6 = 1e308) make numpy print 'RuntimeWarning: overflow encountered "
        "in multiply' (numpy/_core/fromnumeric.py, from RobotModel.mass_matrix / np.round in "
        "check_model_physics) on the console before the one error line; the message then shows chi6 = inf",
        lambda m, o, p: p == "python warning shown" and _has_extreme(m)
        and all(issubclass(w.category, RuntimeWarning) for w in o.warnings),
        "calibration", "", [("chi", 5, 1e308)]),
    "calibration-implausible-model-accepted": Known(
        "a calibration whose model no robot can have is accepted when its shape is physical: chi scaled by 1e300 "
        "(M(q) still positive definite), a gravity term chi2 = 1e308, or model.saturation = [0, 0, 0] (RobotModel "
        "allows >= 0); llrr estimate exits 0 and writes valid = false on every row (the 1.5 x saturation bound of "
        "valid_samples) instead of refusing the file: results.check_model_physics has no magnitude check "
        "(against metadata.nominal_parameters, say)",
        lambda m, o, p: p == MOSTLY_INVALID and o.target == "calibration",
        "calibration", "", [("set", ("model", "saturation"), [0.0, 0.0, 0.0])]),
    "calibration-mismatch-no-path": Known(
        "workflows.check_calibration_matches: 'calibration is for another subject: ...', 'calibration is for "
        "robot ...', 'calibration was made at a sample period of ...' name neither the calibration file nor "
        "the recording",
        lambda m, o, p: p == "no path" and re.search(
            r"error: calibration (is for another subject|is for robot|was made at a sample period)", o.text)
        is not None, "calibration", "", [("set", ("metadata", "robot"), "OtherBot")]),
    "sidecar-period-string": Known(
        "a sidecar 'sample_period_s': \"0.001\" (a numeric string) passes the lax pydantic check of io._Sidecar, "
        "then the raw string is used as the period: TypeError in io.load_recording ('unsupported operand "
        "type(s) for /' at median / dt, or UFuncTypeError at np.abs(d - dt) when the sidecar gives time_unit)",
        _period_string, "sidecar-estimate", "robot", [("set", ("sample_period_s",), "0.001")]),
    "sidecar-nominal-parameters-traceback": Known(
        "a sidecar 'nominal_parameters': null or {} ends in a TypeError traceback in Parameters.from_dict "
        "(src/llrr/parameters.py, from workflows.nominal_parameters); 'subject': null next to "
        "nominal_parameters in an AttributeError in workflows.nominal_parameters (meta.get('subject', {}) is None)",
        lambda m, o, p: p == "traceback" and _touched_sidecar(m, o, {"subject", "nominal_parameters"})
        and o.where in ("parameters.py:from_dict", "workflows.py:nominal_parameters"),
        "sidecar-estimate", "robot", [("set", ("nominal_parameters",), None)]),
    "sidecar-nominal-model-no-path": Known(
        "the nominal model from a sidecar (workflows.nominal_parameters): an invalid nominal_parameters "
        "('unknown parameter field(s) ...'), a subject outside the robot's range ('height = 1.95 m: the robot is "
        "built for 1.44-1.85 m ...') or no subject ('no subject for the nominal model ...') exits 2 without "
        "naming the sidecar or the recording",
        lambda m, o, p: p == "no path" and _touched_sidecar(m, o, {"subject", "nominal_parameters"}),
        "sidecar-estimate", "robot", [("set", ("subject", "height_m"), 1.95)]),
    "calibrate-sidecar-chi-true-traceback": Known(
        "llrr calibrate takes the sidecar's chi_true unchecked (BatchCalibrator.run: meta['chi_true']): "
        "'chi_true': [1, 2] writes the calibration file, then ends in a ValueError traceback (broadcast) in "
        "CalibrationResult.to_pandas (src/llrr/estimators/results.py) when the CLI prints its table; "
        "'chi_true': {'a': 1} in a TypeError traceback in BatchCalibrator.run (np.asarray(chi_true, float)); "
        "'chi_true': 'x' exits 2 with 'could not convert string to float' and no path",
        _chi_true_traceback, "sidecar-calibrate", "simulated", [("set", ("chi_true",), [1.0, 2.0])]),
    "calibrate-sidecar-truth-unloadable": Known(
        "llrr calibrate copies the sidecar's seed, true_parameters and chi_true unchecked into the calibration "
        "file (BatchCalibrator.run keep_meta, workflows.calibrate_recording): 'seed': 'x', 'true_parameters': 'x' "
        "or a NaN in chi_true exit 0 and write a calibration that llrr estimate then refuses "
        "('metadata.seed: expected a number (got 'x')')",
        lambda m, o, p: p.startswith("written calibration does not load")
        and _touched_sidecar(m, o, {"chi_true", "seed", "true_parameters"}, "calibrate"),
        "sidecar-calibrate", "simulated", [("set", ("seed",), "x")]),
}

#: defects known and not yet fixed, tolerated by the fuzz loops by their signature (none)
KNOWN: dict[str, Known] = {}


def _unexplained(mutations, o):
    return [p for p in o.problems if not any(k.matches(mutations, o, p) for k in KNOWN.values())]


def _report(cases, title):
    """Fail with every violating case that no known defect explains."""
    bad = [(i, m, o) for i, m, o in cases if _unexplained(m, o)]
    lines = [f"{title}: {len(bad)} of {len(cases)} cases violate the property"]
    for i, m, o in bad:
        lines.append(f"  case {i}: {o.problems}\n      mutations {m!r:.400}\n      {o.describe()}")
    assert not bad, "\n".join(lines)


def _verdicts(cases):
    return {"ok": sum(o.exit_code == 0 for _, _, o in cases), "refused": sum(o.exit_code == 2 for _, _, o in cases)}


# ----------------------------------------------------------------------------- the fuzz tests
N_CALIBRATION_CASES = 60
N_SIDECAR_ESTIMATE_CASES = 22  # per sidecar flavour
N_SIDECAR_CALIBRATE_CASES = 16


@pytest.mark.slow
def test_fuzz_corrupted_calibration_files(base, tmp_path):
    """`llrr estimate LOG --calibration BAD`: estimates (finite where valid) or one error naming BAD."""
    rng = np.random.default_rng(20220529)
    cases = []
    for i in range(N_CALIBRATION_CASES):
        mutations = _draw_case(base.cal_doc, rng, calibration=True)
        cases.append((i, mutations, _calibration_case(base, tmp_path, f"c{i}", mutations,
                                                      method=_pick(rng, ["IID", "INDO"]))))
    _report(cases, "corrupted calibration files")
    v = _verdicts(cases)
    # the fuzz reaches both verdicts (every value but the histories and diagnostics is hashed, the version string
    # too since issue 18's review, so most mutations are refused: 2 of these 60 reach an estimate)
    assert v["ok"] >= 2 and v["refused"] >= 20, v


@pytest.mark.parametrize("flavour", ["simulated", "robot"])
def test_fuzz_corrupted_sidecars_estimate(base, tmp_path, flavour):
    """`llrr estimate LOG` with a corrupted LOG.json: estimates or one error naming the log or its sidecar."""
    rng = np.random.default_rng({"simulated": 7, "robot": 8}[flavour])
    cases = []
    for i in range(N_SIDECAR_ESTIMATE_CASES):
        mutations = _draw_case(base.sidecars[flavour], rng, calibration=False)
        extra = ("--calibration", base.cal_json, "--method", "INDO") if rng.random() < 0.4 else ("--method", "NDO")
        cases.append((i, mutations, _sidecar_estimate_case(base, tmp_path, f"s{i}", flavour, mutations, extra)))
    _report(cases, f"corrupted {flavour} sidecars (estimate)")
    v = _verdicts(cases)
    assert v["ok"] >= 2 and v["refused"] >= 5, v


def test_fuzz_corrupted_sidecars_calibrate(base, tmp_path):
    """`llrr calibrate LOG --out CAL` with a corrupted LOG.json: a calibration that loads again, or one error."""
    rng = np.random.default_rng(11)
    cases = []
    for i in range(N_SIDECAR_CALIBRATE_CASES):
        flavour = _pick(rng, ["simulated", "robot"])
        mutations = _draw_case(base.cal_sidecars[flavour], rng, calibration=False)
        if flavour == "simulated" and rng.random() < 0.3:  # the ground-truth fields a simulated sidecar carries
            mutations.append(("set", (_pick(rng, ["chi_true", "seed", "true_parameters", "true_model"]),),
                              _pick(rng, WRONG)))
        o = _sidecar_calibrate_case(base, tmp_path, f"c{i}", flavour, mutations)
        cases.append((i, [("flavour", flavour), *mutations], o))
    _report(cases, "corrupted sidecars (calibrate)")
    v = _verdicts(cases)
    assert v["refused"] >= 4, v
    # control: the uncorrupted sidecars calibrate (the fuzzer is not refusing everything by construction)
    for flavour in ("simulated", "robot"):
        o = _sidecar_calibrate_case(base, tmp_path, f"control-{flavour}", flavour, [])
        assert o.exit_code == 0 and not o.problems, o.describe()


def test_clean_inputs_pass_the_same_judge(base, tmp_path):
    """The judge itself: the unmodified files pass every check (else the refusals above mean nothing)."""
    assert json.loads(_corrupt(base.cal_doc, [])) == base.cal_doc
    o = _calibration_case(base, tmp_path, "clean", [])
    assert o.exit_code == 0 and not o.problems, o.describe()
    df = pd.read_csv(tmp_path / "clean_est.csv")
    assert df.valid[df.time >= 0.25].all()  # every sample after the 250 ms warm-up
    for flavour in ("simulated", "robot"):
        o = _sidecar_estimate_case(base, tmp_path, f"clean_{flavour}", flavour, [])
        assert o.exit_code == 0 and not o.problems, o.describe()
    o = _sidecar_calibrate_case(base, tmp_path, "clean_cal", "robot", [])
    assert o.exit_code == 0 and not o.problems, o.describe()


@pytest.mark.parametrize("name", sorted(FIXED))
def test_fixed_defect_stays_fixed(base, tmp_path, name):
    """Minimal reproducer of each defect the fuzzers found (all fixed): judged like a fuzz case."""
    o = _reproduce(base, tmp_path, FIXED[name])
    assert not o.problems, f"{name}: {o.problems}: {o.describe()}"
