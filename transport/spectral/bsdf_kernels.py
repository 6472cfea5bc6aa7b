"""The spectral BSDFs of the compiled path loop (:mod:`transport.spectral.kernels`), one lane at a
time: packed once per view (:class:`SpectralBSDFTable`), their spectra evaluated once per block at
the block's wavelengths (:func:`block_spectra`), ``eval`` and ``sample`` at every carried
wavelength. They follow :mod:`transport.spectral.bsdf`, which tests compare them with
(:func:`k_spectral_bsdf_local`)."""
from __future__ import annotations

import math

import numpy as np

from ..bsdf_kernels import _lerp_gather, fresnel_conductor1, fresnel_dielectric1, mf_D, mf_G1, mf_sample
from ..jit import kernel
from ..sampling_kernels import _normalize3, clip, cosine_hemisphere, npmax
from ..spectra import RGBSpectrum
from .bsdf import (SpectralConductor, SpectralDielectric, SpectralDiffuse, SpectralNull, SpectralPlastic,
                   SpectralRoughConductor, SpectralRoughPlastic, SpectralTwoSided)

__all__ = ["SpectralBSDFTable", "pack_spectral_bsdfs", "block_spectra", "bsdf_eval_spectral1",
           "bsdf_sample_spectral1", "k_spectral_bsdf_local"]

S_DIFFUSE, S_DIFFUSE_TWOSIDED, S_DIELECTRIC, S_CONDUCTOR, S_NULL = 0, 1, 2, 3, 4
S_ROUGHCONDUCTOR, S_PLASTIC, S_ROUGHPLASTIC = 5, 6, 7
#: Columns of ``par``: roughconductor (ggx, α_u, α_v, visible); plastic (η, nonlinear, 1/η², w_s,
#: F_dr,int); roughplastic (η, nonlinear, 1/η², w_s, R_int, ggx, α, visible).
NPAR = 8
TABLE_RES = 64


class SpectralBSDFTable:
    """The spectral BSDFs packed for the kernels: ``types`` (nb,), Cauchy ``(A, B)`` (nb, 2),
    ``smooth`` (NEE applies), ``null`` (nb,), ``spec_off`` (nb,): each BSDF's first row in the
    block's spectrum table (:func:`block_spectra`: diffuse 1 row, conductor and roughconductor 3
    (η, k, k_s), plastic and roughplastic 2 (R_d, k_s), dielectric 2 (k_s, k_t), others none), ``jh`` (nb, 4) with ``jh_on``
    (nb,): a diffuse reflectance (of ``diffuse`` or a plastic) that is a Jakob–Hanika spectrum
    ``scale · s(λ)`` (coefficients, scale) is evaluated in the kernel at the hit instead (and has no
    row), ``par`` (nb, NPAR) the scalar parameters, ``tab`` (nb, 64) roughplastic's ``t(μ)`` and
    ``twosided`` (nb,): a :class:`SpectralTwoSided` around a non-diffuse BSDF, packed as that BSDF
    (the z flip below the surface is done by :func:`bsdf_eval_spectral1` / ``sample``)."""

    def __init__(self, bsdfs):
        nb = max(len(bsdfs), 1)
        self.types = np.full(nb, S_NULL, np.int32)
        self.cauchy = np.zeros((nb, 2))
        self.smooth = np.zeros(nb, np.bool_)
        self.null = np.zeros(nb, np.bool_)
        self.spec_off = np.zeros(nb, np.int64)
        self.jh = np.zeros((nb, 4))
        self.jh_on = np.zeros(nb, np.bool_)
        self.par = np.zeros((nb, NPAR))
        self.tab = np.zeros((nb, TABLE_RES))
        self.twosided = np.zeros(nb, np.bool_)
        rows = 0
        for i, b in enumerate(bsdfs):
            self.twosided[i] = isinstance(b, SpectralTwoSided)
            b = _unwrapped(b)
            self.spec_off[i] = rows
            rd = _diffuse_reflectance(b)
            if rd is not None and _is_jh_reflectance(rd):
                self.jh_on[i] = True
                self.jh[i, :3], self.jh[i, 3] = rd.coeffs, rd.scale
            elif rd is not None:
                rows += 1
            rows += 3 if isinstance(b, (SpectralConductor, SpectralRoughConductor)) else \
                2 if isinstance(b, SpectralDielectric) else 1 if isinstance(b, SpectralPlastic) else 0
            self.types[i] = self._pack_one(i, b)
            self.smooth[i] = b.has_smooth
            self.null[i] = b.is_null
        self.bsdfs = list(bsdfs)
        self.rows = rows

    def _pack_one(self, i, b) -> int:
        """Row ``i``'s scalar parameters; returns its type id."""
        par = self.par[i]
        if isinstance(b, SpectralDiffuse):
            return S_DIFFUSE_TWOSIDED if b.twosided else S_DIFFUSE
        if isinstance(b, SpectralDielectric):
            self.cauchy[i] = (b.A, b.B)
            return S_DIELECTRIC
        if isinstance(b, SpectralConductor):
            return S_CONDUCTOR
        if isinstance(b, SpectralRoughConductor):
            d = b.distr
            par[:4] = d.kind == "ggx", d.alpha_u, d.alpha_v, d.sample_visible
            return S_ROUGHCONDUCTOR
        if isinstance(b, SpectralRoughPlastic):
            d = b.distr
            par[:8] = (b.eta, b.nonlinear, b.inv_eta_2, b.specular_sampling_weight, b.internal_reflectance,
                       d.kind == "ggx", d.alpha_u, d.sample_visible)
            self.tab[i] = b.external_transmittance
            return S_ROUGHPLASTIC
        if isinstance(b, SpectralPlastic):
            par[:5] = b.eta, b.nonlinear, b.inv_eta_2, b.specular_sampling_weight, b.fdr_int
            return S_PLASTIC
        if isinstance(b, SpectralNull):
            return S_NULL
        raise TypeError(f"no compiled spectral BSDF for {type(b).__name__}")

    @property
    def B(self):
        return (self.types, self.cauchy, self.smooth, self.null, self.spec_off, self.jh_on, self.jh, self.par, self.tab,
                self.twosided)


