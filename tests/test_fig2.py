"""The Fig. 2 study (harness.fig2, harness.fig2_densities): exact samplers, the case structure,
unbiasedness on the paper's sinusoids, case (e)'s SMIS_n trend, and the outputs of run_fig2.

Statistical checks use fixed seeds and two-sided z-tests with Z = 5 (false-failure rate 5.7e-7 per
check; a few hundred checks here, so < 2e-4 for the file if the seeds were redrawn). Variance
comparisons between estimators use common random numbers and paired per-realisation differences.
Every statistical test has a negative twin: the same test at the same budget must reject a 2 %
error (a perturbed density for the chi-square tests, a misnormalised density for the estimators).
"""
import math

import numpy as np
import pandas as pd
import pytest

from estimators import mis
from harness import fig2
from harness import fig2_densities as fd
from harness.fig2 import CASES, INTEGRANDS
from tests.chi2 import chi2_test

Z = 5.0
ALL_SPACES = {f"{v}/{c}": s for v, (cases, _) in fig2.VARIANTS.items() for c, s in cases.items()}


def _quad_nodes(breakpoints=(), panels=64, order=8):
    g, w = np.polynomial.legendre.leggauss(order)
    e = np.unique(np.concatenate([[0.0, 1.0], np.asarray(breakpoints, dtype=np.float64)]))
    e = np.unique(np.concatenate([np.linspace(lo, hi, panels + 1) for lo, hi in zip(e[:-1], e[1:])]))
    h = np.diff(e)[:, None]
    return (0.5 * h * g + 0.5 * (e[1:] + e[:-1])[:, None]).ravel(), (0.5 * h * w).ravel()


def _cdf_by_quadrature(pdf, y, breakpoints=(), order=8):
    """``∫_0^y pdf`` for every y (Gauss–Legendre per piece between kinks, 64 sub-panels each):
    independent of the samplers' closed-form CDFs."""
    g, w = np.polynomial.legendre.leggauss(order)
    edges = np.unique(np.concatenate([[0.0, 1.0], breakpoints, np.linspace(0, 1, 65)]))
    total = np.zeros_like(y)
    for lo, hi in zip(edges[:-1], edges[1:]):
        h = np.clip(y, lo, hi)
        nodes = 0.5 * (h - lo)[..., None] * g + 0.5 * (h + lo)[..., None]
        total += np.sum(0.5 * (h - lo)[..., None] * w * pdf(nodes), -1)
    return total


# ----------------------------------------------------------------------------------------------
# Samplers
# ----------------------------------------------------------------------------------------------

def test01_invert_cdf_solves_to_float64_precision():
    # the truncated exponential on [0, 3]: cdf (1 - e^{-x}) / (1 - e^{-3})
    c = 1.0 - math.exp(-3.0)
    u = np.concatenate([[0.0, 1.0, 1e-300, 1 - 1e-16], np.random.default_rng(0).random(5000)])
    x = mis.invert_cdf(lambda y, i: ((1 - np.exp(-y)) / c, np.exp(-y) / c), u, 0.0, 3.0)
    assert np.all((x >= 0) & (x <= 3))
    np.testing.assert_allclose(-np.log1p(-u * c), x, rtol=1e-14, atol=1e-15)
    # a cdf with a flat stretch (pdf = 0 on [1, 2]): bisection takes over, still converges
    flat = lambda y, i: (np.clip(y, 0, 1) / 2 + np.clip(y - 2, 0, 1) / 2,
                         np.where((y < 1) | (y > 2), 0.5, 0.0))
    x = mis.invert_cdf(flat, np.array([0.25, 0.75, 0.5]), 0.0, 3.0)
    np.testing.assert_allclose(x[:2], [0.5, 2.5], rtol=0, atol=1e-15)
    assert 1.0 - 1e-15 <= x[2] <= 2.0 + 1e-15
    with pytest.raises(ValueError, match="u must be 1D"):
        mis.invert_cdf(flat, np.zeros((2, 2)))


SHAPES = {"bump (b, c)": fd.BUMP_BC, "bump (d)": fd.BUMP_D, "sine (e)": fd.SineShape(2),
          "linear": fd.LinearShape(), "tri_3": fd.TriShape(3), "tri_2": fd.TriShape(2)}


