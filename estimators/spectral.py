"""SMIS and CMIS over the wavelength that drives path sampling (paper §5.2).

One path ``x̄`` is traced with ``λ_1``; every carried wavelength ``λ_i`` is both an evaluation
sample and a technique, and

    ⟨I⟩_SMIS = Σ_i f(x̄, λ_i) / ( p(λ_i) · Σ_j p(x̄ | λ_j) ),

with ``λ_j`` stratified (``λ_j = P⁻¹((u + j/n) mod 1)``, SMIS) or independent (SMIS_i) draws from the
scene's p(λ) ∝ (x̄+ȳ+z̄) × light-spectrum mixture. *CMIS* is the brute-force version: the marginal
``p̄(x̄) = ∫ p(ξ) p(x̄|ξ) dξ`` by stratified quadrature over 512 wavelengths of p(λ), all 512
evaluated, i.e. SMIS with n = 512 (unbiased for any n, paper App. B). See ``HeroMIS`` in
``baselines.spectral`` for the baseline (Eq. 19).
"""
from __future__ import annotations

from transport.spectral_integrator import SpectralPathTracer, WavelengthStrategy

__all__ = ["SpectralSMIS", "SpectralSMISIndependent", "SpectralCMIS"]


class SpectralSMIS(SpectralPathTracer):
    """*SMIS* (ours): n = 4 stratified wavelengths warped through the inverse CDF of p(λ).

    Parameters
    ----------
    wavelengths : int, default 4
        n.
    pdf : {"scene", "uniform", "mitsuba"}, default "scene"
        ``"mitsuba"`` reproduces Mitsuba's own spectral estimator (its visible-spectrum warp).
    samples_per_pass : int, default 1
    """

    name = "spec_smis"
    version = "1"
    default_strategy = WavelengthStrategy(count=4, draw="stratified", pdf="scene", weighting="smis")


class SpectralSMISIndependent(SpectralPathTracer):
    """*SMIS_i*: as :class:`SpectralSMIS` with n = 4 independent wavelengths ``λ_j ~ p(λ)``."""

    name = "spec_smis_i"
    version = "1"
    default_strategy = WavelengthStrategy(count=4, draw="iid", pdf="scene", weighting="smis")


class SpectralCMIS(SpectralPathTracer):
    """*CMIS* brute force: the marginal over 512 stratified wavelengths of p(λ), all evaluated."""

    name = "spec_cmis"
    version = "1"
    default_strategy = WavelengthStrategy(count=512, draw="stratified", pdf="scene", weighting="smis")
