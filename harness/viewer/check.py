"""Measuring a built viewer in headless Chromium (software WebGL): console errors, a blank canvas, the
shadow moving with the rotation slider, the page's relit colours against the export, relights per second,
and the page's image at rotation 0 against ``prt-harness render`` of the same (uniform) mesh.

Used by ``prt-harness viewer --check`` and ``tests/test_viewer.py``.
"""
from __future__ import annotations

import dataclasses
import io
import json
import os

import numpy as np

#: issue 17's goals: relights a second of the 10,201-vertex mesh (R = 32, 200 terms) in software WebGL,
#: and the relative RMSE of the page's rotation-0 image against prt-harness render (covered pixels eroded
#: by 1 px, compared in linear values after both are tone-mapped with render's exposure and sRGB curve)
MIN_RELIGHTS_PER_S = 60.0
MAX_REL_RMSE = 0.02

#: vertex count of the relight benchmark (issue 17: a 101 x 101 grid)
BENCH_VERTICES = 10_201

#: relights in each timed loop
BENCH_ITERATIONS = 50

#: rotation (degrees) the slider is moved to for the shadow check (the nearest ring member is used)
SHADOW_DEGREES = 90.0

#: the shadow check, in tone-mapped [0, 1] units: pixels where prt's own render changes by more than
#: MOVED between rotation 0 and SHADOW_DEGREES are "where the shadow moves"; those changing by less than
#: STILL are still. The page must change at least MOVED / 3 on MIN_FRACTION of the former and at most
#: STILL_PAGE (two 8-bit levels and a half) on MIN_FRACTION of the latter.
MOVED = 0.15
STILL = 0.01
STILL_PAGE = 0.01
MIN_FRACTION = 0.9

#: the page's relit colours (float32 sums of float16 transfer x float32 lighting) against the export's
#: float64 product, relative to the largest colour: float32 rounding over a few hundred terms
MAX_PAGE_COLOR_REL = 1e-4


def srgb_to_linear(x) -> np.ndarray:
    """Inverse of :func:`prt.io.tonemap`'s sRGB curve, ``[0, 1]`` -> linear, float64."""
    x = np.asarray(x, np.float64)
    return np.where(x <= 0.04045, x / 12.92, ((x + 0.055) / 1.055) ** 2.4)


def _png(data: bytes) -> np.ndarray:
    from PIL import Image

    return np.asarray(Image.open(io.BytesIO(data)).convert("RGB"), np.float64) / 255.0


def comparison_mask(render_result) -> np.ndarray:
    """``(H, W) bool``: :func:`harness.evaluation.metrics.coverage_mask` (every sample hits, eroded 1 px) less
    the pixels within 1 px of an edge between two objects (a silhouette against the receiver, where the box
    filter mixes both objects and the page's one sample per pixel takes one)."""
    from scipy.ndimage import maximum_filter, minimum_filter

    from harness.evaluation.metrics import coverage_mask

    ids = np.asarray(render_result.object_id)
    return coverage_mask(render_result) & (maximum_filter(ids, 3, mode="nearest") == minimum_filter(ids, 3, mode="nearest"))


def render_uniform(scene, prt_cfg, vertices: int, environment=None):
    """What ``prt-harness render SCENE --method uniform --vertices N`` computes (harness/cli/render.py):
    ``(PRTResult, transfers, uniform scene)``, under ``environment`` (default the scene's)."""
    from prt.pipeline import object_transfer, render_prt
    from prt.refine.adaptive import refine_scene
    from prt.refine.config import RefineConfig
    from prt.transfer.context import occluders

    rr = refine_scene(scene, RefineConfig(method="uniform", vertices=int(vertices)), prt_cfg)
    caster = occluders(rr.scene)
    transfers = [rr.transfer if i == rr.index else object_transfer(rr.scene, i, prt_cfg, caster=caster)
                 for i in range(len(rr.scene.objects))]
    s = rr.scene if environment is None else dataclasses.replace(rr.scene, environment=environment)
    return render_prt(s, prt_cfg, transfers=transfers), transfers, rr.scene


