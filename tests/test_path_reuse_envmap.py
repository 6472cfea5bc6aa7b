"""Path reuse with the ``envmap`` emitter. Pass 1 samples the map in NEE with its exact pdf, looks it
up on escapes and weights the suffix's escapes by MIS as the path tracer does
(``transport.path_reuse.pass1_kernels`` on ``transport.kernels_pt``'s envmap kernels).

The scene is ``scenes/pt/plugins/envmap.xml`` (the map the only light, turned 40° about y, a rough
metal sphere) with a box filter, as path reuse renders, and the box made of smooth plastic, whose
delta coating at ``x`` sends paths to the sky that NEE at ``x`` cannot sample (they are looked up
in pass 1's prefix, with full weight).

* The compiled pass 1 equals its numpy reference (tests/reuse_reference.py) record by record, with
  and without ``hide_emitters``; the reference with the map turned by one texel differs, so the
  comparison sees the map's lookup and sampling.
* ``radius 0``: every path-reuse method's pass image equals the records' own path-tracing image.
* Unbiased SMIS (``smis_exact_groups``, ``smis_exact``) matches Mitsuba across independent seeds
  (``harness.coverage.seed_parity``; reuse correlates the pixels of one render, so seeds, not
  pixels, are the samples); the twin, the map's ``scale`` ×1.02 in the core only, fails at the same
  budget.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from harness.coverage import seed_parity
from harness.registry import get_method
from transport import Budget
from transport.scene import load_scene

PLUGINS = Path(__file__).resolve().parents[1] / "scenes" / "pt" / "plugins"
#: Mitsuba side of the parity test: independent seeds at REF_SPP each (test_parity's settings).
SEEDS = 8
SPP, REF_SPP = 64, 256


def envmap_scene_file(folder: Path, *, hide_emitters: bool = False) -> Path:
    """The envmap parity scene with a box filter and a smooth plastic box, written to ``folder``."""
    text = (PLUGINS / "envmap.xml").read_text()
    edits = [('value="envmap_sky.hdr"', f'value="{PLUGINS / "envmap_sky.hdr"}"'),
             ("</film>", '<rfilter type="box"/></film>'),
             ('<bsdf type="diffuse"><rgb name="reflectance" value="0.7, 0.5, 0.3"/></bsdf>',
              '<bsdf type="plastic"><rgb name="diffuse_reflectance" value="0.7, 0.5, 0.3"/></bsdf>')]
    if hide_emitters:
        edits.append(('<integer name="max_depth" value="6"/>',
                      '<integer name="max_depth" value="6"/><boolean name="hide_emitters" value="true"/>'))
    for old, new in edits:
        assert old in text, old
        text = text.replace(old, new)
    path = folder / ("envmap_reuse_hidden.xml" if hide_emitters else "envmap_reuse.xml")
    path.write_text(text)
    return path


@pytest.fixture(scope="module")
def scene_dir(tmp_path_factory):
    return tmp_path_factory.mktemp("envmap_reuse")


@pytest.mark.parametrize("hide_emitters", [False, True])
def test01_compiled_pass1_equals_numpy_reference(scene_dir, hide_emitters):
    """Every record field of every pixel at 1e-9 relative (at most 2 rows per field may differ by a
    rounding-flipped decision, as tests/test_path_reuse.py test26); the sky is seen directly (unless
    hidden) and through the plastic's coating, and lights ``x`` by NEE. The reference with the map
    turned by one texel (1/32 of a turn) differs in the direct light of most records and in the
    escapes' radiance, so neither is compared vacuously."""
    import reuse_reference
    from test_path_reuse import _record_mismatches, assert_pass1_matches_reference
    path = envmap_scene_file(scene_dir, hide_emitters=hide_emitters)
    sc = load_scene(path)
    rec, _ = assert_pass1_matches_reference(sc)
    sky = ~rec.valid & (rec.L_pre.sum(1) > 0)          # camera rays that escaped to the map
    assert (sky.sum() == 0) if hide_emitters else (sky.sum() > 50)
    coat = rec.valid & rec.wi_delta & ~rec.z_hit & (rec.L_pre.sum(1) > 0)   # plastic coating -> sky
    assert coat.sum() > 5, coat.sum()
    assert np.count_nonzero(rec.direct.sum(1) > 0) > 0.5 * rec.valid.sum()   # the rest: occluded or below
    sc = load_scene(path)
    sc.emitters[-1].data = np.roll(sc.emitters[-1].data, 1, axis=1)
    turned = reuse_reference.trace_block(sc, np.arange(32 * 32), np.random.SeedSequence(4))
    diff = _record_mismatches(rec, turned)
    assert diff.get("direct", 0) > 0.4 * rec.valid.sum(), diff
    assert diff.get("L_pre", 0) > 0.5 * (coat.sum() if hide_emitters else sky.sum()), (diff, coat.sum(), sky.sum())


def test02_radius_zero_is_pt(scene_dir):
    """radius → 0: every path-reuse method's pass image equals the records' own PT image (with the
    map lighting x by NEE and seen through delta prefixes)."""
    from baselines.path_space_filtering import PathSpaceFiltering
    from estimators.path_reuse import SMISExact, SMISPractical
    from test_path_reuse import pass_images
    sc = load_scene(envmap_scene_file(scene_dir), params={"width": 16, "height": 16})
    ms = {"ex": SMISExact(radius_px=0), "pr": SMISPractical(radius_px=0), "psf": PathSpaceFiltering(radius_px=0),
          "exg": SMISExact(radius_px=0, neighbourhood="groups"),
          "prg": SMISPractical(radius_px=0, neighbourhood="groups"),
          "psfg": PathSpaceFiltering(radius_px=0, neighbourhood="groups")}
    imgs = pass_images(sc, ms, 2)
    assert imgs["pt"].mean() > 0
    for k in ms:
        np.testing.assert_allclose(imgs[k], imgs["pt"], rtol=1e-12, atol=1e-300, err_msg=k)


_refs: dict = {}


def _mitsuba_seeds(path: Path) -> np.ndarray:
    """SEEDS independent Mitsuba renders (REF_SPP each) of ``path``, cached per file."""
    from harness.references import _MitsubaSession
    if str(path) not in _refs:
        with _MitsubaSession(path, variant="rgb", integrator=None, params=None, threads=None) as s:
            s.warm_up()
            _refs[str(path)] = np.stack([s.render_pass(REF_SPP, 7, k)[0] for k in range(SEEDS)])
    return _refs[str(path)]


def _seeds(method: str, scene, spp: int = SPP) -> np.ndarray:
    """SEEDS independent renders of ``scene`` by ``method`` at ``spp``."""
    return np.stack([get_method(method).make().render(scene, Budget(samples=spp), seed=100 + k).image
                     for k in range(SEEDS)])


@pytest.mark.parametrize("method", ["smis_exact_groups", "smis_exact"])
def test03_smis_exact_matches_mitsuba(scene_dir, method):
    path = envmap_scene_file(scene_dir)
    ref = _mitsuba_seeds(path)
    ok, why = seed_parity(_seeds(method, load_scene(path)), ref)
    assert ok, f"{method}: {why}"
    scene = load_scene(path)
    scene.emitters[-1].scale *= 1.02
    ok, why = seed_parity(_seeds(method, scene), ref)
    assert not ok, f"{method}: a 2 % brighter envmap went undetected ({why})"
