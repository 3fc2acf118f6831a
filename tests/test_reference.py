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
