"""Bad input through the command line: every case exits 2 with exactly one line on stderr that names
the option, file or field, no traceback, no output directory, and the cache tree (``.cache`` in the
working directory, hashed before and after) left as it was.

tests/test_scenefile.py covers the scene-file table (syntax, keys, types, assets, corrupt meshes and
images) at the loader; here each kind of input goes through each command that takes it.

========================  ==================================================  ==============================
command                   input                                               message names
========================  ==================================================  ==============================
(any)                     unparsable option value (--width abc), a value      ``argument --width: invalid
                          not among a Literal field's choices (--weighting    int value``, ``argument
                          / --method / --criterion foo), unknown option       --method: invalid choice``
                          (bench --foo)                                       (argparse, 1 line)
render                    --width 0 / -5 / 100000, --height 0                 ``--width``, ``--height``
render                    --R 12, --R 0                                       ``--R: must be a power of two``
render                    --k -3, --rel-threshold -1,                         the option
                          --spp-side 0, --env-supersample 0
render                    --threshold -1 /                                    ``threshold``, ``vertices``,
                          nan, --vertices 0, budget below the base mesh,
                          --alpha -1 / nan, --growth 0, --max-vertices 0,     ``alpha``, ``growth``,
                          uniform count not a square                          ``--max-vertices``
render                    missing scene file, corrupt EXR / HDR, NaN or       the file and the field
                          negative pixels, corrupt or empty mesh
reference                 --spp 0, --width 0                                  the option
compare                   --k -1, --width 0, camera that sees no geometry     the option / ``camera``
compare                   --vertices 41 (the old spelling of --side 41),      ``--vertices is a vertex count
                          --side with --vertices, --side 1, --side or a       now; ... use --side 41``,
                          count no midpoint level has on a mesh receiver,     ``--side``, ``--vertices``,
                          --max-spp below --spp                               ``--max-spp``
render                    --side with --vertices, --side on a mesh receiver   ``--side``
reference                 --max-noise 0                                       ``--max-noise``
reproduce-paper           --width 0 / 100000, --R 12, --spp 0, --k -1,        the option
                          --alpha nan, --criteria foo, --experiments foo,
                          --sweep-sides abc / 1, --spp-sweep 0,
                          --cache-dir naming a file, --readme without the
                          verdict markers or absent
reproduce-paper           camera looking at nothing, camera inside the        ``camera: sees no geometry``,
                          sphere                                              ``camera: ... sees only the
                                                                              back``
reproduce-paper           corrupt EXR, NaN pixel, corrupt mesh, missing       the file and the field
                          scene
(every scene command)     a scene, object or environment name with a path     ``name: must not contain a
                          separator, ``..``, NUL or another control           path separator`` / ``'..'`` /
                          character (``name = "../ESCAPED_DIR"``)             ``control characters``
reproduce-paper           two scenes whose names map to one output folder     ``map to the same output
                          (same name twice, ``--scene default`` twice), a     file``
                          scene named like the report's own files
                          (``index.html``)
(every scene command)     --max-memory abc / 0                                ``--max-memory: expected a
                                                                              size``
render                    --method uniform --vertices 4000000 (the issue's    ``needs about N GiB of memory,
                          case), --R 1024, 8192 x 8192 x 16^2 samples,        more than M GiB available
                          a sky too large for --max-memory, 33 skies          (...)``, the part, the flag
compare                   --side 2000 (4 M), before the reference is          to lower and ``--max-memory``
                          rendered and cached
reference                 8192 x 8192 with --max-memory 1G
reproduce-paper           --sweep-sides 2001, --max-memory 1M
========================  ==================================================  ==============================

Decision: ``render`` of a camera that sees no geometry is valid (the image is the environment);
``compare`` and ``reproduce-paper`` reject it, since every metric would be over no pixels.
"""
from __future__ import annotations

import hashlib
import os
import subprocess
import sys

import numpy as np
import pytest

from tests.helpers import REPO

