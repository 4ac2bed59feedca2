"""Dynamics backends against what llrr did not write: Pinocchio's own algorithms, the paper's closed form
(``llrr.dynamics``, itself checked against a symbolic Euler-Lagrange derivation in test_dynamics.py) and
properties every rigid-body chain has."""

import numpy as np
import pytest

import llrr
from llrr import Parameters, dynamics
from llrr.backends import (ChainBackend, DynamicsBackend, Planar3Backend, backend_for, numerical_base,
                           physical_consistency)
from llrr.backends.planar3 import paper_base_map
from llrr.robot import (RobotError, STD_NAMES, chain_from_pinocchio, link_parameters, load_robot, paper_robot,
                        paper_urdf, pseudo_inertia)

from robot_helpers import UR10E, needs_ur10e

pin = pytest.importorskip("pinocchio", reason="the backends are checked against Pinocchio (pip install 'llrr[robots]')")

#: agreement demanded with Pinocchio and the closed form: max |a - b| <= TOL x max |b|
TOL = 1e-10


def rel(a, b, scale=0.0) -> float:
    """max |a - b| / max |b| (or / ``scale``, the quantity's natural size, when that is larger: C^T dq of a
    one-joint chain is 0 up to round-off)."""
    a, b = np.asarray(a), np.asarray(b)
    return float(np.max(np.abs(a - b)) / max(float(np.max(np.abs(b))), scale, 1e-300))


def states(rng, N, n, vmax=3.0, amax=10.0):
    return rng.uniform(-np.pi, np.pi, (N, n)), rng.uniform(-vmax, vmax, (N, n)), rng.uniform(-amax, amax, (N, n))


# ----------------------------------------------------------------------------
# random chains, built in Pinocchio from a seeded numpy Generator
# ----------------------------------------------------------------------------
def random_rotation(rng):
    qv = rng.normal(size=4)
    qv /= np.linalg.norm(qv)
    return pin.Quaternion(*qv).toRotationMatrix()  # (w, x, y, z)


def random_inertia(rng):
    """A physically consistent rigid body: principal moments that satisfy the triangle inequality."""
    m = rng.uniform(0.2, 8.0)
    d = rng.uniform(0.05, 1.0, 3)
    d[2] = rng.uniform(abs(d[0] - d[1]), d[0] + d[1])
    R = random_rotation(rng)
    return pin.Inertia(m, rng.uniform(-0.3, 0.3, 3), R @ np.diag(d * 0.1 * m) @ R.T)


def random_tree(rng, n):
    """Parents (Pinocchio's indices, 0 = the base) of a random tree of n joints, numbered depth first (as
    Pinocchio's URDF parser numbers them; its CRBA fills each joint's row over its contiguous subtree)."""
    parent = [int(rng.integers(0, i + 1)) for i in range(n)]  # joint i + 1 hangs on an earlier one
    children = {k: [i + 1 for i in range(n) if parent[i] == k] for k in range(n + 1)}
    order, stack = [], list(reversed(children[0]))
    while stack:
        j = stack.pop()
        order.append(j)
        stack.extend(reversed(children[j]))
    new = {0: 0, **{j: k + 1 for k, j in enumerate(order)}}
    return [new[parent[j - 1]] for j in order]


def random_model(rng, n, tree=False):
    """n revolute joints (aligned and unaligned axes, signs mixed), random placements; a serial chain or a
    random tree; gravity in a random direction."""
    model = pin.Model()
    kinds = [pin.JointModelRX, pin.JointModelRY, pin.JointModelRZ, None]
    parents = random_tree(rng, n) if tree else list(range(n))
    for i in range(n):
        parent = parents[i]
        kind = kinds[int(rng.integers(0, 4))]
        if kind is None:
            a = rng.normal(size=3)
            joint = pin.JointModelRevoluteUnaligned(a / np.linalg.norm(a))
        else:
            joint = kind()
        placement = pin.SE3(random_rotation(rng), rng.uniform(-0.5, 0.5, 3))
        jid = model.addJoint(parent, joint, placement, f"j{i}")
        model.appendBodyToJoint(jid, random_inertia(rng), pin.SE3.Identity())
    g = rng.normal(size=3)
    model.gravity = pin.Motion(np.r_[9.81 * g / np.linalg.norm(g), 0, 0, 0])
    return model


