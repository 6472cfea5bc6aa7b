"""Wavefront path tracing equivalent to Mitsuba's ``path`` integrator (``src/integrators/path.cpp``).

Reusable pieces for every method that traces surface paths:

* :func:`camera_rays` — one jittered primary ray per pixel (``pos = pixel + U[0,1)²``, as the
  ``independent`` sampler with a box filter).
* :func:`shade_nee` — next-event estimation at a batch of surface points (power-heuristic MIS, or
  full weight), with shadow rays.
* :func:`sample_bsdf_world` — BSDF sampling at a batch of surface points, returning world directions.
* :func:`trace_paths` — the path loop from a batch of rays: emission with MIS, NEE on smooth BSDFs,
  BSDF sampling, Russian roulette exactly as Mitsuba (``depth >= rr_depth``,
  ``q = min(max(β)·η², 0.95)``), ``max_depth`` semantics (1: emitters seen directly, 2: direct light),
  and a hard bound of :data:`MAX_PATH_DEPTH` bounces even with roulette disabled.
  Paths can start mid-way (``depth0``, ``beta0``, previous-vertex MIS state) and can skip emission at
  their first hit, so path reuse can continue suffixes.
* :func:`render_pt_pass` — one pass of plain path tracing over the image, split into pixel blocks
  with independent random streams (``SeedSequence.spawn``) run by ``transport.parallel`` (forked
  workers or threads), so the image does not depend on the schedule.

All per-lane work is compiled (``transport.kernels_pt``, numba): per bounce, ``trace_paths`` makes
one closest-hit and one shadow-ray call to Embree and two kernel calls. The kernels draw their
uniforms from a counter-based per-lane stream (``transport.sampling_kernels.lane_key``/``uniform1``:
SplitMix64 indexed by (block seed, lane, bounce, dimension)); a block's seed comes from its
``SeedSequence``, a ``trace_paths`` call's from the caller's ``Generator``, so images stay
deterministic for a seed and independent of the schedule. The numpy implementation these kernels
replaced is kept as the test reference (tests/pt_reference.py, with the same generator in numpy).

Convention: ``wi`` at a vertex points towards the previous vertex (the viewer), ``wo`` towards the
next one; BSDFs work in the local shading frame (``transport.bsdfs``).
"""
from __future__ import annotations

import threading
import time
from dataclasses import dataclass

import numpy as np

from .kernels_pt import (k_bounce, k_camera_paths, k_camera_rays, k_eval_world, k_nee_batch, k_sample_world,
                         k_shadow_add, k_surface)
from .errors import SceneError
from .film import FilmSums, splat_samples
from .parallel import default_mode, run_blocks
from .rays import spawn_offset
from .sampling_kernels import lane_uniforms

_FAR_MAX = 1e36  # transport.rays caps far distances at embreex's miss value / 10

__all__ = ["camera_rays", "shade_nee", "sample_bsdf_world", "trace_paths", "render_pt_pass",
           "PathStats", "eval_bsdf_world", "warm_up", "draw_seed", "MAX_PATH_DEPTH",
           "path_depth_bound"]

#: Hard bound on the bounces of one path, whatever ``max_depth`` (-1 = unbounded) and ``rr_depth``
#: say. Mitsuba's loop is bounded too (its depth counter is a 32-bit integer); ours must stay below
#: 2^20, where the per-lane random stream's depth index wraps (``transport.sampling_kernels.lane_key``) and
#: a path with Russian roulette disabled could cycle forever. With roulette on (``rr_depth`` 5), a
#: path survives 2^16 bounces with probability below 0.95^65531, so normal renders never meet it.
MAX_PATH_DEPTH = 1 << 16


def path_depth_bound(max_depth: int) -> int:
    """The bounce limit actually used for a scene's ``max_depth``: -1 (unbounded) and values above
    :data:`MAX_PATH_DEPTH` become :data:`MAX_PATH_DEPTH`."""
    return MAX_PATH_DEPTH if max_depth < 0 else min(int(max_depth), MAX_PATH_DEPTH)


BLOCK_PIXELS = 16384  # paths per block: bounded memory, and two blocks in flight keep both cores busy


@dataclass
class PathStats:
    rays: int = 0
    invalid: int = 0  # samples whose weight was NaN/Inf and were dropped
    embree_seconds: float = 0.0  # wall time inside embreex calls (summed over blocks and workers)
    block_seconds: float = 0.0   # wall time of the blocks (summed over blocks and workers)
    cpu_seconds: float = 0.0     # CPU time of the threads that ran the blocks (summed)

    def add(self, other: "PathStats"):
        self.rays += other.rays
        self.invalid += other.invalid
        self.embree_seconds += other.embree_seconds
        self.block_seconds += other.block_seconds
        self.cpu_seconds += other.cpu_seconds


