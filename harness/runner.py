"""The sweep runner: jobs = scene × method × budget × seed, run locally or on Dask, stored as rows.

Stages (each a function, so tests can inject dummies):

1. :func:`plan_sweep` reads the manifest for a profile, loads every selected scene once (features,
   content hash), picks the methods that apply, and returns a :class:`Plan` of :class:`Job` s. Every
   job carries a deterministic ``key`` (hash of scene content, method name + version + options,
   package source hash, reference settings, budget and seed) and its seed, derived with
   ``numpy.random.SeedSequence`` from ``(root_seed, scene, method)`` with ``spawn_key=(seed_index,)``.
2. :func:`ensure_references` renders (or loads from cache) each scene's Mitsuba reference in the
   main process and copies it into the store.
3. :func:`run_sweep` skips jobs already in the store (resumable after Ctrl-C or ``kill -9``), runs
   the rest with :func:`run_job` — the same function on a local process pool or on Dask workers, so
   the same seeds give identical images — scores each image against the reference and appends one
   row per job. Jobs run seed by seed; equal-time jobs run at most one per core, each worker
   pinned to its own core, so their timings are fair. A failing job becomes a
   ``status == "failed"`` row (asv style); the sweep goes on. An optional deadline stops starting
   new jobs (the profile's time limit in ``cmis-bench bench``); a rerun does the rest.

Workers return ``(row, image)`` to the main process, which alone writes the store, so Dask workers
need the repository (scene files at the same paths) but not the store.
"""
from __future__ import annotations

import json
import logging
import math
import os
import platform
import socket
import sys
import time
import traceback
import zlib
from concurrent.futures import ProcessPoolExecutor, as_completed
from concurrent.futures.process import BrokenProcessPool
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterable

import numpy as np

from . import registry
from .manifest import MIN_SEEDS, Manifest, ProfileSettings, SceneEntry, override_profile
from .store import IDENTITY, ResultsStore, package_source_hash, stable_hash

__all__ = ["Job", "Plan", "Deps", "SceneRun", "plan_sweep", "ensure_references", "run_sweep",
           "run_job", "job_seed", "score", "estimate_plan_seconds", "estimate_reference_seconds", "calibrate", "available_cores"]

log = logging.getLogger("cmis_bench.runner")


# ----- Default dependencies (module-level, so they pickle by reference) -----
def default_load_scene(path: str, params: dict):
    """``transport.scene.load_scene`` (imported lazily: importing the harness picks no variant)."""
    from transport.scene import load_scene
    return load_scene(path, params=params)


def default_get_reference(entry: SceneEntry, profile: ProfileSettings, params: dict):
    """The cached reference of a scene: ``(image, variance, meta)``.

    An entry that names ``reference = { plugin = NAME }`` gets its application's plugin hook
    (:attr:`harness.registry.Application.reference_plugins`, e.g. spectral's Python BSDF for
    dispersion, which Mitsuba lacks); every other entry the stock Mitsuba reference."""
    plugin = entry.reference.get("plugin")
    if plugin is not None:
        hook = registry.get_application(entry.application).reference_hook(plugin)
        return hook(entry, profile, params)
    from .references import stock_reference
    return stock_reference(entry, profile, params)


@dataclass(frozen=True)
class Deps:
    """Injected dependencies; each must be a module-level function so it pickles by reference.

    Attributes
    ----------
    load_scene : ``(path: str, params: dict) -> Scene``
        Needs ``.features`` and ``.content_hash``.
    get_reference : ``(entry, profile, params) -> (image, variance | None, meta: dict)``
    get_method : ``(name) -> harness.registry.MethodSpec``
    methods_for : ``(application) -> list[MethodSpec]``
    package_hash : ``() -> str``
        Version of the code the methods run (default: hash of the transport/estimators/baselines
        source), part of every job key.
    """

    load_scene: Callable = default_load_scene
    get_reference: Callable = default_get_reference
    get_method: Callable = registry.get_method
    methods_for: Callable = registry.methods_for
    package_hash: Callable = package_source_hash


# ----- Jobs and plans -----
@dataclass(frozen=True)
class Job:
    """One render: scene × method × budget × seed. Plain data, so it pickles to any worker."""

    profile: str
    scene: str
    application: str
    scene_file: str
    params: dict
    method: str
    method_options: dict
    method_version: str
    biased: bool
    role: str
    baseline_of: str | None
    budget_kind: str
    budget_value: float
    seed_index: int
    seed: int
    seed_spawn_key: tuple
    scene_hash: str
    method_hash: str
    package_hash: str
    ref_key: str
    key: str

    @property
    def identity(self) -> tuple:
        return tuple(getattr(self, k) for k in IDENTITY)

    @property
    def label(self) -> str:
        unit = "spp" if self.budget_kind == "samples" else "s"
        return f"{self.scene}/{self.method}/{self.budget_value:g}{unit}/seed{self.seed_index}"


