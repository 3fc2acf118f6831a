"""numba kernel of :func:`prt.lighting.projection.from_latlong` (imported lazily, only when numba is installed):
the same sub-texel quadrature of Mitsuba's bilinear lat-long lookup, one pass, no temporaries.

Arguments: ``env (H, W, 3) float32``; ``frames (6, 3, 3) float64`` (N, U, V rows); ``c (n,) float64``
sub-texel centres in [-1, 1]; ``w_sub (n, n) float64`` exact sub-texel solid angles;
``shifts (K,) float64`` the rotations about +y as azimuth offsets (degrees / 360, added to ``u``: one pass
maps each sub-texel's direction to lat-long once for all K); ``sub`` sub-texels per texel;
``out (K, 6, R, R, 3) float64`` accumulated radiance x solid angle.
"""

import math

import numba as nb
import numpy as np


@nb.njit(cache=True, nogil=True, parallel=True)
def project(env, frames, c, w_sub, shifts, sub, out):
    H, W = env.shape[0], env.shape[1]
    n = c.shape[0]
    R = n // sub
    K = shifts.shape[0]
    for job in nb.prange(6 * R):  # (face, texel row): rows of one face never share an output texel row
        f = job // R
        tj = job % R
        N0, N1, N2 = frames[f, 0, 0], frames[f, 0, 1], frames[f, 0, 2]
        U0, U1, U2 = frames[f, 1, 0], frames[f, 1, 1], frames[f, 1, 2]
        V0, V1, V2 = frames[f, 2, 0], frames[f, 2, 1], frames[f, 2, 2]
        for yy in range(tj * sub, (tj + 1) * sub):
            y = c[yy]
            for xx in range(n):
                x = c[xx]
                l0 = N0 + x * U0 + y * V0
                l1 = N1 + x * U1 + y * V1
                l2 = N2 + x * U2 + y * V2
                nn = math.sqrt(l0 * l0 + l1 * l1 + l2 * l2)
                l0 /= nn
                l1 /= nn
                l2 /= nn
                u0 = math.atan2(l0, -l2) / (2 * math.pi)
                v = math.acos(min(1.0, max(-1.0, l1))) / math.pi
                py = min(1.0, max(0.0, v)) * (H - 1)
                y0 = min(math.floor(py), H - 2)
                fy = py - y0
                j0 = int(y0)
                j1 = j0 + 1
                wt = w_sub[yy, xx]
                ti = xx // sub
                for k in range(K):
                    # a rotation about +y by t degrees adds t / 360 to the azimuth u
                    u = u0 + shifts[k]
                    u = u - math.floor(u)
                    px = u * W - 0.5
                    x0 = math.floor(px)
                    fx = px - x0
                    i0 = int(x0) % W
                    i1 = (i0 + 1) % W
                    for ch in range(3):
                        # float32 like the numpy path's lookup_uv
                        a = np.float32(env[j0, i0, ch] * (1 - fx) + env[j0, i1, ch] * fx)
                        b = np.float32(env[j1, i0, ch] * (1 - fx) + env[j1, i1, ch] * fx)
                        val = np.float32(a * (1 - fy) + b * fy)
                        out[k, f, tj, ti, ch] += val * wt
