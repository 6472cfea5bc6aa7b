"""Wavefront path tracing equivalent to Mitsuba's ``path`` integrator (``src/integrators/path.cpp``).

Reusable pieces for every method that traces surface paths:

* :func:`camera_rays` — one jittered primary ray per pixel (``pos = pixel + U[0,1)²``, as the
  ``independent`` sampler with a box filter).
* :func:`shade_nee` — next-event estimation at a batch of surface points (power-heuristic MIS, or
  full weight), with shadow rays.
* :func:`sample_bsdf_world` — BSDF sampling at a batch of surface points, returning world directions.
* :func:`trace_paths` — the path loop from a batch of rays: emission with MIS, NEE on smooth BSDFs,
  BSDF sampling, Russian roulette exactly as Mitsuba (``depth >= rr_depth``,
  ``q = min(max(β)·η², 0.95)``), ``max_depth`` semantics (1: emitters seen directly, 2: direct light).
  Paths can start mid-way (``depth0``, ``beta0``, previous-vertex MIS state) and can skip emission at
  their first hit, so path reuse can continue suffixes.
* :func:`render_pt_pass` — one pass of plain path tracing over the image, split into pixel blocks
  with independent random streams (``SeedSequence.spawn``) on a thread pool, so the image does not
  depend on the thread schedule.

Convention: ``wi`` at a vertex points towards the previous vertex (the viewer), ``wo`` towards the
next one; BSDFs work in the local shading frame (``transport.bsdfs``).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .parallel import run_blocks
from .rays import spawn_offset
from .sampling import build_frame, dot, max3, power_heuristic, to_local, to_world

__all__ = ["camera_rays", "shade_nee", "sample_bsdf_world", "trace_paths", "render_pt_pass",
           "PathStats", "eval_bsdf_world"]

BLOCK_PIXELS = 16384  # paths per block: bounded memory, and two blocks in flight keep both cores busy


@dataclass
class PathStats:
    rays: int = 0
    invalid: int = 0  # samples whose weight was NaN/Inf and were dropped

    def add(self, other: "PathStats"):
        self.rays += other.rays
        self.invalid += other.invalid


def camera_rays(scene, pixel_index: np.ndarray, rng: np.random.Generator):
    """Jittered primary rays for flat pixel indices (row-major, row 0 at the top)."""
    W = scene.camera.width
    px = (pixel_index % W) + rng.random(len(pixel_index))
    py = (pixel_index // W) + rng.random(len(pixel_index))
    return scene.camera.generate_rays(px, py)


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
    """``f·|cos θo|`` and the BSDF-sampling pdf for world-space direction pairs, per lane BSDF.
    ``frame`` = ``build_frame(ns)`` when the caller has it already."""
    f = np.zeros((len(bsdf_ids), 3))
    pdf = np.zeros(len(bsdf_ids))
    s, t = build_frame(ns) if frame is None else frame
    wi = to_local(wi_world, s, t, ns)
    wo = to_local(wo_world, s, t, ns)
    for b, lanes in _group_by_bsdf(bsdf_ids):
        bsdf = scene.bsdfs[b]
        if not bsdf.has_smooth:
            continue
        f[lanes] = bsdf.eval(wi[lanes], wo[lanes])
        pdf[lanes] = bsdf.pdf(wi[lanes], wo[lanes])
    return f, pdf


def shade_nee(scene, p, ng, ns, bsdf_ids, wi_world, u_sel, u2, *, mis: bool = True, active=None, frame=None):
    """Next-event estimation at surface points.

    Returns ``(L, stats_rays)`` where ``L`` (n, 3) is the MIS-weighted (power heuristic, as Mitsuba)
    or, with ``mis=False``, full-weight direct radiance reflected towards ``wi_world``, visibility
    included. Lanes whose BSDF has no smooth component contribute 0 (Mitsuba does NEE only on
    ``Smooth`` BSDFs).
    """
    n = len(p)
    L = np.zeros((n, 3))
    es = scene.emitter_set
    if n == 0 or len(es) == 0:
        return L, 0
    smooth = np.array([b.has_smooth for b in scene.bsdfs])[bsdf_ids]
    if active is not None:
        smooth &= active
    if smooth.all():  # the common case: no gathers
        idx = slice(None)
    else:
        idx = np.flatnonzero(smooth)
        if len(idx) == 0:
            return L, 0
        p, ng, ns, bsdf_ids, wi_world, u_sel, u2 = (p[idx], ng[idx], ns[idx], bsdf_ids[idx], wi_world[idx],
                                                     u_sel[idx], u2[idx])
        frame = None if frame is None else (frame[0][idx], frame[1][idx])
    ds = es.sample(p, u_sel, u2)
    f, pdf_b = eval_bsdf_world(scene, bsdf_ids, ns, wi_world, ds.wi, frame=frame)
    contrib = f * ds.weight
    live = (contrib[:, 0] != 0) | (contrib[:, 1] != 0) | (contrib[:, 2] != 0)
    if mis:
        w = np.where(ds.delta, 1.0, power_heuristic(ds.pdf, pdf_b))
        contrib *= w[:, None]
    # Shadow rays only where something would be added.
    live_idx = np.flatnonzero(live)
    if len(live_idx):
        pl, ngl, wil, dl = p[live_idx], ng[live_idx], ds.wi[live_idx], ds.dist[live_idx]
        o = spawn_offset(pl, ngl, wil)
        finite = np.isfinite(dl)
        occl = np.zeros(len(live_idx), bool)
        if finite.any():
            q = ds.q[live_idx][finite]
            nq = ds.nq[live_idx][finite]
            has_n = (nq[:, 0] != 0) | (nq[:, 1] != 0) | (nq[:, 2] != 0)
            q = np.where(has_n[:, None], spawn_offset(q, np.where(has_n[:, None], nq, 1.0), -wil[finite]), q)
            occl[finite] = scene.tracer.occluded_between(pl[finite], ngl[finite], q, None)
        if (~finite).any():
            occl[~finite] = scene.tracer.occluded(o[~finite], wil[~finite], np.inf)
        contrib[live_idx[occl]] = 0.0
    L[idx] = contrib
    return L, len(live_idx)


def sample_bsdf_world(scene, bsdf_ids, ns, wi_world, u1, u2, *, frame=None):
    """Sample every lane's BSDF. Returns ``(wo_world, weight (n,3), pdf, eta, delta, valid)``."""
    n = len(bsdf_ids)
    wo_w = np.zeros((n, 3))
    weight = np.zeros((n, 3))
    pdf = np.zeros(n)
    eta = np.ones(n)
    delta = np.zeros(n, bool)
    valid = np.zeros(n, bool)
    s, t = build_frame(ns) if frame is None else frame
    wi = to_local(wi_world, s, t, ns)
    for b, lanes in _group_by_bsdf(bsdf_ids):
        bs = scene.bsdfs[b].sample(wi[lanes], u1[lanes], u2[lanes])
        wo_w[lanes] = to_world(bs.wo, s[lanes], t[lanes], ns[lanes])
        weight[lanes] = np.where(bs.valid[:, None], bs.weight, 0.0)
        pdf[lanes] = bs.pdf
        eta[lanes] = bs.eta
        delta[lanes] = bs.delta
        valid[lanes] = bs.valid
    return wo_w, weight, pdf, eta, delta, valid


