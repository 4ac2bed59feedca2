import json

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

import llrr
from llrr.cli import app
from llrr.estimators import OnlineCalibrator, make_estimator
from llrr.io import STREAM_NO_VELOCITY, RecordingError, load_recording
from llrr.online import OnlineEstimator
from llrr.simulation import load_scenario, simulate
from llrr.workflows import calibrate_recording, estimate_recording

runner = CliRunner()


@pytest.fixture(scope="module")
def sim_files(tmp_path_factory):
    d = tmp_path_factory.mktemp("rec")
    cal = simulate(load_scenario("calibration"))
    sq = simulate(load_scenario("squat").model_copy(update={"duration_s": 24.0}))
    paths = {}
    for suffix in (".csv", ".parquet"):
        paths[f"cal{suffix}"] = cal.save(d / f"cal{suffix}")
        paths[f"squat{suffix}"] = sq.save(d / f"squat{suffix}")
    return d, cal, sq, paths


@pytest.mark.parametrize("suffix", [".csv", pytest.param(".parquet", marks=pytest.mark.slow)])  # (2.4 s each)
def test_cli_calibrate_and_estimate_equal_in_process(sim_files, suffix, tmp_path):
    d, cal_rec, sq, paths = sim_files
    cal_json = tmp_path / "cal.json"
    r = runner.invoke(app, ["calibrate", str(paths[f"cal{suffix}"]), "--out", str(cal_json)])
    assert r.exit_code == 0, r.output
    out = tmp_path / f"est{suffix}"
    r = runner.invoke(app, ["estimate", str(paths[f"squat{suffix}"]), "--calibration", str(cal_json), "--method",
                            "INDO", "--out", str(out), "--plot", str(tmp_path / "p.png")])
    assert r.exit_code == 0, r.output
    df = pd.read_csv(out) if suffix == ".csv" else pd.read_parquet(out)
    assert list(df.columns) == ["time", "tau_int_hat1", "tau_int_hat2", "tau_int_hat3", "valid"]
    # in-process reference: the batch calibration (llrr calibrate's default) of the in-memory recording
    chi0 = np.array(sq.metadata["chi_nominal"])
    fv = np.array(sq.metadata["true_parameters"]["viscous_friction"])
    model = llrr.RobotModel(chi=chi0, viscous=fv)
    cal = calibrate_recording(cal_rec)
    assert cal.settings["method"] == "batch"
    ref = make_estimator("INDO", model).run(sq, calibration=cal)
    np.testing.assert_allclose(df[["tau_int_hat1", "tau_int_hat2", "tau_int_hat3"]].to_numpy(), ref.tau_int_hat,
                               atol=1e-9, rtol=0)
    assert (tmp_path / "p.png").stat().st_size > 1000


def test_estimate_without_calibration_warns(sim_files, tmp_path):
    _, _, _, paths = sim_files
    r = runner.invoke(app, ["estimate", str(paths["squat.csv"]), "--method", "IID", "--out", str(tmp_path / "e.csv")])
    assert r.exit_code == 0 and "warning" in r.output and "nominal model" in r.output


def _write(tmp_path, df, name="r.csv", meta=None):
    p = tmp_path / name
    df.to_csv(p, index=False)
    if meta is not None:
        (tmp_path / (name + ".json")).write_text(json.dumps(meta))
    return p


@pytest.fixture
def clean_df(sim_files):
    _, _, sq, paths = sim_files
    return pd.read_csv(paths["squat.csv"]).iloc[:3000].copy(), json.loads(
        (paths["squat.csv"].parent / "squat.csv.json").read_text())


