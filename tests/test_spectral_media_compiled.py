"""The compiled spectral path loop in participating media against the numpy tracer (the reference).

Both take the same random numbers (camera rays, wavelengths and each segment's uniforms), so the
compiled loop must give the numpy tracer's estimate path by path (1e-10 relative to the largest)
with the same ray and invalid-sample counts: free flights under λ_0 with the per-wavelength
distance pdfs ``r_j`` (chromatic σt), medium vertices (NEE through the HG phase function, HG
sampling, roulette), null-boundary crossings into and out of the medium, and NEE segments through
media. Negative twins: the compiled loop with σt or the albedo 2 % larger differs from the numpy
tracer at the same budget.
"""
from __future__ import annotations

import dataclasses
import re

import numpy as np
import pytest

from test_spectral import MEDIUM, _render, _scene, _variant_xml

#: test17's stiff σt (six decades across the spectrum).
STIFF_SPD = "360:1000, 420:100, 480:10, 540:1, 600:0.1, 660:0.01, 720:0.001, 830:0.001"
#: A grey σt: no pdf depends on λ, so CMIS's quadrature is not tracked and runs compiled too.
GREY_SPD = "2"


@pytest.fixture(scope="module")
def media_scenes(tmp_path_factory):
    d = tmp_path_factory.mktemp("media")
    (d / "stiff").mkdir()
    (d / "grey").mkdir()
    return {"chromatic": _scene(MEDIUM),
            "stiff": _scene(_variant_xml(d / "stiff", MEDIUM, sigma_t_spd=STIFF_SPD)),
            "grey": _scene(_variant_xml(d / "grey", MEDIUM, sigma_t_spd=GREY_SPD))}


def _scaled_medium(view, field, factor):
    """``view`` with every medium's ``field`` (``sigma_t`` or ``albedo``) times ``factor``."""
    from transport.spectra import ScaledSpectrum
    media = [dataclasses.replace(md, **{field: ScaledSpectrum(getattr(md, field), factor)}) for md in view.media]
    return dataclasses.replace(view, media=media)


def _trace_pair(scene, method, n=2048, seed=31, compiled_view=None):
    """:func:`test_spectral._trace_both` (``compiled_view``: the negative twins' view, compiled run only)."""
    from test_spectral import _trace_both
    return _trace_both(scene, method, n=n, seed=seed, compiled_view=compiled_view)


CASES = [("chromatic", m) for m in ("spec_uniform", "hero_mis", "hero_uniform", "spec_smis", "spec_smis_i")] + \
        [("stiff", m) for m in ("hero_mis", "spec_smis")] + \
        [("grey", m) for m in ("hero_mis", "spec_smis", "spec_cmis")]


@pytest.mark.parametrize("case,method", CASES, ids=[f"{c}-{m}" for c, m in CASES])
def test01_compiled_media_loop_matches_numpy_tracer(media_scenes, case, method):
    """Path by path to 1e-10 of the largest estimate, the same ray and invalid counts; the
    compiled loop with σt x1.02 or the albedo x1.02 fails the comparison."""
    from harness.registry import get_method
    from transport.spectral.compiled import supports
    scene = media_scenes[case]
    view = scene.__dict__["_spectral_view"]
    assert view.media and view.chromatic_media == (case != "grey")
    assert supports(view, get_method(method).make().strategy)
    a, b, sa, sb = _trace_pair(scene, method)
    scale = np.abs(a).max()
    assert scale > 0 and np.isfinite(b).all()
    assert np.allclose(a, b, rtol=0.0, atol=1e-10 * scale), \
        f"{method} on {case}: max |diff| / max = {np.abs(a - b).max() / scale:.3g}"
    assert (sa.rays, sa.invalid) == (sb.rays, sb.invalid)
    for field in ("sigma_t", "albedo"):
        a2, b2, _, _ = _trace_pair(scene, method, compiled_view=_scaled_medium(view, field, 1.02))
        assert np.array_equal(a, a2)
        assert not np.allclose(a2, b2, rtol=0.0, atol=1e-10 * scale), f"negative twin ({field} x1.02) passed"


