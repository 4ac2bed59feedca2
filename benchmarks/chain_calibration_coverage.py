"""How honest the n-joint calibration's standard errors are (docs/calibration.md, "Any robot"): over 12 seeded
synthetic 60 s logs (tests/test_chain_calibration.py's ``_calibrate``: a new true model and trajectory per
seed), the base parameters' errors in standard errors (RMS, fraction within 1 SE, largest), issue 19's criterion
("within 2 % or within its SE") failures per log split into parameters whose truth is 0 by the URDF's symmetry
and the others, and the six parameters with the largest RMS error in SE units.

Run:  python benchmarks/chain_calibration_coverage.py ROBOT [SNR_DB]   (ROBOT: exo4 or a URDF path)
"""

import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

import test_chain_calibration as T  # noqa: E402

from llrr.robot import load_robot  # noqa: E402


def main(argv=None):
    argv = sys.argv[1:] if argv is None else argv
    rb = load_robot(argv[0] if argv else "exo4")
    snr = float(argv[1]) if len(argv) > 1 else T.SNR_DB
    Z, ZERO, FAIL = [], [], []
    for seed in range(1, 13):
        cal, true, res = T._calibrate(rb, seed=seed * 10, snr_db=snr)
        truth, err, se = T._base_errors(cal, true, res)
        Z.append(err / se)
        ZERO.append(np.abs(truth) <= 1e-12 * np.abs(truth).max())
        FAIL.append(~((np.abs(err) <= 0.02 * np.abs(truth)) | (se >= np.abs(err))))
    Z, ZERO, FAIL = map(np.array, (Z, ZERO, FAIL))
    print(f"{rb.name} at {snr:g} dB, 12 logs: errors in SE units RMS {np.sqrt(np.mean(Z ** 2)):.2f}, within 1 SE "
          f"{np.mean(np.abs(Z) <= 1):.3f}, largest {np.abs(Z).max():.2f}")
    print(f"criterion failures per log: {FAIL[ZERO].sum() / 12:.2f} of the {ZERO[0].sum()} zero-truth base "
          f"parameters, {FAIL[~ZERO].sum() / 12:.2f} of the {(~ZERO[0]).sum()} others")
    rz = np.sqrt(np.mean(Z ** 2, axis=0))
    names = cal.nominal.backend.base_names
    for i in np.argsort(-rz)[:6]:
        print(f"  {names[i]:24s} RMS {rz[i]:.2f} SE, mean {Z[:, i].mean():+.2f} SE, zero truth {bool(ZERO[0, i])}, "
              f"criterion fails {FAIL[:, i].sum()}/12")


if __name__ == "__main__":
    main()
