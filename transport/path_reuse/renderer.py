"""The two-stage renderer shared by SMIS path reuse and path space filtering."""
from __future__ import annotations

import numpy as np

from ..film import SUPPORTED_FILTERS, FilmSums
from ..progressive import ProgressiveRenderer
from .gather_kernels import mask_rows
from .pass1 import SceneBSDF, trace_reuse_pass
from .records import (NeighbourMask, ReuseVertices, build_clusters, footprint_radius, gather_neighbours,
                      progressive_radius, rows_from_groups)

__all__ = ["PathReuseRenderer"]


class PathReuseRenderer(ProgressiveRenderer):
    """Base of the path-reuse methods: pass 1 (records), gather, then :meth:`combine`.

    Each progressive pass traces one path per pixel (:func:`trace_reuse_pass`), gathers for every
    query vertex ``x_i`` a capped random neighbourhood within ``r_i = r_px · footprint(x_i) ·
    k^(−α)`` (:func:`gather_neighbours`; ``k`` the 1-based pass number) and lets the subclass
    turn the records into the radiance leaving each ``x_i`` towards its camera (emission
    excluded); the pixel is ``L_pre + α_i · that``.

    Parameters
    ----------
    radius_px : float, default 6
        Gather radius in pixels of screen space at ``x_i``'s camera-path distance (paper: 6).
    radius_alpha : float, default 0.25
        Shrink exponent α in ``r_k = r_0 k^(−α)``, ``0 <= α < 1``.
    max_neighbours : int, default 16
        Cap on ``|S_i|`` (the query included).
    candidates : int, optional
        Take the random subset from only this many nearest records (default: from every record
        within ``r_i``).
    neighbourhood : {"ball", "groups"}, default "ball"
        ``"ball"``: each query's own random subset of the records within ``r_i`` (the paper's
        sliding neighbourhood; :func:`gather_neighbours`). ``"groups"``: disjoint groups of a
        jittered hashed grid with cells of about ``2 r_i`` (:func:`build_clusters`), shared by their
        members, so that SMIS needs ``O(cap)`` instead of ``O(cap²)`` pdfs/shadow rays per pixel.

    calibration : str, optional
        Where the parameter values came from (e.g. the calibration seeds of
        ``benchmarks/tune_path_reuse.py``, set by the manifest's ``tuned`` file). Recorded with the
        results and shown in the reports; it does not change the image.

    Notes
    -----
    Media are not supported (a scene with the ``medium`` feature raises ``SceneError``). A film
    with a gaussian or tent filter gets each pass's pixel values splatted at their camera rays'
    in-pixel offsets (:class:`transport.film.FilmSums`, developed over all passes as Mitsuba).
    Checkerboard and bitmap reflectances are rendered as in the path tracer: pass 1 folds the
    texture at ``x`` into ``alpha`` and the texture at ``z`` into ``z``'s outgoing terms.
    """

    sample_unit = "spp"
    correlates_pixels = True        # a pixel reuses its neighbours' paths
    # Pass 1 samples and looks up the envmap as the path tracer does (``pass1_kernels``).
    emitter_plugins = ProgressiveRenderer.emitter_plugins + ("envmap",)
    pixel_filters = SUPPORTED_FILTERS
    textures = True
    uses_gather = True

    def __init__(self, *, radius_px: float = 6.0, radius_alpha: float = 0.25, max_neighbours: int = 16,
                 candidates: int | None = None, neighbourhood: str = "ball", samples_per_pass: int = 1,
                 calibration: str | None = None, **options):
        if samples_per_pass != 1:
            raise ValueError(f'"samples_per_pass" must be 1 for path reuse (one path per pixel per pass), '
                             f'got {samples_per_pass}')
        super().__init__(samples_per_pass=1, **options)
        if not (np.isfinite(radius_px) and radius_px >= 0):
            raise ValueError(f'"radius_px" must be >= 0, got {radius_px}')
        if not 0.0 <= radius_alpha < 1.0:
            raise ValueError(f'"radius_alpha" must be in [0, 1), got {radius_alpha}')
        if int(max_neighbours) != max_neighbours or max_neighbours < 1:
            raise ValueError(f'"max_neighbours" must be >= 1, got {max_neighbours}')
        self.radius_px = float(radius_px)
        self.radius_alpha = float(radius_alpha)
        self.max_neighbours = int(max_neighbours)
        self.candidates = candidates
        if neighbourhood not in ("ball", "groups"):
            raise ValueError(f'unknown "neighbourhood" {neighbourhood!r}; valid: \'ball\', \'groups\'')
        self.neighbourhood = neighbourhood
        self.calibration = None if calibration is None else str(calibration)

    #: With ``neighbourhood="groups"``: does :meth:`combine` need the per-record table ``idx``
    #: (else, when :meth:`accept` masks nothing, it gets ``idx=None`` and works on ``groups``).
    rows_with_groups: bool = True

    # ----- Subclass duties -----
    def accept(self, rec: ReuseVertices) -> NeighbourMask | None:
        """Prefix-only neighbour mask (None: all within the radius)."""
        return None

    def group_key(self, rec: ReuseVertices):
        """Integer per record that must agree within a group (``neighbourhood="groups"``)."""
        return None

    def combine(self, scene, state, rec: ReuseVertices, idx: np.ndarray, counters, timer,
                groups: np.ndarray | None = None) -> np.ndarray:
        """Radiance leaving each ``x_i`` towards its camera, emission excluded, ``(n, 3)``.

        ``idx`` is the per-record neighbour table (self first); ``groups`` the group table when
        ``neighbourhood == "groups"`` (then ``idx`` rows are the groups, masked by :meth:`accept`, or
        None where :attr:`rows_with_groups` is False and nothing is masked).
        """
        raise NotImplementedError(f"{type(self).__name__} must implement combine()")

    # ----- Pipeline -----
    def prepare(self, scene, seed, timer):
        from ..errors import SceneError
        if "medium" in scene.features:
            raise SceneError(f"{scene.path}: path reuse ({self.name}) does not support participating media")
        scene.tracer
        scene.emitter_set
        return {"bsdf": SceneBSDF(scene)}

    def radius(self, scene, rec: ReuseVertices, pass_index: int) -> np.ndarray:
        r0 = footprint_radius(rec.path_len, width=scene.camera.width, x_fov_deg=scene.camera.x_fov,
                              pixels=self.radius_px)
        return progressive_radius(r0, pass_index, self.radius_alpha)

    def image_from_records(self, scene, state, rec: ReuseVertices, pass_index: int,
                           rng: np.random.Generator, counters, timer) -> np.ndarray:
        """Pass 2 on given records: gather, combine, and the pass image ``(H, W, 3)``."""
        groups = None
        with timer("gather"):
            r = self.radius(scene, rec, pass_index)
            if self.neighbourhood == "groups":
                groups = build_clusters(rec.x, rec.valid, r, cap=self.max_neighbours, rng=rng,
                                        key=self.group_key(rec))
                acc = self.accept(rec)
                if acc is None and not self.rows_with_groups:
                    idx = None                  # combine works on the groups alone
                    size = (groups >= 0).sum(axis=1)
                    counters["neighbours"] += int((size * size).sum())
                else:
                    idx = rows_from_groups(groups, len(rec))
                    if acc is not None:
                        mask_rows(idx, key=acc.key, normals=acc.normals, min_cos=acc.min_cos)
            else:
                idx = gather_neighbours(rec.x, rec.valid, r, cap=self.max_neighbours, rng=rng,
                                        candidates=self.candidates, accept=self.accept(rec))
        if idx is not None:
            counters["neighbours"] += int((idx >= 0).sum())
        L_out = self.combine(scene, state, rec, idx, counters, timer, groups=groups)
        img = rec.L_pre + rec.alpha * np.where(rec.valid[:, None], L_out, 0.0)
        return img.reshape(scene.camera.height, scene.camera.width, 3)

    def render_pass(self, scene, state, pass_index, samples, rng_seed, timer, counters):
        s_trace, s_gather = rng_seed.spawn(2)
        splat = not scene.rfilter.is_box
        offsets = np.empty((scene.camera.width * scene.camera.height, 2)) if splat else None
        with timer("pass1"):
            rec, stats = trace_reuse_pass(scene, s_trace, film_offsets=offsets)
        counters["rays"] += stats.rays
        counters["invalid_samples"] += stats.invalid
        img = self.image_from_records(scene, state, rec, pass_index, np.random.default_rng(s_gather),
                                      counters, timer)
        if not splat:
            return img
        with timer("splat"):
            return FilmSums.splat(scene.rfilter, img, offsets)
