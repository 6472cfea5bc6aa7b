"""Path reuse (paper §4): SMIS over neighbouring prefixes, path space filtering, pass-1 records.

Part 1 tests the gather and weighting core on synthetic records (planes, analytic Lambertian BSDFs,
analytic answers); part 2 renders the path-reuse scenes against Mitsuba references.
"""
from __future__ import annotations

import time

import numpy as np
import pytest
from scipy import integrate, special

from estimators.path_reuse import smis_indirect, smis_indirect_groups
from transport.path_reuse.records import (NeighbourMask, ReuseVertices, build_clusters, footprint_radius,
                                          gather_neighbours, progressive_radius, rows_from_groups, suffix_radiance)


# ---------------------------------------------------------------------------------------------
# Synthetic world: prefixes on the floor z = 0 (normal +z, seen from above), suffix vertices on a
# ceiling z = h facing down, whose outgoing radiance is L(z) = 1 + 0.5 cos(3 (z_x − c_x)).
# ---------------------------------------------------------------------------------------------

class Lambert:
    """One-sided Lambertian BSDFs by id; id 2 is a 'specular' BSDF whose pdf is 0 everywhere."""

    kernel_table = pdf_kinds = kernel_albedo = None    # no compiled tables: the numpy path

    def __init__(self, albedo):
        self.albedo = np.asarray(albedo, float)

    def eval_pdf(self, ids, ns, w_in, w_out):
        ci = np.einsum("ij,ij->i", ns, w_in)
        co = np.einsum("ij,ij->i", ns, w_out)
        ok = (ci > 0) & (co > 0) & (ids != 2)
        f = np.where(ok[:, None], self.albedo[ids][:, None] / np.pi * co[:, None], 0.0) * np.ones(3)
        return f, np.where(ok, co / np.pi, 0.0)

    def pdf_local(self, bsdf_id, wi, wo):
        ok = (wi[:, 2] > 0) & (wo[:, 2] > 0) & (bsdf_id != 2)
        return np.where(ok, wo[:, 2] / np.pi, 0.0)


RHO, RHO_Z, H = 0.7, 0.5, 0.1
BSDF = Lambert([RHO, RHO_Z, 0.0])
X_QUERY = 0.02
OMEGA = 20.0
WALL_TOP = 0.5 * H


def cosine_dirs(rng, n):
    u = rng.random((n, 2))
    r, phi = np.sqrt(u[:, 0]), 2 * np.pi * u[:, 1]
    return np.stack([r * np.cos(phi), r * np.sin(phi), np.sqrt(1 - u[:, 0])], axis=1)


def make_world(rng, worlds, per_world, *, spread=0.05, wall=None):
    """Records for ``worlds`` independent copies 1000 apart; row w*per_world is the query."""
    n = worlds * per_world
    rec = ReuseVertices.empty(n)
    cx = np.repeat(np.arange(worlds) * 1000.0, per_world)
    off = rng.uniform(-spread, spread, (n, 2))
    off[::per_world] = [X_QUERY, 0.0]
    rec.valid[:] = True
    rec.x = np.stack([cx + off[:, 0], off[:, 1], np.zeros(n)], axis=1)
    rec.path_len[:] = 1.0
    rec.alpha[:] = 1.0
    w = cosine_dirs(rng, n)
    rec.wi, rec.pdf_wi = w, w[:, 2] / np.pi
    rec.f_wi = RHO / np.pi * w[:, 2:3] * np.ones(3)
    rec.t = H / w[:, 2]
    rec.z = rec.x + rec.t[:, None] * w
    rec.z_hit[:] = True
    rec.z_ns = np.tile([0.0, 0.0, -1.0], (n, 1))
    rec.z_ng = rec.z_ns.copy()
    rec.z_bsdf[:] = 1
    rec.nee_wo = np.tile([0.0, 0.0, -1.0], (n, 1))
    Lz = 1 + 0.5 * np.cos(OMEGA * (rec.z[:, 0] - cx))
    rec.nee_w = (np.pi / RHO_Z * Lz)[:, None] * np.ones(3)
    if wall is not None:
        # A black vertical wall x = c_x + wall for 0 < z < WALL_TOP: the first hit where crossed.
        s = (cx + wall - rec.x[:, 0]) / np.where(w[:, 0] != 0, w[:, 0], 1e-300)
        blocked = (s > 0) & (s * w[:, 2] < WALL_TOP)
        rec.t = np.where(blocked, s, rec.t)
        rec.z = rec.x + rec.t[:, None] * w
        rec.z_ng[blocked] = rec.z_ns[blocked] = np.array([-1.0, 0.0, 0.0])
        rec.nee_w[blocked] = 0.0
    rec.L_hat = suffix_radiance(rec, np.arange(n), -rec.wi, BSDF.eval_pdf)
    rec.check()
    return rec, cx


def wall_occluded(cx, wall):
    def occluded(p, ng_p, q, ng_q):
        c = np.round(p[:, 0] / 1000.0) * 1000.0 + wall
        s = (c - p[:, 0]) / np.where(q[:, 0] != p[:, 0], q[:, 0] - p[:, 0], 1e-300)
        zc = p[:, 2] + s * (q[:, 2] - p[:, 2])
        return (s > 1e-9) & (s < 1 - 1e-9) & (zc > 0) & (zc < WALL_TOP)
    return occluded


def truth_unoccluded():
    """ρ (1 + 0.5 cos(3 x_q) E_θ[J0(3 H tanθ)]) with θ cosine-distributed (E over φ gives J0)."""
    e, _ = integrate.quad(lambda th: special.j0(OMEGA * H * np.tan(th)) * 2 * np.sin(th) * np.cos(th),
                          0, np.pi / 2, limit=400)
    return RHO * (1 + 0.5 * np.cos(OMEGA * X_QUERY) * e)


def ztest(samples, mu):
    return (samples.mean() - mu) / (samples.std(ddof=1) / np.sqrt(len(samples)))


# Error rate of every |z| < 3.89 check below: 1e-4 two-sided (normal approximation; 2000 worlds).
Z_CRIT = 3.89


def test01_radius_zero_is_exactly_pt():
    rng = np.random.default_rng(1)
    rec, _ = make_world(rng, 50, 40)
    idx = gather_neighbours(rec.x, rec.valid, 0.0, cap=16, rng=rng)
    assert np.all(idx[:, 1:] == -1) and np.all(idx[:, 0] == np.arange(len(rec)))
    M = build_clusters(rec.x, rec.valid, 0.0, cap=16, rng=rng)
    assert M.shape[0] == len(rec) and np.all(M[:, 1:] == -1)
    for exact in (False, True):
        L = smis_indirect(rec, idx, BSDF, exact=exact, occluded=wall_occluded(None, 0.0))
        np.testing.assert_allclose(L, rec.pt_indirect(), rtol=1e-13, atol=0)
        L = smis_indirect_groups(rec, M, BSDF, exact=exact, occluded=wall_occluded(None, 0.0))
        np.testing.assert_allclose(L, rec.pt_indirect(), rtol=1e-13, atol=0)