@dataclass
class SceneRun:
    """A selected scene in a profile: its entry, settings, loaded facts and methods."""

    entry: SceneEntry
    settings: ProfileSettings
    params: dict
    scene_hash: str
    features: frozenset
    methods: list
    ref_key: str


@dataclass
class Plan:
    profile: str
    scene_runs: list[SceneRun]
    jobs: list[Job]
    warnings: list[str] = field(default_factory=list)
    errors: list[str] = field(default_factory=list)
    time_limit_minutes: float | None = None
    jobs_default: int | None = None


def job_seed(root_seed: int, scene: str, method: str, seed_index: int) -> tuple[int, tuple]:
    """The render seed of one job and the spawn key it came from.

    ``SeedSequence(entropy=[root_seed, crc32(scene), crc32(method)], spawn_key=(seed_index,))``
    gives one independent stream per (scene, method, seed index); the same seed index at every
    budget, so equal-sample renders of one seed are prefixes of each other (progressive passes).
    """
    entropy = [int(root_seed), zlib.crc32(scene.encode()), zlib.crc32(method.encode())]
    ss = np.random.SeedSequence(entropy=entropy, spawn_key=(int(seed_index),))
    s = ss.generate_state(2, np.uint32)
    return int(s[0]) | (int(s[1]) << 32), (*entropy, int(seed_index))


def _applies(spec, entry: SceneEntry, features) -> str | None:
    """None if ``spec`` applies to the scene, else the reason it does not."""
    if entry.methods is not None:
        if spec.name not in entry.methods:
            return (f"method {spec.name!r} does not apply to scene {entry.name!r}: the manifest "
                    f"{entry.manifest.name} lists only {list(entry.methods)}")
    elif spec.application != entry.application:
        return (f"method {spec.name!r} does not apply to scene {entry.name!r}: it belongs to "
                f"application {spec.application!r}, the scene to {entry.application!r}")
    missing = set(spec.requires) - set(features)
    if missing:
        return (f"method {spec.name!r} does not apply to scene {entry.name!r}: it needs scene "
                f"feature(s) {sorted(missing)}")
    return None


def _select_methods(entry: SceneEntry, features, wanted, scenes, plan: "Plan",
                    deps: Deps) -> list:
    """The methods to run on ``entry``: the named ones (``wanted``; one that does not apply is an
    error when scenes were named too), else the manifest's list or every method of the
    application; what does not apply becomes a plan warning."""
    if wanted is not None:
        specs = []
        for spec in wanted:
            why = _applies(spec, entry, features)
            if why is None:
                specs.append(spec)
            elif scenes:
                raise ValueError(why)
    else:
        if entry.methods is not None:
            specs = []
            for name in entry.methods:
                try:
                    specs.append(deps.get_method(name))
                except ValueError:
                    plan.warnings.append(f"{entry.manifest.name} [scene.{entry.name}] lists method "
                                         f"{name!r}, which is not registered; skipped")
        else:
            specs = list(deps.methods_for(entry.application))
        kept = []
        for spec in specs:
            why = _applies(spec, entry, features)
            if why is None:
                kept.append(spec)
            else:
                plan.warnings.append(why + "; skipped")
        specs = kept
    return specs


