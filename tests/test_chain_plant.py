"""The n-joint plant (llrr.simulation.chain_plant): recordings of n joints, dynamics against Pinocchio's ABA,
compiled against MuJoCo open and closed loop, the excitation, the controller's model, noise, saturation and
``llrr simulate --robot``."""

import json

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

from llrr.chain_model import ChainModel
from llrr.cli import app
from llrr.robot import Actuation, load_robot, paper_robot
from llrr.simulation import Recording, Scenario, ScenarioError, load_scenario, measured_snr_db, simulate
from llrr.simulation.chain_plant import (
    ABA_WS, ChainScenario, aba_batch, CompiledChainPlant, MujocoChainPlant, PaperScenarioPlant, Plant, simulate_chain,
    z_dyn,
)
from llrr.simulation.recording import MEASURED_COLUMNS, TRUTH_COLUMNS, measured_columns, truth_columns

from robot_helpers import UR10E, needs_ur10e

ROBOTS = ["paper", "exo4", pytest.param(str(UR10E), marks=needs_ur10e, id="ur10e")]
#: joint terms of the plants compared below (armature, Coulomb within RK4's reach at 1 ms)
TERMS = {"paper": dict(armature=[0.3, 0.2, 0.05], coulomb_nm=[5.0, 3.0, 1.0]),
         "exo4": dict(armature=[0.05, 0.05, 0.03, 0.01], coulomb_nm=[2.0, 2.0, 1.0, 0.3])}


def _random_recording(n, N=50, seed=0):
    rng = np.random.default_rng(seed)
    a = lambda: rng.standard_normal((N, n))  # noqa: E731
    return Recording(time=np.arange(N) * 1e-3, q=a(), dq=a(), tau_a=a(), q_true=a(), dq_true=a(), tau_int=a())


# ---------------------------------------------------------------------------- recordings
def test_recording_of_n_joints_has_numbered_columns(tmp_path):
    rec = _random_recording(6)
    assert list(rec.to_pandas().columns) == measured_columns(6) + truth_columns(6)
    assert measured_columns(6)[-1] == "tau_a6" and truth_columns(6)[-1] == "tau_int6"
    rec.save(tmp_path / "r.csv")
    back = pd.read_csv(tmp_path / "r.csv")
    np.testing.assert_array_equal(back[[f"q{i}" for i in range(1, 7)]].to_numpy(), rec.q)
    np.testing.assert_array_equal(back[[f"tau_int{i}" for i in range(1, 7)]].to_numpy(), rec.tau_int)
    with pytest.raises(ValueError, match=r"Recording.dq: expected shape \(N, 6\)"):
        Recording(time=rec.time, q=rec.q, dq=rec.dq[:, :3], tau_a=rec.tau_a).to_pandas()


def test_three_joint_file_is_the_documented_layout_byte_for_byte(tmp_path):
    """The 3-joint writer is the one it always was: the fixed columns, the same float format."""
    rec = _random_recording(3)
    rec.save(tmp_path / "r.csv")
    cols = {"time": rec.time}
    for name, arr in (("q", rec.q), ("dq", rec.dq), ("tau_a", rec.tau_a)):
        cols.update({f"{name}{i + 1}": arr[:, i] for i in range(3)})
    for fmt, arr in (("q{}_true", rec.q_true), ("dq{}_true", rec.dq_true), ("tau_int{}", rec.tau_int)):
        cols.update({fmt.format(i + 1): arr[:, i] for i in range(3)})
    expected = pd.DataFrame(cols)[MEASURED_COLUMNS + TRUTH_COLUMNS].to_csv(index=False, float_format="%.17g")
    assert (tmp_path / "r.csv").read_text() == expected


