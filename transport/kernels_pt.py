"""Compiled (numba) kernels of the wavefront path tracer (:mod:`transport.integrator`): scene
packing, emitter sampling, NEE and the path loop. The BSDFs they call are in
:mod:`transport.bsdf_kernels`, the random streams and warps in :mod:`transport.sampling_kernels`.

Per bounce, Python only calls Embree between kernel calls; everything per lane happens here:

* :func:`k_bounce` — per lane after a closest hit: surface interaction, emission with MIS (area
  emitters and the environment), then emitter sampling (area / point / spot / directional / constant / envmap, as
  :meth:`transport.emitters.EmitterSet.sample`), BSDF eval/pdf for the NEE direction with the power
  heuristic, the shadow ray, BSDF sampling, Russian roulette, spawn offsets and the next rays
  (float64, and float32 for Embree), compacted in place (one pass over the lanes, no per-vertex
  buffers between kernels);
* :func:`k_shadow_add` — adds the unoccluded NEE contributions.

The same per-lane functions serve the batched helpers behind ``shade_nee``, ``sample_bsdf_world``,
``eval_bsdf_world``, ``camera_rays`` and ``Scene.surface_interaction``. They follow the numpy
implementations operation by operation, so they agree to rounding: tests/test_bsdf_kernels.py and
tests/test_kernels_pt.py (lane by lane, and whole path loops against the numpy loop kept in
tests/pt_reference.py).

Random numbers: ``k_bounce`` draws its uniforms itself from a counter-based per-lane stream
(:func:`transport.sampling_kernels.lane_key`, ``uniform1``), an exception to the rule "no RNG inside
kernels" because numpy's uniforms cost as much as a fifth of the kernels' time. A number depends
only on (seed, lane, bounce, dimension), so images stay deterministic for a seed and independent
of the worker schedule. The batched helpers (``shade_nee`` etc.) take their uniforms as arguments.

Performance notes (numba 0.68):

* Per-lane helpers that take arrays are ``inline="always"``, and the kernels that run them are
  compiled without NRT (``_nrt=False``: they allocate nothing; thin Python wrappers allocate their
  outputs). A non-inlined call with array arguments under NRT costs reference-count updates and
  argument marshalling per array and lane (130 ns instead of 20–35 ns per emitter sample).
* Python 3.11 compiles a call with more than 30 arguments as ``f(*args)``, which numba cannot
  inline; helpers therefore take the packed tuples ``E`` / ``B`` where they would exceed that.
* Cache invalidation across modules is handled by :mod:`transport.jit` (its cache directory is
  keyed by every kernel module's source).
"""
from __future__ import annotations

import math

import numpy as np

from .bsdf_kernels import _f64, _i32, _sample_outputs, bsdf_eval_pdf, bsdf_sample, pack_bsdfs
from .jit import kernel
from .rays import RAY_EPSILON, SHADOW_EPSILON
from .sampling_kernels import build_frame1, lane_key, npmax, npmin, to_local1, to_world1, uniform1
from .textures import hit_texture1, pack_scene_textures

__all__ = ["KernelScene", "k_bounce", "k_shadow_add", "k_surface", "k_nee_batch", "k_sample_world",
           "k_eval_world", "k_emitter_sample", "k_camera_rays", "k_camera_paths"]

E_AREA, E_POINT, E_CONSTANT, E_SPOT, E_DIRECTIONAL, E_ENVMAP = 0, 1, 2, 3, 4, 5

# ---- Scene packing ---------------------------------------------------------------------------

class KernelScene:
    """A scene's arrays packed for the kernels: geometry ``G``, emitters ``E`` and BSDFs ``B``."""

    def __init__(self, scene):
        from .emitters import AreaEmitter, ConstantEmitter, DirectionalEmitter, EnvmapEmitter, PointEmitter, SpotEmitter

        F = np.asarray(scene.faces, np.int64).reshape(-1, 3)
        v0, e1, e2 = scene._face_edges() if len(F) else (np.zeros((0, 3)),) * 3
        normals = scene.normals if scene.normals is not None else np.zeros((1, 3))
        es = scene.emitter_set
        c = np.ascontiguousarray
        self.G = (c(v0, np.float64), c(e1, np.float64), c(e2, np.float64),
                  c(np.asarray(scene.face_normals, np.float64).reshape(-1, 3)), c(normals, np.float64), c(F),
                  c(scene.prim_smooth_normals, np.bool_), c(scene.prim_bsdf, np.int32),
                  c(es.prim_emitter, np.int32), c(scene.prim_shape, np.int32))
        ne = len(es.emitters)
        em_type = np.zeros(ne, np.int32)
        em_rad = np.zeros((ne, 3))
        em_pos = np.zeros((ne, 3))
        em_area = np.zeros(ne)
        tri_off = np.zeros(ne + 1, np.int64)
        tri = []
        for i, e in enumerate(es.emitters):
            if isinstance(e, AreaEmitter):
                em_type[i] = E_AREA
                em_rad[i] = e.radiance
                em_area[i] = e.area
                cdf, tv0, te1, te2, tn = es._area_tables(i)
                tri.append((cdf, np.asarray(e.areas, np.float64), tv0, te1, te2, tn))
                tri_off[i + 1] = tri_off[i] + len(cdf)
            elif isinstance(e, SpotEmitter):
                # One table row (the emitter_sample1 signature stays that of the triangle tables):
                # v0 = (cutoff, cos cutoff, cos beam width), area = 1 / transition width, e1/e2/n =
                # the rows of the world-to-light matrix.
                em_type[i] = E_SPOT
                em_rad[i] = e.intensity
                em_pos[i] = e.position
                M = np.asarray(e.to_local, np.float64)
                tri.append((np.zeros(1), np.array([e.inv_transition_width]),
                            np.array([[e.cutoff, e.cos_cutoff, e.cos_beam_width]]), M[0:1], M[1:2], M[2:3]))
                tri_off[i + 1] = tri_off[i] + 1
            elif isinstance(e, EnvmapEmitter):
                em_type[i] = E_ENVMAP
                em_rad[i] = e.scale
                tri.append(_envmap_rows(e, *es._envmap_tables(i)))
                tri_off[i + 1] = tri_off[i] + len(tri[-1][0])
            else:
                if isinstance(e, PointEmitter):
                    em_type[i] = E_POINT
                    em_rad[i] = e.intensity
                    em_pos[i] = e.position
                elif isinstance(e, DirectionalEmitter):
                    em_type[i] = E_DIRECTIONAL
                    em_rad[i] = e.irradiance
                    em_pos[i] = e.to_light
                elif isinstance(e, ConstantEmitter):
                    em_type[i] = E_CONSTANT
                    em_rad[i] = e.radiance
                else:  # pragma: no cover - EmitterSet holds only these
                    raise TypeError(f"no compiled emitter for {type(e).__name__}")
                tri_off[i + 1] = tri_off[i]

        def cat(j, shape):
            return c(np.concatenate([t[j] for t in tri]) if tri else np.zeros(shape), np.float64)

        env = es.environment
        env_info = np.array([env, es.select_pmf[env] if env >= 0 else 0.0], np.float64)
        self.E = (em_type, c(np.asarray(es.select_pmf, np.float64)), c(np.asarray(es.select_cdf, np.float64)),
                  em_rad, em_pos, em_area, tri_off, cat(0, 0), cat(1, 0), cat(2, (0, 3)), cat(3, (0, 3)),
                  cat(4, (0, 3)), cat(5, (0, 3)), env_info)
        self.table = pack_bsdfs(scene.bsdfs)
        t = self.table
        self.B = (t.types, t.params, t.tables, t.smooth)
        self.X = pack_scene_textures(scene)