def trace_paths(scene, o, d, rng: np.random.Generator, *, beta0=None, depth0: int = 0,
                prev_p=None, prev_pdf=None, prev_delta=None, eta0=None,
                skip_first_emission: bool = False, max_depth: int | None = None,
                rr_depth: int | None = None, hide_emitters: bool | None = None,
                tmax=None, stats: PathStats | None = None) -> np.ndarray:
    """Radiance carried back along rays ``(o, d)`` by Mitsuba's ``path`` algorithm.

    Parameters
    ----------
    o, d : ndarray (n, 3)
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

    Returns
    -------
    L : ndarray (n, 3)
        Radiance estimate times ``beta0`` (so camera rays give the pixel estimate directly).
    """
    integ = scene.integrator
    max_depth = integ.max_depth if max_depth is None else max_depth
    rr_depth = integ.rr_depth if rr_depth is None else rr_depth
    hide_emitters = integ.hide_emitters if hide_emitters is None else hide_emitters
    if max_depth < 0:
        max_depth = np.iinfo(np.int32).max
    stats = stats if stats is not None else PathStats()
    n = len(o)
    L = np.zeros((n, 3))
    if max_depth == 0:  # Mitsuba returns nothing at all for max_depth = 0
        return L
    lane = np.arange(n)                                          # output slot of each live path
    beta = np.ones((n, 3)) if beta0 is None else np.array(beta0, np.float64)
    eta = np.ones(n) if eta0 is None else np.array(eta0, np.float64)
    p_prev = np.zeros((n, 3)) if prev_p is None else np.array(prev_p, np.float64)
    pdf_prev = np.ones(n) if prev_pdf is None else np.array(prev_pdf, np.float64)
    delta_prev = np.ones(n, bool) if prev_delta is None else np.array(prev_delta, bool)
    o = np.asarray(o, np.float64)
    d = np.asarray(d, np.float64)
    ray_tmax = tmax
    es = scene.emitter_set
    smooth_of = np.array([b.has_smooth for b in scene.bsdfs]) if scene.bsdfs else np.zeros(0, bool)
    depth = depth0
    first = True
    while len(lane):
        hit = scene.tracer.intersect(o, d, ray_tmax)
        stats.rays += len(lane)
        ray_tmax = None
        si = scene.surface_interaction(hit, o, d)
        count_emission = not (first and skip_first_emission) and not (hide_emitters and depth == 0)

        # ----- Emission from the hit (MIS against the NEE that the previous vertex did) -----
        if count_emission:
            on_em = si.valid & (si.emitter >= 0)
            if on_em.any():
                k = np.flatnonzero(on_em)
                Le = es.eval_area(si.prim[k], -d[k], si.ns[k])
                pdf_em = np.where(delta_prev[k], 0.0, es.pdf_area(si.prim[k], p_prev[k], si.p[k], si.ng[k]))
                w = power_heuristic(pdf_prev[k], pdf_em)
                L[lane[k]] += beta[k] * Le * w[:, None]
            if es.environment >= 0:
                miss = ~si.valid
                if miss.any():
                    k = np.flatnonzero(miss)
                    pdf_em = np.where(delta_prev[k], 0.0, es.pdf_environment(len(k)))
                    w = power_heuristic(pdf_prev[k], pdf_em)
                    L[lane[k]] += beta[k] * es.eval_environment(d[k]) * w[:, None]
        first = False

        # ----- Continue only where one more vertex is allowed -----
        alive = si.valid & (depth + 1 < max_depth)
        if not alive.any():
            break
        k = np.flatnonzero(alive)
        lane, beta, eta = lane[k], beta[k], eta[k]
        p, ng, ns, bsdf_ids = si.p[k], si.ng[k], si.ns[k], si.bsdf[k]
        wi_w = -d[k]
        u = rng.random((len(k), 7))

        # ----- Emitter sampling -----
        frame = build_frame(ns)
        L_nee, n_shadow = shade_nee(scene, p, ng, ns, bsdf_ids, wi_w, u[:, 0], u[:, 1:3], frame=frame)
        stats.rays += n_shadow
        L[lane] += beta * L_nee

        # ----- BSDF sampling -----
        wo_w, weight, pdf, bs_eta, bs_delta, valid = sample_bsdf_world(
            scene, bsdf_ids, ns, wi_w, u[:, 3], u[:, 4:6], frame=frame)
        beta = beta * weight
        eta = eta * bs_eta
        depth += 1

        # ----- Russian roulette (Mitsuba: after depth += 1, active when depth >= rr_depth) -----
        beta_max = max3(beta)
        if depth >= rr_depth:
            q = np.minimum(beta_max * eta * eta, 0.95)
            survive = u[:, 6] < q
            beta = np.where(survive[:, None], beta / np.where(q > 0, q, 1.0)[:, None], 0.0)
        else:
            survive = np.ones(len(lane), bool)
        keep = valid & survive & (beta_max > 0)
        bad = ~np.isfinite(beta[:, 0] + beta[:, 1] + beta[:, 2])
        if bad.any():
            stats.invalid += int(bad.sum())
            keep &= ~bad
        k = np.flatnonzero(keep)
        lane, beta, eta = lane[k], beta[k], eta[k]
        d = wo_w[k]
        o = spawn_offset(p[k], ng[k], d)
        p_prev, pdf_prev, delta_prev = p[k], pdf[k], bs_delta[k]
    return L


