"""One hour at 1 kHz (3.6 million samples) through the streaming estimator.

    python benchmarks/long_stream.py [--method INDO] [--minutes 60]

A simulated 4-minute squat (20 repetitions, rest-to-rest, so it joins up with itself) is streamed
repeatedly with continuing timestamps through llrr.OnlineEstimator built from a calibration.
Reports the MAE of every 4-minute block (no drift: the blocks agree), the peak Python heap
growth (tracemalloc) and the per-step cost.
"""

import argparse
import json
import time
import tracemalloc

import numpy as np

from llrr.online import OnlineEstimator
from llrr.simulation import load_scenario, simulate
from llrr.workflows import calibrate_recording


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--method", default="INDO")
    ap.add_argument("--minutes", type=float, default=60.0)
    a = ap.parse_args()
    cal = calibrate_recording(simulate(load_scenario("calibration")))
    rec = simulate(load_scenario("squat"))
    o = OnlineEstimator.from_calibration(cal, method=a.method)
    n_block = rec.n_samples
    blocks = int(round(a.minutes * 60 / (n_block * rec.sample_period)))
    q, dq, tau, truth = rec.q, rec.dq, rec.tau_a, rec.tau_int
    period = n_block * rec.sample_period
    maes = []
    tracemalloc.start()
    t0 = time.perf_counter()
    base_mem = None
    for b in range(blocks):
        err = np.zeros(3)
        cnt = 0
        off = b * period
        for k in range(n_block):
            est, valid = o.step(q[k], dq[k], tau[k], off + rec.time[k])
            if valid:
                err += np.abs(est - truth[k])
                cnt += 1
        maes.append((err / cnt).tolist())
        if b == 0:
            base_mem = tracemalloc.get_traced_memory()[0]
    elapsed = time.perf_counter() - t0
    cur, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    maes = np.array(maes)
    print(json.dumps({
        "method": a.method,
        "samples": int(blocks * n_block),
        "hours": blocks * period / 3600,
        "step_us_including_error_bookkeeping": 1e6 * elapsed / (blocks * n_block),
        "mae_first_block": maes[0].tolist(),
        "mae_last_block": maes[-1].tolist(),
        "mae_max_relative_spread": float(np.max((maes.max(0) - maes.min(0)) / maes.mean(0))),
        "python_heap_growth_after_first_block_bytes": int(cur - base_mem),
        "python_heap_peak_bytes": int(peak),
    }, indent=1))


if __name__ == "__main__":
    main()
