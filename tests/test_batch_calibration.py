"""Batch calibration (llrr.estimators.BatchCalibrator) and validated calibration files.

Measured with this file's settings (paper's plant, 30 s of eq. 28 at 1 kHz, 40 dB on q and dq):

* Table 2, +20 % (eq. 30) nominal: chi errors -0.19, 0.00, -0.06, 0.00, 0.00, -0.41, 0.01, 0.01, 0.01 %;
  viscous friction within 0.02 %; residual 0.074, 0.060, 0.022 N m (0.04-0.09 % of the torque RMS).
* Subjects 1.44-1.85 m, 45-85 kg, +-20 %: every chi but chi6 within 0.4 %.  chi6 (the foot's
  inertia about the ankle) has a standard error of 0.5-0.97 % at 40 dB, largest for short subjects
  at -20 %: eq. 28 hardly accelerates the ankle, and the velocity noise through the ankle's viscous
  friction (60 N m s/rad) competes with that inertia signal.  For 1.44 m subjects at -20 %, chi6 is
  off by 1.6-1.8 % (1.8 SE) at seed 0, and 0.7 % at seed 1.
* Standard errors: (estimate - truth) / SE over 12 seeds has an RMS of 0.9-1.2 per chi (Table 2).
* Residual limits: max(3 x noise-explained, 1 % of the torque RMS, 0.05 N m) = 2.2, 2.6, 0.49 N m on
  Table 2, 30-40x the clean residual.  15/7/2 N m Coulomb friction left out leaves 15.5 N m on the hip
  (stand-in and the plant with stiction alike); identified, it is recovered within 3 %.
* One calibration (30 s at 1 kHz): 0.13-0.2 s warm.
"""

import dataclasses
import json

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from llrr.estimators import (
    ROM_GRID, BatchCalibrator, CalibrationError, CalibrationFileError, CalibrationResult,
)
from llrr.estimators.batch_calibration import realizable, segment_map
from llrr.model import THETA_NAMES, RobotModel
from llrr.parameters import Parameters
from llrr.simulation import load_scenario, simulate

COULOMB = np.array([15.0, 7.0, 2.0])  # N m: the unmodelled friction of the stand-in recording
TABLE2_VISCOUS = np.array([100.0, 100.0, 60.0])


def nominal_of(rec) -> RobotModel:
    return RobotModel.from_parameters(Parameters.from_dict(rec.metadata["nominal_parameters"]))


def calibrate(rec, **kw):
    return BatchCalibrator(nominal_of(rec), rec.sample_period, **kw).run(rec)


def with_coulomb(rec, fc=COULOMB):
    """Stand-in for a plant with Coulomb friction: the actuator also overcomes fc sign(dq_true).

    The motion is unchanged, so this is exactly a plant with that friction whose controller compensated it.
    """
    return dataclasses.replace(rec, tau_a=rec.tau_a + fc * np.sign(rec.dq_true))


@pytest.fixture(scope="module")
def rec_table2():
    return simulate(load_scenario("calibration"))  # Table 2, nominal +20 % (eq. 30), 40 dB, 30 s


@pytest.fixture(scope="module")
def rec_table2_minus():
    return simulate(load_scenario("calibration").with_overrides(uncertainty=-0.2))


@pytest.fixture(scope="module")
def res_table2(rec_table2):
    return calibrate(rec_table2)


# ----------------------------------------------------------------------------- accuracy
@pytest.mark.parametrize("which", ["rec_table2", "rec_table2_minus"])
def test_table2_every_chi_within_1p5_percent_and_viscous_recovered(which, request):
    rec = request.getfixturevalue(which)
    cal = BatchCalibrator(nominal_of(rec), rec.sample_period)
    res = cal.run(rec)
    err = res.relative_error
    assert np.abs(err).max() < 0.015, f"chi errors {np.round(100 * err, 3)} %"
    # the nominal started 24-44 % off (+20 %: 28-44 %, -20 %: 24-36 %)
    assert np.abs(res.initial_relative_error).min() > 0.24
    # viscous friction identified (nominal = Table 2 = the plant's) within 1 %
    assert np.abs(res.model.viscous / TABLE2_VISCOUS - 1).max() < 0.01
    # the plant has no Coulomb friction, no armature: both small (N m, kg m^2)
    assert np.abs(res.model.coulomb).max() < 0.5 and np.abs(res.model.armature).max() < 0.1
    assert res.method == "batch" and res.min_mass_eigenvalue > 0
    assert realizable(res.chi_hat, Parameters.table2().lengths, 9.8)
    # residual at the sensor-noise level: well under 1 % of each joint's torque RMS
    assert np.all(res.residual_relative < 0.002)
    assert np.all(res.residual_rms < 0.1)