BAD_CASES = {
    "missing": (lambda df: df.drop(columns=["tau_a2"]), r"missing column\(s\) 'tau_a2'"),
    "misspelled": (lambda df: df.rename(columns={"q3": "q_3"}), r"'q3' \(found 'q_3': misspelled\?\)"),
    "nan": (lambda df: df.assign(q2=df.q2.where(df.index != 100)), r"column 'q2' has a NaN value at row 102 \(time 0.1\)"),
    "inf": (lambda df: df.assign(tau_a1=df.tau_a1.where(df.index != 7, np.inf)), r"column 'tau_a1' has a infinite value at row 9"),
    "duplicate": (lambda df: df.assign(time=df.time.where(df.index != 50, df.time[49])), r"duplicated timestamp at row 52"),
    "nonmonotonic": (lambda df: df.assign(time=df.time.where(df.index != 50, 0.0)), r"non-monotonic timestamp at row 52"),
    "gap": (lambda df: df.drop(index=range(200, 220)), r"gap in the sample period at row 202 \(time 0.22\)"),
    "degrees": (lambda df: df.assign(q1=np.degrees(df.q1)), r"column 'q1' = -(89|90)\.\d+ at row 2 .* looks like degrees"),
}


@pytest.mark.parametrize("case", sorted(BAD_CASES))
def test_bad_recordings_fail_clearly_and_write_nothing(case, clean_df, tmp_path):
    df, meta = clean_df
    mutate, msg = BAD_CASES[case]
    p = _write(tmp_path, mutate(df), meta=meta)
    out = tmp_path / "out.csv"
    r = runner.invoke(app, ["estimate", str(p), "--method", "NDO", "--out", str(out)])
    assert r.exit_code == 2, r.output
    assert "error:" in r.output
    assert len(__import__("re").findall(msg, " ".join(r.output.split()))) == 1, r.output
    assert not out.exists()
    assert not list(tmp_path.glob(".out.csv*"))  # no temporary left behind


def test_degrees_file_loads_with_angles_deg(clean_df, tmp_path):
    df, meta = clean_df
    deg = df.copy()
    for c in ("q1", "q2", "q3", "dq1", "dq2", "dq3"):
        deg[c] = np.degrees(df[c])
    rec = load_recording(_write(tmp_path, deg, meta=meta), angles="deg")
    np.testing.assert_allclose(rec.q, df[["q1", "q2", "q3"]].to_numpy(), atol=1e-12)


def test_resample_on_request(clean_df, tmp_path):
    df, meta = clean_df
    p = _write(tmp_path, df.drop(index=range(200, 203)), meta=meta)
    with pytest.raises(RecordingError, match="gap"):
        load_recording(p)
    rec = load_recording(p, resample=True)
    assert rec.n_samples == 3000 and rec.metadata["resampled"]


def test_missing_velocity_is_differentiated(clean_df, tmp_path):
    df, meta = clean_df
    rec = load_recording(_write(tmp_path, df.drop(columns=["dq1", "dq2", "dq3"]), meta=meta))
    assert rec.metadata["dq_derived_from_q"] and rec.dq.shape == (3000, 3)


def test_calibration_log_too_short_or_not_exciting(sim_files, tmp_path):
    _, cal_rec, sq, _ = sim_files
    with pytest.raises(RecordingError, match=r"too short: 5.00 s < 10.0 s"):
        calibrate_recording(cal_rec.slice(0, 5000))
    # the robot held still excites only the gravity parameters
    still = simulate(llrr.simulation.Scenario.from_dict({
        "name": "still", "duration_s": 15.0, "trajectory": {"kind": "sum_of_sines", "offset_deg": [0, -90, 90],
        "amplitude_deg": [[0], [0], [0]], "frequency": [[0.1], [0.1], [0.1]]}, "rom": {"enforce": False}}))
    with pytest.raises(RecordingError, match="not exciting enough: condition number"):
        calibrate_recording(still, method="online")
    from llrr.estimators.batch_calibration import CalibrationError

    with pytest.raises(CalibrationError, match="joint hip: only .* regression rows outside stiction.*hardly moves"):
        calibrate_recording(still)


