"""The paper's claims and how each is judged: claims.csv rows from a :class:`SceneRun`.

The paper's figures (vertex counts, data sizes) are constants here, each with its source. The rules
that compare two rows are in :mod:`harness.experiments.judging`.

Each claim is judged twice (``judged_by``): against Mitsuba (RMSE, SSIM and FLIP, with tolerances from
the reference's measured noise) and by the mesh error alone (the mesh image against per-pixel PRT,
what subdivision can change). ``holds`` is one of :data:`HOLDS`:

* ``"reference not converged"``: a judgement against Mitsuba whose reference's measured noise exceeds
  the bound (``reference_converged`` of metrics.csv): no ground truth, no verdict;
* ``"at floor"``: against Mitsuba, both meshes lie within the reference's noise of PRT's floor (per-pixel
  PRT against Mitsuba, :func:`harness.experiments.judging.rows_at_floor`): the reference cannot rank them,
  and the mesh-error row of the same claim carries the verdict;
* ``"yes"`` / ``"no"``.

Fig. 2 is judged on the whole receiver and on its near and far regions (:mod:`harness.evaluation.regions`).
The ratio claims (about 20 % of the vertices, about 60 % less data) say besides ``holds`` whether the
measured ratio is at least as good as the paper's (``at_least_paper``, the claim's spirit; ``holds``
follows it) and whether it matches the paper's within +-25 % (``matches_paper``, reproduction in the
strict sense).
"""
from __future__ import annotations

from typing import TYPE_CHECKING

from harness.experiments.judging import (JUDGED_BY, MEASURES, VS_MITSUBA, better_quality, equal_quality,
                                         rows_at_floor)

if TYPE_CHECKING:
    from harness.experiments.run import SceneRun

#: the paper's vertex counts
PAPER_EQUAL_COUNT_SIDE = 41  # 41 x 41 = 1,681


PAPER_UNIFORM_HQ_SIDE = 101  # 101 x 101 = 10,201


PAPER_ADAPTIVE_HQ_VERTICES = 2154


PAPER_UNIFORM_HQ_MB = 47.0


PAPER_ADAPTIVE_HQ_MB = 18.8


#: the paper's ratios: adaptive's vertices and data at equal quality over uniform 101 x 101's
PAPER_VERTEX_RATIO = PAPER_ADAPTIVE_HQ_VERTICES / PAPER_UNIFORM_HQ_SIDE ** 2  # 21.1 %
PAPER_DATA_RATIO = PAPER_ADAPTIVE_HQ_MB / PAPER_UNIFORM_HQ_MB  # 40.0 %

#: "matches the paper's figure": the measured ratio within +-25 % of the paper's ratio
#: (15.8-26.4 % of the vertices for the paper's 21.1 %; 30-50 % of the data for its 40 %)
CLAIM_RATIO_SLACK = 0.25

#: claims.csv columns, in order (issue 12, interface item 1; harness/report writes claims.csv with them)
CLAIM_COLUMNS = ["scene", "claim", "criterion", "region", "judged_by", "paper_value", "measured_value",
                 "decided_by", "holds", "at_least_paper", "matches_paper"]

#: the values of ``holds``
HOLDS = ("yes", "no", "at floor", "reference not converged")

#: Fig. 2's regions
REGIONS = ("whole", "near", "far")

#: label of each measure in measured_value
_LABEL = {"rmse": "RMSE", "ssim": "SSIM", "flip": "FLIP", "near_rmse": "near RMSE", "far_rmse": "far RMSE",
          "mesh_rmse": "mesh RMSE", "mesh_ssim": "mesh SSIM", "mesh_flip": "mesh FLIP",
          "near_mesh_rmse": "near mesh RMSE", "far_mesh_rmse": "far mesh RMSE"}


def ratio_verdicts(ratio: float, paper_ratio: float) -> tuple:
    """``(at_least_paper, matches_paper)`` of a measured ratio (lower is better) against the paper's:
    at most the paper's ratio; within ``[1 - s, 1 + s] x`` the paper's (s = :data:`CLAIM_RATIO_SLACK`)."""
    at_least = ratio <= paper_ratio
    matches = (1 - CLAIM_RATIO_SLACK) * paper_ratio <= ratio <= (1 + CLAIM_RATIO_SLACK) * paper_ratio
    return at_least, matches


