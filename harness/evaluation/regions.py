"""Regions of the receiver for the local claim of Fig. 2, defined from the geometry alone.

The paper says uniform meshes draw unnatural shadows *near the object* and adaptive meshes smoother
ones there. The near-object region is fixed by the scene's geometry before any result is looked at
(:data:`NEAR_REGION_DEFINITION`, shown in the report): no threshold here was chosen from a measured error.

* A planar receiver (every vertex on one plane, :func:`receiver_frame`): for each object other than
  the receiver (an occluder), its *height* is its extent along the receiver's normal and its
  *footprint* the convex hull of its vertices projected onto the receiver's plane. A receiver point is
  near when its distance in the plane to some occluder's footprint is at most that occluder's height
  (inside a footprint the distance is 0).
* A receiver that is not planar has no one normal (a closed one's mean normal vanishes): an occluder's
  height is its extent along world up (+y, the scenes' ground normal, scenes/README.md) and a receiver
  point is near when its 3-D distance to the occluder's axis-aligned bounding box is at most that height.
  For a planar receiver in y = 0 below the occluder this is the same rule with the box's projection
  for the footprint.
* Far: every other receiver point. A receiver alone in its scene has no near region (every point is far).

All functions are pure: arrays in, arrays out.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: the definition as the report shows it
NEAR_REGION_DEFINITION = (
    "near the object: receiver points within one occluder height (the occluder's extent along the "
    "receiver's normal) of the occluder's footprint (the convex hull of its vertices projected onto the "
    "receiver's plane), for each object other than the receiver; far: the rest of the receiver. Fixed from "
    "the geometry before any result. A receiver that is not planar: height along world up (+y) and 3-D "
    "distance to the occluder's axis-aligned bounding box instead of the footprint.")

#: a receiver is planar when every vertex lies within this fraction of its bounding-box diagonal of
#: its best-fit plane (float32 positions of a plane spanning a few units sit within ~1e-7 of it)
PLANAR_REL_TOL = 1e-6

#: world up: the normal of the suite's ground planes (scenes/README.md: grids lie in y = 0)
WORLD_UP = np.array([0.0, 1.0, 0.0])


@dataclass(frozen=True)
class Occluder:
    """One occluder's near-region geometry: ``height`` and either a footprint polygon (planar receiver:
    ``hull (k, 2) float64`` counter-clockwise in the plane's ``(u, v)`` coordinates) or a bounding box
    (``lo, hi (3,) float64``)."""

    name: str
    height: float
    hull: np.ndarray | None = None
    lo: np.ndarray | None = None
    hi: np.ndarray | None = None


@dataclass(frozen=True)
class NearRegion:
    """The near-object region of a receiver (:func:`near_region`)."""

    planar: bool
    origin: np.ndarray
    """(3,) a point of the receiver's plane (planar) """
    normal: np.ndarray
    """(3,) unit: the receiver's plane normal (planar) or world up"""
    u: np.ndarray
    """(3,) unit, in the plane"""
    v: np.ndarray
    """(3,) unit, in the plane"""
    occluders: tuple
    definition: str = NEAR_REGION_DEFINITION


def receiver_frame(positions) -> tuple:
    """Best-fit plane of ``positions (n, 3)``: ``(planar: bool, origin (3,), normal (3,), u (3,), v (3,))``,
    ``normal`` the direction of least spread (sign: towards +y when not perpendicular to it, for
    reproducibility), ``u, v`` completing a right-handed frame; ``planar`` per :data:`PLANAR_REL_TOL`."""
    p = np.asarray(positions, np.float64)
    c = p.mean(axis=0)
    _, _, vt = np.linalg.svd(p - c, full_matrices=False)
    n = vt[-1] / np.linalg.norm(vt[-1])
    if n[1] < 0 or (n[1] == 0 and (n[2] < 0 or (n[2] == 0 and n[0] < 0))):
        n = -n
    diag = float(np.linalg.norm(p.max(axis=0) - p.min(axis=0)))
    planar = bool(np.abs((p - c) @ n).max(initial=0.0) <= PLANAR_REL_TOL * max(diag, 1e-300))
    a = np.array([1.0, 0.0, 0.0]) if abs(n[0]) < 0.9 else np.array([0.0, 0.0, 1.0])
    u = np.cross(a, n)
    u /= np.linalg.norm(u)
    v = np.cross(n, u)
    return planar, c, n, u, v


