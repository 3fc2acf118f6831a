"""``prt-harness render``: the PRT image of a scene, optionally with the receiver subdivided
(uniform N x N or adaptive Eq. 4 refinement, :mod:`prt.refine`)."""
from __future__ import annotations

import os

from harness.cli.options import add_dataclass_args, add_memory_option, dataclass_from_args

NAME = "render"


HELP = ("Render a scene with PRT (precompute transfer, relight, rasterise); writes DIR/prt.exr and DIR/prt.png, "
        "plus DIR/mesh.ply (receiver mesh, vertex colours = tone-mapped radiance) and DIR/wireframe.png. "
        "--method uniform|adaptive subdivides the receiver first.")


#: options that switch refinement on when given (RefineConfig's, and --side)
_REFINE_TRIGGERS = ("method", "vertices", "threshold", "side")


def add_arguments(p):
    from prt.config import PRTConfig
    from prt.refine.config import RefineConfig

    p.add_argument("scene", help="scene file (TOML), a shipped scene's name, or 'default' for the built-in scene")
    p.add_argument("--out", default="out/render", help="output directory (default: out/render)")
    p.add_argument("--width", type=int, default=None, help="image width (default: the scene's)")
    p.add_argument("--height", type=int, default=None, help="image height (default: keeps the aspect)")
    add_memory_option(p)
    add_dataclass_args(p, PRTConfig)
    from harness.cli.scenes import add_side_option

    g = p.add_argument_group("subdivision of the receiver (on when --method, --vertices, --side or --threshold "
                             "is given)")
    add_dataclass_args(g, RefineConfig)
    add_side_option(g, "budget of an N x N grid's count, N^2 vertices (a grid receiver; e.g. --method uniform "
                       "--side 41)")


def run(args) -> int:
    import time

    from harness.cli.options import check_out_dir
    from harness.cli.scenes import load_scene
    from harness.report.figures import wireframe_png
    from prt.basis.cubemap import check_resolution
    from prt.config import PRTConfig, check_config
    from prt.io import tonemap, write_png
    from prt.lighting.envmap import write_exr
    from prt.pipeline import object_transfer, render_prt
    from prt.refine.adaptive import refine_scene
    from prt.refine.config import RefineConfig
    from prt.transfer.context import PrecomputeContext, occluders

    check_out_dir(args.out)  # before any work: a path that cannot be a folder is a one-line error
    cfg = check_config(dataclass_from_args(PRTConfig, args))
    check_resolution(cfg.R, "--R")
    scene = load_scene(args.scene, args.width, args.height, max_memory=args.max_memory)
    refining = any(getattr(args, k, None) is not None for k in _REFINE_TRIGGERS)
    rr = None
    if refining:
        rcfg = dataclass_from_args(RefineConfig, args, base=RefineConfig.for_scene(scene))  # options over [refine]
        from prt.errors import InputError

        if args.side is not None:
            import dataclasses

            from harness.cli.scenes import uniform_level

            n, _ = uniform_level(scene.objects[scene.receiver_index()], side=args.side, vertices=rcfg.vertices)
            rcfg = dataclasses.replace(rcfg, vertices=n * n)

        if rcfg.max_vertices < 1 or rcfg.max_passes < 0:
            raise InputError(f"--max-vertices / --max-passes: must be >= 1 / >= 0, got {rcfg.max_vertices} / "
                             f"{rcfg.max_passes}")
    check_render_memory(scene, cfg, rcfg if refining else None, args.max_memory)  # before any work
    if refining:
        light = None
        t_l = time.perf_counter()
        if rcfg.criterion == "lighting":  # memoised: render_prt below reuses it
            light = PrecomputeContext.for_scene(scene, cfg).lighting(scene.environment, k="all")
        t_l = time.perf_counter() - t_l
        t0 = time.perf_counter()
        rr = refine_scene(scene, rcfg, cfg, lighting=light, progress=True)
        scene = rr.scene
        caster = occluders(scene)
        done = dict(zip(rr.indices, rr.transfers))  # every refined object (one budget)
        transfers = [done[i] if i in done else
                     object_transfer(scene, i, cfg, caster=caster, progress=f"transfer {o.name}")
                     for i, o in enumerate(scene.objects)]
        t_pre = time.perf_counter() - t0
        res = render_prt(scene, cfg, transfers=transfers, progress=True)
        res.timings["precompute_s"] = t_pre
        res.timings["lighting_s"] += t_l
        index = rr.index
    else:
        res = render_prt(scene, cfg, progress=True)
        index = scene.receiver_index()
    os.makedirs(args.out, exist_ok=True)
    exposure = auto_exposure(res.render)
    write_exr(os.path.join(args.out, "prt.exr"), res.render.image)
    img01 = tonemap(res.render.image, exposure)
    write_png(os.path.join(args.out, "prt.png"), img01)
    obj = scene.objects[index]
    write_mesh_ply(os.path.join(args.out, "mesh.ply"), obj, tonemap(res.colors[index][None], exposure)[0])
    # thin lines (0.4 pt at 100 dpi) on a picture at least 1024 pixels on its long side; hidden edges left out
    wireframe_png(os.path.join(args.out, "wireframe.png"), scene.camera, img01, obj.positions, obj.faces,
                  color=(0.0, 0.9, 1.0), linewidth=0.4, upscale=max(1.0, 1024 / max(img01.shape[:2])), dpi=100,
                  hidden_by=scene.meshes())
    t = res.timings
    print(f"scene {scene.name}: {res.vertices:,} vertices, {sum(len(o.faces) for o in scene.objects):,} triangles, "
          f"R={cfg.R}, k={cfg.k}")
    print(f"precomputed data {res.data_bytes / 1e6:.2f} MB ({res.data_bytes / max(res.vertices, 1):.0f} B/vertex), "
          f"rays {sum(x.rays for x in res.transfers):,}")
    print(f"precompute {t['precompute_s']:.2f} s, lighting {t['lighting_s']:.2f} s, relight {t['relight_ms']:.1f} ms, "
          f"render {t['render_s']:.2f} s")
    if rr is not None:
        s = rr.stats
        what = s["method"] + (f" ({s['criterion']})" if s["method"] == "adaptive" else "")
        print(f"refine {what} of {obj.name!r}: {s['vertices']:,} vertices, {s['triangles']:,} triangles, "
              f"{s['passes']} passes, min angle {s['min_angle_deg']:.1f} deg"
              + (f", eps max {s['eps_max']:.4g}, stop: {s['stop']}" if "eps_max" in s else ""))
        print(f"refine time {s['total_s']:.2f} s: transfer (rays + Haar) {s['transfer_s']:.2f} s "
              f"({s['rays']:,} rays), bookkeeping {s['bookkeeping_s']:.2f} s "
              f"({100 * s['bookkeeping_s'] / max(s['total_s'], 1e-12):.1f} %)")
    print(f"wrote {os.path.join(args.out, 'prt.exr')} and {os.path.join(args.out, 'prt.png')}")
    print(f"wrote {os.path.join(args.out, 'mesh.ply')} and {os.path.join(args.out, 'wireframe.png')}")
    return 0


