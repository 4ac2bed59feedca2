"""Issue 18, case 1: ``llrr live``'s estimate when the samples do not arrive at the calibration's period.

A 36 s squat at 40 dB, the batch calibration of the same simulated patient (1 kHz), the KF: the session
(:class:`llrr.live.session.Session`, what ``llrr live --udp`` runs for each datagram) is fed

* every sample at 1 kHz (the clean baseline);
* a 500 Hz robot (its controller, sensors and torques at 2 ms: ``sample_period_s = 0.002``);
* a robot 0.9 % slower or faster than the calibration (1.009 ms, 0.991 ms: inside the 1 % rate rule, so shown;
  the estimator steps with the stream's own period);
* the 1 kHz robot with 10 % and 25 % of its packets lost at random (their torques are unknown);
* every other sample of the 1 kHz robot (half of its packets lost), with its sequence numbers (as ``llrr live
  --udp`` has them) and without (a replay: a sender whose every other sample is lost then looks like a 500 Hz one).

Reports the MAE of the valid estimates against the true interaction torque (hip, knee, ankle) and the valid
share, as the issue measured them; the MAE of every estimate past the warm-up, valid or not shown as too
uncertain ("all"), and the lag of the estimate after the 9.8 N m step at 5 s (requirement 2's measure) at the
hip and knee; and, as a reference for what the lost packets cost, the same estimator stepped over the 10 % case
with the lost samples' angles and velocities interpolated but their true actuator torques (which no receiver
has).

    python benchmarks/live_timing.py [--seconds 36] [--method KF] [--json]
    python benchmarks/live_timing.py --irregular      # irregular intervals instead (a 12 s squat at 10 kHz)
    python benchmarks/live_timing.py --robot exo4     # any robot: its 12 s session (llrr simulate --robot, seed 2)
                                                      # on its 30 s calibration (seed 1), through the same session
"""

import argparse
import json
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "src"))

