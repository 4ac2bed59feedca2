import numpy as np
import pytest
from scipy.integrate import solve_ivp

import llrr
from llrr import Parameters

import symbolic_model
from symbolic_model import evaluate


def random_states(rng, n):
    q = rng.uniform(-np.pi, np.pi, size=(n, 3))
    dq = rng.uniform(-3, 3, size=(n, 3))
    ddq = rng.uniform(-10, 10, size=(n, 3))
    return q, dq, ddq


FV = np.array(Parameters.table2().viscous_friction)

SUBJECTS = [
    Parameters.table2(),
    Parameters.table2().with_bsip_uncertainty(0.2),
    Parameters.from_subject(1.50, 48.0),
    Parameters.from_subject(1.84, 84.0, segment_masses=(None, 1.0, 0.4)),
]


@pytest.mark.parametrize("p", SUBJECTS)
def test_agrees_with_independent_symbolic_euler_lagrange(p, rng):
    chi = llrr.base_parameters(p)
    q, dq, _ = random_states(rng, 25)
    for k in range(len(q)):
        M_ref, C_ref, G_ref = evaluate(p, q[k], dq[k])
        np.testing.assert_allclose(llrr.inertia_matrix(chi, q[k]), M_ref, rtol=0, atol=1e-10)
        np.testing.assert_allclose(llrr.coriolis(chi, q[k], dq[k]), C_ref, rtol=0, atol=1e-10)
        np.testing.assert_allclose(llrr.gravity(chi, q[k]), G_ref, rtol=0, atol=1e-10)
    # and over a stack of states, with the energies (T + U from CoM positions, not from chi)
    q, dq, _ = random_states(rng, 2000)
    M_ref, C_ref, G_ref = evaluate(p, q, dq)
    np.testing.assert_allclose(llrr.inertia_matrix(chi, q), M_ref, rtol=0, atol=1e-10)
    np.testing.assert_allclose(llrr.coriolis(chi, q, dq), C_ref, rtol=0, atol=1e-10)
    np.testing.assert_allclose(llrr.gravity(chi, q), G_ref, rtol=0, atol=1e-10)
    np.testing.assert_allclose(llrr.kinetic_energy(chi, q, dq) + llrr.potential_energy(chi, q),
                               symbolic_model.energy(p, q, dq), rtol=0, atol=1e-10)


def test_regressor_times_chi_is_the_dynamics(rng):
    q, dq, ddq = random_states(rng, 2000)
    for p in SUBJECTS:
        chi = llrr.base_parameters(p)
        lhs = llrr.regressor(q, dq, ddq) @ chi
        rhs = (
            np.einsum("nij,nj->ni", llrr.inertia_matrix(chi, q), ddq)
            + llrr.coriolis(chi, q, dq)
            + llrr.gravity(chi, q)
        )
        np.testing.assert_allclose(lhs, rhs, rtol=0, atol=1e-10)


def test_regressor_is_the_linear_map_of_the_model(rng):
    # column j of W is the dynamics evaluated with chi = e_j (M, C, G linear in chi)
    q, dq, ddq = random_states(rng, 50)
    W = llrr.regressor(q, dq, ddq)
    for j in range(9):
        e = np.zeros(9)
        e[j] = 1
        col = np.einsum("nij,nj->ni", llrr.inertia_matrix(e, q), ddq) + llrr.coriolis(e, q, dq) + llrr.gravity(e, q)
        np.testing.assert_allclose(W[:, :, j], col, atol=1e-12)
    # block upper-triangular structure of eq. 16
    assert np.all(W[:, 1, :2] == 0) and np.all(W[:, 2, :5] == 0)


def test_single_state_and_stack_agree(rng):
    chi = llrr.base_parameters(Parameters.table2())
    q, dq, ddq = random_states(rng, 5)
    Ms = llrr.inertia_matrix(chi, q)
    for k in range(5):
        np.testing.assert_array_equal(llrr.inertia_matrix(chi, q[k]), Ms[k])
        np.testing.assert_array_equal(llrr.regressor(q[k], dq[k], ddq[k]), llrr.regressor(q, dq, ddq)[k])
    Cs, Gs = llrr.coriolis(chi, q, dq), llrr.gravity(chi, q)
    assert Ms.shape == (5, 3, 3) and Cs.shape == (5, 3) and Gs.shape == (5, 3)
    for k in range(5):
        np.testing.assert_array_equal(llrr.coriolis(chi, q[k], dq[k]), Cs[k])
        np.testing.assert_array_equal(llrr.gravity(chi, q[k]), Gs[k])
        np.testing.assert_array_equal(llrr.forward_dynamics(chi, FV, q[k], dq[k], ddq[k]),
                                      llrr.forward_dynamics(chi, FV, q, dq, ddq)[k])


