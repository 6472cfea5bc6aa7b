"""Spectral BSDFs: the BSDF triple evaluated under C wavelengths per lane.

Every method takes wavelengths ``lam (n, C)`` next to the local-frame directions ``wi, wo (n, 3)``
(z = shading normal, ``wi`` towards the viewer) and returns per-wavelength arrays ``(n, C)``:

* ``eval(wi, wo, lam)`` — ``f(wi, wo, λ_j)·|cos θo|``;
* ``pdf(wi, wo, lam)`` — the density with which sampling *under wavelength λ_j* would have produced
  ``wo`` (what the hero/SMIS bookkeeping ``p(x̄|λ_j)`` multiplies in, paper §5.2–5.3);
* ``sample(wi, u1, u2, lam)`` — a direction sampled under the driving wavelength ``λ_0`` (lane 0),
  with ``f`` and ``pdf`` under every carried wavelength (:class:`SpectralBSDFSample`).

For delta lobes ``f`` and ``pdf`` are the discrete lobe weights that multiply the common Dirac
(reflect/refract probabilities), so their ratios are the usual sample weights; a dispersive
refraction sends each wavelength to its own direction, so every λ_j whose index differs from
λ_0's gets ``f = pdf = 0`` ("terminate secondary wavelengths").

Parameters come from Mitsuba itself: :func:`from_mitsuba_spectral` reads a BSDF loaded in a
``*_spectral`` variant (``mi.traverse``), so RGB reflectances arrive as Mitsuba's own
Jakob–Hanika coefficients and explicit spectra as they are. Supported: ``diffuse``,
``twosided`` around diffuse, conductor, roughconductor, plastic or roughplastic (one nested BSDF,
:class:`SpectralTwoSided`), ``dielectric`` (optionally dispersive, :class:`SpectralDielectric`),
``conductor`` (smooth, spectral η/k such as ``material='Au'``), ``roughconductor``,
``plastic``, ``roughplastic`` and ``null``.

The microfacet and coating BSDFs reuse the RGB core's wavelength-independent maths
(:mod:`transport.microfacet`, :mod:`transport.fresnel`, ``roughplastic``'s tables): only η/k and
the reflectances depend on λ, so their sampling and pdf are the same under every wavelength.
"""
from __future__ import annotations

import re
from dataclasses import dataclass

import numpy as np

from ..bsdfs import _diffuse_scale, _dot, _lerp_gather, _normalize, _text_field, rough_plastic_tables
from ..errors import UnsupportedPluginError
from ..fresnel import fresnel_conductor, fresnel_diffuse_reflectance, fresnel_dielectric, reflect, reflect_about, \
    refract
from ..microfacet import DISTRIBUTIONS, MicrofacetDistribution
from ..sampling import square_to_cosine_hemisphere
from ..spectra import (LAMBDA_MAX, LAMBDA_MIN, BlackbodySpectrum, ConstantSpectrum, IrregularSpectrum, RGBSpectrum,
                       Spectrum, spectrum_from_mitsuba_params, srgb_model_eval)

__all__ = ["SpectralBSDFSample", "SpectralBSDF", "SpectralDiffuse", "SpectralDielectric",
           "SpectralConductor", "SpectralRoughConductor", "SpectralPlastic", "SpectralRoughPlastic",
           "SpectralNull", "SpectralTwoSided", "from_mitsuba_spectral", "cauchy_eta", "mitsuba_mean"]


@dataclass
class SpectralBSDFSample:
    """A batch of sampled directions (length n) with per-wavelength values (n, C).

    Attributes
    ----------
    wo : (n, 3) local direction sampled under λ_0.
    f : (n, C) ``f·|cos θo|`` under each λ_j (delta lobes: discrete lobe weight).
    pdf : (n, C) pdf of ``wo`` under each λ_j (delta lobes: discrete lobe probability); ``(n, 1)``
        for BSDFs whose sampling does not depend on the wavelength.
    delta : (n,) bool, a delta lobe was sampled.
    valid : (n,) bool.
    eta : (n,) relative IOR of the event under λ_0 (1 for reflection).
    """

    wo: np.ndarray
    f: np.ndarray
    pdf: np.ndarray
    delta: np.ndarray
    valid: np.ndarray
    eta: np.ndarray


class SpectralBSDF:
    """Base class; see the module docstring for the contract."""

    has_smooth = False      # has a non-delta lobe (NEE applies)
    has_delta = False
    is_null = False
    dispersive = False      # pdfs depend on the wavelength

    def eval(self, wi, wo, lam):
        return np.zeros(lam.shape)

    def pdf(self, wi, wo, lam):
        return np.zeros(lam.shape)

    def sample(self, wi, u1, u2, lam) -> SpectralBSDFSample:
        raise NotImplementedError(f"{type(self).__name__} must implement sample()")


