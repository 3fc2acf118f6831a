"""The relight's tile layout (prt/transfer/blocks.py): the spatial row order, each tile's choice of dense
and sparse columns, the values it stores, the tile kernel and the numpy/scipy path against the float64
product, and the row order a Transfer carries through save, load, subset and vstack."""
import numpy as np
import pytest
import scipy.sparse as sp

from prt.errors import InputError
from prt.relight.product import _tile_args, numba_kernel, relight, relight_columns, relight_numba
from prt.transfer.blocks import (DENSE_FILL, DENSE_ID, SUB_ROWS, TILE_ROWS, TileLayout, check_order,
                                 order_dtype, sparse_entry_bytes, spatial_order)
from prt.transfer.compact import CompactRows
from prt.transfer.matrix import Transfer

#: relight agreement with the float64 product of the stored values (relative to the largest |B|), as
#: tests/test_fast_paths.py states it: float32 partial sums of at most 32 dense pieces or 128 sparse
#: entries a row, added in float64
RELIGHT_TOLERANCE = 1e-5


def _rel(a, b):
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    return float(np.abs(a - b).max() / np.abs(b).max())


def _matrix(storage, n=437, M=300, seed=5):
    """A matrix whose column fills run from 2 % to 95 % and whose fill also changes along the rows (a lit
    half and a shadowed half), so tiles choose differently for the same column."""
    rng = np.random.default_rng(seed)
    fill = np.linspace(0.02, 0.95, M)[None, :] * np.where(np.arange(n) < n // 2, 1.0, 0.3)[:, None]
    A = (rng.normal(size=(n, M)) * (rng.random((n, M)) < fill)).astype(np.float32)
    m = sp.csr_matrix(A)
    return CompactRows.from_csr(m) if storage == "float16" else m


def _exact(stored):
    return (stored.decoded() if isinstance(stored, CompactRows) else stored).toarray().astype(np.float64)


# ----------------------------------------------------------------------------- the order
def test_spatial_order_is_the_morton_curve():
    """The eight corners of a cube in Z order (x the fastest bit, then y, then z), ties kept in input order,
    a permutation whatever the points (non-finite ones included)."""
    corners = np.array([[x, y, z] for z in (0, 1) for y in (0, 1) for x in (0, 1)], float)
    shuffled = corners[[5, 2, 7, 0, 3, 6, 1, 4]]
    assert np.array_equal(shuffled[spatial_order(shuffled)], corners)
    assert np.array_equal(spatial_order(np.zeros((5, 3))), np.arange(5))  # all ties: as given
    grid = np.array([[i, j, 0.0] for j in range(4) for i in range(4)])  # 2 x 2 quads come first
    assert set(spatial_order(grid)[:4].tolist()) == {0, 1, 4, 5}
    bad = np.array([[0, 0, 0], [np.nan, 1, 2], [np.inf, 0, 1], [1, 1, 1.0]])
    assert sorted(spatial_order(bad).tolist()) == [0, 1, 2, 3]
    huge = np.array([[-1e308, 0, 0], [1e308, 0, 0], [0, 0, 0.0]])  # a span past the float range
    with np.errstate(all="raise"):
        assert np.array_equal(spatial_order(huge), [0, 2, 1])
    assert spatial_order(np.zeros((0, 3))).shape == (0,)
    with pytest.raises(InputError, match=r"^positions: expected \(n, 3\)"):
        spatial_order(np.zeros((4, 2)))


def test_check_order_says_what_is_wrong():
    assert np.array_equal(check_order(None, 3), [0, 1, 2]) and check_order([2, 0, 1], 3).dtype == np.int64
    for bad, what in (([0, 1], r"expected \(3,\) integers"), ([0, 1, 1], "not a permutation"),
                      ([0, 1, 3], "not a permutation"), ([0.0, 1.0, 2.0], "integers"), ([-1, 0, 1], "permutation")):
        with pytest.raises(InputError, match=f"^row order: .*{what}"):
            check_order(bad, 3)
    assert order_dtype(65_536) == np.uint16 and order_dtype(65_537) == np.uint32


# ----------------------------------------------------------------------------- the layout
@pytest.mark.parametrize("storage", ["float32", "float16"])
@pytest.mark.parametrize("block", [16, 300, TILE_ROWS])
def test_tiles_store_exactly_the_matrix_and_choose_by_the_rule(storage, block):
    """Every stored value comes back at its row and column; each tile keeps a column dense exactly when at
    least DENSE_FILL of its rows are non-zero or dense takes no more bytes, sparse when it has values
    otherwise; sparse rows are one byte within parts of SUB_ROWS."""
    stored = _matrix(storage)
    n, M = stored.shape
    order = np.random.default_rng(1).permutation(n)
    lay = TileLayout(stored, block=block, order=order)
    codes = stored.codes if storage == "float16" else stored.data
    want = sp.csr_matrix((codes, stored.indices_of() if storage == "float16" else stored.indices, stored.indptr),
                         shape=(n, M))
    got = lay.to_csr()
    assert got.dtype == want.dtype and (got != want).nnz == 0
    vb = 2 if storage == "float16" else 4
    assert lay.parts == -(-block // SUB_ROWS) and lay.srow.dtype == np.uint8 and int(lay.srow.max()) < SUB_ROWS
    for t in range(lay.n_tiles):
        a, m = lay.tile_rows(t)
        cnt = np.bincount(want[order[a:a + m]].indices, minlength=M)
        dense = (cnt > 0) & ((cnt >= DENSE_FILL * m) | (vb * m + DENSE_ID <= (vb + 1) * cnt + sparse_entry_bytes(lay.parts)))
        assert np.array_equal(lay.dcol[lay.dptr[t]:lay.dptr[t + 1]], np.flatnonzero(dense))
        assert np.array_equal(lay.scol[lay.sptr[t]:lay.sptr[t + 1]], np.flatnonzero(~dense & (cnt > 0)))
    assert 0 < len(lay.dcol) and 0 < len(lay.scol)  # both kinds exercised
    if storage == "float16":
        assert np.array_equal(lay.scale, stored.scale[order])
    elems = np.zeros(M, np.int64)  # what a relight reads of each column: its dense rows and sparse values
    per_entry = np.diff(lay.soff).reshape(-1, lay.parts).sum(axis=1)
    for t in range(lay.n_tiles):
        elems[lay.dcol[lay.dptr[t]:lay.dptr[t + 1]]] += lay.tile_rows(t)[1]
        elems[lay.scol[lay.sptr[t]:lay.sptr[t + 1]]] += per_entry[lay.sptr[t]:lay.sptr[t + 1]]
    assert np.array_equal(lay.col_elems, elems)


def test_where_finds_every_piece_and_entry():
    lay = TileLayout(_matrix("float32"), block=100)
    w = lay.where()
    for t in range(lay.n_tiles):
        for p, c in enumerate(lay.dcol[lay.dptr[t]:lay.dptr[t + 1]]):
            assert w[c, t] == p
        for e, c in enumerate(lay.scol[lay.sptr[t]:lay.sptr[t + 1]]):
            assert w[c, t] == -2 - e
    assert (w == -1).sum() == w.size - len(lay.dcol) - len(lay.scol)


def test_fetch_add_hands_out_each_item_once():
    """The tile kernel's atomic claim: four threads taking items from one counter until it passes N take
    every item exactly once, and the counter ends at N plus one failed claim a thread."""
    nb = pytest.importorskip("numba")
    import threading

    from prt.backends.values import fetch_add

    @nb.njit(nogil=True)
    def take(counter, taken):
        i = fetch_add(counter, 1)
        while i < taken.shape[0]:
            taken[i] += 1
            i = fetch_add(counter, 1)

    N, threads = 200_000, 4
    counter, taken = np.zeros(1, np.int64), np.zeros(N, np.int64)
    take(np.zeros(1, np.int64), np.zeros(1, np.int64))  # compiled before the threads start
    ts = [threading.Thread(target=take, args=(counter, taken)) for _ in range(threads)]
    for t in ts:
        t.start()
    for t in ts:
        t.join()
    assert np.all(taken == 1)
    assert counter[0] == N + threads


def test_claimed_tiles_equal_tiles_in_order():
    """The kernel taking its tiles from a counter (as each thread of a relight does) writes the same bits as
    the kernel going through them in order, and a call finding the counter past the last tile writes none."""
    kernels = numba_kernel()
    if kernels is None:
        pytest.skip("needs numba")
    _, _, shift_of, tile_kernel = kernels
    stored = _matrix("float16")
    n, M = stored.shape
    lay = TileLayout(stored, block=64, order=np.random.default_rng(3).permutation(n))
    L = np.random.default_rng(4).normal(size=(M, 3))
    outs = []
    for claimed in (False, True):
        out = np.full((n, 3), np.nan, np.float32)
        args = list(_tile_args(lay, L, shift_of, np.ones((1, 3)), out))
        if claimed:
            args[0] = np.array([2], np.int64)  # tiles 2 .. : two calls, the second finds nothing left
            tile_kernel(0, lay.n_tiles, *args)
            assert args[0][0] == lay.n_tiles + 1
            tile_kernel(0, lay.n_tiles, *args)
            tile_kernel(0, 2, *_tile_args(lay, L, shift_of, np.ones((1, 3)), out))
        else:
            tile_kernel(0, lay.n_tiles, *args)
        outs.append(out)
    assert np.array_equal(outs[0], outs[1])


@pytest.mark.parametrize("storage", ["float32", "float16"])
def test_tile_relight_equals_the_float64_product(backend, storage):
    """Both paths, every kept-column count (one, a few, most, all), albedo per vertex: within the tolerance of
    the float64 product of the stored values; the numba kernel the same bits on 1 and 3 threads, and the
    same bits reading every column from the tiles' lists as reading them all through ``where``."""
    stored = _matrix(storage)
    n, M = stored.shape
    exact = _exact(stored)
    rng = np.random.default_rng(7)
    lay = TileLayout(stored, block=64, order=rng.permutation(n))
    L = rng.normal(size=(M, 3))
    alb = rng.random((n, 3))
    for k in (1, 5, 150, M - 1, M):
        Lk = L.copy()
        Lk[np.sort(rng.permutation(M)[:M - k])] = 0
        ref = exact @ Lk
        assert _rel(relight_columns(lay, Lk, use_numba=False), ref) < RELIGHT_TOLERANCE, k
        if numba_kernel() is not None:
            one = relight_numba(lay, Lk, alb, threads=1)
            assert _rel(one, ref * alb) < RELIGHT_TOLERANCE, k
            assert np.array_equal(one, relight_numba(lay, Lk, alb, threads=3)), k
    if numba_kernel() is not None:  # all columns: the lists, or the lookup of all of them
        _, _, shift_of, tile_kernel = numba_kernel()
        outs = []
        for via_where in (False, True):
            out = np.empty((n, 3), np.float32)
            args = list(_tile_args(lay, L, shift_of, np.ones((1, 3)), out))
            if via_where:
                args[9], args[10] = lay.where(), np.arange(M, dtype=np.int64)  # where, keep
            tile_kernel(0, lay.n_tiles, *args)
            outs.append(out)
        assert np.array_equal(outs[0], outs[1])


def test_wide_columns_and_a_dark_lighting(backend):
    """Past 32,766 columns the lookup is int32, past 65,536 the column ids too; an all-zero lighting relights
    to zeros on every path."""
    rng = np.random.default_rng(9)
    for M in (32_767, 70_001):
        n = 40
        cols = np.concatenate([np.arange(6), M - 1 - np.arange(30)])  # dense at both ends of the ids
        A = np.zeros((n, M), np.float32)
        A[:, cols] = rng.normal(size=(n, len(cols))) * (rng.random((n, len(cols))) < 0.8)
        A[::7, M // 2] = 1.0  # a sparse column in the middle
        m = sp.csr_matrix(A)
        lay = TileLayout(m, block=16, order=rng.permutation(n))
        assert lay.where().dtype == np.int32 and lay.dcol.dtype == (np.int32 if M > 65_536 else np.uint16)
        L = np.zeros((M, 3))
        L[cols[::2]] = rng.normal(size=(len(cols[::2]), 3))
        L[M // 2] = 2.0
        ref = A.astype(np.float64) @ L
        assert _rel(relight_columns(lay, L, use_numba=False), ref) < RELIGHT_TOLERANCE
        if numba_kernel() is not None:
            assert _rel(relight_numba(lay, L), ref) < RELIGHT_TOLERANCE
        dark = np.zeros((M, 3))
        assert not relight_columns(lay, dark, use_numba=False).any()
        if numba_kernel() is not None:
            assert not relight_numba(lay, dark).any()


def test_empty_and_one_row_layouts(backend):
    for n in (0, 1):
        m = sp.csr_matrix(np.ones((n, 8), np.float32))
        lay = TileLayout(m, order=np.arange(n))
        L = np.ones((8, 3))
        assert relight_columns(lay, L, use_numba=False).shape == (n, 3)
        if numba_kernel() is not None:
            assert np.array_equal(relight_numba(lay, L), np.full((n, 3), 8.0, np.float32))


# ----------------------------------------------------------------------------- a Transfer's order
def test_row_order_is_saved_and_kept_by_subset_and_vstack(tmp_path, backend):
    """The order is part of the file (so a cached transfer relights with the same bits as a fresh one);
    a subset keeps its rows' order among themselves; vstack puts the parts' orders one after the other; a
    file with a bad order is one line naming it."""
    stored = _matrix("float16", n=300, M=6 * 7 * 7)
    pos = np.random.default_rng(2).random((300, 3))
    t = Transfer(stored, 7).ordered(pos)
    assert np.array_equal(t.row_order, spatial_order(pos)) and t.row_order.dtype == np.uint16
    t.save(tmp_path / "t.npz")
    back = Transfer.load(tmp_path / "t.npz")
    assert np.array_equal(back.row_order, t.row_order) and back.nbytes == t.nbytes
    L = np.random.default_rng(3).normal(size=(stored.shape[1], 3))
    assert np.array_equal(relight(back, L), relight(t, L))
    rows = np.array([250, 3, 77, 120, 9])
    sub = t.subset(rows)
    rank = np.argsort(t.row_order)  # each row's place in t's order
    assert np.array_equal(rows[sub.row_order], rows[np.argsort(rank[rows])])
    both = Transfer.vstack([t, sub])
    assert np.array_equal(both.row_order, np.concatenate([t.row_order, sub.row_order + 300]))
    mixed = Transfer.vstack([t, Transfer(stored, 7)])  # a part without an order: its rows in vertex order
    assert np.array_equal(mixed.row_order, np.concatenate([t.row_order, np.arange(300) + 300]))
    assert Transfer.vstack([Transfer(stored, 7), Transfer(stored, 7)]).row_order is None
    mask = np.zeros(300, bool)
    mask[rows] = True
    assert np.array_equal(t.subset(mask).row_order, t.subset(np.sort(rows)).row_order)  # a mask as indices
    z = dict(np.load(tmp_path / "t.npz"))
    z["row_order"] = np.zeros(300, np.uint16)
    np.savez(tmp_path / "bad.npz", **z)
    with pytest.raises(InputError, match=r"bad\.npz: not a readable transfer file \(InputError: row order: not a perm"):
        Transfer.load(tmp_path / "bad.npz")


def test_four_lane_add_takes_any_integer_row():
    """``axpy4`` adds ``l * x`` to row ``r`` of an (m, 4) float32 array, for signed and unsigned rows of any width
    (an unsigned byte of 150 is row 150, not -106)."""
    numba = pytest.importorskip("numba")
    from prt.backends.values import axpy4

    @numba.njit
    def add(acc, r, x):
        axpy4(acc, r, (np.float32(1.0), np.float32(2.0), np.float32(3.0), np.float32(0.0)), x)

    acc = np.zeros((200, 4), np.float32)
    for r in (np.uint8(150), np.int64(3), np.uint64(199), np.int16(7)):
        add(acc, r, np.float32(0.5))
    want = np.zeros((200, 4), np.float32)
    want[[150, 3, 199, 7], :3] = [0.5, 1.0, 1.5]
    assert np.array_equal(acc, want)
