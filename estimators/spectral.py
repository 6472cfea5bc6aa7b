"""SMIS and CMIS over the wavelength that drives path sampling (paper §5.2).

One path ``x̄`` is traced with a driving wavelength; every evaluated wavelength ``λ_i`` is an
evaluation sample. *SMIS* makes each carried wavelength a technique too (the driver is ``λ_1``):

    ⟨I⟩_SMIS = Σ_i f(x̄, λ_i) / ( p(λ_i) · Σ_j p(x̄ | λ_j) ),

with ``λ_j`` stratified (``λ_j = P⁻¹((u + j/n) mod 1)``, SMIS) or independent (SMIS_i) draws from the
scene's p(λ) ∝ (x̄+ȳ+z̄) × light-spectrum mixture. *CMIS* (brute force) is the CMIS balance
heuristic: the same n evaluated wavelengths, and the marginal over the technique in the
denominator,

    ⟨I⟩_CMIS = (1/n) Σ_i f(x̄, λ_i) / ( p(λ_i) · p̄(x̄) ),    p̄(x̄) = ∫ p(ξ) p(x̄|ξ) dξ,

with ``p̄`` by a 512-node stratified quadrature of p(λ) around the driver (f is evaluated at the n
wavelengths only). See :meth:`transport.spectral.strategy.WavelengthStrategy.sample_cmis` for
why the driver is a random node rather than ``λ_1``, and ``HeroMIS`` in ``baselines.spectral`` for
the baseline (Eq. 19).
"""
from __future__ import annotations

import numpy as np

from transport.jit import kernel
from transport.spectral import SpectralPathTracer, WavelengthStrategy

__all__ = ["smis_weight", "smis_weight_into", "cmis_weight", "SpectralSMIS", "SpectralSMISIndependent", "SpectralCMIS",
           "SpectralSMISAdaptive"]


def smis_weight(plam: np.ndarray, r: np.ndarray | None) -> np.ndarray:
    """SMIS's spectral weight ``W_i = 1 / (p(λ_i) Σ_j r_j)`` (n, C), eq. 12 over the carried
    wavelengths: ``Σ_i W_i f(x̄,λ_i)`` is ``Σ_i f(x̄,λ_i) / (p(λ_i) Σ_j p(x̄|λ_j))`` with the path pdfs
    relative to the driver's (``r`` (n, C), None: ``r ≡ 1``). This is the balance weight
    ``r_i/Σ_j r_j`` of :func:`estimators.mis.balance_heuristic` over the one-sample estimate
    ``f/(p(λ_i) r_i)``, written without the division by ``r_i`` that may vanish."""
    C = plam.shape[1]
    denom = plam * (C if r is None else r.sum(axis=1, keepdims=True))
    return np.divide(1.0, denom, out=np.zeros(plam.shape), where=denom > 0)


@kernel(_nrt=False)
def smis_weight_into(plam, lane, r, W, n):
    """:func:`smis_weight` of paths ``0..n-1`` into ``W`` (compiled; ``plam`` per original path
    ``lane[i]``, ``r`` (n, C) per live path), for the compiled spectral path loop."""
    C = W.shape[1]
    for i in range(n):
        s = 0.0
        for j in range(r.shape[1]):
            s += r[i, j]
        for c in range(C):
            denom = plam[lane[i], c] * s
            W[i, c] = 1.0 / denom if denom > 0 else 0.0


def cmis_weight(plam: np.ndarray, r: np.ndarray | None) -> np.ndarray:
    """CMIS's spectral weight ``W_i = 1 / (C p(λ_i) mean_k r_k)`` on the evaluated lanes ``1..C``
    and 0 on the driver's lane 0 (``plam`` (n, C+1)); ``r`` (n, N) over the quadrature nodes of
    the marginal ``p̄(x̄) ≈ (1/N) Σ_k p(x̄|ξ_k)`` (None: the quadrature is exact, ``r ≡ 1``)."""
    C = plam.shape[1]
    denom = plam * ((C - 1) * (1.0 if r is None else r.mean(axis=1, keepdims=True)))
    W = np.divide(1.0, denom, out=np.zeros(plam.shape), where=denom > 0)
    W[:, 0] = 0.0
    return W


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
    version = "2"
    default_strategy = WavelengthStrategy(weight=smis_weight, weight_kernel=smis_weight_into, count=4,
                                          draw="stratified", pdf="scene")


class SpectralSMISIndependent(SpectralPathTracer):
    """*SMIS_i*: as :class:`SpectralSMIS` with n = 4 independent wavelengths ``λ_j ~ p(λ)``."""

    name = "spec_smis_i"
    version = "2"
    default_strategy = WavelengthStrategy(weight=smis_weight, weight_kernel=smis_weight_into, count=4,
                                          draw="iid", pdf="scene")


class SpectralCMIS(SpectralPathTracer):
    """*CMIS* brute force (the CMIS balance heuristic): n = 4 stratified wavelengths from p(λ) are
    evaluated; the path is traced with a driver drawn uniformly from the 512 stratified quadrature
    nodes ``ξ_k = P⁻¹((u + k/512) mod 1)`` that contain them, and the denominator is the marginal
    ``p̄(x̄) ≈ (1/512) Σ_k p(x̄|ξ_k)`` (only path pdfs are evaluated at the nodes).

    Where no path pdf depends on λ (no dispersion, no chromatic medium) the quadrature is exact
    and costs nothing. After a delta dispersive refraction only the driver carries the path, so
    the estimate is nonzero with probability n/512 (and 512/n times larger): the marginal of a
    delta lobe is what brute-force CMIS cannot use, unlike SMIS, whose driver is always evaluated.

    Parameters
    ----------
    wavelengths : int, default 4
        n, evaluated wavelengths.
    nodes : int, default 512
        Quadrature nodes of the marginal (a multiple of n).
    samples_per_pass : int, default 1
    """

    name = "spec_cmis"
    version = "3"
    default_strategy = WavelengthStrategy(weight=cmis_weight, count=4, draw="stratified", pdf="scene",
                                          nodes=512)


class SpectralSMISAdaptive(SpectralSMIS):
    """*SMIS* with the adaptive p(λ) (beyond the paper): the light mixture weighted by a pilot's
    per-light image contributions instead of the lights' power (:mod:`transport.spectral.adaptive`;
    the pilot runs inside the timed render)."""

    name = "spec_smis_adaptive"
    version = "2"
    correlates_pixels = True        # every pixel samples the pilot's p(λ)
    default_strategy = WavelengthStrategy(weight=smis_weight, weight_kernel=smis_weight_into, count=4,
                                          draw="stratified", pdf="adaptive")
