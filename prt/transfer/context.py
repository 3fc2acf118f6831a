"""What a precompute needs besides the vertices: its settings (:class:`PrecomputeContext`, small,
immutable and picklable) and the occluders' ray caster (:func:`occluders`), which is live Embree state
and so travels beside the context, never in it."""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from prt.basis.cubemap import check_resolution
from prt.errors import InputError, check_choice
from prt.geometry.raytrace import RayCaster
from prt.lighting.coefficients import Weighting, check_k
from prt.transfer.compact import Storage
from prt.transfer.matrix import DEFAULT_REL_THRESHOLD, check_rel_threshold

#: Ray origins are offset along the normal by this fraction of the scene's bounding-box diagonal.
RAY_OFFSET_FRACTION = 1e-4


def ray_offset(scene_scale: float) -> float:
    """Offset of ray origins along the normal for a scene whose bounding-box diagonal is ``scene_scale``."""
    return RAY_OFFSET_FRACTION * float(scene_scale)


@dataclass(frozen=True)
class PrecomputeContext:
    """The settings a transfer precompute (and a refinement driving it) depends on besides the vertices
    and the occluders, validated once at construction (:class:`InputError` naming the field).

    The lighting settings (``k``, ``weighting``, ``env_supersample``) sit here too, beside ``R`` that
    the lighting shares with the transfer: :meth:`lighting` builds the lighting from them. Plain values
    only, so a context pickles (to ship tasks to other processes); the ray caster and any caches travel
    beside it.
    """

    R: int
    """cube-map face resolution (power of two >= 2)"""
    rel_threshold: float = DEFAULT_REL_THRESHOLD
    """transfer sparsification, a fraction in [0, 1] (:func:`prt.transfer.matrix.sparsify`)"""
    ray_offset: float = 1e-4
    """offset of ray origins along the normal, absolute in scene units (:func:`ray_offset`)"""
    k: int | str = 200
    """lighting wavelet terms kept, or "all" """
    weighting: Weighting = "area"
    """lighting term selection"""
    env_supersample: int = 8
    """lat-long to cube projection: sub-texel samples per lat-long pixel width"""
    storage: Storage = "float32"
    """stored transfer format (:mod:`prt.transfer.compact`; each chunk of the precompute is encoded as it
    is computed). The context's default is the float32 reference; :meth:`for_scene` takes the
    configuration's (:attr:`prt.config.PRTConfig.storage`, float16 by default)"""

    def __post_init__(self):
        object.__setattr__(self, "R", check_resolution(self.R, "R"))
        check_rel_threshold(self.rel_threshold)
        check_choice("storage", self.storage, Storage)
        if not (isinstance(self.ray_offset, (int, float, np.floating)) and math.isfinite(self.ray_offset)
                and self.ray_offset >= 0):
            raise InputError(f"ray_offset: must be a finite distance >= 0, got {self.ray_offset!r}")
        check_k(self.k)
        check_choice("weighting", self.weighting, Weighting)
        if isinstance(self.env_supersample, bool) or not isinstance(self.env_supersample, (int, np.integer)) \
                or self.env_supersample < 1:
            raise InputError(f"env_supersample: must be an integer >= 1, got {self.env_supersample!r}")

    @classmethod
    def for_scene(cls, scene, cfg) -> "PrecomputeContext":
        """The context of a precompute on ``scene`` with ``cfg`` (a :class:`prt.config.PRTConfig`): its
        settings, and the ray offset of the scene's size."""
        return cls(R=cfg.R, rel_threshold=cfg.rel_threshold, storage=cfg.storage, ray_offset=ray_offset(scene.scale()), k=cfg.k,
                   weighting=cfg.weighting, env_supersample=cfg.env_supersample)

    @property
    def M(self) -> int:
        """Directions (columns of the transfer): ``6 R^2``."""
        return 6 * self.R * self.R

    def lighting(self, environment, *, k=None):
        """The :class:`prt.lighting.coefficients.Lighting` of ``environment`` with this context's settings
        (memoised as :func:`prt.lighting.coefficients.lighting` is); ``k`` overrides the terms kept
        (e.g. ``"all"`` for the lighting criterion of the refinement)."""
        from prt.lighting.coefficients import lighting

        return lighting(environment, self.R, self.k if k is None else check_k(k), weighting=self.weighting,
                        supersample=self.env_supersample)

    def lightings(self, environments, *, k=None) -> list:
        """:meth:`lighting` of each of ``environments``, the rotations of one map projected in one pass
        (:func:`prt.lighting.coefficients.lightings`; same bits as one call each)."""
        from prt.lighting.coefficients import lightings

        return lightings(environments, self.R, self.k if k is None else check_k(k), weighting=self.weighting,
                         supersample=self.env_supersample)


def scene_caster(scene) -> RayCaster:
    """A ray caster over every mesh of ``scene``."""
    return RayCaster(scene.meshes())


def occluders(scene) -> RayCaster | None:
    """The ray caster over the scene's meshes, or None when nothing can occlude (:func:`can_occlude`:
    then V = 1 and no ray is cast)."""
    return scene_caster(scene) if can_occlude(scene) else None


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
