"""The numba edge-term kernels against the scipy code they replace, and the refinement's row store.

The kernels are written to reproduce scipy's arithmetic (same products, same summation order), so
the refinement selects the same triangles with or without numba; the tests check the edge terms to
``EDGE_RTOL`` as the contract, and the refined mesh for identity as the consequence that matters.
Tests that take the ``backend`` fixture (tests/conftest.py) run once per backend configuration
available here, against the reference (``prt.backends.use()``).
"""
import sys

import numpy as np
import pytest
import scipy.sparse as sp

from prt import backends
from prt.config import PRTConfig
from prt.refine import criteria
from prt.refine.adaptive import refine_scene
from prt.refine.config import RefineConfig
from prt.scene.model import default_scene
from prt.transfer.store import RowStore

#: fast vs scipy edge terms: the contract of the fast path (both sum float32 products; the kernel
#: reproduces scipy's order, so the measured difference is 0)
EDGE_RTOL = 1e-6
#: absolute floor for edge terms of (near-)identical rows, whose value is float32 cancellation noise
#: of order 1e-3 * ||row|| (see paper_edge_terms); rows here have norms ~ 10-100
EDGE_ATOL = 1e-6

def _random_csr(rng, n, M, dtype=np.float32, max_fill=0.6):
    """Rows of 0..max_fill*M non-zeros, log-normal magnitudes, 1 % explicit zeros, some empty rows."""
    rows = [np.sort(rng.choice(M, rng.integers(0, int(M * rng.random() * max_fill) + 1), replace=False))
            for _ in range(n)]
    rows[0] = rows[0][:0]
    indptr = np.concatenate([[0], np.cumsum([len(r) for r in rows])]).astype(np.int32)
    ind = np.concatenate(rows).astype(np.int32)
    data = (rng.normal(size=len(ind)) * np.exp(2 * rng.normal(size=len(ind)))).astype(dtype)
    data[rng.random(len(data)) < 0.01] = 0
    return sp.csr_matrix((data, ind, indptr), shape=(n, M))


def _both(m, a, b):
    """Edge terms and squared row norms under the active backend and under the reference."""
    fast = criteria.paper_edge_terms(m, a, b)
    sq_fast = criteria.row_sqnorms(m)
    with backends.use():
        slow = criteria.paper_edge_terms(m, a, b)
        sq_slow = criteria.row_sqnorms(m)
    return fast, slow, sq_fast, sq_slow


@pytest.mark.parametrize("M,dtype", [(384, np.float32), (6144, np.float32), (20000, np.float32),
                                     (1536, np.float64)])
def test_fast_edge_terms_match_scipy(backend, M, dtype):
    """Each backend against the scipy code: row lengths from 0 to > 8,192 (numpy's pairwise blocks
    of 8 and 128, halving above), sorted and unsorted edge lists, identical rows (cancellation)."""
    rng = np.random.default_rng(M)
    m = _random_csr(rng, 300, M, dtype)
    a = rng.integers(0, 300, 3000)
    b = rng.integers(0, 300, 3000)
    a[:50] = b[:50]  # identical rows: the noisy cancellation case
    for aa, bb in ((a, b), (np.sort(a), b)):
        fast, slow, sq_fast, sq_slow = _both(m, aa, bb)
        assert criteria._fast_ok(m) == ("numba" in backend)  # the kernels run exactly where enabled
        np.testing.assert_allclose(fast, slow, rtol=EDGE_RTOL, atol=EDGE_ATOL)
        np.testing.assert_allclose(sq_fast, sq_slow, rtol=EDGE_RTOL)
    assert slow.max() > 0 and (slow > 0).mean() > 0.5  # not a vacuous comparison


def test_fast_edge_terms_by_hand():
    """Eq. 4's edge term on a hand-made pair (the by-hand tests in test_refine run through both paths too)."""
    T = sp.csr_matrix(np.array([[1.0, 0.0, 2.0, 0.0], [0.0, 1.0, 2.0, 3.0]], np.float32))
    got = criteria.paper_edge_terms(T, [0, 1], [1, 0])
    np.testing.assert_allclose(got, [np.sqrt(1 + 1 + 0 + 9)] * 2, rtol=EDGE_RTOL)


