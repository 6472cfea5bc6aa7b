"""Compiled (numba) BSDFs: the per-lane twins of :mod:`transport.bsdfs`, :mod:`transport.microfacet`
and :mod:`transport.fresnel`, used by the path tracer and by path reuse alike.

:func:`pack_bsdfs` packs a scene's BSDFs into a :class:`BSDFTable`; :func:`bsdf_eval_pdf` and
:func:`bsdf_sample` dispatch on its type ids. They agree with the numpy BSDFs to rounding
(tests/test_bsdf_kernels.py).
"""
from __future__ import annotations

import math

import numpy as np

from .jit import kernel
from .sampling_kernels import _normalize3, clip, concentric, cosine_hemisphere, erfinv, npmax

__all__ = ["BSDFTable", "pack_bsdfs", "bsdf_eval_pdf", "bsdf_eval", "bsdf_sample", "eval_local",
           "eval_only_local", "sample_local",
           "fresnel_dielectric1", "fresnel_conductor1", "mf_D", "mf_G1", "mf_sample"]




# =============================================================================================
# BSDFs: the per-lane twins of transport.bsdfs
# =============================================================================================
#
# Every BSDF of a scene is packed into one table (BSDFTable): an integer type id per row, a row of
# float parameters and, for roughplastic, its 64-entry transmittance table. twosided rows point at
# two more rows (front, back) appended after the scene's own BSDFs, blendbsdf rows at two (bsdf_0,
# bsdf_1), mask rows at one. Nesting has three levels: a mask holds a blend, a twosided or a plain
# row; a blend holds twosided or plain rows (twosided(blend(a, b)) is packed as
# blend(twosided(a), twosided(b)), the same BSDF); a twosided holds plain rows. bsdf_eval_pdf and
# bsdf_sample dispatch on the type id; they follow transport.bsdfs, transport.microfacet and
# transport.fresnel operation by operation (same formulas, same order), so they agree with them to rounding
# (tests/test_bsdf_kernels.py). Local shading frame, float64, wi towards the viewer. Colours are read
# through BSDF._colour when the table is packed (an RGB table).

# Type ids
T_NONE, T_DIFFUSE, T_CONDUCTOR, T_ROUGHCONDUCTOR, T_DIELECTRIC, T_PLASTIC, T_ROUGHPLASTIC, T_TWOSIDED, \
    T_NULL, T_THINDIELECTRIC, T_ROUGHDIELECTRIC, T_BLEND, T_MASK = range(13)
NPAR = 20
TABLE_RES = 64
_INV_SQRT_PI = 1.0 / math.sqrt(math.pi)


class BSDFTable:
    """Packed BSDF parameters: ``types (nb,) int32``, ``params (nb, NPAR)``, ``tables (nb, 64)``,
    ``smooth (nb,) bool`` (rows ``0..n_scene-1`` are the scene's BSDFs, in order)."""

    def __init__(self, types, params, tables, smooth, n_scene):
        self.types, self.params, self.tables, self.smooth = types, params, tables, smooth
        self.n_scene = n_scene

    @property
    def args(self):
        return self.types, self.params, self.tables


def pack_bsdfs(bsdfs) -> BSDFTable:
    """Pack a list of :class:`transport.bsdfs.BSDF` into a :class:`BSDFTable`."""
    from . import bsdfs as B

    rows: list = [None] * len(bsdfs)          # the scene's BSDFs first; nested ones are appended

    def pack(b, i=None) -> int:
        if i is None:
            i = len(rows)
            rows.append(None)
        ptype, par, tab = T_NONE, np.zeros(NPAR), np.zeros(TABLE_RES)
        col = b._colour
        if isinstance(b, B.TwoSided) and isinstance(b.front, B.BlendBSDF) and b.back is b.front:
            ptype = T_BLEND                          # twosided(blend(a, b)) = blend(twosided(a), twosided(b))
            _check_nesting(b.front, "blendbsdf", (B.BlendBSDF, B.Mask, B.TwoSided))
            par[0] = b.front.weight
            par[1], par[2] = pack(B.TwoSided(b.front.bsdf_0)), pack(B.TwoSided(b.front.bsdf_1))
        elif isinstance(b, B.TwoSided):
            ptype = T_TWOSIDED
            _check_nesting(b, "twosided", (B.BlendBSDF, B.Mask, B.TwoSided))
            front = pack(b.front)
            par[0] = front
            par[1] = front if b.back is b.front else pack(b.back)
        elif isinstance(b, B.BlendBSDF):
            ptype = T_BLEND
            _check_nesting(b, "blendbsdf", (B.BlendBSDF, B.Mask))
            par[0], par[1], par[2] = b.weight, pack(b.bsdf_0), pack(b.bsdf_1)
        elif isinstance(b, B.Mask):
            ptype = T_MASK
            _check_nesting(b, "mask", (B.Mask,))
            par[0], par[1] = b.opacity, pack(b.nested)
        elif isinstance(b, B.RoughDielectric):
            ptype = T_ROUGHDIELECTRIC
            d = b.distr
            par[0], par[1] = b.eta, b.inv_eta
            par[2:5], par[5:8] = col("specular_reflectance"), col("specular_transmittance")
            par[8], par[9], par[10] = d.kind == "ggx", d.alpha_u, d.sample_visible
        elif isinstance(b, B.Null):
            ptype = T_NULL
        elif isinstance(b, B.Diffuse):
            ptype = T_DIFFUSE
            par[0:3] = col("reflectance")
        elif isinstance(b, (B.Conductor, B.RoughConductor)):
            eta, k = col("eta"), col("k")
            par[0:3], par[3:6], par[6:9] = eta, k, col("specular_reflectance")
            par[9] = float(np.all(eta == 0.0) and np.all(k == 1.0))
            if isinstance(b, B.RoughConductor):
                ptype = T_ROUGHCONDUCTOR
                d = b.distr
                par[10], par[11], par[12], par[13] = d.kind == "ggx", d.alpha_u, d.alpha_v, d.sample_visible
            else:
                ptype = T_CONDUCTOR
        elif isinstance(b, B.Dielectric):
            ptype = T_DIELECTRIC
            par[0] = b.eta
            par[1:4], par[4:7] = col("specular_reflectance"), col("specular_transmittance")
        elif isinstance(b, B.ThinDielectric):
            ptype = T_THINDIELECTRIC
            par[0] = b.eta
            par[1:4], par[4:7] = col("specular_reflectance"), col("specular_transmittance")
        elif isinstance(b, B.Plastic):               # plastic and roughplastic
            par[0:3], par[3:6] = col("diffuse_reflectance"), col("specular_reflectance")
            par[6], par[7], par[8], par[9], par[10] = (b.eta, b.nonlinear, b.inv_eta_2,
                                                       b.specular_sampling_weight, b.fdr_int)
            if isinstance(b, B.RoughPlastic):
                ptype = T_ROUGHPLASTIC
                d = b.distr
                par[11], par[12], par[13], par[14] = d.kind == "ggx", d.alpha_u, d.alpha_v, d.sample_visible
                par[15] = b.internal_reflectance
                tab[:] = b.external_transmittance
            else:
                ptype = T_PLASTIC
        else:
            raise TypeError(f"no compiled BSDF for {type(b).__name__} ({getattr(b, 'plugin', '?')})")
        rows[i] = (ptype, par, tab, bool(b.has_smooth))
        return i

    for i, b in enumerate(bsdfs):
        pack(b, i)
    nb = max(len(rows), 1)
    types = np.zeros(nb, np.int32)
    params = np.zeros((nb, NPAR))
    tables = np.zeros((nb, TABLE_RES))
    smooth = np.zeros(nb, bool)
    for i, (t, par, tab, sm) in enumerate(rows):
        types[i], params[i], tables[i], smooth[i] = t, par, tab, sm
    return BSDFTable(types, params, tables, smooth, len(bsdfs))


