"""Haar wavelets on cube maps: orthonormality truths and lighting truncation."""
import numpy as np
import pytest

from prt.basis import wavelet as wv
from prt.lighting import coefficients as lc

ROUNDTRIP_RTOL = 1e-6  # issue 2: inverse(forward(x)) == x (rel 1e-6)
PARSEVAL_RTOL = 1e-10  # float64 orthonormal transform: rounding only


@pytest.mark.parametrize("R", [2, 8, 32])
def test_roundtrip(R):
    x = np.random.default_rng(R).random((3, 6, R, R))
    y = wv.haar_inverse(wv.haar_forward(x), R)
    assert np.abs(y - x).max() <= ROUNDTRIP_RTOL * np.abs(x).max()


def test_roundtrip_float32():
    x = np.random.default_rng(0).random((2, 6, 16, 16)).astype(np.float32)
    c = wv.haar_forward(x)
    assert c.dtype == np.float32
    assert np.abs(wv.haar_inverse(c, 16) - x).max() <= ROUNDTRIP_RTOL * 10


def test_parseval_and_dot_products():
    rng = np.random.default_rng(1)
    a, b = rng.normal(size=(2, 6, 16, 16))
    ca, cb = wv.haar_forward(a), wv.haar_forward(b)
    assert np.dot(ca, ca) == pytest.approx(np.sum(a * a), rel=PARSEVAL_RTOL)
    assert np.dot(ca, cb) == pytest.approx(np.sum(a * b), rel=1e-9)


def test_batched_equals_one_by_one():
    x = np.random.default_rng(2).random((4, 6, 8, 8))
    batch = wv.haar_forward(x)
    for i in range(4):
        assert np.array_equal(batch[i], wv.haar_forward(x[i]))


def test_constant_face_has_one_scaling_coefficient_per_face():
    R = 8
    x = np.ones((6, R, R))
    c = wv.haar_forward(x).reshape(6, R * R)
    assert np.allclose(c[:, 0], R)  # orthonormal scaling function is 1/R on the face: <1, 1/R> * R^2
    assert np.allclose(c[:, 1:], 0)


def test_support_area():
    a = lc.support_area(4).reshape(6, 4, 4)[0]
    assert a[0, 0] == 16 and a[0, 1] == 16 and a[1, 1] == 16 and a[0, 2] == 4 and a[3, 3] == 4


def test_truncate_keeps_k_and_largest():
    rng = np.random.default_rng(3)
    c = rng.normal(size=(6 * 16, 3))
    t = lc.truncate(c, 10, "magnitude")
    kept = np.flatnonzero(np.any(t != 0, axis=1))
    assert len(kept) == 10
    score = np.abs(c).sum(1)
    assert score[kept].min() >= np.delete(score, kept).max()
    assert np.array_equal(lc.truncate(c, "all"), c)
    assert np.count_nonzero(np.any(lc.truncate(c, 5, "area") != 0, axis=1)) == 5
    with pytest.raises(ValueError):
        lc.truncate(c, "some")
