"""Robot descriptions: the paper's robot, URDF + TOML robots (shipped and a user's), and refusals that name
the link or joint.  Dynamics are checked against Pinocchio (a URDF written back from llrr's description)
and against sums done by hand."""


import numpy as np
import pytest
from typer.testing import CliRunner

from llrr import Parameters, dynamics
from llrr.backends import ChainBackend, backend_for
from llrr.cli import app
from llrr.robot import (DEFAULT_ROBOT, RobotError, STD_NAMES, chain_from_parameters, link_inertia_at_com,
                        load_robot, paper_robot, paper_urdf, robot_from_urdf, shipped_robots)

from robot_helpers import UR10E, needs_ur10e

pin = pytest.importorskip("pinocchio", reason="URDF robots are read with Pinocchio (pip install 'llrr[robots]')")

runner = CliRunner()
EXO4_ROBOT_MASS = 1.6 + 3.2 + 1.1 + 2.4 + 0.8 + 1.0  # exo4.urdf's links [kg]
EXO4_FRACTIONS = (0.1447, 0.0457, 0.0133)  # exo4.toml's segment mass fractions


def rel(a, b) -> float:
    return float(np.max(np.abs(np.asarray(a) - b)) / max(float(np.max(np.abs(b))), 1e-300))


# ----------------------------------------------------------------------------
# the paper's robot
# ----------------------------------------------------------------------------
def test_the_paper_robot_is_the_default_and_carries_table2():
    r = load_robot()
    assert r.name == DEFAULT_ROBOT == "paper" and shipped_robots()[0] == "paper"
    assert r.joint_names == ("hip", "knee", "ankle") and r.n == 3
    p = Parameters.table2()
    np.testing.assert_array_equal(r.actuation.torque_limit, p.saturation)
    np.testing.assert_array_equal(r.viscous_friction, p.viscous_friction)
    np.testing.assert_array_equal(r.gravity, (0.0, 0.0, -9.8))
    assert r.sample_period == 1e-3 and r.actuation.kind == "torque"
    np.testing.assert_array_equal(r.body().inertia, chain_from_parameters(p).inertia)
    assert r.parameters_for() == p


def test_the_paper_robot_with_a_subject_is_from_subject():
    r = paper_robot()
    p = Parameters.from_subject(1.6, 60.0)
    body = r.body(1.6, 60.0)
    np.testing.assert_allclose(body.inertia[:, 0], p.masses, rtol=0, atol=1e-12)
    np.testing.assert_allclose(body.translation[1:, 0], p.lengths[:2], rtol=0, atol=0)
    with pytest.raises(Exception, match="1.44-1.85 m"):
        r.body(2.1, 60.0)
    assert r.body(2.1, 60.0, allow_out_of_range=True).inertia[0, 0] > 0
    # the robot alone: Table 2's robot link masses (Parameters.ROBOT_LINK_MASSES)
    np.testing.assert_allclose(r.chain.inertia[:, 0], (19.0, 9.0, 11.0), rtol=0, atol=1e-12)


def test_paper_urdf_reads_back_as_the_paper_chain(tmp_path):
    """paper_urdf is written from Parameters directly; read back by Pinocchio through robot_from_urdf it gives
    chain_from_parameters' arrays (to round-off) and the robot's joint names and limits."""
    p = Parameters.from_subject(1.7, 70.0)
    f = tmp_path / "paper.urdf"
    f.write_text(paper_urdf(p))
    robot = robot_from_urdf(f)
    assert robot.joint_names == ("hip", "knee", "ankle") and robot.chain.link_names == ("thigh", "shank", "foot")
    ref = chain_from_parameters(p)
    for name in ("translation", "axis", "inertia", "rotation"):
        np.testing.assert_allclose(getattr(robot.chain, name), getattr(ref, name), rtol=0, atol=1e-14)
    np.testing.assert_array_equal(robot.actuation.torque_limit, p.saturation)


