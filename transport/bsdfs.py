"""Batched BSDFs matching Mitsuba 3.9.1's ``scalar_rgb`` plugins: ``diffuse``, ``conductor``,
``roughconductor``, ``dielectric``, ``thindielectric``, ``roughdielectric``, ``plastic``,
``roughplastic``, ``twosided``, ``blendbsdf``, ``mask`` and ``null``.

Every method works on whole batches in the local shading frame (z = shading normal): ``wi`` points
towards the viewer, ``wo`` towards the light (Mitsuba's convention), all float64 ``(n, 3)``.

* :meth:`BSDF.eval` returns ``f(wi, wo)·|cos θo|`` ``(n, 3)`` like Mitsuba's ``eval`` (0 for delta
  lobes).
* :meth:`BSDF.pdf` returns the solid-angle density ``(n,)`` with which :meth:`BSDF.sample` draws
  ``wo`` through its non-delta lobes, including the lobe-selection probability.
* :meth:`BSDF.sample` takes its uniforms ``u1 (n,)`` (lobe choice) and ``u2 (n, 2)`` (direction)
  and returns a :class:`BSDFSample`.

Colour-valued parameters are ``(3,)`` RGB float64 attributes, read through :meth:`BSDF._colour`, so a
spectral mode can substitute per-wavelength values by overriding that one method.
:func:`from_mitsuba` builds ours from a Mitsuba BSDF object; anything it cannot reproduce exactly
raises :class:`~transport.errors.UnsupportedPluginError`.

The formulas are those of ``src/bsdfs/*.cpp`` and ``include/mitsuba/render/{microfacet,fresnel}.h``
(summarised in ``shared/mitsuba/NOTES.md`` §2). The paper (West et al. 2020) uses these BSDFs only
as the ``f_s`` in its path integrals (eq. 1); its estimators never change them.
"""
from __future__ import annotations

import contextvars
import functools
import re
from dataclasses import dataclass

import numpy as np

from .errors import RGB_UNRENDERABLE_SPECTRA, UnsupportedPluginError, rgb_spectrum_detail, xml_plugin_name
from .fresnel import (fresnel_conductor, fresnel_dielectric, fresnel_diffuse_reflectance, reflect,
                      reflect_about, refract, refract_about)
from .microfacet import DISTRIBUTIONS, MicrofacetDistribution, eval_reflectance, eval_transmittance, \
    square_to_uniform_disk_concentric

__all__ = [
    "BSDF", "BSDFSample", "Diffuse", "Conductor", "RoughConductor", "Dielectric", "ThinDielectric", "Plastic",
    "RoughPlastic", "RoughDielectric", "TwoSided", "BlendBSDF", "Mask", "Null", "from_mitsuba",
    "square_to_cosine_hemisphere",
    "ROUGH_TRANSMITTANCE_RES", "IOR_AIR", "IOR_BK7", "IOR_POLYPROPYLENE",
]

IOR_AIR = 1.000277                 # Mitsuba's 'air' (include/mitsuba/render/ior.h)
IOR_BK7 = 1.5046                   # 'bk7', dielectric's default int_ior
IOR_POLYPROPYLENE = 1.49           # 'polypropylene', plastic's default int_ior
ROUGH_TRANSMITTANCE_RES = 64       # MI_ROUGH_TRANSMITTANCE_RES: entries of roughplastic's t(μ) table


# ---- Helper functions ------------------------------------------------------------------------

def square_to_cosine_hemisphere(u):
    """Cosine-weighted hemisphere direction from ``u (n, 2)`` via the concentric disk map, exactly as
    Mitsuba's ``warp::square_to_cosine_hemisphere`` (density ``cos θ / π``)."""
    p = square_to_uniform_disk_concentric(u)
    z = np.sqrt(np.maximum(1.0 - p[:, 0] ** 2 - p[:, 1] ** 2, 0.0))
    return np.stack([p[:, 0], p[:, 1], z], axis=1)


def _dot(a, b):
    return np.einsum("ij,ij->i", a, b)


def _normalize(v):
    n = np.sqrt(_dot(v, v))
    with np.errstate(divide="ignore", invalid="ignore"):
        return v / n[:, None]


def _flip_z(v):
    return v * np.array([1.0, 1.0, -1.0])


def _rgb(owner: str, name: str, value) -> np.ndarray:
    """Validate a colour parameter: a scalar or 3 finite RGB values -> ``(3,)`` float64."""
    arr = np.asarray(value, dtype=np.float64).ravel()
    if arr.size == 1:
        arr = np.repeat(arr, 3)
    if arr.size != 3:
        raise ValueError(f"{owner}: {name!r} must be a scalar or 3 RGB values, got {arr.size} values")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{owner}: {name!r} must be finite, got {arr.tolist()}")
    return arr


def _positive(owner: str, name: str, value) -> float:
    v = float(value)
    if not (np.isfinite(v) and v > 0.0):
        raise ValueError(f"{owner}: {name!r} must be a positive finite number, got {value!r}")
    return v


@dataclass
class BSDFSample:
    """Result of :meth:`BSDF.sample` (pbrt's ``BSDFSample``, Mitsuba's ``BSDFSample3f`` + weight).

    Attributes
    ----------
    wo : (n, 3) ndarray
        Sampled direction towards the light (local frame).
    weight : (n, 3) ndarray
        ``eval/pdf`` for smooth samples, the delta lobe's weight for delta samples, 0 where invalid.
    pdf : (n,) ndarray
        Solid-angle pdf of ``wo``; for delta lobes the discrete probability of the lobe (as Mitsuba).
    eta : (n,) ndarray
        Relative IOR of the sampled event (1 for reflection), as Mitsuba's ``bs.eta``.
    delta : (n,) bool ndarray
        The sampled lobe is a delta (specular) lobe.
    valid : (n,) bool ndarray
        Sampling succeeded (``weight`` is 0 where it did not).
    """
    wo: np.ndarray
    weight: np.ndarray
    pdf: np.ndarray
    eta: np.ndarray
    delta: np.ndarray
    valid: np.ndarray

    @classmethod
    def empty(cls, n: int) -> "BSDFSample":
        return cls(np.zeros((n, 3)), np.zeros((n, 3)), np.zeros(n), np.ones(n),
                   np.zeros(n, dtype=bool), np.zeros(n, dtype=bool))

    def _finish(self) -> "BSDFSample":
        """Zero weight and pdf where invalid, so no NaN from masked-out lanes leaks out."""
        v = self.valid
        self.weight = np.where(v[:, None], self.weight, 0.0)
        self.pdf = np.where(v, self.pdf, 0.0)
        self.wo = np.where(v[:, None], self.wo, 0.0)
        self.eta = np.where(v, self.eta, 1.0)
        self.delta = self.delta & v
        return self

    def take(self, idx, n: int, into: "BSDFSample | None" = None) -> "BSDFSample":
        """Scatter this (sub-batch) sample into rows ``idx`` of a batch of size ``n``."""
        out = BSDFSample.empty(n) if into is None else into
        for f in ("wo", "weight", "pdf", "eta", "delta", "valid"):
            getattr(out, f)[idx] = getattr(self, f)
        return out


class BSDF:
    """Base class: batched ``eval`` / ``pdf`` / ``sample`` / ``albedo`` in the local frame.

    Subclasses set :attr:`plugin` (the Mitsuba plugin name), :attr:`has_smooth` (a non-delta
    component: the path tracer does NEE and MIS) and :attr:`has_delta` (a delta component).
    One-sided BSDFs are black when ``cos θi ≤ 0`` or ``cos θo ≤ 0``, as in Mitsuba.
    """
    plugin: str = "bsdf"
    has_smooth: bool = False
    has_delta: bool = False
    is_null: bool = False
    colour_params: tuple[str, ...] = ()

    def _colour(self, name: str) -> np.ndarray:
        """The colour parameter ``name`` as an ``(3,)`` RGB array (override for spectral modes)."""
        return getattr(self, name)

    def eval(self, wi, wo) -> np.ndarray:
        """``f(wi, wo)·|cos θo|`` ``(n, 3)`` of the non-delta lobes (Mitsuba's ``eval``)."""
        return np.zeros((np.shape(wi)[0], 3))

    def pdf(self, wi, wo) -> np.ndarray:
        """Solid-angle density ``(n,)`` of ``wo`` under :meth:`sample` (non-delta lobes, including
        the lobe-selection probability), as Mitsuba's ``pdf``."""
        return np.zeros(np.shape(wi)[0])

    def sample(self, wi, u1, u2) -> BSDFSample:
        """Sample ``wo`` given ``wi`` ``(n, 3)`` and uniforms ``u1 (n,)``, ``u2 (n, 2)``."""
        raise NotImplementedError(f"{type(self).__name__}.sample() must be implemented")

    def albedo(self, wi) -> np.ndarray:
        """The directional albedo ``ρ(ωi) = E[weight]`` of :meth:`sample` ``(n, 3)`` (path space
        filtering's demodulation), in closed form where one exists, else :func:`directional_albedo`."""
        raise NotImplementedError(f"{type(self).__name__}.albedo() must be implemented")

    def __repr__(self):
        fields = ", ".join(f"{k}={v!r}" for k, v in self._describe().items())
        return f"{type(self).__name__}({fields})"

    def _describe(self) -> dict:
        return {name: self._colour(name).tolist() for name in self.colour_params}


# ---- diffuse ---------------------------------------------------------------------------------