def plan_sweep(manifest: Manifest, profile: str, *, scenes: list[str] | None = None,
               methods: list[str] | None = None, applications: list[str] | None = None,
               seeds: int | None = None, root_seed: int | None = None,
               overrides: dict | None = None, deps: Deps = Deps()) -> Plan:
    """Plan the jobs of a sweep.

    Parameters
    ----------
    manifest : Manifest
    profile : str
        Profile name, e.g. ``"quick"``.
    scenes, methods, applications : list of str, optional
        Filters (CLI ``--scene``, ``--method``, ``--application``).
    seeds : int, optional
        Override of the profile's seed count.
    root_seed : int, optional
        Root of every job seed (default: ``profiles.toml``'s ``root_seed`` or 0).
    overrides : dict, optional
        Field overrides of every scene's :class:`ProfileSettings` (``resolution``, ``samples``, ...).

    Raises
    ------
    ValueError
        An unknown scene or method, a named method that does not apply to a named scene, or a
        method that applies to no selected scene.
    """
    defaults = manifest.defaults(profile)
    if root_seed is None:
        root_seed = int(defaults.get("root_seed", 0))
    entries = manifest.select(profile, scenes=scenes, applications=applications)
    if not entries:
        raise ValueError(f"no scene has profile {profile!r}; profiles: {manifest.profile_names()}")
    wanted = [deps.get_method(m) for m in methods] if methods else None  # unknown -> ValueError
    pkg_hash = deps.package_hash()
    plan = Plan(profile=profile, scene_runs=[], jobs=[],
                time_limit_minutes=defaults.get("time_limit_minutes"),
                jobs_default=defaults.get("jobs"))
    used_methods: set[str] = set()
    for entry in entries:
        settings = override_profile(entry.profile(profile), seeds=seeds, **(overrides or {}))
        if settings.seeds < MIN_SEEDS:
            raise ValueError(f"seeds must be >= {MIN_SEEDS} (error bars), got {settings.seeds}")
        params = entry.scene_params(settings)
        try:
            scene = deps.load_scene(str(entry.file), params)
        except Exception as e:  # noqa: BLE001 - one broken scene does not stop the sweep
            if scenes:
                raise
            plan.errors.append(f"scene {entry.name!r} ({entry.file}) cannot be loaded: "
                               f"{type(e).__name__}: {e}; skipped")
            continue
        features = frozenset(scene.features)
        specs = _select_methods(entry, features, wanted, scenes, plan, deps)
        ref_opts = entry.reference
        ref_key = stable_hash({"scene_hash": scene.content_hash, "variant": ref_opts.get("variant"),
                               "integrator": ref_opts.get("integrator"),
                               "spp": settings.reference_spp,
                               "passes": settings.reference_passes,
                               **({"plugin": ref_opts["plugin"]} if "plugin" in ref_opts else {})})
        run = SceneRun(entry=entry, settings=settings, params=params,
                       scene_hash=scene.content_hash, features=features, methods=specs,
                       ref_key=ref_key)
        plan.scene_runs.append(run)
        # ----- One job per method × budget × seed -----
        for spec in specs:
            used_methods.add(spec.name)
            opts = {**spec.options, **entry.method_options.get(spec.name, {})}
            spec.check_options(entry.method_options.get(spec.name, {}),
                               f"{entry.manifest}: [scene.{entry.name}] key 'method_options'")
            try:
                renderer = spec.make(**entry.method_options.get(spec.name, {}))
                version = str(renderer.version)
            except Exception as e:  # noqa: BLE001 - its jobs fail as values, visibly
                version = f"unavailable ({type(e).__name__})"
                plan.errors.append(f"method {spec.name!r} cannot be created for scene "
                                   f"{entry.name!r}: {type(e).__name__}: {e}")
            method_hash = stable_hash({"name": spec.name, "version": version, "options": opts})
            for kind, value in settings.budgets():
                for si in range(settings.seeds):
                    seed, spawn_key = job_seed(root_seed, entry.name, spec.name, si)
                    ident = dict(profile=profile, scene=entry.name, method=spec.name,
                                 budget_kind=kind, budget_value=value, seed_index=si)
                    key = stable_hash({**ident, "seed": seed, "scene_hash": scene.content_hash,
                                       "method_hash": method_hash, "package_hash": pkg_hash,
                                       "ref_key": ref_key}, n=24)
                    plan.jobs.append(Job(
                        profile=profile, scene=entry.name, application=entry.application,
                        scene_file=str(entry.file), params=params, method=spec.name,
                        method_options=opts, method_version=version, biased=bool(spec.biased),
                        role=spec.role, baseline_of=spec.baseline_of, budget_kind=kind,
                        budget_value=value, seed_index=si, seed=seed, seed_spawn_key=spawn_key,
                        scene_hash=scene.content_hash, method_hash=method_hash,
                        package_hash=pkg_hash, ref_key=ref_key, key=key))
    if wanted is not None:
        for spec in wanted:
            if spec.name not in used_methods:
                raise ValueError(f"method {spec.name!r} applies to no selected scene of profile "
                                 f"{profile!r}")
    return plan


