"""The generic DMIS / CMIS / SMIS core (estimators.mis).

Statistical checks use fixed seeds. Unbiasedness is a two-sided z-test ``|mean - I| < Z·SE`` with
``Z = 4.5`` (false-failure rate 6.8e-6 per check; about 60 checks in this file, so < 5e-4 for the
whole file if the seeds were redrawn). Variance comparisons use the standard error of the sample
variance from the fourth central moment, with the same ``Z``.
"""
import math

import numpy as np
import pytest

from estimators import mis
# The triangle-wave spaces: piecewise polynomial, so quadrature marginals are exact (test04).
from harness.fig2 import TRIANGLE_CASES as CASES, TRIANGLE_INTEGRANDS as INTEGRANDS

Z = 4.5


def var_and_se(values):
    """Sample variance and its standard error (from the fourth central moment)."""
    v = np.asarray(values, dtype=np.float64)
    n = v.size
    d = v - v.mean()
    m2 = np.mean(d ** 2)
    m4 = np.mean(d ** 4)
    return m2 * n / (n - 1), math.sqrt(max(m4 - m2 * m2 * (n - 3) / (n - 1), 0.0) / n)


def assert_unbiased(est: mis.Estimate, integral, label=""):
    assert np.all(np.isfinite(est.values)), f"{label}: non-finite values"
    z = (est.mean - integral) / est.stderr
    assert abs(z) < Z, f"{label}: mean {est.mean} vs I = {integral} (z = {z:.2f})"


def assert_less(a_values, b_values, label=""):
    """Var(a) < Var(b), significantly."""
    va, sa = var_and_se(a_values)
    vb, sb = var_and_se(b_values)
    z = (vb - va) / math.hypot(sa, sb)
    assert z > Z, f"{label}: Var {va:.5g} ± {sa:.2g} not below {vb:.5g} ± {sb:.2g} (z = {z:.2f})"


# ----------------------------------------------------------------------------------------------
# Discrete techniques on [0, 1] and integrands with known integrals
# ----------------------------------------------------------------------------------------------

UNIFORM = mis.Technique(warp=lambda u: u, pdf=lambda x: np.where((x >= 0) & (x <= 1), 1.0, 0.0))
RAMP = mis.Technique(warp=lambda u: np.sqrt(u), pdf=lambda x: np.where((x >= 0) & (x <= 1), 2 * x, 0.0))
CUBIC = mis.Technique(warp=lambda u: 1 - np.cbrt(1 - u),
                      pdf=lambda x: np.where((x >= 0) & (x <= 1), 3 * (1 - x) ** 2, 0.0))
LEFT = mis.Technique(warp=lambda u: 0.6 * u, pdf=lambda x: np.where((x >= 0) & (x <= 0.6), 1 / 0.6, 0.0))
RIGHT = mis.Technique(warp=lambda u: 0.4 + 0.6 * u,
                      pdf=lambda x: np.where((x >= 0.4) & (x <= 1), 1 / 0.6, 0.0))

DMIS_PAIRS = {
    "x^2 | uniform+ramp": (lambda x: x * x, 1 / 3, [UNIFORM, RAMP]),
    "exp | ramp+cubic": (np.exp, math.e - 1, [RAMP, CUBIC]),
    "bump | all three": (lambda x: np.sin(np.pi * x) ** 2, 0.5, [UNIFORM, RAMP, CUBIC]),
}


@pytest.mark.parametrize("heuristic", mis.HEURISTICS)
@pytest.mark.parametrize("pair", DMIS_PAIRS)
def test01_dmis_unbiased(pair, heuristic):
    f, I, techs = DMIS_PAIRS[pair]
    rng = np.random.default_rng(101)
    probs = np.linspace(1, 2, len(techs))
    one = mis.dmis_one_sample(f, techs, 50_000, 4, rng, probs=probs / probs.sum(),
                              heuristic=heuristic)
    assert_unbiased(one, I, f"one-sample {pair} {heuristic}")
    multi = mis.dmis_multi_sample(f, techs, 50_000, np.arange(1, len(techs) + 1), rng,
                                  heuristic=heuristic)
    assert_unbiased(multi, I, f"multi-sample {pair} {heuristic}")
    assert one.n_degenerate == 0 and multi.n_degenerate == 0


