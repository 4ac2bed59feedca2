"""The n-joint closed loop of two versions of llrr, paired: throughput alternated process by process, and the
records compared value for value (docs/benchmarks.md, "The n-joint closed loop").

    git archive 18aca1e src | tar -x -C /tmp/llrr-base          # the version to compare against
    python benchmarks/chain_plant_ab.py --base /tmp/llrr-base/src [--pairs 3] [--robots ur10e exo4 paper]

Each measurement is a fresh process (``PYTHONPATH`` = the version's ``src``; its own numba cache under
``$XDG_CACHE_HOME/llrr-ab-<version>``) that times ``CompiledChainPlant._run`` on the scenario of
``benchmarks/chain_plant.py`` (10 s, noise-free, armature 0.02, Coulomb 0.5 N m), best of 7 in CPU time, after
one warm-up; base and this tree alternate so that a change of the machine's load falls on both.  Then each
version simulates nine scenarios per robot (noise-free, 40 dB on q, dq, tau_a, 2 substeps with a 5 ms actuator
lag) and the largest differences of their records are printed.  ``ur10e`` is the URDF in
../shared/datasets/ur10e.
"""

import argparse
import hashlib
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
UR10E = next((str(p / "shared" / "datasets" / "ur10e" / "urdf" / "ur10e.urdf") for p in (ROOT.parent, ROOT.parents[1])
              if (p / "shared" / "datasets" / "ur10e" / "urdf" / "ur10e.urdf").is_file()), None)

_TIME = r"""
import json, sys, time, numpy as np
from llrr.simulation.chain_plant import NOISE_ROWS, ChainScenario, CompiledChainPlant
plan = ChainScenario(robot=sys.argv[1], duration_s=10.0, snr_db=None, substeps=1, armature=0.02, coulomb_nm=0.5,
                     coulomb_velocity_rad_s=0.05).build()
n, N = plan.n, plan.n_samples
z, noise = np.zeros(n), np.zeros((NOISE_ROWS, N, n))
run = lambda: CompiledChainPlant()._run(plan, noise, z, z, None)
run()
best = float("inf")
for _ in range(7):
    c = time.process_time(); run(); best = min(best, time.process_time() - c)
print(json.dumps(N / best))
"""

_RECORD = r"""
import sys, numpy as np
from llrr.simulation.chain_plant import ChainScenario, CompiledChainPlant
out = {}
for name in sys.argv[2:]:
    for i, kw in enumerate((dict(snr_db=None), dict(noisy_channels=["q", "dq", "tau_a"]),
                            dict(snr_db=None, substeps=2, actuator_lag_s=0.005))):
        sc = ChainScenario(robot=name, duration_s=10.0, seed=3, armature=0.02, coulomb_nm=0.5,
                           coulomb_velocity_rad_s=0.05, **kw)
        r = CompiledChainPlant().simulate(sc.build())
        for f in ("q_true", "dq_true", "tau_a", "ddq_true"):
            out[f"{i}|{name}|{f}"] = getattr(r, f)
np.savez(sys.argv[1], **out)
"""


def _run(src, code, *args):
    env = {**os.environ, "PYTHONPATH": str(src), "OPENBLAS_NUM_THREADS": "1",
           "XDG_CACHE_HOME": str(Path(os.environ.get("XDG_CACHE_HOME", tempfile.gettempdir())) /
                                 f"llrr-ab-{hashlib.md5(str(src).encode()).hexdigest()[:8]}")}
    return subprocess.run([sys.executable, "-c", code, *args], env=env, check=True, capture_output=True,
                          text=True).stdout


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--base", required=True, help="the other version's src folder")
    ap.add_argument("--pairs", type=int, default=3)
    ap.add_argument("--robots", nargs="+", default=["ur10e", "exo4", "paper"])
    a = ap.parse_args(argv)
    robots = [UR10E if r == "ur10e" else r for r in a.robots if r != "ur10e" or UR10E]
    versions = {"base": Path(a.base).resolve(), "this": ROOT / "src"}
    out = {"load_average_1min": [os.getloadavg()[0]]}
    for robot in robots:
        rows = {k: [] for k in versions}
        for _ in range(a.pairs):
            for key, src in versions.items():
                rows[key].append(round(float(_run(src, _TIME, robot)), 0))
        out[Path(robot).stem] = {"samples_per_cpu_s": rows}
    out["load_average_1min"].append(os.getloadavg()[0])
    import numpy as np

    with tempfile.TemporaryDirectory() as tmp:
        files = {}
        for key, src in versions.items():
            files[key] = Path(tmp) / f"{key}.npz"
            _run(src, _RECORD, str(files[key]), *robots)
        x, y = np.load(files["base"]), np.load(files["this"])
        worst = {}
        for k in x.files:
            field = k.split("|")[-1]
            worst[field] = max(worst.get(field, 0.0), float(np.abs(x[k] - y[k]).max()))
        out["max_abs_difference_of_records"] = worst
    print(json.dumps(out, indent=1))
    return out


if __name__ == "__main__":
    main()
