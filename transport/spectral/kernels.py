"""Compiled (numba) path loop of the spectral path tracer, homogeneous media included.

Per bounce, Python only calls Embree between kernel calls (as :mod:`transport.kernels_pt`):

* with media, :func:`transport.spectral.media_kernels.k_free_flight` first — free flights under
  λ_0 against the closest hits, β and ``r_j`` (chromatic σt) updated, then the method's weight;
* :func:`k_spectral_bounce` — per lane after a closest hit: the surface interaction, emission with
  MIS (area emitters; escaped paths: the constant environment or the envmap), then at surfaces
  NEE (:mod:`transport.spectral.emitter_kernels`: area, point, spot, directional and environment
  lights sampled as :mod:`transport.kernels_pt` does, with their spectra and the spectral BSDF at
  every carried wavelength, the power heuristic under λ_0), BSDF sampling under λ_0 with ``f``
  and ``pdf`` at every wavelength (a dispersive refraction zeroes the wavelengths whose index
  differs: the pdf ratios ``r_j``),
  null crossings (into the medium behind them), medium vertices (NEE through the phase function,
  HG sampling), Russian roulette and the next rays;
* :func:`k_spectral_shadow_add` — adds the unoccluded NEE contributions; with media, NEE segments
  are stepped through media and null boundaries instead
  (:mod:`transport.spectral.media_kernels`).

The method's spectral weight ``W = weight(plam, r)`` is its own compiled kernel
(``weight_into(plam, lane, r, W, n)`` in ``estimators.spectral`` / ``baselines.spectral``), called
between kernels where ``r`` changed; numba cannot cache a kernel that takes a function argument,
so the weight is not inlined.

The kernels follow :mod:`transport.spectral.tracer` operation by operation and take the same
uniforms (per path segment, keyed by the path's index: :func:`uniforms_into`, drawn in the kernel
where a vertex uses them), and keep the same lane order (null crossings, medium vertices, then
surface vertices), so both give the same image to rounding (tests/test_spectral.py and
tests/test_spectral_media_compiled.py compare them). Spectra enter as tables evaluated once per
block at the block's wavelengths (:func:`transport.spectral.bsdf_kernels.block_spectra`,
:func:`transport.spectral.emitter_kernels.emission_table`, the media's σt and σs); the BSDFs and
emitters are in :mod:`transport.spectral.bsdf_kernels` and :mod:`transport.spectral.emitter_kernels`.
"""
from __future__ import annotations

import math

import numpy as np

from ..jit import kernel
from ..kernels_pt import hit_emitter_pdf1, power_heuristic1, push_ray1, spawn1, surface1
from ..sampling_kernels import build_frame1, lane_key, npmax, npmin, to_local1, to_world1, uniform1
from .bsdf_kernels import _reflectance_row, bsdf_sample_spectral1
from .emitter_kernels import add_emission1, emitter_sample_spectral1, environment_emission1, nee_spectral1
from .media_kernels import hg_phase1, medium_nee1, record_shadow1, sample_hg1, target_medium1
from .spectrum_kernels import uniforms_into

__all__ = ["k_spectral_bounce", "k_spectral_shadow_add"]

# ---- The path loop ------------------------------------------------------------------------------

@kernel(inline="always")
def _copy_state(A, N, i, j, C, Cr):
    """Copy path ``i`` of state ``A`` to slot ``j`` of ``N`` (a null crossing: nothing changes but
    the ray's origin and, across a medium boundary, the medium)."""
    lane, beta, r, eta, depth, d, p_prev, pdf_prev, delta_prev, W, _lam, _o, med = A
    lane2, beta2, r2, eta2, depth2, d2_, p_prev2, pdf_prev2, delta_prev2, W2, _lam2, _o2, med2 = N
    lane2[j] = lane[i]
    for c in range(C):
        beta2[j, c] = beta[i, c]
        W2[j, c] = W[i, c]
    for c in range(Cr):
        r2[j, c] = r[i, c]
    eta2[j] = eta[i]
    depth2[j] = depth[i]
    for k in range(3):
        d2_[j, k] = d[i, k]
        p_prev2[j, k] = p_prev[i, k]
    pdf_prev2[j] = pdf_prev[i]
    delta_prev2[j] = delta_prev[i]
    med2[j] = med[i]


