"""Images from per-vertex colours: Mitsuba's perspective camera (:mod:`~prt.render.camera`) and Gouraud
rasterisation by primary rays (:mod:`~prt.render.raster`)."""
from prt.render.camera import camera_frame, film_to_directions, primary_rays
from prt.render.raster import RenderResult, interpolate, render

__all__ = ["camera_frame", "film_to_directions", "primary_rays", "RenderResult", "interpolate", "render"]
