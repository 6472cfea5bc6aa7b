"""Gathering photon planes in numpy: every plane intersection along every camera ray up to its first
surface, with its visibility from the light.

Planes are rasterised into the (pinhole) image: each plane is clipped to the near plane,
projected, and for every image row its exact x-extent gives the candidate pixels; each candidate is
then tested exactly against that pixel's jittered ray (float64). Work is chunked so memory stays
bounded. Visibility between the point on the camera ray and the point on the light chord uses the
scene's embreex tracer. This gatherer is the reference of the compiled one (:mod:`.gather_kernel`)
and the path of strategies without a compiled weight and of scenes with many triangles.
"""
from __future__ import annotations

import numpy as np

from ..progressive import PassTimer
from .geometry import _dot
from .setup import UV, CameraView, LightArrays
from .generate import PlaneSet

__all__ = ["PlaneHits", "gather_planes"]


class PlaneHits:
    """The visible plane intersections of one gather chunk (m hits).

    Stored: ``plane`` (index into ``planes``), ``pixel``, ``omega_e`` (camera ray direction),
    ``t_cam`` (distance from the ray origin), ``t_ph`` (photon-side distance from the light point),
    ``p_hit``, the plane coordinates ``a``, ``b`` and ``dn = ω_e·(e0 × e1)``. Derived on first
    use (so strategies pay only for what they read): ``kind``, ``light``, ``omega_l``, ``len0``
    (``‖e‖``; ``u_l`` for UV), ``J = |dn| / (len0·len1)`` (``|(ê0 × ê1)·ω_e|``; UV: ``|n·ω_e|``)
    and ``p_light`` (the point on the light).
    """

    def __init__(self, *, planes, plane, pixel, omega_e, t_cam, t_ph, p_hit, a, b, dn):
        self.planes = planes
        self.plane, self.pixel, self.omega_e = plane, pixel, omega_e
        self.t_cam, self.t_ph, self.p_hit = t_cam, t_ph, p_hit
        self.a, self.b, self.dn = a, b, dn
        self._cache = {}

    def __len__(self) -> int:
        return len(self.plane)

    def per_light(self, values: np.ndarray) -> np.ndarray:
        """``values[light]`` per hit — or just ``values[0]`` (broadcast) when there is one light."""
        values = np.asarray(values)
        return values[0] if len(values) == 1 else values[self.light]

    def _get(self, key, fn):
        if key not in self._cache:
            self._cache[key] = fn()
        return self._cache[key]

    @property
    def kind(self):
        return self._get("kind", lambda: self.planes.kind[self.plane])

    @property
    def light(self):
        return self._get("light", lambda: self.planes.light[self.plane])

    @property
    def omega_l(self):
        return self._get("omega_l", lambda: self.planes.omega_l[self.plane])

    @property
    def len0(self):
        return self._get("len0", lambda: self.planes.len0[self.plane])

    @property
    def J(self):
        return self._get("J", lambda: np.abs(self.dn) / (self.len0 * self.planes.len1[self.plane]))

    @property
    def p_light(self):
        return self._get("p_light", lambda: _light_point(self.planes, self.plane, self.a, self.b))


def _clip_project(view: CameraView, corners: np.ndarray):
    """Clip quads (n, 4, 3 world) against ``z >= z_clip`` and project: (n, 8) film x, y, valid.

    Sutherland–Hodgman against one plane, vectorised: edge ``i`` contributes its start vertex
    (if inside) and its crossing point (if it crosses); the valid slots, in order, are the clipped
    convex polygon (at most 5 vertices)."""
    q = (corners - view.c[None, None, :]) @ view.R          # camera space
    z = q[..., 2]
    inside = z >= view.z_clip
    A, B = q, np.roll(q, -1, axis=1)
    zA, zB = z, np.roll(z, -1, axis=1)
    inA, inB = inside, np.roll(inside, -1, axis=1)
    cross = inA != inB
    with np.errstate(divide="ignore", invalid="ignore"):
        s = np.where(cross, (view.z_clip - zA) / np.where(cross, zB - zA, 1.0), 0.0)
    P = A + s[..., None] * (B - A)
    P[..., 2] = np.where(cross, view.z_clip, P[..., 2])
    slots = np.stack([A, P], axis=2).reshape(len(q), 8, 3)
    valid = np.stack([inA, cross], axis=2).reshape(len(q), 8)
    zs = np.where(valid, slots[..., 2], 1.0)
    slots[..., 2] = zs
    px, py = view.project(slots)
    return px, py, valid