def draw_seed(rng: np.random.Generator) -> np.uint64:
    """One 64-bit stream seed for the path kernels' per-lane generator (``transport.kernels_pt``),
    drawn from ``rng``."""
    return rng.integers(0, 2 ** 64, dtype=np.uint64, endpoint=False)


def camera_rays(scene, pixel_index: np.ndarray, rng: np.random.Generator):
    """Jittered primary rays for flat pixel indices (row-major, row 0 at the top): ``(o, d, tmax)``
    of ``scene.camera.generate_rays(pixel % W + U, pixel // W + U)``, compiled."""
    r1 = rng.random(len(pixel_index))
    r2 = rng.random(len(pixel_index))
    return k_camera_rays(scene.camera, pixel_index, r1, r2)


def _group_by_bsdf(bsdf_ids: np.ndarray):
    """Yield ``(bsdf index, lane indices)`` for every BSDF present (one pass of argsort)."""
    if len(bsdf_ids) == 0:
        return
    first = bsdf_ids[0]
    if (bsdf_ids == first).all():  # one material in the batch: no sort, no gathers
        yield int(first), slice(None)
        return
    order = np.argsort(bsdf_ids, kind="stable")
    sorted_ids = bsdf_ids[order]
    cuts = np.flatnonzero(np.diff(sorted_ids)) + 1
    starts = np.concatenate([[0], cuts])
    ends = np.concatenate([cuts, [len(order)]])
    for a, b in zip(starts, ends):
        yield int(sorted_ids[a]), order[a:b]


def eval_bsdf_world(scene, bsdf_ids, ns, wi_world, wo_world, *, frame=None):
    """``f·|cos θo|`` and the BSDF-sampling pdf for world-space direction pairs, per lane BSDF
    (0 for BSDFs without a smooth component). ``frame`` (= ``build_frame(ns)``) is accepted for
    compatibility; the compiled kernel builds the same frame itself."""
    return k_eval_world(scene.kernel_data.B, bsdf_ids, ns, wi_world, wo_world)


def shade_nee(scene, p, ng, ns, bsdf_ids, wi_world, u_sel, u2, *, mis: bool = True, active=None, frame=None):
    """Next-event estimation at surface points.

    Returns ``(L, stats_rays)`` where ``L`` (n, 3) is the MIS-weighted (power heuristic, as Mitsuba)
    or, with ``mis=False``, full-weight direct radiance reflected towards ``wi_world``, visibility
    included. Lanes whose BSDF has no smooth component contribute 0 (Mitsuba does NEE only on
    ``Smooth`` BSDFs). Compiled (``transport.kernels_pt.k_nee_batch``) except for the shadow rays.
    """
    active = np.ones(len(p), bool) if active is None else active
    L, lanes, so, sd, sf, m = k_nee_batch(scene.kernel_data.E, scene.kernel_data.B, p, ng, ns, bsdf_ids, wi_world,
                                          u_sel, u2, mis, active)
    if m:
        occl = scene.tracer.occluded_raw(so[:m], sd[:m], sf[:m]) >= 0
        L[lanes[:m][occl]] = 0.0
    return L, int(m)


def sample_bsdf_world(scene, bsdf_ids, ns, wi_world, u1, u2, *, frame=None):
    """Sample every lane's BSDF. Returns ``(wo_world, weight (n,3), pdf, eta, delta, valid)``
    (compiled: ``transport.kernels_pt.k_sample_world``; ``frame`` as for :func:`eval_bsdf_world`)."""
    return k_sample_world(scene.kernel_data.B, bsdf_ids, ns, wi_world, u1, u2)


class _Workspace:
    """Buffers of one ``trace_paths`` call (capacity ``cap`` lanes), kept per thread and reused, so a
    block allocates (and page-faults) nothing but its result."""

    def __init__(self, cap: int):
        self.cap = cap
        f3 = lambda dtype=np.float64: np.empty((cap, 3), dtype)  # noqa: E731
        self.lane, self.eta, self.pdf_prev = np.empty(cap, np.int64), np.empty(cap), np.empty(cap)
        self.beta, self.p_prev, self.d = f3(), f3(), f3()
        self.delta_prev = np.empty(cap, bool)
        self.o32, self.d32, self.far = f3(np.float32), f3(np.float32), np.empty(cap, np.float32)
        self.so32, self.sd32, self.sfar = f3(np.float32), f3(np.float32), np.empty(cap, np.float32)
        self.slane, self.sc = np.empty(cap, np.int64), f3()


