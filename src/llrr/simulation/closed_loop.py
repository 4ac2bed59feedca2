r"""Compiled closed loop: trajectory -> sensors -> computed-torque control ->
saturation -> plant (RK4), one sample period Ts at a time.

Per sample k (t_k = k Ts)::

    q_m, dq_m      = sensors(q(t_k), dq(t_k))                      noise, quantisation
    e, de          = q_d - q_m, dq_d - dq_m
    u              = M_c(q_m) (ddq_d + Kp e + Kp Td de + Ki int e) + C_c + G_c + F_v,c dq_m
    tau_a          = clip(u, -sat, sat)                             (Table 2)
    tau_app        = lag(tau_a)                                     first-order actuator lag (optional)
    [t_k, t_k+Ts]  : M ddq + C + G + F(dq) = tau_app + tau_int(t_k) true plant, RK4

The plant's joint terms are its :class:`~llrr.model.RobotModel` (armature, viscous
friction, offset) plus Coulomb friction with stiction (Karnopp): a joint at rest
stays at rest while the torque needed to hold it is within its breakaway level
``F_s``; a sliding joint feels ``F_c sign(dq)``; a joint whose velocity changes
sign within a sample stops at the end of it, and the next sample decides whether
it sticks (docs/conventions.md).

The controller uses the *nominal, uncertain* model ``(chi_c, jp_c)``; the
plant the true one ``(chi_p, jp_p)`` (flat arrays of ``RobotModel.kernel_arrays``).  Both tau_a and tau_int are held over the sample period
(zero-order hold), so the recorded ``tau_int[k]`` is exactly the torque that
acted on the plant during sample k.  The whole loop runs inside numba.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from .._jit import loop_jit
from ..dynamics import sincos_step, solve_spd3_into, trig_from
from ..model import model_forward_trig_into, model_terms_trig_into
from .interaction import profile_eval_into
from .trajectories import sos_fill

__all__ = ["closed_loop_kernel", "LOOP_WORK", "fill_desired", "sense_control_step", "actuator_step", "STATE_SIZE", "CONTROL_CTC",
           "CONTROL_NONE", "FIELDS", "pack_inputs"]

#: carried state: q (3), dq (3), previous measured q (3), integral of e (3), applied torque (3), lag started
STATE_SIZE = 16
CONTROL_CTC = 0
CONTROL_NONE = 1



#: the rows of the (11, n, 3) record the loop writes, in order
FIELDS = ("q_true", "dq_true", "q_meas", "dq_meas", "tau_a", "tau_int", "qd", "dqd", "ddqd", "ddq_true",
          "tau_applied")
R_QT, R_DQT, R_QM, R_DQM, R_TAU, R_INT, R_QD, R_DQD, R_DDQD, R_DDQ, R_APP = range(11)


@njit(cache=True, nogil=True)
def sense_control_step(k, dt, traj, seg, chi_c, jp_c, ctl, ctrl_mode, noise, sens, vel_mode, state, q, dq, rec,
                       scratch):
    """Sensors and computed-torque control of sample k from the true state (q, dq); writes row k of ``rec``,
    whose desired-trajectory rows (``qd``, ``dqd``, ``ddqd``) :func:`fill_desired` has filled.

    Packed arguments (each array argument of a per-sample call costs; measured 0.5 us a sample with one
    array each, docs/benchmarks.md): ``traj`` (4, 3, K) the desired trajectory (offset in ``traj[0, :, 0]``,
    amplitude, omega, phase); ``ctl`` (5, 3) saturation, kp, kd, ki, lag factor; ``noise`` (2, n, 3) the
    standard-normal noise of q and dq; ``sens`` (4, 3) sigma_q, sigma_dq, quantisation, joint offset;
    ``rec`` (11, n, 3) the record (order :data:`FIELDS`; ``tau_a`` gets the saturated command,
    ``tau_int`` the interaction torque); ``scratch`` (8, 3): M (rows 0-2), C + G + F, v, free, and
    sin q, cos q of the true angles (rows 6, 7: the plant's first stage reuses them; the controller's model
    at the measured angles steps from them, ``llrr.dynamics.sincos_step``).
    """
    if scratch.shape[0] < 8:
        raise ValueError("sense_control_step: scratch must have 8 rows (rows 6, 7: sin q, cos q)")
    t = k * dt
    qd = rec[R_QD, k]
    dqd = rec[R_DQD, k]
    ddqd = rec[R_DDQD, k]
    sq = scratch[6]
    cq = scratch[7]
    profile_eval_into(seg, t, rec[R_INT, k])
    for j in range(3):
        sq[j] = np.sin(q[j])
        cq[j] = np.cos(q[j])
        rec[R_QT, k, j] = q[j]
        rec[R_DQT, k, j] = dq[j]
        x = q[j] + sens[0, j] * noise[0, k, j]
        if sens[2, j] > 0.0:
            x = np.round(x / sens[2, j]) * sens[2, j]
        rec[R_QM, k, j] = x
    for j in range(3):
        if vel_mode == 0:
            rec[R_DQM, k, j] = dq[j] + sens[1, j] * noise[1, k, j]
        else:
            rec[R_DQM, k, j] = 0.0 if k == 0 else (rec[R_QM, k, j] - state[6 + j]) / dt
        state[6 + j] = rec[R_QM, k, j]
    qm = rec[R_QM, k]
    dqm = rec[R_DQM, k]
    if ctrl_mode == 0:
        M = scratch[0:3]
        cc = scratch[3]
        v = scratch[4]
        for j in range(3):
            e = qd[j] - qm[j]
            de = dqd[j] - dqm[j]
            state[9 + j] += e * dt
            v[j] = ddqd[j] + ctl[1, j] * e + ctl[2, j] * de + ctl[3, j] * state[9 + j]
        s0, c0 = sincos_step(q[0], sq[0], cq[0], qm[0] - q[0])
        s1, c1 = sincos_step(q[1], sq[1], cq[1], qm[1] - q[1])
        s2, c2 = sincos_step(q[2], sq[2], cq[2], qm[2] - q[2])
        model_terms_trig_into(chi_c, jp_c, trig_from(s0, c0, s1, c1, s2, c2), dqm, M, cc)
        for j in range(3):
            uj = M[j, 0] * v[0] + M[j, 1] * v[1] + M[j, 2] * v[2] + cc[j]
            if uj > ctl[0, j]:
                uj = ctl[0, j]
            elif uj < -ctl[0, j]:
                uj = -ctl[0, j]
            rec[R_TAU, k, j] = uj
    else:
        for j in range(3):
            rec[R_TAU, k, j] = 0.0


@njit(cache=True, nogil=True, inline="always")
def actuator_step(lag, state, u, tau_int, out):
    """Torque acting on the plant over the sample: first-order lag of the command plus tau_int.

    ``lag[j] = exp(-Ts / T_j)`` (0: no lag).  The lag starts from the first command
    (the robot is holding its posture when the log starts).
    """
    if state[15] == 0.0:
        for j in range(3):
            state[12 + j] = u[j]
        state[15] = 1.0
    for j in range(3):
        state[12 + j] = lag[j] * state[12 + j] + (1.0 - lag[j]) * u[j]
        out[j] = state[12 + j] + tau_int[j]


@njit(cache=True, nogil=True, inline="always")
def _solve3(A, b, x):
    """Solve a general 3x3 system by Cramer's rule."""
    d = (A[0, 0] * (A[1, 1] * A[2, 2] - A[1, 2] * A[2, 1]) - A[0, 1] * (A[1, 0] * A[2, 2] - A[1, 2] * A[2, 0])
         + A[0, 2] * (A[1, 0] * A[2, 1] - A[1, 1] * A[2, 0]))
    x[0] = (b[0] * (A[1, 1] * A[2, 2] - A[1, 2] * A[2, 1]) - A[0, 1] * (b[1] * A[2, 2] - A[1, 2] * b[2])
            + A[0, 2] * (b[1] * A[2, 1] - A[1, 1] * b[2])) / d
    x[1] = (A[0, 0] * (b[1] * A[2, 2] - A[1, 2] * b[2]) - b[0] * (A[1, 0] * A[2, 2] - A[1, 2] * A[2, 0])
            + A[0, 2] * (A[1, 0] * b[2] - b[1] * A[2, 0])) / d
    x[2] = (A[0, 0] * (A[1, 1] * b[2] - b[1] * A[2, 1]) - A[0, 1] * (A[1, 0] * b[2] - b[1] * A[2, 0])
            + b[0] * (A[1, 0] * A[2, 1] - A[1, 1] * A[2, 0])) / d


