import numpy as np
import pytest
from scipy.integrate import cumulative_simpson, solve_ivp

import llrr
import symbolic_model
from llrr.simulation import (
    Scenario, ScenarioError, TorqueProfile, TrajectoryError, load_scenario, measured_snr_db, simulate, squat,
)
from llrr.simulation.trajectories import RangeOfMotion, eq28


@pytest.fixture(scope="module")
def squat_run():
    # 2 repetitions are enough for the checks and keep the test short
    sc = load_scenario("squat").model_copy(update={"duration_s": 24.0})
    return simulate(sc)


@pytest.fixture(scope="module")
def press_run():
    return simulate(load_scenario("leg_press"))


@pytest.mark.parametrize("fixture", ["squat_run", "press_run"])
def test_tracking_within_a_few_degrees_and_within_saturation(fixture, request):
    r = request.getfixturevalue(fixture)
    err = np.degrees(np.abs(r.q_true - r.q_d))
    assert err.max() < 5.0
    sat = np.array(r.metadata["true_parameters"]["saturation"])
    assert np.all(np.abs(r.tau_a_true) <= sat + 1e-9)


@pytest.mark.parametrize("fixture", ["squat_run", "press_run"])
def test_measured_snr_matches_request(fixture, request):
    r = request.getfixturevalue(fixture)
    np.testing.assert_allclose(measured_snr_db(r.q_true, r.q), 40.0, atol=0.5)
    # velocity channels of the joints that are commanded to move (hip, knee); the
    # ankle is held still, its velocity "signal" is closed-loop jitter that the
    # noise itself excites, so its SNR is referenced to the noise-free pass (errata E12)
    np.testing.assert_allclose(measured_snr_db(r.dq_true, r.dq)[:2], 40.0, atol=0.5)


def test_torque_sensor_noise_channel():
    sc = load_scenario("leg_press").model_copy(update={"sensors": load_scenario("leg_press").sensors.model_copy(update={"noisy_channels": ["tau_a"], "snr_db": 30.0})})
    r = simulate(sc)
    np.testing.assert_array_equal(r.q, r.q_true)
    np.testing.assert_allclose(measured_snr_db(r.tau_a_true, r.tau_a), 30.0, atol=0.5)


def _paper_plant(r):
    """The true parameters of a recording whose plant is the paper's: M ddq + C + G + F_v dq (no Coulomb, armature, lag)."""
    plant = r.metadata["scenario"]["plant"]
    assert plant["engine"] == "compiled"
    assert plant["coulomb_nm"] == [0.0, 0.0, 0.0] and plant["armature"] == [0.0, 0.0, 0.0]
    assert plant["actuator_lag_s"] == [0.0, 0.0, 0.0]
    return llrr.Parameters.from_dict(r.metadata["true_parameters"])


