"""Renderer and camera: Mitsuba's perspective sensor exactly; Gouraud shading; cast shadow."""
import subprocess
import sys

import numpy as np
import pytest

from helpers import REPO, save_failure_image
from prt.config import PRTConfig
from prt.pipeline import render_prt
from prt.render.camera import camera_frame, film_to_directions, primary_rays
from prt.render.raster import render
from prt.scene.model import Camera, Environment, Scene, default_scene, make_grid_object

SHADOW_RATIO = 2.0  # issue 2: shadowed pixels at least 2x darker than lit ones of the same surface


def test_pixel_rays_match_design_formula():
    cam = Camera((0.5, 2.0, 3.0), (0.0, 0.1, 0.0), (0, 1, 0), 40.0, 64, 48)
    fwd = np.array(cam.target) - cam.origin
    fwd /= np.linalg.norm(fwd)
    left = np.cross(cam.up, fwd)
    left /= np.linalg.norm(left)
    up = np.cross(fwd, left)
    tx = np.tan(np.deg2rad(40) / 2)
    o, d = primary_rays(cam, 1, jitter=False)
    d = d.reshape(48, 64, 3)
    for (py, px) in [(0, 0), (47, 63), (10, 30), (24, 32)]:
        sx, sy = (px + 0.5) / 64, (py + 0.5) / 48
        v = (1 - 2 * sx) * tx * left + (1 - 2 * sy) * tx / (64 / 48) * up + fwd
        assert np.allclose(d[py, px], v / np.linalg.norm(v), atol=1e-12)
    # top-left pixel looks up and to the camera's left (+x of camera = up x forward)
    assert np.dot(d[0, 0], up) > 0 and np.dot(d[0, 0], left) > 0
    assert np.allclose(camera_frame(cam)[2], fwd)


def test_film_centre_is_forward():
    cam = Camera((1, 1, 1), (0, 0, 0), (0, 1, 0), 60, 10, 10)
    assert np.allclose(film_to_directions(cam, 0.5, 0.5), -np.ones(3) / np.sqrt(3))


def test_constant_vertex_colour_renders_that_colour():
    g = make_grid_object("g", 2.0, 5)
    cam = Camera((0, 3, 0.01), (0, 0, 0), (0, 1, 0), 30, 32, 32)
    scene = Scene("p", [g], cam, Environment(np.zeros((8, 16, 3), np.float32)))
    colour = np.array([0.2, 0.5, 0.9], np.float32)
    r = render(scene, [np.tile(colour, (g.n_vertices, 1))], spp_side=2)
    covered = r.coverage == 1
    assert covered.mean() > 0.9
    assert np.allclose(r.image[covered], colour, atol=1e-6)
    assert (r.object_id[covered] == 0).all()


def test_miss_shows_environment():
    cam = Camera((0, 0, 0), (0, 0, -1), (0, 1, 0), 30, 8, 8)
    env = np.zeros((16, 32, 3), np.float32)
    env[..., 0] = 3.0
    scene = Scene("empty", [make_grid_object("g", 0.1, 2)], cam, Environment(env))
    scene.objects[0].positions[:, 1] = -5.0  # out of view
    r = render(scene, [np.zeros((4, 3))], spp_side=1)
    assert np.allclose(r.image[..., 0], 3.0) and (r.coverage == 0).all()


def test_default_scene_has_cast_shadow():
    scene = default_scene(41, 96, 96)
    res = render_prt(scene, PRTConfig(R=16, k=200))
    B = res.colors[0][:, 0]  # ground vertices' red radiance
    lit = np.percentile(B, 90)
    shadowed = np.percentile(B, 1)
    img = res.render.image
    if not lit >= SHADOW_RATIO * shadowed:
        save_failure_image("default_shadow", img)
    assert lit >= SHADOW_RATIO * shadowed
    # and in the image: ground pixels span the same ratio
    ground = (res.render.object_id == 0) & (res.render.coverage == 1)
    vals = img[ground][:, 0]
    assert np.percentile(vals, 95) >= SHADOW_RATIO * np.percentile(vals, 2)


def test_render_command(tmp_path):
    out = tmp_path / "r"
    p = subprocess.run([sys.executable, "-m", "harness.cli", "render", "default", "--out", str(out),
                        "--width", "48", "--R", "8"], capture_output=True, text=True, cwd=REPO, timeout=300)
    assert p.returncode == 0, p.stderr
    assert (out / "prt.exr").exists() and (out / "prt.png").exists()
    assert "vertices" in p.stdout and "precomputed data" in p.stdout


@pytest.mark.parametrize("args,needle", [
    (["render", "default", "--R", "12"], "power of two"),
    (["render", "no/such/scene.toml"], "not found"),
])
def test_render_bad_input_one_line(tmp_path, args, needle):
    out = tmp_path / "o"
    p = subprocess.run([sys.executable, "-m", "harness.cli", *args, "--out", str(out)],
                       capture_output=True, text=True, cwd=REPO, timeout=120)
    assert p.returncode == 2
    lines = [l for l in p.stderr.splitlines() if l.strip()]
    assert len(lines) == 1 and needle in lines[0] and "Traceback" not in p.stderr
    assert not out.exists()


@pytest.mark.parametrize("cmd", ["render", "reference", "compare", "reproduce-paper", "bench"])
def test_every_subcommand_has_help(cmd):
    p = subprocess.run([sys.executable, "-m", "harness.cli", cmd, "--help"], capture_output=True, text=True,
                       cwd=REPO, timeout=120)
    assert p.returncode == 0, p.stderr[-2000:]
    assert "usage: prt-harness " + cmd in p.stdout and "--" in p.stdout
