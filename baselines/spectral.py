"""Spectral-rendering baselines (paper §5): single-wavelength Uniform and SpectralIS, and HeroMIS.

All are :class:`transport.spectral_integrator.SpectralPathTracer` configurations: they take the
same inputs and return the same RGB :class:`~transport.result.RenderResult` as the SMIS estimators
(``estimators.spectral``), so the harness treats them alike.
"""
from __future__ import annotations

from transport.spectral_integrator import SpectralPathTracer, WavelengthStrategy

__all__ = ["SpectralUniform", "SpectralIS", "HeroMIS"]


class SpectralUniform(SpectralPathTracer):
    """*Uniform*: one wavelength per path, ``λ ~ U[360, 830]``; estimate ``f(x̄,λ)/(p(λ) p(x̄|λ))``.

    Parameters
    ----------
    samples_per_pass : int, default 1
    """

    name = "spec_uniform"
    version = "1"
    default_strategy = WavelengthStrategy(count=1, draw="stratified", pdf="uniform", weighting="smis")


class SpectralIS(SpectralPathTracer):
    """*SpectralIS*: one wavelength per path importance sampled from the scene's p(λ)
    (∝ (x̄+ȳ+z̄) × light-spectrum mixture, paper §5.2)."""

    name = "spec_is"
    version = "1"
    default_strategy = WavelengthStrategy(count=1, draw="stratified", pdf="scene", weighting="smis")


class HeroMIS(SpectralPathTracer):
    """*HeroMIS* (Wilkie et al. 2014; paper Eq. 19): hero ``λ_h ~ p(λ)``, C−1 wavelengths rotated
    equidistantly, ``⟨I⟩ = Σ_i f(x̄,λ_i) / Σ_j p(λ_j) p(x̄|λ_j)``.

    Parameters
    ----------
    wavelengths : int, default 4
        C, including the hero.
    pdf : {"uniform", "scene"}, default "uniform"
        The hero's density: uniform (Wilkie et al.'s default) or the scene's p(λ).
    samples_per_pass : int, default 1
    """

    name = "hero_mis"
    version = "1"
    default_strategy = WavelengthStrategy(count=4, draw="hero", pdf="uniform", weighting="hero")