# ----- References -----
def ensure_references(plan: Plan, store: ResultsStore, *, deps: Deps = Deps()) -> dict[str, dict]:
    """Render or load each scene's reference (main process, one at a time) into the store.

    Returns ``{ref_key: meta}``. A scene whose reference fails is logged; its jobs fail as values.
    """
    metas = {}
    for run in plan.scene_runs:
        if not run.methods:
            continue
        problem = store.reference_problem(run.ref_key)
        if problem is None:
            metas[run.ref_key] = {"cached": True}
            continue
        if problem != "missing":
            log.warning("stored reference of scene %r is damaged (%s); rendering it again",
                        run.entry.name, problem)
        log.info("reference %s: %d spp at %dx%d", run.entry.name, run.settings.reference_spp,
                 *run.settings.resolution)
        t0 = time.perf_counter()
        try:
            image, variance, meta = deps.get_reference(run.entry, run.settings, run.params)
        except Exception as e:  # noqa: BLE001 - a failed reference fails its jobs, not the sweep
            log.error("reference of scene %r failed: %s: %s", run.entry.name, type(e).__name__, e)
            continue
        if not np.any(np.asarray(image)):
            log.warning("reference of scene %r is black everywhere: every method scores SMAPE 0 "
                        "on it (no emitter, or everything beyond the camera's clip range?)",
                        run.entry.name)
        meta = {**meta, "scene": run.entry.name, "scene_hash": run.scene_hash,
                "seconds": time.perf_counter() - t0}
        store.put_reference(run.ref_key, image, variance, **meta)
        metas[run.ref_key] = meta
    return metas


# ----- Running one job (the same function locally and on Dask) -----
_SCENE_CACHE: dict = {}


def _cached_scene(load_scene: Callable, path: str, params: dict):
    key = (getattr(load_scene, "__module__", ""), getattr(load_scene, "__qualname__", ""),
           path, stable_hash(params))
    scene = _SCENE_CACHE.get(key)
    if scene is None:
        if len(_SCENE_CACHE) > 4:
            _SCENE_CACHE.clear()
        scene = load_scene(path, params)
        getattr(scene, "tracer", None)  # build the BVH now, outside the timed render
        _SCENE_CACHE[key] = scene
    return scene


_WARMED: set = set()


def _warm_up(renderer, scene, job: Job) -> None:
    """Before a process's first equal-time render of a scene × method, render one untimed pass,
    so lazy imports, allocations and thread-pool start-up do not eat into the timed budget."""
    key = (job.scene_file, stable_hash(job.params), job.method, job.method_hash)
    if key in _WARMED:
        return
    renderer.render(scene, one_pass_budget(renderer), seed=job.seed ^ 0x5EED)
    _WARMED.add(key)


def one_pass_budget(renderer):
    """The smallest budget a renderer accepts: one pass of its ``samples_per_pass``."""
    from transport.result import Budget
    return Budget(samples=max(1, int(renderer.samples_per_pass)))


def run_job(job: Job, deps: Deps = Deps(),
            time_limit: float | None = None) -> tuple[dict, np.ndarray | None]:
    """Render one job and return ``(row, image)``; an exception becomes a failed row.

    The row holds the render's facts (samples, passes, wall time, phase times, counters); the
    caller adds the metrics against the reference. ``time_limit`` (seconds) fails an
    equal-sample job that cannot finish its budget in that time (checked after every pass).
    """
    from transport.result import Budget
    row: dict[str, Any] = {**asdict(job), "started_at": time.time(), "host": socket.gethostname(),
                           "pid": os.getpid()}
    row["seed_spawn_key"] = list(job.seed_spawn_key)
    try:
        scene = _cached_scene(deps.load_scene, job.scene_file, job.params)
        spec = deps.get_method(job.method)
        renderer = spec.make(**job.method_options)
        if job.budget_kind == "seconds":
            _warm_up(renderer, scene, job)
        renderer.time_limit = time_limit
        result = renderer.render(scene, Budget.parse(job.budget_kind, job.budget_value),
                                 seed=job.seed)
        row.update(status="ok", error=None, samples=int(result.samples),
                   passes=int(result.passes), wall_time=float(result.wall_time),
                   time_per_sample=float(result.time_per_sample),
                   sample_unit=renderer.sample_unit,
                   phase_times={k: float(v) for k, v in result.phase_times.items()},
                   counters={k: float(v) for k, v in result.counters.items()},
                   width=int(result.image.shape[1]), height=int(result.image.shape[0]))
        image = result.image
    except Exception as e:  # noqa: BLE001 - failures are values
        row.update(status="failed", error=f"{type(e).__name__}: {e}",
                   traceback="".join(traceback.format_exception(e))[-4000:])
        image = None
    row["finished_at"] = time.time()
    return row, image


def score(ref: np.ndarray, img: np.ndarray) -> dict[str, float]:
    """Metrics of an image against its reference (:mod:`harness.metrics`).

    ``smape`` is the paper's SMAPE on luminance (the authors' script), ``smape_channel`` per RGB
    channel, ``smape_chroma`` on chromaticity (colour noise, for the spectral application), and
    ``relmse``, ``mape``, ``mse`` with the epsilons documented in :mod:`harness.metrics`.
    """
    from . import metrics as M
    return {"smape": float(M.smape(ref, img, mode="luminance")),
            "smape_channel": float(M.smape(ref, img, mode="channel")),
            "smape_chroma": float(M.smape_chroma(ref, img)),
            "relmse": float(M.relmse(ref, img)),
            "mape": float(M.mape(ref, img)),
            "mse": float(M.mse(ref, img))}


