"""Relighting: per-vertex radiance ``B = albedo * (T . L)`` in the wavelet domain.

Lighting coefficients carry the texel solid angle: ``L~ = haar(L(w) * dw)``, so with the orthonormal
basis ``sum_m T_m L~_m = sum_texels T(w) L(w) dw``, the quadrature of ``int V max(0, n.w)/pi L dw``.
"""
from __future__ import annotations

import functools
import importlib
import threading

import numpy as np
import scipy.sparse as sp

from prt import backends
from prt.basis.cubemap import solid_angles
from prt.errors import InputError
from prt.lighting.coefficients import lighting_coefficients, truncate
from prt.transfer.blocks import TileLayout

#: float32 elements of transfer per tile of the numpy fallback's dense product (about 512 KB: stays in L2)
_TILE_FLOATS = 1 << 17


_POOL: dict = {}


def _pool(threads: int):
    from concurrent.futures import ThreadPoolExecutor

    if threads not in _POOL:
        _POOL[threads] = ThreadPoolExecutor(threads, thread_name_prefix="relight")
    return _POOL[threads]


#: elements (dense column entries + sparse non-zeros) a tile-layout relight reads per thread before a second
#: thread pays: below 2 x this a relight with ``threads=None`` runs on the calling thread alone. A second
#: thread costs one pool hand-off per relight (its tiles are taken inside the kernel, without the GIL), so
#: the break-even is low: ``prt-harness bench`` prints k = 200 at 1 and 2 threads
#: beside the chosen count (k = 200 of 10,201 vertices reads about 1.5 M elements in float16)
MIN_WORK_PER_THREAD = 1 << 19
#: the same for the filing's column layout (the bench's baseline), whose blocks are claimed through Python
#: one kernel call each: its choice as filed
BASELINE_MIN_WORK_PER_THREAD = 4 << 20


def numba_kernel():
    """The compiled relight kernels ``(select, block_kernel, dense_shift, tile_kernel)`` when the ``numba`` backend is
    enabled (:mod:`prt.backends`) and they load (:func:`_load_kernel`), else None (then the numpy/scipy
    product is used)."""
    return _load_kernel() if backends.enabled("numba") else None


@functools.cache
def _load_kernel():
    """Import :mod:`prt.backends.relight_kernels` and compile (or load the on-disk cache of) the kernel for
    both stored formats now (:func:`_warm_up`), once per process; ``None`` when any of it fails."""
    try:
        k = importlib.import_module("prt.backends.relight_kernels")  # imports numba
        kernel = (k.select, k.block_kernel, k.dense_shift, k.tile_kernel)
        _warm_up(kernel)
    except Exception:  # noqa: BLE001 - numba broken: the scipy path is exact too
        return None
    return kernel


def _kernel_args(layout, dsel, dL, ssel, sL, shift_of, alb, out) -> tuple:
    """The block kernel's arguments after ``(b0, b1)`` for ``layout``: float16 codes take the dense lighting
    times ``2^S`` (``S = shift_of(dL)``, :func:`prt.backends.relight_kernels.dense_shift`, a power of two:
    exact) and their per-vertex scales; float32 values the lighting as it is (``S = 0``, no scales)."""
    if layout.scale is None:
        S, scale = 0, np.zeros(0, np.float32)
    else:
        S, scale = shift_of(dL), layout.scale
        dL = (dL * np.float32(2.0 ** S)).astype(np.float32)
    return (layout.dense, layout.baseline, dense_group(layout, len(dsel)), dsel, dL, S, layout.sptr, layout.srow,
            layout.sval, ssel, sL, len(layout.sparse_cols),
            layout.block, scale, alb, out)


def dense_group(layout, kd: int) -> int:
    """Dense columns the kernel sums a pass over a block: 8 when ``kd``, the kept dense columns, are at least
    half of the layout's (nearly one stream per block: fewer passes over the partial sums pay), else 4 (the
    kept pieces are scattered, and eights measured slower there: the bench's k = 200 rows); always 4 for a
    ``baseline`` layout (:class:`prt.transfer.layout.ColumnLayout`). Either way each group's float32 sum is
    added to the same chunk of ``F32_CHUNK`` columns."""
    if layout.baseline or 2 * kd < len(layout.dense_cols):
        return 4
    return 8


