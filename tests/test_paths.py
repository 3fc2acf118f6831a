"""Names that become paths (issue 15, item 1): the scene-file schema refuses hostile names, every
file name made from user text goes through harness.paths.safe_name, every write through
harness.paths.output_path (inside the output folder), two names that map to one file are refused.

The command-line rows (reproduce-paper on a scene named ``../ESCAPED_DIR``, duplicate names, a scene
named ``index.html``) are in the table of tests/test_bad_input.py."""
from __future__ import annotations

import os
import re

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from harness.paths import HASH_DIGITS, MAX_SAFE, check_distinct, output_path, relative_name, safe_name
from harness.report.report import REPORT_FILES
from prt.errors import InputError
from prt.scene.parse import parse_scene_text
from prt.scene.schema import MAX_NAME_LENGTH, name_problem
from tests.helpers import REPO, report_run

PAPER_TEXT = (REPO / "scenes" / "paper.toml").read_text()
SKY = "sky = { sun_elevation = 30.0, sun_azimuth = 60.0 }"
#: what a safe path component looks like
SAFE = re.compile(r"^[A-Za-z0-9_][A-Za-z0-9._-]*$")


def _toml_str(s: str) -> str:
    """A TOML basic string holding ``s`` exactly (control characters as \\uXXXX escapes)."""
    out = []
    for c in s:
        if c in '"\\':
            out.append("\\" + c)
        elif ord(c) < 0x20 or ord(c) == 0x7F:
            out.append(f"\\u{ord(c):04X}")
        else:
            out.append(c)
    return '"' + "".join(out) + '"'


def _scene(scene=None, obj=None, env=None, alt=None) -> str:
    """The paper scene with a hostile name in one place."""
    t = PAPER_TEXT
    if scene is not None:
        t = re.sub(r"^name = .*$", lambda m: f"name = {_toml_str(scene)}", t, count=1, flags=re.M)
    if obj is not None:
        t = t.replace('name = "sphere"', f"name = {_toml_str(obj)}")
    if env is not None:
        t = t.replace(SKY, f"{SKY}\nname = {_toml_str(env)}")
    if alt is not None:
        t += f"\n[[environment.alternates]]\n{SKY}\nname = {_toml_str(alt)}\n"
    return t


HOSTILE = {
    "parent": ("../../ESCAPED_DIR", "path separator"),
    "slash in html": ("x<script>alert(1)</script>", "path separator"),
    "backslash": ("..\\..\\ESCAPED", "path separator"),
    "absolute": ("/etc/cron.d/x", "path separator"),
    "dots": ("..", "'..'"),
    "dots inside": ("a..b", "'..'"),
    "dot": (".", "'..' or be '.'"),
    "nul": ("a\x00b", "control characters (found U+0000)"),
    "newline": ("a\nb", "control characters (found U+000A)"),
    "escape": ("a\x1b[31mred", "control characters (found U+001B)"),
    "delete": ("a\x7f", "control characters (found U+007F)"),
    "bidi override": ("gpj.\u202eexe", "control characters (found U+202E)"),
    "empty": ("", "must not be empty"),
    "blank": ("   ", "must not be empty"),
    "too long": ("x" * (MAX_NAME_LENGTH + 1), f"at most {MAX_NAME_LENGTH} characters"),
}


@pytest.mark.parametrize("case", sorted(HOSTILE))
@pytest.mark.parametrize("where, field", [("scene", "name"), ("obj", "object[1].name"),
                                          ("env", "environment.name"), ("alt", "environment.alternates[0].name")])
def test_schema_refuses_hostile_names_with_one_line(case, where, field):
    name, expected = HOSTILE[case]
    with pytest.raises(InputError) as e:
        parse_scene_text(_scene(**{where: name}), "x.toml")
    msg = str(e.value)
    assert msg.startswith(f"x.toml: {field}: "), msg
    assert expected in msg and "\n" not in msg and "\x00" not in msg and "\x1b" not in msg, msg


@pytest.mark.parametrize("name", ["bunny", "sky(sun_elevation=30, sun_azimuth=60)", "rooitou rotate_y=-30",
                                  "Ünïcödé 名前", "a.b", "x<script>alert(1)<\u2215script>", "-x", "CON"])
def test_schema_accepts_other_names(name):
    assert name_problem(name) is None
    assert parse_scene_text(_scene(scene=name, obj=name + "_o", env=name), "x.toml").name == name


def test_safe_name_leaves_safe_names_alone():
    for n in ("ground", "sphere", "default", "bunny_rooitou", "fig2-adaptive-paper", "reference.png",
              "plot_rmse_vs_vertices.png", "000_ground.ply", "a..b"):
        assert safe_name(n) == n


@pytest.mark.parametrize("name", ["../../ESCAPED_DIR", "x<script>alert(1)</script>", "..", ".", "", "/", "\\",
                                  "a\x00b", ".hidden", "-rf", "CON", "nul.txt", "x" * 300,
                                  "sky(sun_elevation=30, sun_azimuth=60)", "名前"])
def test_safe_name_of_anything_else_is_one_safe_component_with_a_hash(name):
    s = safe_name(name)
    assert SAFE.match(s), s
    assert s not in (".", "..") and len(s) <= MAX_SAFE
    assert s != name and re.search(rf"-[0-9a-f]{{{HASH_DIGITS}}}$", s), s


