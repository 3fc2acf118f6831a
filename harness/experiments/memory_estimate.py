"""Memory of ``reproduce-paper`` before it starts (issue 15): while a scene runs, every receiver mesh
its experiments build is kept (:class:`harness.experiments.run.SceneRun` memoises its variants), with
the floor's per-sample transfer; when the scene is done :meth:`SceneRun.release` drops them, keeping
what the report reads. So the peak is the largest scene's held memory plus the largest transient (one
precompute, relight, render, cube projection), plus what earlier scenes keep for the report (their
images: small). Arithmetic from :mod:`prt.memory`."""
from __future__ import annotations

import math

#: bisection steps of the equal-quality search after its ladder (harness.experiments.search)
SEARCH_BISECTION_STEPS = 5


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
    builds for ``scene`` with the resolved ``cfg`` (:func:`harness.experiments.budgets.budgets_for`):
    Fig. 2's equal count, Fig. 3's high-quality uniform and its search ladder (plus
    :data:`SEARCH_BISECTION_STEPS` meshes between two rungs, counted at the upper rung's size as a
    bound), the sweeps, the relighting experiment's family meshes (one per family of ``cfg.families``),
    the alpha meshes."""
    from harness.experiments.budgets import budgets_for
    from harness.experiments.run import is_curved
    from prt.refine.config import RefineConfig

    exps = set(cfg.list("experiments"))
    crits = cfg.list("criteria")
    rec = scene.objects[scene.receiver_index()]
    b = budgets_for(rec, sweep_sides=cfg.list("sweep_sides"), base_side=RefineConfig().base_vertices)
    out = {}

    def add(method, n, c="-", env=None):
        out[(method, c, int(n), env)] = int(n)

    if "fig2" in exps or "relighting" in exps:
        add("uniform", b.equal_count)
        for c in crits:
            add("adaptive", b.equal_count, c)
    if "fig3" in exps:
        add("uniform", b.high_quality)
        for c in crits:
            for n in b.search:
                add("adaptive", n, c)
            out[("search", c)] = SEARCH_BISECTION_STEPS * int(b.high_quality)
    if "sweep" in exps:
        for n in b.sweep:
            add("uniform", n)
            for c in crits:
                add("adaptive", n, c)
    if "relighting" in exps:
        from harness.experiments.relighting import family_meshes, parse_families, parse_splits

        for _, _, _, label in family_meshes(crits, parse_families(cfg.families), parse_splits(cfg.splits)):
            add("adaptive", b.equal_count, label)
    if ("alpha" in exps or "fig2" in exps) and is_curved(rec):
        for a in (0.0, 1.0, 4.0):
            add("adaptive", b.equal_count, f"paper alpha={a:g}")
    return out


def relighting_bytes(scene, cfg) -> int:
    """Held by the relighting experiment beyond its meshes: per-pixel PRT per test lighting (float64 RGB
    of the receiver's pixel centres) and each mesh's pixel hits (24 bytes a pixel)."""
    from harness.experiments.relighting import lighting_set, parse_families

    if "relighting" not in cfg.list("experiments"):
        return 0
    fams = parse_families(cfg.families)
    n_light = len(lighting_set(scene, fams))
    n_mesh = 1 + len(cfg.list("criteria")) + len(fams)
    W = int(cfg.width)
    return int(n_light * receiver_pixels(scene, W) * 24 + n_mesh * W * W * 24)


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
    pixels = receiver_pixels(scene, W) * int(prt.spp_side) ** 2  # the floor: every renderer sample
    verts = sum(variants.values())
    largest = max((n for k, n in variants.items() if k[0] != "search"), default=0)
    held = [Part(f"{scene.name}: receiver meshes", int(memory.TRANSFER_HELD_FACTOR * memory.transfer_bytes(verts, per[r].nnz)),
                 f"{len(variants)} variants, {verts:,} vertices x {per[r].nnz:,.0f} non-zeros, with layouts"),
            Part(f"{scene.name}: other objects", int(memory.TRANSFER_HELD_FACTOR * sum(
                memory.transfer_bytes(o.n_vertices, per[i].nnz) for i, o in enumerate(scene.objects) if i != r))),
            Part(f"{scene.name}: per-sample floor", int(memory.TRANSFER_HELD_FACTOR * memory.transfer_bytes(pixels, per[r].nnz)),
                 f"{pixels:,} renderer samples on the receiver"),
            Part(f"{scene.name}: meshes", (verts + sum(o.n_vertices for o in scene.objects)) * memory.MESH_BYTES_PER_VERTEX),
            Part(f"{scene.name}: references", 4 * memory.latlong_bytes(W, W) * 2),
            Part(f"{scene.name}: relighting", relighting_bytes(scene, cfg))]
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
        # a scene's meshes are released when it is done (SceneRun.release): the largest scene's held
        # memory plus the largest transient
        held = max((h for h, _ in ests), key=lambda h: h.total, default=memory.Estimate())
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