def _check_nesting(b, plugin, refused):
    """Refuse nestings the three-level compiled dispatch does not reach (see the table's notes)."""
    from . import bsdfs as B

    if isinstance(b, B.TwoSided):
        parts = (b.front, b.back)
    elif isinstance(b, B.BlendBSDF):
        parts = (b.bsdf_0, b.bsdf_1)
    else:
        parts = (b.nested,)
    for part in parts:
        if isinstance(part, refused):
            raise ValueError(f"{plugin}: a nested {part.plugin!r} is not supported (no compiled dispatch); nest "
                             f"mask > blendbsdf > twosided > other BSDFs in that order")


# ---- Fresnel ---------------------------------------------------------------------------------

@kernel
def fresnel_dielectric1(cos_theta_i, eta):
    """``(r, cos_theta_t, eta_it, eta_ti)`` as :func:`transport.fresnel.fresnel_dielectric`."""
    outside = cos_theta_i >= 0.0
    rcp_eta = 1.0 / eta
    eta_it = eta if outside else rcp_eta
    eta_ti = rcp_eta if outside else eta
    cos_theta_t_sqr = 1.0 - (1.0 - cos_theta_i * cos_theta_i) * eta_ti * eta_ti
    cos_i = abs(cos_theta_i)
    cos_t = math.sqrt(npmax(cos_theta_t_sqr, 0.0))
    if eta == 1.0:
        r = 0.0
    elif cos_i == 0.0:
        r = 1.0
    else:
        a_s = (cos_i - eta_it * cos_t) / (cos_i + eta_it * cos_t)
        a_p = (cos_t - eta_it * cos_i) / (cos_t + eta_it * cos_i)
        r = 0.5 * (a_s * a_s + a_p * a_p)
    cos_theta_t = -cos_t if cos_theta_i >= 0.0 else cos_t
    return r, cos_theta_t, eta_it, eta_ti


@kernel
def fresnel_conductor1(c, eta, k):
    c2 = c * c
    s2 = 1.0 - c2
    s4 = s2 * s2
    temp_1 = eta * eta - k * k - s2
    a2pb2 = math.sqrt(npmax(temp_1 * temp_1 + 4.0 * k * k * eta * eta, 0.0))
    a = math.sqrt(npmax(0.5 * (a2pb2 + temp_1), 0.0))
    term_1 = a2pb2 + c2
    term_2 = 2.0 * c * a
    r_s = (term_1 - term_2) / (term_1 + term_2)
    term_3 = a2pb2 * c2 + s4
    term_4 = term_2 * s2
    r_p = r_s * (term_3 - term_4) / (term_3 + term_4)
    return 0.5 * (r_s + r_p)


@kernel(inline="always")
def _conductor_fresnel(P, b, c):
    """``specular_reflectance · F_conductor(c)`` (RGB) of conductor row ``b``."""
    if P[b, 9] != 0.0:
        return P[b, 6], P[b, 7], P[b, 8]
    return (P[b, 6] * fresnel_conductor1(c, P[b, 0], P[b, 3]),
            P[b, 7] * fresnel_conductor1(c, P[b, 1], P[b, 4]),
            P[b, 8] * fresnel_conductor1(c, P[b, 2], P[b, 5]))


# ---- Microfacet distributions ----------------------------------------------------------------