def ur10e_model():
    return pin.buildModelFromUrdf(str(UR10E))


CHAINS = [("serial", 1), ("serial", 2), ("serial", 5), ("serial", 7), ("tree", 6), ("tree", 9)]


def chain_models():
    rng = np.random.default_rng(19)
    out = [pytest.param(random_model(rng, n, tree=kind == "tree"), id=f"{kind}{n}") for kind, n in CHAINS]
    out.append(pytest.param("ur10e", id="ur10e", marks=needs_ur10e))
    return out


@pytest.fixture(params=chain_models())
def model(request):
    return ur10e_model() if isinstance(request.param, str) else request.param


# ----------------------------------------------------------------------------
# the compiled recursions against Pinocchio
# ----------------------------------------------------------------------------
def test_rnea_crba_bias_and_gravity_match_pinocchio(model, rng):
    b = ChainBackend.from_pinocchio(model)
    data = model.createData()
    q, dq, ddq = states(rng, 40, model.nv)
    tau, M, h, G = b.inverse_dynamics(q, dq, ddq), b.mass_matrix(q), b.bias(q, dq), b.gravity(q)
    for k in range(len(q)):
        assert rel(tau[k], pin.rnea(model, data, q[k], dq[k], ddq[k])) < TOL
        Mp = pin.crba(model, data, q[k])
        Mp = np.triu(Mp) + np.triu(Mp, 1).T  # Pinocchio fills the upper triangle
        assert rel(M[k], Mp) < TOL
        assert rel(h[k], pin.nonLinearEffects(model, data, q[k], dq[k])) < TOL
        assert rel(G[k], pin.computeGeneralizedGravity(model, data, q[k])) < TOL


def test_coriolis_transpose_and_momentum_match_pinocchio(model, rng):
    b = ChainBackend.from_pinocchio(model)
    data = model.createData()
    q, dq, _ = states(rng, 40, model.nv)
    p, ct = b.momentum(q, dq)
    for k in range(len(q)):
        C = pin.computeCoriolisMatrix(model, data, q[k], dq[k])
        assert rel(ct[k], C.T @ dq[k], scale=np.max(np.abs(p[k] * dq[k]))) < TOL
        Mp = pin.crba(model, data, q[k])
        assert rel(p[k], (np.triu(Mp) + np.triu(Mp, 1).T) @ dq[k]) < TOL
    np.testing.assert_array_equal(b.coriolis_transpose(q, dq), ct)


def test_standard_regressor_matches_pinocchios_joint_torque_regressor(model, rng):
    b = ChainBackend.from_pinocchio(model)
    data = model.createData()
    q, dq, ddq = states(rng, 30, model.nv)
    Y = b.standard_regressor(q, dq, ddq)
    theta = b.links.reshape(-1)
    for k in range(len(q)):
        Yp = pin.computeJointTorqueRegressor(model, data, q[k], dq[k], ddq[k])
        assert rel(Y[k], Yp) < TOL
        assert rel(Y[k] @ theta, pin.rnea(model, data, q[k], dq[k], ddq[k])) < TOL


def test_kinetic_and_potential_energy_match_pinocchio(model, rng):
    """T from the momentum pass; G as the gradient of Pinocchio's potential energy (central differences)."""
    b = ChainBackend.from_pinocchio(model)
    data = model.createData()
    q, dq, _ = states(rng, 10, model.nv)
    T = b.kinetic_energy(q, dq)
    eps = 1e-6
    for k in range(len(q)):
        assert rel(T[k], pin.computeKineticEnergy(model, data, q[k], dq[k])) < TOL
        grad = np.empty(model.nv)
        for i in range(model.nv):
            e = np.zeros(model.nv)
            e[i] = eps
            grad[i] = (pin.computePotentialEnergy(model, data, q[k] + e)
                       - pin.computePotentialEnergy(model, data, q[k] - e)) / (2 * eps)
        assert rel(b.gravity(q[k]), grad) < 1e-7