# ----------------------------------------------------------------------------
# exo4, the shipped four-joint leg
# ----------------------------------------------------------------------------
def test_exo4_loads_with_its_joints_drives_and_fixed_links_merged():
    r = load_robot("exo4")
    assert r.joint_names == ("hip_flexion", "hip_abduction", "knee", "ankle") and r.n == 4
    assert r.chain.link_names == ("hip_bracket", "thigh_link", "shank_link", "foot_link")
    assert r.actuation.kind == "current"
    np.testing.assert_array_equal(r.actuation.torque_limit, (120.0, 80.0, 100.0, 60.0))
    assert r.chain.total_mass() == pytest.approx(EXO4_ROBOT_MASS, abs=1e-12)
    # the knee drive (fixed to the thigh strut) merged into thigh_link, by hand: masses and first moments add,
    # inertias about the joint origin by the parallel-axis theorem
    strut, drive = (3.2, np.array([0, 0.07, -0.19]), np.diag([0.04904, 0.04904, 0.004])), \
        (1.1, np.array([0, 0.08, -0.40]), np.diag([0.001274, 0.001375, 0.001274]))
    io = sum(ic + m * (c @ c * np.eye(3) - np.outer(c, c)) for m, c, ic in (strut, drive))
    thigh = r.chain.inertia[1]
    assert thigh[0] == pytest.approx(4.3, abs=1e-12)
    np.testing.assert_allclose(thigh[1:4], 3.2 * strut[1] + 1.1 * drive[1], rtol=0, atol=1e-12)
    np.testing.assert_allclose(thigh[[4, 6, 9, 5, 7, 8]], io[[0, 1, 2, 0, 0, 1], [0, 1, 2, 1, 2, 2]], rtol=0,
                               atol=1e-12)


def test_exo4_subject_scales_with_height_and_mass():
    r = load_robot("exo4")
    for height, mass in ((1.75, 75.0), (1.55, 52.0), (1.92, 105.0)):
        body = r.body(height, mass)
        assert body.total_mass() == pytest.approx(EXO4_ROBOT_MASS + sum(EXO4_FRACTIONS) * mass, abs=1e-10)
        # telescopic links: the knee at the thigh's length, the ankle at the shank's
        np.testing.assert_allclose(body.translation[2], (0, 0, -0.2405 * height), rtol=0, atol=1e-15)
        np.testing.assert_allclose(body.translation[3], (0, 0, -0.2485 * height), rtol=0, atol=1e-15)
        # the shank link's centre of mass: the exo's and the segment's, weighted by mass
        m_seg = 0.0457 * mass
        com = (2.4 * np.array([0, 0.06, -0.20]) + 0.8 * np.array([0, 0.07, -0.40])
               + m_seg * np.array([0, 0, -0.4437 * 0.2485 * height])) / (3.2 + m_seg)
        m, c, ic = link_inertia_at_com(body.inertia[2])
        assert m == pytest.approx(3.2 + m_seg, abs=1e-12)
        np.testing.assert_allclose(c, com, rtol=0, atol=1e-12)
    # the reference subject has the URDF's own link lengths
    np.testing.assert_allclose(r.body().translation, r.chain.translation, rtol=0, atol=1e-15)
    with pytest.raises(RobotError, match="built for 1.5-1.95 m"):
        r.body(1.3, 40.0)
    with pytest.raises(RobotError, match="both"):
        r.body(1.7, None)


def test_exo4_body_through_its_urdf_and_pinocchio_is_the_chain_backend(rng):
    """Robot.to_urdf (the body with its subject) parsed by Pinocchio: Pinocchio's RNEA, CRBA and gravity
    equal the chain backend's on the same body."""
    r = load_robot("exo4")
    b = backend_for(r, 1.68, 66.0)
    model = pin.buildModelFromXML(r.to_urdf(1.68, 66.0))
    model.gravity = pin.Motion(np.r_[r.gravity, 0, 0, 0])
    data = model.createData()
    assert tuple(model.names[1:]) == r.joint_names
    for _ in range(20):
        q, dq, ddq = rng.uniform(-2, 2, (3, 4))
        assert rel(b.inverse_dynamics(q, dq, ddq), pin.rnea(model, data, q, dq, ddq)) < 1e-10
        M = pin.crba(model, data, q)
        assert rel(b.mass_matrix(q), np.triu(M) + np.triu(M, 1).T) < 1e-10
    # standing (q = 0), G is the torque that holds the leg, in the anatomical directions exo4.urdf documents.
    # Only the foot's centre of mass lies ahead of the joints (x > 0): its weight W at arm x needs dorsiflexion
    # torque W x > 0 at the ankle, the same about the hip's flexion axis (also along -y) and -W x at the knee
    # (axis +y).  The lateral struts (y > 0, outside the hip) need abduction torque > 0.
    G = b.gravity(np.zeros(4))
    assert G[3] > 0 and G[1] > 0
    np.testing.assert_allclose(G[[0, 2]], [G[3], -G[3]], rtol=1e-12)
    assert b.physical_consistency().ok


