"""Participating media in the compiled spectral path loop (:mod:`transport.spectral.kernels`).

Each kernel follows the numpy tracer (:mod:`transport.spectral.tracer`) and the numpy media
helpers (:mod:`transport.spectral.media`, :mod:`transport.media`) operation by operation:

* :func:`k_free_flight` — ``_free_flight``: distances sampled with σt(λ_0) (uniform 7 of the
  segment), the per-wavelength throughput factors and distance pdfs folded into β and ``r``;
* :func:`medium_nee1` and :func:`sample_hg1` — ``_medium_vertices``: NEE through the phase
  function (emitter sampling from :func:`transport.spectral.emitter_kernels.emitter_sample_spectral1`,
  power heuristic against the phase pdf) and Henyey–Greenstein sampling;
* :func:`record_shadow1`, :func:`k_shadow_setup`, :func:`k_shadow_step`, :func:`k_shadow_add_media`
  — ``_shadow_transmittance``: NEE segments through media and null boundaries. Python calls
  Embree's closest hit for the still-live segments between :func:`k_shadow_step` calls.

Media enter as tables at the block's wavelengths: ``MED = (σt (M, n0, C), σs (M, n0, C), g (M,))``
and the per-triangle topology ``MT = (interior (P,), exterior (P,), transition (P,))``
(the numpy tracer's ``_MediumTopology``).
"""
from __future__ import annotations

import math

from ..jit import kernel
from ..kernels_pt import power_heuristic1, spawn1
from ..rays import SHADOW_EPSILON
from ..sampling_kernels import build_frame1, clip, lane_key, npmax, to_world1, uniform1
from .emitter_kernels import emitter_sample_spectral1

__all__ = ["transmittance1", "sample_free_flight1", "hg_phase1", "sample_hg1", "target_medium1", "k_free_flight",
           "medium_nee1", "record_shadow1", "k_shadow_setup", "k_shadow_step", "k_shadow_add_media",
           "MAX_NULL_CROSSINGS"]

INV_FOUR_PI = 1.0 / (4.0 * math.pi)
TWO_PI = 2.0 * math.pi
#: Closest-hit calls per NEE segment before it counts as blocked (the numpy tracer's limit).
MAX_NULL_CROSSINGS = 64


@kernel(inline="always")
def transmittance1(st, dist):
    """:func:`transport.spectral.media.transmittance` of one wavelength (1 where σt = 0)."""
    if st > 0:
        return math.exp(-(st * dist)) if math.isfinite(dist) else 0.0
    return 1.0


@kernel(inline="always")
def sample_free_flight1(st0, u):
    """:func:`transport.spectral.media.sample_free_flight`: ``−ln(1 − u)/σt(λ_0)``, ∞ for σt = 0."""
    return -math.log1p(-u) / st0 if st0 > 0 else math.inf


@kernel(inline="always")
def hg_phase1(cos_theta, g):
    """``SpectralMedium.phase``: 1/4π for g = 0, else Henyey–Greenstein
    (:func:`transport.media.hg_phase`, cosine between propagation directions)."""
    if g == 0.0:
        return INV_FOUR_PI
    denom = 1.0 + g * g - 2.0 * g * cos_theta
    return INV_FOUR_PI * (1.0 - g * g) / (denom * math.sqrt(denom))


@kernel(inline="always")
def sample_hg1(dx, dy, dz, g, u0, u1):
    """:func:`transport.media.sample_hg`: a propagation direction around ``d`` with pdf
    :func:`hg_phase1` (uniform for ``|g| < 1e-3``)."""
    if abs(g) < 1e-3:
        cos_t = 1.0 - 2.0 * u0
    else:
        sq = (1.0 - g * g) / (1.0 + g - 2.0 * g * u0)
        cos_t = (1.0 + g * g - sq * sq) / (2.0 * g)
    cos_t = clip(cos_t, -1.0, 1.0)
    sin_t = math.sqrt(npmax(0.0, 1.0 - cos_t * cos_t))
    phi = TWO_PI * u1
    sx, sy, sz, tx, ty, tz = build_frame1(dx, dy, dz)
    return to_world1(sin_t * math.cos(phi), sin_t * math.sin(phi), cos_t, sx, sy, sz, tx, ty, tz, dx, dy, dz)


