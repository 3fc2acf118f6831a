"""In-memory scene: objects (triangle meshes with albedo), camera, environment.

Both the PRT pipeline and the Mitsuba reference are built from the very same arrays held here.
"""
from __future__ import annotations

import dataclasses
import hashlib
from dataclasses import dataclass, field

import numpy as np

from prt.geometry import mesh as _mesh


@dataclass
class Camera:
    """Mitsuba ``perspective`` sensor: ``to_world = look_at(origin, target, up)``, fov in degrees along x."""

    origin: tuple = (0.0, 2.0, 3.0)
    """camera position (world)"""
    target: tuple = (0.0, 0.0, 0.0)
    """point the camera looks at"""
    up: tuple = (0.0, 1.0, 0.0)
    """up vector"""
    fov: float = 40.0
    """field of view in degrees along the x axis"""
    width: int = 256
    """image width in pixels"""
    height: int = 256
    """image height in pixels"""

    def resized(self, width: int, height: int | None = None) -> "Camera":
        """Same view at another resolution (height keeps the aspect ratio unless given)."""
        if height is None:
            height = max(1, round(width * self.height / self.width))
        return dataclasses.replace(self, width=int(width), height=int(height))


@dataclass
class SceneObject:
    """A triangle mesh with a diffuse albedo.

    positions : (n, 3) float64; faces : (m, 3) int64; normals : (n, 3) float64 unit vertex normals.
    """

    name: str
    positions: np.ndarray
    faces: np.ndarray
    normals: np.ndarray
    albedo: np.ndarray = field(default_factory=lambda: np.array([0.8, 0.8, 0.8]))
    """(3,) float64 diffuse reflectance in [0, 1]"""
    refine: bool = False
    """whether subdivision works on this object (the receiver)"""
    grid: tuple | None = None
    """(size, vertices_per_side) when the object is a procedural grid plane, so a uniform mesh of
    any N x N can be rebuilt exactly"""

    @property
    def n_vertices(self) -> int:
        return len(self.positions)

    def with_mesh(self, positions, faces, normals=None) -> "SceneObject":
        """A copy with other geometry (normals recomputed when not given)."""
        if normals is None:
            normals = _mesh.vertex_normals(positions, faces)
        return dataclasses.replace(self, positions=np.asarray(positions, np.float64),
                                   faces=np.asarray(faces, np.int64), normals=np.asarray(normals, np.float64))


@dataclass
class Environment:
    """A lat-long environment map in Mitsuba's ``envmap`` convention (see :mod:`prt.lighting.envmap`)."""

    latlong: np.ndarray
    """(H, W, 3) float32 radiance"""
    rotate_y: float = 0.0
    """degrees about +y (the emitter's to_world)"""
    name: str = "environment"
    sky: tuple | None = None
    """for a procedural sky, the sorted ``(name, value)`` parameters of
    :func:`prt.lighting.envmap.procedural_sky` that made ``latlong`` (so a lighting family can move its
    sun); None for a map read from a file"""

    def key(self) -> str:
        """Content hash (pixels and rotation) for caches."""
        h = hashlib.sha256(np.ascontiguousarray(self.latlong, np.float32).tobytes())
        h.update(repr((self.latlong.shape, float(self.rotate_y))).encode())
        return h.hexdigest()[:16]


def rotated(env: Environment, degrees: float) -> Environment:
    """``env`` turned by ``degrees`` more about +y (a new Environment; ``env`` itself for 0, so the
    unrotated member of a family is the scene's own lighting, same key)."""
    d = float(degrees)
    if d == 0.0:
        return env
    return dataclasses.replace(env, rotate_y=float(env.rotate_y) + d, name=f"{env.name} rotated {d:+g}°")


def with_sun_elevation(env: Environment, elevation_deg: float) -> Environment:
    """The procedural sky ``env`` re-made with its sun at ``elevation_deg`` (InputError for a map)."""
    from prt.errors import InputError
    from prt.lighting.envmap import procedural_sky

    if env.sky is None:
        raise InputError(f"family.sun_elevations_deg: environment {env.name!r} is a map, not a procedural sky "
                         f"(only a sky's sun can be moved)")
    params = dict(env.sky)
    if float(params.get("sun_elevation", 0.0)) == float(elevation_deg):
        return env
    params["sun_elevation"] = float(elevation_deg)
    return dataclasses.replace(env, latlong=procedural_sky(**params), sky=tuple(sorted(params.items())),
                               name=f"{env.name} sun {float(elevation_deg):g}° up")


