"""The n-joint whole model (llrr.chain_model) against the paper's closed form (RobotModel) and its own
identities."""

import numpy as np
import pytest
from numba import njit

from llrr.chain_model import ChainModel, momentum_terms_vc_into
from llrr.model import ModelError, RobotModel
from llrr.model import momentum_terms_vc_into as closed_form_momentum
from llrr.robot import load_robot, paper_robot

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
