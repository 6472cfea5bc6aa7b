"""Tests of the spectral application (issue 6): Mitsuba's spectral conventions, the wavelength pdf,
the spectral path tracer and the six methods.

Statistical tests use fixed seeds. Chi-square tests run at significance 0.01 (Šidák-corrected
over the tests of one function); block z-tests use ``harness.stats.block_ztest`` at a family
false-alarm rate α = 0.01 per image. With fixed seeds a test either always passes or always fails;
the stated rates are the chance that a correct implementation would have drawn a failing seed.
"""
from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest
from scipy import stats

from transport import spectra as S

ROOT = Path(__file__).resolve().parents[1]
SCENES = ROOT / "scenes" / "spectral"
CACHE = ROOT / "cache" / "refs"


@pytest.fixture(scope="module")
def mi_spectral():
    mi = pytest.importorskip("mitsuba")
    mi.set_variant("scalar_spectral")
    return mi


def _chi2_1d(samples, cdf, edges, *, significance=0.01, test_count=1, min_expected=5.0):
    """Pearson chi-square of 1-D ``samples`` against the distribution with CDF ``cdf`` on ``edges``;
    cells with small expected counts are pooled with their right neighbour."""
    n = len(samples)
    obs = np.histogram(samples, bins=edges)[0].astype(float)
    exp = n * np.diff(cdf(edges))
    po, pe, acc_o, acc_e = [], [], 0.0, 0.0
    for o, e in zip(obs, exp):
        acc_o += o
        acc_e += e
        if acc_e >= min_expected:
            po.append(acc_o)
            pe.append(acc_e)
            acc_o = acc_e = 0.0
    if acc_e > 0 or acc_o > 0:
        if pe:
            po[-1] += acc_o
            pe[-1] += acc_e
        else:
            po.append(acc_o)
            pe.append(acc_e)
    po, pe = np.array(po), np.array(pe)
    stat = np.sum((po - pe) ** 2 / pe)
    p = stats.chi2.sf(stat, max(len(pe) - 1, 1))
    level = 1.0 - (1.0 - significance) ** (1.0 / test_count)
    return p > level, p


# ------------------------------------------------------------------------------------------------
# 1. Mitsuba's spectral conventions
# ------------------------------------------------------------------------------------------------

def test01_jakob_hanika_matches_mitsuba(mi_spectral):
    mi = mi_spectral
    rng = np.random.default_rng(7)
    rgb = np.concatenate([rng.random((200, 3)), [[0, 0, 0], [1, 1, 1], [0.5, 0.5, 0.5], [1, 0, 0],
                                                   [0, 0, 0.3], [1.2, 0.5, -0.1], [0.3, 0.3, 0.1]]])
    ours = S.srgb_model_fetch(rgb)
    theirs = np.array([np.array(mi.srgb_model_fetch(mi.ScalarColor3f(*map(float, c)))) for c in rgb])
    # Mitsuba interpolates in float32: coefficients agree to ~1e-4 relative
    assert np.all(np.abs(ours - theirs) <= 2e-4 * np.maximum(1.0, np.abs(theirs)))
    lam = np.array([360.0, 455.5, 550.0, 830.0])
    s_ours = S.srgb_model_eval(ours, lam)
    s_mi = np.array([np.array(mi.srgb_model_eval(mi.ScalarVector3f(*map(float, c)), mi.Spectrum(*lam)))
                     for c in theirs])
    # Evaluation itself is exact (float32 rounding only) ...
    assert np.abs(S.srgb_model_eval(theirs, lam) - s_mi).max() < 2e-6
    # ... and fetch + eval, with Mitsuba's float32 trilinear interpolation, within 5e-4 reflectance.
    assert np.abs(s_ours - s_mi).max() < 5e-4


def test02_cie_tables_and_film_match_mitsuba(mi_spectral):
    mi = mi_spectral
    rng = np.random.default_rng(3)
    lam = rng.uniform(350.0, 840.0, 40)
    xyz = np.array([np.array(mi.cie1931_xyz(float(l))) for l in lam])
    assert np.abs(S.cie1931_xyz(lam) - xyz).max() < 2e-6
    d65 = np.array([float(mi.cie_d65(float(l))) for l in lam])
    assert np.abs(S.cie_d65(lam) - d65).max() < 1e-6
    # Film conversion of one sample with unit weights equals mi.spectrum_to_srgb.
    for _ in range(5):
        l4 = rng.uniform(360.0, 830.0, 4)
        L4 = rng.uniform(0.0, 5.0, 4)
        theirs = np.array(mi.spectrum_to_srgb(mi.Spectrum(*L4), mi.Spectrum(*l4)))
        ours = S.spectrum_to_srgb(L4[None], l4[None], np.ones((1, 4)))[0]
        assert np.allclose(ours, theirs, rtol=1e-5, atol=1e-7)


