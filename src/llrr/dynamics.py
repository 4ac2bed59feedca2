r"""Rigid-body dynamics of the planar 3-DOF chain in base parameters.

Model (consistent form of eq. 1, errata E1)::

    tau_a + tau_int = M(chi, q) ddq + C(chi, q, dq) + G(chi, q) + F_v dq
                    = W(q, dq, ddq) chi + F_v dq                       (eq. 10)

q1 is the thigh angle from the horizontal, q2 and q3 are relative to the
previous link, counter-clockwise positive, gravity along -y (A13-A15).  All
functions are pure, accept one state ``(3,)`` or a stack ``(N, 3)`` and return
``(3, 3)``/``(3,)`` or ``(N, 3, 3)``/``(N, 3)`` respectively.

The scalar kernels (``*_into``, ``*_k``) are numba-compiled with ``cache=True``
and write into caller-owned buffers so that compiled loops (plant, controller,
estimators) can call them without allocating.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from ._jit import loop_jit

from .parameters import Parameters

__all__ = [
    "base_parameters",
    "inertia_matrix",
    "coriolis",
    "coriolis_matrix",
    "gravity",
    "regressor",
    "friction",
    "forward_dynamics",
    "inverse_dynamics",
    "kinetic_energy",
    "potential_energy",
    "momentum_regressor",
    "N_BASE",
    "N3",
    "sincos_step",
    "trig_from",
]

#: number of base inertial parameters (eq. 15)
N_BASE = 9
#: joints of the planar chain's closed form (hip, knee, ankle): the joint count of every 3-joint kernel's
#: per-joint block (``X0 + j`` for ``j in range(N3)``)
N3 = 3


def base_parameters(p: Parameters) -> np.ndarray:
    r"""Base inertial parameters chi of eq. 11 / A17, shape (9,).

    .. math::
        \chi_1 &= I_1+I_2+I_3 + l_1^2(m_2+m_3) + l_2^2 m_3 + b_1^2 m_1 + b_2^2 m_2 + b_3^2 m_3\\
        \chi_2 &= g_0 (l_1 m_2 + l_1 m_3 + b_1 m_1),\quad
        \chi_3 = m_3 l_2^2 + m_2 b_2^2 + m_3 b_3^2 + I_2 + I_3\\
        \chi_4 &= l_1 l_2 m_3 + l_1 b_2 m_2,\quad \chi_5 = g_0 (l_2 m_3 + b_2 m_2),\quad
        \chi_6 = m_3 b_3^2 + I_3\\
        \chi_7 &= l_2 b_3 m_3,\quad \chi_8 = l_1 b_3 m_3,\quad \chi_9 = g_0 b_3 m_3
    """
    l1, l2, _ = p.lengths
    m1, m2, m3 = p.masses
    b1, b2, b3 = p.com
    i1, i2, i3 = p.inertia
    g = p.gravity
    return np.array(
        [
            i1 + i2 + i3 + l1**2 * (m2 + m3) + l2**2 * m3 + b1**2 * m1 + b2**2 * m2 + b3**2 * m3,
            g * (l1 * m2 + l1 * m3 + b1 * m1),
            m3 * l2**2 + m2 * b2**2 + m3 * b3**2 + i2 + i3,
            l1 * l2 * m3 + l1 * b2 * m2,
            g * (l2 * m3 + b2 * m2),
            m3 * b3**2 + i3,
            l2 * b3 * m3,
            l1 * b3 * m3,
            g * b3 * m3,
        ]
    )


# ----------------------------------------------------------------------------
# compiled scalar kernels
# ----------------------------------------------------------------------------
@njit(cache=True, nogil=True)
def _trig(q):
    """(c1, c12, c123, c2, s2, c3, s3, c23, s23) from six sin/cos calls and the addition theorems."""
    return trig_from(np.sin(q[0]), np.cos(q[0]), np.sin(q[1]), np.cos(q[1]), np.sin(q[2]), np.cos(q[2]))


#: the largest angle step [rad] :func:`sincos_step` takes by its series (beyond it: sin and cos again)
SINCOS_STEP_MAX = 0.1
#: Taylor coefficients of sin d (d^3 ... d^9) and cos d (d^2 ... d^10)
_S3, _S5, _S7, _S9 = -1.0 / 6.0, 1.0 / 120.0, -1.0 / 5040.0, 1.0 / 362880.0
_C2, _C4, _C6, _C8, _C10 = -0.5, 1.0 / 24.0, -1.0 / 720.0, 1.0 / 40320.0, -1.0 / 3628800.0


@njit(cache=True, nogil=True, inline="always")
def sincos_step(x, s, c, d):
    """``(sin(x + d), cos(x + d))`` from ``s = sin x``, ``c = cos x``: the addition theorem with the series
    of sin d (to d^9) and cos d (to d^10), whose remainders are below 1e-18 for |d| <= SINCOS_STEP_MAX.

    The plant's Runge-Kutta stages move each joint by ``h dq / 2`` or ``h dq`` (below 1e-2 rad at 1 kHz): a
    few multiplications instead of a library ``sincos``, which took half of a closed-loop sample
    (``perf``, docs/benchmarks.md).  Agrees with ``np.sin``/``np.cos`` of ``x + d`` to a few 1e-16
    (``tests/test_dynamics.py``)."""
    if not abs(d) <= SINCOS_STEP_MAX:
        return np.sin(x + d), np.cos(x + d)
    d2 = d * d
    sd = d * (1.0 + d2 * (_S3 + d2 * (_S5 + d2 * (_S7 + d2 * _S9))))
    cd = 1.0 + d2 * (_C2 + d2 * (_C4 + d2 * (_C6 + d2 * (_C8 + d2 * _C10))))
    return s * cd + c * sd, c * cd - s * sd


@njit(cache=True, nogil=True, inline="always")
def trig_from(s1, c1, s2, c2, s3, c3):
    """The 9-tuple of :func:`_trig` from the joints' sines and cosines."""
    c12 = c1 * c2 - s1 * s2
    s12 = s1 * c2 + c1 * s2
    c23 = c2 * c3 - s2 * s3
    s23 = s2 * c3 + c2 * s3
    c123 = c12 * c3 - s12 * s3
    return c1, c12, c123, c2, s2, c3, s3, c23, s23


