"""The backend switch itself (prt.backends): PRT_BACKENDS, use(), active(), and that every kernel
loader honours it (a run with PRT_BACKENDS=none loads no numba)."""
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from prt import backends
from prt.backends import BACKENDS, ENV

REPO = Path(__file__).resolve().parents[1]

ALL = frozenset(BACKENDS)


@pytest.mark.parametrize("text,want", [
    (None, ALL), ("", ALL), (" , ", ALL),
    ("none", frozenset()), ("NONE", frozenset()), ("reference", frozenset()),
    ("numba", {"numba"}), ("numba,embree", ALL), (" Embree , numba ", ALL), ("numba,numba", {"numba"}),
])
def test_environment_variable_parsing(monkeypatch, text, want):
    """Unset or empty: all backends; ``none`` (or ``reference``): none; else the listed ones."""
    if text is None:
        monkeypatch.delenv(ENV, raising=False)
    else:
        monkeypatch.setenv(ENV, text)
    assert backends.requested() == frozenset(want)
    assert backends.active() == tuple(n for n in BACKENDS if n in want and backends.available(n))


@pytest.mark.parametrize("text", ["bogus", "numba,bogus", "numba;embree", "none,numba"])
def test_unknown_backend_in_the_environment_names_the_variable(monkeypatch, text):
    monkeypatch.setenv(ENV, text)
    with pytest.raises(ValueError, match=f"^{ENV}: unknown backend .*; choose from numba, embree, or none$"):
        backends.requested()
    with pytest.raises(ValueError, match=ENV):
        backends.enabled("numba")


def test_unknown_backend_names_in_code():
    with pytest.raises(ValueError, match=r"^prt\.backends\.use: unknown backend 'cuda'; choose from numba, embree"):
        backends.use("cuda")
    for f in (backends.enabled, backends.available):
        with pytest.raises(ValueError, match="unknown backend 'cuda'; choose from numba, embree"):
            f("cuda")


def test_use_as_nested_context_managers_restores_each_previous_choice(monkeypatch):
    monkeypatch.setenv(ENV, "none")
    assert backends.requested() == frozenset() and backends.active() == ()
    with backends.use("numba", "embree") as outer:
        assert isinstance(outer, backends.use)
        assert backends.requested() == ALL
        with backends.use("numba"):
            assert backends.requested() == {"numba"}
            assert not backends.enabled("embree")
            with backends.use():
                assert backends.requested() == frozenset() and backends.active() == ()
                assert not backends.enabled("numba")
            assert backends.requested() == {"numba"}
        assert backends.requested() == ALL
    assert backends.requested() == frozenset()  # the environment decides again
    monkeypatch.setenv(ENV, "numba")
    assert backends.requested() == {"numba"}  # read when asked, not at import


def test_use_restores_when_the_block_raises(monkeypatch):
    monkeypatch.setenv(ENV, "none")
    with pytest.raises(KeyError):
        with backends.use("numba"):
            raise KeyError("inside")
    assert backends.requested() == frozenset()


def test_use_as_a_call_holds_until_changed(monkeypatch):
    """A plain call sets the choice until the next one; the enclosing ``with`` block's exit drops
    the plain calls made inside it too."""
    monkeypatch.setenv(ENV, "none")
    with backends.use():
        backends.use("numba")
        assert backends.requested() == {"numba"}
        backends.use("embree", "numba")
        assert backends.requested() == ALL
        backends.use()
        assert backends.requested() == frozenset()
        backends.use("numba")
        assert backends.requested() == {"numba"}
    assert backends.requested() == frozenset()


def test_active_names_the_enabled_backends_in_registry_order():
    with backends.use("embree", "numba"):
        want = tuple(n for n in ("numba", "embree") if backends.available(n))
        assert backends.active() == want
        assert all(backends.enabled(n) for n in want)
    with backends.use():
        assert backends.active() == () and not any(backends.enabled(n) for n in BACKENDS)


#: the kernel loaders: (module, uncached loader, the kernel module it imports)
LOADERS = [
    ("prt.transfer.precompute", "_load_kernels", "prt.backends.transfer_kernels"),
    ("prt.relight.product", "_load_kernel", "prt.backends.relight_kernels"),
    ("prt.refine.criteria", "_load_kernels", "prt.backends.edge_kernels"),
    ("prt.lighting.projection", "_load_project", "prt.backends.cube_kernels"),
]


