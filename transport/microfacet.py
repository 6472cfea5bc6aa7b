"""Beckmann and GGX microfacet distributions, as Mitsuba 3.9.1 implements them.

A vectorised numpy port of ``include/mitsuba/render/microfacet.h``: the distribution ``D(m)``, the
Smith masking term ``G1`` (Beckmann through its rational approximation), the visible-normal (VNDF)
sampler of Heitz and d'Eon (2014) with Jakob's numerical Beckmann inversion and Heitz's (2018)
GGX routine, the classic (non-visible) sampler, and the Gauss-Legendre reflectance and
transmittance integrals ``eval_reflectance`` / ``eval_transmittance`` that ``roughplastic``
tabulates. All directions are local-frame ``(n, 3)`` float64 arrays.

References
----------
.. [1] B. Walter, S. Marschner, H. Li, K. Torrance, "Microfacet Models for Refraction through
   Rough Surfaces", EGSR 2007.
.. [2] E. Heitz, E. d'Eon, "Importance Sampling Microfacet-Based BSDFs using the Distribution of
   Visible Normals", EGSR 2014.
.. [3] E. Heitz, "Sampling the GGX Distribution of Visible Normals", JCGT 7(4), 2018.
"""
from __future__ import annotations

import numpy as np
from scipy.special import erf, erfinv

from .fresnel import fresnel_dielectric, reflect_about, refract_about

__all__ = ["MicrofacetDistribution", "eval_reflectance", "eval_transmittance",
           "square_to_uniform_disk_concentric", "DISTRIBUTIONS"]

DISTRIBUTIONS = ("beckmann", "ggx")
_INV_SQRT_PI = 1.0 / np.sqrt(np.pi)


def square_to_uniform_disk_concentric(u):
    """Shirley-Chiu concentric map of ``u`` ``(n, 2)`` onto the unit disk (Mitsuba's branch-free
    version); returns ``(n, 2)``."""
    x = 2.0 * u[:, 0] - 1.0
    y = 2.0 * u[:, 1] - 1.0
    is_zero = (x == 0.0) & (y == 0.0)
    quadrant_1_or_3 = np.abs(x) < np.abs(y)
    r = np.where(quadrant_1_or_3, y, x)
    rp = np.where(quadrant_1_or_3, x, y)
    with np.errstate(divide="ignore", invalid="ignore"):
        phi = 0.25 * np.pi * rp / r
    phi = np.where(quadrant_1_or_3, 0.5 * np.pi - phi, phi)
    phi = np.where(is_zero, 0.0, phi)
    return np.stack([r * np.cos(phi), r * np.sin(phi)], axis=1)