def test_plant_obeys_the_independent_model(press_run):
    """The recorded true states satisfy tau_a + tau_int - F_v dq = M ddq + C + G with M, C, G from the
    independent symbolic Euler-Lagrange derivation (tests/symbolic_model.py), not from llrr.dynamics."""
    r = press_run
    p = _paper_plant(r)
    fv = np.asarray(p.viscous_friction)
    dt = r.sample_period
    tau = r.tau_a_true + r.tau_int  # both held over [t_k, t_k + Ts)
    # 1) every sample: finite differences; tau is held over each step, so the midpoint rule is O(dt^2)
    ddq_fd = (r.dq_true[1:] - r.dq_true[:-1]) / dt  # mean acceleration over each step
    qm = 0.5 * (r.q_true[1:] + r.q_true[:-1])
    dqm = 0.5 * (r.dq_true[1:] + r.dq_true[:-1])
    M, C, G = symbolic_model.evaluate(p, qm, dqm)
    resid = np.abs(tau[:-1] - fv * dqm - (np.einsum("nij,nj->ni", M, ddq_fd) + C + G))
    # 0.005-0.014 N m, against actuator torques of ~30-300 N m (a 1 % BSIP error gives 0.4-3.9 N m)
    assert resid.max() < 0.05
    # 2) 100 random samples: one sample of the recorded held torque through the symbolic forward dynamics,
    # integrated with scipy from the recorded state, lands on the next recorded state (RK4 local error only)
    ks = np.random.default_rng(0).choice(r.n_samples - 1, 100, replace=False)
    err = np.empty((ks.size, 6))
    for i, k in enumerate(ks):
        def f(t, x, tk=tau[k]):
            return np.concatenate([x[3:], symbolic_model.forward_dynamics(p, x[:3], x[3:], tk, fv)])

        sol = solve_ivp(f, (0.0, dt), np.concatenate([r.q_true[k], r.dq_true[k]]), method="DOP853",
                        rtol=1e-12, atol=1e-14)
        assert sol.success
        err[i] = np.abs(sol.y[:, -1] - np.concatenate([r.q_true[k + 1], r.dq_true[k + 1]]))
    # observed 5e-10 rad and 1e-7 rad/s; a 1 % model error moves dq by ~1e-3 rad/s in one sample
    assert err[:, :3].max() < 1e-8
    assert err[:, 3:].max() < 1e-6


def test_integration_error_is_negligible():
    base = load_scenario("leg_press").with_overrides(snr_db=None)
    coarse = simulate(base)
    fine = simulate(base.model_copy(update={"plant": base.plant.model_copy(update={"substeps": 20})}))
    # RK4 at Ts = 1 ms: sub-micro-radian error, and 1e-3 N m in torque against
    # estimation errors of ~1 N m (Tables 3, 4)
    assert np.abs(coarse.q_true - fine.q_true).max() < 1e-6
    assert np.abs(coarse.tau_a - fine.tau_a).max() < 1e-3


def _unforced(viscous, substeps=4, duration=3.0):
    return Scenario.from_dict({
        "name": "pendulum", "trajectory": {"kind": "sum_of_sines", "offset_deg": [10, -20, 80], "amplitude_deg": [[0], [0], [0]], "frequency": [[0], [0], [0]]},
        "duration_s": duration, "controller": {"kind": "none"}, "sensors": {"snr_db": None},
        "plant": {"viscous_friction": viscous, "substeps": substeps}, "rom": {"enforce": False},
    })


def test_frictionless_unforced_run_conserves_energy():
    r = simulate(_unforced([0, 0, 0]))
    chi = llrr.base_parameters(llrr.Parameters.table2())
    E = llrr.kinetic_energy(chi, r.q_true, r.dq_true) + llrr.potential_energy(chi, r.q_true)
    np.testing.assert_array_equal(r.tau_a_true, 0.0)  # unactuated
    assert np.ptp(r.q_true[:, 0]) > 0.5  # it falls and swings
    assert np.abs(E - E[0]).max() < 1e-6 * np.abs(E).max()


@pytest.mark.parametrize("viscous", [[3.0, 2.0, 0.5], [100.0, 100.0, 60.0]], ids=["light", "table2"])
def test_unforced_run_loses_energy_at_the_viscous_friction_power(viscous):
    """E(0) - E(t) = int_0^t dq^T F_v dq: the simulated plant dissipates exactly what its friction takes
    (a friction of the wrong sign would feed the same energy in)."""
    sc = _unforced(viscous)
    r = simulate(sc)
    p = sc.true_parameters()
    np.testing.assert_array_equal(p.viscous_friction, viscous)
    np.testing.assert_array_equal(r.tau_a_true, 0.0)
    np.testing.assert_array_equal(r.tau_int, 0.0)
    chi = llrr.base_parameters(p)
    E = llrr.kinetic_energy(chi, r.q_true, r.dq_true) + llrr.potential_energy(chi, r.q_true)
    power = np.einsum("ni,i,ni->n", r.dq_true, np.asarray(viscous), r.dq_true)
    dissipated = cumulative_simpson(power, x=r.time, initial=0.0)
    drop = E[0] - E
    assert drop[-1] > 100.0  # J: it really moved and lost most of its energy
    # observed 3e-8 J (light) and 2.5e-6 J (Table 2) against drops of 119 J and 261 J
    assert np.abs(drop - dissipated).max() < 1e-7 * drop[-1]


