"""Validation on plants llrr's estimators do not assume: friction, stiction, rotor inertia, actuator lag,
and MuJoCo as an independent plant.

For each plant (compiled, MuJoCo) and condition: simulate the 30 s calibration (eq. 28, 40 dB) and a squat on
that plant, calibrate with the batch calibrator (chi, armature, viscous and Coulomb friction identified) and
with the paper's online calibrator, then report

* the largest calibration error of the nine base parameters [%] (chi1 against chi1 + the hip's rotor
  inertia, which has the same regressor column and is folded into it),
* the calibrated model's torque bias along the squat, RMS of Y_rb (theta_hat - theta) [N m] (hip, knee),
* INDO's MAE in the squat [N m] (hip, knee, ankle) with each calibration.

Run:  python benchmarks/validation_table.py [--out docs/validation.md] [--plants compiled,mujoco]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

from llrr.estimators import OnlineCalibrator, make_estimator
from llrr.estimators.batch_calibration import BatchCalibrator
from llrr.evaluation.metrics import compute_metrics, model_torque_bias
from llrr.model import RobotModel
from llrr.simulation import Scenario, load_scenario, simulate
from llrr.workflows import check_online_calibration

SAT = np.array([768.458, 371.377, 102.689])
CONDITIONS = {
    "frictionless (paper)": {},
    "Coulomb 2 % of saturation": {"coulomb_nm": tuple(np.round(0.02 * SAT, 1))},
    "Coulomb 5 % of saturation": {"coulomb_nm": tuple(np.round(0.05 * SAT, 1))},
    "armature 0.5/0.3/0.1 kg m^2": {"armature": (0.5, 0.3, 0.1)},
    "actuator lag 5 ms": {"actuator_lag_s": (0.005, 0.005, 0.005)},
    "Coulomb 2 % + armature": {"coulomb_nm": tuple(np.round(0.02 * SAT, 1)), "armature": (0.5, 0.3, 0.1)},
}


def scenario(name: str, engine: str, plant: dict) -> Scenario:
    return load_scenario(name).with_overrides(plant={"engine": engine, **plant})


OBSERVER = {}  # RobotModel fields of the observers' near-zero-velocity treatment (--raw-observer clears them)


def nominal_model(sc: Scenario) -> RobotModel:
    """What a user knows: nominal BSIPs (+20 %) and the robot's viscous friction; no Coulomb, no armature."""
    b = sc.build()
    return RobotModel.from_parameters(b.nominal_params).replace(viscous=b.true_params.viscous_friction, **OBSERVER)


def row(engine: str, label: str, plant: dict) -> dict:
    cal_sc, sq_sc = scenario("calibration", engine, plant), scenario("squat", engine, plant)
    cal_rec, sq = simulate(cal_sc), simulate(sq_sc)
    truth = sq_sc.build().true_model
    nominal = nominal_model(sq_sc)
    out = {"plant": engine, "condition": label}
    t0 = time.perf_counter()
    for name, make in (("batch", lambda: BatchCalibrator(nominal, cal_rec.sample_period).run(cal_rec)),
                       ("online", lambda: OnlineCalibrator(nominal, cal_rec.sample_period).run(cal_rec))):
        try:
            cal = make()
        except ValueError as exc:  # a refused calibration is a result too
            out[f"{name}_refused"] = str(exc).splitlines()[0][:90]
            continue
        if name == "online":  # what llrr calibrate --method online checks
            try:
                check_online_calibration(cal, nominal, cal_rec.q[::100])
            except ValueError as exc:
                msg = str(exc)
                out[f"{name}_refused"] = "refused: " + ("M(q) not positive definite" if "positive definite" in msg
                                                        else "not converged" if "not converged" in msg
                                                        else msg.split(":", 1)[1].strip()[:80])
                continue
        est = make_estimator("INDO", nominal).run(sq, calibration=cal)
        model_hat = make_estimator("INDO", nominal).calibrated_model(cal)
        bias = model_torque_bias(model_hat, truth, sq.q_true, sq.dq_true, sq.ddq_true)
        jm = compute_metrics(est.tau_int_hat, sq.tau_int, est.valid)
        # the hip's rotor inertia is not identifiable apart from chi1 (the same column): chi1 includes it
        chi_ref = truth.chi + np.eye(9)[0] * truth.armature[0]
        out[f"{name}_chi_err_pct"] = float(100 * np.abs(cal.chi_hat / chi_ref - 1).max())
        out[f"{name}_bias"] = bias[:2].tolist()
        out[f"{name}_mae"] = list(jm.MAE)
    out["seconds"] = time.perf_counter() - t0
    return out


def fmt(v):
    return "/".join(f"{x:.2f}" for x in v)