def _compact_polygon(px, py, valid):
    """Move valid slots first (order kept) and pad with the first vertex (closes the polygon)."""
    order = np.argsort(~valid, axis=1, kind="stable")
    px = np.take_along_axis(px, order, axis=1)
    py = np.take_along_axis(py, order, axis=1)
    cnt = valid.sum(axis=1)
    pad = np.arange(8)[None, :] >= cnt[:, None]
    px = np.where(pad, px[:, :1], px)
    py = np.where(pad, py[:, :1], py)
    return px, py


def _row_extents(px, py, rows):
    """x-extent of convex polygons (m, 8) within the bands ``[row, row + 1]`` (m,)."""
    y0 = rows.astype(np.float64)[:, None]
    y1 = y0 + 1.0
    inband = (py >= y0) & (py <= y1)
    xmin = np.where(inband, px, np.inf).min(axis=1)
    xmax = np.where(inband, px, -np.inf).max(axis=1)
    xa, ya = px, py
    xb, yb = np.roll(px, -1, axis=1), np.roll(py, -1, axis=1)
    dy = yb - ya
    ok = dy != 0
    inv = np.where(ok, 1.0 / np.where(ok, dy, 1.0), 0.0)
    lo_e, hi_e = np.minimum(ya, yb), np.maximum(ya, yb)
    for Y in (y0, y1):
        crosses = ok & (Y >= lo_e) & (Y <= hi_e)
        xc = xa + (Y - ya) * (xb - xa) * inv
        xmin = np.minimum(xmin, np.where(crosses, xc, np.inf).min(axis=1))
        xmax = np.maximum(xmax, np.where(crosses, xc, -np.inf).max(axis=1))
    return xmin, xmax


def _expand(starts: np.ndarray, counts: np.ndarray):
    """Flattened ``(owner, start + k)`` for ``k < counts[owner]``."""
    total = int(counts.sum())
    owner = np.repeat(np.arange(len(counts)), counts)
    first = np.cumsum(counts) - counts
    k = np.arange(total) - np.repeat(first, counts)
    return owner, np.repeat(starts, counts) + k


def _exact_test_constants(planes: PlaneSet, view: CameraView) -> np.ndarray:
    """Per-plane constants ``(N, 10)`` of the exact ray/plane test: ``Nrm, A, B, h``.

    Relative to the camera centre ``c``: the ray ``c + τ d`` meets the plane at ``τ = h / (d·Nrm)``,
    where its plane coordinates are ``a = α0 + τ d·g0`` and ``b = β0 + τ d·g1``, i.e.
    ``a = d·A / d·Nrm`` and ``b = d·B / d·Nrm`` with ``A = α0 Nrm + h g0``, ``B = β0 Nrm + h g1``
    (``g0``, ``g1``: the dual basis of ``e0``, ``e1`` in the plane)."""
    Nrm = np.cross(planes.e0, planes.e1)
    nn = np.einsum("ij,ij->i", Nrm, Nrm)
    g0 = np.cross(planes.e1, Nrm) / nn[:, None]
    g1 = np.cross(Nrm, planes.e0) / nn[:, None]
    cP = view.c[None, :] - planes.origin
    h = -np.einsum("ij,ij->i", cP, Nrm)
    A = np.einsum("ij,ij->i", cP, g0)[:, None] * Nrm + h[:, None] * g0
    B = np.einsum("ij,ij->i", cP, g1)[:, None] * Nrm + h[:, None] * g1
    return np.concatenate([Nrm, A, B, h[:, None]], axis=1)


