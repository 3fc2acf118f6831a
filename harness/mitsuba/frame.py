"""A rigidly rotated frame for Mitsuba references: for an environment whose brightest part sits near
a pole of the lat-long map, the scene, the camera and the map are rotated together so the sun leaves
the pole, where Mitsuba's envmap sampling cannot find it (docs/conventions.md). Used by
:mod:`harness.mitsuba.reference`."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

# A rigidly rotated frame, for an environment whose brightest part sits near a pole of the map.
#
# Mitsuba's envmap samples directions from the bitmap's luminance times sin(theta) of each row (row j
# at theta = pi j / (H - 1), docs/conventions.md): the first and last rows get no sampling weight, so
# a sun on the map's pole is found only by BSDF sampling and the reference is fireflies. Rotating the
# emitter's to_world (with the meshes and the camera) changes nothing at all, the sun stays on the
# same texels of the bitmap (measured: the zenith-sun image and its noise are identical to 1e-8). So
# the frame resamples the environment: the rotated frame's lat-long map holds the radiance the scene's
# environment sends along each rotated direction, the meshes and the camera are rotated the same way,
# and the image is the same, with the sun off the map's pole.

#: the environment's brightest part (by flux: luminance x pixel solid angle) is "near a pole" when it is
#: within this many degrees of the map's zenith or nadir, or within :data:`POLE_ROWS` of the map's row
#: spacings, whichever is larger. Measured (built-in scene, 48 x 48, 64 spp, relative noise): a
#: 256-row sky's sun fails only on the pole itself (90 deg: 829 %; 89.5 deg: 6.4 %; 30 deg: 5.3 %); a
#: 64-row sky's (2.86 deg per row) fails within one row of it (89-90 deg: 237-661 %; 88 deg: 7.7 %).
#: Two rows, or 5 deg, leave a margin of 2; the rotation changes nothing physically, so erring wide
#: costs only the resampling.
POLE_MIN_DEG = 5.0


POLE_ROWS = 2


#: the rotated frame's map has this many times the rows and columns of the scene's, so resampling blurs
#: the environment by at most half a texel of the original
ROTATED_MAP_UPSAMPLE = 2


#: sub-samples per axis of each texel of the rotated map (solid-angle weighted mean over its footprint)
ROTATED_MAP_SUPERSAMPLE = 4


@dataclass(frozen=True)
class Frame:
    """A rigid rotation of the whole scene, world -> frame: ``degrees`` about the world ``axis``
    (right-handed, as Mitsuba's ``rotate``)."""

    axis: tuple = (1.0, 0.0, 0.0)
    degrees: float = 90.0

    @property
    def name(self) -> str:
        a = "".join(f"{'+' if c > 0 else '-'}{n}" for c, n in zip(self.axis, "xyz") if c)
        return f"rotated {self.degrees:g} deg about {a}"

    @property
    def matrix(self) -> np.ndarray:
        """``(3, 3) float64`` the rotation (column vectors: ``d_frame = matrix @ d_world``); exact
        (entries 0, +-1) for a quarter turn about a coordinate axis."""
        a = np.asarray(self.axis, np.float64)
        a = a / np.linalg.norm(a)
        t = np.deg2rad(self.degrees)
        c, s = np.cos(t), np.sin(t)
        if float(self.degrees) % 90 == 0:
            c, s = float(np.rint(c)), float(np.rint(s))
        K = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
        return np.eye(3) + s * K + (1 - c) * (K @ K)

    def key(self) -> str:
        return repr(("frame", tuple(float(x) for x in self.axis), float(self.degrees), ROTATED_MAP_UPSAMPLE,
                     ROTATED_MAP_SUPERSAMPLE))


def brightest_texel(environment) -> tuple:
    """The environment's brightest part by flux: ``(direction (3,) float64 world, degrees from the
    nearest pole of the map, row, column)`` of the texel with the largest luminance x pixel solid angle."""
    from prt.lighting.envmap import pixel_solid_angles, uv_to_directions

    img = np.asarray(environment.latlong, np.float64)
    H, W = img.shape[:2]
    lum = img @ np.array([0.2126, 0.7152, 0.0722])  # Rec. 709 luminance, as Mitsuba's envmap sampling
    flux = lum * pixel_solid_angles(H, W)[:, None]
    j, i = np.unravel_index(int(np.argmax(flux)), flux.shape)
    theta = 180.0 * j / (H - 1)
    d = uv_to_directions((i + 0.5) / W, j / (H - 1), float(environment.rotate_y))
    return d, float(min(theta, 180.0 - theta)), int(j), int(i)


def pole_limit_deg(environment) -> float:
    """Degrees from a pole within which the brightest part counts as near it (:data:`POLE_MIN_DEG`,
    :data:`POLE_ROWS`)."""
    H = np.asarray(environment.latlong).shape[0]
    return max(POLE_MIN_DEG, POLE_ROWS * 180.0 / (H - 1))


def reference_frame(environment) -> "Frame | None":
    """The frame to render a reference in: None (the scene's own) unless the environment's brightest
    part sits near a pole of the map (:func:`pole_limit_deg`), then :class:`Frame` (), a quarter turn
    about +x: the world's zenith goes to the frame's +z, on its map's horizon (the frame's poles are the
    world's -z and +z horizon)."""
    _, deg, _, _ = brightest_texel(environment)
    return Frame() if deg <= pole_limit_deg(environment) else None


def rotated_environment(environment, frame: Frame, *, upsample: int = ROTATED_MAP_UPSAMPLE,
                        supersample: int = ROTATED_MAP_SUPERSAMPLE):
    """The environment seen from ``frame``: a lat-long map ``(upsample H, upsample W, 3) float32`` with
    ``rotate_y = 0`` whose radiance along a frame direction ``d'`` is the scene's along
    ``matrix^T d'``. Each texel is the solid-angle-weighted mean of the scene's (bilinear, rotated)
    environment over its footprint, ``supersample^2`` sub-samples, as :func:`prt.lighting.procedural_sky`
    integrates its sun; the flux is kept to the resampling's quadrature (tests: 0.1 %)."""
    from prt.lighting.envmap import lookup, uv_to_directions
    from prt.scene.model import Environment

    src = np.asarray(environment.latlong, np.float32)
    H, W = src.shape[:2]
    H2, W2, s = int(upsample) * H, int(upsample) * W, int(supersample)
    Q = frame.matrix
    k = (np.arange(s) + 0.5) / s
    uu = (np.arange(W2)[:, None] + k[None, :]) / W2  # (W2, s) columns cover [i/W2, (i+1)/W2)
    out = np.empty((H2, W2, 3), np.float32)
    step = max(1, 2 ** 22 // (W2 * s * s))  # rows per chunk: about 4M sub-samples
    for j0 in range(0, H2, step):
        rows = np.arange(j0, min(H2, j0 + step))
        lo = np.clip((rows - 0.5) / (H2 - 1), 0.0, 1.0)  # row j's band: theta = pi (j +- 1/2) / (H2 - 1)
        hi = np.clip((rows + 0.5) / (H2 - 1), 0.0, 1.0)
        vv = lo[:, None] + (hi - lo)[:, None] * k[None, :]  # (r, s)
        d = uv_to_directions(uu[None, :, :, None], vv[:, None, None, :])  # (r, W2, s, s, 3) frame directions
        rad = lookup(src, d @ Q, float(environment.rotate_y)).astype(np.float64)  # world d = Q^T d'
        w = np.broadcast_to(np.sin(np.pi * vv)[:, None, None, :], d.shape[:-1])
        out[rows] = ((rad * w[..., None]).sum(axis=(2, 3)) / w.sum(axis=(2, 3))[..., None]).astype(np.float32)
    return Environment(out, 0.0, f"{environment.name} ({frame.name})")


#: the last few rotated scenes, keyed by (scene key, frame key): the resampling takes seconds and every
#: render of a reference and its noise seed needs it (a memo: a hit returns what a miss would compute)
_ROTATED: dict = {}


def rotated_scene(scene, frame: Frame):
    """The scene in ``frame``: meshes (positions, normals) and camera (origin, target, up) rotated by
    ``frame.matrix``, the environment resampled (:func:`rotated_environment`). Rendered, it gives the
    scene's image with other Monte Carlo samples."""
    key = (scene.key(), frame.key())
    if key not in _ROTATED:
        while len(_ROTATED) >= 2:
            _ROTATED.pop(next(iter(_ROTATED)))
        _ROTATED[key] = _rotated_scene(scene, frame)
    return _ROTATED[key]


def _rotated_scene(scene, frame: Frame):
    import dataclasses

    Q = frame.matrix
    objs = [dataclasses.replace(o, positions=np.asarray(o.positions, np.float64) @ Q.T,
                                normals=np.asarray(o.normals, np.float64) @ Q.T) for o in scene.objects]
    cam = scene.camera
    rot = lambda v: tuple(float(x) for x in Q @ np.asarray(v, np.float64))  # noqa: E731
    cam = dataclasses.replace(cam, origin=rot(cam.origin), target=rot(cam.target), up=rot(cam.up))
    return dataclasses.replace(scene, objects=objs, camera=cam,
                               environment=rotated_environment(scene.environment, frame), extra_environments=[])