def test02_dmis_balance_beats_uniform_weights():
    # f = x², techniques p = 2x and p = 1 with P = 1/2: uniform weights give f/p_t
    # (x/2 or x²), the balance heuristic f / (x + 1/2); Var per sample 0.05139 (uniform weights,
    # 1/16 + 1/10 - 1/9) vs 0.04089 (balance, ∫ x⁴/(x + 1/2) dx - 1/9).
    f = lambda x: x * x
    b = mis.dmis_one_sample(f, [RAMP, UNIFORM], 100_000, 1, np.random.default_rng(1))
    u = mis.dmis_one_sample(f, [RAMP, UNIFORM], 100_000, 1, np.random.default_rng(2),
                            heuristic="uniform")
    assert_less(b.values, u.values, "balance vs uniform weights")
    # the power heuristic is also better than uniform weights here
    p = mis.dmis_one_sample(f, [RAMP, UNIFORM], 100_000, 1, np.random.default_rng(3),
                            heuristic="power")
    assert_less(p.values, u.values, "power vs uniform weights")


# ----------------------------------------------------------------------------------------------
# Continuous technique spaces
# ----------------------------------------------------------------------------------------------

CMIS_PAIRS = [("d", "linear"), ("e", "oscillating"), ("b", "oscillating"), ("c", "linear")]


def _continuous_estimators(space, f, rng):
    yield "CMIS_u", mis.cmis_u(f, space, 40_000, 4, rng)
    yield "CMIS_b", mis.cmis_b(f, space, 40_000, 4, rng)
    yield "CMIS_b quadrature", mis.cmis_b(f, space, 10_000, 4, rng, marginal="quadrature",
                                          order=3, panels=1)
    yield "SMIS_4 iid", mis.smis(f, space, 40_000, 4, rng)
    yield "SMIS_4 stratified", mis.smis(f, space, 40_000, 4, rng, stratified=True)
    yield "SMIS_3x2 iid", mis.smis(f, space, 20_000, 3, rng, groups=2)
    yield "SMIS one-sample n=8", mis.smis_one_sample(f, space, 40_000, 8, rng, n_samples=4)


@pytest.mark.parametrize("case,integrand", CMIS_PAIRS)
def test03_continuous_estimators_unbiased(case, integrand):
    space, itg = CASES[case], INTEGRANDS[integrand]
    rng = np.random.default_rng(202)
    for name, est in _continuous_estimators(space, itg.f, rng):
        assert_unbiased(est, itg.integral, f"{name} on ({case}, {integrand})")
        assert est.n_degenerate == 0, name


def test04_quadrature_marginal_is_exact_for_piecewise_polynomials():
    x = np.linspace(0, 1, 101)
    for case, space in CASES.items():
        px, nodes = mis.gauss_legendre_marginal(space, x, order=3, panels=1)
        np.testing.assert_allclose(px, space.pdf_x(x), rtol=0, atol=1e-13, err_msg=case)
        assert nodes == 3 * (len(space.t_breakpoints) + 1)


def test05_smis_weights_sum_to_one_over_drawn_techniques():
    rng = np.random.default_rng(3)
    for case in ("d", "e"):
        space = CASES[case]
        t = space.sample_techniques(1000, 8, rng, stratified=(case == "e"))
        x_any = rng.random((1000, 5))          # any point, drawn or not
        P = space.pdf_x_given_t(x_any[..., :, None], t[..., None, :])
        w = mis.balance_heuristic(P, axis=-1)  # ẇ(t_j, x) for every drawn t_j
        np.testing.assert_allclose(w.sum(axis=-1), 1.0, rtol=0, atol=1e-14)
        x = space.sample_x(t, rng)
        M = space.pdf_x_given_t(x[..., :, None], t[..., None, :])
        ws = mis.smis_weights(M)
        np.testing.assert_allclose(ws, np.diagonal(M, axis1=-2, axis2=-1) / M.sum(-1), rtol=1e-14)
        np.testing.assert_allclose(mis.balance_heuristic(M, axis=-2).sum(axis=-2), 1.0, atol=1e-14)


