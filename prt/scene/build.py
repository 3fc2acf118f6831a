"""Validated scene spec -> :class:`prt.scene.Scene`: environments, meshes, placement; the public
:func:`load_scene_file` and :func:`load_scene_text`."""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from prt.errors import InputError, one_line
from prt.geometry import mesh as _mesh
from prt.geometry.meshio import load_mesh_file
from prt.geometry.shapes import box_mesh, torus_mesh
from prt.lighting.envmap import procedural_sky, read_envmap, rotation_y
from prt.scene.assets import _missing_hint, _resolve
from prt.scene.parse import parse_scene_text, read_scene_spec
from prt.scene.schema import EnvSourceSpec, ObjectSpec, SceneSpec

#: decoded environment maps and baked skies, keyed by file identity / parameters
_ENV_CACHE: dict = {}

def _read_env_cached(path: Path) -> np.ndarray:
    st = path.stat()
    key = (os.fspath(path), st.st_mtime_ns, st.st_size)
    if key not in _ENV_CACHE:
        _ENV_CACHE[key] = read_envmap(path)
        while len(_ENV_CACHE) > 8:
            _ENV_CACHE.pop(next(iter(_ENV_CACHE)))
    return _ENV_CACHE[key].copy()


def _sky_cached(params: tuple) -> np.ndarray:
    key = ("sky", params)
    if key not in _ENV_CACHE:
        _ENV_CACHE[key] = procedural_sky(**dict(params))
        while len(_ENV_CACHE) > 8:
            _ENV_CACHE.pop(next(iter(_ENV_CACHE)))
    return _ENV_CACHE[key].copy()


def _build_env(src: EnvSourceSpec, spec, base, where, field):
    from prt.scene.model import Environment

    sky = None
    if src.sky is not None:
        given = src.sky.model_dump(exclude_unset=True)
        sky = tuple(sorted(src.sky.model_dump().items()))
        img = _sky_cached(sky)
        name = "sky(" + ", ".join(f"{k}={_fmt(v)}" for k, v in given.items()) + ")"
    else:
        p, uses = _resolve(src.file, spec, base, where, f"{field}.file")
        if not p.is_file():
            raise InputError(f"{where}: {field}.file: environment file not found: {p}{_missing_hint(uses)}")
        try:
            img = _read_env_cached(p)
        except InputError as exc:
            raise InputError(one_line(f"{where}: {field}.file: {exc}")) from None
        name = p.stem
    if src.name is not None:
        name = src.name
    elif src.rotate_y:
        name = f"{name} rotate_y={src.rotate_y:g}"
    return Environment(img, float(src.rotate_y), name, sky=sky)


def _fmt(v):
    if isinstance(v, float):
        return f"{v:g}"
    if isinstance(v, tuple):
        return "[" + ", ".join(_fmt(x) for x in v) + "]"
    return str(v)


def _transform(p, n, o: ObjectSpec):
    """Uniform scale, then rotate_y, then ``place``, then translate. ``p, n : (n, 3) float64``."""
    p = p * o.scale
    if o.rotate_y:
        R = rotation_y(o.rotate_y)
        p = p @ R.T
        n = _mesh.normalize(n @ R.T)
    if o.place != "none":
        lo, hi = p.min(axis=0), p.max(axis=0)
        c = (lo + hi) / 2
        if o.place == "on_ground":
            c[1] = lo[1]
        p = p - c
    return p + np.asarray(o.translate, np.float64), n


def _build_object(i: int, o: ObjectSpec, spec: SceneSpec, base: Path, where: str):
    from prt.scene.model import SceneObject, make_grid_object, make_icosphere_object

    name = spec.object_name(i)
    albedo = np.asarray(o.albedo, np.float64)
    field = f"object[{i}]"
    if o.grid is not None:
        return make_grid_object(name, o.grid.size, o.grid.vertices, o.albedo, o.refine)
    if o.icosphere is not None:
        s = make_icosphere_object(name, o.icosphere.radius, o.icosphere.subdivisions, (0.0, 0.0, 0.0), o.albedo)
        p, n, f = s.positions, s.normals, s.faces
    elif o.box is not None:
        p, f, n = box_mesh(o.box.size, o.box.segments)
    elif o.torus is not None:
        t = o.torus
        p, f, n = torus_mesh(t.major_radius, t.minor_radius, t.major_sections, t.minor_sections)
    else:
        path, uses = _resolve(o.file, spec, base, where, f"{field}.file")
        if not path.is_file():
            raise InputError(f"{where}: {field}.file: mesh file not found: {path}{_missing_hint(uses)}")
        p, f = load_mesh_file(path, o.weld, where, f"{field}.file")
        n = _mesh.vertex_normals(p, f)
    p, n = _transform(np.asarray(p, np.float64), np.asarray(n, np.float64), o)
    if not np.isfinite(p).all():
        raise InputError(f"{where}: {field}.scale: positions overflow after scale/translate (scale {o.scale:g})")
    return SceneObject(name, np.ascontiguousarray(p), np.asarray(f, np.int64), np.ascontiguousarray(n), albedo, o.refine)


def build_scene(spec: SceneSpec, base_dir, where: str = "scene"):
    """A validated :class:`SceneSpec` -> :class:`prt.scene.Scene`; files are relative to ``base_dir``."""
    from prt.scene.model import Camera, Scene

    base = Path(base_dir).resolve()
    env = _build_env(spec.environment, spec, base, where, "environment")
    extra = [_build_env(a, spec, base, where, f"environment.alternates[{i}]")
             for i, a in enumerate(spec.environment.alternates)]
    objects = [_build_object(i, o, spec, base, where) for i, o in enumerate(spec.object)]
    c = spec.camera
    cam = Camera(tuple(c.origin), tuple(c.target), tuple(c.up), float(c.fov), int(c.width), int(c.height))
    name = spec.name if spec.name is not None else (Path(where).stem if where else "scene")
    refine = {}
    if spec.refine is not None:
        refine = spec.refine.model_dump(exclude_none=True, exclude_unset=True)
        if spec.refine.family is not None:
            fam = spec.refine.family.model_dump(exclude_unset=True)
            if "sun_elevations_deg" in fam:
                fam["sun_elevations_deg"] = tuple(fam["sun_elevations_deg"])
            refine["family"] = fam
    return Scene(name, objects, cam, env, path=where, extra_environments=extra, refine=refine)


def load_scene_file(path):
    """Read, validate and build a TOML scene file: :class:`prt.scene.Scene`.

    Raises :class:`InputError` with one line naming the file and the field for any problem
    (syntax, unknown/missing keys, types, ranges, missing or unreadable assets, bad meshes).
    """
    where = os.fspath(path)
    spec = read_scene_spec(where)
    return build_scene(spec, Path(where).resolve().parent, where)


def load_scene_text(text: str, base_dir=".", where: str = "scene"):
    """:func:`load_scene_file` for TOML text (files relative to ``base_dir``)."""
    return build_scene(parse_scene_text(text, where), base_dir, where)
