"""A sweep's cached jobs as one dask.distributed task graph (issue 16).

:func:`run_graph` takes the sweep's cells (one ``(scene, ReproduceConfig)`` each, what
:func:`harness.experiments.run.run_scene` would run), lists every cell's jobs
(:func:`harness.experiments.plan.planned_jobs`), drops those whose key is already in the cache
(the client looks for the entry's file; the task checks again, reading it back, since another worker
may have written it since),
merges the ones that share a key across cells (the cache is the single source of truth: one key, one
task) and runs the rest on the client's cluster, with their dependencies. Tasks return a small summary
(kind, key, computed, rays, renders): every result lives in the cache directory, which the client's
run_scene then reads.

A worker that dies mid-task loses nothing: the scheduler reruns its tasks elsewhere, and a task writes
its cache entry atomically (a temporary file renamed over the final name), so a rerun or two workers
racing on one key leave one intact entry. A task that fails by bad input (:class:`prt.errors.InputError`)
fails the sweep with that one line.
"""
from __future__ import annotations

import dataclasses
import os
import time
from typing import NamedTuple

#: task key prefix (the dashboard groups tasks by it)
TASK_PREFIX = "prt"


class GraphResult(NamedTuple):
    """What :func:`run_graph` did."""

    planned: int
    """distinct jobs of the sweep"""
    cached: int
    """of those, already in the cache before the graph ran"""
    summaries: list
    """one per task run: {"kind", "key", "computed", "rays", "renders"}"""
    seconds: float


def task_key(job) -> str:
    """The dask key of a job: its kind and its content-hash cache key."""
    return f"{TASK_PREFIX}-{job.kind}-{job.key}"


def task_resources(job, *, gpu: bool):
    """The dask resources of ``job``'s task: a Mitsuba reference asks for one ``GPU`` when some worker
    advertises GPUs (``gpu``), else nothing (it runs on any worker, unannotated)."""
    return {"GPU": 1} if gpu and job.kind == "reference" else None


def worker_config(cfg):
    """``cfg`` as a worker needs it: the cache directory made absolute (a worker's working directory is
    not the client's)."""
    return dataclasses.replace(cfg, cache_dir=os.path.abspath(cfg.cache_dir))


#: SceneRuns a worker process built, by payload key (building one precomputes nothing, but it costs
#: tens of ms; the results of a task never depend on it: every job reads and writes the cache only)
_RUNS: dict = {}


def _scene_run(payload):
    from harness.experiments.run import SceneRun

    key, scene, cfg = payload
    run = _RUNS.get(key)
    if run is None:
        if len(_RUNS) > 8:
            _RUNS.clear()
        run = _RUNS[key] = SceneRun(scene, cfg)
    return run


def execute_job(payload, job, *deps) -> dict:
    """The task: ``job`` (:class:`harness.experiments.plan.Job`) of the cell ``payload`` =
    ``(cell key, scene, ReproduceConfig)``, with numba's threads set to the worker's count. ``deps``:
    the summaries of the jobs it depends on (their results are in the cache).

    Bad input (:class:`prt.errors.InputError`) comes back as ``{"input_error": message}`` rather than
    as a failed task, so that no worker logs a traceback for it; :func:`run_graph` raises it in the
    client. Any other exception fails the task as usual (a bug: its traceback is wanted)."""
    from harness.experiments.plan import run_job
    from harness.sweep.scheduler import task_threads
    from prt.errors import InputError

    task_threads()
    try:
        return run_job(_scene_run(payload), job)
    except InputError as exc:
        return {"kind": job.kind, "key": job.key, "input_error": str(exc)}


def cell_key(scene, cfg) -> str:
    """A short content key of one cell (scene content and settings): what its payload is scattered as."""
    import hashlib

    return hashlib.sha256(repr((scene.key(), sorted(dataclasses.asdict(cfg).items()))).encode()).hexdigest()[:16]


def plan_cells(cells, variant):
    """``[(payload, Job), ...]`` of every distinct job of ``cells`` (first cell wins a shared key), with the
    number of jobs already cached: ``(todo, planned, cached)``."""
    from harness.experiments.plan import is_cached, planned_jobs
    from harness.experiments.run import SceneRun

    seen, todo, cached = set(), [], 0
    for scene, cfg in cells:
        cfg = worker_config(cfg.resolved())
        run = SceneRun(scene, cfg)
        payload = (cell_key(run.scene, cfg), run.scene, cfg)
        for job in planned_jobs(run, variant):
            k = task_key(job)
            if k in seen:
                continue
            seen.add(k)
            if is_cached(run, job, thorough=False):  # the task reads the entry back
                cached += 1
            else:
                todo.append((payload, job))
    return todo, len(seen), cached


def run_graph(client, cells, variant, *, progress=True) -> GraphResult:
    """Run every uncached job of ``cells`` (``[(scene, ReproduceConfig), ...]``) on ``client``'s cluster
    and wait for them all; one tqdm bar over the graph (completed / total, the current stage).
    Raises the first task's InputError as it is (one line at the CLI)."""
    from distributed import as_completed
    from tqdm.auto import tqdm

    from harness.sweep.scheduler import has_gpu_workers
    from prt.errors import InputError

    t0 = time.perf_counter()
    todo, planned, cached = plan_cells(cells, variant)
    gpu = has_gpu_workers(client)
    payloads, futures, stage_of = {}, {}, {}
    for payload, job in todo:
        if payload[0] not in payloads:
            payloads[payload[0]] = client.scatter(payload, broadcast=False)
        deps = [futures[k] for k in (f"{TASK_PREFIX}-{kind}-{key}" for kind, key in job.deps) if k in futures]
        f = client.submit(execute_job, payloads[payload[0]], job, *deps, key=task_key(job),
                          resources=task_resources(job, gpu=gpu),
                          pure=False)
        futures[task_key(job)] = f
        stage_of[f.key] = job.stage
    summaries = []
    order = list(futures.values())
    bar = tqdm(total=len(order), desc="sweep graph", unit="task", disable=not progress)
    done, first = set(), 0  # order[first] is the first task not done (its stage is the bar's)
    try:
        bar.set_postfix_str(stage_of[order[0].key] if order else "nothing to run")
        for f in as_completed(order):
            s = f.result()  # a task's exception is raised here
            if "input_error" in s:
                raise InputError(s["input_error"])
            summaries.append(s)
            done.add(f.key)
            bar.update(1)
            while first < len(order) and order[first].key in done:
                first += 1
            bar.set_postfix_str(stage_of[order[first].key] if first < len(order) else "done")
    except BaseException:
        client.cancel(order)
        raise
    finally:
        bar.close()
    return GraphResult(planned, cached, summaries, time.perf_counter() - t0)
