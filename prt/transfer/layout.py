"""The transfer laid out by lighting coefficient (Ng et al. 2003), so a relight reads only the kept
columns: dense rows for well-filled columns, per-vertex-block sparse storage for the rest."""
from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from prt.errors import InputError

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

    Columns with fill >= :data:`DENSE_FILL` (``dense_cols (Kd,)``, their lighting indices) are stored
    dense, block-major: ``dense (Kd * n,) float32`` holds, for vertex block ``b`` (rows ``a = b * block``
    .. ``a + m``), its ``Kd`` pieces of ``m`` values one after the other from ``a * Kd`` on, so the piece
    of dense column ``j`` in block ``b`` is ``dense[a * Kd + j * m : a * Kd + (j + 1) * m]``
    (:meth:`dense_block` is that block as a ``(Kd, m)`` view). A relight of all terms then reads one
    sequential stream per block instead of ``Kd`` short pieces a column apart (a ``(Kd, n)`` array, the
    ``baseline``); ``prt-harness bench`` prints what that gains (``layout_speedup_float32_kall``). The
    other columns,
    ``sparse_cols (Ks,)``, are stored per vertex block of :data:`RELIGHT_BLOCK` rows: the non-zeros
    of block ``b`` and sparse column ``s`` are ``sval[sptr[b*Ks + s] : sptr[b*Ks + s + 1]]``
    (float32) at local rows ``srow`` (uint16, row - b * block), so a block is done entirely in cache.

    ``pos (M,) int64``: index into ``dense`` or -1; ``spos (M,) int64``: index into ``sparse_cols``
    or -1.

    matrix : csr (n, M) float32, or :class:`prt.transfer.compact.CompactRows` (float16 storage): then
    ``dense`` and ``sval`` hold the float16 codes (uint16, 2 bytes a value), laid out the same way, and
    ``scale (n,) float32`` the per-vertex scales the kernels apply once per vertex after the sum (the
    codes are never decoded into a copy); ``scale`` is None for float32.

    baseline : the dense part as it was when issue 14 was filed, for the bench's same-run baseline only
    (:mod:`harness.bench_compact`): each dense column's values end to end (``dense`` is a ``(Kd, n)``
    array raveled), always summed four columns a pass (:func:`prt.relight.product.dense_group`): the same
    chunks of the same sums; groups of four give the same bits in either layout
    (tests/test_fast_paths.py), groups of eight did on the bench transfer here (the compiler's contraction).
    """

    def __init__(self, matrix, block: int = RELIGHT_BLOCK, *, baseline: bool = False):
        if not 1 <= block <= 65536:
            raise InputError(f"block: must be in 1 .. 65536 (uint16 local rows), got {block}")
        self.scale = getattr(matrix, "scale", None)
        if self.scale is not None:  # float16 codes: moved as uint16, never decoded
            csc = sp.csr_matrix((matrix.codes, matrix.indices_of().astype(np.int32), matrix.indptr),
                                shape=matrix.shape).tocsc()
            vdt = np.uint16
        else:
            csc = sp.csc_matrix(matrix, dtype=np.float32)
            vdt = np.float32
        csc.sort_indices()
        self.shape = tuple(matrix.shape)
        self.block = int(block)
        n, M = self.shape
        counts = np.diff(csc.indptr)
        is_dense = (counts >= DENSE_FILL * max(n, 1)) & (counts > 0)
        self.dense_cols = np.flatnonzero(is_dense)
        self.pos = np.full(M, -1, dtype=np.int64)
        self.pos[self.dense_cols] = np.arange(len(self.dense_cols))
        Kd = len(self.dense_cols)
        self.baseline = bool(baseline)
        self.dense = np.zeros(Kd * n, dtype=vdt)
        for c in range(0, Kd, 256):  # bounded temporaries: 256 columns at a time, scattered into the blocks
            cols = self.dense_cols[c:c + 256]
            piece = csc[:, cols].T.toarray()  # (len(cols), n), C order: copied into the blocks unbuffered
            for a in range(0, n, self.block):
                self.dense_block(a // self.block)[c:c + len(cols)] = piece[:, a:a + self.block]
            del piece  # before the next one is made: one temporary at a time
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
        ptr_dt = np.int32 if len(rows) < np.iinfo(np.int32).max else np.int64  # int32 while it fits: fewer bytes read
        self.sptr = np.zeros(self.n_blocks * Ks + 1, dtype=ptr_dt)
        np.cumsum(np.bincount(key, minlength=self.n_blocks * Ks), out=self.sptr[1:])
        self.srow = (rows[order] - blk[order] * self.block).astype(np.uint16)
        self.sval = csc.data[mask][order]
        self.counts = counts
        self._csc = None

    def block_rows(self, b: int) -> tuple[int, int]:
        """First row ``a`` and row count ``m`` of vertex block ``b``."""
        a = b * self.block
        return a, min(self.shape[0], a + self.block) - a

    def dense_block(self, b: int) -> np.ndarray:
        """Vertex block ``b``'s dense pieces as a ``(Kd, m)`` view of :attr:`dense` (row ``j``: dense column
        ``j``'s values at rows ``a .. a + m``, :meth:`block_rows`)."""
        a, m = self.block_rows(b)
        Kd = len(self.dense_cols)
        if self.baseline:  # columns end to end: a strided view
            return self.dense.reshape(Kd, self.shape[0])[:, a:a + m]
        return self.dense[a * Kd:(a + m) * Kd].reshape(Kd, m)

    def dense_columns(self) -> np.ndarray:
        """The dense columns as a ``(Kd, n)`` array (a copy, for tests and inspection; the kernels read the
        blocks in place)."""
        if self.shape[0] == 0:
            return np.zeros((len(self.dense_cols), 0), self.dense.dtype)
        return np.concatenate([self.dense_block(b) for b in range(self.n_blocks)], axis=1)

    @property
    def nbytes(self) -> int:
        sc = 0 if self.scale is None else self.scale.nbytes
        return int(self.dense.nbytes + self.sptr.nbytes + self.srow.nbytes + self.sval.nbytes + sc)

    def touched_bytes(self, cols) -> int:
        """Bytes a relight over lighting columns ``cols`` reads: dense rows, sparse values + rows, and the
        pointer entries: per vertex block, ``sptr[s]`` and ``sptr[s + 1]`` of each kept sparse column ``s``
        (one entry shared where two kept columns are neighbours in ``sparse_cols``; the entry that ends a
        block's last column and starts the next block's first is counted in both blocks)."""
        cols = np.unique(np.asarray(cols, dtype=np.int64))
        d = self.pos[cols] >= 0
        s = cols[~d]
        per_nz = self.sval.itemsize + self.srow.itemsize
        sc = 0 if self.scale is None else self.scale.nbytes
        sp_ = self.spos[s]
        entries = len(sp_) + int(np.count_nonzero(~np.isin(sp_ + 1, sp_)))
        return (int(d.sum()) * self.shape[0] * self.dense.itemsize + int(self.counts[s].sum()) * per_nz
                + entries * self.n_blocks * self.sptr.itemsize + sc)

    def sparse_csc(self):
        """The sparse columns as CSC over all M columns (for the scipy fallback), built once.

        Returns (indptr (M+1,), indices (nnz,) both int32 (int64 past 2^31 non-zeros), data (nnz,) float32,
        or uint16 float16 codes for the float16 storage).
        """
        if self._csc is None:
            n, M = self.shape
            Ks = len(self.sparse_cols)
            seg = np.diff(self.sptr)
            b_of = np.repeat(np.arange(self.n_blocks * Ks) // max(Ks, 1), seg)
            s_of = np.repeat(np.arange(self.n_blocks * Ks) % max(Ks, 1), seg)
            rows = b_of * self.block + self.srow
            cols = self.sparse_cols[s_of] if Ks else np.zeros(0, np.int64)
            m = sp.csc_matrix((self.sval, (rows, cols)), shape=(n, M), dtype=self.sval.dtype)
            m.sort_indices()
            idx = np.int32 if m.nnz < np.iinfo(np.int32).max else np.int64  # scipy kernels want one dtype
            self._csc = (m.indptr.astype(idx), m.indices.astype(idx), m.data)
        return self._csc
