"""Spectral-rendering baselines (paper §5): single-wavelength Uniform and SpectralIS, and HeroMIS.

All are :class:`transport.spectral.SpectralPathTracer` configurations: they take the
same inputs and return the same RGB :class:`~transport.result.RenderResult` as the SMIS estimators
(``estimators.spectral``), so the harness treats them alike.
"""
from __future__ import annotations

import numpy as np

from transport.jit import kernel
from transport.spectral import SpectralPathTracer, WavelengthStrategy

__all__ = ["single_wavelength_weight", "hero_weight", "hero_weight_into", "SpectralUniform", "SpectralIS", "HeroMIS",
           "HeroMISUniform", "SpectralISAdaptive", "HeroMISAdaptive"]


def single_wavelength_weight(plam: np.ndarray, r: np.ndarray | None) -> np.ndarray:
    """One wavelength per path (Uniform, SpectralIS): ``W = 1/p(λ)`` (n, 1), the plain estimate
    ``f(x̄,λ) / (p(λ) p(x̄|λ))`` (the path pdf is the driver's own, so ``r ≡ 1``)."""
    if plam.shape[1] != 1:
        raise ValueError(f"single-wavelength weight needs one wavelength per path, got {plam.shape[1]}")
    return np.divide(1.0, plam, out=np.zeros(plam.shape), where=plam > 0)


def hero_weight(plam: np.ndarray, r: np.ndarray | None) -> np.ndarray:
    """HeroMIS's spectral weight ``W_i = 1 / Σ_j p(λ_j) r_j`` (n, C), the same for every lane
    (paper Eq. 19): ``Σ_i W_i f(x̄,λ_i) = Σ_i f(x̄,λ_i) / Σ_j p(λ_j) p(x̄|λ_j)``, the balance
    heuristic over the rotated set with each member's own density (``r`` None: ``r ≡ 1``)."""
    denom = np.broadcast_to((plam.sum(axis=1) if r is None else (plam * r).sum(axis=1))[:, None], plam.shape)
    return np.divide(1.0, denom, out=np.zeros(plam.shape), where=denom > 0)


@kernel(_nrt=False)
def hero_weight_into(plam, lane, r, W, n):
    """:func:`hero_weight` of paths ``0..n-1`` into ``W`` (compiled; ``plam`` per original path
    ``lane[i]``, ``r`` (n, C) per live path), for the compiled spectral path loop."""
    C = W.shape[1]
    for i in range(n):
        s = 0.0
        for j in range(C):
            s += plam[lane[i], j] * r[i, j]
        w = 1.0 / s if s > 0 else 0.0
        for c in range(C):
            W[i, c] = w


class SpectralUniform(SpectralPathTracer):
    """*Uniform*: one wavelength per path, ``λ ~ U[360, 830]``; estimate ``f(x̄,λ)/(p(λ) p(x̄|λ))``.

    Parameters
    ----------
    samples_per_pass : int, default 1
    """

    name = "spec_uniform"
    version = "2"
    default_strategy = WavelengthStrategy(weight=single_wavelength_weight, count=1, draw="stratified", pdf="uniform")


class SpectralIS(SpectralPathTracer):
    """*SpectralIS*: one wavelength per path importance sampled from the scene's p(λ)
    (∝ (x̄+ȳ+z̄) × light-spectrum mixture, paper §5.2)."""

    name = "spec_is"
    version = "2"
    default_strategy = WavelengthStrategy(weight=single_wavelength_weight, count=1, draw="stratified", pdf="scene")


class HeroMIS(SpectralPathTracer):
    """*HeroMIS* as the paper compares against it (Wilkie et al. 2014; paper Eq. 19): the hero
    ``λ_h ~ p(λ)``, the scene pdf that SMIS uses; C−1 wavelengths rotated equidistantly in λ,
    ``λ_j = ((λ_h − λ_min + j·Λ/C) mod Λ) + λ_min``; and the balance heuristic over the rotated set
    with each member's own density,
    ``⟨I⟩ = Σ_i f(x̄,λ_i) / Σ_j p(λ_j) p(x̄|λ_j)``.

    Unbiased for any p(λ): given the rotated set, each member is the hero with density p(λ_j),
    and the weights sum to one over the set.

    Parameters
    ----------
    wavelengths : int, default 4
        C, including the hero.
    pdf : {"scene", "uniform"}, default "scene"
        The hero's density. ``"uniform"`` is Wilkie et al.'s default (:class:`HeroMISUniform`).
    samples_per_pass : int, default 1
    """

    name = "hero_mis"
    version = "3"
    default_strategy = WavelengthStrategy(weight=hero_weight, weight_kernel=hero_weight_into, count=4,
                                          draw="hero", pdf="scene")


class HeroMISUniform(HeroMIS):
    """*HeroMIS* with Wilkie et al.'s uniform hero ``λ_h ~ U[360, 830]`` (their default), otherwise
    as :class:`HeroMIS`."""

    name = "hero_uniform"
    version = "2"
    default_strategy = WavelengthStrategy(weight=hero_weight, weight_kernel=hero_weight_into, count=4,
                                          draw="hero", pdf="uniform")


class SpectralISAdaptive(SpectralIS):
    """*SpectralIS* with the adaptive p(λ) (beyond the paper; :mod:`transport.spectral.adaptive`)."""

    name = "spec_is_adaptive"
    version = "2"
    correlates_pixels = True        # every pixel samples the pilot's p(λ)
    default_strategy = WavelengthStrategy(weight=single_wavelength_weight, count=1, draw="stratified",
                                          pdf="adaptive")


class HeroMISAdaptive(HeroMIS):
    """*HeroMIS* with its hero from the adaptive p(λ) (beyond the paper), so that SMIS with the
    adaptive pdf meets the baseline at the same strength."""

    name = "hero_mis_adaptive"
    version = "2"
    correlates_pixels = True        # every pixel samples the pilot's p(λ)
    default_strategy = WavelengthStrategy(weight=hero_weight, weight_kernel=hero_weight_into, count=4, draw="hero",
                                          pdf="adaptive")
