"""``prt-harness render``: the PRT image of a scene."""
from __future__ import annotations

import os

from harness.cliutil import add_dataclass_args, dataclass_from_args

NAME = "render"
HELP = "Render a scene with PRT (precompute transfer, relight, rasterise); writes DIR/prt.exr and DIR/prt.png."


def add_arguments(p):
    from prt.pipeline import PRTConfig

    p.add_argument("scene", help="scene file (TOML) or 'default' for the built-in scene")
    p.add_argument("--out", default="out/render", help="output directory (default: out/render)")
    p.add_argument("--width", type=int, default=None, help="image width (default: the scene's)")
    p.add_argument("--height", type=int, default=None, help="image height (default: keeps the aspect)")
    add_dataclass_args(p, PRTConfig)


def run(args) -> int:
    import numpy as np

    from harness.scenes import load_scene
    from prt.envmap import write_exr
    from prt.io import tonemap, write_png
    from prt.pipeline import PRTConfig, render_prt
    from prt.cubemap import check_resolution

    cfg = dataclass_from_args(PRTConfig, args)
    check_resolution(cfg.R, "--R")
    scene = load_scene(args.scene, args.width, args.height)
    res = render_prt(scene, cfg, progress=True)
    os.makedirs(args.out, exist_ok=True)
    write_exr(os.path.join(args.out, "prt.exr"), res.render.image)
    write_png(os.path.join(args.out, "prt.png"), tonemap(res.render.image, auto_exposure(res.render)))
    t = res.timings
    print(f"scene {scene.name}: {res.vertices:,} vertices, {sum(len(o.faces) for o in scene.objects):,} triangles, "
          f"R={cfg.R}, k={cfg.k}")
    print(f"precomputed data {res.data_bytes / 1e6:.2f} MB ({res.data_bytes / max(res.vertices, 1):.0f} B/vertex), "
          f"rays {sum(x.rays for x in res.transfers):,}")
    print(f"precompute {t['precompute_s']:.2f} s, lighting {t['lighting_s']:.2f} s, relight {t['relight_ms']:.1f} ms, "
          f"render {t['render_s']:.2f} s")
    print(f"wrote {os.path.join(args.out, 'prt.exr')} and {os.path.join(args.out, 'prt.png')}")
    return 0


def auto_exposure(render_result) -> float:
    """Exposure mapping the 99th percentile of covered pixels' luminance to 0.9."""
    import numpy as np

    img = render_result.image
    m = render_result.coverage > 0.5
    vals = img[m].mean(axis=1) if m.any() else img.reshape(-1, 3).mean(axis=1)
    p = float(np.percentile(vals, 99)) if len(vals) else 1.0
    return 0.9 / p if p > 0 else 1.0