def test_calibration_for_another_subject_is_refused(sim_files, tmp_path):
    _, cal_rec, sq, paths = sim_files
    cal = calibrate_recording(cal_rec)
    cal.save(tmp_path / "c.json")
    r = runner.invoke(app, ["estimate", str(paths["squat.csv"]), "--calibration", str(tmp_path / "c.json"),
                            "--height", "1.60", "--mass", "60", "--out", str(tmp_path / "e.csv")])
    assert r.exit_code == 2 and "calibration is for another subject: height_m = 1.75" in " ".join(r.output.split())
    d = json.loads((tmp_path / "c.json").read_text())
    d["metadata"]["robot"] = "OtherBot"
    (tmp_path / "c2.json").write_text(json.dumps(d))
    r = runner.invoke(app, ["estimate", str(paths["squat.csv"]), "--calibration", str(tmp_path / "c2.json"),
                            "--out", str(tmp_path / "e.csv")])
    assert r.exit_code == 2 and "robot 'OtherBot'" in r.output


def test_fuzz_corrupted_recordings(clean_df, tmp_path):
    """Random corruption: every run succeeds with finite output or fails with a RecordingError."""
    df, meta = clean_df
    df = df.iloc[:600]
    rng = np.random.default_rng(123)
    outcomes = {"ok": 0, "error": 0}
    for i in range(40):
        bad = df.copy()
        for _ in range(rng.integers(1, 4)):
            kind = rng.integers(0, 6)
            col = rng.choice(list(bad.columns))
            row = int(rng.integers(0, len(bad)))
            if kind == 0:
                bad.loc[bad.index[row], col] = np.nan
            elif kind == 1:
                bad.loc[bad.index[row], col] = rng.choice([np.inf, -np.inf, 1e12])
            elif kind == 2:
                bad = bad.drop(columns=[col])
            elif kind == 3:
                bad = bad.drop(index=bad.index[row:row + int(rng.integers(1, 30))])
            elif kind == 4:
                bad = bad.sample(frac=1.0, random_state=int(rng.integers(1e6))) if rng.random() < 0.3 else bad
            else:
                bad[col] = bad[col] * rng.choice([57.3, -1.0, 0.0])
        p = _write(tmp_path, bad, name=f"f{i}.csv", meta=meta)
        try:
            res = estimate_recording(p, method=rng.choice(["ID", "NDO"])).result
        except RecordingError:
            outcomes["error"] += 1
            continue
        assert np.all(np.isfinite(res.tau_int_hat)), f"case {i}: silent NaN"
        outcomes["ok"] += 1
    assert outcomes["error"] > 5 and outcomes["ok"] > 0


def test_online_estimator_equals_batch_on_clean_data(sim_files):
    _, cal_rec, sq, _ = sim_files
    chi0 = np.array(sq.metadata["chi_nominal"])
    fv = np.array(sq.metadata["true_parameters"]["viscous_friction"])
    for m in ("ID", "NDO"):
        model = llrr.RobotModel(chi=chi0, viscous=fv)
        o = OnlineEstimator.from_model(model, method=m, warmup_s=0.0)
        batch = make_estimator(m, model).run(sq)
        out = np.empty((sq.n_samples, 3))
        for k in range(sq.n_samples):
            est, valid = o.step(sq.q[k], sq.dq[k], sq.tau_a[k], sq.time[k])
            assert valid
            out[k] = est
        np.testing.assert_array_equal(out, batch.tau_int_hat)


def test_online_estimator_rejects_bad_samples_and_recovers(sim_files, tmp_path):
    _, cal_rec, sq, _ = sim_files
    cal = calibrate_recording(cal_rec)
    cal.save(tmp_path / "c.json")
    o = OnlineEstimator.from_calibration(tmp_path / "c.json", method="INDO")
    ref = OnlineEstimator.from_calibration(cal, method="INDO")
    n = 8000
    bad_rows = set(range(3000, 3005))
    for k in range(n):
        q = sq.q[k].copy()
        if k in bad_rows:
            q[1] = np.nan
        est, valid = o.step(q, sq.dq[k], sq.tau_a[k], sq.time[k])
        if k in bad_rows:
            assert not valid
        if k == 4000:  # a stale, repeated sample
            est, valid = o.step(sq.q[k], sq.dq[k], sq.tau_a[k], sq.time[k])
            assert not valid
    assert o.n_rejected == 6
    assert np.all(np.isfinite(o.estimator.z))  # observer state not corrupted
    for k in range(n):
        ref.step(sq.q[k], sq.dq[k], sq.tau_a[k], sq.time[k])
    # after the gap the estimate re-converges to the undisturbed one
    np.testing.assert_allclose(o.estimate, ref.estimate, atol=1e-6)
    assert o.valid


