"""Output folders and files (issue 18, cases 6, 10, 12, 13): one run at a time per output folder (a lock, with
the holder named), an output never overwrites an input or another output of the same run, files the user added
to an output folder survive a new run, a Dask scheduler that does not answer or has no workers is a bounded wait
and exit 2, every output path is checked before the long computation, and a GA without a feasible trajectory
is a message, not a traceback."""

import json
import os
import re
import signal
import socket
import stat
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from typer.testing import CliRunner

from llrr.cli import app

runner = CliRunner()
SRC = Path(__file__).resolve().parents[1] / "src"
DASK = Path(sys.executable).parent / "dask"

SHORT_POPULATION = """
subjects = 2
seed = 1
[exercises]
calibration_s = 10.0
squat_repetitions = 1
requirements = false
reference = false
"""

#: a short study (10 s calibration, one squat repetition, 5 s leg press, no requirement experiments): ~1 s
SHORT_STUDY = {"requirements": False, "scenario_overrides": {"calibration": {"duration_s": 10.0},
                                                              "squat": {"trajectory": {"repetitions": 1}},
                                                              "leg_press": {"duration_s": 5.0}}}


def _env():
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(SRC), env.get("PYTHONPATH", "")]).rstrip(os.pathsep)
    env.setdefault("OPENBLAS_NUM_THREADS", "1")
    return env


def _text(r) -> str:
    return " ".join((r.output if hasattr(r, "output") else r.stderr + r.stdout).split())


def _refused(r, pattern):
    text = _text(r)
    code = r.exit_code if hasattr(r, "exit_code") else r.returncode
    assert code == 2, text[-3000:]
    assert "Traceback" not in text, text[-3000:]
    if hasattr(r, "exception"):
        assert r.exception is None or isinstance(r.exception, SystemExit), r.exception
    assert re.search(pattern, text), text[-3000:]
    return text


def _never(*a, **kw):
    raise AssertionError("the long computation ran although an output path was unusable")


def _tree(folder: Path) -> dict:
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


# ------------------------------------------------------------------------------ case 13: checked before the work
def test_design_ga_without_a_feasible_trajectory_names_n_gen_and_pop_size():
    r = runner.invoke(app, ["design", "--n-gen", "1", "--pop-size", "4"])
    _refused(r, r"GA found no trajectory inside the ROM.*--n-gen.*--pop-size")


@pytest.mark.parametrize("option, name", [("--out", "x.json"), ("--scenario-out", "x.toml")])
def test_design_output_in_an_unwritable_system_folder_is_refused_before_the_ga(monkeypatch, option, name):
    import llrr.experiments.design_report as dr

    monkeypatch.setattr(dr, "run_design", _never)
    _refused(runner.invoke(app, ["design", option, f"/proc/{name}"]), rf"/proc/{re.escape(name)}: cannot write")


def test_design_writes_both_outputs_with_the_umask(tmp_path, monkeypatch):
    import llrr.experiments.design_report as dr

    real = dr.run_design
    monkeypatch.setattr(dr, "run_design", lambda **kw: real(seed=2, n_gen=1, pop_size=8))
    out, sc = tmp_path / "d.json", tmp_path / "sc.toml"
    r = runner.invoke(app, ["design", "--out", str(out), "--scenario-out", str(sc)])
    assert r.exit_code == 0, r.output
    assert json.loads(out.read_text())["excitation"] and "sum_of_sines" in sc.read_text()
    assert stat.S_IMODE(out.stat().st_mode) == 0o666 & ~_umask()


def _umask() -> int:
    m = os.umask(0o022)
    os.umask(m)
    return m


def test_reproduce_out_dot_inside_an_output_folder_is_refused_before_the_study(tmp_path, monkeypatch):
    import llrr.experiments.study as study

    (tmp_path / "results.json").write_text("{}")  # an earlier llrr output
    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(study, "run_study", _never)
    _refused(runner.invoke(app, ["reproduce", "--out", "."]), r"is the current folder")
    assert (tmp_path / "results.json").read_text() == "{}"


