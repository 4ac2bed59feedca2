"""`llrr calibrate`'s choice of fitted groups and prior, the two readings of a relative standard error, and the
warning when a base parameter's error could exceed its target (issue 22, item 1)."""

import json

import numpy as np
import pytest
from typer.testing import CliRunner

from llrr.cli import app
from llrr.model import THETA_NAMES
from llrr.simulation import load_scenario, simulate

runner = CliRunner()


@pytest.fixture(scope="module")
def logs(tmp_path_factory):
    """The default calibration scenario of the paper's subject and of a 1.44 m / 45 kg one (issue 22: eq. 28
    barely excites a short subject's ankle; chi6 1.4-1.75 % off)."""
    d = tmp_path_factory.mktemp("cal")
    paper = simulate(load_scenario("calibration")).save(d / "paper.csv")
    short = simulate(load_scenario("calibration").with_overrides(height=1.44, mass=45.0)).save(d / "short.csv")
    return {"paper": paper, "short": short}


def _calibrate(log, tmp_path, *args):
    tmp_path.mkdir(parents=True, exist_ok=True)
    out = tmp_path / "cal.json"
    r = runner.invoke(app, ["calibrate", str(log), "--out", str(out), *args])
    return r, (json.loads(out.read_text()) if out.exists() else None)


def test_prior_none_and_width(logs, tmp_path):
    r, tables = _calibrate(logs["paper"], tmp_path / "a", "--prior", "tables")
    assert r.exit_code == 0, r.output
    spread = np.array(tables["settings"]["prior"])
    assert spread.shape == (len(THETA_NAMES),) and np.all(spread > 0)
    r, wide = _calibrate(logs["paper"], tmp_path / "b", "--prior", "2.5")
    assert r.exit_code == 0, r.output
    np.testing.assert_allclose(wide["settings"]["prior"], 2.5 * spread, rtol=1e-15)
    r, none = _calibrate(logs["paper"], tmp_path / "c", "--prior", "none")
    assert r.exit_code == 0, r.output
    assert none["settings"]["prior"] is None
    # the paper's eq. 28 excites every parameter: the data outweigh the tables' prior, and dropping it moves no
    # estimate by more than a standard error
    from llrr.estimators.results import CalibrationResult

    se_t = np.array(tables["standard_error"])
    th_t, th_n = (CalibrationResult.from_dict(x).model.theta for x in (tables, none))
    fitted = [THETA_NAMES.index(n) for n in tables["theta_names"]]
    assert np.all(np.abs(th_n[fitted] - th_t[fitted]) < se_t)
    # a prior far narrower than the tables holds chi near the nominal model (30 % off this subject): the fit
    # cannot explain the torques and is refused, naming the joint -- the prior reached the calibrator
    r, narrow = _calibrate(logs["paper"], tmp_path / "d", "--prior", "1e-4")
    assert r.exit_code == 2 and narrow is None
    assert "residual" in r.output and "hip" in r.output, r.output


@pytest.mark.parametrize("value", ["0", "-1", "nan", "inf", "wide"])
def test_prior_bad_value_is_a_user_error(logs, tmp_path, value):
    r, out = _calibrate(logs["paper"], tmp_path, "--prior", value)
    assert r.exit_code == 2 and out is None
    assert "--prior" in r.output and value in r.output and "Traceback" not in r.output


def test_identify_fits_only_the_groups_named(logs, tmp_path):
    r, cal = _calibrate(logs["paper"], tmp_path, "--identify", "chi,viscous")
    assert r.exit_code == 0, r.output
    assert cal["theta_names"] == [n for n in THETA_NAMES if n.startswith(("chi", "viscous"))]
    assert cal["settings"]["identify"] == ["chi", "viscous"]


@pytest.mark.parametrize("args, words", [
    (["--identify", "chi,stribeck"], ["stribeck", "allowed"]),
    (["--identify", " , "], ["--identify", "one or more groups"]),
    (["--identify", "chi", "--no-friction"], ["--identify", "--no-friction"]),
    (["--identify", "chi", "--method", "online"], ["online"]),
])
def test_identify_bad_use_is_a_user_error(logs, tmp_path, args, words):
    r, out = _calibrate(logs["paper"], tmp_path, *args)
    assert r.exit_code == 2 and out is None, r.output
    assert all(w in r.output for w in words), r.output


def test_table_shows_se_against_the_estimate_and_against_the_prior(logs, tmp_path):
    r, cal = _calibrate(logs["paper"], tmp_path)
    assert r.exit_code == 0, r.output
    assert "SE/|est|" in r.output and "SE/prior" in r.output and "rel. SE" not in r.output
    from llrr.estimators.results import CalibrationResult

    df = CalibrationResult.from_dict(cal).to_pandas()
    names = list(df["parameter"])
    spread = np.array(cal["settings"]["prior"])
    for k, n in enumerate(names):
        se, est = df["standard_error"][k], df["estimated"][k]
        if not np.isfinite(se):
            continue
        if est != 0:
            assert df["se_over_estimate"][k] == pytest.approx(se / abs(est), rel=1e-12)
        assert df["se_over_prior"][k] == pytest.approx(se / spread[THETA_NAMES.index(n)], rel=1e-12)
    # the case of the issue: a joint parameter whose standard error is a large share of its (small) value reads
    # small against the prior: the two columns must not be confused
    joint = df[~df["parameter"].str.startswith("chi")]
    assert (joint["se_over_estimate"] > 10 * joint["se_over_prior"]).any()


def test_warns_when_the_error_could_exceed_the_target(logs, tmp_path):
    r, cal = _calibrate(logs["short"], tmp_path)
    assert r.exit_code == 0, r.output
    assert "warning" in r.output and "chi6" in r.output and "1.5 % target" in r.output, r.output
    # the warning is the standard errors', not the truth's: chi6's SE is the one above 0.75 %
    se = dict(zip(cal["theta_names"], cal["standard_error"]))
    chi6 = cal["chi_hat"][5]
    assert 2 * se["chi6"] / abs(chi6) > 0.015
    # the paper's subject: every chi within 2 SE of the target, no warning; a tighter target warns again
    r, _ = _calibrate(logs["paper"], tmp_path / "p")
    assert r.exit_code == 0 and "warning" not in r.output, r.output
    r, _ = _calibrate(logs["paper"], tmp_path / "q", "--target", "0.005")
    assert r.exit_code == 0 and "warning" in r.output and "chi6" in r.output, r.output


def test_target_must_be_a_fraction(logs, tmp_path):
    r, out = _calibrate(logs["paper"], tmp_path, "--target", "1.5")
    assert r.exit_code == 2 and out is None and "--target" in r.output and "fraction" in r.output
