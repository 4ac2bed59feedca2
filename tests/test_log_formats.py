"""Log formats (issue 20, item 1): a lab's own four-joint log through calibrate, estimate and live with a format
TOML and no code; the UR10e's real logs through the built-in ``ur-csv`` (../shared/datasets/ur10e, skipped
without it): the damaged log refused at its first bad row or its bad rows dropped and counted, time going
backwards named; a format file's mistakes refused naming the field, the value and the file."""

import signal
import subprocess
import sys
import time
import warnings
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

from llrr.cli import app
from llrr.io import BadRowsWarning, RecordingError, load_recording
from llrr.log_format import FormatError, builtin_formats, load_format
from llrr.robot import load_robot

runner = CliRunner()
DATA = Path(__file__).resolve().parents[1].parent / "shared" / "datasets" / "ur10e"
if not DATA.is_dir():
    DATA = Path(__file__).resolve().parents[3] / "shared" / "datasets" / "ur10e"
needs_data = pytest.mark.skipif(not (DATA / "urdf" / "ur10e.urdf").is_file(),
                                reason=f"the UR10e logs are not at {DATA} (../shared/datasets/ur10e, README there)")
DAMAGED = DATA / "identification" / "ur-19_09_27-11_32_02.csv"

# the lab's convention: its own names, degrees, deg/s, motor currents [A], time in ms; its knee counts flexion
# positive (exo4's knee angle is the opposite) and its hip flexion angle is read 90 deg from exo4's zero
LAB = {"hip_flexion": ("HipFlex", 1, 90.0), "hip_abduction": ("HipAbd", 1, 0.0), "knee": ("Knee", -1, 0.0),
       "ankle": ("Ankle", 1, 0.0)}
LAB_FORMAT = """\
[format]
name = "lab4"
description = "our exoskeleton's logger: 500 Hz, degrees, motor currents"
delimiter = ";"
header = true

[time]
column = "timestamp_ms"
unit = "ms"
""" + "".join(f"""
[joints.{j}]
sign = {s}
zero_offset = {off}
angle = {{ column = "{n}_deg", unit = "deg" }}
velocity = {{ column = "{n}_dps", unit = "deg/s" }}
current = {{ column = "{n}_A", unit = "A" }}
""" for j, (n, s, off) in LAB.items())


def _lab_log(src, dst, robot):
    """An ``llrr simulate --robot exo4`` log at 1 kHz as the lab's logger writes it: every second sample (500 Hz),
    ``timestamp_ms``, the lab's names, signs and zero, degrees, deg/s, motor currents, ';'-separated, no sidecar;
    and the same samples in llrr's own columns (the reference)."""
    f = pd.read_csv(src).iloc[::2].reset_index(drop=True)
    lab = {"timestamp_ms": np.round(f["time"].to_numpy() * 1e3, 6)}
    for i, (j, (n, s, off)) in enumerate(LAB.items(), start=1):
        k = robot.joint_names.index(j)
        assert k == i - 1
        lab[f"{n}_deg"] = s * (np.degrees(f[f"q{i}"].to_numpy()) - off)
        lab[f"{n}_dps"] = s * np.degrees(f[f"dq{i}"].to_numpy())
        lab[f"{n}_A"] = s * f[f"tau_a{i}"].to_numpy() / robot.actuation.drive_gain[k]
    pd.DataFrame(lab).to_csv(dst, sep=";", index=False, float_format="%.17g")
    ref = dst.with_name(dst.stem + "_llrr.csv")
    f[["time", *[f"{p}{i}" for p in ("q", "dq", "tau_a") for i in range(1, 5)]]].to_csv(ref, index=False,
                                                                                     float_format="%.17g")
    return dst, ref


def _estimates(path, n):
    e = pd.read_csv(path)
    return e[[f"tau_int_hat{j}" for j in range(1, n + 1)]].to_numpy(), e["valid"].to_numpy(dtype=bool)