def test_mass_matrix_symmetric_positive_definite(rng):
    q, _, _ = random_states(rng, 5000)
    for p in SUBJECTS:
        M = llrr.inertia_matrix(llrr.base_parameters(p), q)
        np.testing.assert_allclose(M, M.transpose(0, 2, 1), atol=0)
        assert np.linalg.eigvalsh(M).min() > 0


def test_mdot_minus_2c_is_skew_symmetric(rng):
    chi = llrr.base_parameters(Parameters.table2())
    q, dq, _ = random_states(rng, 200)
    h = 1e-6
    for k in range(len(q)):
        Mdot = (llrr.inertia_matrix(chi, q[k] + h * dq[k]) - llrr.inertia_matrix(chi, q[k] - h * dq[k])) / (2 * h)
        Cm = llrr.coriolis_matrix(chi, q[k], dq[k])
        np.testing.assert_allclose(Cm @ dq[k], llrr.coriolis(chi, q[k], dq[k]), atol=1e-10)
        S = Mdot - 2 * Cm
        np.testing.assert_allclose(S, -S.T, atol=1e-6)


def test_gravity_is_gradient_of_potential(rng):
    chi = llrr.base_parameters(Parameters.from_subject(1.6, 55))
    q, _, _ = random_states(rng, 100)
    h = 1e-6
    for j in range(3):
        e = np.zeros(3)
        e[j] = h
        dU = (llrr.potential_energy(chi, q + e) - llrr.potential_energy(chi, q - e)) / (2 * h)
        np.testing.assert_allclose(dU, llrr.gravity(chi, q)[:, j], atol=1e-7)


def test_forward_dynamics_inverts_inverse_dynamics(rng):
    p = Parameters.table2()
    chi = llrr.base_parameters(p)
    q, dq, ddq = random_states(rng, 500)
    tau = llrr.inverse_dynamics(chi, p.viscous_friction, q, dq, ddq)
    np.testing.assert_allclose(llrr.forward_dynamics(chi, p.viscous_friction, q, dq, tau), ddq, atol=1e-9)


def test_unactuated_frictionless_chain_conserves_energy():
    p = Parameters.table2()
    chi = llrr.base_parameters(p)
    zero = np.zeros(3)

    def f(t, x):
        return np.concatenate([x[3:], llrr.forward_dynamics(chi, zero, x[:3], x[3:], zero)])

    x0 = np.array([0.3, -0.4, 1.2, 0.5, -1.0, 2.0])
    sol = solve_ivp(f, (0, 5), x0, method="DOP853", rtol=1e-11, atol=1e-11, dense_output=False)
    E = llrr.kinetic_energy(chi, sol.y[:3].T, sol.y[3:].T) + llrr.potential_energy(chi, sol.y[:3].T)
    # the chain really moves (a swinging triple pendulum) ...
    assert np.ptp(sol.y[0]) > 0.5
    # ... and its energy is constant to integrator precision
    assert np.abs(E - E[0]).max() < 1e-6 * (np.abs(E).max() + 1)


@pytest.mark.parametrize("viscous", [(100.0, 100.0, 60.0), (3.0, 2.0, 0.5)], ids=["table2", "light"])
def test_friction_is_dissipative(viscous):
    """Errata E1: an unactuated chain with viscous friction loses mechanical energy at exactly the rate
    dq^T F_v dq (the power of llrr.friction), so E(0) - E(t) = int_0^t dq . friction(dq) dt."""
    p = Parameters.table2().replace(viscous_friction=viscous)
    chi = llrr.base_parameters(p)
    zero = np.zeros(3)

    def f(t, x):  # state: q, dq and the energy dissipated so far
        q, dq = x[:3], x[3:6]
        power = dq @ llrr.friction(p, dq)
        return np.concatenate([dq, llrr.forward_dynamics(chi, p.viscous_friction, q, dq, zero), [power]])

    x0 = np.array([0.3, -0.4, 1.2, 0.5, -1.0, 2.0, 0.0])
    sol = solve_ivp(f, (0, 5), x0, method="DOP853", rtol=1e-11, atol=1e-11)
    q, dq, dissipated = sol.y[:3].T, sol.y[3:6].T, sol.y[6]
    np.testing.assert_allclose(llrr.friction(p, dq), dq * np.array(viscous), rtol=1e-15)  # F_v dq, F_v diagonal
    E = llrr.kinetic_energy(chi, q, dq) + llrr.potential_energy(chi, q)
    drop = E[0] - E
    assert np.ptp(q[:, 0]) > 0.5  # it moves ...
    assert drop[-1] > 100.0  # ... and loses most of its energy (J)
    assert np.all(np.diff(E) < 0)  # never gaining any
    # observed 1e-12 J (Table 2) and 7e-10 J (light) against drops of 289 J and 176 J
    assert np.abs(drop - dissipated).max() < 1e-8 * drop[-1]


