"""Speed of the estimators on any robot (llrr.estimators.chain_observers) on the six-joint UR10e (docs/benchmarks.md,
"Estimators on any robot").

* batch: ``run(recording)`` of GMO and KF (input stage and update, validity mask and result included) over a
  synthetic log of N samples, samples/s (issue 19's target: >= 0.5 M samples/s);
* the input stage alone (``inputs``: angle filter, M, p, beta per sample, what GMO, KF and STO share) and llrr's
  model terms (``chain_model.momentum_terms_vc_into``: M, p = M dq, beta = G - C^T dq + F) in a compiled loop, and
  their rigid-body part as one fused pass (``chain_kernels.momentum_terms_into``, now) against the three
  separate passes (CRBA, momentum, gravity) it replaced;
* one ``step()`` from Python, µs (target <= 10 µs);
* Pinocchio's own per-sample cost of the same terms from its Python bindings: ``crba`` + ``nonLinearEffects``
  (M and C dq + G) and ``crba`` + ``computeCoriolisMatrix`` + ``computeGeneralizedGravity`` (M, C, G).

Without the UR10e URDF (../shared/datasets/ur10e) it says so and falls back to the four-joint exo4.

Run:  python benchmarks/chain_estimators.py [--samples 50000] [--calls 20000] [--repeat 5] [--ur10e PATH]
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


def _best(fn, repeat):
    fn()
    ts = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return min(ts)


def _best_pair(f1, f2, repeat):
    """Best seconds of two functions timed alternately (a shared machine's load changes within seconds: sequential
    blocks would compare two different machines)."""
    f1(), f2()
    t1, t2 = [], []
    for _ in range(repeat):
        for f, ts in ((f1, t1), (f2, t2)):
            t0 = time.perf_counter()
            f()
            ts.append(time.perf_counter() - t0)
    return min(t1), min(t2)


def _per_call(fn, states, repeat=3):
    best = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        for s in states:
            fn(*s)
        best = min(best, (time.perf_counter() - t0) / len(states))
    return best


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


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, default=50_000, help="samples of the batch log")
    ap.add_argument("--calls", type=int, default=20_000, help="step() calls timed from Python")
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--ur10e", type=Path, default=UR10E, help="the UR10e URDF (default: ../shared/datasets/ur10e)")
    args = ap.parse_args(argv)
    import pinocchio as pin

    name, model, urdf, gravity = robot_and_urdf(args.ur10e)
    n, N = model.n, args.samples
    rec = log(n, N)
    rows = []
    for method in ("GMO", "KF"):
        est = make_estimator(method, model, DT)
        t = _best(lambda: est.run(rec), args.repeat) / N
        rows.append((f"{method} run(), batch", t * 1e9, 1e-6 / t, "input stage + update + result"))
    est = make_estimator("GMO", model, DT)
    t = _best(lambda: est.inputs(rec), args.repeat) / N
    rows.append(("input stage (inputs())", t * 1e9, 1e-6 / t, "angle filter + M, p, beta"))
    dyn = model.dyn()
    M, p, beta = np.empty((n, n)), np.empty(n), np.empty(n)
    t = _best(lambda: _terms_loop(dyn, rec.q, rec.dq, M, p, beta), args.repeat) / N
    rows.append(("momentum_terms_vc_into", t * 1e9, 1e-6 / t, "M, p = M dq, beta: the whole model's terms"))
    G = np.empty(n)
    t_fused, t_three = _best_pair(lambda: _fused_loop(dyn, rec.q, rec.dq, M, p, beta, G),
                                  lambda: _three_passes_loop(dyn, rec.q, rec.dq, M, p, beta, G), 2 * args.repeat)
    rows.append(("  rigid body, fused pass", t_fused / N * 1e9, 1e-6 * N / t_fused,
                 "chain_kernels.momentum_terms_into (now)"))
    rows.append(("  rigid body, three passes", t_three / N * 1e9, 1e-6 * N / t_three,
                 "crba_into + momentum_into + gravity_into (before); timed alternately with the row above"))
    k = min(args.calls, N)
    states = [(rec.q[i], rec.dq[i], rec.tau_a[i]) for i in range(k)]
    steps = {}
    for method in ("GMO", "KF", "STO", "ID"):
        e = make_estimator(method, model, DT)
        steps[method] = _per_call(e.step, states) * 1e6
    pm = pin.buildModelFromXML(urdf)
    pm.gravity = pin.Motion(np.r_[np.asarray(gravity, dtype=float), 0, 0, 0])
    data = pm.createData()
    pin_nle = _per_call(lambda q, dq, _: (pin.crba(pm, data, q), pin.nonLinearEffects(pm, data, q, dq)), states)
    pin_cor = _per_call(lambda q, dq, _: (pin.crba(pm, data, q), pin.computeCoriolisMatrix(pm, data, q, dq),
                                          pin.computeGeneralizedGravity(pm, data, q)), states)

    print(f"{name}, {N} samples at 1 kHz, best of {args.repeat}")
    print(f"{'':28}{'ns/sample':>11}{'M samples/s':>13}  what")
    for what, ns, ms, note in rows:
        print(f"{what:28}{ns:11.0f}{ms:13.2f}  {note}")
    print("one step() from Python [µs]: " + ", ".join(f"{m} {v:.2f}" for m, v in steps.items()))
    print(f"Pinocchio (Python bindings, 1 call per state) [µs]: crba + nonLinearEffects {pin_nle * 1e6:.2f}; "
          f"crba + computeCoriolisMatrix + computeGeneralizedGravity {pin_cor * 1e6:.2f}")
    gmo_ok = rows[0][2] >= 0.5 and rows[1][2] >= 0.5
    step_ok = max(steps["GMO"], steps["KF"]) <= 10.0
    print(f"targets: batch >= 0.5 M samples/s {'met' if gmo_ok else 'MISSED'}; step() <= 10 µs "
          f"{'met' if step_ok else 'MISSED'}")


if __name__ == "__main__":
    main()
