"""Compiled (numba) per-bounce kernels of the wavefront path tracer (:mod:`transport.integrator`).

Python only calls Embree between kernel calls; everything per lane happens here:

* :func:`k_hits` — surface interaction at the closest hits, emission with MIS (area emitters and the
  constant environment), and compaction of the paths that may scatter once more;
* :func:`k_scatter` — emitter sampling (area / point / constant, as :class:`transport.emitters.
  EmitterSet`), BSDF eval/pdf for the NEE direction with the power heuristic, the shadow ray,
  BSDF sampling, Russian roulette, spawn offsets, the next rays (float64 and float32 for Embree);
* :func:`k_shadow_add` — adds the unoccluded NEE contributions.

The same per-lane functions serve the public batched helpers (``shade_nee``,
``sample_bsdf_world``, ``eval_bsdf_world``, ``Scene.surface_interaction``). They follow the numpy
implementations operation by operation; tests/test_kernels_pt.py compares them lane by lane and
whole images against a numpy reference loop. No random numbers are drawn here: callers pass
uniforms drawn from the block's numpy ``Generator``.
"""
from __future__ import annotations

import math

import numpy as np

from .bsdf_kernels import (bsdf_eval_pdf, bsdf_sample, build_frame1, npmax, npmin, pack_bsdfs, to_local1,
                           to_world1)
from .jit import kernel
from .rays import RAY_EPSILON, SHADOW_EPSILON

__all__ = ["KernelScene", "k_hits", "k_scatter", "k_shadow_add", "k_surface", "k_nee_batch",
           "k_sample_world", "k_eval_world", "k_emitter_sample"]

E_AREA, E_POINT, E_CONSTANT = 0, 1, 2
_FAR_MAX = np.float32(1e36)          # transport.rays: far distances are capped at _MISS_T / 10


class KernelScene:
    """A scene's arrays packed for the kernels: geometry ``G``, emitters ``E`` and BSDFs ``B``."""

    def __init__(self, scene):
        from .emitters import AreaEmitter, ConstantEmitter, PointEmitter

        V = np.asarray(scene.vertices64, np.float64)
        F = np.asarray(scene.faces, np.int64).reshape(-1, 3)
        v0, e1, e2 = scene._face_edges() if len(F) else (np.zeros((0, 3)),) * 3
        normals = scene.normals if scene.normals is not None else np.zeros((1, 3))
        es = scene.emitter_set
        c = np.ascontiguousarray
        self.G = (c(v0, np.float64), c(e1, np.float64), c(e2, np.float64),
                  c(np.asarray(scene.face_normals, np.float64).reshape(-1, 3)), c(normals, np.float64), c(F),
                  c(scene.prim_smooth_normals, np.bool_), c(scene.prim_bsdf, np.int32),
                  c(es.prim_emitter, np.int32), c(scene.prim_shape, np.int32))
        ne = len(es.emitters)
        em_type = np.zeros(ne, np.int32)
        em_rad = np.zeros((ne, 3))
        em_pos = np.zeros((ne, 3))
        em_area = np.zeros(ne)
        tri_off = np.zeros(ne + 1, np.int64)
        tri = []
        for i, e in enumerate(es.emitters):
            if isinstance(e, AreaEmitter):
                em_type[i] = E_AREA
                em_rad[i] = e.radiance
                em_area[i] = e.area
                cdf, tv0, te1, te2, tn = es._area_tables(i)
                tri.append((cdf, np.asarray(e.areas, np.float64), tv0, te1, te2, tn))
                tri_off[i + 1] = tri_off[i] + len(cdf)
            else:
                if isinstance(e, PointEmitter):
                    em_type[i] = E_POINT
                    em_rad[i] = e.intensity
                    em_pos[i] = e.position
                elif isinstance(e, ConstantEmitter):
                    em_type[i] = E_CONSTANT
                    em_rad[i] = e.radiance
                else:  # pragma: no cover - EmitterSet only holds these three
                    raise TypeError(f"no compiled emitter for {type(e).__name__}")
                tri_off[i + 1] = tri_off[i]

        def cat(j, shape):
            return c(np.concatenate([t[j] for t in tri]) if tri else np.zeros(shape), np.float64)

        env = es.environment
        env_info = np.array([env, es.select_pmf[env] if env >= 0 else 0.0], np.float64)
        self.E = (em_type, c(np.asarray(es.select_pmf, np.float64)), c(np.asarray(es.select_cdf, np.float64)),
                  em_rad, em_pos, em_area, tri_off, cat(0, 0), cat(1, 0), cat(2, (0, 3)), cat(3, (0, 3)),
                  cat(4, (0, 3)), cat(5, (0, 3)), env_info)
        self.table = pack_bsdfs(scene.bsdfs)
        t = self.table
        self.B = (t.types, t.params, t.tables, t.smooth)


