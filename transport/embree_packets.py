"""Embree's 8-wide packet occlusion query (``rtcOccluded8``) called from compiled kernels.

embreex wraps only Embree's single-ray calls (``rtcIntersect1``/``rtcOccluded1``), one Python
call per batch of rays. Where a kernel has many *coherent* segments to test, such as the shadow
rays of SMIS path reuse (the segments ``x_k → z_j`` of nearby prefixes ``k`` and the suffix
vertices ``z_j`` they share), Embree's 8-wide packets trace them about 1.5× as fast: 75 against
117 ns per ray on the 2026-12-15 VM for the 0.53 M shadow rays of a ``pr_cbox`` pass at 256²
and K = 16 (AVX-512 CPU), with exactly the same answers. The kernel also builds each ray where
it needs it, so no ray arrays go through Python.

:class:`PacketScene` builds a second Embree scene over the triangle soup of a
:class:`transport.rays.Tracer` with the library embreex ships and embreex's own settings: a
robust scene (``RTC_SCENE_FLAG_ROBUST``), the soup as one triangle geometry, float3 vertices with a
16-byte stride and the indices ``3i, 3i+1, 3i+2``. The same float32 ray (origin, direction,
``tnear = 0``, ``tfar``) therefore gets the same answer as ``Tracer.occluded`` (tested on random
and on path-reuse rays, partial packets included).

``Tracer.occluded`` and ``Tracer.occluded_raw`` trace their batches (consecutive rays as
packets) with it too, so every shadow ray of the project, path tracing and both passes of path
reuse included, goes through the same code; on the path tracer's incoherent shadow rays it is
no faster than embreex (bench_pt: 1.81–1.85 against 1.78–1.87 M samples/s), on path reuse's
pass 1 about 1–5 % faster.

Kernels call Embree through :func:`occluded8`, an intrinsic that calls a function pointer passed
in as an integer, so the kernels that use it stay cacheable (no address is baked into their
machine code). Where the library cannot be found (an embreex built against another Embree),
:func:`packet_scene` returns None and callers keep the embreex path.
"""
from __future__ import annotations

import ctypes
import ctypes.util
import glob
import os
from functools import lru_cache

import numpy as np
from llvmlite import ir
from numba import types
from numba.extending import intrinsic

from .jit import kernel

__all__ = ["PacketScene", "packet_scene", "occluded8", "packet_lane", "packet_trace", "packet_blocked",
           "PACKET", "occluded_packets"]

PACKET = 8                      # lanes of rtcOccluded8
_RAY_FLOATS = 12                # RTCRay8: org xyz, tnear, dir xyz, time, tfar, mask, id, flags (SoA)
_TFAR = 8                       # row of tfar in the SoA block; Embree 4 sets it to -inf when occluded
_ALIGN = 64

# Embree 4 enums (rtcore_common.h, rtcore_buffer.h, rtcore_geometry.h, rtcore_scene.h).
_GEOMETRY_TYPE_TRIANGLE = 0
_BUFFER_TYPE_INDEX = 0
_BUFFER_TYPE_VERTEX = 1
_FORMAT_UINT3 = 0x5003
_FORMAT_FLOAT3 = 0x9003
_SCENE_FLAG_ROBUST = 1 << 2


@lru_cache(maxsize=1)
def _library():
    """The Embree 4 library embreex is linked to (its wheel's copy), or None."""
    try:
        import embreex
    except ImportError:  # pragma: no cover - embreex is a dependency
        return None
    site = os.path.dirname(os.path.dirname(os.path.abspath(embreex.__file__)))
    paths = sorted(glob.glob(os.path.join(site, "embreex.libs", "libembree4*.so*")))
    path = paths[0] if paths else ctypes.util.find_library("embree4")
    if not path:
        return None
    lib = ctypes.CDLL(path)
    P = ctypes.c_void_p
    for name, res, args in (
            ("rtcNewDevice", P, [ctypes.c_char_p]),
            ("rtcReleaseDevice", None, [P]),
            ("rtcGetDeviceError", ctypes.c_int, [P]),
            ("rtcNewScene", P, [P]),
            ("rtcReleaseScene", None, [P]),
            ("rtcSetSceneFlags", None, [P, ctypes.c_int]),
            ("rtcCommitScene", None, [P]),
            ("rtcNewGeometry", P, [P, ctypes.c_int]),
            ("rtcSetNewGeometryBuffer", P, [P, ctypes.c_int, ctypes.c_uint, ctypes.c_int, ctypes.c_size_t,
                                            ctypes.c_size_t]),
            ("rtcCommitGeometry", None, [P]),
            ("rtcAttachGeometry", ctypes.c_uint, [P, P]),
            ("rtcReleaseGeometry", None, [P])):
        fn = getattr(lib, name)
        fn.restype, fn.argtypes = res, args
    return lib


