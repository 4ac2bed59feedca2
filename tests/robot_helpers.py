"""Where the tests find the UR10e URDF (never copied into the repository: ../shared/datasets/ur10e/README.md)."""

import os
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _ur10e_urdf() -> Path:
    """``$LLRR_UR10E_DIR/urdf/ur10e.urdf``, else ``../shared/datasets/ur10e`` beside the repository (CI), else
    the same beside the folder of worktrees."""
    rel = Path("urdf") / "ur10e.urdf"
    candidates = [Path(os.environ["LLRR_UR10E_DIR"]) / rel] if os.environ.get("LLRR_UR10E_DIR") else []
    candidates += [p / "shared" / "datasets" / "ur10e" / rel for p in (ROOT.parent, ROOT.parents[1])]
    return next((c for c in candidates if c.is_file()), candidates[0])


UR10E = _ur10e_urdf()
needs_ur10e = pytest.mark.skipif(not UR10E.is_file(), reason=f"the UR10e URDF is not at {UR10E} (the data set "
                                                             "lives in ../shared/datasets/ur10e; LLRR_UR10E_DIR)")
