"""Path reuse, continued: path space filtering at full strength (every in-ball neighbour, the
diffuse-only rule), the tuned parameters (manifest and report), and the integrator settings
(max_depth, hide_emitters, rr_depth) of the path-reuse pass against Mitsuba."""
from __future__ import annotations

import json
from collections import defaultdict

import numpy as np
import pytest

from test_path_reuse import SCENES, Z_CRIT, _record_mismatches, load, pass_images
from transport.progressive import PassTimer


# ---------------------------------------------------------------------------------------------
# Part 4: path space filtering at full strength (every in-ball neighbour, diffuse-only rule)
# ---------------------------------------------------------------------------------------------

def test28_psf_ball_mean_equals_numpy():
    """The compiled full-ball filter equals the brute-force numpy one (1e-10, counts exact): masks,
    a filter rule, radius 0 and a radius holding every record."""
    import reuse_reference
    from baselines.path_space_filtering_kernels import ball_mean
    rng = np.random.default_rng(28)
    n = 4000
    x = rng.random((n, 3))
    x[:, 2] = np.round(x[:, 2] * 3) / 3
    valid = rng.random(n) < 0.95
    r = rng.uniform(0.01, 0.06, n)
    nrm = rng.normal(size=(n, 3))
    nrm /= np.linalg.norm(nrm, axis=1)[:, None]
    key = rng.integers(0, 3, n)
    filt = rng.random(n) < 0.8
    c = rng.random((n, 3))
    cases = [(r, filt, key, nrm, 0.2), (r, np.ones(n, bool), None, None, -np.inf),
             (np.where(rng.random(n) < 0.3, 0.0, r), filt, key, None, -np.inf), (1e6, filt, key, nrm, 0.0),
             (r, np.zeros(n, bool), key, nrm, 0.2)]
    for rad, f, k, nn, mc in cases:
        a, ca = ball_mean(x, valid, rad, c, filt=f, key=k, normals=nn, min_cos=mc)
        b, cb = reuse_reference.psf_ball_mean_numpy(x, valid, rad, c, filt=f, key=k, normals=nn, min_cos=mc)
        assert np.array_equal(ca, cb)
        np.testing.assert_allclose(a, b, rtol=1e-10, atol=1e-300)
    assert ca.max() == 1 and cb[valid].min() == 1


def _psf_reference_image(sc, psf, rec, pass_index):
    """PSF's pass image from the numpy full-ball filter, and the neighbour counts."""
    import reuse_reference
    from baselines.path_space_filtering import bsdf_roughness
    filt = rec.valid & np.array([bsdf_roughness(b) >= psf.min_roughness for b in sc.bsdfs])[rec.bsdf]
    c = np.where(rec.valid[:, None], rec.direct + rec.pt_indirect(), 0.0)
    m, cnt = reuse_reference.psf_ball_mean_numpy(rec.x, rec.valid, psf.radius(sc, rec, pass_index), c, filt=filt,
                                                 key=rec.bsdf, normals=rec.n_s, min_cos=psf.normal_threshold)
    img = rec.L_pre + rec.alpha * np.where(rec.valid[:, None], m, 0.0)
    return img.reshape(sc.camera.height, sc.camera.width, 3), cnt, filt, c


@pytest.mark.parametrize("min_roughness", [np.inf, 0.0])
def test29_psf_uses_every_in_ball_neighbour(min_roughness):
    """psf's pass image on real records equals the brute-force filter over *all* in-ball, masked
    neighbours (1e-10), and its neighbour counter is their number. The default diffuse-only rule
    leaves the GGX floor's vertices (α 0.05–0.3) at their own estimate; ``min_roughness = 0``
    filters them. Negative twin: the old random subset of ≤ 32 does not match."""
    from baselines.path_space_filtering import PathSpaceFiltering
    from transport.path_reuse.pass1 import trace_reuse_pass
    sc = load("pr_glossy", 48)
    rec, _ = trace_reuse_pass(sc, np.random.SeedSequence(29))
    psf = PathSpaceFiltering(min_roughness=min_roughness)
    st = psf.prepare(sc, 0, PassTimer())
    for k in (0, 5):
        cnt = defaultdict(float)
        img = psf.image_from_records(sc, st, rec, k, np.random.default_rng(1), cnt, PassTimer())
        ref, n_ref, filt, c = _psf_reference_image(sc, psf, rec, k)
        np.testing.assert_allclose(img, ref, rtol=1e-10, atol=1e-300)
        assert cnt["neighbours"] == n_ref.sum()
        if k == 0:
            print("in-ball neighbours, pass 1: median", np.median(n_ref[filt]), "max", n_ref.max())
            assert np.median(n_ref[filt]) > 25 and n_ref.max() > 32     # more than the old cap
    glossy = rec.valid & ~filt
    if min_roughness == np.inf:
        assert glossy.sum() > 100
        own = (rec.L_pre + rec.alpha * c).reshape(img.shape)
        np.testing.assert_array_equal(img.reshape(-1, 3)[glossy], own.reshape(-1, 3)[glossy])
    else:
        assert glossy.sum() == 0
    capped = PathSpaceFiltering(min_roughness=min_roughness, max_neighbours=32)
    img_c = capped.image_from_records(sc, capped.prepare(sc, 0, PassTimer()), rec, 0, np.random.default_rng(1),
                                      defaultdict(float), PassTimer())
    ref0 = _psf_reference_image(sc, psf, rec, 0)[0]
    assert not np.allclose(img_c, ref0, rtol=1e-6)


