r"""Compiled n-joint recursions over a tree of revolute joints (numba, ``cache=True``, no allocation).

The model is four flat arrays, built once by :class:`llrr.backends.chain.ChainBackend`:

* ``parent`` (n,) int64: parent joint of joint i (-1: the base), ``parent[i] < i``;
* ``geo`` (n, GEO): joint i's fixed placement in its parent's frame and its axis (layout :data:`GEO_R`,
  :data:`GEO_P`, :data:`GEO_AX`);
* ``theta`` (n, 10): standard link parameters ``[m, m c, I_O (xx, xy, yy, xz, yz, zz)]`` in the link frame,
  I about the frame's origin (Pinocchio's ``toDynamicParameters`` order);
* ``g`` (3,): gravity in the base frame [m/s²].

The size n is the arrays' (a value at run time, never a literal).  Every kernel writes into caller-owned
buffers: ``ws`` (n, :data:`WS`) holds the per-joint quantities of a pass (layout below), ``blk`` (12, 10)
the per-link regressor blocks.

Quantities of link i are expressed in its own frame ("body coordinates", Luh, Walker and Paul 1980):
:math:`E_i = R_i^T` maps the parent's frame into link i's, with :math:`R_i = R_{0,i}\,\mathrm{Rot}(a_i, q_i)`
(Rodrigues) and the joint's origin at :math:`p_i` in the parent's frame.  The recursions are those of
Featherstone, *Rigid Body Dynamics Algorithms* (Springer 2008), written with 3-vectors:

RNEA (Table 5.1), forward with :math:`\dot v_0 = -g` (gravity as a base acceleration)::

    w_i   = E_i w_p + a_i dq_i
    dw_i  = E_i dw_p + a_i ddq_i + (E_i w_p) x (a_i dq_i)
    dv_i  = E_i (dv_p + dw_p x p_i + w_p x (w_p x p_i))            origin acceleration
    f_i   = m dv_i + dw_i x mc + w_i x (w_i x mc)
    n_i   = I_O dw_i + w_i x (I_O w_i) + mc x dv_i                 about the origin

backward: :math:`\tau_i = a_i \cdot n_i`, :math:`f_p \mathrel{+}= R_i f_i`,
:math:`n_p \mathrel{+}= R_i n_i + p_i \times R_i f_i`.

CRBA (Table 6.2): composite inertias (m, mc, I_O) summed from the leaves,
:math:`I_p \mathrel{+}= R I R^T + 2 (x\cdot p)\mathbf 1 - p x^T - x p^T + m(\lVert p\rVert^2\mathbf 1 - p p^T)`,
:math:`x = R\,mc`; then the momentum of unit motion of joint i, :math:`(P, L) = (a_i \times mc^C_i,\ I^C_i a_i)`,
carried to each ancestor j: :math:`M_{ji} = a_j \cdot L`.

:math:`C^T\dot q` and :math:`p = M\dot q` (momentum observers): with :math:`H_i` the momentum of the subtree
of joint i about its origin (linear P, angular L) and :math:`(\omega_p, v_i)` the parent's velocity at
joint i's origin,

.. math:: p_i = a_i\cdot L_i,\qquad (C^T\dot q)_i = \frac{\partial T}{\partial q_i}
          = (\omega_p\times a_i)\cdot L_i + (v_i\times a_i)\cdot P_i

(moving joint i turns its subtree rigidly: :math:`\partial T/\partial q_i = (V_p\times S_i)^T H_i`;
:math:`C^T\dot q = \partial_q T` for any C with :math:`\dot M = C + C^T`, e.g. Pinocchio's).

Regressors: each link's wrench (or momentum) is linear in its own ten parameters through a 6 x 10 block;
carried once to the base frame and projected on the axis of every joint that supports the link
(:math:`\tau_k = a_k\cdot n + (o_k\times a_k)\cdot f`, all in the base frame, moments about its origin)
it fills the (n, 10 n) standard regressor :math:`Y(q,\dot q,\ddot q)\,\theta = \tau` (Atkeson, An and
Hollerbach 1986).
"""

from __future__ import annotations

import numpy as np
from numba import njit

from .._jit import loop_jit

__all__ = [
    "GEO", "GEO_R", "GEO_P", "GEO_AX", "WS", "BLK_ROWS",
    "rnea_into", "gravity_into", "crba_into", "momentum_into", "momentum_terms_into",
    "regressor_into", "momentum_regressor_into", "select_into",
    "Z_R", "Z_P", "Z_M", "Z_MC", "Z_I", "ZM", "ZW", "z_frames", "z_rotation", "rnea_z_into", "rnea_z_batch",
]

# layout of geo (n, GEO): placement rotation (row-major), translation, axis
GEO_R, GEO_P, GEO_AX = 0, 9, 12
GEO = 15
# layout of the workspace ws (n, WS), one row per joint
W_R = 0  # R_i = R0_i Rot(a_i, q_i), row-major (9)
W_W = 9  # angular velocity of link i (3)
W_DW = 12  # angular acceleration (3)
W_A = 15  # linear acceleration of the origin, gravity included (3)
W_V = 18  # linear velocity of the origin (3)
W_F = 21  # force / linear momentum of the subtree (3)
W_N = 24  # moment / angular momentum of the subtree about the origin (3)
W_CM = 27  # composite mass (1)
W_CC = 28  # composite first moment (3)
W_CI = 31  # composite inertia about the origin, row-major (9)
W_BR = 40  # orientation of link i in the base frame, row-major (9)   (regressors)
W_BO = 49  # origin of link i in the base frame (3)
W_BA = 52  # joint axis in the base frame (3)
W_BM = 55  # its moment about the base origin, o x a (3)
W_BU = 58  # (momentum regressor) w_parent x a, base frame (3)
W_BZ = 61  # (momentum regressor) v x a + o x (w_parent x a), base frame (3)
WS = 64
#: rows of the regressor scratch ``blk``: two 6 x 10 blocks (momentum or wrench, and gravity)
BLK_ROWS = 12


# ----------------------------------------------------------------------------
# small vector helpers (scalars in, scalars out: no arrays)
# ----------------------------------------------------------------------------
@njit(cache=True, nogil=True, inline="always")
def _cross(ax, ay, az, bx, by, bz):
    return ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx


@njit(cache=True, nogil=True, inline="always")
def _rt(ws, i, x, y, z):
    """R_i^T (x, y, z): parent's frame -> link i's."""
    return (ws[i, W_R] * x + ws[i, W_R + 3] * y + ws[i, W_R + 6] * z,
            ws[i, W_R + 1] * x + ws[i, W_R + 4] * y + ws[i, W_R + 7] * z,
            ws[i, W_R + 2] * x + ws[i, W_R + 5] * y + ws[i, W_R + 8] * z)


@njit(cache=True, nogil=True, inline="always")
def _r(ws, i, x, y, z):
    """R_i (x, y, z): link i's frame -> parent's."""
    return (ws[i, W_R] * x + ws[i, W_R + 1] * y + ws[i, W_R + 2] * z,
            ws[i, W_R + 3] * x + ws[i, W_R + 4] * y + ws[i, W_R + 5] * z,
            ws[i, W_R + 6] * x + ws[i, W_R + 7] * y + ws[i, W_R + 8] * z)