@njit(cache=True, nogil=True, inline="always")
def plant_accel(chi, jp, fc_dir, stuck, tr, dq, tau, M, h, A, ddq):
    """Plant acceleration with the joints in ``stuck`` held (ddq = 0) and Coulomb ``fc_dir`` on the others,
    at the angles whose trigonometry is ``tr`` (``llrr.dynamics.trig_from``).

    ``fc_dir[j]`` is the signed Coulomb torque of a sliding joint (fixed over the sample).
    """
    model_terms_trig_into(chi, jp, tr, dq, M, h)
    nst = 0
    for j in range(3):
        h[j] = tau[j] - h[j] - fc_dir[j]
        if stuck[j] != 0.0:
            nst += 1
    if nst == 0:
        solve_spd3_into(M, h, ddq)
        return
    for i in range(3):
        for j in range(3):
            A[i, j] = M[i, j]
    for j in range(3):
        if stuck[j] != 0.0:
            for c in range(3):
                A[j, c] = 0.0
            A[j, j] = 1.0
            h[j] = 0.0
    _solve3(A, h, ddq)


@njit(cache=True, nogil=True, inline="always")
def stick_slip_mode(chi, jp, fc, fs, v_stick, tr, dq, tau, stuck, fc_dir, M, h, A, ddq):
    """Decide per joint for this sample: stuck (held by static friction) or sliding, and the Coulomb sign
    (``tr``: the trigonometry of the sample's angles)."""
    for j in range(3):
        stuck[j] = 1.0 if fs[j] > 0.0 and abs(dq[j]) < v_stick else 0.0
        fc_dir[j] = fc[j] * np.sign(dq[j]) if stuck[j] == 0.0 else 0.0
    for _ in range(3):
        if not (stuck[0] != 0.0 or stuck[1] != 0.0 or stuck[2] != 0.0):
            return
        plant_accel(chi, jp, fc_dir, stuck, tr, dq, tau, M, h, A, ddq)
        # torque static friction must supply on each stuck joint: tau - (C + G + F) - (M ddq)
        model_terms_trig_into(chi, jp, tr, dq, M, h)
        worst = -1
        excess = 0.0
        fsign = 0.0
        for j in range(3):
            if stuck[j] != 0.0:
                f = tau[j] - h[j] - (M[j, 0] * ddq[0] + M[j, 1] * ddq[1] + M[j, 2] * ddq[2])
                if abs(f) - fs[j] > excess:
                    excess = abs(f) - fs[j]
                    worst = j
                    fsign = np.sign(f)
        if worst < 0:
            return
        stuck[worst] = 0.0  # breaks away, sliding in the direction of the net torque
        fc_dir[worst] = fc[worst] * fsign


