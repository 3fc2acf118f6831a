"""Per-vertex transfer: ``T[v, texel] = V(x_v, w) * max(0, n_v . w) / pi`` on a cube map, wavelet
transformed and sparsified (albedo is applied at relighting).

The precomputed data of the paper is the sparse matrix of wavelet coefficients; its byte size
(:attr:`Transfer.nbytes`: values, column indices and row pointers) is the "precomputed data size".
"""
from __future__ import annotations

import os
import threading
import time
from collections import deque
from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp

from .cubemap import check_resolution, texel_directions
from .errors import InputError

#: Default sparsification: a wavelet coefficient is dropped when its magnitude is below this
#: fraction of the largest coefficient magnitude of the same vertex. Chosen by measurement on the
#: default scene at R = 32 with all lighting terms (tests/test_transfer.py::test_default_threshold_error):
#: threshold -> relit-image relative RMSE added, bytes per vertex:
#: 1e-3 -> 1.4e-2, 7.7 KB; 3e-4 -> 1.2e-3, 12.2 KB; 1e-4 -> 1.0e-3, 14.4 KB; 3e-5 -> 1.4e-4, 15.8 KB.
#: 3e-5 is the largest tried that adds < 0.1 %. (A sharp sun multiplies the fine-scale transfer
#: coefficients around it by very large lighting coefficients, so they cannot be dropped freely.)
DEFAULT_REL_THRESHOLD = 3e-5

#: Ray origins are offset along the normal by this fraction of the scene's bounding-box diagonal.
RAY_OFFSET_FRACTION = 1e-4

#: vertices per precompute chunk. Bounds memory: each worker holds chunk * 6R^2 * 28 bytes of
#: scratch (float32 ray origins/directions, texel ids) and each of the 2 x threads chunks in
#: flight chunk * 6R^2 * 8 bytes of CSR pieces (2.4 MB per chunk at R = 32); on 2 cores 32 .. 128
#: measured alike (``prt-harness bench``), 64 keeps the scratch at 11 MB per worker
VERTEX_CHUNK = 64


@dataclass
class Transfer:
    """Sparse wavelet-domain transfer of n vertices.

    matrix : scipy.sparse.csr_matrix (n, 6 R^2) float32
    """

    matrix: sp.csr_matrix
    R: int
    rel_threshold: float = DEFAULT_REL_THRESHOLD
    rays: int = 0
    """visibility rays cast to compute it"""
    seconds: float = 0.0
    """wall time of its precompute"""
    sqnorms: np.ndarray | None = field(default=None, repr=False, compare=False)
    """(n,) float64 squared row norms when the precompute gave them (bit-identical to
    :func:`prt.criteria.row_sqnorms`), else None"""
    _layout: object = field(default=None, repr=False, compare=False)
    """cached :class:`ColumnLayout` for relighting (built on first use; rebuild if matrix changes)"""

    def columns(self) -> "ColumnLayout":
        """The transfer laid out by lighting coefficient (Ng 2003), built once and cached."""
        if self._layout is None or self._layout.shape != self.matrix.shape:
            self._layout = ColumnLayout(self.matrix)
        return self._layout

    def layout_nbytes(self) -> int:
        return self.columns().nbytes

    def touched_bytes(self, cols) -> int:
        """Bytes of the column layout a relight with lighting coefficients ``cols`` reads."""
        return self.columns().touched_bytes(cols)

    @property
    def n(self) -> int:
        return self.matrix.shape[0]

    @property
    def nbytes(self) -> int:
        """Bytes of the sparse data: float32 values + int32 column indices + row pointers."""
        m = self.matrix
        return int(m.data.nbytes + m.indices.nbytes + m.indptr.nbytes)

    @property
    def nnz(self) -> int:
        return int(self.matrix.nnz)

    def subset(self, rows) -> "Transfer":
        return Transfer(self.matrix[rows], self.R, self.rel_threshold, 0, 0.0)

    @staticmethod
    def vstack(parts, R=None, rel_threshold=DEFAULT_REL_THRESHOLD) -> "Transfer":
        parts = [p for p in parts if p is not None]
        R = R or parts[0].R
        if not parts:
            return Transfer(sp.csr_matrix((0, 6 * R * R), dtype=np.float32), R, rel_threshold)
        m = sp.vstack([p.matrix for p in parts], format="csr").astype(np.float32)
        return Transfer(m, R, parts[0].rel_threshold, sum(p.rays for p in parts), sum(p.seconds for p in parts))

    def save(self, path) -> None:
        """Write to ``.npz`` atomically."""
        from .io import save_npz_atomic

        m = self.matrix
        save_npz_atomic(path, data=m.data, indices=m.indices, indptr=m.indptr, shape=np.array(m.shape),
                        R=np.array(self.R), rel_threshold=np.array(self.rel_threshold),
                        rays=np.array(self.rays), seconds=np.array(self.seconds))

    @staticmethod
    def load(path) -> "Transfer":
        try:
            with np.load(path) as z:
                m = sp.csr_matrix((z["data"], z["indices"], z["indptr"]), shape=tuple(z["shape"]))
                return Transfer(m, int(z["R"]), float(z["rel_threshold"]), int(z["rays"]), float(z["seconds"]))
        except Exception as exc:
            raise InputError(f"{os.fspath(path)}: not a readable transfer cache ({type(exc).__name__})") from None


