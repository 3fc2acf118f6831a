"""Mitsuba's ``perspective`` sensor, exactly (docs/conventions.md).

``to_world = look_at(origin, target, up)``: camera z = forward, x = normalize(up x forward) ("left"),
y = forward x x. A film sample ``s = (pixel + jitter) / size`` in [0, 1]^2 looks along
``((1 - 2 s_x) tan(fov_x/2), (1 - 2 s_y) tan(fov_x/2) / aspect, 1)`` in camera space, aspect = W/H.
Pixel (0, 0) is top left.
"""
from __future__ import annotations

import numpy as np

from prt.errors import InputError


def camera_frame(camera) -> np.ndarray:
    """``(3, 3) float64`` rows: camera x (left), y (up), z (forward) in world space."""
    o = np.asarray(camera.origin, np.float64)
    t = np.asarray(camera.target, np.float64)
    up = np.asarray(camera.up, np.float64)
    fwd = t - o
    if np.linalg.norm(fwd) == 0:
        raise InputError("camera: origin and target coincide")
    fwd /= np.linalg.norm(fwd)
    left = np.cross(up, fwd)
    if np.linalg.norm(left) < 1e-12:
        raise InputError("camera: up is parallel to the viewing direction")
    left /= np.linalg.norm(left)
    new_up = np.cross(fwd, left)
    return np.stack([left, new_up, fwd])


def film_to_directions(camera, sx, sy) -> np.ndarray:
    """Film coordinates ``sx, sy (...)`` in [0, 1] to unit world ray directions ``(..., 3) float64``."""
    F = camera_frame(camera)
    tx = np.tan(np.deg2rad(camera.fov) / 2)
    aspect = camera.width / camera.height
    dx = (1 - 2 * np.asarray(sx, np.float64)) * tx
    dy = (1 - 2 * np.asarray(sy, np.float64)) * tx / aspect
    d = dx[..., None] * F[0] + dy[..., None] * F[1] + F[2]
    return d / np.linalg.norm(d, axis=-1, keepdims=True)


def primary_rays(camera, spp_side: int = 1, seed: int = 0, jitter: bool = True):
    """Rays for ``spp_side^2`` stratified, jittered samples per pixel.

    Returns ``origins (H*W*S, 3) float64`` (all the camera origin), ``directions (H*W*S, 3) float64``,
    sample order pixel-major (row, column, sample).
    """
    W, H, s = int(camera.width), int(camera.height), int(spp_side)
    rng = np.random.default_rng(seed)
    a = (np.arange(s) + 0.5) / s
    oy, ox = np.meshgrid(a, a, indexing="ij")
    ox, oy = ox.ravel(), oy.ravel()  # (S,)
    px = np.arange(W)[None, :, None] + ox[None, None, :]
    py = np.arange(H)[:, None, None] + oy[None, None, :]
    px, py = np.broadcast_arrays(px, py)
    px, py = px.astype(np.float64), py.astype(np.float64)
    if jitter and s > 0:
        px = px + (rng.random(px.shape) - 0.5) / s
        py = py + (rng.random(py.shape) - 0.5) / s
    d = film_to_directions(camera, px / W, py / H).reshape(-1, 3)
    o = np.broadcast_to(np.asarray(camera.origin, np.float64), d.shape)
    return o, d