def _unwrapped(b):
    """The BSDF a :class:`SpectralTwoSided` nests (``b`` itself otherwise)."""
    return b.inner if isinstance(b, SpectralTwoSided) else b


def _diffuse_reflectance(b):
    """The Lambertian reflectance of a diffuse BSDF or of a plastic's base (None for others)."""
    if isinstance(b, SpectralDiffuse):
        return b.reflectance
    if isinstance(b, SpectralPlastic):
        return b.rd
    return None


def _is_jh_reflectance(spectrum) -> bool:
    """A plain Jakob–Hanika reflectance (no illuminant factor)."""
    return type(spectrum) is RGBSpectrum and spectrum.illuminant is None


def pack_spectral_bsdfs(view) -> SpectralBSDFTable:
    """The view's BSDFs packed once per view (cached on it)."""
    t = view.__dict__.get("_kernel_bsdfs")
    if t is None:
        t = SpectralBSDFTable(view.bsdfs)
        view.__dict__["_kernel_bsdfs"] = t
    return t


def block_spectra(table: SpectralBSDFTable, lam: np.ndarray) -> np.ndarray:
    """The BSDF spectra at a block's wavelengths ``lam`` (n, C): ``(rows, n, C)``, from row
    ``spec_off[b]`` a diffuse reflectance (unless evaluated in the kernel), then a conductor's
    ``η, k, k_s``, a plastic's ``k_s`` or a dielectric's ``k_s, k_t``."""
    out = np.empty((max(table.rows, 1),) + lam.shape)
    for i, b in enumerate(table.bsdfs):
        b = _unwrapped(b)
        k = table.spec_off[i]
        rd = _diffuse_reflectance(b)
        if rd is not None and not table.jh_on[i]:
            out[k] = rd.eval(lam)
            k += 1
        if isinstance(b, (SpectralConductor, SpectralRoughConductor)):
            out[k], out[k + 1], out[k + 2] = b.eta_s.eval(lam), b.k_s.eval(lam), b.ks.eval(lam)
        elif isinstance(b, SpectralPlastic):
            out[k] = b.ks.eval(lam)
        elif isinstance(b, SpectralDielectric):
            out[k], out[k + 1] = b.ks.eval(lam), b.kt.eval(lam)
    return out