@kernel(inline="always")
def target_medium1(MT, prim, ngx, ngy, ngz, dx, dy, dz, current):
    """``_MediumTopology.target``: the medium a ray along ``d`` enters across triangle ``prim``
    (interior against the normal, exterior along it); ``current`` off transitions."""
    interior, exterior, transition = MT
    if not transition[prim]:
        return current
    return interior[prim] if dx * ngx + dy * ngy + dz * ngz < 0 else exterior[prim]


@kernel(_nrt=False)
def k_free_flight(MED, n, A, t_hit, seed, segment, track_r, t_scatter):
    """Free flights of paths ``0..n-1`` (state ``A``) in their media: ``t ~ σt(λ_0)`` against the
    closest hits ``t_hit`` (∞: none); β and (``track_r``) ``r`` take the factors ``f_j/p_0`` and
    ``p_j/p_0`` (:func:`transport.spectral.media.free_flight_factors`). ``t_scatter[i]``: the
    scattering distance, −1 where path ``i`` does not scatter. Returns the count in a medium."""
    sig_t, sig_s = MED[0], MED[1]
    lane, beta, r, med = A[0], A[1], A[2], A[12]
    C = beta.shape[1]
    n_in = 0
    for i in range(n):
        t_scatter[i] = -1.0
        mid = med[i]
        if mid < 0:
            continue
        n_in += 1
        ln = lane[i]
        t = sample_free_flight1(sig_t[mid, ln, 0], uniform1(lane_key(seed, ln, segment), 7))
        sc = t < t_hit[i]
        tt = t if sc else t_hit[i]
        T0 = transmittance1(sig_t[mid, ln, 0], tt)
        p0 = sig_t[mid, ln, 0] * T0 if sc else T0
        ok = p0 > 0
        for c in range(C):
            T = transmittance1(sig_t[mid, ln, c], tt)
            f = sig_s[mid, ln, c] * T if sc else T
            beta[i, c] *= f / p0 if ok else 0.0
        if track_r:
            for c in range(r.shape[1]):
                T = transmittance1(sig_t[mid, ln, c], tt)
                p = sig_t[mid, ln, c] * T if sc else T
                r[i, c] *= p / p0 if ok else 0.0
        if sc and ok:
            t_scatter[i] = t
    return n_in


@kernel(inline="always")
def record_shadow1(R, k, px, py, pz, ngx, ngy, ngz, lx, ly, lz, dist, qx, qy, qz, nqx, nqy, nqz, med0):
    """NEE segment ``k`` from ``p`` (normal ``ng``; zero in a medium) to the emitter point ``q``
    (normal ``nq``; zero for point lights), or towards an environment along ``l`` (``dist = ∞``:
    the numpy tracer's ``p + l·1e7``), starting in medium ``med0``."""
    p, ng, q, nq, med = R[0], R[1], R[2], R[3], R[4]
    if not math.isfinite(dist):
        qx, qy, qz = px + lx * 1e7, py + ly * 1e7, pz + lz * 1e7
        nqx = nqy = nqz = 0.0
    p[k, 0], p[k, 1], p[k, 2] = px, py, pz
    ng[k, 0], ng[k, 1], ng[k, 2] = ngx, ngy, ngz
    q[k, 0], q[k, 1], q[k, 2] = qx, qy, qz
    nq[k, 0], nq[k, 1], nq[k, 2] = nqx, nqy, nqz
    med[k] = med0


@kernel(_nrt=False)
def k_shadow_setup(R, n):
    """The first rays of NEE segments ``0..n-1`` as ``_shadow_transmittance`` builds them: both ends
    offset off their surfaces, the length shortened by Mitsuba's ShadowEpsilon; ``T = 1``."""
    p, ng, q, nq, _med, o, d, rem, idx, T = R
    for k in range(n):
        dx, dy, dz = q[k, 0] - p[k, 0], q[k, 1] - p[k, 1], q[k, 2] - p[k, 2]
        dist = math.sqrt(dx * dx + dy * dy + dz * dz)
        s = dist if dist > 0 else 1.0
        dx, dy, dz = dx / s, dy / s, dz / s
        ox, oy, oz = p[k, 0], p[k, 1], p[k, 2]
        if ng[k, 0] != 0 or ng[k, 1] != 0 or ng[k, 2] != 0:
            ox, oy, oz = spawn1(ox, oy, oz, ng[k, 0], ng[k, 1], ng[k, 2], dx, dy, dz)
        tx, ty, tz = q[k, 0], q[k, 1], q[k, 2]
        if nq[k, 0] != 0 or nq[k, 1] != 0 or nq[k, 2] != 0:
            tx, ty, tz = spawn1(tx, ty, tz, nq[k, 0], nq[k, 1], nq[k, 2], -dx, -dy, -dz)
        ex, ey, ez = tx - ox, ty - oy, tz - oz
        rem[k] = math.sqrt(ex * ex + ey * ey + ez * ez) * (1.0 - SHADOW_EPSILON)
        o[k, 0], o[k, 1], o[k, 2] = ox, oy, oz
        d[k, 0], d[k, 1], d[k, 2] = dx, dy, dz
        idx[k] = k
        for c in range(T.shape[1]):
            T[k, c] = 1.0


