"""Criteria (Eq. 4 by hand) and refine_scene: budget, threshold, ray counts, transfer reuse, errors."""
import numpy as np
import pytest
import scipy.sparse as sp

from prt.basis.cubemap import texel_directions
from prt.config import PRTConfig
from prt.errors import InputError
from prt.geometry.mesh import grid_plane
from prt.refine import criteria
from prt.refine.adaptive import refine_scene
from prt.refine.config import RefineConfig
from prt.refine.uniform import uniform_object
from prt.scene.model import default_scene
from prt.transfer.context import PrecomputeContext
from prt.transfer.precompute import compute_transfer

#: small cube maps keep the ray casting cheap (6 x 8 x 8 = 384 directions)
PRT = PRTConfig(R=8)
#: eps by hand vs the sparse implementation: float32 matrix entries, float64 sums
EPS_RTOL = 1e-6
#: rows recomputed from scratch vs rows appended pass by pass: identical rays, float32 Haar
ROW_ATOL = 1e-6


def _scene():
    return default_scene(grid_vertices=11, width=24, height=24)


def _T(rows):
    return sp.csr_matrix(np.asarray(rows, np.float32))


def test_paper_eps_by_hand_flat():
    rng = np.random.default_rng(0)
    dense = rng.normal(size=(3, 12)) * (rng.random((3, 12)) < 0.5)
    faces = np.array([[0, 1, 2]])
    normals = np.tile([0.0, 1.0, 0.0], (3, 1))
    d = dense.astype(np.float32).astype(np.float64)
    want = np.linalg.norm(d[0] - d[1]) + np.linalg.norm(d[1] - d[2]) + np.linalg.norm(d[2] - d[0])
    got = criteria.paper(_T(dense), faces, normals, alpha=0.0)
    assert got[0] == pytest.approx(want, rel=EPS_RTOL)
    # a flat triangle has angle 0: alpha changes nothing, even 1e6
    assert criteria.paper(_T(dense), faces, normals, alpha=1e6)[0] == pytest.approx(want, rel=EPS_RTOL)


def test_paper_eps_by_hand_curved_alpha():
    dense = np.array([[1.0, 0.0, 2.0], [0.0, 1.0, 2.0], [1.0, 1.0, 0.0]])
    a, b = np.radians(30.0), np.radians(50.0)
    normals = np.array([[0.0, 1.0, 0.0], [np.sin(a), np.cos(a), 0.0], [0.0, np.cos(b), np.sin(b)]])
    s = normals.sum(0)
    angle = np.arccos(normals[0] @ s / np.linalg.norm(s))
    edges = np.sqrt(2.0) + np.sqrt(1 + 0 + 4) + np.sqrt(0 + 1 + 4)
    faces = np.array([[0, 1, 2]])
    for alpha in (0.0, 2.0, 1e6):
        got = criteria.paper(_T(dense), faces, normals, alpha=alpha)[0]
        assert got == pytest.approx(edges / (1 + alpha * angle), rel=EPS_RTOL)
    with pytest.raises(InputError):
        criteria.paper(_T(dense), faces, normals, alpha=-1.0)


def test_lighting_eps_by_hand():
    dense = np.array([[1.0, 0.0, 2.0], [0.0, 1.0, 2.0], [1.0, 1.0, 0.0]])
    L = np.array([[1.0, 2.0, 3.0], [0.5, 0.5, 0.5], [0.0, 1.0, 0.0]])
    LY = L @ criteria.LUMINANCE
    r = dense @ LY
    want = abs(r[0] - r[1]) + abs(r[1] - r[2]) + abs(r[2] - r[0])
    got = criteria.lighting(_T(dense), np.array([[0, 1, 2]]), np.tile([0.0, 1.0, 0.0], (3, 1)), 0.0, L)[0]
    assert got == pytest.approx(want, rel=EPS_RTOL)
    with pytest.raises(InputError, match="lighting"):
        criteria.lighting(_T(dense), np.array([[0, 1, 2]]), np.zeros((3, 3)), 0.0, None)