@njit(cache=True, nogil=True, inline="always")
def _inertia_times(th, i, x, y, z):
    """I_O (x, y, z) of link i (theta layout: xx, xy, yy, xz, yz, zz at 4..9)."""
    return (th[i, 4] * x + th[i, 5] * y + th[i, 7] * z,
            th[i, 5] * x + th[i, 6] * y + th[i, 8] * z,
            th[i, 7] * x + th[i, 8] * y + th[i, 9] * z)


@njit(cache=True, nogil=True)
def _rotations_into(geo, q, ws):
    """ws[i, W_R] = R0_i Rot(a_i, q_i) (Rodrigues: c 1 + (1 - c) a a^T + s [a]x) for every joint."""
    for i in range(q.shape[0]):
        ax = geo[i, GEO_AX]
        ay = geo[i, GEO_AX + 1]
        az = geo[i, GEO_AX + 2]
        c = np.cos(q[i])
        s = np.sin(q[i])
        t = 1.0 - c
        r00 = c + t * ax * ax
        r01 = t * ax * ay - s * az
        r02 = t * ax * az + s * ay
        r10 = t * ax * ay + s * az
        r11 = c + t * ay * ay
        r12 = t * ay * az - s * ax
        r20 = t * ax * az - s * ay
        r21 = t * ay * az + s * ax
        r22 = c + t * az * az
        for row in range(3):
            b0 = geo[i, GEO_R + 3 * row]
            b1 = geo[i, GEO_R + 3 * row + 1]
            b2 = geo[i, GEO_R + 3 * row + 2]
            ws[i, W_R + 3 * row] = b0 * r00 + b1 * r10 + b2 * r20
            ws[i, W_R + 3 * row + 1] = b0 * r01 + b1 * r11 + b2 * r21
            ws[i, W_R + 3 * row + 2] = b0 * r02 + b1 * r12 + b2 * r22


@njit(cache=True, nogil=True)
def _kinematics_into(parent, geo, g, q, dq, ddq, use_dq, use_ddq, ws):
    """Forward pass: rotations, and per link w, dw, the origin's acceleration (gravity included) and velocity."""
    _rotations_into(geo, q, ws)
    for i in range(q.shape[0]):
        p = parent[i]
        px = geo[i, GEO_P]
        py = geo[i, GEO_P + 1]
        pz = geo[i, GEO_P + 2]
        ax = geo[i, GEO_AX]
        ay = geo[i, GEO_AX + 1]
        az = geo[i, GEO_AX + 2]
        if p < 0:
            wx = wy = wz = 0.0
            dwx = dwy = dwz = 0.0
            vx = vy = vz = 0.0
            ox, oy, oz = -g[0], -g[1], -g[2]
        else:
            wx, wy, wz = ws[p, W_W], ws[p, W_W + 1], ws[p, W_W + 2]
            dwx, dwy, dwz = ws[p, W_DW], ws[p, W_DW + 1], ws[p, W_DW + 2]
            # origin acceleration in the parent's frame: dv_p + dw_p x p + w_p x (w_p x p)
            tx, ty, tz = _cross(wx, wy, wz, px, py, pz)
            ux, uy, uz = _cross(wx, wy, wz, tx, ty, tz)
            sx, sy, sz = _cross(dwx, dwy, dwz, px, py, pz)
            ox = ws[p, W_A] + sx + ux
            oy = ws[p, W_A + 1] + sy + uy
            oz = ws[p, W_A + 2] + sz + uz
            # origin velocity: v_p + w_p x p
            vx = ws[p, W_V] + tx
            vy = ws[p, W_V + 1] + ty
            vz = ws[p, W_V + 2] + tz
        lx, ly, lz = _rt(ws, i, wx, wy, wz)  # parent's angular velocity in link i's frame
        ex, ey, ez = _rt(ws, i, dwx, dwy, dwz)
        qd = dq[i] if use_dq else 0.0
        qdd = ddq[i] if use_ddq else 0.0
        # w_i = E w_p + a dq_i ; dw_i = E dw_p + a ddq_i + (E w_p) x (a dq_i)
        cx, cy, cz = _cross(lx, ly, lz, ax * qd, ay * qd, az * qd)
        ws[i, W_W] = lx + ax * qd
        ws[i, W_W + 1] = ly + ay * qd
        ws[i, W_W + 2] = lz + az * qd
        ws[i, W_DW] = ex + ax * qdd + cx
        ws[i, W_DW + 1] = ey + ay * qdd + cy
        ws[i, W_DW + 2] = ez + az * qdd + cz
        ax_, ay_, az_ = _rt(ws, i, ox, oy, oz)
        ws[i, W_A] = ax_
        ws[i, W_A + 1] = ay_
        ws[i, W_A + 2] = az_
        vx_, vy_, vz_ = _rt(ws, i, vx, vy, vz)
        ws[i, W_V] = vx_
        ws[i, W_V + 1] = vy_
        ws[i, W_V + 2] = vz_


@njit(cache=True, nogil=True, inline="always")
def _to_parent(ws, geo, i, fx, fy, fz, nx, ny, nz):
    """A force (f, n about link i's origin) in link i's frame -> the same in the parent's frame (about
    the parent's origin): f' = R f, n' = R n + p x f'."""
    gx, gy, gz = _r(ws, i, fx, fy, fz)
    mx, my, mz = _r(ws, i, nx, ny, nz)
    cx, cy, cz = _cross(geo[i, GEO_P], geo[i, GEO_P + 1], geo[i, GEO_P + 2], gx, gy, gz)
    return gx, gy, gz, mx + cx, my + cy, mz + cz


# ----------------------------------------------------------------------------
# RNEA, gravity, CRBA, momentum
# ----------------------------------------------------------------------------
@njit(cache=True, nogil=True)
def _rnea(parent, geo, theta, g, q, dq, ddq, use_dq, use_ddq, ws, tau):
    n = q.shape[0]
    _kinematics_into(parent, geo, g, q, dq, ddq, use_dq, use_ddq, ws)
    for i in range(n):
        m = theta[i, 0]
        cx, cy, cz = theta[i, 1], theta[i, 2], theta[i, 3]
        wx, wy, wz = ws[i, W_W], ws[i, W_W + 1], ws[i, W_W + 2]
        dwx, dwy, dwz = ws[i, W_DW], ws[i, W_DW + 1], ws[i, W_DW + 2]
        ox, oy, oz = ws[i, W_A], ws[i, W_A + 1], ws[i, W_A + 2]
        # f = m dv + dw x mc + w x (w x mc)
        t1x, t1y, t1z = _cross(dwx, dwy, dwz, cx, cy, cz)
        t2x, t2y, t2z = _cross(wx, wy, wz, cx, cy, cz)
        t3x, t3y, t3z = _cross(wx, wy, wz, t2x, t2y, t2z)
        ws[i, W_F] = m * ox + t1x + t3x
        ws[i, W_F + 1] = m * oy + t1y + t3y
        ws[i, W_F + 2] = m * oz + t1z + t3z
        # n = I dw + w x (I w) + mc x dv
        ix, iy, iz = _inertia_times(theta, i, dwx, dwy, dwz)
        jx, jy, jz = _inertia_times(theta, i, wx, wy, wz)
        kx, ky, kz = _cross(wx, wy, wz, jx, jy, jz)
        lx, ly, lz = _cross(cx, cy, cz, ox, oy, oz)
        ws[i, W_N] = ix + kx + lx
        ws[i, W_N + 1] = iy + ky + ly
        ws[i, W_N + 2] = iz + kz + lz
    for i in range(n - 1, -1, -1):
        fx, fy, fz = ws[i, W_F], ws[i, W_F + 1], ws[i, W_F + 2]
        nx, ny, nz = ws[i, W_N], ws[i, W_N + 1], ws[i, W_N + 2]
        tau[i] = geo[i, GEO_AX] * nx + geo[i, GEO_AX + 1] * ny + geo[i, GEO_AX + 2] * nz
        p = parent[i]
        if p >= 0:
            gx, gy, gz, mx, my, mz = _to_parent(ws, geo, i, fx, fy, fz, nx, ny, nz)
            ws[p, W_F] += gx
            ws[p, W_F + 1] += gy
            ws[p, W_F + 2] += gz
            ws[p, W_N] += mx
            ws[p, W_N + 1] += my
            ws[p, W_N + 2] += mz


