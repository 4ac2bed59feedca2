"""Never a silent wrong number: every refusal at the boundary, at the CLI, with exit 2, the user's path or
row in the message, and nothing written (or the earlier file intact, byte for byte)."""

import json
import os
import re
import signal
import subprocess
import sys
import time

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

from csv_helpers import write_csv

from llrr.cli import app
from llrr.simulation import load_scenario, simulate

runner = CliRunner()


@pytest.fixture(scope="module")
def log(tmp_path_factory):
    d = tmp_path_factory.mktemp("logs")
    rec = simulate(load_scenario("squat").with_overrides(duration=4.0))
    p = rec.save(d / "squat.csv")
    return pd.read_csv(p), json.loads((d / "squat.csv.json").read_text())


def _write(tmp_path, df, meta, name="r.csv", raw_meta=None):
    p = tmp_path / name
    write_csv(df, p)
    side = tmp_path / (name + ".json")
    side.write_text(raw_meta if raw_meta is not None else json.dumps(meta))
    return p


def _refused(args, pattern, *untouched):
    before = {p: p.read_bytes() for p in untouched if p.exists()}
    r = runner.invoke(app, args)
    text = " ".join(r.output.split())
    assert r.exit_code == 2, r.output
    assert r.exception is None or isinstance(r.exception, SystemExit), r.exception
    assert re.search(pattern, text), text
    for p, b in before.items():
        assert p.read_bytes() == b, f"{p} changed"
    return text


def _estimate(tmp_path, p, *extra):
    return ["estimate", str(p), "--method", "NDO", "--out", str(tmp_path / "out.csv"), *extra]


# ------------------------------------------------------------------ plausibility
def test_torque_beyond_the_actuator_limit_is_refused_with_row(log, tmp_path):
    df, meta = log
    df = df.copy()
    df.loc[10, "tau_a1"] = 1e300
    p = _write(tmp_path, df, meta)
    _refused(_estimate(tmp_path, p), r"r\.csv: column 'tau_a1' = 1e\+300 N m at row 12 .* exceeds the hip actuator's "
                                     r"limit 768\.458 N m")
    assert not (tmp_path / "out.csv").exists()
    # within the tolerance option it passes
    df.loc[10, "tau_a1"] = 768.458 * 1.04
    p = _write(tmp_path, df, meta)
    r = runner.invoke(app, _estimate(tmp_path, p))
    assert r.exit_code == 0, r.output


def test_angle_beyond_the_mechanical_range_is_refused(log, tmp_path):
    df, meta = log
    df = df.copy()
    df.loc[5, "q2"] = 1.0  # knee hyperextended by 57 deg
    p = _write(tmp_path, df, meta)
    _refused(_estimate(tmp_path, p), r"column 'q2' = 1 rad at row 7 .* outside the knee's mechanical range")


# ------------------------------------------------------------------ time units
def test_time_in_milliseconds_is_detected_and_converted(log, tmp_path):
    df, meta = log
    ms = df.assign(time=np.round(df.time * 1000.0, 6))
    p = _write(tmp_path, ms, {k: v for k, v in meta.items() if k != "sample_period_s"})
    _refused(_estimate(tmp_path, p), r"column 'time' looks like milliseconds: median interval 1 .*--time-unit ms")
    p = _write(tmp_path, ms, meta)  # the sidecar says 0.001 s
    _refused(_estimate(tmp_path, p), r"looks like milliseconds: median interval 1 where the sidecar says a period of "
                                     r"0\.001 s")
    r = runner.invoke(app, _estimate(tmp_path, p, "--time-unit", "ms"))
    assert r.exit_code == 0, r.output
    ref = tmp_path / "ref.csv"
    runner.invoke(app, ["estimate", str(_write(tmp_path, df, meta, "s.csv")), "--method", "NDO", "--out", str(ref)])
    np.testing.assert_allclose(pd.read_csv(tmp_path / "out.csv").tau_int_hat1, pd.read_csv(ref).tau_int_hat1,
                               atol=1e-9)