def _envmap_rows(e, cdf, weight):
    """An envmap's rows of the triangle tables (``emitter_sample1``'s signature stays theirs):
    ``tri_cdf``/``tri_area`` = the patch cdf and weights (``transport.emitters.envmap_tables``),
    ``tv0`` = the texels row-major, ``te1``/``te2`` rows 0-2 = to_world / to_local, ``tn`` row 0 =
    ``(W, H, total weight)``."""
    H, W = e.data.shape[:2]
    K = max(H * W, 3)
    pc, pw, tex = np.full(K, cdf[-1]), np.zeros(K), np.zeros((K, 3))
    pc[:len(cdf)], pw[:len(weight)], tex[:H * W] = cdf, weight, e.data.reshape(-1, 3)
    to_w, to_l, meta = np.zeros((K, 3)), np.zeros((K, 3)), np.zeros((K, 3))
    to_w[:3], to_l[:3], meta[0] = e.to_world, e.to_local, (W, H, cdf[-1])
    return pc, pw, tex, to_w, to_l, meta


# ---- Per-lane building blocks ------------------------------------------------------------------

@kernel(inline="always")
def _search_right(a, lo, hi, x):
    """``lo + np.searchsorted(a[lo:hi], x, side="right")``."""
    while lo < hi:
        mid = (lo + hi) >> 1
        if x < a[mid]:
            hi = mid
        else:
            lo = mid + 1
    return lo


@kernel
def spawn1(px, py, pz, nx, ny, nz, dx, dy, dz):
    """:func:`transport.rays.spawn_offset` for one lane."""
    mag = (1.0 + npmax(npmax(abs(px), abs(py)), abs(pz))) * RAY_EPSILON
    side = 1.0 if dx * nx + dy * ny + dz * nz >= 0.0 else -1.0
    s = mag * side
    return px + nx * s, py + ny * s, pz + nz * s


@kernel(inline="always")
def push_ray1(j, d, o32, d32, p_prev, pdf_prev, delta_prev, px, py, pz, ngx, ngy, ngz, dx, dy, dz, pdf, delta):
    """Write ray ``j`` of the next wave: its direction, its origin spawned off the surface (float32
    copies for Embree), and the vertex, pdf and delta flag that MIS at the next hit reads."""
    d[j, 0], d[j, 1], d[j, 2] = dx, dy, dz
    ox, oy, oz = spawn1(px, py, pz, ngx, ngy, ngz, dx, dy, dz)
    o32[j, 0], o32[j, 1], o32[j, 2] = ox, oy, oz
    d32[j, 0], d32[j, 1], d32[j, 2] = dx, dy, dz
    p_prev[j, 0], p_prev[j, 1], p_prev[j, 2] = px, py, pz
    pdf_prev[j] = pdf
    delta_prev[j] = delta

@kernel(inline="always")
def push_shadow1(n_sh, so32, sd32, sfar, slane, sc, ox, oy, oz, lx, ly, lz, far, ln, c0, c1, c2):
    """Append shadow ray ``n_sh`` (float32 for Embree) with its lane and contribution; returns
    the new count."""
    so32[n_sh, 0], so32[n_sh, 1], so32[n_sh, 2] = ox, oy, oz
    sd32[n_sh, 0], sd32[n_sh, 1], sd32[n_sh, 2] = lx, ly, lz
    sfar[n_sh] = far
    slane[n_sh] = ln
    sc[n_sh, 0], sc[n_sh, 1], sc[n_sh, 2] = c0, c1, c2
    return n_sh + 1


@kernel(inline="always")
def hit_emitter_pdf1(delta, qx0, qy0, qz0, px, py, pz, ngx, ngy, ngz, pmf, area):
    """Solid-angle pdf with which NEE at the previous vertex ``q0`` samples the emitter point ``p``
    (selection pmf ``pmf``, emitter area ``area``); 0 after a delta bounce."""
    if delta:
        return 0.0
    qx, qy, qz = px - qx0, py - qy0, pz - qz0
    d2 = qx * qx + qy * qy + qz * qz
    cos_l = abs(qx * ngx + qy * ngy + qz * ngz) / math.sqrt(d2 if d2 > 0 else 1.0)
    return pmf * d2 / (npmax(cos_l, 1e-300) * area)


@kernel
def power_heuristic1(a, b):
    a2 = a * a
    d = a2 + b * b
    return a2 / d if d > 0 else 0.0


@kernel(inline="always")
def roulette1(b0, b1, b2, e, depth, rr_depth, key):
    """Russian roulette as Mitsuba after a bounce to ``depth`` (throughput ``b`` after the BSDF
    weight, relative IOR ``e``): ``q = min(max(b)·e², 0.95)`` from ``depth >= rr_depth`` on, with
    uniform 6 of ``key``. Returns ``(b / q or 0, survived, max(b) before the division)``."""
    beta_max = npmax(npmax(b0, b1), b2)
    survive = True
    if depth >= rr_depth:
        q = npmin(beta_max * e * e, 0.95)
        survive = uniform1(key, 6) < q
        if survive:
            qq = q if q > 0 else 1.0
            b0, b1, b2 = b0 / qq, b1 / qq, b2 / qq
        else:
            b0 = b1 = b2 = 0.0
    return b0, b1, b2, survive, beta_max