def test02_gather_contract():
    rng = np.random.default_rng(2)
    rec, _ = make_world(rng, 20, 64)
    r = np.full(len(rec), 0.04)
    rec.valid[5] = False
    idx = gather_neighbours(rec.x, rec.valid, r, cap=8, rng=rng)
    assert idx.shape == (len(rec), 8)
    assert np.all(idx[5] == -1)
    v = np.flatnonzero(rec.valid)
    assert np.all(idx[v, 0] == v)
    j = idx[v, 1:]
    ok = j >= 0
    d = np.linalg.norm(rec.x[np.where(ok, j, 0)] - rec.x[v][:, None], axis=-1)
    assert np.all(d[ok] < 0.04) and not np.any(j[ok] == 5)
    # No repeats within a row; the subset is random (two draws differ).
    for row in j:
        row = row[row >= 0]
        assert len(np.unique(row)) == len(row)
    idx2 = gather_neighbours(rec.x, rec.valid, r, cap=8, rng=np.random.default_rng(3))
    assert not np.array_equal(idx, idx2)
    with pytest.raises(ValueError, match='"max_neighbours" must be >= 1, got 0'):
        gather_neighbours(rec.x, rec.valid, r, cap=0, rng=rng)
    with pytest.raises(ValueError, match="gather radius must be finite and >= 0"):
        gather_neighbours(rec.x, rec.valid, np.full(len(rec), np.nan), cap=4, rng=rng)
    # accept mask (prefix-only) is honoured
    par = np.arange(len(rec)) % 2
    idx3 = gather_neighbours(rec.x, rec.valid, r, cap=8, rng=rng, accept=NeighbourMask(key=par))
    jj = idx3[:, 1:]
    ok = jj >= 0
    assert ok.sum() > len(rec) and np.all(par[jj[ok]] == par[np.nonzero(ok)[0]])
    nrm = np.tile([0.0, 0.0, 1.0], (len(rec), 1))
    nrm[::3] = [1.0, 0.0, 0.0]
    idx4 = gather_neighbours(rec.x, rec.valid, r, cap=8, rng=rng, accept=NeighbourMask(normals=nrm, min_cos=0.5))
    jj = idx4[:, 1:]
    ok = jj >= 0
    assert ok.sum() > len(rec) and np.all((jj[ok] % 3 == 0) == (np.nonzero(ok)[0] % 3 == 0))


def test02b_groups_contract():
    rng = np.random.default_rng(21)
    rec, _ = make_world(rng, 20, 64)
    rec.valid[7] = False
    key = np.arange(len(rec)) % 3
    M = build_clusters(rec.x, rec.valid, 0.08, cap=8, rng=rng, key=key)
    members = M[M >= 0]
    assert np.array_equal(np.sort(members), np.flatnonzero(rec.valid))   # each valid record once
    for row in M:
        row = row[row >= 0]
        assert 1 <= len(row) <= 8 and len(set(key[row])) == 1
        # cell edge 2^round(log2(0.16)) = 0.125: members lie within one cell's diagonal
        assert np.max(np.linalg.norm(rec.x[row] - rec.x[row][0], axis=1)) < 0.125 * np.sqrt(3)
    idx = rows_from_groups(M, len(rec))
    v = np.flatnonzero(rec.valid)
    assert np.all(idx[v, 0] == v) and np.all(idx[7] == -1)
    assert (M >= 0).sum(1).mean() > 4                  # groups are not trivially small
    with pytest.raises(ValueError, match='"max_neighbours" must be >= 1, got 0'):
        build_clusters(rec.x, rec.valid, 0.04, cap=0, rng=rng)


def test03_radius_helpers():
    r = footprint_radius(np.array([1.0, 2.0]), width=100, x_fov_deg=90.0, pixels=6)
    np.testing.assert_allclose(r, [0.12, 0.24])
    np.testing.assert_allclose(progressive_radius(r, 3, 0.5), r / 2)
    with pytest.raises(ValueError, match=r'"radius_alpha" must be in \[0, 1\), got 1.0'):
        progressive_radius(r, 0, 1.0)
    with pytest.raises(ValueError, match='"radius_px" must be >= 0, got -1'):
        footprint_radius(np.ones(2), width=10, x_fov_deg=40, pixels=-1)


def smis_any(rec, nbh, exact, occluded, rng, radius=0.1, cap=12):
    """SMIS on the synthetic records with per-query balls or shared groups."""
    if nbh == "ball":
        idx = gather_neighbours(rec.x, rec.valid, radius, cap=cap, rng=rng)
        return smis_indirect(rec, idx, BSDF, exact=exact, occluded=occluded), idx
    M = build_clusters(rec.x, rec.valid, radius, cap=cap, rng=rng)
    return smis_indirect_groups(rec, M, BSDF, exact=exact, occluded=occluded), rows_from_groups(M, len(rec))


@pytest.mark.parametrize("nbh", ["ball", "groups"])
@pytest.mark.parametrize("exact", [False, True])
def test04_smis_unbiased_analytic(exact, nbh):
    """Mean of the SMIS estimate at the query over 2000 independent worlds equals the integral."""
    rng = np.random.default_rng(4 + exact)
    W, N = 2000, 16
    rec, _ = make_world(rng, W, N)
    L, idx = smis_any(rec, nbh, exact, lambda p, a, q, b: np.zeros(len(p), bool), rng)
    assert (idx[::N] >= 0).sum(1).mean() > 7           # real reuse happens
    smis = L[::N, 0]
    pt = rec.pt_indirect()[::N, 0]
    mu = truth_unoccluded()
    assert abs(ztest(pt, mu)) < Z_CRIT
    assert abs(ztest(smis, mu)) < Z_CRIT
    # Negative twins: the same estimates 2 % brighter or darker fail (|z| 5.7-8.6 when written).
    assert min(abs(ztest(1.02 * smis, mu)), abs(ztest(0.98 * smis, mu))) >= Z_CRIT
    assert smis.var() < 0.5 * pt.var()                 # and reuse pays: variance at least halved


