"""Any robot through the whole product (issue 19): a newcomer's four-joint log through calibrate, estimate and
live with no code of their own, and a robot added from a URDF + TOML without touching ``src/``."""

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

from llrr.cli import app
from llrr.robot import load_robot
from llrr.simulation.chain_plant import simulate_chain

from test_robot import write_robot

runner = CliRunner()
JOINT_TERMS = {"coulomb_nm": 0.5, "armature": 0.02}


def _newcomers_log(rec, robot, path):
    """The log as the newcomer's exoskeleton writes it: columns named after its joints, motor currents [A], no
    sidecar and no ground truth."""
    d = {"time": rec.time}
    for prefix, x in (("q", rec.q), ("dq", rec.dq), ("current", rec.tau_a / robot.actuation.drive_gain)):
        for j, name in enumerate(robot.joint_names):
            d[f"{prefix}_{name}"] = x[:, j]
    pd.DataFrame(d).to_csv(path, index=False, float_format="%.17g")
    return path


def _estimates(path, n):
    e = pd.read_csv(path)
    return e[[f"tau_int_hat{j}" for j in range(1, n + 1)]].to_numpy(), e["valid"].to_numpy(dtype=bool)


@pytest.mark.slow
def test_a_newcomers_four_joint_log_runs_through_calibrate_estimate_and_live(tmp_path):
    rb = load_robot("exo4")
    cal = simulate_chain({"robot": "exo4", "duration_s": 20.0, "seed": 1, "interaction_nm": 0.0, **JOINT_TERMS})
    ses = simulate_chain({"robot": "exo4", "duration_s": 8.0, "seed": 2, "interaction_nm": [8.0, 6.0, 5.0, 2.0],
                          **JOINT_TERMS})
    cal_log = _newcomers_log(cal, rb, tmp_path / "calibration.csv")
    ses_log = _newcomers_log(ses, rb, tmp_path / "session.csv")

    r = runner.invoke(app, ["calibrate", str(cal_log), "--robot", "exo4", "--out", str(tmp_path / "cal.json")])
    assert r.exit_code == 0, r.output
    r = runner.invoke(app, ["estimate", str(ses_log), "--robot", "exo4", "--calibration", str(tmp_path / "cal.json"),
                            "--method", "KF", "--out", str(tmp_path / "est.csv")])
    assert r.exit_code == 0, r.output
    est, valid = _estimates(tmp_path / "est.csv", 4)
    assert valid.mean() > 0.95
    mae = np.abs(est[valid] - ses.tau_int[valid]).mean(axis=0)
    rms = np.sqrt(np.mean(ses.tau_int ** 2, axis=0))
    # measured (2026-12-18): MAE 0.13 / 0.10 / 0.07 / 0.18 N m against RMS 1.6 / 2.0 / 0.8 / 0.34 N m; the ankle's
    # 0.5 N m Coulomb friction (1.5x its RMS torque) is only known within +-F_c while it sticks
    assert np.all(mae[:3] < 0.15 * rms[:3]), (mae, rms)
    assert mae[3] < 0.7 * rms[3], (mae, rms)

    # live replays the same log through the same estimator: the numbers it shows as valid are llrr estimate's
    log = tmp_path / "live.csv"
    r = runner.invoke(app, ["live", "--robot", "exo4", "--calibration", str(tmp_path / "cal.json"), "--method", "KF",
                            "--replay", str(ses_log), "--speed", "50", "--port", "0", "--log", str(log)])
    assert r.exit_code == 0, r.output
    shown, shown_valid = _estimates(log, 4)
    assert shown.shape == est.shape and shown_valid.mean() > 0.95
    both = shown_valid & valid
    np.testing.assert_array_equal(shown[both], est[both])
    page = pd.read_csv(log, nrows=1)
    assert [c for c in page.columns if c.startswith("tau_int_hat")] == [f"tau_int_hat{j}" for j in range(1, 5)]


