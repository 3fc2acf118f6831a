"""numba kernels of the relight (:func:`prt.relight.relight_numba`), imported lazily: only when
numba is installed and the ``numba`` backend is on (:mod:`prt.backends`)."""
from __future__ import annotations

import numpy as np
from numba import njit

from prt.backends.values import axpy4, fetch_add, h2f

#: dense columns summed in float32 before the partial sum is added to the float64 accumulators:
#: float32 FMAs are about twice as fast as float64 ones here (AVX2 on 2 cores), and a 32-term float32
#: sum keeps the error near 1e-7 of its magnitude (a float32 sum of all 2,000+ terms reaches 1e-5)
F32_CHUNK = 32

#: sparse entries (columns of a tile stored sparse) summed in float32 before the partial sums are added in
#: float64: a row takes at most one term from each, so at most this many terms a float32 sum
SPARSE_CHUNK = 128


@njit(cache=True, nogil=True)
def select(L, pos, spos):  # pragma: no cover - jitted
    """Kept (non-zero) rows of L (M, 3) f64 split by storage: dense rows of D with (kd, 3) f32
    lighting, sparse column indices with (ks, 3) f64 lighting (pos, spos as in ColumnLayout)."""
    M = L.shape[0]
    kd = 0
    ks = 0
    for j in range(M):
        if L[j, 0] != 0.0 or L[j, 1] != 0.0 or L[j, 2] != 0.0:
            if pos[j] >= 0:
                kd += 1
            else:
                ks += 1
    dsel = np.empty(kd, np.int64)
    dL = np.empty((kd, 3), np.float32)
    ssel = np.empty(ks, np.int64)
    sL = np.empty((ks, 3), np.float64)
    kd = 0
    ks = 0
    for j in range(M):
        if L[j, 0] != 0.0 or L[j, 1] != 0.0 or L[j, 2] != 0.0:
            if pos[j] >= 0:
                dsel[kd] = pos[j]
                for c in range(3):
                    dL[kd, c] = np.float32(L[j, c])
                kd += 1
            else:
                ssel[ks] = spos[j]
                for c in range(3):
                    sL[ks, c] = L[j, c]
                ks += 1
    return dsel, dL, ssel, sL

def dense_shift(dL) -> int:
    """The power of two ``S`` by which :func:`block_kernel` takes the dense lighting ``dL (kd, 3)
    float32``: 0, lowered so that ``max |dL| * 2^S`` stays below 2^14. A code's half is below 2^15 (the
    row's largest is scaled into [2^14, 2^15)), so every product stays below 2^29 and a float32 partial
    sum of ``F32_CHUNK`` x 4 of them below 2^36: finite for any finite lighting. The products are those
    of ``dL`` and the halves scaled by a power of two, so the sums are exact scalings of the unshifted
    ones (the same bits after the shift is undone in float64)."""
    m = float(np.abs(dL).max(initial=0.0))
    if not np.isfinite(m):
        raise ValueError("lighting coefficients are not finite")
    e = int(np.frexp(m)[1]) if m > 0 else 0
    return int(min(0, 14 - e))


