"""Per-triangle refinement criteria on the sparse wavelet transfer.

Every criterion has the form of the paper's Eq. 4,

    eps(ABC) = (e(A, B) + e(B, C) + e(C, A)) / (1 + alpha * angle(n_A, normalize(n_A + n_B + n_C)))

and differs only in the edge term ``e``:

``paper``
    ``e = ||T_A - T_B||_2`` over all wavelet coefficients (Eq. 4 exactly; by Parseval this is also
    the L2 distance of the pixel-domain transfer functions). Lighting-independent.
``lighting``
    ``e = |(T_A - T_B) . L_Y|``: the difference of the vertices' relit radiance (before albedo),
    with ``L_Y`` the luminance (Rec. 709 weights) of the lighting coefficients. This is the quantity
    Gouraud interpolation actually gets wrong along an edge: a transfer change in directions where
    the environment is dark (most of a sky with a small sun) costs nothing in the image, while the
    sun's shadow edge, carried by a few coefficients, dominates. It ties the mesh to the lighting
    (the trade-off of any lighting-aware refinement): pass all coefficients (``Lighting.coeffs``),
    not the truncated ones, so the mesh follows the true radiance, not the k-term approximation.

``family``
    ``e = sqrt(mean_k ((T_A - T_B) . L_k)^2)`` over a family of K lightings (luminance): the RMS of the
    relit radiance difference under a lighting prior. The three criteria are one view: under white-noise
    lighting (unit-variance, independent coefficients) the RMS of ``(T_A - T_B) . L`` is
    ``||T_A - T_B||`` (Parseval), so ``paper`` is the white prior; one known lighting is ``lighting``.
``midpoint``
    An a-posteriori term in the spirit of Křivánek et al. 2004's ideal error (the deviation of the
    interpolated from the true radiance over the triangle): the transfer is probed at the edge's midpoint,
    exactly the vertex a split adds, and ``e = sqrt(mean_k ((T_mid - (T_A + T_B) / 2) . L_k)^2)`` over the
    family. Its probed rows are kept and become the new vertices' rows when the edge is split (never traced
    twice); the rays of probes whose edges are never split are its extra cost (``probe_rays``).

A Křivánek et al. 2004 (SCCG, "Adaptive mesh subdivision for PRT") criterion is not offered: the
public material we could read states only its "ideal" estimate (maximum relative deviation of the
interpolated exit radiance over unit-power lighting), not the practical estimate the paper uses,
and guessing it would not be that paper's criterion.

Norms are computed on sparse rows without densifying:
``||a - b||^2 = ||a||^2 + ||b||^2 - 2 a.b`` with ``a.b`` the row sums of an elementwise sparse product.
"""
from __future__ import annotations

import functools
import importlib
from typing import Literal, NamedTuple

import numpy as np
import scipy.sparse as sp

from prt import backends
from prt.errors import InputError, check_choice
from prt.transfer.compact import CompactRows
from prt.transfer.store import CSRView

#: the criteria (:data:`CRITERIA`): the one list of their names
Criterion = Literal["paper", "lighting", "family", "midpoint"]

#: Rec. 709 luminance weights for RGB lighting coefficients
LUMINANCE = np.array([0.2126, 0.7152, 0.0722])


#: rows per chunk of the elementwise sparse products (bounds memory)
EDGE_CHUNK = 1 << 14


#: edges per block of the numba kernel handed to a worker thread
EDGE_BLOCK = 1 << 11


#: smallest block (~0.5 ms of work at 2,000 non-zeros), for small edge sets split over the threads
EDGE_MIN_BLOCK = 1 << 7


#: products (non-zeros x lighting columns) per block of ``T @ L`` handed to a worker thread
RELIT_WORK = 1 << 25
#: bytes of the rows of ``L`` one column block of ``T @ L`` reads (:func:`relit`): a quarter to a half of a
#: core's L2 cache on today's x86 and arm64 machines (512 KiB - 2 MiB), room left for the output rows
RELIT_L_BLOCK_BYTES = 1 << 18
#: the type a family's products ``T @ L`` are summed in on float32 values (:func:`relit`): float32 (set
#: float64 to sum them in float64, as before: slower, for digits the float16 rows do not hold; docs/criteria.md)
RELIT_FAMILY_DTYPE = np.float32


def _threads() -> int:
    from prt.geometry.raytrace import default_threads

    return default_threads()


#: the row scales the edge kernels take for float32/float64 rows: none (each value is its own)
_NO_SCALE = np.zeros(0, np.float32)


