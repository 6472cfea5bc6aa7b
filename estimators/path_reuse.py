r"""SMIS path reuse (paper §4, eqs. 13–17; ``../shared/paper/NOTES.md`` §4.2–4.3).

Every pixel's camera path is split at its first non-specular vertex ``x`` into a prefix ``ȳ`` and a
suffix ``z̄`` (eq. 13). The suffixes of the neighbouring pixels are reused at each query vertex
``x_i`` and combined with stochastic MIS over the neighbouring *prefixes* (the techniques), eq. 17:

.. math::  ⟨I(ȳ_i)⟩_{SMIS} = \sum_{j∈S_i} f_l(ȳ_i, z̄_j) / \sum_{k∈S_i} p(z̄_j | ȳ_k).

Derivation of what is exact (the estimator this module computes)
----------------------------------------------------------------
Write the suffix in the area measure of its first vertex ``z`` (normal ``m``) times the measure of
the rest ``z̄'``. Prefix ``k`` samples ``z`` through its BSDF at ``x_k``:

    p(z̄ | ȳ_k) = q_k(z) · p_rest(z̄' | z, ω_{z→x_k}),
    q_k(z)     = p_σ(x_k; ω_o^k → ω_kz) · |m·ω_kz| / d_kz² · V(x_k, z),

where ``p_rest`` is the pdf of the rest of the path, which depends on the incoming direction at
``z`` (BSDF sampling at ``z``) and on nothing else of the prefix. The suffix integrand for query
``i`` is

    f_l(ȳ_i, z̄) = f_s(x_i; ω_o^i, ω_iz) |n_i·ω_iz| · V(x_i, z) |m·ω_iz| / d_iz² · f_rest(z̄' | ω_{z→x_i}).

Conditioned on all prefixes, the neighbourhood ``S_i`` is fixed (it is chosen from prefix data and
independent randomness only: positions, radii, masks, a random subset), and every suffix
``z̄_j ~ p(·|ȳ_j)`` is drawn independently given its own prefix. Any weights with
``Σ_{j∈S_i} w_j(z̄) = 1`` wherever ``f_l(ȳ_i, z̄) ≠ 0`` and ``w_j = 0`` where ``p(z̄|ȳ_j) = 0``
therefore give the unbiased multi-sample MIS estimator ``Σ_j w_j(z̄_j) f_l(ȳ_i, z̄_j)/p(z̄_j|ȳ_j)``
(Veach's eq. 9.4 with one sample per technique; the paper's App. B, eq. 33). The full balance
heuristic would need ``p_rest`` of every ``k`` at ``z_j``; instead we take the balance heuristic on
the first vertex only,

    w_j(z̄) = q̃_j(z) / Σ_{k∈S_i} q̃_k(z),   q̃_k(z) = q_k(z) · s_k(z),

which is a partition of unity over ``S_i`` for every ``z̄``. ``s_k(z) = 1`` when ``x_k`` lies on
the same side of ``z``'s surface as ``x_i`` (else 0): a reflection-only BSDF at ``z`` continues into
the hemisphere of the incoming direction, so a prefix on the other side cannot generate the rest
``z̄'`` that query ``i`` integrates, and its weight must be 0 (condition C2). Where ``z``'s BSDF
transmits (``SceneBSDF.transmits``: the plugins in ``transport.path_reuse.pass1.TRANSMISSIVE_PLUGINS``)
the rest continues on either side, so ``s_k = 1`` for every ``k`` and queries on both sides use the
sample: the same denominator for all of them (keeping the side rule there while the generating
prefix's own term is always counted would weight another side's sample over this side's
techniques plus its own, no partition of unity). The query itself
``i ∈ S_i`` covers the whole support of ``f_l(ȳ_i, ·)`` (it is the path tracer's own technique).
Dividing, the factor ``q_j(z_j)`` and ``p_rest`` of the generating prefix cancel into

    L_ind(x_i) = Σ_{j∈S_i}  f_s(x_i; ω_o^i, ω_ij)|n_i·ω_ij| · V(x_i,z_j) |m_j·ω_ij|/d_ij² · R_j(ω_{z_j→x_i})
                            ─────────────────────────────────────────────────────────────
                            Σ_{k∈S_i} p_σ(x_k; ω_o^k → ω_kj) |m_j·ω_kj| / d_kj² · V(x_k, z_j) · s_k

with ``R_j(ω) = f_z(ω, ω_nee) nee_w + f_z(ω, ω_2) cont_L`` the suffix re-evaluated with the true
BSDF at ``z_j`` for the new incoming direction and the rest of suffix ``j``'s own estimate
(``transport.path_reuse.records.suffix_radiance``): ``f_rest(·|ω_{z→x_i})/p_rest(·|ω_{z→x_j})``.
This needs ``p_rest(·|ω_{z→x_j}) > 0`` wherever ``f_rest(·|ω_{z→x_i}) ≠ 0``, true for every
non-delta BSDF on the same side; the MIS weights between z's NEE and BSDF sampling stay those of
prefix ``j`` (a partition of unity for its rest integral). The ``|m_j·ω|`` factors do **not**
cancel between numerator and denominator (the notes' §4.3 sketch drops them): they are the
solid-angle-to-area Jacobians of different directions ``ω_ij`` and ``ω_kj``. Where ``z_j``'s BSDF
has a delta lobe the suffix cannot be re-evaluated: for such ``z̄`` the weights are
``w_j = [j = i]`` (still a partition of unity), so only the query's own suffix is used; the same
rule (both variants) applies to a suffix whose direction ``ω_j`` was sampled from a delta lobe of
``x_j``'s BSDF (plastic's coating): it belongs to the discrete part of the suffix measure, which
no other prefix can sample, while the other prefixes' smooth pdfs still weight the continuous part.

With ``S_i = {i}`` the estimator is exactly the path tracer's ``f_s|cos| L̂_i / p_σ`` (the stored
direction and distance are used for the generating prefix's own term).

Variants
--------
* ``exact`` (``smis_exact``, unbiased): shadow rays for ``V(x_i, z_j)`` and every ``V(x_k, z_j)``
  (``k ≠ j``), true BSDF at ``z_j``. ``V(x_k, z_j)`` does not depend on the query, so the compiled
  path traces each distinct ``(k, j)`` once for all queries that reuse ``j`` (25 / 49 rays per
  pixel at K = 16 / 32 on ``pr_cbox`` instead of the ``|S_i|² − |S_i|`` of a per-query
  evaluation; same estimator).
* ``practical`` (``smis_practical``, biased, labelled so): visibility assumed (``V ≡ 1``) and the
  suffix's BSDF value reused (``R_j = L̂_j``), the paper's speed-ups (notes §4.3).

The pixel value is ``L_pre + α_i (direct_i + L_ind(x_i))`` where ``direct_i`` is the full-weight
NEE at ``x_i`` (no MIS, so suffixes exclude emission at ``z``).
"""
from __future__ import annotations