class SpectralDiffuse(SpectralBSDF):
    """Lambertian reflection ``R(λ)/π`` (Mitsuba ``diffuse``: black from the back unless two-sided).

    ``R(λ)`` is a :class:`~transport.spectra.Spectrum` (Jakob–Hanika for RGB input).
    """

    has_smooth = True

    def __init__(self, reflectance: Spectrum, twosided: bool = False):
        self.reflectance = reflectance
        self.twosided = bool(twosided)

    def _flip(self, wi, wo):
        if not self.twosided:
            return wi, wo
        s = np.where(wi[:, 2] < 0, -1.0, 1.0)[:, None]
        return wi * s, wo * s

    def eval(self, wi, wo, lam):
        wi, wo = self._flip(wi, wo)
        cos_o = np.where((wi[:, 2] > 0) & (wo[:, 2] > 0), wo[:, 2] * (1.0 / np.pi), 0.0)
        return self.reflectance.eval(lam) * cos_o[:, None]

    def pdf(self, wi, wo, lam):
        wi, wo = self._flip(wi, wo)
        ok = (wi[:, 2] > 0) & (wo[:, 2] > 0)
        p = np.where(ok, wo[:, 2] / np.pi, 0.0)
        return np.broadcast_to(p[:, None], lam.shape)

    def sample(self, wi, u1, u2, lam):
        n = len(wi)
        wo = square_to_cosine_hemisphere(u2)
        pdf_ = wo[:, 2] * (1.0 / np.pi)
        if self.twosided:
            s = np.where(wi[:, 2] < 0, -1.0, 1.0)
            valid = (wi[:, 2] * s > 0) & (pdf_ > 0)
            wo = wo * s[:, None]
        else:
            valid = (wi[:, 2] > 0) & (pdf_ > 0)
        pdf = np.where(valid, pdf_, 0.0)
        f = self.reflectance.eval(lam) * pdf[:, None]                 # R/π·cos θo = R·pdf
        return SpectralBSDFSample(wo, f, pdf[:, None], np.zeros(n, bool), valid, np.ones(n))


def cauchy_eta(A: float, B: float, lam) -> np.ndarray:
    """Cauchy's index ``η(λ) = A + B / λ²`` with λ in µm (``lam`` in nm)."""
    lam_um = np.asarray(lam, dtype=np.float64) * 1e-3
    return A + B / (lam_um * lam_um)


class SpectralDielectric(SpectralBSDF):
    """Smooth dielectric interface (Mitsuba ``dielectric``), optionally dispersive.

    ``η(λ) = A + B/λ_µm²`` (:func:`cauchy_eta`), relative (interior/exterior); ``B = 0`` is the stock
    ``dielectric`` with ``eta = A``. Reflection is chosen with probability ``R(λ_0)`` (Fresnel under
    the driving wavelength), refraction otherwise; radiance transport scales transmission by
    ``η_ti²`` as Mitsuba does.

    Per-wavelength bookkeeping: reflection goes the same way for every λ_j, so
    ``f_j = pdf_j = R(λ_j)``; refraction under λ_0 is reached under λ_j only if ``η(λ_j) = η(λ_0)``
    (``f_j = (1−R_j)·η_ti,j²``, ``pdf_j = 1−R_j``), otherwise ``f_j = pdf_j = 0``. The optional
    ``specular_reflectance`` and ``specular_transmittance`` spectra (``ks``, ``kt``) scale ``f_j``
    of their lobe.
    """

    has_delta = True

    def __init__(self, A: float, B: float = 0.0, specular_reflectance: Spectrum | None = None,
                 specular_transmittance: Spectrum | None = None):
        if not (A > 0) or not np.isfinite(A) or not np.isfinite(B):
            raise ValueError(f"dielectric Cauchy coefficients must be finite with A > 0, got A={A}, B={B}")
        self.A, self.B = float(A), float(B)
        self.dispersive = self.B != 0.0
        # Mitsuba scales the sample weights by them; the lobe choice stays Fresnel's.
        self.ks = ConstantSpectrum(1.0) if specular_reflectance is None else specular_reflectance
        self.kt = ConstantSpectrum(1.0) if specular_transmittance is None else specular_transmittance

    def eta(self, lam):
        return cauchy_eta(self.A, self.B, lam) if self.dispersive else np.full(np.shape(lam), self.A)

    def sample(self, wi, u1, u2, lam):
        n, C = lam.shape
        cos_i = wi[:, 2]
        eta = self.eta(lam)                                          # (n, C)
        R, cos_t, eta_it, eta_ti = fresnel_dielectric(cos_i[:, None], eta)
        sel_r = u1 <= R[:, 0]
        wo = np.where(sel_r[:, None], reflect(wi), refract(wi, cos_t[:, 0], eta_ti[:, 0]))
        T = (1.0 - R) * eta_ti * eta_ti * self.kt.eval(lam)
        same = eta == eta[:, :1]
        f = np.where(sel_r[:, None], R * self.ks.eval(lam), np.where(same, T, 0.0))
        pdf = np.where(sel_r[:, None], R, np.where(same, 1.0 - R, 0.0))
        valid = pdf[:, 0] > 0
        f = np.where(valid[:, None], f, 0.0)
        pdf = np.where(valid[:, None], pdf, 0.0)
        ev = np.where(sel_r, 1.0, eta_it[:, 0])
        return SpectralBSDFSample(wo, f, pdf, np.ones(n, bool), valid, ev)


