"""Building the viewer's data: the uniform and adaptive meshes of a scene's receiver, their transfer
restricted to the columns the page can need, the lighting of a ring of environment rotations, and the
mesh error of every mesh against per-pixel PRT at a subset of that ring. The files and their layout
are documented in ``docs/viewer-format.md``; :func:`read_export` reads them back.

Everything here is computed with the PRT library (:func:`prt.refine.adaptive.refine_scene`,
:func:`prt.lighting.coefficients.lighting`, :func:`prt.relight.product.relight`); nothing depends on
:class:`harness.experiments.run.SceneRun`.
"""
from __future__ import annotations

import dataclasses
import json
import os
import time
from dataclasses import dataclass

import numpy as np

from prt.errors import InputError, unknown_choice

#: name and version written into viewer.json (``format``, ``version``)
FORMAT = "prt-viewer"
FORMAT_VERSION = 1

#: the manifest's file name inside the export folder
MANIFEST = "viewer.json"

#: bytes in a "MB" as the page and the CLI state sizes
MB = 1_000_000


@dataclass
class ViewerConfig:
    """Settings of ``prt-harness viewer`` (the PRT side's come from :class:`prt.config.PRTConfig`)."""

    criteria: str = "paper,lighting"
    """adaptive meshes shown beside the uniform one: Eq. 4 criteria, comma-separated ("paper", "lighting"), or "none" """
    vertices: int | None = None
    """vertex count of every mesh (a square N^2 for a grid receiver, a midpoint level's count for a mesh; default: 41 x 41 for a grid, midpoint level 1 for a mesh)"""
    rotations: int = 72
    """environment rotations in the ring (360 / rotations degrees apart); the page relights with the nearest one, never a blend"""
    error_every: int = 4
    """mesh error against per-pixel PRT at every this many ring rotations (the plot's points)"""
    error_width: int = 64
    """image width of the mesh-error evaluation (height keeps the camera's aspect)"""
    max_mb: float = 25.0
    """refuse an export whose data exceed this many MB (issue 17's cap)"""


def parse_criteria(text: str) -> list:
    """``"paper,lighting"`` -> ``["paper", "lighting"]``; ``"none"`` or ``""`` -> ``[]``. Raises
    :class:`InputError` naming ``--criteria`` for an unknown or repeated criterion."""
    import typing

    from prt.refine.criteria import Criterion

    allowed = typing.get_args(Criterion)
    items = [c.strip() for c in str(text).split(",") if c.strip()]
    if items in ([], ["none"]):
        return []
    msg = unknown_choice(items, allowed, "criterion", also=", or 'none'")
    if msg:
        raise InputError(f"--criteria: {msg}")
    if len(set(items)) != len(items):
        raise InputError(f"--criteria: a criterion is repeated in {text!r}")
    return items


def check_viewer_config(vcfg: ViewerConfig) -> ViewerConfig:
    """Raise :class:`InputError` naming the option for any bad setting; return ``vcfg``."""
    parse_criteria(vcfg.criteria)
    from prt.refine.config import MAX_ROTATIONS

    for name, lo, hi in (("rotations", 1, MAX_ROTATIONS), ("error_every", 1, None), ("error_width", 2, None)):
        v = getattr(vcfg, name)
        if isinstance(v, bool) or int(v) != v or int(v) < lo or (hi is not None and int(v) > hi):
            bound = f"in {lo} .. {hi}" if hi is not None else f">= {lo}"
            raise InputError(f"--{name.replace('_', '-')}: must be an integer {bound}, got {v}")
    if not (vcfg.max_mb > 0):
        raise InputError(f"--max-mb: must be > 0, got {vcfg.max_mb}")
    return vcfg


def ring_degrees(rotations: int) -> np.ndarray:
    """``(rotations,) float64``: the ring's rotation offsets in degrees, ``360 i / rotations``."""
    return 360.0 * np.arange(int(rotations)) / int(rotations)


def ring_lighting(env, prt_cfg, degrees, *, progress=False) -> np.ndarray:
    """Truncated lighting of ``env`` at every ring rotation: ``(len(degrees), M, 3) float64`` (each
    rotation's own top-k terms, the others zero; M = 6 R^2), as the pipeline's lighting step gives it.
    The rotations are projected together, a block at a time (:func:`prt.lighting.coefficients.lightings`:
    the same bits as one at a time)."""
    from tqdm.auto import tqdm

    from prt.lighting.coefficients import lightings
    from prt.scene.model import rotated

    degrees = [float(d) for d in degrees]
    out = []
    with tqdm(total=len(degrees), desc=f"lighting ring {env.name}", leave=False, disable=not progress) as bar:
        for s in range(0, len(degrees), RING_BLOCK):
            block = [rotated(env, d) for d in degrees[s:s + RING_BLOCK]]
            out += [x.kept for x in lightings(block, prt_cfg.R, prt_cfg.k, weighting=prt_cfg.weighting,
                                             supersample=prt_cfg.env_supersample)]
            bar.update(len(block))
    return np.stack(out)