@njit(cache=True, nogil=True)
def rnea_into(parent, geo, theta, g, q, dq, ddq, ws, tau):
    r"""Inverse dynamics :math:`\tau = M(q)\ddot q + C(q,\dot q)\dot q + G(q)` (RNEA, Featherstone Table 5.1)."""
    _rnea(parent, geo, theta, g, q, dq, ddq, True, True, ws, tau)


@njit(cache=True, nogil=True)
def bias_into(parent, geo, theta, g, q, dq, ws, h):
    r"""The bias :math:`h = C(q,\dot q)\dot q + G(q)` = RNEA(q, dq, 0)."""
    _rnea(parent, geo, theta, g, q, dq, dq, True, False, ws, h)


@njit(cache=True, nogil=True)
def gravity_into(parent, geo, theta, g, q, ws, out):
    """The gravity torque G(q) = RNEA(q, 0, 0)."""
    _rnea(parent, geo, theta, g, q, q, q, False, False, ws, out)


@njit(cache=True, nogil=True)
def crba_into(parent, geo, theta, q, ws, M):
    r"""The joint-space inertia matrix M(q) (CRBA, Featherstone Table 6.2), full and symmetric, into ``M``."""
    _rotations_into(geo, q, ws)
    _crba_rotated(parent, geo, theta, ws, M)


@njit(cache=True, nogil=True, inline="always")
def _crba_rotated(parent, geo, theta, ws, M):
    """:func:`crba_into` after :func:`_rotations_into`; leaves the composite inertias (W_CM, W_CC, W_CI) in ws."""
    n = M.shape[0]
    for i in range(n):
        ws[i, W_CM] = theta[i, 0]
        ws[i, W_CC] = theta[i, 1]
        ws[i, W_CC + 1] = theta[i, 2]
        ws[i, W_CC + 2] = theta[i, 3]
        ws[i, W_CI] = theta[i, 4]
        ws[i, W_CI + 1] = theta[i, 5]
        ws[i, W_CI + 2] = theta[i, 7]
        ws[i, W_CI + 3] = theta[i, 5]
        ws[i, W_CI + 4] = theta[i, 6]
        ws[i, W_CI + 5] = theta[i, 8]
        ws[i, W_CI + 6] = theta[i, 7]
        ws[i, W_CI + 7] = theta[i, 8]
        ws[i, W_CI + 8] = theta[i, 9]
        for j in range(n):
            M[i, j] = 0.0
    # composite inertias, leaves first: I_p += R I R^T + 2 (x.p) 1 - p x^T - x p^T + m (|p|^2 1 - p p^T)
    for i in range(n - 1, 0, -1):
        p = parent[i]
        if p < 0:
            continue
        m = ws[i, W_CM]
        xx, xy, xz = _r(ws, i, ws[i, W_CC], ws[i, W_CC + 1], ws[i, W_CC + 2])
        px, py, pz = geo[i, GEO_P], geo[i, GEO_P + 1], geo[i, GEO_P + 2]
        ws[p, W_CM] += m
        ws[p, W_CC] += xx + m * px
        ws[p, W_CC + 1] += xy + m * py
        ws[p, W_CC + 2] += xz + m * pz
        xp = xx * px + xy * py + xz * pz
        pp = px * px + py * py + pz * pz
        # R I R^T (I symmetric): A = R I, then A R^T
        o = W_CI
        I00, I01, I02 = ws[i, o], ws[i, o + 1], ws[i, o + 2]
        I11, I12, I22 = ws[i, o + 4], ws[i, o + 5], ws[i, o + 8]
        R00, R01, R02 = ws[i, W_R], ws[i, W_R + 1], ws[i, W_R + 2]
        R10, R11, R12 = ws[i, W_R + 3], ws[i, W_R + 4], ws[i, W_R + 5]
        R20, R21, R22 = ws[i, W_R + 6], ws[i, W_R + 7], ws[i, W_R + 8]
        A00 = R00 * I00 + R01 * I01 + R02 * I02
        A01 = R00 * I01 + R01 * I11 + R02 * I12
        A02 = R00 * I02 + R01 * I12 + R02 * I22
        A10 = R10 * I00 + R11 * I01 + R12 * I02
        A11 = R10 * I01 + R11 * I11 + R12 * I12
        A12 = R10 * I02 + R11 * I12 + R12 * I22
        A20 = R20 * I00 + R21 * I01 + R22 * I02
        A21 = R20 * I01 + R21 * I11 + R22 * I12
        A22 = R20 * I02 + R21 * I12 + R22 * I22
        i00 = A00 * R00 + A01 * R01 + A02 * R02
        i01 = A00 * R10 + A01 * R11 + A02 * R12
        i02 = A00 * R20 + A01 * R21 + A02 * R22
        i11 = A10 * R10 + A11 * R11 + A12 * R12
        i12 = A10 * R20 + A11 * R21 + A12 * R22
        i22 = A20 * R20 + A21 * R21 + A22 * R22
        # + 2 (x.p) 1 - p x^T - x p^T + m (|p|^2 1 - p p^T)
        d = 2.0 * xp + m * pp
        j00 = i00 + d - 2.0 * px * xx - m * px * px
        j11 = i11 + d - 2.0 * py * xy - m * py * py
        j22 = i22 + d - 2.0 * pz * xz - m * pz * pz
        j01 = i01 - px * xy - xx * py - m * px * py
        j02 = i02 - px * xz - xx * pz - m * px * pz
        j12 = i12 - py * xz - xy * pz - m * py * pz
        ws[p, o] += j00
        ws[p, o + 1] += j01
        ws[p, o + 2] += j02
        ws[p, o + 3] += j01
        ws[p, o + 4] += j11
        ws[p, o + 5] += j12
        ws[p, o + 6] += j02
        ws[p, o + 7] += j12
        ws[p, o + 8] += j22
    for i in range(n):
        ax, ay, az = geo[i, GEO_AX], geo[i, GEO_AX + 1], geo[i, GEO_AX + 2]
        # momentum of a unit rotation about joint i: P = a x mc, L = I a
        fx, fy, fz = _cross(ax, ay, az, ws[i, W_CC], ws[i, W_CC + 1], ws[i, W_CC + 2])
        nx = ws[i, W_CI] * ax + ws[i, W_CI + 1] * ay + ws[i, W_CI + 2] * az
        ny = ws[i, W_CI + 3] * ax + ws[i, W_CI + 4] * ay + ws[i, W_CI + 5] * az
        nz = ws[i, W_CI + 6] * ax + ws[i, W_CI + 7] * ay + ws[i, W_CI + 8] * az
        M[i, i] = ax * nx + ay * ny + az * nz
        j = i
        while parent[j] >= 0:
            fx, fy, fz, nx, ny, nz = _to_parent(ws, geo, j, fx, fy, fz, nx, ny, nz)
            j = parent[j]
            v = geo[j, GEO_AX] * nx + geo[j, GEO_AX + 1] * ny + geo[j, GEO_AX + 2] * nz
            M[i, j] = v
            M[j, i] = v