@njit(cache=True, nogil=True)
def _mass_from_trig(chi, c2, c3, c23, M):
    """M(chi, q) of A18-A24."""
    m11 = chi[0] + 2.0 * chi[3] * c2 + 2.0 * chi[6] * c3 + 2.0 * chi[7] * c23
    m12 = chi[2] + chi[3] * c2 + 2.0 * chi[6] * c3 + chi[7] * c23
    m13 = chi[5] + chi[6] * c3 + chi[7] * c23
    m22 = chi[2] + 2.0 * chi[6] * c3
    m23 = chi[5] + chi[6] * c3
    M[0, 0] = m11
    M[0, 1] = m12
    M[0, 2] = m13
    M[1, 0] = m12
    M[1, 1] = m22
    M[1, 2] = m23
    M[2, 0] = m13
    M[2, 1] = m23
    M[2, 2] = chi[5]


@njit(cache=True, nogil=True, inline="always")
def _dM_coefficients(chi, s2, s3, s23):
    """The non-zero entries of D2 = dM/dq2 (first row/column only) and D3 = dM/dq3:
    ``(a11, a12, a13, b11, b12, b13, b22, b23)``."""
    x4 = chi[3]
    x7 = chi[6]
    x8 = chi[7]
    return (-2.0 * x4 * s2 - 2.0 * x8 * s23, -x4 * s2 - x8 * s23, -x8 * s23,
            -2.0 * x7 * s3 - 2.0 * x8 * s23, -2.0 * x7 * s3 - x8 * s23, -x7 * s3 - x8 * s23,
            -2.0 * x7 * s3, -x7 * s3)


@njit(cache=True, nogil=True, inline="always")
def _kinetic_gradient(a11, a12, a13, b11, b12, b13, b22, b23, w1, w2, w3):
    """``(d/dq2, d/dq3)`` of ``dq^T M dq`` from :func:`_dM_coefficients` (it does not depend on q1)."""
    qd2q = a11 * w1 * w1 + 2.0 * a12 * w1 * w2 + 2.0 * a13 * w1 * w3
    qd3q = b11 * w1 * w1 + b22 * w2 * w2 + 2.0 * b12 * w1 * w2 + 2.0 * b13 * w1 * w3 + 2.0 * b23 * w2 * w3
    return qd2q, qd3q


