"""Relighting: per-vertex radiance ``B = albedo * (T . L)`` in the wavelet domain.

Lighting coefficients carry the texel solid angle: ``L~ = haar(L(w) * dw)``, so with the orthonormal
basis ``sum_m T_m L~_m = sum_texels T(w) L(w) dw``, the quadrature of ``int V max(0, n.w)/pi L dw``.
"""
from __future__ import annotations

import numpy as np

from .cubemap import solid_angles
from .wavelet import haar_forward, truncate


def lighting_coefficients(cube) -> np.ndarray:
    """Cube radiance ``(6, R, R, 3)`` to wavelet coefficients of radiance times solid angle, ``(6R^2, 3) float64``."""
    cube = np.asarray(cube, dtype=np.float64)
    R = cube.shape[1]
    weighted = cube * solid_angles(R)[..., None]
    return np.stack([haar_forward(weighted[..., c]) for c in range(cube.shape[-1])], axis=-1)


def relight(transfer, L, albedo=None) -> np.ndarray:
    """Per-vertex RGB ``(n, 3) float32``.

    transfer : Transfer or csr (n, M) ; L : (M, 3) lighting coefficients (already truncated);
    albedo : (3,) or (n, 3) or None (1).
    """
    m = getattr(transfer, "matrix", transfer)
    L = np.asarray(L)
    nz = np.flatnonzero(np.any(L != 0, axis=1))
    if len(nz) < L.shape[0] // 4:
        # only the kept lighting columns are touched (Ng 2003)
        B = np.asarray(m[:, nz] @ L[nz].astype(np.float32), dtype=np.float64)
    else:
        B = np.asarray(m @ L.astype(np.float32), dtype=np.float64)
    if albedo is not None:
        B = B * np.asarray(albedo, dtype=np.float64)
    return B.astype(np.float32)


def relight_dense(T_pixels, cube, albedo=None) -> np.ndarray:
    """Reference pixel-domain sum: ``T_pixels (n, 6, R, R)``, ``cube (6, R, R, 3)`` -> ``(n, 3) float64``."""
    T = np.asarray(T_pixels, dtype=np.float64)
    cube = np.asarray(cube, dtype=np.float64)
    w = solid_angles(cube.shape[1])
    B = np.einsum("nfji,fjic,fji->nc", T, cube, w)
    if albedo is not None:
        B = B * np.asarray(albedo, dtype=np.float64)
    return B


__all__ = ["lighting_coefficients", "relight", "relight_dense", "truncate"]
