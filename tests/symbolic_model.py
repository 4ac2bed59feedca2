"""Independent symbolic Euler-Lagrange derivation of the 3-link planar chain.

Built from CoM positions and link energies only (no base parameters), so that
it checks llrr.dynamics (written in base parameters) from first principles.

The expressions are lambdified entry by entry (no ``sympy.simplify``: it took
~80 % of the derivation time and changes nothing numerically), so that every
function broadcasts over stacks of states: ``evaluate`` takes one state (3,)
or a stack (N, 3).
"""

from functools import lru_cache

import numpy as np
import sympy as sp


@lru_cache(maxsize=1)
def derive():
    """Lambdified M, C, G and total energy T + U of the chain, as nested lists of entries."""
    q = sp.symbols("q1:4")
    dq = sp.symbols("dq1:4")
    l1, l2, l3 = sp.symbols("l1:4", positive=True)
    m = sp.symbols("m1:4", positive=True)
    b = sp.symbols("b1:4", positive=True)
    inertia = sp.symbols("I1:4", positive=True)
    g0 = sp.symbols("g0", positive=True)
    t = sp.symbols("t")
    qt = [sp.Function(f"x{i}")(t) for i in range(3)]
    # absolute link angles (q1 from horizontal, q2, q3 relative)
    th = [qt[0], qt[0] + qt[1], qt[0] + qt[1] + qt[2]]
    joint = [sp.Matrix([0, 0])]
    joint.append(joint[0] + l1 * sp.Matrix([sp.cos(th[0]), sp.sin(th[0])]))
    joint.append(joint[1] + l2 * sp.Matrix([sp.cos(th[1]), sp.sin(th[1])]))
    T = 0
    U = 0
    for i in range(3):
        com = joint[i] + b[i] * sp.Matrix([sp.cos(th[i]), sp.sin(th[i])])
        v = com.diff(t)
        w = th[i].diff(t)
        T += sp.Rational(1, 2) * m[i] * (v.T * v)[0] + sp.Rational(1, 2) * inertia[i] * w**2
        U += m[i] * g0 * com[1]
    L = T - U
    dd = sp.symbols("ddq1:4")
    subs = {}
    for i in range(3):
        subs[qt[i].diff(t, 2)] = dd[i]
    for i in range(3):
        subs[qt[i].diff(t)] = dq[i]
    for i in range(3):
        subs[qt[i]] = q[i]
    eqs = []
    for i in range(3):
        e = sp.diff(L.diff(qt[i].diff(t)), t) - L.diff(qt[i])
        eqs.append(sp.expand(e.subs(subs)))
    eqs = sp.Matrix(eqs)
    Mmat = eqs.jacobian(dd)
    G = eqs.subs({d: 0 for d in dd}).subs({w: 0 for w in dq})
    C = sp.expand(eqs.subs({d: 0 for d in dd}) - G)
    args = (q, dq, (l1, l2, l3), m, b, inertia, g0)
    # lists (not Matrices) so that constant entries broadcast against array-valued ones
    fM = sp.lambdify(args, [[Mmat[i, j] for j in range(3)] for i in range(3)], "numpy")
    fC = sp.lambdify(args, [C[i] for i in range(3)], "numpy")
    fG = sp.lambdify(args, [G[i] for i in range(3)], "numpy")
    fE = sp.lambdify(args, (T + U).subs(subs), "numpy")
    return fM, fC, fG, fE


def _args(p, q, dq):
    q = np.asarray(q, dtype=float)
    dq = np.asarray(dq, dtype=float)
    return (tuple(q[..., i] for i in range(3)), tuple(dq[..., i] for i in range(3)), tuple(p.lengths),
            tuple(p.masses), tuple(p.com), tuple(p.inertia), p.gravity), q.shape[:-1]


def evaluate(p, q, dq):
    """M, C, G from the symbolic model for llrr.Parameters ``p``; q, dq of shape (3,) or (N, 3)."""
    fM, fC, fG, _ = derive()
    args, lead = _args(p, q, dq)
    M = np.array([[np.broadcast_to(np.asarray(e, dtype=float), lead) for e in row] for row in fM(*args)])
    C = np.array([np.broadcast_to(np.asarray(e, dtype=float), lead) for e in fC(*args)])
    G = np.array([np.broadcast_to(np.asarray(e, dtype=float), lead) for e in fG(*args)])
    # entries first -> states first
    return np.moveaxis(M, (0, 1), (-2, -1)), np.moveaxis(C, 0, -1), np.moveaxis(G, 0, -1)


def energy(p, q, dq):
    """Total mechanical energy T + U of the symbolic model; scalar or (N,)."""
    _, _, _, fE = derive()
    args, lead = _args(p, q, dq)
    return np.broadcast_to(np.asarray(fE(*args), dtype=float), lead)


def forward_dynamics(p, q, dq, tau, viscous_friction):
    """ddq = M^-1 (tau - C - G - F_v dq) of the symbolic model (the paper's plant: no Coulomb, no armature)."""
    M, C, G = evaluate(p, q, dq)
    rhs = np.asarray(tau, dtype=float) - C - G - np.asarray(viscous_friction, dtype=float) * np.asarray(dq, dtype=float)
    return np.linalg.solve(M, rhs[..., None])[..., 0]