class Diffuse(BSDF):
    """Mitsuba's ``diffuse``: ideal Lambertian reflection, one-sided, cosine-hemisphere sampling.

    ``f·cos θo = R/π · cos θo`` where ``cos θi > 0`` and ``cos θo > 0``.

    Parameters
    ----------
    reflectance : float or (3,) array_like
        Diffuse reflectance ``R`` (Mitsuba's default 0.5).
    """
    plugin = "diffuse"
    has_smooth = True
    colour_params = ("reflectance",)

    def __init__(self, reflectance=0.5, texture=None):
        self.reflectance = _rgb("diffuse", "reflectance", reflectance)
        #: A ``transport.textures.Texture``: the path tracer scales ``reflectance`` (then 1) by its
        #: value at each hit's UV.
        self.texture = texture

    def eval(self, wi, wo):
        active = (wi[:, 2] > 0.0) & (wo[:, 2] > 0.0)
        return np.where(active[:, None], self._colour("reflectance") * (wo[:, 2] / np.pi)[:, None], 0.0)

    def pdf(self, wi, wo):
        active = (wi[:, 2] > 0.0) & (wo[:, 2] > 0.0)
        return np.where(active, wo[:, 2] / np.pi, 0.0)

    def sample(self, wi, u1, u2):
        n = wi.shape[0]
        wo = square_to_cosine_hemisphere(u2)
        pdf = wo[:, 2] / np.pi
        valid = (wi[:, 2] > 0.0) & (pdf > 0.0)
        weight = np.broadcast_to(self._colour("reflectance"), (n, 3))
        return BSDFSample(wo, weight, pdf, np.ones(n), np.zeros(n, dtype=bool), valid)._finish()

    def albedo(self, wi):
        return np.where((wi[:, 2] > 0.0)[:, None], self._colour("reflectance"), 0.0)


# ---- conductor / roughconductor --------------------------------------------------------------

class _ConductorMixin:
    """Shared complex-IOR handling of ``conductor`` and ``roughconductor``."""

    def _init_ior(self, owner, eta, k, specular_reflectance, material):
        self.eta = _rgb(owner, "eta", eta)
        self.k = _rgb(owner, "k", k)
        self.specular_reflectance = _rgb(owner, "specular_reflectance", specular_reflectance)
        self.material = material                   # e.g. 'Au' (spectral modes need the name); None for eta/k

    def _fresnel(self, cos_theta_i):
        """``specular_reflectance · F_conductor(cos θi, η + ik)`` ``(n, 3)``."""
        c = np.asarray(cos_theta_i)[:, None]
        eta, k = self._colour("eta"), self._colour("k")
        if np.all(eta == 0.0) and np.all(k == 1.0):              # material 'none': F ≡ 1 exactly
            return np.broadcast_to(self._colour("specular_reflectance"), (c.shape[0], 3)).copy()
        return self._colour("specular_reflectance") * fresnel_conductor(c, eta, k)

    def albedo(self, wi):
        return np.where((wi[:, 2] > 0.0)[:, None], self._fresnel(np.maximum(wi[:, 2], 0.0)), 0.0)

    def _describe(self):
        d = super()._describe()
        if self.material is not None:
            d["material"] = self.material
        return d


class Conductor(_ConductorMixin, BSDF):
    """Mitsuba's ``conductor``: a smooth, one-sided metal mirror (a single delta lobe).

    The sampled weight is ``specular_reflectance · F_conductor(cos θi, η + ik)``, with pdf 1.

    Parameters
    ----------
    eta, k : float or (3,) array_like
        Real and imaginary IOR. Mitsuba's default ``material='none'`` is ``η = 0, k = 1``, for
        which ``F ≡ 1`` (a perfect mirror).
    specular_reflectance : float or (3,) array_like
        Extra multiplier (default 1).
    material : str or None
        Name of a Mitsuba material preset (``'Au'``, ...) the RGB ``eta``/``k`` came from.
    """
    plugin = "conductor"
    has_delta = True
    colour_params = ("eta", "k", "specular_reflectance")

    def __init__(self, eta=0.0, k=1.0, specular_reflectance=1.0, material=None):
        self._init_ior("conductor", eta, k, specular_reflectance, material)

    def sample(self, wi, u1, u2):
        n = wi.shape[0]
        cos_theta_i = wi[:, 2]
        valid = cos_theta_i > 0.0
        weight = self._fresnel(cos_theta_i)
        return BSDFSample(reflect(wi), weight, np.ones(n), np.ones(n), np.ones(n, dtype=bool), valid)._finish()


class RoughConductor(_ConductorMixin, BSDF):
    """Mitsuba's ``roughconductor``: Cook-Torrance microfacet reflection, one-sided.

    ``f·cos θo = F(wi·h) D(h) G1(wi, h) G1(wo, h) / (4 cos θi)`` [Walter et al. 2007, eq. 20 times
    ``cos θo``], ``h = (wi + wo)/|wi + wo|``. With visible-normal sampling the pdf is
    ``D(h) G1(wi, h) / (4 cos θi)`` and the sample weight ``F G1(wo, h)``; otherwise the pdf is
    ``D(h) cos θh / (4 wo·h)``.

    Parameters
    ----------
    distribution : {"beckmann", "ggx"}
        Default ``"beckmann"`` (Mitsuba's default).
    alpha_u, alpha_v : float
        Roughness along the local x and y axes; ``alpha_v`` defaults to ``alpha_u`` (isotropic).
        Mitsuba's default is 0.1; clamped to ≥ 1e-4.
    sample_visible : bool
        Visible-normal sampling (default True).
    eta, k, specular_reflectance, material
        As for :class:`Conductor`.

    Notes
    -----
    As in Mitsuba, the Beckmann visible-normal sampler inverts the VNDF of the exact Smith term
    while ``eval``/``pdf`` use the rational ``G1`` (≤ 0.35 % apart), and the sample weight is
    Mitsuba's ``F·G1(wo, m)`` (equal to ``eval/pdf``). Both renderers therefore share the same tiny
    grazing-angle inconsistency, which keeps image parity; see
    :meth:`~transport.microfacet.MicrofacetDistribution.G1_exact`.
    """
    plugin = "roughconductor"
    has_smooth = True
    colour_params = ("eta", "k", "specular_reflectance")

    def albedo(self, wi):
        return directional_albedo(self, wi)      # F(cos θi) would leave out the masking loss

    def __init__(self, distribution="beckmann", alpha_u=0.1, alpha_v=None, sample_visible=True,
                 eta=0.0, k=1.0, specular_reflectance=1.0, material=None):
        if distribution not in DISTRIBUTIONS:
            raise ValueError(f"roughconductor: invalid distribution {distribution!r}, must be 'beckmann' or 'ggx'")
        alpha_v = alpha_u if alpha_v is None else alpha_v
        self.distr = MicrofacetDistribution(distribution, _nonneg("roughconductor", "alpha_u", alpha_u),
                                            _nonneg("roughconductor", "alpha_v", alpha_v), sample_visible)
        self._init_ior("roughconductor", eta, k, specular_reflectance, material)

    def eval(self, wi, wo):
        cos_theta_i = wi[:, 2]
        active = (cos_theta_i > 0.0) & (wo[:, 2] > 0.0)
        H = _normalize(wi + wo)
        D = self.distr.D(H)
        active &= D != 0.0
        G = self.distr.G(wi, wo, H)
        with np.errstate(divide="ignore", invalid="ignore"):
            value = (D * G / (4.0 * cos_theta_i))[:, None] * self._fresnel(_dot(wi, H))
        return np.where(active[:, None], value, 0.0)

    def pdf(self, wi, wo):
        cos_theta_i = wi[:, 2]
        m = _normalize(wi + wo)
        active = (cos_theta_i > 0.0) & (wo[:, 2] > 0.0) & (_dot(wi, m) > 0.0) & (_dot(wo, m) > 0.0)
        with np.errstate(divide="ignore", invalid="ignore"):
            if self.distr.sample_visible:
                result = self.distr.D(m) * self.distr.G1(wi, m) / (4.0 * cos_theta_i)
            else:
                result = self.distr.pdf(wi, m) / (4.0 * _dot(wo, m))
        return np.where(active, result, 0.0)

    def sample(self, wi, u1, u2):
        n = wi.shape[0]
        cos_theta_i = wi[:, 2]
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            m, pdf = self.distr.sample(wi, u2)                         # microfacet normal
            wo = reflect_about(wi, m)                                  # specular reflection about m
            valid = (cos_theta_i > 0.0) & (pdf != 0.0) & (wo[:, 2] > 0.0) & np.isfinite(pdf)
            if self.distr.sample_visible:
                weight = self.distr.G1(wo, m)
            else:
                weight = self.distr.G(wi, wo, m) * _dot(wi, m) / (cos_theta_i * m[:, 2])
            pdf = pdf / (4.0 * _dot(wo, m))                            # Jacobian of the half-vector map
            value = weight[:, None] * self._fresnel(_dot(wi, m))
        return BSDFSample(wo, value, pdf, np.ones(n), np.zeros(n, dtype=bool), valid)._finish()

    def _describe(self):
        d = {"distribution": self.distr.kind, "alpha_u": self.distr.alpha_u, "alpha_v": self.distr.alpha_v,
             "sample_visible": self.distr.sample_visible}
        d.update(super()._describe())
        return d


def _nonneg(owner, name, value) -> float:
    v = float(value)
    if not (np.isfinite(v) and v >= 0.0):
        raise ValueError(f"{owner}: {name!r} must be a finite number >= 0, got {value!r}")
    return v


# ---- dielectric ------------------------------------------------------------------------------

