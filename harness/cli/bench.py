"""``prt-harness bench``: performance figures against the machine's own limits (see harness/bench.py)."""
from __future__ import annotations

NAME = "bench"


HELP = ("Benchmark precompute rays/s vs raw embreex, relights/s vs memory bandwidth, refinement bookkeeping, "
        "Mitsuba time per sample, precompute memory and scaling; last line is key=value ratios.")


def add_arguments(p):
    p.add_argument("--quick", action="store_true", help="smaller sizes, under a minute (default: full, a few minutes)")


def run(args) -> int:
    from harness.bench import run_bench

    run_bench(quick=bool(args.quick))
    return 0
