"""Stock-Mitsuba reference renders with per-pixel variance, cached by content.

Every application compares its estimators against a reference rendered by **stock Mitsuba 3**
from the same scene file. This module renders such references:

* in the LLVM variant (``llvm_ad_rgb`` / ``llvm_ad_spectral``) when a libLLVM >= 16 renders on this
  machine, else in the scalar variant (``scalar_rgb`` / ``scalar_spectral``) with a one-line
  warning (:mod:`harness.mitsuba_backend` probes, fixes and decides, once per process tree).
  ``CMIS_MITSUBA_VARIANT=scalar`` (or ``llvm``) forces a choice;
* as ``passes`` independent, seeded renders ``mi.render(scene, spp=spp/passes, seed=s_k)`` whose
  per-pass means give the variance of the final mean (see :func:`render_reference`);
* to float32 EXR (:func:`harness.exr.write_exr`, synchronous: Mitsuba's asynchronous writer
  deadlocks after an LLVM render), cached under ``cache/refs/`` by a key over the content hash of
  the scene file and every file it references, the variant, spp, passes, seed, integrator
  override, ``$param`` values and the Mitsuba version.

:func:`render_reference_equal_time` accumulates passes until a wall-clock budget is spent (the
``timeout`` integrator property is ignored by the LLVM variants).

Timing hygiene: an explicit thread count (``dr.set_thread_count``), one warm-up render
that compiles the kernel before any clock starts, ``dr.sync_thread()`` before each clock start and
``dr.eval(img); dr.sync_thread()`` before each clock stop.

Mitsuba is imported inside functions only: importing :mod:`harness.references` picks no variant.
"""
from __future__ import annotations

import argparse
import hashlib
import json
import logging
import os
import re
import sys
import time
import warnings
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from transport.errors import SceneError

from .exr import read_exr, write_exr as _write_exr
from .mitsuba_backend import backend

__all__ = [
    "Reference",
    "render_reference",
    "render_reference_equal_time",
    "stock_reference",
    "load_reference",
    "mitsuba_variant",
    "scene_files",
    "scene_content_hash",
    "DEFAULT_CACHE_DIR",
]

#: Default cache folder (relative to the working directory, i.e. the repository root).
DEFAULT_CACHE_DIR = Path("cache/refs")
log = logging.getLogger("cmis_bench.references")

#: Largest number of samples (pixels × spp) handed to one ``mi.render`` call. A pass with more
#: samples is rendered in several chunks (the LLVM wavefront holds all of them in memory at once).
MAX_SAMPLES_PER_RENDER = 1 << 24

#: Version of the cache-file layout; part of every key.
CACHE_VERSION = 1

_VARIANTS = ("rgb", "spectral")
_ENV_THREADS = "CMIS_THREADS"


@dataclass(frozen=True)
class Reference:
    """A Mitsuba reference image.

    Attributes
    ----------
    image : ndarray (H, W, 3) float32
        Mean of all passes (linear RGB radiance, box-filtered pixel means).
    variance : ndarray (H, W, 3) float32
        Variance **of the mean** ``image``, estimated from the per-pass means:
        ``Var[mean] ≈ s²/P`` with ``s²`` the unbiased sample variance of the ``P`` pass means.
    spp : int
        Total samples per pixel (all passes together).
    passes : int
        Number of independent passes (``spp / passes`` samples per pixel each).
    variant : str
        ``"rgb"`` or ``"spectral"``.
    mitsuba_variant : str
        The Mitsuba variant that rendered it, e.g. ``"llvm_ad_rgb"``.
    wall_time : float
        Seconds spent rendering the passes (kernel compilation and scene loading excluded).
    path : Path or None
        The cached mean EXR (``None`` for equal-time renders, which are not cached).
    seed : int
        Base seed.
    key : str
        Cache key (sha256 hex).
    threads : int
        Dr.Jit thread count used.
    cache_hit : bool
        True when the reference was read from the cache.
    pass_times : tuple of float
        Seconds per pass (empty for references read from the cache).
    """

    image: np.ndarray
    variance: np.ndarray
    spp: int
    passes: int
    variant: str
    mitsuba_variant: str
    wall_time: float
    path: Path | None
    seed: int = 0
    key: str = ""
    threads: int = 0
    cache_hit: bool = False
    pass_times: tuple = field(default=())

    @property
    def spp_per_pass(self) -> int:
        return self.spp // self.passes


# ------------------------------------------------------------------------------------------------
# Variant selection
# ------------------------------------------------------------------------------------------------

