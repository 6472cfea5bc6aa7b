"""Compiled photon-plane gathering: exact ray/plane tests, in-plane visibility, the method's weight,
accumulation.

:func:`gather_planes_kernel` does for every plane what :func:`.gather.gather_planes` and a method's
numpy ``hit_factor`` do, without building per-hit arrays: for each image row the plane's exact
x-extent (:func:`_row_span`, the same float operations as ``gather._row_extents``), for each
candidate pixel the exact ray/plane test (the same operations as the numpy test, so the hit set is
identical), then the visibility (:mod:`.visibility_kernels`), the method's grey factor ``S`` (its
weight record, :mod:`.weights`) and the colour terms, added straight into the image.

**Threads.** A call handles the image rows ``r ≡ row_start (mod row_step)``; the caller runs
``row_step`` calls on the project's thread pool (``transport.parallel.run_threads``; the kernel
releases the GIL). Each pixel is written by one
thread only, planes in index order, so the image does not depend on the thread count or schedule.
"""
from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from ..jit import kernel
from ..parallel import default_workers, run_threads
from ..progressive import PassTimer
from .gather import _exact_test_constants, _raster_setup, _shadow_offsets
from .generate import PlaneSet
from .setup import UV, CameraView, PhotonPlaneSetup
from .visibility_kernels import (_envelope_buffers, _envelope_verdict, _plane_envelope, _scan_occluded,
                                 _uv_candidate_triangles, _uv_shadowed)
from .weights import (KernelLights, KernelMedium, KernelPlanes, weight_functions, weight_hit, weight_plane,
                      weight_scratch)

__all__ = ["KernelRaster", "KernelCamera", "gather_planes_kernel", "gather_planes_compiled",
           "COMPILED_MAX_TRIANGLES"]

_INV_FOUR_PI = 1.0 / (4.0 * np.pi)

# Above this many scene triangles the per-plane envelope (O(triangles) per plane) stops paying
# off against embreex shadow rays: the numpy path is used.
COMPILED_MAX_TRIANGLES = 4096


class KernelRaster(NamedTuple):
    """The planes that project into the image (``gather._raster_setup``)."""

    keep: np.ndarray        # (Q,) indices into the planes
    polx: np.ndarray        # (Q, 8) clipped, projected, compacted polygons
    poly: np.ndarray        # (Q, 8)
    row0: np.ndarray        # (Q,) first and last image row
    row1: np.ndarray        # (Q,)
    consts: np.ndarray      # (N, 10) Nrm, A, B, h of the exact test (gather._exact_test_constants)


class KernelCamera(NamedTuple):
    """One pass's camera rays and their ``τ`` limits (hits: ``near < τ < lim1``)."""

    o: np.ndarray           # (P, 3)
    d: np.ndarray           # (P, 3)
    near: np.ndarray        # (P,)
    lim1: np.ndarray        # (P,)
    width: int


@kernel(inline="always")
def _row_span(polx, poly, q, r):
    """x-extent of polygon ``q`` within the band ``[r, r + 1]`` (as ``gather._row_extents``)."""
    y0 = float(r)
    y1 = y0 + 1.0
    xmin = np.inf
    xmax = -np.inf
    for i in range(8):
        pyi = poly[q, i]
        if pyi >= y0 and pyi <= y1:
            xmin = min(xmin, polx[q, i])
            xmax = max(xmax, polx[q, i])
    for i in range(8):
        i2 = (i + 1) % 8
        xa, ya, xb, yb = polx[q, i], poly[q, i], polx[q, i2], poly[q, i2]
        dy = yb - ya
        if dy == 0:
            continue
        inv = 1.0 / dy
        lo_e = min(ya, yb)
        hi_e = max(ya, yb)
        if y0 >= lo_e and y0 <= hi_e:
            xc = xa + (y0 - ya) * (xb - xa) * inv
            xmin = min(xmin, xc)
            xmax = max(xmax, xc)
        if y1 >= lo_e and y1 <= hi_e:
            xc = xa + (y1 - ya) * (xb - xa) * inv
            xmin = min(xmin, xc)
            xmax = max(xmax, xc)
    return xmin, xmax


@kernel(inline="always")
def _chord_visible(tris, P, pl, aa, t_ph, shadow_eps, vis, segs, ex, eo, tx, to):
    """In-plane shadow test of a chord-plane hit (the rule of ``gather._occluded``); the plane's
    envelope is built on its first hit (``vis``: ready flag, segment count, pieces)."""
    off = min(P.shadow_off[pl, 0], max(0.5 * t_ph, P.shadow_off[pl, 1]))
    tmax = t_ph * (1.0 - shadow_eps) - off
    if tmax > 0 and tris.shape[0] > 0:
        if vis[0] == 0:
            nseg, K = _plane_envelope(tris, P.origin[pl], P.e0[pl], P.e1[pl], P.len1[pl], P.shadow_off[pl, 1],
                                      segs, ex, eo, tx, to)
            vis[0], vis[1], vis[2] = 1, nseg, K
        nseg, K = vis[1], vis[2]
        if nseg > 0:
            s_lo = t_ph - tmax
            v = _envelope_verdict(segs, ex, eo, K, aa, s_lo, t_ph) if K > 0 else 2
            if v == 1 or (v == 2 and _scan_occluded(segs, nseg, aa, s_lo, t_ph)):
                return False
    return True