def test_a_calibrator_run_twice_gives_identical_results(rec_table2, res_table2):
    """No state carried between runs of one calibrator (its cvxpy problem is built once and reused).  Its speed is
    a benchmark, not a test: ``python benchmarks/batch_calibration.py``."""
    cal = BatchCalibrator(nominal_of(rec_table2))
    a, b = cal.run(rec_table2), cal.run(rec_table2)
    # equal to rounding: the reused cvxpy problem's interior-point solve differs from the first by ~1e-13
    for x in (b, res_table2):
        np.testing.assert_allclose(a.model.theta, x.model.theta, rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(a.standard_error, x.standard_error, rtol=1e-9, atol=1e-15)


#: (height m, mass kg) across the robot's range 1.44-1.85 m, up to 85 kg
SUBJECTS = [(1.44, 45.0), (1.50, 85.0), (1.60, 65.0), (1.65, 85.0), (1.70, 55.0), (1.75, 70.0), (1.80, 45.0),
            (1.85, 85.0)]


@pytest.mark.slow
def test_subjects_across_the_range_at_plus_and_minus_20_percent():
    within = {}
    for h, m in SUBJECTS:
        ok = True
        for u in (0.2, -0.2):
            rec = simulate(load_scenario("calibration").with_overrides(height=h, mass=m, uncertainty=u))
            res = calibrate(rec)
            err = np.abs(res.relative_error)
            se = res.relative_standard_error[:9]
            # all but the foot inertia within 1.5 % with a wide margin
            others = np.delete(err, 5)
            assert others.max() < 0.01, f"{h} m {m} kg u={u}: chi errors {np.round(100 * err, 3)} %"
            # chi6: within 1.5 % or, where its standard error is large (short subjects), within 2.5 SE
            assert se[5] < 0.01
            assert err[5] < max(0.015, 2.5 * se[5]), f"{h} m {m} kg u={u}: chi6 {100 * err[5]:.2f} % (SE {100 * se[5]:.2f} %)"
            assert np.abs(res.model.viscous / TABLE2_VISCOUS - 1).max() < 0.01
            ok &= bool(err.max() < 0.015)
        within[(h, m)] = ok
    # every one of the nine within 1.5 % at both +20 % and -20 % for at least six subjects
    assert sum(within.values()) >= 6, within


# ----------------------------------------------------------------------------- confidence
@pytest.mark.slow
def test_standard_errors_are_calibrated_over_noise_seeds():
    z = []
    for seed in range(4):
        rec = simulate(load_scenario("calibration").with_overrides(seed=seed))
        res = calibrate(rec)
        z.append((res.chi_hat - res.chi_true) / res.standard_error[:9])
    z = np.array(z)
    assert np.abs(z).max() < 3.5, np.round(z, 2)  # each error within ~3 SE
    assert 0.4 < np.sqrt(np.mean(z ** 2)) < 1.6, np.round(z, 2)  # neither over- nor under-confident


def test_result_reports_confidence_and_residuals(res_table2):
    r = res_table2
    assert r.theta_names[:9] == tuple(f"chi{i + 1}" for i in range(9))
    assert "armature_hip" not in r.theta_names  # its column is chi1's
    assert set(r.theta_names) >= {"viscous_hip", "coulomb_ankle", "armature_knee"}
    assert r.standard_error.shape == r.relative_standard_error.shape == (len(r.theta_names),)
    assert np.all(r.standard_error > 0) and np.all(r.relative_standard_error < 0.02)
    assert r.residual_rms.shape == r.residual_relative.shape == (3,)
    d = r.metadata["batch_diagnostics"]
    # the residual is 3-4 % of the limit it is checked against
    assert np.all(np.array(d["residual_limit"]) > 10 * r.residual_rms)
    assert np.all(np.array(d["rows_dropped_stiction"]) > 0)
    df = r.to_pandas()
    assert list(df.parameter[:9]) == [f"chi{i + 1}" for i in range(9)]
    assert {"initial", "estimated", "convergence_time_s", "true", "error_pct", "standard_error",
            "relative_standard_error"} <= set(df.columns)
    assert len(df) == len(r.theta_names)
    row = df[df.parameter == "viscous_knee"].iloc[0]
    assert row.initial == 100.0 and abs(row.estimated - 100.0) < 1.0 and row.standard_error > 0


def test_prior_keeps_unexcited_parameters_at_nominal(rec_table2):
    # 13.4-18.6 s: the knee turns one way only, so its Coulomb and offset columns coincide
    seg = rec_table2.slice(13400, 18600)
    assert np.all(seg.dq[:, 1] > 0) or np.all(seg.dq[:, 1] < 0)
    ident = ("chi", "viscous", "coulomb", "offset")
    nom = nominal_of(rec_table2)
    with pytest.raises(CalibrationError, match="not identifiable"):
        BatchCalibrator(nom, identify=ident, prior=None).run(seg)
    res = BatchCalibrator(nom, identify=ident, max_relative_se=None).run(seg)
    k = [res.theta_names.index(n) for n in ("coulomb_knee", "offset_knee")]
    # the data fix their sum (0: no friction); the prior keeps the split at nominal (0), and says so:
    assert abs(res.model.coulomb[1]) < 0.5 and abs(res.model.offset[1]) < 0.5
    np.testing.assert_allclose(res.relative_standard_error[k], 2 ** -0.5, rtol=0.01)  # SE = prior spread / sqrt 2
    assert np.abs(res.relative_error).max() < 0.015  # the rest is still well determined
    # the default relative-SE limit names the weak parameter
    with pytest.raises(CalibrationError, match=r"parameter (coulomb|offset)_knee = .* is poorly determined"):
        BatchCalibrator(nom, identify=ident).run(seg)
    # a very tight prior pins parameters at nominal (which then cannot explain the data: loosen that check)
    res = BatchCalibrator(nom, identify=("chi", "viscous"), prior={"chi": 1e-9}, consistency=False,
                          residual_relative=1.0, max_relative_se=None).run(rec_table2)
    np.testing.assert_allclose(res.chi_hat, nom.chi, rtol=1e-6)


# ----------------------------------------------------------------------------- loud failures
def test_unmodelled_coulomb_friction_fails_naming_a_joint(rec_table2):
    rec = with_coulomb(rec_table2)
    with pytest.raises(CalibrationError, match=r"joint (hip|knee|ankle): residual .* what sensor noise explains"):
        calibrate(rec, identify=("chi",))
    # viscous friction alone does not explain it either
    with pytest.raises(CalibrationError, match=r"joint (hip|knee|ankle): residual"):
        calibrate(rec, identify=("chi", "viscous"))


def test_identified_coulomb_friction_passes_and_is_recovered(rec_table2):
    res = calibrate(with_coulomb(rec_table2))  # default identify includes "coulomb"
    np.testing.assert_allclose(res.model.coulomb, COULOMB, rtol=0.05)
    assert np.abs(res.relative_error).max() < 0.015
    assert np.abs(res.model.viscous / TABLE2_VISCOUS - 1).max() < 0.01


def test_plant_with_coulomb_friction_and_stiction(rec_table2):
    """The compiled plant's Karnopp friction (F_c 15/7/2, breakaway 20/9/3 N m): real stick-slip."""
    sc = load_scenario("calibration").with_overrides(plant={"coulomb_nm": tuple(COULOMB),
                                                            "static_nm": (20.0, 9.0, 3.0)})
    rec = simulate(sc)
    with pytest.raises(CalibrationError, match=r"joint hip: residual .* N m is .*x what sensor noise explains"):
        calibrate(rec, identify=("chi", "armature"))  # `llrr calibrate --no-friction`
    res = calibrate(rec)
    assert np.abs(res.relative_error).max() < 0.015
    np.testing.assert_allclose(res.model.coulomb, COULOMB, rtol=0.05)  # measured +2.5 / +0.9 / -0.2 %
    assert np.abs(res.model.viscous / TABLE2_VISCOUS - 1).max() < 0.01
    # stick episodes are dropped per joint equation
    assert min(res.metadata["batch_diagnostics"]["rows_dropped_stiction"]) > 0


def test_clipped_torque_fails_on_saturation(rec_table2):
    tau = rec_table2.tau_a.copy()
    lim = 0.8 * np.abs(tau[:, 0]).max()
    tau[:, 0] = np.clip(tau[:, 0], -lim, lim)
    with pytest.raises(CalibrationError, match=r"joint hip: .* % of samples sit exactly at the recorded maximum"):
        calibrate(dataclasses.replace(rec_table2, tau_a=tau))


def test_start_up_saturation_is_skipped_not_refused(rec_table2):
    """The controller's start-up transient at the limit (first 30 ms here): the fit starts 1 s after it, on the
    same numbers as a log that starts there; the same samples later in the log are refused."""
    nom = nominal_of(rec_table2)
    tau = rec_table2.tau_a.copy()
    tau[:30, 2] = nom.saturation[2]
    cal = BatchCalibrator(nom).run(dataclasses.replace(rec_table2, tau_a=tau))
    ref = BatchCalibrator(nom).run(rec_table2.slice(int(np.searchsorted(rec_table2.time, rec_table2.time[29] + 1.0))))
    np.testing.assert_allclose(cal.chi_hat, ref.chi_hat, rtol=1e-12)
    late = rec_table2.tau_a.copy()
    late[5000:5030, 2] = nom.saturation[2]
    with pytest.raises(CalibrationError, match=r"joint ankle: .* at the actuator limit"):
        BatchCalibrator(nom).run(dataclasses.replace(rec_table2, tau_a=late))


def test_torque_at_the_actuator_limit_fails(rec_table2):
    nom = nominal_of(rec_table2)
    lim = 0.9 * np.abs(rec_table2.tau_a[rec_table2.time > 2.0, 2]).max()  # reached after the start-up
    nom = nom.replace(saturation=[nom.saturation[0], nom.saturation[1], lim])
    tau = rec_table2.tau_a.copy()
    tau[:, 2] = np.clip(tau[:, 2], -lim, lim)
    with pytest.raises(CalibrationError, match=r"joint ankle: .* % of samples at the actuator limit .* N m \(first at t ="):
        BatchCalibrator(nom).run(dataclasses.replace(rec_table2, tau_a=tau))


def test_wrong_link_lengths_are_not_physically_consistent(rec_table2):
    l1, l2, _ = Parameters.table2().lengths
    with pytest.raises(CalibrationError, match="not physically consistent"):
        calibrate(rec_table2, lengths=(1.05 * l1, l2))
    # the equalities the lengths imply: chi5 = g/l1 chi4, chi8 = l1/l2 chi7, chi9 = g/l2 chi7
    res = calibrate(rec_table2, lengths=(l1, l2))
    c = res.chi_hat
    np.testing.assert_allclose([c[4] / c[3], c[7] / c[6], c[8] / c[6]], [9.8 / l1, l1 / l2, 9.8 / l2], rtol=1e-9)


def test_a_short_log_is_refused(rec_table2):
    with pytest.raises(CalibrationError):
        calibrate(rec_table2.slice(0, 3000))
    with pytest.raises(CalibrationError, match="too short"):
        calibrate(rec_table2.slice(0, 1000))


def test_poorly_determined_parameter_names_itself(rec_table2):
    # 5 s: the foot inertia is known only to ~0.4 % (relative SE): a 0.3 % limit refuses it by name
    with pytest.raises(CalibrationError, match=r"parameter chi6 = .* is poorly determined: standard error"):
        calibrate(rec_table2.slice(0, 5000), identify=("chi", "viscous"), max_relative_se=0.003)


def test_constructor_validates():
    nom = RobotModel.from_parameters(Parameters.table2())
    with pytest.raises(ValueError, match="identify"):
        BatchCalibrator(nom, identify=("chi", "friction"))
    with pytest.raises(ValueError, match="filter_hz"):
        BatchCalibrator(nom, filter_hz=600.0)
    with pytest.raises(ValueError, match="prior"):
        BatchCalibrator(nom, prior={"chi11": 1.0})
    with pytest.raises(TypeError, match="RobotModel"):
        BatchCalibrator(Parameters.table2())
    assert "armature_hip" not in [THETA_NAMES[i] for i in BatchCalibrator(nom).fitted]


def test_segment_map_reproduces_base_parameters():
    from llrr.dynamics import base_parameters

    p = Parameters.table2()
    m, b, i = p.masses, p.com, p.inertia
    pi = np.ravel([[m[k], m[k] * b[k], i[k] + m[k] * b[k] ** 2] for k in range(3)])
    np.testing.assert_allclose(segment_map(p.lengths, p.gravity) @ pi, base_parameters(p), rtol=1e-12)
    assert np.linalg.matrix_rank(segment_map(p.lengths, p.gravity)) == 6


# ----------------------------------------------------------------------------- files
def test_batch_result_json_roundtrip(tmp_path, res_table2):
    path = res_table2.save(tmp_path / "cal.json")
    back = CalibrationResult.load(path)
    assert back.method == "batch" and back.model == res_table2.model
    assert back.model_initial == res_table2.model_initial
    np.testing.assert_array_equal(back.chi_hat, res_table2.chi_hat)
    np.testing.assert_array_equal(back.standard_error, res_table2.standard_error)
    np.testing.assert_array_equal(back.residual_rms, res_table2.residual_rms)
    assert back.theta_names == res_table2.theta_names
    assert back.min_mass_eigenvalue == res_table2.min_mass_eigenvalue
    assert back.robot_model() == res_table2.model
    assert back.to_pandas().equals(res_table2.to_pandas())


def online_result(chi=None) -> CalibrationResult:
    p = Parameters.table2()
    from llrr.dynamics import base_parameters

    chi = base_parameters(p) if chi is None else np.asarray(chi, float)
    return CalibrationResult(chi * 1.1, chi, None, np.zeros(0), np.zeros((0, 9)), np.full(9, np.nan), 12.0, 0.02,
                             {"sample_period_s": 1e-3, "alpha": 1.0}, {"nominal_parameters": p.to_dict(),
                                                                       "subject": {"height_m": 1.75, "mass_kg": 75.0}})


def test_online_result_keeps_working_and_gives_a_model():
    r = online_result()
    assert r.method == "online" and r.model is None and r.standard_error is None
    m = r.robot_model()
    np.testing.assert_array_equal(m.chi, r.chi_hat)
    np.testing.assert_array_equal(m.viscous, TABLE2_VISCOUS)
    np.testing.assert_array_equal(r.robot_model(nominal_viscous=[1.0, 2.0, 3.0]).viscous, [1.0, 2.0, 3.0])
    back = CalibrationResult.from_dict(json.loads(json.dumps(r.to_dict())))
    np.testing.assert_array_equal(back.chi_hat, r.chi_hat)
    assert list(r.to_pandas().columns) == ["parameter", "initial", "estimated", "convergence_time_s"]


def test_hand_edited_negative_inertia_is_refused_naming_it(res_table2):
    d = json.loads(json.dumps(res_table2.to_dict()))
    d["chi_hat"][5] = d["model"]["chi"][5] = -0.1
    with pytest.raises(CalibrationFileError, match="chi6"):
        CalibrationResult.from_dict(d)
    # the same for an online calibration file (no model: chi_hat with the nominal friction)
    d = online_result().to_dict()
    d["chi_hat"][5] = -0.1
    with pytest.raises(CalibrationFileError, match="chi6"):
        CalibrationResult.from_dict(d)
    # editing only one of chi_hat / model.chi is caught too
    d = json.loads(json.dumps(res_table2.to_dict()))
    d["model"]["chi"][0] *= 1.01
    with pytest.raises(CalibrationFileError, match="disagree"):
        CalibrationResult.from_dict(d)


def test_mass_matrix_not_positive_definite_on_the_range_of_motion_is_refused():
    from llrr.dynamics import base_parameters

    chi = base_parameters(Parameters.table2())
    chi[6] *= 3.0  # chi7 (l2 h3) three times too large: M(q) loses definiteness at some knee/ankle angles
    with pytest.raises(CalibrationFileError, match="not positive definite on the range of motion"):
        CalibrationResult.from_dict(online_result(chi).to_dict())


@pytest.mark.parametrize("edit, match", [
    (lambda d: d.update(settings="oops"), r"settings"),
    (lambda d: d["metadata"]["subject"].update(height_m="1.75"), r"metadata\.subject\.height_m"),
    (lambda d: d.update(llrr_version="99.0.0"), r"newer than this llrr"),
    (lambda d: d.update(llrr_version=3), r"llrr_version"),
    (lambda d: d.update(chi_hat=d["chi_hat"][:8]), r"chi_hat"),
    (lambda d: d["chi_hat"].__setitem__(2, float("nan")), r"chi_hat\.2"),
    (lambda d: d["model"].update(viscous=[100.0, -1.0, 60.0]), r"viscous"),
    (lambda d: d["model"].update(viscous="100"), r"model"),
    (lambda d: d.update(standard_error=[0.1]), r"standard_error"),
    (lambda d: d.update(theta_names=["chi1", "bogus"]), r"theta_names"),
    (lambda d: d.update(method="magic"), r"method"),
    (lambda d: d["metadata"]["nominal_parameters"].update(masses=[1.0, 2.0]), r"nominal_parameters"),
    (lambda d: d.update(extra_field=1), r"extra_field"),
    (lambda d: d.pop("format"), r"not an llrr calibration file"),
])
def test_malformed_files_are_refused_naming_the_field(res_table2, edit, match):
    d = json.loads(json.dumps(res_table2.to_dict()))
    edit(d)
    with pytest.raises(CalibrationFileError, match=match):
        CalibrationResult.from_dict(d)


def test_file_from_an_older_llrr_is_refused_with_the_way_out():
    """Issue 18's hostile review: a file that claims an older llrr and carries no content hash used to be read on
    its physics alone, so a hand edit plus ``llrr_version = 0.0.9`` passed.  Every file must carry its hash now;
    an older file is refused with the way out (calibrate again), and a file as llrr writes it still loads."""
    d = online_result().to_dict()
    assert CalibrationResult.from_dict(d).method == "online"
    d["llrr_version"] = "0.0.1"
    for k in ("method", "model", "model_initial", "model_true", "theta_names", "standard_error",
              "relative_standard_error", "residual_rms", "residual_relative", "min_mass_eigenvalue",
              "content_sha256"):
        d.pop(k)  # the fields older files do not have
    with pytest.raises(CalibrationFileError, match=r"content_sha256 is missing.*calibrate again"):
        CalibrationResult.from_dict(d)


# a random corruption: replace one leaf (or delete one key) anywhere in a valid file
_junk = st.one_of(
    st.none(), st.booleans(), st.integers(-10**6, 10**6), st.text(max_size=5),
    st.floats(allow_nan=True, allow_infinity=True), st.floats(-1e3, 1e3),
    st.lists(st.floats(-20, 20), max_size=10), st.dictionaries(st.text(max_size=3), st.integers(), max_size=2),
)


def _paths(obj, prefix=()):
    if isinstance(obj, dict):
        for k, v in obj.items():
            yield prefix + (k,)
            yield from _paths(v, prefix + (k,))
    elif isinstance(obj, list):
        for i, v in enumerate(obj[:12]):
            yield prefix + (i,)
            yield from _paths(v, prefix + (i,))


@pytest.fixture(scope="module")
def valid_files(res_table2):
    return [json.loads(json.dumps(res_table2.to_dict())), json.loads(json.dumps(online_result().to_dict()))]


@pytest.mark.slow
@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.data())
def test_random_corruption_is_refused_cleanly_or_physical(valid_files, data):
    d = json.loads(json.dumps(data.draw(st.sampled_from(valid_files))))
    for _ in range(data.draw(st.integers(1, 3))):
        paths = list(_paths(d))
        path = data.draw(st.sampled_from(paths))
        parent = d
        for k in path[:-1]:
            parent = parent[k]
        if isinstance(parent, dict) and data.draw(st.booleans()):
            parent.pop(path[-1])
        elif isinstance(parent[path[-1]], (int, float)) and not isinstance(parent[path[-1]], bool) \
                and data.draw(st.booleans()):
            parent[path[-1]] = parent[path[-1]] * data.draw(st.sampled_from([-1.0, 0.0, 0.5, 3.0, 1e6]))
        else:
            parent[path[-1]] = data.draw(_junk)
    try:
        res = CalibrationResult.from_dict(d)
    except CalibrationFileError:
        return
    model = res.robot_model() if (res.model is not None or res.metadata.get("nominal_parameters")) \
        else RobotModel(chi=res.chi_hat, viscous=np.zeros(3))
    assert np.linalg.eigvalsh(model.mass_matrix(ROM_GRID))[:, 0].min() > 0
    assert np.all(model.viscous >= 0) and np.all(model.coulomb >= 0) and np.all(model.armature >= 0)
