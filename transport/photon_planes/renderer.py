"""The progressive pipeline shared by every photon-plane method: camera rays with per-pass jitter,
plane generation, gathering (compiled or numpy).

A method implements :meth:`PhotonPlaneRenderer.plane_counts`, :meth:`PhotonPlaneRenderer.hit_factor`
(numpy) and, for the compiled gatherer, :meth:`PhotonPlaneRenderer.weight_spec` (its weight record,
:mod:`.weights`). Phases: "camera", "generate", "raster" (set-up / candidate pixels), "gather"
(compiled: tests, visibility, weights) or, on the numpy path, "intersect", "visibility", "shade".
"""
from __future__ import annotations

import numpy as np

from ..parallel import run_threads
from ..progressive import PassTimer, ProgressiveRenderer
from .gather import PlaneHits, gather_planes
from .gather_kernel import COMPILED_MAX_TRIANGLES, gather_planes_compiled
from .generate import PlaneSet, generate_planes
from .geometry import _dot
from .setup import UALPHA, UV, CameraView, PhotonPlaneSetup, camera_view, photon_plane_setup
from ..tail import TailAccumulator
from .weights import weight_functions

__all__ = ["PhotonPlaneRenderer", "ONE_SPP_CAMERA_KEY"]

# Spawn key of the one camera sample per pixel of ``one_spp`` mode: no pass index reaches it, so it
# is independent of every pass's stream (``transport.progressive.pass_seed``) and their children.
ONE_SPP_CAMERA_KEY = (2 ** 32,)