@njit(cache=True, nogil=True)
def _coriolis_from_trig(chi, s2, s3, s23, dq, out):
    r"""C = Mdot dq - 1/2 d/dq (dq^T M dq), equal to the Christoffel form A27-A29 (A30-A33)."""
    a11, a12, a13, b11, b12, b13, b22, b23 = _dM_coefficients(chi, s2, s3, s23)
    w1 = dq[0]
    w2 = dq[1]
    w3 = dq[2]
    # Mdot = D2 w2 + D3 w3
    n11 = a11 * w2 + b11 * w3
    n12 = a12 * w2 + b12 * w3
    n13 = a13 * w2 + b13 * w3
    n22 = b22 * w3
    n23 = b23 * w3
    qd2q, qd3q = _kinetic_gradient(a11, a12, a13, b11, b12, b13, b22, b23, w1, w2, w3)
    out[0] = n11 * w1 + n12 * w2 + n13 * w3
    out[1] = n12 * w1 + n22 * w2 + n23 * w3 - 0.5 * qd2q
    out[2] = n13 * w1 + n23 * w2 - 0.5 * qd3q


@njit(cache=True, nogil=True)
def _gravity_from_trig(chi, c1, c12, c123, out):
    """G(chi, q) of A35-A37."""
    out[2] = chi[8] * c123
    out[1] = chi[4] * c12 + out[2]
    out[0] = chi[1] * c1 + out[1]


@njit(cache=True, nogil=True)
def mass_matrix_into(chi, q, M):
    """M(chi, q) of A18-A24 into the (3, 3) buffer ``M``."""
    c1, c12, c123, c2, s2, c3, s3, c23, s23 = _trig(q)
    _mass_from_trig(chi, c2, c3, c23, M)


@njit(cache=True, nogil=True)
def coriolis_into(chi, q, dq, out):
    r"""Coriolis/centripetal vector C(chi, q, dq) (A30-A33) into ``out``.

    Computed as :math:`C = \dot M \dot q - \tfrac12 \partial_q(\dot q^T M \dot q)`,
    which equals the Christoffel-symbol form A27-A29.
    """
    c1, c12, c123, c2, s2, c3, s3, c23, s23 = _trig(q)
    _coriolis_from_trig(chi, s2, s3, s23, dq, out)


@njit(cache=True, nogil=True)
def gravity_into(chi, q, out):
    """Gravity vector G(chi, q) of A35-A37 into ``out``."""
    c1, c12, c123, c2, s2, c3, s3, c23, s23 = _trig(q)
    _gravity_from_trig(chi, c1, c12, c123, out)


@njit(cache=True, nogil=True)
def dynamics_terms_into(chi, q, dq, M, cg):
    """M(chi, q) into ``M`` and C(chi, q, dq) + G(chi, q) into ``cg``, sharing the trigonometry.

    Used by the hot loops (plant, controller, estimators).
    """
    c1, c12, c123, c2, s2, c3, s3, c23, s23 = _trig(q)
    _mass_from_trig(chi, c2, c3, c23, M)
    _coriolis_from_trig(chi, s2, s3, s23, dq, cg)
    g3 = chi[8] * c123
    g2 = chi[4] * c12 + g3
    cg[0] += chi[1] * c1 + g2
    cg[1] += g2
    cg[2] += g3


