"""The spectral core's spot, directional and envmap emitters against Mitsuba 3.9.1's spectral
variants, and the compiled emitters against the numpy tracer's.

1. the envmap's spectral radiance (per-texel Jakob–Hanika spectra and scales, mixed bilinearly,
   × scale × D65) against Mitsuba's own ``envmap`` object (``scalar_spectral``) at random
   directions and wavelengths;
2. the compiled emitter sample (direction, distance, pdf, per-wavelength weight ``L_e/pdf``) and
   the environment's MIS-weighted emission against the numpy tracer's, lane by lane;
3. the compiled path loop against the numpy tracer, path by path, on every scene;
4. renders of one parity scene per emitter (spot with each spectrum form of its ``intensity``)
   against ``llvm_ad_spectral`` references: the image mean over independent seeds and the
   seed-averaged image's 8×8 block means; each with a negative twin, the same seeds rendered with
   the emitter's spectrum (for the envmap: its scale) ×1.02, which must fail the same test.
"""
from __future__ import annotations

import zlib
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from test_spectral_bsdfs import RES, SEEDS, SPP, _block_test, _image_mean_test, _reference

ROOT = Path(__file__).resolve().parents[1]
SCENES = ROOT / "scenes" / "spectral" / "emitters"
PARITY = ["spot_uniform", "spot_rgb", "spot_irregular", "spot_blackbody", "directional", "envmap"]
ALL = PARITY + ["mixed"]

#: The texels of ``envmap_colours.exr`` (H = 4 rows from the zenith, W = 8, linear RGB):
#: saturated primaries and secondaries, a bright warm texel, a black and near-black texels.
ENV_TEXELS = np.array([
    [[0.2, 0.3, 1.2], [0.1, 0.9, 1.4], [0.3, 0.3, 0.9], [1.0, 1.0, 1.0], [0.05, 0.2, 1.6], [0.6, 0.2, 1.1],
     [0.3, 0.5, 1.3], [0.2, 0.2, 0.8]],
    [[2.5, 0.2, 0.1], [0.1, 2.0, 0.2], [0.1, 0.3, 3.0], [2.2, 2.0, 0.1], [0.1, 2.1, 2.4], [2.6, 0.1, 2.2],
     [8.0, 6.0, 3.0], [0.9, 0.9, 0.9]],
    [[1.4, 0.05, 0.05], [0.05, 1.2, 0.1], [0.05, 0.05, 1.5], [1.1, 0.8, 0.02], [0.02, 0.9, 1.0], [1.3, 0.02, 0.9],
     [0.5, 0.4, 0.3], [0.01, 0.01, 0.01]],
    [[0.3, 0.15, 0.05], [0.1, 0.25, 0.05], [0.2, 0.1, 0.3], [0.0, 0.0, 0.0], [0.4, 0.3, 0.1], [0.05, 0.05, 0.2],
     [0.25, 0.2, 0.15], [0.1, 0.1, 0.1]],
], np.float32)


def _scene(name):
    from transport.spectral import load_spectral_scene
    return load_spectral_scene(SCENES / f"{name}.xml", params=RES)


def _scaled_emitter(scene, k=0, factor=1.02):
    """Scale emitter ``k``'s spectrum of the scene's spectral view (an envmap's: its scale)."""
    from transport.spectra import ScaledSpectrum
    view = scene.__dict__["_spectral_view"]
    view.emitter_spectra[k] = ScaledSpectrum(view.emitter_spectra[k], factor)
    view.__dict__.pop("_kernel_emission", None)


def _directions(rng, n):
    d = rng.normal(size=(n, 3))
    return d / np.linalg.norm(d, axis=1)[:, None]


# ------------------------------------------------------------------------------------------------
# 1. The envmap's radiance against Mitsuba's envmap object
# ------------------------------------------------------------------------------------------------

def test01_envmap_radiance_matches_mitsuba():
    """The parity map's file holds ENV_TEXELS; at 400 random directions × 4 wavelengths our
    ``scale · D65 · s · f`` equals Mitsuba's ``eval`` to 1e-3 relative (its float32; measured
    2.2e-4); twin: the scale ×1.02 fails."""
    import mitsuba as mi
    mi.set_variant("scalar_rgb")
    assert np.array_equal(np.array(mi.Bitmap(str(SCENES / "envmap_colours.exr"))), ENV_TEXELS)
    scene = _scene("envmap")
    view, e = scene.__dict__["_spectral_view"], scene.emitter_set.emitters[0]
    mi.set_variant("scalar_spectral")
    me = mi.load_file(str(SCENES / "envmap.xml"), **{k: str(v) for k, v in RES.items()}).emitters()[0]
    rng = np.random.default_rng(5)
    n = 400
    d, lam = _directions(rng, n), rng.uniform(360.0, 830.0, (n, 4))
    ref = np.zeros((n, 4))
    for i in range(n):
        si = mi.SurfaceInteraction3f()
        si.wi = mi.Vector3f(*(-d[i]))
        si.wavelengths = mi.Spectrum(*lam[i])
        ref[i] = np.array(me.eval(si))
    ours = view.emitter_spectra[0].eval(lam) * view.envmap.texture(e, d, lam)
    tol = 1e-3 * np.abs(ref) + 1e-6 * np.abs(ref).max()
    assert np.all(np.abs(ours - ref) <= tol), f"max rel {np.max(np.abs(ours - ref) / (np.abs(ref) + 1e-9)):.2e}"
    assert not np.all(np.abs(1.02 * ours - ref) <= tol), "negative twin (scale x1.02) passed"


