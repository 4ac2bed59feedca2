"""numba's cache is keyed by llrr's sources, so a kernel never runs stale code compiled against an older callee."""

import os
import subprocess
import sys

import pytest


def _cache_dir(env):
    r = subprocess.run([sys.executable, "-c", "import llrr, os; print(os.environ.get('NUMBA_CACHE_DIR', ''))"],
                       capture_output=True, text=True, env=env, timeout=120)
    assert r.returncode == 0, r.stderr
    return r.stdout.strip()


@pytest.mark.slow  # two fresh interpreters that import llrr (8 s): in the full suite (CI), not in the quick subset
def test_cache_folder_is_keyed_by_the_sources_and_user_setting_wins(tmp_path):
    from llrr._numba_cache import _sources_hash

    env = {k: v for k, v in os.environ.items() if k != "NUMBA_CACHE_DIR"}
    env["XDG_CACHE_HOME"] = str(tmp_path)
    assert _cache_dir(env) == str(tmp_path / "llrr" / "numba" / _sources_hash())
    env["NUMBA_CACHE_DIR"] = str(tmp_path / "mine")
    assert _cache_dir(env) == str(tmp_path / "mine")


def test_source_hash_changes_with_any_llrr_file(tmp_path, monkeypatch):
    import shutil

    import llrr._numba_cache as nc

    pkg = tmp_path / "llrr"
    shutil.copytree(os.path.dirname(nc.__file__), pkg, ignore=shutil.ignore_patterns("__pycache__"))
    monkeypatch.setattr(nc, "__file__", str(pkg / "_numba_cache.py"))
    before = nc._sources_hash()
    (pkg / "model.py").write_text((pkg / "model.py").read_text() + "\n# edited\n")
    assert nc._sources_hash() != before
