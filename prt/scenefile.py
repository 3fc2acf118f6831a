"""Scene files: TOML on disk -> :class:`prt.scene.Scene` in memory.

The format is documented in ``scenes/README.md``. In short::

    name = "bunny"                          # optional (default: the file's stem)
    assets = "../../shared/assets"          # optional: what ${ASSETS} means (relative to this file);
                                            # the environment variable PRT_ASSETS overrides it
    [environment]
    file = "${ASSETS}/envmaps/rooitou_park_1k.exr"   # or sky = { sun_elevation = 20, sun_azimuth = 40 }
    rotate_y = 0.0
    [[environment.alternates]]              # other environments (relighting robustness)
    file = "..."
    [camera]
    origin = [0, 2, 3]  target = [0, 0, 0]  up = [0, 1, 0]  fov = 40  width = 256  height = 256
    [[object]]
    name = "ground"
    grid = { size = 2.0, vertices = 41 }    # or file / icosphere / box / torus
    albedo = [0.8, 0.8, 0.8]
    refine = true

Validation is a pydantic v2 schema (unknown keys forbidden, strict types, finite numbers). Every
problem raises :class:`prt.errors.InputError` with one line ``"<file>: <field>: <what is wrong>"``,
e.g. ``scenes/x.toml: object[1].albedo: expected 3 numbers in [0, 1], got [0.5, 2.0, 0.5]``.

Public functions: :func:`load_scene_file`, :func:`scene_assets_missing`, :func:`list_suite_scenes`,
:func:`parse_scene_text` (text -> validated :class:`SceneSpec`, no files touched) and
:func:`build_scene` (spec -> Scene).
"""
from __future__ import annotations

import difflib
import inspect
import math
import os
import re
import tomllib
from pathlib import Path
from typing import Annotated, Literal

import numpy as np
from pydantic import BaseModel, BeforeValidator, ConfigDict, Field, ValidationError, model_validator

from . import mesh as _mesh
from .envmap import procedural_sky, read_envmap, rotation_y
from .errors import InputError

#: largest image side accepted (pixels)
MAX_RESOLUTION = 8192
#: largest procedural grid side (vertices); 1025^2 is about 1.05 M vertices (hours of precompute)
MAX_GRID_VERTICES = 1025
#: largest icosphere subdivision level (level 7: 163,842 vertices)
MAX_ICOSPHERE_SUBDIVISIONS = 7
#: the environment variable that overrides the ``assets`` key (what ``${ASSETS}`` expands to)
ASSETS_ENV = "PRT_ASSETS"
#: mesh formats accepted for ``file`` (read by trimesh)
MESH_EXTENSIONS = (".obj", ".ply", ".glb", ".gltf", ".stl", ".off")
#: the folder of the shipped scene files and the suite in order (paper first)
SCENES_DIR = Path(__file__).resolve().parents[1] / "scenes"
SUITE = ("paper.toml", "bunny_rooitou.toml", "spot_studio.toml", "potsdamer_overcast.toml")

_PLACEHOLDER = "${ASSETS}"


# ---------------------------------------------------------------------------------------------
# small value types with one-line messages


def _short(x, limit: int = 60) -> str:
    r = repr(x)
    r = r.replace("\n", "\\n")
    return r if len(r) <= limit else r[: limit - 3] + "..."


def _is_number(x) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool)


def _vec3(lo: float = -math.inf, hi: float = math.inf, what: str = "finite numbers", positive=False):
    def check(v):
        ok = isinstance(v, (list, tuple)) and len(v) == 3 and all(_is_number(c) and math.isfinite(c) for c in v)
        if ok:
            ok = all(lo <= c <= hi for c in v) and (not positive or all(c > 0 for c in v))
        if not ok:
            raise ValueError(f"expected 3 {what}, got {_short(v)}")
        return tuple(float(c) for c in v)

    return BeforeValidator(check)


