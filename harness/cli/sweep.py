"""``prt-harness sweep SPEC.toml``: a grid of scenes x environments x R (criteria and budgets in each
cell) as one task graph; one metrics.csv, claims.csv and report for the whole grid (docs/sweep.md)."""
from __future__ import annotations

import os
import sys
import time

NAME = "sweep"

HELP = ("Run a grid of scenes x environments x criteria x budgets x R from a sweep file (docs/sweep.md) as one "
        "task graph (--scheduler in-process | local:N | tcp://HOST:PORT); writes one DIR/metrics.csv, "
        "DIR/claims.csv and DIR/index.html for the grid.")


def add_arguments(p):
    from harness.cli.options import add_memory_option, field_docs
    from harness.cli.reproduce import add_scheduler_option
    from harness.experiments.config import ReproduceConfig

    p.add_argument("spec", metavar="SPEC.toml", help="the sweep file (schema: docs/sweep.md)")
    p.add_argument("--out", default="reports/sweep", help="output directory (default: reports/sweep)")
    p.add_argument("--cache-dir", default=ReproduceConfig.cache_dir,
                   help=f"{field_docs(ReproduceConfig)['cache_dir']}; with tcp://, on storage every worker sees "
                        f"(default: {ReproduceConfig.cache_dir})")
    add_scheduler_option(p)
    add_memory_option(p)


def run(args) -> int:
    from tqdm.auto import tqdm

    from harness.cli.reproduce import _summary, check_camera_sees_geometry, check_config
    from harness.experiments.memory_estimate import check_reproduce_memory
    from harness.paths import check_distinct
    from harness.report.report import REPORT_FILES, run_metadata, write_report
    from harness.sweep.drive import run_cells
    from harness.sweep.scheduler import parse_scheduler
    from harness.sweep.spec import read_sweep_spec, sweep_cells
    from prt.errors import InputError

    parse_scheduler(args.scheduler)
    if os.path.exists(args.cache_dir) and not os.path.isdir(args.cache_dir):
        raise InputError(f"--cache-dir: {args.cache_dir} exists and is not a directory")
    spec = read_sweep_spec(args.spec)
    cells, skipped = sweep_cells(spec, args.spec, cache_dir=args.cache_dir, max_memory=args.max_memory)
    if not cells:
        raise InputError(f"{args.spec}: scenes: no scene can run ({'; '.join(skipped) or 'none listed'})")
    check_distinct([(s.name, s.path or s.name) for s, _ in cells], what="cell name", reserved=REPORT_FILES)
    for scene, cfg in cells:
        check_config(cfg)
        check_camera_sees_geometry(scene, cfg.width)
    for cfg in {c.R: c for _, c in cells}.values():
        check_reproduce_memory([s for s, c in cells if c.R == cfg.R], cfg, args.max_memory)
    for s in skipped:
        print(f"skipped {s}", file=sys.stderr)
    t0 = time.perf_counter()
    with tqdm(total=len(cells), desc="sweep", unit="cell") as bar:
        runs = run_cells(cells, args.scheduler, progress=bar)
    seconds = time.perf_counter() - t0
    variant = runs[0].reference()[0].variant if runs else "none"
    path = write_report(args.out, runs, skipped, run_metadata(cells[0][1], seconds, variant))
    _summary(runs, args.out, path, seconds)
    return 0
