"""Scene files: the paper scene equals the built-in one, suite scenes load, every bad input is one
InputError line naming the file and the field (in-process and through the CLI), and a fuzzed parser
never raises anything else."""
from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from prt.errors import InputError
from prt.geometry import meshio, shapes
from prt.scene import assets, build, parse
from prt.scene.assets import list_suite_scenes, scene_assets_missing
from prt.scene.build import load_scene_file, load_scene_text
from prt.scene.model import default_scene
from prt.scene.parse import parse_scene_text, validate_scene_dict
from tests.helpers import ASSETS, REPO

PAPER = REPO / "scenes" / "paper.toml"
PAPER_TEXT = PAPER.read_text()
#: a rotation leaves unit normals unit to within a few float64 ulps
UNIT_TOL = 1e-12
#: scale of the bunny in bunny_rooitou.toml; the scene's comment says "about 0.6 across"
BUNNY_WIDTH_RANGE = (0.5, 0.7)

needs_assets = pytest.mark.skipif(not (ASSETS / "envmaps").is_dir() or not (ASSETS / "meshes").is_dir(),
                                  reason=f"assets not present at {ASSETS}")


# ------------------------------------------------------------------------------------------------
# the shipped scenes


def test_paper_scene_is_the_default_scene_exactly():
    a, b = load_scene_file(PAPER), default_scene()
    assert [o.name for o in a.objects] == [o.name for o in b.objects]
    for x, y in zip(a.objects, b.objects):
        for k in ("positions", "faces", "normals", "albedo"):
            assert getattr(x, k).dtype == getattr(y, k).dtype, (x.name, k)
            assert np.array_equal(getattr(x, k), getattr(y, k)), (x.name, k)
        assert x.refine == y.refine and x.grid == y.grid
    assert a.camera == b.camera
    assert np.array_equal(a.environment.latlong, b.environment.latlong)
    assert a.environment.rotate_y == b.environment.rotate_y
    assert a.environment.name == b.environment.name
    assert a.key() == b.key()
    assert a.extra_environments == []
    assert scene_assets_missing(PAPER) is None


def test_list_suite_scenes_paper_first_and_all_exist():
    paths = list_suite_scenes()
    assert paths[0].name == "paper.toml"
    assert [p.name for p in paths] == list(assets.SUITE)
    for p in paths:
        assert p.is_file(), p
        # every shipped scene is valid as a document, assets or not
        parse.read_scene_spec(p)


#: the suite scene whose refined object is curved (issue 12)
CURVED_RECEIVER_SCENE = "torus_rooitou.toml"


@needs_assets
def test_curved_receiver_scene_is_closed_and_curved():
    """torus_rooitou's receiver is a closed 2-manifold (every edge in exactly two faces, Euler
    characteristic 0 of a torus) whose normals vary, so Eq. 4's alpha term acts on it."""
    from prt.refine.subdivide import edge_face_counts

    s = load_scene_file(REPO / "scenes" / CURVED_RECEIVER_SCENE)
    t = s.objects[s.receiver_index()]
    assert t.name == "torus" and t.n_vertices == 32 * 16
    _, count = edge_face_counts(t.faces)
    assert (count == 2).all()
    assert t.n_vertices - len(count) + len(t.faces) == 0
    # normals spread over the whole sphere of directions: no flat receiver
    assert np.ptp(t.normals, axis=0).min() > 1.9


@needs_assets
@pytest.mark.parametrize("name", [n for n in assets.SUITE if n != "paper.toml"])
def test_suite_scene_loads(name):
    path = REPO / "scenes" / name
    assert scene_assets_missing(path) is None
    s = load_scene_file(path)
    assert s.name == Path(name).stem and s.path == os.fspath(path)
    rec = s.objects[s.receiver_index()]
    if name == CURVED_RECEIVER_SCENE:  # the one curved receiver: a closed torus, the ground not refined
        assert rec.grid is None and rec.refine and sum(o.refine for o in s.objects) == 1
        assert s.objects[0].grid == (2.0, 41) and not s.objects[0].refine
    else:
        assert rec.grid == (2.0, 41)
    assert len(s.extra_environments) == 3
    for env in [s.environment, *s.extra_environments]:
        assert env.latlong.dtype == np.float32 and env.latlong.ndim == 3
    for o in s.objects:
        assert o.positions.dtype == np.float64 and o.faces.dtype == np.int64
        assert np.isfinite(o.positions).all()
        assert np.abs(np.linalg.norm(o.normals, axis=1) - 1).max() < UNIT_TOL
        used = np.zeros(len(o.positions), bool)
        used[o.faces.ravel()] = True
        assert used.all(), f"{o.name}: unreferenced vertices"
        if o.grid is None:  # objects placed on the ground rest on y = 0
            assert o.positions[:, 1].min() == pytest.approx(0.0, abs=1e-12)