#: ring rotations projected in one pass (one progress step)
RING_BLOCK = 12


def union_columns(kept) -> np.ndarray:
    """``(C,) int64`` sorted lighting columns non-zero in any of ``kept (..., M, 3)``."""
    k = np.asarray(kept)
    return np.flatnonzero(np.any(k.reshape(-1, k.shape[-2], k.shape[-1]) != 0, axis=(0, 2)))


def restricted_transfer(transfer, columns) -> np.ndarray:
    """The transfer's ``columns`` as dense ``(n, C) float16`` (vertex-major), the export's layout."""
    return transfer.matrix[:, np.asarray(columns, np.int64)].toarray().astype(np.float16)


def glb_bytes(obj) -> bytes:
    """An object's mesh as binary glTF 2.0 (trimesh): POSITION and NORMAL float32 in the object's vertex
    order, uint32 triangle indices."""
    import trimesh

    m = trimesh.Trimesh(np.asarray(obj.positions, np.float64), np.asarray(obj.faces, np.int64),
                        vertex_normals=np.asarray(obj.normals, np.float64), process=False)
    return trimesh.exchange.gltf.export_glb(m, include_normals=True)


@dataclass
class Panel:
    """One mesh of the receiver as the page shows it."""

    label: str
    method: str
    criterion: str
    scene: object
    transfer: object
    stats: dict


def mesh_count(obj, vertices=None) -> tuple:
    """``(count, label)``: the vertex count of every viewer mesh of receiver ``obj`` for ``--vertices``
    (:func:`harness.cli.scenes.uniform_level`: a square for a grid, a midpoint level's count for a mesh)."""
    from harness.cli.scenes import uniform_counts, uniform_level

    n, label = uniform_level(obj, vertices=vertices)
    return (n * n if obj.grid is not None else uniform_counts(obj)[n]), label


def build_panels(scene, prt_cfg, criteria, *, vertices=None, progress=False) -> tuple:
    """``(panels, count_label)``: the receiver meshed uniformly, then adaptively with each criterion, all
    at the uniform mesh's vertex count (``vertices``; see :class:`ViewerConfig`)."""
    from prt.refine.adaptive import refine_scene
    from prt.refine.config import RefineConfig
    from prt.transfer.context import PrecomputeContext

    index = scene.receiver_index()
    count, label = mesh_count(scene.objects[index], vertices)
    panels = []
    r = refine_scene(scene, RefineConfig(method="uniform", vertices=count), prt_cfg, progress=progress)
    panels.append(Panel("uniform", "uniform", "-", r.scene, r.transfer, dict(r.stats)))
    light = None
    for c in criteria:
        if c == "lighting" and light is None:
            light = PrecomputeContext.for_scene(scene, prt_cfg).lighting(scene.environment, k="all")
        r = refine_scene(scene, RefineConfig(method="adaptive", criterion=c, vertices=count), prt_cfg,
                         lighting=light if c == "lighting" else None, progress=progress)
        panels.append(Panel(f"adaptive ({c})", "adaptive", c,
                            r.scene, r.transfer, dict(r.stats)))
    return panels, label


def exposure_of(scene, colors, prt_cfg) -> float:
    """The exposure ``prt-harness render`` gives this scene with these vertex colours
    (:func:`harness.cli.render.auto_exposure` of :func:`prt.render.raster.render`)."""
    from harness.cli.render import auto_exposure
    from prt.render.raster import render

    return float(auto_exposure(render(scene, colors, spp_side=prt_cfg.spp_side, seed=prt_cfg.seed)))