def _shadow_offsets(planes: PlaneSet, lights: LightArrays) -> np.ndarray:
    """Light-end shadow offsets per plane ``(N, 2)``: ``δ / cos θ_l`` and ``δ`` (see :func:`_occluded`;
    ``cos θ_l`` is constant over a plane, ``δ = (1 + max|p_light|)·RAY_EPSILON`` per light)."""
    from ..rays import RAY_EPSILON
    corners = np.stack([lights.origin, lights.origin + lights.u * lights.ul[:, None],
                        lights.origin + lights.v * lights.vl[:, None],
                        lights.origin + lights.u * lights.ul[:, None] + lights.v * lights.vl[:, None]], 1)
    mag = 1.0 + np.abs(corners).max(axis=(1, 2))                      # (L,) >= 1 + max|p_light|
    cos_l = np.abs(_dot(planes.omega_l, lights.n[planes.light]))
    delta = mag[planes.light] * RAY_EPSILON
    return np.stack([delta / np.maximum(cos_l, 1e-300), delta], axis=1)


def gather_planes(planes: PlaneSet, lights: LightArrays, view: CameraView, tracer,
                  on_hits, *, chunk: int = 1 << 20, exhaustive: bool = False,
                  timer: PassTimer | None = None, counters: dict | None = None) -> None:
    """Find every visible plane intersection of every camera ray and hand them to ``on_hits``.

    Parameters
    ----------
    planes : PlaneSet
    lights : LightArrays
    view : CameraView
        One ray per pixel; hits with ``0 < t_cam < tfar`` count.
    tracer : transport.rays.Tracer
        For the visibility test between ``p_hit`` and ``p_light`` (the light's own surface
        excluded by the tracer's shadow epsilon).
    on_hits : callable(PlaneHits)
        Called once per chunk with the visible hits.
    chunk : int
        Bound on the candidate (plane, pixel) pairs handled at once (memory is O(chunk)).
    exhaustive : bool
        Test every (plane, ray) pair instead of rasterising (for tests: rays need not come from
        the pinhole ``view.c``/``view.R``; O(planes × rays)).
    """
    timer = timer or PassTimer()
    counters = counters if counters is not None else {}
    counters["planes"] = counters.get("planes", 0) + len(planes)
    with timer("raster"):
        # One contiguous array per component: 1-D gathers are cheaper than strided ones.
        consts = [np.ascontiguousarray(x) for x in _exact_test_constants(planes, view).T]
        d_cols = [np.ascontiguousarray(view.d[:, i]) for i in range(3)]
        tau_lim = np.stack([view.near, view.near + view.tfar], axis=1)   # hits: near < τ < near + tfar
    if exhaustive:
        P = len(view.d)
        chunks = ((np.repeat(np.arange(a, b), P), np.tile(np.arange(P), b - a))
                  for a, b in _chunk_bounds(np.full(len(planes), P), chunk))
    else:
        chunks = _raster_candidates(planes, view, chunk, timer)
    with timer("raster"):
        shadow_off = _shadow_offsets(planes, lights)
    any_uv_plane = bool(np.any(planes.kind == UV))
    for own, pix in chunks:
        with timer("intersect"):
            counters["candidates"] = counters.get("candidates", 0) + len(pix)
            Nx, Ny, Nz, Ax, Ay, Az, Bx, By, Bz, hh = (c[own] for c in consts)
            dx, dy, dz = (c[pix] for c in d_cols)
            dn = dx * Nx
            dn += dy * Ny
            dn += dz * Nz
            aa = dx * Ax
            aa += dy * Ay
            aa += dz * Az
            bb = dx * Bx
            bb += dy * By
            bb += dz * Bz
            with np.errstate(divide="ignore", invalid="ignore"):
                inv = 1.0 / dn
                aa *= inv
                bb *= inv
                tau = hh * inv
            lim = tau_lim[pix]
            hit = ((dn != 0) & (aa >= 0) & (aa <= 1) & (bb >= 0) & (bb <= 1)
                   & (tau > lim[:, 0]) & (tau < lim[:, 1]))
            sel = np.nonzero(hit)[0]
            if len(sel) == 0:
                continue
            pl = own[sel]
            pix = pix[sel]
            aa, bb, dn = aa[sel], bb[sel], dn[sel]
            t_cam = tau[sel] - view.near[pix]
            d = view.d[pix]
            p_hit = view.o[pix] + d * t_cam[:, None]
            t_ph = bb * planes.len1[pl]
            is_uv = planes.kind[pl] == UV if any_uv_plane else None
            if is_uv is not None and is_uv.any():
                t_ph[is_uv] = planes.t_uv[pl[is_uv]]
            counters["plane_hits"] = counters.get("plane_hits", 0) + len(pl)
        with timer("visibility"):
            vis = ~_occluded(tracer, planes, pl, p_hit, aa, bb, t_ph, shadow_off, is_uv, lights)
        if not vis.any():
            continue
        with timer("shade"):
            if not vis.all():
                pl, pix, d, t_cam, t_ph = pl[vis], pix[vis], d[vis], t_cam[vis], t_ph[vis]
                aa, bb, dn, p_hit = aa[vis], bb[vis], dn[vis], p_hit[vis]
            on_hits(PlaneHits(planes=planes, plane=pl, pixel=pix, omega_e=d, t_cam=t_cam, t_ph=t_ph,
                              p_hit=p_hit, a=aa, b=bb, dn=dn))