@kernel(inline="always")
def _beta_max_finite(beta, i, C):
    """``(max_c β[i, c], all finite)`` (NaN propagates into the maximum, as ``np.max``)."""
    bm = beta[i, 0]
    fin = True
    for c in range(C):
        bm = npmax(bm, beta[i, c])
        fin = fin and math.isfinite(beta[i, c])
    return bm, fin


@kernel(inline="always")
def _scatter_spectral1(B, SPEC, rf, A, N, i, j, ln, px, py, pz, ngx, ngy, ngz, nsx, nsy, nsz, frame, ax, ay, az,
                       b, u, rr_depth, track_r, o32, d32, fs, ps):
    """BSDF sampling under λ_0 at a surface vertex, the pdf ratios, Russian roulette (Mitsuba:
    after depth += 1, from ``depth >= rr_depth`` on) and, for a survivor, its state in slot ``j``
    of ``N`` and its next ray. Returns ``(kept, invalid)``."""
    beta, r, eta, depth, W, lam = A[1], A[2], A[3], A[4], A[9], A[10]
    lane2, beta2, r2, eta2, depth2, d2_, p_prev2, pdf_prev2, delta_prev2, W2 = N[:10]
    sx, sy, sz, tx, ty, tz = frame
    C = beta.shape[1]
    wox, woy, woz, bs_delta, valid, bs_eta = bsdf_sample_spectral1(B, SPEC, rf, b, ln, lam, ax, ay, az, u[0, 3],
                                                                   u[0, 4], u[0, 5], fs, ps, 0)
    wx, wy, wz = to_world1(wox, woy, woz, sx, sy, sz, tx, ty, tz, nsx, nsy, nsz)
    pdf0 = ps[0, 0]
    safe0 = pdf0 if pdf0 > 0 else 1.0
    new_depth = depth[i] + 1
    e_new = eta[i] * bs_eta
    bm = 0.0
    for c in range(C):
        bv = beta[i, c] * (fs[0, c] / safe0) if valid else 0.0
        fs[0, c] = bv
        bm = bv if c == 0 else npmax(bm, bv)
    rr_on = new_depth >= rr_depth
    survive = True
    q = 1.0
    if rr_on:
        q = npmin(bm * e_new * e_new, 0.95)
        survive = u[0, 6] < q
    fin = True
    for c in range(C):
        bv = fs[0, c] / (q if q > 0 else 1.0) if (rr_on and survive) else fs[0, c]
        beta2[j, c] = bv
        fin = fin and math.isfinite(bv)
    if not fin:
        return False, True
    if not (survive and bm > 0):
        return False, False
    if track_r:
        for c in range(r.shape[1]):
            r2[j, c] = r[i, c] * (ps[0, c] / safe0) if valid else 0.0
    else:
        r2[j, 0] = r[i, 0]
    for c in range(C):
        W2[j, c] = W[i, c]
    lane2[j] = ln
    eta2[j] = e_new
    depth2[j] = new_depth
    push_ray1(j, d2_, o32, d32, p_prev2, pdf_prev2, delta_prev2, px, py, pz, ngx, ngy, ngz, wx, wy, wz, pdf0,
              bs_delta)
    return True, False


@kernel(inline="always")
def _roulette_kept(beta, i, C, e, new_depth, rr_depth, u6):
    """Russian roulette of a vertex that leaves β as it is (a medium vertex: phase sampling's
    f/p = 1 at every wavelength), as the numpy tracer's ``_roulette_and_compact``:
    ``(kept, invalid, divisor of β)``."""
    bm, _ = _beta_max_finite(beta, i, C)
    div = 1.0
    survive = True
    if new_depth >= rr_depth:
        q = npmin(bm * e * e, 0.95)
        survive = u6 < q
        if survive:
            div = q if q > 0 else 1.0
    for c in range(C):
        if not math.isfinite(beta[i, c] / div):
            return False, True, div
    return survive and bm > 0, False, div