def _yn(b) -> str:
    return "yes" if b else "no"


def _f(v, p=4) -> str:
    try:
        return f"{float(v):.{p}g}"
    except (TypeError, ValueError):
        return "n/a"


def _finite(row, key) -> bool:
    try:
        x = float(row.get(key))
    except (TypeError, ValueError):
        return False
    return x == x and abs(x) != float("inf")


def _compared(test, ref, judged_by, region) -> str:
    """``"RMSE a vs b; SSIM ...; FLIP ..."`` of the measures of ``(judged_by, region)``."""
    parts = [f"{_LABEL[m]} {_f(test.get(m))} vs {_f(ref.get(m))}" for m, _ in MEASURES[(judged_by, region)]
             if _finite(test, m) and _finite(ref, m)]
    return "; ".join(parts)


def _floor_note(test, ref, region) -> str:
    from harness.experiments.judging import FLOOR_COLUMNS

    col, fcol = FLOOR_COLUMNS[region]
    return (f" (receiver RMSE {_f(test.get(col))} vs {_f(ref.get(col))}; PRT's floor {_f(ref.get(fcol))} "
            f"+- noise {_f(ref.get('reference_noise'), 3)})")


def verdict(test, ref, *, judged_by, region="whole", rule=better_quality) -> tuple:
    """``(holds, decided_by)`` of ``test`` against ``ref`` (metrics.csv rows) by ``rule``
    (:func:`~harness.experiments.judging.better_quality` or :func:`~harness.experiments.judging.equal_quality`),
    after the two checks that come first against Mitsuba: the reference converged, and the two meshes
    are not both at PRT's floor."""
    if judged_by == VS_MITSUBA:
        if "no" in (ref.get("reference_converged"), test.get("reference_converged")):
            return "reference not converged", "reference noise"
        if rows_at_floor(test, ref, region=region):
            return "at floor", "floor"
    ok, decided = rule(test, ref, judged_by=judged_by, region=region)
    return _yn(ok), decided


def _fig2(run) -> list:
    out = []
    rows = [r for r in run.rows if r["experiment"] == "fig2"]
    u = next((r for r in rows if r["method"] == "uniform"), None)
    if u is None:
        return out
    label = getattr(getattr(run, "budgets", None), "equal_count_label", "41 x 41")
    for r in rows:
        if r["method"] != "adaptive":
            continue
        for jb in JUDGED_BY:
            for region in REGIONS:
                key = MEASURES[(jb, region)][0][0]
                if not (_finite(r, key) and _finite(u, key)):
                    continue  # e.g. no near region: a receiver alone in its scene
                holds, decided = verdict(r, u, judged_by=jb, region=region)
                meas = _compared(r, u, jb, region)
                if holds == "at floor":
                    meas += _floor_note(r, u, region)
                claim = f"adaptive better than uniform at equal vertex count ({label} = {u['vertices']:,})"
                out.append({"scene": run.scene.name, "claim": claim,
                            "criterion": r["criterion"], "region": region, "judged_by": jb,
                            "paper_value": "adaptive smoother shadows than uniform, near the object",
                            "measured_value": meas, "decided_by": decided, "holds": holds,
                            "at_least_paper": "-", "matches_paper": "-"})
    return out


