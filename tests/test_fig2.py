"""The Fig. 2 study (harness.fig2): exact samplers, the case structure, case (e)'s SMIS_n trend, and
the outputs of run_fig2.

Statistical checks use fixed seeds and two-sided z-tests with Z = 5 (false-failure rate 5.7e-7 per
check; a few hundred checks here, so < 2e-4 for the file if the seeds were redrawn). Variance
comparisons between estimators use common random numbers and paired per-realisation differences.
"""
import math

import numpy as np
import pandas as pd
import pytest

from harness import fig2
from harness.fig2 import CASES, INTEGRANDS

Z = 5.0


def _cdf_tri(y, a, k):
    """Exact CDF of 1 + a tri_k on [0, y] (3-point Gauss-Legendre per linear piece)."""
    g, w = np.polynomial.legendre.leggauss(3)
    bps = np.array([0.0, *fig2.tri_breakpoints(k), 1.0])
    total = np.zeros_like(y)
    for lo, hi in zip(bps[:-1], bps[1:]):
        h = np.clip(y, lo, hi)
        nodes = 0.5 * (h - lo)[..., None] * g + 0.5 * (h + lo)[..., None]
        total += np.sum(0.5 * (h - lo)[..., None] * w * (1 + a[..., None] * fig2.tri(nodes, k)), -1)
    return total


def test01_samplers_invert_their_cdfs_exactly():
    rng = np.random.default_rng(0)
    u = rng.random(20000)
    for k in (1, 2, 3):
        a = rng.uniform(-1, 1, u.size)
        a[:10] = [-1, 1, 0, -1, 1, 0, 0.9, -0.9, 1, -1]
        y = fig2.sample_tri(u, a, k)
        assert np.all((y >= 0) & (y <= 1))
        np.testing.assert_allclose(_cdf_tri(y, a, k), u, rtol=0, atol=1e-12, err_msg=f"k={k}")
    a = rng.uniform(-1, 1, u.size)
    y = fig2.sample_linear(u, a)
    np.testing.assert_allclose(y + a * (y * y - y), u, rtol=0, atol=1e-12)


def test02_densities_are_normalised():
    g, w = np.polynomial.legendre.leggauss(4)
    for case, space in CASES.items():
        edges = np.unique(np.concatenate([[0, 1], space.t_breakpoints,
                                          fig2.tri_breakpoints(space.k_g)]))
        nodes = (0.5 * np.diff(edges)[:, None] * g + 0.5 * (edges[1:] + edges[:-1])[:, None]).ravel()
        wts = (0.5 * np.diff(edges)[:, None] * w).ravel()
        assert np.sum(wts * space.pdf_t(nodes)) == pytest.approx(1, abs=1e-13), case
        assert np.sum(wts * space.pdf_x(nodes)) == pytest.approx(1, abs=1e-13), case
        for t in (0.1, 0.37, 0.9):
            assert np.sum(wts * space.pdf_x_given_t(nodes, t)) == pytest.approx(1, abs=1e-13)
        P = space.pdf_joint(nodes[:, None], nodes[None, :])
        assert np.sum(wts[:, None] * wts[None, :] * P) == pytest.approx(1, abs=1e-13), case


def test03_chi_square_of_the_joint_samples():
    """Pearson chi-square of (t, x) samples in a 10×10 grid against the exact cell masses;
    significance 1e-4 per case (Šidák over the four cases: 4e-4)."""
    from scipy import stats
    rng = np.random.default_rng(1)
    edges = np.linspace(0, 1, 11)
    g, w = np.polynomial.legendre.leggauss(6)
    for case, space in CASES.items():
        t = space.sample_techniques(1, 200_000, rng)[0]
        x = space.sample_x(t, rng)
        obs, _, _ = np.histogram2d(t, x, bins=[edges, edges])
        sub = np.linspace(0, 1, 241)           # quadrature on a grid that contains every kink
        nodes = (0.5 * np.diff(sub)[:, None] * g + 0.5 * (sub[1:] + sub[:-1])[:, None]).ravel()
        wts = (0.5 * np.diff(sub)[:, None] * w).ravel()
        cell = np.minimum((nodes * 10).astype(int), 9)
        mass = np.zeros((10, 10))
        np.add.at(mass, (cell[:, None], cell[None, :]),
                  wts[:, None] * wts[None, :] * space.pdf_joint(nodes[:, None], nodes[None, :]))
        chi2 = np.sum((obs - mass * t.size) ** 2 / (mass * t.size))
        p = stats.chi2.sf(chi2, 99)
        assert p > 1e-4, f"case {case}: chi2 = {chi2:.1f}, p = {p:.2g}"


