"""Wall time of an n-joint batch calibration (docs/benchmarks.md, "n-joint batch calibration").

A 60 s, 1 kHz calibration log of the six-joint UR10e (its URDF from the shared data set; exo4 when it is absent,
or with --robot), synthesised without any llrr simulator as in tests/chain_data.py (seeded Fourier trajectory,
a true model with links scaled by 1 +- 20 % and nonzero joint terms, white noise at --snr dB on q, dq and tau_a),
calibrated by :class:`llrr.estimators.chain_calibration.ChainCalibrator` with its defaults (all groups, the
physical-consistency test).  Reports the best and median of --repeat runs after one warm-up run (numba's compiled
kernels are cached on disk; cvxpy's first problem is slower), with the time of each stage of the last run.

Run:  python benchmarks/chain_calibration.py [--robot exo4|PATH] [--duration 60] [--snr 60] [--repeat 5]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import numpy as np

_ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(_ROOT / "tests"))  # the synthetic-log helpers of the tests (no llrr simulator)

from chain_data import synthetic_log, true_model  # noqa: E402

from llrr.chain_model import ChainModel  # noqa: E402
from llrr.estimators import chain_calibration as CC  # noqa: E402
from llrr.robot import load_robot  # noqa: E402

UR10E = next((c for c in (p / "shared" / "datasets" / "ur10e" / "urdf" / "ur10e.urdf"
                          for p in (_ROOT.parent, _ROOT.parents[1])) if c.is_file()), None)


def _stages(cal, rec):
    """Seconds of each stage of one run (the same calls as ChainCalibrator.run, timed apart)."""
    out = {}
    t = time.perf_counter()
    q, dq, tau = cal._signals(rec)
    m = cal.nominal
    t1 = time.perf_counter()
    m.backend.momentum_regressor(q, dq)
    out["momentum regressors"] = time.perf_counter() - t1
    t1 = time.perf_counter()
    cal._rows(q, dq, tau)
    out["rows: regressors + filter + decimation"] = time.perf_counter() - t1
    t1 = time.perf_counter()
    CC.realise(m.backend, m.beta)
    out["consistency SDP (one)"] = time.perf_counter() - t1
    out["total of the stages timed"] = time.perf_counter() - t
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--robot", default=None, help="robot name or URDF path (default UR10e, else exo4)")
    ap.add_argument("--duration", type=float, default=60.0)
    ap.add_argument("--snr", type=float, default=60.0)
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--seed", type=int, default=1)
    a = ap.parse_args(argv)
    robot = load_robot(a.robot or (UR10E if UR10E is not None else "exo4"))
    true = true_model(robot, np.random.default_rng(a.seed))
    rec = synthetic_log(robot, true, seed=a.seed + 1, snr_db=a.snr, duration=a.duration)
    nominal = ChainModel.from_robot(robot)
    t = time.perf_counter()
    cal = CC.ChainCalibrator(nominal, 1e-3, torque_timing="sample")
    setup = time.perf_counter() - t
    cal.run(rec)  # warm-up
    times = []
    for _ in range(a.repeat):
        t = time.perf_counter()
        res = cal.run(rec)
        times.append(time.perf_counter() - t)
    print(f"robot {robot.name} ({robot.n} joints, {nominal.backend.n_base} base parameters, {len(cal.fitted)} "
          f"fitted), {rec.n_samples} samples ({a.duration:g} s at 1 kHz), SNR {a.snr:g} dB")
    print(f"calibrator set-up (structural identifiability): {setup:.3f} s")
    print(f"calibration: best {min(times):.2f} s, median {statistics.median(times):.2f} s of {a.repeat} "
          f"(condition number {res.condition_number:.3g}, consistent fit: {res.consistency.get('consistent_fit')})")
    for k, v in _stages(cal, rec).items():
        print(f"  {k}: {v:.3f} s")


if __name__ == "__main__":
    main()