def test_same_seed_same_recording_other_seed_other_noise():
    sc = load_scenario("leg_press")
    a, b = simulate(sc), simulate(sc)
    c = simulate(sc.with_overrides(seed=7))
    np.testing.assert_array_equal(a.q, b.q)
    np.testing.assert_array_equal(a.tau_a, b.tau_a)
    assert not np.array_equal(a.q, c.q)


def test_squat_trajectory_shape():
    tr = squat()
    assert tr.duration == 240.0
    t = np.linspace(0, 240, 24001)
    q, dq, ddq = tr.evaluate(t)
    np.testing.assert_allclose(np.degrees(q[0]), [-90, 0, 90], atol=1e-12)
    np.testing.assert_allclose(dq[0], 0, atol=1e-12)
    np.testing.assert_allclose(ddq[0], 0, atol=1e-12)  # starts at rest, no acceleration jump
    np.testing.assert_allclose(np.degrees(q.max(axis=0)[0]), 0, atol=1e-6)
    np.testing.assert_allclose(np.degrees(q.min(axis=0)[1]), -90, atol=1e-6)
    # 20 repetitions: 20 maxima of the hip angle
    peaks = np.sum((q[1:-1, 0] > q[:-2, 0]) & (q[1:-1, 0] >= q[2:, 0]))
    assert peaks == 20


def test_trajectory_derivatives_are_consistent():
    tr = eq28()
    t = np.linspace(0, 30, 30001)
    q, dq, ddq = tr.evaluate(t)
    np.testing.assert_allclose(np.gradient(q, t, axis=0)[1:-1], dq[1:-1], atol=1e-5)
    np.testing.assert_allclose(np.gradient(dq, t, axis=0)[1:-1], ddq[1:-1], atol=1e-4)


def test_trajectory_outside_rom_is_rejected():
    sc = load_scenario("squat").model_copy(update={"duration_s": 12.0})
    bad = sc.model_copy(update={"trajectory": sc.trajectory.model_copy(update={"knee_deg": 150.0})})
    with pytest.raises(TrajectoryError, match=r"knee flexion reaches 150.0 deg at t = 6.000 s \(first outside at t = 5.1\d\d s\): it leaves the range of motion \[0.0, 135.0\] deg"):
        simulate(bad)
    # configurable: a wider knee limit accepts it
    wide = bad.model_copy(update={"rom": bad.rom.model_copy(update={"knee_flexion_deg": (0.0, 155.0)})})
    simulate(wide.with_overrides(snr_db=None))


def test_eq28_in_hz_leaves_normal_rom():
    t = np.arange(0, 30, 0.001)
    q, _, _ = eq28("hz").evaluate(t)
    # errata E11: hip flexion 32-150 deg, knee flexion 0-180 deg, ankle -60-50 deg (seated, B_r = 90 deg)
    with pytest.raises(TrajectoryError, match=r"hip flexion reaches 149.8 deg at t = 5.411 s \(first outside at t = 0.663 s\): "
                                              r"it leaves the range of motion \[-20.0, 120.0\] deg"):
        RangeOfMotion.normal().check(q, np.radians(90), t)
    # with the hip's limit widened, the knee is the next joint outside, then the ankle
    with pytest.raises(TrajectoryError, match=r"knee flexion reaches 180.0 deg .*\[0.0, 135.0\] deg"):
        RangeOfMotion.from_degrees((-20, 150), (0, 135), (-50, 20)).check(q, np.radians(90), t)
    with pytest.raises(TrajectoryError, match=r"ankle dorsiflexion reaches (-60|50)\.\d deg .*\[-50.0, 20.0\] deg"):
        RangeOfMotion.from_degrees((-20, 150), (0, 180), (-50, 20)).check(q, np.radians(90), t)
    RangeOfMotion.from_degrees((-20, 150), (0, 180), (-61, 51)).check(q, np.radians(90), t)


