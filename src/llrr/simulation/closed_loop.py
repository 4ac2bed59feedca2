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
from ..dynamics import N3, sincos_step, solve_spd3_into, trig_from
from ..model import model_forward_trig_into, model_terms_trig_into
from .interaction import profile_eval_into
from .trajectories import sos_fill

__all__ = ["closed_loop_kernel", "LOOP_WORK", "fill_desired", "sense_control_step", "actuator_step", "STATE_SIZE", "CONTROL_CTC",
           "CONTROL_NONE", "FIELDS", "pack_inputs", "plant_arrays", "initial_state"]

# ----------------------------------------------------------------------------
# layout tables of the packed arrays (docs/conventions.md, "Packed arrays").  Module-level ints are
# compile-time constants to numba: indexing through them gives the machine code of the literals.
# A per-joint block of N3 is ``X0 + j``.
# ----------------------------------------------------------------------------
#: carried state ``state`` (STATE_SIZE,)
S_Q = 0  # q (N3): true joint angles [rad]
S_DQ = S_Q + N3  # dq (N3): true joint velocities [rad/s]
S_QM_PREV = S_DQ + N3  # previous measured q (N3): the differentiated velocity's [rad]
S_INT_E = S_QM_PREV + N3  # integral of the tracking error e (N3) [rad s]
S_TAU_APP = S_INT_E + N3  # applied (lagged) actuator torque (N3) [N m]
S_LAG_STARTED = S_TAU_APP + N3  # 1.0 once the lag has taken its first command
STATE_SIZE = S_LAG_STARTED + 1  # 16
CONTROL_CTC = 0
CONTROL_NONE = 1
#: velocity sensor ``vel_mode``: measured (plus noise) or differentiated from the measured angle
VEL_MEASURED = 0
VEL_DIFFERENTIATED = 1

#: the rows of the (RECORD_ROWS, n, N3) record ``rec`` the loop writes, in order
FIELDS = ("q_true", "dq_true", "q_meas", "dq_meas", "tau_a", "tau_int", "qd", "dqd", "ddqd", "ddq_true",
          "tau_applied")
R_QT, R_DQT, R_QM, R_DQM, R_TAU, R_INT, R_QD, R_DQD, R_DDQD, R_DDQ, R_APP = range(11)
RECORD_ROWS = len(FIELDS)

#: desired trajectory ``traj`` (TRAJ_ROWS, N3, K): a sum of K sines per joint
T_OFFSET = 0  # offset, in column 0 [rad]
T_AMP = 1  # amplitudes [rad]
T_OMEGA = 2  # angular frequencies [rad/s]
T_PHASE = 3  # phases [rad]
TRAJ_ROWS = 4

#: controller ``ctl`` (CTL_ROWS, N3)
C_SAT = 0  # saturation [N m]
C_KP = 1  # proportional gain [1/s^2]
C_KD = 2  # derivative gain (Kp Td) [1/s]
C_KI = 3  # integral gain [1/s^3]
C_LAG = 4  # actuator lag factor exp(-Ts / T) (0: no lag)
CTL_ROWS = 5

#: standard-normal sensor noise ``noise`` (NOISE_ROWS, n, N3)
N_Q = 0  # of the angle
N_DQ = 1  # of the velocity
NOISE_ROWS = 2

#: sensors ``sens`` (SENS_ROWS, N3)
SN_SIGMA_Q = 0  # noise std of q [rad]
SN_SIGMA_DQ = 1  # noise std of dq [rad/s]
SN_QUANT = 2  # encoder quantisation step (0: none) [rad]
SN_OFFSET = 3  # the true plant's joint offset torque [N m] (MuJoCo applies it through qfrc_applied)
SENS_ROWS = 4

#: rows of sense_control_step's ``scratch`` (SCRATCH_ROWS, N3)
X_M = 0  # the controller's M (N3 rows)
X_H = X_M + N3  # its C + G + F
X_V = X_H + 1  # the commanded acceleration v
X_FREE = X_V + 1  # free (the MuJoCo loop's applied torque)
X_SIN = X_FREE + 1  # sin q of the true angles (the plant's first stage reuses them)
X_COS = X_SIN + 1  # cos q
SCRATCH_ROWS = X_COS + 1  # 8