_WS = threading.local()
_WS_KEEP = 1 << 16       # keep workspaces up to this many lanes (a block is BLOCK_PIXELS)


def _workspace(n: int) -> _Workspace:
    ws = getattr(_WS, "ws", None)
    if ws is not None and ws.cap >= n:
        return ws
    ws = _Workspace(max(n, BLOCK_PIXELS))
    if ws.cap <= _WS_KEEP:
        _WS.ws = ws
    return ws


def trace_paths(scene, o, d_in, rng: np.random.Generator, *, beta0=None, depth0: int = 0,
                prev_p=None, prev_pdf=None, prev_delta=None, eta0=None,
                skip_first_emission: bool = False, max_depth: int | None = None,
                rr_depth: int | None = None, hide_emitters: bool | None = None,
                tmax=None, stats: PathStats | None = None, seed=None) -> np.ndarray:
    """Radiance carried back along rays ``(o, d)`` by Mitsuba's ``path`` algorithm.

    Parameters
    ----------
    o, d_in : ndarray (n, 3)
        Ray origins (already offset) and unit directions.
    beta0 : ndarray (n, 3), optional
        Throughput before the first ray (1 by default); RR uses it as Mitsuba does.
    depth0 : int
        Number of bounces already made before these rays (0 for camera rays).
    prev_p, prev_pdf, prev_delta : optional
        MIS state of the vertex the rays leave (BSDF pdf of ``d`` and whether it was a delta lobe);
        by default the rays are treated as camera rays (emission counted with weight 1).
    skip_first_emission : bool
        Do not count emission at the first hit (path reuse estimates direct light separately).
    seed : uint64, optional
        Stream of the kernels' per-lane generator; by default one number drawn from ``rng``
        (:func:`draw_seed`), which is then not needed otherwise.

    Returns
    -------
    L : ndarray (n, 3)
        Radiance estimate times ``beta0`` (so camera rays give the pixel estimate directly).

    Notes
    -----
    Per bounce, Python calls Embree (closest hits, then the NEE shadow rays) and two compiled
    kernels (``transport.kernels_pt``): ``k_bounce`` (emission with MIS, NEE, BSDF sampling,
    Russian roulette, compaction into the next rays) and ``k_shadow_add``. The kernels draw their
    uniforms themselves: dimensions 0–6 of ``(seed, lane, depth)`` (lane = the row of ``o``; NEE: 3,
    BSDF: 3, RR: 1, each only where used), so a path's numbers do not depend on the other paths.
    """
    integ = scene.integrator
    max_depth = integ.max_depth if max_depth is None else max_depth
    rr_depth = integ.rr_depth if rr_depth is None else rr_depth
    hide_emitters = integ.hide_emitters if hide_emitters is None else hide_emitters
    max_depth = path_depth_bound(max_depth)
    seed = draw_seed(rng) if seed is None else np.uint64(seed)
    stats = stats if stats is not None else PathStats()
    n = len(o)
    L = np.zeros((n, 3))
    if max_depth == 0 or n == 0:  # Mitsuba returns nothing at all for max_depth = 0
        return L
    ws = _workspace(n)
    lane, beta, eta, p_prev, pdf_prev, delta_prev = ws.lane, ws.beta, ws.eta, ws.p_prev, ws.pdf_prev, ws.delta_prev
    d, o32, d32 = ws.d, ws.o32, ws.d32
    lane[:n] = np.arange(n)                                      # output slot of each live path
    beta[:n] = 1.0 if beta0 is None else beta0
    eta[:n] = 1.0 if eta0 is None else eta0
    p_prev[:n] = 0.0 if prev_p is None else prev_p
    pdf_prev[:n] = 1.0 if prev_pdf is None else prev_pdf
    delta_prev[:n] = True if prev_delta is None else prev_delta
    d[:n] = d_in
    o32[:n] = o
    d32[:n] = d_in
    far = None
    if tmax is not None:
        far = ws.far[:n]
        far[:] = np.minimum(tmax, _FAR_MAX)
    return _path_loop(scene, ws, n, L, seed, depth0, max_depth, rr_depth, hide_emitters, skip_first_emission,
                      far, stats)


