"""The edge-length floor of adaptive refinement (``RefineConfig.min_edge``): the predicates in closed form, then
refinements of a 5 x 5 grid (spacing 0.5) under a floor of 0.25 that stop with the budget unspent, every vertex the
midpoint of an edge at least twice the floor long (red-green: on the 9 x 9 lattice of spacing 0.25, no edge shorter
than the floor), with both splits; the bad values as one-line errors."""
import numpy as np
import pytest

from prt.config import PRTConfig
from prt.errors import InputError
from prt.refine.adaptive import refine_scene
from prt.refine.config import RefineConfig
from harness.cache import refined_key
from prt.refine.edgesplit import MIN_EDGE_CROSS, mesh_edges, split_cross_lengths
from prt.refine.subdivide import MIN_EDGE_RTOL, faces_splittable, key_ends, splittable, unique_edges
from prt.scene.model import default_scene

#: small cube maps keep the ray casting cheap (6 x 8 x 8 = 384 directions)
PRT = PRTConfig(R=8)
#: the base grid's side and spacing on the default scene's 2 x 2 ground, and the floor: half the spacing
BASE, SPACING, FLOOR = 5, 0.5, 0.25
#: the lattice a floor of FLOOR allows on that base: 9 x 9 points
LATTICE_VERTICES = 81
#: a budget far above the lattice, so the floor and not the budget stops the refinement
BUDGET = 400
#: lattice coordinates are multiples of FLOOR up to float rounding of the midpoints
LATTICE_ATOL = 1e-9


def test_splittable_in_closed_form():
    p = np.array([[0.0, 0, 0], [0.5, 0, 0], [0.49, 0, 0], [0, 0, 0.3]])
    a, b = np.zeros(3, np.int64), np.array([1, 2, 3])
    # halves of 0.25 (exactly the floor), 0.245 and 0.15
    assert splittable(p, a, b, FLOOR).tolist() == [True, False, False]
    assert splittable(p, a, b, 0.0).tolist() == [True, True, True]  # no floor
    # an edge a rounding short of twice the floor is still split; one a part in 10^4 short is not
    q = np.array([[0.0, 0, 0], [0.5 * (1 - MIN_EDGE_RTOL / 2), 0, 0], [0.5 * (1 - 1e-4), 0, 0]])
    assert splittable(q, np.zeros(2, np.int64), np.array([1, 2]), FLOOR).tolist() == [True, False]
    # a face: all three edges (right isosceles, legs 0.5: hypotenuse 0.707; legs 0.3 are too short)
    f = np.array([[0, 1, 2]])
    tri = lambda s: np.array([[0.0, 0, 0], [s, 0, 0], [0, 0, s]])  # noqa: E731
    assert faces_splittable(tri(0.5), f, FLOOR).tolist() == [True]
    assert faces_splittable(tri(0.3), f, FLOOR).tolist() == [False]


def test_split_cross_lengths_in_closed_form():
    """The unit square's diagonal: its midpoint is sqrt(2)/2 from the corners 1 and 3. A side: its midpoint is
    sqrt(1 + 1/4) from the far corner of its one face. A thin face's long edge: the new edge is its height."""
    sq, p = np.array([[0, 1, 2], [0, 2, 3]]), np.array([[0.0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]])
    keys, fe = mesh_edges(sq)
    a, b = key_ends(keys)
    got = split_cross_lengths(p, sq, fe, len(keys))
    diag = (a == 0) & (b == 2)
    np.testing.assert_allclose(got[diag], np.sqrt(2) / 2)
    np.testing.assert_allclose(got[~diag], np.sqrt(1.25))
    thin, tf = np.array([[0.0, 0, 0], [1, 0, 0], [0.5, 0.1, 0]]), np.array([[0, 1, 2]])
    keys, fe = mesh_edges(tf)
    a, b = key_ends(keys)
    np.testing.assert_allclose(split_cross_lengths(thin, tf, fe, 3)[(a == 0) & (b == 1)], 0.1)


def _parent_lengths(positions, n_base: int) -> np.ndarray:
    """For each vertex from ``n_base`` on (each the midpoint of an edge split before it), the longest ``|p_a - p_b|``
    over the earlier vertices ``a, b`` whose midpoint it is: the length of the edge it split, or more where another
    pair shares the midpoint (``(n - n_base,) float64``; 0 where no pair has it)."""
    p = np.asarray(positions, np.float64)
    out = np.zeros(len(p) - n_base)
    for v in range(n_base, len(p)):  # a test-sized mesh: all pairs before v
        q = p[:v]
        mid = 0.5 * (q[:, None] + q[None])
        hit = np.all(np.abs(mid - p[v]) <= LATTICE_ATOL, axis=2)
        if hit.any():
            i, j = np.nonzero(hit)
            out[v - n_base] = np.linalg.norm(q[i] - q[j], axis=1).max()
    return out