#: Largest radiance magnitude a stored image or reference may hold: the store keeps float32
#: images and per-pixel variances (squares), so beyond sqrt(float32 max) ~ 1.8e19 they overflow.
RADIANCE_LIMIT = float(np.sqrt(np.finfo(np.float32).max))


def out_of_range(ref: np.ndarray, img: np.ndarray, metrics: dict) -> str | None:
    """Why a scored job cannot be trusted numerically (None if it can): image or reference
    values beyond :data:`RADIANCE_LIMIT`, or a metric that overflowed to inf/NaN."""
    for name, a in (("image", img), ("reference", ref)):
        peak = float(np.max(np.abs(a))) if np.size(a) else 0.0
        if not peak <= RADIANCE_LIMIT:
            return (f"{name} values reach {peak:.3g}, beyond the float range the store keeps "
                    f"({RADIANCE_LIMIT:.3g})")
    bad = sorted(k for k, v in metrics.items() if not np.isfinite(v))
    if bad:
        return f"metric(s) {bad} overflowed"
    return None


def _finish_row(row: dict, image, store: ResultsStore, refs: dict) -> dict:
    """Score a worker's row against the reference and append it to the store."""
    row = dict(row)
    if row.get("status") == "ok":
        try:
            if row["ref_key"] not in refs:
                refs[row["ref_key"]] = store.load_reference(row["ref_key"])[0]
            ref = refs[row["ref_key"]]
            if ref.shape != image.shape:
                raise ValueError(f"image shape {image.shape} differs from the reference's "
                                 f"{ref.shape}")
            row["metrics"] = score(ref, image)
            problem = out_of_range(ref, image, row["metrics"])
            if problem:
                row.update(status="failed", error=f"out of range: {problem}")
        except Exception as e:  # noqa: BLE001
            row.update(status="failed", error=f"scoring failed: {type(e).__name__}: {e}")
    store.write(row, image if row.get("status") == "ok" else None)
    return row


# ----- Planning output -----
def _pixels(job: Job) -> int:
    return int(job.params.get("width", 1)) * int(job.params.get("height", 1))


def estimate_plan_seconds(jobs: list[Job], store: ResultsStore, workers: int,
                          calibration: dict | None = None) -> dict:
    """Rough wall time of a list of jobs.

    Equal-time jobs take their budget; an equal-sample job takes its samples × pixels × the time
    per sample and pixel of the same scene × method, from ``calibration`` (see :func:`calibrate`)
    or else from earlier rows in the store (any version). Jobs with neither are counted as unknown.
    """
    tpp: dict[tuple, float] = {}
    try:
        df = store.read(status="ok")
        if not df.empty:
            df = df[df["samples"] > 0]
            per = df["wall_time"] / (df["samples"] * df["width"] * df["height"])
            tpp = {k: float(v) for k, v in per.groupby([df["scene"], df["method"]]).median().items()}
    except Exception:  # noqa: BLE001 - an estimate only
        pass
    tpp.update(calibration or {})
    eq_time = sum(j.budget_value for j in jobs if j.budget_kind == "seconds")
    eq_samples, unknown = 0.0, 0
    for j in jobs:
        if j.budget_kind == "samples":
            t = tpp.get((j.scene, j.method))
            if t is None:
                unknown += 1
            else:
                eq_samples += t * j.budget_value * _pixels(j)
    cores = min(workers, available_cores())
    return {"equal_time_s": eq_time, "equal_sample_s": eq_samples, "unknown_cost_jobs": unknown,
            "wall_s": eq_samples / max(workers, 1) + eq_time / max(cores, 1)}


def estimate_reference_seconds(plan: Plan, store: ResultsStore, cache_dir=None) -> dict:
    """Rough time of the references a plan still has to render.

    Each missing reference takes its spp × pixels × the smallest time per sample and pixel of
    any cached Mitsuba reference of the same scene file (``cache/refs`` metas, any resolution
    or spp; a pass's time, so one-off kernel compilation is left out). Scenes with none are
    counted as unknown (render a small one, e.g. ``python -m harness.references``, to know)."""
    from .references import DEFAULT_CACHE_DIR
    per: dict[str, float] = {}
    for f in Path(cache_dir or DEFAULT_CACHE_DIR).rglob("*.json"):
        try:
            m = json.loads(f.read_text())
            px = int(m["resolution"][0]) * int(m["resolution"][1]) * int(m["spp"]) / int(m["passes"])
            t = min(float(x) for x in m["pass_times"]) / px
        except (OSError, ValueError, KeyError, TypeError, ZeroDivisionError):
            continue
        scene = str(Path(m.get("scene", "")).resolve())
        per[scene] = min(t, per.get(scene, float("inf")))
    seconds, unknown, seen = 0.0, 0, set()
    for run in plan.scene_runs:
        if not run.methods or run.ref_key in seen or store.reference_problem(run.ref_key) is None:
            continue
        seen.add(run.ref_key)                   # entries that share a scene share its reference
        t = per.get(str(Path(run.entry.file).resolve()))
        w, h = run.settings.resolution
        if t is None:
            unknown += 1
        else:
            seconds += t * run.settings.reference_spp * w * h
    return {"reference_s": seconds, "unknown_references": unknown}


