"""The live viewer (issue 17): the export read back reproduces prt's relighting; the page in headless
Chromium (software WebGL) loads cleanly, draws, moves the shadow with the slider, matches
``prt-harness render`` and prints its relight time.

Tiny settings throughout (R = 8, 25 x 25 receiver, 8 rotations, a 96 x 96 panel) so the whole file runs in
well under a minute; the goal figures at R = 32 come from ``prt-harness viewer default --vertices 10201
--criteria none --check`` (docs/viewer-format.md).
"""
from __future__ import annotations

import dataclasses
import os

import numpy as np
import pytest

from harness.viewer.export import ViewerConfig, build_viewer, read_export, relit_colors, ring_degrees
from prt.scene.model import rotated
from prt.config import PRTConfig
from prt.scene.model import default_scene

#: the export stores the transfer as float16: each value is rounded to within its unit roundoff 2^-11
#: (11 significant bits), so a relit colour is off by at most 2^-11 * sum_j |T_j| |L_j| (times albedo)
FLOAT16_UNIT_ROUNDOFF = 2.0 ** -11

#: prt's relight accumulates in float32/float64 and returns float32: its own rounding, relative to the
#: largest colour (float32 epsilon 1.2e-7 times a few hundred terms)
PRT_RELIGHT_REL = 1e-5

PRT = PRTConfig(R=8, env_supersample=1)
VCFG = ViewerConfig(vertices=625, rotations=8, error_every=4, error_width=24)
WIDTH = 96


@pytest.fixture(scope="module")
def export(tmp_path_factory):
    out = tmp_path_factory.mktemp("viewer")
    scene = default_scene(width=WIDTH, height=WIDTH)
    man = build_viewer(scene, out, VCFG, prt_cfg=PRT)
    return scene, out, man


