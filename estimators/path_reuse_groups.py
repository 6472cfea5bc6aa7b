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
def _groups_den(g0, g1, go, M, shared, z_tr, x, ns, wi, t, bsdf, z, z_ng, pdf_wi, cos_i, frame, wo_loc, kinds, B,
                Q, QD, BD, FQ):
    """Technique terms of groups ``g0 ≤ g < g1`` into scratch rows ``g − go`` (zero on entry; below
    row ``g`` for short): ``Q[g, c, a]`` for technique ``M[g, c]`` and sample ``M[g, a]`` (side-tested
    unless ``z_tr[j]``: ``z_j``'s BSDF transmits), the generating term ``QD[g, a]``,
    ``BD = m_j·(z_j − x_k)``.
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
            QD[g - go, a] = pdf_wi[j] * abs(own_side) / t[j] ** 2
            tr = z_tr[j]
            for c in range(K):
                k = M[g, c]
                if k < 0 or c == a:
                    continue
                Dx, Dy, Dz = z[j, 0] - x[k, 0], z[j, 1] - x[k, 1], z[j, 2] - x[k, 2]
                b = Dx * mx + Dy * my + Dz * mz
                BD[g - go, c, a] = b
                if b * own_side > 0 or (tr and b != 0):
                    Q[g - go, c, a] = _q_closed(kinds, bsdf, ns, cos_i, k, Dx, Dy, Dz, Dx * Dx + Dy * Dy + Dz * Dz,
                                                abs(b))
                    evals += 1
    # Techniques whose BSDF is not cosine-only, in a loop of their own.
    for g in range(g0, g1):
        for a in range(K):
            j = M[g, a]
            if j < 0:
                continue
            for c in range(K):
                if Q[g - go, c, a] < 0:
                    k = M[g, c]
                    Dx, Dy, Dz = z[j, 0] - x[k, 0], z[j, 1] - x[k, 1], z[j, 2] - x[k, 2]
                    d2 = Dx * Dx + Dy * Dy + Dz * Dz
                    if not d2 > 0:
                        Q[g - go, c, a] = 0.0
                        continue
                    dist = math.sqrt(d2)
                    ux, uy, uz = Dx / dist, Dy / dist, Dz / dist
                    lx = frame[k, 0, 0] * ux + frame[k, 0, 1] * uy + frame[k, 0, 2] * uz
                    ly = frame[k, 1, 0] * ux + frame[k, 1, 1] * uy + frame[k, 1, 2] * uz
                    lz = frame[k, 2, 0] * ux + frame[k, 2, 1] * uy + frame[k, 2, 2] * uz
                    f0, f1, f2, p = eval_local(B, bsdf[k], wo_loc[k, 0], wo_loc[k, 1], wo_loc[k, 2], lx, ly, lz)
                    FQ[g - go, c, a, 0], FQ[g - go, c, a, 1], FQ[g - go, c, a, 2] = f0, f1, f2
                    Q[g - go, c, a] = p * abs(BD[g - go, c, a]) / dist / d2
    return evals


@kernel(inline="always")
def _z_side(x, z, zn0, zn1, zn2, i, j):
    """The row of ``z_Rc[j]`` for query ``x_i``: 0 where ``x_i`` is above ``z_j``'s shading
    surface (normal ``zn``), 1 below, −1 on it (the suffix is 0 there)."""
    lz = (x[i, 0] - z[j, 0]) * zn0 + (x[i, 1] - z[j, 1]) * zn1 + (x[i, 2] - z[j, 2]) * zn2
    if lz == 0:
        return -1
    return 0 if lz > 0 else 1


@kernel(_nrt=False)
def _groups_num(g0, g1, go, M, shared, z_tr, exact, x, ns, wo, wi, t, f_wi, bsdf, z, z_ng, z_bsdf, z_fr, nee_lo, nee_w,
                cont_lo, cont_L, L_hat, z_Rc, frame, kinds, albedo, B, Q, QD, BD, FQ, out, den_, pend):
    """Numerators of groups ``g0 ≤ g < g1`` over the shared denominators; adds into ``out``.
    Returns ``(pairs, zero denominators)``. Pairs whose BSDFs have no closed form are done in a
    loop of their own (the hot loop stays small).

    Exact, with cosine-only BSDFs at ``x_i`` and ``z_j``: ``f(x_i → z_j)·|cos θ_z|/d²`` is
    ``albedo_i`` times the visible technique term ``Q = q_i(z_j)`` (the same cosines and distance),
    and the suffix is :class:`PassTwoRecords`' ``z_Rc[j]`` of the side ``x_i`` lies on, so such a
    pair needs neither a normalised direction nor a BSDF evaluation. With any other BSDF at ``x_i``
    and a cosine-only one at ``z_j``, ``x_i``'s value is the one its technique term evaluated
    (``FQ``)."""
    K = M.shape[1]
    pairs = 0
    zero = 0
    npend = 0         # den_ (rows g − go, K) and pend ((g1 − g0) K², 3): the caller's scratch
    for g in range(g0, g1):
        for a in range(K):
            j = M[g, a]
            if j < 0 or not shared[j]:
                continue
            den = QD[g - go, a]
            for c in range(K):
                if c != a:
                    den += Q[g - go, c, a]
            den_[g - go, a] = den
            mx, my, mz = z_ng[j, 0], z_ng[j, 1], z_ng[j, 2]
            own_side = mx * wi[j, 0] + my * wi[j, 1] + mz * wi[j, 2]
            tr = z_tr[j]
            z_cos = exact and kinds[z_bsdf[j]] != 0
            zn0, zn1, zn2 = z_fr[j, 2, 0], z_fr[j, 2, 1], z_fr[j, 2, 2]
            for c in range(K):
                i = M[g, c]
                if i < 0:
                    continue
                own = c == a
                if not own:
                    if not (BD[g - go, c, a] * own_side > 0 or (tr and BD[g - go, c, a] != 0)):
                        continue
                    if exact and not Q[g - go, c, a] > 0:
                        continue
                pairs += 1
                if not den > 0:
                    zero += 1
                    continue
                bi = bsdf[i]
                side = _z_side(x, z, zn0, zn1, zn2, i, j) if not own and z_cos else 2
                if side < 0:
                    continue
                if side < 2 and kinds[bi] != 0:
                    q = Q[g - go, c, a]
                    out[i, 0] += albedo[bi, 0] * z_Rc[j, side, 0] * q / den
                    out[i, 1] += albedo[bi, 1] * z_Rc[j, side, 1] * q / den
                    out[i, 2] += albedo[bi, 2] * z_Rc[j, side, 2] * q / den
                    continue
                if side < 2:
                    # x_i's value came with its technique term (FQ), |cos θ_z|/d² from BD.
                    ex, ey, ez = z[j, 0] - x[i, 0], z[j, 1] - x[i, 1], z[j, 2] - x[i, 2]
                    d2 = ex * ex + ey * ey + ez * ez
                    s = abs(BD[g - go, c, a]) / math.sqrt(d2) / d2 / den
                    out[i, 0] += FQ[g - go, c, a, 0] * z_Rc[j, side, 0] * s
                    out[i, 1] += FQ[g - go, c, a, 1] * z_Rc[j, side, 1] * s
                    out[i, 2] += FQ[g - go, c, a, 2] * z_Rc[j, side, 2] * s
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
                        R0, R1, R2, oka = _suffix_R_closed(kinds, albedo, z_bsdf, z_fr, nee_lo, nee_w, cont_lo,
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
            f0, f1, f2 = FQ[g - go, c, a, 0], FQ[g - go, c, a, 1], FQ[g - go, c, a, 2]
        else:
            f0, f1, f2, _ = _eval_x(B, kinds, albedo, bsdf[i], ns, frame, i, wo[i, 0], wo[i, 1], wo[i, 2],
                                    wx, wy, wz)
        if exact:
            R0, R1, R2 = _suffix_R(B, kinds, albedo, z_bsdf, z_fr, nee_lo, nee_w, cont_lo, cont_L, j,
                                   -wx, -wy, -wz)
        else:
            R0, R1, R2 = L_hat[j, 0], L_hat[j, 1], L_hat[j, 2]
        s = abs(z_ng[j, 0] * wx + z_ng[j, 1] * wy + z_ng[j, 2] * wz) / d2 / den_[g - go, a]
        out[i, 0] += f0 * R0 * s
        out[i, 1] += f1 * R1 * s
        out[i, 2] += f2 * R2 * s
    return pairs, zero


@kernel(_nrt=False)
def _groups_fused(g0, g1, M, shared, z_tr, exact, trace, x, ns, n_g, wo, wi, t, f_wi, pdf_wi, bsdf, z, z_ng, z_bsdf,
                  z_fr, nee_lo, nee_w, cont_lo, cont_L, L_hat, z_Rc, cos_i, frame, wo_loc, kinds, albedo, B, fn, scene,
                  rays, rays_u, valid, lanes, Q, Qflat, QD, BD, FQ, den_, pend, out):
    """Groups ``g0 ≤ g < g1`` one at a time: technique terms (:func:`_groups_den`), with ``trace``
    their shadow rays in Embree packets (:func:`groups_visibility`), numerators
    (:func:`_groups_num`), all in one group's scratch (``Q``, ``BD``: ``(1, K, K)``, ``QD``,
    ``den_``: ``(1, K)``, ``FQ``: ``(1, K, K, 3)``, ``pend``: ``(K², 3)``), which stays in cache
    instead of a part's ``(G, K, K)`` arrays. The same terms and sums, in the same order, as the
    three kernels over a part. Returns ``(pdf evaluations, rays traced, pairs, zero denominators)``."""
    K = M.shape[1]
    evals = 0
    traced = 0
    pairs = 0
    zero = 0
    for g in range(g0, g1):
        for c in range(K):
            QD[0, c] = 0.0
            for a in range(K):
                Q[0, c, a] = 0.0
                BD[0, c, a] = 0.0
        evals += _groups_den(g, g + 1, g, M, shared, z_tr, x, ns, wi, t, bsdf, z, z_ng, pdf_wi, cos_i, frame, wo_loc,
                             kinds, B, Q, QD, BD, FQ)
        if trace:
            traced += groups_visibility(g, g + 1, g, Q, Qflat, M, x, n_g, z, z_ng, fn, scene, rays, rays_u, valid,
                                        lanes)
        p, zz = _groups_num(g, g + 1, g, M, shared, z_tr, exact, x, ns, wo, wi, t, f_wi, bsdf, z, z_ng, z_bsdf, z_fr,
                            nee_lo, nee_w, cont_lo, cont_L, L_hat, z_Rc, frame, kinds, albedo, B, Q, QD, BD, FQ, out, den_,
                            pend)
        pairs += p
        zero += zz
    return evals, traced, pairs, zero


def smis_groups(rec, M, bsdf, *, exact, occluded, shared, out, block=4096):
    """``estimators.path_reuse.smis_indirect_groups``'s shared-sample terms, added into ``out``;
    returns the counters.

    Groups are cut into parts (parts write disjoint rows of ``out``: groups are disjoint; same sums
    in the same order). Practical, or exact with a ``Tracer`` whose Embree packets are available
    (``Tracer.packets``): each part is one :func:`_groups_fused` call on a pool thread, group by
    group (terms, shadow rays in packets of 8, numerators). Otherwise (parts of at most ``block``
    groups) each part's technique terms (:func:`_groups_den`) and numerators (:func:`_groups_num`)
    are one kernel call each, and this thread traces a part's shadow rays through embreex (set up by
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
        ev = _groups_den(0, B, 0, Mb, shared, C.z_tr, C.x, C.n_s, C.wi, C.t, C.bsdf, C.z, C.z_ng, C.pdf_wi, C.cos_i,
                         C.frame, C.wo_loc, C.kinds, C.B, Q, QD, BD, FQ)
        rays = None
        if exact and setup:
            # The shadow rays' set-up here (on the pool), so that the caller's thread only traces.
            pos, kk, jj, o, d, tmax = positive_terms(Q, Mb, C.x, C.n_g, C.z, C.z_ng, traced)
            rays = (pos, (o, d, tmax) if traced else (kk, jj)) if len(pos) else None
        return (Q, QD, BD, FQ), ev, rays

    def num(g0, g1, Q, QD, BD, FQ):
        B = g1 - g0
        return _groups_num(0, B, 0, M[g0:g1], shared, C.z_tr, exact, C.x, C.n_s, C.wo, C.wi, C.t, C.f_wi, C.bsdf, C.z,
                           C.z_ng, C.z_bsdf, C.z_fr, C.nee_lo, C.nee_w, C.cont_lo, C.cont_L, C.L_hat, C.z_Rc, C.frame,
                           C.kinds,
                           C.albedo, C.B, Q, QD, BD, FQ, out, np.zeros((B, K)),
                           np.empty((B * K * K, 3), np.int64))

    def visibility(Q, rays):
        if rays is not None:
            pos, setup = rays
            blocked = shadow_trace(occluded, setup, C)
            cnt["shadow_rays"] += len(pos)
            Q.reshape(-1)[pos[blocked]] = 0.0

    def fused_part(g0, g1):
        # Terms, their shadow rays (traced in the kernel) and numerators, group by group.
        Q = np.zeros((1, K, K))
        if packets is not None:
            fn, handle, buffers = np.uint64(packets.fn), np.uint64(packets.handle), packets.buffers()
        else:
            fn, handle, buffers = np.uint64(0), np.uint64(0), (np.zeros(0, np.float32), np.zeros(0, np.uint32),
                                                               np.zeros(0, np.int32))
        return _groups_fused(g0, g1, M, shared, C.z_tr, exact, packets is not None, C.x, C.n_s, C.n_g, C.wo, C.wi,
                             C.t, C.f_wi, C.pdf_wi, C.bsdf, C.z, C.z_ng, C.z_bsdf, C.z_fr, C.nee_lo, C.nee_w,
                             C.cont_lo, C.cont_L, C.L_hat, C.z_Rc, C.cos_i, C.frame, C.wo_loc, C.kinds, C.albedo, C.B, fn,
                             handle, *buffers, np.empty(8, np.int64), Q, Q.reshape(-1), np.zeros((1, K)),
                             np.zeros((1, K, K)), np.empty((1, K, K, 3)), np.zeros((1, K)),
                             np.empty((K * K, 3), np.int64), out)

    results = []
    if packets is not None or not exact:
        fparts = _spans(G, min(4 * max(workers, 2), -(-G // per)))
        for ev, rays, pairs, zero in run_threads(fused_part, fparts, workers):
            results.append((pairs, zero))
            cnt["smis_pdf_evals"] += int(ev)
            cnt["shadow_rays"] += int(rays)
        if packets is not None:
            occluded.rays_traced += cnt["shadow_rays"]
    elif workers <= 1:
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
