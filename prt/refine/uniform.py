"""Uniform meshes of an object: exact ``n x n`` grids for a grid object, midpoint 1-to-4 levels for any
other mesh."""
from __future__ import annotations

import dataclasses
import math

import numpy as np

from prt.errors import InputError
from prt.refine.config import RefineConfig
from prt.refine.subdivide import midpoint_levels, midpoint_vertex_counts, resample_grid
from prt.scene.model import SceneObject


def uniform_object(obj: SceneObject, n: int) -> SceneObject:
    """Uniform mesh of an object: a grid object gets exactly ``n x n`` vertices (exact for any affine
    placement of the plane); any other mesh gets ``n`` midpoint 1-to-4 levels."""
    n = int(n)
    if obj.grid is not None:
        side = int(obj.grid[1])
        p, f = resample_grid(obj.positions, side, n)
        nrm = np.asarray(obj.normals, np.float64)
        if np.allclose(nrm, nrm[0], atol=1e-12):
            normals = np.tile(nrm[0], (len(p), 1))
        else:
            from prt.geometry.mesh import normalize

            normals = normalize(resample_grid(nrm, side, n)[0])
        return dataclasses.replace(obj, positions=p, faces=f, normals=normals, grid=(float(obj.grid[0]), n))
    p, nrm, f = midpoint_levels(obj.positions, obj.normals, obj.faces, n)
    return dataclasses.replace(obj, positions=p, faces=f, normals=nrm, grid=None)


def _uniform_for(obj: SceneObject, cfg: RefineConfig) -> SceneObject:
    if cfg.vertices is None:
        raise InputError("uniform: give the vertex count (--vertices N, N = n^2 for a grid)")
    v = int(cfg.vertices)
    if obj.grid is not None:
        n = math.isqrt(v)
        if n * n != v or n < 2:
            raise InputError(f"vertices: uniform on grid object {obj.name!r} needs a square count n x n "
                             f"(e.g. {max(n, 2) ** 2} or {(max(n, 2) + 1) ** 2}), got {v}")
        return uniform_object(obj, n)
    counts = midpoint_vertex_counts(obj.faces, obj.n_vertices, 6)
    if v not in counts:
        raise InputError(f"vertices: uniform midpoint levels of {obj.name!r} give {', '.join(map(str, counts))} "
                         f"vertices, got {v}")
    return uniform_object(obj, counts.index(v))