class Dielectric(BSDF):
    """Mitsuba's ``dielectric``: a smooth, two-sided glass interface (delta reflection + refraction).

    The reflection lobe is chosen with probability ``F = fresnel(cos θi, η)`` (``u1 ≤ F``), so the
    weight is ``specular_reflectance`` for reflection and ``specular_transmittance · η_ti²`` for
    refraction (radiance mode: solid-angle compression, ``1/η²`` when entering).

    Parameters
    ----------
    eta : float
        Relative IOR ``int_ior / ext_ior``; Mitsuba's default ``bk7 / air = 1.5046 / 1.000277``.
    specular_reflectance, specular_transmittance : float or (3,) array_like
        Optional multipliers (default 1).
    """
    plugin = "dielectric"
    has_delta = True
    colour_params = ("specular_reflectance", "specular_transmittance")

    def __init__(self, eta=IOR_BK7 / IOR_AIR, specular_reflectance=1.0, specular_transmittance=1.0):
        self.eta = _positive("dielectric", "eta", eta)
        self.specular_reflectance = _rgb("dielectric", "specular_reflectance", specular_reflectance)
        self.specular_transmittance = _rgb("dielectric", "specular_transmittance", specular_transmittance)

    def sample(self, wi, u1, u2):
        n = wi.shape[0]
        r_i, cos_theta_t, eta_it, eta_ti = fresnel_dielectric(wi[:, 2], self.eta)
        selected_r = u1 <= r_i
        pdf = np.where(selected_r, r_i, 1.0 - r_i)
        wo = np.where(selected_r[:, None], reflect(wi), refract(wi, cos_theta_t, eta_ti))
        eta = np.where(selected_r, 1.0, eta_it)
        weight = np.where(selected_r[:, None], self._colour("specular_reflectance"),
                          self._colour("specular_transmittance") * (eta_ti * eta_ti)[:, None])
        valid = pdf > 0.0
        return BSDFSample(wo, weight, pdf, eta, np.ones(n, dtype=bool), valid)._finish()

    def albedo(self, wi):
        F = fresnel_dielectric(wi[:, 2], self.eta)[0][:, None]
        return self._colour("specular_reflectance") * F + self._colour("specular_transmittance") * (1.0 - F)

    def _describe(self):
        return {"eta": self.eta, **super()._describe()}


class ThinDielectric(BSDF):
    """Mitsuba's ``thindielectric``: a thin two-sided glass sheet. Internal reflections are summed,
    ``R = 2F/(1 + F)`` with ``F = fresnel(|cos θi|, η)``; the reflection (probability ``R``, weight
    ``specular_reflectance``) is a delta lobe, the transmission (``wo = −wi``, probability ``1 − R``,
    weight ``specular_transmittance``) is Mitsuba's *null* component (``BSDFFlags::Delta`` includes
    ``Null``, so both are delta lobes for MIS); ``eta`` stays 1.
    """
    plugin = "thindielectric"
    has_delta = True
    colour_params = ("specular_reflectance", "specular_transmittance")

    def __init__(self, eta=IOR_BK7 / IOR_AIR, specular_reflectance=1.0, specular_transmittance=1.0):
        self.eta = _positive("thindielectric", "eta", eta)
        self.specular_reflectance = _rgb("thindielectric", "specular_reflectance", specular_reflectance)
        self.specular_transmittance = _rgb("thindielectric", "specular_transmittance", specular_transmittance)

    def _reflectance(self, cos_theta_i):
        r = fresnel_dielectric(np.abs(cos_theta_i), self.eta)[0]
        return r * (2.0 / (1.0 + r))

    def sample(self, wi, u1, u2):
        r = self._reflectance(wi[:, 2])
        selected_r = u1 <= r
        pdf = np.where(selected_r, r, 1.0 - r)
        wo = np.where(selected_r[:, None], reflect(wi), -wi)
        weight = np.where(selected_r[:, None], self._colour("specular_reflectance"),
                          self._colour("specular_transmittance"))
        return BSDFSample(wo, weight, pdf, np.ones(len(wi)), np.ones(len(wi), dtype=bool), pdf > 0.0)._finish()

    def albedo(self, wi):
        r = self._reflectance(wi[:, 2])[:, None]
        return self._colour("specular_reflectance") * r + self._colour("specular_transmittance") * (1.0 - r)

    def _describe(self):
        return {"eta": self.eta, **super()._describe()}


class _LaneScaledDistribution(MicrofacetDistribution):
    """An isotropic distribution whose roughness is scaled per lane (``alpha · s``, ``s (n,)``), as
    Mitsuba's ``scale_alpha`` in ``roughdielectric`` without visible-normal sampling."""

    def __init__(self, base: MicrofacetDistribution, scale):
        self.kind, self.sample_visible = base.kind, base.sample_visible
        self.alpha_u = base.alpha_u * np.asarray(scale, dtype=np.float64)
        self.alpha_v = base.alpha_v * np.asarray(scale, dtype=np.float64)

    @property
    def is_isotropic(self) -> bool:
        return True


class RoughDielectric(BSDF):
    """Mitsuba's ``roughdielectric``: a rough glass interface, two-sided (Walter et al. 2007).

    With ``m`` the generalised half vector (``wi + wo`` for reflection, ``wi + η wo`` for
    transmission, ``η = int_ior/ext_ior`` seen from the side of ``wi``, turned to ``m_z > 0``),
    ``F = fresnel(wi·m, η)`` and ``G = G1(wi, m) G1(wo, m)``:

    * reflection ``f·|cos θo| = spec_r · F D G / (4 |cos θi|)``;
    * transmission ``f·|cos θo| = spec_t · |(1 − F) D G η² (wi·m)(wo·m) / (cos θi (wi·m + η wo·m)²)| / η²``
      (the ``1/η²`` is radiance mode's solid-angle compression).

    Sampling draws ``m`` from the distribution (visible normals of ``wi`` turned upwards), then
    reflection with probability ``F`` (``u1 ≤ F``), else refraction; the pdf is the normal's pdf
    times ``F`` or ``1 − F`` times the Jacobian of the half-vector map. Without visible-normal
    sampling the sampler's (and pdf's) roughness is scaled by ``1.2 − 0.2 √|cos θi|`` (Walter's
    trick), as in Mitsuba.

    Parameters
    ----------
    distribution : {"beckmann", "ggx"}
    alpha : float
        Isotropic roughness (default 0.1); anisotropic roughness is refused.
    eta : float
        ``int_ior / ext_ior`` (default ``bk7 / air``).
    sample_visible : bool
    specular_reflectance, specular_transmittance : float or (3,) array_like
    """
    plugin = "roughdielectric"
    has_smooth = True
    colour_params = ("specular_reflectance", "specular_transmittance")

    def __init__(self, distribution="beckmann", alpha=0.1, eta=IOR_BK7 / IOR_AIR, sample_visible=True,
                 specular_reflectance=1.0, specular_transmittance=1.0):
        if distribution not in DISTRIBUTIONS:
            raise ValueError(f"roughdielectric: invalid distribution {distribution!r}, must be 'beckmann' or 'ggx'")
        self.eta = _positive("roughdielectric", "eta", eta)
        if self.eta == 1.0:
            raise ValueError("roughdielectric: 'eta' must differ from 1 (int_ior == ext_ior)")
        self.inv_eta = 1.0 / self.eta
        alpha = _nonneg("roughdielectric", "alpha", alpha)
        self.distr = MicrofacetDistribution(distribution, alpha, alpha, sample_visible)
        self.specular_reflectance = _rgb("roughdielectric", "specular_reflectance", specular_reflectance)
        self.specular_transmittance = _rgb("roughdielectric", "specular_transmittance", specular_transmittance)

    def _sample_distr(self, cos_theta_i):
        if self.distr.sample_visible:
            return self.distr
        return _LaneScaledDistribution(self.distr, 1.2 - 0.2 * np.sqrt(np.abs(cos_theta_i)))

    def _half_vector(self, wi, wo):
        """``(m, reflect, η, wi·m, wo·m)`` of a direction pair (Mitsuba's ``eval_pdf`` set-up)."""
        cos_theta_i, cos_theta_o = wi[:, 2], wo[:, 2]
        reflect_ = cos_theta_i * cos_theta_o > 0.0
        eta = np.where(cos_theta_i > 0.0, self.eta, self.inv_eta)
        m = _normalize(wi + wo * np.where(reflect_, 1.0, eta)[:, None])
        m = m * np.where(np.signbit(m[:, 2]), -1.0, 1.0)[:, None]
        return m, reflect_, eta, _dot(wi, m), _dot(wo, m)

    def eval(self, wi, wo):
        cos_theta_i = wi[:, 2]
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            m, reflect_, eta, dot_wi_m, dot_wo_m = self._half_vector(wi, wo)
            active = (cos_theta_i != 0.0) & (dot_wi_m * cos_theta_i > 0.0) & (dot_wo_m * wo[:, 2] > 0.0)
            D = self.distr.D(m)
            F = fresnel_dielectric(dot_wi_m, self.eta)[0]
            G = self.distr.G(wi, wo, m)
            r = (F * D * G / (4.0 * np.abs(cos_theta_i)))[:, None] * self._colour("specular_reflectance")
            inv_eta = np.where(cos_theta_i > 0.0, self.inv_eta, self.eta)
            t = np.abs(inv_eta * inv_eta * (1.0 - F) * D * G * eta * eta * dot_wi_m * dot_wo_m
                       / (cos_theta_i * (dot_wi_m + eta * dot_wo_m) ** 2))
            t = t[:, None] * self._colour("specular_transmittance")
            value = np.where(reflect_[:, None], r, t)
        return np.where(active[:, None] & np.isfinite(value), value, 0.0)

    def pdf(self, wi, wo):
        cos_theta_i = wi[:, 2]
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            m, reflect_, eta, dot_wi_m, dot_wo_m = self._half_vector(wi, wo)
            active = (cos_theta_i != 0.0) & (dot_wi_m * cos_theta_i > 0.0) & (dot_wo_m * wo[:, 2] > 0.0)
            dwh_dwo = np.where(reflect_, 1.0 / (4.0 * dot_wo_m),
                               eta * eta * dot_wo_m / (dot_wi_m + eta * dot_wo_m) ** 2)
            wi_up = wi * np.where(np.signbit(cos_theta_i), -1.0, 1.0)[:, None]
            prob = self._sample_distr(cos_theta_i).pdf(wi_up, m)
            F = fresnel_dielectric(dot_wi_m, self.eta)[0]
            result = prob * np.where(reflect_, F, 1.0 - F) * np.abs(dwh_dwo)
        return np.where(active & np.isfinite(result), result, 0.0)

    def sample(self, wi, u1, u2):
        cos_theta_i = wi[:, 2]
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            wi_up = wi * np.where(np.signbit(cos_theta_i), -1.0, 1.0)[:, None]
            m, pdf = self._sample_distr(cos_theta_i).sample(wi_up, u2)
            active = (cos_theta_i != 0.0) & (pdf != 0.0)
            F, cos_theta_t, eta_it, eta_ti = fresnel_dielectric(_dot(wi, m), self.eta)
            selected_r = u1 <= F
            pdf = pdf * np.where(selected_r, F, 1.0 - F)
            wo = np.where(selected_r[:, None], reflect_about(wi, m), refract_about(wi, m, cos_theta_t, eta_ti))
            eta = np.where(selected_r, 1.0, eta_it)
            weight = np.where(selected_r[:, None], self._colour("specular_reflectance"),
                              self._colour("specular_transmittance") * (eta_ti * eta_ti)[:, None])
            dot_wi_m, dot_wo_m = _dot(wi, m), _dot(wo, m)
            dwh_dwo = np.where(selected_r, 1.0 / (4.0 * dot_wo_m),
                               eta * eta * dot_wo_m / (dot_wi_m + eta * dot_wo_m) ** 2)
            if self.distr.sample_visible:
                g = self.distr.G1(wo, m)
            else:
                g = self.distr.G(wi, wo, m) * dot_wi_m / (cos_theta_i * m[:, 2])
            weight = weight * g[:, None]
            pdf = pdf * np.abs(dwh_dwo)
            valid = (active & np.isfinite(pdf) & (pdf > 0.0) & np.all(np.isfinite(weight), axis=1)
                     & np.any(weight != 0.0, axis=1))
        return BSDFSample(wo, weight, pdf, eta, np.zeros(len(wi), dtype=bool), valid)._finish()

    def albedo(self, wi):
        F = fresnel_dielectric(wi[:, 2], self.eta)[0][:, None]
        return self._colour("specular_reflectance") * F + self._colour("specular_transmittance") * (1.0 - F)

    def _describe(self):
        return {"distribution": self.distr.kind, "alpha": self.distr.alpha_u, "eta": self.eta,
                "sample_visible": self.distr.sample_visible, **super()._describe()}


