"""The PRT pipeline end to end: environment -> lighting, meshes -> transfer, relight, render.

The top of the library: it assembles the subpackages and nothing in :mod:`prt` imports it."""
from __future__ import annotations

import time
from dataclasses import dataclass, field

from prt.config import PRTConfig
from prt.lighting.coefficients import Lighting
from prt.relight.product import relight
from prt.render.raster import render
from prt.transfer.context import PrecomputeContext, occluders
from prt.transfer.matrix import Transfer
from prt.transfer.precompute import compute_transfer


def object_transfer(scene, index, cfg: PRTConfig, *, caster=None, progress=False, positions=None,
                    normals=None) -> Transfer:
    """Transfer of one object's vertices (or of given positions/normals on it); ``caster`` as
    :func:`prt.transfer.context.occluders` gives it (built when None)."""
    obj = scene.objects[index]
    if caster is None:
        caster = occluders(scene)
    return compute_transfer(obj.positions if positions is None else positions,
                            obj.normals if normals is None else normals,
                            PrecomputeContext.for_scene(scene, cfg), caster=caster, progress=progress)


def scene_transfers(scene, cfg: PRTConfig, progress=False) -> list:
    """Transfer of every object, ``[Transfer, ...]`` in object order."""
    caster = occluders(scene)
    return [object_transfer(scene, i, cfg, caster=caster, progress=f"transfer {o.name}" if progress else False)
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


def render_prt(scene, cfg: PRTConfig = PRTConfig(), transfers=None, *, progress=False) -> PRTResult:
    """Precompute (unless ``transfers`` are given), relight and render a scene."""
    t0 = time.perf_counter()
    if transfers is None:
        transfers = scene_transfers(scene, cfg, progress)
    t1 = time.perf_counter()
    light = PrecomputeContext.for_scene(scene, cfg).lighting(scene.environment)
    t2 = time.perf_counter()
    colors = vertex_colors(scene, transfers, light.kept)
    t3 = time.perf_counter()
    res = render(scene, colors, spp_side=cfg.spp_side, seed=cfg.seed)
    t4 = time.perf_counter()
    return PRTResult(res, transfers, colors, light,
                     {"precompute_s": t1 - t0, "lighting_s": t2 - t1, "relight_ms": 1e3 * (t3 - t2),
                      "render_s": t4 - t3})
