r"""Compiled per-sample steps of the estimators, and batch loops over them.

The batch loops call exactly the same step functions as the streaming objects,
so ``run(recording)`` and repeated ``step()`` give bit-identical numbers.

Every kernel takes the model as the two flat arrays of
:meth:`llrr.model.RobotModel.kernel_arrays`: ``chi`` (9,) and ``jp`` (joint terms).

State vectors (flat float64 arrays, owned by the estimator objects), each with its layout table below
(named offsets; a per-joint block is ``X0 + j``):

* acceleration differentiator ``acc`` (``A_*``): ``[dq_prev(3), biquad states(6), n_seen]``
* calibration regression filter ``fst`` (``F_*``): 2 biquad states x (3 torque + 27 regressor channels)
* NDO ``z`` (``Z_*``): the observer state (3), the stiction output stage [held (3), stuck (3)], and the
  filtered velocity of the Coulomb term [vf (3), started]
* calibration ``cal`` (``CAL_*``): ``[Gamma_tilde(3), chi_hat(9), P(81)]`` with ``P = K^{-1}``, and its sample
  pairing ``pair`` (``PR_*``): ``[q_prev(3), dq_prev(3), tau_prev(3), n_seen]``
"""

from __future__ import annotations

import numpy as np
from numba import njit

from .._jit import loop_jit

from ..dynamics import N3, N_BASE, regressor_into, solve_spd3_into
from ..model import (HOLD_SIZE, SIGN_FILTER_SIZE, coulomb_sign_filter, joint_torque, model_terms_into,
                     model_terms_vc_into, stiction_hold)

# ----------------------------------------------------------------------------
# layout tables (docs/conventions.md, "Packed arrays"); module-level ints are compile-time constants to numba
# ----------------------------------------------------------------------------
#: biquad coefficients ``coef`` [b0, b1, b2, a1, a2] and its delay states ``st`` (BQ_STATES,)
BQ_B0, BQ_B1, BQ_B2, BQ_A1, BQ_A2 = 0, 1, 2, 3, 4
BQ_SIZE = 5
BQ_S1, BQ_S2 = 0, 1  # the two delay states of the transposed direct form II
BQ_STATES = 2
#: the identity filter (raw signal)
RAW = np.array([1.0, 0.0, 0.0, 0.0, 0.0])

#: acceleration differentiator ``acc`` (ACC_SIZE,)
A_DQ_PREV = 0  # the previous velocity (N3) [rad/s]
A_FILTER = A_DQ_PREV + N3  # joint j's biquad states at A_FILTER + BQ_STATES j (BQ_STATES N3)
A_SEEN = A_FILTER + BQ_STATES * N3  # 1.0 once a sample has been seen
ACC_SIZE = A_SEEN + 1  # 10

#: NDO state ``z`` (NDO_SIZE,)
Z_Z = 0  # the observer state z = tau_int_hat - Y dq (N3) [N m]
Z_HOLD = Z_Z + N3  # the stiction output stage (HOLD_SIZE: held (N3), stuck (N3))
Z_VF = Z_HOLD + HOLD_SIZE  # the Coulomb term's filtered velocity (SIGN_FILTER_SIZE: vf (N3), started)
Z_STARTED = Z_VF + N3  # the sign filter's started flag: 0.0 (re)starts the observer
NDO_SIZE = Z_VF + SIGN_FILTER_SIZE  # 13

#: online calibration state ``cal`` (CAL_SIZE,)
CAL_GAMMA = 0  # Gamma_tilde (N3) [N m s]
CAL_CHI = CAL_GAMMA + N3  # chi_hat (N_BASE)
CAL_P = CAL_CHI + N_BASE  # P = K^{-1}, row-major (N_BASE x N_BASE)
CAL_SIZE = CAL_P + N_BASE * N_BASE  # 93

#: the calibration's sample pairing ``pair`` (PAIR_SIZE,)
PR_Q = 0  # the previous sample's q (N3)
PR_DQ = PR_Q + N3  # its dq (N3)
PR_TAU = PR_DQ + N3  # its tau_a (N3)
PR_SEEN = PR_TAU + N3  # samples seen
PAIR_SIZE = PR_SEEN + 1  # 10

#: the calibration's regression filter ``fst`` (FST_SIZE,): BQ_STATES per channel
F_TAU = 0  # torque channel i at F_TAU + BQ_STATES i (N3 channels)
F_W = F_TAU + BQ_STATES * N3  # regressor entry (i, j) at F_W + BQ_STATES (N_BASE i + j) (N3 N_BASE channels)
FST_SIZE = F_W + BQ_STATES * N3 * N_BASE  # 60