@needs_assets
def test_bunny_scene_scale_and_mesh():
    s = load_scene_file(REPO / "scenes" / "bunny_rooitou.toml")
    b = s.objects[1]
    width = float(np.ptp(b.positions[:, 0]))
    assert BUNNY_WIDTH_RANGE[0] < width < BUNNY_WIDTH_RANGE[1]
    # the file has 1,889 vertices, 2 of them unreferenced (SOURCES.md): count them here
    import trimesh

    raw = trimesh.load(ASSETS / "meshes" / "bun_zipper_res3.ply", force="mesh", process=False)
    n_used = len(np.unique(np.asarray(raw.faces)))
    assert len(b.positions) == len(np.unique(np.asarray(raw.vertices)[np.unique(raw.faces)], axis=0)) <= n_used
    assert len(b.faces) <= len(raw.faces)


@needs_assets
def test_spot_is_welded_into_one_connected_mesh():
    import scipy.sparse as sp
    import trimesh

    s = load_scene_file(REPO / "scenes" / "spot_studio.toml")
    spot = s.objects[1]
    raw = trimesh.load(ASSETS / "meshes" / "spot.obj", force="mesh", process=False)
    assert len(raw.vertices) > len(spot.positions) == len(np.unique(raw.vertices, axis=0))
    f = spot.faces
    n = len(spot.positions)
    adj = sp.coo_matrix((np.ones(f.size), (np.repeat(f[:, 0], 3), f.ravel())), shape=(n, n))
    adj = adj + sp.coo_matrix((np.ones(f.size), (f.ravel(), np.repeat(f[:, 1], 3))), shape=(n, n))
    ncomp, _ = sp.csgraph.connected_components(adj, directed=False)
    assert ncomp == 1
    # welded it is closed and consistently wound: each directed edge once, its reverse once
    e = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    fwd = {tuple(x) for x in e.tolist()}
    assert len(fwd) == len(e) and all((b, a) in fwd for a, b in fwd)
    # ... and outward: positive signed volume (divergence theorem)
    p = spot.positions
    assert np.einsum("ij,ij->", p[f[:, 0]], np.cross(p[f[:, 1]], p[f[:, 2]])) > 0


@needs_assets
def test_assets_env_var_overrides_and_missing_assets(tmp_path, monkeypatch):
    path = REPO / "scenes" / "spot_studio.toml"
    monkeypatch.setenv(assets.ASSETS_ENV, os.fspath(tmp_path))
    reason = scene_assets_missing(path)
    assert reason is not None and "\n" not in reason
    assert os.fspath(path) in reason and "environment.file" in reason and assets.ASSETS_ENV in reason
    with pytest.raises(InputError, match=r"spot_studio\.toml: environment\.file: environment file not found"):
        load_scene_file(path)
    # a copy of the assets elsewhere is found through PRT_ASSETS
    (tmp_path / "envmaps").symlink_to(ASSETS / "envmaps")
    assert "object[1].file" in scene_assets_missing(path)
    (tmp_path / "meshes").symlink_to(ASSETS / "meshes")
    assert scene_assets_missing(path) is None


# ------------------------------------------------------------------------------------------------
# procedural shapes and transforms


def test_box_and_torus_are_closed_outward_with_unit_normals():
    for p, f, n in (shapes.box_mesh((1.0, 2.0, 0.5), 3), shapes.torus_mesh(0.3, 0.1, 12, 8)):
        fn = np.cross(p[f[:, 1]] - p[f[:, 0]], p[f[:, 2]] - p[f[:, 0]])
        assert (np.einsum("ij,ij->i", fn, n[f[:, 0]]) > 0).all()
        assert np.abs(np.linalg.norm(n, axis=1) - 1).max() < UNIT_TOL
        # divergence theorem: volume = sum over faces of (p0 . (p1 x p2)) / 6 (closed, outward)
        vol = np.einsum("ij,ij->", p[f[:, 0]], np.cross(p[f[:, 1]], p[f[:, 2]])) / 6
        assert vol > 0
    p, f, _ = shapes.box_mesh((1.0, 2.0, 0.5), 3)
    assert np.einsum("ij,ij->", p[f[:, 0]], np.cross(p[f[:, 1]], p[f[:, 2]])) / 6 == pytest.approx(1.0, rel=1e-12)
    assert np.allclose(p.max(0), [0.5, 1.0, 0.25]) and np.allclose(p.min(0), [-0.5, -1.0, -0.25])


