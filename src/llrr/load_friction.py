r"""Coulomb friction that grows with the torque a joint transmits (a geared joint's load-dependent friction):
one optional per-joint term of the n-joint model (:class:`llrr.chain_model.ChainModel`'s ``load_coulomb``).

.. math::
    \tau_{f,L,j} = \mu_j \, |\tau_{rb,j}| \, s(\dot q_j), \qquad s(\dot q) = \tanh(\dot q / v_c)

``tau_rb`` the rigid body's torque at the joint (``M(q) ddq + h(q, dq)`` of the links, without rotor inertia,
friction or offset: what the gear transmits), ``mu`` [-] the fraction of it lost to friction.  Real gears
(harmonic drives) show it: on the UR10e of Mamedov and Mikhel 2020 about 6-7 % of the shoulder-lift and elbow
torque (``benchmarks/real_robot.py``, docs/validation-real.md).

The term is linear in ``mu`` once ``tau_rb`` is known; ``tau_rb`` depends on the rigid-body parameters, so the
batch calibration (:mod:`llrr.estimators.chain_calibration`) makes the column from its previous pass's
parameters (a fixed point, :data:`PASSES` passes).  Off (``load_coulomb = None``) the model's parameter layout is
the one without the term, number for number.
"""

from __future__ import annotations

import numpy as np

__all__ = ["GROUP", "UNIT", "PASSES", "column", "torque"]

#: the term's parameter group in the model's theta (after the four joint-term groups)
GROUP = "load_coulomb"
UNIT = "-"
#: calibration passes after the first one without the term (the column from the previous pass's beta)
PASSES = 3


def column(tau_rb, dq, coulomb_velocity: float) -> np.ndarray:
    """The term's regressor column per joint, ``|tau_rb| tanh(dq / v_c)``: (N, n) or (n,)."""
    return np.abs(np.asarray(tau_rb, dtype=float)) * np.tanh(np.asarray(dq, dtype=float) / coulomb_velocity)


def torque(mu, tau_rb, dq, coulomb_velocity: float) -> np.ndarray:
    """The term's torque ``mu |tau_rb| s(dq)`` [N m]."""
    return np.asarray(mu, dtype=float) * column(tau_rb, dq, coulomb_velocity)
