"""``prt-harness reference``: the Mitsuba ground truth of a scene, its noise checked
(:func:`harness.mitsuba.reference.converged_reference`)."""
from __future__ import annotations

import os

NAME = "reference"


HELP = ("Render the Mitsuba 3 reference of a scene, its noise measured from a second seed (spp raised while it "
        "exceeds the bound; a rotated frame where the sun sits on the map's pole); writes DIR/reference.exr, "
        "DIR/reference.png and DIR/mitsuba/scene.xml.")


def add_arguments(p):
    from harness.mitsuba.reference import MAX_REFERENCE_REL_NOISE, MAX_REFERENCE_SPP

    p.add_argument("scene", help="scene file (TOML), a shipped scene's name, or 'default'")
    p.add_argument("--out", default="out/reference", help="output directory (default: out/reference)")
    p.add_argument("--spp", type=int, default=256, help="samples per pixel to start from (default: 256)")
    p.add_argument("--max-spp", type=int, default=MAX_REFERENCE_SPP,
                   help=f"spp budget: raised by doubling up to this while the noise exceeds the bound "
                        f"(default: {MAX_REFERENCE_SPP})")
    p.add_argument("--max-noise", type=float, default=MAX_REFERENCE_REL_NOISE,
                   help=f"bound on the relative noise (default: {MAX_REFERENCE_REL_NOISE})")
    p.add_argument("--seed", type=int, default=0, help="sampler seed (default: 0)")
    p.add_argument("--width", type=int, default=None, help="image width (default: the scene's)")
    p.add_argument("--height", type=int, default=None, help="image height (default: keeps the aspect)")
    p.add_argument("--cache", default=".cache/reference", help="reference cache directory ('' for none)")
    p.add_argument("--noise", action="store_true", help="(the noise is always measured now; kept for old scripts)")
    from harness.cli.options import add_memory_option

    add_memory_option(p)


def run(args) -> int:
    import math

    from harness.cli.options import check_out_dir
    from harness.cli.scenes import load_scene
    from harness.evaluation.metrics import exposure_from, reference_mask
    from harness.mitsuba.export_xml import export_mitsuba_xml
    from harness.mitsuba.reference import converged_reference
    from prt.config import check_seed, check_spp
    from prt.errors import InputError
    from prt.io import tonemap, write_png
    from prt.lighting.envmap import write_exr

    check_spp(args.spp, "--spp")
    check_spp(args.max_spp, "--max-spp")
    check_seed(args.seed, "--seed")
    if args.max_spp < args.spp:
        raise InputError(f"--max-spp: must be >= --spp {args.spp}, got {args.max_spp}")
    if not (math.isfinite(args.max_noise) and args.max_noise > 0):
        raise InputError(f"--max-noise: must be a finite number > 0, got {args.max_noise}")
    check_out_dir(args.out)  # before any work: a path that cannot be a folder is a one-line error
    if args.cache:
        check_out_dir(args.cache, "--cache")
    scene = load_scene(args.scene, args.width, args.height, max_memory=args.max_memory)
    from prt import memory

    cam = scene.camera
    memory.check(memory.Estimate((memory.Part("Mitsuba reference", memory.reference_bytes(cam.width, cam.height),
                                              f"{cam.width} x {cam.height} pixels"),)),
                 memory.resolve_limit(args.max_memory), what=f"reference {scene.path or scene.name}",
                 change="--width or --height")  # before the reference is rendered and cached
    conv = converged_reference(scene, spp=args.spp, seed=args.seed, cache_dir=args.cache or None,
                               max_rel_noise=args.max_noise, max_spp=args.max_spp)
    ref = conv.reference
    os.makedirs(args.out, exist_ok=True)
    write_exr(os.path.join(args.out, "reference.exr"), ref.image)
    write_png(os.path.join(args.out, "reference.png"), tonemap(ref.image, exposure_from(ref.image, reference_mask(ref))))
    xml = export_mitsuba_xml(scene, os.path.join(args.out, "mitsuba"), conv.spp, args.seed)
    H, W = ref.image.shape[:2]
    print(f"scene {scene.name}: {W} x {H}, {conv.spp} spp, variant {ref.variant}, "
          f"{ref.seconds:.2f} s{' (cached)' if ref.cached else ''}, "
          f"{1e9 * ref.seconds / (conv.spp * W * H):.1f} ns per sample")
    print(conv.describe())
    if conv.frame != "scene":
        print(f"note: the image was rendered in the frame {conv.frame!r} (the same image); "
              f"the XML export is of the scene's own frame")
    print(f"wrote {os.path.join(args.out, 'reference.exr')}, reference.png and {xml}")
    return 0