class SpectralConductor(SpectralBSDF):
    """Smooth conductor (Mitsuba ``conductor``): mirror reflection weighted by
    ``k_s(λ)·F_conductor(cos θi; η(λ), k(λ))``; one-sided. The direction is the same for every
    wavelength, so ``pdf_j = 1`` (the common Dirac) and ``f_j`` carries the spectral weight.
    ``material='none'`` (η = 0, k = 1) is a perfect mirror."""

    has_delta = True

    def __init__(self, eta: Spectrum, k: Spectrum, specular_reflectance: Spectrum):
        self.eta_s, self.k_s, self.ks = eta, k, specular_reflectance

    def sample(self, wi, u1, u2, lam):
        n = len(wi)
        cos_i = wi[:, 2]
        valid = cos_i > 0
        F = fresnel_conductor(np.maximum(cos_i, 0.0)[:, None], self.eta_s.eval(lam), self.k_s.eval(lam))
        f = np.where(valid[:, None], self.ks.eval(lam) * F, 0.0)
        pdf = valid.astype(np.float64)[:, None]
        return SpectralBSDFSample(reflect(wi), f, pdf, np.ones(n, bool), valid, np.ones(n))


def mitsuba_mean(spectrum: Spectrum) -> float:
    """A reflectance's ``mean()`` as Mitsuba's spectral textures define it (what ``plastic`` and
    ``roughplastic`` steer their lobe choice with): uniform: the value; ``irregular``/``regular``:
    the integral over the table's own range divided by that range; ``srgb``: the mean of 16
    equidistant Jakob–Hanika values on [360, 830] nm; ``blackbody``: the integral over its range
    divided by the range."""
    t = type(spectrum)
    if t is ConstantSpectrum:
        return spectrum.value
    if isinstance(spectrum, IrregularSpectrum):
        wl, v = spectrum.wavelengths, spectrum.values
        return float(np.sum(0.5 * (v[1:] + v[:-1]) * np.diff(wl)) / (wl[-1] - wl[0]))
    if t is RGBSpectrum and spectrum.illuminant is None:
        return float(np.mean(srgb_model_eval(spectrum.coeffs, np.linspace(LAMBDA_MIN, LAMBDA_MAX, 16)))
                     * spectrum.scale)
    if t is BlackbodySpectrum:
        lo, hi = spectrum.range
        grid = np.linspace(lo, hi, 20001)
        return float(np.trapezoid(spectrum.eval(grid), grid) / (hi - lo))
    raise ValueError(f"no Mitsuba mean() for a {t.__name__}")