@njit(cache=True, nogil=True)
def momentum_into(parent, geo, theta, g, q, dq, ws, p_out, ctdq):
    r"""The generalized momentum :math:`p = M\dot q` into ``p_out`` and :math:`C^T\dot q = \partial_q T`
    into ``ctdq`` (module docstring), one O(n) pass each way."""
    _kinematics_into(parent, geo, g, q, dq, dq, True, False, ws)
    _momentum_passes(parent, geo, theta, dq, ws, p_out, ctdq)


@njit(cache=True, nogil=True, inline="always")
def _momentum_passes(parent, geo, theta, dq, ws, p_out, ctdq):
    """:func:`momentum_into` after the link velocities (W_W, W_V) and rotations are in ``ws``."""
    n = dq.shape[0]
    for i in range(n):
        m = theta[i, 0]
        cx, cy, cz = theta[i, 1], theta[i, 2], theta[i, 3]
        wx, wy, wz = ws[i, W_W], ws[i, W_W + 1], ws[i, W_W + 2]
        vx, vy, vz = ws[i, W_V], ws[i, W_V + 1], ws[i, W_V + 2]
        # P = m v + w x mc ; L = I w + mc x v
        t1x, t1y, t1z = _cross(wx, wy, wz, cx, cy, cz)
        ws[i, W_F] = m * vx + t1x
        ws[i, W_F + 1] = m * vy + t1y
        ws[i, W_F + 2] = m * vz + t1z
        ix, iy, iz = _inertia_times(theta, i, wx, wy, wz)
        lx, ly, lz = _cross(cx, cy, cz, vx, vy, vz)
        ws[i, W_N] = ix + lx
        ws[i, W_N + 1] = iy + ly
        ws[i, W_N + 2] = iz + lz
    for i in range(n - 1, -1, -1):
        ax, ay, az = geo[i, GEO_AX], geo[i, GEO_AX + 1], geo[i, GEO_AX + 2]
        fx, fy, fz = ws[i, W_F], ws[i, W_F + 1], ws[i, W_F + 2]
        nx, ny, nz = ws[i, W_N], ws[i, W_N + 1], ws[i, W_N + 2]
        p_out[i] = ax * nx + ay * ny + az * nz
        # parent's angular velocity in link i's frame: w_i - a dq_i
        qd = dq[i]
        ux, uy, uz = _cross(ws[i, W_W] - ax * qd, ws[i, W_W + 1] - ay * qd, ws[i, W_W + 2] - az * qd, ax, ay, az)
        sx, sy, sz = _cross(ws[i, W_V], ws[i, W_V + 1], ws[i, W_V + 2], ax, ay, az)
        ctdq[i] = ux * nx + uy * ny + uz * nz + sx * fx + sy * fy + sz * fz
        p = parent[i]
        if p >= 0:
            gx, gy, gz, mx, my, mz = _to_parent(ws, geo, i, fx, fy, fz, nx, ny, nz)
            ws[p, W_F] += gx
            ws[p, W_F + 1] += gy
            ws[p, W_F + 2] += gz
            ws[p, W_N] += mx
            ws[p, W_N + 1] += my
            ws[p, W_N + 2] += mz


@njit(cache=True, nogil=True, inline="always")
def _velocities_into(parent, geo, dq, ws):
    """The forward pass of :func:`_kinematics_into` for the velocities only (W_W, W_V), rotations already in ws."""
    for i in range(dq.shape[0]):
        p = parent[i]
        if p < 0:
            wx = wy = wz = 0.0
            vx = vy = vz = 0.0
        else:
            wx, wy, wz = ws[p, W_W], ws[p, W_W + 1], ws[p, W_W + 2]
            tx, ty, tz = _cross(wx, wy, wz, geo[i, GEO_P], geo[i, GEO_P + 1], geo[i, GEO_P + 2])
            vx = ws[p, W_V] + tx  # v_p + w_p x p
            vy = ws[p, W_V + 1] + ty
            vz = ws[p, W_V + 2] + tz
        lx, ly, lz = _rt(ws, i, wx, wy, wz)
        qd = dq[i]
        ws[i, W_W] = lx + geo[i, GEO_AX] * qd
        ws[i, W_W + 1] = ly + geo[i, GEO_AX + 1] * qd
        ws[i, W_W + 2] = lz + geo[i, GEO_AX + 2] * qd
        vx_, vy_, vz_ = _rt(ws, i, vx, vy, vz)
        ws[i, W_V] = vx_
        ws[i, W_V + 1] = vy_
        ws[i, W_V + 2] = vz_


@njit(cache=True, nogil=True, inline="always")
def _gravity_from_composites(parent, geo, g, ws, out):
    r"""G(q) from the CRBA's composite first moments (W_CC, subtree i's about origin i, frame i): every link of the
    subtree has the base's acceleration :math:`-g`, so the subtree's moment about origin i is
    :math:`mc^C_i 	imes (-g_i)` and :math:`G_i = a_i\cdot(mc^C_i	imes(-g_i))`, with :math:`g_i = R_i^T g_p` the
    gravity in link i's frame (into W_A)."""
    for i in range(out.shape[0]):
        p = parent[i]
        if p < 0:
            gx, gy, gz = _rt(ws, i, -g[0], -g[1], -g[2])
        else:
            gx, gy, gz = _rt(ws, i, ws[p, W_A], ws[p, W_A + 1], ws[p, W_A + 2])
        ws[i, W_A] = gx
        ws[i, W_A + 1] = gy
        ws[i, W_A + 2] = gz
        nx, ny, nz = _cross(ws[i, W_CC], ws[i, W_CC + 1], ws[i, W_CC + 2], gx, gy, gz)
        out[i] = geo[i, GEO_AX] * nx + geo[i, GEO_AX + 1] * ny + geo[i, GEO_AX + 2] * nz


