"""Lighting in the wavelet domain: cube radiance -> Haar coefficients of radiance x solid angle,
the non-linear truncation to the k most important terms (Ng et al. 2003), and :func:`lighting`,
the memoised environment -> :class:`Lighting` step of the pipeline."""
from __future__ import annotations

import functools
import time
from dataclasses import dataclass
from typing import Literal

import numpy as np

from prt import backends
from prt.basis.cubemap import check_resolution, solid_angles
from prt.basis.wavelet import haar_forward
from prt.errors import InputError, check_choice
from prt.lighting.projection import from_latlong

#: lighting term selection (:func:`truncate`): the one list of the choices
Weighting = Literal["area", "magnitude"]


def check_k(k, name: str = "k"):
    """``k`` (unchanged) when it is a count of lighting terms ``>= 0`` or ``"all"``; else
    :class:`InputError` naming ``name`` (e.g. ``"--k"``). The one check of ``k``."""
    if isinstance(k, str):
        if k == "all":
            return k
    elif not isinstance(k, bool) and isinstance(k, (int, np.integer)) and k >= 0:
        return k
    raise InputError(f"{name}: expected a count >= 0 or 'all', got {k!r}")


@dataclass
class Lighting:
    cube: np.ndarray
    """(6, R, R, 3) float32 average radiance per texel"""
    coeffs: np.ndarray
    """(6 R^2, 3) float64 all wavelet coefficients of radiance x solid angle"""
    kept: np.ndarray
    """(6 R^2, 3) float64 truncated coefficients"""
    seconds: float = 0.0


_LIGHTING_CACHE: dict = {}

#: bytes the memo of projected lightings may hold (cube + coefficients: 221 KiB an entry at R = 32,
#: 3.5 MiB at R = 128): a lighting family of 19 rotations plus its held-out set must fit, or every
#: member would be projected again on each use (a count cap of 16 did exactly that)
LIGHTING_CACHE_BYTES = 256 << 20


def _key(environment, R: int, supersample: int) -> tuple:
    return (environment.key(), R, supersample, backends.enabled("numba"))  # the projections differ in float32 rounding


def _remember(key, cube) -> None:
    _LIGHTING_CACHE[key] = (cube, lighting_coefficients(cube))
    while len(_LIGHTING_CACHE) > 1 and sum(c.nbytes + x.nbytes for c, x in _LIGHTING_CACHE.values()) > \
            LIGHTING_CACHE_BYTES:
        _LIGHTING_CACHE.pop(next(iter(_LIGHTING_CACHE)))


def lighting(environment, R: int, k="all", *, weighting: Weighting = "area", supersample: int = 8) -> Lighting:
    """Cube map and (truncated) wavelet lighting of an Environment (memoised on content)."""
    key = _key(environment, R, supersample)
    t0 = time.perf_counter()
    if key not in _LIGHTING_CACHE:
        _remember(key, from_latlong(environment.latlong, R, environment.rotate_y, supersample))
    cube, coeffs = _LIGHTING_CACHE[key]
    return Lighting(cube, coeffs, truncate(coeffs, k, weighting), time.perf_counter() - t0)


def lightings(environments, R: int, k="all", *, weighting: Weighting = "area", supersample: int = 8) -> list:
    """:func:`lighting` of many environments, the rotations of one map projected together
    (:func:`prt.lighting.projection.from_latlong_rotations`: one pass of the costly direction -> lat-long
    mapping for all of them); the same bits as one :func:`lighting` call each."""
    from prt.lighting.projection import from_latlong_rotations

    envs = list(environments)
    todo: dict = {}
    for e in envs:
        key = _key(e, R, supersample)
        if key not in _LIGHTING_CACHE:
            todo.setdefault(id(e.latlong), []).append((key, e))
    for group in todo.values():
        uniq = dict(group)  # one projection per key
        keys, es = list(uniq), list(uniq.values())
        cubes = from_latlong_rotations(es[0].latlong, R, [e.rotate_y for e in es], supersample)
        for key, cube in zip(keys, cubes):
            _remember(key, cube)
    return [lighting(e, R, k, weighting=weighting, supersample=supersample) for e in envs]


@functools.lru_cache(maxsize=8)
def _support_area(R: int) -> np.ndarray:
    """Support of each basis function in texels, ``(6*R*R,) float64`` (R*R for scaling and coarsest details)."""
    levels = int(np.log2(R))
    a = np.empty((R, R))
    a[0, 0] = R * R
    for lev in range(levels):  # detail block at level lev occupies [2^lev, 2^(lev+1)) rows/cols
        n = 2 ** lev
        area = (R // n) ** 2
        a[:n, n:2 * n] = area
        a[n:2 * n, :n] = area
        a[n:2 * n, n:2 * n] = area
    out = np.tile(a.ravel(), 6)
    out.setflags(write=False)
    return out


def support_area(R: int) -> np.ndarray:
    """Texels under each Haar basis function, ``(6*R*R,) float64`` in the coefficient layout."""
    return _support_area(check_resolution(R))


def truncate(coeffs, k="all", weighting: Weighting = "area") -> np.ndarray:
    """Non-linear approximation of lighting: keep the k most important coefficients, zero the rest.

    Parameters
    ----------
    coeffs : (M, C) float lighting coefficients (C colour channels), M = 6 R^2
    k : int or "all"
    weighting : "magnitude" ranks by ``sum_c |coeff|``; "area" (Ng 2003's best below 1,000 terms)
        ranks by ``sum_c |coeff| * support area``.

    Returns
    -------
    (M, C) array of the same dtype with all but k rows zeroed (ties broken by index, stable).
    """
    coeffs = np.asarray(coeffs)
    M = coeffs.shape[0]
    check_k(k)
    check_choice("weighting", weighting, Weighting)
    if k == "all" or k >= M:
        return coeffs.copy()
    k = int(k)
    score = np.abs(coeffs).reshape(M, -1).sum(axis=1).astype(np.float64)
    if weighting == "area":
        R = int(round(np.sqrt(M / 6)))
        score = score * support_area(R)
    keep = np.argsort(-score, kind="stable")[:k]
    out = np.zeros_like(coeffs)
    out[keep] = coeffs[keep]
    return out


def lighting_coefficients(cube) -> np.ndarray:
    """Cube radiance ``(6, R, R, 3)`` to wavelet coefficients of radiance times solid angle, ``(6R^2, 3) float64``."""
    cube = np.asarray(cube, dtype=np.float64)
    R = cube.shape[1]
    weighted = cube * solid_angles(R)[..., None]
    return np.stack([haar_forward(weighted[..., c]) for c in range(cube.shape[-1])], axis=-1)