class SpectralRoughConductor(SpectralBSDF):
    """Mitsuba ``roughconductor`` (isotropic or anisotropic α, Beckmann/GGX, optionally visible-
    normal sampling): ``f·cos θo = k_s(λ) F(wi·h; η(λ), k(λ)) D(h) G(wi, wo, h) / (4 cos θi)``,
    one-sided. Sampling and pdf follow :class:`transport.bsdfs.RoughConductor` (wavelength-
    independent); the sample's ``f_j`` is Mitsuba's weight ``F_j·G1(wo, m)`` (visible normals)
    times the pdf."""

    has_smooth = True

    def __init__(self, distr: MicrofacetDistribution, eta: Spectrum, k: Spectrum, specular_reflectance: Spectrum):
        self.distr = distr
        self.eta_s, self.k_s, self.ks = eta, k, specular_reflectance

    def _fresnel(self, cos_theta, lam):
        return self.ks.eval(lam) * fresnel_conductor(cos_theta[:, None], self.eta_s.eval(lam), self.k_s.eval(lam))

    def eval(self, wi, wo, lam):
        cos_i = wi[:, 2]
        active = (cos_i > 0.0) & (wo[:, 2] > 0.0)
        h = _normalize(wi + wo)
        D = self.distr.D(h)
        active &= D != 0.0
        with np.errstate(divide="ignore", invalid="ignore"):
            s = D * self.distr.G(wi, wo, h) / (4.0 * cos_i)
            value = s[:, None] * self._fresnel(_dot(wi, h), lam)
        return np.where(active[:, None], value, 0.0)

    def _pdf1(self, wi, wo):
        cos_i = wi[:, 2]
        m = _normalize(wi + wo)
        active = (cos_i > 0.0) & (wo[:, 2] > 0.0) & (_dot(wi, m) > 0.0) & (_dot(wo, m) > 0.0)
        with np.errstate(divide="ignore", invalid="ignore"):
            if self.distr.sample_visible:
                p = self.distr.D(m) * self.distr.G1(wi, m) / (4.0 * cos_i)
            else:
                p = self.distr.pdf(wi, m) / (4.0 * _dot(wo, m))
        return np.where(active, p, 0.0)

    def pdf(self, wi, wo, lam):
        return np.broadcast_to(self._pdf1(wi, wo)[:, None], lam.shape)

    def sample(self, wi, u1, u2, lam):
        n = len(wi)
        cos_i = wi[:, 2]
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            m, pdf_m = self.distr.sample(wi, u2)
            wo = reflect_about(wi, m)
            valid = (cos_i > 0.0) & (pdf_m != 0.0) & (wo[:, 2] > 0.0) & np.isfinite(pdf_m)
            if self.distr.sample_visible:
                weight = self.distr.G1(wo, m)
            else:
                weight = self.distr.G(wi, wo, m) * _dot(wi, m) / (cos_i * m[:, 2])
            pdf = pdf_m / (4.0 * _dot(wo, m))
            f = (weight * pdf)[:, None] * self._fresnel(_dot(wi, m), lam)
        valid &= np.isfinite(pdf) & (pdf > 0.0)
        f = np.where(valid[:, None], f, 0.0)
        pdf = np.where(valid, pdf, 0.0)
        return SpectralBSDFSample(wo, f, pdf[:, None], np.zeros(n, bool), valid, np.ones(n))


class SpectralPlastic(SpectralBSDF):
    """Mitsuba ``plastic``: a diffuse base ``R_d(λ)`` under a smooth dielectric coating of scalar
    relative index ``η``, one-sided (:class:`transport.bsdfs.Plastic` per wavelength). The lobe
    choice (``w_s`` from the reflectances' Mitsuba means, :func:`mitsuba_mean`, and ``F(cos θi)``)
    is wavelength-independent: a specular sample has ``f_j = k_s(λ_j) F_i``, ``pdf = p_spec``; a
    diffuse one ``f_j = R_d(λ_j)/(1 − F_dr) · (1 − F_i)(1 − F_o) cos θo/(π η²)``."""

    has_smooth = True
    has_delta = True

    def __init__(self, diffuse_reflectance: Spectrum, specular_reflectance: Spectrum | None, eta: float,
                 nonlinear: bool = False):
        if not (np.isfinite(eta) and eta > 0):
            raise ValueError(f"plastic: relative index eta must be finite and > 0, got {eta}")
        self.rd = diffuse_reflectance
        self.ks = ConstantSpectrum(1.0) if specular_reflectance is None else specular_reflectance
        self.eta = float(eta)
        self.nonlinear = bool(nonlinear)
        self.inv_eta_2 = 1.0 / (self.eta * self.eta)
        s_mean = 1.0 if specular_reflectance is None else mitsuba_mean(specular_reflectance)
        d_mean = mitsuba_mean(diffuse_reflectance)
        if not d_mean + s_mean > 0:
            raise ValueError("plastic: the diffuse and specular reflectances must not both average to 0")
        self.specular_sampling_weight = s_mean / (d_mean + s_mean)
        self.fdr_int = float(fresnel_diffuse_reflectance(1.0 / self.eta))

    def _prob_specular(self, f_i):
        w = self.specular_sampling_weight
        p_s, p_d = f_i * w, (1.0 - f_i) * (1.0 - w)
        with np.errstate(divide="ignore", invalid="ignore"):
            return p_s / (p_s + p_d)

    def _diffuse(self, lam, r_int, scale):
        """``R_d(λ)`` over ``1 − R_int`` (or ``1 − R_d R_int``, nonlinear) times ``scale (n,)``."""
        return _diffuse_scale(self.rd.eval(lam), r_int, self.nonlinear) * scale[:, None]

    def eval(self, wi, wo, lam):
        active = (wi[:, 2] > 0.0) & (wo[:, 2] > 0.0)
        f_i = fresnel_dielectric(wi[:, 2], self.eta)[0]
        f_o = fresnel_dielectric(wo[:, 2], self.eta)[0]
        value = self._diffuse(lam, self.fdr_int, self.inv_eta_2 * (1.0 - f_i) * (1.0 - f_o) * wo[:, 2] / np.pi)
        return np.where(active[:, None], value, 0.0)

    def pdf(self, wi, wo, lam):
        active = (wi[:, 2] > 0.0) & (wo[:, 2] > 0.0)
        f_i = fresnel_dielectric(wi[:, 2], self.eta)[0]
        p = np.where(active, wo[:, 2] / np.pi * (1.0 - self._prob_specular(f_i)), 0.0)
        return np.broadcast_to(p[:, None], lam.shape)

    def sample(self, wi, u1, u2, lam):
        active = wi[:, 2] > 0.0
        f_i = fresnel_dielectric(wi[:, 2], self.eta)[0]
        prob_specular = self._prob_specular(f_i)
        sel = u1 < prob_specular
        wo_d = square_to_cosine_hemisphere(u2)
        f_o = fresnel_dielectric(wo_d[:, 2], self.eta)[0]
        cos_pi = wo_d[:, 2] / np.pi
        f_diff = self._diffuse(lam, self.fdr_int, self.inv_eta_2 * (1.0 - f_i) * (1.0 - f_o) * cos_pi)
        f_spec = self.ks.eval(lam) * f_i[:, None]
        wo = np.where(sel[:, None], reflect(wi), wo_d)
        pdf = np.where(sel, prob_specular, (1.0 - prob_specular) * cos_pi)
        valid = active & (pdf > 0.0)
        f = np.where(valid[:, None], np.where(sel[:, None], f_spec, f_diff), 0.0)
        pdf = np.where(valid, pdf, 0.0)
        return SpectralBSDFSample(wo, f, pdf[:, None], sel & valid, valid, np.ones(len(wi)))