# ---------------------------------------------------------------------------- dynamics: Pinocchio's ABA
@pytest.mark.parametrize("name", ROBOTS)
def test_plant_dynamics_equal_pinocchio_aba(name):
    """The compiled forward dynamics, the plant's articulated-body kernel and the model's CRBA + RNEA +
    Cholesky (with armature, viscous, tanh Coulomb and offset), equal Pinocchio's articulated-body algorithm
    on the same URDF at random states (independent code)."""
    pin = pytest.importorskip("pinocchio")
    rb = load_robot(name)
    n = rb.n
    rng = np.random.default_rng(3)
    terms = dict(armature=rng.uniform(0.0, 0.1, n), viscous=rng.uniform(0.0, 2.0, n),
                 coulomb=rng.uniform(0.0, 3.0, n), offset=rng.uniform(-1.0, 1.0, n))
    plant = ChainModel.from_robot(rb, **terms)
    pm = pin.buildModelFromXML(rb.to_urdf())
    pm.gravity.linear = rb.gravity
    pm.armature = terms["armature"]
    data = pm.createData()
    zd, aw, sc = z_dyn(plant), np.zeros((n, ABA_WS)), np.zeros((2, n))
    for _ in range(30):
        q, dq = rng.uniform(-np.pi, np.pi, n), rng.uniform(-3.0, 3.0, n)
        tau = rng.uniform(-50.0, 50.0, n)
        theirs = pin.aba(pm, data, q, dq, tau - plant.friction(dq))
        tol = 1e-8 * (1.0 + np.abs(theirs).max())
        np.testing.assert_allclose(plant.forward(q, dq, tau), theirs, rtol=1e-9, atol=tol)  # CRBA + Cholesky
        out = np.empty((1, n))
        assert aba_batch(zd, q[None], dq[None], tau[None], out, aw, sc) == 0  # the plant's own ABA (z frames)
        np.testing.assert_allclose(out[0], theirs, rtol=1e-9, atol=tol)


@pytest.mark.parametrize("name", ROBOTS)
def test_controller_rnea_in_joint_axis_frames_equals_pinocchio_rnea(name):
    """The closed loop's controller runs the RNEA in joint-axis ("z") frames (chain_kernels.z_frames: each link
    turned so that its joint axis is z); its torques equal Pinocchio's RNEA on the same URDF, and the frames'
    construction keeps every rotation orthonormal with the axis on z."""
    pin = pytest.importorskip("pinocchio")
    from llrr.backends import chain_kernels as CK

    rb = load_robot(name)
    n = rb.n
    model = ChainModel.from_robot(rb)
    parent, zm, g, _, zw = z_dyn(model)
    for i in range(n):
        R0 = zm[i, CK.Z_R:CK.Z_R + 9].reshape(3, 3)
        np.testing.assert_allclose(R0 @ R0.T, np.eye(3), atol=1e-14)
    pm = pin.buildModelFromXML(rb.to_urdf())
    pm.gravity.linear = rb.gravity
    data = pm.createData()
    rng = np.random.default_rng(5)
    q, dq, ddq = rng.uniform(-np.pi, np.pi, (30, n)), rng.uniform(-3.0, 3.0, (30, n)), rng.uniform(-9.0, 9.0, (30, n))
    out = np.empty((30, n))
    CK.rnea_z_batch(parent, zm, g, q, dq, ddq, zw, np.zeros((2, n)), out)
    theirs = np.array([pin.rnea(pm, data, q[k], dq[k], ddq[k]) for k in range(30)])
    np.testing.assert_allclose(out, theirs, rtol=1e-9, atol=1e-9 * (1.0 + np.abs(theirs).max()))


