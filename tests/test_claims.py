"""harness.claims on a tiny synthetic store: each kind of verdict, and its negative twin (the same
store with the claim made false must give "not supported"), plus the written CLAIMS.md."""
from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from harness import claims as C
from harness.store import ResultsStore

SEEDS = 4
RES = 16


def _rows(cells: dict, *, application: str, scene: str = "s1") -> list[dict]:
    """Rows of ``{(method, kind, budget): (smape_mean, time_per_sample)}``, ``SEEDS`` seeds each with
    a ±2 % spread around the mean."""
    out = []
    for (method, kind, value), (smape, tps) in cells.items():
        for i in range(SEEDS):
            out.append(dict(profile="paper", scene=scene, application=application, method=method,
                            budget_kind=kind, budget_value=float(value), seed_index=i, status="ok",
                            smape=smape * (1 + 0.02 * (i - 1.5) / 1.5), time_per_sample=tps,
                            samples=value, key=f"{scene}-{method}-{kind}-{value}-{i}", ref_key="r"))
    return out


def _ev(rows) -> C.Evidence:
    return C.Evidence(rows=pd.DataFrame(rows))


def _claim(cid: str) -> C.Claim:
    return next(c for c in C.CLAIMS if c.id == cid)


# ----- Two-method comparisons at equal time (R1) -----
def _reuse_store(smis: float) -> list[dict]:
    cells = {}
    for t in (5, 20, 60):
        base = 0.1 / np.sqrt(t)
        cells[("psf", "seconds", t)] = (base, 1e-6)
        cells[("smis_practical", "seconds", t)] = (base * smis, 1e-6)
    return _rows(cells, application="path_reuse")


def test_r1_supported_when_smis_beats_psf_everywhere():
    v = _claim("R1").evaluate(_ev(_reuse_store(0.8)))
    assert v.verdict == "supported", v
    assert len(v.cells) == 3 and "0.800" in v.measured


def test_r1_not_supported_when_smis_loses():
    v = _claim("R1").evaluate(_ev(_reuse_store(1.02)))      # 2 % worse: the claim fails
    assert v.verdict == "not supported", v


def test_r1_partly_when_only_some_budgets_win():
    rows = [r for r in _reuse_store(0.8)]
    for r in rows:
        if r["method"] == "smis_practical" and r["budget_value"] == 60:
            r["smape"] *= 1.3
    assert _claim("R1").evaluate(_ev(rows)).verdict == "partly supported"


def test_claim_without_cells_is_not_measured():
    v = _claim("R1").evaluate(_ev(_rows({("pt", "seconds", 5): (0.1, 1e-6)}, application="path_reuse")))
    assert v.verdict == "not measured"


def test_ratio_interval_covers_the_true_ratio():
    rng = np.random.default_rng(1)
    hits = 0
    for _ in range(400):
        a, b = rng.normal(0.8, 0.05, 5), rng.normal(1.0, 0.05, 5)
        _, lo, hi = C.ratio_ci(a, b)
        hits += lo <= 0.8 <= hi
    assert 0.9 <= hits / 400 <= 0.99


# ----- Consistency of a biased method (R2) -----
def _r2(slope: float) -> list[dict]:
    return _rows({("smis_practical", "samples", n): (0.2 * n ** slope, 1e-6) for n in (4, 16, 64)},
                 application="path_reuse")


def test_r2_consistent_slope_is_supported():
    assert _claim("R2").evaluate(_ev(_r2(-0.45))).verdict == "supported"


def test_r2_bias_floor_is_not_supported():
    assert _claim("R2").evaluate(_ev(_r2(-0.05))).verdict == "not supported"


# ----- Cost (P4) and "never worse" (S2) -----
def _p4(cost: float) -> list[dict]:
    cells = {}
    for m, c in (("pp_analytic", 1.0), ("pp_smis_jacobian_k2", cost), ("pp_smis_all_k2", cost)):
        cells[(m, "samples", 40960)] = (0.1, 1e-6 * c)
    return _rows(cells, application="photon_planes")