import numpy as np

from transport.path_reuse.records import NeighbourMask, ReuseVertices, suffix_radiance, z_transmits
from transport.path_reuse.renderer import PathReuseRenderer

__all__ = ["smis_indirect", "smis_indirect_groups", "group_sample_masks", "SMISPathReuse", "SMISPractical", "SMISExact",
           "SMISPracticalGroups", "SMISExactGroups"]


def _normalize_rows(d):
    dist2 = np.einsum("...j,...j->...", d, d)
    dist = np.sqrt(dist2)
    return d / np.where(dist > 0, dist, 1.0)[..., None], dist2


def _frames(n_s):
    """Rows ``(s, t, n)`` of each record's local shading frame, ``(n, 3, 3)``."""
    from transport.sampling import build_frame
    s, t = build_frame(n_s)
    return np.stack([s, t, n_s], axis=1)


def _pdf_local(bsdf, ids, wi_l, wo_l):
    """BSDF-sampling pdfs in local frames through the adapter (grouped by BSDF id)."""
    out = np.zeros(len(ids))
    for b in np.unique(ids):
        m = ids == b
        out[m] = bsdf.pdf_local(int(b), wi_l[m], wo_l[m])
    return out


def _pair_terms(rec, pi, pj, own, w_ij, bsdf, exact):
    """Numerator factors of query ``pi`` reusing suffix ``pj`` along ``w_ij``: the query's BSDF
    ``f_i`` (stored for its own suffix, evaluated otherwise) and the suffix radiance ``R`` (stored,
    or, in the exact variant, re-evaluated for the new incoming direction at z)."""
    f_i = np.empty((len(pi), 3))
    f_i[own] = rec.f_wi[pi[own]]
    if (~own).any():
        f_i[~own] = bsdf.eval_pdf(rec.bsdf[pi[~own]], rec.n_s[pi[~own]], rec.wo[pi[~own]], w_ij[~own])[0]
    if not exact:
        return f_i, rec.L_hat[pj]
    R = np.empty((len(pi), 3))
    R[own] = rec.L_hat[pj[own]]
    if (~own).any():
        R[~own] = suffix_radiance(rec, pj[~own], -w_ij[~own], bsdf.eval_pdf)
    return f_i, R


