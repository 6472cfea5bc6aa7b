"""Path reuse with ``checkerboard`` and ``bitmap`` reflectances (``transport.textures``).

As in the path tracer, a textured BSDF is packed with colour 1 and the texture value at the hit is
a plain factor: pass 1 folds the factor at the query vertex ``x`` into the record's ``alpha``
(everything leaving ``x``: NEE, the continuation, every reused suffix, and PSF's demodulation) and
the factor at the suffix vertex ``z`` into ``z``'s recorded outgoing terms (``nee_w``, ``cont_L``
and the BSDF weight of a delta ``z``). The MIS pdfs do not change: the texture does not change
sampling. The scenes are ``scenes/pt/plugins/{checkerboard,bitmap,texture_conductor,real_scene}.xml``
(default gaussian films: the filter is splatted as in tests/test_path_reuse_filters.py).

* The compiled pass 1 equals its numpy reference (tests/reuse_reference.py) record by record; the
  reference with the floor's texture 2 % brighter differs, so the comparison sees the texture.
* ``radius 0``: every path-reuse method's pass equals the records' own path-tracing image.
* Unbiased SMIS (``smis_exact_groups``, ``smis_exact``) matches Mitsuba across independent seeds on
  the checkerboard and bitmap scenes, and ``smis_exact_groups`` on ``real_scene.xml``; the twins at
  the same budget (textures ×1.02, the checkerboard shifted by an eighth of its period, the bitmap
  by one texel, the real scene's lights ×1.02) fail.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from harness.coverage import seed_parity
from transport.textures import texture_of
from transport.scene import load_scene

from test_path_reuse_filters import _mitsuba_seeds, _seeds, reuse_methods, splatted_records

PLUGINS = Path(__file__).resolve().parents[1] / "scenes" / "pt" / "plugins"
TEXTURE_SCENES = ["checkerboard", "bitmap", "texture_conductor", "real_scene"]


def _scene(name, **params):
    return load_scene(PLUGINS / f"{name}.xml", params=params or None)


def _scale_textures(scene, factor):
    for b in scene.bsdfs:
        t = texture_of(b)
        if t is not None and t.plugin == "bitmap":
            t.data = t.data * factor
        elif t is not None:
            t.color0, t.color1 = t.color0 * factor, t.color1 * factor
    return scene


@pytest.mark.parametrize("name", TEXTURE_SCENES)
def test01_compiled_pass1_equals_numpy_reference(name):
    """Every record field of a 32 × 32 block at 1e-9 relative (test_path_reuse's rule); the numpy
    side with every texture 2 % brighter differs in alpha (textured x) and in the suffix terms
    (textured z), so neither place is compared vacuously."""
    import reuse_reference
    from test_path_reuse import _record_mismatches, assert_pass1_matches_reference
    sc = _scene(name, width=32, height=32)
    rec, _ = assert_pass1_matches_reference(sc)
    brighter = reuse_reference.trace_block(_scale_textures(_scene(name, width=32, height=32), 1.02),
                                           np.arange(32 * 32), np.random.SeedSequence(4))
    diff = _record_mismatches(rec, brighter)
    tex_x = np.array([texture_of(b) is not None for b in sc.bsdfs])[rec.bsdf] & rec.valid
    tex_z = np.array([texture_of(b) is not None for b in sc.bsdfs])[rec.z_bsdf] & rec.z_hit
    assert tex_x.sum() > 100 and diff.get("alpha", 0) >= 0.9 * tex_x.sum(), (diff, tex_x.sum())
    assert tex_z.sum() > 50 and diff.get("L_hat", 0) >= 0.5 * tex_z.sum(), (diff, tex_z.sum())


@pytest.mark.parametrize("name", ["checkerboard", "texture_conductor", "real_scene"])
def test02_radius_zero_is_pt(name):
    """radius → 0: every method's splatted pass equals the records' own PT image."""
    from collections import defaultdict
    from transport.film import FilmSums
    from transport.progressive import PassTimer, pass_seed
    sc = _scene(name, width=16, height=16)
    ms = reuse_methods(radius_px=0)
    from baselines.path_space_filtering import PathSpaceFiltering
    ms["psf_albedo"] = PathSpaceFiltering(radius_px=0, demodulate_albedo=True)
    states = {k: m.prepare(sc, 5, PassTimer()) for k, m in ms.items()}
    for k in range(2):
        _, _, want = splatted_records(sc, 5, k)
        assert want.num.mean() > 0
        for key, m in ms.items():
            got = m.render_pass(sc, states[key], k, 1, pass_seed(5, k), PassTimer(), defaultdict(float))
            assert isinstance(got, FilmSums), key
            np.testing.assert_allclose(got.num, want.num, rtol=1e-12, atol=1e-300, err_msg=key)


def _shifted(name):
    scene = _scene(name)
    tex = texture_of(scene.bsdfs[0])                  # the floor's texture
    if name == "checkerboard":
        tex.to_uv = tex.to_uv.copy()
        tex.to_uv[0, 2] += 0.125                      # an eighth of the checker's period
    else:
        tex.data = np.roll(tex.data, 1, axis=1)       # one texel
    return scene


@pytest.mark.parametrize("method", ["smis_exact_groups", "smis_exact"])
@pytest.mark.parametrize("name", ["checkerboard", "bitmap"])
def test03_smis_exact_matches_mitsuba(name, method):
    path = PLUGINS / f"{name}.xml"
    ref = _mitsuba_seeds(path)
    ok, why = seed_parity(_seeds(method, _scene(name)), ref)
    assert ok, f"{name}/{method}: {why}"
    ok, why = seed_parity(_seeds(method, _scale_textures(_scene(name), 1.02)), ref)
    assert not ok, f"{name}/{method}: textures 2 % brighter went undetected ({why})"
    ok, why = seed_parity(_seeds(method, _shifted(name)), ref)
    assert not ok, f"{name}/{method}: the shifted texture went undetected ({why})"


def _brighter_lights(scene):
    for e in scene.emitters:
        if hasattr(e, "scale"):
            e.scale *= 1.02
        else:
            e.radiance = e.radiance * 1.02
    return scene


def test04_real_scene_matches_mitsuba():
    """Textures, an envmap, the default gaussian filter, spheres and instances together."""
    path = PLUGINS / "real_scene.xml"
    ref = _mitsuba_seeds(path)
    ok, why = seed_parity(_seeds("smis_exact_groups", _scene("real_scene")), ref)
    assert ok, why
    ok, why = seed_parity(_seeds("smis_exact_groups", _brighter_lights(_scene("real_scene"))), ref)
    assert not ok, f"lights 2 % brighter went undetected ({why})"
