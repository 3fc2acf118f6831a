"""numba kernels of the transfer precompute (:func:`prt.transfer.compute_transfer`), imported lazily
(only when numba is installed). Compiled on first use and cached on disk (``cache=True``); every
kernel releases the GIL (``nogil``), so one worker's kernels overlap another worker's embree call.

They do, vertex by vertex in L1-sized buffers, exactly the float32 operations of the numpy chunk
path (``prt.transfer.precompute._chunk_transfer_numpy``) in the same order (no fastmath, so no FMA
contraction), hence the same rays, the same sparsity pattern and bit-identical values:

- :func:`ray_setup`: ``cos = nx dx + ny dy + nz dz`` (float32) and, for each texel with
  ``cos > 0``, the ray's float32 origin and direction written into preallocated buffers;
- :func:`finish`: the cosines again, the occlusion codes of embree scattered in (``code != -1``:
  blocked), ``* float32(1/pi)``, the Haar pyramid of :func:`prt.basis.wavelet.haar_cube_f32` in place,
  the row threshold ``|c| >= max(max|c| * float32(rel), tiny)`` and the CSR row written out.

Arrays: ``n32 (c, 3) float32`` normals, ``org (c, 3) float32`` ray origins (already offset),
``dT (3, M) float32`` texel directions by component, ``d32 (M, 3) float32``, ``M = 6 R^2``.
"""

import numba as nb
import numpy as np


@nb.njit(cache=True, nogil=True)
def ray_setup(n32, org, dT, d32, o_out, d_out, tex, nray, nface):
    """The rays of vertices ``0..c-1`` (texel order, ``cos > 0`` in float32) into ``o_out, d_out (cap, 3) float32`` with their texels ``tex (cap,) int32`` and
    per-vertex counts ``nray (c,) int64`` and per cube face ``nface (c, 6) int64``. Returns the rays written (``cap >= c * M`` suffices)."""
    c = n32.shape[0]
    M = dT.shape[1]
    F = M // 6
    zero = np.float32(0.0)
    k = 0
    for v in range(c):
        nx, ny, nz = n32[v, 0], n32[v, 1], n32[v, 2]
        ox, oy, oz = org[v, 0], org[v, 1], org[v, 2]
        k0 = k
        for t in range(M):
            cs = nx * dT[0, t]
            cs += ny * dT[1, t]
            cs += nz * dT[2, t]
            if cs > zero:
                o_out[k, 0] = ox
                o_out[k, 1] = oy
                o_out[k, 2] = oz
                d_out[k, 0] = d32[t, 0]
                d_out[k, 1] = d32[t, 1]
                d_out[k, 2] = d32[t, 2]
                tex[k] = t
                k += 1
        prev = k0
        for f in range(6):  # tex is ascending: rays per face by bisection
            e = k0 + np.searchsorted(tex[k0:k], (f + 1) * F)
            nface[v, f] = e - prev
            prev = e
        nray[v] = k - k0
    return k


@nb.njit(cache=True, nogil=True, fastmath=True)
def _absmax(x):
    # max |x|: exact in any order (no NaN in transfer), so fastmath only lets it vectorise
    m = np.float32(0.0)
    for i in range(x.shape[0]):
        m = max(m, abs(x[i]))
    return m


@nb.njit(cache=True, nogil=True)
def _haar_face(a, out, base, R):
    # haar_cube_f32 on one face: a (R*R,) float32 scratch (destroyed), out[base:base+R*R]
    half = np.float32(0.5)
    n = R
    while n > 1:
        h = n // 2
        for i in range(h):
            r0 = 2 * i * R
            r1 = r0 + R
            for j in range(h):
                a00 = a[r0 + 2 * j]
                a01 = a[r0 + 2 * j + 1]
                a10 = a[r1 + 2 * j]
                a11 = a[r1 + 2 * j + 1]
                s0 = a00 + a01
                d0 = a00 - a01
                s1 = a10 + a11
                d1 = a10 - a11
                out[base + (h + i) * R + j] = (s0 - s1) * half
                out[base + i * R + h + j] = (d0 + d1) * half
                out[base + (h + i) * R + h + j] = (d0 - d1) * half
                a[i * R + j] = (s0 + s1) * half  # in place: (i, j) is never read again at this level
        n = h
    out[base] = a[0]