#: largest coordinate magnitude accepted for positions and offsets
MAX_COORD = 1e9
Vec3 = Annotated[tuple[float, float, float], _vec3(-MAX_COORD, MAX_COORD, f"finite numbers in [-{MAX_COORD:g}, {MAX_COORD:g}]")]
Color = Annotated[tuple[float, float, float], _vec3(0.0, 1.0, "numbers in [0, 1]")]
Radiance = Annotated[tuple[float, float, float], _vec3(0.0, math.inf, "finite numbers >= 0")]
Extents = Annotated[tuple[float, float, float], _vec3(0.0, math.inf, "finite numbers > 0", positive=True)]


def _finite(**kw):
    return Field(allow_inf_nan=False, **kw)


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True, frozen=True)

    @model_validator(mode="before")
    @classmethod
    def _known_keys(cls, data):
        if not isinstance(data, dict):
            raise ValueError(f"expected a table (a [section] or {{ key = value, ... }}), got {_short(data)}")
        allowed = list(cls.model_fields)
        for k in data:
            if k not in allowed:
                close = difflib.get_close_matches(str(k), allowed, n=1)
                hint = f"did you mean {close[0]!r}? " if close else ""
                raise ValueError(f"unknown key {_short(k)} ({hint}allowed: {', '.join(allowed)})")
        return data


# ---------------------------------------------------------------------------------------------
# the schema

_SKY_DEFAULTS = {k: p.default for k, p in inspect.signature(procedural_sky).parameters.items()}


class SkySpec(_Model):
    """:func:`prt.envmap.procedural_sky` parameters (keys left out take its defaults)."""

    sun_elevation: float = _finite(default=_SKY_DEFAULTS["sun_elevation"], ge=-90.0, le=90.0)
    sun_azimuth: float = _finite(default=_SKY_DEFAULTS["sun_azimuth"])
    sun_radius_deg: float = _finite(default=_SKY_DEFAULTS["sun_radius_deg"], gt=0.0, le=45.0)
    sun_irradiance: float = _finite(default=_SKY_DEFAULTS["sun_irradiance"], ge=0.0, le=1e12)
    sky_radiance: Radiance = _SKY_DEFAULTS["sky_radiance"]
    ground_radiance: Radiance = _SKY_DEFAULTS["ground_radiance"]
    width: int = Field(_SKY_DEFAULTS["width"], ge=8, le=MAX_RESOLUTION)
    supersample: int = Field(_SKY_DEFAULTS["supersample"], ge=1, le=64)

    @model_validator(mode="after")
    def _even(self):
        if self.width % 2:
            raise ValueError(f"width: must be even (the lat-long is width/2 x width), got {self.width}")
        return self


class EnvSourceSpec(_Model):
    """One environment: a lat-long file or a procedural sky, rotated about +y."""

    file: str | None = None
    sky: SkySpec | None = None
    rotate_y: float = _finite(default=0.0)
    name: str | None = None

    @model_validator(mode="after")
    def _one_source(self):
        if (self.file is None) == (self.sky is None):
            got = "both" if self.file is not None else "neither"
            raise ValueError(f"give exactly one of 'file' (an .exr/.hdr lat-long) or 'sky' (procedural), got {got}")
        return self


class EnvironmentSpec(EnvSourceSpec):
    alternates: list[EnvSourceSpec] = Field(default_factory=list, max_length=32)


class CameraSpec(_Model):
    origin: Vec3 = (0.0, 2.0, 3.0)
    target: Vec3 = (0.0, 0.0, 0.0)
    up: Vec3 = (0.0, 1.0, 0.0)
    fov: float = _finite(default=40.0, gt=0.0, lt=180.0)
    width: int = Field(256, ge=1, le=MAX_RESOLUTION)
    height: int = Field(256, ge=1, le=MAX_RESOLUTION)

    @model_validator(mode="after")
    def _frame(self):
        f = np.subtract(self.target, self.origin)
        nf = float(np.linalg.norm(f))
        if not nf > 0:
            raise ValueError("origin and target are the same point: the camera has no viewing direction")
        nu = float(np.linalg.norm(self.up))
        if not nu > 0 or float(np.linalg.norm(np.cross(f / nf, np.divide(self.up, nu)))) < 1e-6:
            raise ValueError(f"up {list(self.up)} is zero or parallel to the viewing direction target - origin")
        return self


