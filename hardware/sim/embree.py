"""Intel Embree's C API through ctypes: a triangle scene whose packets of rays a compiled kernel casts.

``embreex`` (the Python binding) holds the GIL while it casts, one ray at a time, so the two images
of a stereo pair cannot share the machine's cores through it. Its wheel carries the Embree 4 shared
library itself; this module opens that library (or a system ``libembree4``), builds the same scene
with the C API and hands out the scene handle and ``rtcIntersect16`` (where the device has native
16-wide packets, i.e. AVX-512) or ``rtcIntersect8``, which the render kernel
(:mod:`hardware.sim.render_kernel`) calls without the GIL on every core, one packet of neighbouring
pixels at a time, flagged coherent (``RTCIntersectArguments.flags = RTC_RAY_QUERY_FLAG_COHERENT``:
Embree then traverses the packet's rays together, about three times faster for camera rays than its
default incoherent traversal).

Layout of Embree 4's ``RTCRayHit8`` / ``RTCRayHit16`` (structure of arrays, 32- / 64-byte
aligned), in 32-bit words of 8 / 16 lanes each: ``org_x, org_y, org_z, tnear, dir_x, dir_y, dir_z,
time, tfar, mask, id, flags`` (the ray), then ``Ng_x, Ng_y, Ng_z, u, v, primID, geomID, instID[1]``
and, where the library has instance arrays, ``instPrimID[1]`` (the hit): 21 words of lanes at most.
``RTCIntersectArguments``: ``flags`` and ``feature_mask`` (32-bit enums), then the ``context``,
``filter`` and ``intersect`` pointers (and a float in builds with minimal curve widths). The kernel
writes and reads both (their offsets live there, beside the compiled code that the on-disk cache
keys on).
"""

from __future__ import annotations

import ctypes
import ctypes.util
import glob
import os
from typing import Any

import numpy as np
from numpy.typing import NDArray

# enum values of embree4/rtcore_common.h, rtcore_buffer.h and rtcore_geometry.h
_GEOMETRY_TYPE_TRIANGLE = 0
_BUFFER_TYPE_INDEX = 0
_BUFFER_TYPE_VERTEX = 1
_FORMAT_UINT3 = 0x5003
_FORMAT_FLOAT3 = 0x9003
_DEVICE_PROPERTY_NATIVE_RAY16_SUPPORTED = 34


def _library_paths() -> list[str]:
    """Where an Embree 4 shared library may be: the one embreex's wheel carries, then the system's."""
    paths: list[str] = []
    try:
        import embreex
    except ImportError:
        embreex = None
    if embreex is not None and embreex.__file__ is not None:
        package = os.path.dirname(embreex.__file__)
        for pattern in ("../embreex.libs/libembree4*.so*", ".dylibs/libembree4*.dylib", "libembree4*"):
            paths += sorted(glob.glob(os.path.join(package, pattern)))
    system = ctypes.util.find_library("embree4")
    if system:
        paths.append(system)
    return paths


class EmbreeLibrary:
    """The Embree 4 C functions this module needs, with their prototypes (pointers as ``c_void_p``).

    ``intersect8`` and ``intersect16`` are declared with integer arguments so that a compiled kernel
    can pass them addresses (same calling convention as pointers on the 64-bit platforms Embree
    supports).
    """

    rtcNewDevice: Any
    rtcReleaseDevice: Any
    rtcGetDeviceError: Any
    rtcGetDeviceProperty: Any
    rtcNewScene: Any
    rtcCommitScene: Any
    rtcReleaseScene: Any
    rtcNewGeometry: Any
    rtcSetNewGeometryBuffer: Any
    rtcCommitGeometry: Any
    rtcAttachGeometry: Any
    rtcReleaseGeometry: Any

    def __init__(self, path: str) -> None:
        lib = ctypes.CDLL(path)
        p, u, i, z = ctypes.c_void_p, ctypes.c_uint, ctypes.c_int, ctypes.c_size_t
        for name, res, args in (
            ("rtcNewDevice", p, [ctypes.c_char_p]),
            ("rtcReleaseDevice", None, [p]),
            ("rtcGetDeviceError", i, [p]),
            ("rtcGetDeviceProperty", ctypes.c_ssize_t, [p, i]),
            ("rtcNewScene", p, [p]),
            ("rtcCommitScene", None, [p]),
            ("rtcReleaseScene", None, [p]),
            ("rtcNewGeometry", p, [p, i]),
            ("rtcSetNewGeometryBuffer", p, [p, i, u, i, z, z]),
            ("rtcCommitGeometry", None, [p]),
            ("rtcAttachGeometry", u, [p, p]),
            ("rtcReleaseGeometry", None, [p]),
        ):
            fn = getattr(lib, name)
            fn.restype, fn.argtypes = res, args
            setattr(self, name, fn)
        # valid*, scene, RTCRayHitN*, RTCIntersectArguments*
        self.intersect8 = lib.rtcIntersect8
        self.intersect16 = lib.rtcIntersect16
        for fn in (self.intersect8, self.intersect16):
            fn.restype = None
            fn.argtypes = [z, z, z, z]
        self.path = path
        self._lib = lib