def page_screenshot(out_dir, path) -> bool:
    """Load ``out_dir``'s page in headless Chromium and write its screenshot (PNG) to ``path``; False (nothing
    written) when no Chromium is found or the page reports an error."""
    from harness.viewer.browser import chromium, find_chromium, serve
    from harness.viewer.export import MANIFEST, _write_bytes

    if find_chromium() is None:
        return False
    with open(os.path.join(out_dir, MANIFEST)) as f:
        man = json.load(f)
    W, H, P = man["camera"]["width"], man["camera"]["height"], len(man["panels"])
    with serve(out_dir) as url, chromium(max(900, P * W + 40), H + 480) as page:
        page.goto(url + "index.html")
        if not page.evaluate("window.viewerReady.then((v) => !!v)", timeout=120):
            return False
        _write_bytes(path, page.screenshot())
    return True


def check_viewer(out_dir, scene, prt_cfg, *, screenshot=None, bench_vertices: int = BENCH_VERTICES,
                 iterations: int = BENCH_ITERATIONS) -> dict:
    """Open ``out_dir``'s page in headless Chromium and measure it (module docstring). ``scene`` and
    ``prt_cfg`` are those the viewer was built from (for the render it is compared with). Writes the page's
    screenshot to ``screenshot`` when given. Returns a dict of figures with ``ok`` (every check and goal)."""
    from harness.cli.render import auto_exposure
    from harness.evaluation.metrics import rel_rmse
    from harness.viewer.browser import chromium, serve
    from harness.viewer.export import MANIFEST, _write_bytes, read_export, relit_colors
    from prt.io import tonemap
    from prt.pipeline import vertex_colors
    from prt.render.raster import render
    from prt.scene.model import rotated

    with open(os.path.join(out_dir, MANIFEST)) as f:
        man = json.load(f)
    W, H, P = man["camera"]["width"], man["camera"]["height"], len(man["panels"])
    ring = len(man["rotations_deg"])
    r_shadow = int(round(SHADOW_DEGREES / (360.0 / ring))) % ring
    out = {"iterations": int(iterations), "vertices": man["panels"][0]["receiver"]["vertices"], "columns": len(man["columns"]),
           "bytes_total": man["bytes_total"]}
    with serve(out_dir) as url, chromium(max(900, P * W + 40), H + 480) as page:
        page.goto(url + "index.html")
        ready = page.evaluate("window.viewerReady.then((v) => !!v)", timeout=120)
        if screenshot:
            _write_bytes(screenshot, page.screenshot())
        # the canvas at the window's corner, on whole pixels, for the pixel comparisons
        page.evaluate("(() => { document.getElementById('gl').style.cssText += "
                      "';position:fixed;left:0;top:0;z-index:10'; return true; })()")
        clip = (0, 0, W, H)  # panel 0: the uniform mesh
        shot0 = _png(page.screenshot(clip))
        page.evaluate(f"(() => {{ const s = document.getElementById('rot'); s.value = {man['rotations_deg'][r_shadow]}; "
                      "s.dispatchEvent(new Event('input')); return true; })()")
        shot1 = _png(page.screenshot(clip))
        page_colors = np.asarray(page.evaluate("viewer.colors(0)"), np.float64).reshape(-1, 3)
        page.evaluate("viewer.setRotation(0)")
        out["relight"] = page.evaluate(f"viewer.benchRelight({int(iterations)})", timeout=300)
        out["bench"] = page.evaluate(f"viewer.benchSynthetic({int(bench_vertices)}, {int(iterations)})", timeout=300)
        page.drain(0.2)
        out["console_errors"] = page.console_errors() + list(page.evaluate("window.viewerErrors") or [])
        out["ready"] = bool(ready)
        out["load_average"] = float(os.getloadavg()[0])
    exp_data = read_export(out_dir)
    want = relit_colors(exp_data["panels"][0]["receiver"], exp_data["environments"][0]["lighting"], r_shadow)
    out["page_color_rel"] = float(np.abs(page_colors - want).max() / max(np.abs(want).max(), 1e-30))

    # the page's panel: not blank (a real image, not the clear colour)
    out["distinct_levels"] = int(len(np.unique(np.round(shot0 * 255).astype(int) @ [65536, 256, 1])))
    clear = np.all(np.abs(shot0 - 32 / 255) < 1.5 / 255, axis=-1)
    out["covered_fraction"] = float(1 - clear.mean())

    # against prt-harness render of the same mesh at rotation 0
    res0, transfers, uscene = render_uniform(scene, prt_cfg, out["vertices"])
    e = auto_exposure(res0.render)
    mask = comparison_mask(res0.render)
    out["exposure"], out["page_exposure"] = float(e), float(man["environments"][0]["exposure"])
    a = srgb_to_linear(shot0) / e
    b = srgb_to_linear(tonemap(res0.render.image, e)) / e
    out["rel_rmse"] = rel_rmse(a, b, mask)
    out["mask_pixels"] = int(mask.sum())

    # where the shadow moves: prt's own render at the slider's new rotation
    env1 = rotated(scene.environment, man["rotations_deg"][r_shadow])
    from prt.transfer.context import PrecomputeContext

    L1 = PrecomputeContext.for_scene(uscene, prt_cfg).lighting(env1).kept
    img1 = render(uscene, vertex_colors(uscene, transfers, L1), spp_side=prt_cfg.spp_side, seed=prt_cfg.seed).image
    t0, t1 = tonemap(res0.render.image, e), tonemap(img1, e)
    d_ref = np.abs(t1 - t0).max(axis=-1)
    d_page = np.abs(shot1 - shot0).max(axis=-1)
    moved, still = mask & (d_ref > MOVED), mask & (d_ref < STILL)
    out["shadow_degrees"] = float(man["rotations_deg"][r_shadow])
    out["moved_pixels"], out["still_pixels"] = int(moved.sum()), int(still.sum())
    out["moved_fraction"] = float((d_page[moved] > MOVED / 3).mean()) if moved.any() else float("nan")
    out["still_fraction"] = float((d_page[still] <= STILL_PAGE).mean()) if still.any() else float("nan")

    rate = out["bench"]["per_s"] or 0.0
    out["checks"] = {
        "loads without console errors": out["ready"] and not out["console_errors"],
        "canvas not blank": out["distinct_levels"] > 16 and out["covered_fraction"] > 0.05,
        "slider moves the shadow": out["moved_pixels"] >= 20 and out["moved_fraction"] >= MIN_FRACTION
                                   and out["still_fraction"] >= MIN_FRACTION,
        "page colours = export": out["page_color_rel"] <= MAX_PAGE_COLOR_REL,
        f"rel RMSE vs render <= {MAX_REL_RMSE:.0%}": out["rel_rmse"] <= MAX_REL_RMSE,
    }
    out["goal_relights"] = rate >= MIN_RELIGHTS_PER_S
    out["ok"] = all(out["checks"].values())
    return out