class PhotonPlaneRenderer(ProgressiveRenderer):
    """Base class of the photon-plane methods: single scattering from parallelogram lights.

    Budget unit: planes (``sample_unit = "planes"``); a pass generates ``samples`` planes and
    gathers them along one jittered camera ray per pixel, so each pass image is an independent
    unbiased estimate (with ``one_spp``, every pass uses the same camera ray per pixel instead).
    A strategy implements :meth:`plane_counts` (how many planes of each family)
    and :meth:`hit_factor` (the grey factor ``S`` of each visible hit, see the module docstring).

    Parameters
    ----------
    samples_per_pass : int
        Planes per pass (default 256).
    chunk : int
        Numpy path: candidate (plane, pixel) pairs per gather chunk and thread (memory bound,
        default 2^17).
    groups : int
        Numpy path: plane groups gathered on parallel threads (default 2, the core count of the
        target machine); part of the result's definition (each group draws its own random numbers,
        which only i.i.d. SMIS orientations use).
    compiled : bool
        Gather with the compiled kernel where the strategy has a :meth:`weight_spec` (default
        True; False forces the numpy reference path, for tests, debugging and numpy-only variants).
    one_spp : bool
        All planes of a render against one jittered camera ray per pixel, drawn once from the
        render's seed, as the authors' code renders Fig. 11 (default False: a fresh ray per pixel
        every pass). Unbiased over seeds, not over passes: the passes share the camera noise, so
        the result carries no per-pass variance (``variance`` is None); test across seeds.

    Counters: besides the gatherer's (``planes``, ``candidates``, ``plane_hits``,
    ``visible_hits``), ``camera_rays_per_pixel`` and the heavy-tail statistics of :mod:`.tail`
    (``tail_top_share``, ``tail_max_share``, ``tail_planes``, ``heavy_tail``) over the whole render.
    """

    sample_unit = "planes"
    biased = False
    correlates_pixels = True        # one plane lights a streak of pixels
    pixel_tail = False              # its summands are planes (prepare's TailAccumulator)

    def __init__(self, *, samples_per_pass: int = 256, chunk: int = 1 << 17, groups: int = 2,
                 compiled: bool = True, one_spp: bool = False, **options):
        if int(groups) != groups or groups < 1:
            raise ValueError(f'"groups" must be an integer >= 1, got {groups!r}')
        super().__init__(samples_per_pass=samples_per_pass, **options)
        self.chunk = int(chunk)
        self.groups = int(groups)
        self.compiled = bool(compiled)
        if not isinstance(one_spp, (bool, np.bool_)):
            raise ValueError(f'"one_spp" must be true or false, got {one_spp!r}')
        self.one_spp = bool(one_spp)

    # ----- Strategy duties -----
    def plane_counts(self, n: int) -> dict[int, int]:
        """Planes of each family for a pass of ``n`` planes (default: all ``UALPHA``)."""
        return {UALPHA: n}

    def hit_factor(self, planes: PlaneSet, hits: PlaneHits, setup: PhotonPlaneSetup,
                   counts: dict[int, int], rng: np.random.Generator) -> np.ndarray:
        """Grey factor ``S`` (m,) of every hit: the estimator is ``F·E(t)·S/N`` (module docstring)."""
        raise NotImplementedError(f"{type(self).__name__} must implement hit_factor()")

    def weight_spec(self, counts: dict[int, int]):
        """The compiled form of :meth:`hit_factor`: a weight record (:mod:`.weights`), or None
        (the strategy has none: gather in numpy). A subclass that changes :meth:`hit_factor` only
        must be run with ``compiled=False``."""
        return None

    # ----- Pipeline -----
    def render(self, scene, budget, seed=0, progress=None):
        result = super().render(scene, budget, seed, progress)
        if self.one_spp:
            result.variance = None      # the passes share the camera noise (class docstring)
        return result

    def prepare(self, scene, seed, timer):
        setup = photon_plane_setup(scene)
        setup.tail = TailAccumulator()
        if self.one_spp:
            W, H = scene.camera.width, scene.camera.height
            cam_seed = np.random.SeedSequence(entropy=int(seed), spawn_key=ONE_SPP_CAMERA_KEY)
            with timer("camera"):
                setup.view = camera_view(scene, np.random.default_rng(cam_seed).random((W * H, 2)), setup.bbox)
        return setup

    def render_pass(self, scene, state: PhotonPlaneSetup, pass_index, samples, rng_seed, timer, counters):
        cam_seed, plane_seed, strat_seed = rng_seed.spawn(3)
        W, H = scene.camera.width, scene.camera.height
        view = state.view
        if view is None:
            with timer("camera"):
                view = camera_view(scene, np.random.default_rng(cam_seed).random((W * H, 2)), state.bbox)
        counts = self.plane_counts(int(samples))
        with timer("generate"):
            planes = generate_planes(state.lights, state.medium, counts, np.random.default_rng(plane_seed))
        sums = []
        image = self.gather_image(planes, state, view, scene.tracer, counts, np.random.default_rng(strat_seed),
                                  timer, counters, plane_sums=sums)
        if state.tail is not None:
            state.tail.add(np.concatenate(sums))
            counters.update(state.tail.counters())
        counters["camera_rays_per_pixel"] = 1.0 if self.one_spp else float(pass_index + 1)
        return image.reshape(H, W, 3)

    def _compiled_weight(self, counts, setup: PhotonPlaneSetup):
        """The weight record if the compiled gatherer applies: ``compiled`` set, the scene's
        triangles known and at most ``COMPILED_MAX_TRIANGLES``, and a record from :meth:`weight_spec`."""
        if not self.compiled or setup.triangles is None or len(setup.triangles) > COMPILED_MAX_TRIANGLES:
            return None
        return self.weight_spec(counts)

    def gather_image(self, planes: PlaneSet, setup: PhotonPlaneSetup, view: CameraView, tracer,
                     counts: dict[int, int], rng: np.random.Generator, timer: PassTimer | None = None,
                     counters: dict | None = None, exhaustive: bool = False,
                     plane_sums: list | None = None) -> np.ndarray:
        """Gather ``planes`` along ``view``'s rays: the flat image ``(H·W, 3)`` of this estimate.

        The compiled gatherer (:func:`gather_planes_compiled`, visibility from ``setup.triangles``)
        runs when :meth:`weight_spec` gives the strategy's weight; strategies without a compiled
        weight, scenes whose triangles are unknown or too many, and ``exhaustive`` (tests) use the
        numpy path (:meth:`gather_image_numpy`, shadow rays through ``tracer``). Both give the same
        hits and weights (``tests/test_photon_planes.py``). ``plane_sums``: if given, each plane's
        contribution (summed over pixels and channels, (N,)) is appended to it."""
        timer = timer if timer is not None else PassTimer()
        counters = counters if counters is not None else {}
        spec = None if exhaustive else self._compiled_weight(counts, setup)
        if spec is not None and not weight_functions(spec).handles_uv and bool(np.any(planes.kind == UV)):
            spec = None      # the record does not weight UV planes
        n_total = float(len(planes))
        if spec is None:
            return self.gather_image_numpy(planes, setup, view, tracer, counts, rng, timer, counters,
                                           exhaustive, n_total=n_total, plane_sums=plane_sums)
        return gather_planes_compiled(planes, setup, view, spec, n_total, timer=timer, counters=counters,
                                      plane_sums=plane_sums)

    def gather_image_numpy(self, planes: PlaneSet, setup: PhotonPlaneSetup, view: CameraView, tracer,
                           counts: dict[int, int], rng: np.random.Generator, timer: PassTimer | None = None,
                           counters: dict | None = None, exhaustive: bool = False,
                           n_total: float | None = None, plane_sums: list | None = None) -> np.ndarray:
        """The numpy gatherer (:func:`gather_planes` and :meth:`hit_factor`): flat image ``(H·W, 3)``.

        The planes are split into ``self.groups`` fixed groups, gathered on as many threads of the
        project's pool (``transport.parallel.run_threads``; numpy and embreex release the GIL),
        each with its own image, counters and a child of ``rng``; the images are summed in group
        order, so the result does not depend on the scheduling. Phase
        times are summed over the threads. ``n_total``: planes of the whole pass (default: these);
        ``plane_sums`` as in :meth:`gather_image`."""
        timer = timer if timer is not None else PassTimer()
        counters = counters if counters is not None else {}
        n_total = float(len(planes)) if n_total is None else float(n_total)
        G = max(1, min(self.groups, len(planes)))
        bounds = np.linspace(0, len(planes), G + 1).astype(int)
        rngs = rng.spawn(G)

        def work(g):
            t_g, c_g = PassTimer(), {}
            acc_g, sums_g = self._gather_group(planes.subset(bounds[g], bounds[g + 1]), setup, view, tracer,
                                               counts, rngs[g], n_total, t_g, c_g, exhaustive)
            return acc_g, t_g, c_g, sums_g

        results = run_threads(work, [(g,) for g in range(G)], G)
        acc = results[0][0]
        for acc_g, t_g, c_g, _ in results[1:]:
            acc += acc_g
        if plane_sums is not None:
            plane_sums.append(np.concatenate([r[3] for r in results]) if results else np.zeros(0))
        for _, t_g, c_g, _ in results:
            for k, v in t_g.times.items():
                timer.times[k] += v
            for k, v in c_g.items():
                counters[k] = counters.get(k, 0) + v
        return acc

    def _gather_group(self, planes, setup, view, tracer, counts, rng, n_total, timer, counters, exhaustive):
        """Gather one group of planes (``n_total``: planes in the whole pass): the flat image and each
        plane's contribution (summed over pixels and channels)."""
        med, lights = setup.medium, setup.lights
        n_lights = float(len(lights))
        P = view.width * view.height
        acc = np.zeros((P, 3))

        grey = bool(np.all(med.sigma_t == med.sigma_t[0]))
        isotropic = med.phase == "isotropic" or med.g == 0.0
        # Grey medium and one light: every hit's colour is the same, so accumulate one channel.
        scalar = grey and len(lights) == 1
        acc1 = np.zeros(P) if scalar else None
        has_uv = bool(np.any(planes.kind == UV))
        sums = np.zeros(len(planes))

        def on_hits(h: PlaneHits):
            S = self.hit_factor(planes, h, setup, counts, rng)
            # Colour factors: L_e σ_s ρ T(t_cam) and the photon-side term T(t)/P_len(t).
            scale = S * (n_lights / n_total)
            if isotropic:
                scale *= 1.0 / (4.0 * np.pi)
            else:
                scale *= med.phase_eval(-_dot(h.omega_l, h.omega_e))
            is_uv = h.kind == UV if has_uv else None
            any_uv = has_uv and bool(is_uv.any())
            s_ref = np.where(is_uv, med.sigma_uv, med.sigma_bar) if any_uv else med.sigma_bar
            if any_uv:
                scale = np.where(is_uv, scale / med.sigma_uv, scale)
            if grey:   # one exponential per hit instead of six
                st = med.sigma_t[0]
                scale *= np.exp(-(st - s_ref) * h.t_ph - st * h.t_cam)
                if scalar:
                    acc1[:] += np.bincount(h.pixel, weights=scale, minlength=P)
                    sums[:] += np.bincount(h.plane, weights=scale, minlength=len(planes))
                    return
                col = lights.radiance[h.light] * med.sigma_s[None, :]
                w = [scale * col[:, ch] for ch in range(3)]
            else:
                s_ref = np.asarray(s_ref)[..., None] if any_uv else s_ref
                val = (lights.radiance[h.light] * med.sigma_s[None, :]
                       * np.exp(-(med.sigma_t[None, :] - s_ref) * h.t_ph[:, None]
                                - med.sigma_t[None, :] * h.t_cam[:, None]) * scale[:, None])
                w = [val[:, ch] for ch in range(3)]
            for ch in range(3):
                acc[:, ch] += np.bincount(h.pixel, weights=w[ch], minlength=P)
            sums[:] += np.bincount(h.plane, weights=w[0] + w[1] + w[2], minlength=len(planes))

        gather_planes(planes, lights, view, tracer, on_hits, chunk=self.chunk, exhaustive=exhaustive,
                      timer=timer, counters=counters)
        if scalar:
            acc += acc1[:, None] * (lights.radiance[0] * med.sigma_s)[None, :]
            sums *= float((lights.radiance[0] * med.sigma_s).sum())
        return acc, sums
