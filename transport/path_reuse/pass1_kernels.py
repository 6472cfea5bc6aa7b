"""Compiled pass 1 of path reuse (:func:`transport.path_reuse.pass1.trace_reuse_pass`): the per-lane
work between Embree calls, on the path tracer's building blocks (``transport.kernels_pt``).

One block of pixels goes through five kernels, with Embree called between them from Python:

1. :func:`k_prefix` per bounce of the camera prefix: emission seen along it (full weight), the
   first smooth vertex ``x`` (the record), or a delta bounce (BSDF sampling, Russian roulette as
   Mitsuba) that continues the prefix;
2. :func:`k_at_x` at every ``x``: next-event estimation without MIS (the shadow rays; their
   unoccluded contributions are added by ``kernels_pt.k_shadow_add``) and the continuation sample
   ``ω_i`` with its ray to ``z``;
3. :func:`k_at_z` at the first suffix vertex ``z``: the record's ``z`` fields, the next-event sample
   kept apart from ``z``'s BSDF (``nee_wo``, ``nee_w`` before visibility, its shadow ray), BSDF
   sampling and Russian roulette, and the rays that continue the suffix (traced by
   ``transport.integrator.trace_paths``);
4. :func:`k_occluded_zero` clears ``nee_w`` of the occluded next-event samples at ``z``;
5. :func:`k_finish` turns the suffix radiance into ``cont_L`` and ``L̂``.

Uniforms come from the path tracer's counter-based stream (``sampling_kernels.lane_key``/``uniform1``)
keyed by (block seed, lane = the pixel's row in its block, vertex depth + 1, dimension): dimensions
0–2 for emitter sampling, 3–5 for BSDF sampling and 6 for Russian roulette, as ``k_bounce``; the
prefix uses depth ``k + 1`` at its ``k``-th vertex, ``x`` depth ``d_x + 1`` and ``z`` depth ``d_x + 2``.
The suffix beyond ``z`` has its own stream (a second seed), so no two vertices of the block share
numbers. tests/reuse_reference.py is the numpy implementation with the same numbers, compared
record by record in tests/test_path_reuse.py.
"""
from __future__ import annotations

import math

import numpy as np

from ..jit import kernel
from ..bsdf_kernels import bsdf_eval, bsdf_eval_pdf, bsdf_sample
from ..kernels_pt import (E_ENVMAP, continue_path1, emitter_sample1, envmap_radiance1, nee1, power_heuristic1,
                          push_shadow1, shadow_ray1, spawn1, surface1)
from ..sampling_kernels import build_frame1, lane_key, npmax, npmin, to_local1, to_world1, uniform1
from ..textures import hit_texture1

__all__ = ["k_prefix", "k_at_x", "k_at_z", "k_occluded_zero", "k_finish"]


@kernel(inline="always")
def environment_radiance1(E, env, dx, dy, dz):
    """Radiance arriving from the environment emitter ``env`` along the world direction ``d``
    (``EmitterSet.eval_environment``, one lane): a constant's radiance, or the envmap's lookup."""
    em_type, em_rad, tri_off, tv0, te2, tn = E[0], E[3], E[6], E[9], E[11], E[12]
    r0, r1, r2 = em_rad[env, 0], em_rad[env, 1], em_rad[env, 2]
    if em_type[env] == E_ENVMAP:
        return envmap_radiance1(tv0, te2, tn, tri_off[env], dx, dy, dz, r0, r1, r2)
    return r0, r1, r2


