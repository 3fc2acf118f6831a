"""The compact stored transfer: float16 values scaled per vertex, with each row's columns as a bit mask.

Formats (:data:`Storage`, chosen by :attr:`prt.config.PRTConfig.storage`):

``"float32"``
    the reference: a ``scipy.sparse.csr_matrix`` of float32 values and int32 column indices
    (8 bytes a non-zero).
``"float16"``
    :class:`CompactRows`: per vertex ``v`` a power-of-two scale ``scale[v] = 2^e`` that puts the row's
    largest magnitude in ``[2^14, 2^15)`` (twice that scale where it would round up to 2^15), per
    non-zero the IEEE half-precision bits of ``value / scale[v]`` (``codes`` uint16, round to nearest
    even), and per vertex a bit mask of its stored texels (``mask``, ``ceil(6 R^2 / 8)`` bytes: 768 at
    R = 32): 2 bytes a non-zero and ``ceil(6 R^2 / 8) + 4`` a vertex, or, where the rows are so sparse
    that it stores fewer bytes, uint16 texel indices (2 bytes a non-zero) and row pointers instead
    (:func:`mask_is_smaller`; the bytes a vertex of every suite scene: the README's trade-off table,
    ``prt-harness bench --tradeoff``). Halves below the
    smallest normal (2^-14, i.e. below 2^-28 of the row's largest) are flushed to zero, so every code is
    a normal half or zero (the kernels never see a subnormal). The decoded value
    ``float32(half(code)) * scale[v]`` is exact in float32.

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


#: rows of the (rows, M) bool temporaries of :func:`mask_rows` and :meth:`CompactRows.indices_of` (at
#: R = 32, 1.5 MB each, and 8 bytes a non-zero of the rows): bounded, whatever the row count
MASK_CHUNK_ROWS = 256


def mask_width(M: int) -> int:
    """Bytes of one row's column mask for ``M`` columns: ``ceil(M / 8)``."""
    return -(-int(M) // 8)


def mask_rows(indices, counts, M: int) -> np.ndarray:
    """The column masks ``(r, ceil(M / 8)) uint8`` of ``r`` rows given by their sorted column ``indices
    (nnz,)`` and ``counts (r,)``: bit ``7 - j % 8`` of byte ``j // 8`` is set where column ``j`` is stored
    (``np.packbits`` order; the bits past ``M`` stay 0)."""
    counts = np.asarray(counts, np.int64)
    r = len(counts)
    out = np.empty((r, mask_width(M)), np.uint8)
    kernel = _mask_kernel()
    if kernel is not None:
        kernel(np.asarray(indices), counts, out)
        return out
    starts = np.concatenate([[0], np.cumsum(counts)])
    for a in range(0, r, MASK_CHUNK_ROWS):
        b = min(r, a + MASK_CHUNK_ROWS)
        dense = np.zeros((b - a, M), bool)
        rows = np.repeat(np.arange(b - a), counts[a:b])
        dense[rows, np.asarray(indices[starts[a]:starts[b]], np.int64)] = True
        out[a:b] = np.packbits(dense, axis=1)
    return out


def _mask_kernel(name: str = "mask_bits"):
    """The mask kernel ``name`` of :mod:`prt.backends.transfer_kernels` (``mask_bits``: indices to masks;
    ``mask_indices``: masks to indices) when the ``numba`` backend is enabled and it loads (the same bits as
    the numpy path, without its dense (rows, M) temporaries), else None."""
    from prt import backends

    if not backends.enabled("numba"):
        return None
    try:
        from prt.backends import transfer_kernels
    except Exception:  # noqa: BLE001 - numba broken: the numpy path gives the same bits
        return None
    return getattr(transfer_kernels, name)


#: set bits of every byte value (numpy < 2 has no bitwise_count)
_POPCOUNT = np.array([bin(i).count("1") for i in range(256)], np.uint8)


def mask_counts(mask) -> np.ndarray:
    """Stored columns per row, ``(r,) int64``, of column masks ``(r, W) uint8``."""
    mask = np.asarray(mask, np.uint8)
    out = np.zeros(len(mask), np.int64)
    for a in range(0, len(mask), MASK_CHUNK_ROWS):  # bounded (rows, W) temporaries
        out[a:a + MASK_CHUNK_ROWS] = _POPCOUNT[mask[a:a + MASK_CHUNK_ROWS]].sum(axis=1, dtype=np.int64)
    return out


def mask_is_smaller(n: int, nnz: int, M: int) -> bool:
    """Whether ``n`` rows of ``M`` columns with ``nnz`` non-zeros store fewer bytes with column masks
    (``n * ceil(M/8)``) than with column indices and row pointers (``nnz * index bytes + 8 (n + 1)``);
    ties go to the mask. A function of the three counts alone, so the stored kind (and size) depends on
    the rows only, never on how they were computed or assembled."""
    return int(n) * mask_width(M) <= int(nnz) * np.dtype(index_dtype(M)).itemsize + 8 * (int(n) + 1)


@dataclass(frozen=True, eq=False)
class CompactRows:
    """n rows of a transfer in the float16 format (see the module docstring).

    codes : (nnz,) uint16 half bits, row after row and within a row in column order; indptr : (n+1,)
    int64 row pointers into ``codes``; scale : (n,) float32 powers of two; shape : (n, M). The stored
    columns are held in one of two kinds, whichever stores fewer bytes (:func:`mask_is_smaller`; the
    constructors :meth:`from_parts`, :meth:`from_csr`, :meth:`subset`, :meth:`vstack` choose it):

    - ``mask`` : (n, ceil(M/8)) uint8, each row's columns as bits (:func:`mask_rows`); ``indices`` None.
      The row pointers are its running popcounts: held for slicing, not stored in a file.
    - ``indices`` : (nnz,) uint16 (int32 when M > 65536) column indices; ``mask`` None.

    :meth:`indices_of` gives the column indices of a range of rows in either kind. At R = 32 (M = 6,144)
    the mask costs 768 bytes a row, fewer than uint16 indices above about 380 non-zeros a row (a lit
    ground vertex keeps about 2,000 at the default threshold; the lossy threshold 0.01 about 70).
    """

    codes: np.ndarray
    indptr: np.ndarray
    scale: np.ndarray
    shape: tuple
    mask: np.ndarray | None = None
    indices: np.ndarray | None = None

    storage = "float16"

    def __post_init__(self):
        if (self.mask is None) == (self.indices is None):
            raise ValueError("CompactRows: give exactly one of mask and indices")

    @property
    def kind(self) -> str:
        """``"mask"`` or ``"indices"``: how the stored columns are held."""
        return "mask" if self.mask is not None else "indices"

    @property
    def payload_names(self) -> tuple:
        """The arrays whose bytes are the stored data (what :attr:`nbytes` counts and a saved file holds)."""
        return ("codes", "mask", "scale") if self.mask is not None else ("codes", "indices", "indptr", "scale")

    @property
    def nnz(self) -> int:
        return int(len(self.codes))

    @property
    def nbytes(self) -> int:
        """Bytes of the stored data: codes + column masks + scales, or codes + indices + row pointers +
        scales."""
        return int(sum(getattr(self, a).nbytes for a in self.payload_names))

    @staticmethod
    def empty(M: int) -> "CompactRows":
        return CompactRows(np.zeros(0, np.uint16), np.zeros(1, np.int64), np.zeros(0, np.float32), (0, int(M)),
                           mask=np.zeros((0, mask_width(M)), np.uint8))

    @staticmethod
    def from_parts(codes, indices, counts, scale, M: int) -> "CompactRows":
        """From rows given as codes ``(nnz,) uint16`` at sorted column ``indices (nnz,)``, ``counts (r,)``
        and scales ``(r,) float32``, in the smaller kind. Pure: copies."""
        counts = np.asarray(counts, np.int64)
        indptr = np.zeros(len(counts) + 1, np.int64)
        np.cumsum(counts, out=indptr[1:])
        codes, scale, shape = np.array(codes, np.uint16), np.array(scale, np.float32), (len(counts), int(M))
        if len(indices) != len(codes) or indptr[-1] != len(codes):
            raise ValueError("CompactRows.from_parts: codes, indices and counts differ in number")
        if mask_is_smaller(len(counts), len(codes), M):
            mask = mask_rows(indices, counts, M)
            if int(mask_counts(mask).sum()) != len(codes):
                raise ValueError("CompactRows.from_parts: a row repeats a column (its indices must be unique)")
            return CompactRows(codes, indptr, scale, shape, mask=mask)
        return CompactRows(codes, indptr, scale, shape, indices=np.array(indices, index_dtype(M)))

    @staticmethod
    def from_csr(m) -> "CompactRows":
        """Encode a CSR matrix ``(n, M)`` (sorted indices)."""
        m = sp.csr_matrix(m, dtype=np.float32)
        m.sum_duplicates()  # canonical: sorted, one entry a column
        counts = np.diff(m.indptr)
        codes, scale = encode(m.data, counts)
        return CompactRows.from_parts(codes, m.indices, counts, scale, m.shape[1])

    def in_kind(self, kind: str) -> "CompactRows":
        """These rows with their columns held as ``kind`` (``"mask"`` or ``"indices"``; self when already)."""
        if kind == self.kind:
            return self
        n, M = self.shape
        if kind == "mask":
            return CompactRows(self.codes, self.indptr, self.scale, self.shape,
                               mask=mask_rows(self.indices, np.diff(self.indptr), M))
        return CompactRows(self.codes, self.indptr, self.scale, self.shape, indices=self.indices_of())

    def smaller(self) -> "CompactRows":
        """These rows in the kind that stores fewer bytes (:func:`mask_is_smaller`)."""
        return self.in_kind("mask" if mask_is_smaller(self.shape[0], self.nnz, self.shape[1]) else "indices")

    def indices_of(self, r0: int = 0, r1: int | None = None) -> np.ndarray:
        """Column indices ``(indptr[r1] - indptr[r0],)`` (:func:`index_dtype`) of rows ``r0 .. r1 - 1`` (a
        view of :attr:`indices`, or made from the mask)."""
        n, M = self.shape
        r1 = n if r1 is None else int(r1)
        if self.indices is not None:
            return self.indices[self.indptr[r0]:self.indptr[r1]]
        r0 = int(r0)
        out = np.empty(int(self.indptr[r1] - self.indptr[r0]), index_dtype(M))
        ptr = np.asarray(self.indptr[r0:r1 + 1], np.int64) - int(self.indptr[r0])  # each row's range of out
        kernel = _mask_kernel("mask_indices")
        if kernel is not None:
            bad = int(kernel(self.mask[r0:r1], M, ptr, out))
        else:
            bad = -1
            for a in range(r0, r1, MASK_CHUNK_ROWS):
                b = min(r1, a + MASK_CHUNK_ROWS)
                bits = np.unpackbits(self.mask[a:b], axis=1, count=M)
                wrong = np.flatnonzero(bits.sum(axis=1, dtype=np.int64) != np.diff(ptr[a - r0:b - r0 + 1]))
                if len(wrong):
                    bad = a - r0 + int(wrong[0])
                    break
                flat = np.flatnonzero(bits)
                out[ptr[a - r0]:ptr[b - r0]] = flat % M
        if bad >= 0:
            raise ValueError(f"CompactRows: row {r0 + bad}'s mask holds a different number of columns than "
                             f"its row pointers")
        return out

    def row_of_nz(self) -> np.ndarray:
        """Row of every non-zero, ``(nnz,) int64``."""
        return np.repeat(np.arange(self.shape[0]), np.diff(self.indptr))

    def decoded(self) -> sp.csr_matrix:
        """A float32 CSR copy of the decoded rows (for code that needs scipy; the relight never does)."""
        data = decode_values(self.codes, np.repeat(self.scale, np.diff(self.indptr)))
        idx = np.int32 if self.nnz < np.iinfo(np.int32).max else np.int64
        m = sp.csr_matrix((data, self.indices_of().astype(idx), self.indptr.astype(idx)), shape=self.shape,
                          copy=False)
        m.has_sorted_indices = m.has_canonical_format = True
        return m

    def subset(self, rows) -> "CompactRows":
        """The rows ``rows`` (indices or a boolean mask) in that order, in the smaller kind."""
        rows = np.arange(self.shape[0])[rows]
        counts = np.diff(self.indptr)[rows]
        starts = self.indptr[:-1][rows]
        take = np.repeat(starts - np.concatenate([[0], np.cumsum(counts)[:-1]]), counts) + np.arange(counts.sum())
        indptr = np.zeros(len(rows) + 1, np.int64)
        np.cumsum(counts, out=indptr[1:])
        shape = (len(rows), self.shape[1])
        if self.mask is not None:
            part = CompactRows(self.codes[take], indptr, self.scale[rows], shape, mask=self.mask[rows])
        else:
            part = CompactRows(self.codes[take], indptr, self.scale[rows], shape, indices=self.indices[take])
        return part.smaller()

    @staticmethod
    def vstack(parts) -> "CompactRows":
        """The rows of ``parts`` (all with the same M) one after the other, in the smaller kind."""
        parts = list(parts)
        if not parts:
            raise ValueError("CompactRows.vstack: no parts (the column count is unknown)")
        M = parts[0].shape[1]
        if any(p.shape[1] != M for p in parts):
            raise ValueError("CompactRows.vstack: column counts differ")
        n, nnz = sum(p.shape[0] for p in parts), sum(p.nnz for p in parts)
        kind = "mask" if mask_is_smaller(n, nnz, M) else "indices"
        parts = [p.in_kind(kind) for p in parts]
        offs = np.cumsum([0] + [p.nnz for p in parts])
        indptr = np.concatenate([[0]] + [p.indptr[1:] + o for p, o in zip(parts, offs)]).astype(np.int64)
        cols = {kind: np.concatenate([getattr(p, kind) for p in parts])}
        return CompactRows(np.concatenate([p.codes for p in parts]), indptr,
                           np.concatenate([p.scale for p in parts]), (int(n), M), **cols)

    def to_arrays(self) -> dict:
        """The payload arrays by name (what :meth:`prt.transfer.Transfer.save` writes)."""
        return {a: getattr(self, a) for a in self.payload_names}

    @staticmethod
    def from_arrays(z, shape) -> "CompactRows":
        """From the payload arrays ``z[name]`` of either kind, checked: types and shapes, no infinite or NaN
        code, mask bits against the codes and no bit past column M, or indices in range and strictly
        increasing within each row with consistent row pointers. Raises ValueError naming the array and
        what is wrong."""
        n, M = (int(s) for s in shape)
        names = set(getattr(z, "files", z))
        codes, scale = np.asarray(z["codes"]), np.asarray(z["scale"])
        _expect("codes", codes, np.uint16, None)
        _expect("scale", scale, np.float32, (n,))
        if len(codes) and np.any((codes & 0x7c00) == 0x7c00):
            raise ValueError("codes: an infinite or NaN half (the encoder writes finite ones only)")
        if "mask" in names:
            mask = np.asarray(z["mask"])
            _expect("mask", mask, np.uint8, (n, mask_width(M)))
            counts = mask_counts(mask)
            if int(counts.sum()) != len(codes):
                raise ValueError(f"mask: {int(counts.sum())} bits set for {len(codes)} codes")
            if M % 8 and n and np.any(mask[:, -1] & np.uint8((1 << (8 - M % 8)) - 1)):
                raise ValueError(f"mask: a bit set past the last column ({M})")
            indptr = np.zeros(n + 1, np.int64)
            np.cumsum(counts, out=indptr[1:])
            return CompactRows(codes, indptr, scale, (n, M), mask=mask)
        indices, indptr = np.asarray(z["indices"]), np.asarray(z["indptr"])
        _expect("indices", indices, index_dtype(M), (len(codes),))
        _expect("indptr", indptr, np.int64, (n + 1,))
        if indptr[0] != 0 or indptr[-1] != len(codes) or np.any(np.diff(indptr) < 0):
            raise ValueError(f"indptr: not row pointers from 0 to {len(codes)} that never decrease")
        if len(indices):
            ix = indices.astype(np.int64)
            if int(ix.min()) < 0 or int(ix.max()) >= M:
                raise ValueError(f"indices: a column outside 0 .. {M - 1}")
            step = np.diff(ix)
            starts = np.zeros(len(ix), bool)
            starts[indptr[1:-1][indptr[1:-1] < len(ix)]] = True  # the first entry of each row (but row 0's)
            if np.any((step <= 0) & ~starts[1:]):
                raise ValueError("indices: not strictly increasing within a row")
        return CompactRows(codes, indptr, scale, (n, M), indices=indices)


def _expect(name: str, a, dtype, shape) -> None:
    """ValueError naming array ``name`` unless it has ``dtype`` and ``shape`` (None: any 1-D shape)."""
    want = f"{np.dtype(dtype).name} {'1-D' if shape is None else shape}"
    got = f"{a.dtype.name} {a.shape}"
    if a.dtype != dtype or (a.ndim != 1 if shape is None else a.shape != tuple(shape)):
        raise ValueError(f"{name}: expected {want}, found {got}")


class CompactRowStore:
    """:class:`CompactRows` appended pass by pass into buffers that grow by doubling (as
    :class:`prt.transfer.store.RowStore` does for float32), so the refinement's final rows are views of
    its buffers, not a concatenation of every pass's parts. ``rows_hint``: the expected final row count
    (budget mode), so the first buffers are sized for it (1.25 x the first part's non-zeros per row;
    untouched pages of ``np.empty`` hold no memory).

    It is the float16 refinement's one buffer of rows: :func:`prt.transfer.precompute.compute_transfer`
    appends each chunk's codes to it straight from its workers (:meth:`append_pieces`), and the criteria
    read :meth:`view` (their kernels decode on use), so the rows are written and first touched once.
    The columns are held as indices (what the criteria's kernels read; parts held as masks are
    converted) and as masks, each written as its rows arrive (inside the precompute, as a plain one
    writes its masks), so :meth:`final` gives the kind that stores fewer bytes without a conversion."""

    def __init__(self, first: CompactRows, rows_hint=None):
        self.M = int(first.shape[1])
        cap = first.nnz
        rows = first.shape[0]
        if rows_hint is not None and rows_hint > rows and rows:
            cap = int(1.25 * first.nnz / rows * rows_hint) + first.nnz
            rows = int(rows_hint)
        self.codes = np.empty(cap, np.uint16)
        self.indices = np.empty(cap, index_dtype(self.M))
        self.mask = np.empty((rows, mask_width(self.M)), np.uint8)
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
        self.append_pieces(part.codes, part.indices_of(), np.diff(part.indptr), part.scale)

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
            self.mask = _grown(self.mask, cap, self.n)
            self.indptr = _grown(self.indptr, cap + 1, self.n + 1)
        self.codes[self.nnz:nnz] = codes
        self.indices[self.nnz:nnz] = indices
        self.mask[self.n:self.n + r] = mask_rows(indices, counts, self.M)
        np.cumsum(counts, out=self.indptr[self.n + 1:self.n + 1 + r])
        self.indptr[self.n + 1:self.n + 1 + r] += self.nnz
        self.scale[self.n:self.n + r] = scale
        self.n += r
        self.nnz = nnz

    def rows(self, r0: int, r1: int | None = None) -> CompactRows:
        """Rows ``r0..r1-1`` as :class:`CompactRows` (indices kind) whose codes, indices and scales view the
        buffers (valid until they grow; the row pointers are a rebased copy)."""
        r1 = self.n if r1 is None else int(r1)
        a, b = int(self.indptr[r0]), int(self.indptr[r1])
        return CompactRows(self.codes[a:b], self.indptr[r0:r1 + 1] - a, self.scale[r0:r1], (r1 - r0, self.M),
                           indices=self.indices[a:b])

    def view(self) -> CompactRows:
        """All rows so far (indices kind), viewing the buffers (no copy)."""
        return CompactRows(self.codes[:self.nnz], self.indptr[:self.n + 1], self.scale[:self.n], (self.n, self.M),
                           indices=self.indices[:self.nnz])

    def final(self) -> CompactRows:
        """The rows so far, in the kind that stores fewer bytes (:func:`mask_is_smaller`): views of the
        buffers (copies when less than half of a buffer is used)."""
        def cut(a, k):
            v = a[:k]
            return v.copy() if k < len(a) // 2 else v

        if mask_is_smaller(self.n, self.nnz, self.M):
            cols = {"mask": cut(self.mask, self.n)}
        else:
            cols = {"indices": cut(self.indices, self.nnz)}
        return CompactRows(cut(self.codes, self.nnz), cut(self.indptr, self.n + 1), cut(self.scale, self.n),
                           (self.n, self.M), **cols)


def _grown(a, cap, used):
    """``a`` with its first axis grown to ``cap`` (the first ``used`` entries kept)."""
    out = np.empty((cap,) + a.shape[1:], a.dtype)
    out[:used] = a[:used]
    return out
