"""Human-robot interaction torque profiles tau_int(t) [N m].

A profile is a sum of segments, each acting on one joint over ``[t_start, t_end)``:

* ``constant``: ``value``
* ``ramp``: linear from ``value`` to ``value_end``
* ``sinusoid``: ``value * sin(2 pi f (t - t_start) + phase)``

Stored as a ``(S, 7)`` float array so compiled loops can evaluate it.
Physiotherapists quote torques in kg; the paper uses 1 kg = 9.8 N m
(:data:`KG_TO_NM`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

from .._jit import loop_jit

__all__ = ["TorqueProfile", "KG_TO_NM", "paper_step"]

#: the paper's conversion of a physiotherapist's "kg" into joint torque [N m / kg]
KG_TO_NM = 9.8

_KINDS = {"constant": 0.0, "ramp": 1.0, "sinusoid": 2.0}


@njit(cache=True, nogil=True)
def profile_eval_into(seg, t, out):
    """tau_int(t) into the (3,) buffer ``out``; ``seg`` is the (S, 7) segment table."""
    out[0] = 0.0
    out[1] = 0.0
    out[2] = 0.0
    for i in range(seg.shape[0]):
        t0 = seg[i, 2]
        t1 = seg[i, 3]
        if t < t0 or t >= t1:
            continue
        j = int(seg[i, 0])
        kind = seg[i, 1]
        if kind == 0.0:
            out[j] += seg[i, 4]
        elif kind == 1.0:
            out[j] += seg[i, 4] + (seg[i, 5] - seg[i, 4]) * (t - t0) / (t1 - t0)
        else:
            out[j] += seg[i, 4] * np.sin(2.0 * np.pi * seg[i, 5] * (t - t0) + seg[i, 6])


@loop_jit
def _profile_batch(seg, t, out):
    for i in range(t.shape[0]):
        profile_eval_into(seg, t[i], out[i])


@dataclass(frozen=True, eq=False)
class TorqueProfile:
    """Interaction torque as a table of segments (see module docstring)."""

    segments: np.ndarray  # (S, 7): joint, kind, t_start, t_end, value, value_end|freq, phase

    def __post_init__(self):
        s = np.ascontiguousarray(self.segments, dtype=float).reshape(-1, 7)
        s.setflags(write=False)
        object.__setattr__(self, "segments", s)

    @classmethod
    def zero(cls) -> "TorqueProfile":
        """The relaxed subject (calibration phase)."""
        return cls(np.zeros((0, 7)))

    @classmethod
    def from_segments(cls, segments) -> "TorqueProfile":
        """Build from dicts ``{joint, kind, t_start, t_end, value, value_end, frequency_hz, phase}``.

        ``joint`` is 0, 1, 2 or 'hip', 'knee', 'ankle'; ``t_end`` may be ``inf``.
        """
        names = {"hip": 0, "knee": 1, "ankle": 2}
        rows = []
        for i, s in enumerate(segments):
            j = s["joint"]
            j = names.get(j, j)
            if j not in (0, 1, 2):
                raise ValueError(f"interaction[{i}].joint = {s['joint']!r}: allowed hip, knee, ankle")
            kind = s.get("kind", "constant")
            if kind not in _KINDS:
                raise ValueError(f"interaction[{i}].kind = {kind!r}: allowed {sorted(_KINDS)}")
            t0 = float(s.get("t_start", 0.0))
            t1 = float(s.get("t_end", np.inf))
            if not t1 > t0:
                raise ValueError(f"interaction[{i}]: t_end = {t1} must be > t_start = {t0}")
            if kind == "ramp" and not np.isfinite(t1):
                raise ValueError(f"interaction[{i}]: a ramp needs a finite t_end")
            value = float(s.get("value", 0.0))
            second = float(s.get("value_end", 0.0)) if kind == "ramp" else float(s.get("frequency_hz", 0.0))
            rows.append([j, _KINDS[kind], t0, t1, value, second, float(s.get("phase", 0.0))])
        return cls(np.array(rows, dtype=float).reshape(-1, 7))

    def evaluate(self, t) -> np.ndarray:
        """tau_int at times ``t`` [s], shape (N, 3) [N m]."""
        t = np.atleast_1d(np.asarray(t, dtype=float))
        out = np.empty((t.shape[0], 3))
        _profile_batch(self.segments, t, out)
        return out

    def to_list(self) -> list[dict]:
        inv = {v: k for k, v in _KINDS.items()}
        out = []
        for r in self.segments:
            d = {"joint": ("hip", "knee", "ankle")[int(r[0])], "kind": inv[r[1]], "t_start": r[2],
                 "t_end": r[3] if np.isfinite(r[3]) else "inf", "value": r[4]}
            if r[1] == 1.0:
                d["value_end"] = r[5]
            elif r[1] == 2.0:
                d["frequency_hz"] = r[5]
                d["phase"] = r[6]
            out.append(d)
        return out


def paper_step(value=(9.8, 9.8, 0.0), t_start: float = 5.0, t_end: float = np.inf) -> TorqueProfile:
    """The paper's isotonic step tau_int = (9.8, 9.8, 0) N m from 5 s (Section 6.4)."""
    segs = [
        {"joint": j, "kind": "constant", "t_start": t_start, "t_end": t_end, "value": v}
        for j, v in enumerate(value)
        if v != 0.0
    ]
    return TorqueProfile.from_segments(segs)
