"""Fig. 2's near/far regions from the geometry alone (harness/evaluation/regions.py) and the lossy
data size by re-sparsification (harness/experiments/datasize.py): issue 12, findings 4 and 5."""
from __future__ import annotations

import numpy as np

from harness.evaluation import regions as G
from prt.geometry.mesh import grid_plane
from prt.geometry.shapes import box_mesh, torus_mesh
from prt.scene.model import Camera, Environment, Scene, SceneObject


def _obj(name, p, f, n, refine=False, grid=None):
    return SceneObject(name, np.asarray(p, np.float64), np.asarray(f), np.asarray(n, np.float64), [0.8] * 3,
                       refine, grid=grid)


def _scene(receiver, *others):
    cam = Camera((0.0, 2.0, 3.0), (0.0, 0.0, 0.0), (0.0, 1.0, 0.0), 40.0, 16, 16)
    env = Environment(np.ones((8, 16, 3), np.float32), 0.0, "white")
    return Scene("t", [receiver, *others], cam, env)


def _plane():
    p, f = grid_plane(2.0, 5)
    return _obj("ground", p, f, np.tile([0.0, 1.0, 0.0], (len(p), 1)), True, grid=(2.0, 5))


def _box(size=(0.4, 0.2, 0.4), lift=0.1):
    p, f, n = box_mesh(size)
    return _obj("box", p + [0.0, lift, 0.0], f, n)


def test_near_region_of_a_box_on_a_plane_closed_form():
    """Box 0.4 x 0.2 x 0.4 resting on y = 0: height 0.2, footprint the square |x|, |z| <= 0.2; near is
    within 0.2 of the square (in the plane)."""
    reg = G.near_region(_scene(_plane(), _box()), 0)
    assert reg.planar and np.allclose(reg.normal, [0, 1, 0])
    (o,) = reg.occluders
    assert np.isclose(o.height, 0.2)
    d = 0.2 / np.sqrt(2)
    pts = np.array([[0.0, 0.0, 0.0], [0.39, 0.0, 0.0], [0.41, 0.0, 0.0], [0.0, 0.0, -0.399],
                    [0.2 + 0.99 * d, 0.0, 0.2 + 0.99 * d], [0.2 + 1.01 * d, 0.0, 0.2 + 1.01 * d], [0.9, 0.0, 0.9]])
    assert G.near_mask(pts, reg).tolist() == [True, True, False, True, True, False, False]
    assert np.allclose(G.distance_to_occluder(pts[:3], reg, o), [0.0, 0.19, 0.21])


def test_near_region_depends_on_geometry_only_and_is_stated():
    s = _scene(_plane(), _box())
    a, b = G.near_region(s, 0), G.near_region(s, 0)
    assert a.occluders[0].height == b.occluders[0].height and np.array_equal(a.occluders[0].hull, b.occluders[0].hull)
    assert "occluder height" in G.NEAR_REGION_DEFINITION and "footprint" in G.NEAR_REGION_DEFINITION
    # a receiver alone: no occluder, nothing near
    alone = G.near_region(_scene(_plane()), 0)
    assert alone.occluders == () and not G.near_mask(np.zeros((3, 3)), alone).any()


def test_near_region_of_a_curved_receiver_uses_the_bounding_box():
    p, f, n = torus_mesh(0.3, 0.1, 12, 6)
    tor = _obj("torus", p, f, n, True)
    reg = G.near_region(_scene(tor, _box((0.1, 0.4, 0.1), lift=0.0)), 0)
    assert not reg.planar and np.allclose(reg.normal, [0, 1, 0])
    (o,) = reg.occluders
    assert np.isclose(o.height, 0.4)
    # box |x|, |z| <= 0.05, |y| <= 0.2: a point at x = 0.4 is 0.35 away (near), at x = 0.46 0.41 (far)
    pts = np.array([[0.4, 0.0, 0.0], [0.46, 0.0, 0.0], [0.0, 0.5, 0.0], [0.0, 0.65, 0.0]])
    assert G.near_mask(pts, reg).tolist() == [True, False, True, False]


def test_resparsify_equals_sparsifying_the_dense_rows():
    """Re-thresholding stored rows at a larger threshold is exact (same rule, same row maxima)."""
    from harness.experiments.datasize import LOSSY_REL_THRESHOLD, csr_nbytes, resparsify
    from prt.transfer.matrix import DEFAULT_REL_THRESHOLD, sparsify

    rng = np.random.default_rng(3)
    dense = (rng.standard_normal((40, 384)) * np.exp(rng.uniform(-12, 0, (40, 384)))).astype(np.float32)
    dense[5] = 0.0  # an all-zero row
    stored = sparsify(dense, DEFAULT_REL_THRESHOLD)
    want = sparsify(dense, LOSSY_REL_THRESHOLD)
    got = resparsify(stored, LOSSY_REL_THRESHOLD)
    assert (got != want).nnz == 0 and np.array_equal(got.indptr, want.indptr)
    assert np.array_equal(got.indices, want.indices) and np.array_equal(got.data, want.data)
    assert csr_nbytes(got) < csr_nbytes(stored)
    assert LOSSY_REL_THRESHOLD == 1e-2