@njit(cache=True, nogil=True)
def regressor_into(q, dq, ddq, W):
    """Regressor W(q, dq, ddq) of A40-A41 into the (3, 9) buffer ``W``."""
    c1, c12, c123, c2, s2, c3, s3, c23, s23 = _trig(q)
    w1, w2, w3 = dq[0], dq[1], dq[2]
    a1, a2, a3 = ddq[0], ddq[1], ddq[2]
    W[0, 0] = a1
    W[0, 1] = c1
    W[0, 2] = a2
    W[0, 3] = -s2 * w2 * w2 - 2.0 * w1 * s2 * w2 + 2.0 * a1 * c2 + a2 * c2
    W[0, 4] = c12
    W[0, 5] = a3
    r7 = 2.0 * a1 * c3 - w3 * w3 * s3 + 2.0 * a2 * c3 + a3 * c3 - 2.0 * w1 * w3 * s3 - 2.0 * w2 * w3 * s3
    W[0, 6] = r7
    W[0, 7] = (
        -s23 * w2 * w2
        - 2.0 * s23 * w2 * w3
        - 2.0 * w1 * s23 * w2
        - s23 * w3 * w3
        - 2.0 * w1 * s23 * w3
        + 2.0 * a1 * c23
        + a2 * c23
        + a3 * c23
    )
    W[0, 8] = c123
    W[1, 0] = 0.0
    W[1, 1] = 0.0
    W[1, 2] = a1 + a2
    W[1, 3] = s2 * w1 * w1 + a1 * c2
    W[1, 4] = c12
    W[1, 5] = a3
    W[1, 6] = r7
    W[1, 7] = s23 * w1 * w1 + a1 * c23
    W[1, 8] = c123
    W[2, 0] = 0.0
    W[2, 1] = 0.0
    W[2, 2] = 0.0
    W[2, 3] = 0.0
    W[2, 4] = 0.0
    W[2, 5] = a1 + a2 + a3
    W[2, 6] = s3 * w1 * w1 + 2.0 * s3 * w1 * w2 + s3 * w2 * w2 + a1 * c3 + a2 * c3
    W[2, 7] = s23 * w1 * w1 + a1 * c23
    W[2, 8] = c123


#: :func:`solve_spd3_into` uses the adjugate while trace(M)^3 <= this x det(M)
ADJUGATE_TRACE3_DET = 1e5


@njit(cache=True, nogil=True)
def solve_spd3_into(M, b, x):
    """Solve ``M x = b`` for a symmetric positive definite 3x3 ``M``: by its adjugate (one division) when
    ``M`` is well conditioned, else by Cholesky.

    The plant's four Runge-Kutta stages each solve one such system, one after the other: a Cholesky
    factorisation's three square roots and six divisions are a serial chain of slow instructions there,
    the adjugate's products are independent (the closed loop 1.2-1.3x faster, docs/benchmarks.md).  The
    adjugate's error grows faster than cond(M) eps, so it is used only while ``trace^3 <= 1e5 det``
    (then cond(M) <= trace^3 / (4 det) <= 2.5e4; the robot's M: trace^3 / det <= 4.3e3, cond <= 131).
    ``tests/test_dynamics.py`` checks both against ``numpy.linalg.solve`` up to cond = 1e8.
    """
    a11 = M[0, 0]
    a12 = M[0, 1]
    a13 = M[0, 2]
    a22 = M[1, 1]
    a23 = M[1, 2]
    a33 = M[2, 2]
    c11 = a22 * a33 - a23 * a23
    c12 = a13 * a23 - a12 * a33
    c13 = a12 * a23 - a13 * a22
    det = a11 * c11 + a12 * c12 + a13 * c13
    tr = a11 + a22 + a33
    c33 = a11 * a22 - a12 * a12
    # positive leading minors (Sylvester: M is SPD) and well conditioned; otherwise Cholesky, which gives NaN
    # for a matrix that is not SPD (a non-physical model), as the callers expect
    if a11 > 0.0 and c33 > 0.0 and det > 0.0 and tr * tr * tr <= ADJUGATE_TRACE3_DET * det:
        c22 = a11 * a33 - a13 * a13
        c23 = a12 * a13 - a11 * a23
        inv = 1.0 / det
        x[0] = (c11 * b[0] + c12 * b[1] + c13 * b[2]) * inv
        x[1] = (c12 * b[0] + c22 * b[1] + c23 * b[2]) * inv
        x[2] = (c13 * b[0] + c23 * b[1] + c33 * b[2]) * inv
        return
    l11 = np.sqrt(a11)
    l21 = a12 / l11
    l31 = a13 / l11
    l22 = np.sqrt(a22 - l21 * l21)
    l32 = (a23 - l31 * l21) / l22
    l33 = np.sqrt(a33 - l31 * l31 - l32 * l32)
    y1 = b[0] / l11
    y2 = (b[1] - l21 * y1) / l22
    y3 = (b[2] - l31 * y1 - l32 * y2) / l33
    x[2] = y3 / l33
    x[1] = (y2 - l32 * x[2]) / l22
    x[0] = (y1 - l21 * x[1] - l31 * x[2]) / l11


