"""Speed of the estimators on any robot (llrr.estimators.chain_observers) on the six-joint UR10e (docs/benchmarks.md,
"Estimators on any robot").

* batch: ``run(recording)`` of GMO and KF (input stage and update, validity mask and result included) over a
  synthetic log of N samples, samples/s (issue 19's target: >= 0.5 M samples/s), and of STO, ID, NDO;
* the input stage alone (``inputs``: angle filter, M, p, beta per sample, what GMO, KF and STO share) and llrr's
  model terms (``chain_model.momentum_terms_vc_into``: M, p = M dq, beta = G - C^T dq + F) in a compiled loop, and
  their rigid-body part as one fused pass (``chain_kernels.momentum_terms_into``, now) against the three
  separate passes (CRBA, momentum, gravity) it replaced;
* one ``step()`` from Python, µs (target <= 10 µs);
* Pinocchio's own per-sample cost of the same terms from its Python bindings: ``crba`` + ``nonLinearEffects``
  (M and C dq + G) and ``crba`` + ``computeCoriolisMatrix`` + ``computeGeneralizedGravity`` (M, C, G).

Without the UR10e URDF (../shared/datasets/ur10e) it says so and falls back to the four-joint exo4.

Every row is timed in turn, round after round, and the best round kept (the machine is shared: its load changes
within seconds; ``python benchmarks/machine_speed.py`` beside it says how loaded it was).

Run:  python benchmarks/chain_estimators.py [--samples 20000] [--calls 2000] [--rounds 25] [--ur10e PATH]
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from llrr.backends import chain_kernels as CK  # llrr first: it sets numba's cache folder
from llrr.chain_model import ChainModel, momentum_terms_vc_into
from llrr.estimators import make_estimator
from llrr.robot import load_robot, robot_from_urdf
from llrr.simulation.recording import Recording

_ROOT = Path(__file__).resolve().parents[1]
UR10E = next((c for c in (p / "shared" / "datasets" / "ur10e" / "urdf" / "ur10e.urdf" for p in (_ROOT.parent,
                                                                                              _ROOT.parents[1]))
              if c.is_file()), _ROOT.parent / "shared" / "datasets" / "ur10e" / "urdf" / "ur10e.urdf")
DT = 1e-3


from numba import njit  # noqa: E402


@njit(nogil=True)  # not cached: numba's cache would not see a change of the llrr kernels it inlines
def _terms_loop(dyn, q, dq, M, p, beta):
    for k in range(q.shape[0]):
        momentum_terms_vc_into(dyn, q[k], dq[k], dq[k], M, p, beta)


@njit(nogil=True)
def _three_passes_loop(dyn, q, dq, M, p, beta, G):
    """The rigid-body part of momentum_terms_vc_into as it was before the fused pass: CRBA, momentum, gravity."""
    parent, geo, theta, g, jp, ws = dyn
    for k in range(q.shape[0]):
        CK.crba_into(parent, geo, theta, q[k], ws, M)
        CK.momentum_into(parent, geo, theta, g, q[k], dq[k], ws, p, beta)
        CK.gravity_into(parent, geo, theta, g, q[k], ws, G)


@njit(nogil=True)
def _fused_loop(dyn, q, dq, M, p, beta, G):
    parent, geo, theta, g, jp, ws = dyn
    for k in range(q.shape[0]):
        CK.momentum_terms_into(parent, geo, theta, g, q[k], dq[k], ws, M, p, beta, G)


def robot_and_urdf(ur10e: Path):
    """The UR10e (with friction, armature and Coulomb terms so that every branch runs) and its URDF text, else
    exo4's."""
    if ur10e.is_file():
        r = robot_from_urdf(ur10e)
        m = ChainModel.from_robot(r, viscous=[3.0, 3.0, 2.0, 1.0, 1.0, 1.0], armature=0.1, coulomb=1.0)
        return "UR10e (6 joints)", m, ur10e.read_text(), r.gravity
    print(f"(no UR10e URDF at {ur10e}: the six-joint rows are left out; exo4, four joints, instead)")
    r = load_robot("exo4")
    return "exo4 (4 joints)", ChainModel.from_robot(r, 1.68, 66.0, armature=0.05, coulomb=1.0), r.to_urdf(), r.gravity


def log(n, samples, seed=0) -> Recording:
    """A smooth motion with measurement noise (the estimators' arithmetic does not depend on the values)."""
    rng = np.random.default_rng(seed)
    t = np.arange(samples) * DT
    w = rng.uniform(0.5, 2.0, n)
    q = np.sin(w * t[:, None]) + 1e-3 * rng.standard_normal((samples, n))
    dq = w * np.cos(w * t[:, None]) + 3e-3 * rng.standard_normal((samples, n))
    tau = rng.uniform(-20, 20, (samples, n))
    return Recording(time=t, q=q, dq=dq, tau_a=tau)