@kernel
def mf_D(ggx, au, av, mx, my, mz):
    z2 = mz * mz
    xa = mx / au
    ya = my / av
    if ggx:
        t = xa * xa + ya * ya + z2
        result = 1.0 / (np.pi * au * av * (t * t))
    else:
        result = math.exp(-(xa * xa + ya * ya) / z2) / (np.pi * au * av * z2 * z2)
    if result * mz > 1e-20:
        return result
    return 0.0


@kernel
def mf_G1(ggx, au, av, vx, vy, vz, mx, my, mz):
    ax = au * vx
    ay = av * vy
    xy_alpha_2 = ax * ax + ay * ay
    if xy_alpha_2 == 0.0:
        result = 1.0
    else:
        tan_theta_alpha_2 = xy_alpha_2 / (vz * vz)
        if ggx:
            result = 2.0 / (1.0 + math.sqrt(1.0 + tan_theta_alpha_2))
        else:
            a = 1.0 / math.sqrt(tan_theta_alpha_2)
            a2 = a * a
            if a >= 1.6:
                result = 1.0
            else:
                result = (3.535 * a + 2.181 * a2) / (1.0 + 2.276 * a + 2.577 * a2)
    vm = vx * mx + vy * my + vz * mz
    if vm * vz <= 0.0:
        return 0.0
    return result


@kernel
def _visible_11(ggx, cos_theta_i, u0, u1):
    if not ggx:
        tan_theta_i = math.sqrt(npmax(1.0 - cos_theta_i * cos_theta_i, 0.0)) / cos_theta_i
        cot_theta_i = 1.0 / tan_theta_i
        maxval = math.erf(cot_theta_i)
        u0 = clip(u0, 1e-6, 1.0 - 1e-6)
        u1 = clip(u1, 1e-6, 1.0 - 1e-6)
        x = maxval - (maxval + 1.0) * math.erf(math.sqrt(-math.log(u0)))
        ux = u0 * (1.0 + maxval + _INV_SQRT_PI * tan_theta_i * math.exp(-cot_theta_i * cot_theta_i))
        for _ in range(3):
            slope = erfinv(x)
            value = 1.0 + x + _INV_SQRT_PI * tan_theta_i * math.exp(-slope * slope) - ux
            derivative = 1.0 - slope * tan_theta_i
            x = x - value / derivative
        return erfinv(x), erfinv(2.0 * u1 - 1.0)
    px, py0 = concentric(u0, u1)
    s = 0.5 * (1.0 + cos_theta_i)
    h = math.sqrt(npmax(1.0 - px * px, 0.0))
    py = h + (py0 - h) * s
    z = math.sqrt(npmax(1.0 - px * px - py * py, 0.0))
    sin_theta_i = math.sqrt(npmax(1.0 - cos_theta_i * cos_theta_i, 0.0))
    norm = 1.0 / (sin_theta_i * py + cos_theta_i * z)
    return (cos_theta_i * py - sin_theta_i * z) * norm, px * norm


@kernel
def mf_sample(ggx, au, av, visible, wix, wiy, wiz, u0, u1):
    """Microfacet normal and its pdf ``(mx, my, mz, pdf)`` (MicrofacetDistribution.sample)."""
    if not visible:
        if au == av:
            phi = 2.0 * np.pi * u1
            sin_phi, cos_phi = math.sin(phi), math.cos(phi)
            alpha_2 = au * au
        else:
            ratio = av / au
            tmp = ratio * math.tan(2.0 * np.pi * u1)
            cos_phi = 1.0 / math.sqrt(tmp * tmp + 1.0)
            cos_phi = math.copysign(cos_phi, abs(u1 - 0.5) - 0.25)
            sin_phi = cos_phi * tmp
            ca = cos_phi / au
            sa = sin_phi / av
            alpha_2 = 1.0 / (ca * ca + sa * sa)
        if not ggx:
            cos_theta = 1.0 / math.sqrt(1.0 - alpha_2 * math.log(1.0 - u0))
            cos_theta_2 = cos_theta * cos_theta
            cos_theta_3 = npmax(cos_theta_2 * cos_theta, 1e-20)
            pdf = (1.0 - u0) / (np.pi * au * av * cos_theta_3)
        else:
            tan_theta_m_2 = alpha_2 * u0 / (1.0 - u0)
            cos_theta = 1.0 / math.sqrt(1.0 + tan_theta_m_2)
            cos_theta_2 = cos_theta * cos_theta
            temp = 1.0 + tan_theta_m_2 / alpha_2
            cos_theta_3 = npmax(cos_theta_2 * cos_theta, 1e-20)
            pdf = 1.0 / (np.pi * au * av * cos_theta_3 * temp * temp)
        sin_theta = math.sqrt(npmax(1.0 - cos_theta_2, 0.0))
        return cos_phi * sin_theta, sin_phi * sin_theta, cos_theta, pdf
    x, y, z = au * wix, av * wiy, wiz
    inv_norm = 1.0 / math.sqrt(x * x + y * y + z * z)
    x, y, z = x * inv_norm, y * inv_norm, z * inv_norm
    sin_theta_2 = x * x + y * y
    if sin_theta_2 <= 4.0 * 2.0 ** -24:
        cos_phi, sin_phi = 1.0, 0.0
    else:
        inv_sin_theta = 1.0 / math.sqrt(sin_theta_2)
        cos_phi = clip(x * inv_sin_theta, -1.0, 1.0)
        sin_phi = clip(y * inv_sin_theta, -1.0, 1.0)
    sx, sy = _visible_11(ggx, z, u0, u1)
    sx, sy = (cos_phi * sx - sin_phi * sy) * au, (sin_phi * sx + cos_phi * sy) * av
    inv_norm = 1.0 / math.sqrt(sx * sx + sy * sy + 1.0)
    mx, my, mz = -sx * inv_norm, -sy * inv_norm, inv_norm
    pdf = (mf_D(ggx, au, av, mx, my, mz) * mf_G1(ggx, au, av, wix, wiy, wiz, mx, my, mz)
           * abs(wix * mx + wiy * my + wiz * mz) / wiz)
    return mx, my, mz, pdf