def test_transform_order_place_and_rotation():
    text = PAPER_TEXT.replace('icosphere = { radius = 0.3, subdivisions = 3 }\ntranslate = [0.0, 0.32, 0.0]',
                              'box = { size = [1.0, 0.5, 0.25] }\nscale = 2.0\nrotate_y = 90.0\n'
                              'place = "on_ground"\ntranslate = [1.0, 0.0, -1.0]')
    o = load_scene_text(text, REPO / "scenes", "t.toml").objects[1]
    # scale 2 -> extents (2, 1, 0.5); rotate 90 about +y swaps x and z; on ground, then translate
    assert np.allclose(o.positions.min(0), [1.0 - 0.25, 0.0, -1.0 - 1.0])
    assert np.allclose(o.positions.max(0), [1.0 + 0.25, 1.0, -1.0 + 1.0])
    assert np.abs(np.linalg.norm(o.normals, axis=1) - 1).max() < UNIT_TOL


def test_weld_vertices_merges_duplicates_and_drops_degenerate():
    p = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 0, 0], [5, 5, 5], [0, 0, 1]], float)
    f = np.array([[0, 1, 2], [0, 3, 5], [1, 3, 2]])  # face 2 becomes degenerate after welding 1 == 3
    q, g = meshio.weld_vertices(p, f)
    assert q.tolist() == [[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]]
    assert g.tolist() == [[0, 1, 2], [0, 1, 3]]


def test_shipped_name_and_suite_resolution():
    from harness.cli.scenes import load_scene, resolve_many

    assert load_scene("paper").key() == default_scene().key()
    rows = resolve_many(["suite"])
    assert [Path(p).name for p, _ in rows] == list(assets.SUITE)
    assert rows[0][1] is None
    with pytest.raises(InputError, match="nope_scene: scene file not found"):
        load_scene("nope_scene")


# ------------------------------------------------------------------------------------------------
# bad input: (mutation of paper.toml, substring the one-line message must contain)

SPHERE = "icosphere = { radius = 0.3, subdivisions = 3 }"
SKY = "sky = { sun_elevation = 30.0, sun_azimuth = 60.0 }"


def _sub(old, new, count=1):
    def f(t):
        assert old in t, old
        return t.replace(old, new, count)
    return f


