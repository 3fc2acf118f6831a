"""The HTML report (harness/report): text from scene files and metadata is HTML-escaped in index.html."""
from __future__ import annotations



from harness.report.report import write_report
from tests.helpers import report_run

NAME = "x<script>alert(1)</script>"


def test_scene_names_and_metadata_are_escaped_in_index_html(tmp_path):
    meta = {"date": "today", "commit": "<b>c</b>", "machine": "m", "python": "3", "seconds": 1.0,
            "versions": {"numpy": "1"}, "variant": "scalar_rgb", "config": {"criteria": "a&b"}}
    path = write_report(tmp_path / "out", [report_run(NAME)], ["<i>skipped</i>"], meta)
    html = open(path).read()
    assert "<script>" not in html and "<b>" not in html and "<i>" not in html
    assert '<h2 id="x&lt;script&gt;alert(1)&lt;/script&gt;">Scene: x&lt;script&gt;alert(1)&lt;/script&gt;</h2>' in html
    assert "<code>&lt;b&gt;c&lt;/b&gt;</code>" in html and "<li>&lt;i&gt;skipped&lt;/i&gt;</li>" in html
    assert "a&amp;b" in html


#: claims rows in issue 12's layout (harness.experiments.claims.CLAIM_COLUMNS), one of each verdict
_CLAIMS = [
    {"scene": "sA", "claim": "adaptive better than uniform at 1,681 vertices", "criterion": "paper", "region": "near",
     "judged_by": "mesh error", "paper_value": "smoother", "measured_value": "mesh RMSE 0.078 vs 0.145",
     "decided_by": "mesh_rmse", "holds": "yes", "at_least_paper": "-", "matches_paper": "-"},
    {"scene": "sA", "claim": "adaptive better than uniform at 1,681 vertices", "criterion": "lighting",
     "region": "near", "judged_by": "mesh error", "paper_value": "smoother", "measured_value": "mesh RMSE 0.142 vs 0.114",
     "decided_by": "mesh_rmse", "holds": "no", "at_least_paper": "-", "matches_paper": "-"},
    {"scene": "sB", "claim": "adaptive better than uniform at 1,681 vertices", "criterion": "paper", "region": "near",
     "judged_by": "mesh error", "paper_value": "smoother", "measured_value": "both within 0.001 of the floor",
     "decided_by": "floor", "holds": "at floor", "at_least_paper": "-", "matches_paper": "-"},
    {"scene": "sB", "claim": "equal quality with about 20 % of the vertices", "criterion": "lighting",
     "region": "whole", "judged_by": "vs Mitsuba", "paper_value": "21.1 %", "measured_value": "noise 9.2 > 0.05",
     "decided_by": "reference noise", "holds": "reference not converged", "at_least_paper": "no",
     "matches_paper": "no"},
]


def test_claims_matrix_cells_and_classes():
    from harness.report.report import claims_matrix

    m = claims_matrix(_CLAIMS)
    assert m["criteria"] == ["paper", "lighting"]
    assert [(g["claim"], g["region"], g["judged_by"]) for g in m["groups"]] == [
        ("adaptive better than uniform at 1,681 vertices", "near", "mesh error"),
        ("equal quality with about 20 % of the vertices", "whole", "vs Mitsuba")]
    assert [r["scene"] for r in m["rows"]] == ["sA", "sB"]
    # cells: group-major, criterion-minor; None where the run has no such row
    a, b = (r["cells"] for r in m["rows"])
    assert [c and c["cls"] for c in a] == ["yes", "no", None, None]
    assert [c and c["cls"] for c in b] == ["floor", None, None, "noref"]
    assert a[0]["value"] == "mesh RMSE 0.078 vs 0.145" and a[0]["holds"] == "yes"
    assert "decided by mesh_rmse" in a[0]["title"] and b[3]["holds"] == "reference not converged"


