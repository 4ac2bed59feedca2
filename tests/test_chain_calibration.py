"""The n-joint batch calibration (llrr.estimators.chain_calibration) and n-joint logs (llrr.io), on data
synthesised without any llrr simulator (tests/chain_data.py): a seeded Fourier trajectory per joint, exact
dq and ddq, tau_a = model.torque(q, dq, ddq) of a "true" model (links scaled by 1 +- 20 %, nonzero Coulomb,
armature, offset, viscous) and white noise at a given SNR on q, dq and tau_a."""

import json

import numpy as np
import pandas as pd
import pytest

from chain_data import fourier_trajectory, synthetic_log, true_model
from robot_helpers import UR10E, needs_ur10e
from llrr.backends.planar3 import paper_base_map
from llrr.chain_model import ChainModel
from llrr.estimators.batch_calibration import BatchCalibrator
from llrr.estimators.chain_calibration import (CalibrationError, ChainCalibrator, project_consistent, realise,
                                              structural_dependencies)
from llrr.estimators.results import CalibrationFileError, CalibrationResult, ChainCalibrationResult
from llrr.io import RecordingError, load_recording
from llrr.model import RobotModel
from llrr.robot import load_robot, paper_robot
from llrr.simulation.recording import Recording

SNR_DB = 60.0  # on q, dq and tau_a: signal RMS / noise RMS = 1000


def _calibrate(robot, seed, snr_db=SNR_DB, **kw):
    true = true_model(robot, np.random.default_rng(seed))
    rec = synthetic_log(robot, true, seed=seed + 1, snr_db=snr_db)
    cal = ChainCalibrator(ChainModel.from_robot(robot), 1e-3, torque_timing="sample", **kw)
    return cal, true, cal.run(rec, model_true=true)


def _identified_truth(cal, true):
    """The truth of what the fit estimates: a structurally unidentifiable joint term (fixed at nominal) folds its
    difference from nominal into the base parameters (``ChainCalibrator.fold``)."""
    dep = cal.dependent
    th = true.theta
    return th + cal.fold @ (th[dep] - cal.nominal.theta[dep])


def _base_errors(cal, true, res):
    nb = cal.nominal.backend.n_base
    truth = _identified_truth(cal, true)[:nb]
    err = res.model.beta - truth
    se = res.standard_error[:nb]  # beta leads the fitted parameters
    assert res.fitted[:nb] == cal.nominal.backend.base_names
    return truth, err, se


def _criterion_failures(cal, true, res, nonzero_only=False):
    """Issue 19's done-when: every base parameter within 2 % of its truth or its standard error >= its error
    (``nonzero_only``: of the base parameters whose truth is not 0 to round-off)."""
    truth, err, se = _base_errors(cal, true, res)
    names = cal.nominal.backend.base_names
    zero = np.abs(truth) <= 1e-12 * np.abs(truth).max()
    return [f"{names[i]} (true {truth[i]:.4g}, error {err[i]:.3g} = {err[i] / se[i]:+.2f} SE)"
            for i in range(len(names)) if not (abs(err[i]) <= 0.02 * abs(truth[i]) or se[i] >= abs(err[i]))
            and not (nonzero_only and zero[i])]


@pytest.fixture(scope="module")
def exo4():
    return load_robot("exo4")


@pytest.fixture(scope="module")
def exo4_cal(exo4):
    return _calibrate(exo4, seed=1)


@pytest.fixture(scope="module")
def ur10e():
    return load_robot(UR10E)


@pytest.fixture(scope="module")
def ur10e_cal(ur10e):
    return _calibrate(ur10e, seed=1)


# ----------------------------------------------------------------------------
# identification quality (exo4, UR10e)
# ----------------------------------------------------------------------------
#: Issue 19's done-when criterion as written fails, for a reason of statistics: a base parameter whose truth is 0
#: (the URDF's symmetric links: products of inertia, off-axis first moments) has no 2 % band, so it needs its error
#: within one standard error, which an honest standard error allows only 68 % of the time.  Every failure below is
#: such a parameter, at 1.0 to 1.6 SE (exo4: 2 of its 8 zero parameters; UR10e: 6 of 17, the expected third); every
#: nonzero base parameter passes.  Kept as strict xfails with the seed fixed, so that a change shows.
ZERO_TRUTH = ("fails only on base parameters whose truth is 0 by the URDF's symmetry (no 2 % band): {}, at 1.0 to "
              "1.6 standard errors, as honest standard errors do a third of the time")