def test06_low_rank_denominators_match_the_matrix():
    rng = np.random.default_rng(4)
    for case, space in CASES.items():
        t = space.sample_techniques(50, 16, rng)
        x = space.sample_x(t, rng)
        fast = space.smis_denominators(x, t)[0]
        slow = mis.TechniqueSpace.smis_denominators(space, x, t)[0]
        np.testing.assert_allclose(fast, slow, rtol=1e-13, err_msg=case)
        nested = space.smis_denominators_nested(x, t, [1, 2, 4, 8, 16])
        for n, D in nested.items():
            ref = mis.TechniqueSpace.smis_denominators(
                space, x.reshape(50, -1, n), t.reshape(50, -1, n))[0]
            np.testing.assert_allclose(D, ref, rtol=1e-13, err_msg=f"{case} n={n}")


def test07_smis1_has_the_variance_of_cmis_u_when_p_t_is_uniform():
    # case (e): p(t) = 1, so SMIS_1 = f/p(x|t) = CMIS_u in distribution; independent streams.
    space, f = CASES["e"], INTEGRANDS["oscillating"].f
    s1 = mis.smis(f, space, 200_000, 1, np.random.default_rng(5))
    cu = mis.cmis_u(f, space, 200_000, 1, np.random.default_rng(6))
    v1, se1 = var_and_se(s1.values)
    vu, seu = var_and_se(cu.values)
    z = (v1 - vu) / math.hypot(se1, seu)
    assert abs(z) < Z, f"SMIS_1 {v1:.5g} ± {se1:.2g} vs CMIS_u {vu:.5g} ± {seu:.2g}"
    # and the same check does see a difference where p(t) is not uniform (case (c))
    s1c = mis.smis(f, CASES["c"], 50_000, 1, np.random.default_rng(7))
    cuc = mis.cmis_u(f, CASES["c"], 50_000, 1, np.random.default_rng(8))
    assert_less(s1c.values, cuc.values, "case (c): SMIS_1 below CMIS_u")


def assert_less_paired(a, b, label=""):
    """Var(a) < Var(b) for realisations a, b computed from the same random numbers: the SE of the
    difference comes from the per-realisation differences of squared deviations."""
    da, db = (a - a.mean()) ** 2, (b - b.mean()) ** 2
    diff = db - da
    z = diff.mean() / (diff.std(ddof=1) / math.sqrt(diff.size))
    assert z > Z, f"{label}: Var {da.mean():.5g} not below {db.mean():.5g} (paired z = {z:.2f})"
    return z


@pytest.mark.parametrize("case,integrand", [("d", "linear"), ("d", "oscillating"),
                                            ("e", "linear"), ("e", "oscillating")])
def test08_cmis_b_has_the_lowest_variance(case, integrand):
    """CMIS_b (provably optimal among CMIS weightings, App. A) beats CMIS_u and SMIS_1, 2, 4 at the
    same budget N = 4, all computed from the same technique-sample pairs (paired test).

    SMIS_n for large n can dip slightly *below* CMIS_b: it is not a CMIS estimator, and its
    empirical denominator removes the technique-selection variance ``Var_t E[f/p | t] / N`` that
    CMIS_b keeps (see harness/fig2.py and results/fig2/fig2.md)."""
    space, f = CASES[case], INTEGRANDS[integrand].f
    R, N = 200_000, 4
    rng = np.random.default_rng(10)
    t = space.sample_techniques(R, N, rng)            # i.i.d. pairs (t, x) ~ p(t, x)
    x = space.sample_x(t, rng)
    fx = f(x)
    b = (fx / space.pdf_x(x)).mean(axis=1)
    others = {
        "CMIS_u": (fx / (space.pdf_t(t) * space.pdf_x_given_t(x, t))).mean(axis=1),
        "SMIS_1": mis.smis_from_samples(fx[..., None], x[..., None], t[..., None], space)[0].mean(1),
        "SMIS_2": mis.smis_from_samples(fx.reshape(R, 2, 2), x.reshape(R, 2, 2),
                                        t.reshape(R, 2, 2), space)[0].mean(1),
        "SMIS_4": mis.smis_from_samples(fx, x, t, space)[0],
    }
    for name, v in others.items():
        if case == "e" and name == "CMIS_u":
            continue  # p(t) = 1 in (e): CMIS_u is SMIS_1 exactly, checked once below
        assert_less_paired(b, v, f"CMIS_b vs {name} on ({case}, {integrand})")
    if case == "e":
        np.testing.assert_allclose(others["CMIS_u"], others["SMIS_1"], rtol=1e-12)


