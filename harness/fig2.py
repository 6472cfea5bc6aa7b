"""The paper's Fig. 2 variance study (§3.3; reconstruction in ``shared/paper/NOTES.md`` §3.5).

Two 1D integrands on [0, 1] (a) times four normalised joint densities ``p(t, x)`` on [0, 1]² (b–e);
for each pair, the variance of CMIS_u, SMIS_1, 2, 4, …, 64 and CMIS_b at equal total sample counts N
(SMIS_n averages N/n groups of n technique–sample pairs), measured over many independent
realisations of each estimator.

The densities
-------------
Every joint density has the form ``p(t, x) = p(t) p(x|t)`` with ``p(t) = 1 + c_t h(t)`` and
``p(x|t) = 1 + a(t) g(x)`` (``|a| ≤ 1``, ``∫ g = 0``), so the marginal is
``p(x) = 1 + A g(x)``, ``A = ∫ p(t) a(t) dt`` (exact) and ``Σ_j p(x_i|t_j) = n + g(x_i) Σ_j a(t_j)``
costs O(n) instead of n² per group — used here for speed, tested against the n×n matrix. The
paper's sinusoids are replaced by triangle waves ``tri_k`` (k periods, values in [-1, 1]) so that all
densities are piecewise linear and are sampled exactly by closed-form inverse CDFs.

* (b) ``p(t) = 1``, ``p(x|t) = 1 + 0.9 tri_3(x)``: structure in x only; all estimators coincide.
* (c) ``p(t) = 1 + 0.9 tri_3(t)``, ``p(x|t) = 1``: only CMIS_u differs (worse).
* (d) ``p(t) = 1 + 0.9 tri_3(t)``, ``p(x|t) = 1 + t (2x - 1)``: conditionals from uniform (t=0) to
  linear (t=1); CMIS_u worst, SMIS_n improves with n, CMIS_b best.
* (e) ``p(t) = 1``, ``p(x|t) = 1 + 0.9 tri_2(t) tri_2(x)``: uniform marginals with a checkerboard;
  CMIS_u = SMIS_1 worst, SMIS_n → CMIS_b.

Realisations
------------
Realisations are nested: each of ``realisations`` chunks of ``N_max = max(budgets)`` i.i.d.
technique–sample pairs is one realisation at ``N_max`` and splits into ``N_max/N`` disjoint, hence
independent, realisations at every smaller budget N. Every point therefore has at least
``realisations`` independent realisations. The estimators at one point share their random numbers
(common random numbers), which makes their variance *differences* sharp.
"""
from __future__ import annotations

import argparse
import functools
import math
import os
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from estimators.mis import TechniqueSpace

__all__ = ["tri", "sample_tri", "sample_linear", "AffineSpace", "Integrand", "INTEGRANDS",
           "CASES", "SMIS_NS", "analytic_variances", "ESTIMATORS", "DEFAULT_BUDGETS", "run_fig2", "simulate", "main"]

SMIS_NS = (1, 2, 4, 8, 16, 32, 64)
ESTIMATORS = ("CMIS_u",) + tuple(f"SMIS_{n}" for n in SMIS_NS) + ("CMIS_b",)
DEFAULT_BUDGETS = (1, 2, 4, 8, 16, 32, 64)
PANEL_F_BUDGET = 64
_CHUNK_SAMPLES = 1 << 20          # technique-sample pairs per chunk (memory ~ 10 arrays of 8 MiB)


# ----------------------------------------------------------------------------------------------
# Piecewise-linear densities with closed-form inverse CDFs
# ----------------------------------------------------------------------------------------------

def tri(x, k: int):
    """Triangle wave with ``k`` periods on [0, 1]: 0 at 0, +1 at ``1/(4k)``, -1 at ``3/(4k)``; mean 0."""
    return 1.0 - 4.0 * np.abs(np.mod(k * np.asarray(x, dtype=np.float64) + 0.25, 1.0) - 0.5)


def tri_breakpoints(k: int):
    """Kinks of :func:`tri` inside (0, 1)."""
    return tuple((2 * j + 1) / (4 * k) for j in range(2 * k))


