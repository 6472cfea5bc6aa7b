"""Compiled SMIS over shared groups (``smis_indirect_groups``' kernels): each group's technique terms
and denominators once, then the numerators of all its members.
"""
from __future__ import annotations

import math

import numpy as np

from transport.jit import kernel
from transport.path_reuse.bsdf_terms import (PassTwoRecords, eval_local, _eval_x, _f_closed, _q_closed, _suffix_R,
                                             _suffix_R_closed)
from transport.path_reuse.shadow_rays import groups_visibility, positive_terms, shadow_trace
from transport.parallel import run_threads, thread_pool
from transport.path_reuse.threads import spans as _spans
from transport.parallel import default_workers
from transport.rays import Tracer

__all__ = ["smis_groups"]


@kernel(_nrt=False)
def _groups_den(g0, g1, M, shared, x, ns, wi, t, bsdf, z, z_ng, pdf_wi, cos_i, frame, wo_loc, kinds, B,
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
                    f0, f1, f2, p = eval_local(B, bsdf[k], wo_loc[k, 0], wo_loc[k, 1], wo_loc[k, 2], lx, ly, lz)
                    FQ[g, c, a, 0], FQ[g, c, a, 1], FQ[g, c, a, 2] = f0, f1, f2
                    Q[g, c, a] = p * abs(BD[g, c, a]) / dist / d2
    return evals


@kernel(_nrt=False)
def _groups_num(g0, g1, M, shared, exact, x, ns, wo, wi, t, f_wi, bsdf, z, z_ng, z_bsdf, z_ns, nee_wo, nee_w,
                cont_wo, cont_L, L_hat, frame, kinds, albedo, B, Q, QD, BD, FQ, out, den_, pend):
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
                        R0, R1, R2, oka = _suffix_R_closed(kinds, albedo, z_bsdf, z_ns, nee_wo, nee_w, cont_wo,
                                                           cont_L, j, -wx, -wy, -wz)
                        okf = okf and oka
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
            f0, f1, f2, _ = _eval_x(B, kinds, albedo, bsdf[i], ns, frame, i, wo[i, 0], wo[i, 1], wo[i, 2],
                                    wx, wy, wz)
        if exact:
            R0, R1, R2 = _suffix_R(B, kinds, albedo, z_bsdf, z_ns, nee_wo, nee_w, cont_wo, cont_L, j,
                                   -wx, -wy, -wz)
        else:
            R0, R1, R2 = L_hat[j, 0], L_hat[j, 1], L_hat[j, 2]
        s = abs(z_ng[j, 0] * wx + z_ng[j, 1] * wy + z_ng[j, 2] * wz) / d2 / den_[g - g0, a]
        out[i, 0] += f0 * R0 * s
        out[i, 1] += f1 * R1 * s
        out[i, 2] += f2 * R2 * s
    return pairs, zero


def smis_groups(rec, M, bsdf, *, exact, occluded, shared, out, block=4096):
    """``estimators.path_reuse.smis_indirect_groups``'s shared-sample terms, added into ``out``;
    returns the counters.

    Groups are cut into parts of at most ``block`` groups; each part's technique terms
    (:func:`_groups_den`) and numerators (:func:`_groups_num`) are one kernel call each (parts
    write disjoint rows of ``out``: groups are disjoint; same sums in the same order). Exact,
    with a ``Tracer`` whose Embree packets are available (``Tracer.packets``): the part's shadow
    rays are traced between the two in packets of 8 by :func:`groups_visibility`, all on one pool
    thread per part. Otherwise this thread traces a part's shadow rays through embreex (set up by
    its terms' task), while the kernels of the next part's terms and the previous part's
    numerators run on the pool.
    """
    G, K = M.shape
    C = PassTwoRecords(rec, bsdf)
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
                         C.wo_loc, C.kinds, C.B, Q, QD, BD, FQ)
        rays = None
        if exact and setup:
            # The shadow rays' set-up here (on the pool), so that the caller's thread only traces.
            pos, kk, jj, o, d, tmax = positive_terms(Q, Mb, C.x, C.n_g, C.z, C.z_ng, traced)
            rays = (pos, (o, d, tmax) if traced else (kk, jj)) if len(pos) else None
        return (Q, QD, BD, FQ), ev, rays

    def num(g0, g1, Q, QD, BD, FQ):
        B = g1 - g0
        return _groups_num(0, B, M[g0:g1], shared, exact, C.x, C.n_s, C.wo, C.wi, C.t, C.f_wi, C.bsdf, C.z, C.z_ng,
                           C.z_bsdf, C.z_ns, C.nee_wo, C.nee_w, C.cont_wo, C.cont_L, C.L_hat, C.frame, C.kinds,
                           C.albedo, C.B, Q, QD, BD, FQ, out, np.zeros((B, K)),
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
        rays = groups_visibility(Q, Q.reshape(-1), M[g0:g1], C.x, C.n_g, C.z, C.z_ng, np.uint64(packets.fn),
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
        pool = thread_pool(workers)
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
