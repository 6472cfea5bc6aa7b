"""The progressive render pipeline every estimator and baseline shares.

The base class owns ``render()`` (budget, timing, pass accumulation, per-pass variance, counters);
a method implements only ``prepare()`` and ``render_pass()``. This is Mitsuba's
"the base class owns the pipeline" pattern.

Determinism: pass ``k`` of a render with seed ``s`` draws from ``SeedSequence(s, spawn_key=(k,))``
(:func:`pass_seed`), so the same seed gives the same image whatever the budget kind, and a method
that splits a pass into blocks for threads spawns one child sequence per block from it.
"""
from __future__ import annotations

import time
from collections import defaultdict
from contextlib import contextmanager
from typing import Any, Callable

import numpy as np

from .film import FilmSums
from .result import Budget, RenderResult
from .tail import PixelTail

__all__ = ["ProgressiveRenderer", "PassTimer", "pass_seed", "accepted_options", "RenderTimeout"]

ProgressFn = Callable[[int, int], None]  # progress(samples_done, passes_done)


def pass_seed(seed: int, pass_index: int) -> np.random.SeedSequence:
    """The seed sequence of one pass: independent of every other pass and of the budget kind."""
    return np.random.SeedSequence(entropy=int(seed), spawn_key=(int(pass_index),))


class PassTimer:
    """Accumulates seconds per named phase: ``with timer("trace"): ...``."""

    def __init__(self):
        self.times: dict[str, float] = defaultdict(float)

    @contextmanager
    def __call__(self, phase: str):
        t0 = time.perf_counter()
        try:
            yield
        finally:
            self.times[phase] += time.perf_counter() - t0


class RenderTimeout(RuntimeError):
    """An equal-sample render ran past its renderer's ``time_limit`` before finishing its budget."""


def accepted_options(cls) -> set[str]:
    """The keyword options a renderer class accepts: the named keyword parameters of every
    ``__init__`` along its MRO (each passes the rest on with ``**options``)."""
    import inspect
    names: set[str] = set()
    for klass in cls.__mro__:
        init = klass.__dict__.get("__init__")
        if init is None:
            continue
        for p in inspect.signature(init).parameters.values():
            if p.kind in (p.KEYWORD_ONLY, p.POSITIONAL_OR_KEYWORD) and p.name != "self":
                names.add(p.name)
    return names


