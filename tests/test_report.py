"""The HTML report (harness/report): text from scene files and metadata is HTML-escaped in index.html."""
from __future__ import annotations

from types import SimpleNamespace

import numpy as np

from harness.report.report import write_report
from prt.scene.model import default_scene

NAME = "x<script>alert(1)</script>"


def _run(name):
    """A finished run without Mitsuba: a reference image, no experiment rows (what write_report reads)."""
    scene = default_scene(grid_vertices=3, width=8, height=8)
    scene.name = name
    ref = SimpleNamespace(image=np.full((8, 8, 3), 0.5, np.float32), mask=np.ones((8, 8), bool), spp=4,
                          variant="scalar_rgb", seconds=0.5)
    return SimpleNamespace(scene=scene, rows=[], images={}, cfg=SimpleNamespace(no_exr=True), skipped=[],
                           work={"rays": 0, "variants": 0, "references": 0}, reference=lambda: (ref, 0.01))


def test_scene_names_and_metadata_are_escaped_in_index_html(tmp_path):
    meta = {"date": "today", "commit": "<b>c</b>", "machine": "m", "python": "3", "seconds": 1.0,
            "versions": {"numpy": "1"}, "variant": "scalar_rgb", "config": {"criteria": "a&b"}}
    path = write_report(tmp_path / "out", [_run(NAME)], ["<i>skipped</i>"], meta)
    html = open(path).read()
    assert "<script>" not in html and "<b>" not in html and "<i>" not in html
    assert '<h2 id="x&lt;script&gt;alert(1)&lt;/script&gt;">Scene: x&lt;script&gt;alert(1)&lt;/script&gt;</h2>' in html
    assert "<code>&lt;b&gt;c&lt;/b&gt;</code>" in html and "<li>&lt;i&gt;skipped&lt;/i&gt;</li>" in html
    assert "a&amp;b" in html