#: cal_step's scratch ``x`` (N_BASE,): the regression row's state, then W^T r
CX_Q = 0  # q of the row (N3)
CX_DQ = CX_Q + N3  # dq of the row (N3)
#: cal_step's scratch ``r`` (CAL_R_SIZE,)
CR_RES = 0  # the residual Gamma~ + tau - W chi_hat (N3)
CR_STEP = CR_RES + N3  # P^{-1} W^T r (N_BASE)
CAL_R_SIZE = CR_STEP + N_BASE  # 12


@njit(cache=True, nogil=True, inline="always")
def biquad_step(coef, st, x, init):
    """Direct-form-II-transposed biquad ``y = H(z) x``; ``coef = [b0, b1, b2, a1, a2]``.

    ``st`` holds the two delay states.  With ``init`` the filter starts in the
    steady state for a constant input ``x`` (no start-up transient).
    """
    b0 = coef[BQ_B0]
    b1 = coef[BQ_B1]
    b2 = coef[BQ_B2]
    a1 = coef[BQ_A1]
    a2 = coef[BQ_A2]
    if init:
        # steady state for constant x: y = x * sum(b) / (1 + a1 + a2)
        g = (b0 + b1 + b2) / (1.0 + a1 + a2)
        y = g * x
        st[BQ_S2] = b2 * x - a2 * y
        st[BQ_S1] = b1 * x - a1 * y + st[BQ_S2]
    y = b0 * x + st[BQ_S1]
    st[BQ_S1] = b1 * x - a1 * y + st[BQ_S2]
    st[BQ_S2] = b2 * x - a2 * y
    return y


@njit(cache=True, nogil=True, inline="always")
def accel_step(acc, dq, dt, coef, ddq):
    """Backward difference ``ddq = (dq_k - dq_{k-1}) / Ts``, optionally low-passed.

    ``coef`` are biquad coefficients (``b0 = 1, rest 0`` for the raw derivative);
    ``acc`` = [dq_prev(3), filter states(6), n_seen].  The first sample has no
    predecessor: its derivative is 0.
    """
    first = acc[A_SEEN] == 0.0
    if first:
        for j in range(N3):
            acc[A_DQ_PREV + j] = dq[j]
        acc[A_SEEN] = 1.0
    for j in range(N3):
        raw = (dq[j] - acc[A_DQ_PREV + j]) / dt
        f = A_FILTER + BQ_STATES * j
        ddq[j] = biquad_step(coef, acc[f:f + BQ_STATES], raw, first)
        acc[A_DQ_PREV + j] = dq[j]


@njit(cache=True, nogil=True, inline="always")
def id_step(chi, jp, q, dq, tau_a, acc, dt, coef, M, h, ddq, out):
    r"""Inverse dynamics (eq. 2/21, consistent form, errata E6).

    .. math:: \hat\tau_{int} = \hat M(\hat\chi, q)\ddot q + \hat C + \hat G + F(\dot q) - \tau_a

    (``M`` includes the model's armature, ``F`` its friction and offset).
    """
    accel_step(acc, dq, dt, coef, ddq)
    model_terms_into(chi, jp, q, dq, M, h)
    for j in range(N3):
        out[j] = M[j, 0] * ddq[0] + M[j, 1] * ddq[1] + M[j, 2] * ddq[2] + h[j] - tau_a[j]