def _hemisphere_rays(R):
    return int((texel_directions(R).reshape(-1, 3)[:, 1] > 0).sum())


@pytest.mark.parametrize("criterion", ["paper", "lighting"])
def test_budget_exact_and_only_new_vertices_cast(criterion):
    from prt.transfer.context import scene_caster

    scene = _scene()
    caster = scene_caster(scene)
    res = refine_scene(scene, RefineConfig(criterion=criterion, vertices=400, base_vertices=7), PRT, caster=caster)
    obj = res.scene.objects[res.index]
    assert obj.n_vertices == 400 == res.transfer.n == res.stats["vertices"]
    # each vertex of the (planar, +y) receiver is cast exactly once over its hemisphere: no recast; the
    # screen priority (lighting's default) adds one ray from the camera per face in view and pass, counted apart
    per_vertex = _hemisphere_rays(PRT.R)
    assert res.transfer.rays == 400 * per_vertex == res.stats["rays"]
    assert caster.rays_cast == res.stats["rays"] + res.stats["view_rays"]
    assert (res.stats["view_rays"] > 0) == (criterion == "lighting")
    assert res.stats["passes"] >= 2
    # appended rows equal a from-scratch transfer of the final vertices
    pick = np.linspace(0, 399, 25).astype(int)
    ref = compute_transfer(obj.positions[pick], obj.normals[pick], PrecomputeContext.for_scene(scene, PRT),
                           caster=caster)
    np.testing.assert_allclose(res.transfer.matrix[pick].toarray(), ref.matrix.toarray(), atol=ROW_ATOL)


def test_threshold_stops_and_lower_threshold_more_vertices():
    scene = _scene()
    # thresholds as fractions of the measured base-mesh eps_max (a huge threshold refines nothing)
    base = refine_scene(scene, RefineConfig(threshold=1e30, base_vertices=7), PRT)
    assert base.stats["passes"] == 0 and base.stats["stop"] == "threshold"
    e0 = base.stats["eps_max"]
    runs = [refine_scene(scene, RefineConfig(threshold=f * e0, base_vertices=7, max_passes=30), PRT)
            for f in (0.6, 0.4)]
    for r, f in zip(runs, (0.6, 0.4)):
        assert r.stats["stop"] == "threshold"
        assert r.stats["eps_max"] <= f * e0
    assert runs[1].stats["vertices"] > runs[0].stats["vertices"] > 49


def test_threshold_zero_with_budget_and_budget_below_base():
    scene = _scene()
    r = refine_scene(scene, RefineConfig(threshold=0.0, vertices=300, base_vertices=7), PRT)
    assert r.stats["vertices"] == 300 and r.stats["stop"] == "budget"
    with pytest.raises(InputError, match="base mesh"):
        refine_scene(scene, RefineConfig(vertices=40, base_vertices=7), PRT)
    with pytest.raises(InputError, match="budget"):
        refine_scene(scene, RefineConfig(), PRT)


def test_alpha_on_plane_changes_nothing():
    scene = _scene()
    a = refine_scene(scene, RefineConfig(vertices=200, base_vertices=7, alpha=0.0), PRT)
    b = refine_scene(scene, RefineConfig(vertices=200, base_vertices=7, alpha=1e6), PRT)
    np.testing.assert_array_equal(a.scene.objects[0].faces, b.scene.objects[0].faces)


def test_alpha_on_curved_receiver_refines():
    # the sphere as receiver: with alpha = 1e6 eps is tiny on every curved face, but a budget still fills
    scene = _scene()
    r = refine_scene(scene, RefineConfig(vertices=700, alpha=1e6), PRT, index=1)
    assert r.scene.objects[1].n_vertices == 700 == r.transfer.n
    assert r.stats["eps_max"] < 1e-3


