"""Tests of harness.references (Mitsuba references), harness.stats (block z-tests) and the parity scenes.

All renders are tiny (32×32, ≤ 256 spp). Statistical checks use fixed seeds; each states its
false-alarm rate. Run: ``.venv/bin/pytest tests/test_references.py -x -q``.
"""
from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from scipy import stats as sps

from harness import references as R
from harness.stats import (block_reduce, block_ztest, save_error_images, sidak_level, ztest_mean)
from transport.errors import SceneError

ROOT = Path(__file__).resolve().parents[1]
SCENES = ROOT / "scenes"
CBOX = SCENES / "pt" / "cbox_diffuse.xml"
GLOSSY = SCENES / "pt" / "glossy.xml"
TINY = {"width": 32, "height": 32}


@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    return tmp_path_factory.mktemp("refs")


@pytest.fixture(scope="module")
def cbox_ref(cache):
    """Cornell box, 32×32, 256 spp in 16 passes, seed 0 (shared by several tests)."""
    return R.render_reference(CBOX, spp=256, passes=16, seed=0, params=TINY, cache_dir=cache)


def _copy_scene(src: Path, dst_dir: Path) -> Path:
    """Copy a parity scene with its meshes folder into dst_dir."""
    dst_dir.mkdir(parents=True, exist_ok=True)
    shutil.copy(src, dst_dir / src.name)
    if (src.parent / "meshes").is_dir() and not (dst_dir / "meshes").exists():
        shutil.copytree(src.parent / "meshes", dst_dir / "meshes")
    return dst_dir / src.name


# ------------------------------------------------------------------------------------------------
# Parity scenes and manifest
# ------------------------------------------------------------------------------------------------

def test01_scenes_are_reproducible(tmp_path):
    """scenes/make_scenes.py regenerates the committed files byte for byte."""
    from scenes import make_scenes
    written = make_scenes.generate(tmp_path)
    assert len(written) == 6
    for p in written:
        committed = SCENES / p.relative_to(tmp_path)
        assert committed.is_file(), f"{committed} is not committed (run python -m scenes.make_scenes)"
        assert committed.read_bytes() == p.read_bytes(), f"{committed} differs from make_scenes.py output"


def test02_scenes_declare_defaults_and_box_filter():
    import xml.etree.ElementTree as ET
    for xml in sorted((SCENES / "pt").glob("*.xml")):
        root = ET.parse(xml).getroot()
        defaults = {d.get("name") for d in root.iter("default")}
        assert {"width", "height", "spp", "max_depth"} <= defaults, xml
        assert [f.get("type") for f in root.iter("rfilter")] == ["box"], xml
        text = xml.read_text()
        for p in ("$width", "$height", "$spp", "$max_depth"):
            assert p in text, (xml, p)


#: A reference must have at least this many times the samples of a method's largest equal-sample
#: budget (spp applications): its noise is then at most a quarter of the method's at equal
#: per-sample variance, so the metrics and bias tests measure the method, not the reference.
REFERENCE_SPP_FACTOR = 16


def _manifest_problems(scenes: dict) -> list[str]:
    """What breaks the manifests' properties (test03), one line per problem."""
    from harness.manifest import MIN_SEEDS
    from harness.registry import get_application, load_all
    registered = load_all()
    problems = []
    for name, e in scenes.items():
        if not e.file.is_file():
            problems.append(f"{name}: {e.file} missing")
        problems += [f"{name}: method {m!r} is not registered" for m in e.methods or ()
                     if m not in registered]
        spp_budgets = get_application(e.application).budget_unit == "spp"
        for prof, p in e.profiles.items():
            if p.seeds < MIN_SEEDS:
                problems.append(f"{name}/{prof}: {p.seeds} seeds")
            if spp_budgets and p.samples and p.reference_spp < REFERENCE_SPP_FACTOR * max(p.samples):
                problems.append(f"{name}/{prof}: reference {p.reference_spp} spp < "
                                f"{REFERENCE_SPP_FACTOR} x {max(p.samples)}")
    return problems


