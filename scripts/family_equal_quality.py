"""Issue 13's equal-quality goal, measured directly: the mesh error of ``family`` meshes at several vertex
counts over uniform ``--side`` x ``--side``'s, under the in-between rotations of the ±45°/19 family (the
relighting experiment's "inside" set), as the mean and largest ratio and the count of rotations where the
family mesh is worse. A diagnostic beside the reproduction, not part of it.

Run from the repository root, e.g.::

    python scripts/family_equal_quality.py default --quick --vertices 3060,5000 --families 45:19,45:55
    python scripts/family_equal_quality.py default --quick --vertices 3060,4000 --base-vertices 26
    python scripts/family_equal_quality.py default --quick --vertices 3060,3750 --base-vertices 26 --split edge \
        --min-edge 0.02 --coverage

``--coverage`` also says where each family mesh's vertices lie: in the swept region (the uniform triangles a
shadow boundary crosses under some rotation of the ±45° window every 1°, ``scripts/swept_boundary.py``), in a
halo within ``HALO`` uniform spacings of it, or elsewhere, each with its density against uniform's vertices
there (a vertex is counted in the region of the uniform triangle whose centroid is nearest).
"""
from __future__ import annotations

import argparse
import dataclasses
import os
import sys

sys.path.insert(0, ".")
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))  # swept_boundary, beside this script

import numpy as np  # noqa: E402

#: ``--coverage``: the halo around the swept region, in uniform spacings
HALO = 2.5


def coverage_regions(run, u) -> tuple:
    """``(centroids (m, 3), region (m,) int8, uniform counts (3,))`` of the uniform variant ``u``'s receiver
    triangles: region 0 swept (:func:`swept_boundary.swept_faces` over ±45° every 1°), 1 within :data:`HALO`
    spacings of a swept centroid, 2 elsewhere; the counts are uniform's vertices nearest each region's
    triangles (its vertices located as the family meshes' are)."""
    from scipy.spatial import cKDTree

    from swept_boundary import swept_faces

    rec = u.receiver
    P, F = rec.positions, rec.faces
    swept, _ = swept_faces(run, u, np.arange(-45.0, 45.0 + 1e-9, 1.0))
    c = P[F].mean(axis=1)
    spacing = float(np.median(np.linalg.norm(P[F[:, 1]] - P[F[:, 0]], axis=1)))
    region = np.full(len(F), 2, np.int8)
    if swept.any():
        d, _ = cKDTree(c[swept]).query(c)
        region[d <= HALO * spacing] = 1
    region[swept] = 0
    counts = np.bincount(region[cKDTree(c).query(P)[1]], minlength=3)
    return c, region, counts