@kernel(inline="always")
def _uv_visible(tris, P, pl, L, li, cam, pix, t_cam, aa, bb, t_ph, ray_eps, shadow_eps, vis, near_tris):
    """The shadow ray of ``Tracer.occluded_between`` from a ``UV``-plane hit to its light point; the
    plane's candidate triangles are found on its first hit (``vis``: ready flag, count)."""
    if vis[0] == 0:
        vis[1] = _uv_candidate_triangles(tris, P.origin[pl], P.e0[pl], P.e1[pl], P.omega_l[pl], t_ph, near_tris)
        vis[0] = 1
    nseg = vis[1]
    if nseg > 0:
        dx, dy_, dz = cam.d[pix, 0], cam.d[pix, 1], cam.d[pix, 2]
        phx = cam.o[pix, 0] + dx * t_cam
        phy = cam.o[pix, 1] + dy_ * t_cam
        phz = cam.o[pix, 2] + dz * t_cam
        qx = P.origin[pl, 0] + P.e0[pl, 0] * aa + P.e1[pl, 0] * bb - P.omega_l[pl, 0] * t_ph
        qy = P.origin[pl, 1] + P.e0[pl, 1] * aa + P.e1[pl, 1] * bb - P.omega_l[pl, 1] * t_ph
        qz = P.origin[pl, 2] + P.e0[pl, 2] * aa + P.e1[pl, 2] * bb - P.omega_l[pl, 2] * t_ph
        if _uv_shadowed(tris, near_tris, nseg, phx, phy, phz, qx, qy, qz, L.n[li, 0], L.n[li, 1], L.n[li, 2],
                        ray_eps, shadow_eps):
            return False
    return True


@kernel(inline="always")
def _add_colour(acc, pix, S, scale0, M, L, li, uv, t_ph, t_cam, olx, oly, olz, dx, dy_, dz):
    """Add a hit's ``L_e σ_s ρ T(t_cam) T(t)/P_len(t) · S / N`` to ``acc[pix]`` (one channel: the
    caller applies the colour) and return the sum over channels of what was added (one channel:
    the grey value)."""
    C = acc.shape[1]
    scale = S * scale0
    if M.isotropic:
        scale *= _INV_FOUR_PI
    else:
        g = M.g
        cth = -(olx * dx + oly * dy_ + olz * dz)
        dd = 1.0 + g * g - 2.0 * g * cth
        scale *= _INV_FOUR_PI * (1.0 - g * g) / (dd * math.sqrt(dd))
    s_ref = M.sigma_bar
    if uv:      # the translation distance is sampled with rate σ_uv (density, not probability)
        scale = scale / M.sigma_uv
        s_ref = M.sigma_uv
    added = 0.0
    if M.grey:
        st = M.sigma_t[0]
        scale *= math.exp(-(st - s_ref) * t_ph - st * t_cam)
        if C == 1:
            acc[pix, 0] += scale
            added = scale
        else:
            for ch in range(3):
                v = scale * L.colw[li, ch]
                acc[pix, ch] += v
                added += v
    else:
        for ch in range(3):
            v = L.colw[li, ch] * math.exp(-(M.sigma_t[ch] - s_ref) * t_ph - M.sigma_t[ch] * t_cam) * scale
            acc[pix, ch] += v
            added += v
    return added


