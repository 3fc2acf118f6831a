"""Writing a reproduction's outputs: metrics.csv, claims.csv, images, plots and index.html (the jinja2
template templates/index.html.j2 beside this module)."""
from __future__ import annotations

import csv
import os
import platform

import numpy as np

from harness.experiments import claims as _claims
from harness.experiments import relighting as _relighting
from harness.experiments.config import CSV_COLUMNS

#: claims.csv's columns (defined with the claims)
CLAIM_COLUMNS = list(_claims.CLAIM_COLUMNS)

#: relighting.csv's columns (defined with the experiment)
RELIGHTING_COLUMNS = list(_relighting.TABLE_COLUMNS)


def relighting_table(run) -> list:
    """The relighting experiment's table of one scene (:func:`harness.experiments.relighting.table`)."""
    return _relighting.table(run)


#: claims.csv's ``holds`` values -> (CSS class of a cell, legend text), in the legend's order
HOLDS_CLASSES = {"yes": ("yes", "holds"), "no": ("no", "does not hold"),
                 "at floor": ("floor", "both meshes within the reference's noise of PRT's floor (per-pixel PRT)"),
                 "reference not converged": ("noref", "the reference's noise exceeds its bound: no ground truth, "
                                                      "no verdict")}


#: characters of a measured value shown in a matrix cell (the whole value is the cell's tooltip and
#: is in the claims table below the matrix)
MATRIX_VALUE_CHARS = 48


def short_value(value: str, limit: int = MATRIX_VALUE_CHARS) -> str:
    """The head of a measured value for a matrix cell: its first clause (up to "; " or " ("), cut at
    ``limit`` characters with an ellipsis."""
    head = str(value)
    for sep in ("; ", " ("):
        head = head.split(sep, 1)[0]
    return head if len(head) <= limit else head[:limit - 1].rstrip() + "\u2026"


def claims_matrix(claims) -> dict:
    """The report's top matrix from claims rows: scenes (rows) x claims (column groups: claim, region,
    judged by, in order of appearance) x criteria (columns within a group). Each cell is None (no such
    row) or ``{holds, cls, value, title}``: ``cls`` the CSS class of :data:`HOLDS_CLASSES` (``"other"``
    for an unknown value), ``value`` the measured value."""
    def key(c):
        return (c.get("claim", ""), c.get("region", "") or "", c.get("judged_by", "") or "")

    groups, criteria, scenes = [], [], []
    for c in claims:
        for lst, v in ((groups, key(c)), (criteria, c.get("criterion", "")), (scenes, c.get("scene", ""))):
            if v not in lst:
                lst.append(v)
    index = {(c.get("scene", ""), key(c), c.get("criterion", "")): c for c in claims}
    rows = []
    for sc in scenes:
        cells = []
        for g in groups:
            for cr in criteria:
                c = index.get((sc, g, cr))
                if c is None:
                    cells.append(None)
                    continue
                h = str(c.get("holds", ""))
                title = f"{sc} / {g[0]} / {cr}: {h}" + (f" (decided by {c['decided_by']})"
                                                         if c.get("decided_by") not in (None, "", "-") else "")
                value = str(c.get("measured_value", ""))
                cells.append({"holds": h, "cls": HOLDS_CLASSES.get(h, ("other", ""))[0],
                              "value": value, "short": short_value(value), "title": f"{title}: {value}"})
        rows.append({"scene": sc, "cells": cells})
    return {"criteria": criteria, "rows": rows,
            "groups": [{"claim": g[0], "region": g[1], "judged_by": g[2]} for g in groups]}


#: the files :func:`write_report` writes at the top of the output folder, beside one folder per scene
REPORT_FILES = ("metrics.csv", "claims.csv", "relighting.csv", "index.html", "run.json", "verdict.md")