@njit(cache=True, nogil=True)
def sense_control_step(k, dt, traj, seg, chi_c, jp_c, ctl, ctrl_mode, noise, sens, vel_mode, state, q, dq, rec,
                       scratch):
    """Sensors and computed-torque control of sample k from the true state (q, dq); writes row k of ``rec``,
    whose desired-trajectory rows (``qd``, ``dqd``, ``ddqd``) :func:`fill_desired` has filled.

    Packed arguments (each array argument of a per-sample call costs; measured 0.5 us a sample with one
    array each, docs/benchmarks.md): ``traj`` (TRAJ_ROWS, 3, K) the desired trajectory (rows ``T_*``: offset in
    ``traj[T_OFFSET, :, 0]``, amplitude, omega, phase); ``ctl`` (CTL_ROWS, 3) rows ``C_*`` saturation, kp, kd, ki,
    lag factor; ``noise`` (NOISE_ROWS, n, 3) the standard-normal noise of q and dq (``N_Q``, ``N_DQ``); ``sens``
    (SENS_ROWS, 3) rows ``SN_*`` sigma_q, sigma_dq, quantisation, joint offset;
    ``rec`` (11, n, 3) the record (order :data:`FIELDS`; ``tau_a`` gets the saturated command,
    ``tau_int`` the interaction torque); ``scratch`` (SCRATCH_ROWS, 3): rows ``X_*`` (M, C + G + F, v, free,
    and sin q, cos q of the true angles: the plant's first stage reuses them; the controller's model at the
    measured angles steps from them, ``llrr.dynamics.sincos_step``).  Layouts: the tables at the top of
    this module.
    """
    if scratch.shape[0] < SCRATCH_ROWS:
        raise ValueError("sense_control_step: scratch must have SCRATCH_ROWS (8) rows (X_SIN, X_COS: sin q, cos q)")
    t = k * dt
    qd = rec[R_QD, k]
    dqd = rec[R_DQD, k]
    ddqd = rec[R_DDQD, k]
    sq = scratch[X_SIN]
    cq = scratch[X_COS]
    profile_eval_into(seg, t, rec[R_INT, k])
    for j in range(N3):
        sq[j] = np.sin(q[j])
        cq[j] = np.cos(q[j])
        rec[R_QT, k, j] = q[j]
        rec[R_DQT, k, j] = dq[j]
        x = q[j] + sens[SN_SIGMA_Q, j] * noise[N_Q, k, j]
        if sens[SN_QUANT, j] > 0.0:
            x = np.round(x / sens[SN_QUANT, j]) * sens[SN_QUANT, j]
        rec[R_QM, k, j] = x
    for j in range(N3):
        if vel_mode == VEL_MEASURED:
            rec[R_DQM, k, j] = dq[j] + sens[SN_SIGMA_DQ, j] * noise[N_DQ, k, j]
        else:
            rec[R_DQM, k, j] = 0.0 if k == 0 else (rec[R_QM, k, j] - state[S_QM_PREV + j]) / dt
        state[S_QM_PREV + j] = rec[R_QM, k, j]
    qm = rec[R_QM, k]
    dqm = rec[R_DQM, k]
    if ctrl_mode == CONTROL_CTC:
        M = scratch[X_M:X_M + N3]
        cc = scratch[X_H]
        v = scratch[X_V]
        for j in range(N3):
            e = qd[j] - qm[j]
            de = dqd[j] - dqm[j]
            state[S_INT_E + j] += e * dt
            v[j] = ddqd[j] + ctl[C_KP, j] * e + ctl[C_KD, j] * de + ctl[C_KI, j] * state[S_INT_E + j]
        s0, c0 = sincos_step(q[0], sq[0], cq[0], qm[0] - q[0])
        s1, c1 = sincos_step(q[1], sq[1], cq[1], qm[1] - q[1])
        s2, c2 = sincos_step(q[2], sq[2], cq[2], qm[2] - q[2])
        model_terms_trig_into(chi_c, jp_c, trig_from(s0, c0, s1, c1, s2, c2), dqm, M, cc)
        for j in range(N3):
            uj = M[j, 0] * v[0] + M[j, 1] * v[1] + M[j, 2] * v[2] + cc[j]
            if uj > ctl[C_SAT, j]:
                uj = ctl[C_SAT, j]
            elif uj < -ctl[C_SAT, j]:
                uj = -ctl[C_SAT, j]
            rec[R_TAU, k, j] = uj
    else:
        for j in range(N3):
            rec[R_TAU, k, j] = 0.0