BAD_TEXT = {
    "syntax": (_sub("fov = 45.0", "fov = = 45"), "TOML syntax error: Invalid value (at line "),
    "unknown key": (_sub("fov = 45.0", "fov = 45.0\nfocal = 3"), "camera: unknown key 'focal'"),
    "misspelt section": (_sub("[camera]", "[camra]"), "unknown key 'camra' (did you mean 'camera'?"),
    "missing environment": (_sub("[environment]", "[ignored]"), "unknown key 'ignored'"),
    "no environment": (lambda t: t.split("[environment]")[0] + "[camera]" + t.split("[camera]")[1],
                       "environment: missing required key"),
    "missing grid key": (_sub("grid = { size = 2.0, vertices = 41 }", "grid = { sizes = 2.0 }"),
                         "object[0].grid: unknown key 'sizes' (did you mean 'size'?"),
    "albedo range": (_sub("albedo = [0.6, 0.6, 0.6]", "albedo = [0.6, 2.0, 0.6]"),
                     "object[1].albedo: expected 3 numbers in [0, 1], got [0.6, 2.0, 0.6]"),
    "albedo length": (_sub("albedo = [0.6, 0.6, 0.6]", "albedo = [0.6, 0.6]"), "object[1].albedo: expected 3"),
    "albedo string": (_sub("albedo = [0.6, 0.6, 0.6]", 'albedo = "grey"'), "object[1].albedo: expected 3"),
    "fov 180": (_sub("fov = 45.0", "fov = 180"), "camera.fov: must be less than 180"),
    "fov 0": (_sub("fov = 45.0", "fov = 0"), "camera.fov: must be greater than 0"),
    "fov nan": (_sub("fov = 45.0", "fov = nan"), "camera.fov: expected a finite number, got nan"),
    "fov inf": (_sub("fov = 45.0", "fov = inf"), "camera.fov: expected a finite number"),
    "fov string": (_sub("fov = 45.0", 'fov = "45"'), "camera.fov: expected a number, got '45'"),
    "fov bool": (_sub("fov = 45.0", "fov = true"), "camera.fov: expected a number, got True"),
    "fov date": (_sub("fov = 45.0", "fov = 1979-05-27"), "camera.fov: expected a number"),
    "width 0": (_sub("width = 256", "width = 0"), "camera.width: must be greater than or equal to 1"),
    "width huge": (_sub("width = 256", "width = 100000"), "camera.width: must be less than or equal to 8192"),
    "width float": (_sub("width = 256", "width = 256.5"), "camera.width: expected an integer, got 256.5"),
    "height negative": (_sub("height = 256", "height = -4"), "camera.height: must be greater than or equal to 1"),
    "origin nan": (_sub("origin = [0.0, 2.2, 2.6]", "origin = [0.0, nan, 2.6]"), "camera.origin: expected 3 finite"),
    "origin huge": (_sub("origin = [0.0, 2.2, 2.6]", "origin = [0.0, 1e300, 2.6]"), "camera.origin: expected 3"),
    "camera at target": (_sub("origin = [0.0, 2.2, 2.6]", "origin = [0.0, 0.0, 0.0]"),
                         "camera: origin and target are the same point"),
    "camera up parallel": (_sub("up = [0.0, 1.0, 0.0]", "up = [0.0, 2.2, 2.6]"), "camera: up [0.0, 2.2, 2.6]"),
    "camera not a table": (_sub("[camera]", "camera = 3\n[unused]"), "unknown key 'unused'"),
    "no objects": (lambda t: t.split("[[object]]")[0], "object: no objects: add at least one [[object]]"),
    "object as table": (lambda t: t.split("[[object]]")[0] + '[object]\nname = "x"\n',
                        "object: expected an array of tables: write [[object]] once per entry"),
    "two shapes": (_sub(SPHERE, SPHERE + '\nfile = "m.obj"'),
                   "object[1]: give exactly one shape of grid, file, icosphere, box, torus; got file, icosphere"),
    "no shape": (_sub(SPHERE, ""), "object[1]: give exactly one shape"),
    "grid transform": (_sub("refine = true", "refine = true\nscale = 2.0"), "object[0].scale: a grid is always"),
    "grid 1 vertex": (_sub("vertices = 41", "vertices = 1"), "object[0].grid.vertices: must be greater than"),
    "grid huge": (_sub("vertices = 41", "vertices = 100000"), "object[0].grid.vertices: must be less than"),
    "grid size 0": (_sub("size = 2.0", "size = 0.0"), "object[0].grid.size: must be greater than 0"),
    "icosphere subdivisions": (_sub("subdivisions = 3", "subdivisions = 12"),
                               "object[1].icosphere.subdivisions: must be less than or equal to 7"),
    "icosphere radius nan": (_sub("radius = 0.3", "radius = nan"), "object[1].icosphere.radius: expected a finite"),
    "torus inverted": (_sub(SPHERE, "torus = { major_radius = 0.1, minor_radius = 0.2 }"),
                       "object[1].torus: minor_radius (0.2) must be smaller than major_radius (0.1)"),
    "box zero": (_sub(SPHERE, "box = { size = [1.0, 0.0, 1.0] }"), "object[1].box.size: expected 3 finite numbers > 0"),
    "scale 0": (_sub("translate = [0.0, 0.32, 0.0]", "scale = 0"), "object[1].scale: must be greater than 0"),
    "scale negative": (_sub("translate = [0.0, 0.32, 0.0]", "scale = -1.0"), "object[1].scale: must be greater"),
    "place": (_sub("translate = [0.0, 0.32, 0.0]", 'place = "floor"'),
              "object[1].place: expected 'none', 'on_ground' or 'center', got 'floor'"),
    "refine string": (_sub("refine = true", 'refine = "yes"'), "object[0].refine: expected true or false"),
    "refine criterion": (lambda t, x='\n[refine]\ncriterion = "best"\n': t + x,
                         "refine.criterion: expected 'paper', 'lighting', 'family' or 'midpoint', got 'best'"),
    "refine unknown key": (lambda t, x='\n[refine]\ncriteria = "family"\n': t + x,
                           "refine: unknown key 'criteria' (did you mean 'criterion'?"),
    "family rotations": (lambda t, x='\n[refine]\nfamily = { rotations = 0 }\n': t + x,
                         "refine.family.rotations: must be greater than or equal to 1, got 0"),
    "family window": (lambda t, x='\n[refine]\nfamily = { window_deg = 270.0 }\n': t + x,
                      "refine.family.window_deg: must be less than or equal to 180"),
    "family elevation": (lambda t, x='\n[refine]\nfamily = { sun_elevations_deg = [10.0, 95.0] }\n': t + x,
                         "refine.family.sun_elevations_deg[1]: must be less than or equal to 90"),
    "family weights": (lambda t, x='\n[refine]\nfamily = { weights = "loud" }\n': t + x,
                       "refine.family.weights: expected 'equal' or 'relative', got 'loud'"),
    "family own weight": (lambda t, x='\n[refine]\nfamily = { own_weight = -1.0 }\n': t + x,
                          "refine.family.own_weight: must be greater than or equal to 0"),
    "refine split": (lambda t, x='\n[refine]\nsplit = "bisect"\n': t + x,
                     "refine.split: expected 'red_green' or 'edge', got 'bisect'"),
    "edge angle": (lambda t, x='\n[refine]\nedge_min_angle_deg = 45.0\n': t + x,
                   "refine.edge_min_angle_deg: must be less than 30"),
    "edge floor": (lambda t, x='\n[refine]\nmin_edge = -0.1\n': t + x,
                   "refine.min_edge: must be greater than or equal to 0, got -0.1"),
    "duplicate names": (_sub('name = "sphere"', 'name = "ground"'), "object: names must be unique, 'ground'"),
    "name int": (_sub('name = "paper"', "name = 3"), "name: expected a string, got 3"),
    "weld without file": (_sub("translate = [0.0, 0.32, 0.0]", "weld = false"), "object[1].weld: only applies"),
    "env both": (_sub(SKY, SKY + '\nfile = "x.exr"'), "environment: give exactly one of 'file'"),
    "env neither": (_sub(SKY, ""), "environment: give exactly one of 'file'"),
    "sky elevation": (_sub("sun_elevation = 30.0", "sun_elevation = 91.0"), "environment.sky.sun_elevation: must be"),
    "sky odd width": (_sub("sun_azimuth = 60.0", "sun_azimuth = 60.0, width = 33"),
                      "environment.sky.width: must be even"),
    "sky unknown": (_sub("sun_azimuth = 60.0", "sun_azimuth = 60.0, sun_size = 1"),
                    "environment.sky: unknown key 'sun_size'"),
    "rotate nan": (_sub("rotate_y = 0.0", "rotate_y = nan"), "environment.rotate_y: expected a finite number"),
    "alternates not array": (_sub("rotate_y = 0.0", "rotate_y = 0.0\nalternates = 3"),
                             "environment.alternates: expected an array of tables"),
    "alternate empty": (_sub("rotate_y = 0.0", "rotate_y = 0.0\n[[environment.alternates]]\nrotate_y = 5.0"),
                        "environment.alternates[0]: give exactly one of 'file'"),
    "env file missing": (_sub(SKY, 'file = "nope.exr"'), "environment.file: environment file not found: "),
    "alternate file missing": (_sub("rotate_y = 0.0", 'rotate_y = 0.0\n[[environment.alternates]]\nfile = "n.hdr"'),
                               "environment.alternates[0].file: environment file not found"),
    "env wrong format": (_sub(SKY, 'file = "paper.toml"'), "unsupported environment format '.toml'"),
    "assets unset": (_sub(SKY, 'file = "${ASSETS}/x.exr"'), "environment.file: uses ${ASSETS} but neither"),
    "mesh missing": (_sub(SPHERE, 'file = "nope.obj"'), "object[1].file: mesh file not found: "),
    "mesh format": (_sub(SPHERE, 'file = "paper.toml"'), "object[1].file: unsupported mesh format '.toml'"),
    "mesh is dir": (_sub(SPHERE, 'file = "."'), "object[1].file: mesh file not found"),
    "empty file name": (_sub(SPHERE, 'file = ""'), "object[1].file: empty file name"),
}