@kernel(inline="always")
def continue_path1(types, P, T, b, wix, wiy, wiz, sx, sy, sz, tx, ty, tz, nsx, nsy, nsz, key,
                   b0, b1, b2, eta_i, depth, rr_depth):
    """Sample BSDF ``b`` for the world direction ``wi`` (towards the previous vertex) in the
    shading frame ``(s, t, n_s)`` with uniforms 3-5 of ``key``, then Russian roulette at ``depth``:
    ``(d, b, eta, pdf, delta, keep, bad)`` where ``bad`` flags a non-finite throughput (not kept)."""
    ax, ay, az = to_local1(wix, wiy, wiz, sx, sy, sz, tx, ty, tz, nsx, nsy, nsz)
    (wox, woy, woz, w0, w1, w2, pdf, bs_eta, bs_delta,
     valid) = bsdf_sample(types, P, T, b, ax, ay, az, uniform1(key, 3), uniform1(key, 4), uniform1(key, 5))
    dx, dy, dz = to_world1(wox, woy, woz, sx, sy, sz, tx, ty, tz, nsx, nsy, nsz)
    e = eta_i * bs_eta
    b0, b1, b2, survive, beta_max = roulette1(b0 * w0, b1 * w1, b2 * w2, e, depth, rr_depth, key)
    keep = valid and survive and beta_max > 0
    bad = not math.isfinite(b0 + b1 + b2)
    if bad:
        keep = False
    return dx, dy, dz, b0, b1, b2, e, pdf, bs_delta, keep, bad


@kernel(inline="always")
def surface1(v0, e1, e2, fn, vn, faces, smooth_n, prim, b1, b2):
    """Point, geometric and shading normal of a hit (``Scene.surface_interaction``, one lane)."""
    px = v0[prim, 0] + e1[prim, 0] * b1 + e2[prim, 0] * b2
    py = v0[prim, 1] + e1[prim, 1] * b1 + e2[prim, 1] * b2
    pz = v0[prim, 2] + e1[prim, 2] * b1 + e2[prim, 2] * b2
    ngx, ngy, ngz = fn[prim, 0], fn[prim, 1], fn[prim, 2]
    nsx, nsy, nsz = ngx, ngy, ngz
    if smooth_n[prim]:
        i0, i1, i2 = faces[prim, 0], faces[prim, 1], faces[prim, 2]
        b0 = 1.0 - b1 - b2
        x = vn[i0, 0] * b0 + vn[i1, 0] * b1 + vn[i2, 0] * b2
        y = vn[i0, 1] * b0 + vn[i1, 1] * b1 + vn[i2, 1] * b2
        z = vn[i0, 2] * b0 + vn[i1, 2] * b1 + vn[i2, 2] * b2
        ln = math.sqrt(x * x + y * y + z * z)
        if not ln > 0:
            ln = 1.0
        nsx, nsy, nsz = x / ln, y / ln, z / ln
    return px, py, pz, ngx, ngy, ngz, nsx, nsy, nsz


@kernel(inline="always")
def spot_falloff1(lx, ly, lz, cutoff, cos_cutoff, cos_beam, inv_transition):
    """``transport.emitters.spot_falloff`` of one light-space direction ``l`` (any length)."""
    ln = math.sqrt(lx * lx + ly * ly + lz * lz)
    cos_t = lz / (ln if ln > 0 else 1.0)
    if not cos_t > cos_cutoff:
        return 0.0
    if cos_t >= cos_beam:
        return 1.0
    return (cutoff - math.acos(npmin(npmax(cos_t, -1.0), 1.0))) * inv_transition


@kernel(inline="always")
def envmap_uv1(te2, a, dx, dy, dz):
    """``transport.emitters.envmap_uv`` of one world direction: local direction, u, v."""
    lx = te2[a, 0] * dx + te2[a, 1] * dy + te2[a, 2] * dz
    ly = te2[a + 1, 0] * dx + te2[a + 1, 1] * dy + te2[a + 1, 2] * dz
    lz = te2[a + 2, 0] * dx + te2[a + 2, 1] * dy + te2[a + 2, 2] * dz
    u = math.atan2(lx, -lz) * (0.5 / np.pi)
    u = u - math.floor(u)
    v = math.acos(npmin(npmax(ly, -1.0), 1.0)) * (1.0 / np.pi)
    return lx, ly, lz, u, v


@kernel(inline="always")
def envmap_bilinear1(tn, a, u, v):
    """``transport.emitters.envmap_bilinear`` of one lat-long position: the upper-left and
    upper-right texels (row-major, from the map's first row ``a``; the lower ones are a row of
    ``W`` further) and the fractions ``(fx, fy)`` towards the right and lower ones."""
    W, H = int(tn[a, 0]), int(tn[a, 1])
    x = u * W - 0.5
    y = v * (H - 1)
    x0 = math.floor(x)
    y0 = min(math.floor(y), H - 2)
    xa = x0 % W
    return y0 * W + xa, y0 * W + (xa + 1) % W, x - x0, y - y0


@kernel(inline="always")
def envmap_radiance1(tv0, te2, tn, a, dx, dy, dz, s0, s1, s2):
    """``transport.emitters.envmap_eval`` of one world direction (``s``: the scale per channel)."""
    _lx, _ly, _lz, u, v = envmap_uv1(te2, a, dx, dy, dz)
    q00, q01, fx, fy = envmap_bilinear1(tn, a, u, v)
    W = int(tn[a, 0])
    r00, r01 = a + q00, a + q01
    r10, r11 = r00 + W, r01 + W
    gx, gy = 1.0 - fx, 1.0 - fy
    c0 = ((tv0[r00, 0] * gx + tv0[r01, 0] * fx) * gy + (tv0[r10, 0] * gx + tv0[r11, 0] * fx) * fy) * s0
    c1 = ((tv0[r00, 1] * gx + tv0[r01, 1] * fx) * gy + (tv0[r10, 1] * gx + tv0[r11, 1] * fx) * fy) * s1
    c2 = ((tv0[r00, 2] * gx + tv0[r01, 2] * fx) * gy + (tv0[r10, 2] * gx + tv0[r11, 2] * fx) * fy) * s2
    return c0, c1, c2