# ------------------------------------------------------------------ resampling
def test_resample_refuses_long_gaps_and_marks_interpolated_samples_invalid(log, tmp_path):
    df, meta = log
    gap = df.drop(index=range(1000, 1100))  # 100 ms missing
    p = _write(tmp_path, gap, meta)
    _refused(_estimate(tmp_path, p, "--resample"), r"gap of 0\.101 s at row 1002 \(time 1\.1\) is longer than 0\.05 s \(--max-gap\)")
    short = df.drop(index=range(1000, 1020))  # 20 ms missing
    p = _write(tmp_path, short, meta)
    r = runner.invoke(app, _estimate(tmp_path, p, "--resample"))
    assert r.exit_code == 0, r.output
    out = pd.read_csv(tmp_path / "out.csv")
    t = out.time.to_numpy()
    invented = (t > df.time[999] + 1e-9) & (t < df.time[1020] - 1e-9)
    assert invented.sum() == 20
    assert not out.valid[invented].any()
    from llrr.estimators.estimators import WARMUP_S

    assert out.valid[~invented & (t >= WARMUP_S)].all()
    # a wrong period would multiply the rows: refused, not minutes of work
    p = _write(tmp_path, short, {**meta, "sample_period_s": 1e-5})
    _refused(_estimate(tmp_path, p, "--resample"), r"microseconds|would grow \d+ rows to \d+")


# ------------------------------------------------------------------ sidecars and calibration files
@pytest.mark.parametrize("raw, pattern", [
    ("[1, 2]", r"r\.csv\.json: metadata sidecar must be a JSON object"),
    ('{"sample_period_s": "fast"}', r"r\.csv\.json: metadata field 'sample_period_s' = 'fast'"),
    ('{"subject": {"height_m": "tall", "mass_kg": 70}}', r"metadata field 'subject\.height_m' = 'tall'"),
])
def test_bad_sidecars_are_refused(log, tmp_path, raw, pattern):
    df, meta = log
    p = _write(tmp_path, df, meta, raw_meta=raw)
    _refused(_estimate(tmp_path, p, "--height", "1.75", "--mass", "75"), pattern)


def test_truncated_last_line_names_the_row(log, tmp_path):
    df, meta = log
    p = _write(tmp_path, df.iloc[:500], meta)
    text = p.read_text()
    p.write_text(text[: text.rstrip().rfind(",") - 3])  # cut inside the last row
    _refused(_estimate(tmp_path, p), r"row 501 .*(truncated|not numeric)")


def test_semicolon_file_gets_a_hint(log, tmp_path):
    df, meta = log
    p = tmp_path / "r.csv"
    df.iloc[:100].to_csv(p, index=False, sep=";")
    _refused(_estimate(tmp_path, p), r"separated by semicolons\? llrr reads comma-separated CSV")


# ------------------------------------------------------------------ output paths
def test_outputs_that_would_destroy_inputs_are_refused(log, tmp_path):
    df, meta = log
    p = _write(tmp_path, df, meta)
    _refused(["estimate", str(p), "--method", "NDO", "--out", str(p)], r"r\.csv: the estimates file would overwrite "
                                                                          r"the input", p)
    _refused(["calibrate", str(p), "--out", str(p)], r"unsupported calibration file format '\.csv'", p)
    _refused(["estimate", str(p), "--method", "NDO", "--out", str(tmp_path / "e.txt")],
             r"e\.txt: unsupported estimates file format")
    (tmp_path / "adir.csv").mkdir()
    _refused(["estimate", str(p), "--method", "NDO", "--out", str(tmp_path / "adir.csv")], r"adir\.csv: is a folder")


@pytest.mark.skipif(os.geteuid() == 0, reason="root can write anywhere")
def test_unwritable_output_folder_is_refused_before_work(log, tmp_path):
    df, meta = log
    p = _write(tmp_path, df, meta)
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o500)
    _refused(["estimate", str(p), "--method", "NDO", "--out", str(ro / "o.csv")], r"ro: cannot write into")


@pytest.mark.slow
def test_failing_plot_leaves_no_estimates(log, tmp_path):
    df, meta = log
    p = _write(tmp_path, df, meta)
    out = tmp_path / "o.csv"
    _refused(["estimate", str(p), "--method", "NDO", "--out", str(out), "--plot", str(tmp_path / "p.gif")],
             r"p\.gif: unsupported plot format")
    assert not out.exists()
    # --plot creates missing folders like --out does
    r = runner.invoke(app, ["estimate", str(p), "--method", "NDO", "--out", str(tmp_path / "a" / "o.csv"),
                            "--plot", str(tmp_path / "b" / "c" / "p.png")])
    assert r.exit_code == 0, r.output
    assert (tmp_path / "b" / "c" / "p.png").stat().st_size > 1000


def test_reproduce_refuses_a_file_or_foreign_folder_before_running(tmp_path):
    f = tmp_path / "res"
    f.write_text("mine")
    _refused(["reproduce", "--out", str(f)], r"res: is a file; give a folder", f)
    d = tmp_path / "mine"
    d.mkdir()
    (d / "thesis.tex").write_text("x")
    _refused(["reproduce", "--out", str(d)], r"mine: folder exists and is not an llrr output folder .*--force")
    assert (d / "thesis.tex").read_text() == "x"


