"""How precise a lighting family's radiance ``T @ L`` is (issue 13's bookkeeping): a diagnostic, not part of
the reproduction; it prints the table of docs/criteria.md.

The scene's first refined object is meshed uniformly (``--side`` x ``--side``) and its transfer computed twice
at ``--R``: stored as float16 (the default format) and as float32. Under the family of ``--rotations``
rotations over ``--window`` degrees (a full turn by default: the bench's K = 72) it compares, relative to each
radiance's magnitude:

- the storage's rounding: float16 rows against float32 rows, both summed in float64;
- the sum's rounding: the float16 rows summed in float32 (``prt.refine.criteria.RELIT_FAMILY_DTYPE``, what the
  family criterion runs) against the same rows summed in float64, and the same for the float32 rows;

and times both sums on the float16 rows (their ratio; the seconds are this machine's).

Run from the repository root, e.g.::

    python scripts/relit_precision.py default
"""
from __future__ import annotations

import argparse
import time


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("scene", nargs="?", default="default", help="scene spec: default, or a scene file")
    ap.add_argument("--side", type=int, default=101, help="uniform grid side of the receiver (default 101)")
    ap.add_argument("--R", type=int, default=32, help="cube-map face resolution (default 32)")
    ap.add_argument("--rotations", type=int, default=72, help="family members (default 72)")
    ap.add_argument("--window", type=float, default=180.0, help="half-window in degrees (default 180: a full turn)")
    a = ap.parse_args(argv)

    import numpy as np

    from harness.cli.scenes import load_scene
    from prt.config import PRTConfig
    from prt.refine import criteria as C
    from prt.refine.adaptive import family_lightings
    from prt.refine.config import Family, RefineConfig
    from prt.refine.uniform import uniform_object
    from prt.transfer.context import PrecomputeContext, scene_caster
    from prt.transfer.precompute import compute_transfer

    scene = load_scene(a.scene, 64, 64)
    idx = next((i for i, o in enumerate(scene.objects) if o.refine), 0)
    obj = scene.objects[idx]
    obj = uniform_object(obj, a.side) if obj.grid is not None else obj
    rc = RefineConfig(criterion="family", family=Family(rotations=a.rotations, window_deg=a.window))
    caster = scene_caster(scene)
    rows = {}
    for storage in ("float16", "float32"):
        ctx = PrecomputeContext.for_scene(scene, PRTConfig(R=a.R, storage=storage))
        rows[storage] = compute_transfer(obj.positions, obj.normals, ctx, caster=caster)
    op = C.relit_operand(C.family_lighting(family_lightings(scene, rc, ctx)))

    def relit(T, dtype):
        old = C.RELIT_FAMILY_DTYPE
        C.RELIT_FAMILY_DTYPE = dtype
        try:
            C.relit(T, op)  # once to load the kernels
            t = time.perf_counter()
            r = C.relit(T, op)
            return r, time.perf_counter() - t
        finally:
            C.RELIT_FAMILY_DTYPE = old

    r16_64, t64 = relit(rows["float16"], np.float64)
    r16_32, t32 = relit(rows["float16"], np.float32)
    r32_64, _ = relit(rows["float32"], np.float64)
    r32_32, _ = relit(rows["float32"], np.float32)

    def rel(x, ref):
        d = np.abs(x - ref) / np.maximum(np.abs(ref), np.finfo(np.float64).tiny)
        return float(np.median(d)), float(d.max())

    n, nnz = rows["float16"].n, C._rows(rows["float16"]).nnz
    print(f"{a.scene}: {n:,} vertices ({a.side} x {a.side}), R = {a.R}, {nnz / max(n, 1):,.0f} non-zeros per row, "
          f"K = {op.values.shape[1]}")
    print("| radiance T @ L | median relative difference | max |")
    print("|---|---|---|")
    m, x = rel(r16_64, r32_64)
    print(f"| storage: float16 rows against float32 rows, both summed in float64 | {m:.2g} | {x:.2g} |")
    m, x = rel(r16_32, r16_64)
    print(f"| sum: float16 rows summed in float32 against float64 | {m:.2g} | {x:.2g} |")
    m, x = rel(r32_32, r32_64)
    print(f"| sum: float32 rows summed in float32 against float64 | {m:.2g} | {x:.2g} |")
    print(f"float32 sum {t32:.3f} s, float64 sum {t64:.3f} s: {t32 / t64:.2f} x the time")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