@kernel(inline="always")
def envmap_pdf1(te2, tri_area, tn, a, dx, dy, dz):
    """``transport.emitters.envmap_pdf`` of one world direction (selection excluded)."""
    lx, _ly, lz, u, v = envmap_uv1(te2, a, dx, dy, dz)
    W, H = int(tn[a, 0]), int(tn[a, 1])
    i = math.floor(u * W - 0.5) % W
    j = min(math.floor(v * (H - 1)), H - 2)
    sin_t = math.sqrt(lx * lx + lz * lz)
    pdf_uv = tri_area[a + j * W + i] * ((W * (H - 1)) / tn[a, 2])
    return pdf_uv / (2.0 * np.pi * np.pi * npmax(sin_t, 1e-12))


@kernel(inline="always")
def envmap_sample1(tri_cdf, tri_area, tv0, te1, te2, tn, a, sel, s0, s1, s2, u0, u1):
    """``transport.emitters.envmap_sample`` for one lane, with its weight: ``(wi xyz, weight RGB,
    pdf)`` (selection included)."""
    W, H, total = int(tn[a, 0]), int(tn[a, 1]), tn[a, 2]
    N = W * (H - 1)
    k = min(_search_right(tri_cdf, a, a + N, u0 * total), a + N - 1)
    lo = tri_cdf[k - 1] if k > a else 0.0
    ww = tri_area[k]
    fx = npmin(npmax((u0 * total - lo) / (ww if ww > 0 else 1.0), 0.0), 1.0 - 1e-16)
    i, j = (k - a) % W, (k - a) // W
    u = (i + 0.5 + fx) / W
    u = u - math.floor(u)
    v = (j + u1) / (H - 1)
    theta, phi = v * np.pi, u * (2.0 * np.pi)
    sin_t = math.sin(theta)
    l0, l1, l2 = math.sin(phi) * sin_t, math.cos(theta), -math.cos(phi) * sin_t
    wx = te1[a, 0] * l0 + te1[a, 1] * l1 + te1[a, 2] * l2
    wy = te1[a + 1, 0] * l0 + te1[a + 1, 1] * l1 + te1[a + 1, 2] * l2
    wz = te1[a + 2, 0] * l0 + te1[a + 2, 1] * l1 + te1[a + 2, 2] * l2
    if not ww > 0:
        return wx, wy, wz, 0.0, 0.0, 0.0, 0.0
    pdf_sa = sel * (ww * ((W * (H - 1)) / total) / (2.0 * np.pi * np.pi * npmax(sin_t, 1e-12)))
    c0, c1, c2 = envmap_radiance1(tv0, te2, tn, a, wx, wy, wz, s0, s1, s2)
    return wx, wy, wz, c0 / pdf_sa, c1 / pdf_sa, c2 / pdf_sa, pdf_sa


@kernel(inline="always")
def emitter_sample1(em_type, sel_pmf, sel_cdf, em_rad, em_pos, em_area, tri_off, tri_cdf, tri_area, tv0, te1, te2, tn,
                    px, py, pz, u_sel, u0, u1):
    """One lane of ``EmitterSet.sample``: ``(wi xyz, dist, weight RGB, pdf, delta, q xyz, nq xyz,
    emitter)``. The emitter tables are ``KernelScene.E`` (arrays passed one by one: taking them out
    of a tuple inside a per-lane function costs a reference-count update per array and lane)."""
    ne = em_type.shape[0]
    idx = min(_search_right(sel_cdf, 0, ne, u_sel * sel_cdf[ne - 1]), ne - 1)
    sel = sel_pmf[idx]
    t = em_type[idx]
    r0, r1, r2 = em_rad[idx, 0], em_rad[idx, 1], em_rad[idx, 2]
    if t == E_AREA:
        a, b = tri_off[idx], tri_off[idx + 1]
        total = tri_cdf[b - 1]
        k = min(_search_right(tri_cdf, a, b, u0 * total), b - 1)
        lo = tri_cdf[k - 1] if k > a else 0.0
        u_re = npmin(npmax((u0 * total - lo) / tri_area[k], 0.0), 1.0 - 1e-16)
        tt = math.sqrt(1.0 - u_re)
        b1, b2 = 1.0 - tt, tt * u1
        qx = tv0[k, 0] + te1[k, 0] * b1 + te2[k, 0] * b2
        qy = tv0[k, 1] + te1[k, 1] * b1 + te2[k, 1] * b2
        qz = tv0[k, 2] + te1[k, 2] * b1 + te2[k, 2] * b2
        nx, ny, nz = tn[k, 0], tn[k, 1], tn[k, 2]
        dx, dy, dz = qx - px, qy - py, qz - pz
        d2 = dx * dx + dy * dy + dz * dz
        dd = math.sqrt(d2)
        s = dd if dd > 0 else 1.0
        wx, wy, wz = dx / s, dy / s, dz / s
        cos_l = -(wx * nx + wy * ny + wz * nz)
        pdf_sa = sel * d2 / (npmax(abs(cos_l), 1e-300) * em_area[idx])
        if cos_l > 0 and dd > 0:
            return (wx, wy, wz, dd, r0 / pdf_sa, r1 / pdf_sa, r2 / pdf_sa, pdf_sa, False,
                    qx, qy, qz, nx, ny, nz, idx)
        return wx, wy, wz, dd, 0.0, 0.0, 0.0, 0.0, False, qx, qy, qz, nx, ny, nz, idx
    if t == E_POINT:
        qx, qy, qz = em_pos[idx, 0], em_pos[idx, 1], em_pos[idx, 2]
        dx, dy, dz = qx - px, qy - py, qz - pz
        d2 = dx * dx + dy * dy + dz * dz
        dd = math.sqrt(d2)
        s = dd if dd > 0 else 1.0
        den = sel * (d2 if d2 > 0 else np.inf)
        return (dx / s, dy / s, dz / s, dd, r0 / den, r1 / den, r2 / den, 0.0, True,
                qx, qy, qz, 0.0, 0.0, 0.0, idx)
    if t == E_SPOT:
        qx, qy, qz = em_pos[idx, 0], em_pos[idx, 1], em_pos[idx, 2]
        dx, dy, dz = qx - px, qy - py, qz - pz
        d2 = dx * dx + dy * dy + dz * dz
        dd = math.sqrt(d2)
        s = dd if dd > 0 else 1.0
        wx, wy, wz = dx / s, dy / s, dz / s
        k = tri_off[idx]
        lx = -(te1[k, 0] * wx + te1[k, 1] * wy + te1[k, 2] * wz)
        ly = -(te2[k, 0] * wx + te2[k, 1] * wy + te2[k, 2] * wz)
        lz = -(tn[k, 0] * wx + tn[k, 1] * wy + tn[k, 2] * wz)
        fall = spot_falloff1(lx, ly, lz, tv0[k, 0], tv0[k, 1], tv0[k, 2], tri_area[k])
        g = fall / (sel * (d2 if d2 > 0 else np.inf))
        return wx, wy, wz, dd, r0 * g, r1 * g, r2 * g, 0.0, True, qx, qy, qz, 0.0, 0.0, 0.0, idx
    if t == E_DIRECTIONAL:
        return (em_pos[idx, 0], em_pos[idx, 1], em_pos[idx, 2], np.inf, r0 / sel, r1 / sel, r2 / sel, 0.0, True,
                0.0, 0.0, 0.0, 0.0, 0.0, 0.0, idx)
    if t == E_ENVMAP:
        wx, wy, wz, w0, w1, w2, pdf_sa = envmap_sample1(tri_cdf, tri_area, tv0, te1, te2, tn, tri_off[idx], sel,
                                                        r0, r1, r2, u0, u1)
        return wx, wy, wz, np.inf, w0, w1, w2, pdf_sa, False, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, idx
    # constant environment: uniform sphere
    z = 1.0 - 2.0 * u0
    r = math.sqrt(npmax(0.0, 1.0 - z * z))
    phi = 2.0 * np.pi * u1
    pdf_sa = sel / (4.0 * np.pi)
    return (r * math.cos(phi), r * math.sin(phi), z, np.inf, r0 / pdf_sa, r1 / pdf_sa, r2 / pdf_sa, pdf_sa,
            False, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, idx)