def test_online_estimator_without_velocity(sim_files):
    _, _, sq, _ = sim_files
    chi0 = np.array(sq.metadata["chi_nominal"])
    fv = np.array(sq.metadata["true_parameters"]["viscous_friction"])
    o = OnlineEstimator.from_model(llrr.RobotModel(chi=chi0, viscous=fv), method="NDO")
    e0, v0 = o.step(sq.q[0], None, sq.tau_a[0], sq.time[0])
    assert not v0
    for k in range(1, 2000):
        est, valid = o.step(sq.q_true[k], None, sq.tau_a[k], sq.time[k])
    # estimated (finite) but never shown: no measured velocity (llrr.io.STREAM_NO_VELOCITY), as llrr estimate
    assert not valid and np.all(np.isfinite(est)) and o.reason == STREAM_NO_VELOCITY


def test_a_log_without_dq_gives_no_estimate_in_estimate_and_in_the_stream(sim_files, clean_df, tmp_path):
    """The hostile review: without dq columns the KF gave 2.12 / 91.4 / 109 N m at 100 % valid (16 s squat, 40 dB):
    dq differenced from the noisy angle.  One rule: llrr estimate refuses (exit 2, the file, the columns, nothing
    written), the stream shows no estimate (same reason on every sample); with dq nothing changes."""
    _, _, sq, _ = sim_files
    df, meta = clean_df
    p = _write(tmp_path, df.drop(columns=["dq1", "dq2", "dq3"]), name="nodq.csv", meta=meta)
    out = tmp_path / "e.csv"
    for method in ("KF", "STO", "GMO", "NDO"):
        r = runner.invoke(app, ["estimate", str(p), "--method", method, "--out", str(out)])
        text = " ".join(r.output.split())
        assert r.exit_code == 2 and "nodq.csv: the log has no velocity columns (dq1, dq2, dq3)" in text, r.output
        assert not out.exists()
    with pytest.raises(RecordingError, match=r"nodq\.csv: the log has no velocity columns"):
        estimate_recording(p, method="KF")
    rec = load_recording(p)
    o = OnlineEstimator.from_model(llrr.RobotModel(chi=np.array(sq.metadata["chi_nominal"]),
                                                   viscous=np.array(sq.metadata["true_parameters"]["viscous_friction"])),
                                   method="KF")
    seen = set()
    for k in range(rec.n_samples):
        _, valid = o.step(rec.q[k], None, rec.tau_a[k], rec.time[k])
        assert not valid and np.all(np.isnan(o.display))
        seen.add(o.reason)
    assert seen == {STREAM_NO_VELOCITY}
    assert estimate_recording(_write(tmp_path, df, name="dq.csv", meta=meta), method="KF").result.valid.any()


def test_cli_simulate_and_validation_errors(tmp_path):
    out = tmp_path / "s.parquet"
    r = runner.invoke(app, ["simulate", "--exercise", "leg-press", "--out", str(out), "--seed", "3", "--snr-db", "30"])
    assert r.exit_code == 0, r.output
    rec = load_recording(out)
    assert rec.metadata["seed"] == 3 and rec.metadata["scenario"]["sensors"]["snr_db"] == 30
    bad = tmp_path / "bad.toml"
    bad.write_text('[trajectory]\nkind = "squat"\nrepetitions = 99\n')
    r = runner.invoke(app, ["simulate", "--exercise", "squat", "--config", str(bad), "--out", str(tmp_path / "x.csv")])
    assert r.exit_code == 2 and "trajectory.repetitions = 99" in r.output and "Traceback" not in r.output
    r = runner.invoke(app, ["simulate", "--exercise", "squat", "--height", "2.1", "--out", str(tmp_path / "x.csv")])
    assert r.exit_code == 2 and "height = 2.1 m" in r.output


