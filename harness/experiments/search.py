"""The equal-quality search of Fig. 3: the smallest adaptive mesh as good as uniform high quality.

Against Mitsuba, error is not monotone in the vertex count (PRT's own floor, the cube map's
resolution, dominates sharp-sun scenes), so the search assumes nothing about the shape of the curve:

1. every budget of one static ladder (:attr:`harness.experiments.budgets.Budgets.search`, known
   before anything is evaluated) is evaluated, once; every way of judging reads that one evaluation;
2. the answer is the smallest ladder budget of equal quality (:func:`harness.experiments.judging.equal_quality`
   against the target row), refined by bisection between the ladder budget below it (a miss) and it
   (a hit); the refinement keeps a verified hit as its upper end, so the answer is always a budget
   that was evaluated and reached the target;
3. no ladder budget of equal quality: no answer (None), never an early exit.
"""
from __future__ import annotations

import math
from typing import Callable, NamedTuple

from harness.experiments.judging import equal_quality

#: bisection steps between the last miss and the first hit, at most
MAX_REFINE_EVALS = 5


def refine_gap(lo: int) -> int:
    """The bisection stops when the bracket is at most this wide: 8 vertices or 2 % of its lower end."""
    return max(8, int(lo) // 50)


class Search(NamedTuple):
    """One search's answer and its trail."""

    found: int | None
    """the smallest budget found of equal quality, or None"""
    trail: list
    """``[(vertices, "hit (measure margin)" | "miss (...)"), ...]`` in the order judged: the ladder, then
    the bisection"""


def _mark(ok, decided, mg) -> str:
    return f"{'hit' if ok else 'miss'} ({decided} margin {mg[decided]:+.3g})"


def search_equal_quality(row_at: Callable[[int], dict], ladder, *, target_row, judged_by,
                         max_refine: int = MAX_REFINE_EVALS) -> Search:
    """Smallest budget whose row is of equal quality to ``target_row`` (judged ``judged_by``).

    row_at : vertices -> metrics row (the caller memoises: each budget is evaluated once);
    ladder : ascending budgets, every one judged (step 1 of the module).
    """
    from harness.experiments.judging import margins

    ladder = [int(n) for n in ladder]
    if not ladder or sorted(set(ladder)) != ladder:
        raise ValueError(f"search_equal_quality: the ladder must be ascending and unique, got {ladder}")
    trail = []

    def judge(n):
        row = row_at(n)
        ok, decided = equal_quality(row, target_row, judged_by=judged_by)
        trail.append((n, _mark(ok, decided, margins(row, target_row, judged_by=judged_by))))
        return ok

    hits = [judge(n) for n in ladder]
    if not any(hits):
        return Search(None, trail)
    i = hits.index(True)
    if i == 0:
        return Search(ladder[0], trail)
    lo, hi = ladder[i - 1], ladder[i]
    for _ in range(int(max_refine)):
        if hi - lo <= refine_gap(lo):
            break
        mid = int(round(math.sqrt(lo * hi)))
        if mid <= lo or mid >= hi:
            break
        if judge(mid):
            hi = mid
        else:
            lo = mid
    return Search(hi, trail)


def search_run(run, criterion, *, target_row, judged_by, ladder) -> Search:
    """:func:`search_equal_quality` on a :class:`~harness.experiments.run.SceneRun`: the adaptive mesh
    of ``criterion`` at each budget, evaluated (memoised) as experiment ``fig3_search``."""
    def row_at(n):
        return run.evaluate(run.variant("adaptive", criterion, n), "fig3_search")

    return search_equal_quality(row_at, ladder, target_row=target_row, judged_by=judged_by)