def mesh_errors(scene, panels, kept_sets, *, prt_cfg, width: int, every: int, progress=False) -> tuple:
    """Each panel's mesh error against per-pixel PRT (as ``SceneRun.mesh_error``'s ``mesh_rel_rmse``: the
    receiver's Gouraud-interpolated relit colours against PRT relit at every pixel-centre hit on the
    receiver, RMSE over the pixels both hit, divided by the per-pixel PRT's mean there) at every
    ``every``-th ring rotation, at a camera ``width`` pixels wide.

    kept_sets : ``[(ring, M, 3), ...]`` per environment. Returns ``(ring indices (P,) int64,
    errors (panels, environments, P) float64)``."""
    from tqdm.auto import tqdm

    from harness.evaluation.agreement import pixel_hits
    from prt.relight.product import relight
    from prt.render.raster import interpolate
    from prt.transfer.context import PrecomputeContext, occluders
    from prt.transfer.precompute import compute_transfer

    index = scene.receiver_index()
    small = lambda s: dataclasses.replace(s, camera=s.camera.resized(int(width)))  # noqa: E731
    base = small(scene)
    hits = pixel_hits(base, 1, prt_cfg.seed)
    sel0 = hits["geom"] == index
    T_pix = compute_transfer(hits["position"][sel0], hits["normal"][sel0], PrecomputeContext.for_scene(base, prt_cfg),
                             caster=occluders(base), progress="transfer per pixel" if progress else False)
    albedo = scene.objects[index].albedo
    ring = len(kept_sets[0]) if kept_sets else 0
    at = np.arange(0, ring, int(every), dtype=np.int64)
    out = np.full((len(panels), len(kept_sets), len(at)), np.nan)
    geo = []
    for p in panels:
        h = pixel_hits(small(p.scene), 1, prt_cfg.seed)
        both = sel0 & (h["geom"] == index)
        faces = p.scene.objects[index].faces[h["prim"][both]]
        geo.append((both, faces, h["u"][both], h["v"][both]))
    jobs = [(e, j) for e in range(len(kept_sets)) for j in range(len(at))]
    for e, j in tqdm(jobs, desc="mesh error", leave=False, disable=not progress):
        L = kept_sets[e][at[j]]
        full = np.zeros((len(sel0), 3))
        full[sel0] = relight(T_pix, L, albedo)
        for pi, (p, (both, faces, u, v)) in enumerate(zip(panels, geo)):
            if not both.any():
                continue
            mine = interpolate(relight(p.transfer, L, albedo).astype(np.float64), faces, u, v)
            truth = full[both]
            mean = float(truth.mean())
            out[pi, e, j] = float(np.sqrt(((mine - truth) ** 2).mean())) / mean if mean > 0 else np.nan
    return at, out


def data_bytes(columns: int, environments: int, *, rows: int, fixed_bytes: int, rotations: int) -> int:
    """Bytes of an export: ``rows`` transfer rows of ``columns`` float16, ``environments`` lighting files of
    ``rotations x columns x 3`` float32, plus ``fixed_bytes`` (the meshes)."""
    return int(fixed_bytes + 2 * columns * rows + 12 * rotations * columns * environments)


def fit_environments(envs, kept_sets, *, rows: int, fixed_bytes: int, cap_bytes: float) -> tuple:
    """``(envs, kept_sets, left_out names)``: the longest prefix of the environments (the scene's first)
    whose column union keeps the export within ``cap_bytes``; the others are left out, named. Raises
    :class:`InputError` when even the scene's own environment does not fit."""
    for n in range(len(envs), 0, -1):
        C = len(union_columns(np.stack(kept_sets[:n])))
        size = data_bytes(C, n, rows=rows, fixed_bytes=fixed_bytes, rotations=len(kept_sets[0]))
        if size <= cap_bytes:
            return list(envs[:n]), list(kept_sets[:n]), [e.name for e in envs[n:]]
    raise InputError(f"--vertices / --criteria: the viewer's data would be {size / MB:.1f} MB, over the cap of "
                     f"{cap_bytes / MB:g} MB (--max-mb); give fewer --vertices or fewer --criteria ({C} transfer "
                     f"columns x {rows:,} vertices x 2 bytes)")


def _camera_json(cam) -> dict:
    return {"origin": [float(x) for x in cam.origin], "target": [float(x) for x in cam.target],
            "up": [float(x) for x in cam.up], "fov_x_deg": float(cam.fov), "width": int(cam.width),
            "height": int(cam.height)}


def _write_bytes(path, data: bytes) -> None:
    from prt.io import atomic_path

    with atomic_path(path) as tmp:
        with open(tmp, "wb") as f:
            f.write(data)


