"""Emitters in the compiled spectral path loop (:mod:`transport.spectral.kernels`): the emission
table at the block's wavelengths, emission added with its MIS weight, NEE at a surface vertex and
its shadow ray (as the numpy tracer :mod:`transport.spectral.tracer` builds them)."""
from __future__ import annotations

import math

import numpy as np

from ..jit import kernel
from ..kernels_pt import (E_ENVMAP, E_SPOT, emitter_sample1, envmap_bilinear1, envmap_pdf1, envmap_uv1, power_heuristic1, spawn1,
                          spot_falloff1)
from ..rays import SHADOW_EPSILON, _MISS_T
from ..sampling_kernels import npmax, npmin, to_local1
from .bsdf_kernels import bsdf_eval_spectral1
from .spectrum_kernels import SpectrumPack, spectra_at

__all__ = ["emission_table", "add_emission1", "emitter_sample_spectral1", "environment_emission1", "nee_spectral1",
           "shadow_ray_spectral1", "envmap_texels1", "envmap_texture1", "k_emitter_lanes"]

_FAR_MAX = _MISS_T / 10


def emission_table(view, lam):
    """``(L_e, coeffs, f, lam)``: ``L_e`` (E, n, C) of every emitter at each path's wavelengths (one
    zero row without lights; compiled for the spectrum forms :class:`SpectrumPack` covers), and an
    envmap's texels (:class:`transport.spectral.view.SpectralEnvmap`) row-major: Jakob–Hanika
    coefficients (H·W, 3) and scales (H·W,) (one zero texel without an envmap), and ``lam``
    itself (an envmap's radiance is evaluated where its direction is known)."""
    env = view.envmap
    if env is None:
        coeffs, f = np.zeros((1, 3)), np.zeros(1)
    else:
        coeffs = np.ascontiguousarray(env.coeffs.reshape(-1, 3), np.float64)
        f = np.ascontiguousarray(env.texel_scale.reshape(-1), np.float64)
    E = len(view.emitter_spectra)
    if not E:
        return np.zeros((1,) + lam.shape), coeffs, f, lam
    pack = view.__dict__.get("_kernel_emission")
    if pack is None:
        pack = view.__dict__["_kernel_emission"] = SpectrumPack(view.emitter_spectra)
    return spectra_at(pack, np.arange(E), lam, np.empty((E,) + lam.shape)), coeffs, f, lam


@kernel(inline="always")
def envmap_texels1(te2, tn, a, dx, dy, dz):
    """The four texels around world direction ``d`` (row-major indices) and their bilinear
    weights, as :meth:`transport.spectral.view.SpectralEnvmap.texture` (``a``: the envmap's first
    row in the emitter tables)."""
    _lx, _ly, _lz, u, v = envmap_uv1(te2, a, dx, dy, dz)
    r00, r01, fx, fy = envmap_bilinear1(tn, a, u, v)
    W = int(tn[a, 0])
    return r00, r01, r00 + W, r01 + W, (1.0 - fx) * (1.0 - fy), fx * (1.0 - fy), (1.0 - fx) * fy, fx * fy


@kernel(inline="always")
def _jh1(EC, r, lam):
    """Jakob–Hanika spectrum of texel ``r`` at ``lam`` (``transport.spectra.srgb_model_eval``)."""
    v = (EC[r, 0] * lam + EC[r, 1]) * lam + EC[r, 2]
    return npmax(0.0, 0.5 + 0.5 * v / math.sqrt(1.0 + v * v))


@kernel(inline="always")
def envmap_texture1(EC, EF, texels, lam):
    """``s(λ)·f`` of one direction's four texels ``texels`` (:func:`envmap_texels1`) at ``lam``."""
    r00, r01, r10, r11, w00, w01, w10, w11 = texels
    s = w00 * _jh1(EC, r00, lam)
    s += w01 * _jh1(EC, r01, lam)
    s += w10 * _jh1(EC, r10, lam)
    s += w11 * _jh1(EC, r11, lam)
    f = w00 * EF[r00]
    f += w01 * EF[r01]
    f += w10 * EF[r10]
    f += w11 * EF[r11]
    return s * f


@kernel(inline="always")
def add_emission1(S, LE, beta, W, i, ln, em, w, C):
    """``S[ln] += β · L_e · W · w`` (the numpy tracer's order of operations)."""
    table = LE[0]
    for c in range(C):
        S[ln, c] += beta[i, c] * table[em, ln, c] * W[i, c] * w