def test_max_condition_nan_is_refused(log, tmp_path):
    df, meta = log
    p = _write(tmp_path, df, meta)
    _refused(["calibrate", str(p), "--max-condition", "nan"], r"--max-condition .* must be finite")


# ------------------------------------------------------------------ permissions
def test_files_honour_the_umask_and_keep_the_mode_they_replace(log, tmp_path):
    df, meta = log
    p = _write(tmp_path, df, meta)
    out = tmp_path / "o.csv"
    old = os.umask(0o022)
    try:
        r = runner.invoke(app, ["estimate", str(p), "--method", "NDO", "--out", str(out)])
        assert r.exit_code == 0, r.output
        assert (out.stat().st_mode & 0o777) == 0o644
        out.chmod(0o640)
        r = runner.invoke(app, ["estimate", str(p), "--method", "NDO", "--out", str(out)])
        assert r.exit_code == 0, r.output
        assert (out.stat().st_mode & 0o777) == 0o640
        sim = tmp_path / "sim.parquet"
        r = runner.invoke(app, ["simulate", "--exercise", "leg-press", "--out", str(sim), "--snr-db", "none"])
        assert r.exit_code == 0, r.output
        for f in (sim, tmp_path / "sim.parquet.json"):
            assert (f.stat().st_mode & 0o777) == 0o644, f
    finally:
        os.umask(old)


# ------------------------------------------------------------------ signals
@pytest.mark.slow
def test_sigterm_during_simulate_leaves_no_temporary_files(tmp_path):
    out = tmp_path / "long.csv"
    # a 15-minute squat: it is killed as soon as its temporary output file appears, i.e. while writing
    cfg = tmp_path / "long.toml"
    cfg.write_text('name = "long"\nexercise = "squat"\nduration_s = 900.0\n[trajectory]\nkind = "squat"\n'
                   'repetitions = 25\nperiod_s = 12.0\n[sensors]\nsnr_db = 40.0\n')
    proc = subprocess.Popen([sys.executable, "-m", "llrr.cli", "simulate", "--exercise", "squat", "--config", str(cfg),
                             "--out", str(out)], stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and not list(tmp_path.glob(".long.csv*")):
        if proc.poll() is not None:
            break
        time.sleep(0.02)
    proc.send_signal(signal.SIGTERM)
    proc.wait(timeout=60)
    assert proc.returncode != 0
    assert not out.exists()
    assert not list(tmp_path.glob(".long*")), list(tmp_path.iterdir())


# ------------------------------------------------------------------ simulation limits
def test_a_scenario_too_big_for_memory_is_refused_before_allocating(tmp_path):
    cfg = tmp_path / "day.toml"
    cfg.write_text('name = "day"\nexercise = "squat"\nduration_s = 86400.0\n[trajectory]\nkind = "squat"\n')
    t0 = time.monotonic()
    _refused(["simulate", "--exercise", "squat", "--config", str(cfg), "--out", str(tmp_path / "d.csv")],
             r"scenario 'day': 86400000 samples .* need about 57\.9 GiB, more than the limit of 4 GiB "
             r"\(--max-memory-gb\)")
    assert time.monotonic() - t0 < 20
    assert not (tmp_path / "d.csv").exists()


@pytest.mark.slow  # two closed-loop simulations through the CLI, 3 s and 25 s (3.7 s): in the full suite (CI), not in the quick subset
def test_a_lost_trajectory_is_reported_and_recorded(tmp_path):
    cfg = tmp_path / "limp.toml"
    cfg.write_text('name = "limp"\nexercise = "squat"\nduration_s = 3.0\n[trajectory]\nkind = "squat"\n'
                   '[controller]\nkind = "none"\n')
    out = tmp_path / "limp.csv"
    r = runner.invoke(app, ["simulate", "--exercise", "squat", "--config", str(cfg), "--out", str(out)])
    assert r.exit_code == 0, r.output
    assert "warning: the robot lost the trajectory" in " ".join(r.output.split())
    meta = json.loads((tmp_path / "limp.csv.json").read_text())
    assert meta["tracking_lost"] is True and max(meta["max_tracking_error_rad"]) > np.radians(20)
    ok = tmp_path / "ok.csv"
    r = runner.invoke(app, ["simulate", "--exercise", "leg-press", "--out", str(ok)])
    assert "lost the trajectory" not in r.output
    assert json.loads((tmp_path / "ok.csv.json").read_text())["tracking_lost"] is False


@pytest.mark.slow  # a 25 s closed-loop simulation through the CLI (2 s): in the full suite (CI), not in the quick subset
def test_out_of_range_subject_can_be_allowed_from_the_cli(tmp_path):
    out = tmp_path / "small.csv"
    _refused(["simulate", "--exercise", "leg-press", "--height", "1.3", "--mass", "40", "--out", str(out)],
             r"height = 1\.3 m: the robot is built for 1\.44-1\.85 m .*--allow-out-of-range")
    r = runner.invoke(app, ["simulate", "--exercise", "leg-press", "--height", "1.3", "--mass", "40", "--out", str(out),
                            "--allow-out-of-range"])
    assert r.exit_code == 0, r.output


def test_an_unwritable_system_path_names_the_users_file(log, tmp_path):
    df, meta = log
    p = _write(tmp_path, df, meta)
    _refused(["estimate", str(p), "--method", "NDO", "--out", "/proc/llrr-test.csv"],
             r"^error: /proc/llrr-test\.csv: cannot")


@pytest.mark.slow
def test_online_calibration_that_has_not_settled_is_refused(tmp_path):
    rec = simulate(load_scenario("calibration").with_overrides(duration=15.0))
    p = rec.save(tmp_path / "c15.csv")
    _refused(["calibrate", str(p), "--method", "online"], r"c15\.csv: online calibration: chi\d comes within 10 % of "
                                                          r"its final value only at t = .* not converged")


@pytest.mark.slow
def test_reproduce_replaces_an_earlier_run_whole(tmp_path):
    out = tmp_path / "results"
    (out / "tables").mkdir(parents=True)
    (out / "results.json").write_text("{}")  # an earlier llrr run
    (out / "tables" / "table5.csv").write_text("stale")
    r = runner.invoke(app, ["reproduce", "--out", str(out), "--no-requirements"])
    assert r.exit_code == 0, r.output
    assert not (out / "tables" / "table5.csv").exists()  # not left beside the new results
    assert json.loads((out / "results.json").read_text())["requirements"] == {}
    assert (out / "report.html").exists()
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]  # no temporary folder left