def test_log_convention_maps_angles_and_currents():
    r = load_robot("exo4").replace(sign=(1, -1, 1, -1), zero_offset=(0.1, 0.0, -0.2, 0.0))
    q_log = np.array([[0.5, 0.2, 0.3, -0.1], [0.0, 0.0, 0.0, 0.0]])
    q = r.to_model_angles(q_log)
    np.testing.assert_allclose(q[0], [0.6, -0.2, 0.1, 0.1], rtol=0, atol=1e-15)
    np.testing.assert_allclose(r.to_log_angles(q), q_log, rtol=0, atol=1e-15)
    np.testing.assert_array_equal(r.to_model_torque([1.0, 1.0, 1.0, 1.0]), [10.0, -8.0, 10.0, -7.5])


# ----------------------------------------------------------------------------
# a user's robot: a URDF + TOML in a folder, no code
# ----------------------------------------------------------------------------
def link(name, mass=2.0, com="0 0 -0.2", inertia='ixx="0.03" iyy="0.03" izz="0.004"'):
    return (f'<link name="{name}"><inertial><origin xyz="{com}" rpy="0 0 0"/><mass value="{mass}"/>'
            f'<inertia {inertia} ixy="0" ixz="0" iyz="0"/></inertial></link>')


def joint(name, parent, child, jtype="revolute", axis="0 1 0", xyz="0 0 -0.4", extra=""):
    limit = '<limit lower="-2" upper="2" effort="50" velocity="5"/>' if jtype in ("revolute", "prismatic") else ""
    return (f'<joint name="{name}" type="{jtype}"><parent link="{parent}"/><child link="{child}"/>'
            f'<origin xyz="{xyz}" rpy="0 0 0"/><axis xyz="{axis}"/>{limit}{extra}</joint>')


def urdf(*parts):
    return '<?xml version="1.0"?>\n<robot name="twolink"><link name="base"/>' + "".join(parts) + "</robot>"


TWO_LINK = urdf(joint("shoulder", "base", "upper", xyz="0 0 0"), link("upper"),
                joint("elbow", "upper", "lower", axis="1 0 0"), link("lower", 1.5))

TWO_LINK_TOML = """
[robot]
name = "my_arm"
sample_period = 0.002
gravity = [0.0, 0.0, -9.81]
actuation = "torque"

[joints.shoulder]
limit = 40.0
sign = -1
zero_offset = 0.5

[joints.elbow]
viscous_friction = 0.3
"""


def write_robot(folder, urdf_text=TWO_LINK, toml_text=TWO_LINK_TOML, stem="my_arm"):
    folder.mkdir(parents=True, exist_ok=True)
    (folder / f"{stem}.urdf").write_text(urdf_text)
    if toml_text is not None:
        (folder / f"{stem}.toml").write_text(toml_text)
    return folder


