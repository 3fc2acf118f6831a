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


def run(args) -> int:
    from harness.bench import run_bench
    from harness.bench_scale import bench_scale

    if args.sweep:
        from harness.bench_sweep import bench_sweep

        bench_sweep()
    elif args.scale:
        bench_scale()
    else:
        run_bench(quick=bool(args.quick))
    return 0
