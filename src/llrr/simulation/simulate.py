"""Run a scenario through the closed loop and return a :class:`Recording`.

The loop runs on the scenario's plant (``[plant] engine``: :func:`llrr.simulation.plant.plant_for`, one
:class:`~llrr.simulation.plant.Plant` interface for the compiled plant and MuJoCo); the noise and the recording
below are the same for every engine.

Sensor noise follows MATLAB's ``awgn(x, snr, 'measured')``: per channel
``sigma^2 = mean(x^2) / 10^(SNR/10)`` with ``mean(x^2)`` the power of the true
signal.  Because q and dq noise acts inside the loop (the controller sees the
measured signals), the power is measured on a noise-free pass of the same
scenario first; the recorded run then uses those sigmas.  Torque-sensor noise
(channel ``tau_a``) does not act on the loop and is added to the recorded
actuator torque afterwards.  All noise comes from one
``numpy.random.default_rng(scenario.seed)``.
"""

from __future__ import annotations

import json
from typing import Callable

import numpy as np

from .._version import __version__
from ..dynamics import base_parameters
from .plant import run_loop
from .recording import Recording
from .scenario import BuiltScenario, Scenario, ScenarioError

__all__ = ["simulate", "noise_sigma", "measured_snr_db", "noise_free_key"]


def noise_sigma(x: np.ndarray, snr_db: float) -> np.ndarray:
    """Per-channel noise std for a signal ``x`` (N, 3) at ``snr_db``: sqrt(mean(x^2) / 10^(SNR/10))."""
    return _sigma(np.mean(np.asarray(x) ** 2, axis=0), snr_db)


def _sigma(power, snr_db: float) -> np.ndarray:
    return np.sqrt(power / 10.0 ** (snr_db / 10.0))


def measured_snr_db(clean: np.ndarray, noisy: np.ndarray) -> np.ndarray:
    """SNR per channel [dB] = 10 log10(mean(clean^2) / mean((noisy - clean)^2))."""
    p_s = np.mean(clean**2, axis=0)
    p_n = np.mean((noisy - clean) ** 2, axis=0)
    with np.errstate(divide="ignore"):
        return 10 * np.log10(p_s / p_n)


def noise_free_key(scenario: Scenario) -> str:
    """What a scenario's noise-free run depends on: all of it but the noise (``seed``, ``sensors.snr_db``).

    Two scenarios with the same key have the same ``metadata["signal_power"]`` (:func:`simulate`).
    """
    d = scenario.model_dump(mode="json")
    d["seed"] = 0
    d["sensors"] = {**d["sensors"], "snr_db": None, "noisy_channels": []}
    return json.dumps(d, sort_keys=True)


#: (N, 3) float64 arrays alive at once in a simulation with noise (two passes, noise, the recording)
_ARRAYS_PER_SAMPLE = 30
#: default refusal limit of a simulation's memory [GiB] (the machines llrr runs on have 8-32 GiB)
MAX_MEMORY_GB = 4.0
#: a simulation whose tracking error exceeds this is reported as having lost the trajectory [rad]
TRACKING_LIMIT_RAD = float(np.radians(20.0))


def memory_needed(n_samples: int) -> int:
    """Bytes a simulation of ``n_samples`` needs at its peak (estimate)."""
    return int(n_samples) * 3 * 8 * _ARRAYS_PER_SAMPLE


