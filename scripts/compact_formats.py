"""Candidate value formats for the stored transfer (issue 14), measured on the default scene at R = 32,
all lighting terms: float16 scaled per vertex, and linear 8-bit (per-vertex or per-face scales), 10-
and 12-bit codes with a per-vertex scale; prints each object's added relative RMSE of the relit
vertices against float32 and the bytes per vertex (2-byte index + the value bits + the scales).
Run from the repository root: python scripts/compact_formats.py"""
import sys
import time

import numpy as np

sys.path.insert(0, ".")
from prt.scene.model import default_scene
from prt.config import PRTConfig
from prt.pipeline import scene_transfers
from prt.transfer.context import PrecomputeContext
scene = default_scene()
cfg = PRTConfig(R=32, k="all", storage="float32")
t0=time.time()
ts = scene_transfers(scene, cfg)
print("precompute", time.time()-t0, [t.n for t in ts])
L = PrecomputeContext.for_scene(scene, cfg).lighting(scene.environment, k="all").coeffs
R=32; M=6*R*R
def q_f16(m):
    m = m.copy(); n=m.shape[0]
    rmax = np.maximum.reduceat(np.abs(m.data), m.indptr[:-1]) if m.nnz else np.zeros(n)
    s = (rmax / 2**14).astype(np.float32); rows = np.repeat(np.arange(n), np.diff(m.indptr))
    c = (m.data / s[rows]).astype(np.float16)
    m.data = c.astype(np.float32) * s[rows]; return m, 4*m.nnz + 4*n
def q_8(m, bits=8, perface=False):
    m = m.copy(); n=m.shape[0]; rows = np.repeat(np.arange(n), np.diff(m.indptr))
    key = rows*6 + (m.indices // (R*R)) if perface else rows
    nk = n*6 if perface else n
    mx = np.zeros(nk); np.maximum.at(mx, key, np.abs(m.data))
    q = 2**(bits-1)-1
    s = (mx / q).astype(np.float32)
    c = np.rint(m.data / np.where(s[key]>0, s[key], 1))
    m.data = (c * s[key]).astype(np.float32); return m, (2+bits/8)*m.nnz + 4*nk
for ti, t in enumerate(ts):
    a = (t.matrix @ L).astype(np.float64)
    print(f"obj {ti} n={t.n} nnz/v={t.nnz/t.n:.0f} f32 B/v={t.nbytes/t.n:.0f}")
    for name, fn in [("f16", q_f16), ("q8", q_8), ("q8face", lambda m: q_8(m, perface=True)), ("q10", lambda m: q_8(m, bits=10)), ("q12", lambda m: q_8(m, bits=12))]:
        mq, nb = fn(t.matrix)
        b = (mq @ L).astype(np.float64)
        rel = np.sqrt(np.mean((a-b)**2))/np.sqrt(np.mean(a**2))
        print(f"  {name}: rel {rel:.2e}  B/v {nb/t.n:.0f}")