@kernel(_nrt=False)
def k_prefix(G, E, B, X, n, prim, hu, hv, seed, depth, rr_depth, count_emission, cont, cam_o,
             lane, d, o64, beta, eta, plen, o32, d32, R, eta_x):
    """One bounce of the camera prefix for rays ``0..n-1`` after Embree's closest hits (``depth``:
    bounces before this hit). Emission at the hit and of the environment on a miss is added to
    ``R.L_pre`` with full weight (camera ray or after a delta bounce); a hit on a smooth BSDF where
    one more vertex is allowed (``cont``) becomes the record's ``x`` (its texture factor, ``X`` as
    ``transport.textures.pack_scene_textures``, folded into ``alpha``); a purely delta vertex samples
    its BSDF and, after Russian roulette, is compacted in place into the next rays (``lane, d, o64,
    beta, eta, plen`` and ``o32, d32`` for Embree). ``R``: the record arrays ``(valid, x, n_s, n_g,
    wo, bsdf, depth, path_len, alpha, L_pre)``. Returns ``(n_next, n_invalid)``."""
    v0, e1, e2, fn, vn, faces, smooth_n, prim_bsdf, prim_em, _prim_shape = G
    em_rad, env = E[3], int(E[13][0])
    types, P, T, smooth = B
    valid, x, n_s, n_g, wo, bsdf, xdepth, path_len, alpha, L_pre = R
    n_next = 0
    n_bad = 0
    for i in range(n):
        ln = lane[i]
        pr = prim[i]
        dx, dy, dz = d[i, 0], d[i, 1], d[i, 2]
        b0, b1, b2 = beta[i, 0], beta[i, 1], beta[i, 2]
        if pr < 0:
            if count_emission and env >= 0:
                r0, r1, r2 = environment_radiance1(E, env, dx, dy, dz)
                L_pre[ln, 0] += b0 * r0
                L_pre[ln, 1] += b1 * r1
                L_pre[ln, 2] += b2 * r2
            continue
        px, py, pz, ngx, ngy, ngz, nsx, nsy, nsz = surface1(v0, e1, e2, fn, vn, faces, smooth_n, pr,
                                                            np.float64(hu[i]), np.float64(hv[i]))
        if depth == 0:
            ox, oy, oz = cam_o[0], cam_o[1], cam_o[2]
        else:
            ox, oy, oz = o64[i, 0], o64[i, 1], o64[i, 2]
        sx_, sy_, sz_ = px - ox, py - oy, pz - oz
        pl = plen[i] + math.sqrt(sx_ * sx_ + sy_ * sy_ + sz_ * sz_)
        em = prim_em[pr]
        if count_emission and em >= 0 and (-dx) * nsx + (-dy) * nsy + (-dz) * nsz > 0:
            L_pre[ln, 0] += b0 * em_rad[em, 0]
            L_pre[ln, 1] += b1 * em_rad[em, 1]
            L_pre[ln, 2] += b2 * em_rad[em, 2]
        if not cont:
            continue
        b = prim_bsdf[pr]
        # A texture scales everything leaving the vertex (its BSDF is packed with colour 1).
        a0, a1, a2 = hit_texture1(X, faces, b, pr, np.float64(hu[i]), np.float64(hv[i]))
        b0, b1, b2 = b0 * a0, b1 * a1, b2 * a2
        if smooth[b]:
            valid[ln] = True
            x[ln, 0], x[ln, 1], x[ln, 2] = px, py, pz
            n_s[ln, 0], n_s[ln, 1], n_s[ln, 2] = nsx, nsy, nsz
            n_g[ln, 0], n_g[ln, 1], n_g[ln, 2] = ngx, ngy, ngz
            wo[ln, 0], wo[ln, 1], wo[ln, 2] = -dx, -dy, -dz
            bsdf[ln] = b
            xdepth[ln] = depth
            path_len[ln] = pl
            alpha[ln, 0], alpha[ln, 1], alpha[ln, 2] = b0, b1, b2
            eta_x[ln] = eta[i]
            continue
        # A purely delta vertex: bounce on (Russian roulette as Mitsuba, depth after the bounce).
        sx, sy, sz, tx, ty, tz = build_frame1(nsx, nsy, nsz)
        key = lane_key(seed, ln, depth + 1)
        (dx, dy, dz, b0, b1, b2, e, _pdf, _delta, keep, bad) = continue_path1(
            types, P, T, b, -dx, -dy, -dz, sx, sy, sz, tx, ty, tz, nsx, nsy, nsz, key, b0, b1, b2, eta[i],
            depth + 1, rr_depth)
        if bad:
            n_bad += 1
        if not keep:
            continue
        j = n_next
        lane[j] = ln
        d[j, 0], d[j, 1], d[j, 2] = dx, dy, dz
        qx, qy, qz = spawn1(px, py, pz, ngx, ngy, ngz, dx, dy, dz)
        o64[j, 0], o64[j, 1], o64[j, 2] = qx, qy, qz
        o32[j, 0], o32[j, 1], o32[j, 2] = qx, qy, qz
        d32[j, 0], d32[j, 1], d32[j, 2] = dx, dy, dz
        beta[j, 0], beta[j, 1], beta[j, 2] = b0, b1, b2
        eta[j] = e
        plen[j] = pl
        n_next += 1
    return n_next, n_bad