class GridSpec(_Model):
    size: float = _finite(default=2.0, gt=0.0, le=1e6)
    vertices: int = Field(41, ge=2, le=MAX_GRID_VERTICES)


class IcosphereSpec(_Model):
    radius: float = _finite(default=0.3, gt=0.0, le=1e6)
    subdivisions: int = Field(3, ge=0, le=MAX_ICOSPHERE_SUBDIVISIONS)


class BoxSpec(_Model):
    size: Extents = (1.0, 1.0, 1.0)
    """extents along x, y, z (centred at the origin)"""
    segments: int = Field(1, ge=1, le=256)
    """each face is a segments x segments grid of quads (two triangles each)"""


class TorusSpec(_Model):
    major_radius: float = _finite(default=0.3, gt=0.0, le=1e6)
    minor_radius: float = _finite(default=0.1, gt=0.0, le=1e6)
    major_sections: int = Field(48, ge=3, le=2048)
    minor_sections: int = Field(24, ge=3, le=2048)

    @model_validator(mode="after")
    def _ring(self):
        if self.minor_radius >= self.major_radius:
            raise ValueError(f"minor_radius ({self.minor_radius:g}) must be smaller than major_radius "
                             f"({self.major_radius:g})")
        return self


SHAPES = ("grid", "file", "icosphere", "box", "torus")
_TRANSFORM_KEYS = ("scale", "rotate_y", "translate", "place")


class ObjectSpec(_Model):
    name: str | None = None
    grid: GridSpec | None = None
    file: str | None = None
    icosphere: IcosphereSpec | None = None
    box: BoxSpec | None = None
    torus: TorusSpec | None = None
    scale: float = _finite(default=1.0, gt=0.0, le=1e9)
    rotate_y: float = _finite(default=0.0)
    translate: Vec3 = (0.0, 0.0, 0.0)
    place: Literal["none", "on_ground", "center"] = "none"
    albedo: Color = (0.8, 0.8, 0.8)
    refine: bool = False
    weld: bool = True

    @model_validator(mode="after")
    def _one_shape(self):
        given = [s for s in SHAPES if getattr(self, s) is not None]
        if len(given) != 1:
            raise ValueError(f"give exactly one shape of {', '.join(SHAPES)}; got "
                             f"{', '.join(given) if given else 'none'}")
        if self.grid is not None:
            bad = [k for k in _TRANSFORM_KEYS if k in self.model_fields_set]
            if bad:
                raise ValueError(f"{bad[0]}: a grid is always the plane y = 0 centred at the origin (so a uniform "
                                 f"N x N mesh can be rebuilt exactly); use grid.size instead, or a box")
        if "weld" in self.model_fields_set and self.file is None:
            raise ValueError("weld: only applies to a mesh file")
        return self

    @property
    def shape(self) -> str:
        return next(s for s in SHAPES if getattr(self, s) is not None)


class SceneSpec(_Model):
    name: str | None = None
    description: str | None = None
    assets: str | None = None
    environment: EnvironmentSpec
    camera: CameraSpec = CameraSpec()
    object: list[ObjectSpec] = Field(min_length=1, max_length=1024)

    @model_validator(mode="after")
    def _objects(self):
        refined = [i for i, o in enumerate(self.object) if o.refine]
        if len(refined) > 1:
            raise ValueError(f"object: only one object may have refine = true (the receiver), got objects {refined}")
        names = [self.object_name(i) for i in range(len(self.object))]
        dup = sorted({n for n in names if names.count(n) > 1})
        if dup:
            raise ValueError(f"object: names must be unique, {dup[0]!r} is used twice")
        return self

    def object_name(self, i: int) -> str:
        o = self.object[i]
        return o.name if o.name is not None else f"object{i}"


# ---------------------------------------------------------------------------------------------
# parsing