def _values(m, r0: int = 0, r1: int | None = None) -> tuple:
    """The edge kernels' ``(data, scale)`` of rows ``m``: float16 rows' codes and the scales of rows
    ``r0 .. r1-1`` (the kernels decode where they read), or a CSR matrix's values and no scales."""
    if isinstance(m, CompactRows):
        return m.codes, m.scale[r0:r1]
    return m.data, _NO_SCALE


def _rows(T):
    """The rows the kernels read: float16 rows (:class:`CompactRows`, of ``T`` or of a
    :class:`~prt.transfer.matrix.Transfer` storing them; the kernels decode each value where they read it)
    with their column indices (rows held as masks are given indices: a copy), else :func:`_csr`."""
    s = getattr(T, "stored", T)
    return s.in_kind("indices") if isinstance(s, CompactRows) else _csr(T)


def _csr(T):
    m = getattr(T, "matrix", T)
    if isinstance(m, CSRView):
        return m
    if not sp.issparse(m):
        m = sp.csr_matrix(np.asarray(m, np.float32))
    return m.tocsr()


def _kernels():
    """The numba kernels (:class:`_EdgeKernels`: row norms, edge dots, ``T @ L``, each also over float16 rows)
    when the ``numba`` backend is enabled (:mod:`prt.backends`) and they load (:func:`_load_kernels`); else
    ``None`` (then the scipy code runs, with the same bits; float16 rows are then decoded first).

    They reproduce the scipy code's arithmetic bit for bit, so that the refinement selects the
    same triangles with or without numba:

    * squared row norms: ``np.bincount`` adds ``float64(x)**2`` sequentially in index order;
    * ``a.b``: scipy's ``csr_elmul_csr`` merges the two sorted index lists, keeps the non-zero
      products in the matrix dtype (float32 for a transfer), and ``sum(axis=1)`` reduces each row
      with ``np.add.reduceat``, i.e. ``p[0] + pairwise_sum(p[1:])`` in that dtype, numpy's pairwise
      summation (8 accumulators up to blocks of 128, halving above). The kernel scatters row a into
      a dense buffer (once per run of edges with the same a: edges sorted by key share it), walks
      row b's sorted indices, keeps the same non-zero products in the same order and sums them in
      the same order; ``prange`` over chunks of edges. (A two-list merge gave the same numbers at
      twice the time: its compare branches are unpredictable.) Requires finite data: an explicit
      zero in row a times an inf/nan in row b is dropped here but kept by scipy.
    """
    return _load_kernels() if backends.enabled("numba") else None


class _EdgeKernels(NamedTuple):
    """The kernels of :mod:`prt.backends.edge_kernels` (each on float32/float64 CSR rows and on float16 rows:
    :func:`_values`)."""

    sqnorms: object
    edge_dots: object
    times_dense: object
    rms_differences: object
    face_screen_density: object


@functools.cache
def _load_kernels():
    """Import :mod:`prt.backends.edge_kernels` (compiled and cached on disk on first use), once per
    process: :class:`_EdgeKernels`, or ``None`` when that fails (numba broken: the scipy code is the
    fallback)."""
    try:
        k = importlib.import_module("prt.backends.edge_kernels")  # imports numba
        return _EdgeKernels(k.sqnorms, k.edge_dots, k.csr_times_dense, k.rms_differences, k.face_screen_density)
    except Exception:  # noqa: BLE001 - numba broken: the scipy code is the fallback
        return None


def warmup() -> float:
    """Load the numba kernels now (compiled once per install into ``__pycache__``, loaded once per
    process: about 1 s, most of it numba's own start-up). Returns the seconds it took; 0 without
    numba. Call it before timing a refinement, as one would import a module first."""
    import time

    t = time.perf_counter()
    k = _kernels()
    if k is None:
        return 0.0
    z, h, none, one = np.zeros(2, np.float32), np.zeros(2, np.uint16), _NO_SCALE, np.ones(1, np.float32)
    k.sqnorms(np.zeros(2, np.int64), z, none, np.empty(1))
    k.edge_dots(np.zeros(2, np.uint64), np.zeros(2, np.uint32), z, none, np.zeros(1, np.uint64), np.zeros(1, np.uint64),
                1, np.empty(1))
    # on float16 rows, with the types the refinement passes (uint16 indices and codes)
    k.sqnorms(np.zeros(2, np.int64), h, one, np.empty(1))
    k.edge_dots(np.zeros(2, np.uint64), h, h, one, np.zeros(1, np.uint64), np.zeros(1, np.uint64), 1, np.empty(1))
    k.times_dense(np.zeros(2, np.int32), np.zeros(2, np.int32), z, none, np.zeros((1, 2)), np.empty((1, 2)), 2)
    k.times_dense(np.zeros(2, np.int64), h, h, one, np.zeros((1, 2)), np.empty((1, 2)), 2)
    k.times_dense(np.zeros(2, np.int64), h, h, one, np.zeros((1, 2), np.float32), np.empty((1, 2)), 2)  # families
    k.times_dense(np.zeros(2, np.int32), np.zeros(2, np.int32), z, none, np.zeros((1, 2), np.float32), np.empty((1, 2)), 2)
    k.times_dense(np.zeros(2, np.int64), h, h, one, np.zeros((1, 2), np.float32), np.empty((1, 2), np.float32), 2)
    k.times_dense(np.zeros(2, np.int32), np.zeros(2, np.int32), z, none, np.zeros((1, 2), np.float32),
                  np.empty((1, 2), np.float32), 2)  # families summed in float32 (RELIT_FAMILY_DTYPE)
    k.rms_differences(np.zeros((1, 2)), np.zeros(1, np.uint64), np.zeros(1, np.uint64), np.empty(1))
    k.face_screen_density(np.zeros((3, 3)), np.array([[0, 1, 2]]), np.zeros((3, 3)), np.ones((1, 3)) / 3, np.ones(3),
                          np.eye(3), 1.0, 1.0, 1.0, np.empty(1), np.empty((1, 3)), np.empty(1), np.empty(1, bool))
    return time.perf_counter() - t


