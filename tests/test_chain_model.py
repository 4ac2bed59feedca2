"""The n-joint whole model (llrr.chain_model) against the paper's closed form (RobotModel) and its own
identities."""

import numpy as np
import pytest
from numba import njit

from llrr.backends import chain_kernels as CK
from llrr.chain_model import ChainModel, momentum_terms_vc_into
from llrr.model import ModelError, RobotModel
from llrr.model import momentum_terms_vc_into as closed_form_momentum
from llrr.robot import load_robot, paper_robot
from robot_helpers import UR10E

JOINT_TERMS = dict(coulomb=[1.0, 2.0, 0.5], offset=[0.1, -0.2, 0.3], armature=[0.1, 0.2, 0.05])


@pytest.fixture(scope="module")
def pair():
    rb = paper_robot()
    closed = RobotModel.from_parameters(rb.parameters, **JOINT_TERMS)
    chain = ChainModel.from_robot(rb, viscous=rb.parameters.viscous_friction, **JOINT_TERMS)
    rng = np.random.default_rng(1)
    states = [rng.uniform(-2, 2, (40, 3)), rng.uniform(-2, 2, (40, 3)), rng.uniform(-5, 5, (40, 3))]
    return closed, chain, states


def test_torque_and_mass_matrix_equal_the_closed_form(pair):
    closed, chain, (q, dq, ddq) = pair
    np.testing.assert_allclose(chain.torque(q, dq, ddq), closed.torque(q, dq, ddq), rtol=0, atol=1e-10)
    np.testing.assert_allclose(chain.mass_matrix(q), closed.mass_matrix(q), rtol=0, atol=1e-10)


def test_forward_dynamics_inverts_the_torque(pair):
    closed, chain, (q, dq, ddq) = pair
    np.testing.assert_allclose(chain.forward(q, dq, closed.torque(q, dq, ddq)), ddq, rtol=0, atol=1e-9)


def test_regressor_times_theta_is_the_torque(pair):
    closed, chain, (q, dq, ddq) = pair
    Y = chain.regressor(q, dq, ddq)
    np.testing.assert_allclose(np.einsum("kij,j->ki", Y, chain.theta), chain.torque(q, dq, ddq), rtol=0, atol=1e-10)
    assert Y.shape == (40, 3, chain.n_theta) and len(chain.theta_names) == chain.n_theta


@njit
def _chain_momentum(dyn, q, dq, M, p, b):
    momentum_terms_vc_into(dyn, q, dq, dq, M, p, b)


@njit
def _closed_momentum(chi, jp, q, dq, M, p, b):
    closed_form_momentum(chi, jp, q, dq, dq, M, p, b)


@pytest.mark.slow
def test_momentum_terms_equal_the_closed_form(pair):
    closed, chain, (q, dq, _) = pair
    dyn, (chi, jp) = chain.dyn(), closed.kernel_arrays()
    a = [np.empty((3, 3)), np.empty(3), np.empty(3)]
    b = [np.empty((3, 3)), np.empty(3), np.empty(3)]
    for k in range(q.shape[0]):
        _chain_momentum(dyn, q[k], dq[k], *a)
        _closed_momentum(chi, jp, q[k], dq[k], *b)
        for x, y in zip(a, b):
            np.testing.assert_allclose(x, y, rtol=0, atol=1e-10)


def test_theta_round_trip_and_dict_round_trip():
    rb = load_robot("exo4")
    m = ChainModel.from_robot(rb, armature=0.05, coulomb=1.0)
    th = m.theta * 1.1
    m2 = m.with_theta(th)
    np.testing.assert_allclose(m2.theta, th, rtol=1e-12, atol=1e-12)
    m3 = ChainModel.from_dict(m2.to_dict(), rb)
    np.testing.assert_allclose(m3.theta, th, rtol=1e-12, atol=1e-12)


def test_a_model_of_another_robot_is_refused():
    m = ChainModel.from_robot(load_robot("exo4"))
    with pytest.raises(ModelError, match="made for robot 'exo4'"):
        ChainModel.from_dict(m.to_dict(), paper_robot())


def test_joint_terms_are_checked_per_joint():
    with pytest.raises(ModelError, match=r"coulomb\[2\] \(knee\)"):
        ChainModel.from_robot(load_robot("exo4"), coulomb=[0.0, 0.0, -1.0, 0.0])


@njit
def _fused(parent, geo, theta, g, q, dq, ws, M, p, ct, G):
    CK.momentum_terms_into(parent, geo, theta, g, q, dq, ws, M, p, ct, G)


@pytest.mark.parametrize("which", ["exo4", "ur10e"])
def test_fused_momentum_terms_equal_the_three_passes(which):
    """chain_kernels.momentum_terms_into (one rotation pass, G from the CRBA's composites) against crba_into,
    momentum_into and gravity_into, on random states."""

    if which == "ur10e":
        if not UR10E.is_file():
            pytest.skip(f"the UR10e URDF is not at {UR10E}")
        from llrr.robot import robot_from_urdf

        b = ChainModel.from_robot(robot_from_urdf(UR10E)).backend
    else:
        b = ChainModel.from_robot(load_robot("exo4"), 1.68, 66.0).backend
    parent, geo, theta, g = b.kernel_arrays()
    n = b.n
    rng = np.random.default_rng(5)
    ws = np.empty((n, CK.WS))
    for _ in range(20):
        q, dq = rng.uniform(-np.pi, np.pi, n), rng.uniform(-3, 3, n)
        got = [np.empty((n, n)), np.empty(n), np.empty(n), np.empty(n)]
        _fused(parent, geo, theta, g, q, dq, ws, *got)
        np.testing.assert_allclose(got[0], b.mass_matrix(q), rtol=0, atol=1e-12)
        p, ct = b.momentum(q, dq)
        np.testing.assert_allclose(got[1], p, rtol=0, atol=1e-12)
        np.testing.assert_allclose(got[2], ct, rtol=0, atol=1e-12)
        np.testing.assert_allclose(got[3], b.gravity(q), rtol=0, atol=1e-11)
        assert np.max(np.abs(got[3])) > 1.0
