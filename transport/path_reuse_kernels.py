"""Compiled kernels of path-reuse pass 2 (neighbour gather, SMIS pair terms), numba.

Everything here computes the same numbers as the numpy code of ``transport.path_reuse_pass`` and
``estimators.path_reuse`` (tests compare them on random records); the kernels only change how the
work is organised:

* :func:`gather_ball` — the capped random neighbourhoods of ``gather_neighbours`` from a hashed
  uniform grid: by default each grid cell's 27-cell neighbourhood is listed once, sorted by the
  records' random keys, and every query of the cell takes the first ``cap − 1`` records within
  its radius that pass the prefix-only mask (with ``candidates``: an exact k-nearest search in
  Chebyshev rings first);
* :func:`smis_ball` / :func:`smis_groups` — the SMIS numerators and denominators (eq. 17) with the
  BSDF values and pdfs of the pr_* materials compiled (:func:`bsdf_table`). The ball variant works
  *per sample* ``j``: the technique term ``q_k(z_j)`` (and, exact, its shadow ray
  ``V(x_k, z_j)``) does not depend on the query ``i``, so it is evaluated once per distinct pair
  ``(k, j)`` over all queries that reuse ``j`` — the same estimator with about a tenth (K=16) to a
  fifteenth (K=32) of the per-query ``|S_i|² − |S_i|`` pdf evaluations and shadow rays, since
  nearby queries share most of their neighbours (one random key per record).

Kernels run on :func:`run_threads` (a thread pool; numba releases the GIL): work items write
disjoint output rows and every sum runs in a fixed order, so results do not depend on the schedule.
The exact variants trace one part's shadow rays on the calling thread (rays set up on the pool)
while the pool runs the kernels of the neighbouring parts (pipelined; embreex releases the GIL
for part of each call: two threads trace 1.4–1.6× as fast as one).
No randomness inside kernels: the gather's random keys are drawn by the caller's Generator.
"""
from __future__ import annotations

import math
from concurrent.futures import ThreadPoolExecutor

import numpy as np

from .embree_packets import packet_blocked, packet_lane, packet_trace
from .jit import kernel
from .bsdf_kernels import fresnel_conductor1
from .sampling_kernels import build_frame1
from .rays import _MISS_T, RAY_EPSILON, SHADOW_EPSILON, Tracer

_FAR = _MISS_T / 10            # Tracer.occluded's clamp of tmax

__all__ = ["bsdf_table", "gather_ball", "mask_rows", "neighbour_mean", "smis_ball", "smis_groups",
           "run_threads"]

_POOL: dict[int, ThreadPoolExecutor] = {}


def run_threads(fn, arg_list, workers: int | None = None) -> list:
    """``[fn(*args) for args in arg_list]`` on ``transport.parallel.default_workers()`` threads."""
    from .parallel import default_workers
    workers = default_workers() if workers is None else workers
    if workers <= 1 or len(arg_list) <= 1:
        return [fn(*a) for a in arg_list]
    pool = _executor(workers)
    return [f.result() for f in [pool.submit(fn, *a) for a in arg_list]]


def _executor(workers: int) -> ThreadPoolExecutor:
    pool = _POOL.get(workers)
    if pool is None:
        pool = _POOL[workers] = ThreadPoolExecutor(workers)
    return pool


def _spans(n: int, parts: int) -> list[tuple[int, int]]:
    b = np.linspace(0, n, parts + 1).astype(np.int64)
    return [(int(b[i]), int(b[i + 1])) for i in range(parts) if b[i + 1] > b[i]]