@njit(cache=True, nogil=True, inline="always")
def ndo_step(chi, jp, Y, q, dq, tau_a, z, dt, M, h, r, w, out):
    r"""Nonlinear disturbance observer (eqs. 6-8 / 23, consistent form), implicit Euler.

    Continuous time, with :math:`L = Y \hat M^{-1}`, :math:`p = Y \dot q`, :math:`Y = X^{-1}`:

    .. math::
        \dot z = -L z + L(\hat C + \hat G + F(\dot q) - \tau_a - p),\qquad \hat\tau_{int} = z + p

    so that :math:`\dot{\hat\tau}_{int} = L(\tau_{int} - \hat\tau_{int})`.  Backward Euler over one
    sample, ``z+ = z + Ts Y (M + Ts Y)^{-1} (u - z)``, is stable for every SPD
    ``Y`` (errata E10).  ``z`` is updated in place; ``out`` gets ``z+ + p``, then the
    stiction output stage (:func:`llrr.model.stiction_hold`; inactive without Coulomb friction).
    """
    if z[Z_STARTED] == 0.0:  # (re)start: the estimate starts at 0, not at Y dq
        for j in range(N3):
            z[Z_Z + j] = -(Y[j, 0] * dq[0] + Y[j, 1] * dq[1] + Y[j, 2] * dq[2])
    coulomb_sign_filter(jp, dq, dt, z[Z_VF:Z_VF + SIGN_FILTER_SIZE])
    model_terms_vc_into(chi, jp, q, dq, z[Z_VF:Z_VF + N3], M, h)  # Coulomb at the filtered velocity
    for j in range(N3):
        p = Y[j, 0] * dq[0] + Y[j, 1] * dq[1] + Y[j, 2] * dq[2]
        out[j] = p
        r[j] = h[j] - tau_a[j] - p - z[Z_Z + j]  # u - z
    for i in range(N3):
        for j in range(N3):
            M[i, j] += dt * Y[i, j]
    solve_spd3_into(M, r, w)
    for j in range(N3):
        z[Z_Z + j] += dt * (Y[j, 0] * w[0] + Y[j, 1] * w[1] + Y[j, 2] * w[2])
        out[j] += z[Z_Z + j]
    c0, c1, c2 = stiction_hold(jp, dq, z[Z_HOLD:Z_HOLD + HOLD_SIZE], out)
    z[Z_Z] += c0
    z[Z_Z + 1] += c1
    z[Z_Z + 2] += c2


@njit(cache=True, nogil=True)
def _chol9_solve(P, b, L, x):
    """Solve P x = b for SPD 9x9 ``P`` (Cholesky into scratch ``L``)."""
    n = N_BASE
    for i in range(n):
        for j in range(i + 1):
            s = P[i, j]
            for k in range(j):
                s -= L[i, k] * L[j, k]
            if i == j:
                L[i, i] = np.sqrt(s)
            else:
                L[i, j] = s / L[j, j]
    for i in range(n):
        s = b[i]
        for k in range(i):
            s -= L[i, k] * x[k]
        x[i] = s / L[i, i]
    for i in range(n - 1, -1, -1):
        s = x[i]
        for k in range(i + 1, n):
            s -= L[k, i] * x[k]
        x[i] = s / L[i, i]


