import numpy as np
import pytest

import llrr
from llrr import Parameters, ParameterError, SubjectRangeError

# published base parameters, eqs. 29 and 30
CHI_29 = np.array([10.0418, 148.1905, 3.8831, 3.2052, 74.6331, 0.5343, 0.7208, 0.6976, 16.2432])
CHI_30 = np.array([12.83, 189.216, 5.0249, 4.0885, 95.2003, 0.7621, 1.0379, 1.0045, 23.3902])


def test_table2_reproduces_eq29_per_parameter():
    chi = llrr.base_parameters(Parameters.table2())
    np.testing.assert_allclose(chi, CHI_29, rtol=1e-3)


def test_twenty_percent_uncertainty_reproduces_eq30_per_parameter():
    chi = llrr.base_parameters(Parameters.table2().with_bsip_uncertainty(0.2))
    np.testing.assert_allclose(chi, CHI_30, rtol=1e-3)


def test_eq30_base_parameter_errors_are_28_to_44_percent():
    # errata E4: a 20 % BSIP error is not a 20 % base-parameter error, in llrr's model ...
    rel = llrr.base_parameters(Parameters.table2().with_bsip_uncertainty(0.2)) / llrr.base_parameters(Parameters.table2()) - 1
    assert round(100 * rel.min()) == 28 and round(100 * rel.max()) == 44
    # ... as in the paper's eqs. 29 and 30
    np.testing.assert_allclose(rel, CHI_30 / CHI_29 - 1, atol=1e-3)
    # 1.2 on each BSIP: m b terms grow by 1.44, inertia (m b^2 and I) terms by up to 1.2^3
    assert rel.max() < 1.2**3 - 1 + 1e-12


def test_table2_values_are_the_published_ones():
    p = Parameters.table2()
    np.testing.assert_array_equal(p.lengths, [0.4209, 0.4349, 0.2301])
    np.testing.assert_array_equal(p.masses, [29.8525, 12.4275, 11.9975])
    np.testing.assert_array_equal(p.com, [0.1622, 0.193, 0.1382])
    np.testing.assert_array_equal(p.inertia, [1.047, 0.6171, 0.3053])
    np.testing.assert_array_equal(p.viscous_friction, [100, 100, 60])
    np.testing.assert_array_equal(p.saturation, [768.458, 371.377, 102.689])
    assert p.gravity == 9.8


def test_from_subject_matches_table2_where_the_table_is_self_consistent():
    p = Parameters.from_subject(1.75, 75.0)
    t = Parameters.table2()
    np.testing.assert_allclose(p.lengths, t.lengths, atol=6e-5)
    np.testing.assert_allclose(p.masses, t.masses, atol=6e-5)
    np.testing.assert_allclose(p.com[:2], t.com[:2], atol=6e-5)
    np.testing.assert_allclose(p.inertia[:2], t.inertia[:2], rtol=1e-3)
    # b3: the labelled 42.14 % of l3 (errata E2) ...
    assert p.com[2] == pytest.approx(0.4214 * 0.2301 * 1.75 / 1.75, rel=1e-3)
    # ... and the tabulated 0.1382 m when the fraction is overridden
    q = Parameters.from_subject(1.75, 75.0, com_fractions=(None, None, 0.1382 / 0.2301))
    assert q.com[2] == pytest.approx(0.1382, abs=1e-4)
    np.testing.assert_allclose(llrr.base_parameters(q), CHI_29, rtol=2e-3)


def test_from_subject_scales_with_the_subject():
    small = Parameters.from_subject(1.50, 50.0)
    big = Parameters.from_subject(1.85, 85.0)
    assert np.all(small.lengths < big.lengths)
    assert np.all(small.masses < big.masses)
    np.testing.assert_allclose(big.masses - np.array(llrr.parameters.ROBOT_LINK_MASSES), np.array([0.1447, 0.0457, 0.0133]) * 85)


def test_segment_override_for_a_prosthesis():
    p = Parameters.from_subject(1.75, 75.0, segment_masses=(None, 1.2, 0.5))
    t = Parameters.from_subject(1.75, 75.0)
    assert p.masses[0] == t.masses[0]
    assert p.masses[1] == pytest.approx(9.0 + 1.2)
    assert p.masses[2] == pytest.approx(11.0 + 0.5)


@pytest.mark.parametrize("height,mass,match", [
    (1.30, 60, r"height = 1.3 m: the robot is built for 1.44-1.85 m \(allow_out_of_range=True"),
    (1.95, 60, r"height = 1.95 m: the robot is built for 1.44-1.85 m \(allow_out_of_range=True"),
    (1.70, 95, r"mass = 95 kg: the robot is built for up to 85.0 kg \(allow_out_of_range=True"),
])
def test_subject_out_of_range_is_refused(height, mass, match):
    with pytest.raises(SubjectRangeError, match=match):
        Parameters.from_subject(height, mass)
    Parameters.from_subject(height, mass, allow_out_of_range=True)


def test_bad_parameters_name_the_field():
    t = Parameters.table2()
    with pytest.raises(ParameterError, match=r"masses\[1\] \(knee\) = -1.0"):
        t.replace(masses=(1.0, -1.0, 1.0))
    with pytest.raises(ParameterError, match=r"lengths: expected shape \(3,\)"):
        t.replace(lengths=(1.0, 2.0))
    with pytest.raises(ParameterError, match=r"com\[2\] \(ankle\) = nan: must be finite"):
        t.replace(com=(0.1, 0.1, float("nan")))
    with pytest.raises(ParameterError, match=r"gravity = inf: must be a finite number >= 0"):
        t.replace(gravity=float("inf"))
    with pytest.raises(ParameterError, match="height = nan"):
        Parameters.from_subject(float("nan"), 70)


def test_parameters_are_immutable():
    import dataclasses

    p = Parameters.table2()
    with pytest.raises(ValueError, match="assignment destination is read-only"):
        p.masses[0] = 3.0
    with pytest.raises(dataclasses.FrozenInstanceError, match="cannot assign to field 'gravity'"):
        p.gravity = 1.0
    assert p == Parameters.table2() and p.masses[0] == 29.8525 and p.gravity == 9.8


def test_random_uncertainty_is_seeded_and_independent():
    p = Parameters.table2()
    a = p.with_random_bsip_uncertainty(0.2, np.random.default_rng(1))
    b = p.with_random_bsip_uncertainty(0.2, np.random.default_rng(1))
    c = p.with_random_bsip_uncertainty(0.2, np.random.default_rng(2))
    assert a == b and a != c
    ratios = np.concatenate([a.masses / p.masses, a.com / p.com, a.inertia / p.inertia])
    assert np.all(np.abs(ratios - 1) <= 0.2) and len(np.unique(np.round(ratios, 12))) == 9


def test_roundtrip_dict():
    p = Parameters.from_subject(1.6, 60)
    assert Parameters.from_dict(p.to_dict()) == p
    with pytest.raises(ParameterError, match=r"unknown parameter field\(s\) \['colour'\]; known: \['com', "):
        Parameters.from_dict({**p.to_dict(), "colour": 1})