OBLIQUE_URDF = """<?xml version="1.0"?>
<robot name="oblique"><link name="base"/>
""" + "".join(
    f'<joint name="j{i}" type="revolute"><parent link="{parent}"/><child link="l{i}"/>'
    f'<origin xyz="{xyz}" rpy="{rpy}"/><axis xyz="{axis}"/><limit lower="-3" upper="3" effort="80" velocity="5"/></joint>'
    f'<link name="l{i}"><inertial><origin xyz="{com}" rpy="0.3 -0.2 0.1"/><mass value="{mass}"/>'
    f'<inertia ixx="{ixx}" iyy="{iyy}" izz="{izz}" ixy="0.001" ixz="-0.002" iyz="0.0015"/></inertial></link>'
    for i, (parent, xyz, rpy, axis, com, mass, ixx, iyy, izz) in enumerate([
        ("base", "0 0 0.1", "0.2 0 0", "0.6 0 0.8", "0.01 0.02 0.15", 3.0, 0.05, 0.04, 0.02),
        ("l0", "0.05 0 0.3", "0 0.4 -0.3", "-0.48 0.6 0.64", "0.1 0 0.02", 2.0, 0.02, 0.03, 0.025),
        ("l1", "0.3 0.02 0", "-0.5 0 0.2", "0 0 -1", "0.12 0.01 0", 1.5, 0.01, 0.015, 0.012),
        ("l0", "0 0.1 0.3", "0 0 1.1", "0 1 0", "0 0.05 0.03", 1.0, 0.008, 0.006, 0.007),
    ])) + "</robot>"


def test_z_frame_kernels_on_oblique_axes_and_a_branched_tree_equal_pinocchio(tmp_path):
    """The z frames turn each link so that its joint axis is z: checked where that rotation is not a signed
    permutation (oblique axes, a -z axis, rotated joint origins and inertias) and on a tree (two children of one
    link), the plant's ABA and the controller's RNEA against Pinocchio's."""
    pin = pytest.importorskip("pinocchio")
    from llrr.backends import chain_kernels as CK

    path = tmp_path / "oblique.urdf"
    path.write_text(OBLIQUE_URDF)
    rb = load_robot(path)
    n = rb.n
    assert n == 4
    rng = np.random.default_rng(11)
    terms = dict(armature=rng.uniform(0.0, 0.1, n), viscous=rng.uniform(0.0, 2.0, n),
                 coulomb=rng.uniform(0.0, 3.0, n), offset=rng.uniform(-1.0, 1.0, n))
    plant = ChainModel.from_robot(rb, **terms)
    pm = pin.buildModelFromXML(rb.to_urdf())
    pm.gravity.linear = rb.gravity
    pm.armature = terms["armature"]
    data = pm.createData()
    zd = z_dyn(plant)
    assert list(zd[0]) == [-1, 0, 1, 0]
    q, dq = rng.uniform(-np.pi, np.pi, (30, n)), rng.uniform(-3.0, 3.0, (30, n))
    tau, ddq = rng.uniform(-50.0, 50.0, (30, n)), rng.uniform(-9.0, 9.0, (30, n))
    out = np.empty((30, n))
    assert aba_batch(zd, q, dq, tau, out, np.zeros((n, ABA_WS)), np.zeros((2, n))) == 0
    theirs = np.array([pin.aba(pm, data, q[k], dq[k], tau[k] - plant.friction(dq[k])) for k in range(30)])
    np.testing.assert_allclose(out, theirs, rtol=1e-9, atol=1e-9 * (1.0 + np.abs(theirs).max()))
    CK.rnea_z_batch(zd[0], zd[1], zd[2], q, dq, ddq, zd[4], np.zeros((2, n)), out)
    pm.armature = np.zeros(n)
    theirs = np.array([pin.rnea(pm, data, q[k], dq[k], ddq[k]) for k in range(30)])
    np.testing.assert_allclose(out, theirs, rtol=1e-9, atol=1e-9 * (1.0 + np.abs(theirs).max()))


# ---------------------------------------------------------------------------- compiled vs MuJoCo
@pytest.fixture(scope="module", params=["paper", "exo4"])
def both_engines(request):
    pytest.importorskip("mujoco")
    sc = ChainScenario(robot=request.param, duration_s=5.0, seed=4, substeps=2, actuator_lag_s=0.005,
                       **TERMS[request.param])
    plan = sc.build()
    return plan, CompiledChainPlant().simulate(plan), MujocoChainPlant().simulate(plan)