@pytest.mark.parametrize("nbh", ["ball", "groups"])
def test05_exact_unbiased_with_occluder_practical_biased(nbh):
    """A black wall blocks part of the ceiling: exact SMIS stays unbiased, assumed visibility leaks.

    Practical SMIS counts every neighbour's suffix as seen from the query, so light the wall blocks
    is added: on the same records and neighbourhoods it is significantly brighter than exact SMIS
    (which is unbiased: paired with PT), for balls and for groups. Only the sign follows from the
    definition, so only the sign is asserted; the size of the leak of the registered methods is a
    measured bias bound (scenes/thresholds/path_reuse.toml, ``[[bias_bound]]``)."""
    rng = np.random.default_rng(7)
    W, N, wall = 2000, 16, 0.025
    rec, cx = make_world(rng, W, N, wall=wall)
    occ = wall_occluded(cx, wall)
    pt = rec.pt_indirect()[::N, 0]
    state = rng.bit_generator.state
    ex = smis_any(rec, nbh, True, occ, rng)[0][::N, 0]
    rng.bit_generator.state = state                    # the same neighbourhoods for both variants
    pr = smis_any(rec, nbh, False, None, rng)[0][::N, 0]
    # Paired differences per world are independent across worlds.
    assert abs(ztest(ex - pt, 0.0)) < Z_CRIT
    assert ztest(pr - ex, 0.0) > Z_CRIT
    # Negative twin: without the wall the two variants are the same estimator (bit for bit), so
    # the difference flagged above is the wall's light and nothing else.
    rng = np.random.default_rng(7)
    rec, cx = make_world(rng, W, N)
    state = rng.bit_generator.state
    ex = smis_any(rec, nbh, True, lambda p, a, q, b: np.zeros(len(p), bool), rng)[0][::N, 0]
    rng.bit_generator.state = state
    pr = smis_any(rec, nbh, False, None, rng)[0][::N, 0]
    assert np.array_equal(pr, ex) and np.all(ex > 0)


def test06_stiff_cases_finite():
    """Degenerate records (pdf 0 for a direction that was sampled, delta flags on a surface that is
    not delta elsewhere): no value to compare with, so finite, non-negative and chunk-independent.
    Consistent stiff worlds are checked against the integral in test06b."""
    rng = np.random.default_rng(7)
    rec, cx = make_world(rng, 30, 40)
    n = len(rec)
    # Back-facing neighbours (normal -z: pdf 0 for every reused direction) and 'specular' ones.
    rec.n_s[1::7] = rec.n_g[1::7] = [0.0, 0.0, -1.0]
    rec.bsdf[2::7] = 2
    # Delta suffix vertices: exact reuse drops them, the query's own suffix still counts.
    rec.z_delta[3::7] = True
    idx = gather_neighbours(rec.x, rec.valid, 1e6, cap=16, rng=rng)  # huge radius: capped
    assert idx.shape == (n, 16)
    M = build_clusters(rec.x, rec.valid, 1e6, cap=16, rng=rng)
    assert M.shape[1] == 16
    for exact in (False, True):
        Lg = smis_indirect_groups(rec, M, BSDF, exact=exact, occluded=wall_occluded(cx, 10.0), chunk=300)
        assert np.all(np.isfinite(Lg)) and np.all(Lg >= 0)
        np.testing.assert_allclose(Lg, smis_indirect_groups(rec, M, BSDF, exact=exact,
                                                            occluded=wall_occluded(cx, 10.0)), rtol=1e-12)
    for exact in (False, True):
        L = smis_indirect(rec, idx, BSDF, exact=exact, occluded=wall_occluded(cx, 10.0), chunk=256)
        assert np.all(np.isfinite(L)) and np.all(L >= 0)
        L_big = smis_indirect(rec, idx, BSDF, exact=exact, occluded=wall_occluded(cx, 10.0))
        np.testing.assert_allclose(L, L_big, rtol=1e-12)   # chunking changes nothing
    # A back-facing query's indirect light is 0 (its own pdf/f are 0), not NaN.
    rec.f_wi[1::7] = 0.0
    L = smis_indirect(rec, idx, BSDF, exact=True, occluded=wall_occluded(cx, 10.0))
    assert np.all(L[1::7] == 0)
    # Grazing: ceiling almost touching the floor plane direction (tiny cosines, tiny distances).
    rec2, cx2 = make_world(rng, 10, 40, spread=0.5)
    rec2.z[:, 2] = 1e-9
    rec2.t = np.linalg.norm(rec2.z - rec2.x, axis=1)
    idx2 = gather_neighbours(rec2.x, rec2.valid, 1.0, cap=8, rng=rng)
    for exact in (False, True):
        L = smis_indirect(rec2, idx2, BSDF, exact=exact, occluded=wall_occluded(cx2, 10.0))
        assert np.all(np.isfinite(L))


def _stiff_world(rng, worlds, case):
    """A stiff but consistent world: ``delta_strip``, a mirror strip on the ceiling (every suffix
    vertex in it is delta, so only the query's own suffix is used there); ``back_facing``, every
    third neighbour faces down and its suffix leaves the scene (its pdf towards the ceiling is 0)."""
    rec, cx = make_world(rng, worlds, 16)
    if case == "delta_strip":
        rec.z_delta[:] = np.abs(rec.z[:, 0] - cx - 0.03) < 0.005
    else:
        back = np.arange(len(rec)) % 16 % 3 == 1
        rec.n_s[back] = rec.n_g[back] = [0.0, 0.0, -1.0]
        rec.wi[back] *= -1
        rec.z_hit[back], rec.t[back], rec.L_hat[back] = False, np.inf, 0.0
    return rec


@pytest.mark.parametrize("case,nbh,exact,worlds", [
    ("delta_strip", "groups", True, 8000), ("delta_strip", "ball", True, 6000),
    ("back_facing", "groups", True, 4000), ("back_facing", "ball", True, 4000),
    ("back_facing", "groups", False, 4000)])
def test06b_stiff_worlds_unbiased(case, nbh, exact, worlds):
    """Mirror strips and back-facing neighbours keep SMIS's weights a partition of unity: the mean
    over independent worlds equals the integral, and the same estimates ×1.02 fail the z-test."""
    rng = np.random.default_rng(61)
    rec = _stiff_world(rng, worlds, case)
    L = smis_any(rec, nbh, exact, lambda p, a, q, b: np.zeros(len(p), bool), rng)[0][::16, 0]
    mu = truth_unoccluded()
    assert abs(ztest(L, mu)) < Z_CRIT, (case, nbh, ztest(L, mu))
    assert abs(ztest(1.02 * L, mu)) >= Z_CRIT, (case, nbh, "negative twin passed", ztest(1.02 * L, mu))


def test07_records_check_names_field():
    rec = ReuseVertices.empty(4)
    rec.t = np.zeros(3)
    with pytest.raises(ValueError, match=r"ReuseVertices.t has 3 rows, expected 4"):
        rec.check()


# ---------------------------------------------------------------------------------------------
# Part 2: the path-reuse scenes (pass 1 on real geometry, all four methods, Mitsuba references)
# ---------------------------------------------------------------------------------------------

from collections import defaultdict  # noqa: E402
from pathlib import Path  # noqa: E402

from harness.stats import block_ztest  # noqa: E402
from transport.progressive import PassTimer, pass_seed  # noqa: E402

SCENES = Path(__file__).resolve().parents[1] / "scenes"


