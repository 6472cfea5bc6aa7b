"""Emitters in the compiled spectral path loop (:mod:`transport.spectral.kernels`): the emission
table at the block's wavelengths, emission added with its MIS weight, NEE at a surface vertex and
its shadow ray (as the numpy tracer :mod:`transport.spectral.tracer` builds them)."""
from __future__ import annotations

import math

import numpy as np

from ..jit import kernel
from ..kernels_pt import emitter_sample1, power_heuristic1, spawn1
from ..rays import SHADOW_EPSILON, _MISS_T
from ..sampling_kernels import npmax, npmin, to_local1
from .bsdf_kernels import bsdf_eval_spectral1
from .spectrum_kernels import SpectrumPack, spectra_at

__all__ = ["emission_table", "add_emission1", "emitter_sample_spectral1", "environment_emission1", "nee_spectral1",
           "shadow_ray_spectral1"]

_FAR_MAX = _MISS_T / 10


def emission_table(view, lam):
    """``L_e`` (E, n, C) of every emitter at each path's wavelengths (one zero row without lights),
    compiled for the spectrum forms :class:`SpectrumPack` covers."""
    E = len(view.emitter_spectra)
    if not E:
        return np.zeros((1,) + lam.shape)
    pack = view.__dict__.get("_kernel_emission")
    if pack is None:
        pack = view.__dict__["_kernel_emission"] = SpectrumPack(view.emitter_spectra)
    return spectra_at(pack, np.arange(E), lam, np.empty((E,) + lam.shape))


@kernel(inline="always")
def add_emission1(S, LE, beta, W, i, ln, em, w, C):
    """``S[ln] += β · L_e · W · w`` (the numpy tracer's order of operations)."""
    for c in range(C):
        S[ln, c] += beta[i, c] * LE[em, ln, c] * W[i, c] * w


@kernel(inline="always")
def emitter_sample_spectral1(E, LE, ln, px, py, pz, u0, u1, u2, le):
    """One emitter sample seen from ``p`` (the emitter and point of
    :func:`transport.kernels_pt.emitter_sample1`): ``(l xyz, dist, pdf_e, delta, q xyz, nq xyz)``,
    ``pdf_e`` per solid angle (0 for a delta light); ``le[0, c]`` is the sample's weight
    ``L_e / pdf`` at each of lane ``ln``'s wavelengths."""
    em_type, sel_pmf, sel_cdf, em_rad, em_pos, em_area, tri_off, tri_cdf, tri_area, tv0, te1, te2, tn, _env = E
    (lx, ly, lz, dist, _w0, _w1, _w2, pdf_e, delta, qx, qy, qz, nqx, nqy, nqz,
     emi) = emitter_sample1(em_type, sel_pmf, sel_cdf, em_rad, em_pos, em_area, tri_off, tri_cdf, tri_area,
                            tv0, te1, te2, tn, px, py, pz, u0, u1, u2)
    if delta:
        geo = 1.0 / npmax(sel_pmf[emi] * dist ** 2, 1e-300)
    else:
        geo = 1.0 / pdf_e if pdf_e > 0 else 0.0
    for c in range(le.shape[1]):
        le[0, c] = LE[emi, ln, c] * geo
    return lx, ly, lz, dist, pdf_e, delta, qx, qy, qz, nqx, nqy, nqz


@kernel(inline="always")
def environment_emission1(E, LE, S, beta, W, i, ln, dx, dy, dz, delta_prev, pdf_prev, C):
    """A path ``i`` that left the scene along ``d``: the environment's emission with MIS against
    the previous vertex's NEE (nothing without an environment)."""
    env_info = E[13]
    env = int(env_info[0])
    if env < 0:
        return
    pdf_em = 0.0 if delta_prev else env_info[1] / (4.0 * np.pi)
    add_emission1(S, LE, beta, W, i, ln, env, power_heuristic1(pdf_prev, pdf_em), C)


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
