"""No honest log refused by the plausibility check (llrr.estimators.plausibility; docs/recordings.md, "Physical
consistency with the model"): random simulated scenarios through ``check_recording`` with their nominal model.

Each scenario draws an exercise (squat, leg press, calibration), a seed, an SNR (40 dB, 30 dB, none), a BSIP
uncertainty in [-0.2, 0.2], a subject 1.44-1.85 m and 45-85 kg, a patient torque (none; constant up to 0.5x the
actuator limits; sinusoidal at a random frequency up to 0.2x; sinusoidal at the exercise's frequency up to 0.075x;
or a plant with Coulomb friction 15/7/2 N m and rotor inertia 0.5/0.3/0.1 kg m^2) and a duration of 8-25 s.
Scenarios in which the robot loses the trajectory (a patient torque it cannot hold) are skipped: they are not
exercises. Prints one line per scenario, and the number refused (0 expected).

Run:  python benchmarks/plausibility_sweep.py [SEED [N]]      (default 1 80, about a minute)
"""

import sys

import numpy as np

import llrr
from llrr.estimators.plausibility import check_recording
from llrr.simulation import Scenario, load_scenario, simulate

SAT = np.array([768.458, 371.377, 102.689])


def scenario(rng):
    ex = str(rng.choice(["squat", "leg_press", "calibration"]))
    snr = [40.0, None, 30.0][int(rng.integers(3))]
    d = load_scenario(ex).with_overrides(seed=int(rng.integers(10**6)), snr_db=snr,
                                         uncertainty=float(rng.uniform(-0.2, 0.2)),
                                         height=float(rng.uniform(1.44, 1.85)), mass=float(rng.uniform(45, 85)),
                                         duration=float(rng.uniform(8, 25))).model_dump()
    kind = str(rng.choice(["none", "constant", "sinusoid", "sinusoid at the exercise's frequency", "friction"]))
    inter = []
    for j, jn in enumerate(("hip", "knee", "ankle")):
        a = float(rng.uniform(-0.5, 0.5)) * SAT[j]
        if kind == "constant":
            inter.append({"joint": jn, "kind": "constant", "t_start": float(rng.uniform(0, 5)), "value": a})
        elif kind == "sinusoid":
            inter.append({"joint": jn, "kind": "sinusoid", "t_start": 0.0, "value": 0.4 * a,
                          "frequency_hz": float(rng.uniform(0.05, 2.0)), "phase_deg": float(rng.uniform(0, 360))})
        elif kind.startswith("sinusoid at"):
            f = 1.0 / d["trajectory"]["period_s"] if ex != "calibration" else 0.2
            inter.append({"joint": jn, "kind": "sinusoid", "t_start": 0.0, "value": 0.15 * a, "frequency_hz": f,
                          "phase_deg": float(rng.uniform(0, 360))})
    if kind == "friction":
        d["plant"].update(coulomb_nm=[15.0, 7.0, 2.0], armature=[0.5, 0.3, 0.1])
    elif ex != "calibration" or kind == "constant":
        d["interaction"] = inter
    return Scenario.from_dict(d), f"{ex}, {kind}, SNR {snr}, uncertainty {d['uncertainty']:+.2f}, " \
                                  f"{d['subject']['height_m']:.2f} m"


def main(seed=1, n=80):
    rng = np.random.default_rng(seed)
    refused = skipped = 0
    for i in range(n):
        sc, what = scenario(rng)
        rec = simulate(sc)
        if rec.metadata.get("tracking_lost"):
            skipped += 1
            print(f"{i:3d} skipped (the robot lost the trajectory): {what}")
            continue
        nominal = llrr.RobotModel.from_parameters(llrr.Parameters.from_dict(rec.metadata["nominal_parameters"]))
        v = check_recording(rec, nominal, raise_error=False)
        refused += v.code != 0
        print(f"{i:3d} {'REFUSED' if v.code else 'ok'}: {what}" + (f": {v.message}" if v.code else ""))
    print(f"{n - skipped} scenarios checked, {refused} refused, {skipped} skipped")
    return refused


if __name__ == "__main__":
    args = [int(a) for a in sys.argv[1:3]]
    sys.exit(1 if main(*args) else 0)
