"""Throughput measurements (``llrr benchmark``, ``benchmarks/run.py``).

All figures are measured after compilation (a warm-up call first), best of
``repeat`` runs, one thread.
"""

from __future__ import annotations

import platform
import time


from ._version import __version__
from .estimators.registry import get as method_spec, make_estimator, names as method_names
from .simulation import load_scenario, simulate

__all__ = ["run_benchmark", "run_robot_benchmark"]


def _best(fn, repeat):
    fn()
    ts = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return min(ts)


def run_benchmark(repeat: int = 5, step_samples: int = 20000) -> dict:
    # closed loop: a 50 s squat-like session, noise-free (a single pass of the loop)
    sc = load_scenario("squat").with_overrides(snr_db=None, duration=50.0)
    n_cl = sc.build().n_samples
    t_cl = _best(lambda: simulate(sc, check_rom=False), repeat)
    noisy = load_scenario("squat").with_overrides(duration=50.0)
    t_noisy = _best(lambda: simulate(noisy, check_rom=False), max(1, repeat // 2))

    cal_rec = simulate(load_scenario("calibration"))
    rec = simulate(load_scenario("squat"))
    b = load_scenario("squat").build()
    model = b.nominal_model
    est = {}
    for m in method_names():
        two_phase = method_spec(m).model == "two-phase"
        e = make_estimator(m, model)
        if two_phase:
            # batch path including the calibration phase
            t = _best(lambda: e.run(rec, calibration=cal_rec), repeat)
            n = rec.n_samples + cal_rec.n_samples
        else:
            t = _best(lambda: e.run(rec), repeat)
            n = rec.n_samples
        # streaming step() from Python, in the estimation phase
        s = make_estimator(m, model, calibration_duration=1e-3) if two_phase else make_estimator(m, model)
        q, dq, tau = rec.q, rec.dq, rec.tau_a
        s.step(q[0], dq[0], tau[0])
        s.step(q[1], dq[1], tau[1])
        k = min(step_samples, rec.n_samples)
        t0 = time.perf_counter()
        for i in range(k):
            s.step(q[i], dq[i], tau[i])
        step_us = (time.perf_counter() - t0) / k * 1e6
        est[m] = {"batch_samples_per_s": n / t, "step_us": step_us}
    # the online (validated, allocation-free) estimator of llrr.online
    from .online import OnlineEstimator

    online = {}
    for m in method_names():
        o = OnlineEstimator.from_model(model, method=m)
        t = rec.time
        o.step(q[0], dq[0], tau[0], t[0])
        k = min(step_samples, rec.n_samples)
        t0 = time.perf_counter()
        for i in range(k):
            o.step(q[i], dq[i], tau[i], t[i])
        online[m] = {"step_us": (time.perf_counter() - t0) / k * 1e6}
    return {
        "llrr_version": __version__,
        "python": platform.python_version(),
        "machine": platform.machine(),
        "closed_loop_samples_per_s": n_cl / t_cl,
        "closed_loop_50s_session_ms": 1e3 * t_cl,
        "simulate_40dB_50s_session_ms": 1e3 * t_noisy,
        "estimators": est,
        "online_estimator": online,
    }


def _pinocchio_per_sample_us(robot, q, dq, k: int) -> dict | None:
    """Pinocchio's own cost of the terms the observers need per sample (M; h = C dq + G), from Python."""
    try:
        import pinocchio as pin
    except ImportError:
        return None
    model = pin.buildModelFromXML(robot.to_urdf())
    data = model.createData()
    k = min(k, q.shape[0])
    pin.crba(model, data, q[0])
    t0 = time.perf_counter()
    for i in range(k):
        pin.crba(model, data, q[i])
        pin.nonLinearEffects(model, data, q[i], dq[i])
    return {"crba_plus_nonlinear_effects_us": (time.perf_counter() - t0) / k * 1e6}


def run_robot_benchmark(robot, repeat: int = 3, step_samples: int = 20000, calibration_s: float = 60.0) -> dict:
    """``llrr benchmark --robot``: any robot's n-joint path (``llrr.chain_model``): the compiled closed loop, the
    n-joint observers (batch ``run()`` and one ``step()`` from Python), a batch calibration of ``calibration_s``
    at the robot's sample period, and Pinocchio's own per-sample cost of M and h beside them."""
    from .chain_model import ChainModel
    from .estimators.chain_calibration import ChainCalibrator
    from .simulation.chain_plant import simulate_chain

    name = robot.source or robot.name
    sess = {"robot": name, "duration_s": 10.0, "seed": 1, "snr_db": None}
    n_cl = int(round(10.0 / robot.sample_period))
    t_cl = _best(lambda: simulate_chain(sess, robot=robot), repeat)
    rec = simulate_chain({**sess, "snr_db": 40.0}, robot=robot)
    model = ChainModel.from_robot(robot)
    est = {}
    for m in method_names():
        spec = method_spec(m)
        if spec.any_robot is None:
            continue
        e = make_estimator(m, model, robot.sample_period)
        t = _best(lambda: e.run(rec), repeat)
        s = make_estimator(m, model, robot.sample_period)
        q, dq, tau = rec.q, rec.dq, rec.tau_a
        s.step(q[0], dq[0], tau[0])
        k = min(step_samples, rec.n_samples)
        t0 = time.perf_counter()
        for i in range(k):
            s.step(q[i], dq[i], tau[i])
        est[m] = {"batch_samples_per_s": rec.n_samples / t, "step_us": (time.perf_counter() - t0) / k * 1e6}
    cal_rec = simulate_chain({"robot": name, "duration_s": float(calibration_s), "seed": 2, "interaction_nm": 0.0,
                              "snr_db": 60.0}, robot=robot)
    cal = ChainCalibrator(model, robot.sample_period)
    t_cal = _best(lambda: cal.run(cal_rec), 1)
    return {
        "llrr_version": __version__,
        "python": platform.python_version(),
        "machine": platform.machine(),
        "robot": robot.name,
        "joints": robot.n,
        "closed_loop_samples_per_s": n_cl / t_cl,
        "estimators": est,
        f"batch_calibration_{calibration_s:g}s_s": t_cal,
        "pinocchio": _pinocchio_per_sample_us(robot, rec.q, rec.dq, step_samples),
    }