# ---- Spectral BSDFs, one lane -------------------------------------------------------------------

@kernel(inline="always")
def _cauchy1(A, B, lam):
    """:func:`transport.spectral.bsdf.cauchy_eta` (``A`` itself where ``B = 0``)."""
    if B == 0.0:
        return A
    lam_um = lam * 1e-3
    return A + B / (lam_um * lam_um)


@kernel(inline="always")
def _reflectance_row(B, SPEC, b, ln, lam, rf, i):
    """A diffuse BSDF's (or a plastic base's) reflectance at path ``ln``'s wavelengths into
    ``rf[i]``, once per vertex (NEE and BSDF sampling share it); the Jakob–Hanika loop has no
    branch, so it vectorises."""
    t = B[0][b]
    if not (t == S_DIFFUSE or t == S_DIFFUSE_TWOSIDED or t == S_PLASTIC or t == S_ROUGHPLASTIC):
        return
    C = rf.shape[1]
    if B[5][b]:
        jh = B[6]
        c0, c1, c2, scale = jh[b, 0], jh[b, 1], jh[b, 2], jh[b, 3]
        for c in range(C):
            x = lam[ln, c]
            v = (c0 * x + c1) * x + c2
            s = 0.5 + 0.5 * v / math.sqrt(1.0 + v * v)
            rf[i, c] = (s if s > 0.0 else 0.0) * scale
    else:
        k = B[4][b]
        for c in range(C):
            rf[i, c] = SPEC[k, ln, c]


@kernel(inline="always")
def _specular_row(B, b):
    """The spectrum-table row of a plastic's ``k_s`` (after its base's row unless that is
    evaluated in the kernel)."""
    return B[4][b] + (0 if B[5][b] else 1)


@kernel(inline="always")
def _diffuse_scaled(rd, r_int, nonlinear):
    """:func:`transport.bsdfs._diffuse_scale` of one value."""
    return rd / (1.0 - (rd * r_int if nonlinear else r_int))


@kernel(inline="always")
def _prob_lobe(w, a):
    """``a w / (a w + (1 − a)(1 − w))``: plastic's specular probability (``a = F_i``) and
    roughplastic's (``a = 1 − t_i``)."""
    p_s = a * w
    p_d = (1.0 - a) * (1.0 - w)
    return p_s / (p_s + p_d)


@kernel(inline="always")
def _roughconductor_eval1(B, SPEC, b, ln, wix, wiy, wiz, wox, woy, woz, f_out, i):
    """:meth:`SpectralRoughConductor.eval` into ``f_out[i]``; returns the pdf (``_pdf1``)."""
    par = B[7]
    ggx, au, av, vis = par[b, 0] != 0.0, par[b, 1], par[b, 2], par[b, 3] != 0.0
    k = B[4][b]
    hx, hy, hz = _normalize3(wix + wox, wiy + woy, wiz + woz)
    D = mf_D(ggx, au, av, hx, hy, hz)
    g1i = mf_G1(ggx, au, av, wix, wiy, wiz, hx, hy, hz)
    wim = wix * hx + wiy * hy + wiz * hz
    wom = wox * hx + woy * hy + woz * hz
    active = wiz > 0.0 and woz > 0.0 and D != 0.0
    s = D * (g1i * mf_G1(ggx, au, av, wox, woy, woz, hx, hy, hz)) / (4.0 * wiz) if active else 0.0
    for c in range(f_out.shape[1]):
        f_out[i, c] = s * (SPEC[k + 2, ln, c] * fresnel_conductor1(wim, SPEC[k, ln, c], SPEC[k + 1, ln, c])) \
            if active else 0.0
    if not (wiz > 0.0 and woz > 0.0 and wim > 0.0 and wom > 0.0):
        return 0.0
    return D * g1i / (4.0 * wiz) if vis else D * hz / (4.0 * wom)