class MicrofacetDistribution:
    """Beckmann or GGX normal distribution with roughness ``(α_u, α_v)``.

    Parameters
    ----------
    kind : {"beckmann", "ggx"}
        Distribution type (Mitsuba's default is Beckmann).
    alpha_u, alpha_v : float
        Roughness along the tangent (x) and bitangent (y); clamped to ≥ 1e-4 as in Mitsuba.
        Alpha is used as given (the Beckmann RMS slope), not squared.
    sample_visible : bool
        Sample the distribution of visible normals (default, as Mitsuba) or ``D(m) cos θm``.
    """

    def __init__(self, kind: str, alpha_u: float, alpha_v: float | None = None,
                 sample_visible: bool = True):
        if kind not in DISTRIBUTIONS:
            raise ValueError(f"invalid microfacet distribution {kind!r}, must be 'beckmann' or 'ggx'")
        alpha_v = alpha_u if alpha_v is None else alpha_v
        for name, a in (("alpha_u", alpha_u), ("alpha_v", alpha_v)):
            if not np.isfinite(a) or a < 0.0:
                raise ValueError(f"microfacet {name} must be a finite number >= 0, got {a!r}")
        self.kind = kind
        self.alpha_u = max(float(alpha_u), 1e-4)
        self.alpha_v = max(float(alpha_v), 1e-4)
        self.sample_visible = bool(sample_visible)

    @property
    def is_isotropic(self) -> bool:
        return self.alpha_u == self.alpha_v

    def __repr__(self):
        return (f"MicrofacetDistribution({self.kind!r}, alpha_u={self.alpha_u}, "
                f"alpha_v={self.alpha_v}, sample_visible={self.sample_visible})")

    # ----- Distribution -----------------------------------------------------------------------
    def D(self, m):
        """Microfacet distribution ``D(m)`` ``(n,)`` [1, eqs. 25 and 33], anisotropic form.

        Beckmann: ``exp(−(x²/α_u² + y²/α_v²)/z²) / (π α_u α_v z⁴)``;
        GGX: ``1 / (π α_u α_v (x²/α_u² + y²/α_v² + z²)²)``. Set to 0 where ``D cos θm ≤ 1e-20``.
        """
        au, av = self.alpha_u, self.alpha_v
        x, y, z = m[:, 0], m[:, 1], m[:, 2]
        z2 = z * z
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            if self.kind == "beckmann":
                result = np.exp(-((x / au) ** 2 + (y / av) ** 2) / z2) / (np.pi * au * av * z2 * z2)
            else:
                result = 1.0 / (np.pi * au * av * ((x / au) ** 2 + (y / av) ** 2 + z2) ** 2)
            keep = result * z > 1e-20
        return np.where(keep, result, 0.0)

    def G1(self, v, m):
        """Smith masking ``G1(v, m)`` ``(n,)``.

        Beckmann uses Walter et al.'s rational approximation [1, eq. 27] in ``a = 1/(α tan θ)``:
        1 for ``a ≥ 1.6``, else ``(3.535a + 2.181a²)/(1 + 2.276a + 2.577a²)``; GGX is exact,
        ``2/(1 + √(1 + α² tan²θ))`` [1, eq. 34]. 1 at normal incidence, 0 when
        ``(v·m) v_z ≤ 0``.
        """
        xy_alpha_2 = (self.alpha_u * v[:, 0]) ** 2 + (self.alpha_v * v[:, 1]) ** 2
        with np.errstate(divide="ignore", invalid="ignore"):
            tan_theta_alpha_2 = xy_alpha_2 / (v[:, 2] * v[:, 2])
            if self.kind == "beckmann":
                a = 1.0 / np.sqrt(tan_theta_alpha_2)
                a2 = a * a
                result = np.where(a >= 1.6, 1.0, (3.535 * a + 2.181 * a2) / (1.0 + 2.276 * a + 2.577 * a2))
            else:
                result = 2.0 / (1.0 + np.sqrt(1.0 + tan_theta_alpha_2))
        result = np.where(xy_alpha_2 == 0.0, 1.0, result)
        vm = np.einsum("ij,ij->i", v, m)
        return np.where(vm * v[:, 2] <= 0.0, 0.0, result)

    def G1_exact(self, v, m):
        """Exact Smith masking ``1/(1 + Λ(a))`` (for GGX identical to :meth:`G1`).

        For Beckmann ``Λ(a) = (erf(a) − 1)/2 + exp(−a²)/(2a√π)`` [1, eq. 27 before its rational
        fit]. Mitsuba's visible-normal sampler inverts the VNDF built on this exact term, while its
        ``pdf``/``eval`` use the rational :meth:`G1` (≤ 0.35 % apart), so at grazing incidence a
        Beckmann sampler and its pdf differ slightly by design; we keep both exactly as Mitsuba.
        """
        if self.kind != "beckmann":
            return self.G1(v, m)
        xy_alpha_2 = (self.alpha_u * v[:, 0]) ** 2 + (self.alpha_v * v[:, 1]) ** 2
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            a = np.abs(v[:, 2]) / np.sqrt(xy_alpha_2)
            lam = 0.5 * (erf(a) - 1.0) + np.exp(-a * a) / (2.0 * a * np.sqrt(np.pi))
            result = 1.0 / (1.0 + lam)
        result = np.where(xy_alpha_2 == 0.0, 1.0, result)
        vm = np.einsum("ij,ij->i", v, m)
        return np.where(vm * v[:, 2] <= 0.0, 0.0, result)

    def G(self, wi, wo, m):
        """Separable Smith shadowing-masking ``G1(wi, m) G1(wo, m)``."""
        return self.G1(wi, m) * self.G1(wo, m)

    def pdf(self, wi, m):
        """Density of :meth:`sample` over microfacet normals (solid angle of ``m``).

        Visible normals: ``D(m) G1(wi, m) |wi·m| / cos θi`` [2, eq. 2]; otherwise ``D(m) cos θm``.
        """
        result = self.D(m)
        if self.sample_visible:
            with np.errstate(divide="ignore", invalid="ignore"):
                result = result * self.G1(wi, m) * np.abs(np.einsum("ij,ij->i", wi, m)) / wi[:, 2]
        else:
            result = result * m[:, 2]
        return result

    # ----- Sampling ---------------------------------------------------------------------------
    def sample(self, wi, u):
        """Sample a microfacet normal; returns ``(m (n, 3), pdf (n,))`` as Mitsuba's ``sample``.

        Parameters
        ----------
        wi : (n, 3) ndarray
            Incident direction (only used by visible-normal sampling).
        u : (n, 2) ndarray
            Uniform variates.
        """
        au, av = self.alpha_u, self.alpha_v
        if not self.sample_visible:
            if self.is_isotropic:
                phi = 2.0 * np.pi * u[:, 1]
                sin_phi, cos_phi = np.sin(phi), np.cos(phi)
                alpha_2 = au * au
            else:
                ratio = av / au
                tmp = ratio * np.tan(2.0 * np.pi * u[:, 1])
                cos_phi = 1.0 / np.sqrt(tmp * tmp + 1.0)
                cos_phi = np.copysign(cos_phi, np.abs(u[:, 1] - 0.5) - 0.25)
                sin_phi = cos_phi * tmp
                alpha_2 = 1.0 / ((cos_phi / au) ** 2 + (sin_phi / av) ** 2)
            with np.errstate(divide="ignore", invalid="ignore"):
                if self.kind == "beckmann":
                    cos_theta = 1.0 / np.sqrt(1.0 - alpha_2 * np.log(1.0 - u[:, 0]))
                    cos_theta_2 = cos_theta * cos_theta
                    cos_theta_3 = np.maximum(cos_theta_2 * cos_theta, 1e-20)
                    pdf = (1.0 - u[:, 0]) / (np.pi * au * av * cos_theta_3)
                else:
                    tan_theta_m_2 = alpha_2 * u[:, 0] / (1.0 - u[:, 0])
                    cos_theta = 1.0 / np.sqrt(1.0 + tan_theta_m_2)
                    cos_theta_2 = cos_theta * cos_theta
                    temp = 1.0 + tan_theta_m_2 / alpha_2
                    cos_theta_3 = np.maximum(cos_theta_2 * cos_theta, 1e-20)
                    pdf = 1.0 / (np.pi * au * av * cos_theta_3 * temp * temp)
            sin_theta = np.sqrt(np.maximum(1.0 - cos_theta_2, 0.0))
            m = np.stack([cos_phi * sin_theta, sin_phi * sin_theta, cos_theta], axis=1)
            return m, pdf

        # Step 1: stretch wi
        x, y, z = au * wi[:, 0], av * wi[:, 1], wi[:, 2]
        inv_norm = 1.0 / np.sqrt(x * x + y * y + z * z)
        x, y, z = x * inv_norm, y * inv_norm, z * inv_norm
        sin_theta_2 = x * x + y * y                                  # Frame3f::sincos_phi
        on_pole = sin_theta_2 <= 4.0 * 2.0 ** -24
        inv_sin_theta = 1.0 / np.sqrt(np.where(on_pole, 1.0, sin_theta_2))
        cos_phi = np.where(on_pole, 1.0, np.clip(x * inv_sin_theta, -1.0, 1.0))
        sin_phi = np.where(on_pole, 0.0, np.clip(y * inv_sin_theta, -1.0, 1.0))
        # Step 2: simulate P22_{wi}(slope.x, slope.y, 1, 1)
        sx, sy = self._sample_visible_11(z, u)
        # Step 3: rotate & unstretch
        sx, sy = (cos_phi * sx - sin_phi * sy) * au, (sin_phi * sx + cos_phi * sy) * av
        # Step 4: compute normal & pdf
        inv_norm = 1.0 / np.sqrt(sx * sx + sy * sy + 1.0)
        m = np.empty((wi.shape[0], 3))
        m[:, 0] = -sx * inv_norm
        m[:, 1] = -sy * inv_norm
        m[:, 2] = inv_norm
        with np.errstate(divide="ignore", invalid="ignore"):
            pdf = self.D(m) * self.G1(wi, m) * np.abs(np.einsum("ij,ij->i", wi, m)) / wi[:, 2]
        return m, pdf

    def _sample_visible_11(self, cos_theta_i, u):
        """Slopes ``(x, y)`` of a visible normal for ``α = 1`` (Mitsuba's ``sample_visible_11``)."""
        if self.kind == "beckmann":
            # Jakob's numerical inversion, parameterised in the erf() domain
            with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
                tan_theta_i = np.sqrt(np.maximum(1.0 - cos_theta_i * cos_theta_i, 0.0)) / cos_theta_i
                cot_theta_i = 1.0 / tan_theta_i
                maxval = erf(cot_theta_i)
                u = np.clip(u, 1e-6, 1.0 - 1e-6)
                # Initial guess: analytic solution for θi = π/2
                x = maxval - (maxval + 1.0) * erf(np.sqrt(-np.log(u[:, 0])))
                # Normalisation of the CDF
                ux = u[:, 0] * (1.0 + maxval + _INV_SQRT_PI * tan_theta_i * np.exp(-cot_theta_i * cot_theta_i))
                for _ in range(3):                                  # three Newton steps (vectorised)
                    slope = erfinv(x)
                    value = 1.0 + x + _INV_SQRT_PI * tan_theta_i * np.exp(-slope * slope) - ux
                    derivative = 1.0 - slope * tan_theta_i
                    x = x - value / derivative
            return erfinv(x), erfinv(2.0 * u[:, 1] - 1.0)
        # GGX: choose a projection direction and re-scale the sample (Heitz 2018)
        p = square_to_uniform_disk_concentric(u)
        s = 0.5 * (1.0 + cos_theta_i)
        px = p[:, 0]
        h = np.sqrt(np.maximum(1.0 - px * px, 0.0))
        py = h + (p[:, 1] - h) * s                                   # lerp(h, p.y, s)
        z = np.sqrt(np.maximum(1.0 - px * px - py * py, 0.0))
        sin_theta_i = np.sqrt(np.maximum(1.0 - cos_theta_i * cos_theta_i, 0.0))
        norm = 1.0 / (sin_theta_i * py + cos_theta_i * z)
        return (cos_theta_i * py - sin_theta_i * z) * norm, px * norm


