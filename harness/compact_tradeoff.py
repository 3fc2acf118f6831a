"""Sparsification x stored format as a trade-off (issue 14): bytes per receiver vertex against the
relit error each adds, on every suite scene.

For each scene (``scenes/*.toml`` of the suite, :data:`prt.scene.assets.SUITE`) the float32 transfer
of every object is computed once at the default threshold (:data:`prt.transfer.matrix.DEFAULT_REL_THRESHOLD`,
the near-lossless reference); each row of the table re-sparsifies it at a threshold
(:func:`harness.experiments.datasize.resparsify`, exact for thresholds at or above the stored one) and
stores it in a format; its *added* error is the relative RMSE of the relit receiver (all lighting
terms, the scene's environment, albedo applied) against the reference's, and the same error under
held-out lightings (the environment turned about +y half-way between the ``family`` rule's rotations,
:data:`FAMILY_STEP_DEG`), so a truncation that suits one lighting and not the next shows. Bytes are the stored
format's (:attr:`prt.transfer.Transfer.nbytes`).

Truncation rules (:data:`RULES`), each ranking a vertex's coefficients before its relative threshold: the
precompute's ``magnitude`` (lighting-agnostic), ``area`` and ``family`` (issue 14: "a lighting-aware or
area-weighted truncation, if it buys bytes at equal error"), the last two in float16 only.

``prt-harness bench --tradeoff [--out DIR] [--readme README.md] [--quick]`` writes
``DIR/compact_tradeoff.csv``, ``DIR/compact_tradeoff.png`` and ``DIR/compact_tradeoff.json`` (the commit
and transfer file version it was measured with; default DIR ``reports/latest``) and,
with ``--readme``, the table between ``<!-- compact:begin -->`` and ``<!-- compact:end -->`` of that
file, generated from the CSV (:func:`readme_table`).
"""
from __future__ import annotations

import csv
import os
import time
from pathlib import Path

import numpy as np

#: thresholds of the table (relative to each vertex's largest coefficient); the first is the default
THRESHOLDS = (3e-5, 1e-4, 2e-4, 3e-4, 5e-4, 1e-3, 3e-3)

#: the added error the issue allows a stored format (0.1 % relative RMSE of the relit receiver)
ERROR_FLOOR = 1e-3

#: the paper's bytes per vertex (47.0 MB / 10,201 vertices, inferred from its totals)
PAPER_KB_PER_VERTEX = 4.6

#: how a vertex's coefficients are ranked before the threshold keeps ``score >= threshold * max_row score``:
#: ``magnitude`` ``|T_j|`` (the precompute's: by Parseval, the expected error under white-noise lighting, so it
#: favours no lighting); ``area`` ``|T_j|`` x the basis function's support (Ng et al. 2003's best rule for
#: *lighting* truncation, applied to the transfer); ``family`` ``|T_j|`` x the RMS over a family of lightings
#: of ``|L_j|`` (luminance): the scene's environment at every multiple of :data:`FAMILY_STEP_DEG` about +y
RULES = ("magnitude", "area", "family")

#: thresholds of the weighted rules (their scores spread over more decades than ``|T_j|``)
WEIGHTED_THRESHOLDS = (1e-7, 1e-6, 3e-6, 1e-5, 3e-5, 1e-4, 3e-4, 1e-3)

#: the ``family`` rule's rotations are multiples of this (a full turn: 8 lightings); the held-out lightings
#: of every rule are the rotations half-way between them (22.5, 67.5, ... deg)
FAMILY_STEP_DEG = 45.0

COLUMNS = ["scene", "R", "storage", "rule", "rel_threshold", "vertices", "nnz_per_vertex", "kb_per_vertex",
           "added_rel_rmse", "heldout_rel_rmse"]

BEGIN, END = "<!-- compact:begin -->", "<!-- compact:end -->"


def _rel_rmse(a, b) -> float:
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    return float(np.sqrt(np.mean((a - b) ** 2) / max(np.mean(b ** 2), 1e-300)))


