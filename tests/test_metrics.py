"""Image metrics: analytic values on constructed images, validation messages, heat map output."""
import numpy as np
import pytest

from harness.evaluation import metrics
from prt.errors import InputError

#: float32 input rounding, relative (inputs are float32, reductions float64)
F32_TOL = 1e-6


def _img(h=16, w=20, seed=0):
    return np.random.default_rng(seed).uniform(0.1, 2.0, (h, w, 3)).astype(np.float32)


def test_rmse_constant_offset_is_the_offset():
    ref = _img()
    assert metrics.rmse(ref + np.float32(0.25), ref) == pytest.approx(0.25, rel=F32_TOL)


def test_rel_rmse_of_scaled_constant_image():
    ref = np.full((8, 8, 3), 2.0, np.float32)
    # test = 1.1 * ref: RMSE = 0.2, mean = 2
    assert metrics.rel_rmse(ref * np.float32(1.1), ref) == pytest.approx(0.1, rel=F32_TOL)


def test_mask_restricts_pixels():
    ref = np.ones((4, 4, 3), np.float32)
    test = ref.copy()
    test[0, 0] = 5.0
    mask = np.ones((4, 4), bool)
    mask[0, 0] = False
    assert metrics.rmse(test, ref, mask) == 0.0
    assert metrics.rmse(test, ref) == pytest.approx(4.0 / 4.0)  # sqrt(16 / 16)


def test_ssim_identical_is_one_and_noise_lowers_it():
    ref = _img(32, 32)
    assert metrics.ssim(ref, ref) == pytest.approx(1.0, abs=1e-9)
    noisy = ref * np.random.default_rng(1).uniform(0.5, 1.5, ref.shape).astype(np.float32)
    assert metrics.ssim(noisy, ref) < 0.95


def test_flip_identical_is_zero():
    ref = _img(32, 32)
    f = metrics.flip(ref, ref)
    if f is None:
        pytest.skip("flip-evaluator not installed")
    assert f == pytest.approx(0.0, abs=1e-6)
    assert metrics.flip(ref * 3, ref) > 0.05


@pytest.mark.parametrize("bad, msg", [
    (lambda r: r[..., :2], "must be (H, W, 3)"),
    (lambda r: r[:-1], "differ in shape"),
    (lambda r: np.where(r > 1, np.nan, r), "NaN/Inf"),
])
def test_bad_images_raise(bad, msg):
    ref = _img()
    with pytest.raises(InputError, match=msg.replace("(", r"\(").replace(")", r"\)")):
        metrics.rmse(bad(ref), ref)


def test_empty_and_misshaped_mask_raise():
    ref = _img()
    with pytest.raises(InputError, match="selects no pixel"):
        metrics.rel_rmse(ref, ref, np.zeros(ref.shape[:2], bool))
    with pytest.raises(InputError, match="mask shape"):
        metrics.rmse(ref, ref, np.ones((3, 3), bool))


def test_heatmap_png(tmp_path):
    ref = _img(24, 24)
    test = ref.copy()
    test[5:10, 5:10] *= 2
    p = tmp_path / "heat.png"
    metrics.write_heatmap(p, test, ref, np.ones((24, 24), bool), title="t")
    import matplotlib.image as mpimg

    im = mpimg.imread(p)
    assert im.ndim == 3 and im.shape[0] > 24 and im.shape[1] > 24  # figure with colour bar


def test_exposure_maps_percentile():
    ref = np.full((10, 10, 3), 4.0, np.float32)
    assert metrics.exposure_from(ref) == pytest.approx(0.9 / 4.0)


def _render_result(coverage):
    from types import SimpleNamespace

    cov = np.asarray(coverage, np.float32)
    return SimpleNamespace(coverage=cov, object_id=np.where(cov > 0, 0, -1))


def test_comparison_mask_is_eroded_and_anded_with_the_reference():
    """The one mask (finding 6): PRT full coverage eroded by DEFAULT_ERODE = 1 pixel, AND the reference's
    AOV mask. The old construction ``(coverage >= 1) & ref.mask`` kept the pixel beside a silhouette."""
    from types import SimpleNamespace

    assert metrics.DEFAULT_ERODE == 1
    cov = np.ones((7, 9), np.float32)
    cov[:, 0] = 0.0   # environment
    cov[:, 1] = 0.5   # the silhouette: part geometry
    ref = SimpleNamespace(mask=np.ones((7, 9), bool))
    ref.mask[3, 6] = False  # Mitsuba's centre ray misses here
    m = metrics.comparison_mask(_render_result(cov), ref)
    old = (cov >= 1.0) & ref.mask
    # a fully covered pixel next to the part-covered silhouette column is out (eroded), it was in before
    assert old[3, 2] and not m[3, 2]
    # so is the image border (erosion with border 0) and the reference's miss
    assert not m[0].any() and not m[-1].any() and not m[:, -1].any() and not m[3, 6]
    # the interior survives: rows 1..5, columns 3..7, minus the reference's miss
    want = np.zeros((7, 9), bool)
    want[1:6, 3:8] = True
    want[3, 6] = False
    np.testing.assert_array_equal(m, want)
    with pytest.raises(InputError, match="comparison_mask"):
        metrics.comparison_mask(_render_result(cov), SimpleNamespace(mask=np.ones((7, 8), bool)))


def test_reference_mask_erodes_the_aov_mask():
    from types import SimpleNamespace

    aov = np.zeros((6, 6), bool)
    aov[1:6, 1:6] = True
    got = metrics.reference_mask(SimpleNamespace(mask=aov))
    want = np.zeros((6, 6), bool)
    want[2:5, 2:5] = True  # one pixel in from the miss and from the image border
    np.testing.assert_array_equal(got, want)
