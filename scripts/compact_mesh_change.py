"""Whether the float16 storage changes the refined meshes (issue 14): the default scene refined by each
criterion to two budgets at R = 32 in float32 and in float16 (whose criteria read the decoded rows).
Run from the repository root: python scripts/compact_mesh_change.py"""
import sys

sys.path.insert(0, ".")
import numpy as np
from prt.scene.model import default_scene
from prt.refine import RefineConfig, refine_scene
from prt.config import PRTConfig
scene = default_scene(41)
for crit in ("paper", "lighting"):
    for budget in (1681, 4000):
        cfg = RefineConfig(method="adaptive", criterion=crit, vertices=budget)
        r = {s: refine_scene(scene, cfg, PRTConfig(R=32, storage=s)) for s in ("float32", "float16")}
        a, b = (r[s].scene.objects[r[s].index] for s in ("float32", "float16"))
        pa = {tuple(np.round(p, 9)) for p in a.positions}; pb = {tuple(np.round(p, 9)) for p in b.positions}
        same = a.positions.shape == b.positions.shape and np.array_equal(a.positions, b.positions) and np.array_equal(a.faces, b.faces)
        print(f"{crit} {budget}: identical mesh {same}; vertices {len(pa)} vs {len(pb)}, in both {len(pa & pb)}, "
              f"only float32 {len(pa - pb)}, only float16 {len(pb - pa)}; bytes {r['float32'].transfer.nbytes/1e6:.2f} vs {r['float16'].transfer.nbytes/1e6:.2f} MB", flush=True)
