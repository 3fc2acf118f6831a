"""Shared fixtures: a working Mitsuba variant (or a skip with the reason), the assets folder."""
from __future__ import annotations

import os
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
SHARED = REPO.parent / "shared"


@pytest.fixture(scope="session")
def mitsuba_variant():
    """``(mi, variant)`` from :func:`harness.mitsuba_env.setup_mitsuba`; skips when none works."""
    try:
        from harness.mitsuba.variant import setup_mitsuba

        return setup_mitsuba()
    except ImportError as exc:
        pytest.skip(f"Mitsuba is not installed ({exc})")
    except RuntimeError as exc:
        pytest.skip(f"no usable Mitsuba variant: {exc}")


@pytest.fixture(scope="session")
def assets() -> Path:
    """The suite's assets folder: PRT_ASSETS, else the copies shipped in scenes/assets."""
    p = Path(os.environ.get("PRT_ASSETS", REPO / "scenes" / "assets"))
    if not p.is_dir():
        pytest.skip(f"assets folder {p} is absent")
    return p


@pytest.fixture(scope="session")
def reference_cache(tmp_path_factory) -> str:
    """Disk cache for reference renders: .cache/reference in the repo (kept between runs, so a
    second test run renders nothing), or a temporary one when PRT_TEST_FRESH_CACHE is set."""
    if os.environ.get("PRT_TEST_FRESH_CACHE"):
        return str(tmp_path_factory.mktemp("reference"))
    return str(REPO / ".cache" / "reference")
