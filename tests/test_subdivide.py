"""Pure mesh operations of prt.refine.subdivide: conformity, watertightness, area, angles, counts."""
from pathlib import Path

import numpy as np
import pytest

from prt.geometry.mesh import face_areas, grid_plane, vertex_normals
from prt.refine import subdivide as sd

ASSETS = Path(__file__).resolve().parents[1] / "scenes" / "assets"  # shipped with the repository
BUNNY = ASSETS / "meshes" / "bun_zipper_res3.ply"

#: area preservation of a planar mesh: midpoints are exact up to float64 rounding of sums of ~1e4 terms
AREA_RTOL = 1e-12
#: minimum angle of red-green refinement of a right-isosceles grid: red children are similar (45 deg),
#: the closure patterns (1-to-2 of a leg, 1-to-3 with the shorter diagonal) give atan(1/3) at worst
GRID_MIN_ANGLE = np.degrees(np.arctan(1.0 / 3.0))
#: float slack on angles in degrees (arctan2 of float64 cross/dot products)
ANGLE_EPS = 1e-9


def _random_refine(rg, passes, frac, rng, safe_fill=True):
    """Refine a random fraction of leaves per pass (and a few lone safe edges)."""
    for _ in range(passes):
        pick = np.flatnonzero(rng.random(len(rg.leaves)) < frac)
        r, new = rg.plan(pick)
        rg.apply(r, new)
        if safe_fill:
            safe = rg.safe_edges()
            extra = rng.choice(safe, size=min(5, len(safe)), replace=False)
            r, new = rg.plan(np.zeros(0, np.int64), np.sort(extra))
            assert len(new) == len(extra)  # lone safe edges: one new vertex each, nothing forced
            rg.apply(r, new)
    return rg.conforming()[0]


def _grid_rg(n=6):
    p, f = grid_plane(2.0, n)
    return sd.RedGreenMesh(p, np.tile([0.0, 1.0, 0.0], (len(p), 1)), f)


def _check_conforming(p, f, boundary_ok):
    edges, count = sd.edge_face_counts(f)
    assert count.max() <= 2, "an edge is shared by more than two faces"
    b = edges[count == 1]
    assert boundary_ok(p[b[:, 0]]).all() and boundary_ok(p[b[:, 1]]).all(), \
        "an edge used once lies inside the domain (a T-junction)"
    assert len(sd.hanging_vertices(p, f)) == 0, "a vertex lies inside another face's edge"


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_grid_refinement_conforming_area_angle(seed):
    rg = _grid_rg()
    f = _random_refine(rg, 4, 0.3, np.random.default_rng(seed))
    p = rg.positions
    on_border = lambda q: np.isclose(np.abs(q[:, 0]), 1.0) | np.isclose(np.abs(q[:, 2]), 1.0)  # noqa: E731
    _check_conforming(p, f, on_border)
    assert abs(face_areas(p, f).sum() - 4.0) <= AREA_RTOL * 4.0
    assert sd.min_angle(p, f) >= GRID_MIN_ANGLE - ANGLE_EPS
    # orientation kept: every face normal is +y
    fn = np.cross(p[f[:, 1]] - p[f[:, 0]], p[f[:, 2]] - p[f[:, 0]])
    assert (fn[:, 1] > 0).all()
    # every vertex is used
    assert len(np.unique(f)) == rg.n_vertices


def test_icosphere_stays_watertight():
    trimesh = pytest.importorskip("trimesh")
    s = trimesh.creation.icosphere(subdivisions=1)
    p = np.asarray(s.vertices, np.float64)
    rg = sd.RedGreenMesh(p, p / np.linalg.norm(p, axis=1, keepdims=True), np.asarray(s.faces))
    f = _random_refine(rg, 3, 0.25, np.random.default_rng(3))
    m = trimesh.Trimesh(rg.positions, f, process=False)
    assert m.is_watertight and m.is_winding_consistent
    _, count = sd.edge_face_counts(f)
    assert (count == 2).all()
    assert len(sd.hanging_vertices(rg.positions, f)) == 0
    # closed surface: the enclosed volume of the flat-faced mesh is unchanged by midpoint splits
    assert m.volume == pytest.approx(s.volume, rel=1e-12)


