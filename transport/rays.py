"""Batched ray queries with embreex: closest hit and occlusion, on both cores.

Geometry is float32 inside Embree; callers work in float64. embreex releases the GIL during
``run``, so a batch is split into chunks traced on the shared thread pool
(``transport.parallel.run_threads``). Results do not depend on the scheduling (each chunk writes
its own slice).

All ray-origin epsilons live here (:func:`spawn_offset`, :meth:`Tracer.spawn_ray`,
:meth:`Tracer.occluded_between`), following Mitsuba's ``spawn_ray`` rule: offset along the
geometric normal by ``(1 + max|p|) · RAY_EPSILON`` on the side the ray leaves towards.
"""
from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from .parallel import default_workers, on_pool_thread, run_threads

__all__ = ["Hit", "Tracer", "spawn_offset", "RAY_EPSILON", "SHADOW_EPSILON"]

# Mitsuba: math::RayEpsilon = 1500 · 2^-24 (float), ShadowEpsilon = 10 · RayEpsilon. Embree runs in
# float32 here, so the same values apply.
RAY_EPSILON = 1500.0 * 2.0 ** -24
SHADOW_EPSILON = 10.0 * RAY_EPSILON
_MISS_T = 1e37  # what embreex reports as tfar on a miss


@dataclass
class Hit:
    """Closest-hit record for a batch of rays: ``prim == -1`` marks a miss (``t = inf``)."""

    t: np.ndarray      # (n,) float64
    prim: np.ndarray   # (n,) int32 global triangle index
    u: np.ndarray      # (n,) float64 barycentric of vertex 1
    v: np.ndarray      # (n,) float64 barycentric of vertex 2

    @property
    def valid(self) -> np.ndarray:
        return self.prim >= 0


def spawn_offset(p: np.ndarray, ng: np.ndarray, d: np.ndarray) -> np.ndarray:
    """Origin for a ray leaving surface point ``p`` (geometric normal ``ng``) in direction ``d``."""
    # Column-wise ops: numpy's axis=1 reductions over 3 columns are ~25x slower.
    mag = (1.0 + np.maximum(np.maximum(np.abs(p[:, 0]), np.abs(p[:, 1])), np.abs(p[:, 2]))) * RAY_EPSILON
    side = np.where(d[:, 0] * ng[:, 0] + d[:, 1] * ng[:, 1] + d[:, 2] * ng[:, 2] >= 0.0, 1.0, -1.0)
    return p + ng * (mag * side)[:, None]