@kernel(_nrt=False)
def k_at_x(E, B, n, seed, R, eta_x, so32, sd32, sfar, slane, sc, zlane, zo32, zd32, beta_z, eta_z):
    """At every record's ``x`` (``R.valid``): NEE with full weight (shadow rays with their lane and
    contribution ``slane, sc``) and the continuation sample ``(wi, pdf_wi, wi_delta, f_wi)`` with the
    ray towards ``z`` (``zlane, zo32, zd32`` and the throughput ``beta_z, eta_z`` after it). ``R``:
    ``(valid, x, n_s, n_g, wo, bsdf, depth, alpha, wi, pdf_wi, wi_delta, f_wi)``. Returns
    ``(n_shadow, n_z)``."""
    em_type = E[0]
    types, P, T, smooth = B
    valid, x, n_s, n_g, wo, bsdf, xdepth, alpha, wi, pdf_wi, wi_delta, f_wi = R
    do_nee = em_type.shape[0] > 0
    n_sh = 0
    n_z = 0
    for ln in range(n):
        if not valid[ln]:
            continue
        b = bsdf[ln]
        px, py, pz = x[ln, 0], x[ln, 1], x[ln, 2]
        ngx, ngy, ngz = n_g[ln, 0], n_g[ln, 1], n_g[ln, 2]
        nsx, nsy, nsz = n_s[ln, 0], n_s[ln, 1], n_s[ln, 2]
        wix, wiy, wiz = wo[ln, 0], wo[ln, 1], wo[ln, 2]
        sx, sy, sz, tx, ty, tz = build_frame1(nsx, nsy, nsz)
        key = lane_key(seed, ln, xdepth[ln] + 1)
        if do_nee:
            c0, c1, c2, live, ox, oy, oz, lx, ly, lz, far = nee1(
                E, B, b, px, py, pz, ngx, ngy, ngz, nsx, nsy, nsz, sx, sy, sz, tx, ty, tz, wix, wiy, wiz,
                uniform1(key, 0), uniform1(key, 1), uniform1(key, 2), False, True)
            if live:
                n_sh = push_shadow1(n_sh, so32, sd32, sfar, slane, sc, ox, oy, oz, lx, ly, lz, far, ln, c0, c1, c2)
        # Continuation (no Russian roulette here: every prefix yields its suffix).
        ax, ay, az = to_local1(wix, wiy, wiz, sx, sy, sz, tx, ty, tz, nsx, nsy, nsz)
        (wox, woy, woz, w0, w1, w2, pdf, bs_eta, bs_delta,
         ok) = bsdf_sample(types, P, T, b, ax, ay, az, uniform1(key, 3), uniform1(key, 4), uniform1(key, 5))
        ok = (ok and pdf > 0 and math.isfinite(w0) and math.isfinite(w1) and math.isfinite(w2)
              and (w0 > 0 or w1 > 0 or w2 > 0))
        if not ok:
            continue
        dx, dy, dz = to_world1(wox, woy, woz, sx, sy, sz, tx, ty, tz, nsx, nsy, nsz)
        wi[ln, 0], wi[ln, 1], wi[ln, 2] = dx, dy, dz
        pdf_wi[ln] = pdf
        wi_delta[ln] = bs_delta
        f_wi[ln, 0], f_wi[ln, 1], f_wi[ln, 2] = w0 * pdf, w1 * pdf, w2 * pdf
        zlane[n_z] = ln
        ox, oy, oz = spawn1(px, py, pz, ngx, ngy, ngz, dx, dy, dz)
        zo32[n_z, 0], zo32[n_z, 1], zo32[n_z, 2] = ox, oy, oz
        zd32[n_z, 0], zd32[n_z, 1], zd32[n_z, 2] = dx, dy, dz
        beta_z[n_z, 0], beta_z[n_z, 1], beta_z[n_z, 2] = alpha[ln, 0] * w0, alpha[ln, 1] * w1, alpha[ln, 2] * w2
        eta_z[n_z] = eta_x[ln] * bs_eta
        n_z += 1
    return n_sh, n_z