def test_midpoint_levels_counts_and_grid():
    p, f = grid_plane(2.0, 5)
    n = vertex_normals(p, f)
    counts = sd.midpoint_vertex_counts(f, len(p), 3)
    for lev in range(4):
        q, _, g = sd.midpoint_levels(p, n, f, lev)
        assert len(q) == counts[lev] == (4 * 2 ** lev + 1) ** 2
        assert len(g) == len(f) * 4 ** lev
    # two midpoint levels of a 5 x 5 grid are the 17 x 17 grid (same points, same face set)
    q, _, g = sd.midpoint_levels(p, n, f, 2)
    ref_p, ref_f = grid_plane(2.0, 17)
    key = lambda x: np.round(x, 9)  # noqa: E731
    order_q = np.lexsort(key(q).T)
    order_r = np.lexsort(key(ref_p).T)
    np.testing.assert_allclose(q[order_q], ref_p[order_r], atol=1e-12)
    remap = np.empty(len(q), np.int64)
    remap[order_q] = order_r
    as_set = lambda ff: {tuple(sorted(t)) for t in ff}  # noqa: E731
    assert as_set(remap[g]) == as_set(ref_f)


def test_resample_grid_exact_and_affine():
    p, _ = grid_plane(2.0, 11)
    q, f = sd.resample_grid(p, 11, 41)
    ref, ref_f = grid_plane(2.0, 41)
    np.testing.assert_allclose(q, ref, atol=1e-15)
    np.testing.assert_array_equal(f, ref_f)
    # an affinely placed plane (rotated, shifted) resamples onto the same affine image
    A = np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]]) * 1.5
    q2, _ = sd.resample_grid(p @ A.T + [1.0, 2.0, 3.0], 11, 41)
    np.testing.assert_allclose(q2, ref @ A.T + [1.0, 2.0, 3.0], atol=1e-13)


def test_safe_edges_exclude_halves_of_hanging_edges():
    rg = _grid_rg(3)
    r, new = rg.plan([0])
    rg.apply(r, new)
    safe = rg.safe_edges()
    mids = rg._leaf_mids()
    hk, _ = rg._hanging_halves(mids)
    assert len(hk) > 0
    assert not np.isin(hk, safe).any()
    # splitting a half of a hanging edge forces the coarse neighbour to refine (1-irregularity)
    r2, new2 = rg.plan(np.zeros(0, np.int64), hk[:1])
    assert r2.any()
    rg.apply(r2, new2)
    f = rg.conforming()[0]
    assert len(sd.hanging_vertices(rg.positions, f)) == 0


@pytest.mark.skipif(not BUNNY.exists(), reason=f"asset {BUNNY} absent")
def test_nonmanifold_bunny_does_not_crash():
    trimesh = pytest.importorskip("trimesh")
    m = trimesh.load(BUNNY, process=False)
    p, f = np.asarray(m.vertices, np.float64), np.asarray(m.faces, np.int64)
    _, count0 = sd.edge_face_counts(f)
    rg = sd.RedGreenMesh(p, vertex_normals(p, f), f)
    g = _random_refine(rg, 2, 0.2, np.random.default_rng(4))
    assert count0.max() > 2  # the asset is non-manifold (and has duplicate faces)
    # non-manifold edges are split consistently: one midpoint per edge, seen by every face on it,
    # so no vertex ends up inside another face's edge
    assert len(sd.hanging_vertices(rg.positions, g)) == 0
    assert abs(face_areas(rg.positions, g).sum() - face_areas(p, f).sum()) <= 1e-9 * face_areas(p, f).sum()
    assert np.isfinite(rg.normals).all()


@pytest.mark.parametrize("seed", [0, 1])
def test_held_leaf_edges_are_those_a_fresh_lookup_gives(seed):
    # apply() and the promotion of full leaves keep the leaves' edge keys and midpoints up to date without looking
    # every leaf up again: after every step they equal face_edge_keys of the leaves and the midpoint map's lookup
    rg = _grid_rg(7)
    rng = np.random.default_rng(seed)
    for _ in range(5):
        pick = np.flatnonzero(rng.random(len(rg.leaves)) < 0.3)
        rg.apply(*rg.plan(pick))
        safe = rg.safe_edges()
        rg.apply(*rg.plan(np.zeros(0, np.int64), np.sort(rng.choice(safe, size=min(7, len(safe)), replace=False))))
        keys, mids = rg.leaf_edges()
        np.testing.assert_array_equal(keys, sd.face_edge_keys(rg.leaves))
        np.testing.assert_array_equal(mids, rg.mids.get(sd.face_edge_keys(rg.leaves)))
        assert not (mids >= 0).all(axis=1).any()  # full leaves were promoted