PAPER_TEXT = (REPO / "scenes" / "paper.toml").read_text()
SPHERE = "icosphere = { radius = 0.3, subdivisions = 3 }"
SKY = "sky = { sun_elevation = 30.0, sun_azimuth = 60.0 }"
#: small settings so a case that wrongly runs finishes quickly instead of hanging the suite
R = ["--R", "4", "--width", "8"]
TINY = ["--experiments", "fig2", "--criteria", "paper", "--width", "16", "--R", "4", "--spp", "4"]


def _tree_hash(root) -> str:
    h = hashlib.sha256()
    for dirpath, dirnames, files in sorted(os.walk(root)):
        dirnames.sort()
        for f in sorted(files):
            p = os.path.join(dirpath, f)
            h.update(os.path.relpath(p, root).encode())
            with open(p, "rb") as fh:
                h.update(fh.read())
    return h.hexdigest()


def _named(name: str) -> str:
    """The paper scene under another top-level name."""
    return PAPER_TEXT.replace('name = "paper"', f'name = "{name}"', 1)


def _files(tmp):
    """Bad input files in ``tmp``: scenes that use them."""
    from prt.lighting.envmap import write_exr

    (tmp / "corrupt.exr").write_bytes(b"\x76\x2f\x31\x01" + bytes(500))
    (tmp / "corrupt.hdr").write_bytes(b"#?RADIANCE\ngarbage")
    img = np.ones((8, 16, 3), np.float32)
    img[3, 4, 1] = np.nan
    write_exr(tmp / "nan.exr", img)
    img[3, 4, 1] = -1.0
    write_exr(tmp / "negative.exr", img)
    img[3, 4, 1] = np.inf
    write_exr(tmp / "inf.exr", img)
    (tmp / "garbage.ply").write_bytes(bytes(range(256)) * 8)
    (tmp / "empty.obj").write_bytes(b"")
    scenes = {
        "env_corrupt_exr": PAPER_TEXT.replace(SKY, 'file = "corrupt.exr"'),
        "env_corrupt_hdr": PAPER_TEXT.replace(SKY, 'file = "corrupt.hdr"'),
        "env_nan": PAPER_TEXT.replace(SKY, 'file = "nan.exr"'),
        "env_negative": PAPER_TEXT.replace(SKY, 'file = "negative.exr"'),
        "env_inf": PAPER_TEXT.replace(SKY, 'file = "inf.exr"'),
        "mesh_corrupt": PAPER_TEXT.replace(SPHERE, 'file = "garbage.ply"'),
        "mesh_empty": PAPER_TEXT.replace(SPHERE, 'file = "empty.obj"'),
        "look_at_nothing": PAPER_TEXT.replace("target = [0.0, 0.0, 0.0]", "target = [0.0, 2.2, 10.0]"),
        "inside_sphere": PAPER_TEXT.replace("origin = [0.0, 2.2, 2.6]", "origin = [0.0, 0.32, 0.0]")
                                   .replace("target = [0.0, 0.0, 0.0]", "target = [0.0, 0.32, 1.0]"),
        "sphere_receiver": PAPER_TEXT.replace("refine = true\n", "").replace(SPHERE, SPHERE + "\nrefine = true"),
        # names that would become paths outside --out (issue 15)
        "name_escape": _named("../ESCAPED_DIR"),
        "name_object_nul": PAPER_TEXT.replace('name = "sphere"', 'name = "a\\u0000b"'),
        "name_env_newline": PAPER_TEXT.replace(SKY, f'{SKY}\nname = "sky\\nrm -rf"'),
        "twin_a": _named("twin"),
        "twin_b": _named("twin"),
        "name_index": _named("index.html"),
        # environments too large for the memory (issue 15)
        "sky_huge": PAPER_TEXT.replace(SKY, "sky = { width = 8192, supersample = 64 }"),
        # values whose lighting or rotation would overflow or lose every digit (a hostile-input audit)
        "sky_radiance_huge": PAPER_TEXT.replace(SKY, "sky = { width = 64, sky_radiance = [1e300, 1.0, 1.0] }"),
        "rotate_y_huge": PAPER_TEXT.replace("rotate_y = 0.0", "rotate_y = 1e18", 1),
        "skies_33": PAPER_TEXT + "".join("\n[[environment.alternates]]\nsky = { width = 4096 }\n" for _ in range(32)),
    }
    for k, v in scenes.items():
        (tmp / f"{k}.toml").write_text(v)