def _path_loop(scene, ws, n, L, seed, depth, max_depth, rr_depth, hide_emitters, skip_first_emission, far, stats):
    """``trace_paths``' loop over bounces on rays ``0..n-1`` already in the workspace ``ws``;
    radiance is added into ``L``, which is returned."""
    ks = scene.kernel_data
    tracer = scene.tracer
    t_embree = 0.0           # this call's time inside embreex (the tracer's own counter is shared by threads)
    clock = time.perf_counter
    lane, beta, eta, p_prev, pdf_prev, delta_prev = ws.lane, ws.beta, ws.eta, ws.p_prev, ws.pdf_prev, ws.delta_prev
    d, o32, d32 = ws.d, ws.o32, ws.d32
    so32, sd32, sfar, slane, sc = ws.so32, ws.sd32, ws.sfar, ws.slane, ws.sc     # shadow rays
    first = True
    m = n
    while m:
        t0 = clock()
        prim, hu, hv = tracer.intersect_raw(o32[:m], d32[:m], far)
        t_embree += clock() - t0
        far = None
        stats.rays += m
        if hide_emitters and depth == 0:
            t0 = clock()
            prim, hu, hv = skip_area_emitters(ks.G, tracer, d[:m], prim, hu, hv, stats)
            t_embree += clock() - t0
        count_emission = not (first and skip_first_emission) and not (hide_emitters and depth == 0)
        first = False
        m, n_sh, n_bad = k_bounce(ks.G, ks.E, ks.B, ks.X, m, prim, hu, hv, seed, depth + 1, rr_depth, count_emission,
                                  depth + 1 < max_depth, d, lane, beta, eta, p_prev, pdf_prev, delta_prev, L,
                                  o32, d32, so32, sd32, sfar, slane, sc)
        depth += 1
        stats.invalid += n_bad
        if n_sh:
            t0 = clock()
            occ = tracer.occluded_raw(so32[:n_sh], sd32[:n_sh], sfar[:n_sh])
            t_embree += clock() - t0
            k_shadow_add(L, n_sh, occ, slane, sc)
            stats.rays += n_sh
    stats.embree_seconds += t_embree
    return L


def skip_area_emitters(G, tracer, d, prim, hu, hv, stats, max_layers: int = 64):
    """``hide_emitters`` as Mitsuba 3's ``path`` and ``direct``: a camera ray (direction ``d``,
    float64) that hits an area emitter passes through it, and through any emitter behind it,
    continuing from the hit in the same direction with no far limit (``si.spawn_ray(ray.d)``), so
    the pixel shows what lies behind the lamp. Returns the new ``(prim, u, v)`` of every ray (the
    environment stays hidden because emission is not counted at depth 0)."""
    v0, e1, e2, fn, prim_em = G[0], G[1], G[2], G[3], G[8]
    copied = False
    for _ in range(max_layers):
        k = np.flatnonzero(prim >= 0)
        k = k[prim_em[prim[k]] >= 0]
        if not len(k):
            break
        if not copied:
            prim, hu, hv, copied = prim.copy(), hu.copy(), hv.copy(), True
        pr = prim[k]
        p = v0[pr] + e1[pr] * hu[k].astype(np.float64)[:, None] + e2[pr] * hv[k].astype(np.float64)[:, None]
        o = spawn_offset(p, fn[pr], d[k])
        prim[k], hu[k], hv[k] = tracer.intersect_raw(o.astype(np.float32), d[k].astype(np.float32))
        stats.rays += len(k)
    return prim, hu, hv


_WARM = threading.Event()


def warm_up(scene):
    """Build the scene's kernel tables and its Embree scene, and compile (or load from numba's disk
    cache) every kernel of this module with zero lanes, once per process: forked block workers then
    inherit compiled code instead of each compiling it."""
    ks = scene.kernel_data
    scene.emitter_set
    if _WARM.is_set():
        return
    ws = _Workspace(1)
    z = np.zeros(0)
    k_camera_rays(scene.camera, np.zeros(1, np.int64), np.zeros(1), np.zeros(1))
    k_camera_paths(scene.camera, 0, 0, 1, np.uint64(0), ws, _FAR_MAX)
    k_bounce(ks.G, ks.E, ks.B, ks.X, 0, np.zeros(0, np.int32), np.zeros(0, np.float32), np.zeros(0, np.float32),
             np.uint64(0), 1, 5, True, True, ws.d, ws.lane, ws.beta, ws.eta, ws.p_prev, ws.pdf_prev, ws.delta_prev,
             np.zeros((1, 3)), ws.o32, ws.d32, ws.so32, ws.sd32, ws.sfar, ws.slane, ws.sc)
    k_shadow_add(np.zeros((1, 3)), 0, np.zeros(0, np.int32), ws.slane, ws.sc)
    z3, zi = np.zeros((0, 3)), np.zeros(0, np.int32)
    eval_bsdf_world(scene, zi, z3, z3, z3)
    sample_bsdf_world(scene, zi, z3, z3, z, z3[:, :2])
    k_nee_batch(ks.E, ks.B, z3, z3, z3, zi, z3, z, z3[:, :2], True, np.zeros(0, bool))
    k_surface(ks.G, zi, z, z)
    _WARM.set()


