"""The suite's chi-square helpers (tests/chi2.py) on known distributions, each with a negative
twin: the same test at the same sample count rejects a 2 % error."""
import numpy as np
from scipy import stats

from chi2 import chi2_1d, chi2_test, uniform_p

#: Samples per test: enough that each twin's 2 % error is found with power ~1.
N = 4_000_000


def _linear(rng, n, slope):
    """Samples of the density ``1 + slope (x - 1/2)`` on [0, 1] (inverse CDF)."""
    u = rng.random(n)
    if slope == 0:
        return u
    a, b = slope / 2, 1 - slope / 2
    return (-b + np.sqrt(b * b + 4 * a * u)) / (2 * a)


def test01_chi2_1d_accepts_the_true_cdf_and_rejects_a_2_percent_tilt(np_rng):
    edges = np.linspace(0, 1, 65)
    ok, p = chi2_1d(_linear(np_rng, N, 0.0), lambda x: np.clip(x, 0, 1), edges)
    assert ok, p
    # Negative twin: the density tilted by ±2 % at the ends (mass moved by 0.5 % overall).
    ok, p = chi2_1d(_linear(np_rng, N, 0.04), lambda x: np.clip(x, 0, 1), edges)
    assert not ok and p < 1e-6, p


def test02_chi2_1d_counts_mass_outside_the_edges(np_rng):
    x = np_rng.standard_normal(N)
    ok, p = chi2_1d(x, stats.norm.cdf, np.linspace(-3, 3, 61))
    assert ok, p
    ok, p = chi2_1d(x * 1.02, stats.norm.cdf, np.linspace(-3, 3, 61))   # σ 2 % too wide
    assert not ok, p


def test03_uniform_p(np_rng):
    assert uniform_p(np.bincount(np_rng.integers(0, 16, N), minlength=16)) > 1e-3
    counts = np.bincount(np_rng.integers(0, 16, N), minlength=16).astype(float)
    counts[:8] *= 1.02
    assert uniform_p(counts) < 1e-6


def test04_sphere_domain_uniform_directions():
    def sample(u):
        z = 1 - 2 * u[:, 0]
        r = np.sqrt(np.maximum(0, 1 - z * z))
        phi = 2 * np.pi * u[:, 1]
        return np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=1)

    grid = dict(n=1_000_000, res_theta=10, res_phi=20, seed=3)
    ok, p, d = chi2_test(sample, lambda w: np.full(len(w), 1 / (4 * np.pi)), **grid)
    assert ok, d["reason"]
    # Negative twin: a pdf 2 % off at the poles.
    ok, p, d = chi2_test(sample, lambda w: (1 + 0.02 * w[:, 2]) / (4 * np.pi), **grid)
    assert not ok, d["reason"]
