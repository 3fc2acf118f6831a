"""How two meshes' measurements are compared: the rules every verdict of claims.csv uses.

Two ways of judging (``judged_by``):

* ``"vs Mitsuba"`` (:data:`VS_MITSUBA`): RMSE, SSIM and FLIP of the PRT image against the Mitsuba
  reference (metrics.csv ``rmse``, ``ssim``, ``flip``; a region's RMSE ``near_rmse`` / ``far_rmse``).
  The reference is noisy, so each measure comes with a tolerance measured in the same run
  (:func:`noise_tolerance`, metrics.csv ``rmse_tol``, ``ssim_tol``, ``flip_tol``, ``near_rmse_tol``,
  ``far_rmse_tol``), and two meshes that both sit at PRT's own floor cannot be told apart
  (:func:`at_floor`).
* ``"mesh error"`` (:data:`MESH_ERROR`): the mesh image against per-pixel PRT on the receiver's pixels
  (``mesh_rmse``, ``mesh_ssim``, ``mesh_flip``; ``near_mesh_rmse`` / ``far_mesh_rmse``). Both images are
  PRT's, noise-free: tolerance 0.

Every measure is turned into an error that is lower-is-better (SSIM into ``1 - SSIM``); a comparison's
*margin* on a measure is ``(error_ref + tolerance - error_test) / error_ref``, the test's headroom as a
fraction of the reference row's error. The measure with the smallest margin decides (``decided_by``):
the one that fails by most, or, when all pass, the one closest to failing.
"""
from __future__ import annotations

import math

import numpy as np

VS_MITSUBA = "vs Mitsuba"
MESH_ERROR = "mesh error"
JUDGED_BY = (VS_MITSUBA, MESH_ERROR)

#: the measures of each way of judging, per region: (column, its tolerance column or None)
MEASURES = {
    (VS_MITSUBA, "whole"): (("rmse", "rmse_tol"), ("ssim", "ssim_tol"), ("flip", "flip_tol")),
    (VS_MITSUBA, "near"): (("near_rmse", "near_rmse_tol"),),
    (VS_MITSUBA, "far"): (("far_rmse", "far_rmse_tol"),),
    (MESH_ERROR, "whole"): (("mesh_rmse", None), ("mesh_ssim", None), ("mesh_flip", None)),
    (MESH_ERROR, "near"): (("near_mesh_rmse", None),),
    (MESH_ERROR, "far"): (("far_mesh_rmse", None),),
}

#: measures where higher is better (judged as the error ``1 - value``)
HIGHER_IS_BETTER = frozenset({"ssim", "mesh_ssim"})

#: Tolerance of a measure against a noisy reference, in units of that measure's spread from the
#: reference's noise: two standard deviations. The spread is estimated from one pair of independent
#: references (:func:`noise_tolerance`), so one sample; the factor 2 keeps a pair that happened to
#: agree closely from making "not worse" stricter than the noise can resolve.
NOISE_TOLERANCE_SIGMAS = 2.0

#: Two meshes are "at PRT's floor" when each one's RMSE against Mitsuba (receiver pixels) lies within
#: this many reference-noise RMS (absolute: ``rel_noise x`` the reference's masked mean) of the floor,
#: per-pixel PRT's RMSE against Mitsuba on the same pixels: a mesh cannot beat the floor by more than the
#: noise lets one see, so within one noise RMS of it two meshes cannot be ranked against this reference.
AT_FLOOR_NOISE_MULTIPLE = 1.0

TINY = 1e-12


def noise_tolerance(measure_a, measure_b) -> float:
    """Tolerance of one measure from the reference's measured noise.

    ``measure_a``: the measure of an image against the reference; ``measure_b``: the same measure of the
    same image against an independent render of the reference (another seed, same spp: the render the
    reference's noise is measured from). Their difference is the difference of two independent draws,
    whose spread is sqrt(2) x one reference's; so one reference moves the measure by about
    ``|a - b| / sqrt(2)``, and the tolerance is :data:`NOISE_TOLERANCE_SIGMAS` times that.
    None or NaN in, NaN out (the tolerance is unknown)."""
    if measure_a is None or measure_b is None:
        return float("nan")
    a, b = float(measure_a), float(measure_b)
    if not (math.isfinite(a) and math.isfinite(b)):
        return float("nan")
    return NOISE_TOLERANCE_SIGMAS * abs(a - b) / math.sqrt(2.0)


def _num(row, key):
    v = row.get(key) if hasattr(row, "get") else None
    if v is None or v == "":
        return None
    v = float(v)
    return v if math.isfinite(v) else None


