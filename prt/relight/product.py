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

#: float32 elements of transfer per tile of the numpy fallback's dense product (about 512 KB: stays in L2)
_TILE_FLOATS = 1 << 17


_POOL: dict = {}


def _pool(threads: int):
    from concurrent.futures import ThreadPoolExecutor

    if threads not in _POOL:
        _POOL[threads] = ThreadPoolExecutor(threads, thread_name_prefix="relight")
    return _POOL[threads]


def numba_kernel():
    """The compiled relight kernels ``(select, block_kernel)`` when the ``numba`` backend is enabled
    (:mod:`prt.backends`) and they load (:func:`_load_kernel`), else None (then the numpy/scipy
    product is used)."""
    return _load_kernel() if backends.enabled("numba") else None


@functools.cache
def _load_kernel():
    """Import :mod:`prt.backends.relight_kernels` and compile (or load the on-disk cache of) both
    kernels now (:func:`_warm_up`), once per process; ``None`` when any of it fails."""
    try:
        k = importlib.import_module("prt.backends.relight_kernels")  # imports numba
        kernel = (k.select, k.block_kernel)
        _warm_up(kernel)
    except Exception:  # noqa: BLE001 - numba broken: the scipy path is exact too
        return None
    return kernel


def _warm_up(kernels) -> None:
    """Call both kernels once on a 2-vertex, 2-column problem with the argument types of real use."""
    select, block_kernel = kernels
    pos = np.array([0, -1], np.int64)
    spos = np.array([-1, 0], np.int64)
    dsel, dL, ssel, sL = select(np.ones((2, 3)), pos, spos)
    out = np.empty((2, 3), np.float32)
    block_kernel(0, 1, np.ones((1, 2), np.float32), dsel, dL, np.array([0, 1], np.int64), np.zeros(1, np.uint16),
                 np.ones(1, np.float32), ssel, sL, 1, 1024, np.ones((1, 3)), out)
    if not np.allclose(out, [[2, 2, 2], [1, 1, 1]]):
        raise RuntimeError(f"numba relight kernel self-check failed: {out.tolist()}")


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

    layout : :class:`prt.transfer.ColumnLayout`; L : (M, 3) lighting coefficients (rows that are
    all zero are not read); albedo : (3,), (n, 3) or None. Raises RuntimeError without numba.

    Vertex blocks are claimed one at a time by the calling thread and ``threads - 1`` pool workers
    (each block is one GIL-free kernel call). The caller never waits for a worker to start: on a
    machine whose cores are busy with other work, a worker that is not scheduled in time simply
    claims nothing, so a relight is never slower than the single-threaded one (a fixed split over
    threads, e.g. numba's ``prange``, waits for the slowest thread: 10x slower under such load).
    """
    from prt.geometry.raytrace import default_threads

    kernels = numba_kernel()
    if kernels is None:
        raise RuntimeError("the numba backend is not available (pip install numba) or not enabled (prt.backends)")
    select, block_kernel = kernels
    n, M = layout.shape
    L = np.asarray(L)
    if L.shape != (M, 3):
        raise InputError(f"L: expected ({M}, 3) lighting coefficients, got {L.shape}")
    alb = _albedo_rows(albedo, n)
    out = np.empty((n, 3), dtype=np.float32)
    if n == 0:
        return out
    dsel, dL, ssel, sL = select(np.ascontiguousarray(L, dtype=np.float64), layout.pos, layout.spos)
    args = (layout.dense, dsel, dL, layout.sptr, layout.srow, layout.sval, ssel, sL, len(layout.sparse_cols),
            layout.block, alb, out)
    nb = -(-n // layout.block)
    threads = max(1, min(threads or default_threads(), nb))
    if threads == 1:
        block_kernel(0, nb, *args)
        return out
    state = _Claims(nb)

    def work():
        try:
            while (b := state.claim()) is not None:
                block_kernel(b, b + 1, *args)
                state.finish()
        except BaseException as exc:  # pragma: no cover - surfaced by the caller
            state.fail(exc)

    pool = _pool(threads - 1)
    for _ in range(threads - 1):
        pool.submit(work)
    work()
    state.wait()
    return out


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


def relight_columns(layout, L, threads: int | None = None, use_numba: bool | None = None) -> np.ndarray:
    """``T . L`` from a :class:`prt.transfer.ColumnLayout`, reading only columns where L is non-zero.

    L : (M, 3) lighting coefficients. Returns ``(n, 3) float32``. use_numba : None (default) uses
    the numba kernel when it is importable, False forces the numpy/scipy path (float32 accumulation).
    """
    from prt.geometry.raytrace import default_threads

    if use_numba is not False and numba_kernel() is not None:
        return relight_numba(layout, L, None, threads)
    threads = threads or default_threads()
    n = layout.shape[0]
    dsel, dL, scols, sL = _split(layout, L)
    dL = np.ascontiguousarray(dL.T)  # (3, kd)
    out = np.zeros((3, n), dtype=np.float32)
    full = len(dsel) == len(layout.dense_cols)  # every dense column: no gather
    k = max(len(dsel), 1)
    w = int(np.clip(_TILE_FLOATS // k, 64, 8192))
    tiles = [(a, min(n, a + w)) for a in range(0, n, w)] if len(dsel) else []
    D = layout.dense

    def dense_job(span):
        for a, b in span:
            blk = D[:, a:b] if full else D[dsel, a:b]
            np.matmul(dL, blk, out=out[:, a:b])

    sparse_out = np.zeros((3, n), dtype=np.float32) if len(scols) else None
    jobs = [lambda g=g: dense_job(tiles[g::threads]) for g in range(min(threads, len(tiles)))]
    if sparse_out is not None:
        jobs.append(lambda: _sparse_matvec(layout, scols, sL, sparse_out))
    if threads == 1 or len(jobs) <= 1:
        for j in jobs:
            j()
    else:
        list(_pool(threads).map(lambda j: j(), jobs))
    if sparse_out is not None:
        out += sparse_out
    return out.T


def relight(transfer, L, albedo=None, layout: bool | None = None, threads: int | None = None) -> np.ndarray:
    """Per-vertex RGB ``(n, 3) float32``.

    transfer : Transfer or csr (n, M) ; L : (M, 3) lighting coefficients (already truncated);
    albedo : (3,) or (n, 3) or None (1).
    layout : how a Transfer is relit (a bare csr matrix always takes the plain product):

        * ``None`` (default): the backend's choice (:mod:`prt.backends`): with the ``numba``
          backend, the Transfer's column layout (:meth:`prt.transfer.Transfer.columns`, which reads
          only the kept lighting columns, Ng 2003) through the numba kernel; without it, the plain
          CSR product :func:`relight_simple`;
        * ``True``: the column layout, through the numba kernel with the ``numba`` backend, else
          through the numpy/scipy column product (:func:`relight_columns`);
        * ``False``: the plain CSR product :func:`relight_simple`.

    The result depends only on (matrix, L, albedo, the enabled backends, layout), never on earlier
    calls: the layout is built on first use and cached on the Transfer, which changes no number.
    The paths agree to float32 rounding of their partial sums (tests/test_fast_paths.py,
    ``RELIGHT_TOLERANCE``), not bit for bit.
    """
    m = getattr(transfer, "matrix", None)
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
    """The plain product ``csr @ L`` (reference for the fast path), ``(n, 3) float32``."""
    m = getattr(transfer, "matrix", transfer)
    L = np.asarray(L)
    B = np.asarray(m @ L.astype(np.float32), dtype=np.float64)
    if albedo is not None:
        B = B * np.asarray(albedo, dtype=np.float64)
    return B.astype(np.float32)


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