#: (argv with {tmp} for the scene folder, substring of the one stderr line)
CASES = {
    "render width 0": (["render", "default", "--width", "0", "--R", "4"], "--width: must be an integer in [1, 8192]"),
    "render width negative": (["render", "default", "--width", "-5", "--R", "4"], "--width: must be an integer"),
    "render width huge": (["render", "default", "--width", "100000", "--R", "4"], "--width: must be an integer"),
    "render height 0": (["render", "default", "--height", "0", *R], "--height: must be an integer"),
    "render width text": (["render", "default", "--width", "abc"], "argument --width: invalid int value: 'abc'"),
    "render R 12": (["render", "default", "--R", "12", "--width", "8"], "--R: must be a power of two"),
    "render R 0": (["render", "default", "--R", "0", "--width", "8"], "--R: must be a power of two"),
    "render k negative": (["render", "default", "--k", "-3", *R], "--k: expected a count >= 0 or 'all'"),
    "render k text": (["render", "default", "--k", "lots", *R], "argument --k: invalid"),
    "render weighting": (["render", "default", "--weighting", "foo", *R], "argument --weighting: invalid choice: 'foo'"),
    "render rel threshold": (["render", "default", "--rel-threshold", "-1", *R], "--rel-threshold: must be"),
    "render spp side 0": (["render", "default", "--spp-side", "0", *R], "--spp-side: must be >= 1"),
    "render env supersample 0": (["render", "default", "--env-supersample", "0", *R], "--env-supersample: must"),
    "render method": (["render", "default", "--method", "foo", *R], "argument --method: invalid choice: 'foo'"),
    "render criterion": (["render", "default", "--criterion", "foo", "--vertices", "500", *R],
                         "argument --criterion: invalid choice: 'foo'"),
    "render threshold negative": (["render", "default", "--threshold", "-1", *R], "threshold: must be a finite"),
    "render threshold nan": (["render", "default", "--threshold", "nan", *R], "threshold: must be a finite"),
    "render vertices 0": (["render", "default", "--vertices", "0", *R], "vertices: must be a positive count"),
    "render budget below base": (["render", "default", "--vertices", "50", *R], "is below the base mesh's"),
    "render alpha negative": (["render", "default", "--vertices", "500", "--alpha", "-1", *R], "alpha: must be"),
    "render alpha nan": (["render", "default", "--vertices", "500", "--alpha", "nan", *R], "alpha: must be"),
    "render growth 0": (["render", "default", "--vertices", "500", "--growth", "0", *R], "growth: must be > 0"),
    "render max vertices 0": (["render", "default", "--threshold", "0.1", "--max-vertices", "0", *R],
                              "--max-vertices"),
    "render uniform not square": (["render", "default", "--method", "uniform", "--vertices", "50", *R],
                                  "needs a square count"),
    "render scene missing": (["render", "{tmp}/absent.toml", *R], "absent.toml: scene file not found"),
    "render env corrupt exr": (["render", "{tmp}/env_corrupt_exr.toml", *R], "environment.file: "),
    "render env corrupt hdr": (["render", "{tmp}/env_corrupt_hdr.toml", *R], "environment.file: "),
    "render env nan": (["render", "{tmp}/env_nan.toml", *R], "nan.exr: "),
    "render sky radiance huge": (["render", "{tmp}/sky_radiance_huge.toml", *R],
                                 "environment.sky.sky_radiance: expected 3 finite numbers in [0, 1e+12]"),
    "render rotate_y huge": (["render", "{tmp}/rotate_y_huge.toml", *R], "environment.rotate_y: "),
    "viewer rotations huge": (["viewer", "default", "--rotations", "100000000", *R],
                              "--rotations: must be an integer in 1 .. 720, got 100000000"),
    "render env inf": (["render", "{tmp}/env_inf.toml", *R], "inf.exr: "),
    "render env negative": (["render", "{tmp}/env_negative.toml", *R], "negative.exr: "),
    "render mesh corrupt": (["render", "{tmp}/mesh_corrupt.toml", *R], "object[1].file: "),
    "render mesh empty": (["render", "{tmp}/mesh_empty.toml", *R], "has no triangle faces"),
    "reference spp 0": (["reference", "default", "--spp", "0", "--width", "8"], "--spp: must be a whole number of samples in 1 .."),
    "reference spp above uint32": (["reference", "default", "--spp", "100000000000", "--max-spp", "100000000000",
                                    "--width", "8"], "--spp: must be a whole number of samples in 1 .. 4294967295"),
    "reference seed negative": (["reference", "default", "--seed", "-1", "--width", "8"],
                                "--seed: must be a whole number in 0 .. 2147483647, got -1"),
    "render seed negative": (["render", "default", "--seed", "-1", *R], "--seed: must be a whole number in 0 .."),
    "reference cache is a file": (["reference", "default", "--cache", "{tmp}/nan.exr", "--width", "8"],
                                  "nan.exr exists and is not a folder"),
    "reference width 0": (["reference", "default", "--width", "0"], "--width: must be an integer"),
    "compare spp above uint32": (["compare", "default", "--spp", "100000000000", "--max-spp", "100000000000",
                                  "--width", "8", "--R", "4"], "--spp: must be a whole number of samples in 1 .."),
    "compare k negative": (["compare", "default", "--k", "-1", "--width", "8", "--R", "4"], "--k: expected a count >= 0 or 'all'"),
    "compare width 0": (["compare", "default", "--width", "0"], "--width: must be an integer"),
    "compare old vertices spelling": (["compare", "default", "--vertices", "41", "--width", "8", "--R", "4"],
                                      "--vertices is a vertex count now; for a 41 x 41 grid use --side 41"),
    "compare side and vertices": (["compare", "default", "--side", "41", "--vertices", "1681", "--width", "8",
                                   "--R", "4"], "--side and --vertices: give one"),
    "compare side 1": (["compare", "default", "--side", "1", "--width", "8", "--R", "4"], "--side: need at least 2"),
    "compare side of a mesh receiver": (["compare", "{tmp}/sphere_receiver.toml", "--side", "41", "--width", "8",
                                         "--R", "4"], "--side: receiver 'sphere' is a mesh, not a grid"),
    "compare vertices of a mesh receiver": (["compare", "{tmp}/sphere_receiver.toml", "--vertices", "41",
                                             "--width", "8", "--R", "4"],
                                            "--vertices: uniform midpoint levels of 'sphere' give 642, 2562"),
    "compare max spp below spp": (["compare", "default", "--spp", "64", "--max-spp", "32", "--width", "8", "--R", "4"],
                                  "--max-spp: must be >="),
    "render side and vertices": (["render", "default", "--side", "21", "--vertices", "441", *R],
                                 "--side and --vertices: give one"),
    "render side of a mesh receiver": (["render", "{tmp}/sphere_receiver.toml", "--side", "21", *R],
                                       "--side: receiver 'sphere' is a mesh, not a grid"),
    "reference max noise 0": (["reference", "default", "--max-noise", "0", "--width", "8"], "--max-noise: must be"),
    "compare looks at nothing": (["compare", "{tmp}/look_at_nothing.toml", "--width", "8", "--R", "4"],
                                 "camera: sees no geometry"),
    "reproduce width 0": (["reproduce-paper", "--scene", "default", "--width", "0"], "--width: must be"),
    "reproduce width huge": (["reproduce-paper", "--scene", "default", "--width", "100000"], "--width: must be"),
    "reproduce R 12": (["reproduce-paper", "--scene", "default", "--R", "12"], "--R: must be a power of two"),
    "reproduce spp 0": (["reproduce-paper", "--scene", "default", "--spp", "0"], "--spp: must be a whole number of samples"),
    "reproduce seed above uint32": (["reproduce-paper", "--scene", "default", "--seed", "99999999999"],
                                    "--seed: must be a whole number in 0 .. 2147483647"),
    "reproduce k 0": (["reproduce-paper", "--scene", "default", "--k", "0"],
                      "--k: a reproduction relights with at least one lighting term"),
    "reproduce families count huge": (["reproduce-paper", "--scene", "default", "--families", "45:100000000"],
                                      "--families: count must be in 1 .. 720, got 100000000"),
    "reproduce families window 0": (["reproduce-paper", "--scene", "default", "--families", "0:19"],
                                    "--families: a window of 0 degrees holds one rotation (0:1), got 19"),
    "reproduce spp sweep above uint32": (["reproduce-paper", "--scene", "default", "--spp-sweep", "4,100000000000"],
                                         "--spp-sweep: each value must be <= 4294967295"),
    "reproduce k negative": (["reproduce-paper", "--scene", "default", "--k", "-1"], "--k: expected a count"),
    "reproduce alpha nan": (["reproduce-paper", "--scene", "default", "--alpha", "nan"], "--alpha: must be"),
    "reproduce criteria": (["reproduce-paper", "--scene", "default", "--criteria", "paper,foo"],
                           "--criteria: unknown criterion 'foo'"),
    "reproduce criteria krivanek": (["reproduce-paper", "--scene", "default", "--criteria", "krivanek"],
                                    "--criteria: unknown criterion 'krivanek' (choose from paper, lighting, family, midpoint)"),
    "reproduce experiments": (["reproduce-paper", "--scene", "default", "--experiments", "fig2,fig9"],
                              "--experiments: unknown experiment 'fig9'"),
    "reproduce sweep text": (["reproduce-paper", "--scene", "default", "--sweep-sides", "21,abc"],
                             "--sweep-sides: expected comma-separated integers, got 'abc'"),
    "reproduce sweep 1": (["reproduce-paper", "--scene", "default", "--sweep-sides", "1"], "--sweep-sides: each"),
    "reproduce spp sweep 0": (["reproduce-paper", "--scene", "default", "--spp-sweep", "0,4"], "--spp-sweep: each"),
    "reproduce cache dir is a file": (["reproduce-paper", "--scene", "default", "--cache-dir", "{tmp}/nan.exr"],
                                      "--cache-dir: "),
    "reproduce readme without markers": (["reproduce-paper", "--scene", "default", "--readme",
                                          "{tmp}/look_at_nothing.toml"], "--readme: "),
    "reproduce readme missing": (["reproduce-paper", "--scene", "default", "--readme", "{tmp}/absent.md"],
                                 "--readme: "),
    "reproduce looks at nothing": (["reproduce-paper", "--scene", "{tmp}/look_at_nothing.toml"],
                                   "camera: sees no geometry"),
    "reproduce camera inside": (["reproduce-paper", "--scene", "{tmp}/inside_sphere.toml"],
                                "camera: origin [0.0, 0.32, 0.0] sees only the back of sphere"),
    "reproduce env corrupt": (["reproduce-paper", "--scene", "{tmp}/env_corrupt_exr.toml"], "environment.file: "),
    "reproduce env nan": (["reproduce-paper", "--scene", "{tmp}/env_nan.toml"], "nan.exr: "),
    "reproduce mesh corrupt": (["reproduce-paper", "--scene", "{tmp}/mesh_corrupt.toml"], "object[1].file: "),
    "reproduce scene missing": (["reproduce-paper", "--scene", "{tmp}/absent.toml"], "scene file not found"),
    "bench unknown option": (["bench", "--foo"], "unrecognized arguments: --foo"),
    # names that become paths (issue 15): refused by the schema, before any work or output
    "render name escapes": (["render", "{tmp}/name_escape.toml", *R], "name: must not contain a path separator"),
    "reference name escapes": (["reference", "{tmp}/name_escape.toml", "--width", "8", "--spp", "1"],
                               "name: must not contain a path separator"),
    "compare name escapes": (["compare", "{tmp}/name_escape.toml", "--width", "8", "--R", "4"],
                             "name: must not contain a path separator"),
    "reproduce name escapes": (["reproduce-paper", "--quick", "--scene", "{tmp}/name_escape.toml", *TINY],
                               "name_escape.toml: name: must not contain a path separator"),
    "reproduce object name nul": (["reproduce-paper", "--scene", "{tmp}/name_object_nul.toml", *TINY],
                                  "object[1].name: must not contain control characters (found U+0000)"),
    "reproduce env name newline": (["reproduce-paper", "--scene", "{tmp}/name_env_newline.toml", *TINY],
                                   "environment.name: must not contain control characters (found U+000A)"),
    "reproduce two scenes one name": (["reproduce-paper", "--scene", "{tmp}/twin_a.toml", "--scene", "{tmp}/twin_b.toml",
                                       *TINY], "twin_b.toml: scene name: 'twin' and 'twin'"),
    "reproduce default twice": (["reproduce-paper", "--scene", "default", "--scene", "default", *TINY],
                                "map to the same output file 'default'"),
    "reproduce scene named index.html": (["reproduce-paper", "--scene", "{tmp}/name_index.toml", *TINY],
                                         "'index.html' and 'index.html' (the report's own file)"),
    # memory estimated before any work (issue 15)
    "render max memory text": (["render", "default", "--max-memory", "lots", *R], "--max-memory: expected a size"),
    "render max memory 0": (["render", "default", "--max-memory", "0", *R], "--max-memory: expected a size"),
    "render 4M vertices": (["render", "default", "--method", "uniform", "--vertices", "4000000"],
                           "of memory, more than "),
    "render 4M vertices limit": (["render", "default", "--method", "uniform", "--vertices", "4000000",
                                  "--max-memory", "8G"], "more than --max-memory 8.0 GiB: transfer of 'ground'"),
    "render adaptive budget": (["render", "default", "--vertices", "2000000", "--max-memory", "8G", "--width", "8"],
                               "lower --vertices, --R or --width or raise --max-memory"),
    "render threshold cap": (["render", "default", "--threshold", "0.01", "--max-vertices", "100000000",
                              "--max-memory", "8G", *R], "lower --max-vertices"),
    "render R 1024": (["render", "default", "--R", "1024", "--max-memory", "8G", "--width", "8"],
                      "precompute scratch"),
    "render samples": (["render", "default", "--width", "8192", "--height", "8192", "--spp-side", "16",
                        "--max-memory", "8G", "--R", "4"], "render 4.0 TiB (8192 x 8192 x 256 samples)"),
    "render sky huge": (["render", "{tmp}/sky_huge.toml", "--max-memory", "4G", *R], "environment.sky"),
    "render 33 skies": (["render", "{tmp}/skies_33.toml", "--max-memory", "4G", *R], "skies_33.toml: needs about"),
    "compare 9M vertices": (["compare", "default", "--side", "3000", "--max-memory", "8G", "--width", "8",
                             "--R", "4"], "lower --side/--vertices, --R or --width"),
    "compare max memory text": (["compare", "default", "--max-memory", "8Q", "--width", "8", "--R", "4"],
                                "--max-memory: expected a size"),
    "reference huge": (["reference", "default", "--width", "8192", "--height", "8192", "--max-memory", "1G"],
                       "Mitsuba reference 16.0 GiB"),
    "reproduce sweep huge": (["reproduce-paper", "--scene", "default", "--sweep-sides", "2001", "--max-memory", "8G"],
                             "lower --sweep-sides"),
    "reproduce max memory tiny": (["reproduce-paper", "--scene", "default", "--max-memory", "1M"],
                                  "more than --max-memory 1.0 MiB"),
}


