"""The relight layout: the transfer cut into tiles of :data:`TILE_ROWS` rows in a spatial order, each tile
storing every lighting column either dense or sparse (Ng et al. 2003 store the transfer by lighting
coefficient; here the choice is made per tile, so a column that is full where the surface is lit and
empty in a shadow is stored dense in the one and sparse in the other).

Why tiles in a spatial order: a wavelet coefficient is zero where its support is hidden, so the zeros
follow the shadows, and rows that are near on the surface share them. On the bench's 101 x 101 ground at
R = 32 in float16 (``prt-harness bench``), the whole-column choice of the filing's layout read 0.508 of
float32's bytes; tiles in vertex order 0.500, in a Morton order 0.495."""
from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from prt.errors import InputError

#: rows a tile holds: its three float64 accumulators (24 KB) stay in L1. Tiles of 256 rows store about 5 %
#: fewer bytes on the bench's transfer but relight 20-25 % slower from memory (a dense piece of 512 bytes is
#: too short a stream for the hardware prefetcher; in cache the two sizes run alike), so a tile is cut into
#: parts of :data:`SUB_ROWS` rows only for its sparse entries' local rows
TILE_ROWS = 1024

#: rows of a part of a tile: a sparse entry's local row within its part fits one byte
SUB_ROWS = 256

#: bytes a tile pays for a column stored dense (its id), beside the values (in the choice; past 65,536 columns
#: the ids are int32, and the byte counts of :meth:`TileLayout.nbytes` are the arrays' own)
DENSE_ID = 2

#: a tile stores a column dense when at least this share of its rows are non-zero, or when dense takes no
#: more bytes than sparse. A sparse non-zero costs several times a dense value to sum (a scattered
#: four-lane add against a streamed one), so this lies below the byte break-even (2/3 for float16 with
#: one-byte rows). A throw-away sweep on the bench's transfer (float16, all terms, one run each, rates
#: in the same process): 0.5 reads 0.495 of float32's bytes; the byte rule alone 0.492 but relights 9 %
#: slower; 0.3 0.503 at the same rate as 0.5 within the noise
DENSE_FILL = 0.5


def sparse_entry_bytes(parts: int) -> int:
    """Bytes a tile pays for a column stored sparse beside its values and rows, in the choice: its id (2) and
    the end offset of each of its ``parts`` parts (4 each; int32 ids past 65,536 columns and int64 offsets past
    2^31 values are not counted here)."""
    return 2 + 4 * parts


def spatial_order(positions) -> np.ndarray:
    """A Morton (Z-order) curve through points: ``(n,) int64``, the permutation that visits ``positions
    (n, 3)`` along the curve of their coordinates quantised to 2^21 steps of their bounding box (ties
    keep their order). Rows that follow each other on it are near each other on the surface, so their
    zero patterns agree."""
    p = np.asarray(positions, np.float64)
    if p.ndim != 2 or p.shape[1] != 3:
        raise InputError(f"positions: expected (n, 3), got {p.shape}")
    if not len(p):
        return np.zeros(0, np.int64)
    p = np.nan_to_num(p, nan=0.0, posinf=0.0, neginf=0.0)  # an order only: a bad point goes anywhere
    with np.errstate(over="ignore"):
        if not np.isfinite(p.max(0) - p.min(0)).all():  # coordinates near the float range: their span overflows
            p = p * 0.25  # exact, and the span fits again
    lo, hi = p.min(0), p.max(0)
    span = np.where(hi > lo, hi - lo, 1.0)
    q = np.minimum(((p - lo) / span * (1 << 21)).astype(np.uint64), np.uint64((1 << 21) - 1))
    code = np.zeros(len(p), np.uint64)
    for axis in range(3):
        x = q[:, axis]
        for shift, mask in ((32, 0x1F00000000FFFF), (16, 0x1F0000FF0000FF), (8, 0x100F00F00F00F00F),
                            (4, 0x10C30C30C30C30C3), (2, 0x1249249249249249)):
            x = (x | (x << np.uint64(shift))) & np.uint64(mask)
        code |= x << np.uint64(axis)
    return np.argsort(code, kind="stable")


def order_dtype(n: int):
    """The integer type a row order of ``n`` rows is saved in: uint16 up to 65,536 rows, else uint32."""
    return np.uint16 if n <= 1 << 16 else np.uint32