def build_viewer(scene, out_dir, vcfg: ViewerConfig = ViewerConfig(), *, prt_cfg=None, progress=False) -> dict:
    """Build the viewer of ``scene`` into ``out_dir`` (index.html, viewer.json, .glb meshes, .f16
    transfers, .f32 lighting: ``docs/viewer-format.md``) and return the manifest (a dict, as written).

    Raises :class:`InputError` before writing anything when the data would exceed ``vcfg.max_mb``."""
    from importlib import resources

    from prt.config import PRTConfig, check_config
    from prt.relight.product import relight
    from prt.transfer.context import occluders
    from prt.pipeline import object_transfer

    t0 = time.perf_counter()
    prt_cfg = check_config(prt_cfg or PRTConfig())
    check_viewer_config(vcfg)
    criteria = parse_criteria(vcfg.criteria)
    index = scene.receiver_index()
    envs = [scene.environment] + list(scene.extra_environments)
    degrees = ring_degrees(vcfg.rotations)
    kept_sets = [ring_lighting(env, prt_cfg, degrees, progress=progress) for env in envs]
    panels, count_label = build_panels(scene, prt_cfg, criteria, vertices=vcfg.vertices, progress=progress)
    uscene = panels[0].scene
    caster = occluders(uscene)
    shared = {i: object_transfer(uscene, i, prt_cfg, caster=caster,
                                 progress=f"transfer {o.name}" if progress else False)
              for i, o in enumerate(uscene.objects) if i != index}
    rows = sum(p.scene.objects[index].n_vertices for p in panels) + sum(T.n for T in shared.values())
    glb_total = sum(len(glb_bytes(p.scene.objects[index])) for p in panels) + \
        sum(len(glb_bytes(uscene.objects[i])) for i in shared)
    envs, kept_sets, left_out = fit_environments(envs, kept_sets, rows=rows, fixed_bytes=glb_total,
                                                 cap_bytes=vcfg.max_mb * MB)
    columns = union_columns(np.stack(kept_sets))

    files = {}  # name -> bytes
    objects = []
    for i, T in shared.items():
        o = uscene.objects[i]
        files[f"object_{i}.glb"] = glb_bytes(o)
        files[f"object_{i}.f16"] = restricted_transfer(T, columns).tobytes()
        objects.append({"name": o.name, "albedo": [float(a) for a in o.albedo], "mesh": f"object_{i}.glb",
                        "transfer": f"object_{i}.f16", "vertices": int(o.n_vertices),
                        "triangles": int(len(o.faces)),
                        "bytes": len(files[f"object_{i}.glb"]) + len(files[f"object_{i}.f16"])})
    shared_bytes = sum(o["bytes"] for o in objects)
    env_json = []
    for e, (env, kept) in enumerate(zip(envs, kept_sets)):
        files[f"lighting_{e}.f32"] = np.ascontiguousarray(kept[:, columns, :], dtype="<f4").tobytes()
        colors = [relight(panels[0].transfer if i == index else shared[i], kept[0], o.albedo)
                  for i, o in enumerate(uscene.objects)]
        env_json.append({"name": env.name, "rotate_y": float(env.rotate_y), "lighting": f"lighting_{e}.f32",
                         "bytes": len(files[f"lighting_{e}.f32"]),
                         "exposure": exposure_of(dataclasses.replace(uscene, environment=env), colors, prt_cfg)})
    at, errors = mesh_errors(scene, panels, kept_sets, prt_cfg=prt_cfg, width=vcfg.error_width, every=vcfg.error_every,
                             progress=progress)
    panel_json = []
    for p, panel in enumerate(panels):
        o = panel.scene.objects[index]
        files[f"panel_{p}.glb"] = glb_bytes(o)
        files[f"panel_{p}.f16"] = restricted_transfer(panel.transfer, columns).tobytes()
        own = len(files[f"panel_{p}.glb"]) + len(files[f"panel_{p}.f16"])
        panel_json.append({"label": panel.label, "method": panel.method, "criterion": panel.criterion,
                           "receiver": {"name": o.name, "albedo": [float(a) for a in o.albedo],
                                        "mesh": f"panel_{p}.glb", "transfer": f"panel_{p}.f16",
                                        "vertices": int(o.n_vertices), "triangles": int(len(o.faces)),
                                        "bytes": own},
                           "bytes": own + shared_bytes,
                           "mesh_rel_rmse": [[None if not np.isfinite(x) else float(x) for x in row]
                                             for row in errors[p]]})
    total = sum(len(b) for b in files.values())
    assert total <= vcfg.max_mb * MB, (total, data_bytes(len(columns), len(envs), rows=rows, fixed_bytes=glb_total,
                                                         rotations=len(degrees)))
    manifest = {
        "format": FORMAT, "version": FORMAT_VERSION, "scene": scene.name,
        "R": int(prt_cfg.R), "k": prt_cfg.k, "weighting": prt_cfg.weighting,
        "coefficients": 6 * int(prt_cfg.R) ** 2,
        "columns": [int(c) for c in columns],
        "transfer_dtype": "float16 little-endian, (vertices, columns) row-major",
        "lighting_dtype": "float32 little-endian, (rotations, columns, 3) row-major",
        "rotations_deg": [float(d) for d in degrees],
        "camera": _camera_json(scene.camera),
        "receiver": index,
        "environments": env_json,
        "environments_left_out": left_out,
        "objects": objects,
        "panels": panel_json,
        "mesh_error": {"measure": "mesh_rel_rmse", "rotations": [int(a) for a in at],
                       "width": int(vcfg.error_width),
                       "height": int(scene.camera.resized(int(vcfg.error_width)).height)},
        "vertices_label": count_label,
        "bytes_total": int(total),
        "build_s": None,
    }
    os.makedirs(out_dir, exist_ok=True)
    for name, data in files.items():
        _write_bytes(os.path.join(out_dir, name), data)
    page = resources.files("harness.viewer").joinpath("templates/index.html").read_bytes()
    _write_bytes(os.path.join(out_dir, "index.html"), page)
    manifest["build_s"] = round(time.perf_counter() - t0, 2)
    _write_bytes(os.path.join(out_dir, MANIFEST), json.dumps(manifest, indent=1).encode())
    return manifest


