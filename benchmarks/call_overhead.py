"""What an array argument of a compiled per-sample call costs (the closed-loop regression, docs/benchmarks.md).

Two numba functions with the same body (one trajectory and interaction-torque evaluation), one taking 35
arguments (31 arrays, the former ``sense_control_step``) and one taking 11, each called once a sample from a
compiled loop of 200,000 samples.

Run:  python benchmarks/call_overhead.py
"""

import numpy as np
from numba import njit

from llrr.benchmark import _best
from llrr.simulation import load_scenario
from llrr.simulation.interaction import profile_eval_into
from llrr.simulation.trajectories import sos_eval_into


@njit
def _body_wide(k, dt, tr_off, tr_amp, tr_om, tr_ph, seg, a7, a8, a9, a10, a11, a12, c13, a14, a15, a16, a17, a18,
               c19, a20, a21, a22, a23, a24, a25, a26, a27, tau_int, qd, dqd, ddqd, a32, a33, a34):
    t = k * dt
    sos_eval_into(tr_off, tr_amp, tr_om, tr_ph, t, qd[k], dqd[k], ddqd[k])
    profile_eval_into(seg, t, tau_int[k])


@njit
def _loop_wide(n, dt, tr_off, tr_amp, tr_om, tr_ph, seg, x, X, tau_int, qd, dqd, ddqd):
    for k in range(n):
        _body_wide(k, dt, tr_off, tr_amp, tr_om, tr_ph, seg, x, x, x, x, x, x, 0, X, X, x, x, x, 0, x, x, x, X, X,
                   X, X, X, tau_int, qd, dqd, ddqd, x, x, x)


@njit
def _body_narrow(k, dt, tr_off, tr_amp, tr_om, tr_ph, seg, qd, dqd, ddqd, tau_int):
    t = k * dt
    sos_eval_into(tr_off, tr_amp, tr_om, tr_ph, t, qd[k], dqd[k], ddqd[k])
    profile_eval_into(seg, t, tau_int[k])


@njit
def _loop_narrow(n, dt, tr_off, tr_amp, tr_om, tr_ph, seg, qd, dqd, ddqd, tau_int):
    for k in range(n):
        _body_narrow(k, dt, tr_off, tr_amp, tr_om, tr_ph, seg, qd, dqd, ddqd, tau_int)


def main(n=200_000, repeat=5):
    b = load_scenario("squat").build()
    tr, seg = b.trajectory, b.interaction.segments
    out = [np.zeros((n, 3)) for _ in range(4)]
    x, X = np.zeros(3), np.zeros((n, 3))

    wide = 1e9 / n * _best(lambda: _loop_wide(n, b.dt, tr.offset, tr.amplitude, tr.omega, tr.phase, seg, x, X, *out),
                           repeat)
    narrow = 1e9 / n * _best(lambda: _loop_narrow(n, b.dt, tr.offset, tr.amplitude, tr.omega, tr.phase, seg, *out),
                             repeat)
    print(f"35 arguments (31 arrays): {wide:.0f} ns a call;  11 arguments (9 arrays): {narrow:.0f} ns a call")


if __name__ == "__main__":
    main()