class PacketScene:
    """An Embree scene over a triangle soup ``tris`` (float32 ``(n, 3, 3)``), for :func:`occluded8`.

    ``handle`` is the ``RTCScene`` and ``fn`` the address of ``rtcOccluded8``, both as integers
    for the kernels. The scene is released with the object.
    """

    def __init__(self, tris: np.ndarray):
        lib = _library()
        if lib is None:
            raise RuntimeError("the Embree 4 library embreex uses was not found")
        tris = np.ascontiguousarray(tris, np.float32).reshape(-1, 3, 3)
        nt = len(tris)
        if nt == 0:
            raise ValueError("PacketScene needs at least one triangle")
        self._lib = lib
        self._device = lib.rtcNewDevice(None)
        if not self._device:
            raise RuntimeError("rtcNewDevice failed")
        self._scene = lib.rtcNewScene(self._device)
        lib.rtcSetSceneFlags(self._scene, _SCENE_FLAG_ROBUST)
        geom = lib.rtcNewGeometry(self._device, _GEOMETRY_TYPE_TRIANGLE)
        vb = lib.rtcSetNewGeometryBuffer(geom, _BUFFER_TYPE_VERTEX, 0, _FORMAT_FLOAT3, 16, 3 * nt)
        ib = lib.rtcSetNewGeometryBuffer(geom, _BUFFER_TYPE_INDEX, 0, _FORMAT_UINT3, 12, nt)
        if not vb or not ib:
            raise RuntimeError(f"rtcSetNewGeometryBuffer failed (Embree error {lib.rtcGetDeviceError(self._device)})")
        verts = np.ctypeslib.as_array((ctypes.c_float * (12 * nt)).from_address(vb)).reshape(3 * nt, 4)
        verts[:, :3] = tris.reshape(-1, 3)
        np.ctypeslib.as_array((ctypes.c_uint * (3 * nt)).from_address(ib))[:] = np.arange(3 * nt, dtype=np.uint32)
        lib.rtcCommitGeometry(geom)
        lib.rtcAttachGeometry(self._scene, geom)
        lib.rtcReleaseGeometry(geom)
        lib.rtcCommitScene(self._scene)
        err = lib.rtcGetDeviceError(self._device)
        if err:
            raise RuntimeError(f"Embree scene build failed (error {err})")
        self.handle = int(self._scene)
        self.fn = int(ctypes.cast(lib.rtcOccluded8, ctypes.c_void_p).value)

    def __getstate__(self):
        raise TypeError("PacketScene holds an Embree scene and cannot be pickled")

    def __del__(self):
        lib = getattr(self, "_lib", None)
        if lib is not None:
            if getattr(self, "_scene", None):
                lib.rtcReleaseScene(self._scene)
            if getattr(self, "_device", None):
                lib.rtcReleaseDevice(self._device)

    @staticmethod
    def buffers():
        """One packet's buffers, aligned for Embree: the SoA ray block (float32, ``12 × 8``), the
        same memory as uint32 (mask, id, flags), and the lanes' valid mask (int32, 8). One set
        per thread."""
        def aligned(n, dtype):
            raw = np.zeros(n + _ALIGN // np.dtype(dtype).itemsize, dtype)
            off = (-raw.ctypes.data % _ALIGN) // np.dtype(dtype).itemsize
            return raw[off:off + n]
        rays = aligned(_RAY_FLOATS * PACKET, np.float32)
        return rays, rays.view(np.uint32), aligned(PACKET, np.int32)

    def occluded_raw(self, o32: np.ndarray, d32: np.ndarray, far32: np.ndarray) -> np.ndarray:
        """Occlusion of float32 rays ``o + t d``, ``0 < t < far``, coded as embreex codes it
        (int32, 0: occluded, −1: not), so that it can stand in for embreex's ``run``."""
        out = np.empty(len(o32), np.int32)
        rays, rays_u, valid = self.buffers()
        occluded_packets(np.uint64(self.fn), np.uint64(self.handle), o32, d32, far32, rays, rays_u, valid, out)
        return out

    def occluded(self, o: np.ndarray, d: np.ndarray, tmax: np.ndarray) -> np.ndarray:
        """True where something blocks ``o + t d``, ``0 < t < tmax`` (float32 rays, as
        ``Tracer.occluded`` passes them to embreex)."""
        return self.occluded_raw(np.ascontiguousarray(o, np.float32), np.ascontiguousarray(d, np.float32),
                                 np.ascontiguousarray(np.broadcast_to(tmax, (len(o),)), np.float32)) >= 0


def packet_scene(tris: np.ndarray) -> PacketScene | None:
    """A :class:`PacketScene` over ``tris``, or None where packets are unavailable (no library,
    no triangles, ``CMIS_EMBREE_PACKETS=0``)."""
    if os.environ.get("CMIS_EMBREE_PACKETS", "1") == "0" or len(tris) == 0 or _library() is None:
        return None
    return PacketScene(tris)


# ----- Kernel side -----

@intrinsic
def occluded8(typingctx, fn, valid, scene, rays):
    """``rtcOccluded8(valid, scene, rays, NULL)`` through the function pointer ``fn``; every
    argument is an address as uint64."""
    sig = types.void(types.uint64, types.uint64, types.uint64, types.uint64)

    def codegen(context, builder, signature, args):
        ptr = ir.IntType(8).as_pointer()
        fnty = ir.FunctionType(ir.VoidType(), [ptr, ptr, ptr, ptr])
        callee = builder.inttoptr(args[0], fnty.as_pointer())
        builder.call(callee, [builder.inttoptr(args[1], ptr), builder.inttoptr(args[2], ptr),
                              builder.inttoptr(args[3], ptr), ir.Constant(ptr, None)])
        return context.get_dummy_value()

    return sig, codegen


@kernel(inline="always")
def packet_lane(rays, rays_u, lane, o0, o1, o2, d0, d1, d2, tmax):
    """Put the float32 ray ``(o, d, tmax)`` (``tnear = 0``, all mask bits) into ``lane``."""
    rays[0 * 8 + lane] = o0
    rays[1 * 8 + lane] = o1
    rays[2 * 8 + lane] = o2
    rays[3 * 8 + lane] = 0.0
    rays[4 * 8 + lane] = d0
    rays[5 * 8 + lane] = d1
    rays[6 * 8 + lane] = d2
    rays[7 * 8 + lane] = 0.0
    rays[8 * 8 + lane] = tmax
    rays_u[9 * 8 + lane] = np.uint32(0xFFFFFFFF)
    rays_u[10 * 8 + lane] = np.uint32(0)
    rays_u[11 * 8 + lane] = np.uint32(0)


@kernel(inline="always")
def packet_trace(fn, scene, rays, valid, m):
    """Trace lanes ``0 … m−1`` of the packet (the rest are masked off)."""
    for lane in range(8):
        valid[lane] = -1 if lane < m else 0
    occluded8(fn, valid.ctypes.data, scene, rays.ctypes.data)


@kernel(inline="always")
def packet_blocked(rays, lane):
    """After :func:`packet_trace`: is the ray of ``lane`` occluded?"""
    return rays[8 * 8 + lane] < 0


@kernel(_nrt=False)
def occluded_packets(fn, scene, o, d, tmax, rays, rays_u, valid, out):
    """``out[r]`` = 0 where ray ``r`` is occluded, else −1 (embreex's codes), for float32 arrays
    ``o, d (n, 3)``, ``tmax (n,)``, in packets of consecutive rays."""
    n = len(o)
    for r0 in range(0, n, 8):
        m = min(8, n - r0)
        for lane in range(m):
            r = r0 + lane
            packet_lane(rays, rays_u, lane, o[r, 0], o[r, 1], o[r, 2], d[r, 0], d[r, 1], d[r, 2], tmax[r])
        packet_trace(fn, scene, rays, valid, m)
        for lane in range(m):
            out[r0 + lane] = 0 if packet_blocked(rays, lane) else -1