def test_p4_cheap_weights_supported_and_expensive_not():
    assert _claim("P4").evaluate(_ev(_p4(1.2))).verdict == "supported"
    assert _claim("P4").evaluate(_ev(_p4(2.0))).verdict == "not supported"


def _r4(pass2: float) -> list[dict]:
    rows = _rows({(m, "samples", 64): (0.1, 1e-6) for m in ("smis_exact_groups", "psf", "smis_exact")},
                 application="path_reuse")
    for r in rows:
        r.update(width=RES, height=RES, phase_pass1=1.0, phase_prepare=0.5, phase_smis=pass2,
                 counter_shadow_rays=3.0 * 64 * RES * RES)
        if r["method"] == "psf":               # a phase only one method has: NaN in the others' rows
            r.update(phase_smis=0.0, phase_filter=pass2)
    return rows


def test_r4_pass2_within_one_pass1_and_not():
    v = _claim("R4").evaluate(_ev(_r4(0.8)))
    assert v.verdict == "supported", v
    assert any("smis_exact at 64" in c and "shadow rays 3.00" in c for c in v.cells)
    assert _claim("R4").evaluate(_ev(_r4(1.3))).verdict == "not supported"


def test_s2_not_worse():
    ok = _rows({("spec_smis", "samples", 16): (0.1, 1e-6), ("spec_smis_i", "samples", 16): (0.1, 1e-6)},
               application="spectral")
    bad = _rows({("spec_smis", "samples", 16): (0.12, 1e-6), ("spec_smis_i", "samples", 16): (0.1, 1e-6)},
                application="spectral")
    assert _claim("S2").evaluate(_ev(ok)).verdict == "supported"
    assert _claim("S2").evaluate(_ev(bad)).verdict == "not supported"


# ----- Fig. 2 claims (F4) -----
def _fig2(smis64_over_b: float) -> pd.DataFrame:
    rows = []
    var_b = 1e-3
    ests = {"CMIS_u": 3e-3, "SMIS_1": 3e-3, "SMIS_4": 1.6e-3, "SMIS_16": 1.1e-3,
            "SMIS_64": var_b * smis64_over_b, "CMIS_b": var_b}
    for e, v in ests.items():
        n = int(e.split("_")[1]) if e.startswith("SMIS_") else None
        rows.append(dict(integrand="linear", case="e", estimator=e, n=n, budget=64, variance=v,
                         variance_se=v * 1e-3, mean=0.5, mean_se=1e-4, integral=0.5,
                         pdf_evals_per_sample=n or 2))
    return pd.DataFrame(rows)


def test_f4_supported_when_smis64_is_within_a_per_cent():
    v = _claim("F4").evaluate(C.Evidence(rows=pd.DataFrame(), fig2=_fig2(1.004)))
    assert v.verdict == "supported", v


def test_f4_not_supported_when_smis64_is_2_per_cent_off():
    v = _claim("F4").evaluate(C.Evidence(rows=pd.DataFrame(), fig2=_fig2(1.02)))
    assert v.verdict == "not supported", v


def test_g2_bias_in_fig2_is_caught():
    f = _fig2(1.0)
    assert _claim("G2").evaluate(C.Evidence(rows=pd.DataFrame(), fig2=f)).verdict == "supported"
    f.loc[f["estimator"] == "SMIS_4", "mean"] = 0.5 * 1.02       # 2 % bias, 100 SE
    assert _claim("G2").evaluate(C.Evidence(rows=pd.DataFrame(), fig2=f)).verdict == "not supported"


# ----- Unbiasedness from stored images (P1) and the written file -----
def _pp_store(tmp_path, bias: float) -> ResultsStore:
    store = ResultsStore(tmp_path / "store")
    rng = np.random.default_rng(7)
    ref = np.full((RES, RES, 3), 0.5, np.float32)
    store.put_reference("r", ref, np.full_like(ref, 1e-8))
    for r in _rows({("pp_analytic", "samples", 40960): (0.05, 1e-6)}, application="photon_planes"):
        img = ref * (1 + bias) + rng.normal(0, 0.01, ref.shape).astype(np.float32)
        store.write({**r, "metrics": {"smape": r.pop("smape")}}, img)
    return store