@kernel(inline="always")
def _plastic_eval1(B, rf, b, wiz, woz, f_out, i):
    """:meth:`SpectralPlastic.eval` into ``f_out[i]``; returns the pdf."""
    par = B[7]
    eta, nonlinear, inv_eta_2, w, fdr = par[b, 0], par[b, 1] != 0.0, par[b, 2], par[b, 3], par[b, 4]
    active = wiz > 0.0 and woz > 0.0
    f_i = fresnel_dielectric1(wiz, eta)[0]
    f_o = fresnel_dielectric1(woz, eta)[0]
    scale = inv_eta_2 * (1.0 - f_i) * (1.0 - f_o) * woz / np.pi
    for c in range(f_out.shape[1]):
        f_out[i, c] = _diffuse_scaled(rf[i, c], fdr, nonlinear) * scale if active else 0.0
    return woz / np.pi * (1.0 - _prob_lobe(w, f_i)) if active else 0.0


@kernel(inline="always")
def _roughplastic_eval1(B, SPEC, rf, b, ln, wix, wiy, wiz, wox, woy, woz, f_out, i):
    """:meth:`SpectralRoughPlastic.eval` into ``f_out[i]``; returns the pdf (``_pdf1``)."""
    par, T = B[7], B[8]
    eta, nonlinear, inv_eta_2, w, r_int = par[b, 0], par[b, 1] != 0.0, par[b, 2], par[b, 3], par[b, 4]
    ggx, alpha, vis = par[b, 5] != 0.0, par[b, 6], par[b, 7] != 0.0
    ci, co = wiz, woz
    C = f_out.shape[1]
    if not (ci > 0.0 and co > 0.0):
        for c in range(C):
            f_out[i, c] = 0.0
        return 0.0
    hx, hy, hz = _normalize3(wix + wox, wiy + woy, wiz + woz)
    D = mf_D(ggx, alpha, alpha, hx, hy, hz)
    F = fresnel_dielectric1(wix * hx + wiy * hy + wiz * hz, eta)[0]
    g1i = mf_G1(ggx, alpha, alpha, wix, wiy, wiz, hx, hy, hz)
    s = F * D * (g1i * mf_G1(ggx, alpha, alpha, wox, woy, woz, hx, hy, hz)) / (4.0 * ci)
    t_i = _lerp_gather(T, b, clip(ci, 0.0, 1.0))
    d = inv_eta_2 / np.pi * co * (t_i * _lerp_gather(T, b, clip(co, 0.0, 1.0)))
    ks = _specular_row(B, b)
    for c in range(C):
        f_out[i, c] = SPEC[ks, ln, c] * s + _diffuse_scaled(rf[i, c], r_int, nonlinear) * d
    ps = _prob_lobe(w, 1.0 - t_i)
    p = D * g1i / (4.0 * ci) if vis else D * hz / (4.0 * (wox * hx + woy * hy + woz * hz))
    return ps * p + (1.0 - ps) * co / np.pi


@kernel(inline="always")
def bsdf_eval_spectral1(B, SPEC, rf, b, ln, wix, wiy, wiz, wox, woy, woz, f_out, i):
    """``f·|cos θo|`` at every wavelength into ``f_out[i]`` and the pdf under λ_0 (local frame);
    non-smooth BSDFs give 0 (:meth:`SpectralBSDF.eval` / ``pdf``). ``rf[i]``: a diffuse BSDF's
    (or plastic base's) reflectance at the path's wavelengths (:func:`_reflectance_row`);
    ``SPEC``: the block's spectrum table at path ``ln``. A twosided BSDF seen from below is
    evaluated with both z components flipped (:class:`SpectralTwoSided`)."""
    if B[9][b] and wiz < 0:
        wiz, woz = -wiz, -woz
    return _bsdf_eval_one_sided1(B, SPEC, rf, b, ln, wix, wiy, wiz, wox, woy, woz, f_out, i)


