"""An adaptive wavelength pdf (beyond the paper): the light mixture of p(λ) weighted by each light's
contribution to the image, from a cheap pilot, instead of by the lights' emitted power.

The scene pdf (:attr:`~transport.spectral.view.SpectralView.wavelength_pdf`) is
``p(λ) ∝ S(λ) Σ_k w_k L_k(λ)/∫S L_k`` with ``w_k`` ∝ light k's sensor-weighted power. Where a bright
narrow-band lamp lights few pixels and a dim broad sky lights most, the power weights give the
sky almost nothing. The pilot traces a few paths per image (uniform p(λ), SMIS over 4 stratified
wavelengths), once per light with only that light on, and sets ``w_k`` ∝ the luminance that light
k adds to the image. The pilot has its own random stream and runs inside the method's timed
``prepare``, so its cost counts against every equal-time budget; the main passes then sample from
a fixed p(λ), so the estimate stays unbiased whatever the pilot drew.
"""
from __future__ import annotations

from dataclasses import replace

import numpy as np

from ..integrator import camera_rays
from ..spectra import ScaledSpectrum, WavelengthPdf
from .compiled import supports, trace_spectral_compiled
from .stats import SpectralPathStats
from .strategy import WavelengthStrategy

__all__ = ["pilot_light_contributions", "adaptive_wavelength_pdf", "PILOT_PATHS"]

#: Pilot paths per image: at least this many, and one per 16 pixels.
PILOT_PATHS = 1024
_LUMINANCE = np.array([0.21268, 0.7152, 0.0722])   # harness.metrics.LUMINANCE_WEIGHTS (transport cannot import harness)


def _pilot_weight(plam, r):
    """SMIS's weight ``1/(p(λ_i) Σ_j r_j)`` (the pilot's own estimator; see ``estimators.spectral``)."""
    C = plam.shape[1]
    denom = plam * (C if r is None else r.sum(axis=1, keepdims=True))
    return np.divide(1.0, denom, out=np.zeros(plam.shape), where=denom > 0)


def pilot_light_contributions(scene, view, seed_seq: np.random.SeedSequence, *, paths: int | None = None,
                              trace_numpy=None):
    """The luminance each light adds to the image, estimated by a pilot (len(lights),): ``paths``
    camera paths at random pixels, uniform p(λ), 4 stratified wavelengths, traced once per light
    with the other lights' spectra set to zero (the same paths for every light). The compiled loop
    traces them where it covers the scene, else ``trace_numpy``
    (:func:`transport.spectral.tracer.trace_spectral`)."""
    n_pix = scene.camera.width * scene.camera.height
    n = int(paths) if paths is not None else max(PILOT_PATHS, n_pix // 16)
    strategy = WavelengthStrategy(weight=_pilot_weight, count=4, draw="stratified", pdf="uniform")
    E = len(view.emitter_spectra)
    out = np.zeros(E)
    for e in range(E):
        masked = replace(view, emitter_spectra=[s if k == e else ScaledSpectrum(s, 0.0)
                                                for k, s in enumerate(view.emitter_spectra)])
        rng = np.random.default_rng(seed_seq)
        pixels = rng.integers(n_pix, size=n)
        o, d, tmax = camera_rays(scene, pixels, rng)
        lam, plam, _ = strategy.draw_wavelengths(WavelengthPdf.uniform(), rng, n, False)
        stats = SpectralPathStats()
        if supports(view, strategy):
            rgb = trace_spectral_compiled(scene, masked, o, d, lam, plam, rng, weight=_pilot_weight,
                                          weight_kernel=None, tmax=tmax, stats=stats)
        else:
            if trace_numpy is None:
                raise ValueError("the pilot needs the numpy tracer (trace_numpy) in scenes the compiled loop "
                                 "does not cover")
            rgb = trace_numpy(scene, masked, o, d, lam, plam, rng, weight=_pilot_weight, tmax=tmax, stats=stats)
        out[e] = max(float((rgb @ _LUMINANCE).sum()) / n, 0.0)
    return out


def adaptive_wavelength_pdf(scene, view, seed_seq: np.random.SeedSequence, *, paths: int | None = None,
                            uniform_share: float = 0.01, trace_numpy=None) -> WavelengthPdf:
    """p(λ) with the light mixture weighted by :func:`pilot_light_contributions` (the scene's
    power-weighted pdf where the pilot saw no light at all)."""
    if not view.emitter_spectra:
        return view.wavelength_pdf
    w = pilot_light_contributions(scene, view, seed_seq, paths=paths, trace_numpy=trace_numpy)
    if not w.sum() > 0:
        return view.wavelength_pdf
    return WavelengthPdf.from_spectra(view.light_shapes, w, uniform_share=uniform_share)
