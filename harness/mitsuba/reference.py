"""Mitsuba 3 ground truth of an in-memory :class:`prt.scene.Scene`.

The reference is built from the very same arrays the PRT side uses (docs/conventions.md): every object's
``positions``, ``faces`` and per-vertex ``normals`` go into an ``mi.Mesh`` through ``mi.traverse``
(the normals as ``vertex_normals``, so Mitsuba's shading normal is the barycentric interpolation of
PRT's per-vertex normals), a one-sided ``diffuse`` BSDF with the object's albedo, an ``envmap``
emitter from the float32 lat-long pixels with ``to_world = rotate(+y, rotate_y)``, a ``perspective``
sensor (look_at, fov along x) on an ``hdrfilm`` with a ``box`` filter and float32 RGB, the ``direct``
integrator (direct light with visibility: what PRT computes) and the ``independent`` sampler.

Renders are cached on disk as float32 EXR under a key that hashes everything the image depends on
(scene content, resolution, spp, seed, variant, Mitsuba version, this module's format version, and the
frame the image was rendered in).

A ground truth that has not converged is no ground truth: :func:`converged_reference` measures the
reference's own noise (two seeds) against :data:`MAX_REFERENCE_REL_NOISE`, raises spp within
:data:`MAX_REFERENCE_SPP`, and renders in a rigidly rotated frame (:class:`Frame`) where the
environment's brightest part sits near a pole of the map, where Mitsuba's envmap sampling cannot find it.
"""
from __future__ import annotations

import hashlib
import json
import os
import time
from dataclasses import dataclass, field

import numpy as np

from harness.mitsuba.frame import Frame, reference_frame, rotated_scene
from harness.mitsuba.variant import setup_mitsuba
from prt.errors import InputError

#: bump when the way a reference is built changes, so old cache entries are not reused
FORMAT_VERSION = 1


#: default cache directory (relative to the working directory)
DEFAULT_CACHE = ".cache/reference"


#: number of Mitsuba renders actually run in this process (cache hits do not count)
RENDER_COUNT = 0


def render_count() -> int:
    """How many Mitsuba renders (images or AOVs) this process has run, cache hits excluded."""
    return RENDER_COUNT


@dataclass
class ReferenceResult:
    image: np.ndarray
    """(H, W, 3) float32 linear radiance"""
    variant: str
    spp: int
    seed: int
    seconds: float
    """wall time of the Mitsuba render (of the original render when read from the cache)"""
    aov: dict = field(default_factory=dict)
    """pixel-centre hit data: ``shape_index (H, W) int32`` (-1 on a miss), ``prim_index (H, W) int32``,
    ``position (H, W, 3) float32``, ``geo_normal (H, W, 3) float32``"""
    cache_path: str | None = None
    cached: bool = False
    """True when the image came from the disk cache"""
    frame: "Frame | None" = None
    """the rigidly rotated frame the image was rendered in (:class:`Frame`); None: the scene's own"""

    @property
    def rotated_deg(self) -> float:
        """degrees of the frame's rotation (0.0: the scene's own frame)"""
        return 0.0 if self.frame is None else float(self.frame.degrees)

    @property
    def frame_name(self) -> str:
        return "scene" if self.frame is None else self.frame.name

    @property
    def mask(self) -> np.ndarray:
        """``(H, W) bool``: the pixel-centre ray hits geometry (from the AOV)."""
        return self.aov["shape_index"] >= 0


def _check_scene(scene) -> None:
    cam = scene.camera
    if int(cam.width) < 1 or int(cam.height) < 1:
        raise InputError(f"camera: width and height must be >= 1, got {cam.width} x {cam.height}")
    if not (0 < float(cam.fov) < 180):
        raise InputError(f"camera.fov: must be in (0, 180) degrees, got {cam.fov}")
    for o in scene.objects:
        if len(o.faces) == 0:
            raise InputError(f"object {o.name}: has no faces")
        if o.normals.shape != o.positions.shape:
            raise InputError(f"object {o.name}: normals {o.normals.shape} do not match positions {o.positions.shape}")