# ---- plastic / roughplastic ------------------------------------------------------------------

def _diffuse_scale(Rd, internal_reflectance, nonlinear):
    """``R_d / (1 − R_int)``, or ``R_d / (1 − R_d R_int)`` with ``nonlinear``."""
    return Rd / (1.0 - (Rd * internal_reflectance if nonlinear else internal_reflectance))


class Plastic(BSDF):
    """Mitsuba's ``plastic``: a diffuse base under a smooth dielectric coating, one-sided.

    Delta specular lobe with weight ``specular_reflectance · F_i / p_spec``; diffuse part
    ``f·cos θo = R_d/(1 − F_dr,int) · (1/η²)(1 − F_i)(1 − F_o) cos θo/π`` (denominator
    ``1 − R_d F_dr,int`` with ``nonlinear``), ``F_dr,int = fresnel_diffuse_reflectance(1/η)``.
    Lobe choice: ``w_s = mean(spec)/(mean(R_d) + mean(spec))``, ``p_spec ∝ F_i w_s``,
    ``p_diff ∝ (1 − F_i)(1 − w_s)``, specular if ``u1 < p_spec``.

    Parameters
    ----------
    diffuse_reflectance : float or (3,) array_like
        Default 0.5.
    specular_reflectance : float or (3,) array_like or None
        Optional multiplier of the specular lobe (None: 1, and ``mean(spec) = 1``).
    eta : float
        Relative IOR ``int_ior / ext_ior``; default ``polypropylene / air = 1.49 / 1.000277``.
    nonlinear : bool
        Account for internal scattering non-linearly (default False).
    """
    plugin = "plastic"
    has_smooth = True
    has_delta = True
    colour_params = ("diffuse_reflectance", "specular_reflectance")

    def __init__(self, diffuse_reflectance=0.5, specular_reflectance=None, eta=IOR_POLYPROPYLENE / IOR_AIR,
                 nonlinear=False, *, _owner="plastic"):
        self.diffuse_reflectance = _rgb(_owner, "diffuse_reflectance", diffuse_reflectance)
        self.has_specular_reflectance = specular_reflectance is not None
        self.specular_reflectance = _rgb(_owner, "specular_reflectance",
                                         1.0 if specular_reflectance is None else specular_reflectance)
        self.eta = _positive(_owner, "eta", eta)
        self.nonlinear = bool(nonlinear)
        self.inv_eta_2 = 1.0 / (self.eta * self.eta)
        s_mean = float(np.mean(self.specular_reflectance)) if self.has_specular_reflectance else 1.0
        d_mean = float(np.mean(self.diffuse_reflectance))
        if d_mean + s_mean <= 0.0:
            raise ValueError(f"{_owner}: the diffuse and specular reflectances must not both average to 0")
        self.specular_sampling_weight = s_mean / (d_mean + s_mean)
        self.fdr_int = float(fresnel_diffuse_reflectance(1.0 / self.eta))

    def _prob_specular(self, f_i):
        w = self.specular_sampling_weight
        p_s = f_i * w
        p_d = (1.0 - f_i) * (1.0 - w)
        with np.errstate(divide="ignore", invalid="ignore"):
            return p_s / (p_s + p_d)

    def _diffuse_value(self, f_i, f_o):
        """``R_d/(1 − F_dr) · (1/η²)(1 − F_i)(1 − F_o)`` ``(n, 3)``, without ``cos θo/π``."""
        diff = _diffuse_scale(self._colour("diffuse_reflectance"), self.fdr_int, self.nonlinear)
        return diff * (self.inv_eta_2 * (1.0 - f_i) * (1.0 - f_o))[:, None]

    def eval(self, wi, wo):
        active = (wi[:, 2] > 0.0) & (wo[:, 2] > 0.0)
        f_i = fresnel_dielectric(wi[:, 2], self.eta)[0]
        f_o = fresnel_dielectric(wo[:, 2], self.eta)[0]
        value = self._diffuse_value(f_i, f_o) * (wo[:, 2] / np.pi)[:, None]
        return np.where(active[:, None], value, 0.0)

    def pdf(self, wi, wo):
        active = (wi[:, 2] > 0.0) & (wo[:, 2] > 0.0)
        f_i = fresnel_dielectric(wi[:, 2], self.eta)[0]
        prob_diffuse = 1.0 - self._prob_specular(f_i)
        return np.where(active, wo[:, 2] / np.pi * prob_diffuse, 0.0)

    def sample(self, wi, u1, u2):
        n = wi.shape[0]
        active = wi[:, 2] > 0.0
        f_i = fresnel_dielectric(wi[:, 2], self.eta)[0]
        prob_specular = self._prob_specular(f_i)
        prob_diffuse = 1.0 - prob_specular
        sample_specular = u1 < prob_specular
        # ----- Specular (delta) lobe -----
        wo_d = square_to_cosine_hemisphere(u2)
        f_o = fresnel_dielectric(wo_d[:, 2], self.eta)[0]
        with np.errstate(divide="ignore", invalid="ignore"):
            w_spec = self._colour("specular_reflectance") * (f_i / prob_specular)[:, None]
            w_diff = self._diffuse_value(f_i, f_o) / prob_diffuse[:, None]
        # ----- Diffuse lobe -----
        wo = np.where(sample_specular[:, None], reflect(wi), wo_d)
        pdf = np.where(sample_specular, prob_specular, prob_diffuse * wo_d[:, 2] / np.pi)
        weight = np.where(sample_specular[:, None], w_spec, w_diff)
        valid = active & (pdf > 0.0)
        return BSDFSample(wo, weight, pdf, np.ones(n), sample_specular.copy(), valid)._finish()

    def albedo(self, wi):
        if self.nonlinear:                       # the inter-reflection series has no closed form here
            return directional_albedo(self, wi)
        # Linear: the diffuse Fresnel terms integrate to R_d (1 − F_i) by reciprocity.
        F = fresnel_dielectric(np.maximum(wi[:, 2], 0.0), self.eta)[0][:, None]
        a = self._colour("specular_reflectance") * F + self._colour("diffuse_reflectance") * (1.0 - F)
        return np.where((wi[:, 2] > 0.0)[:, None], a, 0.0)

    def _describe(self):
        return {"eta": self.eta, "nonlinear": self.nonlinear, **super()._describe()}


