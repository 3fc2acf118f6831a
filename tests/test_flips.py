"""Data-dependent edge flips after edge splits (``RefineConfig(split="edge", flip=True)``,
prt/refine/edgesplit.py's flip_quads / flip_edges / flip_pass): in closed form on small meshes (a square whose
step runs along one diagonal takes that diagonal; non-convex, folded and thin quads never flip), the mesh stays
conforming, oriented and of the same area and vertices, and refine_scene adds no ray for them."""
import numpy as np
import pytest

from prt.config import PRTConfig
from prt.errors import InputError
from prt.geometry.mesh import face_areas, grid_plane
from prt.refine.adaptive import refine_scene
from prt.refine.config import Family, RefineConfig
from prt.refine.edgesplit import EdgeMesh, edge_faces, flip_edges, flip_pass, flip_quads, mesh_edges
from prt.refine.subdivide import edge_face_counts, edge_keys, hanging_vertices, key_ends
from prt.scene.model import default_scene
from prt.transfer.context import scene_caster

#: small cube maps keep the ray casting cheap (6 x 8 x 8 = 384 directions)
PRT = PRTConfig(R=8)

#: the unit square as two triangles, counter-clockwise seen from +z, sharing the diagonal (0, 2)
SQUARE = np.array([[0, 1, 2], [0, 2, 3]])
SQUARE_P = np.array([[0.0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]])


def diff_terms(values):
    """Edge terms ``|v_a - v_b|`` of vertex values ``values (n,)``, as flip_pass takes them."""
    v = np.asarray(values, np.float64)
    return lambda a, b: np.abs(v[a] - v[b])


def signed_normals(p, f):
    return np.cross(p[f[:, 1]] - p[f[:, 0]], p[f[:, 2]] - p[f[:, 0]])


def test_a_square_takes_the_diagonal_along_its_step():
    # a step along the diagonal (1, 3): vertices 1 and 3 agree, 0 and 2 differ; the flip takes (1, 3)
    mesh = EdgeMesh(SQUARE_P, np.tile([0.0, 0, 1], (4, 1)), SQUARE)
    n = flip_pass(mesh, diff_terms([0.0, 1.0, 2.0, 1.0]))
    assert n == 1
    keys, _ = mesh_edges(mesh.faces)
    assert edge_keys(1, 3) in keys and edge_keys(0, 2) not in keys
    assert np.all(signed_normals(SQUARE_P, mesh.faces)[:, 2] > 0)  # orientation kept
    assert flip_pass(mesh, diff_terms([0.0, 1.0, 2.0, 1.0])) == 0  # and it stays: the sum of terms fell


def test_a_step_along_the_present_diagonal_flips_nothing():
    mesh = EdgeMesh(SQUARE_P, np.tile([0.0, 0, 1], (4, 1)), SQUARE)
    assert flip_pass(mesh, diff_terms([1.0, 0.0, 1.0, 2.0])) == 0
    np.testing.assert_array_equal(mesh.faces, SQUARE)


@pytest.mark.parametrize("corner, why", [
    ([-1.0, -0.1, 0.0], "non-convex"),    # vertex 3 swung round past vertex 0: the other diagonal leaves the quad
    ([0.0, 1.0, 0.5], "folded"),          # vertex 3 lifted: the faces' normals are 45 degrees apart
    ([1e-3, 1e-3 + 1e-4, 0.0], "thin"),   # a sliver: the new faces' smallest angle is below the floor
])
def test_quads_that_never_flip(corner, why):
    p = SQUARE_P.copy()
    p[3] = corner
    keys, fe = mesh_edges(SQUARE)
    e, *_ = flip_quads(p, SQUARE, keys, fe, edge_faces(fe, len(keys)))
    assert len(e) == 0, why


def test_flip_quads_and_flip_edges_in_closed_form():
    keys, fe = mesh_edges(SQUARE)
    fof = edge_faces(fe, len(keys))
    e, a, b, c, d = flip_quads(SQUARE_P, SQUARE, keys, fe, fof)
    assert len(e) == 1 and keys[e[0]] == edge_keys(0, 2)
    assert sorted([int(a[0]), int(b[0])]) == [0, 2] and sorted([int(c[0]), int(d[0])]) == [1, 3]
    out = flip_edges(SQUARE, fof, e, a, b, c, d)
    assert sorted(map(sorted, out.tolist())) == [[0, 1, 3], [1, 2, 3]]
    np.testing.assert_array_equal(SQUARE, [[0, 1, 2], [0, 2, 3]])  # the argument is not changed


