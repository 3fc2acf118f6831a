"""Lat-long environment maps in Mitsuba's ``envmap`` convention.

Mapping (Mitsuba 3.9 src/emitters/envmap.cpp, checked on these machines, see docs/conventions.md):
for a local direction d (world direction rotated by the inverse of the emitter's to_world),
``u = atan2(d.x, -d.z) / 2pi`` wrapped to [0, 1) and ``v = acos(d.y) / pi``; +y is up.
Texel placement: horizontally ``x = u*W - 0.5`` (column centres at (i + 0.5)/W, wrapping),
vertically ``y = v*(H - 1)`` (row j at theta = pi*j/(H - 1)). Lookups are bilinear.
"""
from __future__ import annotations

import os

import numpy as np

from prt.errors import InputError


def read_envmap(path) -> np.ndarray:
    """Read an OpenEXR or Radiance .hdr lat-long map.

    Returns ``(H, W, 3) float32`` linear RGB. Raises :class:`InputError` (one line naming the file)
    for a missing/unreadable file, a wrong shape, or NaN/Inf/negative pixels.
    """
    path = os.fspath(path)
    if not os.path.isfile(path):
        raise InputError(f"{path}: environment file not found")
    ext = os.path.splitext(path)[1].lower()
    try:
        if ext == ".exr":
            img = _read_exr(path)
        elif ext == ".hdr":
            img = _read_hdr(path)
        else:
            raise InputError(f"{path}: unsupported environment format {ext!r} (use .exr or .hdr)")
    except InputError:
        raise
    except Exception as exc:  # corrupt files raise many kinds of errors in the readers
        raise InputError(f"{path}: cannot read environment map ({type(exc).__name__}: {exc})".splitlines()[0]) from None
    return validate_envmap(img, path)


def validate_envmap(img, where="environment") -> np.ndarray:
    """Check an environment array: ``(H, W, 3)``, H >= 2, W >= 2, finite, non-negative.

    Returns it as contiguous ``float32``.
    """
    img = np.asarray(img)
    if img.ndim != 3 or img.shape[2] != 3 or img.shape[0] < 2 or img.shape[1] < 2:
        raise InputError(f"{where}: environment must be an (H, W, 3) image with H, W >= 2, got shape {img.shape}")
    img = np.ascontiguousarray(img, dtype=np.float32)
    bad_nan = ~np.isfinite(img)
    if bad_nan.any():
        j, i, _ = np.argwhere(bad_nan)[0]
        raise InputError(f"{where}: {int(bad_nan.sum())} NaN/Inf pixel values (first at row {j}, column {i})")
    if (img < 0).any():
        j, i, _ = np.argwhere(img < 0)[0]
        raise InputError(f"{where}: {int((img < 0).sum())} negative pixel values (first at row {j}, column {i})")
    return img


def _read_exr(path) -> np.ndarray:
    import OpenEXR

    with OpenEXR.File(path) as f:
        channels = f.channels()
        if "RGB" in channels:
            img = np.asarray(channels["RGB"].pixels)
        elif "RGBA" in channels:
            img = np.asarray(channels["RGBA"].pixels)[..., :3]
        elif all(c in channels for c in "RGB"):
            img = np.stack([np.asarray(channels[c].pixels) for c in "RGB"], axis=-1)
        elif "Y" in channels:
            y = np.asarray(channels["Y"].pixels)
            img = np.stack([y, y, y], axis=-1)
        else:
            raise InputError(f"{path}: EXR has no R, G, B (or Y) channels: {sorted(channels)}")
    return img.astype(np.float32)


def _read_hdr(path) -> np.ndarray:
    import cv2

    img = cv2.imread(path, cv2.IMREAD_ANYDEPTH | cv2.IMREAD_COLOR)
    if img is None:
        raise InputError(f"{path}: not a readable Radiance .hdr file")
    return img[..., ::-1].astype(np.float32)  # BGR -> RGB


