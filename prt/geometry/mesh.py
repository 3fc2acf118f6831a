"""Triangle meshes as plain arrays: procedural shapes, vertex normals, validation."""
from __future__ import annotations

import numpy as np

from prt.errors import InputError


def grid_plane(size: float, n: int):
    """An ``n x n`` vertex grid in the plane y = 0, centred at the origin, side ``size``.

    Returns ``positions (n*n, 3) float64`` (row-major over z then x) and ``faces (2(n-1)^2, 3) int64``
    wound so the normal is +y (counter-clockwise seen from above).
    """
    n = int(n)
    if n < 2:
        raise InputError(f"grid vertices: need at least 2 per side, got {n}")
    c = np.linspace(-size / 2, size / 2, n)
    z, x = np.meshgrid(c, c, indexing="ij")
    positions = np.stack([x.ravel(), np.zeros(n * n), z.ravel()], axis=1)
    idx = np.arange(n * n).reshape(n, n)
    a, b = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel()
    c_, d = idx[1:, :-1].ravel(), idx[1:, 1:].ravel()
    # a=(x0,z0) b=(x1,z0) c=(x0,z1) d=(x1,z1); (a, c, b) has normal (c-a)x(b-a) = +z x +x = +y
    faces = np.concatenate([np.stack([a, c_, b], 1), np.stack([b, c_, d], 1)], axis=0)
    return positions, faces.astype(np.int64)


def vertex_normals(positions, faces) -> np.ndarray:
    """Area-weighted vertex normals ``(n, 3) float64``; an isolated vertex gets +y."""
    p = np.asarray(positions, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    fn = np.cross(p[f[:, 1]] - p[f[:, 0]], p[f[:, 2]] - p[f[:, 0]])  # length = 2 area
    vn = np.zeros_like(p)
    for k in range(3):
        np.add.at(vn, f[:, k], fn)
    return normalize(vn, fallback=(0.0, 1.0, 0.0))


def normalize(v, fallback=(0.0, 1.0, 0.0)) -> np.ndarray:
    """Rows of ``v (n, 3)`` scaled to unit length; zero rows become ``fallback``."""
    v = np.asarray(v, dtype=np.float64)
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    out = np.where(n > 1e-300, v / np.where(n > 1e-300, n, 1.0), np.asarray(fallback, dtype=np.float64))
    return out


def validate_mesh(positions, faces, where="mesh"):
    """Check shapes, finiteness and index range; returns ``(positions float64, faces int64)``."""
    p = np.asarray(positions)
    f = np.asarray(faces)
    if p.ndim != 2 or p.shape[1] != 3 or len(p) == 0:
        raise InputError(f"{where}: vertex positions must be a non-empty (n, 3) array, got shape {p.shape}")
    if f.ndim != 2 or f.shape[1] != 3:
        raise InputError(f"{where}: faces must be triangles, an (m, 3) array, got shape {f.shape}")
    if len(f) == 0:
        raise InputError(f"{where}: mesh has no faces")
    if not np.isfinite(p).all():
        raise InputError(f"{where}: vertex positions contain NaN or Inf")
    if f.min() < 0 or f.max() >= len(p):
        raise InputError(f"{where}: face indices out of range [0, {len(p)})")
    return p.astype(np.float64), f.astype(np.int64)


def face_areas(positions, faces) -> np.ndarray:
    """``(m,) float64`` triangle areas."""
    p = np.asarray(positions, dtype=np.float64)
    f = np.asarray(faces)
    return 0.5 * np.linalg.norm(np.cross(p[f[:, 1]] - p[f[:, 0]], p[f[:, 2]] - p[f[:, 0]]), axis=1)