_TYPE_WORDS = {
    "float_type": "expected a number", "int_type": "expected an integer", "string_type": "expected a string",
    "bool_type": "expected true or false", "list_type": "expected an array", "finite_number":
    "expected a finite number", "literal_error": "expected one of", "int_from_float": "expected an integer",
}


def _loc(loc) -> str:
    out = ""
    for part in loc:
        if isinstance(part, int):
            out += f"[{part}]"
        else:
            out += ("." if out else "") + str(part)
    return out


def _describe(err) -> str:
    """One pydantic error dict -> ``"<field>: <message>"``."""
    loc, typ, msg = err["loc"], err["type"], err["msg"]
    where = _loc(loc)
    if typ == "missing":
        text = "missing required key"
        if loc == ("object",):
            text = "no objects: add at least one [[object]] table"
    elif typ == "value_error":
        text = msg.removeprefix("Value error, ")
        # validators that name a sub-field put it first: "width: must be even"
        m = re.match(r"^([a-z_]+): (.*)$", text)
        if m and m.group(1) in _field_names():
            where, text = f"{where}.{m.group(1)}" if where else m.group(1), m.group(2)
    elif typ == "list_type" and loc and loc[-1] in ("object", "alternates"):
        text = f"expected an array of tables: write [[{_loc(loc)}]] once per entry, got {_short(err['input'])}"
    elif typ == "literal_error":
        text = f"{msg.removeprefix('Input should be ')}, got {_short(err['input'])}"
        text = "expected " + text
    elif typ in _TYPE_WORDS:
        text = f"{_TYPE_WORDS[typ]}, got {_short(err['input'])}"
    else:
        text = msg.replace("Input should be", "must be")
        text = f"{text}, got {_short(err['input'])}"
    return f"{where}: {text}" if where else text


def _field_names() -> set:
    names = set()
    for m in (SkySpec, EnvSourceSpec, EnvironmentSpec, CameraSpec, GridSpec, IcosphereSpec, BoxSpec, TorusSpec,
              ObjectSpec, SceneSpec):
        names.update(m.model_fields)
    return names


def _one_line(s: str) -> str:
    return " ".join(str(s).split())


def parse_scene_text(text: str, where: str = "scene") -> SceneSpec:
    """Parse and validate TOML text (no file is read). ``where`` names the source in messages."""
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise InputError(_one_line(f"{where}: TOML syntax error: {exc}")) from None
    return validate_scene_dict(data, where)


def validate_scene_dict(data: dict, where: str = "scene") -> SceneSpec:
    """Validate an already parsed TOML document."""
    try:
        return SceneSpec.model_validate(data)
    except ValidationError as exc:
        errs = exc.errors()
        more = f" (and {len(errs) - 1} more problem{'s' if len(errs) > 2 else ''})" if len(errs) > 1 else ""
        raise InputError(_one_line(f"{where}: {_describe(errs[0])}{more}")) from None


def read_scene_spec(path) -> SceneSpec:
    """Read and validate a scene file (its assets are not touched)."""
    where = os.fspath(path)
    try:
        with open(where, "rb") as f:
            raw = f.read()
    except FileNotFoundError:
        raise InputError(f"{where}: scene file not found") from None
    except IsADirectoryError:
        raise InputError(f"{where}: is a directory, not a scene file") from None
    except OSError as exc:
        raise InputError(_one_line(f"{where}: cannot read scene file ({exc.strerror or exc})")) from None
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise InputError(f"{where}: not UTF-8 text (bad byte at offset {exc.start}); a scene file is TOML") from None
    return parse_scene_text(text, where)


# ---------------------------------------------------------------------------------------------
# paths


def _assets_dir(spec: SceneSpec, base: Path, where: str, field: str) -> Path:
    env = os.environ.get(ASSETS_ENV)
    if env:
        return Path(os.path.expanduser(env))
    if spec.assets is not None:
        p = Path(os.path.expanduser(spec.assets))
        return p if p.is_absolute() else base / p
    raise InputError(f"{where}: {field}: uses {_PLACEHOLDER} but neither the environment variable {ASSETS_ENV} "
                     f"nor the top-level key 'assets' says where the assets are")


