"""Environment -> cube map: the energy-conserving projection of a lat-long map onto ``(6, R, R)``
texels (a sun smaller than a texel keeps its flux)."""
from __future__ import annotations

import functools
import importlib

import numpy as np

from prt import backends
from prt.basis.cubemap import FACE_FRAMES, _corner_term, check_resolution, solid_angles
from prt.lighting.envmap import lookup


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
    kernel = _numba_project()
    if kernel is not None:
        return from_latlong_rotations(env, R, [rotate_y], supersample)[0]
    R = check_resolution(R)
    env = np.asarray(env, dtype=np.float32)
    sub, c, w_sub = _quadrature(R, env.shape[1], supersample)
    n = len(c)
    out = np.zeros((6, R, R, 3), dtype=np.float64)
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


def _quadrature(R: int, W: int, supersample: int):
    """The sub-texel quadrature of :func:`from_latlong`: ``(sub, c (n,) centres in [-1, 1], w_sub (n, n)
    exact solid angles)`` with ``n = R sub``."""
    # texel angular width ~ (pi/2)/R ; lat-long pixel width 2 pi / W
    sub = max(1, int(np.ceil(supersample * (np.pi / 2 / R) / (2 * np.pi / W))))
    n = R * sub
    e = np.arange(n + 1) / n * 2 - 1
    A = _corner_term(e[None, :], e[:, None])
    w_sub = A[1:, 1:] - A[:-1, 1:] - A[1:, :-1] + A[:-1, :-1]
    c = (np.arange(n) + 0.5) / n * 2 - 1
    return sub, c, w_sub


def from_latlong_rotations(env, R: int, rotations, supersample: int = 8) -> np.ndarray:
    """:func:`from_latlong` of one map under several rotations about +y: ``(K, 6, R, R, 3) float32``.

    A rotation about +y moves only the azimuth, so each sub-texel's direction is mapped to lat-long
    ``(u, v)`` once (the trigonometry, most of the cost) and looked up at ``u - degrees / 360`` for each
    rotation. With numba (:mod:`prt.backends`) one kernel pass does all of them, and this is also what
    :func:`from_latlong` runs for one rotation (so a rotation projected alone or with others has the same
    bits); without it, :func:`from_latlong`'s numpy quadrature per rotation.

    env : (H, W, 3) float32 lat-long radiance; rotations : (K,) degrees."""
    rot = np.asarray(list(rotations), np.float64).reshape(-1)
    kernel = _numba_project()
    if kernel is None:
        return np.stack([from_latlong(env, R, float(a), supersample) for a in rot]) if len(rot) else \
            np.zeros((0, 6, R, R, 3), np.float32)
    R = check_resolution(R)
    env = np.ascontiguousarray(env, dtype=np.float32)
    sub, c, w_sub = _quadrature(R, env.shape[1], supersample)
    out = np.zeros((len(rot), 6, R, R, 3), dtype=np.float64)
    kernel(env, FACE_FRAMES, c, w_sub, rot / 360.0, sub, out)
    return (out / solid_angles(R)[None, ..., None]).astype(np.float32)


def _numba_project():
    """The compiled projection kernel (:func:`prt.backends.cube_kernels.project`) when the ``numba``
    backend is enabled (:mod:`prt.backends`) and it loads (:func:`_load_project`), else None (the
    numpy quadrature gives the same cube to float32 rounding)."""
    return _load_project() if backends.enabled("numba") else None


@functools.cache
def _load_project():
    """Import :mod:`prt.backends.cube_kernels` once per process; ``None`` when that fails."""
    try:
        return importlib.import_module("prt.backends.cube_kernels").project  # imports numba
    except Exception:  # noqa: BLE001 - numba missing or broken: the numpy path is exact too
        return None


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
