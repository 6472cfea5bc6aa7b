"""``BSDF.albedo(wi)`` against the hemispherical albedo ``ρ(ωi) = Σ_delta w + ∫ f(ωi, ωo) |cos θo| dωo``.

Path space filtering's ``demodulate_albedo`` divides each record's contribution by its vertex's
``albedo(ωo)`` and multiplies the query's back, so ``albedo()`` must be ``ρ`` itself: the closed
forms of ``diffuse`` and linear ``plastic`` (``spec F_i + R_d (1 − F_i)``, by the reciprocity of the
coating's diffuse Fresnel terms), and the tables of ``transport.bsdfs.directional_albedo`` (sample
weights over low-discrepancy points) for the rough and the non-linear plastics and rough conductors, are checked value
for value from normal to grazing incidence.

``ρ`` comes from quadrature of ``eval`` (Gauss–Legendre in ``cos θo``, midpoints in ``φo``; the
resolution is checked by halving it) plus the weight of the delta lobe from its definition
(``plastic``: ``specular_reflectance · F(cos θi, η)``), never from ``albedo()`` or ``sample()``.
Both sides of the relation are tested (a 2 % brighter or darker ρ must fail at the same tolerance)."""
from __future__ import annotations

import functools

import numpy as np
import pytest

from transport.bsdfs import Diffuse, Plastic, RoughConductor, RoughPlastic, TwoSided
from transport.fresnel import fresnel_dielectric

#: Relative tolerance of albedo() against ρ. Above the error of Mitsuba's polynomial fit of the
#: diffuse Fresnel reflectance (which the plastic's diffuse scale uses; ≤ 0.11 % on these cases),
#: a quarter of the 2 % that the negative twins must catch.
RTOL = 0.005
#: Quadrature nodes (cos θo, φo): smooth lobes, and the rough plastics' glossy peaks; the
#: quadrature at half of each must agree to QUAD_RTOL, a tenth of RTOL (else a RuntimeError, never a test verdict).
NODES = (256, 128)
ROUGH_NODES = (1024, 512)
QUAD_RTOL = 5e-4
#: Incident directions: polar angles (radians), at an azimuth that is not a grid line. The rough
#: plastics' glossy peak at 1.5 rad needs 4x the azimuth nodes: they stop at 1.4.
THETAS = (0.0, 0.5, 1.0, 1.3, 1.5)
THETAS_ROUGH = (0.0, 0.5, 1.0, 1.3, 1.4)
PHI_I = 0.7


def incident(theta: float, below: bool = False) -> np.ndarray:
    z = -np.cos(theta) if below else np.cos(theta)
    return np.array([np.sin(theta) * np.cos(PHI_I), np.sin(theta) * np.sin(PHI_I), z])


@functools.lru_cache(maxsize=None)
def _gauss_legendre01(n: int):
    x, w = np.polynomial.legendre.leggauss(n)
    return 0.5 * (x + 1.0), 0.5 * w


def hemispherical_integral(bsdf, wi: np.ndarray, nodes) -> np.ndarray:
    """``∫ eval(ωi, ωo) dωo`` over the hemisphere on ωi's side (``eval`` includes ``|cos θo|``)."""
    n_mu, n_phi = nodes
    mu, w_mu = _gauss_legendre01(n_mu)
    phi = (np.arange(n_phi) + 0.5) * (2.0 * np.pi / n_phi)
    M, P = np.meshgrid(mu, phi, indexing="ij")
    s = np.sqrt(1.0 - M * M)
    side = 1.0 if wi[2] >= 0 else -1.0
    wo = np.stack([s * np.cos(P), s * np.sin(P), side * M], -1).reshape(-1, 3)
    f = bsdf.eval(np.broadcast_to(wi, wo.shape).copy(), wo).reshape(n_mu, n_phi, 3)
    return np.einsum("ijc,i->c", f, w_mu) * (2.0 * np.pi / n_phi)


def delta_weight(bsdf, wi: np.ndarray) -> np.ndarray:
    """Weight of the delta lobe from its definition: ``plastic``'s coating reflects
    ``specular_reflectance · F(cos θi, η)``; rough plastics and diffuse have none."""
    if isinstance(bsdf, TwoSided):
        return delta_weight(bsdf.front if wi[2] > 0 else bsdf.back, wi * np.array([1, 1, np.sign(wi[2])]))
    if type(bsdf) is Plastic:
        F = fresnel_dielectric(np.array([abs(wi[2])]), bsdf.eta)[0][0]
        return bsdf._colour("specular_reflectance") * F
    return np.zeros(3)


