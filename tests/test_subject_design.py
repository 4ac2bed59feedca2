"""`llrr design --height H --mass M`: a calibration trajectory designed for the subject, every base parameter's
predicted standard error within the target (issue 22, item 1; docs/calibration.md "A trajectory for the
subject")."""

import json

import numpy as np
import pytest
from typer.testing import CliRunner

from llrr.cli import app
from llrr.parameters import Parameters

pytest.importorskip("pymoo")

runner = CliRunner()
SHORT = Parameters.from_subject(1.44, 45.0)  # the robot's shortest subject, the BSIP tables as the nominal model


@pytest.fixture(scope="module")
def short_design():
    from llrr.design.subject import design_for_subject

    return design_for_subject(SHORT, seed=3, n_gen=2, pop_size=6)  # bounded GA: 18 predictions


@pytest.mark.slow
def test_design_for_a_short_subject_meets_the_target_where_eq28_does_not(short_design):
    d = short_design
    assert not d.eq28_meets_target and 2 * d.eq28_rse[5] > 0.015  # eq. 28 barely excites chi6 (the foot)
    assert d.meets_target and np.all(2 * d.predicted_rse <= 0.015)
    # inside the normal ROM, the frequency cap and the condition number llrr calibrate accepts
    assert d.rom_violation_deg <= 0
    assert d.trajectory.max_frequency_hz() <= 0.2 + 1e-12
    assert d.condition_number <= 1e3


@pytest.mark.slow
def test_same_seed_same_design(short_design):
    from llrr.design.subject import design_for_subject

    again = design_for_subject(SHORT, seed=3, n_gen=2, pop_size=6)
    np.testing.assert_array_equal(again.x, short_design.x)
    np.testing.assert_array_equal(again.predicted_rse, short_design.predicted_rse)


def test_the_prediction_sees_what_eq28_misses_for_a_short_subject():
    """BatchCalibrator.predict on eq. 28: chi6's predicted SE of a 1.44 m subject is several times the paper
    subject's (issue 22: measured 0.79 % against 0.33 %), and the others are far below the target."""
    from llrr.design.subject import predicted_relative_se
    from llrr.simulation.trajectories import eq28

    short, _ = predicted_relative_se(eq28("hz", 30.0), SHORT.with_bsip_uncertainty(0.2))
    paper, _ = predicted_relative_se(eq28("hz", 30.0), Parameters.table2().with_bsip_uncertainty(0.2))
    assert 2 * short[5] > 0.015 > 2 * paper[5]
    assert np.all(2 * np.delete(short, 5) < 0.015)


@pytest.mark.parametrize("args, words", [
    (["--height", "-1", "--mass", "45"], ["height = -1.0", "> 0"]),
    (["--height", "1.44", "--mass", "0"], ["mass = 0.0", "> 0"]),
    (["--height", "2.3", "--mass", "70"], ["height = 2.3 m", "1.44-1.85", "--allow-out-of-range"]),
    (["--height", "1.70", "--mass", "120"], ["mass = 120.0 kg", "--allow-out-of-range"]),
    (["--height", "1.70"], ["--height and --mass"]),
    (["--height", "1.70", "--mass", "60", "--target", "0"], ["--target 0.0"]),
    (["--height", "1.70", "--mass", "60", "--duration", "1"], ["--duration 1.0"]),
])
def test_bad_subject_exits_2_naming_the_field(args, words, tmp_path):
    out = tmp_path / "d.toml"
    r = runner.invoke(app, ["design", *args, "--scenario-out", str(out)])
    assert r.exit_code == 2, r.output
    assert "Traceback" not in r.output
    for w in words:
        assert w in r.output, r.output
    assert not out.exists()


def test_from_calibration_without_a_subject_exits_2(tmp_path):
    cal = tmp_path / "cal.json"
    cal.write_text(json.dumps({"chi_hat": [1.0] * 9}))
    r = runner.invoke(app, ["design", "--from-calibration", str(cal)])
    assert r.exit_code == 2 and "Traceback" not in r.output, r.output
    assert str(cal) in r.output, r.output
