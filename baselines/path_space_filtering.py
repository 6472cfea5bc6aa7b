"""Path space filtering (Keller, Dahm, Binder, MCQMC 2014; ``../shared/paper/NOTES.md`` §4.4).

The baseline of the path-reuse application. Every pixel's path stores, at its first non-specular
vertex ``x_i``, the radiance contribution ``c_i`` leaving ``x_i`` towards the camera except
emission (full-weight NEE plus the path's indirect estimate; ``transport.path_reuse``). The
filtered value is the masked neighbour average

    c̄_i = Σ_j χ(‖x_j − x_i‖ < r) w_ij c_j / Σ_j χ(‖x_j − x_i‖ < r) w_ij,

with 0/1 similarity weights ``w_ij``: normals ``n_i·n_j >= 0.95`` and the same material. The
pixel is ``L_pre + α_i c̄_i``. The radius shrinks over progressive passes, ``r(n) = r_0 n^(−α)``, so
the method is consistent but biased (``biased = True``): neighbours' contributions belong to other
positions, normals, incident directions and visibility (blurred shadows and glossy highlights).

At full strength, as Keller et al. describe it:

* **every** record in the ball that passes the mask is averaged (no cap, no random subset;
  compiled, ``baselines.path_space_filtering_kernels.ball_mean``); a cap (``max_neighbours``) remains an option;
* only vertices whose BSDF is rough enough are filtered ("the first suitable, usually diffuse,
  vertex"): a vertex whose roughness (:func:`bsdf_roughness`: ∞ for diffuse, the smaller GGX /
  Beckmann α of a rough conductor or rough plastic, 0 for anything with a delta lobe) is below
  ``min_roughness`` keeps its own path-traced estimate and is no neighbour of anyone. The default
  ``min_roughness = inf`` is the diffuse-only rule.

Optionally (``demodulate_albedo``) the albedo of each vertex's BSDF for its viewing direction is
divided out before filtering and the query's own albedo multiplied back (texture/colour detail
survives the filter).
"""
from __future__ import annotations

import math

import numpy as np

from baselines.path_space_filtering_kernels import neighbour_mean
from transport.path_reuse.records import NeighbourMask
from transport.path_reuse.renderer import PathReuseRenderer

__all__ = ["PathSpaceFiltering", "bsdf_roughness"]

#: Neighbour cap of the ``"groups"`` neighbourhood when ``max_neighbours`` is not given.
GROUPS_CAP = 32


def bsdf_roughness(b) -> float:
    """Roughness of a BSDF for PSF's filter rule: ∞ for diffuse, the smaller microfacet α of a
    rough conductor or rough plastic, the smaller of both sides' for ``twosided``, 0 otherwise
    (smooth plastic's delta coating, conductors, dielectrics: never filtered)."""
    from transport.bsdfs import Diffuse, RoughConductor, RoughPlastic, TwoSided
    if isinstance(b, Diffuse):
        return math.inf
    if isinstance(b, (RoughConductor, RoughPlastic)):
        return float(min(b.distr.alpha_u, b.distr.alpha_v))
    if isinstance(b, TwoSided):
        return min(bsdf_roughness(b.front), bsdf_roughness(b.back))
    return 0.0