def _round_robin(fns: dict, rounds: int) -> dict:
    """Best seconds of each function, timed in turn for ``rounds`` rounds: on a shared machine whose load changes
    within seconds, every row then has the same chances of a quiet moment (sequential blocks would compare two
    different machines)."""
    for f in fns.values():
        f()  # compile / warm up
    best = {k: float("inf") for k in fns}
    for _ in range(rounds):
        for k, f in fns.items():
            t0 = time.perf_counter()
            f()
            best[k] = min(best[k], time.perf_counter() - t0)
    return best


def _steps(est, states):
    for s in states:
        est.step(*s)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, default=20_000, help="samples of the batch log")
    ap.add_argument("--calls", type=int, default=2_000, help="step() calls a round, timed from Python")
    ap.add_argument("--rounds", type=int, default=25, help="rounds of the round-robin timing (best kept)")
    ap.add_argument("--ur10e", type=Path, default=UR10E, help="the UR10e URDF (default: ../shared/datasets/ur10e)")
    args = ap.parse_args(argv)
    import pinocchio as pin

    name, model, urdf, gravity = robot_and_urdf(args.ur10e)
    n, N = model.n, args.samples
    rec = log(n, N)
    dyn = model.dyn()
    M, p, beta, G = np.empty((n, n)), np.empty(n), np.empty(n), np.empty(n)
    ests = {m: make_estimator(m, model, DT) for m in ("GMO", "KF", "STO", "ID", "NDO")}
    k = min(args.calls, N)
    states = [(rec.q[i], rec.dq[i], rec.tau_a[i]) for i in range(k)]
    pm = pin.buildModelFromXML(urdf)
    pm.gravity = pin.Motion(np.r_[np.asarray(gravity, dtype=float), 0, 0, 0])
    data = pm.createData()

    def pin_nle():
        for q, dq, _ in states:
            pin.crba(pm, data, q)
            pin.nonLinearEffects(pm, data, q, dq)

    def pin_cor():
        for q, dq, _ in states:
            pin.crba(pm, data, q)
            pin.computeCoriolisMatrix(pm, data, q, dq)
            pin.computeGeneralizedGravity(pm, data, q)

    batch = {
        "GMO run(), batch": (lambda: ests["GMO"].run(rec), "input stage + update + validity + result"),
        "KF run(), batch": (lambda: ests["KF"].run(rec), "input stage + update + validity + result"),
        "STO run(), batch": (lambda: ests["STO"].run(rec), "input stage + super-twisting update"),
        "ID run(), batch": (lambda: ests["ID"].run(rec), "CRBA + RNEA + M ddq"),
        "NDO run(), batch": (lambda: ests["NDO"].run(rec), "CRBA + RNEA + n x n Cholesky"),
        "input stage (inputs())": (lambda: ests["GMO"].inputs(rec), "angle filter + M, p, beta (shared by run_all)"),
        "momentum_terms_vc_into": (lambda: _terms_loop(dyn, rec.q, rec.dq, M, p, beta),
                                   "M, p = M dq, beta: the whole model's terms"),
        "  rigid body, fused pass": (lambda: _fused_loop(dyn, rec.q, rec.dq, M, p, beta, G),
                                     "chain_kernels.momentum_terms_into (now)"),
        "  rigid body, three passes": (lambda: _three_passes_loop(dyn, rec.q, rec.dq, M, p, beta, G),
                                       "crba_into + momentum_into + gravity_into (before)"),
    }
    calls = {f"{m} step()": (lambda e=e: _steps(e, states)) for m, e in ests.items()}
    calls["Pinocchio crba + nonLinearEffects"] = pin_nle
    calls["Pinocchio crba + computeCoriolisMatrix + computeGeneralizedGravity"] = pin_cor
    best = _round_robin({**{k_: f for k_, (f, _) in batch.items()}, **calls}, args.rounds)

    print(f"{name}, batch over {N} samples at 1 kHz; one call from Python over {k} states; best of {args.rounds} "
          "rounds, every row timed in turn")
    print(f"{'':28}{'ns/sample':>11}{'M samples/s':>13}  what")
    for what, (_, note) in batch.items():
        t = best[what] / N
        print(f"{what:28}{t * 1e9:11.0f}{1e-6 / t:13.2f}  {note}")
    print("one call from Python [µs]:")
    for what in calls:
        print(f"  {what:66}{best[what] / k * 1e6:6.2f}")
    rate = min(N / best["GMO run(), batch"], N / best["KF run(), batch"]) * 1e-6
    step = max(best["GMO step()"], best["KF step()"]) / k * 1e6
    print(f"targets: GMO and KF batch >= 0.5 M samples/s {'met' if rate >= 0.5 else 'MISSED'} ({rate:.2f}); "
          f"step() <= 10 µs {'met' if step <= 10.0 else 'MISSED'} ({step:.2f})")


if __name__ == "__main__":
    main()
