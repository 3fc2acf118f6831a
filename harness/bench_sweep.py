"""``prt-harness bench --sweep``: a sweep's throughput on local:2 against local:1 (issue 16).

Both clusters are started in the same run, one after the other (never at once: they would share the
cores), each with one thread per worker; the start-up (processes, imports, the worker plugin) and a
warm-up task on every worker (numba kernels compiled, the ray caster built) are timed and printed
apart from the measurement. Measured on each:

* the same ``n`` independent meshes of the built-in scene's receiver (uniform and adaptive budgets,
  each a graph task with its own key), on an empty cache: wall time and meshes per second; the goal
  is local:2 at >= 1.7 x local:1;
* the scheduler's overhead per task: ``NOOP_TASKS`` no-op tasks submitted at once, wall time / count
  (the goal: <= 50 ms), and one task's round trip (submit, wait), the latency a task can't avoid.

The two clusters alternate ``rounds`` times (local:1, local:2, local:1, ...) and each figure is the best
of its rounds, so load from other users of the machine falls on both. The last line is ``key=value``.
"""
from __future__ import annotations

import os
import tempfile
import time

#: no-op tasks of the overhead measurement
NOOP_TASKS = 200

#: cube-map resolution of the benchmark's meshes (a mesh takes about a second on one core)
BENCH_R = 32


def _noop(x):
    return x


def _timed(payload, job) -> dict:
    """:func:`harness.sweep.graph.execute_job` with the worker process's CPU seconds during it."""
    from harness.sweep.graph import execute_job

    c0 = time.process_time()
    out = execute_job(payload, job)
    return {**out, "cpu_s": time.process_time() - c0}


