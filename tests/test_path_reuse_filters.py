"""Path reuse with Mitsuba's ``gaussian`` (the default) and ``tent`` reconstruction filters.

Each progressive pass of path reuse gives one sample per pixel, taken at its camera ray's in-pixel
offset (drawn in pass 1's camera rays); the pass splats it with the filter's weights into the
neighbouring pixels (``transport.film.FilmSums``) and the render develops ``Σ w·L / Σ w`` over all
passes, as Mitsuba's film does (the mean of per-pass ratios would be another, biased estimator).

* The offsets that pass 1 reports are its camera rays' (the records' ``x`` lie on those rays).
* ``radius 0``: every path-reuse method's splatted pass equals the records' own path-tracing
  image splatted at the same offsets with the same filter code as ``pt``.
* The render is the ratio of the sums over all passes, not the mean of the per-pass ratios.
* Unbiased SMIS (``smis_exact_groups``, ``smis_exact``) matches Mitsuba across independent seeds
  (``harness.coverage.seed_parity``: reuse correlates the pixels of one render, so seeds, not
  pixels, are the samples) on ``scenes/pt/plugins/{gaussian_default,tent}.xml``; the twins at the
  same budget, the light ×1.02 and a box-filtered render against the filtered reference, fail.
"""
from __future__ import annotations

from collections import defaultdict
from pathlib import Path

import numpy as np
import pytest

from harness.coverage import seed_parity
from transport import Budget
from transport.film import FilmSums, PixelFilter
from transport.progressive import PassTimer, pass_seed
from transport.scene import load_scene

from test_path_reuse_envmap import _mitsuba_seeds  # noqa: E402  (8 seeds, 256-spp Mitsuba references)
from test_path_reuse_envmap import _seeds as _envmap_seeds  # noqa: E402

PLUGINS = Path(__file__).resolve().parents[1] / "scenes" / "pt" / "plugins"
FILTER_SCENES = ["gaussian_default", "tent"]
#: Parity: SPP passes per seed for ours (the seeds and the Mitsuba references: test_path_reuse_envmap's).
SPP = 32
#: Block size of seed_parity's block means: small enough that a filter's blur is seen.
BLOCK = 4


def reuse_methods(**options):
    from baselines.path_space_filtering import PathSpaceFiltering
    from estimators.path_reuse import SMISExact, SMISPractical
    return {"ex": SMISExact(**options), "pr": SMISPractical(**options), "psf": PathSpaceFiltering(**options),
            "exg": SMISExact(neighbourhood="groups", **options),
            "prg": SMISPractical(neighbourhood="groups", **options),
            "psfg": PathSpaceFiltering(neighbourhood="groups", **options)}


def splatted_records(scene, seed, k):
    """Pass ``k``'s records, their offsets, and the records' own PT image splatted at them."""
    from transport.path_reuse.pass1 import trace_reuse_pass
    H, W = scene.camera.height, scene.camera.width
    s_trace, _ = pass_seed(seed, k).spawn(2)
    offsets = np.empty((H * W, 2))
    rec, _ = trace_reuse_pass(scene, s_trace, film_offsets=offsets)
    return rec, offsets, FilmSums.splat(scene.rfilter, rec.pt_pixels().reshape(H, W, 3), offsets)


@pytest.mark.parametrize("name", FILTER_SCENES)
def test01_offsets_are_the_camera_rays(name):
    """Records seen straight from the camera lie on the ray through ``pixel + offset``; swapping
    the two offsets (the twin) moves most of them off it."""
    sc = load_scene(PLUGINS / f"{name}.xml", params={"width": 24, "height": 24})
    rec, off, _ = splatted_records(sc, 3, 0)
    W = sc.camera.width
    pix = np.arange(len(rec))
    direct = np.flatnonzero(rec.valid & (rec.depth == 0))
    assert len(direct) > 0.5 * len(rec)
    to_x = rec.x[direct] - np.asarray(sc.camera.origin)
    to_x /= np.linalg.norm(to_x, axis=1)[:, None]

    def angle_error(o):
        _, d, _ = sc.camera.generate_rays(pix[direct] % W + o[direct, 0], pix[direct] // W + o[direct, 1])
        return np.linalg.norm(d - to_x, axis=1)
    assert np.all((off >= 0) & (off < 1))
    assert angle_error(off).max() < 1e-5
    assert np.mean(angle_error(off[:, ::-1]) > 1e-4) > 0.9


@pytest.mark.parametrize("name", FILTER_SCENES)
def test02_radius_zero_is_pt(name):
    """radius → 0: each method's splatted pass (num and den) equals the records' own PT image
    splatted at the same offsets, which differs from the box image (the filter does something)."""
    sc = load_scene(PLUGINS / f"{name}.xml", params={"width": 16, "height": 16})
    ms = reuse_methods(radius_px=0)
    states = {k: m.prepare(sc, 5, PassTimer()) for k, m in ms.items()}
    for k in range(2):
        rec, _, want = splatted_records(sc, 5, k)
        assert not np.allclose(want.image(), rec.pt_pixels().reshape(want.num.shape), rtol=1e-3)
        for key, m in ms.items():
            got = m.render_pass(sc, states[key], k, 1, pass_seed(5, k), PassTimer(), defaultdict(float))
            assert isinstance(got, FilmSums), key
            np.testing.assert_allclose(got.num, want.num, rtol=1e-12, atol=1e-300, err_msg=key)
            np.testing.assert_array_equal(got.den, want.den, err_msg=key)


def test03_render_is_the_ratio_of_sums():
    """``render`` develops Σ num / Σ den over its passes; the mean of the per-pass ratios differs."""
    from estimators.path_reuse import SMISExact
    sc = load_scene(PLUGINS / "gaussian_default.xml", params={"width": 16, "height": 16})
    passes = [splatted_records(sc, 9, k)[2] for k in range(3)]
    num, den = sum(p.num for p in passes), sum(p.den for p in passes)
    want = num / den[..., None]
    got = SMISExact(radius_px=0).render(sc, Budget(samples=3), seed=9).image
    np.testing.assert_allclose(got, want, rtol=1e-6, atol=1e-7)
    per_pass = np.mean([p.image() for p in passes], axis=0)
    assert np.abs(per_pass - want).max() > 1e-3 * want.max()


def _seeds(method: str, scene) -> np.ndarray:
    return _envmap_seeds(method, scene, SPP)


def _brighter(scene):
    for e in scene.emitters:
        e.radiance = e.radiance * 1.02
    return scene


@pytest.mark.parametrize("method", ["smis_exact_groups", "smis_exact"])
@pytest.mark.parametrize("name", FILTER_SCENES)
def test04_smis_exact_matches_mitsuba(name, method):
    path = PLUGINS / f"{name}.xml"
    ref = _mitsuba_seeds(path)
    ok, why = seed_parity(_seeds(method, load_scene(path)), ref, block=BLOCK)
    assert ok, f"{name}/{method}: {why}"
    ok, why = seed_parity(_seeds(method, _brighter(load_scene(path))), ref, block=BLOCK)
    assert not ok, f"{name}/{method}: a 2 % brighter light went undetected ({why})"
    box = load_scene(path)
    box.rfilter = PixelFilter("box")
    ok, why = seed_parity(_seeds(method, box), ref, block=BLOCK)
    assert not ok, f"{name}/{method}: a box-filtered render passed against the {name} reference ({why})"