class SpectralRoughPlastic(SpectralPlastic):
    """Mitsuba ``roughplastic`` (isotropic α): :class:`transport.bsdfs.RoughPlastic` per
    wavelength, ``f·cos θo = k_s(λ) F(wi·h, η) D G/(4 cos θi) + R_d(λ)/(1 − R_int) · cos θo t(cos θi)
    t(cos θo)/(π η²)`` with the RGB core's tables ``t``, ``R_int`` (η is scalar, so they do not
    depend on λ); lobe choice, sampled direction and pdf are wavelength-independent, and the
    sample's ``f_j`` is ``eval`` at every wavelength."""

    has_delta = False

    def __init__(self, distr: MicrofacetDistribution, diffuse_reflectance: Spectrum,
                 specular_reflectance: Spectrum | None, eta: float, nonlinear: bool = False):
        super().__init__(diffuse_reflectance, specular_reflectance, eta, nonlinear)
        if self.eta == 1.0:
            raise ValueError("roughplastic: eta must differ from 1 (int_ior == ext_ior)")
        if not distr.is_isotropic:
            raise ValueError("roughplastic: the microfacet distribution must be isotropic")
        self.distr = distr
        self.external_transmittance, self.internal_reflectance = rough_plastic_tables(distr.kind, distr.alpha_u,
                                                                                      self.eta)

    def _t(self, mu):
        return _lerp_gather(self.external_transmittance, mu)

    def _prob_specular_t(self, t_i):
        w = self.specular_sampling_weight
        p_s, p_d = (1.0 - t_i) * w, t_i * (1.0 - w)
        with np.errstate(divide="ignore", invalid="ignore"):
            return p_s / (p_s + p_d)

    def eval(self, wi, wo, lam):
        ci, co = wi[:, 2], wo[:, 2]
        active = (ci > 0.0) & (co > 0.0)
        h = _normalize(wi + wo)
        with np.errstate(divide="ignore", invalid="ignore"):
            F = fresnel_dielectric(_dot(wi, h), self.eta)[0]
            s = F * self.distr.D(h) * self.distr.G(wi, wo, h) / (4.0 * ci)
            t = self._t(np.clip(ci, 0.0, 1.0)) * self._t(np.clip(co, 0.0, 1.0))
            value = (self.ks.eval(lam) * s[:, None]
                     + self._diffuse(lam, self.internal_reflectance, self.inv_eta_2 / np.pi * co * t))
        return np.where(active[:, None], value, 0.0)

    def _pdf1(self, wi, wo):
        ci, co = wi[:, 2], wo[:, 2]
        active = (ci > 0.0) & (co > 0.0)
        prob_specular = self._prob_specular_t(self._t(np.clip(ci, 0.0, 1.0)))
        h = _normalize(wi + wo)
        with np.errstate(divide="ignore", invalid="ignore"):
            if self.distr.sample_visible:
                p = self.distr.D(h) * self.distr.G1(wi, h) / (4.0 * ci)
            else:
                p = self.distr.pdf(wi, h) / (4.0 * _dot(wo, h))
            result = prob_specular * p + (1.0 - prob_specular) * co / np.pi
        return np.where(active, result, 0.0)

    def pdf(self, wi, wo, lam):
        return np.broadcast_to(self._pdf1(wi, wo)[:, None], lam.shape)

    def sample(self, wi, u1, u2, lam):
        n = len(wi)
        ci = wi[:, 2]
        sel = u1 < self._prob_specular_t(self._t(np.clip(ci, 0.0, 1.0)))
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            wo = square_to_cosine_hemisphere(u2)
            spec = np.flatnonzero(sel & (ci > 0.0))
            if spec.size:
                wo[spec] = reflect_about(wi[spec], self.distr.sample(wi[spec], u2[spec])[0])
            wo = np.where(np.isfinite(wo), wo, 0.0)
            pdf = self._pdf1(wi, wo)
        valid = (ci > 0.0) & (pdf > 0.0)
        f = np.where(valid[:, None], self.eval(wi, wo, lam), 0.0)
        pdf = np.where(valid, pdf, 0.0)
        return SpectralBSDFSample(wo, f, pdf[:, None], np.zeros(n, bool), valid, np.ones(n))


