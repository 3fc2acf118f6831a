"""Where a sweep's tasks run: ``--scheduler in-process | local:N | tcp://HOST:PORT`` (issue 16).

* ``in-process`` (the default): no cluster; run_scene runs every job itself, as it always has;
* ``local:N``: a :class:`distributed.LocalCluster` of N worker processes on this machine, each with
  ``cores // N`` threads (at least 1), so N x threads = cores;
* ``tcp://HOST:PORT``: an existing ``dask scheduler`` (workers started with ``dask worker
  tcp://HOST:PORT --nthreads T``); the cache directory must then be on storage every worker sees.

Every worker gets :class:`SweepWorkerPlugin`: it fixes the Mitsuba variant the client chose (part of a
reference's cache key) and makes the ray caster (``PRT_THREADS``), numba and drjit use the worker's own
thread count, never all cores per worker. Nothing happens at import.
"""
from __future__ import annotations

import os
import re
from contextlib import contextmanager
from dataclasses import dataclass

from prt.errors import InputError

#: the default ``--scheduler``
IN_PROCESS = "in-process"

#: what ``--scheduler`` accepts (for help texts and the error line)
SCHEDULER_HELP = ("where the jobs run: 'in-process' (default, no cluster), 'local:N' (a LocalCluster of N worker "
                  "processes, cores // N threads each) or 'tcp://HOST:PORT' (an existing dask scheduler; --cache-dir "
                  "must be on storage every worker sees)")


@dataclass(frozen=True)
class SchedulerSpec:
    """A parsed ``--scheduler``."""

    kind: str
    """"in-process", "local" or "tcp" """
    workers: int = 0
    """local: worker processes"""
    address: str = ""
    """tcp: the scheduler's address"""