def test_cli_calibrate_without_recording_simulates():
    r = runner.invoke(app, ["calibrate"])
    assert r.exit_code == 0, r.output
    assert "chi9" in r.output and "condition number" in r.output


def test_online_estimator_validates_its_gain(sim_files):
    _, _, sq, _ = sim_files
    chi0 = np.array(sq.metadata["chi_nominal"])
    with pytest.raises(ValueError, match="Y must be"):
        OnlineEstimator.from_model(llrr.RobotModel(chi=chi0, viscous=np.ones(3)), method="NDO", Y=-5.0)
    with pytest.raises(ValueError, match="sample_period"):
        OnlineEstimator.from_model(llrr.RobotModel(chi=chi0, viscous=np.ones(3)), sample_period=0.0)


@pytest.mark.parametrize("method", ["KF", "STO"])
def test_cli_estimate_with_a_momentum_observer_equals_streaming(sim_files, tmp_path, method):
    """llrr calibrate, then llrr estimate --method KF: the calibrated model and the calibration log's sensor noise;
    OnlineEstimator.from_calibration on the same file gives the same numbers sample by sample."""
    d, cal_rec, sq, paths = sim_files
    cal_json = tmp_path / "cal.json"
    assert runner.invoke(app, ["calibrate", str(paths["cal.parquet"]), "--out", str(cal_json)]).exit_code == 0
    cal = llrr.estimators.CalibrationResult.load(cal_json)
    assert len(cal.metadata["sensor_noise"]["sigma_q"]) == 3
    out = tmp_path / "est.parquet"
    r = runner.invoke(app, ["estimate", str(paths["squat.parquet"]), "--calibration", str(cal_json), "--method",
                            method, "--out", str(out)])
    assert r.exit_code == 0, r.output
    df = pd.read_parquet(out)
    o = OnlineEstimator.from_calibration(cal_json, method=method)
    n = 2000
    stream = np.array([o.step(sq.q[k], sq.dq[k], sq.tau_a[k], sq.time[k])[0].copy() for k in range(n)])
    np.testing.assert_allclose(df[["tau_int_hat1", "tau_int_hat2", "tau_int_hat3"]].to_numpy()[:n], stream,
                               atol=1e-9, rtol=0)
    err = np.abs(df[["tau_int_hat1", "tau_int_hat2"]].to_numpy() - sq.tau_int[:, :2])[df.valid.to_numpy()]
    assert err.mean() < 0.5


def test_cli_unknown_method_is_a_user_error(sim_files, tmp_path):
    d, cal_rec, sq, paths = sim_files
    r = runner.invoke(app, ["estimate", str(paths["squat.csv"]), "--method", "XYZ", "--out", str(tmp_path / "e.csv")])
    assert r.exit_code == 2 and "KF" in r.output


def test_an_exo4_log_without_dq_is_refused_by_estimate(tmp_path):
    """The same rule on any robot (the chain path of llrr estimate)."""
    s = tmp_path / "S.csv"
    assert runner.invoke(app, ["simulate", "--robot", "exo4", "--duration", "3", "--out", str(s)]).exit_code == 0
    df = pd.read_csv(s)
    p = _write(tmp_path, df.drop(columns=[f"dq{j}" for j in range(1, 5)]), name="S_nodq.csv",
               meta=json.loads((tmp_path / "S.csv.json").read_text()))
    out = tmp_path / "e.csv"
    r = runner.invoke(app, ["estimate", str(p), "--robot", "exo4", "--method", "KF", "--out", str(out)])
    text = " ".join(r.output.split())
    assert r.exit_code == 2 and "S_nodq.csv: the log has no velocity columns (dq1, dq2, dq3, dq4)" in text, r.output
    assert not out.exists()
    assert runner.invoke(app, ["estimate", str(s), "--robot", "exo4", "--method", "KF", "--out", str(out)]).exit_code == 0


