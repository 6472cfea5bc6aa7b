"""Tests of the spectral application: Mitsuba's spectral conventions, the wavelength pdf,
the spectral path tracer and the spectral methods.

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

from chi2 import chi2_1d
from harness.metrics import luminance
from transport import spectra as S

ROOT = Path(__file__).resolve().parents[1]
SCENES = ROOT / "scenes" / "spectral"
CACHE = ROOT / "cache" / "refs"


@pytest.fixture(scope="module")
def mi_spectral():
    import mitsuba as mi
    mi.set_variant("scalar_spectral")
    return mi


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
    ok, pval = chi2_1d(lam, pdf.cdf, edges, test_count=5)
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
    ok, p = chi2_1d(m.sample(rng.random(100_000))[0], m.cdf, edges, test_count=4)
    assert ok, p
    pdf = S.WavelengthPdf.from_spectra([S.cie_fluorescent("FL2")])
    lam, plam = pdf.sample_stratified(rng.random(100_000), 4)
    assert lam.shape == (100_000, 4) and np.array_equal(plam, pdf.pdf(lam))
    ok, p = chi2_1d(lam[:, 2], pdf.cdf, edges, test_count=4)   # a secondary lane
    assert ok, p
    # Stratification: the lanes' primary samples are u + j/4 mod 1.
    u = pdf.cdf(lam)
    du = np.mod(u[:, 1:] - u[:, :1], 1.0)
    assert np.allclose(du, [0.25, 0.5, 0.75], atol=1e-9)
    lam_i, _ = pdf.sample_iid(rng.random((100_000, 4)))
    ok, p = chi2_1d(lam_i[:, 3], pdf.cdf, edges, test_count=4)
    assert ok, p
    # Hero rotation (Wilkie et al.): equidistant in λ, wrapping within [360, 830].
    lam_h = pdf.rotate_hero(np.array([400.0, 800.0]), 4)
    assert np.allclose(lam_h, [[400.0, 517.5, 635.0, 752.5], [800.0, 447.5, 565.0, 682.5]])
    u_unif = S.WavelengthPdf.uniform()
    h = u_unif.rotate_hero(u_unif.sample(rng.random(100_000))[0], 4)[:, 1]
    ok, p = chi2_1d(h, u_unif.cdf, edges, test_count=4)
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


# ------------------------------------------------------------------------------------------------
# 3. Rendering: parity with Mitsuba's spectral variants, unbiasedness of every method, stiff cases
# ------------------------------------------------------------------------------------------------
# Resolutions are tiny (16×16) so the file stays well under 90 s; references are rendered once
# and cached in cache/refs (harness.references). Each block z-test has family false-alarm rate
# α = 0.01 (Šidák over blocks × channels).

RES = {"width": 16, "height": 16}
ALPHA = 0.01


def _ref(path, *, spp, integrator=None, params=None, dispersive=False):
    # At most 4096 spp per pass: Mitsuba's LLVM variant holds every lane of a pass in memory.
    passes = max(4, spp // 4096)
    if dispersive:
        from harness.spectral_refs import render_dispersive_reference
        return render_dispersive_reference(path, spp=spp, passes=passes, params={**RES, **(params or {})},
                                           integrator=integrator, cache_dir=CACHE)
    from harness.references import render_reference
    return render_reference(path, spp=spp, passes=passes, variant="spectral", integrator=integrator,
                            params={**RES, **(params or {})}, cache_dir=CACHE)


def _scene(path, params=None, source=None):
    from transport.spectral import load_spectral_scene
    return load_spectral_scene(path, params={**RES, **(params or {})}, source=source)


def _render(scene, method, spp, *, seed=0, per_pass=None, **options):
    from harness.registry import get_method
    from transport.result import Budget
    per_pass = per_pass or max(1, spp // 8)
    return get_method(method).make(samples_per_pass=per_pass, **options).render(scene, Budget(samples=spp), seed=seed)


#: Factor of the block test's negative twin: the block where the test is most sensitive (largest
#: reference mean over the render's standard error) this much too bright must fail. These block
#: tests are weak: at their budgets 2 % of the whole image is far below their power, and so is
#: x1.5 in the directly seen lamp's block (F11's lines make it the noisiest). The image-mean tests
#: over seeds (test16, test24, test32, the [[bias]] checks), each with a x1.02 twin, test 2 %.
BLOCK_TWIN = 1.5


def _check(result, ref, *, block=4, label=""):
    """Block z-test of a render against the reference, and its negative twin: the same render
    with its most sensitive block x BLOCK_TWIN fails it."""
    from harness.stats import block_ztest
    img = result.image.astype(np.float64)
    assert np.all(np.isfinite(img)) and result.counters.get("nonfinite_pixels", 0) == 0, label
    z = block_ztest(img, result.variance, ref.image, ref.variance, block=block, alpha=ALPHA)
    assert z.passed, f"{label}: {z.n_failed} of {z.n_tests} block tests failed (worst p = {z.worst_p:.2e})"
    _assert_block_twin_fails(img, result.variance, ref, block=block, label=label)
    return z


def _assert_block_twin_fails(img, img_var, ref, *, block, label=""):
    """The negative twin of a block test: ``img`` with its most sensitive block x BLOCK_TWIN (its
    variance x BLOCK_TWIN²) fails the same test against ``ref``."""
    from harness.stats import block_reduce, block_ztest
    img = np.asarray(img, np.float64)
    ref_sum, _ = block_reduce(ref.image.astype(np.float64), block)
    var_sum, _ = block_reduce(np.asarray(img_var, np.float64) + ref.variance, block)
    snr = (ref_sum / np.sqrt(np.maximum(var_sum, 1e-300))).max(axis=-1)
    by, bx = np.unravel_index(int(np.argmax(snr)), snr.shape)
    twin, twin_var = img.copy(), np.array(img_var, np.float64)
    rows, cols = slice(by * block, (by + 1) * block), slice(bx * block, (bx + 1) * block)
    twin[rows, cols] *= BLOCK_TWIN
    twin_var[rows, cols] *= BLOCK_TWIN ** 2
    zt = block_ztest(twin, twin_var, ref.image, ref.variance, block=block, alpha=ALPHA)
    assert not zt.passed, f"{label}: block ({by * block}, {bx * block}) x{BLOCK_TWIN} passes (worst p = {zt.worst_p:.2e})"


def _block_smape(a, b, block=8):
    """SMAPE (no factor 2) of block-mean luminance: a converged-image comparison."""
    H, W = a.shape[:2]
    am = luminance(a).reshape(H // block, block, W // block, block).mean(axis=(1, 3))
    bm = luminance(b).reshape(H // block, block, W // block, block).mean(axis=(1, 3))
    return float(np.mean(np.abs(am - bm) / (np.abs(am) + np.abs(bm))))


CHECKER = SCENES / "checker_fl11.xml"
GLASS = SCENES / "glass_dispersion.xml"
MEDIUM = SCENES / "chromatic_medium.xml"
VOLPATHMIS = {"type": "volpathmis", "max_depth": -1}


@pytest.fixture(scope="module")
def checker():
    return _scene(CHECKER), _ref(CHECKER, spp=4096)


def test10_parity_fluorescent_chart(checker):
    """Our spectral PT with Mitsuba's own wavelength sampler against llvm_ad_spectral (CIE F11 lamp).

    The SMAPE check's noise (4 block means against a 4096-spp reference) spreads widely over
    seeds: at 512 spp seeds 0-5 gave 0.0084-0.0130 (half of them above 0.01), at 1024 spp
    0.0019-0.0105 (one above; seed 0: 0.0077), measured; hence 1024 spp."""
    scene, ref = checker
    r = _render(scene, "spec_smis", 1024, pdf="mitsuba", per_pass=64)
    _check(r, ref, label="checker parity")
    # Converged comparison on 8x8-block means (64k paths per block): SMAPE < 1 %.
    assert _block_smape(r.image.astype(np.float64), ref.image) < 0.01


@pytest.mark.parametrize("method,spp", [("spec_uniform", 256), ("spec_is", 256), ("hero_mis", 128),
                                        ("hero_uniform", 128), ("spec_smis", 128), ("spec_smis_i", 128),
                                        ("spec_cmis", 128)])
def test11_every_method_unbiased(checker, method, spp):
    scene, ref = checker
    _check(_render(scene, method, spp, seed=1), ref, label=method)


def test12_smis_beats_hero_under_spiky_light(checker):
    """The paper's claim, on the F11 chart at equal samples: SMIS has lower error than HeroMIS
    (hero from p(λ), and Wilkie et al.'s uniform hero) and single-wavelength spectral IS."""
    scene, ref = checker
    err = {m: float(np.mean((_render(scene, m, 64, seed=2).image - ref.image) ** 2))
           for m in ("hero_mis", "hero_uniform", "spec_is", "spec_smis")}
    assert all(err["spec_smis"] < err[m] for m in ("hero_mis", "hero_uniform", "spec_is")), err


def test13_medium_parity_volpathmis():
    """Chromatic medium (σt ~54x across λ) against Mitsuba volpathmis (llvm_ad_spectral)."""
    scene = _scene(MEDIUM)
    ref = _ref(MEDIUM, spp=2048, integrator=VOLPATHMIS)
    assert scene.__dict__["_spectral_view"].chromatic_media
    _check(_render(scene, "spec_smis", 256, pdf="mitsuba", per_pass=32), ref, label="medium parity")
    _check(_render(scene, "hero_mis", 128, seed=4), ref, label="medium hero")


def test14_dispersive_plugin_equals_stock_at_zero_dispersion(tmp_path):
    """harness.spectral_refs' Python BSDF reduces to Mitsuba's dielectric at B = 0 (NOTES §5.4)."""
    from harness.stats import block_ztest
    f = _variant_xml(tmp_path, GLASS, cauchy_b=0.0)
    disp = _ref(f, spp=1024, dispersive=True)
    stock = _ref(f, spp=1024, params={"cauchy_a": 1.5})
    z = block_ztest(disp.image, disp.variance, stock.image, stock.variance, block=4, alpha=ALPHA)
    assert z.passed
    _assert_block_twin_fails(disp.image, disp.variance, stock, block=4, label="dispersive B = 0")


def test15_dispersion_parity():
    """Dispersive glass (Cauchy B = 0.03 µm²) against the Python-BSDF Mitsuba reference."""
    scene = _scene(GLASS)
    assert scene.__dict__["_spectral_view"].dispersive
    ref = _ref(GLASS, spp=2048, dispersive=True)
    _check(_render(scene, "spec_smis", 256, seed=5), ref, label="dispersion smis")
    _check(_render(scene, "hero_mis", 256, seed=6), ref, label="dispersion hero")


def _variant_xml(tmp_path, src, *, cauchy_b=None, sigma_t_spd=None):
    """A copy of a generated scene with another Cauchy B default or an explicit σt spectrum."""
    text = src.read_text()
    if cauchy_b is not None:
        text = re.sub(r'(name="cauchy_b__glass" value=")[^"]*"', rf'\g<1>{cauchy_b}"', text)
    if sigma_t_spd is not None:
        text = text.replace('<rgb name="sigma_t" value="0, 0.02, 1"/>',
                            f'<spectrum name="sigma_t" value="{sigma_t_spd}"/>')
        text = text.replace('<float name="scale" value="$sigma_t_scale"/>', '<float name="scale" value="1"/>')
        text = text.replace('<default name="sigma_t_scale" value="4"/>', "")
    text = text.replace('value="meshes/', f'value="{src.parent.as_posix()}/meshes/')
    out = tmp_path / src.name
    out.write_text(text)
    return out


STIFF_LIGHTS = {
    "line_1nm": "549.5:0, 550:4000, 550.5:0",
    "mostly_zero": "600:0, 605:60, 640:60, 645:0",
}

# (method, seeds, spp, twin) of the image-mean checks, sized for a relative standard error ≲ 0.6 %
# so that the ×1.02 twin fails. Uniform wavelengths find the 1 nm line on under 1 % of paths: at
# 8 × 128 spp their standard error is 3–7 %, and 2 % would take ~100× the samples, so their twins
# are ×1.25 (hero_uniform) and ×1.5 (spec_uniform), several standard errors away.
# Mitsuba's wavelength sampler does not follow the light either: the 1 nm line's reference needs
# 16× the samples for its own standard error to stay below the renders'.
STIFF_REF_SPP = {"line_1nm": 65536, "mostly_zero": 4096}
STIFF_MEAN_BUDGETS = {
    "line_1nm": [("spec_uniform", 8, 128, 1.5), ("hero_uniform", 8, 128, 1.25), ("spec_is", 8, 256, 1.02),
                 ("spec_smis_i", 8, 256, 1.02), ("spec_cmis", 8, 64, 1.02)],
    "mostly_zero": [("spec_uniform", 8, 512, 1.02), ("hero_uniform", 8, 128, 1.02), ("spec_is", 4, 128, 1.02),
                    ("spec_smis_i", 4, 128, 1.02), ("spec_cmis", 8, 32, 1.02)],
}


@pytest.fixture(scope="module")
def stiff_hidden(tmp_path_factory):
    """The F11 chart with ``hide_emitters``, lit by each stiff spectrum: every pixel is lit only
    through the chart, so the image mean is precise enough at a few hundred spp for 2 % to show."""
    chart = _integrator_variant(tmp_path_factory.mktemp("stiff"), CHECKER, hide_emitters=True)
    return {light: (_scene(chart, {"light_spd": spd}), _ref(chart, spp=STIFF_REF_SPP[light], params={"light_spd": spd}))
            for light, spd in STIFF_LIGHTS.items()}


@pytest.mark.parametrize("light", sorted(STIFF_LIGHTS))
def test16_stiff_light_spectra(light, stiff_hidden):
    """A 1 nm line and a spectrum zero over most of the range. SMIS and HeroMIS (hero from p(λ))
    pass the block z-test with the lamp in view; every method, uniform-hero HeroMIS included
    (it finds the 1 nm line on ~1 % of paths, too heavy-tailed per pixel for a block test), has an
    unbiased image mean over seeds with the lamp hidden, and the same renders scaled by the
    budget table's twin factor fail."""
    params = {"light_spd": STIFF_LIGHTS[light]}
    scene = _scene(CHECKER, params)
    ref = _ref(CHECKER, spp=4096, params=params)
    _check(_render(scene, "spec_smis", 128, seed=7), ref, label=f"{light} smis")
    _check(_render(scene, "hero_mis", 128, seed=8), ref, label=f"{light} hero p(λ)")
    hidden, hidden_ref = stiff_hidden[light]
    for m, seeds, spp, twin in STIFF_MEAN_BUDGETS[light]:
        results = [_render(hidden, m, spp, seed=160 + k) for k in range(seeds)]
        assert all(np.all(np.isfinite(r.image)) for r in results), f"{light} {m}: non-finite pixels"
        ok, z = _mean_ztest_over_seeds(results, hidden_ref)
        assert ok, f"{light} {m}: z = {np.round(z.z, 2)}, relative s.e. {np.round(z.std_err / z.mean, 4)}"
        ok_twin, z_twin = _mean_ztest_over_seeds(results, hidden_ref, scale=twin)
        assert not ok_twin, f"{light} {m}: negative twin (×{twin}) passed, z = {np.round(z_twin.z, 2)}"


def test17_stiff_sigma_t_six_decades(tmp_path):
    """σt from 1e3 to 1e-3 across the spectrum (explicit spectrum): finite and unbiased."""
    spd = "360:1000, 420:100, 480:10, 540:1, 600:0.1, 660:0.01, 720:0.001, 830:0.001"
    src = _variant_xml(tmp_path, MEDIUM, sigma_t_spd=spd)
    scene = _scene(src)
    md = scene.__dict__["_spectral_view"].media[0]
    st = md.sigma_t.eval(np.array([360.0, 830.0]))
    assert np.allclose(st, [1000.0, 0.001])
    ref = _ref(src, spp=2048, integrator=VOLPATHMIS)
    r = _render(scene, "spec_smis", 256, seed=10)
    assert r.counters.get("invalid_samples", 0) == 0
    _check(r, ref, label="sigma_t 1e-3..1e3 smis")


@pytest.mark.parametrize("case", ["total_internal_reflection", "strong_dispersion"])
def test18_stiff_glass(tmp_path, case):
    """η = 2.4 (frequent total internal reflection) and B = 0.3 µm² (very strong dispersion)."""
    if case == "total_internal_reflection":
        src, params = GLASS, {"cauchy_a": 2.4}
    else:
        src, params = _variant_xml(tmp_path, GLASS, cauchy_b=0.3), {}
    scene = _scene(src, params)
    ref = _ref(src, spp=2048, params=params, dispersive=True)
    r = _render(scene, "spec_smis", 256, seed=11)
    assert r.counters.get("invalid_samples", 0) == 0
    _check(r, ref, label=case)


def test19_spectral_bookkeeping_zero_after_dispersive_refraction():
    """A dispersive refraction keeps only the wavelengths whose index equals λ_0's (f = pdf = 0)."""
    from transport.spectral.bsdf import SpectralDielectric
    bsdf = SpectralDielectric(1.5, 0.05)
    n = 1000
    wi = np.tile([[0.3, 0.0, np.sqrt(1 - 0.09)]], (n, 1))
    lam = np.tile([[450.0, 550.0, 650.0, 450.0]], (n, 1))
    bs = bsdf.sample(wi, np.linspace(0, 1, n, endpoint=False), np.zeros((n, 2)), lam)
    refr = bs.wo[:, 2] < 0
    assert refr.any() and (~refr).any()
    assert np.all(bs.pdf[refr][:, 1:3] == 0) and np.all(bs.f[refr][:, 1:3] == 0)
    assert np.all(bs.pdf[refr][:, 3] == bs.pdf[refr][:, 0])          # same λ as the driver
    assert np.all(bs.pdf[~refr] > 0)                                   # reflection: all λ alive
    # B = 0: every wavelength follows (the stock dielectric)
    bs0 = SpectralDielectric(1.5, 0.0).sample(wi, np.linspace(0, 1, n, endpoint=False), np.zeros((n, 2)), lam)
    assert np.all(bs0.pdf == bs0.pdf[:, :1])


def test20_reference_hook_routes_dispersive_scenes():
    """harness.spectral_refs.get_reference (runner-hook signature) renders the dispersive scene
    with the Python BSDF: the same image as render_dispersive_reference."""
    from types import SimpleNamespace
    from harness.spectral_refs import get_reference, is_dispersive_scene
    assert is_dispersive_scene(GLASS) and not is_dispersive_scene(CHECKER) and not is_dispersive_scene(MEDIUM)
    entry = SimpleNamespace(file=GLASS, reference={"variant": "spectral"})
    profile = SimpleNamespace(reference_spp=64, reference_passes=4)
    img, var, meta = get_reference(entry, profile, dict(RES))
    ref = _ref(GLASS, spp=64, dispersive=True)
    assert np.array_equal(img, ref.image) and meta["variant"] == "spectral"


def test21_strategy_validation_and_no_cost_for_absent_features(checker):
    from estimators.spectral import SpectralSMIS, smis_weight
    from transport.spectral import SpectralPathTracer, WavelengthStrategy
    with pytest.raises(ValueError, match="unknown wavelength draw 'sobol'"):
        WavelengthStrategy(weight=smis_weight, draw="sobol")
    with pytest.raises(ValueError, match="wavelength count must be >= 1"):
        SpectralSMIS(wavelengths=0)
    with pytest.raises(ValueError, match="needs a weight function"):
        WavelengthStrategy(count=4)
    with pytest.raises(ValueError, match="has no default_strategy"):
        SpectralPathTracer()
    view = checker[0].__dict__["_spectral_view"]
    assert not view.dispersive and not view.chromatic_media      # r_j is never tracked here
    # p(λ) = 0.99·S·L/∫S·L + 0.01/470 nm (S = x̄+ȳ+z̄, paper §5.2): the mass ±4 nm around the lamp's
    # lines, from the scene file's SPD and the CIE tables (equal to Mitsuba's, test02) by the
    # trapezoid rule at 0.01 nm.
    nodes = [tuple(map(float, kv.split(":"))) for kv in
             re.search(r'name="light_spd" value="([^"]+)"', CHECKER.read_text()).group(1).split(",")]
    lam_n, val_n = np.array(nodes).T
    lam = np.linspace(360.0, 830.0, 47001)
    sl = np.interp(lam, lam_n, val_n, left=0.0, right=0.0) * S.cie1931_xyz(lam).sum(axis=-1)
    near = np.zeros(lam.size, bool)
    for c in (436.0, 546.0, 611.0):
        near |= np.abs(lam - c) <= 4.0
    expected = 0.99 * np.trapezoid(np.where(near, sl, 0.0), lam) / np.trapezoid(sl, lam) + 0.01 * 24.0 / 470.0
    lines = sum(view.wavelength_pdf.cdf(c + 4.0) - view.wavelength_pdf.cdf(c - 4.0) for c in (436.0, 546.0, 611.0))
    assert lines == pytest.approx(expected, rel=2e-3)
    assert lines > 7 * 24.0 / 470.0       # it does concentrate: more than 7x a uniform density's share


@pytest.mark.parametrize("name", ["point_env", "glass_mirror"])
def test22_parity_pt_scenes(name):
    """The pt scenes our spectral BSDFs cover: point light + constant environment (D65-scaled RGB
    in spectral mode), and glass + mirror (smooth dielectric and conductor, caustics): our spectral
    PT with Mitsuba's sampler against llvm_ad_spectral."""
    path = ROOT / "scenes" / "pt" / f"{name}.xml"
    scene = _scene(path)
    ref = _ref(path, spp=4096)
    r = _render(scene, "spec_smis", 512, pdf="mitsuba", per_pass=64)
    _check(r, ref, label=f"{name} parity")
    if name == "point_env":      # caustics keep glass_mirror's 512-spp block means noisier than 1 %
        assert _block_smape(r.image.astype(np.float64), ref.image) < 0.01


# ------------------------------------------------------------------------------------------------
# 4. HeroMIS at full strength, CMIS as the balance heuristic, Mitsuba's integrator semantics
# ------------------------------------------------------------------------------------------------

def _integrator_variant(directory, src, **props):
    """A copy of ``src`` whose integrator also sets ``props`` (``hide_emitters``, ``rr_depth``)."""
    text = src.read_text()
    tags = "".join(f'\n        <{"boolean" if isinstance(v, bool) else "integer"} name="{k}" '
                   f'value="{str(v).lower()}"/>' for k, v in props.items())
    text = text.replace('<integer name="max_depth" value="$max_depth"/>',
                        '<integer name="max_depth" value="$max_depth"/>' + tags)
    text = text.replace('value="meshes/', f'value="{src.parent.as_posix()}/meshes/')
    out = Path(directory) / (src.stem + "".join(f"_{k}{v}" for k, v in props.items()) + ".xml")
    out.write_text(text)
    return out


def _tilted_cdf(cdf, eps=0.02):
    """The CDF of a 2 %-perturbed density: ``(1 ± eps)·p`` below / above the median of ``cdf``."""
    def g(x):
        F = cdf(x)
        return np.where(F <= 0.5, (1 + eps) * F, 0.5 * (1 + eps) + (1 - eps) * (F - 0.5))
    return g


@pytest.fixture(scope="module")
def checker_scene():
    return _scene(CHECKER)


@pytest.mark.parametrize("method", ["hero_mis", "hero_uniform"])
def test23_hero_wavelength_follows_its_pdf(checker_scene, method):
    """hero_mis's hero follows the scene p(λ) that SMIS uses, hero_uniform's the uniform law on
    [360, 830] nm (chi-square, 50 bins equiprobable under the law, 200k heroes); the same heroes
    fail against a 2 %-perturbed law. The rotated wavelengths are equidistant in λ and carry their
    own densities p(λ_j)."""
    from harness.registry import get_method
    view = checker_scene.__dict__["_spectral_view"]
    strategy = get_method(method).make().strategy
    sampler = strategy.sampler(view)
    lam, plam = strategy.sample(sampler, np.random.default_rng(23), 200_000)
    if method == "hero_mis":
        assert sampler is get_method("spec_smis").make().strategy.sampler(view) is view.wavelength_pdf
        law = view.wavelength_pdf
        cdf = law.cdf
        edges = law.sample(np.linspace(0.0, 1.0, 51))[0]
    else:
        cdf = lambda x: np.clip((np.asarray(x, float) - 360.0) / 470.0, 0.0, 1.0)  # noqa: E731
        edges = np.linspace(360.0, 830.0, 51)
    edges[0], edges[-1] = 360.0, 830.0
    ok, p = chi2_1d(lam[:, 0], cdf, edges, test_count=2)
    assert ok, f"{method}: hero against its law, p = {p:.3g}"
    ok_twin, p_twin = chi2_1d(lam[:, 0], _tilted_cdf(cdf), edges, test_count=2)
    assert not ok_twin, f"{method}: negative twin (2 % perturbed law) passed, p = {p_twin:.3g}"
    # Rotation: λ_j = ((λ_h − 360 + j·470/4) mod 470) + 360, each with its own p(λ_j).
    steps = np.mod(lam[:, 1:] - lam[:, :1], 470.0)
    assert np.allclose(steps, [117.5, 235.0, 352.5], atol=1e-9)
    assert np.array_equal(plam, sampler.pdf(lam))


def _mean_ztest_over_seeds(results, ref, scale=1.0):
    """Per-channel z-test of the image mean, averaged over independent seeds, against the
    reference's (variances of the means from each render's per-pixel variance), Šidák over the
    three channels at ALPHA."""
    from harness.stats import sidak_level, ztest_mean
    npix = ref.image.shape[0] * ref.image.shape[1]
    means = np.array([scale * r.image.astype(np.float64).mean(axis=(0, 1)) for r in results])
    var = np.array([scale ** 2 * r.variance.sum(axis=(0, 1)) / npix ** 2 for r in results]).sum(0) / len(results) ** 2
    z = ztest_mean(means.mean(0), var + ref.variance.sum(axis=(0, 1)) / npix ** 2,
                   expected=ref.image.mean(axis=(0, 1)))
    return z.passed(sidak_level(ALPHA, 3)), z


@pytest.fixture(scope="module")
def hidden_lamp_scenes(tmp_path_factory):
    """The F11 chart and the chromatic medium with ``hide_emitters`` (Mitsuba references with the
    same setting): without the directly seen lamp the image mean is precise enough at a few
    hundred spp for a 2 % error to show."""
    d = tmp_path_factory.mktemp("hidden")
    chart = _integrator_variant(d, CHECKER, hide_emitters=True)
    medium = _integrator_variant(d, MEDIUM, hide_emitters=True)
    return {"checker": (_scene(chart), _ref(chart, spp=4096)),
            "medium": (_scene(medium), _ref(medium, spp=2048, integrator={**VOLPATHMIS, "hide_emitters": True}))}


@pytest.mark.parametrize("method,case,seeds,spp", [
    ("hero_mis", "checker", 8, 128), ("hero_uniform", "checker", 8, 256), ("spec_cmis", "checker", 4, 64),
    ("hero_mis", "medium", 8, 64), ("hero_uniform", "medium", 8, 64), ("spec_cmis", "medium", 4, 64)])
def test24_unbiased_image_mean_over_seeds(hidden_lamp_scenes, method, case, seeds, spp):
    """hero_mis (hero from p(λ)), hero_uniform and spec_cmis (512-node marginal; in the chromatic
    medium the quadrature is live) are unbiased against Mitsuba: the image mean over independent
    seeds passes a per-channel z-test, and the same renders scaled by 1.02 fail it."""
    scene, ref = hidden_lamp_scenes[case]
    results = [_render(scene, method, spp, seed=240 + k) for k in range(seeds)]
    ok, z = _mean_ztest_over_seeds(results, ref)
    assert ok, f"{method} on {case}: z = {np.round(z.z, 2)}, relative s.e. {np.round(z.std_err / z.mean, 4)}"
    ok_twin, z_twin = _mean_ztest_over_seeds(results, ref, scale=1.02)
    assert not ok_twin, f"{method} on {case}: negative twin (×1.02) passed, z = {np.round(z_twin.z, 2)}"


def test25_cmis_draw_and_weights():
    """spec_cmis: the evaluated wavelengths are SMIS's stratified draw, they and the driver lie on
    the 512-node stratified grid, the driver is a uniformly random node, and the weights are
    1/(C p(λ_i) mean_k r_k) on the evaluated lanes and 0 on the driver's."""
    from harness.registry import get_method
    from estimators.spectral import cmis_weight, smis_weight
    from transport.spectral import WavelengthStrategy
    pdf = S.WavelengthPdf.from_spectra([S.cie_fluorescent("FL11")])
    st = get_method("spec_cmis").make().strategy
    assert (st.count, st.nodes, st.weight, st.quadrature) == (4, 512, cmis_weight, True)
    lam, plam, nodes = st.sample_cmis(pdf, np.random.default_rng(25), 20_000, True)
    assert lam.shape == (20_000, 5) and nodes.shape == (20_000, 512)
    lam_s, _ = pdf.sample_stratified(np.random.default_rng(25).random(20_000), 4)
    assert np.array_equal(lam[:, 1:], lam_s) and np.array_equal(lam[:, 0], nodes[:, 0])
    u = pdf.cdf(nodes)
    assert np.allclose(np.mod(u[:, 1:] - u[:, :1], 1.0), np.arange(1, 512) / 512, atol=1e-7)
    k_drv = np.rint(np.mod(pdf.cdf(lam[:, 0]) - pdf.cdf(lam[:, 1]), 1.0) * 512).astype(int) % 512
    ok, p = chi2_1d(k_drv + 0.5, lambda x: np.clip(x / 512, 0, 1), np.arange(0, 513, 16.0))
    assert ok, f"driver node index not uniform, p = {p:.3g}"
    _, _, none = st.sample_cmis(pdf, np.random.default_rng(25), 10, False)
    assert none is None
    r = np.array([[1.0, 0.0, 3.0, 0.0]])
    W = cmis_weight(np.array([[0.5, 0.25, 0.5, 1.0, 2.0]]), r)
    assert np.allclose(W, [[0.0, 1 / (4 * 0.25), 1 / (4 * 0.5), 1 / 4, 1 / 8]])
    with pytest.raises(ValueError, match="positive multiple of the wavelength count"):
        WavelengthStrategy(weight=cmis_weight, count=4, nodes=510)
    with pytest.raises(ValueError, match="needs stratified draws"):
        WavelengthStrategy(weight=smis_weight, count=4, draw="iid", nodes=512)


SPECTRAL_METHODS = ["spec_uniform", "spec_is", "hero_mis", "hero_uniform", "spec_smis", "spec_smis_i", "spec_cmis"]
ADAPTIVE_METHODS = ["spec_is_adaptive", "hero_mis_adaptive", "spec_smis_adaptive"]


def test26_every_spectral_method_is_registered():
    from harness.registry import methods_for
    specs = {m.name: m for m in methods_for("spectral")}
    assert sorted(specs) == sorted(SPECTRAL_METHODS + ADAPTIVE_METHODS)
    assert specs["hero_mis"].role == specs["hero_uniform"].role == "baseline"


@pytest.mark.parametrize("method", SPECTRAL_METHODS)
def test27_max_depth_hide_emitters_rr_depth_as_mitsuba(tmp_path, method):
    """Mitsuba's semantics in every spectral method: max_depth 0 renders black (no rays);
    max_depth 1 shows only emitters seen directly (pixels the RGB tracer also sees lit), and with
    hide_emitters nothing; Russian roulette first applies when depth == rr_depth after a bounce
    (max_depth 3: rr_depth 3 never fires and equals rr_depth 1000 exactly, rr_depth 2 fires)."""
    scene0 = _scene(CHECKER, {"max_depth": 0})
    r0 = _render(scene0, method, 2, per_pass=2)
    assert not r0.image.any() and r0.counters.get("rays", 0) == 0
    lit = _render(_scene(CHECKER, {"max_depth": 1}), "pt", 64, per_pass=64).image.max(axis=2) > 0
    r1 = _render(_scene(CHECKER, {"max_depth": 1}), method, 4, per_pass=4).image
    assert r1.any() and not np.any(r1[~lit]), "max_depth 1 lit a pixel that sees no emitter"
    hidden = _scene(_integrator_variant(tmp_path, CHECKER, hide_emitters=True), {"max_depth": 1})
    assert not _render(hidden, method, 4, per_pass=4).image.any()
    img = {rr: _render(_scene(_integrator_variant(tmp_path, CHECKER, rr_depth=rr), {"max_depth": 3}),
                       method, 2, per_pass=2, seed=27).image for rr in (2, 3, 1000)}
    assert np.array_equal(img[3], img[1000]) and not np.array_equal(img[2], img[3])


def test28_scene_without_shapes_and_bad_rr_depth(tmp_path):
    """No shapes: black under a point light, the environment under a constant emitter, for every
    spectral method; rr_depth 0 is a one-line SceneError (Mitsuba's own check)."""
    from transport.errors import SceneError
    from transport.spectral import load_spectral_scene
    base = ('<scene version="3.0.0"><integrator type="path"/><sensor type="perspective">'
            '<float name="fov" value="40"/><film type="hdrfilm"><integer name="width" value="8"/>'
            '<integer name="height" value="8"/><rfilter type="box"/></film></sensor>{}</scene>')
    (tmp_path / "point.xml").write_text(base.format(
        '<emitter type="point"><point name="position" x="0" y="1" z="0"/><rgb name="intensity" value="5"/></emitter>'))
    (tmp_path / "env.xml").write_text(base.format('<emitter type="constant"><rgb name="radiance" value="0.5"/></emitter>'))
    point, env = load_spectral_scene(tmp_path / "point.xml"), load_spectral_scene(tmp_path / "env.xml")
    for m in SPECTRAL_METHODS:
        assert not _render(point, m, 2, per_pass=2).image.any(), m
        e = _render(env, m, 64, per_pass=64).image.astype(np.float64)
        assert abs(e.mean() - 0.5) < 0.05 and np.all(np.isfinite(e)), m
    (tmp_path / "rr0.xml").write_text(CHECKER.read_text().replace(
        '<integer name="max_depth" value="$max_depth"/>', '<integer name="rr_depth" value="0"/>'))
    with pytest.raises(SceneError, match="rr_depth") as exc:
        load_spectral_scene(tmp_path / "rr0.xml")
    assert "\n" not in str(exc.value)


def test29_spectral_tables_rate_against_the_strongest_baseline():
    """Spectral tables: each row's ratio is against the baseline with the lowest mean SMAPE in
    its cell (named); other applications keep their declared baseline."""
    import pandas as pd
    from harness.report import summarise
    rows = []
    for (method, role), errs in {("hero_mis", "baseline"): (0.20, 0.10), ("hero_uniform", "baseline"): (0.30, 0.05),
                                 ("spec_smis", "ours"): (0.10, 0.04)}.items():
        for (kind, value), e in zip((("samples", 4), ("seconds", 1.0)), errs):
            for seed in range(2):
                rows.append(dict(application="spectral", method=method, role=role, biased=False,
                                 baseline_of="hero_mis" if role == "ours" else None, budget_kind=kind,
                                 budget_value=value, seed_index=seed, status="ok", smape=e, samples=4,
                                 wall_time=1.0, time_per_sample=0.1, smape_chroma=e))
    s = summarise(pd.DataFrame(rows)).set_index(["method", "budget_kind"])
    assert s.loc[("spec_smis", "samples"), "baseline"] == "hero_mis"
    assert np.isclose(s.loc[("spec_smis", "samples"), "ratio_to_baseline"], 0.5)
    assert s.loc[("spec_smis", "seconds"), "baseline"] == "hero_uniform"
    assert np.isclose(s.loc[("spec_smis", "seconds"), "ratio_to_baseline"], 0.8)
    other = summarise(pd.DataFrame(rows).assign(application="path_reuse")).set_index(["method", "budget_kind"])
    assert other.loc[("spec_smis", "seconds"), "baseline"] == "hero_mis"


# ------------------------------------------------------------------------------------------------
# 5. The compiled path loop against the numpy tracer (the reference), same random numbers
# ------------------------------------------------------------------------------------------------

def _trace_both(scene, method, n=2048, seed=27, weight=None, compiled_view=None):
    """One block of ``n`` camera paths through the numpy tracer and the compiled loop with the same
    generator state: ``(rgb_numpy, rgb_compiled, stats_numpy, stats_compiled)``. ``weight``
    replaces the method's weight in the numpy run only, ``compiled_view`` the scene's spectral view
    in the compiled run only (the negative twins)."""
    from harness.registry import get_method
    from transport.integrator import camera_rays
    from transport.spectral.compiled import trace_spectral_compiled
    from transport.spectral.tracer import SpectralPathStats, trace_spectral
    from transport.spectral.view import tracks_pdf_ratios
    view = scene.__dict__["_spectral_view"]
    st = get_method(method).make().strategy
    out = []
    for compiled in (False, True):
        rng = np.random.default_rng(seed)
        pixels = np.arange(n) % (scene.camera.width * scene.camera.height)
        o, d, tmax = camera_rays(scene, pixels, rng)
        lam, plam, nodes = st.draw_wavelengths(st.sampler(view), rng, n, tracks_pdf_ratios(view))
        stats = SpectralPathStats()
        if compiled:
            rgb = trace_spectral_compiled(scene, compiled_view or view, o, d, lam, plam, rng, weight=st.weight,
                                          weight_kernel=st.weight_kernel, tmax=tmax, stats=stats)
        else:
            rgb = trace_spectral(scene, view, o, d, lam, plam, rng, weight=weight or st.weight, tmax=tmax,
                                 stats=stats, nodes=nodes)
        out.append((rgb, stats))
    return out[0][0], out[1][0], out[0][1], out[1][1]


COMPILED_CASES = [(CHECKER, m) for m in ["spec_uniform", "spec_is", "hero_mis", "hero_uniform", "spec_smis",
                                          "spec_smis_i", "spec_cmis"]] + \
                 [(GLASS, m) for m in ["spec_is", "hero_mis", "hero_uniform", "spec_smis", "spec_smis_i"]] + \
                 [(ROOT / "scenes" / "pt" / f"{s}.xml", "spec_smis") for s in ("glass_mirror", "point_env")]


@pytest.mark.parametrize("path,method", COMPILED_CASES, ids=[f"{p.stem}-{m}" for p, m in COMPILED_CASES])
def test29_compiled_loop_matches_numpy_tracer(path, method):
    """The compiled loop gives the numpy tracer's estimates path by path (1e-10 relative to the
    largest), with the same ray and invalid-sample counts: diffuse, dispersive glass (r_j and the
    compiled weights), smooth conductor, point light and constant environment. Negative twin: the
    numpy tracer with the method's weight 2 % larger on the driving wavelength fails the comparison."""
    scene = _scene(path)
    a, b, sa, sb = _trace_both(scene, method)
    scale = np.abs(a).max()
    assert scale > 0 and np.isfinite(b).all()
    assert np.allclose(a, b, rtol=0.0, atol=1e-10 * scale), \
        f"{method} on {path.stem}: max |diff| / max = {np.abs(a - b).max() / scale:.3g}"
    assert (sa.rays, sa.invalid) == (sb.rays, sb.invalid)
    from harness.registry import get_method
    w0 = get_method(method).make().strategy.weight

    def tilted(plam, r):
        W = w0(plam, r).copy()
        W[:, -1] *= 1.02
        return W
    a2, b2, _, _ = _trace_both(scene, method, weight=tilted)
    assert not np.allclose(a2, b2, rtol=0.0, atol=1e-10 * scale), "negative twin (weight x1.02) passed"


@pytest.mark.parametrize("path,method", [(CHECKER, "spec_smis"), (GLASS, "hero_mis")], ids=["checker", "glass"])
def test33_compiled_loop_chunks_change_no_number(path, method, monkeypatch):
    """The compiled loop traces a block in chunks of paths; with 300-path chunks (2048 paths: 7
    chunks, the last one short) every path's estimate is bit-identical to one chunk's and within
    1e-10 of the numpy tracer (each path's uniforms depend only on the stream, the path and the
    segment). Twin: the numpy tracer with the weight 2 % larger on one wavelength fails."""
    import transport.spectral.compiled as compiled
    scene = _scene(path)
    a, one_chunk, _, _ = _trace_both(scene, method)
    monkeypatch.setattr(compiled, "CHUNK_PATHS", 300)
    a2, chunked, sa, sb = _trace_both(scene, method)
    assert np.array_equal(a, a2) and np.array_equal(chunked, one_chunk)
    scale = np.abs(a).max()
    assert np.allclose(a, chunked, rtol=0.0, atol=1e-10 * scale) and (sa.rays, sa.invalid) == (sb.rays, sb.invalid)
    from harness.registry import get_method
    w0 = get_method(method).make().strategy.weight

    def tilted(plam, r):
        W = w0(plam, r).copy()
        W[:, -1] *= 1.02
        return W
    a3, _, _, _ = _trace_both(scene, method, weight=tilted)
    assert not np.allclose(a3, chunked, rtol=0.0, atol=1e-10 * scale), "negative twin (weight x1.02) passed"


def test30_compiled_loop_covers_what_it_claims():
    """CMIS with tracked pdf ratios (dispersion, chromatic media) keeps the numpy tracer (the render
    is then bit-identical to ``compiled=False``); every other method runs compiled, media included
    (tests/test_spectral_media_compiled.py compares that loop with the numpy tracer)."""
    from harness.registry import get_method
    from transport.spectral.compiled import supports
    medium, glass, checker_ = _scene(MEDIUM), _scene(GLASS), _scene(CHECKER)
    for m in SPECTRAL_METHODS:
        st = get_method(m).make().strategy
        assert supports(medium.__dict__["_spectral_view"], st) == (m != "spec_cmis")
        assert supports(checker_.__dict__["_spectral_view"], st)
        assert supports(glass.__dict__["_spectral_view"], st) == (m != "spec_cmis")
    a = _render(glass, "spec_cmis", 2, per_pass=1).image
    b = _render(glass, "spec_cmis", 2, per_pass=1, compiled=False).image
    assert np.array_equal(a, b)


# ------------------------------------------------------------------------------------------------
# 6. The adaptive wavelength pdf (beyond the paper): a pilot's per-light contributions
# ------------------------------------------------------------------------------------------------

LINES_SKY = SCENES / "lines_sky.xml"


@pytest.fixture(scope="module")
def lines_sky_hidden(tmp_path_factory):
    """The two-line lamp + sky street with hidden emitters (the image is then lit light only via
    bounces, its mean precise at a few hundred spp), and its Mitsuba reference."""
    path = _integrator_variant(tmp_path_factory.mktemp("lines"), LINES_SKY, hide_emitters=True)
    return _scene(path), _ref(path, spp=4096)


def test31_adaptive_pdf_follows_the_image_and_its_pilot_is_timed(lines_sky_hidden):
    """On the lamp + sky street the power-weighted p(λ) puts ~97 % of its mass on the lamp's two
    lines (the sky gets ~2 % of the light mixture); the pilot sees the sky light about as much of
    the image as the lamp and gives the rest of the spectrum over 5x more mass. The pilot runs
    inside the timed render (phase "pilot")."""
    from transport.spectral.adaptive import adaptive_wavelength_pdf, pilot_light_contributions
    scene, _ = lines_sky_hidden
    view = scene.__dict__["_spectral_view"]

    def off_lines(pdf):
        return 1.0 - sum(pdf.cdf(c + 3.0) - pdf.cdf(c - 3.0) for c in (436.0, 589.0))
    w = pilot_light_contributions(scene, view, np.random.SeedSequence(31))
    assert np.all(w > 0), f"pilot contributions {w}"
    adaptive = adaptive_wavelength_pdf(scene, view, np.random.SeedSequence(31))
    assert off_lines(view.wavelength_pdf) < 0.05
    assert off_lines(adaptive) > 5 * off_lines(view.wavelength_pdf), (off_lines(adaptive), w)
    r = _render(scene, "spec_smis_adaptive", 2, per_pass=1)
    assert r.phase_times.get("pilot", 0.0) > 0.0


@pytest.mark.parametrize("method", ["spec_is_adaptive", "spec_smis_adaptive", "hero_mis_adaptive"])
def test32_adaptive_pdf_is_unbiased_over_seeds(lines_sky_hidden, method):
    """With the pilot's p(λ) (a new pilot per seed) the image mean over independent seeds passes a
    per-channel z-test against Mitsuba, and the same renders scaled by 1.02 fail it."""
    scene, ref = lines_sky_hidden
    results = [_render(scene, method, 128, seed=320 + k) for k in range(6)]
    ok, z = _mean_ztest_over_seeds(results, ref)
    assert ok, f"{method}: z = {np.round(z.z, 2)}, relative s.e. {np.round(z.std_err / z.mean, 4)}"
    ok_twin, z_twin = _mean_ztest_over_seeds(results, ref, scale=1.02)
    assert not ok_twin, f"{method}: negative twin (x1.02) passed, z = {np.round(z_twin.z, 2)}"