def calibrate(plan: Plan, *, deps: Deps = Deps(), samples: int | None = None) -> dict:
    """Time one small render per scene × method of a plan (in this process).

    Returns ``{(scene, method): seconds per sample per pixel}`` for
    :func:`estimate_plan_seconds`. Each scene × method renders one warm-up pass, then one timed
    render of ``samples`` (default: the method's samples per pass) at the plan's resolution.
    """
    from transport.result import Budget
    out = {}
    seen = set()
    for j in plan.jobs:
        if (j.scene, j.method) in seen:
            continue
        seen.add((j.scene, j.method))
        try:
            scene = _cached_scene(deps.load_scene, j.scene_file, j.params)
            renderer = deps.get_method(j.method).make(**j.method_options)
            n = samples or max(1, int(renderer.samples_per_pass))
            renderer.render(scene, Budget(samples=n), seed=1)  # warm-up
            res = renderer.render(scene, Budget(samples=n), seed=2)
            out[(j.scene, j.method)] = res.wall_time / (res.samples * _pixels(j))
        except Exception as e:  # noqa: BLE001 - an estimate only
            log.warning("calibration of %s / %s failed: %s: %s", j.scene, j.method,
                        type(e).__name__, e)
    return out


def available_cores() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        return os.cpu_count() or 1


# ----- Local pool -----
_CORE: int | None = None


def _init_worker(core_queue, pin: bool) -> None:
    """Pool initializer: one thread per numeric library, and (equal-time phase) one core each."""
    global _CORE
    for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ.setdefault(var, "1")
    # Jobs already run one per worker: a render must not fan out over the cores again
    # (transport.parallel reads this).
    os.environ["CMIS_WORKERS"] = "1"
    if pin and core_queue is not None:
        _CORE = core_queue.get()
        try:
            os.sched_setaffinity(0, {_CORE})
            os.environ["CMIS_THREADS"] = "1"
        except (AttributeError, OSError):
            pass


def _run_local(jobs: list[Job], workers: int, pin: bool, deps: Deps, on_done: Callable,
               should_stop: Callable[[], bool] = lambda: False,
               time_limit: float | None = None) -> None:
    """Run jobs on a local process pool (in this process when ``workers <= 1``), in order."""
    if not jobs:
        return
    if workers <= 1 and not pin:
        for i, j in enumerate(jobs):
            if should_stop():
                log.warning("time limit reached: %d job(s) not started; rerun to continue",
                            len(jobs) - i)
                return
            on_done(j, *run_job(j, deps, time_limit))
        return
    import multiprocessing as mp
    from concurrent.futures import CancelledError
    ctx = mp.get_context("forkserver" if sys.platform.startswith("linux") else "spawn")
    cores = sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else []
    pending = list(jobs)
    for attempt in range(2):  # a crashed worker breaks the pool: retry its jobs once
        core_queue = None
        if pin and cores:
            core_queue = ctx.SimpleQueue()
            for i in range(workers):
                core_queue.put(cores[i % len(cores)])
        broken: list[Job] = []
        stopped = False
        with ProcessPoolExecutor(max_workers=workers, mp_context=ctx, initializer=_init_worker,
                                 initargs=(core_queue, pin)) as ex:
            futs = {ex.submit(run_job, j, deps, time_limit): j for j in pending}
            try:
                for f in as_completed(futs):
                    if not stopped and should_stop():
                        stopped = True
                        n = sum(g.cancel() for g in futs)
                        log.warning("time limit reached: %d job(s) not started; rerun to "
                                    "continue", n)
                    j = futs[f]
                    try:
                        row, image = f.result()
                    except CancelledError:
                        continue
                    except BrokenProcessPool:
                        broken.append(j)
                        continue
                    except Exception as e:  # noqa: BLE001 - e.g. an unpicklable result
                        row, image = _failed_row(j, e), None
                    on_done(j, row, image)
            except KeyboardInterrupt:
                ex.shutdown(wait=False, cancel_futures=True)
                raise
        pending = broken
        if not pending or stopped:
            return
        log.warning("a worker process died; retrying %d job(s)", len(pending))
    for j in pending:
        on_done(j, _failed_row(j, RuntimeError("worker process died twice (BrokenProcessPool)")),
                None)


