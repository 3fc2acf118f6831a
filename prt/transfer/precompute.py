"""The transfer precompute: visibility rays, Haar and sparsification of every vertex, pipelined over
worker threads in bounded chunks (:func:`compute_transfer`), and the small dense reference
(:func:`dense_transfer`) the tests compare it with."""
from __future__ import annotations

import functools
import importlib
import threading
import time
from collections import deque
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from prt import backends
from prt.basis.cubemap import texel_directions
from prt.basis.wavelet import haar_cube_f32
from prt.transfer.context import RAY_OFFSET_FRACTION, PrecomputeContext, ray_offset
from prt.transfer.compact import CompactRows, CompactRowStore, decode_values, encode, index_dtype, mask_rows, mask_width
from prt.transfer.blocks import spatial_order
from prt.transfer.matrix import Transfer
from prt.transfer.store import RowStore

__all__ = ["RAY_OFFSET_FRACTION", "VERTEX_CHUNK", "compute_transfer", "dense_transfer", "ray_offset", "warmup"]

#: vertices per precompute chunk. Bounds memory: each worker holds chunk * 6R^2 * 28 bytes of
#: scratch (float32 ray origins/directions, texel ids) and each of the 2 x threads chunks in
#: flight chunk * 6R^2 * 8 bytes of CSR pieces (2.4 MB per chunk at R = 32); on 2 cores 32 .. 128
#: measured alike (``prt-harness bench``), 64 keeps the scratch at 11 MB per worker
VERTEX_CHUNK = 64

#: the assembled values grow to the non-zeros the rows so far extrapolate to, times this: ndarray.resize
#: zero-fills (touches) what it adds, so slack is resident memory until the final trim; too little only
#: costs more resizes (realloc of a large block remaps pages: no copy). The float16 precompute's peak RSS
#: at 10,201 vertices (R = 32) went from 1.52 to 1.48 x its stored bytes with 1.01 instead of 1.05
#: (``prt-harness bench``, rss_ratio_float16)
GROW_SLACK = 1.01


def dense_transfer(positions, normals, R: int, *, caster=None, offset: float = 1e-4) -> tuple[np.ndarray, int]:
    """Pixel-domain transfer of a few vertices: ``(n, 6, R, R) float32`` and the rays cast.

    ``caster`` is a :class:`prt.geometry.raytrace.RayCaster` or None (nothing can occlude: V = 1, no rays).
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


@dataclass(frozen=True)
class _Texels:
    """The texel directions of a cube map: ``d32 (M, 3) float32`` and its transpose ``dT (3, M)``."""

    d32: np.ndarray
    dT: np.ndarray

    @staticmethod
    def of(R: int) -> "_Texels":
        d32 = np.ascontiguousarray(texel_directions(R).reshape(-1, 3), dtype=np.float32)
        return _Texels(d32, np.ascontiguousarray(d32.T))


def _chunk_transfer_numpy(p, n, ctx: PrecomputeContext, *, caster, texels: _Texels):
    """Rays, Haar and sparsification of one vertex chunk with numpy (the path without numba): CSR pieces
    (data, indices int32, counts, squared row norms float64) and the rays cast.

    p, n : (c, 3) float64; ``ctx`` gives R, the ray offset and the sparsification.
    """
    dT, d32 = texels.dT, texels.d32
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
            origins = np.repeat((p + ctx.ray_offset * n).astype(np.float32), np.count_nonzero(T, axis=1), axis=0)
            hit = caster.occluded(origins, np.take(d32, flat % M, axis=0), threads=1)
            T.reshape(-1)[flat[hit]] = 0.0
            rays = len(flat)
    T *= np.float32(1.0 / np.pi)
    R = ctx.R
    return _sparsify_parts(haar_cube_f32(T.reshape(len(p), 6, R, R)), ctx.rel_threshold) + (rays,)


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
    """The caster's :class:`prt.backends.embree.DirectScene` when the fused kernel can trace for it, else None."""
    ds = getattr(caster, "direct_scene", None)
    return ds() if callable(ds) else None


