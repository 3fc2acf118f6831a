"""The equal-quality search (harness/experiments/search.py) and the budgets it searches
(harness/experiments/budgets.py): issue 12, finding 1 and "any receiver"."""
from __future__ import annotations

from types import SimpleNamespace

import pytest

from harness.experiments import budgets as B
from harness.experiments.judging import MESH_ERROR, VS_MITSUBA
from harness.experiments.search import refine_gap, search_equal_quality, search_run

TARGET = dict(rmse=0.0951, ssim=0.90, flip=0.10, rmse_tol=0.0, ssim_tol=0.0, flip_tol=0.0,
              mesh_rmse=0.07, mesh_ssim=0.99, mesh_flip=0.02)


def _dip(n):
    """A non-monotone curve as the published default/lighting run had against Mitsuba: meshes of
    950-1,450 vertices beat uniform 101 x 101's RMSE, larger ones (up to 10,201) do not."""
    return 0.0905 if 950 <= n <= 1450 else 0.0990


class FakeRun:
    """What search_run reads of a SceneRun: variant() and evaluate() (rows from a chosen curve)."""

    def __init__(self, curve):
        self.curve = curve
        self.calls = []

    def variant(self, method, criterion, n):
        return SimpleNamespace(method=method, criterion=criterion, n=int(n))

    def evaluate(self, v, experiment):
        self.calls.append(v.n)
        return dict(TARGET, rmse=self.curve(v.n), vertices=v.n)


def test_search_finds_the_dip_of_a_non_monotone_curve():
    """The old search evaluated 10,201 first, missed, and gave up (None) on this curve; the ladder sees
    the dip and the bisection between its last miss (653) and first hit (967) closes on 950."""
    ladder = B.budgets_for(_grid(), sweep_sides=[21, 41, 101], base_side=21).search
    run = FakeRun(_dip)
    res = search_run(run, "lighting", target_row=TARGET, judged_by=VS_MITSUBA, ladder=ladder)
    # every ladder budget was judged, in order, before any refinement (no early exit)
    assert run.calls[:len(ladder)] == list(ladder)
    i = ladder.index(967)
    assert ladder[i - 1] == 653 and _dip(653) > TARGET["rmse"] and _dip(967) < TARGET["rmse"]
    # bisection (geometric midpoints) between 653 and 967: 795 877 921 944 miss, 955 hit (5 steps)
    assert run.calls[len(ladder):] == [795, 877, 921, 944, 955]
    assert res.found == 955 and _dip(res.found) < TARGET["rmse"] and res.found - 950 <= refine_gap(944)
    assert [n for n, _ in res.trail] == run.calls and res.trail[-1][1].startswith("hit")


def test_search_answer_is_a_verified_hit_and_none_without_one():
    ladder = (100, 150, 225, 338, 506)
    # hits only at 150 and at 506: the answer is refined between 100 and 150, never 506
    curve = lambda n: 0.09 if n in (150, 506) or 130 <= n <= 150 else 0.2  # noqa: E731
    res = search_equal_quality(lambda n: dict(TARGET, rmse=curve(n)), ladder, target_row=TARGET,
                               judged_by=VS_MITSUBA)
    assert res.found is not None and 130 <= res.found <= 150 and curve(res.found) == 0.09
    # the smallest ladder budget already hits: it is the answer, nothing refined
    res = search_equal_quality(lambda n: dict(TARGET), ladder, target_row=TARGET, judged_by=VS_MITSUBA)
    assert res.found == 100 and len(res.trail) == len(ladder)
    # no hit anywhere: None after the whole ladder
    res = search_equal_quality(lambda n: dict(TARGET, mesh_rmse=0.08), ladder, target_row=TARGET,
                               judged_by=MESH_ERROR)
    assert res.found is None and [n for n, _ in res.trail] == list(ladder)
    with pytest.raises(ValueError):
        search_equal_quality(lambda n: TARGET, (5, 3), target_row=TARGET, judged_by=VS_MITSUBA)


def _grid():
    from prt.scene.model import default_scene

    return default_scene().objects[0]


def test_geometric_ladder_closed_form():
    assert B.geometric_ladder(100, 225, 1.5) == [100, 150, 225]
    assert B.geometric_ladder(100, 100) == [100]
    lad = B.geometric_ladder(441, 10201)
    assert lad[0] == 441 and lad[-1] == 10201
    assert all(b / a <= B.LADDER_RATIO + 1e-3 for a, b in zip(lad, lad[1:]))


def test_budgets_of_a_grid_receiver_are_the_papers():
    b = B.budgets_for(_grid(), sweep_sides=[21, 41, 101], base_side=21)
    assert (b.equal_count, b.high_quality, b.base, b.sweep) == (1681, 10201, 441, (441, 1681, 10201))
    assert b.search[0] == 441 and b.search[-1] == 10201 and 1681 in b.search
    assert list(b.search) == sorted(set(b.search))
    assert all(y / x <= B.LADDER_RATIO + 1e-3 for x, y in zip(b.search, b.search[1:]))
    assert "41 x 41" in b.note


def test_budgets_of_a_mesh_receiver_are_its_midpoint_levels():
    from prt.geometry.shapes import torus_mesh
    from prt.refine.subdivide import midpoint_vertex_counts
    from prt.scene.model import SceneObject

    p, f, n = torus_mesh(0.3, 0.1, 12, 6)
    obj = SceneObject("torus", p, f, n, [0.8, 0.8, 0.8], True)
    b = B.budgets_for(obj, sweep_sides=[21, 41, 101], base_side=21)
    # 72 vertices, 216 edges, 144 faces: level 1 = 72 + 216, level 2 = 288 + (2 * 216 + 3 * 144)
    assert midpoint_vertex_counts(f, 72, 2) == [72, 288, 1152]
    assert (b.base, b.equal_count, b.high_quality, b.sweep) == (72, 288, 1152, (72, 288, 1152))
    assert b.search[0] == 72 and b.search[-1] == 1152 and 288 in b.search
    assert "level 1" in b.note and "level 2" in b.note and "level 0" in b.note