def test_a_users_robot_loads_from_its_folder_with_no_code(tmp_path, rng):
    folder = write_robot(tmp_path / "arm")
    for where in (folder, folder / "my_arm.toml", folder / "my_arm.urdf"):
        r = load_robot(where)
        assert r.name == "my_arm" and r.joint_names == ("shoulder", "elbow") and r.n == 2
        assert r.sample_period == 0.002
        np.testing.assert_array_equal(r.actuation.torque_limit, (40.0, 50.0))  # the TOML's, else the URDF's
        np.testing.assert_array_equal(r.sign, (-1, 1))
        np.testing.assert_array_equal(r.viscous_friction, (0.0, 0.3))
        np.testing.assert_array_equal(r.lower, (-2, -2))
    # its dynamics are Pinocchio's for the same URDF
    b = backend_for(load_robot(folder))
    model = pin.buildModelFromXML(TWO_LINK)
    data = model.createData()
    q, dq, ddq = rng.uniform(-2, 2, (3, 2))
    assert rel(b.inverse_dynamics(q, dq, ddq), pin.rnea(model, data, q, dq, ddq)) < 1e-10
    # and the CLI shows it
    res = runner.invoke(app, ["robots", str(folder)])
    assert res.exit_code == 0, res.output
    assert "my_arm: 2 joints" in res.output and "shoulder" in res.output and "elbow" in res.output


def test_a_urdf_without_toml_takes_the_urdfs_defaults(tmp_path):
    folder = write_robot(tmp_path / "bare", toml_text=None)
    r = load_robot(folder / "my_arm.urdf")
    assert r.name == "twolink" and r.subject is None
    np.testing.assert_array_equal(r.actuation.torque_limit, (50.0, 50.0))
    assert r.body() is r.chain
    with pytest.raises(RobotError, match="carries no subject"):
        r.body(1.7, 70.0)


@needs_ur10e
def test_the_ur10e_urdf_loads_from_the_shared_dataset():
    r = load_robot(UR10E)
    assert r.n == 6 and r.joint_names[0] == "shoulder_pan_joint" and r.joint_names[-1] == "wrist_3_joint"
    np.testing.assert_array_equal(r.actuation.torque_limit, (330, 330, 150, 54, 54, 54))
    # the fixed base link (4 kg) is not part of the moving chain; the links' masses are the URDF's
    np.testing.assert_allclose(r.chain.inertia[:, 0], (7.778, 12.93, 3.87, 1.96, 1.96, 0.202), rtol=0, atol=1e-12)


# ----------------------------------------------------------------------------
# refusals that name the link or joint
# ----------------------------------------------------------------------------
BAD_URDFS = {
    "floating base": (urdf(joint("free", "base", "upper", jtype="floating"), link("upper")),
                      r"joint 'free' is a floating joint \(a floating base\)"),
    "planar base": (urdf(joint("slide", "base", "upper", jtype="planar"), link("upper")),
                    r"joint 'slide' is a planar joint \(a floating base\)"),
    "prismatic": (urdf(joint("shoulder", "base", "upper"), link("upper"),
                       joint("telescope", "upper", "lower", jtype="prismatic"), link("lower")),
                  r"joint 'telescope' is prismatic.*revolute and continuous"),
    "unknown type": (urdf(joint("ball", "base", "upper", jtype="spherical"), link("upper")),
                     r"joint 'ball' has the unsupported type 'spherical'"),
    "zero mass": (urdf(joint("shoulder", "base", "upper"), link("upper", mass=0.0)),
                  r"link 'upper': mass = 0.0 kg"),
    "negative mass": (urdf(joint("shoulder", "base", "upper"), link("upper", mass=-1.0)),
                      r"link 'upper': mass = -1.0 kg"),
    "inertia not positive definite": (
        urdf(joint("shoulder", "base", "upper"), link("upper", inertia='ixx="0.03" iyy="-0.01" izz="0.004"')),
        r"link 'upper': the inertia is not positive definite"),
    "triangle inequality": (
        urdf(joint("shoulder", "base", "upper"), link("upper", inertia='ixx="0.01" iyy="0.01" izz="0.05"')),
        r"link 'upper': the principal moments .* violate the triangle inequality"),
    "missing inertial": (urdf(joint("shoulder", "base", "upper"), '<link name="upper"/>'),
                         r"link 'upper' \(moved by joint 'shoulder'\) has no <inertial>"),
    "closed chain": (urdf(joint("shoulder", "base", "upper"), link("upper"), joint("elbow", "upper", "lower"),
                          link("lower"), joint("strut", "base", "lower")),
                     r"link 'lower' is the child of joints 'elbow' and 'strut': a closed chain"),
    "two roots": (urdf(joint("shoulder", "base", "upper"), link("upper"), link("loose")),
                  r"several root links \['base', 'loose'\]"),
    "mimic": (urdf(joint("shoulder", "base", "upper"), link("upper"),
                   joint("elbow", "upper", "lower", extra='<mimic joint="shoulder"/>'), link("lower")),
              r"joint 'elbow' mimics another joint"),
    "undefined link": (urdf(joint("shoulder", "base", "nowhere")), r"joint 'shoulder': its child link 'nowhere'"),
    "no limit": (urdf('<joint name="shoulder" type="revolute"><parent link="base"/><child link="upper"/></joint>',
                      link("upper")), r"revolute joint 'shoulder' has no <limit>"),
    "not xml": ("<robot><link name='a'>", r"not valid XML"),
}