# ----------------------------------------------------------------------------------------------
# Stiff cases
# ----------------------------------------------------------------------------------------------

H = 1e-6   # width of the near-delta densities


class NarrowSpace(mis.TechniqueSpace):
    """t uniform on [h/2, 1-h/2]; p(x|t) = 1/2 + 1/2 box_h(x - t) (a spike of width h = 1e-6 over
    a defensive uniform); analytic marginal."""

    has_analytic_marginal = True
    t_domain = (H / 2, 1 - H / 2)

    def warp_t(self, u):
        return H / 2 + (1 - H) * np.asarray(u)

    def pdf_t(self, t):
        t = np.asarray(t)
        return np.where((t >= H / 2) & (t <= 1 - H / 2), 1 / (1 - H), 0.0)

    def warp_x(self, t, u):
        u = np.asarray(u)
        spike = u < 0.5
        return np.where(spike, t + H * (2 * u - 0.5), 2 * u - 1)

    def pdf_x_given_t(self, x, t):
        x, t = np.asarray(x), np.asarray(t)
        box = np.where(np.abs(x - t) <= H / 2, 1 / H, 0.0)
        return np.where((x >= 0) & (x <= 1), 0.5 + 0.5 * box, 0.0)

    def pdf_x(self, x):
        x = np.asarray(x)
        lo = np.maximum(x - H / 2, H / 2)
        hi = np.minimum(x + H / 2, 1 - H / 2)
        cover = np.maximum(hi - lo, 0.0) / (H * (1 - H))
        return np.where((x >= 0) & (x <= 1), 0.5 + 0.5 * cover, 0.0)


def test09_near_delta_pdfs():
    # DMIS: a spike technique of width 1e-6 plus a uniform one; f has a matching spike of mass 1
    c = 0.3
    SPIKE = mis.Technique(warp=lambda u: c + H * (u - 0.5),
                          pdf=lambda x: np.where(np.abs(x - c) <= H / 2, 1 / H, 0.0))
    f = lambda x: x + np.where(np.abs(x - c) <= H / 2, 1 / H, 0.0)
    for heuristic in ("balance", "power"):
        est = mis.dmis_one_sample(f, [SPIKE, UNIFORM], 50_000, 2, np.random.default_rng(20),
                                  heuristic=heuristic)
        assert_unbiased(est, 1.5, f"near-delta DMIS {heuristic}")
    # continuous: conditionals with a spike of width 1e-6 moving with t
    space, f2 = NarrowSpace(), (lambda x: x)
    rng = np.random.default_rng(21)
    for name, est in [("CMIS_u", mis.cmis_u(f2, space, 50_000, 2, rng)),
                      ("CMIS_b", mis.cmis_b(f2, space, 50_000, 2, rng)),
                      ("SMIS_4", mis.smis(f2, space, 50_000, 4, rng)),
                      ("SMIS_4 stratified", mis.smis(f2, space, 50_000, 4, rng, stratified=True)),
                      ("SMIS one-sample", mis.smis_one_sample(f2, space, 50_000, 4, rng))]:
        assert_unbiased(est, 0.5, f"near-delta {name}")


class HalvesSpace(mis.TechniqueSpace):
    """p(t) = 1; p(x|t) = 2 on [0, 1/2) for t < 1/2 and on [1/2, 1] for t >= 1/2, else 0: every
    technique has a zero-pdf half that the other half of 𝒯 covers."""

    has_analytic_marginal = True

    def warp_t(self, u):
        return np.asarray(u, dtype=np.float64)

    def pdf_t(self, t):
        return np.ones(np.shape(t))

    def warp_x(self, t, u):
        return np.where(np.asarray(t) < 0.5, 0.5 * np.asarray(u), 0.5 + 0.5 * np.asarray(u))

    def pdf_x_given_t(self, x, t):
        x, t = np.asarray(x), np.asarray(t)
        left = x < 0.5
        return np.where((x >= 0) & (x <= 1) & (left == (t < 0.5)), 2.0, 0.0)

    def pdf_x(self, x):
        x = np.asarray(x)
        return np.where((x >= 0) & (x <= 1), 1.0, 0.0)