def markdown(rows) -> str:
    lines = ["| plant | condition | batch: max chi error % | batch: bias hip/knee [N m] | INDO MAE (batch cal.) "
             "| online: max chi error % | online: bias hip/knee | INDO MAE (online cal.) |",
             "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        cells = [r["plant"], r["condition"]]
        for m in ("batch", "online"):
            if f"{m}_refused" in r:
                cells += [f"{r[f'{m}_refused']}", "", ""]
            else:
                cells += [f"{r[f'{m}_chi_err_pct']:.2f}", fmt(r[f"{m}_bias"]), fmt(r[f"{m}_mae"])]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=None, help="write the Markdown table here")
    ap.add_argument("--plants", default="compiled,mujoco")
    ap.add_argument("--raw-observer", action="store_true",
                    help="Coulomb sign from the raw velocity, no stiction hold (coulomb_sign_filter_s = "
                         "stiction_velocity = 0), to see what they do")
    a = ap.parse_args(argv)
    if a.raw_observer:
        OBSERVER.update(coulomb_sign_filter_s=0.0, stiction_velocity=0.0)
    rows = []
    for engine in a.plants.split(","):
        for label, plant in CONDITIONS.items():
            r = row(engine, label, plant)
            rows.append(r)
            print(r, file=sys.stderr, flush=True)
    table = markdown(rows)
    print(table)
    if a.out:
        a.out.write_text(PREAMBLE + table + "\n" + _summary(rows) + POSTSCRIPT)


PREAMBLE = """# Validation on plants llrr does not assume

Made by `python benchmarks/validation_table.py --out docs/validation.md` (seed 0, 40 dB on q and dq, nominal
model +20 % BSIPs with the robot's viscous friction, no Coulomb friction and no rotor inertia assumed). Each
row: the 30 s calibration (eq. 28) and the 4-minute squat simulated on that plant; **batch** is llrr's default
calibration (`llrr calibrate`: chi, rotor inertia, viscous and Coulomb friction), **online** the paper's
Riani estimator (chi only, friction assumed known). Columns: the largest error of the nine base parameters
(chi1 against chi1 + the hip's rotor inertia, which it absorbs), the calibrated model's torque bias along
the squat (RMS of Y_rb (theta_hat - theta), rigid body and rotor inertia, hip/knee, N m) and INDO's MAE in
the squat (hip/knee/ankle, N m) with that calibration. "refused" is what `llrr calibrate --method online`
answers (exit 2): the paper's estimator ends with an indefinite inertia matrix on a robot with friction.

Plants: **compiled** is llrr's RK4 with Karnopp stick-slip friction (breakaway = Coulomb level here);
**mujoco** is the same chain written as MJCF (`frictionloss`, `armature`, `damping`) and integrated by
MuJoCo (docs/conventions.md, "Plants"). Coulomb 2 % / 5 % of the saturation torques is 15.4/7.4/2.1 and
38.4/18.6/5.1 N m.

"""

POSTSCRIPT = """
What the table says:

* Without friction the batch fit is ten times closer than the paper's online estimator (0.4 % against
  5 %), but INDO's error barely moves: INDO is limited by the sensor noise that its output passes through,
  not by the calibration (issue "Beyond the paper").
* With Coulomb friction the paper's calibration diverges to a physically impossible model, which llrr now
  refuses; the batch calibration identifies the friction (within a few % of its level) and keeps the
  torque bias of the calibrated model below 0.3 N m at 2 % of saturation on both plants.
* INDO with the identified friction stays within 1.3x of its frictionless error at hip and knee on both
  plants at 2 % of saturation (table above). Two things in the observer make that possible
  (docs/conventions.md, "Observers near zero velocity"): the Coulomb term takes the sign of the velocity
  low-passed over 30 ms, because under 40 dB noise in the control loop a slowly moving joint creeps by
  stick-slip (thousands of ~2 ms sticks in a squat) with its friction at the breakaway level in the
  direction of the mean motion, where the sign of the noisy measured velocity is random; and a joint that
  is really at rest holds its estimate within the +-F_c the data allow. Without them
  (`--raw-observer`) the error on the compiled plant is 1.7x/1.8x its frictionless value at hip/knee.
  At 5 % of saturation the error grows to 1.3-2.5x.
* Rotor inertia is identified (knee, ankle) or absorbed into chi1 (hip) and costs nothing; a 5 ms actuator
  lag, which the model does not have, biases the batch calibration by a few % and INDO's error by
  10-20 %; the paper's online calibration does not settle on it and is refused.
"""


def _summary(rows) -> str:
    by = {(r["plant"], r["condition"]): r for r in rows}
    lines = ["", "| plant | INDO MAE ratio, Coulomb 2 % + armature / frictionless (hip, knee) |", "|---|---|"]
    for engine in sorted({r["plant"] for r in rows}):
        a, b = by.get((engine, "Coulomb 2 % + armature")), by.get((engine, "frictionless (paper)"))
        if a and b and "batch_mae" in a and "batch_mae" in b:
            ratio = np.array(a["batch_mae"][:2]) / np.array(b["batch_mae"][:2])
            lines.append(f"| {engine} | {ratio[0]:.2f}, {ratio[1]:.2f} |")
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    main()
