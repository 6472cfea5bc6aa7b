"""The paper's Fig. 2 variance study (§3.3).

Two 1D integrands on [0, 1] (a) times four normalised joint densities ``p(t, x)`` on [0, 1]² (b–e);
for each pair, the variance of CMIS_u, SMIS_1, 2, 4, …, 64 and CMIS_b at equal total sample counts N
(SMIS_n averages N/n groups of n technique–sample pairs), measured over many independent
realisations of each estimator, and each estimator's ratio to CMIS_b.

Variants
--------
``sinusoid`` (the default) uses the paper's sinusoidal densities as read off its heat maps, and
``triangle`` the earlier piecewise-linear stand-ins; both are in :mod:`harness.fig2_densities`,
whose docstring gives every formula and how it was read. All are sampled exactly.

The integrands of panel (a), read off the figure
-------------------------------------------------
Fitting the drawn curves (pixel centres of the purple line; rms 0.7 % of the panel height):

* top: ``f(x) = x``, a straight line from corner to corner;
* bottom: ``f(x) = 0.75 + x (1 + sin(29.04 x − 0.067))``: 4.62 periods of a sinusoid whose peaks
  grow linearly (0.12, 0.31, 0.52, 0.74, 0.95 of the panel height at x = 0.09, 0.28, 0.49, 0.69,
  0.90) over minima that all sit at 5 % of the height, ending on a descent at x = 1.

Panel (a) has no y axis, so the drawing fixes the bottom integrand only up to a scale and an
additive constant (its minima sit on the 5 % margin of an autoscaled plot). The constant comes
from the variance curves of the bottom row (see :mod:`harness.fig2_densities` for the method):
the gaps (b)/(c) CMIS_b, (c) CMIS_u, (d) CMIS_u and (e) SMIS_1 share one scale only for a
constant near 0.75 or above, and at 0.75 that scale is 1.078 times the top row's, as the axis
labels demand (ln(0.250/0.024) / ln(0.089/0.010) = 1.072). With the constant 0 the four gaps
would disagree by 30 % and CMIS_u/CMIS_b in (e) would be 1.6 instead of the figure's ~3.

The triangle variant keeps its own oscillating integrand ``x (1 − cos 9.5πx)``.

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

from harness.fig2_densities import (AffineSpace, SINUSOID_CASES, TRIANGLE_CASES, sample_linear,
                                    sample_tri, tri, tri_breakpoints)

__all__ = ["tri", "tri_breakpoints", "sample_tri", "sample_linear", "AffineSpace", "Integrand",
           "INTEGRANDS", "CASES", "TRIANGLE_CASES", "TRIANGLE_INTEGRANDS", "VARIANTS", "SMIS_NS",
           "analytic_variances", "ESTIMATORS", "DEFAULT_BUDGETS", "DEFAULT_REALISATIONS",
           "FIGURE_GAPS", "run_fig2", "simulate", "main"]

SMIS_NS = (1, 2, 4, 8, 16, 32, 64)
ESTIMATORS = ("CMIS_u",) + tuple(f"SMIS_{n}" for n in SMIS_NS) + ("CMIS_b",)
DEFAULT_BUDGETS = (1, 2, 4, 8, 16, 32, 64)
DEFAULT_REALISATIONS = 400_000
PANEL_F_BUDGET = 64
_CHUNK_SAMPLES = 1 << 20          # technique-sample pairs per chunk (memory ~ 10 arrays of 8 MiB)


@dataclass(frozen=True)
class Integrand:
    """A 1D integrand on [0, 1] with its analytic integral."""

    name: str
    label: str
    f: object
    integral: float


def _f_linear(x):
    return np.asarray(x, dtype=np.float64)


# ----- The paper's oscillating integrand (module docstring) -----
_OMEGA, _PHI, _OFFSET = 29.04, -0.067, 0.75


def _f_osc(x):
    x = np.asarray(x, dtype=np.float64)
    return _OFFSET + x * (1.0 + np.sin(_OMEGA * x + _PHI))


# ∫_0^1 x sin(ωx + φ) dx = -cos(ω + φ)/ω + (sin(ω + φ) - sin φ)/ω²
_I_OSC = _OFFSET + 0.5 + (-math.cos(_OMEGA + _PHI) / _OMEGA
                          + (math.sin(_OMEGA + _PHI) - math.sin(_PHI)) / _OMEGA ** 2)

# ----- The triangle variant's oscillating integrand -----
_OMEGA_TRI = 9.5 * np.pi


def _f_osc_tri(x):
    x = np.asarray(x, dtype=np.float64)
    return x * (1.0 - np.cos(_OMEGA_TRI * x))


# ∫_0^1 x cos(ωx) dx = sin ω / ω + (cos ω - 1) / ω²
_I_OSC_TRI = 0.5 - (math.sin(_OMEGA_TRI) / _OMEGA_TRI
                    + (math.cos(_OMEGA_TRI) - 1.0) / _OMEGA_TRI ** 2)

INTEGRANDS = {
    "linear": Integrand("linear", "f(x) = x", _f_linear, 0.5),
    "oscillating": Integrand("oscillating", "f(x) = 0.75 + x (1 + sin(29.04x - 0.067))", _f_osc,
                             _I_OSC),
}
TRIANGLE_INTEGRANDS = {
    "linear": INTEGRANDS["linear"],
    "oscillating": Integrand("oscillating", "f(x) = x (1 - cos 9.5πx)", _f_osc_tri, _I_OSC_TRI),
}
CASES = SINUSOID_CASES
VARIANTS = {"sinusoid": (SINUSOID_CASES, INTEGRANDS), "triangle": (TRIANGLE_CASES, TRIANGLE_INTEGRANDS)}


def _variant(variant: str):
    if variant not in VARIANTS:
        raise ValueError(f"unknown variant {variant!r}; valid: {list(VARIANTS)}")
    return VARIANTS[variant]


def _gl_nodes(edges, panels: int, order: int):
    """Composite Gauss-Legendre nodes and weights on [0, 1], split at ``edges``."""
    e = np.unique(np.concatenate([[0.0, 1.0], np.asarray(edges, dtype=np.float64)]))
    e = np.unique(np.concatenate([np.linspace(lo, hi, panels + 1) for lo, hi in zip(e[:-1], e[1:])]))
    g, w = np.polynomial.legendre.leggauss(order)
    h = np.diff(e)[:, None]
    return ((0.5 * h * g + 0.5 * (e[1:] + e[:-1])[:, None]).ravel(), (0.5 * h * w).ravel())


def analytic_variances(space: AffineSpace, integrand: Integrand, *, panels: int = 128,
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

    Composite Gauss–Legendre (``panels`` per piece between kinks, ``order`` nodes each): the
    integrands are smooth (sinusoids) or piecewise polynomial (triangle waves) between kinks.
    """
    xs, wx = _gl_nodes(space.x_breakpoints, panels, order)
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
def _analytic(variant: str, case: str, integrand: str) -> dict:
    cases, integrands = _variant(variant)
    return analytic_variances(cases[case], integrands[integrand])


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


