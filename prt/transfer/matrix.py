"""The precomputed data: :class:`Transfer`, the sparse wavelet-domain transfer of n vertices.

``T[v, texel] = V(x_v, w) * max(0, n_v . w) / pi`` on a cube map, Haar transformed and sparsified
(albedo is applied at relighting). It is stored as float32 (the reference) or in the compact float16
format (:mod:`prt.transfer.compact`); its byte size in that format (:attr:`Transfer.nbytes`, the payload
of a saved file) is the paper's "precomputed data size"."""
from __future__ import annotations

import os
from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp

from prt.errors import InputError
from prt.transfer.compact import CompactRows
from prt.transfer.blocks import TileLayout, check_order, order_dtype, spatial_order

#: Default sparsification: a wavelet coefficient is dropped when its magnitude is below this
#: fraction of the largest coefficient magnitude of the same vertex. Chosen by measurement on the
#: default scene at R = 32 with all lighting terms (tests/test_transfer.py::test_default_threshold_error):
#: threshold -> relit-image relative RMSE added, bytes per vertex:
#: 1e-3 -> 1.4e-2, 7.7 KB; 3e-4 -> 1.2e-3, 12.2 KB; 1e-4 -> 1.0e-3, 14.4 KB; 3e-5 -> 1.4e-4, 15.8 KB.
#: 3e-5 is the largest tried that adds < 0.1 %. (A sharp sun multiplies the fine-scale transfer
#: coefficients around it by very large lighting coefficients, so they cannot be dropped freely.)
DEFAULT_REL_THRESHOLD = 3e-5


def check_rel_threshold(rel_threshold, name: str = "rel_threshold") -> float:
    """``rel_threshold`` (unchanged) when it is a fraction in [0, 1]; else :class:`InputError` naming
    ``name`` (e.g. ``"--rel-threshold"``)."""
    try:
        ok = bool(np.isfinite(rel_threshold) and 0 <= rel_threshold <= 1)
    except TypeError:
        ok = False
    if not ok:
        raise InputError(f"{name}: must be a fraction in [0, 1], got {rel_threshold!r}")
    return rel_threshold


#: the file format of :meth:`Transfer.save` (``format`` entry) and its version; a file without them, or
#: of another version, is not read (one-line :class:`InputError`)
FILE_FORMAT = "prt-transfer"
FILE_VERSION = 4