def load_library() -> EmbreeLibrary | None:
    """The first Embree 4 library that opens and has ``rtcIntersect8/16``; None when there is none."""
    for path in _library_paths():
        try:
            return EmbreeLibrary(path)
        except (OSError, AttributeError):
            continue
    return None


class EmbreeScene:
    """A committed Embree scene of one triangle geometry (its primitive ids are the triangles' rows).

    Args:
        library: the opened Embree library.
        triangles: (T, 3, 3) float32 triangle corners, m.

    Attributes:
        packet: rays per packet, 16 or 8.
        intersect: ``rtcIntersect16`` or ``rtcIntersect8``, to match.
    """

    def __init__(self, library: EmbreeLibrary, triangles: NDArray[np.float32]) -> None:
        lib = self.lib = library
        self._device = lib.rtcNewDevice(None)
        if not self._device:
            raise RuntimeError(f"Embree ({lib.path}) could not create a device")
        self._scene = lib.rtcNewScene(self._device)
        verts = np.ascontiguousarray(triangles, dtype=np.float32).reshape(-1, 3)
        n_tri = len(verts) // 3
        if n_tri:
            geom = lib.rtcNewGeometry(self._device, _GEOMETRY_TYPE_TRIANGLE)
            vb = lib.rtcSetNewGeometryBuffer(geom, _BUFFER_TYPE_VERTEX, 0, _FORMAT_FLOAT3, 12, len(verts))
            ib = lib.rtcSetNewGeometryBuffer(geom, _BUFFER_TYPE_INDEX, 0, _FORMAT_UINT3, 12, n_tri)
            if not vb or not ib:
                raise RuntimeError(f"Embree ({lib.path}) could not allocate the geometry buffers")
            ctypes.memmove(vb, verts.ctypes.data, verts.nbytes)
            index = np.arange(len(verts), dtype=np.uint32)
            ctypes.memmove(ib, index.ctypes.data, index.nbytes)
            lib.rtcCommitGeometry(geom)
            lib.rtcAttachGeometry(self._scene, geom)
            lib.rtcReleaseGeometry(geom)
        lib.rtcCommitScene(self._scene)
        error = lib.rtcGetDeviceError(self._device)
        if error:
            raise RuntimeError(f"Embree ({lib.path}) failed to build the scene: error {error}")
        # rays per packet: 16 where the device traverses 16-wide packets natively (AVX-512), else 8
        native16 = lib.rtcGetDeviceProperty(self._device, _DEVICE_PROPERTY_NATIVE_RAY16_SUPPORTED)
        self.packet = 16 if native16 > 0 else 8
        self.intersect = lib.intersect16 if self.packet == 16 else lib.intersect8

    @property
    def handle(self) -> int:
        """The RTCScene pointer, as an integer for the kernel."""
        return int(self._scene or 0)

    def close(self) -> None:
        """Release the scene and the device (idempotent)."""
        if getattr(self, "_scene", None):
            self.lib.rtcReleaseScene(self._scene)
            self._scene = None
        if getattr(self, "_device", None):
            self.lib.rtcReleaseDevice(self._device)
            self._device = None

    def __del__(self) -> None:
        self.close()