def bench_jobs(cache_dir: str, n: int):
    """``(cells, jobs)``: ``n`` distinct mesh jobs of the built-in scene at R = :data:`BENCH_R`."""
    from harness.experiments.config import ReproduceConfig
    from harness.experiments.plan import mesh_job
    from harness.experiments.run import SceneRun
    from harness.sweep.graph import worker_config
    from prt.scene.model import default_scene

    cfg = worker_config(ReproduceConfig(quick=True, R=BENCH_R, width=32, cache_dir=cache_dir).resolved())
    run = SceneRun(default_scene(), cfg)
    sides = [41 + 8 * i for i in range((n + 1) // 2)]
    jobs = [mesh_job(run, "bench", "uniform", "-", s * s) for s in sides]
    jobs += [mesh_job(run, "bench", "adaptive", "paper", s * s + 37) for s in sides]
    return run, jobs[:n]


def _time_graph(client, run, jobs) -> tuple:
    """``(wall seconds, CPU seconds of the tasks)`` of ``jobs`` submitted at once."""
    from distributed import wait

    from harness.sweep.graph import cell_key, task_key

    payload = client.scatter((cell_key(run.scene, run.cfg), run.scene, run.cfg), broadcast=True)
    t0 = time.perf_counter()
    fs = [client.submit(_timed, payload, j, key=task_key(j) + f"-{os.path.basename(run.cfg.cache_dir)}",
                        pure=False) for j in jobs]
    wait(fs)
    dt = time.perf_counter() - t0
    res = client.gather(fs)
    assert all(r["computed"] for r in res)
    return dt, sum(r["cpu_s"] for r in res)


def _overhead(client) -> tuple:
    from distributed import wait

    t0 = time.perf_counter()
    fs = client.map(_noop, range(NOOP_TASKS), pure=False)
    wait(fs)
    per = (time.perf_counter() - t0) / NOOP_TASKS
    rts = []
    for i in range(20):
        t0 = time.perf_counter()
        client.submit(_noop, i, pure=False).result()
        rts.append(time.perf_counter() - t0)
    return per, min(rts)


def _warm(client, root: str) -> float:
    """A small mesh on every worker (kernels compiled, Mitsuba loaded by the plugin): seconds."""
    from harness.sweep.graph import cell_key, execute_job

    t0 = time.perf_counter()
    fs = []
    for i, w in enumerate(sorted(client.scheduler_info()["workers"])):
        run, jobs = bench_jobs(os.path.join(root, f"warm{i}"), 2)
        fs.append(client.submit(execute_job, (cell_key(run.scene, run.cfg), run.scene, run.cfg), jobs[1],
                                workers=[w], pure=False))
    client.gather(fs)
    return time.perf_counter() - t0


def bench_sweep(n: int = 8, rounds: int = 2, log=print) -> dict:
    """The figures of the module docstring for ``n`` meshes; returns them (and prints them)."""
    from harness.mitsuba.variant import setup_mitsuba
    from harness.sweep.scheduler import SchedulerSpec, open_client, usable_cores

    _, variant = setup_mitsuba()
    log(f"prt-harness bench --sweep: {n} independent meshes (built-in scene, R = {BENCH_R}), {usable_cores()} "
        f"cores, local:1 (1 worker x 1 thread) vs local:2 (2 workers x 1 thread), best of {rounds} alternating rounds")
    best = {1: {"wall": float("inf")}, 2: {"wall": float("inf")}}
    with tempfile.TemporaryDirectory(prefix="prt-bench-sweep-") as root:
        for r in range(rounds):
            for workers in (1, 2):
                t0 = time.perf_counter()
                with open_client(SchedulerSpec("local", workers=workers), variant, threads_per_worker=1,
                                 dashboard=False) as client:
                    client.wait_for_workers(workers)
                    start = time.perf_counter() - t0
                    warm = _warm(client, os.path.join(root, f"r{r}w{workers}"))
                    run, jobs = bench_jobs(os.path.join(root, f"r{r}w{workers}", "cache"), n)
                    wall, cpu = _time_graph(client, run, jobs)
                    per, rt = _overhead(client)
                b = best[workers]
                log(f"  round {r + 1} local:{workers}: start-up {start:.1f} s, warm-up {warm:.1f} s (printed apart); "
                    f"{n} meshes in {wall:.2f} s ({n / wall:.2f} meshes/s; tasks' CPU {cpu:.1f} s, {cpu / wall:.2f} cores "
                    f"busy); no-op tasks {1e3 * per:.1f} ms each, "
                    f"round trip {1e3 * rt:.1f} ms")
                if wall < b["wall"]:
                    b.update(wall=wall, cores=cpu / wall)
                b["per_task_ms"] = min(b.get("per_task_ms", float("inf")), 1e3 * per)
                b["round_trip_ms"] = min(b.get("round_trip_ms", float("inf")), 1e3 * rt)
                b["startup_s"] = min(b.get("startup_s", float("inf")), start)
    ratio = best[1]["wall"] / best[2]["wall"]
    over = max(best[1]["per_task_ms"], best[2]["per_task_ms"])
    log(f"throughput local:2 / local:1: {ratio:.2f} x (goal >= 1.7; {n / best[2]['wall']:.2f} vs "
        f"{n / best[1]['wall']:.2f} meshes/s)")
    log(f"cores kept busy by the tasks (their CPU seconds / wall, in the best rounds): local:1 "
        f"{best[1]['cores']:.2f}, local:2 {best[2]['cores']:.2f} (on a machine shared with other work the ratio "
        f"above is bounded by the cores left to us; this one says whether the workers ran in parallel)")
    log(f"scheduler overhead per task: {over:.1f} ms (goal <= 50 ms; no-op tasks, the worse of the two clusters); "
        f"round trip {max(best[1]['round_trip_ms'], best[2]['round_trip_ms']):.1f} ms")
    out = {"sweep_throughput_ratio": round(ratio, 3), "sweep_overhead_ms": round(over, 2),
           "sweep_local1_s": round(best[1]["wall"], 3), "sweep_local2_s": round(best[2]["wall"], 3),
           "sweep_startup1_s": round(best[1]["startup_s"], 2), "sweep_startup2_s": round(best[2]["startup_s"], 2),
           "sweep_cores1": round(best[1]["cores"], 2), "sweep_cores2": round(best[2]["cores"], 2)}
    log(" ".join(f"{k}={v}" for k, v in out.items()))
    return out
