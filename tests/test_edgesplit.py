"""Refinement by edge splits (prt/refine/edgesplit.py, ``RefineConfig(split="edge")``): the edge tables and the
matching in closed form on small meshes, splits that keep the mesh conforming and oriented, a step across a
line splitting exactly the edges that cross it, and refine_scene's budget, rays and rows."""
import dataclasses

import numpy as np
import pytest

from prt.config import PRTConfig
from prt.errors import InputError
from prt.geometry.mesh import face_areas, grid_plane
from prt.refine.adaptive import refine_scene
from prt.refine.config import RefineConfig
from prt.refine.edgesplit import (EdgeMesh, choose_edges, edge_faces, edge_pass, edge_priority, mesh_edges,
                                  split_faces, split_min_angles)
from prt.refine.subdivide import edge_face_counts, hanging_vertices, key_ends
from prt.scene.model import default_scene
from prt.transfer.context import PrecomputeContext, scene_caster
from prt.transfer.precompute import compute_transfer

#: small cube maps keep the ray casting cheap (6 x 8 x 8 = 384 directions)
PRT = PRTConfig(R=8)
#: rows appended pass by pass against a from-scratch precompute of the same vertices (tests/test_refine.py's)
ROW_ATOL = 1e-6

#: the unit square as two triangles, counter-clockwise seen from +z: the diagonal (0, 2) is shared
SQUARE = np.array([[0, 1, 2], [0, 2, 3]])
SQUARE_P = np.array([[0.0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]])


def test_edges_and_their_faces_of_a_square():
    keys, fe = mesh_edges(SQUARE)
    a, b = key_ends(keys)
    assert sorted(zip(a.tolist(), b.tolist())) == [(0, 1), (0, 2), (0, 3), (1, 2), (2, 3)]
    fof = edge_faces(fe, len(keys))
    diag = int(np.flatnonzero((a == 0) & (b == 2))[0])
    assert sorted(fof[diag].tolist()) == [0, 1]
    others = np.delete(np.arange(5), diag)
    assert np.all(fof[others, 1] == -1)  # the four sides are boundary edges, one face each
    for f in range(2):  # face_edges point at the face's own edges, (v_j, v_j+1)
        for j in range(3):
            k = fe[f, j]
            assert {int(a[k]), int(b[k])} == {int(SQUARE[f, j]), int(SQUARE[f, (j + 1) % 3])}


def test_an_edge_of_three_faces_is_refused():
    with pytest.raises(ValueError, match="more than two faces"):
        _, fe = mesh_edges(np.array([[0, 1, 2], [0, 1, 3], [0, 1, 4]]))
        edge_faces(fe, int(fe.max()) + 1)


def test_choose_edges_matches_greedily_by_priority():
    keys, fe = mesh_edges(SQUARE)
    fof = edge_faces(fe, len(keys))
    a, b = key_ends(keys)
    diag = int(np.flatnonzero((a == 0) & (b == 2))[0])
    pri = np.ones(len(keys))
    pri[diag] = 5.0
    # the diagonal first: it takes both faces, so nothing else fits
    assert choose_edges(pri, fof, 10).tolist() == [diag]
    # without the diagonal, one side of each triangle: the best side of each face
    pri[diag] = 0.0
    pri[[0, 1, 2, 3, 4]] += np.array([0.1, 0.2, 0.3, 0.4, 0.5])
    pri[diag] = 0.0
    got = choose_edges(pri, fof, 10)
    assert len(got) == 2 and len(set(fof[got, 0].tolist())) == 2
    for f in range(2):  # the side chosen for each face is its best one
        sides = [e for e in range(5) if e != diag and fof[e, 0] == f]
        assert max(sides, key=lambda e: pri[e]) in got.tolist()
    assert len(choose_edges(pri, fof, 1)) == 1  # the cap
    assert len(choose_edges(np.zeros(5), fof, 10)) == 0  # nothing with a zero term


def test_choose_edges_on_a_grid_never_shares_a_face():
    p, f = grid_plane(2.0, 9)
    keys, fe = mesh_edges(f)
    fof = edge_faces(fe, len(keys))
    pri = np.random.default_rng(0).random(len(keys))
    got = choose_edges(pri, fof, 10_000)
    used = np.concatenate([fof[got, 0], fof[got, 1][fof[got, 1] >= 0]])
    assert len(used) == len(np.unique(used))
    # maximal: every edge left out touches a face already taken
    free = np.setdiff1d(np.arange(len(keys)), got)
    taken = np.zeros(len(f), bool)
    taken[used] = True
    assert np.all(taken[fof[free, 0]] | np.where(fof[free, 1] >= 0, taken[np.maximum(fof[free, 1], 0)], False))


