"""Where the difference between PRT and the Mitsuba reference comes from.

Terms, each a relative RMSE over the same mask (:func:`harness.evaluation.metrics.comparison_mask`) and
divided by the reference's masked mean, so they are comparable with the total:

- ``reference_noise``: the reference's own Monte Carlo noise, ``rmse(a, b) / sqrt(2)`` of two
  renders with independent seeds (:func:`harness.reference.reference_noise`).
- ``cube_resolution``: PRT at cube face resolution R against 2R (same mesh, all lighting terms).
- ``lighting_truncation``: PRT with k lighting terms against all terms (same R and mesh).
- ``mesh_interpolation``: Gouraud interpolation of per-vertex radiance against per-pixel transfer
  (transfer computed at every sample's hit point, with the interpolated vertex normal as the
  shading normal, as Mitsuba shades), both evaluated on the PRT renderer's own jittered samples, box filtered.
- ``total``: PRT (R, k, mesh) against the reference; by independence, roughly the root sum of squares.
"""
from __future__ import annotations

import csv
from dataclasses import dataclass, field

import numpy as np

from prt.errors import InputError

#: CSV columns of the decomposition
CSV_COLUMNS = ["scene", "term", "compared", "rel_rmse", "width", "height", "R", "k", "vertices", "reference_spp"]


def _rel(a, b, m, denom) -> float:
    a = np.asarray(a, np.float64)[m]
    b = np.asarray(b, np.float64)[m]
    return float(np.sqrt(((a - b) ** 2).mean()) / denom)


def pixel_hits(scene, spp_side: int = 2, seed: int = 0, caster=None):
    """Primary-ray hits of the PRT renderer's own samples (``prt.camera.primary_rays(camera,
    spp_side, seed)``, pixel-major, S = spp_side^2 per pixel): dict of ``geom, prim (H*W*S,) int32``,
    ``u, v (H*W*S,) float64``, ``position (H*W*S, 3) float64``, ``normal (H*W*S, 3) float64``
    (interpolated vertex normal, unit; zero on a miss), ``dirs (H*W*S, 3)``."""
    from prt.geometry.mesh import normalize
    from prt.geometry.raytrace import RayCaster
    from prt.render.camera import primary_rays
    from prt.render.raster import interpolate

    caster = caster or RayCaster(scene.meshes())
    o, d = primary_rays(scene.camera, spp_side, seed)
    hit = caster.intersect(o, d)
    n = len(d)
    pos = np.zeros((n, 3))
    nrm = np.zeros((n, 3))
    u, v = hit["u"].astype(np.float64), hit["v"].astype(np.float64)
    for g, obj in enumerate(scene.objects):
        sel = hit["geom"] == g
        if not sel.any():
            continue
        f = obj.faces[hit["prim"][sel]]
        pos[sel] = interpolate(obj.positions, f, u[sel], v[sel])
        nrm[sel] = normalize(interpolate(obj.normals, f, u[sel], v[sel]))
    return dict(hit, u=u, v=v, position=pos, normal=nrm, dirs=d)


def box_filter(samples, scene, spp_side: int) -> np.ndarray:
    """Per-sample ``(H*W*S, 3)`` values to a box-filtered ``(H, W, 3) float64`` image."""
    H, W = scene.camera.height, scene.camera.width
    return np.asarray(samples, np.float64).reshape(H, W, int(spp_side) ** 2, 3).mean(axis=2)


def mesh_at_hits(scene, colors, hits) -> np.ndarray:
    """Gouraud-interpolated per-vertex ``colors`` (list of (n_i, 3)) at the hits: ``(H*W, 3) float64``."""
    from prt.render.raster import interpolate

    out = np.zeros((len(hits["geom"]), 3))
    for g, obj in enumerate(scene.objects):
        sel = hits["geom"] == g
        if not sel.any():
            continue
        out[sel] = interpolate(colors[g], obj.faces[hits["prim"][sel]], hits["u"][sel], hits["v"][sel])
    return out


def per_pixel_transfer_samples(scene, R: int, L, hits, caster=None) -> np.ndarray:
    """Radiance with the transfer computed at every hit point of ``hits`` (:func:`pixel_hits`):
    ``(n, 3) float64``; a miss shows the environment, as in the PRT renderer.
    ``L (6R^2, 3)``: lighting coefficients (already truncated)."""
    from prt.config import PRTConfig
    from prt.relight.product import relight
    from prt.transfer.context import PrecomputeContext, occluders
    from prt.transfer.precompute import compute_transfer

    if caster is None:
        caster = occluders(scene)
    ctx = PrecomputeContext.for_scene(scene, PRTConfig(R=R))  # the default sparsification
    from prt.lighting.envmap import lookup

    out = np.zeros((len(hits["geom"]), 3))
    miss = hits["geom"] < 0
    if miss.any():
        out[miss] = lookup(scene.environment.latlong, hits["dirs"][miss], scene.environment.rotate_y)
    for g, obj in enumerate(scene.objects):
        sel = np.flatnonzero(hits["geom"] == g)
        if not len(sel):
            continue
        T = compute_transfer(hits["position"][sel], hits["normal"][sel], ctx, caster=caster)
        out[sel] = relight(T, L, obj.albedo)
    return out


@dataclass
class Term:
    term: str
    compared: str
    rel_rmse: float


@dataclass
class Decomposition:
    """What :func:`decompose` measured: the terms, the CSV metadata and the images behind them."""

    terms: list
    """``[Term, ...]``"""
    meta: dict
    """width, height, R, k, vertices, reference_spp (the columns of :func:`write_csv`)"""
    images: dict = field(default_factory=dict, repr=False)
    """scene, reference, mask, prt, full, fine, mesh_image, pixel_image, converged"""