@pytest.mark.parametrize("name", SHAPES)
def test02_samplers_round_trip_their_cdfs(name):
    """CDF(inverse(u)) = u to 1e-12 for ``1 + a g`` over a in [-1, 1] (per-element a, and one
    fixed a, which takes the 1D start table), with the CDF by quadrature of the density."""
    shape = SHAPES[name]
    rng = np.random.default_rng(1)
    u = rng.random(20000)
    u[:4] = [0.0, 1.0, 1e-12, 1 - 1e-12]
    a = rng.uniform(-1, 1, u.size)
    a[4:10] = [-1, 1, 0, 0.9, -0.9, 1]
    for amp in (a, 1.0, -0.7):
        y = shape.sample(u, amp)
        assert np.all((y >= 0) & (y <= 1)), name
        amp_b = np.broadcast_to(amp, u.shape)
        cdf = _cdf_by_quadrature(lambda z: 1 + amp_b[..., None] * shape.g(z), y, shape.breakpoints)
        np.testing.assert_allclose(cdf, u, rtol=0, atol=1e-12, err_msg=name)
        if not isinstance(shape, fd.TriShape):                # closed-form CDF y + a G(y)
            np.testing.assert_allclose(y + amp_b * shape.G(y), u, rtol=0, atol=2e-15)


def test03_shapes_and_densities_are_normalised():
    xs, wx = _quad_nodes()
    for name, shape in SHAPES.items():
        assert abs(np.sum(wx * shape.g(xs))) < 1e-13, name
        assert np.max(np.abs(shape.g(xs))) <= 1.0, name
    for key, space in ALL_SPACES.items():
        ts, wt = _quad_nodes(space.t_breakpoints)
        xs, wx = _quad_nodes(space.x_breakpoints)
        assert np.sum(wt * space.pdf_t(ts)) == pytest.approx(1, abs=1e-13), key
        assert np.sum(wx * space.pdf_x(xs)) == pytest.approx(1, abs=1e-13), key
        for t in (0.1, 0.37, 0.9):
            assert np.sum(wx * space.pdf_x_given_t(xs, t)) == pytest.approx(1, abs=1e-13), key
        P = space.pdf_joint(ts[:, None], xs[None, :])
        assert np.sum(wt[:, None] * wx[None, :] * P) == pytest.approx(1, abs=1e-13), key
        np.testing.assert_allclose(np.sum(wt[:, None] * P, 0), space.pdf_x(xs), atol=1e-13)
        assert np.all(P >= 0), key


def test03b_the_sinusoids_read_off_the_figure():
    """The heat-map readings of the module docstring: periods, maxima, minima, orientation."""
    b = fd.BUMP_BC
    y = np.linspace(0, 1, 200001)
    q = b.q(y)
    inner = (q[1:-1] > q[:-2]) & (q[1:-1] > q[2:])
    np.testing.assert_allclose(y[1:-1][inner], [0.162, 0.537, 0.912], atol=1e-4)
    assert q.min() / q.max() == pytest.approx(0.17 / 1.83, rel=1e-3)
    assert q[0] / q.max() < 0.15 and q[1] > q[0]              # dark left edge: minimum just left of 0
    e = CASES["e"]
    assert e.pdf_joint(0.125, 0.125) == pytest.approx(1.83)           # bright top-left blob
    d = CASES["d"]
    assert d.pdf_x_given_t(0.0, 0.0) == pytest.approx(0.22)           # linear at t = 0 ...
    np.testing.assert_allclose(d.pdf_x_given_t(y, 1.0), 1.0)          # ... uniform at t = 1
    assert d.pdf_t(0.0) == pytest.approx(1.83 / fd.BUMP_D.Z)           # p(t) maximal at t = 0


# ----- Chi-square of the joint samplers (tests/chi2.py) ----------------------------------------
# (t, x) ∈ [0, 1]² maps to the sphere by cos θ = 1 - 2t, φ = 2πx - π: area-preserving, so the
# solid-angle density is p(t, x) / (4π).

def _to_sphere(t, x):
    ct = 1.0 - 2.0 * t
    st = np.sqrt(np.maximum(0.0, 1.0 - ct * ct))
    phi = 2.0 * np.pi * x - np.pi
    return np.stack([st * np.cos(phi), st * np.sin(phi), ct], axis=-1)


def _from_sphere(w):
    return (1.0 - np.clip(w[:, 2], -1, 1)) / 2.0, (np.arctan2(w[:, 1], w[:, 0]) + np.pi) / (2 * np.pi)


def _perturbed(space, on):
    """``p(t, x) (1 + 0.02 s) / norm`` with ``s = sign(t - 1/2)`` or ``sign(x - 1/2)``: 1 % of the
    mass moved across the middle of t or of x (a 2 % density error)."""
    ts, wt = _quad_nodes(space.t_breakpoints)
    xs, wx = _quad_nodes(space.x_breakpoints)
    sgn = lambda t, x: np.sign((t if on == "t" else x) - 0.5)
    norm = 1 + 0.02 * np.sum(wt[:, None] * wx[None, :] * space.pdf_joint(ts[:, None], xs[None, :])
                             * sgn(ts[:, None], xs[None, :]))
    return lambda t, x: space.pdf_joint(t, x) * (1 + 0.02 * sgn(t, x)) / norm