@pytest.mark.parametrize("out", ["/proc/llrr-results"])
def test_reproduce_out_in_a_system_folder_is_refused_before_the_study(monkeypatch, out):
    import llrr.experiments.study as study

    monkeypatch.setattr(study, "run_study", _never)
    _refused(runner.invoke(app, ["reproduce", "--out", out]), rf"{re.escape(out)}: cannot")


def test_population_figure_in_an_unwritable_system_folder_is_refused_before_the_run(tmp_path, monkeypatch):
    pytest.importorskip("distributed")
    from llrr.experiments import population as pop

    monkeypatch.setattr(pop, "local_cluster", _never)
    cfg = tmp_path / "p.toml"
    cfg.write_text(SHORT_POPULATION)
    r = runner.invoke(app, ["population", "--config", str(cfg), "--out", str(tmp_path / "pop"),
                            "--figure", "/proc/fig.png"])
    _refused(r, r"/proc/fig\.png: cannot write")
    assert not (tmp_path / "pop").exists()


# ------------------------------------------------------------------------------ case 10: outputs never overwrite
def _population_folder(tmp_path) -> tuple[Path, Path]:
    """A finished population folder (two failed subjects' rows, its manifest and report) and its TOML."""
    from llrr.experiments import population as pop

    cfg_path = tmp_path / "p.toml"
    cfg_path.write_text(SHORT_POPULATION)
    cfg = pop.load_population_config(cfg_path)
    out = tmp_path / "pop"
    out.mkdir()
    (out / pop.MANIFEST).write_text(json.dumps(pop._manifest(cfg), indent=2))
    for i in range(cfg.subjects):
        pop.write_subject(out, i, pop._failed_frame(cfg, i, "test"))
    (out / "report.html").write_text("<html>earlier report</html>")
    return out, cfg_path


@pytest.mark.parametrize("target", ["population.json", "rows/subject=00000/part.parquet", "report.html",
                                    "rows/subject=00001/overview.png", ".pop-llrr.lock"])
def test_population_figure_at_the_runs_own_outputs_is_refused(tmp_path, monkeypatch, target):
    pytest.importorskip("distributed")
    from llrr.experiments import population as pop

    out, cfg_path = _population_folder(tmp_path)
    before = _tree(out)
    cfg_before = cfg_path.read_bytes()
    monkeypatch.setattr(pop, "local_cluster", _never)
    fig = out.parent / target if target.startswith(".") else out / target
    r = runner.invoke(app, ["population", "--config", str(cfg_path), "--out", str(out), "--resume",
                            "--figure", str(fig)])
    _refused(r, rf"{re.escape(str(fig))}: the figure would (overwrite|be written into) ")
    assert _tree(out) == before and cfg_path.read_bytes() == cfg_before


def test_population_force_on_a_folder_that_is_not_an_llrr_output_names_what_would_be_overwritten(tmp_path,
                                                                                                   monkeypatch):
    pytest.importorskip("distributed")
    from llrr.experiments import population as pop

    out = tmp_path / "mine"
    out.mkdir()
    (out / "report.html").write_text("my own report")
    (out / "notes.txt").write_text("mine")
    monkeypatch.setattr(pop, "local_cluster", _never)
    cfg = tmp_path / "p.toml"
    cfg.write_text(SHORT_POPULATION)
    r = runner.invoke(app, ["population", "--config", str(cfg), "--out", str(out), "--force"])
    _refused(r, r"mine: is not an llrr population folder .*would overwrite .*report\.html")
    assert (out / "report.html").read_text() == "my own report"
    assert sorted(p.name for p in out.iterdir()) == ["notes.txt", "report.html"]  # no manifest left behind


@pytest.fixture
def thread_cluster(monkeypatch):
    """``llrr population`` on a cluster of threads in this process, each subject a failed row at once."""
    pytest.importorskip("distributed")
    from dask.distributed import LocalCluster

    from llrr.experiments import population as pop

    monkeypatch.setattr(pop, "local_cluster", lambda workers, processes=True: LocalCluster(
        n_workers=1, threads_per_worker=1, processes=False, dashboard_address=None))
    monkeypatch.setattr(pop, "run_subject", lambda cfg, i: pop._failed_frame(cfg, i, "stub"))
    monkeypatch.setattr(pop, "warm_up", lambda: {})


