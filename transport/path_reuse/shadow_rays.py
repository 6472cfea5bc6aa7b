"""Shadow rays of SMIS' technique terms: segments ``x_k → z_j`` set up as ``Tracer.occluded_between``
would (float32, same offsets), traced in Embree packets of 8 inside kernels, or in batches.
"""
from __future__ import annotations

import math

import numpy as np

from ..embree_packets import packet_blocked, packet_lane, packet_trace
from ..jit import kernel
from ..rays import _MISS_T, RAY_EPSILON, SHADOW_EPSILON, Tracer

__all__ = ["shadow_setup", "shadow_trace", "positive_terms", "groups_visibility", "terms_visibility"]

_FAR = _MISS_T / 10            # Tracer.occluded's clamp of tmax


@kernel(inline="always")
def _segment_ray(x, n_g, z, z_ng, k, j):
    """``Tracer.occluded_between(x_k, n_g_k, z_j, m_j)``'s float32 ray ``(o, d, tmax)`` as seven
    values (computed in float64, rounded once, as ``Tracer.occluded`` would round it)."""
    D0, D1, D2 = z[j, 0] - x[k, 0], z[j, 1] - x[k, 1], z[j, 2] - x[k, 2]
    mp = (1.0 + max(max(abs(x[k, 0]), abs(x[k, 1])), abs(x[k, 2]))) * RAY_EPSILON
    sp = mp if D0 * n_g[k, 0] + D1 * n_g[k, 1] + D2 * n_g[k, 2] >= 0.0 else -mp
    mq = (1.0 + max(max(abs(z[j, 0]), abs(z[j, 1])), abs(z[j, 2]))) * RAY_EPSILON
    sq = mq if -D0 * z_ng[j, 0] - D1 * z_ng[j, 1] - D2 * z_ng[j, 2] >= 0.0 else -mq
    p0, p1, p2 = x[k, 0] + n_g[k, 0] * sp, x[k, 1] + n_g[k, 1] * sp, x[k, 2] + n_g[k, 2] * sp
    q0, q1, q2 = z[j, 0] + z_ng[j, 0] * sq, z[j, 1] + z_ng[j, 1] * sq, z[j, 2] + z_ng[j, 2] * sq
    e0, e1, e2 = q0 - p0, q1 - p1, q2 - p2
    dist = math.sqrt(e0 * e0 + e1 * e1 + e2 * e2)
    sd = dist if dist > 0 else 1.0
    return (np.float32(p0), np.float32(p1), np.float32(p2), np.float32(e0 / sd), np.float32(e1 / sd),
            np.float32(e2 / sd), np.float32(min(dist * (1.0 - SHADOW_EPSILON), _FAR)))


@kernel(inline="always")
def _ray_end(x, n_g, z, z_ng, k, j, o, d, tmax, r):
    """Row ``r`` of ``(o, d, tmax)``: the ray of :func:`_segment_ray`."""
    o[r, 0], o[r, 1], o[r, 2], d[r, 0], d[r, 1], d[r, 2], tmax[r] = _segment_ray(x, n_g, z, z_ng, k, j)


@kernel(inline="always")
def _segment_lane(x, n_g, z, z_ng, k, j, rays, rays_u, lane):
    """Lane ``lane`` of an Embree packet: the ray of :func:`_segment_ray`."""
    o0, o1, o2, d0, d1, d2, tm = _segment_ray(x, n_g, z, z_ng, k, j)
    packet_lane(rays, rays_u, lane, o0, o1, o2, d0, d1, d2, tm)


@kernel(_nrt=False)
def _ray_ends(kk, jj, x, n_g, z, z_ng, o, d, tmax, r0, r1):
    """Rays ``r0 ≤ r < r1`` of the segments ``x_kk[r] → z_jj[r]`` (:func:`_ray_end`)."""
    for r in range(r0, r1):
        _ray_end(x, n_g, z, z_ng, kk[r], jj[r], o, d, tmax, r)


def shadow_setup(occluded, kk, jj, rec):
    """Shadow rays, first half (safe on any pool thread): for a ``Tracer`` the float32 rays
    ``(o, d, tmax)`` of the segments ``x_k → z_j`` (as ``occluded_between`` sets them up), else
    the index pairs for the callable."""
    kk, jj = np.ascontiguousarray(kk, np.int64), np.ascontiguousarray(jj, np.int64)
    if isinstance(occluded, Tracer):
        m = len(kk)
        o, d, tmax = np.empty((m, 3), np.float32), np.empty((m, 3), np.float32), np.empty(m, np.float32)
        _ray_ends(kk, jj, rec.x, rec.n_g, rec.z, rec.z_ng, o, d, tmax, 0, m)
        return o, d, tmax
    return kk, jj