def test03_manifest_references_outconverge_budgets():
    """Every profile of every manifest: the scene file exists, its methods are registered, at
    least 3 seeds (error bars), and, where budgets are in samples per pixel, the reference has
    REFERENCE_SPP_FACTOR x the largest equal-sample budget. Properties, not the profile values:
    budgets and resolutions may change freely within them. Negative twin: a reference of 8 x the
    largest budget, 2 seeds and an unknown method are each reported."""
    from dataclasses import replace
    from harness.manifest import load_manifests
    scenes = load_manifests().scenes
    assert not _manifest_problems(scenes)
    e = scenes["cbox_diffuse"]
    q = e.profile("quick")
    broken = {"a": replace(e, profiles={"quick": replace(q, reference_spp=8 * max(q.samples))}),
              "b": replace(e, profiles={"quick": replace(q, seeds=2)}),
              "c": replace(e, methods=("no_such_method",))}
    got = _manifest_problems(broken)
    assert len(got) == 3 and [g[0] for g in got] == ["a", "b", "c"], got


def test03b_job_seeds_distinct_and_apart_from_calibration():
    """No two jobs of a profile share a random stream (scene x method x seed index), and none
    uses a stream of the path-reuse parameter search's calibration seeds (its parameters would
    then be tuned on the renders they are reported on)."""
    from benchmarks.tune_path_reuse import CALIBRATION_ROOT
    from harness.manifest import load_manifests
    from harness.registry import load_all
    from harness.runner import job_seed
    manifest, registered = load_manifests(), load_all()
    for prof in manifest.profile_names():
        root = int(manifest.defaults(prof).get("root_seed", 0))
        assert root != CALIBRATION_ROOT, prof
        seeds, n_jobs = set(), 0
        for name, e in manifest.scenes.items():
            if prof not in e.profiles:
                continue
            methods = e.methods or [m for m, spec in registered.items() if spec.application == e.application]
            for m in methods:
                for i in range(e.profile(prof).seeds):
                    seeds.add(job_seed(root, name, m, i)[0])
                    n_jobs += 1
        assert len(seeds) == n_jobs, f"{prof}: {n_jobs - len(seeds)} jobs share a seed"
        calibration = {job_seed(CALIBRATION_ROOT, s, "calibration", i)[0]
                       for s in manifest.scenes for i in range(8)}
        assert not seeds & calibration, prof
    # The check sees a shared stream: the same (scene, method, index) twice is one seed.
    assert job_seed(0, "pr_cbox", "psf", 1) == job_seed(0, "pr_cbox", "psf", 1)
    assert job_seed(0, "pr_cbox", "psf", 1)[0] != job_seed(0, "pr_cbox", "psf", 2)[0]


def test04_scene_files_and_content_hash(tmp_path):
    files = R.scene_files(GLOSSY)
    assert files[0] == GLOSSY.resolve()
    assert (SCENES / "pt" / "meshes" / "icosphere.obj").resolve() in files
    scene = _copy_scene(GLOSSY, tmp_path)
    h0 = R.scene_content_hash(scene)
    assert h0 == R.scene_content_hash(scene)
    assert h0 != R.scene_content_hash(scene, {"width": 32})
    obj = tmp_path / "meshes" / "icosphere.obj"
    obj.write_text(obj.read_text() + "# edited\n")
    assert R.scene_content_hash(scene) != h0, "editing a referenced mesh must change the hash"


def test05_pt_method_registered():
    from harness.registry import get_method
    spec = get_method("pt")
    assert spec.application == "pt" and spec.role == "baseline" and not spec.biased
    from baselines.pt import PathTracer
    assert isinstance(spec.make(), PathTracer)


# ------------------------------------------------------------------------------------------------
# References
# ------------------------------------------------------------------------------------------------

def test10_reference_shapes_and_files(cbox_ref):
    ref = cbox_ref
    assert ref.image.shape == ref.variance.shape == (32, 32, 3)
    assert ref.image.dtype == ref.variance.dtype == np.float32
    assert ref.spp == 256 and ref.passes == 16 and ref.spp_per_pass == 16
    assert ref.mitsuba_variant in ("llvm_ad_rgb", "scalar_rgb")
    assert ref.path.is_file() and ref.path.name.startswith("cbox_diffuse-rgb-256spp-")
    assert len(ref.pass_times) == 16 and ref.wall_time == pytest.approx(sum(ref.pass_times))
    assert np.all(ref.variance >= 0) and np.all(np.isfinite(ref.image))
    import OpenEXR
    with OpenEXR.File(str(ref.path)) as f:
        assert f.channels()["RGB"].pixels.dtype == np.float32  # float32 EXR, not the film's float16
    back = R.load_reference(ref.path)
    np.testing.assert_array_equal(back.image, ref.image)
    np.testing.assert_array_equal(back.variance, ref.variance)
    assert back.cache_hit and back.key == ref.key and back.spp == 256


