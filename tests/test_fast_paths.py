"""Fast paths give the same numbers as the simple ones (speed itself is measured by `prt-harness bench`)."""
import numpy as np
import pytest
import scipy.sparse as sp

from prt import backends
from prt.basis.wavelet import haar_cube_f32, haar_forward
from prt.lighting.coefficients import truncate
from prt.relight.product import relight, relight_columns, relight_simple
from prt.scene.model import default_scene
from prt.transfer.context import PrecomputeContext, scene_caster
from prt.transfer.matrix import Transfer, sparsify
from prt.transfer.precompute import compute_transfer, dense_transfer, ray_offset

#: fast vs simple agreement asked of issue 6 (relative to the largest magnitude); float32 rounding of
#: a different summation order is ~1e-7 per term, so 1e-5 leaves room for thousands of terms
REL = 1e-5


def _ctx(R, off):
    return PrecomputeContext(R=R, ray_offset=off)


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
    tr = compute_transfer(g.positions, g.normals, _ctx(8, off), caster=caster, chunk=chunk, threads=threads)
    assert tr.rays == rays
    assert tr.matrix.shape == ref.shape and tr.matrix.dtype == np.float32
    assert _rel(tr.matrix.toarray(), ref) < REL


#: lighting truncations checked: one term, a few, 200 (issue 6's figure), all, and none (empty L)
KS = (1, 5, 40, 200, "all", 0)


def _numba_or_skip():
    from prt.relight.product import numba_kernel

    if numba_kernel() is None:
        pytest.skip("numba not importable (or the numba backend off): only the scipy fallback is exercised")


@pytest.fixture(scope="module")
def small_transfer(small):
    scene, g, caster, off, T, rays = small
    return compute_transfer(g.positions, g.normals, _ctx(8, off), caster=caster)


def _cases(tr, seed=2):
    """(k, Lk, float64 reference T @ Lk) with L from a normal distribution (signs of both kinds)."""
    L = np.random.default_rng(seed).normal(size=(tr.matrix.shape[1], 3))
    dense = tr.matrix.toarray().astype(np.float64)
    for k in KS:
        Lk = truncate(L, k)
        yield k, Lk, dense @ Lk


def _check(got, ref, what):
    if not np.abs(ref).max():
        assert np.array_equal(got, np.zeros_like(got)), what
    else:
        assert _rel(got, ref) < REL, what


@pytest.mark.parametrize("block", [1024, 16])
def test_column_layout_relight_equals_dense(small_transfer, block):
    """Fallback and numba kernel over one vertex block and over many (block 16: 11 blocks)."""
    from prt.transfer.layout import ColumnLayout

    tr = small_transfer
    lay = ColumnLayout(tr.matrix, block=block)
    assert len(lay.dense_cols) > 0 and len(lay.sval) > 0  # both storage kinds are exercised
    for k, Lk, ref in _cases(tr):
        for threads in (1, 2):
            _check(relight_columns(lay, Lk, threads=threads, use_numba=False), ref, f"fallback k={k}")
        _check(relight_simple(tr, Lk), ref, f"simple k={k}")


@pytest.mark.parametrize("block", [1024, 16])
def test_numba_kernel_equals_dense_and_simple(small_transfer, block):
    from prt.relight.product import relight_numba
    from prt.transfer.layout import ColumnLayout

    _numba_or_skip()
    tr = small_transfer
    lay = ColumnLayout(tr.matrix, block=block)
    alb = np.array([0.5, 0.7, 0.9])
    alb_v = np.random.default_rng(5).random((tr.n, 3))
    for k, Lk, ref in _cases(tr):
        for threads in (1, 2):
            got = relight_numba(lay, Lk, None, threads)
            assert got.dtype == np.float32 and got.shape == (tr.n, 3)
            _check(got, ref, f"numba k={k} threads={threads}")
        _check(relight_numba(lay, Lk, alb), ref * alb, f"numba albedo k={k}")
        _check(relight_numba(lay, Lk, alb_v), ref * alb_v, f"numba per-vertex albedo k={k}")
        _check(relight(tr, Lk, alb, layout=True), relight_simple(tr, Lk, alb).astype(np.float64), f"vs simple k={k}")