@kernel(_nrt=False)
def k_at_z(G, E, B, X, delta_of, m, prim, hu, hv, seed, max_depth, rr_depth, zlane, beta_z, eta_z, R, S,
           so32, sd32, sfar, slane, co32, cd32, c_d, c_lane, c_beta, c_eta, c_prev_p, c_prev_pdf, c_prev_delta,
           c_depth):
    """At the first suffix vertex ``z`` of each continuation ray ``0..m-1`` (closest hits ``prim, hu,
    hv``): the record's ``t`` and ``z`` fields; where one more vertex is allowed, the next-event
    sample kept apart from ``z``'s BSDF (``nee_wo``; ``nee_w = L_e G / p × w_MIS`` before visibility,
    with its shadow ray ``so32, sd32, sfar, slane``), BSDF sampling and Russian roulette (``cont_wo``
    and, per pixel, ``S = (go, w2, inv, rr, tex)``: whether the suffix was continued here, the BSDF
    weight, ``1/(pdf·q)`` and ``1/q`` of survivors, and ``z``'s texture factor), and the surviving
    rays (``c_*``; grey throughput ``max(β)/q`` as the numpy pass did, divided out again by
    :func:`k_finish`). Where ``x``'s
    sample took a delta lobe, which NEE at ``x`` cannot sample, the emission seen at ``z`` (or the
    environment on a miss) goes to ``L_pre`` with full weight. ``R``: ``(x, depth, wi, t, z_hit, z,
    z_ns, z_ng, z_bsdf, z_delta, nee_wo, nee_w, cont_wo, wi_delta, L_pre)``. Returns ``(n_shadow,
    n_continued, n_invalid)``. The texture factor at ``z`` (``X``) scales ``z``'s outgoing terms:
    ``nee_w``, the BSDF weight (so Russian roulette sees the path tracer's throughput) and, in
    :func:`k_finish`, ``cont_L``."""
    v0, e1, e2, fn, vn, faces, smooth_n, prim_bsdf, prim_em, _prim_shape = G
    em_type, sel_pmf, sel_cdf, em_rad, em_pos, em_area, tri_off, tri_cdf, tri_area, tv0, te1, te2, tn, _env = E
    types, P, T, smooth = B
    x, xdepth, wi, t, z_hit, z, z_ns, z_ng, z_bsdf, z_delta, nee_wo, nee_w, cont_wo, wi_delta, L_pre = R
    go, w2s, inv, rr, tex = S
    env = int(_env[0])
    do_nee = em_type.shape[0] > 0
    n_sh = 0
    n_c = 0
    n_bad = 0
    for i in range(m):
        pr = prim[i]
        ln = zlane[i]
        if pr < 0:
            if wi_delta[ln] and env >= 0:
                r0, r1, r2 = environment_radiance1(E, env, wi[ln, 0], wi[ln, 1], wi[ln, 2])
                L_pre[ln, 0] += beta_z[i, 0] * r0
                L_pre[ln, 1] += beta_z[i, 1] * r1
                L_pre[ln, 2] += beta_z[i, 2] * r2
            continue
        px, py, pz, ngx, ngy, ngz, nsx, nsy, nsz = surface1(v0, e1, e2, fn, vn, faces, smooth_n, pr,
                                                            np.float64(hu[i]), np.float64(hv[i]))
        em = prim_em[pr]
        if wi_delta[ln] and em >= 0 and -(wi[ln, 0] * nsx + wi[ln, 1] * nsy + wi[ln, 2] * nsz) > 0:
            for c in range(3):
                L_pre[ln, c] += beta_z[i, c] * em_rad[em, c]
        qx, qy, qz = px - x[ln, 0], py - x[ln, 1], pz - x[ln, 2]
        t[ln] = math.sqrt(qx * qx + qy * qy + qz * qz)
        bz = prim_bsdf[pr]
        z_hit[ln] = True
        z[ln, 0], z[ln, 1], z[ln, 2] = px, py, pz
        z_ns[ln, 0], z_ns[ln, 1], z_ns[ln, 2] = nsx, nsy, nsz
        z_ng[ln, 0], z_ng[ln, 1], z_ng[ln, 2] = ngx, ngy, ngz
        z_bsdf[ln] = bz
        z_delta[ln] = delta_of[bz]
        depth_after = xdepth[ln] + 2
        if not depth_after < max_depth:
            continue
        go[ln] = True
        a0, a1, a2 = hit_texture1(X, faces, bz, pr, np.float64(hu[i]), np.float64(hv[i]))
        tex[ln, 0], tex[ln, 1], tex[ln, 2] = a0, a1, a2
        wix, wiy, wiz = -wi[ln, 0], -wi[ln, 1], -wi[ln, 2]
        sx, sy, sz, tx, ty, tz = build_frame1(nsx, nsy, nsz)
        ax, ay, az = to_local1(wix, wiy, wiz, sx, sy, sz, tx, ty, tz, nsx, nsy, nsz)
        key = lane_key(seed, ln, depth_after)
        # ----- Emitter sampling at z, kept apart from z's BSDF value -----
        if do_nee and smooth[bz]:
            (lx, ly, lz, dist, e0, e1_, e2_, pdf_e, e_delta, sqx, sqy, sqz, nqx, nqy, nqz,
             _em) = emitter_sample1(em_type, sel_pmf, sel_cdf, em_rad, em_pos, em_area, tri_off, tri_cdf, tri_area,
                                    tv0, te1, te2, tn, px, py, pz, uniform1(key, 0), uniform1(key, 1),
                                    uniform1(key, 2))
            bx, by, bz_ = to_local1(lx, ly, lz, sx, sy, sz, tx, ty, tz, nsx, nsy, nsz)
            f0, f1, f2, pdf_b = bsdf_eval_pdf(types, P, T, bz, ax, ay, az, bx, by, bz_)
            w = 1.0 if e_delta else power_heuristic1(pdf_e, pdf_b)
            e0, e1_, e2_ = e0 * w * a0, e1_ * w * a1, e2_ * w * a2
            nee_wo[ln, 0], nee_wo[ln, 1], nee_wo[ln, 2] = lx, ly, lz
            if f0 * e0 != 0 or f1 * e1_ != 0 or f2 * e2_ != 0:
                nee_w[ln, 0], nee_w[ln, 1], nee_w[ln, 2] = e0, e1_, e2_
                ox, oy, oz, rx, ry, rz, far = shadow_ray1(px, py, pz, ngx, ngy, ngz, lx, ly, lz, dist, sqx, sqy, sqz,
                                                          nqx, nqy, nqz, True)
                so32[n_sh, 0], so32[n_sh, 1], so32[n_sh, 2] = ox, oy, oz
                sd32[n_sh, 0], sd32[n_sh, 1], sd32[n_sh, 2] = rx, ry, rz
                sfar[n_sh] = far
                slane[n_sh] = ln
                n_sh += 1
        # ----- BSDF sampling at z and Russian roulette as Mitsuba -----
        (wox, woy, woz, w0, w1, w2, pdf2, eta2, delta2,
         ok) = bsdf_sample(types, P, T, bz, ax, ay, az, uniform1(key, 3), uniform1(key, 4), uniform1(key, 5))
        w0, w1, w2 = w0 * a0, w1 * a1, w2 * a2
        w2s[ln, 0], w2s[ln, 1], w2s[ln, 2] = w0, w1, w2
        f0, f1, f2 = beta_z[i, 0] * w0, beta_z[i, 1] * w1, beta_z[i, 2] * w2
        e_full = eta_z[i] * eta2
        b_max = npmax(npmax(f0, f1), f2)
        q = npmin(b_max * e_full * e_full, 0.95) if depth_after >= rr_depth else 1.0
        finite = math.isfinite(w0) and math.isfinite(w1) and math.isfinite(w2)
        if not finite:
            n_bad += 1
        if not (uniform1(key, 6) < q and ok and pdf2 > 0 and b_max > 0 and finite):
            continue
        dx, dy, dz = to_world1(wox, woy, woz, sx, sy, sz, tx, ty, tz, nsx, nsy, nsz)
        cont_wo[ln, 0], cont_wo[ln, 1], cont_wo[ln, 2] = dx, dy, dz
        inv[ln] = 1.0 / (pdf2 * q)
        rr[ln] = 1.0 / q
        j = n_c
        c_lane[j] = ln
        ox, oy, oz = spawn1(px, py, pz, ngx, ngy, ngz, dx, dy, dz)
        co32[j, 0], co32[j, 1], co32[j, 2] = ox, oy, oz
        cd32[j, 0], cd32[j, 1], cd32[j, 2] = dx, dy, dz
        c_d[j, 0], c_d[j, 1], c_d[j, 2] = dx, dy, dz
        g = b_max / q
        c_beta[j, 0] = c_beta[j, 1] = c_beta[j, 2] = g
        c_eta[j] = e_full
        c_prev_p[j, 0], c_prev_p[j, 1], c_prev_p[j, 2] = px, py, pz
        c_prev_pdf[j] = pdf2
        c_prev_delta[j] = delta2
        c_depth[j] = depth_after
        n_c += 1
    return n_sh, n_c, n_bad


