"""The shared light-transport core: scene loading, rays (embreex), camera, BSDFs, emitters, spectra,
media, sampling helpers and the result types that every method returns."""
from .result import Budget, RenderResult
from .progressive import ProgressiveRenderer, PassTimer, pass_seed

__all__ = ["Budget", "RenderResult", "ProgressiveRenderer", "PassTimer", "pass_seed"]
