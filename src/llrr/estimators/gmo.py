r"""GMO: the generalized momentum observer (De Luca and Mattone 2003; De Luca et al. 2006).

.. math::
    r = K_O\Big(p - \int_0^t (\tau_a - \beta(q, \dot q) + r)\,ds - p(0)\Big),\qquad \hat\tau_{int} = r

so that :math:`\dot r = K_O(\tau_{int} - r)`: each joint's estimate is the true interaction torque
through a first-order low-pass of bandwidth :math:`K_O` [1/s], exactly, whatever the motion, and
without the joint acceleration or :math:`M^{-1}`.  Discretised with the actuator torque held over
the sample (zero-order hold): ``s += Ts (tau_a - beta + r)``, ``r = K_O (p - s)``; stable for
``K_O Ts < 2``.  The estimate starts at 0 (``s = p`` at the first sample).  Inputs go through the
angle filter of :mod:`llrr.estimators.momentum`.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from .._jit import loop_jit

from ..dynamics import N3
from .momentum import AF_SIZE, V_P, V_U, MomentumEstimator, load_input, momentum_input_into, momentum_output
from .registry import MethodSpec, register

__all__ = ["GeneralizedMomentumObserver", "DEFAULT_GMO_GAIN"]

#: default observer bandwidth K_O [1/s]: time constant 40 ms, so that the estimate's lag stays well
#: under requirement 2's 0.1 s
DEFAULT_GMO_GAIN = 25.0

# layout tables (docs/conventions.md, "Packed arrays"): the GMO's state follows the momentum kernels' shared part
#: the GMO's state in ``st`` (from AF_SIZE; GMO_STATE values)
G_S = AF_SIZE  # s = the integral of tau_a - beta + r, plus p(0) (N3) [N m s]
G_STARTED = G_S + N3  # 1.0 once started
GMO_STATE = G_STARTED + 1 - AF_SIZE  # 4
#: the GMO's parameter vector ``par``: K_O (N3) [1/s]
GP_K = 0


@njit(cache=True, nogil=True, inline="always")
def gmo_step(chi, jp, af, par, st, q, dq, tau_a, dt, M, v, out):
    """One sample of the GMO; ``par`` = K_O (3); ``st[AF_SIZE:]`` = [s (3), started] (``G_*``)."""
    momentum_input_into(chi, jp, af, st, q, dq, tau_a, dt, M, v)
    gmo_update(jp, par, st, dq, dt, M, v, out)


@njit(cache=True, nogil=True, inline="always")
def gmo_update(jp, par, st, dq, dt, M, v, out):
    """:func:`gmo_step` after the input stage (``M``, ``v`` from ``momentum_input_into``)."""
    if st[G_STARTED] == 0.0:
        for j in range(N3):
            st[G_S + j] = v[V_P + j]
        st[G_STARTED] = 1.0
    for j in range(N3):
        out[j] = par[GP_K + j] * (v[V_P + j] - st[G_S + j])
    c0, c1, c2 = momentum_output(jp, dq, st, out)
    st[G_S] -= c0 / par[GP_K]
    st[G_S + 1] -= c1 / par[GP_K + 1]
    st[G_S + 2] -= c2 / par[GP_K + 2]
    for j in range(N3):
        st[G_S + j] += dt * (v[V_U + j] + out[j])


@loop_jit
def gmo_batch(jp, par, st, dq, dt, X, M, v, out):
    """:func:`gmo_update` over the input stage of every sample (``momentum.momentum_inputs``)."""
    for k in range(dq.shape[0]):
        load_input(X, k, M, v)
        gmo_update(jp, par, st, dq[k], dt, M, v, out[k])


class GeneralizedMomentumObserver(MomentumEstimator):
    """The GMO on ``model`` (module docstring).

    Parameters
    ----------
    model : RobotModel (a calibrated one, with its identified friction)
    sample_period : float [s]
    gain : float or (3,), K_O [1/s], default :data:`DEFAULT_GMO_GAIN`
    sigma_q, sigma_dq, angle_filter : the angle filter (:class:`~llrr.estimators.momentum.MomentumEstimator`)
    """

    method = "GMO"
    STATE = GMO_STATE
    _kernel = staticmethod(gmo_step)
    _batch = staticmethod(gmo_batch)

    def __init__(self, model, sample_period: float = 1e-3, gain=DEFAULT_GMO_GAIN, sigma_q=None, sigma_dq=None,
                 angle_filter: bool = True):
        super().__init__(model, sample_period, sigma_q, sigma_dq, angle_filter)
        k = np.broadcast_to(np.asarray(gain, dtype=float), (3,)).copy()
        if not np.all(np.isfinite(k)) or np.any(k <= 0) or np.any(k * self.sample_period >= 2.0):
            raise ValueError(f"gain = {gain!r}: K_O must be > 0 and < 2 / sample_period = "
                             f"{2.0 / self.sample_period:g} 1/s")
        self.gain = k
        self.par = k
        self.reset()

    def settings(self) -> dict:
        return {"gain": self.gain.tolist(), **super().settings()}


def _factory(model, sample_period=1e-3, gmo_gain=DEFAULT_GMO_GAIN, sigma_q=None, sigma_dq=None, angle_filter=True):
    return GeneralizedMomentumObserver(model, sample_period, gmo_gain, sigma_q, sigma_dq, angle_filter)


register(MethodSpec(
    name="GMO", title="generalized momentum observer (De Luca et al.), on the calibrated model",
    equations="docs/estimators.md#gmo", factory=_factory, model="calibrated", convergence="exponential",
    convergence_note="r' = K_O (tau_int - r): exponential with rate K_O (De Luca and Mattone 2003)",
    color="tab:purple",
    any_robot="llrr.estimators.chain_observers:gmo_factory"))
