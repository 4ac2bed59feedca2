r"""Compiled per-sample steps of the estimators, and batch loops over them.

The batch loops call exactly the same step functions as the streaming objects,
so ``run(recording)`` and repeated ``step()`` give bit-identical numbers.

Every kernel takes the model as the two flat arrays of
:meth:`llrr.model.RobotModel.kernel_arrays`: ``chi`` (9,) and ``jp`` (joint terms).

State vectors (flat float64 arrays, owned by the estimator objects):

* acceleration differentiator ``acc``: ``[dq_prev(3), biquad states(6), n_seen]``
* calibration regression filter ``fst``: 2 biquad states x (3 torque + 27 regressor channels)
* NDO ``z``: the observer state (3), the stiction output stage [held (3), stuck (3)], and the
  filtered velocity of the Coulomb term [vf (3), started]
* calibration ``cal``: ``[Gamma_tilde(3), chi_hat(9), P(81)]`` with ``P = K^{-1}``
"""

from __future__ import annotations

import numpy as np
from numba import njit

from .._jit import loop_jit

from ..dynamics import regressor_into, solve_spd3_into
from ..model import coulomb_sign_filter, joint_torque, model_terms_into, model_terms_vc_into, stiction_hold

ACC_SIZE = 10
RAW = np.array([1.0, 0.0, 0.0, 0.0, 0.0])
CAL_SIZE = 3 + 9 + 81
PAIR_SIZE = 10
NDO_SIZE = 13


@njit(cache=True, nogil=True, inline="always")
def biquad_step(coef, st, x, init):
    """Direct-form-II-transposed biquad ``y = H(z) x``; ``coef = [b0, b1, b2, a1, a2]``.

    ``st`` holds the two delay states.  With ``init`` the filter starts in the
    steady state for a constant input ``x`` (no start-up transient).
    """
    b0 = coef[0]
    b1 = coef[1]
    b2 = coef[2]
    a1 = coef[3]
    a2 = coef[4]
    if init:
        # steady state for constant x: y = x * sum(b) / (1 + a1 + a2)
        g = (b0 + b1 + b2) / (1.0 + a1 + a2)
        y = g * x
        st[1] = b2 * x - a2 * y
        st[0] = b1 * x - a1 * y + st[1]
    y = b0 * x + st[0]
    st[0] = b1 * x - a1 * y + st[1]
    st[1] = b2 * x - a2 * y
    return y


@njit(cache=True, nogil=True, inline="always")
def accel_step(acc, dq, dt, coef, ddq):
    """Backward difference ``ddq = (dq_k - dq_{k-1}) / Ts``, optionally low-passed.

    ``coef`` are biquad coefficients (``b0 = 1, rest 0`` for the raw derivative);
    ``acc`` = [dq_prev(3), filter states(6), n_seen].  The first sample has no
    predecessor: its derivative is 0.
    """
    first = acc[9] == 0.0
    if first:
        for j in range(3):
            acc[j] = dq[j]
        acc[9] = 1.0
    for j in range(3):
        raw = (dq[j] - acc[j]) / dt
        ddq[j] = biquad_step(coef, acc[3 + 2 * j:5 + 2 * j], raw, first)
        acc[j] = dq[j]


@njit(cache=True, nogil=True, inline="always")
def id_step(chi, jp, q, dq, tau_a, acc, dt, coef, M, h, ddq, out):
    r"""Inverse dynamics (eq. 2/21, consistent form, errata E6).

    .. math:: \hat\tau_{int} = \hat M(\hat\chi, q)\ddot q + \hat C + \hat G + F(\dot q) - \tau_a

    (``M`` includes the model's armature, ``F`` its friction and offset).
    """
    accel_step(acc, dq, dt, coef, ddq)
    model_terms_into(chi, jp, q, dq, M, h)
    for j in range(3):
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
    if z[12] == 0.0:  # (re)start: the estimate starts at 0, not at Y dq
        for j in range(3):
            z[j] = -(Y[j, 0] * dq[0] + Y[j, 1] * dq[1] + Y[j, 2] * dq[2])
    coulomb_sign_filter(jp, dq, dt, z[9:13])
    model_terms_vc_into(chi, jp, q, dq, z[9:12], M, h)  # Coulomb at the filtered velocity
    for j in range(3):
        p = Y[j, 0] * dq[0] + Y[j, 1] * dq[1] + Y[j, 2] * dq[2]
        out[j] = p
        r[j] = h[j] - tau_a[j] - p - z[j]  # u - z
    for i in range(3):
        for j in range(3):
            M[i, j] += dt * Y[i, j]
    solve_spd3_into(M, r, w)
    for j in range(3):
        z[j] += dt * (Y[j, 0] * w[0] + Y[j, 1] * w[1] + Y[j, 2] * w[2])
        out[j] += z[j]
    c0, c1, c2 = stiction_hold(jp, dq, z[3:9], out)
    z[0] += c0
    z[1] += c1
    z[2] += c2