def write_exr(path, img) -> None:
    """Write ``(H, W, 3)`` float32 RGB as OpenEXR (float32 pixels, never float16), atomically."""
    import OpenEXR

    from prt.io import atomic_path

    img = np.ascontiguousarray(img, dtype=np.float32)
    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
    with atomic_path(path, suffix=".exr") as tmp:
        with OpenEXR.File(header, {"RGB": img}) as f:
            f.write(tmp)


def rotation_y(degrees: float) -> np.ndarray:
    """``(3, 3) float64`` rotation about +y, as Mitsuba's ``Transform4f().rotate([0, 1, 0], degrees)``."""
    a = np.deg2rad(degrees)
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def directions_to_uv(dirs, rotate_y: float = 0.0):
    """World directions ``(..., 3)`` to lat-long ``(u, v)`` each ``(...)`` float64.

    The environment is rotated by ``rotate_y`` degrees about +y (its to_world), so the local
    direction is ``R^T d``.
    """
    d = np.asarray(dirs, dtype=np.float64)
    if rotate_y:
        d = d @ rotation_y(rotate_y)  # row vectors: (R^T d)^T = d^T R
    n = np.linalg.norm(d, axis=-1)
    n = np.where(n > 0, n, 1.0)
    x, y, z = d[..., 0] / n, d[..., 1] / n, d[..., 2] / n
    u = np.arctan2(x, -z) / (2 * np.pi)
    u = u - np.floor(u)
    v = np.arccos(np.clip(y, -1.0, 1.0)) / np.pi
    return u, v


def uv_to_directions(u, v, rotate_y: float = 0.0) -> np.ndarray:
    """Lat-long ``(u, v)`` to unit world directions ``(..., 3)`` float64 (inverse of directions_to_uv)."""
    phi, theta = np.broadcast_arrays(2 * np.pi * np.asarray(u, dtype=np.float64),
                                     np.pi * np.asarray(v, dtype=np.float64))
    st = np.sin(theta)
    d = np.stack([np.sin(phi) * st, np.cos(theta), -np.cos(phi) * st], axis=-1)
    if rotate_y:
        d = d @ rotation_y(rotate_y).T
    return d


def lookup_uv(env, u, v) -> np.ndarray:
    """Bilinear lookup of ``env (H, W, 3)`` at ``u, v (...)`` exactly as Mitsuba: returns ``(..., 3) float32``."""
    env = np.asarray(env)
    H, W = env.shape[:2]
    x = np.asarray(u, dtype=np.float64) * W - 0.5
    y = np.clip(np.asarray(v, dtype=np.float64), 0.0, 1.0) * (H - 1)
    x0 = np.floor(x)
    y0 = np.minimum(np.floor(y), H - 2)
    fx = (x - x0)[..., None]
    fy = (y - y0)[..., None]
    i0 = x0.astype(np.int64) % W
    i1 = (i0 + 1) % W
    j0 = y0.astype(np.int64)
    j1 = j0 + 1
    out = (env[j0, i0] * (1 - fx) + env[j0, i1] * fx) * (1 - fy) + (env[j1, i0] * (1 - fx) + env[j1, i1] * fx) * fy
    return out.astype(np.float32)


def lookup(env, dirs, rotate_y: float = 0.0) -> np.ndarray:
    """Radiance seen along world directions ``dirs (..., 3)``: ``(..., 3) float32``."""
    u, v = directions_to_uv(dirs, rotate_y)
    return lookup_uv(env, u, v)


def pixel_solid_angles(H: int, W: int) -> np.ndarray:
    """``(H,) float64`` solid angle of one pixel in each row, with rows at theta = pi*j/(H-1)
    (first and last rows cover half a row's band). Summed over all pixels: 4 pi."""
    edges = np.clip((np.arange(H + 1) - 0.5) / (H - 1), 0.0, 1.0) * np.pi
    return (np.cos(edges[:-1]) - np.cos(edges[1:])) * (2 * np.pi / W)