def test_safe_name_slug_reads_like_the_name():
    assert safe_name("sky(sun_elevation=30, sun_azimuth=60)").startswith("sky_sun_elevation_30_sun_azimuth_60-")
    assert safe_name("../../ESCAPED_DIR").startswith("ESCAPED_DIR-")


@settings(max_examples=300, deadline=None)
@given(st.text(max_size=80), st.text(max_size=80))
def test_safe_name_is_total_and_tells_unsafe_names_apart(a, b):
    sa, sb = safe_name(a), safe_name(b)
    assert SAFE.match(sa) and len(sa) <= MAX_SAFE
    if a != b and sa != a and sb != b:  # both hashed: distinct names, distinct hashes (8 hex digits)
        assert sa != sb


def test_output_path_stays_inside_root(tmp_path):
    root = tmp_path / "t1" / "t2" / "out"
    for hostile in ("../../ESCAPED_DIR", "/etc/passwd", "..", "a/../../b"):
        p = output_path(root, hostile, "reference.png")
        assert root.resolve() in p.resolve().parents
        assert len(p.relative_to(root).parts) == 2
    assert output_path(root, "default", "reference.png") == root / "default" / "reference.png"
    assert relative_name("x y", "reference.png") == f"{safe_name('x y')}/reference.png"


def test_output_path_refuses_a_link_that_leaves_root(tmp_path):
    root, elsewhere = tmp_path / "out", tmp_path / "elsewhere"
    root.mkdir()
    elsewhere.mkdir()
    (root / "scene").symlink_to(elsewhere)
    with pytest.raises(InputError, match="outside the output folder"):
        output_path(root, "scene", "reference.png")


def test_check_distinct():
    check_distinct([("a", "a.toml"), ("b", "b.toml"), ("a b", "c.toml")], reserved=("index.html",))
    hashed = safe_name("a b")
    cases = [([("twin", "a.toml"), ("twin", "b.toml")], "b.toml: scene name: 'twin' and 'twin' (a.toml)"),
             ([("Bunny", "a.toml"), ("bunny", "b.toml")], "'bunny' and 'Bunny' (a.toml)"),  # case-insensitive disks
             ([("a b", "a.toml"), (hashed, "b.toml")], f"map to the same output file {hashed!r}"),
             ([("index.html", "a.toml")], "'index.html' and 'index.html' (the report's own file)")]
    for named, expected in cases:
        with pytest.raises(InputError) as e:
            check_distinct(named, what="scene name", reserved=("metrics.csv", "claims.csv", "index.html"))
        assert expected in str(e.value) and "\n" not in str(e.value), str(e.value)


META = {"date": "today", "commit": "c", "machine": "m", "python": "3", "seconds": 1.0, "versions": {},
        "variant": "scalar_rgb", "config": {}}


def test_report_writes_every_scene_into_one_safe_folder_inside_out(tmp_path):
    """Old code: ``os.path.join(out, name)`` put ``../ESCAPED`` beside out and split a name with a slash
    into nested folders."""
    from harness.report.report import write_report

    out = tmp_path / "t1" / "t2" / "out"
    names = ["../../ESCAPED_DIR", "x<script>alert(1)</script>"]
    path = write_report(out, [report_run(n) for n in names], [], META)
    assert sorted(os.listdir(tmp_path)) == ["t1"] and sorted(os.listdir(tmp_path / "t1")) == ["t2"]
    assert sorted(os.listdir(out)) == sorted([*REPORT_FILES, *map(safe_name, names)])
    html = open(path).read()
    for n in names:
        assert sorted(os.listdir(out / safe_name(n))) == ["reference.exr", "reference.png"]
        assert f'src="{safe_name(n)}/reference.png"' in html


def test_report_refuses_two_scenes_with_one_folder_before_writing(tmp_path):
    from harness.report.report import write_report

    with pytest.raises(InputError, match="map to the same output file 'default'"):
        write_report(tmp_path / "out", [report_run("default"), report_run("default")], [], META)
    assert not (tmp_path / "out").exists()


def test_mitsuba_export_mesh_files_stay_in_meshes(tmp_path):
    from harness.mitsuba.export_xml import export_mitsuba_xml
    from prt.scene.model import default_scene

    s = default_scene(grid_vertices=3, width=8, height=8)
    s.objects[1].name = "../../../ESCAPED"
    export_mitsuba_xml(s, tmp_path / "xml", 4)
    assert sorted(os.listdir(tmp_path)) == ["xml"]
    assert sorted(os.listdir(tmp_path / "xml" / "meshes")) == ["000_ground.ply", f"001_{safe_name(s.objects[1].name)}.ply"]


def test_the_issue_case_writes_nothing_outside_out(tmp_path, monkeypatch, capsys):
    """Issue 15's case: ``name = "../../ESCAPED_DIR"`` with ``reproduce-paper --quick --out t1/t2/out``
    wrote its images into t1/ESCAPED_DIR; now one line, exit 2, nothing written at all."""
    from harness.cli import main

    (tmp_path / "esc.toml").write_text(_scene(scene="../../ESCAPED_DIR"))
    monkeypatch.chdir(tmp_path)
    rc = main(["reproduce-paper", "--quick", "--scene", "esc.toml", "--out", "t1/t2/out", "--experiments", "fig2",
               "--criteria", "paper", "--width", "16", "--R", "4", "--spp", "4", "--cache-dir", "cache"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "esc.toml: name: must not contain a path separator" in err[0], err
    assert sorted(os.listdir(tmp_path)) == ["esc.toml"]