def _linear_piece(z0, q0, slope, m):
    """Offset ``z0 + s`` with ``∫_0^s (q0 + slope·r) dr = m`` (stable root of the quadratic)."""
    den = q0 * q0 + 2.0 * slope * m
    np.maximum(den, 0.0, out=den)
    np.sqrt(den, out=den)
    den += q0
    s = np.zeros(den.shape)
    np.divide(2.0 * m, den, out=s, where=den > 0)   # den = 0 only where q0 = 0 and m = 0
    return z0 + s


def sample_tri(u, a, k: int):
    """Inverse CDF of ``q(y) = 1 + a·tri_k(y)`` on [0, 1] (``|a| ≤ 1``; ``a`` broadcasts with ``u``).

    Each of the k periods carries mass 1/k; within a period the density is linear on
    [0, 1/4], [1/4, 3/4], [3/4, 1] with masses ``1/4 + a/8``, ``1/2``, ``1/4 - a/8``.
    """
    u = np.asarray(u, dtype=np.float64)
    a = np.asarray(a, dtype=np.float64)
    uk = u * k
    j = np.minimum(np.floor(uk), k - 1)
    v = uk - j                                       # uniform within the period
    c1 = 0.25 + 0.125 * a                            # CDF at z = 1/4
    first = v < c1
    last = v >= c1 + 0.5                             # CDF at z = 3/4 is c1 + 1/2
    mid = ~(first | last)
    z0 = 0.25 * ~first + 0.5 * last                  # piece start: 0, 1/4, 3/4
    q0 = 1.0 + a * (mid.astype(np.float64) - last)   # density there: 1, 1 + a, 1 - a
    slope = 4.0 * a * (1.0 - 2.0 * mid)              # 4a, -4a, 4a
    m = v - c1 * ~first - 0.5 * last                 # mass into the piece
    z = _linear_piece(z0, q0, slope, m)
    return np.clip((j + z) / k, 0.0, 1.0)


def sample_linear(u, a):
    """Inverse CDF of ``q(y) = 1 + a (2y - 1)`` on [0, 1], ``|a| ≤ 1``."""
    u = np.asarray(u, dtype=np.float64)
    a = np.asarray(a, dtype=np.float64)
    return np.clip(_linear_piece(0.0, 1.0 - a, 2.0 * a, u), 0.0, 1.0)


def _inside(x):
    return (x >= 0.0) & (x <= 1.0)