@pytest.mark.slow
@pytest.mark.xfail(strict=True, reason=ZERO_TRUTH.format("Ixy[thigh_link], Iyz[foot_link]"))
def test_exo4_every_base_parameter_within_2pct_or_its_standard_error(exo4_cal):
    assert _criterion_failures(*exo4_cal) == []


@needs_ur10e
@pytest.mark.xfail(strict=True, reason=ZERO_TRUTH.format("Ixy[upper_arm_link], mcx[forearm_link], "
                                                         "Ixz[forearm_link], Ixz[wrist_1_link], mcx[wrist_2_link], "
                                                         "Ixz[wrist_2_link]"))
@pytest.mark.slow
def test_ur10e_every_base_parameter_within_2pct_or_its_standard_error(ur10e_cal):
    assert _criterion_failures(*ur10e_cal) == []


def test_exo4_base_parameters_with_nonzero_truth_within_2pct_or_their_standard_error(exo4_cal):
    assert _criterion_failures(*exo4_cal, nonzero_only=True) == []


@needs_ur10e
def test_ur10e_base_parameters_with_nonzero_truth_within_2pct_or_their_standard_error(ur10e_cal):
    assert _criterion_failures(*ur10e_cal, nonzero_only=True) == []


#: the closed-loop check's bound on |error| / SE per base parameter: with honest standard errors a base parameter
#: exceeds 3.5 SE with probability 4.7e-4, so one of exo4's 24 does on ~1 % of seeds (measured over seeds 1-6:
#: at most 2.5); the Newey-West standard errors this replaced made the fit fail its consistency test instead
CLOSED_LOOP_MAX_Z = 3.5


def test_a_short_closed_loop_exo4_calibration_at_40db_calibrates_with_errors_within_their_standard_errors(exo4):
    """The llrr simulator's closed loop (computed torque on a +-20 % model, noise on q and dq at the default 40
    dB), 12 s: once refused as "not physically consistent" (the standard errors were rank-starved, the
    chi-square test of the projection 822 against 70.7)."""
    from llrr.simulation.chain_plant import ChainScenario, simulate_chain

    plan = ChainScenario.from_dict({"robot": "exo4", "duration_s": 12.0, "seed": 1, "interaction_nm": 0.0}).build(exo4)
    cal = ChainCalibrator(ChainModel.from_robot(exo4), plan.dt)
    res = cal.run(simulate_chain(plan), model_true=plan.plant)
    nb = cal.nominal.backend.n_base
    truth = _identified_truth(cal, plan.plant)
    z = (res.model.theta[cal.fitted] - truth[cal.fitted]) / res.standard_error
    assert np.max(np.abs(z[:nb])) < CLOSED_LOOP_MAX_Z, dict(zip(res.fitted[:nb], np.round(z[:nb], 2)))
    assert 0.5 < np.sqrt(np.mean(z ** 2)) < 1.6, z  # neither optimistic nor inflated standard errors
    assert res.consistency["chi2"] < res.consistency.get("chi2_limit", np.inf)


def _check_well_determined_and_calibrated(cal, true, res):
    truth, err, se = _base_errors(cal, true, res)
    sure = np.abs(truth) > 20 * se  # determined to 5 % or better (the others: 0 by symmetry or weakly excited)
    assert sure.sum() >= truth.size // 3
    np.testing.assert_array_less(np.abs(err[sure]), 0.02 * np.abs(truth[sure]))
    z = err / se
    assert np.max(np.abs(z)) < 3.5, z
    assert 0.5 < np.sqrt(np.mean(z ** 2)) < 1.6, z


def test_exo4_well_determined_base_parameters_within_2pct_and_errors_match_standard_errors(exo4_cal):
    _check_well_determined_and_calibrated(*exo4_cal)


