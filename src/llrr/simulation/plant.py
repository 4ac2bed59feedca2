r"""One plant interface for the three-joint closed loop: the compiled plant and MuJoCo run the same steps.

Per sample k every engine runs, in order (:mod:`llrr.simulation.closed_loop`)::

    sense_control_step   trajectory, interaction torque, sensors, controller  (compiled, shared)
    actuator_step        saturated command -> lagged torque acting on the plant (compiled, shared)
    the plant's step     [t_k, t_k + Ts] under the held torque                (the engine's own)

and writes row k of one record (``closed_loop.FIELDS``).  What the steps share is packed once by
:func:`loop_arrays` into a :class:`LoopArrays`; a :class:`Plant` only has to

* ``start(loop)``: take the loop's initial state (at rest at q_d(0), ``loop.state``), and
* ``advance(loop, k0, k1)``: run samples ``k0 <= k < k1`` into ``loop.rec`` and ``loop.state``.

:class:`CompiledPlant` fuses the three steps into one compiled call per chunk of samples
(:func:`~llrr.simulation.closed_loop.closed_loop_kernel`); ``llrr.simulation.mujoco_plant.MujocoPlant`` calls
the two shared steps per sample and steps MuJoCo.  :func:`run_loop` drives either (chunks, progress) and
:func:`plant_for` picks the scenario's ``[plant] engine``.  ``simulate`` (noise, the recording) is the same for
every engine.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Protocol, runtime_checkable

import numpy as np

from ..dynamics import N3
from .closed_loop import (CONTROL_CTC, CONTROL_NONE, FIELDS, LOOP_WORK, R_QD, RECORD_ROWS, VEL_DIFFERENTIATED,
                          VEL_MEASURED, closed_loop_kernel, fill_desired, initial_state, pack_inputs, plant_arrays)
from .scenario import BuiltScenario

__all__ = ["LoopArrays", "loop_arrays", "Plant", "CompiledPlant", "plant_for", "run_loop", "Buffers", "ENGINES"]


@dataclass
class LoopArrays:
    """The packed arrays of one pass of the closed loop (layouts: the tables of
    :mod:`~llrr.simulation.closed_loop`).

    ``rec`` (RECORD_ROWS, n, N3) the record, its desired-trajectory rows filled; ``state`` (STATE_SIZE,) the carried
    state, at rest at q_d(0); ``traj``, ``ctl``, ``noise``, ``sens`` as
    :func:`~llrr.simulation.closed_loop.pack_inputs`; ``chi_c``, ``jp_c`` the controller's model; ``seg`` the
    interaction torque's segments.
    """

    built: BuiltScenario
    dt: float
    traj: np.ndarray
    seg: np.ndarray
    chi_c: np.ndarray
    jp_c: np.ndarray
    ctl: np.ndarray
    ctrl_mode: int
    noise: np.ndarray
    sens: np.ndarray
    vel_mode: int
    state: np.ndarray
    rec: np.ndarray

    @property
    def n_samples(self) -> int:
        return self.rec.shape[1]

    @property
    def q0(self) -> np.ndarray:
        """The initial angles (q_d(0))."""
        return self.rec[R_QD, 0]


def loop_arrays(b: BuiltScenario, noise_q, noise_dq, sig_q, sig_dq) -> LoopArrays:
    """Pack a built scenario and its sensor noise (standard normal (n, N3) and the sigmas) for one pass."""
    traj, ctl, noise, sens = pack_inputs(b, noise_q, noise_dq, sig_q, sig_dq)
    chi_c, jp_c = b.nominal_model.kernel_arrays()
    q0, _, _ = b.trajectory.evaluate([0.0])
    rec = np.empty((RECORD_ROWS, b.n_samples, N3))
    fill_desired(traj, b.dt, rec)
    return LoopArrays(
        built=b, dt=b.dt, traj=traj, seg=b.interaction.segments, chi_c=chi_c, jp_c=jp_c, ctl=ctl,
        ctrl_mode=CONTROL_CTC if b.scenario.controller.kind == "computed_torque" else CONTROL_NONE,
        noise=noise, sens=sens,
        vel_mode=VEL_MEASURED if b.scenario.sensors.velocity == "measured" else VEL_DIFFERENTIATED,
        state=initial_state(q0[0]),  # the robot starts at rest at q_d(0)
        rec=rec)


@runtime_checkable
class Plant(Protocol):
    """An engine of the true plant (module docstring): ``start`` once, then ``advance`` over chunks of samples."""

    name: str

    def start(self, loop: LoopArrays) -> None: ...

    def advance(self, loop: LoopArrays, k0: int, k1: int) -> None: ...


class CompiledPlant:
    """llrr's compiled plant (RK4, Karnopp stick-slip, armature, lag): the whole sample in one compiled loop."""

    name = "compiled"

    def start(self, loop: LoopArrays) -> None:
        self._arrays = plant_arrays(loop.built)[:4]  # chi, joint array, F_c, F_s (the lag is in ctl)
        self._work = np.zeros((LOOP_WORK, N3))

    def advance(self, loop: LoopArrays, k0: int, k1: int) -> None:
        chi_p, jp_p, fc_p, fs_p = self._arrays
        pl = loop.built.scenario.plant
        closed_loop_kernel(k0, k1, loop.dt, pl.substeps, loop.traj, loop.seg, chi_p, jp_p, fc_p, fs_p,
                           pl.stick_velocity, loop.chi_c, loop.jp_c, loop.ctl, loop.ctrl_mode, loop.noise, loop.sens,
                           loop.vel_mode, loop.state, loop.rec, self._work)


def _mujoco_plant():
    from .mujoco_plant import MujocoPlant  # optional dependency: imported only when asked for

    return MujocoPlant()


#: the engines of ``[plant] engine``: a factory each
ENGINES: dict[str, Callable[[], Plant]] = {"compiled": CompiledPlant, "mujoco": _mujoco_plant}


def plant_for(b: BuiltScenario) -> Plant:
    """A fresh engine of the scenario's ``[plant] engine``."""
    return ENGINES[b.scenario.plant.engine]()


class Buffers:
    """A pass's record: one (RECORD_ROWS, n, N3) array (order ``closed_loop.FIELDS``) and a view per field."""

    def __init__(self, n, rec=None):
        self.rec = np.empty((len(FIELDS), n, N3)) if rec is None else rec
        for i, name in enumerate(FIELDS):
            setattr(self, name, self.rec[i])


def run_loop(b: BuiltScenario, noise_q, noise_dq, sig_q, sig_dq, progress: Callable[[int, int], None] | None = None,
             chunk: int = 50_000, *, plant: Plant | None = None, desired: Callable | None = None) -> Buffers:
    """One pass of the closed loop on ``plant`` (default :func:`plant_for` ``b``); ``desired(qd)``, if given, sees
    the desired trajectory before the loop runs (the ROM check: a refused trajectory costs no simulation)."""
    plant = plant_for(b) if plant is None else plant
    loop = loop_arrays(b, noise_q, noise_dq, sig_q, sig_dq)
    if desired is not None:
        desired(loop.rec[R_QD])
    plant.start(loop)
    n = loop.n_samples
    for k0 in range(0, n, chunk):
        k1 = min(n, k0 + chunk)
        plant.advance(loop, k0, k1)
        if progress is not None:
            progress(k1, n)
    return Buffers(n, loop.rec)