@pytest.mark.slow
def test_population_force_keeps_the_users_files_and_removes_only_llrrs(tmp_path, thread_cluster):
    out, cfg_path = _population_folder(tmp_path)
    (out / "rows" / "README.txt").write_text("my notes on the rows")
    (out / "analysis.py").write_text("print('mine')")
    r = runner.invoke(app, ["population", "--config", str(cfg_path), "--out", str(out), "--force",
                            "--subjects", "1", "--workers", "1"])
    assert r.exit_code == 0, r.output
    assert (out / "rows" / "README.txt").read_text() == "my notes on the rows"
    assert (out / "analysis.py").read_text() == "print('mine')"
    assert sorted(p.name for p in (out / "rows").iterdir()) == ["README.txt", "subject=00000"]  # 1 of 2 now
    assert "earlier report" not in (out / "report.html").read_text()


def _short_study(monkeypatch):
    """``llrr reproduce`` runs the short study (same code, shorter scenarios)."""
    import llrr.experiments.study as study

    real = study.run_study
    monkeypatch.setattr(study, "run_study",
                        lambda cfg, progress=None: real(cfg.model_copy(update=SHORT_STUDY), progress=progress))


def _fake_outputs(monkeypatch, tag: str):
    """write_outputs stubbed: three of llrr's names with ``tag`` in them (the real one draws for 8 s)."""
    import llrr.experiments.report as report
    import llrr.experiments.study as study

    monkeypatch.setattr(study, "run_study", lambda cfg, progress=None: None)

    def write(result, out):
        out = Path(out)
        (out / "tables").mkdir()
        (out / "results.json").write_text(json.dumps({"run": tag}))
        (out / "tables" / "table3.csv").write_text(tag)
        (out / "report.html").write_text(tag)
        return {}

    monkeypatch.setattr(report, "write_outputs", write)
    import llrr.cli as cli

    monkeypatch.setattr(cli, "_print_summary", lambda result: None)


def test_reproduce_into_an_earlier_run_keeps_the_files_the_user_added(tmp_path, monkeypatch):
    out = tmp_path / "results"
    _fake_outputs(monkeypatch, "first")
    assert runner.invoke(app, ["reproduce", "--out", str(out)]).exit_code == 0
    (out / "notes.txt").write_text("my notes")
    (out / "tables" / "my_table.csv").write_text("mine")
    (out / "analysis").mkdir()
    (out / "analysis" / "fit.py").write_text("print(1)")
    os.symlink("notes.txt", out / "notes-link")
    _fake_outputs(monkeypatch, "second")
    r = runner.invoke(app, ["reproduce", "--out", str(out)])
    assert r.exit_code == 0, r.output
    assert json.loads((out / "results.json").read_text()) == {"run": "second"}  # llrr's own files replaced
    assert (out / "tables" / "table3.csv").read_text() == "second"
    assert (out / "notes.txt").read_text() == "my notes"  # the user's kept
    assert (out / "tables" / "my_table.csv").read_text() == "mine"
    assert (out / "analysis" / "fit.py").read_text() == "print(1)"
    assert os.readlink(out / "notes-link") == "notes.txt"
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]  # no temporary folder or lock left


def test_reproduce_refuses_a_users_file_at_a_name_it_writes(tmp_path, monkeypatch):
    out = tmp_path / "mine"
    out.mkdir()
    (out / "report.html").write_text("my own report")
    monkeypatch.setattr("llrr.experiments.study.run_study", _never)
    _refused(runner.invoke(app, ["reproduce", "--out", str(out), "--force"]),
             r"mine: .*would overwrite .*report\.html")
    assert (out / "report.html").read_text() == "my own report"


