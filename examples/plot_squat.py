"""Simulate a squat with llrr and plot it (the figure in the README).

    python examples/plot_squat.py docs/img/squat_simulation.png
"""

import sys

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from llrr.simulation import load_scenario, simulate

out = sys.argv[1] if len(sys.argv) > 1 else "squat_simulation.png"
sc = load_scenario("squat").with_overrides(duration=36.0)  # 3 of the 20 repetitions
rec = simulate(sc)
fig, ax = plt.subplots(3, 1, figsize=(9, 7), sharex=True)
names = ("hip", "knee", "ankle")
for j in range(3):
    ax[0].plot(rec.time, np.degrees(rec.q_d[:, j]), label=f"{names[j]} desired")
    ax[0].plot(rec.time, np.degrees(rec.q[:, j]), lw=0.5, alpha=0.6, label=f"{names[j]} measured (40 dB)")
    ax[1].plot(rec.time, rec.tau_a[:, j], lw=0.8, label=names[j])
    ax[2].plot(rec.time, rec.tau_int[:, j], lw=1.2, label=names[j])
ax[0].set_ylabel("joint angle [deg]")
ax[1].set_ylabel("actuator torque $\\tau_a$ [N m]")
ax[2].set_ylabel("subject torque $\\tau_{int}$ [N m]")
ax[2].set_xlabel("time [s]")
for a in ax:
    a.grid(alpha=0.3)
    a.legend(fontsize=7, ncol=3, loc="upper right")
fig.suptitle("llrr simulate --exercise squat (first 36 s): computed-torque control, +20 % BSIP model, 40 dB")
fig.tight_layout()
fig.savefig(out, dpi=90)
print("wrote", out)
