"""Synthetic calibration logs for the n-joint calibration tests (no llrr simulator): a seeded smooth
Fourier-series trajectory per joint within its range, exact dq and ddq, tau_a = model.torque(q, dq, ddq) of a
"true" model, white noise at a given SNR on q, dq and tau_a."""

import numpy as np

from llrr.chain_model import ChainModel
from llrr.simulation.recording import Recording


def fourier_trajectory(robot, rng, *, duration=60.0, dt=1e-3, f0=0.1, harmonics=5, fill=0.45, still=()):
    """q, dq, ddq (N, n): ``q_j = c_j + sum_k a_jk sin(2 pi k f0 t) + b_jk cos(...)`` scaled to ``fill`` of the
    joint's half range (continuous joints: +-pi as range) around its middle; joints in ``still`` at rest."""
    t = np.arange(int(round(duration / dt)) + 1) * dt
    n = robot.n
    lo, hi = np.maximum(robot.lower, -np.pi), np.minimum(robot.upper, np.pi)
    q, dq, ddq = np.zeros((t.size, n)), np.zeros((t.size, n)), np.zeros((t.size, n))
    for j in range(n):
        mid, half = 0.5 * (lo[j] + hi[j]), 0.5 * (hi[j] - lo[j])
        if j in still:
            q[:, j] = mid
            continue
        w = 2 * np.pi * f0 * np.arange(1, harmonics + 1)
        a, b = rng.normal(size=harmonics) / np.arange(1, harmonics + 1), rng.normal(size=harmonics) / np.arange(
            1, harmonics + 1)
        s, c = np.sin(np.outer(t, w)), np.cos(np.outer(t, w))
        x = s @ a + c @ b
        scale = fill * half / np.max(np.abs(x))
        q[:, j] = mid + scale * x
        dq[:, j] = scale * ((c * w) @ a - (s * w) @ b)
        ddq[:, j] = scale * (-(s * w ** 2) @ a - (c * w ** 2) @ b)
    return t, q, dq, ddq


def true_model(robot, rng, *, spread=0.2, **over) -> ChainModel:
    """The nominal model with every link's mass, centre of mass and the principal second moments of its mass
    distribution scaled by 1 + U(-spread, spread) (a physical robot; the base parameters move by up to ~±20 %), and
    nonzero joint terms."""
    from llrr.robot import link_parameters, link_inertia_at_com

    nom = ChainModel.from_robot(robot)
    links = []
    for th in nom.backend.links:
        m, c, Ic = link_inertia_at_com(th)
        if m <= 0:
            links.append(th)
            continue
        f = 1 + rng.uniform(-spread, spread, 5)
        ev, V = np.linalg.eigh(0.5 * np.trace(Ic) * np.eye(3) - Ic)  # the mass distribution's second moments
        S = V @ np.diag(np.maximum(ev, 0.0) * f[2:]) @ V.T  # scaled: still a mass distribution (PSD)
        links.append(link_parameters(m * f[0], c * f[1], np.trace(S) * np.eye(3) - S))
    sat = nom.saturation
    n = robot.n
    kw = dict(viscous=np.maximum(nom.viscous, 0.01 * sat) * (1 + rng.uniform(-spread, spread, n)),
              coulomb=0.03 * sat * (1 + rng.uniform(-spread, spread, n)),
              offset=0.01 * sat * rng.uniform(-1, 1, n),
              armature=1e-3 * sat * (1 + rng.uniform(-spread, spread, n)))
    kw.update(over)
    return nom.replace(backend=nom.backend.with_links(np.array(links)), **kw)


def snr_noise(x, snr_db, rng):
    """White noise with per-column RMS = RMS(x) / 10^(snr/20)."""
    rms = np.sqrt(np.mean(x ** 2, axis=0))
    return rng.normal(size=x.shape) * rms / 10 ** (snr_db / 20)


def synthetic_log(robot, model, *, seed=0, snr_db=40.0, duration=60.0, still=(), **traj) -> Recording:
    rng = np.random.default_rng(seed)
    t, q, dq, ddq = fourier_trajectory(robot, rng, duration=duration, still=still, **traj)
    tau = model.torque(q, dq, ddq)
    if snr_db is not None:
        q = q + snr_noise(q - q.mean(axis=0), snr_db, rng)
        dq = dq + snr_noise(dq, snr_db, rng)
        tau = tau + snr_noise(tau, snr_db, rng)
    return Recording(time=t, q=q, dq=dq, tau_a=tau, metadata={"robot": robot.name, "seed": seed})