def test_a_grid_under_a_diagonal_step_keeps_area_orientation_and_conformity():
    p, f = grid_plane(2.0, 9)
    x, z = p[:, 0], p[:, 2]
    values = (x + 0.37 * z > 0.1).astype(float)  # a straight step across the grid, not along its lines
    mesh = EdgeMesh(p, np.tile([0.0, 1, 0], (len(p), 1)), f)
    n = flip_pass(mesh, diff_terms(values))
    assert 0 < n
    assert np.isclose(face_areas(p, mesh.faces).sum(), 4.0)
    s0 = np.sign(signed_normals(p, f)[:, 1])
    assert np.all(np.sign(signed_normals(p, mesh.faces)[:, 1]) == s0[0])
    _, count = edge_face_counts(mesh.faces)
    assert count.max() == 2 and len(hanging_vertices(p, mesh.faces)) == 0
    term = diff_terms(values)

    def total(faces):
        keys, _ = mesh_edges(faces)
        return term(*key_ends(keys)).sum()

    assert total(mesh.faces) < total(f)  # every flip lowers the sum of the edge terms
    again = EdgeMesh(p, mesh.normals, f)
    flip_pass(again, term)
    np.testing.assert_array_equal(again.faces, mesh.faces)  # the same input, the same mesh


def test_refine_scene_flips_without_rays():
    scene = default_scene(grid_vertices=11, width=24, height=24)
    fam = Family(rotations=5, window_deg=30.0)
    base = dict(criterion="family", family=fam, vertices=300, base_vertices=7, split="edge")
    plain = refine_scene(scene, RefineConfig(**base), PRT, caster=scene_caster(scene))
    caster = scene_caster(scene)
    flipped = refine_scene(scene, RefineConfig(flip=True, **base), PRT, caster=caster)
    a, b = plain.scene.objects[plain.index], flipped.scene.objects[flipped.index]
    np.testing.assert_array_equal(a.positions, b.positions)  # the same vertices, the same rows
    np.testing.assert_array_equal(plain.transfer.matrix.toarray(), flipped.transfer.matrix.toarray())
    assert flipped.stats["flips"] > 0 and "flips" not in plain.stats
    assert flipped.stats["rays"] == plain.stats["rays"] and caster.rays_cast == flipped.stats["rays"] + \
        flipped.stats["view_rays"]
    assert not np.array_equal(np.sort(np.sort(a.faces, 1), 0), np.sort(np.sort(b.faces, 1), 0))
    _, count = edge_face_counts(b.faces)
    assert count.max() == 2 and len(hanging_vertices(b.positions, b.faces)) == 0
    assert np.isclose(face_areas(b.positions, b.faces).sum(), face_areas(a.positions, a.faces).sum())


@pytest.mark.parametrize("cfg, msg", [
    (dict(flip=True), "flip: applies to split edge only"),
    (dict(flip="yes", split="edge"), "flip: must be true or false"),
    (dict(flip=True, split="edge", criterion="midpoint"), "flip: not with the midpoint criterion"),
])
def test_flip_settings_it_does_not_take(cfg, msg):
    scene = default_scene(grid_vertices=11, width=24, height=24)
    with pytest.raises(InputError, match=msg):
        refine_scene(scene, RefineConfig(vertices=200, base_vertices=7, **cfg), PRT)


def test_two_flips_of_a_round_never_draw_one_edge_twice():
    """A thin closed sheet (a review's case): the top quad and a bottom quad share their far corners c, d, so both
    would flip to the edge (c, d) in one round; one is kept and the mesh stays a manifold."""
    p = np.array([[0.0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [0.4, 0.6, -0.003]])
    c, q_, d, p_, r = 0, 1, 2, 3, 4
    faces = np.array([[c, q_, p_], [q_, d, p_], [q_, c, r], [d, q_, r], [p_, d, r], [c, p_, r]])
    mesh = EdgeMesh(p, np.tile([0.0, 0, 1], (5, 1)), faces)
    flip_pass(mesh, diff_terms([0.0, 1.0, 0.0, -1.0, -1.0]))
    _, count = edge_face_counts(mesh.faces)
    assert count.max() <= 2
    assert len({tuple(sorted(f)) for f in mesh.faces.tolist()}) == len(mesh.faces)  # no face twice
