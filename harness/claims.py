"""``results/CLAIMS.md``: each claim of the paper (``../shared/paper/CLAIMS.md``) with a measured verdict.

Every verdict is computed here from recorded data, never typed: the results store (sweep rows,
images and references) for the application claims, and the Fig. 2 study's table
(``results/fig2/fig2.csv``, written by :mod:`harness.fig2`) for the variance-study claims. The
metric and the threshold of each claim are fixed in :data:`CLAIMS`, before any run.

Verdicts: **supported** (every tested cell meets the threshold), **partly supported** (some do),
**not supported** (no cell does: the claim is contradicted, or inconclusive at the seeds run;
the measured column's "better" / "worse" counts tell which), **not measured** (the store holds no
cell the claim needs). Comparisons of two methods use the ratio of their mean SMAPE over seeds
with a 95 % confidence interval (delta method on the log ratio, Student t over the seeds); a cell
counts as "better" only when the whole interval lies below 1.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from functools import partial
from pathlib import Path
from typing import Callable

import numpy as np

__all__ = ["Verdict", "Claim", "CLAIMS", "Evidence", "evaluate_claims", "write_claims",
           "ratio_ci", "VERDICTS"]

VERDICTS = ("supported", "partly supported", "not supported", "not measured")
CONFIDENCE = 0.95
BIAS_ALPHA = 0.01           # family-wise level of the seed t-tests (Šidák over the cells tested)
EQUAL_TOL = 0.01            # "coincide" / "within a fraction of a per cent": |ratio − 1| ≤ 1 % ...
EQUAL_Z = 2.0               # ... or within 2 standard errors
COST_TOL = 1.5              # "costs little more": ≤ 1.5× the time per sample of the baseline
CLOSE_TOL = 1.10            # "comes close": SMAPE ≤ 1.10× the brute-force estimator's
FRACTION_OF_COST = 0.5      # "a fraction of its cost": ≤ half its time per sample


@dataclass(frozen=True)
class Verdict:
    """The outcome of one claim: verdict, measured value (text, with its interval) and cells."""

    verdict: str
    measured: str
    cells: tuple[str, ...] = ()


@dataclass(frozen=True)
class Claim:
    """One claim: its id and text (``../shared/paper/CLAIMS.md``), metric, threshold, evaluator."""

    id: str
    section: str
    text: str
    metric: str
    threshold: str
    evaluate: Callable[["Evidence"], Verdict]


@dataclass
class Evidence:
    """What the claims are judged on: the store's ok rows of one profile (a DataFrame), the
    store itself (images, references) and the Fig. 2 table (a DataFrame or None)."""

    rows: object
    store: object = None
    fig2: object = None

    def cell(self, scene: str, method: str, kind: str, value: float):
        df = self.rows
        if df is None or len(df) == 0:
            return df
        m = ((df["scene"] == scene) & (df["method"] == method) & (df["budget_kind"] == kind)
             & np.isclose(df["budget_value"].astype(float), float(value)))
        return df[m]

    def smape(self, scene, method, kind, value) -> np.ndarray:
        c = self.cell(scene, method, kind, value)
        return np.asarray([] if c is None or len(c) == 0 else c["smape"], dtype=np.float64)

    def scenes_with(self, *methods: str, application: str | None = None) -> list[str]:
        df = self.rows
        if df is None or len(df) == 0:
            return []
        if application is not None:
            df = df[df["application"] == application]
        have = df.groupby("scene")["method"].agg(set)
        return sorted(s for s, ms in have.items() if set(methods) <= ms)

    def budgets(self, scene: str, kind: str) -> list[float]:
        df = self.rows
        d = df[(df["scene"] == scene) & (df["budget_kind"] == kind)]
        return sorted(set(d["budget_value"].astype(float)))


# ----- Statistics -----
def ratio_ci(a, b, confidence: float = CONFIDENCE) -> tuple[float, float, float]:
    """Ratio of means ``mean(a)/mean(b)`` and its confidence interval (delta method on the log
    ratio; Student t with the smaller sample's degrees of freedom). NaNs when either has < 2."""
    from scipy import stats
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    if len(a) < 2 or len(b) < 2 or a.mean() <= 0 or b.mean() <= 0:
        return math.nan, math.nan, math.nan
    r = a.mean() / b.mean()
    se = math.sqrt(a.var(ddof=1) / (len(a) * a.mean() ** 2) + b.var(ddof=1) / (len(b) * b.mean() ** 2))
    t = stats.t.ppf(0.5 + confidence / 2, min(len(a), len(b)) - 1)
    return r, r * math.exp(-t * se), r * math.exp(t * se)


def _fmt_ratio(r, lo, hi) -> str:
    return f"{r:.3f} [{lo:.3f}, {hi:.3f}]"


def _grade(n_ok: int, n_cells: int) -> str:
    """All cells meet the threshold: supported; some: partly; none: not supported."""
    if n_cells == 0:
        return "not measured"
    if n_ok == n_cells:
        return "supported"
    return "partly supported" if n_ok > 0 else "not supported"


def _grade_all(n_ok: int, n_cells: int) -> str:
    """For claims that one counter-example refutes (unbiasedness, exact counts)."""
    return "not measured" if n_cells == 0 else ("supported" if n_ok == n_cells else "not supported")


# ----- Evaluators on the store -----
HEAVY_TAIL_MARK = "⚠ heavy tail"


def _tail_note(*cells) -> str:
    """" ⚠ heavy tail (2/3, 0/3 seeds)" when any seed of the cells' renders is flagged
    rare-event-dominated (:func:`harness.report.heavy_tail_counts`), else ""."""
    from .report import heavy_tail_counts
    counts = [heavy_tail_counts(c) for c in cells]
    if not any(k and k[0] for k in counts):
        return ""
    return f" {HEAVY_TAIL_MARK} ({', '.join('–' if k is None else f'{k[0]}/{k[1]}' for k in counts)} seeds)"


def _comparisons(ev: Evidence, ours: tuple[str, ...], theirs: str, kind: str, application: str) -> list:
    """``(label, ratio, lo, hi)`` of mean SMAPE ``ours/theirs`` at every shared ``kind`` budget; the
    label carries :func:`_tail_note` of both cells."""
    out = []
    for m in ours:
        for scene in ev.scenes_with(m, theirs, application=application):
            for v in ev.budgets(scene, kind):
                a, b = ev.smape(scene, m, kind, v), ev.smape(scene, theirs, kind, v)
                r, lo, hi = ratio_ci(a, b)
                if np.isfinite(r):
                    tail = _tail_note(ev.cell(scene, m, kind, v), ev.cell(scene, theirs, kind, v))
                    out.append((f"{scene} {m}/{theirs} {kind}={v:g} ({len(a)}/{len(b)} seeds){tail}", r, lo, hi))
    return out


def _tails(labels) -> str:
    """"; 2 cells ⚠ heavy tail (their ratios rest on rare events)" when any label is flagged."""
    n = sum(HEAVY_TAIL_MARK in x for x in labels)
    return f"; {n} cell{'s' if n > 1 else ''} {HEAVY_TAIL_MARK} (rare-event dominated: read with care)" if n else ""


def _summary(comps: list, n_better: int, n_worse: int) -> str:
    label, r, lo, hi = max(comps, key=lambda c: c[1])
    return (f"{n_better} of {len(comps)} cells better, {n_worse} worse; worst ratio "
            f"{_fmt_ratio(r, lo, hi)} ({label})" + _tails(c[0] for c in comps))


def beats(ev: Evidence, ours: tuple[str, ...], theirs: str, kind: str, application: str) -> Verdict:
    """Each of ``ours`` has lower mean SMAPE than ``theirs`` at every ``kind`` budget (the
    ratio's interval below 1)."""
    comps = _comparisons(ev, ours, theirs, kind, application)
    if not comps:
        return Verdict("not measured", "no cell", ())
    better = sum(hi < 1 for _, _, _, hi in comps)
    worse = sum(lo > 1 for _, _, lo, _ in comps)
    return Verdict(_grade(better, len(comps)), _summary(comps, better, worse),
                   tuple(f"{c[0]}: {_fmt_ratio(*c[1:])}" for c in comps))


def not_worse(ev: Evidence, ours: str, theirs: str, kind: str, application: str) -> Verdict:
    """``ours`` is never significantly worse than ``theirs`` (no ratio interval above 1)."""
    comps = _comparisons(ev, (ours,), theirs, kind, application)
    if not comps:
        return Verdict("not measured", "no cell", ())
    better = sum(hi < 1 for _, _, _, hi in comps)
    worse = sum(lo > 1 for _, _, lo, _ in comps)
    return Verdict(_grade(len(comps) - worse, len(comps)), _summary(comps, better, worse),
                   tuple(f"{c[0]}: {_fmt_ratio(*c[1:])}" for c in comps))


def consistent(ev: Evidence, method: str, application: str, min_slope: float = -0.25) -> Verdict:
    """A biased method is consistent: over the equal-sample budgets, log SMAPE falls with log
    samples at a slope ≤ ``min_slope`` (noise alone gives −0.5; a bias floor flattens it to 0)."""
    cells, slopes = [], []
    for scene in ev.scenes_with(method, application=application):
        vs = ev.budgets(scene, "samples")
        means = [(v, ev.smape(scene, method, "samples", v).mean()) for v in vs]
        means = [(v, m) for v, m in means if np.isfinite(m) and m > 0]
        if len(means) < 2:
            continue
        x, y = np.log([v for v, _ in means]), np.log([m for _, m in means])
        slope = float(np.polyfit(x, y, 1)[0])
        slopes.append(slope)
        cells.append(f"{scene} {method}: SMAPE " + ", ".join(f"{m:.4f}@{v:g}" for v, m in means)
                     + f"; slope {slope:.3f}")
    if not cells:
        return Verdict("not measured", "no scene with two equal-sample budgets", ())
    n_ok = sum(s <= min_slope for s in slopes)
    return Verdict(_grade(n_ok, len(slopes)),
                   f"log-log slope of SMAPE vs samples: {', '.join(f'{s:.3f}' for s in slopes)}", tuple(cells))


def _sample_cells(ev: Evidence, ours: str, theirs: str, application: str):
    """``(scene, budget, ours' rows, theirs' rows)`` of every equal-sample cell where both methods
    have at least two seeds."""
    for scene in ev.scenes_with(ours, theirs, application=application):
        for v in ev.budgets(scene, "samples"):
            a, b = ev.cell(scene, ours, "samples", v), ev.cell(scene, theirs, "samples", v)
            if len(a) >= 2 and len(b) >= 2:
                yield scene, v, a, b


def cheap(ev: Evidence, ours: tuple[str, ...], theirs: str, application: str, tol: float = COST_TOL) -> Verdict:
    """Time per sample of each of ``ours`` ≤ ``tol`` × that of ``theirs`` (equal-sample cells)."""
    cells, ratios = [], []
    for m in ours:
        for scene, v, a, b in _sample_cells(ev, m, theirs, application):
            r, lo, hi = ratio_ci(a["time_per_sample"], b["time_per_sample"])
            ratios.append((r, hi))
            cells.append(f"{scene} {m}/{theirs} at {v:g}: time per sample ratio {_fmt_ratio(r, lo, hi)}")
    if not cells:
        return Verdict("not measured", "no cell", ())
    n_ok = sum(r <= tol for r, _ in ratios)
    return Verdict(_grade(n_ok, len(ratios)),
                   f"time per sample ratio max {max(r for r, _ in ratios):.3f}", tuple(cells))


def close_and_cheaper(ev: Evidence, ours: str, brute: str, application: str) -> Verdict:
    """``ours`` reaches SMAPE ≤ ``CLOSE_TOL`` × ``brute``'s at equal samples, at most
    ``FRACTION_OF_COST`` of its time per sample."""
    cells, n_ok, n = [], 0, 0
    for scene, v, a, b in _sample_cells(ev, ours, brute, application):
        r, lo, hi = ratio_ci(a["smape"], b["smape"])
        c, _, _ = ratio_ci(a["time_per_sample"], b["time_per_sample"])
        n += 1
        n_ok += (r <= CLOSE_TOL) and (c <= FRACTION_OF_COST)
        cells.append(f"{scene} at {v:g}: SMAPE ratio {_fmt_ratio(r, lo, hi)}, cost ratio {c:.3f}")
    if not cells:
        return Verdict("not measured", "no cell", ())
    return Verdict(_grade(n_ok, n), f"{n_ok} of {n} cells close and cheap", tuple(cells))


def unbiased(ev: Evidence, methods: tuple[str, ...], application: str,
             scene_filter: Callable[[str], bool] = lambda s: True) -> Verdict:
    """Seed t-tests (:func:`harness.stats.seed_ttest`: image mean and blocks) of each method's
    largest equal-sample budget against the Mitsuba reference; Šidák level over the cells."""
    from .registry import get_method
    from .stats import seed_ttest
    tests = []
    for m in methods:
        for scene in ev.scenes_with(m, application=application):
            if not scene_filter(scene) or not ev.budgets(scene, "samples"):
                continue
            v = ev.budgets(scene, "samples")[-1]
            c = ev.cell(scene, m, "samples", v)
            if len(c) < 3 or ev.store is None:
                continue
            imgs = np.stack([ev.store.load_image(k) for k in c["key"]])
            ref, ref_var = ev.store.load_reference(c["ref_key"].iloc[0])
            independent = not get_method(m).correlates_pixels
            tests.append((f"{scene} {m} at {v:g}{_tail_note(c)}",
                          seed_ttest(imgs, ref, ref_var, independent_pixels=independent)))
    if not tests:
        return Verdict("not measured", "no cell with 3 seeds and a stored reference", ())
    level = -math.expm1(math.log1p(-BIAS_ALPHA) / len(tests))
    n_ok = sum(min(t.p_mean, t.p_block) >= level for _, t in tests)
    cells = tuple(f"{name}: {t.summary()}" for name, t in tests)
    worst = min(min(t.p_mean, t.p_block) for _, t in tests)
    return Verdict(_grade_all(n_ok, len(tests)),
                   f"{n_ok} of {len(tests)} cells pass (smallest family p {worst:.3g}, level {level:.3g})"
                   + _tails(name for name, _ in tests), cells)


def pass2_cost(ev: Evidence, methods: tuple[str, ...], report: tuple[str, ...], application: str,
               max_ratio: float = 1.0) -> Verdict:
    """Pass 2 (every phase but ``pass1`` and ``prepare``) of each of ``methods`` costs at most
    ``max_ratio`` × its pass 1, at the largest equal-sample budget; ``report``'s methods (the
    per-pixel-ball variants) only list their cost per pixel and sample in shadow rays and SMIS
    pdf evaluations (denominator terms)."""
    cells, n_ok, n = [], 0, 0
    for m in methods + report:
        for scene in ev.scenes_with(m, application=application):
            if not ev.budgets(scene, "samples"):
                continue
            v = ev.budgets(scene, "samples")[-1]
            c = ev.cell(scene, m, "samples", v)
            if "phase_pass1" not in c or not np.all(c["phase_pass1"] > 0):
                continue
            # Phases a method does not have are NaN in the store's union of columns: they cost 0.
            p2 = sum(c[k].fillna(0.0) for k in c.columns
                     if k.startswith("phase_") and k not in ("phase_pass1", "phase_prepare"))
            ratio = float(np.mean(p2 / c["phase_pass1"]))
            per = c["samples"] * c["width"] * c["height"]
            extra = ", ".join(f"{what} {float(np.mean(c[f'counter_{k}'] / per)):.2f}"
                              for k, what in (("shadow_rays", "shadow rays"), ("smis_pdf_evals", "pdf evaluations"))
                              if f"counter_{k}" in c)
            cells.append(f"{scene} {m} at {v:g}: pass 2 / pass 1 = {ratio:.3f}"
                         + (f"; per pixel and sample: {extra}" if extra else ""))
            if m in methods:
                n += 1
                n_ok += ratio <= max_ratio
    if n == 0:
        return Verdict("not measured", "no cell with pass-1 timings", tuple(cells))
    return Verdict(_grade(n_ok, n), f"{n_ok} of {n} cells with pass 2 ≤ {max_ratio:g} × pass 1", tuple(cells))


# ----- Evaluators on the Fig. 2 table -----
def _fig2_at(ev: Evidence, case: str):
    """``{integrand: {estimator: (variance, se, row)}}`` at the largest common budget of a case."""
    f = ev.fig2
    if f is None or len(f) == 0:
        return {}
    d = f[f["case"] == case]
    if d.empty:
        return {}
    n = d.groupby("estimator")["budget"].max().min()
    d = d[d["budget"] == n]
    return {i: {e: (float(r["variance"]), float(r["variance_se"]), r) for e, r in g.set_index("estimator").iterrows()}
            for i, g in d.groupby("integrand")}


def _equal(a, b) -> bool:
    (va, sa), (vb, sb) = a[:2], b[:2]
    return abs(va / vb - 1) <= EQUAL_TOL or abs(va - vb) <= EQUAL_Z * math.hypot(sa, sb)


def _below(a, b) -> bool:
    """``a`` significantly below ``b`` (more than EQUAL_Z combined standard errors)."""
    return b[0] - a[0] > EQUAL_Z * math.hypot(a[1], b[1])


def _smis(est: dict) -> list[tuple[int, str]]:
    return sorted((int(e.split("_")[1]), e) for e in est if e.startswith("SMIS_"))


def fig2_check(ev: Evidence, case: str, test: Callable[[dict], tuple[bool, str]]) -> Verdict:
    data = _fig2_at(ev, case)
    if not data:
        return Verdict("not measured", f"no Fig. 2 rows of case ({case})", ())
    results = {i: test(est) for i, est in data.items()}
    n_ok = sum(ok for ok, _ in results.values())
    cells = tuple(f"{i}, case ({case}): {why}" for i, (_, why) in results.items())
    return Verdict(_grade(n_ok, len(results)), "; ".join(cells), cells)


def _case_b(est):
    b = est["CMIS_b"]
    bad = [e for e in est if not _equal(est[e], b)]
    return not bad, f"all {len(est)} variances within 1 % or 2 SE of CMIS_b" if not bad else f"differ: {bad}"


def _case_c(est):
    b, u = est["CMIS_b"], est["CMIS_u"]
    bad = [e for _, e in _smis(est) if not _equal(est[e], b)]
    worse = _below(b, u)
    return (not bad and worse), (f"CMIS_u/CMIS_b = {u[0] / b[0]:.3f}; SMIS_n equal to CMIS_b: "
                                 f"{'all' if not bad else 'not ' + str(bad)}")


def _monotone(est) -> tuple[bool, list]:
    s = _smis(est)
    ups = [f"{s[k][1]}→{s[k + 1][1]}" for k in range(len(s) - 1) if _below(est[s[k][1]], est[s[k + 1][1]])]
    return not ups, ups


def _case_d(est):
    b, u = est["CMIS_b"], est["CMIS_u"]
    u_worst = all(_below(est[e], u) for e in est if e != "CMIS_u")
    b_best = not any(_below(est[e], b) for e in est if e != "CMIS_b")
    mono, ups = _monotone(est)
    return (u_worst and b_best and mono), (f"CMIS_u worst: {u_worst}; CMIS_b best (none significantly "
                                           f"lower): {b_best}; SMIS_n non-increasing: {mono}{' ' + str(ups) if ups else ''}")


def _case_e(est):
    b = est["CMIS_b"]
    same = _equal(est["CMIS_u"], est["SMIS_1"])
    mono, ups = _monotone(est)
    n, last = _smis(est)[-1]
    r = est[last][0] / b[0]
    close = abs(r - 1) <= EQUAL_TOL or _equal(est[last], b)
    return (same and mono and close), (f"CMIS_u = SMIS_1: {same}; SMIS_n non-increasing: {mono}; "
                                       f"SMIS_{n}/CMIS_b = {r:.4f} (within 1 % or 2 SE: {close})")


def _g1(ev: Evidence) -> Verdict:
    cells, n_ok = [], 0
    for case in ("b", "c", "d", "e"):
        for i, est in _fig2_at(ev, case).items():
            lower = [e for e in est if e != "CMIS_b" and _below(est[e], est["CMIS_b"])]
            n_ok += not lower
            cells.append(f"{i}, case ({case}): "
                         + ("no estimator significantly below CMIS_b" if not lower else f"below CMIS_b: {lower}"))
    if not cells:
        return Verdict("not measured", "no Fig. 2 rows", ())
    return Verdict(_grade(n_ok, len(cells)), f"{n_ok} of {len(cells)} cases", tuple(cells))


def _g2(ev: Evidence) -> Verdict:
    f = ev.fig2
    if f is None or len(f) == 0:
        return Verdict("not measured", "no Fig. 2 rows", ())
    d = f[f["estimator"].str.startswith("SMIS_")]
    z = np.abs(d["mean"] - d["integral"]) / d["mean_se"]
    level = -math.expm1(math.log1p(-BIAS_ALPHA) / max(len(d), 1))
    from scipy import stats
    zcrit = float(stats.norm.isf(level / 2))
    n_ok = int((z <= zcrit).sum())
    return Verdict(_grade_all(n_ok, len(d)),
                   f"{n_ok} of {len(d)} SMIS rows within |z| ≤ {zcrit:.2f} of the integral (max |z| {z.max():.2f})",
                   (f"max |z| row: {d.iloc[int(np.argmax(z.values))][['integrand', 'case', 'estimator', 'budget']].to_dict()}",))


def _f5(ev: Evidence) -> Verdict:
    f = ev.fig2
    if f is None or len(f) == 0:
        return Verdict("not measured", "no Fig. 2 rows", ())
    d = f[f["estimator"].str.startswith("SMIS_")]
    ok = np.isclose(d["pdf_evals_per_sample"].astype(float), d["n"].astype(float))
    return Verdict(_grade_all(int(ok.sum()), len(d)),
                   f"{int(ok.sum())} of {len(d)} SMIS rows count n pdf evaluations per sample (n² per group)",
                   tuple(f"{e}: {p:g} per sample" for e, p in
                         d.groupby("estimator")["pdf_evals_per_sample"].first().items()))


# ----- The claims -----
_R = "path_reuse"
_S = "spectral"
_P = "photon_planes"
_PLANES = ("pp_analytic", "pp_dmis", "pp_smis_jacobian_k2", "pp_smis_all_k2", "pp_smis_all_k4")
_EQ_RATIO = "mean SMAPE ratio over seeds, 95 % CI"

CLAIMS: list[Claim] = [
    Claim("G1", "App. A", "CMIS_b has the lowest variance of all CMIS weightings of a given technique space",
          "Fig. 2 variances at the largest budget, every case and integrand", "no estimator more than 2 SE below CMIS_b",
          _g1),
    Claim("G2", "App. B", "SMIS is unbiased whenever the drawn techniques cover the support of f",
          "Fig. 2: |mean − integral| / SE of every SMIS row", "every row within the Šidák-corrected 1 % z bound", _g2),
    Claim("F1", "§3.5 (b)", "with p(t) constant and one p(x|t), CMIS_u, SMIS_n and CMIS_b coincide",
          "Fig. 2 case (b) variances", "all within 1 % or 2 SE of CMIS_b", partial(fig2_check, case="b", test=_case_b)),
    Claim("F2", "§3.5 (c)", "with p(x|t) independent of t, only CMIS_u differs, and it is worse",
          "Fig. 2 case (c) variances", "SMIS_n within 1 % or 2 SE of CMIS_b; CMIS_u > 2 SE above",
          partial(fig2_check, case="c", test=_case_c)),
    Claim("F3", "§3.5 (d)", "CMIS_u worst, CMIS_b best, SMIS_n improves with n",
          "Fig. 2 case (d) variances", "CMIS_u significantly highest, none significantly below CMIS_b, SMIS_n never "
          "significantly rising", partial(fig2_check, case="d", test=_case_d)),
    Claim("F4", "§3.5 (e, f)", "CMIS_u = SMIS_1; SMIS_n falls monotonically to CMIS_b; at n = 64 within a fraction of a per cent",
          "Fig. 2 case (e) variances", "CMIS_u = SMIS_1 and SMIS_64 = CMIS_b within 1 % or 2 SE; SMIS_n never "
          "significantly rising", partial(fig2_check, case="e", test=_case_e)),
    Claim("F5", "§3, §7", "SMIS_n costs n² pdf evaluations per group; n trades variance for cost",
          "Fig. 2 pdf evaluations per sample", "= n for SMIS_n (n² per group of n)", _f5),
    Claim("R1", "§4", "SMIS path reuse has lower error than path space filtering at equal time",
          f"smis_practical / psf at every equal-time budget ({_EQ_RATIO})", "every interval below 1",
          partial(beats, ours=("smis_practical",), theirs="psf", kind="seconds", application=_R)),
    Claim("R2", "§4", "the practical variant is biased but consistent",
          "log-log slope of SMAPE against equal-sample budgets", "≤ −0.25 on every scene (0 = bias floor)",
          partial(consistent, method="smis_practical", application=_R)),
    Claim("R3", "§4", "path reuse (either estimator) beats plain path tracing at equal time",
          f"smis_practical / pt and smis_exact_groups / pt at every equal-time budget ({_EQ_RATIO})",
          "every interval below 1", partial(beats, ours=("smis_practical", "smis_exact_groups"), theirs="pt",
                                            kind="seconds", application=_R)),
    Claim("R4", "§4 (benchmark criterion)", "pass 2 of grouped SMIS and PSF costs at most one pass 1 at 16–32 neighbours",
          "pass-2 / pass-1 time at the largest equal-sample budget; per-pixel-ball variants report shadow rays and "
          "pdf evaluations per pixel and sample", "≤ 1 for smis_exact_groups and psf",
          partial(pass2_cost, methods=("smis_exact_groups", "psf"), report=("smis_exact", "smis_practical"),
                  application=_R)),
    Claim("S1", "§5", "SMIS over wavelengths beats hero wavelength sampling, most under spiky spectra",
          f"spec_smis / hero_mis at every equal-time budget ({_EQ_RATIO})", "every interval below 1",
          partial(beats, ours=("spec_smis",), theirs="hero_mis", kind="seconds", application=_S)),
    Claim("S2", "§5", "stratified SMIS has no more variance than SMIS with independent wavelengths",
          f"spec_smis / spec_smis_i at every equal-sample budget ({_EQ_RATIO})", "no interval above 1",
          partial(not_worse, ours="spec_smis", theirs="spec_smis_i", kind="samples", application=_S)),
    Claim("S3", "§5", "SMIS with 4 wavelengths comes close to brute-force CMIS at a fraction of its cost",
          "spec_smis / spec_cmis SMAPE and time per sample at equal samples",
          f"SMAPE ratio ≤ {CLOSE_TOL} and cost ratio ≤ {FRACTION_OF_COST}",
          partial(close_and_cheaper, ours="spec_smis", brute="spec_cmis", application=_S)),
    Claim("S4", "§5", "single-wavelength importance sampling beats single-wavelength uniform sampling",
          f"spec_is / spec_uniform at every equal-sample budget ({_EQ_RATIO})", "every interval below 1",
          partial(beats, ours=("spec_is",), theirs="spec_uniform", kind="samples", application=_S)),
    Claim("S5", "§5", "the spectral estimators stay unbiased with dispersion and chromatic media",
          "seed t-tests (mean and 8×8 blocks; variances pooled over pixels, which these estimators keep "
          "independent) at the largest equal-sample budget vs Mitsuba",
          f"every cell passes at family level {BIAS_ALPHA}",
          partial(unbiased, methods=("spec_smis", "spec_smis_i", "spec_cmis", "hero_mis"), application=_S)),
    Claim("P1", "§6", "photon planes are a CMIS estimator; eq. 26 is its analytic orientation weight",
          "seed t-tests of pp_analytic (mean and 8×8 blocks; variances across seeds, n − 1 df: planes "
          "correlate pixels) at the largest equal-plane budget vs Mitsuba volpath",
          f"every cell passes at family level {BIAS_ALPHA}",
          partial(unbiased, methods=("pp_analytic",), application=_P)),
    Claim("P2", "§6", "the balance-heuristic SMIS weight (SMIS-all) has lower variance than the analytic weight",
          f"pp_smis_all_k2 / pp_analytic at every equal-plane budget ({_EQ_RATIO})", "every interval below 1",
          partial(beats, ours=("pp_smis_all_k2",), theirs="pp_analytic", kind="samples", application=_P)),
    Claim("P3", "§6, Fig. 11", "random orientation (ualpha) is the worst of the plane weightings at equal planes",
          f"every other plane method / pp_ualpha at every equal-plane budget ({_EQ_RATIO})", "every interval below 1",
          partial(beats, ours=_PLANES, theirs="pp_ualpha", kind="samples", application=_P)),
    Claim("P4", "§6", "SMIS-Jacobian and SMIS-all cost little more than the analytic weight (k = 2)",
          "time per plane of pp_smis_jacobian_k2 and pp_smis_all_k2 over pp_analytic, equal-plane cells",
          f"≤ {COST_TOL}×", partial(cheap, ours=("pp_smis_jacobian_k2", "pp_smis_all_k2"), theirs="pp_analytic",
                                    application=_P)),
]


def evaluate_claims(evidence: Evidence, claims: list[Claim] = CLAIMS) -> list[tuple[Claim, Verdict]]:
    """Every claim with its verdict; an evaluator that fails gives "not measured" with the error."""
    out = []
    for c in claims:
        try:
            v = c.evaluate(evidence)
        except (KeyError, ValueError, OSError) as e:
            v = Verdict("not measured", f"cannot evaluate: {type(e).__name__}: {e}", ())
        out.append((c, v))
    return out


def _md(s: str) -> str:
    return str(s).replace("|", "\\|").replace("\n", " ")


def render_markdown(results: list[tuple[Claim, Verdict]], *, profile: str, sources: str) -> str:
    lines = [f"# The paper's claims: measured verdicts (profile `{profile}`)", "",
             "Generated by `cmis-bench claims` (`harness/claims.py`) from " + sources
             + "; nothing here is typed by hand. Claims: `../shared/paper/CLAIMS.md`. Metrics and "
             "thresholds were fixed in `harness/claims.py` before the run. Ratios < 1 mean the first "
             "method has the lower error; intervals are 95 % over seeds.", "",
             "| id | section | claim | metric | threshold | measured | verdict |",
             "|---|---|---|---|---|---|---|"]
    for c, v in results:
        lines.append(f"| {c.id} | {_md(c.section)} | {_md(c.text)} | {_md(c.metric)} | {_md(c.threshold)} | "
                     f"{_md(v.measured)} | **{v.verdict}** |")
    counts = {k: sum(v.verdict == k for _, v in results) for k in VERDICTS}
    lines += ["", "Summary: " + ", ".join(f"{n} {k}" for k, n in counts.items())]
    flagged = [c.id for c, v in results if HEAVY_TAIL_MARK in v.measured]
    if flagged:
        lines += ["", f"{HEAVY_TAIL_MARK}: claims {', '.join(flagged)} rest partly on cells whose renders "
                  "are rare-event dominated (Pareto k̂ of the summands, planes' contributions or pixels' "
                  "values in one pass over their block's mean, or the largest summand's share of the "
                  "sum, above threshold in the seeds counted; `transport/tail.py`): their means and "
                  "intervals understate the error."]
    lines += ["", "## Cells", ""]
    for c, v in results:
        lines.append(f"### {c.id}: {v.verdict}")
        lines += [f"- {_md(x)}" for x in v.cells] or ["- (no cell)"]
        lines.append("")
    return "\n".join(lines)


def write_claims(store, path: Path | str = Path("results/CLAIMS.md"), *, profile: str = "paper",
                 fig2_csv: Path | str | None = Path("results/fig2/fig2.csv")) -> Path:
    """Evaluate :data:`CLAIMS` on ``store``'s ok rows of ``profile`` and the Fig. 2 table, and write
    the Markdown table to ``path``."""
    import pandas as pd
    rows = store.read(profile=profile, status="ok")
    fig2 = pd.read_csv(fig2_csv) if fig2_csv is not None and Path(fig2_csv).is_file() else None
    results = evaluate_claims(Evidence(rows=rows, store=store, fig2=fig2))
    sources = (f"the results store `{store.root}` ({len(rows)} ok rows of profile `{profile}`)"
               + (f" and `{fig2_csv}`" if fig2 is not None else ""))
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(render_markdown(results, profile=profile, sources=sources))
    return path