def test_continuous_joints_match_pinocchio(rng):
    """A URDF continuous joint is Pinocchio's unbounded revolute (q as cos, sin): the same dynamics."""
    urdf = paper_urdf().replace('type="revolute"', 'type="continuous"', 2)
    model = pin.buildModelFromXML(urdf)
    assert model.nq == 5 and model.nv == 3
    b = ChainBackend.from_pinocchio(model)
    data = model.createData()
    q, dq, ddq = states(rng, 20, 3)
    for k in range(len(q)):
        qp = np.r_[np.cos(q[k, 0]), np.sin(q[k, 0]), np.cos(q[k, 1]), np.sin(q[k, 1]), q[k, 2]]
        assert rel(b.inverse_dynamics(q[k], dq[k], ddq[k]), pin.rnea(model, data, qp, dq[k], ddq[k])) < TOL
    # and the same numbers as the all-revolute chain
    ref = ChainBackend.from_pinocchio(pin.buildModelFromXML(paper_urdf()))
    assert rel(b.mass_matrix(q), ref.mass_matrix(q)) < 1e-14


# ----------------------------------------------------------------------------
# properties of any chain
# ----------------------------------------------------------------------------
def mass_derivative(b, q, dq, eps=1e-6):
    """dM/dt = sum_i dM/dq_i dq_i by central differences along dq."""
    return (b.mass_matrix(q + eps * dq) - b.mass_matrix(q - eps * dq)) / (2 * eps)


def test_mass_matrix_is_symmetric_positive_definite(model, rng):
    b = ChainBackend.from_pinocchio(model)
    q, _, _ = states(rng, 200, model.nv)
    M = b.mass_matrix(q)
    np.testing.assert_array_equal(M, np.swapaxes(M, 1, 2))
    assert np.all(np.linalg.eigvalsh(M)[:, 0] > 0)


def test_mdot_minus_2c_is_skew_with_pinocchios_c(model, rng):
    b = ChainBackend.from_pinocchio(model)
    data = model.createData()
    q, dq, _ = states(rng, 10, model.nv)
    for k in range(len(q)):
        N = mass_derivative(b, q[k], dq[k]) - 2 * pin.computeCoriolisMatrix(model, data, q[k], dq[k])
        assert np.max(np.abs(N + N.T)) < 1e-6 * max(1.0, np.max(np.abs(N)))


def test_mdot_dq_is_c_dq_plus_ct_dq(model, rng):
    """Mdot = C + C^T: the bias minus gravity (C dq) plus the momentum pass's C^T dq give Mdot dq
    (finite differences of the CRBA) -- three of llrr's kernels against each other, no Pinocchio."""
    b = ChainBackend.from_pinocchio(model)
    q, dq, _ = states(rng, 10, model.nv)
    lhs = np.einsum("nij,nj->ni", np.array([mass_derivative(b, q[k], dq[k]) for k in range(len(q))]), dq)
    rhs = b.bias(q, dq) - b.gravity(q) + b.coriolis_transpose(q, dq)
    assert rel(rhs, lhs) < 1e-7


def test_coriolis_transpose_is_the_gradient_of_kinetic_energy(model, rng):
    b = ChainBackend.from_pinocchio(model)
    q, dq, _ = states(rng, 10, model.nv)
    eps = 1e-6
    for k in range(len(q)):
        grad = np.empty(model.nv)
        for i in range(model.nv):
            e = np.zeros(model.nv)
            e[i] = eps
            Mp, Mm = b.mass_matrix(q[k] + e), b.mass_matrix(q[k] - e)
            grad[i] = 0.5 * dq[k] @ (Mp - Mm) @ dq[k] / (2 * eps)
        assert rel(b.coriolis_transpose(q[k], dq[k]), grad) < 1e-7


