"""The compact stored transfer: float16 values scaled per vertex, with uint16 texel indices.

Formats (:data:`Storage`, chosen by :attr:`prt.config.PRTConfig.storage`):

``"float32"``
    the reference: a ``scipy.sparse.csr_matrix`` of float32 values and int32 column indices
    (8 bytes a non-zero).
``"float16"``
    :class:`CompactRows`: per vertex ``v`` a power-of-two scale ``scale[v] = 2^e`` that puts the row's
    largest magnitude in ``[2^14, 2^15)`` (twice that scale where it would round up to 2^15), and per non-zero the IEEE half-precision bits of
    ``value / scale[v]`` (``codes`` uint16, round to nearest even) at texel index ``indices`` (uint16
    while ``6 R^2 <= 65536``, i.e. R <= 104; int32 above): 4 bytes a non-zero. Halves below the
    smallest normal (2^-14, i.e. below 2^-28 of the row's largest) are flushed to zero, so every code is
    a normal half or zero and decodes exactly with integer operations (the kernels never see a
    subnormal). The decoded value ``float32(half(code)) * scale[v]`` is exact in float32.

Measured on the default scene at R = 32 with all lighting terms (``scripts/compact_formats.py``; every
suite scene: ``prt-harness bench --tradeoff``; tests/test_compact.py for the error floor): 8-bit codes with a per-vertex or per-face scale, and
linear 10- and 12-bit codes, add 0.3 % to 4 % relative RMSE to the relit receiver (a sharp sun
multiplies fine-scale coefficients that are small beside the row's largest by very large lighting
coefficients, so they need relative, not absolute, precision); float16 adds about 1e-4, under the
0.1 % floor (1.3e-4 ground, 1.1e-4 sphere there; the stored format itself 9.9e-5 on the receiver,
``bench --tradeoff``). So float16 is the compact format.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Literal, get_args

import numpy as np
import scipy.sparse as sp

Storage = Literal["float32", "float16"]

#: the stored format by default (:class:`prt.config.PRTConfig`): float16 meets the 0.1 % floor on every
#: suite scene (tests/test_compact.py::test_float16_meets_the_error_floor, the trade-off CSV)
DEFAULT_STORAGE: Storage = "float16"

#: the row's largest magnitude is scaled into [2^SCALE_TOP - 1, 2^SCALE_TOP) (float16's largest finite is 65504)
SCALE_TOP = 15

#: smallest normal float16 (2^-14): codes below it are flushed to zero
HALF_TINY = np.float32(2.0 ** -14)


def storages() -> tuple:
    """The stored formats, in :data:`Storage` order."""
    return get_args(Storage)


def index_dtype(M: int):
    """Column index type of the compact format for ``M`` columns: uint16 when ``M <= 65536``, else int32."""
    return np.uint16 if M <= 65536 else np.int32


def row_scales(vals, counts) -> np.ndarray:
    """Per-row power-of-two scales ``(r,) float32``: ``2^(E - 15)`` with the row's largest magnitude
    ``m * 2^E``, ``m`` in [0.5, 1) (so ``max / scale`` lies in [2^14, 2^15)); 1 for an empty or zero row.

    vals : (nnz,) float32 the rows' values one after the other; counts : (r,) non-zeros per row."""
    counts = np.asarray(counts, np.int64)
    rmax = np.zeros(len(counts), np.float32)
    has = counts > 0
    if has.any():
        starts = np.concatenate([[0], np.cumsum(counts)[:-1]])[has]
        rmax[has] = np.maximum.reduceat(np.abs(np.asarray(vals, np.float32)), starts)
    _, e = np.frexp(rmax)
    return np.where(rmax > 0, np.ldexp(np.float32(1.0), (e - SCALE_TOP).astype(np.int32)), 1.0).astype(np.float32)


def encode(vals, counts) -> tuple[np.ndarray, np.ndarray]:
    """Half-precision codes of rows given as values ``vals (nnz,) float32`` and ``counts (r,)``:
    ``(codes (nnz,) uint16, scale (r,) float32)`` (see the module docstring). Pure: copies.

    A row whose largest rounds up to 2^15 takes twice the scale (the next binade), so that encoding the
    decoded values again gives the same decoded values (a refinement may re-encode its float32 rows)."""
    vals = np.asarray(vals, np.float32)
    counts = np.asarray(counts, np.int64)
    scale = row_scales(vals, counts)
    h = _halves(vals, np.repeat(scale, counts))
    top = np.abs(h) == np.float16(2.0 ** SCALE_TOP)  # the row's largest rounded up to 2^15: next binade
    if top.any():
        bump = np.zeros(len(counts), bool)
        bump[np.repeat(np.arange(len(counts)), counts)[top]] = True
        scale = np.where(bump, 2 * scale, scale).astype(np.float32)
        h = _halves(vals, np.repeat(scale, counts))
    return h.view(np.uint16), scale


