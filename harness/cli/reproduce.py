"""``prt-harness reproduce-paper``: the paper's experiments on the default scenes, with reports."""
from __future__ import annotations

import argparse
import os
import sys
import time

from harness.cli.options import add_dataclass_args, add_memory_option, dataclass_from_args
from harness.experiments.config import EXPERIMENTS

NAME = "reproduce-paper"


HELP = ("Replicate the paper's figures against Mitsuba ground truth: writes DIR/metrics.csv, DIR/claims.csv "
        "and DIR/index.html (default DIR: reports/latest).")


def add_arguments(p):
    from harness.experiments.config import ReproduceConfig

    p.add_argument("--scene", action="append", default=None, metavar="FILE",
                   help="scene file (repeatable; 'default' is the built-in scene). Default: the built-in paper "
                        "scene plus every suite scene whose assets are present")
    p.add_argument("--out", default=None, help="output directory (default: reports/latest, quick: reports/quick)")
    add_dataclass_args(p, ReproduceConfig, skip=("quick", "alpha"))
    add_alpha_option(p)
    p.add_argument("--quick", action="store_true", help="smaller images, cube maps and spp; same experiments")
    p.add_argument("--readme", default=None, metavar="FILE",
                   help="also write the verdict generated from this run's claims.csv and metrics.csv into FILE "
                        "between its <!-- verdict:begin --> and <!-- verdict:end --> markers (e.g. README.md "
                        "with --out reports/published); every run writes it to DIR/verdict.md")
    add_memory_option(p)
    add_scheduler_option(p)
    p.add_argument("--viewer", action=argparse.BooleanOptionalAction, default=False,
                   help="also build each scene's live viewer (prt-harness viewer, at the run's R and width, k = 200) into "
                        "DIR/<scene>/viewer/ and link it from index.html; not into reports/published "
                        "(default: off: a viewer build a scene, timed in the report)")


def add_scheduler_option(p) -> None:
    """``--scheduler``: where the jobs run (:mod:`harness.sweep.scheduler`)."""
    from harness.sweep.scheduler import IN_PROCESS, SCHEDULER_HELP

    p.add_argument("--scheduler", default=IN_PROCESS, metavar="WHERE", help=SCHEDULER_HELP)


def default_alpha() -> float:
    """Eq. 4's alpha when --alpha is not given: :attr:`prt.refine.config.RefineConfig.alpha`, the one
    default of every subcommand (render takes it from there too)."""
    from prt.refine.config import RefineConfig

    return float(RefineConfig().alpha)


def add_alpha_option(p) -> None:
    """``--alpha`` with RefineConfig's help and default (the same option as ``render --alpha``)."""
    from harness.cli.options import field_docs
    from prt.refine.config import RefineConfig

    doc = field_docs(RefineConfig).get("alpha", "Eq. 4's normal-angle constant alpha")
    p.add_argument("--alpha", dest="alpha", type=float, default=None,
                   help=f"{doc} (default: {default_alpha()}, RefineConfig.alpha, as in render)".replace("%", "%%"))


def config_from_args(args):
    """The :class:`ReproduceConfig` of parsed arguments (options not given keep its defaults, alpha
    :func:`default_alpha`), checked (:func:`check_config`) and resolved for ``--quick``."""
    import dataclasses

    from harness.experiments.config import ReproduceConfig

    base = dataclasses.replace(ReproduceConfig(), alpha=default_alpha())
    cfg = dataclass_from_args(ReproduceConfig, args, base=base)
    check_config(cfg)  # before resolved(): 0 would read as "unset"
    return cfg.__class__(**{**vars(cfg), "quick": bool(args.quick)}).resolved()


def default_scene_specs():
    """``[(spec, skip_reason or None)]``: the built-in scene, then the suite scenes in scenes/ but
    paper.toml (the built-in scene as a file)."""
    from harness.cli.scenes import resolve_many

    return [(p, why) for p, why in resolve_many(["default", "suite"]) if os.path.basename(p) != "paper.toml"]


