"""Cube maps ``(6, R, R)``: texel directions, exact solid angles, energy-conserving projection.

Face f has outward axis N_f and in-face axes U_f (columns, i) and V_f (rows, j); texel (f, j, i)
covers ``N + x U + y V`` for ``x in [-1 + 2i/R, -1 + 2(i+1)/R]``, ``y`` likewise with j.
Faces in order +x, -x, +y, -y, +z, -z.
"""
from __future__ import annotations

import functools

import numpy as np

from prt.errors import InputError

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
