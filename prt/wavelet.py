"""Orthonormal 2-D Haar wavelets on cube maps (non-standard / pyramid decomposition, per face).

A cube signal ``(..., 6, R, R)`` maps to a coefficient vector ``(..., 6*R*R)`` laid out face by face,
each face in PyWavelets' ``coeffs_to_array`` arrangement (scaling coefficient at [0, 0], coarse
details next to it). The basis is orthonormal, so dot products (and L2 norms) are preserved:
``sum_texels a * b == dot(haar_forward(a), haar_forward(b))`` (Parseval).
"""
from __future__ import annotations

import functools

import numpy as np
import pywt

from .cubemap import check_resolution
from .errors import InputError


def haar_forward(x) -> np.ndarray:
    """Forward transform of ``(..., 6, R, R)`` cube signals: ``(..., 6*R*R)`` in x's float dtype."""
    x = np.asarray(x)
    dtype = x.dtype if x.dtype in (np.float32, np.float64) else np.float64
    R = check_resolution(x.shape[-1])
    if x.shape[-2:] != (R, R) or x.shape[-3] != 6:
        raise ValueError(f"haar_forward expects (..., 6, R, R), got {x.shape}")
    coeffs = pywt.wavedec2(x.astype(dtype, copy=False), "haar", axes=(-2, -1), level=int(np.log2(R)))
    arr, _ = pywt.coeffs_to_array(coeffs, axes=(-2, -1))
    return arr.astype(dtype, copy=False).reshape(*x.shape[:-3], 6 * R * R)


@functools.lru_cache(maxsize=8)
def _slices(R: int):
    coeffs = pywt.wavedec2(np.zeros((6, R, R)), "haar", axes=(-2, -1), level=int(np.log2(R)))
    _, slices = pywt.coeffs_to_array(coeffs, axes=(-2, -1))
    return slices


def haar_inverse(c, R: int) -> np.ndarray:
    """Inverse of :func:`haar_forward`: ``(..., 6*R*R)`` to ``(..., 6, R, R)``."""
    c = np.asarray(c)
    R = check_resolution(R)
    arr = c.reshape(*c.shape[:-1], 6, R, R)
    lead = arr.shape[:-3]
    flat = arr.reshape(-1, 6, R, R)
    sl = _slices(R)
    # the cached slices were built for a leading (6,) axis: prepend the batch axis
    fixed = [(slice(None),) + tuple(sl[0])]
    for lev in sl[1:]:
        fixed.append({k: (slice(None),) + tuple(v) for k, v in lev.items()})
    coeffs = pywt.array_to_coeffs(flat, fixed, output_format="wavedec2")
    out = pywt.waverec2(coeffs, "haar", axes=(-2, -1))
    return out.reshape(*lead, 6, R, R).astype(c.dtype if c.dtype in (np.float32, np.float64) else np.float64, copy=False)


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


def truncate(coeffs, k="all", weighting: str = "area") -> np.ndarray:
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
    if isinstance(k, str):
        if k != "all":
            raise InputError(f"k: expected an integer or 'all', got {k!r}")
        return coeffs.copy()
    k = int(k)
    if k < 0:
        raise InputError(f"k: must be >= 0, got {k}")
    if k >= M:
        return coeffs.copy()
    score = np.abs(coeffs).reshape(M, -1).sum(axis=1).astype(np.float64)
    if weighting == "area":
        R = int(round(np.sqrt(M / 6)))
        score = score * support_area(R)
    elif weighting != "magnitude":
        raise InputError(f"weighting: expected 'magnitude' or 'area', got {weighting!r}")
    keep = np.argsort(-score, kind="stable")[:k]
    out = np.zeros_like(coeffs)
    out[keep] = coeffs[keep]
    return out
