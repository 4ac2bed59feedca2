r"""Desired joint trajectories and range-of-motion (ROM) limits.

Every trajectory is a per-joint sum of sinusoids

.. math:: q_{d,j}(t) = o_j + \sum_k A_{jk} \sin(\omega_{jk} t + \varphi_{jk})

which is C-infinity, evaluated analytically (position, velocity, acceleration)
inside compiled loops.  The exercise profiles are written in that form too: a
repetition ``s(t) = ((1 - cos w t) / 2)^2 = 3/8 - cos(w t)/2 + cos(2 w t)/8``
starts and ends at rest with zero acceleration.

Internally radians and seconds; the ``*_deg`` builders are the only place
degrees enter (docs/conventions.md).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

from .._jit import loop_jit
from ..dynamics import SINCOS_STEP_MAX, sincos_step

__all__ = [
    "SumOfSines",
    "RangeOfMotion",
    "TrajectoryError",
    "eq28",
    "exercise",
    "squat",
    "leg_press",
    "anatomical_angles",
]


class TrajectoryError(ValueError):
    """A trajectory is malformed or leaves the configured range of motion."""


@njit(cache=True, nogil=True)
def sos_eval_into(offset, amp, omega, phase, t, q, dq, ddq):
    """q_d, dq_d, ddq_d at time ``t`` [s] into the (3,) buffers."""
    for j in range(3):
        a = offset[j]
        v = 0.0
        acc = 0.0
        for k in range(amp.shape[1]):
            w = omega[j, k]
            arg = w * t + phase[j, k]
            s = np.sin(arg)
            c = np.cos(arg)
            A = amp[j, k]
            a += A * s
            v += A * w * c
            acc -= A * w * w * s
        q[j] = a
        dq[j] = v
        ddq[j] = acc


@loop_jit
def sos_fill(offset, amp, omega, phase, dt, q, dq, ddq, seed):
    """q_d, dq_d, ddq_d at t_k = k dt into row k of the (n, 3) ``q``, ``dq``, ``ddq``: :func:`sos_eval_into`
    with each sine stepped from an exact one (:func:`llrr.dynamics.sincos_step`; an exact sin and cos again
    whenever a phase has moved by ``SINCOS_STEP_MAX``), the same values to a few 1e-16.

    The closed loop fills the desired trajectory with it before it runs: at 1 kHz a phase moves by
    ``w Ts``, and the library's sin/cos were a quarter of a sample's cost.  ``seed`` (3, 3, K) scratch.
    """
    K = amp.shape[1]
    for j in range(3):
        for i in range(K):
            seed[0, j, i] = np.nan
    for k in range(q.shape[0]):
        t = k * dt
        for j in range(3):
            a = offset[j]
            v = 0.0
            acc = 0.0
            for i in range(K):
                w = omega[j, i]
                arg = w * t + phase[j, i]
                d = arg - seed[0, j, i]
                if abs(d) <= SINCOS_STEP_MAX:
                    sn, cn = sincos_step(seed[0, j, i], seed[1, j, i], seed[2, j, i], d)
                else:  # the first sample, or the phase moved too far: exact, and the next seed
                    sn = np.sin(arg)
                    cn = np.cos(arg)
                    seed[0, j, i] = arg
                    seed[1, j, i] = sn
                    seed[2, j, i] = cn
                A = amp[j, i]
                a += A * sn
                v += A * w * cn
                acc -= A * w * w * sn
            q[k, j] = a
            dq[k, j] = v
            ddq[k, j] = acc


@loop_jit
def _sos_batch(offset, amp, omega, phase, t, q, dq, ddq):
    for i in range(t.shape[0]):
        sos_eval_into(offset, amp, omega, phase, t[i], q[i], dq[i], ddq[i])


@dataclass(frozen=True, eq=False)
class SumOfSines:
    """Per-joint sum of sinusoids (SI: rad, rad/s, s).

    Attributes
    ----------
    offset : ndarray (3,)
        o_j [rad].
    amplitude, omega, phase : ndarray (3, K)
        A_jk [rad], angular frequencies w_jk [rad/s], phases phi_jk [rad].
    duration : float
        Natural length of the trajectory [s].
    name : str
    """

    offset: np.ndarray
    amplitude: np.ndarray
    omega: np.ndarray
    phase: np.ndarray
    duration: float
    name: str = "sum-of-sines"

    def __post_init__(self):
        for f in ("offset", "amplitude", "omega", "phase"):
            a = np.ascontiguousarray(getattr(self, f), dtype=float)
            if f == "offset":
                if a.shape != (3,):
                    raise TrajectoryError(f"{f}: expected shape (3,), got {a.shape}")
            elif a.ndim != 2 or a.shape[0] != 3:
                raise TrajectoryError(f"{f}: expected shape (3, K), got {a.shape}")
            if not np.all(np.isfinite(a)):
                raise TrajectoryError(f"{f}: must be finite")
            a.setflags(write=False)
            object.__setattr__(self, f, a)
        shapes = {self.amplitude.shape, self.omega.shape, self.phase.shape}
        if len(shapes) != 1:
            raise TrajectoryError(f"amplitude, omega, phase must have the same shape, got {shapes}")
        if not np.isfinite(self.duration) or self.duration <= 0:
            raise TrajectoryError(f"duration = {self.duration}: must be > 0 s")
        object.__setattr__(self, "duration", float(self.duration))

    def evaluate(self, t) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Desired (q, dq, ddq) at times ``t`` [s]; each (N, 3)."""
        t = np.atleast_1d(np.asarray(t, dtype=float))
        n = t.shape[0]
        q, dq, ddq = np.empty((n, 3)), np.empty((n, 3)), np.empty((n, 3))
        _sos_batch(self.offset, self.amplitude, self.omega, self.phase, t, q, dq, ddq)
        return q, dq, ddq

    def max_frequency_hz(self) -> float:
        """Largest sinusoid frequency with a non-zero amplitude [Hz]."""
        mask = self.amplitude != 0
        return float(np.abs(self.omega[mask]).max() / (2 * np.pi)) if mask.any() else 0.0

    def to_dict(self) -> dict:
        return {
            "name": self.name,
            "offset_rad": self.offset.tolist(),
            "amplitude_rad": self.amplitude.tolist(),
            "omega_rad_s": self.omega.tolist(),
            "phase_rad": self.phase.tolist(),
            "duration_s": self.duration,
        }


