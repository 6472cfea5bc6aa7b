"""Compiled visibility of photon-plane hits (float64, no random numbers).

**Chord planes** (``UALPHA``, ``UT``, ``VT``). A chord plane is swept from the light chord
``L(a) = o + a·e0`` along ``ω_l``; the shadow segment from a hit ``L(a) + s_hit·ω_l`` to its light
point lies in the plane, on the line of constant ``a``. Every scene triangle cuts the plane in a
segment, which in the plane coordinates ``(a, s)`` (``s``: distance from the light along ``ω_l``) is
a straight segment. A hit is occluded iff one of these segments crosses ``a`` at some ``s`` in
``[s_lo, s_hit]`` — ``s_lo`` the light-end offset of :func:`.gather._occluded` (the tracer's rule) —
so per plane the kernels build the *lower envelope* ``E(a)`` of the segments above the smallest
possible offset ``δ`` (a handful of pieces) and per hit look it up: ``E(a) > s_hit`` → lit,
``s_lo ≤ E(a) ≤ s_hit`` → shadowed, ``E(a) < s_lo`` (an occluder within the offset of the light,
rare) → a scan over the plane's segments decides. This is the embreex test of ``_occluded`` in
float64 instead of float32: only hits whose shadow segment passes within float32 rounding of a
triangle edge can differ (``tests/test_photon_planes.py`` counts them). The envelope is built only
for planes with a hit, once per plane and thread (O(triangles) each).

**UV planes** (the light translated along ``ω_l``): the light point is off the plane, so each hit
casts the shadow ray of ``Tracer.occluded_between`` (same offsets) in float64 against the
triangles whose bounding boxes meet the prism the plane sweeps back to the light.
"""
from __future__ import annotations

import math

import numpy as np

from ..jit import kernel

__all__ = ["occluded_chord_hits", "occluded_uv_hits"]


@kernel
def _plane_segments(tris, O, e0, e1, len1, s_floor, segs):
    """Cuts of the scene triangles with the plane ``O + a e0 + b e1`` as ``(a0, s0, a1, s1)``
    segments (``a0 < a1``, ``s = b·len1``), clipped to ``0 <= a <= 1``, ``s >= s_floor`` and
    dropped when wholly beyond ``s = len1``. Writes ``segs[:n]``, returns ``n``."""
    Nx = e0[1] * e1[2] - e0[2] * e1[1]
    Ny = e0[2] * e1[0] - e0[0] * e1[2]
    Nz = e0[0] * e1[1] - e0[1] * e1[0]
    nn = Nx * Nx + Ny * Ny + Nz * Nz
    # dual basis: a = (p - O)·g0, b = (p - O)·g1
    g0x = (e1[1] * Nz - e1[2] * Ny) / nn
    g0y = (e1[2] * Nx - e1[0] * Nz) / nn
    g0z = (e1[0] * Ny - e1[1] * Nx) / nn
    g1x = (Ny * e0[2] - Nz * e0[1]) / nn
    g1y = (Nz * e0[0] - Nx * e0[2]) / nn
    g1z = (Nx * e0[1] - Ny * e0[0]) / nn
    inv_n = 1.0 / math.sqrt(nn)
    va = np.empty(3)
    vs = np.empty(3)
    vd = np.empty(3)
    n = 0
    for t in range(tris.shape[0]):
        for i in range(3):
            px = tris[t, i, 0] - O[0]
            py = tris[t, i, 1] - O[1]
            pz = tris[t, i, 2] - O[2]
            va[i] = px * g0x + py * g0y + pz * g0z
            vs[i] = (px * g1x + py * g1y + pz * g1z) * len1
            vd[i] = (px * Nx + py * Ny + pz * Nz) * inv_n
        if (vd[0] > 0 and vd[1] > 0 and vd[2] > 0) or (vd[0] < 0 and vd[1] < 0 and vd[2] < 0):
            continue
        if vd[0] == 0 and vd[1] == 0 and vd[2] == 0:
            continue        # coplanar: a ray inside the triangle's plane does not hit it
        # the (up to two) points where the triangle meets the plane
        cnt = 0
        qa0 = qs0 = qa1 = qs1 = 0.0
        for i in range(3):
            j = (i + 1) % 3
            if vd[i] == 0:
                pa, ps = va[i], vs[i]
            elif (vd[i] < 0 and vd[j] > 0) or (vd[i] > 0 and vd[j] < 0):
                w = vd[i] / (vd[i] - vd[j])
                pa = va[i] + w * (va[j] - va[i])
                ps = vs[i] + w * (vs[j] - vs[i])
            else:
                continue
            if cnt == 0:
                qa0, qs0 = pa, ps
                cnt = 1
            elif cnt == 1 and (pa != qa0 or ps != qs0):
                qa1, qs1 = pa, ps
                cnt = 2
        if cnt < 2:
            continue
        if qa0 > qa1:
            qa0, qs0, qa1, qs1 = qa1, qs1, qa0, qs0
        if qa0 == qa1:
            continue        # parallel to ω_l: meets only the shadow lines of one a (measure zero)
        if qs0 > len1 and qs1 > len1:
            continue
        # clip to s >= s_floor
        if qs0 < s_floor and qs1 < s_floor:
            continue
        if qs0 < s_floor:
            qa0 = qa0 + (qa1 - qa0) * ((s_floor - qs0) / (qs1 - qs0))
            qs0 = s_floor
        elif qs1 < s_floor:
            qa1 = qa0 + (qa1 - qa0) * ((s_floor - qs0) / (qs1 - qs0))
            qs1 = s_floor
        # clip to 0 <= a <= 1
        if qa1 < 0.0 or qa0 > 1.0 or not qa0 < qa1:
            continue
        m = (qs1 - qs0) / (qa1 - qa0)
        if qa0 < 0.0:
            qs0 = qs0 + (0.0 - qa0) * m
            qa0 = 0.0
        if qa1 > 1.0:
            qs1 = qs0 + (1.0 - qa0) * m
            qa1 = 1.0
        segs[n, 0] = qa0
        segs[n, 1] = qs0
        segs[n, 2] = qa1
        segs[n, 3] = qs1
        segs[n, 4] = m
        n += 1
    return n


