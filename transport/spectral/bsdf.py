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
``twosided(diffuse)``, ``dielectric`` (optionally dispersive, :class:`SpectralDielectric`),
``conductor`` (smooth, spectral η/k such as ``material='Au'``) and ``null``.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import UnsupportedPluginError
from ..fresnel import fresnel_conductor, fresnel_dielectric, reflect, refract
from ..sampling import square_to_cosine_hemisphere
from ..spectra import ConstantSpectrum, Spectrum, spectrum_from_mitsuba_params

__all__ = ["SpectralBSDFSample", "SpectralBSDF", "SpectralDiffuse", "SpectralDielectric",
           "SpectralConductor", "SpectralNull", "from_mitsuba_spectral", "cauchy_eta"]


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
    (``f_j = (1−R_j)·η_ti,j²``, ``pdf_j = 1−R_j``), otherwise ``f_j = pdf_j = 0``.
    """

    has_delta = True

    def __init__(self, A: float, B: float = 0.0):
        if not (A > 0) or not np.isfinite(A) or not np.isfinite(B):
            raise ValueError(f"dielectric Cauchy coefficients must be finite with A > 0, got A={A}, B={B}")
        self.A, self.B = float(A), float(B)
        self.dispersive = self.B != 0.0

    def eta(self, lam):
        return cauchy_eta(self.A, self.B, lam) if self.dispersive else np.full(np.shape(lam), self.A)

    def sample(self, wi, u1, u2, lam):
        n, C = lam.shape
        cos_i = wi[:, 2]
        eta = self.eta(lam)                                          # (n, C)
        R, cos_t, eta_it, eta_ti = fresnel_dielectric(cos_i[:, None], eta)
        sel_r = u1 <= R[:, 0]
        wo = np.where(sel_r[:, None], reflect(wi), refract(wi, cos_t[:, 0], eta_ti[:, 0]))
        T = (1.0 - R) * eta_ti * eta_ti
        same = eta == eta[:, :1]
        f = np.where(sel_r[:, None], R, np.where(same, T, 0.0))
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


class SpectralNull(SpectralBSDF):
    """Mitsuba ``null``: an index-matched boundary; the integrator passes through it."""

    is_null = True

    def sample(self, wi, u1, u2, lam):
        n = len(wi)
        return SpectralBSDFSample(-wi, np.ones(lam.shape), np.ones(lam.shape), np.ones(n, bool),
                                  np.ones(n, bool), np.ones(n))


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
        keys = sorted(params)
        if keys and all(k.startswith("brdf_0.reflectance") for k in keys) and "brdf_1" not in str(mbsdf):
            return SpectralDiffuse(_spectrum(params, "brdf_0.reflectance", cls, where), twosided=True)
        raise UnsupportedPluginError(cls, where, "spectral mode supports twosided only around one diffuse BSDF")
    if cls == "SmoothDielectric":
        extra = [k for k in params if k not in ("eta",)]
        if extra:
            raise UnsupportedPluginError(cls, where, f"spectral dielectric: unsupported parameters {extra}")
        return SpectralDielectric(float(params["eta"]), float(cauchy_b))
    if cls == "Null":
        return SpectralNull()
    if cls == "SmoothConductor":
        extra = [k for k in params if not k.startswith(("eta.", "k.", "specular_reflectance."))]
        if extra:
            raise UnsupportedPluginError(cls, where, f"spectral conductor: unsupported parameters {extra}")
        return SpectralConductor(_spectrum(params, "eta", cls, where), _spectrum(params, "k", cls, where),
                                 _spectrum(params, "specular_reflectance", cls, where))
    if cls in ("RoughDielectric", "BlendBSDF", "MaskBSDF"):
        raise UnsupportedPluginError(cls, where, "the spectral methods do not render it (the RGB path tracer "
                                                 "'pt' does); spectral BSDFs supported: diffuse, twosided(diffuse), "
                                                 "dielectric (Cauchy-dispersive), conductor, null")
    raise UnsupportedPluginError(cls, where, "spectral BSDFs supported: diffuse, twosided(diffuse), "
                                             "dielectric (Cauchy-dispersive), conductor, null")


def _spectrum(params, prefix, cls, where) -> Spectrum:
    try:
        return spectrum_from_mitsuba_params(params, prefix)
    except ValueError as exc:
        raise UnsupportedPluginError(cls, where, str(exc)) from None


_ = ConstantSpectrum  # re-exported type used by callers building BSDFs by hand