@njit(cache=True, nogil=True, inline="always")
def actuator_step(lag, state, u, tau_int, out):
    """Torque acting on the plant over the sample: first-order lag of the command plus tau_int.

    ``lag[j] = exp(-Ts / T_j)`` (0: no lag).  The lag starts from the first command
    (the robot is holding its posture when the log starts).
    """
    if state[S_LAG_STARTED] == 0.0:
        for j in range(N3):
            state[S_TAU_APP + j] = u[j]
        state[S_LAG_STARTED] = 1.0
    for j in range(N3):
        state[S_TAU_APP + j] = lag[j] * state[S_TAU_APP + j] + (1.0 - lag[j]) * u[j]
        out[j] = state[S_TAU_APP + j] + tau_int[j]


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
    for j in range(N3):
        h[j] = tau[j] - h[j] - fc_dir[j]
        if stuck[j] != 0.0:
            nst += 1
    if nst == 0:
        solve_spd3_into(M, h, ddq)
        return
    for i in range(N3):
        for j in range(N3):
            A[i, j] = M[i, j]
    for j in range(N3):
        if stuck[j] != 0.0:
            for c in range(N3):
                A[j, c] = 0.0
            A[j, j] = 1.0
            h[j] = 0.0
    _solve3(A, h, ddq)


@njit(cache=True, nogil=True, inline="always")
def stick_slip_mode(chi, jp, fc, fs, v_stick, tr, dq, tau, stuck, fc_dir, M, h, A, ddq):
    """Decide per joint for this sample: stuck (held by static friction) or sliding, and the Coulomb sign
    (``tr``: the trigonometry of the sample's angles)."""
    for j in range(N3):
        stuck[j] = 1.0 if fs[j] > 0.0 and abs(dq[j]) < v_stick else 0.0
        fc_dir[j] = fc[j] * np.sign(dq[j]) if stuck[j] == 0.0 else 0.0
    for _ in range(N3):
        if not (stuck[0] != 0.0 or stuck[1] != 0.0 or stuck[2] != 0.0):
            return
        plant_accel(chi, jp, fc_dir, stuck, tr, dq, tau, M, h, A, ddq)
        # torque static friction must supply on each stuck joint: tau - (C + G + F) - (M ddq)
        model_terms_trig_into(chi, jp, tr, dq, M, h)
        worst = -1
        excess = 0.0
        fsign = 0.0
        for j in range(N3):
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
    for j in range(N3):
        sq[j] = np.sin(q[j])
        cq[j] = np.cos(q[j])
    return trig_from(sq[0], cq[0], sq[1], cq[1], sq[2], cq[2])


@njit(cache=True, nogil=True, inline="always")
def _stage_trig(q, sq, cq, f, v, ss, cs):
    """The trigonometry at the Runge-Kutta stage ``q + f v`` from that of ``q`` (``llrr.dynamics.sincos_step``)."""
    for j in range(N3):
        ss[j], cs[j] = sincos_step(q[j], sq[j], cq[j], f * v[j])
    return trig_from(ss[0], cs[0], ss[1], cs[1], ss[2], cs[2])


#: rows of plant_step's scratch ``ws`` (PLANT_SCRATCH, N3)
P_M = 0  # the plant's M (N3 rows)
P_A = P_M + N3  # M with the stuck joints' rows replaced (N3 rows)
P_H = P_A + N3  # tau - (C + G + F) - Coulomb
P_STUCK = P_H + 1  # 1.0 for a stuck joint, else 0.0
P_FC_DIR = P_STUCK + 1  # signed Coulomb torque of a sliding joint
P_FREE = P_FC_DIR + 1  # free
P_DQS = P_FREE + 1  # the velocity at a stage
P_K1Q, P_K1V, P_K2Q, P_K2V, P_K3Q, P_K3V, P_K4Q, P_K4V = range(P_DQS + 1, P_DQS + 9)  # RK4 slopes of q, dq
P_DQ0 = P_K4V + 1  # dq at the start of the step
P_SIN = P_DQ0 + 1  # sin q of the step's angles (with trig_ready: the caller's)
P_COS = P_SIN + 1  # cos q
P_SIN_STAGE = P_COS + 1  # sin at a stage
P_COS_STAGE = P_SIN_STAGE + 1  # cos at a stage
PLANT_SCRATCH = P_COS_STAGE + 1  # 24