@pytest.mark.parametrize("case", list(BAD_URDFS), ids=lambda c: c.replace(" ", "_"))
def test_bad_urdfs_are_refused_naming_the_link_or_joint(case, tmp_path):
    text, message = BAD_URDFS[case]
    folder = write_robot(tmp_path / "bad", urdf_text=text, toml_text=None)
    with pytest.raises(RobotError, match=message):
        load_robot(folder / "my_arm.urdf")


def test_a_fixed_link_without_inertial_is_merged_and_allowed(tmp_path, rng):
    """A massless frame on a fixed joint (a tool flange) is fine; a fixed mass merges into its parent and the
    dynamics equal the same URDF with the mass combined by hand."""
    text = urdf(joint("shoulder", "base", "upper", xyz="0 0 0"), link("upper"),
                joint("flange", "upper", "tool", jtype="fixed", xyz="0 0 -0.5"), '<link name="tool"/>',
                joint("weight_mount", "upper", "weight", jtype="fixed", xyz="0.1 0 -0.3"),
                link("weight", mass=0.5, com="0 0 0", inertia='ixx="0.001" iyy="0.001" izz="0.001"'))
    r = load_robot(write_robot(tmp_path / "fixed", urdf_text=text, toml_text=None) / "my_arm.urdf")
    assert r.n == 1 and r.chain.link_names == ("upper",)
    m, c, _ = link_inertia_at_com(r.chain.inertia[0])
    assert m == pytest.approx(2.5, abs=1e-12)
    np.testing.assert_allclose(c, (2.0 * np.array([0, 0, -0.2]) + 0.5 * np.array([0.1, 0, -0.3])) / 2.5, atol=1e-12)


TOML_CASES = {
    "wrong joint names": ("[joints.shoulder]\n[joints.wrist]\n",
                          r"\[joints\] tables do not match the URDF's joints \(shoulder, elbow\): not in the URDF: "
                          r"wrist; missing: elbow"),
    "unknown field": ("[robot]\nsampling = 0.001\n", r"robot.sampling.*Extra inputs are not permitted"),
    "unknown joint field": ("[joints.shoulder]\ntorque = 3\n[joints.elbow]\n",
                            r"joints.shoulder.torque.*Extra inputs"),
    "bad sign": ("[joints.shoulder]\nsign = 2\n[joints.elbow]\n", r"joints.shoulder.sign"),
    "current without gain": ('[robot]\nactuation = "current"\n[joints.shoulder]\nlimit = 3.0\n'
                             '[joints.elbow]\nlimit = 3.0\ndrive_gain = 2.0\n',
                             r"joint 'shoulder': current drives need limit \[A\] and drive_gain"),
    "gain on a torque drive": ("[joints.shoulder]\ndrive_gain = 2.0\n[joints.elbow]\n",
                               r"joint 'shoulder': drive_gain is for current drives"),
    "empty range": ("[joints.shoulder]\nlower = 1.0\nupper = 0.5\n[joints.elbow]\n",
                    r"joint 'shoulder': range \[1.0, 0.5\] rad is empty"),
    "segment on an unknown link": (
        "[joints.shoulder]\n[joints.elbow]\n[subject]\nreference_height = 1.75\nreference_mass = 75\n"
        "height_range = [1.5, 1.9]\nmax_mass = 100\n[[subject.segment]]\nname = 'arm'\nlink = 'forearm'\n"
        "length_fraction = 0.2\nmass_fraction = 0.03\ncom_fraction = 0.4\ndirection = [0, 0, -1]\n"
        "gyration = [0.3, 0.3, 0.1]\n",
        r"segment 'arm': link 'forearm' is not a moving link of the robot \(moving links: upper, lower\)"),
    "end joint elsewhere": (
        "[joints.shoulder]\n[joints.elbow]\n[subject]\nreference_height = 1.75\nreference_mass = 75\n"
        "height_range = [1.5, 1.9]\nmax_mass = 100\n[[subject.segment]]\nname = 'arm'\nlink = 'lower'\n"
        "length_fraction = 0.2\nmass_fraction = 0.03\ncom_fraction = 0.4\ndirection = [0, 0, -1]\n"
        "gyration = [0.3, 0.3, 0.1]\nend_joint = 'elbow'\n",
        r"segment 'arm': end_joint 'elbow' does not hang on link 'lower'"),
    "not toml": ("[robot\n", r"not valid TOML"),
}


