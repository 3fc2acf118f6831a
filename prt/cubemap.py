"""Cube maps ``(6, R, R)``: texel directions, exact solid angles, energy-conserving projection.

Face f has outward axis N_f and in-face axes U_f (columns, i) and V_f (rows, j); texel (f, j, i)
covers ``N + x U + y V`` for ``x in [-1 + 2i/R, -1 + 2(i+1)/R]``, ``y`` likewise with j.
Faces in order +x, -x, +y, -y, +z, -z.
"""
from __future__ import annotations

import functools

import numpy as np

from .envmap import lookup_uv, uv_to_directions
from .errors import InputError

#: (6, 3, 3): for each face the rows N, U, V
FACE_FRAMES = np.array([
    [[1, 0, 0], [0, 0, -1], [0, -1, 0]],
    [[-1, 0, 0], [0, 0, 1], [0, -1, 0]],
    [[0, 1, 0], [1, 0, 0], [0, 0, 1]],
    [[0, -1, 0], [1, 0, 0], [0, 0, -1]],
    [[0, 0, 1], [1, 0, 0], [0, -1, 0]],
    [[0, 0, -1], [-1, 0, 0], [0, -1, 0]],
], dtype=np.float64)


def check_resolution(R, where="cube resolution R") -> int:
    """Return ``int(R)`` if it is a power of two >= 2, else raise :class:`InputError`."""
    try:
        r = int(R)
    except (TypeError, ValueError):
        raise InputError(f"{where}: must be an integer power of two, got {R!r}") from None
    if r != R or r < 2 or (r & (r - 1)):
        raise InputError(f"{where}: must be a power of two >= 2 (e.g. 16, 32, 64), got {R!r}")
    return r


@functools.lru_cache(maxsize=16)
def _texel_directions(R: int) -> np.ndarray:
    c = (np.arange(R) + 0.5) / R * 2 - 1
    y, x = np.meshgrid(c, c, indexing="ij")  # (R, R): row j, column i
    N, U, V = FACE_FRAMES[:, 0], FACE_FRAMES[:, 1], FACE_FRAMES[:, 2]
    d = N[:, None, None, :] + x[None, ..., None] * U[:, None, None, :] + y[None, ..., None] * V[:, None, None, :]
    d /= np.linalg.norm(d, axis=-1, keepdims=True)
    d.setflags(write=False)
    return d


def texel_directions(R: int) -> np.ndarray:
    """Unit directions of texel centres: ``(6, R, R, 3) float64`` (read-only, cached)."""
    return _texel_directions(check_resolution(R))


def _corner_term(x, y):
    return np.arctan2(x * y, np.sqrt(x * x + y * y + 1.0))


@functools.lru_cache(maxsize=16)
def _solid_angles(R: int) -> np.ndarray:
    e = np.arange(R + 1) / R * 2 - 1
    A = _corner_term(e[None, :], e[:, None])  # (R+1, R+1) indexed [y, x]
    w = A[1:, 1:] - A[:-1, 1:] - A[1:, :-1] + A[:-1, :-1]
    w = np.broadcast_to(w, (6, R, R)).copy()
    w.setflags(write=False)
    return w


def solid_angles(R: int) -> np.ndarray:
    """Exact solid angle of each texel: ``(6, R, R) float64``; sums to 4 pi."""
    return _solid_angles(check_resolution(R))


def directions_to_index(dirs, R: int) -> np.ndarray:
    """Flat texel index ``f*R*R + j*R + i`` of each direction ``(..., 3)``: ``(...) int64``."""
    d = np.asarray(dirs, dtype=np.float64)
    a = np.abs(d)
    axis = np.argmax(a, axis=-1)
    comp = np.take_along_axis(d, axis[..., None], axis=-1)[..., 0]
    face = 2 * axis + (comp < 0)
    F = FACE_FRAMES[face]  # (..., 3, 3)
    denom = np.abs(comp)
    denom = np.where(denom > 0, denom, 1.0)
    x = np.einsum("...k,...k->...", d, F[..., 1, :]) / denom
    y = np.einsum("...k,...k->...", d, F[..., 2, :]) / denom
    i = np.clip(np.floor((x + 1) * 0.5 * R), 0, R - 1).astype(np.int64)
    j = np.clip(np.floor((y + 1) * 0.5 * R), 0, R - 1).astype(np.int64)
    return face * R * R + j * R + i


def from_latlong(env, R: int = 32, rotate_y: float = 0.0, supersample: int = 4,
                 chunk_rows: int = 64) -> np.ndarray:
    """Project a lat-long map onto a cube map, conserving energy.

    The continuous environment Mitsuba sees (bilinear interpolation of ``env``) is sampled on a grid
    ``supersample`` times finer than the lat-long pixels; each sample carries radiance times its
    exact solid angle into the cube texel that contains its (rotated) direction; each texel's sum is
    divided by the texel's solid angle. A sun smaller than a lat-long pixel keeps its energy (it is
    never skipped between cube texel centres).

    Parameters
    ----------
    env : (H, W, 3) float32 lat-long radiance
    R : cube face resolution, a power of two
    rotate_y : degrees about +y (the emitter's to_world)

    Returns
    -------
    cube : (6, R, R, 3) float32 average radiance of each texel
    """
    R = check_resolution(R)
    env = np.asarray(env, dtype=np.float32)
    H, W = env.shape[:2]
    s = int(supersample)
    nu, nv = W * s, H * s
    u = (np.arange(nu) + 0.5) / nu
    v_edges = np.arange(nv + 1) / nv
    dphi = 2 * np.pi / nu
    flux = np.zeros((6 * R * R, 3), dtype=np.float64)
    for r0 in range(0, nv, chunk_rows):
        r1 = min(nv, r0 + chunk_rows)
        vc = (np.arange(r0, r1) + 0.5) / nv
        w = (np.cos(np.pi * v_edges[r0:r1]) - np.cos(np.pi * v_edges[r0 + 1:r1 + 1])) * dphi  # (rows,)
        uu, vv = np.meshgrid(u, vc)  # (rows, nu)
        rad = lookup_uv(env, uu, vv).astype(np.float64) * w[:, None, None]
        idx = directions_to_index(uv_to_directions(uu, vv, rotate_y), R).ravel()
        for c in range(3):
            flux[:, c] += np.bincount(idx, weights=rad[..., c].ravel(), minlength=6 * R * R)
    cube = flux.reshape(6, R, R, 3) / solid_angles(R)[..., None]
    return cube.astype(np.float32)


def cube_flux(cube) -> np.ndarray:
    """``(3,) float64`` integral over the sphere of a ``(6, R, R, 3)`` cube map."""
    cube = np.asarray(cube, dtype=np.float64)
    return np.einsum("fjic,fji->c", cube, solid_angles(cube.shape[1]))
