"""Chi-square goodness-of-fit test of a direction sampler against its claimed density.

In the spirit of Mitsuba's ``mitsuba/python/chi2.py`` (``ChiSquareTest`` with a
``SphericalDomain``): draw ``n`` directions with ``sample_func``, histogram them on a
``res_theta × res_phi`` grid over (θ, φ) ∈ [0, π] × [−π, π), integrate ``pdf_func`` over every cell
(tensor Gauss-Legendre quadrature of ``pdf(ω) sin θ``), pool cells with small expected counts,
and compare with Pearson's statistic. Samples the sampler declares invalid (a failed sample or a
delta lobe: ``pdf_func`` only covers the non-delta part) fall into one extra "no sample" cell
whose expected count is ``n (1 − ∫ pdf)``, so the test also checks the total mass of the pdf.

The significance is Šidák-corrected over ``test_count`` tests: each test is run at
``1 − (1 − significance)^(1/test_count)``, so that with ``test_count`` true null hypotheses the
chance of any false alarm is ``significance``.

The suite's one chi-square module: :func:`pearson_test` (pooled Pearson statistic, Šidák level)
is the core; :func:`chi2_test` (directions on the sphere), :func:`chi2_1d` (1-D samples against a
CDF) and :func:`uniform_p` (counts that should be equal) are its domains.

Usage::

    passed, p_value, details = chi2_test(lambda u: bsdf.sample(wi, u[:, 0], u[:, 1:]).wo ...,
                                         lambda wo: bsdf.pdf(wi, wo), n=200_000, seed=1)
    passed, p_value = chi2_1d(lam, pdf.cdf, np.linspace(360, 830, 236), test_count=4)
"""
from __future__ import annotations

import numpy as np
from scipy import stats

__all__ = ["chi2_test", "chi2_1d", "uniform_p", "pearson_test"]