def test10_zero_pdf_regions_covered_by_other_techniques():
    f, I = (lambda x: np.exp(x)), math.e - 1
    for heuristic in ("balance", "power"):
        est = mis.dmis_one_sample(f, [LEFT, RIGHT], 50_000, 2, np.random.default_rng(30),
                                  heuristic=heuristic)
        assert_unbiased(est, I, f"LEFT/RIGHT one-sample {heuristic}")
        est = mis.dmis_multi_sample(f, [LEFT, RIGHT], 50_000, [1, 2], np.random.default_rng(31),
                                    heuristic=heuristic)
        assert_unbiased(est, I, f"LEFT/RIGHT multi-sample {heuristic}")
    space, rng = HalvesSpace(), np.random.default_rng(32)
    # stratified pairs (t, t + 1/2) always cover both halves: unbiased
    assert_unbiased(mis.smis(f, space, 50_000, 2, rng, stratified=True), I, "SMIS_2 stratified")
    assert_unbiased(mis.smis_one_sample(f, space, 50_000, 2, rng), I, "SMIS one-sample n=2")
    assert_unbiased(mis.smis(f, space, 50_000, 8, rng, stratified=True), I, "SMIS_8 stratified")
    assert_unbiased(mis.cmis_b(f, space, 50_000, 2, rng), I, "CMIS_b")


def test11_technique_set_that_misses_the_support_is_biased():
    """Documents the coverage condition of App. B. In :class:`HalvesSpace` two i.i.d. techniques
    both fall in the same half of 𝒯 with probability 1/2, and then the other half of [0, 1] is
    never sampled: E[SMIS_2] = I/2 + I_L/4 + I_R/4 = 3I/4, not I. CMIS_u violates C2 (eq. 8b)
    here too: w = 1 on the zero-pdf half, E[CMIS_u] = I/2."""
    f, I = (lambda x: np.exp(x)), math.e - 1
    space = HalvesSpace()
    est = mis.smis(f, space, 100_000, 2, np.random.default_rng(40))
    assert_unbiased(est, 0.75 * I, "SMIS_2 iid has mean 3I/4")
    assert abs(est.mean - I) / est.stderr > 50, "the bias is plain"
    cu = mis.cmis_u(f, space, 100_000, 1, np.random.default_rng(41))
    assert_unbiased(cu, 0.5 * I, "CMIS_u has mean I/2")