def test_calibrate_refuses_a_log_without_dq_as_estimate_does(sim_files, clean_df, tmp_path):
    """``llrr calibrate`` accepted a log without dq (the estimate rule, llrr.io.STREAM_NO_VELOCITY, was not its):
    its momentum form has terms nonlinear in dq that the differenced velocity's 3-12 rad/s of noise bias; the 30 s
    calibration log at 40 dB without dq failed only by chance ("chi3 is poorly determined ... does not excite it").
    Refused, exit 2, naming the file and the columns, before anything is fitted; with dq it calibrates."""
    _, _, _, paths = sim_files
    df = pd.read_csv(paths["cal.csv"])
    meta = json.loads((paths["cal.csv"].parent / "cal.csv.json").read_text())
    p = _write(tmp_path, df.drop(columns=["dq1", "dq2", "dq3"]), name="cal_nodq.csv", meta=meta)
    out = tmp_path / "never.json"
    r = runner.invoke(app, ["calibrate", str(p), "--out", str(out)])
    text = " ".join(r.output.split())
    assert r.exit_code == 2 and "cal_nodq.csv: the log has no velocity columns (dq1, dq2, dq3): llrr calibrates only " \
        "on a measured joint velocity" in text, r.output
    assert not out.exists()
    with pytest.raises(RecordingError, match=r"cal_nodq\.csv: the log has no velocity columns"):
        calibrate_recording(p)


def _exo4_log(path, q_cols, dq_cols, cur_cols):
    """A 1 s exo4 log (current-driven) at rest mid-range, with the given column names."""
    from llrr.robot import load_robot

    rb = load_robot("exo4")
    n = 1000
    mid = 0.5 * (rb.lower + rb.upper)
    d = {"time": np.arange(n) * 1e-3}
    for j in range(rb.n):
        d[q_cols[j]] = np.full(n, mid[j]) + 0.01 * np.sin(np.arange(n) * 1e-2 + j)
        d[dq_cols[j]] = 0.01 * 1e-2 / 1e-3 * np.cos(np.arange(n) * 1e-2 + j)
        d[cur_cols[j]] = np.full(n, 0.1 * (j + 1))
    pd.DataFrame(d).to_csv(path, index=False, float_format="%.17g")
    return rb, path


def test_f15_numbered_angles_with_named_currents_are_read(tmp_path):
    """The third review's F15: a log with numbered angles ``q1..qn`` and named ``current_<joint>`` columns was
    refused asking for ``i1``.  Each group of columns is numbered or named on its own: the mixed log reads exactly
    as the all-named one; a group written both ways is refused naming both forms."""
    from llrr.robot import load_robot

    names = load_robot("exo4").joint_names
    num = lambda p: [f"{p}{j + 1}" for j in range(len(names))]  # noqa: E731
    named = lambda p: [f"{p}_{j}" for j in names]  # noqa: E731
    rb, p_named = _exo4_log(tmp_path / "named.csv", named("q"), named("dq"), named("current"))
    _, p_mixed = _exo4_log(tmp_path / "mixed.csv", num("q"), num("dq"), named("current"))
    _, p_mixed2 = _exo4_log(tmp_path / "mixed2.csv", named("q"), num("dq"), num("i"))
    a = load_recording(p_named, rb)
    for p in (p_mixed, p_mixed2):
        b = load_recording(p, rb)
        for x in ("time", "q", "dq", "tau_a"):
            np.testing.assert_array_equal(getattr(a, x), getattr(b, x))
    both = pd.read_csv(p_mixed).assign(i2=0.2)
    both.to_csv(tmp_path / "both.csv", index=False)
    with pytest.raises(RecordingError, match=r"both\.csv: the current columns are both numbered \(i2\) and named "
                                             r"\(current_.*\): keep one form"):
        load_recording(tmp_path / "both.csv", rb)