@njit(cache=True, nogil=True)
def momentum_terms_into(parent, geo, theta, g, q, dq, ws, M, p_out, ctdq, grav):
    r"""What a momentum observer needs of the rigid body in one fused pass: M(q) (CRBA), :math:`p = M\dot q`,
    :math:`C^T\dot q` (:func:`momentum_into`) and G(q) (from the CRBA's composites, no RNEA), with one evaluation
    of the rotations: :func:`crba_into`, :func:`momentum_into` and :func:`gravity_into` give the same to rounding
    (tests/test_chain_model.py)."""
    _rotations_into(geo, q, ws)
    _crba_rotated(parent, geo, theta, ws, M)
    _gravity_from_composites(parent, geo, g, ws, grav)
    _velocities_into(parent, geo, dq, ws)
    _momentum_passes(parent, geo, theta, dq, ws, p_out, ctdq)


# ----------------------------------------------------------------------------
# regressors in standard parameters
# ----------------------------------------------------------------------------
@njit(cache=True, nogil=True, inline="always")
def _inertia_columns(blk, r0, x, y, z):
    """Rows r0..r0+2 of the I_O columns (4..9) of E_k (x, y, z), for the unit tensors E_xx, E_xy, E_yy,
    E_xz, E_yz, E_zz."""
    blk[r0, 4] = x
    blk[r0 + 1, 4] = 0.0
    blk[r0 + 2, 4] = 0.0
    blk[r0, 5] = y
    blk[r0 + 1, 5] = x
    blk[r0 + 2, 5] = 0.0
    blk[r0, 6] = 0.0
    blk[r0 + 1, 6] = y
    blk[r0 + 2, 6] = 0.0
    blk[r0, 7] = z
    blk[r0 + 1, 7] = 0.0
    blk[r0 + 2, 7] = x
    blk[r0, 8] = 0.0
    blk[r0 + 1, 8] = z
    blk[r0 + 2, 8] = y
    blk[r0, 9] = 0.0
    blk[r0 + 1, 9] = 0.0
    blk[r0 + 2, 9] = z


@njit(cache=True, nogil=True)
def _base_frames_into(parent, geo, ws):
    """Each link's pose in the base frame (after :func:`_rotations_into`), its axis a and the axis' moment
    o x a there: a joint's torque from a wrench (f, n about the base origin) is a . n + (o x a) . f."""
    for i in range(parent.shape[0]):
        p = parent[i]
        px, py, pz = geo[i, GEO_P], geo[i, GEO_P + 1], geo[i, GEO_P + 2]
        if p < 0:
            for e in range(9):
                ws[i, W_BR + e] = ws[i, W_R + e]
            ws[i, W_BO] = px
            ws[i, W_BO + 1] = py
            ws[i, W_BO + 2] = pz
        else:
            for r in range(3):
                b0 = ws[p, W_BR + 3 * r]
                b1 = ws[p, W_BR + 3 * r + 1]
                b2 = ws[p, W_BR + 3 * r + 2]
                for c in range(3):
                    ws[i, W_BR + 3 * r + c] = b0 * ws[i, W_R + c] + b1 * ws[i, W_R + 3 + c] + b2 * ws[i, W_R + 6 + c]
                ws[i, W_BO + r] = ws[p, W_BO + r] + b0 * px + b1 * py + b2 * pz
        ax, ay, az = _rb(ws, i, geo[i, GEO_AX], geo[i, GEO_AX + 1], geo[i, GEO_AX + 2])
        ws[i, W_BA] = ax
        ws[i, W_BA + 1] = ay
        ws[i, W_BA + 2] = az
        mx, my, mz = _cross(ws[i, W_BO], ws[i, W_BO + 1], ws[i, W_BO + 2], ax, ay, az)
        ws[i, W_BM] = mx
        ws[i, W_BM + 1] = my
        ws[i, W_BM + 2] = mz


@njit(cache=True, nogil=True, inline="always")
def _rb(ws, i, x, y, z):
    """Link i's frame -> the base frame (a direction)."""
    return (ws[i, W_BR] * x + ws[i, W_BR + 1] * y + ws[i, W_BR + 2] * z,
            ws[i, W_BR + 3] * x + ws[i, W_BR + 4] * y + ws[i, W_BR + 5] * z,
            ws[i, W_BR + 6] * x + ws[i, W_BR + 7] * y + ws[i, W_BR + 8] * z)


@njit(cache=True, nogil=True, inline="always")
def _block_to_base(ws, j, blk, r0):
    """The 6 x 10 block at rows r0.. (force rows r0..r0+2, moment rows about link j's origin r0+3..r0+5) from
    link j's frame to the base frame, moments about the base origin: f' = B f, n' = B n + o x f'."""
    ox, oy, oz = ws[j, W_BO], ws[j, W_BO + 1], ws[j, W_BO + 2]
    for c in range(10):
        fx, fy, fz = _rb(ws, j, blk[r0, c], blk[r0 + 1, c], blk[r0 + 2, c])
        nx, ny, nz = _rb(ws, j, blk[r0 + 3, c], blk[r0 + 4, c], blk[r0 + 5, c])
        cx, cy, cz = _cross(ox, oy, oz, fx, fy, fz)
        blk[r0, c] = fx
        blk[r0 + 1, c] = fy
        blk[r0 + 2, c] = fz
        blk[r0 + 3, c] = nx + cx
        blk[r0 + 4, c] = ny + cy
        blk[r0 + 5, c] = nz + cz


@njit(cache=True, nogil=True, inline="always")
def _project(ws, k, blk, r0, c):
    """Joint k's torque of column c of a base-frame block: a . n + (o x a) . f."""
    return (ws[k, W_BA] * blk[r0 + 3, c] + ws[k, W_BA + 1] * blk[r0 + 4, c] + ws[k, W_BA + 2] * blk[r0 + 5, c]
            + ws[k, W_BM] * blk[r0, c] + ws[k, W_BM + 1] * blk[r0 + 1, c] + ws[k, W_BM + 2] * blk[r0 + 2, c])


