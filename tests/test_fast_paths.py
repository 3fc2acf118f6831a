"""Fast paths give the same numbers as the simple ones (speed itself is measured by `prt-harness bench`)."""
import numpy as np
import pytest

from prt.pipeline import scene_caster
from prt.relight import relight, relight_columns, relight_simple
from prt.scene import default_scene
from prt.transfer import (Transfer, compute_transfer, dense_transfer, haar_cube_f32, ray_offset,
                          sparsify)
from prt.wavelet import haar_forward, truncate

#: fast vs simple agreement asked of issue 6 (relative to the largest magnitude); float32 rounding of
#: a different summation order is ~1e-7 per term, so 1e-5 leaves room for thousands of terms
REL = 1e-5


def _rel(a, b):
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    return float(np.abs(a - b).max() / np.abs(b).max())


@pytest.fixture(scope="module")
def small():
    """Default scene with a 13 x 13 ground (shadowed and lit vertices), R = 8, and the simple transfer."""
    scene = default_scene(13)
    g = scene.objects[0]
    caster = scene_caster(scene)
    off = ray_offset(scene.scale())
    T, rays = dense_transfer(g.positions, g.normals, 8, caster, off)
    return scene, g, caster, off, T, rays


def test_haar_fast_equals_pywavelets():
    x = np.random.default_rng(1).random((5, 6, 16, 16)).astype(np.float32)
    assert _rel(haar_cube_f32(x), haar_forward(x)) < REL


@pytest.mark.parametrize("threads,chunk", [(1, 7), (2, 16), (2, 1000)])
def test_pipelined_transfer_equals_simple(small, threads, chunk):
    scene, g, caster, off, T, rays = small
    assert (T == 0).any() and (T > 0).any()  # the occluder shadows part of the ground
    ref = sparsify(haar_forward(T)).toarray()
    tr = compute_transfer(g.positions, g.normals, 8, caster, off, chunk=chunk, threads=threads)
    assert tr.rays == rays
    assert tr.matrix.shape == ref.shape and tr.matrix.dtype == np.float32
    assert _rel(tr.matrix.toarray(), ref) < REL


def test_column_layout_relight_equals_dense(small):
    scene, g, caster, off, T, rays = small
    tr = compute_transfer(g.positions, g.normals, 8, caster, off)
    lay = tr.columns()
    assert len(lay.dense_cols) > 0 and lay.indptr[-1] > 0  # both storage kinds are exercised
    L = np.random.default_rng(2).normal(size=(tr.matrix.shape[1], 3))
    dense = tr.matrix.toarray().astype(np.float64)
    for k in (5, 40, "all"):
        Lk = truncate(L, k)
        ref = dense @ Lk
        for threads in (1, 2):
            assert _rel(relight_columns(lay, Lk, threads=threads), ref) < REL
        alb = np.array([0.5, 0.7, 0.9])
        assert _rel(relight(tr, Lk, alb, layout=True), ref * alb) < REL
        assert _rel(relight_simple(tr, Lk, alb), ref * alb) < REL


def test_transfer_roundtrips_keep_layout_fresh(tmp_path, small):
    scene, g, caster, off, T, rays = small
    tr = compute_transfer(g.positions, g.normals, 8, caster, off)
    tr.columns()
    tr.save(tmp_path / "t.npz")
    back = Transfer.load(tmp_path / "t.npz")
    sub = tr.subset(np.arange(0, tr.n, 2))
    L = np.random.default_rng(3).normal(size=(tr.matrix.shape[1], 3))
    assert _rel(relight(back, L, layout=True), relight_simple(tr, L)) < REL
    assert _rel(relight(sub, L, layout=True), relight_simple(tr, L)[::2]) < REL
