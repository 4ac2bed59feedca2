"""Figures 4, 6, 7, 9 and 10 from a :class:`StudyResult` (plotting only reads results).

Degrees appear here, at the edge (joint angles are plotted in degrees).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

__all__ = ["figure4", "figure_dynamics", "figure_estimates", "save_all_figures", "plot_estimate"]

JOINTS = ("hip", "knee", "ankle")
def _colors() -> dict:
    from ..estimators.registry import specs

    return {"true": "black", **{s.name: s.color for s in specs()}}


COLORS = _colors()


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _decimate(n, max_points=20000):
    return max(1, n // max_points)


def _stamp(fig, result):
    cfg = result.config
    fig.text(0.995, 0.005, f"llrr {result.to_dict()['llrr_version']} | seed {cfg.seed} | SNR {cfg.snr_db} dB | "
             f"BSIP +{100 * cfg.uncertainty:.0f} %", ha="right", va="bottom", fontsize=7, color="gray")


def figure4(result, path):
    """Fig. 4: relative error of each base parameter during the calibration phase [%]."""
    plt = _plt()
    cal = result.calibration
    fig, ax = plt.subplots(figsize=(8, 4.5))
    ref = cal.chi_true if cal.chi_true is not None else cal.chi_hat
    err = 100 * (cal.chi_history / ref - 1)
    for i in range(9):
        ax.plot(cal.time_history, err[:, i], lw=1.2, label=f"$\\chi_{{{i + 1}}}$")
    ax.axhspan(-2, 2, color="0.9", zorder=0, label="$\\pm$2 %")
    ax.set_xlabel("time [s]")
    ax.set_ylabel("parameter error $(\\hat\\chi - \\chi)/\\chi$ [%]")
    ax.set_ylim(-60, 60)
    ax.set_title("Calibration phase: base-parameter error (Fig. 4)")
    ax.legend(ncol=5, fontsize=8, loc="upper right")
    ax.grid(alpha=0.3)
    _stamp(fig, result)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return Path(path)


def figure_dynamics(result, exercise, path, number):
    """Figs. 6 / 9: desired angles and torque components during an exercise."""
    plt = _plt()
    rec = result.recordings[exercise]
    fv = np.array(rec.metadata["true_parameters"]["viscous_friction"])
    k = _decimate(rec.n_samples)
    t = rec.time[::k]
    tau_fri = (fv * rec.dq_true)[::k]
    tau_a = rec.tau_a_true[::k]
    tau_int = rec.tau_int[::k]
    tau_dyn = tau_a + tau_int - tau_fri  # M ddq + C + G
    fig, axes = plt.subplots(4, 3, figsize=(12, 9), sharex=True)
    for j in range(3):
        axes[0, j].plot(t, np.degrees(rec.q_d[::k, j]), color="black", label="$q_d$")
        axes[0, j].plot(t, np.degrees(rec.q_true[::k, j]), color="tab:blue", lw=0.8, ls="--", label="$q$")
        axes[0, j].set_title(JOINTS[j])
        for row, (y, name) in enumerate(((tau_dyn, "$\\tau_{dyn}$"), (tau_fri, "$\\tau_{fri}$"),
                                         (tau_a, "$\\tau_a$")), start=1):
            axes[row, j].plot(t, y[:, j], lw=0.8, label=name)
            if row == 1:
                axes[row, j].plot(t, tau_int[:, j], lw=1.2, color="tab:red", label="$\\tau_{int}$")
    axes[0, 0].set_ylabel("angle [deg]")
    axes[1, 0].set_ylabel("$\\tau_{dyn}$, $\\tau_{int}$ [N m]")
    axes[2, 0].set_ylabel("$\\tau_{fri}$ [N m]")
    axes[3, 0].set_ylabel("$\\tau_a$ [N m]")
    for j in range(3):
        axes[3, j].set_xlabel("time [s]")
    for ax in axes.ravel():
        ax.grid(alpha=0.3)
    axes[0, 0].legend(fontsize=8)
    axes[1, 0].legend(fontsize=8)
    fig.suptitle(f"{exercise.replace('_', ' ')}: robot + subject dynamics (Fig. {number})")
    _stamp(fig, result)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return Path(path)


def _robust_ylim(ax, arrays, q=(1, 99), pad=0.3):
    lo = min(np.nanpercentile(a, q[0]) for a in arrays)
    hi = max(np.nanpercentile(a, q[1]) for a in arrays)
    span = hi - lo if hi > lo else 1.0
    ax.set_ylim(lo - pad * span, hi + pad * span)


def figure_estimates(result, exercise, path, number):
    """Figs. 7 / 10: (a) ID and IID, (b) NDO and INDO against the true tau_int."""
    plt = _plt()
    rec = result.recordings[exercise]
    est = result.estimates[exercise]
    k = _decimate(rec.n_samples)
    t = rec.time[::k]
    groups = [("ID", "IID"), ("NDO", "INDO")]
    new = tuple(m for m in est if m not in ("ID", "IID", "NDO", "INDO"))
    if new:  # llrr's methods beside the paper's, the most accurate drawn last (on top)
        mae = result.metrics[exercise]
        groups.append(tuple(sorted(new, key=lambda m: -float(np.nansum(mae[m].MAE[:2])))))
    groups = [tuple(m for m in g if m in est) for g in groups]
    fig, axes = plt.subplots(len(groups), 3, figsize=(12, 3.25 * len(groups)), sharex=True, squeeze=False)
    for row, pair in enumerate(groups):
        for j in range(3):
            ax = axes[row, j]
            arrays = [rec.tau_int[::k, j]]
            for m in pair:
                y = est[m].tau_int_hat[::k, j]
                ax.plot(t, y, lw=0.6, color=COLORS[m], label=m, alpha=0.85)
                arrays.append(y)
            ax.plot(t, rec.tau_int[::k, j], color="black", lw=1.4, label="true $\\tau_{int}$")
            _robust_ylim(ax, arrays[1:] if row >= 1 else arrays[-1:] + arrays[:1])
            ax.grid(alpha=0.3)
            if row == 0:
                ax.set_title(JOINTS[j])
            if j == 0:
                ax.set_ylabel(f"({'abc'[row]}) $\\hat\\tau_{{int}}$ [N m]")
                ax.legend(fontsize=8, loc="upper right")
            if row == len(groups) - 1:
                ax.set_xlabel("time [s]")
    fig.suptitle(f"{exercise.replace('_', ' ')}: interaction-torque estimates (Fig. {number}); "
                 "y-axis clipped to the 1-99 % range")
    _stamp(fig, result)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return Path(path)


def save_all_figures(result, folder) -> dict:
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    return {
        "figure4": figure4(result, folder / "figure4_calibration.png"),
        "figure6": figure_dynamics(result, "squat", folder / "figure6_squat_dynamics.png", 6),
        "figure7": figure_estimates(result, "squat", folder / "figure7_squat_estimates.png", 7),
        "figure9": figure_dynamics(result, "leg_press", folder / "figure9_leg_press_dynamics.png", 9),
        "figure10": figure_estimates(result, "leg_press", folder / "figure10_leg_press_estimates.png", 10),
    }


def plot_estimate(estimate, path, truth=None, time=None, title=None, format=None):
    """One estimate (and the truth if known) per joint, for ``llrr estimate --plot``."""
    plt = _plt()
    t = estimate.time if time is None else time
    fig, axes = plt.subplots(3, 1, figsize=(9, 7), sharex=True)
    for j in range(3):
        ax = axes[j]
        ax.plot(t, estimate.tau_int_hat[:, j], lw=0.7, color=COLORS.get(estimate.method, "tab:green"),
                label=f"{estimate.method} estimate")
        if truth is not None:
            ax.plot(t, truth[:, j], color="black", lw=1.2, label="true $\\tau_{int}$")
        ax.set_ylabel(f"{JOINTS[j]} [N m]")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    axes[-1].set_xlabel("time [s]")
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=100, format=format)
    plt.close(fig)
    return Path(path)
