"""``prt-harness reproduce-paper``: the paper's experiments on the default scenes, with reports."""
from __future__ import annotations

import os
import sys
import time

from harness.cliutil import add_dataclass_args, dataclass_from_args

NAME = "reproduce-paper"
HELP = ("Replicate the paper's figures against Mitsuba ground truth: writes DIR/metrics.csv, DIR/claims.csv "
        "and DIR/index.html (default DIR: reports/latest).")


def add_arguments(p):
    from harness.experiments import ReproduceConfig

    p.add_argument("--scene", action="append", default=None, metavar="FILE",
                   help="scene file (repeatable; 'default' is the built-in scene). Default: the built-in paper "
                        "scene plus every suite scene whose assets are present")
    p.add_argument("--out", default=None, help="output directory (default: reports/latest, quick: reports/quick)")
    add_dataclass_args(p, ReproduceConfig, skip=("quick",))
    p.add_argument("--quick", action="store_true", help="smaller images, cube maps and spp; same experiments")


def default_scene_specs():
    """``[(spec, skip_reason or None)]``: the built-in scene, then the suite scenes in scenes/."""
    specs = [("default", None)]
    try:
        from prt.scenefile import list_suite_scenes, scene_assets_missing
    except ImportError:
        return specs
    for p in list_suite_scenes():
        if os.path.basename(str(p)) == "paper.toml":
            continue  # the built-in scene as a file
        specs.append((str(p), scene_assets_missing(p)))
    return specs


def run(args) -> int:
    from tqdm.auto import tqdm

    from harness.experiments import ReproduceConfig, run_scene
    from harness.report import crossover, run_metadata, write_report
    from harness.scenes import load_scene
    from prt.errors import InputError

    cfg = dataclass_from_args(ReproduceConfig, args)
    cfg = cfg.__class__(**{**vars(cfg), "quick": bool(args.quick)}).resolved()
    from prt.cubemap import check_resolution

    check_resolution(cfg.R, "--R")
    unknown = set(cfg.list("criteria")) - {"paper", "lighting", "krivanek"}
    if unknown:
        raise InputError(f"--criteria: unknown criterion {sorted(unknown)[0]!r} (choose from paper, lighting)")
    out = args.out or ("reports/quick" if cfg.quick else "reports/latest")
    if args.scene:
        specs = [(s, None) for s in args.scene]
        scenes = [load_scene(s) for s in args.scene]  # named alone: a missing asset is an error (exit 2)
        skipped = []
    else:
        specs = default_scene_specs()
        skipped = [f"{s}: {why}" for s, why in specs if why]
        scenes = [load_scene(s) for s, why in specs if not why]
    for s in skipped:
        print(f"skipped {s}", file=sys.stderr)
    t0 = time.perf_counter()
    runs = []
    bar = tqdm(scenes, desc="reproduce-paper", unit="scene")
    for scene in bar:
        bar.set_description(f"scene {scene.name}")
        runs.append(run_scene(scene, cfg, log=bar.write, progress=bar))
    seconds = time.perf_counter() - t0
    variant = runs[0].reference()[0].variant if runs else "none"
    path = write_report(out, runs, skipped, run_metadata(cfg, seconds, variant))
    _summary(runs, out, path, seconds)
    return 0


def _summary(runs, out, path, seconds):
    from harness.experiments import claims
    from harness.report import crossover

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
    print(f"\nwrote {os.path.join(out, 'metrics.csv')}, {os.path.join(out, 'claims.csv')} and {path} in {seconds:.0f} s")