class PathSpaceFiltering(PathReuseRenderer):
    """Keller et al.'s path space filtering over one-path-per-pixel passes.

    Parameters
    ----------
    radius_px, radius_alpha
        ``r_0`` in pixels of screen space and the shrink exponent α of ``r(n) = r_0 n^(−α)`` (see
        :class:`transport.path_reuse.renderer.PathReuseRenderer`; defaults 6 px, 0.25).
    max_neighbours : int, optional
        Default: every in-ball neighbour. An int caps ``|S_i|`` with a uniformly random subset
        (``gather_neighbours``); ``neighbourhood="groups"`` always caps (default 32).
    normal_threshold : float, default 0.95
        Minimum ``n_i·n_j`` (shading normals) for a neighbour to count.
    min_roughness : float, default inf
        Vertices whose :func:`bsdf_roughness` is below this keep their own estimate (``inf``:
        diffuse vertices only, Keller et al.'s rule; ``0``: every non-delta vertex).
    demodulate_albedo : bool, default False
        Divide each ``c_j`` by its vertex's albedo before averaging and re-apply ``x_i``'s.

    .. warning:: Biased (consistent as ``r → 0``); labelled so in every table.
    """

    name = "psf"
    biased = True
    version = "5"

    def __init__(self, *, max_neighbours: int | None = None, normal_threshold: float = 0.95,
                 min_roughness: float = math.inf, demodulate_albedo: bool = False, **options):
        groups = options.get("neighbourhood", "ball") == "groups"
        cap = max_neighbours if max_neighbours is not None else (GROUPS_CAP if groups else 1)
        super().__init__(max_neighbours=cap, **options)
        self.max_neighbours = cap if (max_neighbours is not None or groups) else None
        if self.max_neighbours is None and self.candidates is not None:
            raise ValueError('"candidates" needs a neighbour cap ("max_neighbours")')
        if not -1.0 <= normal_threshold <= 1.0:
            raise ValueError(f'"normal_threshold" must be in [-1, 1], got {normal_threshold}')
        if not (min_roughness >= 0):
            raise ValueError(f'"min_roughness" must be >= 0 (inf: diffuse only), got {min_roughness}')
        self.normal_threshold = float(normal_threshold)
        self.min_roughness = float(min_roughness)
        self.demodulate_albedo = bool(demodulate_albedo)

    def prepare(self, scene, seed, timer):
        state = super().prepare(scene, seed, timer)
        state["filterable"] = np.array([bsdf_roughness(b) >= self.min_roughness for b in scene.bsdfs], bool)
        return state

    def accept(self, rec):
        return NeighbourMask(key=rec.bsdf, normals=rec.n_s, min_cos=self.normal_threshold)

    def _contributions(self, state, rec):
        """``c_i`` (demodulated if asked), the albedo to re-apply (or None) and the filter mask."""
        c = np.where(rec.valid[:, None], rec.direct + rec.pt_indirect(), 0.0)   # (n, 3)
        a = None
        if self.demodulate_albedo:
            a = np.zeros_like(c)
            v = rec.valid
            a[v] = state["bsdf"].albedo(rec.bsdf[v], rec.n_s[v], rec.wo[v])
            c = np.where(a > 0, c / np.where(a > 0, a, 1.0), c)
        return c, a, rec.valid & state["filterable"][rec.bsdf]

    def image_from_records(self, scene, state, rec, pass_index, rng, counters, timer):
        if self.max_neighbours is not None:
            return super().image_from_records(scene, state, rec, pass_index, rng, counters, timer)
        from baselines.path_space_filtering_kernels import ball_mean
        with timer("filter"):
            c, a, filt = self._contributions(state, rec)
            c_bar, count = ball_mean(rec.x, rec.valid, self.radius(scene, rec, pass_index), c, filt=filt,
                                     key=rec.bsdf, normals=rec.n_s, min_cos=self.normal_threshold)
            if a is not None:
                c_bar = np.where(a > 0, c_bar * a, c_bar)
        counters["neighbours"] += int(count.sum())
        img = rec.L_pre + rec.alpha * np.where(rec.valid[:, None], c_bar, 0.0)
        return img.reshape(scene.camera.height, scene.camera.width, 3)

    def combine(self, scene, state, rec, idx, counters, timer, groups=None):
        with timer("filter"):
            c, a, filt = self._contributions(state, rec)
            # Vertices not rough enough keep their own estimate and are nobody's neighbour.
            idx = idx.copy()
            idx[~filt, 1:] = -1
            idx[:, 1:][(idx[:, 1:] >= 0) & ~filt[np.maximum(idx[:, 1:], 0)]] = -1
            c_bar = neighbour_mean(c, idx)                                         # compiled
            if a is not None:
                c_bar = np.where(a > 0, c_bar * a, c_bar)
        return c_bar