@kernel(inline="always")
def _bsdf_eval_one_sided1(B, SPEC, rf, b, ln, wix, wiy, wiz, wox, woy, woz, f_out, i):
    """:func:`bsdf_eval_spectral1` without the twosided flip."""
    types = B[0]
    t = types[b]
    C = f_out.shape[1]
    pdf = 0.0
    if t == S_DIFFUSE or t == S_DIFFUSE_TWOSIDED:
        if t == S_DIFFUSE_TWOSIDED and wiz < 0:
            wiz, woz = -wiz, -woz
        ok = wiz > 0 and woz > 0
        cos_o = woz * (1.0 / np.pi) if ok else 0.0
        pdf = woz / np.pi if ok else 0.0
        for c in range(C):
            f_out[i, c] = rf[i, c] * cos_o
    elif t == S_ROUGHCONDUCTOR:
        pdf = _roughconductor_eval1(B, SPEC, b, ln, wix, wiy, wiz, wox, woy, woz, f_out, i)
    elif t == S_PLASTIC:
        pdf = _plastic_eval1(B, rf, b, wiz, woz, f_out, i)
    elif t == S_ROUGHPLASTIC:
        pdf = _roughplastic_eval1(B, SPEC, rf, b, ln, wix, wiy, wiz, wox, woy, woz, f_out, i)
    else:
        for c in range(C):
            f_out[i, c] = 0.0
    return pdf


@kernel(inline="always")
def _roughconductor_sample1(B, SPEC, b, ln, wix, wiy, wiz, u2a, u2b, f_out, pdf_out, i):
    """:meth:`SpectralRoughConductor.sample`; returns ``(wo xyz, valid)``."""
    par = B[7]
    ggx, au, av, vis = par[b, 0] != 0.0, par[b, 1], par[b, 2], par[b, 3] != 0.0
    k = B[4][b]
    C = f_out.shape[1]
    valid = wiz > 0.0
    wox, woy, woz = -wix, -wiy, wiz
    pdf = weight = d = 0.0
    if valid:
        mx, my, mz, pdf_m = mf_sample(ggx, au, av, vis, wix, wiy, wiz, u2a, u2b)
        d = wix * mx + wiy * my + wiz * mz
        wox, woy, woz = 2.0 * d * mx - wix, 2.0 * d * my - wiy, 2.0 * d * mz - wiz
        valid = pdf_m != 0.0 and woz > 0.0 and math.isfinite(pdf_m)
        if vis:
            weight = mf_G1(ggx, au, av, wox, woy, woz, mx, my, mz)
        else:
            weight = (mf_G1(ggx, au, av, wix, wiy, wiz, mx, my, mz) * mf_G1(ggx, au, av, wox, woy, woz, mx, my, mz)
                      * d / (wiz * mz))
        pdf = pdf_m / (4.0 * (wox * mx + woy * my + woz * mz))
        valid = valid and math.isfinite(pdf) and pdf > 0.0
    wp = weight * pdf
    for c in range(C):
        f_out[i, c] = wp * (SPEC[k + 2, ln, c] * fresnel_conductor1(d, SPEC[k, ln, c], SPEC[k + 1, ln, c])) \
            if valid else 0.0
        pdf_out[i, c] = pdf if valid else 0.0
    return wox, woy, woz, valid


@kernel(inline="always")
def _plastic_sample1(B, SPEC, rf, b, ln, wix, wiy, wiz, u1, u2a, u2b, f_out, pdf_out, i):
    """:meth:`SpectralPlastic.sample`; returns ``(wo xyz, delta, valid)``."""
    par = B[7]
    eta, nonlinear, inv_eta_2, w, fdr = par[b, 0], par[b, 1] != 0.0, par[b, 2], par[b, 3], par[b, 4]
    ks = _specular_row(B, b)
    C = f_out.shape[1]
    f_i = fresnel_dielectric1(wiz, eta)[0]
    prob_specular = _prob_lobe(w, f_i)
    sel = u1 < prob_specular
    scale = 0.0
    if sel:
        wox, woy, woz = -wix, -wiy, wiz
        pdf = prob_specular
    else:
        wox, woy, woz = cosine_hemisphere(u2a, u2b)
        cos_pi = woz / np.pi
        pdf = (1.0 - prob_specular) * cos_pi
        scale = inv_eta_2 * (1.0 - f_i) * (1.0 - fresnel_dielectric1(woz, eta)[0]) * cos_pi
    valid = wiz > 0.0 and pdf > 0.0
    for c in range(C):
        if not valid:
            f = 0.0
        elif sel:
            f = SPEC[ks, ln, c] * f_i
        else:
            f = _diffuse_scaled(rf[i, c], fdr, nonlinear) * scale
        f_out[i, c] = f
        pdf_out[i, c] = pdf if valid else 0.0
    return wox, woy, woz, sel and valid, valid