@pytest.mark.slow
def test_compiled_and_mujoco_closed_loops_agree(both_engines):
    """Same ODE (rigid body + armature + damping + the tanh Coulomb law), same RK4, same compiled controller and
    noise: the two closed loops differ only by the floating-point order of two dynamics codes (measured
    2e-16 rad in q, 4e-13 N m in tau_a over 5 s); 1e-9 rad / 1e-6 N m leaves room for other platforms and
    compilers, far below any modelling difference."""
    plan, a, b = both_engines
    np.testing.assert_allclose(b.q_true, a.q_true, rtol=0, atol=1e-9)
    np.testing.assert_allclose(b.dq_true, a.dq_true, rtol=0, atol=1e-7)
    np.testing.assert_allclose(b.tau_a, a.tau_a, rtol=0, atol=1e-6)
    np.testing.assert_allclose(b.ddq_true, a.ddq_true, rtol=0, atol=1e-5)
    assert a.metadata["engine"] == "compiled" and b.metadata["engine"] == "mujoco"


def test_mujoco_open_loop_retraces_the_compiled_run(both_engines):
    """Driven open loop by the compiled run's total torque (tau_a + tau_int, held over each sample), MuJoCo's
    RK4 retraces the compiled trajectory (an open-loop ODE check without the controller's feedback, which
    would hide a drift); the same tolerance and reason as the closed loop."""
    from llrr.simulation.chain_plant import mujoco_replay

    plan, a, _ = both_engines
    q, dq = mujoco_replay(plan, a.q_true[0], a.dq_true[0], a.tau_a_true + a.tau_int)
    np.testing.assert_allclose(q, a.q_true, rtol=0, atol=1e-9)
    np.testing.assert_allclose(dq, a.dq_true, rtol=0, atol=1e-7)


# ---------------------------------------------------------------------------- the session
@pytest.fixture(scope="module")
def exo4_run():
    plan = ChainScenario(robot="exo4", duration_s=12.0, seed=1, noisy_channels=["q", "dq", "tau_a"]).build()
    return plan, CompiledChainPlant().simulate(plan)


def test_same_seed_same_numbers_other_seed_other_numbers(exo4_run):
    plan, rec = exo4_run
    again = CompiledChainPlant().simulate(plan)  # the same plan twice
    rebuilt = CompiledChainPlant().simulate(ChainScenario(robot="exo4", duration_s=12.0, seed=1,
                                                          noisy_channels=["q", "dq", "tau_a"]))
    for r in (again, rebuilt):
        for f in ("q", "dq", "tau_a", "q_true", "tau_int", "q_d"):
            np.testing.assert_array_equal(getattr(r, f), getattr(rec, f))
    other = simulate_chain(ChainScenario(robot="exo4", duration_s=12.0, seed=2))
    assert not np.allclose(other.q_d, rec.q_d) and not np.allclose(other.tau_int, rec.tau_int)


@pytest.mark.parametrize("name", ["paper", "exo4", pytest.param(str(UR10E), marks=needs_ur10e, id="ur10e")])
def test_excitation_stays_inside_the_ranges_with_margin_and_below_the_velocity_limit(name):
    rb = load_robot(name)
    sc = ChainScenario(robot=name, duration_s=10.0, seed=5, range_margin=0.1, max_velocity_rad_s=0.8)
    traj = sc.build(rb).trajectory
    q, dq, _ = traj.evaluate(np.linspace(0.0, 10.0, 20001))  # one period (0.1 Hz)
    lo = np.where(np.isfinite(rb.lower), rb.lower, -np.pi)
    hi = np.where(np.isfinite(rb.upper), rb.upper, np.pi)
    w = hi - lo
    assert np.all(q >= lo + 0.1 * w - 1e-9) and np.all(q <= hi - 0.1 * w + 1e-9)
    assert np.all(np.abs(dq) <= 0.8 + 1e-9)
    # each joint reaches one of its bounds (scaled to the binding one, not arbitrarily small)
    reach = np.maximum(np.maximum(q.max(0) - (lo + hi) / 2, (lo + hi) / 2 - q.min(0)) / (0.4 * w),
                       np.abs(dq).max(0) / 0.8)
    np.testing.assert_allclose(reach, 1.0, atol=1e-3)


