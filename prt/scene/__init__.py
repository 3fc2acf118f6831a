"""Scenes: the in-memory model (:mod:`~prt.scene.model`) and TOML scene files, read in three steps:
text -> validated spec (:mod:`~prt.scene.parse` with the pydantic :mod:`~prt.scene.schema`), asset
paths (:mod:`~prt.scene.assets`), spec -> :class:`~prt.scene.model.Scene` (:mod:`~prt.scene.build`).
The format is documented in scenes/README.md."""
from prt.scene.assets import list_suite_scenes, scene_assets_missing
from prt.scene.build import build_scene, load_scene_file, load_scene_text
from prt.scene.model import (Camera, Environment, Scene, SceneObject, default_scene, make_grid_object,
                             make_icosphere_object)
from prt.scene.parse import parse_scene_text

__all__ = ["Camera", "Environment", "Scene", "SceneObject", "default_scene", "make_grid_object",
           "make_icosphere_object", "list_suite_scenes", "scene_assets_missing", "build_scene", "load_scene_file",
           "load_scene_text", "parse_scene_text"]
