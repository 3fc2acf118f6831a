"""Cube map and lat-long mapping: analytic truths."""
import numpy as np
import pytest

from helpers import asset
from prt import backends
from prt.basis import cubemap as cm
from prt.errors import InputError
from prt.lighting import envmap as em
from prt.lighting import projection as proj

SOLID_ANGLE_RTOL = 1e-6  # issue 2: solid angles sum to 4 pi (rel 1e-6); exact formula gives ~1e-15
FLUX_RTOL = 5e-3  # issue 2: total flux conserved to 0.5 %


@pytest.mark.parametrize("R", [2, 4, 16, 32, 128])
def test_solid_angles_sum_to_4pi(R):
    w = cm.solid_angles(R)
    assert w.shape == (6, R, R) and w.dtype == np.float64
    assert abs(w.sum() / (4 * np.pi) - 1) < SOLID_ANGLE_RTOL
    assert (w > 0).all()


@pytest.mark.parametrize("R", [4, 32])
def test_solid_angles_match_fine_quadrature(R):
    # midpoint quadrature of the Jacobian d omega = dA / (1 + x^2 + y^2)^(3/2) over a texel
    n = 64
    e = np.arange(R + 1) / R * 2 - 1
    x0, x1 = e[1], e[2]
    t = x0 + (np.arange(n) + 0.5) / n * (x1 - x0)
    X, Y = np.meshgrid(t, t)
    quad = ((x1 - x0) / n) ** 2 * np.sum((1 + X ** 2 + Y ** 2) ** -1.5)
    assert cm.solid_angles(R)[0, 1, 1] == pytest.approx(quad, rel=1e-4)


@pytest.mark.parametrize("R", [4, 32])
def test_texel_centre_maps_back(R):
    d = cm.texel_directions(R)
    assert np.allclose(np.linalg.norm(d, axis=-1), 1)
    assert (cm.directions_to_index(d, R).ravel() == np.arange(6 * R * R)).all()


def test_face_frames_are_orthonormal_with_u_cross_v_minus_n():
    """Each face's (N, U, V) is orthonormal with U x V = -N (a left-handed texel frame: row index j
    runs along V, column i along U, as the cube map is stored), and the six normals are the six axes."""
    for N, U, V in cm.FACE_FRAMES:
        frame = np.stack([N, U, V])
        assert np.array_equal(frame @ frame.T, np.eye(3))
        assert np.array_equal(np.cross(U, V), -N)
    assert {tuple(f[0]) for f in cm.FACE_FRAMES} == {(1, 0, 0), (-1, 0, 0), (0, 1, 0), (0, -1, 0), (0, 0, 1), (0, 0, -1)}


def test_uv_roundtrip_and_mitsuba_axes():
    # docs/conventions.md: u = 0 is -z, 0.25 is +x, 0.5 is +z, 0.75 is -x; v = 0 is +y
    cases = {(0.0, 0.5): (0, 0, -1), (0.25, 0.5): (1, 0, 0), (0.5, 0.5): (0, 0, 1), (0.75, 0.5): (-1, 0, 0)}
    for (u, v), d in cases.items():
        assert np.allclose(em.uv_to_directions(u, v), d, atol=1e-12)
        uu, vv = em.directions_to_uv(np.array(d, float))
        assert (uu % 1.0) == pytest.approx(u, abs=1e-12) and vv == pytest.approx(v)
    assert np.allclose(em.uv_to_directions(0.3, 0.0), (0, 1, 0), atol=1e-12)
    rng = np.random.default_rng(1)
    u, v = rng.random(100), rng.random(100) * 0.98 + 0.01
    for rot in (0.0, 37.0):
        d = em.uv_to_directions(u, v, rot)
        u2, v2 = em.directions_to_uv(d, rot)
        assert np.allclose(u2, u, atol=1e-9) and np.allclose(v2, v, atol=1e-9)


def test_rotation_matches_mitsuba_rotate_y():
    # Mitsuba's rotate([0,1,0], 90): +z -> +x (right-handed about +y)
    assert np.allclose(em.rotation_y(90) @ [0, 0, 1], [1, 0, 0], atol=1e-12)


def test_coordinate_coded_lookup_returns_coordinates():
    # an image whose pixels hold their own (u, v) at Mitsuba's texel placement: bilinear lookup
    # at any interior (u, v) returns (u, v) (linear functions are reproduced exactly)
    H, W = 17, 32
    i = np.arange(W)
    j = np.arange(H)
    img = np.zeros((H, W, 3), np.float32)
    img[..., 0] = ((i + 0.5) / W)[None, :]
    img[..., 1] = (j / (H - 1))[:, None]
    rng = np.random.default_rng(0)
    u = 0.5 / W + rng.random(200) * (1 - 1.0 / W)  # away from the wrap seam
    v = rng.random(200)
    out = em.lookup_uv(img, u, v)
    assert np.allclose(out[:, 0], u, atol=1e-6)
    assert np.allclose(out[:, 1], v, atol=1e-6)
    # and through directions
    out2 = em.lookup(img, em.uv_to_directions(u, v))
    assert np.allclose(out2[:, :2], np.stack([u, v], 1), atol=1e-5)