def _chunk_transfer_numba(k, p, n, ctx: PrecomputeContext, *, caster, texels: _Texels, scratch: _Scratch, out,
                          direct=None):
    """Rays, Haar and sparsification of one chunk by the numba kernels.

    With ``direct`` (a :class:`prt.backends.embree.DirectScene`), one fused kernel traces the rays itself in
    8-ray packets; otherwise the rays are written out and traced by one embreex call. Writes the
    chunk's CSR pieces into ``out = (data (cap,) float32, indices (cap,) int32, counts (c,) int64,
    sq (c,) float64 squared row norms)`` and returns (nnz, rays)."""
    dT, d32, R = texels.dT, texels.d32, ctx.R
    n32 = n.astype(np.float32)
    inv_pi = np.float32(1.0 / np.pi)
    thr = np.float32(ctx.rel_threshold)
    data, indices, counts, sq = out
    org = (p + ctx.ray_offset * n).astype(np.float32)
    if direct is not None:
        nnz, rays = k.trace_finish(direct.ptr, direct.args.ctypes.data, n32, org, dT, d32, inv_pi, thr, R, data,
                                   indices, counts, sq, scratch.a, scratch.cb, scratch.row, scratch.ray,
                                   scratch.valid, scratch.lane_q, scratch.face_rays)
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
    nnz = k.finish(n32, dT, codes, scratch.tex, scratch.nface, rays > 0, inv_pi, thr, R, data, indices, counts, sq,
                   scratch.a, scratch.cb, scratch.row)
    return nnz, rays


def _chunk_worker(p, n, ctx: PrecomputeContext, *, caster, chunk: int, slots: int):
    """``work(i) -> (data, indices, counts, sqnorms, rays)`` of the ``i``-th chunk of ``chunk`` vertices,
    by the numba kernels when enabled (the CSR pieces then view one of ``slots`` reused buffers, so at
    most ``slots`` results may be alive at once), else by numpy."""
    texels = _Texels.of(ctx.R)
    M = ctx.M
    kern = _kernels()
    if kern is None:
        def work(i):
            s = i * chunk
            return _chunk_transfer_numpy(p[s:s + chunk], n[s:s + chunk], ctx, caster=caster, texels=texels)

        return work
    direct = None
    if caster is not None and backends.enabled("embree") and getattr(kern, "FUSED", False):
        direct = _direct_scene(caster)
    bufs = [(np.empty(chunk * M, np.float32), np.empty(chunk * M, np.int32), np.empty(chunk, np.int64),
             np.empty(chunk)) for _ in range(slots)]
    local = threading.local()

    def work(i):
        s = i * chunk
        sc = getattr(local, "scratch", None)
        if sc is None:
            sc = local.scratch = _Scratch(chunk, M, ctx.R, ray_arrays=direct is None)
        data_i, idx_i, cnt_i, sq_i = bufs[i % slots]
        nnz, r = _chunk_transfer_numba(kern, p[s:s + chunk], n[s:s + chunk], ctx, caster=caster, texels=texels,
                                       scratch=sc, out=bufs[i % slots], direct=direct)
        c = min(chunk, len(p) - s)
        return data_i[:nnz], idx_i[:nnz], cnt_i[:c], sq_i[:c], r

    return work