def _lengths(obj) -> np.ndarray:
    e = unique_edges(obj.faces)
    return np.linalg.norm(obj.positions[e[:, 0]] - obj.positions[e[:, 1]], axis=1)


@pytest.mark.parametrize("split", ["edge", "red_green"])
def test_a_floor_stops_the_refinement_on_its_lattice(split):
    """Under a floor of half the base spacing, only edges at least twice the floor long are split, so the
    refinement stops (stop "min_edge") with the budget unspent, every new vertex the midpoint of such an edge.
    Red-green's leaves stay similar to the base's right isosceles triangles, so its vertices are points of the
    9 x 9 lattice and no edge is shorter than the floor. Edge splits cut sides, whose new edges across the faces
    are not axis-aligned; those are at least MIN_EDGE_CROSS of the floor. Without the floor, the same budget goes
    finer."""
    scene = default_scene(grid_vertices=11, width=24, height=24)
    rc = RefineConfig(criterion="lighting", vertices=BUDGET, base_vertices=BASE, split=split, min_edge=FLOOR)
    res = refine_scene(scene, rc, PRT)
    obj = res.scene.objects[res.index]
    assert res.stats["stop"] == "min_edge"
    assert BASE * BASE < obj.n_vertices == res.transfer.n < BUDGET
    assert _parent_lengths(obj.positions, BASE * BASE).min() >= 2 * FLOOR * (1 - MIN_EDGE_RTOL)
    if split == "red_green":
        assert obj.n_vertices <= LATTICE_VERTICES and _lengths(obj).min() >= FLOOR * (1 - MIN_EDGE_RTOL)
        xz = (obj.positions[:, [0, 2]] - obj.positions[:, [0, 2]].min(0)) / FLOOR
        np.testing.assert_allclose(xz, np.round(xz), atol=LATTICE_ATOL)
    else:  # every edge a half of a split edge (>= the floor), a new edge across a face or a base edge
        assert _lengths(obj).min() >= MIN_EDGE_CROSS * FLOOR * (1 - MIN_EDGE_RTOL)
    free = refine_scene(scene, RefineConfig(criterion="lighting", vertices=BUDGET, base_vertices=BASE, split=split),
                        PRT)
    assert free.stats["stop"] == "budget" and free.stats["vertices"] == BUDGET
    assert _parent_lengths(free.scene.objects[free.index].positions, BASE * BASE).min() < 2 * FLOOR * (1 - MIN_EDGE_RTOL)


@pytest.mark.parametrize("split", ["edge", "red_green"])
def test_a_floor_below_the_budget_changes_nothing(split):
    """A floor finer than anything the budget reaches leaves the mesh as it is without one."""
    scene = default_scene(grid_vertices=11, width=24, height=24)
    kw = dict(criterion="lighting", vertices=120, base_vertices=BASE, split=split)
    a = refine_scene(scene, RefineConfig(**kw), PRT).scene.objects[0]
    b = refine_scene(scene, RefineConfig(min_edge=1e-6, **kw), PRT).scene.objects[0]
    assert np.array_equal(a.faces, b.faces) and np.array_equal(a.positions, b.positions)


@pytest.mark.parametrize("bad", [-0.1, float("nan"), float("inf"), True, "0.1"])
def test_bad_floors_are_one_line_errors(bad):
    scene = default_scene(grid_vertices=11, width=24, height=24)
    with pytest.raises(InputError, match="min_edge: must be a finite length >= 0") as e:
        refine_scene(scene, RefineConfig(vertices=100, base_vertices=BASE, min_edge=bad), PRT)
    assert "\n" not in str(e.value)


def test_the_floor_in_the_mesh_cache_key():
    """No floor keeps the key's fields as they were; equal floors are one key whatever their number type;
    uniform meshes, which take no floor, ignore it."""
    scene = default_scene(grid_vertices=11, width=24, height=24)
    key = lambda **kw: refined_key(scene, 0, RefineConfig(vertices=100, **kw), PRT)  # noqa: E731
    assert key(min_edge=1) == key(min_edge=1.0) == key(min_edge=np.float64(1.0)) != key(min_edge=0.0)
    assert key(method="uniform", min_edge=0.5) == key(method="uniform")