@nb.njit(cache=True, nogil=True)
def _face_weights(nx, ny, nz, dT, b, F, inv_pi, a, cb):
    # cosines of the face's texels b..b+F-1 into cb (float32, in :func:`ray_setup`'s order of
    # operations) and the cosine weights max(cos, 0) / pi into a; branchless: vectorised
    zero = np.float32(0.0)
    for q in range(F):
        t = b + q
        cs = nx * dT[0, t]
        cs += ny * dT[1, t]
        cs += nz * dT[2, t]
        cb[q] = cs
        a[q] = (cs if cs > zero else zero) * inv_pi


@nb.njit(cache=True, nogil=True)
def finish(n32, dT, codes, tex, nface, traced, inv_pi, rel, R, data, indices, counts, sq, a, cb, row):
    """Transfer rows of vertices ``0..c-1`` into CSR pieces; returns the non-zeros written.

    The cosines are recomputed (as in :func:`ray_setup`); codes (rays,) int32 embree OCCLUDED
    results in ray order (-1: unblocked), with tex and nface from :func:`ray_setup` (nface is used
    even when not ``traced``, to skip faces below the horizon); data (cap,) float32, indices (cap,)
    int32 (cap >= c * M), counts (c,) int64 out, sq (c,) float64 out: the squared norms of the kept
    rows (float64 squares added in index order, as ``np.bincount`` adds them); a and cb (R*R,) and
    row (M,) float32 scratch.
    """
    c = n32.shape[0]
    F = R * R
    zero = np.float32(0.0)
    k = 0
    nz = 0
    for v in range(c):
        nx, ny, nzn = n32[v, 0], n32[v, 1], n32[v, 2]
        amax = zero
        for f in range(6):
            if nface[v, f] == 0:  # face below the horizon: all its coefficients are 0, none kept
                continue
            b = f * F
            _face_weights(nx, ny, nzn, dT, b, F, inv_pi, a, cb)
            if traced:  # occluded texels -> 0 (0 * inv_pi = 0: same as zeroing before the scaling)
                for j in range(k, k + nface[v, f]):
                    if codes[j] != -1:
                        a[tex[j] - b] = zero
            k += nface[v, f]
            _haar_face(a, row, b, R)
            amax = max(amax, _absmax(row[b:b + F]))
        start = nz
        nz = _write_row(row, nface[v], amax, rel, F, data, indices, nz)
        counts[v] = nz - start
        sq[v] = _sqnorm(data, start, nz)
    return nz


@nb.njit(cache=True, nogil=True)
def _write_row(row, face_rays, amax, rel, F, data, indices, nz):
    # the row's CSR entries from data[nz]: |c| >= max(amax * rel, tiny) on the faces with rays
    # (face_rays (6,) int64; a face without any is below the horizon: all 0, none kept); returns the new nz
    thr = amax * rel
    tiny = np.float32(np.finfo(np.float32).tiny)
    if thr < tiny:
        thr = tiny
    for f in range(6):
        if face_rays[f] == 0:
            continue
        for t in range(f * F, (f + 1) * F):
            x = row[t]
            if abs(x) >= thr:
                data[nz] = x
                indices[nz] = t
                nz += 1
    return nz


@nb.njit(cache=True, nogil=True)
def _sqnorm(data, a, b):
    # sum of float64(x)^2 over data[a:b] in order (np.bincount's order: prt.refine.criteria.row_sqnorms)
    s = 0.0
    for j in range(a, b):
        x = np.float64(data[j])
        s += x * x
    return s


_OCC8_SYMBOL = "prt_embree_rtcOccluded8"


#: whether :func:`bind_embree` registered ``rtcOccluded8`` (the fused kernels need it)
HAVE_EMBREE = False


