"""The paper's experiments against Mitsuba ground truth (issues 4 and 12).

For each scene, with the budgets of its receiver (:mod:`harness.experiments.budgets`: the paper's grid
counts for a grid receiver, the receiver's own midpoint levels otherwise): Fig. 2 (equal vertex count),
Fig. 3 (equal quality against uniform high quality, the search of :mod:`harness.experiments.search`
on one static ladder), sweeps of error against vertex count, data size, precompute time and relight
time, Mitsuba's own error against render time, relighting (:mod:`harness.experiments.relighting`:
meshes refined for no lighting, one lighting or a family of lightings, judged by mesh error under held-out
lightings) and, on a curved receiver, Eq. 4's alpha.

Every mesh is evaluated once per environment (:meth:`SceneRun.evaluate` memoises by variant and
environment) and metrics.csv has one row per (experiment, method, criterion, setting, environment).

Columns (metrics.csv, :data:`harness.experiments.config.CSV_COLUMNS`):

* ``vertices``, ``triangles``, ``data_bytes``, ``kb_per_vertex``: of the refined receiver (the paper's
  counts are of the plane); ``scene_data_bytes``: every object's transfer together;
  ``data_bytes_lossy``, ``kb_per_vertex_lossy``, ``scene_data_bytes_lossy``: the same transfers
  re-sparsified at :data:`harness.experiments.datasize.LOSSY_REL_THRESHOLD` (same meshes);
  ``precompute_s``: the receiver's transfer precompute (refinement included); ``relight_ms``: the relight
  of every object (best of 3).
* Against Mitsuba, over :func:`comparison mask <harness.evaluation.metrics.comparison_mask>` pixels: ``rmse``, ``rel_rmse``,
  ``ssim``, ``flip``; ``receiver_rmse`` on the receiver's pixels (of those, the ones whose every renderer
  sample hits the receiver and whose centre hits it in Mitsuba); ``near_rmse`` / ``far_rmse`` on the
  receiver pixels near / far from the occluders (:mod:`harness.evaluation.regions`).
* Mesh error, the mesh's Gouraud-interpolated PRT against PRT evaluated at every pixel's own hit point
  (same cube map, same lighting terms) on the receiver's pixels, free of the reference's noise and of
  the cube-map resolution both share: ``mesh_rmse``, ``mesh_rel_rmse``, ``mesh_ssim``, ``mesh_flip``,
  ``near_mesh_rmse``, ``far_mesh_rmse``.
* PRT's floor: PRT with the transfer at every renderer sample (:meth:`SceneRun.floor_image`, the limit of
  an infinitely fine mesh) against Mitsuba on the same pixels as ``receiver_rmse`` (``floor_rmse``),
  ``near_rmse`` (``near_floor_rmse``), ``far_rmse`` (``far_floor_rmse``).
* The reference: ``reference_spp``, ``reference_rel_noise`` (relative RMSE of its own noise, from a second
  seed), ``reference_noise`` (the same, absolute: times the reference's masked mean),
  ``reference_converged`` ("yes"/"no", :data:`harness.mitsuba.reference.MAX_REFERENCE_REL_NOISE`),
  and each measure's tolerance from that noise (``rmse_tol``, ``ssim_tol``, ``flip_tol``,
  ``near_rmse_tol``, ``far_rmse_tol``: :func:`harness.experiments.judging.noise_tolerance`).
* The relighting experiment (:mod:`harness.experiments.relighting`; mesh error only, no Mitsuba reference
  per lighting, so the columns against Mitsuba are empty): ``rotation_deg``, the test lighting's rotation
  about +y in degrees relative to the scene's environment (empty for an alternate map); ``held_out``,
  which set the lighting is in for that row's mesh: ``own`` (the scene's environment), ``inside`` /
  ``outside`` the mesh's family window (the first family's for a mesh without one; ``inside`` are the
  rotations half-way between the family's members), ``alternate`` (one of the scene's alternate
  environments), ``member`` (a lighting the mesh was refined for) or ``other`` (another family's
  in-between rotation inside this mesh's window). Empty in the other experiments.
"""
from __future__ import annotations

import dataclasses
import math
import os
import time
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from harness.experiments.config import ReproduceConfig

#: seed offset of the second, independent reference render (as harness.mitsuba.reference.reference_noise)
SECOND_SEED_OFFSET = 1000003