def test_p1_unbiased_images_pass_and_biased_fail(tmp_path):
    good = _pp_store(tmp_path / "a", 0.0)
    v = _claim("P1").evaluate(C.Evidence(rows=good.read(profile="paper", status="ok"), store=good))
    assert v.verdict == "supported", v
    bad = _pp_store(tmp_path / "b", 0.02)
    v = _claim("P1").evaluate(C.Evidence(rows=bad.read(profile="paper", status="ok"), store=bad))
    assert v.verdict == "not supported", v


def test_write_claims_lists_every_claim(tmp_path):
    store = _pp_store(tmp_path, 0.0)
    path = C.write_claims(store, tmp_path / "CLAIMS.md", profile="paper", fig2_csv=None)
    text = path.read_text()
    assert len(C.CLAIMS) >= 10
    for c in C.CLAIMS:
        assert f"| {c.id} |" in text
    assert "**supported**" in text and "**not measured**" in text
    assert "Summary:" in text


@pytest.mark.parametrize("verdict", C.VERDICTS)
def test_verdict_words_are_the_documented_ones(verdict):
    assert verdict in C.__doc__


# ----- Heavy-tail flags reach CLAIMS.md -----
def _plane_store(flag_ours: int) -> list[dict]:
    rows = _rows({("pp_smis_all_k2", "samples", 4096): (0.08, 1e-6), ("pp_analytic", "samples", 4096): (0.1, 1e-6)},
                 application="photon_planes")
    for r in rows:
        r["counter_heavy_tail"] = float(r["method"] == "pp_smis_all_k2" and r["seed_index"] < flag_ours)
    return rows


def test_heavy_tailed_cells_are_flagged_in_cells_summary_and_page():
    results = C.evaluate_claims(_ev(_plane_store(2)), [_claim("P2")])
    (_, v), = results
    assert C.HEAVY_TAIL_MARK in v.cells[0] and "(2/4, 0/4 seeds)" in v.cells[0]
    assert "1 cell " + C.HEAVY_TAIL_MARK in v.measured
    md = C.render_markdown(results, profile="paper", sources="a test")
    assert f"{C.HEAVY_TAIL_MARK}: claims P2" in md


def test_unflagged_cells_carry_no_mark():
    results = C.evaluate_claims(_ev(_plane_store(0)), [_claim("P2")])
    (_, v), = results
    assert v.verdict == "supported"
    assert C.HEAVY_TAIL_MARK not in v.measured + "".join(v.cells)
    assert C.HEAVY_TAIL_MARK not in C.render_markdown(results, profile="paper", sources="a test")


# ----- The tables' cost breakdown (harness.report.cost_breakdown) -----
def test_cost_breakdown_splits_phases_and_counts_work_per_pixel():
    from harness.report import cost_breakdown
    rows = _r4(0.8)
    for r in rows:
        r.update(sample_unit="spp", counter_rays=10.0 * 64 * RES * RES)
    md = cost_breakdown(pd.DataFrame(rows))
    head = next(line for line in md.splitlines() if line.startswith("| method"))
    assert "pass1 (ms/spp)" in head and "smis (ms/spp)" in head and "filter (ms/spp)" in head
    cols = [c.strip() for c in head.strip("|").split("|")]
    psf = next(line for line in md.splitlines() if line.startswith("| psf "))
    cells = dict(zip(cols, (c.strip() for c in psf.strip("|").split("|"))))
    # pass 1 of 1 s over 64 spp, PSF's filter 0.8 s, no SMIS phase; 10 rays and 3 shadow rays per pixel and spp
    assert cells["pass1 (ms/spp)"] == "15.6" and cells["filter (ms/spp)"] == "12.5" and cells["smis (ms/spp)"] == "0"
    assert cells["rays / pixel / spp"] == "10" and cells["shadow rays / pixel / spp"] == "3"
    assert cost_breakdown(pd.DataFrame(_rows({("pt", "samples", 4): (0.1, 1e-6)}, application="pt"))) == ""