def test03_emitter_spectra_match_mitsuba(mi_spectral):
    """RGB/float emitters are D65-scaled Jakob-Hanika spectra; irregular spectra are used as is."""
    mi = mi_spectral
    lam = np.array([380.0, 450.0, 551.3, 700.0, 825.0])
    cases = [({"type": "rgb", "value": [18.387, 13.9873, 6.75357]}, S.emitter_spectrum_from_rgb([18.387, 13.9873, 6.75357])),
             (3.0, S.emitter_spectrum_from_rgb(3.0)),
             ({"type": "irregular", "wavelengths": "400, 550, 551, 700", "values": "1, 5, 0, 2"},
              S.IrregularSpectrum([400, 550, 551, 700], [1, 5, 0, 2]))]
    for rad, ours in cases:
        em = mi.load_dict({"type": "rectangle", "emitter": {"type": "area", "radiance": rad}}).emitter()
        rebuilt = S.spectrum_from_mitsuba_params(dict(mi.traverse(em)), "radiance")
        for l4 in (lam[:4], lam[1:]):
            si = mi.SurfaceInteraction3f()
            si.wi = mi.Vector3f(0, 0, 1)
            si.wavelengths = mi.Spectrum(*l4)
            theirs = np.array(em.eval(si))
            assert np.allclose(ours.eval(l4), theirs, rtol=5e-4, atol=1e-6), rad
            assert np.allclose(rebuilt.eval(l4), theirs, rtol=5e-4, atol=1e-6), rad


def test04_mitsuba_wavelength_sampler(mi_spectral):
    mi = mi_spectral
    m = S.MitsubaWavelengthPdf()
    u = np.linspace(0.0, 0.999, 17)
    lam, pdf = m.sample(u)
    ref = np.array([float(mi.sample_rgb_spectrum(float(x))[0]) for x in u])
    assert np.abs(lam - ref).max() < 1e-3                      # Mitsuba evaluates in float32
    assert np.allclose(pdf, [float(mi.pdf_rgb_spectrum(float(l))) for l in lam], rtol=1e-5)
    assert np.allclose(m.cdf(lam), u, atol=1e-12)
    # Mitsuba's shifted stratification: u_i = u + i/4 mod 1
    lam4, _ = m.sample_stratified(np.array([0.1]), 4)
    assert np.allclose(lam4[0], [424.34293, 507.33267, 571.9361, 657.5007], atol=2e-3)


# ------------------------------------------------------------------------------------------------
# 2. The wavelength pdf p(λ) ∝ sensor response × light mixture
# ------------------------------------------------------------------------------------------------

def _stiff_spectra():
    return {
        "F11": S.cie_fluorescent("FL11"),
        "line_1nm": S.line_spectrum(550.0, 1.0, 100.0),
        "mostly_zero": S.IrregularSpectrum([600.0, 605.0, 640.0, 645.0], [0.0, 3.0, 3.0, 0.0]),
        "D65_rgb": S.emitter_spectrum_from_rgb([1.0, 0.8, 0.6]),
    }


@pytest.mark.parametrize("name", ["F11", "line_1nm", "mostly_zero", "D65_rgb", "mixture"])
def test05_wavelength_pdf_chi2(name):
    sp = _stiff_spectra()
    lights = list(sp.values()) if name == "mixture" else [sp[name]]
    pdf = S.WavelengthPdf.from_spectra(lights)
    rng = np.random.default_rng(11)
    lam, p = pdf.sample(rng.random(200_000))
    assert np.all((lam >= 360) & (lam <= 830)) and np.all(p > 0)
    assert np.array_equal(p, pdf.pdf(lam))                      # returned pdf is the pdf of the sample
    # Bins: a uniform 2 nm grid refined at the spectrum nodes (resolves the 1 nm line).
    edges = np.unique(np.concatenate([np.linspace(360, 830, 236)] + [s.nodes for s in lights]))
    edges = edges[(edges >= 360) & (edges <= 830)]
    ok, pval = _chi2_1d(lam, pdf.cdf, edges, test_count=5)
    assert ok, f"chi-square p = {pval:.3g}"
    # The pdf integrates to 1.
    grid = np.unique(np.concatenate([np.linspace(360, 830, 47001), pdf.edges]))
    mid = 0.5 * (grid[1:] + grid[:-1])
    assert abs(np.sum(pdf.pdf(mid) * np.diff(grid)) - 1.0) < 1e-9


