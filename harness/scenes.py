"""Resolving a SCENE argument: ``default`` (the built-in scene) or a scene file."""
from __future__ import annotations

import os

from prt.errors import InputError


def load_scene(spec: str, width: int | None = None, height: int | None = None):
    """``default`` gives :func:`prt.scene.default_scene`; a path loads a TOML scene file."""
    from prt.scene import default_scene

    if spec in ("default", "builtin"):
        scene = default_scene()
    else:
        if not os.path.exists(spec):
            raise InputError(f"{spec}: scene file not found")
        from prt.scenefile import load_scene_file  # provided by the scene-file module

        scene = load_scene_file(spec)
    if width:
        scene.camera = scene.camera.resized(width, height)
    return scene