@kernel(inline="always")
def _roughplastic_sample1(B, SPEC, rf, b, ln, wix, wiy, wiz, u1, u2a, u2b, f_out, pdf_out, i):
    """:meth:`SpectralRoughPlastic.sample`; returns ``(wo xyz, valid)``."""
    par, T = B[7], B[8]
    ggx, alpha, vis = par[b, 5] != 0.0, par[b, 6], par[b, 7] != 0.0
    C = f_out.shape[1]
    ci = wiz
    sel = u1 < _prob_lobe(par[b, 3], 1.0 - _lerp_gather(T, b, clip(ci, 0.0, 1.0)))
    wox, woy, woz = cosine_hemisphere(u2a, u2b)
    if sel and ci > 0.0:
        mx, my, mz, _pdf_m = mf_sample(ggx, alpha, alpha, vis, wix, wiy, wiz, u2a, u2b)
        d = wix * mx + wiy * my + wiz * mz
        wox, woy, woz = 2.0 * d * mx - wix, 2.0 * d * my - wiy, 2.0 * d * mz - wiz
    wox = wox if math.isfinite(wox) else 0.0
    woy = woy if math.isfinite(woy) else 0.0
    woz = woz if math.isfinite(woz) else 0.0
    pdf = _roughplastic_eval1(B, SPEC, rf, b, ln, wix, wiy, wiz, wox, woy, woz, f_out, i)
    valid = ci > 0.0 and pdf > 0.0
    for c in range(C):
        if not valid:
            f_out[i, c] = 0.0
        pdf_out[i, c] = pdf if valid else 0.0
    return wox, woy, woz, valid


@kernel(inline="always")
def bsdf_sample_spectral1(B, SPEC, rf, b, ln, lam, wix, wiy, wiz, u1, u2a, u2b, f_out, pdf_out, i):
    """A direction sampled under λ_0 with ``f`` and ``pdf`` at every wavelength into ``f_out[i]``,
    ``pdf_out[i]`` (:meth:`SpectralBSDF.sample`; ``rf`` as :func:`bsdf_eval_spectral1`). Returns
    ``(wo xyz, delta, valid, eta)``. A twosided BSDF seen from below samples with ``wi``'s z
    flipped and flips the sampled ``wo``'s z back."""
    if B[9][b] and wiz < 0:
        wox, woy, woz, delta, valid, eta = _bsdf_sample_one_sided1(B, SPEC, rf, b, ln, lam, wix, wiy, -wiz, u1, u2a,
                                                                   u2b, f_out, pdf_out, i)
        return wox, woy, -woz, delta, valid, eta
    return _bsdf_sample_one_sided1(B, SPEC, rf, b, ln, lam, wix, wiy, wiz, u1, u2a, u2b, f_out, pdf_out, i)


