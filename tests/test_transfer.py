"""Transfer precompute and relighting: closed forms."""
import numpy as np
import pytest

from prt.basis import cubemap as cm
from prt.config import PRTConfig
from prt.geometry.raytrace import RayCaster
from prt.lighting import projection as proj
from prt.lighting.coefficients import lighting_coefficients, truncate
from prt.pipeline import render_prt
from prt.relight.product import relight, relight_dense
from prt.scene.model import Environment, default_scene, make_grid_object, make_icosphere_object
from prt.transfer.context import PrecomputeContext
from prt.transfer.matrix import Transfer, sparsify
from prt.transfer.precompute import compute_transfer, dense_transfer

CONSTANT_ENV_RTOL = 5e-3  # issue 2: unoccluded upward plane under constant L0: B = albedo L0 (0.5 % at R = 16)
SPHERE_ACNE_RTOL = 1e-2  # issue 2: lone convex sphere within 1 % of its unoccluded cosine integral
PRODUCT_RTOL = 1e-4  # issue 2: sparse wavelet product == dense pixel sum for k = all
#: measured on the default scene (R = 32, k = all, 1,681 + 642 vertices): the default sparsification
#: adds this much relative error (RMS over vertices of the per-vertex relative error); issue 2 asks < 0.1 %
DEFAULT_THRESHOLD_MAX_REL = 1e-3


def test_constant_environment_plane():
    R = 16
    p = np.array([[0.0, 0.0, 0.0], [0.3, 0.0, -0.2]])
    n = np.array([[0.0, 1.0, 0.0]] * 2)
    t = compute_transfer(p, n, PrecomputeContext(R=R, rel_threshold=0.0))
    cube = np.full((6, R, R, 3), 1.7)
    B = relight(t, lighting_coefficients(cube), albedo=[0.5, 0.8, 1.0])
    assert np.allclose(B, np.array([0.5, 0.8, 1.0]) * 1.7, rtol=CONSTANT_ENV_RTOL)
    assert t.rays == 0


def test_single_bright_texel_and_shadow():
    R = 8
    M = 6 * R * R
    d = cm.texel_directions(R).reshape(-1, 3)
    w = cm.solid_angles(R).ravel()
    texel = int(np.argmax(d @ np.array([0.3, 1.0, 0.2])))  # a texel well above the horizon
    flux = 10.0
    cube = np.zeros((M, 3))
    cube[texel] = flux / w[texel]
    cube = cube.reshape(6, R, R, 3)
    L = lighting_coefficients(cube)
    # receivers on the plane; an occluder (small quad) placed on the ray of the middle one
    p = np.array([[0.0, 0, 0], [1.0, 0, 0], [-1.0, 0, 0.5]])
    nrm = np.array([[0, 1.0, 0]] * 3)
    c0 = p[0] + 0.5 * d[texel]
    e1 = np.cross(d[texel], [1, 0, 0]); e1 /= np.linalg.norm(e1)
    e2 = np.cross(d[texel], e1)
    s = 0.05
    quad = np.array([c0 - s * e1 - s * e2, c0 + s * e1 - s * e2, c0 + s * e1 + s * e2, c0 - s * e1 + s * e2])
    caster = RayCaster([(quad, np.array([[0, 1, 2], [0, 2, 3]]))])
    t = compute_transfer(p, nrm, PrecomputeContext(R=R, ray_offset=1e-4, rel_threshold=0.0), caster=caster)
    B = relight(t, L, albedo=[0.8, 0.8, 0.8])
    expected = 0.8 / np.pi * flux * d[texel, 1]
    assert B[0, 0] == pytest.approx(0.0, abs=1e-6)
    assert np.allclose(B[1:, 0], expected, rtol=1e-5)


def test_no_shadow_acne_on_lone_sphere():
    obj = make_icosphere_object("s", 0.5, 2, (0, 0, 0))
    R = 16
    caster = RayCaster([(obj.positions, obj.faces)])
    t = compute_transfer(obj.positions, obj.normals, PrecomputeContext(R=R, ray_offset=1e-4 * 1.7, rel_threshold=0.0),
                         caster=caster)
    free = compute_transfer(obj.positions, obj.normals, PrecomputeContext(R=R, rel_threshold=0.0))
    L = lighting_coefficients(np.ones((6, R, R, 3)))
    B, B0 = relight(t, L), relight(free, L)
    assert np.allclose(B, B0, rtol=SPHERE_ACNE_RTOL)


