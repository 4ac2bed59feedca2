"""The n-joint closed loop's throughput: llrr's compiled plant and MuJoCo on the same chain (docs/benchmarks.md).

    python benchmarks/chain_plant.py                  # UR10e (../shared/datasets/ur10e), else exo4; JSON
    python benchmarks/chain_plant.py --robot exo4 --substeps 2 --seconds 20

Noise-free closed loop at the robot's 1 kHz (computed torque on a ±20 % controller model, saturation, armature
0.02 kg m², viscous friction, tanh Coulomb 0.5 N m per joint), ``--seconds`` of simulated time, best of
``--repeat`` after compilation, as samples per second of wall-clock time and of CPU time (the loop's cost on a
shared machine; ``load_average_1min`` says how shared).  ``forward_dynamics_ns_per_call_cpu``: one ABA of the
plant (``aba_into``, its sin/cos included), ``controller_rnea_ns_per_call_cpu``: the controller's RNEA, each
over the run's states in a compiled loop; a sample costs four of the first and one of the second.  ``compiled_loop``: the compiled kernel alone
(``chain_loop_kernel``, the desired trajectory and torque profile evaluated beforehand, as in a simulation); ``compiled_end_to_end``:
``CompiledChainPlant._run`` with that evaluation; ``mujoco``: the same loop with MuJoCo's RK4 as the plant
(one Python-level step per sample: the compiled controller, ``mj_forward``, ``mj_RungeKutta``, the Coulomb law
as a Python ``mjcb_passive`` at each stage).  ``mujoco_frictionless``: the same without the callback.
"""

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

from llrr.backends import chain_kernels as CK
from llrr.simulation.chain_plant import (NOISE_ROWS, WORK_ROWS, ABA_WS, ChainScenario, CompiledChainPlant,
                                         MujocoChainPlant, _ctl, _initial_state, _record, aba_batch,
                                         chain_loop_kernel, z_dyn)

ROOT = Path(__file__).resolve().parents[1]
UR10E = [p / "shared" / "datasets" / "ur10e" / "urdf" / "ur10e.urdf" for p in (ROOT.parent, ROOT.parents[1])]


def _best(fn, repeat):
    """Best wall-clock and best CPU (process) time of ``repeat`` calls after a warm-up call [s]: on a shared
    machine the CPU time is what the loop costs, the wall time what this run of it took."""
    fn()  # compile / warm up
    wall = cpu = float("inf")
    for _ in range(repeat):
        t0, c0 = time.perf_counter(), time.process_time()
        fn()
        wall = min(wall, time.perf_counter() - t0)
        cpu = min(cpu, time.process_time() - c0)
    return wall, cpu


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--robot", default=None, help="name or path (default: the UR10e URDF, else exo4)")
    ap.add_argument("--substeps", type=int, default=1)
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--mujoco-seconds", type=float, default=2.0)
    a = ap.parse_args(argv)
    robot = a.robot or next((str(p) for p in UR10E if p.is_file()), "exo4")
    common = dict(robot=robot, snr_db=None, substeps=a.substeps, armature=0.02, coulomb_nm=0.5,
                  coulomb_velocity_rad_s=0.05)
    plan = ChainScenario(duration_s=a.seconds, **common).build()
    n, N = plan.n, plan.n_samples
    z = np.zeros(n)
    noise = np.zeros((NOISE_ROWS, N, n))
    rec = _record(plan)
    ctl = _ctl(plan, z, z)
    zd_p, zd_c = z_dyn(plan.plant), z_dyn(plan.controller)
    aw, work = np.zeros((n, ABA_WS)), np.zeros((WORK_ROWS, n))

    def kernel():
        chain_loop_kernel(0, N, plan.dt, a.substeps, zd_p, zd_c, ctl, noise, _initial_state(plan), rec, aw, work)

    t_kernel = _best(kernel, a.repeat)
    # per call, in a compiled loop over the states of the run just made (sin and cos of q included)
    states = (rec[0], rec[1], rec[4])  # q_true, dq_true, tau_a
    out, sc = np.empty_like(rec[0]), np.zeros((2, n))
    t_aba = _best(lambda: aba_batch(zd_p, *states, out, aw, sc), a.repeat)
    t_rnea = _best(lambda: CK.rnea_z_batch(zd_c[0], zd_c[1], zd_c[2], *states, zd_c[4], sc, out), a.repeat)
    t_e2e = _best(lambda: CompiledChainPlant()._run(plan, noise, z, z, None), a.repeat)
    mplan = ChainScenario(duration_s=a.mujoco_seconds, **common).build()
    mfree = ChainScenario(duration_s=a.mujoco_seconds, **{**common, "coulomb_nm": 0.0}).build()
    mnoise = np.zeros((NOISE_ROWS, mplan.n_samples, n))
    t_mj = _best(lambda: MujocoChainPlant()._run(mplan, mnoise, z, z, None), max(1, a.repeat // 2))
    t_mj0 = _best(lambda: MujocoChainPlant()._run(mfree, mnoise, z, z, None), max(1, a.repeat // 2))
    out = {"robot": plan.robot.name, "joints": n, "sample_rate_hz": 1.0 / plan.dt, "rk4_substeps": a.substeps,
           "forward_dynamics_ns_per_call_cpu": t_aba[1] / N * 1e9, "controller_rnea_ns_per_call_cpu": t_rnea[1] / N * 1e9}
    for key, (wall, cpu), samples in (("compiled_loop", t_kernel, N), ("compiled_end_to_end", t_e2e, N),
                                      ("mujoco", t_mj, mplan.n_samples),
                                      ("mujoco_frictionless", t_mj0, mfree.n_samples)):
        out[f"{key}_samples_per_s"] = samples / wall
        out[f"{key}_samples_per_cpu_s"] = samples / cpu
    out["load_average_1min"] = os.getloadavg()[0]
    out["python"] = sys.version.split()[0]
    print(json.dumps(out, indent=1))
    return out


if __name__ == "__main__":
    main()
