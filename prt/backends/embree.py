"""Direct access to the Embree 4 library that the embreex wheel ships, through ctypes.

embreex binds only Embree's single-ray ``rtcOccluded1`` behind a Python call that wants every ray's
origin and direction as prebuilt arrays. The transfer precompute instead calls ``rtcOccluded8``
(8-wide ray packets, AVX2's native width) from inside its numba kernel, building each packet in
registers from the vertex's position and the cube map's texel directions
(:func:`prt.backends.transfer_kernels.trace_finish`); so no ray arrays are written and no Python runs per chunk.

The scene is built exactly as ``embreex.mesh_construction.TriangleMesh`` builds it (robust scene
flag, float3 vertices with a 16-byte stride, uint3 indices, one triangle geometry per mesh), and
rays are set up as ``EmbreeScene.run(..., query="OCCLUDED")`` sets them up (tnear 0, tfar 1e37,
mask all ones), so the answers are the same: tests/test_fast_paths.py compares them ray by ray.

Everything here is optional: :func:`library_path` returns None when the library cannot be found or
loaded, and callers fall back to embreex.
"""
from __future__ import annotations

import ctypes
import glob
import os

import numpy as np

_vp = ctypes.c_void_p


#: Embree 4 enum values (embree4/rtcore_scene.h, rtcore_geometry.h, rtcore_buffer.h, rtcore_common.h)
RTC_SCENE_FLAG_ROBUST = 1 << 2


RTC_GEOMETRY_TYPE_TRIANGLE = 0


RTC_BUFFER_TYPE_INDEX = 0


RTC_BUFFER_TYPE_VERTEX = 1


RTC_FORMAT_UINT3 = 0x5003


RTC_FORMAT_FLOAT3 = 0x9003


RTC_FEATURE_FLAG_ALL = 0xFFFFFFFF


_LIB: dict = {}


def library_path() -> str | None:
    """Path of a loadable Embree 4 shared library (embreex's bundled one first), or None.

    Whether it is used is the ``embree`` backend's switch (:mod:`prt.backends`)."""
    if "path" in _LIB:
        return _LIB["path"]
    path = None
    cands = []
    try:
        import embreex

        site = os.path.dirname(os.path.dirname(os.path.abspath(embreex.__file__)))
        cands += sorted(glob.glob(os.path.join(site, "embreex.libs", "libembree4*.so*")))
        cands += sorted(glob.glob(os.path.join(site, "embreex", "*embree4*")))
    except ImportError:
        pass
    import ctypes.util

    found = ctypes.util.find_library("embree4")
    if found:
        cands.append(found)
    for c in cands:
        try:
            lib = ctypes.CDLL(c)
            lib.rtcOccluded8  # noqa: B018 - the symbol the kernel needs
        except (OSError, AttributeError):
            continue
        _declare(lib)
        _LIB["lib"] = lib
        path = c
        break
    _LIB["path"] = path
    return path


def _declare(lib) -> None:
    lib.rtcNewDevice.restype = _vp
    lib.rtcNewDevice.argtypes = [ctypes.c_char_p]
    lib.rtcReleaseDevice.argtypes = [_vp]
    lib.rtcNewScene.restype = _vp
    lib.rtcNewScene.argtypes = [_vp]
    lib.rtcSetSceneFlags.argtypes = [_vp, ctypes.c_int]
    lib.rtcCommitScene.argtypes = [_vp]
    lib.rtcReleaseScene.argtypes = [_vp]
    lib.rtcNewGeometry.restype = _vp
    lib.rtcNewGeometry.argtypes = [_vp, ctypes.c_int]
    lib.rtcSetNewGeometryBuffer.restype = _vp
    lib.rtcSetNewGeometryBuffer.argtypes = [_vp, ctypes.c_int, ctypes.c_uint, ctypes.c_int, ctypes.c_size_t,
                                            ctypes.c_size_t]
    lib.rtcCommitGeometry.argtypes = [_vp]
    lib.rtcAttachGeometry.restype = ctypes.c_uint
    lib.rtcAttachGeometry.argtypes = [_vp, _vp]
    lib.rtcReleaseGeometry.argtypes = [_vp]
    lib.rtcGetDeviceError.restype = ctypes.c_int
    lib.rtcGetDeviceError.argtypes = [_vp]


class DirectScene:
    """A committed Embree scene over triangle meshes, for the numba kernels.

    Parameters
    ----------
    meshes : sequence of (positions (n, 3) float, faces (m, 3) int); empty meshes are skipped

    Attributes
    ----------
    ptr : int, the ``RTCScene`` handle to pass to the kernels
    args : (8,) uint32, an ``RTCOccludedArguments`` (incoherent rays, all features); ``args.ctypes.data``
        is passed to ``rtcOccluded8``
    """

    def __init__(self, meshes):
        if library_path() is None:
            raise RuntimeError("no loadable Embree 4 library")
        lib = self._lib = _LIB["lib"]
        self._dev = lib.rtcNewDevice(None)
        if not self._dev:
            raise RuntimeError("rtcNewDevice failed")
        self._scene = lib.rtcNewScene(self._dev)
        lib.rtcSetSceneFlags(self._scene, RTC_SCENE_FLAG_ROBUST)
        for positions, faces in meshes:
            v = np.asarray(positions, dtype=np.float32).reshape(-1, 3)
            f = np.asarray(faces).reshape(-1, 3)
            if len(f) == 0:
                continue
            g = lib.rtcNewGeometry(self._dev, RTC_GEOMETRY_TYPE_TRIANGLE)
            pv = lib.rtcSetNewGeometryBuffer(g, RTC_BUFFER_TYPE_VERTEX, 0, RTC_FORMAT_FLOAT3, 16, len(v))
            pf = lib.rtcSetNewGeometryBuffer(g, RTC_BUFFER_TYPE_INDEX, 0, RTC_FORMAT_UINT3, 12, len(f))
            if not pv or not pf:
                lib.rtcReleaseGeometry(g)
                raise RuntimeError(f"rtcSetNewGeometryBuffer failed (error {lib.rtcGetDeviceError(self._dev)})")
            vb = np.ctypeslib.as_array((ctypes.c_float * (4 * len(v))).from_address(pv)).reshape(-1, 4)
            vb[:, :3] = v
            vb[:, 3] = 0.0
            np.ctypeslib.as_array((ctypes.c_uint32 * (3 * len(f))).from_address(pf)).reshape(-1, 3)[:] = f
            lib.rtcCommitGeometry(g)
            lib.rtcAttachGeometry(self._scene, g)
            lib.rtcReleaseGeometry(g)  # the scene holds it
        lib.rtcCommitScene(self._scene)
        err = lib.rtcGetDeviceError(self._dev)
        if err:
            self.close()
            raise RuntimeError(f"Embree scene build failed (error {err})")
        self.ptr = int(self._scene)
        self.args = np.zeros(8, np.uint32)  # flags, feature_mask, context*, filter*, occluded*: 32 bytes
        self.args[1] = RTC_FEATURE_FLAG_ALL

    def close(self) -> None:
        if getattr(self, "_scene", None):
            self._lib.rtcReleaseScene(self._scene)
            self._scene = None
        if getattr(self, "_dev", None):
            self._lib.rtcReleaseDevice(self._dev)
            self._dev = None
        self.ptr = 0

    def __del__(self):  # pragma: no cover - at interpreter exit the library may be gone already
        try:
            self.close()
        except Exception:  # noqa: BLE001
            pass