def test_relight_falls_back_without_numba(small_transfer, monkeypatch):
    import prt.relight.product as rl

    tr = small_transfer
    monkeypatch.setitem(rl._NUMBA, "kernel", None)  # as if numba failed to import
    alb = np.array([0.5, 0.7, 0.9])
    for k, Lk, ref in _cases(tr, seed=4):
        _check(relight(tr, Lk, alb, layout=True), ref * alb, f"fallback relight k={k}")
    with pytest.raises(RuntimeError, match="numba"):
        rl.relight_numba(tr.columns(), np.zeros((tr.matrix.shape[1], 3)))


def test_layout_storage_roundtrip(small_transfer):
    """The blocked sparse part (uint16 local rows) plus the dense block give back the matrix."""
    from prt.transfer.layout import ColumnLayout

    tr = small_transfer
    lay = ColumnLayout(tr.matrix, block=16)
    assert lay.srow.dtype == np.uint16 and lay.srow.max() < 16
    indptr, indices, data = lay.sparse_csc()
    back = sp.csc_matrix((data, indices, indptr), shape=lay.shape).toarray()
    back[:, lay.dense_cols] = lay.dense.T
    assert np.array_equal(back, tr.matrix.toarray())
    cols = np.arange(lay.shape[1])
    assert lay.touched_bytes(cols) >= 4 * tr.nnz  # every value read at least once
    assert lay.touched_bytes(cols[:0]) == 0


def test_transfer_roundtrips_keep_layout_fresh(tmp_path, small):
    scene, g, caster, off, T, rays = small
    tr = compute_transfer(g.positions, g.normals, _ctx(8, off), caster=caster)
    tr.columns()
    tr.save(tmp_path / "t.npz")
    back = Transfer.load(tmp_path / "t.npz")
    sub = tr.subset(np.arange(0, tr.n, 2))
    L = np.random.default_rng(3).normal(size=(tr.matrix.shape[1], 3))
    assert _rel(relight(back, L, layout=True), relight_simple(tr, L)) < REL
    assert _rel(relight(sub, L, layout=True), relight_simple(tr, L)[::2]) < REL


@pytest.mark.parametrize("threads,chunk", [(1, 5), (2, 16)])
def test_numba_transfer_equals_numpy_path(small, monkeypatch, threads, chunk):
    """The numba precompute kernels cast the same rays and give the numpy chunk path's sparsity
    pattern and values bit for bit (same float32 operations in the same order)."""
    import prt.transfer.precompute as T

    if T._kernels() is None:
        pytest.skip("numba not importable (or the numba backend off): only the numpy path is exercised")
    scene, g, caster, off, dense, rays = small
    fast = compute_transfer(g.positions, g.normals, _ctx(8, off), caster=caster, chunk=chunk, threads=threads)
    with backends.use():
        slow = compute_transfer(g.positions, g.normals, _ctx(8, off), caster=caster, chunk=chunk, threads=threads)
    assert fast.rays == slow.rays == rays
    for a in ("indptr", "indices", "data"):
        assert np.array_equal(getattr(fast.matrix, a), getattr(slow.matrix, a)), a
    ref = sparsify(haar_forward(dense)).toarray()
    assert _rel(fast.matrix.toarray(), ref) < REL
    free = compute_transfer(g.positions, g.normals, _ctx(8, off), caster=None, chunk=chunk, threads=threads)  # V = 1
    assert free.rays == 0
    assert _rel(free.matrix.toarray(), sparsify(haar_forward(dense_transfer(g.positions, g.normals, 8)[0])).toarray()) < REL


# --- the fused precompute: rays traced by Embree's rtcOccluded8 from inside the numba kernel -------

def _fused_or_skip():
    import prt.transfer.precompute as T
    from prt.backends.embree import library_path

    k = T._kernels()
    if k is None:
        pytest.skip("numba not importable (or the numba backend off): no fused kernel")
    if library_path() is None:
        pytest.skip("no loadable Embree 4 library (or the embree backend off): rays go through embreex")
    # the library is there, so the self-check must have passed: a silent fallback would hide a bug
    assert k.FUSED, "the fused kernel's self-check against embreex failed"
    return k