def test_export_reads_back_and_relights_as_prt(export):
    from prt.lighting.coefficients import lighting
    from prt.pipeline import object_transfer
    from prt.refine.adaptive import refine_scene
    from prt.refine.config import RefineConfig
    from prt.relight.product import relight
    from prt.transfer.context import occluders

    scene, out, man = export
    data = read_export(out)
    # the files: every panel's mesh and the shared sphere, the ring of lighting, the stated size
    assert len(data["panels"]) == 3 and [p["method"] for p in data["panels"]] == ["uniform", "adaptive", "adaptive"]
    assert man["bytes_total"] == sum(os.path.getsize(out / f) for f in os.listdir(out)
                                     if f.endswith((".glb", ".f16", ".f32")))
    kept = np.stack([lighting(rotated(scene.environment, d), PRT.R, PRT.k, weighting=PRT.weighting,
                              supersample=PRT.env_supersample).kept for d in ring_degrees(VCFG.rotations)])
    cols = np.flatnonzero(np.any(kept != 0, axis=(0, 2)))
    assert data["columns"] == cols.tolist()  # the union of the ring's top-k sets, ascending
    light = data["environments"][0]["lighting"]
    assert light.shape == (VCFG.rotations, len(cols), 3)
    assert np.array_equal(light, kept[:, cols].astype(np.float32))  # each rotation's own terms, the others zero
    assert all((np.any(light[r] != 0, axis=1)).sum() <= PRT.k for r in range(VCFG.rotations))

    # the same uniform mesh and sphere as prt computes them; the relit colours within float16's bound
    rr = refine_scene(scene, RefineConfig(method="uniform", vertices=625), PRT)
    sphere_T = object_transfer(rr.scene, 1, PRT, caster=occluders(rr.scene))
    rec, sph = data["panels"][0]["receiver"], data["objects"][0]
    for obj, mine, T in ((rr.scene.objects[0], rec, rr.transfer), (rr.scene.objects[1], sph, sphere_T)):
        assert np.array_equal(mine["positions"], obj.positions.astype(np.float32))
        assert np.array_equal(mine["faces"], obj.faces)
        np.testing.assert_allclose(mine["normals"], obj.normals, atol=1e-6)
        absT = abs(T.matrix)
        for r in (0, VCFG.rotations // 2):
            want = relight(T, kept[r], obj.albedo).astype(np.float64)
            got = relit_colors(mine, light, r)
            bound = FLOAT16_UNIT_ROUNDOFF * (absT @ np.abs(kept[r])) * obj.albedo + PRT_RELIGHT_REL * np.abs(want).max()
            assert np.all(np.abs(got - want) <= bound), float(np.abs(got - want).max())
    # the adaptive meshes: the stated count, faces in range
    for p in data["panels"][1:]:
        r = p["receiver"]
        assert len(r["positions"]) == r["vertices"] == 625 and r["faces"].max() < 625
    # the mesh-error curve: finite, one value per plotted rotation and panel
    err = np.array([p["mesh_rel_rmse"][0] for p in man["panels"]], dtype=float)
    assert err.shape == (3, len(man["mesh_error"]["rotations"])) and np.all(np.isfinite(err)) and np.all(err > 0)


def test_viewer_bad_options_write_nothing(tmp_path, capsys):
    from harness.cli import main

    out = tmp_path / "v"
    assert main(["viewer", "default", "--out", os.fspath(out), "--criteria", "paper,bogus"]) == 2
    assert "--criteria" in capsys.readouterr().err
    assert main(["viewer", "default", "--out", os.fspath(out), "--rotations", "0"]) == 2
    assert not out.exists()


def test_over_the_cap_refuses_before_writing(tmp_path):
    from prt.errors import InputError

    scene = default_scene(width=16, height=16)
    with pytest.raises(InputError, match="over the cap"):
        build_viewer(scene, tmp_path / "v", dataclasses.replace(VCFG, criteria="none", rotations=2, max_mb=0.01), prt_cfg=PRT)
    assert not (tmp_path / "v").exists()


def test_page_in_headless_chromium(export, capsys):
    from harness.viewer.browser import find_chromium
    from harness.viewer.check import check_viewer, format_check

    if find_chromium() is None:
        pytest.skip("no chromium on PATH (scripts/setup.sh installs it): the browser checks need it")
    scene, out, man = export
    res = check_viewer(out, scene, PRT, screenshot=out / "screenshot.png", bench_vertices=10_201, iterations=20)
    with capsys.disabled():
        print("\n" + format_check(res))
    assert res["ready"] and not res["console_errors"], res["console_errors"]
    assert res["checks"]["canvas not blank"]
    assert res["checks"]["slider moves the shadow"], (res["moved_fraction"], res["still_fraction"])
    assert res["checks"]["page colours = export"], res["page_color_rel"]
    assert res["checks"]["rel RMSE vs render <= 2%"], res["rel_rmse"]
    assert res["bench"]["ms"] > 0 and all(r["ms"] > 0 for r in res["relight"])
    assert (out / "screenshot.png").stat().st_size > 1000


def test_report_links_the_viewer_only_where_it_was_built(tmp_path):
    from harness.report.report import write_report
    from tests.helpers import report_run

    meta = {"date": "today", "commit": "c", "machine": "m", "python": "3", "seconds": 1.0, "versions": {},
            "variant": "scalar_rgb", "config": {}}
    with_viewer, without = report_run("sA"), report_run("sB")
    with_viewer.viewer = {"href": "sA/viewer/index.html", "mb": 1.5, "seconds": 12.0, "screenshot": None}
    html = open(write_report(tmp_path / "out", [with_viewer, without], [], meta)).read()
    assert html.count("Live viewer</a>") == 1 and '<a href="sA/viewer/index.html">' in html


def test_reproduce_viewer_refuses_the_published_report(capsys):
    from harness.cli import main
    from harness.viewer.reproduce import PUBLISHED, check_viewer_out
    from prt.errors import InputError

    with pytest.raises(InputError, match="published"):
        check_viewer_out(PUBLISHED / "default")
    check_viewer_out(PUBLISHED.parent / "latest")  # elsewhere: fine
    before = set(os.listdir(PUBLISHED)) if PUBLISHED.exists() else set()
    assert main(["reproduce-paper", "--quick", "--scene", "default", "--out", os.fspath(PUBLISHED / "v"),
                 "--viewer"]) == 2
    assert "--viewer" in capsys.readouterr().err
    assert (set(os.listdir(PUBLISHED)) if PUBLISHED.exists() else set()) == before


def test_viewer_options_mean_what_they_mean_elsewhere(tmp_path, capsys):
    """--vertices is a count and --side a grid side, as in render and compare (issue 12's one meaning)."""
    from harness.cli import build_parser, main

    p = build_parser()
    assert (p.parse_args(["viewer", "default", "--side", "21"]).side,
            p.parse_args(["viewer", "default", "--vertices", "441"]).vertices) == (21, 441)
    out = tmp_path / "v"
    assert main(["viewer", "default", "--out", os.fspath(out), "--vertices", "41"]) == 2
    assert "--side 41" in capsys.readouterr().err
    assert not out.exists()


def test_viewer_has_help():
    import subprocess
    import sys

    from tests.conftest import REPO

    p = subprocess.run([sys.executable, "-m", "harness.cli", "viewer", "--help"], capture_output=True, text=True,
                       cwd=REPO, timeout=120)
    assert p.returncode == 0 and "usage: prt-harness viewer" in p.stdout and "--criteria" in p.stdout


def test_environments_that_do_not_fit_are_left_out_by_name():
    from types import SimpleNamespace

    from harness.viewer.export import data_bytes, fit_environments
    from prt.errors import InputError

    M, ring = 48, 2
    kept = []
    for e in range(3):  # disjoint columns: 4 each
        k = np.zeros((ring, M, 3))
        k[:, 4 * e:4 * e + 4] = 1.0
        kept.append(k)
    envs = [SimpleNamespace(name=f"e{e}") for e in range(3)]
    two = data_bytes(8, 2, rows=10, fixed_bytes=100, rotations=ring)
    assert two == 100 + 2 * 8 * 10 + 12 * ring * 8 * 2
    got, ks, left = fit_environments(envs, kept, rows=10, fixed_bytes=100, cap_bytes=two)
    assert [e.name for e in got] == ["e0", "e1"] and left == ["e2"] and len(ks) == 2
    assert fit_environments(envs, kept, rows=10, fixed_bytes=100, cap_bytes=1e9)[2] == []
    with pytest.raises(InputError, match="over the cap"):
        fit_environments(envs, kept, rows=10, fixed_bytes=100, cap_bytes=50)
