"""Triangle meshes as plain arrays: procedural shapes, normals, validation, mesh files
(:mod:`~prt.geometry.mesh`, :mod:`~prt.geometry.shapes`, :mod:`~prt.geometry.meshio`), and visibility
queries against them (:class:`~prt.geometry.raytrace.RayCaster`)."""
from prt.geometry.mesh import face_areas, grid_plane, normalize, validate_mesh, vertex_normals
from prt.geometry.raytrace import RayCaster, default_threads

__all__ = ["RayCaster", "default_threads", "face_areas", "grid_plane", "normalize", "validate_mesh", "vertex_normals"]