# ---- Per-type eval / pdf / sample ------------------------------------------------------------

@kernel(inline="always")
def _lerp_gather(T, b, x):
    size = T.shape[1]
    x = x * (size - 1)
    index = min(int(npmax(x, 0.0)), size - 2)
    v0 = T[b, index]
    v1 = T[b, index + 1]
    return v0 + (v1 - v0) * (x - index)


@kernel(inline="always")
def _prob_specular_t(P, b, t_i):
    w = P[b, 9]
    p_s = (1.0 - t_i) * w
    p_d = t_i * (1.0 - w)
    return p_s / (p_s + p_d)


@kernel(inline="always")
def _prob_specular(P, b, f_i):
    w = P[b, 9]
    p_s = f_i * w
    p_d = (1.0 - f_i) * (1.0 - w)
    return p_s / (p_s + p_d)


@kernel(inline="always")
def _diffuse_scale(P, b, c, r_int):
    rd = P[b, c]
    if P[b, 7] != 0.0:
        return rd / (1.0 - rd * r_int)
    return rd / (1.0 - r_int)


@kernel(inline="always")
def _rc_eval_pdf(P, b, wix, wiy, wiz, wox, woy, woz, with_pdf):
    ggx, au, av, vis = P[b, 10] != 0.0, P[b, 11], P[b, 12], P[b, 13] != 0.0
    ci = wiz
    hx, hy, hz = _normalize3(wix + wox, wiy + woy, wiz + woz)
    f0 = f1 = f2 = 0.0
    pdf = 0.0
    if ci > 0.0 and woz > 0.0:
        D = mf_D(ggx, au, av, hx, hy, hz)
        if D != 0.0:
            G = mf_G1(ggx, au, av, wix, wiy, wiz, hx, hy, hz) * mf_G1(ggx, au, av, wox, woy, woz, hx, hy, hz)
            s = D * G / (4.0 * ci)
            F0, F1, F2 = _conductor_fresnel(P, b, wix * hx + wiy * hy + wiz * hz)
            f0, f1, f2 = s * F0, s * F1, s * F2
        wim = wix * hx + wiy * hy + wiz * hz
        wom = wox * hx + woy * hy + woz * hz
        if with_pdf and wim > 0.0 and wom > 0.0:
            if vis:
                pdf = D * mf_G1(ggx, au, av, wix, wiy, wiz, hx, hy, hz) / (4.0 * ci)
            else:
                pdf = D * hz / (4.0 * wom)
    return f0, f1, f2, pdf


@kernel(inline="always")
def _rp_eval_pdf(P, T, b, wix, wiy, wiz, wox, woy, woz, with_pdf):
    ggx, au, av, vis = P[b, 11] != 0.0, P[b, 12], P[b, 13], P[b, 14] != 0.0
    ci, co = wiz, woz
    if not (ci > 0.0 and co > 0.0):
        return 0.0, 0.0, 0.0, 0.0
    hx, hy, hz = _normalize3(wix + wox, wiy + woy, wiz + woz)
    D = mf_D(ggx, au, av, hx, hy, hz)
    F = fresnel_dielectric1(wix * hx + wiy * hy + wiz * hz, P[b, 6])[0]
    G1i = mf_G1(ggx, au, av, wix, wiy, wiz, hx, hy, hz)
    G = G1i * mf_G1(ggx, au, av, wox, woy, woz, hx, hy, hz)
    s = F * D * G / (4.0 * ci)
    t_i = _lerp_gather(T, b, clip(ci, 0.0, 1.0))
    t_o = _lerp_gather(T, b, clip(co, 0.0, 1.0))
    r_int = P[b, 15]
    k = P[b, 8] / np.pi * co * t_i * t_o
    f0 = P[b, 3] * s + _diffuse_scale(P, b, 0, r_int) * k
    f1 = P[b, 4] * s + _diffuse_scale(P, b, 1, r_int) * k
    f2 = P[b, 5] * s + _diffuse_scale(P, b, 2, r_int) * k
    if not with_pdf:
        return f0, f1, f2, 0.0
    ps = _prob_specular_t(P, b, t_i)
    if vis:
        p = D * G1i / (4.0 * ci)
    else:
        p = D * hz / (4.0 * (wox * hx + woy * hy + woz * hz))
    pdf = ps * p + (1.0 - ps) * co / np.pi
    return f0, f1, f2, pdf


