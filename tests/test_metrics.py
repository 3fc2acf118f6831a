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