#: Nodes of :func:`directional_albedo`'s table: polar angles, uniform in θ (the coatings' Fresnel
#: terms change fastest at grazing angles in cos θ), and the points of each node's estimate.
ALBEDO_THETAS = 65
ALBEDO_POINTS = 32768


def directional_albedo(bsdf: BSDF, wi) -> np.ndarray:
    """``ρ(ωi) = ∫ f(ωi, ωo) |cos θo| dωo`` plus delta lobes ``(n, 3)`` of an isotropic one-sided
    BSDF, interpolated linearly in θi from a table built once per BSDF: each node the mean of
    :meth:`BSDF.sample`'s weights over Roberts' R3 low-discrepancy points in ``(u1, u2)``, a
    quadrature of the BSDF's own importance sampling."""
    table = bsdf.__dict__.get("_albedo_table")
    if table is None:
        n_pts = ALBEDO_POINTS
        g = 1.2207440846057596                   # x⁴ = x + 1: R3's generalised golden ratio
        pts = (0.5 + np.arange(n_pts)[:, None] * (1.0 / g ** np.arange(1, 4))) % 1.0
        u1, u2 = pts[:, 0].copy(), np.ascontiguousarray(pts[:, 1:])
        theta = np.linspace(0.0, 0.5 * np.pi, ALBEDO_THETAS)
        mu = np.maximum(np.cos(theta), 1e-6)
        table = np.zeros((ALBEDO_THETAS, 3))
        for k, m in enumerate(mu):
            w = np.broadcast_to([np.sqrt(1.0 - m * m), 0.0, m], (n_pts, 3))
            s = bsdf.sample(np.ascontiguousarray(w), u1, u2)
            table[k] = np.mean(np.where(s.valid[:, None], s.weight, 0.0), axis=0)
        bsdf._albedo_table = table
    cos_i = wi[:, 2]
    x = np.arccos(np.clip(cos_i, 0.0, 1.0)) * ((ALBEDO_THETAS - 1) / (0.5 * np.pi))
    k = np.minimum(x.astype(np.int64), ALBEDO_THETAS - 2)
    t = (x - k)[:, None]
    a = table[k] * (1.0 - t) + table[k + 1] * t
    return np.where((cos_i > 0.0)[:, None], a, 0.0)


@functools.lru_cache(maxsize=64)
def rough_plastic_tables(kind: str, alpha: float, eta: float):
    """``roughplastic``'s precomputed tables (Mitsuba's ``parameters_changed``).

    Returns
    -------
    external_transmittance : (64,) ndarray
        ``t(μ) = ∫ D_wi(m)(1 − F(wi·m, η)) G1(wt, m) dm`` at ``μ = max(1e-6, linspace(0, 1, 64))``,
        ``wi = (√(1 − μ²), 0, μ)`` (:func:`~transport.microfacet.eval_transmittance`).
    internal_reflectance : float
        ``R_int = 2 mean_j[μ_j ∫ D_wi(m) F(wi·m, 1/η) G1(wr, m) dm]`` over the same nodes.
    The tables always use visible-normal quadrature, whatever the BSDF's ``sample_visible``.
    """
    distr = MicrofacetDistribution(kind, alpha, alpha, True)
    mu = np.maximum(1e-6, np.linspace(0.0, 1.0, ROUGH_TRANSMITTANCE_RES))
    wi = np.stack([np.sqrt(1.0 - mu * mu), np.zeros_like(mu), mu], axis=1)
    t = eval_transmittance(distr, wi, eta)
    r_int = float(np.mean(eval_reflectance(distr, wi, 1.0 / eta) * mu) * 2.0)
    t.setflags(write=False)
    return t, r_int


def _lerp_gather(table, x):
    """Linear interpolation in a table over [0, 1] (Mitsuba's ``lerp_gather``; ``x`` in [0, 1])."""
    size = table.shape[0]
    x = np.asarray(x) * (size - 1)
    index = np.minimum(np.maximum(x, 0.0).astype(np.int64), size - 2)
    v0, v1 = table[index], table[index + 1]
    return v0 + (v1 - v0) * (x - index)


class RoughPlastic(Plastic):
    """Mitsuba's ``roughplastic``: a diffuse base under a rough dielectric coating, one-sided.

    ``f·cos θo = spec · F(wi·h, η) D(h) G(wi, wo, h)/(4 cos θi)
    + R_d/(1 − R_int) · (1/π)(1/η²) cos θo t(cos θi) t(cos θo)``
    with the tables of :func:`rough_plastic_tables` (64-entry ``t(μ)`` looked up with a lerp).
    Lobe choice: ``p_spec ∝ (1 − t(cos θi)) w_s``, ``p_diff ∝ t(cos θi)(1 − w_s)``, glossy if
    ``u1 < p_spec``; the sample weight is ``eval/pdf`` of the whole mixture.

    Parameters
    ----------
    distribution : {"beckmann", "ggx"}
        Default ``"beckmann"``.
    alpha : float
        Isotropic roughness (default 0.1; Mitsuba rejects anisotropic ``roughplastic``).
    sample_visible : bool
        Visible-normal sampling of the glossy lobe (default True).
    diffuse_reflectance, specular_reflectance, eta, nonlinear
        As for :class:`Plastic`.
    """
    plugin = "roughplastic"
    has_smooth = True
    has_delta = False

    def __init__(self, distribution="beckmann", alpha=0.1, sample_visible=True, diffuse_reflectance=0.5,
                 specular_reflectance=None, eta=IOR_POLYPROPYLENE / IOR_AIR, nonlinear=False):
        if distribution not in DISTRIBUTIONS:
            raise ValueError(f"roughplastic: invalid distribution {distribution!r}, must be 'beckmann' or 'ggx'")
        super().__init__(diffuse_reflectance, specular_reflectance, eta, nonlinear, _owner="roughplastic")
        if self.eta == 1.0:
            raise ValueError("roughplastic: 'eta' must differ from 1 (int_ior == ext_ior)")
        alpha = _nonneg("roughplastic", "alpha", alpha)
        self.distr = MicrofacetDistribution(distribution, alpha, alpha, sample_visible)
        self.external_transmittance, self.internal_reflectance = rough_plastic_tables(
            distribution, self.distr.alpha_u, self.eta)

    def _t(self, mu):
        return _lerp_gather(self.external_transmittance, mu)

    def _prob_specular_t(self, t_i):
        w = self.specular_sampling_weight
        p_s = (1.0 - t_i) * w
        p_d = t_i * (1.0 - w)
        with np.errstate(divide="ignore", invalid="ignore"):
            return p_s / (p_s + p_d)

    def eval(self, wi, wo):
        cos_theta_i, cos_theta_o = wi[:, 2], wo[:, 2]
        active = (cos_theta_i > 0.0) & (cos_theta_o > 0.0)
        H = _normalize(wi + wo)
        with np.errstate(divide="ignore", invalid="ignore"):
            D = self.distr.D(H)
            F = fresnel_dielectric(_dot(wi, H), self.eta)[0]
            G = self.distr.G(wi, wo, H)
            spec = self._colour("specular_reflectance") * (F * D * G / (4.0 * cos_theta_i))[:, None]
            ci, co = np.clip(cos_theta_i, 0.0, 1.0), np.clip(cos_theta_o, 0.0, 1.0)
            diff = _diffuse_scale(self._colour("diffuse_reflectance"), self.internal_reflectance, self.nonlinear)
            diff = diff * (self.inv_eta_2 / np.pi * cos_theta_o * self._t(ci) * self._t(co))[:, None]
        return np.where(active[:, None], spec + diff, 0.0)

    def pdf(self, wi, wo):
        cos_theta_i, cos_theta_o = wi[:, 2], wo[:, 2]
        active = (cos_theta_i > 0.0) & (cos_theta_o > 0.0)
        t_i = self._t(np.clip(cos_theta_i, 0.0, 1.0))
        prob_specular = self._prob_specular_t(t_i)
        H = _normalize(wi + wo)
        with np.errstate(divide="ignore", invalid="ignore"):
            if self.distr.sample_visible:
                p = self.distr.D(H) * self.distr.G1(wi, H) / (4.0 * cos_theta_i)
            else:
                p = self.distr.pdf(wi, H) / (4.0 * _dot(wo, H))
            result = prob_specular * p + (1.0 - prob_specular) * cos_theta_o / np.pi
        return np.where(active, result, 0.0)

    def sample(self, wi, u1, u2):
        n = wi.shape[0]
        cos_theta_i = wi[:, 2]
        t_i = self._t(np.clip(cos_theta_i, 0.0, 1.0))
        sample_specular = u1 < self._prob_specular_t(t_i)
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            wo = square_to_cosine_hemisphere(u2)                      # diffuse lobe ...
            spec = np.nonzero(sample_specular & (cos_theta_i > 0.0))[0]
            if spec.size:                                             # ... or glossy reflection
                m = self.distr.sample(wi[spec], u2[spec])[0]
                wo[spec] = reflect_about(wi[spec], m)
            wo = np.where(np.isfinite(wo), wo, 0.0)
            pdf = self.pdf(wi, wo)
            valid = (cos_theta_i > 0.0) & (pdf > 0.0)
            weight = self.eval(wi, wo) / np.where(valid, pdf, 1.0)[:, None]
        return BSDFSample(wo, weight, pdf, np.ones(n), np.zeros(n, dtype=bool), valid)._finish()

    def albedo(self, wi):
        return directional_albedo(self, wi)

    def _describe(self):
        return {"distribution": self.distr.kind, "alpha": self.distr.alpha_u,
                "sample_visible": self.distr.sample_visible, **super()._describe()}


# ---- twosided / null -------------------------------------------------------------------------