def chi2_test(sample_func, pdf_func, *, n: int = 200_000, res_theta: int = 40, res_phi: int = 80,
              significance: float = 0.01, test_count: int = 1, seed: int = 0, sample_dim: int = 3,
              quad_order: int = 8, min_expected: float = 5.0):
    """Pearson chi-square test of ``sample_func`` against ``pdf_func`` over the unit sphere.

    Parameters
    ----------
    sample_func : callable
        ``sample_func(u)`` with ``u`` ``(n, sample_dim)`` uniforms returns the sampled directions
        ``(n, 3)``, or a pair ``(directions, valid)`` with ``valid`` ``(n,)`` bool. Rows that are
        not valid, or not finite, count as "no sample".
    pdf_func : callable
        ``pdf_func(w)`` with ``w`` ``(m, 3)`` unit directions returns their solid-angle density
        ``(m,)`` under ``sample_func`` (the valid samples only).
    n : int
        Number of samples.
    res_theta, res_phi : int
        Histogram resolution in θ ∈ [0, π] and φ ∈ [−π, π). ``res_theta`` should be even so that
        the horizon (θ = π/2), where one-sided densities drop to 0, is a cell edge.
    significance : float
        Family-wise false-alarm rate over ``test_count`` tests.
    test_count : int
        Number of tests in the family (Šidák correction).
    seed : int
        Seed of the uniforms (``numpy.random.default_rng(seed)``).
    sample_dim : int
        Number of uniforms per sample.
    quad_order : int
        Gauss-Legendre nodes per cell and dimension for integrating the pdf; cells where halving
        the order changes the result by more than 1 % of their Poisson standard deviation are
        refined (order doubled, up to 8x).
    min_expected : float
        Cells with a smaller expected count are pooled into one cell.

    Returns
    -------
    passed : bool
        ``p_value ≥`` the Šidák-corrected per-test significance.
    p_value : float
        Upper-tail probability of the statistic (0 if a sample fell where the pdf is 0).
    details : dict
        ``statistic``, ``dof``, ``alpha`` (per-test level), ``observed`` and ``expected``
        ``(res_theta, res_phi)`` histograms, ``observed_none``/``expected_none`` (the "no sample"
        cell), ``pdf_integral``, and ``reason`` (a one-line explanation).
    """
    if n <= 0 or res_theta <= 0 or res_phi <= 0:
        raise ValueError("chi2_test: n, res_theta and res_phi must be positive")
    if not 0.0 < significance < 1.0:
        raise ValueError(f"chi2_test: significance must be in (0, 1), got {significance}")
    if test_count < 1:
        raise ValueError(f"chi2_test: test_count must be >= 1, got {test_count}")
    from harness.stats import sidak_level
    alpha = sidak_level(significance, test_count)

    # ----- Histogram of the samples -----
    rng = np.random.default_rng(seed)
    u = rng.random((n, sample_dim))
    out = sample_func(u)
    if isinstance(out, tuple):
        w, valid = out
        valid = np.asarray(valid, dtype=bool).copy()
    else:
        w, valid = out, np.ones(n, dtype=bool)
    w = np.asarray(w, dtype=np.float64)
    valid &= np.all(np.isfinite(w), axis=1) & (np.einsum("ij,ij->i", w, w) > 0.0)
    wv = w[valid] / np.linalg.norm(w[valid], axis=1)[:, None]
    theta = np.arccos(np.clip(wv[:, 2], -1.0, 1.0))
    phi = np.arctan2(wv[:, 1], wv[:, 0])
    it = np.minimum((theta / np.pi * res_theta).astype(np.int64), res_theta - 1)
    ip = np.minimum(((phi + np.pi) / (2.0 * np.pi) * res_phi).astype(np.int64), res_phi - 1)
    observed = np.bincount(it * res_phi + ip, minlength=res_theta * res_phi).reshape(res_theta, res_phi)
    observed_none = int(n - valid.sum())

    # ----- Expected counts: ∫ pdf(ω) sin θ dθ dφ per cell -----
    it_all, ip_all = (a.ravel() for a in np.meshgrid(np.arange(res_theta), np.arange(res_phi), indexing="ij"))
    dt, dp = np.pi / res_theta, 2.0 * np.pi / res_phi

    def integrate(cells, q):
        return n * _cell_integrals(pdf_func, it_all[cells], ip_all[cells], dt, dp, q)

    # Adaptive Gauss-Legendre: cells whose estimate moves by more than 1 % of its Poisson standard
    # deviation when the order is halved are re-integrated at doubled order (up to 8x).
    cells = np.arange(res_theta * res_phi)
    expected = integrate(cells, quad_order)
    coarse = integrate(cells, max(quad_order // 2, 2))
    q = quad_order
    unsettled = np.abs(expected - coarse) > 0.01 * np.sqrt(np.maximum(expected, 1.0))
    while unsettled.any() and q < 8 * quad_order:
        q *= 2
        idx = cells[unsettled]
        finer = integrate(idx, q)
        settled = np.abs(finer - expected[idx]) <= 0.01 * np.sqrt(np.maximum(finer, 1.0))
        expected[idx] = finer
        unsettled[idx[settled]] = False
    expected = expected.reshape(res_theta, res_phi)
    pdf_integral = float(expected.sum() / n)
    expected_none = max(n * (1.0 - pdf_integral), 0.0)

    details = dict(observed=observed, expected=expected, observed_none=observed_none,
                   expected_none=expected_none, pdf_integral=pdf_integral, alpha=alpha)

    obs = np.append(observed.ravel(), observed_none).astype(np.float64)
    exp = np.append(expected.ravel(), expected_none)
    passed, p_value, stat = pearson_test(obs, exp, significance=significance,
                                         test_count=test_count, min_expected=min_expected)
    details.update(stat)
    if np.isfinite(stat["statistic"]) and stat["dof"] >= 1:
        details["reason"] += (f"; pdf integral {pdf_integral:.5f}, no-sample cell "
                              f"{observed_none} observed vs {expected_none:.1f} expected")
    return passed, p_value, details


def pearson_test(observed, expected, *, significance: float = 0.01, test_count: int = 1,
                 min_expected: float = 5.0):
    """Pearson chi-square of counts ``observed`` against ``expected`` (same shape, any).

    Cells with ``expected < min_expected`` are pooled into one cell (folded into the smallest
    cell when the pool itself is too small). A count where ``expected == 0`` fails outright.
    Returns ``(passed, p_value, details)``: ``passed`` is ``p_value >=`` the Šidák level of
    ``significance`` over ``test_count`` tests; ``details`` has ``statistic``, ``dof``,
    ``alpha`` (per-test level) and ``reason`` (one line)."""
    from harness.stats import sidak_level
    alpha = sidak_level(significance, test_count)
    obs = np.asarray(observed, np.float64).ravel()
    exp = np.asarray(expected, np.float64).ravel()
    impossible = (exp == 0.0) & (obs > 0)
    if impossible.any():
        return False, 0.0, dict(statistic=np.inf, dof=0, alpha=alpha, reason=(
            f"{int(obs[impossible].sum())} samples fell in cells where the pdf is 0"))
    sparse = exp < min_expected
    obs_c, exp_c = obs[~sparse], exp[~sparse]
    if sparse.any():
        pooled_o, pooled_e = obs[sparse].sum(), exp[sparse].sum()
        if pooled_e >= min_expected:
            obs_c, exp_c = np.append(obs_c, pooled_o), np.append(exp_c, pooled_e)
        elif exp_c.size:                                # fold a tiny pool into the smallest cell
            j = np.argmin(exp_c)
            obs_c, exp_c = obs_c.copy(), exp_c.copy()
            obs_c[j] += pooled_o
            exp_c[j] += pooled_e
    dof = exp_c.size - 1
    if dof < 1:
        return False, 0.0, dict(statistic=0.0, dof=dof, alpha=alpha,
                                reason="too few cells for a chi-square test")
    statistic = float(np.sum((obs_c - exp_c) ** 2 / exp_c))
    p_value = float(stats.chi2.sf(statistic, dof))
    passed = p_value >= alpha
    return passed, p_value, dict(statistic=statistic, dof=dof, alpha=alpha, reason=(
        f"chi2 = {statistic:.1f} with {dof} dof, p = {p_value:.3g} "
        f"{'>=' if passed else '<'} {alpha:.3g}"))


def chi2_1d(samples, cdf, edges, *, significance: float = 0.01, test_count: int = 1,
            min_expected: float = 5.0):
    """Pearson chi-square of 1-D ``samples`` against the distribution with CDF ``cdf``,
    histogrammed on ``edges`` (mass outside them is one more cell); ``(passed, p_value)``."""
    samples = np.asarray(samples, np.float64).ravel()
    edges = np.asarray(edges, np.float64)
    n = samples.size
    inside = np.histogram(samples, bins=edges)[0].astype(np.float64)
    exp_inside = n * np.diff(cdf(edges))
    obs = np.append(inside, n - inside.sum())
    exp = np.append(exp_inside, max(n - exp_inside.sum(), 0.0))
    passed, p, _ = pearson_test(obs, exp, significance=significance, test_count=test_count,
                                min_expected=min_expected)
    return passed, p


def uniform_p(counts) -> float:
    """p-value of Pearson's test that every cell of ``counts`` has the same expectation."""
    counts = np.asarray(counts, np.float64).ravel()
    expected = np.full(counts.shape, counts.sum() / counts.size)
    return pearson_test(counts, expected, min_expected=0.0)[1]


def _cell_integrals(pdf_func, it, ip, dt, dp, q):
    """``∫∫ pdf(ω(θ, φ)) sin θ dθ dφ`` over cells ``(it, ip)`` with a ``q × q`` Gauss-Legendre rule."""
    x, wq = np.polynomial.legendre.leggauss(q)
    T = ((it[:, None] + 0.5 * (x[None, :] + 1.0)) * dt)[:, :, None]             # (k, q, 1)
    P = ((ip[:, None] + 0.5 * (x[None, :] + 1.0)) * dp - np.pi)[:, None, :]     # (k, 1, q)
    st = np.sin(T)
    dirs = np.stack(np.broadcast_arrays(st * np.cos(P), st * np.sin(P), np.cos(T)), axis=-1)
    pdf = np.asarray(pdf_func(dirs.reshape(-1, 3)), dtype=np.float64).reshape(dirs.shape[:-1])
    if np.any(~np.isfinite(pdf)) or np.any(pdf < 0):
        raise ValueError("chi2_test: pdf_func returned negative or non-finite densities")
    weights = (wq[:, None] * wq[None, :]) * (0.25 * dt * dp)
    return np.einsum("kab,ab->k", pdf * st, weights)