@kernel
def _seg_s(segs, i, a):
    return segs[i, 1] + (a - segs[i, 0]) * segs[i, 4]


@kernel
def _envelope(segs, n, ex, eo, tx, to):
    """Lower envelope over ``[0, 1]`` of segments ``segs[:n]``: breakpoints ``ex[:K+1]`` and the
    segment below each piece ``eo[:K]`` (-1: none). ``tx``, ``to``: scratch of the same size.
    Returns ``K``, or -1 if the buffers are too small (the caller then scans the segments)."""
    cap = eo.shape[0]
    K = 1
    ex[0] = 0.0
    ex[1] = 1.0
    eo[0] = -1
    for i in range(n):
        a0, a1 = segs[i, 0], segs[i, 2]
        m = 0   # pieces written to (tx, to)
        for j in range(K):
            lo, hi, ow = ex[j], ex[j + 1], eo[j]
            if hi <= a0 or lo >= a1:
                m = _push(tx, to, m, lo, ow, cap)
                if m < 0:
                    return -1
                continue
            p = lo if lo > a0 else a0
            q = hi if hi < a1 else a1
            if lo < p:
                m = _push(tx, to, m, lo, ow, cap)
            if m < 0:
                return -1
            if ow < 0:
                m = _push(tx, to, m, p, i, cap)
            else:
                fp = _seg_s(segs, i, p) - _seg_s(segs, ow, p)
                fq = _seg_s(segs, i, q) - _seg_s(segs, ow, q)
                if fp <= 0 and fq <= 0:
                    m = _push(tx, to, m, p, i, cap)
                elif fp >= 0 and fq >= 0:
                    m = _push(tx, to, m, p, ow, cap)
                else:
                    r = p + (q - p) * (fp / (fp - fq))
                    r = min(max(r, p), q)
                    m = _push(tx, to, m, p, i if fp < 0 else ow, cap)
                    if m < 0:
                        return -1
                    m = _push(tx, to, m, r, ow if fp < 0 else i, cap)
            if m < 0:
                return -1
            if q < hi:
                m = _push(tx, to, m, q, ow, cap)
                if m < 0:
                    return -1
        for j in range(m):
            ex[j] = tx[j]
            eo[j] = to[j]
        ex[m] = 1.0
        K = m
    return K


@kernel
def _push(tx, to, m, start, owner, cap):
    """Append a piece starting at ``start`` (merged with the previous one if it has the same
    owner; a zero-length previous piece is replaced). Returns the new count, -1 if full."""
    if m > 0 and to[m - 1] == owner:
        return m
    if m > 0 and tx[m - 1] == start:
        to[m - 1] = owner
        if m > 1 and to[m - 2] == owner:
            return m - 1
        return m
    if m >= cap - 1:
        return -1
    tx[m] = start
    to[m] = owner
    return m + 1


