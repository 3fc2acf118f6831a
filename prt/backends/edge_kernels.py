"""numba kernels of :mod:`prt.refine.criteria` (imported lazily: only when numba is installed and a
criterion runs). Compiled on first use and cached on disk (``cache=True``). See
:func:`prt.refine.criteria._kernels` for why they reproduce the scipy code's numbers bit for bit.

Arrays: ``indptr (n+1,) int``, ``indices (nnz,) int`` (sorted within rows), ``data (nnz,)
float32|float64`` of a canonical CSR matrix with ``scale (0,) float32``, or the float16 storage's codes
``data (nnz,) uint16`` with their rows' ``scale (n,) float32``: a value is read where it is used as the
float32 the decoded rows hold (:func:`prt.backends.values.value`), so every result has the same bits as on
``CompactRows.decoded()``; ``a, b (E,) int64`` rows; ``out (E,) float64``.
"""

import numba as nb
import numpy as np

from prt.backends.values import row_scale, value, widen, work_buffers


@nb.njit(cache=True, nogil=True)
def _block(x, s, n):
    # numpy's pairwise_sum for n <= 128 (loops_utils.h.src) over x[s:s+n], n >= 1, in x's dtype
    if n < 8:
        res = x[s]
        for i in range(s + 1, s + n):
            res += x[i]
        return res
    r0, r1, r2, r3 = x[s], x[s + 1], x[s + 2], x[s + 3]
    r4, r5, r6, r7 = x[s + 4], x[s + 5], x[s + 6], x[s + 7]
    i = 8
    stop = n - n % 8
    while i < stop:
        j = s + i
        r0 += x[j]
        r1 += x[j + 1]
        r2 += x[j + 2]
        r3 += x[j + 3]
        r4 += x[j + 4]
        r5 += x[j + 5]
        r6 += x[j + 6]
        r7 += x[j + 7]
        i += 8
    res = ((r0 + r1) + (r2 + r3)) + ((r4 + r5) + (r6 + r7))
    while i < n:
        res += x[s + i]
        i += 1
    return res


@nb.njit(cache=True, nogil=True)
def pairwise(x, s, n, ws_s, ws_n, ws_state, ws_val):
    """numpy's pairwise_sum over ``x[s:s+n]`` (n >= 1): blocks of <= 128 by :func:`_block`, above
    that ``sum(first n2) + sum(rest)`` with ``n2 = n // 2`` rounded down to a multiple of 8. The
    recursion runs on explicit stacks ``ws_*`` (64 frames: numba cannot cache recursive functions)."""
    if n <= 128:
        return _block(x, s, n)
    top = 0
    ws_s[0], ws_n[0], ws_state[0] = s, n, 0
    vt = 0
    while top >= 0:
        cs, cn = ws_s[top], ws_n[top]
        if cn <= 128:
            ws_val[vt] = _block(x, cs, cn)
            vt += 1
            top -= 1
        elif ws_state[top] == 0:
            ws_state[top] = 1
            n2 = cn // 2
            n2 -= n2 % 8
            ws_s[top + 1], ws_n[top + 1], ws_state[top + 1] = cs + n2, cn - n2, 0  # right
            ws_s[top + 2], ws_n[top + 2], ws_state[top + 2] = cs, n2, 0  # left, evaluated first
            top += 2
        else:
            ws_val[vt - 2] = ws_val[vt - 2] + ws_val[vt - 1]
            vt -= 1
            top -= 1
    return ws_val[0]


@nb.njit(cache=True, nogil=True)
def dot_rows(indptr, indices, data, scale, dense, rb, buf, ws_s, ws_n, ws_state, ws_val):
    # products of row rb with the row scattered in `dense` (zero where absent), in rb's column
    # order, zeros dropped: the entries of scipy's elementwise product row, in its order
    k = 0
    s = row_scale(scale, rb)
    for j in range(indptr[rb], indptr[rb + 1]):
        p = dense[indices[j]] * value(data, j, s)  # 0 where row a has no entry (finite data)
        if p != 0:  # measured faster than a branch-free compaction (0.28 s vs 0.43 s, 30,520 edges)
            buf[k] = p
            k += 1
    if k == 0:
        return 0.0
    if k == 1:
        return np.float64(buf[0])
    return np.float64(buf[0] + pairwise(buf, 1, k - 1, ws_s, ws_n, ws_state, ws_val))


