"""Sweeps on dask.distributed (issue 16): the planned jobs cover run_scene, metrics.csv is the same
in-process, on local:1, on local:2 and after a worker is killed mid-sweep, two workers racing on one key
leave one intact entry, and bad input in a task fails the sweep with its one line."""
from __future__ import annotations

import csv
import dataclasses
import os
import signal
import threading
import time

import pytest

from harness.experiments.config import CSV_COLUMNS, ReproduceConfig
from prt.errors import InputError
from prt.scene.model import default_scene

pytestmark = pytest.mark.mitsuba

#: metrics.csv columns that are wall times (everything else must match to the last digit)
TIMING_COLUMNS = {"precompute_s", "relight_ms", "render_s"}


def _cfg(cache, **kw):
    base = dict(quick=True, R=8, width=32, spp=8, experiments="fig2", criteria="paper", cache_dir=os.fspath(cache))
    return ReproduceConfig(**{**base, **kw}).resolved()


def _metrics(runs, path) -> list:
    """metrics.csv of ``runs`` as written by the report, read back without the timing columns."""
    from harness.report.report import write_csv

    write_csv(path, [r for run in runs for r in run.rows], CSV_COLUMNS)
    with open(path, newline="") as f:
        return [{k: v for k, v in row.items() if k not in TIMING_COLUMNS} for row in csv.DictReader(f)]


@pytest.fixture(scope="module")
def in_process(tmp_path_factory, mitsuba_variant):
    """metrics.csv rows of the tiny scene run in-process on a fresh cache (today's code path)."""
    from harness.sweep.drive import run_cells

    d = tmp_path_factory.mktemp("inproc")
    runs = run_cells([(default_scene(), _cfg(d / "cache"))], "in-process")
    return _metrics(runs, d / "metrics.csv")


def test_planned_jobs_leave_run_scene_nothing_to_compute(tmp_path, mitsuba_variant):
    """After every planned job ran, run_scene renders no reference and computes no transfer, and no mesh
    but the equal-quality search's bisection steps (which budgets they are depends on the ladder's
    evaluations: the client runs them): the plan covers Fig. 2, Fig. 3's ladder, the sweep and the
    relighting experiment (with its family mesh)."""
    from harness.experiments.plan import planned_jobs, run_job
    from harness.experiments.run import SceneRun, run_scene
    from harness.mitsuba import reference

    cfg = _cfg(tmp_path, R=4, width=16, spp=4, experiments="fig2,fig3,sweep,relighting",
               criteria="lighting", sweep_sides="21,41", families="20:3")
    run = SceneRun(default_scene(), cfg)
    jobs = planned_jobs(run, mitsuba_variant[1])
    assert {j.kind for j in jobs} == {"reference", "transfer", "mesh"}
    assert len({(j.kind, j.key) for j in jobs}) == len(jobs)  # each once
    done = [run_job(SceneRun(default_scene(), cfg), j) for j in jobs]
    assert all(d["computed"] for d in done)
    again = [run_job(run, j) for j in jobs]  # a task whose key is cached does nothing
    assert not any(d["computed"] or d["renders"] or d["rays"] for d in again)
    n0 = reference.render_count()
    out = run_scene(default_scene(), cfg)
    ladder = len(out.fig3["ladder"])
    bisection = {(c, n) for (c, _), res in out.fig3["search"].items() for n, _ in res.trail[ladder:]}
    assert out.work["variants"] == len(bisection)
    assert out.work["references"] == 0 and "transfers" not in out.work
    assert reference.render_count() == n0
    assert {r["experiment"] for r in out.rows} == {"fig2", "fig3", "fig3_search", "sweep", "relighting"}