@kernel(inline="always")
def _gather_plane(spec, scratch, q, R, P, cam, tris, L, M, scale0, shadow_eps, ray_eps, acc, plane_sum,
                  row_start, row_step, bufs, vis, near_tris, cnt):
    """Gather plane ``R.keep[q]`` over this call's image rows into ``acc`` and its contribution into
    ``plane_sum``; ``cnt`` (3,) gets the candidates, hits (before visibility) and visible hits."""
    r_first = R.row0[q] + ((row_start - R.row0[q]) % row_step)
    if r_first > R.row1[q]:
        return
    segs, ex, eo, tx, to = bufs
    W = cam.width
    pl = R.keep[q]
    c = R.consts
    Nx, Ny, Nz = c[pl, 0], c[pl, 1], c[pl, 2]
    Ax, Ay, Az = c[pl, 3], c[pl, 4], c[pl, 5]
    Bx, By, Bz = c[pl, 6], c[pl, 7], c[pl, 8]
    hh = c[pl, 9]
    L1 = P.len1[pl]
    L0 = P.len0[pl]
    li = P.light[pl]
    olx, oly, olz = P.omega_l[pl, 0], P.omega_l[pl, 1], P.omega_l[pl, 2]
    uv = P.is_uv[pl]
    vis[0] = 0
    weight_plane(spec, scratch, P.alpha_u[pl], li, L)
    for r in range(r_first, R.row1[q] + 1, row_step):
        xmin, xmax = _row_span(R.polx, R.poly, q, r)
        if not (xmax >= 0 and xmin < W and xmin <= xmax):
            continue
        c0 = int(min(max(math.floor(xmin), 0.0), W - 1.0))
        c1 = int(min(max(math.floor(xmax), 0.0), W - 1.0))
        cnt[0] += c1 - c0 + 1
        for col in range(c0, c1 + 1):
            pix = r * W + col
            # ----- exact ray/plane test (the float operations of gather.gather_planes) -----
            dx, dy_, dz = cam.d[pix, 0], cam.d[pix, 1], cam.d[pix, 2]
            dn = dx * Nx
            dn += dy_ * Ny
            dn += dz * Nz
            aa = dx * Ax
            aa += dy_ * Ay
            aa += dz * Az
            bb = dx * Bx
            bb += dy_ * By
            bb += dz * Bz
            if dn == 0:
                continue
            inv = 1.0 / dn
            aa *= inv
            bb *= inv
            tau = hh * inv
            if not (aa >= 0 and aa <= 1 and bb >= 0 and bb <= 1 and tau > cam.near[pix] and tau < cam.lim1[pix]):
                continue
            cnt[1] += 1
            t_cam = tau - cam.near[pix]
            # ----- visibility -----
            if uv:
                t_ph = P.t_uv[pl]
                if not _uv_visible(tris, P, pl, L, li, cam, pix, t_cam, aa, bb, t_ph, ray_eps, shadow_eps, vis,
                                   near_tris):
                    continue
            else:
                t_ph = bb * L1
                if not _chord_visible(tris, P, pl, aa, t_ph, shadow_eps, vis, segs, ex, eo, tx, to):
                    continue
            cnt[2] += 1
            # ----- the method's weight S, then the colour terms -----
            J = abs(dn) / (L0 * L1)
            cx = oly * dz - olz * dy_
            cy = olz * dx - olx * dz
            cz = olx * dy_ - oly * dx
            S = weight_hit(spec, scratch, P, pl, L, li, M, uv, aa, t_ph, dx, dy_, dz, J, L0, cx, cy, cz)
            plane_sum[pl] += _add_colour(acc, pix, S, scale0, M, L, li, uv, t_ph, t_cam, olx, oly, olz, dx, dy_, dz)


@kernel
def gather_planes_kernel(spec, R, P, cam, tris, L, M, scale0, shadow_eps, ray_eps, acc, plane_sum, row_start,
                         row_step, stats):
    """Gather the planes ``R.keep`` into ``acc`` (P, C) with the weight record ``spec``; each plane's
    contribution (summed over its hits and channels; ``C = 1``: grey) is added to ``plane_sum`` (N,).

    ``R``: :class:`KernelRaster`; ``P``: :class:`~.weights.KernelPlanes`; ``cam``:
    :class:`KernelCamera`; ``tris`` (T, 3, 3) the scene's triangles; ``L``, ``M``: the lights and
    medium records of :mod:`.weights`. ``C = 1``: grey medium and one light, the colour
    ``L.colw[0]`` is applied by the caller. ``scale0 = N_lights / N_planes``. ``stats`` (3,) int64
    gets candidates, hits (before visibility) and visible hits added."""
    n_tri = tris.shape[0]
    bufs = _envelope_buffers(n_tri)
    near_tris = np.empty(max(n_tri, 1), np.int64)
    vis = np.zeros(3, np.int64)
    cnt = np.zeros(3, np.int64)
    scratch = weight_scratch(spec)
    for q in range(R.keep.shape[0]):
        _gather_plane(spec, scratch, q, R, P, cam, tris, L, M, scale0, shadow_eps, ray_eps, acc, plane_sum,
                      row_start, row_step, bufs, vis, near_tris, cnt)
    stats[0] += cnt[0]
    stats[1] += cnt[1]
    stats[2] += cnt[2]


