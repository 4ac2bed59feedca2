"""Tables 3, 4 and 5: our numbers next to the published ones (one function each)."""

from __future__ import annotations

import numpy as np

from ..evaluation.metrics import METRIC_NAMES
from ..evaluation.requirements import PAPER_TABLE5, REQUIREMENTS
from .study import StudyResult

__all__ = ["PAPER_TABLE3", "PAPER_TABLE4", "table3", "table4", "table5", "to_markdown", "format_cell"]

N = None  # "~" in the paper: undefined at the ankle
#: Table 3 (squat) as published: method -> metric -> (hip, knee, ankle)
PAPER_TABLE3 = {
    "ID": {"MAE": (73.0, 22.2, 6.67), "MAPE": (1192, 362, N), "RMSE": (312, 128, 6.75), "RMSPE": (5105, 2095, N),
           "R2": (6.64e-5, 0.002, N)},
    "IID": {"MAE": (37.9, 15.9, 0.468), "MAPE": (618, 260, N), "RMSE": (243, 100, 0.691), "RMSPE": (3973, 1634, N),
            "R2": (3.74e-4, 0.002, N)},
    "NDO": {"MAE": (31.3, 4.99, 6.65), "MAPE": (512, 81.4, N), "RMSE": (33.7, 5.47, 6.77), "RMSPE": (550, 89.3, N),
            "R2": (0.047, 0.855, N)},
    "INDO": {"MAE": (1.04, 0.953, 0.814), "MAPE": (16.9, 15.5, N), "RMSE": (1.34, 1.22, 1.02),
             "RMSPE": (21.8, 19.9, N), "R2": (0.931, 0.939, N)},
}
#: Table 4 (leg press) as published (the ID hip RMSPE "616" is inconsistent with its RMSE; errata E15)
PAPER_TABLE4 = {
    "ID": {"MAE": (40.9, 21.3, 6.59), "MAPE": (696, 361, N), "RMSE": (153, 73.2, 17.2), "RMSPE": (616, 1246, N),
           "R2": (0.004, 0.004, N)},
    "IID": {"MAE": (21.3, 9.90, 2.03), "MAPE": (362, 168, N), "RMSE": (117, 55.2, 11.8), "RMSPE": (1998, 939, N),
            "R2": (0.002, 0.007, N)},
    "NDO": {"MAE": (21.2, 12.2, 4.60), "MAPE": (360, 207, N), "RMSE": (26.1, 12.2, 4.65), "RMSPE": (444, 208, N),
            "R2": (0.226, 0.931, N)},
    "INDO": {"MAE": (0.718, 0.609, 0.521), "MAPE": (12.2, 10.4, N), "RMSE": (0.993, 0.803, 0.650),
             "RMSPE": (16.9, 13.6, N), "R2": (0.959, 0.973, N)},
}
JOINTS = ("hip", "knee", "ankle")


def _metric_table(result: StudyResult, exercise: str, paper: dict):
    import pandas as pd

    rows = []
    for m, jm in result.metrics[exercise].items():
        for metric in METRIC_NAMES:
            ours = getattr(jm, metric)
            for j, joint in enumerate(JOINTS):
                p = paper[m][metric][j] if m in paper else None  # published only for the paper's four
                o = ours[j]
                ratio = (o / p) if (o is not None and p not in (None, 0)) else None
                rows.append({"method": m, "metric": metric, "joint": joint, "ours": o, "paper": p,
                             "ours/paper": ratio})
    return pd.DataFrame(rows)


def table3(result: StudyResult):
    """Table 3: squat, SNR 40 dB, 20 % BSIP uncertainty -- ours and published."""
    return _metric_table(result, "squat", PAPER_TABLE3)


def table4(result: StudyResult):
    """Table 4: leg press -- ours and published."""
    return _metric_table(result, "leg_press", PAPER_TABLE4)


def table5(result: StudyResult):
    """Table 5: the 18 requirements, computed from the checks, with the published ticks."""
    import pandas as pd

    rows = []
    for req in REQUIREMENTS:
        row = {"item": req.id, "requirement": req.title, "threshold": req.threshold_text}
        for m in result.requirements:
            r = result.requirements[m][req.id]
            row[f"{m} value"] = _fmt_value(r.value)
            row[f"{m} ours"] = "pass" if r.passed else "fail"
            if m in PAPER_TABLE5:
                row[f"{m} paper"] = "pass" if PAPER_TABLE5[m][req.id - 1] else "fail"
        rows.append(row)
    total = {"item": "total", "requirement": "passed", "threshold": ""}
    for m in result.requirements:
        n = sum(result.requirements[m][r.id].passed for r in REQUIREMENTS)
        total[f"{m} value"] = ""
        total[f"{m} ours"] = f"{n} ({100 * n / 18:.1f} %)"
        if m in PAPER_TABLE5:
            p = sum(PAPER_TABLE5[m])
            total[f"{m} paper"] = f"{p} ({100 * p / 18:.1f} %)"
    rows.append(total)
    return pd.DataFrame(rows)


def table_display(result: StudyResult):
    """The biofeedback output (every method's estimate through the display low-pass): MAE, RMSE, R2."""
    import pandas as pd

    rows = []
    for ex, ms in result.display_metrics.items():
        for m, jm in ms.items():
            raw = result.metrics[ex][m]
            for metric in ("MAE", "RMSE", "R2"):
                for j, joint in enumerate(JOINTS):
                    rows.append({"exercise": ex, "method": m, "metric": metric, "joint": joint,
                                 "display": getattr(jm, metric)[j], "raw": getattr(raw, metric)[j]})
    return pd.DataFrame(rows)


def _fmt_value(v):
    if isinstance(v, (list, tuple)):
        return "(" + ", ".join(_fmt_value(x) for x in v) + ")"
    if isinstance(v, (float, np.floating)):
        if not np.isfinite(v):
            return "inf"
        return f"{v:.3g}"
    return "" if v is None else str(v)


def format_cell(v) -> str:
    """A table cell: '~' for undefined (as the paper), 4 significant digits for floats."""
    if v is None or (isinstance(v, float) and np.isnan(v)):
        return "~"
    if isinstance(v, (float, np.floating)):
        return f"{v:.4g}"
    return str(v)


def to_markdown(df) -> str:
    """Plain GitHub-flavoured markdown (no optional 'tabulate' dependency)."""
    cell = format_cell
    cols = list(df.columns)
    lines = ["| " + " | ".join(cols) + " |", "|" + "|".join("---" for _ in cols) + "|"]
    for _, r in df.iterrows():
        lines.append("| " + " | ".join(cell(r[c]) for c in cols) + " |")
    return "\n".join(lines) + "\n"
