"""The quick reproduction of the built-in scene: CI thresholds (harness/experiments/thresholds.py) and the HTML
report in a real browser."""
import csv
import shutil
import subprocess
import sys

import pytest

from harness.experiments import thresholds as T
from helpers import REPO

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def quick_run(tmp_path_factory, mitsuba_variant):
    out = tmp_path_factory.mktemp("quick")
    p = subprocess.run([sys.executable, "-m", "harness.cli", "reproduce-paper", "--quick", "--scene", "default",
                        "--out", str(out), "--experiments", "fig2,fig3,sweep,mitsuba_time,relighting"],
                       capture_output=True, text=True, cwd=REPO, timeout=900)
    print(p.stdout[-4000:])
    assert p.returncode == 0, p.stderr[-3000:]
    with open(out / "metrics.csv") as f:
        rows = list(csv.DictReader(f))
    with open(out / "claims.csv") as f:
        claims = list(csv.DictReader(f))
    return out, rows, claims, p.stdout


def _num(r, k):
    return float(r[k])


def test_outputs_exist(quick_run):
    out, rows, claims, stdout = quick_run
    for f in ("metrics.csv", "claims.csv", "index.html", "default/reference.png", "default/fig2-uniform.png",
              "default/fig2-uniform_error.png", "default/fig2-uniform_wire.png", "default/plot_error_vs_time.png",
              "relighting.csv", "default/plot_relighting_mesh_rmse_vs_rotation.png"):
        assert (out / f).exists(), f
    assert {"fig2", "fig3", "sweep", "mitsuba_time", "relighting"} <= {r["experiment"] for r in rows}
    assert {c["holds"] for c in claims} <= {"yes", "no", "at floor", "reference not converged"} and len(claims) >= 6
    assert "wrote" in stdout
    html = (out / "index.html").read_text()  # the report names the family prior's own weight (Family.own_weight)
    assert "counts 1 + its own weight members (±45°/19: 1;" in html and "Family.own_weight" in html


def test_prt_agrees_with_mitsuba(quick_run):
    _, rows, _, _ = quick_run
    u = next(r for r in rows if r["experiment"] == "fig3" and r["method"] == "uniform")
    print(f"uniform 101x101 rel RMSE vs Mitsuba: {_num(u, 'rel_rmse'):.4f}")
    assert _num(u, "rel_rmse") <= T.MAX_REL_RMSE_UNIFORM_HQ


def test_best_adaptive_beats_uniform_at_1681(quick_run):
    _, rows, _, _ = quick_run
    fig2 = [r for r in rows if r["experiment"] == "fig2"]
    u = next(r for r in fig2 if r["method"] == "uniform")
    best = min((r for r in fig2 if r["method"] == "adaptive"), key=lambda r: _num(r, "mesh_rmse"))
    assert int(best["vertices"]) == int(u["vertices"]) == 1681
    ratio = _num(best, "mesh_rmse") / _num(u, "mesh_rmse")
    print(f"best criterion {best['criterion']}: mesh RMSE ratio {ratio:.3f}; vs Mitsuba {best['rmse']} vs {u['rmse']}")
    assert ratio <= T.MAX_BEST_ADAPTIVE_MESH_RATIO_1681
    if T.BEST_ADAPTIVE_BEATS_UNIFORM_VS_MITSUBA:
        assert _num(best, "rmse") < _num(u, "rmse")


def test_equal_quality_vertex_ratio(quick_run):
    _, rows, _, _ = quick_run
    fig3 = [r for r in rows if r["experiment"] == "fig3" and r["method"] == "adaptive"
            and r["setting"].endswith("equal quality (mesh error)")]
    assert fig3, "no adaptive mesh reached uniform 101x101's mesh error"
    best = min(fig3, key=lambda r: int(r["vertices"]))
    ratio = int(best["vertices"]) / 10201
    print(f"equal quality (mesh error): {best['criterion']} {best['vertices']} vertices = {ratio:.3f} of 10,201")
    assert ratio <= T.MAX_EQUAL_QUALITY_VERTEX_RATIO


def _chromium():
    for c in ("chromium", "chromium-browser", "google-chrome"):
        p = shutil.which(c)
        if p:
            return p
    return None


def test_report_in_headless_chromium(quick_run, tmp_path):
    """index.html opens from disk: every image loads, no console errors; a screenshot is saved."""
    exe = _chromium()
    if exe is None:
        pytest.skip("Chromium is not installed (scripts/setup.sh installs Debian's chromium where apt-get works)")
    try:
        from playwright.sync_api import sync_playwright
    except ImportError:
        pytest.skip("playwright (Python) is not installed")
    out = quick_run[0]
    errors = []
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=exe, args=["--no-sandbox", "--disable-gpu",
                                                               "--disable-background-networking"])
        page = browser.new_page(viewport={"width": 1400, "height": 1000})
        page.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
        page.on("pageerror", lambda e: errors.append(str(e)))
        page.goto((out / "index.html").as_uri())
        page.wait_for_load_state("load")
        broken = page.evaluate("Array.from(document.images).filter(i => !i.complete || i.naturalWidth === 0)"
                               ".map(i => i.getAttribute('src'))")
        n = page.evaluate("document.images.length")
        shot = out / "screenshot.png"
        page.screenshot(path=str(shot), full_page=False)
        browser.close()
    assert n >= 10
    assert broken == []
    assert errors == []
    assert shot.stat().st_size > 10_000