def _chi2(space, pdf_joint, n):
    def sample(u):
        t = space.warp_t(u[:, 0])
        return _to_sphere(t, space.warp_x(t, u[:, 1]))

    def pdf(w):
        t, x = _from_sphere(w)
        return pdf_joint(t, x) / (4 * np.pi)

    return chi2_test(sample, pdf, n=n, res_theta=10, res_phi=10, sample_dim=2, seed=3,
                     significance=0.01, test_count=len(ALL_SPACES))


@pytest.mark.parametrize("key", ALL_SPACES)
def test04_chi_square_of_the_joint_samples(key):
    """Pearson chi-square of (t, x) ~ p(t) p(x|t) (``warp_t`` then ``warp_x``) on a 10×10 grid,
    Šidák over the eight spaces at 1 %. Twins: the same test, same samples, against the density
    with a 2 % error in t and in x must fail (sinusoid spaces; n = 10⁶)."""
    space = ALL_SPACES[key]
    n = 1_000_000 if key.startswith("sinusoid") else 200_000
    passed, p, details = _chi2(space, space.pdf_joint, n)
    assert passed, f"{key}: {details['reason']}"
    if key.startswith("sinusoid"):
        for on in ("t", "x"):
            passed, p, details = _chi2(space, _perturbed(space, on), n)
            assert not passed, f"{key}: a 2 % error in {on} was not detected: {details['reason']}"


# ----------------------------------------------------------------------------------------------
# Estimators on the sinusoids: unbiased, and a misnormalised density is caught
# ----------------------------------------------------------------------------------------------

class Misnormalised(mis.TechniqueSpace):
    """``space`` sampled exactly, but every density the estimators divide by is ``scale`` times
    the true one (the error a wrong normalisation constant makes)."""

    has_analytic_marginal = True

    def __init__(self, space, scale):
        self.space, self.scale = space, scale

    def warp_t(self, u):
        return self.space.warp_t(u)

    def warp_x(self, t, u):
        return self.space.warp_x(t, u)

    def pdf_t(self, t):
        return self.space.pdf_t(t) * self.scale

    def pdf_x_given_t(self, x, t):
        return self.space.pdf_x_given_t(x, t) * self.scale

    def pdf_x(self, x):
        return self.space.pdf_x(x) * self.scale

    def smis_denominators(self, x, t):
        D, m, s = self.space.smis_denominators(x, t)
        return D * self.scale, m * self.scale, s


def _estimates(space, f, seed):
    rng = np.random.default_rng(seed)
    yield "CMIS_u", mis.cmis_u(f, space, 50_000, 4, rng)
    yield "CMIS_b", mis.cmis_b(f, space, 50_000, 4, rng)
    yield "SMIS_1", mis.smis(f, space, 50_000, 1, rng, groups=4)
    yield "SMIS_4", mis.smis(f, space, 50_000, 4, rng)
    yield "SMIS_16", mis.smis(f, space, 12_500, 16, rng)


@pytest.mark.parametrize("case", list(CASES))
def test05_estimators_unbiased_on_the_sinusoids(case):
    """CMIS_u, CMIS_b and SMIS_1/4/16 (the generic estimators of estimators.mis) agree with the
    analytic integrals, which quadrature confirms; twin: with every density 2 % too large they
    fail the same z-test on the same samples."""
    space = CASES[case]
    xs, wx = _quad_nodes()
    for name, itg in INTEGRANDS.items():
        assert np.sum(wx * itg.f(xs)) == pytest.approx(itg.integral, abs=1e-14), name
        for (est, good), (_, bad) in zip(_estimates(space, itg.f, 11),
                                         _estimates(Misnormalised(space, 1.02), itg.f, 11)):
            label = f"({case}) {name} {est}"
            assert good.n_degenerate == 0, label
            z = (good.mean - itg.integral) / good.stderr
            assert abs(z) < Z, f"{label}: mean {good.mean} vs I = {itg.integral} (z = {z:.2f})"
            z = (bad.mean - itg.integral) / bad.stderr
            assert abs(z) >= Z, f"{label}: 2 % misnormalised density not detected (z = {z:.2f})"


# ----------------------------------------------------------------------------------------------
# The study
# ----------------------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def small_study():
    return fig2.simulate(4000, seed=3)


