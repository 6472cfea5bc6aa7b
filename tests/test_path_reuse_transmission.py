"""SMIS path reuse where the suffix vertex's BSDF transmits: prefixes on both sides of ``z``'s
surface weight every sample (``SceneBSDF.transmits``, ``TRANSMISSIVE_PLUGINS``), so the weights stay
a partition of unity for queries on either side.

Synthetic world (as ``test_path_reuse``'s, plus a roof): prefixes on a floor (facing up) and on a
roof ``2H`` above it (facing down) both see a sheet half-way (normal −z) that reflects
(``ρ_r/π``) and transmits (``ρ_t/π``); a light above the sheet (the NEE direction +z) makes the
radiance leaving the sheet downwards ``L(z) = 1 + 0.5 cos(Ω (z_x − c_x))``, upwards ``ρ_r/ρ_t L(z)``.
A floor query's indirect light is the same integral as in ``test_path_reuse`` (its
``truth_unoccluded``); a roof prefix's suffix reaches it through transmission.
"""
from __future__ import annotations

from collections import defaultdict

import numpy as np
import pytest

from estimators.path_reuse import smis_indirect, smis_indirect_groups
from test_path_reuse import (BSDF, H, RHO, RHO_Z, Z_CRIT, LambertK, cosine_dirs, truth_unoccluded, wall_occluded,
                             ztest)
from transport.path_reuse.records import (ReuseVertices, build_clusters, gather_neighbours, rows_from_groups,
                                          suffix_radiance)

RHO_T = 0.6          # the sheet's transmission albedo (reflection: RHO_Z)
RADIUS = 0.3         # > 2H: floor queries gather roof prefixes


class Sheet:
    """Id 0: one-sided Lambertian (the prefixes), id 1: the reflecting and transmitting sheet,
    id 2: black. ``transmits`` marks id 1 (``transmits=False``: the reflection-only rule)."""

    kernel_table = pdf_kinds = kernel_albedo = None    # the numpy path

    def __init__(self, transmits=True):
        self.transmits = np.array([False, True, False]) if transmits else None

    def eval_pdf(self, ids, ns, w_in, w_out):
        ci = np.einsum("ij,ij->i", ns, w_in)
        co = np.einsum("ij,ij->i", ns, w_out)
        lam = (ids == 0) & (ci > 0) & (co > 0)
        refl = (ids == 1) & (ci * co > 0)
        trans = (ids == 1) & (ci * co < 0)
        a = np.where(lam, RHO, 0.0) + np.where(refl, RHO_Z, 0.0) + np.where(trans, RHO_T, 0.0)
        f = (a / np.pi * np.abs(co))[:, None] * np.ones(3)
        return f, np.where(lam | refl | trans, np.abs(co) / np.pi, 0.0)

    def pdf_local(self, bsdf_id, wi, wo):
        ok = (wi[:, 2] > 0) & (wo[:, 2] > 0) & (bsdf_id == 0)
        return np.where(ok, wo[:, 2] / np.pi, 0.0)


def two_sided_world(rng, worlds, per_world, bsdf, *, spread=0.05, roof_every=2):
    """Records for ``worlds`` copies 1000 apart; row ``w·per_world`` is the floor query, every
    ``roof_every``-th other row a roof prefix. The sheet has BSDF id 1."""
    n = worlds * per_world
    rec = ReuseVertices.empty(n)
    cx = np.repeat(np.arange(worlds) * 1000.0, per_world)
    off = rng.uniform(-spread, spread, (n, 2))
    off[::per_world] = [0.02, 0.0]
    roof = (np.arange(n) % per_world) % roof_every == 1
    up = np.where(roof, -1.0, 1.0)                                  # the prefix's normal's z
    rec.valid[:] = True
    # Each world at its own height, so that the groups' one grid jitter splits only some of them.
    z0 = np.repeat(rng.uniform(0.0, 10.0, worlds), per_world)
    rec.x = np.stack([cx + off[:, 0], off[:, 1], z0 + np.where(roof, 2 * H, 0.0)], axis=1)
    normal = np.stack([np.zeros(n), np.zeros(n), up], axis=1)
    rec.n_s, rec.n_g, rec.wo = normal.copy(), normal.copy(), normal.copy()
    rec.path_len[:] = 1.0
    rec.alpha[:] = 1.0
    w = cosine_dirs(rng, n) * np.stack([np.ones(n), np.ones(n), up], axis=1)
    rec.wi, rec.pdf_wi = w, np.abs(w[:, 2]) / np.pi
    rec.f_wi = RHO / np.pi * np.abs(w[:, 2:3]) * np.ones(3)
    rec.t = H / np.abs(w[:, 2])
    rec.z = rec.x + rec.t[:, None] * w
    rec.z_hit[:] = True
    rec.z_ns = np.tile([0.0, 0.0, -1.0], (n, 1))
    rec.z_ng = rec.z_ns.copy()
    rec.z_bsdf[:] = 1
    rec.nee_wo = np.tile([0.0, 0.0, 1.0], (n, 1))                   # the light above the sheet
    rec.nee_w = (np.pi / RHO_T * (1 + 0.5 * np.cos(20.0 * (rec.z[:, 0] - cx))))[:, None] * np.ones(3)
    rec.L_hat = suffix_radiance(rec, np.arange(n), -rec.wi, bsdf.eval_pdf)
    rec.check()
    return rec, cx


