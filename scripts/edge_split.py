"""Edge splits against the paper's red-green splits (:attr:`prt.refine.config.RefineConfig.split`), measured:
each criterion's mesh made both ways at ``--vertices``, its mesh RMSE over uniform ``--side`` x ``--side``'s
under the scene's own lighting and the family's in-between rotations (the relighting experiment's "inside"
set): own / mean / largest ratio, the count of rotations where it is worse, and the mesh's smallest angle.
A diagnostic beside the reproduction, not part of it.

Run from the repository root, e.g.::

    python scripts/edge_split.py scenes/bunny_rooitou.toml --quick
    python scripts/edge_split.py default --quick --criteria lighting,family --growth 0.2
"""
from __future__ import annotations

import argparse
import sys

sys.path.insert(0, ".")

import numpy as np  # noqa: E402


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("scene", help="scene spec: default, or a scene file")
    ap.add_argument("--quick", action="store_true", help="the reproduction's quick settings")
    ap.add_argument("--vertices", type=int, default=1681, help="vertices of the adaptive meshes (all refined objects)")
    ap.add_argument("--side", type=int, default=41, help="the uniform mesh's side (N x N vertices; grid receivers)")
    ap.add_argument("--family", default="45:19", help="the family whose in-between rotations are the test set (W:K)")
    ap.add_argument("--criteria", default="family", help="comma-separated: paper, lighting, family, midpoint")
    ap.add_argument("--growth", type=float, default=None, help="a pass's largest growth (default RefineConfig's)")
    ap.add_argument("--edge-min-angle", type=float, default=None,
                    help="edge splits' angle floor in degrees (RefineConfig.edge_min_angle_deg; default none)")
    ap.add_argument("--own-weight", type=float, default=None,
                    help="the family's Family.own_weight (default the family's: WINDOW:COUNT[@OWN] in --family)")
    ap.add_argument("--splits", default="red_green,edge", help="comma-separated: red_green, edge")
    ap.add_argument("--cache-dir", default=None, help="the transfer cache (default the reproduction's, .cache)")
    a = ap.parse_args(argv)

    import dataclasses

    from harness.cli.scenes import load_scene
    from harness.experiments import relighting as rl
    from harness.experiments.config import ReproduceConfig
    from harness.experiments.run import SceneRun

    cfg = ReproduceConfig(quick=a.quick).resolved()
    if a.cache_dir:
        cfg = dataclasses.replace(cfg, cache_dir=a.cache_dir)
    scene = load_scene(a.scene, cfg.width, cfg.width)
    run = SceneRun(scene, cfg)
    over = {k: v for k, v in (("growth", a.growth), ("edge_min_angle_deg", a.edge_min_angle)) if v is not None}
    if over:  # every adaptive mesh of this run with these settings (its cache key hashes them)
        base = run.refine_config

        def with_settings(*args, **kw):
            rc = base(*args, **kw)
            if rc.method != "adaptive":
                return rc
            return dataclasses.replace(rc, **{k: v for k, v in over.items() if k != "edge_min_angle_deg"
                                              or rc.split == "edge"})

        run.refine_config = with_settings
    fam = rl.parse_families(a.family)[0]
    if a.own_weight is not None:
        fam = dataclasses.replace(fam, own_weight=a.own_weight)
    tests = [t for t in rl.lighting_set(run.scene, [fam]) if rl.held_out_kind(t, fam) == "inside"]
    envs = [scene.environment] + [t.environment for t in tests]
    run.lightings_of(envs)
    u = run.variant("uniform", "-", a.side * a.side)
    ue = np.array([run.mesh_rmse_under(u, e)["mesh_rmse"] for e in envs])
    une = run.mesh_rmse_under(u, envs[0])
    print(f"{scene.name}: mesh RMSE / uniform {a.side}x{a.side}'s at {a.vertices} vertices "
          f"({'quick' if a.quick else 'full'} settings): own lighting, {fam.label()}'s in-between rotations "
          f"mean / max / worse, smallest angle; own lighting near / far the occluders (harness.experiments.run's "
          f"near_mesh_rmse, far_mesh_rmse) over uniform's")
    for crit in a.criteria.split(","):
        for split in rl.parse_splits(a.splits):
            v = run.variant("adaptive", crit, a.vertices, family=fam, split=split)
            r = np.array([run.mesh_rmse_under(v, e)["mesh_rmse"] for e in envs]) / ue
            own = run.mesh_rmse_under(v, envs[0])
            print(f"  {crit:8s} {split:9s}  own {r[0]:.3f}   in-between {r[1:].mean():.3f} / {r[1:].max():.3f} / "
                  f"worse on {int((r[1:] > 1).sum())} of {len(r) - 1}   smallest angle "
                  f"{v.stats.get('min_angle_deg', float('nan')):.1f} deg, {v.stats.get('passes')} passes; near "
                  f"{own['near_mesh_rmse'] / une['near_mesh_rmse']:.3f}, "
                  f"far {own['far_mesh_rmse'] / une['far_mesh_rmse']:.3f}",
                  flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