@njit(cache=True, nogil=True)
def forward_dynamics_into(chi, fv, q, dq, tau, M, h, ddq):
    r"""ddq = M^{-1} (tau - C - G - F_v dq); ``tau = tau_a + tau_int``.

    ``M`` (3, 3) and ``h`` (3,) are scratch buffers.
    """
    dynamics_terms_into(chi, q, dq, M, h)
    h[0] = tau[0] - h[0] - fv[0] * dq[0]
    h[1] = tau[1] - h[1] - fv[1] * dq[1]
    h[2] = tau[2] - h[2] - fv[2] * dq[2]
    solve_spd3_into(M, h, ddq)


@njit(cache=True, nogil=True)
def _momentum_columns(c2, c3, c23, k, w1, w2, w3, P):
    """Columns of p = M dq = Wp chi, with ``k`` multiplying the q-independent entries."""
    for i in range(3):
        for j in range(9):
            P[i, j] = 0.0
    P[0, 0] = k * w1
    P[0, 2] = k * w2
    P[1, 2] = k * (w1 + w2)
    P[0, 3] = (2.0 * w1 + w2) * c2
    P[1, 3] = w1 * c2
    P[0, 5] = k * w3
    P[1, 5] = k * w3
    P[2, 5] = k * (w1 + w2 + w3)
    a = (2.0 * w1 + 2.0 * w2 + w3) * c3
    P[0, 6] = a
    P[1, 6] = a
    P[2, 6] = (w1 + w2) * c3
    P[0, 7] = (2.0 * w1 + w2 + w3) * c23
    P[1, 7] = w1 * c23
    P[2, 7] = w1 * c23


@njit(cache=True, nogil=True)
def momentum_regressor_into(q, dq, Wp, Wb, T, zero3):
    r"""Momentum form of the regressor, free of joint accelerations.

    ``Wp chi = p = M(q) dq`` and ``d/dt(Wp) chi + Wb chi = W(q, dq, ddq) chi``, i.e.
    ``Wb = W(q, dq, 0) - (dWp/dq) dq`` (the gravity and the
    :math:`-\tfrac12\partial_q(\dot q^TM\dot q)` terms).  ``zero3`` is a zero (3,) buffer.
    """
    c1, c12, c123, c2, s2, c3, s3, c23, s23 = _trig(q)
    w1, w2, w3 = dq[0], dq[1], dq[2]
    _momentum_columns(c2, c3, c23, 1.0, w1, w2, w3, Wp)
    regressor_into(q, dq, zero3, Wb)
    # subtract d/dt Wp at ddq = 0 (only the trigonometric factors change)
    _momentum_columns(-s2 * w2, -s3 * w3, -s23 * (w2 + w3), 0.0, w1, w2, w3, T)
    for i in range(3):
        for j in range(9):
            Wb[i, j] -= T[i, j]


# ----------------------------------------------------------------------------
# batch kernels (loops in compiled code, no allocation: llrr._jit.loop_jit)
# ----------------------------------------------------------------------------
@loop_jit
def _mass_batch(chi, q, out):
    for k in range(q.shape[0]):
        mass_matrix_into(chi, q[k], out[k])


@loop_jit
def _coriolis_batch(chi, q, dq, out):
    for k in range(q.shape[0]):
        coriolis_into(chi, q[k], dq[k], out[k])


@loop_jit
def _gravity_batch(chi, q, out):
    for k in range(q.shape[0]):
        gravity_into(chi, q[k], out[k])


@loop_jit
def _regressor_batch(q, dq, ddq, out):
    for k in range(q.shape[0]):
        regressor_into(q[k], dq[k], ddq[k], out[k])


