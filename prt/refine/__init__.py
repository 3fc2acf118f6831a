"""Subdivision of a scene object: uniform meshes (:mod:`~prt.refine.uniform`), the red-green machinery
(:mod:`~prt.refine.subdivide`), the per-triangle criteria of Eq. 4 (:mod:`~prt.refine.criteria`) and
the adaptive refinement that drives them with the precompute (:mod:`~prt.refine.adaptive`)."""
from prt.refine.adaptive import refine_scene
from prt.refine.config import RefineConfig, RefineResult
from prt.refine.uniform import uniform_object

__all__ = ["RefineConfig", "RefineResult", "refine_scene", "uniform_object"]