def test11_deterministic_for_seed(cbox_ref, tmp_path):
    again = R.render_reference(CBOX, spp=256, passes=16, seed=0, params=TINY, cache_dir=tmp_path)
    assert not again.cache_hit
    np.testing.assert_array_equal(again.image, cbox_ref.image)
    np.testing.assert_array_equal(again.variance, cbox_ref.variance)
    other = R.render_reference(CBOX, spp=256, passes=16, seed=1, params=TINY, cache_dir=tmp_path)
    assert not np.array_equal(other.image, cbox_ref.image)


def test12_cache_hit_and_misses(tmp_path):
    scene = _copy_scene(GLOSSY, tmp_path / "scene")
    cache = tmp_path / "cache"
    kw = dict(passes=4, params=TINY, cache_dir=cache)
    a = R.render_reference(scene, spp=16, **kw)
    b = R.render_reference(scene, spp=16, **kw)
    assert not a.cache_hit and b.cache_hit and b.path == a.path
    np.testing.assert_array_equal(a.image, b.image)
    # spp change -> miss
    c = R.render_reference(scene, spp=32, **kw)
    assert not c.cache_hit and c.path != a.path
    # scene-file change -> miss
    scene.write_text(scene.read_text().replace('value="6, 5.6, 5"', 'value="6, 5.6, 5.1"'))
    d = R.render_reference(scene, spp=16, **kw)
    assert not d.cache_hit and d.key != a.key
    # referenced mesh change -> miss
    obj = scene.parent / "meshes" / "icosphere.obj"
    obj.write_text(obj.read_text() + "# edited\n")
    e = R.render_reference(scene, spp=16, **kw)
    assert not e.cache_hit and e.key != d.key
    # params and integrator are part of the key
    f = R.render_reference(scene, spp=16, passes=4, params={**TINY, "max_depth": 3}, cache_dir=cache)
    g = R.render_reference(scene, spp=16, integrator={"type": "path", "max_depth": 3}, **kw)
    assert len({e.key, f.key, g.key}) == 3
    assert R.render_reference(scene, spp=16, **kw).cache_hit


def test13_variance_estimate_is_calibrated(cbox_ref, cache):
    """z of two independent 256-spp renders is ~N(0,1) per pixel-channel.

    3072 z values with per-pixel variances from 16 passes each (≈30 d.o.f. per pixel: t-like,
    std ≈ 1.035). Tolerances: |mean| < 0.1 is 5.5 standard errors (1/√3072 = 0.018), std within
    [0.9, 1.12] is ≥ 6 standard errors of the sample std (0.013) around 1.035; false-alarm rate
    < 1e-6 for a calibrated estimate. A variance off by a factor 1.5 moves the std by ≥ 0.18.
    """
    other = R.render_reference(CBOX, spp=256, passes=16, seed=12345, params=TINY, cache_dir=cache)
    v = cbox_ref.variance.astype(np.float64) + other.variance
    m = v > 0
    assert m.mean() > 0.95
    z = (cbox_ref.image - other.image.astype(np.float64))[m] / np.sqrt(v[m])
    assert abs(z.mean()) < 0.1, z.mean()
    assert 0.9 < z.std() < 1.12, z.std()


def test14_scalar_fallback_when_forced(cbox_ref, cache, monkeypatch):
    """CMIS_MITSUBA_VARIANT=scalar renders with scalar_rgb; the image agrees with the default one.

    Block z-test (4×4 blocks) at family false-alarm rate 1 %.
    """
    monkeypatch.setenv("CMIS_MITSUBA_VARIANT", "scalar")
    assert R.mitsuba_variant("rgb") == "scalar_rgb" and R.mitsuba_variant("spectral") == "scalar_spectral"
    s = R.render_reference(CBOX, spp=64, passes=8, seed=3, params=TINY, cache_dir=cache)
    assert s.mitsuba_variant == "scalar_rgb"
    res = block_ztest(s.image, s.variance, cbox_ref.image, cbox_ref.variance, block=4, alpha=0.01)
    assert res.passed, res.summary()
    monkeypatch.setenv("CMIS_MITSUBA_VARIANT", "bogus")
    with pytest.raises(ValueError, match="CMIS_MITSUBA_VARIANT='bogus' is not valid"):
        R.mitsuba_variant("rgb")