def smis(rec, nbh, exact, bsdf, rng, cap=12):
    none = lambda p, a, q, b: np.zeros(len(p), bool)  # noqa: E731
    if nbh == "ball":
        idx = gather_neighbours(rec.x, rec.valid, RADIUS, cap=cap, rng=rng)
        return smis_indirect(rec, idx, bsdf, exact=exact, occluded=none), idx
    M = build_clusters(rec.x, rec.valid, RADIUS, cap=cap, rng=rng)
    return smis_indirect_groups(rec, M, bsdf, exact=exact, occluded=none), rows_from_groups(M, len(rec))


@pytest.mark.parametrize("nbh", ["ball", "groups"])
def test01_exact_unbiased_through_a_transmitting_vertex(nbh):
    """Floor queries reuse roof prefixes' suffixes through the sheet: the mean over independent
    worlds equals the integral, the same estimates ×1.02 fail the z-test, and roof samples are
    really reused (queries see both sides in their neighbourhoods)."""
    rng = np.random.default_rng(81)
    W, N = 4000, 16
    bsdf = Sheet()
    rec, _ = two_sided_world(rng, W, N, bsdf)
    L, idx = smis(rec, nbh, True, bsdf, rng)
    q_rows = idx[::N]
    roof_seen = (q_rows >= 0) & (rec.n_s[np.where(q_rows >= 0, q_rows, 0), 2] < 0)
    assert roof_seen.sum(1).mean() > 2, roof_seen.sum(1).mean()
    mu = truth_unoccluded()
    est = L[::N, 0]
    print(nbh, "roof neighbours", roof_seen.sum(1).mean(), "z", ztest(est, mu), "z ×1.02", ztest(1.02 * est, mu))
    assert abs(ztest(est, mu)) < Z_CRIT, ztest(est, mu)
    assert abs(ztest(1.02 * est, mu)) >= Z_CRIT, ("negative twin passed", ztest(1.02 * est, mu))
    assert est.var() < 0.5 * rec.pt_indirect()[::N, 0].var()       # and reuse pays


def test02_reflection_only_rule_biased_where_the_vertex_transmits():
    """Without the rule (an adapter with no ``transmits``), per-query balls weight a roof sample
    for a floor query over the floor's techniques plus its own: no longer a partition of unity, and
    the same worlds as test01 show the bias."""
    rng = np.random.default_rng(81)
    W, N = 4000, 16
    rec, _ = two_sided_world(rng, W, N, Sheet())
    L, _ = smis(rec, "ball", True, Sheet(transmits=False), rng)
    print("reflection-only rule: z", ztest(L[::N, 0], truth_unoccluded()))
    assert abs(ztest(L[::N, 0], truth_unoccluded())) > Z_CRIT


class LambertT(LambertK):
    """``LambertK`` (compiled tables) whose id 1 is marked as transmitting: the rule's code paths
    in the kernels against the numpy reference (the BSDF itself is one-sided in both)."""

    def __init__(self, albedo):
        super().__init__(albedo)
        self.transmits = np.array([False, True, False])


class LambertN(type(BSDF)):
    """The numpy reference of :class:`LambertT`."""

    transmits = np.array([False, True, False])


@pytest.mark.parametrize("exact", [False, True])
def test03_compiled_equals_numpy_with_transmitting_vertices(exact):
    """Kernels vs numpy (1e-10) where some suffix vertices transmit: prefixes on both sides of the
    sheet, an occluder, balls and groups, equal counters."""
    rng = np.random.default_rng(83)
    kb, nb = LambertT([RHO, RHO_Z, 0.0]), LambertN([RHO, RHO_Z, 0.0])
    rec, cx = two_sided_world(rng, 60, 40, nb)
    rec.z_bsdf[::3] = 0                                   # some reflection-only vertices among them
    rec.wi_delta[4::11] = True
    rec.nee_wo[:] = [0.0, 0.0, -1.0]                      # lit as the one-sided sheet reflects
    rec.L_hat = suffix_radiance(rec, np.arange(len(rec)), -rec.wi, nb.eval_pdf)
    occ = wall_occluded(cx, 0.02)
    for radius, cap in ((RADIUS, 16), (1e6, 8)):
        idx = gather_neighbours(rec.x, rec.valid, radius, cap=cap, rng=np.random.default_rng(1))
        M = build_clusters(rec.x, rec.valid, radius, cap=cap, rng=np.random.default_rng(1))
        ca, cb = defaultdict(int), defaultdict(int)
        a = smis_indirect(rec, idx, kb, exact=exact, occluded=occ, counters=ca)
        b = smis_indirect(rec, idx, nb, exact=exact, occluded=occ, counters=cb)
        np.testing.assert_allclose(a, b, rtol=1e-10, atol=1e-300)
        assert ca["smis_pairs"] == cb["smis_pairs"] and cb["smis_pairs"] > 1000
        ca, cb = defaultdict(int), defaultdict(int)
        a = smis_indirect_groups(rec, M, kb, exact=exact, occluded=occ, counters=ca)
        b = smis_indirect_groups(rec, M, nb, exact=exact, occluded=occ, counters=cb)
        np.testing.assert_allclose(a, b, rtol=1e-10, atol=1e-300)
        assert dict(ca) == dict(cb)