def test_reproduce_force_into_a_foreign_folder_keeps_everything_of_the_users(tmp_path, monkeypatch):
    out = tmp_path / "mine"
    out.mkdir()
    (out / "thesis.tex").write_text("x")
    _fake_outputs(monkeypatch, "first")
    r = runner.invoke(app, ["reproduce", "--out", str(out), "--force"])
    assert r.exit_code == 0, r.output
    assert (out / "thesis.tex").read_text() == "x" and (out / "report.html").read_text() == "first"


@pytest.mark.slow
def test_reproduce_manifest_lists_what_write_outputs_wrote(tmp_path, monkeypatch):
    """The manifest names every file of the run (the real study and writer, short scenarios), and the names
    announced before the run (output_names) are exactly those written."""
    from llrr.experiments.report import MANIFEST, output_names

    _short_study(monkeypatch)
    out = tmp_path / "results"
    r = runner.invoke(app, ["reproduce", "--out", str(out), "--no-requirements"])
    assert r.exit_code == 0, r.output
    files = sorted(str(p.relative_to(out)) for p in out.rglob("*") if p.is_file())
    manifest = json.loads((out / MANIFEST).read_text())
    assert sorted(manifest["files"]) == sorted(f for f in files if f != MANIFEST)
    assert set(manifest["files"]) == set(output_names(requirements=False))
    assert set(output_names(requirements=False)) < set(output_names(requirements=True))


# ------------------------------------------------------------------------------ case 6: one run per folder
def _cli_proc(*args, stub=None):
    """``python -m llrr.cli ARGS`` in its own process group; ``stub`` is Python run first (e.g. a patch)."""
    code = (stub or "") + "\nfrom llrr.cli import main\nmain()\n"
    return subprocess.Popen([sys.executable, "-c", code, *map(str, args)], env=_env(), stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, start_new_session=True)


def _finish(p, timeout=120):
    try:
        out, err = p.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        os.killpg(p.pid, signal.SIGKILL)
        out, err = p.communicate(timeout=30)
        raise AssertionError(f"did not end within {timeout} s: {err[-2000:]}")
    return subprocess.CompletedProcess(p.args, p.returncode, out, err)