@pytest.mark.slow
def test_the_lab_log_runs_through_calibrate_estimate_and_live_with_a_format_toml(tmp_path):
    rb = load_robot("exo4")
    for name, extra in (("cal", ["--exercise", "calibration", "--duration", "30", "--seed", "1"]),
                        ("ses", ["--duration", "8", "--seed", "2"])):
        r = runner.invoke(app, ["simulate", "--robot", "exo4", *extra, "--out", str(tmp_path / f"{name}_sim.csv")])
        assert r.exit_code == 0, r.output
    fmt = tmp_path / "lab4.toml"
    fmt.write_text(LAB_FORMAT)
    cal, cal_ref = _lab_log(tmp_path / "cal_sim.csv", tmp_path / "cal.csv", rb)
    ses, ses_ref = _lab_log(tmp_path / "ses_sim.csv", tmp_path / "ses.csv", rb)

    # read through the format: the same recording as llrr's own columns of the same samples
    a = load_recording(ses, rb, format=fmt)
    b = load_recording(ses_ref, rb)
    assert a.sample_period == pytest.approx(0.002) and a.n_samples == b.n_samples
    for x, y in ((a.time, b.time), (a.q, b.q), (a.dq, b.dq), (a.tau_a, b.tau_a)):
        np.testing.assert_allclose(x, y, rtol=1e-12, atol=1e-12)

    # calibrate and estimate with the format: the numbers of the reference log
    for log, out in ((cal, "cal.json"), (cal_ref, "cal_ref.json")):
        r = runner.invoke(app, ["calibrate", str(log), "--robot", "exo4", "--out", str(tmp_path / out)]
                          + (["--format", str(fmt)] if log == cal else []))
        assert r.exit_code == 0, r.output
    import json

    doc, ref = (json.loads((tmp_path / f).read_text()) for f in ("cal.json", "cal_ref.json"))
    for k in ("residual_rms", "standard_error"):
        np.testing.assert_allclose(doc[k], ref[k], rtol=1e-6, atol=1e-9)
    for log, out in ((ses, "est.csv"), (ses_ref, "est_ref.csv")):
        r = runner.invoke(app, ["estimate", str(log), "--robot", "exo4", "--calibration", str(tmp_path / "cal.json"),
                                "--method", "KF", "--out", str(tmp_path / out)]
                          + (["--format", str(fmt)] if log == ses else []))
        assert r.exit_code == 0, r.output
    est, valid = _estimates(tmp_path / "est.csv", 4)
    est_ref, valid_ref = _estimates(tmp_path / "est_ref.csv", 4)
    np.testing.assert_array_equal(valid, valid_ref)
    assert valid.mean() > 0.95
    np.testing.assert_allclose(est[valid], est_ref[valid], rtol=1e-6, atol=1e-6)

    # live replays the lab's file through the format (a real `llrr live` process, ended by SIGTERM): the numbers it
    # shows as valid are llrr estimate's
    log = tmp_path / "live.csv"
    proc = subprocess.Popen([sys.executable, "-m", "llrr.cli", "live", "--robot", "exo4", "--calibration",
                             str(tmp_path / "cal.json"), "--method", "KF", "--replay", str(ses), "--format", str(fmt),
                             "--speed", "20", "--port", "0", "--log", str(log)], stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True)
    try:
        deadline = time.monotonic() + 120.0
        while time.monotonic() < deadline and proc.poll() is None:
            if log.exists() and log.read_bytes().count(b"\n") > a.n_samples:  # header + every sample
                break
            time.sleep(0.5)
    finally:
        proc.send_signal(signal.SIGTERM)
        out, _ = proc.communicate(timeout=60)
    assert f"{a.n_samples} samples" in out, out
    shown, shown_valid = _estimates(log, 4)
    assert shown.shape == est.shape and shown_valid.mean() > 0.95
    both = shown_valid & valid
    np.testing.assert_array_equal(shown[both], est[both])


def _small_lab_log(path, n=400, edit=None):
    """A short 500 Hz lab log (two joints of a resting exo4 moving slowly), ';'-separated, as text lines."""
    t = np.arange(n) * 2.0
    lines = ["timestamp_ms;" + ";".join(f"{v}_{u}" for v, _, _ in LAB.values() for u in ("deg", "dps", "A"))]
    for k in range(n):
        row = [f"{t[k]:g}"]
        for i, (name, s, off) in enumerate(LAB.values()):
            q = 10.0 * np.sin(2 * np.pi * 0.5 * t[k] / 1e3 + i)
            dq = 10.0 * np.pi * np.cos(2 * np.pi * 0.5 * t[k] / 1e3 + i)
            row += [f"{s * (q - off):.9g}", f"{s * dq:.9g}", "0.5"]
        lines.append(";".join(row))
    if edit:
        edit(lines)
    path.write_text("\n".join(lines) + "\n")
    return path