def coverage_line(regions, positions) -> str:
    """Where ``positions (n, 3)`` (a family mesh's receiver vertices) lie among :func:`coverage_regions`."""
    from scipy.spatial import cKDTree

    c, region, ucount = regions
    got = np.bincount(region[cKDTree(c).query(np.asarray(positions, np.float64))[1]], minlength=3)
    names = ("swept region", f"halo (<= {HALO:g} spacings)", "elsewhere")
    return "; ".join(f"{n} {int(g):,} vertices ({g / max(int(k), 1):.2f} of uniform's {int(k):,})"
                     for n, g, k in zip(names, got, ucount))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("scene", help="scene spec: default, or a scene file")
    ap.add_argument("--quick", action="store_true", help="the reproduction's quick settings (96 x 96, R = 16)")
    ap.add_argument("--vertices", default="3060,5000", help="comma-separated vertex counts of the family meshes")
    ap.add_argument("--families", default="45:19", help="families as in reproduce-paper --families (W:K,...)")
    ap.add_argument("--side", type=int, default=101, help="the uniform mesh's side (N x N vertices)")
    ap.add_argument("--base-vertices", type=int, default=None,
                    help="base grid side of the adaptive meshes (default RefineConfig's)")
    ap.add_argument("--split", default="red_green", choices=("red_green", "edge"),
                    help="how the adaptive meshes are split (RefineConfig.split)")
    ap.add_argument("--per-rotation", action="store_true",
                    help="also print each in-between rotation's ratio (angle: ratio; * where the family mesh is worse)")
    ap.add_argument("--min-edge", default=None,
                    help="the adaptive meshes' edge-length floor (RefineConfig.min_edge; e.g. the uniform mesh's "
                         "spacing, 2 / (side - 1) on the default scene's 2 x 2 ground, which 'uniform' names on a "
                         "grid receiver; default none)")
    from typing import get_args

    from prt.refine.config import Priority

    ap.add_argument("--priority", default=None, choices=get_args(Priority),
                    help="the adaptive meshes' priority (RefineConfig.priority; default the criterion's own, auto)")
    ap.add_argument("--flip", action="store_true",
                    help="flip the edge-split meshes' edges to the diagonals with the smaller term (RefineConfig.flip)")
    ap.add_argument("--coverage", action="store_true",
                    help="also print how many of each mesh's vertices lie in the swept region, its halo and elsewhere")
    ap.add_argument("--tie", default=None, metavar="LO:HI[:STEP]",
                    help="also search, by bisection on multiples of STEP (default 50) in LO .. HI, for the fewest "
                         "vertices at which each family mesh is no worse than uniform under every rotation (it "
                         "assumes that holding is monotone in the count; the counts it tried are printed)")
    a = ap.parse_args(argv)
    tie = None
    if a.tie is not None:
        try:
            tie = [int(x) for x in a.tie.split(":")]
            lo, hi, step = (tie + [50])[:3]
            assert len(tie) in (2, 3) and 0 < lo < hi and step > 0
        except (ValueError, AssertionError):
            ap.error(f"--tie: expected LO:HI or LO:HI:STEP with 0 < LO < HI and STEP > 0, got {a.tie!r}")

    from harness.cli.scenes import load_scene
    from harness.experiments import relighting as rl
    from harness.experiments.config import ReproduceConfig
    from harness.experiments.run import SceneRun
    from prt.refine.config import Family

    class Run(SceneRun):
        def refine_config(self, *args, **kw):
            rc = super().refine_config(*args, **kw)
            if a.base_vertices is not None and rc.method == "adaptive":
                rc = dataclasses.replace(rc, base_vertices=int(a.base_vertices))
            if a.min_edge is not None and rc.method == "adaptive":
                rc = dataclasses.replace(rc, min_edge=float(a.min_edge))
            if a.priority is not None and rc.method == "adaptive":
                rc = dataclasses.replace(rc, priority=a.priority)
            if a.flip and rc.method == "adaptive":
                rc = dataclasses.replace(rc, flip=True)
            return rc

    cfg = ReproduceConfig(quick=a.quick).resolved()
    scene = load_scene(a.scene, cfg.width, cfg.width)
    if a.min_edge == "uniform":
        grid = scene.objects[scene.receiver_index()].grid
        if grid is None:
            ap.error("--min-edge uniform: the receiver is not a grid; give the floor in scene units")
        a.min_edge = float(grid[0]) / (a.side - 1)
    elif a.min_edge is not None:
        try:
            a.min_edge = float(a.min_edge)
        except ValueError:
            ap.error(f"--min-edge: expected a length or 'uniform', got {a.min_edge!r}")
    run = Run(scene, cfg)
    fam19 = Family(rotations=19, window_deg=45.0)
    tests = [t for t in rl.lighting_set(run.scene, [fam19]) if rl.held_out_kind(t, fam19) == "inside"]
    run.lightings_of([t.environment for t in tests])
    u = run.variant("uniform", "-", a.side * a.side)
    ue = np.array([run.mesh_rmse_under(u, t.environment)["mesh_rmse"] for t in tests])
    base = a.base_vertices or "default"
    floor = f", edge floor {a.min_edge:g}" if a.min_edge else ""
    floor += f", priority {a.priority}" if a.priority else ""
    floor += ", flips" if a.flip else ""
    regions = coverage_regions(run, u) if a.coverage else None
    print(f"{scene.name}: uniform {a.side}x{a.side} under the {len(tests)} in-between rotations of ±45°/19: "
          f"mesh RMSE mean {ue.mean():.4g}; adaptive base {base}, {a.split} splits{floor}")
    for fam in rl.parse_families(a.families):
        for n in (int(x) for x in a.vertices.split(",")):
            v = run.variant("adaptive", "family", n, family=fam, split=a.split)
            r = np.array([run.mesh_rmse_under(v, t.environment)["mesh_rmse"] for t in tests]) / ue
            got = int(v.stats.get("vertices", n))
            short = f" (stopped at {got:,}: {got / a.side ** 2:.0%}, stop {v.stats.get('stop')})" if got != n else ""
            print(f"  family {fam.label()} at {n:,} vertices ({n / a.side ** 2:.0%} of uniform's){short}: ratio mean "
                  f"{r.mean():.3f}, max {r.max():.3f}, worse on {int((r > 1).sum())} of {len(r)}", flush=True)
            if regions is not None:
                print("    " + coverage_line(regions, v.receiver.positions))
            if a.per_rotation:
                print("    " + ", ".join(f"{t.rotation_deg:+g}°: {x:.3f}{'*' if x > 1 else ''}" for t, x in zip(tests, r)))
        if tie is not None:
            print("    " + tie_search(lambda n: worst_ratio(run, fam, n, a.split, tests, ue), lo, hi, step))
    return 0


def worst_ratio(run, fam, n: int, split: str, tests, ue) -> float:
    """The largest ratio of the ``fam`` mesh of ``n`` vertices' mesh RMSE to uniform's (``ue``) under ``tests``."""
    v = run.variant("adaptive", "family", n, family=fam, split=split)
    return float(max(run.mesh_rmse_under(v, t.environment)["mesh_rmse"] / e for t, e in zip(tests, ue)))


def tie_search(worst, lo: int, hi: int, step: int) -> str:
    """Bisection for the fewest vertices, a multiple of ``step`` in ``lo .. hi``, at which ``worst(n) <= 1``,
    assuming it is monotone: one line with the answer and every count tried."""
    a, b = -(-lo // step), hi // step
    tried = {}

    def holds(k):
        tried[k * step] = worst(k * step)
        return tried[k * step] <= 1.0

    if not holds(b):
        found = f"none up to {b * step:,}"
    elif holds(a):
        found = f"{a * step:,} or fewer"
    else:
        while b - a > 1:  # worst(a) > 1 >= worst(b)
            mid = (a + b) // 2
            if holds(mid):
                b = mid
            else:
                a = mid
        found = f"{b * step:,}"
    steps = ", ".join(f"{n:,}: {w:.3f}" for n, w in sorted(tried.items()))
    return f"holds on every rotation from {found} vertices (largest ratio at the counts tried: {steps})"


if __name__ == "__main__":
    raise SystemExit(main())
