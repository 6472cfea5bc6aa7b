"""Grid cells, packed keys and groups of ``build_clusters`` (numba)."""
from __future__ import annotations

import math

import numpy as np

from ..jit import kernel

__all__ = ["cluster_cells", "cluster_order", "fill_groups"]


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
