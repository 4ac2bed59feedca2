"""The paper robot's closed loop against MuJoCo's RK4 ``mj_step`` on the same chain, side by side in one run
(issue 19: "the planar3 closed loop stays at least 15x MuJoCo's RK4 mj_step"; docs/benchmarks.md).

    python benchmarks/planar3_vs_mujoco.py                 # 50 s squat, 7 interleaved rounds; one JSON object
    python benchmarks/planar3_vs_mujoco.py --seconds 20 --rounds 5

The same scenario for every row: the squat session (``load_scenario("squat")``), noise-free, ``--seconds`` of
simulated time at its 1 kHz; MuJoCo reads that scenario's true plant as MJCF (``mjcf_from_model``: the same links,
damping, armature, RK4 at the sample period, contacts off).

* ``llrr_simulate``: ``llrr.simulation.simulate(scenario)`` end to end (trajectory, controller, saturation, RK4
  plant, sensors, the Recording);
* ``llrr_loop``: the compiled closed loop alone (``llrr.simulation.plant.run_loop``);
* ``mujoco_mj_step``: ``mujoco.mj_step(m, d, nstep=N)``, MuJoCo's own C loop of N RK4 steps (no controller: the
  chain moves under gravity and damping; the cost of a step does not depend on the state without contacts): the
  fastest, fairest MuJoCo;
* ``mujoco_closed_loop``: llrr's MuJoCo plant (``run_mujoco``), one Python-level step per sample with the same
  compiled controller as the llrr loop, for context.

The rows are timed in turn, ``--rounds`` times, and the best of each kept (the machine is shared: interleaving
keeps a load change from favouring one row); ``cpu`` is process time, ``wall`` elapsed time.  ``ratio_*`` are
llrr's samples per second over ``mj_step``'s steps per second (CPU time).
"""

import argparse
import json
import os
import sys
import time

import numpy as np


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=50.0)
    ap.add_argument("--rounds", type=int, default=7)
    a = ap.parse_args(argv)
    import mujoco

    from llrr.simulation import load_scenario, simulate
    from llrr.simulation.mujoco_plant import mujoco_model, run_mujoco
    from llrr.simulation.plant import run_loop

    sc = load_scenario("squat").with_overrides(snr_db=None, duration=a.seconds)
    b = sc.build()
    N = b.n_samples
    substeps = b.scenario.plant.substeps
    z, z3 = np.zeros((N, 3)), np.zeros(3)
    m = mujoco_model(b)
    if mujoco.mjtIntegrator(m.opt.integrator) != mujoco.mjtIntegrator.mjINT_RK4:
        raise SystemExit("the scenario's MJCF is not RK4")
    d = mujoco.MjData(m)

    def mj_step():
        mujoco.mj_resetData(m, d)
        mujoco.mj_step(m, d, nstep=N * substeps)

    rows = {
        "llrr_simulate": lambda: simulate(b),
        "llrr_loop": lambda: run_loop(b, z, z, z3, z3, None),
        "mujoco_mj_step": mj_step,
        "mujoco_closed_loop": lambda: run_mujoco(b, z, z, z3, z3),
    }
    for fn in rows.values():  # compile, warm the caches
        fn()
    best = {k: [float("inf"), float("inf")] for k in rows}
    load = [os.getloadavg()[0]]
    for _ in range(a.rounds):
        for key, fn in rows.items():
            t0, c0 = time.perf_counter(), time.process_time()
            fn()
            w, c = time.perf_counter() - t0, time.process_time() - c0
            best[key][0] = min(best[key][0], w)
            best[key][1] = min(best[key][1], c)
        load.append(os.getloadavg()[0])
    out = {"scenario": "squat", "seconds": a.seconds, "samples": N, "mujoco_rk4_steps_per_sample": substeps,
           "mujoco": mujoco.__version__, "rounds": a.rounds,
           "mujoco_dof_frictionloss": m.dof_frictionloss.tolist(), "mujoco_dof_damping": m.dof_damping.tolist()}
    for key, (w, c) in best.items():
        out[f"{key}_per_s_wall"] = N / w
        out[f"{key}_per_s_cpu"] = N / c
    for key in ("llrr_simulate", "llrr_loop"):
        out[f"ratio_{key}_over_mj_step_cpu"] = out[f"{key}_per_s_cpu"] / out["mujoco_mj_step_per_s_cpu"]
        out[f"ratio_{key}_over_mj_step_wall"] = out[f"{key}_per_s_wall"] / out["mujoco_mj_step_per_s_wall"]
    out["load_average_1min"] = [round(x, 2) for x in load]
    out["python"] = sys.version.split()[0]
    print(json.dumps(out, indent=1))
    return out


if __name__ == "__main__":
    main()