def margins(test_row, ref_row, *, judged_by, region="whole", strict=()) -> dict:
    """``{measure: margin}`` of ``test_row`` against ``ref_row`` (metrics.csv rows, dicts) on the measures
    of ``(judged_by, region)`` (:data:`MEASURES`) that both rows have (FLIP is absent without
    flip-evaluator); the margin is ``(err_ref + tol - err_test) / err_ref`` (see the module), with the
    tolerance taken from ``ref_row``'s tolerance column (0 for mesh error, NaN treated as 0). For the
    measures in ``strict`` the tolerance is subtracted instead: the test must be better by more than it."""
    out = {}
    for m, tcol in MEASURES[(judged_by, region)]:
        t, r = _num(test_row, m), _num(ref_row, m)
        if t is None or r is None:
            continue
        tol = (_num(ref_row, tcol) or 0.0) if tcol else 0.0
        if m in HIGHER_IS_BETTER:
            t, r = 1.0 - t, 1.0 - r
        tol = -tol if m in strict else tol
        out[m] = (r + tol - t) / max(abs(r), TINY)
    return out


def _decide(mg: dict, strict=()) -> tuple:
    if not mg:
        raise ValueError("no measure in common between the two rows")
    worst = min(mg, key=lambda m: (mg[m], m))
    ok = all((v > 0) if m in strict else (v >= 0) for m, v in mg.items())
    return ok, worst


def equal_quality(test_row, ref_row, *, judged_by, region="whole") -> tuple:
    """Is ``test_row`` of equal quality to ``ref_row`` (not worse on every measure at once)?

    ``judged_by`` :data:`VS_MITSUBA`: RMSE, SSIM and FLIP against Mitsuba, each not worse than
    ``ref_row``'s by more than ``ref_row``'s tolerance for it (:func:`noise_tolerance`);
    :data:`MESH_ERROR`: mesh RMSE not above ``ref_row``'s, mesh SSIM and mesh FLIP not worse (no
    tolerance: both images are noise-free PRT). Returns ``(bool, decided_by)``: the measure with the
    smallest margin (:func:`margins`) decided."""
    return _decide(margins(test_row, ref_row, judged_by=judged_by, region=region))


def better_quality(test_row, ref_row, *, judged_by, region="whole") -> tuple:
    """Is ``test_row`` better than ``ref_row``: RMSE (of the region) lower by more than its tolerance,
    and every other measure of :data:`MEASURES` not worse (:func:`equal_quality`'s rule)? Regions
    ``"near"`` and ``"far"`` have RMSE only. Returns ``(bool, decided_by)``."""
    rm = MEASURES[(judged_by, region)][0][0]
    mg = margins(test_row, ref_row, judged_by=judged_by, region=region, strict=(rm,))
    return _decide(mg, strict=(rm,))


#: per region, the RMSE against Mitsuba and the floor on the same pixels (metrics.csv columns)
FLOOR_COLUMNS = {"whole": ("receiver_rmse", "floor_rmse"), "near": ("near_rmse", "near_floor_rmse"),
                 "far": ("far_rmse", "far_floor_rmse")}


def rows_at_floor(test_row, ref_row, *, region="whole") -> bool:
    """:func:`at_floor` of two metrics.csv rows on ``region``: each row's RMSE against Mitsuba (the
    region's receiver pixels) against the floor on that row's own pixels (the same pixels for a planar
    receiver; a curved receiver's refined meshes cover slightly different ones), with the reference's
    absolute noise (``reference_noise``) of ``ref_row``."""
    col, fcol = FLOOR_COLUMNS[region]
    noise = _num(ref_row, "reference_noise")
    t, r = _num(test_row, col), _num(ref_row, col)
    return (at_floor(t, t, floor=_num(test_row, fcol), noise=noise)
            and at_floor(r, r, floor=_num(ref_row, fcol), noise=noise))


def at_floor(test_rmse, ref_rmse, *, floor, noise) -> bool:
    """True when both RMSEs against Mitsuba lie within :data:`AT_FLOOR_NOISE_MULTIPLE` x ``noise`` of
    ``floor``: then the reference cannot rank the two meshes, and the verdict is "at floor".

    test_rmse, ref_rmse : the two meshes' RMSE against Mitsuba on the same pixels as ``floor``;
    floor : per-pixel PRT (the limit of an infinitely fine mesh) against Mitsuba on those pixels;
    noise : the reference's noise RMS, absolute (relative noise x the reference's masked mean).
    Any value missing or NaN: False (no floor known)."""
    vals = [test_rmse, ref_rmse, floor, noise]
    if any(x is None or not np.isfinite(float(x)) for x in vals):
        return False
    band = AT_FLOOR_NOISE_MULTIPLE * float(noise)
    return abs(float(test_rmse) - float(floor)) <= band and abs(float(ref_rmse) - float(floor)) <= band