@pytest.fixture(scope="module")
def small_study():
    return fig2.simulate(4000, seed=3)


def test04_every_point_is_unbiased(small_study):
    df = small_study
    assert set(df.estimator) == set(fig2.ESTIMATORS)
    assert np.all(np.isfinite(df[["variance", "variance_se", "mean", "mean_se"]].to_numpy()))
    z = (df["mean"] - df["integral"]) / df["mean_se"]
    assert np.all(np.abs(z) < Z), df.loc[np.abs(z) >= Z]
    # every estimator appears only at budgets N with n | N, with >= realisations·N_max/N points
    for _, r in df.iterrows():
        n = 1 if pd.isna(r.n) else int(r.n)
        assert r.budget % n == 0
        assert r.realisations == 4000 * 64 // r.budget
        assert r.pdf_evals == r.pdf_evals_per_sample * r.budget


def test04b_variances_match_the_analytic_values(small_study):
    """Measured Var of CMIS_u, SMIS_1 and CMIS_b at every budget against quadrature (z-test)."""
    df = small_study.dropna(subset=["variance_analytic"])
    assert set(df.estimator) == {"CMIS_u", "SMIS_1", "CMIS_b"} and len(df) == 2 * 4 * 3 * 7
    z = (df.variance - df.variance_analytic) / df.variance_se
    assert np.all(np.abs(z) < Z), df.loc[np.abs(z) >= Z]
    # the n → ∞ limit of SMIS_n lies below CMIS_b, which lies below SMIS_1
    lim = fig2.analytic_variances(CASES["e"], INTEGRANDS["linear"])
    assert lim["SMIS_inf"] < lim["CMIS_b"] < lim["SMIS_1"]


def test05_case_structure(small_study):
    """(b) all estimators coincide; (c) all but CMIS_u coincide and CMIS_u is worse; (e) CMIS_u =
    SMIS_1. These hold exactly under common random numbers (up to rounding)."""
    df = small_study.set_index(["integrand", "case", "estimator", "budget"])["variance"]
    for integrand in INTEGRANDS:
        for N in fig2.DEFAULT_BUDGETS:
            b = df.loc[(integrand, "b", slice(None), N)]
            np.testing.assert_allclose(b, b.iloc[0], rtol=1e-9)
            c = df.loc[(integrand, "c", slice(None), N)]
            c_rest = c.drop("CMIS_u")
            np.testing.assert_allclose(c_rest, c_rest.iloc[0], rtol=1e-9)
            assert c["CMIS_u"] > 2 * c_rest.iloc[0]
            e = df.loc[(integrand, "e", slice(None), N)]
            assert e["CMIS_u"] == pytest.approx(e["SMIS_1"], rel=1e-9)