def mitsuba_variant(variant: str = "rgb") -> str:
    """The Mitsuba variant that renders references of colour mode ``variant``.

    Parameters
    ----------
    variant : {"rgb", "spectral"}

    Returns
    -------
    str
        ``"llvm_ad_<variant>"`` when a libLLVM >= 16 renders here (found, or installed when root, by
        :func:`harness.mitsuba_backend.backend`), else ``"scalar_<variant>"``.
        ``CMIS_MITSUBA_VARIANT`` set to ``scalar`` or ``llvm`` forces the backend (``llvm`` raises
        ``RuntimeError`` when LLVM does not work).
    """
    if variant not in _VARIANTS:
        raise ValueError(f"unknown reference variant {variant!r}; valid: {list(_VARIANTS)}")
    return backend().variant(variant)


def _thread_count(threads: int | None) -> int:
    if threads is None:
        env = os.environ.get(_ENV_THREADS)
        if env:
            if not env.strip().isdigit():
                raise ValueError(f"{_ENV_THREADS}={env!r} is not a positive integer")
            threads = int(env)
        else:
            threads = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    threads = int(threads)
    if threads < 1:
        raise ValueError(f"threads must be >= 1, got {threads}")
    return threads


# ------------------------------------------------------------------------------------------------
# Scene files and content hash
# ------------------------------------------------------------------------------------------------

_PARAM = re.compile(r"\$([A-Za-z_][A-Za-z0-9_]*)")


def _substitute(value: str, env: dict) -> str:
    return _PARAM.sub(lambda m: str(env.get(m.group(1), m.group(0))), value)


def scene_files(scene_path, params: dict | None = None) -> list[Path]:
    """The scene file and every file it references, recursively (includes, meshes, textures).

    Referenced files are ``<include filename=...>`` elements, any element with a ``filename``
    attribute and ``<string name="filename" value=...>`` properties, after ``$param``
    substitution (``params`` over the file's ``<default>`` values). Relative names are resolved
    against the referencing file's folder, then the top scene's folder (Mitsuba's file resolver
    order). A referenced file that does not exist is listed anyway (Mitsuba will report it when
    loading); a file that is not well-formed XML is listed without its references.

    Returns
    -------
    list of Path
        Resolved paths, the scene file first, no duplicates.
    """
    top = Path(scene_path).resolve()
    out: list[Path] = []
    seen: set[Path] = set()
    params = {k: str(v) for k, v in (params or {}).items()}

    def visit(path: Path, env: dict):
        if path in seen:
            return
        seen.add(path)
        out.append(path)
        if path.suffix.lower() != ".xml" or not path.is_file():
            return
        try:
            root = ET.parse(path).getroot()
        except ET.ParseError:
            return
        env = dict(env)
        for el in root.iter("default"):
            name = el.get("name")
            if name is not None and name not in params:
                env[name] = el.get("value", "")
        env.update(params)
        for el in root.iter():
            names = []
            if "filename" in el.attrib:
                names.append(el.attrib["filename"])
            if el.tag == "string" and el.get("name") == "filename" and "value" in el.attrib:
                names.append(el.attrib["value"])
            for name in names:
                name = _substitute(name, env)
                cand = [path.parent / name, top.parent / name]
                ref = next((c for c in cand if c.exists()), cand[0])
                visit(ref.resolve(), env)

    visit(top, {})
    return out


def scene_content_hash(scene_path, params: dict | None = None) -> str:
    """sha256 over the bytes of the scene file and of every file it references.

    Each file contributes its path relative to the scene's folder and its bytes (or a "missing"
    marker), so editing the scene, an included file or a mesh changes the hash. ``params``
    are part of the hash too.
    """
    files = scene_files(scene_path, params)
    base = files[0].parent
    h = hashlib.sha256()
    for f in files:
        try:
            rel = os.path.relpath(f, base)
        except ValueError:
            rel = str(f)
        h.update(rel.encode() + b"\0")
        if f.is_file():
            h.update(hashlib.sha256(f.read_bytes()).digest())
        else:
            h.update(b"<missing>")
    h.update(json.dumps({k: str(v) for k, v in sorted((params or {}).items())}).encode())
    return h.hexdigest()


def _mitsuba_version() -> str:
    import mitsuba as mi
    return mi.__version__