# ------------------------------------------------------------------------------------------------ reading back


def read_glb(path) -> tuple:
    """``(positions (n, 3) float32, normals (n, 3) float32, faces (m, 3) uint32)`` of a glb written by
    :func:`glb_bytes` (read with the glTF accessors; first mesh, first primitive)."""
    import struct

    with open(path, "rb") as f:
        b = f.read()
    magic, _, _ = struct.unpack_from("<4sII", b, 0)
    if magic != b"glTF":
        raise InputError(f"{os.fspath(path)}: not a binary glTF file")
    jlen, _ = struct.unpack_from("<II", b, 12)
    gltf = json.loads(b[20:20 + jlen])
    blen, _ = struct.unpack_from("<II", b, 20 + jlen)
    binary = b[28 + jlen:28 + jlen + blen]
    prim = gltf["meshes"][0]["primitives"][0]
    types = {5126: np.float32, 5125: np.uint32, 5123: np.uint16}
    width = {"SCALAR": 1, "VEC3": 3}

    def acc(i):
        a = gltf["accessors"][i]
        v = gltf["bufferViews"][a["bufferView"]]
        off = v.get("byteOffset", 0) + a.get("byteOffset", 0)
        dt = np.dtype(types[a["componentType"]]).newbyteorder("<")
        return np.frombuffer(binary, dt, a["count"] * width[a["type"]], off).reshape(a["count"], -1)

    return acc(prim["attributes"]["POSITION"]), acc(prim["attributes"]["NORMAL"]), acc(prim["indices"]).reshape(-1, 3)


def read_export(out_dir) -> dict:
    """The manifest with the arrays attached: ``transfer`` (n, C) float16 and ``positions``, ``normals``,
    ``faces`` in each object and panel receiver, ``lighting`` (rotations, C, 3) float32 in each environment
    (as docs/viewer-format.md describes them)."""
    with open(os.path.join(out_dir, MANIFEST)) as f:
        man = json.load(f)
    C = len(man["columns"])

    def load(o):
        o = dict(o)
        o["positions"], o["normals"], o["faces"] = read_glb(os.path.join(out_dir, o["mesh"]))
        o["transfer"] = np.fromfile(os.path.join(out_dir, o["transfer"]), "<f2").reshape(o["vertices"], C)
        return o

    man["objects"] = [load(o) for o in man["objects"]]
    man["panels"] = [dict(p, receiver=load(p["receiver"])) for p in man["panels"]]
    R = len(man["rotations_deg"])
    man["environments"] = [dict(e, lighting=np.fromfile(os.path.join(out_dir, e["lighting"]), "<f4").reshape(R, C, 3))
                           for e in man["environments"]]
    return man


def relit_colors(obj: dict, lighting, rotation: int) -> np.ndarray:
    """An exported object's relit vertex RGB at ring rotation ``rotation``, ``(n, 3) float64``:
    ``albedo * transfer (n, C) @ lighting[rotation] (C, 3)`` (what the page computes, in float64)."""
    return (np.asarray(obj["transfer"], np.float64) @ np.asarray(lighting[rotation], np.float64)) \
        * np.asarray(obj["albedo"], np.float64)