class AffineSpace(TechniqueSpace):
    """``p(t) = 1 + c_t tri_{k_t}(t)``, ``p(x|t) = 1 + a(t) g(x)`` on [0, 1]² (module docstring).

    Parameters
    ----------
    name : str
    c_t, k_t : float, int
        Amplitude and periods of p(t) (``c_t = 0``: uniform).
    a_kind : {"const", "tri", "ramp"}
        ``a(t) = alpha``, ``alpha·tri_{k_a}(t)`` or ``alpha·t``.
    alpha, k_a : float, int
    g_kind : {"tri", "linear", "none"}
        ``g(x) = tri_{k_g}(x)``, ``2x - 1`` or 0.
    k_g : int
    """

    has_analytic_marginal = True

    def __init__(self, name, *, c_t=0.0, k_t=1, a_kind="const", alpha=0.0, k_a=1,
                 g_kind="none", k_g=1):
        if not (0 <= c_t <= 1 and abs(alpha) <= 1):
            raise ValueError(f"space {name!r}: need 0 <= c_t <= 1 and |alpha| <= 1")
        if a_kind not in ("const", "tri", "ramp") or g_kind not in ("tri", "linear", "none"):
            raise ValueError(f"space {name!r}: a_kind in const/tri/ramp, g_kind in tri/linear/none")
        self.name, self.c_t, self.k_t = name, float(c_t), int(k_t)
        self.a_kind, self.alpha, self.k_a = a_kind, float(alpha), int(k_a)
        self.g_kind, self.k_g = g_kind, int(k_g)
        bps = set()
        if self.c_t:
            bps.update(tri_breakpoints(self.k_t))
        if a_kind == "tri":
            bps.update(tri_breakpoints(self.k_a))
        self.t_breakpoints = tuple(sorted(bps))
        # A = ∫ p(t) a(t) dt: p·a is a polynomial of degree <= 2 between breakpoints -> 3-point GL exact
        edges = np.array([0.0, *self.t_breakpoints, 1.0])
        g, gw = np.polynomial.legendre.leggauss(3)
        lo, hi = edges[:-1, None], edges[1:, None]
        nodes = 0.5 * (hi - lo) * g + 0.5 * (hi + lo)
        self.A = float(np.sum(0.5 * (hi - lo) * gw * self.pdf_t(nodes) * self.a(nodes)))

    def __repr__(self):
        return f"AffineSpace({self.name!r})"

    # ----- densities -----
    def a(self, t):
        t = np.asarray(t, dtype=np.float64)
        if self.a_kind == "const":
            return np.full(t.shape, self.alpha)
        if self.a_kind == "tri":
            return self.alpha * tri(t, self.k_a)
        return self.alpha * t

    def g(self, x):
        x = np.asarray(x, dtype=np.float64)
        if self.g_kind == "tri":
            return tri(x, self.k_g)
        if self.g_kind == "linear":
            return 2.0 * x - 1.0
        return np.zeros(x.shape)

    def pdf_t(self, t):
        t = np.asarray(t, dtype=np.float64)
        p = 1.0 + self.c_t * tri(t, self.k_t) if self.c_t else np.ones(t.shape)
        return np.where(_inside(t), p, 0.0)

    def pdf_x_given_t(self, x, t):
        x = np.asarray(x, dtype=np.float64)
        return np.where(_inside(x), 1.0 + self.a(t) * self.g(x), 0.0)

    def pdf_x(self, x):
        x = np.asarray(x, dtype=np.float64)
        return np.where(_inside(x), 1.0 + self.A * self.g(x), 0.0)

    def pdf_joint(self, t, x):
        return self.pdf_t(t) * self.pdf_x_given_t(x, t)

    # ----- warps -----
    def warp_t(self, u):
        u = np.asarray(u, dtype=np.float64)
        return sample_tri(u, self.c_t, self.k_t) if self.c_t else u.copy()

    def warp_x(self, t, u):
        u = np.asarray(u, dtype=np.float64)
        if self.g_kind == "tri":
            return sample_tri(u, self.a(t), self.k_g)
        if self.g_kind == "linear":
            return sample_linear(u, self.a(t))
        return u.copy()

    # ----- O(n) SMIS denominators: Σ_j (1 + a(t_j) g(x_i)) = n + g(x_i) Σ_j a(t_j) -----
    def smis_denominators(self, x, t):
        x = np.asarray(x, dtype=np.float64)
        t = np.asarray(t, dtype=np.float64)
        n = t.shape[-1]
        sa = np.sum(self.a(t), axis=-1, keepdims=True)
        D = np.where(_inside(x), np.maximum(n + self.g(x) * sa, 0.0), 0.0)
        return D, D, np.ones_like(D)

    def smis_denominators_nested(self, x, t, ns):
        """``{n: D_n}`` with ``D_n`` of shape ``(..., N/n, n)``: :meth:`smis_denominators` for
        consecutive groups of n of the last axis, for every n in ``ns`` (each dividing N), sharing
        a(t), g(x) and the group sums ``Σ_j a(t_j)`` (built by pairwise addition when n doubles)."""
        x = np.asarray(x, dtype=np.float64)
        t = np.asarray(t, dtype=np.float64)
        lead, N = t.shape[:-1], t.shape[-1]
        inside = _inside(x)
        all_inside = bool(inside.all())
        gx = self.g(x)
        a_t = self.a(t)
        out, sums, size = {}, a_t, 1                      # sums[..., k] = Σ over group k of size
        for n in sorted(ns):
            if N % n:
                raise ValueError(f"group size {n} does not divide {N}")
            if n == 2 * size:
                sums = sums[..., 0::2] + sums[..., 1::2]
            elif n != size:
                sums = a_t.reshape(lead + (N // n, n)).sum(axis=-1)
            size = n
            D = gx.reshape(lead + (N // n, n)) * sums[..., None]
            D += n
            if not all_inside:
                D[~inside.reshape(D.shape)] = 0.0
            out[n] = D                               # >= 0 up to rounding; <= 0 counts degenerate
        return out


CASES = {
    "b": AffineSpace("b", a_kind="const", alpha=0.9, g_kind="tri", k_g=3),
    "c": AffineSpace("c", c_t=0.9, k_t=3),
    "d": AffineSpace("d", c_t=0.9, k_t=3, a_kind="ramp", alpha=1.0, g_kind="linear"),
    "e": AffineSpace("e", a_kind="tri", alpha=0.9, k_a=2, g_kind="tri", k_g=2),
}


@dataclass(frozen=True)
class Integrand:
    """A 1D integrand on [0, 1] with its analytic integral."""

    name: str
    label: str
    f: object
    integral: float


_OMEGA = 9.5 * np.pi


def _f_linear(x):
    return np.asarray(x, dtype=np.float64)


def _f_osc(x):
    x = np.asarray(x, dtype=np.float64)
    return x * (1.0 - np.cos(_OMEGA * x))


# ∫_0^1 x cos(ωx) dx = sin ω / ω + (cos ω - 1) / ω²
_I_OSC = 0.5 - (math.sin(_OMEGA) / _OMEGA + (math.cos(_OMEGA) - 1.0) / _OMEGA ** 2)

INTEGRANDS = {
    "linear": Integrand("linear", "f(x) = x", _f_linear, 0.5),
    "oscillating": Integrand("oscillating", "f(x) = x (1 - cos 9.5πx)", _f_osc, _I_OSC),
}


def _gl_nodes(edges, panels: int, order: int):
    """Composite Gauss-Legendre nodes and weights on [0, 1], split at ``edges``."""
    e = np.unique(np.concatenate([[0.0, 1.0], np.asarray(edges, dtype=np.float64)]))
    e = np.unique(np.concatenate([np.linspace(lo, hi, panels + 1) for lo, hi in zip(e[:-1], e[1:])]))
    g, w = np.polynomial.legendre.leggauss(order)
    h = np.diff(e)[:, None]
    return ((0.5 * h * g + 0.5 * (e[1:] + e[:-1])[:, None]).ravel(), (0.5 * h * w).ravel())


def analytic_variances(space: AffineSpace, integrand: Integrand, *, panels: int = 32,
                       order: int = 8) -> dict:
    """Per-sample variances (budget N = 1; divide by N) by quadrature, for checking the study.

    * ``CMIS_b``: ``∫ f²/p(x) dx - I²`` (eq. 10);
    * ``CMIS_u``: ``∫∫ f² / (|𝒯|² p(t) p(x|t)) dt dx - I²`` (eq. 7);
    * ``SMIS_1``: ``∫∫ p(t) f² / p(x|t) dx dt - I²``;
    * ``SMIS_inf``: the limit of ``N · Var(SMIS_n)`` as n → ∞,
      ``E_t Var_{x|t}[f/p] = CMIS_b - Var_t(μ(t))`` with ``μ(t) = E_{x|t}[f(x)/p(x)]``; for this
      family ``μ(t) = C0 + a(t) C1``, ``C1 = ∫ f g / p dx``, so the limit is
      ``CMIS_b - C1² Var_t(a)``. It lies *below* CMIS_b: SMIS is not a CMIS estimator, and its
      empirical denominator removes the technique-selection variance (SMIS_n approaches it
      as n grows, so for large n it can end slightly below CMIS_b).
    """
    x_edges = tri_breakpoints(space.k_g) if space.g_kind == "tri" else ()
    xs, wx = _gl_nodes(x_edges, panels, order)
    ts, wt = _gl_nodes(space.t_breakpoints, panels, order)
    I = integrand.integral
    f2 = integrand.f(xs) ** 2
    v_b = float(np.sum(wx * f2 / space.pdf_x(xs))) - I * I
    pxt = space.pdf_x_given_t(xs[None, :], ts[:, None])                # (t, x)
    pt = space.pdf_t(ts)[:, None]
    W = wt[:, None] * wx[None, :]
    v_u = float(np.sum(W * f2 / (space.t_measure ** 2 * pt * pxt))) - I * I
    v_1 = float(np.sum(W * pt * f2 / pxt)) - I * I
    C1 = float(np.sum(wx * integrand.f(xs) * space.g(xs) / space.pdf_x(xs)))
    var_a = float(np.sum(wt * space.pdf_t(ts) * space.a(ts) ** 2)) - space.A ** 2
    return {"CMIS_u": v_u, "SMIS_1": v_1, "CMIS_b": v_b, "SMIS_inf": v_b - C1 * C1 * var_a}


@functools.lru_cache(maxsize=None)
def _analytic(case: str, integrand: str) -> dict:
    return analytic_variances(CASES[case], INTEGRANDS[integrand])


# ----------------------------------------------------------------------------------------------
# Simulation
# ----------------------------------------------------------------------------------------------

def _check_budgets(budgets):
    b = tuple(int(v) for v in budgets)
    if not b or any(v < 1 for v in b) or list(b) != sorted(set(b)):
        raise ValueError(f"budgets must be increasing positive integers, got {budgets!r}")
    if any(b[i + 1] % b[i] for i in range(len(b) - 1)):
        raise ValueError(f"each budget must divide the next (nested realisations), got {budgets!r}")
    return b


def _estimator_n(est: str) -> int:
    return int(est.split("_")[1]) if est.startswith("SMIS_") else 1


def _accumulate(acc, key, units, n, budgets, integral):
    """Add the power sums of ``est_N - I`` for every budget N (n | N) to ``acc[key + (N,)]``.

    ``units`` (M, N_max/n) holds per-unit estimates (one per sample for CMIS, per group for SMIS);
    a budget-N realisation is the mean of N/n consecutive units.
    """
    M = units.shape[0]
    cur, cur_len = units, n
    for N in budgets:
        if N % n:
            continue
        r = N // cur_len
        while r > 1 and r % 2 == 0:                  # pairwise means: faster than short reduces
            cur = 0.5 * (cur[:, 0::2] + cur[:, 1::2])
            r //= 2
        if r > 1:
            cur = cur.reshape(M, -1, r).mean(axis=-1)
        cur_len = N
        d = cur.ravel() - integral
        d2 = d * d
        s = np.array([d.size, d.sum(), d2.sum(), np.einsum("i,i->", d2, d),
                      np.einsum("i,i->", d2, d2)])            # einsum: no BLAS threads
        k = key + (N,)
        acc[k] = acc.get(k, 0.0) + s


def _ratio(num, den):
    """``num / den``, 0 where ``den <= 0`` (a degenerate sample contributes 0)."""
    if np.min(den) > 0:
        return num / den
    out = np.zeros(np.broadcast_shapes(np.shape(num), np.shape(den)))
    np.divide(num, den, out=out, where=den > 0)
    return out


def _simulate_chunks(case: str, seeds, M: int, budgets):
    """Run ``len(seeds)`` chunks of ``M`` realisations at ``N_max`` for one case -> power sums."""
    space = CASES[case]
    N_max = budgets[-1]
    acc: dict = {}
    for ss in seeds:
        rng = np.random.default_rng(ss)
        # ----- Draw N_max i.i.d. technique-sample pairs per realisation -----
        t = space.sample_techniques(M, N_max, rng)              # t ~ p(t), (M, N_max)
        x = space.sample_x(t, rng)                              # x ~ p(x|t)
        p_joint = space.pdf_t(t) * space.pdf_x_given_t(x, t)    # p(t, x), for CMIS_u
        p_x = space.pdf_x(x)                                    # analytic marginal, CMIS_b
        # ----- SMIS denominators Σ_j p(x_i|t_j), shared by both integrands -----
        dens = space.smis_denominators_nested(x, t, [n for n in SMIS_NS if N_max % n == 0])
        for name, itg in INTEGRANDS.items():
            fx = itg.f(x)
            _accumulate(acc, (name, "CMIS_u"), _ratio(fx, space.t_measure * p_joint), 1, budgets,
                        itg.integral)                                           # eq. 7, w = 1/|T|
            _accumulate(acc, (name, "CMIS_b"), _ratio(fx, p_x), 1, budgets, itg.integral)  # eq. 10
            for n, D in dens.items():                                           # eq. 12
                g_est = _ratio(fx.reshape(D.shape), D).sum(axis=-1)
                _accumulate(acc, (name, f"SMIS_{n}"), g_est, n, budgets, itg.integral)
    return case, acc


def _job(args):
    return _simulate_chunks(*args)


def _pdf_evals_per_sample(est: str) -> int:
    """Density evaluations per technique-sample pair: CMIS_u p(t) and p(x|t); SMIS_n n values of
    p(x_i|t_j) (n² per group); CMIS_b one analytic p(x)."""
    if est == "CMIS_u":
        return 2
    if est == "CMIS_b":
        return 1
    return _estimator_n(est)


def simulate(realisations: int = 10**6, seed: int = 0, budgets=None, *, cases=None,
             workers: int | None = None) -> pd.DataFrame:
    """Measure every (integrand, case, estimator, budget) variance; returns the tidy table.

    Parameters
    ----------
    realisations : int
        Independent realisations at the largest budget (``N_max/N`` times more at budget N).
    seed : int
        Root of the ``SeedSequence`` tree (one child per case, one grandchild per chunk), so the
        result does not depend on ``workers``.
    budgets : sequence of int, optional
        Total technique-sample pairs N; increasing, each dividing the next. Default 1, 2, …, 64.
    cases : sequence of str, optional
        Subset of :data:`CASES`.
    workers : int, optional
        Processes (default ``min(2, os.cpu_count())``).
    """
    if realisations < 2:
        raise ValueError(f"need at least 2 realisations, got {realisations}")
    budgets = _check_budgets(DEFAULT_BUDGETS if budgets is None else budgets)
    cases = tuple(CASES) if cases is None else tuple(cases)
    for c in cases:
        if c not in CASES:
            raise ValueError(f"unknown case {c!r}; valid: {list(CASES)}")
    N_max = budgets[-1]
    M = max(1, min(realisations, _CHUNK_SAMPLES // N_max))
    sizes = [M] * (realisations // M) + ([realisations % M] if realisations % M else [])
    workers = min(2, os.cpu_count() or 1) if workers is None else int(workers)
    root = np.random.SeedSequence(seed)
    jobs = []
    for case, css in zip(CASES, root.spawn(len(CASES))):
        if case not in cases:
            continue
        chunk_ss = css.spawn(len(sizes))
        for size in sorted(set(sizes)):
            idx = [i for i, s in enumerate(sizes) if s == size]
            per_job = max(1, math.ceil(len(idx) / max(1, 2 * workers)))
            for j in range(0, len(idx), per_job):
                jobs.append((case, [chunk_ss[i] for i in idx[j:j + per_job]], size, budgets))
    totals: dict = {}
    if workers > 1 and len(jobs) > 1:
        with ProcessPoolExecutor(max_workers=workers) as ex:
            results = list(ex.map(_job, jobs))
    else:
        results = [_job(j) for j in jobs]
    for case, acc in results:
        for k, s in acc.items():
            kk = (case,) + k
            totals[kk] = totals.get(kk, 0.0) + s
    rows = []
    for (case, integrand, est, N), (cnt, s1, s2, s3, s4) in sorted(totals.items()):
        I = INTEGRANDS[integrand].integral
        mu = s1 / cnt                                   # mean of d = est - I
        m2 = s2 / cnt - mu * mu
        m4 = s4 / cnt - 4 * mu * s3 / cnt + 6 * mu * mu * s2 / cnt - 3 * mu ** 4
        var = m2 * cnt / (cnt - 1)
        var_se = math.sqrt(max(m4 - m2 * m2 * (cnt - 3) / (cnt - 1), 0.0) / cnt)
        n = _estimator_n(est) if est.startswith("SMIS_") else None
        per = _pdf_evals_per_sample(est)
        rows.append(dict(integrand=integrand, case=case, estimator=est, n=n, budget=N,
                         realisations=int(cnt), variance=var, variance_se=var_se,
                         mean=I + mu, mean_se=math.sqrt(var / cnt), integral=I,
                         variance_analytic=_analytic(case, integrand).get(est, np.nan) / N,
                         pdf_evals=per * N, pdf_evals_per_sample=per))
    df = pd.DataFrame(rows)
    df["n"] = df["n"].astype("Int64")
    order = {e: i for i, e in enumerate(ESTIMATORS)}
    df["_o"] = df["estimator"].map(order)
    df = (df.sort_values(["integrand", "case", "_o", "budget"], key=None)
          .drop(columns="_o").reset_index(drop=True))
    return df


# ----------------------------------------------------------------------------------------------
# Outputs
# ----------------------------------------------------------------------------------------------

_COLOURS = {"CMIS_u": "#f26b5b", "SMIS_1": "#f6b400", "SMIS_2": "#5bd24a", "SMIS_4": "#1ea7f2",
            "CMIS_b": "#5a2d91"}
_GRID_ESTIMATORS = ("CMIS_u", "SMIS_1", "SMIS_2", "SMIS_4", "CMIS_b")


def _label(est):
    a, b = est.split("_")
    return f"{a}$_{{{b}}}$"


def plot_grid(df: pd.DataFrame, path: Path) -> None:
    """Fig. 2 (b–e): heat maps of p(t, x) on top, log-log variance vs N for both integrands."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cases = [c for c in CASES if c in set(df["case"])]
    fig, axes = plt.subplots(3, len(cases), figsize=(3.2 * len(cases), 9.0), squeeze=False,
                             gridspec_kw=dict(height_ratios=[1, 1.2, 1.2]))
    g = (np.arange(200) + 0.5) / 200
    for j, case in enumerate(cases):
        space = CASES[case]
        ax = axes[0, j]
        ax.imshow(space.pdf_joint(g[:, None], g[None, :]), origin="lower", extent=(0, 1, 0, 1),
                  cmap="magma", aspect="auto")
        ax.set_title(f"({case})")
        ax.set_xlabel("x")
        ax.set_ylabel("t")
        for i, integrand in enumerate(INTEGRANDS):
            ax = axes[i + 1, j]
            sub = df[(df.case == case) & (df.integrand == integrand)]
            for est in _GRID_ESTIMATORS:
                s = sub[sub.estimator == est]
                ax.loglog(s.budget, s.variance, "o-", ms=3, color=_COLOURS[est], label=_label(est))
            ax.set_xlabel("samples N")
            if j == 0:
                ax.set_ylabel(f"variance\n{INTEGRANDS[integrand].label}")
            ax.grid(True, which="both", alpha=0.3)
    axes[1, 0].legend(fontsize=8)
    fig.suptitle("Fig. 2 (b–e): variance at equal sample count N")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_panel_f(df: pd.DataFrame, path: Path, *, case="e", integrand="oscillating",
                 budget=None) -> None:
    """Fig. 2 (f): variance of every estimator at a fixed budget, case (e), oscillating integrand."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    budget = int(df.budget.max()) if budget is None else budget
    s = df[(df.case == case) & (df.integrand == integrand) & (df.budget == budget)]
    s = s.set_index("estimator").reindex([e for e in ESTIMATORS if e in set(s.estimator)])
    fig, ax = plt.subplots(figsize=(7, 3.6))
    xs = np.arange(len(s))
    ax.errorbar(xs, s.variance, yerr=2 * s.variance_se, fmt="o-", color="#5a2d91", capsize=3)
    ax.axhline(s.loc["CMIS_b", "variance"], color="grey", ls="--", lw=0.8, label="CMIS$_b$")
    lim = _analytic(case, integrand)["SMIS_inf"] / budget
    ax.axhline(lim, color="grey", ls=":", lw=0.8, label="SMIS$_\\infty$ (analytic limit)")
    ax.legend(fontsize=8)
    ax.set_xticks(xs, [_label(e) for e in s.index])
    ax.set_ylabel(f"variance at N = {budget}")
    ax.set_title(f"Fig. 2 (f): case ({case}), {INTEGRANDS[integrand].label}; bars ±2 SE")
    ax.grid(True, alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _fmt(v, se=None):
    return f"{v:.4e}" if se is None else f"{v:.4e} ± {se:.1e}"


def write_markdown(df: pd.DataFrame, path: Path, *, realisations: int, seed: int,
                   seconds: float) -> None:
    """``fig2.md``: the variance table at the largest budget (measured ± SE, analytic where known,
    ratio to CMIS_b), the analytic SMIS_n limit n → ∞, and the pdf costs."""
    N = int(df.budget.max())
    cases = [c for c in CASES if c in set(df.case)]
    lines = ["# Fig. 2 variance study", "",
             f"Realisations at N = {N}: {realisations} (N_max/N times more at smaller N); "
             f"seed {seed}; wall time {seconds:.1f} s. Generated by `python -m harness.fig2`; "
             "every point (all budgets N) is in `fig2.csv`.", "",
             "Densities (triangle-wave versions of the paper's sinusoids, sampled exactly): "
             "(b) p(t)=1, p(x|t)=1+0.9 tri_3(x); (c) p(t)=1+0.9 tri_3(t), p(x|t)=1; "
             "(d) p(t)=1+0.9 tri_3(t), p(x|t)=1+t(2x-1); (e) p(t)=1, p(x|t)=1+0.9 tri_2(t) tri_2(x).",
             "", f"## Variance at N = {N}", "",
             "Measured ± one standard error; *analytic* by quadrature where known (CMIS_u, SMIS_1, "
             "CMIS_b); ratio to the measured CMIS_b (the estimators share their random numbers, so "
             "these ratios are sharper than the standard errors suggest). `SMIS_∞` is the analytic "
             "limit of SMIS_n as n → ∞ at the same N (ratio to the analytic CMIS_b; see "
             "`analytic_variances`). It lies below CMIS_b: CMIS_b is optimal among CMIS weightings "
             "(App. A), but SMIS with n > 1 is not a CMIS estimator, and its empirical denominator "
             "removes the technique-selection variance Var_t E[f/p | t] / N. So SMIS_n approaches "
             "CMIS_b from above for small n and can end slightly below it for large n.", ""]
    top = df[df.budget == N]
    for integrand in INTEGRANDS:
        itg = INTEGRANDS[integrand]
        lines += [f"### {itg.label} (I = {itg.integral:.6f})", "",
                  "| estimator | pdf evals at N | " + " | ".join(
                      f"({c}) measured | ({c}) analytic | ({c}) / CMIS_b" for c in cases) + " |",
                  "|---|---:|" + "---:|---:|---:|" * len(cases)]
        for est in ESTIMATORS:
            cells, cost = [], None
            for case in cases:
                sel = top[(top.integrand == integrand) & (top.case == case)]
                r = sel[sel.estimator == est]
                if r.empty:
                    cells += ["", "", ""]
                    continue
                b = sel[sel.estimator == "CMIS_b"].variance.iloc[0]
                cost = int(r.pdf_evals.iloc[0])
                va = r.variance_analytic.iloc[0]
                cells += [_fmt(r.variance.iloc[0], r.variance_se.iloc[0]),
                          "" if not np.isfinite(va) else f"{va:.4e}",
                          f"{r.variance.iloc[0] / b:.4f}"]
            if cost is not None:
                lines.append(f"| {est} | {cost} | " + " | ".join(cells) + " |")
        cells = []
        for case in cases:
            sel = top[(top.integrand == integrand) & (top.case == case)]
            an = _analytic(case, integrand)
            cells += ["", f"{an['SMIS_inf'] / N:.4e}", f"{an['SMIS_inf'] / an['CMIS_b']:.4f}"]
        lines += ["| SMIS_∞ (limit) | | " + " | ".join(cells) + " |", ""]
    lines += ["## Cost", "",
              "pdf evaluations per technique-sample pair: CMIS_u 2 (p(t), p(x|t)); SMIS_n n "
              "(n² per group of n); CMIS_b 1 (analytic p(x); a quadrature marginal costs its node "
              "count). The study itself evaluates the SMIS denominators in O(n) per group through the "
              "densities' low-rank form (tested equal to the n×n matrix); the counts above are those "
              "of the generic estimator.", ""]
    path.write_text("\n".join(lines))


def run_fig2(out_dir: Path, realisations: int = 10**6, seed: int = 0, budgets=None, *,
             workers: int | None = None) -> pd.DataFrame:
    """Run the Fig. 2 study and write ``fig2_grid.png``, ``fig2_panel_f.png``, ``fig2.csv`` and
    ``fig2.md`` under ``out_dir``; returns the table (see :func:`simulate`)."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    df = simulate(realisations, seed, budgets, workers=workers)
    seconds = time.perf_counter() - t0
    df.to_csv(out_dir / "fig2.csv", index=False, float_format="%.8g")
    plot_grid(df, out_dir / "fig2_grid.png")
    plot_panel_f(df, out_dir / "fig2_panel_f.png")
    write_markdown(df, out_dir / "fig2.md", realisations=realisations, seed=seed, seconds=seconds)
    return df


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m harness.fig2", description=__doc__.split("\n")[0])
    ap.add_argument("--realisations", type=int, default=10**6,
                    help="independent realisations at the largest budget (default 1e6)")
    ap.add_argument("--out", type=Path, default=Path("results/fig2"), help="output folder")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--workers", type=int, default=None, help="processes (default min(2, cores))")
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    run_fig2(args.out, args.realisations, args.seed, workers=args.workers)
    print(f"[fig2] wrote {args.out} in {time.perf_counter() - t0:.1f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
