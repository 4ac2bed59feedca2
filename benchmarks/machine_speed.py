"""How fast this machine is right now: one fixed compiled loop (docs/benchmarks.md).

    python benchmarks/machine_speed.py      # prints ns per iteration of the loop

The loop evaluates ``llrr.model.model_terms_into`` (M, C + G + friction) a million times; on the project's 2-core
machine it took 37 ns an iteration when the machine was quiet and up to 74 ns when another tenant loaded it
(2026-12-15).  Run it beside a benchmark to know which of the two the benchmark saw.
"""

import time

import numpy as np
from numba import njit

from llrr.model import model_terms_into
from llrr.simulation import load_scenario


@njit
def _loop(n, chi, jp):
    q = np.array([0.1, 0.2, 0.3])
    dq = np.array([0.1, 0.2, 0.3])
    M = np.empty((3, 3))
    h = np.empty(3)
    s = 0.0
    for _ in range(n):
        q[0] += 1e-6
        model_terms_into(chi, jp, q, dq, M, h)
        s += h[0] + M[0, 0]
    return s


if __name__ == "__main__":
    chi, jp = load_scenario("squat").build().true_model.kernel_arrays()
    _loop(10, chi, jp)
    best = float("inf")
    for _ in range(5):
        t0 = time.perf_counter()
        _loop(1_000_000, chi, jp)
        best = min(best, time.perf_counter() - t0)
    print(f"{best * 1e3:.1f} ns per iteration (best of 5)")