@pytest.mark.parametrize("R,grid,threads,chunk", [(8, 13, 1, 5), (8, 13, 2, 16), (32, 21, 2, 64)])
def test_fused_transfer_equals_embreex_and_numpy_paths(monkeypatch, R, grid, threads, chunk):
    """Packets traced from the kernel give the embreex-traced kernels' and the numpy path's matrix,
    ray count and squared row norms bit for bit (same rays, same answers, same float32 operations)."""
    import prt.refine.criteria as C
    import prt.transfer.precompute as T

    _fused_or_skip()
    scene = default_scene(grid)
    g = scene.objects[0]
    caster, off = scene_caster(scene), ray_offset(scene.scale())
    runs = {}
    for name, numba, direct in (("fused", True, True), ("embreex", True, False), ("numpy", False, False)):
        monkeypatch.setattr(backends, "_OVERRIDE", [frozenset(n for n, on in (("numba", numba), ("embree", direct)) if on)])
        before = caster.rays_cast
        runs[name] = compute_transfer(g.positions, g.normals, _ctx(R, off), caster=caster, chunk=chunk, threads=threads)
        assert caster.rays_cast - before == runs[name].rays  # every path counts the rays it traced
    fused = runs["fused"]
    assert fused.rays > 0 and (fused.matrix.data != 0).all()
    for name in ("embreex", "numpy"):
        other = runs[name]
        assert other.rays == fused.rays, name
        for a in ("indptr", "indices", "data"):
            assert np.array_equal(getattr(fused.matrix, a), getattr(other.matrix, a)), (name, a)
        assert np.array_equal(fused.sqnorms, other.sqnorms), name
    assert np.array_equal(fused.sqnorms, C.row_sqnorms(fused.matrix))


def _random_rays(rng, lo, hi, n):
    o = rng.uniform(lo, hi, size=(n, 3)).astype(np.float32)
    d = rng.normal(size=(n, 3))
    return o, (d / np.linalg.norm(d, axis=1, keepdims=True)).astype(np.float32)


def test_direct_packets_answer_as_embreex_on_a_real_mesh(assets):
    """Ray by ray, rtcOccluded8 packets over the direct scene answer as embreex's rtcOccluded1 loop,
    on the Stanford bunny at resolution 3 (3,851 triangles; 200,000 rays from in and around its
    bounding box in random directions, so packets are incoherent; 15 % of them are occluded)."""
    import trimesh

    from prt.geometry.raytrace import RayCaster

    k = _fused_or_skip()
    path = assets / "meshes" / "bun_zipper_res3.ply"
    if not path.exists():
        pytest.skip(f"{path} is absent")
    m = trimesh.load(path, force="mesh", process=False)
    caster = RayCaster([(m.vertices, m.faces)], threads=1)
    ds = caster.direct_scene()
    assert ds is not None
    lo, hi = m.bounds[0] - 0.05, m.bounds[1] + 0.05
    o, d = _random_rays(np.random.default_rng(7), lo, hi, 200_000)
    ref = caster.scene.run(o, d, query="OCCLUDED")
    codes = np.empty(len(o), np.int32)
    k.trace_rays8(ds.ptr, ds.args.ctypes.data, o, d, codes, *k.ray8_buffer())
    assert 0.1 < np.mean(ref == 0) < 0.9  # a real mix of hits and misses
    assert np.array_equal(codes, ref), f"{np.count_nonzero(codes != ref)} of {len(o)} rays answered differently"


def test_store_precompute_equals_plain(small):
    """compute_transfer(store=...) appends the same rows (and returns them as a view) as the plain call."""
    from prt.transfer.store import RowStore

    scene, g, caster, off, dense, rays = small
    plain = compute_transfer(g.positions, g.normals, _ctx(8, off), caster=caster, chunk=9)
    head = compute_transfer(g.positions[:20], g.normals[:20], _ctx(8, off), caster=caster)
    store = RowStore(head.matrix, rows_hint=len(g.positions) + 20)
    tail = compute_transfer(g.positions, g.normals, _ctx(8, off), caster=caster, chunk=9, store=store)
    assert (tail.matrix != plain.matrix).nnz == 0 and tail.rays == plain.rays
    assert np.shares_memory(tail.matrix.data, store.data)  # no second copy of the rows
    both = store.final()
    assert (both[:20] != head.matrix).nnz == 0 and (both[20:] != plain.matrix).nnz == 0
    assert np.array_equal(tail.sqnorms, plain.sqnorms)
    few = store.rows(store.n - 3)  # a small part of the buffer: still a view, still right
    assert np.shares_memory(few.data, store.data) and (few != plain.matrix[-3:]).nnz == 0
    with pytest.raises(ValueError, match="columns"):
        compute_transfer(g.positions[:3], g.normals[:3], _ctx(4, off), caster=caster, store=store)