@dataclass
class Transfer:
    """Sparse wavelet-domain transfer of n vertices, in its stored format.

    stored : ``scipy.sparse.csr_matrix (n, 6 R^2) float32`` (storage ``"float32"``, the reference) or
    :class:`prt.transfer.compact.CompactRows` (``"float16"``); :attr:`matrix` is always a float32 CSR
    (for float16, a decoded copy made on each access: the relight reads :attr:`stored` directly).
    """

    stored: object
    R: int
    rel_threshold: float = DEFAULT_REL_THRESHOLD
    rays: int = 0
    """visibility rays cast to compute it"""
    seconds: float = 0.0
    """wall time of its precompute"""
    sqnorms: np.ndarray | None = field(default=None, repr=False, compare=False)
    """(n,) float64 squared row norms of the stored (decoded) rows when the precompute gave them
    (bit-identical to :func:`prt.refine.criteria.row_sqnorms`), else None"""
    row_order: np.ndarray | None = field(default=None, repr=False, compare=False)
    """(n,) the order in which the relight layout takes the rows (:func:`prt.transfer.blocks.spatial_order` of
    the vertices, set by the precompute; saved with the rows), None: vertex order"""
    _layout: object = field(default=None, repr=False, compare=False)
    """cached :class:`TileLayout` for relighting (built on first use; rebuild if matrix changes)"""

    def __post_init__(self):
        if self.row_order is not None:
            o = check_order(self.row_order, self.stored.shape[0])
            self.row_order = o.astype(order_dtype(len(o)))  # as saved

    def ordered(self, positions) -> "Transfer":
        """This transfer with its rows taken in :func:`~prt.transfer.blocks.spatial_order` of ``positions (n, 3)``
        by the relight layout (the same rows: a relight gives the same numbers up to the order of its sums)."""
        return Transfer(self.stored, self.R, self.rel_threshold, self.rays, self.seconds, self.sqnorms,
                        spatial_order(positions))

    @property
    def storage(self) -> str:
        """The stored format: ``"float32"`` or ``"float16"`` (:data:`prt.transfer.compact.Storage`)."""
        return getattr(self.stored, "storage", "float32")

    @property
    def matrix(self) -> sp.csr_matrix:
        """The rows as a float32 CSR matrix: the stored matrix itself (float32), or a decoded copy
        (float16, made on each access: bind it once when it is needed several times)."""
        if isinstance(self.stored, CompactRows):
            return self.stored.decoded()
        return self.stored

    def columns(self) -> "TileLayout":
        """The transfer laid out for relighting (:class:`~prt.transfer.blocks.TileLayout`: tiles of rows in
        :attr:`row_order`, each lighting column dense or sparse per tile, Ng 2003), built once and cached; it
        keeps the stored format (float16 codes stay codes)."""
        if self._layout is None or self._layout.shape != tuple(self.stored.shape):
            self._layout = TileLayout(self.stored, order=self.row_order)
        return self._layout

    def layout_nbytes(self) -> int:
        return self.columns().nbytes

    def touched_bytes(self, cols) -> int:
        """Bytes of the tile layout a relight with lighting coefficients ``cols`` reads."""
        return self.columns().touched_bytes(cols)

    @property
    def n(self) -> int:
        return self.stored.shape[0]

    @property
    def nbytes(self) -> int:
        """Bytes of the stored data (the payload a saved file holds, :meth:`payload`): float32 values +
        int32 column indices + row pointers, or float16 codes + per-row column masks (or column indices and row
        pointers, whichever is smaller) + scales; and the relight's row order when it has one (2 bytes a
        vertex up to 65,536 vertices, else 4)."""
        return int(sum(a.nbytes for a in self.payload().values()))

    @property
    def nnz(self) -> int:
        return int(self.stored.nnz)

    def payload(self) -> dict:
        """The arrays of the stored data by name."""
        order = {} if self.row_order is None else {"row_order": self.row_order}
        if isinstance(self.stored, CompactRows):
            return {**self.stored.to_arrays(), **order}
        m = self.stored
        return {"data": m.data, "indices": m.indices, "indptr": m.indptr, **order}

    def subset(self, rows) -> "Transfer":
        """The rows ``rows`` (indices or a boolean mask), in that order; the relight order keeps theirs among
        themselves."""
        order = None
        if self.row_order is not None:
            rows = np.arange(self.n)[rows]  # indices or a boolean mask
            rank = np.empty(self.n, np.int64)
            rank[self.row_order.astype(np.int64)] = np.arange(self.n)
            order = np.argsort(rank[rows], kind="stable")
        if isinstance(self.stored, CompactRows):
            return Transfer(self.stored.subset(rows), self.R, self.rel_threshold, 0, 0.0, row_order=order)
        return Transfer(self.stored[rows], self.R, self.rel_threshold, 0, 0.0, row_order=order)

    @staticmethod
    def vstack(parts, R=None, rel_threshold=DEFAULT_REL_THRESHOLD) -> "Transfer":
        """The rows of ``parts`` (None entries skipped; all in one storage) one after the other; with no
        parts, an empty float32 ``(0, 6 R^2)`` transfer, for which ``R`` must be given."""
        parts = [p for p in parts if p is not None]
        if not parts:
            if R is None:
                raise ValueError("Transfer.vstack: no parts, so R must be given")
            return Transfer(sp.csr_matrix((0, 6 * R * R), dtype=np.float32), R, rel_threshold)
        R = R or parts[0].R
        if len({p.storage for p in parts}) > 1:
            raise ValueError("Transfer.vstack: parts in different storage formats")
        if parts[0].storage == "float16":
            m = CompactRows.vstack([p.stored for p in parts])
        else:
            m = sp.vstack([p.stored for p in parts], format="csr").astype(np.float32)
        order = None  # each part's relight order (vertex order for a part without one), the parts one after the other
        if any(p.row_order is not None for p in parts):
            starts = np.cumsum([0] + [p.n for p in parts[:-1]])
            order = np.concatenate([(np.arange(p.n) if p.row_order is None else p.row_order.astype(np.int64)) + s
                                    for p, s in zip(parts, starts)])
        return Transfer(m, R, parts[0].rel_threshold, sum(p.rays for p in parts), sum(p.seconds for p in parts),
                        row_order=order)

    def to_arrays(self) -> dict:
        """Everything :meth:`save` writes, by name: the format and version, the storage, the shape, the
        settings and the payload (:meth:`payload`)."""
        return dict(format=np.array(FILE_FORMAT), version=np.array(FILE_VERSION), storage=np.array(self.storage),
                    shape=np.array(self.stored.shape, np.int64), R=np.array(self.R),
                    rel_threshold=np.array(self.rel_threshold), rays=np.array(self.rays),
                    seconds=np.array(self.seconds), **self.payload())

    @staticmethod
    def from_arrays(z, path) -> "Transfer":
        """The transfer in the arrays ``z`` (an open ``.npz`` or a dict, as :meth:`to_arrays` gives);
        :class:`InputError` naming ``path`` when they are not a transfer of this version."""
        where = os.fspath(path)
        try:
            fmt, ver = str(z["format"]), int(z["version"])
        except Exception:  # noqa: BLE001 - no format entry: a foreign file or an older version
            raise InputError(f"{where}: not a transfer file (no format/version entry)") from None
        if fmt != FILE_FORMAT or ver != FILE_VERSION:
            raise InputError(f"{where}: {fmt!r} version {ver}, expected {FILE_FORMAT!r} version {FILE_VERSION}")
        try:
            storage, shape = str(z["storage"]), tuple(int(x) for x in z["shape"])
            if storage == "float16":
                m = CompactRows.from_arrays(z, shape)
            elif storage == "float32":
                m = sp.csr_matrix((z["data"], z["indices"], z["indptr"]), shape=shape)
                if m.data.dtype != np.float32:
                    raise ValueError("data type")
            else:
                raise ValueError(f"unknown storage {storage!r}")
            order = z["row_order"] if "row_order" in set(getattr(z, "files", z)) else None
            return Transfer(m, int(z["R"]), float(z["rel_threshold"]), int(z["rays"]), float(z["seconds"]),
                            row_order=order)
        except Exception as exc:  # noqa: BLE001 - truncated or inconsistent: one line naming the file
            raise InputError(f"{where}: not a readable transfer file ({type(exc).__name__}: {exc})") from None

    def save(self, path) -> None:
        """Write to ``.npz`` atomically (:meth:`to_arrays`)."""
        from prt.io import save_npz_atomic

        save_npz_atomic(path, **self.to_arrays())

    @staticmethod
    def load(path) -> "Transfer":
        """Read a file :meth:`save` wrote; :class:`InputError` naming it when it is truncated, foreign or
        of another version."""
        try:
            with np.load(path, allow_pickle=False) as z:
                return Transfer.from_arrays(z, path)
        except InputError:
            raise
        except Exception as exc:  # noqa: BLE001 - not an npz at all (truncated zip, other file)
            raise InputError(f"{os.fspath(path)}: not a readable transfer file ({type(exc).__name__})") from None


def sparsify(coeffs, rel_threshold: float = DEFAULT_REL_THRESHOLD) -> sp.csr_matrix:
    """Drop coefficients with ``|c| < rel_threshold * max_m |c_m|`` per row.

    coeffs : (n, M) float dense wavelet coefficients. Returns csr (n, M) float32.
    """
    c = np.asarray(coeffs, dtype=np.float32)
    check_rel_threshold(rel_threshold)
    amax = np.abs(c).max(axis=1, keepdims=True)
    keep = np.abs(c) >= rel_threshold * amax
    keep &= c != 0
    rows, cols = np.nonzero(keep)
    return sp.csr_matrix((c[rows, cols], (rows, cols)), shape=c.shape, dtype=np.float32)