# ---------------------------------------------------------------------------------------------
# Part 5: the integrator's max_depth, hide_emitters and rr_depth mean what Mitsuba's path means
# ---------------------------------------------------------------------------------------------

REUSE_METHODS = ("psf", "smis_practical", "smis_exact", "smis_practical_groups", "smis_exact_groups")


def cbox_variant(tmp_path, **integrator):
    """pr_cbox with other ``<integrator type="path">`` properties (``max_depth`` replaces the
    XML's default; the scene has no external files)."""
    tags = {bool: "boolean", int: "integer"}
    text = (SCENES / "path_reuse" / "pr_cbox.xml").read_text()
    if "max_depth" in integrator:
        default = '<default name="max_depth" value="6"/>'
        assert default in text
        text = text.replace(default, f'<default name="max_depth" value="{integrator["max_depth"]}"/>')
    props = "".join(f'\n        <{tags[type(v)]} name="{k}" value="{str(v).lower()}"/>'
                    for k, v in integrator.items() if k != "max_depth")
    marker = '<integer name="max_depth" value="$max_depth"/>'
    assert marker in text
    path = tmp_path / f"pr_cbox_{'_'.join(f'{k}{v}' for k, v in integrator.items())}.xml"
    path.write_text(text.replace(marker, marker + props))
    return path


def image_mean_z(pass_imgs, ref, scale=1.0):
    """Per-channel z of the image mean against Mitsuba's: the passes' image means are independent
    (path reuse correlates pixels only within a pass), so their spread gives the variance."""
    m = scale * pass_imgs.mean(axis=(1, 2))                             # (P, 3)
    n_pix = ref.image.shape[0] * ref.image.shape[1]
    ref_m = ref.image.astype(np.float64).mean(axis=(0, 1))
    ref_v = ref.variance.astype(np.float64).sum(axis=(0, 1)) / n_pix ** 2
    return (m.mean(0) - ref_m) / np.sqrt(m.var(0, ddof=1) / len(m) + ref_v)


def test30_max_depth_zero_and_one():
    """max_depth 0: every path-reuse method renders black (as Mitsuba). max_depth 1: only emitters
    seen directly, the same image for every method, whose mean agrees with Mitsuba's (z-test per
    channel); a 2 % brighter image fails the same test."""
    from harness.references import render_reference
    from harness.registry import get_method
    from transport import Budget
    from transport.scene import load_scene
    xml = SCENES / "path_reuse" / "pr_cbox.xml"
    for depth in (0, 1):
        sc = load_scene(xml, params={"width": 16, "height": 16, "max_depth": depth})
        imgs = {m: get_method(m).make().render(sc, Budget(samples=2), seed=30).image for m in REUSE_METHODS}
        for m, img in imgs.items():
            if depth == 0:
                assert not np.any(img), m
            else:
                np.testing.assert_array_equal(img, imgs["smis_exact"], err_msg=m)
    assert not np.any(render_reference(xml, spp=16, passes=2, params={"width": 16, "height": 16, "max_depth": 0}).image)
    res = 64                              # only the lamp's edge pixels vary: many cheap passes
    sc = load_scene(xml, params={"width": res, "height": res, "max_depth": 1})
    imgs = pass_images(sc, {"psf": get_method("psf").make()}, 512, seed=31)
    assert np.array_equal(imgs["psf"], imgs["pt"]) and imgs["pt"].max() > 1.0
    ref = render_reference(xml, spp=1024, passes=16, params={"width": res, "height": res, "max_depth": 1})
    z, z_bad = image_mean_z(imgs["pt"], ref), image_mean_z(imgs["pt"], ref, scale=1.02)
    print("max_depth 1: z", np.round(z, 2), "z at +2 %", np.round(z_bad, 2))
    assert np.all(np.abs(z) < Z_CRIT) and np.all(np.abs(z_bad) > Z_CRIT), (z, z_bad)


@pytest.mark.parametrize("props", [{"hide_emitters": True}, {"rr_depth": 1, "max_depth": -1}],
                         ids=["hide_emitters", "rr_depth1"])
