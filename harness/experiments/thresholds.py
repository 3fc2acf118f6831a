"""The figures that define success, checked in CI (tests/test_reproduce.py) on the quick reproduction
of the built-in scene (``prt-harness reproduce-paper --quick --scene default``).

Every threshold is a measured value with a stated margin. The measured values come from the quick run
(llvm_ad_rgb, R = 16, 96 x 96, 128 spp, adaptive base grid 21 x 21) on this project's 2-core machine,
2026-12-15, after issue 12 (the one eroded comparison mask, the ladder search with equal quality on
every measure); tests/test_reproduce.py prints them on every run. If a change moves them, re-measure and
update both the number and its source here; never loosen a threshold to turn a failure into a pass.
"""



#: PRT (uniform 101 x 101, all lighting terms) against Mitsuba: masked relative RMSE.
#: Measured 0.0710 over the eroded mask (0.0750 before issue 12 over the un-eroded one: the silhouette
#: pixels the erosion drops carried part of the error; R = 16 blurs the sun's shadow edge, and the
#: reference's own noise at 128 spp, 3.8 %, is part of it). Margin: x 1.25.
MAX_REL_RMSE_UNIFORM_HQ = 0.089


#: At equal vertex count (1,681): the best adaptive criterion's mesh error (against per-pixel PRT)
#: divided by uniform 41 x 41's. Measured 0.445 (lighting criterion: 0.0539 / 0.1211; the mesh error
#: has no mask against Mitsuba, so issue 12 left it unchanged). Margin: +0.1.
MAX_BEST_ADAPTIVE_MESH_RATIO_1681 = 0.55


#: ... and its error against Mitsuba must be strictly below uniform's (measured 0.1114 vs 0.1275 over
#: the eroded mask; 0.1179 vs 0.1340 before).
BEST_ADAPTIVE_BEATS_UNIFORM_VS_MITSUBA = True


#: Equal quality by mesh error (mesh RMSE, SSIM and FLIP against per-pixel PRT all not worse than
#: uniform 101 x 101's): the best criterion's smallest mesh, found by the search of every ladder budget
#: from the 441-vertex base and the bisection after it, as a fraction of 10,201 vertices. Measured
#: 0.127 (lighting, 1,298 vertices: first ladder hit 1,432, last miss 967). Margin: +0.08 (the
#: bisection's result moves with small error changes).
MAX_EQUAL_QUALITY_VERTEX_RATIO = 0.21