@pytest.mark.parametrize("case", sorted(BAD_TEXT))
def test_bad_scene_text_is_one_line_input_error(case):
    mutate, expected = BAD_TEXT[case]
    text = mutate(PAPER_TEXT)
    with pytest.raises(InputError) as ei:
        load_scene_text(text, REPO / "scenes", "scenes/x.toml")
    msg = str(ei.value)
    assert "\n" not in msg
    assert msg.startswith("scenes/x.toml: "), msg
    assert expected in msg, msg


MESH_FILES = {  # name: (bytes, substring of the message)
    "garbage.ply": (bytes(range(256)) * 8, "cannot read mesh"),
    "garbage.obj": (bytes(range(256)) * 8, "is not a text OBJ file"),
    "latin1.obj": ("v 0 0 0 # caf\xe9\n".encode("latin-1"), "is not UTF-8 text"),
    "empty.obj": (b"", "has no triangle faces"),
    "lines.obj": (b"v 0 0 0\nv 1 0 0\nv 0 1 0\nl 1 2\n", "has no triangle faces"),
    "points.ply": (b"ply\nformat ascii 1.0\nelement vertex 2\nproperty float x\nproperty float y\nproperty float z\n"
                   b"end_header\n0 0 0\n1 0 0\n", "has no triangle faces"),
    "nan.obj": (b"v 0 0 nan\nv 1 0 0\nv 0 1 0\nf 1 2 3\n", "vertex positions contain NaN or Inf"),
    "badindex.obj": (b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 9\n", "object[1].file"),
    "degenerate.obj": (b"v 0 0 0\nv 1 0 0\nf 1 1 2\nf 2 2 1\n", "has only degenerate faces"),
    "truncated.ply": (b"ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\n"
                      b"property float z\nelement face 1\nproperty list uchar int vertex_index\nend_header\n0 0 0\n",
                      "object[1].file"),
}


@pytest.mark.parametrize("name", sorted(MESH_FILES))
def test_bad_mesh_file(tmp_path, name):
    data, expected = MESH_FILES[name]
    (tmp_path / name).write_bytes(data)
    scene = tmp_path / "s.toml"
    scene.write_text(PAPER_TEXT.replace(SPHERE, f'file = "{name}"'))
    with pytest.raises(InputError) as ei:
        load_scene_file(scene)
    msg = str(ei.value)
    assert "\n" not in msg and msg.startswith(f"{scene}: object[1].file: "), msg
    assert expected in msg, msg


def test_quad_mesh_is_triangulated(tmp_path):
    (tmp_path / "quad.obj").write_bytes(b"v 0 0 0\nv 1 0 0\nv 1 0 1\nv 0 0 1\nf 1 2 3 4\n")
    scene = tmp_path / "s.toml"
    scene.write_text(PAPER_TEXT.replace(SPHERE, 'file = "quad.obj"'))
    o = load_scene_file(scene).objects[1]
    assert o.faces.shape == (2, 3) and len(o.positions) == 4


@pytest.mark.parametrize("kind", ["corrupt.exr", "corrupt.hdr", "nan.exr", "negative.exr"])
def test_bad_environment_file(tmp_path, kind):
    from prt.lighting.envmap import write_exr

    p = tmp_path / kind
    if kind.startswith("corrupt"):
        p.write_bytes(b"\x76\x2f\x31\x01" + bytes(500) if kind.endswith("exr") else b"#?RADIANCE\ngarbage")
    else:
        img = np.ones((8, 16, 3), np.float32)
        img[3, 4, 1] = np.nan if kind.startswith("nan") else -1.0
        write_exr(p, img)
    scene = tmp_path / "s.toml"
    scene.write_text(PAPER_TEXT.replace(SKY, f'file = "{kind}"'))
    with pytest.raises(InputError) as ei:
        load_scene_file(scene)
    msg = str(ei.value)
    assert "\n" not in msg and msg.startswith(f"{scene}: environment.file: {p}: "), msg


def test_bad_scene_file_itself(tmp_path):
    for name, data, expected in [("latin.toml", b"name = 'caf\xe9'\n", "not UTF-8 text"),
                                 ("binary.toml", bytes(range(256)), "not UTF-8 text")]:
        (tmp_path / name).write_bytes(data)
        with pytest.raises(InputError, match=expected):
            load_scene_file(tmp_path / name)
    with pytest.raises(InputError, match="scene file not found"):
        load_scene_file(tmp_path / "absent.toml")
    with pytest.raises(InputError, match="is a directory"):
        load_scene_file(tmp_path)
    with pytest.raises(InputError, match="scene file not found"):
        scene_assets_missing(tmp_path / "absent.toml")


# ------------------------------------------------------------------------------------------------
# through the command line: exit 2, one line on stderr, no traceback, no output directory

CLI_CASES = ["syntax", "albedo range", "width 0", "mesh missing", "unknown key", "no objects"]


def _run_cli(args, cwd):
    env = {**os.environ, "PYTHONPATH": os.fspath(REPO)}
    return subprocess.run([sys.executable, "-m", "harness.cli", *args], cwd=cwd, env=env,
                          capture_output=True, text=True, timeout=120)


def test_cli_bad_scenes_exit_2_one_line(tmp_path):
    # one subprocess for the import-time path (python -m harness.cli) ...
    bad = tmp_path / "bad.toml"
    bad.write_text(BAD_TEXT["albedo range"][0](PAPER_TEXT))
    out = tmp_path / "out"
    r = _run_cli(["render", os.fspath(bad), "--out", os.fspath(out)], tmp_path)
    assert r.returncode == 2, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in r.stderr, r.stderr
    assert f"{bad}: object[1].albedo: expected 3 numbers in [0, 1]" in lines[0]
    assert not out.exists()


@pytest.mark.parametrize("case", CLI_CASES)
def test_cli_main_bad_scene(tmp_path, capsys, case):
    # ... and the same main() in-process for the rest of the table (a subprocess each costs ~2 s)
    from harness.cli import main

    bad = tmp_path / "bad.toml"
    bad.write_text(BAD_TEXT[case][0](PAPER_TEXT))
    out = tmp_path / "out"
    assert main(["render", os.fspath(bad), "--out", os.fspath(out)]) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and BAD_TEXT[case][1] in err, err
    assert not out.exists()


@needs_assets
def test_cli_scene_with_missing_assets(tmp_path, capsys, monkeypatch):
    from harness.cli import main

    monkeypatch.setenv(assets.ASSETS_ENV, os.fspath(tmp_path / "nowhere"))
    out = tmp_path / "out"
    assert main(["render", os.fspath(REPO / "scenes" / "bunny_rooitou.toml"), "--out", os.fspath(out)]) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and "environment file not found" in err and "PRT_ASSETS" in err
    assert not out.exists()


# ------------------------------------------------------------------------------------------------
# fuzzing: nothing but InputError or success


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        return "nan" if math.isnan(v) else ("inf" if v == math.inf else "-inf" if v == -math.inf else repr(v))
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{json.dumps(k)} = {_toml_value(x)}" for k, x in v.items()) + "}"
    raise TypeError(v)