def test_bad_shapes_raise_clear_errors():
    chi = llrr.base_parameters(Parameters.table2())
    with pytest.raises(ValueError, match=r"chi: expected shape \(9,\)"):
        llrr.inertia_matrix(chi[:8], np.zeros(3))
    with pytest.raises(ValueError, match=r"q: expected shape \(3,\) or \(N, 3\)"):
        llrr.gravity(chi, np.zeros(4))
    with pytest.raises(ValueError, match="does not match"):
        llrr.coriolis(chi, np.zeros((4, 3)), np.zeros((5, 3)))


from hypothesis import given, settings, strategies as st

angles = st.floats(-2 * np.pi, 2 * np.pi, allow_nan=False)
rates = st.floats(-5.0, 5.0, allow_nan=False)


@settings(max_examples=300, deadline=None)
@given(
    height=st.floats(1.44, 1.85), mass=st.floats(30.0, 85.0),
    q=st.tuples(angles, angles, angles), dq=st.tuples(rates, rates, rates), ddq=st.tuples(rates, rates, rates),
)
def test_properties_for_any_subject_in_range(height, mass, q, dq, ddq):
    """For every subject the robot fits and every state: W chi = M ddq + C + G, M SPD, Mdot - 2C skew."""
    p = Parameters.from_subject(height, mass)
    chi = llrr.base_parameters(p)
    q, dq, ddq = np.array(q), np.array(dq), np.array(ddq)
    M = llrr.inertia_matrix(chi, q)
    lhs = llrr.regressor(q, dq, ddq) @ chi
    rhs = M @ ddq + llrr.coriolis(chi, q, dq) + llrr.gravity(chi, q)
    np.testing.assert_allclose(lhs, rhs, atol=1e-10)
    assert np.linalg.eigvalsh(M).min() > 0
    h = 1e-6
    Mdot = (llrr.inertia_matrix(chi, q + h * dq) - llrr.inertia_matrix(chi, q - h * dq)) / (2 * h)
    S = Mdot - 2 * llrr.coriolis_matrix(chi, q, dq)
    np.testing.assert_allclose(S, -S.T, atol=1e-5)


@pytest.mark.parametrize("cond", [1.0, 1e2, 1e4, 1e8])
def test_spd_solver_agrees_with_numpy_within_its_condition(cond, rng):
    """The adjugate solve of the 1 kHz loops against LAPACK: relative error a few cond * eps."""
    from llrr.dynamics import solve_spd3_into

    worst = 0.0
    for _ in range(200):
        Q, _ = np.linalg.qr(rng.standard_normal((3, 3)))
        lam = np.exp(rng.uniform(0.0, np.log(cond), 3)) * rng.uniform(0.1, 20.0)
        lam[0], lam[1] = lam.min(), lam.min() * cond  # exactly this condition number
        M = (Q * lam) @ Q.T
        M = 0.5 * (M + M.T)
        b = rng.standard_normal(3)
        x = np.empty(3)
        solve_spd3_into(M, b, x)
        ref = np.linalg.solve(M, b)
        worst = max(worst, np.linalg.norm(x - ref) / np.linalg.norm(ref))
    assert worst <= 50 * cond * np.finfo(float).eps


def test_sincos_step_agrees_with_the_library(rng):
    """The Runge-Kutta stages' sin/cos of x + d from those of x, against numpy, for small and large steps."""
    from llrr.dynamics import SINCOS_STEP_MAX, sincos_step

    x = rng.uniform(-4.0, 4.0, 5000)
    for scale in (1e-6, 1e-3, SINCOS_STEP_MAX, 1.0):  # the last beyond the series: the library again
        d = rng.uniform(-scale, scale, x.size)
        got = np.array([sincos_step(a, np.sin(a), np.cos(a), b) for a, b in zip(x, d)])
        np.testing.assert_allclose(got[:, 0], np.sin(x + d), rtol=0, atol=1e-15)
        np.testing.assert_allclose(got[:, 1], np.cos(x + d), rtol=0, atol=1e-15)


def test_spd_solver_gives_nan_for_a_matrix_that_is_not_positive_definite():
    """A non-physical model's M (two negative eigenvalues, det > 0) is not solved: NaN, which marks the
    estimate invalid, as the Cholesky factorisation always did."""
    from llrr.dynamics import solve_spd3_into

    x = np.empty(3)
    for M in (np.diag([-1.0, -1.0, 5.0]), np.diag([2.0, -1.0, -1.0]), -np.eye(3)):
        solve_spd3_into(M, np.ones(3), x)
        assert not np.all(np.isfinite(x)), M