def _halves(vals, scale_of_row) -> np.ndarray:
    """``half(vals / scale_of_row)`` with magnitudes below :data:`HALF_TINY` flushed to +0."""
    x = vals / scale_of_row
    x[np.abs(x) < HALF_TINY] = 0.0
    return x.astype(np.float16)


def decode_values(codes, scale_of_row) -> np.ndarray:
    """``float32(half(codes)) * scale_of_row``: ``codes (k,) uint16``, ``scale_of_row (k,) float32``
    -> ``(k,) float32`` (exact)."""
    return np.asarray(codes, np.uint16).view(np.float16).astype(np.float32) * scale_of_row


@dataclass(frozen=True, eq=False)
class CompactRows:
    """n rows of a transfer in the float16 format (see the module docstring).

    codes : (nnz,) uint16 half bits; indices : (nnz,) uint16 (int32 when M > 65536), sorted within
    rows; indptr : (n+1,) int64; scale : (n,) float32 powers of two; shape : (n, M)."""

    codes: np.ndarray
    indices: np.ndarray
    indptr: np.ndarray
    scale: np.ndarray
    shape: tuple

    storage = "float16"
    #: the arrays whose bytes are the stored data (what :attr:`nbytes` counts and a saved file holds)
    PAYLOAD = ("codes", "indices", "indptr", "scale")

    @property
    def nnz(self) -> int:
        return int(len(self.codes))

    @property
    def nbytes(self) -> int:
        """Bytes of the stored data: codes + indices + row pointers + scales."""
        return int(sum(getattr(self, a).nbytes for a in self.PAYLOAD))

    @staticmethod
    def empty(M: int) -> "CompactRows":
        return CompactRows(np.zeros(0, np.uint16), np.zeros(0, index_dtype(M)), np.zeros(1, np.int64),
                           np.zeros(0, np.float32), (0, int(M)))

    @staticmethod
    def from_csr(m) -> "CompactRows":
        """Encode a CSR matrix ``(n, M)`` (sorted indices)."""
        m = sp.csr_matrix(m, dtype=np.float32)
        m.sort_indices()
        counts = np.diff(m.indptr)
        codes, scale = encode(m.data, counts)
        return CompactRows(codes, m.indices.astype(index_dtype(m.shape[1])), m.indptr.astype(np.int64), scale,
                           tuple(m.shape))

    def row_of_nz(self) -> np.ndarray:
        """Row of every non-zero, ``(nnz,) int64``."""
        return np.repeat(np.arange(self.shape[0]), np.diff(self.indptr))

    def decoded(self) -> sp.csr_matrix:
        """A float32 CSR copy of the decoded rows (for code that needs scipy; the relight never does)."""
        data = decode_values(self.codes, np.repeat(self.scale, np.diff(self.indptr)))
        idx = np.int32 if self.nnz < np.iinfo(np.int32).max else np.int64
        m = sp.csr_matrix((data, self.indices.astype(idx), self.indptr.astype(idx)), shape=self.shape, copy=False)
        m.has_sorted_indices = m.has_canonical_format = True
        return m

    def subset(self, rows) -> "CompactRows":
        """The rows ``rows`` (indices or a boolean mask) in that order."""
        rows = np.arange(self.shape[0])[rows]
        counts = np.diff(self.indptr)[rows]
        starts = self.indptr[:-1][rows]
        take = np.repeat(starts - np.concatenate([[0], np.cumsum(counts)[:-1]]), counts) + np.arange(counts.sum())
        indptr = np.zeros(len(rows) + 1, np.int64)
        np.cumsum(counts, out=indptr[1:])
        return CompactRows(self.codes[take], self.indices[take], indptr, self.scale[rows],
                           (len(rows), self.shape[1]))

    @staticmethod
    def vstack(parts) -> "CompactRows":
        """The rows of ``parts`` (all with the same M) one after the other."""
        parts = list(parts)
        M = parts[0].shape[1]
        if any(p.shape[1] != M for p in parts):
            raise ValueError("CompactRows.vstack: column counts differ")
        offs = np.cumsum([0] + [p.nnz for p in parts])
        indptr = np.concatenate([[0]] + [p.indptr[1:] + o for p, o in zip(parts, offs)]).astype(np.int64)
        return CompactRows(np.concatenate([p.codes for p in parts]), np.concatenate([p.indices for p in parts]),
                           indptr, np.concatenate([p.scale for p in parts]), (int(sum(p.shape[0] for p in parts)), M))

    def to_arrays(self) -> dict:
        """The payload arrays by name (what :meth:`prt.transfer.Transfer.save` writes)."""
        return {a: getattr(self, a) for a in self.PAYLOAD}

    @staticmethod
    def from_arrays(z, shape) -> "CompactRows":
        """From the payload arrays ``z[name]`` (checked: types, lengths, row pointers, index range); raises
        ValueError when they are inconsistent."""
        n, M = (int(s) for s in shape)
        c = CompactRows(np.asarray(z["codes"]), np.asarray(z["indices"]), np.asarray(z["indptr"]),
                        np.asarray(z["scale"]), (n, M))
        if (c.codes.dtype != np.uint16 or c.indices.dtype != index_dtype(M) or c.indptr.dtype != np.int64
                or c.scale.dtype != np.float32):
            raise ValueError("array types")
        if len(c.indptr) != n + 1 or len(c.scale) != n or len(c.indices) != len(c.codes) or c.indptr[0] != 0 \
                or c.indptr[-1] != len(c.codes) or np.any(np.diff(c.indptr) < 0):
            raise ValueError("array lengths")
        if len(c.indices) and int(c.indices.max()) >= M:
            raise ValueError("column index out of range")
        return c


