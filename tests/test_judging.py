"""The rules of claims.csv (harness/experiments/judging.py, claims.py): equal quality on every measure,
PRT's floor, the reference's convergence, the ratio claims' two columns (issue 12, findings 1-3)."""
from __future__ import annotations

import math
from types import SimpleNamespace

import pytest

from harness.experiments import claims as C
from harness.experiments import judging as J


def _row(**kw):
    base = dict(rmse=0.1, ssim=0.9, flip=0.1, rmse_tol=0.0, ssim_tol=0.0, flip_tol=0.0,
                mesh_rmse=0.05, mesh_ssim=0.99, mesh_flip=0.02, receiver_rmse=0.1, floor_rmse=0.09,
                reference_noise=0.005, reference_converged="yes", near_rmse=0.1, far_rmse=0.1,
                near_floor_rmse=0.09, far_floor_rmse=0.09, near_rmse_tol=0.0, far_rmse_tol=0.0,
                near_mesh_rmse=0.05, far_mesh_rmse=0.05)
    base.update(kw)
    return base


def test_equal_quality_needs_every_measure_the_issues_example():
    """default/paper at 2,847 vertices was "equal" on RMSE alone with SSIM 0.9345 vs 0.9435 (and mesh RMSE
    0.114 vs 0.061): by every measure it is not."""
    u = _row(rmse=0.0951, ssim=0.9435, flip=0.1, rmse_tol=1e-3, ssim_tol=1e-3, flip_tol=1e-3, mesh_rmse=0.061)
    a = _row(rmse=0.0949, ssim=0.9345, flip=0.1, mesh_rmse=0.114)
    assert J.equal_quality(a, u, judged_by=J.VS_MITSUBA) == (False, "ssim")
    assert J.equal_quality(a, u, judged_by=J.MESH_ERROR) == (False, "mesh_rmse")


def test_equal_quality_tolerance_and_deciding_measure():
    u = _row(rmse=0.1, ssim=0.9, flip=0.1, rmse_tol=0.002, ssim_tol=0.001, flip_tol=0.0)
    # worse on RMSE by less than its tolerance, better on FLIP: equal; RMSE is closest to failing
    # (margins: RMSE 0.005, SSIM 0.01 (its tolerance over 1 - SSIM), FLIP 0.1)
    a = _row(rmse=0.1015, ssim=0.9, flip=0.09)
    ok, by = J.equal_quality(a, u, judged_by=J.VS_MITSUBA)
    assert ok and by == "rmse"
    assert J.margins(a, u, judged_by=J.VS_MITSUBA)["rmse"] == pytest.approx((0.1 + 0.002 - 0.1015) / 0.1)
    # beyond it: not equal
    assert J.equal_quality(_row(rmse=0.1021, ssim=0.9, flip=0.1), u, judged_by=J.VS_MITSUBA) == (False, "rmse")
    # FLIP worse by 1 %, no tolerance: FLIP decides
    assert J.equal_quality(_row(rmse=0.09, ssim=0.95, flip=0.101), u, judged_by=J.VS_MITSUBA) == (False, "flip")
    # mesh error has no tolerance: equal is equal, a hair above is not
    m = _row(mesh_rmse=0.05, mesh_ssim=0.99, mesh_flip=0.02)
    assert J.equal_quality(m, _row(), judged_by=J.MESH_ERROR)[0]
    assert J.equal_quality(_row(mesh_rmse=0.0500001), _row(), judged_by=J.MESH_ERROR) == (False, "mesh_rmse")
    # a measure absent from a row (no flip-evaluator) is left out, not failed
    assert J.equal_quality(_row(flip=None), _row(flip=None), judged_by=J.VS_MITSUBA)[0]


def test_better_quality_is_strict_on_rmse():
    u = _row(rmse=0.1, rmse_tol=0.001)
    assert J.better_quality(_row(rmse=0.1), u, judged_by=J.VS_MITSUBA) == (False, "rmse")
    assert J.better_quality(_row(rmse=0.0995), u, judged_by=J.VS_MITSUBA) == (False, "rmse")  # within noise
    assert J.better_quality(_row(rmse=0.098), u, judged_by=J.VS_MITSUBA)[0]
    assert J.better_quality(_row(rmse=0.05, ssim=0.89), u, judged_by=J.VS_MITSUBA) == (False, "ssim")
    assert J.better_quality(_row(near_mesh_rmse=0.04), _row(), judged_by=J.MESH_ERROR, region="near") == \
        (True, "near_mesh_rmse")