class _Assembly:
    """The rows of ``n`` rows of ``M`` columns assembled from consecutive chunks' pieces, in the stored
    format: float32 values and int32 indices, or float16 codes, per-row column masks and scales
    (``compact``: :class:`CompactRows`; the mask ``(n, ceil(M/8))`` is allocated whole, its pages touched
    chunk by chunk, and turned into column indices at the end where those store fewer bytes). Values (and
    float32 indices) go into arrays grown in place (ndarray.resize: realloc, so the old and new sizes are
    never both held) to an estimate from the rows so far, trimmed at the end. With ``store`` (the
    refinement's rows) the chunks' rows are appended there: to a :class:`RowStore` their float32 values
    (for float16: the decoded values; the codes are then assembled here too), to a
    :class:`CompactRowStore` (float16 only) their codes and column indices; rows in the stored format are
    then kept only in the store (no second copy)."""

    def __init__(self, n: int, M: int, store: "RowStore | CompactRowStore | None", compact: bool):
        if store is not None and store.shape1 != M:
            raise ValueError(f"store: has {store.shape1} columns, the transfer {M}")
        self.codes_store = isinstance(store, CompactRowStore)
        if self.codes_store and not compact:
            raise ValueError("store: a CompactRowStore takes float16 rows; the storage is float32")
        self.n, self.M, self.store, self.compact = n, M, store, compact
        self.own = store is None or (compact and not self.codes_store)
        self.row0 = store.n if store is not None else 0
        self.counts = np.zeros(n, dtype=np.int64)
        self.sqn = np.empty(n)
        self.scale = np.ones(n, np.float32) if compact else None
        self.mask = np.empty((n, mask_width(M)), np.uint8) if compact and self.own else None
        self.data = np.empty(0, np.uint16 if compact else np.float32)
        self.indices = None if compact else np.empty(0, np.int32)
        self.used = 0

    def add(self, s: int, piece) -> None:
        """The pieces of the chunk whose first row is ``s``: ``(vals, idx, cnt, sq)`` (float32) or, compact,
        ``(codes, idx, cnt, sq, scale, decoded)``."""
        vals, idx, cnt, sq = piece[:4]
        self.sqn[s:s + len(cnt)] = sq
        if self.codes_store:
            self.store.append_pieces(vals, idx, cnt, piece[4])
        elif self.store is not None:
            self.store.append_pieces(piece[5] if self.compact else vals, idx, cnt)
        if not self.own:
            return
        if self.compact:
            self.scale[s:s + len(cnt)] = piece[4]
            self.mask[s:s + len(cnt)] = mask_rows(idx, cnt, self.M)
        need = self.used + len(vals)
        if need > len(self.data):
            done = s + len(cnt)
            est = need if done >= self.n else int(need / done * self.n * GROW_SLACK) + 1
            cap = max(need, min(est, self.n * self.M))
            self.data.resize(cap, refcheck=False)
            if self.indices is not None:
                self.indices.resize(cap, refcheck=False)
        self.data[self.used:need] = vals
        if self.indices is not None:
            self.indices[self.used:need] = idx
        self.counts[s:s + len(cnt)] = cnt
        self.used = need

    def stored(self):
        """The assembled rows: :class:`CompactRows`, a view into the store (with a :class:`CompactRowStore`, or
        float32 with a :class:`RowStore`), or a ``csr_matrix (n, M) float32``."""
        if not self.own:
            return self.store.rows(self.row0)
        used = self.used
        self.data.resize(used, refcheck=False)
        if self.compact:
            indptr = np.zeros(self.n + 1, dtype=np.int64)
            np.cumsum(self.counts, out=indptr[1:])
            return CompactRows(self.data, indptr, self.scale, (self.n, self.M), mask=self.mask).smaller()
        self.indices.resize(used, refcheck=False)
        idx_dtype = np.int32 if used < np.iinfo(np.int32).max else np.int64
        indptr = np.zeros(self.n + 1, dtype=idx_dtype)
        np.cumsum(self.counts, out=indptr[1:])
        return sp.csr_matrix((self.data, self.indices.astype(idx_dtype, copy=False), indptr), shape=(self.n, self.M))


def _encoded(piece, M: int, decoded: bool = True):
    """A chunk's float32 pieces ``(vals, idx, cnt, sq, rays)`` in the float16 format: ``(codes, idx uint16,
    cnt, sq, scale, decoded float32 (None unless ``decoded``: only a row store needs them), rays)``, with
    ``sq`` the squared norms of the decoded rows (as :func:`prt.refine.criteria.row_sqnorms` sums them:
    float64 squares in index order). Copies (the inputs may view a reused buffer)."""
    vals, idx, cnt, _, rays = piece
    cnt = np.array(cnt, np.int64)
    codes, scale = encode(vals, cnt)
    rows = np.repeat(np.arange(len(cnt)), cnt)
    dec = decode_values(codes, scale[rows])
    d64 = dec.astype(np.float64)
    sq = np.bincount(rows, weights=d64 * d64, minlength=len(cnt))
    return codes, idx.astype(index_dtype(M)), cnt, sq, scale, dec if decoded else None, rays


def _pipeline(work, items: int, *, threads: int, slots: int, consume) -> None:
    """``consume(i, work(i))`` for ``i`` in order, the ``work`` calls run ahead on ``threads`` worker
    threads with at most ``slots`` results in flight (item ``i + slots`` starts after ``i`` is consumed)."""
    from concurrent.futures import ThreadPoolExecutor

    pool = ThreadPoolExecutor(threads) if threads > 1 and items > 1 else None
    try:
        pending = deque()
        nxt = 0
        for i in range(items):
            while nxt < items and nxt < i + slots:
                pending.append(pool.submit(work, nxt) if pool is not None else nxt)
                nxt += 1
            f = pending.popleft()
            consume(i, f.result() if pool is not None else work(f))
    finally:
        if pool is not None:
            pool.shutdown(cancel_futures=True)