class ProgressiveRenderer:
    """Base class of every method the harness runs.

    Subclasses set the class attributes and implement :meth:`prepare` and :meth:`render_pass`.

    Class attributes
    ----------------
    name : str
        The method family's name in messages. The harness's registry is the one source of the
        registered name and sets it on every renderer it makes (one class may be registered under
        several names, e.g. with ``k = 2`` and ``k = 4``).
    biased : bool
        True for consistent-but-biased methods.
    version : str
        Bump when the method's output changes; it is part of the results store's cache key.

    Parameters
    ----------
    samples_per_pass : int
        Samples (in the method's unit) that one pass does. Equal-time renders run whole passes.
    """

    name: str = NotImplemented
    biased: bool = False
    version: str = "1"
    sample_unit: str = "spp"
    #: Seconds an equal-sample render may take (None: no limit); checked after every pass, so a
    #: render that cannot finish its budget in that time stops with :class:`RenderTimeout`
    #: saying how far it got. Set on an instance (the harness's ``--job-timeout``).
    time_limit: float | None = None
    #: Reconstruction filters (``transport.film``) the method's images honour; a scene whose film
    #: names another is refused rather than rendered with the wrong filter. A method with more
    #: than the box returns each pass as ``FilmSums`` (see :meth:`render_pass`).
    pixel_filters: tuple = ("box",)
    #: Whether the method renders an ``hdrfilm`` crop window (only the window's pixels, each with the
    #: whole film's rays: ``transport.camera.Camera``); the others refuse a cropped film (their
    #: screen-space radii and projections assume the whole film).
    film_crop: bool = False
    #: True for methods that read the scene's spectra themselves (spectral rendering); RGB methods
    #: refuse scenes with spectra that Mitsuba's RGB variants cannot render (``Scene.rgb_refusals``).
    reads_spectra: bool = False
    #: True for methods whose pixels share random numbers within a render (path reuse, photon
    #: planes, a pilot-fitted pdf): their tests take variances across independent renders only.
    correlates_pixels: bool = False
    #: True: the render records heavy-tail counters (``transport.tail``) over its pixel samples,
    #: each pixel's value in one pass; a method with its own summands (photon planes) sets False.
    pixel_tail: bool = True
    #: BSDF plugins the method renders; a scene with another (transport.bsdfs ``plugin``) is refused.
    bsdf_plugins: tuple = ("diffuse", "conductor", "roughconductor", "dielectric", "plastic", "roughplastic",
                           "twosided", "null")
    #: Emitter plugins the method renders (``transport.emitters``' ``plugin``); a scene with another
    #: is refused (``envmap`` is added by the methods that render it: pt and path reuse).
    emitter_plugins: tuple = ("area", "point", "spot", "directional", "constant")
    #: Whether the method honours ``checkerboard``/``bitmap`` colours (``transport.textures``);
    #: the others refuse a textured scene.
    textures: bool = False

    def __init__(self, *, samples_per_pass: int = 1, **options: Any):
        if options:
            raise ValueError(f"method {type(self).name!r} has no option(s) {sorted(options)}; "
                             f"valid: {sorted(accepted_options(type(self)))}")
        if samples_per_pass < 1:
            raise ValueError(f'"samples_per_pass" must be >= 1, got {samples_per_pass}')
        self.samples_per_pass = int(samples_per_pass)
        self.options = options

    # ----- Method duties -----
    def prepare(self, scene, seed: int, timer: PassTimer) -> Any:
        """Per-render set-up (acceleration structures, tables). Returns a state object."""
        return None

    def render_pass(self, scene, state: Any, pass_index: int, samples: int,
                    rng_seed: np.random.SeedSequence, timer: PassTimer,
                    counters: dict[str, float]) -> np.ndarray:
        """Render one pass of ``samples`` samples and return its mean image ``(H, W, 3)`` float64,
        or, with a reconstruction filter other than the box, its splatted sums
        (:class:`transport.film.FilmSums`): the render is then ``Σ num / Σ den`` over all passes.

        Count events into ``counters`` (e.g. ``counters["invalid_samples"] += k``) and time phases
        with ``with timer("trace"): ...``.
        """
        raise NotImplementedError(f"{type(self).__name__} must implement render_pass()")

    def _refuse_textures(self, scene) -> None:
        from .textures import texture_of
        for b, bsdf in enumerate(getattr(scene, "bsdfs", ())):
            tex = texture_of(bsdf)
            if tex is None:
                continue
            shapes = [s.id for s in getattr(scene, "shapes", ()) if s.bsdf == b]
            raise ValueError(f"method {self.name!r} does not render the {tex.plugin!r} texture of "
                             f"{getattr(scene, 'path', 'the scene')} (bsdf {scene.bsdf_names[b]!r}, shape "
                             f"{shapes[0] if shapes else '?'!r}): use method 'pt', or a constant "
                             "<rgb> colour in its BSDF")

    def _check_time_limit(self, budget: Budget, done: int, elapsed: float) -> None:
        limit = self.time_limit
        if limit is not None and budget.samples is not None and done < budget.samples \
                and elapsed > limit:
            raise RenderTimeout(f"method {self.name!r} did not finish its budget of "
                                f"{budget.samples} {self.sample_unit} within the time limit of "
                                f"{limit:g} s: {done} done after {elapsed:.1f} s")

    # ----- The pipeline -----
    def render(self, scene, budget: Budget, seed: int = 0,
               progress: ProgressFn | None = None) -> RenderResult:
        if not isinstance(budget, Budget):
            raise TypeError(f"budget must be a transport.Budget, got {type(budget).__name__}")
        rfilter = getattr(getattr(scene, "rfilter", None), "type", "box")
        if rfilter not in self.pixel_filters:
            raise ValueError(f"method {self.name!r} renders with the {'/'.join(self.pixel_filters)} filter only, "
                             f"but {getattr(scene, 'path', 'the scene')} has <rfilter type=\"{rfilter}\">: use "
                             "<rfilter type=\"box\"/> in its film, or method 'pt'")
        camera = getattr(scene, "camera", None)
        empty = min(getattr(camera, "width", 1), getattr(camera, "height", 1)) < 1   # refused by the size checks
        if getattr(camera, "is_cropped", False) and not self.film_crop and not empty:
            raise ValueError(f"method {self.name!r} does not render a film crop window, but "
                             f"{getattr(scene, 'path', 'the scene')} has one (hdrfilm crop_width/crop_height/"
                             f"crop_offset_x/crop_offset_y: {camera.width}x{camera.height} at ({camera.crop_x}, "
                             f"{camera.crop_y})): remove the crop, or use method 'pt'")
        for b in getattr(scene, "bsdfs", ()):
            for part in (b, getattr(b, "front", None), getattr(b, "back", None)):
                plugin = getattr(part, "plugin", None)
                if plugin is not None and plugin not in self.bsdf_plugins:
                    raise ValueError(f"method {self.name!r} does not render the {plugin!r} BSDF of "
                                     f"{getattr(scene, 'path', 'the scene')}; method 'pt' does")
        if not self.textures:
            self._refuse_textures(scene)
        for e in getattr(scene, "emitters", ()):
            plugin = getattr(e, "plugin", None)
            if plugin is not None and plugin not in self.emitter_plugins:
                label = f"emitter {e.id!r}" if getattr(e, "id", "") else "an emitter without an id"
                raise ValueError(f"method {self.name!r} does not render the {plugin!r} emitter of "
                                 f"{getattr(scene, 'path', 'the scene')} ({label}): use method 'pt', or "
                                 "<emitter type=\"constant\"> for a uniform sky")
        refusals = getattr(scene, "rgb_refusals", None)
        if refusals and not self.reads_spectra:
            raise ValueError(f"method {self.name!r} renders in RGB: {refusals[0]}")
        timer = PassTimer()
        counters: dict[str, float] = defaultdict(float)
        t_start = time.perf_counter()
        with timer("prepare"):
            state = self.prepare(scene, seed, timer)

        tail = PixelTail() if self.pixel_tail else None
        mean = None          # running sample-weighted mean image (float64)
        m2 = None            # running weighted sum of squared deviations of pass images (West 1979)
        film = None          # FilmSums over all passes, for methods that splat
        done = 0
        passes = 0
        while True:
            if budget.samples is not None:
                if done >= budget.samples:
                    break
                n = min(self.samples_per_pass, budget.samples - done)
            else:
                if passes > 0 and time.perf_counter() - t_start >= budget.seconds:
                    break
                n = self.samples_per_pass
            out = self.render_pass(scene, state, passes, n, pass_seed(seed, passes), timer, counters)
            if (film is not None) != isinstance(out, FilmSums) and passes > 0:
                raise TypeError(f"method {self.name!r} returned FilmSums in some passes and images in others")
            if isinstance(out, FilmSums):
                film = _add_film_sums(film, out, counters)
                img = out.image()            # the pass's own image: variance and tail counters
            else:
                img = np.asarray(out, dtype=np.float64)
                bad = ~np.isfinite(img)
                if bad.any():
                    # A method must never hand back NaN/Inf; count it and keep the image finite.
                    counters["nonfinite_pixels"] += int(bad.any(axis=-1).sum())
                    img = np.where(bad, 0.0, img)
            if tail is not None:
                tail.add(img.sum(axis=-1))
            # Weighted incremental mean and variance over passes (weights = samples in the pass).
            if mean is None:
                mean = img.copy()
                m2 = np.zeros_like(img)
            else:
                w_new = done + n
                delta = img - mean
                mean += delta * (n / w_new)
                m2 += n * delta * (img - mean)
            done += n
            passes += 1
            if progress is not None:
                progress(done, passes)
            self._check_time_limit(budget, done, time.perf_counter() - t_start)
        wall = time.perf_counter() - t_start
        if film is not None:
            mean = film.image()              # Σ w·L / Σ w over all passes, as Mitsuba's film
        if tail is not None:
            counters.update(tail.counters(mean.sum(axis=-1), m2.sum(axis=-1) > 0))

        variance = None
        if passes >= 2:
            # A pass of n samples has variance sigma^2/n, so sum_k n_k (x_k - mean)^2 / (P - 1)
            # estimates the per-sample variance sigma^2; the mean image has variance sigma^2 / N.
            # (Splatted passes: from the spread of the per-pass developed images.)
            variance = m2 / (passes - 1) / done
        return RenderResult(
            image=mean.astype(np.float32),
            samples=done,
            passes=passes,
            wall_time=wall,
            phase_times=dict(timer.times),
            counters=dict(counters),
            variance=variance,
            biased=self.biased,
        )


def _add_film_sums(total: FilmSums | None, sums: FilmSums, counters) -> FilmSums:
    """``total + sums`` with non-finite splats counted (``nonfinite_pixels``) and dropped."""
    num, den = np.asarray(sums.num, np.float64), np.asarray(sums.den, np.float64)
    bad = ~np.isfinite(num).all(axis=-1) | ~np.isfinite(den)
    if bad.any():
        counters["nonfinite_pixels"] += int(bad.sum())
        num, den = np.where(bad[..., None], 0.0, num), np.where(bad, 0.0, den)
    if total is None:
        return FilmSums(num.copy(), den.copy())
    total.num += num
    total.den += den
    return total