@kernel
def _rd_eval_pdf(P, b, wix, wiy, wiz, wox, woy, woz, with_pdf):
    """roughdielectric row ``b``: ``(f·|cos θo| RGB, pdf)`` (RoughDielectric.eval / .pdf; pdf 0
    unless ``with_pdf``)."""
    ci, co = wiz, woz
    if ci == 0.0:
        return 0.0, 0.0, 0.0, 0.0
    eta_m, inv_m = P[b, 0], P[b, 1]
    ggx, alpha, vis = P[b, 8] != 0.0, P[b, 9], P[b, 10] != 0.0
    refl = ci * co > 0.0
    eta = eta_m if ci > 0.0 else inv_m
    inv_eta = inv_m if ci > 0.0 else eta_m
    s = 1.0 if refl else eta
    mx, my, mz = _normalize3(wix + wox * s, wiy + woy * s, wiz + woz * s)
    if math.copysign(1.0, mz) < 0.0:
        mx, my, mz = -mx, -my, -mz
    dwi = wix * mx + wiy * my + wiz * mz
    dwo = wox * mx + woy * my + woz * mz
    if not (dwi * ci > 0.0 and dwo * co > 0.0):
        return 0.0, 0.0, 0.0, 0.0
    D = mf_D(ggx, alpha, alpha, mx, my, mz)
    F = fresnel_dielectric1(dwi, eta_m)[0]
    G = mf_G1(ggx, alpha, alpha, wix, wiy, wiz, mx, my, mz) * mf_G1(ggx, alpha, alpha, wox, woy, woz, mx, my, mz)
    if refl:
        v = F * D * G / (4.0 * abs(ci))
        f0, f1, f2 = v * P[b, 2], v * P[b, 3], v * P[b, 4]
        dwh = 1.0 / (4.0 * dwo)
    else:
        q = dwi + eta * dwo
        v = abs(inv_eta * inv_eta * (1.0 - F) * D * G * eta * eta * dwi * dwo / (ci * (q * q)))
        f0, f1, f2 = v * P[b, 5], v * P[b, 6], v * P[b, 7]
        dwh = eta * eta * dwo / (q * q)
    if not (math.isfinite(f0) and math.isfinite(f1) and math.isfinite(f2)):
        f0 = f1 = f2 = 0.0
    if not with_pdf:
        return f0, f1, f2, 0.0
    a_s = alpha if vis else alpha * (1.2 - 0.2 * math.sqrt(abs(ci)))
    sg = -1.0 if math.copysign(1.0, ci) < 0.0 else 1.0
    ux, uy, uz = wix * sg, wiy * sg, wiz * sg
    prob = mf_D(ggx, a_s, a_s, mx, my, mz)
    if vis:
        prob = prob * mf_G1(ggx, a_s, a_s, ux, uy, uz, mx, my, mz) * abs(ux * mx + uy * my + uz * mz) / uz
    else:
        prob = prob * mz
    pdf = prob * (F if refl else 1.0 - F) * abs(dwh)
    if not math.isfinite(pdf):
        pdf = 0.0
    return f0, f1, f2, pdf


@kernel
def _rd_sample(P, b, wix, wiy, wiz, u1, u2a, u2b):
    """roughdielectric row ``b``: ``(wo xyz, weight RGB, pdf, eta, delta, valid)`` (RoughDielectric.sample)."""
    ci = wiz
    ggx, alpha, vis = P[b, 8] != 0.0, P[b, 9], P[b, 10] != 0.0
    a_s = alpha if vis else alpha * (1.2 - 0.2 * math.sqrt(abs(ci)))
    sg = -1.0 if math.copysign(1.0, ci) < 0.0 else 1.0
    mx, my, mz, pdf = mf_sample(ggx, a_s, a_s, vis, wix * sg, wiy * sg, wiz * sg, u2a, u2b)
    active = ci != 0.0 and pdf != 0.0
    dwi = wix * mx + wiy * my + wiz * mz
    F, cos_theta_t, eta_it, eta_ti = fresnel_dielectric1(dwi, P[b, 0])
    if u1 <= F:
        pdf = pdf * F
        wox, woy, woz = 2.0 * dwi * mx - wix, 2.0 * dwi * my - wiy, 2.0 * dwi * mz - wiz
        eta = 1.0
        w0, w1, w2 = P[b, 2], P[b, 3], P[b, 4]
        dwo = wox * mx + woy * my + woz * mz
        dwh = 1.0 / (4.0 * dwo)
    else:
        pdf = pdf * (1.0 - F)
        k = dwi * eta_ti + cos_theta_t
        wox, woy, woz = mx * k - wix * eta_ti, my * k - wiy * eta_ti, mz * k - wiz * eta_ti
        eta = eta_it
        s = eta_ti * eta_ti
        w0, w1, w2 = P[b, 5] * s, P[b, 6] * s, P[b, 7] * s
        dwo = wox * mx + woy * my + woz * mz
        q = dwi + eta * dwo
        dwh = eta * eta * dwo / (q * q)
    if vis:
        g = mf_G1(ggx, alpha, alpha, wox, woy, woz, mx, my, mz)
    else:
        g = (mf_G1(ggx, alpha, alpha, wix, wiy, wiz, mx, my, mz) * mf_G1(ggx, alpha, alpha, wox, woy, woz, mx, my, mz)
             * dwi / (ci * mz))
    w0, w1, w2 = w0 * g, w1 * g, w2 * g
    pdf = pdf * abs(dwh)
    valid = (active and math.isfinite(pdf) and pdf > 0.0 and math.isfinite(w0) and math.isfinite(w1)
             and math.isfinite(w2) and (w0 != 0.0 or w1 != 0.0 or w2 != 0.0))
    return wox, woy, woz, w0, w1, w2, pdf, eta, False, valid


