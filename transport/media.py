"""Homogeneous-medium helpers: transmittance, free-flight sampling, phase functions.

Everything is vectorised over ``(n,)`` distances / cosines and RGB coefficient triples ``(3,)``.
Conventions follow Mitsuba's ``homogeneous`` medium (``../shared/mitsuba/NOTES.md`` §4.4):
``σt = scale·sigma_t``, ``σs = σt·albedo``; the Henyey–Greenstein phase function with ``g > 0``
scatters forward.

Free-flight samplers take their uniforms explicitly (``u`` in ``[0, 1)``) and come with their pdfs,
following pbrt-v4's sampler/pdf pairs. The scalar coefficient ``σ̄`` used for *sampling* a chromatic
medium is the caller's choice; :func:`sampling_coefficient` gives the one the photon planes and the
brute-force single-scattering estimator use (the smallest channel, so that the per-channel
correction ``T_c(t) / T̄(t) = exp(-(σt_c − σ̄) t)`` never exceeds one).
"""
from __future__ import annotations

import numpy as np

__all__ = [
    "transmittance", "sampling_coefficient",
    "sample_exponential", "exponential_pdf", "exponential_survival",
    "sample_truncated_exponential", "truncated_exponential_pdf",
    "isotropic_phase", "hg_phase", "sample_hg", "phase_eval",
]

INV_FOUR_PI = 1.0 / (4.0 * np.pi)


def _sigma(sigma) -> np.ndarray:
    s = np.asarray(sigma, dtype=np.float64)
    if np.any(s < 0) or not np.all(np.isfinite(s)):
        raise ValueError(f"extinction coefficients must be finite and >= 0, got {s.tolist()}")
    return s


def transmittance(sigma_t, dist) -> np.ndarray:
    """Beer–Lambert transmittance ``T(d) = exp(-σt d)``.

    Parameters
    ----------
    sigma_t : array_like (3,) or scalar
        Extinction coefficient(s), >= 0.
    dist : array_like (n,)
        Distances, >= 0; ``inf`` is allowed (``T = 0``, or 1 where ``σt = 0``).

    Returns
    -------
    ndarray (n, 3) for an RGB ``sigma_t`` (``(n,)`` for a scalar one), float64.
    """
    s = _sigma(sigma_t)
    d = np.asarray(dist, dtype=np.float64)
    with np.errstate(invalid="ignore"):   # 0 · inf: a vacuum transmits everything
        if s.ndim == 0:
            prod = np.where(s > 0, s * d, 0.0)
        else:
            prod = np.where(s[None, :] > 0, s[None, :] * d[:, None], 0.0)
    return np.exp(-prod)


def sampling_coefficient(sigma_t) -> float:
    """The scalar coefficient ``σ̄ = min_c σt_c`` used to sample distances in an RGB medium."""
    return float(np.min(_sigma(sigma_t)))


def sample_exponential(sigma: float, u) -> np.ndarray:
    """Free-flight distance ``t = -ln(1 - u) / σ`` with pdf ``σ e^{-σ t}`` (``inf`` for ``σ = 0``)."""
    u = np.asarray(u, dtype=np.float64)
    if sigma <= 0:
        return np.full(u.shape, np.inf)
    return -np.log1p(-u) / sigma


def exponential_pdf(sigma: float, t) -> np.ndarray:
    """``σ e^{-σ t}``."""
    t = np.asarray(t, dtype=np.float64)
    return sigma * np.exp(-sigma * t)


def exponential_survival(sigma: float, t) -> np.ndarray:
    """``P(T > t) = e^{-σ t}`` of the exponential distribution (1 everywhere for ``σ = 0``)."""
    t = np.asarray(t, dtype=np.float64)
    return np.exp(-sigma * t) if sigma > 0 else np.ones_like(t)