@njit(cache=True, nogil=True, inline="always")
def plant_step(chi, jp, fc, fs, v_stick, substeps, dt, q, dq, tmp, ddq_first, ws, trig_ready):
    """Advance the true plant over one sample (RK4 with ``substeps``) under the held torque ``tmp``.

    ``ws`` (PLANT_SCRATCH, 3) scratch.  Each stage's trigonometry comes from that of the sample's angles
    (:func:`_stage_trig`); with ``trig_ready`` the caller has put sin q and cos q in rows P_SIN and P_COS.
    """
    if ws.shape[0] < PLANT_SCRATCH:
        raise ValueError("plant_step: ws must have PLANT_SCRATCH (24) rows")
    M, A, h, stuck, fc_dir = ws[P_M:P_M + N3], ws[P_A:P_A + N3], ws[P_H], ws[P_STUCK], ws[P_FC_DIR]
    dqs, k1q, k1v, k2q, k2v, k3q, k3v, k4q, k4v, dq0 = (ws[P_DQS], ws[P_K1Q], ws[P_K1V], ws[P_K2Q], ws[P_K2V],
                                                        ws[P_K3Q], ws[P_K3V], ws[P_K4Q], ws[P_K4V], ws[P_DQ0])
    sq, cq, ss, cs = ws[P_SIN], ws[P_COS], ws[P_SIN_STAGE], ws[P_COS_STAGE]
    hs = dt / substeps
    coulomb = fc[0] > 0.0 or fc[1] > 0.0 or fc[2] > 0.0 or fs[0] > 0.0 or fs[1] > 0.0 or fs[2] > 0.0
    for s in range(substeps):
        if s == 0 and trig_ready:
            tr = trig_from(sq[0], cq[0], sq[1], cq[1], sq[2], cq[2])
        else:
            tr = _exact_trig(q, sq, cq)
        if coulomb:
            stick_slip_mode(chi, jp, fc, fs, v_stick, tr, dq, tmp, stuck, fc_dir, M, h, A, k1v)
            for j in range(N3):
                dq0[j] = dq[j]
                if stuck[j] != 0.0:
                    dq[j] = 0.0
        plant_accel(chi, jp, fc_dir, stuck, tr, dq, tmp, M, h, A, k1v)
        if s == 0:
            for j in range(N3):
                ddq_first[j] = k1v[j]
        for j in range(N3):
            k1q[j] = dq[j]
            dqs[j] = dq[j] + 0.5 * hs * k1v[j]
        tr = _stage_trig(q, sq, cq, 0.5 * hs, k1q, ss, cs)
        plant_accel(chi, jp, fc_dir, stuck, tr, dqs, tmp, M, h, A, k2v)
        for j in range(N3):
            k2q[j] = dqs[j]
            dqs[j] = dq[j] + 0.5 * hs * k2v[j]
        tr = _stage_trig(q, sq, cq, 0.5 * hs, k2q, ss, cs)
        plant_accel(chi, jp, fc_dir, stuck, tr, dqs, tmp, M, h, A, k3v)
        for j in range(N3):
            k3q[j] = dqs[j]
            dqs[j] = dq[j] + hs * k3v[j]
        tr = _stage_trig(q, sq, cq, hs, k3q, ss, cs)
        plant_accel(chi, jp, fc_dir, stuck, tr, dqs, tmp, M, h, A, k4v)
        for j in range(N3):
            k4q[j] = dqs[j]
            q[j] += hs / 6.0 * (k1q[j] + 2.0 * k2q[j] + 2.0 * k3q[j] + k4q[j])
            dq[j] += hs / 6.0 * (k1v[j] + 2.0 * k2v[j] + 2.0 * k3v[j] + k4v[j])
        if coulomb:
            for j in range(N3):
                # a sliding joint whose velocity reversed stopped within the step; the next one decides
                if fc_dir[j] != 0.0 and dq[j] * fc_dir[j] < 0.0:
                    dq[j] = 0.0


#: rows of the smooth plant's stages ``b`` (B_ROWS, N3), a block of the loop's scratch
B_SIN, B_COS = 0, 1  # sin q, cos q of the step's angles
B_K1V, B_K2V, B_K3V, B_K4V = 2, 3, 4, 5  # RK4 slopes of dq
B_K2Q, B_K3Q = 6, 7  # RK4 slopes of q (the first is dq)
B_SIN_STAGE, B_COS_STAGE = 8, 9  # sin and cos at a stage
B_DQS = 10  # the velocity at the last stage
B_ROWS = 11

