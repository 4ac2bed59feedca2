"""``llrr population --robot R`` (issue 19): the n-joint protocol per sampled subject, the same numbers on any
worker count; a robot that carries no subject (the UR10e) refused with exit 2 and why."""

import pandas as pd
import pytest
from typer.testing import CliRunner

from llrr.cli import app
from llrr.experiments.robot_population import (RobotPopulationConfig, draw_robot_subject, run_robot_population)
from llrr.robot import load_robot

from robot_helpers import UR10E, needs_ur10e

runner = CliRunner()
TINY = dict(subjects=2, seed=7, calibration_s=12.0, session_s=3.0)


@needs_ur10e
def test_population_on_a_robot_without_a_subject_is_refused_with_exit_2_and_why(tmp_path):
    r = runner.invoke(app, ["population", "--robot", str(UR10E), "--subjects", "2", "--out", str(tmp_path / "p")])
    assert r.exit_code == 2, r.output
    assert "carries no subject" in r.output and "ur10e" in r.output.lower()
    assert "Traceback" not in r.output and not (tmp_path / "p").exists()


def test_population_subjects_outside_the_robots_range_are_refused_naming_the_field(tmp_path):
    cfg = tmp_path / "pop.toml"
    cfg.write_text("subjects = 2\nheight_m = [1.40, 1.80]\n")
    r = runner.invoke(app, ["population", "--robot", "exo4", "--config", str(cfg), "--out", str(tmp_path / "p")])
    assert r.exit_code == 2, r.output
    assert "height_m" in r.output and "1.5-1.95 m" in r.output and "exo4" in r.output


def test_robot_subjects_draw_from_the_robots_range_and_depend_on_seed_and_index_only():
    rb = load_robot("exo4")
    cfg = RobotPopulationConfig(**TINY)
    a = [draw_robot_subject(cfg, rb, i) for i in range(2)]
    b = [draw_robot_subject(cfg.with_overrides(subjects=50), rb, i) for i in range(2)]
    assert a == b
    lo, hi = rb.subject.height_range
    assert all(lo <= d.height_m <= hi and d.mass_kg <= rb.subject.max_mass for d in a)


@pytest.mark.slow
def test_a_tiny_exo4_population_gives_every_method_per_joint_and_the_same_rows_on_any_worker_count(tmp_path):
    cfg = RobotPopulationConfig(**TINY)
    runs = {w: run_robot_population(cfg, "exo4", tmp_path / f"w{w}", workers=w, processes=False,
                                    worker_timeout_s=60.0) for w in (1, 2)}
    rows = {w: pd.read_parquet(tmp_path / f"w{w}" / "rows.parquet") for w in runs}
    pd.testing.assert_frame_equal(rows[1], rows[2])
    df = rows[1]
    assert (df["status"] == "ok").all(), df[df["status"] != "ok"]["reason"].unique()
    assert sorted(df["method"].unique()) == ["GMO", "ID", "KF", "NDO", "STO"]
    assert list(df[df["subject"] == 0]["joint_name"].unique()) == list(load_robot("exo4").joint_names)
    assert len(df) == 2 * 5 * 4 and df["relative_error"].notna().all()
    summary = pd.read_csv(tmp_path / "w1" / "summary.csv")
    assert set(summary["joint_name"]) == {*load_robot("exo4").joint_names, "worst"}
    assert "<table" in (tmp_path / "w1" / "report.html").read_text()