class Tracer:
    """Closest-hit and occlusion queries against a triangle soup.

    Closest hits go through embreex; occlusion through Embree's 8-wide packets
    (``transport.embree_packets``, the same answers) where that library is available, else
    embreex.

    Parameters
    ----------
    vertices : ndarray (NV, 3)
    faces : ndarray (NF, 3) int
    threads : int, optional
        Worker threads (default: the CPU count, at most 8).
    chunk : int
        Rays per embreex call; a batch smaller than two chunks runs on the calling thread.
    """

    def __init__(self, vertices: np.ndarray, faces: np.ndarray, *, threads: int | None = None,
                 chunk: int = 16384):
        from embreex import rtcore_scene
        from embreex.mesh_construction import TriangleMesh

        self.n_prims = int(len(faces))
        self._scene = rtcore_scene.EmbreeScene()
        if self.n_prims:
            tris = np.ascontiguousarray(np.asarray(vertices, np.float32)[np.asarray(faces)], np.float32)
            self._mesh = TriangleMesh(self._scene, tris)
        # The packet scene is built with the embreex one (not lazily), so that both live in the
        # same process and no two threads race to build it.
        from .embree_packets import packet_scene
        self._packets = packet_scene(tris) if self.n_prims else None
        self.threads = max(1, min(8, threads or default_workers()))
        self.chunk = int(chunk)
        self.rays_traced = 0
        self.embree_seconds = 0.0  # wall time spent inside embreex calls (for the benchmark)

    def __getstate__(self):  # not picklable: rebuilt lazily by Scene
        raise TypeError("Tracer holds an Embree scene and cannot be pickled; rebuild it from the Scene")

    @property
    def packets(self):
        """The same triangles as a ``transport.embree_packets.PacketScene`` for kernels that trace
        8-wide packets of shadow rays, or None where packets are unavailable."""
        return self._packets or None

    # ----- Batching -----
    def _one_call(self, n: int) -> bool:
        """Trace ``n`` rays in one embreex call: one thread, a small batch, or already on a pool
        thread (whose siblings trace the other blocks)."""
        return self.threads == 1 or n < 2 * self.chunk or on_pool_thread()

    def _run(self, fn, n: int):
        t0 = time.perf_counter()
        self.rays_traced += n
        if self._one_call(n):
            fn(0, n)
        else:
            bounds = np.linspace(0, n, max(self.threads, -(-n // self.chunk)) + 1).astype(int)
            run_threads(fn, list(zip(bounds[:-1], bounds[1:])), self.threads)
        self.embree_seconds += time.perf_counter() - t0

    # ----- Queries -----
    def intersect(self, o: np.ndarray, d: np.ndarray, tmax: np.ndarray | float | None = None) -> Hit:
        """Closest hit along each ray ``o + t d``, ``0 < t < tmax``."""
        n = len(o)
        t = np.full(n, np.inf)
        prim = np.full(n, -1, np.int32)
        u = np.zeros(n)
        v = np.zeros(n)
        if n == 0 or self.n_prims == 0:
            return Hit(t, prim, u, v)
        o32 = np.ascontiguousarray(o, np.float32)
        d32 = np.ascontiguousarray(d, np.float32)
        far = None
        if tmax is not None:
            far = np.ascontiguousarray(np.broadcast_to(np.minimum(tmax, _MISS_T / 10), (n,)), np.float32)

        def work(a, b):
            res = self._scene.run(o32[a:b], d32[a:b], dists=None if far is None else far[a:b].copy(),
                                  query="INTERSECT", output=1)
            p = res["primID"]
            hit = p >= 0
            prim[a:b] = p
            t[a:b] = np.where(hit, res["tfar"], np.inf)
            u[a:b] = res["u"]
            v[a:b] = res["v"]

        self._run(work, n)
        return Hit(t, prim, u, v)

    def occluded(self, o: np.ndarray, d: np.ndarray, tmax: np.ndarray | float) -> np.ndarray:
        """True where something blocks ``o + t d`` for ``0 < t < tmax``."""
        n = len(o)
        if n == 0 or self.n_prims == 0:
            return np.zeros(n, bool)
        o32 = np.ascontiguousarray(o, np.float32)
        d32 = np.ascontiguousarray(d, np.float32)
        far = np.array(np.broadcast_to(np.minimum(tmax, _MISS_T / 10), (n,)), np.float32)   # a copy: overwritten
        return self.occluded_raw(o32, d32, far) >= 0

    def intersect_raw(self, o32: np.ndarray, d32: np.ndarray, far32: np.ndarray | None = None):
        """Closest hits of float32 rays as embreex returns them: ``(prim int32, u, v float32)``
        (``prim == -1``: miss). No conversions; the path-tracing kernels read these directly."""
        n = len(o32)
        if n == 0 or self.n_prims == 0:
            return np.full(n, -1, np.int32), np.zeros(n, np.float32), np.zeros(n, np.float32)
        if self._one_call(n):   # no copies
            t0 = time.perf_counter()
            res = self._scene.run(o32, d32, dists=far32, query="INTERSECT", output=1)
            self.embree_seconds += time.perf_counter() - t0
            self.rays_traced += n
            return res["primID"], res["u"], res["v"]
        prim = np.empty(n, np.int32)
        u = np.empty(n, np.float32)
        v = np.empty(n, np.float32)

        def work(a, b):
            res = self._scene.run(o32[a:b], d32[a:b], dists=None if far32 is None else far32[a:b].copy(),
                                  query="INTERSECT", output=1)
            prim[a:b], u[a:b], v[a:b] = res["primID"], res["u"], res["v"]

        self._run(work, n)
        return prim, u, v

    def occluded_raw(self, o32: np.ndarray, d32: np.ndarray, far32: np.ndarray) -> np.ndarray:
        """Occlusion of float32 rays as embreex returns it (int32, ``>= 0``: occluded). ``far32`` is
        overwritten."""
        n = len(o32)
        if n == 0 or self.n_prims == 0:
            return np.full(n, -1, np.int32)
        packets = self.packets

        def trace(a, b):
            if packets is not None:
                return packets.occluded_raw(o32[a:b], d32[a:b], far32[a:b])
            return self._scene.run(o32[a:b], d32[a:b], dists=far32[a:b], query="OCCLUDED")

        if self._one_call(n):
            t0 = time.perf_counter()
            res = trace(0, n)
            self.embree_seconds += time.perf_counter() - t0
            self.rays_traced += n
            return res
        out = np.empty(n, np.int32)

        def work(a, b):
            out[a:b] = trace(a, b)

        self._run(work, n)
        return out

    def occluded_between(self, p: np.ndarray, ng_p: np.ndarray | None, q: np.ndarray,
                         ng_q: np.ndarray | None = None) -> np.ndarray:
        """Shadow test between surface/medium points ``p`` and ``q`` (normals may be None for
        points in a medium). Both ends are offset off their surfaces; the segment is shortened by
        Mitsuba's ShadowEpsilon."""
        d = q - p
        if ng_p is not None:
            p = spawn_offset(p, ng_p, d)
        if ng_q is not None:
            q = spawn_offset(q, ng_q, -d)
        d = q - p
        dist = np.sqrt(d[:, 0] * d[:, 0] + d[:, 1] * d[:, 1] + d[:, 2] * d[:, 2])
        safe = np.where(dist > 0, dist, 1.0)
        return self.occluded(p, d / safe[:, None], dist * (1.0 - SHADOW_EPSILON))
