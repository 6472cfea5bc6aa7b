"""The compiled spectral path loop's driver: Python calls Embree and the kernels of
:mod:`transport.spectral.kernels` and :mod:`transport.spectral.media_kernels`, bounce by bounce.

It covers homogeneous media behind null boundaries (free flights under λ_0, medium vertices,
NEE segments through media: Python loops Embree's closest hits over the still-live segments),
and pdf ratios ``r_j`` over the carried wavelengths (dispersion, chromatic σt) where the method
has a compiled weight; a quadrature over techniques whose ``r`` is tracked over its nodes (CMIS
in dispersive scenes or chromatic media) stays on the numpy tracer (:func:`supports`). Both take
the same random numbers and give the same image to rounding.
"""
from __future__ import annotations

import numpy as np

from ..integrator import draw_seed, path_depth_bound
from ..rays import _MISS_T
from ..spectra import film_srgb
from .bsdf_kernels import block_spectra, pack_spectral_bsdfs
from .emitter_kernels import emission_table
from .kernels import k_spectral_bounce, k_spectral_shadow_add
from .media import MediumTopology
from .media_kernels import MAX_NULL_CROSSINGS, k_free_flight, k_shadow_add_media, k_shadow_setup, k_shadow_step
from .spectrum_kernels import SEGMENT_DIMS, film_table, k_film_srgb
from .stats import SpectralPathStats
from .view import tracks_pdf_ratios

__all__ = ["supports", "trace_spectral_compiled", "warm_up_compiled"]


def supports(view, strategy) -> bool:
    """The compiled loop covers this scene and method: where ``r`` is tracked, it is over the
    carried wavelengths (no quadrature) and the method has a compiled weight."""
    if tracks_pdf_ratios(view) and int(strategy.count) > 1:
        return strategy.weight_kernel is not None and not strategy.quadrature
    return True


def _film(S, lam, stats):
    """Linear sRGB (n, 3) of the accumulated ``S``; rows that are not finite count as invalid
    and give 0."""
    if S.shape[1] >= 32:
        bad = ~np.isfinite(S).all(axis=1)
        if bad.any():
            stats.invalid += int(bad.sum())
            S[bad] = 0.0
        return film_srgb(S, lam)
    out = np.empty((S.shape[0], 3))
    stats.invalid += k_film_srgb(S, lam, film_table(), out)
    return out


#: Paths traced together within a block: two states of 4096 paths at C = 4 (~1.3 MB) stay in a
#: core's cache (a 16384-path block's, ~5 MB, did not). Uniforms are keyed by the path, so the
#: grouping changes no number.
CHUNK_PATHS = 4096


def _state(n, C, Cr, lam):
    """A path state ``(lane, beta, r, eta, depth, d, p_prev, pdf_prev, delta_prev, W, lam, o, med)``."""
    return (np.zeros(n, np.int64), np.zeros((n, C)), np.zeros((n, Cr)), np.zeros(n), np.zeros(n, np.int64),
            np.zeros((n, 3)), np.zeros((n, 3)), np.zeros(n), np.zeros(n, np.bool_), np.zeros((n, C)), lam,
            np.zeros((n, 3)), np.full(n, -1, np.int64))


class _Chunk:
    """Buffers of one chunk of paths, reused chunk after chunk: two path states, the rays, the
    shadow rays, each path's scattering distance, the NEE segments through media ``R = (p, ng,
    q, nq, med0, o, d, rem, idx, T)`` (one row each where there are media) and the per-vertex
    scratch rows."""

    def __init__(self, n, C, Cr, lam, has_media):
        self.A, self.N = _state(n, C, Cr, lam), _state(n, C, Cr, lam)
        self.o32, self.d32, self.far = np.zeros((n, 3), np.float32), np.zeros((n, 3), np.float32), np.zeros(n, np.float32)
        self.sh = (np.zeros((n, 3), np.float32), np.zeros((n, 3), np.float32), np.zeros(n, np.float32),
                   np.zeros(n, np.int64), np.zeros((n, C)))
        nm = n if has_media else 1
        self.t_scatter = np.full(nm, -1.0)
        self.R = (np.zeros((nm, 3)), np.zeros((nm, 3)), np.zeros((nm, 3)), np.zeros((nm, 3)), np.zeros(nm, np.int64),
                  np.zeros((nm, 3)), np.zeros((nm, 3)), np.zeros(nm), np.zeros(nm, np.int64), np.zeros((nm, C)))
        self.scratch = tuple(np.zeros((1, C)) for _ in range(5)) + (np.zeros((1, SEGMENT_DIMS)),)