@needs_ur10e
def test_ur10e_well_determined_base_parameters_within_2pct_and_errors_match_standard_errors(ur10e_cal):
    _check_well_determined_and_calibrated(*ur10e_cal)


@needs_ur10e
def test_ur10e_joint_terms_within_3_standard_errors(ur10e_cal):
    cal, true, res = ur10e_cal
    truth = _identified_truth(cal, true)
    nb = cal.nominal.backend.n_base
    idx = [res.index(x) for x in res.fitted[nb:]]
    z = (res.model.theta[idx] - truth[idx]) / res.standard_error[nb:]
    assert np.max(np.abs(z)) < 3.0, dict(zip(res.fitted[nb:], np.round(z, 2)))


@needs_ur10e
def test_rotor_inertia_of_a_first_joint_about_a_fixed_axis_folds_into_its_link_inertia(ur10e):
    nom = ChainModel.from_robot(ur10e)
    dep, F = structural_dependencies(nom, np.random.default_rng(0))
    names = [nom.theta_names[i] for i in dep]
    assert "armature[shoulder_pan_joint]" in names
    col = F[:, names.index("armature[shoulder_pan_joint]")]
    assert np.flatnonzero(col).tolist() == [nom.theta_names.index("Izz[shoulder_link]")]
    assert col[nom.theta_names.index("Izz[shoulder_link]")] == pytest.approx(1.0, abs=1e-9)
    cal = ChainCalibrator(nom, 1e-3)
    assert "armature[shoulder_pan_joint]" not in [nom.theta_names[i] for i in cal.fitted]
    assert cal.folded()["armature[shoulder_pan_joint]"] == "Izz[shoulder_link] (x 1)"


def test_noise_free_calibration_recovers_the_identifiable_truth(exo4):
    true = true_model(exo4, np.random.default_rng(4))
    rec = synthetic_log(exo4, true, seed=5, snr_db=None, duration=30.0)
    cal = ChainCalibrator(ChainModel.from_robot(exo4), 1e-3, torque_timing="sample")
    res = cal.run(rec, model_true=true)
    truth = _identified_truth(cal, true)
    idx = [res.index(x) for x in res.fitted]
    scale = np.maximum(np.abs(truth[idx]), 1e-3 * np.abs(truth).max())
    np.testing.assert_array_less(np.abs(res.model.theta[idx] - truth[idx]) / scale, 1e-3)