@kernel(inline="always")
def nee1(E, B, b, px, py, pz, ngx, ngy, ngz, nsx, nsy, nsz, sx, sy, sz, tx, ty, tz, wix, wiy, wiz, u_sel, u0, u1,
         mis, offset_q):
    """Next-event estimation at one surface point (``shade_nee``, one lane): the (MIS-weighted)
    contribution before visibility, whether a shadow ray is needed, and that ray
    ``(origin, direction, far)`` as Embree gets it: towards a point, Mitsuba's unnormalised segment
    ``q − o`` with ``far = 1 − ShadowEpsilon`` (with ``offset_q`` the emitter point ``q`` is first
    offset off its surface, as ``shade_nee`` does for path reuse; the path loop does not, as
    Mitsuba's ``spawn_ray_to``); towards the environment a unit direction. ``(s, t)``:
    ``build_frame1(ns)``."""
    em_type, sel_pmf, sel_cdf, em_rad, em_pos, em_area, tri_off, tri_cdf, tri_area, tv0, te1, te2, tn, _env = E
    types, P, T, _smooth = B
    (lx, ly, lz, dist, w0, w1, w2, pdf_e, delta, qx, qy, qz, nqx, nqy, nqz,
     _em) = emitter_sample1(em_type, sel_pmf, sel_cdf, em_rad, em_pos, em_area, tri_off, tri_cdf, tri_area, tv0, te1, te2, tn,
                            px, py, pz, u_sel, u0, u1)
    ax, ay, az = to_local1(wix, wiy, wiz, sx, sy, sz, tx, ty, tz, nsx, nsy, nsz)
    bx, by, bz = to_local1(lx, ly, lz, sx, sy, sz, tx, ty, tz, nsx, nsy, nsz)
    f0, f1, f2, pdf_b = bsdf_eval_pdf(types, P, T, b, ax, ay, az, bx, by, bz)
    c0, c1, c2 = f0 * w0, f1 * w1, f2 * w2
    live = c0 != 0 or c1 != 0 or c2 != 0
    if mis:
        w = 1.0 if delta else power_heuristic1(pdf_e, pdf_b)
        c0, c1, c2 = c0 * w, c1 * w, c2 * w
    ox = oy = oz = 0.0
    far = 0.0
    if live:
        ox, oy, oz, lx, ly, lz, far = shadow_ray1(px, py, pz, ngx, ngy, ngz, lx, ly, lz, dist, qx, qy, qz,
                                                  nqx, nqy, nqz, offset_q)
    return c0, c1, c2, live, ox, oy, oz, lx, ly, lz, far


@kernel
def shadow_ray1(px, py, pz, ngx, ngy, ngz, lx, ly, lz, dist, qx, qy, qz, nqx, nqy, nqz, offset_q):
    """The shadow ray of an emitter sample ``(l, dist, q, nq)`` at ``p`` as Embree gets it:
    ``(origin, direction, far)`` (see :func:`nee1`)."""
    if math.isfinite(dist):
        if offset_q and (nqx != 0 or nqy != 0 or nqz != 0):
            qx, qy, qz = spawn1(qx, qy, qz, nqx, nqy, nqz, -lx, -ly, -lz)
        ox, oy, oz = spawn1(px, py, pz, ngx, ngy, ngz, qx - px, qy - py, qz - pz)
        # Mitsuba's spawn_ray_to: the unnormalised segment, t in (0, 1 - ShadowEpsilon)
        return ox, oy, oz, qx - ox, qy - oy, qz - oz, 1.0 - SHADOW_EPSILON
    ox, oy, oz = spawn1(px, py, pz, ngx, ngy, ngz, lx, ly, lz)
    return ox, oy, oz, lx, ly, lz, 1e36


# ---- The path loop ---------------------------------------------------------------------------