@kernel(inline="always")
def _bsdf_sample_one_sided1(B, SPEC, rf, b, ln, lam, wix, wiy, wiz, u1, u2a, u2b, f_out, pdf_out, i):
    """:func:`bsdf_sample_spectral1` without the twosided flip."""
    types, cauchy, off = B[0], B[1], B[4]
    t = types[b]
    k = off[b]
    C = f_out.shape[1]
    if t == S_DIFFUSE or t == S_DIFFUSE_TWOSIDED:
        wox, woy, woz = cosine_hemisphere(u2a, u2b)
        pdf_ = woz * (1.0 / np.pi)
        if t == S_DIFFUSE_TWOSIDED:
            s = -1.0 if wiz < 0 else 1.0
            valid = wiz * s > 0 and pdf_ > 0
            wox, woy, woz = wox * s, woy * s, woz * s
        else:
            valid = wiz > 0 and pdf_ > 0
        pdf = pdf_ if valid else 0.0
        for c in range(C):
            f_out[i, c] = rf[i, c] * pdf
            pdf_out[i, c] = pdf
        return wox, woy, woz, False, valid, 1.0
    if t == S_DIELECTRIC:
        A, Bc = cauchy[b, 0], cauchy[b, 1]
        eta0 = _cauchy1(A, Bc, lam[ln, 0])
        R0, cos_t0, eta_it0, eta_ti0 = fresnel_dielectric1(wiz, eta0)
        sel_r = u1 <= R0
        if sel_r:
            wox, woy, woz = -wix, -wiy, wiz
        else:
            wox, woy, woz = -eta_ti0 * wix, -eta_ti0 * wiy, cos_t0
        valid = (R0 if sel_r else 1.0 - R0) > 0
        for c in range(C):
            eta_c = _cauchy1(A, Bc, lam[ln, c])
            R, _ct, _eit, eta_ti = fresnel_dielectric1(wiz, eta_c)
            same = eta_c == eta0
            if sel_r:
                f, p = R * SPEC[k, ln, c], R
            elif same:
                f, p = (1.0 - R) * eta_ti * eta_ti * SPEC[k + 1, ln, c], 1.0 - R
            else:
                f, p = 0.0, 0.0
            f_out[i, c] = f if valid else 0.0
            pdf_out[i, c] = p if valid else 0.0
        return wox, woy, woz, True, valid, (1.0 if sel_r else eta_it0)
    if t == S_CONDUCTOR:
        valid = wiz > 0
        c0 = npmax(wiz, 0.0)
        for c in range(C):
            F = fresnel_conductor1(c0, SPEC[k, ln, c], SPEC[k + 1, ln, c])
            f_out[i, c] = SPEC[k + 2, ln, c] * F if valid else 0.0
            pdf_out[i, c] = 1.0 if valid else 0.0
        return -wix, -wiy, wiz, True, valid, 1.0
    if t == S_ROUGHCONDUCTOR:
        wox, woy, woz, valid = _roughconductor_sample1(B, SPEC, b, ln, wix, wiy, wiz, u2a, u2b, f_out, pdf_out, i)
        return wox, woy, woz, False, valid, 1.0
    if t == S_PLASTIC:
        wox, woy, woz, delta, valid = _plastic_sample1(B, SPEC, rf, b, ln, wix, wiy, wiz, u1, u2a, u2b, f_out,
                                                      pdf_out, i)
        return wox, woy, woz, delta, valid, 1.0
    if t == S_ROUGHPLASTIC:
        wox, woy, woz, valid = _roughplastic_sample1(B, SPEC, rf, b, ln, wix, wiy, wiz, u1, u2a, u2b, f_out,
                                                     pdf_out, i)
        return wox, woy, woz, False, valid, 1.0
    for c in range(C):                 # null: straight through
        f_out[i, c] = 1.0
        pdf_out[i, c] = 1.0
    return -wix, -wiy, -wiz, True, True, 1.0


@kernel(_nrt=False)
def k_spectral_bsdf_local(B, SPEC, ids, lam, wi, wo, u, rf, f, pdf, f_s, pdf_s, wo_s, flags):
    """Lane by lane (lane ``i``: BSDF ``ids[i]`` at wavelengths ``lam[i]``): ``eval`` of ``wo`` into
    ``f (n, C)`` and the pdf into ``pdf (n,)``, and a sample from uniforms ``u (n, 3)`` into
    ``f_s, pdf_s (n, C)``, ``wo_s (n, 3)`` and ``flags (n, 2)`` (delta, valid): what the path loop
    calls, for comparison with the numpy BSDFs."""
    for i in range(ids.shape[0]):
        b = ids[i]
        _reflectance_row(B, SPEC, b, i, lam, rf, i)
        pdf[i] = bsdf_eval_spectral1(B, SPEC, rf, b, i, wi[i, 0], wi[i, 1], wi[i, 2], wo[i, 0], wo[i, 1], wo[i, 2],
                                     f, i)
        wox, woy, woz, delta, valid, _eta = bsdf_sample_spectral1(B, SPEC, rf, b, i, lam, wi[i, 0], wi[i, 1],
                                                                  wi[i, 2], u[i, 0], u[i, 1], u[i, 2], f_s, pdf_s, i)
        wo_s[i, 0], wo_s[i, 1], wo_s[i, 2] = wox, woy, woz
        flags[i, 0], flags[i, 1] = delta, valid