def decompose(scene, *, R: int = 32, k=200, spp: int = 256, width: int = 64, height: int | None = None,
              cache_dir=".cache/reference", mesh_vertices: int | None = None, verbose: bool = True,
              max_spp: int | None = None) -> Decomposition:
    """The decomposition of PRT-vs-reference error on ``scene`` rendered at ``width`` x ``height``.

    ``mesh_vertices``: replace the receiver by a uniform N x N mesh first (default: keep it). The
    reference is :func:`harness.mitsuba.reference.converged_reference` from ``spp`` (raised up to
    ``max_spp``, default its budget; in a rotated frame where the sun sits on the map's pole), and its
    noise term is measured over the same mask as the other terms (:func:`harness.evaluation.metrics.comparison_mask`).
    """
    from harness.evaluation.metrics import comparison_mask
    from harness.mitsuba.reference import MAX_REFERENCE_SPP, converged_reference, reference_noise
    from prt.basis.cubemap import check_resolution
    from prt.config import PRTConfig
    from prt.pipeline import render_prt

    check_resolution(R, "R")
    check_resolution(2 * R, "2R")
    scene = _resized(scene, width, height)
    if mesh_vertices:
        scene = uniform_receiver(scene, mesh_vertices)
    conv = converged_reference(scene, spp=spp, seed=0, cache_dir=cache_dir,
                               max_spp=MAX_REFERENCE_SPP if max_spp is None else max_spp)
    ref, spp = conv.reference, conv.spp
    H, W = scene.camera.height, scene.camera.width

    def prt(Rx, kx, transfers=None):
        return render_prt(scene, PRTConfig(R=Rx, k=kx), transfers=transfers)

    base = prt(R, k)
    mask = comparison_mask(base.render, ref)
    if not mask.any():
        raise InputError(f"{scene.name}: no pixel is covered by geometry at {W} x {H}")
    denom = float(np.asarray(ref.image, np.float64)[mask].mean())
    full = prt(R, "all", base.transfers)
    fine = prt(2 * R, "all")
    terms = [Term("reference_noise", f"Mitsuba {spp} spp seed 0 vs independent seed, / sqrt(2)"
                  + ("" if ref.frame is None else f" ({ref.frame_name})"),
                  reference_noise(scene, spp, 0, mask, cache_dir, ref))]
    terms.append(Term("cube_resolution", f"PRT R={R} vs R={2 * R} (k=all)",
                      _rel(full.render.image, fine.render.image, mask, denom)))
    terms.append(Term("lighting_truncation", f"PRT k={k} vs k=all (R={R})",
                      _rel(base.render.image, full.render.image, mask, denom)))
    # the same jittered samples as the PRT renderer, so the mesh image is exactly full.render.image
    spp_side = PRTConfig().spp_side
    hits = pixel_hits(scene, spp_side, PRTConfig().seed)
    mesh_img = full.render.image
    pix_img = box_filter(per_pixel_transfer_samples(scene, R, full.lighting.kept, hits), scene, spp_side)
    terms.append(Term("mesh_interpolation", f"Gouraud per-vertex vs per-pixel transfer (R={R}, k=all)",
                      _rel(mesh_img, pix_img, mask, denom)))
    terms.append(Term("per_pixel_vs_reference", f"per-pixel transfer (R={R}, k=all) vs Mitsuba",
                      _rel(pix_img, ref.image, mask, denom)))
    terms.append(Term("total", f"PRT (R={R}, k={k}, mesh) vs Mitsuba", _rel(base.render.image, ref.image, mask, denom)))
    rss = float(np.sqrt(sum(t.rel_rmse ** 2 for t in terms[:4])))
    terms.append(Term("root_sum_of_squares", "of the four terms above (independent errors)", rss))
    if verbose:
        print(format_terms(scene.name, terms))
    return Decomposition(terms, dict(width=W, height=H, R=R, k=k, vertices=base.vertices, reference_spp=spp),
                         dict(scene=scene, reference=ref, mask=mask, prt=base, full=full, fine=fine,
                              mesh_image=mesh_img, pixel_image=pix_img, converged=conv))


def format_terms(scene_name, terms) -> str:
    w = max(len(t.term) for t in terms)
    lines = [f"decomposition of the PRT vs Mitsuba error, {scene_name} (relative RMSE over covered pixels):"]
    lines += [f"  {t.term:<{w}}  {100 * t.rel_rmse:7.3f} %   {t.compared}" for t in terms]
    dom = max(terms[:4], key=lambda t: t.rel_rmse)
    lines.append(f"  dominant term: {dom.term}")
    return "\n".join(lines)


def write_csv(path, scene_name, terms, meta: dict) -> None:
    """Write (or overwrite) the decomposition CSV atomically."""
    from prt.io import atomic_path

    with atomic_path(path, suffix=".csv") as tmp:
        with open(tmp, "w", newline="") as f:
            wr = csv.DictWriter(f, CSV_COLUMNS)
            wr.writeheader()
            for t in terms:
                wr.writerow({"scene": scene_name, "term": t.term, "compared": t.compared,
                             "rel_rmse": f"{t.rel_rmse:.6g}", **{c: meta.get(c, "") for c in CSV_COLUMNS[4:]}})


def _resized(scene, width, height):
    import dataclasses

    if width is None:
        return scene
    return dataclasses.replace(scene, camera=scene.camera.resized(width, height))


def uniform_receiver(scene, n: int):
    """The scene with its receiver replaced by a uniform ``n x n`` mesh (:func:`prt.refine.uniform_object`)."""
    from prt.refine.uniform import uniform_object

    i = scene.receiver_index()
    return scene.replace_object(i, uniform_object(scene.objects[i], int(n)))
