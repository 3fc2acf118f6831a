"""PRT against the Mitsuba reference of the very same scene: masks, a closed form, and error bounds.

If one of these fails, look for a convention bug (camera, envmap mapping/rotation, normals, cube-map
projection, solid-angle weighting) before touching a tolerance.
"""
import dataclasses

import numpy as np
import pytest

from helpers import save_failure_image
from prt.config import PRTConfig
from prt.pipeline import render_prt
from prt.scene.model import Camera, Environment, Scene, default_scene, make_grid_object

pytestmark = pytest.mark.mitsuba

#: issue 3: PRT's centre-ray object id equals Mitsuba's shape_index on at least this fraction of pixels
MASK_AGREEMENT = 0.995
#: issue 3 bounds on masked rel RMSE, PRT (dense uniform mesh, k = all) vs reference
OVERCAST_REL_RMSE = 0.03
SHARP_SUN_REL_RMSE = 0.06
#: constant environment: rel RMSE(PRT, ref) is the reference's noise if PRT is unbiased; the noise
#: estimate from ~2,000 pixels has a few % sampling spread of its own, so allow 10 %
NOISE_FACTOR = 1.10
#: constant environment closed form B = albedo * L0: PRT's quadrature of cos/pi at texel centres of
#: a 6 x 16 x 16 cube is 1.28e-3 high (measured here; the error falls as 1/R^2); 2e-3 bounds it
CLOSED_FORM_REL = 2e-3

#: the sharp-sun set-up (default scene, small): measured 5.68 % with the values below
SUN_SIZE, SUN_SPP, SUN_GRID, SUN_R = 64, 1024, 81, 32
#: overcast references: at 256 spp the reference's own noise was 2.5 % (most of the 3 % budget)
OVERCAST_SPP = 1024


def _rel_report(name, prt, ref, mask):
    save_failure_image(f"{name}_prt", prt)
    save_failure_image(f"{name}_ref", ref)


def _suite_scene_paths():
    try:
        from prt.scene.assets import list_suite_scenes
    except ImportError:
        return []
    return list_suite_scenes()


def _load_suite(name, size):
    try:
        from prt.scene.assets import scene_assets_missing
        from prt.scene.build import load_scene_file
    except ImportError:
        pytest.skip("prt.scene not available yet")
    paths = [p for p in _suite_scene_paths() if p.stem == name]
    if not paths:
        pytest.skip(f"suite scene {name} not shipped")
    missing = scene_assets_missing(paths[0])
    if missing:
        pytest.skip(f"{name}: {missing}")
    s = load_scene_file(paths[0])
    return dataclasses.replace(s, camera=s.camera.resized(size))


def _mask_agreement(scene, cache):
    from harness.mitsuba.reference import render_aov
    from prt.render.raster import render

    colors = [np.zeros((o.n_vertices, 3), np.float32) for o in scene.objects]
    r = render(scene, colors, spp_side=1)
    aov = render_aov(scene, cache)
    same = r.object_id == aov["shape_index"]
    return float(same.mean()), r.object_id, aov["shape_index"]


def test_mask_agreement_default(mitsuba_variant, reference_cache):
    frac, a, b = _mask_agreement(default_scene(width=96, height=96), reference_cache)
    if frac < MASK_AGREEMENT:
        save_failure_image("mask_default", np.stack([a >= 0, b >= 0, a != b], -1).astype(np.float32))
    assert frac >= MASK_AGREEMENT


@pytest.mark.parametrize("name", ["paper", "bunny_rooitou", "spot_studio", "potsdamer_overcast", "torus_rooitou"])
def test_mask_agreement_suite(mitsuba_variant, reference_cache, name):
    s = _load_suite(name, 96)
    frac, a, b = _mask_agreement(s, reference_cache)
    if frac < MASK_AGREEMENT:
        save_failure_image(f"mask_{name}", np.stack([a >= 0, b >= 0, a != b], -1).astype(np.float32))
    assert frac >= MASK_AGREEMENT, f"{name}: masks agree on {100 * frac:.2f} % of pixels"


def test_constant_environment_plane_within_noise(mitsuba_variant, reference_cache):
    from harness.evaluation.metrics import coverage_mask, mean_ratio, rel_rmse
    from harness.mitsuba.reference import reference_noise, render_reference

    L0, albedo = 1.5, np.array([0.5, 0.6, 0.7])
    env = Environment(np.full((64, 128, 3), L0, np.float32), 25.0, "constant")
    s = Scene("constant", [make_grid_object("ground", 2.0, 11, albedo)],
              Camera((0.0, 2.2, 2.6), (0.0, 0.0, 0.0), (0.0, 1.0, 0.0), 40.0, 64, 64), env)
    prt = render_prt(s, PRTConfig(R=16, k="all")).render
    m = coverage_mask(prt)
    truth = albedo * L0
    assert np.abs(prt.image[m] / truth - 1).max() < CLOSED_FORM_REL
    ref = render_reference(s, 64, 0, reference_cache)
    noise = reference_noise(s, 64, 0, m, reference_cache, ref)
    err = rel_rmse(prt.image, ref.image, m)
    # mean bias: within 4 standard errors of the mean (pixels independent; channels share samples)
    assert abs(mean_ratio(prt.image, ref.image, m) - 1) < 4 * noise / np.sqrt(m.sum())
    assert err <= NOISE_FACTOR * noise, f"rel RMSE {err:.4f} vs reference noise {noise:.4f}"