def test_controller_model_has_each_link_within_the_uncertainty(exo4_run):
    plan, _ = exo4_run
    f = plan.link_factors
    assert f.shape == (plan.n, 2) and np.all(np.abs(f - 1.0) <= 0.2) and np.abs(f - 1.0).max() > 0.05
    lp, lc = plan.plant.backend.links, plan.controller.backend.links
    np.testing.assert_allclose(lc[:, 0], lp[:, 0] * f[:, 0], rtol=1e-12)  # masses
    np.testing.assert_allclose(lc[:, 1:4] / lc[:, :1], lp[:, 1:4] / lp[:, :1], rtol=1e-12, atol=1e-15)  # CoMs
    assert np.all(plan.controller.backend.physical_consistency().consistent)
    assert not np.allclose(plan.controller.beta, plan.plant.beta)


def test_sensor_noise_has_the_requested_snr(exo4_run):
    _, rec = exo4_run
    for clean, noisy in ((rec.q_true, rec.q), (rec.dq_true, rec.dq), (rec.tau_a_true, rec.tau_a)):
        np.testing.assert_allclose(measured_snr_db(clean, noisy), 40.0, atol=0.3)


@pytest.mark.slow
def test_metadata_names_the_robot_and_its_joints(exo4_run, tmp_path):
    _, rec = exo4_run
    rec.save(tmp_path / "exo4.csv")
    meta = json.loads((tmp_path / "exo4.csv.json").read_text())
    assert meta["robot"] == "exo4"
    assert meta["joint_names"] == ["hip_flexion", "hip_abduction", "knee", "ankle"]
    assert meta["subject"] == {"height_m": 1.75, "mass_kg": 75.0} and meta["coulomb_law"] == "tanh"
    assert list(pd.read_csv(tmp_path / "exo4.csv").columns) == measured_columns(4) + truth_columns(4)


def test_actuators_saturate_at_the_robot_torque_limits():
    rb = load_robot("exo4")
    low = np.array([20.0, 8.0, 10.0, 2.0])
    weak = rb.replace(actuation=Actuation("torque", low, np.ones(4)))
    rec = simulate_chain(ChainScenario(robot="exo4", duration_s=4.0, snr_db=None), robot=weak)
    tau = rec.tau_a_true
    assert np.all(np.abs(tau) <= low)
    assert np.all(np.isclose(np.abs(tau), low, rtol=0, atol=1e-12).any(axis=0))  # every joint hits its limit


def test_actuator_lag_is_the_first_order_filter_of_the_command():
    """tau_applied[k] = f tau_applied[k-1] + (1 - f) tau_a[k], f = exp(-Ts / T), from the first command."""
    lag = np.array([0.002, 0.005, 0.01, 0.0])
    rec = simulate_chain(ChainScenario(robot="exo4", duration_s=2.0, snr_db=None, actuator_lag_s=lag.tolist()))
    f = np.where(lag > 0, np.exp(-1e-3 / np.where(lag > 0, lag, 1.0)), 0.0)
    u, app = rec.tau_a, rec.tau_a_true
    np.testing.assert_array_equal(app[0], u[0])
    np.testing.assert_allclose(app[1:], f * app[:-1] + (1 - f) * u[1:], rtol=0, atol=1e-12)
    np.testing.assert_array_equal(app[:, 3], u[:, 3])  # no lag on the ankle
    assert np.abs(app[:, :3] - u[:, :3]).max() > 1e-3


def test_a_coulomb_law_too_stiff_for_rk4_is_refused_with_the_field_named():
    with pytest.raises(ScenarioError, match="coulomb_velocity_rad_s"):
        ChainScenario(robot="exo4", coulomb_nm=1.0, coulomb_velocity_rad_s=1e-3).build()
    with pytest.raises(ScenarioError, match=r"coulomb_nm = \[1.0, 2.0\]: expected one number >= 0 or 4"):
        ChainScenario(robot="exo4", coulomb_nm=[1.0, 2.0]).build()