# ---- Per-lane building blocks ------------------------------------------------------------------

@kernel
def _search_right(a, lo, hi, x):
    """``lo + np.searchsorted(a[lo:hi], x, side="right")``."""
    while lo < hi:
        mid = (lo + hi) >> 1
        if x < a[mid]:
            hi = mid
        else:
            lo = mid + 1
    return lo


@kernel
def spawn1(px, py, pz, nx, ny, nz, dx, dy, dz):
    """:func:`transport.rays.spawn_offset` for one lane."""
    mag = (1.0 + npmax(npmax(abs(px), abs(py)), abs(pz))) * RAY_EPSILON
    side = 1.0 if dx * nx + dy * ny + dz * nz >= 0.0 else -1.0
    s = mag * side
    return px + nx * s, py + ny * s, pz + nz * s


@kernel
def power_heuristic1(a, b):
    a2 = a * a
    d = a2 + b * b
    return a2 / d if d > 0 else 0.0


@kernel
def surface1(G, prim, b1, b2):
    """Point, geometric and shading normal of a hit (``Scene.surface_interaction``, one lane)."""
    v0, e1, e2, fn, vn, faces, smooth = G[0], G[1], G[2], G[3], G[4], G[5], G[6]
    px = v0[prim, 0] + e1[prim, 0] * b1 + e2[prim, 0] * b2
    py = v0[prim, 1] + e1[prim, 1] * b1 + e2[prim, 1] * b2
    pz = v0[prim, 2] + e1[prim, 2] * b1 + e2[prim, 2] * b2
    ngx, ngy, ngz = fn[prim, 0], fn[prim, 1], fn[prim, 2]
    nsx, nsy, nsz = ngx, ngy, ngz
    if smooth[prim]:
        i0, i1, i2 = faces[prim, 0], faces[prim, 1], faces[prim, 2]
        b0 = 1.0 - b1 - b2
        x = vn[i0, 0] * b0 + vn[i1, 0] * b1 + vn[i2, 0] * b2
        y = vn[i0, 1] * b0 + vn[i1, 1] * b1 + vn[i2, 1] * b2
        z = vn[i0, 2] * b0 + vn[i1, 2] * b1 + vn[i2, 2] * b2
        ln = math.sqrt(x * x + y * y + z * z)
        if not ln > 0:
            ln = 1.0
        nsx, nsy, nsz = x / ln, y / ln, z / ln
    return px, py, pz, ngx, ngy, ngz, nsx, nsy, nsz