@loop_jit
def _momentum_batch(q, dq, Wp, Wb, T, z):
    for k in range(q.shape[0]):
        momentum_regressor_into(q[k], dq[k], Wp[k], Wb[k], T, z)


@loop_jit
def _forward_batch(chi, fv, q, dq, tau, M, h, out):
    for k in range(q.shape[0]):
        forward_dynamics_into(chi, fv, q[k], dq[k], tau[k], M, h, out[k])


# ----------------------------------------------------------------------------
# public, validated wrappers
# ----------------------------------------------------------------------------
def _chi(chi) -> np.ndarray:
    chi = np.ascontiguousarray(chi, dtype=float)
    if chi.shape != (N_BASE,):
        raise ValueError(f"chi: expected shape (9,) (base parameters of eq. 11), got {chi.shape}")
    return chi


def _states(*arrays, names):
    out = []
    shape = None
    for a, n in zip(arrays, names):
        a = np.ascontiguousarray(a, dtype=float)
        if a.ndim not in (1, 2) or a.shape[-1] != 3:
            raise ValueError(f"{n}: expected shape (3,) or (N, 3) in joint order hip, knee, ankle, got {a.shape}")
        if shape is not None and a.shape != shape:
            raise ValueError(f"{n}: shape {a.shape} does not match {names[0]} shape {shape}")
        shape = a.shape
        out.append(a)
    single = out[0].ndim == 1
    return [np.atleast_2d(a) for a in out], single


def inertia_matrix(chi, q) -> np.ndarray:
    """Inertia matrix M(chi, q), A18-A24; shape (3, 3) or (N, 3, 3)."""
    chi = _chi(chi)
    (q,), single = _states(q, names=("q",))
    out = np.empty((q.shape[0], 3, 3))
    _mass_batch(chi, q, out)
    return out[0] if single else out


def coriolis(chi, q, dq) -> np.ndarray:
    """Coriolis and centripetal vector C(chi, q, dq), A30-A33; shape (3,) or (N, 3)."""
    chi = _chi(chi)
    (q, dq), single = _states(q, dq, names=("q", "dq"))
    out = np.empty_like(q)
    _coriolis_batch(chi, q, dq, out)
    return out[0] if single else out


def gravity(chi, q) -> np.ndarray:
    """Gravity vector G(chi, q), A35-A37; shape (3,) or (N, 3)."""
    chi = _chi(chi)
    (q,), single = _states(q, names=("q",))
    out = np.empty_like(q)
    _gravity_batch(chi, q, out)
    return out[0] if single else out


def regressor(q, dq, ddq) -> np.ndarray:
    """Regressor W(q, dq, ddq) with W chi = M ddq + C + G (eq. 10, A41); (3, 9) or (N, 3, 9)."""
    (q, dq, ddq), single = _states(q, dq, ddq, names=("q", "dq", "ddq"))
    out = np.empty((q.shape[0], 3, N_BASE))
    _regressor_batch(q, dq, ddq, out)
    return out[0] if single else out


def momentum_regressor(q, dq) -> tuple[np.ndarray, np.ndarray]:
    r"""``(Wp, Wb)``, each (3, 9) or (N, 3, 9): ``Wp chi = M dq`` and ``d/dt(Wp) + Wb = W``.

    The acceleration-free form of the model used by filtered (batch) identification:
    :math:`\tau = \tfrac{d}{dt}(W_p\chi) + W_b\chi` needs no differentiated velocity.
    """
    (q, dq), single = _states(q, dq, names=("q", "dq"))
    Wp = np.empty((q.shape[0], 3, N_BASE))
    Wb = np.empty((q.shape[0], 3, N_BASE))
    _momentum_batch(q, dq, Wp, Wb, np.empty((3, N_BASE)), np.zeros(3))
    return (Wp[0], Wb[0]) if single else (Wp, Wb)


def friction(p: Parameters, dq) -> np.ndarray:
    """Viscous friction torque tau_fri = F_v dq (A16) [N m]."""
    dq = np.asarray(dq, dtype=float)
    if dq.shape[-1:] != (3,):
        raise ValueError(f"dq: expected shape (3,) or (N, 3), got {dq.shape}")
    return dq * p.viscous_friction