@nb.njit(cache=True, nogil=True)
def edge_dots(indptr, indices, data, scale, a, b, ncols, out):
    """``out[e] = T_a[e] . T_b[e]`` as scipy computes it (see :func:`prt.refine.criteria._kernels`). Serial
    and GIL-free: :func:`prt.refine.criteria.edge_dots` runs chunks of edges on a thread pool (numba's
    static ``prange`` waited on descheduled threads on a busy 2-core machine). Row ``a`` is scattered
    into a dense buffer once per run of equal ``a`` (edges sorted by key: about 3.4 per run).

    :func:`prt.refine.criteria.edge_dots` passes ``indptr, indices, a, b`` as unsigned views (uint64,
    uint32|uint64): numba then indexes without the negative-index wraparound test, 1.5 x faster on
    the 30,520 edges of a 10,201-vertex mesh with the same results."""
    buf, dense, ws_val = work_buffers(data, ncols)
    ws_s = np.empty(64, np.int64)
    ws_n = np.empty(64, np.int64)
    ws_state = np.empty(64, np.int64)
    cur = a[0] if len(a) else a.dtype.type(0)
    fresh = True
    for e in range(len(a)):
        if fresh or a[e] != cur:
            fresh = False
            dense[:] = 0  # a memset: half the time of clearing the previous row's entries one by one
            cur = a[e]
            s = row_scale(scale, cur)
            for j in range(indptr[cur], indptr[cur + 1]):
                dense[indices[j]] = value(data, j, s)
        out[e] = dot_rows(indptr, indices, data, scale, dense, b[e], buf, ws_s, ws_n, ws_state, ws_val)


@nb.njit(cache=True, nogil=True)
def sqnorms(indptr, data, scale, out):
    for r in range(len(out)):
        s = 0.0
        sc = row_scale(scale, r)
        for j in range(indptr[r], indptr[r + 1]):
            x = np.float64(value(data, j, sc))
            s += x * x
        out[r] = s


@nb.njit(cache=True, nogil=True)
def csr_times_dense(indptr, indices, data, scale, L, out, col_block):
    """``out (n, K) = CSR (n, M) @ L (M, K)``, each row summed in index order from 0.0 in ``out``'s type:
    ``out`` float64 (``L`` float64, or float32 taken to float64 exactly; every value taken to float64 first:
    scipy's ``csr_matvecs`` on ``float64(L)``), or ``out`` float32 for float32 values (or float16 codes) and
    float32 ``L`` (scipy's ``csr_matvecs`` on the float32 rows and ``L``); the same bits as scipy either way.
    Serial and GIL-free: :func:`prt.refine.criteria.relit` runs blocks of rows on a thread pool (``indptr``
    the block's ``n + 1`` row pointers into the whole ``indices, data``; ``scale`` the block's ``n`` row
    scales, or empty).

    The columns are swept in blocks of ``col_block`` (the rows of ``L`` one block reads stay in the cache
    while every row of the row block takes its entries there; a row's cursor carries on from block to
    block, so each row's sum is still one sum in index order; an index >= M is an IndexError). Four
    non-zeros per sweep over the row's K sums, added one after the other in index order (so the same sums,
    rounding for rounding): a quarter of the loads and stores of ``out``'s row."""
    n = indptr.shape[0] - 1
    M, K = L.shape[0], L.shape[1]
    cur = np.empty(n, np.int64)
    for i in range(n):
        cur[i] = indptr[i]
        for k in range(K):
            out[i, k] = 0.0
    c0 = 0
    while c0 < M:
        c1 = min(M, c0 + max(1, col_block))
        for i in range(n):
            sc = row_scale(scale, i)
            jj, end = cur[i], indptr[i + 1]
            while jj + 4 <= end and indices[jj + 3] < c1:
                a0, j0 = widen(value(data, jj, sc), out), indices[jj]
                a1, j1 = widen(value(data, jj + 1, sc), out), indices[jj + 1]
                a2, j2 = widen(value(data, jj + 2, sc), out), indices[jj + 2]
                a3, j3 = widen(value(data, jj + 3, sc), out), indices[jj + 3]
                for k in range(K):
                    out[i, k] = ((((out[i, k] + a0 * widen(L[j0, k], out)) + a1 * widen(L[j1, k], out))
                                 + a2 * widen(L[j2, k], out)) + a3 * widen(L[j3, k], out))
                jj += 4
            while jj < end and indices[jj] < c1:
                a, j = widen(value(data, jj, sc), out), indices[jj]
                for k in range(K):
                    out[i, k] += a * widen(L[j, k], out)
                jj += 1
            cur[i] = jj
        c0 = c1
    for i in range(n):  # a column index >= M was never reached by a block: the rows do not fit L
        if cur[i] != indptr[i + 1]:
            raise IndexError("csr_times_dense: a column index is beyond L's rows")