def _kill(p):
    if p.poll() is None:
        try:
            os.killpg(p.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
    p.communicate(timeout=30)


def _wait_for(cond, timeout, what):
    deadline = time.monotonic() + timeout
    while not cond():
        if time.monotonic() > deadline:
            raise AssertionError(f"{what} within {timeout} s")
        time.sleep(0.05)


_SLOW_STUDY = """
import time, llrr.experiments.study as s
def slow(cfg, progress=None):
    time.sleep(120)
s.run_study = slow
"""

_STUDY_MUST_NOT_RUN = """
import llrr.experiments.study as s
def never(cfg, progress=None):
    raise SystemExit("the study ran: no lock")
s.run_study = never
"""


def _lock_file(out: Path) -> Path:
    return out.parent / f".{out.name}-llrr.lock"


@pytest.mark.slow
def test_a_second_reproduce_on_the_same_out_is_refused_while_the_first_runs(tmp_path):
    out = tmp_path / "results"
    first = _cli_proc("reproduce", "--out", out, stub=_SLOW_STUDY)
    try:
        _wait_for(lambda: _lock_file(out).exists() and _lock_file(out).stat().st_size > 0, 60,
                  "the first run did not lock its output folder")
        for extra in ([], ["--force"]):
            second = _finish(_cli_proc("reproduce", "--out", out, *extra, stub=_STUDY_MUST_NOT_RUN), 60)
            _refused(second, rf"{re.escape(str(out))}: in use by another llrr run \(PID {first.pid}\b.*started ")
        # the same folder by another name, and a population run on it, are refused too
        link = tmp_path / "link"
        link.symlink_to(out.parent)
        second = _finish(_cli_proc("reproduce", "--out", link / out.name, stub=_STUDY_MUST_NOT_RUN), 60)
        _refused(second, rf"in use by another llrr run \(PID {first.pid}\b")
    finally:
        _kill(first)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def scheduler_without_workers():
    """A `dask scheduler` on 127.0.0.1 with no worker."""
    pytest.importorskip("distributed")
    port = _free_port()
    addr = f"tcp://127.0.0.1:{port}"
    p = subprocess.Popen([str(DASK), "scheduler", "--host", "127.0.0.1", "--port", str(port), "--no-dashboard"],
                         env=_env(), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    try:
        def listening():
            with socket.socket() as s:
                return s.connect_ex(("127.0.0.1", port)) == 0

        _wait_for(listening, 60, "the scheduler did not listen")
        yield addr
    finally:
        _kill(p)


@pytest.mark.slow
def test_a_second_population_run_is_refused_while_the_first_runs_and_a_killed_one_is_taken_over(
        tmp_path, scheduler_without_workers):
    cfg = tmp_path / "p.toml"
    cfg.write_text(SHORT_POPULATION)
    out = tmp_path / "pop"
    base = ["population", "--config", cfg, "--out", out, "--scheduler", scheduler_without_workers]
    first = _cli_proc(*base, "--worker-timeout", "300")  # waits for a worker, holding the folder
    try:
        _wait_for(lambda: _lock_file(out).exists() and _lock_file(out).stat().st_size > 0, 60,
                  "the first run did not lock its output folder")
        for extra in ([], ["--force"], ["--resume"]):
            second = _finish(_cli_proc(*base, "--worker-timeout", "2", *extra), 60)
            _refused(second, rf"{re.escape(str(out))}: in use by another llrr run \(PID {first.pid}\b")
        os.killpg(first.pid, signal.SIGKILL)  # the holder dies without releasing anything
        first.communicate(timeout=30)
        third = _finish(_cli_proc(*base, "--worker-timeout", "2"), 60)
        text = _refused(third, r"no Dask worker joined within 2 s")  # past the lock this time
        assert f"PID {first.pid}" in text and "stale" in text  # and it says whose lock it took over
    finally:
        _kill(first)
    assert not _lock_file(out).exists()


def _stale_lock(out: Path):
    """The lock file a killed run leaves (its record; the kernel released the lock itself)."""
    _lock_file(out).write_text(json.dumps({"llrr_lock": 1, "pid": 999999, "host": socket.gethostname(),
                                           "started": "2026-12-18 10:00:00 +0000", "command": "llrr reproduce"}))


@pytest.mark.parametrize("died", ["while writing", "between the renames"])
def test_a_killed_reproduce_is_cleaned_up_by_the_next_run(tmp_path, monkeypatch, died):
    out = tmp_path / "results"
    _fake_outputs(monkeypatch, "first")
    assert runner.invoke(app, ["reproduce", "--out", str(out)]).exit_code == 0
    (out / "notes.txt").write_text("my notes")
    if died == "while writing":  # its temporary folder, half written
        (tmp_path / ".results.k1ll3d_x").mkdir()
        (tmp_path / ".results.k1ll3d_x" / "results.json").write_text("{")
    else:  # the earlier run renamed away, the new one not yet in place
        out.rename(tmp_path / ".results.old.k1ll3d_x")
    _stale_lock(out)
    _fake_outputs(monkeypatch, "second")
    r = runner.invoke(app, ["reproduce", "--out", str(out)])
    assert r.exit_code == 0, r.output
    text = " ".join(r.output.split())
    assert "took over the stale lock" in text and "PID 999999" in text
    assert (out / "notes.txt").read_text() == "my notes"  # the user's file, carried over from the earlier run
    assert json.loads((out / "results.json").read_text()) == {"run": "second"}
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]  # nothing left beside it


def test_lock_is_exclusive_and_released(tmp_path):
    from llrr._outputs import OutputError, folder_lock

    out = tmp_path / "o"
    with folder_lock(out) as lock:
        assert lock.previous is None
        with pytest.raises(OutputError, match=rf"o: in use by another llrr run \(PID {os.getpid()}\b"):
            with folder_lock(tmp_path / "x" / ".." / "o"):
                pass
    assert not _lock_file(out).exists()
    with folder_lock(out):
        pass


def test_lock_never_writes_through_a_symlink_or_over_a_foreign_file(tmp_path):
    from llrr._outputs import OutputError, folder_lock

    victim = tmp_path / "victim.txt"
    victim.write_text("precious")
    _lock_file(tmp_path / "o").symlink_to(victim)
    with pytest.raises(OutputError, match=r"lock"):
        with folder_lock(tmp_path / "o"):
            pass
    assert victim.read_text() == "precious"
    _lock_file(tmp_path / "p").write_text("not a lock of llrr's")
    with pytest.raises(OutputError, match=r"not an llrr lock file"):
        with folder_lock(tmp_path / "p"):
            pass
    assert _lock_file(tmp_path / "p").read_text() == "not a lock of llrr's"


@pytest.mark.skipif(os.geteuid() != 0 or not __import__("shutil").which("setpriv"),
                    reason="needs root to run the second attempt as another user")
@pytest.mark.slow  # a fresh interpreter as another user (3.5 s): in the full suite (CI), not in the quick subset
def test_another_users_run_is_named_too():
    """The lock file of another user's run cannot be opened for writing: its holder is still named."""
    import shutil
    import tempfile

    from llrr._outputs import folder_lock

    shared = Path(tempfile.mkdtemp(prefix="llrr-shared-"))  # not under pytest's 0700 folder
    try:
        shared.chmod(0o777)
        code = ("import sys\nfrom llrr._outputs import folder_lock\ntry:\n    with folder_lock(sys.argv[1]): "
                "print('locked')\nexcept Exception as e: print(e)")
        env = dict(_env(), HOME=str(shared), XDG_CACHE_HOME=str(shared), NUMBA_CACHE_DIR=str(shared))
        with folder_lock(shared / "o") as lock:
            lock.path.chmod(0o644)
            r = subprocess.run(["setpriv", "--reuid=65534", "--regid=65534", "--clear-groups", sys.executable,
                                "-c", code, str(shared / "o")], capture_output=True, text=True, env=env, timeout=120)
        assert f"in use by another llrr run (PID {os.getpid()}" in r.stdout, r.stdout + r.stderr[-2000:]
    finally:
        shutil.rmtree(shared, ignore_errors=True)


# ------------------------------------------------------------------------------ case 12: bounded waits
class _SilentServer:
    """Accepts TCP connections on 127.0.0.1 and never says anything."""

    def __init__(self):
        self.sock = socket.socket()
        self.sock.bind(("127.0.0.1", 0))
        self.sock.listen(16)
        self.port = self.sock.getsockname()[1]
        self.conns = []
        self.thread = threading.Thread(target=self._serve, daemon=True)
        self.thread.start()

    def _serve(self):
        while True:
            try:
                c, _ = self.sock.accept()
            except OSError:
                return
            self.conns.append(c)

    def close(self):
        for c in self.conns:
            c.close()
        self.sock.close()


@pytest.mark.slow
def test_a_scheduler_that_accepts_but_does_not_speak_dask_is_exit_2_within_the_timeout(tmp_path):
    pytest.importorskip("distributed")
    server = _SilentServer()
    try:
        cfg = tmp_path / "p.toml"
        cfg.write_text(SHORT_POPULATION)
        out = tmp_path / "pop"
        t0 = time.monotonic()
        r = _finish(_cli_proc("population", "--config", cfg, "--out", out, "--scheduler",
                              f"tcp://127.0.0.1:{server.port}", "--connect-timeout", "2"), 90)
        _refused(r, rf"tcp://127\.0\.0\.1:{server.port}: no Dask scheduler answered within 2 s")
        assert time.monotonic() - t0 < 60
        assert not out.exists() and not _lock_file(out).exists()  # nothing that blocks the next run
    finally:
        server.close()


@pytest.mark.slow
def test_a_scheduler_with_no_workers_is_exit_2_and_leaves_nothing_that_blocks_the_next_run(
        tmp_path, scheduler_without_workers):
    cfg = tmp_path / "p.toml"
    cfg.write_text(SHORT_POPULATION)
    out = tmp_path / "pop"
    for _ in range(2):  # the second run is refused for the same reason, not for a half-made folder
        t0 = time.monotonic()
        r = _finish(_cli_proc("population", "--config", cfg, "--out", out, "--scheduler",
                              scheduler_without_workers, "--worker-timeout", "2"), 90)
        _refused(r, rf"{re.escape(scheduler_without_workers)}: no Dask worker joined within 2 s.*--worker-timeout")
        assert time.monotonic() - t0 < 60
        assert not out.exists()


@pytest.mark.slow
def test_a_sweep_whose_workers_all_leave_stops_after_the_worker_timeout_keeping_its_rows(
        tmp_path, scheduler_without_workers):
    from dask.distributed import Client

    from llrr.experiments import population as pop

    worker = subprocess.Popen([str(DASK), "worker", scheduler_without_workers, "--host", "127.0.0.1", "--nworkers",
                               "1", "--nthreads", "1", "--no-dashboard"], env=_env(), stdout=subprocess.DEVNULL,
                              stderr=subprocess.DEVNULL, start_new_session=True)
    try:
        with Client(scheduler_without_workers, timeout="10s") as c:
            c.wait_for_workers(1, timeout=60)
        cfg = tmp_path / "p.toml"
        cfg.write_text(SHORT_POPULATION.replace("subjects = 2", "subjects = 30"))
        out = tmp_path / "pop"
        run = _cli_proc("population", "--config", cfg, "--out", out, "--scheduler", scheduler_without_workers,
                        "--worker-timeout", "4")
        _wait_for(lambda: len(pop.completed_subjects(out)) >= 1, 120, "no subject finished")
        os.killpg(worker.pid, signal.SIGKILL)  # every worker gone in the middle of the sweep
        r = _finish(run, 90)
        _refused(r, r"no Dask worker for 4 s, \d+ subjects left; the \d+ finished ones are in .*--resume")
        rows = pop.read_rows(out)
        assert 1 <= rows.subject.nunique() < 30 and (rows.status == "ok").all()  # none recorded as failed
    finally:
        _kill(worker)


@pytest.mark.parametrize("workers", ["100000", "0", "-3"])
def test_workers_out_of_range_is_exit_2_with_the_allowed_range(tmp_path, monkeypatch, workers):
    pytest.importorskip("distributed")
    from llrr.experiments import population as pop

    monkeypatch.setattr(pop, "local_cluster", _never)  # never spawn a process here
    r = runner.invoke(app, ["population", "--out", str(tmp_path / "pop"), "--workers", workers])
    _refused(r, rf"--workers {workers}: .*1 to \d+")
    assert not (tmp_path / "pop").exists()


@pytest.mark.parametrize("option", ["--connect-timeout", "--worker-timeout"])
@pytest.mark.parametrize("value", ["0", "-1", "nan", "inf", "1e9"])
def test_timeouts_out_of_range_are_exit_2(tmp_path, option, value):
    pytest.importorskip("distributed")
    r = runner.invoke(app, ["population", "--out", str(tmp_path / "pop"), option, value])
    _refused(r, rf"{option} {value if value in ('nan', 'inf') else float(value)}: .*between")


# ------------------------------------------------------------------------------ population outputs
def test_population_files_get_the_users_umask(tmp_path, monkeypatch):
    """rows, manifest, report and figure: 0666 less the umask, not mkstemp's 0600."""
    pytest.importorskip("distributed")
    from llrr.experiments import population as pop
    from llrr.experiments import population_report as rep

    out, _ = _population_folder(tmp_path)
    (out / "report.html").unlink()
    old = os.umask(0o027)
    try:
        pop.write_subject(out, 5, pop._failed_frame(pop.load_population_config(), 5, "x"))
        pop._atomic_text(out / "x.json", "{}")
        monkeypatch.setattr(rep, "render_html", lambda out: ("<html></html>", b"\x89PNG"))
        rep.write_report(out, figure=tmp_path / "fig.png")
    finally:
        os.umask(old)
    for p in (out / "rows" / "subject=00005" / "part.parquet", out / "x.json", out / "report.html",
              tmp_path / "fig.png"):
        assert stat.S_IMODE(p.stat().st_mode) == 0o640, p


def test_the_report_refuses_rows_of_another_seed_than_the_manifest(tmp_path):
    """Rows drawn with another configuration (two runs' rows mixed) are never reported as one study."""
    pytest.importorskip("distributed")
    from llrr.experiments import population as pop
    from llrr.experiments.population_report import write_report

    out, cfg_path = _population_folder(tmp_path)
    other = pop.load_population_config(cfg_path).with_overrides(seed=2)
    pop.write_subject(out, 1, pop._failed_frame(other, 1, "another seed"))
    with pytest.raises(pop.PopulationError, match=r"subject=00001.*another configuration or seed than .*population\.json"):
        write_report(out)


# ------------------------------------------------------------------------------ other user errors, before the work
@pytest.mark.parametrize("command", [["simulate", "--exercise", "squat", "--out", "s.csv"],
                                     ["reproduce", "--out", "r"], ["population", "--out", "p"]])
@pytest.mark.parametrize("content, pattern", [(b"\xff\xfe\x00binary", r"not valid TOML \(not UTF-8 text"),
                                              ("FOLDER", r"cannot read the \w+ file \(Is a directory\)")])
def test_a_config_that_is_binary_or_a_folder_is_one_message_naming_it(tmp_path, monkeypatch, command, content,
                                                                       pattern):
    pytest.importorskip("distributed")
    import llrr.experiments.study as study
    import llrr.simulation as simulation

    monkeypatch.setattr(study, "run_study", _never)
    monkeypatch.setattr(simulation, "simulate", _never)
    cfg = tmp_path / "c.toml"
    if content == "FOLDER":
        cfg.mkdir()
    else:
        cfg.write_bytes(content)
    monkeypatch.chdir(tmp_path)
    _refused(runner.invoke(app, [*command, "--config", str(cfg)]), rf"{re.escape(str(cfg))}: {pattern}")


@pytest.mark.parametrize("text, pattern", [
    ("study = 5\n", r"s\.toml: study = 5: expected a \[study\] table"),
    ("[study]\nestimator_options = {kf_torque_rat = 1.0}\n", r"s\.toml: .*kf_torque_rat: no registered method takes it"),
    ("[study]\nscenario_overrides = {squat = {duration_s = \"x\"}}\n", r"squat.*duration_s = 'x'"),
])
def test_a_bad_study_file_is_refused_before_the_study(tmp_path, monkeypatch, text, pattern):
    import llrr.experiments.study as study

    monkeypatch.setattr(study, "run_study", _never)
    p = tmp_path / "s.toml"
    p.write_text(text)
    _refused(runner.invoke(app, ["reproduce", "--config", str(p), "--out", str(tmp_path / "r")]), pattern)


def test_simulate_refuses_a_sidecar_path_that_is_a_folder_before_simulating(tmp_path, monkeypatch):
    import llrr.simulation as simulation

    monkeypatch.setattr(simulation, "simulate", _never)
    (tmp_path / "s.csv.json").mkdir()
    _refused(runner.invoke(app, ["simulate", "--exercise", "squat", "--out", str(tmp_path / "s.csv")]),
             r"s\.csv\.json: is a folder")


def test_an_os_error_while_writing_is_one_line_naming_the_file(tmp_path, monkeypatch):
    """A full disk (ENOSPC) while a recording is written: exit 2, the file and the reason, no traceback."""
    import errno

    from llrr.simulation import recording

    def full(self, path):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(path))

    from llrr.simulation import load_scenario, simulate

    tiny = simulate(load_scenario("squat").with_overrides(duration=0.5))
    monkeypatch.setattr(recording.Recording, "save", full)
    monkeypatch.setattr("llrr.simulation.simulate", lambda sc, **kw: tiny)
    _refused(runner.invoke(app, ["simulate", "--exercise", "squat", "--out", str(tmp_path / "s.csv")]),
             r"s\.csv: No space left on device")