@kernel(inline="always")
def _eval_pdf_onesided(types, P, T, b, wix, wiy, wiz, wox, woy, woz, with_pdf):
    t = types[b]
    if t == T_DIFFUSE:
        if wiz > 0.0 and woz > 0.0:
            c = woz / np.pi
            return P[b, 0] * c, P[b, 1] * c, P[b, 2] * c, woz / np.pi
        return 0.0, 0.0, 0.0, 0.0
    if t == T_ROUGHCONDUCTOR:
        return _rc_eval_pdf(P, b, wix, wiy, wiz, wox, woy, woz, with_pdf)
    if t == T_PLASTIC:
        if wiz > 0.0 and woz > 0.0:
            eta = P[b, 6]
            f_i = fresnel_dielectric1(wiz, eta)[0]
            f_o = fresnel_dielectric1(woz, eta)[0]
            k = P[b, 8] * (1.0 - f_i) * (1.0 - f_o)
            c = woz / np.pi
            r_int = P[b, 10]
            pdf = woz / np.pi * (1.0 - _prob_specular(P, b, f_i)) if with_pdf else 0.0
            return (_diffuse_scale(P, b, 0, r_int) * k * c, _diffuse_scale(P, b, 1, r_int) * k * c,
                    _diffuse_scale(P, b, 2, r_int) * k * c, pdf)
        return 0.0, 0.0, 0.0, 0.0
    if t == T_ROUGHPLASTIC:
        return _rp_eval_pdf(P, T, b, wix, wiy, wiz, wox, woy, woz, with_pdf)
    if t == T_ROUGHDIELECTRIC:
        return _rd_eval_pdf(P, b, wix, wiy, wiz, wox, woy, woz, with_pdf)
    return 0.0, 0.0, 0.0, 0.0              # delta-only BSDFs (conductor, dielectric, null)


@kernel(inline="always")
def _eval_pdf_sided(types, P, T, b, wix, wiy, wiz, wox, woy, woz, with_pdf):
    """A plain or twosided row's ``(f·|cos θo| RGB, pdf)``."""
    if types[b] == T_TWOSIDED:
        if wiz > 0.0:
            return _eval_pdf_onesided(types, P, T, int(P[b, 0]), wix, wiy, wiz, wox, woy, woz, with_pdf)
        if wiz < 0.0:
            return _eval_pdf_onesided(types, P, T, int(P[b, 1]), wix, wiy, -wiz, wox, woy, -woz, with_pdf)
        return 0.0, 0.0, 0.0, 0.0
    return _eval_pdf_onesided(types, P, T, b, wix, wiy, wiz, wox, woy, woz, with_pdf)


@kernel
def _eval_pdf_nested(types, P, T, b, wix, wiy, wiz, wox, woy, woz, with_pdf):
    """:func:`_eval_pdf_sided` out of line, for rows nested in a mask or a blend (the plain rows'
    path keeps its inlined copy)."""
    return _eval_pdf_sided(types, P, T, b, wix, wiy, wiz, wox, woy, woz, with_pdf)


@kernel(inline="always")
def bsdf_eval_pdf(types, P, T, b, wix, wiy, wiz, wox, woy, woz):
    """``(f·|cos θo| RGB, pdf)`` of row ``b`` for one local direction pair (BSDF.eval, BSDF.pdf):
    a mask scales its nested row by the opacity, a blend mixes its two rows."""
    return _eval_any(types, P, T, b, wix, wiy, wiz, wox, woy, woz, True)


@kernel(inline="always")
def bsdf_eval(types, P, T, b, wix, wiy, wiz, wox, woy, woz):
    """``f·|cos θo| RGB`` of :func:`bsdf_eval_pdf` without the pdf (the same code with the pdf's
    branches folded away), for callers that only weight a known direction."""
    f0, f1, f2, _ = _eval_any(types, P, T, b, wix, wiy, wiz, wox, woy, woz, False)
    return f0, f1, f2


@kernel(inline="always")
def _eval_any(types, P, T, b, wix, wiy, wiz, wox, woy, woz, with_pdf):
    """:func:`bsdf_eval_pdf` (the pdf 0 unless ``with_pdf``, a constant at both call sites)."""
    t = types[b]
    if t != T_MASK and t != T_BLEND:
        return _eval_pdf_sided(types, P, T, b, wix, wiy, wiz, wox, woy, woz, with_pdf)
    scale = 1.0
    if t == T_MASK:
        scale = P[b, 0]
        b = int(P[b, 1])
    if types[b] != T_BLEND:
        f0, f1, f2, pdf = _eval_pdf_nested(types, P, T, b, wix, wiy, wiz, wox, woy, woz, with_pdf)
        return f0 * scale, f1 * scale, f2 * scale, pdf * scale
    w = P[b, 0]
    f0 = f1 = f2 = pdf = 0.0
    for k in range(2):
        wk = 1.0 - w if k == 0 else w
        g0, g1, g2, gp = _eval_pdf_nested(types, P, T, int(P[b, 1 + k]), wix, wiy, wiz, wox, woy, woz,
                                          with_pdf)
        f0, f1, f2, pdf = f0 + g0 * wk, f1 + g1 * wk, f2 + g2 * wk, pdf + gp * wk
    return f0 * scale, f1 * scale, f2 * scale, pdf * scale