def test_split_keeps_area_orientation_and_conformity():
    p, f = grid_plane(2.0, 6)
    p = np.asarray(p, np.float64)
    n = np.tile([0.0, 1.0, 0.0], (len(p), 1))
    mesh = EdgeMesh(p, n, f)
    rng = np.random.default_rng(3)
    sign0 = np.sign(np.cross(p[f[:, 1]] - p[f[:, 0]], p[f[:, 2]] - p[f[:, 0]])[:, 1])
    for _ in range(4):
        keys, fe = mesh_edges(mesh.faces)
        chosen = choose_edges(rng.random(len(keys)), edge_faces(fe, len(keys)), 40)
        ids = mesh.split(keys, fe, chosen)
        assert len(ids) == len(chosen)
        a, b = key_ends(keys[chosen])
        np.testing.assert_array_equal(mesh.positions[ids], 0.5 * (mesh.positions[a] + mesh.positions[b]))
    q, g = mesh.positions, mesh.faces
    assert np.isclose(face_areas(q, g).sum(), 4.0)  # the 2 x 2 plane, no overlap, no gap
    s = np.sign(np.cross(q[g[:, 1]] - q[g[:, 0]], q[g[:, 2]] - q[g[:, 0]])[:, 1])
    assert np.all(s == sign0[0]) and np.all(sign0 == sign0[0])  # every face keeps the grid's winding
    _, count = edge_face_counts(g)
    assert count.max() == 2
    assert len(hanging_vertices(q, g)) == 0  # conforming: no vertex inside another face's edge
    bk = edge_face_counts(g)[0][count == 1]
    assert np.isclose(np.linalg.norm(q[bk[:, 0]] - q[bk[:, 1]], axis=1).sum(), 8.0)  # the boundary's length kept


def test_split_faces_refuses_two_split_edges_in_one_face():
    keys, fe = mesh_edges(SQUARE)
    mid = np.full(len(keys), -1)
    mid[fe[0, 0]], mid[fe[0, 1]] = 4, 5
    with pytest.raises(ValueError, match="two split edges"):
        split_faces(SQUARE, fe, mid)


class _Step:
    """An object state over a grid whose 'radiance' is a step across x = 0.1: edge terms are the jump."""

    def __init__(self):
        p, f = grid_plane(2.0, 9)
        self.rg = EdgeMesh(p, np.tile([0.0, 1.0, 0.0], (len(p), 1)), f)
        self.caster, self.camera, self.view_rays = None, None, 0
        from prt.refine.adaptive import EdgeTermCache, FaceDensityCache

        self.cache, self.densities = EdgeTermCache(), FaceDensityCache()

    def evaluate(self, a, b):
        x = self.rg.positions[:, 0]
        return np.abs((x[a] > 0.1).astype(float) - (x[b] > 0.1))


def test_a_step_splits_exactly_the_edges_across_it():
    st = _Step()
    keys, _ = mesh_edges(st.rg.faces)
    a, b = key_ends(keys)
    x = st.rg.positions[:, 0]
    crossing = set(np.flatnonzero((x[a] > 0.1) != (x[b] > 0.1)).tolist())
    n0 = len(st.rg.positions)
    out = edge_pass([st], "eps", cap=10_000)
    ids = out[0][1]
    # every new vertex is the midpoint of an edge across the step, and no face had two of them
    new = st.rg.positions[ids]
    assert len(ids) > 0 and len(ids) <= len(crossing)
    for c in new:
        d = np.linalg.norm(0.5 * (st.rg.positions[a] + st.rg.positions[b]) - c, axis=1)
        assert int(np.argmin(d)) in crossing and d.min() < 1e-12
    assert len(st.rg.positions) == n0 + len(ids)


class _Flat(_Step):
    def evaluate(self, a, b):
        return np.zeros(len(a))


def test_a_flat_field_splits_the_longest_edges_and_meets_the_budget():
    """With every term zero, a pass splits the longest edges (the grid's diagonals), so a budget is met; with an
    angle floor no split can keep, nothing is split (the caller stops, "stalled")."""
    st = _Flat()
    keys, _ = mesh_edges(st.rg.faces)
    a, b = key_ends(keys)
    length = np.linalg.norm(st.rg.positions[a] - st.rg.positions[b], axis=1)
    out = edge_pass([st], "eps", cap=5)
    assert len(out[0][1]) == 5
    assert np.allclose(length[np.searchsorted(keys, out[0][2])], length.max())
    sliver = _Flat()  # one triangle with a 5.7 degree angle: any split keeps an angle at most that
    sliver.rg = EdgeMesh([[0.0, 0, 0], [0, 0, 10], [1, 0, 0]], np.tile([0.0, 1.0, 0.0], (3, 1)), [[0, 1, 2]])
    assert edge_pass([sliver], "eps", cap=5, min_angle_deg=10.0) == []
    ground = default_scene(grid_vertices=11, width=24, height=24)
    ground = ground.replace_object(1, dataclasses.replace(ground.objects[1], positions=ground.objects[1].positions[:0],
                                                          faces=ground.objects[1].faces[:0],
                                                          normals=ground.objects[1].normals[:0]))
    res = refine_scene(ground, RefineConfig(criterion="lighting", vertices=200, base_vertices=7, split="edge"), PRT)
    assert res.stats["vertices"] == 200 and res.stats["stop"] == "budget"


