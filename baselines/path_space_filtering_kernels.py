"""Compiled kernel of path space filtering's full-ball filter (numba).

:func:`ball_mean` averages, for every query record ``i``, the contributions ``c_j`` of *every*
valid record within ``‖x_j − x_i‖ < r_i`` that passes the prefix-only similarity mask (equal
``key``, ``n_i·n_j >= min_cos``, ``filt[j]``), the query included: Keller et al.'s filter over the
whole ball, no neighbour cap and no random subset. Queries with ``filt[i]`` False (vertices not
rough enough to filter) keep their own ``c_i``. The records are binned in a hashed uniform grid of
cell edge ``max r_i`` (the 27 cells around a query hold its ball); each query sums its neighbours
in a fixed order (cells, then bucket slots), so the result does not depend on the thread
schedule. ``tests/reuse_reference.py`` has the brute-force numpy version the tests compare with.
"""
from __future__ import annotations

import math

import numpy as np

from transport.jit import kernel
from transport.path_reuse.gather_kernels import _grid_build, _hash
from transport.parallel import run_threads
from transport.path_reuse.threads import parts as _parts, spans as _spans

__all__ = ["ball_mean", "neighbour_mean"]


@kernel(_nrt=False)
def _ball_mean_rows(radius, start, cells, sx, sj_, h, mask, key, use_key, nrm, min_cos, use_nrm, filt, c,
                    out, count, s0, s1):
    """Queries at the grid slots ``s0 ≤ s < s1`` (slot ``s`` holds record ``sj_[s]``)."""
    for s in range(s0, s1):
        i = sj_[s]
        ri = radius[i]
        if not filt[i] or ri <= 0:
            out[i, 0], out[i, 1], out[i, 2] = c[i, 0], c[i, 1], c[i, 2]
            count[i] = 1
            continue
        bound = ri * ri
        xi0, xi1, xi2 = sx[s, 0], sx[s, 1], sx[s, 2]
        g0 = np.int64(math.floor(xi0 / h))
        g1 = np.int64(math.floor(xi1 / h))
        g2 = np.int64(math.floor(xi2 / h))
        a0 = a1 = a2 = 0.0
        m = 0
        for a in range(-1, 2):
            for b in range(-1, 2):
                for e in range(-1, 2):
                    hx, hy, hz = g0 + a, g1 + b, g2 + e
                    hb = _hash(hx, hy, hz, mask)
                    for t in range(start[hb], start[hb + 1]):
                        if cells[t, 0] != hx or cells[t, 1] != hy or cells[t, 2] != hz:
                            continue
                        j = sj_[t]
                        if j != i:
                            e0, e1, e2 = sx[t, 0] - xi0, sx[t, 1] - xi1, sx[t, 2] - xi2
                            if e0 * e0 + e1 * e1 + e2 * e2 >= bound or not filt[j]:
                                continue
                            if use_key and key[j] != key[i]:
                                continue
                            if use_nrm and (nrm[i, 0] * nrm[j, 0] + nrm[i, 1] * nrm[j, 1]
                                            + nrm[i, 2] * nrm[j, 2]) < min_cos:
                                continue
                        a0 += c[j, 0]
                        a1 += c[j, 1]
                        a2 += c[j, 2]
                        m += 1
        out[i, 0], out[i, 1], out[i, 2] = a0 / m, a1 / m, a2 / m
        count[i] = m


def ball_mean(x, valid, radius, c, *, filt, key=None, normals=None, min_cos=-np.inf):
    """Masked mean of ``c`` over every record in each query's ball: ``(mean (n, 3), count (n,))``.

    Parameters
    ----------
    x : (n, 3) float
        Record positions (the queries are the same records).
    valid : (n,) bool
        Rows that exist; invalid rows get mean 0 and count 0 and are nobody's neighbour.
    radius : (n,) or float
        Per-query radius ``r_i`` (strict inequality; ``0`` keeps the query's own ``c_i``).
    c : (n, 3) float
        Contributions to average.
    filt : (n,) bool
        Records that may be filtered: a query with ``filt[i]`` False keeps ``c_i``; a record with
        ``filt[j]`` False is no other query's neighbour.
    key, normals, min_cos
        Prefix-only similarity mask: ``key[i] == key[j]`` and ``normals[i]·normals[j] >= min_cos``.
    """
    x = np.ascontiguousarray(x, np.float64)
    n = len(x)
    c = np.ascontiguousarray(c, np.float64)
    radius = np.ascontiguousarray(np.broadcast_to(np.asarray(radius, np.float64), (n,)))
    valid = np.asarray(valid, bool)
    rows = np.flatnonzero(valid)
    if np.any(~np.isfinite(radius[rows])) or np.any(radius[rows] < 0):
        raise ValueError("filter radius must be finite and >= 0")
    out = np.zeros((n, 3))
    count = np.zeros(n, np.int64)
    if len(rows) == 0:
        return out, count
    filt = np.ascontiguousarray(np.asarray(filt, bool) & valid)
    kk = np.zeros(1, np.int64) if key is None else np.ascontiguousarray(key, np.int64)
    nn = np.zeros((1, 3)) if normals is None else np.ascontiguousarray(normals, np.float64)
    r_max = float(radius[rows].max())
    # Cells of the largest radius, but not so small against the coordinates that indices overflow.
    h = max(r_max, 1e-9 * float(np.abs(x[rows]).max()), 1e-300)
    T = 1 << int(np.ceil(np.log2(max(2 * len(rows), 2))))
    start, cells, sx, sj = _grid_build(x, rows, h, T - 1)
    args = (radius, start, cells, sx, sj, h, T - 1, kk, key is not None, nn, float(min_cos), normals is not None,
            filt, c, out, count)
    run_threads(_ball_mean_rows, [args + s for s in _spans(len(rows), _parts(len(rows)))])
    return out, count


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