def test_base_regressor_times_base_parameters_is_the_dynamics(model, rng):
    b = ChainBackend.from_pinocchio(model)
    q, dq, ddq = states(rng, 100, model.nv)
    Y = b.regressor(q, dq, ddq)
    assert Y.shape == (100, model.nv, b.n_base)
    lhs = Y @ b.base
    assert rel(lhs, np.einsum("nij,nj->ni", b.mass_matrix(q), ddq) + b.bias(q, dq)) < TOL
    # the standard regressor is the base one times K at states the base set was not found at
    assert rel(np.einsum("nib,bs->nis", Y, b.base_map), b.standard_regressor(q, dq, ddq)) < TOL


def test_momentum_regressor_integrates_to_the_regressor(model, rng):
    """Yp beta = M dq, Yb beta = G - C^T dq and d/dt(Yp) + Yb = Y (d/dt by central differences along the
    state's own motion)."""
    b = ChainBackend.from_pinocchio(model)
    q, dq, ddq = states(rng, 20, model.nv)
    Yp, Yb = b.momentum_regressor(q, dq)
    assert rel(Yp @ b.base, np.einsum("nij,nj->ni", b.mass_matrix(q), dq)) < TOL
    assert rel(Yb @ b.base, b.gravity(q) - b.coriolis_transpose(q, dq)) < TOL
    eps = 1e-5
    Ypp, _ = b.momentum_regressor(q + eps * dq, dq + eps * ddq)
    Ypm, _ = b.momentum_regressor(q - eps * dq, dq - eps * ddq)
    assert rel((Ypp - Ypm) / (2 * eps) + Yb, b.regressor(q, dq, ddq)) < 1e-7
    Sp, Sb = b.standard_momentum_regressor(q, dq)
    assert rel(Sp @ b.links.reshape(-1), Yp @ b.base) < TOL and rel(Sb @ b.links.reshape(-1), Yb @ b.base) < TOL


def test_base_count_is_the_rank_of_pinocchios_regressor(model, rng):
    """The numerical base set has as many parameters as Pinocchio's regressor, stacked at other random
    states, has singular values above round-off (an SVD, not llrr's QR)."""
    b = ChainBackend.from_pinocchio(model)
    data = model.createData()
    q, dq, ddq = states(rng, 60, model.nv)
    W = np.vstack([pin.computeJointTorqueRegressor(model, data, q[k], dq[k], ddq[k]) for k in range(len(q))])
    W = W / np.where(np.linalg.norm(W, axis=0) > 0, np.linalg.norm(W, axis=0), 1.0)
    s = np.linalg.svd(W, compute_uv=False)
    assert b.n_base == int(np.sum(s > 1e-9 * s[0]))
    # and the same set from another seed
    assert ChainBackend.from_pinocchio(model, seed=7).n_base == b.n_base


def test_base_parameters_determine_the_dynamics(model, rng):
    """Other link parameters with the same beta give the same dynamics; with_base_parameters rebuilds them."""
    b = ChainBackend.from_pinocchio(model)
    other = np.array([link_parameters(*_random_body(rng)) for _ in range(model.nv)])
    beta = b.base_parameters(other)
    b2 = b.with_base_parameters(beta)
    assert rel(b2.base, beta) < 1e-12
    ref = b.with_links(other)
    q, dq, ddq = states(rng, 30, model.nv)
    assert rel(b2.inverse_dynamics(q, dq, ddq), ref.inverse_dynamics(q, dq, ddq)) < TOL
    assert rel(b2.mass_matrix(q), ref.mass_matrix(q)) < TOL


def _random_body(rng):
    d = rng.uniform(0.05, 1.0, 3)
    d[2] = rng.uniform(abs(d[0] - d[1]), d[0] + d[1])
    return rng.uniform(0.5, 5), rng.uniform(-0.3, 0.3, 3), np.diag(0.1 * d)


