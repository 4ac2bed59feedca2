"""Closed-loop throughput of the smooth plant and of the stick-slip plant (docs/benchmarks.md).

    python benchmarks/closed_loop.py            # prints one JSON object

A 50 s squat session, noise-free (one pass of the compiled loop, ``llrr.simulation.plant.run_loop``),
best of 20 runs after compilation; "stick-slip": the same with Coulomb friction 0.3 N m at every joint (breakaway =
kinetic), the plant's stiction path.
"""

import json
import time

import numpy as np

from llrr.simulation import Scenario, load_scenario
from llrr.simulation.plant import run_loop


def throughput(coulomb_nm: float, repeat: int = 20) -> float:
    sc = load_scenario("squat").with_overrides(snr_db=None, duration=50.0)
    d = sc.model_dump()
    d["plant"] = {**d["plant"], "coulomb_nm": [coulomb_nm] * 3}
    b = Scenario.from_dict(d).build()
    n = b.n_samples
    z, z3 = np.zeros((n, 3)), np.zeros(3)
    run_loop(b, z, z, z3, z3, None)
    best = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        run_loop(b, z, z, z3, z3, None)
        best = min(best, time.perf_counter() - t0)
    return n / best


if __name__ == "__main__":
    print(json.dumps({"smooth_samples_per_s": throughput(0.0), "stick_slip_samples_per_s": throughput(0.3)},
                     indent=1))
