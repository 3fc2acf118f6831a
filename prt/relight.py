"""Relighting: per-vertex radiance ``B = albedo * (T . L)`` in the wavelet domain.

Lighting coefficients carry the texel solid angle: ``L~ = haar(L(w) * dw)``, so with the orthonormal
basis ``sum_m T_m L~_m = sum_texels T(w) L(w) dw``, the quadrature of ``int V max(0, n.w)/pi L dw``.
"""
from __future__ import annotations

import os
import threading

import numpy as np
import scipy.sparse as sp

from .cubemap import solid_angles
from .errors import InputError
from .wavelet import haar_forward, truncate


def lighting_coefficients(cube) -> np.ndarray:
    """Cube radiance ``(6, R, R, 3)`` to wavelet coefficients of radiance times solid angle, ``(6R^2, 3) float64``."""
    cube = np.asarray(cube, dtype=np.float64)
    R = cube.shape[1]
    weighted = cube * solid_angles(R)[..., None]
    return np.stack([haar_forward(weighted[..., c]) for c in range(cube.shape[-1])], axis=-1)


#: float32 elements of transfer per tile of the numpy fallback's dense product (about 512 KB: stays in L2)
_TILE_FLOATS = 1 << 17

_POOL: dict = {}


def _pool(threads: int):
    from concurrent.futures import ThreadPoolExecutor

    if threads not in _POOL:
        _POOL[threads] = ThreadPoolExecutor(threads, thread_name_prefix="relight")
    return _POOL[threads]


# ---------------------------------------------------------------------------------------------
# numba kernel (optional fast path; compiled on first use, cached on disk)
# ---------------------------------------------------------------------------------------------

_NUMBA: dict = {}


#: dense columns summed in float32 before the partial sum is added to the float64 accumulators:
#: float32 FMAs are about twice as fast as float64 ones here (AVX2 on 2 cores), and a 32-term float32
#: sum keeps the error near 1e-7 of its magnitude (a float32 sum of all 2,000+ terms reaches 1e-5)
_F32_CHUNK = 32


