"""Shared test helpers: where the assets are, diagnostic images on failure, a fake finished run."""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[1]
SHARED = REPO.parent / "shared"
#: the suite scenes' own assets, shipped in the repository (scenes/assets/SOURCES.md); PRT_ASSETS overrides
ASSETS = Path(os.environ.get("PRT_ASSETS", REPO / "scenes" / "assets"))
FAILURES = REPO / "tests" / "_failures"


def asset(*parts) -> Path:
    """Path of an asset: the shipped ones (:data:`ASSETS`), else ../shared/assets (the .exr copies and
    the full-resolution bunny live only there); skips the test with the reason when it is in neither."""
    for root in (ASSETS, SHARED / "assets"):
        p = root.joinpath(*parts)
        if p.exists():
            return p
    pytest.skip(f"asset {'/'.join(parts)} is neither shipped ({ASSETS}) nor in {SHARED / 'assets'}")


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


def report_run(name):
    """A finished reproduction run without Mitsuba, as :func:`harness.report.report.write_report` reads
    it: the built-in scene (3 x 3 ground, 8 x 8 pixels) named ``name`` (set in code, so it never passed
    the schema), a flat reference image, no experiment rows."""
    from types import SimpleNamespace

    from prt.scene.model import default_scene

    scene = default_scene(grid_vertices=3, width=8, height=8)
    scene.name = name
    ref = SimpleNamespace(image=np.full((8, 8, 3), 0.5, np.float32), mask=np.ones((8, 8), bool), spp=4,
                          variant="scalar_rgb", seconds=0.5)
    return SimpleNamespace(scene=scene, rows=[], images={}, cfg=SimpleNamespace(no_exr=True), skipped=[],
                           work={"rays": 0, "variants": 0, "references": 0}, reference=lambda: (ref, 0.01))