def _technique_inputs(rec, bsdf):
    """What :func:`_technique_pdf_area` needs per record: ``(kinds, cos_i_rec, frame, wo_loc)``.
    Cosine-only BSDFs (diffuse, twosided diffuse) need only n_k·ω; the others their local frames
    (built once per record, only when some record needs them)."""
    kinds = bsdf.pdf_kinds
    cos_i_rec = np.einsum("ij,ij->i", rec.n_s, rec.wo)
    frame = wo_loc = None
    if kinds is None or np.any(kinds[rec.bsdf[rec.valid]] == 0):
        frame = _frames(rec.n_s)
        wo_loc = np.einsum("nij,nj->ni", frame, rec.wo)
    return kinds, cos_i_rec, frame, wo_loc


def _technique_pdf_area(rec, kk, Dn, dn2, bn, bsdf, kinds, cos_i_rec, frame, wo_loc):
    """Area-measure pdf that prefix ``kk`` generates suffix vertex ``z`` (one SMIS denominator term).

    ``Dn = z - x_k`` (unnormalised), ``dn2 = |Dn|²``, ``bn = |m_z · Dn|`` (the cosine at z times the
    distance). Diffuse-like BSDFs (``kinds`` 1: one-sided cosine, 2: two-sided) use the closed form
    ``cos_k |m·ω| / (π d²)`` without normalising directions; every other BSDF evaluates its pdf in
    the local frame of ``x_k``.
    """
    qv = np.zeros(len(kk))
    kind = kinds[rec.bsdf[kk]] if kinds is not None else np.zeros(len(kk), np.int8)
    inv = 1.0 / (np.pi * np.where(dn2 > 0, dn2, np.inf) ** 2)
    if np.any(kind != 0):
        a = np.einsum("ij,ij->i", Dn, rec.n_s[kk])
        ci = cos_i_rec[kk]
        qv = np.where(kind == 1, np.where((ci > 0) & (a > 0), a, 0.0),
                      np.where(ci * a > 0, np.abs(a), 0.0)) * bn * inv
    gen = np.flatnonzero(kind == 0)
    if len(gen):
        kg = kk[gen]
        dist = np.sqrt(dn2[gen])
        safe = np.where(dist > 0, dist, 1.0)
        w_loc = np.einsum("mij,mj->mi", frame[kg], Dn[gen] / safe[:, None])
        pdf_k = _pdf_local(bsdf, rec.bsdf[kg], wo_loc[kg], w_loc)
        qv[gen] = np.where(dist > 0, pdf_k * bn[gen] / safe / np.where(dist > 0, dn2[gen], 1.0), 0.0)
    return qv


def _occluded_fn(occluded):
    """``occluded(p, ng_p, q, ng_q)`` from a callable or a ``transport.rays.Tracer``."""
    from transport.rays import Tracer
    return occluded.occluded_between if isinstance(occluded, Tracer) else occluded


def _smis_ball_compiled(rec, idx, bsdf, exact, occluded, rows, cnt):
    """:func:`smis_indirect` by the compiled kernels (``estimators.path_reuse_ball.smis_ball``)."""
    from estimators.path_reuse_ball import smis_ball
    lhat = np.any(rec.L_hat != 0, axis=1) & rec.z_hit
    if exact:
        okj = rec.z_hit & ~rec.z_delta & ~rec.wi_delta & (np.any(rec.nee_w != 0, axis=1)
                                                            | np.any(rec.cont_L != 0, axis=1))
    else:
        okj = lhat & ~rec.wi_delta
    L, c = smis_ball(rec, idx, bsdf, exact=exact, occluded=occluded, rows=rows, okj0=lhat, okj=okj,
                     own_only=rec.wi_delta | (exact & rec.z_delta))
    for key, v in c.items():
        cnt[key] += v
    return L