def latlong_flux(env) -> np.ndarray:
    """``(3,) float64``: integral of radiance over the sphere, sum of pixel * pixel solid angle."""
    env = np.asarray(env, dtype=np.float64)
    w = pixel_solid_angles(*env.shape[:2])
    return np.einsum("hwc,h->c", env, w)


def procedural_sky(width: int = 512, sun_elevation: float = 35.0, sun_azimuth: float = 40.0,
                   sun_radius_deg: float = 0.27, sun_irradiance: float = 12.0,
                   sky_radiance=(0.35, 0.5, 0.85), ground_radiance=(0.08, 0.07, 0.06),
                   supersample: int = 16) -> np.ndarray:
    """A sky with a small bright sun, no file needed: ``(width/2, width, 3) float32`` lat-long.

    The sky brightens towards the zenith (``sky * (0.4 + 0.6 cos theta)``), the ground below the
    horizon is a dim constant, and a sun disc of angular radius ``sun_radius_deg`` (smaller than a
    pixel at the default width) at ``sun_elevation`` degrees above the horizon and ``sun_azimuth``
    degrees (u = azimuth/360, 0 is -z, 90 is +x) delivers ``sun_irradiance`` at normal incidence.
    Pixels near the sun are area-integrated (``supersample`` squared samples over each pixel's
    footprint), so the sun's energy is kept even though it is smaller than a pixel.
    """
    H, W = width // 2, width
    j = np.arange(H)[:, None]
    theta = np.pi * j / (H - 1)
    cos_t = np.cos(theta)
    sky = np.asarray(sky_radiance, np.float64) * (0.4 + 0.6 * np.clip(cos_t, 0, 1))[..., None]
    img = np.where((cos_t >= 0)[..., None], sky, np.asarray(ground_radiance, np.float64))
    img = np.broadcast_to(img, (H, W, 3)).copy()

    sun_dir = uv_to_directions(sun_azimuth / 360.0, (90.0 - sun_elevation) / 180.0)
    r = np.deg2rad(sun_radius_deg)
    omega = 2 * np.pi * (1 - np.cos(r))
    L_sun = sun_irradiance / omega
    # pixels whose footprint can touch the disc
    jc = (90.0 - sun_elevation) / 180.0 * (H - 1)
    pad = 2 + r / np.pi * (H - 1) * 2
    rows = np.arange(max(0, int(jc - pad)), min(H, int(jc + pad) + 2))
    s = supersample
    off = (np.arange(s) + 0.5) / s - 0.5
    for jj in rows:  # a handful of rows: vectorised over the row's pixels and subsamples
        vv = np.clip((jj + off) / (H - 1), 0, 1)
        uu = (np.arange(W)[:, None] + 0.5 + off[None, :]) / W
        d = uv_to_directions(uu[:, :, None], vv[None, None, :])  # (W, s, s, 3)
        inside = (d @ sun_dir) >= np.cos(r)
        # weight subsamples by sin(theta) so the fraction is of solid angle, not of uv area
        wts = np.sin(np.pi * vv)[None, None, :] * np.ones_like(inside, dtype=np.float64)
        tot = wts.sum(axis=(1, 2))
        frac = np.where(tot > 0, (inside * wts).sum(axis=(1, 2)) / np.where(tot > 0, tot, 1), 0.0)
        img[jj] += (L_sun * frac)[:, None]
    # Renormalise so the sun's flux is exactly sun_irradiance (area estimate of a sub-pixel disc).
    base = np.where((cos_t >= 0)[..., None], sky, np.asarray(ground_radiance, np.float64))
    sun_part = img - base
    got = (sun_part[..., 0] * pixel_solid_angles(H, W)[:, None]).sum()
    if got > 0:
        img = base + sun_part * (sun_irradiance / got)
    return img.astype(np.float32)