def _transmits(b) -> bool:
    """Whether a BSDF has a transmission (or null) component, which ``twosided`` cannot nest."""
    if isinstance(b, BlendBSDF):
        return _transmits(b.bsdf_0) or _transmits(b.bsdf_1)
    return isinstance(b, (Dielectric, ThinDielectric, RoughDielectric, Null, Mask))


class TwoSided(BSDF):
    """Mitsuba's ``twosided``: ``front`` for ``cos θi > 0``; for ``cos θi < 0``, ``back`` (default:
    ``front``) evaluated with ``wi.z`` and ``wo.z`` flipped (and the sampled ``wo.z`` flipped back).

    Parameters
    ----------
    front : BSDF
        A one-sided, non-transmissive BSDF.
    back : BSDF or None
        The back side's BSDF (default: the same as ``front``).
    """
    plugin = "twosided"

    def __init__(self, front: BSDF, back: BSDF | None = None):
        back = front if back is None else back
        for b in (front, back):
            if not isinstance(b, BSDF):
                raise ValueError(f"twosided: nested BSDFs must be BSDF instances, got {type(b).__name__}")
            if isinstance(b, TwoSided) or _transmits(b):
                raise ValueError(f"twosided: only materials without a transmission component can be nested, "
                                 f"got {b.plugin!r}")
        self.front, self.back = front, back
        self.has_smooth = front.has_smooth or back.has_smooth
        self.has_delta = front.has_delta or back.has_delta

    def _split(self, wi):
        cos_theta_i = wi[:, 2]
        return np.nonzero(cos_theta_i > 0.0)[0], np.nonzero(cos_theta_i < 0.0)[0]

    def eval(self, wi, wo):
        front, back = self._split(wi)
        out = np.zeros((wi.shape[0], 3))
        if front.size:
            out[front] = self.front.eval(wi[front], wo[front])
        if back.size:
            out[back] = self.back.eval(_flip_z(wi[back]), _flip_z(wo[back]))
        return out

    def pdf(self, wi, wo):
        front, back = self._split(wi)
        out = np.zeros(wi.shape[0])
        if front.size:
            out[front] = self.front.pdf(wi[front], wo[front])
        if back.size:
            out[back] = self.back.pdf(_flip_z(wi[back]), _flip_z(wo[back]))
        return out

    def sample(self, wi, u1, u2):
        n = wi.shape[0]
        front, back = self._split(wi)
        out = BSDFSample.empty(n)
        if front.size:
            self.front.sample(wi[front], u1[front], u2[front]).take(front, n, out)
        if back.size:
            bs = self.back.sample(_flip_z(wi[back]), u1[back], u2[back])
            bs.wo = _flip_z(bs.wo)
            bs.take(back, n, out)
        return out

    def albedo(self, wi):
        front, back = self._split(wi)
        out = np.zeros((wi.shape[0], 3))
        if front.size:
            out[front] = self.front.albedo(wi[front])
        if back.size:
            out[back] = self.back.albedo(_flip_z(wi[back]))
        return out

    def __repr__(self):
        return f"TwoSided({self.front!r}, {self.back!r})"


class Null(BSDF):
    """Mitsuba's ``null``: an index-matched boundary that light passes straight through.

    ``sample`` returns ``wo = −wi`` with weight 1, pdf 1, η 1, as a delta event.
    """
    plugin = "null"
    has_delta = True
    is_null = True

    def sample(self, wi, u1, u2):
        n = wi.shape[0]
        return BSDFSample(-np.asarray(wi, dtype=np.float64), np.ones((n, 3)), np.ones(n), np.ones(n),
                          np.ones(n, dtype=bool), np.ones(n, dtype=bool))

    def albedo(self, wi):
        return np.ones((wi.shape[0], 3))


# ---- blendbsdf / mask ------------------------------------------------------------------------

def _nested(owner: str, b) -> BSDF:
    if not isinstance(b, BSDF):
        raise ValueError(f"{owner}: nested BSDFs must be BSDF instances, got {type(b).__name__}")
    return b


def _unit_interval(owner: str, name: str, value) -> float:
    """A weight or opacity: finite, clipped to [0, 1] as Mitsuba's ``dr::clip``."""
    v = float(value)
    if not np.isfinite(v):
        raise ValueError(f"{owner}: {name!r} must be a finite number, got {value!r}")
    return min(max(v, 0.0), 1.0)


class BlendBSDF(BSDF):
    """Mitsuba's ``blendbsdf``: ``(1 − w)·bsdf_0 + w·bsdf_1``.

    ``eval`` and ``pdf`` are the mixtures. ``sample`` picks ``bsdf_1`` when ``u1 ≤ w`` (``u1/w``
    reused for its lobe choice), else ``bsdf_0`` (``(u1 − w)/(1 − w)``), then, as Mitsuba 3.9,
    returns the mixture's pdf at the sampled ``wo`` and the weight
    ``(w f_1 + (1 − w) f_0)/pdf`` where the picked BSDF's ``f`` is its sample weight times its pdf
    (so a delta sample keeps its discrete probability in both sums); ``delta`` and ``eta`` are the
    picked BSDF's. A picked sample that failed stays failed.

    Parameters
    ----------
    weight : float
        ``w`` in [0, 1] (clipped, as Mitsuba).
    bsdf_0, bsdf_1 : BSDF
    """
    plugin = "blendbsdf"

    def __init__(self, weight, bsdf_0: BSDF, bsdf_1: BSDF):
        self.weight = _unit_interval("blendbsdf", "weight", weight)
        self.bsdf_0, self.bsdf_1 = _nested("blendbsdf", bsdf_0), _nested("blendbsdf", bsdf_1)
        self.has_smooth = bsdf_0.has_smooth or bsdf_1.has_smooth
        self.has_delta = bsdf_0.has_delta or bsdf_1.has_delta

    def eval(self, wi, wo):
        w = self.weight
        return self.bsdf_0.eval(wi, wo) * (1.0 - w) + self.bsdf_1.eval(wi, wo) * w

    def pdf(self, wi, wo):
        w = self.weight
        return self.bsdf_0.pdf(wi, wo) * (1.0 - w) + self.bsdf_1.pdf(wi, wo) * w

    def sample(self, wi, u1, u2):
        n = wi.shape[0]
        w = self.weight
        out = BSDFSample.empty(n)
        pick_1 = (u1 <= w) if w > 0.0 else np.zeros(n, dtype=bool)
        for picked, other, sel, w_picked in ((self.bsdf_0, self.bsdf_1, np.nonzero(~pick_1)[0], 1.0 - w),
                                             (self.bsdf_1, self.bsdf_0, np.nonzero(pick_1)[0], w)):
            if not sel.size:
                continue
            with np.errstate(divide="ignore", invalid="ignore"):
                uu = u1[sel] / w if picked is self.bsdf_1 else (u1[sel] - w) / (1.0 - w)
                bs = picked.sample(wi[sel], uu, u2[sel])
                f_other = other.eval(wi[sel], bs.wo)
                p_other = other.pdf(wi[sel], bs.wo)
                pdf = w_picked * bs.pdf + (1.0 - w_picked) * p_other
                value = w_picked * bs.weight * bs.pdf[:, None] + (1.0 - w_picked) * f_other
                bs.weight = np.where((pdf > 0.0)[:, None], value / np.where(pdf > 0.0, pdf, 1.0)[:, None], 0.0)
            bs.pdf = pdf
            bs.valid = bs.valid & (pdf > 0.0) & np.all(np.isfinite(bs.weight), axis=1)
            bs._finish().take(sel, n, out)
        return out

    def albedo(self, wi):
        w = self.weight
        return self.bsdf_0.albedo(wi) * (1.0 - w) + self.bsdf_1.albedo(wi) * w

    def __repr__(self):
        return f"BlendBSDF({self.weight!r}, {self.bsdf_0!r}, {self.bsdf_1!r})"


class Mask(BSDF):
    """Mitsuba's ``mask``: the nested BSDF with probability ``opacity``, else a null pass-through.

    ``eval``/``pdf`` are the nested BSDF's times ``opacity``. ``sample``: for ``u1 < opacity`` the
    nested sample with ``u1/opacity`` (its weight unchanged, its pdf times ``opacity``), else
    ``wo = −wi`` with weight 1, pdf ``1 − opacity``, η 1, a delta (Mitsuba's ``Null``) event that
    the path tracer counts as a bounce like any other (``path`` does).

    Parameters
    ----------
    opacity : float
        In [0, 1] (clipped; Mitsuba's default 0.5).
    nested : BSDF
    """
    plugin = "mask"
    has_delta = True

    def __init__(self, opacity, nested: BSDF):
        self.opacity = _unit_interval("mask", "opacity", opacity)
        self.nested = _nested("mask", nested)
        self.has_smooth = nested.has_smooth

    def eval(self, wi, wo):
        return self.nested.eval(wi, wo) * self.opacity

    def pdf(self, wi, wo):
        return self.nested.pdf(wi, wo) * self.opacity

    def sample(self, wi, u1, u2):
        n = wi.shape[0]
        op = self.opacity
        out = BSDFSample(-np.asarray(wi, dtype=np.float64), np.ones((n, 3)), np.full(n, 1.0 - op), np.ones(n),
                         np.ones(n, dtype=bool), np.ones(n, dtype=bool))
        sel = np.nonzero(u1 < op)[0]
        if sel.size:
            bs = self.nested.sample(wi[sel], u1[sel] / op, u2[sel])
            bs.pdf = bs.pdf * op
            bs.take(sel, n, out)
        return out

    def albedo(self, wi):
        return self.nested.albedo(wi) * self.opacity + (1.0 - self.opacity)

    def __repr__(self):
        return f"Mask({self.opacity!r}, {self.nested!r})"