def load(name, res):
    from transport.scene import load_scene
    return load_scene(SCENES / "path_reuse" / f"{name}.xml", params={"width": str(res), "height": str(res)})


def pass_images(scene, methods: dict, passes: int, seed: int = 0):
    """Per-pass images of several path-reuse methods on *shared* pass-1 records, plus plain PT
    from the same records: ``{name: (P, H, W, 3)}``."""
    from transport.path_reuse.pass1 import trace_reuse_pass
    states = {k: m.prepare(scene, seed, PassTimer()) for k, m in methods.items()}
    out = defaultdict(list)
    H, W = scene.camera.height, scene.camera.width
    for k in range(passes):
        s_trace, s_gather = pass_seed(seed, k).spawn(2)
        rec, _ = trace_reuse_pass(scene, s_trace)
        out["pt"].append(rec.pt_pixels().reshape(H, W, 3))
        for name, m in methods.items():
            out[name].append(m.image_from_records(scene, states[name], rec, k, np.random.default_rng(s_gather),
                                                  defaultdict(float), PassTimer()))
    return {k: np.array(v) for k, v in out.items()}


def block_means(a, b=8):
    """(P, H, W, 3) -> (P, H/b, W/b, 3) block means (per pass: keeps SMIS's pixel correlations)."""
    P, H, W, C = a.shape
    return a.reshape(P, H // b, b, W // b, b, C).mean(axis=(2, 4))


def test10_radius_zero_is_pt_on_scene():
    """radius → 0: every method's pass image equals the records' own path-tracing image."""
    from baselines.path_space_filtering import PathSpaceFiltering
    from estimators.path_reuse import SMISExact, SMISPractical
    sc = load("pr_glossy", 16)
    ms = {"ex": SMISExact(radius_px=0), "pr": SMISPractical(radius_px=0), "psf": PathSpaceFiltering(radius_px=0),
          "exg": SMISExact(radius_px=0, neighbourhood="groups"), "psfg": PathSpaceFiltering(radius_px=0, neighbourhood="groups"),
          "psf_albedo": PathSpaceFiltering(radius_px=0, demodulate_albedo=True)}
    imgs = pass_images(sc, ms, 2)
    for k in ms:
        np.testing.assert_allclose(imgs[k], imgs["pt"], rtol=1e-12, atol=1e-300)
    # With neighbours the albedo-demodulated filter stays finite and differs from the plain one at
    # the glossy vertices (a diffuse material's albedo is the same for all its neighbours).
    ms = {"a": PathSpaceFiltering(demodulate_albedo=True, min_roughness=0.0), "p": PathSpaceFiltering(min_roughness=0.0)}
    imgs = pass_images(sc, ms, 1)
    assert np.all(np.isfinite(imgs["a"])) and not np.allclose(imgs["a"], imgs["p"])


def test11_huge_radius_bounded_and_finite():
    from estimators.path_reuse import SMISExact
    from transport import Budget
    sc = load("pr_cbox", 16)
    m = SMISExact(radius_px=1e6, max_neighbours=8, chunk=1000)
    r = m.render(sc, Budget(samples=2), seed=3)
    assert np.all(np.isfinite(r.image)) and r.counters.get("nonfinite_pixels", 0) == 0
    assert r.counters["neighbours"] <= 2 * 8 * 16 * 16
    assert r.counters["smis_zero_denominator"] == 0


# SMIS exact against Mitsuba: block means over 8×8 pixel blocks, their variance from the spread of
# the per-pass block means (SMIS correlates neighbouring pixels within a pass, so per-pixel
# variances would understate a block's), Šidák-corrected two-sided z-tests at a family
# false-alarm rate of 1 % per scene (harness.stats.block_ztest on the block-mean images, block=1).
RES_Z, PASSES_Z, REF_SPP = 32, 64, 8192


@pytest.mark.parametrize("name", ["pr_cbox", "pr_glossy"])
def test12_smis_exact_unbiased_against_mitsuba(name):
    from estimators.path_reuse import SMISExact
    from harness.references import render_reference
    sc = load(name, RES_Z)
    ref = render_reference(SCENES / "path_reuse" / f"{name}.xml", spp=REF_SPP, passes=16,
                           params={"width": RES_Z, "height": RES_Z})
    imgs = pass_images(sc, {"smis_exact": SMISExact(), "smis_exact_groups": SMISExact(neighbourhood="groups")},
                       PASSES_Z, seed=11)
    ref_b = block_means(ref.image[None].astype(np.float64))[0]
    ref_v = block_means(ref.variance[None].astype(np.float64))[0] / 64.0   # independent pixels
    for k in ("smis_exact", "smis_exact_groups", "pt"):
        bm = block_means(imgs[k])
        res = block_ztest(bm.mean(0), bm.var(0, ddof=1) / PASSES_Z, ref_b, ref_v, block=1, alpha=0.01)
        assert res.passed, (k, res.worst_p, res.worst_block, res.n_failed)
        # Negative twin: the brightest block 1.5x too bright fails at the same budget. (A 2 % error
        # of the whole image is below this test's power, z ~ 1; the seed-level bias checks of
        # scenes/thresholds/path_reuse.toml, with their x1.02 twins, test that.)
        worst = np.unravel_index(int(np.argmax(ref_b.sum(-1))), ref_b.shape[:2])
        twin = bm.copy()
        twin[(slice(None), *worst)] *= 1.5
        res = block_ztest(twin.mean(0), twin.var(0, ddof=1) / PASSES_Z, ref_b, ref_v, block=1, alpha=0.01)
        assert not res.passed and res.worst_block == worst, (k, "twin passed", res.worst_p)
    # and reuse pays: the per-pixel variance of SMIS exact is below the path tracer's (median pixel)
    v_s = imgs["smis_exact"].var(0).mean(-1)
    v_p = imgs["pt"].var(0).mean(-1)
    assert np.median(v_s / np.maximum(v_p, 1e-12)) < 0.8


def test13_psf_bias_shrinks_with_radius():
    """PSF − PT on shared records, per 8×8 block: mean z² over blocks and channels is ≈ 1 without
    bias; it must fall as the radius shrinks (8 → 3 → 1 px) and be far above 1 at 8 px."""
    from baselines.path_space_filtering import PathSpaceFiltering
    sc = load("pr_cbox", 32)
    radii = (8.0, 3.0, 1.0)
    imgs = pass_images(sc, {r: PathSpaceFiltering(radius_px=r, radius_alpha=0.0) for r in radii}, 32, seed=5)
    pt = block_means(imgs["pt"])
    T = []
    for r in radii:
        d = block_means(imgs[r]) - pt
        z = d.mean(0) / np.sqrt(d.var(0, ddof=1) / len(d) + 1e-30)
        T.append(float(np.mean(z ** 2)))
    # Under no bias mean z² over 48 tests (t with 31 dof: E z² ≈ 1.07) exceeds 3 with probability < 1e-6.
    assert T[0] > 3.0 and T[0] > T[1] > T[2], T


def test14_registered_methods_and_manifest(tmp_path):
    from harness.registry import get_method
    specs = {n: get_method(n) for n in ("psf", "smis_practical", "smis_exact", "smis_practical_groups",
                                        "smis_exact_groups")}
    assert specs["smis_exact_groups"].make().neighbourhood == "groups"
    assert not specs["smis_exact_groups"].biased and specs["smis_practical_groups"].biased
    assert specs["psf"].biased and specs["psf"].role == "baseline"
    assert specs["smis_practical"].biased and specs["smis_practical"].baseline_of == "psf"
    assert not specs["smis_exact"].biased and specs["smis_exact"].baseline_of == "psf"
    for n, s in specs.items():
        m = s.make()
        assert m.name == n and m.biased == s.biased
    with pytest.raises(ValueError, match='"samples_per_pass" must be 1 for path reuse'):
        specs["smis_exact"].make(samples_per_pass=4)
    with pytest.raises(ValueError, match=r'"radius_alpha" must be in \[0, 1\), got 1.5'):
        specs["psf"].make(radius_alpha=1.5)
    # The manifest parses on its own (with the scene files beside it) and lists the four methods.
    import shutil
    from harness.manifest import load_manifests
    shutil.copy(SCENES / "path_reuse.toml", tmp_path / "path_reuse.toml")
    shutil.copytree(SCENES / "path_reuse", tmp_path / "path_reuse")
    man = load_manifests(tmp_path)
    names = {"pr_cbox", "pr_glossy", "pr_slats", "pr_detail"}
    assert names <= set(man.scenes)
    for n in names:
        assert man.scenes[n].methods == ("pt", "psf", "smis_practical", "smis_exact", "smis_exact_groups")


def test15_scenes_reproducible(tmp_path):
    from scenes import make_path_reuse as mpr
    for p in mpr.generate(tmp_path):
        rel = p.relative_to(tmp_path)
        assert p.read_bytes() == (SCENES / rel).read_bytes(), rel


def test16_cosine_pdf_fast_path_matches_local_frames():
    """The diffuse / two-sided-diffuse pdf shortcut equals the BSDFs' own local-frame pdfs
    (pt/glossy.xml: diffuse, twosided diffuse, roughconductors, plastic, roughplastic)."""
    from transport.path_reuse.pass1 import SceneBSDF, trace_reuse_pass
    from transport.scene import load_scene
    from estimators.path_reuse import smis_indirect
    sc = load_scene(SCENES / "pt" / "glossy.xml", params={"width": "24", "height": "24"})
    rec, _ = trace_reuse_pass(sc, np.random.SeedSequence(8))
    fast = SceneBSDF(sc)
    assert set(fast.pdf_kinds.tolist()) == {0, 1, 2}
    slow = SceneBSDF(sc)
    slow.pdf_kinds = None
    r = np.full(len(rec), 0.3)
    idx = gather_neighbours(rec.x, rec.valid, r, cap=12, rng=np.random.default_rng(0))
    for exact in (False, True):
        a = smis_indirect(rec, idx, fast, exact=exact, occluded=sc.tracer.occluded_between)
        b = smis_indirect(rec, idx, slow, exact=exact, occluded=sc.tracer.occluded_between)
        np.testing.assert_allclose(a, b, rtol=1e-10, atol=1e-14)
        assert np.all(np.isfinite(a))
        # Groups: the exact variant's cosine-only pairs (numerator from the technique term, the
        # suffix from its side of z) against the BSDFs' own evaluation.
        M = build_clusters(rec.x, rec.valid, r, cap=12, rng=np.random.default_rng(0), key=rec.depth)
        a = smis_indirect_groups(rec, M, fast, exact=exact, occluded=sc.tracer)
        b = smis_indirect_groups(rec, M, slow, exact=exact, occluded=sc.tracer)
        np.testing.assert_allclose(a, b, rtol=1e-10, atol=1e-14)
    assert rec.wi_delta.any()   # plastic's coating was sampled: own-only suffixes exercised
    # The world-space eval shortcut equals transport.integrator.eval_bsdf_world lane by lane.
    from transport.integrator import eval_bsdf_world
    rng = np.random.default_rng(3)
    m = 4000
    ids = rng.integers(0, len(sc.bsdfs), m)
    ns = cosine_dirs(rng, m) * rng.choice([-1.0, 1.0], (m, 1))
    wi, wo = cosine_dirs(rng, m) * rng.choice([-1.0, 1.0], (m, 1)), cosine_dirs(rng, m)
    fa, pa = fast.eval_pdf(ids, ns, wi, wo)
    fb, pb = eval_bsdf_world(sc, ids, ns, wi, wo)
    np.testing.assert_allclose(fa, fb, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(pa, pb, rtol=1e-12, atol=1e-15)


# ---------------------------------------------------------------------------------------------
# Part 3: the compiled pass 2 (transport.path_reuse) against numpy references
# ---------------------------------------------------------------------------------------------

def gather_reference(x, valid, radius, *, cap, rng, candidates=None, accept=None):
    """The gather by brute force (or, with ``candidates``, by cKDTree's nearest records, the query
    counted): the valid records within ``r_i``, masked, one random key per record, the ``cap − 1``
    smallest keys."""
    from scipy.spatial import cKDTree
    x = np.asarray(x, np.float64)
    n = len(x)
    radius = np.broadcast_to(np.asarray(radius, np.float64), (n,))
    idx = np.full((n, cap), -1, np.int64)
    rows = np.flatnonzero(valid)
    idx[rows, 0] = rows
    if cap == 1 or len(rows) < 2 or radius[rows].max() <= 0:
        return idx
    key_of = rng.random(n)

    def passes(qi, jj):
        ok = (jj != qi) & (np.linalg.norm(x[jj] - x[qi], axis=-1) < radius[qi])
        if accept is not None and accept.key is not None:
            ok &= accept.key[qi] == accept.key[jj]
        if accept is not None and accept.normals is not None:
            ok &= np.einsum("...c,...c->...", accept.normals[qi], accept.normals[jj]) >= accept.min_cos
        return ok

    m = cap - 1
    if candidates is None:
        by_key = rows[np.argsort(key_of[rows], kind="stable")]
        for a in range(0, len(rows), 256):
            q = rows[a:a + 256]
            ok = passes(q[:, None], by_key[None, :])
            rank = np.cumsum(ok, axis=1)
            for r, i in enumerate(q):
                sel = by_key[ok[r] & (rank[r] <= m)]
                idx[i, 1:1 + len(sel)] = sel
        return idx
    kc = int(min(candidates, len(rows)))
    dist, nb = cKDTree(x[rows]).query(x[rows], k=kc, distance_upper_bound=float(radius[rows].max()))
    nb = nb.reshape(len(rows), kc)
    found = nb < len(rows)
    j = np.where(found, rows[np.minimum(nb, len(rows) - 1)], -1)
    ok = found & passes(rows[:, None], np.where(found, j, 0))
    keys = np.where(ok, key_of[np.where(ok, j, 0)], 2.0)
    m = min(m, kc)
    pick = np.argsort(keys, axis=1, kind="stable")[:, :m]
    chosen = np.take_along_axis(j, pick, axis=1)
    idx[rows, 1:1 + m] = np.where(np.take_along_axis(keys, pick, axis=1) < 2.0, chosen, -1)
    return idx


def test20_compiled_gather_equals_kdtree_reference():
    """Same neighbourhoods (same random keys) as the cKDTree gather, masks, radius 0 and huge."""
    rng = np.random.default_rng(20)
    n = 6000
    x = rng.random((n, 3))
    x[:, 2] = np.round(x[:, 2] * 3) / 3                  # points on planes, like surface records
    valid = rng.random(n) < 0.95
    r = rng.uniform(0.01, 0.05, n)
    nrm = rng.normal(size=(n, 3))
    nrm /= np.linalg.norm(nrm, axis=1)[:, None]
    key = rng.integers(0, 3, n)
    cases = [(16, r, None, None), (32, r, NeighbourMask(key=key), None), (16, r, None, 48),
             (8, r, NeighbourMask(key=key, normals=nrm, min_cos=0.2), 12),
             (8, r, NeighbourMask(normals=nrm, min_cos=0.2), None), (16, 1e6, None, None), (16, 1e6, None, 48),
             (4, 0.0, None, None), (16, np.where(rng.random(n) < 0.3, 0.0, r), None, None), (1, r, None, None)]
    for cap, rad, acc, cand in cases:
        a = gather_neighbours(x, valid, rad, cap=cap, rng=np.random.default_rng(5), candidates=cand, accept=acc)
        b = gather_reference(x, valid, rad, cap=cap, rng=np.random.default_rng(5), candidates=cand, accept=acc)
        assert np.array_equal(a[:, 0], b[:, 0])
        assert np.array_equal(np.sort(a[:, 1:], axis=1), np.sort(b[:, 1:], axis=1)), cap
    # A radius far below the coordinates' resolution: no neighbours, and no quadratic scan (cell
    # indices that overflowed would put all 2^17 records in one cell: minutes instead of ms).
    big = rng.random((1 << 17, 3)) * 1e6
    t0 = time.perf_counter()
    a = gather_neighbours(big, np.ones(len(big), bool), 1e-290, cap=16, rng=np.random.default_rng(5))
    assert np.array_equal(a[:, 0], np.arange(len(big))) and np.all(a[:, 1:] == -1)
    assert time.perf_counter() - t0 < 5.0
    # Exact duplicates (distance ties): which of them ranks first may differ, the contract holds.
    x[:n // 2:7] = x[1:n // 2:7]
    a = gather_neighbours(x, valid, r, cap=16, rng=np.random.default_rng(5))
    v = np.flatnonzero(valid)
    assert np.all(a[v, 0] == v) and np.all(a[~valid] == -1)
    for i in v[:2000]:
        row = a[i, 1:][a[i, 1:] >= 0]
        assert len(np.unique(row)) == len(row) and i not in row and valid[row].all()
        assert np.all(np.linalg.norm(x[row] - x[i], axis=1) < r[i])


def test21_compiled_bsdfs_equal_numpy():
    """Pass 2's per-lane BSDF values and pdfs (the path tracer's compiled BSDFs on the packed table)
    equal transport.bsdfs on random direction pairs, for every BSDF family the path tracer knows;
    delta-only BSDFs evaluate to 0 (their suffixes are own-only)."""
    import numba
    from transport.bsdf_kernels import pack_bsdfs
    from transport.bsdfs import (Conductor, Dielectric, Diffuse, Null, Plastic, RoughConductor, RoughPlastic,
                                 TwoSided)
    from transport.path_reuse import bsdf_terms as K
    au = dict(eta=[0.143, 0.375, 1.442], k=[3.983, 2.386, 1.603])
    bsdfs = [Diffuse([0.2, 0.5, 0.8]), RoughConductor("ggx", 0.3, **au), RoughConductor("beckmann", 0.05, 0.2, **au),
             RoughConductor("ggx", 0.1, sample_visible=False, **au), RoughConductor("beckmann", 0.3),
             TwoSided(Diffuse(0.4), RoughConductor("ggx", 0.2, **au)), Conductor(), Conductor(**au), Dielectric(),
             Plastic([0.2, 0.35, 0.7]), Plastic(0.5, nonlinear=True), RoughPlastic("ggx", 0.2, diffuse_reflectance=0.45),
             RoughPlastic("beckmann", 0.1, sample_visible=False, diffuse_reflectance=[0.3, 0.2, 0.1]),
             TwoSided(Plastic(0.3)), Null()]
    t = pack_bsdfs(bsdfs)
    B = (t.types, t.params, t.tables)

    @numba.njit
    def batch(ids, wi, wo):
        f = np.zeros((len(ids), 3))
        p = np.zeros(len(ids))
        for r in range(len(ids)):
            f[r, 0], f[r, 1], f[r, 2], p[r] = K.eval_local(B, ids[r], wi[r, 0], wi[r, 1], wi[r, 2],
                                                            wo[r, 0], wo[r, 1], wo[r, 2])
        return f, p

    rng = np.random.default_rng(21)
    m = 20000
    wi = rng.normal(size=(m, 3))
    wo = rng.normal(size=(m, 3))
    wi /= np.linalg.norm(wi, axis=1)[:, None]
    wo /= np.linalg.norm(wo, axis=1)[:, None]
    wo[:200] = wi[:200] * [-1, -1, 1]                     # mirror directions (the lobes' peaks)
    for b, bs in enumerate(bsdfs):
        f, p = batch(np.full(m, b), wi, wo)
        np.testing.assert_allclose(f, bs.eval(wi, wo), rtol=1e-10, atol=1e-300, err_msg=type(bs).__name__)
        np.testing.assert_allclose(p, bs.pdf(wi, wo) if bs.has_smooth else 0.0, rtol=1e-10, atol=1e-300)
        assert np.count_nonzero(p) > (100 if bs.has_smooth else -1)
        if not bs.has_smooth:
            assert not np.any(f) and not np.any(p)


class LambertK(Lambert):
    """:class:`Lambert` with the compiled kernels' BSDF table (id 2: a delta-only BSDF)."""

    def __init__(self, albedo):
        from transport.bsdf_kernels import pack_bsdfs
        from transport.bsdfs import Conductor, Diffuse
        super().__init__(albedo)
        self.kernel_table = pack_bsdfs([Diffuse(a) for a in albedo[:2]] + [Conductor()])


@pytest.mark.parametrize("exact", [False, True])
def test22_compiled_smis_equals_numpy_synthetic(exact):
    """Kernels vs numpy on the synthetic world with an occluder and stiff records (back-facing,
    'specular', delta suffix vertices, delta continuations, grazing), balls and groups."""
    rng = np.random.default_rng(22)
    rec, cx = make_world(rng, 60, 40, wall=0.02)
    rec.n_s[1::7] = rec.n_g[1::7] = [0.0, 0.0, -1.0]
    rec.bsdf[2::7] = 2
    rec.z_delta[3::7] = True
    rec.wi_delta[4::11] = True
    rec.z[5::13, 2] = 1e-9                                  # grazing
    occ = wall_occluded(cx, 0.02)
    kb = LambertK([RHO, RHO_Z, 0.0])
    for radius, cap in ((0.05, 16), (1e6, 8), (0.0, 4)):
        idx = gather_neighbours(rec.x, rec.valid, radius, cap=cap, rng=np.random.default_rng(1))
        M = build_clusters(rec.x, rec.valid, radius, cap=cap, rng=np.random.default_rng(1))
        ca, cb = defaultdict(int), defaultdict(int)
        a = smis_indirect(rec, idx, kb, exact=exact, occluded=occ, counters=ca)
        b = smis_indirect(rec, idx, BSDF, exact=exact, occluded=occ, counters=cb)
        np.testing.assert_allclose(a, b, rtol=1e-10, atol=1e-300)
        assert ca["smis_pairs"] == cb["smis_pairs"] and ca["smis_zero_denominator"] == cb["smis_zero_denominator"]
        assert ca["smis_pdf_evals"] <= cb["smis_pdf_evals"] and ca["shadow_rays"] <= cb["shadow_rays"]
        ca, cb = defaultdict(int), defaultdict(int)
        a = smis_indirect_groups(rec, M, kb, exact=exact, occluded=occ, counters=ca)
        b = smis_indirect_groups(rec, M, BSDF, exact=exact, occluded=occ, counters=cb)
        np.testing.assert_allclose(a, b, rtol=1e-10, atol=1e-300)
        assert dict(ca) == dict(cb)
        assert np.all(np.isfinite(a))


@pytest.mark.parametrize("name", ["pr_glossy", "pr_cbox", "pr_materials"])
def test23_compiled_smis_equals_numpy_on_scene(name):
    """Kernels vs numpy (SceneBSDF without its kernel table) on real pass-1 records: diffuse, GGX
    roughconductor and (pr_materials) roughplastic, plastic, Beckmann roughconductor prefixes and
    suffixes behind dielectric and conductor bounces, Embree visibility; shared shadow rays are fewer."""
    from transport.path_reuse.pass1 import SceneBSDF, trace_reuse_pass
    sc = load(name, 32)
    rec, _ = trace_reuse_pass(sc, np.random.SeedSequence(23))
    fast, slow = SceneBSDF(sc), SceneBSDF(sc)
    assert fast.kernel_table is not None
    slow.kernel_table = None
    r = footprint_radius(rec.path_len, width=32, x_fov_deg=sc.camera.x_fov, pixels=6.0)
    idx = gather_neighbours(rec.x, rec.valid, r, cap=16, rng=np.random.default_rng(0),
                            accept=NeighbourMask(key=rec.depth))
    M = build_clusters(rec.x, rec.valid, r, cap=16, rng=np.random.default_rng(0), key=rec.depth)
    for exact in (False, True):
        ca, cb = defaultdict(int), defaultdict(int)
        a = smis_indirect(rec, idx, fast, exact=exact, occluded=sc.tracer, counters=ca)
        b = smis_indirect(rec, idx, slow, exact=exact, occluded=sc.tracer, counters=cb)
        np.testing.assert_allclose(a, b, rtol=1e-10, atol=1e-300)
        # Pair counts may differ by rounding flips only: a suffix vertex z_j on x_i's own plane (a
        # Cornell-box wall) has cos θ ≈ ±1e-17, zero on one side and not on the other (2 allowed).
        assert abs(ca["smis_pairs"] - cb["smis_pairs"]) <= 2 and cb["smis_pairs"] > 1000
        if exact:
            assert ca["shadow_rays"] < 0.6 * cb["shadow_rays"]
        a = smis_indirect_groups(rec, M, fast, exact=exact, occluded=sc.tracer)
        b = smis_indirect_groups(rec, M, slow, exact=exact, occluded=sc.tracer)
        np.testing.assert_allclose(a, b, rtol=1e-10, atol=1e-300)


def test24_compiled_mask_and_mean():
    from baselines.path_space_filtering_kernels import neighbour_mean
    from transport.path_reuse.gather_kernels import mask_rows
    rng = np.random.default_rng(24)
    n, K = 500, 8
    idx = rng.integers(-1, n, (n, K))
    idx[:, 0] = np.arange(n)
    key = rng.integers(0, 2, n)
    nrm = rng.normal(size=(n, 3))
    masked = idx.copy()
    mask_rows(masked, key=key, normals=nrm, min_cos=0.1)
    i = np.broadcast_to(np.arange(n)[:, None], idx.shape)
    jj = np.where(idx >= 0, idx, 0)
    keep = (idx >= 0) & (key[i] == key[jj]) & (np.einsum("nkc,nkc->nk", nrm[i], nrm[jj]) >= 0.1)
    keep[:, 0] = True
    assert np.array_equal(masked, np.where(keep, idx, -1))
    c = rng.random((n, 3))
    ok = masked >= 0
    ref = (c[np.where(ok, masked, 0)] * ok[..., None]).sum(1) / ok.sum(1)[:, None]
    np.testing.assert_allclose(neighbour_mean(c, masked), ref, rtol=1e-14)


def test25_compiled_pass2_independent_of_threads(monkeypatch):
    """The same image bits with 1, 2 or 3 threads (96²: the kernels' spans and schedule differ)."""
    from baselines.path_space_filtering import PathSpaceFiltering
    from estimators.path_reuse import SMISExact, SMISPractical
    from transport.path_reuse.pass1 import trace_reuse_pass
    sc = load("pr_glossy", 96)
    rec, _ = trace_reuse_pass(sc, np.random.SeedSequence(25))
    ms = [SMISExact(), SMISPractical(max_neighbours=32), SMISExact(neighbourhood="groups"), PathSpaceFiltering()]
    states = [m.prepare(sc, 0, PassTimer()) for m in ms]
    out = {}
    for w in ("1", "2", "3"):
        monkeypatch.setenv("CMIS_WORKERS", w)
        out[w] = [m.image_from_records(sc, s, rec, 0, np.random.default_rng(3), defaultdict(float), PassTimer())
                  for m, s in zip(ms, states)]
    for w in ("2", "3"):
        for a, b in zip(out["1"], out[w]):
            assert np.array_equal(a, b)
    assert all(np.all(np.isfinite(a)) for a in out["1"])


def _record_mismatches(a, b, rtol=1e-9, atol=1e-12):
    """Rows of each record field that differ beyond rounding: ``{field: count}`` (non-zero only)."""
    from dataclasses import fields
    out = {}
    for f in fields(a):
        x = np.asarray(getattr(a, f.name), np.float64).reshape(len(a), -1)
        y = np.asarray(getattr(b, f.name), np.float64).reshape(len(b), -1)
        same = (x == y) | np.isclose(x, y, rtol=rtol, atol=atol)
        bad = int((~same.all(axis=1)).sum())
        if bad:
            out[f.name] = bad
    return out


# Scenes with what pass 1 must handle: diffuse and GGX records, delta prefixes (glass, mirror),
# a point light with an environment (emission on misses, delta NEE), plastic's delta coating at z.
PASS1_SCENES = [("path_reuse", "pr_cbox"), ("path_reuse", "pr_glossy"), ("pt", "glass_mirror"), ("pt", "point_env"),
                ("pt", "glossy")]


def assert_pass1_matches_reference(sc):
    """The compiled pass 1 of a 32 × 32 block against tests/reuse_reference.py with the same
    uniforms: every record field at 1e-9 relative, at most 2 rows per field flipped by rounding;
    most records valid, more than two rays per pixel, none invalid. Returns ``(records, stats)``."""
    import reuse_reference
    from transport.path_reuse.pass1 import _trace_block
    pix = np.arange(32 * 32)
    rec, stats = _trace_block(sc, pix, np.random.SeedSequence(4))
    bad = _record_mismatches(rec, reuse_reference.trace_block(sc, pix, np.random.SeedSequence(4)))
    assert all(v <= 2 for v in bad.values()), bad
    assert rec.valid.sum() > 500 and stats.rays > 2 * len(pix) and stats.invalid == 0
    return rec, stats


@pytest.mark.parametrize("folder,name", PASS1_SCENES)
def test26_compiled_pass1_equals_numpy_reference(folder, name):
    """The compiled pass 1 against the numpy implementation it replaced (tests/reuse_reference.py, the
    same uniforms), every record field of every pixel at 1e-9 relative. Rounding can flip a discrete
    decision only when a uniform falls within ~1e-16 of a threshold, so at most 2 rows per field may
    differ (none did when this was written). A different block seed must differ almost everywhere,
    so the comparison is not vacuous."""
    import reuse_reference
    from transport.scene import load_scene
    sc = load_scene(SCENES / folder / f"{name}.xml", params={"width": 32, "height": 32})
    rec, _ = assert_pass1_matches_reference(sc)
    other = reuse_reference.trace_block(sc, np.arange(32 * 32), np.random.SeedSequence(5))
    assert _record_mismatches(rec, other).get("x", 0) > 0.9 * rec.valid.sum()


def test27_pass1_independent_of_schedule(monkeypatch):
    """The same records, bit for bit, serially, on 2 threads (written in place) and on 2 forked
    workers (copied back), with several blocks."""
    from dataclasses import fields
    from transport.parallel import shutdown
    from transport.path_reuse.pass1 import trace_reuse_pass
    sc = load("pr_glossy", 48)
    out = {}
    for w, mode in (("1", "threads"), ("2", "threads"), ("2", "processes")):
        monkeypatch.setenv("CMIS_WORKERS", w)
        monkeypatch.setenv("CMIS_PARALLEL", mode)
        out[w, mode], _ = trace_reuse_pass(sc, np.random.SeedSequence(27), block=500)
    shutdown()
    base = out["1", "threads"]
    for k in (("2", "threads"), ("2", "processes")):
        for f in fields(base):
            assert np.array_equal(getattr(base, f.name), getattr(out[k], f.name)), (k, f.name)
    assert base.valid.sum() > 0.9 * len(base)


@pytest.mark.parametrize("folder,name,max_depth", [("path_reuse", "pr_glossy", 1), ("path_reuse", "pr_glossy", 2),
                                                   ("path_reuse", "pr_glossy", 3), ("pt", "glass_mirror", 3),
                                                   ("pt", "glass_mirror", -1)])
def test26b_compiled_pass1_max_depth(folder, name, max_depth):
    """``max_depth`` semantics of pass 1 against the numpy reference: 1 (emitters seen directly, no
    record), 2 (x without a suffix beyond z), 3, and unlimited (Russian roulette alone ends the
    suffix), on a glossy scene and behind glass."""
    import reuse_reference
    from transport.path_reuse.pass1 import _trace_block
    from transport.scene import load_scene
    sc = load_scene(SCENES / folder / f"{name}.xml", params={"width": 24, "height": 24, "max_depth": max_depth})
    pix = np.arange(24 * 24)
    rec, _ = _trace_block(sc, pix, np.random.SeedSequence(6))
    ref = reuse_reference.trace_block(sc, pix, np.random.SeedSequence(6))
    bad = _record_mismatches(rec, ref)
    assert all(v <= 2 for v in bad.values()), bad
    if max_depth == 1:
        assert not rec.valid.any() and np.any(rec.L_pre > 0)
    else:
        assert rec.valid.sum() > 200
        assert np.any(rec.L_hat > 0) == (max_depth != 2)   # a suffix beyond z needs one more vertex


def test02c_compiled_clusters_equal_numpy():
    """``build_clusters`` (compiled cells, packed keys, hashed runs and group fill) gives the groups
    of the numpy version it replaced (tests/reuse_reference.py) for the same generator: with and without a mask
    key, with records of radius 0 (singletons), several levels, and coordinates too spread for the
    packed key (the lexsort path)."""
    import reuse_reference
    rng = np.random.default_rng(2)
    n = 5000
    x = rng.random((n, 3)) * [4.0, 3.0, 0.0] + [0, 0, 1.0]
    valid = rng.random(n) < 0.9
    radius = rng.uniform(0.02, 0.3, n)
    radius[rng.random(n) < 0.05] = 0.0
    key = rng.integers(0, 3, n)
    far = x.copy()
    far[0] = [1e7, 0, 0]
    valid[0], radius[0] = True, 0.1
    for xx, k in ((x, None), (x, key), (far, key)):
        for seed in range(3):
            a = build_clusters(xx, valid, radius, cap=8, rng=np.random.default_rng(seed), key=k)
            b = reuse_reference.build_clusters_numpy(xx, valid, radius, cap=8, rng=np.random.default_rng(seed), key=k)
            # The same groups, each with its members in the same order; the groups' order may differ.
            assert np.array_equal(a[np.lexsort(a.T[::-1])], b[np.lexsort(b.T[::-1])])
    assert len(a) > n / 8