def test_non_canonical_falls_back_to_scipy():
    m = sp.csr_matrix((np.array([1.0, 2.0, 3.0], np.float32), np.array([2, 0, 1]), np.array([0, 2, 3])),
                      shape=(2, 3))
    m.has_sorted_indices = False
    assert not criteria._fast_ok(m)
    np.testing.assert_allclose(criteria.paper_edge_terms(m, [0], [1]), [np.sqrt(2.0 ** 2 + 3.0 ** 2 + 1.0 ** 2)], rtol=EDGE_RTOL)


def test_refinement_identical_with_and_without_numba(backend):
    """Same vertices, same faces, same transfer under each backend as under the reference: the fast
    paths change no decision."""
    scene = default_scene(grid_vertices=11, width=24, height=24)
    cfg = RefineConfig(method="adaptive", criterion="paper", vertices=700, alpha=1.0)
    fast = refine_scene(scene, cfg, PRTConfig(R=8))
    with backends.use():
        slow = refine_scene(scene, cfg, PRTConfig(R=8))
    of, os_ = fast.scene.objects[fast.index], slow.scene.objects[slow.index]
    assert of.n_vertices == os_.n_vertices == 700
    np.testing.assert_array_equal(of.faces, os_.faces)
    np.testing.assert_array_equal(of.positions, os_.positions)
    assert (fast.transfer.matrix != slow.transfer.matrix).nnz == 0


def test_row_store_equals_vstack():
    rng = np.random.default_rng(3)
    blocks = [_random_csr(rng, n, 200) for n in (5, 1, 17, 40)]
    for hint in (None, 30, 200):
        st = RowStore(blocks[0], rows_hint=hint)
        for B in blocks[1:]:
            st.append(B)
            want = sp.vstack(blocks[:blocks.index(B) + 1]).tocsr()
            got = st.csr()
            assert got.shape == want.shape and (got != want).nnz == 0
        fin = st.final()
        assert fin.dtype == np.float32 and (fin != sp.vstack(blocks).tocsr()).nnz == 0


def test_without_numba_the_scipy_code_runs(monkeypatch):
    """numba failing to import leaves the scipy code, with the same numbers, even with the numba
    backend asked for; and a kernel module that fails to import loads as None (no exception)."""
    rng = np.random.default_rng(5)
    m = _random_csr(rng, 50, 384)
    a, b = rng.integers(0, 50, 200), rng.integers(0, 50, 200)
    want = criteria.paper_edge_terms(m, a, b)
    monkeypatch.setitem(sys.modules, "numba", None)
    monkeypatch.setitem(sys.modules, "prt.backends.edge_kernels", None)
    with backends.use("numba"):
        assert criteria._kernels() is None and criteria.warmup() == 0.0 and not criteria._fast_ok(m)
        np.testing.assert_allclose(criteria.paper_edge_terms(m, a, b), want, rtol=EDGE_RTOL, atol=EDGE_ATOL)
    assert criteria._load_kernels.__wrapped__() is None  # the uncached loader: the import fails


@pytest.mark.parametrize("K", [None, 1, 7, 72])
def test_float16_rows_give_the_bits_of_their_decoded_rows(backend, K):
    """The criteria read float16 rows as stored (:class:`CompactRows`, decoded where the kernels use them):
    row norms, edge dots and ``T @ L`` (one lighting ``L (M,)``, or K columns) have exactly the bits they
    have on the decoded float32 rows, and those of scipy there. Rows of 0 to ~230 non-zeros: every remainder
    of the kernels' four-at-a-time sums."""
    from prt.transfer.compact import CompactRows

    rng = np.random.default_rng(11)
    m = _random_csr(rng, 120, 384)
    c = CompactRows.from_csr(m)
    d = c.decoded()
    a, b = rng.integers(0, 120, 900), rng.integers(0, 120, 900)
    if K is None:  # paper: norms and edge terms
        np.testing.assert_array_equal(criteria.row_sqnorms(c), criteria.row_sqnorms(d))
        np.testing.assert_array_equal(criteria.paper_edge_terms(c, a, b), criteria.paper_edge_terms(d, a, b))
        with backends.use():
            np.testing.assert_array_equal(criteria.paper_edge_terms(c, a, b), criteria.paper_edge_terms(d, a, b))
        return
    L = rng.normal(size=(384, K)) * np.exp(rng.normal(size=(384, 1)))
    L = L[:, 0] if K == 1 else L  # K = 1: one lighting's luminance, (M,)
    # scipy's csr_matvec (one lighting: in float64) or csr_matvecs on the float32 rows and a family's columns
    # rounded to float32 (criteria.family_columns; summed in float32: criteria.RELIT_FAMILY_DTYPE)
    want = np.asarray(d.astype(np.float64) @ L if L.ndim == 1 else d @ np.float32(L), np.float64)
    np.testing.assert_array_equal(criteria.relit(c, L), want)
    np.testing.assert_array_equal(criteria.relit(d, L), want)
    assert np.abs(want).max() > 0 and len(set(np.diff(m.indptr) % 4)) == 4  # all remainders occur


