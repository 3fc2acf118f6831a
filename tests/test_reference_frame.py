"""The rotated frame of a reference (finding 8 of issue 12), without Mitsuba: when an environment's
brightest part sits near a pole of its map, and what the frame's resampled map holds."""
import numpy as np
import pytest

from harness.mitsuba import frame as R
from prt.lighting.envmap import latlong_flux, lookup, procedural_sky
from prt.scene.model import Environment, default_scene

#: the resampled map against the scene's (bilinear) environment along the same world direction, away
#: from the sun: the sky's gradient is smooth, so only resampling's blur differs (measured 8.7e-4
#: relative at most, 128-wide sky)
SKY_LOOKUP_RTOL = 2e-3
#: flux of the resampled map (a 30 deg sun: no pole row, so latlong_flux is the bilinear map's flux to
#: 2e-4) against the scene's map; measured 1.0003 (128-wide sky)
FLUX_RTOL = 1e-3


def _sky(elevation, width=128, rotate_y=0.0):
    return Environment(procedural_sky(width, sun_elevation=elevation, sun_azimuth=60.0), rotate_y, "sky")


def test_frame_is_an_exact_quarter_turn_about_x():
    Q = R.Frame().matrix
    np.testing.assert_array_equal(Q, [[1, 0, 0], [0, 0, -1], [0, 1, 0]])
    np.testing.assert_array_equal(Q @ [0, 1, 0], [0, 0, 1])  # the zenith goes to the horizon
    assert R.Frame().name == "rotated 90 deg about +x"
    assert R.Frame().key() != R.Frame(degrees=-90.0).key()


@pytest.mark.parametrize("elevation, near", [(90.0, True), (89.0, True), (86.0, True), (80.0, False), (30.0, False),
                                             (-90.0, True)])
def test_pole_detection(elevation, near):
    """Near a pole: within max(POLE_MIN_DEG, POLE_ROWS row spacings) of it; a 64-row map's rows are
    180/63 = 2.86 deg apart, so the limit is 5.71 deg."""
    env = _sky(elevation)
    assert R.pole_limit_deg(env) == pytest.approx(2 * 180 / 63)
    d, deg, _, _ = R.brightest_texel(env)
    assert deg == pytest.approx(90 - abs(elevation), abs=180 / 63)  # to the row spacing
    assert (R.reference_frame(env) is not None) == near


def test_brightest_texel_follows_rotate_y():
    """The brightest texel's world direction turns with rotate_y: a 30 deg sun at azimuth 60 rotated by
    a = 40 appears at world azimuth 60 - a = 20 (docs/conventions.md)."""
    d, _, _, _ = R.brightest_texel(_sky(30.0, width=512, rotate_y=40.0))
    az = np.degrees(np.arctan2(d[0], -d[2]))
    assert az == pytest.approx(20.0, abs=360 / 512)
    assert np.degrees(np.arcsin(d[1])) == pytest.approx(30.0, abs=180 / 255)


def test_rotated_environment_moves_the_zenith_sun_to_the_horizon():
    env = _sky(90.0)
    rot = R.rotated_environment(env, R.Frame())
    H, W = env.latlong.shape[:2]
    assert rot.latlong.shape == (R.ROTATED_MAP_UPSAMPLE * H, R.ROTATED_MAP_UPSAMPLE * W, 3)
    assert rot.rotate_y == 0.0 and rot.latlong.dtype == np.float32
    d, deg, _, _ = R.brightest_texel(rot)
    np.testing.assert_allclose(d, [0, 0, 1], atol=np.radians(2 * 180 / (2 * H - 1)))  # the frame's +z
    assert deg > 85.0 and R.reference_frame(rot) is None


def test_rotated_environment_keeps_the_radiance_and_the_flux():
    env = _sky(30.0, rotate_y=25.0)
    fr = R.Frame()
    rot = R.rotated_environment(env, fr)
    np.testing.assert_allclose(latlong_flux(rot.latlong), latlong_flux(env.latlong), rtol=FLUX_RTOL)
    # away from the sun (and the horizon's step to the ground colour), radiance along a world direction
    # is the same as along its rotated direction in the frame
    rng = np.random.default_rng(0)
    d = rng.normal(size=(2000, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    sun, _, _, _ = R.brightest_texel(env)
    d = d[(d @ sun < np.cos(np.radians(10))) & (d[:, 1] > 0.05)]
    a = lookup(env.latlong, d, env.rotate_y)
    b = lookup(rot.latlong, d @ fr.matrix.T, 0.0)
    np.testing.assert_allclose(b, a, rtol=SKY_LOOKUP_RTOL)


def test_rotated_scene_rotates_meshes_and_camera():
    s = default_scene(grid_vertices=3, width=8, height=8)
    s = s.__class__(**{**vars(s), "environment": _sky(90.0, width=16)})
    r = R.rotated_scene(s, R.Frame())
    Q = R.Frame().matrix
    for a, b in zip(s.objects, r.objects):
        np.testing.assert_array_equal(b.positions, a.positions @ Q.T)
        np.testing.assert_array_equal(b.normals, a.normals @ Q.T)
        np.testing.assert_array_equal(b.faces, a.faces)
    for k in ("origin", "target", "up"):
        np.testing.assert_array_equal(getattr(r.camera, k), Q @ np.asarray(getattr(s.camera, k)))
    assert (r.camera.width, r.camera.height, r.camera.fov) == (s.camera.width, s.camera.height, s.camera.fov)
    assert s.objects[0].positions is not r.objects[0].positions  # the scene is not mutated
