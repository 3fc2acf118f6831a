"""Settings and result of the subdivision of one scene object (:func:`prt.refine.refine_scene`)."""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from prt.errors import InputError, check_choice
from prt.refine import criteria as _crit
from prt.refine.criteria import Criterion
from prt.scene.model import Scene
from prt.transfer.matrix import Transfer


#: the subdivision methods: the one list of their names
Method = Literal["uniform", "adaptive"]


@dataclass
class RefineConfig:
    """Settings of the subdivision of the receiver object."""

    method: Method = "adaptive"
    """"uniform" (N x N grid / midpoint levels) or "adaptive" (Eq. 4 red-green refinement)"""
    criterion: Criterion = "paper"
    """adaptive eps: "paper" (Eq. 4, ||T_A - T_B||) or "lighting" (|(T_A - T_B) . L| radiance difference)"""
    vertices: int | None = None
    """budget: exact vertex count of the refined object (uniform: a square N^2 for a grid)"""
    threshold: float | None = None
    """threshold mode (the seed): refine until every eps <= threshold (or the vertex budget is reached)"""
    alpha: float = 0.0
    """Eq. 4 constant: eps is divided by 1 + alpha * angle(n_A, normalize(n_A + n_B + n_C)) (radians)"""
    base_vertices: int = 21
    """adaptive base grid N x N for a grid object. 21 nests in the uniform grids 41, 81, 161 (one red level
    of 21 x 21 is exactly 41 x 41, so adaptive-1681 could reproduce uniform-41) and leaves 3/4 of a 1,681
    budget to adapt. Measured on the default scene (R=16, k=200, image RMSE on the ground against uniform
    161 x 161): lighting criterion 0.012 with base 21 against 0.086 with base 11 (uniform 41 x 41: 0.090);
    the 0.2 spacing of 11 x 11 misses the thin end of the sun's shadow, which no vertex criterion can see"""
    growth: float = 0.5
    """budget mode: a pass adds at most this fraction of the current vertex count"""
    max_vertices: int = 200_000
    """threshold mode without a budget: stop at this many vertices"""
    max_passes: int = 100
    """stop after this many passes"""


@dataclass
class RefineResult:
    scene: Scene
    """scene with the refined object replaced"""
    index: int
    """which object was refined"""
    transfer: Transfer
    """transfer of the refined object's vertices (rows = its vertices, in order)"""
    stats: dict = field(default_factory=dict)
    """passes, vertices, triangles, rays, transfer_s (its rays included), bookkeeping_s, total_s, min_angle_deg, eps_max, ..."""


def _check(cfg: RefineConfig):
    check_choice("method", cfg.method, Method)
    check_choice("criterion", cfg.criterion, Criterion)
    if cfg.vertices is not None and int(cfg.vertices) < 1:
        raise InputError(f"vertices: must be a positive count, got {cfg.vertices}")
    if cfg.threshold is not None and not (cfg.threshold >= 0 and np.isfinite(cfg.threshold)):
        raise InputError(f"threshold: must be a finite number >= 0, got {cfg.threshold}")
    if not (0 < cfg.growth):
        raise InputError(f"growth: must be > 0, got {cfg.growth}")
    _crit.combine(np.zeros(0), np.zeros((0, 3), np.int64), np.zeros((0, 3)), cfg.alpha)  # validates alpha