def _medium_tables(scene, view, lam):
    """``(MT, MED)`` of :mod:`transport.spectral.media_kernels`: the per-triangle medium topology
    (:class:`transport.spectral.media.MediumTopology`) and ``(σt, σs)`` of every medium at the block's
    wavelengths with its HG ``g``; one-entry placeholders without media."""
    C = lam.shape[1]
    if not view.media:
        z = np.zeros(1, np.int64)
        return (z, z, np.zeros(1, np.bool_)), (np.zeros((1, 1, C)), np.zeros((1, 1, C)), np.zeros(1))
    topo = scene.__dict__.get("_spectral_medium_topology")
    if topo is None:
        topo = scene.__dict__["_spectral_medium_topology"] = MediumTopology(scene, view)
    MT = topo.prim_interior, topo.prim_exterior, topo.prim_transition
    coeffs = [md.coefficients(lam) for md in view.media]
    MED = (np.ascontiguousarray(np.stack([c[0] for c in coeffs]), np.float64),
           np.ascontiguousarray(np.stack([c[1] for c in coeffs]), np.float64),
           np.array([md.g for md in view.media], np.float64))
    return MT, MED


def trace_spectral_compiled(scene, view, o, d, lam, plam, rng: np.random.Generator, *, weight, weight_kernel,
                            tmax=None, stats=None) -> np.ndarray:
    """:func:`transport.spectral.tracer.trace_spectral` (no nodes) with the compiled path loop;
    the same arguments, random numbers and result (linear sRGB (n, 3)) to rounding. Paths go
    through the loop in chunks of :data:`CHUNK_PATHS`."""
    integ = scene.integrator
    max_depth = path_depth_bound(integ.max_depth)
    n, C = lam.shape
    if max_depth == 0 or n == 0:
        return np.zeros((n, 3))
    track_r = tracks_pdf_ratios(view) and C > 1
    Cr = C if track_r else 1
    lam = np.ascontiguousarray(lam, np.float64)
    plam = np.ascontiguousarray(plam, np.float64)
    table = pack_spectral_bsdfs(view)
    has_media = bool(view.media)
    tabs = (table, block_spectra(table, lam), emission_table(view, lam), _medium_tables(scene, view, lam), has_media)
    seed = draw_seed(rng)
    W0 = weight(plam, np.ones((n, Cr)) if track_r else None)
    S = np.zeros((n, C))
    o32 = np.ascontiguousarray(o, np.float32)
    d = np.ascontiguousarray(d, np.float64)
    far = None if tmax is None else np.ascontiguousarray(
        np.broadcast_to(np.minimum(tmax, _MISS_T / 10), (n,)), np.float32)
    o = np.ascontiguousarray(o, np.float64)
    ch = _Chunk(min(n, CHUNK_PATHS), C, Cr, lam, has_media)
    cam_medium = scene.camera.medium if has_media else -1
    for a in range(0, n, CHUNK_PATHS):
        b = min(a + CHUNK_PATHS, n)
        A, k = ch.A, b - a
        A[0][:k] = np.arange(a, b)
        A[1][:k] = 1.0
        A[2][:k] = 1.0
        A[3][:k] = 1.0
        A[4][:k] = 0
        A[5][:k] = d[a:b]
        A[7][:k] = 1.0
        A[8][:k] = True
        A[9][:k] = W0[a:b]
        A[11][:k] = o[a:b]
        A[12][:k] = cam_medium
        ch.o32[:k] = o32[a:b]
        ch.d32[:k] = d[a:b]
        if far is not None:
            ch.far[:k] = far[a:b]
        _trace_chunk(scene, tabs, ch, k, None if far is None else ch.far[:k], seed, plam, S, max_depth, track_r,
                     weight_kernel, stats)
    return _film(S, lam, stats)


