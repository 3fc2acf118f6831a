"""The paper's experiments against Mitsuba ground truth (issue 4).

For each scene: Fig. 2 (equal vertex count, 41 x 41 = 1,681), Fig. 3 (equal quality against uniform
101 x 101 = 10,201, with the search reported), sweeps of error against vertex count, data size,
precompute time and relight time, Mitsuba's own error against render time, and relighting
robustness (a mesh refined under one environment evaluated under others).

Conventions: ``vertices`` and ``data_bytes`` are those of the refined receiver (the paper's counts are
of the plane); ``precompute_s`` is the receiver's transfer precompute (including refinement);
``relight_ms`` is the relight of every object of the scene (best of a few repeats). Errors are over
pixels fully covered by geometry in both renderers (``rmse``, ``rel_rmse``, ``ssim``, ``flip`` against
Mitsuba). Two more columns isolate what subdivision can change: ``receiver_rmse`` is the error against
Mitsuba on the receiver's pixels only, and ``mesh_rmse`` / ``mesh_rel_rmse`` compare the mesh's
Gouraud-interpolated PRT with PRT evaluated at every pixel's own hit point (same cube map, same
lighting terms), on the receiver's pixels: the mesh interpolation error alone, free of the reference's
noise and of the cube-map resolution that both share.
"""
from __future__ import annotations

import dataclasses
import math
import os
import time
from dataclasses import dataclass, field

import numpy as np

from harness.experiments.claims import PAPER_EQUAL_COUNT_SIDE, PAPER_UNIFORM_HQ_SIDE
from harness.experiments.config import ReproduceConfig
from harness.experiments.search import _base_vertex_count, _search_equal_quality


@dataclass
class Variant:
    """One mesh of the receiver with its transfer: what every experiment evaluates."""

    method: str
    criterion: str
    setting: str
    scene: object
    transfers: list
    stats: dict = field(default_factory=dict)

    @property
    def receiver(self):
        return self.scene.objects[self.scene.receiver_index()]