class SpectralNull(SpectralBSDF):
    """Mitsuba ``null``: an index-matched boundary; the integrator passes through it."""

    is_null = True

    def sample(self, wi, u1, u2, lam):
        n = len(wi)
        return SpectralBSDFSample(-wi, np.ones(lam.shape), np.ones(lam.shape), np.ones(n, bool),
                                  np.ones(n, bool), np.ones(n))


class SpectralTwoSided(SpectralBSDF):
    """Mitsuba ``twosided`` around one BSDF (used on both sides): for ``wi`` below the surface the
    z components of ``wi`` and ``wo`` are flipped and the nested BSDF evaluated or sampled there
    (the sampled ``wo`` flipped back), as ``src/bsdfs/twosided.cpp``; ``wi.z = 0`` gives 0."""

    def __init__(self, inner: SpectralBSDF):
        self.inner = inner
        self.has_smooth, self.has_delta = inner.has_smooth, inner.has_delta
        self.dispersive = inner.dispersive

    @staticmethod
    def _flip(wi, wo):
        s = np.where(wi[:, 2] < 0, -1.0, 1.0)
        wi = np.stack([wi[:, 0], wi[:, 1], wi[:, 2] * s], 1)
        return wi, None if wo is None else np.stack([wo[:, 0], wo[:, 1], wo[:, 2] * s], 1), s

    def eval(self, wi, wo, lam):
        wi_f, wo_f, _s = self._flip(wi, wo)
        return self.inner.eval(wi_f, wo_f, lam)

    def pdf(self, wi, wo, lam):
        wi_f, wo_f, _s = self._flip(wi, wo)
        return self.inner.pdf(wi_f, wo_f, lam)

    def sample(self, wi, u1, u2, lam):
        wi_f, _wo, s = self._flip(wi, None)
        bs = self.inner.sample(wi_f, u1, u2, lam)
        bs.wo = np.stack([bs.wo[:, 0], bs.wo[:, 1], bs.wo[:, 2] * s], 1)
        return bs


class _NestedBSDF:
    """The BSDF nested in a Mitsuba ``twosided`` as :func:`_coated_or_rough` reads one: its
    description (dedented out of the twosided's), the twosided's id, and ``eval`` (from the front
    side the twosided's eval is the nested BSDF's)."""

    def __init__(self, twosided, text):
        self._twosided, self._text = twosided, text

    def id(self):
        return self._twosided.id()

    def __str__(self):
        return self._text

    def eval(self, ctx, si, wo):
        return self._twosided.eval(ctx, si, wo)


def _twosided(mbsdf, params, where) -> SpectralBSDF:
    """A ``twosided`` with one nested diffuse, conductor, roughconductor, plastic or roughplastic."""
    cls = "TwoSidedBRDF"
    label = f"bsdf {mbsdf.id()!r}: " if mbsdf.id() else ""
    if any(k.startswith("brdf_1.") for k in params):
        raise UnsupportedPluginError(cls, where, f"{label}a twosided with two different BSDFs is not supported in "
                                                 "spectral mode; nest one BSDF (Mitsuba then uses it on both sides)")
    text = str(mbsdf)
    m = re.search(r"^  brdf\[0\] = (\w+)\[\n(.*?)^  \],?\n  brdf\[1\]", text, flags=re.M | re.S)
    inner_cls = m.group(1) if m else ""
    inner = {k[len("brdf_0."):]: v for k, v in params.items() if k.startswith("brdf_0.")}
    if inner_cls == "SmoothDiffuse" and all(k.startswith("reflectance") for k in inner):
        return SpectralDiffuse(_spectrum(inner, "reflectance", cls, where), twosided=True)
    if inner_cls == "SmoothConductor":
        return SpectralTwoSided(_conductor(inner, cls, where))
    if inner_cls in ("RoughConductor", "SmoothPlastic", "RoughPlastic"):
        body = "\n".join(line[2:] for line in m.group(2).splitlines())
        return SpectralTwoSided(_coated_or_rough(_NestedBSDF(mbsdf, f"{inner_cls}[\n{body}\n]"), inner_cls, inner,
                                                 where))
    raise UnsupportedPluginError(cls, where, f"{label}spectral mode supports twosided around one diffuse, conductor, "
                                             f"roughconductor, plastic or roughplastic (nested: {inner_cls or '?'})")


