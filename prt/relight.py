"""Relighting: per-vertex radiance ``B = albedo * (T . L)`` in the wavelet domain.

Lighting coefficients carry the texel solid angle: ``L~ = haar(L(w) * dw)``, so with the orthonormal
basis ``sum_m T_m L~_m = sum_texels T(w) L(w) dw``, the quadrature of ``int V max(0, n.w)/pi L dw``.
"""
from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from .cubemap import solid_angles
from .wavelet import haar_forward, truncate


def lighting_coefficients(cube) -> np.ndarray:
    """Cube radiance ``(6, R, R, 3)`` to wavelet coefficients of radiance times solid angle, ``(6R^2, 3) float64``."""
    cube = np.asarray(cube, dtype=np.float64)
    R = cube.shape[1]
    weighted = cube * solid_angles(R)[..., None]
    return np.stack([haar_forward(weighted[..., c]) for c in range(cube.shape[-1])], axis=-1)


#: float32 elements of transfer per tile of the dense product (about 512 KB: stays in L2)
_TILE_FLOATS = 1 << 17

_POOL: dict = {}


def _pool(threads: int):
    from concurrent.futures import ThreadPoolExecutor

    if threads not in _POOL:
        _POOL[threads] = ThreadPoolExecutor(threads, thread_name_prefix="relight")
    return _POOL[threads]


def _sparse_matvec(lay, cols, Lc, out):
    """``out (3, n) += sum_j Lc[j] * column cols[j]`` over CSC columns, touching only those columns.

    scipy's ``csc_matvec`` loops ``ii`` over ``Ap[j] .. Ap[j+1]``; with ``Ap`` interleaving
    (start, end) of each wanted column in descending column order, the in-between "gap" ranges run
    backwards and are empty, so only the wanted non-zeros are read (no copy of the sub-matrix).
    """
    try:
        from scipy.sparse._sparsetools import csc_matvec
    except ImportError:  # pragma: no cover - private scipy API moved: slice instead
        sub = sp.csc_matrix((lay.data, lay.indices, lay.indptr), shape=lay.shape)[:, cols]
        out += np.asarray(sub @ Lc, dtype=np.float32).T
        return
    order = np.argsort(-cols, kind="stable")
    c = cols[order]
    Ap = np.empty(2 * len(c) + 1, dtype=lay.indptr.dtype)
    Ap[0:-1:2] = lay.indptr[c]
    Ap[1::2] = lay.indptr[c + 1]
    Ap[-1] = Ap[-2]
    X = np.zeros((3, 2 * len(c)), dtype=np.float32)
    X[:, 0::2] = Lc[order].T
    for ch in range(Lc.shape[1]):
        csc_matvec(lay.shape[0], 2 * len(c), Ap, lay.indices, lay.data, X[ch], out[ch])


def relight_columns(layout, L, threads: int | None = None) -> np.ndarray:
    """``T . L`` from a :class:`prt.transfer.ColumnLayout`, reading only columns where L is non-zero.

    L : (M, 3) lighting coefficients. Returns ``(n, 3) float32`` (float32 accumulation).
    """
    from .raytrace import default_threads

    threads = threads or default_threads()
    L = np.asarray(L)
    n = layout.shape[0]
    nz = np.flatnonzero(np.any(L != 0, axis=1))
    p = layout.pos[nz]
    dsel, dL = p[p >= 0], np.ascontiguousarray(L[nz[p >= 0]].T, dtype=np.float32)  # (3, kd)
    scols, sL = nz[p < 0], L[nz[p < 0]].astype(np.float32)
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


def relight(transfer, L, albedo=None, layout: bool | None = None) -> np.ndarray:
    """Per-vertex RGB ``(n, 3) float32``.

    transfer : Transfer or csr (n, M) ; L : (M, 3) lighting coefficients (already truncated);
    albedo : (3,) or (n, 3) or None (1).
    layout : use the Transfer's column layout (:meth:`prt.transfer.Transfer.columns`), which reads
        only the kept lighting columns (Ng 2003). None (default): from the second relight of the same
        Transfer on (building it costs a few plain products, so a single relight does not pay it).
    """
    m = getattr(transfer, "matrix", None)
    if m is not None:
        if layout is None:
            transfer._n_relights = getattr(transfer, "_n_relights", 0) + 1
            layout = transfer._layout is not None or transfer._n_relights >= 2
        if layout:
            B = relight_columns(transfer.columns(), L).astype(np.float64)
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


__all__ = ["lighting_coefficients", "relight", "relight_columns", "relight_dense", "relight_simple", "truncate"]