def test_a_corrupt_row_is_refused_with_its_number_or_dropped_and_counted(tmp_path):
    rb = load_robot("exo4")
    fmt = tmp_path / "lab4.toml"
    fmt.write_text(LAB_FORMAT)

    def corrupt(lines):
        lines[101] = lines[101].replace("0.5", "n/a", 1)  # file line 102
        lines[201] = ";".join(lines[201].split(";")[:5])  # line 202: a truncated row

    log = _small_lab_log(tmp_path / "lab.csv", edit=corrupt)
    with pytest.raises(RecordingError, match=r"lab\.csv: row 102: the joints\.hip_flexion\.current column is not a "
                                             r"number: 'n/a'; 2 such row\(s\) \(rows 102, 202\)"):
        load_recording(log, rb, format=fmt)
    with pytest.warns(BadRowsWarning, match=r"dropped 2 bad row\(s\) of 400 .*rows 102, 202"):
        rec = load_recording(log, rb, format=fmt, drop_bad_rows=True, resample=True)
    assert rec.metadata["bad_rows"]["count"] == 2 and rec.metadata["bad_rows"]["rows"] == [102, 202]
    assert rec.interpolated.sum() == 2  # the two dropped samples, interpolated over and never valid
    # through the CLI: exit 2 naming the row, no traceback
    r = runner.invoke(app, ["calibrate", str(log), "--robot", "exo4", "--format", str(fmt), "--out",
                            str(tmp_path / "c.json")])
    assert r.exit_code == 2 and "row 102" in r.output and "Traceback" not in r.output, r.output


def test_time_going_backwards_names_every_such_row(tmp_path):
    rb = load_robot("exo4")
    fmt = tmp_path / "lab4.toml"
    fmt.write_text(LAB_FORMAT)

    def back(lines):  # file lines 51 and 301 step back in time
        for k in (50, 300):
            f = lines[k].split(";")
            f[0] = f"{float(f[0]) - 5.0:g}"
            lines[k] = ";".join(f)

    log = _small_lab_log(tmp_path / "lab.csv", edit=back)
    with pytest.raises(RecordingError, match=r"non-monotonic timestamp at row 51: .*2 row\(s\) whose time is not "
                                             r"after the rows before it \(time going backwards or repeated\): rows "
                                             r"51, 301"):
        load_recording(log, rb, format=fmt)
    with pytest.warns(BadRowsWarning, match=r"rows 51, 301: time not after the rows before it"):
        rec = load_recording(log, rb, format=fmt, drop_bad_rows=True, resample=True)
    assert rec.metadata["bad_rows"]["rows"] == [51, 301]


@pytest.mark.parametrize("edit, expected", [
    (lambda s: s.replace('unit = "deg" }', 'unit = "degrees" }', 1),
     r"field 'joints\.hip_flexion\.angle\.unit' = 'degrees': Input should be 'rad' or 'deg'"),
    (lambda s: s.replace('"HipFlex_dps"', '"HipFlex_dsp"'),
     r"field 'joints\.hip_flexion\.velocity\.column' = 'HipFlex_dsp': no such column in .*lab\.csv .*'HipFlex_dps'\?"),
    (lambda s: s.replace('[joints.knee]', '[joints.kne]'),
     r"field 'joints': .*not the robot's: kne; missing: knee"),
    (lambda s: s.replace('sign = -1', 'sign = 2'), r"field 'joints\.knee\.sign' = 2"),
    (lambda s: s.replace('header = true', 'header = false'),
     r"field 'time\.column' = 'timestamp_ms': the format has no header"),
    (lambda s: s.replace('delimiter = ";"', 'delimiter = ";;"'), r"field 'format\.delimiter' = ';;': must be one"),
    (lambda s: s.replace('current = { column = "Knee_A", unit = "A" }', ''),
     r"field 'joints\.knee': give its torque or its current"),
])
def test_a_format_files_mistake_is_refused_naming_the_field_the_value_and_the_file(tmp_path, edit, expected):
    rb = load_robot("exo4")
    fmt = tmp_path / "lab4.toml"
    fmt.write_text(edit(LAB_FORMAT))
    log = _small_lab_log(tmp_path / "lab.csv")
    with pytest.raises(FormatError, match=expected) as e:
        load_recording(log, rb, format=fmt)
    assert str(fmt) in str(e.value)
    r = runner.invoke(app, ["calibrate", str(log), "--robot", "exo4", "--format", str(fmt), "--out",
                            str(tmp_path / "c.json")])
    assert r.exit_code == 2 and "lab4.toml" in r.output and "Traceback" not in r.output, r.output