def _conductor(params, cls, where) -> SpectralConductor:
    """A smooth ``conductor`` from its traversed parameters."""
    extra = [k for k in params if not k.startswith(("eta.", "k.", "specular_reflectance."))]
    if extra:
        raise UnsupportedPluginError(cls, where, f"spectral conductor: unsupported parameters {extra}")
    return SpectralConductor(_spectrum(params, "eta", cls, where), _spectrum(params, "k", cls, where),
                             _spectrum(params, "specular_reflectance", cls, where))


def from_mitsuba_spectral(mbsdf, *, where: str = "", cauchy_b: float = 0.0) -> SpectralBSDF:
    """Build the spectral BSDF of a Mitsuba BSDF loaded in a ``*_spectral`` variant.

    Parameters
    ----------
    mbsdf : mitsuba BSDF
    where : str
        Scene file (for error messages).
    cauchy_b : float
        Dispersion of a ``dielectric`` (Cauchy B in µm²); the stock ``eta`` is the Cauchy A.

    Raises
    ------
    UnsupportedPluginError
        For BSDF plugins or parameter layouts the spectral renderer does not implement.
    """
    import mitsuba as mi

    cls = mbsdf.class_name()
    params = dict(mi.traverse(mbsdf))
    if cls == "SmoothDiffuse":
        return SpectralDiffuse(_spectrum(params, "reflectance", cls, where))
    if cls == "TwoSidedBRDF" and "BlendBSDF[" in str(mbsdf):
        cls = "BlendBSDF"                        # twosided(blendbsdf): refused as the blend below
    if cls == "TwoSidedBRDF":
        return _twosided(mbsdf, params, where)
    if cls == "SmoothDielectric":
        colours = ("specular_reflectance", "specular_transmittance")
        extra = [k for k in params if k != "eta" and not k.startswith(tuple(c + "." for c in colours))]
        if extra:
            raise UnsupportedPluginError(cls, where, f"spectral dielectric: unsupported parameters {extra}")
        ks, kt = (_spectrum(params, c, cls, where) if any(k.startswith(c + ".") for k in params) else None
                  for c in colours)
        return SpectralDielectric(float(params["eta"]), float(cauchy_b), ks, kt)
    if cls == "Null":
        return SpectralNull()
    if cls == "SmoothConductor":
        return _conductor(params, cls, where)
    if cls in ("RoughConductor", "SmoothPlastic", "RoughPlastic"):
        return _coated_or_rough(mbsdf, cls, params, where)
    if cls in ("RoughDielectric", "BlendBSDF", "MaskBSDF"):
        raise UnsupportedPluginError(cls, where, "the spectral methods do not render it (the RGB path tracer "
                                                 f"'pt' does); {SUPPORTED}")
    raise UnsupportedPluginError(cls, where, SUPPORTED)


SUPPORTED = ("spectral BSDFs supported: diffuse, twosided (around one diffuse, conductor, roughconductor, plastic "
             "or roughplastic), dielectric (Cauchy-dispersive), conductor, "
             "roughconductor, plastic, roughplastic, null")
_CONSTANT = "give a constant spectrum (uniform, rgb, irregular, regular, blackbody): textures are not supported"


def _spectrum(params, prefix, cls, where, label=None) -> Spectrum:
    """The spectrum in slot ``prefix``; ``label`` (the BSDF's id, or "") words the refusal of a
    texture with its slot and the forms that work."""
    try:
        return spectrum_from_mitsuba_params(params, prefix)
    except ValueError as exc:
        detail = str(exc) if label is None else f"{label}parameter {prefix!r}: {exc}; {_CONSTANT}"
        raise UnsupportedPluginError(cls, where, detail) from None