def test_noise_tolerance_formula():
    assert J.noise_tolerance(0.10, 0.11) == pytest.approx(J.NOISE_TOLERANCE_SIGMAS * 0.01 / math.sqrt(2))
    assert J.noise_tolerance(0.11, 0.10) == J.noise_tolerance(0.10, 0.11)
    assert math.isnan(J.noise_tolerance(None, 0.1)) and math.isnan(J.noise_tolerance(float("nan"), 0.1))


def test_at_floor_rule():
    # both within one noise RMS of the floor: at floor; one outside: not
    assert J.at_floor(0.095, 0.0905, floor=0.09, noise=0.006)
    assert not J.at_floor(0.097, 0.0905, floor=0.09, noise=0.006)
    assert J.at_floor(0.084, 0.09, floor=0.09, noise=0.006)  # below the floor counts as distance too
    assert not J.at_floor(0.095, 0.09, floor=float("nan"), noise=0.006)
    r = _row(receiver_rmse=0.095, floor_rmse=0.09, reference_noise=0.006)
    assert J.rows_at_floor(r, _row(receiver_rmse=0.0905, floor_rmse=0.09, reference_noise=0.006))
    assert not J.rows_at_floor(r, _row(receiver_rmse=0.1, floor_rmse=0.09, reference_noise=0.006))


def test_ratio_verdicts_two_columns():
    p = C.PAPER_VERTEX_RATIO
    assert C.ratio_verdicts(p, p) == (True, True)
    assert C.ratio_verdicts(0.159, p) == (True, True) and C.ratio_verdicts(0.157, p) == (True, False)
    assert C.ratio_verdicts(0.263, p) == (False, True) and C.ratio_verdicts(0.265, p) == (False, False)
    # issue 12: 5.6 % of the data was read as "about 60 % less": at least as good, not a match
    assert C.ratio_verdicts(0.056, C.PAPER_DATA_RATIO) == (True, False)


def _fake_run(fig2_rows, converged="yes"):
    rows = [dict(r, experiment="fig2", reference_converged=converged) for r in fig2_rows]
    return SimpleNamespace(scene=SimpleNamespace(name="s"), rows=rows,
                           budgets=SimpleNamespace(equal_count_label="41 x 41"))


def test_claims_rows_four_valued_and_per_region():
    u = _row(method="uniform", criterion="-", vertices=1681, rmse=0.12, receiver_rmse=0.12, mesh_rmse=0.1,
             near_rmse=0.13, far_rmse=0.11, near_mesh_rmse=0.14, far_mesh_rmse=0.09, mesh_ssim=0.98, mesh_flip=0.05)
    # adaptive at the floor vs Mitsuba (both within noise of it), clearly better by mesh error near the object
    a = _row(method="adaptive", criterion="lighting", vertices=1681, rmse=0.118, receiver_rmse=0.118,
             mesh_rmse=0.05, near_rmse=0.125, far_rmse=0.112, near_mesh_rmse=0.03, far_mesh_rmse=0.095,
             mesh_ssim=0.99, mesh_flip=0.03)
    for r in (u, a):
        r.update(floor_rmse=0.116, near_floor_rmse=0.12, far_floor_rmse=0.11, reference_noise=0.01)
    out = C.claims(_fake_run([u, a]))
    assert all(list(c) == C.CLAIM_COLUMNS for c in out) and len(out) == 6
    got = {(c["judged_by"], c["region"]): (c["holds"], c["decided_by"]) for c in out}
    assert got[(J.VS_MITSUBA, "whole")] == ("at floor", "floor")
    assert got[(J.MESH_ERROR, "whole")] == ("yes", "mesh_flip")  # margins: rmse 0.5, ssim 0.5, flip 0.4
    assert got[(J.MESH_ERROR, "near")] == ("yes", "near_mesh_rmse")
    assert got[(J.MESH_ERROR, "far")] == ("no", "far_mesh_rmse")
    out = C.claims(_fake_run([u, a], converged="no"))
    assert {c["holds"] for c in out if c["judged_by"] == J.VS_MITSUBA} == {"reference not converged"}
    assert {c["holds"] for c in out} <= set(C.HOLDS)


def test_one_alpha_default():
    """issue 12: reproduce-paper's --alpha defaulted to 1 and render's to 0: one default, prt's."""
    from harness.experiments.config import ReproduceConfig
    from prt.refine.config import RefineConfig

    assert ReproduceConfig().alpha == RefineConfig().alpha == 0.0