def test31_hide_emitters_and_rr_depth_as_mitsuba(tmp_path, props):
    """hide_emitters (camera rays do not see the lamp) and rr_depth = 1 with max_depth −1 (Russian
    roulette from the first bounce on, at delta prefix vertices, z and beyond; none at x, which
    changes the variance only): the records' own PT image and smis_exact agree with Mitsuba's
    path on the same XML (z-test per channel of the image mean), and the same images 2 % brighter
    fail. With hide_emitters no pixel sees the lamp (its radiance is ~17)."""
    from estimators.path_reuse import SMISExact
    from harness.references import render_reference
    from transport.scene import load_scene
    path = cbox_variant(tmp_path, **props)
    res, P = 32, 384
    sc = load_scene(path, params={"width": res, "height": res})
    assert (sc.integrator.hide_emitters, sc.integrator.rr_depth) == (props.get("hide_emitters", False),
                                                                     props.get("rr_depth", 5))
    imgs = pass_images(sc, {"smis_exact": SMISExact()}, P, seed=32)
    ref = render_reference(path, spp=4096, passes=16, params={"width": res, "height": res})
    for k in ("pt", "smis_exact"):
        z, z_bad = image_mean_z(imgs[k], ref), image_mean_z(imgs[k], ref, scale=1.02)
        print(props, k, "z", np.round(z, 2), "z at +2 %", np.round(z_bad, 2))
        assert np.all(np.abs(z) < Z_CRIT) and np.all(np.abs(z_bad) > Z_CRIT), (k, z, z_bad)
    if "hide_emitters" in props:
        assert imgs["pt"].mean(0).max() < 2.0 and ref.image.max() < 2.0


def test32_tuned_options_reach_methods_and_reports(tmp_path):
    """The manifest merges a ``tuned`` file's options under the entry's own ``method_options`` and
    tags them with the calibration seeds; the report's note lists them; a missing file or table
    is a one-line error."""
    import shutil
    from harness.manifest import load_manifests
    from harness.report import _options_note
    from harness.registry import get_method
    import pandas as pd
    shutil.copytree(SCENES / "path_reuse", tmp_path / "path_reuse")
    (tmp_path / "path_reuse" / "t.toml").write_text(
        '[calibration]\nroot_seed = 77\nseeds = 2\n\n[scene.pr_cbox.psf]\nradius_px = 3.0\nnormal_threshold = 0.99\n'
        'score = { objective = 0.1 }\n\n[scene.pr_cbox.smis_exact]\nmax_neighbours = 8\n')
    text = (SCENES / "path_reuse.toml").read_text()
    head = '[scene.pr_cbox]\nfile = "path_reuse/pr_cbox.xml"\n'
    line = 'tuned = "path_reuse/tuned.toml"'
    assert head in text and line in text
    text = text.replace(line, "", 1)                        # pr_cbox's line: set below
    (tmp_path / "path_reuse.toml").write_text(text.replace(
        head, head + 'tuned = "path_reuse/t.toml"\nmethod_options = { psf = { radius_px = 4.0 } }\n'))
    e = load_manifests(tmp_path).scene("pr_cbox")
    psf = e.method_options["psf"]
    assert psf["radius_px"] == 4.0 and psf["normal_threshold"] == 0.99 and "score" not in psf
    assert "calibration seeds 0..1 of root seed 77" in psf["calibration"]
    m = get_method("psf").make(**psf)
    assert (m.radius_px, m.normal_threshold) == (4.0, 0.99)
    assert get_method("smis_exact").make(**e.method_options["smis_exact"]).max_neighbours == 8
    rows = pd.DataFrame({"method": ["psf", "pt"], "method_options": [json.dumps(psf), "{}"]})
    note = _options_note(rows)
    assert "psf: normal_threshold = 0.99, radius_px = 4" in note and "root seed 77" in note
    for bad, msg in (('"path_reuse/none.toml"', "does not exist"), ('"path_reuse/pr_cbox.xml"', "invalid TOML")):
        (tmp_path / "path_reuse.toml").write_text(text.replace(head, head + f"tuned = {bad}\n"))
        with pytest.raises(ValueError, match=msg):
            load_manifests(tmp_path)


@pytest.mark.parametrize("props", [{"hide_emitters": True}, {"rr_depth": 1, "max_depth": -1}],
                         ids=["hide_emitters", "rr_depth1"])
def test26c_compiled_pass1_integrator_options_equal_numpy(tmp_path, props):
    """hide_emitters (camera rays pass through the lamp) and rr_depth = 1: the compiled pass 1
    against the numpy reference, record by record (as test26); with hide_emitters the lamp's
    pixels hold records behind the lamp and no emission."""
    import reuse_reference
    from transport.path_reuse.pass1 import _trace_block
    from transport.scene import load_scene
    sc = load_scene(cbox_variant(tmp_path, **props), params={"width": 32, "height": 32})
    pix = np.arange(32 * 32)
    rec, _ = _trace_block(sc, pix, np.random.SeedSequence(7))
    ref = reuse_reference.trace_block(sc, pix, np.random.SeedSequence(7))
    bad = _record_mismatches(rec, ref)
    assert all(v <= 2 for v in bad.values()), bad
    assert rec.valid.sum() > 900
    if "hide_emitters" in props:
        assert not np.any(rec.L_pre)
        assert rec.x[rec.valid, 1].max() > 0.99         # the ceiling behind the lamp is seen