def test12_pdfs_from_1em200_to_1e200():
    rng = np.random.default_rng(50)
    P = 10.0 ** rng.uniform(-200, 200, size=(2000, 6, 6))
    P[0, 2, :] = 0.0                                    # an all-zero row
    with np.errstate(over="raise", invalid="raise", divide="raise"):   # underflow is expected
        wb = mis.balance_heuristic(P, axis=-1)
        wp = mis.power_heuristic(P, axis=-1, beta=2.0)
        ws = mis.smis_weights(P)
        est, deg = mis.smis_group_estimate(np.ones(P.shape[:-1]), P)
    logP = np.log(np.where(P > 0, P, 1.0)) + np.where(P > 0, 0.0, -np.inf)
    for w, wl in [(wb, mis.balance_heuristic(logP, axis=-1, log=True)),
                  (wp, mis.power_heuristic(logP, axis=-1, beta=2.0, log=True))]:
        assert np.all(np.isfinite(w))
        np.testing.assert_allclose(w, wl, rtol=1e-12, atol=1e-300)
        sums = w.sum(-1)
        np.testing.assert_allclose(np.delete(sums.ravel(), 2), 1.0, atol=1e-14)
        assert sums[0, 2] == 0.0
    assert np.all(np.isfinite(ws)) and np.all((ws >= 0) & (ws <= 1))
    assert deg == 1 and np.all(np.isfinite(est))
    # against an exact log-space evaluation: Σ_i exp(-logsumexp_j log p_ij)
    mx = logP.max(-1, keepdims=True)
    mx = np.where(np.isfinite(mx), mx, 0.0)
    with np.errstate(divide="ignore"):                  # log 0 = -inf for the all-zero row
        lse = np.log(np.sum(np.exp(logP - mx), -1)) + mx[..., 0]
    expect = np.where(np.isfinite(lse), np.exp(-lse), 0.0).sum(-1)
    np.testing.assert_allclose(est, expect, rtol=1e-12)
    est_log, deg_log = mis.smis_group_estimate(np.ones(P.shape[:-1]), logP, log=True)  # noqa
    np.testing.assert_allclose(est_log, expect, rtol=1e-12)
    assert deg_log == 1

    # end to end: technique A uniform on [0, 1e-200] (pdf 1e200), B exponential with scale 1e200
    # (pdf ≈ 1e-200); f = 1/2 p_A + 1/2 p_B, I = 1, and every balance/power estimate is exactly 1.
    a, b = 1e-200, 1e200
    A = mis.Technique(warp=lambda u: a * u, pdf=lambda x: np.where((x >= 0) & (x <= a), 1 / a, 0.0))
    B = mis.Technique(warp=lambda u: -b * np.log1p(-u), pdf=lambda x: np.exp(-x / b) / b)
    f = lambda x: 0.5 * A.pdf(x) + 0.5 * B.pdf(x)
    for heuristic in ("balance", "power"):
        with np.errstate(over="raise", invalid="raise", divide="raise"):
            est = mis.dmis_one_sample(f, [A, B], 1000, 8, np.random.default_rng(51),
                                      heuristic=heuristic)
        assert np.all(np.isfinite(est.values)), heuristic
        np.testing.assert_allclose(est.values, 1.0, rtol=1e-12, err_msg=heuristic)


def test13_all_zero_pdfs_contribute_zero_and_are_counted():
    dead = mis.Technique(warp=lambda u: u, pdf=lambda x: np.zeros_like(x))
    est = mis.dmis_one_sample(lambda x: np.ones_like(x), [dead], 100, 3, np.random.default_rng(60))
    assert est.n_degenerate == 300 and np.all(est.values == 0.0)
    fx = np.ones((4, 3))
    P = np.zeros((4, 3, 3))
    P[1] = 1e-320                # subnormal: underflowed, 1/(3e-320) is beyond float64 -> counted
    P[2] = 1.0
    est, deg = mis.smis_group_estimate(fx, P)
    assert deg == 9 and np.all(np.isfinite(est))
    np.testing.assert_array_equal(est, [0.0, 0.0, 1.0, 0.0])


def test14_bad_inputs_raise():
    with pytest.raises(ValueError, match=r"unknown heuristic 'max'; valid: \['balance', 'power', 'uniform'\]"):
        mis.dmis_one_sample(np.exp, [UNIFORM], 10, 1, np.random.default_rng(0), heuristic="max")
    with pytest.raises(ValueError, match="probs must be 2 non-negative numbers summing to 1"):
        mis.dmis_one_sample(np.exp, [UNIFORM, RAMP], 10, 1, np.random.default_rng(0), probs=[1, 1])
    with pytest.raises(ValueError, match=r"pdf_matrix must have shape \(..., n, n\), got \(3, 2\)"):
        mis.smis_weights(np.ones((3, 2)))
    with pytest.raises(ValueError, match="counts must be 2 positive integers"):
        mis.dmis_multi_sample(np.exp, [UNIFORM, RAMP], 10, [1, 0], np.random.default_rng(0))
    with pytest.raises(ValueError, match="unknown marginal 'exact'"):
        mis.cmis_b(np.exp, CASES["e"], 10, 1, np.random.default_rng(0), marginal="exact")
    with pytest.raises(NotImplementedError, match="HalvesSpace|NarrowSpace|has no analytic"):
        mis.TechniqueSpace.pdf_x(HalvesSpace(), np.zeros(2))
    with pytest.raises(ValueError, match="power heuristic needs beta > 0"):
        mis.power_heuristic(np.ones(3), beta=0)
