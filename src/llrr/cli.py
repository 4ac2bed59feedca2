"""``llrr`` command line: a thin layer over the library (typer + rich).

Every command maps to one library function; errors in the user's input are
printed as one clear message with exit code 2, never a traceback.
"""

from __future__ import annotations

import json
from enum import Enum
from pathlib import Path
from typing import Optional

import typer
from rich.console import Console
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn
from rich.table import Table

app = typer.Typer(add_completion=False, no_args_is_help=True, rich_markup_mode=None,
                  help="Sensorless human-robot interaction torque estimation for a 3-DOF lower-limb "
                       "rehabilitation robot (Yepes et al., Appl. Sci. 2022).")
console = Console(stderr=True)
out_console = Console()


class Exercise(str, Enum):
    calibration = "calibration"
    squat = "squat"
    leg_press = "leg-press"


class Method(str, Enum):
    ID = "ID"
    NDO = "NDO"
    IID = "IID"
    INDO = "INDO"


class Plant(str, Enum):
    compiled = "compiled"
    mujoco = "mujoco"


class CalibrationMethod(str, Enum):
    batch = "batch"
    online = "online"


class Angles(str, Enum):
    rad = "rad"
    deg = "deg"


def _user_errors():
    from .design.lmi import InfeasibleLMIError
    from .estimators.results import CalibrationFileError
    from .io import RecordingError
    from .parameters import ParameterError
    from .simulation import ScenarioError, TrajectoryError

    return (ScenarioError, TrajectoryError, ParameterError, CalibrationFileError, RecordingError, InfeasibleLMIError,
            FileNotFoundError, ValueError)


def _fail(exc) -> None:
    console.print(f"error: {exc}", highlight=False, markup=False, soft_wrap=True)
    raise typer.Exit(code=2)


def _snr(value: Optional[str]):
    if value is None:
        return ...
    if value.lower() in ("none", "off", "inf"):
        return None
    try:
        return float(value)
    except ValueError:
        raise typer.BadParameter(f"--snr-db {value!r}: a number of dB, or 'none' for noise-free sensors")


def _progress():
    return Progress(TextColumn("[progress.description]{task.description}"), BarColumn(), TimeElapsedColumn(),
                    console=console, transient=True, disable=not console.is_terminal)


@app.command()
def simulate(
    exercise: Exercise = typer.Option(..., help="Which of the paper's scenarios to simulate."),
    out: Path = typer.Option(..., help="Output recording, .csv or .parquet (plus a .json metadata sidecar)."),
    config: Optional[Path] = typer.Option(None, help="Scenario TOML (replaces the built-in one)."),
    seed: Optional[int] = typer.Option(None, help="Noise seed."),
    snr_db: Optional[str] = typer.Option(None, "--snr-db", help="Sensor SNR [dB], or 'none'."),
    uncertainty: Optional[float] = typer.Option(None, help="BSIP uncertainty of the nominal model (0.2 = +20 %)."),
    height: Optional[float] = typer.Option(None, help="Subject height [m] (anthropometric model)."),
    mass: Optional[float] = typer.Option(None, help="Subject mass [kg] (anthropometric model)."),
    plant: Optional[Plant] = typer.Option(None, help="True plant: llrr's compiled one or MuJoCo (needs llrr[mujoco]); "
                                                     "default: the scenario's [plant] engine."),
):
    """Simulate one closed-loop session and save the recording."""
    from .simulation import Scenario, load_scenario
    from .simulation import simulate as run

    try:
        sc = Scenario.from_toml(config) if config else load_scenario(exercise.value)
        sc = sc.with_overrides(seed=seed, snr_db=_snr(snr_db), uncertainty=uncertainty, height=height, mass=mass,
                               plant=None if plant is None else {"engine": plant.value})
        with _progress() as prog:
            task = prog.add_task(f"simulating {sc.name}", total=1.0)
            rec = run(sc, progress=lambda done, total: prog.update(task, completed=done / total))
        rec.save(out)
    except _user_errors() as exc:
        _fail(exc)
    err = abs(rec.q_true - rec.q_d).max(axis=0)
    console.print(f"wrote {out} ({rec.n_samples} samples, {rec.time[-1] + rec.sample_period:.1f} s); "
                  f"max tracking error {', '.join(f'{x * 57.29578:.2f}' for x in err)} deg")


