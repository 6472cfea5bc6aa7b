"""Chromatic homogeneous media for the spectral path tracer: σt(λ), albedo(λ), free-flight sampling
under the driving wavelength and the per-wavelength distance pdfs of paper §5 (hero/SMIS bookkeeping).

Conventions are Mitsuba's ``homogeneous`` medium (``../shared/mitsuba/NOTES.md`` §4.4):
``σt(λ) = scale · sigma_t(λ)``, ``σs = σt·albedo``; isotropic or Henyey–Greenstein phase
(:mod:`transport.media` supplies the phase functions). In a spectral variant an RGB ``sigma_t`` in
[0, 1] is the Jakob–Hanika upsampling times ``scale``; explicit spectra are used as they are.

Free-flight sampling draws ``t ~ σt(λ_0) e^{−σt(λ_0) t}`` with the driving wavelength λ_0 (lane 0,
as Mitsuba's spectral ``volpath``). For the path pdf under every carried wavelength λ_j the same
event has density

* ``p_j(t) = σt(λ_j) e^{−σt(λ_j) t}`` if the path scatters at ``t`` (and throughput factor
  ``f_j = σs(λ_j) e^{−σt(λ_j) t}``),
* ``P_j = e^{−σt(λ_j) t_surf}`` if it passes to the next surface (``f_j = e^{−σt(λ_j) t_surf}``),

(:func:`free_flight_factors`), which the integrator folds into ``β_i = F_i/p_0`` and
``r_j = p_j/p_0``. Scattering albedo-weighted estimation is unbiased for every λ_j with
``σt(λ_j) > 0``; the SMIS/hero weights keep it robust when σt spans many orders of magnitude.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import UnsupportedPluginError
from ..media import hg_phase, sample_hg
from ..sampling import dot
from ..spectra import ConstantSpectrum, ScaledSpectrum, Spectrum, spectrum_from_mitsuba_params

__all__ = ["SpectralMedium", "MediumTopology", "from_mitsuba_spectral", "free_flight_factors", "sample_free_flight",
           "transmittance"]

INV_FOUR_PI = 1.0 / (4.0 * np.pi)


@dataclass
class SpectralMedium:
    """A homogeneous medium with spectral coefficients.

    Attributes
    ----------
    id : str
        Mitsuba id (matches ``transport.scene.HomogeneousMedium.id``).
    sigma_t : Spectrum
        Extinction σt(λ) in 1/length, ``scale`` already applied.
    albedo : Spectrum
        Single-scattering albedo(λ) in [0, 1].
    g : float
        Henyey–Greenstein asymmetry (0: isotropic).
    """

    id: str
    sigma_t: Spectrum
    albedo: Spectrum
    g: float = 0.0

    def coefficients(self, lam) -> tuple[np.ndarray, np.ndarray]:
        """``(σt, σs)`` at ``lam``, same shape."""
        st = np.maximum(self.sigma_t.eval(lam), 0.0)
        return st, st * np.clip(self.albedo.eval(lam), 0.0, 1.0)

    def phase(self, cos_theta) -> np.ndarray:
        """Phase function value; ``cos_theta`` between the propagation directions."""
        c = np.asarray(cos_theta, dtype=np.float64)
        if self.g == 0.0:
            return np.full(c.shape, INV_FOUR_PI)
        return hg_phase(c, self.g)

    def sample_phase(self, d_in, u) -> np.ndarray:
        """New propagation direction around ``d_in`` (n, 3); its pdf is :meth:`phase`."""
        return sample_hg(d_in, self.g if self.g != 0.0 else 0.0, u)


def from_mitsuba_spectral(mmed, *, where: str = "") -> SpectralMedium:
    """Build a :class:`SpectralMedium` from a Mitsuba ``homogeneous`` medium of a spectral variant."""
    import mitsuba as mi

    cls = mmed.class_name()
    if cls != "HomogeneousMedium":
        raise UnsupportedPluginError(cls, where, "only the 'homogeneous' medium is supported")
    params = dict(mi.traverse(mmed))
    scale = float(params.get("scale", 1.0))
    try:
        sigma_t = spectrum_from_mitsuba_params(params, "sigma_t.value")
        albedo = spectrum_from_mitsuba_params(params, "albedo.value")
    except ValueError as exc:
        raise UnsupportedPluginError("homogeneous", where, str(exc)) from None
    g = float(params.get("phase_function.g", 0.0))
    return SpectralMedium(id=mmed.id() or str(mmed), sigma_t=ScaledSpectrum(sigma_t, scale), albedo=albedo, g=g)


def sample_free_flight(sigma_t0, u) -> np.ndarray:
    """``t = −ln(1 − u)/σt(λ_0)`` (∞ where σt(λ_0) = 0)."""
    s = np.asarray(sigma_t0, dtype=np.float64)
    with np.errstate(divide="ignore"):
        return np.where(s > 0, -np.log1p(-np.asarray(u, dtype=np.float64)) / np.where(s > 0, s, 1.0), np.inf)


def transmittance(sigma_t, dist) -> np.ndarray:
    """``exp(−σt d)`` for ``sigma_t (n, C)`` and ``dist (n,)`` (1 where σt = 0, also for d = ∞)."""
    d = np.asarray(dist, dtype=np.float64)[:, None]
    prod = np.where(sigma_t > 0, sigma_t * np.where(np.isfinite(d), d, 0.0), 0.0)
    inf = ~np.isfinite(d) & (sigma_t > 0)
    return np.where(inf, 0.0, np.exp(-prod))


def free_flight_factors(sigma_t, sigma_s, t, scattered) -> tuple[np.ndarray, np.ndarray]:
    """Per-wavelength throughput factor ``f_j`` and pdf ``p_j`` of a free-flight event (module docstring).

    Parameters
    ----------
    sigma_t, sigma_s : (n, C)
    t : (n,)
        Scattering distance (``scattered``) or distance to the surface reached.
    scattered : (n,) bool
    """
    T = transmittance(sigma_t, t)
    f = np.where(scattered[:, None], sigma_s * T, T)
    p = np.where(scattered[:, None], sigma_t * T, T)
    return f, p


_ = ConstantSpectrum


class MediumTopology:
    """Per-primitive medium transitions: interior/exterior medium of each triangle's shape."""

    def __init__(self, scene, view):
        interior = np.array([s.interior for s in scene.shapes], np.int64)
        exterior = np.array([s.exterior for s in scene.shapes], np.int64)
        self.prim_interior = np.ascontiguousarray(interior[scene.prim_shape])
        self.prim_exterior = np.ascontiguousarray(exterior[scene.prim_shape])
        self.prim_transition = np.ascontiguousarray((self.prim_interior >= 0) | (self.prim_exterior >= 0))
        self.prim_null = np.array([b.is_null for b in view.bsdfs], bool)[scene.prim_bsdf]

    def target(self, prim, ng, d, current):
        """Medium a ray in direction ``d`` enters after crossing triangle ``prim`` (Mitsuba's
        ``si.target_medium(d)``: exterior on the normal's side); unchanged on non-transitions."""
        tr = self.prim_transition[prim]
        side = np.where(dot(d, ng) < 0, self.prim_interior[prim], self.prim_exterior[prim])
        return np.where(tr, side, current)