def test_single_state_and_stack_agree(rng):
    b = ChainBackend.from_pinocchio(random_model(np.random.default_rng(3), 5))
    q, dq, ddq = states(rng, 4, 5)
    for k in range(4):
        np.testing.assert_array_equal(b.mass_matrix(q[k]), b.mass_matrix(q)[k])
        np.testing.assert_array_equal(b.bias(q[k], dq[k]), b.bias(q, dq)[k])
        np.testing.assert_array_equal(b.regressor(q[k], dq[k], ddq[k]), b.regressor(q, dq, ddq)[k])
        np.testing.assert_array_equal(b.momentum_regressor(q[k], dq[k])[1], b.momentum_regressor(q, dq)[1][k])


def test_bad_shapes_raise_clear_errors():
    b = ChainBackend.from_pinocchio(random_model(np.random.default_rng(3), 4))
    with pytest.raises(ValueError, match=r"q: expected shape \(4,\) or \(N, 4\)"):
        b.mass_matrix(np.zeros(3))
    with pytest.raises(ValueError, match="dq: shape"):
        b.bias(np.zeros((5, 4)), np.zeros((4, 4)))
    with pytest.raises(ValueError, match=r"beta: expected shape"):
        b.with_base_parameters(np.zeros(b.n_base + 1))


# ----------------------------------------------------------------------------
# physical consistency
# ----------------------------------------------------------------------------
def test_pseudo_inertia_is_psd_exactly_for_real_bodies(rng):
    """Wensing et al.'s condition against the classical one: mass > 0 and principal moments about the
    centre of mass within the triangle inequality."""
    agree = 0
    for _ in range(400):
        m = rng.uniform(0.1, 5)
        d = rng.uniform(0.01, 1.0, 3)
        R = random_rotation(rng)
        theta = link_parameters(m, rng.uniform(-0.5, 0.5, 3), R @ np.diag(d) @ R.T)
        e = np.sort(d)
        classical = e[0] + e[1] >= e[2]
        psd = np.linalg.eigvalsh(pseudo_inertia(theta))[0] >= -1e-12
        assert psd == classical
        agree += classical
    assert 50 < agree < 350  # both kinds were drawn
    # the report names the link
    bad = link_parameters(1.0, (0, 0, 0), np.diag([0.1, 0.1, 0.5]))
    ok = link_parameters(1.0, (0.1, 0, 0), np.diag([0.1, 0.1, 0.15]))
    rep = physical_consistency([ok, bad], ["thigh", "shank"])
    assert list(rep.consistent) == [True, False] and not rep.ok
    with pytest.raises(RobotError, match="shank"):
        rep.check()


def test_numerical_base_needs_an_explicit_generator():
    with pytest.raises(TypeError, match="Generator"):
        numerical_base(lambda q, dq, ddq: None, 3, ["a", "b", "c"], 0)


# ----------------------------------------------------------------------------
# the paper's chain written as a URDF, through the chain backend, against the closed form
# ----------------------------------------------------------------------------
SUBJECTS = [
    Parameters.table2(),
    Parameters.table2().with_bsip_uncertainty(0.2),
    Parameters.from_subject(1.50, 48.0),
    Parameters.from_subject(1.84, 84.0, segment_masses=(None, 1.0, 0.4)),
]


def paper_chain_backend(p):
    """paper_urdf -> Pinocchio's URDF parser -> the chain backend, with the paper's gravity (0, 0, -g0)."""
    return ChainBackend.from_pinocchio(pin.buildModelFromXML(paper_urdf(p)), gravity=(0.0, 0.0, -p.gravity))