def _luminance_weights(L) -> np.ndarray:
    """``|L_j|`` in luminance (:data:`prt.refine.criteria.LUMINANCE` of the absolute RGB coefficients), ``(M,) float64``."""
    from prt.refine.criteria import LUMINANCE

    return np.abs(np.asarray(L, np.float64)) @ LUMINANCE


def rule_weights(rule: str, R: int, family) -> np.ndarray | None:
    """The per-coefficient weights ``(M,) float64`` of a :data:`RULES` entry (None: ``magnitude``, the precompute's
    own rule); ``family``: the list of the family's ``(M, 3)`` lighting coefficients."""
    from prt.lighting.coefficients import support_area

    if rule == "magnitude":
        return None
    if rule == "area":
        return np.asarray(support_area(R), np.float64)
    if rule == "family":
        return np.sqrt(np.mean([_luminance_weights(L) ** 2 for L in family], axis=0))
    raise ValueError(f"rule: expected one of {RULES}, got {rule!r}")


def scene_rows(name: str, scene, R: int, *, progress: bool = True) -> list:
    """The table's rows of one scene (dicts keyed by :data:`COLUMNS`)."""
    import scipy.sparse as sp

    from harness.experiments.datasize import resparsify
    from prt.config import PRTConfig
    from prt.pipeline import object_transfer
    from prt.relight.product import relight
    from prt.scene.model import rotated
    from prt.transfer.compact import CompactRows
    from prt.transfer.context import PrecomputeContext, occluders
    from prt.transfer.matrix import Transfer

    cfg = PRTConfig(R=R, storage="float32")
    i = scene.receiver_index()
    obj = scene.objects[i]
    ref = object_transfer(scene, i, cfg, caster=occluders(scene), progress=f"{name} transfer" if progress else False)
    ctx = PrecomputeContext.for_scene(scene, cfg)
    steps = int(round(360.0 / FAMILY_STEP_DEG))
    L = ctx.lighting(scene.environment, k="all").coeffs
    family = [L] + [ctx.lighting(rotated(scene.environment, k * FAMILY_STEP_DEG), k="all").coeffs for k in range(1, steps)]
    held = [ctx.lighting(rotated(scene.environment, (k + 0.5) * FAMILY_STEP_DEG), k="all").coeffs for k in range(steps)]
    want, want_held = relight(ref, L, obj.albedo), [relight(ref, H, obj.albedo) for H in held]
    rows = []
    for rule in RULES:
        w = rule_weights(rule, R, family)
        for thr in THRESHOLDS if w is None else WEIGHTED_THRESHOLDS:
            if w is None:
                m = resparsify(ref.stored, thr) if thr > ref.rel_threshold else sp.csr_matrix(ref.stored)
            else:
                m = resparsify(ref.stored, thr, weights=w)
            for storage in ("float32", "float16") if w is None else ("float16",):
                t = Transfer(CompactRows.from_csr(m) if storage == "float16" else m.astype(np.float32), R, thr)
                held_err = np.mean([_rel_rmse(relight(t, H, obj.albedo), h) for H, h in zip(held, want_held)])
                rows.append(dict(scene=name, R=R, storage=storage, rule=rule, rel_threshold=thr, vertices=t.n,
                                 nnz_per_vertex=f"{t.nnz / max(t.n, 1):.1f}",
                                 kb_per_vertex=f"{t.nbytes / max(t.n, 1) / 1e3:.3f}",
                                 added_rel_rmse=f"{_rel_rmse(relight(t, L, obj.albedo), want):.3e}",
                                 heldout_rel_rmse=f"{held_err:.3e}"))
    return rows


def _write_meta(path, R: int) -> None:
    """The trade-off's provenance beside its CSV: the commit and transfer file format it was measured
    with (the report shows the trade-off only for its own format version)."""
    import json

    from harness.report.report import git_commit
    from prt.io import atomic_path
    from prt.transfer.matrix import FILE_VERSION

    with atomic_path(path, suffix=".json") as tmp:
        with open(tmp, "w") as f:
            json.dump({"commit": git_commit(), "file_version": FILE_VERSION, "R": R}, f)