@kernel
def _envelope_verdict(segs, ex, eo, K, a, s_lo, s_hit):
    """Envelope lookup at ``a``: 0 lit, 1 occluded, 2 undecided (the lowest segment lies below
    ``s_lo``: an occluder within the light-end offset, :func:`_scan_occluded` decides)."""
    j = 0
    while j < K - 1 and a >= ex[j + 1]:      # pieces [ex[j], ex[j+1]); K is small
        j += 1
    ow = eo[j]
    if ow < 0:
        return 0
    e = segs[ow, 1] + (a - segs[ow, 0]) * segs[ow, 4]
    if e > s_hit:
        return 0
    if e >= s_lo:
        return 1
    return 2


@kernel
def _scan_occluded(segs, nseg, a, s_lo, s_hit):
    """Does any segment cross ``a`` at ``s_lo <= s <= s_hit``? (the exact test, O(segments))"""
    for i in range(nseg):
        if segs[i, 0] <= a and a <= segs[i, 2]:
            s = segs[i, 1] + (a - segs[i, 0]) * segs[i, 4]
            if s_lo <= s and s <= s_hit:
                return True
    return False


@kernel
def _occluded_at(segs, nseg, ex, eo, K, a, s_lo, s_hit):
    """Is some segment crossing ``a`` at ``s_lo <= s <= s_hit``? (envelope, scan if undecided)"""
    if nseg == 0:
        return False
    v = _envelope_verdict(segs, ex, eo, K, a, s_lo, s_hit) if K > 0 else 2
    if v == 2:
        return _scan_occluded(segs, nseg, a, s_lo, s_hit)
    return v == 1


@kernel
def _envelope_buffers(n_tri):
    """Scratch for :func:`_plane_envelope`: segments and two envelope buffers."""
    cap = 4 * n_tri + 8
    return (np.empty((max(n_tri, 1), 5)), np.empty(cap + 1), np.empty(cap, np.int64), np.empty(cap + 1),
            np.empty(cap, np.int64))


@kernel
def _plane_envelope(tris, O, e0, e1, len1, s_floor, segs, ex, eo, tx, to):
    """Segments (``nseg``) and lower envelope (``K`` pieces; 0: scan the segments) of one plane."""
    nseg = _plane_segments(tris, O, e0, e1, len1, s_floor, segs)
    K = _envelope(segs, nseg, ex, eo, tx, to) if nseg > 0 else 0
    return nseg, max(K, 0)


@kernel
def occluded_chord_hits(tris, origin, e0, e1, len1, shadow_off, plane, a, t_ph, shadow_eps, out):
    """The in-plane shadow test of :func:`gather_planes_kernel` for given hits (``plane`` sorted, or
    at least grouped; ``a``, ``t_ph`` their plane coordinate and photon distance): ``out[i]`` True
    where hit ``i`` is occluded. The compiled counterpart of ``photon_planes._occluded``."""
    segs, ex, eo, tx, to = _envelope_buffers(tris.shape[0])
    last = -1
    nseg = 0
    K = 0
    for i in range(plane.shape[0]):
        pl = plane[i]
        off = min(shadow_off[pl, 0], max(0.5 * t_ph[i], shadow_off[pl, 1]))
        tmax = t_ph[i] * (1.0 - shadow_eps) - off
        out[i] = False
        if not (tmax > 0) or tris.shape[0] == 0:
            continue
        if pl != last:
            nseg, K = _plane_envelope(tris, origin[pl], e0[pl], e1[pl], len1[pl], shadow_off[pl, 1],
                                      segs, ex, eo, tx, to)
            last = pl
        out[i] = _occluded_at(segs, nseg, ex, eo, K, a[i], t_ph[i] - tmax, t_ph[i])


@kernel
def _uv_candidate_triangles(tris, O, e0, e1, omega_l, t_uv, out):
    """Triangles whose bounding box meets that of the prism swept by a ``UV`` plane back to the
    light (every shadow ray of the plane lies in it). Writes their indices to ``out``, returns
    the count."""
    lo = np.full(3, np.inf)
    hi = np.full(3, -np.inf)
    for c in range(8):
        fa = 1.0 if (c & 1) else 0.0
        fb = 1.0 if (c & 2) else 0.0
        ft = 1.0 if (c & 4) else 0.0
        for ax in range(3):
            x = O[ax] + fa * e0[ax] + fb * e1[ax] - ft * t_uv * omega_l[ax]
            lo[ax] = min(lo[ax], x)
            hi[ax] = max(hi[ax], x)
    mag = 1.0
    for ax in range(3):
        mag = max(mag, abs(lo[ax]), abs(hi[ax]))
    pad = 1e-3 * (1.0 + mag)   # covers the light-end offset and rounding; only culls
    n = 0
    for t in range(tris.shape[0]):
        ok = True
        for ax in range(3):
            tlo = min(tris[t, 0, ax], tris[t, 1, ax], tris[t, 2, ax])
            thi = max(tris[t, 0, ax], tris[t, 1, ax], tris[t, 2, ax])
            if thi < lo[ax] - pad or tlo > hi[ax] + pad:
                ok = False
                break
        if ok:
            out[n] = t
            n += 1
    return n


