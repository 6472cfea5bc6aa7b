"""Plain path tracing — the "PT" row of every table.

Equivalent to Mitsuba's ``path`` integrator (NEE with power-heuristic MIS, the same ``max_depth`` and
Russian-roulette semantics); the wavefront loop lives in :mod:`transport.integrator`, which the
path-reuse and spectral methods build on too.
"""
from __future__ import annotations

from transport.film import SUPPORTED_FILTERS
from transport.integrator import render_pt_pass
from transport.progressive import ProgressiveRenderer

__all__ = ["PathTracer"]


class PathTracer(ProgressiveRenderer):
    """Unidirectional path tracer with next-event estimation.

    Parameters
    ----------
    samples_per_pass : int, default 1
        Samples per pixel per progressive pass.

    Notes
    -----
    Reads ``max_depth``, ``rr_depth`` and ``hide_emitters`` from the scene's integrator, and the
    film's reconstruction filter (box, gaussian or tent, splatted as Mitsuba does and developed over
    all passes as ``Σ w·L / Σ w``).
    """

    name = "pt"
    version = "1"
    pixel_filters = SUPPORTED_FILTERS
    film_crop = True
    textures = True
    bsdf_plugins = ProgressiveRenderer.bsdf_plugins + ("thindielectric", "roughdielectric", "blendbsdf", "mask")
    emitter_plugins = ProgressiveRenderer.emitter_plugins + ("envmap",)

    def render_pass(self, scene, state, pass_index, samples, rng_seed, timer, counters):
        with timer("trace"):
            out, stats = render_pt_pass(scene, rng_seed, spp=samples, film_sums=True)
        counters["rays"] += stats.rays
        counters["invalid_samples"] += stats.invalid
        return out