def sample_truncated_exponential(sigma: float, u, tmax) -> np.ndarray:
    """Distance on ``[0, tmax)`` with pdf ``σ e^{-σ t} / (1 - e^{-σ tmax})``.

    The limit ``σ → 0`` is the uniform distribution on ``[0, tmax)``; it is computed with
    ``expm1``/``log1p`` so small ``σ tmax`` keeps full precision.
    """
    u = np.asarray(u, dtype=np.float64)
    tmax = np.asarray(tmax, dtype=np.float64)
    if np.any(~np.isfinite(tmax)) or np.any(tmax <= 0):
        raise ValueError("sample_truncated_exponential needs finite tmax > 0")
    if sigma <= 0:
        return u * tmax
    # Inverse CDF: t = -ln(1 - u (1 - e^{-σ tmax})) / σ
    return -np.log1p(u * np.expm1(-sigma * tmax)) / sigma


def truncated_exponential_pdf(sigma: float, t, tmax) -> np.ndarray:
    """Pdf of :func:`sample_truncated_exponential` at ``t`` (0 outside ``[0, tmax)``)."""
    t = np.asarray(t, dtype=np.float64)
    tmax = np.asarray(tmax, dtype=np.float64)
    inside = (t >= 0) & (t < tmax)
    if sigma <= 0:
        return np.where(inside, 1.0 / np.where(tmax > 0, tmax, 1.0), 0.0)
    return np.where(inside, sigma * np.exp(-sigma * t) / -np.expm1(-sigma * tmax), 0.0)


# ----- Phase functions -----

def isotropic_phase(n: int) -> np.ndarray:
    """``1 / 4π`` for ``n`` queries."""
    return np.full(n, INV_FOUR_PI)


def hg_phase(cos_theta, g: float) -> np.ndarray:
    """Henyey–Greenstein ``(1 − g²) / (4π (1 + g² − 2 g cosθ)^{3/2})``.

    ``cos_theta`` is the cosine between the *propagation* directions before and after scattering
    (``cosθ = 1`` is straight on), so ``g > 0`` scatters forward as in Mitsuba's ``hg``
    (which writes ``1 + g² + 2g·dot(wo, wi)`` with ``wi = -ray.d``).
    """
    if not -1.0 < g < 1.0:
        raise ValueError(f"Henyey-Greenstein g must be in (-1, 1), got {g}")
    c = np.asarray(cos_theta, dtype=np.float64)
    denom = 1.0 + g * g - 2.0 * g * c
    return INV_FOUR_PI * (1.0 - g * g) / (denom * np.sqrt(denom))


def sample_hg(d_in: np.ndarray, g: float, u: np.ndarray) -> np.ndarray:
    """Sample an outgoing propagation direction around ``d_in`` (n, 3) with pdf :func:`hg_phase`."""
    from .sampling import build_frame, to_world

    if not -1.0 < g < 1.0:
        raise ValueError(f"Henyey-Greenstein g must be in (-1, 1), got {g}")
    u = np.asarray(u, dtype=np.float64)
    if abs(g) < 1e-3:
        cos_t = 1.0 - 2.0 * u[:, 0]
    else:
        sq = (1.0 - g * g) / (1.0 + g - 2.0 * g * u[:, 0])
        cos_t = (1.0 + g * g - sq * sq) / (2.0 * g)
    cos_t = np.clip(cos_t, -1.0, 1.0)
    sin_t = np.sqrt(np.maximum(0.0, 1.0 - cos_t * cos_t))
    phi = 2.0 * np.pi * u[:, 1]
    local = np.stack([sin_t * np.cos(phi), sin_t * np.sin(phi), cos_t], axis=1)
    s, t = build_frame(d_in)
    return to_world(local, s, t, d_in)


def phase_eval(medium, cos_theta) -> np.ndarray:
    """The phase function of a ``transport.scene.HomogeneousMedium`` (isotropic or ``hg``)."""
    c = np.asarray(cos_theta, dtype=np.float64)
    g = float(getattr(medium, "g", 0.0))
    if getattr(medium, "phase", "isotropic") == "isotropic" or g == 0.0:
        return np.full(c.shape, INV_FOUR_PI)
    return hg_phase(c, g)
