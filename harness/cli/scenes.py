"""Resolving SCENE arguments: ``default`` (the built-in scene), a scene file, a shipped scene's name
(``bunny_rooitou`` for ``scenes/bunny_rooitou.toml``), or ``suite`` (every shipped scene, paper first).

A scene named alone whose assets are missing is an error (exit 2). Commands that run many scenes use
:func:`resolve_many` and skip such scenes with a one-line reason.
"""
from __future__ import annotations

import os

from prt.errors import InputError

#: SCENE values that mean the built-in scene
BUILTIN = ("default", "builtin")


#: SCENE values that mean every shipped scene
SUITE_WORDS = ("suite", "all")


def scene_path(spec: str) -> str:
    """The file behind a SCENE argument (``default`` stays ``default``)."""
    from prt.scene.assets import SCENES_DIR

    spec = os.fspath(spec)
    if spec in BUILTIN or os.path.exists(spec):
        return spec
    named = SCENES_DIR / f"{spec}.toml"
    if os.sep not in spec and "/" not in spec and not spec.endswith(".toml") and named.is_file():
        return os.fspath(named)
    shipped = ", ".join(p.stem for p in _suite())
    raise InputError(f"{spec}: scene file not found (give a .toml path, 'default', 'suite', or one of: {shipped})")


def _suite():
    from prt.scene.assets import list_suite_scenes

    return list_suite_scenes()


def load_scene(spec: str, width: int | None = None, height: int | None = None, *, max_memory=None):
    """``default`` gives :func:`prt.scene.default_scene`; otherwise a TOML scene file (or a shipped
    scene's name). Raises :class:`InputError` for anything wrong, missing assets included, and for
    a scene whose environments and procedural meshes alone need more memory than ``max_memory``
    (``--max-memory``; default: the memory available), before building it."""
    from prt.scene.model import default_scene

    check_size(width, "--width")
    check_size(height, "--height")
    path = scene_path(spec)
    if path in BUILTIN:
        scene = default_scene()
    else:
        from prt.scene.build import load_scene_file

        check_scene_memory(path, max_memory)
        scene = load_scene_file(path)
    if width is not None or height is not None:
        scene.camera = scene.camera.resized(width if width is not None else scene.camera.width, height)
    return scene


def check_size(v, where: str) -> None:
    """An image size from the command line: None (keep the scene's) or an integer in [1, MAX_RESOLUTION]."""
    from prt.scene.schema import MAX_RESOLUTION

    if v is None:
        return
    if isinstance(v, bool) or int(v) != v or not 1 <= int(v) <= MAX_RESOLUTION:
        raise InputError(f"{where}: must be an integer in [1, {MAX_RESOLUTION}] pixels, got {v}")


def resolve_many(specs) -> list:
    """SCENE arguments (``suite`` expands to the shipped scenes) -> ``[(path, skip_reason), ...]``.

    ``skip_reason`` is None for a scene that can run, else a one-line reason (its assets are missing).
    A scene file that is itself invalid raises :class:`InputError`.
    """
    from prt.scene.assets import scene_assets_missing

    out = []
    for spec in specs:
        paths = [os.fspath(p) for p in _suite()] if spec in SUITE_WORDS else [scene_path(spec)]
        for p in paths:
            out.append((p, None if p in BUILTIN else scene_assets_missing(p)))
    return out


def check_scene_memory(path, max_memory=None) -> None:
    """Refuse (one line) a scene file whose environments and procedural meshes need more memory than
    the limit (:func:`prt.memory.scene_build_estimate`), before any of it is built."""
    from pathlib import Path

    from prt import memory
    from prt.scene.assets import _asset_files
    from prt.scene.parse import read_scene_spec

    where = os.fspath(path)
    spec = read_scene_spec(where)
    files = [(f, p) for f, p, _ in _asset_files(spec, Path(where).resolve().parent, where) if f.startswith("environment")]
    memory.check(memory.scene_build_estimate(spec, files), memory.resolve_limit(max_memory), what=where,
                 change="the environments' sizes (sky width, supersample) or their number")


# ------------------------------------------------------------------------------------------------
# Mesh sizes on the command line: one meaning per option in every subcommand.
#   --side N      an N x N grid (grid receivers only)
#   --vertices N  a vertex count (a uniform mesh: N = n^2 of a grid, or a midpoint level's count of a mesh)


def add_side_option(p, what: str = "the receiver as a uniform N x N grid (grid receivers only)") -> None:
    """``--side N``: a grid side, the same option in every subcommand."""
    p.add_argument("--side", type=int, default=None, metavar="N", help=f"{what}; --vertices gives a count instead")


def uniform_counts(obj, levels: int = 6) -> list:
    """Vertex counts a uniform mesh of ``obj`` can have: ``n^2`` (n = 2 .. 10) for a grid object (any
    square works), else the counts of its midpoint levels 0 .. ``levels``."""
    from prt.refine.subdivide import midpoint_vertex_counts

    if obj.grid is not None:
        return [n * n for n in range(2, 11)]
    return midpoint_vertex_counts(obj.faces, obj.n_vertices, levels)


def uniform_level(obj, *, side=None, vertices=None, default_side: int = 41, default_level: int = 1) -> tuple:
    """``(n, label)``: the argument of :func:`prt.refine.uniform.uniform_object` for a uniform mesh of
    ``obj`` given ``--side`` or ``--vertices`` (a grid: ``n`` is the side; a mesh: the midpoint level),
    and a label such as ``"41 x 41 = 1,681 vertices"``. Neither given: ``default_side`` for a grid,
    midpoint level ``default_level`` for a mesh.

    ``--vertices`` is a count: an N x N grid is ``--side N``; the old ``--vertices <side>`` spelling of
    ``compare`` (a count no uniform mesh has) is a one-line error saying so."""
    import math

    if side is not None and vertices is not None:
        raise InputError(f"--side and --vertices: give one (--side {side} is {side * side:,} vertices)")
    if side is not None:
        if obj.grid is None:
            raise InputError(f"--side: receiver {obj.name!r} is a mesh, not a grid; give --vertices (its uniform "
                             f"midpoint levels have {', '.join(map(str, uniform_counts(obj)))} vertices)")
        if int(side) < 2:
            raise InputError(f"--side: need at least 2 vertices per side, got {side}")
        n = int(side)
        return n, f"{n} x {n} = {n * n:,} vertices"
    if vertices is None:
        if obj.grid is not None:
            return int(default_side), f"{default_side} x {default_side} = {default_side ** 2:,} vertices"
        c = uniform_counts(obj)[default_level]
        return int(default_level), f"midpoint level {default_level} = {c:,} vertices"
    v = int(vertices)
    if v < 1:
        raise InputError(f"--vertices: must be a positive count, got {v}")
    if obj.grid is not None:
        n = math.isqrt(v)
        if n * n == v and n >= 2:
            return n, f"{n} x {n} = {v:,} vertices"
        if v >= 2:
            raise InputError(f"--vertices is a vertex count now; for a {v} x {v} grid use --side {v} "
                             f"(a count of a uniform grid is a square: {max(n, 2) ** 2:,} or {(max(n, 2) + 1) ** 2:,})")
        raise InputError(f"--vertices: a uniform grid needs a square count >= 4, got {v}")
    counts = uniform_counts(obj)
    if v not in counts:
        raise InputError(f"--vertices: uniform midpoint levels of {obj.name!r} give {', '.join(map(str, counts))} "
                         f"vertices, got {v}")
    level = counts.index(v)
    return level, f"midpoint level {level} = {v:,} vertices"
