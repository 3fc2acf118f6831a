"""Scene files: TOML on disk -> :class:`prt.scene.Scene` in memory.

The format is documented in ``scenes/README.md``. In short::

    name = "bunny"                          # optional (default: the file's stem)
    assets = "../../shared/assets"          # optional: what ${ASSETS} means (relative to this file);
                                            # the environment variable PRT_ASSETS overrides it
    [environment]
    file = "${ASSETS}/envmaps/rooitou_park_1k.exr"   # or sky = { sun_elevation = 20, sun_azimuth = 40 }
    rotate_y = 0.0
    [[environment.alternates]]              # other environments (relighting experiment)
    file = "..."
    [camera]
    origin = [0, 2, 3]  target = [0, 0, 0]  up = [0, 1, 0]  fov = 40  width = 256  height = 256
    [[object]]
    name = "ground"
    grid = { size = 2.0, vertices = 41 }    # or file / icosphere / box / torus
    albedo = [0.8, 0.8, 0.8]
    refine = true                           # several objects may: they share one budget
    [refine]                                # optional: the scene's refinement defaults
    criterion = "family"  priority = "auto"  family = { rotations = 19, window_deg = 45 }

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
import unicodedata
from typing import Annotated, Literal

import numpy as np
from pydantic import AfterValidator, BaseModel, BeforeValidator, ConfigDict, Field, model_validator

from prt.lighting.envmap import procedural_sky

#: largest image side accepted (pixels)
MAX_RESOLUTION = 8192


#: largest procedural grid side (vertices); 1025^2 is about 1.05 M vertices (hours of precompute)
MAX_GRID_VERTICES = 1025


#: largest icosphere subdivision level (level 7: 163,842 vertices)
MAX_ICOSPHERE_SUBDIVISIONS = 7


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


#: largest radiance a procedural sky's colours may take (as ``sun_irradiance``'s bound: the lighting's wavelet
#: coefficients, sums over the map of radiance x solid angle, stay finite in float64 and the relit sums in float32)
MAX_RADIANCE = 1e12

#: largest |rotate_y| in degrees: beyond it a float's rotation keeps too few digits of the angle (1e18 turned a sky
#: black)
MAX_ROTATE_DEG = 1e6

Radiance = Annotated[tuple[float, float, float], _vec3(0.0, MAX_RADIANCE, f"finite numbers in [0, {MAX_RADIANCE:g}]")]


Extents = Annotated[tuple[float, float, float], _vec3(0.0, math.inf, "finite numbers > 0", positive=True)]


#: longest scene, object or environment name accepted (characters)
MAX_NAME_LENGTH = 200


#: Unicode categories refused in names: control (C0, DEL, C1), format (bidi overrides, zero-width),
#: line and paragraph separators
_BAD_CATEGORIES = ("Cc", "Cf", "Zl", "Zp")


def name_problem(text: str) -> str | None:
    """Why ``text`` cannot be a scene, object or environment name, or None.

    Names become file and folder names of the outputs (through :func:`harness.paths.safe_name`), so
    a name may not be empty, contain a path separator (``/``, ``\\``) or ``..``, be ``.``, contain a
    control or format character (NUL, newline, a bidi override, ...), or exceed
    :data:`MAX_NAME_LENGTH` characters. Any other text is fine (spaces, brackets, ``=``, non-ASCII).
    """
    if not text.strip():
        return "must not be empty"
    if "/" in text or "\\" in text:
        return f"must not contain a path separator ('/' or '\\'): names become output file names, got {_short(text)}"
    if ".." in text or text == ".":
        return f"must not contain '..' or be '.': names become output file names, got {_short(text)}"
    bad = next((c for c in text if unicodedata.category(c) in _BAD_CATEGORIES), None)
    if bad is not None:
        return (f"must not contain control characters (found U+{ord(bad):04X}): names become output file "
                f"names, got {_short(text)}")
    if len(text) > MAX_NAME_LENGTH:
        return f"must be at most {MAX_NAME_LENGTH} characters, got {len(text)}"
    return None


def _check_name(text: str) -> str:
    why = name_problem(text)
    if why is not None:
        raise ValueError(why)
    return text


#: a scene, object or environment name (see :func:`name_problem`)
Name = Annotated[str, AfterValidator(_check_name)]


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


_SKY_DEFAULTS = {k: p.default for k, p in inspect.signature(procedural_sky).parameters.items()}


class SkySpec(_Model):
    """:func:`prt.lighting.envmap.procedural_sky` parameters (keys left out take its defaults)."""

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
    rotate_y: float = _finite(default=0.0, ge=-MAX_ROTATE_DEG, le=MAX_ROTATE_DEG)
    name: Name | None = None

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
    name: Name | None = None
    grid: GridSpec | None = None
    file: str | None = None
    icosphere: IcosphereSpec | None = None
    box: BoxSpec | None = None
    torus: TorusSpec | None = None
    scale: float = _finite(default=1.0, gt=0.0, le=1e9)
    rotate_y: float = _finite(default=0.0, ge=-MAX_ROTATE_DEG, le=MAX_ROTATE_DEG)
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


#: most rotations a lighting family may have (one every half degree over a full turn)
MAX_FAMILY_ROTATIONS = 720


class FamilySpec(_Model):
    """``[refine.family]``: :class:`prt.refine.config.Family` (keys left out take its defaults)."""

    rotations: int = Field(19, ge=1, le=MAX_FAMILY_ROTATIONS)
    window_deg: float = _finite(default=45.0, ge=0.0, le=180.0)
    alternates: bool = False
    sun_elevations_deg: list[Annotated[float, Field(allow_inf_nan=False, ge=-90.0, le=90.0)]] = \
        Field(default_factory=list, max_length=32)
    weights: Literal["equal", "relative"] = "relative"
    own_weight: float = _finite(default=1.0, ge=0.0, le=1e6)


class RefineSpec(_Model):
    """``[refine]``: the scene's defaults for :class:`prt.refine.config.RefineConfig` (command-line
    options override them)."""

    criterion: Literal["paper", "lighting", "family", "midpoint"] | None = None
    priority: Literal["auto", "eps", "sqrt_area", "area_rms", "screen"] | None = None
    alpha: float | None = _finite(default=None, ge=0.0, le=1e6)
    split: Literal["red_green", "edge"] | None = None
    edge_min_angle_deg: float | None = _finite(default=None, ge=0.0, lt=30.0)
    min_edge: float | None = _finite(default=None, ge=0.0)
    flip: bool | None = None
    family: FamilySpec | None = None


class SceneSpec(_Model):
    name: Name | None = None
    description: str | None = None
    assets: str | None = None
    environment: EnvironmentSpec
    camera: CameraSpec = CameraSpec()
    object: list[ObjectSpec] = Field(min_length=1, max_length=1024)
    refine: RefineSpec | None = None

    @model_validator(mode="after")
    def _objects(self):
        fam = self.refine.family if self.refine is not None else None
        if fam is not None and fam.sun_elevations_deg and self.environment.sky is None:
            raise ValueError("refine.family.sun_elevations_deg: the environment is a map (file), not a procedural "
                             "sky; only a sky's sun can be moved (leave it out, or use environment.sky)")
        names = [self.object_name(i) for i in range(len(self.object))]
        dup = sorted({n for n in names if names.count(n) > 1})
        if dup:
            raise ValueError(f"object: names must be unique, {dup[0]!r} is used twice")
        return self

    def object_name(self, i: int) -> str:
        o = self.object[i]
        return o.name if o.name is not None else f"object{i}"