@pytest.fixture
def workdir(tmp_path, monkeypatch):
    """A working directory with the bad files and a non-empty .cache tree."""
    _files(tmp_path)
    (tmp_path / ".cache" / "transfer").mkdir(parents=True)
    (tmp_path / ".cache" / "transfer" / "entry.npz").write_bytes(b"kept as it was")
    monkeypatch.chdir(tmp_path)
    return tmp_path


def _listing(root) -> set:
    """Every file and folder under ``root``, relative."""
    return {os.path.relpath(os.path.join(d, n), root) for d, dirs, files in os.walk(root) for n in dirs + files}


def _check(rc, err, out_dir, expected, before, tmp, listed=None):
    lines = [l for l in err.splitlines() if l.strip()]
    assert rc == 2, err
    assert len(lines) == 1, err
    assert "Traceback" not in err
    assert expected in lines[0], lines[0]
    assert not out_dir.exists()
    assert _tree_hash(tmp / ".cache") == before
    if listed is not None:  # nothing written anywhere in the working directory (a name like ../x)
        assert _listing(tmp) == listed, sorted(_listing(tmp) - listed)


@pytest.mark.parametrize("case", sorted(CASES))
def test_bad_input_in_process(workdir, capsys, case):
    from harness.cli import main

    argv, expected = CASES[case]
    argv = [a.replace("{tmp}", os.fspath(workdir)) for a in argv]
    out_dir = workdir / "out"
    before = _tree_hash(workdir / ".cache")
    listed = _listing(workdir)
    try:
        rc = main([*argv, "--out", os.fspath(out_dir)] if argv[0] != "bench" else argv)
    except SystemExit as e:  # argparse
        rc = e.code
    err = capsys.readouterr().err
    err = "\n".join(l for l in err.splitlines() if not l.startswith("  mitsuba "))  # variant notice
    _check(rc, err, out_dir, expected, before, workdir, listed)