@njit(cache=True, nogil=True)
def regressor_into(parent, geo, g, q, dq, ddq, ws, blk, Y):
    r"""The standard regressor :math:`Y(q,\dot q,\ddot q)` (n, 10 n), :math:`Y\theta = \tau` (RNEA's),
    into ``Y``.  Link j's wrench in its frame is :math:`A_j\theta_j` with (force rows; moment rows)::

        m:      [dv ; 0]
        mc_k:   [dw x e_k + w x (w x e_k) ; e_k x dv]
        I_p:    [0 ; E_p dw + w x (E_p w)]

    The block is carried once to the base frame (moments about its origin) and projected on the axis of
    every joint k that supports link j: :math:`Y_{k,j} = a_k\cdot n + (o_k\times a_k)\cdot f`.
    """
    n = q.shape[0]
    _kinematics_into(parent, geo, g, q, dq, ddq, True, True, ws)
    _base_frames_into(parent, geo, ws)
    for i in range(n):
        for c in range(10 * n):
            Y[i, c] = 0.0
    for j in range(n):
        wx, wy, wz = ws[j, W_W], ws[j, W_W + 1], ws[j, W_W + 2]
        dwx, dwy, dwz = ws[j, W_DW], ws[j, W_DW + 1], ws[j, W_DW + 2]
        ox, oy, oz = ws[j, W_A], ws[j, W_A + 1], ws[j, W_A + 2]
        blk[0, 0] = ox
        blk[1, 0] = oy
        blk[2, 0] = oz
        blk[3, 0] = 0.0
        blk[4, 0] = 0.0
        blk[5, 0] = 0.0
        for k in range(3):
            ex = 1.0 if k == 0 else 0.0
            ey = 1.0 if k == 1 else 0.0
            ez = 1.0 if k == 2 else 0.0
            t1x, t1y, t1z = _cross(dwx, dwy, dwz, ex, ey, ez)
            t2x, t2y, t2z = _cross(wx, wy, wz, ex, ey, ez)
            t3x, t3y, t3z = _cross(wx, wy, wz, t2x, t2y, t2z)
            mx, my, mz = _cross(ex, ey, ez, ox, oy, oz)
            blk[0, 1 + k] = t1x + t3x
            blk[1, 1 + k] = t1y + t3y
            blk[2, 1 + k] = t1z + t3z
            blk[3, 1 + k] = mx
            blk[4, 1 + k] = my
            blk[5, 1 + k] = mz
        # moment rows of the inertia columns: E dw + w x (E w)
        _inertia_columns(blk, 3, dwx, dwy, dwz)
        _inertia_columns(blk, 6, wx, wy, wz)  # E w, in scratch rows 6..8
        for c in range(4, 10):
            kx, ky, kz = _cross(wx, wy, wz, blk[6, c], blk[7, c], blk[8, c])
            blk[0, c] = 0.0
            blk[1, c] = 0.0
            blk[2, c] = 0.0
            blk[3, c] += kx
            blk[4, c] += ky
            blk[5, c] += kz
        _block_to_base(ws, j, blk, 0)
        k = j
        while k >= 0:
            for c in range(10):
                Y[k, 10 * j + c] = _project(ws, k, blk, 0, c)
            k = parent[k]


@njit(cache=True, nogil=True)
def momentum_regressor_into(parent, geo, g, q, dq, ws, blk, Yp, Yb):
    r"""Acceleration-free regressors in standard parameters: :math:`Y_p\theta = p = M\dot q` into ``Yp``
    and :math:`Y_b\theta = G - C^T\dot q` into ``Yb`` (each (n, 10 n)), so that
    :math:`\tfrac{d}{dt}(Y_p\theta) + Y_b\theta = \tau` (Lagrange: :math:`\tau = \dot p - \partial_q T + G`).

    Link j's momentum about its origin is :math:`B_j\theta_j` (linear rows; angular rows)::

        m:      [v ; 0]
        mc_k:   [w x e_k ; e_k x v]
        I_p:    [0 ; E_p w]

    and its gravity wrench the regressor's at w = dw = 0 (rows 6..11 of ``blk``).  In the base frame (momenta
    P, L about its origin), joint k's terms are :math:`p_k = a_k\cdot L + (o_k\times a_k)\cdot P` and
    :math:`(C^T\dot q)_k = u_k\cdot L + (v_k\times a_k + o_k\times u_k)\cdot P`,
    :math:`u_k = \omega_{parent}\times a_k`.
    """
    n = q.shape[0]
    _kinematics_into(parent, geo, g, q, dq, dq, True, False, ws)
    _base_frames_into(parent, geo, ws)
    for i in range(n):
        for c in range(10 * n):
            Yp[i, c] = 0.0
            Yb[i, c] = 0.0
    for i in range(n):
        # the gravity part needs the origin accelerations at rest: R^T ... (-g) down the tree
        p = parent[i]
        if p < 0:
            ox, oy, oz = -g[0], -g[1], -g[2]
        else:
            ox, oy, oz = ws[p, W_F], ws[p, W_F + 1], ws[p, W_F + 2]
        gx, gy, gz = _rt(ws, i, ox, oy, oz)
        ws[i, W_F] = gx  # W_F holds the gravity-only origin acceleration here
        ws[i, W_F + 1] = gy
        ws[i, W_F + 2] = gz
        # u = w_parent x a and z = v x a + o x u, in the base frame
        qd = dq[i]
        ax, ay, az = ws[i, W_BA], ws[i, W_BA + 1], ws[i, W_BA + 2]
        lx, ly, lz = _rb(ws, i, ws[i, W_W] - geo[i, GEO_AX] * qd, ws[i, W_W + 1] - geo[i, GEO_AX + 1] * qd,
                         ws[i, W_W + 2] - geo[i, GEO_AX + 2] * qd)
        ux, uy, uz = _cross(lx, ly, lz, ax, ay, az)
        vx, vy, vz = _rb(ws, i, ws[i, W_V], ws[i, W_V + 1], ws[i, W_V + 2])
        sx, sy, sz = _cross(vx, vy, vz, ax, ay, az)
        tx, ty, tz = _cross(ws[i, W_BO], ws[i, W_BO + 1], ws[i, W_BO + 2], ux, uy, uz)
        ws[i, W_BU] = ux
        ws[i, W_BU + 1] = uy
        ws[i, W_BU + 2] = uz
        ws[i, W_BZ] = sx + tx
        ws[i, W_BZ + 1] = sy + ty
        ws[i, W_BZ + 2] = sz + tz
    for j in range(n):
        wx, wy, wz = ws[j, W_W], ws[j, W_W + 1], ws[j, W_W + 2]
        vx, vy, vz = ws[j, W_V], ws[j, W_V + 1], ws[j, W_V + 2]
        ox, oy, oz = ws[j, W_F], ws[j, W_F + 1], ws[j, W_F + 2]
        for r in range(BLK_ROWS):
            for c in range(10):
                blk[r, c] = 0.0
        blk[0, 0] = vx
        blk[1, 0] = vy
        blk[2, 0] = vz
        blk[6, 0] = ox
        blk[7, 0] = oy
        blk[8, 0] = oz
        for k in range(3):
            ex = 1.0 if k == 0 else 0.0
            ey = 1.0 if k == 1 else 0.0
            ez = 1.0 if k == 2 else 0.0
            t1x, t1y, t1z = _cross(wx, wy, wz, ex, ey, ez)
            mx, my, mz = _cross(ex, ey, ez, vx, vy, vz)
            gx, gy, gz = _cross(ex, ey, ez, ox, oy, oz)
            blk[0, 1 + k] = t1x
            blk[1, 1 + k] = t1y
            blk[2, 1 + k] = t1z
            blk[3, 1 + k] = mx
            blk[4, 1 + k] = my
            blk[5, 1 + k] = mz
            blk[9, 1 + k] = gx
            blk[10, 1 + k] = gy
            blk[11, 1 + k] = gz
        _inertia_columns(blk, 3, wx, wy, wz)
        _block_to_base(ws, j, blk, 0)
        _block_to_base(ws, j, blk, 6)
        k = j
        while k >= 0:
            for c in range(10):
                Yp[k, 10 * j + c] = _project(ws, k, blk, 0, c)
                ct = (ws[k, W_BU] * blk[3, c] + ws[k, W_BU + 1] * blk[4, c] + ws[k, W_BU + 2] * blk[5, c]
                      + ws[k, W_BZ] * blk[0, c] + ws[k, W_BZ + 1] * blk[1, c] + ws[k, W_BZ + 2] * blk[2, c])
                Yb[k, 10 * j + c] = _project(ws, k, blk, 6, c) - ct
            k = parent[k]