def forward_dynamics(chi, viscous_friction, q, dq, tau) -> np.ndarray:
    r"""Joint accelerations :math:`\ddot q = M^{-1}(\tau - C - G - F_v \dot q)`.

    ``tau`` is the total applied joint torque ``tau_a + tau_int`` [N m].
    """
    chi = _chi(chi)
    fv = np.ascontiguousarray(viscous_friction, dtype=float)
    if fv.shape != (3,):
        raise ValueError(f"viscous_friction: expected shape (3,), got {fv.shape}")
    (q, dq, tau), single = _states(q, dq, tau, names=("q", "dq", "tau"))
    out = np.empty_like(q)
    _forward_batch(chi, fv, q, dq, tau, np.empty((3, 3)), np.empty(3), out)
    return out[0] if single else out


def inverse_dynamics(chi, viscous_friction, q, dq, ddq) -> np.ndarray:
    """Total joint torque ``W chi + F_v dq`` needed for the motion (q, dq, ddq)."""
    W = regressor(q, dq, ddq)
    return W @ _chi(chi) + np.asarray(dq, dtype=float) * np.asarray(viscous_friction, dtype=float)


def _dM(chi, q):
    """Partial derivatives dM/dq_k, k = 1..3 (dM/dq1 = 0), shape (3, 3, 3)."""
    s2, s3, s23 = np.sin(q[1]), np.sin(q[2]), np.sin(q[1] + q[2])
    x4, x7, x8 = chi[3], chi[6], chi[7]
    D = np.zeros((3, 3, 3))
    a11, a12, a13 = -2 * x4 * s2 - 2 * x8 * s23, -x4 * s2 - x8 * s23, -x8 * s23
    D[1] = [[a11, a12, a13], [a12, 0, 0], [a13, 0, 0]]
    b11, b12, b13 = -2 * x7 * s3 - 2 * x8 * s23, -2 * x7 * s3 - x8 * s23, -x7 * s3 - x8 * s23
    b22, b23 = -2 * x7 * s3, -x7 * s3
    D[2] = [[b11, b12, b13], [b12, b22, b23], [b13, b23, 0]]
    return D


def coriolis_matrix(chi, q, dq) -> np.ndarray:
    r"""Christoffel-form Coriolis matrix with :math:`C(q,\dot q)\dot q` = :func:`coriolis`.

    .. math:: C_{kj} = \sum_i \tfrac12 (\partial_i M_{kj} + \partial_j M_{ki} - \partial_k M_{ij}) \dot q_i

    With this choice :math:`\dot M - 2C` is skew-symmetric.  One state only.
    """
    chi = _chi(chi)
    q = np.asarray(q, dtype=float)
    dq = np.asarray(dq, dtype=float)
    if q.shape != (3,) or dq.shape != (3,):
        raise ValueError("coriolis_matrix takes one state: q and dq of shape (3,)")
    D = _dM(chi, q)  # D[i] = dM/dq_i
    # chris[k, j, i] = 1/2 (dM_kj/dq_i + dM_ki/dq_j - dM_ij/dq_k)
    chris = 0.5 * (
        np.einsum("ikj->kji", D) + np.einsum("jki->kji", D) - np.einsum("kij->kji", D)
    )
    return chris @ dq


def kinetic_energy(chi, q, dq) -> np.ndarray:
    """T = 1/2 dq^T M(q) dq [J]; scalar or (N,)."""
    M = inertia_matrix(chi, q)
    dq = np.asarray(dq, dtype=float)
    return 0.5 * np.einsum("...i,...ij,...j->...", dq, M, dq)


def potential_energy(chi, q) -> np.ndarray:
    """U = chi_2 s1 + chi_5 s12 + chi_9 s123 [J] (so that G = dU/dq, A12)."""
    chi = _chi(chi)
    q = np.asarray(q, dtype=float)
    q1 = q[..., 0]
    q12 = q1 + q[..., 1]
    q123 = q12 + q[..., 2]
    return chi[1] * np.sin(q1) + chi[4] * np.sin(q12) + chi[8] * np.sin(q123)
