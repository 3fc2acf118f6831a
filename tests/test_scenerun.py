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