@app.command()
def reproduce(
    out: Path = typer.Option(Path("results"), help="Output folder."),
    config: Optional[Path] = typer.Option(None, help="Study TOML ([study] keys of llrr.experiments.StudyConfig)."),
    seed: Optional[int] = typer.Option(None),
    snr_db: Optional[str] = typer.Option(None, "--snr-db", help="Sensor SNR [dB], or 'none'."),
    uncertainty: Optional[float] = typer.Option(None),
    height: Optional[float] = typer.Option(None, help="Subject height [m] (default: Table 2)."),
    mass: Optional[float] = typer.Option(None, help="Subject mass [kg] (default: Table 2)."),
    requirements: Optional[bool] = typer.Option(None, "--requirements/--no-requirements",
                                                help="Run the experiments behind Table 5 (default: yes)."),
):
    """Run the paper's whole study and write results.json, tables, figures and report.html."""
    from .experiments.report import write_outputs
    from .experiments.study import run_study

    try:
        cfg = _study_config(config, seed=seed, snr_db=_snr(snr_db), uncertainty=uncertainty, height_m=height,
                            mass_kg=mass, requirements=requirements)
        stages = 9 if cfg.requirements else 3
        with _progress() as prog:
            task = prog.add_task("reproducing", total=stages)

            def step(msg):
                prog.update(task, advance=1, description=msg)

            result = run_study(cfg, progress=step)
            prog.update(task, description="writing tables, figures and report")
            paths = write_outputs(result, out)
    except _user_errors() as exc:
        _fail(exc)
    _print_summary(result)
    console.print(f"wrote {paths['results']}, {out / 'tables'}, {out / 'figures'} and {paths['report']}")


def _study_config(path, **overrides):
    import tomllib

    from pydantic import ValidationError

    from .experiments.study import StudyConfig
    from .simulation.scenario import ScenarioError, _format_errors

    from ._files import read_structured

    data = {}
    if path is not None:
        data = read_structured(path, tomllib.loads, tomllib.TOMLDecodeError, ScenarioError, "study", "TOML").get("study", {})
    for k, v in overrides.items():
        if v is not None and v is not ...:
            data[k] = v
        elif k == "snr_db" and v is None:
            data[k] = None
    try:
        return StudyConfig(**data)
    except ValidationError as exc:
        raise ScenarioError(_format_errors(exc, str(path or "study configuration"))) from None


def _print_summary(result):
    t = Table(title="INDO / NDO / IID / ID: MAE [N m] (hip, knee, ankle)")
    t.add_column("exercise")
    from .experiments.study import METHODS

    for m in METHODS:
        t.add_column(m)
    for ex, ms in result.metrics.items():
        t.add_row(ex, *[", ".join(f"{v:.3g}" for v in ms[m].MAE) for m in METHODS])
    out_console.print(t)
    if result.requirements:
        n = {m: sum(r.passed for r in rs.values()) for m, rs in result.requirements.items()}
        out_console.print("requirements passed (of 18): " + ", ".join(f"{m} {v}" for m, v in n.items()))


@app.command()
def design(
    out: Optional[Path] = typer.Option(None, help="Save the design as JSON."),
    seed: int = typer.Option(0, help="GA seed."),
    n_gen: int = typer.Option(30, help="GA generations."),
    pop_size: int = typer.Option(60, help="GA population."),
    scenario_out: Optional[Path] = typer.Option(None, help="Also write a calibration scenario TOML that follows "
                                                           "the GA trajectory (normal ROM) for `llrr simulate`."),
):
    """LMI gains with certificates and the GA-optimised excitation trajectory."""
    from .experiments.design_report import excitation_scenario, run_design, scenario_toml

    try:
        d = run_design(seed=seed, n_gen=n_gen, pop_size=pop_size)
    except _user_errors() as exc:
        _fail(exc)
    out_console.print_json(json.dumps(d))
    if out:
        from .simulation.recording import atomic_write

        atomic_write(Path(out), lambda tmp: tmp.write_text(json.dumps(d, indent=1)))
        console.print(f"wrote {out}")
    if scenario_out:
        from .simulation.recording import atomic_write

        text = scenario_toml(excitation_scenario(d["excitation"]["normal_rom_0.2Hz"]))
        atomic_write(Path(scenario_out), lambda tmp: tmp.write_text(text))
        console.print(f"wrote {scenario_out} (use: llrr simulate --exercise calibration --config {scenario_out})")