def test_interaction_profiles():
    p = TorqueProfile.from_segments([
        {"joint": "hip", "kind": "constant", "t_start": 5, "value": 9.8},
        {"joint": "knee", "kind": "ramp", "t_start": 0, "t_end": 10, "value": 0, "value_end": 10},
        {"joint": "ankle", "kind": "sinusoid", "t_start": 1, "t_end": 3, "value": 2, "frequency_hz": 0.25},
    ])
    tau = p.evaluate([0.0, 4.999, 5.0, 2.0, 12.0])
    np.testing.assert_allclose(tau[:, 0], [0, 0, 9.8, 0, 9.8])
    np.testing.assert_allclose(tau[:, 1], [0, 4.999, 5.0, 2.0, 0])
    np.testing.assert_allclose(tau[3, 2], 2 * np.sin(2 * np.pi * 0.25 * 1.0))


@pytest.mark.parametrize("patch,match", [
    ({"sensors": {"snr_db": 500}}, r"sensors.snr_db = 500: Input should be less than or equal to 200"),
    ({"trajectory": {"kind": "squat", "repetitions": 30}}, r"trajectory.repetitions = 30: Input should be less than or equal to 25"),
    ({"sample_period_s": -1}, r"sample_period_s = -1: Input should be greater than"),
    ({"colour": "red"}, r"colour = 'red': Extra inputs are not permitted"),
    ({"interaction": [{"joint": "elbow"}]}, r"interaction.0.joint = 'elbow'"),
    ({"rom": {"knee_flexion_deg": [90, 10]}}, r"rom.knee_flexion_deg .*lower limit 90.0 must be below upper limit 10.0"),
])
def test_scenario_validation_errors_name_field_value_and_range(patch, match):
    base = load_scenario("squat").model_dump(mode="json")
    for k, v in patch.items():
        if isinstance(v, dict) and isinstance(base.get(k), dict):
            base[k] = {**base[k], **v}
        else:
            base[k] = v
    with pytest.raises(ScenarioError, match=match):
        Scenario.from_dict(base)


def _everything_off_default():
    """A scenario with most fields away from their defaults (inf, nested lists, optional fields set)."""
    return Scenario.from_dict({
        "name": "roundtrip", "exercise": "custom", "sample_period_s": 0.002, "duration_s": 2.0, "backrest_deg": 60.0,
        "seed": 11, "uncertainty": -0.1,
        "subject": {"model": "anthropometric", "height_m": 1.62, "mass_kg": 58.0},
        "trajectory": {"kind": "sum_of_sines", "offset_deg": [10, -30, 90], "amplitude_deg": [[5, 2], [10, 0], [3, 1]],
                       "frequency": [[0.1, 0.2], [0.15, 0.0], [0.2, 0.05]], "phase_deg": [[0, 30], [45, 0], [0, 90]],
                       "max_frequency_hz": 0.3},
        "rom": {"enforce": False, "knee_flexion_deg": [0, 140]},
        "interaction": [
            {"joint": "hip", "t_start": 0.5, "value": 9.8},
            {"joint": "knee", "kind": "ramp", "t_start": 0.2, "t_end": 1.5, "value": 1.0, "value_end": 5.0},
            {"joint": "ankle", "kind": "sinusoid", "t_start": 1.0, "value": 2.0, "frequency_hz": 0.5, "phase_deg": 10.0},
        ],
        "controller": {"kp": 120.0, "td": 0.12, "ti": 2.0},
        "sensors": {"snr_db": 35.0, "noisy_channels": ["q", "dq", "tau_a"], "encoder_counts_per_rev": 4096,
                    "velocity": "differentiated"},
        "plant": {"substeps": 2, "viscous_friction": [90, 80, 50], "coulomb_nm": [2, 1, 0.5], "static_nm": [3, 1.5, 0.5],
                  "stick_velocity": 1e-3, "armature": [0.1, 0.05, 0.01], "actuator_lag_s": [0.002, 0.002, 0.001]},
    })


