"""Sparsification x stored format as a trade-off (issue 14): bytes per receiver vertex against the
relit error each adds, on every suite scene.

For each scene (``scenes/*.toml`` of the suite, :data:`prt.scene.assets.SUITE`) the float32 transfer
of every object is computed once at the default threshold (:data:`prt.transfer.matrix.DEFAULT_REL_THRESHOLD`,
the near-lossless reference); each row of the table re-sparsifies it at a threshold
(:func:`harness.experiments.datasize.resparsify`, exact for thresholds at or above the stored one) and
stores it in a format; its *added* error is the relative RMSE of the relit receiver (all lighting
terms, the scene's environment, albedo applied) against the reference's. Bytes are the stored
format's (:attr:`prt.transfer.Transfer.nbytes`).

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

COLUMNS = ["scene", "R", "storage", "rel_threshold", "vertices", "nnz_per_vertex", "kb_per_vertex",
           "added_rel_rmse"]

BEGIN, END = "<!-- compact:begin -->", "<!-- compact:end -->"


def _rel_rmse(a, b) -> float:
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    return float(np.sqrt(np.mean((a - b) ** 2) / max(np.mean(b ** 2), 1e-300)))


def scene_rows(name: str, scene, R: int, *, progress: bool = True) -> list:
    """The table's rows of one scene (dicts keyed by :data:`COLUMNS`)."""
    import scipy.sparse as sp

    from harness.experiments.datasize import resparsify
    from prt.config import PRTConfig
    from prt.pipeline import object_transfer
    from prt.relight.product import relight
    from prt.transfer.compact import CompactRows
    from prt.transfer.context import PrecomputeContext, occluders
    from prt.transfer.matrix import Transfer

    cfg = PRTConfig(R=R, storage="float32")
    i = scene.receiver_index()
    obj = scene.objects[i]
    ref = object_transfer(scene, i, cfg, caster=occluders(scene), progress=f"{name} transfer" if progress else False)
    L = PrecomputeContext.for_scene(scene, cfg).lighting(scene.environment, k="all").coeffs
    want = relight(ref, L, obj.albedo)
    rows = []
    for thr in THRESHOLDS:
        m = resparsify(ref.stored, thr) if thr > ref.rel_threshold else sp.csr_matrix(ref.stored)
        for storage in ("float32", "float16"):
            t = Transfer(CompactRows.from_csr(m) if storage == "float16" else m.astype(np.float32), R, thr)
            rows.append(dict(scene=name, R=R, storage=storage, rel_threshold=thr, vertices=t.n,
                             nnz_per_vertex=f"{t.nnz / max(t.n, 1):.1f}", kb_per_vertex=f"{t.nbytes / max(t.n, 1) / 1e3:.3f}",
                             added_rel_rmse=f"{_rel_rmse(relight(t, L, obj.albedo), want):.3e}"))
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
    """Bytes per vertex against added error, one line per scene and format, log-log."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from prt.io import atomic_path

    fig, ax = plt.subplots(figsize=(7, 4.5))
    scenes = list(dict.fromkeys(r["scene"] for r in rows))
    colors = dict(zip(scenes, plt.rcParams["axes.prop_cycle"].by_key()["color"]))
    for s in scenes:
        for storage, style in (("float32", "--"), ("float16", "-")):
            rr = [r for r in rows if r["scene"] == s and r["storage"] == storage]
            x = [max(float(r["added_rel_rmse"]), 1e-9) for r in rr]
            y = [float(r["kb_per_vertex"]) for r in rr]
            ax.plot(x, y, style, marker="o", ms=3, color=colors[s], label=f"{s} {storage}")
    ax.axvline(ERROR_FLOOR, color="k", lw=0.8, ls=":")
    ax.axhline(PAPER_KB_PER_VERTEX, color="k", lw=0.8, ls="-.")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("added relative RMSE of the relit receiver (all terms) vs float32 at 3e-5 (0 drawn at 1e-9)")
    ax.set_ylabel("stored KB per receiver vertex")
    ax.set_title("sparsification threshold x stored format (points: thresholds " + ", ".join(map(str, THRESHOLDS)) + ")",
                 fontsize=8)
    ax.legend(fontsize=6, ncol=2)
    fig.tight_layout()
    with atomic_path(path, suffix=".png") as tmp:
        fig.savefig(tmp, format="png", dpi=120)
    plt.close(fig)


def readme_table(rows) -> str:
    """Markdown: per scene and format, the fewest KB per vertex within the error floor (and at which
    threshold), and the default setting's figure (threshold 3e-5), from the CSV rows."""
    out = ["<!-- generated by `prt-harness bench --tradeoff --readme README.md` from compact_tradeoff.csv: "
           "do not edit by hand -->",
           "",
           f"| scene | R | format | KB/vertex at 3e-5 (added error) | fewest KB/vertex with added error <= "
           f"{ERROR_FLOOR:.1%} (threshold) | <= {PAPER_KB_PER_VERTEX} KB (paper) within the floor |",
           "|---|---|---|---|---|---|"]
    for s in dict.fromkeys(r["scene"] for r in rows):
        for storage in ("float32", "float16"):
            rr = [r for r in rows if r["scene"] == s and r["storage"] == storage]
            if not rr:
                continue
            d = min(rr, key=lambda r: float(r["rel_threshold"]))
            ok = [r for r in rr if float(r["added_rel_rmse"]) <= ERROR_FLOOR]
            best = min(ok, key=lambda r: float(r["kb_per_vertex"])) if ok else None
            b = (f"{float(best['kb_per_vertex']):.2f} ({float(best['rel_threshold']):g})" if best else "none")
            meets = "yes" if best and float(best["kb_per_vertex"]) <= PAPER_KB_PER_VERTEX else "no"
            out.append(f"| {s} | {d['R']} | {storage} | {float(d['kb_per_vertex']):.2f} "
                       f"({float(d['added_rel_rmse']):.1e}) | {b} | {meets} |")
    return "\n".join(out)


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