def test15_equal_time_respects_budget():
    """Passes accumulate until the summed render time reaches the budget: within one pass of it."""
    seconds = 0.4
    r = R.render_reference_equal_time(CBOX, seconds=seconds, spp_per_pass=2, params=TINY)
    assert r.path is None and r.passes == len(r.pass_times) >= 2 and r.spp == 2 * r.passes
    assert r.wall_time == pytest.approx(sum(r.pass_times))
    assert r.wall_time >= seconds
    assert r.wall_time - r.pass_times[-1] < seconds, "rendered a pass after the budget was spent"
    capped = R.render_reference_equal_time(CBOX, seconds=60, spp_per_pass=2, params=TINY, max_passes=3)
    assert capped.passes == 3
    with pytest.raises(ValueError, match="seconds must be > 0"):
        R.render_reference_equal_time(CBOX, seconds=0, spp_per_pass=2)


def test16_integrator_override(cache):
    """max_depth 1 shows only directly visible emitters: the light is the only nonzero region."""
    d1 = R.render_reference(CBOX, spp=16, passes=2, params=TINY, cache_dir=cache,
                            integrator={"type": "path", "max_depth": 1})
    nonzero = (d1.image > 0).any(axis=-1).mean()
    assert 0 < nonzero < 0.05, nonzero
    with pytest.raises(ValueError, match="integrator override must be a dict with a 'type' key"):
        R.render_reference(CBOX, spp=16, passes=2, cache_dir=cache, integrator={"max_depth": 1})


def test17_bad_arguments(cache):
    with pytest.raises(ValueError, match="passes must be >= 2 to estimate the variance, got 1"):
        R.render_reference(CBOX, spp=16, passes=1, cache_dir=cache)
    with pytest.raises(ValueError, match="spp must be a positive multiple of passes, got spp=10, passes=4"):
        R.render_reference(CBOX, spp=10, passes=4, cache_dir=cache)
    with pytest.raises(ValueError, match="unknown reference variant 'mono'"):
        R.render_reference(CBOX, spp=16, passes=2, variant="mono", cache_dir=cache)


def _one_line(exc) -> str:
    msg = str(exc.value)
    assert "\n" not in msg, msg
    return msg


def test18_malformed_xml_names_the_file(tmp_path, cache):
    bad = tmp_path / "malformed.xml"
    bad.write_text('<scene version="3.0.0">\n  <shape type="rectangle">\n</scene>\n')
    with pytest.raises(SceneError) as exc:
        R.render_reference(bad, spp=4, passes=2, cache_dir=cache)
    msg = _one_line(exc)
    assert msg.startswith(str(bad)) and "malformed.xml" in msg and "mismatch" in msg
    import drjit as dr
    import mitsuba as mi
    before = (mi.variant(), dr.thread_count())
    with pytest.raises(SceneError):
        R.render_reference(bad, spp=4, passes=2, cache_dir=cache, threads=1)
    assert (mi.variant(), dr.thread_count()) == before, "a failed load must restore variant and threads"


def test19_missing_mesh_names_the_file(tmp_path, cache):
    scene = tmp_path / "nomesh.xml"
    scene.write_text(GLOSSY.read_text())  # meshes/icosphere.obj is not beside it
    with pytest.raises(SceneError) as exc:
        R.render_reference(scene, spp=4, passes=2, params=TINY, cache_dir=cache)
    msg = _one_line(exc)
    assert msg.startswith(str(scene)) and "icosphere.obj" in msg and "not found" in msg
    with pytest.raises(SceneError, match="scene file not found"):
        R.render_reference(tmp_path / "absent.xml", spp=4, passes=2, cache_dir=cache)