def _coated_or_rough(mbsdf, cls, params, where) -> SpectralBSDF:
    """``roughconductor``, ``plastic`` or ``roughplastic`` from a spectral-variant Mitsuba BSDF."""
    text = str(mbsdf)
    label = f"bsdf {mbsdf.id()!r}: " if mbsdf.id() else ""

    def fail(detail):
        raise UnsupportedPluginError(cls, where, label + detail)

    def slot(name, default=None):
        if not any(k.startswith(name + ".") for k in params):
            if default is None and re.search(rf"^  {name} = ", text, flags=re.M):
                fail(f"parameter {name!r} has a form the spectral core cannot read; {_CONSTANT}")
            return default
        return _spectrum(params, name, cls, where, label)

    def number(name):
        v = params.get(name + ".value", params.get(name))
        keys = [k for k in params if k == name or k.startswith(name + ".")]
        if v is None or keys not in ([name], [name + ".value"]) or np.size(v) != 1:
            fail(f"parameter {name!r} is a texture {keys}; give a constant <float name={name!r}>")
        return float(np.ravel(v)[0])

    def flag(name):
        v = _text_field(text, name)
        if v not in ("0", "1"):
            fail(f"cannot read the {name!r} flag from Mitsuba's description")
        return v == "1"

    def distribution(alpha_u, alpha_v):
        kind = _text_field(text, "distribution")
        if kind not in DISTRIBUTIONS:
            fail(f"unknown microfacet distribution {kind!r}; use 'beckmann' or 'ggx'")
        if alpha_u != alpha_v:
            fail(f"anisotropic roughness (alpha_u={alpha_u:g} != alpha_v={alpha_v:g}) is not supported in spectral "
                 "mode; give one isotropic 'alpha'")
        return MicrofacetDistribution(kind, alpha_u, alpha_v, flag("sample_visible"))

    allowed = {"RoughConductor": ("eta", "k", "specular_reflectance", "alpha", "alpha_u", "alpha_v"),
               "SmoothPlastic": ("eta", "diffuse_reflectance", "specular_reflectance"),
               "RoughPlastic": ("eta", "diffuse_reflectance", "specular_reflectance", "alpha")}[cls]
    extra = [k for k in params if k.split(".")[0] not in allowed]
    if extra:
        fail(f"unsupported parameters {extra}")
    try:
        if cls == "RoughConductor":
            au = av = number("alpha") if any(k.split(".")[0] == "alpha" for k in params) else None
            if au is None:
                au, av = number("alpha_u"), number("alpha_v")
            ours = SpectralRoughConductor(distribution(au, av), slot("eta"), slot("k"),
                                          slot("specular_reflectance", ConstantSpectrum(1.0)))
        else:
            rd, ks = slot("diffuse_reflectance"), slot("specular_reflectance", None)
            if cls == "SmoothPlastic":
                ours = SpectralPlastic(rd, ks, number("eta"), flag("nonlinear"))
            else:
                alpha = number("alpha")
                ours = SpectralRoughPlastic(distribution(alpha, alpha), rd, ks, number("eta"), flag("nonlinear"))
    except ValueError as exc:
        if isinstance(exc, UnsupportedPluginError):
            raise
        fail(f"{exc}; {_CONSTANT}")
    if not _evaluates_as_mitsuba(mbsdf, ours):
        fail("its spectra do not evaluate as Mitsuba's (a blackbody with wavelength_min/max, which Mitsuba does "
             "not expose, is read as 360-830 nm): give that spectrum as irregular or regular values")
    return ours


#: Probe of :func:`_evaluates_as_mitsuba`: two incident/outgoing pairs near the specular peak, at
#: wavelengths that include both ends of the visible range.
_PROBE_WI = np.array([[0.3, 0.1, 0.95], [0.5, -0.2, 0.8]])
_PROBE_WO = np.array([[-0.25, -0.05, 0.96], [-0.3, 0.3, 0.9]])
_PROBE_LAM = np.array([[361.0, 450.0, 560.0, 829.0], [380.0, 500.0, 650.0, 800.0]])


def _evaluates_as_mitsuba(mbsdf, ours, rtol: float = 1e-3) -> bool:
    """``ours.eval`` equals the Mitsuba BSDF's own ``eval`` (float32) at the probe directions and
    wavelengths: a spectrum read from ``mi.traverse`` that differs from what Mitsuba evaluates is
    refused at load instead of rendering a wrong image."""
    import mitsuba as mi
    wi = _PROBE_WI / np.linalg.norm(_PROBE_WI, axis=1, keepdims=True)
    wo = _PROBE_WO / np.linalg.norm(_PROBE_WO, axis=1, keepdims=True)
    f = ours.eval(wi, wo, _PROBE_LAM)
    ref = np.zeros_like(f)
    ctx = mi.BSDFContext()
    for i in range(len(wi)):
        si = mi.SurfaceInteraction3f()
        si.wi = mi.Vector3f(*wi[i])
        si.wavelengths = mi.Spectrum(*_PROBE_LAM[i])
        ref[i] = np.array(mbsdf.eval(ctx, si, mi.Vector3f(*wo[i])), dtype=np.float64).ravel()
    return bool(np.all(np.abs(f - ref) <= rtol * np.abs(ref).max() + 1e-7))


_ = ConstantSpectrum  # re-exported type used by callers building BSDFs by hand
