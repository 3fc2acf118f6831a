"""The sweep file (docs/sweep.md): its bad-input rows, one line each, exit 2, nothing written; a tiny
grid run end to end gives one metrics.csv with a row block per cell."""
from __future__ import annotations

import csv
import os

import pytest

from harness.cli import main

#: (sweep file text, a piece of the one-line error): the rows of docs/sweep.md's bad-input table
BAD = [
    ('scenes = ["default"]\nscene = 1\n', "unknown key 'scene' (did you mean 'scenes'?"),
    ('scenes = ["default"\n', "TOML syntax error"),
    ("scenes = []\n", "scenes: List should have at least 1 item"),
    ('scenes = ["default"]\ncriteria = ["foo"]\n', "criteria: unknown criterion 'foo'"),
    ('scenes = ["default"]\nR = [12]\n', "R: each R must be a power of two >= 2, got 12"),
    ('scenes = ["default"]\nR = [8, 8]\n', "R: an R is listed twice"),
    ('scenes = ["default"]\nbudgets = [1]\n', "budgets[0]: must be greater than or equal to 2"),
    ('scenes = ["default"]\n[settings]\nexperiments = ["fig9"]\n', "settings.experiments: unknown experiment 'fig9'"),
    ('scenes = ["default"]\n[settings]\nk = 0\n', "settings.k: must be a positive integer or \"all\""),
    ('scenes = ["default"]\n[settings]\nwidth = 0\n', "settings.width: must be greater than or equal to 1"),
    ('scenes = ["nope.toml"]\n', "scenes[0]: "),
    ('scenes = ["default"]\n[[environments]]\nfile = "missing.exr"\n', "environments[0].file: environment file not found"),
    ('scenes = ["default"]\nown_environment = false\n', "own_environment: false needs at least one [[environments]]"),
]


@pytest.mark.parametrize("text,message", BAD, ids=[m[:28] for _, m in BAD])
def test_bad_sweep_file_is_one_line(tmp_path, capsys, text, message):
    spec = tmp_path / "s.toml"
    spec.write_text(text)
    out = tmp_path / "out"
    assert main(["sweep", os.fspath(spec), "--out", os.fspath(out), "--cache-dir", os.fspath(tmp_path / "c")]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and message in err and err.startswith(f"prt-harness sweep: error: {spec}")
    assert not out.exists()


def test_missing_sweep_file_and_bad_scheduler(tmp_path, capsys):
    assert main(["sweep", os.fspath(tmp_path / "none.toml")]) == 2
    assert "sweep file not found" in capsys.readouterr().err
    (tmp_path / "s.toml").write_text('scenes = ["default"]\n')
    assert main(["sweep", os.fspath(tmp_path / "s.toml"), "--scheduler", "local:0"]) == 2
    assert "--scheduler: local:N needs 1 <= N" in capsys.readouterr().err
    out = tmp_path / "r"
    assert main(["reproduce-paper", "--scene", "default", "--out", os.fspath(out), "--scheduler", "tcp:/x"]) == 2
    err = capsys.readouterr().err.strip()
    assert err == ("prt-harness reproduce-paper: error: --scheduler: expected 'in-process', 'local:N' or "
                   "'tcp://HOST:PORT', got 'tcp:/x'") and not out.exists()


@pytest.mark.mitsuba
def test_tiny_grid_one_report(tmp_path, mitsuba_variant):
    """default x (own sky, a second sky) x R 4: two cells, named scene-environment-R, in one metrics.csv."""
    spec = tmp_path / "grid.toml"
    spec.write_text('scenes = ["default"]\ncriteria = ["paper"]\nR = [4]\n'
                    '[[environments]]\nsky = { sun_elevation = 50.0, width = 64 }\nname = "high_sun"\n'
                    '[settings]\nquick = true\nwidth = 16\nspp = 4\nexperiments = ["fig2"]\n')
    out = tmp_path / "out"
    assert main(["sweep", os.fspath(spec), "--out", os.fspath(out), "--cache-dir", os.fspath(tmp_path / "c")]) == 0
    with open(out / "metrics.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    cells = sorted({r["scene"] for r in rows})
    assert len(cells) == 2 and "default-high_sun-R4" in cells
    assert {r["environment"] for r in rows if r["scene"] == "default-high_sun-R4"} == {"high_sun"}
    assert len(rows) == 4  # uniform and adaptive-paper per cell
    assert (out / "index.html").is_file() and (out / "claims.csv").is_file()