def compute_transfer(positions, normals, ctx: PrecomputeContext, *, caster=None, chunk: int = VERTEX_CHUNK,
                     progress: bool | str = False, threads: int | None = None,
                     store: "RowStore | CompactRowStore | None" = None) -> Transfer:
    """Precompute the sparse wavelet transfer of vertices.

    Same numbers as ``sparsify(haar_forward(dense_transfer(...)))`` (to float32 rounding), but
    pipelined: a pool of ``threads`` workers each takes a chunk of ``chunk`` vertices and does its
    rays, Haar and sparsification, so every core stays busy. With numba and a loadable Embree 4
    library one GIL-free kernel per chunk does all of it, tracing each vertex's rays as 8-ray
    ``rtcOccluded8`` packets built from the vertex position and the texel directions (no ray arrays;
    :func:`prt.backends.transfer_kernels.trace_finish`); otherwise the rays are written out and traced by one
    embreex call per chunk. Every path gives the same matrix bit for bit (tests/test_fast_paths.py).
    The CSR matrix is assembled directly from the per-chunk pieces (no COO intermediate), into
    ``store`` when given. In the float16 storage (``ctx.storage``, :mod:`prt.transfer.compact`) each
    chunk is encoded by its worker right after it is computed, so the float32 rows are never held whole
    (except in ``store``, which then receives the decoded values) and the result has the same bits
    whether computed now or loaded from a saved file.

    Parameters
    ----------
    positions, normals : (n, 3) float
    ctx : :class:`PrecomputeContext`: cube resolution R, the ray offset along the normal and the
        sparsification (see :func:`sparsify`)
    caster : RayCaster over every mesh that can occlude (:func:`prt.transfer.context.occluders`), or
        None for V = 1 (no rays cast)
    chunk : vertices per work item (working set about chunk * 6R^2 * 30 bytes)
    progress : False, True, or a label for a tqdm progress bar
    threads : worker threads (default: the caster's, else all cores)
    store : a :class:`RowStore` (``M = 6 R^2`` columns) to append the float32 rows to (decoded, for the
        float16 storage), straight from the chunks; for float32 the returned matrix then views them in
        the store (no second copy), for float16 the returned transfer holds its own codes. Or, for the
        float16 storage, a :class:`prt.transfer.compact.CompactRowStore` to append the codes to: the
        returned rows then view them in the store (no second copy), with their column indices (the
        store's kind, whatever :func:`prt.transfer.compact.mask_is_smaller` says: the store's ``final``
        rows take the smaller kind)
    """
    from prt.geometry.raytrace import default_threads

    if not isinstance(ctx, PrecomputeContext):
        raise TypeError(f"compute_transfer: ctx must be a PrecomputeContext, got {type(ctx).__name__}")
    t0 = time.perf_counter()
    p = np.asarray(positions, dtype=np.float64).reshape(-1, 3)
    n = np.asarray(normals, dtype=np.float64).reshape(-1, 3)
    threads = threads or getattr(caster, "threads", None) or default_threads()
    chunk = max(1, min(int(chunk), max(len(p), 1)))
    items = len(range(0, len(p), chunk))
    slots = max(2, 2 * threads)  # chunks in flight (bounds memory: chunk i + slots starts after i is stored)
    work = _chunk_worker(p, n, ctx, caster=caster, chunk=chunk, slots=slots)
    compact = ctx.storage == "float16"
    if compact:  # each chunk is encoded by its worker as soon as it is computed
        raw, M = work, ctx.M
        work = lambda i: _encoded(raw(i), M, decoded=store is not None)  # noqa: E731
    out = _Assembly(len(p), ctx.M, store, compact)
    rays = 0
    bar = None
    if progress and len(p) > chunk:
        from tqdm.auto import tqdm

        bar = tqdm(total=len(p), desc=progress if isinstance(progress, str) else "transfer", unit="vertex",
                   leave=False)

    def consume(i, piece):
        nonlocal rays
        out.add(i * chunk, piece[:-1])
        rays += piece[-1]
        if bar is not None:
            bar.update(len(piece[2]))

    try:
        _pipeline(work, items, threads=threads, slots=slots, consume=consume)
    finally:
        if bar is not None:
            bar.close()
    return Transfer(out.stored(), ctx.R, ctx.rel_threshold, rays, time.perf_counter() - t0, out.sqn,
                    row_order=spatial_order(p))
