"""Settings of the PRT side (cube resolution, lighting terms, sparsification, renderer sampling),
validated once by :func:`check_config`."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from prt.basis import cubemap
from prt.errors import InputError, check_choice
from prt.lighting.coefficients import Weighting, check_k
from prt.transfer.compact import DEFAULT_STORAGE, Storage
from prt.transfer.matrix import DEFAULT_REL_THRESHOLD, check_rel_threshold


@dataclass
class PRTConfig:
    """Settings of the PRT side."""

    R: int = 32
    """cube-map face resolution (power of two); the cube has 6 R^2 directions"""
    k: int | str = 200
    """lighting wavelet terms kept (non-linear approximation), or "all" """
    weighting: Weighting = "area"
    """lighting term selection: "area" (Ng 2003's best below 1,000 terms) or "magnitude" """
    rel_threshold: float = DEFAULT_REL_THRESHOLD
    """transfer sparsification: drop coefficients below this fraction of the vertex's largest"""
    storage: Storage = DEFAULT_STORAGE
    """stored transfer format: "float16" (half-precision values scaled per vertex, 2 bytes a non-zero, and a per-vertex bit mask of its texels or uint16 texel indices, whichever is smaller) or "float32" (the reference: 8 bytes a non-zero)"""
    spp_side: int = 2
    """renderer supersampling: spp_side^2 jittered samples per pixel, box filtered"""
    env_supersample: int = 8
    """lat-long to cube projection: sub-texel samples per lat-long pixel width (8: a sub-pixel sun keeps its flux to 0.1 %)"""
    seed: int = 0
    """renderer jitter seed"""


#: the largest sample count: Mitsuba 3 takes it as a 32-bit unsigned integer
MAX_SPP = 2 ** 32 - 1
#: the largest sampler seed: Mitsuba's is a 32-bit unsigned integer too, and the harness renders a second image at
#: the seed plus an offset of about 10^6 to measure a reference's noise, so the seed stays below 2^31
MAX_SEED = 2 ** 31 - 1


def check_seed(seed, name: str = "--seed") -> int:
    """``seed`` as an int when it is a whole number in ``0 .. MAX_SEED``; else an InputError naming ``name``."""
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or not 0 <= int(seed) <= MAX_SEED:
        raise InputError(f"{name}: must be a whole number in 0 .. {MAX_SEED}, got {seed!r}")
    return int(seed)


def check_spp(spp, name: str = "--spp") -> int:
    """``spp`` as an int when it is a whole number in ``1 .. MAX_SPP``; else an InputError naming ``name``."""
    if isinstance(spp, bool) or not isinstance(spp, (int, np.integer)) or not 1 <= int(spp) <= MAX_SPP:
        raise InputError(f"{name}: must be a whole number of samples in 1 .. {MAX_SPP}, got {spp!r}")
    return int(spp)


def check_config(cfg: PRTConfig, prefix: str = "--") -> PRTConfig:
    """Raise :class:`InputError` naming the option (``prefix`` + field) for any bad setting; return ``cfg``.

    Run before anything is computed or written, so bad input leaves no output behind.
    """
    cubemap.check_resolution(cfg.R, f"{prefix}R")
    check_k(cfg.k, f"{prefix}k")
    check_choice(f"{prefix}weighting", cfg.weighting, Weighting)
    check_rel_threshold(cfg.rel_threshold, f"{prefix}rel-threshold")
    check_choice(f"{prefix}storage", cfg.storage, Storage)
    check_seed(cfg.seed, f"{prefix}seed")
    for name in ("spp_side", "env_supersample"):
        v = getattr(cfg, name)
        if int(v) < 1:
            raise InputError(f"{prefix}{name.replace('_', '-')}: must be >= 1, got {v}")
    return cfg