#: rows of the closed loop's scratch ``work`` (LOOP_WORK, N3)
W_CTL = 0  # sense_control_step's scratch (SCRATCH_ROWS)
W_M = W_CTL + SCRATCH_ROWS  # the smooth plant's M (N3 rows)
W_H = W_M + N3  # its C + G + F
W_TMP = W_H + 1  # the torque acting over the sample (tau_app + tau_int)
W_Q = W_TMP + 1  # q
W_DQ = W_Q + 1  # dq
W_PLANT = W_DQ + 1  # plant_step's scratch (PLANT_SCRATCH)
W_B = W_PLANT + PLANT_SCRATCH  # the smooth plant's stages (B_ROWS)
LOOP_WORK = W_B + B_ROWS  # 50


@loop_jit
def closed_loop_kernel(k0, k1, dt, substeps, traj, seg, chi_p, jp_p, fc_p, fs_p, v_stick, chi_c, jp_c, ctl, ctrl_mode,
                       noise, sens, vel_mode, state, rec, work):
    """Advance the loop over samples ``k0 <= k < k1`` writing row k of the record ``rec`` (11, n, 3)
    (packed arguments as :func:`sense_control_step`); ``work`` (LOOP_WORK, 3) zeros, the loop's scratch
    (the loop allocates nothing: ``llrr._jit.loop_jit``)."""
    scratch = work[W_CTL:W_CTL + SCRATCH_ROWS]
    M = work[W_M:W_M + N3]
    h = work[W_H]
    tmp = work[W_TMP]
    q = work[W_Q]
    dq = work[W_DQ]
    ws = work[W_PLANT:W_PLANT + PLANT_SCRATCH]
    b = work[W_B:LOOP_WORK]
    lag = ctl[C_LAG]
    for j in range(N3):
        q[j] = state[S_Q + j]
        dq[j] = state[S_DQ + j]
    coulomb = fc_p[0] > 0.0 or fc_p[1] > 0.0 or fc_p[2] > 0.0 or fs_p[0] > 0.0 or fs_p[1] > 0.0 or fs_p[2] > 0.0
    sq, cq, k1v, k2v, k3v, k4v, k2q, k3q, ss, cs, dqs = (b[B_SIN], b[B_COS], b[B_K1V], b[B_K2V], b[B_K3V], b[B_K4V],
                                                        b[B_K2Q], b[B_K3Q], b[B_SIN_STAGE], b[B_COS_STAGE], b[B_DQS])
    hs = dt / substeps
    for k in range(k0, k1):
        sense_control_step(k, dt, traj, seg, chi_c, jp_c, ctl, ctrl_mode, noise, sens, vel_mode, state, q, dq, rec,
                           scratch)
        actuator_step(lag, state, rec[R_TAU, k], rec[R_INT, k], tmp)
        for j in range(N3):
            rec[R_APP, k, j] = tmp[j] - rec[R_INT, k, j]
        if coulomb:
            for j in range(N3):
                ws[P_SIN, j] = scratch[X_SIN, j]
                ws[P_COS, j] = scratch[X_COS, j]
            plant_step(chi_p, jp_p, fc_p, fs_p, v_stick, substeps, dt, q, dq, tmp, rec[R_DDQ, k], ws, True)
            continue
        # no dry friction: plain RK4 of the smooth model (the hot path of the paper's plant). It restates
        # plant_step's RK4 on purpose: without the stick-slip bookkeeping a sample costs less
        # (docs/benchmarks.md)
        for s in range(substeps):
            if s == 0:  # sin q, cos q of this sample: from sense_control_step
                for j in range(N3):
                    sq[j] = scratch[X_SIN, j]
                    cq[j] = scratch[X_COS, j]
                tr = trig_from(sq[0], cq[0], sq[1], cq[1], sq[2], cq[2])
            else:
                tr = _exact_trig(q, sq, cq)
            model_forward_trig_into(chi_p, jp_p, tr, dq, tmp, M, h, k1v)
            if s == 0:
                for j in range(N3):
                    rec[R_DDQ, k, j] = k1v[j]
            for j in range(N3):
                k2q[j] = dq[j] + 0.5 * hs * k1v[j]
            tr = _stage_trig(q, sq, cq, 0.5 * hs, dq, ss, cs)
            model_forward_trig_into(chi_p, jp_p, tr, k2q, tmp, M, h, k2v)
            for j in range(N3):
                k3q[j] = dq[j] + 0.5 * hs * k2v[j]
            tr = _stage_trig(q, sq, cq, 0.5 * hs, k2q, ss, cs)
            model_forward_trig_into(chi_p, jp_p, tr, k3q, tmp, M, h, k3v)
            for j in range(N3):
                dqs[j] = dq[j] + hs * k3v[j]
            tr = _stage_trig(q, sq, cq, hs, k3q, ss, cs)
            model_forward_trig_into(chi_p, jp_p, tr, dqs, tmp, M, h, k4v)
            for j in range(N3):
                q[j] += hs / 6.0 * (dq[j] + 2.0 * k2q[j] + 2.0 * k3q[j] + dqs[j])
                dq[j] += hs / 6.0 * (k1v[j] + 2.0 * k2v[j] + 2.0 * k3v[j] + k4v[j])
    for j in range(N3):
        state[S_Q + j] = q[j]
        state[S_DQ + j] = dq[j]