@njit(cache=True, nogil=True, inline="always")
def _exact_trig(q, sq, cq):
    """sin and cos of the joint angles ``q`` into ``sq``, ``cq``; their ``trig_from`` tuple."""
    for j in range(3):
        sq[j] = np.sin(q[j])
        cq[j] = np.cos(q[j])
    return trig_from(sq[0], cq[0], sq[1], cq[1], sq[2], cq[2])


@njit(cache=True, nogil=True, inline="always")
def _stage_trig(q, sq, cq, f, v, ss, cs):
    """The trigonometry at the Runge-Kutta stage ``q + f v`` from that of ``q`` (``llrr.dynamics.sincos_step``)."""
    for j in range(3):
        ss[j], cs[j] = sincos_step(q[j], sq[j], cq[j], f * v[j])
    return trig_from(ss[0], cs[0], ss[1], cs[1], ss[2], cs[2])


#: rows of plant_step's scratch: M (0-2), A (3-5), h, stuck (1.0 or 0.0), fc_dir, (free), dqs, k1q, k1v, k2q,
#: k2v, k3q, k3v, k4q, k4v, dq0, sin q, cos q, sin and cos at a stage
PLANT_SCRATCH = 24


@njit(cache=True, nogil=True, inline="always")
def plant_step(chi, jp, fc, fs, v_stick, substeps, dt, q, dq, tmp, ddq_first, ws, trig_ready):
    """Advance the true plant over one sample (RK4 with ``substeps``) under the held torque ``tmp``.

    ``ws`` (PLANT_SCRATCH, 3) scratch.  Each stage's trigonometry comes from that of the sample's angles
    (:func:`_stage_trig`); with ``trig_ready`` the caller has put sin q and cos q in rows 20 and 21.
    """
    if ws.shape[0] < PLANT_SCRATCH:
        raise ValueError("plant_step: ws must have PLANT_SCRATCH (24) rows")
    M, A, h, stuck, fc_dir = ws[0:3], ws[3:6], ws[6], ws[7], ws[8]
    dqs, k1q, k1v, k2q, k2v, k3q, k3v, k4q, k4v, dq0 = (ws[10], ws[11], ws[12], ws[13], ws[14], ws[15], ws[16],
                                                        ws[17], ws[18], ws[19])
    sq, cq, ss, cs = ws[20], ws[21], ws[22], ws[23]
    hs = dt / substeps
    coulomb = fc[0] > 0.0 or fc[1] > 0.0 or fc[2] > 0.0 or fs[0] > 0.0 or fs[1] > 0.0 or fs[2] > 0.0
    for s in range(substeps):
        if s == 0 and trig_ready:
            tr = trig_from(sq[0], cq[0], sq[1], cq[1], sq[2], cq[2])
        else:
            tr = _exact_trig(q, sq, cq)
        if coulomb:
            stick_slip_mode(chi, jp, fc, fs, v_stick, tr, dq, tmp, stuck, fc_dir, M, h, A, k1v)
            for j in range(3):
                dq0[j] = dq[j]
                if stuck[j] != 0.0:
                    dq[j] = 0.0
        plant_accel(chi, jp, fc_dir, stuck, tr, dq, tmp, M, h, A, k1v)
        if s == 0:
            for j in range(3):
                ddq_first[j] = k1v[j]
        for j in range(3):
            k1q[j] = dq[j]
            dqs[j] = dq[j] + 0.5 * hs * k1v[j]
        tr = _stage_trig(q, sq, cq, 0.5 * hs, k1q, ss, cs)
        plant_accel(chi, jp, fc_dir, stuck, tr, dqs, tmp, M, h, A, k2v)
        for j in range(3):
            k2q[j] = dqs[j]
            dqs[j] = dq[j] + 0.5 * hs * k2v[j]
        tr = _stage_trig(q, sq, cq, 0.5 * hs, k2q, ss, cs)
        plant_accel(chi, jp, fc_dir, stuck, tr, dqs, tmp, M, h, A, k3v)
        for j in range(3):
            k3q[j] = dqs[j]
            dqs[j] = dq[j] + hs * k3v[j]
        tr = _stage_trig(q, sq, cq, hs, k3q, ss, cs)
        plant_accel(chi, jp, fc_dir, stuck, tr, dqs, tmp, M, h, A, k4v)
        for j in range(3):
            k4q[j] = dqs[j]
            q[j] += hs / 6.0 * (k1q[j] + 2.0 * k2q[j] + 2.0 * k3q[j] + k4q[j])
            dq[j] += hs / 6.0 * (k1v[j] + 2.0 * k2v[j] + 2.0 * k3v[j] + k4v[j])
        if coulomb:
            for j in range(3):
                # a sliding joint whose velocity reversed stopped within the step; the next one decides
                if fc_dir[j] != 0.0 and dq[j] * fc_dir[j] < 0.0:
                    dq[j] = 0.0


