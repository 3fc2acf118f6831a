"""The pieces of the adaptive refinement (prt/refine/adaptive.py), each on hand-built input: the edge-term
cache, the selection of a pass's leaves, the exact-budget fill and the statistics."""
import numpy as np
import pytest
import scipy.sparse as sp

from prt.geometry.mesh import grid_plane
from prt.refine import criteria
from prt.refine.adaptive import (EdgeTermCache, adaptive_stats, candidates, fill_single_edges, fit_prefix,
                                 in_band, leaf_order, mesh_eps, pass_cap, uniform_stats)
from prt.refine.config import RefineConfig
from prt.refine.subdivide import RedGreenMesh, edge_keys, face_edge_keys, key_ends


def _grid3():
    """The 3 x 3 grid (9 vertices, 8 faces) as a fresh red-green mesh. Its faces, in order:
    [0,3,1] [1,4,2] [3,6,4] [4,7,5] [1,3,4] [2,4,5] [4,6,7] [5,7,8]."""
    p, f = grid_plane(2.0, 3)
    return RedGreenMesh(p, np.tile([0.0, 1.0, 0.0], (len(p), 1)), f)


def _keys(*pairs):
    a, b = np.array(pairs).T
    return np.sort(edge_keys(a, b))


# ----------------------------------------------------------------------------- edge-term cache
def _rows():
    rng = np.random.default_rng(3)
    dense = rng.normal(size=(5, 16)) * (rng.random((5, 16)) < 0.6)
    return sp.csr_matrix(dense.astype(np.float32))


def _unique_keys(faces):
    return np.unique(face_edge_keys(np.asarray(faces)).ravel())


def test_edge_term_cache_same_values_evaluates_only_new_edges():
    T = _rows()
    calls = []

    def evaluate(a, b):
        calls.append((a.copy(), b.copy()))
        return criteria.paper_edge_terms(T, a, b)

    def fresh(keys):
        return criteria.paper_edge_terms(T, *key_ends(keys))

    cache = EdgeTermCache()
    k1 = _unique_keys([[0, 1, 2], [1, 3, 2]])  # edges 01 02 12 13 23
    np.testing.assert_array_equal(cache.terms(k1, evaluate), fresh(k1))
    assert cache.evaluated == 5 and len(calls) == 1
    # one more face over existing vertices: edges 02 and 23 are held, 03 is the one new edge
    k2 = _unique_keys([[0, 1, 2], [1, 3, 2], [0, 2, 3]])
    np.testing.assert_array_equal(cache.terms(k2, evaluate), fresh(k2))
    assert cache.evaluated == 6 and len(calls) == 2
    np.testing.assert_array_equal(calls[1][0], [0])
    np.testing.assert_array_equal(calls[1][1], [3])
    # nothing new: no evaluation at all
    cache.terms(k2, evaluate)
    assert cache.evaluated == 6 and len(calls) == 2
    # an edge that leaves the mesh is evaluated again when it returns, with the same value
    cache.terms(k1, evaluate)
    np.testing.assert_array_equal(cache.terms(k2, evaluate), fresh(k2))
    assert cache.evaluated == 7


def test_mesh_eps_equals_the_criterion_on_the_whole_mesh():
    # the cached per-face eps is bit for bit the criterion evaluated afresh on the mesh, alpha included
    T = _rows()
    faces = np.array([[0, 1, 2], [1, 3, 2], [2, 3, 4]])
    a = np.radians(40.0)
    normals = np.array([[0, 1, 0], [np.sin(a), np.cos(a), 0], [0, 1, 0], [0, np.cos(a), np.sin(a)], [0, 1, 0]])
    for alpha in (0.0, 3.0):
        eps, uk, inv = mesh_eps(faces, normals, alpha, EdgeTermCache(),
                                lambda x, y: criteria.paper_edge_terms(T, x, y))
        np.testing.assert_array_equal(eps, criteria.paper(T, faces, normals, alpha))
        np.testing.assert_array_equal(uk[inv].reshape(-1, 3), face_edge_keys(faces))


