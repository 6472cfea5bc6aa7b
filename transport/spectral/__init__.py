"""Spectral rendering machinery shared by the spectral estimators and baselines: spectral BSDFs
and media, the scene's spectral view, wavelength strategies and the spectral path tracer."""
from .strategy import WavelengthStrategy
from .tracer import SpectralPathStats, SpectralPathTracer, render_spectral_pass, trace_spectral
from .view import SpectralView, load_spectral_scene, spectral_view, tracks_pdf_ratios

__all__ = ["WavelengthStrategy", "SpectralPathStats", "SpectralPathTracer", "render_spectral_pass",
           "trace_spectral", "SpectralView", "load_spectral_scene", "spectral_view", "tracks_pdf_ratios"]