def _warm_up(kernels) -> None:
    """Call the column kernel once on a 2-vertex, 2-column problem for each stored format (float32 values of 1;
    float16 codes of 1.0 and 2.0 with scales 1 and 0.5; twelve dense float16 columns, the vector paths of eight
    and four columns), and the tile kernel on a 3 x 3 matrix in both formats (two tiles, a row order, dense and
    sparse columns, all terms and some), and check them."""
    from types import SimpleNamespace

    select, block_kernel, shift_of, tile_kernel = kernels
    dsel, dL, ssel, sL = select(np.ones((2, 3)), np.array([0, -1], np.int64), np.array([-1, 0], np.int64))
    one = dict(sptr=np.array([0, 1], np.int32), srow=np.zeros(1, np.uint16), sparse_cols=[1], dense_cols=[0],
               block=1024, baseline=False)
    h = np.array([1.0, 2.0], np.float16).view(np.uint16)
    # one block, so the block-major dense values are the (Kd, n) rows one after the other
    cases = [(SimpleNamespace(dense=np.ones(2, np.float32), sval=np.ones(1, np.float32), scale=None, **one),
              dsel, dL, ssel, sL, [[2, 2, 2], [1, 1, 1]]),
             (SimpleNamespace(dense=h.copy(), sval=h[1:], scale=np.array([1.0, 0.5], np.float32), **one),
              dsel, dL, ssel, sL, [[3, 3, 3], [1, 1, 1]]),
             (SimpleNamespace(dense=np.array([[1.0, -2.0]] * 12, np.float16).view(np.uint16).ravel(), sval=np.zeros(0, np.uint16),
                              scale=np.array([1.0, 0.5], np.float32), sptr=np.zeros(1, np.int32),
                              srow=np.zeros(0, np.uint16), sparse_cols=[], dense_cols=list(range(12)), block=1024,
                              baseline=False),
              np.arange(12, dtype=np.int64), np.ones((12, 3), np.float32), np.zeros(0, np.int64), np.zeros((0, 3)),
              [[12, 12, 12], [-12, -12, -12]])]
    for lay, ds, dl, ss, sl, want in cases:
        out = np.empty((2, 3), np.float32)
        block_kernel(0, 1, *_kernel_args(lay, ds, dl, ss, sl, shift_of, np.ones((1, 3)), out))
        if not np.array_equal(out, np.array(want, np.float32)):
            raise RuntimeError(f"numba relight kernel self-check failed: {out.tolist()} (expected {want})")
    from prt.transfer.blocks import TileLayout
    from prt.transfer.compact import CompactRows

    m = sp.csr_matrix(np.array([[1.0, 2.0, 0.0], [3.0, 0.0, 0.0], [0.0, 0.0, 4.0]], np.float32))
    L = np.array([[1.0, 1, 1], [1, 2, 3], [0.5, 0.5, 0.5]])
    want = np.asarray(m.toarray(), np.float64) @ L
    for mat in (m, CompactRows.from_csr(m)):  # both formats, dense and sparse entries, a row order
        lay = TileLayout(mat, block=2, order=np.array([2, 0, 1]))
        for keep in (None, np.array([0, 2])):
            Lk = L if keep is None else np.where(np.isin(np.arange(3), keep)[:, None], L, 0.0)
            out = np.empty((3, 3), np.float32)
            tile_kernel(0, lay.n_tiles, *_tile_args(lay, Lk, shift_of, np.ones((1, 3)), out))
            w = want if keep is None else np.asarray(m.toarray(), np.float64) @ Lk
            if not np.array_equal(out, w.astype(np.float32)):
                raise RuntimeError(f"numba tile kernel self-check failed: {out.tolist()} (expected {w.tolist()})")


def _kept(L) -> np.ndarray:
    """``(k,) int64``: the rows of ``L (M, 3)`` that are not all zero."""
    L = np.asarray(L)
    if L.all():  # every coefficient non-zero (the usual lighting): one contiguous pass
        return np.arange(len(L))
    return np.flatnonzero((L[:, 0] != 0) | (L[:, 1] != 0) | (L[:, 2] != 0))


