"""Parity of our path tracer with stock Mitsuba 3 on the parity scenes.

For each scene in ``scenes/pt/``: our PT at N spp against Mitsuba at 16·N spp.

The check has two parts, both at a stated false-alarm rate:

* a per-block z-test (8×8 blocks, variances from per-pass estimates, Šidák-corrected to a family
  false-alarm rate of 1 % per scene; ``harness.stats.block_ztest``);
* a whole-image z-test of the mean of each channel (Šidák over 3 channels, family rate 1e-3):
  the block test catches local errors, this one the small global ones (a 2 % change of one BSDF
  parameter moves many blocks by less than their noise, but the image mean by many sigmas).

and the SMAPE between the two images after 8×8 box filtering (the z-test's blocks; this stands in for
convergence at test-time budgets, where caustics through glass are still noisy per pixel) must be
below 1 %. A negative test perturbs one BSDF parameter by 2 % and shows
that the check fails. The per-sample variance matches Mitsuba's too (a t-test of the log variance
ratio over 8x8 tiles); its negative test changes only the Russian roulette.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from scipy import special

from baselines.pt import PathTracer
from harness.coverage import seed_parity
from harness.references import render_reference
from harness.stats import block_reduce, block_ztest, sidak_level
from harness.metrics import smape
from transport import Budget
from transport.scene import load_scene

SCENES = Path(__file__).resolve().parents[1] / "scenes" / "pt"
RES = {"width": 64, "height": 64}
N_SPP = 128          # ours
REF_SPP = 16 * N_SPP  # Mitsuba (>= 16 N: its noise is negligible beside ours)
# Mitsuba accumulates in float32: pixels that see only a constant emitter have zero sample
# variance but differ from ours by float32 rounding (~1e-7 relative). Floor the variances at that
# quantisation level so such blocks compare equal instead of dividing 1e-8 by 0.
FLOAT32_REL = 2e-6


def downsample(img, k=8):
    H, W, C = img.shape
    return img.reshape(H // k, k, W // k, k, C).mean(axis=(1, 3))


def parity_check(img, img_var, ref, ref_var, *, alpha_blocks=0.01, alpha_global=1e-3):
    floor = (FLOAT32_REL * np.abs(ref)) ** 2
    # Same estimator on both sides under H0, so pool the per-sample variance (harness.stats notes:
    # 8-pass variance estimates of caustic pixels are too noisy to use alone).
    blocks = block_ztest(img, img_var + floor, ref, ref_var + floor, block=8, alpha=alpha_blocks,
                         pool_spp=(N_SPP, REF_SPP))
    n_pix = img.shape[0] * img.shape[1]
    diff = (img - ref).reshape(-1, 3).mean(axis=0)
    var = (img_var + ref_var + 2 * floor).reshape(-1, 3).sum(axis=0) / n_pix**2
    z = diff / np.sqrt(var)
    p = special.erfc(np.abs(z) / np.sqrt(2.0))
    global_ok = bool(np.all(p >= sidak_level(alpha_global, 3)))
    err = smape(downsample(ref), downsample(img))
    return blocks, z, global_ok, err


def render_ours(scene_path, seed=1, scene=None):
    scene = scene or load_scene(scene_path, params=RES)
    return PathTracer(samples_per_pass=N_SPP // 8).render(scene, Budget(samples=N_SPP), seed=seed)


@pytest.fixture(scope="module")
def ours_renders():
    cache = {}

    def get(name):
        if name not in cache:
            cache[name] = render_ours(SCENES / f"{name}.xml")
        return cache[name]
    return get


@pytest.fixture(scope="module")
def references():
    cache = {}

    def get(name):
        if name not in cache:
            cache[name] = render_reference(SCENES / f"{name}.xml", spp=REF_SPP, passes=8, seed=0,
                                           params=RES)
        return cache[name]
    return get


@pytest.mark.parametrize("name", ["cbox_diffuse", "glossy", "glass_mirror", "point_env"])
def test01_pt_matches_mitsuba(name, references, ours_renders):
    ref = references(name)
    ours = ours_renders(name)
    blocks, z, global_ok, err = parity_check(ours.image, ours.variance, ref.image, ref.variance)
    assert blocks.passed, blocks.summary()
    assert global_ok, f"image-mean z-scores {z}"
    assert err < 0.01, f"SMAPE of 8x8-filtered images {err:.4f} >= 1 %"


def test02_perturbed_bsdf_fails(references):
    """Scaling the Cornell box's white reflectance by 1.02 must fail the parity check."""
    name = "cbox_diffuse"
    ref = references(name)
    scene = load_scene(SCENES / f"{name}.xml", params=RES)
    from transport.bsdfs import Diffuse
    changed = 0
    for b in scene.bsdfs:
        if isinstance(b, Diffuse) and b.reflectance.mean() > 0.3:   # the white walls, floor, ceiling, boxes
            b.reflectance = b.reflectance * 1.02
            changed += 1
    assert changed >= 1, "no bright diffuse BSDF to perturb in the Cornell box"
    ours = render_ours(None, scene=scene)
    blocks, z, global_ok, err = parity_check(ours.image, ours.variance, ref.image, ref.variance)
    assert not (blocks.passed and global_ok and err < 0.01), \
        f"a 2 % reflectance change went undetected (z={z}, smape={err:.4f})"