def simulate(scenario: Scenario | BuiltScenario, *, progress: Callable[[int, int], None] | None = None,
             check_rom: bool | None = None, max_memory_gb: float = MAX_MEMORY_GB,
             signal_power: dict | None = None) -> Recording:
    """Simulate ``scenario``; the same seed gives the same numbers.

    Parameters
    ----------
    scenario : Scenario or BuiltScenario
    progress : callable(done, total), optional
        Called after each chunk of samples (for progress bars).
    check_rom : bool, optional
        Reject a desired trajectory that leaves the scenario's ROM (default:
        ``scenario.rom.enforce``).
    signal_power : dict, optional
        ``{"q": (3,), "dq": (3,)}``: the mean squares of the noise-free q and dq of this scenario, which set
        the noise (``metadata["signal_power"]`` of an earlier run of the same scenario, with or without
        noise, any seed).  Given, the noise-free pass is not run again: the same numbers at half the cost.
    """
    b = scenario.build() if isinstance(scenario, Scenario) else scenario
    sc = b.scenario
    n = b.n_samples
    need = memory_needed(n)
    if not need <= max_memory_gb * 2**30:
        raise ScenarioError(
            f"scenario {sc.name!r}: {n} samples ({n * b.dt:.6g} s at {b.dt:g} s) need about {need / 2**30:.1f} GiB, "
            f"more than the limit of {max_memory_gb:g} GiB (--max-memory-gb); shorten duration_s or raise the limit")
    t = np.arange(n) * b.dt
    if check_rom is None:
        check_rom = sc.rom.enforce

    def rom(qd):  # the desired trajectory the loop is about to follow, checked before the first pass
        if check_rom:
            b.rom.check(qd, b.backrest, t)

    rng = np.random.default_rng(sc.seed)
    snr = sc.sensors.snr_db
    channels = set(sc.sensors.noisy_channels) if snr is not None else set()
    zeros3 = np.zeros(3)

    def draw(channel):  # fixed order q, dq, tau_a: same seed, same numbers
        return rng.standard_normal((n, 3)) if channel in channels else None

    noise_q, noise_dq, noise_tau = draw("q"), draw("dq"), draw("tau_a")
    sig_q = zeros3.copy()
    sig_dq = zeros3.copy()
    power = None
    if noise_q is not None or noise_dq is not None:
        # noise-free pass: the signal power that awgn(..., 'measured') would use
        if signal_power is None:
            clean = run_loop(b, np.zeros((n, 3)), np.zeros((n, 3)), zeros3, zeros3, None, desired=rom)
            check_rom = False
            power = {"q": np.mean(clean.q_true ** 2, axis=0), "dq": np.mean(clean.dq_true ** 2, axis=0)}
        else:
            power = {k: np.asarray(signal_power[k], dtype=float) for k in ("q", "dq")}
            if any(v.shape != (3,) or not np.all(np.isfinite(v) & (v >= 0)) for v in power.values()):
                raise ValueError(f"signal_power = {signal_power!r}: expected q and dq, 3 mean squares >= 0 each")
        if noise_q is not None:
            sig_q = _sigma(power["q"], snr)
        if noise_dq is not None:
            sig_dq = _sigma(power["dq"], snr)
    out = run_loop(b, np.zeros((n, 3)) if noise_q is None else noise_q,
               np.zeros((n, 3)) if noise_dq is None else noise_dq, sig_q, sig_dq, progress, desired=rom)
    tau_meas = out.tau_a.copy()
    sig_tau = zeros3.copy()
    if noise_tau is not None:
        sig_tau = noise_sigma(out.tau_a, snr)
        tau_meas += sig_tau * noise_tau

    if power is None:  # no noise acted on the loop: this run is the noise-free one
        power = {"q": np.mean(out.q_true ** 2, axis=0), "dq": np.mean(out.dq_true ** 2, axis=0)}
    err = np.abs(out.q_true - out.qd).max(axis=0)
    meta = {
        "max_tracking_error_rad": err.tolist(),
        "tracking_lost": bool(err.max() > TRACKING_LIMIT_RAD),
        "llrr_version": __version__,
        "source": "simulation",
        "scenario": sc.model_dump(mode="json"),
        "seed": sc.seed,
        "sample_period_s": b.dt,
        "backrest_rad": b.backrest,
        "subject": {"height_m": sc.subject.height_m, "mass_kg": sc.subject.mass_kg, "model": sc.subject.model},
        "true_parameters": b.true_params.to_dict(),
        "nominal_parameters": b.nominal_params.to_dict(),
        "chi_true": base_parameters(b.true_params).tolist(),
        "true_model": b.true_model.to_dict(),
        "chi_nominal": base_parameters(b.nominal_params).tolist(),
        "noise_sigma": {"q": sig_q.tolist(), "dq": sig_dq.tolist(), "tau_a": sig_tau.tolist()},
        "signal_power": {k: v.tolist() for k, v in power.items()},  # mean squares of the noise-free q, dq
    }
    return Recording(
        time=t,
        q=out.q_meas,
        dq=out.dq_meas,
        tau_a=tau_meas,
        q_true=out.q_true,
        dq_true=out.dq_true,
        tau_int=out.tau_int,
        tau_a_true=out.tau_applied,
        q_d=out.qd,
        dq_d=out.dqd,
        ddq_d=out.ddqd,
        ddq_true=out.ddq_true,
        metadata=meta,
    )