def _parts(n: int, per: int = 4096) -> int:
    from .parallel import default_workers
    w = default_workers()
    return max(1, min(4 * w, -(-n // per))) if w > 1 else 1


# =============================================================================================
# BSDFs: table and scalar evaluation (Mitsuba's diffuse, roughconductor, twosided)
# =============================================================================================

T_NONE, T_DIFFUSE, T_ROUGHCONDUCTOR, T_TWOSIDED = 0, 1, 2, 3


def bsdf_table(bsdfs):
    """``(itab (m, 4) int64, ftab (m, 14) float64)`` for the kernels, or None if a smooth BSDF is
    of a kind they do not know (then the numpy path is used).

    Row ``b`` is ``scene.bsdfs[b]``; a ``twosided`` row points at two extra rows (front, back).
    ``itab`` = (type, ggx, sample_visible, fresnel_none | front, back); ``ftab`` = (reflectance
    rgb, α_u, α_v, η rgb, k rgb, specular_reflectance rgb).
    """
    from .bsdfs import Diffuse, RoughConductor, TwoSided
    rows_i, rows_f = [], []

    def row(b):
        it, ft = np.zeros(4, np.int64), np.zeros(14)
        if type(b) is Diffuse:
            it[0] = T_DIFFUSE
            ft[0:3] = b._colour("reflectance")
        elif type(b) is RoughConductor:
            it[0] = T_ROUGHCONDUCTOR
            it[1] = b.distr.kind == "ggx"
            it[2] = bool(b.distr.sample_visible)
            eta, k = b._colour("eta"), b._colour("k")
            it[3] = bool(np.all(eta == 0.0) and np.all(k == 1.0))
            ft[3:5] = b.distr.alpha_u, b.distr.alpha_v
            ft[5:8], ft[8:11], ft[11:14] = eta, k, b._colour("specular_reflectance")
        elif not b.has_smooth:
            it[0] = T_NONE
        else:
            return None
        return it, ft

    extra = []
    for b in bsdfs:
        if type(b) is TwoSided:
            rows_i.append(np.array([T_TWOSIDED, 0, 0, 0], np.int64))
            rows_f.append(np.zeros(14))
            extra.append((len(rows_i) - 1, b.front, b.back))
            continue
        r = row(b)
        if r is None:
            return None
        rows_i.append(r[0])
        rows_f.append(r[1])
    for at, front, back in extra:
        for side, b in ((1, front), (2, back)):
            if type(b) is TwoSided:
                return None
            r = row(b)
            if r is None:
                return None
            rows_i[at][side] = len(rows_i)
            rows_i.append(r[0])
            rows_f.append(r[1])
    if not rows_i:
        return np.zeros((1, 4), np.int64), np.zeros((1, 14))
    return np.ascontiguousarray(rows_i), np.ascontiguousarray(rows_f)


@kernel
def _D(ggx, au, av, x, y, z):
    z2 = z * z
    if ggx:
        r = 1.0 / (math.pi * au * av * ((x / au) ** 2 + (y / av) ** 2 + z2) ** 2)
    else:
        r = math.exp(-((x / au) ** 2 + (y / av) ** 2) / z2) / (math.pi * au * av * z2 * z2)
    return r if r * z > 1e-20 else 0.0


@kernel
def _G1(ggx, au, av, vx, vy, vz, mx, my, mz):
    xy = (au * vx) ** 2 + (av * vy) ** 2
    if (vx * mx + vy * my + vz * mz) * vz <= 0.0:
        return 0.0
    if xy == 0.0:
        return 1.0
    tan2 = xy / (vz * vz)
    if ggx:
        return 2.0 / (1.0 + math.sqrt(1.0 + tan2))
    a = 1.0 / math.sqrt(tan2)
    if a >= 1.6:
        return 1.0
    a2 = a * a
    return (3.535 * a + 2.181 * a2) / (1.0 + 2.276 * a + 2.577 * a2)


@kernel(inline="always")
def _eval_local_one(itab, ftab, b, wix, wiy, wiz, wox, woy, woz, want_f, want_pdf):
    """``(f·cos θo rgb, pdf)`` of a one-sided row (diffuse / roughconductor / none), local frame
    (the roughconductor's f only ``want_f``, its pdf only ``want_pdf``, else 0)."""
    ty = itab[b, 0]
    if ty == 1:
        if wiz > 0.0 and woz > 0.0:
            p = woz / math.pi
            return ftab[b, 0] * p, ftab[b, 1] * p, ftab[b, 2] * p, p
        return 0.0, 0.0, 0.0, 0.0
    if ty != 2 or not (wiz > 0.0 and woz > 0.0):
        return 0.0, 0.0, 0.0, 0.0
    ggx, vis = itab[b, 1] != 0, itab[b, 2] != 0
    au, av = ftab[b, 3], ftab[b, 4]
    hx, hy, hz = wix + wox, wiy + woy, wiz + woz
    hn = math.sqrt(hx * hx + hy * hy + hz * hz)
    hx, hy, hz = hx / hn, hy / hn, hz / hn
    D = _D(ggx, au, av, hx, hy, hz)
    wih = wix * hx + wiy * hy + wiz * hz
    woh = wox * hx + woy * hy + woz * hz
    pdf = 0.0
    if want_pdf and wih > 0.0 and woh > 0.0:
        if vis:
            pdf = D * _G1(ggx, au, av, wix, wiy, wiz, hx, hy, hz) / (4.0 * wiz)
        else:
            pdf = D * hz / (4.0 * woh)
    if not want_f or D == 0.0:
        return 0.0, 0.0, 0.0, pdf
    G = _G1(ggx, au, av, wix, wiy, wiz, hx, hy, hz) * _G1(ggx, au, av, wox, woy, woz, hx, hy, hz)
    s = D * G / (4.0 * wiz)
    if itab[b, 3] != 0:
        return s * ftab[b, 11], s * ftab[b, 12], s * ftab[b, 13], pdf
    return (s * (ftab[b, 11] * fresnel_conductor1(wih, ftab[b, 5], ftab[b, 8])),
            s * (ftab[b, 12] * fresnel_conductor1(wih, ftab[b, 6], ftab[b, 9])),
            s * (ftab[b, 13] * fresnel_conductor1(wih, ftab[b, 7], ftab[b, 10])), pdf)


@kernel(inline="always")
def _eval_local(itab, ftab, b, wix, wiy, wiz, wox, woy, woz, want_f, want_pdf=True):
    """:func:`_eval_local_one` with ``twosided`` rows resolved (back side: z flipped)."""
    if itab[b, 0] == 3:
        if wiz > 0.0:
            return _eval_local_one(itab, ftab, itab[b, 1], wix, wiy, wiz, wox, woy, woz, want_f, want_pdf)
        if wiz < 0.0:
            return _eval_local_one(itab, ftab, itab[b, 2], wix, wiy, -wiz, wox, woy, -woz, want_f, want_pdf)
        return 0.0, 0.0, 0.0, 0.0
    return _eval_local_one(itab, ftab, b, wix, wiy, wiz, wox, woy, woz, want_f, want_pdf)


@kernel(inline="always")
def _eval_world(itab, ftab, b, fr, nx, ny, nz, ix, iy, iz, ox, oy, oz):
    """``eval_bsdf_world``'s f for one lane (frame ``fr`` = (s, t) of the normal ``n``); the pdf
    returned is not computed (0) for roughconductor rows: no caller needs it."""
    sx, sy, sz, tx, ty, tz = fr
    return _eval_local(itab, ftab, b,
                       ix * sx + iy * sy + iz * sz, ix * tx + iy * ty + iz * tz, ix * nx + iy * ny + iz * nz,
                       ox * sx + oy * sy + oz * sz, ox * tx + oy * ty + oz * tz, ox * nx + oy * ny + oz * nz,
                       True, False)


@kernel(inline="always")
def _eval_x(itab, ftab, kinds, albedo, b, ns, frame, i, ix, iy, iz, ox, oy, oz):
    """``SceneBSDF.eval_pdf``'s f for record ``i``'s BSDF ``b`` (cosine-only kinds in closed form; the
    pdf only for those)."""
    nx, ny, nz = ns[i, 0], ns[i, 1], ns[i, 2]
    kd = kinds[b]
    if kd != 0:
        ci = nx * ix + ny * iy + nz * iz
        co = nx * ox + ny * oy + nz * oz
        ok = (ci > 0 and co > 0) if kd == 1 else ci * co > 0
        if not ok:
            return 0.0, 0.0, 0.0, 0.0
        p = abs(co) / math.pi
        return albedo[b, 0] * p, albedo[b, 1] * p, albedo[b, 2] * p, p
    fr = (frame[i, 0, 0], frame[i, 0, 1], frame[i, 0, 2], frame[i, 1, 0], frame[i, 1, 1], frame[i, 1, 2])
    return _eval_world(itab, ftab, b, fr, nx, ny, nz, ix, iy, iz, ox, oy, oz)


@kernel(inline="always")
def _suffix_R(itab, ftab, kinds, albedo, z_bsdf, z_ns, nee_wo, nee_w, cont_wo, cont_L, j, wx, wy, wz):
    """``suffix_radiance`` of suffix ``j`` for the incoming direction ``w`` with
    ``SceneBSDF.eval_pdf`` (caller checks ``z_hit & ~z_delta``)."""
    b = z_bsdf[j]
    nx, ny, nz = z_ns[j, 0], z_ns[j, 1], z_ns[j, 2]
    if kinds[b] != 0:
        a0, a1, a2, _ = _f_closed(kinds, albedo, b, nx, ny, nz, wx, wy, wz, nee_wo[j, 0], nee_wo[j, 1], nee_wo[j, 2])
        c0, c1, c2, _ = _f_closed(kinds, albedo, b, nx, ny, nz, wx, wy, wz, cont_wo[j, 0], cont_wo[j, 1],
                                  cont_wo[j, 2])
    else:
        fr = build_frame1(nx, ny, nz)
        a0, a1, a2, _ = _eval_world(itab, ftab, b, fr, nx, ny, nz, wx, wy, wz, nee_wo[j, 0], nee_wo[j, 1],
                                    nee_wo[j, 2])
        c0, c1, c2, _ = _eval_world(itab, ftab, b, fr, nx, ny, nz, wx, wy, wz, cont_wo[j, 0], cont_wo[j, 1],
                                    cont_wo[j, 2])
    return (a0 * nee_w[j, 0] + c0 * cont_L[j, 0], a1 * nee_w[j, 1] + c1 * cont_L[j, 1],
            a2 * nee_w[j, 2] + c2 * cont_L[j, 2])


@kernel(inline="always")
def _q_closed(kinds, bsdf, ns, cos_i, k, Dx, Dy, Dz, d2, bn):
    """``_technique_pdf_area`` for one technique ``k`` (``D = z − x_k``, ``bn = |m_z·D|``) where
    ``x_k``'s BSDF is cosine-only (closed form); ``−1`` for any other BSDF (:func:`_q_general`).
    Kept apart so that the hot loops stay small."""
    kd = kinds[bsdf[k]]
    if kd == 0:
        return -1.0
    a = Dx * ns[k, 0] + Dy * ns[k, 1] + Dz * ns[k, 2]
    ci = cos_i[k]
    if kd == 1:
        v = a if (ci > 0 and a > 0) else 0.0
    else:
        v = abs(a) if ci * a > 0 else 0.0
    dd = d2 if d2 > 0 else np.inf
    return v * bn * (1.0 / (math.pi * dd ** 2))


@kernel(_nrt=False)
def _technique_consts(itab, ftab, kinds, bsdf, wo_loc, tb, tq):
    """Per technique ``k``, what its GGX visible-normal pdf needs besides the new direction
    (:func:`_q_general`): ``tb[k]`` the one-sided row (``twosided`` resolved by the side of
    ``ω_o^k``), −1 where the pdf is 0 for every direction, −2 for cosine-only BSDFs (closed form)
    and −3 for other rows (general path); ``tq[k]`` = ``(G1(ω_o)/(4 cos θ_o), 1/α_u², 1/α_v²,
    1/(π α_u α_v), side)``. ``G1(ω_o, h)`` is ``G1(ω_o)`` wherever the pdf is non-zero
    (``ω_o·h > 0``), so it is computed once per technique."""
    for k in range(len(bsdf)):
        b = bsdf[k]
        if kinds[b] != 0:
            tb[k] = -2
            continue
        side = 1.0
        if itab[b, 0] == T_TWOSIDED:
            if wo_loc[k, 2] > 0.0:
                b = itab[b, 1]
            elif wo_loc[k, 2] < 0.0:
                b = itab[b, 2]
                side = -1.0
            else:
                tb[k] = -1
                continue
        if itab[b, 0] != T_ROUGHCONDUCTOR or itab[b, 1] == 0 or itab[b, 2] == 0:
            tb[k] = -1 if itab[b, 0] == T_NONE else -3
            continue
        wx, wy, wz = wo_loc[k, 0], wo_loc[k, 1], side * wo_loc[k, 2]
        if not wz > 0.0:
            tb[k] = -1
            continue
        au, av = ftab[b, 3], ftab[b, 4]
        tb[k] = b
        tq[k, 0] = _G1(True, au, av, wx, wy, wz, 0.0, 0.0, 1.0) / (4.0 * wz)
        tq[k, 1] = 1.0 / (au * au)
        tq[k, 2] = 1.0 / (av * av)
        tq[k, 3] = 1.0 / (math.pi * au * av)
        tq[k, 4] = side


@kernel(inline="always")
def _q_general(itab, ftab, bsdf, frame, wo_loc, tb, tq, k, Dx, Dy, Dz, d2, bn):
    """The same term for any BSDF: its pdf in ``x_k``'s local frame. GGX with visible normals
    (the pr_* glossy materials) from the per-technique constants of :func:`_technique_consts`:
    the half vector unnormalised (``dist·(ω_o + ω)``), one square root and two divisions."""
    if not d2 > 0:
        return 0.0
    row = tb[k]
    if row == -1:
        return 0.0
    dist = math.sqrt(d2)
    if row >= 0:
        sd = tq[k, 4]
        lx = frame[k, 0, 0] * Dx + frame[k, 0, 1] * Dy + frame[k, 0, 2] * Dz
        ly = frame[k, 1, 0] * Dx + frame[k, 1, 1] * Dy + frame[k, 1, 2] * Dz
        lz = sd * (frame[k, 2, 0] * Dx + frame[k, 2, 1] * Dy + frame[k, 2, 2] * Dz)
        if not lz > 0.0:
            return 0.0
        wx, wy, wz = wo_loc[k, 0], wo_loc[k, 1], sd * wo_loc[k, 2]
        hx, hy, hz = wx * dist + lx, wy * dist + ly, wz * dist + lz
        if not (wx * hx + wy * hy + wz * hz > 0.0 and lx * hx + ly * hy + lz * hz > 0.0):
            return 0.0
        hn2 = hx * hx + hy * hy + hz * hz
        t = hx * hx * tq[k, 1] + hy * hy * tq[k, 2] + hz * hz
        # D(h/|h|) = 1 / (π α_u α_v (t/|h|²)²); Mitsuba drops D where D·cos θ_h <= 1e-20.
        D = tq[k, 3] * hn2 * hn2 / (t * t)
        if not D * D * hz * hz > 1e-40 * hn2:
            return 0.0
        return D * tq[k, 0] * bn / (dist * d2)
    ux, uy, uz = Dx / dist, Dy / dist, Dz / dist
    lx = frame[k, 0, 0] * ux + frame[k, 0, 1] * uy + frame[k, 0, 2] * uz
    ly = frame[k, 1, 0] * ux + frame[k, 1, 1] * uy + frame[k, 1, 2] * uz
    lz = frame[k, 2, 0] * ux + frame[k, 2, 1] * uy + frame[k, 2, 2] * uz
    _, _, _, p = _eval_local(itab, ftab, bsdf[k], wo_loc[k, 0], wo_loc[k, 1], wo_loc[k, 2], lx, ly, lz, False)
    return p * bn / dist / d2


# =============================================================================================
# Neighbour gather on a hashed grid
# =============================================================================================

@kernel(inline="always")
def _hash(cx, cy, cz, mask):
    h = (cx * 73856093) ^ (cy * 19349663) ^ (cz * 83492791)
    return h & mask


@kernel
def _grid_build(x, rows, h, mask):
    """Records ``rows`` sorted by hash bucket: ``(start (T+1), cells, positions, record ids)``, the
    last three in bucket order (a bucket's records are contiguous in memory)."""
    m = len(rows)
    cells = np.empty((m, 3), np.int64)
    cnt = np.zeros(mask + 2, np.int64)
    bucket = np.empty(m, np.int64)
    for r in range(m):
        i = rows[r]
        for c in range(3):
            cells[r, c] = np.int64(math.floor(x[i, c] / h))
        bk = _hash(cells[r, 0], cells[r, 1], cells[r, 2], mask)
        bucket[r] = bk
        cnt[bk + 1] += 1
    for b in range(mask + 1):
        cnt[b + 1] += cnt[b]
    fill = cnt[:-1].copy()
    sc = np.empty((m, 3), np.int64)
    sx = np.empty((m, 3))
    sj = np.empty(m, np.int64)
    for r in range(m):
        s = fill[bucket[r]]
        fill[bucket[r]] += 1
        for c in range(3):
            sc[s, c] = cells[r, c]
            sx[s, c] = x[rows[r], c]
        sj[s] = rows[r]
    return cnt, sc, sx, sj


@kernel(inline="always")
def _select(bd, bj, c, kc):
    """Move the ``kc`` smallest ``(bd, bj)`` (ties by ``bj``) of ``bd[:c]`` to the front, in place
    (quickselect, median-of-three pivot)."""
    lo, hi = 0, c - 1
    while hi > lo:
        mid = (lo + hi) // 2
        # median of three as the pivot
        a, b, m = (bd[lo], bj[lo]), (bd[mid], bj[mid]), (bd[hi], bj[hi])
        if a > b:
            a, b = b, a
        if b > m:
            b = m
            if a > b:
                b = a
        pd, pj = b
        i, j = lo, hi
        while i <= j:
            while bd[i] < pd or (bd[i] == pd and bj[i] < pj):
                i += 1
            while bd[j] > pd or (bd[j] == pd and bj[j] > pj):
                j -= 1
            if i <= j:
                bd[i], bd[j] = bd[j], bd[i]
                bj[i], bj[j] = bj[j], bj[i]
                i += 1
                j -= 1
        if kc - 1 <= j:
            hi = j
        elif kc - 1 >= i:
            lo = i
        else:
            break


@kernel(_nrt=False)
def _gather_rows(x, rows, radius, start, cells, sx, sj_, h, mask, lo, hi, kc, cap, keys, key, use_key, nrm,
                 min_cos, use_nrm, out, bd, bj, ak, aj, r0, r1):
    """Queries ``rows[r0:r1]``: the ``kc`` nearest records within ``r_i`` (self included, as a
    k-nearest query does); masked; the ``cap − 1`` with the smallest random keys ``keys[j]``.
    ``bd``, ``bj`` (``4 kc + 64``) and ``ak``, ``aj`` (``kc``) are the caller's scratch."""
    B = len(bd)
    m = min(cap - 1, kc)
    m_rec = len(rows)
    for r in range(r0, r1):
        i = rows[r]
        ri = radius[i]
        out[i, 0] = i
        if ri <= 0:
            continue
        bound = ri * ri
        xi0, xi1, xi2 = x[i, 0], x[i, 1], x[i, 2]
        c0 = np.int64(math.floor(xi0 / h))
        c1 = np.int64(math.floor(xi1 / h))
        c2 = np.int64(math.floor(xi2 / h))
        # Rings beyond this one hold no record (the records' bounding box is covered).
        last = max(xi0 - lo[0], hi[0] - xi0, xi1 - lo[1], hi[1] - xi1, xi2 - lo[2], hi[2] - xi2)
        ring_last = np.int64(last / h) + 1
        c = 0
        full = False                      # the buffer holds kc records and bound is the kc-th distance²
        ring = 0
        while True:
            if ring > 0 and (2 * ring + 1) ** 3 - (2 * ring - 1) ** 3 > m_rec:
                # A ring of more cells than records (sparse records, huge radius): scan them all.
                c = 0
                full = False
                bound = ri * ri
                for s in range(m_rec):
                    e0, e1, e2 = sx[s, 0] - xi0, sx[s, 1] - xi1, sx[s, 2] - xi2
                    d2 = e0 * e0 + e1 * e1 + e2 * e2
                    if d2 < bound or (full and d2 == bound):
                        bd[c] = d2
                        bj[c] = sj_[s]
                        c += 1
                        if c == B:
                            _select(bd, bj, c, kc)
                            c = kc
                            full = True
                            bound = bd[0]
                            for p in range(1, kc):
                                bound = max(bound, bd[p])
                break
            for a in range(-ring, ring + 1):
                gx = c0 + a
                ex = max(0.0, gx * h - xi0, xi0 - (gx + 1) * h)
                for b in range(-ring, ring + 1):
                    gy = c1 + b
                    ey = max(0.0, gy * h - xi1, xi1 - (gy + 1) * h)
                    # the shell of the cube: every z where x or y is on its face, else the two faces
                    side = abs(a) == ring or abs(b) == ring
                    step = 1 if side else max(2 * ring, 1)
                    for g in range(-ring, ring + 1, step):
                        gz = c2 + g
                        ez = max(0.0, gz * h - xi2, xi2 - (gz + 1) * h)
                        if ex * ex + ey * ey + ez * ez >= bound:
                            continue          # the cell lies outside the search ball
                        bk = _hash(gx, gy, gz, mask)
                        for s in range(start[bk], start[bk + 1]):
                            if cells[s, 0] != gx or cells[s, 1] != gy or cells[s, 2] != gz:
                                continue
                            e0, e1, e2 = sx[s, 0] - xi0, sx[s, 1] - xi1, sx[s, 2] - xi2
                            d2 = e0 * e0 + e1 * e1 + e2 * e2
                            if d2 < bound or (full and d2 == bound):
                                bd[c] = d2
                                bj[c] = sj_[s]
                                c += 1
                                if c == B:    # keep the kc nearest so far; tighten the bound
                                    _select(bd, bj, c, kc)
                                    c = kc
                                    full = True
                                    bound = bd[0]
                                    for p in range(1, kc):
                                        bound = max(bound, bd[p])
            # Unvisited cells are at least ring·h away.
            reach = ring * h
            if reach >= ri or ring >= ring_last:
                break
            if c >= kc:
                _select(bd, bj, c, kc)
                c = kc
                full = True
                bound = bd[0]
                for p in range(1, kc):
                    bound = max(bound, bd[p])
                if bound <= reach * reach:
                    break
            ring += 1
        if c > kc:
            _select(bd, bj, c, kc)
            c = kc
        # The masked ones among the c nearest, by their record's random key: the m smallest keys
        # (ties by record index; in no particular order).
        na = 0
        for p in range(c):
            j = bj[p]
            if j == i:
                continue
            if use_key and key[j] != key[i]:
                continue
            if use_nrm and (nrm[i, 0] * nrm[j, 0] + nrm[i, 1] * nrm[j, 1] + nrm[i, 2] * nrm[j, 2]) < min_cos:
                continue
            ak[na] = keys[j]
            aj[na] = j
            na += 1
        if na > m:
            _select(ak, aj, na, m)
            na = m
        for p in range(na):
            out[i, 1 + p] = aj[p]


@kernel(inline="always")
def _sort_by_key(cand, ck, nc, out, tk, cnt):
    """``out[:nc]`` = ``cand[:nc]`` in ascending order of their keys ``ck`` (uniform in [0, 1)):
    a bucket sort into ``nc`` bins, then insertion sort within each bin (ties by ``cand``), so
    O(nc) on average. ``tk`` (keys) and ``cnt`` (``nc + 1`` counters) are scratch."""
    for b in range(nc + 1):
        cnt[b] = 0
    for p in range(nc):
        cnt[min(np.int64(ck[p] * nc), nc - 1) + 1] += 1
    for b in range(nc):
        cnt[b + 1] += cnt[b]
    for p in range(nc):
        b = min(np.int64(ck[p] * nc), nc - 1)
        q = cnt[b]
        cnt[b] += 1                       # after the scatter: cnt[b] = end of bin b
        tk[q] = ck[p]
        out[q] = cand[p]
    lo = 0
    for b in range(nc):
        hi = cnt[b]
        for p in range(lo + 1, hi):
            kq, cq = tk[p], out[p]
            q = p
            while q > lo and (tk[q - 1] > kq or (tk[q - 1] == kq and out[q - 1] > cq)):
                tk[q] = tk[q - 1]
                out[q] = out[q - 1]
                q -= 1
            tk[q] = kq
            out[q] = cq
        lo = hi


@kernel(_nrt=False)
def _gather_cells(radius, start, cells, sx, sj_, skey, b0, b1, mask, use_key, skk, snrm, min_cos,
                  use_nrm, out, cand, ck, ci_, tk, cnt, cx, cm):
    """The queries of buckets ``b0 ≤ b < b1`` (every record is a query): for each cell, the
    records of its 27 neighbouring cells (edge = the largest radius, so they hold every ball) are
    listed once and sorted by key, and copied in that order into contiguous rows (``cx``:
    position and, with ``use_nrm``, normal; ``cm``: slot, record, mask key); each query of the cell
    scans them in order, and the first ``m = cap − 1`` within ``r_i`` that pass the mask are exactly
    its ``m`` smallest keys (``out[i, 1:]``, ascending keys). ``cand``, ``ck``, ``ci_``, ``tk``,
    ``cnt``, ``cx`` (n, 6), ``cm`` (n, 3) are scratch of the size of the record set."""
    m = out.shape[1] - 1
    for bk in range(b0, b1):
        s0, s1 = start[bk], start[bk + 1]
        for s in range(s0, s1):
            gx, gy, gz = cells[s, 0], cells[s, 1], cells[s, 2]
            # A cell's queries are handled at its first slot in the bucket (a bucket rarely holds
            # more than one cell, so the search ends at once).
            first = True
            for t in range(s0, s):
                if cells[t, 0] == gx and cells[t, 1] == gy and cells[t, 2] == gz:
                    first = False
                    break
            if not first:
                continue
            # Candidates: the 27 cells around (gx, gy, gz).
            nc = 0
            for a in range(-1, 2):
                for b in range(-1, 2):
                    for c in range(-1, 2):
                        hx, hy, hz = gx + a, gy + b, gz + c
                        hb = _hash(hx, hy, hz, mask)
                        for t in range(start[hb], start[hb + 1]):
                            if cells[t, 0] == hx and cells[t, 1] == hy and cells[t, 2] == hz:
                                cand[nc] = t
                                ck[nc] = skey[t]
                                nc += 1
            _sort_by_key(cand, ck, nc, ci_, tk, cnt)
            for p in range(nc):
                t = ci_[p]
                cx[p, 0], cx[p, 1], cx[p, 2] = sx[t, 0], sx[t, 1], sx[t, 2]
                if use_nrm:
                    cx[p, 3], cx[p, 4], cx[p, 5] = snrm[t, 0], snrm[t, 1], snrm[t, 2]
                cm[p, 0], cm[p, 1] = t, sj_[t]
                cm[p, 2] = skk[t] if use_key else 0
            # The cell's queries.
            for q in range(s, s1):
                if cells[q, 0] != gx or cells[q, 1] != gy or cells[q, 2] != gz:
                    continue
                i = sj_[q]
                out[i, 0] = i
                ri = radius[i]
                if ri <= 0 or m == 0:
                    continue
                bound = ri * ri
                xi0, xi1, xi2 = sx[q, 0], sx[q, 1], sx[q, 2]
                ki = skk[q] if use_key else 0
                # Branch-free scan (a hit is a coin flip of ~20 %, so a branch per test mispredicts):
                # every candidate is written to the next free slot, which only a hit keeps.
                na = 0
                if use_nrm:
                    qn0, qn1, qn2 = snrm[q, 0], snrm[q, 1], snrm[q, 2]
                    for p in range(nc):
                        e0, e1, e2 = cx[p, 0] - xi0, cx[p, 1] - xi1, cx[p, 2] - xi2
                        hit = ((e0 * e0 + e1 * e1 + e2 * e2 < bound) & (cm[p, 0] != q) & (cm[p, 2] == ki)
                               & (qn0 * cx[p, 3] + qn1 * cx[p, 4] + qn2 * cx[p, 5] >= min_cos))
                        out[i, 1 + na] = cm[p, 1]
                        na += hit
                        if na == m:
                            break
                else:
                    for p in range(nc):
                        e0, e1, e2 = cx[p, 0] - xi0, cx[p, 1] - xi1, cx[p, 2] - xi2
                        hit = (e0 * e0 + e1 * e1 + e2 * e2 < bound) & (cm[p, 0] != q) & (cm[p, 2] == ki)
                        out[i, 1 + na] = cm[p, 1]
                        na += hit
                        if na == m:
                            break
                if na < m:
                    out[i, 1 + na] = -1   # the last candidate written was not a hit


def gather_ball(x, rows, radius, *, cap, kc, keys, key=None, normals=None, min_cos=-np.inf):
    """Neighbour table ``(n, cap)`` for the query rows ``rows`` (see ``gather_neighbours``).

    ``keys`` (n,) are the records' random subset keys; ``key`` (equal keys required) and
    ``normals``/``min_cos`` (``n_i·n_j >= min_cos``) the prefix-only mask. ``kc``: the number of
    nearest candidates the random subset is taken from, or None for every record within ``r_i``.
    """
    n = len(x)
    out = np.full((n, cap), -1, np.int64)
    rows = np.ascontiguousarray(rows, np.int64)
    out[rows, 0] = rows
    r = radius[rows]
    r_max = float(r.max())
    kk = np.zeros(1, np.int64) if key is None else np.ascontiguousarray(key, np.int64)
    nn = np.zeros((1, 3)) if normals is None else np.ascontiguousarray(normals, np.float64)
    keys = np.ascontiguousarray(keys, np.float64)
    if kc is None:
        # Cells of the largest radius (any edge >= every r_i works: 27 cells hold each ball), but
        # not so small against the coordinates that cell indices overflow; each record's slot in
        # bucket order carries what the scans read (positions, keys, mask keys, normals), so that
        # they stream through memory.
        h = max(r_max, 1e-9 * float(np.abs(x[rows]).max()))
        T = 1 << int(np.ceil(np.log2(max(2 * len(rows), 2))))
        start, cells, sx, sj = _grid_build(x, rows, h, T - 1)
        skk = kk[sj] if key is not None else kk
        snn = np.ascontiguousarray(nn[sj]) if normals is not None else nn
        skey = keys[sj]
        # Parts of about equal numbers of records, cut at bucket boundaries.
        cuts = np.searchsorted(start, np.linspace(0, len(rows), _parts(len(rows)) + 1)[1:-1])
        bounds = np.unique(np.concatenate([[0], cuts, [T]]))
        args = (radius, start, cells, sx, sj, skey)
        nr = len(rows)
        run_threads(_gather_cells, [args + (int(b0), int(b1), T - 1, key is not None, skk, snn,
                                            float(min_cos), normals is not None, out, np.empty(nr, np.int64),
                                            np.empty(nr), np.empty(nr, np.int64), np.empty(nr),
                                            np.empty(nr + 1, np.int64), np.empty((nr, 6)), np.empty((nr, 3), np.int64))
                                    for b0, b1 in zip(bounds[:-1], bounds[1:])])
        return out
    # Cell edge: the largest radius (27 cells per query), unless that puts far more than ~kc records
    # in a cell (a huge radius): then cells of about the kc-neighbour distance of uniform points on
    # the bounding box's surface, searched ring by ring.
    lo, hi = x[rows].min(axis=0), x[rows].max(axis=0)
    ext = np.maximum(hi - lo, 1e-12)
    area = 2.0 * (ext[0] * ext[1] + ext[1] * ext[2] + ext[0] * ext[2])
    h_knn = 2.0 * np.sqrt(kc * area / len(rows))
    h = float(min(r_max, h_knn))
    T = 1 << int(np.ceil(np.log2(max(2 * len(rows), 2))))
    start, cells, sx, sj = _grid_build(x, rows, h, T - 1)
    args = (x, rows, radius, start, cells, sx, sj, h, T - 1, lo, hi, kc, cap, keys, kk, key is not None, nn,
            float(min_cos), normals is not None, out)
    scratch = lambda: (np.empty(4 * kc + 64), np.empty(4 * kc + 64, np.int64), np.empty(kc),  # noqa: E731
                       np.empty(kc, np.int64))
    run_threads(_gather_rows, [args + scratch() + s for s in _spans(len(rows), _parts(len(rows)))])
    return out


@kernel
def cluster_cells(x, rows, level, jitter, jitter_row, alone, extra, bits):
    """``build_clusters``' grid cells and packed keys: for record ``rows[r]`` the cell
    ``floor((x + jitter·h) / h)`` of edge ``h = 2^level`` (a unique ``(r, −7, 0)`` where ``alone``),
    and the fields ``(alone, extra, level, cell)`` each offset by its minimum and packed into one
    int64 with ``bits`` bits apiece. Returns ``(cell, packed, fits)``; ``fits`` is False when a
    field's span exceeds its bits (then ``packed`` is meaningless)."""
    m = len(rows)
    cell = np.empty((m, 3), np.int64)
    lo = np.full(6, np.iinfo(np.int64).max, np.int64)
    hi = np.full(6, np.iinfo(np.int64).min, np.int64)
    f = np.empty(6, np.int64)
    for r in range(m):
        if alone[r]:
            cell[r, 0], cell[r, 1], cell[r, 2] = r, -7, 0
        else:
            h = 2.0 ** level[r]
            jr = jitter_row[r]
            for c in range(3):
                cell[r, c] = np.int64(math.floor((x[rows[r], c] + jitter[jr, c] * h) / h))
        f[0], f[1], f[2] = np.int64(alone[r]), extra[r], level[r]
        f[3], f[4], f[5] = cell[r, 0], cell[r, 1], cell[r, 2]
        for k in range(6):
            lo[k] = min(lo[k], f[k])
            hi[k] = max(hi[k], f[k])
    fits = True
    for k in range(6):
        fits = fits and hi[k] - lo[k] < (np.int64(1) << bits[k])
    packed = np.zeros(m, np.int64)
    if fits:
        for r in range(m):
            f[0], f[1], f[2] = np.int64(alone[r]), extra[r], level[r]
            f[3], f[4], f[5] = cell[r, 0], cell[r, 1], cell[r, 2]
            p = np.int64(0)
            for k in range(6):
                p = (p << bits[k]) | (f[k] - lo[k])
            packed[r] = p
    return cell, packed, fits


@kernel
def cluster_order(packed, perm):
    """Records ``0 … m−1`` grouped by equal ``packed`` key: each cluster's records contiguous, in
    the order of ``perm`` within a cluster, the clusters in the order ``perm`` first meets them
    (one pass through a hash table instead of a sort: the same runs as
    ``perm[argsort(packed[perm], kind="stable")]``, only the runs' order differs)."""
    m = len(perm)
    size = 1
    while size < 2 * m:
        size *= 2
    mask = size - 1
    slot_key = np.full(size, -1, np.int64)
    slot_id = np.empty(size, np.int64)
    cid = np.empty(m, np.int64)
    count = np.zeros(m + 1, np.int64)
    nc = 0
    for p in range(m):
        r = perm[p]
        key = packed[r]
        h = (key * np.int64(-7046029254386353131)) >> np.int64(20)   # multiplicative hash (SplitMix64 constant)
        s = h & mask
        while slot_key[s] != -1 and slot_key[s] != key:
            s = (s + 1) & mask
        if slot_key[s] == -1:
            slot_key[s] = key
            slot_id[s] = nc
            nc += 1
        c = slot_id[s]
        cid[r] = c
        count[c + 1] += 1
    for c in range(nc):
        count[c + 1] += count[c]
    order = np.empty(m, np.int64)
    for p in range(m):
        r = perm[p]
        c = cid[r]
        order[count[c]] = r
        count[c] += 1
    return order


@kernel
def fill_groups(packed, order, rows, cap):
    """Groups from records sorted by cluster key (``order``): each run of equal ``packed`` cut into
    consecutive groups of at most ``cap``; ``(G, cap)`` members, ``−1`` padding."""
    m = len(order)
    G = 0
    rank = 0
    for p in range(m):
        rank = 0 if p == 0 or packed[order[p]] != packed[order[p - 1]] else rank + 1
        if rank % cap == 0:
            G += 1
    M = np.full((G, cap), -1, np.int64)
    g = -1
    for p in range(m):
        rank = 0 if p == 0 or packed[order[p]] != packed[order[p - 1]] else rank + 1
        if rank % cap == 0:
            g += 1
        M[g, rank % cap] = rows[order[p]]
    return M


# =============================================================================================
# SMIS over per-query balls, per sample j
# =============================================================================================

@kernel(_nrt=False)
def _sentinel_fill(idx, out, n):
    """``out = idx`` with every empty slot (−1) set to ``n``."""
    for i in range(idx.shape[0]):
        for a in range(idx.shape[1]):
            out[i, a] = n if idx[i, a] < 0 else idx[i, a]


def _sentinel_rows(idx, n):
    out = np.empty_like(idx)
    _sentinel_fill(idx, out, n)
    return out


@kernel(_nrt=False)
def _uses_count(idx, rows, okj0, okj, r0, r1, cnt):
    """Part ``rows[r0:r1]`` of :func:`uses`: ``cnt[j]`` = its uses of sample ``j``."""
    for r in range(r0, r1):
        i = rows[r]
        for a in range(idx.shape[1]):
            j = idx[i, a]
            if j >= 0 and (okj0[j] if a == 0 else okj[j]):
                cnt[j] += 1


@kernel(_nrt=False)
def _uses_fill(idx, rows, okj0, okj, r0, r1, fill, ui, ua, upos):
    """Part ``rows[r0:r1]`` of :func:`uses`: its uses into the CSR from ``fill[j]`` on."""
    for r in range(r0, r1):
        i = rows[r]
        for a in range(idx.shape[1]):
            j = idx[i, a]
            if j >= 0 and (okj0[j] if a == 0 else okj[j]):
                f = fill[j]
                ui[f] = i
                ua[f] = a
                upos[i, a] = f
                fill[j] = f + 1


def uses(idx, rows, okj0, okj, n):
    """Inverse neighbour table: for every sample ``j``, its uses ``(i, slot)`` (CSR ``off, ui, ua``,
    by ascending ``i``), and ``upos[i, slot]``, the use's position in the CSR (−1: not used).
    Counted and filled on the pool by parts of rows; each part writes its own stretch of every
    sample's list, so the CSR is the same as one sequential pass would make."""
    from .parallel import default_workers
    spans = _spans(len(rows), default_workers())
    cnt = np.zeros((len(spans), n), np.int64)
    run_threads(_uses_count, [(idx, rows, okj0, okj, a, b, cnt[p]) for p, (a, b) in enumerate(spans)])
    total = cnt.sum(axis=0)
    off = np.zeros(n + 1, np.int64)
    np.cumsum(total, out=off[1:])
    fill = off[:-1] + np.cumsum(cnt, axis=0) - cnt       # where each part starts in each list
    ui = np.empty(off[n], np.int32)
    ua = np.empty(off[n], np.int32)
    upos = np.full(idx.shape, -1, np.int32)
    run_threads(_uses_fill, [(idx, rows, okj0, okj, a, b, fill[p], ui, ua, upos) for p, (a, b) in enumerate(spans)])
    return off, ui, ua, upos


@kernel(inline="always")
def _f_closed(kinds, albedo, b, nx, ny, nz, ix, iy, iz, ox, oy, oz):
    """``SceneBSDF.eval_pdf``'s closed form ``f·|cos θo|`` of a cosine-only BSDF; the last value is
    False for any other BSDF (then use :func:`_eval_x` / :func:`_suffix_R`)."""
    kd = kinds[b]
    if kd == 0:
        return 0.0, 0.0, 0.0, False
    ci = nx * ix + ny * iy + nz * iz
    co = nx * ox + ny * oy + nz * oz
    ok = (ci > 0 and co > 0) if kd == 1 else ci * co > 0
    if not ok:
        return 0.0, 0.0, 0.0, True
    p = abs(co) / math.pi
    return albedo[b, 0] * p, albedo[b, 1] * p, albedo[b, 2] * p, True


@kernel(_nrt=False)
def _ball_numerators(j0, j1, off, ui, ua, idx, exact, own_only, x, ns, wo, wi, t, f_wi, bsdf, z, z_ng,
                     z_bsdf, z_ns, nee_wo, nee_w, cont_wo, cont_L, L_hat, cos_i, frame, wo_loc, kinds, albedo,
                     itab, ftab, tb, tq, NUM, CIJ, LIVE, stamp, pk, pq, pb, poff, list_techniques):
    """Phase A for samples ``j0 ≤ j < j1``: numerators of all their uses, and (``list_techniques``)
    the distinct techniques ``k`` some live use needs (``q_k(z_j)`` evaluated once each); returns
    their count.
    ``idx``: the neighbour table with empty slots set to the sentinel ``n``.

    ``LIVE[u]``: 1 live, 0 not; BSDFs without a closed form are evaluated in loops of their own
    (2 marks such a use until then), so that the hot loops stay small.
    """
    K = idx.shape[1]
    n_rec = idx.shape[0]
    # ----- Numerators (closed forms) -----
    for j in range(j0, j1):
        zx, zy, zz = z[j, 0], z[j, 1], z[j, 2]
        mx, my, mz = z_ng[j, 0], z_ng[j, 1], z_ng[j, 2]
        for u in range(off[j], off[j + 1]):
            i, a = ui[u], ua[u]
            if a == 0:
                wx, wy, wz = wi[i, 0], wi[i, 1], wi[i, 2]
                d2 = t[i] ** 2
                f0, f1, f2 = f_wi[i, 0], f_wi[i, 1], f_wi[i, 2]
                R0, R1, R2 = L_hat[j, 0], L_hat[j, 1], L_hat[j, 2]
            else:
                ex, ey, ez = zx - x[i, 0], zy - x[i, 1], zz - x[i, 2]
                d2 = ex * ex + ey * ey + ez * ez
                dist = math.sqrt(d2)
                sd = dist if dist > 0 else 1.0
                wx, wy, wz = ex / sd, ey / sd, ez / sd
                f0, f1, f2, okf = _f_closed(kinds, albedo, bsdf[i], ns[i, 0], ns[i, 1], ns[i, 2],
                                            wo[i, 0], wo[i, 1], wo[i, 2], wx, wy, wz)
                if exact:
                    b = z_bsdf[j]
                    a0, a1, a2, oka = _f_closed(kinds, albedo, b, z_ns[j, 0], z_ns[j, 1], z_ns[j, 2], -wx, -wy, -wz,
                                                nee_wo[j, 0], nee_wo[j, 1], nee_wo[j, 2])
                    c0, c1, c2, _ = _f_closed(kinds, albedo, b, z_ns[j, 0], z_ns[j, 1], z_ns[j, 2], -wx, -wy, -wz,
                                              cont_wo[j, 0], cont_wo[j, 1], cont_wo[j, 2])
                    okf = okf and oka
                    R0, R1, R2 = (a0 * nee_w[j, 0] + c0 * cont_L[j, 0], a1 * nee_w[j, 1] + c1 * cont_L[j, 1],
                                  a2 * nee_w[j, 2] + c2 * cont_L[j, 2])
                else:
                    R0, R1, R2 = L_hat[j, 0], L_hat[j, 1], L_hat[j, 2]
                if not okf:
                    LIVE[u] = 2
                    continue
            c = mx * wx + my * wy + mz * wz
            g = abs(c) / (d2 if d2 > 0 else np.inf)
            n0, n1, n2 = f0 * g * R0, f1 * g * R1, f2 * g * R2
            NUM[u, 0], NUM[u, 1], NUM[u, 2] = n0, n1, n2
            CIJ[u] = c
            LIVE[u] = n0 != 0 or n1 != 0 or n2 != 0
    # ----- Numerators of the other BSDFs -----
    for j in range(j0, j1):
        for u in range(off[j], off[j + 1]):
            i, a = ui[u], ua[u]
            if LIVE[u] != 2:
                continue
            ex, ey, ez = z[j, 0] - x[i, 0], z[j, 1] - x[i, 1], z[j, 2] - x[i, 2]
            d2 = ex * ex + ey * ey + ez * ez
            dist = math.sqrt(d2)
            sd = dist if dist > 0 else 1.0
            wx, wy, wz = ex / sd, ey / sd, ez / sd
            f0, f1, f2, _ = _eval_x(itab, ftab, kinds, albedo, bsdf[i], ns, frame, i,
                                    wo[i, 0], wo[i, 1], wo[i, 2], wx, wy, wz)
            if exact:
                R0, R1, R2 = _suffix_R(itab, ftab, kinds, albedo, z_bsdf, z_ns, nee_wo, nee_w, cont_wo, cont_L, j,
                                       -wx, -wy, -wz)
            else:
                R0, R1, R2 = L_hat[j, 0], L_hat[j, 1], L_hat[j, 2]
            c = z_ng[j, 0] * wx + z_ng[j, 1] * wy + z_ng[j, 2] * wz
            g = abs(c) / (d2 if d2 > 0 else np.inf)
            n0, n1, n2 = f0 * g * R0, f1 * g * R1, f2 * g * R2
            NUM[u, 0], NUM[u, 1], NUM[u, 2] = n0, n1, n2
            CIJ[u] = c
            LIVE[u] = n0 != 0 or n1 != 0 or n2 != 0
    if not list_techniques:
        return 0
    # ----- Distinct techniques of the live uses -----
    # stamp[k] == j: technique k is already listed for sample j (samples are unique per thread,
    # so stamps left by earlier samples never match). Empty slots hold the sentinel n.
    p = 0
    for j in range(j0, j1):
        poff[j - j0] = p
        if own_only[j]:
            continue
        zx, zy, zz = z[j, 0], z[j, 1], z[j, 2]
        mx, my, mz = z_ng[j, 0], z_ng[j, 1], z_ng[j, 2]
        for u in range(off[j], off[j + 1]):
            i, a = ui[u], ua[u]
            if LIVE[u] == 0:
                continue
            c = CIJ[u]
            for s in range(K):
                k = idx[i, s]
                if k == n_rec or k == j or stamp[k] == j:
                    continue
                Dx, Dy, Dz = zx - x[k, 0], zy - x[k, 1], zz - x[k, 2]
                b = Dx * mx + Dy * my + Dz * mz
                if not b * c > 0:
                    continue
                stamp[k] = j
                dd = Dx * Dx + Dy * Dy + Dz * Dz
                pk[p] = k
                pb[p] = b
                pq[p] = _q_closed(kinds, bsdf, ns, cos_i, k, Dx, Dy, Dz, dd, abs(b))
                p += 1
    poff[j1 - j0] = p
    # Techniques whose BSDF is not cosine-only, in a loop of their own.
    for j in range(j0, j1):
        for q in range(poff[j - j0], poff[j - j0 + 1]):
            if pq[q] < 0:
                k = pk[q]
                Dx, Dy, Dz = z[j, 0] - x[k, 0], z[j, 1] - x[k, 1], z[j, 2] - x[k, 2]
                pq[q] = _q_general(itab, ftab, bsdf, frame, wo_loc, tb, tq, k, Dx, Dy, Dz,
                                   Dx * Dx + Dy * Dy + Dz * Dz, abs(pb[q]))
    return p


@kernel(inline="always")
def _own_term(pdf_wi, wi, t, z_ng, j):
    """``q_j(z_j)``: the area-measure pdf with which prefix ``j`` sampled its own suffix vertex."""
    return pdf_wi[j] * abs(z_ng[j, 0] * wi[j, 0] + z_ng[j, 1] * wi[j, 1] + z_ng[j, 2] * wi[j, 2]) / t[j] ** 2


@kernel(inline="always")
def _weigh_use(NUM, u, vnum, den):
    """Scale use ``u``'s numerator by ``vnum / den`` (0 where ``den`` is not positive); returns
    1 for a zero denominator, else 0 (the counter)."""
    if den > 0:
        w = vnum / den
        zero = 0
    else:
        w = 0.0
        zero = 1
    NUM[u, 0] *= w
    NUM[u, 1] *= w
    NUM[u, 2] *= w
    return zero


@kernel(_nrt=False)
def _ball_finish(j0, j1, off, ui, ua, idx, exact, own_only, pdf_wi, wi, t, z_ng, NUM, CIJ, LIVE,
                 q_front, q_back, pk, pq, pb, poff):
    """Phase C for samples ``j0 ≤ j < j1``: each live use's denominator over its own ``S_i`` from
    the shared technique terms; ``NUM[u]`` becomes the contribution of use ``u``. Returns
    ``(live pairs, zero denominators)``.

    The technique terms of sample ``j`` are scattered into two dense per-thread arrays (length
    ``n + 1``, zero between samples): ``q_front[k]`` for techniques on the side of ``z_j``'s
    surface its normal points to, ``q_back[k]`` for the other side (a technique only weights
    queries on its own side), and ``q_*[j]`` the generating prefix's own term. A denominator is
    then a branch-free sum over the row ``idx[i]`` in slot order (empty slots hold the sentinel
    ``n``, whose entry stays 0; adding the zeros of absent terms leaves every sum unchanged).
    """
    K = idx.shape[1]
    pairs = 0
    zero = 0
    for j in range(j0, j1):
        p0, p1 = poff[j - j0], poff[j - j0 + 1]
        for p in range(p0, p1):
            if pb[p] > 0:
                q_front[pk[p]] = pq[p]
            else:
                q_back[pk[p]] = pq[p]
        qd = _own_term(pdf_wi, wi, t, z_ng, j)
        q_front[j] = qd
        q_back[j] = qd
        for u in range(off[j], off[j + 1]):
            i, a = ui[u], ua[u]
            if not LIVE[u]:
                continue
            pairs += 1
            q = q_front if CIJ[u] > 0 else q_back
            den = 0.0
            for s in range(K):
                den += q[idx[i, s]]
            vnum = 1.0
            if exact and a != 0:
                vnum = 1.0 if q[i] > 0 else 0.0        # V(x_i, z_j), traced as the technique term's ray
            zero += _weigh_use(NUM, u, vnum, den)
        for p in range(p0, p1):
            q_front[pk[p]] = 0.0
            q_back[pk[p]] = 0.0
        q_front[j] = 0.0
        q_back[j] = 0.0
    return pairs, zero


@kernel(_nrt=False)
def _ball_denominators(j0, j1, off, ui, ua, idx, own_only, x, ns, pdf_wi, wi, t, bsdf, z, z_ng, cos_i, frame,
                       wo_loc, kinds, itab, ftab, tb, tq, NUM, CIJ, LIVE, stamp, q_front, q_back, touched):
    """Phases B and C in one kernel where no visibility is traced (practical variant): for each
    sample ``j0 ≤ j < j1``, every technique term ``q_k(z_j)`` some live use needs, evaluated once
    into the dense per-thread arrays of :func:`_ball_finish` (``stamp[k] == j``: evaluated;
    ``touched`` lists them for the reset), then each live use's denominator over its ``S_i`` as a
    branch-free sum over its row. The same terms and sums, in the same order, as
    :func:`_ball_numerators` + :func:`_ball_finish`.
    Returns ``(live pairs, zero denominators, technique terms evaluated)``."""
    K = idx.shape[1]
    n_rec = idx.shape[0]
    pairs = 0
    zero = 0
    evals = 0
    for j in range(j0, j1):
        zx, zy, zz = z[j, 0], z[j, 1], z[j, 2]
        mx, my, mz = z_ng[j, 0], z_ng[j, 1], z_ng[j, 2]
        qd = _own_term(pdf_wi, wi, t, z_ng, j)
        q_front[j] = qd
        q_back[j] = qd
        stamp[j] = j
        nt = 0
        if not own_only[j]:
            # Every technique term some live use needs, evaluated once (then the sums below are
            # branch-free gathers over the rows).
            for u in range(off[j], off[j + 1]):
                if not LIVE[u]:
                    continue
                i = ui[u]
                for s in range(K):
                    k = idx[i, s]
                    if k == n_rec or stamp[k] == j:
                        continue
                    stamp[k] = j
                    touched[nt] = k
                    nt += 1
                    Dx, Dy, Dz = zx - x[k, 0], zy - x[k, 1], zz - x[k, 2]
                    b = Dx * mx + Dy * my + Dz * mz
                    if b != 0:                # a technique weights only queries on its side of z_j
                        dd = Dx * Dx + Dy * Dy + Dz * Dz
                        v = _q_closed(kinds, bsdf, ns, cos_i, k, Dx, Dy, Dz, dd, abs(b))
                        if v < 0:
                            v = _q_general(itab, ftab, bsdf, frame, wo_loc, tb, tq, k, Dx, Dy, Dz, dd, abs(b))
                        evals += 1
                        if b > 0:
                            q_front[k] = v
                        else:
                            q_back[k] = v
        for u in range(off[j], off[j + 1]):
            if not LIVE[u]:
                continue
            i = ui[u]
            pairs += 1
            q = q_front if CIJ[u] > 0 else q_back
            den = 0.0
            for s in range(K):
                den += q[idx[i, s]]
            zero += _weigh_use(NUM, u, 1.0, den)
        for p in range(nt):
            q_front[touched[p]] = 0.0
            q_back[touched[p]] = 0.0
        q_front[j] = 0.0
        q_back[j] = 0.0
    return pairs, zero, evals


@kernel(inline="always")
def _segment_ray(x, n_g, z, z_ng, k, j):
    """``Tracer.occluded_between(x_k, n_g_k, z_j, m_j)``'s float32 ray ``(o, d, tmax)`` as seven
    values (computed in float64, rounded once, as ``Tracer.occluded`` would round it)."""
    D0, D1, D2 = z[j, 0] - x[k, 0], z[j, 1] - x[k, 1], z[j, 2] - x[k, 2]
    mp = (1.0 + max(max(abs(x[k, 0]), abs(x[k, 1])), abs(x[k, 2]))) * RAY_EPSILON
    sp = mp if D0 * n_g[k, 0] + D1 * n_g[k, 1] + D2 * n_g[k, 2] >= 0.0 else -mp
    mq = (1.0 + max(max(abs(z[j, 0]), abs(z[j, 1])), abs(z[j, 2]))) * RAY_EPSILON
    sq = mq if -D0 * z_ng[j, 0] - D1 * z_ng[j, 1] - D2 * z_ng[j, 2] >= 0.0 else -mq
    p0, p1, p2 = x[k, 0] + n_g[k, 0] * sp, x[k, 1] + n_g[k, 1] * sp, x[k, 2] + n_g[k, 2] * sp
    q0, q1, q2 = z[j, 0] + z_ng[j, 0] * sq, z[j, 1] + z_ng[j, 1] * sq, z[j, 2] + z_ng[j, 2] * sq
    e0, e1, e2 = q0 - p0, q1 - p1, q2 - p2
    dist = math.sqrt(e0 * e0 + e1 * e1 + e2 * e2)
    sd = dist if dist > 0 else 1.0
    return (np.float32(p0), np.float32(p1), np.float32(p2), np.float32(e0 / sd), np.float32(e1 / sd),
            np.float32(e2 / sd), np.float32(min(dist * (1.0 - SHADOW_EPSILON), _FAR)))


@kernel(inline="always")
def _ray_end(x, n_g, z, z_ng, k, j, o, d, tmax, r):
    """Row ``r`` of ``(o, d, tmax)``: the ray of :func:`_segment_ray`."""
    o[r, 0], o[r, 1], o[r, 2], d[r, 0], d[r, 1], d[r, 2], tmax[r] = _segment_ray(x, n_g, z, z_ng, k, j)


@kernel(inline="always")
def _segment_lane(x, n_g, z, z_ng, k, j, rays, rays_u, lane):
    """Lane ``lane`` of an Embree packet: the ray of :func:`_segment_ray`."""
    o0, o1, o2, d0, d1, d2, tm = _segment_ray(x, n_g, z, z_ng, k, j)
    packet_lane(rays, rays_u, lane, o0, o1, o2, d0, d1, d2, tm)


@kernel(_nrt=False)
def _ray_ends(kk, jj, x, n_g, z, z_ng, o, d, tmax, r0, r1):
    """Rays ``r0 ≤ r < r1`` of the segments ``x_kk[r] → z_jj[r]`` (:func:`_ray_end`)."""
    for r in range(r0, r1):
        _ray_end(x, n_g, z, z_ng, kk[r], jj[r], o, d, tmax, r)


def shadow_setup(occluded, kk, jj, rec):
    """Shadow rays, first half (safe on any pool thread): for a ``Tracer`` the float32 rays
    ``(o, d, tmax)`` of the segments ``x_k → z_j`` (as ``occluded_between`` sets them up), else
    the index pairs for the callable."""
    kk, jj = np.ascontiguousarray(kk, np.int64), np.ascontiguousarray(jj, np.int64)
    if isinstance(occluded, Tracer):
        m = len(kk)
        o, d, tmax = np.empty((m, 3), np.float32), np.empty((m, 3), np.float32), np.empty(m, np.float32)
        _ray_ends(kk, jj, rec.x, rec.n_g, rec.z, rec.z_ng, o, d, tmax, 0, m)
        return o, d, tmax
    return kk, jj


def shadow_trace(occluded, setup, rec):
    """Shadow rays, second half: which segments ``x_k → z_j`` are blocked (bool). ``occluded`` is a
    ``Tracer`` or a callable ``occluded(p, ng_p, q, ng_q)``."""
    if isinstance(occluded, Tracer):
        return occluded.occluded(*setup)
    kk, jj = setup
    return np.asarray(occluded(rec.x[kk], rec.n_g[kk], rec.z[jj], rec.z_ng[jj]), bool)


@kernel(_nrt=False)
def _terms_visibility(j0, pk, pq, poff, x, n_g, z, z_ng, fn, scene, rays, rays_u, valid, lanes):
    """Shadow rays of the positive technique terms ``pq[p] > 0`` of samples ``j0 + s`` (terms
    ``poff[s] ≤ p < poff[s + 1]``, technique ``pk[p]``) in Embree packets of 8; a blocked term
    becomes 0. Returns the rays traced. A sample's terms are consecutive rays to the same
    ``z_j`` from nearby ``x_k``, so a packet is coherent."""
    m = 0
    traced = 0
    for s in range(len(poff) - 1):
        j = j0 + s
        for p in range(poff[s], poff[s + 1]):
            if pq[p] > 0:
                m = _push_segment(x, n_g, z, z_ng, pk[p], j, p, fn, scene, rays, rays_u, valid, lanes, m, pq)
                traced += 1
    _trace_list(fn, scene, rays, valid, m, lanes, pq)
    return traced


@kernel(inline="always")
def _trace_list(fn, scene, rays, valid, m, lanes, pq):
    """Trace the packet's ``m`` lanes (none: no call); zero the term ``pq[lanes[l]]`` of each
    blocked lane (``pq`` a flat array of terms)."""
    if m == 0:
        return
    packet_trace(fn, scene, rays, valid, m)
    for lane in range(m):
        if packet_blocked(rays, lane):
            pq[lanes[lane]] = 0.0


@kernel(inline="always")
def _push_segment(x, n_g, z, z_ng, k, j, pos, fn, scene, rays, rays_u, valid, lanes, m, pq):
    """Add the shadow ray of term ``pq[pos]`` (segment ``x_k → z_j``) as lane ``m`` of the packet,
    tracing the packet when it is full (:func:`_trace_list`); returns the lanes now filled."""
    _segment_lane(x, n_g, z, z_ng, k, j, rays, rays_u, m)
    lanes[m] = pos
    m += 1
    if m == 8:
        _trace_list(fn, scene, rays, valid, m, lanes, pq)
        m = 0
    return m


@kernel(_nrt=False)
def _frames_into(ns, wo, frame, wo_loc, cos_i, r0, r1):
    """Records ``r0 ≤ k < r1``: the local shading frame (rows ``s, t, n``, Mitsuba's
    ``coordinate_system``), ``ω_o`` in it and ``cos θ_o``."""
    for k in range(r0, r1):
        nx, ny, nz = ns[k, 0], ns[k, 1], ns[k, 2]
        sx, sy, sz, tx, ty, tz = build_frame1(nx, ny, nz)
        frame[k, 0, 0], frame[k, 0, 1], frame[k, 0, 2] = sx, sy, sz
        frame[k, 1, 0], frame[k, 1, 1], frame[k, 1, 2] = tx, ty, tz
        frame[k, 2, 0], frame[k, 2, 1], frame[k, 2, 2] = nx, ny, nz
        wx, wy, wz = wo[k, 0], wo[k, 1], wo[k, 2]
        wo_loc[k, 0] = sx * wx + sy * wy + sz * wz
        wo_loc[k, 1] = tx * wx + ty * wy + tz * wz
        c = nx * wx + ny * wy + nz * wz
        wo_loc[k, 2] = c
        cos_i[k] = c


class _Ctx:
    """Record arrays and BSDF tables in the layout the kernels take (C-contiguous)."""

    def __init__(self, rec, bsdf):
        c = np.ascontiguousarray
        self.itab, self.ftab = bsdf.kernel_table
        self.kinds = c(np.zeros(len(self.itab), np.int8) if getattr(bsdf, "pdf_kinds", None) is None
                       else bsdf.pdf_kinds)
        self.albedo = c(getattr(bsdf, "kernel_albedo", None) if getattr(bsdf, "kernel_albedo", None) is not None
                        else np.zeros((len(self.itab), 3)))
        for name in ("x", "n_s", "n_g", "wo", "wi", "t", "f_wi", "z", "z_ng", "z_ns", "nee_wo", "nee_w",
                     "cont_wo", "cont_L", "L_hat", "pdf_wi"):
            setattr(self, name, c(getattr(rec, name), np.float64))
        self.bsdf = c(rec.bsdf, np.int64)
        self.z_bsdf = c(rec.z_bsdf, np.int64)
        n = len(self.n_s)
        self.frame, self.wo_loc, self.cos_i = np.empty((n, 3, 3)), np.empty((n, 3)), np.empty(n)
        run_threads(_frames_into, [(self.n_s, self.wo, self.frame, self.wo_loc, self.cos_i, a, b)
                                   for a, b in _spans(n, _parts(n, 16384))])
        self.tb, self.tq = np.empty(len(self.bsdf), np.int64), np.zeros((len(self.bsdf), 5))
        _technique_consts(self.itab, self.ftab, self.kinds, self.bsdf, self.wo_loc, self.tb, self.tq)


def smis_ball(rec, idx, bsdf, *, exact, occluded, rows, okj0, okj, own_only, block=8192):
    """SMIS over per-query neighbourhoods (``estimators.path_reuse.smis_indirect``), per sample.

    ``okj0``/``okj``: the sample ``j`` may be used by its own pixel / by others (carries radiance,
    reusable); ``own_only``: only the generating prefix may weight it. Returns ``(L (n, 3),
    counters dict)``. Practical: one sweep per part (:func:`_ball_denominators`). Exact, with a
    ``Tracer`` whose Embree packets are available: each part's terms, shadow rays
    (:func:`_terms_visibility`) and weights on one pool thread. Otherwise samples in blocks of
    ``block`` on one worker; on several, in parts of 2048 samples with the shadow rays pipelined
    through embreex (module docstring).
    """
    n, K = idx.shape
    C = _Ctx(rec, bsdf)
    idx = np.ascontiguousarray(idx, np.int32)
    own_only = np.ascontiguousarray(own_only, np.bool_)
    off, ui, ua, upos = uses(idx, np.ascontiguousarray(rows, np.int64), np.ascontiguousarray(okj0, np.bool_),
                             np.ascontiguousarray(okj, np.bool_), n)
    idx = _sentinel_rows(idx, n)
    n_uses = len(ui)
    NUM = np.empty((n_uses, 3))                # per use, in the CSR's order
    CIJ = np.empty(n_uses)
    LIVE = np.zeros(n_uses, np.int8)
    cnt = dict(smis_pairs=0, smis_pdf_evals=0, shadow_rays=0, smis_zero_denominator=0)
    scratch = {}

    def per_thread():
        # Per thread: the listing stamps and the two dense technique-term arrays (_ball_finish).
        import threading
        key = threading.get_ident()
        if key not in scratch:
            scratch[key] = np.full(n, -1, np.int64), np.zeros(n + 1), np.zeros(n + 1), np.empty(n, np.int64)
        return scratch[key]

    def numerators(j0, j1, pk, pq, pb, poff, list_techniques):
        return _ball_numerators(j0, j1, off, ui, ua, idx, exact, own_only, C.x, C.n_s, C.wo, C.wi, C.t, C.f_wi,
                                C.bsdf, C.z, C.z_ng, C.z_bsdf, C.z_ns, C.nee_wo, C.nee_w, C.cont_wo, C.cont_L,
                                C.L_hat, C.cos_i, C.frame, C.wo_loc, C.kinds, C.albedo, C.itab, C.ftab, C.tb, C.tq,
                                NUM, CIJ, LIVE, per_thread()[0], pk, pq, pb, poff, list_techniques)

    def practical(j0, j1):
        e = np.empty(0, np.int32)
        numerators(j0, j1, e, np.empty(0), np.empty(0), np.empty(1, np.int64), False)
        stamp, q_front, q_back, touched = per_thread()
        return _ball_denominators(j0, j1, off, ui, ua, idx, own_only, C.x, C.n_s, C.pdf_wi, C.wi, C.t, C.bsdf,
                                  C.z, C.z_ng, C.cos_i, C.frame, C.wo_loc, C.kinds, C.itab, C.ftab, C.tb, C.tq,
                                  NUM, CIJ, LIVE, stamp, q_front, q_back, touched)

    def phase_a(j0, j1, setup=True):
        bound = (K - 1) * int(off[j1] - off[j0])
        pk = np.empty(bound, np.int32)
        pq = np.empty(bound)
        pb = np.empty(bound)
        poff = np.empty(j1 - j0 + 1, np.int64)
        m = numerators(j0, j1, pk, pq, pb, poff, True)
        pk, pq, pb = pk[:m], pq[:m], pb[:m]
        if not setup:
            return pk, pq, pb, poff, None
        # The shadow rays' set-up here (on the pool), so that the caller's thread only traces.
        test = np.flatnonzero(pq > 0)
        setup = None
        if len(test):
            jj = np.repeat(np.arange(j0, j1), np.diff(poff))[test]
            setup = shadow_setup(occluded, pk[test], jj, C)
        return pk, pq, pb, poff, (test, setup)

    def phase_c(j0, j1, pk, pq, pb, poff):
        _, q_front, q_back, _ = per_thread()
        return _ball_finish(j0, j1, off, ui, ua, idx, exact, own_only, C.pdf_wi, C.wi, C.t, C.z_ng, NUM, CIJ,
                            LIVE, q_front, q_back, pk, pq, pb, poff)

    def visibility(pk, pq, rays):
        cnt["smis_pdf_evals"] += len(pk)
        test, setup = rays
        if len(test):
            blocked = shadow_trace(occluded, setup, C)
            cnt["shadow_rays"] += len(test)
            pq[test[blocked]] = 0.0

    packets = occluded.packets if exact and isinstance(occluded, Tracer) else None

    def whole_part(j0, j1):
        # Packets: terms, their shadow rays (traced in the kernel) and weights on one thread.
        pk, pq, pb, poff, _ = phase_a(j0, j1, setup=False)
        rays = _terms_visibility(j0, pk, pq, poff, C.x, C.n_g, C.z, C.z_ng, np.uint64(packets.fn),
                                 np.uint64(packets.handle), *packets.buffers(), np.empty(8, np.int64))
        return phase_c(j0, j1, pk, pq, pb, poff), len(pk), rays

    from .parallel import default_workers
    workers = default_workers()
    results = []
    if not exact:
        for pairs, zero, evals in run_threads(practical, _spans(n, _parts(n, 1024)), workers):
            cnt["smis_pdf_evals"] += int(evals)
            results.append((pairs, zero))
    elif packets is not None:
        for res, evals, rays in run_threads(whole_part, _spans(n, max(_parts(n, 1024), -(-n // 2048))), workers):
            results.append(res)
            cnt["smis_pdf_evals"] += int(evals)
            cnt["shadow_rays"] += int(rays)
        occluded.rays_traced += cnt["shadow_rays"]
    elif workers <= 1:
        for b0 in range(0, n, block):
            b1 = min(n, b0 + block)
            spans = [(b0 + a, b0 + b) for a, b in _spans(b1 - b0, _parts(b1 - b0, 1024))]
            res = run_threads(phase_a, spans, workers)
            for pk, pq, pb, poff, rays in res:
                visibility(pk, pq, rays)
            results += run_threads(phase_c, [s + r[:4] for s, r in zip(spans, res)], workers)
    else:
        # This thread traces a part's rays while the pool computes the next part's terms and the
        # previous part's weights (parts touch disjoint uses).
        parts = _spans(n, max(1, -(-n // 2048)))
        pool = _executor(workers)
        nxt = pool.submit(phase_a, *parts[0])
        pending = []
        for p, (j0, j1) in enumerate(parts):
            pk, pq, pb, poff, rays = nxt.result()
            if p + 1 < len(parts):
                nxt = pool.submit(phase_a, *parts[p + 1])
            visibility(pk, pq, rays)
            pending.append(pool.submit(phase_c, j0, j1, pk, pq, pb, poff))
        results = [f.result() for f in pending]
    for pairs, zero in results:
        cnt["smis_pairs"] += int(pairs)
        cnt["smis_zero_denominator"] += int(zero)
    L = np.zeros((n, 3))
    run_threads(_sum_live, [(NUM, LIVE, upos, L, a, b) for a, b in _spans(n, _parts(n, 8192))])
    return L, cnt


@kernel(_nrt=False)
def _sum_live(NUM, LIVE, upos, L, r0, r1):
    """``L[i] = Σ_a NUM[upos[i, a]]`` over the live uses, slot order."""
    for i in range(r0, r1):
        for a in range(upos.shape[1]):
            u = upos[i, a]
            if u >= 0 and LIVE[u] == 1:
                L[i, 0] += NUM[u, 0]
                L[i, 1] += NUM[u, 1]
                L[i, 2] += NUM[u, 2]


# =============================================================================================
# SMIS over shared groups
# =============================================================================================

@kernel(_nrt=False)
def _groups_den(g0, g1, M, shared, x, ns, wi, t, bsdf, z, z_ng, pdf_wi, cos_i, frame, wo_loc, kinds, itab, ftab,
                Q, QD, BD, FQ):
    """Technique terms of groups ``g0 ≤ g < g1``: ``Q[g, c, a]`` for technique ``M[g, c]`` and
    sample ``M[g, a]`` (side-tested), the generating term ``QD[g, a]``, ``BD = m_j·(z_j − x_k)``.
    Where ``x_k``'s BSDF is not cosine-only, its value ``f·|cos|`` towards ``z_j`` comes with the
    pdf (same half vector) into ``FQ[g, c, a]``: the numerator of query ``k`` reusing ``j``.
    Returns the pdf evaluations."""
    K = M.shape[1]
    evals = 0
    for g in range(g0, g1):
        for a in range(K):
            j = M[g, a]
            if j < 0 or not shared[j]:
                continue
            mx, my, mz = z_ng[j, 0], z_ng[j, 1], z_ng[j, 2]
            own_side = mx * wi[j, 0] + my * wi[j, 1] + mz * wi[j, 2]
            QD[g, a] = pdf_wi[j] * abs(own_side) / t[j] ** 2
            for c in range(K):
                k = M[g, c]
                if k < 0 or c == a:
                    continue
                Dx, Dy, Dz = z[j, 0] - x[k, 0], z[j, 1] - x[k, 1], z[j, 2] - x[k, 2]
                b = Dx * mx + Dy * my + Dz * mz
                BD[g, c, a] = b
                if b * own_side > 0:
                    Q[g, c, a] = _q_closed(kinds, bsdf, ns, cos_i, k, Dx, Dy, Dz, Dx * Dx + Dy * Dy + Dz * Dz, abs(b))
                    evals += 1
    # Techniques whose BSDF is not cosine-only, in a loop of their own.
    for g in range(g0, g1):
        for a in range(K):
            j = M[g, a]
            if j < 0:
                continue
            for c in range(K):
                if Q[g, c, a] < 0:
                    k = M[g, c]
                    Dx, Dy, Dz = z[j, 0] - x[k, 0], z[j, 1] - x[k, 1], z[j, 2] - x[k, 2]
                    d2 = Dx * Dx + Dy * Dy + Dz * Dz
                    if not d2 > 0:
                        Q[g, c, a] = 0.0
                        continue
                    dist = math.sqrt(d2)
                    ux, uy, uz = Dx / dist, Dy / dist, Dz / dist
                    lx = frame[k, 0, 0] * ux + frame[k, 0, 1] * uy + frame[k, 0, 2] * uz
                    ly = frame[k, 1, 0] * ux + frame[k, 1, 1] * uy + frame[k, 1, 2] * uz
                    lz = frame[k, 2, 0] * ux + frame[k, 2, 1] * uy + frame[k, 2, 2] * uz
                    f0, f1, f2, p = _eval_local(itab, ftab, bsdf[k], wo_loc[k, 0], wo_loc[k, 1], wo_loc[k, 2],
                                                lx, ly, lz, True)
                    FQ[g, c, a, 0], FQ[g, c, a, 1], FQ[g, c, a, 2] = f0, f1, f2
                    Q[g, c, a] = p * abs(BD[g, c, a]) / dist / d2
    return evals


@kernel(_nrt=False)
def _groups_num(g0, g1, M, shared, exact, x, ns, wo, wi, t, f_wi, bsdf, z, z_ng, z_bsdf, z_ns, nee_wo, nee_w,
                cont_wo, cont_L, L_hat, frame, kinds, albedo, itab, ftab, Q, QD, BD, FQ, out, den_, pend):
    """Numerators of groups ``g0 ≤ g < g1`` over the shared denominators; adds into ``out``.
    Returns ``(pairs, zero denominators)``. Pairs whose BSDFs have no closed form are done in a
    loop of their own (the hot loop stays small)."""
    K = M.shape[1]
    pairs = 0
    zero = 0
    npend = 0         # den_ (g1 − g0, K) and pend ((g1 − g0) K², 3): the caller's scratch
    for g in range(g0, g1):
        for a in range(K):
            j = M[g, a]
            if j < 0 or not shared[j]:
                continue
            den = QD[g, a]
            for c in range(K):
                if c != a:
                    den += Q[g, c, a]
            den_[g - g0, a] = den
            mx, my, mz = z_ng[j, 0], z_ng[j, 1], z_ng[j, 2]
            own_side = mx * wi[j, 0] + my * wi[j, 1] + mz * wi[j, 2]
            for c in range(K):
                i = M[g, c]
                if i < 0:
                    continue
                own = c == a
                if not own:
                    if not BD[g, c, a] * own_side > 0:
                        continue
                    if exact and not Q[g, c, a] > 0:
                        continue
                pairs += 1
                if not den > 0:
                    zero += 1
                    continue
                if own:
                    wx, wy, wz = wi[i, 0], wi[i, 1], wi[i, 2]
                    d2 = t[i] ** 2
                    f0, f1, f2 = f_wi[i, 0], f_wi[i, 1], f_wi[i, 2]
                    R0, R1, R2 = L_hat[j, 0], L_hat[j, 1], L_hat[j, 2]
                else:
                    ex, ey, ez = z[j, 0] - x[i, 0], z[j, 1] - x[i, 1], z[j, 2] - x[i, 2]
                    d2 = ex * ex + ey * ey + ez * ez
                    sd = math.sqrt(d2 if d2 > 0 else 1.0)
                    wx, wy, wz = ex / sd, ey / sd, ez / sd
                    f0, f1, f2, okf = _f_closed(kinds, albedo, bsdf[i], ns[i, 0], ns[i, 1], ns[i, 2],
                                                wo[i, 0], wo[i, 1], wo[i, 2], wx, wy, wz)
                    if exact:
                        zb = z_bsdf[j]
                        a0, a1, a2, oka = _f_closed(kinds, albedo, zb, z_ns[j, 0], z_ns[j, 1], z_ns[j, 2],
                                                    -wx, -wy, -wz, nee_wo[j, 0], nee_wo[j, 1], nee_wo[j, 2])
                        c0, c1, c2, _ = _f_closed(kinds, albedo, zb, z_ns[j, 0], z_ns[j, 1], z_ns[j, 2],
                                                  -wx, -wy, -wz, cont_wo[j, 0], cont_wo[j, 1], cont_wo[j, 2])
                        okf = okf and oka
                        R0, R1, R2 = (a0 * nee_w[j, 0] + c0 * cont_L[j, 0], a1 * nee_w[j, 1] + c1 * cont_L[j, 1],
                                      a2 * nee_w[j, 2] + c2 * cont_L[j, 2])
                    else:
                        R0, R1, R2 = L_hat[j, 0], L_hat[j, 1], L_hat[j, 2]
                    if not okf:
                        pend[npend, 0], pend[npend, 1], pend[npend, 2] = g, c, a
                        npend += 1
                        continue
                if not d2 > 0:
                    continue
                s = abs(mx * wx + my * wy + mz * wz) / d2 / den
                out[i, 0] += f0 * R0 * s
                out[i, 1] += f1 * R1 * s
                out[i, 2] += f2 * R2 * s
    for p in range(npend):
        g, c, a = pend[p, 0], pend[p, 1], pend[p, 2]
        i, j = M[g, c], M[g, a]
        ex, ey, ez = z[j, 0] - x[i, 0], z[j, 1] - x[i, 1], z[j, 2] - x[i, 2]
        d2 = ex * ex + ey * ey + ez * ez
        if not d2 > 0:
            continue
        sd = math.sqrt(d2)
        wx, wy, wz = ex / sd, ey / sd, ez / sd
        if kinds[bsdf[i]] == 0:           # evaluated with the technique term
            f0, f1, f2 = FQ[g, c, a, 0], FQ[g, c, a, 1], FQ[g, c, a, 2]
        else:
            f0, f1, f2, _ = _eval_x(itab, ftab, kinds, albedo, bsdf[i], ns, frame, i, wo[i, 0], wo[i, 1], wo[i, 2],
                                    wx, wy, wz)
        if exact:
            R0, R1, R2 = _suffix_R(itab, ftab, kinds, albedo, z_bsdf, z_ns, nee_wo, nee_w, cont_wo, cont_L, j,
                                   -wx, -wy, -wz)
        else:
            R0, R1, R2 = L_hat[j, 0], L_hat[j, 1], L_hat[j, 2]
        s = abs(z_ng[j, 0] * wx + z_ng[j, 1] * wy + z_ng[j, 2] * wz) / d2 / den_[g - g0, a]
        out[i, 0] += f0 * R0 * s
        out[i, 1] += f1 * R1 * s
        out[i, 2] += f2 * R2 * s
    return pairs, zero


@kernel(_nrt=False)
def _mask_rows(idx, key, use_key, nrm, min_cos, use_nrm):
    """``NeighbourMask`` on a neighbour table in place (columns 1..: −1 where rejected)."""
    n, K = idx.shape
    for i in range(n):
        for a in range(1, K):
            j = idx[i, a]
            if j < 0:
                continue
            if (use_key and key[j] != key[i]) or (
                    use_nrm and nrm[i, 0] * nrm[j, 0] + nrm[i, 1] * nrm[j, 1] + nrm[i, 2] * nrm[j, 2] < min_cos):
                idx[i, a] = -1


def mask_rows(idx, *, key=None, normals=None, min_cos=-np.inf):
    """Apply a prefix-only mask to the neighbour table ``idx`` (n, K) in place."""
    kk = np.zeros(1, np.int64) if key is None else np.ascontiguousarray(key, np.int64)
    nn = np.zeros((1, 3)) if normals is None else np.ascontiguousarray(normals, np.float64)
    _mask_rows(idx, kk, key is not None, nn, float(min_cos), normals is not None)


@kernel(_nrt=False)
def _neighbour_mean(c, idx, out):
    n, K = idx.shape
    for i in range(n):
        s0 = s1 = s2 = 0.0
        m = 0
        for a in range(K):
            j = idx[i, a]
            if j >= 0:
                s0 += c[j, 0]
                s1 += c[j, 1]
                s2 += c[j, 2]
                m += 1
        m = max(m, 1)
        out[i, 0], out[i, 1], out[i, 2] = s0 / m, s1 / m, s2 / m


def neighbour_mean(c, idx):
    """``mean_{a: idx[i, a] >= 0} c[idx[i, a]]`` per row (0 for an empty row), ``(n, 3)``."""
    out = np.zeros((len(idx), 3))
    _neighbour_mean(np.ascontiguousarray(c, np.float64), np.ascontiguousarray(idx, np.int64), out)
    return out


@kernel
def _positive_terms(Q, M, x, n_g, z, z_ng, rays):
    """The technique terms ``Q[g, c, a] > 0`` in C order: flat positions, techniques ``M[g, c]``
    and samples ``M[g, a]`` (``np.nonzero(Q > 0)`` and its gathers in one pass), and, if
    ``rays``, their shadow rays ``x_k → z_j`` as float32 ``(o, d, tmax)`` (:func:`_ray_end`;
    empty otherwise)."""
    G, K, _ = Q.shape
    m = 0
    for g in range(G):
        for c in range(K):
            for a in range(K):
                if Q[g, c, a] > 0:
                    m += 1
    pos = np.empty(m, np.int64)
    kk = np.empty(m, np.int64)
    jj = np.empty(m, np.int64)
    mr = m if rays else 0
    o = np.empty((mr, 3), np.float32)
    d = np.empty((mr, 3), np.float32)
    tmax = np.empty(mr, np.float32)
    p = 0
    for g in range(G):
        for c in range(K):
            k = M[g, c]
            for a in range(K):
                if Q[g, c, a] > 0:
                    j = M[g, a]
                    pos[p] = (g * K + c) * K + a
                    kk[p] = k
                    jj[p] = j
                    if rays:
                        _ray_end(x, n_g, z, z_ng, k, j, o, d, tmax, p)
                    p += 1
    return pos, kk, jj, o, d, tmax


@kernel(_nrt=False)
def _groups_visibility(Q, Qflat, M, x, n_g, z, z_ng, fn, scene, rays, rays_u, valid, lanes):
    """Shadow rays of the positive technique terms ``Q[g, c, a] > 0`` (segments ``x_k → z_j``,
    ``k = M[g, c]``, ``j = M[g, a]``) in Embree packets of 8, in C order; a blocked term becomes 0
    (through ``Qflat``, the same memory flat). Returns the rays traced. The terms of one technique
    row are consecutive rays from the same ``x_k``, so a packet is coherent."""
    G, K, _ = Q.shape
    m = 0
    traced = 0
    for g in range(G):
        for c in range(K):
            k = M[g, c]
            if k < 0:
                continue
            for a in range(K):
                if Q[g, c, a] > 0:
                    m = _push_segment(x, n_g, z, z_ng, k, M[g, a], (g * K + c) * K + a, fn, scene, rays, rays_u,
                                      valid, lanes, m, Qflat)
                    traced += 1
    _trace_list(fn, scene, rays, valid, m, lanes, Qflat)
    return traced


def smis_groups(rec, M, bsdf, *, exact, occluded, shared, out, block=4096):
    """``estimators.path_reuse.smis_indirect_groups``'s shared-sample terms, added into ``out``;
    returns the counters.

    Groups are cut into parts of at most ``block`` groups; each part's technique terms
    (:func:`_groups_den`) and numerators (:func:`_groups_num`) are one kernel call each (parts
    write disjoint rows of ``out``: groups are disjoint; same sums in the same order). Exact,
    with a ``Tracer`` whose Embree packets are available (``Tracer.packets``): the part's shadow
    rays are traced between the two in packets of 8 by :func:`_groups_visibility`, all on one pool
    thread per part. Otherwise this thread traces a part's shadow rays through embreex (set up by
    its terms' task), while the kernels of the next part's terms and the previous part's
    numerators run on the pool.
    """
    from .parallel import default_workers
    G, K = M.shape
    C = _Ctx(rec, bsdf)
    M = np.ascontiguousarray(M, np.int64)
    shared = np.ascontiguousarray(shared, np.bool_)
    cnt = dict(smis_pairs=0, smis_pdf_evals=0, shadow_rays=0, smis_zero_denominator=0)
    if G == 0:
        return cnt
    workers = default_workers()
    per = 128 if exact else 256
    traced = isinstance(occluded, Tracer)     # rays set up here; a callable gets the index pairs
    parts = _spans(G, max(-(-G // block), min(4 * max(workers, 2), -(-G // per))))

    packets = occluded.packets if exact and traced else None

    def den(g0, g1, setup=True):
        B, Mb = g1 - g0, M[g0:g1]
        Q, QD, BD, FQ = np.zeros((B, K, K)), np.zeros((B, K)), np.zeros((B, K, K)), np.empty((B, K, K, 3))
        ev = _groups_den(0, B, Mb, shared, C.x, C.n_s, C.wi, C.t, C.bsdf, C.z, C.z_ng, C.pdf_wi, C.cos_i, C.frame,
                         C.wo_loc, C.kinds, C.itab, C.ftab, Q, QD, BD, FQ)
        rays = None
        if exact and setup:
            # The shadow rays' set-up here (on the pool), so that the caller's thread only traces.
            pos, kk, jj, o, d, tmax = _positive_terms(Q, Mb, C.x, C.n_g, C.z, C.z_ng, traced)
            rays = (pos, (o, d, tmax) if traced else (kk, jj)) if len(pos) else None
        return (Q, QD, BD, FQ), ev, rays

    def num(g0, g1, Q, QD, BD, FQ):
        B = g1 - g0
        return _groups_num(0, B, M[g0:g1], shared, exact, C.x, C.n_s, C.wo, C.wi, C.t, C.f_wi, C.bsdf, C.z, C.z_ng,
                           C.z_bsdf, C.z_ns, C.nee_wo, C.nee_w, C.cont_wo, C.cont_L, C.L_hat, C.frame, C.kinds,
                           C.albedo, C.itab, C.ftab, Q, QD, BD, FQ, out, np.zeros((B, K)),
                           np.empty((B * K * K, 3), np.int64))

    def visibility(Q, rays):
        if rays is not None:
            pos, setup = rays
            blocked = shadow_trace(occluded, setup, C)
            cnt["shadow_rays"] += len(pos)
            Q.reshape(-1)[pos[blocked]] = 0.0

    def whole_part(g0, g1):
        # Packets: terms, their shadow rays (traced in the kernel) and numerators on one thread.
        arrays, ev, _ = den(g0, g1, setup=False)
        Q = arrays[0]
        rays = _groups_visibility(Q, Q.reshape(-1), M[g0:g1], C.x, C.n_g, C.z, C.z_ng, np.uint64(packets.fn),
                                  np.uint64(packets.handle), *packets.buffers(), np.empty(8, np.int64))
        return num(g0, g1, *arrays), ev, rays

    results = []
    if packets is not None:
        for res, ev, rays in run_threads(whole_part, parts, workers):
            results.append(res)
            cnt["smis_pdf_evals"] += int(ev)
            cnt["shadow_rays"] += int(rays)
        occluded.rays_traced += cnt["shadow_rays"]
    elif not exact or workers <= 1:
        terms = run_threads(den, parts, workers)
        if exact:
            for arrays, _, rays in terms:
                visibility(arrays[0], rays)
        results = run_threads(num, [p + t[0] for p, t in zip(parts, terms)], workers)
        cnt["smis_pdf_evals"] += int(sum(t[1] for t in terms))
    else:
        pool = _executor(workers)
        nxt = pool.submit(den, *parts[0])
        pending = []
        for p, (g0, g1) in enumerate(parts):
            arrays, ev, rays = nxt.result()
            cnt["smis_pdf_evals"] += int(ev)
            if p + 1 < len(parts):
                nxt = pool.submit(den, *parts[p + 1])
            visibility(arrays[0], rays)
            pending.append(pool.submit(num, g0, g1, *arrays))
        results = [f.result() for f in pending]
    for pairs, zero in results:
        cnt["smis_pairs"] += int(pairs)
        cnt["smis_zero_denominator"] += int(zero)
    return cnt
