"""Relighting: per-vertex radiance ``B = albedo * (T . L)`` in the wavelet domain
(:mod:`~prt.relight.product`)."""
from prt.relight.product import relight, relight_columns, relight_dense, relight_numba, relight_simple

__all__ = ["relight", "relight_columns", "relight_dense", "relight_numba", "relight_simple"]