def _fig3(run) -> list:
    from harness.experiments.datasize import LOSSY_REL_THRESHOLD
    from prt.transfer.matrix import DEFAULT_REL_THRESHOLD

    f3 = getattr(run, "fig3", None)
    if not f3:
        return []
    out = []
    u = f3["uniform"]
    nu = int(u["vertices"])
    label = f3.get("target", f"{PAPER_UNIFORM_HQ_SIDE} x {PAPER_UNIFORM_HQ_SIDE}")
    ladder = list(f3.get("ladder", ()))
    for (c, jb), res in f3["search"].items():
        n, trail = res
        found = None
        if n is not None:
            found = next(r for r in run.rows if r["experiment"] == "fig3" and r["criterion"] == c
                         and r["setting"] == f"{n} vertices, equal quality ({jb})")
        top = next((r for r in run.rows if r["experiment"] == "fig3_search" and r["criterion"] == c
                    and ladder and r["setting"] == f"{ladder[-1]} vertices"), None)
        cmp_row = found if found is not None else top
        if cmp_row is not None:
            holds0, decided = verdict(cmp_row, u, judged_by=jb, rule=equal_quality)
        else:
            holds0, decided = "no", "-"
        special = holds0 if holds0 in ("at floor", "reference not converged") else None
        base = {"scene": run.scene.name, "criterion": c, "region": "whole", "judged_by": jb, "decided_by": decided}
        if found is not None:
            ratio = n / nu
            at_least, matches = ratio_verdicts(ratio, PAPER_VERTEX_RATIO)
            meas = f"{n:,} / {nu:,} vertices = {100 * ratio:.1f} %; {_compared(found, u, jb, 'whole')}"
        else:
            at_least = matches = False
            meas = (f"no adaptive mesh of the {len(ladder)} ladder budgets up to {nu:,} vertices reached uniform "
                    f"{label}'s quality" + (f" ({ladder[-1]:,} vertices: {_compared(top, u, jb, 'whole')})"
                                            if top is not None else ""))
        if special == "at floor":
            meas += _floor_note(cmp_row, u, "whole")
        out.append({**base, "claim": "equal quality with about 20 % of the vertices",
                    "paper_value": f"{PAPER_ADAPTIVE_HQ_VERTICES:,} / {PAPER_UNIFORM_HQ_SIDE ** 2:,} = "
                                   f"{100 * PAPER_VERTEX_RATIO:.1f} %",
                    "measured_value": meas, "holds": special or _yn(at_least),
                    "at_least_paper": _yn(at_least), "matches_paper": _yn(matches)})
        for col, scol, kcol, what in (
                ("data_bytes", "scene_data_bytes", "kb_per_vertex",
                 f"default sparsification {DEFAULT_REL_THRESHOLD:g}"),
                ("data_bytes_lossy", "scene_data_bytes_lossy", "kb_per_vertex_lossy",
                 f"lossy Ng-style sparsification {LOSSY_REL_THRESHOLD:g}")):
            if found is not None:
                dr = found[col] / u[col]
                at_least, matches = ratio_verdicts(dr, PAPER_DATA_RATIO)
                dmeas = (f"{found[col] / 1e6:.3g} MB / {u[col] / 1e6:.3g} MB = {100 * dr:.1f} % "
                         f"({100 * (1 - dr):.0f} % less); {found[kcol]:.3g} vs {u[kcol]:.3g} KB per vertex; "
                         f"scene total {found[scol] / 1e6:.3g} MB vs {u[scol] / 1e6:.3g} MB")
            else:
                at_least = matches = False
                dmeas = "n/a (no equal-quality mesh)"
            out.append({**base, "claim": f"about 60 % less precomputed data at equal quality ({what})",
                        "paper_value": f"{PAPER_ADAPTIVE_HQ_MB} MB / {PAPER_UNIFORM_HQ_MB} MB = "
                                       f"{100 * PAPER_DATA_RATIO:.1f} % (60 % less; "
                                       f"{1e3 * PAPER_ADAPTIVE_HQ_MB / PAPER_ADAPTIVE_HQ_VERTICES:.3g} vs "
                                       f"{1e3 * PAPER_UNIFORM_HQ_MB / PAPER_UNIFORM_HQ_SIDE ** 2:.3g} KB per vertex)",
                        "measured_value": dmeas, "holds": special or _yn(at_least),
                        "at_least_paper": _yn(at_least), "matches_paper": _yn(matches)})
    return out


def claims(run: SceneRun) -> list:
    """Rows of claims.csv for one scene (dicts with the keys of :data:`CLAIM_COLUMNS`): Fig. 2 per
    criterion, way of judging and region; Fig. 3's vertex and data claims per criterion and way of
    judging, the data at the default and at the lossy sparsification; the relighting experiment's
    "better than uniform under every held-out lighting of its window" per mesh
    (:func:`harness.experiments.relighting.window_claims`, by mesh error)."""
    from harness.experiments.relighting import window_claims

    return _fig2(run) + _fig3(run) + window_claims(run)
