r"""STO: a super-twisting (second-order sliding-mode) momentum observer.

Per joint, with the momentum error :math:`e = p - \hat p` and :math:`u = \tau_a - \beta` held over
the sample (:mod:`llrr.estimators.momentum`):

.. math::
    \dot{\hat p} = u + k_1|e|^{1/2}\operatorname{sign}(e) + \hat\tau_{int},\qquad
    \dot{\hat\tau}_{int} = k_2\operatorname{sign}(e)

The error obeys :math:`\dot e = -k_1|e|^{1/2}\operatorname{sign} e + x_2`,
:math:`\dot x_2 = -k_2\operatorname{sign} e + \dot\tau_{int}` with :math:`x_2 = \tau_{int} - \hat\tau_{int}`:
the super-twisting algorithm with the perturbation :math:`\dot\tau_{int}`.  If
:math:`|\dot\tau_{int}| \le L`, the gains

.. math:: k_2 = 2L > L,\qquad k_1 = \sqrt{12L} \;\ge\; \sqrt{4L(k_2 + L)/(k_2 - L)}

satisfy Levant's sufficient condition (Levant 1998, Automatica 34(3):379-384, the first-order robust
exact differentiator, whose error system this is), and :math:`(e, x_2)` reach 0 in finite time:
after that time the estimate equals the interaction torque exactly (in continuous time, without
noise).  Moreno and Osorio (2012, IEEE TAC 57(4):1035-1040) give a strict quadratic-like Lyapunov
function for the algorithm that proves this finite-time convergence and bounds its time.  Sampled
at :math:`T_s` with noise, the error stays in a neighbourhood of order :math:`k_2T_s` and of the
noise (docs/estimators.md).

``bound`` is L [N m/s], the largest rate of change of the interaction torque (and of the model
error) that the guarantee covers; default 50 N m/s, a 9.8 N m load applied over 0.2 s.
Discretised by explicit Euler; the estimate starts at 0 with :math:`\hat p = p` at the first sample.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from .._jit import loop_jit

from ..dynamics import N3
from .momentum import (AF_SIZE, V_P, V_U, MomentumEstimator, load_input, momentum_input_interpolated_into,
                       momentum_input_into, momentum_output)
from .registry import MethodSpec, register

__all__ = ["SuperTwistingObserver", "DEFAULT_STO_BOUND", "sto_gains"]

DEFAULT_STO_BOUND = 50.0  # N m / s

# layout tables (docs/conventions.md, "Packed arrays"): the STO's state follows the momentum kernels' shared part
#: the STO's state in ``st`` (from AF_SIZE; STO_STATE values)
ST_P = AF_SIZE  # the momentum estimate p_hat (N3) [N m s]
ST_TAU = ST_P + N3  # the interaction torque estimate tau_hat (N3) [N m]
ST_STARTED = ST_TAU + N3  # 1.0 once started
STO_STATE = ST_STARTED + 1 - AF_SIZE  # 7
#: the STO's parameter vector ``par`` (STO_PAR,)
SP_K1 = 0  # k1 (N3)
SP_K2 = SP_K1 + N3  # k2 (N3)
STO_PAR = SP_K2 + N3  # 6


def sto_gains(bound) -> tuple[np.ndarray, np.ndarray]:
    """``(k1, k2)`` from the bound L on the disturbance's rate [N m/s]: k2 = 2 L, k1 = sqrt(12 L)."""
    L = np.broadcast_to(np.asarray(bound, dtype=float), (3,)).copy()
    if not np.all(np.isfinite(L)) or np.any(L <= 0):
        raise ValueError(f"bound = {bound!r}: L must be > 0 N m/s")
    return np.sqrt(12.0 * L), 2.0 * L


def levant_condition(k1, k2, bound) -> bool:
    """Levant's sufficient condition k2 > L and k1^2 >= 4 L (k2 + L) / (k2 - L), per joint."""
    k1, k2, L = (np.broadcast_to(np.asarray(x, dtype=float), (3,)) for x in (k1, k2, bound))
    return bool(np.all(k2 > L) and np.all(k1 ** 2 >= 4 * L * (k2 + L) / (k2 - L) * (1 - 1e-12)))


@njit(cache=True, nogil=True, inline="always")
def sto_step(chi, jp, af, par, st, q, dq, tau_a, dt, M, v, out):
    """One sample of the STO; ``par`` = [k1 (3), k2 (3)] (``SP_*``); ``st[AF_SIZE:]`` = [p_hat (3), tau_hat (3),
    started] (``ST_*``)."""
    momentum_input_into(chi, jp, af, st, q, dq, tau_a, dt, M, v)
    sto_update(jp, par, st, dq, dt, M, v, out)