def format_check(res: dict) -> str:
    """The figures of :func:`check_viewer` as lines for the terminal."""
    b = res["bench"]
    lines = [f"browser: {b.get('renderer')}"]
    for r in res["relight"]:
        lines.append(f"relight panel {r['panel']}: {r['vertices']:,} vertices x {r['columns']} columns: "
                     f"{r['ms']:.2f} ms ({(r['per_s'] or 0):.0f} relights/s)")
    lines.append(f"relight {b['vertices']:,} vertices x {b['columns']} columns ({b['active_blocks']:.1f} of "
                 f"{b['blocks']} 8-column blocks active a rotation), tight loop of {res['iterations']} ending in "
                 f"gl.finish and a read-back: {b['ms']:.2f} ms, {(b['per_s'] or 0):.0f} relights/s (goal >= "
                 f"{MIN_RELIGHTS_PER_S:.0f}: {'met' if res['goal_relights'] else 'NOT met'}); every block instead "
                 f"(baseline, same run): {b['ms_every_block']:.2f} ms, {b['ms_every_block'] / b['ms']:.2f}x slower")
    lines.append(f"machine: load average {res['load_average']:.1f} on {len(os.sched_getaffinity(0))} cores while "
                 f"measuring (shared: timings are of this load)")
    lines.append(f"page at rotation 0 vs prt-harness render (uniform {res['vertices']:,} vertices): relative RMSE "
                 f"{100 * res['rel_rmse']:.2f} % over {res['mask_pixels']:,} covered pixels eroded 1 px "
                 f"(exposure {res['exposure']:.4g}, page {res['page_exposure']:.4g})")
    lines.append(f"slider to {res['shadow_degrees']:.0f} deg: {100 * res['moved_fraction']:.1f} % of the "
                 f"{res['moved_pixels']:,} pixels where render's shadow moves change, {100 * res['still_fraction']:.1f} % "
                 f"of {res['still_pixels']:,} still pixels stay")
    lines.append(f"page colours vs export: max relative difference {res['page_color_rel']:.2e}")
    if res["console_errors"]:
        lines.append("console errors: " + " | ".join(res["console_errors"][:5]))
    lines.append(f"data {res['bytes_total'] / 1e6:.2f} MB")
    lines.append("checks: " + ", ".join(f"{k}: {'yes' if v else 'NO'}" for k, v in res["checks"].items()))
    return "\n".join(lines)