def check_render_memory(scene, cfg, rcfg, max_memory) -> None:
    """Refuse (one line) a render whose estimated peak memory exceeds ``--max-memory`` (default: the
    memory available): the receiver at its vertex budget (``--vertices``, or ``--max-vertices`` in
    threshold mode), the other objects as they are, the render and the cube projection."""
    from prt import memory

    vertices, store, change = {}, None, "--R, --width or --spp-side"
    if rcfg is not None:
        budget = rcfg.vertices if rcfg.vertices is not None else (rcfg.max_vertices if rcfg.method == "adaptive" else None)
        if budget is not None and int(budget) >= 1:
            vertices = {scene.receiver_index(): int(budget)}
            change = ("--vertices" if rcfg.vertices is not None else "--max-vertices") + ", --R or --width"
        store = scene.receiver_index() if rcfg.method == "adaptive" else None
    memory.check_run(scene, cfg, memory.resolve_limit(max_memory), what=f"render {scene.path or scene.name}",
                     change=change, vertices=vertices, store_index=store,
                     probes=rcfg is not None and rcfg.method == "adaptive" and rcfg.criterion == "midpoint")


def auto_exposure(render_result) -> float:
    """Exposure mapping the 99th percentile of covered pixels' luminance to 0.9."""
    from harness.evaluation.metrics import exposure_from

    return exposure_from(render_result.image, render_result.coverage > 0.5)


def write_mesh_ply(path, obj, colors01) -> None:
    """The object's mesh as binary PLY with ``colors01 (n, 3)`` in [0, 1] as 8-bit vertex colours."""
    import numpy as np
    import trimesh

    from prt.io import atomic_path

    rgba = np.concatenate([np.clip(np.round(np.asarray(colors01) * 255), 0, 255),
                           np.full((len(colors01), 1), 255)], axis=1).astype(np.uint8)
    m = trimesh.Trimesh(obj.positions, obj.faces, vertex_colors=rgba, vertex_normals=obj.normals, process=False)
    with atomic_path(path, suffix=".ply") as tmp:
        m.export(tmp, file_type="ply")