def _candidate_pairs(rec, idx, rows, exact):
    """Candidate pairs (query ``i``, sample ``j``) whose suffix carries radiance: query rows, sample
    rows and the slot of ``j`` in ``S_i`` (0: ``j == i``)."""
    K = idx.shape[1]
    J = idx[rows]                                                   # (m, K)
    slot = np.broadcast_to(np.arange(K), J.shape)
    ok = J >= 0
    Jc = np.where(ok, J, 0)
    if exact:
        carries = np.where(slot == 0, np.any(rec.L_hat[Jc] != 0, axis=-1),
                           rec.z_hit[Jc] & ~rec.z_delta[Jc]
                           & (np.any(rec.nee_w[Jc] != 0, axis=-1) | np.any(rec.cont_L[Jc] != 0, axis=-1)))
    else:
        carries = np.any(rec.L_hat[Jc] != 0, axis=-1)
    # A suffix sampled from a delta lobe at x_j is used only by its own pixel.
    ok &= carries & rec.z_hit[Jc] & ((slot == 0) | ~rec.wi_delta[Jc])
    return np.broadcast_to(rows[:, None], J.shape)[ok], J[ok], slot[ok]


def smis_indirect(rec: ReuseVertices, idx: np.ndarray, bsdf, *, exact: bool,
                  occluded=None, chunk: int = 1 << 19, counters: dict | None = None) -> np.ndarray:
    """SMIS estimate of the indirect radiance leaving each ``x_i`` towards its camera (eq. 17).

    Parameters
    ----------
    rec : ReuseVertices
        Pass-1 records.
    idx : (n, K) int
        Neighbourhoods from ``gather_neighbours`` (``idx[i, 0] == i``; ``−1`` empty).
    bsdf : object
        BSDF adapter: ``eval_pdf(ids, n_s, w_in, w_out) -> (f·|cos θ_out| (m, 3), pdf (m,))`` in
        world space, ``w_in`` towards the viewer and ``w_out`` towards the light (Mitsuba's
        ``wi``/``wo``), and ``pdf_local(bsdf_id, wi_local, wo_local) -> (m,)`` for one BSDF in its
        local shading frame (``z`` = shading normal; frames from ``transport.sampling.build_frame``).
        Its ``kernel_table`` (``SceneBSDF``) selects the compiled path (``path_reuse_ball``); None
        selects the numpy code below, the tests' reference. ``pdf_kinds``: closed-form kinds or None.
    exact : bool
        True: shadow rays and the true BSDF at ``z_j`` (unbiased); False: the practical variant.
    occluded : Tracer or callable, optional
        A ``transport.rays.Tracer`` or ``occluded(p, ng_p, q, ng_q) -> bool (m,)``; required when
        ``exact``.
    chunk : int
        Upper bound on the ``pairs × K`` elements the numpy path handles at once (bounds memory).
    counters : dict, optional
        Adds ``smis_pairs``, ``smis_pdf_evals``, ``shadow_rays``, ``smis_zero_denominator`` (the
        compiled path counts distinct pdf evaluations and shadow rays).

    Returns
    -------
    L_ind : (n, 3) float64, 0 for invalid rows.
    """
    idx = np.asarray(idx, np.int64)
    n, K = idx.shape
    if n != len(rec):
        raise ValueError(f"neighbour table has {n} rows, records have {len(rec)}")
    if exact and occluded is None:
        raise ValueError("smis_indirect(exact=True) needs an occluded(p, ng_p, q, ng_q) callable")
    out = np.zeros((n, 3))
    rows = np.flatnonzero(rec.valid & (idx[:, 0] >= 0))
    if len(rows) == 0:
        return out
    cnt = counters if counters is not None else {}
    for key in ("smis_pairs", "smis_pdf_evals", "shadow_rays", "smis_zero_denominator"):
        cnt.setdefault(key, 0)
    if bsdf.kernel_table is not None:
        return _smis_ball_compiled(rec, idx, bsdf, exact, occluded, rows, cnt)
    occluded = _occluded_fn(occluded)
    pi_all, pj_all, pa_all = _candidate_pairs(rec, idx, rows, exact)
    z_tr = z_transmits(rec, bsdf)
    kinds, cos_i_rec, frame, wo_loc = _technique_inputs(rec, bsdf)

    step = max(1, chunk // K)
    for s in range(0, len(pi_all), step):
        pi, pj, pa = pi_all[s:s + step], pj_all[s:s + step], pa_all[s:s + step]
        own = pa == 0
        # ----- Numerator: connect x_i to z_j -----
        w_ij, d2_ij = _normalize_rows(rec.z[pj] - rec.x[pi])
        w_ij[own] = rec.wi[pi[own]]
        d2_ij[own] = rec.t[pi[own]] ** 2
        f_i, R = _pair_terms(rec, pi, pj, own, w_ij, bsdf, exact)
        c_ij = np.einsum("ij,ij->i", rec.z_ng[pj], w_ij)
        num = f_i * (np.abs(c_ij) / np.where(d2_ij > 0, d2_ij, np.inf))[:, None] * R
        live = np.any(num != 0, axis=1)
        pi, pj, own, num, c_ij = pi[live], pj[live], own[live], num[live], c_ij[live]
        P = len(pi)
        if P == 0:
            continue
        cnt["smis_pairs"] += P

        # ----- Denominator: Σ_k p_σ(x_k; ω_o^k → ω_kj) |m_j·ω_kj| / d_kj² (V s_k) -----
        # Flat (P·K) arrays: row p, slot c is technique k = idx[pi[p], c] for sample j = pj[p].
        # Unnormalised D = z_j − x_k: with a = n_k·D and b = m_j·D, a cosine-only pdf term is
        # p_σ |m_j·ω| / d² = (a/(π d)) (|b|/d) / d² = a |b| / (π d⁴), no normalisation needed.
        kc = idx[pi]                                                # (P, K); column 0 is i
        kok = (kc >= 0).ravel()
        kf = np.where(kok, kc.ravel(), 0)
        zj = rec.z[pj]                                              # (P, 3)
        m_j = rec.z_ng[pj]
        D3 = zj[:, None, :] - rec.x[kf].reshape(P, K, 3)            # (P, K, 3)
        d2 = np.einsum("pkc,pkc->pk", D3, D3).ravel()
        b = np.einsum("pkc,pc->pk", D3, m_j).ravel()
        D = D3.reshape(-1, 3)
        pj_rep = np.repeat(pj, K)
        diag = kok & (kf == pj_rep)                                 # the generating prefix
        # s_k: x_k on the same side of z_j's surface as x_i (b has the sign of m_j·ω_kj); every
        # side where z_j's BSDF transmits.
        side = np.where(np.repeat(z_tr[pj], K), b != 0, b * np.repeat(c_ij, K) > 0)
        need = kok & ~diag & side
        # Own-only suffixes keep only k = i (slot 0).
        own_only = rec.wi_delta[pj] | (exact & rec.z_delta[pj])
        if own_only.any():
            need.reshape(P, K)[own_only, 1:] = False
        q = np.zeros(P * K)
        df = np.flatnonzero(diag)
        jd = kf[df]                                                 # = pj of those rows
        q[df] = rec.pdf_wi[jd] * np.abs(np.einsum("ij,ij->i", rec.z_ng[jd], rec.wi[jd])) / rec.t[jd] ** 2
        nf = np.flatnonzero(need)
        if len(nf):
            kk = kf[nf]
            qv = _technique_pdf_area(rec, kk, D[nf], d2[nf], np.abs(b[nf]), bsdf, kinds, cos_i_rec, frame, wo_loc)
            cnt["smis_pdf_evals"] += len(nf)
            if exact:
                test = np.flatnonzero(qv > 0)
                if len(test):
                    kt = kk[test]
                    rows_t = nf[test] // K
                    blocked = occluded(rec.x[kt], rec.n_g[kt], zj[rows_t], m_j[rows_t])
                    cnt["shadow_rays"] += len(test)
                    qv[test[blocked]] = 0.0
            q[nf] = qv
        q = q.reshape(P, K)
        V_num = np.ones(P)
        if exact:
            # The k = i term (column 0) carries V(x_i, z_j), which is the numerator's visibility.
            V_num = np.where(own, 1.0, (q[:, 0] > 0).astype(np.float64))
        den = q.sum(axis=1)
        good = den > 0
        cnt["smis_zero_denominator"] += int(np.count_nonzero(~good))
        contrib = num * (V_num / np.where(good, den, 1.0) * good)[:, None]
        for c in range(3):
            out[:, c] += np.bincount(pi, weights=contrib[:, c], minlength=n)
    return out


def group_sample_masks(rec: ReuseVertices, exact: bool) -> tuple[np.ndarray, np.ndarray]:
    """``(own_only, shared)`` of :func:`smis_indirect_groups`: suffixes only their own pixel may use
    (a delta continuation at ``x``; exact, a delta BSDF at ``z``), and the valid suffixes that carry
    radiance and are reused by their group."""
    own_only = rec.wi_delta | (exact & rec.z_delta)
    if exact:
        shared = rec.z_hit & ~rec.z_delta & (np.any(rec.nee_w != 0, axis=1) | np.any(rec.cont_L != 0, axis=1))
    else:
        shared = rec.z_hit & np.any(rec.L_hat != 0, axis=1)
    shared &= ~own_only & rec.valid & (rec.pdf_wi > 0)
    return own_only, shared


def smis_indirect_groups(rec: ReuseVertices, M: np.ndarray, bsdf, *, exact: bool, occluded=None,
                         chunk: int = 1 << 19, counters: dict | None = None) -> np.ndarray:
    """SMIS over shared neighbourhoods: every member of a group uses the group as ``S_i``.

    The estimator is :func:`smis_indirect`'s with two changes that make the denominator of a
    sample ``j`` independent of the query, so that it is computed once per group (``O(K)`` pdf
    evaluations and shadow rays per record instead of ``O(K²)``):

    * ``S_i`` is the query's group (``transport.path_reuse.records.build_clusters``), the same set
      for all its members;
    * the side indicator is taken relative to the sample's own prefix, ``s_k = [x_k on the side of
      z_j's surface where x_j is]``. As a function of the suffix this is "``x_k`` on the side into
      which the suffix continues from ``z_j``": a reflection-only BSDF at ``z_j`` continues on the
      side of its incoming direction, so ``s_k = 0`` exactly where prefix ``k`` cannot generate the
      rest of the suffix (condition C2), and for every query ``i`` on that side the weights
      ``q̃_j / Σ_k q̃_k`` still sum to 1 over the group. Pairs with ``x_i`` on the other side have
      ``f_l(ȳ_i, z̄_j) = 0`` for reflection-only BSDFs (exact variant: the re-evaluated BSDF is 0) and
      are skipped in both variants. Where ``z_j``'s BSDF transmits, ``s_k = 1`` and every member
      uses the sample (see the module docstring).

    Suffixes that can only be used by their own pixel (delta continuation at ``x_j``, or, exact,
    a delta BSDF at ``z_j``) contribute the path tracer's own term to their own pixel only.
    With a ``kernel_table`` adapter the groups run compiled (``estimators.path_reuse_groups.smis_groups``).

    Parameters
    ----------
    M : (G, K) int
        Group members (``−1`` padding); every valid record in at most one group.
    rec, bsdf, exact, occluded, chunk, counters
        As for :func:`smis_indirect`.

    Returns
    -------
    L_ind : (n, 3) float64.
    """
    M = np.asarray(M, np.int64)
    n = len(rec)
    G, K = M.shape
    if exact and occluded is None:
        raise ValueError("smis_indirect_groups(exact=True) needs an occluded(p, ng_p, q, ng_q) callable")
    out = np.zeros((n, 3))
    cnt = counters if counters is not None else {}
    for key in ("smis_pairs", "smis_pdf_evals", "shadow_rays", "smis_zero_denominator"):
        cnt.setdefault(key, 0)
    if G == 0:
        return out
    own_only, shared = group_sample_masks(rec, exact)
    # Own-only suffixes: the path tracer's term, own pixel only.
    oo = np.flatnonzero(own_only & rec.valid)
    if len(oo):
        out[oo] += rec.pt_indirect()[oo]
    if bsdf.kernel_table is not None:
        from estimators.path_reuse_groups import smis_groups
        c = smis_groups(rec, M, bsdf, exact=exact, occluded=occluded, shared=shared, out=out)
        for key, v in c.items():
            cnt[key] += v
        return out
    occluded = _occluded_fn(occluded)
    z_tr = z_transmits(rec, bsdf)
    kinds, cos_i_rec, frame, wo_loc = _technique_inputs(rec, bsdf)

    step = max(1, chunk // (K * K))
    for g0 in range(0, G, step):
        Mg = M[g0:g0 + step]                                        # (B, K)
        B = len(Mg)
        mok = Mg >= 0
        Mc = np.where(mok, Mg, 0)
        sj = mok & shared[Mc]                                       # samples that are reused
        # ----- Denominators: D[b, c, a] for technique k = Mg[b, c], sample j = Mg[b, a] -----
        zj = rec.z[Mc]                                              # (B, K, 3) indexed by a
        mj = rec.z_ng[Mc]
        xk = rec.x[Mc]                                              # indexed by c
        D = zj[:, None, :, :] - xk[:, :, None, :]                   # (B, K, K, 3)
        d2 = np.einsum("bcad,bcad->bca", D, D)
        bdot = np.einsum("bcad,bad->bca", D, mj)                    # m_j · (z_j − x_k)
        own_side = np.einsum("bad,bad->ba", mj, rec.wi[Mc])         # sign of m_j · (z_j − x_j)
        eye = np.eye(K, dtype=bool)[None]
        # x_k on x_j's side of z_j's surface; every side where z_j's BSDF transmits.
        side = np.where(z_tr[Mc][:, None, :], bdot != 0, bdot * own_side[:, None, :] > 0)
        need = mok[:, :, None] & sj[:, None, :] & ~eye & side
        q = np.zeros((B, K, K))
        bb, aa = np.nonzero(sj)
        jd = Mg[bb, aa]
        q[bb, aa, aa] = rec.pdf_wi[jd] * np.abs(own_side[bb, aa]) / rec.t[jd] ** 2
        nb, nc, na = np.nonzero(need)
        if len(nb):
            kk = Mg[nb, nc]
            qv = _technique_pdf_area(rec, kk, D[nb, nc, na], d2[nb, nc, na], np.abs(bdot[nb, nc, na]), bsdf,
                                     kinds, cos_i_rec, frame, wo_loc)
            cnt["smis_pdf_evals"] += len(kk)
            if exact:
                test = np.flatnonzero(qv > 0)
                if len(test):
                    jt = Mg[nb[test], na[test]]
                    blocked = occluded(rec.x[kk[test]], rec.n_g[kk[test]], rec.z[jt], rec.z_ng[jt])
                    cnt["shadow_rays"] += len(test)
                    qv[test[blocked]] = 0.0
            q[nb, nc, na] = qv
        den = q.sum(axis=1)                                         # (B, K) per sample a

        # ----- Numerators: query i = Mg[b, c] (same side as x_j), sample j = Mg[b, a] -----
        same = mok[:, :, None] & sj[:, None, :] & (eye | side)
        if exact:
            same &= eye | (q > 0)                                   # V(x_i, z_j) (and p_i > 0)
        _group_numerators(rec, Mg, same, D, d2, den, bsdf, exact, cnt, out)
    return out


def _group_numerators(rec, Mg, same, D, d2, den, bsdf, exact, cnt, out):
    """Adds the group pairs ``same[b, c, a]`` (query ``Mg[b, c]``, sample ``Mg[b, a]``) into ``out``,
    weighted by the per-sample denominators ``den[b, a]``."""
    n = len(out)
    pb, pc, pa = np.nonzero(same)
    if not len(pb):
        return
    pi, pj = Mg[pb, pc], Mg[pb, pa]
    own = pc == pa
    w_ij = np.empty((len(pi), 3))
    d2_ij = np.empty(len(pi))
    w_ij[own] = rec.wi[pi[own]]
    d2_ij[own] = rec.t[pi[own]] ** 2
    Do = D[pb[~own], pc[~own], pa[~own]]
    d2o = d2[pb[~own], pc[~own], pa[~own]]
    w_ij[~own] = Do / np.sqrt(np.where(d2o > 0, d2o, 1.0))[:, None]
    d2_ij[~own] = d2o
    f_i, R = _pair_terms(rec, pi, pj, own, w_ij, bsdf, exact)
    c_ij = np.abs(np.einsum("ij,ij->i", rec.z_ng[pj], w_ij))
    dd = den[pb, pa]
    good = dd > 0
    cnt["smis_pairs"] += len(pi)
    cnt["smis_zero_denominator"] += int(np.count_nonzero(~good))
    scale = np.where(good & (d2_ij > 0), c_ij / np.where(d2_ij > 0, d2_ij, 1.0) / np.where(good, dd, 1.0), 0.0)
    contrib = f_i * R * scale[:, None]
    for ch in range(3):
        out[:, ch] += np.bincount(pi, weights=contrib[:, ch], minlength=n)


class SMISPathReuse(PathReuseRenderer):
    """SMIS path reuse over neighbouring prefixes (eq. 17; see the module docstring).

    Parameters
    ----------
    exact : bool
        Shadow rays and the true BSDF at ``z_j`` (unbiased) or the practical variant (biased).
    radius_px, radius_alpha, max_neighbours, candidates
        See :class:`transport.path_reuse.renderer.PathReuseRenderer` (defaults 6 px, α = 0.25, 16).
    chunk : int, default 2**19
        Pair × neighbour elements handled at once by the numpy path (memory bound of its n² pdf
        evaluations; the compiled path works per sample and needs ``O(n K)`` memory).

    neighbourhood : {"ball", "groups"}, default "ball"
        Per-query random subsets of the ball (eq. 17 as in the paper) or shared groups of a
        jittered hashed grid (:func:`smis_indirect_groups`, O(K) instead of O(K²) per pixel).

    Notes
    -----
    Neighbours are restricted to prefixes with the same number of bounces before ``x`` (so that
    every technique in ``S_i`` has the same remaining path-length budget as the query). The
    baseline is :class:`baselines.path_space_filtering.PathSpaceFiltering`.
    """

    version = "4"
    exact: bool = NotImplemented
    rows_with_groups = False            # groups: smis_indirect_groups needs only the group table

    def __init__(self, *, chunk: int = 1 << 19, **options):
        super().__init__(**options)
        if chunk < 1:
            raise ValueError(f'"chunk" must be >= 1, got {chunk}')
        self.chunk = int(chunk)

    def accept(self, rec):
        if self.neighbourhood == "groups":
            return None                     # the depth is part of the group key instead
        return NeighbourMask(key=rec.depth)

    def group_key(self, rec):
        return rec.depth

    def combine(self, scene, state, rec, idx, counters, timer, groups=None):
        occ = scene.tracer if self.exact else None
        with timer("smis"):
            if groups is not None:
                L_ind = smis_indirect_groups(rec, groups, state["bsdf"], exact=self.exact, occluded=occ,
                                             chunk=self.chunk, counters=counters)
            else:
                L_ind = smis_indirect(rec, idx, state["bsdf"], exact=self.exact, occluded=occ,
                                      chunk=self.chunk, counters=counters)
        return rec.direct + L_ind


class SMISPractical(SMISPathReuse):
    """SMIS path reuse, practical variant: visibility assumed and the suffix BSDF reused.

    .. warning:: Biased (the paper's speed-ups, notes §4.3); labelled so in every table.
    """

    name = "smis_practical"
    biased = True
    exact = False


class SMISExact(SMISPathReuse):
    """SMIS path reuse, exact variant: shadow rays for every numerator and denominator term and the
    true BSDF at the suffix's first vertex. Unbiased."""

    name = "smis_exact"
    biased = False
    exact = True


class SMISPracticalGroups(SMISPractical):
    """:class:`SMISPractical` over shared hashed-grid groups (``neighbourhood="groups"``).

    .. warning:: Biased, like :class:`SMISPractical`.
    """

    name = "smis_practical_groups"

    def __init__(self, *, neighbourhood: str = "groups", **options):
        super().__init__(neighbourhood=neighbourhood, **options)


class SMISExactGroups(SMISExact):
    """:class:`SMISExact` over shared hashed-grid groups (``neighbourhood="groups"``): the same
    unbiased estimator with a query-independent technique set per group, O(K) pdf evaluations and
    shadow rays per pixel (:func:`smis_indirect_groups`)."""

    name = "smis_exact_groups"

    def __init__(self, *, neighbourhood: str = "groups", **options):
        super().__init__(neighbourhood=neighbourhood, **options)
