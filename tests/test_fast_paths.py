"""Fast paths give the same numbers as the simple ones (speed itself is measured by `prt-harness bench`).

Tests that take the ``backend`` fixture (tests/conftest.py) run once per backend configuration
available here and compare it with the reference (``prt.backends.use()``: numpy/scipy alone)."""
import sys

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

#: relight agreement between the backends' products and the reference (relative to the largest |B|):
#: the one result that differs in its bits between backends (prt/backends/__init__.py). The
#: reference ``csr @ L`` sums each row's K products in float32, the numba kernel in float64 and the
#: numpy column path in float32 in another order; a float32 sum of K terms is off by at most
#: (K - 1) * 2**-24 * sum_m |T_m L_m| (about sqrt(K) * 2**-24 of it in practice). Measured worst
#: case, numba kernel and numpy column path vs csr @ L, random-sign L (seeds 2-5), every truncation
#: of KS: 6.1e-7 on the 13 x 13 ground at R = 8 (K <= 186 non-zeros per row, these tests), 1.0e-6 on
#: 21 x 21 at R = 32 (K <= 2,203); sum_m |T_m L_m| <= 2.5 max |B| there. The bound for K = 186 is
#: 1.1e-5 of sum |T_m L_m|; 1e-5 of max |B| sits between the measurement and that bound.
RELIGHT_TOLERANCE = 1e-5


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
    T, rays = dense_transfer(g.positions, g.normals, 8, caster=caster, offset=off)
    return scene, g, caster, off, T, rays


def test_haar_fast_equals_pywavelets():
    x = np.random.default_rng(1).random((5, 6, 16, 16)).astype(np.float32)
    assert _rel(haar_cube_f32(x), haar_forward(x)) < REL


@pytest.mark.parametrize("threads,chunk", [(1, 7), (2, 16), (2, 1000)])
def test_pipelined_transfer_equals_simple(small, backend, threads, chunk):
    scene, g, caster, off, T, rays = small
    assert (T == 0).any() and (T > 0).any()  # the occluder shadows part of the ground
    ref = sparsify(haar_forward(T)).toarray()
    tr = compute_transfer(g.positions, g.normals, _ctx(8, off), caster=caster, chunk=chunk, threads=threads)
    assert tr.rays == rays
    assert tr.matrix.shape == ref.shape and tr.matrix.dtype == np.float32
    assert _rel(tr.matrix.toarray(), ref) < REL


#: lighting truncations checked: one term, a few, 200 (issue 6's figure), all, and none (empty L)
KS = (1, 5, 40, 200, "all", 0)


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
    """A relight ``got`` against its reference ``ref``: to RELIGHT_TOLERANCE, or exactly 0."""
    if not np.abs(ref).max():
        assert np.array_equal(got, np.zeros_like(got)), what
    else:
        assert _rel(got, ref) < RELIGHT_TOLERANCE, what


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
def test_numba_kernel_equals_dense_and_simple(small_transfer, backend, block):
    """The numba kernel where the backend has it (one vertex block and 11); without it, relight_numba
    refuses and ``layout=True`` takes the numpy column path."""
    from prt.relight.product import numba_kernel, relight_numba
    from prt.transfer.layout import ColumnLayout

    tr = small_transfer
    lay = ColumnLayout(tr.matrix, block=block)
    alb = np.array([0.5, 0.7, 0.9])
    alb_v = np.random.default_rng(5).random((tr.n, 3))
    assert (numba_kernel() is not None) == ("numba" in backend)  # a kernel that failed to load fails here
    for k, Lk, ref in _cases(tr):
        if "numba" in backend:
            for threads in (1, 2):
                got = relight_numba(lay, Lk, None, threads)
                assert got.dtype == np.float32 and got.shape == (tr.n, 3)
                _check(got, ref, f"numba k={k} threads={threads}")
            _check(relight_numba(lay, Lk, alb), ref * alb, f"numba albedo k={k}")
            _check(relight_numba(lay, Lk, alb_v), ref * alb_v, f"numba per-vertex albedo k={k}")
        with backends.use():
            simple = relight_simple(tr, Lk, alb).astype(np.float64)
        _check(relight(tr, Lk, alb, layout=True), simple, f"vs simple k={k}")
    if "numba" not in backend:
        with pytest.raises(RuntimeError, match="numba"):
            relight_numba(lay, np.zeros((tr.matrix.shape[1], 3)))


