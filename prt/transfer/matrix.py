"""The precomputed data: :class:`Transfer`, the sparse wavelet-domain transfer of n vertices.

``T[v, texel] = V(x_v, w) * max(0, n_v . w) / pi`` on a cube map, Haar transformed and sparsified
(albedo is applied at relighting). Its byte size (:attr:`Transfer.nbytes`: values, column indices and
row pointers) is the paper's "precomputed data size"."""
from __future__ import annotations

import os
from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp

from prt.errors import InputError
from prt.transfer.layout import ColumnLayout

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
    :func:`prt.refine.criteria.row_sqnorms`), else None"""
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
        """The rows of ``parts`` (None entries skipped) one after the other; with no parts, an empty
        ``(0, 6 R^2)`` transfer, for which ``R`` must be given."""
        parts = [p for p in parts if p is not None]
        if not parts:
            if R is None:
                raise ValueError("Transfer.vstack: no parts, so R must be given")
            return Transfer(sp.csr_matrix((0, 6 * R * R), dtype=np.float32), R, rel_threshold)
        R = R or parts[0].R
        m = sp.vstack([p.matrix for p in parts], format="csr").astype(np.float32)
        return Transfer(m, R, parts[0].rel_threshold, sum(p.rays for p in parts), sum(p.seconds for p in parts))

    def save(self, path) -> None:
        """Write to ``.npz`` atomically."""
        from prt.io import save_npz_atomic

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
