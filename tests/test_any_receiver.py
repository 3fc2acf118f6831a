"""reproduce-paper on a scene whose refined object is a curved mesh from a file (issue 12, "any receiver"):
the receiver's own budget ladder, one row per evaluation, and Eq. 4's alpha experiment."""
from __future__ import annotations

import csv
import subprocess
import sys
from collections import Counter

import numpy as np
import pytest

from helpers import REPO

pytestmark = pytest.mark.slow

SCENE = """
name = "torus_file"
[environment]
sky = {{ sun_elevation = 35.0, sun_azimuth = 60.0 }}
[camera]
origin = [0.0, 0.9, 0.9]
target = [0.0, 0.05, 0.0]
fov = 45.0
[[object]]
name = "torus"
file = "{obj}"
place = "on_ground"
refine = true
[[object]]
name = "post"
box = {{ size = [0.08, 0.3, 0.08] }}
translate = [0.0, 0.15, 0.0]
"""


def _write_obj(path):
    """A 12 x 6 torus (72 vertices) as an OBJ file."""
    from prt.geometry.shapes import torus_mesh

    p, f, _ = torus_mesh(0.3, 0.1, 12, 6)
    with open(path, "w") as fh:
        fh.writelines(f"v {x:.9g} {y:.9g} {z:.9g}\n" for x, y, z in p)
        fh.writelines(f"f {a + 1} {b + 1} {c + 1}\n" for a, b, c in f)


@pytest.fixture(scope="module")
def torus_run(tmp_path_factory, mitsuba_variant):
    d = tmp_path_factory.mktemp("torus")
    _write_obj(d / "torus.obj")
    (d / "torus.toml").write_text(SCENE.format(obj=d / "torus.obj"))
    out = d / "out"
    p = subprocess.run([sys.executable, "-m", "harness.cli", "reproduce-paper", "--quick",
                        "--scene", str(d / "torus.toml"), "--out", str(out), "--width", "32", "--R", "4", "--spp", "16", "--cache-dir", str(d / "cache")],
                       capture_output=True, text=True, cwd=REPO, timeout=900)
    assert p.returncode == 0, p.stderr[-3000:]
    with open(out / "metrics.csv") as f:
        rows = list(csv.DictReader(f))
    with open(out / "claims.csv") as f:
        claims = list(csv.DictReader(f))
    return rows, claims, p.stdout + p.stderr


def test_file_mesh_receiver_uses_its_own_ladder(torus_run):
    """The old run asked for uniform 41 x 41 of the torus and failed ("vertices: uniform midpoint levels
    of 'torus' give 72, 288, 1152, ... got 1681"); its budgets are now its midpoint levels."""
    rows, claims, log = torus_run
    fig2 = [r for r in rows if r["experiment"] == "fig2"]
    assert {int(r["vertices"]) for r in fig2} == {288}  # level 1
    u3 = [r for r in rows if r["experiment"] == "fig3" and r["method"] == "uniform"]
    assert [int(r["vertices"]) for r in u3] == [1152]  # level 2
    search = [int(r["vertices"]) for r in rows if r["experiment"] == "fig3_search"]
    assert min(search) == 72 and max(search) == 1152  # from its base (level 0) to level 2
    assert sorted({int(r["vertices"]) for r in rows if r["experiment"] == "sweep" and r["method"] == "uniform"}) == \
        [72, 288, 1152]
    assert "uniform N x N meshes need a grid receiver" not in log
    assert claims and {c["holds"] for c in claims} <= {"yes", "no", "at floor", "reference not converged"}


def test_one_row_per_evaluation(torus_run):
    rows, _, _ = torus_run
    keys = Counter((r["scene"], r["experiment"], r["method"], r["criterion"], r["setting"], r["environment"])
                   for r in rows)
    assert max(keys.values()) == 1


def test_alpha_experiment_on_a_curved_receiver(torus_run):
    """Eq. 4's alpha in {0, 1, 4} at the equal-count budget, judged by mesh error and against Mitsuba;
    on a curved receiver the normal-angle term changes the mesh."""
    rows, _, _ = torus_run
    al = [r for r in rows if r["experiment"] == "alpha"]
    for c in ("paper", "lighting"):
        mine = {r["setting"]: r for r in al if r["criterion"] == c}
        assert set(mine) == {"alpha=0", "alpha=1", "alpha=4"}
        assert {int(r["vertices"]) for r in mine.values()} == {288}
        assert {float(r["alpha"]) for r in mine.values()} == {0.0, 1.0, 4.0}
        for r in mine.values():
            assert np.isfinite(float(r["mesh_rmse"])) and np.isfinite(float(r["rmse"]))
    # the weight acts: alpha = 4 does not give alpha = 0's mesh for every criterion
    assert any(float(r0["mesh_rmse"]) != float(r4["mesh_rmse"])
               for r0 in al if r0["setting"] == "alpha=0"
               for r4 in al if r4["setting"] == "alpha=4" and r4["criterion"] == r0["criterion"])