# ----------------------------------------------------------------------------- the leaves of a pass
def test_candidates_and_pass_cap():
    eps = np.array([0.1, 0.9, 0.5, 0.35])
    np.testing.assert_array_equal(candidates(eps, 0.35), [False, True, True, False])  # strictly above
    np.testing.assert_array_equal(candidates(eps, None), [True] * 4)
    assert pass_cap(100, 1000, RefineConfig(threshold=0.1)) == 1000  # threshold mode: the whole remainder
    assert pass_cap(100, 1000, RefineConfig(vertices=2000, growth=0.5)) == 50
    assert pass_cap(100, 20, RefineConfig(vertices=2000, growth=0.5)) == 20
    assert pass_cap(1, 20, RefineConfig(vertices=2000, growth=0.1)) == 1  # at least one


def test_leaf_order_unique_parents_in_eps_order():
    eps = np.array([0.1, 0.9, 0.5, 0.9, 0.3, 0.7, 0.2, 0.4])
    parent = np.array([0, 0, 1, 1, 2, 2, 3, 3])  # two faces per red leaf (closure faces share theirs)
    cand = candidates(eps, 0.35)  # faces 1 2 3 5 7
    # faces by eps: 1 (0.9), 3 (0.9, after 1: stable), 5 (0.7), 2 (0.5), 7 (0.4) -> leaves 0 1 2 1 3
    np.testing.assert_array_equal(leaf_order(eps, cand, parent), [0, 1, 2, 3])
    np.testing.assert_array_equal(leaf_order(eps, candidates(eps, 0.8), parent), [0, 1])
    assert len(leaf_order(eps, candidates(eps, 1.0), parent)) == 0


def test_fit_prefix_on_a_fresh_grid():
    # leaves 0 [0,3,1], 4 [1,3,4], 1 [1,4,2]: their own unsplit edges add 3, then 2 (13 shared), then 2 (14)
    rg = _grid3()
    order = np.array([0, 4, 1])
    edges = [[(0, 3), (1, 3), (0, 1)], [(3, 4), (1, 4)], [(2, 4), (1, 2)]]
    assert fit_prefix(rg, order, 2) is None  # not even the first leaf fits
    for cap, K in ((3, 1), (4, 1), (5, 2), (6, 2), (7, 3), (100, 3)):
        refine, new = fit_prefix(rg, order, cap)
        np.testing.assert_array_equal(np.flatnonzero(refine), np.sort(order[:K]))
        np.testing.assert_array_equal(new, _keys(*sum(edges[:K], [])))


def test_fit_prefix_shrinks_when_the_closure_overshoots():
    rg = _grid3()
    rg.apply(*rg.plan([0]))  # leaf [0,3,1] red: its neighbour [1,3,4] now hangs on edge 1-3
    m13 = int(rg.mids.get(edge_keys(1, 3)))
    child = int(np.flatnonzero([(1 in f) and (m13 in f) for f in rg.leaves.tolist()])[0])
    neighbour = int(np.flatnonzero([sorted(f) == [1, 3, 4] for f in rg.leaves.tolist()])[0])
    # splitting the child splits a half of the hanging edge 1-3: the neighbour must be refined too,
    # 3 own edges + 2 of the neighbour's (3-4, 1-4)
    refine, new = rg.plan([child])
    assert refine[neighbour] and len(new) == 5
    assert fit_prefix(rg, [child], 3) is None  # own edges fit 3, the closure does not
    refine, new = fit_prefix(rg, [child], 5)
    assert refine[child] and refine[neighbour] and len(new) == 5


# ----------------------------------------------------------------------------- exact-budget fill
def test_fill_single_edges_lands_exactly_on_the_budget():
    rg = _grid3()
    faces, _ = rg.conforming()
    eps = np.array([0.8, 0.1, 0.3, 0.2, 0.5, 0.05, 0.6, 0.7])
    cand = candidates(eps, None)
    uk, inv = np.unique(face_edge_keys(faces).ravel(), return_inverse=True)
    budget = rg.n_vertices + 2
    assert fit_prefix(rg, leaf_order(eps, cand, np.arange(8)), budget - rg.n_vertices) is None  # a leaf needs 3
    refine, new = fill_single_edges(rg, eps, cand, uk, inv.ravel(), budget - rg.n_vertices)
    assert not refine.any() and len(new) == 2
    # by hand: an edge's priority is the largest eps of its faces; 0.8 (face [0,3,1]) has edges 01, 03, 13;
    # ties go to the smaller key: 01 and 03
    np.testing.assert_array_equal(new, _keys((0, 1), (0, 3)))
    rg.apply(refine, new)
    assert rg.n_vertices == budget
    faces, _ = rg.conforming()
    assert len(faces) == 8 + 2  # each single split adds one vertex and one face (boundary edges here)
    # nothing bordering a candidate face: no plan
    uk, inv = np.unique(face_edge_keys(faces).ravel(), return_inverse=True)
    assert fill_single_edges(rg, np.ones(len(faces)), np.zeros(len(faces), bool), uk, inv.ravel(), 1) is None