def _occluded(tracer, planes, pl, p_hit, aa, bb, t_ph, shadow_off, is_uv, lights) -> np.ndarray:
    """Shadow test from the medium point ``p_hit`` to the light point.

    For chord planes the segment runs along ``-ω_l`` over the photon distance ``t``, so the shadow
    ray needs no normalisation; it stops short of the light by (at least) the offset the tracer's
    own rule (``transport.rays.spawn_offset`` plus ``SHADOW_EPSILON``, as
    ``Tracer.occluded_between``) gives the light end: ``(1 + max|p|)·RAY_EPSILON / cos θ_l`` along
    the ray, with ``max|p|`` bounded per light (capped for grazing planes, see below). ``UV`` planes
    (whose light point is off the plane) use ``Tracer.occluded_between``."""
    from ..rays import SHADOW_EPSILON
    occ = np.zeros(len(p_hit), bool)
    chord = slice(None) if is_uv is None else np.nonzero(~is_uv)[0]
    off = shadow_off[pl[chord]]
    # A grazing plane (cos θ_l → 0) would need an unbounded along-ray offset; cap it at half the
    # segment (its far end then stays 0.5·t·cos θ_l off the light's plane, far above float32
    # precision for any t that is not itself within the epsilon of the light).
    off = np.minimum(off[:, 0], np.maximum(0.5 * t_ph[chord], off[:, 1]))
    tmax = t_ph[chord] * (1.0 - SHADOW_EPSILON) - off
    ok = tmax > 0
    o_c = tracer.occluded(p_hit[chord], -planes.omega_l[pl[chord]], np.where(ok, tmax, 0.0))
    occ[chord] = o_c & ok           # within the epsilon of the light: visible
    if is_uv is not None and is_uv.any():
        q = np.nonzero(is_uv)[0]
        p_light = _light_point(planes, pl[q], aa[q], bb[q])
        occ[q] = tracer.occluded_between(p_hit[q], None, p_light, lights.n[planes.light[pl[q]]])
    return occ