# ----------------------------------------------------------------------------
# the paper robot through the chain backend = the 3-joint calibration
# ----------------------------------------------------------------------------
def test_paper_robot_through_the_chain_backend_gives_the_3_joint_calibrations_chi():
    rb = paper_robot()
    p = rb.parameters
    jt = dict(coulomb=[8.0, 4.0, 1.0], offset=[2.0, -1.0, 0.5], armature=[0.5, 0.3, 0.05])
    true = ChainModel.from_robot(rb, viscous=p.viscous_friction, **jt)
    t, q, dq, ddq = fourier_trajectory(rb, np.random.default_rng(3), fill=0.2)
    # noise-free torque that satisfies both calibrators' zero-order-hold rows exactly
    Yp, Yb = true.backend.momentum_regressor(q, dq)
    P = Yp @ true.beta + true.armature * dq
    B = Yb @ true.beta + true.viscous * dq + true.coulomb * np.tanh(dq / true.coulomb_velocity) + true.offset
    tau = np.empty_like(q)
    tau[:-1] = (P[1:] - P[:-1]) / 1e-3 + 0.5 * (B[1:] + B[:-1])
    tau[-1] = tau[-2]
    rec = Recording(time=t, q=q, dq=dq, tau_a=tau)
    three = BatchCalibrator(RobotModel.from_parameters(p), 1e-3,
                            identify=("chi", "armature", "viscous", "coulomb", "offset"), prior=None,
                            stiction_velocity=None, consistency=False, max_relative_se=None,
                            noise_correction=False).run(rec)
    chain = ChainCalibrator(ChainModel.from_robot(rb, viscous=p.viscous_friction), 1e-3, consistency="off").run(rec)
    # chi = A beta: the paper's map from standard parameters (planar3) through the chain's base set
    K = chain.model.backend.base_map
    J = paper_base_map(p.lengths, p.gravity)
    A = J @ np.linalg.pinv(K)
    np.testing.assert_allclose(A @ K @ true.backend.links.reshape(-1), J @ true.backend.links.reshape(-1),
                               rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(A @ chain.model.beta, three.chi_hat, rtol=1e-6, atol=0)
    np.testing.assert_allclose(chain.model.viscous, three.model.viscous, rtol=1e-6)
    np.testing.assert_allclose(chain.model.coulomb, three.model.coulomb, rtol=1e-6)
    np.testing.assert_allclose(chain.model.offset, three.model.offset, rtol=1e-6)
    np.testing.assert_allclose(chain.model.armature[1:], three.model.armature[1:], rtol=1e-6)


# ----------------------------------------------------------------------------
# physical consistency
# ----------------------------------------------------------------------------
def test_realisability_names_the_link_no_mass_distribution_fits_and_the_projection_fixes_it(exo4):
    nom = ChainModel.from_robot(exo4)
    b = nom.backend
    assert realise(b, nom.beta).ok
    beta = nom.beta.copy()
    k = b.base_names.index("Iyy[foot_link]")
    beta[k] = -0.05  # an inertia of the foot about an axis through the ankle < 0: no mass distribution has it
    real = realise(b, beta)
    assert real.inconsistent == ("foot_link",)
    x, links, status = project_consistent(b, beta, np.eye(beta.size), (np.eye(beta.size), np.zeros(beta.size)))
    assert realise(b, x, tol=1e-5).ok
    np.testing.assert_allclose(b.base_map @ links.reshape(-1), x, atol=1e-6)
    assert x[k] >= -1e-6
    moved = np.abs(x - beta) > 1e-4
    assert moved[k]


@pytest.mark.slow
def test_a_fit_with_inconsistent_links_is_detected_and_projected(exo4):
    # 40 dB: the noise leaves the fitted shank and foot (thin links, near the PSD boundary) without a mass
    # distribution; the projection in the regression metric moves them by a chi-square of ~10 (limit 95)
    cal, true, res = _calibrate(exo4, seed=1, snr_db=40.0)
    c = res.consistency
    assert c["consistent_fit"] is False and c["projected"] is True
    assert set(c["inconsistent_links"]) <= {"thigh_link", "shank_link", "foot_link"} and c["inconsistent_links"]
    assert 0 < c["chi2"] < c["chi2_limit"]
    assert realise(res.model.backend, res.model.beta, tol=1e-5).ok
    with pytest.raises(CalibrationError, match=r"not physically consistent: link\(s\) .*(shank_link|foot_link)"):
        _calibrate(exo4, seed=1, snr_db=40.0, consistency="check")


# ----------------------------------------------------------------------------
# loud failures
# ----------------------------------------------------------------------------
def test_a_joint_held_still_is_refused_naming_the_parameters_it_leaves_unidentified(exo4):
    true = true_model(exo4, np.random.default_rng(1))
    rec = synthetic_log(exo4, true, seed=2, snr_db=SNR_DB, duration=30.0, still=(3,))  # the ankle never moves
    cal = ChainCalibrator(ChainModel.from_robot(exo4), 1e-3, torque_timing="sample")
    with pytest.raises(CalibrationError, match=r"does not excite .*armature\[ankle\].*viscous\[ankle\].*"
                                               r"coulomb\[ankle\]"):
        cal.run(rec)


def test_a_log_of_another_joint_count_is_refused_naming_the_robot(exo4):
    rec = Recording(time=np.arange(5000) * 1e-3, q=np.zeros((5000, 3)), dq=np.zeros((5000, 3)),
                    tau_a=np.zeros((5000, 3)))
    with pytest.raises(CalibrationError, match=r"recording.q: shape \(5000, 3\), but robot 'exo4' has 4 joints "
                                               r"\(hip_flexion, hip_abduction, knee, ankle\)"):
        ChainCalibrator(ChainModel.from_robot(exo4), 1e-3).run(rec)


# ----------------------------------------------------------------------------
# the file
# ----------------------------------------------------------------------------
def test_calibration_file_round_trip_and_refusals(exo4, exo4_cal, tmp_path):
    _, _, res = exo4_cal
    path = res.save(tmp_path / "cal.json")
    d = json.loads(path.read_text())
    assert d["format"] == "llrr-chain-calibration" and d["schema_version"] == 1 and d["robot"] == "exo4"
    assert d["joint_names"] == list(exo4.joint_names) and d["base_names"] == list(res.model.backend.base_names)
    back = ChainCalibrationResult.load(path, exo4)
    np.testing.assert_allclose(back.model.theta, res.model.theta, rtol=1e-12, atol=1e-15)
    assert back.fitted == res.fitted and back.folded == res.folded
    # another robot: refused naming both
    other = exo4.replace(name="exo4-right")
    with pytest.raises(CalibrationFileError, match=r"cal.json: made for robot 'exo4', not 'exo4-right'"):
        ChainCalibrationResult.load(path, other)
    # the 3-joint loader points to the n-joint one
    with pytest.raises(CalibrationFileError, match=r"an n-joint calibration \(robot 'exo4'\)"):
        CalibrationResult.load(path)
    # a hand edit
    d["model"]["viscous"][0] *= 2
    (tmp_path / "edited.json").write_text(json.dumps(d))
    with pytest.raises(CalibrationFileError, match="content_sha256 does not match"):
        ChainCalibrationResult.load(tmp_path / "edited.json", exo4)
    # an unknown field (closed schema)
    d = json.loads(path.read_text())
    d["extra"] = 1
    (tmp_path / "extra.json").write_text(json.dumps(d))
    with pytest.raises(CalibrationFileError, match="extra"):
        ChainCalibrationResult.load(tmp_path / "extra.json", exo4)


@needs_ur10e
def test_a_calibration_of_another_robot_is_refused_naming_both(exo4_cal, ur10e, tmp_path):
    path = exo4_cal[2].save(tmp_path / "cal.json")
    with pytest.raises(CalibrationFileError, match=r"made for robot 'exo4', not 'ur10e'"):
        ChainCalibrationResult.load(path, ur10e)


# ----------------------------------------------------------------------------
# n-joint logs
# ----------------------------------------------------------------------------
def _exo4_frame(exo4, n=3000):
    rng = np.random.default_rng(7)
    t, q, dq, _ = fourier_trajectory(exo4, rng, duration=(n - 1) * 1e-3)
    tau = rng.uniform(-0.5, 0.5, (t.size, 4)) * exo4.actuation.torque_limit
    return t, q, dq, tau


def test_four_joint_log_with_named_columns_and_currents_is_converted_once(exo4, tmp_path):
    robot = exo4.replace(sign=[1.0, -1.0, 1.0, 1.0], zero_offset=[0.0, 0.1, 0.0, -0.2])
    t, q, dq, tau = _exo4_frame(robot)
    cols = {"time": t}
    q_log, dq_log = robot.to_log_angles(q), robot.sign * dq
    cur = tau / (robot.sign * robot.actuation.drive_gain)
    for j, name in enumerate(robot.joint_names):
        cols[f"q_{name}"], cols[f"dq_{name}"], cols[f"current_{name}"] = q_log[:, j], dq_log[:, j], cur[:, j]
    pd.DataFrame(cols).to_csv(tmp_path / "log.csv", index=False, float_format="%.17g")
    rec = load_recording(tmp_path / "log.csv", robot)
    np.testing.assert_allclose(rec.q, q, atol=1e-12)
    np.testing.assert_allclose(rec.dq, dq, atol=1e-12)
    np.testing.assert_allclose(rec.tau_a, tau, rtol=1e-12, atol=1e-9)
    assert rec.metadata["robot"] == "exo4" and rec.metadata["command_unit_in_file"] == "A"
    # numbered columns and i1..i4 read the same
    num = {"time": t}
    for j in range(4):
        num[f"q{j + 1}"], num[f"dq{j + 1}"], num[f"i{j + 1}"] = q_log[:, j], dq_log[:, j], cur[:, j]
    pd.DataFrame(num).to_csv(tmp_path / "num.csv", index=False, float_format="%.17g")
    np.testing.assert_allclose(load_recording(tmp_path / "num.csv", robot).tau_a, rec.tau_a, rtol=1e-12)


def test_a_log_whose_joints_are_not_the_robots_is_refused_naming_both(exo4, ur10e, tmp_path):
    t, q, dq, tau = _exo4_frame(exo4, 200)
    cols = {"time": t, **{f"q{j + 1}": q[:, j] for j in range(4)}, **{f"tau_a{j + 1}": tau[:, j] for j in range(4)}}
    pd.DataFrame(cols).to_csv(tmp_path / "four.csv", index=False)
    with pytest.raises(RecordingError, match=r"four.csv: the log has 4 joint angle column\(s\) \(q1, q2, q3, q4\) but "
                                             r"robot 'ur10e' has 6 joints \(shoulder_pan_joint.*columns: time, q1"):
        load_recording(tmp_path / "four.csv", ur10e)
    named = {"time": t, "q_hip_flexion": q[:, 0], "q_elbow": q[:, 1]}
    pd.DataFrame(named).to_csv(tmp_path / "named.csv", index=False)
    with pytest.raises(RecordingError, match=r"named.csv: joint column\(s\) q_elbow name joints robot 'exo4' does not "
                                             r"have; its 4 joints are hip_flexion, hip_abduction, knee, ankle"):
        load_recording(tmp_path / "named.csv", exo4)


def test_per_joint_checks_apply_to_every_joint_of_an_n_joint_log(exo4, tmp_path):
    t, q, dq, tau = _exo4_frame(exo4, 400)
    cur = tau / exo4.actuation.drive_gain
    base = {"time": t, **{f"q{j + 1}": q[:, j] for j in range(4)}, **{f"dq{j + 1}": dq[:, j] for j in range(4)},
            **{f"i{j + 1}": cur[:, j] for j in range(4)}}

    def refused(edit, pattern):
        df = pd.DataFrame(base)
        edit(df)
        df.to_csv(tmp_path / "bad.csv", index=False)
        with pytest.raises(RecordingError, match=pattern):
            load_recording(tmp_path / "bad.csv", exo4)

    refused(lambda df: df.__setitem__("q4", np.where(np.arange(len(df)) == 9, 1.5, df["q4"])),
            r"column 'q4' = 1.5 rad at row 11 .* outside the ankle's mechanical range")
    refused(lambda df: df.__setitem__("i3", np.where(np.arange(len(df)) == 5, 30.0, df["i3"])),
            r"column 'i3' = 30 A at row 7 .*\(300 N m\) exceeds the knee actuator's limit 100 N m")
    refused(lambda df: df.__setitem__("dq4", np.where(np.arange(len(df)) == 50, 40.0, df["dq4"])),
            r"column 'dq4' = 40 rad/s at row 52 .* faster than any joint")
    refused(lambda df: df.__setitem__("i2", df["i2"] > 0), r"column 'i2' holds booleans")
    refused(lambda df: df.pop("i4"), r"missing column\(s\) 'i4'.*motor currents")


# ----------------------------------------------------------------------------
# the command line
# ----------------------------------------------------------------------------
def _exo4_log_csv(exo4, path, seed=1, duration=20.0):
    """A current-driven exo4 calibration log with named columns (the robot's convention), from a true model."""
    true = true_model(exo4, np.random.default_rng(seed))
    rng = np.random.default_rng(seed + 1)
    t, q, dq, ddq = fourier_trajectory(exo4, rng, duration=duration)
    tau = true.torque(q, dq, ddq)
    cols = {"time": t}
    cur = tau / (exo4.sign * exo4.actuation.drive_gain)
    for j, name in enumerate(exo4.joint_names):
        cols[f"q_{name}"], cols[f"dq_{name}"], cols[f"current_{name}"] = q[:, j], dq[:, j], cur[:, j]
    pd.DataFrame(cols).to_csv(path, index=False, float_format="%.17g")
    return true


@pytest.mark.slow
def test_cli_calibrates_any_robot_and_refuses_a_log_of_another_with_exit_2(exo4, tmp_path):
    from typer.testing import CliRunner

    from llrr.cli import app

    runner = CliRunner()
    log = tmp_path / "exo4_cal.csv"
    true = _exo4_log_csv(exo4, log)
    r = runner.invoke(app, ["calibrate", str(log), "--robot", "exo4", "--out", str(tmp_path / "cal.json")],
                      env={"COLUMNS": "200"})
    assert r.exit_code == 0, r.output
    assert "chain-batch" in r.output and "mcz[thigh_link]" in r.output
    res = ChainCalibrationResult.load(tmp_path / "cal.json", exo4)
    k = res.index("mcz[thigh_link]")
    assert res.model.theta[k] == pytest.approx(true.theta[k], rel=0.02)
    # the same log as the paper robot's: refused, naming the columns it lacks (exit 2)
    r = runner.invoke(app, ["calibrate", str(log)])
    assert r.exit_code == 2 and "missing column(s) 'q1'" in r.output
    # an unknown robot, and a log of other joints
    r = runner.invoke(app, ["calibrate", str(log), "--robot", "exo4", "--torque-timing", "later"])
    assert r.exit_code == 2 and "--torque-timing 'later': allowed 'hold', 'sample'" in r.output
    r = runner.invoke(app, ["calibrate", str(log), "--robot", "nosuchrobot"])
    assert r.exit_code == 2 and "unknown robot 'nosuchrobot'" in r.output
    pd.read_csv(log).rename(columns={"q_knee": "q_elbow"}).to_csv(tmp_path / "other.csv", index=False)
    r = runner.invoke(app, ["calibrate", str(tmp_path / "other.csv"), "--robot", "exo4"])
    assert r.exit_code == 2 and "other.csv: joint column(s) q_elbow name joints robot 'exo4' does not have" in r.output


def test_without_a_robot_a_log_of_numbered_columns_is_read_with_its_joint_count(exo4, tmp_path):
    t, q, dq, tau = _exo4_frame(exo4, 300)
    cols = {"time": t, **{f"q{j + 1}": q[:, j] for j in range(4)}, **{f"dq{j + 1}": dq[:, j] for j in range(4)},
            **{f"tau_a{j + 1}": tau[:, j] for j in range(4)}}
    pd.DataFrame(cols).to_csv(tmp_path / "four.csv", index=False, float_format="%.17g")
    rec = load_recording(tmp_path / "four.csv")
    assert rec.q.shape == rec.dq.shape == rec.tau_a.shape == (300, 4)
    np.testing.assert_allclose(rec.tau_a, tau, rtol=1e-15)
    # the per-joint checks with limits given: the fourth joint's
    with pytest.raises(RecordingError, match=r"column 'tau_a4' = .* exceeds the joint 4 actuator's limit 1 N m"):
        load_recording(tmp_path / "four.csv", saturation=[1e3, 1e3, 1e3, 1.0])


def test_an_angle_outside_the_range_names_the_files_value_and_the_models(exo4, tmp_path):
    robot = exo4.replace(sign=[1.0, -1.0, 1.0, 1.0], zero_offset=[0.0, 0.1, 0.0, 0.0])
    t, q, dq, tau = _exo4_frame(robot, 200)
    q_log = robot.to_log_angles(q)
    q_log[20, 1] = -1.0  # model angle 1.1 rad: beyond hip abduction's 0.52 rad (+5 deg)
    cols = {"time": t, **{f"q{j + 1}": q_log[:, j] for j in range(4)},
            **{f"i{j + 1}": tau[:, j] / (robot.sign[j] * robot.actuation.drive_gain[j]) for j in range(4)}}
    pd.DataFrame(cols).to_csv(tmp_path / "log.csv", index=False)
    with pytest.raises(RecordingError, match=r"column 'q2' = -1 rad \(model angle 1.1 rad\) at row 22 .* outside the "
                                             r"hip_abduction's mechanical range"):
        load_recording(tmp_path / "log.csv", robot)
