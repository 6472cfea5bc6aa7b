"""The spectral core's roughconductor, plastic and roughplastic against Mitsuba 3.9.1's spectral
variants, and the compiled kernels against the numpy BSDFs.

1. ``eval``, ``pdf`` and ``sample`` of the numpy BSDFs against Mitsuba's own BSDF objects
   (``scalar_spectral``) at random directions and wavelengths, for every spectrum form in every
   slot Mitsuba accepts (uniform, rgb, irregular, ``"λ:v, …"``, regular, blackbody, named
   ``material`` presets, named ``int_ior``);
2. the compiled one-lane BSDFs (what the path loop calls) against the numpy BSDFs lane by lane;
3. renders of one parity scene per BSDF against ``llvm_ad_spectral`` references: the image mean over
   independent seeds (per-channel z-test) and the seed-averaged image's 8×8 block means (block
   z-test); each has a negative twin, the same seeds rendered with one of the floor BSDF's spectra
   ×1.02, which must fail the same test;
4. refusals of what stays unsupported, in one line.

Every comparison's twin is a 2 % change of one spectrum.
"""
from __future__ import annotations

import copy
import zlib
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
SCENES = ROOT / "scenes" / "spectral" / "bsdfs"
CACHE = ROOT / "cache" / "refs"
RES = {"width": 16, "height": 16}
ALPHA = 0.01

_XML = '<bsdf version="3.0.0" type="{type}">{body}</bsdf>'

#: Each BSDF plugin with its spectrum forms spread over its slots (XML bodies, as in scene files).
CASES = {
    "roughconductor-Cu-ggx": ("roughconductor", '<string name="material" value="Cu"/>'
                              '<string name="distribution" value="ggx"/><float name="alpha" value="0.2"/>'
                              '<spectrum name="specular_reflectance" value="0.9"/>'),
    "roughconductor-beckmann-novis": (
        "roughconductor", '<float name="alpha" value="0.3"/><boolean name="sample_visible" value="false"/>'
        '<spectrum name="eta" type="regular"><float name="wavelength_min" value="380"/>'
        '<float name="wavelength_max" value="780"/><string name="values" value="1.5, 0.9, 0.4, 0.2"/></spectrum>'
        '<spectrum name="k" value="380:2.0, 500:2.6, 620:3.4, 830:4.2"/>'
        '<spectrum name="specular_reflectance" type="blackbody"><float name="temperature" value="1300"/></spectrum>'),
    "roughconductor-rgb-ggx-novis": (
        "roughconductor", '<string name="distribution" value="ggx"/><float name="alpha_u" value="0.15"/>'
        '<float name="alpha_v" value="0.15"/><boolean name="sample_visible" value="false"/>'
        '<rgb name="eta" value="0.2, 0.5, 0.9"/><spectrum name="k" value="3.1"/>'
        '<spectrum name="specular_reflectance" type="irregular"><string name="wavelengths" value="400, 550, 700"/>'
        '<string name="values" value="0.5, 0.95, 0.7"/></spectrum>'),
    "plastic-rgb-regular-nonlinear": (
        "plastic", '<rgb name="diffuse_reflectance" value="0.2, 0.5, 0.3"/>'
        '<spectrum name="specular_reflectance" type="regular"><float name="wavelength_min" value="400"/>'
        '<float name="wavelength_max" value="700"/><string name="values" value="0.5, 0.9, 0.7"/></spectrum>'
        '<float name="int_ior" value="1.6"/><float name="ext_ior" value="1.05"/>'
        '<boolean name="nonlinear" value="true"/>'),
    "plastic-pairs-default": ("plastic", '<spectrum name="diffuse_reflectance" value="380:0.2, 500:0.8, 620:0.3, '
                                         '830:0.6"/>'),
    "plastic-blackbody-bk7": (
        "plastic", '<spectrum name="diffuse_reflectance" type="blackbody"><float name="temperature" value="1300"/>'
        '</spectrum><spectrum name="specular_reflectance" type="irregular"><string name="wavelengths" '
        'value="400, 600, 800"/><string name="values" value="0.9, 0.6, 0.8"/></spectrum>'
        '<string name="int_ior" value="bk7"/>'),
    "roughplastic-ggx-pairs": (
        "roughplastic", '<string name="distribution" value="ggx"/><float name="alpha" value="0.25"/>'
        '<spectrum name="diffuse_reflectance" value="380:0.1, 500:0.8, 620:0.3, 800:0.6"/>'
        '<spectrum name="specular_reflectance" value="0.8"/>'),
    "roughplastic-beckmann-novis-nonlinear": (
        "roughplastic", '<float name="alpha" value="0.3"/><boolean name="sample_visible" value="false"/>'
        '<boolean name="nonlinear" value="true"/>'
        '<spectrum name="diffuse_reflectance" type="regular"><float name="wavelength_min" value="400"/>'
        '<float name="wavelength_max" value="700"/><string name="values" value="0.6, 0.3, 0.7, 0.4"/></spectrum>'
        '<spectrum name="specular_reflectance" type="blackbody"><float name="temperature" value="1300"/></spectrum>'),
    "roughplastic-uniform-rgb-water": (
        "roughplastic", '<string name="distribution" value="ggx"/><float name="alpha" value="0.1"/>'
        '<spectrum name="diffuse_reflectance" value="0.45"/><rgb name="specular_reflectance" value="0.9, 0.7, 0.5"/>'
        '<string name="int_ior" value="water"/>'),
}