def _resolve(p: str, spec: SceneSpec, base: Path, where: str, field: str) -> tuple[Path, bool]:
    """``(absolute path, uses_placeholder)`` of a file named in the scene."""
    uses = _PLACEHOLDER in p
    if uses:
        p = p.replace(_PLACEHOLDER, os.fspath(_assets_dir(spec, base, where, field)))
    if not p.strip():
        raise InputError(f"{where}: {field}: empty file name")
    q = Path(os.path.expanduser(p))
    if not q.is_absolute():
        q = base / q
    return Path(os.path.normpath(q)), uses


def _asset_files(spec: SceneSpec, base: Path, where: str):
    """Every file the scene needs: ``[(field, path, uses_placeholder), ...]``."""
    out = []
    env = spec.environment
    if env.file is not None:
        out.append(("environment.file", *_resolve(env.file, spec, base, where, "environment.file")))
    for i, a in enumerate(env.alternates):
        if a.file is not None:
            f = f"environment.alternates[{i}].file"
            out.append((f, *_resolve(a.file, spec, base, where, f)))
    for i, o in enumerate(spec.object):
        if o.file is not None:
            f = f"object[{i}].file"
            out.append((f, *_resolve(o.file, spec, base, where, f)))
    return out


def _missing_hint(uses_placeholder: bool) -> str:
    if uses_placeholder:
        return (f" (it is under {_PLACEHOLDER}: set {ASSETS_ENV} to the folder holding envmaps/ and meshes/, "
                f"or fix the 'assets' key)")
    return ""


def scene_assets_missing(path) -> str | None:
    """A one-line reason if a file the scene needs (environment, alternates, meshes) is absent, else None.

    For commands that run many scenes and skip those whose assets are not here. The scene file
    itself must be valid: a malformed file raises :class:`InputError` (that is a bug, not a skip).
    """
    where = os.fspath(path)
    spec = read_scene_spec(where)
    base = Path(where).resolve().parent
    for field, p, uses in _asset_files(spec, base, where):
        if not p.is_file():
            return f"{where}: {field}: {p} not found{_missing_hint(uses)}"
    return None


def list_suite_scenes() -> list[Path]:
    """The shipped scene files, in order: ``scenes/paper.toml`` first, then the suite scenes."""
    return [SCENES_DIR / n for n in SUITE]


# ---------------------------------------------------------------------------------------------
# building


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
    from .scene import Environment

    if src.sky is not None:
        given = src.sky.model_dump(exclude_unset=True)
        img = _sky_cached(tuple(sorted(src.sky.model_dump().items())))
        name = "sky(" + ", ".join(f"{k}={_fmt(v)}" for k, v in given.items()) + ")"
    else:
        p, uses = _resolve(src.file, spec, base, where, f"{field}.file")
        if not p.is_file():
            raise InputError(f"{where}: {field}.file: environment file not found: {p}{_missing_hint(uses)}")
        try:
            img = _read_env_cached(p)
        except InputError as exc:
            raise InputError(_one_line(f"{where}: {field}.file: {exc}")) from None
        name = p.stem
    if src.name is not None:
        name = src.name
    elif src.rotate_y:
        name = f"{name} rotate_y={src.rotate_y:g}"
    return Environment(img, float(src.rotate_y), name)


def _fmt(v):
    if isinstance(v, float):
        return f"{v:g}"
    if isinstance(v, tuple):
        return "[" + ", ".join(_fmt(x) for x in v) + "]"
    return str(v)