@njit(fastmath=True, cache=True, nogil=True)
def block_kernel(b0, b1, D, col_major, group, dsel, dL, shift, sptr, srow, sval, ssel, sL, Ks, block, scale, alb,
                 out):  # pragma: no cover - jitted
    """Vertex blocks b0 .. b1-1 of out (n, 3) f32 = (sum_j dL[j] D[dsel[j]] + sparse part) * scale * alb.

    D (Kd * n,) and sval (nnz,): the stored values, float32 or float16 codes (uint16), read as float32 by
    :func:`prt.backends.values.h2f` in registers (never into a decoded copy). D is block-major
    (:class:`prt.transfer.layout.ColumnLayout`): block ``b``'s piece of dense column ``j`` is the ``m``
    values from ``a * Kd + j * m`` (``a = b * block``), or from ``j * n + a`` where ``col_major`` (the
    layout's ``baseline``); ``group`` 8 or 4: dense columns a pass (the baseline's 4). sptr (nb*Ks+1,) int32 or
    int64 (Ks sparse columns); srow (nnz,) u16; scale (n,) f32 per-vertex scales of the float16 storage, applied once per
    vertex after the sum (empty for float32: 1); alb (1 or n, 3) f64. dL (kd, 3) f32 is the dense lighting
    times ``2^shift`` (:func:`dense_shift` for float16, 0 for float32: exact), undone in float64.
    float64 accumulators in L1; the dense columns in groups of ``F32_CHUNK`` summed in float32 (eight
    columns a pass over the block's float32 partial sums, then four where a group ends on a multiple of
    four), each group's sum added to the float64 accumulators; the last ``kd % 4`` dense columns in
    float64; then the block's non-zeros of the kept sparse columns.
    """
    n = out.shape[0]
    Kd = D.shape[0] // n
    kd = dsel.shape[0]
    ks = ssel.shape[0]
    kd4 = kd - kd % 4
    per_vertex = alb.shape[0] > 1
    scaled = scale.shape[0] > 0
    down = 2.0 ** (-shift)  # float64: undoes 2^shift, exactly
    for b in range(b0, b1):
        a = b * block
        m = min(n, a + block) - a
        base = a if col_major else a * Kd
        stride = n if col_major else m
        a0 = np.zeros(m, np.float64)
        a1 = np.zeros(m, np.float64)
        a2 = np.zeros(m, np.float64)
        t0 = np.empty(m, np.float32)
        t1 = np.empty(m, np.float32)
        t2 = np.empty(m, np.float32)
        for c0 in range(0, kd4, F32_CHUNK):
            t0[:] = 0.0
            t1[:] = 0.0
            t2[:] = 0.0
            end = min(c0 + F32_CHUNK, kd4)
            jj = c0
            while group == 8 and jj + 8 <= end:
                o0 = base + dsel[jj] * stride
                o1 = base + dsel[jj + 1] * stride
                o2 = base + dsel[jj + 2] * stride
                o3 = base + dsel[jj + 3] * stride
                o4 = base + dsel[jj + 4] * stride
                o5 = base + dsel[jj + 5] * stride
                o6 = base + dsel[jj + 6] * stride
                o7 = base + dsel[jj + 7] * stride
                r0 = D[o0:o0 + m]
                r1 = D[o1:o1 + m]
                r2 = D[o2:o2 + m]
                r3 = D[o3:o3 + m]
                r4 = D[o4:o4 + m]
                r5 = D[o5:o5 + m]
                r6 = D[o6:o6 + m]
                r7 = D[o7:o7 + m]
                g = dL[jj:jj + 8]
                for v in range(m):
                    x0 = h2f(r0[v])
                    x1 = h2f(r1[v])
                    x2 = h2f(r2[v])
                    x3 = h2f(r3[v])
                    x4 = h2f(r4[v])
                    x5 = h2f(r5[v])
                    x6 = h2f(r6[v])
                    x7 = h2f(r7[v])
                    t0[v] += (g[0, 0] * x0 + g[1, 0] * x1 + g[2, 0] * x2 + g[3, 0] * x3
                              + g[4, 0] * x4 + g[5, 0] * x5 + g[6, 0] * x6 + g[7, 0] * x7)
                    t1[v] += (g[0, 1] * x0 + g[1, 1] * x1 + g[2, 1] * x2 + g[3, 1] * x3
                              + g[4, 1] * x4 + g[5, 1] * x5 + g[6, 1] * x6 + g[7, 1] * x7)
                    t2[v] += (g[0, 2] * x0 + g[1, 2] * x1 + g[2, 2] * x2 + g[3, 2] * x3
                              + g[4, 2] * x4 + g[5, 2] * x5 + g[6, 2] * x6 + g[7, 2] * x7)
                jj += 8
            while jj < end:  # four columns at a time (groups and kd4 are multiples of four)
                o0 = base + dsel[jj] * stride
                o1 = base + dsel[jj + 1] * stride
                o2 = base + dsel[jj + 2] * stride
                o3 = base + dsel[jj + 3] * stride
                r0 = D[o0:o0 + m]
                r1 = D[o1:o1 + m]
                r2 = D[o2:o2 + m]
                r3 = D[o3:o3 + m]
                g = dL[jj:jj + 4]
                for v in range(m):
                    x0 = h2f(r0[v])
                    x1 = h2f(r1[v])
                    x2 = h2f(r2[v])
                    x3 = h2f(r3[v])
                    t0[v] += g[0, 0] * x0 + g[1, 0] * x1 + g[2, 0] * x2 + g[3, 0] * x3
                    t1[v] += g[0, 1] * x0 + g[1, 1] * x1 + g[2, 1] * x2 + g[3, 1] * x3
                    t2[v] += g[0, 2] * x0 + g[1, 2] * x1 + g[2, 2] * x2 + g[3, 2] * x3
                jj += 4
            for v in range(m):
                a0[v] += np.float64(t0[v]) * down
                a1[v] += np.float64(t1[v]) * down
                a2[v] += np.float64(t2[v]) * down
        for jj in range(kd4, kd):
            o0 = base + dsel[jj] * stride
            r0 = D[o0:o0 + m]
            l00, l01, l02 = np.float64(dL[jj, 0]) * down, np.float64(dL[jj, 1]) * down, np.float64(dL[jj, 2]) * down
            for v in range(m):
                x0 = np.float64(h2f(r0[v]))
                a0[v] += l00 * x0
                a1[v] += l01 * x0
                a2[v] += l02 * x0
        bs = b * Ks
        for jj in range(ks):
            s = ssel[jj]
            l00, l01, l02 = sL[jj, 0], sL[jj, 1], sL[jj, 2]
            for i in range(sptr[bs + s], sptr[bs + s + 1]):
                r = np.int64(srow[i])
                x0 = np.float64(h2f(sval[i]))
                a0[r] += l00 * x0
                a1[r] += l01 * x0
                a2[r] += l02 * x0
        for v in range(m):
            q = a + v if per_vertex else 0
            sc = np.float64(scale[a + v]) if scaled else 1.0
            out[a + v, 0] = np.float32(a0[v] * sc * alb[q, 0])
            out[a + v, 1] = np.float32(a1[v] * sc * alb[q, 1])
            out[a + v, 2] = np.float32(a2[v] * sc * alb[q, 2])


