"""Path reuse (paper §4): SMIS over neighbouring prefixes, path space filtering, pass-1 records.

Part 1 tests the gather and weighting core on synthetic records (planes, analytic Lambertian BSDFs,
analytic answers); part 2 renders the path-reuse scenes against Mitsuba references.
"""
from __future__ import annotations

import numpy as np
import pytest
from scipy import integrate, special

from estimators.path_reuse import smis_indirect, smis_indirect_groups
from transport.path_reuse_pass import (NeighbourMask, ReuseVertices, build_clusters, footprint_radius,
                                       gather_neighbours, progressive_radius, rows_from_groups, suffix_radiance)


# ---------------------------------------------------------------------------------------------
# Synthetic world: prefixes on the floor z = 0 (normal +z, seen from above), suffix vertices on a
# ceiling z = h facing down, whose outgoing radiance is L(z) = 1 + 0.5 cos(3 (z_x − c_x)).
# ---------------------------------------------------------------------------------------------

class Lambert:
    """One-sided Lambertian BSDFs by id; id 2 is a 'specular' BSDF whose pdf is 0 everywhere."""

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
    assert smis.var() < 0.5 * pt.var()                 # and reuse pays: variance at least halved


@pytest.mark.parametrize("nbh", ["ball", "groups"])
def test05_exact_unbiased_with_occluder_practical_biased(nbh):
    """A black wall blocks part of the ceiling: exact SMIS stays unbiased, assumed visibility leaks."""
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
    if nbh == "ball":
        # Leaks light past the wall: biased upwards by more than 5 % (measured: +16 %). (With
        # groups the leak depends on where the one grid jitter puts the cells relative to the
        # wall in every world alike: +4 % or +21 % for two seeds, so it is not asserted.)
        assert ztest(pr - pt, 0.0) > Z_CRIT
        assert pr.mean() > 1.05 * pt.mean()


def test06_stiff_cases_finite():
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
    from transport.path_reuse_pass import trace_reuse_pass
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
    # With neighbours the albedo-demodulated filter stays finite and differs from the plain one.
    ms = {"a": PathSpaceFiltering(demodulate_albedo=True), "p": PathSpaceFiltering()}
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
    import importlib.util
    spec = importlib.util.spec_from_file_location("mpr", SCENES / "make_path_reuse.py")
    mpr = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mpr)
    for p in mpr.generate(tmp_path):
        rel = p.relative_to(tmp_path)
        assert p.read_bytes() == (SCENES / rel).read_bytes(), rel


def test16_cosine_pdf_fast_path_matches_local_frames():
    """The diffuse / two-sided-diffuse pdf shortcut equals the BSDFs' own local-frame pdfs
    (pt/glossy.xml: diffuse, twosided diffuse, roughconductors, plastic, roughplastic)."""
    from transport.path_reuse_pass import SceneBSDF, trace_reuse_pass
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