def _fast_ok(m) -> bool:
    """The numba path applies: float32/float64 CSR in canonical format (sorted, no duplicates), or float16
    rows (:class:`CompactRows`: sorted within rows by construction)."""
    if isinstance(m, CompactRows):
        return _kernels() is not None
    return (m.data.dtype in (np.float32, np.float64) and m.has_canonical_format
            and _kernels() is not None)


def row_sqnorms(T) -> np.ndarray:
    """``(n,) float64`` squared L2 norms of the rows of a sparse matrix (float16 rows: of their decoded values)."""
    m = _rows(T)
    if _fast_ok(m):
        out = np.empty(m.shape[0])
        _kernels().sqnorms(m.indptr.astype(np.int64, copy=False), *_values(m), out)
        return out
    if isinstance(m, CompactRows):
        m = m.decoded()
    d = m.data.astype(np.float64)
    rows = np.repeat(np.arange(m.shape[0]), np.diff(m.indptr))
    return np.bincount(rows, weights=d * d, minlength=m.shape[0])


def _unsigned(x: np.ndarray) -> np.ndarray:
    """The same bytes of a non-negative signed integer array as its unsigned type (no copy)."""
    return x.view(np.dtype(x.dtype.str.replace("i", "u")))


def edge_dots(T, a, b) -> np.ndarray:
    """``(E,) float64`` row dot products ``T_a . T_b`` per edge, as the scipy code computes them
    (row sums of the elementwise product, summed in the matrix dtype); numba kernel when available. Float16
    rows (:class:`CompactRows`) give the numbers of their decoded float32 rows (the kernel decodes on use)."""
    m = _rows(T)
    a = np.asarray(a, np.int64)
    b = np.asarray(b, np.int64)
    if len(a) and _fast_ok(m):
        if a.min() < 0 or b.min() < 0:
            raise IndexError("edge_dots: negative row index")
        out = np.empty(len(a))
        # one specialisation per dtype: int64 indptr (n + 1 values, a cheap cast), indices as stored,
        # all viewed unsigned (the kernel then skips numba's negative-index wraparound: 1.5 x faster)
        head = (_unsigned(m.indptr.astype(np.int64, copy=False)), _unsigned(m.indices))
        args = head + _values(m)
        a, b = _unsigned(a), _unsigned(b)
        kern = _kernels().edge_dots
        _in_blocks(len(a), EDGE_BLOCK, EDGE_MIN_BLOCK,
                   lambda s, e: kern(*args, a[s:e], b[s:e], m.shape[1], out[s:e]))
        return out
    return _edge_dots_scipy(m.decoded() if isinstance(m, CompactRows) else m, a, b)