@njit(cache=True, nogil=True, inline="always")
def sto_update(jp, par, st, dq, dt, M, v, out):
    """:func:`sto_step` after the input stage (``M``, ``v`` from ``momentum_input_into``)."""
    if st[ST_STARTED] == 0.0:
        for j in range(N3):
            st[ST_P + j] = v[V_P + j]
            st[ST_TAU + j] = 0.0
        st[ST_STARTED] = 1.0
    for j in range(N3):
        out[j] = st[ST_TAU + j]
    c0, c1, c2 = momentum_output(jp, dq, st, out)
    st[ST_TAU] += c0
    st[ST_TAU + 1] += c1
    st[ST_TAU + 2] += c2
    for j in range(N3):
        e = v[V_P + j] - st[ST_P + j]
        sg = 1.0 if e > 0.0 else (-1.0 if e < 0.0 else 0.0)
        d = st[ST_TAU + j]
        st[ST_P + j] += dt * (v[V_U + j] + par[SP_K1 + j] * np.sqrt(abs(e)) * sg + d)
        st[ST_TAU + j] = d + dt * par[SP_K2 + j] * sg


@njit(cache=True, nogil=True, inline="always")
def sto_step_interpolated(chi, jp, af, par, st, q, dq, tau_a, tau_var, dt, M, v, out):
    """One sample whose inputs are interpolated (docs/estimators.md, "Interpolated samples"): prediction only,
    ``p_hat += Ts (u + tau_hat)`` with tau_hat held (the momentum error of an interpolated momentum is no
    measurement: its sign would move tau_hat by k2 Ts); ``tau_var`` is not used (fixed gains)."""
    if st[ST_STARTED] == 0.0:
        sto_step(chi, jp, af, par, st, q, dq, tau_a, dt, M, v, out)
        return
    momentum_input_interpolated_into(chi, jp, af, st, q, dq, tau_a, dt, M, v)
    for j in range(N3):
        out[j] = st[ST_TAU + j]
    c0, c1, c2 = momentum_output(jp, dq, st, out)
    st[ST_TAU] += c0
    st[ST_TAU + 1] += c1
    st[ST_TAU + 2] += c2
    for j in range(N3):
        st[ST_P + j] += dt * (v[V_U + j] + st[ST_TAU + j])  # p_hat += Ts (u + tau_hat)


@loop_jit
def sto_batch(jp, par, st, dq, dt, X, M, v, out):
    """:func:`sto_update` over the input stage of every sample (``momentum.momentum_inputs``)."""
    for k in range(dq.shape[0]):
        load_input(X, k, M, v)
        sto_update(jp, par, st, dq[k], dt, M, v, out[k])


class SuperTwistingObserver(MomentumEstimator):
    """The STO on ``model`` (module docstring).

    Parameters
    ----------
    model : RobotModel (a calibrated one, with its identified friction)
    sample_period : float [s]
    bound : float or (3,), L [N m/s]; the gains follow from it (:func:`sto_gains`)
    sigma_q, sigma_dq, angle_filter : the angle filter
    """

    method = "STO"
    STATE = STO_STATE
    _kernel = staticmethod(sto_step)
    _kernel_interpolated = staticmethod(sto_step_interpolated)
    _batch = staticmethod(sto_batch)

    def __init__(self, model, sample_period: float = 1e-3, bound=DEFAULT_STO_BOUND, sigma_q=None, sigma_dq=None,
                 angle_filter: bool = True):
        super().__init__(model, sample_period, sigma_q, sigma_dq, angle_filter)
        self.k1, self.k2 = sto_gains(bound)
        self.bound = np.broadcast_to(np.asarray(bound, dtype=float), (3,)).copy()
        self.par = np.empty(STO_PAR)
        self.par[SP_K1:SP_K1 + N3] = self.k1
        self.par[SP_K2:SP_K2 + N3] = self.k2
        self.reset()

    def settings(self) -> dict:
        return {"bound": self.bound.tolist(), "k1": self.k1.tolist(), "k2": self.k2.tolist(), **super().settings()}


def _factory(model, sample_period=1e-3, sto_bound=DEFAULT_STO_BOUND, sigma_q=None, sigma_dq=None, angle_filter=True):
    return SuperTwistingObserver(model, sample_period, sto_bound, sigma_q, sigma_dq, angle_filter)


register(MethodSpec(
    name="STO", title="super-twisting momentum observer (second-order sliding mode), on the calibrated model",
    equations="docs/estimators.md#sto", factory=_factory, model="calibrated", convergence="finite-time",
    convergence_note="finite-time convergence for |d tau_int/dt| <= L with k2 = 2L, k1 = sqrt(12L) (Levant's "
                     "sufficient condition, Levant 1998; strict Lyapunov function: Moreno and Osorio 2012, "
                     "IEEE TAC 57(4))",
    color="tab:brown",
    any_robot="llrr.estimators.chain_observers:sto_factory"))