@njit(cache=True, nogil=True)
def select_into(Ystd, index, Y):
    """Base regressor: the columns ``index`` of a standard regressor, ``Y[:, b] = Ystd[:, index[b]]``."""
    for i in range(Ystd.shape[0]):
        for b in range(index.shape[0]):
            Y[i, b] = Ystd[i, index[b]]


# ----------------------------------------------------------------------------
# the same chain in joint-axis frames ("z frames"): the fast path of the closed loop
# ----------------------------------------------------------------------------
# Link i's frame turned by a constant rotation Q_i with Q_i e_z = a_i (:func:`z_rotation`), so that every joint
# turns about its own z: R'_i = Q_p^T R0_i Rot(a_i, q_i) Q_i = R0'_i Rz(q_i), R0'_i = Q_p^T R0_i Q_i (Q of the
# base: 1).  Then R'_i costs 12 multiplications from (sin q_i, cos q_i) instead of Rodrigues' 36, S_i = e_z
# selects a column instead of a product, and a velocity-product term has two zero components.  Joint-space
# quantities (q, dq, ddq, tau) are the same in either frame; every link-frame quantity is Q^T of the other.
#: layout of the z-frame model ``zm`` (n, ZM): R0'_i row-major, the joint's origin in the parent's z frame, the
#: link's m, m c and I about its origin in its own z frame (xx, xy, xz, yy, yz, zz)
Z_R, Z_P, Z_M, Z_MC, Z_I = 0, 9, 12, 13, 16
ZM = 22
#: layout of the RNEA workspace ``zw`` (n, ZW): R'_i (9), w, dw, origin acceleration, f, n (3 each)
ZW_R, ZW_W, ZW_DW, ZW_A, ZW_F, ZW_N = 0, 9, 12, 15, 18, 21
ZW = 24


def z_rotation(axis) -> np.ndarray:
    """A rotation Q with Q e_z = ``axis`` (unit): the identity for +z, else the columns (u, a x u, a) with u
    perpendicular to a (exact signed permutations for the coordinate axes)."""
    a = np.asarray(axis, dtype=float)
    if a[0] == 0.0 and a[1] == 0.0 and a[2] == 1.0:
        return np.eye(3)
    u = np.cross(a, [1.0, 0.0, 0.0] if abs(a[0]) < 0.9 else [0.0, 1.0, 0.0])
    u = u / np.linalg.norm(u)
    return np.column_stack([u, np.cross(a, u), a])


def z_frames(parent, geo, theta) -> np.ndarray:
    """The z-frame model ``zm`` (n, ZM) of the chain ``(parent, geo, theta)`` (section comment above)."""
    n = parent.shape[0]
    Q = [z_rotation(geo[i, GEO_AX:GEO_AX + 3]) for i in range(n)]
    zm = np.zeros((n, ZM))
    for i in range(n):
        Qp = np.eye(3) if parent[i] < 0 else Q[parent[i]]
        R0 = geo[i, GEO_R:GEO_R + 9].reshape(3, 3)
        zm[i, Z_R:Z_R + 9] = (Qp.T @ R0 @ Q[i]).ravel()
        zm[i, Z_P:Z_P + 3] = Qp.T @ geo[i, GEO_P:GEO_P + 3]
        th = theta[i]
        inertia = np.array([[th[4], th[5], th[7]], [th[5], th[6], th[8]], [th[7], th[8], th[9]]])
        Iz = Q[i].T @ inertia @ Q[i]
        zm[i, Z_M] = th[0]
        zm[i, Z_MC:Z_MC + 3] = Q[i].T @ th[1:4]
        zm[i, Z_I:Z_I + 6] = Iz[0, 0], Iz[0, 1], Iz[0, 2], Iz[1, 1], Iz[1, 2], Iz[2, 2]
    zm.setflags(write=False)
    return zm


@njit(cache=True, nogil=True, inline="always")
def z_rot(zm, i, s, c):
    """R'_i = R0'_i Rz(q_i) (row-major 9-tuple) from s = sin q_i, c = cos q_i."""
    return (c * zm[i, Z_R] + s * zm[i, Z_R + 1], c * zm[i, Z_R + 1] - s * zm[i, Z_R], zm[i, Z_R + 2],
            c * zm[i, Z_R + 3] + s * zm[i, Z_R + 4], c * zm[i, Z_R + 4] - s * zm[i, Z_R + 3], zm[i, Z_R + 5],
            c * zm[i, Z_R + 6] + s * zm[i, Z_R + 7], c * zm[i, Z_R + 7] - s * zm[i, Z_R + 6], zm[i, Z_R + 8])


@njit(cache=True, nogil=True, inline="always")
def store9(w, i, off, R):
    w[i, off] = R[0]
    w[i, off + 1] = R[1]
    w[i, off + 2] = R[2]
    w[i, off + 3] = R[3]
    w[i, off + 4] = R[4]
    w[i, off + 5] = R[5]
    w[i, off + 6] = R[6]
    w[i, off + 7] = R[7]
    w[i, off + 8] = R[8]


@njit(cache=True, nogil=True, inline="always")
def load9(w, i, off):
    return (w[i, off], w[i, off + 1], w[i, off + 2], w[i, off + 3], w[i, off + 4], w[i, off + 5], w[i, off + 6],
            w[i, off + 7], w[i, off + 8])


@njit(cache=True, nogil=True, inline="always")
def rtv(R, x, y, z):
    """R^T (x, y, z) of a row-major 9-tuple."""
    return R[0] * x + R[3] * y + R[6] * z, R[1] * x + R[4] * y + R[7] * z, R[2] * x + R[5] * y + R[8] * z


@njit(cache=True, nogil=True, inline="always")
def rv(R, x, y, z):
    """R (x, y, z) of a row-major 9-tuple."""
    return R[0] * x + R[1] * y + R[2] * z, R[3] * x + R[4] * y + R[5] * z, R[6] * x + R[7] * y + R[8] * z


@njit(cache=True, nogil=True, inline="always")
def zinertia_times(zm, i, x, y, z):
    """I_O (x, y, z) of link i in its z frame."""
    o = Z_I
    return (zm[i, o] * x + zm[i, o + 1] * y + zm[i, o + 2] * z,
            zm[i, o + 1] * x + zm[i, o + 3] * y + zm[i, o + 4] * z,
            zm[i, o + 2] * x + zm[i, o + 4] * y + zm[i, o + 5] * z)