def _render_block(scene, start, count, n_pix, seed_seq):
    """Trace one path per work item ``start .. start + count - 1``; item ``i`` belongs to pixel
    ``i % n_pix``. Returns ``(start, L, stats)`` (the items are implied, so nothing large is sent)."""
    t0, c0 = time.perf_counter(), time.thread_time()
    seed = seed_seq.generate_state(1, np.uint64)[0]   # the block's stream (sampling_kernels.lane_key)
    stats = PathStats()
    integ = scene.integrator
    L = np.zeros((count, 3))
    if integ.max_depth != 0 and count:
        # Camera rays straight into the workspace: uniforms 0 and 1 of depth 0 (bounces use depths >= 1).
        ws = _workspace(count)
        k_camera_paths(scene.camera, start, count, n_pix, seed, ws, _FAR_MAX)
        max_depth = path_depth_bound(integ.max_depth)
        _path_loop(scene, ws, count, L, seed, 0, max_depth, integ.rr_depth, integ.hide_emitters, False,
                   ws.far[:count], stats)
    stats.block_seconds = time.perf_counter() - t0
    stats.cpu_seconds = time.thread_time() - c0
    return start, L, stats


def render_pt_pass(scene, seed_seq: np.random.SeedSequence, spp: int = 1, *, workers: int | None = None,
                   mode: str | None = None, film_sums: bool = False):
    """One pass of plain path tracing: ``spp`` samples per pixel, the mean image ``(H, W, 3)``.

    The ``W·H·spp`` paths are cut into fixed blocks of work items, each with its own stream from
    ``seed_seq.spawn``, so the result does not depend on which worker renders which block
    (``transport.parallel``: threads or forked processes). A film with a gaussian or tent filter
    gets each pass's samples splatted as Mitsuba does (``transport.film``); the box filter is the
    plain per-pixel mean. With ``film_sums`` such a pass is returned as its
    :class:`transport.film.FilmSums` instead, for a render that develops ``Σ num / Σ den`` over all
    its passes (Mitsuba's estimator; the mean of per-pass ratios is biased). Scenes with
    participating media are refused: this tracer is surface-only.
    """
    if scene.media:
        name = scene.media[0].id.splitlines()[0].rstrip("[")      # unnamed media are keyed by their description
        raise SceneError(f"{scene.path}: method 'pt' does not render participating media (medium "
                         f"{name!r}); it is a surface path tracer: remove the medium, or use "
                         "a method with media (the spectral ones)")
    W, H = scene.camera.width, scene.camera.height
    n_pix = W * H
    n_items = n_pix * spp
    starts = list(range(0, n_items, BLOCK_PIXELS))
    children = seed_seq.spawn(len(starts))
    warm_up(scene)  # tables and compiled kernels exist before workers fork
    results = run_blocks(scene, _render_block,
                         [(a, min(BLOCK_PIXELS, n_items - a), n_pix, ss) for a, ss in zip(starts, children)],
                         workers=workers, mode=default_mode(prefer="threads") if mode is None else mode)
    stats = PathStats()
    if not scene.rfilter.is_box:
        num, den = np.zeros((n_pix, 3)), np.zeros(n_pix)
        for (start, L, st), ss in zip(results, children):
            # The in-pixel offsets the camera kernel drew (uniforms 0, 1 of depth 0 of each lane).
            seed = ss.generate_state(1, np.uint64)[0]
            jx, jy = lane_uniforms(seed, 0, len(L), 0, 0), lane_uniforms(seed, 0, len(L), 0, 1)
            pixels = np.arange(start, start + len(L)) % n_pix
            n_b, d_b = splat_samples(scene.rfilter, pixels, jx, jy, L, W, H)
            num += n_b
            den += d_b
            stats.add(st)
        sums = FilmSums(num.reshape(H, W, 3), den.reshape(H, W))
        return (sums if film_sums else sums.image()), stats
    img = np.zeros((3, n_pix))
    for start, L, st in results:
        p0, count = start % n_pix, len(L)
        if p0 + count <= n_pix:           # one sample per pixel of a contiguous range (the usual case)
            img[:, p0:p0 + count] += L.T
        else:
            pixels = np.arange(start, start + count) % n_pix
            for c in range(3):
                img[c] += np.bincount(pixels, weights=L[:, c], minlength=n_pix)
        stats.add(st)
    return (img.T / spp).reshape(H, W, 3), stats
