"""The transfer precompute: visibility rays, Haar and sparsification of every vertex, pipelined over
worker threads in bounded chunks (:func:`compute_transfer`), and the small dense reference
(:func:`dense_transfer`) the tests compare it with."""
from __future__ import annotations

import functools
import importlib
import threading
import time
from collections import deque

import numpy as np
import scipy.sparse as sp

from prt import backends
from prt.basis.cubemap import check_resolution, texel_directions
from prt.basis.wavelet import haar_cube_f32
from prt.errors import InputError
from prt.transfer.matrix import DEFAULT_REL_THRESHOLD, Transfer
from prt.transfer.store import RowStore

#: Ray origins are offset along the normal by this fraction of the scene's bounding-box diagonal.
RAY_OFFSET_FRACTION = 1e-4


#: vertices per precompute chunk. Bounds memory: each worker holds chunk * 6R^2 * 28 bytes of
#: scratch (float32 ray origins/directions, texel ids) and each of the 2 x threads chunks in
#: flight chunk * 6R^2 * 8 bytes of CSR pieces (2.4 MB per chunk at R = 32); on 2 cores 32 .. 128
#: measured alike (``prt-harness bench``), 64 keeps the scratch at 11 MB per worker
VERTEX_CHUNK = 64


def ray_offset(scene_scale: float) -> float:
    """Offset of ray origins along the normal for a scene whose bounding-box diagonal is ``scene_scale``."""
    return RAY_OFFSET_FRACTION * float(scene_scale)


def dense_transfer(positions, normals, R: int, caster=None, offset: float = 1e-4) -> tuple[np.ndarray, int]:
    """Pixel-domain transfer of a few vertices: ``(n, 6, R, R) float32`` and the rays cast.

    ``caster`` is a :class:`prt.raytrace.RayCaster` or None (nothing can occlude: V = 1, no rays).
    Only directions in the upper hemisphere of the normal are traced.
    """
    p = np.asarray(positions, dtype=np.float64)
    n = np.asarray(normals, dtype=np.float64)
    d = texel_directions(R).reshape(-1, 3)
    cos = n @ d.T  # (c, M)
    T = np.maximum(cos, 0.0) / np.pi
    rays = 0
    if caster is not None:
        vi, ti = np.nonzero(cos > 0)
        if len(vi):
            origins = (p + offset * n)[vi]
            hit = caster.occluded(origins, d[ti])
            T[vi[hit], ti[hit]] = 0.0
            rays = len(vi)
    return T.astype(np.float32).reshape(len(p), 6, R, R), rays