@kernel
def emitter_sample1(E, px, py, pz, u_sel, u0, u1):
    """One lane of ``EmitterSet.sample``: ``(wi xyz, dist, weight RGB, pdf, delta, q xyz, nq xyz,
    emitter)``."""
    em_type, sel_pmf, sel_cdf, em_rad, em_pos, em_area, tri_off = E[0], E[1], E[2], E[3], E[4], E[5], E[6]
    tri_cdf, tri_area, tv0, te1, te2, tn = E[7], E[8], E[9], E[10], E[11], E[12]
    ne = em_type.shape[0]
    idx = min(_search_right(sel_cdf, 0, ne, u_sel * sel_cdf[ne - 1]), ne - 1)
    sel = sel_pmf[idx]
    t = em_type[idx]
    r0, r1, r2 = em_rad[idx, 0], em_rad[idx, 1], em_rad[idx, 2]
    if t == E_AREA:
        a, b = tri_off[idx], tri_off[idx + 1]
        total = tri_cdf[b - 1]
        k = min(_search_right(tri_cdf, a, b, u0 * total), b - 1)
        lo = tri_cdf[k - 1] if k > a else 0.0
        u_re = npmin(npmax((u0 * total - lo) / tri_area[k], 0.0), 1.0 - 1e-16)
        tt = math.sqrt(1.0 - u_re)
        b1, b2 = 1.0 - tt, tt * u1
        qx = tv0[k, 0] + te1[k, 0] * b1 + te2[k, 0] * b2
        qy = tv0[k, 1] + te1[k, 1] * b1 + te2[k, 1] * b2
        qz = tv0[k, 2] + te1[k, 2] * b1 + te2[k, 2] * b2
        nx, ny, nz = tn[k, 0], tn[k, 1], tn[k, 2]
        dx, dy, dz = qx - px, qy - py, qz - pz
        d2 = dx * dx + dy * dy + dz * dz
        dd = math.sqrt(d2)
        s = dd if dd > 0 else 1.0
        wx, wy, wz = dx / s, dy / s, dz / s
        cos_l = -(wx * nx + wy * ny + wz * nz)
        pdf_sa = sel * d2 / (npmax(abs(cos_l), 1e-300) * em_area[idx])
        if cos_l > 0 and dd > 0:
            return (wx, wy, wz, dd, r0 / pdf_sa, r1 / pdf_sa, r2 / pdf_sa, pdf_sa, False,
                    qx, qy, qz, nx, ny, nz, idx)
        return wx, wy, wz, dd, 0.0, 0.0, 0.0, 0.0, False, qx, qy, qz, nx, ny, nz, idx
    if t == E_POINT:
        qx, qy, qz = em_pos[idx, 0], em_pos[idx, 1], em_pos[idx, 2]
        dx, dy, dz = qx - px, qy - py, qz - pz
        d2 = dx * dx + dy * dy + dz * dz
        dd = math.sqrt(d2)
        s = dd if dd > 0 else 1.0
        den = sel * (d2 if d2 > 0 else np.inf)
        return (dx / s, dy / s, dz / s, dd, r0 / den, r1 / den, r2 / den, 0.0, True,
                qx, qy, qz, 0.0, 0.0, 0.0, idx)
    # constant environment: uniform sphere
    z = 1.0 - 2.0 * u0
    r = math.sqrt(npmax(0.0, 1.0 - z * z))
    phi = 2.0 * np.pi * u1
    pdf_sa = sel / (4.0 * np.pi)
    return (r * math.cos(phi), r * math.sin(phi), z, np.inf, r0 / pdf_sa, r1 / pdf_sa, r2 / pdf_sa, pdf_sa,
            False, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, idx)


