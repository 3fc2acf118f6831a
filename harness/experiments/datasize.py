"""Precomputed data size at two sparsifications: the near-lossless default and one lossy Ng-style one.

The paper's data claim (18.8 MB for 2,154 adaptive vertices against 47.0 MB for 10,201 uniform ones:
1.89 x the bytes per vertex) depends on the sparsification: at the default relative threshold
(:data:`prt.transfer.matrix.DEFAULT_REL_THRESHOLD`, 3e-5, near-lossless) occluded vertices store fewer
coefficients, so adaptive meshes (whose vertices crowd into shadows) store *less* per vertex than
uniform ones. The lossy setting is judged beside it; the meshes stay the same: the stored rows are
re-sparsified (:func:`resparsify`), which is exact (see there), so no transfer is recomputed.
"""
from __future__ import annotations

import numpy as np
import scipy.sparse as sp

#: Ng-style lossy sparsification (relative to each vertex's largest coefficient). Issue 12: a relative
#: threshold near 1e-2 reproduces the paper's 1.9 x bytes per adaptive vertex (against uniform's) on
#: the default scene, where the near-lossless default gives 0.60-0.98 x; Ng et al. 2003 keep a few
#: percent of the coefficients, which is this regime.
LOSSY_REL_THRESHOLD = 1e-2


def resparsify(matrix, rel_threshold: float, *, weights=None) -> sp.csr_matrix:
    """Each row of CSR ``matrix (n, M) float32`` thresholded again by the precompute's rule: keep
    ``|c| >= rel_threshold * max_row |c|`` (float32, as ``prt.transfer.precompute._sparsify_parts``).

    Exact for a threshold at or above the one the rows were stored with: the stored rows keep their
    largest coefficient (so ``max_row`` is the dense row's), and every coefficient dropped before is
    below the old threshold times ``max_row``, hence below the new one. Returns a new csr_matrix.

    weights : ``(M,)`` non-negative per-coefficient weights ``w``, or None (the precompute's rule). With them
    the rule ranks by ``s = |c| w`` instead: keep ``s >= rel_threshold * max_row s`` (float64), a weighted
    truncation (e.g. by support area, or by a lighting prior's typical ``|L|``); its rows are a subset of the
    stored ones (a coefficient the precompute dropped stays dropped)."""
    m = sp.csr_matrix(matrix)
    n = m.shape[0]
    data = np.asarray(m.data, np.float32)
    if weights is None:
        a = np.abs(data)
        tiny = np.finfo(np.float32).tiny
    else:
        w = np.asarray(weights, np.float64)
        if w.shape != (m.shape[1],) or not np.all(np.isfinite(w)) or w.min(initial=0.0) < 0:
            raise ValueError(f"weights: expected ({m.shape[1]},) finite non-negative values, got shape {w.shape}")
        a = np.abs(data).astype(np.float64) * w[m.indices]
        tiny = np.finfo(np.float64).tiny
    counts = np.diff(m.indptr)
    rows = np.repeat(np.arange(n), counts)
    rmax = np.zeros(n, a.dtype)
    full = counts > 0
    if full.any():
        rmax[full] = np.maximum.reduceat(a, m.indptr[:-1][full])
    thr = np.maximum(rmax * a.dtype.type(rel_threshold), tiny)
    keep = a >= thr[rows]
    indptr = np.concatenate([[0], np.cumsum(np.bincount(rows[keep], minlength=n))]).astype(m.indptr.dtype)
    return sp.csr_matrix((data[keep], m.indices[keep], indptr), shape=m.shape)


def csr_nbytes(matrix) -> int:
    """Bytes of a CSR matrix as :attr:`prt.transfer.matrix.Transfer.nbytes` counts them."""
    return int(matrix.data.nbytes + matrix.indices.nbytes + matrix.indptr.nbytes)


def lossy_nbytes(transfer, rel_threshold: float = LOSSY_REL_THRESHOLD) -> int:
    """Bytes of ``transfer`` (a :class:`prt.transfer.matrix.Transfer`) re-sparsified at ``rel_threshold``,
    in its own stored format (float16 codes re-sparsified by their decoded values, which keeps each
    row's largest, so the rule is as exact as for float32)."""
    m = resparsify(transfer.matrix, rel_threshold)
    if transfer.storage == "float16":
        from prt.transfer.compact import CompactRows

        return CompactRows.from_csr(m).nbytes
    return csr_nbytes(m)