def _hull2d(q) -> np.ndarray:
    """Convex hull of ``q (m, 2)`` counter-clockwise (monotone chain; collinear points dropped):
    ``(k, 2)``, k >= 1 (a segment or a point for degenerate input)."""
    pts = np.unique(np.asarray(q, np.float64), axis=0)
    if len(pts) <= 2:
        return pts

    def cross(o, a, b):
        return (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])

    def half(ps):
        out = []
        for p in ps:
            while len(out) >= 2 and cross(out[-2], out[-1], p) <= 0:
                out.pop()
            out.append(p)
        return out

    lower, upper = half(pts), half(pts[::-1])
    return np.array(lower[:-1] + upper[:-1])


def near_region(scene, index: int) -> NearRegion:
    """The near-object region of object ``index`` of ``scene`` (its receiver), from the geometry alone
    (see the module's docstring)."""
    rec = scene.objects[int(index)]
    planar, origin, normal, u, v = receiver_frame(rec.positions)
    if not planar:
        normal = WORLD_UP.copy()
        origin = np.zeros(3)
        a = np.array([1.0, 0.0, 0.0])
        u = np.cross(a, normal)
        u /= np.linalg.norm(u)
        v = np.cross(normal, u)
    occ = []
    for i, o in enumerate(scene.objects):
        if i == int(index) or o.n_vertices == 0:
            continue
        p = np.asarray(o.positions, np.float64)
        h = p @ normal
        height = float(h.max() - h.min())
        if planar:
            rel = p - origin
            occ.append(Occluder(o.name, height, hull=_hull2d(np.stack([rel @ u, rel @ v], 1))))
        else:
            occ.append(Occluder(o.name, height, lo=p.min(axis=0), hi=p.max(axis=0)))
    return NearRegion(planar, origin, normal, u, v, tuple(occ))


def _polygon_distance(q, hull) -> np.ndarray:
    """Distance of points ``q (n, 2)`` to the convex polygon ``hull (k, 2)`` (counter-clockwise; 0
    inside): ``(n,) float64``. A hull of 1 or 2 points is a point or a segment."""
    q = np.asarray(q, np.float64)
    hull = np.asarray(hull, np.float64)
    if len(hull) == 1:
        return np.linalg.norm(q - hull[0], axis=1)
    a = hull
    b = np.roll(hull, -1, axis=0) if len(hull) > 2 else hull[::-1]
    best = np.full(len(q), np.inf)
    for a0, b0 in zip(a, b):
        d = b0 - a0
        t = np.clip(((q - a0) @ d) / max(float(d @ d), 1e-300), 0.0, 1.0)
        best = np.minimum(best, np.linalg.norm(q - (a0 + t[:, None] * d), axis=1))
    if len(hull) > 2:
        e = np.roll(hull, -1, axis=0) - hull
        w = q[:, None, :] - hull[None, :, :]
        inside = np.all(e[None, :, 0] * w[..., 1] - e[None, :, 1] * w[..., 0] >= 0, axis=1)
        best[inside] = 0.0
    return best


def distance_to_occluder(points, region: NearRegion, occluder: Occluder) -> np.ndarray:
    """``(n,) float64``: the distance the near rule measures from ``points (n, 3)`` to ``occluder``
    (in-plane distance to its footprint, or 3-D distance to its bounding box)."""
    p = np.asarray(points, np.float64)
    if region.planar:
        rel = p - region.origin
        return _polygon_distance(np.stack([rel @ region.u, rel @ region.v], 1), occluder.hull)
    gap = np.maximum(np.maximum(occluder.lo - p, p - occluder.hi), 0.0)
    return np.linalg.norm(gap, axis=1)


def near_mask(points, region: NearRegion) -> np.ndarray:
    """``(n,) bool``: which receiver ``points (n, 3)`` are near an occluder (within its height of it)."""
    p = np.asarray(points, np.float64).reshape(-1, 3)
    out = np.zeros(len(p), bool)
    for o in region.occluders:
        out |= distance_to_occluder(p, region, o) <= o.height
    return out