def test_relight_falls_back_without_numba(small_transfer, monkeypatch):
    """numba failing to import (as if not installed) leaves the numba backend unavailable even when
    asked for: the relight takes the numpy/scipy products, and relight_numba refuses."""
    import prt.relight.product as rl

    tr = small_transfer
    monkeypatch.setitem(sys.modules, "numba", None)  # as if numba failed to import
    alb = np.array([0.5, 0.7, 0.9])
    with backends.use("numba"):
        assert not backends.enabled("numba") and rl.numba_kernel() is None
        for k, Lk, ref in _cases(tr, seed=4):
            _check(relight(tr, Lk, alb, layout=True), ref * alb, f"fallback relight k={k}")
            assert np.array_equal(relight(tr, Lk, alb), relight_simple(tr, Lk, alb)), k  # the reference's choice
        with pytest.raises(RuntimeError, match="numba"):
            rl.relight_numba(tr.columns(), np.zeros((tr.matrix.shape[1], 3)))


def _fresh(tr):
    """A new Transfer with a copy of ``tr``'s matrix (no cached layout, no history)."""
    return Transfer(tr.matrix.copy(), tr.R, tr.rel_threshold)


def test_relight_result_depends_on_no_history(small_transfer, backend):
    """Relighting the same fresh Transfer twice, and a copy of it once, gives the same bits: the
    backend's choice of product (numba kernel over the column layout with numba, ``csr @ L``
    without), for every layout choice. (The first relight of a Transfer used to take the plain
    product and later ones the column layout.)"""
    from prt.relight.product import relight_numba

    L = np.random.default_rng(6).normal(size=(small_transfer.matrix.shape[1], 3))  # all terms
    alb = np.array([0.5, 0.7, 0.9])
    for layout in (None, True, False):
        tr = _fresh(small_transfer)
        first, second = relight(tr, L, alb, layout=layout), relight(tr, L, alb, layout=layout)
        copy = relight(_fresh(small_transfer), L, alb, layout=layout)
        assert np.array_equal(first, second) and np.array_equal(first, copy), layout
    tr = _fresh(small_transfer)
    if "numba" in backend:
        want = relight_numba(_fresh(small_transfer).columns(), L, alb)
    else:
        want = relight_simple(tr, L, alb)
    assert np.array_equal(relight(tr, L, alb), want)
    assert np.array_equal(relight(tr, L, alb, layout=False), relight_simple(tr, L, alb))


@pytest.mark.parametrize("layout", [None, True, False])
def test_relight_within_tolerance_of_reference(small_transfer, backend, layout):
    """Every backend's relight, every layout choice, is within RELIGHT_TOLERANCE of the reference
    backend's (``csr @ L``), with an RGB and a per-vertex albedo."""
    tr = small_transfer
    alb_v = np.random.default_rng(7).random((tr.n, 3))
    for k, Lk, _ in _cases(tr, seed=3):
        for alb in (np.array([0.5, 0.7, 0.9]), alb_v):
            with backends.use():
                ref = relight(tr, Lk, alb).astype(np.float64)
            got = relight(_fresh(tr), Lk, alb, layout=layout)
            assert got.dtype == np.float32 and got.shape == (tr.n, 3)
            _check(got, ref, f"k={k} albedo {alb.shape}")


def test_layout_storage_roundtrip(small_transfer):
    """The blocked sparse part (uint16 local rows) plus the dense block give back the matrix."""
    from prt.transfer.layout import ColumnLayout

    tr = small_transfer
    lay = ColumnLayout(tr.matrix, block=16)
    assert lay.srow.dtype == np.uint16 and lay.srow.max() < 16
    indptr, indices, data = lay.sparse_csc()
    back = sp.csc_matrix((data, indices, indptr), shape=lay.shape).toarray()
    back[:, lay.dense_cols] = lay.dense_columns().T
    assert np.array_equal(back, tr.matrix.toarray())
    cols = np.arange(lay.shape[1])
    assert lay.touched_bytes(cols) >= 4 * tr.nnz  # every value read at least once
    assert lay.touched_bytes(cols[:0]) == 0