@njit(fastmath=True, cache=True, nogil=True)
def tile_kernel(t0, t1, claim, D, dptr, dcol, sptr, scol, soff, srow, sval, where, keep, Ld, shift, block, sub,
                parts, scale, order, alb, out):  # pragma: no cover - jitted
    """Tiles t0 .. t1-1 of a :class:`prt.transfer.blocks.TileLayout`: out[order[a + v]] (n, 3) f32 =
    (sum over the tile's kept dense pieces p of Ld[col p] D[p] + its kept sparse entries) * scale * alb.

    claim: empty, the tiles in order; else a shared ``(1,) int64`` counter (set to ``t0`` by the caller)
    from which each call takes its next tile (:func:`prt.backends.values.fetch_add`) until it reaches ``t1``:
    threads each running one call share the tiles dynamically. Each tile is summed alone, by one call, so
    the bits do not depend on which call takes it.

    keep (k,) int64: the kept columns in increasing order, read through ``where (M, T)``; empty: every
    column, read from the tiles' own lists (the same pieces in the same order, so the same bits as
    ``keep = arange(M)``). Ld (M, 3) f32: the lighting times ``2^shift`` (:func:`dense_shift`, 0 for
    float32), undone in float64, for the dense pieces and the sparse entries alike (so the float32 partial
    sums of both stay finite). D and sval are float32 values or float16 codes (read by
    :func:`prt.backends.values.h2f` in registers). Each tile: float64 accumulators in L1; its kept dense pieces in chunks of ``F32_CHUNK``
    summed in float32 eight (or four, when fewer than half the tile's pieces are kept) a pass, each chunk's
    sum added in float64; the last ``kd % 4`` pieces in float64; then its kept sparse entries, each
    non-zero one four-lane multiply-add into float32 partial sums (:func:`prt.backends.values.axpy4`, rows
    of four: the three channels and a zero), added in float64 every ``SPARSE_CHUNK`` entries. srow: uint8
    rows within parts of ``sub`` rows (``parts`` a tile); scale (n,) f32 in layout order (empty for
    float32); order (n,): the vertex of each layout row."""
    n = out.shape[0]
    per_vertex = alb.shape[0] > 1
    scaled = scale.shape[0] > 0
    down = 2.0 ** (-shift)
    every = keep.shape[0] == 0
    P = 0
    for t in range(t0, t1):
        P = max(P, dptr[t + 1] - dptr[t], sptr[t + 1] - sptr[t])
    doffs = np.empty(P, np.int64)
    dg = np.empty((P, 3), np.float32)
    ents = np.empty(P, np.int64)
    sg = np.zeros((P, 4), np.float32)  # lane 3 stays 0: four lanes a row, one vector operation
    rows = min(n, block)  # one tile's scratch, allocated once a call and cleared for each tile
    A0, A1, A2 = np.empty(rows, np.float64), np.empty(rows, np.float64), np.empty(rows, np.float64)
    S0, S1, S2 = np.empty(rows, np.float32), np.empty(rows, np.float32), np.empty(rows, np.float32)
    SACC, S64 = np.zeros((rows, 4), np.float32), np.empty(4 * rows, np.float64)
    dynamic = claim.shape[0] > 0
    t = fetch_add(claim, 1) if dynamic else t0
    while t < t1:
        a = t * block
        m = min(n, a + block) - a
        p0 = dptr[t]
        base = p0 * block
        e0 = sptr[t]
        kd = 0
        ks = 0
        if every:
            for p in range(dptr[t + 1] - p0):
                c = np.int64(dcol[p0 + p])
                doffs[kd] = base + p * m
                dg[kd, 0], dg[kd, 1], dg[kd, 2] = Ld[c, 0], Ld[c, 1], Ld[c, 2]
                kd += 1
            for e in range(sptr[t + 1] - e0):
                c = np.int64(scol[e0 + e])
                ents[ks] = e0 + e
                sg[ks, 0], sg[ks, 1], sg[ks, 2] = Ld[c, 0], Ld[c, 1], Ld[c, 2]
                ks += 1
        else:
            for jj in range(keep.shape[0]):
                c = keep[jj]
                w = np.int64(where[c, t])
                if w >= 0:
                    doffs[kd] = base + w * m
                    dg[kd, 0], dg[kd, 1], dg[kd, 2] = Ld[c, 0], Ld[c, 1], Ld[c, 2]
                    kd += 1
                elif w <= -2:
                    ents[ks] = e0 - 2 - w
                    sg[ks, 0], sg[ks, 1], sg[ks, 2] = Ld[c, 0], Ld[c, 1], Ld[c, 2]
                    ks += 1
        group = 8 if 2 * kd >= dptr[t + 1] - p0 else 4
        kd4 = kd - kd % 4
        a0, a1, a2 = A0[:m], A1[:m], A2[:m]
        a0[:] = 0.0
        a1[:] = 0.0
        a2[:] = 0.0
        s0, s1, s2 = S0[:m], S1[:m], S2[:m]
        for c0 in range(0, kd4, F32_CHUNK):
            s0[:] = 0.0
            s1[:] = 0.0
            s2[:] = 0.0
            end = min(c0 + F32_CHUNK, kd4)
            jj = c0
            while group == 8 and jj + 8 <= end:
                r0 = D[doffs[jj]:doffs[jj] + m]
                r1 = D[doffs[jj + 1]:doffs[jj + 1] + m]
                r2 = D[doffs[jj + 2]:doffs[jj + 2] + m]
                r3 = D[doffs[jj + 3]:doffs[jj + 3] + m]
                r4 = D[doffs[jj + 4]:doffs[jj + 4] + m]
                r5 = D[doffs[jj + 5]:doffs[jj + 5] + m]
                r6 = D[doffs[jj + 6]:doffs[jj + 6] + m]
                r7 = D[doffs[jj + 7]:doffs[jj + 7] + m]
                g = dg[jj:jj + 8]
                for v in range(m):
                    x0 = h2f(r0[v])
                    x1 = h2f(r1[v])
                    x2 = h2f(r2[v])
                    x3 = h2f(r3[v])
                    x4 = h2f(r4[v])
                    x5 = h2f(r5[v])
                    x6 = h2f(r6[v])
                    x7 = h2f(r7[v])
                    s0[v] += (g[0, 0] * x0 + g[1, 0] * x1 + g[2, 0] * x2 + g[3, 0] * x3
                              + g[4, 0] * x4 + g[5, 0] * x5 + g[6, 0] * x6 + g[7, 0] * x7)
                    s1[v] += (g[0, 1] * x0 + g[1, 1] * x1 + g[2, 1] * x2 + g[3, 1] * x3
                              + g[4, 1] * x4 + g[5, 1] * x5 + g[6, 1] * x6 + g[7, 1] * x7)
                    s2[v] += (g[0, 2] * x0 + g[1, 2] * x1 + g[2, 2] * x2 + g[3, 2] * x3
                              + g[4, 2] * x4 + g[5, 2] * x5 + g[6, 2] * x6 + g[7, 2] * x7)
                jj += 8
            while jj < end:
                r0 = D[doffs[jj]:doffs[jj] + m]
                r1 = D[doffs[jj + 1]:doffs[jj + 1] + m]
                r2 = D[doffs[jj + 2]:doffs[jj + 2] + m]
                r3 = D[doffs[jj + 3]:doffs[jj + 3] + m]
                g = dg[jj:jj + 4]
                for v in range(m):
                    x0 = h2f(r0[v])
                    x1 = h2f(r1[v])
                    x2 = h2f(r2[v])
                    x3 = h2f(r3[v])
                    s0[v] += g[0, 0] * x0 + g[1, 0] * x1 + g[2, 0] * x2 + g[3, 0] * x3
                    s1[v] += g[0, 1] * x0 + g[1, 1] * x1 + g[2, 1] * x2 + g[3, 1] * x3
                    s2[v] += g[0, 2] * x0 + g[1, 2] * x1 + g[2, 2] * x2 + g[3, 2] * x3
                jj += 4
            for v in range(m):
                a0[v] += np.float64(s0[v]) * down
                a1[v] += np.float64(s1[v]) * down
                a2[v] += np.float64(s2[v]) * down
        for jj in range(kd4, kd):
            r0 = D[doffs[jj]:doffs[jj] + m]
            l0, l1, l2 = np.float64(dg[jj, 0]) * down, np.float64(dg[jj, 1]) * down, np.float64(dg[jj, 2]) * down
            for v in range(m):
                x = np.float64(h2f(r0[v]))
                a0[v] += l0 * x
                a1[v] += l1 * x
                a2[v] += l2 * x
        sacc = SACC[:m]  # zero: every flush below clears it
        s64 = S64[:4 * m]
        s64[:] = 0.0
        flat = sacc.reshape(4 * m)
        for c0 in range(0, ks, SPARSE_CHUNK):  # the sparse entries, SPARSE_CHUNK at a time summed in float32
            for jj in range(c0, min(c0 + SPARSE_CHUNK, ks)):
                e = ents[jj] * parts
                lv = (sg[jj, 0], sg[jj, 1], sg[jj, 2], sg[jj, 3])
                for q in range(parts):
                    lo = np.uint64(q * sub)
                    for i in range(np.uint64(soff[e + q]), np.uint64(soff[e + q + 1])):
                        axpy4(sacc, lo + np.uint64(srow[i]), lv, h2f(sval[i]))
            for k in range(4 * m):
                s64[k] += np.float64(flat[k])
                flat[k] = 0.0
        for v in range(m):
            a0[v] += s64[4 * v] * down
            a1[v] += s64[4 * v + 1] * down
            a2[v] += s64[4 * v + 2] * down
        for v in range(m):
            row = order[a + v]
            q = row if per_vertex else 0
            sc = np.float64(scale[a + v]) if scaled else 1.0
            out[row, 0] = np.float32(a0[v] * sc * alb[q, 0])
            out[row, 1] = np.float32(a1[v] * sc * alb[q, 1])
            out[row, 2] = np.float32(a2[v] * sc * alb[q, 2])
        t = fetch_add(claim, 1) if dynamic else t + 1