def hemispherical_albedo(bsdf, wi: np.ndarray) -> np.ndarray:
    nodes = ROUGH_NODES if isinstance(bsdf, (RoughPlastic, RoughConductor)) else NODES
    rho = hemispherical_integral(bsdf, wi, nodes)
    coarse = hemispherical_integral(bsdf, wi, (nodes[0] // 2, nodes[1] // 2))
    if not np.allclose(coarse, rho, rtol=QUAD_RTOL, atol=0.0):
        raise RuntimeError(f"quadrature of {bsdf!r} at wi {wi} not converged: {coarse} vs {rho}")
    return delta_weight(bsdf, wi) + rho


def albedo_of(bsdf, wi: np.ndarray) -> np.ndarray:
    return bsdf.albedo(wi[None])[0]


@functools.lru_cache(maxsize=None)
def _ratios(name: str, below: bool = False) -> np.ndarray:
    """``albedo / ρ`` per incident angle and channel (cached: the tests and their twins share the
    quadratures)."""
    bsdf = BSDFS[name]()
    wis = [incident(th, below) for th in thetas_of(bsdf)]
    return np.array([albedo_of(bsdf, wi) / hemispherical_albedo(bsdf, wi) for wi in wis])


def thetas_of(bsdf) -> tuple:
    return THETAS_ROUGH if isinstance(bsdf, (RoughPlastic, RoughConductor)) else THETAS


BSDFS = {
    "diffuse": lambda: Diffuse([0.8, 0.5, 0.2]),
    "plastic": lambda: Plastic(diffuse_reflectance=[0.8, 0.5, 0.2]),
    "plastic_eta2_spec": lambda: Plastic(diffuse_reflectance=[0.3, 0.6, 0.9],
                                         specular_reflectance=[0.5, 0.7, 1.0], eta=2.0),
    "plastic_eta1.2_dark": lambda: Plastic(diffuse_reflectance=[0.05, 0.1, 0.02], eta=1.2),
    "twosided_plastic_back": lambda: TwoSided(Plastic(diffuse_reflectance=[0.1, 0.1, 0.1]),
                                              Plastic(diffuse_reflectance=[0.2, 0.9, 0.4], eta=1.7)),
    "plastic_nonlinear": lambda: Plastic(diffuse_reflectance=[0.8, 0.5, 0.2], nonlinear=True),
    "roughplastic_beckmann_0.1": lambda: RoughPlastic("beckmann", 0.1, diffuse_reflectance=[0.8, 0.5, 0.2]),
    "roughplastic_ggx_0.3": lambda: RoughPlastic("ggx", 0.3, diffuse_reflectance=[0.8, 0.5, 0.2]),
    "roughplastic_ggx_0.3_nonlinear": lambda: RoughPlastic("ggx", 0.3, diffuse_reflectance=[0.3, 0.6, 0.9],
                                                           nonlinear=True),
    "roughconductor_ggx_0.3": lambda: RoughConductor("ggx", 0.3),
    "roughconductor_beckmann_0.2_Cu": lambda: RoughConductor("beckmann", 0.2, eta=[0.27, 0.68, 1.32],
                                                             k=[3.61, 2.63, 2.29]),
}


def _relative_errors(name: str, scale: float = 1.0) -> np.ndarray:
    """``albedo / (scale · ρ) − 1`` per incident angle and channel (two-sided BSDFs from below)."""
    return _ratios(name, name.startswith("twosided")) / scale - 1.0


@pytest.mark.parametrize("name", sorted(BSDFS))
def test01_albedo_equals_hemispherical_albedo(name):
    """|albedo(ωi) / ρ(ωi) − 1| <= RTOL at normal to grazing incidence, every channel (both signs
    of the error count: energy lost fails as energy gained does)."""
    err = _relative_errors(name)
    assert np.abs(err).max() <= RTOL, f"{name}: albedo / rho - 1 per angle:\n{err.round(4)}"


@pytest.mark.parametrize("name", sorted(BSDFS))
@pytest.mark.parametrize("scale", [1.02, 0.98])
def test02_two_percent_off_fails(name, scale):
    """Negative twin: against a hemispherical albedo 2 % brighter or darker, the same check fails."""
    err = _relative_errors(name, scale)
    assert np.abs(err).max() > RTOL


def test03_perturbed_lobe_fails():
    """Negative twin on the BSDF: albedo() of a plastic whose eval is 2 % too bright in the
    diffuse lobe (R_d × 1.02 in eval only) no longer matches the quadrature."""
    good = Plastic(diffuse_reflectance=[0.8, 0.5, 0.2])
    bright = Plastic(diffuse_reflectance=[0.816, 0.51, 0.204])
    errs = [albedo_of(good, incident(th)) / hemispherical_albedo(bright, incident(th)) - 1.0
            for th in THETAS[:2]]
    assert np.abs(errs).max() > RTOL