def _kernel_source(njit):
    chunk = _F32_CHUNK

    @njit(cache=True, nogil=True)
    def select(L, pos, spos):  # pragma: no cover - jitted
        """Kept (non-zero) rows of L (M, 3) f64 split by storage: dense rows of D with (kd, 3) f32
        lighting, sparse column indices with (ks, 3) f64 lighting (pos, spos as in ColumnLayout)."""
        M = L.shape[0]
        kd = 0
        ks = 0
        for j in range(M):
            if L[j, 0] != 0.0 or L[j, 1] != 0.0 or L[j, 2] != 0.0:
                if pos[j] >= 0:
                    kd += 1
                else:
                    ks += 1
        dsel = np.empty(kd, np.int64)
        dL = np.empty((kd, 3), np.float32)
        ssel = np.empty(ks, np.int64)
        sL = np.empty((ks, 3), np.float64)
        kd = 0
        ks = 0
        for j in range(M):
            if L[j, 0] != 0.0 or L[j, 1] != 0.0 or L[j, 2] != 0.0:
                if pos[j] >= 0:
                    dsel[kd] = pos[j]
                    for c in range(3):
                        dL[kd, c] = np.float32(L[j, c])
                    kd += 1
                else:
                    ssel[ks] = spos[j]
                    for c in range(3):
                        sL[ks, c] = L[j, c]
                    ks += 1
        return dsel, dL, ssel, sL

    @njit(fastmath=True, cache=True, nogil=True)
    def block_kernel(b0, b1, D, dsel, dL, sptr, srow, sval, ssel, sL, Ks, block, alb, out):  # pragma: no cover
        """Vertex blocks b0 .. b1-1 of out (n, 3) f32 = (sum_j dL[j] D[dsel[j]] + sparse part) * alb.

        D (Kd, n) f32; sptr (nb*Ks+1,) i64 (Ks sparse columns); srow (nnz,) u16; sval (nnz,) f32;
        alb (1 or n, 3) f64. float64 accumulators in L1; dense columns four at a time into float32
        partial sums of ``chunk`` columns; then the block's non-zeros of the kept sparse columns.
        """
        n = out.shape[0]
        kd = dsel.shape[0]
        ks = ssel.shape[0]
        kd4 = kd - kd % 4
        per_vertex = alb.shape[0] > 1
        for b in range(b0, b1):
            a = b * block
            m = min(n, a + block) - a
            a0 = np.zeros(m, np.float64)
            a1 = np.zeros(m, np.float64)
            a2 = np.zeros(m, np.float64)
            t0 = np.empty(m, np.float32)
            t1 = np.empty(m, np.float32)
            t2 = np.empty(m, np.float32)
            for c0 in range(0, kd4, chunk):
                t0[:] = 0.0
                t1[:] = 0.0
                t2[:] = 0.0
                for jj in range(c0, min(c0 + chunk, kd4), 4):
                    r0 = D[dsel[jj], a:a + m]
                    r1 = D[dsel[jj + 1], a:a + m]
                    r2 = D[dsel[jj + 2], a:a + m]
                    r3 = D[dsel[jj + 3], a:a + m]
                    l00, l01, l02 = dL[jj, 0], dL[jj, 1], dL[jj, 2]
                    l10, l11, l12 = dL[jj + 1, 0], dL[jj + 1, 1], dL[jj + 1, 2]
                    l20, l21, l22 = dL[jj + 2, 0], dL[jj + 2, 1], dL[jj + 2, 2]
                    l30, l31, l32 = dL[jj + 3, 0], dL[jj + 3, 1], dL[jj + 3, 2]
                    for v in range(m):
                        x0 = r0[v]
                        x1 = r1[v]
                        x2 = r2[v]
                        x3 = r3[v]
                        t0[v] += l00 * x0 + l10 * x1 + l20 * x2 + l30 * x3
                        t1[v] += l01 * x0 + l11 * x1 + l21 * x2 + l31 * x3
                        t2[v] += l02 * x0 + l12 * x1 + l22 * x2 + l32 * x3
                for v in range(m):
                    a0[v] += t0[v]
                    a1[v] += t1[v]
                    a2[v] += t2[v]
            for jj in range(kd4, kd):
                r0 = D[dsel[jj], a:a + m]
                l00, l01, l02 = np.float64(dL[jj, 0]), np.float64(dL[jj, 1]), np.float64(dL[jj, 2])
                for v in range(m):
                    x0 = np.float64(r0[v])
                    a0[v] += l00 * x0
                    a1[v] += l01 * x0
                    a2[v] += l02 * x0
            base = b * Ks
            for jj in range(ks):
                s = ssel[jj]
                l00, l01, l02 = sL[jj, 0], sL[jj, 1], sL[jj, 2]
                for i in range(sptr[base + s], sptr[base + s + 1]):
                    r = np.int64(srow[i])
                    x0 = np.float64(sval[i])
                    a0[r] += l00 * x0
                    a1[r] += l01 * x0
                    a2[r] += l02 * x0
            for v in range(m):
                q = a + v if per_vertex else 0
                out[a + v, 0] = np.float32(a0[v] * alb[q, 0])
                out[a + v, 1] = np.float32(a1[v] * alb[q, 1])
                out[a + v, 2] = np.float32(a2[v] * alb[q, 2])

    return select, block_kernel


def numba_kernel():
    """The compiled relight kernel, or None when numba is not importable (then the scipy path is used).

    Set ``PRT_NO_NUMBA=1`` to force the fallback.
    """
    if "kernel" not in _NUMBA:
        kernel = None
        if not os.environ.get("PRT_NO_NUMBA"):
            try:
                from numba import njit

                kernel = _kernel_source(njit)
                _warm_up(kernel)  # compile (or load the on-disk cache) now, so a failure falls back here
            except Exception:  # noqa: BLE001 - numba missing or broken: the scipy path is exact too
                kernel = None
        _NUMBA["kernel"] = kernel
    return _NUMBA["kernel"]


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
    from .raytrace import default_threads

    kernels = numba_kernel()
    if kernels is None:
        raise RuntimeError("numba is not available (pip install numba), or PRT_NO_NUMBA is set")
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


# ---------------------------------------------------------------------------------------------
# numpy / scipy fallback
# ---------------------------------------------------------------------------------------------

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
    from .raytrace import default_threads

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
    layout : use the Transfer's column layout (:meth:`prt.transfer.Transfer.columns`), which reads
        only the kept lighting columns (Ng 2003), with the numba kernel when numba is importable.
        None (default): from the second relight of the same Transfer on (building it costs a few
        plain products, so a single relight does not pay it).
    """
    m = getattr(transfer, "matrix", None)
    if m is not None:
        if layout is None:
            transfer._n_relights = getattr(transfer, "_n_relights", 0) + 1
            layout = transfer._layout is not None or transfer._n_relights >= 2
        if layout:
            lay = transfer.columns()
            if numba_kernel() is not None:
                return relight_numba(lay, L, albedo, threads)
            B = relight_columns(lay, L, threads, use_numba=False).astype(np.float64)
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