def check_order(order, n: int) -> np.ndarray:
    """``order`` as an ``(n,) int64`` permutation of ``0 .. n-1`` (None: ``arange(n)``); else InputError."""
    if order is None:
        return np.arange(n, dtype=np.int64)
    o = np.asarray(order)
    if o.shape != (n,) or not np.issubdtype(o.dtype, np.integer):
        raise InputError(f"row order: expected ({n},) integers, got {o.shape} {o.dtype}")
    o = o.astype(np.int64)
    if n and (o.min() < 0 or o.max() >= n or np.count_nonzero(np.bincount(o, minlength=n)) != n):
        raise InputError(f"row order: not a permutation of 0 .. {n - 1}")
    return o


class TileLayout:
    """Transfer stored for relighting: tiles of :data:`TILE_ROWS` rows, each column of a tile dense or
    sparse (dense at a fill of :data:`DENSE_FILL` or when dense is no larger: :data:`DENSE_ID`,
    :func:`sparse_entry_bytes`).

    matrix : csr (n, M) float32, or :class:`prt.transfer.compact.CompactRows` (float16 codes: ``dense`` and
    ``sval`` hold the uint16 codes, ``scale`` the per-row scales, applied once per row after the sum; the
    codes are never decoded into a copy). order : ``(n,) int`` the rows in the order the tiles take them
    (:func:`spatial_order` of the vertices), None: vertex order. Layout row ``i`` is matrix row
    ``order[i]``; tile ``t`` holds layout rows ``t * block .. + m``.

    Arrays (``T`` tiles; ``P`` dense pieces; ``E`` sparse entries; ``M`` columns):

    - ``dptr (T+1,) int64``: tile t's dense pieces are ``P = dptr[t] .. dptr[t+1]``, of columns ``dcol[P]``
      (uint16; int32 when M > 65536), in column order; piece ``p`` of tile ``t`` holds its ``m`` values at
      ``dense[dptr[t] * block + (p - dptr[t]) * m :][:m]`` (the tile's pieces one after the other);
    - ``sptr (T+1,) int64``: tile t's sparse entries are ``E = sptr[t] .. sptr[t+1]``, of columns ``scol[E]``
      in column order; entry ``e`` holds the values ``sval[soff[e * Q] : soff[(e + 1) * Q]]``, those of part
      ``q`` of the tile (rows ``q * SUB_ROWS ..``, ``Q = parts``) from ``soff[e * Q + q]`` on, at local rows
      ``srow`` (uint8) within the part; ``soff (E*Q+1,)`` int32 (int64 past 2^31 values);
    - ``scale (n,) float32`` in layout row order, or None for float32.
    """

    def __init__(self, matrix, block: int = TILE_ROWS, *, order=None):
        if not 1 <= block <= 65536:
            raise InputError(f"block: rows a tile holds, must be in 1 .. 65536, got {block}")
        n, M = self.shape = tuple(int(s) for s in matrix.shape)
        self.block = int(block)
        self.order = check_order(order, n).astype(np.int32 if n < 1 << 31 else np.int64)
        scale = getattr(matrix, "scale", None)
        if scale is not None:  # float16 codes: moved as uint16, never decoded
            vdt = np.dtype(np.uint16)
            self.scale = np.ascontiguousarray(scale[self.order], np.float32)
        else:
            matrix = sp.csr_matrix(matrix, dtype=np.float32)
            vdt = np.dtype(np.float32)
            self.scale = None
        self.sub = min(self.block, SUB_ROWS)
        self.parts = -(-self.block // self.sub)
        rdt = np.dtype(np.uint8)
        entry = sparse_entry_bytes(self.parts)
        cdt = np.dtype(np.uint16 if M <= 65536 else np.int32)
        self.n_tiles = max(1, -(-n // self.block))
        self.col_elems = np.zeros(M, np.int64)  # values a relight reads per column (dense rows + non-zeros)
        # two passes over the tiles, one tile's CSC copy at a time: the choice of each tile's columns (and the
        # sizes), then the values written into arrays allocated once
        dcols, scols, scnt = [], [], []
        for t in range(self.n_tiles):
            a, m = self.tile_rows(t)
            csc = self._tile_csc(matrix, a, m)
            cnt = np.diff(csc.indptr)
            dense = (cnt > 0) & ((vdt.itemsize * m + DENSE_ID <= (vdt.itemsize + rdt.itemsize) * cnt + entry)
                                 | (cnt >= DENSE_FILL * m))
            dc, sc = np.flatnonzero(dense), np.flatnonzero(~dense & (cnt > 0))
            rows = csc[:, sc].indices  # the sparse columns' rows, column after column
            ent = np.repeat(np.arange(len(sc)), cnt[sc])
            scnt.append(np.bincount(ent * self.parts + rows // self.sub, minlength=len(sc) * self.parts))
            dcols.append(dc.astype(cdt)), scols.append(sc.astype(cdt))
            self.col_elems[dc] += m
            self.col_elems[sc] += cnt[sc]
        self.dptr = np.concatenate([[0], np.cumsum([len(d) for d in dcols])]).astype(np.int64)
        self.sptr = np.concatenate([[0], np.cumsum([len(x) for x in scols])]).astype(np.int64)
        self.dcol = np.concatenate(dcols)
        self.scol = np.concatenate(scols)
        del dcols, scols
        cnts = np.concatenate(scnt)
        del scnt
        odt = np.int32 if cnts.sum() < np.iinfo(np.int32).max else np.int64
        self.soff = np.zeros(len(cnts) + 1, odt)
        np.cumsum(cnts, out=self.soff[1:])
        del cnts
        last = self.tile_rows(self.n_tiles - 1)[1]
        self.dense = np.zeros(int(self.dptr[-2]) * self.block + int(self.dptr[-1] - self.dptr[-2]) * last, vdt)
        self.srow = np.empty(int(self.soff[-1]), rdt)
        self.sval = np.empty(int(self.soff[-1]), vdt)
        for t in range(self.n_tiles):
            a, m = self.tile_rows(t)
            csc = self._tile_csc(matrix, a, m)
            D = self.tile_dense(t)
            dc = self.dcol[self.dptr[t]:self.dptr[t + 1]].astype(np.int64)
            for c0 in range(0, len(dc), 256):  # bounded temporaries: 256 pieces at a time
                D[c0:c0 + 256] = csc[:, dc[c0:c0 + 256]].toarray().T
            part = csc[:, self.scol[self.sptr[t]:self.sptr[t + 1]].astype(np.int64)]  # (column, row) order
            s0 = int(self.soff[self.sptr[t] * self.parts])
            self.srow[s0:s0 + part.nnz] = part.indices % self.sub
            self.sval[s0:s0 + part.nnz] = part.data
        self._where = None
        self._csc = None

    def _tile_csc(self, matrix, a: int, m: int) -> sp.csc_matrix:
        """Layout rows ``a .. a + m`` of ``matrix`` (float32 csr, or :class:`~prt.transfer.compact.CompactRows`
        whose codes come as uint16 values) as a CSC copy with sorted indices."""
        rows = self.order[a:a + m]
        if getattr(matrix, "scale", None) is not None:
            part = matrix.subset(rows)
            csr = sp.csr_matrix((part.codes, part.indices_of().astype(np.int32), part.indptr), shape=part.shape)
        else:
            csr = matrix[rows]
        csc = csr.tocsc()
        csc.sort_indices()
        return csc

    def tile_rows(self, t: int) -> tuple[int, int]:
        """First layout row ``a`` and row count ``m`` of tile ``t``."""
        a = t * self.block
        return a, max(0, min(self.shape[0], a + self.block) - a)

    def tile_dense(self, t: int) -> np.ndarray:
        """Tile ``t``'s dense pieces as a ``(pieces, m)`` view of :attr:`dense` (row ``p``: column
        ``dcol[dptr[t] + p]``)."""
        a, m = self.tile_rows(t)
        p0, p1 = int(self.dptr[t]), int(self.dptr[t + 1])
        return self.dense[p0 * self.block:p0 * self.block + (p1 - p0) * m].reshape(p1 - p0, m)

    def where(self) -> np.ndarray:
        """``(M, T)`` int16 (int32 when M > 32766) lookup of a column in each tile: its dense piece within the
        tile (``>= 0``), ``-2 - e`` for its sparse entry ``e`` within the tile, or -1 (no values there). Built on
        the first relight of some of the columns (a relight of all of them reads the tiles' own lists)."""
        if self._where is None:
            n, M = self.shape
            wdt = np.int16 if M <= 32766 else np.int32
            w = np.full((M, self.n_tiles), -1, wdt)
            tile_d = np.repeat(np.arange(self.n_tiles), np.diff(self.dptr))
            w[self.dcol.astype(np.int64), tile_d] = np.arange(len(self.dcol)) - self.dptr[tile_d]
            tile_s = np.repeat(np.arange(self.n_tiles), np.diff(self.sptr))
            w[self.scol.astype(np.int64), tile_s] = -2 - (np.arange(len(self.scol)) - self.sptr[tile_s])
            self._where = w
        return self._where

    @property
    def nbytes(self) -> int:
        """Bytes the layout holds (without the lookup :meth:`where`, built on demand)."""
        arrays = (self.dense, self.dcol, self.dptr, self.sval, self.srow, self.scol, self.soff, self.sptr, self.order)
        return int(sum(a.nbytes for a in arrays) + (0 if self.scale is None else self.scale.nbytes))

    def touched_bytes(self, cols) -> int:
        """Bytes a relight over the lighting columns ``cols`` reads: the values and rows of every kept piece
        and entry with their ids or lookups, the tiles' pointers, the row order and the scales. All columns
        read the tiles' lists (every id, pointer and value); fewer read :meth:`where` at the kept columns
        (a column's ``T`` entries side by side), each kept entry's ``parts + 1`` offsets and each tile's two
        ends of both lists."""
        n, M = self.shape
        cols = np.unique(np.asarray(cols, dtype=np.int64))
        fixed = self.order.nbytes + (0 if self.scale is None else self.scale.nbytes)
        if len(cols) == M:
            return self.nbytes
        keep = np.zeros(M, bool)
        keep[cols] = True
        kd = keep[self.dcol.astype(np.int64)]
        ks = keep[self.scol.astype(np.int64)]
        m_of = np.diff(np.minimum(np.arange(self.n_tiles + 1) * self.block, n))
        vals = int(np.repeat(m_of, np.diff(self.dptr))[kd].sum()) * self.dense.itemsize
        nz = int(np.diff(self.soff).reshape(-1, self.parts)[ks].sum()) * (self.sval.itemsize + self.srow.itemsize)
        look = len(cols) * self.n_tiles * np.dtype(np.int16 if M <= 32766 else np.int32).itemsize
        ptrs = 2 * self.n_tiles * (self.dptr.itemsize + self.sptr.itemsize)  # each tile's two ends of both lists
        return vals + nz + look + int(ks.sum()) * (self.parts + 1) * self.soff.itemsize + ptrs + fixed

    def sparse_csc(self):
        """The sparse entries as CSC over all ``M`` columns, rows in layout order (for the scipy fallback), built
        once: ``(indptr (M+1,), indices (nnz,))`` int32 (int64 past 2^31) and the values (float32, or the float16
        codes as uint16)."""
        if self._csc is None:
            n, M = self.shape
            part = np.repeat(np.arange(len(self.scol) * self.parts), np.diff(self.soff))
            ent, q = np.divmod(part, self.parts)
            tile = np.repeat(np.arange(self.n_tiles), np.diff(self.sptr))
            rows = tile[ent] * self.block + q * self.sub + self.srow.astype(np.int64)
            cols = self.scol.astype(np.int64)[ent]
            m = sp.csc_matrix((self.sval, (rows, cols)), shape=(n, M), dtype=self.sval.dtype)
            m.sort_indices()
            idx = np.int32 if m.nnz < np.iinfo(np.int32).max else np.int64
            self._csc = (m.indptr.astype(idx), m.indices.astype(idx), m.data)
        return self._csc

    def to_csr(self) -> sp.csr_matrix:
        """The stored values back as a csr ``(n, M)`` in matrix row order (float32, or the uint16 codes): for
        tests, a copy."""
        n, M = self.shape
        parts_r, parts_c, parts_v = [], [], []
        for t in range(self.n_tiles):
            a, m = self.tile_rows(t)
            D = self.tile_dense(t)
            rr, pp = np.nonzero(D.T)
            parts_r.append(a + rr), parts_c.append(self.dcol[self.dptr[t] + pp].astype(np.int64))
            parts_v.append(D[pp, rr])
        ip, ix, dv = self.sparse_csc()
        sparse = sp.csc_matrix((dv, ix, ip), shape=(n, M)).tocoo()
        r = np.concatenate(parts_r + [sparse.row.astype(np.int64)])
        c = np.concatenate(parts_c + [sparse.col.astype(np.int64)])
        v = np.concatenate(parts_v + [sparse.data])
        return sp.csr_matrix((v, (self.order[r], c)), shape=(n, M))
