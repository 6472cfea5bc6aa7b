"""Path space filtering (Keller, Dahm, Binder, MCQMC 2014; ``../shared/paper/NOTES.md`` §4.4).

The baseline of the path-reuse application. Every pixel's path stores, at its first non-specular
vertex ``x_i``, the radiance contribution ``c_i`` leaving ``x_i`` towards the camera except
emission (full-weight NEE plus the path's indirect estimate; ``transport.path_reuse_pass``). The
filtered value is the masked neighbour average

    c̄_i = Σ_j χ(‖x_j − x_i‖ < r) w_ij c_j / Σ_j χ(‖x_j − x_i‖ < r) w_ij,

with 0/1 similarity weights ``w_ij``: normals ``n_i·n_j >= 0.95`` and the same material. The
pixel is ``L_pre + α_i c̄_i``. The radius shrinks over progressive passes, ``r(n) = r_0 n^(−α)``, so
the method is consistent but biased (``biased = True``): neighbours' contributions belong to other
positions, normals, incident directions and visibility (blurred shadows and glossy highlights).

Optionally (``demodulate_albedo``) the albedo of each vertex's BSDF for its viewing direction is
divided out before filtering and the query's own albedo multiplied back (texture/colour detail
survives the filter).
"""
from __future__ import annotations

import numpy as np

from transport.path_reuse_kernels import neighbour_mean
from transport.path_reuse_pass import NeighbourMask, PathReuseRenderer

__all__ = ["PathSpaceFiltering"]


class PathSpaceFiltering(PathReuseRenderer):
    """Keller et al.'s path space filtering over one-path-per-pixel passes.

    Parameters
    ----------
    radius_px, radius_alpha, max_neighbours, candidates
        See :class:`transport.path_reuse_pass.PathReuseRenderer` (defaults 6 px, α = 0.25, 32).
    normal_threshold : float, default 0.95
        Minimum ``n_i·n_j`` (shading normals) for a neighbour to count.
    demodulate_albedo : bool, default False
        Divide each ``c_j`` by its vertex's albedo before averaging and re-apply ``x_i``'s.

    .. warning:: Biased (consistent as ``r → 0``); labelled so in every table.
    """

    name = "psf"
    biased = True
    version = "4"

    def __init__(self, *, max_neighbours: int = 32, normal_threshold: float = 0.95,
                 demodulate_albedo: bool = False, **options):
        super().__init__(max_neighbours=max_neighbours, **options)
        if not -1.0 <= normal_threshold <= 1.0:
            raise ValueError(f'"normal_threshold" must be in [-1, 1], got {normal_threshold}')
        self.normal_threshold = float(normal_threshold)
        self.demodulate_albedo = bool(demodulate_albedo)

    def accept(self, rec):
        return NeighbourMask(key=rec.bsdf, normals=rec.n_s, min_cos=self.normal_threshold)

    def combine(self, scene, state, rec, idx, counters, timer, groups=None):
        with timer("filter"):
            c = np.where(rec.valid[:, None], rec.direct + rec.pt_indirect(), 0.0)   # (n, 3)
            if self.demodulate_albedo:
                a = np.zeros_like(c)
                v = rec.valid
                a[v] = state["bsdf"].albedo(rec.bsdf[v], rec.n_s[v], rec.wo[v])
                c = np.where(a > 0, c / np.where(a > 0, a, 1.0), c)
            c_bar = neighbour_mean(c, idx)                                         # compiled
            if self.demodulate_albedo:
                c_bar = np.where(a > 0, c_bar * a, c_bar)
        return c_bar
