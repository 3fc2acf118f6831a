"""Ray queries against triangle meshes with embreex, spread over a thread pool.

embreex loops one ray at a time in C with the GIL released and has no threads of its own, so a
batch is cut into chunks that run concurrently on ``threads`` workers (default: all cores).

The transfer precompute does not go through these calls when it can avoid it: its numba kernel
traces 8-ray packets itself against :meth:`RayCaster.direct_scene`, a second Embree scene over the
same meshes built through ctypes on the library embreex ships (:mod:`prt.backends.embree`), with the same
answers ray for ray (tests/test_fast_paths.py).
"""
from __future__ import annotations

import os
import threading
from concurrent.futures import ThreadPoolExecutor

import numpy as np

#: ``t`` of a miss of an endless ray (:meth:`RayCaster.intersect`): embreex's initial tfar
MISS_T = np.float32(1e37)

#: rays per embreex call; large enough to amortise the Python overhead, small enough to balance
CHUNK = 1 << 18


def default_threads() -> int:
    """Worker count: ``PRT_THREADS`` if set, else the number of usable cores."""
    env = os.environ.get("PRT_THREADS")
    if env:
        return max(1, int(env))
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # pragma: no cover
        return max(1, os.cpu_count() or 1)


class RayCaster:
    """An Embree scene over several meshes; geometry ids follow the order of ``meshes``.

    Parameters
    ----------
    meshes : sequence of (positions (n, 3) float, faces (m, 3) int)
    threads : worker threads for batched queries
    """

    def __init__(self, meshes, threads: int | None = None):
        from embreex import rtcore_scene as rtcs
        from embreex.mesh_construction import TriangleMesh

        self.threads = threads or default_threads()
        self.scene = rtcs.EmbreeScene()
        self.n_meshes = 0
        self._keep = []
        self.rays_cast = 0  #: running count of rays traced (for tests that count work)
        self._count_lock = threading.Lock()
        self._direct = None  # prt.backends.embree.DirectScene over the same meshes, built on first use
        for positions, faces in meshes:
            v = np.ascontiguousarray(positions, dtype=np.float32)
            f = np.ascontiguousarray(faces, dtype=np.int32)
            if len(f) == 0:
                continue
            TriangleMesh(self.scene, v, f)
            self._keep.append((v, f))
            self.n_meshes += 1

    def direct_scene(self):
        """A :class:`prt.backends.embree.DirectScene` over the same meshes for the numba kernels that trace
        packets themselves, built once on first use; None without meshes or without a loadable
        Embree library (callers then use :meth:`occluded`)."""
        if self._direct is None:
            with self._count_lock:
                if self._direct is None:
                    ds = False
                    if self.n_meshes:
                        try:
                            from prt.backends.embree import DirectScene, library_path

                            if library_path() is not None:
                                ds = DirectScene(self._keep)
                        except (RuntimeError, OSError):
                            ds = False
                    self._direct = ds
        return self._direct or None

    def _count(self, n):
        with self._count_lock:
            self.rays_cast += n

    def _map(self, fn, origins, directions, threads=None, extra=None):
        """``fn`` over pieces of the rays on the worker threads: ``fn(origins, directions)``, or
        ``fn(origins, directions, extra)`` with the piece of ``extra (n,)`` when given; the results in order."""
        n = len(origins)
        self._count(n)
        if n == 0:
            return []
        threads = threads or self.threads
        # at least one piece per thread so every core works, at most CHUNK rays a piece
        step = max(1, min(CHUNK, -(-n // threads)))
        bounds = list(range(0, n, step)) + [n]
        parts = [(bounds[i], bounds[i + 1]) for i in range(len(bounds) - 1)]

        def piece(ab):
            a, b = ab
            return fn(origins[a:b], directions[a:b]) if extra is None else fn(origins[a:b], directions[a:b], extra[a:b])

        if threads == 1 or len(parts) == 1:
            return [piece(ab) for ab in parts]
        with ThreadPoolExecutor(threads) as pool:
            return list(pool.map(piece, parts))

    def occluded(self, origins, directions, threads: int | None = None) -> np.ndarray:
        """``(n,) bool``: True where the ray from ``origins (n, 3)`` along ``directions (n, 3)`` hits anything.

        ``threads`` overrides the caster's worker count for this call (1: run in the calling thread,
        as the pipelined transfer precompute does from its own workers)."""
        o = np.ascontiguousarray(origins, dtype=np.float32)
        d = np.ascontiguousarray(directions, dtype=np.float32)
        if self.n_meshes == 0:
            self._count(len(o))
            return np.zeros(len(o), dtype=bool)
        res = self._map(lambda a, b: self.scene.run(a, b, query="OCCLUDED"), o, d, threads)
        if not res:
            return np.zeros(0, dtype=bool)
        return np.concatenate(res) != -1

    def intersect(self, origins, directions, tfar=None):
        """First hits: dict of ``geom (n,) int32`` (-1 on a miss), ``prim (n,) int32``,
        ``u, v (n,) float32`` (barycentrics of vertices 1 and 2), ``t (n,) float32`` (on a miss :data:`MISS_T`,
        or the ray's end).

        ``tfar (n,)``: where the rays end (taken to float32; a hit beyond is a miss). A query that asks only
        whether the first hit lies nearer than some distance gets the same answer from rays that end at or just
        beyond it, and traverses less."""
        o = np.ascontiguousarray(origins, dtype=np.float32)
        d = np.ascontiguousarray(directions, dtype=np.float32)
        n = len(o)
        t = None
        if tfar is not None:
            t = np.array(tfar, dtype=np.float32)  # a copy: Embree writes the hits into it
            if t.shape != (n,):
                raise ValueError(f"intersect: tfar of shape {t.shape} for {n} rays")
        if self.n_meshes == 0 or n == 0:
            self._count(n)
            return {"geom": np.full(n, -1, np.int32), "prim": np.full(n, -1, np.int32),
                    "u": np.zeros(n, np.float32), "v": np.zeros(n, np.float32),
                    "t": np.full(n, MISS_T, np.float32) if t is None else t}
        if t is None:
            res = self._map(lambda a, b: self.scene.run(a, b, output=1), o, d)
        else:
            res = self._map(lambda a, b, tf: self.scene.run(a, b, dists=tf, output=1), o, d, extra=t)
        cat = lambda k: np.concatenate([r[k] for r in res])  # noqa: E731
        return {"geom": cat("geomID"), "prim": cat("primID"), "u": cat("u"), "v": cat("v"), "t": cat("tfar")}