def run(args) -> int:
    from tqdm.auto import tqdm

    from harness.cli.scenes import load_scene
    from harness.report.report import run_metadata, write_report
    from prt.errors import InputError

    cfg = config_from_args(args)
    from prt.basis.cubemap import check_resolution

    check_resolution(cfg.R, "--R")
    from harness.sweep.scheduler import parse_scheduler

    parse_scheduler(args.scheduler)  # bad input before any work
    out = args.out or ("reports/quick" if cfg.quick else "reports/latest")
    if args.viewer:
        from harness.viewer.reproduce import check_viewer_out

        check_viewer_out(out)
    if args.readme:  # before anything runs: a README without the markers is bad input
        from harness.report.verdict import splice

        if not os.path.isfile(args.readme):
            raise InputError(f"--readme: {args.readme}: no such file")
        try:
            with open(args.readme, encoding="utf-8") as f:
                splice(f.read(), "")
        except (InputError, UnicodeDecodeError) as exc:
            raise InputError(f"--readme: {args.readme}: {str(exc).removeprefix('README: ')}") from None
    if args.scene:
        specs = [(s, None) for s in args.scene]
        scenes = [load_scene(s, max_memory=args.max_memory) for s in args.scene]  # a missing asset: exit 2
        skipped = []
    else:
        specs = default_scene_specs()
        skipped = [f"{s}: {why}" for s, why in specs if why]
        scenes = [load_scene(s, max_memory=args.max_memory) for s, why in specs if not why]
    from harness.paths import check_distinct
    from harness.report.report import REPORT_FILES

    # one output folder per scene name: two that map to one folder are refused before any work
    check_distinct([(s.name, s.path or s.name) for s in scenes], what="scene name", reserved=REPORT_FILES)
    for scene in scenes:
        check_camera_sees_geometry(scene, cfg.width)
    from harness.experiments.memory_estimate import check_reproduce_memory

    check_reproduce_memory(scenes, cfg, args.max_memory)  # before any work
    from harness.cli.options import check_out_dir
    from harness.paths import output_path

    check_out_dir(out)  # a folder that cannot be made, or a scene folder that leads out of it: before any work
    for scene in scenes:
        output_path(out, scene.name)
    from harness.sweep.drive import run_cells

    for s in skipped:
        print(f"skipped {s}", file=sys.stderr)
    t0 = time.perf_counter()
    with tqdm(total=len(scenes), desc="reproduce-paper", unit="scene") as bar:
        runs = run_cells([(scene, cfg) for scene in scenes], args.scheduler, progress=bar)
    if args.viewer:
        from harness.viewer.reproduce import build_scene_viewer

        for scene, r in zip(scenes, runs):
            r.viewer = build_scene_viewer(scene, cfg, out)
    seconds = time.perf_counter() - t0
    variant = runs[0].reference()[0].variant if runs else "none"
    path = write_report(out, runs, skipped, run_metadata(cfg, seconds, variant))
    if args.readme:
        from harness.report.verdict import update_readme

        link = os.path.relpath(out, os.path.dirname(os.path.abspath(args.readme)))
        changed = update_readme(args.readme, out, link)
        print(f"{args.readme}: verdict {'written' if changed else 'unchanged'} from {out}")
    _summary(runs, out, path, seconds)
    return 0


#: experiments reproduce-paper knows


def check_config(cfg) -> None:
    """Every option of ``reproduce-paper`` checked before anything runs (one InputError naming it)."""
    import math

    from harness.cli.scenes import check_size
    from prt.basis.cubemap import check_resolution
    from prt.errors import InputError, unknown_choice
    from prt.lighting.coefficients import check_k
    from prt.refine.criteria import CRITERIA

    check_size(cfg.width, "--width")
    if cfg.R is not None:
        check_resolution(cfg.R, "--R")
    from prt.config import MAX_SPP, check_seed, check_spp

    if cfg.spp is not None:
        check_spp(cfg.spp, "--spp")
    check_seed(cfg.seed, "--seed")
    check_k(cfg.k, "--k")
    if cfg.k == 0:
        raise InputError("--k: a reproduction relights with at least one lighting term (a count >= 1 or 'all'), got 0")
    if not (math.isfinite(cfg.alpha) and cfg.alpha >= 0):
        raise InputError(f"--alpha: must be a finite number >= 0, got {cfg.alpha}")
    msg = unknown_choice(cfg.list("criteria"), CRITERIA, "criterion")
    if msg:
        raise InputError(f"--criteria: {msg}")
    unknown = [e for e in cfg.list("experiments") if e not in EXPERIMENTS]
    if unknown or not cfg.list("experiments"):
        raise InputError(f"--experiments: unknown experiment {unknown[0] if unknown else '(none)'!r} "
                         f"(choose from {', '.join(EXPERIMENTS)})")
    for name, lo in (("sweep_sides", 2), ("spp_sweep", 1)):
        if getattr(cfg, name) is None:
            continue
        opt = "--" + name.replace("_", "-")
        vals = cfg.list(name)
        if not vals:
            raise InputError(f"{opt}: expected comma-separated integers, got {getattr(cfg, name)!r}")
        for v in vals:
            try:
                iv = int(v)
            except ValueError:
                raise InputError(f"{opt}: expected comma-separated integers, got {v!r}") from None
            if iv < lo:
                raise InputError(f"{opt}: each value must be >= {lo}, got {iv}")
            if name == "spp_sweep" and iv > MAX_SPP:
                raise InputError(f"{opt}: each value must be <= {MAX_SPP} (Mitsuba's sample count), got {iv}")
    from harness.experiments.relighting import parse_families, parse_splits

    parse_families(cfg.families)  # one line naming --families
    parse_splits(cfg.splits)  # one line naming --splits
    if cfg.cache_dir:
        from harness.cli.options import check_out_dir

        check_out_dir(cfg.cache_dir, "--cache-dir")