def _load_mesh_file(p: Path, weld: bool, where: str, field: str):
    """``(positions (n, 3) float64, faces (m, 3) int64)`` of a mesh file, duplicates welded."""
    import trimesh

    ext = p.suffix.lower()
    if ext not in MESH_EXTENSIONS:
        raise InputError(f"{where}: {field}: unsupported mesh format {ext or '(none)'!r} "
                         f"(use {', '.join(MESH_EXTENSIONS)})")
    if ext in (".obj", ".off"):
        try:
            with open(p, "rb") as fh:
                head = fh.read(1 << 20)
        except OSError as exc:
            raise InputError(_one_line(f"{where}: {field}: cannot read {p} ({exc.strerror or exc})")) from None
        if b"\0" in head:
            raise InputError(f"{where}: {field}: {p} is not a text {ext[1:].upper()} file (it holds binary data)")
        try:
            head.decode("utf-8")
        except UnicodeDecodeError as exc:
            if len(head) < (1 << 20) or exc.start < len(head) - 4:  # not a character cut at the read limit
                raise InputError(f"{where}: {field}: {p} is not UTF-8 text (bad byte at offset {exc.start})") from None
    try:
        m = trimesh.load(os.fspath(p), force="mesh", process=False)
        v = np.asarray(getattr(m, "vertices", np.zeros((0, 3))), dtype=np.float64)
        f = np.asarray(getattr(m, "faces", np.zeros((0, 3))), dtype=np.int64)
    except InputError:
        raise
    except Exception as exc:  # the readers raise many kinds of errors on corrupt files
        raise InputError(_one_line(f"{where}: {field}: cannot read mesh {p} ({type(exc).__name__}: {exc})")[:300]) \
            from None
    f = f.reshape(-1, 3) if f.size and f.ndim == 2 and f.shape[1] == 3 else f
    if f.ndim != 2 or f.shape[1] != 3 or len(f) == 0:
        raise InputError(f"{where}: {field}: {p} has no triangle faces (points or lines only, or empty)")
    try:
        v, f = _mesh.validate_mesh(v, f, f"{field}: {p}")
    except InputError as exc:
        raise InputError(f"{where}: {exc}") from None
    if weld:
        v, f = weld_vertices(v, f)
    else:
        v, f = drop_unreferenced(v, f)
    if len(f) == 0:
        raise InputError(f"{where}: {field}: {p} has only degenerate faces (each repeats a vertex)")
    return v, f


def weld_vertices(positions, faces):
    """Merge vertices at exactly the same position (OBJ files split them at UV seams), drop faces that
    then repeat a vertex and vertices no face uses. Keeps first-occurrence order.

    positions : (n, 3) float64, faces : (m, 3) int64 -> the same, smaller.
    """
    p = np.asarray(positions, np.float64)
    f = np.asarray(faces, np.int64)
    _, first, inv = np.unique(p, axis=0, return_index=True, return_inverse=True)
    order = np.argsort(first, kind="stable")  # unique rows sorted by first occurrence
    rank = np.empty_like(order)
    rank[order] = np.arange(len(order))
    f = rank[inv.reshape(-1)][f]
    p = p[first[order]]
    return drop_unreferenced(p, f)


def drop_unreferenced(positions, faces):
    """Drop faces with a repeated vertex index and vertices no face references (order kept)."""
    p = np.asarray(positions, np.float64)
    f = np.asarray(faces, np.int64)
    keep_f = (f[:, 0] != f[:, 1]) & (f[:, 1] != f[:, 2]) & (f[:, 2] != f[:, 0])
    f = f[keep_f]
    used = np.zeros(len(p), bool)
    used[f.ravel()] = True
    remap = np.cumsum(used) - 1
    return p[used], remap[f]


