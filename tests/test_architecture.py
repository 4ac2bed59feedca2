"""Imports go one way: parameters -> dynamics -> simulation -> estimators -> design -> evaluation
-> experiments -> CLI (README, brief)."""

import ast
import subprocess
import sys
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[1] / "src" / "llrr"
ROOT = SRC.parents[1]

# rank of each top-level part of the package; a module may import only parts of lower or equal rank
RANK = {
    "_files": 0, "_outputs": 0, "_numba_cache": 0, "_version": 0, "parameters": 0, "dynamics": 1, "model": 1, "simulation": 2, "io": 2, "estimators": 3, "online": 3,
    "design": 4, "evaluation": 5, "experiments": 6, "workflows": 6, "benchmark": 6, "cli": 7, "__init__": 3,
}


def _part(module_path: Path) -> str:
    rel = module_path.relative_to(SRC)
    return rel.parts[0].removesuffix(".py")


def _imports(path: Path):
    tree = ast.parse(path.read_text())
    pkg = list(path.relative_to(SRC.parent).with_suffix("").parts)
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom):
            if node.level:
                base = pkg[: len(pkg) - node.level]
                mod = base + (node.module.split(".") if node.module else [])
            else:
                mod = node.module.split(".") if node.module else []
            if mod and mod[0] == "llrr":
                yield mod[1] if len(mod) > 1 else "__init__"
        elif isinstance(node, ast.Import):
            for a in node.names:
                parts = a.name.split(".")
                if parts[0] == "llrr":
                    yield parts[1] if len(parts) > 1 else "__init__"


@pytest.mark.parametrize("path", sorted(SRC.rglob("*.py")), ids=lambda p: str(p.relative_to(SRC)))
def test_layers_import_one_way(path):
    me = _part(path)
    if path.name == "__init__.py" and path.parent == SRC:
        return  # the package root re-exports the public API
    for target in _imports(path):
        assert target in RANK, f"{path}: unknown part {target}"
        assert RANK[target] <= RANK[me], f"{path.relative_to(SRC)} ({me}) imports {target}, a higher layer"


def test_examples_run(tmp_path):
    out = tmp_path / "squat.png"
    r = subprocess.run([sys.executable, str(ROOT / "examples" / "plot_squat.py"), str(out)], capture_output=True,
                       text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert out.stat().st_size > 10_000
    r = subprocess.run([sys.executable, str(ROOT / "examples" / "errata_numbers.py")], capture_output=True, text=True,
                       timeout=300)
    assert r.returncode == 0, r.stderr
    assert "E9" in r.stdout and "E12" in r.stdout
