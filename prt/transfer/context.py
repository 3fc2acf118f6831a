"""What a precompute needs besides the vertices: the occluders' ray caster and the ray offset."""
from __future__ import annotations

import numpy as np

from prt.geometry.raytrace import RayCaster


def scene_caster(scene) -> RayCaster:
    return RayCaster(scene.meshes())


def can_occlude(scene) -> bool:
    """False when nothing can shadow anything: a single object that is planar (or empty).

    Then V = 1 for every vertex and no visibility ray is needed.
    """
    if len(scene.objects) > 1:
        return True
    o = scene.objects[0]
    p = o.positions
    n = np.cross(p[o.faces[:, 1]] - p[o.faces[:, 0]], p[o.faces[:, 2]] - p[o.faces[:, 0]])
    nn = np.linalg.norm(n, axis=1)
    good = nn > 1e-12 * max(1.0, float(nn.max(initial=0)))
    if not good.any():
        return False
    n = n[good] / nn[good, None]
    # planar: every face normal parallel to the first, and every vertex on the plane
    n0 = n[0]
    if np.all(n @ n0 > 1 - 1e-9):
        d = (p - p[o.faces[good][0, 0]]) @ n0
        return not np.all(np.abs(d) <= 1e-9 * scene.scale())
    return True