@kernel
def nee1(E, B, b, px, py, pz, ngx, ngy, ngz, nsx, nsy, nsz, wix, wiy, wiz, u_sel, u0, u1, mis):
    """Next-event estimation at one surface point (``shade_nee``, one lane): the (MIS-weighted)
    contribution before visibility, whether a shadow ray is needed, and that ray
    ``(origin, unit direction, far)`` as Embree gets it."""
    types, P, T = B[0], B[1], B[2]
    (lx, ly, lz, dist, w0, w1, w2, pdf_e, delta, qx, qy, qz, nqx, nqy, nqz,
     _em) = emitter_sample1(E, px, py, pz, u_sel, u0, u1)
    sx, sy, sz, tx, ty, tz = build_frame1(nsx, nsy, nsz)
    ax, ay, az = to_local1(wix, wiy, wiz, sx, sy, sz, tx, ty, tz, nsx, nsy, nsz)
    bx, by, bz = to_local1(lx, ly, lz, sx, sy, sz, tx, ty, tz, nsx, nsy, nsz)
    f0, f1, f2, pdf_b = bsdf_eval_pdf(types, P, T, b, ax, ay, az, bx, by, bz)
    c0, c1, c2 = f0 * w0, f1 * w1, f2 * w2
    live = c0 != 0 or c1 != 0 or c2 != 0
    if mis:
        w = 1.0 if delta else power_heuristic1(pdf_e, pdf_b)
        c0, c1, c2 = c0 * w, c1 * w, c2 * w
    ox = oy = oz = 0.0
    far = 0.0
    if live:
        if math.isfinite(dist):
            if nqx != 0 or nqy != 0 or nqz != 0:
                qx, qy, qz = spawn1(qx, qy, qz, nqx, nqy, nqz, -lx, -ly, -lz)
            ox, oy, oz = spawn1(px, py, pz, ngx, ngy, ngz, qx - px, qy - py, qz - pz)
            lx, ly, lz = qx - ox, qy - oy, qz - oz
            dd = math.sqrt(lx * lx + ly * ly + lz * lz)
            s = dd if dd > 0 else 1.0
            lx, ly, lz = lx / s, ly / s, lz / s
            far = npmin(dd * (1.0 - SHADOW_EPSILON), 1e36)
        else:
            ox, oy, oz = spawn1(px, py, pz, ngx, ngy, ngz, lx, ly, lz)
            far = 1e36
    return c0, c1, c2, live, ox, oy, oz, lx, ly, lz, far


# ---- The path loop ---------------------------------------------------------------------------

@kernel
def k_hits(G, E, n, prim, hu, hv, d, lane, beta, eta, p_prev, pdf_prev, delta_prev, L,
           count_emission, cont, vp, vng, vns, vb, vwi):
    """Emission at the hits of rays ``0..n-1`` (MIS against the previous vertex's NEE) and
    compaction of the paths that scatter again (``cont``) into ``0..K-1``; returns ``K``.
    ``lane``, ``beta``, ``eta`` are compacted in place; the vertex goes to ``vp``, ``vng``, ``vns``,
    ``vb`` (BSDF row) and ``vwi`` (``-d``)."""
    prim_bsdf, prim_em = G[7], G[8]
    sel_pmf, em_rad, em_area = E[1], E[3], E[5]
    env = int(E[13][0])
    env_sel = E[13][1]
    K = 0
    for i in range(n):
        pr = prim[i]
        dx, dy, dz = d[i, 0], d[i, 1], d[i, 2]
        ln = lane[i]
        b0, b1, b2 = beta[i, 0], beta[i, 1], beta[i, 2]
        if pr < 0:
            if count_emission and env >= 0:
                pdf_em = 0.0 if delta_prev[i] else env_sel / (4.0 * np.pi)
                w = power_heuristic1(pdf_prev[i], pdf_em)
                L[ln, 0] += b0 * em_rad[env, 0] * w
                L[ln, 1] += b1 * em_rad[env, 1] * w
                L[ln, 2] += b2 * em_rad[env, 2] * w
            continue
        px, py, pz, ngx, ngy, ngz, nsx, nsy, nsz = surface1(G, pr, np.float64(hu[i]), np.float64(hv[i]))
        em = prim_em[pr]
        if count_emission and em >= 0:
            front = (-dx) * nsx + (-dy) * nsy + (-dz) * nsz > 0
            r0 = em_rad[em, 0] if front else 0.0
            r1 = em_rad[em, 1] if front else 0.0
            r2 = em_rad[em, 2] if front else 0.0
            if delta_prev[i]:
                pdf_em = 0.0
            else:
                qx, qy, qz = px - p_prev[i, 0], py - p_prev[i, 1], pz - p_prev[i, 2]
                d2 = qx * qx + qy * qy + qz * qz
                cos_l = abs(qx * ngx + qy * ngy + qz * ngz) / math.sqrt(d2 if d2 > 0 else 1.0)
                pdf_em = sel_pmf[em] * d2 / (npmax(cos_l, 1e-300) * em_area[em])
            w = power_heuristic1(pdf_prev[i], pdf_em)
            L[ln, 0] += b0 * r0 * w
            L[ln, 1] += b1 * r1 * w
            L[ln, 2] += b2 * r2 * w
        if not cont:
            continue
        lane[K] = ln
        beta[K, 0], beta[K, 1], beta[K, 2] = b0, b1, b2
        eta[K] = eta[i]
        vp[K, 0], vp[K, 1], vp[K, 2] = px, py, pz
        vng[K, 0], vng[K, 1], vng[K, 2] = ngx, ngy, ngz
        vns[K, 0], vns[K, 1], vns[K, 2] = nsx, nsy, nsz
        vb[K] = prim_bsdf[pr]
        vwi[K, 0], vwi[K, 1], vwi[K, 2] = -dx, -dy, -dz
        K += 1
    return K


