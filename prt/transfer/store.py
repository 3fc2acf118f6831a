"""CSR rows without scipy's copies: :class:`RowStore`, rows appended pass by pass (the refinement's
growing transfer), and :class:`CSRView`, a CSR matrix's arrays for the kernels."""
from __future__ import annotations

import numpy as np
import scipy.sparse as sp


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
        """:class:`prt.transfer.store.CSRView` of the rows so far (no copy, no scipy checks)."""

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


class CSRView:
    """The arrays of a CSR matrix, for the kernels, without building a scipy matrix (whose
    constructor copies views of a much larger buffer, e.g. the refinement's growing row store).

    data (nnz,) float32|float64; indices (nnz,) int32|int64; indptr (n+1,) int; shape (n, M);
    canonical: indices sorted within rows and no duplicates."""

    def __init__(self, data, indices, indptr, shape, canonical):
        self.data, self.indices, self.indptr = data, indices, indptr
        self.shape = (int(shape[0]), int(shape[1]))
        self.has_canonical_format = bool(canonical)

    @property
    def nnz(self) -> int:
        """Stored entries (what scipy's ``nnz`` says)."""
        return int(self.indptr[-1] - self.indptr[0]) if len(self.indptr) else 0

    def tocsr(self):
        m = sp.csr_matrix((self.data, self.indices, self.indptr), shape=self.shape)
        m.has_sorted_indices = m.has_canonical_format = self.has_canonical_format
        return m