class CompactRowStore:
    """:class:`CompactRows` appended pass by pass into buffers that grow by doubling (as
    :class:`prt.transfer.store.RowStore` does for float32), so the refinement's final rows are views of
    its buffers, not a concatenation of every pass's parts. ``rows_hint``: the expected final row count
    (budget mode), so the first buffers are sized for it (1.25 x the first part's non-zeros per row;
    untouched pages of ``np.empty`` hold no memory).

    It is the float16 refinement's one buffer of rows: :func:`prt.transfer.precompute.compute_transfer`
    appends each chunk's codes to it straight from its workers (:meth:`append_pieces`), and the criteria
    read :meth:`view` (their kernels decode on use), so the rows are written and first touched once."""

    def __init__(self, first: CompactRows, rows_hint=None):
        self.M = int(first.shape[1])
        cap = first.nnz
        rows = first.shape[0]
        if rows_hint is not None and rows_hint > rows and rows:
            cap = int(1.25 * first.nnz / rows * rows_hint) + first.nnz
            rows = int(rows_hint)
        self.codes = np.empty(cap, np.uint16)
        self.indices = np.empty(cap, first.indices.dtype)
        self.indptr = np.zeros(rows + 1, np.int64)
        self.scale = np.empty(rows, np.float32)
        self.n = self.nnz = 0
        self.append(first)

    @property
    def shape1(self) -> int:
        """Columns of the rows (``M``; :class:`prt.transfer.store.RowStore`'s name)."""
        return self.M

    def append(self, part: CompactRows) -> None:
        """Append the rows of ``part`` (same M)."""
        if part.shape[1] != self.M:
            raise ValueError("CompactRowStore: column counts differ")
        self.append_pieces(part.codes, part.indices, np.diff(part.indptr), part.scale)

    def append_pieces(self, codes, indices, counts, scale) -> None:
        """Append ``len(counts)`` rows given as their concatenated ``codes (nnz,) uint16``, ``indices (nnz,)``
        (sorted within rows), ``counts (r,)`` non-zeros per row and ``scale (r,) float32`` (what the
        precompute's chunks give)."""
        nnz, r = self.nnz + len(codes), len(counts)
        if nnz > len(self.codes):
            cap = max(nnz, 2 * len(self.codes))
            self.codes, self.indices = _grown(self.codes, cap, self.nnz), _grown(self.indices, cap, self.nnz)
        if self.n + r > len(self.scale):
            cap = max(self.n + r, 2 * len(self.scale))
            self.scale = _grown(self.scale, cap, self.n)
            self.indptr = _grown(self.indptr, cap + 1, self.n + 1)
        self.codes[self.nnz:nnz] = codes
        self.indices[self.nnz:nnz] = indices
        np.cumsum(counts, out=self.indptr[self.n + 1:self.n + 1 + r])
        self.indptr[self.n + 1:self.n + 1 + r] += self.nnz
        self.scale[self.n:self.n + r] = scale
        self.n += r
        self.nnz = nnz

    def rows(self, r0: int, r1: int | None = None) -> CompactRows:
        """Rows ``r0..r1-1`` as :class:`CompactRows` whose codes, indices and scales view the buffers (valid
        until they grow; the row pointers are a rebased copy)."""
        r1 = self.n if r1 is None else int(r1)
        a, b = int(self.indptr[r0]), int(self.indptr[r1])
        return CompactRows(self.codes[a:b], self.indices[a:b], self.indptr[r0:r1 + 1] - a, self.scale[r0:r1],
                           (r1 - r0, self.M))

    def view(self) -> CompactRows:
        """All rows so far, viewing the buffers (no copy)."""
        return CompactRows(self.codes[:self.nnz], self.indices[:self.nnz], self.indptr[:self.n + 1],
                           self.scale[:self.n], (self.n, self.M))

    def final(self) -> CompactRows:
        """The rows so far: views of the buffers (copies when less than half of a buffer is used)."""
        def cut(a, k):
            v = a[:k]
            return v.copy() if k < len(a) // 2 else v

        return CompactRows(cut(self.codes, self.nnz), cut(self.indices, self.nnz), cut(self.indptr, self.n + 1),
                           cut(self.scale, self.n), (self.n, self.M))


def _grown(a, cap, used):
    out = np.empty(cap, a.dtype)
    out[:used] = a[:used]
    return out