@kernel
def k_scatter(E, B, K, vp, vng, vns, vb, vwi, lane, beta, eta, u, depth, rr_depth,
              d, o32, d32, p_prev, pdf_prev, delta_prev, so32, sd32, sfar, slane, sc):
    """NEE, BSDF sampling and Russian roulette at vertices ``0..K-1`` (``depth`` is the depth after
    this bounce). Survivors are compacted into the next-ray arrays; NEE shadow rays go to
    ``so32, sd32, sfar`` with their lane and throughput-weighted contribution ``slane, sc``.
    Returns ``(n_next, n_shadow, n_invalid)``."""
    types, P, T, smooth = B[0], B[1], B[2], B[3]
    do_nee = E[0].shape[0] > 0
    n_next = 0
    n_sh = 0
    n_bad = 0
    for i in range(K):
        b = vb[i]
        px, py, pz = vp[i, 0], vp[i, 1], vp[i, 2]
        ngx, ngy, ngz = vng[i, 0], vng[i, 1], vng[i, 2]
        nsx, nsy, nsz = vns[i, 0], vns[i, 1], vns[i, 2]
        wix, wiy, wiz = vwi[i, 0], vwi[i, 1], vwi[i, 2]
        b0, b1, b2 = beta[i, 0], beta[i, 1], beta[i, 2]
        ln = lane[i]
        if do_nee and smooth[b]:
            c0, c1, c2, live, ox, oy, oz, lx, ly, lz, far = nee1(
                E, B, b, px, py, pz, ngx, ngy, ngz, nsx, nsy, nsz, wix, wiy, wiz, u[i, 0], u[i, 1], u[i, 2],
                True)
            if live:
                so32[n_sh, 0], so32[n_sh, 1], so32[n_sh, 2] = ox, oy, oz
                sd32[n_sh, 0], sd32[n_sh, 1], sd32[n_sh, 2] = lx, ly, lz
                sfar[n_sh] = far
                slane[n_sh] = ln
                sc[n_sh, 0], sc[n_sh, 1], sc[n_sh, 2] = b0 * c0, b1 * c1, b2 * c2
                n_sh += 1
        # ----- BSDF sampling -----
        sx, sy, sz, tx, ty, tz = build_frame1(nsx, nsy, nsz)
        ax, ay, az = to_local1(wix, wiy, wiz, sx, sy, sz, tx, ty, tz, nsx, nsy, nsz)
        (wox, woy, woz, w0, w1, w2, pdf, bs_eta, bs_delta,
         valid) = bsdf_sample(types, P, T, b, ax, ay, az, u[i, 3], u[i, 4], u[i, 5])
        dx, dy, dz = to_world1(wox, woy, woz, sx, sy, sz, tx, ty, tz, nsx, nsy, nsz)
        b0, b1, b2 = b0 * w0, b1 * w1, b2 * w2
        e = eta[i] * bs_eta
        beta_max = npmax(npmax(b0, b1), b2)
        survive = True
        if depth >= rr_depth:
            q = npmin(beta_max * e * e, 0.95)
            survive = u[i, 6] < q
            if survive:
                qq = q if q > 0 else 1.0
                b0, b1, b2 = b0 / qq, b1 / qq, b2 / qq
            else:
                b0 = b1 = b2 = 0.0
        keep = valid and survive and beta_max > 0
        if not math.isfinite(b0 + b1 + b2):
            n_bad += 1
            keep = False
        if not keep:
            continue
        j = n_next
        lane[j] = ln
        beta[j, 0], beta[j, 1], beta[j, 2] = b0, b1, b2
        eta[j] = e
        d[j, 0], d[j, 1], d[j, 2] = dx, dy, dz
        ox, oy, oz = spawn1(px, py, pz, ngx, ngy, ngz, dx, dy, dz)
        o32[j, 0], o32[j, 1], o32[j, 2] = ox, oy, oz
        d32[j, 0], d32[j, 1], d32[j, 2] = dx, dy, dz
        p_prev[j, 0], p_prev[j, 1], p_prev[j, 2] = px, py, pz
        pdf_prev[j] = pdf
        delta_prev[j] = bs_delta
        n_next += 1
    return n_next, n_sh, n_bad


