"""SceneRun (harness/experiments/run.py) works on its own copy of the scene it is given."""
from __future__ import annotations

import copy
import os

from harness.experiments.config import ReproduceConfig
from harness.experiments.run import SceneRun
from prt.scene.model import default_scene


def test_scene_run_leaves_the_callers_scene_and_camera_unchanged(tmp_path):
    scene = default_scene(grid_vertices=5, width=200, height=200)
    camera = scene.camera
    before = copy.deepcopy(camera)
    cfg = ReproduceConfig(quick=True, R=4, width=96, cache_dir=os.fspath(tmp_path)).resolved()
    run = SceneRun(scene, cfg)
    assert (run.scene.camera.width, run.scene.camera.height) == (96, 96)
    assert scene.camera is camera and camera == before  # the caller's camera: same object, same fields
    assert (scene.camera.width, scene.camera.height) == (200, 200)
    assert run.scene is not scene


def _tiny(tmp_path, **kw):
    return ReproduceConfig(quick=True, R=4, width=24, spp=4, cache_dir=os.fspath(tmp_path), **kw).resolved()


def test_metrics_use_the_one_eroded_mask(tmp_path, mitsuba_variant):
    """issue 12, finding 6: every comparison against Mitsuba uses metrics.coverage_mask (full coverage,
    eroded by DEFAULT_ERODE pixels) and the reference's mask; the old `coverage >= 1 & ref.mask` skipped
    the erosion."""
    import numpy as np

    from harness.evaluation import metrics

    run = SceneRun(default_scene(grid_vertices=5), _tiny(tmp_path))
    row = run.evaluate(run.variant("uniform", "-", 121), "x", keep_image=True, name="u")
    rr, _, mask, ref = run.images["u"]
    eroded = metrics.coverage_mask(rr) & ref.mask
    assert np.array_equal(mask, eroded)
    assert (((rr.coverage >= 1.0) & ref.mask) & ~eroded).any()  # the erosion removes pixels here
    assert row["rmse"] == metrics.rmse(rr.image, ref.image, eroded)


def test_each_mesh_is_measured_once_and_each_row_written_once(tmp_path, mitsuba_variant, monkeypatch):
    """issue 12, finding 1: the search's budgets and the experiments share one evaluation per (mesh,
    environment); one row per (experiment, method, criterion, setting, environment)."""
    import dataclasses

    import prt.render.raster as raster

    run = SceneRun(default_scene(grid_vertices=5), _tiny(tmp_path))
    renders = []
    real = raster.render
    monkeypatch.setattr(raster, "render", lambda *a, **k: renders.append(1) or real(*a, **k))
    v = run.variant("adaptive", "paper", 500)
    r1 = run.evaluate(v, "fig3_search")
    r2 = run.evaluate(v, "fig3_search")
    r3 = run.evaluate(dataclasses.replace(v, setting="500 vertices, equal quality (mesh error)"), "fig3")
    assert len(renders) == 1 and r1 is r2 and len(run.rows) == 2
    assert {k: r3[k] for k in r1 if k not in ("experiment", "setting")} == \
        {k: r1[k] for k in r1 if k not in ("experiment", "setting")}
    for k in ("mesh_ssim", "mesh_flip", "floor_rmse", "near_rmse", "far_rmse", "near_mesh_rmse", "rmse_tol"):
        assert k in r1
    assert r1["reference_converged"] in ("yes", "no")
    assert r1["kb_per_vertex"] == r1["data_bytes"] / 500 / 1e3 and r1["data_bytes_lossy"] < r1["data_bytes"]
    assert r1["scene_data_bytes"] > r1["data_bytes"]