def test_uniform():
    scene = _scene()
    r = refine_scene(scene, RefineConfig(method="uniform", vertices=21 * 21), PRT)
    obj = r.scene.objects[0]
    np.testing.assert_allclose(obj.positions, grid_plane(2.0, 21)[0], atol=1e-15)
    assert r.transfer.n == 441 == r.stats["vertices"]
    with pytest.raises(InputError, match="square"):
        refine_scene(scene, RefineConfig(method="uniform", vertices=440), PRT)
    s = uniform_object(scene.objects[1], 1)
    assert len(s.faces) == 4 * len(scene.objects[1].faces)
    with pytest.raises(InputError, match="midpoint levels"):
        refine_scene(scene, RefineConfig(method="uniform", vertices=1000), PRT, index=1)


#: seconds added to every transfer call in test_stats_split_timing
TRANSFER_DELAY_S = 0.2
#: bookkeeping may grow by this fraction of the added transfer time (timer noise of a busy machine)
BOOKKEEPING_SLACK = 0.5


def test_stats_split_timing(monkeypatch):
    # time spent in the transfer precompute counts as transfer, not as bookkeeping: delay every call of
    # compute_transfer that the refinement makes and the delay shows up in transfer_s only
    import time

    import prt.refine.adaptive as adaptive

    cfg = RefineConfig(vertices=200, base_vertices=7)
    plain = refine_scene(_scene(), cfg, PRT)
    real, calls = adaptive.compute_transfer, []

    def delayed(*args, **kwargs):
        calls.append(len(args[0]))
        time.sleep(TRANSFER_DELAY_S)
        return real(*args, **kwargs)

    monkeypatch.setattr(adaptive, "compute_transfer", delayed)
    r = refine_scene(_scene(), cfg, PRT)
    s, s0 = r.stats, plain.stats
    np.testing.assert_array_equal(r.scene.objects[0].faces, plain.scene.objects[0].faces)
    assert len(calls) == s["passes"] + 1 and sum(calls) == 200  # the base mesh, then each pass's new vertices
    delay = len(calls) * TRANSFER_DELAY_S
    assert s["transfer_s"] >= delay
    assert s["bookkeeping_s"] < s0["bookkeeping_s"] + BOOKKEEPING_SLACK * delay
    assert s["total_s"] == pytest.approx(s["transfer_s"] + s["bookkeeping_s"])
    assert r.transfer.seconds == s["transfer_s"]
    assert s["rays"] > 0 and s["min_angle_deg"] >= np.degrees(np.arctan(1 / 3)) - 1e-9


def test_render_command_refined(tmp_path):
    import subprocess
    import sys
    from pathlib import Path

    repo = Path(__file__).resolve().parents[1]
    out = tmp_path / "r"
    p = subprocess.run([sys.executable, "-m", "harness.cli", "render", "default", "--out", str(out), "--width", "32",
                        "--R", "8", "--method", "adaptive", "--criterion", "lighting", "--vertices", "200",
                        "--base-vertices", "7"], capture_output=True, text=True, cwd=repo, timeout=300)
    assert p.returncode == 0, p.stderr
    for f in ("prt.exr", "prt.png", "mesh.ply", "wireframe.png"):
        assert (out / f).stat().st_size > 0
    assert "200 vertices" in p.stdout and "bookkeeping" in p.stdout
    import trimesh

    m = trimesh.load(out / "mesh.ply", process=False)
    assert len(m.vertices) == 200 and m.visual.vertex_colors.shape == (200, 4)
    bad = subprocess.run([sys.executable, "-m", "harness.cli", "render", "default", "--out", str(tmp_path / "b"),
                          "--method", "uniform", "--vertices", "1000"], capture_output=True, text=True, cwd=repo,
                         timeout=120)
    lines = [ln for ln in bad.stderr.splitlines() if ln.strip() and "vertex/s" not in ln and "it/s" not in ln]
    assert bad.returncode == 2 and "square" in lines[-1] and "Traceback" not in bad.stderr