def _in_blocks(count: int, block: int, min_block: int, run) -> None:
    """``run(s, e)`` over ``[0, count)`` in blocks of at most ``block`` items, at least two per thread when
    there are enough (but not below ``min_block``: a refinement pass of a small mesh has only a block's
    worth, one thread would do it all); on a thread pool that takes the blocks dynamically (``run`` is a
    GIL-free kernel: numba's static ``prange`` waited on descheduled threads on a busy 2-core machine)."""
    blk = int(min(block, max(min_block, -(-count // (2 * _threads())))))
    starts = range(0, count, blk)
    threads = min(_threads(), len(starts))
    if threads <= 1:
        run(0, count)
        return
    from concurrent.futures import ThreadPoolExecutor

    with ThreadPoolExecutor(threads) as pool:
        list(pool.map(lambda s: run(s, min(s + blk, count)), starts))


def _edge_dots_scipy(m, a, b) -> np.ndarray:
    m = m.tocsr()
    dot = np.empty(len(a))
    for s in range(0, len(a), EDGE_CHUNK):
        prod = m[a[s:s + EDGE_CHUNK]].multiply(m[b[s:s + EDGE_CHUNK]]).tocsr()
        dot[s:s + EDGE_CHUNK] = np.asarray(prod.sum(axis=1, dtype=np.float64)).ravel()
    return dot


def paper_edge_terms(T, a, b, lighting=None, sqnorms=None) -> np.ndarray:
    """``||T_a - T_b||_2`` per edge, ``(E,) float64``; ``a, b (E,) int`` vertex rows; ``sqnorms (n,)``
    precomputed squared row norms (optional).

    ``sqrt(||a||^2 + ||b||^2 - 2 a.b)`` with ``a.b`` the row sums of the elementwise product of the
    two fancy-indexed row sets, chunked over edges. Measured here against two alternatives (rows of
    ``S @ T`` with S the signed incidence matrix; densifying the chunk's rows): this was the fastest
    of the scipy formulations (0.5 s against 1.4 s and 1.2 s for 20,000 edges of 1,000 non-zeros
    each). With numba the same numbers come from a scatter-gather kernel per edge (:func:`_kernels`,
    bit-identical; measured on the 30,520 edges of a 10,201-vertex refined mesh at R=32, 1,818
    non-zeros per row, busy 2-core machine: 0.31 s on 2 threads, 0.49 s on 1, scipy 3.4 s).
    ``T`` may be a :class:`CSRView`.
    Its cancellation where a ~ b is at the float32 level of the stored coefficients (relative 1e-3
    of ||a|| at worst), far below the differences that decide a split."""
    m = _rows(T)
    a = np.asarray(a, np.int64)
    b = np.asarray(b, np.int64)
    sq = row_sqnorms(m) if sqnorms is None else sqnorms
    dot = edge_dots(m, a, b)
    return np.sqrt(np.maximum(sq[a] + sq[b] - 2.0 * dot, 0.0))


def luminance_lighting(lighting) -> np.ndarray:
    """``(M,) float64``: lighting coefficients ``(M, 3)`` (or ``(M,)``) to luminance."""
    if lighting is None:
        raise InputError("criterion lighting: needs the scene's lighting coefficients (got None)")
    L = np.asarray(getattr(lighting, "coeffs", lighting), np.float64)
    return L @ LUMINANCE if L.ndim == 2 else L


def lighting_edge_terms(T, a, b, lighting=None, radiance=None) -> np.ndarray:
    """``|(T_a - T_b) . L_Y|`` per edge, ``(E,) float64`` (``radiance`` = precomputed ``T @ L_Y``)."""
    if radiance is None:
        radiance = relit(T, luminance_lighting(lighting))
    s = radiance
    return np.abs(s[np.asarray(a, np.int64)] - s[np.asarray(b, np.int64)])


def family_lighting(lightings) -> np.ndarray:
    """``(M, K) float64`` luminance coefficients of K lightings (each a ``Lighting``, ``(M, 3)`` or ``(M,)``;
    or one ``(M, K)`` array, taken as luminance already)."""
    if lightings is None:
        raise InputError("criterion family: needs the lighting family's coefficients (got None)")
    if isinstance(lightings, np.ndarray) and lightings.ndim == 2 and lightings.shape[1] not in (3,):
        return np.asarray(lightings, np.float64)
    cols = [luminance_lighting(x) for x in lightings]
    if not cols:
        raise InputError("criterion family: the lighting family is empty")
    return np.stack(cols, axis=1)


class RelitOperand(NamedTuple):
    """A lighting as :func:`relit` takes it, prepared once (:func:`relit_operand`)."""

    values: np.ndarray
    """``(M,) float64`` one lighting, or ``(M, K) float64`` a family's columns rounded to float32
    (:func:`family_columns`)"""
    narrow: np.ndarray | None
    """the rounded columns' float32 copy, ``(M, K)`` (the same values; what the kernel reads), or None (one
    lighting, or columns beyond float32's range)"""
    scaled: np.ndarray | None = None
    """``narrow`` times ``2^-shift``, ``(M, K) float32``, its largest magnitude in [0.5, 1): what the float32 sums
    read (None without ``narrow``)"""
    shift: int = 0
    """the power of two :attr:`scaled` is divided by (0 for all-zero columns)"""


def relit_operand(L) -> RelitOperand:
    """``L (M,)`` or ``(M, K)`` prepared for :func:`relit` (a :class:`RelitOperand` is returned as it is):
    a refinement prepares its lighting once for all its products."""
    if isinstance(L, RelitOperand):
        return L
    L = np.asarray(L, np.float64)
    if L.ndim != 2 or not _fits_float32(L):
        return RelitOperand(L, None)
    narrow = np.ascontiguousarray(L, np.float32)
    top = float(np.abs(narrow).max(initial=0.0))
    shift = int(np.frexp(top)[1]) if top > 0 else 0
    scaled = np.ascontiguousarray(np.ldexp(narrow, -shift), np.float32)
    return RelitOperand(narrow.astype(np.float64), narrow, scaled, shift)


def relit(T, L) -> np.ndarray:
    """``T @ L`` as float64: ``(n,)`` for ``L (M,)``, ``(n, K)`` for a family's ``L (M, K)`` (or either as a
    :class:`RelitOperand`). ``T`` as :func:`paper_edge_terms` takes it. Float16 rows (:class:`CompactRows`)
    give the numbers of their decoded float32 rows.

    A family's ``L (M, K)`` is taken rounded to float32 (:func:`family_columns`: half the bytes the product
    reads for every non-zero, a relative change of at most 2^-24 of each coefficient in float32's normal
    range). On float32 values (float16 rows decoded, or float32 rows) each row is then summed in float32 from
    0.0 in index order (:data:`RELIT_FAMILY_DTYPE`), on the columns scaled by a power of two to a largest
    magnitude in [0.5, 1) and scaled back in float64 (:class:`RelitOperand`: the same bits for any power-of-two
    scale of the lighting, and no overflow from the lighting's own range); a row whose float32 sums are not all
    finite is summed in float64 instead, as are float64 rows and columns beyond float32's range. Why float32
    is enough for a criterion that ranks edges: the float16 rows carry 11 significant bits, and a float32 sum
    of a row's ~2,000 products stays about 1e-5 of the radiance, an order below the rows' own rounding
    (docs/criteria.md: measured, with the meshes it gives and the time against the float64 sum).

    The ``numba`` backend runs :func:`prt.backends.edge_kernels.csr_times_dense` on blocks of rows in parallel,
    sweeping the columns in blocks whose rows of ``L`` stay in the cache (:data:`RELIT_L_BLOCK_BYTES`): the
    same bits as scipy's ``csr_matvecs`` in the same type, which the reference runs. For ``L (M,)`` the sum is
    in float64 (the kernel runs with one column on float16 rows: ``csr_matvec``'s arithmetic, from 0.0 in
    index order)."""
    m = _rows(T)
    op = relit_operand(L)
    L = op.values
    if L.shape[0] != m.shape[1]:
        raise ValueError(f"relit: the lighting has {L.shape[0]} coefficients, the rows {m.shape[1]} columns")
    if L.ndim == 2 and L.shape[1] == 0:
        return np.zeros((m.shape[0], 0))
    half = isinstance(m, CompactRows)
    in32 = (RELIT_FAMILY_DTYPE == np.float32 and op.scaled is not None
            and (half or np.asarray(m.data).dtype == np.float32))
    r = _product(m, op, half, in32)
    if in32:
        bad = ~np.isfinite(r).all(axis=1)
        r = np.ldexp(r.astype(np.float64), op.shift)
        if bad.any():  # a float32 sum overflowed (or the row is not finite): those rows in float64
            rows = np.flatnonzero(bad)
            part = m.subset(rows).in_kind("indices") if half else m.tocsr()[rows] if isinstance(m, CSRView) else m[rows]
            r[rows] = _product(part, op, half, False)
        return r
    return r.ravel() if L.ndim == 1 else r


def _product(m, op: RelitOperand, half: bool, in32: bool) -> np.ndarray:
    """:func:`relit`'s product of rows ``m`` with ``op``: ``(n, K) float32`` sums of ``op.scaled`` when ``in32``,
    else ``(n, K)`` or ``(n, 1)`` float64 sums of ``op.values``."""
    L = op.values
    k = _kernels() if L.ndim == 2 or half else None
    if k is not None:
        L2 = op.scaled if in32 else op.narrow if op.narrow is not None else np.ascontiguousarray(L.reshape(len(L), -1))
        out = np.empty((m.shape[0], L2.shape[1]), np.float32 if in32 else np.float64)
        p = m.indptr
        cols = max(1, RELIT_L_BLOCK_BYTES // (L2.shape[1] * L2.itemsize))

        def run(s, e):  # rows s..e-1 (the row pointers index the whole arrays)
            k.times_dense(p[s:e + 1], m.indices, *_values(m, s, e), L2, out[s:e], cols)

        # blocks of about RELIT_WORK products (non-zeros x K)
        rows = max(1, int(RELIT_WORK / max(1.0, m.nnz / max(m.shape[0], 1) * L2.shape[1])))
        _in_blocks(m.shape[0], rows, max(1, rows // 16), run)
        return out
    mat = m.decoded() if half else m.tocsr()
    if in32:
        return np.asarray(mat @ op.scaled, np.float32)
    return np.asarray(mat @ L, np.float64).reshape(m.shape[0], -1)


def family_columns(L) -> np.ndarray:
    """A family's lighting columns ``L (M, K)`` as :func:`relit` takes them: each coefficient rounded to the
    nearest float32, ``(M, K) float64`` (as they are when one is beyond float32's range or not finite: then
    the product runs on the float64 columns)."""
    return relit_operand(np.asarray(L, np.float64)).values


def _fits_float32(L) -> bool:
    """Every value of ``L`` is finite and within float32's range (False for NaN)."""
    return bool(np.all(np.abs(L) <= np.finfo(np.float32).max))


def family_edge_terms(T, a, b, lighting=None, radiance=None) -> np.ndarray:
    """``sqrt(mean_k ((T_a - T_b) . L_k)^2)`` per edge, ``(E,) float64``; ``lighting``: the family
    (:func:`family_lighting`), or ``radiance (n, K)`` = ``T @ L`` precomputed (:func:`relit`)."""
    if radiance is None:
        radiance = relit(T, family_lighting(lighting))
    a, b = np.asarray(a, np.int64), np.asarray(b, np.int64)
    rad = np.asarray(radiance, np.float64)
    k = _kernels() if rad.ndim == 2 and rad.shape[1] and len(a) else None
    if k is not None:  # the same bits, without the (E, K) temporaries
        if a.min() < 0 or b.min() < 0:
            raise IndexError("family_edge_terms: negative row index")
        out = np.empty(len(a))
        k.rms_differences(np.ascontiguousarray(rad), _unsigned(a), _unsigned(b), out)
        return out
    d = rad[a] - rad[b]
    return np.sqrt(np.mean(d * d, axis=1))


def midpoint_edge_terms(rad_a, rad_b, rad_mid) -> np.ndarray:
    """``sqrt(mean_k (r_mid - (r_a + r_b) / 2)^2)``: ``rad_* (E, K) float64`` relit radiance of the edges'
    ends and probed midpoints under the family -> ``(E,) float64``."""
    d = np.asarray(rad_mid, np.float64) - 0.5 * (np.asarray(rad_a, np.float64) + np.asarray(rad_b, np.float64))
    return np.sqrt(np.mean(d * d, axis=1))


EDGE_TERMS = {"paper": paper_edge_terms, "lighting": lighting_edge_terms, "family": family_edge_terms,
              "midpoint": None}


def normal_angle(faces, normals) -> np.ndarray:
    """``(m,) float64`` angle in radians between ``n_A`` and ``normalize(n_A + n_B + n_C)``."""
    f = np.asarray(faces, np.int64)
    n = np.asarray(normals, np.float64)
    nA = n[f[:, 0]]
    s = n[f[:, 0]] + n[f[:, 1]] + n[f[:, 2]]
    return np.arctan2(np.linalg.norm(np.cross(nA, s), axis=1), np.einsum("ij,ij->i", nA, s))


def combine(edge_sum, faces, normals, alpha: float) -> np.ndarray:
    """Eq. 4's denominator applied to per-face sums of edge terms: ``(m,) float64``."""
    alpha = float(alpha)
    if not np.isfinite(alpha) or alpha < 0:
        raise InputError(f"alpha: must be a finite number >= 0, got {alpha}")
    edge_sum = np.asarray(edge_sum, np.float64)
    if alpha == 0:
        return edge_sum
    return edge_sum / (1.0 + alpha * normal_angle(faces, normals))


def screen_density(points, normals, camera, caster=None) -> np.ndarray:
    """Pixels per unit surface area of ``camera``'s image at each point: ``(m,) float64`` for ``points (m, 3)``
    with surface ``normals (m, 3)`` (unit; either side faces the camera).

    A surface element ``dA`` at distance ``d`` seen at angle ``theta`` to its normal, its ray at angle ``a`` to the
    optical axis, covers ``dA cos(theta) / (d^2 cos^3 a)`` of the film plane at unit distance, and the film has
    ``(W / (2 tan(fov_x / 2)))^2`` pixels per unit area (square pixels, :mod:`prt.render.camera`). Zero outside
    the field of view, and where ``caster`` (a :class:`~prt.geometry.raytrace.RayCaster` over the scene, optional)
    hits something nearer than the point: the camera sees no pixel of a hidden surface.

    The arithmetic is written out term by term (:func:`screen_terms`), so that the numba kernel of
    :func:`prt.refine.adaptive.face_density` gives the same bits."""
    dens, u, dist, inside = screen_terms(points, normals, camera)
    return hide_from_camera(dens, u, dist, inside, camera, caster)


class ScreenCamera(NamedTuple):
    """What :func:`screen_terms` reads of a camera, computed once: its ``origin (3,)`` and ``frame (3, 3)``
    float64 (:func:`prt.render.camera.camera_frame`), the film's half-widths ``tx, ty`` (tangents of the
    half fields of view) and ``px`` pixels per unit film area at unit distance."""

    origin: np.ndarray
    frame: np.ndarray
    tx: float
    ty: float
    px: float


def screen_camera(camera) -> ScreenCamera:
    """:class:`ScreenCamera` of ``camera``."""
    from prt.render.camera import camera_frame

    tx = float(np.tan(np.deg2rad(camera.fov) / 2))
    return ScreenCamera(np.asarray(camera.origin, np.float64), camera_frame(camera), tx,
                        tx * camera.height / camera.width, float((camera.width / (2 * tx)) ** 2))


def _dot3(a, b) -> np.ndarray:
    """``((a_0 b_0 + a_1 b_1) + a_2 b_2)`` row by row: ``a (m, 3)``, ``b (3,)`` or ``(m, 3)`` -> ``(m,)``."""
    b = np.asarray(b, np.float64)
    if b.ndim == 1:
        return (a[:, 0] * b[0] + a[:, 1] * b[1]) + a[:, 2] * b[2]
    return (a[:, 0] * b[:, 0] + a[:, 1] * b[:, 1]) + a[:, 2] * b[:, 2]


def screen_terms(points, normals, camera) -> tuple:
    """:func:`screen_density` before occlusion: ``(density (m,), u (m, 3) unit directions from the camera,
    dist (m,) distances, inside (m,) bool in the field of view)``, float64; ``camera`` a scene camera or
    its :class:`ScreenCamera`. Every dot product is summed as ``(x0 y0 + x1 y1) + x2 y2``, the cube as
    ``(z z) z``: the order :func:`prt.backends.edge_kernels.face_screen_density` follows."""
    sc = camera if isinstance(camera, ScreenCamera) else screen_camera(camera)
    c = np.asarray(points, np.float64)
    nrm = np.asarray(normals, np.float64)
    F = sc.frame
    d = c - sc.origin
    dist = np.sqrt(_dot3(d, d))
    dm = np.maximum(dist, 1e-300)
    u = d / dm[:, None]
    z = _dot3(u, F[2])
    zs = np.maximum(z, 1e-12)
    inside = (z > 0) & (np.abs(_dot3(u, F[0])) <= sc.tx * zs) & (np.abs(_dot3(u, F[1])) <= sc.ty * zs)
    cos_s = np.abs(_dot3(nrm, u))
    dens = np.where(inside, sc.px * cos_s / ((dm * dm) * ((zs * zs) * zs)), 0.0)
    return dens, u, dist, inside


def hide_from_camera(dens, u, dist, inside, camera, caster=None) -> np.ndarray:
    """``dens`` (a new array) with 0 at the points ``inside`` the field of view that ``caster`` hides: a camera
    ray along ``u`` hits something nearer than ``dist x (1 - SCREEN_HIDDEN_REL)`` (:func:`screen_terms`'
    outputs; one ray per point inside, none without a caster)."""
    dens = np.array(dens, np.float64)
    if caster is not None and inside.any():
        idx = np.flatnonzero(inside)
        o = np.asarray(camera.origin, np.float64)
        near = dist[idx] * (1 - SCREEN_HIDDEN_REL)
        # the rays end SCREEN_RAY_SLACK beyond ``near`` (rounded up to a float32): a first hit nearer than ``near``
        # is found as on an endless ray (whatever Embree's rounding of its tfar test, about 1e-7), and a ray to a
        # visible point stops short of its own surface
        want = near * (1 + SCREEN_RAY_SLACK)
        tfar = want.astype(np.float32)
        short = tfar.astype(np.float64) < want
        tfar[short] = np.nextafter(tfar[short], np.float32(np.inf))
        hit = caster.intersect(np.broadcast_to(o, (len(idx), 3)), u[idx], tfar=tfar)
        hidden = (hit["geom"] >= 0) & (hit["t"].astype(np.float64) < near)
        dens[idx[hidden]] = 0.0
    return dens


#: a point is hidden from the camera when a hit is nearer than this fraction of its distance short of it
#: (float32 hit distances on the point's own surface: relative 1e-7; a real occluder is far nearer)
SCREEN_HIDDEN_REL = 1e-4

#: a camera ray of :func:`hide_from_camera` ends this fraction beyond the distance that decides (ten times
#: Embree's float32 rounding, a hundredth of :data:`SCREEN_HIDDEN_REL`: still short of the point's own surface)
SCREEN_RAY_SLACK = 1e-6


def priority(eps, edge_terms, areas, name: str, density=None) -> np.ndarray:
    """How a pass ranks the faces: ``(m,) float64`` from Eq. 4's ``eps (m,)``, the faces' three edge terms
    ``edge_terms (m, 3)``, ``areas (m,)`` and (``screen``) ``density (m,)``, the pixels per unit area of
    the camera's image at each face (:func:`screen_density`).

    ``eps``: Eq. 4's sum (the paper's ranking). ``sqrt_area``: ``sqrt(area) x eps``. ``area_rms``:
    ``sqrt(area x mean of the squared edge terms)`` scaled as eps is by Eq. 4's normal-angle denominator.
    Both estimate a triangle's share of the L2 error over the surface: the interpolation error inside a
    triangle scales with its edge differences, so the squared error it contributes scales with
    ``area x e^2``. An edge across a hard shadow keeps a large difference however short it is; ``eps``
    alone pours a budget into that boundary. ``screen``: ``sqrt(pixels) x eps`` with ``pixels = area x
    density``, the same estimate of the share of the L2 error of the image (the mean over its pixels, as
    the harness measures mesh error): a face far from the camera, seen at a grazing angle or hidden behind
    an occluder covers few pixels or none, and refining it changes few pixels or none."""
    eps = np.asarray(eps, np.float64)
    if name == "eps":
        return eps
    areas = np.asarray(areas, np.float64)
    if name == "sqrt_area":
        return np.sqrt(areas) * eps
    if name == "screen":
        if density is None:
            raise InputError("priority screen: needs the faces' pixel density (screen_density: a scene camera)")
        return np.sqrt(areas * np.asarray(density, np.float64)) * eps
    if name == "area_rms":
        e = np.asarray(edge_terms, np.float64)
        s = e.sum(axis=1)
        scale = np.divide(eps, s, out=np.ones_like(eps), where=s > 0)  # Eq. 4's 1 / (1 + alpha angle)
        return np.sqrt(areas * np.mean(e * e, axis=1)) * scale
    raise InputError(f"priority: unknown {name!r}")


def face_eps(edge_fn, T, faces, normals, alpha=0.0, lighting=None) -> np.ndarray:
    """eps per face for an edge term, each unique edge evaluated once."""
    f = np.asarray(faces, np.int64)
    k = np.stack([f, np.roll(f, -1, axis=1)], -1).reshape(-1, 2)
    lo, hi = np.minimum(k[:, 0], k[:, 1]), np.maximum(k[:, 0], k[:, 1])
    e, inv = np.unique(np.stack([lo, hi], 1), axis=0, return_inverse=True)
    t = edge_fn(T, e[:, 0], e[:, 1], lighting)
    return combine(t[inv.ravel()].reshape(-1, 3).sum(axis=1), f, normals, alpha)


def paper(T, faces, normals, alpha=0.0, lighting=None) -> np.ndarray:
    """Eq. 4 exactly: ``T csr (n, M) float32`` wavelet coefficients, ``faces (m, 3)``,
    ``normals (n, 3)`` -> ``eps (m,) float64`` (``lighting`` is ignored)."""
    return face_eps(paper_edge_terms, T, faces, normals, alpha, None)


def lighting(T, faces, normals, alpha=0.0, lighting=None) -> np.ndarray:
    """Lighting-weighted Eq. 4 (edge term ``|(T_A - T_B) . L_Y|``); ``lighting (M, 3)`` required."""
    luminance_lighting(lighting)
    return face_eps(lighting_edge_terms, T, faces, normals, alpha, lighting)


def family(T, faces, normals, alpha=0.0, lighting=None) -> np.ndarray:
    """Family Eq. 4 (edge term: RMS over the family of ``(T_A - T_B) . L_k``); ``lighting``: the family
    (:func:`family_lighting`)."""
    L = family_lighting(lighting)
    return face_eps(family_edge_terms, T, faces, normals, alpha, L)


def _midpoint_needs_probes(*args, **kwargs):
    raise InputError("criterion midpoint: needs probed midpoint transfer; it runs inside refine_scene only")


CRITERIA = {"paper": paper, "lighting": lighting, "family": family, "midpoint": _midpoint_needs_probes}


def get(name: Criterion):
    """The criterion function of a name (InputError listing the choices otherwise)."""
    return CRITERIA[check_choice("criterion", name, Criterion)]