@nb.njit(cache=True, nogil=True)
def rms_differences(rad, a, b, out):
    """``out[e] = sqrt(mean_k (rad[a[e], k] - rad[b[e], k])^2)`` with numpy's bits for
    ``np.sqrt(np.mean(d * d, axis=1))``: the squares summed as its reduction over a contiguous row does
    (:func:`pairwise` over all K, K >= 1), divided by K, square root. ``rad (n, K) float64``; ``a, b (E,)``."""
    K = rad.shape[1]
    buf = np.empty(K, np.float64)
    ws_s = np.empty(64, np.int64)
    ws_n = np.empty(64, np.int64)
    ws_state = np.empty(64, np.int64)
    ws_val = np.empty(64, np.float64)
    for e in range(len(a)):
        ra, rb = a[e], b[e]
        for k in range(K):
            d = rad[ra, k] - rad[rb, k]
            buf[k] = d * d
        out[e] = np.sqrt(pairwise(buf, 0, K, ws_s, ws_n, ws_state, ws_val) / K)


@nb.njit(cache=True, nogil=True, error_model="numpy")  # a zero divisor gives inf, as in numpy, not an exception
def face_screen_density(p, f, nv, W, o, F, tx, ty, px, dens, u, dist, inside):
    """:func:`prt.refine.criteria.screen_terms` at the points ``W (S, 3)`` (barycentric) of the faces ``f (m, 3)``
    of ``p (n, 3)`` with the normalised sum of their vertex normals ``nv (n, 3)`` (``(0, 1, 0)`` where it is
    zero, as :func:`prt.geometry.mesh.normalize`), point-major (point ``s`` of face ``i`` at ``s m + i``):
    ``dens, dist (S m,) float64``, ``u (S m, 3) float64``, ``inside (S m,) bool`` written. ``o (3,)``, ``F (3, 3)``
    and ``tx, ty, px`` as :class:`prt.refine.criteria.ScreenCamera` holds them. Every sum in the order of the
    numpy code (``(x0 y0 + x1 y1) + x2 y2``; the point ``(W0 a + W1 b) + W2 c``), so the same bits."""
    m = f.shape[0]
    S = W.shape[0]
    for i in range(m):
        a, b, c = f[i, 0], f[i, 1], f[i, 2]
        n0 = (nv[a, 0] + nv[b, 0]) + nv[c, 0]
        n1 = (nv[a, 1] + nv[b, 1]) + nv[c, 1]
        n2 = (nv[a, 2] + nv[b, 2]) + nv[c, 2]
        ln = np.sqrt((n0 * n0 + n1 * n1) + n2 * n2)
        if ln > 1e-300:
            n0, n1, n2 = n0 / ln, n1 / ln, n2 / ln
        else:
            n0, n1, n2 = 0.0, 1.0, 0.0
        for s in range(S):
            k = s * m + i
            d0 = ((W[s, 0] * p[a, 0] + W[s, 1] * p[b, 0]) + W[s, 2] * p[c, 0]) - o[0]
            d1 = ((W[s, 0] * p[a, 1] + W[s, 1] * p[b, 1]) + W[s, 2] * p[c, 1]) - o[1]
            d2 = ((W[s, 0] * p[a, 2] + W[s, 1] * p[b, 2]) + W[s, 2] * p[c, 2]) - o[2]
            r = np.sqrt((d0 * d0 + d1 * d1) + d2 * d2)
            dist[k] = r
            dm = max(r, 1e-300)
            u0, u1, u2 = d0 / dm, d1 / dm, d2 / dm
            u[k, 0], u[k, 1], u[k, 2] = u0, u1, u2
            z = (u0 * F[2, 0] + u1 * F[2, 1]) + u2 * F[2, 2]
            zs = max(z, 1e-12)
            ins = (z > 0) and abs((u0 * F[0, 0] + u1 * F[0, 1]) + u2 * F[0, 2]) <= tx * zs \
                and abs((u0 * F[1, 0] + u1 * F[1, 1]) + u2 * F[1, 2]) <= ty * zs
            inside[k] = ins
            if ins:
                dens[k] = px * abs((n0 * u0 + n1 * u1) + n2 * u2) / ((dm * dm) * ((zs * zs) * zs))
            else:
                dens[k] = 0.0