@kernel(inline="always")
def _sample_onesided(types, P, T, b, wix, wiy, wiz, u1, u2a, u2b):
    """``(wo xyz, weight RGB, pdf, eta, delta, valid)`` before the invalid-lane clean-up."""
    t = types[b]
    if t == T_DIFFUSE:
        wox, woy, woz = cosine_hemisphere(u2a, u2b)
        pdf = woz / np.pi
        valid = wiz > 0.0 and pdf > 0.0
        return wox, woy, woz, P[b, 0], P[b, 1], P[b, 2], pdf, 1.0, False, valid
    if t == T_CONDUCTOR:
        w0, w1, w2 = _conductor_fresnel(P, b, wiz)
        return -wix, -wiy, wiz, w0, w1, w2, 1.0, 1.0, True, wiz > 0.0
    if t == T_ROUGHCONDUCTOR:
        ggx, au, av, vis = P[b, 10] != 0.0, P[b, 11], P[b, 12], P[b, 13] != 0.0
        mx, my, mz, pdf = mf_sample(ggx, au, av, vis, wix, wiy, wiz, u2a, u2b)
        d = wix * mx + wiy * my + wiz * mz
        wox, woy, woz = 2.0 * d * mx - wix, 2.0 * d * my - wiy, 2.0 * d * mz - wiz
        valid = wiz > 0.0 and pdf != 0.0 and woz > 0.0 and math.isfinite(pdf)
        if vis:
            weight = mf_G1(ggx, au, av, wox, woy, woz, mx, my, mz)
        else:
            weight = (mf_G1(ggx, au, av, wix, wiy, wiz, mx, my, mz) * mf_G1(ggx, au, av, wox, woy, woz, mx, my, mz)
                      * d / (wiz * mz))
        pdf = pdf / (4.0 * (wox * mx + woy * my + woz * mz))
        F0, F1, F2 = _conductor_fresnel(P, b, d)
        return wox, woy, woz, weight * F0, weight * F1, weight * F2, pdf, 1.0, False, valid
    if t == T_DIELECTRIC:
        r_i, cos_theta_t, eta_it, eta_ti = fresnel_dielectric1(wiz, P[b, 0])
        if u1 <= r_i:
            return -wix, -wiy, wiz, P[b, 1], P[b, 2], P[b, 3], r_i, 1.0, True, r_i > 0.0
        s = eta_ti * eta_ti
        pdf = 1.0 - r_i
        return (-eta_ti * wix, -eta_ti * wiy, cos_theta_t, P[b, 4] * s, P[b, 5] * s, P[b, 6] * s, pdf,
                eta_it, True, pdf > 0.0)
    if t == T_PLASTIC:
        eta = P[b, 6]
        f_i = fresnel_dielectric1(wiz, eta)[0]
        ps = _prob_specular(P, b, f_i)
        pd = 1.0 - ps
        if u1 < ps:
            k = f_i / ps
            return (-wix, -wiy, wiz, P[b, 3] * k, P[b, 4] * k, P[b, 5] * k, ps, 1.0, True,
                    wiz > 0.0 and ps > 0.0)
        wox, woy, woz = cosine_hemisphere(u2a, u2b)
        f_o = fresnel_dielectric1(woz, eta)[0]
        k = P[b, 8] * (1.0 - f_i) * (1.0 - f_o)
        r_int = P[b, 10]
        pdf = pd * woz / np.pi
        return (wox, woy, woz, _diffuse_scale(P, b, 0, r_int) * k / pd, _diffuse_scale(P, b, 1, r_int) * k / pd,
                _diffuse_scale(P, b, 2, r_int) * k / pd, pdf, 1.0, False, wiz > 0.0 and pdf > 0.0)
    if t == T_ROUGHPLASTIC:
        ci = wiz
        t_i = _lerp_gather(T, b, clip(ci, 0.0, 1.0))
        wox, woy, woz = cosine_hemisphere(u2a, u2b)
        if u1 < _prob_specular_t(P, b, t_i) and ci > 0.0:
            ggx, au, av, vis = P[b, 11] != 0.0, P[b, 12], P[b, 13], P[b, 14] != 0.0
            mx, my, mz, _p = mf_sample(ggx, au, av, vis, wix, wiy, wiz, u2a, u2b)
            d = wix * mx + wiy * my + wiz * mz
            wox, woy, woz = 2.0 * d * mx - wix, 2.0 * d * my - wiy, 2.0 * d * mz - wiz
        if not math.isfinite(wox):
            wox = 0.0
        if not math.isfinite(woy):
            woy = 0.0
        if not math.isfinite(woz):
            woz = 0.0
        f0, f1, f2, pdf = _rp_eval_pdf(P, T, b, wix, wiy, wiz, wox, woy, woz, True)
        valid = ci > 0.0 and pdf > 0.0
        den = pdf if valid else 1.0
        return wox, woy, woz, f0 / den, f1 / den, f2 / den, pdf, 1.0, False, valid
    if t == T_ROUGHDIELECTRIC:
        return _rd_sample(P, b, wix, wiy, wiz, u1, u2a, u2b)
    if t == T_NULL:
        return -wix, -wiy, -wiz, 1.0, 1.0, 1.0, 1.0, 1.0, True, True
    if t == T_THINDIELECTRIC:
        r = fresnel_dielectric1(abs(wiz), P[b, 0])[0]
        r = r * (2.0 / (1.0 + r))
        if u1 <= r:
            return -wix, -wiy, wiz, P[b, 1], P[b, 2], P[b, 3], r, 1.0, True, r > 0.0
        pdf = 1.0 - r                        # Mitsuba's null transmission (a delta lobe too)
        return -wix, -wiy, -wiz, P[b, 4], P[b, 5], P[b, 6], pdf, 1.0, True, pdf > 0.0
    return 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0, False, False


@kernel(inline="always")
def _sample_sided(types, P, T, b, wix, wiy, wiz, u1, u2a, u2b):
    """Sample a plain or twosided row (see :func:`bsdf_sample`)."""
    flip = False
    if types[b] == T_TWOSIDED:
        if wiz > 0.0:
            b = int(P[b, 0])
        elif wiz < 0.0:
            b = int(P[b, 1])
            flip = True
            wiz = -wiz
        else:
            return 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0, False, False
    wox, woy, woz, w0, w1, w2, pdf, eta, delta, valid = _sample_onesided(types, P, T, b, wix, wiy, wiz,
                                                                         u1, u2a, u2b)
    if not valid:
        return 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0, False, False
    if flip:
        woz = -woz
    return wox, woy, woz, w0, w1, w2, pdf, eta, delta, valid


@kernel
def _sample_nested(types, P, T, b, wix, wiy, wiz, u1, u2a, u2b):
    """:func:`_sample_sided` out of line, for rows nested in a mask or a blend."""
    return _sample_sided(types, P, T, b, wix, wiy, wiz, u1, u2a, u2b)