def mitsuba_mesh(mi, obj, index: int = 0):
    """An ``mi.Mesh`` holding exactly ``obj.positions``, ``obj.faces`` and ``obj.normals``, with a
    ``diffuse`` BSDF of ``obj.albedo``."""
    p = np.ascontiguousarray(obj.positions, np.float32)
    f = np.ascontiguousarray(obj.faces, np.uint32)
    n = np.ascontiguousarray(obj.normals, np.float32)
    m = mi.Mesh(f"{index:03d}_{obj.name}", len(p), len(f), has_vertex_normals=True)
    params = mi.traverse(m)
    params["vertex_positions"] = mi.Float(p.ravel())
    params["vertex_normals"] = mi.Float(n.ravel())
    params["faces"] = mi.UInt32(f.ravel())
    params.update()
    m.set_bsdf(mi.load_dict({"type": "diffuse",
                             "reflectance": {"type": "rgb", "value": [float(x) for x in obj.albedo]}}))
    return m


def sensor_dict(mi, camera, spp: int, seed: int, sampler: str = "independent") -> dict:
    """``perspective`` sensor with box-filtered float32 RGB ``hdrfilm``."""
    T = mi.ScalarTransform4f()
    smp = {"type": sampler, "sample_count": int(spp), "seed": int(seed)}
    if sampler == "stratified":
        smp["jitter"] = False
    return {
        "type": "perspective",
        "fov": float(camera.fov),
        "fov_axis": "x",
        "to_world": T.look_at(origin=[float(x) for x in camera.origin], target=[float(x) for x in camera.target],
                              up=[float(x) for x in camera.up]),
        "film": {"type": "hdrfilm", "width": int(camera.width), "height": int(camera.height),
                 "rfilter": {"type": "box"}, "pixel_format": "rgb", "component_format": "float32"},
        "sampler": smp,
    }


def emitter_dict(mi, environment) -> dict:
    """``envmap`` from the float32 lat-long pixels, rotated ``rotate_y`` degrees about +y."""
    img = np.ascontiguousarray(environment.latlong, np.float32)
    return {"type": "envmap", "bitmap": mi.Bitmap(img),
            "to_world": mi.ScalarTransform4f().rotate(axis=[0, 1, 0], angle=float(environment.rotate_y))}


def scene_dict(mi, scene, spp: int = 64, seed: int = 0, integrator: dict | None = None,
               sampler: str = "independent") -> dict:
    """The Mitsuba scene dictionary of ``scene`` (shape keys ``shape_000``, ... in object order, so
    Mitsuba's shape_index follows PRT's object index)."""
    d = {"type": "scene", "integrator": integrator or {"type": "direct"},
         "sensor": sensor_dict(mi, scene.camera, spp, seed, sampler), "emitter": emitter_dict(mi, scene.environment)}
    for i, o in enumerate(scene.objects):
        d[f"shape_{i:03d}"] = mitsuba_mesh(mi, o, i)
    return d


def load_mitsuba_scene(scene, spp: int = 64, seed: int = 0, integrator=None, sampler="independent"):
    """``(mi, variant, mi.Scene)`` for a PRT scene."""
    mi, variant = setup_mitsuba()
    _check_scene(scene)
    return mi, variant, mi.load_dict(scene_dict(mi, scene, spp, seed, integrator, sampler))


def cache_key(scene, spp: int, seed: int, variant: str, kind: str = "direct", frame: "Frame | None" = None) -> str:
    """Hex digest of everything a reference image depends on, the frame it is rendered in included
    (``frame=None``, the scene's own, keeps the keys of the images rendered before frames existed)."""
    from harness.mitsuba.variant import mitsuba_version

    cam = scene.camera
    h = hashlib.sha256()
    h.update(scene.key().encode())
    h.update(repr((kind, int(cam.width), int(cam.height), int(spp), int(seed), variant, mitsuba_version(),
                   FORMAT_VERSION)).encode())
    if frame is not None:
        h.update(frame.key().encode())
    return h.hexdigest()[:24]


def _write_json(path, obj) -> None:
    from prt.io import atomic_path

    with atomic_path(path, suffix=".json") as tmp:
        with open(tmp, "w") as f:
            json.dump(obj, f)