def usable_cores() -> int:
    """Cores this process may run on (its CPU affinity, else os.cpu_count())."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # pragma: no cover - not Linux
        return max(1, os.cpu_count() or 1)


def parse_scheduler(text, what: str = "--scheduler") -> SchedulerSpec:
    """``text`` as a :class:`SchedulerSpec`; anything else is an InputError naming ``what``."""
    t = str(text or IN_PROCESS).strip()
    if t == IN_PROCESS:
        return SchedulerSpec(IN_PROCESS)
    m = re.fullmatch(r"local:(\d+)", t)
    if m:
        n = int(m.group(1))
        if not 1 <= n <= 1024:
            raise InputError(f"{what}: local:N needs 1 <= N <= 1024 worker processes, got {t!r}")
        return SchedulerSpec("local", workers=n)
    if re.fullmatch(r"tcp://[A-Za-z0-9.\-\[\]:]+:\d{1,5}", t):
        return SchedulerSpec("tcp", address=t)
    raise InputError(f"{what}: expected 'in-process', 'local:N' or 'tcp://HOST:PORT', got {t!r}")


def worker_env(threads: int) -> dict:
    """Environment of a worker process with ``threads`` threads: PRT's ray caster, numba and the BLAS
    pools sized to it (read at the worker's start, before any of them is imported)."""
    n = str(max(1, int(threads)))
    return {"PRT_THREADS": n, "NUMBA_NUM_THREADS": n, "OMP_NUM_THREADS": n, "OPENBLAS_NUM_THREADS": n,
            "MKL_NUM_THREADS": n}


def _plugin_class():
    from distributed import WorkerPlugin

    class SweepWorkerPlugin(WorkerPlugin):
        """Fix the sweep's Mitsuba variant and the worker's thread counts (runs once per worker, and
        again on a worker that restarts)."""

        name = "prt-sweep"

        def __init__(self, variant: str):
            self.variant = variant

        def setup(self, worker):
            threads_setup(worker.state.nthreads, self.variant)

    return SweepWorkerPlugin


def threads_setup(threads: int, variant: str | None) -> None:
    """In a worker: ``PRT_THREADS`` (read by :func:`prt.geometry.raytrace.default_threads`), numba's
    and drjit's thread counts set to ``threads``; the Mitsuba variant fixed to ``variant``."""
    os.environ.update({k: v for k, v in worker_env(threads).items() if k == "PRT_THREADS"})
    if variant:
        os.environ["PRT_MITSUBA_VARIANT"] = variant
        from harness.mitsuba.variant import setup_mitsuba

        setup_mitsuba(prefer=variant, verbose=False)
        import drjit as dr

        dr.set_thread_count(int(threads))
    numba_threads(threads)


def task_threads() -> int:
    """In a task: numba's thread count for this thread set to the worker's thread count (numba's
    setting is per thread). Returns that count (0: not in a dask worker, nothing set)."""
    try:
        from distributed import get_worker

        n = int(get_worker().state.nthreads)
    except (ImportError, ValueError):
        return 0
    numba_threads(n)
    return n


def thread_counts() -> dict:
    """What this process's PRT work would use: ``{"PRT_THREADS", "default_threads", "numba", "drjit"}``
    (a diagnostic the tests run inside a task)."""
    import numba

    from prt.geometry.raytrace import default_threads

    out = {"PRT_THREADS": os.environ.get("PRT_THREADS"), "default_threads": default_threads(),
           "numba": numba.get_num_threads(), "drjit": None}
    import sys

    if "drjit" in sys.modules:
        out["drjit"] = int(sys.modules["drjit"].thread_count())
    return out


def numba_threads(threads: int) -> None:
    """numba's thread count for the calling thread (numba's setting is per thread: each task sets it)."""
    try:
        import numba
    except ImportError:  # pragma: no cover - numba is a dependency
        return
    numba.set_num_threads(max(1, min(int(threads), numba.config.NUMBA_NUM_THREADS)))


@contextmanager
def open_client(spec: SchedulerSpec, variant: str, *, threads_per_worker: int | None = None,
                dashboard: bool = True, log=print):
    """A :class:`distributed.Client` on ``spec`` (None for in-process) with the sweep's worker plugin;
    the local cluster (if any) is closed on exit. Prints the dashboard link when there is one."""
    if spec.kind == IN_PROCESS:
        yield None
        return
    import logging

    from distributed import Client, LocalCluster

    plugin = _plugin_class()(variant)
    cluster = None
    try:
        if spec.kind == "local":
            tpw = threads_per_worker or max(1, usable_cores() // spec.workers)
            # workers log at CRITICAL only: a failed task reaches the client through its future (bad input
            # as one line), and a worker's heartbeat racing the scheduler's shutdown is not an error
            cluster = LocalCluster(n_workers=spec.workers, threads_per_worker=tpw, processes=True,
                                   dashboard_address=":0" if dashboard else None, silence_logs=logging.CRITICAL,
                                   env=worker_env(tpw))
            client = Client(cluster)
        else:
            try:
                client = Client(spec.address, timeout="20s")
            except OSError as exc:
                raise InputError(f"--scheduler: no dask scheduler answers at {spec.address} ({exc})") from None
        client.register_plugin(plugin)
        if dashboard and client.dashboard_link and log:
            log(f"dask dashboard: {client.dashboard_link}")
        try:
            yield client
        finally:
            with _quiet("distributed"):
                client.close()
    finally:
        if cluster is not None:
            with _quiet("distributed"):  # the shutdown's connection races are logged with tracebacks
                cluster.close()


@contextmanager
def _quiet(logger: str):
    """This process's ``logger`` (and its children) at CRITICAL for the duration."""
    import logging

    lg = logging.getLogger(logger)
    level = lg.level
    lg.setLevel(logging.CRITICAL)
    try:
        yield
    finally:
        lg.setLevel(level)


def has_gpu_workers(client) -> bool:
    """True when some worker advertises a ``GPU`` resource (``dask worker --resources GPU=1``)."""
    info = client.scheduler_info()
    return any(float((w.get("resources") or {}).get("GPU", 0)) > 0 for w in info.get("workers", {}).values())