@kernel(inline="always")
def bsdf_sample(types, P, T, b, wix, wiy, wiz, u1, u2a, u2b):
    """Sample row ``b``: ``(wo xyz, weight RGB, pdf, eta, delta, valid)``; invalid lanes have zero
    ``wo``, weight and pdf, ``eta = 1`` and ``delta = False`` (``BSDFSample._finish``). A mask
    passes through (``u1 ≥ opacity``) or samples its nested row with ``u1/opacity``; a blend samples
    one row and returns the mixture's pdf and weight (Mask.sample, BlendBSDF.sample)."""
    t = types[b]
    if t != T_MASK and t != T_BLEND:
        return _sample_sided(types, P, T, b, wix, wiy, wiz, u1, u2a, u2b)
    op = 1.0
    if t == T_MASK:
        op = P[b, 0]
        if not (u1 < op):
            return -wix, -wiy, -wiz, 1.0, 1.0, 1.0, 1.0 - op, 1.0, True, True
        u1 = u1 / op
        b = int(P[b, 1])
    if types[b] != T_BLEND:
        r = _sample_nested(types, P, T, b, wix, wiy, wiz, u1, u2a, u2b)
        return r[0], r[1], r[2], r[3], r[4], r[5], r[6] * op, r[7], r[8], r[9]
    w = P[b, 0]
    if w > 0.0 and u1 <= w:
        picked, other, wp, u1 = int(P[b, 2]), int(P[b, 1]), w, u1 / w
    else:
        picked, other, wp, u1 = int(P[b, 1]), int(P[b, 2]), 1.0 - w, (u1 - w) / (1.0 - w)
    (wox, woy, woz, w0, w1, w2, pdf_p, eta, delta,
     valid) = _sample_nested(types, P, T, picked, wix, wiy, wiz, u1, u2a, u2b)
    if not valid:
        return 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0, False, False
    g0, g1, g2, gp = _eval_pdf_nested(types, P, T, other, wix, wiy, wiz, wox, woy, woz, True)
    pdf = wp * pdf_p + (1.0 - wp) * gp
    if not pdf > 0.0:
        return 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0, False, False
    w0 = (wp * w0 * pdf_p + (1.0 - wp) * g0) / pdf
    w1 = (wp * w1 * pdf_p + (1.0 - wp) * g1) / pdf
    w2 = (wp * w2 * pdf_p + (1.0 - wp) * g2) / pdf
    if not (math.isfinite(w0) and math.isfinite(w1) and math.isfinite(w2)):
        return 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0, False, False
    return wox, woy, woz, w0, w1, w2, pdf * op, eta, delta, valid


# ---- Batched entry points (tests, world-space helpers) ---------------------------------------
# Kernels without NRT (no allocation inside, no reference counting per lane) write into arrays
# that thin Python wrappers allocate.

@kernel(_nrt=False)
def _eval_local_into(types, P, T, ids, wi, wo, f, pdf):
    for i in range(ids.shape[0]):
        f0, f1, f2, p = bsdf_eval_pdf(types, P, T, ids[i], wi[i, 0], wi[i, 1], wi[i, 2],
                                      wo[i, 0], wo[i, 1], wo[i, 2])
        f[i, 0], f[i, 1], f[i, 2], pdf[i] = f0, f1, f2, p


def eval_local(types, P, T, ids, wi, wo):
    """``(f (n, 3), pdf (n,))`` for local direction pairs, BSDF row ``ids[i]`` per lane."""
    n = len(ids)
    f, pdf = np.zeros((n, 3)), np.zeros(n)
    _eval_local_into(types, P, T, _i32(ids), _f64(wi), _f64(wo), f, pdf)
    return f, pdf


@kernel(_nrt=False)
def _eval_only_local_into(types, P, T, ids, wi, wo, f):
    for i in range(ids.shape[0]):
        f[i, 0], f[i, 1], f[i, 2] = bsdf_eval(types, P, T, ids[i], wi[i, 0], wi[i, 1], wi[i, 2],
                                              wo[i, 0], wo[i, 1], wo[i, 2])


def eval_only_local(types, P, T, ids, wi, wo):
    """``f (n, 3)`` of :func:`eval_local` through :func:`bsdf_eval` (no pdf)."""
    f = np.zeros((len(ids), 3))
    _eval_only_local_into(types, P, T, _i32(ids), _f64(wi), _f64(wo), f)
    return f


@kernel(_nrt=False)
def _sample_local_into(types, P, T, ids, wi, u1, u2, wo, weight, pdf, eta, delta, valid):
    for i in range(ids.shape[0]):
        r = bsdf_sample(types, P, T, ids[i], wi[i, 0], wi[i, 1], wi[i, 2], u1[i], u2[i, 0], u2[i, 1])
        wo[i, 0], wo[i, 1], wo[i, 2] = r[0], r[1], r[2]
        weight[i, 0], weight[i, 1], weight[i, 2] = r[3], r[4], r[5]
        pdf[i], eta[i], delta[i], valid[i] = r[6], r[7], r[8], r[9]


def _sample_outputs(n):
    return np.zeros((n, 3)), np.zeros((n, 3)), np.zeros(n), np.ones(n), np.zeros(n, bool), np.zeros(n, bool)


def sample_local(types, P, T, ids, wi, u1, u2):
    """``(wo, weight, pdf, eta, delta, valid)`` for local ``wi``, BSDF row ``ids[i]`` per lane."""
    out = _sample_outputs(len(ids))
    _sample_local_into(types, P, T, _i32(ids), _f64(wi), _f64(u1), _f64(u2), *out)
    return out


def _f64(a):
    return np.ascontiguousarray(a, np.float64)


def _i32(a):
    return np.ascontiguousarray(a, np.int32)
