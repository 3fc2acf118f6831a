"""Cube maps ``(6, R, R)``: texel directions, exact solid angles, energy-conserving projection.

Face f has outward axis N_f and in-face axes U_f (columns, i) and V_f (rows, j); texel (f, j, i)
covers ``N + x U + y V`` for ``x in [-1 + 2i/R, -1 + 2(i+1)/R]``, ``y`` likewise with j.
Faces in order +x, -x, +y, -y, +z, -z.
"""
from __future__ import annotations

import functools

import numpy as np

from .envmap import lookup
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


def from_latlong(env, R: int = 32, rotate_y: float = 0.0, supersample: int = 8,
                 max_samples: int = 1 << 21) -> np.ndarray:
    """Project a lat-long map onto a cube map, conserving energy.

    Each cube texel is split into ``sub x sub`` sub-texels with exact solid angles; the continuous
    environment Mitsuba sees (bilinear interpolation of ``env``, rotated) is evaluated at each
    sub-texel centre and the texel holds the solid-angle-weighted mean. ``sub`` is chosen so that the
    sub-texel spacing is about ``1/supersample`` of a lat-long pixel, so a sun smaller than a pixel
    (whose bilinear footprint is two pixels wide) is integrated, not skipped between texel centres.
    A constant environment gives exactly that constant (the partition of the sphere is exact).

    Parameters
    ----------
    env : (H, W, 3) float32 lat-long radiance
    R : cube face resolution, a power of two
    rotate_y : degrees about +y (the emitter's to_world)
    supersample : sub-texel samples per lat-long pixel width

    Returns
    -------
    cube : (6, R, R, 3) float32 average radiance of each texel
    """
    R = check_resolution(R)
    env = np.asarray(env, dtype=np.float32)
    H, W = env.shape[:2]
    # texel angular width ~ (pi/2)/R ; lat-long pixel width 2 pi / W
    sub = max(1, int(np.ceil(supersample * (np.pi / 2 / R) / (2 * np.pi / W))))
    n = R * sub
    e = np.arange(n + 1) / n * 2 - 1
    A = _corner_term(e[None, :], e[:, None])
    w_sub = A[1:, 1:] - A[:-1, 1:] - A[1:, :-1] + A[:-1, :-1]  # (n, n) exact sub-texel solid angles
    c = (np.arange(n) + 0.5) / n * 2 - 1
    out = np.zeros((6, R, R, 3), dtype=np.float64)
    kernel = _numba_project()
    if kernel is not None:
        from .envmap import rotation_y

        rot = rotation_y(rotate_y) if rotate_y else np.eye(3)
        kernel(np.ascontiguousarray(env), FACE_FRAMES, c, w_sub, rot, sub, out)
        return (out / solid_angles(R)[..., None]).astype(np.float32)
    rows_per = max(1, max_samples // n)
    for f in range(6):
        N, U, V = FACE_FRAMES[f]
        for r0 in range(0, n, rows_per):
            r1 = min(n, r0 + rows_per)
            y = c[r0:r1, None, None]
            d = N + c[None, :, None] * U + y * V  # (rows, n, 3)
            rad = lookup(env, d, rotate_y).astype(np.float64) * w_sub[r0:r1, :, None]
            # sum sub-texels into texels: rows r0..r1 are whole texel rows when rows_per % sub == 0
            out[f] += _block_sum(rad, r0, sub, R)
    return (out / solid_angles(R)[..., None]).astype(np.float32)


#: set False (or PRT_NO_NUMBA=1) to use the numpy quadrature; both give the same cube to float32 rounding
USE_NUMBA = True
_KERNEL: dict = {}


def _numba_project():
    """The compiled projection kernel (prt/_cube_kernels.py), or None without numba."""
    import os

    if not USE_NUMBA or os.environ.get("PRT_NO_NUMBA"):
        return None
    if "k" not in _KERNEL:
        try:
            from ._cube_kernels import project

            _KERNEL["k"] = project
        except Exception:  # noqa: BLE001 - numba missing or broken: the numpy path is exact too
            _KERNEL["k"] = None
    return _KERNEL["k"]


def _block_sum(rad, r0, sub, R):
    """Sum a ``(rows, R*sub, 3)`` slab of sub-texel values into a ``(R, R, 3)`` texel array."""
    rows = rad.shape[0]
    j = (r0 + np.arange(rows)) // sub
    col = rad.reshape(rows, R, sub, 3).sum(axis=2)  # (rows, R, 3)
    acc = np.zeros((R, R, 3))
    np.add.at(acc, j, col)
    return acc


def cube_flux(cube) -> np.ndarray:
    """``(3,) float64`` integral over the sphere of a ``(6, R, R, 3)`` cube map."""
    cube = np.asarray(cube, dtype=np.float64)
    return np.einsum("fjic,fji->c", cube, solid_angles(cube.shape[1]))