def test_index_html_opens_with_the_matrix_and_a_legend(tmp_path, monkeypatch):
    import harness.experiments.claims as claims_mod

    runs = [report_run("sA"), report_run("sB")]
    runs[0].regions_note = "near: receiver points within one occluder height of the occluder's footprint"
    runs[1].budget_note = "equal count = midpoint level 1 (2,048 vertices)"
    monkeypatch.setattr(claims_mod, "claims", lambda run: [c for c in _CLAIMS if c["scene"] == run.scene.name])
    meta = {"date": "today", "commit": "c0ffee", "machine": "m, 2 cores", "python": "3", "seconds": 90.0,
            "versions": {"numpy": "1"}, "variant": "scalar_rgb", "config": {}}
    html = open(write_report(tmp_path / "out", runs, [], meta)).read()
    top = html[html.index('<table class="matrix">'):]
    assert top.index('<table class="matrix">') < top.index('<table class="claims">')  # the matrix first
    assert html.index('<table class="matrix">') < html.index('<h2 id="sA">')
    for cls, value in (("yes", "mesh RMSE 0.078 vs 0.145"), ("no", "mesh RMSE 0.142 vs 0.114"),
                       ("floor", "both within 0.001 of the floor"), ("noref", "noise 9.2 &gt; 0.05")):
        assert f'<td class="cell {cls}"' in html and value in html
    for cls in ("yes", "no", "floor", "noref"):  # the legend: four colours
        assert f'<span class="{cls}">' in html
    # the full table below it has issue 12's columns
    assert all(f'<th class="l">{c}</th>' in html for c in ("region", "judged_by", "decided_by", "at_least_paper",
                                                           "matches_paper"))
    assert "one occluder height" in html and "midpoint level 1 (2,048 vertices)" in html
    # the generated verdict and the run's metadata beside the CSVs
    verdict = (tmp_path / "out" / "verdict.md").read_text()
    assert "Of the 4 claim rows" in verdict and "1.5 min on 2 cores" in verdict
    assert (tmp_path / "out" / "run.json").exists()


def test_matrix_cells_show_the_head_of_the_value():
    """A matrix cell shows the measured value's first clause (the whole value is its tooltip and is in
    the claims table), so the matrix reads at a glance."""
    from harness.report.report import MATRIX_VALUE_CHARS, claims_matrix, short_value

    v = "RMSE 0.1001 vs 0.0959; SSIM 0.928 vs 0.9382 (receiver RMSE 0.1053 vs 0.1006)"
    assert short_value(v) == "RMSE 0.1001 vs 0.0959"
    assert short_value("x" * 200) == "x" * (MATRIX_VALUE_CHARS - 1) + "\u2026"
    m = claims_matrix([{"scene": "s", "claim": "c", "criterion": "paper", "holds": "yes", "measured_value": v}])
    cell = m["rows"][0]["cells"][0]
    assert cell["short"] == "RMSE 0.1001 vs 0.0959" and v in cell["title"] and cell["value"] == v


def test_the_stored_format_trade_off_shows_when_written_beside_the_report(tmp_path):
    """index.html embeds compact_tradeoff.png and links its CSV, with the commit they were measured at, when
    `bench --tradeoff --out` wrote them into the report's folder for this file format, and has no such
    section otherwise."""
    meta = {"date": "today", "commit": "c", "machine": "m", "python": "3", "seconds": 1.0,
            "versions": {"numpy": "1"}, "variant": "scalar_rgb", "config": {}}
    out = tmp_path / "out"
    html = open(write_report(out, [report_run("s")], [], meta)).read()
    assert 'id="storage"' not in html
    import json

    from prt.transfer.matrix import FILE_VERSION

    (out / "compact_tradeoff.png").write_bytes(b"png")
    (out / "compact_tradeoff.csv").write_text("scene\n")
    (out / "compact_tradeoff.json").write_text(json.dumps({"commit": "abc1234", "file_version": FILE_VERSION - 1}))
    html = open(write_report(out, [report_run("s")], [], meta)).read()
    assert 'id="storage"' not in html  # measured for another file format: stale, not shown
    (out / "compact_tradeoff.json").write_text(json.dumps({"commit": "abc1234", "file_version": FILE_VERSION}))
    html = open(write_report(out, [report_run("s")], [], meta)).read()
    assert 'id="storage"' in html and '<img src="compact_tradeoff.png"' in html
    assert '<a href="compact_tradeoff.csv">' in html and "<code>abc1234</code>" in html