#: Eq. 4's alpha values of the "alpha" experiment (issue 12: 0, the default, and two that weigh the
#: normal-angle term)
ALPHA_VALUES = (0.0, 1.0, 4.0)


@dataclass
class Variant:
    """One mesh of the receiver with its transfer: what every experiment evaluates."""

    method: str
    criterion: str
    setting: str
    scene: object
    transfers: list
    stats: dict = field(default_factory=dict)
    key: tuple = ()
    """the memo key of :meth:`SceneRun.variant` (what the mesh depends on): relabelled copies share it"""
    alpha: float | None = None
    """Eq. 4's alpha of an adaptive mesh (None for uniform)"""
    refined: tuple = ()
    """the objects this mesh refined (one budget; the receiver alone for uniform): what ``vertices`` and
    ``data_bytes`` count"""

    @property
    def receiver(self):
        return self.scene.objects[self.scene.receiver_index()]


class ReferenceCheck(NamedTuple):
    """A reference with its measured noise (issue 12, interface item 3)."""

    reference: object
    """harness.mitsuba.reference.ReferenceResult"""
    rel_noise: float
    """relative RMSE of its own Monte Carlo noise"""
    converged: bool
    """rel_noise within the stated bound"""


def is_curved(obj) -> bool:
    """True when the object's vertex normals are not all the same (Eq. 4's alpha term can act)."""
    n = np.asarray(obj.normals, np.float64)
    return bool(len(n)) and not np.allclose(n, n[0], atol=1e-9)