@pytest.mark.parametrize("case", list(TOML_CASES), ids=lambda c: c.replace(" ", "_"))
def test_bad_tomls_are_refused_naming_the_field_or_joint(case, tmp_path):
    text, message = TOML_CASES[case]
    folder = write_robot(tmp_path / "bad", toml_text=text)
    with pytest.raises(RobotError, match=message):
        load_robot(folder)


def test_unknown_robot_names_and_ambiguous_folders_are_refused(tmp_path):
    with pytest.raises(RobotError, match=r"unknown robot 'exo5'.*paper, exo4"):
        load_robot("exo5")
    folder = write_robot(tmp_path / "two")
    (folder / "other.toml").write_text("")
    with pytest.raises(RobotError, match="holds one TOML"):
        load_robot(folder)
    (folder / "other.toml").unlink()
    (folder / "my_arm.toml").write_text('[robot]\nurdf = "missing.urdf"\n')
    with pytest.raises(RobotError, match="missing.urdf does not exist"):
        load_robot(folder)


# ----------------------------------------------------------------------------
# llrr robots
# ----------------------------------------------------------------------------
def test_cli_lists_the_shipped_robots_with_their_joints():
    res = runner.invoke(app, ["robots"], env={"COLUMNS": "200"})
    assert res.exit_code == 0, res.output
    lines = {ln.split("│")[1].strip(): ln for ln in res.output.splitlines() if ln.count("│") > 3}
    assert "paper" in lines and "exo4" in lines
    assert "3" in lines["paper"].split("│")[2] and "hip, knee, ankle" in lines["paper"]
    assert "4" in lines["exo4"].split("│")[2] and "hip_flexion, hip_abduction, knee, ankle" in lines["exo4"]


def test_cli_shows_one_robot_and_refuses_an_unknown_one_with_exit_2():
    res = runner.invoke(app, ["robots", "exo4"], env={"COLUMNS": "200"})
    assert res.exit_code == 0, res.output
    assert "exo4: 4 joints, current drives" in res.output and "hip_abduction" in res.output
    res = runner.invoke(app, ["robots", "no_such_robot"])
    assert res.exit_code == 2 and "unknown robot 'no_such_robot'" in res.output


def test_the_chain_backends_base_names_are_standard_parameters():
    b = ChainBackend.from_robot(load_robot("exo4"))
    assert all(n.split("[")[0] in STD_NAMES for n in b.base_names)
    assert b.n_base == len(b.base_names) == np.linalg.matrix_rank(b.base_map)
    # beta of the paper's links through the chain and the closed form describe the same dynamics
    p = Parameters.table2()
    chain = ChainBackend.from_parameters(p)
    q = np.random.default_rng(0).uniform(-1, 1, (10, 3))
    assert rel(chain.mass_matrix(q), dynamics.inertia_matrix(dynamics.base_parameters(p), q)) < 1e-10