def test02_chunks_and_camera_in_the_medium(media_scenes, tmp_path):
    """Chunks of 300 paths change no number (a path's uniforms depend on the stream, the path and
    the segment only); a camera inside the medium starts its paths there. Twin: σt x1.02."""
    import transport.spectral.compiled as compiled
    scene = media_scenes["chromatic"]
    a, one_chunk, _, _ = _trace_pair(scene, "spec_smis")
    mp = pytest.MonkeyPatch()
    try:
        mp.setattr(compiled, "CHUNK_PATHS", 300)
        a2, chunked, sa, sb = _trace_pair(scene, "spec_smis")
    finally:
        mp.undo()
    assert np.array_equal(a, a2) and np.array_equal(chunked, one_chunk) and (sa.rays, sa.invalid) == (sb.rays, sb.invalid)
    path = tmp_path / "camera_in_fog.xml"
    path.write_text(_camera_in_fog(MEDIUM.read_text()))
    inside = _scene(path)
    assert inside.camera.medium >= 0
    view = inside.__dict__["_spectral_view"]
    a, b, sa, sb = _trace_pair(inside, "hero_mis")
    scale = np.abs(a).max()
    assert scale > 0 and np.allclose(a, b, rtol=0.0, atol=1e-10 * scale) and (sa.rays, sa.invalid) == (sb.rays, sb.invalid)
    _, b2, _, _ = _trace_pair(inside, "hero_mis", compiled_view=_scaled_medium(view, "sigma_t", 1.02))
    assert not np.allclose(a, b2, rtol=0.0, atol=1e-10 * scale), "negative twin (sigma_t x1.02) passed"


def _camera_in_fog(text):
    """The chromatic-medium scene with the camera inside the fog box, looking down -z: the medium
    defined at scene level, referenced by the sensor and as the cube's interior."""
    med = re.search(r'\s*<medium type="homogeneous" name="interior" id="fog">.*?</medium>', text, re.S)
    text = text[:med.start()] + '\n        <ref name="interior" id="fog"/>' + text[med.end():]
    block = med.group(0).replace(' name="interior"', "")
    text = text.replace('<lookat origin="0, 0, 3.9" target="0, 0, 0" up="0, 1, 0"/>',
                        '<lookat origin="0, -0.5, 0.3" target="0, -0.5, -1" up="0, 1, 0"/>')
    at = text.index('    <sensor type="perspective">')
    text = text[:at] + block.strip() + "\n\n" + text[at:]
    return text.replace('<sensor type="perspective">', '<sensor type="perspective">\n        <ref id="fog"/>', 1)


def test03_media_renders_run_compiled_unless_the_quadrature_is_tracked(media_scenes):
    """Renders of medium scenes take the compiled loop for every spectral method but CMIS in a
    chromatic medium (its ``r`` is tracked over the quadrature nodes: the numpy tracer, so that
    render is bit-identical to ``compiled=False``); a compiled render equals the numpy one to
    rounding."""
    from harness.registry import get_method
    from test_spectral import SPECTRAL_METHODS
    from transport.spectral.compiled import supports
    chromatic, grey = media_scenes["chromatic"], media_scenes["grey"]
    for m in SPECTRAL_METHODS:
        st = get_method(m).make().strategy
        assert supports(chromatic.__dict__["_spectral_view"], st) == (m != "spec_cmis")
        assert supports(grey.__dict__["_spectral_view"], st)
    a = _render(chromatic, "spec_cmis", 2, per_pass=1).image
    b = _render(chromatic, "spec_cmis", 2, per_pass=1, compiled=False).image
    assert np.array_equal(a, b)
    a = _render(chromatic, "spec_smis", 4, per_pass=2).image.astype(np.float64)
    b = _render(chromatic, "spec_smis", 4, per_pass=2, compiled=False).image.astype(np.float64)
    scale = np.abs(b).max()
    assert scale > 0 and np.allclose(a, b, rtol=0.0, atol=1e-6 * scale)