def write_csv(path, rows, columns) -> None:
    from prt.io import atomic_path

    with atomic_path(path, suffix=".csv") as tmp:
        with open(tmp, "w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=columns, extrasaction="ignore")
            w.writeheader()
            for r in rows:
                w.writerow({k: _fmt(r.get(k, "")) for k in columns})


def _fmt(v):
    if isinstance(v, float):
        return f"{v:.6g}"
    if v is None:
        return ""
    return v


def crossover(run) -> dict | None:
    """When Mitsuba reaches the best PRT error of the equal-count experiment: interpolate Mitsuba's
    (log time, log rel_rmse) curve at that error."""
    curve = getattr(run, "mitsuba_curve", None)
    rows = [r for r in run.rows if r["experiment"] in ("fig2", "sweep") and r["method"] in ("uniform", "adaptive")]
    if not curve or not rows:
        return None
    best = min(rows, key=lambda r: r["rel_rmse"])
    t = np.array([c["seconds"] for c in curve])
    e = np.array([c["rel_rmse"] for c in curve])
    o = np.argsort(t)
    t, e = t[o], e[o]
    target = best["rel_rmse"]
    if e.min() > target:
        # extrapolate with the Monte Carlo rate e ~ t^-1/2 from the last point
        tm = float(t[-1] * (e[-1] / target) ** 2)
        how = "extrapolated (error ~ time^-1/2)"
    elif e[0] <= target:
        tm, how = float(t[0]), "at the smallest spp already"
    else:
        i = int(np.argmax(e <= target))
        x0, x1, y0, y1 = np.log(t[i - 1]), np.log(t[i]), np.log(e[i - 1]), np.log(e[i])
        tm = float(np.exp(x0 + (np.log(target) - y0) * (x1 - x0) / (y1 - y0)))
        how = "interpolated"
    return {"prt_rel_rmse": target, "prt_label": f"{best['method']} {best['criterion']} {best['vertices']} v",
            "prt_precompute_s": best["precompute_s"], "prt_relight_ms": best["relight_ms"],
            "mitsuba_seconds": tm, "how": how}


def scene_plots(run, out_dir) -> list:
    """Sweep plots of one scene; returns ``[(title, relative path)]``."""
    from harness.paths import output_path, relative_name
    from harness.report.figures import sweep_plot

    name = run.scene.name
    rows = [r for r in run.rows if r["experiment"] == "sweep"]
    if not rows:
        return []
    groups = {}
    for r in rows:
        label = "uniform" if r["method"] == "uniform" else f"adaptive ({r['criterion']})"
        groups.setdefault(label, []).append(r)
    plots = []
    specs = [("rmse", "vertices", "RMSE vs vertex count", "vertices of the receiver", True, True),
             ("mesh_rmse", "vertices", "mesh error (vs per-pixel PRT) vs vertex count", "vertices of the receiver", True, True),
             ("ssim", "vertices", "SSIM vs vertex count", "vertices of the receiver", True, False),
             ("rmse", "data_bytes", "RMSE vs precomputed data", "transfer data (bytes)", True, True),
             ("rmse", "precompute_s", "RMSE vs precompute time", "precompute (s)", True, True),
             ("rmse", "relight_ms", "RMSE vs relight time", "relight (ms)", True, True)]
    fig3 = getattr(run, "fig3", None)
    for metric, x, title, xl, lx, ly in specs:
        series = {lab: ([r[x] for r in g], [r[metric] for r in g]) for lab, g in groups.items()}
        hl = None
        if fig3 and metric in ("rmse", "ssim", "mesh_rmse"):
            hl = (fig3["uniform"][metric], "uniform 101x101")
        fn = relative_name(name, f"plot_{metric}_vs_{x}.png")
        sweep_plot(output_path(out_dir, name, f"plot_{metric}_vs_{x}.png"), series, xlabel=xl, ylabel=metric.upper(), title=f"{name}: {title}",
                   logx=lx, logy=ly, hline=hl)
        plots.append((title, fn))
    curve = getattr(run, "mitsuba_curve", None)
    if curve:
        series = {"Mitsuba render": ([c["seconds"] for c in curve], [c["rel_rmse"] for c in curve])}
        for lab, g in groups.items():
            series[f"PRT {lab}: precompute"] = ([r["precompute_s"] for r in g], [r["rel_rmse"] for r in g])
            series[f"PRT {lab}: relight"] = ([r["relight_ms"] / 1e3 for r in g], [r["rel_rmse"] for r in g])
        fn = relative_name(name, "plot_error_vs_time.png")
        sweep_plot(output_path(out_dir, name, "plot_error_vs_time.png"), series, xlabel="time (s)", ylabel="relative RMSE",
                   title=f"{name}: error against run time", logx=True, logy=True)
        plots.append(("Error against run time (Mitsuba spp sweep vs PRT)", fn))
    return plots


def relighting_plots(run, out_dir) -> list:
    """The relighting experiment's plot of one scene (mesh error against rotation angle, one curve per
    mesh, the family windows shaded): ``[(title, relative path)]``, empty without the experiment."""
    from harness.experiments.relighting import EXPERIMENT
    from harness.paths import output_path, relative_name
    from harness.report.figures import relighting_plot

    rows = [r for r in run.rows if r["experiment"] == EXPERIMENT and r.get("rotation_deg", "") != ""]
    if not rows:
        return []
    series = {}
    for r in rows:
        label = "uniform" if r["method"] == "uniform" else r["criterion"]
        x, y = series.setdefault(label, ([], []))
        x.append(float(r["rotation_deg"]))
        y.append(float(r["mesh_rmse"]))
    info = getattr(run, "relighting", {}) or {}
    windows = list(zip(info.get("families", []), info.get("windows", [])))
    name = run.scene.name
    file = "plot_relighting_mesh_rmse_vs_rotation.png"
    title = "mesh error against the environment's rotation (held-out and own lightings)"
    relighting_plot(output_path(out_dir, name, file), series, windows=windows,
                    title=f"{name}: mesh error vs rotation")  # the caption (title) says the rest
    return [(title, relative_name(name, file))]


def scene_images(run, out_dir, exr: bool = True) -> list:
    """Reference, PRT images, heat maps and wireframes of one scene: ``[dict]`` for the HTML."""
    from harness.evaluation import metrics
    from harness.paths import output_path, relative_name, safe_name
    from harness.report.figures import wireframe_png
    from prt.io import tonemap, write_png
    from prt.lighting.envmap import write_exr

    name = run.scene.name
    os.makedirs(output_path(out_dir, name), exist_ok=True)
    ref = run.reference()[0]
    mask = metrics.reference_mask(ref)
    exposure = metrics.exposure_from(ref.image, mask)
    write_png(output_path(out_dir, name, "reference.png"), tonemap(ref.image, exposure))
    write_exr(output_path(out_dir, name, "reference.exr"), ref.image)  # always: the ground truth
    items = []
    for key, (rr, v, m, r) in run.images.items():
        if r is not ref:
            continue
        file = {s: f"{safe_name(key)}{s}" for s in (".png", ".exr", "_error.png", "_wire.png")}
        img01 = tonemap(rr.image, exposure)
        write_png(output_path(out_dir, name, file[".png"]), img01)
        if exr:
            write_exr(output_path(out_dir, name, file[".exr"]), rr.image)
        metrics.write_heatmap(output_path(out_dir, name, file["_error.png"]), rr.image, ref.image, m,
                              title=f"{key}: |PRT - Mitsuba| / mean")
        rec = v.receiver
        up = max(1, 300 // max(img01.shape[:2]))  # at least 300 pixels wide, lines scaled with the picture
        wireframe_png(output_path(out_dir, name, file["_wire.png"]), run.scene.camera, img01, rec.positions,
                      rec.faces, title=f"{rec.n_vertices} vertices", upscale=up, dpi=100 * up)
        row = next((x for x in run.rows if x["method"] == v.method and x["criterion"] == v.criterion
                    and x["setting"] == v.setting and x["experiment"] in ("fig2", "fig3")), {})
        items.append({"key": key, "png": relative_name(name, file[".png"]),
                      "err": relative_name(name, file["_error.png"]), "wire": relative_name(name, file["_wire.png"]),
                      "row": row})
    return items


#: files of the stored-format trade-off (harness/compact_tradeoff.py) the report shows when present
TRADEOFF_NAME = "compact_tradeoff"


def git_commit() -> str:
    """The checkout's short commit hash, or "unknown" (no git, not a checkout)."""
    import subprocess

    try:
        commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True,
                                cwd=os.path.dirname(os.path.dirname(os.path.abspath(__file__)))).stdout.strip()
    except OSError:
        commit = ""
    return commit or "unknown"


def tradeoff_files(out_dir) -> dict | None:
    """The trade-off's plot and CSV in ``out_dir`` with the commit they were measured at, when
    ``prt-harness bench --tradeoff --out`` wrote them there in this transfer file format (its
    ``compact_tradeoff.json``); None when absent or written for another format version (stale)."""
    import json

    from prt.transfer.matrix import FILE_VERSION

    meta = os.path.join(out_dir, f"{TRADEOFF_NAME}.json")
    if not all(os.path.exists(os.path.join(out_dir, f"{TRADEOFF_NAME}.{e}")) for e in ("png", "csv", "json")):
        return None
    try:
        with open(meta) as f:
            m = json.load(f)
    except (OSError, ValueError):
        return None
    if m.get("file_version") != FILE_VERSION:
        return None
    return {"png": f"{TRADEOFF_NAME}.png", "csv": f"{TRADEOFF_NAME}.csv", "commit": str(m.get("commit", "unknown"))}


def write_report(out_dir, runs, skipped, meta) -> str:
    """Write metrics.csv, claims.csv, images, plots and index.html; returns the HTML path."""
    import jinja2

    from harness.experiments.claims import claims
    from harness.paths import check_distinct, relative_name

    check_distinct([(run.scene.name, run.scene.path or run.scene.name) for run in runs], what="scene name",
                   reserved=REPORT_FILES)  # before anything is written
    os.makedirs(out_dir, exist_ok=True)
    all_rows = [r for run in runs for r in run.rows]
    all_claims = [c for run in runs for c in claims(run)]
    relit = {run.scene.name: relighting_table(run) for run in runs}
    write_csv(os.path.join(out_dir, "metrics.csv"), all_rows, CSV_COLUMNS)
    write_csv(os.path.join(out_dir, "claims.csv"), all_claims, CLAIM_COLUMNS)
    write_csv(os.path.join(out_dir, "relighting.csv"), [t for ts in relit.values() for t in ts],
              RELIGHTING_COLUMNS)
    _write_run_json(os.path.join(out_dir, "run.json"), meta)
    _write_verdict(out_dir)
    scenes = []
    for run in runs:
        r = run.reference()
        ref, noise = r[0], r[1]
        converged = r[2] if len(r) > 2 else None
        scenes.append({"name": run.scene.name, "dir": relative_name(run.scene.name),
                       "images": scene_images(run, out_dir, not run.cfg.no_exr),
                       "plots": scene_plots(run, out_dir) + relighting_plots(run, out_dir),
                       "noise": noise, "converged": converged, "frame": getattr(ref, "frame_name", "scene"),
                       "regions_note": getattr(run, "regions_note", None), "budget_note": getattr(run, "budget_note", None),
                       "spp": ref.spp, "variant": ref.variant, "ref_seconds": ref.seconds,
                       "rows": [r for r in run.rows if r["experiment"] in ("fig2", "fig3")],
                       "relighting": relit[run.scene.name], "relighting_info": getattr(run, "relighting", None),
                       "search": [(c, m, n, trail) for (c, m), (n, trail) in getattr(run, "fig3", {}).get("search", {}).items()],
                       "crossover": crossover(run), "skipped": run.skipped, "work": run.work,
                       "viewer": getattr(run, "viewer", None)})
    env = jinja2.Environment(loader=jinja2.PackageLoader("harness.report", "templates"),
                             autoescape=jinja2.select_autoescape(("html", "html.j2")), undefined=jinja2.StrictUndefined)
    env.globals["holds_class"] = lambda h: HOLDS_CLASSES.get(str(h), ("other", ""))[0]
    env.filters["g"] = lambda v, p=4: (f"{v:.{p}g}" if isinstance(v, (float, np.floating)) else ("" if v is None else v))
    legend = [(cls, h, text) for h, (cls, text) in HOLDS_CLASSES.items()]
    tradeoff = tradeoff_files(out_dir)  # the stored-format trade-off, when `bench --tradeoff --out` wrote it here
    page = env.get_template("index.html.j2").render(scenes=scenes, claims=all_claims, skipped=skipped, meta=meta,
                                            tradeoff=tradeoff,
                                            matrix=claims_matrix(all_claims), legend=legend,
                                            claim_columns=[c for c in CLAIM_COLUMNS],
                                            columns=["experiment", "method", "criterion", "vertices", "triangles",
                                                     "data_bytes", "rmse", "rel_rmse", "ssim", "flip",
                                                     "receiver_rmse", "mesh_rmse", "mesh_rel_rmse",
                                                     "precompute_s", "relight_ms"])
    from prt.io import atomic_path

    path = os.path.join(out_dir, "index.html")
    with atomic_path(path, suffix=".html") as tmp:
        with open(tmp, "w") as f:
            f.write(page)
    return path


def _write_run_json(path, meta) -> None:
    """The run's metadata beside its CSVs (date, commit, seconds, cores, ...): what the README's run line
    reads (:mod:`harness.report.verdict`)."""
    import json

    from prt.io import atomic_path

    keep = {k: v for k, v in meta.items() if k != "config"}
    keep["config"] = {k: (v if isinstance(v, (int, float, str, bool, type(None))) else str(v))
                      for k, v in dict(meta.get("config", {})).items()}
    with atomic_path(path, suffix=".json") as tmp:
        with open(tmp, "w") as f:
            json.dump(keep, f, indent=1, default=str)


def _write_verdict(out_dir) -> None:
    """``DIR/verdict.md``: the README's Results section generated from the CSVs just written
    (:func:`harness.report.verdict.verdict_from_dir`)."""
    from harness.report.verdict import verdict_from_dir
    from prt.io import atomic_path

    text = verdict_from_dir(out_dir)
    with atomic_path(os.path.join(out_dir, "verdict.md"), suffix=".md") as tmp:
        with open(tmp, "w") as f:
            f.write(text)


def cpu_model() -> str:
    """The processor's name (``model name`` of /proc/cpuinfo, else :func:`platform.processor`, else
    "unknown CPU"): the last digits of float32 sums (the relight kernel's, Mitsuba's LLVM code) follow the
    CPU's vector width, so a report says which CPU made it."""
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.lower().startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown CPU"


def run_metadata(cfg, seconds, variant) -> dict:
    import importlib.metadata as md

    vers = {}
    for p in ("numpy", "scipy", "embreex", "mitsuba", "drjit", "PyWavelets", "trimesh", "scikit-image"):
        try:
            vers[p] = md.version(p)
        except md.PackageNotFoundError:
            vers[p] = "absent"
    commit = git_commit()
    import datetime

    return {"date": datetime.datetime.now().strftime("%Y-%m-%d %H:%M"), "commit": commit,
            "machine": f"{platform.machine()}, {cpu_model()}, {os.cpu_count()} cores, {platform.platform()}",
            "cores": os.cpu_count(),
            "python": platform.python_version(), "versions": vers, "variant": variant,
            "seconds": seconds, "config": {k: v for k, v in vars(cfg).items()}}