def test_pixel_solid_angles_sum_to_4pi():
    assert em.pixel_solid_angles(256, 512).sum() * 512 == pytest.approx(4 * np.pi, rel=1e-12)


def test_constant_environment_projects_to_constant_cube():
    env = np.full((32, 64, 3), 2.5, np.float32)
    cube = proj.from_latlong(env, 8)
    assert np.allclose(cube, 2.5, rtol=1e-5)


def test_flux_conserved_subpixel_sun():
    # a sun far smaller than a lat-long pixel: its energy must reach the cube map
    env = em.procedural_sky(256, sun_elevation=23.0, sun_azimuth=71.0, sun_radius_deg=0.1,
                            sun_irradiance=50.0, sky_radiance=(0, 0, 0), ground_radiance=(0, 0, 0))
    ref = em.latlong_flux(env)
    assert ref[0] == pytest.approx(50.0, rel=1e-6)
    for R in (8, 32):
        got = proj.cube_flux(proj.from_latlong(env, R))
        assert np.allclose(got, ref, rtol=FLUX_RTOL)


def test_flux_conserved_rooitou_park():
    env = em.read_envmap(asset("envmaps", "rooitou_park_1k.hdr"))
    assert env.dtype == np.float32 and env.max() > 65504  # beyond float16
    got = proj.cube_flux(proj.from_latlong(env, 32, rotate_y=20.0))
    assert np.allclose(got, em.latlong_flux(env), rtol=FLUX_RTOL)


@pytest.mark.parametrize("name", ["rooitou_park_1k", "studio_small_03_1k", "potsdamer_platz_1k"])
def test_shipped_hdr_equals_shared_exr(name):
    """The suite ships the .hdr originals (scenes/assets): they decode to the very float32 pixels of
    the .exr copies in ../shared/assets (SOURCES.md: bit-identical after decoding), so the suite's
    results do not depend on which of the two a scene names."""
    a = em.read_envmap(asset("envmaps", f"{name}.exr"))
    b = em.read_envmap(asset("envmaps", f"{name}.hdr"))
    assert a.shape == b.shape == (512, 1024, 3) and a.dtype == b.dtype == np.float32
    assert np.array_equal(a, b)


@pytest.mark.parametrize("R", [0, 3, 12, -4, 2.5, "x"])
def test_bad_resolution(R):
    with pytest.raises(InputError, match="power of two"):
        cm.check_resolution(R)


def test_bad_environment_pixels(tmp_path):
    bad = np.ones((8, 16, 3), np.float32)
    bad[2, 3, 1] = np.nan
    with pytest.raises(InputError, match="NaN"):
        em.validate_envmap(bad, "x.exr")
    bad[2, 3, 1] = -1
    with pytest.raises(InputError, match="negative"):
        em.validate_envmap(bad, "x.exr")
    with pytest.raises(InputError, match="not found"):
        em.read_envmap(tmp_path / "nope.exr")
    p = tmp_path / "corrupt.exr"
    p.write_bytes(b"not an exr at all")
    with pytest.raises(InputError, match="corrupt.exr"):
        em.read_envmap(p)
    p = tmp_path / "corrupt.hdr"
    p.write_bytes(b"#?RADIANCE\ngarbage")
    with pytest.raises(InputError, match="corrupt.hdr"):
        em.read_envmap(p)


def test_exr_roundtrip_float32(tmp_path):
    img = (np.random.default_rng(0).random((8, 16, 3)) * 1e5).astype(np.float32)
    em.write_exr(tmp_path / "a.exr", img)
    back = em.read_envmap(tmp_path / "a.exr")
    assert back.dtype == np.float32 and np.array_equal(back, img)


def test_numba_projection_equals_numpy_path(backend):
    """Each backend's projection (with numba: the compiled one, prt/backends/cube_kernels.py) is the
    same quadrature as the reference's numpy one."""
    assert (proj._numba_project() is not None) == ("numba" in backend)
    env = em.procedural_sky(128, sun_elevation=17.0, sun_azimuth=200.0)
    for rot in (0.0, 33.0):
        fast = proj.from_latlong(env, 8, rot)
        with backends.use():
            slow = proj.from_latlong(env, 8, rot)
        assert np.allclose(fast, slow, rtol=1e-6, atol=1e-7 * slow.max())