def fill_desired(traj, dt, rec) -> None:
    """The desired trajectory of every sample into the ``qd``, ``dqd``, ``ddqd`` rows of the record ``rec``
    (``llrr.simulation.trajectories.sos_fill``); ``traj`` packed as :func:`pack_inputs` packs it."""
    sos_fill(traj[T_OFFSET, :, 0].copy(), traj[T_AMP], traj[T_OMEGA], traj[T_PHASE], dt, rec[R_QD], rec[R_DQD],
             rec[R_DDQD], np.empty((3,) + traj.shape[1:]))


def plant_arrays(b):
    """Flat arrays of the compiled plant of a built scenario ``b``: chi, joint array (no Coulomb), F_c, F_s,
    lag factors."""
    pl = b.scenario.plant
    chi_p, jp = b.true_model.replace(coulomb=(0.0, 0.0, 0.0)).kernel_arrays()
    fc = np.array(pl.coulomb_nm, dtype=float)
    fs = np.array(pl.breakaway_nm, dtype=float)
    lag_s = np.array(pl.actuator_lag_s, dtype=float)
    lag = np.where(lag_s > 0, np.exp(-b.dt / np.where(lag_s > 0, lag_s, 1.0)), 0.0)
    return chi_p, jp, fc, fs, lag


def initial_state(q0) -> np.ndarray:
    """The carried state of a loop that starts at rest at the angles ``q0`` (N3,)."""
    state = np.zeros(STATE_SIZE)
    state[S_Q:S_Q + N3] = q0
    return state


def pack_inputs(b, noise_q, noise_dq, sig_q, sig_dq):
    """The packed arrays of :func:`sense_control_step` for a built scenario ``b``:
    ``(traj, ctl, noise, sens)`` (layouts ``T_*``, ``C_*``, ``N_*``, ``SN_*``)."""
    from ..model import J_OFF

    *_, lag = plant_arrays(b)
    tr = b.trajectory
    K = tr.amplitude.shape[1]
    traj = np.zeros((TRAJ_ROWS, N3, K))
    traj[T_OFFSET, :, 0] = tr.offset
    traj[T_AMP], traj[T_OMEGA], traj[T_PHASE] = tr.amplitude, tr.omega, tr.phase
    ones = np.ones(N3)
    ctl = np.empty((CTL_ROWS, N3))
    ctl[C_SAT] = b.true_params.saturation
    ctl[C_KP] = b.kp * ones
    ctl[C_KD] = b.kd * ones
    ctl[C_KI] = b.ki * ones
    ctl[C_LAG] = lag
    noise = np.empty((NOISE_ROWS,) + np.shape(noise_q))
    noise[N_Q] = noise_q
    noise[N_DQ] = noise_dq
    sens = np.empty((SENS_ROWS, N3))
    sens[SN_SIGMA_Q] = sig_q
    sens[SN_SIGMA_DQ] = sig_dq
    sens[SN_QUANT] = b.quantisation
    sens[SN_OFFSET] = b.true_model.kernel_arrays()[1][J_OFF:J_OFF + N3]
    return traj, ctl, noise, sens