@dataclass
class Scene:
    name: str
    objects: list
    camera: Camera
    environment: Environment
    path: str | None = None
    """the scene file it came from, if any"""
    extra_environments: list = field(default_factory=list)
    """other Environments to test relighting under (the alternates)"""
    refine: dict = field(default_factory=dict)
    """the scene file's ``[refine]`` defaults: RefineConfig field -> value (``family`` a dict of Family
    fields); :meth:`prt.refine.config.RefineConfig.for_scene` applies them"""

    def meshes(self):
        """``[(positions, faces), ...]`` of every object, in order (geometry id = index)."""
        return [(o.positions, o.faces) for o in self.objects]

    def scale(self) -> float:
        """Diagonal of the scene's bounding box (for ray offsets)."""
        p = np.concatenate([o.positions for o in self.objects])
        return float(np.linalg.norm(p.max(0) - p.min(0))) or 1.0

    def receiver_index(self) -> int:
        """Index of the object that subdivision refines (the first with ``refine``; else 0)."""
        for i, o in enumerate(self.objects):
            if o.refine:
                return i
        return 0

    def refined_indices(self) -> list:
        """Indices of every object with ``refine`` (they share one refinement budget); the receiver
        alone when none is flagged."""
        out = [i for i, o in enumerate(self.objects) if o.refine]
        return out or [self.receiver_index()]

    def replace_object(self, index: int, obj: SceneObject) -> "Scene":
        objs = list(self.objects)
        objs[index] = obj
        return dataclasses.replace(self, objects=objs)

    def key(self) -> str:
        """Content hash of geometry, albedos, camera and environment."""
        h = hashlib.sha256()
        for o in self.objects:
            for a in (o.positions, o.faces, o.normals, o.albedo):
                h.update(np.ascontiguousarray(a).tobytes())
        h.update(repr(dataclasses.astuple(self.camera)).encode())
        h.update(self.environment.key().encode())
        return h.hexdigest()[:16]


def make_grid_object(name="ground", size=2.0, vertices=41, albedo=(0.8, 0.8, 0.8), refine=True) -> SceneObject:
    """A procedural ``vertices x vertices`` plane in y = 0 with normals +y."""
    p, f = _mesh.grid_plane(size, vertices)
    n = np.tile([0.0, 1.0, 0.0], (len(p), 1))
    return SceneObject(name, p, f, n, np.asarray(albedo, np.float64), refine, grid=(float(size), int(vertices)))


def make_icosphere_object(name="sphere", radius=0.3, subdivisions=3, center=(0.0, 0.3, 0.0),
                          albedo=(0.6, 0.6, 0.6)) -> SceneObject:
    """A trimesh icosphere with exact sphere normals."""
    import trimesh

    s = trimesh.creation.icosphere(subdivisions=subdivisions, radius=radius)
    n = np.asarray(s.vertices, np.float64) / radius
    p = np.asarray(s.vertices, np.float64) + np.asarray(center, np.float64)
    return SceneObject(name, p, np.asarray(s.faces, np.int64), _mesh.normalize(n), np.asarray(albedo, np.float64))


#: the built-in default scene's parameters (also written out as scenes/paper.toml)
DEFAULT_SUN = dict(sun_elevation=30.0, sun_azimuth=60.0)


def default_scene(grid_vertices: int = 41, width: int = 256, height: int = 256) -> Scene:
    """The built-in scene, no files: a 2 x 2 ground grid of ``grid_vertices``^2 vertices (the paper's
    41 x 41 = 1,681) with a sphere resting just above it, under a procedural sky with a small sun."""
    from prt.lighting.envmap import procedural_sky

    ground = make_grid_object("ground", 2.0, grid_vertices, (0.8, 0.8, 0.8), refine=True)
    sphere = make_icosphere_object("sphere", 0.3, 3, (0.0, 0.32, 0.0), (0.6, 0.6, 0.6))
    cam = Camera((0.0, 2.2, 2.6), (0.0, 0.0, 0.0), (0.0, 1.0, 0.0), 45.0, width, height)
    env = Environment(procedural_sky(512, **DEFAULT_SUN), 0.0, "sky(sun_elevation=30, sun_azimuth=60)",
                      sky=tuple(sorted(dict(width=512, **DEFAULT_SUN).items())))
    return Scene("default", [ground, sphere], cam, env)
