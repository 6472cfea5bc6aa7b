"""Fresnel terms and mirror/refraction directions, as Mitsuba 3.9.1 implements them.

Port of ``include/mitsuba/render/fresnel.h``; every function is elementwise numpy and broadcasts
(e.g. an ``(n, 1)`` cosine against ``(3,)`` RGB indices gives ``(n, 3)``). Float64 throughout.
Directions are in the local shading frame (z = normal), ``(n, 3)`` arrays.
"""
from __future__ import annotations

import numpy as np

__all__ = [
    "fresnel_dielectric", "fresnel_conductor", "fresnel_diffuse_reflectance",
    "reflect", "reflect_about", "refract", "refract_about",
]


def fresnel_dielectric(cos_theta_i, eta):
    """Unpolarized Fresnel reflectance of a dielectric interface (Mitsuba's ``fresnel``).

    Parameters
    ----------
    cos_theta_i : array_like
        Cosine between the incident direction and the normal; a negative value means the ray
        arrives from the inside, and ``eta`` is inverted.
    eta : array_like
        Relative index of refraction ``η = η_int / η_ext``.

    Returns
    -------
    r : ndarray
        Reflectance; 1 under total internal reflection and at exactly grazing incidence, 0 when
        ``η == 1`` (index-matched).
    cos_theta_t : ndarray
        Signed cosine of the refracted direction (opposite sign to ``cos_theta_i``).
    eta_it, eta_ti : ndarray
        Relative IORs ``η_i/η_t`` and ``η_t/η_i`` of the event.
    """
    cos_theta_i = np.asarray(cos_theta_i, dtype=np.float64)
    eta = np.asarray(eta, dtype=np.float64)
    outside = cos_theta_i >= 0.0
    rcp_eta = 1.0 / eta
    eta_it = np.where(outside, eta, rcp_eta)                      # η_i / η_t
    eta_ti = np.where(outside, rcp_eta, eta)                      # η_t / η_i
    # Snell's law: squared cosine of the transmitted direction
    cos_theta_t_sqr = 1.0 - (1.0 - cos_theta_i * cos_theta_i) * eta_ti * eta_ti
    cos_i = np.abs(cos_theta_i)
    cos_t = np.sqrt(np.maximum(cos_theta_t_sqr, 0.0))
    index_matched = eta == 1.0
    special = index_matched | (cos_i == 0.0)
    with np.errstate(divide="ignore", invalid="ignore"):
        a_s = (cos_i - eta_it * cos_t) / (cos_i + eta_it * cos_t)      # s-polarised amplitude
        a_p = (cos_t - eta_it * cos_i) / (cos_t + eta_it * cos_i)      # p-polarised amplitude
        r = 0.5 * (a_s * a_s + a_p * a_p)
    r = np.where(special, np.where(index_matched, 0.0, 1.0), r)
    # cos_t == 0 under TIR gives a_s = a_p = 1 -> r = 1 as in Mitsuba
    cos_theta_t = np.where(cos_theta_i >= 0.0, -cos_t, cos_t)     # mulsign_neg
    return r, cos_theta_t, eta_it, eta_ti


def fresnel_conductor(cos_theta_i, eta, k):
    """Unpolarized Fresnel reflectance of a conductor with complex IOR ``η + i k``.

    Moeller's formula (average of r_s and r_p), as ``fresnel_conductor`` in Mitsuba. With
    ``η = 0, k = 1`` it is identically 1 (Mitsuba's ``material='none'`` perfect mirror).

    Parameters
    ----------
    cos_theta_i : array_like
        Cosine of the incident angle (≥ 0).
    eta, k : array_like
        Real and imaginary parts of the relative IOR; broadcast against ``cos_theta_i``.
    """
    c = np.asarray(cos_theta_i, dtype=np.float64)
    eta = np.asarray(eta, dtype=np.float64)
    k = np.asarray(k, dtype=np.float64)
    c2 = c * c
    s2 = 1.0 - c2
    s4 = s2 * s2
    temp_1 = eta * eta - k * k - s2
    a2pb2 = np.sqrt(np.maximum(temp_1 * temp_1 + 4.0 * k * k * eta * eta, 0.0))
    a = np.sqrt(np.maximum(0.5 * (a2pb2 + temp_1), 0.0))
    term_1 = a2pb2 + c2
    term_2 = 2.0 * c * a
    with np.errstate(divide="ignore", invalid="ignore"):
        r_s = (term_1 - term_2) / (term_1 + term_2)
        term_3 = a2pb2 * c2 + s4
        term_4 = term_2 * s2
        r_p = r_s * (term_3 - term_4) / (term_3 + term_4)
    return 0.5 * (r_s + r_p)


def fresnel_diffuse_reflectance(eta):
    """Hemispherically averaged (diffuse) Fresnel reflectance ``F_dr(η)``.

    Egan and Hilgeman (1973) fit for ``η < 1``, d'Eon and Irving (2011) polynomial in ``1/η``
    otherwise, as ``fresnel_diffuse_reflectance`` in Mitsuba.
    """
    eta = np.asarray(eta, dtype=np.float64)
    inv_eta = 1.0 / eta
    approx_1 = 0.0636 * inv_eta + eta * (eta * -1.4399 + 0.7099) + 0.6681
    x = inv_eta
    approx_2 = 0.919317 + x * (-3.4793 + x * (6.75335 + x * (-7.80989 + x * (4.98554 + x * -1.36881))))
    return np.where(eta < 1.0, approx_1, approx_2)


def reflect(wi):
    """Mirror ``wi`` about the local normal z: ``(-x, -y, z)``."""
    return wi * np.array([-1.0, -1.0, 1.0])


def reflect_about(wi, m):
    """Mirror ``wi`` about the (micro)normal ``m``: ``2 (wi·m) m − wi``."""
    d = np.einsum("ij,ij->i", wi, m)
    return 2.0 * d[:, None] * m - wi


def refract(wi, cos_theta_t, eta_ti):
    """Refract ``wi`` through the local normal z given ``cos_theta_t`` and ``η_ti`` from
    :func:`fresnel_dielectric`: ``(-η_ti x, -η_ti y, cos θt)``."""
    eta_ti = np.asarray(eta_ti, dtype=np.float64)
    return np.stack([-eta_ti * wi[:, 0], -eta_ti * wi[:, 1], np.broadcast_to(cos_theta_t, wi[:, 0].shape)],
                    axis=1)


def refract_about(wi, m, cos_theta_t, eta_ti):
    """Refract ``wi`` through the microfacet normal ``m``: ``m (wi·m η_ti + cos θt) − η_ti wi``."""
    d = np.einsum("ij,ij->i", wi, m)
    return m * (d * eta_ti + cos_theta_t)[:, None] - wi * np.asarray(eta_ti)[..., None]