# t of the mean log variance ratio over the 64 blocks of 8x8 pixels (63 degrees of freedom): a
# two-sided false-alarm rate of ~3e-5 per scene.
VARIANCE_T_MAX = 4.5


def variance_ratio_t(ours_var, ours_spp, ref_var, ref_spp, block=8):
    """Per-sample variance of our PT against Mitsuba's, per ``block × block`` tile.

    The per-pixel variance of one sample is ``spp · Var[mean]`` on both sides (estimated from
    the passes); per tile ``r_b = log(Σ σ²_ours / Σ σ²_mitsuba)`` over its pixels and channels.
    Tiles are independent (box filter), so the mean of ``r_b`` over tiles has a t statistic with
    ``tiles − 1`` degrees of freedom. Returns ``(mean r, its standard error, t)``."""
    so = block_reduce((ours_spp * np.asarray(ours_var, np.float64)).sum(-1, keepdims=True), block)[0]
    sm = block_reduce((ref_spp * np.asarray(ref_var, np.float64)).sum(-1, keepdims=True), block)[0]
    ok = (so > 0) & (sm > 0)
    r = np.log(so[ok] / sm[ok])
    se = r.std(ddof=1) / np.sqrt(r.size)
    return float(r.mean()), float(se), float(r.mean() / se)


@pytest.mark.parametrize("name", ["cbox_diffuse", "glossy", "glass_mirror", "point_env"])
def test03_pt_variance_matches_mitsuba(name, references, ours_renders):
    """Our PT has Mitsuba's per-pixel variance (same strategies, MIS heuristic and Russian
    roulette), not only its mean: |t| of the mean log variance ratio over 8x8 tiles < 4.5
    (measured: mean log ratio within ±0.05, standard error 1.4-2.7 %, so a variance change of
    ~10 % fails)."""
    ref, ours = references(name), ours_renders(name)
    mean, se, t = variance_ratio_t(ours.variance, N_SPP, ref.variance, REF_SPP)
    assert abs(t) < VARIANCE_T_MAX, f"per-sample variance / Mitsuba's: exp({mean:.3f} ± {se:.3f})"


def test04_variance_check_sees_other_roulette(references):
    """Negative twin of test03: the same path tracer with Russian roulette from depth 1 (unbiased,
    more variance: +30 % on the Cornell box) fails the variance check."""
    name = "cbox_diffuse"
    scene = load_scene(SCENES / f"{name}.xml", params=RES)
    scene.integrator.rr_depth = 1
    ours = render_ours(None, scene=scene)
    mean, se, t = variance_ratio_t(ours.variance, N_SPP, references(name).variance, REF_SPP)
    assert abs(t) >= VARIANCE_T_MAX, f"roulette from depth 1 went undetected: t = {t:.2f}"


# ---------------------------------------------------------------------------------------------
# Plugin parity across independent seeds: filters (which correlate neighbouring pixels), the
# direct integrator, hide_emitters with the lamp in view, the spectrum forms RGB variants render.
# Each side renders SEEDS independent images; Welch t-tests per channel on the image mean and per
# 8x8 block and channel (Šidák over all tests), so no independence of pixels is assumed.
# ---------------------------------------------------------------------------------------------

PLUGINS = SCENES / "plugins"
SEEDS = 8
PLUGIN_SPP, PLUGIN_REF_SPP = 64, 256
_plugin_refs: dict = {}


def _mitsuba_seeds(path):
    """SEEDS independent Mitsuba llvm_ad_rgb images (PLUGIN_REF_SPP each) of ``path``, cached."""
    from harness.references import _MitsubaSession
    key = str(path)
    if key not in _plugin_refs:
        with _MitsubaSession(path, variant="rgb", integrator=None, params=None, threads=None) as s:
            s.warm_up()
            _plugin_refs[key] = np.stack([s.render_pass(PLUGIN_REF_SPP, 7, k)[0] for k in range(SEEDS)])
    return _plugin_refs[key]