def _read_cached_exr(path):
    from prt.lighting.envmap import _read_exr

    try:
        return _read_exr(path)
    except Exception:  # a corrupt entry is re-rendered
        return None


def _render(mi, mscene, spp: int, seed: int) -> np.ndarray:
    global RENDER_COUNT
    img = mi.render(mscene, spp=int(spp), seed=int(seed))
    RENDER_COUNT += 1
    return np.array(img, dtype=np.float32)


def render_image(scene, spp: int = 64, seed: int = 0, cache_dir: str | None = DEFAULT_CACHE,
                 frame: "Frame | None" = None):
    """The ``direct``-integrator image alone: ``(image (H, W, 3) float32, seconds, cache_path, cached)``.

    ``frame``: render in that rigidly rotated frame (:func:`rotated_scene`; the same image, other
    Monte Carlo samples); None renders the scene as it is."""
    if int(spp) < 1:
        raise InputError(f"spp: must be >= 1, got {spp}")
    mi, variant = setup_mitsuba()
    path = None
    if cache_dir:
        key = cache_key(scene, spp, seed, variant, frame=frame)
        path = os.path.join(cache_dir, f"{key}.exr")
        if os.path.exists(path) and os.path.exists(path[:-4] + ".json"):
            img = _read_cached_exr(path)
            if img is not None and img.shape == (scene.camera.height, scene.camera.width, 3):
                with open(path[:-4] + ".json") as f:
                    meta = json.load(f)
                return img, float(meta.get("seconds", 0.0)), path, True
    _, _, mscene = load_mitsuba_scene(scene if frame is None else rotated_scene(scene, frame), spp, seed)
    t0 = time.perf_counter()
    img = _render(mi, mscene, spp, seed)
    seconds = time.perf_counter() - t0
    if path:
        from prt.lighting.envmap import write_exr

        write_exr(path, img)
        _write_json(path[:-4] + ".json", {"seconds": seconds, "variant": variant, "spp": int(spp), "seed": int(seed),
                                          "scene": scene.name, "width": int(scene.camera.width),
                                          "height": int(scene.camera.height),
                                          "frame": "scene" if frame is None else frame.name})
    return img, seconds, path, False


#: AOV channels, in Mitsuba's order after the (absent) nested integrator's RGB
AOV_SPEC = "pp:position,nn:geo_normal,si:shape_index,pi:prim_index"


def render_aov(scene, cache_dir: str | None = DEFAULT_CACHE) -> dict:
    """Pixel-centre hit data from Mitsuba's ``aov`` integrator (one un-jittered sample per pixel,
    the ``stratified`` sampler with ``jitter = false``, so it is the same ray as PRT's
    :attr:`prt.render.RenderResult.object_id`).

    Returns ``shape_index (H, W) int32`` (-1 where the ray misses), ``prim_index (H, W) int32``,
    ``position (H, W, 3) float32``, ``geo_normal (H, W, 3) float32``.
    """
    mi, variant = setup_mitsuba()
    path = None
    if cache_dir:
        path = os.path.join(cache_dir, f"{cache_key(scene, 1, 0, variant, 'aov')}.aov.npz")
        if os.path.exists(path):
            try:
                with np.load(path) as z:
                    return {k: z[k] for k in z.files}
            except Exception:
                pass
    _, _, mscene = load_mitsuba_scene(scene, 1, 0, {"type": "aov", "aovs": AOV_SPEC}, sampler="stratified")
    a = _render(mi, mscene, 1, 0)  # (H, W, 8): position 3, geo_normal 3, shape_index, prim_index
    pos, nrm = a[..., 0:3], a[..., 3:6]
    # a miss leaves every channel 0 (geo_normal too, which a hit never has)
    hit = np.linalg.norm(nrm, axis=-1) > 0.5
    # Mitsuba writes the shape's JIT registry id, not its position in the scene: map it back
    ids = _shape_registry_ids(mi, mscene)
    lut = np.full(int(max(ids.max(initial=0), np.nanmax(a[..., 6], initial=0))) + 2, -1, np.int32)
    lut[ids] = np.arange(len(ids), dtype=np.int32)
    raw = np.clip(np.rint(a[..., 6]).astype(np.int64), 0, len(lut) - 1)
    out = {"shape_index": np.where(hit, lut[raw], -1).astype(np.int32),
           "prim_index": np.where(hit, np.rint(a[..., 7]), -1).astype(np.int32),
           "position": pos.astype(np.float32), "geo_normal": nrm.astype(np.float32)}
    if path:
        from prt.io import save_npz_atomic

        save_npz_atomic(path, **out)
    return out