@kernel(inline="always")
def emitter_sample_spectral1(E, LE, ln, px, py, pz, u0, u1, u2, le):
    """One emitter sample seen from ``p`` (the emitter and point of
    :func:`transport.kernels_pt.emitter_sample1`): ``(l xyz, dist, pdf_e, delta, q xyz, nq xyz)``,
    ``pdf_e`` per solid angle (0 for a delta light); ``le[0, c]`` is the sample's weight
    ``L_e / pdf`` at each of lane ``ln``'s wavelengths (a spot's falloff and an envmap's texels
    included; ``1/P_sel`` for a directional light)."""
    em_type, sel_pmf, sel_cdf, em_rad, em_pos, em_area, tri_off, tri_cdf, tri_area, tv0, te1, te2, tn, _env = E
    table, EC, EF, lam = LE
    (lx, ly, lz, dist, _w0, _w1, _w2, pdf_e, delta, qx, qy, qz, nqx, nqy, nqz,
     emi) = emitter_sample1(em_type, sel_pmf, sel_cdf, em_rad, em_pos, em_area, tri_off, tri_cdf, tri_area,
                            tv0, te1, te2, tn, px, py, pz, u0, u1, u2)
    t = em_type[emi]
    if delta:
        r2 = dist ** 2 if math.isfinite(dist) else 1.0
        geo = 1.0 / npmax(sel_pmf[emi] * r2, 1e-300)
        if t == E_SPOT:
            k = tri_off[emi]
            sx = -(te1[k, 0] * lx + te1[k, 1] * ly + te1[k, 2] * lz)
            sy = -(te2[k, 0] * lx + te2[k, 1] * ly + te2[k, 2] * lz)
            sz = -(tn[k, 0] * lx + tn[k, 1] * ly + tn[k, 2] * lz)
            geo *= spot_falloff1(sx, sy, sz, tv0[k, 0], tv0[k, 1], tv0[k, 2], tri_area[k])
    else:
        geo = 1.0 / pdf_e if pdf_e > 0 else 0.0
    if t == E_ENVMAP:
        texels = envmap_texels1(te2, tn, tri_off[emi], lx, ly, lz)
        for c in range(le.shape[1]):
            le[0, c] = table[emi, ln, c] * envmap_texture1(EC, EF, texels, lam[ln, c]) * geo
    else:
        for c in range(le.shape[1]):
            le[0, c] = table[emi, ln, c] * geo
    return lx, ly, lz, dist, pdf_e, delta, qx, qy, qz, nqx, nqy, nqz


@kernel(inline="always")
def environment_emission1(E, LE, S, beta, W, i, ln, dx, dy, dz, delta_prev, pdf_prev, C):
    """A path ``i`` that left the scene along ``d``: the environment's emission with MIS against
    the previous vertex's NEE (nothing without an environment)."""
    em_type, tri_off, tri_area, te2, tn, env_info = E[0], E[6], E[8], E[11], E[12], E[13]
    env = int(env_info[0])
    if env < 0:
        return
    if em_type[env] != E_ENVMAP:
        pdf_em = 0.0 if delta_prev else env_info[1] / (4.0 * np.pi)
        add_emission1(S, LE, beta, W, i, ln, env, power_heuristic1(pdf_prev, pdf_em), C)
        return
    table, EC, EF, lam = LE
    a = tri_off[env]
    pdf_em = 0.0 if delta_prev else env_info[1] * envmap_pdf1(te2, tri_area, tn, a, dx, dy, dz)
    w = power_heuristic1(pdf_prev, pdf_em)
    texels = envmap_texels1(te2, tn, a, dx, dy, dz)
    for c in range(C):
        le_c = table[env, ln, c] * envmap_texture1(EC, EF, texels, lam[ln, c])
        S[ln, c] += beta[i, c] * le_c * W[i, c] * w