def _failed_row(job: Job, e: BaseException) -> dict:
    row = {**asdict(job), "seed_spawn_key": list(job.seed_spawn_key), "status": "failed",
           "error": f"{type(e).__name__}: {e}", "started_at": time.time(),
           "finished_at": time.time()}
    return row


# ----- Dask -----
def _run_dask(jobs: list[Job], scheduler, deps: Deps, on_done: Callable,
              should_stop: Callable[[], bool] = lambda: False,
              time_limit: float | None = None) -> None:
    """Run jobs on a dask.distributed cluster: ``scheduler`` is an address or a ``Client``.

    Jobs are submitted with decreasing priority, so the cluster starts them in the given order.
    """
    if not jobs:
        return
    from distributed import Client, as_completed as das_completed
    own = not isinstance(scheduler, Client)
    client = Client(scheduler) if own else scheduler
    try:
        futs = [client.submit(run_job, j, deps=deps, time_limit=time_limit, pure=False, key=f"cmis-{j.key}",
                              priority=len(jobs) - i) for i, j in enumerate(jobs)]
        by_key = {f.key: j for f, j in zip(futs, jobs)}
        stopped = False
        for f in das_completed(futs):
            if not stopped and should_stop():
                stopped = True
                left = [g for g in futs if not g.done()]
                client.cancel(left)
                log.warning("time limit reached: %d job(s) cancelled; rerun to continue",
                            len(left))
            if f.cancelled():
                continue
            j = by_key[f.key]
            try:
                row, image = f.result()
            except Exception as e:  # noqa: BLE001 - a lost worker fails its job as a value
                if f.cancelled() or type(e).__name__ == "CancelledError":
                    continue
                row, image = _failed_row(j, e), None
            on_done(j, row, image)
            f.release()
    finally:
        if own:
            client.close()


# ----- The sweep -----
def _quarantine_damaged(store: ResultsStore) -> None:
    """Damaged rows count as missing: move them aside (their jobs run again) and say so."""
    for path, why in store.quarantine_damaged():
        log.warning("results store row %s %s: moved to %s/, its job runs again", path.name, why,
                    store.damaged_dir.name)


def _fail_jobs_without_reference(todo: list[Job], store: ResultsStore):
    """A job without its (sound) reference cannot be scored: store it as failed without
    rendering. Returns ``(jobs still to run, rows written)``."""
    missing = {j.ref_key for j in todo if store.reference_problem(j.ref_key) is not None}
    written = []
    for j in todo:
        if j.ref_key in missing:
            row = _failed_row(j, RuntimeError(f"the reference of scene {j.scene!r} is not "
                                              f"available (see the log)"))
            store.write(row)
            written.append(row)
    if written:
        log.error("%d job(s) failed: their scene's reference is missing", len(written))
    return [j for j in todo if j.ref_key not in missing], written


def _invalidate_stale(plan: Plan, store: ResultsStore) -> None:
    """Move stored rows of a planned identity but another key (scene, method or package
    changed) to ``stale/``."""
    current = {j.identity: j.key for j in plan.jobs}
    stale = []
    for r in store.rows():
        ident = tuple(r.get(k) for k in IDENTITY)
        if ident in current and r["key"] != current[ident]:
            stale.append(r["key"])
    if stale:
        log.info("%d stored row(s) are stale (scene, method or package changed); moved to stale/",
                 store.mark_stale(stale))


def _pending(plan: Plan, store: ResultsStore, retry_failed: bool) -> list[Job]:
    """The planned jobs the store has no row for (or only a failed one, with ``retry_failed``)."""
    done = store.keys()
    todo = []
    for j in plan.jobs:
        if j.key in done:
            if not retry_failed:
                continue
            r = store.get(j.key)
            if r is not None and r.get("status") == "ok":
                continue
        todo.append(j)
    return todo