@kernel
def _uv_shadowed(tris, idx, n_idx, px, py, pz, qx, qy, qz, nx, ny, nz, ray_eps, shadow_eps):
    """``Tracer.occluded_between(p, None, q, n)`` in float64: the light end ``q`` moved off the
    light by ``(1 + max|q|)·RAY_EPSILON`` along ``±n`` (the side facing ``p``), the segment shortened
    by ``SHADOW_EPSILON``; Möller–Trumbore against the triangles ``idx[:n_idx]``."""
    dx, dy, dz = qx - px, qy - py, qz - pz
    mag = (1.0 + max(abs(qx), abs(qy), abs(qz))) * ray_eps
    side = 1.0 if (-dx) * nx + (-dy) * ny + (-dz) * nz >= 0.0 else -1.0
    qx += nx * (mag * side)
    qy += ny * (mag * side)
    qz += nz * (mag * side)
    dx, dy, dz = qx - px, qy - py, qz - pz
    dist = math.sqrt(dx * dx + dy * dy + dz * dz)
    if dist > 0:
        dx /= dist
        dy /= dist
        dz /= dist
    tmax = dist * (1.0 - shadow_eps)
    for m in range(n_idx):
        t = idx[m]
        v0x, v0y, v0z = tris[t, 0, 0], tris[t, 0, 1], tris[t, 0, 2]
        e1x, e1y, e1z = tris[t, 1, 0] - v0x, tris[t, 1, 1] - v0y, tris[t, 1, 2] - v0z
        e2x, e2y, e2z = tris[t, 2, 0] - v0x, tris[t, 2, 1] - v0y, tris[t, 2, 2] - v0z
        pvx = dy * e2z - dz * e2y
        pvy = dz * e2x - dx * e2z
        pvz = dx * e2y - dy * e2x
        det = e1x * pvx + e1y * pvy + e1z * pvz
        if det == 0.0:
            continue
        inv = 1.0 / det
        tvx, tvy, tvz = px - v0x, py - v0y, pz - v0z
        u = (tvx * pvx + tvy * pvy + tvz * pvz) * inv
        if u < 0.0 or u > 1.0:
            continue
        qvx = tvy * e1z - tvz * e1y
        qvy = tvz * e1x - tvx * e1z
        qvz = tvx * e1y - tvy * e1x
        v = (dx * qvx + dy * qvy + dz * qvz) * inv
        if v < 0.0 or u + v > 1.0:
            continue
        th = (e2x * qvx + e2y * qvy + e2z * qvz) * inv
        if th >= 0.0 and th <= tmax:
            return True
    return False


@kernel
def occluded_uv_hits(tris, origin, e0, e1, omega_l, t_uv, l_n, light, plane, p_hit, p_light, ray_eps,
                     shadow_eps, out):
    """The ``UV``-plane shadow test of :func:`gather_planes_kernel` for given hits (``plane``
    grouped; ``p_hit``, ``p_light`` (m, 3)): ``out[i]`` True where hit ``i`` is occluded. The compiled
    counterpart of ``Tracer.occluded_between(p_hit, None, p_light, n_light)``."""
    near_tris = np.empty(max(tris.shape[0], 1), np.int64)
    last = -1
    n = 0
    for i in range(plane.shape[0]):
        pl = plane[i]
        if pl != last:
            n = _uv_candidate_triangles(tris, origin[pl], e0[pl], e1[pl], omega_l[pl], t_uv[pl], near_tris)
            last = pl
        li = light[pl]
        out[i] = _uv_shadowed(tris, near_tris, n, p_hit[i, 0], p_hit[i, 1], p_hit[i, 2], p_light[i, 0],
                              p_light[i, 1], p_light[i, 2], l_n[li, 0], l_n[li, 1], l_n[li, 2], ray_eps,
                              shadow_eps)