# ------------------------------------------------------------------------------------------------
# 2. The compiled emitters against the numpy tracer's, lane by lane
# ------------------------------------------------------------------------------------------------

@pytest.mark.parametrize("name", ["mixed", "spot_blackbody"])
def test02_compiled_emitters_equal_numpy_lane_by_lane(name):
    """4000 lanes of random receiver points, uniforms, directions and wavelengths: the compiled
    emitter sample's direction, distance, pdf and delta flag, its weight ``L_e/pdf`` at every
    wavelength, and the environment's emission with its MIS weight equal the numpy tracer's to
    1e-10 of the largest; twin: numpy with the emitters' spectra ×1.02 fails."""
    from transport.sampling import power_heuristic
    from transport.spectral.emitter_kernels import emission_table, k_emitter_lanes
    from transport.spectral.tracer import _EmissionTable, _nee_emission, _nee_geometry
    scene = _scene(name)
    view, es = scene.__dict__["_spectral_view"], scene.emitter_set
    rng = np.random.default_rng(zlib.crc32(name.encode()))
    n, C = 4000, 4
    lam = rng.uniform(360.0, 830.0, (n, C))
    p = rng.uniform([-2.0, 0.0, -1.5], [2.0, 2.0, 2.0], (n, 3))
    u = rng.random((n, 3))
    d = _directions(rng, n)
    delta_prev, pdf_prev = rng.random(n) < 0.2, rng.uniform(0.01, 2.0, n)
    geo, le_out, env_out = np.zeros((n, 6)), np.zeros((n, C)), np.zeros((n, C))
    k_emitter_lanes(scene.kernel_data.E, emission_table(view, lam), np.arange(n), p, u, d, delta_prev, pdf_prev,
                    geo, le_out, np.zeros((1, C)), env_out, np.ones((n, C)), np.ones((n, C)))

    def numpy_lanes():
        ds = es.sample(p, u[:, 0], u[:, 1:3])
        tc = SimpleNamespace(scene=scene, view=view, emission=_EmissionTable(view, lam))
        g, _w = _nee_geometry(es, ds, np.zeros(n))
        le = _nee_emission(tc, ds, np.arange(n)) * g[:, None]
        env = np.zeros((n, C))
        if es.environment >= 0:
            e = es.emitters[es.environment]
            Le = tc.emission(np.full(n, es.environment), np.arange(n))
            Le = Le * view.envmap.texture(e, d, lam) if view.envmap is not None else Le
            pdf_env = es.pdf_environment(n, d) if view.envmap is not None else es.pdf_environment(n)
            env = Le * power_heuristic(pdf_prev, np.where(delta_prev, 0.0, pdf_env))[:, None]
        return ds, le, env

    ds, le, env = numpy_lanes()
    assert np.allclose(geo[:, :3], ds.wi, rtol=0, atol=1e-12) and np.array_equal(geo[:, 5] > 0, ds.delta)
    assert np.array_equal(geo[:, 3], ds.dist) and np.allclose(geo[:, 4], ds.pdf, rtol=1e-12, atol=0)
    scale = np.abs(le).max()
    assert scale > 0 and np.allclose(le_out, le, rtol=0, atol=1e-10 * scale), \
        f"emitter sample weight: max |diff| / max = {np.abs(le_out - le).max() / scale:.3g}"
    escale = max(np.abs(env).max(), 1e-300)
    assert np.allclose(env_out, env, rtol=0, atol=1e-10 * escale), "environment emission"
    for k in range(len(view.emitter_spectra)):
        _scaled_emitter(scene, k)
    _ds, le_t, env_t = numpy_lanes()
    assert not np.allclose(le_out, le_t, rtol=0, atol=1e-10 * scale), "negative twin (x1.02 spectra) passed"
    assert es.environment < 0 or not np.allclose(env_out, env_t, rtol=0, atol=1e-10 * escale), \
        "negative twin (x1.02 environment) passed"


# ------------------------------------------------------------------------------------------------
# 3. The compiled path loop against the numpy tracer, path by path
# ------------------------------------------------------------------------------------------------