@kernel
def k_shadow_add(L, n, occ, slane, sc):
    """Add the contributions of the shadow rays that reached their light (``occ < 0``)."""
    for j in range(n):
        if occ[j] < 0:
            ln = slane[j]
            L[ln, 0] += sc[j, 0]
            L[ln, 1] += sc[j, 1]
            L[ln, 2] += sc[j, 2]


# ---- Batched helpers behind the public functions ----------------------------------------------

@kernel
def k_surface(G, prim, u, v):
    """``Scene.surface_interaction`` arrays: ``(p, ng, ns, shape, bsdf, emitter)`` (misses: the
    values of triangle 0 for ``p``/normals, -1 for the ids, as the numpy version)."""
    n = prim.shape[0]
    p = np.zeros((n, 3))
    ng = np.zeros((n, 3))
    ns = np.zeros((n, 3))
    shape = np.full(n, -1, np.int32)
    bsdf = np.full(n, -1, np.int32)
    emitter = np.full(n, -1, np.int32)
    nf = G[0].shape[0]
    for i in range(n):
        pr = prim[i]
        valid = pr >= 0
        if not valid:
            if nf == 0:
                continue
            pr = 0
        px, py, pz, ngx, ngy, ngz, nsx, nsy, nsz = surface1(G, pr, u[i], v[i])
        if not valid:
            nsx, nsy, nsz = ngx, ngy, ngz
        p[i, 0], p[i, 1], p[i, 2] = px, py, pz
        ng[i, 0], ng[i, 1], ng[i, 2] = ngx, ngy, ngz
        ns[i, 0], ns[i, 1], ns[i, 2] = nsx, nsy, nsz
        if valid:
            shape[i] = G[9][pr]
            bsdf[i] = G[7][pr]
            emitter[i] = G[8][pr]
    return p, ng, ns, shape, bsdf, emitter


@kernel
def k_emitter_sample(E, p, u_sel, u2):
    """``EmitterSet.sample`` for a batch (tests compare it with the numpy version)."""
    n = p.shape[0]
    wi = np.zeros((n, 3))
    dist = np.zeros(n)
    weight = np.zeros((n, 3))
    pdf = np.zeros(n)
    delta = np.zeros(n, np.bool_)
    q = np.zeros((n, 3))
    nq = np.zeros((n, 3))
    idx = np.zeros(n, np.int64)
    for i in range(n):
        r = emitter_sample1(E, p[i, 0], p[i, 1], p[i, 2], u_sel[i], u2[i, 0], u2[i, 1])
        wi[i, 0], wi[i, 1], wi[i, 2], dist[i] = r[0], r[1], r[2], r[3]
        weight[i, 0], weight[i, 1], weight[i, 2], pdf[i], delta[i] = r[4], r[5], r[6], r[7], r[8]
        q[i, 0], q[i, 1], q[i, 2] = r[9], r[10], r[11]
        nq[i, 0], nq[i, 1], nq[i, 2] = r[12], r[13], r[14]
        idx[i] = r[15]
    return wi, dist, weight, pdf, delta, q, nq, idx