# ---- Conversion from Mitsuba -----------------------------------------------------------------

_CLASS_NAMES = {           # Mitsuba class_name() and to_string() prefix -> plugin name
    "SmoothDiffuse": "diffuse", "SmoothConductor": "conductor", "RoughConductor": "roughconductor",
    "SmoothDielectric": "dielectric", "SmoothPlastic": "plastic", "RoughPlastic": "roughplastic",
    "TwoSidedBRDF": "twosided", "TwoSided": "twosided", "Null": "null", "ThinDielectric": "thindielectric",
    "RoughDielectric": "roughdielectric", "BlendBSDF": "blendbsdf", "MaskBSDF": "mask", "Mask": "mask",
}


def _text_field(text: str, name: str):
    """Value of a ``name = value`` line at the top level of a Mitsuba ``to_string``."""
    m = re.search(rf"^  {re.escape(name)} = ([^\s,\[]+)", text, flags=re.M)
    return None if m is None else m.group(1)


def _texture_type(text: str, name: str) -> str:
    """Class of the texture printed for ``name`` (``alpha`` prints as ``alpha_u``/``alpha_v``)."""
    for field in (name, name + "_u"):
        m = re.search(rf"^  {re.escape(field)} = (\w+)", text, flags=re.M)
        if m is not None:
            return m.group(1)
    return "unknown"


class _Reader:
    """Reads one Mitsuba BSDF's parameters (traversed values + its to_string text)."""

    def __init__(self, cls: str, text: str, params: dict, where: str):
        self.cls, self.text, self.params, self.where = cls, text, params, where

    def fail(self, detail: str):
        raise UnsupportedPluginError(_CLASS_NAMES.get(self.cls, self.cls), self.where, detail)

    def colour(self, name: str, default=None, *, scalar: bool = False):
        """A constant colour (or, with ``scalar``, float) parameter; textures are refused."""
        keys = [k for k in self.params if k == name or k.startswith(name + ".")]
        kind = xml_plugin_name(_texture_type(self.text, name))
        if kind in RGB_UNRENDERABLE_SPECTRA:
            refusals = _RGB_REFUSALS.get()
            if refusals is None:
                self.fail(rgb_spectrum_detail(name, kind))
            # A stand-in (the spectrum's mean over 400-700 nm) for a scene only spectral methods
            # render: RGB methods refuse it through the recorded line (transport.scene.Scene.rgb_refusals).
            from .spectra import spectrum_from_mitsuba_params
            refusals.append(f"{self.where}: {xml_plugin_name(self.cls)}: {rgb_spectrum_detail(name, kind)}")
            mean = float(spectrum_from_mitsuba_params(self.params, name).eval(np.linspace(400, 700, 301)).mean())
            return mean if scalar else np.full(3, min(mean, 1.0) if name not in ("eta", "k") else mean)
        if not keys:
            if default is None and _texture_type(self.text, name) != "unknown":
                self.fail(f"parameter {name!r} is a {xml_plugin_name(_texture_type(self.text, name))!r} texture; "
                          f"only constant (uniform/rgb) values are supported here (textures: a diffuse's reflectance, "
                      f"a conductor's specular_reflectance)")
            return default
        if keys != [name + ".value"]:
            self.fail(f"parameter {name!r} is a {xml_plugin_name(_texture_type(self.text, name))!r} texture; "
                      f"only constant (uniform/rgb) values are supported here (textures: a diffuse's reflectance, "
                      f"a conductor's specular_reflectance)")
        v = np.asarray(self.params[name + ".value"], dtype=np.float64).ravel()
        if scalar:
            if v.size != 1:
                self.fail(f"parameter {name!r} must be a scalar, got {v.size} values")
            return float(v[0])
        return _rgb(self.cls, name, v)

    def number(self, name: str):
        if name not in self.params:
            self.fail(f"parameter {name!r} not found among {sorted(self.params)}")
        return float(self.params[name])

    def flag(self, name: str) -> bool:
        v = _text_field(self.text, name)
        if v not in ("0", "1"):
            self.fail(f"cannot read the {name!r} flag from its description")
        return v == "1"

    def distribution(self) -> str:
        v = _text_field(self.text, "distribution")
        if v not in DISTRIBUTIONS:
            self.fail(f"unknown microfacet distribution {v!r}")
        return v


@functools.lru_cache(maxsize=1)
def _conductor_presets():
    """RGB ``(eta, k)`` of every Mitsuba conductor preset, for naming ``material=`` conductors."""
    import pathlib

    import mitsuba as mi
    names = sorted({p.name.split(".")[0] for p in (pathlib.Path(mi.__file__).parent / "data" / "ior").glob("*.eta.spd")})
    out = {}
    logger = mi.logger()
    level = logger.log_level()
    logger.set_log_level(mi.LogLevel.Error)        # presets warn about out-of-gamut RGB clamping
    try:
        for name in names:
            try:
                p = mi.traverse(mi.load_dict({"type": "conductor", "material": name}))
            except Exception:                      # noqa: BLE001 - a preset Mitsuba cannot load is skipped
                continue
            out[name] = (np.asarray(p["eta.value"], dtype=np.float64).ravel(),
                         np.asarray(p["k.value"], dtype=np.float64).ravel())
    finally:
        logger.set_log_level(level)
    return out


def _material_name(eta, k):
    if np.all(eta == 0.0) and np.all(k == 1.0):
        return None                                  # material='none' (or eta=0, k=1): perfect mirror
    for name, (e, kk) in _conductor_presets().items():
        if e.size == 3 and np.allclose(e, eta, rtol=1e-6, atol=0) and np.allclose(kk, k, rtol=1e-6, atol=0):
            return name
    return None


def _build(cls: str, text: str, params: dict, where: str) -> BSDF:
    built = _BUILT.get()
    if not params and built is not None and text in built:
        return built[text]         # mi.traverse lists an object shared by two parents only once
    b = _build_one(cls, text, params, where)
    if params and built is not None:
        built[text] = b
    return b


def _build_one(cls: str, text: str, params: dict, where: str) -> BSDF:
    plugin = _CLASS_NAMES.get(cls)
    r = _Reader(cls, text, params, where)
    if plugin == "diffuse":
        kind = _texture_type(text, "reflectance")
        if kind in ("Checkerboard", "BitmapTexture"):
            return Diffuse(np.ones(3), _read_texture(r, "reflectance", kind))
        return Diffuse(r.colour("reflectance"))
    if plugin in ("conductor", "roughconductor"):
        eta, k = r.colour("eta"), r.colour("k")
        kind = _texture_type(text, "specular_reflectance")
        tex = _read_texture(r, "specular_reflectance", kind) if kind in ("Checkerboard", "BitmapTexture") else None
        spec = np.ones(3) if tex is not None else r.colour("specular_reflectance", np.ones(3))
        material = _material_name(eta, k)
        if plugin == "conductor":
            out = Conductor(eta, k, spec, material)
        else:
            if any(key.startswith("alpha_u") for key in params):
                au, av = r.colour("alpha_u", scalar=True), r.colour("alpha_v", scalar=True)
            else:
                au = av = r.colour("alpha", scalar=True)
            out = RoughConductor(r.distribution(), au, av, r.flag("sample_visible"), eta, k, spec, material)
        out.texture = tex          # scales specular_reflectance (then 1) per hit, as a diffuse's texture
        return out
    if plugin == "dielectric":
        return Dielectric(r.number("eta"), r.colour("specular_reflectance", np.ones(3)),
                          r.colour("specular_transmittance", np.ones(3)))
    if plugin == "thindielectric":
        return ThinDielectric(r.number("eta"), r.colour("specular_reflectance", np.ones(3)),
                              r.colour("specular_transmittance", np.ones(3)))
    if plugin == "plastic":
        return Plastic(r.colour("diffuse_reflectance"), r.colour("specular_reflectance", None),
                       r.number("eta"), r.flag("nonlinear"))
    if plugin == "roughplastic":
        return RoughPlastic(r.distribution(), r.number("alpha"), r.flag("sample_visible"),
                            r.colour("diffuse_reflectance"), r.colour("specular_reflectance", None),
                            r.number("eta"), r.flag("nonlinear"))
    if plugin == "twosided":
        m = re.search(r"^  brdf\[0\] = (.*?),\n  brdf\[1\] = (.*)\n\]\s*$", text, flags=re.S | re.M)
        if m is None:
            r.fail("cannot parse the nested BSDFs from its description")
        blocks = [_dedent(m.group(1)), _dedent(m.group(2))]
        nested = []
        for i, block in enumerate(blocks):
            prefix = f"brdf_{i}."
            sub = {k[len(prefix):]: v for k, v in params.items() if k.startswith(prefix)}
            if i == 1 and not sub and block == blocks[0]:
                nested.append(nested[0])             # one nested BSDF used on both sides
                continue
            sub_cls = block.split("[", 1)[0].strip()
            nested.append(_build(sub_cls, block, sub, f"{where} (twosided brdf[{i}])" if where else
                                 f"twosided brdf[{i}]"))
        if nested[1] is not nested[0]:
            _refuse_nesting(r, "twosided", nested, (BlendBSDF,))
        elif isinstance(nested[0], BlendBSDF):
            _refuse_nesting(r, "blendbsdf", (nested[0].bsdf_0, nested[0].bsdf_1), (TwoSided,))
        return TwoSided(nested[0], None if nested[1] is nested[0] else nested[1])
    if plugin == "roughdielectric":
        if any(key.startswith("alpha_u") for key in params):
            au, av = r.colour("alpha_u", scalar=True), r.colour("alpha_v", scalar=True)
            if au != av:
                r.fail("anisotropic roughness (alpha_u != alpha_v) is not supported; give one isotropic 'alpha'")
        else:
            au = r.colour("alpha", scalar=True)
        return RoughDielectric(r.distribution(), au, r.number("eta"), r.flag("sample_visible"),
                               r.colour("specular_reflectance", np.ones(3)),
                               r.colour("specular_transmittance", np.ones(3)))
    if plugin == "blendbsdf":
        m = re.search(r"^  nested_bsdf\[0\] = (.*?),\n  nested_bsdf\[1\] = (.*)\n\]\s*$", text, flags=re.S | re.M)
        if m is None:
            r.fail("cannot parse the nested BSDFs from its description")
        nested = [_build_nested(r, _dedent(m.group(i + 1)), f"bsdf_{i}.", f"blendbsdf bsdf[{i}]")
                  for i in range(2)]
        _refuse_nesting(r, "blendbsdf", nested, (BlendBSDF, Mask))
        return BlendBSDF(r.colour("weight", scalar=True), *nested)
    if plugin == "mask":
        m = re.search(r"^  nested_bsdf = (.*)\n\]\s*$", text, flags=re.S | re.M)
        if m is None:
            r.fail("cannot parse the nested BSDF from its description")
        nested = _build_nested(r, _dedent(m.group(1)), "nested_bsdf.", "mask bsdf")
        _refuse_nesting(r, "mask", [nested], (Mask,))
        return Mask(r.colour("opacity", scalar=True), nested)
    if plugin == "null":
        return Null()
    if cls in ("Principled", "PrincipledThin"):
        raise UnsupportedPluginError(cls, where, "not implemented in the RGB core; the nearest supported BSDFs are "
                                                 "roughplastic (a dielectric base), roughconductor (metallic), "
                                                 "roughdielectric (spec_trans) and a blendbsdf of them")
    raise UnsupportedPluginError(cls, where, "supported BSDFs are diffuse, conductor, roughconductor, "
                                             "dielectric, thindielectric, roughdielectric, plastic, roughplastic, "
                                             "twosided, blendbsdf, mask and null")