#: The slot a negative twin scales by 1.02 (an attribute of the spectral BSDF; a twosided's
#: scene has a twosided plastic floor).
TWIN_SLOT = {"roughconductor": "ks", "plastic": "rd", "roughplastic": "rd", "conductor": "ks", "twosided": "rd"}

#: ``twosided`` around each non-diffuse BSDF (XML bodies of the nested BSDF, one spectrum form each).
TWOSIDED_CASES = {
    "twosided-conductor-Au": ("conductor", '<string name="material" value="Au"/>'),
    "twosided-roughconductor-ggx-rgb": ("roughconductor", '<string name="distribution" value="ggx"/>'
                                        '<float name="alpha" value="0.2"/>'
                                        '<rgb name="specular_reflectance" value="0.9, 0.6, 0.4"/>'),
    "twosided-plastic-nonlinear": ("plastic", '<rgb name="diffuse_reflectance" value="0.2, 0.5, 0.3"/>'
                                   '<boolean name="nonlinear" value="true"/>'),
    "twosided-roughplastic-pairs": ("roughplastic", '<float name="alpha" value="0.3"/>'
                                    '<spectrum name="diffuse_reflectance" value="400:0.2, 600:0.8"/>'),
}
_INNER_PLUGIN = {"SpectralConductor": "conductor", "SpectralRoughConductor": "roughconductor",
                 "SpectralPlastic": "plastic", "SpectralRoughPlastic": "roughplastic"}


def _mitsuba(name):
    import mitsuba as mi
    mi.set_variant("scalar_spectral")
    plugin, body = CASES[name]
    return mi.load_string(_XML.format(type=plugin, body=body))


def _ours(mb, name):
    from transport.spectral.bsdf import from_mitsuba_spectral
    return from_mitsuba_spectral(mb, where=f"{name}.xml")


def _twin(bsdf, plugin):
    """``bsdf`` with its twin slot's spectrum ×1.02 (a twosided's: its nested BSDF's)."""
    from transport.spectra import ScaledSpectrum
    from transport.spectral.bsdf import SpectralTwoSided
    if isinstance(bsdf, SpectralTwoSided):
        return SpectralTwoSided(_twin(bsdf.inner, _INNER_PLUGIN[type(bsdf.inner).__name__]))
    t = copy.copy(bsdf)
    setattr(t, TWIN_SLOT[plugin], ScaledSpectrum(getattr(bsdf, TWIN_SLOT[plugin]), 1.02))
    return t


def _floor(scene) -> int:
    """Index of the floor's BSDF in the scene's spectral view (each parity-scene shape has its own
    BSDF, so the BSDF list follows the shapes)."""
    return [sh.id for sh in scene.shapes].index("floor")


def _directions(rng, n, lo):
    cos = rng.uniform(lo, 1.0, n)
    sin = np.sqrt(1.0 - cos * cos)
    phi = rng.uniform(0.0, 2.0 * np.pi, n)
    return np.stack([sin * np.cos(phi), sin * np.sin(phi), cos], axis=1)


def _close(a, b, rtol):
    """Elementwise ``|a − b| <= rtol·|b| + 1e-6·max|b|`` (float32 Mitsuba against float64)."""
    return bool(np.all(np.abs(a - b) <= rtol * np.abs(b) + 1e-6 * np.abs(b).max()))


# ------------------------------------------------------------------------------------------------
# 1. The numpy BSDFs against Mitsuba's BSDF objects
# ------------------------------------------------------------------------------------------------