def test_family_products_in_float32_are_within_the_sum_bound(backend, monkeypatch):
    """A family's ``T @ L`` on float32 rows is summed in float32 (:data:`criteria.RELIT_FAMILY_DTYPE`): each
    entry within the classical inner-product bound ``|s - s_exact| <= gamma_n * sum_j |t_j l_j|`` with
    ``gamma_n = n u / (1 - n u)``, ``u = 2^-24``, ``n`` the row's non-zeros (Higham, Accuracy and Stability of
    Numerical Algorithms, 2nd ed., section 3.1), against the float64 sum (itself within the same bound with
    ``u = 2^-53``); and with the type set to float64 the float64 sum, scipy's on ``float64(L)``, bit for bit."""
    rng = np.random.default_rng(12)
    m = _random_csr(rng, 120, 384)
    L = rng.normal(size=(384, 9)) * np.exp(rng.normal(size=(384, 1)))
    Lr = criteria.family_columns(L)
    exact = np.asarray(m.astype(np.float64) @ Lr)  # each product exact, the sum rounded in float64 only
    n = np.diff(m.indptr)[:, None]

    def gamma(u):
        return n * u / (1 - n * u)

    size = np.asarray(abs(m).astype(np.float64) @ np.abs(Lr))
    got = criteria.relit(m, L)
    assert np.all(np.abs(got - exact) <= (gamma(2.0 ** -24) + gamma(2.0 ** -53)) * size)
    assert np.any(got != exact)  # summed in float32 indeed
    monkeypatch.setattr(criteria, "RELIT_FAMILY_DTYPE", np.float64)
    np.testing.assert_array_equal(criteria.relit(m, L), exact)


@pytest.mark.parametrize("half", [False, True])
def test_family_products_in_float32_keep_their_bits_under_power_of_two_scales(backend, half):
    """The float32 sums run on the columns scaled to a largest magnitude in [0.5, 1): a lighting times 2^120
    (whose unscaled products would overflow float32) or 2^-60 gives the radiance times the same power, bit for
    bit (and the float32 sums of the unscaled columns where they neither overflow nor underflow)."""
    from prt.transfer.compact import CompactRows

    rng = np.random.default_rng(14)
    m = _random_csr(rng, 60, 96)
    rows = CompactRows.from_csr(m) if half else m
    L = rng.normal(size=(96, 6)) * np.exp(rng.normal(size=(96, 1)))
    base = criteria.relit(rows, L)
    d = rows.decoded() if half else m
    np.testing.assert_array_equal(base, np.asarray(d @ np.float32(L), np.float64))
    assert np.abs(d).max() * np.abs(L).max() * 2.0 ** 120 > np.finfo(np.float32).max  # unscaled: overflow
    for k in (120, -60):
        np.testing.assert_array_equal(criteria.relit(rows, np.ldexp(L, k)), np.ldexp(base, k))


@pytest.mark.parametrize("half", [False, True])
def test_family_rows_whose_float32_sums_overflow_are_summed_in_float64(backend, half):
    """Rows whose values are near float32's largest (products finite, sums not): those rows are summed in
    float64 (finite, scipy's bits on ``float64(L)``), the others in float32 as before; float16 rows and their
    decoded rows alike."""
    from prt.transfer.compact import CompactRows

    rng = np.random.default_rng(13)
    m = _random_csr(rng, 30, 96, max_fill=0.9)
    big = np.diff(m.indptr) >= 40
    big[:5] = False
    assert big.sum() >= 3
    for r in np.flatnonzero(big):  # >= 40 values of 0.5e38..1e38, columns of 1..2 scaled to at least 0.25:
        a, b = m.indptr[r], m.indptr[r + 1]  # every partial sum beyond the 10th past float32's largest
        m.data[a:b] = (rng.uniform(0.5, 1.0, b - a) * 1e38).astype(np.float32)
    L = rng.uniform(1.0, 2.0, size=(96, 5))
    rows = CompactRows.from_csr(m) if half else m
    d = rows.decoded() if half else m
    op = criteria.relit_operand(L)
    got = criteria.relit(rows, L)
    assert np.all(np.isfinite(got)) and np.abs(got[big]).max() > np.finfo(np.float32).max
    np.testing.assert_array_equal(got[big], np.asarray(d[np.flatnonzero(big)].astype(np.float64) @ op.values))
    small = np.flatnonzero(~big)
    np.testing.assert_array_equal(got[small], np.ldexp(np.asarray(d[small] @ op.scaled, np.float64), op.shift))
    np.testing.assert_array_equal(criteria.relit(d, L), got)