def test_reference_killed_mid_chain_renders_the_rest(tmp_path, mitsuba_variant):
    """A worker killed after a reference's first renders (first seed, second seed, AOVs) but before the renders
    its noise asks for at raised spp leaves no completion mark: the reference job is not cached, its rerun
    renders the rest, and run_scene then renders nothing (the tiny scene's noise does raise its spp)."""
    from harness.experiments.plan import is_cached, planned_jobs, reference_done_path, run_job
    from harness.experiments.run import SECOND_SEED_OFFSET, SceneRun, run_scene
    from harness.mitsuba.frame import reference_frame
    from harness.mitsuba.reference import cache_key

    cfg = _cfg(tmp_path / "cache")
    run = SceneRun(default_scene(), cfg)
    job = next(j for j in planned_jobs(run, mitsuba_variant[1]) if j.kind == "reference")
    assert run_job(SceneRun(default_scene(), cfg), job)["computed"]
    assert is_cached(run, job)
    env, variant = job.args
    sc = dataclasses.replace(run.scene, environment=env)
    second = cache_key(sc, run._spp(env), cfg.seed + SECOND_SEED_OFFSET, variant, frame=reference_frame(env))
    aov = cache_key(sc, 1, 0, variant, "aov")
    keep = {f"{job.key}.exr", f"{job.key}.json", f"{second}.exr", f"{second}.json", f"{aov}.aov.npz"}
    root = os.path.dirname(reference_done_path(run, job))
    gone = [f for f in os.listdir(root) if f not in keep]
    for f in gone:  # what a kill after the first renders would not have written
        os.remove(os.path.join(root, f))
    assert f"{job.key}.done" in gone and any(f.endswith(".exr") for f in gone)  # the chain did go on
    assert not is_cached(run, job)
    again = run_job(SceneRun(default_scene(), cfg), job)
    assert again["computed"] and again["renders"] > 0 and is_cached(run, job)
    assert run_scene(default_scene(), cfg).work["references"] == 0


@pytest.mark.parametrize("scheduler", ["local:1", "local:2", "tcp"])
def test_metrics_identical_on_a_cluster(tmp_path, in_process, scheduler):
    """local:1, local:2 and an existing scheduler (``tcp``: a cluster started apart, as ``dask scheduler``
    and ``dask worker`` would, its address given) give metrics.csv of in-process, every column but timings."""
    from contextlib import ExitStack

    from harness.sweep.drive import run_cells

    logs = []
    with ExitStack() as stack:
        if scheduler == "tcp":
            from distributed import LocalCluster

            cluster = stack.enter_context(LocalCluster(n_workers=1, threads_per_worker=1, processes=True,
                                                       dashboard_address=None, silence_logs=50))
            scheduler = cluster.scheduler_address
            assert scheduler.startswith("tcp://")
        runs = run_cells([(default_scene(), _cfg(tmp_path / "cache"))], scheduler, log=logs.append)
    assert runs[0].work["variants"] == 0 and runs[0].work["references"] == 0  # the graph did the work
    assert any(s.startswith("sweep graph: 4 jobs, 0 cached before, 4 run as tasks") for s in logs)
    if scheduler.startswith("local"):
        assert any(s.startswith("dask dashboard: http") for s in logs)
    assert _metrics(runs, tmp_path / "metrics.csv") == in_process


def _counts_in_a_task():
    from harness.sweep.scheduler import task_threads, thread_counts

    task_threads()
    return thread_counts()


def test_killed_worker_loses_no_row(tmp_path, in_process):
    """A worker process killed (SIGKILL) while it runs a task: the task reruns, the sweep finishes with the
    same metrics.csv."""
    from harness.experiments.run import run_scene
    from harness.mitsuba.variant import setup_mitsuba
    from harness.sweep.graph import run_graph
    from harness.sweep.scheduler import SchedulerSpec, open_client

    cfg = _cfg(tmp_path / "cache")
    variant = setup_mitsuba()[1]
    killed = {}
    with open_client(SchedulerSpec("local", workers=2), variant, threads_per_worker=1, dashboard=False) as client:
        # each worker's ray caster, numba and drjit use its one thread, not the machine's cores
        counts = client.run(_counts_in_a_task)
        assert all(c == {"PRT_THREADS": "1", "default_threads": 1, "numba": 1, "drjit": 1} for c in counts.values())
        assert client.submit(_counts_in_a_task, pure=False).result()["numba"] == 1
        pids = client.run(os.getpid)
        out = {}
        t = threading.Thread(target=lambda: out.update(g=run_graph(client, [(default_scene(), cfg)], variant,
                                                                   progress=False)))
        t.start()
        deadline = time.monotonic() + 60
        while not killed and time.monotonic() < deadline and t.is_alive():
            busy = [w for w, keys in client.processing().items() if keys and "mesh" in " ".join(map(str, keys))]
            if busy:
                killed[busy[0]] = pids[busy[0]]
                time.sleep(0.3)  # well inside the task (a mesh at R = 8 takes seconds)
                os.kill(pids[busy[0]], signal.SIGKILL)
            time.sleep(0.05)
        t.join(120)
    assert killed, "no mesh task was seen running: nothing was killed"
    g = out["g"]
    assert len(g.summaries) == g.planned - g.cached  # every task finished once
    run = run_scene(default_scene(), cfg)
    assert run.work["variants"] == 0 and run.work["references"] == 0
    assert _metrics([run], tmp_path / "metrics.csv") == in_process