@pytest.mark.parametrize("name", list(CASES))
def test01_numpy_bsdf_matches_mitsuba(name):
    """``eval`` and ``pdf`` at 150 random (wi, wo, 4 wavelengths), and ``sample`` (direction,
    weight ``f/pdf``, pdf) from 150 random uniforms, equal Mitsuba's to 1e-3 relative (its float32;
    measured ≤ 8e-5); twin: the BSDF with one spectrum ×1.02 fails the eval comparison."""
    import mitsuba as mi
    mb = _mitsuba(name)
    ours = _ours(mb, name)
    rng = np.random.default_rng(zlib.crc32(name.encode()))
    n = 150
    wi, wo = _directions(rng, n, 0.05), _directions(rng, n, 0.05)
    lam = rng.uniform(360.0, 830.0, (n, 4))
    u = rng.random((n, 3))
    f_mi, pdf_mi, w_mi, wo_mi, pdfs_mi = np.zeros((n, 4)), np.zeros(n), np.zeros((n, 4)), np.zeros((n, 3)), np.zeros(n)
    ctx = mi.BSDFContext()
    for i in range(n):
        si = mi.SurfaceInteraction3f()
        si.wi = mi.Vector3f(*wi[i])
        si.wavelengths = mi.Spectrum(*lam[i])
        f_mi[i] = np.array(mb.eval(ctx, si, mi.Vector3f(*wo[i])))
        pdf_mi[i] = mb.pdf(ctx, si, mi.Vector3f(*wo[i]))
        bs, w = mb.sample(ctx, si, float(u[i, 0]), mi.Point2f(float(u[i, 1]), float(u[i, 2])))
        w_mi[i], wo_mi[i], pdfs_mi[i] = np.array(w), np.array(bs.wo), bs.pdf
    f, pdf = ours.eval(wi, wo, lam), ours.pdf(wi, wo, lam)
    assert pdf.shape == lam.shape and np.all(pdf == pdf[:, :1]), "the pdf must not depend on the wavelength"
    assert _close(f, f_mi, 1e-3), f"{name}: eval, max rel {np.max(np.abs(f - f_mi) / (np.abs(f_mi) + 1e-12)):.2e}"
    assert _close(pdf[:, 0], pdf_mi, 1e-3), f"{name}: pdf"
    s = ours.sample(wi, u[:, 0], u[:, 1:], lam)
    ok = s.valid
    live = np.abs(w_mi).sum(axis=1) > 0              # a spectrum can be 0 at all four wavelengths
    assert np.array_equal(ok & (np.abs(s.f).sum(axis=1) > 0), live), f"{name}: valid samples differ from Mitsuba's"
    assert s.pdf.shape == (n, 1)
    weight = np.where(ok[:, None], s.f / np.where(ok, s.pdf[:, 0], 1.0)[:, None], 0.0)
    assert _close(weight, w_mi, 1e-3), f"{name}: sample weight"
    assert np.allclose(s.wo[ok], wo_mi[ok], atol=1e-4) and _close(s.pdf[ok, 0], pdfs_mi[ok], 1e-3), f"{name}: sample"
    twin = _twin(ours, CASES[name][0]).eval(wi, wo, lam)
    assert not _close(twin, f_mi, 1e-3), f"{name}: negative twin (x1.02 {TWIN_SLOT[CASES[name][0]]}) passed"


# ------------------------------------------------------------------------------------------------
# 2. The compiled BSDFs against the numpy BSDFs, lane by lane
# ------------------------------------------------------------------------------------------------

def _compiled_lanes(bsdfs, ids, lam, wi, wo, u):
    from transport.spectral.bsdf_kernels import SpectralBSDFTable, block_spectra, k_spectral_bsdf_local
    table = SpectralBSDFTable(bsdfs)
    n, C = lam.shape
    out = dict(f=np.zeros((n, C)), pdf=np.zeros(n), f_s=np.zeros((n, C)), pdf_s=np.zeros((n, C)),
               wo_s=np.zeros((n, 3)), flags=np.zeros((n, 2), np.bool_))
    k_spectral_bsdf_local(table.B, block_spectra(table, lam), ids, lam, wi, wo, u, np.zeros((n, C)), out["f"],
                          out["pdf"], out["f_s"], out["pdf_s"], out["wo_s"], out["flags"])
    return out


def _assert_lanes_match(got, g, bsdf, wi, wo, lam, u, label):
    """The compiled lanes ``g`` of ``got`` (:func:`_compiled_lanes`) equal ``bsdf``'s numpy eval,
    pdf, flags, sampled direction and sampled f (1e-10); returns the numpy sample and the f scale."""
    f, pdf = bsdf.eval(wi[g], wo[g], lam[g]), bsdf.pdf(wi[g], wo[g], lam[g])[:, 0]
    s = bsdf.sample(wi[g], u[g, 0], u[g, 1:], lam[g])
    scale = max(np.abs(f).max(), np.abs(s.f).max(), 1e-300)
    assert np.allclose(got["f"][g], f, rtol=0, atol=1e-10 * scale), f"{label}: eval"
    assert np.allclose(got["pdf"][g], pdf, rtol=1e-10, atol=1e-10 * max(pdf.max(), 1.0)), f"{label}: pdf"
    assert np.array_equal(got["flags"][g, 1], s.valid) and np.array_equal(got["flags"][g, 0], s.delta), label
    v = s.valid
    assert np.allclose(got["wo_s"][g][v], s.wo[v], rtol=0, atol=1e-12), f"{label}: sampled direction"
    assert np.allclose(got["f_s"][g], s.f, rtol=0, atol=1e-10 * scale), f"{label}: sampled f"
    return s, scale