def _shape_registry_ids(mi, mscene) -> np.ndarray:
    """``(n_shapes,) int64`` the ``shape_index`` AOV value of each shape of ``mscene``, in order
    (their IDs in drjit's pointer registry; the scalar variants number them 1, 2, ... in order)."""
    shapes = mscene.shapes()
    try:
        import drjit as dr

        ids = np.array(dr.reinterpret_array(mi.UInt32, mi.ShapePtr(shapes)), dtype=np.int64).ravel()
        if len(ids) == len(shapes):
            return ids
    except Exception:  # scalar variants: no pointer arrays
        pass
    return np.arange(1, len(shapes) + 1, dtype=np.int64)


def render_reference(scene, spp: int = 256, seed: int = 0, cache_dir: str | None = DEFAULT_CACHE,
                     aov: bool = True, frame: "Frame | None" = None) -> ReferenceResult:
    """Mitsuba ``direct`` render of ``scene`` (cached), with the pixel-centre AOVs when ``aov``.

    ``frame``: render the image in that rigidly rotated frame (:class:`Frame`). The AOVs are always
    of the scene's own frame (they hold no lighting: positions and normals stay in world space)."""
    _, variant = setup_mitsuba()
    img, seconds, path, cached = render_image(scene, spp, seed, cache_dir, frame)
    return ReferenceResult(img, variant, int(spp), int(seed), seconds, render_aov(scene, cache_dir) if aov else {},
                           path, cached, frame)


#: the second seed of a noise estimate is ``seed + NOISE_SEED_OFFSET`` (any seed independent of the first)
NOISE_SEED_OFFSET = 1000003


def reference_noise(scene, spp: int = 256, seed: int = 0, mask=None, cache_dir: str | None = DEFAULT_CACHE,
                    reference: ReferenceResult | None = None, frame: "Frame | None" = None) -> float:
    """Relative RMSE of one reference image from its own Monte Carlo noise.

    Two renders with independent seeds ``a`` (seed) and ``b`` (seed + 1000003) differ by
    ``a - b`` whose variance is twice each image's, so the noise of one image is
    ``rmse(a, b) / sqrt(2)``, divided by the masked mean of ``a`` (as :func:`harness.metrics.rel_rmse`).
    ``mask (H, W) bool`` defaults to :func:`harness.evaluation.metrics.reference_mask` (the reference's
    AOV mask, eroded as every comparison mask is). Both renders are in ``frame`` (default: the frame
    ``reference`` was rendered in, else the scene's own).
    """
    from harness.evaluation.metrics import reference_mask, rel_rmse

    if reference is not None and frame is None:
        frame = getattr(reference, "frame", None)
    a = reference or render_reference(scene, spp, seed, cache_dir, frame=frame)
    b, _, _, _ = render_image(scene, spp, seed + NOISE_SEED_OFFSET, cache_dir, frame)
    if mask is None:
        mask = reference_mask(a) if a.aov else None
    return rel_rmse(b, a.image, mask) / np.sqrt(2.0)


# ------------------------------------------------------------------------------------------------
# A converged reference

#: the largest relative noise (:func:`reference_noise`: two seeds, over the reference's eroded AOV mask)
#: a reference may have and still be a ground truth. Source: the published default run
#: (reports/published, 256 x 256, 512 spp) measured 0.019-0.029 on the four suite scenes (0.0289 on
#: spot_studio); 0.05 is that with a margin of 1.7, and the bound the judging used before this function
#: existed (harness/experiments: ``converged = rel_noise <= 0.05``), so a scene that met it then meets it now.
MAX_REFERENCE_REL_NOISE = 0.05