# ---------------------------------------------------------------------------
# builders (degrees only here)
# ---------------------------------------------------------------------------
def sum_of_sines_deg(
    offset_deg, amplitude_deg, frequency, *, frequency_unit: str = "hz", phase_deg=None, duration: float, name="sum-of-sines"
) -> SumOfSines:
    """Sum of sines from degrees; ``frequency`` in Hz (``sin(2 pi f t)``) or rad/s."""
    amp = np.radians(np.asarray(amplitude_deg, dtype=float))
    freq = np.asarray(frequency, dtype=float)
    if frequency_unit == "hz":
        omega = 2 * np.pi * freq
    elif frequency_unit == "rad_s":
        omega = freq
    else:
        raise TrajectoryError(f"frequency_unit = {frequency_unit!r}: allowed 'hz' or 'rad_s'")
    phase = np.zeros_like(amp) if phase_deg is None else np.radians(np.asarray(phase_deg, dtype=float))
    return SumOfSines(np.radians(np.asarray(offset_deg, dtype=float)), amp, omega, phase, duration, name)


#: eq. 28 as printed (third line is q3, errata E11): amplitudes [deg], frequencies.
EQ28_AMPLITUDE_DEG = ((30.0, 30.0), (60.0, 30.0), (30.0, 30.0))
EQ28_FREQUENCY = ((0.0430, 0.2316), (0.0938, 0.0934), (0.0594, 0.1375))
#: start posture q0 of Section 6.3 [deg]; eq. 28 gives offsets from it
EQ28_Q0_DEG = (0.0, -90.0, 90.0)


def eq28(frequency_unit: str = "hz", duration: float = 30.0) -> SumOfSines:
    """The paper's persistently exciting calibration trajectory, eq. 28.

    ``frequency_unit='hz'`` (default) reads the frequencies as ``sin(2 pi f t)``,
    the reading that reproduces the ~20 s convergence of Fig. 4 (errata E11).
    """
    return sum_of_sines_deg(
        EQ28_Q0_DEG, EQ28_AMPLITUDE_DEG, EQ28_FREQUENCY, frequency_unit=frequency_unit, duration=duration, name="eq28"
    )


def exercise(start_deg, range_deg, repetitions: int, period: float, name: str, duration: float | None = None) -> SumOfSines:
    r"""Repeated exercise: ``q = start + range * s(t)``, ``s = ((1 - cos(2 pi t / T)) / 2)^2``.

    Each repetition goes from ``start`` to ``start + range`` and back in
    ``period`` seconds, starting and ending at rest with zero acceleration.
    """
    if not isinstance(repetitions, (int, np.integer)) or repetitions < 1:
        raise TrajectoryError(f"repetitions = {repetitions!r}: must be an integer >= 1")
    if not np.isfinite(period) or period <= 0:
        raise TrajectoryError(f"period = {period!r}: must be > 0 s")
    start = np.radians(np.asarray(start_deg, dtype=float))
    rng = np.radians(np.asarray(range_deg, dtype=float))
    w = 2 * np.pi / period
    # s(t) = 3/8 - 1/2 cos(w t) + 1/8 cos(2 w t);  cos x = sin(x + pi/2)
    amp = np.stack([-0.5 * rng, 0.125 * rng], axis=1)
    omega = np.tile([w, 2 * w], (3, 1))
    phase = np.full((3, 2), np.pi / 2)
    dur = repetitions * period if duration is None else duration
    return SumOfSines(start + 0.375 * rng, amp, omega, phase, dur, name)


