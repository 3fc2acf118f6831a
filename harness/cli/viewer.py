"""``prt-harness viewer``: a self-contained folder with a WebGL2 page that relights the scene's uniform
and adaptive meshes live as the environment turns (:mod:`harness.viewer`)."""
from __future__ import annotations

import os

from harness.cli.options import add_dataclass_args, add_memory_option, dataclass_from_args

NAME = "viewer"


HELP = ("Write DIR/index.html and its data (glTF meshes, float16 transfer, lighting per rotation; "
        "docs/viewer-format.md): the uniform mesh and each adaptive mesh side by side, relit in the browser "
        "as the environment turns. Open it through a web server: python -m http.server -d DIR. "
        "--check also drives headless Chromium: screenshot, relight rate, agreement with render.")


def add_arguments(p):
    from harness.viewer.export import ViewerConfig
    from prt.config import PRTConfig

    p.add_argument("scene", help="scene file (TOML), a shipped scene's name, or 'default' for the built-in scene")
    p.add_argument("--out", default="out/viewer", help="output directory (default: out/viewer)")
    p.add_argument("--width", type=int, default=None, help="panel width in pixels (default: the scene camera's)")
    p.add_argument("--height", type=int, default=None, help="panel height (default: keeps the aspect)")
    p.add_argument("--check", action="store_true",
                   help="afterwards open the page in headless Chromium (software WebGL): console errors, blank "
                        "canvas, the moving shadow, relights per second, RMSE against prt-harness render; "
                        "writes DIR/screenshot.png")
    add_memory_option(p)
    add_dataclass_args(p, ViewerConfig)
    from harness.cli.scenes import add_side_option

    add_side_option(p, "every mesh at an N x N grid's count, N^2 vertices (a grid receiver)")
    add_dataclass_args(p, PRTConfig)


def run(args) -> int:
    import time

    from harness.cli.options import check_out_dir
    from harness.cli.render import check_render_memory
    from harness.cli.scenes import load_scene
    from harness.viewer.export import MB, ViewerConfig, build_viewer, check_viewer_config, mesh_count
    from prt.config import PRTConfig, check_config
    from prt.refine.config import RefineConfig

    check_out_dir(args.out)  # before any work: a path that cannot be a folder is a one-line error
    cfg = check_config(dataclass_from_args(PRTConfig, args))
    vcfg = check_viewer_config(dataclass_from_args(ViewerConfig, args))
    scene = load_scene(args.scene, args.width, args.height, max_memory=args.max_memory)
    if args.side is not None:
        import dataclasses

        from harness.cli.scenes import uniform_level

        n, _ = uniform_level(scene.objects[scene.receiver_index()], side=args.side, vertices=vcfg.vertices)
        vcfg = dataclasses.replace(vcfg, vertices=n * n)
    count, _ = mesh_count(scene.objects[scene.receiver_index()], vcfg.vertices)
    check_render_memory(scene, cfg, RefineConfig(method="adaptive", vertices=count), args.max_memory)
    t0 = time.perf_counter()
    man = build_viewer(scene, args.out, vcfg, prt_cfg=cfg, progress=True)
    dt = time.perf_counter() - t0
    print(f"scene {scene.name}: R={cfg.R}, k={cfg.k}, {len(man['columns'])} of {man['coefficients']:,} transfer "
          f"columns (the union of the top-{cfg.k} sets over {len(man['rotations_deg'])} rotations), "
          f"{len(man['environments'])} environment(s)")
    if man["environments_left_out"]:
        print(f"  left out to stay within {vcfg.max_mb:g} MB: environments {', '.join(man['environments_left_out'])}")
    for p in man["panels"]:
        r = p["receiver"]
        print(f"  {p['label']}: {r['vertices']:,} vertices, {r['triangles']:,} triangles, data {p['bytes'] / MB:.2f} MB")
    print(f"viewer data {man['bytes_total'] / MB:.2f} MB (cap {vcfg.max_mb:g} MB), built in {dt:.1f} s")
    print(f"wrote {os.path.join(args.out, 'index.html')}; open it with: python -m http.server -d {args.out} "
          f"(then http://localhost:8000/)")
    if args.check:
        from harness.viewer.check import check_viewer, format_check

        res = check_viewer(args.out, scene, cfg, screenshot=os.path.join(args.out, "screenshot.png"))
        print(format_check(res))
        return 0 if res["ok"] else 1
    return 0
