"""The paper's claims and how each is judged: claims.csv rows from a :class:`SceneRun`.

The paper's figures (vertex counts, data sizes) are constants here, each with its source."""
from __future__ import annotations

from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from harness.experiments.run import SceneRun

#: the paper's vertex counts
PAPER_EQUAL_COUNT_SIDE = 41  # 41 x 41 = 1,681


PAPER_UNIFORM_HQ_SIDE = 101  # 101 x 101 = 10,201


PAPER_ADAPTIVE_HQ_VERTICES = 2154


PAPER_UNIFORM_HQ_MB = 47.0


PAPER_ADAPTIVE_HQ_MB = 18.8


#: "about 20 % of the vertices" / "about 60 % less data" hold when the measured ratio is at most the
#: paper's ratio times this slack (25 % more than the paper's ratio still reads as "about").
CLAIM_RATIO_SLACK = 1.25


def claims(run: SceneRun) -> list:
    """Rows of claims.csv for one scene: claim, criterion, paper value, measured value, holds.

    Each claim is judged twice: against Mitsuba (``rmse``; SSIM reported beside it) and by the mesh
    error alone (``mesh_rmse``, against per-pixel PRT), which is what subdivision can change.
    """
    out = []
    rows = [r for r in run.rows if r["experiment"] == "fig2"]
    u = next((r for r in rows if r["method"] == "uniform"), None)
    for r in rows:
        if r["method"] != "adaptive" or u is None:
            continue
        holds = r["rmse"] < u["rmse"] and r["ssim"] >= u["ssim"]
        out.append({"scene": run.scene.name, "claim": "adaptive better than uniform at 1,681 vertices (vs Mitsuba)",
                    "criterion": r["criterion"], "paper_value": "adaptive smoother shadows than uniform",
                    "measured_value": f"RMSE {r['rmse']:.4g} vs {u['rmse']:.4g}; SSIM {r['ssim']:.4f} vs {u['ssim']:.4f}",
                    "holds": "yes" if holds else "no"})
        out.append({"scene": run.scene.name, "claim": "adaptive better than uniform at 1,681 vertices (mesh error)",
                    "criterion": r["criterion"], "paper_value": "adaptive smoother shadows than uniform",
                    "measured_value": f"mesh RMSE {r['mesh_rmse']:.4g} vs {u['mesh_rmse']:.4g}",
                    "holds": "yes" if r["mesh_rmse"] < u["mesh_rmse"] else "no"})
    f3 = getattr(run, "fig3", None)
    if f3:
        nu = f3["uniform"]["vertices"]
        bu = f3["uniform"]["data_bytes"]
        paper_ratio = PAPER_ADAPTIVE_HQ_VERTICES / (PAPER_UNIFORM_HQ_SIDE ** 2)
        for (c, metric), (n, trail) in f3["search"].items():
            if metric == "ssim":
                continue
            what = "vs Mitsuba RMSE" if metric == "rmse" else "mesh error"
            if n is None:
                meas, holds = (f"no adaptive mesh up to {nu} vertices reached uniform 101x101's {metric} "
                               f"{f3['uniform'][metric]:.4g}"), False
                dmeas, dholds = "n/a (no equal-quality mesh)", False
            else:
                ratio = n / nu
                meas, holds = f"{n} / {nu} vertices = {100 * ratio:.1f} %", ratio <= paper_ratio * CLAIM_RATIO_SLACK
                row = next(r for r in run.rows if r["experiment"] == "fig3" and r["criterion"] == c
                           and r["setting"].endswith(f"equal {metric}"))
                dr = row["data_bytes"] / bu
                dmeas = f"{row['data_bytes'] / 1e6:.2f} MB / {bu / 1e6:.2f} MB = {100 * dr:.1f} % ({100 * (1 - dr):.0f} % less)"
                dholds = dr <= (PAPER_ADAPTIVE_HQ_MB / PAPER_UNIFORM_HQ_MB) * CLAIM_RATIO_SLACK
                meas += f"; SSIM {row['ssim']:.4f} vs uniform's {f3['uniform']['ssim']:.4f}"
            out.append({"scene": run.scene.name, "claim": f"equal quality with about 20 % of the vertices ({what})",
                        "criterion": c, "paper_value": f"2,154 / 10,201 = {100 * paper_ratio:.1f} %",
                        "measured_value": meas, "holds": "yes" if holds else "no"})
            out.append({"scene": run.scene.name, "claim": f"about 60 % less precomputed data at equal quality ({what})",
                        "criterion": c, "paper_value": "18.8 MB / 47.0 MB = 40.0 % (60 % less)",
                        "measured_value": dmeas, "holds": "yes" if dholds else "no"})
    return out