@kernel(_nrt=False)
def k_bounce(G, E, B, X, n, prim, hu, hv, seed, depth, rr_depth, count_emission, cont, d, lane, beta, eta,
             p_prev, pdf_prev, delta_prev, L, o32, d32, so32, sd32, sfar, slane, sc):
    """One bounce of rays ``0..n-1`` after Embree's closest hits ``prim, hu, hv``: emission at the hit
    (MIS against the previous vertex's NEE; area emitters and the environment, constant or envmap), then, where
    one more vertex is allowed (``cont``), NEE, BSDF sampling and Russian roulette (``depth`` is the
    depth after this bounce). Survivors are compacted in place into the ray arrays (``d, lane, beta,
    eta, p_prev, pdf_prev, delta_prev`` and ``o32, d32`` for Embree: slot ``j <= i`` is written only
    after lane ``i`` has been read); NEE shadow rays go to ``so32, sd32, sfar`` with their lane and
    throughput-weighted contribution ``slane, sc``. Uniforms: dimensions 0–2 (NEE: emitter, point),
    3–5 (BSDF: lobe, direction) and 6 (RR) of ``lane_key(seed, lane, depth)``, each drawn only where
    it is used. A textured diffuse (``X``: ``transport.textures.pack_scene_textures``) scales the
    NEE contribution and the sample weight by its texture at the hit. Returns ``(n_next, n_shadow,
    n_invalid)``."""
    v0, e1, e2, fn, vn, faces, smooth_n, prim_bsdf, prim_em, _prim_shape = G
    em_type, sel_pmf, sel_cdf, em_rad, em_pos, em_area, tri_off, tri_cdf, tri_area, tv0, te1, te2, tn, env_info = E
    types, P, T, smooth = B
    env = int(env_info[0])
    env_sel = env_info[1]
    do_nee = em_type.shape[0] > 0
    n_next = 0
    n_sh = 0
    n_bad = 0
    for i in range(n):
        pr = prim[i]
        dx, dy, dz = d[i, 0], d[i, 1], d[i, 2]
        ln = lane[i]
        b0, b1, b2 = beta[i, 0], beta[i, 1], beta[i, 2]
        if pr < 0:
            if count_emission and env >= 0:
                r0, r1, r2 = em_rad[env, 0], em_rad[env, 1], em_rad[env, 2]
                if em_type[env] == E_ENVMAP:
                    a = tri_off[env]
                    r0, r1, r2 = envmap_radiance1(tv0, te2, tn, a, dx, dy, dz, r0, r1, r2)
                    pdf_em = 0.0 if delta_prev[i] else env_sel * envmap_pdf1(te2, tri_area, tn, a, dx, dy, dz)
                else:
                    pdf_em = 0.0 if delta_prev[i] else env_sel / (4.0 * np.pi)
                w = power_heuristic1(pdf_prev[i], pdf_em)
                L[ln, 0] += b0 * r0 * w
                L[ln, 1] += b1 * r1 * w
                L[ln, 2] += b2 * r2 * w
            continue
        px, py, pz, ngx, ngy, ngz, nsx, nsy, nsz = surface1(v0, e1, e2, fn, vn, faces, smooth_n, pr, np.float64(hu[i]),
                                                                  np.float64(hv[i]))
        em = prim_em[pr]
        if count_emission and em >= 0:
            front = (-dx) * nsx + (-dy) * nsy + (-dz) * nsz > 0
            r0 = em_rad[em, 0] if front else 0.0
            r1 = em_rad[em, 1] if front else 0.0
            r2 = em_rad[em, 2] if front else 0.0
            pdf_em = hit_emitter_pdf1(delta_prev[i], p_prev[i, 0], p_prev[i, 1], p_prev[i, 2], px, py, pz,
                                      ngx, ngy, ngz, sel_pmf[em], em_area[em])
            w = power_heuristic1(pdf_prev[i], pdf_em)
            L[ln, 0] += b0 * r0 * w
            L[ln, 1] += b1 * r1 * w
            L[ln, 2] += b2 * r2 * w
        if not cont:
            continue
        # ----- Scattering at the hit -----
        b = prim_bsdf[pr]
        eta_i = eta[i]
        wix, wiy, wiz = -dx, -dy, -dz
        sx, sy, sz, tx, ty, tz = build_frame1(nsx, nsy, nsz)
        key = lane_key(seed, ln, depth)
        a0, a1, a2 = hit_texture1(X, faces, b, pr, np.float64(hu[i]), np.float64(hv[i]))
        b0, b1, b2 = b0 * a0, b1 * a1, b2 * a2
        if do_nee and smooth[b]:
            c0, c1, c2, live, ox, oy, oz, lx, ly, lz, far = nee1(
                E, B, b, px, py, pz, ngx, ngy, ngz, nsx, nsy, nsz, sx, sy, sz, tx, ty, tz, wix, wiy, wiz,
                uniform1(key, 0), uniform1(key, 1), uniform1(key, 2), True, False)
            if live:
                n_sh = push_shadow1(n_sh, so32, sd32, sfar, slane, sc, ox, oy, oz, lx, ly, lz, far, ln,
                                    b0 * c0, b1 * c1, b2 * c2)
        (dx, dy, dz, b0, b1, b2, e, pdf, bs_delta, keep, bad) = continue_path1(
            types, P, T, b, wix, wiy, wiz, sx, sy, sz, tx, ty, tz, nsx, nsy, nsz, key, b0, b1, b2, eta_i,
            depth, rr_depth)
        if bad:
            n_bad += 1
        if not keep:
            continue
        j = n_next
        lane[j] = ln
        beta[j, 0], beta[j, 1], beta[j, 2] = b0, b1, b2
        eta[j] = e
        push_ray1(j, d, o32, d32, p_prev, pdf_prev, delta_prev, px, py, pz, ngx, ngy, ngz, dx, dy, dz, pdf,
                  bs_delta)
        n_next += 1
    return n_next, n_sh, n_bad


@kernel(_nrt=False)
def k_shadow_add(L, n, occ, slane, sc):
    """Add the contributions of the shadow rays that reached their light (``occ < 0``)."""
    for j in range(n):
        if occ[j] < 0:
            ln = slane[j]
            L[ln, 0] += sc[j, 0]
            L[ln, 1] += sc[j, 1]
            L[ln, 2] += sc[j, 2]


# ---- Batched helpers behind the public functions ----------------------------------------------

@kernel(inline="always")
def camera_ray1(R, org, tan_x, tan_y, near, far, sx, sy):
    """``Camera.generate_rays`` at film position ``(sx, sy)`` in [0, 1)²: direction, origin on the
    near plane and the distance to the far plane."""
    x = -(2.0 * sx - 1.0) * tan_x
    y = -(2.0 * sy - 1.0) * tan_y
    inv_len = 1.0 / math.sqrt(x * x + y * y + 1.0)
    x, y, z = x * inv_len, y * inv_len, inv_len
    dist_near = near / inv_len
    dx = x * R[0, 0] + y * R[0, 1] + z * R[0, 2]
    dy = x * R[1, 0] + y * R[1, 1] + z * R[1, 2]
    dz = x * R[2, 0] + y * R[2, 1] + z * R[2, 2]
    return (dx, dy, dz, org[0] + dx * dist_near, org[1] + dy * dist_near, org[2] + dz * dist_near,
            far / inv_len - dist_near)


