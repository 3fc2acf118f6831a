"""``prt-harness compare``: PRT (uniform mesh) against the Mitsuba reference, with metrics and heat maps."""
from __future__ import annotations

import os

NAME = "compare"


HELP = ("Render a scene with PRT (uniform receiver: --side N for an N x N grid, --vertices N for a count) and "
        "with Mitsuba (its noise checked, spp raised and the frame rotated where needed); writes DIR/metrics.csv, "
        "DIR/decomposition.csv, images and heat maps, and prints the table.")


#: metrics.csv columns
COLUMNS = ["scene", "experiment", "method", "criterion", "vertices", "triangles", "data_bytes", "rmse", "rel_rmse",
           "ssim", "flip", "precompute_s", "relight_ms", "reference_spp", "reference_rel_noise", "reference_converged",
           "reference_frame", "R", "k", "width", "height"]


def add_arguments(p):
    p.add_argument("scene", help="scene file (TOML), a shipped scene's name, or 'default'")
    p.add_argument("--out", default="out/compare", help="output directory (default: out/compare)")
    from harness.cli.scenes import add_side_option
    from harness.mitsuba.reference import MAX_REFERENCE_SPP

    add_side_option(p, "uniform receiver N x N (a grid receiver; default: 41)")
    p.add_argument("--vertices", type=int, default=None, metavar="N",
                   help="uniform receiver of N vertices: a square n^2 for a grid, a midpoint level's count for a "
                        "mesh (default for a mesh: level 1)")
    p.add_argument("--spp", type=int, default=None,
                   help="reference spp to start from (default 256; 64 with --quick); raised while the "
                        "reference's noise exceeds the bound")
    p.add_argument("--max-spp", type=int, default=MAX_REFERENCE_SPP,
                   help=f"spp budget of the reference (default: {MAX_REFERENCE_SPP})")
    p.add_argument("--R", type=int, default=32, help="cube face resolution (default 32; 16 with --quick)")
    p.add_argument("--k", default="200", help="lighting terms kept, or 'all' (default 200)")
    p.add_argument("--width", type=int, default=None, help="image width (default: the scene's; 96 with --quick)")
    p.add_argument("--quick", action="store_true", help="small and fast: 96 px wide, R=16, 64 spp")
    p.add_argument("--no-decomposition", action="store_true", help="skip the error decomposition")
    p.add_argument("--cache", default=".cache/reference", help="reference cache directory ('' for none)")
    from harness.cli.options import add_memory_option

    add_memory_option(p)