def _reference_key(scene_path, *, spp, passes, seed, mitsuba_variant_, integrator, params) -> str:
    payload = {
        "cache_version": CACHE_VERSION,
        "scene": scene_content_hash(scene_path, params),
        "mitsuba_variant": mitsuba_variant_,
        "mitsuba": _mitsuba_version(),
        "spp": int(spp),
        "passes": int(passes),
        "seed": int(seed),
        "integrator": integrator,
        "params": {k: str(v) for k, v in sorted((params or {}).items())},
    }
    return hashlib.sha256(json.dumps(payload, sort_keys=True, default=str).encode()).hexdigest()


# ------------------------------------------------------------------------------------------------
# Rendering
# ------------------------------------------------------------------------------------------------

def _first_line(exc: BaseException) -> str:
    text = str(exc).strip()
    return text.splitlines()[0] if text else type(exc).__name__


def _check_integrator(integrator):
    if integrator is None:
        return None
    if not isinstance(integrator, dict) or "type" not in integrator:
        raise ValueError(f"integrator override must be a dict with a 'type' key, got {integrator!r}")
    return dict(integrator)


def _pass_seed(seed: int, k: int, c: int = 0) -> int:
    """32-bit Mitsuba seed of chunk ``c`` of pass ``k`` (independent streams via SeedSequence)."""
    return int(np.random.SeedSequence([int(seed), int(k), int(c)]).generate_state(1, np.uint32)[0])