def _agreement(scene, R, spp, grid, cache, name):
    from harness.evaluation.agreement import uniform_receiver
    from harness.evaluation.metrics import coverage_mask, rel_rmse
    from harness.mitsuba.reference import render_reference

    ref = render_reference(scene, spp, 0, cache)
    s = uniform_receiver(scene, grid)
    prt = render_prt(s, PRTConfig(R=R, k="all")).render
    m = coverage_mask(prt)
    err = rel_rmse(prt.image, ref.image, m)
    return err, prt, ref, m


def test_sharp_sun_default_scene(mitsuba_variant, reference_cache):
    s = default_scene(width=SUN_SIZE, height=SUN_SIZE)
    err, prt, ref, m = _agreement(s, SUN_R, SUN_SPP, SUN_GRID, reference_cache, "sun")
    if err > SHARP_SUN_REL_RMSE:
        _rel_report("sharp_sun", prt.image, ref.image, m)
    assert err <= SHARP_SUN_REL_RMSE, f"sharp sun: rel RMSE {100 * err:.2f} %"


def test_overcast_builtin_sky(mitsuba_variant, reference_cache):
    """The default scene under its sky with the sun switched off: smooth lighting, soft shadows."""
    from prt.lighting.envmap import procedural_sky

    s = default_scene(width=SUN_SIZE, height=SUN_SIZE)
    s = dataclasses.replace(s, environment=Environment(procedural_sky(256, sun_irradiance=0.0), 0.0, "sky, no sun"))
    err, prt, ref, m = _agreement(s, 16, OVERCAST_SPP, 41, reference_cache, "overcast")
    if err > OVERCAST_REL_RMSE:
        _rel_report("overcast_builtin", prt.image, ref.image, m)
    assert err <= OVERCAST_REL_RMSE, f"overcast (built-in sky): rel RMSE {100 * err:.2f} %"


def test_overcast_suite_scene(mitsuba_variant, reference_cache):
    s = _load_suite("potsdamer_overcast", 64)
    err, prt, ref, m = _agreement(s, 32, OVERCAST_SPP, 81, reference_cache, "potsdamer")
    if err > OVERCAST_REL_RMSE:
        _rel_report("overcast_potsdamer", prt.image, ref.image, m)
    assert err <= OVERCAST_REL_RMSE, f"potsdamer_overcast: rel RMSE {100 * err:.2f} %"


def test_decomposition_terms(mitsuba_variant, reference_cache, tmp_path):
    """Every term is finite and positive and the total is explained by them (root sum of squares
    within a factor of 1.5 either way: the terms are not exactly independent)."""
    from harness.evaluation.agreement import decompose, write_csv

    s = default_scene(21, 32, 32)
    dec = decompose(s, R=8, k=50, spp=64, width=32, cache_dir=reference_cache, verbose=False)
    terms = dec.terms
    d = {t.term: t.rel_rmse for t in terms}
    assert all(np.isfinite(v) and v >= 0 for v in d.values())
    assert d["reference_noise"] > 0 and d["cube_resolution"] > 0 and d["mesh_interpolation"] > 0
    assert d["root_sum_of_squares"] / 1.5 <= d["total"] <= 1.5 * d["root_sum_of_squares"]
    write_csv(tmp_path / "d.csv", s.name, terms, dec.meta)
    assert not hasattr(decompose, "last")  # results travel in the return value, never on the function
    assert (tmp_path / "d.csv").read_text().count("\n") == len(terms) + 1


#: bunny_rooitou (sun 10 degrees above the horizon): measured 6.61 % at R = 32 and 4.78 % at R = 64
#: (64 px, 81 x 81 ground, 1024 spp). At R = 32 PRT moves the sun to its texel's centre (up to
#: 1.4 degrees), which at a 10-degree elevation changes the sun's irradiance on the ground by up to
#: about 14 %: a cube-resolution error, not a convention bug, so the 6 % bound is checked at R = 64.
LOW_SUN_R = 64


def test_sharp_low_sun_suite_scene(mitsuba_variant, reference_cache):
    s = _load_suite("bunny_rooitou", 64)
    err64, prt, ref, m = _agreement(s, LOW_SUN_R, SUN_SPP, SUN_GRID, reference_cache, "bunny")
    if err64 > SHARP_SUN_REL_RMSE:
        _rel_report("sharp_sun_bunny", prt.image, ref.image, m)
    assert err64 <= SHARP_SUN_REL_RMSE, f"bunny_rooitou at R={LOW_SUN_R}: rel RMSE {100 * err64:.2f} %"
    err32, _, _, _ = _agreement(s, LOW_SUN_R // 2, SUN_SPP, SUN_GRID, reference_cache, "bunny")
    print(f"bunny_rooitou: rel RMSE {100 * err32:.2f} % at R={LOW_SUN_R // 2}, {100 * err64:.2f} % at R={LOW_SUN_R}")
    assert err64 < err32  # the excess at R = 32 is the cube map's resolution
