"""Does an area-weighted transfer truncation buy bytes at equal relit error (issue 14)? Keeps
``|T_m| * area_m^p >= thr * max_row(|T| * area^p)`` (area_m: texels under Haar function m) for a few p
and thresholds, float16 storage, on the first two suite scenes (default, bunny_rooitou) at R = 32; prints
KB per receiver vertex / added relative RMSE (all terms) against float32 at the default threshold, and
the fewest KB within 0.1 %. Run from the repository root: python scripts/compact_area_weighted.py"""
import sys

sys.path.insert(0, ".")
import numpy as np, scipy.sparse as sp
from prt.scene.assets import list_suite_scenes
from prt.scene.build import load_scene_file
from prt.config import PRTConfig
from prt.pipeline import object_transfer
from prt.transfer.context import PrecomputeContext, occluders
from prt.transfer.compact import CompactRows
from prt.transfer.matrix import Transfer
from prt.relight.product import relight
from prt.lighting.coefficients import support_area
R=32
area = support_area(R)
def trunc(m, w, thr):
    m = sp.csr_matrix(m); n = m.shape[0]
    a = np.abs(m.data) * w[m.indices]
    rows = np.repeat(np.arange(n), np.diff(m.indptr))
    rmax = np.zeros(n); np.maximum.at(rmax, rows, a)
    keep = a >= thr * rmax[rows]
    indptr = np.concatenate([[0], np.cumsum(np.bincount(rows[keep], minlength=n))])
    return sp.csr_matrix((m.data[keep], m.indices[keep], indptr), shape=m.shape)
for path in list_suite_scenes()[:2]:
    scene = load_scene_file(path); cfg = PRTConfig(R=R, storage="float32")
    i = scene.receiver_index(); obj = scene.objects[i]
    ref = object_transfer(scene, i, cfg, caster=occluders(scene))
    L = PrecomputeContext.for_scene(scene, cfg).lighting(scene.environment, k="all").coeffs
    want = relight(ref, L, obj.albedo).astype(float)
    for p in (0.0, 0.25, 0.5, -0.25):
        w = area ** p
        res = []
        for thr in (1e-4, 2e-4, 3e-4, 5e-4, 1e-3, 2e-3, 4e-3):
            t = Transfer(CompactRows.from_csr(trunc(ref.stored, w, thr)), R)
            got = relight(t, L, obj.albedo).astype(float)
            e = np.sqrt(np.mean((got-want)**2)/np.mean(want**2))
            res.append((t.nbytes/t.n/1e3, e))
        ok = [kb for kb, e in res if e <= 1e-3]
        print(path.stem, "p=", p, " ".join(f"{kb:.2f}KB/{e:.1e}" for kb, e in res), "best within floor:", min(ok) if ok else None, flush=True)