def _race(payload, job, me, other):
    """A task that waits until its twin has started, then runs ``job`` (both find the cache empty)."""
    from distributed import Event

    from harness.sweep.graph import execute_job

    Event(me).set()
    assert Event(other).wait(60)
    return execute_job(payload, job)


def test_two_workers_racing_on_one_key_leave_one_intact_entry(tmp_path, mitsuba_variant):
    from distributed import Client, LocalCluster

    from harness.cache import TransferCache
    from harness.experiments.plan import planned_jobs
    from harness.experiments.run import SceneRun
    from harness.sweep.graph import cell_key, worker_config

    cfg = worker_config(_cfg(tmp_path / "cache"))
    run = SceneRun(default_scene(), cfg)
    job = next(j for j in planned_jobs(run, mitsuba_variant[1]) if j.kind == "mesh" and j.args[0].method == "adaptive")
    payload = (cell_key(run.scene, cfg), run.scene, cfg)
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None,
                      silence_logs=50) as cluster, Client(cluster) as client:
        a, b = sorted(client.scheduler_info()["workers"])
        fa = client.submit(_race, payload, job, "race-a", "race-b", workers=[a], pure=False)
        fb = client.submit(_race, payload, job, "race-b", "race-a", workers=[b], pure=False)
        ra, rb = fa.result(timeout=120), fb.result(timeout=120)
    assert ra["computed"] and rb["computed"]  # both really computed it
    cache = TransferCache(os.path.join(cfg.cache_dir, "transfer"))
    assert [p.name for p in cache.entries()] == [f"{job.key}.refined.npz"]
    assert not [p for p in cache.root.iterdir() if p.name.startswith(".tmp-")]
    pos, _, _, T, _ = cache.get_refined(job.key)
    assert len(pos) == T.n == job.args[0].vertices


def test_bad_input_in_a_task_fails_the_sweep_with_one_line(tmp_path, capfd, mitsuba_variant):
    """A camera Mitsuba refuses (the planning in the client does not look at the fov) fails its reference
    task; the sweep raises that InputError, one line, and prints no traceback."""
    import dataclasses

    from harness.sweep.drive import run_cells

    s = default_scene()
    s = dataclasses.replace(s, camera=dataclasses.replace(s.camera, fov=190.0))
    with pytest.raises(InputError) as e:
        run_cells([(s, _cfg(tmp_path / "cache"))], "local:1", log=lambda _: None)
    assert "camera.fov" in str(e.value) and "\n" not in str(e.value)
    assert "Traceback" not in capfd.readouterr().err


def test_scheduler_option_bad_input():
    from harness.sweep.scheduler import parse_scheduler

    assert parse_scheduler("local:3").workers == 3
    assert parse_scheduler("tcp://10.0.0.5:8786").address == "tcp://10.0.0.5:8786"
    for bad in ("local:0", "local:x", "tcp://host", "mpi://x:1", "local"):
        with pytest.raises(InputError, match="--scheduler"):
            parse_scheduler(bad)


def test_reference_tasks_ask_for_a_gpu_only_where_a_worker_has_one():
    from distributed import Client, LocalCluster

    from harness.experiments.plan import Job
    from harness.sweep.graph import task_resources
    from harness.sweep.scheduler import has_gpu_workers

    ref, mesh = Job("reference", "k", "reference", ()), Job("mesh", "k", "fig2", ())
    assert task_resources(ref, gpu=True) == {"GPU": 1}
    assert task_resources(ref, gpu=False) is None and task_resources(mesh, gpu=True) is None
    for resources, expect in (({"GPU": 1}, True), ({}, False)):
        with LocalCluster(n_workers=1, threads_per_worker=1, processes=False, dashboard_address=None,
                          resources=resources, silence_logs=50) as cluster, Client(cluster) as client:
            assert has_gpu_workers(client) is expect