def test_sparse_product_equals_dense_sum():
    scene = default_scene(9)
    R = 8
    g = scene.objects[0]
    caster = RayCaster(scene.meshes())
    Tp, rays = dense_transfer(g.positions, g.normals, R, caster=caster, offset=1e-4)
    t = compute_transfer(g.positions, g.normals, PrecomputeContext(R=R, ray_offset=1e-4, rel_threshold=0.0),
                         caster=caster)
    assert t.rays == rays > 0
    cube = proj.from_latlong(scene.environment.latlong, R)
    dense = relight_dense(Tp, cube, g.albedo)
    sparse = relight(t, lighting_coefficients(cube), g.albedo)
    assert np.allclose(sparse, dense, rtol=PRODUCT_RTOL, atol=PRODUCT_RTOL * dense.max())


def test_error_decreases_with_k():
    scene = default_scene(9)
    R = 16
    g = scene.objects[0]
    t = compute_transfer(g.positions, g.normals, PrecomputeContext(R=R, ray_offset=1e-4, rel_threshold=0.0),
                         caster=RayCaster(scene.meshes()))
    coeffs = lighting_coefficients(proj.from_latlong(scene.environment.latlong, R))
    full = relight(t, coeffs).astype(np.float64)
    errs = [np.linalg.norm(relight(t, truncate(coeffs, k)) - full) for k in (1, 10, 50, 200, 1000)]
    assert all(a >= b - 1e-9 for a, b in zip(errs, errs[1:]))
    assert errs[-1] < 0.2 * errs[0]


def test_default_threshold_error():
    """The default sparsification adds < 0.1 % relative error to the relit default scene."""
    scene = default_scene()
    cfg_exact = PRTConfig(R=32, k="all", rel_threshold=0.0)
    cfg_def = PRTConfig(R=32, k="all")
    exact = render_prt(scene, cfg_exact)
    sparse = render_prt(scene, cfg_def)
    a = np.concatenate(exact.colors).astype(np.float64)
    b = np.concatenate(sparse.colors).astype(np.float64)
    rel = np.sqrt(np.mean((a - b) ** 2)) / np.sqrt(np.mean(a ** 2))
    img_rel = np.sqrt(np.mean((exact.render.image - sparse.render.image) ** 2)) / np.mean(exact.render.image)
    print(f"default threshold: vertex rel RMS {rel:.2e}, image rel RMSE {img_rel:.2e}, "
          f"data {sparse.data_bytes / 1e6:.2f} MB vs {exact.data_bytes / 1e6:.2f} MB")
    assert rel < DEFAULT_THRESHOLD_MAX_REL and img_rel < DEFAULT_THRESHOLD_MAX_REL
    assert sparse.data_bytes < exact.data_bytes


def test_save_load_roundtrip(tmp_path):
    c = np.random.default_rng(0).normal(size=(5, 6 * 4 * 4))
    t = Transfer(sparsify(c, 0.1), 4, 0.1, 123, 1.5)
    t.save(tmp_path / "t.npz")
    u = Transfer.load(tmp_path / "t.npz")
    assert (u.matrix != t.matrix).nnz == 0 and u.R == 4 and u.rays == 123
    assert t.nbytes == t.matrix.data.nbytes + t.matrix.indices.nbytes + t.matrix.indptr.nbytes


def test_unoccludable_scene_casts_no_rays():
    from prt.pipeline import scene_transfers
    from prt.scene.model import Camera, Scene

    g = make_grid_object("g", 2.0, 5)
    scene = Scene("plane", [g], Camera(), Environment(np.ones((8, 16, 3), np.float32)))
    ts = scene_transfers(scene, PRTConfig(R=4))
    assert ts[0].rays == 0


def test_vstack_of_no_parts_needs_R():
    # defect: it read parts[0].R before checking for no parts (IndexError)
    with pytest.raises(ValueError, match="R must be given"):
        Transfer.vstack([])
    with pytest.raises(ValueError, match="R must be given"):
        Transfer.vstack([None])
    e = Transfer.vstack([], R=4)
    assert e.matrix.shape == (0, 6 * 4 * 4) and e.matrix.dtype == np.float32 and e.R == 4 and e.nbytes == 4
    a = Transfer(sparsify(np.eye(2, 96)), 4, rays=3)
    both = Transfer.vstack([a, None, a])
    assert both.n == 4 and both.R == 4 and both.rays == 6