def run(args) -> int:
    from harness.cli.options import check_out_dir
    from harness.cli.scenes import load_scene, uniform_level
    from harness.evaluation.agreement import decompose, format_terms, uniform_receiver, write_csv
    from harness.evaluation.metrics import all_metrics, comparison_mask, exposure_from, write_heatmap
    from harness.mitsuba.reference import converged_reference
    from prt.basis.cubemap import check_resolution
    from harness.report.report import write_csv as write_rows
    from prt.config import PRTConfig, check_spp
    from prt.errors import InputError
    from prt.io import tonemap, write_png
    from prt.lighting.coefficients import check_k
    from prt.lighting.envmap import write_exr
    from prt.pipeline import render_prt

    check_out_dir(args.out)  # before any work: a path that cannot be a folder is a one-line error
    k = check_k(args.k if args.k == "all" else _int(args.k, "--k"), "--k")
    R = 16 if args.quick and args.R == 32 else args.R
    check_resolution(R, "--R")
    spp = args.spp if args.spp is not None else (64 if args.quick else 256)
    check_spp(spp, "--spp")
    check_spp(args.max_spp, "--max-spp")
    if args.cache:
        check_out_dir(args.cache, "--cache")
    if args.max_spp < spp:
        raise InputError(f"--max-spp: must be >= the starting spp {spp}, got {args.max_spp}")
    width = args.width if args.width is not None else (96 if args.quick else None)
    scene = load_scene(args.scene, width, max_memory=args.max_memory)
    receiver = scene.objects[scene.receiver_index()]
    n, mesh_label = uniform_level(receiver, side=args.side, vertices=args.vertices)
    from harness.cli.reproduce import check_camera_sees_geometry
    from harness.cli.scenes import uniform_counts

    check_camera_sees_geometry(scene, scene.camera.width)  # before the reference is rendered and cached
    count = n * n if receiver.grid is not None else uniform_counts(receiver)[n]
    check_compare_memory(scene, PRTConfig(R=R, k=k), count, args.max_memory,
                         decomposition=not args.no_decomposition)  # likewise
    conv = converged_reference(scene, spp=spp, seed=0, cache_dir=args.cache or None, max_spp=args.max_spp)
    ref = conv.reference
    print(conv.describe())
    if not conv.converged:
        print("reference not converged: the errors below are dominated by the reference's own noise, "
              "no ground truth")
    s = uniform_receiver(scene, n)
    res = render_prt(s, PRTConfig(R=R, k=k), progress=True)
    mask = comparison_mask(res.render, ref)
    if not mask.any():
        raise InputError(f"{scene.name}: no pixel is fully covered by geometry at this resolution")
    e = exposure_from(ref.image, mask)
    met = all_metrics(res.render.image, ref.image, mask, e)
    os.makedirs(args.out, exist_ok=True)
    tag = f"uniform_{s.objects[s.receiver_index()].n_vertices}"  # the receiver's vertex count
    write_exr(os.path.join(args.out, "reference.exr"), ref.image)
    write_exr(os.path.join(args.out, f"prt_{tag}.exr"), res.render.image)
    write_png(os.path.join(args.out, "reference.png"), tonemap(ref.image, e))
    write_png(os.path.join(args.out, f"prt_{tag}.png"), tonemap(res.render.image, e))
    write_heatmap(os.path.join(args.out, f"heat_{tag}.png"), res.render.image, ref.image, mask,
                  title=f"{scene.name} uniform {mesh_label}: rel RMSE {100 * met['rel_rmse']:.2f} %")
    H, W = ref.image.shape[:2]
    row = {"scene": scene.name, "experiment": "compare", "method": "uniform", "criterion": "",
           "vertices": res.vertices, "triangles": sum(len(o.faces) for o in s.objects),
           "data_bytes": res.data_bytes, "rmse": f"{met['rmse']:.6g}", "rel_rmse": f"{met['rel_rmse']:.6g}",
           "ssim": f"{met['ssim']:.6g}", "flip": "" if met["flip"] is None else f"{met['flip']:.6g}",
           "precompute_s": f"{res.timings['precompute_s']:.3f}", "relight_ms": f"{res.timings['relight_ms']:.3f}",
           "reference_spp": conv.spp, "reference_rel_noise": f"{conv.rel_noise:.6g}",
           "reference_converged": "yes" if conv.converged else "no", "reference_frame": conv.frame,
           "R": R, "k": k, "width": W, "height": H}
    path = os.path.join(args.out, "metrics.csv")
    write_rows(path, [row], COLUMNS)
    print(f"reference: {ref.variant}, {conv.spp} spp, {ref.seconds:.2f} s{' (cached)' if ref.cached else ''}, "
          f"frame: {conv.frame}; PRT receiver: uniform {mesh_label}")
    print(" ".join(f"{c}={row[c]}" for c in COLUMNS))
    print(f"wrote {path}, images and heat map in {args.out}")
    if not args.no_decomposition:
        dw = min(W, 64)
        d = decompose(s, R=R, k=k, spp=spp, width=dw, cache_dir=args.cache or None, verbose=False,
                      max_spp=args.max_spp)
        print(format_terms(scene.name, d.terms))
        write_csv(os.path.join(args.out, "decomposition.csv"), scene.name, d.terms, d.meta)
    return 0


def check_compare_memory(scene, cfg, vertices: int, max_memory, *, decomposition: bool = True) -> None:
    """Refuse (one line) a comparison whose estimated peak memory exceeds ``--max-memory`` (default:
    the memory available): the receiver as a uniform mesh of ``vertices`` vertices, the other objects, the
    render, the cube projection and the Mitsuba reference; with the decomposition, also its second
    precompute at 2R (held beside the first; non-zeros per vertex taken as 4x those at R, at most
    dense) and its per-pixel transfers (at most 64 pixels wide, 4 samples each)."""
    import dataclasses

    from prt import memory

    cam = scene.camera
    limit = memory.resolve_limit(max_memory)
    what, change = f"compare {scene.path or scene.name}", "--side/--vertices, --R or --width (or --no-decomposition)"
    ref = memory.Estimate((memory.Part("Mitsuba reference", memory.reference_bytes(cam.width, cam.height)),))
    verts = {scene.receiver_index(): int(vertices)}
    main = memory.check_run(scene, cfg, limit, what=what, change=change, vertices=verts, extra=ref)
    if not decomposition:
        return
    cfg2 = dataclasses.replace(cfg, R=2 * cfg.R)
    w = min(cam.width, 64)
    samples = w * max(1, round(w * cam.height / cam.width)) * cfg.spp_side ** 2

    def with_decomposition(main):
        nnz2 = [min(4 * x, memory.texels(cfg2.R)) for x in main.nnz]
        worst = max(main.samples, key=lambda x: x.nnz)
        pix = memory.Part("per-pixel transfers", int(memory.relight_peak_factor(worst.sparse)
                                                     * memory.transfer_bytes(samples, worst.nnz)), f"{samples:,} samples")
        return main + memory.run_estimate(scene, cfg2, nnz=nnz2, vertices=verts) + memory.Estimate((pix,))

    est = with_decomposition(main)
    if est.total > limit[0] and memory.is_dense(main, cfg.R):  # the free bound was too loose: measure
        est = with_decomposition(memory.run_estimate(scene, cfg, nnz=memory.sample_scene(scene, cfg), vertices=verts) + ref)
    memory.check(est, limit, what=what, change=change)


def _int(v, where):
    from prt.errors import InputError

    try:
        return int(v)
    except ValueError:
        raise InputError(f"{where}: must be an integer or 'all', got {v!r}") from None