def _assert_same_recording(a, b):
    for name in ("time", "q", "dq", "tau_a", "q_true", "dq_true", "tau_int", "tau_a_true", "q_d", "ddq_true"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)
    assert a.metadata == b.metadata


@pytest.mark.parametrize("name", ["calibration", "squat", "leg_press", "everything_off_default"])
def test_toml_roundtrip(name, tmp_path):
    """Scenario -> TOML file (the project's writer, tomli-w) -> Scenario.from_toml: the same scenario, the same run."""
    from llrr.experiments.design_report import scenario_toml

    sc = _everything_off_default() if name == "everything_off_default" else load_scenario(name)
    path = tmp_path / f"{name}.toml"
    path.write_text(scenario_toml(sc.model_dump(mode="json")))
    back = Scenario.from_toml(path)
    assert back.model_dump() == sc.model_dump()
    assert back == sc
    if name != "everything_off_default":
        sc, back = sc.with_overrides(duration=2.0), back.with_overrides(duration=2.0)
    _assert_same_recording(simulate(sc), simulate(back))


def test_toml_roundtrip_keeps_a_noise_free_scenario(tmp_path):
    from llrr.experiments.design_report import scenario_toml

    sc = load_scenario("leg_press").with_overrides(snr_db=None)
    path = tmp_path / "clean.toml"
    path.write_text(scenario_toml(sc.model_dump(mode="json")))
    assert Scenario.from_toml(path).sensors.snr_db is None


def test_toml_bad_file_is_refused_naming_the_field(tmp_path):
    p = tmp_path / "s.toml"
    p.write_text('name = "x"\n[trajectory]\nkind = "squat"\nrepetitions = 0\n')
    with pytest.raises(ScenarioError, match=r"s.toml: invalid configuration\n  trajectory.repetitions = 0: Input should be greater than or equal to 1"):
        Scenario.from_toml(p)
    p.write_text("not toml [")
    with pytest.raises(ScenarioError, match=r"s.toml: not valid TOML \(Expected '=' after a key .*at line 1, column 5\)"):
        Scenario.from_toml(p)


def test_recording_save_columns(tmp_path, press_run):
    import pandas as pd

    for suffix in (".csv", ".parquet"):
        path = press_run.save(tmp_path / f"r{suffix}")
        df = pd.read_csv(path) if suffix == ".csv" else pd.read_parquet(path)
        assert list(df.columns[:10]) == ["time", "q1", "q2", "q3", "dq1", "dq2", "dq3", "tau_a1", "tau_a2", "tau_a3"]
        assert {"q1_true", "dq3_true", "tau_int1", "tau_int3"} <= set(df.columns)
        np.testing.assert_array_equal(df["q2"].to_numpy(), press_run.q[:, 1])
        assert (tmp_path / f"r{suffix}.json").exists()


def test_encoder_quantisation_and_differentiated_velocity():
    base = load_scenario("leg_press").with_overrides(snr_db=None)
    sens = base.sensors.model_copy(update={"encoder_counts_per_rev": 4096, "velocity": "differentiated"})
    r = simulate(base.model_copy(update={"sensors": sens}))
    step = 2 * np.pi / 4096
    # measured angles sit on the encoder grid, within half a count of the truth
    np.testing.assert_allclose(np.round(r.q / step) * step, r.q, atol=1e-12)
    assert np.abs(r.q - r.q_true).max() <= step / 2 + 1e-12
    # velocity is the backward difference of the measured angle
    np.testing.assert_allclose(r.dq[1:], np.diff(r.q, axis=0) / r.sample_period, atol=1e-9)
    # and the loop still tracks
    assert np.degrees(np.abs(r.q_true - r.q_d)).max() < 5.0