def test06_wavelength_pdf_chi2_mitsuba_and_stratified():
    """Mitsuba's warp, and each lane of the stratified / iid / hero draws, is distributed as p."""
    rng = np.random.default_rng(5)
    edges = np.linspace(360, 830, 236)
    m = S.MitsubaWavelengthPdf()
    ok, p = _chi2_1d(m.sample(rng.random(100_000))[0], m.cdf, edges, test_count=4)
    assert ok, p
    pdf = S.WavelengthPdf.from_spectra([S.cie_fluorescent("FL2")])
    lam, plam = pdf.sample_stratified(rng.random(100_000), 4)
    assert lam.shape == (100_000, 4) and np.array_equal(plam, pdf.pdf(lam))
    ok, p = _chi2_1d(lam[:, 2], pdf.cdf, edges, test_count=4)   # a secondary lane
    assert ok, p
    # Stratification: the lanes' primary samples are u + j/4 mod 1.
    u = pdf.cdf(lam)
    du = np.mod(u[:, 1:] - u[:, :1], 1.0)
    assert np.allclose(du, [0.25, 0.5, 0.75], atol=1e-9)
    lam_i, _ = pdf.sample_iid(rng.random((100_000, 4)))
    ok, p = _chi2_1d(lam_i[:, 3], pdf.cdf, edges, test_count=4)
    assert ok, p
    # Hero rotation (Wilkie et al.): equidistant in λ, wrapping within [360, 830].
    lam_h = pdf.rotate_hero(np.array([400.0, 800.0]), 4)
    assert np.allclose(lam_h, [[400.0, 517.5, 635.0, 752.5], [800.0, 447.5, 565.0, 682.5]])
    u_unif = S.WavelengthPdf.uniform()
    h = u_unif.rotate_hero(u_unif.sample(rng.random(100_000))[0], 4)[:, 1]
    ok, p = _chi2_1d(h, u_unif.cdf, edges, test_count=4)
    assert ok, p


def test07_wavelength_pdf_coverage():
    """p(λ) > 0 wherever sensor response × some light spectrum > 0 (unbiasedness, paper Eq. 8b)."""
    sp = list(_stiff_spectra().values())
    pdf = S.WavelengthPdf.from_spectra(sp)
    grid = np.unique(np.concatenate([np.linspace(360, 830, 94001)] + [s.nodes for s in sp]))
    need = np.zeros(grid.shape, bool)
    for s in sp:
        need |= (s.eval(grid) * S.sensor_response(grid)) > 0
    assert need.any() and np.all(pdf.pdf(grid)[need] > 0)
    # Without the uniform share the pdf follows the product: 0 where every light is 0 ...
    line = S.line_spectrum(550.0, 1.0)
    strict = S.WavelengthPdf.from_spectra([line], uniform_share=0.0)
    assert strict.pdf(np.array([500.0, 700.0])).max() == 0.0
    # ... yet still positive inside the line, which it resolves (almost all mass within ±0.5 nm).
    lam, _ = strict.sample(np.random.default_rng(1).random(10_000))
    assert np.all(np.abs(lam - 550.0) <= 0.5)
    assert strict.pdf(np.array([549.8, 550.0, 550.2])).min() > 0


def test08_wavelength_pdf_rejects_bad_input():
    with pytest.raises(ValueError, match="uniform_share must be in"):
        S.WavelengthPdf.from_spectra([], uniform_share=1.5)
    with pytest.raises(ValueError, match="strictly increasing"):
        S.IrregularSpectrum([500, 400], [1, 1])
    with pytest.raises(ValueError, match="zero total mass"):
        S.WavelengthPdf([360, 830], [0.0])
    with pytest.raises(ValueError, match="unknown CIE fluorescent illuminant"):
        S.cie_fluorescent("FL99")