@kernel(_nrt=False)
def k_shadow_step(fn, prim_bsdf, null, MT, MED, R, slane, n, t_hit, prim):
    """One closest-hit step of the live NEE segments ``0..n-1`` (compacted: ``idx`` maps each to
    its segment): ``T *= exp(−σt·seg)`` in the current medium, a non-null surface blocks
    (``T = 0``), a null one is crossed (medium changed, origin offset past it). The segments that
    go on are compacted to the front; returns their count."""
    sig_t = MED[0]
    _p, _ng, _q, _nq, med, o, d, rem, idx, T = R
    C = T.shape[1]
    w = 0
    for k in range(n):
        j = idx[k]
        pr = prim[k]
        valid = pr >= 0
        seg = t_hit[k] if valid else rem[k]
        mid = med[k]
        if mid >= 0:
            ln = slane[j]
            for c in range(C):
                T[j, c] *= transmittance1(sig_t[mid, ln, c], seg)
        if not valid:
            continue
        if not null[prim_bsdf[pr]]:
            for c in range(C):
                T[j, c] = 0.0
            continue
        t = t_hit[k]
        dx, dy, dz = d[k, 0], d[k, 1], d[k, 2]
        hx, hy, hz = o[k, 0] + t * dx, o[k, 1] + t * dy, o[k, 2] + t * dz
        ngx, ngy, ngz = fn[pr, 0], fn[pr, 1], fn[pr, 2]
        med[w] = target_medium1(MT, pr, ngx, ngy, ngz, dx, dy, dz, mid)
        o[w, 0], o[w, 1], o[w, 2] = spawn1(hx, hy, hz, ngx, ngy, ngz, dx, dy, dz)
        d[w, 0], d[w, 1], d[w, 2] = dx, dy, dz
        rem[w] = rem[k] - t
        idx[w] = j
        w += 1
    return w


@kernel(_nrt=False)
def k_shadow_add_media(S, n, n_live, R, slane, sc):
    """``S += contribution · T`` of NEE segments ``0..n-1``; the ``n_live`` still live after
    :data:`MAX_NULL_CROSSINGS` steps count as blocked."""
    idx, T = R[8], R[9]
    C = S.shape[1]
    for k in range(n_live):
        for c in range(C):
            T[idx[k], c] = 0.0
    for k in range(n):
        ln = slane[k]
        for c in range(C):
            S[ln, c] += sc[k, c] * T[k, c]


@kernel(inline="always")
def medium_nee1(E, LE, MED, A, i, ln, mid, xx, xy, xz, u, sh, R, n_sh, le):
    """NEE at a medium vertex ``x`` of path ``i``: an emitter sample, the phase function towards
    it, the power heuristic against phase sampling (1 for delta lights). A live contribution
    becomes NEE segment ``n_sh`` (its contribution ``sc`` before transmittance, its lane and its
    record ``R``). Returns the new count."""
    beta, d, W = A[1], A[5], A[9]
    slane, sc = sh[3], sh[4]
    C = beta.shape[1]
    lx, ly, lz, dist, pdf_e, delta, qx, qy, qz, nqx, nqy, nqz = emitter_sample_spectral1(
        E, LE, ln, xx, xy, xz, u[0, 0], u[0, 1], u[0, 2], le)
    ph = hg_phase1(d[i, 0] * lx + d[i, 1] * ly + d[i, 2] * lz, MED[2][mid])
    w = 1.0 if delta else power_heuristic1(pdf_e, ph)
    live = False
    for c in range(C):
        v = beta[i, c] * le[0, c] * W[i, c] * (ph * w)
        sc[n_sh, c] = v
        live = live or v != 0
    if not live:
        return n_sh
    record_shadow1(R, n_sh, xx, xy, xz, 0.0, 0.0, 0.0, lx, ly, lz, dist, qx, qy, qz, nqx, nqy, nqz, mid)
    slane[n_sh] = ln
    return n_sh + 1