#: rows of the closed loop's scratch (``work``): controller (8), M (3), h, tmp, q, dq, plant (PLANT_SCRATCH),
#: the smooth plant's stages (11)
LOOP_WORK = 8 + 3 + 4 + PLANT_SCRATCH + 11


@loop_jit
def closed_loop_kernel(k0, k1, dt, substeps, traj, seg, chi_p, jp_p, fc_p, fs_p, v_stick, chi_c, jp_c, ctl, ctrl_mode,
                       noise, sens, vel_mode, state, rec, work):
    """Advance the loop over samples ``k0 <= k < k1`` writing row k of the record ``rec`` (11, n, 3)
    (packed arguments as :func:`sense_control_step`); ``work`` (LOOP_WORK, 3) zeros, the loop's scratch
    (the loop allocates nothing: ``llrr._jit.loop_jit``)."""
    scratch = work[0:8]
    M = work[8:11]
    h = work[11]
    tmp = work[12]
    q = work[13]
    dq = work[14]
    ws = work[15:15 + PLANT_SCRATCH]
    b = work[15 + PLANT_SCRATCH:LOOP_WORK]
    lag = ctl[4]
    for j in range(3):
        q[j] = state[j]
        dq[j] = state[3 + j]
    coulomb = fc_p[0] > 0.0 or fc_p[1] > 0.0 or fc_p[2] > 0.0 or fs_p[0] > 0.0 or fs_p[1] > 0.0 or fs_p[2] > 0.0
    sq, cq, k1v, k2v, k3v, k4v, k2q, k3q, ss, cs, dqs = (b[0], b[1], b[2], b[3], b[4], b[5], b[6], b[7], b[8],
                                                        b[9], b[10])
    hs = dt / substeps
    for k in range(k0, k1):
        sense_control_step(k, dt, traj, seg, chi_c, jp_c, ctl, ctrl_mode, noise, sens, vel_mode, state, q, dq, rec,
                           scratch)
        actuator_step(lag, state, rec[R_TAU, k], rec[R_INT, k], tmp)
        for j in range(3):
            rec[R_APP, k, j] = tmp[j] - rec[R_INT, k, j]
        if coulomb:
            for j in range(3):
                ws[20, j] = scratch[6, j]
                ws[21, j] = scratch[7, j]
            plant_step(chi_p, jp_p, fc_p, fs_p, v_stick, substeps, dt, q, dq, tmp, rec[R_DDQ, k], ws, True)
            continue
        # no dry friction: plain RK4 of the smooth model (the hot path of the paper's plant). It restates
        # plant_step's RK4 on purpose: without the stick-slip bookkeeping a sample costs less
        # (docs/benchmarks.md)
        for s in range(substeps):
            if s == 0:  # sin q, cos q of this sample: from sense_control_step
                for j in range(3):
                    sq[j] = scratch[6, j]
                    cq[j] = scratch[7, j]
                tr = trig_from(sq[0], cq[0], sq[1], cq[1], sq[2], cq[2])
            else:
                tr = _exact_trig(q, sq, cq)
            model_forward_trig_into(chi_p, jp_p, tr, dq, tmp, M, h, k1v)
            if s == 0:
                for j in range(3):
                    rec[R_DDQ, k, j] = k1v[j]
            for j in range(3):
                k2q[j] = dq[j] + 0.5 * hs * k1v[j]
            tr = _stage_trig(q, sq, cq, 0.5 * hs, dq, ss, cs)
            model_forward_trig_into(chi_p, jp_p, tr, k2q, tmp, M, h, k2v)
            for j in range(3):
                k3q[j] = dq[j] + 0.5 * hs * k2v[j]
            tr = _stage_trig(q, sq, cq, 0.5 * hs, k2q, ss, cs)
            model_forward_trig_into(chi_p, jp_p, tr, k3q, tmp, M, h, k3v)
            for j in range(3):
                dqs[j] = dq[j] + hs * k3v[j]
            tr = _stage_trig(q, sq, cq, hs, k3q, ss, cs)
            model_forward_trig_into(chi_p, jp_p, tr, dqs, tmp, M, h, k4v)
            for j in range(3):
                q[j] += hs / 6.0 * (dq[j] + 2.0 * k2q[j] + 2.0 * k3q[j] + dqs[j])
                dq[j] += hs / 6.0 * (k1v[j] + 2.0 * k2v[j] + 2.0 * k3v[j] + k4v[j])
    for j in range(3):
        state[j] = q[j]
        state[3 + j] = dq[j]