@pytest.mark.parametrize("storage", ["float32", "float16"])
def test_block_major_dense_pieces_every_group_size(backend, storage):
    """The dense part is block-major: each vertex block's pieces one after the other (the last block short),
    and the relight sums every count of kept dense columns right: groups of eight, a group ending in four,
    the float64 tail of fewer than four, and chunks of ``F32_CHUNK`` (kd from 1 to 41: groups of four below
    half the dense columns, of eight from half on), on both paths and on the bench's baseline layout."""
    from prt.relight.product import dense_group, numba_kernel, relight_numba
    from prt.transfer.compact import CompactRows
    from prt.transfer.layout import ColumnLayout

    rng = np.random.default_rng(11)
    n, M, block = 37, 64, 16  # three blocks: 16, 16 and 5 rows
    fill = np.where(np.arange(M) < 48, 0.9, 0.1)  # 48 dense columns, 16 sparse
    A = (rng.normal(size=(n, M)) * (rng.random((n, M)) < fill)).astype(np.float32)
    stored = CompactRows.from_csr(sp.csr_matrix(A)) if storage == "float16" else sp.csr_matrix(A)
    exact = (stored.decoded() if storage == "float16" else stored).toarray().astype(np.float64)
    lay = ColumnLayout(stored, block=block)
    assert len(lay.dense_cols) == 48 and lay.dense.shape == (48 * n,)
    for b, (a, m) in enumerate([(0, 16), (16, 16), (32, 5)]):
        assert lay.block_rows(b) == (a, m)
        assert np.shares_memory(lay.dense_block(b), lay.dense) and lay.dense_block(b).shape == (48, m)
    codes = lay.dense_columns()
    back = codes.view(np.float16).astype(np.float64) * lay.scale if storage == "float16" else codes
    assert np.array_equal(back, exact[:, lay.dense_cols].T)
    base = ColumnLayout(stored, block=block, baseline=True)  # the bench's baseline: columns end to end
    assert np.array_equal(base.dense.reshape(48, n), lay.dense_columns())
    assert (dense_group(lay, 48), dense_group(lay, 24), dense_group(lay, 23), dense_group(base, 48)) == (8, 8, 4, 4)
    assert np.array_equal(base.dense_block(1), lay.dense_block(1))
    L = rng.normal(size=(M, 3))
    for kd in (1, 3, 4, 7, 8, 12, 13, 32, 33, 36, 41):
        Lk = np.zeros_like(L)
        Lk[lay.dense_cols[:kd]] = L[lay.dense_cols[:kd]]
        Lk[lay.sparse_cols[::3]] = L[lay.sparse_cols[::3]]
        ref = exact @ Lk
        _check(relight_columns(lay, Lk, use_numba=False), ref, f"fallback kd={kd}")
        if numba_kernel() is not None:
            one = relight_numba(lay, Lk, threads=1)
            _check(one, ref, f"numba kd={kd}")
            assert np.array_equal(one, relight_numba(lay, Lk, threads=3)), kd  # the same bits on any thread count
            on_base = relight_numba(base, Lk, threads=2)
            _check(on_base, ref, f"numba baseline kd={kd}")
            if dense_group(lay, kd) == 4:  # the same operations in another memory order: the same bits
                assert np.array_equal(one, on_base), kd
        _check(relight_columns(base, Lk, use_numba=False), ref, f"fallback baseline kd={kd}")


def test_transfer_roundtrips_keep_layout_fresh(tmp_path, small, backend):
    scene, g, caster, off, T, rays = small
    tr = compute_transfer(g.positions, g.normals, _ctx(8, off), caster=caster)
    tr.columns()
    tr.save(tmp_path / "t.npz")
    back = Transfer.load(tmp_path / "t.npz")
    sub = tr.subset(np.arange(0, tr.n, 2))
    L = np.random.default_rng(3).normal(size=(tr.matrix.shape[1], 3))
    assert _rel(relight(back, L, layout=True), relight_simple(tr, L)) < RELIGHT_TOLERANCE
    assert _rel(relight(sub, L, layout=True), relight_simple(tr, L)[::2]) < RELIGHT_TOLERANCE


@pytest.mark.parametrize("threads,chunk", [(1, 5), (2, 16)])
def test_numba_transfer_equals_numpy_path(small, backend, threads, chunk):
    """Each backend's precompute kernels cast the same rays and give the reference (numpy chunk
    path) sparsity pattern and values bit for bit (same float32 operations in the same order)."""
    import prt.transfer.precompute as T

    assert (T._kernels() is not None) == ("numba" in backend)  # a kernel that failed to load fails here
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