def kernel_records(planes: PlaneSet, setup: PhotonPlaneSetup, view: CameraView):
    """The packed records of :func:`gather_planes_kernel` for one pass: raster, planes, camera,
    triangles, lights, medium."""
    c = np.ascontiguousarray
    med, lights = setup.medium, setup.lights
    consts = _exact_test_constants(planes, view)
    idx, px, py, r0, nrows = _raster_setup(planes, view)
    R = KernelRaster(c(idx, np.int64), c(px, np.float64), c(py, np.float64), c(r0, np.int64),
                     c(r0 + nrows - 1, np.int64), c(consts))
    P = KernelPlanes(c(planes.origin, np.float64), c(planes.e0, np.float64), c(planes.e1, np.float64),
                     c(planes.omega_l, np.float64), c(planes.len0, np.float64), c(planes.len1, np.float64),
                     c(planes.light, np.int64), c(planes.alpha_u, np.float64), c(planes.kind == UV),
                     c(planes.t_uv, np.float64), c(_shadow_offsets(planes, lights)))
    cam = KernelCamera(c(view.o, np.float64), c(view.d, np.float64), c(view.near, np.float64),
                       c(view.near + view.tfar, np.float64), int(view.width))
    tris = c(setup.triangles if setup.triangles is not None else np.zeros((0, 3, 3)), np.float64)
    L = KernelLights(c(lights.origin, np.float64), c(lights.u, np.float64), c(lights.v, np.float64),
                     c(lights.n, np.float64), c(lights.ul, np.float64), c(lights.vl, np.float64),
                     c(lights.w, np.float64), c(lights.sin, np.float64), c(lights.cot, np.float64),
                     c(lights.radiance * med.sigma_s[None, :], np.float64))
    M = KernelMedium(c(med.sigma_t, np.float64), float(med.sigma_bar), float(med.sigma_uv), float(med.g),
                     bool(np.all(med.sigma_t == med.sigma_t[0])), bool(med.phase == "isotropic" or med.g == 0.0))
    return R, P, cam, tris, L, M


def gather_planes_compiled(planes: PlaneSet, setup: PhotonPlaneSetup, view: CameraView, weight,
                           n_total: float, *, timer: PassTimer | None = None, counters: dict | None = None,
                           threads: int | None = None, plane_sums: list | None = None) -> np.ndarray:
    """Gather planes with the compiled kernel and the weight record ``weight``: the flat image
    ``(H·W, 3)``.

    The same hits as :func:`.gather.gather_planes` (rasterised candidates, the exact float64 test)
    and the same weights as the methods' ``hit_factor``; visibility of chord-plane hits from the
    in-plane lower envelope of ``setup.triangles``, of ``UV``-plane hits (weights with
    ``handles_uv`` only) from float64 shadow rays against the triangles near the plane's prism.
    ``threads`` (default: the cores) each take every ``threads``-th image row, so the image does
    not depend on it. ``n_total``: planes of the whole pass. Counters: ``planes``, ``candidates``,
    ``plane_hits`` (before visibility), ``visible_hits``; phases "raster" (set-up) and "gather".
    ``plane_sums``: if given, each plane's contribution to the image (summed over pixels and
    channels, (N,)) is appended to it (:mod:`.tail`)."""
    from ..rays import RAY_EPSILON, SHADOW_EPSILON

    timer = timer if timer is not None else PassTimer()
    counters = counters if counters is not None else {}
    if not weight_functions(weight).handles_uv and bool(np.any(planes.kind == UV)):
        raise ValueError(f"the compiled weight {type(weight).__name__} does not weight UV planes")
    med, lights = setup.medium, setup.lights
    W, H = view.width, view.height
    grey = bool(np.all(med.sigma_t == med.sigma_t[0]))
    scalar = grey and len(lights) == 1       # one colour for every hit: accumulate one channel
    acc = np.zeros((W * H, 1 if scalar else 3))
    colw = np.ascontiguousarray(lights.radiance * med.sigma_s[None, :], np.float64)
    counters["planes"] = counters.get("planes", 0) + len(planes)
    if len(planes):
        with timer("raster"):
            R, P, cam, tris, L, M = kernel_records(planes, setup, view)
        args = (weight, R, P, cam, tris, L, M, float(len(lights)) / float(n_total), float(SHADOW_EPSILON),
                float(RAY_EPSILON), acc)
        G = max(1, min(int(threads or default_workers()), H))
        stats = np.zeros((G, 3), np.int64)
        per_plane = np.zeros((G, len(planes)))      # one row per thread: no two threads add to one cell
        with timer("gather"):
            run_threads(gather_planes_kernel, [(*args, per_plane[t], t, G, stats[t]) for t in range(G)], G)
        if plane_sums is not None:
            plane_sums.append(per_plane.sum(axis=0) * (colw[0].sum() if scalar else 1.0))
        tot = stats.sum(axis=0)
        for key, v in zip(("candidates", "plane_hits", "visible_hits"), tot):
            counters[key] = counters.get(key, 0) + int(v)
    elif plane_sums is not None:
        plane_sums.append(np.zeros(0))
    if scalar:
        return acc * colw[0][None, :]
    return acc