@pytest.mark.parametrize("K", [1, 7, 72, 200])
def test_family_edge_terms_have_numpys_bits(backend, K):
    """The family edge term ``sqrt(mean_k d_k^2)`` from its kernel has the bits of numpy's
    ``np.sqrt(np.mean(d * d, axis=1))`` (its pairwise reduction over a row, blocks of 8 and 128 included)."""
    rng = np.random.default_rng(K)
    rad = rng.normal(size=(300, K)) * np.exp(3 * rng.normal(size=(300, 1)))
    a, b = rng.integers(0, 300, 2000), rng.integers(0, 300, 2000)
    d = rad[a] - rad[b]
    want = np.sqrt(np.mean(d * d, axis=1))
    np.testing.assert_array_equal(criteria.family_edge_terms(None, a, b, radiance=rad), want)
    assert want.max() > 0


@pytest.mark.parametrize("block_bytes", [1, 4 * 72 * 5, 1 << 18])
@pytest.mark.parametrize("work", [criteria.RELIT_WORK, 72 * 400])
def test_relit_column_blocks_keep_the_bits(backend, monkeypatch, block_bytes, work):
    """``T @ L`` swept in column blocks (one column, five, all of M = 384 at once: each row's cursor carries
    on from block to block), in one block of rows or in blocks of a few rows on the thread pool, has the
    bits of scipy's one sum per row in index order (in float32: :data:`criteria.RELIT_FAMILY_DTYPE`), on
    float16 and float32 rows."""
    from prt.transfer.compact import CompactRows

    monkeypatch.setattr(criteria, "RELIT_L_BLOCK_BYTES", block_bytes)
    monkeypatch.setattr(criteria, "RELIT_WORK", work)
    rng = np.random.default_rng(5)
    m = _random_csr(rng, 90, 384)
    c = CompactRows.from_csr(m)
    d = c.decoded()
    L = rng.normal(size=(384, 72)) * np.exp(rng.normal(size=(384, 1)))
    want = np.asarray(d @ np.float32(L), np.float64)
    np.testing.assert_array_equal(criteria.relit(c, L), want)
    np.testing.assert_array_equal(criteria.relit(d, L), want)
    assert np.abs(want).max() > 0


@pytest.mark.parametrize("block_bytes", [1, 1 << 18])
def test_relit_family_beyond_float32_stays_float64(backend, monkeypatch, block_bytes):
    """Lighting columns beyond float32's range are not rounded (they would overflow): the product runs on the
    float64 columns, finite, with scipy's bits, in one column block or one column per block."""
    monkeypatch.setattr(criteria, "RELIT_L_BLOCK_BYTES", block_bytes)
    rng = np.random.default_rng(8)
    m = _random_csr(rng, 40, 96)
    L = rng.normal(size=(96, 5)) * 1e300
    assert np.array_equal(criteria.family_columns(L), L)
    got = criteria.relit(m, L)
    assert np.all(np.isfinite(got)) and np.abs(got).max() > 1e300
    np.testing.assert_array_equal(got, np.asarray(m.astype(np.float64) @ L, np.float64))


def test_relit_bad_shapes(backend):
    """A lighting of the wrong length is a ValueError (not rows silently cut short); a family of no
    lightings gives no columns; a column index beyond L (a broken CSR) is an error in the kernel too."""
    rng = np.random.default_rng(9)
    m = _random_csr(rng, 20, 64)
    with pytest.raises(ValueError, match="64 columns"):
        criteria.relit(m, np.ones((63, 3)))
    assert criteria.relit(m, np.ones((64, 0))).shape == (20, 0)
    k = criteria._kernels()
    if k is not None:
        ip, ix = np.array([0, 3], np.int32), np.array([1, 5, 2], np.int32)  # index 5 of 4 columns
        with pytest.raises(IndexError):
            k.times_dense(ip, ix, np.ones(3, np.float32), np.zeros(0, np.float32), np.ones((4, 2)),
                          np.empty((1, 2)), 2)
