"""Wall time of the paper robot's batch calibration (docs/benchmarks.md, "The paper robot's batch calibration").

The default calibration scenario (eq. 28, 30 s at 1 kHz, 40 dB, Table 2 subject with +20 % BSIP error), simulated
once, then calibrated by :class:`llrr.estimators.batch_calibration.BatchCalibrator` with its defaults (friction,
the physical-consistency projection, standard errors).  Best and median of --repeat runs after one warm-up run
(numba's cache load, cvxpy's first problem).  Formerly a timed unit test (``< 1 s``), which a loaded machine failed.

Run:  python benchmarks/batch_calibration.py [--repeat 5]
"""

from __future__ import annotations

import argparse
import os
import statistics
import time

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

from llrr.estimators.batch_calibration import BatchCalibrator  # noqa: E402
from llrr.simulation import load_scenario, simulate  # noqa: E402
from llrr.workflows import nominal_parameters  # noqa: E402
from llrr.model import RobotModel  # noqa: E402


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=5)
    a = ap.parse_args(argv)
    rec = simulate(load_scenario("calibration"))
    p, _ = nominal_parameters(rec, None, None, False)
    cal = BatchCalibrator(RobotModel.from_parameters(p), rec.sample_period, lengths=p.lengths, gravity=p.gravity)
    cal.run(rec)  # warm-up
    times = []
    for _ in range(a.repeat):
        t = time.perf_counter()
        cal.run(rec)
        times.append(time.perf_counter() - t)
    dur = rec.time[-1] - rec.time[0]
    print(f"batch calibration of {dur:.0f} s at {1 / rec.sample_period:.0f} Hz: best {min(times):.3f} s, median "
          f"{statistics.median(times):.3f} s over {a.repeat} runs (load average {os.getloadavg()[0]:.1f})")


if __name__ == "__main__":
    main()
