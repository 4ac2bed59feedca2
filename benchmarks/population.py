"""Population study benchmark (docs/benchmarks.md, "Population studies").

    python benchmarks/population.py single [N]      # (a) N subjects (default 10), every method: CPU s of one core each
    python benchmarks/population.py speedup [N]     # (c) N subjects (default 40) on 1 and on 2 workers
    python benchmarks/population.py full [N]        # (b) N subjects (default 200) on 2 workers, wall time

All with the default configuration (llrr/scenarios/population.toml: requirement experiments on, 3-repetition
squat, 30 s calibration); ``--no-requirements`` measures the calibration, squat and leg press only.
(a) times subjects 1..N in this process (``time.process_time``, one thread: the subject's cost on one core), then
again inside the worker of a one-worker cluster made as ``llrr population`` makes its own
(``population.local_cluster``: the same worker settings and warm-up; the worker's process time includes Dask's
own threads, ``thread_s`` is the task's thread alone).
Prints one JSON object.
"""

import json
import os
import statistics
import sys
import tempfile
import time

from llrr.experiments import population as pop


def _cfg(requirements: bool):
    cfg = pop.load_population_config()
    d = cfg.model_dump()
    d["exercises"]["requirements"] = requirements
    d["exercises"]["reference"] = False  # the report's single-subject comparison is not part of the cost
    return pop.PopulationConfig.from_dict(d)


def _timed_subject(cfg, i):
    t0, th0 = time.process_time(), time.thread_time()
    df = pop.run_subject(cfg, i)
    cpu, thread = time.process_time() - t0, time.thread_time() - th0
    assert (df["status"] == "ok").all(), df["reason"].iloc[0]
    return cpu, sorted(set(df["method"])), thread


def single(cfg, n: int = 10) -> dict:
    """Subjects 1..N timed in this process (the subject's cost on one core) and in a one-worker cluster."""
    pop.warm_up()
    _timed_subject(cfg, 0)  # warm-up: everything loaded once
    here = [_timed_subject(cfg, i)[0] for i in range(1, n + 1)]
    out = {"in_process": {"what": "run_subject in this process (one thread), after warm-up; subjects 1..N",
                          "cpu_s_per_subject": [round(c, 3) for c in here], "cpu_s_mean": statistics.mean(here),
                          "cpu_s_median": statistics.median(here), "cpu_s_max": max(here)}}
    out["in_worker"] = _in_worker(cfg, n)
    return out


def _in_worker(cfg, n: int) -> dict:
    from dask.distributed import Client

    with pop.local_cluster(1) as cluster, Client(cluster) as client:
        client.register_plugin(pop.WarmUpPlugin())
        client.submit(_timed_subject, cfg, 0, pure=False).result()  # warm-up: everything loaded once
        res = [client.submit(_timed_subject, cfg, i, pure=False).result() for i in range(1, n + 1)]
    cpu = [c for c, _, _ in res]
    thread = [t for _, _, t in res]
    return {"what": "run_subject (one subject, every method, metrics and checks) in a worker of "
                    "population.local_cluster(1), after warm-up; subjects 1..N; cpu_s: the worker process "
                    "(Dask's own threads included), thread_s: the task's thread alone",
            "methods": res[0][1], "cpu_s_per_subject": [round(c, 3) for c in cpu],
            "cpu_s_mean": statistics.mean(cpu), "cpu_s_median": statistics.median(cpu), "cpu_s_max": max(cpu),
            "thread_s_per_subject": [round(t, 3) for t in thread], "thread_s_mean": statistics.mean(thread)}


def sweep(cfg, n: int, workers: int) -> dict:
    cfg = cfg.with_overrides(subjects=n)
    with tempfile.TemporaryDirectory() as d:
        t0 = time.perf_counter()
        run = pop.run_population(cfg, os.path.join(d, "pop"), workers=workers, report=False)
        wall = time.perf_counter() - t0
    return {"subjects": n, "workers": workers, "wall_s_total": wall, "wall_s_sweep": run.wall_s,
            "failed": len(run.failed)}


if __name__ == "__main__":
    args = [a for a in sys.argv[1:] if not a.startswith("--")]
    cfg = _cfg("--no-requirements" not in sys.argv)
    what = args[0] if args else "single"
    out = {"requirements": cfg.exercises.requirements, "cores": os.cpu_count()}
    if what == "single":
        out["single"] = single(cfg, int(args[1]) if len(args) > 1 else 10)
    elif what == "speedup":
        n = int(args[1]) if len(args) > 1 else 40
        one, two = sweep(cfg, n, 1), sweep(cfg, n, 2)
        out.update({"one_worker": one, "two_workers": two, "speedup": one["wall_s_total"] / two["wall_s_total"]})
    elif what == "full":
        n = int(args[1]) if len(args) > 1 else 200
        out["full"] = sweep(cfg, n, 2)
    print(json.dumps(out, indent=1))
