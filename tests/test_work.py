"""Leave out what a scene does not need: tests count the work done (rays cast, transfers, renders)."""
from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np

from harness.experiments.config import ReproduceConfig
from harness.experiments.run import SceneRun
from prt.config import PRTConfig
from prt.pipeline import scene_transfers
from prt.refine.adaptive import refine_scene
from prt.refine.config import RefineConfig
from prt.scene.model import Camera, Environment, Scene, default_scene, make_grid_object
from prt.transfer.context import can_occlude
from tests.helpers import REPO

#: white furnace at R = 4: texel-centre cosine quadrature against the exact hemisphere integral (measured 2.1e-2)
WHITE_FURNACE_RTOL = 3e-2


def _plane_only_scene():
    env = Environment(np.ones((8, 16, 3), np.float32), 0.0, "white")
    return Scene("plane", [make_grid_object("ground", 2.0, 11)], Camera(width=16, height=16), env)


def test_nothing_can_occlude_casts_no_rays():
    s = _plane_only_scene()
    assert not can_occlude(s)
    (t,) = scene_transfers(s, PRTConfig(R=4))
    assert t.rays == 0
    # V = 1 under a white environment: B = albedo * integral of cos / pi over the hemisphere = albedo
    from prt.lighting.coefficients import lighting
    from prt.pipeline import vertex_colors

    (c,) = vertex_colors(s, [t], lighting(s.environment, 4).kept)
    assert np.allclose(c, 0.8, rtol=WHITE_FURNACE_RTOL)
    res = refine_scene(s, RefineConfig(method="adaptive", vertices=200, base_vertices=11), PRTConfig(R=4))
    assert res.stats["rays"] == 0 and res.stats["caster_rays"] == 0 and res.scene.objects[0].n_vertices == 200


def test_an_occluder_makes_rays_and_the_count_is_exact():
    s = default_scene(grid_vertices=5)
    assert can_occlude(s)
    ts = scene_transfers(s, PRTConfig(R=4))
    # one ray per (vertex, texel) with a positive cosine: 6 R^2 / 2 texels for the plane's +y normals
    assert ts[0].rays == 25 * 6 * 16 // 2


def test_non_refined_objects_precomputed_once_per_scene(tmp_path):
    cfg = ReproduceConfig(quick=True, R=4, cache_dir=os.fspath(tmp_path)).resolved()
    run = SceneRun(default_scene(), cfg)
    run.variant("uniform", "-", 121)
    run.variant("adaptive", "paper", 500)
    run.variant("adaptive", "lighting", 500)
    run.variant("adaptive", "paper", 500)  # memoised
    assert run.work["transfers"] == 1  # the sphere, once
    assert run.work["variants"] == 3
    sphere_rays = run.other_transfers()[1].rays
    assert run.work["rays"] == sphere_rays + sum(v.stats["rays"] for v in run._variants.values())


def test_render_never_imports_mitsuba(tmp_path):
    code = ("import sys, json; from harness.cli import main; "
            "rc = main(['render', 'default', '--width', '8', '--R', '4', '--out', sys.argv[1]]); "
            "print(json.dumps([rc, sorted(m for m in sys.modules if m.split('.')[0] in ('mitsuba', 'drjit'))]))")
    p = subprocess.run([sys.executable, "-c", code, os.fspath(tmp_path / "o")], cwd=REPO, capture_output=True,
                       text=True, timeout=120, env={**os.environ, "PYTHONPATH": os.fspath(REPO)})
    assert p.returncode == 0, p.stderr
    rc, mods = json.loads(p.stdout.strip().splitlines()[-1])
    assert rc == 0 and mods == []


def test_prt_never_imports_mitsuba():
    # every module of prt/, the optional kernels included
    code = ("import importlib, pkgutil, sys, prt; "
            "[importlib.import_module(m.name) for m in pkgutil.walk_packages(prt.__path__, 'prt.')]; "
            "print([m for m in sys.modules if m.split('.')[0] in ('mitsuba', 'drjit')])")
    p = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True, timeout=60)
    assert p.returncode == 0 and p.stdout.strip() == "[]", p.stdout + p.stderr


def test_references_reused_across_experiments_and_runs(tmp_path, mitsuba_variant):
    """Two SceneRuns (two 'runs') on one cache: the second renders nothing."""
    from harness.mitsuba import reference

    cfg = ReproduceConfig(quick=True, R=4, width=16, spp=4, cache_dir=os.fspath(tmp_path)).resolved()
    n0 = reference.render_count()
    run = SceneRun(default_scene(), cfg)
    run.reference()
    run.reference()  # a second experiment asks again
    first = reference.render_count() - n0
    assert first >= 1 and run.work["references"] == 1
    run2 = SceneRun(default_scene(), cfg)
    run2.reference()
    assert reference.render_count() - n0 == first and run2.work["references"] == 0


def test_only_requested_experiments_run(tmp_path, mitsuba_variant):
    from harness.experiments.run import run_scene

    cfg = ReproduceConfig(quick=True, R=4, width=16, spp=4, cache_dir=os.fspath(tmp_path), experiments="fig2",
                          criteria="paper")
    run = run_scene(default_scene(), cfg)
    assert {r["experiment"] for r in run.rows} == {"fig2"}
    assert len(run.rows) == 2  # uniform and adaptive-paper
    assert run.work["variants"] == 2