def _read_texture(r: "_Reader", name: str, kind: str):
    """The ``checkerboard``/``bitmap`` texture of parameter ``name`` (``transport.textures``)."""
    from .textures import Texture, srgb_to_linear
    plugin = xml_plugin_name(kind)
    to_uv = np.array(r.params[name + ".to_uv"].matrix, dtype=np.float64).reshape(3, 3)
    if plugin == "checkerboard":
        colours = []
        for c in ("color0", "color1"):
            keys = [k for k in r.params if k.startswith(f"{name}.{c}.")]
            if keys != [f"{name}.{c}.value"]:
                raise UnsupportedPluginError("checkerboard", r.where, f"{name} {c} must be a constant colour "
                                             "(a nested texture is not supported); use <rgb name=\"{c}\" .../>")
            colours.append(_rgb("checkerboard", c, r.params[f"{name}.{c}.value"]))
        return Texture("checkerboard", to_uv, colours[0], colours[1])
    m = re.search(rf'^  {re.escape(name)} = BitmapTexture\[\n    name = "([^"]*)",\n    resolution = "[^"]*",\n'
                  r"    raw = (\d)", r.text, flags=re.M)
    props = (_TEXTURE_PROPS.get() or {}).get(m.group(1) if m else None)
    if m is None or props is None:
        raise UnsupportedPluginError("bitmap", r.where, f"cannot read the filter_type/wrap_mode of the {name!r} "
                                     "bitmap (load it from a scene file, one bitmap per file name)")
    if props == "conflict":
        raise UnsupportedPluginError("bitmap", r.where, f"file {m.group(1)!r} is used by bitmaps with different "
                                     "filter_type/wrap_mode/raw; use one setting per file")
    filter_type, wrap_mode, srgb = props
    data = np.array(r.params[name + ".data"])
    if data.ndim != 3 or data.shape[2] not in (1, 3) or min(data.shape[:2]) < 2:
        raise UnsupportedPluginError("bitmap", r.where, f"{m.group(1)!r}: only Y or RGB images of at least 2x2 "
                                     f"texels are supported (got shape {data.shape}); use an RGB PNG or EXR")
    if data.dtype == np.uint8:
        data = data.astype(np.float64) / 255.0
        if srgb and m.group(2) == "0":
            data = srgb_to_linear(data)
    data = np.repeat(data.astype(np.float64), 3 // data.shape[2], axis=2)
    return Texture("bitmap", to_uv, data=np.ascontiguousarray(data), nearest=filter_type == "nearest",
                   wrap=wrap_mode)


def _refuse_nesting(r: "_Reader", plugin: str, nested, refused) -> None:
    """The compiled BSDFs nest three levels: mask > blendbsdf > twosided > the others (a twosided
    around one blendbsdf is read as a blend of twosided BSDFs)."""
    for part in nested:
        inner = part.front if isinstance(part, TwoSided) and plugin != "twosided" else part
        if isinstance(part, refused) or isinstance(inner, refused):
            what = inner if isinstance(inner, refused) else part
            r.fail(f"a {what.plugin!r} nested in {plugin!r} is not supported; nest them in the order "
                   f"mask > blendbsdf > twosided > the other BSDFs")


def _build_nested(r: "_Reader", block: str, prefix: str, label: str) -> BSDF:
    """A BSDF nested in ``blendbsdf``/``mask``: its parameters are those under ``prefix``."""
    sub = {k[len(prefix):]: v for k, v in r.params.items() if k.startswith(prefix)}
    where = f"{r.where} ({label})" if r.where else label
    b = _build(block.split("[", 1)[0].strip(), block, sub, where)
    for part in (b, getattr(b, "front", None), getattr(b, "back", None)):
        distr = getattr(part, "distr", None)
        if distr is not None and distr.alpha_u != distr.alpha_v:
            raise UnsupportedPluginError(part.plugin, where, "anisotropic roughness (alpha_u != alpha_v) is not "
                                                             "supported; give one isotropic 'alpha'")
    return b


def _dedent(block: str) -> str:
    """Remove the two-space indentation Mitsuba adds to nested ``to_string`` blocks."""
    return "\n".join(line[2:] if line.startswith("  ") else line for line in block.split("\n"))


#: While set (``transport.scene`` sets it around a scene's BSDFs), spectra that Mitsuba's RGB
#: variants cannot evaluate get a stand-in value and a line in this list instead of an error.
_RGB_REFUSALS: contextvars.ContextVar = contextvars.ContextVar("rgb_refusals", default=None)
#: Per bitmap file name: ``(filter_type, wrap_mode, 8-bit data are sRGB)`` from the scene's parser
#: nodes (Mitsuba's objects do not expose them), or "conflict" (``transport.scene`` sets it).
_TEXTURE_PROPS: contextvars.ContextVar = contextvars.ContextVar("texture_props", default=None)
#: The BSDFs built so far in one from_mitsuba call, by description (see _build).
_BUILT: contextvars.ContextVar = contextvars.ContextVar("built_bsdfs", default=None)


def from_mitsuba(mi_bsdf, where: str = "", *, rgb_refusals: list | None = None,
                 texture_props: dict | None = None) -> BSDF:
    """Build our BSDF from a Mitsuba BSDF object loaded in an RGB variant (e.g. ``scalar_rgb``).

    Numeric parameters come from ``mi.traverse(mi_bsdf)``; properties that are not traversed
    (``distribution``, ``sample_visible``, ``nonlinear``, nested BSDFs of ``twosided``) are read from
    ``str(mi_bsdf)``. A conductor whose RGB ``eta``/``k`` equal a Mitsuba preset's keeps that name
    in ``.material``.

    Parameters
    ----------
    mi_bsdf : mitsuba.BSDF
        The object, e.g. ``shape.bsdf()`` of ``mi.load_file(path, optimize=False)``.
    where : str
        Where it came from (scene file, shape id), for error messages.
    rgb_refusals : list, optional
        Where given, an ``irregular``/``regular``/``blackbody`` spectrum (which Mitsuba's RGB
        variants cannot evaluate) gets a stand-in value and a line here instead of an error.
    texture_props : dict, optional
        ``bitmap`` settings per file name (``transport.scene`` reads them from the parser nodes);
        without them a bitmap texture is refused.

    Raises
    ------
    UnsupportedPluginError
        For plugins other than the supported ones, textured parameters (anything but uniform or
        rgb constants), or an unreadable description.
    ValueError
        If ``mi_bsdf`` was not loaded in an RGB variant.
    """
    import mitsuba as mi
    variant = mi_bsdf.variant_name() if hasattr(mi_bsdf, "variant_name") else mi.variant()
    if not str(variant).endswith("_rgb"):
        raise ValueError(f"from_mitsuba needs a BSDF loaded in an RGB variant (e.g. scalar_rgb), got {variant!r}")
    cls = mi_bsdf.class_name()
    params = mi.traverse(mi_bsdf)
    values = {k: params[k] for k in params.keys()}
    token, token_built = _RGB_REFUSALS.set(rgb_refusals), _BUILT.set({})
    token_tex = _TEXTURE_PROPS.set(texture_props)
    try:
        return _build(cls, str(mi_bsdf), values, where)
    finally:
        _RGB_REFUSALS.reset(token)
        _BUILT.reset(token_built)
        _TEXTURE_PROPS.reset(token_tex)