def squat(repetitions: int = 20, period: float = 12.0, hip_deg: float = 90.0, knee_deg: float = 90.0,
          start_deg=(-90.0, 0.0, 90.0)) -> SumOfSines:
    """Inverted squat (Section 6.4, Fig. 5): hip flexes and knee flexes by 90 deg.

    Defaults: start (-90, 0, 90) deg, 20 repetitions in 4 minutes.
    """
    return exercise(start_deg, (hip_deg, -knee_deg, 0.0), repetitions, period, "squat")


def leg_press(repetitions: int = 2, period: float = 12.5, hip_deg: float = 45.0, knee_deg: float = 90.0,
              start_deg=(40.0, 0.0, 90.0)) -> SumOfSines:
    """Leg press (Section 6.4, Fig. 8): from (40, 0, 90) deg until the knee forms 90 deg.

    Defaults (the paper gives no numbers, errata E14): two repetitions of 12.5 s,
    i.e. the 25 s run that the normalisation of Table 4's percentages implies.
    """
    return exercise(start_deg, (hip_deg, -knee_deg, 0.0), repetitions, period, "leg_press")


# ---------------------------------------------------------------------------
# range of motion
# ---------------------------------------------------------------------------
def anatomical_angles(q, backrest):
    r"""Anatomical angles [rad] from joint angles ``q`` (N, 3) and backrest Br [rad].

    hip flexion = q1 + Br, knee flexion = -q2, ankle dorsiflexion = q3 - pi/2
    (docs/conventions.md).
    """
    q = np.atleast_2d(q)
    return np.stack([q[:, 0] + backrest, -q[:, 1], q[:, 2] - np.pi / 2], axis=1)


#: normal adult ROM (Berryman & Bandy [40]) [deg]: hip extension 20 / flexion 120,
#: knee flexion 0-135, ankle plantarflexion 50 / dorsiflexion 20.
NORMAL_ROM_DEG = {"hip_flexion": (-20.0, 120.0), "knee_flexion": (0.0, 135.0), "ankle_dorsiflexion": (-50.0, 20.0)}


@dataclass(frozen=True)
class RangeOfMotion:
    """Joint limits in anatomical angles [rad] (lower, upper) per joint."""

    hip_flexion: tuple[float, float]
    knee_flexion: tuple[float, float]
    ankle_dorsiflexion: tuple[float, float]

    @classmethod
    def from_degrees(cls, hip_flexion=None, knee_flexion=None, ankle_dorsiflexion=None) -> "RangeOfMotion":
        d = dict(NORMAL_ROM_DEG)
        for k, v in (("hip_flexion", hip_flexion), ("knee_flexion", knee_flexion), ("ankle_dorsiflexion", ankle_dorsiflexion)):
            if v is not None:
                d[k] = tuple(v)
        for k, (lo, hi) in d.items():
            if not (np.isfinite(lo) and np.isfinite(hi) and lo < hi):
                raise TrajectoryError(f"rom.{k} = ({lo}, {hi}) deg: need finite lower < upper")
        return cls(**{k: (np.radians(lo), np.radians(hi)) for k, (lo, hi) in d.items()})

    @classmethod
    def normal(cls) -> "RangeOfMotion":
        return cls.from_degrees()

    def limits(self) -> np.ndarray:
        """(3, 2) array of [lower, upper] anatomical limits [rad]."""
        return np.array([self.hip_flexion, self.knee_flexion, self.ankle_dorsiflexion])

    def check(self, q, backrest: float, t=None, tol: float = 1e-9) -> None:
        """Raise :class:`TrajectoryError` if any sample of ``q`` leaves the ROM."""
        ang = anatomical_angles(q, backrest)
        lim = self.limits()
        names = ("hip flexion", "knee flexion", "ankle dorsiflexion")
        for j in range(3):
            lo, hi = lim[j]
            bad = np.flatnonzero((ang[:, j] < lo - tol) | (ang[:, j] > hi + tol))
            if bad.size:
                i = bad[0]
                worst = bad[np.argmax(np.maximum(lo - ang[bad, j], ang[bad, j] - hi))]
                when = (lambda n: f"t = {t[n]:.3f} s") if t is not None else (lambda n: f"sample {n}")
                raise TrajectoryError(
                    f"{names[j]} reaches {np.degrees(ang[worst, j]):.1f} deg at {when(worst)} (first outside at "
                    f"{when(i)}): it leaves the range of motion [{np.degrees(lo):.1f}, {np.degrees(hi):.1f}] deg "
                    f"(configure rom.{names[j].replace(' ', '_')}_deg)"
                )

    def to_dict(self) -> dict:
        return {k: [float(np.degrees(v[0])), float(np.degrees(v[1]))] for k, v in
                (("hip_flexion_deg", self.hip_flexion), ("knee_flexion_deg", self.knee_flexion),
                 ("ankle_dorsiflexion_deg", self.ankle_dorsiflexion))}