def _tile_args(layout, L, shift_of, alb, out, kept=None) -> tuple:
    """The tile kernel's arguments after ``(t0, t1)`` (:func:`prt.backends.relight_kernels.tile_kernel`; its tiles
    in order: an empty ``claim``) for a
    :class:`~prt.transfer.blocks.TileLayout` and ``L (M, 3)``: every column read from the tiles' lists when all
    of L's rows are non-zero, else the kept ones through :meth:`~prt.transfer.blocks.TileLayout.where`; the
    lighting in float32, times ``2^S`` for float16 codes (``S = shift_of``, a power of two: exact), for the dense
    pieces and the sparse entries alike. ``kept`` must not be empty (nothing to read: the caller returns zeros)."""
    kept = _kept(L) if kept is None else kept
    every = len(kept) == layout.shape[1]
    keep = np.zeros(0, np.int64) if every else kept
    where = np.zeros((1, 1), np.int16) if every else layout.where()
    Ld = np.ascontiguousarray(L, np.float32)
    if layout.scale is None:
        S, scale = 0, np.zeros(0, np.float32)
    else:  # the rows left out are zero: the largest kept coefficient is the largest of all
        S, scale = shift_of(Ld), layout.scale
        if S:
            Ld = Ld * np.float32(2.0 ** S)  # float32, a new array (L is never written)
    return (np.zeros(0, np.int64), layout.dense, layout.dptr, layout.dcol, layout.sptr, layout.scol, layout.soff,
            layout.srow, layout.sval, where, keep, Ld, S, layout.block, layout.sub, layout.parts, scale, layout.order,
            alb, out)


def _albedo_rows(albedo, n: int) -> np.ndarray:
    """albedo (3,) or (n, 3) or None -> (1 or n, 3) float64."""
    if albedo is None:
        return np.ones((1, 3))
    a = np.asarray(albedo, dtype=np.float64)
    if a.ndim == 1:
        return np.array(np.broadcast_to(a, (3,))).reshape(1, 3)  # writable: one compiled signature
    if a.shape != (n, 3):
        raise InputError(f"albedo: expected (3,) or ({n}, 3), got {a.shape}")
    return np.ascontiguousarray(a)


def _split(layout, L):
    """Kept lighting rows of L split into dense (indices into layout.dense, (kd, 3) f32) and sparse ones."""
    L = np.asarray(L)
    if L.ndim != 2 or L.shape != (layout.shape[1], 3):
        raise InputError(f"L: expected ({layout.shape[1]}, 3) lighting coefficients, got {L.shape}")
    nz = np.flatnonzero(np.any(L != 0, axis=1))
    p = layout.pos[nz]
    d = p >= 0
    dsel = p[d]
    dL = np.ascontiguousarray(L[nz[d]], dtype=np.float32)
    snz = nz[~d]
    return dsel, dL, snz, np.ascontiguousarray(L[snz], dtype=np.float32)


