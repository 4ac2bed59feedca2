"""llrr._jit.loop_jit: the per-sample loops compiled without numba's reference counting give the numbers
the reference-counted compilation gives."""

import importlib

import numpy as np
import pytest
from numba import njit

from llrr._jit import NRT_FREE
from llrr.estimators import registry
from llrr.simulation import Scenario, load_scenario, simulate


def test_this_numba_compiles_the_loops_without_reference_counting():
    assert NRT_FREE  # numba >= 0.59 has the target option; False would mean the slow fallback


@pytest.mark.slow
def test_closed_loop_and_observer_loops_match_the_reference_counted_compilation(monkeypatch):
    simulate_module = importlib.import_module("llrr.simulation.simulate")
    sc = load_scenario("squat").with_overrides(duration=3.0)
    d = sc.model_dump()
    d["plant"] = {**d["plant"], "coulomb_nm": [0.3, 0.2, 0.1]}  # the stick-slip path too
    sc = Scenario.from_dict(d)
    fast = simulate(sc)
    ref_kernel = njit(nogil=True)(simulate_module.closed_loop_kernel.py_func)
    monkeypatch.setattr(simulate_module, "closed_loop_kernel", ref_kernel)
    slow = simulate(sc)
    for name in ("q", "dq", "tau_a", "q_true", "tau_int", "ddq_true"):
        np.testing.assert_array_equal(getattr(fast, name), getattr(slow, name), err_msg=name)
    monkeypatch.undo()

    from llrr.estimators import kf

    model = sc.build().nominal_model.replace(coulomb=(0.3, 0.2, 0.1))
    e = registry.make_estimator("KF", model, 1e-3)
    a = e.run(fast).tau_int_hat
    monkeypatch.setattr(kf, "kf_batch", njit(kf.kf_batch.py_func))
    monkeypatch.setattr(type(e), "_batch", staticmethod(kf.kf_batch))
    b = e.run(fast).tau_int_hat
    np.testing.assert_array_equal(a, b)