def test02_compiled_bsdfs_equal_numpy_lane_by_lane():
    """Every case of test01 (plus a diffuse and a smooth conductor sharing the table) in one packed
    table, 6000 lanes with random BSDFs, wavelengths and directions (a fifth below the horizon):
    the kernels' ``f`` at every wavelength, pdf, sampled direction, ``f``/pdf per wavelength and
    delta/valid flags equal the numpy BSDFs' to 1e-10 of each BSDF's largest value; twin: numpy with
    one spectrum ×1.02 on every BSDF fails."""
    from transport.spectra import ConstantSpectrum, RGBSpectrum, cie_fluorescent
    from transport.spectral.bsdf import SpectralConductor, SpectralDiffuse
    names = list(CASES)
    bsdfs = [_ours(_mitsuba(k), k) for k in names]
    bsdfs += [SpectralDiffuse(RGBSpectrum([1e-4, -0.1, 20.0])),
              SpectralConductor(ConstantSpectrum(0.2), cie_fluorescent("FL2", scale=0.1), ConstantSpectrum(0.9))]
    rng = np.random.default_rng(2)
    n = 6000
    ids = rng.integers(0, len(bsdfs), n).astype(np.int64)
    wi, wo = _directions(rng, n, -0.25), _directions(rng, n, -0.25)
    lam = rng.uniform(360.0, 830.0, (n, 4))
    u = rng.random((n, 3))
    got = _compiled_lanes(bsdfs, ids, lam, wi, wo, u)
    twins = []
    for b, bsdf in enumerate(bsdfs):
        g = ids == b
        label = names[b] if b < len(names) else type(bsdf).__name__
        s, scale = _assert_lanes_match(got, g, bsdf, wi, wo, lam, u, label)
        p_ref = np.broadcast_to(s.pdf, s.f.shape)
        assert np.allclose(got["pdf_s"][g], p_ref, rtol=1e-10, atol=1e-12 * max(p_ref.max(), 1.0)), f"{label}: pdf_s"
        if b < len(names):
            tf = _twin(bsdf, CASES[names[b]][0]).eval(wi[g], wo[g], lam[g])
            twins.append(np.allclose(got["f"][g], tf, rtol=0, atol=1e-10 * scale))
    assert not any(twins), f"negative twins (x1.02) passed: {[k for k, t in zip(names, twins) if t]}"


# ------------------------------------------------------------------------------------------------
# 3. Renders against llvm_ad_spectral
# ------------------------------------------------------------------------------------------------

#: Budget of each parity render: SEEDS independent renders of SPP samples per pixel (16×16). The
#: image mean's relative standard error is then ~0.1 % and an 8×8 block's ~0.3 %, so a 2 % error
#: in the floor's spectrum (~1.5-2 % of the image) fails both tests by a wide margin.
SEEDS, SPP, REF_SPP = 4, 512, 16384


def _reference(path):
    from harness.references import render_reference
    return render_reference(path, spp=REF_SPP, passes=8, variant="spectral", params=RES, cache_dir=CACHE)