@pytest.mark.parametrize("p", SUBJECTS, ids=["table2", "eq30", "1.50m", "1.84m"])
def test_paper_urdf_through_the_chain_backend_is_the_closed_form(p, rng):
    b = paper_chain_backend(p)
    chi = llrr.base_parameters(p)
    q, dq, ddq = states(rng, 500, 3)
    assert rel(b.mass_matrix(q), llrr.inertia_matrix(chi, q)) < TOL
    assert rel(b.bias(q, dq), llrr.coriolis(chi, q, dq) + llrr.gravity(chi, q)) < TOL
    assert rel(b.gravity(q), llrr.gravity(chi, q)) < TOL
    assert rel(b.coriolis_transpose(q, dq), Planar3Backend(p).coriolis_transpose(q, dq)) < TOL
    # and the same arrays as chain_from_parameters (no URDF in between)
    direct = ChainBackend.from_parameters(p)
    assert rel(direct.inverse_dynamics(q, dq, ddq), b.inverse_dynamics(q, dq, ddq)) < 1e-13


@pytest.mark.parametrize("p", SUBJECTS, ids=["table2", "eq30", "1.50m", "1.84m"])
def test_closed_form_regressor_times_dchi_dtheta_is_the_standard_regressor(p, rng):
    """W (3, 9) times the constant Jacobian d chi / d theta_std (9, 30) equals the chain's standard regressor
    on the columns chi depends on (m, m c_x, I_yy of each link); of the other columns, the in-plane off-axis
    moments m c_z act (the paper leaves them out) and the out-of-plane ones do not."""
    b = paper_chain_backend(p)
    J = paper_base_map(p.lengths, p.gravity)
    q, dq, ddq = states(rng, 300, 3)
    Y = b.standard_regressor(q, dq, ddq)
    WJ = llrr.regressor(q, dq, ddq) @ J
    used = [10 * i + STD_NAMES.index(s) for i in range(3) for s in ("m", "mcx", "Iyy")]
    assert rel(WJ[:, :, used], Y[:, :, used]) < TOL
    unused = [c for c in range(30) if c not in used]
    assert np.all(WJ[:, :, unused] == 0)
    mcz = [10 * i + STD_NAMES.index("mcz") for i in range(3)]
    out_of_plane = [c for c in unused if c not in mcz]
    assert np.max(np.abs(Y[:, :, out_of_plane])) < 1e-12 * np.max(np.abs(Y))
    assert np.min(np.max(np.abs(Y[:, :, mcz]), axis=(0, 1))) > 0.1
    # J maps the paper's links to chi
    assert rel(J @ b.links.reshape(-1), llrr.base_parameters(p)) < 1e-13


def test_base_parameter_count_of_the_paper_chain(rng):
    """The paper's chi has 9 entries but spans 6 combinations of the standard parameters: chi4 = l1 X2 and
    chi5 = g0 X2 share X2 = mcx2 + l2 m3, and chi7, chi8, chi9 are l2, l1, g0 times mcx3 (so rank J = 6:
    ZZ1R, MX1R, ZZ2R, MX2R, ZZ3, MX3).  The chain's numerical base set adds the three in-plane off-axis
    first moments m c_z the paper sets to zero (MZ1R, MZ2R, MZ3): 3 per link for a planar chain of parallel
    revolute axes with gravity in its plane, 9 = 6 + 3."""
    p = Parameters.table2()
    b = paper_chain_backend(p)
    assert np.linalg.matrix_rank(paper_base_map(p.lengths, p.gravity)) == 6
    assert b.n_base == 9
    mcz = {f"mcz[{link}]" for link in ("thigh", "shank", "foot")}
    assert mcz <= set(b.base_names)
    # the regressor restricted to the in-line columns has rank 6 too (no offset moments: the paper's model)
    q, dq, ddq = states(rng, 100, 3)
    Y = b.standard_regressor(q, dq, ddq).reshape(-1, 30)
    used = [10 * i + STD_NAMES.index(s) for i in range(3) for s in ("m", "mcx", "Iyy")]
    assert np.linalg.matrix_rank(Y[:, used], tol=1e-9 * np.abs(Y).max()) == 6


