"""The compiled plant's non-idealities against analytic cases: stiction, Coulomb, armature, actuator lag."""

import numpy as np
import pytest

import llrr
from llrr.simulation import Scenario, load_scenario, simulate
from llrr.simulation.closed_loop import PLANT_SCRATCH, actuator_step, plant_step

P = llrr.Parameters.table2()
Q = np.array([-0.4, -0.9, 1.3])


def _step(model, fc, fs, q, dq, tau, n=200, dt=1e-3, v_stick=1e-4):
    chi, jp = model.replace(coulomb=(0.0, 0.0, 0.0)).kernel_arrays()
    q, dq = q.copy(), dq.copy()
    ddq = np.empty(3)
    ws = np.zeros((PLANT_SCRATCH, 3))
    for _ in range(n):
        plant_step(chi, jp, np.asarray(fc, float), np.asarray(fs, float), v_stick, 1, dt, q, dq, tau, ddq, ws,
                   False)
    return q, dq, ddq


@pytest.mark.slow
def test_joint_at_rest_sticks_below_breakaway_and_slides_above():
    model = llrr.RobotModel.from_parameters(P)
    G = llrr.gravity(model.chi, Q)
    fs = np.array([20.0, 10.0, 3.0])
    fc = np.array([15.0, 7.0, 2.0])
    # a push just below the breakaway level on every joint: the chain stays exactly where it is
    q, dq, _ = _step(model, fc, fs, Q, np.zeros(3), G + 0.95 * fs * np.array([1, -1, 1]))
    np.testing.assert_array_equal(q, Q)
    np.testing.assert_array_equal(dq, np.zeros(3))
    # just above on the knee only: the knee moves in the direction of the push
    tau = G + np.array([0.0, 1.05 * fs[1], 0.0])
    q, dq, _ = _step(model, fc, fs, Q, np.zeros(3), tau, n=50)
    assert dq[1] > 0 and q[1] > Q[1]


def test_sliding_joint_feels_kinetic_coulomb_level():
    """Free motion under a constant torque: initial acceleration = M^-1 (tau - C - G - F_v dq - F_c sign(dq))."""
    model = llrr.RobotModel.from_parameters(P)
    fc = np.array([15.0, 7.0, 2.0])
    dq0 = np.array([0.5, -0.4, 0.3])
    tau = llrr.gravity(model.chi, Q) + np.array([5.0, 2.0, -1.0])
    _, _, ddq = _step(model, fc, fc, Q, dq0, tau, n=1)
    expected = llrr.forward_dynamics(model.chi, P.viscous_friction, Q, dq0, tau - fc * np.sign(dq0))
    np.testing.assert_allclose(ddq, expected, rtol=1e-12)


def test_armature_adds_to_the_diagonal_of_the_inertia():
    arm = np.array([0.5, 0.3, 0.1])
    model = llrr.RobotModel.from_parameters(P, armature=arm)
    tau = np.array([30.0, -10.0, 4.0])
    _, _, ddq = _step(model, np.zeros(3), np.zeros(3), Q, np.zeros(3), tau, n=1)
    M = llrr.inertia_matrix(model.chi, Q) + np.diag(arm)
    G = llrr.gravity(model.chi, Q)
    np.testing.assert_allclose(ddq, np.linalg.solve(M, tau - G), rtol=1e-12)


def test_first_order_lag_matches_its_closed_form():
    T, dt = 0.01, 1e-3
    lag = np.full(3, np.exp(-dt / T))
    state = np.zeros(16)
    out = np.empty(3)
    actuator_step(lag, state, np.zeros(3), np.zeros(3), out)  # starts at the first command, 0
    ys = []
    for k in range(50):
        actuator_step(lag, state, np.ones(3), np.zeros(3), out)
        ys.append(out[0])
    t = dt * np.arange(1, 51)
    np.testing.assert_allclose(ys, 1 - np.exp(-t / T), rtol=1e-12)


def _scenario(**plant):
    d = load_scenario("squat").with_overrides(duration=30.0, snr_db=None).model_dump()
    d["plant"].update(plant)
    return Scenario.from_dict(d)


def test_friction_plant_tracks_and_sticks_at_reversals():
    rec = simulate(_scenario(coulomb_nm=(15.0, 7.0, 2.0), armature=(0.5, 0.3, 0.1), actuator_lag_s=(0.005,) * 3))
    err = np.degrees(np.abs(rec.q_true - rec.q_d).max(axis=0))
    assert err.max() < 15.0  # the controller does not know the friction, but it tracks
    stuck = (rec.dq_true == 0.0).mean(axis=0)
    assert 0.0 < stuck[0] < 0.3 and 0.0 < stuck[1] < 0.3
    # the recorded tau_a is the command; the plant received the lagged torque
    assert np.abs(rec.tau_a - rec.tau_a_true).max() > 0.1


def test_plant_config_refuses_breakaway_below_kinetic():
    with pytest.raises(llrr.simulation.ScenarioError, match="static_nm"):
        _scenario(coulomb_nm=(15.0, 7.0, 2.0), static_nm=(10.0, 7.0, 2.0))