class SceneRun:
    """Everything computed for one scene, reused across experiments (transfers, lighting, references)."""

    def __init__(self, scene, cfg: ReproduceConfig):
        from prt.config import PRTConfig
        from prt.transfer.context import PrecomputeContext

        self.cfg = cfg
        self.scene = dataclasses.replace(scene, camera=scene.camera.resized(cfg.width, cfg.width))  # a copy
        self.prt = PRTConfig(R=cfg.R, k=cfg.k, seed=cfg.seed)
        self.ctx = PrecomputeContext.for_scene(self.scene, self.prt)
        self.index = scene.receiver_index()
        self._variants: dict = {}
        self._others = None
        self._refs: dict = {}
        self.rows: list = []
        self.images: dict = {}
        self.skipped: list = []
        self.work = {"rays": 0, "references": 0, "variants": 0}
        self._truth: dict = {}

    # ------------------------------------------------------------------ shared pieces
    def other_transfers(self):
        """Transfers of the objects that are not refined: computed once per scene, and cached on disk
        (``cfg.cache_dir/transfer``, :mod:`harness.cache`) across runs."""
        if self._others is None:
            from harness.cache import transfer_key
            from prt.pipeline import object_transfer
            from prt.transfer.context import occluders

            cache = self._transfer_cache()
            caster = None
            self._others = {}
            for i in range(len(self.scene.objects)):
                if i == self.index:
                    continue
                t = cache.get_transfer(transfer_key(self.scene, i, self.prt))
                if t is None:
                    if caster is None:
                        caster = occluders(self.scene)
                    t = object_transfer(self.scene, i, self.prt, caster=caster)
                    cache.put_transfer(transfer_key(self.scene, i, self.prt), t)
                    self.work["rays"] += t.rays
                    self.work["transfers"] = self.work.get("transfers", 0) + 1
                else:
                    self.work["cache_hits"] = self.work.get("cache_hits", 0) + 1
                self._others[i] = t
        return self._others

    def _transfer_cache(self):
        from harness.cache import TransferCache

        if getattr(self, "_tcache", None) is None:
            self._tcache = TransferCache(os.path.join(self.cfg.cache_dir, "transfer"))
        return self._tcache

    def reference(self, environment=None):
        """Mitsuba reference (cached on disk) for the scene under ``environment`` (default: its own).

        The scene's own environment gets ``cfg.spp`` and a noise estimate from a second seed; the
        robustness environments get ``cfg.spp // 4`` and no noise estimate (their rows compare
        methods with each other under the same reference)."""
        from harness.mitsuba.reference import reference_noise, render_reference

        env = environment or self.scene.environment
        key = env.key()
        if key not in self._refs:
            own = key == self.scene.environment.key()
            spp = self.cfg.spp if own else max(16, self.cfg.spp // 4)
            sc = dataclasses.replace(self.scene, environment=env)
            cache = os.path.join(self.cfg.cache_dir, "reference")
            ref = render_reference(sc, spp, self.cfg.seed, cache)
            self.work["references"] += 0 if ref.cached else 1
            noise = reference_noise(sc, spp, self.cfg.seed, cache_dir=cache, reference=ref) if own else float("nan")
            self._refs[key] = (ref, noise)
        return self._refs[key]

    def variant(self, method, criterion="-", vertices=None, lighting_env=None) -> Variant:
        """The receiver meshed uniformly (``vertices`` = N^2 for a grid) or adaptively with ``criterion``
        to exactly ``vertices`` (memoised)."""
        from prt.refine.adaptive import refine_scene
        from prt.refine.config import RefineConfig

        env = lighting_env or self.scene.environment
        key = (method, criterion, int(vertices), env.key() if criterion == "lighting" else None)
        if key in self._variants:
            return self._variants[key]
        others = self.other_transfers()
        rc = RefineConfig(method=method, criterion=criterion if method == "adaptive" else "paper",
                          vertices=int(vertices), alpha=self.cfg.alpha)
        from harness.cache import refined_key

        cache = self._transfer_cache()
        ckey = refined_key(self.scene, self.index, rc, self.prt, env)
        hit = cache.get_refined(ckey)
        if hit is not None:  # same mesh, transfer and stats as the run that stored it
            pos, faces, normals, T, stats = hit
            new_scene = self.scene.replace_object(
                self.index, self.scene.objects[self.index].with_mesh(pos, faces, normals))
            if rc.method == "uniform" and self.scene.objects[self.index].grid is not None:
                obj = dataclasses.replace(new_scene.objects[self.index],
                                          grid=(self.scene.objects[self.index].grid[0], math.isqrt(len(pos))))
                new_scene = new_scene.replace_object(self.index, obj)
            elif rc.method == "adaptive":
                new_scene = new_scene.replace_object(
                    self.index, dataclasses.replace(new_scene.objects[self.index], grid=None))
            self.work["cache_hits"] = self.work.get("cache_hits", 0) + 1
        else:
            light = self.ctx.lighting(env)
            res = refine_scene(self.scene, rc, self.prt, index=self.index, lighting=light)
            T, new_scene, stats = res.transfer, res.scene, dict(res.stats)
            stats.setdefault("total_s", res.transfer.seconds)
            r = res.scene.objects[self.index]
            cache.put_refined(ckey, positions=r.positions, faces=r.faces, normals=r.normals, transfer=T, stats=stats)
            self.work["rays"] += int(stats.get("rays", res.transfer.rays))
            self.work["variants"] += 1
        transfers = [others[i] if i != self.index else T for i in range(len(self.scene.objects))]
        setting = f"{int(vertices)} vertices"
        v = Variant(method, criterion if method == "adaptive" else "-", setting, new_scene, transfers, stats)
        self._variants[key] = v
        return v

    def pixel_truth(self, environment=None):
        """PRT at each pixel-centre hit point on the receiver (the limit of an infinitely fine mesh):
        ``(hits, sel (H*W,) bool receiver pixels, (n_sel, 3) radiance)``. The per-pixel transfer is
        lighting-independent: computed once, relit under each environment."""
        from harness.evaluation.agreement import pixel_hits
        from prt.relight.product import relight
        from prt.transfer.context import occluders
        from prt.transfer.precompute import compute_transfer

        if getattr(self, "_pixel_T", None) is None:
            hits = pixel_hits(self.scene, 1, self.cfg.seed)
            sel = hits["geom"] == self.index
            T = compute_transfer(hits["position"][sel], hits["normal"][sel], self.ctx,
                                 caster=occluders(self.scene))
            self.work["rays"] += T.rays
            self._pixel_T = (hits, sel, T)
        hits, sel, T = self._pixel_T
        env = environment or self.scene.environment
        key = env.key()
        if key not in self._truth:
            light = self.ctx.lighting(env)
            self._truth[key] = relight(T, light.kept, self.scene.objects[self.index].albedo).astype(np.float64)
        return hits, sel, self._truth[key]

    def mesh_error(self, v: Variant, colors, environment=None) -> tuple[float, float]:
        """RMSE and relative RMSE of the mesh's interpolated PRT against per-pixel PRT, receiver pixels."""
        from harness.evaluation.agreement import mesh_at_hits, pixel_hits

        _, sel0, truth = self.pixel_truth(environment)
        hits = pixel_hits(v.scene, 1, self.cfg.seed)
        mine = mesh_at_hits(v.scene, colors, hits)
        both = sel0 & (hits["geom"] == self.index)
        if not both.any():
            return float("nan"), float("nan")
        full = np.zeros_like(mine)
        full[sel0] = truth
        d = mine[both] - full[both]
        r = float(np.sqrt(np.mean(d * d)))
        return r, r / float(np.mean(full[both]))

    def evaluate(self, v: Variant, experiment: str, environment=None, name=None, keep_image=False) -> dict:
        """Relight and render ``v`` under ``environment``; metrics against the reference; one CSV row."""
        from harness.evaluation import metrics
        from prt.pipeline import vertex_colors
        from prt.render.raster import render

        env = environment or self.scene.environment
        ref, noise = self.reference(env)
        light = self.ctx.lighting(env)
        scene = dataclasses.replace(v.scene, environment=env)
        best = math.inf
        for _ in range(3):
            t0 = time.perf_counter()
            colors = vertex_colors(scene, v.transfers, light.kept)
            best = min(best, time.perf_counter() - t0)
        t0 = time.perf_counter()
        rr = render(scene, colors, spp_side=self.prt.spp_side, seed=self.cfg.seed)
        render_s = time.perf_counter() - t0
        mask = (rr.coverage >= 1.0) & ref.mask
        m = metrics.all_metrics(rr.image, ref.image, mask, metrics.exposure_from(ref.image, mask))
        rmask = mask & (rr.object_id == self.index) & (ref.aov["shape_index"] == self.index)
        receiver_rmse = metrics.rmse(rr.image, ref.image, rmask) if rmask.any() else float("nan")
        mesh_rmse, mesh_rel = self.mesh_error(v, colors, env)
        rec = v.receiver
        row = {"scene": self.scene.name, "experiment": experiment, "method": v.method, "criterion": v.criterion,
               "setting": v.setting, "environment": env.name, "vertices": rec.n_vertices,
               "triangles": len(rec.faces), "data_bytes": v.transfers[self.index].nbytes,
               "rmse": m["rmse"], "rel_rmse": m["rel_rmse"], "ssim": m["ssim"], "flip": m["flip"],
               "mesh_rmse": mesh_rmse, "mesh_rel_rmse": mesh_rel, "receiver_rmse": receiver_rmse,
               "precompute_s": float(v.stats.get("total_s", 0.0)), "relight_ms": 1e3 * best, "render_s": render_s,
               "reference_spp": ref.spp, "rays": int(v.stats.get("rays", 0)),
               "passes": v.stats.get("passes", ""), "min_angle_deg": v.stats.get("min_angle_deg", "")}
        self.rows.append(row)
        if keep_image:
            self.images[name or f"{experiment}-{v.method}-{v.criterion}-{rec.n_vertices}"] = (rr, v, mask, ref)
        return row


def run_scene(scene, cfg: ReproduceConfig, progress=None) -> SceneRun:
    """All requested experiments on one scene."""
    cfg = cfg.resolved()
    run = SceneRun(scene, cfg)
    exps = set(cfg.list("experiments"))
    criteria = cfg.list("criteria")
    grid = run.scene.objects[run.index].grid is not None
    n41 = PAPER_EQUAL_COUNT_SIDE ** 2
    n101 = PAPER_UNIFORM_HQ_SIDE ** 2
    step = (lambda s: progress.set_postfix_str(s)) if progress is not None else (lambda s: None)
    if not grid:
        run.skipped.append("uniform N x N meshes need a grid receiver: uniform uses midpoint levels instead")

    run.reference()
    if "fig2" in exps:
        step("fig2")
        run.evaluate(run.variant("uniform", "-", n41), "fig2", keep_image=True, name="fig2-uniform")
        for c in criteria:
            run.evaluate(run.variant("adaptive", c, n41), "fig2", keep_image=True, name=f"fig2-adaptive-{c}")
    if "fig3" in exps:
        step("fig3")
        u = run.evaluate(run.variant("uniform", "-", n101), "fig3", keep_image=True, name="fig3-uniform")
        run.fig3 = {"uniform": u, "search": {}}
        for c in criteria:
            for metric in ("rmse", "mesh_rmse"):
                # search from the adaptive base mesh (RefineConfig.base_vertices^2) up to 10,201
                lo = _base_vertex_count(run)
                n, trail = _search_equal_quality(run, c, target=u[metric], metric=metric, lo=lo, hi=n101)
                run.fig3["search"][(c, metric)] = (n, trail)
                if n is not None and metric in ("rmse", "mesh_rmse"):
                    tag = "" if metric == "rmse" else "-mesh"
                    v = run.variant("adaptive", c, n)
                    v = dataclasses.replace(v, setting=f"{v.setting}, equal {metric}")
                    run.evaluate(v, "fig3", keep_image=True, name=f"fig3-adaptive-{c}{tag}")
    if "sweep" in exps:
        step("sweep")
        for s in (int(x) for x in cfg.list("sweep_sides")):
            run.evaluate(run.variant("uniform", "-", s * s), "sweep")
            for c in criteria:
                run.evaluate(run.variant("adaptive", c, s * s), "sweep")
    if "mitsuba_time" in exps:
        step("mitsuba time")
        run.mitsuba_curve = mitsuba_error_vs_time(run, [int(x) for x in cfg.list("spp_sweep")])
    if "robustness" in exps:
        step("robustness")
        envs = list(getattr(run.scene, "extra_environments", []) or [])
        base = run.scene.environment
        if not envs:
            for deg in (90.0, 180.0):
                envs.append(dataclasses.replace(base, rotate_y=base.rotate_y + deg, name=f"{base.name} rotated {deg:g}"))
        for env in envs:
            run.evaluate(run.variant("uniform", "-", n41), "robustness", environment=env)
            for c in criteria:
                # refined under the scene's own environment, evaluated under another one
                run.evaluate(run.variant("adaptive", c, n41), "robustness", environment=env)
            if "lighting" in criteria:
                v = run.variant("adaptive", "lighting", n41, lighting_env=env)
                v2 = dataclasses.replace(v, setting=v.setting + " (refined under this environment)")
                run.evaluate(v2, "robustness", environment=env)
    return run


def mitsuba_error_vs_time(run: SceneRun, spps) -> list:
    """Mitsuba's own error against its render time: renders at each spp (fresh seed, not cached)
    compared with the scene's high-spp reference. Returns ``[{spp, seconds, rmse, rel_rmse, ssim}]``."""
    from harness.evaluation import metrics
    from harness.mitsuba.reference import render_image

    ref, _ = run.reference()
    mask = ref.mask
    out = []
    for spp in spps:
        img, seconds, _, _ = render_image(run.scene, spp, run.cfg.seed + 7919, cache_dir=None)
        m = metrics.all_metrics(img, ref.image, mask, metrics.exposure_from(ref.image, mask))
        out.append({"spp": spp, "seconds": seconds, **m})
        run.rows.append({"scene": run.scene.name, "experiment": "mitsuba_time", "method": "mitsuba",
                         "criterion": "-", "setting": f"{spp} spp", "environment": run.scene.environment.name,
                         "vertices": "", "triangles": "", "data_bytes": "", "rmse": m["rmse"],
                         "rel_rmse": m["rel_rmse"], "ssim": m["ssim"], "flip": m["flip"], "precompute_s": "",
                         "relight_ms": "", "render_s": seconds, "reference_spp": ref.spp, "rays": "",
                         "passes": "", "min_angle_deg": ""})
    return out