@kernel(_nrt=False)
def k_occluded_zero(nee_w, n, occ, slane):
    """Zero the next-event weights whose shadow ray was occluded (``occ >= 0``)."""
    for j in range(n):
        if occ[j] >= 0:
            ln = slane[j]
            nee_w[ln, 0] = 0.0
            nee_w[ln, 1] = 0.0
            nee_w[ln, 2] = 0.0


@kernel(_nrt=False)
def k_finish(B, n, R, S, L_cont):
    """``cont_L = L_cont / (pdf_2 q)`` (``L_cont``: radiance arriving at ``z`` along ``ω_2``, per
    pixel) and ``L̂``: through the re-evaluation formula ``f_z(ω_zx, nee_wo) nee_w + f_z(ω_zx, ω_2)
    cont_L`` where ``z`` is smooth (so that pass 2 reusing the suffix for its own prefix gets the same
    value), directly ``f_z(ω_zx, nee_wo) nee_w + w_2 L_cont / q`` where ``z`` has a delta lobe. ``R``:
    ``(wi, z_ns, z_bsdf, z_delta, nee_wo, nee_w, cont_wo, cont_L, L_hat)``, ``S`` as in :func:`k_at_z`
    (``cont_L`` carries ``z``'s texture factor, as ``nee_w`` does)."""
    types, P, T, smooth = B
    wi, z_ns, z_bsdf, z_delta, nee_wo, nee_w, cont_wo, cont_L, L_hat = R
    go, w2s, inv, rr, tex = S
    for ln in range(n):
        if not go[ln]:
            continue
        c0, c1, c2 = (L_cont[ln, 0] * inv[ln] * tex[ln, 0], L_cont[ln, 1] * inv[ln] * tex[ln, 1],
                      L_cont[ln, 2] * inv[ln] * tex[ln, 2])
        cont_L[ln, 0], cont_L[ln, 1], cont_L[ln, 2] = c0, c1, c2
        b = z_bsdf[ln]
        nsx, nsy, nsz = z_ns[ln, 0], z_ns[ln, 1], z_ns[ln, 2]
        sx, sy, sz, tx, ty, tz = build_frame1(nsx, nsy, nsz)
        ax, ay, az = to_local1(-wi[ln, 0], -wi[ln, 1], -wi[ln, 2], sx, sy, sz, tx, ty, tz, nsx, nsy, nsz)
        f0 = f1 = f2 = 0.0
        if smooth[b]:
            bx, by, bz = to_local1(nee_wo[ln, 0], nee_wo[ln, 1], nee_wo[ln, 2], sx, sy, sz, tx, ty, tz, nsx, nsy, nsz)
            f0, f1, f2 = bsdf_eval(types, P, T, b, ax, ay, az, bx, by, bz)
        h0, h1, h2 = f0 * nee_w[ln, 0], f1 * nee_w[ln, 1], f2 * nee_w[ln, 2]
        if not z_delta[ln]:
            bx, by, bz = to_local1(cont_wo[ln, 0], cont_wo[ln, 1], cont_wo[ln, 2], sx, sy, sz, tx, ty, tz,
                                   nsx, nsy, nsz)
            g0, g1, g2 = bsdf_eval(types, P, T, b, ax, ay, az, bx, by, bz)
            L_hat[ln, 0], L_hat[ln, 1], L_hat[ln, 2] = h0 + g0 * c0, h1 + g1 * c1, h2 + g2 * c2
        else:
            r = rr[ln]
            L_hat[ln, 0] = h0 + w2s[ln, 0] * L_cont[ln, 0] * r
            L_hat[ln, 1] = h1 + w2s[ln, 1] * L_cont[ln, 1] * r
            L_hat[ln, 2] = h2 + w2s[ln, 2] * L_cont[ln, 2] * r