@pytest.mark.parametrize("edit, pattern", [
    (lambda d: d.update(chi_hat=[0.0] * 9, model={**d["model"], "chi": [0.0] * 9}), r"chi1 = 0 is not physical"),
    (lambda d: d.update(llrr_version="99.0.0"), r"written by llrr 99\.0\.0, newer than this llrr"),
    (lambda d: d.update(settings="oops"), r"settings"),
])
def test_bad_calibration_files_are_refused_at_the_cli(log, tmp_path, edit, pattern):
    df, meta = log
    p = _write(tmp_path, df, meta)
    cal = simulate(load_scenario("calibration").with_overrides(duration=12.0))
    cal_path = cal.save(tmp_path / "cal.csv")
    good = tmp_path / "good.json"
    r = runner.invoke(app, ["calibrate", str(cal_path), "--out", str(good)])
    assert r.exit_code == 0, r.output
    d = json.loads(good.read_text())
    edit(d)
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps(d))
    out = tmp_path / "never.csv"
    _refused(["estimate", str(p), "--calibration", str(bad), "--out", str(out)], r"bad\.json: .*" + pattern)
    assert not out.exists()


@pytest.mark.slow
def test_sigint_during_reproduce_keeps_the_earlier_run_whole(tmp_path):
    out = tmp_path / "results"
    (out / "tables").mkdir(parents=True)
    (out / "results.json").write_text('{"earlier": true}')
    (out / "tables" / "table3.csv").write_text("earlier")
    proc = subprocess.Popen([sys.executable, "-m", "llrr.cli", "reproduce", "--out", str(out), "--no-requirements"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    deadline = time.monotonic() + 120
    # interrupt as soon as the new run starts writing its (temporary) folder
    while time.monotonic() < deadline and proc.poll() is None:
        if [p for p in tmp_path.iterdir() if p.name.startswith(".results.")]:
            break
        time.sleep(0.01)
    assert proc.poll() is None, "reproduce finished before it could be interrupted"
    proc.send_signal(signal.SIGINT)
    proc.wait(timeout=60)
    assert proc.returncode != 0
    assert (out / "results.json").read_text() == '{"earlier": true}'  # the earlier run, byte for byte
    assert (out / "tables" / "table3.csv").read_text() == "earlier"
    assert sorted(str(p.relative_to(out)) for p in out.rglob("*")) == ["results.json", "tables", "tables/table3.csv"]
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]