def test20_cbox_matches_mitsuba_builtin(cbox_ref):
    """Our generated Cornell box renders like ``mi.cornell_box()`` with a box filter.

    Block z-test (4×4 blocks) at family false-alarm rate 1 %; 256 spp in 8 passes.
    """
    import drjit as dr
    import mitsuba as mi
    prev = mi.variant()
    mi.set_variant(R.mitsuba_variant("rgb"))
    try:
        d = mi.cornell_box()
        d["sensor"]["film"].update(width=32, height=32, rfilter={"type": "box"})
        scene = mi.load_dict(d)
        passes = np.stack([np.asarray(mi.render(scene, spp=32, seed=1000 + k), dtype=np.float64)
                           for k in range(8)])
        dr.sync_thread()
    finally:
        if prev is not None:
            mi.set_variant(prev)
    img, var = passes.mean(0), passes.var(0, ddof=1) / 8
    res = block_ztest(img, var, cbox_ref.image, cbox_ref.variance, block=4, alpha=0.01)
    assert res.passed, res.summary()
    # Negative twin: its most sensitive block (reference mean over standard error) 1.5x too
    # bright fails. A 2 % error of the whole image is below this budget's power (image-mean
    # standard error 0.7-1.1 %); test_parity checks 2 % against Mitsuba at parity budgets.
    sums, _ = block_reduce(cbox_ref.image.astype(np.float64), 4)
    vsums, _ = block_reduce(var + cbox_ref.variance, 4)
    by, bx = np.unravel_index(int(np.argmax((sums / np.sqrt(vsums)).max(-1))), sums.shape[:2])
    twin, twin_var = img.copy(), var.copy()
    twin[by * 4:(by + 1) * 4, bx * 4:(bx + 1) * 4] *= 1.5
    twin_var[by * 4:(by + 1) * 4, bx * 4:(bx + 1) * 4] *= 2.25
    assert not block_ztest(twin, twin_var, cbox_ref.image, cbox_ref.variance, block=4, alpha=0.01).passed