import numpy as np  # noqa: E402


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seconds", type=float, default=36.0)
    ap.add_argument("--method", default="KF")
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--robot", default=None, help="a robot other than the paper's (a shipped name): its clean stream, "
                    "10 %% random loss, every other packet lost with and without sequence numbers, +-0.3 ms jitter")
    ap.add_argument("--irregular", action="store_true", help="a squat simulated at 10 kHz, sampled at 1 kHz: "
                    "regularly, with 5 %% of the intervals at 1.5 ms, and uniformly in 0.7-1.3 ms")
    a = ap.parse_args()
    if a.irregular:
        return irregular(a)
    if a.robot:
        return robot_cases(a)

    from llrr.evaluation.metrics import step_response
    from llrr.live.feed import build_feed
    from llrr.live.session import Session
    from llrr.simulation import load_scenario, simulate
    from llrr.workflows import calibrate_recording

    cal = Path(tempfile.mkdtemp(prefix="llrr-live-timing-")) / "cal.json"
    calibrate_recording(simulate(load_scenario("calibration"))).save(cal)
    squat = load_scenario("squat").model_copy(update={"duration_s": a.seconds})
    rec = simulate(squat)
    r500 = simulate(squat.model_copy(update={"sample_period_s": 0.002}))
    r_slow = simulate(squat.model_copy(update={"sample_period_s": 1.009e-3}))  # inside the 1 % rate rule
    r_fast = simulate(squat.model_copy(update={"sample_period_s": 0.991e-3}))
    n = rec.n_samples
    rng = np.random.default_rng(1)
    cases = {"1 kHz, every sample": (rec, np.arange(n), True), "500 Hz robot": (r500, np.arange(r500.n_samples), True),
             "sender 0.9 % slow (1.009 ms)": (r_slow, np.arange(r_slow.n_samples), True),
             "sender 0.9 % fast (0.991 ms)": (r_fast, np.arange(r_fast.n_samples), True),
             "1 kHz, 10 % random loss": (rec, np.flatnonzero(rng.random(n) >= 0.1), True),
             "1 kHz, 25 % random loss": (rec, np.flatnonzero(np.random.default_rng(3).random(n) >= 0.25), True),
             "1 kHz, every other sample": (rec, np.arange(0, n, 2), True),
             "every other, no sequence": (rec, np.arange(0, n, 2), False)}
    keep = np.zeros(n, bool)
    keep[cases["1 kHz, 10 % random loss"][1]] = True
    out = {}
    for name, (r, idx, sequenced) in cases.items():
        s = Session(build_feed(a.method, calibration=cal))
        est = np.full((len(idx), 3), np.nan)
        valid = np.zeros(len(idx), bool)
        shown = np.zeros(len(idx), bool)  # past the warm-up: valid, or not shown as too uncertain
        for i, k in enumerate(idx):
            s.sample(int(k), float(r.time[k]), r.q[k].tolist(), r.dq[k].tolist(), r.tau_a[k].tolist(),
                     sequenced=sequenced)
            est[i] = s.latest["estimate"]
            valid[i] = s.latest["valid"]
            shown[i] = valid[i] or s.latest["reason"].startswith("uncertain")
        truth = r.tau_int[idx]
        mae = np.abs(est[valid] - truth[valid]).mean(axis=0) if valid.any() else np.full(3, np.nan)
        mae_all = np.abs(est[shown] - truth[shown]).mean(axis=0)
        grid = np.column_stack([np.interp(r.time, r.time[idx], est[:, j]) for j in range(3)])  # on every sample
        lag = [step_response(r.time, grid[:, j], r.tau_int[:, j], 5.0).delay_s for j in range(2)]
        out[name] = {"mae_nm": [round(float(x), 3) for x in mae], "valid_share": round(float(valid.mean()), 4),
                     "mae_all_nm": [round(float(x), 3) for x in mae_all], "lag_s": lag,
                     "notices": list(getattr(s, "notices", {}).values())}
        if not a.json:
            print(f"{name:28s} valid: MAE hip/knee/ankle {mae[0]:.3f} / {mae[1]:.3f} / {mae[2]:.3f} N m, "
                  f"{100 * valid.mean():5.1f} % valid; all: {mae_all[0]:.3f} / {mae_all[1]:.3f} / {mae_all[2]:.3f}"
                  f" N m, lag hip/knee {lag[0]:.3f} / {lag[1]:.3f} s" + (
                      f"; notice: {out[name]['notices'][0][:40]}..." if out[name]["notices"] else ""), flush=True)
    # the reference: the lost samples' true torques (a receiver cannot have them), their q and dq interpolated
    from llrr.estimators import CalibrationResult
    from llrr.estimators.estimators import calibrated_model, noise_options, valid_samples
    from llrr.estimators.registry import get, make_estimator

    c = CalibrationResult.load(cal)
    model = calibrated_model(c)
    e = make_estimator(get(a.method).stream_name, model, 1e-3, strict=False,
                       **(noise_options(c) if get(a.method).model == "calibrated" else {}))
    idx = cases["1 kHz, 10 % random loss"][1]
    est = np.empty((n, 3))
    last = idx[0]
    for k in range(idx[0], n):
        if not keep[k]:
            continue
        for i in range(last + 1, k):
            f = (i - last) / (k - last)
            e.step(rec.q[last] + f * (rec.q[k] - rec.q[last]), rec.dq[last] + f * (rec.dq[k] - rec.dq[last]),
                   rec.tau_a[i])
        est[k] = e.step(rec.q[k], rec.dq[k], rec.tau_a[k])
        last = k
    ok = keep & valid_samples(rec, est, model.saturation)
    ok[:idx[0]] = False
    mae = np.abs(est[ok] - rec.tau_int[ok]).mean(axis=0)
    ref = "10 %, lost torques known"
    out[ref] = {"mae_nm": [round(float(x), 3) for x in mae]}
    if not a.json:
        print(f"{ref:28s} MAE hip/knee/ankle {mae[0]:.3f} / {mae[1]:.3f} / {mae[2]:.3f} N m")
    if a.json:
        print(json.dumps({"method": a.method, "seconds": a.seconds, "cases": out}, indent=1))


