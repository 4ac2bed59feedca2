r"""Compiled closed loop: trajectory -> sensors -> computed-torque control ->
saturation -> plant (RK4), one sample period Ts at a time.

Per sample k (t_k = k Ts)::

    q_m, dq_m      = sensors(q(t_k), dq(t_k))                      noise, quantisation
    e, de          = q_d - q_m, dq_d - dq_m
    u              = M_c(q_m) (ddq_d + Kp e + Kp Td de + Ki int e) + C_c + G_c + F_v,c dq_m
    tau_a          = clip(u, -sat, sat)                             (Table 2)
    [t_k, t_k+Ts]  : M ddq + C + G + F_v dq = tau_a + tau_int(t_k)   true plant, RK4

The controller uses the *nominal, uncertain* base parameters ``chi_c``; the
plant the true ones.  Both tau_a and tau_int are held over the sample period
(zero-order hold), so the recorded ``tau_int[k]`` is exactly the torque that
acted on the plant during sample k.  The whole loop runs inside numba.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from ..dynamics import dynamics_terms_into, forward_dynamics_into
from .interaction import profile_eval_into
from .trajectories import sos_eval_into

__all__ = ["closed_loop_kernel", "STATE_SIZE", "CONTROL_CTC", "CONTROL_NONE"]

#: carried state: q (3), dq (3), previous measured q (3), integral of e (3)
STATE_SIZE = 12
CONTROL_CTC = 0
CONTROL_NONE = 1




@njit(cache=True, nogil=True)
def closed_loop_kernel(
    k0, k1, dt, substeps,
    tr_off, tr_amp, tr_om, tr_ph, seg,
    chi_p, fv_p, chi_c, fv_c, sat, kp, kd, ki, ctrl_mode,
    noise_q, noise_dq, sig_q, sig_dq, quant, vel_mode,
    state,
    q_true, dq_true, q_meas, dq_meas, tau_a, tau_int, qd, dqd, ddqd, ddq_true,
):
    """Advance the loop over samples ``k0 <= k < k1`` writing row k of each output."""
    M = np.empty((3, 3))
    h = np.empty(3)
    tmp = np.empty(3)
    qm = np.empty(3)
    dqm = np.empty(3)
    v = np.empty(3)
    u = np.empty(3)
    cc = np.empty(3)
    q = np.empty(3)
    dq = np.empty(3)
    qs = np.empty(3)
    dqs = np.empty(3)
    k1q = np.empty(3)
    k1v = np.empty(3)
    k2q = np.empty(3)
    k2v = np.empty(3)
    k3q = np.empty(3)
    k3v = np.empty(3)
    k4q = np.empty(3)
    k4v = np.empty(3)
    for j in range(3):
        q[j] = state[j]
        dq[j] = state[3 + j]
    hs = dt / substeps
    for k in range(k0, k1):
        t = k * dt
        sos_eval_into(tr_off, tr_amp, tr_om, tr_ph, t, qd[k], dqd[k], ddqd[k])
        profile_eval_into(seg, t, tau_int[k])
        for j in range(3):
            q_true[k, j] = q[j]
            dq_true[k, j] = dq[j]
            x = q[j] + sig_q[j] * noise_q[k, j]
            if quant[j] > 0.0:
                x = np.round(x / quant[j]) * quant[j]
            qm[j] = x
        for j in range(3):
            if vel_mode == 0:
                dqm[j] = dq[j] + sig_dq[j] * noise_dq[k, j]
            else:
                dqm[j] = 0.0 if k == 0 else (qm[j] - state[6 + j]) / dt
            state[6 + j] = qm[j]
            q_meas[k, j] = qm[j]
            dq_meas[k, j] = dqm[j]
        # ---- computed-torque control with the nominal model ----
        if ctrl_mode == 0:
            for j in range(3):
                e = qd[k, j] - qm[j]
                de = dqd[k, j] - dqm[j]
                state[9 + j] += e * dt
                v[j] = ddqd[k, j] + kp[j] * e + kd[j] * de + ki[j] * state[9 + j]
            dynamics_terms_into(chi_c, qm, dqm, M, cc)
            for j in range(3):
                uj = M[j, 0] * v[0] + M[j, 1] * v[1] + M[j, 2] * v[2] + cc[j] + fv_c[j] * dqm[j]
                if uj > sat[j]:
                    uj = sat[j]
                elif uj < -sat[j]:
                    uj = -sat[j]
                u[j] = uj
        else:
            u[0] = 0.0
            u[1] = 0.0
            u[2] = 0.0
        for j in range(3):
            tau_a[k, j] = u[j]
            tmp[j] = u[j] + tau_int[k, j]
        # ---- plant: RK4 with zero-order-hold actuator torque ----
        for s in range(substeps):
            forward_dynamics_into(chi_p, fv_p, q, dq, tmp, M, h, k1v)
            if s == 0:
                for j in range(3):
                    ddq_true[k, j] = k1v[j]
            for j in range(3):
                k1q[j] = dq[j]
                qs[j] = q[j] + 0.5 * hs * k1q[j]
                dqs[j] = dq[j] + 0.5 * hs * k1v[j]
            forward_dynamics_into(chi_p, fv_p, qs, dqs, tmp, M, h, k2v)
            for j in range(3):
                k2q[j] = dqs[j]
                qs[j] = q[j] + 0.5 * hs * k2q[j]
                dqs[j] = dq[j] + 0.5 * hs * k2v[j]
            forward_dynamics_into(chi_p, fv_p, qs, dqs, tmp, M, h, k3v)
            for j in range(3):
                k3q[j] = dqs[j]
                qs[j] = q[j] + hs * k3q[j]
                dqs[j] = dq[j] + hs * k3v[j]
            forward_dynamics_into(chi_p, fv_p, qs, dqs, tmp, M, h, k4v)
            for j in range(3):
                k4q[j] = dqs[j]
                q[j] += hs / 6.0 * (k1q[j] + 2.0 * k2q[j] + 2.0 * k3q[j] + k4q[j])
                dq[j] += hs / 6.0 * (k1v[j] + 2.0 * k2v[j] + 2.0 * k3v[j] + k4v[j])
    for j in range(3):
        state[j] = q[j]
        state[3 + j] = dq[j]