def test06_every_point_is_unbiased(small_study):
    df = small_study
    assert set(df.estimator) == set(fig2.ESTIMATORS)
    assert np.all(np.isfinite(df[["variance", "variance_se", "mean", "mean_se"]].to_numpy()))
    z = (df["mean"] - df["integral"]) / df["mean_se"]
    assert np.all(np.abs(z) < Z), df.loc[np.abs(z) >= Z]
    # twin: a 2 % error in every mean is seen at this budget
    z_bad = (1.02 * df["mean"] - df["integral"]) / df["mean_se"]
    assert np.all(np.abs(z_bad[df.budget == 64]) >= Z)
    # every estimator appears only at budgets N with n | N, with >= realisations·N_max/N points
    for _, r in df.iterrows():
        n = 1 if pd.isna(r.n) else int(r.n)
        assert r.budget % n == 0
        assert r.realisations == 4000 * 64 // r.budget
        assert r.pdf_evals == r.pdf_evals_per_sample * r.budget


def test06b_variances_match_the_analytic_values(small_study):
    """Measured Var of CMIS_u, SMIS_1 and CMIS_b at every budget against quadrature (z-test);
    twin at N = 1 with 3·10⁶ realisations: the same test passes there and rejects analytic values
    2 % off (the heavy tails of f²/p in (b) need that many)."""
    df = small_study.dropna(subset=["variance_analytic"])
    assert set(df.estimator) == {"CMIS_u", "SMIS_1", "CMIS_b"} and len(df) == 2 * 4 * 3 * 7
    z = (df.variance - df.variance_analytic) / df.variance_se
    assert np.all(np.abs(z) < Z), df.loc[np.abs(z) >= Z]
    n1 = fig2.simulate(3_000_000, seed=4, budgets=(1,), workers=1).dropna(subset=["variance_analytic"])
    assert len(n1) == 2 * 4 * 3
    assert np.all(np.abs((n1.variance - n1.variance_analytic) / n1.variance_se) < Z)
    z_bad = (n1.variance - 1.02 * n1.variance_analytic) / n1.variance_se
    assert np.all(np.abs(z_bad) >= Z), n1.assign(z_bad=z_bad)[["case", "estimator", "z_bad"]]
    # the n → ∞ limit of SMIS_n lies below CMIS_b, which lies below SMIS_1
    lim = fig2.analytic_variances(CASES["e"], INTEGRANDS["linear"])
    assert lim["SMIS_inf"] < lim["CMIS_b"] < lim["SMIS_1"]


def test07_case_structure(small_study):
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


def test08_case_e_smis_falls_with_n_towards_cmis_b():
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


def test09_run_fig2_writes_its_outputs(tmp_path):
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
    assert "sinusoid densities" in md and "## Ratio to CMIS_b at N = 64" in md
    assert "## Panel (f): case (e)" in md and "0.83 sin(4πt) sin(4πx)" in md
    assert "## Against the paper's figure" in md and "| (e) | SMIS_2 | 0.185 |" in md
    top = df[(df.budget == 64) & (df.case == "e") & (df.integrand == "oscillating")]
    ratio = (top.set_index("estimator").variance / top[top.estimator == "CMIS_b"].variance.iloc[0])
    panel_f = md.split("## Panel (f)")[1].split("##")[0]
    assert f" | {ratio['CMIS_u']:.4f} |" in panel_f and "| SMIS_∞ (analytic limit) |" in panel_f
    # the triangle-wave variant goes to its own files
    fig2.run_fig2(out, realisations=200, seed=1, workers=1, variant="triangle")
    assert "tri_2(t) tri_2(x)" in (out / "fig2_triangle.md").read_text()
    assert (out / "fig2_triangle_grid.png").stat().st_size > 0
    assert "sinusoid densities" in (out / "fig2.md").read_text()


def test10_results_do_not_depend_on_workers(monkeypatch):
    monkeypatch.setattr(fig2, "_CHUNK_SAMPLES", 16 * 16)   # 19 chunks -> several jobs
    a = fig2.simulate(300, seed=5, budgets=(4, 16), cases=["d"], workers=1)
    b = fig2.simulate(300, seed=5, budgets=(4, 16), cases=["d"], workers=2)
    pd.testing.assert_frame_equal(a, b)


def test11_bad_arguments_raise():
    with pytest.raises(ValueError, match=r"each budget must divide the next"):
        fig2.simulate(10, budgets=(4, 6))
    with pytest.raises(ValueError, match=r"budgets must be increasing positive integers"):
        fig2.simulate(10, budgets=(8, 4))
    with pytest.raises(ValueError, match=r"unknown case 'f'; valid: \['b', 'c', 'd', 'e'\]"):
        fig2.simulate(10, cases=["f"])
    with pytest.raises(ValueError, match="need at least 2 realisations"):
        fig2.simulate(1)
    with pytest.raises(ValueError, match=r"unknown variant 'square'; valid: \['sinusoid', 'triangle'\]"):
        fig2.simulate(10, variant="square")
    with pytest.raises(ValueError, match="CosineBump: need 0 <= amp < 1"):
        fd.CosineBump(2, 0.0, 1.0)