@njit(cache=True, nogil=True, fastmath={'contract'})
def rnea_z_into(parent, zm, g, s, c, dq, ddq, zw, tau):
    r"""Inverse dynamics of the rigid chain, :func:`rnea_into` in z frames (``s``, ``c``: sin and cos of q;
    ``zw`` (n, ZW) scratch): the same torques to rounding (tests/test_chain_plant.py)."""
    n = dq.shape[0]
    for i in range(n):
        R = z_rot(zm, i, s[i], c[i])
        store9(zw, i, ZW_R, R)
        p = parent[i]
        if p < 0:
            lx = ly = lz = 0.0
            ex = ey = ez = 0.0
            ox, oy, oz = rtv(R, -g[0], -g[1], -g[2])
        else:
            px, py, pz = zm[i, Z_P], zm[i, Z_P + 1], zm[i, Z_P + 2]
            wpx, wpy, wpz = zw[p, ZW_W], zw[p, ZW_W + 1], zw[p, ZW_W + 2]
            dpx, dpy, dpz = zw[p, ZW_DW], zw[p, ZW_DW + 1], zw[p, ZW_DW + 2]
            tx, ty, tz = _cross(wpx, wpy, wpz, px, py, pz)
            ux, uy, uz = _cross(wpx, wpy, wpz, tx, ty, tz)
            sx, sy, sz = _cross(dpx, dpy, dpz, px, py, pz)
            ox, oy, oz = rtv(R, zw[p, ZW_A] + sx + ux, zw[p, ZW_A + 1] + sy + uy, zw[p, ZW_A + 2] + sz + uz)
            lx, ly, lz = rtv(R, wpx, wpy, wpz)
            ex, ey, ez = rtv(R, dpx, dpy, dpz)
        qd = dq[i]
        wx, wy, wz = lx, ly, lz + qd
        # dw = E dw_p + e_z ddq + (E w_p) x (e_z dq)
        dwx, dwy, dwz = ex + ly * qd, ey - lx * qd, ez + ddq[i]
        zw[i, ZW_W], zw[i, ZW_W + 1], zw[i, ZW_W + 2] = wx, wy, wz
        zw[i, ZW_DW], zw[i, ZW_DW + 1], zw[i, ZW_DW + 2] = dwx, dwy, dwz
        zw[i, ZW_A], zw[i, ZW_A + 1], zw[i, ZW_A + 2] = ox, oy, oz
        m = zm[i, Z_M]
        cx, cy, cz = zm[i, Z_MC], zm[i, Z_MC + 1], zm[i, Z_MC + 2]
        t1x, t1y, t1z = _cross(dwx, dwy, dwz, cx, cy, cz)
        t2x, t2y, t2z = _cross(wx, wy, wz, cx, cy, cz)
        t3x, t3y, t3z = _cross(wx, wy, wz, t2x, t2y, t2z)
        zw[i, ZW_F] = m * ox + t1x + t3x
        zw[i, ZW_F + 1] = m * oy + t1y + t3y
        zw[i, ZW_F + 2] = m * oz + t1z + t3z
        ix, iy, iz = zinertia_times(zm, i, dwx, dwy, dwz)
        jx, jy, jz = zinertia_times(zm, i, wx, wy, wz)
        kx, ky, kz = _cross(wx, wy, wz, jx, jy, jz)
        hx, hy, hz = _cross(cx, cy, cz, ox, oy, oz)
        zw[i, ZW_N] = ix + kx + hx
        zw[i, ZW_N + 1] = iy + ky + hy
        zw[i, ZW_N + 2] = iz + kz + hz
    for i in range(n - 1, -1, -1):
        tau[i] = zw[i, ZW_N + 2]
        p = parent[i]
        if p >= 0:
            R = load9(zw, i, ZW_R)
            gx, gy, gz = rv(R, zw[i, ZW_F], zw[i, ZW_F + 1], zw[i, ZW_F + 2])
            mx, my, mz = rv(R, zw[i, ZW_N], zw[i, ZW_N + 1], zw[i, ZW_N + 2])
            cx, cy, cz = _cross(zm[i, Z_P], zm[i, Z_P + 1], zm[i, Z_P + 2], gx, gy, gz)
            zw[p, ZW_F] += gx
            zw[p, ZW_F + 1] += gy
            zw[p, ZW_F + 2] += gz
            zw[p, ZW_N] += mx + cx
            zw[p, ZW_N + 1] += my + cy
            zw[p, ZW_N + 2] += mz + cz


@loop_jit
def rnea_z_batch(parent, zm, g, q, dq, ddq, zw, sc, out):
    """:func:`rnea_z_into` row by row (``sc`` (2, n) scratch for the sines and cosines)."""
    n = q.shape[1]
    for k in range(q.shape[0]):
        for j in range(n):
            sc[0, j] = np.sin(q[k, j])
            sc[1, j] = np.cos(q[k, j])
        rnea_z_into(parent, zm, g, sc[0], sc[1], dq[k], ddq[k], zw, out[k])


# ----------------------------------------------------------------------------
# batch loops over a trajectory (llrr._jit.loop_jit: no allocation, no reference counting)
# ----------------------------------------------------------------------------
@loop_jit
def rnea_batch(parent, geo, theta, g, q, dq, ddq, ws, out):
    for k in range(q.shape[0]):
        rnea_into(parent, geo, theta, g, q[k], dq[k], ddq[k], ws, out[k])


@loop_jit
def bias_batch(parent, geo, theta, g, q, dq, ws, out):
    for k in range(q.shape[0]):
        bias_into(parent, geo, theta, g, q[k], dq[k], ws, out[k])


@loop_jit
def gravity_batch(parent, geo, theta, g, q, ws, out):
    for k in range(q.shape[0]):
        gravity_into(parent, geo, theta, g, q[k], ws, out[k])


@loop_jit
def crba_batch(parent, geo, theta, q, ws, out):
    for k in range(q.shape[0]):
        crba_into(parent, geo, theta, q[k], ws, out[k])


@loop_jit
def momentum_batch(parent, geo, theta, g, q, dq, ws, p_out, ctdq):
    for k in range(q.shape[0]):
        momentum_into(parent, geo, theta, g, q[k], dq[k], ws, p_out[k], ctdq[k])


@loop_jit
def regressor_batch(parent, geo, g, q, dq, ddq, ws, blk, out):
    for k in range(q.shape[0]):
        regressor_into(parent, geo, g, q[k], dq[k], ddq[k], ws, blk, out[k])


@loop_jit
def base_regressor_batch(parent, geo, g, index, q, dq, ddq, ws, blk, Ystd, out):
    for k in range(q.shape[0]):
        regressor_into(parent, geo, g, q[k], dq[k], ddq[k], ws, blk, Ystd)
        select_into(Ystd, index, out[k])


@loop_jit
def momentum_regressor_batch(parent, geo, g, q, dq, ws, blk, Yp, Yb):
    for k in range(q.shape[0]):
        momentum_regressor_into(parent, geo, g, q[k], dq[k], ws, blk, Yp[k], Yb[k])


@loop_jit
def base_momentum_regressor_batch(parent, geo, g, index, q, dq, ws, blk, Sp, Sb, Yp, Yb):
    for k in range(q.shape[0]):
        momentum_regressor_into(parent, geo, g, q[k], dq[k], ws, blk, Sp, Sb)
        select_into(Sp, index, Yp[k])
        select_into(Sb, index, Yb[k])
