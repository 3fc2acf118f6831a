"""The vertex budgets of the paper's experiments for one scene, from its receiver's own ladder.

A grid receiver (``SceneObject.grid``) gets the paper's counts: equal count 41 x 41 = 1,681 (Fig. 2),
high quality 101 x 101 = 10,201 (Fig. 3), the adaptive base 21 x 21 (``RefineConfig.base_vertices``)
and the sweep over the grid sides ``cfg.sweep_sides``.

Any other receiver (a mesh from a file, a torus, a sphere) cannot be meshed as N x N: its uniform
meshes are its midpoint 1-to-4 levels (:func:`prt.refine.subdivide.midpoint_vertex_counts`; level 0 is
its own mesh). Its equal count is level 1, its high quality level 2, the adaptive search runs between
its base (level 0, the adaptive refinement's base mesh) and level 2, and the sweep covers levels 0-2.

The equal-quality search (:mod:`harness.experiments.search`) evaluates every budget of one static
ladder (:func:`search_ladder`), so every budget is known before any is evaluated (the evaluations could
run in parallel) and no budget is skipped on an assumption about how error falls with vertices.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

#: Consecutive budgets of the search ladder are at most this factor apart. The published default run
#: (reports/published, criterion "lighting") had meshes of 961 to 1,432 vertices (1.49 x apart) reach
#: an RMSE against Mitsuba that 10,201 adaptive vertices did not: a ladder this fine puts a budget in
#: such a dip; the bisection between the last miss and the first hit refines the answer.
LADDER_RATIO = 1.5

#: midpoint levels of a non-grid receiver: equal count, high quality (level 0 is the object's own mesh)
EQUAL_COUNT_LEVEL = 1
HIGH_QUALITY_LEVEL = 2


@dataclass(frozen=True)
class Budgets:
    """The vertex counts of one scene's experiments (all counts of the refined receiver)."""

    equal_count: int
    """Fig. 2: uniform and adaptive at this many vertices"""
    high_quality: int
    """Fig. 3: uniform at this many vertices is the quality target; the search's largest budget"""
    base: int
    """the adaptive refinement's base mesh: the smallest adaptive mesh there is"""
    sweep: tuple
    """vertex counts of the sweeps (uniform meshes exist at each of them; adaptive too)"""
    search: tuple
    """the static ladder of adaptive budgets of the equal-quality search, ascending, base ... high_quality"""
    equal_count_label: str
    """e.g. "41 x 41" or "midpoint level 1" """
    high_quality_label: str
    note: str
    """one sentence for the report: where the budgets come from"""


def geometric_ladder(lo: int, hi: int, ratio: float = LADDER_RATIO) -> list:
    """Budgets from ``lo`` to ``hi`` (both included, ascending, unique), consecutive ones at most
    ``ratio`` apart and evenly spaced in log: ``round(lo * (hi / lo) ** (i / k))`` for the smallest
    ``k`` that keeps the ratio."""
    lo, hi = int(lo), int(hi)
    if not (1 <= lo <= hi) or not ratio > 1:
        raise ValueError(f"geometric_ladder: need 1 <= lo <= hi and ratio > 1, got {lo}, {hi}, {ratio}")
    if lo == hi:
        return [lo]
    k = max(1, math.ceil(math.log(hi / lo) / math.log(ratio) - 1e-12))
    return sorted({int(round(lo * (hi / lo) ** (i / k))) for i in range(k + 1)} | {lo, hi})


def search_ladder(base: int, high_quality: int, also=()) -> tuple:
    """The search's static ladder: :func:`geometric_ladder` from ``base`` to ``high_quality`` merged with
    the counts in ``also`` that lie between them (the equal count and the sweep's counts, so their
    evaluations are shared with those experiments)."""
    rungs = set(geometric_ladder(base, high_quality)) | {int(a) for a in also if base <= int(a) <= high_quality}
    return tuple(sorted(rungs))


def budgets_for(obj, *, sweep_sides, base_side: int) -> Budgets:
    """The budgets of a scene whose refined object is ``obj`` (:class:`prt.scene.model.SceneObject`).

    ``sweep_sides``: grid sides of the sweeps (grid receivers only); ``base_side``: the adaptive base
    grid side (``RefineConfig.base_vertices``; grid receivers only)."""
    from harness.experiments.claims import PAPER_EQUAL_COUNT_SIDE, PAPER_UNIFORM_HQ_SIDE
    from prt.refine.subdivide import midpoint_vertex_counts

    if obj.grid is not None:
        eq, hq, base = PAPER_EQUAL_COUNT_SIDE ** 2, PAPER_UNIFORM_HQ_SIDE ** 2, int(base_side) ** 2
        sweep = tuple(int(s) ** 2 for s in sweep_sides)
        return Budgets(eq, hq, base, sweep, search_ladder(base, hq, (eq,) + sweep),
                       f"{PAPER_EQUAL_COUNT_SIDE} x {PAPER_EQUAL_COUNT_SIDE}",
                       f"{PAPER_UNIFORM_HQ_SIDE} x {PAPER_UNIFORM_HQ_SIDE}",
                       f"grid receiver {obj.name!r}: the paper's budgets (equal count {PAPER_EQUAL_COUNT_SIDE} x "
                       f"{PAPER_EQUAL_COUNT_SIDE} = {eq:,}, high quality {PAPER_UNIFORM_HQ_SIDE} x "
                       f"{PAPER_UNIFORM_HQ_SIDE} = {hq:,}, adaptive base {base_side} x {base_side} = {base:,}); "
                       f"the equal-quality search evaluates {len(search_ladder(base, hq, (eq,) + sweep))} budgets "
                       f"from {base:,} to {hq:,} (at most {LADDER_RATIO:g} x apart)")
    counts = midpoint_vertex_counts(obj.faces, obj.n_vertices, HIGH_QUALITY_LEVEL)
    base, eq, hq = counts[0], counts[EQUAL_COUNT_LEVEL], counts[HIGH_QUALITY_LEVEL]
    sweep = tuple(counts)
    ladder = search_ladder(base, hq, (eq,) + sweep)
    return Budgets(eq, hq, base, sweep, ladder, f"midpoint level {EQUAL_COUNT_LEVEL}",
                   f"midpoint level {HIGH_QUALITY_LEVEL}",
                   f"mesh receiver {obj.name!r} (no grid, so no N x N meshes): its own ladder of uniform midpoint "
                   f"levels {', '.join(f'{c:,}' for c in counts)} vertices (level 0 is its own mesh); equal count = "
                   f"level {EQUAL_COUNT_LEVEL} ({eq:,}), high quality = level {HIGH_QUALITY_LEVEL} ({hq:,}), the "
                   f"adaptive refinement starts from level 0 and the equal-quality search evaluates {len(ladder)} "
                   f"budgets from {base:,} to {hq:,} (at most {LADDER_RATIO:g} x apart)")