def test_a_non_manifold_mesh_is_a_one_line_error():
    scene = default_scene(grid_vertices=11, width=24, height=24)
    g = scene.objects[0]
    f0 = g.faces[0]
    fin = np.array([[f0[0], f0[1], len(g.positions)]])  # a face on the first face's first edge
    fins = np.vstack([fin, [[f0[1], f0[0], len(g.positions)]]])  # and a second: that edge is in three or four faces
    obj = g.with_mesh(np.vstack([g.positions, [[0.0, 1.0, 0.0]]]), np.vstack([g.faces, fins]),
                      np.vstack([g.normals, [[0.0, 1.0, 0.0]]]))
    scene = scene.replace_object(0, dataclasses.replace(obj, grid=None))
    with pytest.raises(InputError, match="split edge needs every edge in at most two faces"):
        refine_scene(scene, RefineConfig(criterion="paper", vertices=200, split="edge"), PRT)


def test_split_min_angles_in_closed_form():
    """The unit square's diagonal split makes four right isosceles triangles (45 degrees). A side split cuts
    its triangle into one with legs 0.5 and 1 (smallest angle atan(1/2)) and one from a corner to the side's
    midpoint and the far corner, whose angle there is atan(1) - atan(1/2) = atan(1/3), the smaller."""
    keys, fe = mesh_edges(SQUARE)
    a, b = key_ends(keys)
    got = split_min_angles(SQUARE_P, SQUARE, fe, len(keys))
    diag = (a == 0) & (b == 2)
    np.testing.assert_allclose(got[diag], 45.0)
    np.testing.assert_allclose(got[~diag], np.degrees(np.arctan(1 / 3)))


def test_an_angle_floor_keeps_every_angle_above_it():
    scene = default_scene(grid_vertices=11, width=24, height=24)
    res = refine_scene(scene, RefineConfig(criterion="lighting", vertices=300, base_vertices=7, split="edge",
                                           edge_min_angle_deg=20.0), PRT)
    assert res.stats["min_angle_deg"] >= 20.0 - 1e-9
    assert res.stats["vertices"] <= 300


def test_edge_priority_weighs_by_the_faces_beside_the_edge():
    fof = np.array([[0, 1], [1, -1]])
    np.testing.assert_allclose(edge_priority([2.0, 3.0], fof, [4.0, 5.0]), [2.0 * 3.0, 3.0 * np.sqrt(5.0)])


@pytest.mark.parametrize("criterion", ["paper", "lighting", "family", "midpoint"])
def test_refine_scene_with_edge_splits(criterion):
    scene = default_scene(grid_vertices=11, width=24, height=24)
    caster = scene_caster(scene)
    res = refine_scene(scene, RefineConfig(criterion=criterion, vertices=300, base_vertices=7, split="edge"), PRT,
                       caster=caster)
    obj = res.scene.objects[res.index]
    assert obj.n_vertices == 300 == res.transfer.n == res.stats["vertices"]
    assert res.stats["split"] == "edge" and res.stats["stop"] == "budget" and res.stats["passes"] >= 2
    # each vertex traced once; the midpoint criterion's new vertices are its probes (never traced twice)
    assert caster.rays_cast == res.stats["rays"] + res.stats["view_rays"]
    if criterion == "midpoint":
        assert res.stats["probes_split"] == 300 - 49 and res.stats["probes"] >= res.stats["probes_split"]
    _, count = edge_face_counts(obj.faces)
    assert count.max() == 2 and len(hanging_vertices(obj.positions, obj.faces)) == 0
    assert np.isclose(face_areas(obj.positions, obj.faces).sum(),
                      face_areas(scene.objects[res.index].positions, scene.objects[res.index].faces).sum())
    pick = np.linspace(0, 299, 20).astype(int)
    ref = compute_transfer(obj.positions[pick], obj.normals[pick], PrecomputeContext.for_scene(scene, PRT),
                           caster=caster)
    np.testing.assert_allclose(res.transfer.matrix[pick].toarray(), ref.matrix.toarray(), atol=ROW_ATOL)


@pytest.mark.parametrize("cfg, msg", [
    (dict(split="bisect"), "split: "),
    (dict(threshold=0.5, split="edge"), "split edge: needs a vertex budget"),
    (dict(alpha=0.5, split="edge"), "split edge: alpha"),
    (dict(edge_min_angle_deg=30.0, split="edge"), "edge_min_angle_deg: must be a number in"),
    (dict(edge_min_angle_deg=5.0), "edge_min_angle_deg: applies to split edge only"),
    (dict(method="uniform", split="edge", edge_min_angle_deg=45.0), "edge_min_angle_deg: must be a number in"),
    (dict(edge_min_angle_deg=True, split="edge"), "edge_min_angle_deg: must be a number in"),
    (dict(edge_min_angle_deg="10", split="edge"), "edge_min_angle_deg: must be a number in"),
])
def test_edge_split_settings_it_does_not_take(cfg, msg):
    scene = default_scene(grid_vertices=11, width=24, height=24)
    with pytest.raises(InputError, match=msg):
        refine_scene(scene, RefineConfig(vertices=200, base_vertices=7, **cfg), PRT)