def test_a_velocity_the_format_does_not_give_is_derived_on_the_real_timestamps_and_never_valid(tmp_path):
    """An irregular 500 Hz log (2 and 3 ms steps) without velocity columns: dq is differentiated from the angle on
    the file's own timestamps, then resampled with it, and the recording says it is derived (no valid estimate:
    recordings.md, 'A log without velocity')."""
    rb = load_robot("exo4")
    text = LAB_FORMAT.replace('header = true', 'header = true\nsampling = "irregular"')
    text = "\n".join(x for x in text.splitlines() if not x.startswith("velocity"))
    fmt = tmp_path / "lab4_nodq.toml"
    fmt.write_text(text)
    steps = np.where(np.arange(399) % 3 == 0, 3.0, 2.0)

    def irregular(lines):
        t = np.concatenate([[0.0], np.cumsum(steps)])
        for k in range(1, len(lines)):
            f = lines[k].split(";")
            f[0] = f"{t[k - 1]:g}"
            lines[k] = ";".join(f)

    log = _small_lab_log(tmp_path / "lab.csv", edit=irregular)
    rec = load_recording(log, rb, format=fmt)
    assert rec.metadata["dq_derived_from_q"] and rec.metadata["resampled"]
    raw = pd.read_csv(log, sep=";")
    t = raw["timestamp_ms"].to_numpy() / 1e3
    knee = -np.radians(raw["Knee_deg"].to_numpy())  # the lab's knee sign
    dq_real = np.gradient(knee, t)
    np.testing.assert_allclose(rec.time, np.arange(len(rec.time)) * 0.002 + t[0], atol=1e-12)
    np.testing.assert_allclose(rec.dq[:, 2], np.interp(rec.time, t, dq_real), rtol=1e-9, atol=1e-9)
    with pytest.raises(RecordingError, match=r"the format file \(.*lab4_nodq\.toml\) says the units .*drop --angles"):
        load_recording(log, rb, format=fmt, angles="deg")


def test_the_built_in_formats_and_an_unknown_name():
    assert builtin_formats() == ("llrr", "ur-csv")
    assert load_format("llrr") is None  # llrr's own columns: read as without a format
    assert load_format("ur-csv").irregular
    with pytest.raises(FormatError, match="no such built-in format .*llrr, ur-csv"):
        load_format("ur-cvs")


# ---------------------------------------------------------------- the UR10e's real logs (ur-csv)
UR10E_TOML = """\
[robot]
name = "ur10e"
urdf = "{urdf}"
actuation = "current"
sample_period = 0.002
""" + "".join(f"""
[joints.{j}]
limit = {lim}
drive_gain = {g}
""" for j, lim, g in zip(("shoulder_pan_joint", "shoulder_lift_joint", "elbow_joint", "wrist_1_joint",
                          "wrist_2_joint", "wrist_3_joint"), (33.0, 30.85, 17.74, 6.0, 5.7, 5.33),
                         (10.0, 10.6956, 8.4566, 9.0029, 9.48, 10.1232)))  # the authors' drive gains [N m/A]


@pytest.fixture(scope="module")
def ur10e(tmp_path_factory):
    """The UR10e from the data set's URDF and a TOML of current drives (limits: the URDF's efforts / gains)."""
    p = tmp_path_factory.mktemp("ur10e") / "ur10e.toml"
    p.write_text(UR10E_TOML.format(urdf=DATA / "urdf" / "ur10e.urdf"))
    return p


@needs_data
def test_the_damaged_ur_log_is_refused_at_its_first_bad_row_or_its_bad_rows_dropped_and_counted(ur10e, tmp_path):
    rb = load_robot(ur10e)
    with pytest.raises(RecordingError, match=r"ur-19_09_27-11_32_02\.csv: column 'dq1' = 7\.115 rad/s at row 2 "):
        load_recording(DAMAGED, rb, format="ur-csv")
    with pytest.warns(BadRowsWarning, match=r"dropped 20 bad row\(s\) of 1139 \(--drop-bad-rows\): rows 1, 2, 3"):
        rec = load_recording(DAMAGED, rb, format="ur-csv", drop_bad_rows=True)
    # rows 1-20 of the file are garbage (values up to 1e305, and rows of plausible size between them that jump by
    # metres); from row 21 on the log is a robot at rest, then moving
    assert rec.metadata["bad_rows"]["rows"] == list(range(1, 21))
    assert rec.time[0] == pytest.approx(0.727) and rec.n_samples == 1119
    assert np.all(np.abs(rec.q) < 2 * np.pi) and np.all(np.abs(rec.dq) < 3.2)
    # the CLI: refused naming row 2, or the dropped rows printed, never silently
    r = runner.invoke(app, ["calibrate", str(DAMAGED), "--robot", str(ur10e), "--format", "ur-csv", "--out",
                            str(tmp_path / "c.json")])
    assert r.exit_code == 2 and "at row 2 " in r.output, r.output
    r = runner.invoke(app, ["calibrate", str(DAMAGED), "--robot", str(ur10e), "--format", "ur-csv",
                            "--drop-bad-rows", "--out", str(tmp_path / "c.json")])
    assert "warning:" in r.output and "dropped 20 bad row(s) of 1139" in " ".join(r.output.split()), r.output