def relight_numba(layout, L, albedo=None, threads: int | None = None) -> np.ndarray:
    """``(T . L) * albedo`` with the numba kernels, ``(n, 3) float32`` (float64 accumulation).

    layout : :class:`prt.transfer.TileLayout` (the relight's) or :class:`prt.transfer.ColumnLayout` (the bench's
    baseline), float32 or float16 codes read as they are stored;
    L : (M, 3) lighting coefficients (rows that are all zero are not read); albedo : (3,), (n, 3) or
    None. threads : None chooses by work size (one thread below 2 x :data:`MIN_WORK_PER_THREAD`
    elements read, :data:`BASELINE_MIN_WORK_PER_THREAD` for the column layout, else up to all cores); a
    number is used as given (at most one per block). The
    result does not depend on the thread count (each block is summed by one thread, in one order).
    Raises RuntimeError without numba.

    Vertex blocks (tiles) are claimed one at a time by the calling thread and ``threads - 1`` pool workers:
    for the tile layout, each thread makes one GIL-free kernel call that takes tiles from a shared atomic
    counter (a claim through Python waits for the GIL's hand-over between threads); for the baseline,
    each block is one kernel call. The caller never waits for a worker to start: on a
    machine whose cores are busy with other work, a worker that is not scheduled in time simply
    claims nothing, so a relight is never slower than the single-threaded one (a fixed split over
    threads, e.g. numba's ``prange``, waits for the slowest thread: 10x slower under such load).
    """
    kernels = numba_kernel()
    if kernels is None:
        raise RuntimeError("the numba backend is not available (pip install numba) or not enabled (prt.backends)")
    select, block_kernel, shift_of, tile_kernel = kernels
    n, M = layout.shape
    L = np.asarray(L)
    if L.shape != (M, 3):
        raise InputError(f"L: expected ({M}, 3) lighting coefficients, got {L.shape}")
    alb = _albedo_rows(albedo, n)
    out = np.empty((n, 3), dtype=np.float32)
    if n == 0:
        return out
    if isinstance(layout, TileLayout):
        kept = _kept(L)
        if not len(kept):  # an all-zero lighting: nothing to read
            out[:] = 0.0
            return out
        kernel, nb = tile_kernel, layout.n_tiles
        args = _tile_args(layout, L, shift_of, alb, out, kept)
        work = int(layout.col_elems.sum() if len(kept) == M else layout.col_elems[kept].sum())
    else:  # the column layout (the bench's baseline)
        dsel, dL, ssel, sL = select(np.ascontiguousarray(L, dtype=np.float64), layout.pos, layout.spos)
        kernel, nb = block_kernel, -(-n // layout.block)
        args = _kernel_args(layout, dsel, dL, ssel, sL, shift_of, alb, out)
        work = work_elements(layout, dsel, ssel)
    if threads is None:
        threads = auto_threads(work, MIN_WORK_PER_THREAD if isinstance(layout, TileLayout)
                               else BASELINE_MIN_WORK_PER_THREAD)
    threads = max(1, min(int(threads), nb))
    if threads == 1:
        kernel(0, nb, *args)
        return out
    if isinstance(layout, TileLayout):  # one kernel call a thread, taking tiles from a shared counter
        args = (np.zeros(1, np.int64),) + args[1:]
        pending = [_pool(threads - 1).submit(kernel, 0, nb, *args) for _ in range(threads - 1)]
        kernel(0, nb, *args)  # returns when every tile is taken
        for f in pending:  # a worker not yet started is cancelled; one started finishes the tiles it took
            if not f.cancel():
                f.result()
        return out
    state = _Claims(nb)

    def work():
        try:
            while (b := state.claim()) is not None:
                kernel(b, b + 1, *args)
                state.finish()
        except BaseException as exc:  # pragma: no cover - surfaced by the caller
            state.fail(exc)

    pool = _pool(threads - 1)
    for _ in range(threads - 1):
        pool.submit(work)
    work()
    state.wait()
    return out


def auto_threads(work: int, per_thread: int = MIN_WORK_PER_THREAD) -> int:
    """Threads for a relight reading ``work`` elements: one per ``per_thread`` (:data:`MIN_WORK_PER_THREAD`),
    at least one, at most the usable cores."""
    from prt.geometry.raytrace import default_threads

    return int(min(default_threads(), max(1, int(work) // per_thread)))


def work_elements(layout, dsel, ssel) -> int:
    """Elements a relight reads: ``len(dsel)`` dense rows of n entries plus the non-zeros of the sparse
    columns ``layout.sparse_cols[ssel]``."""
    return int(len(dsel) * layout.shape[0] + layout.counts[layout.sparse_cols[ssel]].sum())


class _Claims:
    """Blocks handed out one at a time to whichever thread asks; ``wait`` returns when all are done."""

    def __init__(self, nb: int):
        self.nb, self.next, self.done, self.error = nb, 0, 0, None
        self.lock = threading.Lock()
        self.all_done = threading.Event()

    def claim(self):
        with self.lock:
            if self.next >= self.nb or self.error is not None:
                return None
            self.next += 1
            return self.next - 1

    def finish(self):
        with self.lock:
            self.done += 1
            if self.done == self.nb:
                self.all_done.set()

    def fail(self, exc):
        with self.lock:
            self.error = exc
        self.all_done.set()

    def wait(self):
        self.all_done.wait()
        if self.error is not None:
            raise self.error


def _sparse_matvec(lay, cols, Lc, out):
    """``out (3, n) += sum_j Lc[j] * column cols[j]`` over CSC columns, touching only those columns.

    scipy's ``csc_matvec`` loops ``ii`` over ``Ap[j] .. Ap[j+1]``; with ``Ap`` interleaving
    (start, end) of each wanted column in descending column order, the in-between "gap" ranges run
    backwards and are empty, so only the wanted non-zeros are read (no copy of the sub-matrix).
    """
    indptr, indices, data = lay.sparse_csc()
    try:
        from scipy.sparse._sparsetools import csc_matvec
    except ImportError:  # pragma: no cover - private scipy API moved: slice instead
        sub = sp.csc_matrix((data, indices, indptr), shape=lay.shape)[:, cols]
        out += np.asarray(sub @ Lc, dtype=np.float32).T
        return
    order = np.argsort(-cols, kind="stable")
    c = cols[order]
    Ap = np.empty(2 * len(c) + 1, dtype=indptr.dtype)
    Ap[0:-1:2] = indptr[c]
    Ap[1::2] = indptr[c + 1]
    Ap[-1] = Ap[-2]
    X = np.zeros((3, 2 * len(c)), dtype=np.float32)
    X[:, 0::2] = Lc[order].T
    for ch in range(Lc.shape[1]):
        csc_matvec(lay.shape[0], 2 * len(c), Ap, indices, data, X[ch], out[ch])


def _sparse_matvec_half(lay, cols, Lc, out):
    """:func:`_sparse_matvec` over float16 codes: ``out (3, n) += sum_j Lc[j] * codes of column cols[j]``
    (the scale is applied by the caller), float64 sums, reading only the wanted columns, in groups of
    about :data:`_TILE_FLOATS` non-zeros whose codes are turned into float32 in cache (no decoded copy)."""
    indptr, indices, codes = lay.sparse_csc()
    starts, ends = indptr[cols].astype(np.int64), indptr[cols + 1].astype(np.int64)
    lens = ends - starts
    c0 = 0
    while c0 < len(cols):
        c1 = c0 + 1 + int(np.searchsorted(np.cumsum(lens[c0 + 1:]), _TILE_FLOATS))
        ln = lens[c0:c1]
        tot = int(ln.sum())
        if tot:
            take = np.repeat(starts[c0:c1] - np.concatenate([[0], np.cumsum(ln)[:-1]]), ln) + np.arange(tot)
            vals = codes[take].view(np.float16).astype(np.float32)
            rows = indices[take]
            which = np.repeat(np.arange(c0, c1), ln)
            for ch in range(Lc.shape[1]):
                out[ch] += np.bincount(rows, weights=vals * Lc[which, ch], minlength=lay.shape[0]).astype(np.float32)
        c0 = c1


def _run_jobs(layout, dense_jobs, scols, sL, threads: int, out) -> np.ndarray:
    """The numpy/scipy relight's last steps on either layout: the ``dense_jobs`` (each adds its tiles' dense part
    into ``out (3, n) float32``) and one job for the sparse columns ``scols`` with their lighting ``sL (k, 3)``
    (:func:`_sparse_matvec`, or :func:`_sparse_matvec_half` for float16 codes) run on ``threads`` threads, the
    sparse sum added, then the float16 storage's per-row scales; returns ``out``."""
    half = layout.scale is not None
    sparse_out = np.zeros_like(out) if len(scols) else None
    jobs = list(dense_jobs)
    if sparse_out is not None:
        mv = _sparse_matvec_half if half else _sparse_matvec
        jobs.append(lambda: mv(layout, scols, sL, sparse_out))
    if threads == 1 or len(jobs) <= 1:
        for j in jobs:
            j()
    else:
        list(_pool(threads).map(lambda j: j(), jobs))
    if sparse_out is not None:
        out += sparse_out
    if half:
        out *= layout.scale
    return out


def relight_columns(layout, L, threads: int | None = None, use_numba: bool | None = None) -> np.ndarray:
    """``T . L`` from a :class:`prt.transfer.TileLayout` (or a :class:`prt.transfer.ColumnLayout`), reading only
    columns where L is non-zero.

    L : (M, 3) lighting coefficients. Returns ``(n, 3) float32``. use_numba : None (default) uses
    the numba kernel when it is importable, False forces the numpy/scipy path (float32 accumulation).
    """
    from prt.geometry.raytrace import default_threads

    if use_numba is not False and numba_kernel() is not None:
        return relight_numba(layout, L, None, threads)
    threads = threads or default_threads()
    if isinstance(layout, TileLayout):
        return _tile_columns(layout, L, threads)
    n = layout.shape[0]
    dsel, dL, scols, sL = _split(layout, L)
    dL = np.ascontiguousarray(dL.T)  # (3, kd)
    out = np.zeros((3, n), dtype=np.float32)
    full = len(dsel) == len(layout.dense_cols)  # every dense column: no gather
    k = max(len(dsel), 1)
    w = int(np.clip(_TILE_FLOATS // k, 64, 8192))
    # tiles of at most w vertices inside the layout's vertex blocks (the dense pieces are block-major):
    # (block, first, end) with first / end local to the block
    tiles = [(b, lo, min(lo + w, layout.block_rows(b)[1])) for b in range(layout.n_blocks)
             for lo in range(0, layout.block_rows(b)[1], w)] if len(dsel) else []
    half = layout.scale is not None  # float16 codes: each tile turned into float32 in cache

    def dense_job(span):
        for b, lo, hi in span:
            a0 = layout.block_rows(b)[0]
            D = layout.dense_block(b)
            blk = D[:, lo:hi] if full else D[dsel, lo:hi]
            if half:
                blk = blk.view(np.float16).astype(np.float32)
            np.matmul(dL, blk, out=out[:, a0 + lo:a0 + hi])

    jobs = [lambda g=g: dense_job(tiles[g::threads]) for g in range(min(threads, len(tiles)))]
    return _run_jobs(layout, jobs, scols, sL, threads, out).T


def _tile_columns(layout, L, threads: int) -> np.ndarray:
    """:func:`relight_columns` of a :class:`~prt.transfer.blocks.TileLayout` with numpy/scipy: each tile's kept
    dense pieces times their lighting in float32 (:func:`numpy.matmul`, the codes of float16 pieces turned
    into float32 in cache, about :data:`_TILE_FLOATS` at a time), the kept sparse entries by scipy's
    ``csc_matvec`` (:func:`_sparse_matvec`; float16 codes by :func:`_sparse_matvec_half`), then the scales;
    ``(n, 3) float32`` in vertex order."""
    L = np.asarray(L)
    n, M = layout.shape
    if L.shape != (M, 3):
        raise InputError(f"L: expected ({M}, 3) lighting coefficients, got {L.shape}")
    kept = _kept(L)
    every = len(kept) == M
    where = None if every else layout.where()
    L32 = np.ascontiguousarray(L, np.float32)
    half = layout.scale is not None
    out = np.zeros((3, n), np.float32)  # layout row order

    def dense_job(tiles):
        for t in tiles:
            a, m = layout.tile_rows(t)
            D = layout.tile_dense(t)
            if every:
                cols, rows = layout.dcol[layout.dptr[t]:layout.dptr[t + 1]].astype(np.int64), None
            else:
                w = where[kept, t].astype(np.int64)
                cols, rows = kept[w >= 0], w[w >= 0]
            step = max(1, _TILE_FLOATS // max(m, 1))
            for p0 in range(0, len(cols), step):
                blk = D[p0:p0 + step] if rows is None else D[rows[p0:p0 + step]]
                if half:
                    blk = blk.view(np.float16).astype(np.float32)
                out[:, a:a + m] += L32[cols[p0:p0 + step]].T @ blk

    jobs = [lambda g=g: dense_job(range(g, layout.n_tiles, threads)) for g in range(min(threads, layout.n_tiles))]
    out = _run_jobs(layout, jobs, kept if len(layout.scol) else kept[:0], L32[kept], threads, out)
    res = np.empty((n, 3), np.float32)
    res[layout.order] = out.T
    return res


def relight(transfer, L, albedo=None, layout: bool | None = None, threads: int | None = None) -> np.ndarray:
    """Per-vertex RGB ``(n, 3) float32``.

    transfer : Transfer or csr (n, M) ; L : (M, 3) lighting coefficients (already truncated);
    albedo : (3,) or (n, 3) or None (1).
    layout : how a Transfer is relit (a bare csr matrix always takes the plain product):

        * ``None`` (default): the backend's choice (:mod:`prt.backends`): with the ``numba``
          backend, the Transfer's tile layout (:meth:`prt.transfer.Transfer.columns`, which reads
          only the kept lighting columns, Ng 2003) through the numba kernel; without it, the plain
          CSR product :func:`relight_simple`;
        * ``True``: the tile layout, through the numba kernel with the ``numba`` backend, else
          through the numpy/scipy column product (:func:`relight_columns`);
        * ``False``: the plain CSR product :func:`relight_simple`.

    The result depends only on (matrix, its row order, L, albedo, the enabled backends, layout), never on
    earlier calls: the layout is built on first use and cached on the Transfer, which changes no number.
    The paths agree to float32 rounding of their partial sums (tests/test_fast_paths.py,
    ``RELIGHT_TOLERANCE``), not bit for bit.
    """
    m = getattr(transfer, "stored", None)  # a Transfer (never decoded here), else a bare matrix
    if m is not None and layout is not False:
        if numba_kernel() is not None:
            return relight_numba(transfer.columns(), L, albedo, threads)
        if layout:
            B = relight_columns(transfer.columns(), L, threads, use_numba=False).astype(np.float64)
            if albedo is not None:
                B = B * np.asarray(albedo, dtype=np.float64)
            return B.astype(np.float32)
    return relight_simple(transfer, L, albedo)


def relight_simple(transfer, L, albedo=None) -> np.ndarray:
    """The plain product ``csr @ L`` (reference for the fast path), ``(n, 3) float32``.

    A float16 Transfer is read in its stored format: rows in tiles of about :data:`_TILE_FLOATS`
    non-zeros, each tile's codes turned into float32 in cache, multiplied by scipy, then scaled per
    vertex (no decoded copy of the whole transfer)."""
    stored = getattr(transfer, "stored", transfer)
    L = np.asarray(L)
    if getattr(stored, "storage", "float32") == "float16":
        B = _simple_half(stored, L.astype(np.float32))
    else:
        m = getattr(transfer, "matrix", transfer)
        B = np.asarray(m @ L.astype(np.float32), dtype=np.float64)
    if albedo is not None:
        B = B * np.asarray(albedo, dtype=np.float64)
    return B.astype(np.float32)


def _simple_half(c, L32) -> np.ndarray:
    """``(n, 3) float64`` product of :class:`prt.transfer.compact.CompactRows` ``c`` with ``L32 (M, 3)``."""
    n = c.shape[0]
    B = np.zeros((n, 3))
    r0 = 0
    while r0 < n:
        r1 = max(r0 + 1, int(np.searchsorted(c.indptr, c.indptr[r0] + _TILE_FLOATS, side="right")) - 1)
        r1 = min(r1, n)
        a, b = int(c.indptr[r0]), int(c.indptr[r1])
        tile = sp.csr_matrix((c.codes[a:b].view(np.float16).astype(np.float32), c.indices_of(r0, r1).astype(np.int32),
                              (c.indptr[r0:r1 + 1] - a).astype(np.int32)), shape=(r1 - r0, c.shape[1]))
        B[r0:r1] = np.asarray(tile @ L32, dtype=np.float64) * c.scale[r0:r1, None]
        r0 = r1
    return B


def relight_dense(T_pixels, cube, albedo=None) -> np.ndarray:
    """Reference pixel-domain sum: ``T_pixels (n, 6, R, R)``, ``cube (6, R, R, 3)`` -> ``(n, 3) float64``."""
    T = np.asarray(T_pixels, dtype=np.float64)
    cube = np.asarray(cube, dtype=np.float64)
    w = solid_angles(cube.shape[1])
    B = np.einsum("nfji,fjic,fji->nc", T, cube, w)
    if albedo is not None:
        B = B * np.asarray(albedo, dtype=np.float64)
    return B


__all__ = ["lighting_coefficients", "numba_kernel", "relight", "relight_columns", "relight_numba", "relight_dense", "relight_simple", "truncate"]
