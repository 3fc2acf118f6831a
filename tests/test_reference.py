"""The Mitsuba reference: built from the in-memory scene, cached, XML export renders the same image."""
import numpy as np
import pytest

from prt.errors import InputError
from prt.scene.model import default_scene

pytestmark = pytest.mark.mitsuba

#: small renders keep the file fast
SIZE = 48
SPP = 16
#: XML export vs in-memory render: the same sampler seed and the same float32 arrays, so the images
#: agree to float32 rounding (measured max |diff| 2.4e-7 at 64 x 64, 256 spp)
XML_REL_TOL = 1e-5


def _scene():
    return default_scene(width=SIZE, height=SIZE)


def test_variant_is_a_preferred_one(mitsuba_variant):
    from harness.mitsuba.variant import PREFERRED

    mi, variant = mitsuba_variant
    assert variant in PREFERRED and mi.variant() == variant


def test_reference_image_and_cache(mitsuba_variant, tmp_path):
    from harness.mitsuba import reference

    s = _scene()
    n0 = reference.RENDER_COUNT
    r = reference.render_reference(s, SPP, 0, str(tmp_path))
    assert r.image.shape == (SIZE, SIZE, 3) and r.image.dtype == np.float32
    assert np.isfinite(r.image).all() and r.image.min() >= 0 and r.image.mean() > 0
    assert not r.cached and reference.RENDER_COUNT == n0 + 2  # image + AOV
    r2 = reference.render_reference(s, SPP, 0, str(tmp_path))
    assert r2.cached and reference.RENDER_COUNT == n0 + 2
    np.testing.assert_array_equal(r2.image, r.image)  # float32 EXR round trip is exact
    assert r2.aov["shape_index"].shape == (SIZE, SIZE)
    # keys differ by spp, seed and scene content
    keys = {reference.cache_key(s, SPP, 0, r.variant), reference.cache_key(s, SPP + 1, 0, r.variant),
            reference.cache_key(s, SPP, 1, r.variant),
            reference.cache_key(default_scene(21, SIZE, SIZE), SPP, 0, r.variant)}
    assert len(keys) == 4


def test_aov_positions_match_prt_hits(mitsuba_variant, tmp_path):
    """Mitsuba's pixel-centre hit points are PRT's centre-ray hits (camera alignment)."""
    from harness.mitsuba.reference import render_aov

    s = _scene()
    aov = render_aov(s, str(tmp_path))
    from prt.geometry.raytrace import RayCaster
    from prt.render.camera import primary_rays

    o, d = primary_rays(s.camera, 1, 0, jitter=False)
    h = RayCaster(s.meshes()).intersect(o, d)
    both = (h["geom"] >= 0) & (aov["shape_index"].ravel() >= 0)
    p_prt = o[both] + d[both] * h["t"][both, None]
    err = np.linalg.norm(p_prt - aov["position"].reshape(-1, 3)[both], axis=1)
    # float32 ray distances ~3 from the camera: 1e-4 is ~100 ulp, far below a pixel footprint (~0.04)
    assert err.max() < 1e-4 * s.scale()


def test_xml_export_renders_the_same(mitsuba_variant, tmp_path):
    from harness.evaluation.metrics import rel_rmse
    from harness.mitsuba.export_xml import export_mitsuba_xml
    from harness.mitsuba.reference import render_reference

    mi, _ = mitsuba_variant
    s = _scene()
    path = export_mitsuba_xml(s, tmp_path / "xml", SPP)
    img = np.array(mi.render(mi.load_file(path), spp=SPP, seed=0))
    ref = render_reference(s, SPP, 0, str(tmp_path / "cache"))
    assert rel_rmse(img, ref.image) < XML_REL_TOL


def test_bad_spp(mitsuba_variant):
    from harness.mitsuba.reference import render_reference

    with pytest.raises(InputError, match="spp"):
        render_reference(_scene(), 0, cache_dir=None)


# ------------------------------------------------------------------------------------------------
# A converged reference and the rotated frame (issue 12, finding 8)

#: a rotated render against the plain one differs only by Monte Carlo noise: at most the RMSE two
#: independent renders differ by, hypot(noise_plain, noise_rotated) (measured 0.42-0.46 of it at 32 x 32
#: / 64 spp and 48 x 48 / 256 spp: both share the camera's samples); masked means within 1 % (measured
#: 0.07 % and 0.02 %)
ROTATED_VS_PLAIN_NOISE_FACTOR = 1.0
ROTATED_MEAN_TOL = 0.01