#: a column is stored dense (4 bytes a row) when at least this fraction of its rows are non-zero
#: (sparse storage costs 6 bytes a non-zero: float32 value and uint16 row within its vertex block;
#: the dense inner loop is also several times faster per element than the sparse scatter, so the
#: break-even is taken below 2/3. On the default scene the column fills are bimodal, < 0.5 or > 0.8,
#: so any value in 0.5 .. 0.8 gives the same layout)
DENSE_FILL = 0.5

#: vertices per block of the relight kernel: a block's three float64 accumulators (24 KB) stay in L1
#: and a dense column's piece of a block is 4 KB contiguous; must be <= 65536 (uint16 local rows)
RELIGHT_BLOCK = 1024


class ColumnLayout:
    """Transfer stored by lighting coefficient, so a relight reads only the kept columns (Ng 2003).

    Columns with fill >= :data:`DENSE_FILL` form a dense block ``dense (Kd, n) float32`` (one
    contiguous row per column, ``dense_cols (Kd,)`` their lighting indices). The other columns,
    ``sparse_cols (Ks,)``, are stored per vertex block of :data:`RELIGHT_BLOCK` rows: the non-zeros
    of block ``b`` and sparse column ``s`` are ``sval[sptr[b*Ks + s] : sptr[b*Ks + s + 1]]``
    (float32) at local rows ``srow`` (uint16, row - b * block), so a block is done entirely in cache.

    ``pos (M,) int64``: index into ``dense`` or -1; ``spos (M,) int64``: index into ``sparse_cols``
    or -1.

    matrix : csr (n, M) float32
    """

    def __init__(self, matrix, block: int = RELIGHT_BLOCK):
        if not 1 <= block <= 65536:
            raise InputError(f"block: must be in 1 .. 65536 (uint16 local rows), got {block}")
        csc = sp.csc_matrix(matrix, dtype=np.float32)
        csc.sort_indices()
        self.shape = tuple(matrix.shape)
        self.block = int(block)
        n, M = self.shape
        counts = np.diff(csc.indptr)
        is_dense = (counts >= DENSE_FILL * max(n, 1)) & (counts > 0)
        self.dense_cols = np.flatnonzero(is_dense)
        self.pos = np.full(M, -1, dtype=np.int64)
        self.pos[self.dense_cols] = np.arange(len(self.dense_cols))
        self.dense = np.zeros((len(self.dense_cols), n), dtype=np.float32)
        for a in range(0, len(self.dense_cols), 256):  # bounded temporaries
            cols = self.dense_cols[a:a + 256]
            self.dense[a:a + len(cols)] = csc[:, cols].toarray().T
        keep = ~is_dense
        self.sparse_cols = np.flatnonzero(keep)
        self.spos = np.full(M, -1, dtype=np.int64)
        self.spos[self.sparse_cols] = np.arange(len(self.sparse_cols))
        Ks = len(self.sparse_cols)
        self.n_blocks = max(1, -(-n // self.block))
        mask = np.repeat(keep, counts)
        rows = csc.indices[mask].astype(np.int64)
        scol = np.repeat(self.spos[keep], counts[keep])
        blk = rows // self.block
        order = np.argsort(blk, kind="stable")  # CSC order is (column, row): now (block, column, row)
        key = blk[order] * Ks + scol[order]
        self.sptr = np.zeros(self.n_blocks * Ks + 1, dtype=np.int64)
        np.cumsum(np.bincount(key, minlength=self.n_blocks * Ks), out=self.sptr[1:])
        self.srow = (rows[order] - blk[order] * self.block).astype(np.uint16)
        self.sval = csc.data[mask][order]
        self.counts = counts
        self._csc = None

    @property
    def nbytes(self) -> int:
        return int(self.dense.nbytes + self.sptr.nbytes + self.srow.nbytes + self.sval.nbytes)

    def touched_bytes(self, cols) -> int:
        """Bytes a relight over lighting columns ``cols`` reads: dense rows, sparse values + rows, pointers."""
        cols = np.asarray(cols, dtype=np.int64)
        d = self.pos[cols] >= 0
        s = cols[~d]
        per_nz = self.sval.itemsize + self.srow.itemsize
        return (int(d.sum()) * self.shape[0] * self.dense.itemsize + int(self.counts[s].sum()) * per_nz
                + len(s) * self.n_blocks * 2 * self.sptr.itemsize)

    def sparse_csc(self):
        """The sparse columns as CSC over all M columns (for the scipy fallback), built once.

        Returns (indptr (M+1,), indices (nnz,) both int32 (int64 past 2^31 non-zeros), data (nnz,) float32).
        """
        if self._csc is None:
            n, M = self.shape
            Ks = len(self.sparse_cols)
            seg = np.diff(self.sptr)
            b_of = np.repeat(np.arange(self.n_blocks * Ks) // max(Ks, 1), seg)
            s_of = np.repeat(np.arange(self.n_blocks * Ks) % max(Ks, 1), seg)
            rows = b_of * self.block + self.srow
            cols = self.sparse_cols[s_of] if Ks else np.zeros(0, np.int64)
            m = sp.csc_matrix((self.sval, (rows, cols)), shape=(n, M), dtype=np.float32)
            m.sort_indices()
            idx = np.int32 if m.nnz < np.iinfo(np.int32).max else np.int64  # scipy kernels want one dtype
            self._csc = (m.indptr.astype(idx), m.indices.astype(idx), m.data)
        return self._csc


class RowStore:
    """CSR rows appended pass by pass into buffers that grow by doubling (amortised O(nnz) copying,
    against O(passes x nnz) for re-concatenating the whole matrix each pass). ``rows_hint``: the
    expected final row count (budget mode), so the first buffers are sized for it (1.25 x the first
    block's non-zeros per row; untouched pages of ``np.empty`` cost no memory). ``csr()`` is a view of
    the rows so far (no copy); ``final()`` the float32 matrix (views when at least half the buffer is
    used, else trimmed copies; the unused tail of ``np.empty`` was never touched, so it holds no memory)."""

    def __init__(self, first, rows_hint=None):
        first = first.tocsr()
        self.shape1 = first.shape[1]
        self.dtype = np.result_type(first.data.dtype, np.float32)
        self.data = np.empty(0, self.dtype)
        self.indices = np.empty(0, np.int32)
        self.indptr = np.zeros(1, np.int64)
        self.n = self.nnz = 0
        self.canonical = True
        if rows_hint is not None and rows_hint > first.shape[0] and first.shape[0]:
            cap = int(1.25 * first.nnz / first.shape[0] * rows_hint) + first.nnz
            self.data = np.empty(cap, self.dtype)
            self.indices = np.empty(cap, np.int32 if cap < np.iinfo(np.int32).max else np.int64)
            self.indptr = np.zeros(int(rows_hint) + 1, np.int64)
        self.append(first)

    def append(self, B):
        """Append the rows of a CSR matrix ``B (r, M)``."""
        B = B.tocsr()
        if B.shape[1] != self.shape1:
            raise ValueError("row store: column count differs")
        self.canonical = self.canonical and bool(B.has_canonical_format)
        self.append_pieces(B.data, B.indices, np.diff(B.indptr))

    def append_pieces(self, data, indices, counts):
        """Append ``len(counts)`` rows given as their concatenated ``data (nnz,)``, ``indices (nnz,)``
        (sorted within rows) and ``counts (r,)`` non-zeros per row (what the precompute's chunks give)."""
        nnz = self.nnz + len(data)
        r = len(counts)
        if nnz >= np.iinfo(np.int32).max and self.indices.dtype == np.int32:
            self.indices = self.indices.astype(np.int64)
        if nnz > len(self.data):
            cap = max(nnz, 2 * len(self.data))
            self.data = _grow(self.data, cap, self.nnz)
            self.indices = _grow(self.indices, cap, self.nnz)
        if self.n + r + 1 > len(self.indptr):
            self.indptr = _grow(self.indptr, max(self.n + r + 1, 2 * len(self.indptr)), self.n + 1)
        self.data[self.nnz:nnz] = data
        self.indices[self.nnz:nnz] = indices
        np.cumsum(counts, out=self.indptr[self.n + 1:self.n + 1 + r])
        self.indptr[self.n + 1:self.n + 1 + r] += self.nnz
        self.n += r
        self.nnz = nnz

    def rows(self, r0, r1=None):
        """CSR matrix ``(r1 - r0, M)`` of rows ``r0..r1-1`` whose data and indices are views of the
        store's buffers (valid until the buffers grow; the row pointers are a rebased copy)."""
        r1 = self.n if r1 is None else r1
        a, b = int(self.indptr[r0]), int(self.indptr[r1])
        idx = self.indices.dtype
        # assigned after construction: scipy's constructor copies views of a buffer twice their size
        # or more (_prune_array), which a pass's rows in the refinement's store always are
        m = sp.csr_matrix((r1 - r0, self.shape1), dtype=self.dtype)
        m.indices, m.data = self.indices[a:b], self.data[a:b]
        m.indptr = (self.indptr[r0:r1 + 1] - a).astype(idx)
        m.has_sorted_indices = m.has_canonical_format = self.canonical
        return m

    def view(self):
        """:class:`prt.criteria.CSRView` of the rows so far (no copy, no scipy checks)."""
        from .criteria import CSRView

        return CSRView(self.data[:self.nnz], self.indices[:self.nnz], self.indptr[:self.n + 1],
                       (self.n, self.shape1), self.canonical)

    def csr(self):
        """All rows so far as a CSR matrix viewing the buffers (:meth:`rows`)."""
        return self.rows(0)

    def final(self):
        idx = np.int32 if self.nnz < np.iinfo(np.int32).max else np.int64
        copy = self.nnz < len(self.data) // 2  # scipy's own rule (_prune_array): it copies such views anyway
        return sp.csr_matrix((self.data[:self.nnz].astype(np.float32, copy=copy),
                              self.indices[:self.nnz].astype(idx, copy=copy), self.indptr[:self.n + 1].astype(idx)),
                             shape=(self.n, self.shape1), copy=False)


def _grow(a, cap, used):
    out = np.empty(cap, a.dtype)
    out[:used] = a[:used]
    return out


def sparsify(coeffs, rel_threshold: float = DEFAULT_REL_THRESHOLD) -> sp.csr_matrix:
    """Drop coefficients with ``|c| < rel_threshold * max_m |c_m|`` per row.

    coeffs : (n, M) float dense wavelet coefficients. Returns csr (n, M) float32.
    """
    c = np.asarray(coeffs, dtype=np.float32)
    if rel_threshold < 0:
        raise InputError(f"rel_threshold: must be >= 0, got {rel_threshold}")
    amax = np.abs(c).max(axis=1, keepdims=True)
    keep = np.abs(c) >= rel_threshold * amax
    keep &= c != 0
    rows, cols = np.nonzero(keep)
    return sp.csr_matrix((c[rows, cols], (rows, cols)), shape=c.shape, dtype=np.float32)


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


def haar_cube_f32(x) -> np.ndarray:
    """Fast float32 orthonormal Haar of cube signals, same layout as :func:`prt.wavelet.haar_forward`.

    x : (B, 6, R, R) float32 -> (B, 6 R^2) float32. Pure numpy pyramid (sum/difference of pairs,
    along columns then rows, per level); about 4x faster than PyWavelets plus ``coeffs_to_array`` on
    small batches, and it releases the GIL in every ufunc so worker threads overlap.
    """
    a = np.asarray(x, dtype=np.float32)
    B, R = a.shape[0], a.shape[-1]
    out = np.empty((B, 6, R, R), np.float32)
    n = R
    while n > 1:
        h = n // 2
        a5 = a.reshape(B, 6, n, h, 2)
        s = (a5[..., 0] + a5[..., 1]).reshape(B, 6, h, 2, h)  # pairs along x summed
        d = (a5[..., 0] - a5[..., 1]).reshape(B, 6, h, 2, h)  # pairs along x differenced
        s0, s1, d0, d1 = s[:, :, :, 0], s[:, :, :, 1], d[:, :, :, 0], d[:, :, :, 1]
        np.multiply(s0 - s1, 0.5, out=out[:, :, h:n, 0:h])
        np.multiply(d0 + d1, 0.5, out=out[:, :, 0:h, h:n])
        np.multiply(d0 - d1, 0.5, out=out[:, :, h:n, h:n])
        a = (s0 + s1) * np.float32(0.5)
        n = h
    out[:, :, 0, 0] = a[:, :, 0, 0]
    return out.reshape(B, 6 * R * R)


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


#: set False (or ``PRT_NO_NUMBA=1``) to use the numpy chunk path (the tests compare both)
USE_NUMBA = True

#: set False (or ``PRT_NO_DIRECT_EMBREE=1``) to trace through embreex calls instead of the fused
#: kernel's own rtcOccluded8 packets (:mod:`prt._embree`; the tests compare both)
USE_DIRECT_EMBREE = True

_KERNELS: dict = {}


def _kernels():
    """The numba kernel module :mod:`prt._transfer_kernels` (self-checked), or None without numba."""
    if "k" not in _KERNELS:
        k = None
        if not os.environ.get("PRT_NO_NUMBA"):
            try:
                import importlib

                k = importlib.import_module(__package__ + "._transfer_kernels")  # imports numba
                if USE_DIRECT_EMBREE:
                    k.bind_embree()
                _warm_kernels(k)
            except Exception:  # noqa: BLE001 - numba missing or broken: the numpy path gives the same numbers
                k = None
        _KERNELS["k"] = k
    return _KERNELS["k"]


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
            from ._embree import DirectScene
            from .raytrace import RayCaster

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
    if not USE_NUMBA or _kernels() is None:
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
        from ._transfer_kernels import ray8_buffer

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
    from .raytrace import RayCaster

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

    from .raytrace import default_threads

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
    kern = _kernels() if USE_NUMBA else None
    direct = None
    if kern is not None and caster is not None and USE_DIRECT_EMBREE and getattr(kern, "FUSED", False):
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