# ----------------------------------------------------------------------------
# the planar3 adapter: today's numbers, bit for bit
# ----------------------------------------------------------------------------
@pytest.mark.parametrize("p", SUBJECTS[:2], ids=["table2", "eq30"])
def test_planar3_is_bit_identical_to_the_closed_form(p, rng):
    b = Planar3Backend(p)
    chi = dynamics.base_parameters(p)
    q, dq, ddq = states(rng, 200, 3)
    np.testing.assert_array_equal(b.base, chi)
    np.testing.assert_array_equal(b.mass_matrix(q), dynamics.inertia_matrix(chi, q))
    np.testing.assert_array_equal(b.bias(q, dq), dynamics.coriolis(chi, q, dq) + dynamics.gravity(chi, q))
    np.testing.assert_array_equal(b.gravity(q), dynamics.gravity(chi, q))
    np.testing.assert_array_equal(b.regressor(q, dq, ddq), dynamics.regressor(q, dq, ddq))
    for mine, ref in zip(b.momentum_regressor(q, dq), dynamics.momentum_regressor(q, dq)):
        np.testing.assert_array_equal(mine, ref)
    np.testing.assert_array_equal(b.inverse_dynamics(q, dq, ddq),
                                  dynamics.inverse_dynamics(chi, np.zeros(3), q, dq, ddq))
    np.testing.assert_array_equal(b.mass_matrix(q[0]), dynamics.inertia_matrix(chi, q[0]))


def test_planar3_momentum_terms_are_the_closed_forms(rng):
    """Yb chi = G - C^T dq (the closed form's momentum regressor against the adapter's C^T dq), and C^T dq
    is the gradient of the kinetic energy (finite differences of llrr.dynamics.kinetic_energy)."""
    p = Parameters.table2()
    b = Planar3Backend(p)
    q, dq, _ = states(rng, 50, 3)
    _, Wb = b.momentum_regressor(q, dq)
    assert rel(Wb @ b.base, b.gravity(q) - b.coriolis_transpose(q, dq)) < 1e-13
    eps = 1e-6
    grad = np.stack([(dynamics.kinetic_energy(b.base, q + eps * e, dq) - dynamics.kinetic_energy(b.base, q - eps * e, dq))
                     / (2 * eps) for e in np.eye(3)], axis=1)
    assert rel(b.coriolis_transpose(q, dq), grad) < 1e-7


def test_planar3_base_parameters_of_links_and_refusal_of_offset_moments():
    p = Parameters.from_subject(1.62, 58.0)
    b = Planar3Backend(p)
    links = b.links
    assert rel(b.base_parameters(links), dynamics.base_parameters(p)) < 1e-13
    assert b.physical_consistency().ok
    offset = np.array(links)
    offset[1, STD_NAMES.index("mcz")] = 0.3
    with pytest.raises(RobotError, match="'shank'.*off-axis"):
        b.base_parameters(offset)
    # a calibration's chi: the dynamics follow it, the per-link test needs links
    b2 = b.with_base_parameters(1.1 * b.base)
    assert rel(b2.mass_matrix(np.zeros(3)), dynamics.inertia_matrix(1.1 * b.base, np.zeros(3))) < 1e-15
    assert b2.links is None
    with pytest.raises(RobotError, match="feasibility"):
        b2.physical_consistency()


# ----------------------------------------------------------------------------
# the protocol and the choice of backend
# ----------------------------------------------------------------------------
def test_both_backends_implement_the_protocol():
    p = Parameters.table2()
    for b in (Planar3Backend(p), ChainBackend.from_parameters(p)):
        assert isinstance(b, DynamicsBackend)
        assert b.base_map.shape == (b.n_base, 10 * b.n)
        assert b.joint_names == ("hip", "knee", "ankle")


