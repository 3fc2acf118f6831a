"""Stiff and extreme cases through transfer, subdivision and relighting: finite outputs, energy and
closed forms within named tolerances, and exact scale invariance where the maths gives it."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from prt.basis import cubemap
from prt.config import PRTConfig
from prt.lighting import projection
from prt.lighting.coefficients import lighting
from prt.lighting.envmap import latlong_flux, procedural_sky
from prt.pipeline import scene_transfers, vertex_colors
from prt.refine.adaptive import refine_scene
from prt.refine.config import RefineConfig
from prt.scene.model import Camera, Environment, Scene, SceneObject, default_scene, make_grid_object

#: cube projection keeps lat-long flux (tests/test_cubemap.py: sub-pixel sun to 0.1 %)
FLUX_RTOL = 2e-3
#: float32 transfer and lighting: relative agreement of relit colours between equivalent set-ups
F32_RTOL = 1e-4
#: upward plane under a sky that is 1 above the horizon, 0 below (16 x 32 lat-long, R = 8): B = albedo
#: (measured relative error 6e-4: quadrature and the horizon row)
HEMI_RTOL = 5e-3
#: a downward plane under the same sky: light that the area-averaged projection spreads from the
#: horizon row into texels just below it (measured 5.8e-3 of the albedo)
HORIZON_LEAK = 1e-2


def _env(img, name="env"):
    return Environment(np.asarray(img, np.float32), 0.0, name)


def _small_scene(env=None, grid=9):
    s = default_scene(grid_vertices=grid, width=16, height=16)
    if env is not None:
        s.environment = env
    return s


def _relit(scene, R=8, k="all"):
    cfg = PRTConfig(R=R, k=k)
    ts = scene_transfers(scene, cfg)
    L = lighting(scene.environment, R, k)
    return ts, vertex_colors(scene, ts, L.kept), L


def test_sub_pixel_sun_of_radiance_1e6_keeps_its_flux_and_stays_finite():
    # a 0.05 deg sun (far below a 2.8 deg pixel of a 128-wide map) of radiance 1e6
    r = 0.05
    omega = 2 * np.pi * (1 - np.cos(np.deg2rad(r)))
    img = procedural_sky(128, sun_radius_deg=r, sun_irradiance=1e6 * omega)
    assert img.max() < 1e6 * 1.01  # area integrated over a pixel: below the disc's radiance
    flux = latlong_flux(img)
    cube = projection.from_latlong(img, 8)
    cflux = projection.cube_flux(cube)
    assert np.allclose(cflux, flux, rtol=FLUX_RTOL)
    s = _small_scene(_env(img))
    ts, cols, _ = _relit(s)
    assert all(np.isfinite(c).all() and (c >= -1e-3 * c.max()).all() for c in cols)
    res = refine_scene(s, RefineConfig(vertices=200, base_vertices=5), PRTConfig(R=8))
    assert np.isfinite(res.transfer.matrix.data).all() and res.scene.objects[0].n_vertices == 200


def test_beyond_float16_every_path_float32():
    img = np.full((16, 32, 3), 0.5, np.float32)
    img[3, 7] = 70_000.0  # float16 max is 65,504
    s = _small_scene(_env(img))
    cube = projection.from_latlong(img, 8)
    assert cube.dtype == np.float32 and np.isfinite(cube).all()
    ts, cols, L = _relit(s)
    assert L.coeffs.dtype == np.float64
    assert all(c.dtype == np.float32 and np.isfinite(c).all() for c in cols)
    assert max(float(c.max()) for c in cols) > 1.0  # the bright pixel is not clipped


def test_rooitou_park_float32(assets):
    from prt.lighting.envmap import read_envmap

    img = read_envmap(assets / "envmaps" / "rooitou_park_1k.hdr")  # shipped: RGBE decodes to float32
    assert img.dtype == np.float32 and img.max() > 65504
    cube = projection.from_latlong(img, 8)
    assert np.allclose(projection.cube_flux(cube), latlong_flux(img), rtol=FLUX_RTOL)


def test_near_black_environment_scale_invariance():
    base = procedural_sky(64)
    s1 = _small_scene(_env(base, "a"))
    s2 = _small_scene(_env(base * np.float32(1e-8), "b"))
    _, c1, _ = _relit(s1)
    _, c2, _ = _relit(s2)
    for a, b in zip(c1, c2):
        assert np.allclose(b.astype(np.float64) * 1e8, a, rtol=F32_RTOL, atol=F32_RTOL * float(a.max()))


def test_zero_below_horizon_and_white_furnace():
    H, W = 16, 32
    img = np.ones((H, W, 3), np.float32)
    theta = np.pi * np.arange(H) / (H - 1)
    img[np.cos(theta) < 0] = 0.0
    s = Scene("plane", [make_grid_object("g", 2.0, 5)], Camera(width=8, height=8), _env(img))
    (t,), (c,), _ = _relit(s)
    # an upward plane sees only the upper hemisphere: B = albedo (0.8) up to quadrature and the horizon row
    assert np.allclose(c, 0.8, rtol=HEMI_RTOL)
    # a downward-facing plane sees nothing
    o = s.objects[0]
    down = dataclasses.replace(o, normals=-o.normals)
    (t2,), (c2,), _ = _relit(dataclasses.replace(s, objects=[down]))
    assert np.abs(c2).max() < HORIZON_LEAK * 0.8


def test_grazing_normals_and_degenerate_triangles():
    p = np.array([[0, 0, 0], [1, 0, 0], [0, 0, 1], [1e-12, 0, 1e-12], [0.5, 0, 0], [0.5, 0, 0]], float)
    f = np.array([[0, 2, 1], [0, 3, 1], [4, 5, 0], [0, 0, 1]])  # normal, sliver, coincident, zero-area
    n = np.tile([0.0, 1.0, 0.0], (len(p), 1))
    n[1] = [1.0, 1e-9, 0.0]  # grazing
    n[1] /= np.linalg.norm(n[1])
    obj = SceneObject("weird", p, f, n, np.array([0.8, 0.8, 0.8]), refine=True)
    occ = default_scene(grid_vertices=3).objects[1]
    s = Scene("weird", [obj, occ], Camera(width=8, height=8), _env(procedural_sky(64)))
    ts, cols, _ = _relit(s)
    assert all(np.isfinite(c).all() for c in cols)
    assert np.array_equal(cols[0][4], cols[0][5])  # duplicated vertices relight identically
    res = refine_scene(s, RefineConfig(vertices=len(p) + 4), PRTConfig(R=4), index=0)
    assert np.isfinite(res.transfer.matrix.data).all()
    r = refine_scene(s, RefineConfig(threshold=0.0, vertices=len(p) + 3), PRTConfig(R=4), index=0)
    assert r.scene.objects[0].n_vertices == len(p) + 3


def test_scale_invariance_1e_2_and_1e2():
    s = _small_scene(_env(procedural_sky(64)))
    _, ref, _ = _relit(s)
    for k in (1e-2, 1e2):
        objs = [dataclasses.replace(o, positions=o.positions * k) for o in s.objects]
        sk = dataclasses.replace(s, objects=objs)
        _, ck, _ = _relit(sk)
        for a, b in zip(ref, ck):
            # measured: identical to float32 rounding except rays that graze the offset
            assert np.mean(np.abs(a - b)) <= 1e-3 * float(np.mean(a)), k


def test_object_touching_the_plane_and_vertex_on_occluder():
    s = _small_scene(_env(procedural_sky(64)))
    sph = s.objects[1]
    lift = sph.positions[:, 1].min()
    s.objects[1] = dataclasses.replace(sph, positions=sph.positions - [0, lift, 0])  # touches y = 0
    ts, cols, _ = _relit(s)
    assert all(np.isfinite(c).all() for c in cols)
    g = s.objects[0]
    centre = np.argmin(np.linalg.norm(g.positions, axis=1))  # the grid vertex under the sphere's bottom
    assert cols[0][centre].max() < 0.5 * cols[0].max()  # shadowed, not self-lit through the contact


#: eps with alpha against the alpha-0 edge sum over 1 + alpha * angle: float64 rounding of the division and
#: of the angle (arctan2 in the library, arccos here)
ALPHA_RTOL = 1e-9


def _normal_angle(faces, normals):
    """angle(n_A, normalize(n_A + n_B + n_C)) per face, by arccos (the library uses arctan2)."""
    n = normals[faces]
    s = n.sum(axis=1)
    c = np.einsum("ij,ij->i", n[:, 0], s) / np.linalg.norm(s, axis=1)
    return np.arccos(np.clip(c, -1.0, 1.0))


@pytest.mark.parametrize("alpha", [0.0, 1e6])
def test_alpha_extremes(alpha):
    s = _small_scene(_env(procedural_sky(64)))
    res = refine_scene(s, RefineConfig(vertices=60, base_vertices=5, alpha=alpha), PRTConfig(R=4))
    assert res.scene.objects[0].n_vertices == 60 and np.isfinite(res.stats["eps_max"])


def test_alpha_divides_eps_by_the_normal_angle():
    from prt.refine import criteria

    s = _small_scene(_env(procedural_sky(64)))
    cfg = PRTConfig(R=4)
    # one triangle whose vertex normals make the angle exactly pi/4: n_A = +y, n_B = +x, n_C = (x + y)/sqrt2,
    # so n_A + n_B + n_C is along (x + y): eps(alpha) = eps(0) / (1 + alpha pi/4) through the whole refinement
    r = 1 / np.sqrt(2)
    tri = SceneObject("tri", np.array([[0.0, 0, 0], [0.5, 0, 0], [0, 0, 0.5]]), np.array([[0, 1, 2]]),
                      np.array([[0.0, 1, 0], [1, 0, 0], [r, r, 0]]), np.array([0.8, 0.8, 0.8]), refine=True)
    st = dataclasses.replace(s, objects=[tri, s.objects[1]])
    e0 = refine_scene(st, RefineConfig(vertices=3, alpha=0.0), cfg, index=0).stats["eps_max"]
    assert e0 > 0
    for alpha in (2.0, 1e6):
        e = refine_scene(st, RefineConfig(vertices=3, alpha=alpha), cfg, index=0).stats["eps_max"]
        assert e == pytest.approx(e0 / (1 + alpha * np.pi / 4), rel=ALPHA_RTOL)
    # the sphere (curved, angles of a few degrees), unrefined (budget = its vertices): the largest eps with
    # alpha is the largest of its faces' alpha-0 edge sums over 1 + alpha * angle
    sph = s.objects[1]
    for alpha in (0.5, 1e6):
        res = refine_scene(s, RefineConfig(vertices=sph.n_vertices, alpha=alpha), cfg, index=1)
        f, nrm = res.scene.objects[1].faces, res.scene.objects[1].normals
        np.testing.assert_array_equal(f, sph.faces)
        edge_sum = criteria.paper(res.transfer, f, nrm, alpha=0.0)
        want = np.max(edge_sum / (1 + alpha * _normal_angle(f, nrm)))
        assert res.stats["passes"] == 0 and res.stats["eps_max"] == pytest.approx(want, rel=ALPHA_RTOL)


def test_cube_resolutions_and_k1():
    s = _small_scene(_env(procedural_sky(64)), grid=3)
    ts, cols, L = _relit(s, R=4)
    assert all(np.isfinite(c).all() for c in cols)
    _, c1, L1 = _relit(s, R=4, k=1)
    assert np.count_nonzero(np.abs(L1.kept).sum(axis=1)) == 1 and all(np.isfinite(c).all() for c in c1)
    # R = 128 on a handful of vertices: cube flux still equals the lat-long flux
    cube = projection.from_latlong(s.environment.latlong, 128, supersample=2)
    assert np.allclose(projection.cube_flux(cube), latlong_flux(s.environment.latlong), rtol=FLUX_RTOL)
    from prt.transfer.context import PrecomputeContext
    from prt.transfer.precompute import compute_transfer

    t = compute_transfer(np.zeros((2, 3)), np.tile([0.0, 1.0, 0.0], (2, 1)), PrecomputeContext(R=128))
    assert t.matrix.shape == (2, 6 * 128 ** 2) and np.isfinite(t.matrix.data).all()


def test_float64_reductions():
    for R in (4, 64):
        w = cubemap.solid_angles(R)
        assert abs(float(np.sum(w, dtype=np.float64)) - 4 * np.pi) < 1e-9
    flux = latlong_flux(np.ones((512, 1024, 3), np.float32))
    assert flux.dtype == np.float64 and np.allclose(flux, 4 * np.pi, rtol=1e-3)