class SceneRun:
    """Everything computed for one scene, reused across experiments (transfers, lighting, references,
    evaluations)."""

    def __init__(self, scene, cfg: ReproduceConfig):
        from harness.evaluation.regions import near_region
        from harness.experiments.budgets import budgets_for
        from prt.config import PRTConfig
        from prt.refine.config import RefineConfig
        from prt.transfer.context import PrecomputeContext

        self.cfg = cfg
        self.scene = dataclasses.replace(scene, camera=scene.camera.resized(cfg.width, cfg.width))  # a copy
        self.prt = PRTConfig(R=cfg.R, k=cfg.k, seed=cfg.seed)
        self.ctx = PrecomputeContext.for_scene(self.scene, self.prt)
        self.index = scene.receiver_index()
        rec = self.scene.objects[self.index]
        sides = [int(x) for x in cfg.list("sweep_sides")] if cfg.sweep_sides else []
        self.budgets = budgets_for(rec, sweep_sides=sides, base_side=RefineConfig.base_vertices)
        self.region = near_region(self.scene, self.index)
        self.notes = [self.budgets.note, f"Fig. 2 regions: {self.region.definition}"]
        self._variants: dict = {}
        self._others = None
        self._refs: dict = {}
        self._evals: dict = {}
        self._row_at: dict = {}
        self._lossy: dict = {}
        self.rows: list = []
        self.images: dict = {}
        self.skipped: list = []
        self.work = {"rays": 0, "references": 0, "variants": 0}
        self._truth: dict = {}
        self._hits: dict = {}
        self._lights: dict = {}
        self._mesh_only: dict = {}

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

    def _spp(self, env) -> int:
        own = env.key() == self.scene.environment.key()
        return self.cfg.spp if own else max(16, self.cfg.spp // 4)

    def reference_check(self, environment=None) -> ReferenceCheck:
        """Mitsuba reference (cached on disk) for the scene under ``environment`` (default: its own),
        its measured relative noise (from a second seed) and whether it converged (noise at most
        :data:`harness.mitsuba.reference.MAX_REFERENCE_REL_NOISE`).

        The scene's own environment gets ``cfg.spp``; any other environment ``cfg.spp // 4``.

        The reference is :func:`harness.mitsuba.reference.converged_reference`: spp raised while the
        noise exceeds its bound, within its budget, and rendered in a rotated frame where the
        environment's brightest part sits on a pole of the map. :meth:`reference` returns the first two
        values (what harness/report reads)."""
        from harness.mitsuba.reference import converged_reference

        env = environment or self.scene.environment
        key = env.key()
        if key not in self._refs:
            sc = dataclasses.replace(self.scene, environment=env)
            c = converged_reference(sc, spp=self._spp(env), seed=self.cfg.seed,
                                    cache_dir=os.path.join(self.cfg.cache_dir, "reference"))
            self.work["references"] += 0 if c.reference.cached else 1
            self._refs[key] = ReferenceCheck(c.reference, float(c.rel_noise), bool(c.converged))
        return self._refs[key]

    @property
    def budget_note(self) -> str:
        """Where the scene's budgets come from (for the report)."""
        return self.budgets.note

    @property
    def regions_note(self) -> str:
        """How Fig. 2's near and far regions are defined (for the report)."""
        return f"Fig. 2 regions: {self.region.definition}"

    def release(self) -> None:
        """Drop what only the experiments needed once they are done: every mesh's transfer (the memo of
        variants, the other objects' transfers), the floor's per-sample and the per-pixel transfers,
        and the renders behind each row; keep what the claims and the report read (rows, the kept
        images with their meshes, references, notes). :func:`run_scene` calls it, so a reproduction
        holds one scene's transfers at a time (harness.experiments.memory_estimate)."""
        self._variants.clear()
        self._hits.clear()
        self._lights.clear()
        self._others = None
        self._floor_T = None
        self._pixel_T = None
        for e in self._evals.values():
            e.pop("rr", None)
        self.images = {k: (rr, dataclasses.replace(v, transfers=[]), mask, ref)
                       for k, (rr, v, mask, ref) in self.images.items()}

    def reference(self, environment=None):
        """``(ReferenceResult, rel_noise)`` of :meth:`reference_check` (what harness/report reads)."""
        ref, noise, _ = self.reference_check(environment)
        return ref, noise

    def second_reference(self, environment=None) -> np.ndarray:
        """The independent render the reference's noise is measured from (seed + :data:`SECOND_SEED_OFFSET`,
        same spp; a disk-cache hit after :meth:`reference_check`): ``(H, W, 3) float32``."""
        from harness.mitsuba.reference import render_image

        env = environment or self.scene.environment
        ref = self.reference_check(env).reference
        sc = dataclasses.replace(self.scene, environment=env)
        img, _, _, _ = render_image(sc, ref.spp, self.cfg.seed + SECOND_SEED_OFFSET,
                                    os.path.join(self.cfg.cache_dir, "reference"), frame=ref.frame)
        return img

    def variant(self, method, criterion="-", vertices=None, lighting_env=None, alpha=None, family=None,
                priority="auto", split="red_green") -> Variant:
        """The receiver meshed uniformly (``vertices`` = N^2 for a grid, a midpoint level's count
        otherwise) or adaptively with ``criterion`` to exactly ``vertices`` (memoised); ``alpha``: Eq. 4's
        constant (default ``cfg.alpha``; adaptive only); ``family``: the lighting family
        (:class:`prt.refine.config.Family`, default its defaults) of the family and midpoint criteria,
        over ``lighting_env`` (default the scene's environment); ``priority``: the face ranking; ``split``:
        red-green or edge splits (:attr:`prt.refine.config.RefineConfig.split`), or ``edge_flip``: edge splits, then
        :attr:`prt.refine.config.RefineConfig.flip`.
        Adaptive meshes refine every object with ``refine`` under one budget."""
        env = lighting_env or self.scene.environment
        a = float(self.cfg.alpha if alpha is None else alpha)
        rc = self.refine_config(method, criterion, vertices, a, family=family, priority=priority, split=split)
        prior = rc.method == "adaptive" and rc.criterion in ("lighting", "family", "midpoint")
        key = (method, criterion, int(vertices), env.key() if prior else None,
               a if method == "adaptive" else None,
               (rc.family, rc.priority) if method == "adaptive" else None)
        if method == "adaptive" and rc.split != "red_green":
            key = key + ((rc.split, "flip") if rc.flip else (rc.split,))
        if key in self._variants:
            return self._variants[key]
        others = self.other_transfers()
        new_scene, got, stats = self.refined_mesh(rc, env)
        transfers = [got[i] if i in got else others[i] for i in range(len(self.scene.objects))]
        setting = f"{int(vertices)} vertices"
        v = Variant(method, criterion if method == "adaptive" else "-", setting, new_scene, transfers, stats,
                    key=key, alpha=a if method == "adaptive" else None, refined=tuple(sorted(got)))
        self._variants[key] = v
        return v

    def refine_config(self, method, criterion, vertices, alpha, *, family=None, priority="auto", split="red_green"):
        """The :class:`prt.refine.config.RefineConfig` of :meth:`variant`'s mesh (what its cache key hashes)."""
        from prt.refine.config import Family, RefineConfig

        fam = (family or Family()) if method == "adaptive" and criterion in ("family", "midpoint") else Family()
        flip = method == "adaptive" and split == "edge_flip"  # the relighting experiment's edge splits with flips
        return RefineConfig(method=method, criterion=criterion if method == "adaptive" else "paper",
                            vertices=int(vertices), alpha=float(alpha), family=fam, priority=priority,
                            split=("edge" if flip else split) if method == "adaptive" else "red_green", flip=flip)

    def refined_mesh(self, rc, env):
        """The mesh of ``rc`` (lighting ``env`` for the lighting, family and midpoint criteria), from the disk
        cache (:func:`harness.cache.refined_key`, one entry per refined object) or computed and stored there:
        ``(scene, {object index: Transfer} of every refined object, stats)``. Needs no other object's
        transfer (a sweep runs it as a task of its own: harness/sweep)."""
        from harness.cache import refined_key
        from prt.refine.adaptive import refine_scene

        refined = tuple(self.scene.refined_indices()) if rc.method == "adaptive" else (self.index,)
        cache = self._transfer_cache()
        ckey = refined_key(self.scene, self.index, rc, self.prt, env)
        ckeys = [ckey] + [f"{ckey}-{j}" for j in range(1, len(refined))]  # one entry per refined object
        hits = [cache.get_refined(k) for k in ckeys]
        got = {}
        if all(h is not None for h in hits):  # same meshes, transfers and stats as the run that stored them
            new_scene = self.scene
            for i, (pos, faces, normals, T, st) in zip(refined, hits):
                obj = self.scene.objects[i].with_mesh(pos, faces, normals)
                if rc.method == "uniform" and obj.grid is not None:
                    obj = dataclasses.replace(obj, grid=(obj.grid[0], math.isqrt(len(pos))))
                else:
                    obj = dataclasses.replace(obj, grid=None)
                new_scene = new_scene.replace_object(i, obj)
                got[i] = T
            stats = hits[0][4]
            self.work["cache_hits"] = self.work.get("cache_hits", 0) + 1
        else:
            light = self.ctx.lighting(env)
            base = dataclasses.replace(self.scene, environment=env)
            res = refine_scene(base, rc, self.prt, index=None if rc.method == "adaptive" else self.index,
                               lighting=light)
            new_scene, stats = res.scene, dict(res.stats)
            stats.setdefault("total_s", res.transfer.seconds)
            for j, (i, T) in enumerate(zip(res.indices, res.transfers)):
                r = res.scene.objects[i]
                cache.put_refined(ckeys[j], positions=r.positions, faces=r.faces, normals=r.normals, transfer=T,
                                  stats=stats)
                got[i] = T
            new_scene = dataclasses.replace(new_scene, environment=self.scene.environment)
            self.work["rays"] += int(stats.get("rays", res.transfer.rays))
            self.work["variants"] += 1
        return new_scene, got, stats

    def lighting_of(self, environment):
        """``self.ctx.lighting(environment)`` held by the run (prt's own memo keeps 16 lightings; the
        relighting experiment needs ~25-45 at once)."""
        key = environment.key()
        if key not in self._lights:
            self._lights[key] = self.ctx.lighting(environment)
        return self._lights[key]

    def lightings_of(self, environments) -> list:
        """:meth:`lighting_of` of each of ``environments``, the ones not held yet projected together
        (``self.ctx.lightings``: the rotations of one map in one pass, the same bits as one call each)."""
        todo = {e.key(): e for e in environments if e.key() not in self._lights}
        if todo:
            for k, light in zip(todo, self.ctx.lightings(list(todo.values()))):
                self._lights[k] = light
        return [self._lights[e.key()] for e in environments]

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
            light = self.lighting_of(env)
            self._truth[key] = relight(T, light.kept, self.scene.objects[self.index].albedo).astype(np.float64)
        return hits, sel, self._truth[key]

    def floor_image(self, environment=None):
        """PRT's floor as an image: the transfer computed at every one of the renderer's own jittered
        samples on the receiver (``prt_cfg.spp_side``^2 a pixel, the primary rays of the PRT render),
        relit under ``environment`` and box filtered like the render. Returns ``(image (H, W, 3)
        float64, full (H, W) bool)``: ``full`` marks the pixels whose every sample hits the receiver (the
        image is defined there). The transfer is lighting-independent: computed once.

        Not :meth:`pixel_truth` (one ray through each pixel centre): against Mitsuba's box-filtered
        pixels a centre sample aliases at every shadow edge (quick default scene, uniform 101 x 101
        receiver pixels: centre samples 0.165 RMSE, box-filtered samples 0.120, the mesh render 0.108)."""
        from harness.evaluation.agreement import pixel_hits
        from prt.relight.product import relight
        from prt.transfer.context import occluders
        from prt.transfer.precompute import compute_transfer

        S = int(self.prt.spp_side) ** 2
        H, W = self.scene.camera.height, self.scene.camera.width
        if getattr(self, "_floor_T", None) is None:
            hits = pixel_hits(self.scene, self.prt.spp_side, self.cfg.seed)
            sel = hits["geom"] == self.index
            T = compute_transfer(hits["position"][sel], hits["normal"][sel], self.ctx,
                                 caster=occluders(self.scene))
            self.work["rays"] += T.rays
            self._floor_T = (sel, T)
            self._floor_img = {}
        sel, T = self._floor_T
        env = environment or self.scene.environment
        if env.key() not in self._floor_img:
            light = self.ctx.lighting(env)
            samples = np.zeros((len(sel), 3))
            samples[sel] = relight(T, light.kept, self.scene.objects[self.index].albedo)
            img = samples.reshape(H, W, S, 3).mean(axis=2)
            self._floor_img[env.key()] = (img, sel.reshape(H, W, S).all(axis=2))
        return self._floor_img[env.key()]

    def near_pixels(self) -> np.ndarray:
        """``(H*W,) bool``: receiver pixels (pixel-centre hits of the scene's own receiver) whose hit
        point is near an occluder (:func:`harness.evaluation.regions.near_mask`); computed once."""
        from harness.evaluation.regions import near_mask

        if getattr(self, "_near_px", None) is None:
            hits, sel, _ = self.pixel_truth()
            near = np.zeros(len(sel), bool)
            near[sel] = near_mask(hits["position"][sel], self.region)
            self._near_px = near
        return self._near_px

    def mesh_error(self, v: Variant, colors, environment=None, base_image=None) -> dict:
        """The mesh's interpolated PRT against per-pixel PRT on the receiver's pixels:
        ``{mesh_rmse, mesh_rel_rmse, mesh_ssim, mesh_flip, near_mesh_rmse, far_mesh_rmse}`` (NaN where a
        region has no pixel). SSIM and FLIP compare two images that agree off the receiver's pixels
        (both ``base_image (H, W, 3)`` there, default 0)."""
        from harness.evaluation import metrics

        nan = float("nan")
        rm, mine, full, both = self._mesh_rmse(v, colors, environment)
        out = dict(mesh_ssim=nan, mesh_flip=nan, **rm)
        if not both.any():
            return out
        H, W = self.scene.camera.height, self.scene.camera.width
        base = np.zeros((H * W, 3)) if base_image is None else np.asarray(base_image, np.float64).reshape(-1, 3)
        a, b = base.copy(), base.copy()
        a[both], b[both] = mine[both], full[both]
        a, b, m2 = a.reshape(H, W, 3), b.reshape(H, W, 3), both.reshape(H, W)
        if min(H, W) >= 7:
            out["mesh_ssim"] = metrics.ssim(a, b, m2, metrics.exposure_from(b, m2))
        f = metrics.flip(a, b, m2)
        out["mesh_flip"] = nan if f is None else f
        return out

    def _mesh_hits(self, v: Variant) -> dict:
        """The pixel-centre hits of ``v``'s scene (``geom, prim (H*W,) int32``, ``u, v (H*W,) float64``:
        what :func:`harness.evaluation.agreement.mesh_at_hits` reads), memoised per variant."""
        from harness.evaluation.agreement import pixel_hits

        if not v.key:  # not made by :meth:`variant`: nothing to memoise it by
            return pixel_hits(v.scene, 1, self.cfg.seed)
        if v.key not in self._hits:
            h = pixel_hits(v.scene, 1, self.cfg.seed)
            self._hits[v.key] = {k: h[k] for k in ("geom", "prim", "u", "v")}
        return self._hits[v.key]

    def _mesh_rmse(self, v: Variant, colors, environment=None) -> tuple:
        """``({mesh_rmse, mesh_rel_rmse, near_mesh_rmse, far_mesh_rmse}, mine (H*W, 3), truth (H*W, 3),
        both (H*W,) bool)``: the RMSE part of :meth:`mesh_error` (NaN where a region has no pixel); ``mine``
        the mesh's interpolated colours at the pixel centres, ``truth`` per-pixel PRT there (0 off the
        receiver), ``both`` the pixels on the receiver in the scene and in ``v``'s mesh."""
        from harness.evaluation.agreement import mesh_at_hits

        nan = float("nan")
        _, sel0, truth = self.pixel_truth(environment)
        hits = self._mesh_hits(v)
        mine = mesh_at_hits(v.scene, colors, hits)
        both = sel0 & (hits["geom"] == self.index)
        out = dict(mesh_rmse=nan, mesh_rel_rmse=nan, near_mesh_rmse=nan, far_mesh_rmse=nan)
        full = np.zeros_like(mine)
        full[sel0] = truth
        if not both.any():
            return out, mine, full, both
        d2 = ((mine - full) ** 2).mean(axis=1)
        r = float(np.sqrt(d2[both].mean()))
        out.update(mesh_rmse=r, mesh_rel_rmse=r / float(np.mean(full[both])))
        near = self.near_pixels()
        for name, m in (("near_mesh_rmse", both & near), ("far_mesh_rmse", both & ~near)):
            if m.any():
                out[name] = float(np.sqrt(d2[m].mean()))
        return out, mine, full, both

    def mesh_rmse_under(self, v: Variant, environment) -> dict:
        """Mesh error only (no render, no Mitsuba): ``{mesh_rmse, mesh_rel_rmse, near_mesh_rmse,
        far_mesh_rmse}`` of ``v`` relit under ``environment``, as :meth:`mesh_error` measures them (the same
        numbers for the same colours: the receiver's vertex colours ``relight(T, L.kept, albedo)``, the
        other objects' are not needed on the receiver's pixels). Memoised per (variant, environment);
        the mesh's hits are cached per variant, per-pixel PRT per environment (:meth:`pixel_truth`)."""
        from prt.relight.product import relight

        mkey = (v.key, environment.key())
        if mkey not in self._mesh_only:
            light = self.lighting_of(environment)
            rec = v.receiver
            colors = [np.zeros((o.n_vertices, 3), np.float32) for o in v.scene.objects]
            colors[self.index] = relight(v.transfers[self.index], light.kept, rec.albedo)
            self._mesh_only[mkey] = self._mesh_rmse(v, colors, environment)[0]
        return dict(self._mesh_only[mkey])

    def lossy_bytes(self, v: Variant) -> tuple:
        """``(refined objects' bytes, every object's bytes)`` of ``v``'s transfers re-sparsified at
        :data:`harness.experiments.datasize.LOSSY_REL_THRESHOLD` (memoised per transfer)."""
        from harness.experiments.datasize import lossy_nbytes

        sizes = []
        counted = v.refined or (self.index,)
        for i, t in enumerate(v.transfers):
            k = ("other", i) if i not in counted else ("refined", i, v.key)
            if k not in self._lossy:
                self._lossy[k] = lossy_nbytes(t)
            sizes.append(self._lossy[k])
        return int(sum(sizes[i] for i in counted)), int(sum(sizes))

    def _measure(self, v: Variant, env) -> dict:
        """Everything measured of ``v`` under ``env`` (no labels), memoised by (variant, environment):
        ``{"metrics": {...}, "rr", "mask", "ref"}``."""
        from harness.evaluation import metrics
        from harness.experiments.judging import noise_tolerance
        from prt.pipeline import vertex_colors
        from prt.render.raster import render

        mkey = (v.key, env.key())
        if mkey in self._evals:
            return self._evals[mkey]
        ref, noise, converged = self.reference_check(env)
        ref_b = self.second_reference(env)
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
        mask = metrics.comparison_mask(rr, ref)
        m = metrics.all_metrics(rr.image, ref.image, mask, metrics.exposure_from(ref.image, mask))
        mb = metrics.all_metrics(rr.image, ref_b, mask, metrics.exposure_from(ref_b, mask))
        nan = float("nan")
        floor_img, full = self.floor_image(env)
        H, W = mask.shape
        # the receiver's pixels: every renderer sample on it, its pixel centre on it in Mitsuba too
        rmask = mask & full & (rr.object_id == self.index) & (ref.aov["shape_index"] == self.index)
        near = self.near_pixels().reshape(H, W)
        x = {}
        for pre, pm in (("receiver_", rmask), ("near_", rmask & near), ("far_", rmask & ~near)):
            a = metrics.rmse(rr.image, ref.image, pm) if pm.any() else nan
            b = metrics.rmse(rr.image, ref_b, pm) if pm.any() else nan
            x[pre + "rmse"], x[pre + "tol"] = a, noise_tolerance(a, b)
            x[pre + "floor"] = metrics.rmse(floor_img, ref.image, pm) if pm.any() else nan
        me = self.mesh_error(v, colors, env, base_image=rr.image)
        lossy, scene_lossy = self.lossy_bytes(v)
        ref_mean = float(np.asarray(ref.image, np.float64)[ref.mask].mean()) if ref.mask.any() else nan
        counted = v.refined or (self.index,)  # every refined object (the suite scenes: the receiver alone)
        n_vert = sum(v.scene.objects[i].n_vertices for i in counted)
        out = {"vertices": n_vert, "triangles": sum(len(v.scene.objects[i].faces) for i in counted),
               "data_bytes": sum(v.transfers[i].nbytes for i in counted),
               "rmse": m["rmse"], "rel_rmse": m["rel_rmse"], "ssim": m["ssim"], "flip": m["flip"],
               "mesh_rmse": me["mesh_rmse"], "mesh_rel_rmse": me["mesh_rel_rmse"],
               "receiver_rmse": x["receiver_rmse"],
               "precompute_s": float(v.stats.get("total_s", 0.0)), "relight_ms": 1e3 * best, "render_s": render_s,
               "reference_spp": ref.spp, "rays": int(v.stats.get("rays", 0)),
               "passes": v.stats.get("passes", ""), "min_angle_deg": v.stats.get("min_angle_deg", ""),
               "alpha": "" if v.alpha is None else v.alpha,
               "mesh_ssim": me["mesh_ssim"], "mesh_flip": me["mesh_flip"],
               "kb_per_vertex": sum(v.transfers[i].nbytes for i in counted) / n_vert / 1e3,
               "scene_data_bytes": int(sum(t.nbytes for t in v.transfers)),
               "data_bytes_lossy": lossy, "kb_per_vertex_lossy": lossy / n_vert / 1e3,
               "scene_data_bytes_lossy": scene_lossy,
               "floor_rmse": x["receiver_floor"], "reference_rel_noise": noise,
               "reference_noise": noise * ref_mean, "reference_converged": "yes" if converged else "no",
               "near_mesh_rmse": me["near_mesh_rmse"], "far_mesh_rmse": me["far_mesh_rmse"],
               "near_rmse": x["near_rmse"], "far_rmse": x["far_rmse"],
               "near_floor_rmse": x["near_floor"], "far_floor_rmse": x["far_floor"],
               "rmse_tol": noise_tolerance(m["rmse"], mb["rmse"]), "ssim_tol": noise_tolerance(m["ssim"], mb["ssim"]),
               "flip_tol": noise_tolerance(m["flip"], mb["flip"]),
               "near_rmse_tol": x["near_tol"], "far_rmse_tol": x["far_tol"]}
        self._evals[mkey] = {"metrics": out, "rr": rr, "mask": mask, "ref": ref}
        return self._evals[mkey]

    def evaluate(self, v: Variant, experiment: str, environment=None, name=None, keep_image=False) -> dict:
        """Relight and render ``v`` under ``environment``; metrics against the reference; its CSV row.

        Each (variant, environment) is measured once (:meth:`_measure`); each (experiment, method,
        criterion, setting, environment) is one row of :attr:`rows`: asked again, the same row is
        returned and nothing is appended."""
        env = environment or self.scene.environment
        e = self._measure(v, env)
        rkey = (experiment, v.method, v.criterion, v.setting, env.name)
        row = self._row_at.get(rkey)
        if row is None:
            row = {"scene": self.scene.name, "experiment": experiment, "method": v.method, "criterion": v.criterion,
                   "setting": v.setting, "environment": env.name, **e["metrics"]}
            self._row_at[rkey] = row
            self.rows.append(row)
        if keep_image:
            rec = v.receiver
            self.images[name or f"{experiment}-{v.method}-{v.criterion}-{rec.n_vertices}"] = \
                (e["rr"], v, e["mask"], e["ref"])
        return row


def _relabel(v: Variant, setting: str) -> Variant:
    return dataclasses.replace(v, setting=setting)


def run_scene(scene, cfg: ReproduceConfig, progress=None) -> SceneRun:
    """All requested experiments on one scene. Its cached jobs (references, transfers, meshes) are listed
    for sweeps by :func:`harness.experiments.plan.planned_jobs`: an experiment added here adds its jobs there."""
    from harness.experiments.judging import JUDGED_BY
    from harness.experiments.search import search_run

    cfg = cfg.resolved()
    run = SceneRun(scene, cfg)
    exps = set(cfg.list("experiments"))
    criteria = cfg.list("criteria")
    b = run.budgets
    step = (lambda s: progress.set_postfix_str(s)) if progress is not None else (lambda s: None)
    curved = is_curved(run.scene.objects[run.index])

    run.reference_check()
    if "fig2" in exps:
        step("fig2")
        run.evaluate(run.variant("uniform", "-", b.equal_count), "fig2", keep_image=True, name="fig2-uniform")
        for c in criteria:
            run.evaluate(run.variant("adaptive", c, b.equal_count), "fig2", keep_image=True, name=f"fig2-adaptive-{c}")
    if "alpha" in exps or "fig2" in exps:
        if curved:
            step("alpha")
            for c in criteria:
                for a in ALPHA_VALUES:
                    v = run.variant("adaptive", c, b.equal_count, alpha=a)
                    run.evaluate(_relabel(v, f"alpha={a:g}"), "alpha")
        elif "alpha" in exps:
            run.skipped.append("alpha: the receiver is flat (one normal), so Eq. 4's alpha term changes nothing")
    if "fig3" in exps:
        step("fig3")
        u = run.evaluate(run.variant("uniform", "-", b.high_quality), "fig3", keep_image=True, name="fig3-uniform")
        run.fig3 = {"uniform": u, "search": {}, "ladder": b.search, "target": b.high_quality_label}
        for c in criteria:
            for jb in JUDGED_BY:
                res = search_run(run, c, target_row=u, judged_by=jb, ladder=b.search)
                run.fig3["search"][(c, jb)] = res
                if res.found is not None:
                    tag = "" if jb == JUDGED_BY[0] else "-mesh"
                    v = run.variant("adaptive", c, res.found)
                    run.evaluate(_relabel(v, f"{v.setting}, equal quality ({jb})"), "fig3", keep_image=True,
                                 name=f"fig3-adaptive-{c}{tag}")
    if "sweep" in exps:
        step("sweep")
        for n in b.sweep:
            run.evaluate(run.variant("uniform", "-", n), "sweep")
            for c in criteria:
                if n >= b.base:
                    run.evaluate(run.variant("adaptive", c, n), "sweep")
    if "mitsuba_time" in exps:
        step("mitsuba time")
        run.mitsuba_curve = mitsuba_error_vs_time(run, [int(x) for x in cfg.list("spp_sweep")])
    if "relighting" in exps:
        from harness.experiments.relighting import parse_families, parse_splits, run_relighting

        step("relighting")
        rows, run.relighting = run_relighting(run, criteria, parse_families(cfg.families),
                                              splits=parse_splits(cfg.splits), step=step)
        run.rows.extend(rows)
    run.release()
    return run


def mitsuba_error_vs_time(run: SceneRun, spps) -> list:
    """Mitsuba's own error against its render time: renders at each spp (fresh seed, not cached)
    compared with the scene's high-spp reference. Returns ``[{spp, seconds, rmse, rel_rmse, ssim}]``."""
    from harness.evaluation import metrics
    from harness.mitsuba.reference import render_image

    ref = run.reference_check().reference
    mask = metrics.reference_mask(ref)
    out = []
    for spp in spps:
        img, seconds, _, _ = render_image(run.scene, spp, run.cfg.seed + 7919, cache_dir=None, frame=ref.frame)
        m = metrics.all_metrics(img, ref.image, mask, metrics.exposure_from(ref.image, mask))
        out.append({"spp": spp, "seconds": seconds, **m})
        run.rows.append({"scene": run.scene.name, "experiment": "mitsuba_time", "method": "mitsuba",
                         "criterion": "-", "setting": f"{spp} spp", "environment": run.scene.environment.name,
                         "vertices": "", "triangles": "", "data_bytes": "", "rmse": m["rmse"],
                         "rel_rmse": m["rel_rmse"], "ssim": m["ssim"], "flip": m["flip"], "precompute_s": "",
                         "relight_ms": "", "render_s": seconds, "reference_spp": ref.spp, "rays": "",
                         "passes": "", "min_angle_deg": ""})
    return out
