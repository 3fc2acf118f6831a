"""The equal-quality search of Fig. 3: the smallest adaptive mesh as good as uniform 101 x 101."""
from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from harness.experiments.run import SceneRun


def _base_vertex_count(run) -> int:
    """Vertices of the adaptive refinement's base mesh (the smallest adaptive mesh there is)."""
    from prt.refine.config import RefineConfig

    rec = run.scene.objects[run.index]
    if rec.grid is not None:
        return int(RefineConfig().base_vertices) ** 2
    return rec.n_vertices


def _search_equal_quality(run: SceneRun, criterion, *, target, metric, lo, hi, max_evals=5):
    """Smallest adaptive vertex count in [lo, hi] whose ``metric`` is no worse than ``target``
    (bisection on the vertex count, assuming error falls as vertices grow). Returns
    ``(vertices or None, [(vertices, value), ...])``."""
    better = (lambda x: x <= target) if metric != "ssim" else (lambda x: x >= target)
    if not np.isfinite(target):
        return None, []
    trail = []

    def val(n):
        row = run.evaluate(run.variant("adaptive", criterion, n), "fig3_search")
        trail.append((n, row[metric]))
        return row[metric]

    if not better(val(hi)):
        return None, trail
    if better(val(lo)):
        return lo, trail
    for _ in range(max_evals):
        if hi - lo <= max(8, lo // 50):
            break
        mid = int(round(math.sqrt(lo * hi)))
        if better(val(mid)):
            hi = mid
        else:
            lo = mid
    return hi, trail
