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


@pytest.mark.parametrize("storage", ["float16", "float32"])
@pytest.mark.parametrize("K", [1, 5])
def test_refined_rows_relight_lazily_with_the_eager_bits(storage, K):
    """The refinement's rows relight only when read (:meth:`_RefinedRows.radiance`), in pieces, some given
    with their radiance: the result has the bits of one ``relit`` of all the rows."""
    from prt.refine.adaptive import _RefinedRows
    from prt.transfer.compact import CompactRows
    from prt.transfer.matrix import Transfer

    rng = np.random.default_rng(4)
    R, M = 4, 96
    parts = [sp.csr_matrix((rng.normal(size=(n, M)) * (rng.random((n, M)) < 0.4)).astype(np.float32))
             for n in (7, 5, 9, 4)]
    as_stored = (lambda m: CompactRows.from_csr(m)) if storage == "float16" else (lambda m: m)
    T = [Transfer(as_stored(m), R, 0.0, 0, 0.0) for m in parts]
    L = rng.normal(size=(M, K)) if K > 1 else rng.normal(size=M)
    rows = _RefinedRows(T[0], "family" if K > 1 else "lighting", L, rows_hint=None)
    rows.store.append(T[1].stored)
    rows.appended(T[1])  # relit when read
    rows.store.append(T[2].stored)
    rows.appended(T[2], rad=criteria.relit(T[2].stored, L))  # known (the midpoint probes')
    first = rows.radiance().copy()
    rows.store.append(T[3].stored)
    rows.appended(T[3])
    got = rows.radiance()
    want = criteria.relit(rows.store.view(), L)
    np.testing.assert_array_equal(got, want)
    np.testing.assert_array_equal(got[:len(first)], first)
    assert len(got) == sum(m.shape[0] for m in parts)
    with pytest.raises(ValueError, match="radiance rows"):
        rows.appended(T[3], rad=np.zeros((2,) + np.shape(got)[1:]))


@pytest.mark.parametrize("storage", ["float16", "float32"])
def test_budget_stop_reports_the_final_mesh_eps_and_ranks_no_final_face(monkeypatch, storage):
    """After a budget stop the final mesh's eps (eps_max) are evaluated outside the clock: they equal Eq. 4 on
    the final mesh with a fresh edge cache, and the screen priority ranked the faces of each pass only (one
    camera pass per refinement pass, none for the final mesh). In either stored format (float32 rows reach
    the family's product as a CSR view of the growing store)."""
    from prt.refine.adaptive import EdgeTermCache, family_lightings, mesh_eps
    from prt.refine.config import Family

    scene = _scene()
    calls = []
    real = criteria.hide_from_camera  # the camera rays of each face-density pass (numba kernel or numpy)
    monkeypatch.setattr(criteria, "hide_from_camera", lambda *a, **k: calls.append(1) or real(*a, **k))
    cfg = RefineConfig(criterion="family", vertices=300, base_vertices=7,
                       family=Family(rotations=3, window_deg=30.0, weights="equal", own_weight=0.0))  # as given
    prt_cfg = PRTConfig(R=PRT.R, storage=storage)
    res = refine_scene(scene, cfg, prt_cfg)
    assert res.stats["stop"] == "budget" and len(calls) == res.stats["passes"] >= 2
    obj = res.scene.objects[res.index]
    L = criteria.family_lighting(family_lightings(scene, cfg, PrecomputeContext.for_scene(scene, prt_cfg)))
    rad = criteria.relit(res.transfer, L)
    eps, _, _ = mesh_eps(obj.faces, obj.normals, cfg.alpha, EdgeTermCache(),
                         lambda a, b: criteria.family_edge_terms(None, a, b, radiance=rad))
    assert res.stats["eps_max"] == float(eps.max()) > 0


@pytest.mark.parametrize("criterion,budget", [("paper", 300), ("lighting", 437), ("midpoint", 300)])
def test_a_budgets_last_sliver_is_filled_in_the_pass_before_it(monkeypatch, criterion, budget):
    """Where a pass leaves at most ``TAIL_FILL`` of the budget, it splits that many single edges of its own view
    too: the sliver pass the refinement would otherwise end with (these budgets end in one of 2, 1 and 3
    vertices on this scene without the fill) is folded into the pass before it, the budget is still met
    exactly, the mesh has no hanging vertex and its rows are its vertices' (midpoint: the probes of the filled
    edges, taken in id order)."""
    from prt.refine import adaptive
    from prt.refine.config import Family
    from prt.refine.subdivide import hanging_vertices
    from prt.transfer.context import scene_caster

    tail = adaptive.TAIL_FILL * budget  # vertices: the largest remainder a pass fills
    family = Family(rotations=3, window_deg=30.0)  # midpoint's lighting family (the others ignore it)
    cfg = RefineConfig(criterion=criterion, vertices=budget, base_vertices=7, family=family)
    scene = _scene()
    filled = refine_scene(scene, cfg, PRT)
    monkeypatch.setattr(adaptive, "TAIL_FILL", 0.0)
    without = refine_scene(scene, cfg, PRT).stats
    w, o = filled.stats["added_per_pass"], without["added_per_pass"]
    assert 0 < o[-1] <= tail  # the premise: without the fill, the last pass is a sliver
    assert w == o[:-2] + [o[-2] + o[-1]]
    assert filled.stats["vertices"] == without["vertices"] == budget
    left = budget - 49 - np.cumsum(w)[:-1]  # the remainder after every pass but the last
    assert np.all(left > tail)
    obj = filled.scene.objects[filled.index]
    assert len(hanging_vertices(obj.positions, obj.faces)) == 0
    fresh = compute_transfer(obj.positions, obj.normals, PrecomputeContext.for_scene(scene, PRT),
                             caster=scene_caster(scene))
    np.testing.assert_allclose(filled.transfer.matrix.toarray(), fresh.matrix.toarray(), atol=ROW_ATOL)
