"""Issue 13's family weights, measured: each family's mesh with ``weights = "equal"`` and ``"relative"``
(:attr:`prt.refine.config.Family.weights`) against uniform ``--side`` x ``--side`` at ``--vertices``, under
the scene's own lighting and the family's in-between rotations (the relighting experiment's "inside" set):
the ratio of mesh RMSE to uniform's, own / mean / largest, and the count of rotations where the family mesh
is worse. A diagnostic beside the reproduction, not part of it.

Run from the repository root, e.g.::

    python scripts/family_weights.py scenes/bunny_rooitou.toml --quick
    python scripts/family_weights.py default --quick --families 45:19,180:72
"""
from __future__ import annotations

import argparse
import dataclasses
import sys

sys.path.insert(0, ".")

import numpy as np  # noqa: E402


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("scene", help="scene spec: default, or a scene file")
    ap.add_argument("--quick", action="store_true", help="the reproduction's quick settings")
    ap.add_argument("--vertices", type=int, default=1681, help="vertices of the family meshes (all refined objects)")
    ap.add_argument("--side", type=int, default=41, help="the uniform mesh's side (N x N vertices; grid receivers)")
    ap.add_argument("--families", default="45:19,180:72", help="families as in reproduce-paper --families (W:K,...)")
    a = ap.parse_args(argv)

    from harness.cli.scenes import load_scene
    from harness.experiments import relighting as rl
    from harness.experiments.config import ReproduceConfig
    from harness.experiments.run import SceneRun

    cfg = ReproduceConfig(quick=a.quick).resolved()
    scene = load_scene(a.scene, cfg.width, cfg.width)
    run = SceneRun(scene, cfg)
    u = run.variant("uniform", "-", a.side * a.side)
    print(f"{scene.name}: mesh RMSE / uniform {a.side}x{a.side}'s at {a.vertices} vertices "
          f"({'quick' if a.quick else 'full'} settings): own lighting, in-between rotations mean / max / worse")
    for fam in rl.parse_families(a.families):
        tests = [t for t in rl.lighting_set(run.scene, [fam]) if rl.held_out_kind(t, fam) == "inside"]
        envs = [scene.environment] + [t.environment for t in tests]
        run.lightings_of(envs)
        ue = np.array([run.mesh_rmse_under(u, e)["mesh_rmse"] for e in envs])
        for w in ("equal", "relative"):
            f = dataclasses.replace(fam, weights=w)
            v = run.variant("adaptive", "family", a.vertices, family=f)
            r = np.array([run.mesh_rmse_under(v, e)["mesh_rmse"] for e in envs]) / ue
            print(f"  {f.label():24s} weights {w:8s}  own {r[0]:.3f}   in-between {r[1:].mean():.3f} / "
                  f"{r[1:].max():.3f} / worse on {int((r[1:] > 1).sum())} of {len(r) - 1}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