def _trace_chunk(scene, tabs, ch, m, far, seed, plam, S, max_depth, track_r, weight_kernel, stats):
    """The bounce loop of the ``m`` paths set up in ``ch.A``; their contributions go to ``S``.
    With media, each bounce's closest hits give the free flights' surface distances, and ``W``
    follows the free flights' ``r`` before the bounce adds emission with it (as the numpy tracer)."""
    integ = scene.integrator
    ks = scene.kernel_data
    tracer = scene.tracer
    table, SPEC, LE, (MT, MED), has_media = tabs
    A, N, o32, d32, sh = ch.A, ch.N, ch.o32, ch.d32, ch.sh
    fs, ps, fe, le, rf, u = ch.scratch
    segment = 1
    while m:
        if has_media:
            hit = tracer.intersect(o32[:m], d32[:m], far)
            prim, hu, hv = hit.prim, hit.u.astype(np.float32), hit.v.astype(np.float32)
            if k_free_flight(MED, m, A, hit.t, seed, segment, track_r, ch.t_scatter) and track_r:
                weight_kernel(plam, A[0], A[2], A[9], m)
        else:
            prim, hu, hv = tracer.intersect_raw(o32[:m], d32[:m], far)
        far = None
        stats.rays += m
        m, n_sh, n_bad = k_spectral_bounce(ks.G, ks.E, table.B, SPEC, LE, (MT, MED, ch.t_scatter, ch.R), m, prim, hu,
                                           hv, seed, segment, max_depth, integ.rr_depth, integ.hide_emitters, track_r,
                                           has_media, A, N, S, o32, d32, sh, fs, ps, fe, le, rf, u)
        segment += 1
        stats.invalid += n_bad
        if n_sh and has_media:
            _shadow_through_media(tracer, ks.G, table.B, MT, MED, ch.R, sh, n_sh, S, stats)
        elif n_sh:
            occ = tracer.occluded_raw(sh[0][:n_sh], sh[1][:n_sh], sh[2][:n_sh])
            k_spectral_shadow_add(S, n_sh, occ, sh[3], sh[4])
            stats.rays += n_sh
        if track_r and m:
            weight_kernel(plam, N[0], N[2], N[9], m)
        A, N = N, A
    ch.A, ch.N = A, N


def _shadow_through_media(tracer, G, B, MT, MED, R, sh, n_sh, S, stats):
    """Add the NEE contributions ``sh`` times their spectral transmittance through media and null
    boundaries: closest hits of the still-live segments, step after step (the numpy tracer's
    ``_shadow_transmittance``, at most :data:`MAX_NULL_CROSSINGS` steps)."""
    k_shadow_setup(R, n_sh)
    o, d, rem = R[5], R[6], R[7]
    live = n_sh
    for _ in range(MAX_NULL_CROSSINGS):
        if not live:
            break
        hit = tracer.intersect(o[:live], d[:live], rem[:live])
        stats.rays += live
        live = k_shadow_step(G[3], G[7], B[3], MT, MED, R, sh[3], live, hit.t, hit.prim)
    k_shadow_add_media(S, n_sh, live, R, sh[3], sh[4])


def warm_up_compiled(scene, view, strategy):
    """Build the scene's tables and compile (or load from numba's cache) the kernels with one
    path, once per process and method weight, before the block threads start."""
    done = scene.__dict__.setdefault("_spectral_compiled_warm", set())
    key = strategy.weight_kernel
    if key in done:
        return
    C = int(strategy.count) + (1 if strategy.quadrature else 0)
    lam = np.full((1, C), 550.0)
    o = np.zeros((1, 3))
    d = np.array([[0.0, 0.0, 1.0]])
    trace_spectral_compiled(scene, view, o, d, lam, np.full((1, C), 1.0 / 470.0), np.random.default_rng(0),
                            weight=strategy.weight, weight_kernel=strategy.weight_kernel, stats=SpectralPathStats())
    if strategy.weight_kernel is not None:
        z = np.zeros((1, C))
        strategy.weight_kernel(z, np.zeros(1, np.int64), z, z.copy(), 0)
    done.add(key)