@pytest.mark.parametrize("argv, out, expected", [
    (["render", "default", *R], "{tmp}/nan.exr", "--out: {tmp}/nan.exr exists and is not a folder"),
    (["render", "default", *R], "{tmp}/nan.exr/sub", "--out: {tmp}/nan.exr/sub: {tmp}/nan.exr is not a folder"),
    (["render", "default", *R], "{tmp}/nan.exr/../x", "--out: {tmp}/nan.exr/../x: {tmp}/nan.exr is not a folder"),
    (["render", "default", *R], "{tmp}/dangling/sub", "--out: {tmp}/dangling/sub: {tmp}/dangling is not a folder"),
    (["render", "default", *R], "", "--out: expected a folder, got an empty path"),
    (["compare", "default", "--width", "8", "--R", "4"], "{tmp}/nan.exr", "--out: {tmp}/nan.exr exists and is not"),
    (["viewer", "default", "--width", "8", "--R", "4"], "{tmp}/nan.exr", "--out: {tmp}/nan.exr exists and is not"),
    (["reproduce-paper", "--scene", "default", *TINY], "{tmp}/nan.exr", "--out: {tmp}/nan.exr exists and is not"),
])
def test_an_output_folder_that_cannot_be_one(workdir, capsys, argv, out, expected):
    """``--out`` a file, below a file, or empty: one line before any work (not a traceback once it is done)."""
    from harness.cli import main

    out = out.replace("{tmp}", os.fspath(workdir))
    if not os.path.lexists(workdir / "dangling"):
        os.symlink(workdir / "absent-target", workdir / "dangling")  # a link to nothing
    before = _tree_hash(workdir / ".cache")
    listed = _listing(workdir)
    try:
        rc = main([*argv, "--out", out])
    except SystemExit as e:
        rc = e.code
    err = "\n".join(l for l in capsys.readouterr().err.splitlines() if not l.startswith("  mitsuba "))
    _check(rc, err, workdir / "out", expected.replace("{tmp}", os.fspath(workdir)), before, workdir, listed)


@pytest.mark.parametrize("case", ["render width text", "reproduce looks at nothing", "render env nan",
                                  "reproduce name escapes", "render 4M vertices"])
def test_bad_input_subprocess(workdir, case):
    """The same through ``python -m harness.cli`` (import-time path, real stderr)."""
    argv, expected = CASES[case]
    argv = [a.replace("{tmp}", os.fspath(workdir)) for a in argv]
    out_dir = workdir / "out"
    before = _tree_hash(workdir / ".cache")
    env = {**os.environ, "PYTHONPATH": os.fspath(REPO)}
    p = subprocess.run([sys.executable, "-m", "harness.cli", *argv, "--out", os.fspath(out_dir)], cwd=workdir,
                       env=env, capture_output=True, text=True, timeout=120)
    _check(p.returncode, p.stderr, out_dir, expected, before, workdir)


def test_render_of_a_camera_that_sees_nothing_is_valid(workdir, capsys):
    from harness.cli import main

    assert main(["render", os.fspath(workdir / "look_at_nothing.toml"), *R, "--out", "o"]) == 0
    assert (workdir / "o" / "prt.exr").exists()
