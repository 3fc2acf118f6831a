"""``prt-harness reference``: the Mitsuba ground truth of a scene."""
from __future__ import annotations

import os

NAME = "reference"


HELP = "Render the Mitsuba 3 reference of a scene; writes DIR/reference.exr, DIR/reference.png and DIR/mitsuba/scene.xml."


def add_arguments(p):
    p.add_argument("scene", help="scene file (TOML), a shipped scene's name, or 'default'")
    p.add_argument("--out", default="out/reference", help="output directory (default: out/reference)")
    p.add_argument("--spp", type=int, default=256, help="samples per pixel (default: 256)")
    p.add_argument("--seed", type=int, default=0, help="sampler seed (default: 0)")
    p.add_argument("--width", type=int, default=None, help="image width (default: the scene's)")
    p.add_argument("--height", type=int, default=None, help="image height (default: keeps the aspect)")
    p.add_argument("--cache", default=".cache/reference", help="reference cache directory ('' for none)")
    p.add_argument("--noise", action="store_true", help="also render an independent seed and print the noise")
    from harness.cli.options import add_memory_option

    add_memory_option(p)


def run(args) -> int:
    from harness.cli.scenes import load_scene
    from harness.evaluation.metrics import exposure_from
    from harness.mitsuba.export_xml import export_mitsuba_xml
    from harness.mitsuba.reference import reference_noise, render_reference
    from prt.errors import InputError
    from prt.io import tonemap, write_png
    from prt.lighting.envmap import write_exr

    if args.spp < 1:
        raise InputError(f"--spp: must be >= 1, got {args.spp}")
    scene = load_scene(args.scene, args.width, args.height, max_memory=args.max_memory)
    from prt import memory

    cam = scene.camera
    memory.check(memory.Estimate((memory.Part("Mitsuba reference", memory.reference_bytes(cam.width, cam.height),
                                              f"{cam.width} x {cam.height} pixels"),)),
                 memory.resolve_limit(args.max_memory), what=f"reference {scene.path or scene.name}",
                 change="--width or --height")  # before the reference is rendered and cached
    ref = render_reference(scene, args.spp, args.seed, args.cache or None)
    os.makedirs(args.out, exist_ok=True)
    write_exr(os.path.join(args.out, "reference.exr"), ref.image)
    write_png(os.path.join(args.out, "reference.png"), tonemap(ref.image, exposure_from(ref.image, ref.mask)))
    xml = export_mitsuba_xml(scene, os.path.join(args.out, "mitsuba"), args.spp, args.seed)
    H, W = ref.image.shape[:2]
    print(f"scene {scene.name}: {W} x {H}, {args.spp} spp, variant {ref.variant}, "
          f"{ref.seconds:.2f} s{' (cached)' if ref.cached else ''}, "
          f"{1e9 * ref.seconds / (args.spp * W * H):.1f} ns per sample")
    if args.noise:
        print(f"reference noise (relative RMSE over covered pixels): "
              f"{100 * reference_noise(scene, args.spp, args.seed, None, args.cache or None, ref):.3f} %")
    print(f"wrote {os.path.join(args.out, 'reference.exr')}, reference.png and {xml}")
    return 0
