"""Neighbour gather on a hashed uniform grid (numba), shared by SMIS and path space filtering.

:func:`gather_ball` gives ``gather_neighbours``' capped random neighbourhoods: by default each
grid cell's 27-cell neighbourhood is listed once, sorted by the records' random keys, and every
query of the cell takes the first ``cap − 1`` records within its radius that pass the prefix-only
mask (with ``candidates``: an exact k-nearest search in Chebyshev rings first). No randomness
inside kernels: the random keys are drawn by the caller's Generator. Work items write disjoint
rows, so the table does not depend on the thread schedule.
"""
from __future__ import annotations

import math

import numpy as np

from ..jit import kernel
from ..parallel import run_threads
from .threads import parts as _parts, spans as _spans

__all__ = ["gather_ball", "mask_rows"]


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


@kernel(inline="always")
def _keep_nearest(bd, bj, c, kc):
    """Keep the ``kc`` nearest of the ``c`` buffered candidates: ``(kc, their largest distance²)``."""
    _select(bd, bj, c, kc)
    bound = bd[0]
    for p in range(1, kc):
        bound = max(bound, bd[p])
    return kc, bound


@kernel(inline="always")
def _offer(bd, bj, c, kc, full, bound, d2, j):
    """Buffer record ``j`` at distance² ``d2`` when it lies inside ``bound`` (on it, once the buffer
    was full); a full buffer keeps its ``kc`` nearest and tightens the bound: ``(c, full, bound)``."""
    if d2 < bound or (full and d2 == bound):
        bd[c] = d2
        bj[c] = j
        c += 1
        if c == len(bd):
            c, bound = _keep_nearest(bd, bj, c, kc)
            full = True
    return c, full, bound


@kernel(_nrt=False)
def _gather_rows(x, rows, radius, start, cells, sx, sj_, h, mask, lo, hi, kc, cap, keys, key, use_key, nrm,
                 min_cos, use_nrm, out, bd, bj, ak, aj, r0, r1):
    """Queries ``rows[r0:r1]``: the ``kc`` nearest records within ``r_i`` (self included, as a
    k-nearest query does); masked; the ``cap − 1`` with the smallest random keys ``keys[j]``.
    ``bd``, ``bj`` (``4 kc + 64``) and ``ak``, ``aj`` (``kc``) are the caller's scratch."""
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
                    c, full, bound = _offer(bd, bj, c, kc, full, bound, d2, sj_[s])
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
                            c, full, bound = _offer(bd, bj, c, kc, full, bound, d2, sj_[s])
            # Unvisited cells are at least ring·h away.
            reach = ring * h
            if reach >= ri or ring >= ring_last:
                break
            if c >= kc:
                c, bound = _keep_nearest(bd, bj, c, kc)
                full = True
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