@kernel(inline="always")
def nee_spectral1(E, B, SPEC, rf, LE, A, i, ln, px, py, pz, ngx, ngy, ngz, nsx, nsy, nsz, frame, ax, ay, az, b, u,
                  sh, n_sh, fe, le):
    """NEE at a surface vertex: the emitter sample, the spectral BSDF at every wavelength, the power
    heuristic under λ_0; a live contribution becomes shadow ray ``n_sh``. Returns the new count.
    ``fe``, ``le`` (1, C): scratch rows."""
    beta, W = A[1], A[9]
    so32, sd32, sfar, slane, sc = sh
    sx, sy, sz, tx, ty, tz = frame
    C = beta.shape[1]
    lx, ly, lz, dist, pdf_e, delta, qx, qy, qz, nqx, nqy, nqz = emitter_sample_spectral1(
        E, LE, ln, px, py, pz, u[0, 0], u[0, 1], u[0, 2], le)
    bx, by, bz = to_local1(lx, ly, lz, sx, sy, sz, tx, ty, tz, nsx, nsy, nsz)
    pdf_b = bsdf_eval_spectral1(B, SPEC, rf, b, ln, ax, ay, az, bx, by, bz, fe, 0)
    w_mis = 1.0 if delta else power_heuristic1(pdf_e, pdf_b)
    live = False
    for c in range(C):
        v = beta[i, c] * fe[0, c] * le[0, c] * W[i, c] * w_mis
        sc[n_sh, c] = v
        live = live or v != 0
    if not live:
        return n_sh
    ox, oy, oz, rx, ry, rz, far = shadow_ray_spectral1(px, py, pz, ngx, ngy, ngz, lx, ly, lz, dist,
                                                       qx, qy, qz, nqx, nqy, nqz)
    so32[n_sh, 0], so32[n_sh, 1], so32[n_sh, 2] = ox, oy, oz
    sd32[n_sh, 0], sd32[n_sh, 1], sd32[n_sh, 2] = rx, ry, rz
    sfar[n_sh] = far
    slane[n_sh] = ln
    return n_sh + 1


@kernel(inline="always")
def shadow_ray_spectral1(px, py, pz, ngx, ngy, ngz, lx, ly, lz, dist, qx, qy, qz, nqx, nqy, nqz):
    """The NEE shadow ray as the numpy tracer builds it (``occluded_between`` towards a point, the
    emitter point offset off its surface; ``occluded`` with an offset origin towards the
    environment): ``(origin, unit direction, far)``."""
    if math.isfinite(dist):
        if nqx != 0 or nqy != 0 or nqz != 0:
            qx, qy, qz = spawn1(qx, qy, qz, nqx, nqy, nqz, -lx, -ly, -lz)
        ox, oy, oz = spawn1(px, py, pz, ngx, ngy, ngz, qx - px, qy - py, qz - pz)
        dx, dy, dz = qx - ox, qy - oy, qz - oz
        dd = math.sqrt(dx * dx + dy * dy + dz * dz)
        s = dd if dd > 0 else 1.0
        return ox, oy, oz, dx / s, dy / s, dz / s, npmin(dd * (1.0 - SHADOW_EPSILON), _FAR_MAX)
    ox, oy, oz = spawn1(px, py, pz, ngx, ngy, ngz, lx, ly, lz)
    return ox, oy, oz, lx, ly, lz, _FAR_MAX


@kernel(_nrt=False)
def k_emitter_lanes(E, LE, lanes, p, u, d, delta_prev, pdf_prev, geo, le_out, le, env_out, beta, W):
    """Lane by lane, for tests against the numpy tracer: the emitter sample seen from ``p[k]``
    with uniforms ``u[k]`` (``geo[k]`` = direction, distance, pdf, delta; ``le_out[k]`` = its
    weight per wavelength) and the environment's MIS-weighted emission along ``d[k]`` after a
    vertex with ``(delta_prev, pdf_prev)`` (``env_out``, with β = W = 1: rows of ``beta``, ``W``)."""
    C = le.shape[1]
    for k in range(lanes.shape[0]):
        ln = lanes[k]
        lx, ly, lz, dist, pdf_e, delta, _qx, _qy, _qz, _nx, _ny, _nz = emitter_sample_spectral1(
            E, LE, ln, p[k, 0], p[k, 1], p[k, 2], u[k, 0], u[k, 1], u[k, 2], le)
        geo[k, 0], geo[k, 1], geo[k, 2], geo[k, 3], geo[k, 4], geo[k, 5] = lx, ly, lz, dist, pdf_e, delta
        for c in range(C):
            le_out[k, c] = le[0, c]
        environment_emission1(E, LE, env_out, beta, W, k, ln, d[k, 0], d[k, 1], d[k, 2], delta_prev[k], pdf_prev[k],
                              C)