def bind_embree() -> bool:
    """Register the address of ``rtcOccluded8`` (of :func:`prt.backends.embree.library_path`'s library) under
    a private symbol name, for :func:`trace_finish` and :func:`trace_rays8` (compiled, or loaded
    from numba's cache, after this). Called by :func:`prt.transfer.precompute._kernels`, not at import."""
    global HAVE_EMBREE
    from prt.backends import embree as _embree

    if not HAVE_EMBREE and _embree.library_path() is not None:
        import ctypes

        import llvmlite.binding as llb

        llb.add_symbol(_OCC8_SYMBOL, ctypes.cast(_embree._LIB["lib"].rtcOccluded8, ctypes.c_void_p).value)
        HAVE_EMBREE = True
    return HAVE_EMBREE


_u = nb.types.uintp


_occ8 = nb.types.ExternalFunction(_OCC8_SYMBOL, nb.types.void(_u, _u, _u, _u))


#: RTCRay8 (embree4/rtcore_ray.h), structure of arrays: field index * 8 + lane, 32-byte aligned
RAY8_FLOATS = 96


def ray8_buffer() -> tuple[np.ndarray, np.ndarray]:
    """A 64-byte-aligned ``(96,) float32`` RTCRay8 and a ``(8,) int32`` valid mask (all lanes on)."""
    raw = np.zeros(RAY8_FLOATS + 16, np.float32)
    off = (-raw.ctypes.data % 64) // 4
    valid = np.full(8, -1, np.int32)
    return raw[off:off + RAY8_FLOATS], valid


@nb.njit(cache=True, nogil=True)
def _trace8(scene, args, ray, valid, a, lane_q, lanes):
    # trace the first `lanes` lanes of the packet; occluded texels (tfar set to -inf) -> a[q] = 0
    if lanes < 8:
        for j in range(8):
            valid[j] = -1 if j < lanes else 0
    _occ8(valid.ctypes.data, scene, ray.ctypes.data, args)
    if lanes < 8:
        for j in range(8):
            valid[j] = -1
    for j in range(lanes):
        if ray[64 + j] < np.float32(0.0):
            a[lane_q[j]] = np.float32(0.0)


@nb.njit(cache=True, nogil=True)
def trace_finish(scene, args, n32, org, dT, d32, inv_pi, rel, R, data, indices, counts, sq, a, cb, row, ray, valid,
                 lane_q, face_rays):
    """Transfer rows of vertices ``0..c-1`` with their visibility rays traced here; returns (nnz, rays).

    Same numbers as :func:`ray_setup`, an embreex OCCLUDED call and :func:`finish`: per face, the
    cosines ``cb`` and ``a = max(cos, 0) / pi``; every texel with ``cos > 0`` becomes a lane of an
    8-ray packet (origin ``org[v]``, tnear 0, tfar 1e37, as embreex sets them) traced by
    ``rtcOccluded8`` at the scene handle ``scene`` with ``RTCOccludedArguments`` at ``args``;
    occluded texels -> 0; then the face's Haar pyramid, and the row's threshold and CSR write
    (with its squared norm into ``sq (c,) float64``, as :func:`finish`).

    ray (96,) float32 32-byte-aligned RTCRay8, valid (8,) int32 all -1, lane_q (8,) int32,
    face_rays (6,) int64, a and cb (R*R,) float32, row (M,) float32: scratch.
    """
    c = n32.shape[0]
    F = R * R
    zero = np.float32(0.0)
    tfar = np.float32(1e37)
    ri = ray.view(np.uint32)
    rays = 0
    nz = 0
    for v in range(c):
        nx, ny, nzn = n32[v, 0], n32[v, 1], n32[v, 2]
        for j in range(8):  # the fields shared by the vertex's rays (embree does not write them)
            ray[j] = org[v, 0]
            ray[8 + j] = org[v, 1]
            ray[16 + j] = org[v, 2]
            ray[24 + j] = zero  # tnear
            ray[56 + j] = zero  # time
            ri[72 + j] = np.uint32(0xFFFFFFFF)  # mask
            ri[80 + j] = np.uint32(0)  # id
            ri[88 + j] = np.uint32(0)  # flags
        amax = zero
        for f in range(6):
            b = f * F
            _face_weights(nx, ny, nzn, dT, b, F, inv_pi, a, cb)
            lanes = 0
            pos = 0
            for q in range(F):
                if cb[q] > zero:
                    t = b + q
                    ray[32 + lanes] = d32[t, 0]
                    ray[40 + lanes] = d32[t, 1]
                    ray[48 + lanes] = d32[t, 2]
                    ray[64 + lanes] = tfar
                    lane_q[lanes] = q
                    lanes += 1
                    pos += 1
                    if lanes == 8:
                        _trace8(scene, args, ray, valid, a, lane_q, 8)
                        lanes = 0
            if lanes:
                _trace8(scene, args, ray, valid, a, lane_q, lanes)
            rays += pos
            face_rays[f] = pos
            if pos == 0:  # face below the horizon: all its coefficients are 0, none kept
                continue
            _haar_face(a, row, b, R)
            amax = max(amax, _absmax(row[b:b + F]))
        start = nz
        nz = _write_row(row, face_rays, amax, rel, F, data, indices, nz)
        counts[v] = nz - start
        sq[v] = _sqnorm(data, start, nz)
    return nz, rays


