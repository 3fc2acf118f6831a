"""Procedural meshes as plain arrays: a box and a torus (the grid plane is in :mod:`prt.geometry.mesh`)."""
from __future__ import annotations

import numpy as np

from prt.geometry import mesh as _mesh


def box_mesh(size=(1.0, 1.0, 1.0), segments: int = 1):
    """An axis-aligned box centred at the origin with flat faces (vertices not shared between faces).

    Returns ``positions (6 (segments+1)^2, 3) float64, faces (12 segments^2, 3) int64, normals`` (same
    shape as positions, float64)
    with outward, counter-clockwise winding; each face is a ``segments x segments`` grid.
    """
    gp, gf = _mesh.grid_plane(1.0, segments + 1)  # y = 0, x, z in [-0.5, 0.5], normal +y
    rots = [np.eye(3), np.diag([1.0, -1.0, -1.0]),
            np.array([[0, 1, 0], [-1, 0, 0], [0, 0, 1]], float), np.array([[0, -1, 0], [1, 0, 0], [0, 0, 1]], float),
            np.array([[1, 0, 0], [0, 0, -1], [0, 1, 0]], float), np.array([[1, 0, 0], [0, 0, 1], [0, -1, 0]], float)]
    R = np.stack(rots)  # (6, 3, 3)
    nrm = R[:, :, 1]  # R @ +y
    p = np.einsum("fij,vj->fvi", R, gp) + 0.5 * nrm[:, None, :]  # (6, V, 3)
    p = p * np.asarray(size, np.float64)
    n = np.broadcast_to(nrm[:, None, :], p.shape)
    f = gf[None] + (np.arange(6) * len(gp))[:, None, None]
    return p.reshape(-1, 3), f.reshape(-1, 3).astype(np.int64), np.ascontiguousarray(n.reshape(-1, 3))


def torus_mesh(major_radius=0.3, minor_radius=0.1, major_sections=48, minor_sections=24):
    """A torus around the +y axis centred at the origin, with exact normals.

    Returns ``positions (M m, 3) float64, faces (2 M m, 3) int64, normals (M m, 3) float64`` for
    ``M = major_sections``, ``m = minor_sections``; outward counter-clockwise winding.
    """
    M, m = int(major_sections), int(minor_sections)
    phi = 2 * np.pi * np.arange(M) / M
    psi = 2 * np.pi * np.arange(m) / m
    P, S = np.meshgrid(phi, psi, indexing="ij")  # (M, m)
    n = np.stack([np.cos(S) * np.cos(P), np.sin(S), np.cos(S) * np.sin(P)], axis=-1)
    ring = np.stack([np.cos(P), np.zeros_like(P), np.sin(P)], axis=-1)
    p = major_radius * ring + minor_radius * n
    idx = np.arange(M * m).reshape(M, m)
    a, b = idx, np.roll(idx, -1, axis=0)  # next along phi
    c, d = np.roll(idx, -1, axis=1), np.roll(b, -1, axis=1)  # next along psi
    f = np.concatenate([np.stack([a, c, b], -1).reshape(-1, 3), np.stack([b, c, d], -1).reshape(-1, 3)])
    p, n = p.reshape(-1, 3), n.reshape(-1, 3)
    fn = np.cross(p[f[:, 1]] - p[f[:, 0]], p[f[:, 2]] - p[f[:, 0]])
    if np.einsum("ij,ij->", fn, n[f[:, 0]]) < 0:
        f = f[:, [0, 2, 1]]
    return p, f.astype(np.int64), n
