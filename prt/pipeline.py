"""The PRT pipeline end to end: environment -> lighting, meshes -> transfer, relight, render."""
from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from . import cubemap
from .raytrace import RayCaster
from .relight import lighting_coefficients, relight
from .render import render
from .transfer import DEFAULT_REL_THRESHOLD, Transfer, compute_transfer, ray_offset
from .wavelet import truncate


@dataclass
class PRTConfig:
    """Settings of the PRT side."""

    R: int = 32
    """cube-map face resolution (power of two); the cube has 6 R^2 directions"""
    k: int | str = 200
    """lighting wavelet terms kept (non-linear approximation), or "all" """
    weighting: str = "area"
    """lighting term selection: "area" (Ng 2003's best below 1,000 terms) or "magnitude" """
    rel_threshold: float = DEFAULT_REL_THRESHOLD
    """transfer sparsification: drop coefficients below this fraction of the vertex's largest"""
    spp_side: int = 2
    """renderer supersampling: spp_side^2 jittered samples per pixel, box filtered"""
    env_supersample: int = 8
    """lat-long to cube projection: sub-texel samples per lat-long pixel width (8: a sub-pixel sun keeps its flux to 0.1 %)"""
    seed: int = 0
    """renderer jitter seed"""


def check_config(cfg: PRTConfig, prefix: str = "--") -> PRTConfig:
    """Raise :class:`InputError` naming the option (``prefix`` + field) for any bad setting; return ``cfg``.

    Run before anything is computed or written, so bad input leaves no output behind.
    """
    from .errors import InputError

    cubemap.check_resolution(cfg.R, f"{prefix}R")
    k = cfg.k
    if isinstance(k, str):
        if k != "all":
            raise InputError(f"{prefix}k: expected a count >= 0 or 'all', got {k!r}")
    elif isinstance(k, bool) or not isinstance(k, (int, np.integer)) or k < 0:
        raise InputError(f"{prefix}k: expected a count >= 0 or 'all', got {k!r}")
    if cfg.weighting not in ("area", "magnitude"):
        raise InputError(f"{prefix}weighting: expected 'area' or 'magnitude', got {cfg.weighting!r}")
    if not (np.isfinite(cfg.rel_threshold) and 0 <= cfg.rel_threshold <= 1):
        raise InputError(f"{prefix}rel-threshold: must be a fraction in [0, 1], got {cfg.rel_threshold}")
    for name in ("spp_side", "env_supersample"):
        v = getattr(cfg, name)
        if int(v) < 1:
            raise InputError(f"{prefix}{name.replace('_', '-')}: must be >= 1, got {v}")
    return cfg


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


def lighting(environment, R: int, k="all", weighting="area", supersample=8) -> Lighting:
    """Cube map and (truncated) wavelet lighting of an Environment (memoised on content)."""
    key = (environment.key(), R, supersample)
    t0 = time.perf_counter()
    if key not in _LIGHTING_CACHE:
        cube = cubemap.from_latlong(environment.latlong, R, environment.rotate_y, supersample)
        _LIGHTING_CACHE[key] = (cube, lighting_coefficients(cube))
        if len(_LIGHTING_CACHE) > 16:
            _LIGHTING_CACHE.pop(next(iter(_LIGHTING_CACHE)))
    cube, coeffs = _LIGHTING_CACHE[key]
    return Lighting(cube, coeffs, truncate(coeffs, k, weighting), time.perf_counter() - t0)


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


def object_transfer(scene, index, cfg: PRTConfig, caster=None, progress=False, positions=None, normals=None) -> Transfer:
    """Transfer of one object's vertices (or of given positions/normals on it)."""
    obj = scene.objects[index]
    if caster is None and can_occlude(scene):
        caster = scene_caster(scene)
    return compute_transfer(obj.positions if positions is None else positions,
                            obj.normals if normals is None else normals,
                            cfg.R, caster, ray_offset(scene.scale()), cfg.rel_threshold,
                            progress=progress)


def scene_transfers(scene, cfg: PRTConfig, progress=False) -> list:
    """Transfer of every object, ``[Transfer, ...]`` in object order."""
    caster = scene_caster(scene) if can_occlude(scene) else None
    return [object_transfer(scene, i, cfg, caster, progress=f"transfer {o.name}" if progress else False)
            for i, o in enumerate(scene.objects)]


def vertex_colors(scene, transfers, L) -> list:
    """Relit per-vertex RGB of every object: ``[(n_i, 3) float32, ...]``."""
    return [relight(t, L, o.albedo) for o, t in zip(scene.objects, transfers)]


@dataclass
class PRTResult:
    render: object
    transfers: list
    colors: list
    lighting: Lighting
    timings: dict = field(default_factory=dict)

    @property
    def data_bytes(self) -> int:
        return sum(t.nbytes for t in self.transfers)

    @property
    def vertices(self) -> int:
        return sum(t.n for t in self.transfers)


def render_prt(scene, cfg: PRTConfig = PRTConfig(), transfers=None, progress=False) -> PRTResult:
    """Precompute (unless ``transfers`` are given), relight and render a scene."""
    t0 = time.perf_counter()
    if transfers is None:
        transfers = scene_transfers(scene, cfg, progress)
    t1 = time.perf_counter()
    light = lighting(scene.environment, cfg.R, cfg.k, cfg.weighting, cfg.env_supersample)
    t2 = time.perf_counter()
    colors = vertex_colors(scene, transfers, light.kept)
    t3 = time.perf_counter()
    res = render(scene, colors, cfg.spp_side, cfg.seed)
    t4 = time.perf_counter()
    return PRTResult(res, transfers, colors, light,
                     {"precompute_s": t1 - t0, "lighting_s": t2 - t1, "relight_ms": 1e3 * (t3 - t2),
                      "render_s": t4 - t3})