def test21_cli_prints_cache_path(tmp_path):
    cmd = [sys.executable, "-m", "harness.references", str(CBOX), "--spp", "8", "--passes", "2",
           "--param", "width=16", "--param", "height=16", "--cache-dir", str(tmp_path)]
    out = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    path = Path(out.stdout.strip().splitlines()[-1])
    assert path.is_file() and R.load_reference(path).image.shape == (16, 16, 3)
    meta = json.loads(path.with_name(path.name.replace(".exr", ".json")).read_text())
    assert meta["spp"] == 8 and meta["params"] == {"width": "16", "height": "16"}
    bad = subprocess.run([sys.executable, "-m", "harness.references", str(tmp_path / "x.xml"),
                          "--spp", "8"], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert bad.returncode == 2 and "x.xml: scene file not found" in bad.stderr


# ------------------------------------------------------------------------------------------------
# harness.stats on synthetic Gaussian images
# ------------------------------------------------------------------------------------------------

def _mc_image(rng, truth, sigma, passes):
    """Mean and variance-of-the-mean from ``passes`` Gaussian per-pass estimates of ``truth``."""
    x = truth + sigma * rng.standard_normal((passes,) + truth.shape)
    return x.mean(0), x.var(0, ddof=1) / passes


def test30_sidak_level():
    assert sidak_level(0.05, 1) == pytest.approx(0.05)
    a1 = sidak_level(0.01, 192)
    assert 1 - (1 - a1) ** 192 == pytest.approx(0.01, rel=1e-9)
    with pytest.raises(ValueError, match=r"alpha must be in \(0, 1\), got 1.5"):
        sidak_level(1.5, 3)


def test31_block_reduce_partial_edges():
    a = np.ones((30, 21, 2))
    s, n = block_reduce(a, 8)
    assert s.shape == (4, 3, 2) and n[..., 0].tolist()[3] == [48.0, 48.0, 30.0]
    np.testing.assert_array_equal(s[..., 0], n[..., 0])


def test32_false_alarm_rate_is_nominal():
    """Family false-alarm rate ≈ α under the null, and per-test p-values are uniform.

    1000 replicate pairs of 32×32×3 images (16 blocks × 3 channels), 8 passes each, α = 0.05:
    the count of failures must lie in the central 99.9 % binomial(1000, 0.05) interval
    (false-alarm rate of this check 0.1 %, plus the small t-inflation of estimated variances);
    the pooled p-values pass a KS uniformity test at level 0.001.
    """
    rng = np.random.default_rng(20260001)
    truth = rng.uniform(0.2, 1.0, (32, 32, 3))
    sigma = 0.1 * truth
    R_, alpha = 1000, 0.05
    fails, pvals = 0, []
    for _ in range(R_):
        a, va = _mc_image(rng, truth, sigma, 8)
        b, vb = _mc_image(rng, truth, sigma, 8)
        res = block_ztest(a, va, b, vb, block=8, alpha=alpha)
        fails += not res.passed
        pvals.append(res.p_values.ravel())
    lo, hi = sps.binom.ppf([0.0005, 0.9995], R_, alpha)
    assert lo <= fails <= hi, (fails, lo, hi)
    assert sps.kstest(np.concatenate(pvals), "uniform").pvalue > 1e-3


def test33_power_against_two_percent_offset():
    """A 2 % offset of the whole image is detected in every one of 20 replicates.

    Block std of the difference is 0.625 % of the value, so each of the 48 tests has z ≈ 3.2
    against a Šidák threshold of 3.7 (α = 0.01): the miss probability per replicate is ≈ 2e-8,
    so this check fails spuriously with probability < 1e-6. This is the test's power on synthetic
    images, not the parity renders': their block std is 1.1-1.3 %, where a 2 % error confined to
    one block is found with probability well below 0.1 (whole-image errors are caught by the
    per-channel image-mean tests instead).
    """
    rng = np.random.default_rng(20260002)
    truth = rng.uniform(0.2, 1.0, (32, 32, 3))
    sigma = 0.1 * truth
    for _ in range(20):
        a, va = _mc_image(rng, 1.02 * truth, 1.02 * sigma, 8)
        b, vb = _mc_image(rng, truth, sigma, 8)
        res = block_ztest(a, va, b, vb, block=8, alpha=0.01)
        assert not res.passed and res.n_failed >= 1


def test34_block_ztest_edge_cases(tmp_path):
    z = np.zeros((16, 16, 3))
    res = block_ztest(z, z, z, z)  # black, zero variance: equal -> pass
    assert res.passed and res.n_blocks == 4 and res.n_tests == 12
    img = z.copy()
    img[3, 4, 1] = np.nan
    res = block_ztest(img, z + 1e-4, z, z + 1e-4)
    assert not res.passed and res.n_failed == 1 and res.worst_block == (0, 0)
    one = z.copy()
    one[10, 10] = 1.0
    res = block_ztest(one, z, z, z)  # a difference with zero variance fails
    assert not res.passed and res.worst_block == (1, 1)
    # noiseless regions equal up to float32 rounding pass (Mitsuba: 0.3 -> 0.29999962) ...
    sky = np.full((16, 16, 3), 0.3)
    assert block_ztest(sky, z, np.float32(0.29999962) + z, z).passed
    assert not block_ztest(sky, z, np.float32(0.29999962) + z, z, rtol=0).passed
    assert not block_ztest(sky, z, 0.2999 + z, z).passed  # ... but not a 3e-4 difference
    with pytest.raises(ValueError, match="must have the same shape"):
        block_ztest(z, z, z[:8], z[:8])
    with pytest.raises(ValueError, match="img_var has negative entries"):
        block_ztest(z, z - 1, z, z)
    files = save_error_images(tmp_path / "err", one, z, img_var=z, ref_var=z + 1e-3, result=res, name="x")
    names = {p.name for p in files}
    assert {"x_img.exr", "x_ref.exr", "x_error.exr", "x_img.png", "x_ref.png", "x_error.png",
            "x_pvalues.png", "x_pvalues.exr", "x_zscore.exr"} == names
    assert all(p.stat().st_size > 0 for p in files)
    assert np.allclose(R.read_exr(tmp_path / "err" / "x_error.exr"), one)


def test35_ztest_mean():
    """Null: N(1, 1) samples vs 1 (false-alarm rate 0.1 % at p ≥ 0.001); 0.1 shift: z ≈ 10."""
    rng = np.random.default_rng(20260003)
    x = rng.normal(1.0, 1.0, 10_000)
    assert ztest_mean(x, expected=1.0).passed(1e-3)
    shifted = ztest_mean(x, expected=1.1)
    assert not shifted.passed(1e-3) and shifted.z < -7
    m = ztest_mean(np.array([1.0, 2.0]), np.array([0.01, 0.04]), expected=np.array([1.0, 1.0]))
    np.testing.assert_allclose(m.z, [0.0, 5.0])
    with pytest.raises(ValueError, match="need at least 2 samples"):
        ztest_mean(np.array([1.0]))


def test36_pooled_variance_for_heavy_tailed_pixels():
    """Rare-event pixels (a sample is 1/p with probability p = 0.005, else 0; mean 1):
    64 spp against 2048 spp, 8 passes each, α = 0.05, 300 replicates.

    With its own variance the low-spp image's mean and variance estimate are correlated and the
    family false-alarm rate is far above α (≈ 19 % measured); pooling the per-sample variance
    (``pool_spp``) brings it back to ≈ α. Checks: the pooled failure count lies in the central
    99.9 % binomial(300, 0.05) interval, the unpooled count above it (error rate of the pair
    < 0.2 % given the measured rates).
    """
    rng = np.random.default_rng(20260004)
    p, R_, alpha = 0.005, 300, 0.05

    def image(spp, passes=8):
        k = spp // passes
        x = rng.binomial(k, p, (passes, 32, 32, 3)) / (p * k)
        return x.mean(0), x.var(0, ddof=1) / passes

    own = pooled = 0
    for _ in range(R_):
        a, va = image(64)
        b, vb = image(2048)
        own += not block_ztest(a, va, b, vb, alpha=alpha).passed
        pooled += not block_ztest(a, va, b, vb, alpha=alpha, pool_spp=(64, 2048)).passed
    lo, hi = sps.binom.ppf([0.0005, 0.9995], R_, alpha)
    assert lo <= pooled <= hi, (pooled, lo, hi)
    assert own > hi, (own, hi)
    with pytest.raises(ValueError, match="pool_spp must be two positive sample counts"):
        block_ztest(a, va, b, vb, pool_spp=(0, 2048))


def _seed_renders(rng, truth, sigma, n_seeds):
    """``n_seeds`` independent renders with independent Gaussian pixels of standard deviation ``sigma``."""
    return truth + sigma * rng.standard_normal((n_seeds,) + truth.shape)


@pytest.mark.parametrize("independent_pixels", [False, True])
def test37_seed_ttest_is_calibrated_at_three_seeds(independent_pixels):
    """At 3 seeds (the paper profile's), with a reference 16× less noisy than one render: the
    family false-alarm rate of the block test is at most α (both variance modes). Welch's plug-in
    df exceeded it whenever the three seeds of a block agreed by chance; that version's rate is
    printed in the assertion for comparison. 400 replicates of 64×64×3 (192 block tests each),
    α = 0.05: the count must not exceed the 99.9 % binomial bound."""
    from harness.stats import seed_ttest
    rng = np.random.default_rng(20261225)
    truth = rng.uniform(0.2, 1.0, (64, 64, 3))
    sigma, R_, alpha = 0.3, 400, 0.05
    ref_var = np.full(truth.shape, sigma ** 2 / 16)
    fails = 0
    for _ in range(R_):
        ref = truth + np.sqrt(ref_var) * rng.standard_normal(truth.shape)
        res = seed_ttest(_seed_renders(rng, truth, sigma, 3), ref, ref_var, independent_pixels=independent_pixels)
        fails += res.p_block < alpha
    hi = sps.binom.ppf(0.999, R_, alpha)
    assert fails <= hi, (fails, hi)


def test38_seed_ttest_sees_two_percent():
    """Negative twin of test37. With pooled pixel variances, 3 renders 2 % too bright fail the
    image-mean test, and one block 1.5× too bright fails the block test. With seed variances only
    (n − 1 df), 3 seeds cannot see that block (t_2 would have to exceed ≈ 140 at this family
    level); 8 seeds, as the regression checks use, do. The unscaled renders pass."""
    from harness.stats import seed_ttest
    rng = np.random.default_rng(7)
    truth = rng.uniform(0.2, 1.0, (64, 64, 3))
    ref_var = np.full(truth.shape, 0.3 ** 2 / 16)
    ref = truth + np.sqrt(ref_var) * rng.standard_normal(truth.shape)
    for independent, n_seeds in ((True, 3), (False, 8)):
        imgs = _seed_renders(rng, truth, 0.3, n_seeds)
        ok = seed_ttest(imgs, ref, ref_var, independent_pixels=independent)
        assert ok.p_mean > 0.01 and ok.p_block > 0.01, ok.summary()
        if independent:
            assert seed_ttest(1.02 * imgs, ref, ref_var, independent_pixels=True).p_mean < 0.01
        scaled = imgs.copy()
        scaled[:, 8:16, 8:16] *= 1.5
        res = seed_ttest(scaled, ref, ref_var, independent_pixels=independent)
        assert res.p_block < 0.01 and res.worst_block == (8, 8), res.summary()


def test22_spectral_variant(cbox_ref, cache):
    """variant="spectral" renders in Mitsuba's spectral variant; the Cornell box's mean colour is
    within 5 % of the RGB render (the spectral upsampling of the RGB colours is not exact)."""
    s = R.render_reference(CBOX, spp=64, passes=4, variant="spectral", params=TINY, cache_dir=cache)
    assert s.mitsuba_variant in ("llvm_ad_spectral", "scalar_spectral") and s.variant == "spectral"
    assert s.path.name.startswith("cbox_diffuse-spectral-64spp-")
    ratio = s.image.mean((0, 1)) / cbox_ref.image.mean((0, 1))
    assert np.all(np.abs(ratio - 1) < 0.05), ratio


def test23_large_passes_are_chunked(cbox_ref, cache, monkeypatch):
    """A pass with more than MAX_SAMPLES_PER_RENDER samples is split into weighted chunks
    (here 3 + 3 + 2 spp per 8-spp pass); the result agrees with the unchunked reference
    (block z-test, 4×4 blocks, family false-alarm rate 1 %)."""
    monkeypatch.setattr(R, "MAX_SAMPLES_PER_RENDER", 32 * 32 * 3)
    calls = []
    import mitsuba as mi
    real = mi.render
    monkeypatch.setattr(mi, "render", lambda *a, **k: calls.append(k["spp"]) or real(*a, **k))
    c = R.render_reference(CBOX, spp=64, passes=8, seed=7, params=TINY, cache_dir=cache)
    assert calls == [1] + [3, 3, 2] * 8  # warm-up, then the chunks of each pass
    res = block_ztest(c.image, c.variance, cbox_ref.image, cbox_ref.variance, block=4, alpha=0.01)
    assert res.passed, res.summary()


_SHARED_BSDF_SKY = """<scene version="3.0.0">
    <integrator type="path"><integer name="max_depth" value="2"/>
        <boolean name="hide_emitters" value="true"/></integrator>
    <sensor type="perspective">
        <float name="fov" value="40"/>
        <transform name="to_world"><lookat origin="0, 0.9, 3" target="0, 0.5, 0" up="0, 1, 0"/></transform>
        <sampler type="independent"><integer name="sample_count" value="16"/></sampler>
        <film type="hdrfilm"><integer name="width" value="16"/><integer name="height" value="16"/>
            <string name="pixel_format" value="rgb"/><rfilter type="box"/></film>
    </sensor>
    <bsdf type="diffuse" id="grey"><rgb name="reflectance" value="0.6, 0.5, 0.4"/></bsdf>
    <shape type="rectangle" id="floor">
        <transform name="to_world"><rotate x="1" angle="-90"/><scale value="3"/></transform>
        <ref id="grey"/>
    </shape>
    <shape type="rectangle" id="wall">
        <transform name="to_world"><scale value="3"/><translate value="0, 4, -1.5"/></transform>
        <ref id="grey"/>
    </shape>
    <emitter type="constant"><rgb name="radiance" value="1.5, 1.6, 1.7"/></emitter>
</scene>
"""


def test24_shapes_sharing_a_bsdf_under_a_sky(tmp_path, cache):
    """Mitsuba 3.9.1 merges shapes that share a BSDF into one mesh whose bounding box is invalid,
    and a constant sky's NEE shadow rays (sized by the scene's bounding sphere) then miss the
    geometry: its own render is 1.7 % too bright here. The reference reloads such a scene unmerged:
    its image mean matches ``pt`` within 0.5 %; the merged render (the twin) fails the same check."""
    import mitsuba as mi
    from harness.registry import get_method
    from transport import Budget
    from transport.scene import load_scene
    path = tmp_path / "shared_bsdf_sky.xml"
    path.write_text(_SHARED_BSDF_SKY)
    ref = R.render_reference(path, spp=2048, passes=4, cache_dir=cache)
    ours = get_method("pt").make().render(load_scene(path), Budget(samples=1024), seed=3).image
    ratio = ours.mean((0, 1)) / ref.image.mean((0, 1))
    assert np.all(np.abs(ratio - 1) < 0.005), ratio
    mi.set_variant(ref.mitsuba_variant)
    merged = np.array(mi.render(mi.load_file(str(path)), spp=2048, seed=5))
    assert not mi.load_file(str(path)).bbox().valid()
    off = ours.mean((0, 1)) / merged.mean((0, 1))
    assert np.all(np.abs(off - 1) > 0.005), off