def _renders(path, twin_plugin=None):
    """SEEDS renders of ``path`` (spec_smis with Mitsuba's wavelength sampler); with
    ``twin_plugin`` the floor BSDF's twin slot ×1.02."""
    from harness.registry import get_method
    from transport.result import Budget
    from transport.spectral import load_spectral_scene
    scene = load_spectral_scene(path, params=RES)
    if twin_plugin is not None:
        view, k = scene.__dict__["_spectral_view"], _floor(scene)
        view.bsdfs[k] = _twin(view.bsdfs[k], twin_plugin)
        view.__dict__.pop("_kernel_bsdfs", None)
    method = get_method("spec_smis")
    return [method.make(samples_per_pass=SPP // 2, pdf="mitsuba").render(scene, Budget(samples=SPP), seed=700 + k)
            for k in range(SEEDS)]


def _image_mean_test(results, ref):
    """Per-channel z-test of the image mean over the seeds against the reference's, Šidák over the
    three channels."""
    from harness.stats import sidak_level, ztest_mean
    npix = ref.image.shape[0] * ref.image.shape[1]
    means = np.array([r.image.astype(np.float64).mean(axis=(0, 1)) for r in results])
    var = np.array([r.variance.sum(axis=(0, 1)) / npix ** 2 for r in results]).sum(0) / len(results) ** 2
    z = ztest_mean(means.mean(0), var + ref.variance.sum(axis=(0, 1)) / npix ** 2,
                   expected=ref.image.mean(axis=(0, 1)))
    return z.passed(sidak_level(ALPHA, 3)), z


def _block_test(results, ref):
    """Block z-test (8×8 blocks, family α) of the seed-averaged image."""
    from harness.stats import block_ztest
    img = np.mean([r.image.astype(np.float64) for r in results], axis=0)
    var = np.sum([r.variance for r in results], axis=0) / len(results) ** 2
    return block_ztest(img, var, ref.image, ref.variance, block=8, alpha=ALPHA)


@pytest.mark.parametrize("plugin", ["roughconductor", "plastic", "roughplastic", "twosided"])
def test03_parity_with_llvm_ad_spectral(plugin):
    """Our spectral PT renders the plugin's scene (floor and wall of that BSDF, spectrum forms
    spread over their slots: see the scene file) at parity with llvm_ad_spectral: the image mean
    over 4 seeds and the seed-averaged image's block means pass; the same seeds with the floor's
    ``TWIN_SLOT`` spectrum ×1.02 fail both."""
    path = SCENES / f"{plugin}.xml"
    ref = _reference(path)
    results = _renders(path)
    for r in results:
        assert np.all(np.isfinite(r.image)) and r.counters.get("nonfinite_pixels", 0) == 0
    ok, z = _image_mean_test(results, ref)
    assert ok, f"{plugin}: image mean z = {np.round(z.z, 2)} (relative s.e. {np.round(z.std_err / z.mean, 4)})"
    zb = _block_test(results, ref)
    assert zb.passed, f"{plugin}: {zb.n_failed} of {zb.n_tests} block tests failed (worst p = {zb.worst_p:.2e})"
    twins = _renders(path, plugin)
    ok_t, z_t = _image_mean_test(twins, ref)
    assert not ok_t, f"{plugin}: negative twin (x1.02 floor {TWIN_SLOT[plugin]}) passed, z = {np.round(z_t.z, 2)}"
    zb_t = _block_test(twins, ref)
    assert not zb_t.passed, f"{plugin}: block twin (x1.02 floor {TWIN_SLOT[plugin]}) passed (worst p = {zb_t.worst_p:.2e})"


# ------------------------------------------------------------------------------------------------
# 4. What stays unsupported: one line naming the plugin, the file, the object and an alternative
# ------------------------------------------------------------------------------------------------

@pytest.mark.parametrize("plugin, body, match", [
    ("roughconductor", '<float name="alpha_u" value="0.1"/><float name="alpha_v" value="0.3"/>',
     r"anisotropic roughness \(alpha_u=0.1 != alpha_v=0.3\).*give one isotropic 'alpha'"),
    ("roughconductor", '<texture name="alpha" type="checkerboard"/>',
     r"parameter 'alpha' is a texture .*give a constant <float name='alpha'>"),
    ("roughplastic", '<texture name="specular_reflectance" type="checkerboard"/>',
     r"parameter 'specular_reflectance': .*give a constant spectrum \(uniform, rgb, irregular"),
    ("plastic", '<texture name="diffuse_reflectance" type="checkerboard"/>',
     r"parameter 'diffuse_reflectance': .*give a constant spectrum \(uniform, rgb, irregular"),
])
def test04_refusals_are_one_line(plugin, body, match):
    """Anisotropic roughness and textured parameters are refused in one line naming the XML
    plugin, the file and shape (``where``), the BSDF's id, the slot and what to give instead. (In a
    scene file the scene loader already refuses anisotropic roughness for every core.)"""
    import mitsuba as mi
    from transport.errors import UnsupportedPluginError
    from transport.spectral.bsdf import from_mitsuba_spectral
    mi.set_variant("scalar_spectral")
    mb = mi.load_string(_XML.format(type=plugin, body=body).replace(f'type="{plugin}"', f'type="{plugin}" id="coat"'))
    with pytest.raises(UnsupportedPluginError, match=rf"plugin '{plugin}' in x\.xml \(shape 'floor'\): bsdf 'coat': "
                                                     + match) as info:
        from_mitsuba_spectral(mb, where="x.xml (shape 'floor')")
    assert "\n" not in str(info.value)


@pytest.mark.parametrize("plugin", ["roughconductor", "plastic", "roughplastic", "twosided"])
def test06_compiled_path_loop_equals_numpy_tracer(plugin):
    """The whole compiled path loop (NEE through ``eval``, sampling, plastic's delta lobe in the
    MIS bookkeeping) gives the numpy tracer's estimate path by path on the plugin's parity scene
    (2048 paths, 1e-10 of the largest), with the same ray and invalid counts; twin: the numpy
    tracer with the floor's twin slot ×1.02 fails."""
    from test_spectral import _trace_both
    from transport.spectral import load_spectral_scene
    scene = load_spectral_scene(SCENES / f"{plugin}.xml", params=RES)
    view = scene.__dict__["_spectral_view"]
    a, b, sa, sb = _trace_both(scene, "spec_smis", seed=31)
    scale = np.abs(a).max()
    assert scale > 0 and np.isfinite(b).all()
    assert np.allclose(a, b, rtol=0.0, atol=1e-10 * scale), f"max |diff| / max = {np.abs(a - b).max() / scale:.3g}"
    assert (sa.rays, sa.invalid) == (sb.rays, sb.invalid)
    k = _floor(scene)
    view.bsdfs[k] = _twin(view.bsdfs[k], plugin)
    t = _trace_both(scene, "spec_smis", seed=31)[0]
    assert not np.allclose(t, b, rtol=0.0, atol=1e-10 * scale), "negative twin (x1.02 floor spectrum) passed"


def test07_spectrum_read_unlike_mitsuba_is_refused():
    """A blackbody with its own wavelength range (which ``mi.traverse`` does not expose, so it would
    be read as 360-830 nm) is refused at load in one line, because the BSDF's eval at the probe
    wavelengths differs from Mitsuba's; the same blackbody with the default range loads."""
    import mitsuba as mi
    from transport.errors import UnsupportedPluginError
    from transport.spectral.bsdf import from_mitsuba_spectral
    mi.set_variant("scalar_spectral")
    bb = ('<spectrum name="diffuse_reflectance" type="blackbody"><float name="temperature" value="1300"/>'
          '{}</spectrum>')
    ok = mi.load_string(_XML.format(type="plastic", body=bb.format("")))
    assert from_mitsuba_spectral(ok, where="x.xml").rd.range == (360.0, 830.0)
    bad = mi.load_string(_XML.format(type="plastic", body=bb.format('<float name="wavelength_max" value="700"/>')))
    with pytest.raises(UnsupportedPluginError, match=r"plugin 'plastic' in x\.xml: its spectra do not evaluate as "
                                                     r"Mitsuba's .*give that spectrum as irregular or regular"):
        from_mitsuba_spectral(bad, where="x.xml")


def test08_pt_glossy_scene_parity():
    """The pt parity scene of glossy BSDFs (roughconductor GGX at three roughnesses and Beckmann,
    plastic, roughplastic, twosided diffuse walls; rgb inputs, which spectral Mitsuba upsamples
    with Jakob–Hanika) renders at parity with llvm_ad_spectral: image mean over 4 seeds and the
    block means of their average; twin: the same renders ×1.02 (every light 2 % brighter) fail both."""
    from harness.registry import get_method
    from transport.result import Budget
    from transport.spectral import load_spectral_scene
    path = ROOT / "scenes" / "pt" / "glossy.xml"
    ref = _reference(path)
    scene = load_spectral_scene(path, params=RES)
    results = [get_method("spec_smis").make(samples_per_pass=SPP // 2, pdf="mitsuba").render(
        scene, Budget(samples=SPP), seed=900 + k) for k in range(SEEDS)]
    ok, z = _image_mean_test(results, ref)
    assert ok, f"glossy: image mean z = {np.round(z.z, 2)}"
    zb = _block_test(results, ref)
    assert zb.passed, f"glossy: {zb.n_failed} of {zb.n_tests} block tests failed (worst p = {zb.worst_p:.2e})"
    twins = [copy.copy(r) for r in results]
    for t, r in zip(twins, results):
        t.image, t.variance = r.image * 1.02, r.variance * 1.02 ** 2
    assert not _image_mean_test(twins, ref)[0], "glossy: negative twin (x1.02) passed the image-mean test"
    assert not _block_test(twins, ref).passed, "glossy: negative twin (x1.02) passed the block test"


def _twosided_mitsuba(name):
    import mitsuba as mi
    mi.set_variant("scalar_spectral")
    plugin, body = TWOSIDED_CASES[name]
    return mi.load_string(f'<bsdf version="3.0.0" type="twosided" id="ts"><bsdf type="{plugin}">{body}</bsdf></bsdf>')


@pytest.mark.parametrize("name", list(TWOSIDED_CASES))
def test09_twosided_matches_mitsuba_on_both_sides(name):
    """``twosided`` around one non-diffuse BSDF: eval, pdf and sample (weight, direction, pdf) at
    200 random directions with ``wi`` on both sides (half below the surface) equal Mitsuba's
    twosided object to 1e-3 relative; twin: the nested BSDF's spectrum ×1.02 fails eval (smooth
    lobes) or the sample weight (a smooth conductor, whose eval is 0)."""
    import mitsuba as mi
    from transport.spectral.bsdf import SpectralTwoSided
    mb = _twosided_mitsuba(name)
    ours = _ours(mb, name)
    assert isinstance(ours, SpectralTwoSided)
    rng = np.random.default_rng(zlib.crc32(name.encode()))
    n = 200
    side = np.where(rng.random(n) < 0.5, -1.0, 1.0)[:, None] * np.array([1.0, 1.0, 1.0])
    wi, wo = _directions(rng, n, 0.05), _directions(rng, n, 0.05)
    wi[:, 2] *= side[:, 2]
    wo[:, 2] *= side[:, 2]
    lam = rng.uniform(360.0, 830.0, (n, 4))
    u = rng.random((n, 3))
    f_mi, pdf_mi, w_mi, wo_mi = np.zeros((n, 4)), np.zeros(n), np.zeros((n, 4)), np.zeros((n, 3))
    ctx = mi.BSDFContext()
    for i in range(n):
        si = mi.SurfaceInteraction3f()
        si.wi = mi.Vector3f(*wi[i])
        si.wavelengths = mi.Spectrum(*lam[i])
        f_mi[i] = np.array(mb.eval(ctx, si, mi.Vector3f(*wo[i])))
        pdf_mi[i] = mb.pdf(ctx, si, mi.Vector3f(*wo[i]))
        bs, w = mb.sample(ctx, si, float(u[i, 0]), mi.Point2f(float(u[i, 1]), float(u[i, 2])))
        w_mi[i], wo_mi[i] = np.array(w), np.array(bs.wo)
    f, pdf = ours.eval(wi, wo, lam), ours.pdf(wi, wo, lam)[:, 0]
    assert _close(f, f_mi, 1e-3) and _close(pdf, pdf_mi, 1e-3), f"{name}: eval/pdf"
    s = ours.sample(wi, u[:, 0], u[:, 1:], lam)
    ok = s.valid
    weight = np.where(ok[:, None], s.f / np.where(ok, s.pdf[:, 0], 1.0)[:, None], 0.0)
    assert _close(weight, w_mi, 1e-3), f"{name}: sample weight"
    assert np.allclose(s.wo[ok], wo_mi[ok], atol=1e-4) and np.all(s.wo[ok, 2] * wi[ok, 2] > 0), f"{name}: sample"
    assert ok[wi[:, 2] < 0].any(), "no valid sample from below"
    twin = _twin(ours, "twosided")
    tf = twin.eval(wi, wo, lam) if ours.has_smooth else np.where(ok[:, None], twin.sample(
        wi, u[:, 0], u[:, 1:], lam).f / np.where(ok, s.pdf[:, 0], 1.0)[:, None], 0.0)
    assert not _close(tf, f_mi if ours.has_smooth else w_mi, 1e-3), f"{name}: negative twin (x1.02) passed"


def test10_compiled_twosided_equals_numpy_lane_by_lane():
    """The twosided cases of test09 in one packed table, 4000 lanes with random BSDFs, wavelengths
    and directions (half of ``wi`` below the surface): the kernels equal the numpy BSDFs as in
    test02 (1e-10); twin: numpy with the nested spectrum ×1.02 fails."""
    names = list(TWOSIDED_CASES)
    bsdfs = [_ours(_twosided_mitsuba(k), k) for k in names]
    rng = np.random.default_rng(3)
    n = 4000
    ids = rng.integers(0, len(bsdfs), n).astype(np.int64)
    wi, wo = _directions(rng, n, -1.0), _directions(rng, n, -1.0)
    lam = rng.uniform(360.0, 830.0, (n, 4))
    u = rng.random((n, 3))
    got = _compiled_lanes(bsdfs, ids, lam, wi, wo, u)
    twins = []
    for b, bsdf in enumerate(bsdfs):
        g = ids == b
        s, scale = _assert_lanes_match(got, g, bsdf, wi, wo, lam, u, names[b])
        assert (wi[g][s.valid, 2] < 0).any(), f"{names[b]}: no valid sample from below"
        t = _twin(bsdf, "twosided")
        tf = t.eval(wi[g], wo[g], lam[g]) if bsdf.has_smooth else t.sample(wi[g], u[g, 0], u[g, 1:], lam[g]).f
        twins.append(np.allclose(got["f" if bsdf.has_smooth else "f_s"][g], tf, rtol=0, atol=1e-10 * scale))
    assert not any(twins), f"negative twins (x1.02) passed: {[k for k, t in zip(names, twins) if t]}"


def test11_twosided_with_two_bsdfs_is_refused_in_one_line():
    """A twosided with two different BSDFs is refused in one line naming the plugin, the file, the
    BSDF's id and what to give instead."""
    import mitsuba as mi
    from transport.errors import UnsupportedPluginError
    from transport.spectral.bsdf import from_mitsuba_spectral
    mi.set_variant("scalar_spectral")
    mb = mi.load_string('<bsdf version="3.0.0" type="twosided" id="ts"><bsdf type="plastic"/>'
                        '<bsdf type="conductor"/></bsdf>')
    with pytest.raises(UnsupportedPluginError, match=r"plugin 'twosided' in x\.xml: bsdf 'ts': a twosided with "
                                                     r"two different BSDFs is not supported in spectral mode; nest "
                                                     r"one BSDF") as info:
        from_mitsuba_spectral(mb, where="x.xml")
    assert "\n" not in str(info.value)


# ------------------------------------------------------------------------------------------------
# 5. The dielectric's specular_reflectance and specular_transmittance spectra
# ------------------------------------------------------------------------------------------------

DIELECTRIC_CASES = {
    "dielectric-rgb-ks-irregular-kt": '<float name="int_ior" value="1.5"/><rgb name="specular_reflectance" '
                                      'value="0.9, 0.7, 0.5"/><spectrum name="specular_transmittance" '
                                      'value="380:0.9, 450:0.4, 520:0.95, 600:0.6, 700:0.85, 830:0.5"/>',
    "dielectric-pairs-kt-only": '<float name="int_ior" value="1.33"/><spectrum name="specular_transmittance" '
                                'value="400:0.3, 500:0.8, 600:0.5, 700:0.9"/>',
    "dielectric-blackbody-ks": '<string name="int_ior" value="bk7"/><spectrum name="specular_reflectance" '
                               'type="blackbody"><float name="temperature" value="4000"/></spectrum>',
}


def _dielectric(name):
    import mitsuba as mi
    mi.set_variant("scalar_spectral")
    return mi.load_string(_XML.format(type="dielectric", body=DIELECTRIC_CASES[name]))


def _kt_twin(bsdf):
    from transport.spectra import ScaledSpectrum
    t = copy.copy(bsdf)
    t.kt, t.ks = ScaledSpectrum(bsdf.kt, 1.02), ScaledSpectrum(bsdf.ks, 1.02)
    return t


@pytest.mark.parametrize("name", list(DIELECTRIC_CASES))
def test12_dielectric_lobe_spectra_match_mitsuba(name):
    """``sample`` of a dielectric with specular_reflectance / specular_transmittance spectra, from
    both sides of the interface (200 random wi, 4 wavelengths): direction, pdf and weight equal
    Mitsuba's (1e-3 relative; its float32); twin: both spectra ×1.02 fail the weights."""
    import mitsuba as mi
    mb = _dielectric(name)
    ours = _ours(mb, name)
    rng = np.random.default_rng(zlib.crc32(name.encode()))
    n = 200
    wi = _directions(rng, n, 0.05) * np.where(rng.random(n) < 0.5, 1.0, -1.0)[:, None]
    lam = rng.uniform(360.0, 830.0, (n, 4))
    u = rng.random((n, 3))
    w_mi, wo_mi, pdf_mi = np.zeros((n, 4)), np.zeros((n, 3)), np.zeros(n)
    ctx = mi.BSDFContext()
    for i in range(n):
        si = mi.SurfaceInteraction3f()
        si.wi = mi.Vector3f(*wi[i])
        si.wavelengths = mi.Spectrum(*lam[i])
        bs, w = mb.sample(ctx, si, float(u[i, 0]), mi.Point2f(float(u[i, 1]), float(u[i, 2])))
        w_mi[i], wo_mi[i], pdf_mi[i] = np.array(w), np.array(bs.wo), bs.pdf
    s = ours.sample(wi, u[:, 0], u[:, 1:], lam)
    assert np.all(s.valid) and np.all(s.delta)
    weight = s.f / s.pdf[:, :1]
    assert np.allclose(s.wo, wo_mi, atol=1e-4), f"{name}: directions"
    assert _close(s.pdf[:, 0], pdf_mi, 1e-3), f"{name}: pdf"
    assert _close(weight, w_mi, 1e-3), f"{name}: weight, max rel {np.max(np.abs(weight - w_mi) / w_mi):.2e}"
    twin = _kt_twin(ours).sample(wi, u[:, 0], u[:, 1:], lam)
    assert not _close(twin.f / twin.pdf[:, :1], w_mi, 1e-3), f"{name}: negative twin (x1.02) passed"


def test13_compiled_dielectric_equals_numpy_lane_by_lane():
    """The dielectric cases of test12 (with a diffuse and a plastic in the same table) sampled by
    the compiled BSDF, 3000 lanes from both sides: ``f``, ``pdf``, ``wo`` and the flags equal the
    numpy BSDFs' to 1e-10; twin: both spectra of one case ×1.02 on the numpy side differ."""
    bsdfs = [_ours(_dielectric(k), k) for k in DIELECTRIC_CASES] + [_ours(_mitsuba("plastic-pairs-default"), "p")]
    rng = np.random.default_rng(13)
    n = 3000
    ids = rng.integers(len(bsdfs), size=n).astype(np.int64)
    wi = _directions(rng, n, 0.05) * np.where(rng.random(n) < 0.5, 1.0, -1.0)[:, None]
    lam = rng.uniform(360.0, 830.0, (n, 4))
    u = rng.random((n, 3))
    got = _compiled_lanes(bsdfs, ids, lam, wi, _directions(rng, n, 0.05), u)
    for twin in (False, True):
        f_s = np.zeros((n, 4))
        for b, bsdf in enumerate(bsdfs):
            m = ids == b
            bs = _kt_twin(bsdf) if twin and b == 0 else bsdf
            s = bs.sample(wi[m], u[m, 0], u[m, 1:], lam[m])
            f_s[m] = s.f
            if not twin:
                np.testing.assert_allclose(got["pdf_s"][m], np.broadcast_to(s.pdf, (m.sum(), 4)), rtol=1e-10,
                                           atol=1e-12)
                np.testing.assert_allclose(got["wo_s"][m], s.wo, rtol=1e-10, atol=1e-12)
                assert np.array_equal(got["flags"][m, 1], s.valid)
        same = np.allclose(got["f_s"], f_s, rtol=1e-10, atol=1e-12)
        assert same != twin, "compiled dielectric f " + ("differs from numpy" if not twin else "twin x1.02 passed")


def test14_dielectric_parity_with_llvm_ad_spectral():
    """``scenes/spectral/bsdfs/dielectric.xml`` (a glass cube with an irregular transmittance and an
    rgb reflectance in front of a diffuse wall) at parity with llvm_ad_spectral: image mean over 4
    seeds and block test; the same seeds with the cube's transmittance and reflectance ×1.02 fail
    the image-mean test."""
    from harness.registry import get_method
    from transport.result import Budget
    from transport.spectral import load_spectral_scene
    path = SCENES / "dielectric.xml"
    ref = _reference(path)

    def renders(twin):
        scene = load_spectral_scene(path, params=RES)
        if twin:
            view, k = scene.__dict__["_spectral_view"], next(sh.bsdf for sh in scene.shapes if sh.id == "glass")
            view.bsdfs[k] = _kt_twin(view.bsdfs[k])
        method = get_method("spec_smis")
        return [method.make(samples_per_pass=SPP // 2, pdf="mitsuba").render(scene, Budget(samples=SPP),
                                                                             seed=900 + s) for s in range(SEEDS)]

    results = renders(False)
    ok, z = _image_mean_test(results, ref)
    assert ok, f"dielectric: image mean z = {np.round(z.z, 2)} (relative s.e. {np.round(z.std_err / z.mean, 4)})"
    zb = _block_test(results, ref)
    assert zb.passed, f"dielectric: {zb.n_failed} of {zb.n_tests} block tests failed (worst p = {zb.worst_p:.2e})"
    ok_t, z_t = _image_mean_test(renders(True), ref)
    assert not ok_t, f"dielectric: negative twin (x1.02 ks, kt) passed, z = {np.round(z_t.z, 2)}"