@app.command()
def calibrate(
    recording: Optional[Path] = typer.Argument(None, help="Calibration-phase log (subject relaxed). "
                                                          "Without it the default calibration scenario is simulated."),
    out: Optional[Path] = typer.Option(None, help="Save the calibration as JSON."),
    height: Optional[float] = typer.Option(None, help="Subject height [m] for the nominal model."),
    mass: Optional[float] = typer.Option(None, help="Subject mass [kg] for the nominal model."),
    angles: Angles = typer.Option(Angles.rad, help="Unit of the angle columns of the log."),
    max_condition: float = typer.Option(1e3, help="Refuse data whose regressor condition number exceeds this."),
    resample: bool = typer.Option(False, help="Interpolate a log with gaps or jitter onto a uniform grid."),
    seed: Optional[int] = typer.Option(None, help="Noise seed (simulated calibration only)."),
):
    """Identify chi_hat (online parameter estimation) and print per-parameter results."""
    from .workflows import calibrate_recording, calibrate_simulated

    try:
        if recording is None:
            res = calibrate_simulated(seed=seed, height=height, mass=mass)
        else:
            res = calibrate_recording(recording, height=height, mass=mass, angles=angles.value,
                                      max_condition=max_condition, resample=resample)
        if out:
            res.save(out)
    except _user_errors() as exc:
        _fail(exc)
    t = Table(title=f"calibration (condition number {res.condition_number:.3g})")
    df = res.to_pandas()
    for c in df.columns:
        t.add_column(c)
    for _, r in df.iterrows():
        t.add_row(*[f"{v:.5g}" if isinstance(v, float) else str(v) for v in r])
    out_console.print(t)
    if out:
        console.print(f"wrote {out}")


@app.command()
def estimate(
    recording: Path = typer.Argument(..., help="Recording (.csv or .parquet)."),
    out: Path = typer.Option(..., help="Estimates, .csv or .parquet."),
    method: Method = typer.Option(Method.INDO, help="Estimator."),
    calibration: Optional[Path] = typer.Option(None, help="Calibration JSON from `llrr calibrate`."),
    plot: Optional[Path] = typer.Option(None, help="Also draw the estimates (PNG)."),
    height: Optional[float] = typer.Option(None, help="Subject height [m] for the nominal model."),
    mass: Optional[float] = typer.Option(None, help="Subject mass [kg] for the nominal model."),
    angles: Angles = typer.Option(Angles.rad, help="Unit of the angle columns of the log."),
    resample: bool = typer.Option(False, help="Interpolate a log with gaps or jitter onto a uniform grid."),
):
    """Estimate the interaction torque tau_int of a recording."""
    from .workflows import estimate_recording

    try:
        run = estimate_recording(recording, method=method.value, calibration=calibration,
                                                height=height, mass=mass, angles=angles.value, out=out, plot=plot,
                                                resample=resample)
    except _user_errors() as exc:
        _fail(exc)
    for w in run.warnings:
        console.print(f"warning: {w}")
    console.print(f"wrote {out} ({run.recording.n_samples} samples, method {method.value})"
                  + (f" and {plot}" if plot else ""))


@app.command()
def benchmark(as_json: bool = typer.Option(False, "--json", help="Print a JSON object only."),
              repeat: int = typer.Option(5, help="Repetitions (best is reported).")):
    """Throughput of the closed loop and of the estimators (after compilation)."""
    from .benchmark import run_benchmark

    r = run_benchmark(repeat=repeat)
    if as_json:
        print(json.dumps(r))
    else:
        out_console.print_json(json.dumps(r))


def main():  # entry point
    app()


if __name__ == "__main__":  # pragma: no cover
    main()