def _simulate_chunks(variant: str, case: str, seeds, M: int, budgets):
    """Run ``len(seeds)`` chunks of ``M`` realisations at ``N_max`` for one case -> power sums."""
    cases, integrands = _variant(variant)
    space = cases[case]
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
        for name, itg in integrands.items():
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


def simulate(realisations: int = DEFAULT_REALISATIONS, seed: int = 0, budgets=None, *, cases=None,
             workers: int | None = None, variant: str = "sinusoid") -> pd.DataFrame:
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
        Subset of the variant's cases (b, c, d, e).
    workers : int, optional
        Processes (default ``min(2, os.cpu_count())``).
    variant : {"sinusoid", "triangle"}
        The densities and integrands (:data:`VARIANTS`).
    """
    all_cases, integrands = _variant(variant)
    if realisations < 2:
        raise ValueError(f"need at least 2 realisations, got {realisations}")
    budgets = _check_budgets(DEFAULT_BUDGETS if budgets is None else budgets)
    cases = tuple(all_cases) if cases is None else tuple(cases)
    for c in cases:
        if c not in all_cases:
            raise ValueError(f"unknown case {c!r}; valid: {list(all_cases)}")
    N_max = budgets[-1]
    M = max(1, min(realisations, _CHUNK_SAMPLES // N_max))
    sizes = [M] * (realisations // M) + ([realisations % M] if realisations % M else [])
    workers = min(2, os.cpu_count() or 1) if workers is None else int(workers)
    root = np.random.SeedSequence(seed)
    jobs = []
    for case, css in zip(all_cases, root.spawn(len(all_cases))):
        if case not in cases:
            continue
        chunk_ss = css.spawn(len(sizes))
        for size in sorted(set(sizes)):
            idx = [i for i, s in enumerate(sizes) if s == size]
            per_job = max(1, math.ceil(len(idx) / max(1, 2 * workers)))
            for j in range(0, len(idx), per_job):
                jobs.append((variant, case, [chunk_ss[i] for i in idx[j:j + per_job]], size,
                             budgets))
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
        I = integrands[integrand].integral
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
                         variance_analytic=_analytic(variant, case, integrand).get(est, np.nan) / N,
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


def plot_grid(df: pd.DataFrame, path: Path, variant: str = "sinusoid") -> None:
    """Fig. 2 (b–e): heat maps of p(t, x) on top (t downwards, as in the paper), log-log variance
    vs N for both integrands."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    all_cases, integrands = _variant(variant)
    cases = [c for c in all_cases if c in set(df["case"])]
    fig, axes = plt.subplots(3, len(cases), figsize=(3.2 * len(cases), 9.0), squeeze=False,
                             gridspec_kw=dict(height_ratios=[1, 1.2, 1.2]))
    g = (np.arange(200) + 0.5) / 200
    for j, case in enumerate(cases):
        space = all_cases[case]
        ax = axes[0, j]
        ax.imshow(space.pdf_joint(g[:, None], g[None, :]), origin="upper", extent=(0, 1, 1, 0),
                  cmap="magma", aspect="auto", vmin=0.0)
        ax.set_title(f"({case})")
        ax.set_xlabel("x")
        ax.set_ylabel("t")
        for i, integrand in enumerate(integrands):
            ax = axes[i + 1, j]
            sub = df[(df.case == case) & (df.integrand == integrand)]
            for est in _GRID_ESTIMATORS:
                s = sub[sub.estimator == est]
                ax.loglog(s.budget, s.variance, "o-", ms=3, color=_COLOURS[est], label=_label(est))
            ax.set_xlabel("samples N")
            if j == 0:
                ax.set_ylabel(f"variance\n{integrands[integrand].label}")
            ax.grid(True, which="both", alpha=0.3)
    axes[1, 0].legend(fontsize=8)
    fig.suptitle(f"Fig. 2 (b–e), {variant} densities: variance at equal sample count N")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_panel_f(df: pd.DataFrame, path: Path, *, case="e", integrand="oscillating",
                 budget=None, variant: str = "sinusoid") -> None:
    """Fig. 2 (f): variance of every estimator at a fixed budget, case (e), oscillating integrand."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    _, integrands = _variant(variant)
    budget = int(df.budget.max()) if budget is None else budget
    s = df[(df.case == case) & (df.integrand == integrand) & (df.budget == budget)]
    s = s.set_index("estimator").reindex([e for e in ESTIMATORS if e in set(s.estimator)])
    fig, ax = plt.subplots(figsize=(7, 3.6))
    xs = np.arange(len(s))
    ax.errorbar(xs, s.variance, yerr=2 * s.variance_se, fmt="o-", color="#5a2d91", capsize=3)
    ax.axhline(s.loc["CMIS_b", "variance"], color="grey", ls="--", lw=0.8, label="CMIS$_b$")
    lim = _analytic(variant, case, integrand)["SMIS_inf"] / budget
    ax.axhline(lim, color="grey", ls=":", lw=0.8, label="SMIS$_\\infty$ (analytic limit)")
    ax.legend(fontsize=8)
    ax.set_xticks(xs, [_label(e) for e in s.index])
    ax.set_ylabel(f"variance at N = {budget}")
    ax.set_title(f"Fig. 2 (f): case ({case}), {integrands[integrand].label}; bars ±2 SE",
                 fontsize=9)
    ax.grid(True, alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _fmt(v, se=None):
    return f"{v:.4e}" if se is None else f"{v:.4e} ± {se:.1e}"


def _ratio_lines(top: pd.DataFrame, cases, integrands, panel_f=("e", "oscillating")) -> list:
    """The headline tables: every estimator's variance over CMIS_b's at the largest budget, per
    case and integrand, and panel (f) (the ★ configuration) with the analytic limit SMIS_∞."""
    N = int(top.budget.max())
    lines = [f"## Ratio to CMIS_b at N = {N}", "",
             "Var(estimator) / Var(CMIS_b), both measured on the same technique-sample pairs "
             "(common random numbers).", ""]
    for integrand, itg in integrands.items():
        lines += [f"### {itg.label}", "", "| estimator | " + " | ".join(f"({c})" for c in cases)
                  + " |", "|---|" + "---:|" * len(cases)]
        for est in ESTIMATORS:
            cells = []
            for case in cases:
                sel = top[(top.integrand == integrand) & (top.case == case)].set_index("estimator")
                cells.append(f"{sel.variance[est] / sel.variance['CMIS_b']:.4f}"
                             if est in sel.index else "")
            lines.append(f"| {est} | " + " | ".join(cells) + " |")
        lines.append("")
    case, integrand = panel_f
    if case in cases:
        sel = top[(top.integrand == integrand) & (top.case == case)].set_index("estimator")
        vb = sel.variance["CMIS_b"]
        lines += [f"## Panel (f): case ({case}), {integrands[integrand].label} (★), N = {N}", "",
                  "| estimator | variance ± SE | / CMIS_b |", "|---|---:|---:|"]
        for est in ESTIMATORS:
            lines.append(f"| {est} | {_fmt(sel.variance[est], sel.variance_se[est])} | "
                         f"{sel.variance[est] / vb:.4f} |")
        an = _analytic(top.attrs.get("variant", "sinusoid"), case, integrand)
        lines += [f"| SMIS_∞ (analytic limit) | {an['SMIS_inf'] / N:.4e} | "
                  f"{an['SMIS_inf'] / an['CMIS_b']:.4f} (of the analytic CMIS_b) |", ""]
    return lines


# Vertical gaps log Var(CMIS_b) - log Var(estimator) between the parallel curves of the paper's
# Fig. 2, in panel heights (line fits to the curves' pixels in shared/paper/figures/exp2.png).
FIGURE_GAPS = {
    "linear": {("c", "CMIS_u"): 0.410, ("d", "CMIS_u"): 0.632, ("d", "SMIS_1"): 0.048,
               ("d", "SMIS_2"): 0.026, ("d", "SMIS_4"): 0.011, ("e", "CMIS_u"): 0.247,
               ("e", "SMIS_1"): 0.245, ("e", "SMIS_2"): 0.122, ("e", "SMIS_4"): 0.049},
    "oscillating": {("c", "CMIS_u"): 0.535, ("d", "CMIS_u"): 0.692, ("d", "SMIS_1"): 0.167,
                    ("d", "SMIS_2"): 0.078, ("d", "SMIS_4"): 0.033, ("e", "CMIS_u"): 0.326,
                    ("e", "SMIS_1"): 0.323, ("e", "SMIS_2"): 0.185, ("e", "SMIS_4"): 0.083},
}


def _figure_lines(top: pd.DataFrame, integrands) -> list:
    """Our ratios against the figure's: a gap g (panel heights) is a ratio ``exp(S g)`` with one
    unknown scale S per row, fitted here by least squares of ``ln(ours) = S g``."""
    lines = ["## Against the paper's figure", "",
             "The figure's log-log curves are parallel; the vertical gap g between a curve and "
             "CMIS_b (in panel heights, read off `exp2.png`) is a variance ratio exp(S·g) with one "
             "unknown scale S per row (no tick values). S is fitted per row to our ratios, so this "
             "compares the *pattern* of gaps.", ""]
    scales = {}
    for integrand, gaps in FIGURE_GAPS.items():
        sel = top[top.integrand == integrand]
        ours = {k: sel[(sel.case == k[0]) & (sel.estimator == k[1])].variance.iloc[0]
                / sel[(sel.case == k[0]) & (sel.estimator == "CMIS_b")].variance.iloc[0]
                for k in gaps}
        g = np.array(list(gaps.values()))
        S = float(np.sum(np.log(list(ours.values())) * g) / np.sum(g * g))
        scales[integrand] = S
        lines += [f"### {integrands[integrand].label}: S = {S:.2f} per panel height", "",
                  "| case | estimator | figure gap | figure ratio exp(S·g) | ours |",
                  "|---|---|---:|---:|---:|"]
        lines += [f"| ({c}) | {e} | {gap:.3f} | {math.exp(S * gap):.3f} | {ours[(c, e)]:.3f} |"
                  for (c, e), gap in gaps.items()]
        lines.append("")
    lines += [f"Scale ratio bottom/top row: {scales['oscillating'] / scales['linear']:.3f} (the "
              "axis labels imply ln(0.250/0.024) / ln(0.089/0.010) = 1.072).", ""]
    return lines


def write_markdown(df: pd.DataFrame, path: Path, *, realisations: int, seed: int,
                   seconds: float, variant: str = "sinusoid") -> None:
    """``fig2.md``: the ratio tables (every estimator over CMIS_b, panel (f)), the variance table
    at the largest budget (measured ± SE, analytic where known), the analytic SMIS_n limit n → ∞,
    and the pdf costs."""
    all_cases, integrands = _variant(variant)
    N = int(df.budget.max())
    cases = [c for c in all_cases if c in set(df.case)]
    lines = [f"# Fig. 2 variance study ({variant} densities)", "",
             f"Realisations at N = {N}: {realisations} (N_max/N times more at smaller N); "
             f"seed {seed}; wall time {seconds:.1f} s. Generated by `python -m harness.fig2"
             f"{'' if variant == 'sinusoid' else ' --variant ' + variant}`; every point (all "
             f"budgets N) is in the csv beside this file.", "",
             "Densities (sampled exactly; formulas and how they were read off the paper's heat "
             "maps: `harness/fig2_densities.py`):", ""]
    lines += [f"* ({c}) {all_cases[c].description}" for c in cases]
    lines += ["", "Integrands: " + "; ".join(f"{i.label} (I = {i.integral:.6f})"
                                             for i in integrands.values()), ""]
    top = df[df.budget == N].copy()
    top.attrs["variant"] = variant
    lines += _ratio_lines(top, cases, integrands)
    if variant == "sinusoid" and N == 64 and set("cde") <= set(cases):
        lines += _figure_lines(top, integrands)
    lines += [f"## Variance at N = {N}", "",
              "Measured ± one standard error; *analytic* by quadrature where known (CMIS_u, SMIS_1, "
              "CMIS_b); ratio to the measured CMIS_b (the estimators share their random numbers, so "
              "these ratios are sharper than the standard errors suggest). `SMIS_∞` is the analytic "
              "limit of SMIS_n as n → ∞ at the same N (ratio to the analytic CMIS_b; see "
              "`analytic_variances`). It lies below CMIS_b: CMIS_b is optimal among CMIS weightings "
              "(App. A), but SMIS with n > 1 is not a CMIS estimator, and its empirical denominator "
              "removes the technique-selection variance Var_t E[f/p | t] / N. So SMIS_n approaches "
              "CMIS_b from above for small n and can end slightly below it for large n.", ""]
    for integrand, itg in integrands.items():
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
            an = _analytic(variant, case, integrand)
            cells += ["", f"{an['SMIS_inf'] / N:.4e}", f"{an['SMIS_inf'] / an['CMIS_b']:.4f}"]
        lines += ["| SMIS_∞ (limit) | | " + " | ".join(cells) + " |", ""]
    lines += ["## Cost", "",
              "pdf evaluations per technique-sample pair: CMIS_u 2 (p(t), p(x|t)); SMIS_n n "
              "(n² per group of n); CMIS_b 1 (analytic p(x); a quadrature marginal costs its node "
              "count). The study itself evaluates the SMIS denominators in O(n) per group through the "
              "densities' low-rank form (tested equal to the n×n matrix); the counts above are those "
              "of the generic estimator.", ""]
    path.write_text("\n".join(lines))


def output_stem(variant: str) -> str:
    """File stem of a variant's outputs: ``fig2`` for the default, ``fig2_<variant>`` otherwise."""
    _variant(variant)
    return "fig2" if variant == "sinusoid" else f"fig2_{variant}"