def _gauss_legendre_grid(res):
    """Tensor Gauss-Legendre nodes on [0, 1]² and their weights (Mitsuba's ``quad`` use)."""
    nodes, weights = np.polynomial.legendre.leggauss(res)
    nx, ny = np.meshgrid(nodes, nodes, indexing="ij")
    wx, wy = np.meshgrid(weights, weights, indexing="ij")
    u = np.stack([nx.ravel(), ny.ravel()], axis=1) * 0.5 + 0.5
    return u, (wx * wy).ravel() * 0.25


def _vndf_quadrature(distr, wi, eta):
    """Common set-up: VNDF normals at the quadrature nodes for each ``wi`` (rows of ``(k, 3)``)."""
    if not distr.sample_visible:
        raise ValueError("eval_reflectance()/eval_transmittance() require visible normal sampling")
    res = 32 if eta > 1.0 else 128
    u, w = _gauss_legendre_grid(res)
    k, q = wi.shape[0], u.shape[0]
    wi_rep = np.repeat(wi, q, axis=0)
    m, _ = distr.sample(wi_rep, np.tile(u, (k, 1)))
    return wi_rep, m, np.tile(w, k), k, q


def eval_reflectance(distr: MicrofacetDistribution, wi, eta: float):
    """Directional albedo of the rough dielectric reflection lobe for each row of ``wi``.

    ``∫ D_wi(m) F(wi·m, η) G1(wo, m) dm`` with ``wo`` the mirror of ``wi`` about ``m`` and ``D_wi``
    the visible-normal density, evaluated like Mitsuba's ``eval_reflectance``: a Gauss-Legendre
    quadrature over the VNDF sample space (32² nodes if ``η > 1``, else 128²).
    """
    wi = np.asarray(wi, dtype=np.float64)
    wi_rep, m, w, k, q = _vndf_quadrature(distr, wi, eta)
    wo = reflect_about(wi_rep, m)
    f = fresnel_dielectric(np.einsum("ij,ij->i", wi_rep, m), eta)[0]
    smith = distr.G1(wo, m) * f
    smith = np.where((wo[:, 2] <= 0.0) | (wi_rep[:, 2] <= 0.0), 0.0, smith)
    return (smith * w).reshape(k, q).sum(axis=1)


def eval_transmittance(distr: MicrofacetDistribution, wi, eta: float):
    """Directional transmittance through a rough dielectric boundary for each row of ``wi``.

    ``∫ D_wi(m) (1 − F(wi·m, η)) G1(wt, m) dm`` with ``wt`` the refraction of ``wi`` through ``m``,
    evaluated like Mitsuba's ``eval_transmittance`` (same quadrature as :func:`eval_reflectance`).
    """
    wi = np.asarray(wi, dtype=np.float64)
    wi_rep, m, w, k, q = _vndf_quadrature(distr, wi, eta)
    f, cos_theta_t, _, eta_ti = fresnel_dielectric(np.einsum("ij,ij->i", wi_rep, m), eta)
    wt = refract_about(wi_rep, m, cos_theta_t, eta_ti)
    smith = distr.G1(wt, m) * (1.0 - f)
    smith = np.where(wt[:, 2] * wi_rep[:, 2] >= 0.0, 0.0, smith)
    return (smith * w).reshape(k, q).sum(axis=1)