@kernel(inline="always")
def _front_counts(prim_bsdf, null, A, t_scatter, n, prim, seed, segment, max_depth, rr_depth, has_media):
    """Surviving null crossings and medium vertices of this bounce, which the numpy tracer's part
    order puts first (null crossings, medium vertices, then surface vertices)."""
    lane, beta, eta, depth = A[0], A[1], A[3], A[4]
    C = beta.shape[1]
    any_null = False
    for q in range(null.shape[0]):
        any_null = any_null or null[q]
    n_null = 0
    n_med = 0
    if not (any_null or has_media):
        return 0, 0
    for i in range(n):
        if has_media and t_scatter[i] >= 0:
            if depth[i] + 1 < max_depth:
                kept, _bad, _div = _roulette_kept(beta, i, C, eta[i], depth[i] + 1, rr_depth,
                                                  uniform1(lane_key(seed, lane[i], segment), 6))
                if kept:
                    n_med += 1
        elif prim[i] >= 0 and null[prim_bsdf[prim[i]]]:
            bm, fin = _beta_max_finite(beta, i, C)
            if bm > 0 and fin:
                n_null += 1
    return n_null, n_med


@kernel(inline="always")
def _medium_vertex1(E, LE, M, A, N, i, j, ln, seed, segment, rr_depth, ne, o32, d32, sh, n_sh, le, u):
    """A medium vertex of path ``i`` at its free-flight distance: NEE through the phase function
    (uniforms 0-2), phase sampling around the path's direction (3-4) and Russian roulette (6);
    a survivor goes to slot ``j`` of ``N`` with its next ray. Returns ``(kept, invalid, n_sh)``."""
    _MT, MED, t_scatter, R = M
    beta, r, eta, depth, d, W, o, med = A[1], A[2], A[3], A[4], A[5], A[9], A[11], A[12]
    lane2, beta2, r2, eta2, depth2, d2_, p_prev2, pdf_prev2, delta_prev2, W2, _lam2, o2, med2 = N
    C = beta.shape[1]
    mid = med[i]
    t = t_scatter[i]
    dx, dy, dz = d[i, 0], d[i, 1], d[i, 2]
    xx, xy, xz = o[i, 0] + t * dx, o[i, 1] + t * dy, o[i, 2] + t * dz
    uniforms_into(u, 0, seed, ln, segment, 7)
    if ne > 0:
        n_sh = medium_nee1(E, LE, MED, A, i, ln, mid, xx, xy, xz, u, sh, R, n_sh, le)
    g = MED[2][mid]
    wx, wy, wz = sample_hg1(dx, dy, dz, g, u[0, 3], u[0, 4])
    pdf_ph = hg_phase1(dx * wx + dy * wy + dz * wz, g)
    kept, bad, div = _roulette_kept(beta, i, C, eta[i], depth[i] + 1, rr_depth, u[0, 6])
    if not kept:
        return False, bad, n_sh
    lane2[j] = ln
    for c in range(C):
        beta2[j, c] = beta[i, c] / div
        W2[j, c] = W[i, c]
    for c in range(r.shape[1]):
        r2[j, c] = r[i, c]
    eta2[j] = eta[i]
    depth2[j] = depth[i] + 1
    d2_[j, 0], d2_[j, 1], d2_[j, 2] = wx, wy, wz
    p_prev2[j, 0], p_prev2[j, 1], p_prev2[j, 2] = xx, xy, xz
    o2[j, 0], o2[j, 1], o2[j, 2] = xx, xy, xz
    o32[j, 0], o32[j, 1], o32[j, 2] = xx, xy, xz
    d32[j, 0], d32[j, 1], d32[j, 2] = wx, wy, wz
    pdf_prev2[j] = pdf_ph
    delta_prev2[j] = False
    med2[j] = mid
    return True, False, n_sh


