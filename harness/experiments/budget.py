"""Memory of ``reproduce-paper`` before it starts (issue 15): every receiver mesh the experiments
build is kept (:class:`harness.experiments.run.SceneRun` memoises its variants, and every scene's run
is kept until the report is written), so the peak is the sum of their transfers plus the largest
transient (one precompute, relight, render, cube projection). Arithmetic from :mod:`prt.memory`."""
from __future__ import annotations

import inspect
import math

from harness.experiments.claims import PAPER_EQUAL_COUNT_SIDE, PAPER_UNIFORM_HQ_SIDE


def search_vertices(lo: int, hi: int, max_evals: int | None = None) -> int:
    """Expected sum of the distinct vertex counts that the two Fig. 3 bisections of one criterion (on
    ``rmse`` and on ``mesh_rmse``, :func:`harness.experiments.search._search_equal_quality`) evaluate
    strictly between their ends ``lo`` and ``hi``: the mean over every outcome of their comparisons,
    taken as equally likely (441 .. 10,201: 23,433; the worst outcome 43,193; the default scene at
    R = 32 evaluated 15,341 and 6,000)."""
    from harness.experiments.search import _search_equal_quality

    if max_evals is None:
        max_evals = inspect.signature(_search_equal_quality).parameters["max_evals"].default

    def paths(lo, hi, k):
        if k == 0 or hi - lo <= max(8, lo // 50):
            return [()]
        mid = int(round(math.sqrt(lo * hi)))
        return [(mid, *p) for p in paths(lo, mid, k - 1) + paths(mid, hi, k - 1)]

    ps = [set(p) for p in paths(int(lo), int(hi), int(max_evals))]
    return int(round(sum(sum(a | b) for a in ps for b in ps) / len(ps) ** 2))


def receiver_pixels(scene, width: int) -> int:
    """Pixels of a ``width x width`` view (as :class:`SceneRun` resizes the camera) that see the
    receiver, from one ray per pixel of a view at most 64 wide (scaled up): the per-pixel transfer's rows."""
    import numpy as np

    from prt.geometry.raytrace import RayCaster
    from prt.render.camera import primary_rays

    w = min(int(width), 64)
    o, d = primary_rays(scene.camera.resized(w, w), 1, 0, jitter=False)[:2]
    frac = float(np.mean(RayCaster(scene.meshes(), threads=1).intersect(o, d)["geom"] == scene.receiver_index()))
    return int(math.ceil(frac * int(width) ** 2))


def receiver_variants(scene, cfg) -> dict:
    """``{variant key: receiver vertices}`` of every mesh :func:`harness.experiments.run.run_scene`
    builds for ``scene`` with the resolved ``cfg``, keyed as :meth:`SceneRun.variant` memoises them,
    plus ``("search", criterion)`` entries for the Fig. 3 searches' meshes (:func:`search_vertices`)."""
    from prt.refine.config import RefineConfig

    exps = set(cfg.list("experiments"))
    crits = cfg.list("criteria")
    rec = scene.objects[scene.receiver_index()]
    base = RefineConfig().base_vertices ** 2 if rec.grid is not None else rec.n_vertices
    n41, n101 = PAPER_EQUAL_COUNT_SIDE ** 2, PAPER_UNIFORM_HQ_SIDE ** 2
    out = {}

    def add(method, n, c="-", env=None):
        out[(method, c, int(n), env)] = int(n)

    if "fig2" in exps or "robustness" in exps:
        add("uniform", n41)
        for c in crits:
            add("adaptive", n41, c)
    if "fig3" in exps:
        add("uniform", n101)
        for c in crits:
            add("adaptive", n101, c)
            add("adaptive", base, c)
            out[("search", c)] = search_vertices(base, n101)
    if "sweep" in exps:
        for s in (int(x) for x in cfg.list("sweep_sides")):
            add("uniform", s * s)
            for c in crits:
                add("adaptive", s * s, c)
    if "robustness" in exps and "lighting" in crits:
        envs = list(scene.extra_environments or []) or [None, None]  # two rotations of its own
        for i, env in enumerate(envs):
            key = env.key() if env is not None else f"rotated {i}"
            if key != scene.environment.key():
                add("adaptive", n41, "lighting", key)
    return out


def scene_estimate(scene, cfg, nnz=None):
    """``(held, transient)`` :class:`prt.memory.Estimate` of one scene's run (camera at
    ``cfg.width`` square, as :class:`SceneRun` resizes it). ``nnz``: non-zeros per vertex of each
    object (:class:`prt.memory.Sample`, :func:`prt.memory.sample_scene`), None for the dense bound."""
    from prt import memory
    from prt.config import PRTConfig
    from prt.memory import Estimate, Part

    prt = PRTConfig(R=cfg.R, k=cfg.k, seed=cfg.seed)
    R, W = int(cfg.R), int(cfg.width)
    per = [memory.Sample(float(memory.texels(R)))] * len(scene.objects) if nnz is None else list(nnz)
    r = scene.receiver_index()
    variants = receiver_variants(scene, cfg)
    pixels = receiver_pixels(scene, W)
    verts = sum(variants.values())
    largest = max((n for k, n in variants.items() if k[0] != "search"), default=0)
    held = [Part(f"{scene.name}: receiver meshes", int(memory.TRANSFER_HELD_FACTOR * memory.transfer_bytes(verts, per[r].nnz)),
                 f"{len(variants)} variants, {verts:,} vertices x {per[r].nnz:,.0f} non-zeros, with layouts"),
            Part(f"{scene.name}: other objects", int(memory.TRANSFER_HELD_FACTOR * sum(
                memory.transfer_bytes(o.n_vertices, per[i].nnz) for i, o in enumerate(scene.objects) if i != r))),
            Part(f"{scene.name}: per-pixel truth", int(memory.TRANSFER_HELD_FACTOR * memory.transfer_bytes(pixels, per[r].nnz)),
                 f"{pixels:,} pixels on the receiver"),
            Part(f"{scene.name}: meshes", (verts + sum(o.n_vertices for o in scene.objects)) * memory.MESH_BYTES_PER_VERTEX),
            Part(f"{scene.name}: references", 4 * memory.latlong_bytes(W, W) * (2 + len(scene.extra_environments or [])))]
    envs = [scene.environment, *(scene.extra_environments or [])]
    transient = [Part("largest precompute", int((memory.relight_peak_factor(per[r].sparse) - memory.TRANSFER_HELD_FACTOR + 1)
                                               * memory.transfer_bytes(largest, per[r].nnz)), f"{largest:,} vertices"),
                 Part("precompute scratch", memory.precompute_scratch_bytes(R, _threads())),
                 Part("render", memory.render_bytes(W, W, prt.spp_side)),
                 Part("Mitsuba reference", memory.reference_bytes(W, W)),
                 Part("cube projection", max(memory.projection_bytes(e.latlong.shape[1], R, prt.env_supersample)
                                             for e in envs))]
    return Estimate(tuple(held), tuple(per)), Estimate(tuple(transient))


def _threads() -> int:
    from prt.geometry.raytrace import default_threads

    return default_threads()


def check_reproduce_memory(scenes, cfg, max_memory=None):
    """Refuse (one line) a reproduction whose estimated peak exceeds ``--max-memory`` (default: the
    memory available): every scene's meshes are held until the report is written, plus the largest
    transient. The dense bound first (free); each scene's objects are sampled
    (:func:`prt.memory.sample_scene`) only when it is above the limit. Returns the estimate."""
    from prt import memory
    from prt.config import PRTConfig

    limit = memory.resolve_limit(max_memory)
    what, change = "reproduce-paper", "--sweep-sides, --width or --R (or run fewer --scene / --experiments)"

    def total(ests):
        held = memory.Estimate(tuple(p for h, _ in ests for p in h.parts))
        worst = max((t for _, t in ests), key=lambda t: t.total, default=memory.Estimate())
        return held + worst

    ests = [scene_estimate(s, cfg) for s in scenes]
    est = total(ests)
    if est.total <= limit[0]:
        return est
    prt = PRTConfig(R=cfg.R, k=cfg.k, seed=cfg.seed)
    ests = [scene_estimate(s, cfg, memory.sample_scene(s, prt)) for s in scenes]
    est = total(ests)
    memory.check(est, limit, what=what, change=change)
    return est
