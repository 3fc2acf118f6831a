"""Shared fixtures: a working Mitsuba variant (or a skip with the reason), the assets folder,
the backend configurations available here (:func:`backend`)."""
from __future__ import annotations

import os
from pathlib import Path

import pytest

from prt import backends

REPO = Path(__file__).resolve().parents[1]
SHARED = REPO.parent / "shared"

#: backend configurations (test id -> names passed to prt.backends.use), in the order tried
BACKEND_CONFIGS = {"reference": (), "numba": ("numba",), "numba+embree": ("numba", "embree")}


def _available_configs() -> list:
    return [cid for cid, names in BACKEND_CONFIGS.items() if all(backends.available(n) for n in names)]


@pytest.fixture(params=_available_configs())
def backend(request):
    """Each backend configuration available on this machine, one test per configuration:
    ``reference`` (no optional backend), ``numba``, ``numba+embree``; a configuration whose backends
    are not installed is left out (no skip). Yields the tuple of enabled backend names, ``()`` for the
    reference (``"numba" in backend`` says whether the numba kernels are on). The test runs inside
    ``prt.backends.use(*names)``; the previous choice is restored on teardown."""
    names = BACKEND_CONFIGS[request.param]
    with backends.use(*names):
        assert backends.active() == names
        yield names


@pytest.fixture(scope="session")
def mitsuba_variant():
    """``(mi, variant)`` from :func:`harness.mitsuba.variant.setup_mitsuba`; skips when none works."""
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
