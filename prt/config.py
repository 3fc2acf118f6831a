"""Settings of the PRT side (cube resolution, lighting terms, sparsification, renderer sampling),
validated once by :func:`check_config`."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from prt.basis import cubemap
from prt.transfer.matrix import DEFAULT_REL_THRESHOLD


@dataclass
class PRTConfig:
    """Settings of the PRT side."""

    R: int = 32
    """cube-map face resolution (power of two); the cube has 6 R^2 directions"""
    k: int | str = 200
    """lighting wavelet terms kept (non-linear approximation), or "all" """
    weighting: str = "area"
    """lighting term selection: "area" (Ng 2003's best below 1,000 terms) or "magnitude" """
    rel_threshold: float = DEFAULT_REL_THRESHOLD
    """transfer sparsification: drop coefficients below this fraction of the vertex's largest"""
    spp_side: int = 2
    """renderer supersampling: spp_side^2 jittered samples per pixel, box filtered"""
    env_supersample: int = 8
    """lat-long to cube projection: sub-texel samples per lat-long pixel width (8: a sub-pixel sun keeps its flux to 0.1 %)"""
    seed: int = 0
    """renderer jitter seed"""


def check_config(cfg: PRTConfig, prefix: str = "--") -> PRTConfig:
    """Raise :class:`InputError` naming the option (``prefix`` + field) for any bad setting; return ``cfg``.

    Run before anything is computed or written, so bad input leaves no output behind.
    """
    from prt.errors import InputError

    cubemap.check_resolution(cfg.R, f"{prefix}R")
    k = cfg.k
    if isinstance(k, str):
        if k != "all":
            raise InputError(f"{prefix}k: expected a count >= 0 or 'all', got {k!r}")
    elif isinstance(k, bool) or not isinstance(k, (int, np.integer)) or k < 0:
        raise InputError(f"{prefix}k: expected a count >= 0 or 'all', got {k!r}")
    if cfg.weighting not in ("area", "magnitude"):
        raise InputError(f"{prefix}weighting: expected 'area' or 'magnitude', got {cfg.weighting!r}")
    if not (np.isfinite(cfg.rel_threshold) and 0 <= cfg.rel_threshold <= 1):
        raise InputError(f"{prefix}rel-threshold: must be a fraction in [0, 1], got {cfg.rel_threshold}")
    for name in ("spp_side", "env_supersample"):
        v = getattr(cfg, name)
        if int(v) < 1:
            raise InputError(f"{prefix}{name.replace('_', '-')}: must be >= 1, got {v}")
    return cfg