def test_the_four_joint_session_is_refused_against_the_paper_robot_and_another_robot(tmp_path):
    rb = load_robot("exo4")
    ses = simulate_chain({"robot": "exo4", "duration_s": 1.0, "seed": 2})
    log = _newcomers_log(ses, rb, tmp_path / "session.csv")
    r = runner.invoke(app, ["estimate", str(log), "--method", "KF", "--out", str(tmp_path / "est.csv")])
    assert r.exit_code == 2 and "q1" in r.output, r.output
    arm = write_robot(tmp_path / "arm")
    r = runner.invoke(app, ["estimate", str(log), "--robot", str(arm), "--method", "KF",
                            "--out", str(tmp_path / "est.csv")])
    assert r.exit_code == 2, r.output
    assert "my_arm" in r.output and "hip_flexion" in r.output, r.output
    assert not (tmp_path / "est.csv").exists()


def test_a_calibration_of_another_robot_is_refused_naming_both(tmp_path):
    cal = simulate_chain({"robot": "exo4", "duration_s": 20.0, "seed": 1, "interaction_nm": 0.0, **JOINT_TERMS})
    rec_path = tmp_path / "cal.csv"
    cal.save(rec_path)
    r = runner.invoke(app, ["calibrate", str(rec_path), "--robot", "exo4", "--out", str(tmp_path / "cal.json")])
    assert r.exit_code == 0, r.output
    arm = write_robot(tmp_path / "arm")
    two = simulate_chain({"robot": str(arm), "duration_s": 1.0, "seed": 3})
    two.save(tmp_path / "arm.csv")
    r = runner.invoke(app, ["estimate", str(tmp_path / "arm.csv"), "--robot", str(arm), "--method", "KF",
                            "--calibration", str(tmp_path / "cal.json"), "--out", str(tmp_path / "est.csv")])
    assert r.exit_code == 2, r.output
    assert "exo4" in r.output and "my_arm" in r.output, r.output


def test_a_robot_from_a_new_urdf_and_toml_simulates_calibrates_and_estimates_without_code(tmp_path):
    arm = write_robot(tmp_path / "arm")
    out = tmp_path / "out"
    r = runner.invoke(app, ["simulate", "--robot", str(arm), "--exercise", "calibration", "--duration", "15",
                            "--seed", "1", "--out", str(out / "cal.csv")])
    assert r.exit_code == 0, r.output
    r = runner.invoke(app, ["simulate", "--robot", str(arm), "--duration", "5", "--seed", "2",
                            "--out", str(out / "ses.csv")])
    assert r.exit_code == 0, r.output
    r = runner.invoke(app, ["calibrate", str(out / "cal.csv"), "--robot", str(arm), "--out", str(out / "cal.json")])
    assert r.exit_code == 0, r.output
    truth = pd.read_csv(out / "ses.csv")[["tau_int1", "tau_int2"]].to_numpy()
    for method in ("GMO", "KF"):
        mae = {}
        for which, cal in (("calibrated", ["--calibration", str(out / "cal.json")]), ("true", [])):
            # without --calibration: the robot's nominal model, which is this simulation's plant
            r = runner.invoke(app, ["estimate", str(out / "ses.csv"), "--robot", str(arm), *cal, "--method", method,
                                    "--out", str(out / f"{method}-{which}.csv")])
            assert r.exit_code == 0, r.output
            est, valid = _estimates(out / f"{method}-{which}.csv", 2)
            assert valid.mean() > 0.9
            mae[which] = np.abs(est[valid] - truth[valid]).mean(axis=0)
        # within 25 % of the torque's RMS, or (the KF on the light elbow, 0.045 N m RMS: 0.028 N m with the true
        # model itself) within 20 % of what the true model gives: the calibration costs the method little
        ok = np.maximum(0.25 * np.sqrt(np.mean(truth ** 2, axis=0)), 1.2 * mae["true"])
        assert np.all(mae["calibrated"] < ok), (method, mae)