def to_toml(doc: dict) -> str:
    """A TOML document with every value written inline (arrays of inline tables for [[object]])."""
    return "\n".join(f"{json.dumps(k)} = {_toml_value(v)}" for k, v in doc.items()) + "\n"


KEYS = sorted(parse._field_names()) + ["x", "colour"]
scalars = st.one_of(st.booleans(), st.integers(-10, 10), st.integers(-2**63, 2**63 - 1),
                    st.floats(allow_nan=True, allow_infinity=True), st.sampled_from([0.0, 0.5, 1.0, 2.0, 41, 3]),
                    st.text(max_size=8), st.sampled_from(["on_ground", "${ASSETS}/x.exr", "m.obj", "", "."]))
values = st.recursive(scalars, lambda c: st.one_of(st.lists(c, max_size=4),
                                                    st.dictionaries(st.sampled_from(KEYS), c, max_size=4)),
                      max_leaves=12)
documents = st.dictionaries(st.sampled_from(KEYS), values, max_size=6)

#: examples per fuzz test: enough to cover every key and type, small enough for a ~10 s test file
FUZZ_EXAMPLES = 150


def _cheap(spec) -> bool:
    """Whether building a validated scene is quick (no million-vertex grid, no 8k sky)."""
    envs = [spec.environment, *spec.environment.alternates]
    if any(e.sky is not None and (e.sky.width > 1024 or e.sky.supersample > 16) for e in envs):
        return False
    for o in spec.object:
        if (o.grid and o.grid.vertices > 101) or (o.icosphere and o.icosphere.subdivisions > 4) \
                or (o.box and o.box.segments > 32) or (o.torus and o.torus.major_sections * o.torus.minor_sections > 1e4):
            return False
    return True