@kernel(inline="always")
def _surface_shadow_media(E, LE, MT, R, k, ln, pr, med_i, px, py, pz, ngx, ngy, ngz, u, le):
    """NEE segment ``k`` of the surface sample that :func:`nee_spectral1` just made live (the same
    emitter sample, drawn again for its end points), starting in the medium on the light's side."""
    lx, ly, lz, dist, _pdf, _delta, qx, qy, qz, nqx, nqy, nqz = emitter_sample_spectral1(
        E, LE, ln, px, py, pz, u[0, 0], u[0, 1], u[0, 2], le)
    med0 = target_medium1(MT, pr, ngx, ngy, ngz, lx, ly, lz, med_i)
    record_shadow1(R, k, px, py, pz, ngx, ngy, ngz, lx, ly, lz, dist, qx, qy, qz, nqx, nqy, nqz, med0)


@kernel(_nrt=False)
def k_spectral_bounce(G, E, B, SPEC, LE, M, n, prim, hu, hv, seed, segment, max_depth, rr_depth, hide_emitters,
                      track_r, has_media, A, N, S, o32, d32, sh, fs, ps, fe, le, rf, u):
    """One bounce of paths ``0..n-1`` (state ``A``) after Embree's closest hits ``prim, hu, hv``
    (and, with media, :func:`transport.spectral.media_kernels.k_free_flight`).

    ``A`` and ``N`` are the current and next path states ``(lane, beta (n, C), r (n, C or 1),
    eta, depth, d (n, 3), p_prev (n, 3), pdf_prev, delta_prev, W (n, C), lam (n0, C), o (n, 3),
    med)`` (``o``: the ray origin in float64, ``med``: the medium the ray runs in, −1 vacuum;
    both kept only with media); survivors go to ``N`` in the numpy tracer's order (null
    crossings, medium vertices, then surface vertices) with their next rays in ``o32, d32``.
    ``LE`` (E, n0, C): emitter spectra at each path's wavelengths; ``S`` (n0, C) the film
    accumulator. ``M = (MT, MED, t_scatter, R)``: the medium topology and coefficients, each
    path's scattering distance (−1: none) and the NEE segment records through media
    (:mod:`transport.spectral.media_kernels`). ``sh = (so32, sd32, sfar, slane, sc)``: NEE
    shadow rays and their contributions before visibility. ``fs, ps, fe, le, rf`` (1, C): one
    vertex's scratch (row 0, reused lane after lane, so it stays in cache).
    A vertex's uniforms go to the scratch row ``u (1, 8)``: segment ``segment`` of the path's own
    stream position (:func:`transport.spectral.spectrum_kernels.uniforms_into`, as the numpy
    tracer; 0–2 NEE, 3–5 BSDF or phase, 6 roulette; 7, the free flight, is drawn by
    ``k_free_flight``). Returns ``(n_next, n_shadow, n_invalid)``.
    """
    v0, e1, e2, fn, vn, faces, smooth_n, prim_bsdf, prim_em, _prim_shape = G
    em_type, sel_pmf, em_area = E[0], E[1], E[5]
    smooth, null = B[2], B[3]
    MT, t_scatter, R = M[0], M[2], M[3]
    lane, beta, r, eta, depth, d, p_prev, pdf_prev, delta_prev, W, lam, _o, med = A
    o2, med2 = N[11], N[12]
    C = beta.shape[1]
    ne = em_type.shape[0]
    n_null, n_med = _front_counts(prim_bsdf, null, A, t_scatter, n, prim, seed, segment, max_depth, rr_depth,
                                  has_media)
    j_null, j_med, j_surf = 0, n_null, n_null + n_med
    n_sh = 0
    n_bad = 0
    for i in range(n):
        pr = prim[i]
        ln = lane[i]
        dx, dy, dz = d[i, 0], d[i, 1], d[i, 2]
        if has_media and t_scatter[i] >= 0:
            # ----- Medium vertex (no emission: the path did not reach the surface) -----
            if depth[i] + 1 < max_depth:
                kept, bad, n_sh = _medium_vertex1(E, LE, M, A, N, i, j_med, ln, seed, segment, rr_depth, ne, o32,
                                                  d32, sh, n_sh, le, u)
                j_med += 1 if kept else 0
                n_bad += 1 if bad else 0
            continue
        show = not (hide_emitters and depth[i] == 0)
        # ----- Emission (MIS against the previous vertex's NEE) -----
        if pr < 0:
            if show:
                environment_emission1(E, LE, S, beta, W, i, ln, dx, dy, dz, delta_prev[i], pdf_prev[i], C)
            continue
        px, py, pz, ngx, ngy, ngz, nsx, nsy, nsz = surface1(v0, e1, e2, fn, vn, faces, smooth_n, pr,
                                                            np.float64(hu[i]), np.float64(hv[i]))
        em = prim_em[pr]
        if show and em >= 0:
            pdf_em = hit_emitter_pdf1(delta_prev[i], p_prev[i, 0], p_prev[i, 1], p_prev[i, 2], px, py, pz,
                                      ngx, ngy, ngz, sel_pmf[em], em_area[em])
            if (-dx) * nsx + (-dy) * nsy + (-dz) * nsz > 0:
                add_emission1(S, LE, beta, W, i, ln, em, power_heuristic1(pdf_prev[i], pdf_em), C)
        # ----- Null boundaries: straight on, no bounce (across a medium boundary, into the next) -----
        b = prim_bsdf[pr]
        if null[b]:
            bm, fin = _beta_max_finite(beta, i, C)
            if not fin:
                n_bad += 1
            elif bm > 0:
                _copy_state(A, N, i, j_null, C, r.shape[1])
                ox, oy, oz = spawn1(px, py, pz, ngx, ngy, ngz, dx, dy, dz)
                o32[j_null, 0], o32[j_null, 1], o32[j_null, 2] = ox, oy, oz
                d32[j_null, 0], d32[j_null, 1], d32[j_null, 2] = dx, dy, dz
                if has_media:
                    o2[j_null, 0], o2[j_null, 1], o2[j_null, 2] = ox, oy, oz
                    med2[j_null] = target_medium1(MT, pr, ngx, ngy, ngz, dx, dy, dz, med[i])
                j_null += 1
            continue
        if not depth[i] + 1 < max_depth:
            continue
        # ----- Surface vertex: NEE, then BSDF sampling under λ_0 -----
        frame = build_frame1(nsx, nsy, nsz)
        sx, sy, sz, tx, ty, tz = frame
        ax, ay, az = to_local1(-dx, -dy, -dz, sx, sy, sz, tx, ty, tz, nsx, nsy, nsz)
        _reflectance_row(B, SPEC, b, ln, lam, rf, 0)
        uniforms_into(u, 0, seed, ln, segment, 7)          # dims 0-6 (the free flight's 7 is drawn)
        if smooth[b] and ne > 0:
            n_new = nee_spectral1(E, B, SPEC, rf, LE, A, i, ln, px, py, pz, ngx, ngy, ngz, nsx, nsy, nsz, frame,
                                  ax, ay, az, b, u, sh, n_sh, fe, le)
            if has_media and n_new > n_sh:
                _surface_shadow_media(E, LE, MT, R, n_sh, ln, pr, med[i], px, py, pz, ngx, ngy, ngz, u, le)
            n_sh = n_new
        kept, bad = _scatter_spectral1(B, SPEC, rf, A, N, i, j_surf, ln, px, py, pz, ngx, ngy, ngz, nsx, nsy, nsz,
                                       frame, ax, ay, az, b, u, rr_depth, track_r, o32, d32, fs, ps)
        if kept:
            if has_media:
                wx, wy, wz = N[5][j_surf, 0], N[5][j_surf, 1], N[5][j_surf, 2]
                o2[j_surf, 0], o2[j_surf, 1], o2[j_surf, 2] = spawn1(px, py, pz, ngx, ngy, ngz, wx, wy, wz)
                med2[j_surf] = target_medium1(MT, pr, ngx, ngy, ngz, wx, wy, wz, med[i])
            j_surf += 1
        if bad:
            n_bad += 1
    return j_surf, n_sh, n_bad


@kernel(_nrt=False)
def k_spectral_shadow_add(S, n, occ, slane, sc):
    """Add the contributions of the shadow rays that reached their light (``occ < 0``)."""
    C = S.shape[1]
    for k in range(n):
        if occ[k] < 0:
            ln = slane[k]
            for c in range(C):
                S[ln, c] += sc[k, c]