@nb.njit(cache=True, nogil=True)
def trace_rays8(scene, args, o, d, codes, ray, valid):
    """Bare ``rtcOccluded8`` over prebuilt rays ``o, d (n, 3) float32`` (8 consecutive rays a packet),
    codes (n,) int32 out as embreex writes them (0: occluded, -1: not). The benchmarks' baseline
    for the cost of the packets alone."""
    n = o.shape[0]
    ri = ray.view(np.uint32)
    for j in range(8):
        ray[24 + j] = 0.0
        ray[56 + j] = 0.0
        ri[72 + j] = np.uint32(0xFFFFFFFF)
        ri[80 + j] = np.uint32(0)
        ri[88 + j] = np.uint32(0)
    for s in range(0, n, 8):
        m = min(8, n - s)
        for j in range(8):
            valid[j] = -1 if j < m else 0
        for j in range(m):
            i = s + j
            ray[j] = o[i, 0]
            ray[8 + j] = o[i, 1]
            ray[16 + j] = o[i, 2]
            ray[32 + j] = d[i, 0]
            ray[40 + j] = d[i, 1]
            ray[48 + j] = d[i, 2]
            ray[64 + j] = np.float32(1e37)
        _occ8(valid.ctypes.data, scene, ray.ctypes.data, args)
        for j in range(m):
            codes[s + j] = 0 if ray[64 + j] < np.float32(0.0) else -1
    for j in range(8):
        valid[j] = -1


@nb.njit(cache=True, nogil=True)
def mask_indices(mask, M, indptr, out):  # pragma: no cover - jitted
    """The column indices of the set bits of column masks ``mask (r, W) uint8`` (:func:`mask_bits`' order: bit
    ``7 - j % 8`` of byte ``j // 8`` is column ``j``; bits at or past ``M`` ignored), row after row in
    increasing column order, into ``out (nnz,)`` (the bits :meth:`prt.transfer.compact.CompactRows.indices_of`
    makes with ``np.unpackbits``), ``indptr (r + 1,)`` the rows' offsets into ``out`` (from 0). Returns the
    first row whose set bits are not ``indptr[r + 1] - indptr[r]``, or -1 when every row's are (writing only
    inside a row's own range of ``out``)."""
    W = mask.shape[1]
    for r in range(mask.shape[0]):
        k = indptr[r]
        end = indptr[r + 1]
        for w in range(W):
            byte = np.int64(mask[r, w])
            if byte == 0:
                continue
            for bit in range(8):
                if byte & (128 >> bit):
                    j = w * 8 + bit
                    if j < M:
                        if k >= end:
                            return r
                        out[k] = j
                        k += 1
        if k != end:
            return r
    return -1


@nb.njit(cache=True, nogil=True)
def mask_bits(indices, counts, out):  # pragma: no cover - jitted
    """Column masks of rows given by their column ``indices (nnz,)`` and ``counts (r,)`` into ``out (r, W)
    uint8`` (zeroed here): bit ``7 - j % 8`` of byte ``j // 8`` set for column ``j`` (``np.packbits``
    order), the bits :func:`prt.transfer.compact.mask_rows` sets."""
    out[:] = 0
    k = 0
    for r in range(counts.shape[0]):
        for _ in range(counts[r]):
            j = np.int64(indices[k])
            out[r, j >> 3] |= np.uint8(128 >> (j & 7))
            k += 1