def _light_point(planes: PlaneSet, pl, aa, bb) -> np.ndarray:
    """The light point of hits at plane coordinates ``(a, b)``: ``origin + a·e0`` on chord planes,
    ``origin + a·e0 + b·e1 − t_uv·ω_l`` on ``UV`` planes."""
    p = planes.origin[pl] + planes.e0[pl] * aa[:, None]
    uv = planes.kind[pl] == UV
    if uv.any():
        q = pl[uv]
        p[uv] += planes.e1[q] * bb[uv, None] - planes.omega_l[q] * planes.t_uv[q, None]
    return p


def _raster_candidates(planes: PlaneSet, view: CameraView, chunk: int, timer: PassTimer):
    """Yield ``(plane, pixel)`` candidate chunks: every pixel whose (jittered) ray may meet a plane.

    Each plane is clipped to ``z >= z_clip`` and projected; for each image row its exact x-extent
    over the band ``[row, row + 1]`` gives the pixels (a pixel's sample lies in its own square, so
    nothing is missed; ``tests/test_photon_planes.py`` checks this against the exhaustive test)."""
    W = view.width
    with timer("raster"):
        idx, px, py, r0, nrows = _raster_setup(planes, view)
    # Chunk the (plane, row) pairs so that each chunk's candidate pixels stay bounded.
    for a, b in _chunk_bounds(nrows, max(1, chunk // 16)):     # rows are split again below
        with timer("raster"):
            owner, rows = _expand(r0[a:b], nrows[a:b])
            owner += a
            xmin, xmax = _row_extents(px[owner], py[owner], rows)
            ok = (xmax >= 0) & (xmin < W) & (xmin <= xmax)
            owner, rows, xmin, xmax = owner[ok], rows[ok], xmin[ok], xmax[ok]
            c0 = np.clip(np.floor(xmin), 0, W - 1).astype(np.int64)
            ncols = np.clip(np.floor(xmax), 0, W - 1).astype(np.int64) - c0 + 1
        for ca, cb in _chunk_bounds(ncols, chunk):
            with timer("raster"):
                pr, cols = _expand(c0[ca:cb], ncols[ca:cb])
                pr += ca
                pix = rows[pr] * W + cols
                own = idx[owner[pr]]
            yield own, pix


def _raster_setup(planes: PlaneSet, view: CameraView):
    """Planes that project into the image: ``idx``, their clipped, projected, compacted polygons
    ``px``, ``py`` (len(idx), 8), first row ``r0`` and row count ``nrows``."""
    W, H = view.width, view.height
    corners = np.stack([planes.origin, planes.origin + planes.e0,
                        planes.origin + planes.e0 + planes.e1, planes.origin + planes.e1], axis=1)
    px, py, valid = _clip_project(view, corners)
    with np.errstate(invalid="ignore"):
        ymin = np.where(valid, py, np.inf).min(axis=1)
        ymax = np.where(valid, py, -np.inf).max(axis=1)
        keep = (valid.any(axis=1) & (ymax >= 0) & (ymin < H)
                & (np.where(valid, px, -np.inf).max(axis=1) >= 0)
                & (np.where(valid, px, np.inf).min(axis=1) < W))
    idx = np.nonzero(keep)[0]
    px, py = _compact_polygon(px[idx], py[idx], valid[idx])
    r0 = np.clip(np.floor(ymin[idx]), 0, H - 1).astype(np.int64)
    nrows = np.clip(np.floor(ymax[idx]), 0, H - 1).astype(np.int64) - r0 + 1
    return idx, px, py, r0, nrows


def _chunk_bounds(sizes: np.ndarray, limit: int):
    """Consecutive index ranges whose summed ``sizes`` stay near ``limit`` (one item may exceed it)."""
    n = len(sizes)
    if n == 0:
        return []
    cum = np.cumsum(sizes)
    bounds = []
    a = 0
    while a < n:
        base = cum[a - 1] if a > 0 else 0
        b = int(np.searchsorted(cum, base + limit, side="right"))
        b = max(b, a + 1)
        bounds.append((a, min(b, n)))
        a = b
    return bounds
