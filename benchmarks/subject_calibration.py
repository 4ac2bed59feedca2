"""Which subjects eq. 28 calibrates within 1.5 % on all nine base parameters, and the designed trajectory for
the others (issue 22, docs/calibration.md "A trajectory for the subject").

For every subject of a grid over the population's range (population.toml: height 1.44-1.85 m, BMI 18.5-24.8)
at both signs of a 20 % BSIP error (nominal = true x (1 +- 0.2)): the default calibration scenario (eq. 28,
40 dB, 30 s) is simulated and calibrated (`llrr calibrate`'s batch calibration).  Where `llrr calibrate` warns
(2 standard errors of a chi above 1.5 %: what a user sees, not the error, which a user does not know), the
trajectory is designed for the subject's nominal model (`llrr design --height H --mass M`'s
``design_for_subject``, GA seed 0), simulated with the same truth and noise seed and calibrated.  The table
(largest |error| over chi1-9, and which chi; largest 2 SE) goes between the markers of docs/calibration.md.
Every calibration is repeated at SEEDS noise seeds (the design once, from seed 0's warning): the largest error
over them, and the fraction of the fitted chi whose |error| <= 2 SE (the standard errors' honesty).

Run:  python benchmarks/subject_calibration.py [--quick] [--workers N] [--write-docs]
      (--quick: 3 heights x 2 BMI; default 5 heights x 2 BMI)
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

TARGET = 0.015
SEEDS = 4  # noise seeds of each calibration (the table: seed 0; the honesty check and "all seeds": all)
GA = {"n_gen": 15, "pop_size": 24, "seed": 0}
DOC = Path(__file__).resolve().parents[1] / "docs" / "calibration.md"
BEGIN, END = "<!-- subject-calibration:begin -->", "<!-- subject-calibration:end -->"


def _calibrate(scenario):
    from llrr.simulation import simulate
    from llrr.workflows import calibrate_recording

    res = calibrate_recording(simulate(scenario))
    names = list(res.theta_names)
    k = [names.index(f"chi{i + 1}") for i in range(9)]
    est, se = np.asarray(res.chi_hat), np.asarray(res.standard_error)[k]
    err = (est - np.asarray(res.chi_true)) / np.asarray(res.chi_true)
    rse = se / np.abs(est)
    return {"err": err.tolist(), "rse": rse.tolist(), "z": ((est - res.chi_true) / se).tolist(),
            "warned": bool(np.any(2 * rse > TARGET))}


def run_case(case):
    from llrr.design.subject import design_for_subject
    from llrr.experiments.design_report import subject_scenario
    from llrr.simulation import Scenario, load_scenario

    h, bmi, u = case
    m = round(bmi * h * h, 1)
    t0 = time.perf_counter()
    sc = load_scenario("calibration").with_overrides(height=h, mass=m, uncertainty=u)
    runs = [_calibrate(sc.with_overrides(seed=s)) for s in range(SEEDS)]
    row = {"height_m": h, "mass_kg": m, "bmi": bmi, "uncertainty": u, "eq28": runs[0], "eq28_seeds": runs}
    if row["eq28"]["warned"]:  # what the user sees on the first calibration (noise seed 0)
        d = design_for_subject(sc.nominal_parameters(), target=TARGET, **GA)
        row["design"] = d.to_dict()
        dsc = Scenario.from_dict(subject_scenario(d, {"height_m": h, "mass_kg": m}), source="designed")
        runs = [_calibrate(dsc.with_overrides(uncertainty=u, seed=s)) for s in range(SEEDS)]
        row["designed"], row["designed_seeds"] = runs[0], runs
    row["run_time_s"] = time.perf_counter() - t0
    return row


def _pct(x):
    return f"{100 * x:.2f}"


def table(rows) -> str:
    out = ["| height [m] | mass [kg] | BSIP error | eq. 28: max abs err % (chi) | eq. 28: max 2 SE % | warned | "
           "designed: max abs err % (chi) | designed: max 2 SE % | designed predicted max 2 SE % | within 1.5 % | "
           f"max abs err %, {SEEDS} noise seeds |",
           "|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        e = np.abs(r["eq28"]["err"])
        cells = [f"{r['height_m']:.2f}", f"{r['mass_kg']:.1f}", f"{100 * r['uncertainty']:+.0f} %",
                 f"{_pct(e.max())} (chi{int(e.argmax()) + 1})", _pct(2 * max(r["eq28"]["rse"])),
                 "yes" if r["eq28"]["warned"] else "no"]
        if "designed" in r:
            d = np.abs(r["designed"]["err"])
            cells += [f"{_pct(d.max())} (chi{int(d.argmax()) + 1})", _pct(2 * max(r["designed"]["rse"])),
                      _pct(2 * max(r["design"]["predicted_se_over_chi"]))]
            ok = d.max() <= TARGET
            used = "designed"
        else:
            cells += ["", "", ""]
            ok = e.max() <= TARGET
            used = "eq. 28"
        cells.append(("yes" if ok else "**no**") + f" ({used})")
        key = "designed_seeds" if "designed" in r else "eq28_seeds"
        worst = max(float(np.max(np.abs(x["err"]))) for x in r[key])
        cells.append(_pct(worst) + ("" if worst <= TARGET else " **over**"))
        out.append("| " + " | ".join(cells) + " |")
    out.append("")
    for k, what in (("eq28_seeds", "eq. 28"), ("designed_seeds", "designed")):
        Z = np.array([x["z"] for r in rows if k in r for x in r[k]])
        if Z.size == 0:
            continue
        per = ", ".join(f"chi{i + 1} {np.mean(np.abs(Z[:, i]) <= 2) * 100:.0f} %" for i in range(9))
        out.append(f"Standard errors, {what}: {np.mean(np.abs(Z) <= 2) * 100:.1f} % of the {Z.size} fitted chi "
                   f"({Z.shape[0]} calibrations) within 2 SE of the truth, largest {np.abs(Z).max():.2f} SE; per "
                   f"parameter: {per}.")
        out.append("")
    return "\n".join(out)


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--write-docs", action="store_true")
    ap.add_argument("--json", type=Path, default=None)
    a = ap.parse_args(argv)
    heights = (1.44, 1.65, 1.85) if a.quick else (1.44, 1.55, 1.65, 1.75, 1.85)
    cases = [(h, bmi, u) for h in heights for bmi in (18.5, 24.8) for u in (0.2, -0.2)]
    with ProcessPoolExecutor(a.workers) as ex:
        rows = list(ex.map(run_case, cases))
    if a.json:
        a.json.write_text(json.dumps(rows, indent=1))
    text = table(rows)
    cmd = "python benchmarks/subject_calibration.py" + (" --quick" if a.quick else "") + " --write-docs"
    print(text)
    if a.write_docs:
        doc = DOC.read_text()
        block = f"{BEGIN}\nMeasured (`{cmd}`; GA {GA}):\n\n{text}\n{END}"
        if BEGIN in doc:
            doc = doc[:doc.index(BEGIN)] + block + doc[doc.index(END) + len(END):]
        else:
            raise SystemExit(f"{DOC}: no {BEGIN} marker")
        DOC.write_text(doc)
        print(f"wrote {DOC}", file=sys.stderr)


if __name__ == "__main__":
    main()
