"""Orthonormal 2-D Haar wavelets per cube face: the basis both lighting and transfer are expressed in.

:func:`haar_forward` / :func:`haar_inverse` use PyWavelets (the standard layout, ``pywt.coeffs_to_array``
per face, faces concatenated: ``(..., 6 R^2)``); :func:`haar_cube_f32` is the same transform in float32
numpy for the precompute's batches (same layout, tested against PyWavelets)."""
from __future__ import annotations

import functools

import numpy as np
import pywt

from prt.basis.cubemap import check_resolution


def haar_cube_f32(x) -> np.ndarray:
    """Fast float32 orthonormal Haar of cube signals, same layout as :func:`prt.basis.wavelet.haar_forward`.

    x : (B, 6, R, R) float32 -> (B, 6 R^2) float32. Pure numpy pyramid (sum/difference of pairs,
    along columns then rows, per level); about 4x faster than PyWavelets plus ``coeffs_to_array`` on
    small batches, and it releases the GIL in every ufunc so worker threads overlap.
    """
    a = np.asarray(x, dtype=np.float32)
    B, R = a.shape[0], a.shape[-1]
    out = np.empty((B, 6, R, R), np.float32)
    n = R
    while n > 1:
        h = n // 2
        a5 = a.reshape(B, 6, n, h, 2)
        s = (a5[..., 0] + a5[..., 1]).reshape(B, 6, h, 2, h)  # pairs along x summed
        d = (a5[..., 0] - a5[..., 1]).reshape(B, 6, h, 2, h)  # pairs along x differenced
        s0, s1, d0, d1 = s[:, :, :, 0], s[:, :, :, 1], d[:, :, :, 0], d[:, :, :, 1]
        np.multiply(s0 - s1, 0.5, out=out[:, :, h:n, 0:h])
        np.multiply(d0 + d1, 0.5, out=out[:, :, 0:h, h:n])
        np.multiply(d0 - d1, 0.5, out=out[:, :, h:n, h:n])
        a = (s0 + s1) * np.float32(0.5)
        n = h
    out[:, :, 0, 0] = a[:, :, 0, 0]
    return out.reshape(B, 6 * R * R)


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