def _ours_seeds(scene):
    return np.stack([PathTracer(samples_per_pass=PLUGIN_SPP).render(scene, Budget(samples=PLUGIN_SPP),
                                                                    seed=100 + k).image for k in range(SEEDS)])


PLUGIN_SCENES = ["gaussian_default", "tent", "direct", "hide_emitters", "spectrum_forms", "spectrum_slots",
                 "analytic_shapes", "thindielectric", "spot", "directional", "instances", "crop", "envmap",
                 "real_scene"]


@pytest.mark.parametrize("name", PLUGIN_SCENES)
def test05_plugin_scene_matches_mitsuba(name):
    path = PLUGINS / f"{name}.xml"
    ok, why = seed_parity(_ours_seeds(load_scene(path)), _mitsuba_seeds(path))
    assert ok, f"{name}: {why}"


@pytest.mark.parametrize("name", PLUGIN_SCENES)
def test06_plugin_parity_sees_2_percent(name):
    """Negative twin of test05: every emitter 2 % brighter fails the same check at the same budget."""
    path = PLUGINS / f"{name}.xml"
    scene = load_scene(path)
    for e in scene.emitters:
        for attr in ("radiance", "intensity", "irradiance", "scale"):
            if hasattr(e, attr):
                setattr(e, attr, getattr(e, attr) * 1.02)
    ok, why = seed_parity(_ours_seeds(scene), _mitsuba_seeds(path))
    assert not ok, f"{name}: a 2 % brighter light went undetected ({why})"


def test07_filter_is_not_box():
    """The gaussian scene's reference is not matched by the box-filtered image (the filter test
    sees the filter, not only the light)."""
    from transport.film import PixelFilter
    path = PLUGINS / "gaussian_default.xml"
    scene = load_scene(path)
    scene.rfilter = PixelFilter("box")
    ok, why = seed_parity(_ours_seeds(scene), _mitsuba_seeds(path), block=4)
    assert not ok, f"box instead of gaussian went undetected ({why})"


def test08_render_and_compare_verbs(tmp_path, capsys):
    """``cmis-bench render`` writes an EXR; ``compare`` writes the table, the images and the page,
    with methods that cannot honour the scene (box-only methods on a gaussian film: the spectral
    ones) refused; path reuse renders it."""
    from harness import cli
    from harness.references import read_exr
    out = tmp_path / "x.exr"
    assert cli.main(["render", str(PLUGINS / "hide_emitters.xml"), "--method", "pt", "--spp", "2",
                     "-o", str(out), "-q"]) == 0
    assert read_exr(out).shape == (32, 32, 3)
    cmp = tmp_path / "cmp"
    assert cli.main(["compare", str(PLUGINS / "gaussian_default.xml"), "--methods", "pt,smis_exact,spec_smis",
                     "--spp", "32", "--ref-spp", "512", "--out", str(cmp), "-q"]) == 0
    table = (cmp / "table.md").read_text()
    assert "| pt | 32 |" in table, table
    assert "| smis_exact | 32 |" in table, table
    assert "| spec_smis | – |" in table and 'rfilter type="gaussian"' in table, table
    assert {"reference.exr", "pt.exr", "pt.png", "index.html", "table.json"} <= {p.name for p in cmp.iterdir()}
    assert cli.main(["render", str(PLUGINS / "nope.xml"), "--method", "pt", "--spp", "1", "-o", str(out)]) == 2
    assert "scene file not found" in capsys.readouterr().err


def _spectral_seeds(path, scale=1.0):
    """SEEDS spectral renders (``hero_uniform``, 128 spp: four wavelengths a path, so the image mean's
    standard error is 0.13-0.14 % per channel, where single-wavelength ``spec_uniform``'s 0.6-1.3 %
    left the 2 % twin below its power) and SEEDS Mitsuba llvm_ad_spectral images (1024 spp) of
    ``path``; ours times ``scale``."""
    from harness.references import _MitsubaSession
    from harness.registry import get_method
    key = ("spectral", str(path))
    if key not in _plugin_refs:
        with _MitsubaSession(path, variant="spectral", integrator=None, params=None, threads=None) as s:
            s.warm_up()
            ref = np.stack([s.render_pass(1024, 7, k)[0] for k in range(SEEDS)])
        scene = load_scene(path)
        ours = []
        for k in range(SEEDS):
            renderer = get_method("hero_uniform").make(samples_per_pass=128)
            renderer.reads_spectra = True     # the spectral methods read these spectra themselves
            ours.append(renderer.render(scene, Budget(samples=128), seed=100 + k).image)
        _plugin_refs[key] = (np.stack(ours), ref)
    ours, ref = _plugin_refs[key]
    return ours * scale, ref