def run_fig2(out_dir: Path, realisations: int = DEFAULT_REALISATIONS, seed: int = 0, budgets=None,
             *, workers: int | None = None, variant: str = "sinusoid") -> pd.DataFrame:
    """Run the Fig. 2 study and write ``<stem>_grid.png``, ``<stem>_panel_f.png``, ``<stem>.csv``
    and ``<stem>.md`` under ``out_dir`` (stem :func:`output_stem`); returns the table (see
    :func:`simulate`)."""
    out_dir = Path(out_dir)
    stem = output_stem(variant)
    out_dir.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    df = simulate(realisations, seed, budgets, workers=workers, variant=variant)
    seconds = time.perf_counter() - t0
    df.to_csv(out_dir / f"{stem}.csv", index=False, float_format="%.8g")
    plot_grid(df, out_dir / f"{stem}_grid.png", variant)
    plot_panel_f(df, out_dir / f"{stem}_panel_f.png", variant=variant)
    write_markdown(df, out_dir / f"{stem}.md", realisations=realisations, seed=seed,
                   seconds=seconds, variant=variant)
    return df


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m harness.fig2", description=__doc__.split("\n")[0])
    ap.add_argument("--realisations", type=int, default=DEFAULT_REALISATIONS,
                    help=f"independent realisations at the largest budget (default {DEFAULT_REALISATIONS})")
    ap.add_argument("--out", type=Path, default=Path("results/fig2"), help="output folder")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--workers", type=int, default=None, help="processes (default min(2, cores))")
    ap.add_argument("--variant", choices=list(VARIANTS), default="sinusoid",
                    help="densities: the paper's sinusoids (default) or the triangle-wave variant")
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    run_fig2(args.out, args.realisations, args.seed, workers=args.workers, variant=args.variant)
    print(f"[fig2] wrote {args.out} ({args.variant}) in {time.perf_counter() - t0:.1f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