@settings(max_examples=FUZZ_EXAMPLES, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(documents)
def test_fuzz_random_documents(doc):
    try:
        spec = parse_scene_text(to_toml(doc), "f.toml")
    except InputError as exc:
        assert "\n" not in str(exc) and str(exc).startswith("f.toml: ")
        return
    assert spec.object  # a document that validates has objects and an environment


@settings(max_examples=FUZZ_EXAMPLES, deadline=None)
@given(st.text(max_size=200))
def test_fuzz_random_text(text):
    try:
        parse_scene_text(text, "f.toml")
    except InputError as exc:
        assert "\n" not in str(exc)


PAPER_DOC = __import__("tomllib").loads(PAPER_TEXT)


def _paths(d, prefix=()):
    if isinstance(d, dict):
        for k, v in d.items():
            yield prefix + (k,)
            yield from _paths(v, prefix + (k,))
    elif isinstance(d, list):
        for i, v in enumerate(d):
            yield prefix + (i,)
            yield from _paths(v, prefix + (i,))


PAPER_PATHS = list(_paths(PAPER_DOC))
#: values of the right kind for most keys, so that many mutated scenes validate and get built
plausible = st.one_of(st.floats(-5, 5), st.integers(0, 64), st.lists(st.floats(0, 1), min_size=3, max_size=3),
                      st.lists(st.floats(-3, 3), min_size=3, max_size=3), st.booleans())


@settings(max_examples=FUZZ_EXAMPLES, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(st.tuples(st.sampled_from(PAPER_PATHS), st.one_of(values, plausible, st.just("__delete__"))),
                min_size=1, max_size=3))
def test_fuzz_mutated_paper_scene(edits):
    doc = json.loads(json.dumps(PAPER_DOC))
    for path, value in edits:
        node = doc
        try:
            for k in path[:-1]:
                node = node[k]
            if value == "__delete__":
                del node[path[-1]]
            else:
                node[path[-1]] = value
        except (KeyError, IndexError, TypeError):
            continue
    try:
        spec = validate_scene_dict(doc, "f.toml")
        if _cheap(spec):
            build.build_scene(spec, REPO / "scenes", "f.toml")
    except InputError as exc:
        assert "\n" not in str(exc) and str(exc).startswith("f.toml: ")


def test_refine_table_and_several_refined_objects(tmp_path):
    from prt.refine.config import Family, RefineConfig

    text = PAPER_TEXT.replace("translate = [0.0, 0.32, 0.0]", "translate = [0.0, 0.32, 0.0]\nrefine = true")
    text += '\n[refine]\ncriterion = "family"\nfamily = { rotations = 7, sun_elevations_deg = [20.0, 40.0] }\n'
    s = load_scene_text(text, where="two.toml")
    assert s.refined_indices() == [0, 1] and s.receiver_index() == 0
    rc = RefineConfig.for_scene(s)
    assert rc.criterion == "family" and rc.priority == "auto"
    assert rc.family == Family(rotations=7, window_deg=45.0, sun_elevations_deg=(20.0, 40.0))
    assert len(rc.family.members(s.environment)) == 15  # 7 x 2 elevations and the environment itself
    assert RefineConfig.for_scene(default_scene()) == RefineConfig()
    own = load_scene_text(PAPER_TEXT + "\n[refine]\nfamily = { own_weight = 0.0 }\n", where="o.toml")
    assert RefineConfig.for_scene(own).family == Family(own_weight=0.0)
    floor = load_scene_text(PAPER_TEXT + "\n[refine]\nsplit = \"edge\"\nmin_edge = 0.02\n", where="f.toml")
    assert RefineConfig.for_scene(floor).min_edge == 0.02
    # a map's sun cannot be moved: said at load time, naming the field
    bunny = (REPO / "scenes" / "bunny_rooitou.toml").read_text() + "\n[refine]\nfamily = { sun_elevations_deg = [20.0] }\n"
    with pytest.raises(InputError, match="refine.family.sun_elevations_deg: the environment is a map"):
        load_scene_text(bunny, base_dir=REPO / "scenes", where="b.toml")