class _MitsubaSession:
    """Variant, thread count and scene for one reference job; restores the previous state."""

    def __init__(self, scene_path, *, variant, integrator, params, threads):
        self.scene_path = Path(scene_path)
        self.variant_name = mitsuba_variant(variant)
        self.integrator_dict = _check_integrator(integrator)
        self.params = {k: str(v) for k, v in (params or {}).items()}
        self.threads = _thread_count(threads)

    def __enter__(self):
        import drjit as dr
        import mitsuba as mi
        self.mi, self.dr = mi, dr
        self._prev_variant = mi.variant()
        self._prev_threads = dr.thread_count()
        mi.set_variant(self.variant_name)
        dr.set_thread_count(self.threads)
        try:
            self._load()
        except BaseException:
            self.__exit__(None, None, None)  # restore variant and thread count
            raise
        return self

    def _load(self):
        mi = self.mi
        if not self.scene_path.is_file():
            raise SceneError(f"{self.scene_path}: scene file not found")
        try:
            self.scene = mi.load_file(str(self.scene_path), **self.params)
            if not self.scene.bbox().valid():
                # Mitsuba 3.9.1 merges shapes that share a BSDF into one mesh without a bounding box;
                # an environment's NEE shadow rays, sized by the scene's bounding sphere, then stop
                # short of the geometry (a biased reference). Unmerged, the box is right.
                self.scene = mi.load_file(str(self.scene_path), optimize=False, **self.params)
            self.integrator = (mi.load_dict(self.integrator_dict)
                               if self.integrator_dict is not None else None)
        except Exception as exc:  # Mitsuba raises RuntimeError with a multi-line message
            raise SceneError(f"{self.scene_path}: {_first_line(exc)}") from exc
        if not isinstance(self.scene, mi.Scene):
            raise SceneError(f"{self.scene_path}: not a Mitsuba scene (root is {type(self.scene).__name__})")
        if not self.scene.sensors():
            raise SceneError(f"{self.scene_path}: the scene has no sensor")
        film = self.scene.sensors()[0].film()
        self.width, self.height = (int(s) for s in film.crop_size())

    def __exit__(self, *exc):
        self.dr.set_thread_count(self._prev_threads)
        if self._prev_variant is not None and self._prev_variant != self.variant_name:
            self.mi.set_variant(self._prev_variant)
        return False

    def render_pass(self, spp: int, seed: int, k: int) -> tuple[np.ndarray, float]:
        """One pass of ``spp`` samples per pixel -> (mean image (H, W, 3) float64, seconds)."""
        mi, dr = self.mi, self.dr
        per_call = max(1, MAX_SAMPLES_PER_RENDER // (self.width * self.height))
        chunks = [per_call] * (spp // per_call) + ([spp % per_call] if spp % per_call else [])
        acc = np.zeros((self.height, self.width, 3))
        seconds = 0.0
        for c, n in enumerate(chunks):
            dr.sync_thread()
            t0 = time.perf_counter()
            img = mi.render(self.scene, integrator=self.integrator, spp=n, seed=_pass_seed(seed, k, c))
            dr.eval(img)
            dr.sync_thread()
            seconds += time.perf_counter() - t0
            acc += np.asarray(img, dtype=np.float64)[..., :3] * n
        return acc / spp, seconds

    def warm_up(self):
        """Compile the kernel (a 1-spp render) before any clock starts."""
        self.render_pass(1, 0xC0FFEE, 0)


def _mean_and_variance(pass_means: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Mean of P equal-weight pass means and the variance of that mean, ``s²/P`` (ddof=1)."""
    P = pass_means.shape[0]
    mean = pass_means.mean(axis=0)
    var = pass_means.var(axis=0, ddof=1) / P
    return mean.astype(np.float32), var.astype(np.float32)


def render_reference(scene_path, *, spp: int, passes: int = 8, seed: int = 0, variant: str = "rgb",
                     integrator: dict | None = None, params: dict | None = None,
                     cache_dir=DEFAULT_CACHE_DIR, threads: int | None = None,
                     overwrite: bool = False) -> Reference:
    """Render (or read from the cache) a stock-Mitsuba reference of ``scene_path``.

    The image is the mean of ``passes`` independent renders of ``spp / passes`` samples per pixel
    each, ``x̄ = (1/P) Σ_k x_k``; its per-pixel variance is estimated from the pass means,
    ``Var[x̄] ≈ s²/P`` with ``s² = Σ_k (x_k − x̄)²/(P−1)``. Pixels are box-filtered means (the parity
    scenes all use ``<rfilter type="box"/>``), so pixels are independent and a block's variance is
    the sum of its pixels' variances over n² (used by :func:`harness.stats.block_ztest`).

    Parameters
    ----------
    scene_path : path-like
        Mitsuba XML scene.
    spp : int
        Total samples per pixel; must be a multiple of ``passes``.
    passes : int, default 8
        Number of independent passes (>= 2, needed for the variance).
    seed : int, default 0
        Base seed; pass ``k`` uses the 32-bit seed ``SeedSequence([seed, k, chunk])``.
    variant : {"rgb", "spectral"}
        Colour mode; the backend (LLVM or scalar) is :func:`mitsuba_variant`'s choice.
    integrator : dict, optional
        A Mitsuba integrator dict that replaces the scene's integrator, e.g.
        ``{"type": "volpath", "max_depth": 2, "hide_emitters": True}``.
    params : dict, optional
        ``$param`` values for the XML (``width``, ``height``, ...).
    cache_dir : path-like, default ``cache/refs``
        Cache folder; files are ``<scene>-<variant>-<spp>spp-<key16>.{exr,var.exr,json}``.
    threads : int, optional
        Dr.Jit thread count (default ``$CMIS_THREADS`` or the CPUs available to this process).
    overwrite : bool, default False
        Render even when the cache holds the reference.

    Returns
    -------
    Reference

    Raises
    ------
    ValueError
        Bad ``spp``/``passes``/``variant``/``integrator``.
    transport.errors.SceneError
        The scene cannot be loaded (missing file, malformed XML, missing mesh, unknown plugin):
        one line naming the scene file, then the first line of Mitsuba's message.
    """
    spp, passes = int(spp), int(passes)
    if passes < 2:
        raise ValueError(f"passes must be >= 2 to estimate the variance, got {passes}")
    if spp < passes or spp % passes:
        raise ValueError(f"spp must be a positive multiple of passes, got spp={spp}, passes={passes}")
    scene_path = Path(scene_path)
    if not scene_path.is_file():
        raise SceneError(f"{scene_path}: scene file not found")
    integrator = _check_integrator(integrator)
    mv = mitsuba_variant(variant)
    key = _reference_key(scene_path, spp=spp, passes=passes, seed=seed, mitsuba_variant_=mv,
                         integrator=integrator, params=params)
    cache_dir = Path(cache_dir)
    stem = f"{scene_path.stem}-{variant}-{spp}spp-{key[:16]}"
    exr = cache_dir / f"{stem}.exr"
    if not overwrite and exr.is_file():
        try:
            ref = load_reference(exr)
            if ref.key == key:
                return ref
        except Exception as exc:  # noqa: BLE001 - truncated EXR, bad JSON, wrong checksum ...
            log.warning("cached reference %s is damaged (%s: %s); rendering it again", exr,
                        type(exc).__name__, _first_line(exc))

    with _MitsubaSession(scene_path, variant=variant, integrator=integrator, params=params,
                         threads=threads) as s:
        s.warm_up()
        k_spp = spp // passes
        pass_means = np.empty((passes, s.height, s.width, 3))
        times = []
        for k in range(passes):
            pass_means[k], t = s.render_pass(k_spp, seed, k)
            times.append(t)
        threads_used = s.threads
    image, variance = _mean_and_variance(pass_means)
    meta = {
        "key": key, "scene": str(scene_path), "spp": spp, "passes": passes, "seed": int(seed),
        "variant": variant, "mitsuba_variant": mv, "mitsuba": _mitsuba_version(),
        "integrator": integrator, "params": {k: str(v) for k, v in (params or {}).items()},
        "wall_time": float(sum(times)), "pass_times": times, "threads": threads_used,
        "resolution": [int(image.shape[1]), int(image.shape[0])],
        "created": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "cache_version": CACHE_VERSION,
    }
    _write_reference(exr, image, variance, meta)
    return Reference(image=image, variance=variance, spp=spp, passes=passes, variant=variant,
                     mitsuba_variant=mv, wall_time=float(sum(times)), path=exr, seed=int(seed),
                     key=key, threads=threads_used, cache_hit=False, pass_times=tuple(times))


def stock_reference(entry, profile, params: dict):
    """A manifest entry's stock-Mitsuba reference at its profile's settings, as the runner's
    reference hook returns it: ``(image, variance, meta)`` (cached by :func:`render_reference`)."""
    ref_opts = entry.reference
    ref = render_reference(entry.file, spp=profile.reference_spp, passes=profile.reference_passes,
                           seed=0, variant=ref_opts.get("variant", "rgb"),
                           integrator=ref_opts.get("integrator"), params=params)
    meta = {"spp": int(ref.spp), "passes": int(ref.passes), "variant": ref.variant,
            "mitsuba_variant": ref.mitsuba_variant, "wall_time": float(ref.wall_time),
            "path": str(ref.path)}
    return ref.image, ref.variance, meta


def render_reference_equal_time(scene_path, *, seconds: float, spp_per_pass: int, seed: int = 0,
                                variant: str = "rgb", integrator: dict | None = None,
                                params: dict | None = None, threads: int | None = None,
                                min_passes: int = 2, max_passes: int | None = None) -> Reference:
    """Render stock Mitsuba for a wall-clock budget by accumulating seeded passes.

    After one warm-up render (kernel compilation, excluded), passes of ``spp_per_pass`` samples
    per pixel are rendered until their summed render time reaches ``seconds`` (the
    ``timeout`` property is ignored by LLVM variants). The returned ``wall_time`` therefore lies in
    ``[seconds, seconds + one pass)``, unless ``min_passes``/``max_passes`` bind. Not cached.

    Parameters
    ----------
    seconds : float
        Render-time budget (> 0).
    spp_per_pass : int
        Samples per pixel of each pass.
    min_passes : int, default 2
        At least this many passes (>= 2, for the variance) even if they exceed the budget.
    max_passes : int, optional
        Stop after this many passes even if time is left.
    Other parameters are as for :func:`render_reference`.

    Returns
    -------
    Reference
        ``spp = passes · spp_per_pass``, ``path = None``, ``pass_times`` per pass.
    """
    seconds, spp_per_pass = float(seconds), int(spp_per_pass)
    if not seconds > 0:
        raise ValueError(f"seconds must be > 0, got {seconds}")
    if spp_per_pass < 1:
        raise ValueError(f"spp_per_pass must be >= 1, got {spp_per_pass}")
    if min_passes < 2:
        raise ValueError(f"min_passes must be >= 2 to estimate the variance, got {min_passes}")
    if max_passes is not None and max_passes < min_passes:
        raise ValueError(f"max_passes ({max_passes}) must be >= min_passes ({min_passes})")
    scene_path = Path(scene_path)
    if not scene_path.is_file():
        raise SceneError(f"{scene_path}: scene file not found")
    integrator = _check_integrator(integrator)
    with _MitsubaSession(scene_path, variant=variant, integrator=integrator, params=params,
                         threads=threads) as s:
        s.warm_up()
        means, times = [], []
        while True:
            m, t = s.render_pass(spp_per_pass, seed, len(means))
            means.append(m)
            times.append(t)
            n = len(means)
            if max_passes is not None and n >= max_passes:
                break
            if n >= min_passes and sum(times) >= seconds:
                break
        mv, threads_used = s.variant_name, s.threads
    image, variance = _mean_and_variance(np.stack(means))
    return Reference(image=image, variance=variance, spp=len(means) * spp_per_pass,
                     passes=len(means), variant=variant, mitsuba_variant=mv,
                     wall_time=float(sum(times)), path=None, seed=int(seed), key="",
                     threads=threads_used, cache_hit=False, pass_times=tuple(times))


# ------------------------------------------------------------------------------------------------
# EXR store
# ------------------------------------------------------------------------------------------------

def _var_path(path: Path) -> Path:
    return path.with_name(path.name[: -len(".exr")] + ".var.exr")


def _meta_path(path: Path) -> Path:
    return path.with_name(path.name[: -len(".exr")] + ".json")


def _pixels_checksum(arr) -> str:
    """SHA-256 of an image as the float32 pixels an EXR of it holds."""
    return hashlib.sha256(np.ascontiguousarray(arr, dtype=np.float32).tobytes()).hexdigest()


def _write_reference(exr: Path, image, variance, meta):
    exr.parent.mkdir(parents=True, exist_ok=True)
    meta = {**meta, "image_sha256": _pixels_checksum(image),
            "variance_sha256": _pixels_checksum(variance)}
    _write_exr(_var_path(exr), variance)
    tmp = _meta_path(exr).with_suffix(f".{os.getpid()}.tmp")
    tmp.write_text(json.dumps(meta, indent=1, default=str))
    os.replace(tmp, _meta_path(exr))
    _write_exr(exr, image)  # last: its presence marks a complete entry


def load_reference(path) -> Reference:
    """Load a cached reference from its mean EXR ``path`` (plus ``.var.exr`` and ``.json``)."""
    path = Path(path)
    if path.suffix != ".exr":
        raise ValueError(f"{path}: a reference path must be the mean .exr file")
    meta_file = _meta_path(path)
    if not meta_file.is_file():
        raise ValueError(f"{path}: reference metadata {meta_file.name} not found")
    meta = json.loads(meta_file.read_text())
    image = read_exr(path)
    variance = read_exr(_var_path(path))
    if image.shape != variance.shape:
        raise ValueError(f"{path}: image {image.shape} and variance {variance.shape} differ in shape")
    for name, arr in (("image", image), ("variance", variance)):
        # Entries written before checksums existed have none: then only the EXR decoder checks.
        if meta.get(f"{name}_sha256") not in (None, _pixels_checksum(arr)):
            raise ValueError(f"{path}: the {name} fails its checksum (damaged)")
    return Reference(image=image, variance=variance, spp=int(meta["spp"]), passes=int(meta["passes"]),
                     variant=meta["variant"], mitsuba_variant=meta["mitsuba_variant"],
                     wall_time=float(meta["wall_time"]), path=path, seed=int(meta["seed"]),
                     key=meta["key"], threads=int(meta.get("threads", 0)), cache_hit=True,
                     pass_times=())


# ------------------------------------------------------------------------------------------------
# CLI
# ------------------------------------------------------------------------------------------------

def _parse_param(text: str) -> tuple[str, str]:
    if "=" not in text:
        raise argparse.ArgumentTypeError(f"--param expects NAME=VALUE, got {text!r}")
    k, v = text.split("=", 1)
    return k, v


def main(argv=None) -> int:
    """``python -m harness.references SCENE.xml --spp N``: render (or find) and print the cache path."""
    ap = argparse.ArgumentParser(prog="python -m harness.references", description=main.__doc__)
    ap.add_argument("scene", type=Path)
    ap.add_argument("--spp", type=int, required=True)
    ap.add_argument("--passes", type=int, default=8)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--variant", choices=_VARIANTS, default="rgb")
    ap.add_argument("--integrator", type=json.loads, default=None,
                    help='JSON integrator dict, e.g. \'{"type": "path", "max_depth": 2}\'')
    ap.add_argument("--param", type=_parse_param, action="append", default=[],
                    help="NAME=VALUE for the XML's $NAME (repeatable)")
    ap.add_argument("--cache-dir", type=Path, default=DEFAULT_CACHE_DIR)
    ap.add_argument("--threads", type=int, default=None)
    ap.add_argument("--overwrite", action="store_true")
    args = ap.parse_args(argv)
    try:
        ref = render_reference(args.scene, spp=args.spp, passes=args.passes, seed=args.seed,
                               variant=args.variant, integrator=args.integrator,
                               params=dict(args.param), cache_dir=args.cache_dir,
                               threads=args.threads, overwrite=args.overwrite)
    except (SceneError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(ref.path)
    print(f"# {ref.mitsuba_variant} spp={ref.spp} passes={ref.passes} "
          f"{'cache hit' if ref.cache_hit else f'rendered in {ref.wall_time:.2f} s'}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
