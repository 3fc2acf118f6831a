"""``prt-harness bench``: performance figures against the machine's own limits (see harness/bench.py)."""
from __future__ import annotations

NAME = "bench"


HELP = ("Benchmark precompute rays/s vs raw embreex, relights/s vs memory bandwidth, refinement bookkeeping, "
        "Mitsuba time per sample, precompute memory and scaling; last line is key=value ratios.")


def add_arguments(p):
    p.add_argument("--quick", action="store_true", help="smaller sizes, under a minute (default: full, a few minutes)")
    p.add_argument("--scale", action="store_true",
                   help="instead: the scale runs (a 50,000-face occluder, adaptive budgets to 200,000 vertices, an "
                        "8192 x 4096 environment map, 32 alternate environments), peak memory against the estimate; "
                        "about 8 minutes and 7 GiB")
    p.add_argument("--sweep", action="store_true",
                   help="instead: a sweep's throughput, 8 independent meshes on local:2 (2 workers x 1 thread) "
                        "against local:1 (1 x 1), after start-up and warm-up (printed apart), and the scheduler's "
                        "overhead per task (no-op tasks); about 2 minutes")
    p.add_argument("--tradeoff", action="store_true",
                   help="instead: bytes per vertex against added relit error for sparsification thresholds x stored "
                        "formats on every suite scene (R = 32; R = 16 with --quick): DIR/compact_tradeoff.csv and .png")
    p.add_argument("--out", default="reports/latest", metavar="DIR",
                   help="with --tradeoff: the folder for the CSV and the plot (default reports/latest)")
    p.add_argument("--readme", default=None, metavar="FILE",
                   help="with --tradeoff: also write the table generated from the CSV into FILE (between "
                        "<!-- compact:begin --> and <!-- compact:end -->)")


def run(args) -> int:
    from harness.bench import run_bench
    from harness.bench_scale import bench_scale

    if args.sweep:
        from harness.bench_sweep import bench_sweep

        bench_sweep()
    if args.tradeoff:
        from harness.compact_tradeoff import run_tradeoff

        run_tradeoff(args.out, readme=args.readme, quick=bool(args.quick))
    elif args.scale:
        bench_scale()
    else:
        run_bench(quick=bool(args.quick))
    return 0