# ----------------------------------------------------------------------------- statistics
def test_stats_arithmetic():
    p = np.array([[0.0, 0, 0], [1, 0, 0], [0, 0, 1], [1, 0, 1]])
    f = np.array([[0, 2, 1], [1, 2, 3]])  # two right isosceles triangles: min angle 45 degrees
    s = adaptive_stats(p, f, np.array([0.5, 2.0]), criterion="paper", added=[3, 5], base_vertices=2, rays=70,
                       caster_rays=60, transfer_s=1.5, total_s=2.0, edges_evaluated=9, stop="budget")
    assert s["passes"] == 2 and s["added_per_pass"] == [3, 5] and s["vertices"] == 4 and s["triangles"] == 2
    assert s["bookkeeping_s"] == 0.5 and s["bookkeeping_frac"] == 0.25 and s["total_s"] == 2.0
    assert s["eps_max"] == 2.0 and s["min_angle_deg"] == pytest.approx(45.0, abs=1e-12)
    assert (s["rays"], s["caster_rays"], s["edges_evaluated"], s["stop"]) == (70, 60, 9, "budget")
    z = adaptive_stats(p, f, np.zeros(0), criterion="lighting", added=[], base_vertices=4, rays=0, caster_rays=0,
                       transfer_s=0.0, total_s=0.0, edges_evaluated=0, stop="threshold")
    assert z["bookkeeping_frac"] == 0.0 and z["eps_max"] == 0.0 and z["passes"] == 0
    u = uniform_stats(p, f, rays=10, transfer_s=0.25, total_s=1.0)
    assert (u["method"], u["passes"], u["vertices"], u["triangles"]) == ("uniform", 0, 4, 2)
    assert u["bookkeeping_s"] == 0.75 and u["transfer_s"] + u["bookkeeping_s"] == u["total_s"]


def test_in_band_by_hand():
    # the leaves at or above band x the best of all objects: one object 8, 5, 4, 3 with band 1/2 -> 8, 5, 4
    assert in_band([np.array([8.0, 5.0, 4.0, 3.0])], 0.5) == [3]
    # several objects: the best of all sets the floor (8 -> 4): 8 of the first, 5 and 4.5 of the second
    assert in_band([np.array([8.0, 3.0]), np.array([5.0, 4.5, 1.0]), np.zeros(0)], 0.5) == [1, 2, 0]
    # no band (eps: a split keeps a hard boundary's whole difference), or nothing to rank: every leaf
    assert in_band([np.array([8.0, 1.0])], None) == [2]
    assert in_band([np.zeros(2)], 0.5) == [2]
    from prt.refine.config import PASS_BAND

    assert PASS_BAND["eps"] is None and PASS_BAND["sqrt_area"] == PASS_BAND["screen"] == np.sqrt(1 / 4)


def test_growing_rows_keep_their_views_and_refuse_other_shapes():
    """The radiance buffer of a refinement (_GrowingRows): appended blocks read back in order through one
    view, a view taken before the buffer grows still holds its rows, views are read-only, and a block of another
    row shape is a ValueError (never broadcast into the rows)."""
    from prt.refine.adaptive import _GrowingRows

    g = _GrowingRows((3,), cap=2)
    a = np.arange(6.0).reshape(2, 3)
    g.append(a)
    first = g.view()
    g.append(a + 10)  # past the capacity: a new buffer
    g.append(np.zeros((0, 3)))
    np.testing.assert_array_equal(g.view(), np.vstack([a, a + 10]))
    np.testing.assert_array_equal(first, a)
    assert not g.view().flags.writeable and not first.flags.writeable
    for bad in (np.zeros(3), np.zeros((1, 4)), np.zeros((2, 3, 1))):
        with pytest.raises(ValueError, match="_GrowingRows: rows of shape"):
            g.append(bad)
    one = _GrowingRows(())  # one lighting: radiance (n,)
    one.append(np.array([1.0, 2.0]))
    one.append(np.array([3.0]))
    np.testing.assert_array_equal(one.view(), [1.0, 2.0, 3.0])