def _log_plan(plan: Plan, todo: list[Job], store: ResultsStore, workers: int, scheduler) -> None:
    """Log the plan's warnings and errors, its size and its estimated time."""
    for w in plan.warnings:
        log.warning(w)
    for e in plan.errors:
        log.error(e)
    est = estimate_plan_seconds(todo, store, workers)
    log.info("plan '%s': %d job(s), %d already stored, %d to run (%d equal-sample, %d equal-time) "
             "on %s", plan.profile, len(plan.jobs), len(plan.jobs) - len(todo), len(todo),
             sum(j.budget_kind == "samples" for j in todo),
             sum(j.budget_kind == "seconds" for j in todo),
             f"Dask {scheduler}" if scheduler is not None else f"{workers} local worker(s)")
    unknown = (f" + {est['unknown_cost_jobs']} equal-sample job(s) of unknown cost"
               if est["unknown_cost_jobs"] else "")
    log.info("planned time: ~%.0f s of renders (equal-time %.0f s, equal-sample ~%.0f s)%s",
             est["wall_s"], est["equal_time_s"], est["equal_sample_s"], unknown)
    if plan.time_limit_minutes and est["wall_s"] > 60 * plan.time_limit_minutes:
        log.warning("the plan (~%.0f s) exceeds the profile's time limit of %.0f min",
                    est["wall_s"], plan.time_limit_minutes)


def run_sweep(plan: Plan, store: ResultsStore, *, jobs: int | None = None, scheduler=None,
              deps: Deps = Deps(), retry_failed: bool = True, progress: bool = True,
              references: bool = True, deadline: float | None = None,
              job_time_limit: float | None = None) -> list[dict]:
    """Run every job of ``plan`` that is not already in ``store``.

    Parameters
    ----------
    plan : Plan
    store : ResultsStore
    jobs : int, optional
        Local worker processes (default: the profile's ``jobs``, else the core count). Equal-time
        jobs use at most one worker per core.
    scheduler : str or distributed.Client, optional
        Run on a Dask cluster instead of the local pool.
    retry_failed : bool
        Rerun jobs whose stored row failed (default); else keep the failure.
    references : bool
        Render missing references first (:func:`ensure_references`).
    deadline : float, optional
        A ``time.monotonic()`` instant after which no new job starts (running jobs finish and are
        stored; a rerun does the rest).
    job_time_limit : float, optional
        Seconds an equal-sample job may take; one that cannot finish its budget in that time
        fails, saying how far it got (``transport.progressive.RenderTimeout``).

    Returns
    -------
    list of dict
        The rows written by this call.
    """
    workers = jobs or plan.jobs_default or available_cores()
    _quarantine_damaged(store)
    _invalidate_stale(plan, store)
    todo = _pending(plan, store, retry_failed)
    _log_plan(plan, todo, store, workers, scheduler)
    if references:
        ensure_references(plan, store, deps=deps)
    if not todo:
        return []
    # A job without its reference cannot be scored: fail it without rendering.
    todo, written = _fail_jobs_without_reference(todo, store)
    refs_cache: dict = {}
    bar = None
    if progress:
        from tqdm import tqdm
        bar = tqdm(total=len(todo), desc=f"sweep {plan.profile}", unit="job", dynamic_ncols=True,
                   file=sys.stderr)

    def on_done(job: Job, row: dict, image) -> None:
        row = _finish_row(row, image, store, refs_cache)
        written.append(row)
        if row["status"] != "ok":
            log.error("job %s failed: %s", job.label, row.get("error"))
        else:
            log.debug("job %s: %d %s in %.2f s, SMAPE %.4f", job.label, row["samples"],
                      row.get("sample_unit", "spp"), row["wall_time"],
                      row.get("metrics", {}).get("smape", float("nan")))
        if bar is not None:
            bar.update(1)

    # Seed by seed, so a sweep cut short by its deadline has every cell at fewer seeds rather
    # than some cells at none; equal-sample before equal-time within a seed.
    todo.sort(key=lambda j: (j.seed_index, j.budget_kind != "samples", j.application, j.scene,
                             j.method, j.budget_value))

    def should_stop() -> bool:
        return deadline is not None and time.monotonic() >= deadline

    try:
        if scheduler is not None:
            _run_dask(todo, scheduler, deps, on_done, should_stop, job_time_limit)
        else:
            cores = available_cores()
            if workers <= cores:
                # One worker per core, each pinned: fair for equal-time and equal-sample jobs.
                _run_local(todo, workers, workers > 1, deps, on_done, should_stop,
                           job_time_limit)
            else:
                # More workers than cores: equal-sample jobs on all of them, then equal-time
                # jobs at one (pinned) worker per core.
                _run_local([j for j in todo if j.budget_kind == "samples"], workers, False, deps,
                           on_done, should_stop, job_time_limit)
                _run_local([j for j in todo if j.budget_kind == "seconds"], cores, cores > 1,
                           deps, on_done, should_stop)
    finally:
        if bar is not None:
            bar.close()
    n_failed = sum(r["status"] != "ok" for r in written)
    log.info("sweep '%s' done: %d job(s) written, %d failed", plan.profile, len(written), n_failed)
    return written
