"""Environment -> lighting coefficients: lat-long maps in Mitsuba's convention and the procedural sky
(:mod:`~prt.lighting.envmap`), their energy-conserving projection onto the cube map
(:mod:`~prt.lighting.projection`), and the Haar coefficients with the non-linear truncation of Ng et
al. 2003 (:mod:`~prt.lighting.coefficients`)."""
from prt.lighting.coefficients import (Lighting, Weighting, check_k, lighting, lighting_coefficients, support_area,
                                      truncate)
from prt.lighting.envmap import procedural_sky, read_envmap, rotation_y
from prt.lighting.projection import cube_flux, from_latlong

__all__ = ["Lighting", "Weighting", "check_k", "lighting", "lighting_coefficients", "support_area", "truncate",
           "procedural_sky", "read_envmap", "rotation_y", "cube_flux", "from_latlong"]