@njit(cache=True, nogil=True, inline="always")
def cal_step(cal, jp, q, dq, tau_a, pair, dt, coef, fst, alpha, decay, p_min, midpoint, W, ddq, r, g, L, x, gram):
    r"""Online parameter estimation (Riani, eq. 17 corrected, errata E7/E8), information form.

    Continuous time, :math:`\tau = \tau_a - F(\dot q)` (the model's friction known, subject relaxed):

    .. math::
        \dot{\tilde\Gamma} = \tau - W\hat\chi - \tfrac{\alpha}{2}\tilde\Gamma,\quad
        \dot{\hat\chi} = K W^T(\tilde\Gamma + \tau - W\hat\chi),\quad
        \dot P = 2W^TW - \alpha(P - P_{min}),\ K = P^{-1}

    ``P_min = 0`` is exactly the paper's :math:`\dot K = -2KW^TWK + \alpha K`; a
    positive ``P_min`` bounds ``K <= P_min^{-1}`` (no wind-up without excitation).
    Discretised with the new ``P`` in the gain (semi-implicit, stable).

    Sample pairing (errata E12c): with ``midpoint`` the regression row for sample
    k-1 is formed when sample k arrives, from the held torque ``tau_a[k-1]``, the
    midpoint state and the forward difference ``(dq_k - dq_{k-1}) / Ts`` (exact for
    a zero-order-hold actuator up to O(Ts^2)); otherwise the paper-literal
    backward difference at sample k.

    Regression filter (errata E12b): every entry of W and of tau passes through
    the same biquad ``coef``; as the model is linear in chi, ``W_f chi = tau_f``
    still holds while the differentiated sensor noise is removed.  ``coef = RAW``
    disables it.  ``fst`` holds 2 states for each of the 27 + 3 channels.
    ``pair`` = [q_prev(3), dq_prev(3), tau_prev(3), n_seen] (``PR_*``); ``gram`` accumulates
    :math:`\sum W_f^TW_f` for the condition number.
    """
    n_seen = pair[PR_SEEN]
    pair[PR_SEEN] = n_seen + 1.0
    if n_seen == 0.0:
        for j in range(N3):
            pair[PR_Q + j] = q[j]
            pair[PR_DQ + j] = dq[j]
            pair[PR_TAU + j] = tau_a[j]
        return
    first = n_seen == 1.0
    for j in range(N3):
        ddq[j] = (dq[j] - pair[PR_DQ + j]) / dt
        if midpoint:
            x[CX_Q + j] = 0.5 * (q[j] + pair[PR_Q + j])
            x[CX_DQ + j] = 0.5 * (dq[j] + pair[PR_DQ + j])
            g[j] = pair[PR_TAU + j] - joint_torque(jp, j, x[CX_DQ + j])
        else:
            x[CX_Q + j] = q[j]
            x[CX_DQ + j] = dq[j]
            g[j] = tau_a[j] - joint_torque(jp, j, dq[j])
        pair[PR_Q + j] = q[j]
        pair[PR_DQ + j] = dq[j]
        pair[PR_TAU + j] = tau_a[j]
    regressor_into(x[CX_Q:CX_Q + N3], x[CX_DQ:CX_DQ + N3], ddq, W)
    filt = coef[BQ_B0] != 1.0 or coef[BQ_B1] != 0.0
    if filt:
        for i in range(N3):
            for j in range(N_BASE):
                c = F_W + BQ_STATES * (N_BASE * i + j)
                W[i, j] = biquad_step(coef, fst[c:c + BQ_STATES], W[i, j], first)
    # residual r = Gamma~ + tau - W chi_hat ;  tau - W chi_hat stored in g
    for i in range(N3):
        s = g[i]
        if filt:
            c = F_TAU + BQ_STATES * i
            s = biquad_step(coef, fst[c:c + BQ_STATES], s, first)
        for j in range(N_BASE):
            s -= W[i, j] * cal[CAL_CHI + j]
        g[i] = s
        r[CR_RES + i] = cal[CAL_GAMMA + i] + s
    # P+ = P_min + decay (P - P_min) + 2 Ts W^T W ;  gram += W^T W
    for a in range(N_BASE):
        for b in range(a + 1):
            wtw = W[0, a] * W[0, b] + W[1, a] * W[1, b] + W[2, a] * W[2, b]
            idx = CAL_P + N_BASE * a + b
            pab = cal[idx]
            mn = p_min if a == b else 0.0
            v = mn + decay * (pab - mn) + 2.0 * dt * wtw
            cal[idx] = v
            cal[CAL_P + N_BASE * b + a] = v
            gram[a, b] += wtw
            if a != b:
                gram[b, a] += wtw
    # chi_hat += Ts P^{-1} W^T r
    for a in range(N_BASE):
        x[a] = W[0, a] * r[CR_RES] + W[1, a] * r[CR_RES + 1] + W[2, a] * r[CR_RES + 2]
    P = cal[CAL_P:].reshape((N_BASE, N_BASE))
    _chol9_solve(P, x, L, r[CR_STEP:CR_STEP + N_BASE])
    for a in range(N_BASE):
        cal[CAL_CHI + a] += dt * r[CR_STEP + a]
    # Gamma~ += Ts (tau - W chi_hat - alpha/2 Gamma~)
    for i in range(N3):
        cal[CAL_GAMMA + i] += dt * (g[i] - 0.5 * alpha * cal[CAL_GAMMA + i])


# ----------------------------------------------------------------------------
# batch loops
# ----------------------------------------------------------------------------
# The batch loops allocate nothing (their scratch comes from the caller) and are compiled without numba's
# reference counting (llrr._jit.loop_jit): 3-4x faster, the same numbers.
@loop_jit
def id_batch(chi, jp, q, dq, tau_a, acc, dt, coef, M, h, out, ddq_out):
    for k in range(q.shape[0]):
        id_step(chi, jp, q[k], dq[k], tau_a[k], acc, dt, coef, M, h, ddq_out[k], out[k])


@loop_jit
def ndo_batch(chi, jp, Y, q, dq, tau_a, z, dt, M, h, r, w, out):
    for k in range(q.shape[0]):
        ndo_step(chi, jp, Y, q[k], dq[k], tau_a[k], z, dt, M, h, r, w, out[k])


@loop_jit
def cal_batch(cal, jp, q, dq, tau_a, pair, dt, coef, fst, alpha, decay, p_min, midpoint, gram, chi_hist, every,
              W, ddq, r, g, L, x):
    """``W`` (3, 9), ``ddq`` (3,), ``r`` (CAL_R_SIZE,), ``g`` (3,), ``L`` (9, 9) zeros, ``x`` (9,): scratch."""
    for k in range(q.shape[0]):
        cal_step(cal, jp, q[k], dq[k], tau_a[k], pair, dt, coef, fst, alpha, decay, p_min, midpoint, W, ddq, r, g, L,
                 x, gram)
        if every > 0 and k % every == 0:
            for a in range(N_BASE):
                chi_hist[k // every, a] = cal[CAL_CHI + a]