@kernel(_nrt=False)
def _camera_into(R, org, tan_x, tan_y, width, film, near, far, pix, r1, r2, o, d, tmax):
    """``film``: ``(film width, film height, crop x, crop y)`` (``Camera``'s crop window)."""
    for i in range(pix.shape[0]):
        sx = (film[2] + ((pix[i] % width) + r1[i])) / film[0]
        sy = (film[3] + ((pix[i] // width) + r2[i])) / film[1]
        d[i, 0], d[i, 1], d[i, 2], o[i, 0], o[i, 1], o[i, 2], tmax[i] = camera_ray1(R, org, tan_x, tan_y, near, far,
                                                                                   sx, sy)


@kernel(_nrt=False)
def _camera_paths_into(R, org, tan_x, tan_y, width, height, film, near, far, far_max, start, count, n_pix, seed,
                       lane, beta, eta, p_prev, pdf_prev, delta_prev, d, o32, d32, farr):
    """Work items ``start .. start + count − 1`` (item ``i`` is pixel ``i % n_pix`` of the
    ``width × height`` image, ``film`` as in :func:`_camera_into`): jittered camera rays (uniforms 0
    and 1 of depth 0 of lane ``i − start``, as ``_render_block`` drew them with
    :func:`lane_uniforms`) straight into ``trace_paths``' workspace, with its camera-ray path state."""
    pix = start % n_pix
    px, py = pix % width, pix // width      # stepped along, no integer division per ray
    for k in range(count):
        key = lane_key(seed, k, 0)
        sx = (film[2] + (px + uniform1(key, 0))) / film[0]
        sy = (film[3] + (py + uniform1(key, 1))) / film[1]
        px += 1
        if px == width:
            px = 0
            py += 1
            if py == height:
                py = 0
        dx, dy, dz, ox, oy, oz, tmax = camera_ray1(R, org, tan_x, tan_y, near, far, sx, sy)
        d[k, 0], d[k, 1], d[k, 2] = dx, dy, dz
        d32[k, 0], d32[k, 1], d32[k, 2] = dx, dy, dz
        o32[k, 0], o32[k, 1], o32[k, 2] = ox, oy, oz
        farr[k] = min(tmax, far_max)
        lane[k] = k
        beta[k, 0] = beta[k, 1] = beta[k, 2] = 1.0
        eta[k] = 1.0
        p_prev[k, 0] = p_prev[k, 1] = p_prev[k, 2] = 0.0
        pdf_prev[k] = 1.0
        delta_prev[k] = True


def k_camera_paths(camera, start, count, n_pix, seed, ws, far_max):
    """Camera rays of work items ``start ..`` into the path tracer's workspace ``ws`` (compiled,
    no temporaries): the same rays and path state as ``k_camera_rays`` + ``trace_paths``' set-up."""
    tx, ty = camera.tan_half_fov
    _camera_paths_into(np.ascontiguousarray(camera.to_world[:3, :3], np.float64), _f64(camera.origin), float(tx),
                       float(ty), int(camera.width), int(camera.height), _film(camera), float(camera.near_clip),
                       float(camera.far_clip), float(far_max), int(start), int(count), int(n_pix), np.uint64(seed),
                       ws.lane, ws.beta, ws.eta, ws.p_prev, ws.pdf_prev, ws.delta_prev, ws.d, ws.o32, ws.d32, ws.far)


def _film(camera):
    """``(film width, film height, crop x, crop y)`` as floats for the camera kernels."""
    return np.array([camera.film_width, camera.film_height, camera.crop_x, camera.crop_y], np.float64)


def k_camera_rays(camera, pixel_index, r1, r2):
    """``Camera.generate_rays(pixel % W + r1, pixel // W + r2)`` compiled (``W``: the image width, the
    crop window's): ``(o, d, tmax)``."""
    n = len(pixel_index)
    o, d, tmax = np.empty((n, 3)), np.empty((n, 3)), np.empty(n)
    tx, ty = camera.tan_half_fov
    _camera_into(np.ascontiguousarray(camera.to_world[:3, :3], np.float64), _f64(camera.origin), float(tx), float(ty),
                 int(camera.width), _film(camera), float(camera.near_clip), float(camera.far_clip),
                 np.ascontiguousarray(pixel_index, np.int64), _f64(r1), _f64(r2), o, d, tmax)
    return o, d, tmax


@kernel(_nrt=False)
def _surface_into(G, prim, u, v, p, ng, ns, shape, bsdf, emitter):
    v0, e1, e2, fn, vn, faces, smooth_n, prim_bsdf, prim_em, prim_shape = G
    nf = v0.shape[0]
    for i in range(prim.shape[0]):
        pr = prim[i]
        valid = pr >= 0
        if not valid:
            if nf == 0:
                continue
            pr = 0
        px, py, pz, ngx, ngy, ngz, nsx, nsy, nsz = surface1(v0, e1, e2, fn, vn, faces, smooth_n, pr, u[i], v[i])
        if not valid:
            nsx, nsy, nsz = ngx, ngy, ngz
        p[i, 0], p[i, 1], p[i, 2] = px, py, pz
        ng[i, 0], ng[i, 1], ng[i, 2] = ngx, ngy, ngz
        ns[i, 0], ns[i, 1], ns[i, 2] = nsx, nsy, nsz
        if valid:
            shape[i] = prim_shape[pr]
            bsdf[i] = prim_bsdf[pr]
            emitter[i] = prim_em[pr]


def k_surface(G, prim, u, v):
    """``Scene.surface_interaction`` arrays: ``(p, ng, ns, shape, bsdf, emitter)`` (misses: the
    values of triangle 0 for ``p``/normals, -1 for the ids, as the numpy version)."""
    n = len(prim)
    out = (np.zeros((n, 3)), np.zeros((n, 3)), np.zeros((n, 3)), np.full(n, -1, np.int32),
           np.full(n, -1, np.int32), np.full(n, -1, np.int32))
    _surface_into(G, _i32(prim), _f64(u), _f64(v), *out)
    return out


@kernel(_nrt=False)
def _emitter_sample_into(E, p, u_sel, u2, wi, dist, weight, pdf, delta, q, nq, idx):
    em_type, sel_pmf, sel_cdf, em_rad, em_pos, em_area, tri_off, tri_cdf, tri_area, tv0, te1, te2, tn, _env = E
    for i in range(p.shape[0]):
        r = emitter_sample1(em_type, sel_pmf, sel_cdf, em_rad, em_pos, em_area, tri_off, tri_cdf, tri_area, tv0, te1, te2, tn,
                            p[i, 0], p[i, 1], p[i, 2], u_sel[i], u2[i, 0], u2[i, 1])
        wi[i, 0], wi[i, 1], wi[i, 2], dist[i] = r[0], r[1], r[2], r[3]
        weight[i, 0], weight[i, 1], weight[i, 2], pdf[i], delta[i] = r[4], r[5], r[6], r[7], r[8]
        q[i, 0], q[i, 1], q[i, 2] = r[9], r[10], r[11]
        nq[i, 0], nq[i, 1], nq[i, 2] = r[12], r[13], r[14]
        idx[i] = r[15]


def k_emitter_sample(E, p, u_sel, u2):
    """``EmitterSet.sample`` for a batch: ``(wi, dist, weight, pdf, delta, q, nq, emitter)``
    (tests compare it with the numpy version)."""
    n = len(p)
    out = (np.zeros((n, 3)), np.zeros(n), np.zeros((n, 3)), np.zeros(n), np.zeros(n, bool), np.zeros((n, 3)),
           np.zeros((n, 3)), np.zeros(n, np.int64))
    if n and len(E[0]):
        _emitter_sample_into(E, _f64(p), _f64(u_sel), _f64(u2), *out)
    return out


@kernel(_nrt=False)
def _nee_into(E, B, p, ng, ns, bsdf_ids, wi, u_sel, u2, mis, active, L, lanes, so, sd, sf):
    smooth = B[3]
    m = 0
    for i in range(p.shape[0]):
        b = bsdf_ids[i]
        if not (active[i] and smooth[b]):
            continue
        nx, ny, nz = ns[i, 0], ns[i, 1], ns[i, 2]
        sx, sy, sz, tx, ty, tz = build_frame1(nx, ny, nz)
        c0, c1, c2, live, ox, oy, oz, lx, ly, lz, far = nee1(
            E, B, b, p[i, 0], p[i, 1], p[i, 2], ng[i, 0], ng[i, 1], ng[i, 2], nx, ny, nz, sx, sy, sz, tx, ty, tz,
            wi[i, 0], wi[i, 1], wi[i, 2], u_sel[i], u2[i, 0], u2[i, 1], mis, True)
        L[i, 0], L[i, 1], L[i, 2] = c0, c1, c2
        if live:
            lanes[m] = i
            so[m, 0], so[m, 1], so[m, 2] = ox, oy, oz
            sd[m, 0], sd[m, 1], sd[m, 2] = lx, ly, lz
            sf[m] = far
            m += 1
    return m


def k_nee_batch(E, B, p, ng, ns, bsdf_ids, wi, u_sel, u2, mis, active):
    """``shade_nee`` before visibility: contributions ``(n, 3)`` and the shadow rays of the live
    lanes ``(lanes, o32, d32, far32, count)``."""
    n = len(p)
    L, lanes = np.zeros((n, 3)), np.zeros(n, np.int64)
    so, sd, sf = np.zeros((n, 3), np.float32), np.zeros((n, 3), np.float32), np.zeros(n, np.float32)
    m = 0
    if len(E[0]):
        m = _nee_into(E, B, _f64(p), _f64(ng), _f64(ns), _i32(bsdf_ids), _f64(wi), _f64(u_sel), _f64(u2), bool(mis),
                      np.ascontiguousarray(active, bool), L, lanes, so, sd, sf)
    return L, lanes, so, sd, sf, m


@kernel(_nrt=False)
def _sample_world_into(B, bsdf_ids, ns, wi, u1, u2, wo, weight, pdf, eta, delta, valid):
    types, P, T, _smooth = B
    for i in range(bsdf_ids.shape[0]):
        nx, ny, nz = ns[i, 0], ns[i, 1], ns[i, 2]
        sx, sy, sz, tx, ty, tz = build_frame1(nx, ny, nz)
        ax, ay, az = to_local1(wi[i, 0], wi[i, 1], wi[i, 2], sx, sy, sz, tx, ty, tz, nx, ny, nz)
        r = bsdf_sample(types, P, T, bsdf_ids[i], ax, ay, az, u1[i], u2[i, 0], u2[i, 1])
        wx, wy, wz = to_world1(r[0], r[1], r[2], sx, sy, sz, tx, ty, tz, nx, ny, nz)
        wo[i, 0], wo[i, 1], wo[i, 2] = wx, wy, wz
        weight[i, 0], weight[i, 1], weight[i, 2] = r[3], r[4], r[5]
        pdf[i], eta[i], delta[i], valid[i] = r[6], r[7], r[8], r[9]


def k_sample_world(B, bsdf_ids, ns, wi, u1, u2):
    """``sample_bsdf_world``: ``(wo_world, weight, pdf, eta, delta, valid)``."""
    out = _sample_outputs(len(bsdf_ids))
    _sample_world_into(B, _i32(bsdf_ids), _f64(ns), _f64(wi), _f64(u1), _f64(u2), *out)
    return out


@kernel(_nrt=False)
def _eval_world_into(B, bsdf_ids, ns, wi, wo, f, pdf):
    types, P, T, smooth = B
    for i in range(bsdf_ids.shape[0]):
        b = bsdf_ids[i]
        if not smooth[b]:
            continue
        nx, ny, nz = ns[i, 0], ns[i, 1], ns[i, 2]
        sx, sy, sz, tx, ty, tz = build_frame1(nx, ny, nz)
        ax, ay, az = to_local1(wi[i, 0], wi[i, 1], wi[i, 2], sx, sy, sz, tx, ty, tz, nx, ny, nz)
        bx, by, bz = to_local1(wo[i, 0], wo[i, 1], wo[i, 2], sx, sy, sz, tx, ty, tz, nx, ny, nz)
        f0, f1, f2, p = bsdf_eval_pdf(types, P, T, b, ax, ay, az, bx, by, bz)
        f[i, 0], f[i, 1], f[i, 2], pdf[i] = f0, f1, f2, p


def k_eval_world(B, bsdf_ids, ns, wi, wo):
    """``eval_bsdf_world``: ``(f·|cos θo| (n, 3), pdf (n,))`` for world-space direction pairs."""
    n = len(bsdf_ids)
    f, pdf = np.zeros((n, 3)), np.zeros(n)
    _eval_world_into(B, _i32(bsdf_ids), _f64(ns), _f64(wi), _f64(wo), f, pdf)
    return f, pdf
