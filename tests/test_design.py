import numpy as np
import pytest

import llrr
from llrr.design import (
    ExcitationProblem, InfeasibleLMIError, calibration_lmi, inertia_norm_bound, mdot_norm_bound, observer_lmi,
    optimise_excitation, stacked_condition_number,
)
from llrr.simulation import load_scenario
from llrr.simulation.trajectories import RangeOfMotion

pytest.importorskip("cvxpy")
pytest.importorskip("pymoo")

P = llrr.Parameters.table2()
CHI0 = llrr.base_parameters(P.with_bsip_uncertainty(0.2))
ROM = RangeOfMotion.normal().limits()


def test_paper_calibration_design_satisfies_eq26():
    d = calibration_lmi(alpha=1.0, K=0.0212, gamma=15.691)
    assert d.certificate.feasible and d.certificate.min_eigenvalue > 0
    # and the SDP finds a gamma with a larger margin, verified in numpy
    best = calibration_lmi(alpha=1.0, K=0.0212)
    assert best.certificate.min_eigenvalue >= d.certificate.min_eigenvalue - 1e-6
    assert np.linalg.eigvalsh(best.H()).min() == pytest.approx(best.certificate.min_eigenvalue)
    # closed form: H > 0 iff 0 < gamma < 2 alpha / k
    assert calibration_lmi(alpha=1.0, K=0.0212, gamma=2 / 0.0212 * 0.99).certificate.min_eigenvalue > 0
    with pytest.raises(InfeasibleLMIError, match=r"calibration LMI \(eq. 19\) infeasible: min eig\(H\) = -0.189 for "
                                                 r"alpha = 1.0, gamma = 95.28"):
        calibration_lmi(alpha=1.0, K=0.0212, gamma=2 / 0.0212 * 1.01)


def test_zeta_bounds_mdot_on_random_states():
    zeta = mdot_norm_bound(CHI0, ROM, dq_max=(2, 2, 2))
    rng = np.random.default_rng(3)
    h = 1e-6
    for _ in range(300):
        ang = np.array([rng.uniform(*ROM[0]), rng.uniform(*ROM[1]), rng.uniform(*ROM[2])])
        q = np.array([ang[0] - np.pi / 2, -ang[1], ang[2] + np.pi / 2])
        dq = rng.uniform(-2, 2, 3)
        Md = (llrr.inertia_matrix(CHI0, q + h * dq) - llrr.inertia_matrix(CHI0, q - h * dq)) / (2 * h)
        assert np.linalg.norm(Md, 2) <= zeta * (1 + 1e-6)
    # eq. 32's "30" is the bound of ||M_hat||, not of dM/dt (errata E9)
    assert inertia_norm_bound(CHI0, ROM) == pytest.approx(30.0, rel=0.02)


def test_observer_design_with_paper_x_is_certified():
    zeta = mdot_norm_bound(CHI0, ROM)
    d = observer_lmi(zeta, Y=1 / 0.0028)
    assert d.certificate.feasible
    assert np.linalg.eigvalsh(d.lmi_matrix()).min() >= 0
    assert d.theorem1_margin >= 0  # X + X^T - zeta X^T X >= Gamma (eq. 24 with ||Mdot|| <= zeta)
    # scalar closed form of the largest Gamma: (2 y - zeta) / y^2
    y = 1 / 0.0028
    assert d.Gamma[0, 0] == pytest.approx((2 * y - zeta) / y**2, rel=2e-3)
    # the paper's Gamma is feasible with its X
    assert observer_lmi(30.0, Y=1 / 0.0028, Gamma=0.9542e-3).certificate.feasible


def test_printed_y_cannot_satisfy_its_lmi():
    with pytest.raises(InfeasibleLMIError, match=r"zeta = 30 \(need Y >= zeta/2 = 15; min eig\(Y\) = 0.0028\)"):
        observer_lmi(30.0, Y=0.0028)


def test_observer_design_finds_y_for_a_gamma():
    d = observer_lmi(20.0, Y=None, Gamma=1e-3)
    assert d.certificate.feasible and np.linalg.eigvalsh(d.Y).min() >= 10.0 - 1e-6


def test_ga_toy_problem_with_known_optimum():
    # toy: one joint, regressor [q, dq / w0]: kappa = 1 exactly at f = f0 = 0.1 Hz over a whole period
    from llrr.design.excitation import ExcitationProblem

    class Toy(ExcitationProblem):
        def evaluate(self, x):
            f = x[6]
            w = 2 * np.pi * f
            t = self.t
            A = np.stack([np.sin(w * t), np.cos(w * t) * w / (2 * np.pi * 0.1)], axis=1)
            s = np.linalg.svd(A, compute_uv=False)
            return float(np.log10(s[0] / s[-1])), -1.0

    prob = Toy(duration=10.0, rate_hz=50.0, max_frequency_hz=0.3, min_frequency_hz=0.02)
    r = optimise_excitation(prob, seed=0, n_gen=30, pop_size=40)
    assert r.x[6] == pytest.approx(0.1, abs=0.01)
    assert r.kappa < 1.1


def test_ga_beats_eq28_within_eq28_envelope_and_is_seeded():
    rom = load_scenario("calibration").range_of_motion()
    prob = ExcitationProblem(rom=rom, max_frequency_hz=0.2316)
    a = optimise_excitation(prob, seed=0, n_gen=20, pop_size=50)
    b = optimise_excitation(prob, seed=0, n_gen=20, pop_size=50)
    np.testing.assert_array_equal(a.x, b.x)
    assert a.rom_violation_deg <= 0
    assert a.kappa <= a.kappa_eq28["hz"]
    assert a.kappa == pytest.approx(stacked_condition_number(a.trajectory, rate_hz=prob.rate_hz), rel=1e-9)


def test_ga_within_normal_rom_and_frequency_cap():
    prob = ExcitationProblem()  # normal ROM, 0.2 Hz
    r = optimise_excitation(prob, seed=1, n_gen=15, pop_size=40)
    t = np.arange(0, 30, 0.01)
    q, _, _ = r.trajectory.evaluate(t)
    RangeOfMotion.normal().check(q, np.radians(90.0), t)
    assert r.trajectory.max_frequency_hz() <= 0.2 + 1e-12
    np.testing.assert_allclose(q[0], np.radians([0, -90, 90]), atol=1e-12)  # starts at q0
    assert r.kappa < r.kappa_eq28["rad_s"]