@pytest.mark.parametrize("scale, match", [(1.0, True), (1.02, False)])
def test09_spectral_only_forms_match_mitsuba_spectral(scale, match):
    """irregular / regular / blackbody spectra (which RGB methods refuse) load, and the spectral
    core renders them at parity with llvm_ad_spectral; its twin, 2 % brighter (the same as every
    light 2 % brighter), fails at the same budget."""
    path = PLUGINS / "spectral_forms.xml"
    assert len(load_scene(path).rgb_refusals) == 3
    ok, why = seed_parity(*_spectral_seeds(path, scale))
    assert ok == match, why


def test10_the_old_silently_wrong_images_fail(monkeypatch):
    """The plugin tests see the images the core used to render: ``direct`` as full path tracing,
    and hide_emitters shading the lamp's own surface instead of what lies behind it."""
    import transport.integrator as I
    path = PLUGINS / "direct.xml"
    scene = load_scene(path)
    scene.integrator.max_depth = -1
    ok, why = seed_parity(_ours_seeds(scene), _mitsuba_seeds(path))
    assert not ok, f"direct rendered as path max_depth -1 went undetected ({why})"
    monkeypatch.setattr(I, "skip_area_emitters", lambda G, tracer, d, prim, hu, hv, stats: (prim, hu, hv))
    path = PLUGINS / "hide_emitters.xml"
    ok, why = seed_parity(_ours_seeds(load_scene(path)), _mitsuba_seeds(path))
    assert not ok, f"hide_emitters without the pass-through went undetected ({why})"


def test11_coverage_table_fast_subset(tmp_path):
    """``cmis-bench coverage`` on a few rows: the base scene at parity, an unsupported filter and
    media for pt refused with their one-line reasons, and the table written."""
    from harness.coverage import VARIANTS, coverage_rows, write_coverage
    pick = {"base (gaussian filter, the default)", "rfilter mitchell", "volpath + homogeneous medium"}
    rows = coverage_rows([v for v in VARIANTS if v[0] in pick], seeds=SEEDS, spp=PLUGIN_SPP)
    by = {r["plugin"]: r for r in rows}
    assert by["base (gaussian filter, the default)"]["status"] == "parity", by
    assert by["rfilter mitchell"]["status"] == "refused" and "'mitchell'" in by["rfilter mitchell"]["detail"]
    assert "does not render participating media" in by["volpath + homogeneous medium"]["detail"]
    write_coverage(rows, tmp_path / "coverage.md", seeds=SEEDS, spp=PLUGIN_SPP)
    assert (tmp_path / "coverage.md").read_text().count("\n| ") == 4


@pytest.mark.parametrize("change", ["hard edge", "beam x1.02", "direction 1 degree"])
def test12_spot_and_directional_shape_is_seen(change):
    """The spot and directional tests see more than the lights' brightness: a spot without its
    falloff ramp (beam_width = cutoff_angle), one with a 2 % wider beam and a sun turned by 1°
    each fail the same check at the same budget."""
    name = "directional" if change.startswith("direction") else "spot"
    path = PLUGINS / f"{name}.xml"
    scene = load_scene(path)
    e = scene.emitters[0]
    if change == "hard edge":
        e.beam_width = e.cutoff
    elif change == "beam x1.02":
        e.cutoff, e.beam_width = e.cutoff * 1.02, e.beam_width * 1.02
    else:
        c, s = np.cos(np.radians(1.0)), np.sin(np.radians(1.0))
        e.to_light = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]) @ e.to_light
    ok, why = seed_parity(_ours_seeds(scene), _mitsuba_seeds(path))
    assert not ok, f"{name} with {change} went undetected ({why})"


def _mapped_normals_by_M(V, N, M):
    """Instance normals mapped by ``M`` itself, not its inverse transpose."""
    V = V @ M[:3, :3].T + M[:3, 3]
    if N is not None:
        N = N @ M[:3, :3].T
        N = N / np.linalg.norm(N, axis=1, keepdims=True)
    return V, N