def test06_case_e_smis_falls_with_n_towards_cmis_b():
    """At N = 64 in case (e): Var(SMIS_1) > Var(SMIS_2) > … > Var(SMIS_64), each step significant
    (paired z > 5), and SMIS_64 within 2 % of CMIS_b including the 5-SE uncertainty."""
    space = CASES["e"]
    N, ns = 64, fig2.SMIS_NS
    keys = [f"SMIS_{n}" for n in ns] + ["CMIS_b"]
    sums = {}   # (integrand, key) -> Σ (v - I)²;  (integrand, key_a, key_b) -> Σ d, Σ d²
    R, chunk = 150_000, 25_000
    rng = np.random.default_rng(7)
    for _ in range(R // chunk):
        t = space.sample_techniques(chunk, N, rng)
        x = space.sample_x(t, rng)
        dens = space.smis_denominators_nested(x, t, ns)
        for name, itg in INTEGRANDS.items():
            fx = itg.f(x)
            sq = {f"SMIS_{n}": ((fx.reshape(D.shape) / D).sum(-1).mean(-1) - itg.integral) ** 2
                  for n, D in dens.items()}
            sq["CMIS_b"] = ((fx / space.pdf_x(x)).mean(-1) - itg.integral) ** 2
            for a, b in zip(keys[:-1], keys[1:]):
                d = sq[a] - sq[b]
                sums[(name, a, b)] = sums.get((name, a, b), 0) + np.array([d.sum(), (d * d).sum()])
            for k in keys:
                sums[(name, k)] = sums.get((name, k), 0) + sq[k].sum()
    for name in INTEGRANDS:
        for a, b in zip(keys[:-2], keys[1:-1]):
            s1, s2 = sums[(name, a, b)]
            se = math.sqrt((s2 / R - (s1 / R) ** 2) / R)
            assert s1 / R > Z * se, f"{name}: Var({a}) - Var({b}) = {s1 / R:.3g} ± {se:.2g}"
        s1, s2 = sums[(name, "SMIS_64", "CMIS_b")]
        se = math.sqrt((s2 / R - (s1 / R) ** 2) / R)
        vb = sums[(name, "CMIS_b")] / R
        assert abs(s1 / R) + Z * se < 0.02 * vb, \
            f"{name}: SMIS_64 - CMIS_b = {s1 / R:.3g} ± {se:.2g}, 2 % of CMIS_b = {0.02 * vb:.3g}"


def test07_run_fig2_writes_its_outputs(tmp_path):
    df = fig2.run_fig2(tmp_path / "fig2", realisations=500, seed=1, workers=1)
    out = tmp_path / "fig2"
    for name in ("fig2_grid.png", "fig2_panel_f.png", "fig2.csv", "fig2.md"):
        assert (out / name).stat().st_size > 0, name
    csv = pd.read_csv(out / "fig2.csv")
    assert list(csv.columns) == ["integrand", "case", "estimator", "n", "budget", "realisations",
                                 "variance", "variance_se", "mean", "mean_se", "integral",
                                 "variance_analytic", "pdf_evals", "pdf_evals_per_sample"]
    assert len(csv) == len(df) == 2 * 4 * (3 * 7 + 6 + 5 + 4 + 3 + 2 + 1)
    md = (out / "fig2.md").read_text()
    assert "| SMIS_64 | 4096 |" in md and "| CMIS_b | 64 |" in md


def test08_results_do_not_depend_on_workers(monkeypatch):
    monkeypatch.setattr(fig2, "_CHUNK_SAMPLES", 16 * 16)   # 19 chunks -> several jobs
    a = fig2.simulate(300, seed=5, budgets=(4, 16), cases=["d"], workers=1)
    b = fig2.simulate(300, seed=5, budgets=(4, 16), cases=["d"], workers=2)
    pd.testing.assert_frame_equal(a, b)


def test09_bad_arguments_raise():
    with pytest.raises(ValueError, match=r"each budget must divide the next"):
        fig2.simulate(10, budgets=(4, 6))
    with pytest.raises(ValueError, match=r"budgets must be increasing positive integers"):
        fig2.simulate(10, budgets=(8, 4))
    with pytest.raises(ValueError, match=r"unknown case 'f'; valid: \['b', 'c', 'd', 'e'\]"):
        fig2.simulate(10, cases=["f"])
    with pytest.raises(ValueError, match="need at least 2 realisations"):
        fig2.simulate(1)