def write_csv(rows, path) -> None:
    from prt.io import atomic_path

    with atomic_path(path, suffix=".csv") as tmp:
        with open(tmp, "w", newline="") as f:
            w = csv.DictWriter(f, COLUMNS)
            w.writeheader()
            w.writerows(rows)


def read_csv(path) -> list:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def plot(rows, path) -> None:
    """Bytes per vertex against added error, log-log, one panel per truncation rule: one colour per scene,
    solid under the scene's own lighting, dotted under the held-out rotations (float32 dashed, magnitude only)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from prt.io import atomic_path

    rules = [r for r in RULES if any(x.get("rule", "magnitude") == r for x in rows)] or ["magnitude"]
    fig, axes = plt.subplots(1, len(rules), figsize=(4.2 * len(rules), 4.2), sharey=True, squeeze=False)
    scenes = list(dict.fromkeys(r["scene"] for r in rows))
    colors = dict(zip(scenes, plt.rcParams["axes.prop_cycle"].by_key()["color"]))
    for ax, rule in zip(axes[0], rules):
        for s in scenes:
            for storage in ("float16", "float32"):
                rr = [r for r in rows if r["scene"] == s and r["storage"] == storage and r.get("rule", "magnitude") == rule]
                if not rr:
                    continue
                y = [float(r["kb_per_vertex"]) for r in rr]
                own = [max(float(r["added_rel_rmse"]), 1e-9) for r in rr]
                ax.plot(own, y, "-" if storage == "float16" else "--", marker="o", ms=3, color=colors[s],
                        label=f"{s} {storage}" if rule == rules[0] else None)
                if storage == "float16" and rr[0].get("heldout_rel_rmse"):
                    held = [max(float(r["heldout_rel_rmse"]), 1e-9) for r in rr]
                    ax.plot(held, y, ":", marker="x", ms=3, color=colors[s])
        ax.axvline(ERROR_FLOOR, color="k", lw=0.8, ls=":")
        ax.axhline(PAPER_KB_PER_VERTEX, color="k", lw=0.8, ls="-.")
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_title(f"rule: {rule}", fontsize=9)
        ax.set_xlabel("added relative RMSE of the relit receiver\n(all terms, vs float32 at 3e-5; 0 drawn at 1e-9)",
                      fontsize=8)
    axes[0][0].set_ylabel("stored KB per receiver vertex")
    axes[0][0].legend(fontsize=6)
    fig.suptitle("sparsification x format x truncation rule; solid: the scene's lighting, dotted: held-out "
                 f"rotations (half-way between multiples of {FAMILY_STEP_DEG:g} deg)", fontsize=8)
    fig.tight_layout()
    with atomic_path(path, suffix=".png") as tmp:
        fig.savefig(tmp, format="png", dpi=120)
    plt.close(fig)


def _fewest(rr, key: str):
    ok = [r for r in rr if r.get(key) not in (None, "") and float(r[key]) <= ERROR_FLOOR]
    return min(ok, key=lambda r: float(r["kb_per_vertex"])) if ok else None


def readme_table(rows) -> str:
    """Markdown: per scene, format and truncation rule, the fewest KB per vertex within the error floor under
    the scene's lighting and under the held-out rotations (and at which threshold), and the default setting's
    figure (magnitude, threshold 3e-5), from the CSV rows."""
    def cell(r):
        return f"{float(r['kb_per_vertex']):.2f} ({float(r['rel_threshold']):g})" if r else "none"

    out = ["<!-- generated by `prt-harness bench --tradeoff --readme README.md` from compact_tradeoff.csv: "
           "do not edit by hand -->",
           "",
           f"| scene | R | format | rule | KB/vertex at the default (added error) | fewest KB/vertex with added error "
           f"<= {ERROR_FLOOR:.1%}: own lighting (threshold) | held-out rotations (threshold) | <= "
           f"{PAPER_KB_PER_VERTEX} KB (paper) within the floor, own / held-out |",
           "|---|---|---|---|---|---|---|---|"]
    for s in dict.fromkeys(r["scene"] for r in rows):
        for rule in RULES:
            for storage in ("float32", "float16"):
                rr = [r for r in rows if r["scene"] == s and r["storage"] == storage and r.get("rule", "magnitude") == rule]
                if not rr:
                    continue
                own, held = _fewest(rr, "added_rel_rmse"), _fewest(rr, "heldout_rel_rmse")
                d = min(rr, key=lambda r: float(r["rel_threshold"]))
                default = (f"{float(d['kb_per_vertex']):.2f} ({float(d['added_rel_rmse']):.1e})"
                           if rule == "magnitude" else "-")
                meets = "/".join("yes" if b and float(b["kb_per_vertex"]) <= PAPER_KB_PER_VERTEX else "no"
                                 for b in (own, held))
                out.append(f"| {s} | {d['R']} | {storage} | {rule} | {default} | {cell(own)} | {cell(held)} | {meets} |")
    out += ["", "Fewest float16 bytes within the floor under the held-out rotations, by rule: " + best_rules(rows) + "."]
    return "\n".join(out)


def best_rules(rows) -> str:
    """Per scene, the :data:`RULES` entry whose float16 rows reach the error floor under the held-out lightings
    with the fewest KB per vertex, and its figure against the ``magnitude`` rule's (``"none"`` where no rule
    reaches it)."""
    parts = []
    for s in dict.fromkeys(r["scene"] for r in rows):
        got = {}
        for rule in RULES:
            b = _fewest([r for r in rows if r["scene"] == s and r["storage"] == "float16"
                         and r.get("rule", "magnitude") == rule], "heldout_rel_rmse")
            if b is not None:
                got[rule] = float(b["kb_per_vertex"])
        if not got:
            parts.append(f"{s} none")
            continue
        rule = min(got, key=got.get)
        ref = f" against magnitude {got['magnitude']:.2f}" if "magnitude" in got and rule != "magnitude" else ""
        parts.append(f"{s} {rule} ({got[rule]:.2f} KB{ref})")
    return "; ".join(parts)


def write_readme(readme, rows) -> None:
    """Replace the block between :data:`BEGIN` and :data:`END` of ``readme`` with :func:`readme_table`."""
    from prt.errors import InputError
    from prt.io import atomic_path

    p = Path(readme)
    text = p.read_text()
    if BEGIN not in text or END not in text:
        raise InputError(f"{p}: no {BEGIN} ... {END} block to write the table into")
    a, b = text.index(BEGIN) + len(BEGIN), text.index(END)
    new = text[:a] + "\n" + readme_table(rows) + "\n" + text[b:]
    with atomic_path(p, suffix=p.suffix) as tmp:
        Path(tmp).write_text(new)


def run_tradeoff(out_dir="reports/latest", *, readme=None, quick: bool = False) -> list:
    """The table over the suite (R = 16 with ``quick``, else 32), its CSV and plot in ``out_dir``, and the
    README block when ``readme`` is given. Returns the rows."""
    from prt.scene.assets import list_suite_scenes, scene_assets_missing
    from prt.scene.build import load_scene_file

    R = 16 if quick else 32
    t0 = time.perf_counter()
    rows = []
    for path in list_suite_scenes():
        miss = scene_assets_missing(path)
        if miss:
            print(f"{path.stem}: skipped ({miss})", flush=True)
            continue
        name = "default" if path.stem == "paper" else path.stem
        rows += scene_rows(name, load_scene_file(path), R)
        print(f"{name}: done ({time.perf_counter() - t0:.0f} s)", flush=True)
    os.makedirs(out_dir, exist_ok=True)
    write_csv(rows, Path(out_dir) / "compact_tradeoff.csv")
    plot(rows, Path(out_dir) / "compact_tradeoff.png")
    _write_meta(Path(out_dir) / "compact_tradeoff.json", R)
    print(readme_table(rows))
    if readme is not None:
        write_readme(readme, rows)
    print(f"trade-off: {len(rows)} rows in {Path(out_dir) / 'compact_tradeoff.csv'} and .png "
          f"({time.perf_counter() - t0:.0f} s)")
    return rows