#: the spp budget of :func:`converged_reference`: 8 x the default run's 512 spp, which divides a
#: well-behaved reference's noise by sqrt(8) = 2.8. One 256 x 256 render of 4,096 spp takes about 2.3 min
#: on the project's 2-core machine (17.6 s at 512 spp), so a scene that needs the whole budget costs about
#: 5 min for its two seeds, once (the renders are cached); more would make a full run's reference
#: stage longer than its experiments.
MAX_REFERENCE_SPP = 4096


@dataclass
class ConvergedReference:
    """A reference with its measured noise (:func:`converged_reference`)."""

    reference: ReferenceResult
    rel_noise: float
    """relative noise of ``reference`` (:func:`reference_noise`, at ``spp``, in its frame)"""
    spp: int
    rotated_deg: float
    """0.0 when rendered in the scene's own frame, else the frame's rotation (:class:`Frame`)"""
    converged: bool
    """``rel_noise <= max_rel_noise``"""
    max_rel_noise: float = MAX_REFERENCE_REL_NOISE
    frame: str = "scene"
    """the frame's name (``"scene"``: the scene's own)"""
    tried: list = field(default_factory=list)
    """``[(spp, rel_noise), ...]`` in the order rendered"""
    why: str = ""
    """where not converged: why the spp was not raised further"""

    def describe(self) -> str:
        """One line: noise, bound, spp, frame, verdict."""
        steps = ", ".join(f"{s} spp: {100 * n:.2f} %" for s, n in self.tried)
        verdict = "converged" if self.converged else f"NOT converged ({self.why})" if self.why else "NOT converged"
        return (f"reference noise {100 * self.rel_noise:.2f} % at {self.spp} spp (bound "
                f"{100 * self.max_rel_noise:.2f} %; tried {steps}), frame: {self.frame}: {verdict}")


def converged_reference(scene, *, spp: int, seed: int = 0, cache_dir: str | None = DEFAULT_CACHE,
                        max_rel_noise: float = MAX_REFERENCE_REL_NOISE, max_spp: int = MAX_REFERENCE_SPP,
                        frame="auto") -> ConvergedReference:
    """The reference of ``scene`` with its noise checked against ``max_rel_noise``.

    Renders at ``spp`` in the frame :func:`reference_frame` picks (a quarter turn where the brightest
    part of the environment sits near a pole of the map; ``frame``: None or a :class:`Frame` to choose
    it), measures the noise from a second seed (:func:`reference_noise`) and, while it exceeds the bound,
    raises spp by doubling (at least once, else straight to the power-of-two multiple that noise ~
    spp^-1/2 predicts) up to ``max_spp``. Stops without rendering when even that prediction exceeds
    ``max_spp`` (fireflies fall no faster than spp^-1/2). Every render is cached.
    """
    import math

    if int(spp) < 1:
        raise InputError(f"spp: must be >= 1, got {spp}")
    if not (math.isfinite(max_rel_noise) and max_rel_noise > 0):
        raise InputError(f"max_rel_noise: must be a finite number > 0, got {max_rel_noise}")
    fr = reference_frame(scene.environment) if isinstance(frame, str) and frame == "auto" else frame
    budget = max(int(max_spp), int(spp))
    s, tried, why = int(spp), [], ""
    while True:
        ref = render_reference(scene, s, seed, cache_dir, frame=fr)
        noise = float(reference_noise(scene, s, seed, cache_dir=cache_dir, reference=ref, frame=fr))
        tried.append((s, noise))
        if noise <= max_rel_noise:
            break
        if s >= budget:
            why = f"the spp budget {budget} is spent"
            break
        need = s * (noise / max_rel_noise) ** 2
        if need > budget:
            why = f"noise ~ spp^-1/2 would need about {need:,.0f} spp, over the budget of {budget}"
            break
        s = min(budget, s * 2 ** max(1, math.ceil(math.log2(need / s))))
    return ConvergedReference(ref, noise, s, 0.0 if fr is None else float(fr.degrees), noise <= max_rel_noise,
                              float(max_rel_noise), "scene" if fr is None else fr.name, tried, why)