def irregular(a):
    """The same run sampled at 1 kHz regularly and irregularly: what irregular intervals cost the valid estimates
    (the 10 kHz controller's torques between the samples are unknown to all three, hence the higher baseline)."""
    from llrr.online import OnlineEstimator
    from llrr.simulation import load_scenario, simulate
    from llrr.workflows import calibrate_recording

    cal = calibrate_recording(simulate(load_scenario("calibration")))
    r = simulate(load_scenario("squat").model_copy(update={"duration_s": 12.0, "sample_period_s": 1e-4}))
    rng = np.random.default_rng(0)
    draws = {"regular": lambda: 10, "5 % at 1.5 ms": lambda: 15 if rng.random() < 0.05 else 10,
             "uniform 0.7-1.3 ms": lambda: int(rng.integers(7, 14))}
    out = {}
    for name, draw in draws.items():
        idx = [0]
        while idx[-1] < r.n_samples - 20:
            idx.append(idx[-1] + draw())
        o = OnlineEstimator.from_calibration(cal, method=a.method)
        err, nv, why = [], 0, {}
        for k in idx:
            e, v = o.step(r.q[k], r.dq[k], r.tau_a[k], r.time[k])
            nv += v
            if r.time[k] > 5.5:  # past the 9.8 N m step at 5 s
                if v:
                    err.append(np.abs(e - r.tau_int[k]))
                else:
                    reason = o.reason.split(" (")[0].split(":")[0] if o.reason.startswith("uncertain") else \
                        o.reason.split(" ")[0] + " " + o.reason.split(" ")[1]
                    why[reason] = why.get(reason, 0) + 1
        mae = np.mean(err, axis=0) if err else np.full(3, np.nan)
        out[name] = {"mae_nm": [round(float(x), 3) for x in mae], "valid_share": round(nv / len(idx), 4),
                     "invalid_after_5_5_s": why}
        if not a.json:
            print(f"{name:20s} MAE (t > 5.5 s) hip/knee/ankle {mae[0]:.3f} / {mae[1]:.3f} / {mae[2]:.3f} N m, "
                  f"{100 * nv / len(idx):.1f} % valid; not valid after 5.5 s: {why}", flush=True)
    if a.json:
        print(json.dumps({"method": a.method, "irregular": out}, indent=1))


def robot_cases(a):
    """Issue 18's third review (#12, #13) on a robot of n joints: ``llrr live``'s session (build_chain_feed, the
    sequence numbers of a UDP sender unless said otherwise) fed the robot's simulated session."""
    import pandas as pd
    from typer.testing import CliRunner

    from llrr.cli import app
    from llrr.io import load_recording
    from llrr.live.feed import build_chain_feed
    from llrr.live.session import Session
    from llrr.robot import load_robot

    d = Path(tempfile.mkdtemp(prefix="llrr-live-timing-robot-"))
    run = CliRunner()
    for args in (["simulate", "--robot", a.robot, "--exercise", "calibration", "--duration", "30", "--seed", "1",
                  "--out", str(d / "cal_log.csv")],
                 ["calibrate", str(d / "cal_log.csv"), "--robot", a.robot, "--out", str(d / "cal.json")],
                 ["simulate", "--robot", a.robot, "--duration", "12", "--seed", "2", "--out", str(d / "S.csv")]):
        r = run.invoke(app, args)
        assert r.exit_code == 0, r.output
    rb = load_robot(a.robot)
    rec = load_recording(d / "S.csv", rb)
    nj = rb.n
    truth = pd.read_csv(d / "S.csv")[[f"tau_int{j}" for j in range(1, nj + 1)]].to_numpy()
    n = rec.time.size
    cases = {"clean": (np.arange(n), rec.time, True),
             "10 % random loss": (np.flatnonzero(np.random.default_rng(1).random(n) >= 0.1), rec.time, True),
             "every other (sequence)": (np.arange(0, n, 2), rec.time, True),
             "every other (no sequence)": (np.arange(0, n, 2), rec.time, False),
             "jitter +-0.3 ms": (np.arange(n), rec.time + np.random.default_rng(2).uniform(-3e-4, 3e-4, n), True)}
    out = {}
    for name, (idx, t, sequenced) in cases.items():
        s = Session(build_chain_feed(a.method, rb, calibration=d / "cal.json"))
        est = np.full((len(idx), nj), np.nan)
        valid = np.zeros(len(idx), bool)
        for i, k in enumerate(idx):
            s.sample(int(k), float(t[k]), rec.q[k].tolist(), rec.dq[k].tolist(), rec.tau_a[k].tolist(),
                     sequenced=sequenced)
            est[i], valid[i] = s.latest["estimate"], s.latest["valid"]
        late = rec.time[idx] > rec.time[0] + 1.0
        mae = np.abs(est[valid] - truth[idx][valid]).mean(axis=0) if valid.any() else np.full(nj, np.nan)
        mae_all = np.abs(est[late] - truth[idx][late]).mean(axis=0)
        out[name] = {"mae_nm": [round(float(x), 3) for x in mae], "valid_share": round(float(valid.mean()), 4),
                     "mae_all_nm": [round(float(x), 3) for x in mae_all], "reason": s.latest["reason"]}
        if not a.json:
            print(f"{name:26s} valid: MAE {' / '.join(f'{x:.3f}' for x in mae)} N m, {100 * valid.mean():5.1f} % "
                  f"valid; all: {' / '.join(f'{x:.3f}' for x in mae_all)} N m; last reason: "
                  f"{s.latest['reason'][:60] or 'ok'}", flush=True)
    if a.json:
        print(json.dumps({"robot": a.robot, "method": a.method, "cases": out}, indent=1))


if __name__ == "__main__":
    main()