@pytest.mark.parametrize("change", ["normals by to_world", "instances 2 % larger"])
def test13_instance_transform_is_seen(change, monkeypatch):
    """The instances test sees the instance's geometry, not only the light: normals mapped by the
    instance's to_world instead of its inverse transpose (under the non-uniform scale), or every
    instance 2 % larger, fail the same check at the same budget."""
    import transport.scene as S
    exact = S._transformed
    if change == "normals by to_world":
        monkeypatch.setattr(S, "_transformed", _mapped_normals_by_M)
    else:
        # scaled about each instance's origin: the linear part x 1.02, the translation kept
        monkeypatch.setattr(S, "_transformed", lambda V, N, M: exact(V, N, M @ np.diag([1.02, 1.02, 1.02, 1.0])))
    path = PLUGINS / "instances.xml"
    ok, why = seed_parity(_ours_seeds(load_scene(path)), _mitsuba_seeds(path))
    assert not ok, f"instances with {change} went undetected ({why})"


def test14_crop_window_one_pixel_off_is_seen():
    """The crop test sees where the window lies: the same 24x16 window one pixel to the right of
    Mitsuba's fails the same check at the same budget (and a method that cannot render a crop
    refuses it)."""
    path = PLUGINS / "crop.xml"
    scene = load_scene(path)
    scene.camera.crop_x += 1
    ok, why = seed_parity(_ours_seeds(scene), _mitsuba_seeds(path))
    assert not ok, f"a window one pixel off went undetected ({why})"


def test15_coverage_rows_of_the_new_plugins():
    """``cmis-bench coverage``'s rows for spot and directional lights (each the only light), an
    instance of a shapegroup and an off-centre crop window are at parity; a textured spot is
    refused in one line naming the XML plugin."""
    from harness.coverage import VARIANTS, coverage_rows
    pick = {"spot (the only light)", "directional (the only light)", "instance of a shapegroup",
            "film crop window", "spot with a texture"}
    rows = {r["plugin"]: r for r in coverage_rows([v for v in VARIANTS if v[0] in pick], seeds=SEEDS,
                                                  spp=PLUGIN_SPP)}
    assert set(rows) == pick
    for label in pick - {"spot with a texture"}:
        assert rows[label]["status"] == "parity", rows[label]
    assert rows["spot with a texture"]["status"] == "refused"
    assert "unsupported Mitsuba plugin 'spot'" in rows["spot with a texture"]["detail"]


def test16_envmap_orientation_is_seen():
    """The envmap test sees the map's orientation, not only its brightness: the map turned by one
    texel (1/32 of a turn about its axis) fails the same check at the same budget. (A wrong sampling
    pdf is the chi-square test's: tests/test_envmap.py.)"""
    path = PLUGINS / "envmap.xml"
    scene = load_scene(path)
    e = scene.emitters[-1]
    e.data = np.roll(e.data, 1, axis=1)
    ok, why = seed_parity(_ours_seeds(scene), _mitsuba_seeds(path))
    assert not ok, f"the envmap turned by one texel went undetected ({why})"


def test17_coverage_rows_of_envmap():
    """``cmis-bench coverage``'s envmap rows: the envmap as the only light of the base scene is at
    parity, and so is one beside the area light (NEE picks one of the two); one whose to_world scales
    directions is refused in one line naming the XML plugin."""
    from harness.coverage import VARIANTS, coverage_rows
    pick = {"envmap (the only light)", "envmap beside the area light", "envmap with a scaling to_world"}
    rows = {r["plugin"]: r for r in coverage_rows([v for v in VARIANTS if v[0] in pick], seeds=SEEDS,
                                                  spp=PLUGIN_SPP)}
    assert set(rows) == pick
    assert rows["envmap (the only light)"]["status"] == "parity", rows
    assert rows["envmap beside the area light"]["status"] == "parity", rows
    refused = rows["envmap with a scaling to_world"]
    assert refused["status"] == "refused" and "unsupported Mitsuba plugin 'envmap'" in refused["detail"], refused
    assert "to_world is not a rotation" in refused["detail"], refused


@pytest.mark.parametrize("ours_hide, match", [(True, True), (False, False)])
def test18_envmap_hidden_from_camera_rays(tmp_path, ours_hide, match):
    """``hide_emitters`` hides the envmap along camera rays, as Mitsuba does (the sky pixels go
    black; the map still lights the scene): at parity; the twin, the map left visible in ours only,
    fails the same check."""
    sky = PLUGINS / "envmap_sky.hdr"
    text = (PLUGINS / "envmap.xml").read_text().replace('value="envmap_sky.hdr"', f'value="{sky}"')
    old = '<integer name="max_depth" value="6"/>'
    assert old in text
    path = tmp_path / "envmap_hidden.xml"
    path.write_text(text.replace(old, old + '<boolean name="hide_emitters" value="true"/>'))
    scene = load_scene(path)
    assert scene.integrator.hide_emitters
    scene.integrator.hide_emitters = ours_hide
    ok, why = seed_parity(_ours_seeds(scene), _mitsuba_seeds(path))
    assert ok == match, why