def test_three_joint_simulator_behind_the_plant_protocol_keeps_its_numbers():
    sc = load_scenario("squat").with_overrides(duration=1.0)
    for p in (PaperScenarioPlant(), CompiledChainPlant(), MujocoChainPlant()):
        assert isinstance(p, Plant)
    a, b = PaperScenarioPlant().simulate(sc), simulate(sc)
    np.testing.assert_array_equal(a.q, b.q)
    np.testing.assert_array_equal(a.tau_a, b.tau_a)


def test_paper_robot_chain_plant_runs_on_the_papers_chain():
    rec = simulate_chain(ChainScenario(robot="paper", duration_s=2.0, snr_db=None))
    assert rec.q.shape == (2000, 3) and rec.metadata["joint_names"] == list(paper_robot().joint_names)
    assert not rec.metadata["tracking_lost"]


# ---------------------------------------------------------------------------- llrr simulate --robot
runner = CliRunner()


def test_cli_simulate_robot_writes_n_joint_columns(tmp_path):
    out = tmp_path / "exo4.csv"
    r = runner.invoke(app, ["simulate", "--robot", "exo4", "--duration", "1", "--seed", "2", "--snr", "30",
                            "--height", "1.6", "--mass", "60", "--out", str(out)])
    assert r.exit_code == 0, r.output
    df = pd.read_csv(out)
    assert list(df.columns) == measured_columns(4) + truth_columns(4) and len(df) == 1000
    meta = json.loads(out.with_name("exo4.csv.json").read_text())
    assert meta["scenario"]["snr_db"] == 30.0 and meta["seed"] == 2 and meta["subject"]["height_m"] == 1.6


def test_cli_simulate_robot_subject_outside_the_range_with_allow_out_of_range(tmp_path):
    out = tmp_path / "small.csv"
    r = runner.invoke(app, ["simulate", "--robot", "exo4", "--height", "1.2", "--mass", "40", "--allow-out-of-range",
                            "--duration", "0.5", "--snr", "none", "--out", str(out)])
    assert r.exit_code == 0, r.output
    meta = json.loads(out.with_name("small.csv.json").read_text())
    assert meta["subject"] == {"height_m": 1.2, "mass_kg": 40.0} and meta["noise_sigma"]["q"] == [0.0] * 4


def test_cli_simulate_robot_on_mujoco(tmp_path):
    pytest.importorskip("mujoco")
    out = tmp_path / "p.parquet"
    r = runner.invoke(app, ["simulate", "--robot", "paper", "--engine", "mujoco", "--duration", "0.5", "--out",
                            str(out)])
    assert r.exit_code == 0, r.output
    assert json.loads(out.with_name("p.parquet.json").read_text())["engine"] == "mujoco"


@pytest.mark.parametrize("args, message", [
    (["--robot", "nosuch"], "unknown robot 'nosuch'"),
    (["--robot", "exo4", "--height", "3.0", "--mass", "70"], "height_m = 3.0"),
    (["--robot", "exo4", "--height", "1.2", "--mass", "70"], "is built for 1.5-1.95 m"),
    (["--robot", "exo4", "--duration", "-1"], "duration_s = -1.0"),
    (["--robot", "exo4", "--exercise", "squat"], "--exercise squat/leg-press and --config are the paper's scenarios"),
    pytest.param(["--robot", str(UR10E), "--height", "1.7", "--mass", "70"], "carries no subject",
                 marks=needs_ur10e),
])
def test_cli_simulate_robot_bad_input_exits_2_naming_the_field(tmp_path, args, message):
    out = tmp_path / "x.csv"
    r = runner.invoke(app, ["simulate", *args, "--out", str(out)])
    assert r.exit_code == 2, r.output
    assert message in " ".join(r.output.split())
    assert not out.exists()


def test_cli_bad_robot_file_is_a_robot_error(tmp_path):
    bad = tmp_path / "bad.urdf"
    bad.write_text("<robot name='x'><link name='a'/>")
    r = runner.invoke(app, ["simulate", "--robot", str(bad), "--out", str(tmp_path / "x.csv")])
    assert r.exit_code == 2 and "error:" in r.output and "Traceback" not in r.output
