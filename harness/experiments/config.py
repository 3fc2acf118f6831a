"""Settings of ``prt-harness reproduce-paper`` and the columns of metrics.csv."""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass

from prt.refine.config import RefineConfig

#: metrics.csv: one row per (scene, experiment, method, criterion, setting, environment). The columns
#: are documented in harness/experiments/run.py (module docstring).
CSV_COLUMNS = ["scene", "experiment", "method", "criterion", "setting", "environment", "vertices", "triangles",
               "data_bytes", "rmse", "rel_rmse", "ssim", "flip", "mesh_rmse", "mesh_rel_rmse", "receiver_rmse",
               "precompute_s", "relight_ms", "render_s", "reference_spp", "rays", "passes", "min_angle_deg",
               # issue 12
               "alpha", "mesh_ssim", "mesh_flip", "kb_per_vertex", "scene_data_bytes", "data_bytes_lossy",
               "kb_per_vertex_lossy", "scene_data_bytes_lossy", "floor_rmse", "reference_rel_noise",
               "reference_noise", "reference_converged", "near_mesh_rmse", "far_mesh_rmse", "near_rmse", "far_rmse",
               "near_floor_rmse", "far_floor_rmse", "rmse_tol", "ssim_tol", "flip_tol", "near_rmse_tol",
               "far_rmse_tol",
               # issue 13: the relighting experiment
               "rotation_deg", "held_out"]

#: the experiments run_scene knows ("alpha" also runs with "fig2" on a curved receiver)
EXPERIMENTS = ("fig2", "fig3", "sweep", "mitsuba_time", "relighting", "alpha")


@dataclass
class ReproduceConfig:
    """Settings of ``prt-harness reproduce-paper``."""

    quick: bool = False
    """smaller images, cube maps and spp; same experiments"""
    width: int | None = None
    """image width and height in pixels (default 256; quick 96)"""
    R: int | None = None
    """cube-map face resolution (default 32; quick 16)"""
    k: int | str = "all"
    """lighting wavelet terms kept, or "all" (the mesh comparison isolates mesh error with all terms)"""
    spp: int | None = None
    """Mitsuba reference samples per pixel (default 512; quick 128)"""
    criteria: str = "paper,lighting"
    """comma-separated subdivision criteria to compare with uniform"""
    alpha: float = RefineConfig.alpha
    """Eq. 4's normal-angle constant alpha (default: prt's, RefineConfig.alpha, so render and
    reproduce-paper agree; it changes nothing on a flat receiver; the "alpha" experiment reports 0, 1, 4)"""
    sweep_sides: str | None = None
    """comma-separated uniform grid sides for the sweeps (default 21,31,41,71,101; quick 21,41,101)"""
    spp_sweep: str | None = None
    """comma-separated spp for Mitsuba's error-vs-time curve (default 1,4,16,64,256; quick 1,4,16,64)"""
    experiments: str = "fig2,fig3,sweep,mitsuba_time,relighting"
    """comma-separated experiments to run"""
    splits: str = "red_green,edge,edge_flip"
    """how the relighting experiment's family meshes are split, comma-separated: red_green (the paper's 1-to-4
    splits), edge (edge splits, prt.refine.edgesplit: the mesh's column reads e.g. "family ±45°/19 edge"; made
    with alpha 0, which edge splits do not take), edge_flip (edge splits, then the data-dependent flips of
    prt.refine.config.RefineConfig.flip: "family ±45°/19 edge flip"); one mesh per family and split"""
    families: str = "45:19,45:91@9"
    """lighting families of the relighting experiment's family meshes, comma-separated (default: the ±45° window
    sampled every 5° and every 1°, the environment 10 % of the prior in both, so the report shows what a finer
    sampling of the same window buys: docs/criteria.md): WINDOW:COUNT is the
    scene's environment rotated about +y by COUNT angles evenly spaced over +-WINDOW degrees (endpoints
    included), WINDOW:COUNT+alt adds the scene's alternate environments, alt alone is the environment and
    its alternates, @OWN after any of them sets the environment's own weight (Family.own_weight, default 1;
    @0: the members alone); e.g. 45:19,180:72 or 45:19,45:19@0. Every mesh is judged by mesh error alone (no Mitsuba) half-way
    between each family's members, at rotations outside the window and under the alternates"""
    seed: int = 0
    """seed of the reference and of the PRT renderer's jitter"""
    cache_dir: str = ".cache"
    """where references and other reusable results are cached"""
    no_exr: bool = False
    """write PNGs only (no float32 EXR beside each image), e.g. for a report to publish"""

    def resolved(self) -> "ReproduceConfig":
        q = self.quick
        return dataclasses.replace(
            self, width=self.width or (96 if q else 256), R=self.R or (16 if q else 32),
            spp=self.spp or (128 if q else 512),
            sweep_sides=self.sweep_sides or ("21,41,101" if q else "21,31,41,71,101"),
            spp_sweep=self.spp_sweep or ("1,4,16,64" if q else "1,4,16,64,256"))

    def list(self, name) -> list:
        return [s.strip() for s in str(getattr(self, name)).split(",") if s.strip()]