@njit(cache=True, nogil=True)
def _chol9_solve(P, b, L, x):
    """Solve P x = b for SPD 9x9 ``P`` (Cholesky into scratch ``L``)."""
    n = 9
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
    ``pair`` = [q_prev(3), dq_prev(3), tau_prev(3), n_seen]; ``gram`` accumulates
    :math:`\sum W_f^TW_f` for the condition number.
    """
    n_seen = pair[9]
    pair[9] = n_seen + 1.0
    if n_seen == 0.0:
        for j in range(3):
            pair[j] = q[j]
            pair[3 + j] = dq[j]
            pair[6 + j] = tau_a[j]
        return
    first = n_seen == 1.0
    for j in range(3):
        ddq[j] = (dq[j] - pair[3 + j]) / dt
        if midpoint:
            x[j] = 0.5 * (q[j] + pair[j])
            x[3 + j] = 0.5 * (dq[j] + pair[3 + j])
            g[j] = pair[6 + j] - joint_torque(jp, j, x[3 + j])
        else:
            x[j] = q[j]
            x[3 + j] = dq[j]
            g[j] = tau_a[j] - joint_torque(jp, j, dq[j])
        pair[j] = q[j]
        pair[3 + j] = dq[j]
        pair[6 + j] = tau_a[j]
    regressor_into(x[0:3], x[3:6], ddq, W)
    filt = coef[0] != 1.0 or coef[1] != 0.0
    if filt:
        for i in range(3):
            for j in range(9):
                c = 6 + 2 * (9 * i + j)
                W[i, j] = biquad_step(coef, fst[c:c + 2], W[i, j], first)
    # residual r = Gamma~ + tau - W chi_hat ;  tau - W chi_hat stored in g
    for i in range(3):
        s = g[i]
        if filt:
            s = biquad_step(coef, fst[2 * i:2 * i + 2], s, first)
        for j in range(9):
            s -= W[i, j] * cal[3 + j]
        g[i] = s
        r[i] = cal[i] + s
    # P+ = P_min + decay (P - P_min) + 2 Ts W^T W ;  gram += W^T W
    for a in range(9):
        for b in range(a + 1):
            wtw = W[0, a] * W[0, b] + W[1, a] * W[1, b] + W[2, a] * W[2, b]
            idx = 12 + 9 * a + b
            pab = cal[idx]
            mn = p_min if a == b else 0.0
            v = mn + decay * (pab - mn) + 2.0 * dt * wtw
            cal[idx] = v
            cal[12 + 9 * b + a] = v
            gram[a, b] += wtw
            if a != b:
                gram[b, a] += wtw
    # chi_hat += Ts P^{-1} W^T r
    for a in range(9):
        x[a] = W[0, a] * r[0] + W[1, a] * r[1] + W[2, a] * r[2]
    P = cal[12:].reshape((9, 9))
    _chol9_solve(P, x, L, r[3:12])
    for a in range(9):
        cal[3 + a] += dt * r[3 + a]
    # Gamma~ += Ts (tau - W chi_hat - alpha/2 Gamma~)
    for i in range(3):
        cal[i] += dt * (g[i] - 0.5 * alpha * cal[i])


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
    """``W`` (3, 9), ``ddq`` (3,), ``r`` (12,), ``g`` (3,), ``L`` (9, 9) zeros, ``x`` (9,): scratch."""
    for k in range(q.shape[0]):
        cal_step(cal, jp, q[k], dq[k], tau_a[k], pair, dt, coef, fst, alpha, decay, p_min, midpoint, W, ddq, r, g, L,
                 x, gram)
        if every > 0 and k % every == 0:
            for a in range(9):
                chi_hist[k // every, a] = cal[3 + a]