@pytest.mark.parametrize("name", ALL)
def test03_compiled_path_loop_equals_numpy_tracer(name):
    """2048 paths of ``spec_smis`` through the compiled loop and the numpy tracer: the same
    estimate path by path (1e-10 of the largest), the same ray and invalid counts; twin: the numpy
    tracer with the first emitter's spectrum ×1.02 fails."""
    from test_spectral import _trace_both
    scene = _scene(name)
    a, b, sa, sb = _trace_both(scene, "spec_smis", seed=31)
    scale = np.abs(a).max()
    assert scale > 0 and np.isfinite(b).all()
    assert np.allclose(a, b, rtol=0.0, atol=1e-10 * scale), f"max |diff| / max = {np.abs(a - b).max() / scale:.3g}"
    assert (sa.rays, sa.invalid) == (sb.rays, sb.invalid)
    from transport.integrator import camera_rays
    from transport.spectral.tracer import trace_spectral
    from harness.registry import get_method
    view = scene.__dict__["_spectral_view"]
    _scaled_emitter(scene, 0)
    st = get_method("spec_smis").make().strategy
    rng = np.random.default_rng(31)
    o, d, tmax = camera_rays(scene, np.arange(2048) % (scene.camera.width * scene.camera.height), rng)
    lam, plam, nodes = st.draw_wavelengths(st.sampler(view), rng, 2048, False)
    t = trace_spectral(scene, view, o, d, lam, plam, rng, weight=st.weight, tmax=tmax, nodes=nodes)
    assert not np.allclose(t, b, rtol=0.0, atol=1e-10 * scale), "negative twin (x1.02 emitter spectrum) passed"


# ------------------------------------------------------------------------------------------------
# 4. Renders against llvm_ad_spectral
# ------------------------------------------------------------------------------------------------

def _renders(name, twin=False, method="spec_smis", **options):
    """SEEDS renders (``method``, Mitsuba's wavelength sampler unless ``options`` say otherwise);
    ``twin``: the first emitter's spectrum ×1.02."""
    from harness.registry import get_method
    from transport.result import Budget
    scene = _scene(name)
    if twin:
        _scaled_emitter(scene, 0)
    opts = dict(pdf="mitsuba") | options
    return [get_method(method).make(samples_per_pass=SPP // 2, **opts).render(scene, Budget(samples=SPP),
                                                                             seed=800 + k)
            for k in range(SEEDS)]


@pytest.mark.parametrize("name", PARITY)
def test04_parity_with_llvm_ad_spectral(name):
    """Our spectral PT renders the emitter's scene at parity with llvm_ad_spectral (image mean over
    4 seeds, block means of their average); the same seeds with the emitter's spectrum (envmap:
    its scale) ×1.02 fail both."""
    path = SCENES / f"{name}.xml"
    ref = _reference(path)
    results = _renders(name)
    for r in results:
        assert np.all(np.isfinite(r.image)) and r.counters.get("nonfinite_pixels", 0) == 0
    ok, z = _image_mean_test(results, ref)
    assert ok, f"{name}: image mean z = {np.round(z.z, 2)} (relative s.e. {np.round(z.std_err / z.mean, 4)})"
    zb = _block_test(results, ref)
    assert zb.passed, f"{name}: {zb.n_failed} of {zb.n_tests} block tests failed (worst p = {zb.worst_p:.2e})"
    twins = _renders(name, twin=True)
    ok_t, z_t = _image_mean_test(twins, ref)
    assert not ok_t, f"{name}: negative twin (x1.02 emitter) passed, z = {np.round(z_t.z, 2)}"
    zb_t = _block_test(twins, ref)
    assert not zb_t.passed, f"{name}: block twin (x1.02 emitter) passed (worst p = {zb_t.worst_p:.2e})"


@pytest.mark.parametrize("name, method", [("envmap", "spec_is_adaptive"), ("spot_irregular", "spec_smis"),
                                          ("directional", "spec_is")])
def test05_scene_wavelength_pdf_parity(name, method):
    """The scene's p(λ) with the new emitters' power weights (spot, directional, the envmap's mean
    spectrum) and the adaptive pilot's p(λ) keep the estimate unbiased: parity with
    llvm_ad_spectral as test04 (the method's own p(λ)); twin: the emitter ×1.02 fails."""
    from transport.spectral import load_spectral_scene
    view = load_spectral_scene(SCENES / f"{name}.xml", params=RES).__dict__["_spectral_view"]
    lam = np.linspace(361.0, 829.0, 300)
    assert np.all(view.wavelength_pdf.pdf(lam) > 0)
    ref = _reference(SCENES / f"{name}.xml")
    from harness.registry import get_method
    pdf = get_method(method).make().strategy.pdf
    results = _renders(name, method=method, pdf=pdf)
    ok, z = _image_mean_test(results, ref)
    assert ok, f"{name}/{method}: image mean z = {np.round(z.z, 2)}"
    zb = _block_test(results, ref)
    assert zb.passed, f"{name}/{method}: {zb.n_failed} of {zb.n_tests} block tests failed (worst p = {zb.worst_p:.2e})"
    twins = _renders(name, twin=True, method=method, pdf=pdf)
    assert not _image_mean_test(twins, ref)[0], f"{name}/{method}: negative twin (x1.02 emitter) passed"
    assert not _block_test(twins, ref).passed, f"{name}/{method}: block twin (x1.02 emitter) passed"