def _sky_scene(elevation, size, sky_width):
    import dataclasses

    from prt.lighting.envmap import procedural_sky
    from prt.scene.model import Environment

    s = default_scene(width=size, height=size)
    env = Environment(procedural_sky(sky_width, sun_elevation=elevation, sun_azimuth=60.0), 0.0,
                      f"sky(sun_elevation={elevation:g}, sun_azimuth=60)")
    return dataclasses.replace(s, environment=env)


def test_rotated_render_of_an_ordinary_scene_equals_the_plain_one(mitsuba_variant, tmp_path):
    from harness.evaluation.metrics import mean_ratio, reference_mask, rel_rmse
    from harness.mitsuba import reference as R

    s = _sky_scene(30.0, 32, 128)
    assert R.reference_frame(s.environment) is None  # an ordinary scene: no rotation unless forced
    plain = R.render_reference(s, 64, 0, str(tmp_path))
    rot = R.render_reference(s, 64, 0, str(tmp_path), frame=R.Frame())
    assert rot.rotated_deg == 90.0 and plain.rotated_deg == 0.0 and rot.cache_path != plain.cache_path
    np.testing.assert_array_equal(rot.aov["shape_index"], plain.aov["shape_index"])  # AOVs: the scene's frame
    m = reference_mask(plain)
    n_plain = R.reference_noise(s, 64, 0, m, str(tmp_path), plain)
    n_rot = R.reference_noise(s, 64, 0, m, str(tmp_path), rot)  # its second seed in the rotated frame too
    diff = rel_rmse(rot.image, plain.image, m)
    print(f"rotated vs plain {diff:.4f}; noise plain {n_plain:.4f}, rotated {n_rot:.4f}")
    assert diff <= ROTATED_VS_PLAIN_NOISE_FACTOR * np.hypot(n_plain, n_rot)
    assert abs(mean_ratio(rot.image, plain.image, m) - 1) <= ROTATED_MEAN_TOL


def test_zenith_sun_converges_in_the_rotated_frame(mitsuba_variant, tmp_path):
    """The issue's case (the built-in scene with sky = { sun_elevation = 90, sun_azimuth = 60 }): on the
    map's pole Mitsuba's envmap sampling cannot find the sun (noise 829 % at 48 x 48, 64 spp); rotated,
    64 spp reach the bound (measured 4.9 % at 40 x 40)."""
    from harness.mitsuba import reference as R

    s = _sky_scene(90.0, 40, 512)
    c = R.converged_reference(s, spp=64, cache_dir=str(tmp_path), max_spp=256)
    print(c.describe())
    assert c.rotated_deg == 90.0 and c.frame == R.Frame().name
    assert c.converged and c.rel_noise <= R.MAX_REFERENCE_REL_NOISE and c.spp <= 256
    assert c.reference.spp == c.spp and c.tried[-1] == (c.spp, c.rel_noise)
    # in the scene's own frame the bound fails; the noise predicts far more spp than the budget, so it
    # stops at once: "reference not converged"
    plain = R.converged_reference(s, spp=64, cache_dir=str(tmp_path), max_spp=256, frame=None)
    print(plain.describe())
    assert not plain.converged and plain.rotated_deg == 0.0 and plain.rel_noise > 1.0
    assert [sp for sp, _ in plain.tried] == [64] and "budget" in plain.why


def test_converged_reference_raises_spp_by_doubling(mitsuba_variant, tmp_path):
    """An ordinary scene whose noise at 8 spp exceeds the bound: spp is raised (by doubling, at least
    once) until it does not; every step is a power-of-two multiple of the start."""
    from harness.mitsuba import reference as R

    s = _sky_scene(30.0, 32, 128)
    c = R.converged_reference(s, spp=8, cache_dir=str(tmp_path), max_spp=1024)
    print(c.describe())
    spps = [sp for sp, _ in c.tried]
    assert len(spps) >= 2 and spps[0] == 8 and all(b >= 2 * a and b % a == 0 for a, b in zip(spps, spps[1:]))
    assert c.converged and c.rotated_deg == 0.0 and c.frame == "scene"
    assert all(n > R.MAX_REFERENCE_REL_NOISE for _, n in c.tried[:-1])


def test_cache_key_includes_the_frame(mitsuba_variant):
    from harness.mitsuba import reference as R

    s = _scene()
    _, v = mitsuba_variant
    keys = {R.cache_key(s, SPP, 0, v), R.cache_key(s, SPP, 0, v, frame=R.Frame()),
            R.cache_key(s, SPP, 0, v, frame=R.Frame(degrees=-90.0))}
    assert len(keys) == 3