def test_backend_for_picks_the_closed_form_for_the_paper_and_the_chain_otherwise(rng):
    paper = backend_for(paper_robot())
    assert paper.name == "planar3"
    chain = backend_for(paper_robot(), kind="chain")
    q, dq, _ = states(rng, 50, 3)
    assert rel(chain.mass_matrix(q), paper.mass_matrix(q)) < TOL  # the same robot, both ways
    sub = backend_for(paper_robot(), 1.6, 60.0)
    assert rel(sub.base, dynamics.base_parameters(Parameters.from_subject(1.6, 60.0))) == 0
    exo = backend_for(load_robot("exo4"))
    assert exo.name == "chain" and exo.n == 4
    with pytest.raises(RobotError, match="chain backend"):
        backend_for(load_robot("exo4"), kind="planar3")
    with pytest.raises(RobotError, match="unknown backend"):
        backend_for(paper_robot(), kind="mujoco")


@needs_ur10e
def test_chain_from_a_robot_loaded_from_the_ur10e_urdf_is_pinocchios():
    from llrr.robot import robot_from_urdf

    robot = robot_from_urdf(UR10E)
    model = ur10e_model()
    b = backend_for(robot)
    ref = chain_from_pinocchio(model)
    np.testing.assert_allclose(b.links, ref.inertia, rtol=0, atol=0)
    assert b.joint_names == tuple(model.names[1:])


def test_urdf_from_chain_round_trips_through_pinocchio(rng):
    """A random tree (random placements and axes) written as URDF text by llrr and parsed by Pinocchio has
    Pinocchio's dynamics equal to the original model's (the rpy of each placement, the inertials at the CoM)."""
    from llrr.robot import _matrix_rpy, _rpy_matrix, urdf_from_chain

    for seed in range(3):
        model = random_model(np.random.default_rng(100 + seed), 6, tree=True)
        chain = chain_from_pinocchio(model)
        back = pin.buildModelFromXML(urdf_from_chain(chain, name="random"))
        back.gravity = model.gravity
        d1, d2 = model.createData(), back.createData()
        q, dq, ddq = states(rng, 10, 6)
        for k in range(10):
            assert rel(pin.rnea(back, d2, q[k], dq[k], ddq[k]), pin.rnea(model, d1, q[k], dq[k], ddq[k])) < TOL
    # rpy at and near gimbal lock
    for rpy in [(0.3, np.pi / 2, -1.2), (0.3, -np.pi / 2, 0.0), (-2.0, 0.4, 3.0), (0.0, 0.0, 0.0)]:
        R = _rpy_matrix(rpy)
        np.testing.assert_allclose(_rpy_matrix(_matrix_rpy(R)), R, rtol=0, atol=1e-12)


@pytest.mark.parametrize("which", ["exo4", pytest.param("ur10e", marks=needs_ur10e)])
def test_mujoco_reads_the_robots_urdf_with_the_same_dynamics(which, rng):
    """A third implementation: MuJoCo reads Robot.to_urdf (the body with its subject) and its mj_fullM and
    qfrc_bias equal the chain backend's M and h (the way to a MuJoCo plant for any robot)."""
    mujoco = pytest.importorskip("mujoco", reason="MuJoCo is the alternative plant (pip install 'llrr[mujoco]')")
    from llrr.robot import robot_from_urdf

    robot, subject = (load_robot("exo4"), (1.68, 66.0)) if which == "exo4" else (robot_from_urdf(UR10E), (None, None))
    b = backend_for(robot, *subject)
    m = mujoco.MjModel.from_xml_string(robot.to_urdf(*subject))
    m.opt.gravity[:] = robot.gravity
    d = mujoco.MjData(m)
    assert m.nv == robot.n and tuple(m.joint(i).name for i in range(m.njnt)) == robot.joint_names
    M = np.zeros((robot.n, robot.n))
    for _ in range(30):
        q, dq = rng.uniform(-1.5, 1.5, (2, robot.n))
        d.qpos[:], d.qvel[:] = q, dq
        mujoco.mj_forward(m, d)
        if hasattr(d, "qM"):  # MuJoCo 3.1-3.3: mj_fullM(m, dst, qM)
            mujoco.mj_fullM(m, M, d.qM)
        else:
            mujoco.mj_fullM(m, d, M)
        assert rel(b.mass_matrix(q), M) < TOL
        assert rel(b.bias(q, dq), d.qfrc_bias) < TOL