@needs_data
def test_every_ur_log_reads_through_ur_csv_resampled_on_its_real_timestamps(ur10e):
    """No other file of the folder has a bad row or time going backwards: each reads as it is, on a uniform grid
    at its median interval; only the samples over its rare 30 ms gaps are invented."""
    rb = load_robot(ur10e)
    files = sorted(p for p in DATA.glob("*/*.csv") if p != DAMAGED)
    assert len(files) == 28
    for f in files:
        with warnings.catch_warnings():
            warnings.simplefilter("error", BadRowsWarning)
            rec = load_recording(f, rb, format="ur-csv")
        raw = pd.read_csv(f, header=None).to_numpy(dtype=float)
        assert rec.q.shape[1] == 6 and np.allclose(np.diff(rec.time), rec.metadata["sample_period_s"])
        assert rec.time[0] == raw[0, 0] and rec.time[-1] <= raw[-1, 0]
        assert rec.metadata["log_format"] == "ur-csv" and not rec.metadata["dq_derived_from_q"]
        assert rec.interpolated.mean() < 0.01, (f.name, rec.interpolated.mean())
        # the grid starts on the first sample: its values are the file's, currents through the drive gains
        np.testing.assert_allclose(rec.q[0], raw[0, 1:7], rtol=1e-12)
        np.testing.assert_allclose(rec.dq[0], raw[0, 7:13], rtol=1e-12)
        np.testing.assert_allclose(rec.tau_a[0], raw[0, 13:19] * rb.actuation.drive_gain, rtol=1e-12)
        # later grid points lie on the line between the real samples around them
        k = len(rec.time) // 2
        j = np.searchsorted(raw[:, 0], rec.time[k])
        w = (rec.time[k] - raw[j - 1, 0]) / (raw[j, 0] - raw[j - 1, 0])
        np.testing.assert_allclose(rec.q[k], (1 - w) * raw[j - 1, 1:7] + w * raw[j, 1:7], rtol=1e-9, atol=1e-12)


@needs_data
def test_time_going_backwards_in_a_ur_log_is_named(ur10e, tmp_path):
    rb = load_robot(ur10e)
    lines = (DATA / "validation" / "ur-20_01_17-p1.csv").read_text().splitlines()
    for k in (99, 499):  # rows 100 and 500 step back by 25 ms (the rows of a real file, edited in a temporary copy)
        f = lines[k].split(",")
        f[0] = f"{float(f[0]) - 0.025:.3f}"
        lines[k] = ",".join(f)
    p = tmp_path / "back.csv"
    p.write_text("\n".join(lines) + "\n")
    with pytest.raises(RecordingError, match=r"non-monotonic timestamp at row 100: .*rows 100, 500; pass "
                                             r"--drop-bad-rows"):
        load_recording(p, rb, format="ur-csv")
    with pytest.warns(BadRowsWarning, match=r"dropped 2 bad row\(s\) of 918 .*rows 100, 500: time not after"):
        load_recording(p, rb, format="ur-csv", drop_bad_rows=True)


def test_drop_bad_rows_on_llrrs_own_log_without_a_format(tmp_path):
    """--drop-bad-rows is one rule, with or without a format: a paper-robot log with a NaN torque (file row 12) and
    a time stepping back (row 31) is refused at the first, or read with both dropped and counted."""
    n = 200
    t = np.arange(n) * 1e-3
    d = {"time": t}
    for i in range(1, 4):
        d[f"q{i}"] = 0.1 * np.sin(2 * np.pi * t + i) - (0.5 if i == 2 else 0.0)
        d[f"dq{i}"] = 0.2 * np.pi * np.cos(2 * np.pi * t + i)
        d[f"tau_a{i}"] = np.full(n, 5.0)
    f = pd.DataFrame(d)
    f.loc[10, "tau_a2"] = np.nan  # file row 12 (the header is row 1)
    f.loc[29, "time"] = f.loc[27, "time"]  # file row 31: time going back
    p = tmp_path / "own.csv"
    f.to_csv(p, index=False, float_format="%.17g")
    with pytest.raises(RecordingError, match=r"column 'tau_a2' has a NaN value at row 12"):
        load_recording(p)
    with pytest.warns(BadRowsWarning, match=r"dropped 2 bad row\(s\) of 200 .*rows 12, 31: "):
        rec = load_recording(p, drop_bad_rows=True, resample=True)
    assert rec.metadata["bad_rows"]["rows"] == [12, 31] and rec.n_samples == n
    assert rec.interpolated.sum() == 2