def box_mesh(size=(1.0, 1.0, 1.0), segments: int = 1):
    """An axis-aligned box centred at the origin with flat faces (vertices not shared between faces).

    Returns ``positions (6 (segments+1)^2, 3) float64, faces (12 segments^2, 3) int64, normals`` (same
    shape as positions, float64)
    with outward, counter-clockwise winding; each face is a ``segments x segments`` grid.
    """
    gp, gf = _mesh.grid_plane(1.0, segments + 1)  # y = 0, x, z in [-0.5, 0.5], normal +y
    rots = [np.eye(3), np.diag([1.0, -1.0, -1.0]),
            np.array([[0, 1, 0], [-1, 0, 0], [0, 0, 1]], float), np.array([[0, -1, 0], [1, 0, 0], [0, 0, 1]], float),
            np.array([[1, 0, 0], [0, 0, -1], [0, 1, 0]], float), np.array([[1, 0, 0], [0, 0, 1], [0, -1, 0]], float)]
    R = np.stack(rots)  # (6, 3, 3)
    nrm = R[:, :, 1]  # R @ +y
    p = np.einsum("fij,vj->fvi", R, gp) + 0.5 * nrm[:, None, :]  # (6, V, 3)
    p = p * np.asarray(size, np.float64)
    n = np.broadcast_to(nrm[:, None, :], p.shape)
    f = gf[None] + (np.arange(6) * len(gp))[:, None, None]
    return p.reshape(-1, 3), f.reshape(-1, 3).astype(np.int64), np.ascontiguousarray(n.reshape(-1, 3))


def torus_mesh(major_radius=0.3, minor_radius=0.1, major_sections=48, minor_sections=24):
    """A torus around the +y axis centred at the origin, with exact normals.

    Returns ``positions (M m, 3) float64, faces (2 M m, 3) int64, normals (M m, 3) float64`` for
    ``M = major_sections``, ``m = minor_sections``; outward counter-clockwise winding.
    """
    M, m = int(major_sections), int(minor_sections)
    phi = 2 * np.pi * np.arange(M) / M
    psi = 2 * np.pi * np.arange(m) / m
    P, S = np.meshgrid(phi, psi, indexing="ij")  # (M, m)
    n = np.stack([np.cos(S) * np.cos(P), np.sin(S), np.cos(S) * np.sin(P)], axis=-1)
    ring = np.stack([np.cos(P), np.zeros_like(P), np.sin(P)], axis=-1)
    p = major_radius * ring + minor_radius * n
    idx = np.arange(M * m).reshape(M, m)
    a, b = idx, np.roll(idx, -1, axis=0)  # next along phi
    c, d = np.roll(idx, -1, axis=1), np.roll(b, -1, axis=1)  # next along psi
    f = np.concatenate([np.stack([a, c, b], -1).reshape(-1, 3), np.stack([b, c, d], -1).reshape(-1, 3)])
    p, n = p.reshape(-1, 3), n.reshape(-1, 3)
    fn = np.cross(p[f[:, 1]] - p[f[:, 0]], p[f[:, 2]] - p[f[:, 0]])
    if np.einsum("ij,ij->", fn, n[f[:, 0]]) < 0:
        f = f[:, [0, 2, 1]]
    return p, f.astype(np.int64), n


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
    from .scene import SceneObject, make_grid_object, make_icosphere_object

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
        p, f = _load_mesh_file(path, o.weld, where, f"{field}.file")
        n = _mesh.vertex_normals(p, f)
    p, n = _transform(np.asarray(p, np.float64), np.asarray(n, np.float64), o)
    if not np.isfinite(p).all():
        raise InputError(f"{where}: {field}.scale: positions overflow after scale/translate (scale {o.scale:g})")
    return SceneObject(name, np.ascontiguousarray(p), np.asarray(f, np.int64), np.ascontiguousarray(n), albedo, o.refine)


def build_scene(spec: SceneSpec, base_dir, where: str = "scene"):
    """A validated :class:`SceneSpec` -> :class:`prt.scene.Scene`; files are relative to ``base_dir``."""
    from .scene import Camera, Scene

    base = Path(base_dir).resolve()
    env = _build_env(spec.environment, spec, base, where, "environment")
    extra = [_build_env(a, spec, base, where, f"environment.alternates[{i}]")
             for i, a in enumerate(spec.environment.alternates)]
    objects = [_build_object(i, o, spec, base, where) for i, o in enumerate(spec.object)]
    c = spec.camera
    cam = Camera(tuple(c.origin), tuple(c.target), tuple(c.up), float(c.fov), int(c.width), int(c.height))
    name = spec.name if spec.name is not None else (Path(where).stem if where else "scene")
    return Scene(name, objects, cam, env, path=where, extra_environments=extra)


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