@pytest.mark.parametrize("module,loader,kernels", LOADERS, ids=[m.rsplit(".", 1)[1] for m, _, _ in LOADERS])
def test_a_kernel_that_fails_to_import_loads_as_none(monkeypatch, module, loader, kernels):
    """A kernel module that fails to import (numba installed but broken) gives None, not an error:
    the caller then runs the reference code. The cached loaders are not touched: this calls the
    loading function itself (``__wrapped__``)."""
    import importlib

    load = getattr(importlib.import_module(module), loader)
    monkeypatch.setitem(sys.modules, kernels, None)
    assert load.__wrapped__() is None


#: a small full run: precompute, adaptive refinement (both criteria), relight, cube projection, and
#: each kernel loader; prints whether numba (or any kernel module) was imported
_RUN = r"""
import json, sys
import numpy as np
from prt import backends
from prt.config import PRTConfig
from prt.lighting import envmap as em, projection as proj
from prt.lighting.coefficients import lighting_coefficients
from prt.refine import criteria
from prt.refine.adaptive import refine_scene
from prt.refine.config import RefineConfig
from prt.relight import product
from prt.scene.model import default_scene
from prt.transfer import precompute
from prt.transfer.context import PrecomputeContext, occluders

scene = default_scene(grid_vertices=7, width=16, height=16)
g = scene.objects[0]
tr = precompute.compute_transfer(g.positions, g.normals, PrecomputeContext.for_scene(scene, PRTConfig(R=4)), caster=occluders(scene))
cube = proj.from_latlong(em.procedural_sky(32, sun_elevation=30.0, sun_azimuth=100.0), 4, 20.0)
L = lighting_coefficients(cube)
for criterion in ("paper", "lighting"):
    res = refine_scene(scene, RefineConfig(method="adaptive", criterion=criterion, vertices=80, base_vertices=7), PRTConfig(R=4), lighting=L)
B = product.relight(res.transfer, L, np.array([0.5, 0.6, 0.7]))
B2 = product.relight(tr, L, layout=True)
precompute.warmup(); criteria.warmup()
loaders = [precompute._kernels(), product.numba_kernel(), criteria._kernels(), proj._numba_project()]
print(json.dumps({"active": list(backends.active()), "numba": "numba" in sys.modules,
                  "kernel_modules": sorted(m for m in sys.modules if m.startswith("prt.backends.") and m.endswith("_kernels")),
                  "loaders": [x is not None for x in loaders], "finite": bool(np.isfinite(B).all() and np.isfinite(B2).all())}))
"""


def _run_with(env_value: str) -> dict:
    env = dict(os.environ, **{ENV: env_value})
    out = subprocess.run([sys.executable, "-c", _RUN], cwd=REPO, env=env, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    return json.loads(out.stdout.strip().splitlines()[-1])


def test_prt_backends_none_loads_no_numba():
    """PRT_BACKENDS=none is honoured by every step (the precompute, the refinement's criteria, the
    relight and the cube projection): numba is never imported, every loader returns None. (The
    criteria once ignored the old PRT_NO_NUMBA switch.)"""
    got = _run_with("none")
    assert got == {"active": [], "numba": False, "kernel_modules": [], "loaders": [False] * 4, "finite": True}


@pytest.mark.skipif(not backends.available("numba"), reason="numba is not installed: nothing to load")
def test_prt_backends_numba_loads_every_kernel():
    """The same run with PRT_BACKENDS=numba loads numba and every kernel module (so the check above
    can fail)."""
    got = _run_with("numba")
    assert got == {"active": ["numba"], "numba": True, "loaders": [True] * 4, "finite": True,
                   "kernel_modules": sorted(k for _, _, k in LOADERS)}


def test_lighting_memo_depends_on_no_history():
    """The memoised lighting of an environment is the one the current backend computes, whichever
    backend filled the memo first (the numba and numpy projections differ in float32 rounding)."""
    from prt.lighting.coefficients import _LIGHTING_CACHE, lighting
    from prt.scene.model import Environment
    from prt.lighting.envmap import procedural_sky

    env = Environment(procedural_sky(64, sun_elevation=21.0, sun_azimuth=33.0), 17.0, "memo-test")
    _LIGHTING_CACHE.clear()
    with backends.use():
        fresh_ref = lighting(env, 8).cube
    _LIGHTING_CACHE.clear()
    with backends.use("numba"):
        lighting(env, 8)  # fills the memo first (the reference path where numba is absent)
    with backends.use():
        assert np.array_equal(lighting(env, 8).cube, fresh_ref)


def test_embree_alone_is_not_active():
    """The direct Embree calls are made from inside the numba kernel: without numba they are off."""
    with backends.use("embree"):
        assert not backends.enabled("embree") and "embree" not in backends.active()