def _render_block(scene, items, n_pix, seed_seq):
    """Trace one path per work item; item ``i`` belongs to pixel ``i % n_pix``."""
    rng = np.random.default_rng(seed_seq)
    stats = PathStats()
    pixels = items % n_pix
    o, d, tmax = camera_rays(scene, pixels, rng)
    L = trace_paths(scene, o, d, rng, tmax=tmax, stats=stats)
    return pixels, L, stats


def render_pt_pass(scene, seed_seq: np.random.SeedSequence, spp: int = 1, *, workers: int | None = None,
                   mode: str | None = None):
    """One pass of plain path tracing: ``spp`` samples per pixel, the mean image ``(H, W, 3)``.

    The ``W·H·spp`` paths are cut into fixed blocks of work items, each with its own stream from
    ``seed_seq.spawn``, so the result does not depend on which worker renders which block
    (``transport.parallel``: threads or forked processes).
    """
    W, H = scene.camera.width, scene.camera.height
    n_pix = W * H
    n_items = n_pix * spp
    starts = list(range(0, n_items, BLOCK_PIXELS))
    children = seed_seq.spawn(len(starts))
    scene.emitter_set
    results = run_blocks(scene, _render_block,
                         [(np.arange(a, min(a + BLOCK_PIXELS, n_items)), n_pix, ss)
                          for a, ss in zip(starts, children)], workers=workers, mode=mode)
    img = np.zeros((3, n_pix))
    stats = PathStats()
    for pixels, L, st in results:
        for c in range(3):
            img[c] += np.bincount(pixels, weights=L[:, c], minlength=n_pix)
        stats.add(st)
    return (img.T / spp).reshape(H, W, 3), stats
