"""Per-vertex transfer: ``T[v, texel] = V(x_v, w) * max(0, n_v . w) / pi`` on a cube map, wavelet
transformed and sparsified (albedo is applied at relighting).

The precomputed data of the paper is the sparse matrix of wavelet coefficients; its byte size
(:attr:`Transfer.nbytes`: values, column indices and row pointers) is the "precomputed data size".
"""
from __future__ import annotations

import os
import time
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from .cubemap import check_resolution, texel_directions
from .errors import InputError
from .wavelet import haar_forward

#: Default sparsification: a wavelet coefficient is dropped when its magnitude is below this
#: fraction of the largest coefficient magnitude of the same vertex. Chosen by measurement
#: (tests/test_transfer.py::test_default_threshold_error, bench): it adds < 0.1 % relative error
#: to the relit image of the default scene.
DEFAULT_REL_THRESHOLD = 1e-3

#: Ray origins are offset along the normal by this fraction of the scene's bounding-box diagonal.
RAY_OFFSET_FRACTION = 1e-4

#: vertices per precompute chunk (bounds memory: chunk * 6R^2 float32 dense transfer at a time)
VERTEX_CHUNK = 256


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


def compute_transfer(positions, normals, R: int = 32, caster=None, offset: float = 1e-4,
                     rel_threshold: float = DEFAULT_REL_THRESHOLD, chunk: int = VERTEX_CHUNK,
                     progress: bool | str = False) -> Transfer:
    """Precompute the sparse wavelet transfer of vertices.

    Parameters
    ----------
    positions, normals : (n, 3) float
    R : cube face resolution (power of two)
    caster : RayCaster over every mesh that can occlude, or None for V = 1 (no rays cast)
    offset : ray origin offset along the normal (see :func:`ray_offset`)
    rel_threshold : sparsification (see :func:`sparsify`)
    progress : False, True, or a label for a tqdm progress bar
    """
    R = check_resolution(R)
    t0 = time.perf_counter()
    p = np.asarray(positions, dtype=np.float64)
    n = np.asarray(normals, dtype=np.float64)
    parts, rays = [], 0
    starts = range(0, len(p), chunk)
    if progress and len(p) > chunk:
        from tqdm.auto import tqdm

        starts = tqdm(starts, desc=progress if isinstance(progress, str) else "transfer", unit="chunk",
                      leave=False)
    for s in starts:
        T, r = dense_transfer(p[s:s + chunk], n[s:s + chunk], R, caster, offset)
        rays += r
        parts.append(sparsify(haar_forward(T), rel_threshold))
    M = 6 * R * R
    mat = sp.vstack(parts, format="csr") if parts else sp.csr_matrix((0, M), dtype=np.float32)
    return Transfer(mat.astype(np.float32), R, rel_threshold, rays, time.perf_counter() - t0)
