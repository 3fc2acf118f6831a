"""The cube-map domain both lighting and transfer live in: ``6 x R x R`` texel directions with exact
solid angles (:mod:`~prt.basis.cubemap`) and the orthonormal 2-D Haar basis per face
(:mod:`~prt.basis.wavelet`)."""
from prt.basis.cubemap import FACE_FRAMES, check_resolution, directions_to_index, solid_angles, texel_directions
from prt.basis.wavelet import haar_cube_f32, haar_forward, haar_inverse

__all__ = ["FACE_FRAMES", "check_resolution", "directions_to_index", "solid_angles", "texel_directions",
           "haar_cube_f32", "haar_forward", "haar_inverse"]