def _fused_kernels():
    """The numba transfer kernel module with the fused (Embree-tracing) kernel; skips where the
    ``numba+embree`` configuration is not available here."""
    import prt.transfer.precompute as T

    if not backends.available("embree"):
        pytest.skip("no numba or no loadable Embree 4 library: rays go through embreex")
    with backends.use("numba", "embree"):
        k = T._kernels()
    assert k is not None, "the numba transfer kernels failed to load"
    # the library is there, so the self-check must have passed: a silent fallback would hide a bug
    assert k.FUSED, "the fused kernel's self-check against embreex failed"
    return k


@pytest.mark.parametrize("R,grid,threads,chunk", [(8, 13, 1, 5), (8, 13, 2, 16), (32, 21, 2, 64)])
def test_fused_transfer_equals_embreex_and_numpy_paths(backend, R, grid, threads, chunk):
    """Each backend (numba+embree: packets traced from the kernel; numba: the kernels over embreex's
    answers) gives the reference's (numpy path) matrix, ray count and squared row norms bit for bit
    (same rays, same answers, same float32 operations)."""
    import prt.refine.criteria as C
    import prt.transfer.precompute as T

    k = T._kernels()
    assert (k is not None) == ("numba" in backend)
    if "embree" in backend:
        assert k.FUSED, "the fused kernel's self-check against embreex failed"
    scene = default_scene(grid)
    g = scene.objects[0]
    caster, off = scene_caster(scene), ray_offset(scene.scale())
    before = caster.rays_cast
    got = compute_transfer(g.positions, g.normals, _ctx(R, off), caster=caster, chunk=chunk, threads=threads)
    assert caster.rays_cast - before == got.rays  # every path counts the rays it traced
    with backends.use():
        before = caster.rays_cast
        ref = compute_transfer(g.positions, g.normals, _ctx(R, off), caster=caster, chunk=chunk, threads=threads)
        assert caster.rays_cast - before == ref.rays
    assert got.rays > 0 and (got.matrix.data != 0).all()
    assert got.rays == ref.rays
    for a in ("indptr", "indices", "data"):
        assert np.array_equal(getattr(got.matrix, a), getattr(ref.matrix, a)), a
    assert np.array_equal(got.sqnorms, ref.sqnorms)
    assert np.array_equal(got.sqnorms, C.row_sqnorms(got.matrix))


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

    k = _fused_kernels()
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


def test_store_precompute_equals_plain(small, backend):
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


def test_compact_store_precompute_equals_plain(small, backend):
    """compute_transfer(store=CompactRowStore) appends the very codes of the plain float16 call and returns
    its rows as a view of the store (the refinement's one buffer); a float32 precompute refuses such a store."""
    import dataclasses

    from prt.transfer.compact import CompactRowStore

    scene, g, caster, off, dense, rays = small
    ctx = dataclasses.replace(_ctx(8, off), storage="float16")
    plain = compute_transfer(g.positions, g.normals, ctx, caster=caster, chunk=9)
    head = compute_transfer(g.positions[:20], g.normals[:20], ctx, caster=caster)
    store = CompactRowStore(head.stored, rows_hint=len(g.positions) + 20)
    tail = compute_transfer(g.positions, g.normals, ctx, caster=caster, chunk=9, store=store)
    assert np.shares_memory(tail.stored.codes, store.codes)  # no second copy of the rows
    plain_i, head_i = plain.stored.in_kind("indices"), head.stored.in_kind("indices")  # the store's kind
    for name in ("codes", "indices", "indptr", "scale"):
        np.testing.assert_array_equal(getattr(tail.stored, name), getattr(plain_i, name))
        np.testing.assert_array_equal(getattr(store.rows(20), name), getattr(plain_i, name))
        np.testing.assert_array_equal(getattr(store.rows(0, 20), name), getattr(head_i, name))
    assert np.array_equal(tail.sqnorms, plain.sqnorms) and tail.rays == plain.rays
    assert (store.view().decoded() != sp.vstack([head.matrix, plain.matrix]).tocsr()).nnz == 0
    with pytest.raises(ValueError, match="float16"):
        compute_transfer(g.positions[:3], g.normals[:3], _ctx(8, off), caster=caster, store=store)