@kernel
def k_nee_batch(E, B, p, ng, ns, bsdf_ids, wi, u_sel, u2, mis, active):
    """``shade_nee`` before visibility: contributions ``(n, 3)`` and the shadow rays of the live
    lanes ``(lanes, o32, d32, far32, count)``."""
    n = p.shape[0]
    smooth = B[3]
    L = np.zeros((n, 3))
    lanes = np.zeros(n, np.int64)
    so = np.zeros((n, 3), np.float32)
    sd = np.zeros((n, 3), np.float32)
    sf = np.zeros(n, np.float32)
    m = 0
    if E[0].shape[0] == 0:
        return L, lanes, so, sd, sf, m
    for i in range(n):
        b = bsdf_ids[i]
        if not (active[i] and smooth[b]):
            continue
        c0, c1, c2, live, ox, oy, oz, lx, ly, lz, far = nee1(
            E, B, b, p[i, 0], p[i, 1], p[i, 2], ng[i, 0], ng[i, 1], ng[i, 2], ns[i, 0], ns[i, 1], ns[i, 2],
            wi[i, 0], wi[i, 1], wi[i, 2], u_sel[i], u2[i, 0], u2[i, 1], mis)
        L[i, 0], L[i, 1], L[i, 2] = c0, c1, c2
        if live:
            lanes[m] = i
            so[m, 0], so[m, 1], so[m, 2] = ox, oy, oz
            sd[m, 0], sd[m, 1], sd[m, 2] = lx, ly, lz
            sf[m] = far
            m += 1
    return L, lanes, so, sd, sf, m


@kernel
def k_sample_world(B, bsdf_ids, ns, wi, u1, u2):
    """``sample_bsdf_world``: ``(wo_world, weight, pdf, eta, delta, valid)``."""
    types, P, T = B[0], B[1], B[2]
    n = bsdf_ids.shape[0]
    wo = np.zeros((n, 3))
    weight = np.zeros((n, 3))
    pdf = np.zeros(n)
    eta = np.ones(n)
    delta = np.zeros(n, np.bool_)
    valid = np.zeros(n, np.bool_)
    for i in range(n):
        nx, ny, nz = ns[i, 0], ns[i, 1], ns[i, 2]
        sx, sy, sz, tx, ty, tz = build_frame1(nx, ny, nz)
        ax, ay, az = to_local1(wi[i, 0], wi[i, 1], wi[i, 2], sx, sy, sz, tx, ty, tz, nx, ny, nz)
        r = bsdf_sample(types, P, T, bsdf_ids[i], ax, ay, az, u1[i], u2[i, 0], u2[i, 1])
        wx, wy, wz = to_world1(r[0], r[1], r[2], sx, sy, sz, tx, ty, tz, nx, ny, nz)
        wo[i, 0], wo[i, 1], wo[i, 2] = wx, wy, wz
        weight[i, 0], weight[i, 1], weight[i, 2] = r[3], r[4], r[5]
        pdf[i], eta[i], delta[i], valid[i] = r[6], r[7], r[8], r[9]
    return wo, weight, pdf, eta, delta, valid


@kernel
def k_eval_world(B, bsdf_ids, ns, wi, wo):
    """``eval_bsdf_world``: ``(f·|cos θo| (n, 3), pdf (n,))`` for world-space direction pairs."""
    types, P, T, smooth = B[0], B[1], B[2], B[3]
    n = bsdf_ids.shape[0]
    f = np.zeros((n, 3))
    pdf = np.zeros(n)
    for i in range(n):
        b = bsdf_ids[i]
        if not smooth[b]:
            continue
        nx, ny, nz = ns[i, 0], ns[i, 1], ns[i, 2]
        sx, sy, sz, tx, ty, tz = build_frame1(nx, ny, nz)
        ax, ay, az = to_local1(wi[i, 0], wi[i, 1], wi[i, 2], sx, sy, sz, tx, ty, tz, nx, ny, nz)
        bx, by, bz = to_local1(wo[i, 0], wo[i, 1], wo[i, 2], sx, sy, sz, tx, ty, tz, nx, ny, nz)
        f0, f1, f2, p = bsdf_eval_pdf(types, P, T, b, ax, ay, az, bx, by, bz)
        f[i, 0], f[i, 1], f[i, 2], pdf[i] = f0, f1, f2, p
    return f, pdf