def check_camera_sees_geometry(scene, width: int) -> None:
    """A camera that sees no geometry leaves every metric empty: an error for reproduce-paper.

    Casts one ray per pixel of a ``min(width, 64)``-wide view (no Mitsuba, nothing written). A camera
    inside a closed object (every hit seen from behind, i.e. against the geometric normal) is an error too.
    """
    import numpy as np

    from prt.errors import InputError
    from prt.geometry.raytrace import RayCaster
    from prt.render.camera import primary_rays

    cam = scene.camera.resized(min(int(width), 64))
    o, d = primary_rays(cam, 1, 0, jitter=False)[:2]
    hit = RayCaster(scene.meshes(), threads=1).intersect(o, d)
    g = hit["geom"]
    if not (g >= 0).any():
        raise InputError(f"{scene.path or scene.name}: camera: sees no geometry (origin {list(cam.origin)}, target "
                         f"{list(cam.target)}): every metric would be empty; point it at the objects")
    sel = np.flatnonzero(g >= 0)
    back = np.zeros(len(sel), bool)
    for gi in np.unique(g[sel]):
        ob = scene.objects[int(gi)]
        m = g[sel] == gi
        f = ob.faces[hit["prim"][sel[m]]]
        p = ob.positions
        n = np.cross(p[f[:, 1]] - p[f[:, 0]], p[f[:, 2]] - p[f[:, 0]])
        back[m] = np.einsum("ij,ij->i", n, d[sel[m]]) > 0
    if back.all():
        names = sorted({scene.objects[int(i)].name for i in np.unique(g[sel])})
        raise InputError(f"{scene.path or scene.name}: camera: origin {list(cam.origin)} sees only "
                         f"the back of {', '.join(names)} (it is inside an object or behind a one-sided surface); "
                         f"move it outside")


def _relighting_summary(runs) -> None:
    """The relighting experiment's table per scene (relighting.csv) and its cost."""
    from harness.experiments.relighting import table

    for run in runs:
        info = getattr(run, "relighting", None)
        if not info:
            continue
        print(f"\nrelighting {run.scene.name}: {info['lightings']} lightings x {info['meshes']} meshes; meshes "
              f"{info['refine_s']:.1f} s, projections {info['projection_s']:.1f} s, mesh errors {info['evaluate_s']:.1f} s")
        print(f"  {'mesh':<22} {'own':>6} {'in mean':>8} {'in max':>7} {'out mean':>9} {'out max':>8} "
              f"{'alt mean':>9} {'alt max':>8} {'worse':>9}")
        for t in table(run):
            print(f"  {t['criterion']:<22} {t['own_ratio']:>6.3f} {t['inside_mean']:>8.3f} {t['inside_max']:>7.3f} "
                  f"{t['outside_mean']:>9.3f} {t['outside_max']:>8.3f} {t['alternate_mean']:>9.3f} "
                  f"{t['alternate_max']:>8.3f} {t['worse']:>4} of {t['held_out_n']:<3}")


def _summary(runs, out, path, seconds):
    from harness.experiments.claims import claims
    from harness.report.report import crossover

    print()
    print(f"{'scene':<20} {'experiment':<10} {'method':<9} {'criterion':<9} {'vertices':>8} {'MB':>7} {'RMSE':>9} {'SSIM':>7} {'meshRMSE':>9}")
    for run in runs:
        for r in run.rows:
            if r["experiment"] in ("fig2", "fig3"):
                print(f"{r['scene']:<20} {r['experiment']:<10} {r['method']:<9} {r['criterion']:<9} {r['vertices']:>8} "
                      f"{r['data_bytes'] / 1e6:>7.2f} {r['rmse']:>9.4g} {r['ssim']:>7.4f} {r['mesh_rmse']:>9.4g}")
    print()
    for run in runs:
        for c in claims(run):
            print(f"[{c['holds']:>3}] {c['scene']}: {c['claim']} ({c['criterion']}): {c['measured_value']}")
        x = crossover(run)
        if x:
            print(f"      {run.scene.name}: Mitsuba needs {x['mitsuba_seconds']:.3g} s to reach PRT's best relative RMSE "
                  f"{x['prt_rel_rmse']:.3g} ({x['prt_label']}; precompute {x['prt_precompute_s']:.3g} s, "
                  f"relight {x['prt_relight_ms']:.3g} ms)")
        for s in run.skipped:
            print(f"      skipped: {s}")
    _relighting_summary(runs)
    print(f"\nwrote {os.path.join(out, 'metrics.csv')}, {os.path.join(out, 'claims.csv')} and {path} in {seconds:.0f} s")
