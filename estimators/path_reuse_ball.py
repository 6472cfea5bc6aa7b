"""Compiled SMIS over per-query balls (``smis_indirect``'s kernels): numerators, technique terms and
denominators of eq. 17, per sample ``j``.

The technique term ``q_k(z_j)`` (and, exact, its shadow ray ``V(x_k, z_j)``) does not depend on
the query ``i``, so it is evaluated once per distinct pair ``(k, j)`` over all queries that reuse
``j``: the same estimator with far fewer pdf evaluations and shadow rays than a per-query
evaluation, since nearby queries share most of their neighbours. Work items write disjoint rows
and every sum runs in a fixed order, so results do not depend on the thread schedule.
"""
from __future__ import annotations

import math

import numpy as np

from transport.jit import kernel
from transport.path_reuse.bsdf_terms import (PassTwoRecords, _eval_x, _f_closed, _q_closed, _q_general, _suffix_R_closed,
                                             _suffix_R)
from transport.path_reuse.shadow_rays import shadow_setup, shadow_trace, terms_visibility
from transport.parallel import run_threads, thread_pool
from transport.path_reuse.threads import parts as _parts, spans as _spans
from transport.parallel import default_workers
from transport.rays import Tracer

__all__ = ["smis_ball"]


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


@kernel(_nrt=False)
def _ball_numerators(j0, j1, off, ui, ua, idx, exact, own_only, z_tr, x, ns, wo, wi, t, f_wi, bsdf, z, z_ng,
                     z_bsdf, z_fr, nee_lo, nee_w, cont_lo, cont_L, L_hat, cos_i, frame, wo_loc, kinds, albedo,
                     B, NUM, CIJ, LIVE, stamp, pk, pq, pb, poff, list_techniques):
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
                    R0, R1, R2, oka = _suffix_R_closed(kinds, albedo, z_bsdf, z_fr, nee_lo, nee_w, cont_lo, cont_L,
                                                       j, -wx, -wy, -wz)
                    okf = okf and oka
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
            f0, f1, f2, _ = _eval_x(B, kinds, albedo, bsdf[i], ns, frame, i,
                                    wo[i, 0], wo[i, 1], wo[i, 2], wx, wy, wz)
            if exact:
                R0, R1, R2 = _suffix_R(B, kinds, albedo, z_bsdf, z_fr, nee_lo, nee_w, cont_lo, cont_L, j,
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
        tr = z_tr[j]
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
                if not (b * c > 0 or (tr and b != 0)):    # z_j transmits: every side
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
                pq[q] = _q_general(B, bsdf, frame, wo_loc, k, Dx, Dy, Dz,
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
def _ball_finish(j0, j1, off, ui, ua, idx, exact, own_only, z_tr, pdf_wi, wi, t, z_ng, NUM, CIJ, LIVE,
                 q_front, q_back, pk, pq, pb, poff):
    """Phase C for samples ``j0 ≤ j < j1``: each live use's denominator over its own ``S_i`` from
    the shared technique terms; ``NUM[u]`` becomes the contribution of use ``u``. Returns
    ``(live pairs, zero denominators)``.

    The technique terms of sample ``j`` are scattered into two dense per-thread arrays (length
    ``n + 1``, zero between samples): ``q_front[k]`` for techniques on the side of ``z_j``'s
    surface its normal points to, ``q_back[k]`` for the other side (a technique only weights
    queries on its own side; where ``z_j``'s BSDF transmits, both arrays get every term), and
    ``q_*[j]`` the generating prefix's own term. A denominator is
    then a branch-free sum over the row ``idx[i]`` in slot order (empty slots hold the sentinel
    ``n``, whose entry stays 0; adding the zeros of absent terms leaves every sum unchanged).
    """
    K = idx.shape[1]
    pairs = 0
    zero = 0
    for j in range(j0, j1):
        p0, p1 = poff[j - j0], poff[j - j0 + 1]
        tr = z_tr[j]
        for p in range(p0, p1):
            if tr or pb[p] > 0:
                q_front[pk[p]] = pq[p]
            if tr or pb[p] < 0:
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
def _ball_denominators(j0, j1, off, ui, ua, idx, own_only, z_tr, x, ns, pdf_wi, wi, t, bsdf, z, z_ng, cos_i, frame,
                       wo_loc, kinds, B, NUM, CIJ, LIVE, stamp, q_front, q_back, touched):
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
        tr = z_tr[j]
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
                            v = _q_general(B, bsdf, frame, wo_loc, k, Dx, Dy, Dz, dd, abs(b))
                        evals += 1
                        if tr or b > 0:
                            q_front[k] = v
                        if tr or b < 0:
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


def smis_ball(rec, idx, bsdf, *, exact, occluded, rows, okj0, okj, own_only, block=8192):
    """SMIS over per-query neighbourhoods (``estimators.path_reuse.smis_indirect``), per sample.

    ``okj0``/``okj``: the sample ``j`` may be used by its own pixel / by others (carries radiance,
    reusable); ``own_only``: only the generating prefix may weight it. Returns ``(L (n, 3),
    counters dict)``. Practical: one sweep per part (:func:`_ball_denominators`). Exact, with a
    ``Tracer`` whose Embree packets are available: each part's terms, shadow rays and weights on
    one pool thread. Otherwise samples in blocks of ``block`` on one worker; on several, parts of
    2048 samples whose shadow rays this thread traces while the pool computes their neighbours.
    """
    run = _BallPass(rec, idx, bsdf, exact=exact, occluded=occluded, rows=rows, okj0=okj0, okj=okj,
                    own_only=own_only)
    workers = default_workers()
    n = run.n
    if not exact:
        results = run.practical_parts(workers)
    elif run.packets is not None:
        results = run.packet_parts(workers)
    elif workers <= 1:
        results = run.blocked_parts(block, workers)
    else:
        results = run.pipelined_parts(workers)
    for pairs, zero in results:
        run.cnt["smis_pairs"] += int(pairs)
        run.cnt["smis_zero_denominator"] += int(zero)
    L = np.zeros((n, 3))
    run_threads(_sum_live, [(run.NUM, run.LIVE, run.upos, L, a, b) for a, b in _spans(n, _parts(n, 8192))])
    return L, run.cnt


class _BallPass:
    """One call of :func:`smis_ball`: the uses' CSR, per-use scratch (numerators, cosines, live
    marks), per-thread scratch, and one method per schedule of the three phases (A: numerators and
    technique terms, B: their shadow rays, C: weights)."""

    def __init__(self, rec, idx, bsdf, *, exact, occluded, rows, okj0, okj, own_only):
        n, self.K = idx.shape
        self.n, self.exact, self.occluded = n, exact, occluded
        self.C = PassTwoRecords(rec, bsdf)
        idx = np.ascontiguousarray(idx, np.int32)
        self.own_only = np.ascontiguousarray(own_only, np.bool_)
        self.off, self.ui, self.ua, self.upos = uses(
            idx, np.ascontiguousarray(rows, np.int64), np.ascontiguousarray(okj0, np.bool_),
            np.ascontiguousarray(okj, np.bool_), n)
        self.idx = _sentinel_rows(idx, n)
        n_uses = len(self.ui)
        self.NUM = np.empty((n_uses, 3))            # per use, in the CSR's order
        self.CIJ = np.empty(n_uses)
        self.LIVE = np.zeros(n_uses, np.int8)
        self.cnt = dict(smis_pairs=0, smis_pdf_evals=0, shadow_rays=0, smis_zero_denominator=0)
        self.scratch = {}
        self.packets = occluded.packets if exact and isinstance(occluded, Tracer) else None

    def per_thread(self):
        """This thread's listing stamps, the two dense technique-term arrays (:func:`_ball_finish`)
        and the touched list."""
        import threading
        key = threading.get_ident()
        if key not in self.scratch:
            n = self.n
            self.scratch[key] = np.full(n, -1, np.int64), np.zeros(n + 1), np.zeros(n + 1), np.empty(n, np.int64)
        return self.scratch[key]

    def numerators(self, j0, j1, pk, pq, pb, poff, list_techniques):
        C = self.C
        return _ball_numerators(j0, j1, self.off, self.ui, self.ua, self.idx, self.exact, self.own_only, C.z_tr, C.x, C.n_s,
                                C.wo, C.wi, C.t, C.f_wi, C.bsdf, C.z, C.z_ng, C.z_bsdf, C.z_fr, C.nee_lo, C.nee_w,
                                C.cont_lo, C.cont_L, C.L_hat, C.cos_i, C.frame, C.wo_loc, C.kinds, C.albedo, C.B, self.NUM, self.CIJ, self.LIVE, self.per_thread()[0], pk, pq, pb,
                                poff, list_techniques)

    def practical(self, j0, j1):
        e = np.empty(0, np.int32)
        self.numerators(j0, j1, e, np.empty(0), np.empty(0), np.empty(1, np.int64), False)
        stamp, q_front, q_back, touched = self.per_thread()
        C = self.C
        return _ball_denominators(j0, j1, self.off, self.ui, self.ua, self.idx, self.own_only, C.z_tr, C.x, C.n_s, C.pdf_wi,
                                  C.wi, C.t, C.bsdf, C.z, C.z_ng, C.cos_i, C.frame, C.wo_loc, C.kinds, C.B, self.NUM, self.CIJ, self.LIVE, stamp, q_front, q_back, touched)

    def terms(self, j0, j1, setup=True):
        """Phase A; with ``setup`` also the shadow rays' set-up (on the pool, so that the caller's
        thread only traces)."""
        bound = (self.K - 1) * int(self.off[j1] - self.off[j0])
        pk = np.empty(bound, np.int32)
        pq = np.empty(bound)
        pb = np.empty(bound)
        poff = np.empty(j1 - j0 + 1, np.int64)
        m = self.numerators(j0, j1, pk, pq, pb, poff, True)
        pk, pq, pb = pk[:m], pq[:m], pb[:m]
        if not setup:
            return pk, pq, pb, poff, None
        test = np.flatnonzero(pq > 0)
        rays = None
        if len(test):
            jj = np.repeat(np.arange(j0, j1), np.diff(poff))[test]
            rays = shadow_setup(self.occluded, pk[test], jj, self.C)
        return pk, pq, pb, poff, (test, rays)

    def weights(self, j0, j1, pk, pq, pb, poff):
        """Phase C."""
        _, q_front, q_back, _ = self.per_thread()
        C = self.C
        return _ball_finish(j0, j1, self.off, self.ui, self.ua, self.idx, self.exact, self.own_only, C.z_tr, C.pdf_wi, C.wi,
                            C.t, C.z_ng, self.NUM, self.CIJ, self.LIVE, q_front, q_back, pk, pq, pb, poff)

    def visibility(self, pk, pq, rays):
        """Phase B on this thread: a blocked technique term becomes 0."""
        self.cnt["smis_pdf_evals"] += len(pk)
        test, setup = rays
        if len(test):
            blocked = shadow_trace(self.occluded, setup, self.C)
            self.cnt["shadow_rays"] += len(test)
            pq[test[blocked]] = 0.0

    def whole_part(self, j0, j1):
        """All three phases on one pool thread, the shadow rays traced in the kernel (packets)."""
        pk, pq, pb, poff, _ = self.terms(j0, j1, setup=False)
        P, C = self.packets, self.C
        rays = terms_visibility(j0, pk, pq, poff, C.x, C.n_g, C.z, C.z_ng, np.uint64(P.fn), np.uint64(P.handle),
                                *P.buffers(), np.empty(8, np.int64))
        return self.weights(j0, j1, pk, pq, pb, poff), len(pk), rays

    def practical_parts(self, workers):
        results = []
        for pairs, zero, evals in run_threads(self.practical, _spans(self.n, _parts(self.n, 1024)), workers):
            self.cnt["smis_pdf_evals"] += int(evals)
            results.append((pairs, zero))
        return results

    def packet_parts(self, workers):
        n = self.n
        results = []
        for res, evals, rays in run_threads(self.whole_part, _spans(n, max(_parts(n, 1024), -(-n // 2048))), workers):
            results.append(res)
            self.cnt["smis_pdf_evals"] += int(evals)
            self.cnt["shadow_rays"] += int(rays)
        self.occluded.rays_traced += self.cnt["shadow_rays"]
        return results

    def blocked_parts(self, block, workers):
        results = []
        for b0 in range(0, self.n, block):
            b1 = min(self.n, b0 + block)
            spans = [(b0 + a, b0 + b) for a, b in _spans(b1 - b0, _parts(b1 - b0, 1024))]
            res = run_threads(self.terms, spans, workers)
            for pk, pq, pb, poff, rays in res:
                self.visibility(pk, pq, rays)
            results += run_threads(self.weights, [s + r[:4] for s, r in zip(spans, res)], workers)
        return results

    def pipelined_parts(self, workers):
        """This thread traces a part's rays while the pool computes the next part's terms and the
        previous part's weights (parts touch disjoint uses)."""
        parts = _spans(self.n, max(1, -(-self.n // 2048)))
        pool = thread_pool(workers)
        nxt = pool.submit(self.terms, *parts[0])
        pending = []
        for p, (j0, j1) in enumerate(parts):
            pk, pq, pb, poff, rays = nxt.result()
            if p + 1 < len(parts):
                nxt = pool.submit(self.terms, *parts[p + 1])
            self.visibility(pk, pq, rays)
            pending.append(pool.submit(self.weights, j0, j1, pk, pq, pb, poff))
        return [f.result() for f in pending]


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