def _sparsify_parts(c, rel_threshold):
    """Row-wise thresholding of dense ``c (B, M) float32`` into CSR pieces (data, indices int32, counts,
    squared row norms float64).

    Keeps ``|c| >= rel_threshold * max_row |c|`` and ``c != 0`` (as :func:`sparsify`), in few passes.
    """
    M = c.shape[1]
    ac = np.abs(c)
    thr = ac.max(axis=1, keepdims=True)
    thr *= np.float32(rel_threshold)
    np.maximum(thr, np.finfo(np.float32).tiny, out=thr)  # never keep exact zeros (nor all-zero rows)
    keep = ac >= thr
    flat = np.flatnonzero(keep)
    vals = np.take(c.reshape(-1), flat)
    sq = np.bincount(flat // M, weights=np.square(vals, dtype=np.float64), minlength=c.shape[0])
    return vals, (flat % M).astype(np.int32), np.count_nonzero(keep, axis=1), sq


def _chunk_transfer_numpy(p, n, dT, d32, caster, offset, rel_threshold):
    """Rays, Haar and sparsification of one vertex chunk with numpy (the path without numba).

    p, n : (c, 3) float64; dT : (3, M) float32 texel directions; d32 : (M, 3) float32.
    """
    n32 = n.astype(np.float32)
    cos = n32[:, 0:1] * dT[0]
    cos += n32[:, 1:2] * dT[1]
    cos += n32[:, 2:3] * dT[2]  # (c, M) float32
    T = np.maximum(cos, 0.0, out=cos)
    rays = 0
    if caster is not None:
        flat = np.flatnonzero(T)
        if len(flat):
            M = dT.shape[1]
            origins = np.repeat((p + offset * n).astype(np.float32), np.count_nonzero(T, axis=1), axis=0)
            hit = caster.occluded(origins, np.take(d32, flat % M, axis=0), threads=1)
            T.reshape(-1)[flat[hit]] = 0.0
            rays = len(flat)
    T *= np.float32(1.0 / np.pi)
    R = int(round(np.sqrt(dT.shape[1] / 6)))
    return _sparsify_parts(haar_cube_f32(T.reshape(len(p), 6, R, R)), rel_threshold) + (rays,)


def _kernels():
    """The numba kernel module :mod:`prt.backends.transfer_kernels` (self-checked) when the ``numba``
    backend is enabled (:mod:`prt.backends`) and it loads (:func:`_load_kernels`), else None (then
    the numpy path gives the same numbers)."""
    return _load_kernels() if backends.enabled("numba") else None


@functools.cache
def _load_kernels():
    """Import :mod:`prt.backends.transfer_kernels`, bind Embree when its library is there and run the
    self-check (:func:`_warm_kernels`), once per process; ``None`` when any of it fails."""
    try:
        k = importlib.import_module("prt.backends.transfer_kernels")  # imports numba
        if backends.available("embree"):
            k.bind_embree()
        _warm_kernels(k)
    except Exception:  # noqa: BLE001 - numba broken: the numpy path gives the same numbers
        return None
    return k


def _warm_kernels(k) -> None:
    """Run the kernels once on one vertex at R = 2 with the argument types of real use, and set
    ``k.FUSED``: whether the fused tracing kernel, against a one-triangle wall beside the vertex
    that blocks some of its rays and not others, gives what :func:`finish` gives over embreex's
    answers for the same rays (values, indices, squared norm and ray count)."""
    d32 = np.ascontiguousarray(texel_directions(2).reshape(-1, 3), dtype=np.float32)
    dT = np.ascontiguousarray(d32.T)
    n32 = np.array([[0.0, 1.0, 0.0]], np.float32)
    o = np.empty((24, 3), np.float32)
    tex, nray, nface = np.empty(24, np.int32), np.empty(1, np.int64), np.empty((1, 6), np.int64)
    rays = k.ray_setup(n32, n32, dT, d32, o, np.empty_like(o), tex, nray, nface)
    data, idx, cnt = np.empty(24, np.float32), np.empty(24, np.int32), np.empty(1, np.int64)
    inv_pi = np.float32(1 / np.pi)
    sq = np.empty(1)
    nnz = k.finish(n32, dT, np.full(max(rays, 1), -1, np.int32), tex, nface, True, inv_pi, np.float32(0.0),
                   2, data, idx, cnt, sq, np.empty(4, np.float32), np.empty(4, np.float32), np.empty(24, np.float32))
    if not (rays > 0 and nnz == cnt[0] > 0):
        raise RuntimeError("numba transfer kernels self-check failed")
    k.FUSED = False
    if k.HAVE_EMBREE:  # the fused kernel must agree with finish() over embreex's answers
        try:
            from prt.backends.embree import DirectScene
            from prt.geometry.raytrace import RayCaster

            wall = (np.array([[2.0, -10, -10], [2, 10, -10], [2, 0, 10]]), np.array([[0, 1, 2]]))  # blocks +x
            ds = DirectScene([wall])
            o0, d0 = _setup_rays(k, n32, dT, d32, rays)
            codes = RayCaster([wall], threads=1).scene.run(o0, d0, query="OCCLUDED")
            nnz = k.finish(n32, dT, codes.astype(np.int32), tex, nface, True, inv_pi, np.float32(0.0), 2, data, idx,
                           cnt, sq, np.empty(4, np.float32), np.empty(4, np.float32), np.empty(24, np.float32))
            ref = (data[:nnz].copy(), idx[:nnz].copy())
            sc = _Scratch(1, 24, 2, ray_arrays=False)
            sq_ref = sq.copy()
            nnz2, rays2 = k.trace_finish(ds.ptr, ds.args.ctypes.data, n32, np.zeros((1, 3), np.float32), dT, d32,
                                         inv_pi, np.float32(0.0), 2, data, idx, cnt, sq, sc.a, sc.cb, sc.row, sc.ray,
                                         sc.valid, sc.lane_q, sc.face_rays)
            k.FUSED = bool(rays2 == rays and np.any(codes == 0) and np.any(codes == -1) and nnz2 == nnz
                           and np.array_equal(data[:nnz], ref[0]) and np.array_equal(idx[:nnz], ref[1])
                           and np.array_equal(sq, sq_ref))
            ds.close()
        except Exception:  # noqa: BLE001 - the direct Embree path is an optimisation: embreex remains
            k.FUSED = False


def _setup_rays(k, n32, dT, d32, rays):
    """Origins (all 0) and directions ``(rays, 3) float32`` of the rays of normal ``n32 (1, 3)``."""
    o = np.empty((rays, 3), np.float32)
    d = np.empty((rays, 3), np.float32)
    k.ray_setup(n32, np.zeros((1, 3), np.float32), dT, d32, o, d, np.empty(rays, np.int32), np.empty(1, np.int64),
                np.empty((1, 6), np.int64))
    return o, d


def warmup() -> float:
    """Load the numba transfer kernels now (compiled once per install, loaded once per process).

    Returns the seconds it took (0 when numba is not used). Call it before timing a precompute, as
    one would import a module first."""
    t = time.perf_counter()
    if _kernels() is None:
        return 0.0
    return time.perf_counter() - t


class _Scratch:
    """Per-thread reusable buffers of the numba chunk path (sized for ``chunk`` vertices); the ray
    arrays (28 bytes per texel of the chunk) only when the rays are traced through embreex."""

    def __init__(self, chunk, M, R, ray_arrays: bool = True):
        cap = chunk * M if ray_arrays else 0
        self.o = np.empty((cap, 3), np.float32)
        self.d = np.empty((cap, 3), np.float32)
        self.tex = np.empty(max(cap, M), np.int32)
        self.nray = np.empty(chunk, np.int64)
        self.nface = np.empty((chunk, 6), np.int64)
        self.a = np.empty(R * R, np.float32)
        self.cb = np.empty(R * R, np.float32)
        self.row = np.empty(M, np.float32)
        from prt.backends.transfer_kernels import ray8_buffer

        self.ray, self.valid = ray8_buffer()
        self.lane_q = np.zeros(8, np.int32)
        self.face_rays = np.zeros(6, np.int64)


def _direct_scene(caster):
    """The caster's :class:`prt._embree.DirectScene` when the fused kernel can trace for it, else None."""
    ds = getattr(caster, "direct_scene", None)
    return ds() if callable(ds) else None


def _chunk_transfer_numba(k, p, n, dT, d32, caster, offset, rel_threshold, R, scratch, out, direct=None):
    """Rays, Haar and sparsification of one chunk by the numba kernels.

    With ``direct`` (a :class:`prt._embree.DirectScene`), one fused kernel traces the rays itself in
    8-ray packets; otherwise the rays are written out and traced by one embreex call. Writes the
    chunk's CSR pieces into ``out = (data (cap,) float32, indices (cap,) int32, counts (c,) int64,
    sq (c,) float64 squared row norms)`` and returns (nnz, rays)."""
    n32 = n.astype(np.float32)
    inv_pi = np.float32(1.0 / np.pi)
    data, indices, counts, sq = out
    org = (p + offset * n).astype(np.float32)
    if direct is not None:
        nnz, rays = k.trace_finish(direct.ptr, direct.args.ctypes.data, n32, org, dT, d32, inv_pi,
                                   np.float32(rel_threshold), R, data, indices, counts, sq, scratch.a, scratch.cb,
                                   scratch.row, scratch.ray, scratch.valid, scratch.lane_q, scratch.face_rays)
        caster._count(rays)
        return nnz, rays
    from prt.geometry.raytrace import RayCaster

    codes = np.zeros(1, np.int32)
    rays = k.ray_setup(n32, org, dT, d32, scratch.o, scratch.d, scratch.tex, scratch.nray, scratch.nface)
    if caster is None:
        rays = 0
    else:
        if rays:
            o, d = scratch.o[:rays], scratch.d[:rays]
            if type(caster).occluded is RayCaster.occluded and caster.n_meshes > 0:
                caster._count(rays)
                codes = caster.scene.run(o, d, query="OCCLUDED")  # releases the GIL
            else:  # another caster, or nothing to hit: its boolean answer as embree codes
                codes = np.where(caster.occluded(o, d, threads=1), 0, -1).astype(np.int32)
            codes = np.ascontiguousarray(codes, dtype=np.int32)
    nnz = k.finish(n32, dT, codes, scratch.tex, scratch.nface, rays > 0, inv_pi, np.float32(rel_threshold), R, data,
                   indices, counts, sq, scratch.a, scratch.cb, scratch.row)
    return nnz, rays


def compute_transfer(positions, normals, R: int = 32, caster=None, offset: float = 1e-4,
                     rel_threshold: float = DEFAULT_REL_THRESHOLD, chunk: int = VERTEX_CHUNK,
                     progress: bool | str = False, threads: int | None = None,
                     store: "RowStore | None" = None) -> Transfer:
    """Precompute the sparse wavelet transfer of vertices.

    Same numbers as ``sparsify(haar_forward(dense_transfer(...)))`` (to float32 rounding), but
    pipelined: a pool of ``threads`` workers each takes a chunk of ``chunk`` vertices and does its
    rays, Haar and sparsification, so every core stays busy. With numba and a loadable Embree 4
    library one GIL-free kernel per chunk does all of it, tracing each vertex's rays as 8-ray
    ``rtcOccluded8`` packets built from the vertex position and the texel directions (no ray arrays;
    :func:`prt._transfer_kernels.trace_finish`); otherwise the rays are written out and traced by one
    embreex call per chunk. Every path gives the same matrix bit for bit (tests/test_fast_paths.py).
    The CSR matrix is assembled directly from the per-chunk pieces (no COO intermediate), into
    ``store`` when given.

    Parameters
    ----------
    positions, normals : (n, 3) float
    R : cube face resolution (power of two)
    caster : RayCaster over every mesh that can occlude, or None for V = 1 (no rays cast)
    offset : ray origin offset along the normal (see :func:`ray_offset`)
    rel_threshold : sparsification (see :func:`sparsify`)
    chunk : vertices per work item (working set about chunk * 6R^2 * 30 bytes)
    progress : False, True, or a label for a tqdm progress bar
    threads : worker threads (default: the caster's, else all cores)
    store : a :class:`RowStore` (``M = 6 R^2`` columns) to append the rows to, straight from the
        chunks (no second copy of the data); the returned matrix then views them in the store
    """
    from concurrent.futures import ThreadPoolExecutor

    from prt.geometry.raytrace import default_threads

    R = check_resolution(R)
    if rel_threshold < 0:
        raise InputError(f"rel_threshold: must be >= 0, got {rel_threshold}")
    t0 = time.perf_counter()
    p = np.asarray(positions, dtype=np.float64).reshape(-1, 3)
    n = np.asarray(normals, dtype=np.float64).reshape(-1, 3)
    M = 6 * R * R
    d32 = np.ascontiguousarray(texel_directions(R).reshape(-1, 3), dtype=np.float32)
    dT = np.ascontiguousarray(d32.T)
    threads = threads or getattr(caster, "threads", None) or default_threads()
    chunk = max(1, min(int(chunk), max(len(p), 1)))
    starts = list(range(0, len(p), chunk))
    kern = _kernels()
    direct = None
    if kern is not None and caster is not None and backends.enabled("embree") and getattr(kern, "FUSED", False):
        direct = _direct_scene(caster)
    slots = max(2, 2 * threads)  # chunks in flight (bounds memory: chunk i + slots starts after i is stored)
    if kern is not None:
        bufs = [(np.empty(chunk * M, np.float32), np.empty(chunk * M, np.int32), np.empty(chunk, np.int64),
                 np.empty(chunk)) for _ in range(slots)]
        local = threading.local()

        def work(i):
            s = starts[i]
            sc = getattr(local, "scratch", None)
            if sc is None:
                sc = local.scratch = _Scratch(chunk, M, R, ray_arrays=direct is None)
            data_i, idx_i, cnt_i, sq_i = bufs[i % slots]
            nnz, r = _chunk_transfer_numba(kern, p[s:s + chunk], n[s:s + chunk], dT, d32, caster, offset,
                                           rel_threshold, R, sc, bufs[i % slots], direct)
            c = min(chunk, len(p) - s)
            return data_i[:nnz], idx_i[:nnz], cnt_i[:c], sq_i[:c], r
    else:
        def work(i):
            s = starts[i]
            return _chunk_transfer_numpy(p[s:s + chunk], n[s:s + chunk], dT, d32, caster, offset, rel_threshold)

    bar = None
    if progress and len(p) > chunk:
        from tqdm.auto import tqdm

        bar = tqdm(total=len(p), desc=progress if isinstance(progress, str) else "transfer", unit="vertex",
                   leave=False)
    # the CSR arrays grow in place (ndarray.resize: realloc, so the old and new sizes are never both
    # held) to an estimate from the rows so far, and are trimmed at the end
    if store is not None:
        if store.shape1 != M:
            raise ValueError(f"store: has {store.shape1} columns, the transfer {M}")
        row0 = store.n
    counts = np.zeros(len(p), dtype=np.int64)
    sqn = np.empty(len(p))
    data = np.empty(0, np.float32)
    indices = np.empty(0, np.int32)
    used, rays = 0, 0
    pool = None
    try:
        if threads > 1 and len(starts) > 1:
            pool = ThreadPoolExecutor(threads)
        pending = deque()
        nxt = 0
        for i in range(len(starts)):
            while nxt < len(starts) and (nxt < i + slots):
                pending.append(pool.submit(work, nxt) if pool is not None else nxt)
                nxt += 1
            f = pending.popleft()
            vals, idx, cnt, sq_c, r = f.result() if pool is not None else work(f)
            s = starts[i]
            sqn[s:s + len(cnt)] = sq_c
            if store is not None:
                store.append_pieces(vals, idx, cnt)
            else:
                need = used + len(vals)
                if need > len(data):
                    done = s + len(cnt)
                    est = need if done >= len(p) else int(need / done * len(p) * 1.05) + 1
                    cap = max(need, min(est, len(p) * M))
                    data.resize(cap, refcheck=False)
                    indices.resize(cap, refcheck=False)
                data[used:need] = vals
                indices[used:need] = idx
                counts[s:s + len(cnt)] = cnt
                used = need
            rays += r
            del vals, idx, cnt
            if bar is not None:
                bar.update(min(chunk, len(p) - s))
    finally:
        if bar is not None:
            bar.close()
        if pool is not None:
            pool.shutdown(cancel_futures=True)
    if store is not None:
        return Transfer(store.rows(row0), R, rel_threshold, rays, time.perf_counter() - t0, sqn)
    data.resize(used, refcheck=False)
    indices.resize(used, refcheck=False)
    idx_dtype = np.int32 if used < np.iinfo(np.int32).max else np.int64
    indptr = np.zeros(len(p) + 1, dtype=idx_dtype)
    np.cumsum(counts, out=indptr[1:])
    mat = sp.csr_matrix((data, indices.astype(idx_dtype, copy=False), indptr), shape=(len(p), M))
    return Transfer(mat, R, rel_threshold, rays, time.perf_counter() - t0, sqn)