def fill_desired(traj, dt, rec) -> None:
    """The desired trajectory of every sample into the ``qd``, ``dqd``, ``ddqd`` rows of the record ``rec``
    (``llrr.simulation.trajectories.sos_fill``); ``traj`` packed as :func:`pack_inputs` packs it."""
    sos_fill(traj[0, :, 0].copy(), traj[1], traj[2], traj[3], dt, rec[R_QD], rec[R_DQD], rec[R_DDQD],
             np.empty((3,) + traj.shape[1:]))


def pack_inputs(b, noise_q, noise_dq, sig_q, sig_dq):
    """The packed arrays of :func:`sense_control_step` for a built scenario ``b``:
    ``(traj, ctl, noise, sens)``."""
    from .simulate import plant_arrays

    *_, lag = plant_arrays(b)
    tr = b.trajectory
    K = tr.amplitude.shape[1]
    traj = np.zeros((4, 3, K))
    traj[0, :, 0] = tr.offset
    traj[1], traj[2], traj[3] = tr.amplitude, tr.omega, tr.phase
    ones = np.ones(3)
    ctl = np.ascontiguousarray([b.true_params.saturation, b.kp * ones, b.kd * ones, b.ki * ones, lag], dtype=float)
    noise = np.ascontiguousarray(np.stack([np.asarray(noise_q, dtype=float), np.asarray(noise_dq, dtype=float)]))
    from ..model import J_OFF

    sens = np.ascontiguousarray([sig_q, sig_dq, np.full(3, b.quantisation),
                                 b.true_model.kernel_arrays()[1][J_OFF:J_OFF + 3]], dtype=float)
    return traj, ctl, noise, sens