def shadow_trace(occluded, setup, rec):
    """Shadow rays, second half: which segments ``x_k → z_j`` are blocked (bool). ``occluded`` is a
    ``Tracer`` or a callable ``occluded(p, ng_p, q, ng_q)``."""
    if isinstance(occluded, Tracer):
        return occluded.occluded(*setup)
    kk, jj = setup
    return np.asarray(occluded(rec.x[kk], rec.n_g[kk], rec.z[jj], rec.z_ng[jj]), bool)


@kernel(_nrt=False)
def terms_visibility(j0, pk, pq, poff, x, n_g, z, z_ng, fn, scene, rays, rays_u, valid, lanes):
    """Shadow rays of the positive technique terms ``pq[p] > 0`` of samples ``j0 + s`` (terms
    ``poff[s] ≤ p < poff[s + 1]``, technique ``pk[p]``) in Embree packets of 8; a blocked term
    becomes 0. Returns the rays traced. A sample's terms are consecutive rays to the same
    ``z_j`` from nearby ``x_k``, so a packet is coherent."""
    m = 0
    traced = 0
    for s in range(len(poff) - 1):
        j = j0 + s
        for p in range(poff[s], poff[s + 1]):
            if pq[p] > 0:
                m = _push_segment(x, n_g, z, z_ng, pk[p], j, p, fn, scene, rays, rays_u, valid, lanes, m, pq)
                traced += 1
    _trace_list(fn, scene, rays, valid, m, lanes, pq)
    return traced


@kernel(inline="always")
def _trace_list(fn, scene, rays, valid, m, lanes, pq):
    """Trace the packet's ``m`` lanes (none: no call); zero the term ``pq[lanes[l]]`` of each
    blocked lane (``pq`` a flat array of terms)."""
    if m == 0:
        return
    packet_trace(fn, scene, rays, valid, m)
    for lane in range(m):
        if packet_blocked(rays, lane):
            pq[lanes[lane]] = 0.0


@kernel(inline="always")
def _push_segment(x, n_g, z, z_ng, k, j, pos, fn, scene, rays, rays_u, valid, lanes, m, pq):
    """Add the shadow ray of term ``pq[pos]`` (segment ``x_k → z_j``) as lane ``m`` of the packet,
    tracing the packet when it is full (:func:`_trace_list`); returns the lanes now filled."""
    _segment_lane(x, n_g, z, z_ng, k, j, rays, rays_u, m)
    lanes[m] = pos
    m += 1
    if m == 8:
        _trace_list(fn, scene, rays, valid, m, lanes, pq)
        m = 0
    return m


@kernel
def positive_terms(Q, M, x, n_g, z, z_ng, rays):
    """The technique terms ``Q[g, c, a] > 0`` in C order: flat positions, techniques ``M[g, c]``
    and samples ``M[g, a]`` (``np.nonzero(Q > 0)`` and its gathers in one pass), and, if
    ``rays``, their shadow rays ``x_k → z_j`` as float32 ``(o, d, tmax)`` (:func:`_ray_end`;
    empty otherwise)."""
    G, K, _ = Q.shape
    m = 0
    for g in range(G):
        for c in range(K):
            for a in range(K):
                if Q[g, c, a] > 0:
                    m += 1
    pos = np.empty(m, np.int64)
    kk = np.empty(m, np.int64)
    jj = np.empty(m, np.int64)
    mr = m if rays else 0
    o = np.empty((mr, 3), np.float32)
    d = np.empty((mr, 3), np.float32)
    tmax = np.empty(mr, np.float32)
    p = 0
    for g in range(G):
        for c in range(K):
            k = M[g, c]
            for a in range(K):
                if Q[g, c, a] > 0:
                    j = M[g, a]
                    pos[p] = (g * K + c) * K + a
                    kk[p] = k
                    jj[p] = j
                    if rays:
                        _ray_end(x, n_g, z, z_ng, k, j, o, d, tmax, p)
                    p += 1
    return pos, kk, jj, o, d, tmax


@kernel(_nrt=False)
def groups_visibility(g0, g1, go, Q, Qflat, M, x, n_g, z, z_ng, fn, scene, rays, rays_u, valid, lanes):
    """Shadow rays of groups ``g0 ≤ g < g1``: of the positive technique terms ``Q[g − go, c, a] > 0``
    (segments ``x_k → z_j``, ``k = M[g, c]``, ``j = M[g, a]``) in Embree packets of 8, in C order; a
    blocked term becomes 0 (through ``Qflat``, the same memory flat). Returns the rays traced. The
    terms of one technique row are consecutive rays from the same ``x_k``, so a packet is coherent."""
    K = Q.shape[1]
    m = 0
    traced = 0
    for g in range(g0, g1):
        r = g - go
        for c in range(K):
            k = M[g, c]
            if k < 0:
                continue
            for a in range(K):
                if Q[r, c, a] > 0:
                    m = _push_segment(x, n_g, z, z_ng, k, M[g, a], (r * K + c) * K + a, fn, scene, rays, rays_u,
                                      valid, lanes, m, Qflat)
                    traced += 1
    _trace_list(fn, scene, rays, valid, m, lanes, Qflat)
    return traced
