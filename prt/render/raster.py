"""Rasterise per-vertex colours through a Mitsuba-identical camera with embreex primary rays.

The colour at a hit is the barycentric (Gouraud) interpolation of the triangle's vertex colours, as
in the paper; rays that miss show the environment (bilinear lat-long lookup), as Mitsuba's
``direct`` integrator does. Pixels are box-filtered over ``spp_side^2`` jittered samples.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from prt.geometry.raytrace import RayCaster
from prt.lighting.envmap import lookup
from prt.render.camera import primary_rays


@dataclass
class RenderResult:
    image: np.ndarray
    """(H, W, 3) float32 linear radiance"""
    coverage: np.ndarray
    """(H, W) float32 fraction of samples that hit geometry"""
    object_id: np.ndarray
    """(H, W) int32 object hit by the pixel-centre ray, -1 for none"""


def render(scene, vertex_colors, *, spp_side: int = 2, seed: int = 0, caster: RayCaster | None = None) -> RenderResult:
    """Render ``scene`` with per-object vertex colours.

    vertex_colors : list of (n_i, 3) float arrays, one per scene object (its vertices' radiance).
    """
    cam = scene.camera
    H, W, S = int(cam.height), int(cam.width), int(spp_side) ** 2
    if caster is None:
        caster = RayCaster(scene.meshes())
    o, d = primary_rays(cam, spp_side, seed)
    hit = caster.intersect(o, d)
    color = _shade(scene, vertex_colors, hit, d)
    img = color.reshape(H, W, S, 3).mean(axis=2, dtype=np.float64).astype(np.float32)
    cov = (hit["geom"] >= 0).reshape(H, W, S).mean(axis=2).astype(np.float32)
    # object id at the pixel centre
    oc, dc = primary_rays(cam, 1, seed, jitter=False)
    centre = caster.intersect(oc, dc)
    return RenderResult(img, cov, centre["geom"].reshape(H, W).astype(np.int32))


def _shade(scene, vertex_colors, hit, dirs) -> np.ndarray:
    n = len(dirs)
    out = np.empty((n, 3), dtype=np.float32)
    miss = hit["geom"] < 0
    if miss.any():
        out[miss] = lookup(scene.environment.latlong, dirs[miss], scene.environment.rotate_y)
    u, v = hit["u"].astype(np.float64), hit["v"].astype(np.float64)
    for g, obj in enumerate(scene.objects):
        sel = hit["geom"] == g
        if not sel.any():
            continue
        out[sel] = interpolate(vertex_colors[g], obj.faces[hit["prim"][sel]], u[sel], v[sel])
    return out


def interpolate(values, tri, u, v) -> np.ndarray:
    """Barycentric interpolation of per-vertex ``values (n, C)`` over triangles ``tri (k, 3)`` at
    Embree's ``u, v (k,)`` (weights of vertices 1 and 2): ``(k, C) float64``."""
    c = np.asarray(values, dtype=np.float64)
    uu, vv = np.asarray(u, np.float64)[:, None], np.asarray(v, np.float64)[:, None]
    return c[tri[:, 0]] * (1 - uu - vv) + c[tri[:, 1]] * uu + c[tri[:, 2]] * vv
