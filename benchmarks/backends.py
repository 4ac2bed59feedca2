"""Per-sample cost of the dynamics backends beside Pinocchio's own (docs/benchmarks.md, "Dynamics backends").

For the paper's 3-joint chain, the 4-joint exoskeleton leg (exo4, with its reference subject) and the 6-joint
UR10e (its URDF from the shared data set), the compiled chain backend's M (CRBA), h (RNEA at ddq = 0), C^T dq
(with p = M dq, one momentum pass), the base regressor and the standard regressor:

* batch: a compiled loop over N random states into preallocated outputs (ns per sample and samples/s);
* one call from Python: the backend's public method on one state (validation and output included);
* Pinocchio: the same quantity by its Python bindings, one call per state (``crba``, ``nonLinearEffects``,
  ``computeCoriolisMatrix`` then ``C.T @ dq``, ``computeJointTorqueRegressor``).

The 3-joint chain also shows the closed form's (planar3) batch cost.

Run:  python benchmarks/backends.py [--samples 100000] [--calls 20000] [--ur10e PATH/ur10e.urdf]
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from llrr import Parameters, dynamics
from llrr.backends import ChainBackend
from llrr.backends import chain_kernels as K
from llrr.benchmark import _best
from llrr.robot import load_robot, paper_urdf, robot_from_urdf

_ROOT = Path(__file__).resolve().parents[1]
#: the UR10e URDF: ../shared/datasets/ur10e beside the repository, or beside the folder of worktrees
UR10E = next((c for c in (p / "shared" / "datasets" / "ur10e" / "urdf" / "ur10e.urdf" for p in (_ROOT.parent, _ROOT.parents[1]))
              if c.is_file()), _ROOT.parent / "shared" / "datasets" / "ur10e" / "urdf" / "ur10e.urdf")


def _per_call(fn, args, repeat=3):
    """Best mean seconds per call of ``fn(*a)`` over the states in ``args``."""
    best = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        for a in args:
            fn(*a)
        best = min(best, (time.perf_counter() - t0) / len(args))
    return best


def robots(ur10e: Path):
    import pinocchio as pin

    p = Parameters.table2()
    out = [("paper chain (3)", ChainBackend.from_parameters(p), paper_urdf(p), (0.0, 0.0, -p.gravity))]
    exo = load_robot("exo4")
    out.append(("exo4 (4)", ChainBackend.from_robot(exo), exo.to_urdf(), tuple(exo.gravity)))
    if ur10e.is_file():
        r = robot_from_urdf(ur10e)
        out.append(("UR10e (6)", ChainBackend.from_robot(r), ur10e.read_text(), tuple(r.gravity)))
    else:
        print(f"(no UR10e URDF at {ur10e}: its rows are left out)")
    models = []
    for name, b, urdf, g in out:
        model = pin.buildModelFromXML(urdf)
        model.gravity = pin.Motion(np.r_[g, 0, 0, 0])
        models.append((name, b, model))
    return models


def bench(name, b, model, samples, calls, repeat):
    import pinocchio as pin

    n = b.n
    rng = np.random.default_rng(0)
    q, dq, ddq = (rng.uniform(-np.pi, np.pi, (samples, n)), rng.uniform(-3, 3, (samples, n)),
                  rng.uniform(-10, 10, (samples, n)))
    parent, geo, theta, g = b.kernel_arrays()
    ws, blk = b.workspace()
    nb = b.n_base
    M = np.empty((samples, n, n))
    h = np.empty((samples, n))
    p = np.empty((samples, n))
    Yb = np.empty((samples, n, nb))
    Ys = np.empty((samples, n, 10 * n))
    scratch = np.empty((n, 10 * n))
    batch = {
        "M (CRBA)": lambda: K.crba_batch(parent, geo, theta, q, ws, M),
        "h = C dq + G (RNEA)": lambda: K.bias_batch(parent, geo, theta, g, q, dq, ws, h),
        "C^T dq and p = M dq": lambda: K.momentum_batch(parent, geo, theta, g, q, dq, ws, p, h),
        f"Y, base ({nb} columns)": lambda: K.base_regressor_batch(parent, geo, g, b.basis.index, q, dq, ddq, ws, blk,
                                                                  scratch, Yb),
        f"Y, standard ({10 * n} columns)": lambda: K.regressor_batch(parent, geo, g, q, dq, ddq, ws, blk, Ys),
    }
    k = min(calls, samples)
    states = [(q[i], dq[i], ddq[i]) for i in range(k)]
    data = model.createData()
    ours = {
        "M (CRBA)": (lambda a, b_, c: b.mass_matrix(a)),
        "h = C dq + G (RNEA)": (lambda a, b_, c: b.bias(a, b_)),
        "C^T dq and p = M dq": (lambda a, b_, c: b.momentum(a, b_)),
        f"Y, base ({nb} columns)": (lambda a, b_, c: b.regressor(a, b_, c)),
        f"Y, standard ({10 * n} columns)": (lambda a, b_, c: b.standard_regressor(a, b_, c)),
    }
    theirs = {
        "M (CRBA)": (lambda a, b_, c: pin.crba(model, data, a)),
        "h = C dq + G (RNEA)": (lambda a, b_, c: pin.nonLinearEffects(model, data, a, b_)),
        "C^T dq and p = M dq": (lambda a, b_, c: pin.computeCoriolisMatrix(model, data, a, b_).T @ b_),
        f"Y, base ({nb} columns)": None,
        f"Y, standard ({10 * n} columns)": (lambda a, b_, c: pin.computeJointTorqueRegressor(model, data, a, b_, c)),
    }
    rows = []
    for what, fn in batch.items():
        t = _best(fn, repeat) / samples
        mine = _per_call(ours[what], states)
        pin_fn = theirs[what]
        pin_t = _per_call(pin_fn, states) if pin_fn is not None else float("nan")
        rows.append((name, what, t * 1e9, 1e-6 / t, mine * 1e6, pin_t * 1e6))
    if n == 3:  # the closed form on the same chain
        chi = dynamics.base_parameters(Parameters.table2())
        rows.append((name, "M, planar3 closed form", _best(lambda: dynamics._mass_batch(chi, q, M), repeat) / samples
                     * 1e9, 1e-6 / (_best(lambda: dynamics._mass_batch(chi, q, M), repeat) / samples),
                     _per_call(lambda a, b_, c: dynamics.inertia_matrix(chi, a), states) * 1e6, float("nan")))
        W = np.empty((samples, 3, 9))
        t = _best(lambda: dynamics._regressor_batch(q, dq, ddq, W), repeat) / samples
        rows.append((name, "Y, planar3 closed form (9)", t * 1e9, 1e-6 / t,
                     _per_call(lambda a, b_, c: dynamics.regressor(a, b_, c), states) * 1e6, float("nan")))
    return rows


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, default=100_000, help="states of each batch loop")
    ap.add_argument("--calls", type=int, default=20_000, help="states of the one-call-from-Python timings")
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--ur10e", type=Path, default=UR10E, help="the UR10e URDF (default: ../shared/datasets/ur10e)")
    args = ap.parse_args(argv)
    rows = []
    for name, b, model in robots(args.ur10e):
        b.regressor(np.zeros(b.n), np.zeros(b.n), np.zeros(b.n))  # compile (or load) every kernel first
        rows += bench(name, b, model, args.samples, args.calls, args.repeat)
    head = ("chain", "quantity", "batch ns/sample", "batch M samples/s", "llrr 1 call µs", "Pinocchio 1 call µs")
    widths = (16, 26, 16, 18, 15, 20)
    print("  ".join(h.ljust(w) for h, w in zip(head, widths)))
    for r in rows:
        cells = (r[0], r[1], f"{r[2]:.0f}", f"{r[3]:.2f}", f"{r[4]:.2f}", "-" if np.isnan(r[5]) else f"{r[5]:.2f}")
        print("  ".join(c.ljust(w) for c, w in zip(cells, widths)))


if __name__ == "__main__":
    main()
