"""Shared test helpers: where ../shared/assets is, diagnostic images on failure."""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[1]
SHARED = REPO.parent / "shared"
ASSETS = Path(os.environ.get("PRT_ASSETS", SHARED / "assets"))
FAILURES = REPO / "tests" / "_failures"


def asset(*parts) -> Path:
    """Path of a shared asset, or skip the test with the reason."""
    p = ASSETS.joinpath(*parts)
    if not p.exists():
        pytest.skip(f"shared asset {p} not present (../shared/assets is absent on this machine)")
    return p


def save_failure_image(name, img) -> Path:
    """Write a diagnostic PNG (tone-mapped) under tests/_failures/ and return its path."""
    from prt.io import tonemap, write_png

    FAILURES.mkdir(parents=True, exist_ok=True)
    p = FAILURES / f"{name}.png"
    img = np.asarray(img, np.float32)
    if img.ndim == 3:
        m = float(np.percentile(img, 99)) or 1.0
        write_png(p, tonemap(img, 0.9 / m))
    else:
        write_png(p, img / (img.max() or 1.0))
    return p
