"""The ``envmap`` emitter (``transport.emitters.EnvmapEmitter``) against Mitsuba and against its
own pdf: the direction -> (u, v) mapping and the bilinear lookup equal Mitsuba's ``eval`` (with
the scene's ``to_world`` and ``scale``); the sampler's directions follow the pdf that MIS
evaluates (chi-square over the sphere), and the sampler returns that pdf exactly. Each test has a
negative twin: the map turned by one texel fails it. The image-level parity with Mitsuba is
``tests/test_parity.py`` (``envmap`` in its plugin scenes, test16)."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from chi2 import chi2_test
from transport.emitters import envmap_eval, envmap_pdf, envmap_sample, envmap_tables
from transport.scene import load_scene

SCENE = Path(__file__).resolve().parents[1] / "scenes" / "pt" / "plugins" / "envmap.xml"


@pytest.fixture(scope="module")
def envmap():
    return load_scene(SCENE).emitters[-1]


def _unit(rng, n):
    d = rng.normal(size=(n, 3))
    return d / np.linalg.norm(d, axis=1, keepdims=True)


def _turned(e):
    from dataclasses import replace
    return replace(e, data=np.roll(e.data, 1, axis=1))


def _mitsuba_eval(d):
    """Mitsuba's ``envmap.eval`` for escaping directions ``d`` (n, 3) of the scene file."""
    import mitsuba as mi
    em = next(x for x in mi.load_file(str(SCENE)).emitters() if x.class_name() == "EnvironmentMapEmitter")
    out = []
    for x in d:
        si = mi.SurfaceInteraction3f()
        si.wi = mi.Vector3f(*(-x))
        out.append(np.array(em.eval(si), np.float64).ravel()[:3])
    return np.array(out)


def test01_eval_matches_mitsuba(envmap):
    """400 random directions and the six axes (seams of u, both poles): ours equals Mitsuba's eval to
    float32 rounding (max error 1e-5 of the map's peak); the map turned by one texel does not."""
    import mitsuba as mi
    load_scene(SCENE)                 # sets the scalar variant the loader uses
    assert mi.variant().startswith("scalar")
    d = np.concatenate([_unit(np.random.default_rng(5), 400), np.eye(3), -np.eye(3)])
    ref = _mitsuba_eval(d)
    peak = ref.max()
    assert peak > 50                  # the sun blob is among them
    err = np.abs(envmap_eval(envmap, d) - ref).max() / peak
    assert err < 1e-5, err
    assert np.abs(envmap_eval(_turned(envmap), d) - ref).max() / peak > 1e-2


def test02_sampler_returns_its_pdf(envmap):
    """The pdf the sampler returns is the pdf MIS evaluates at the sampled direction (relative
    1e-6: the two take sin theta from the angle and from the vector); it integrates to 1 over the
    sphere (Monte Carlo, 4 standard errors); the radiance integral through the sampler equals the
    uniform-sphere one (4 standard errors)."""
    rng = np.random.default_rng(7)
    cdf, w = envmap_tables(envmap)
    d, pdf = envmap_sample(envmap, cdf, w, rng.random((200_000, 2)))
    assert np.all(pdf > 0) and np.allclose(np.linalg.norm(d, axis=1), 1.0, atol=1e-12)
    np.testing.assert_allclose(pdf, envmap_pdf(envmap, cdf, w, d), rtol=1e-6)
    du = _unit(rng, 400_000)
    x = envmap_pdf(envmap, cdf, w, du) * 4.0 * np.pi
    assert abs(x.mean() - 1.0) < 4.0 * x.std() / np.sqrt(len(x)), x.mean()
    a = envmap_eval(envmap, d) / pdf[:, None]
    b = envmap_eval(envmap, du) * 4.0 * np.pi
    se = np.sqrt(a.var(0) / len(a) + b.var(0) / len(b))
    assert np.all(np.abs(a.mean(0) - b.mean(0)) < 4.0 * se), (a.mean(0), b.mean(0), se)


@pytest.mark.parametrize("pdf_of", ["own", "turned by one texel"])
def test03_sampler_chi2(envmap, pdf_of):
    """Chi-square of the sampled directions against the pdf (40 x 80 cells in world theta/phi);
    the twin tests them against the pdf of the map turned by one texel, which must fail."""
    cdf, w = envmap_tables(envmap)
    other = _turned(envmap) if pdf_of != "own" else envmap
    ocdf, ow = envmap_tables(other)

    def sample(u):
        d, pdf = envmap_sample(envmap, cdf, w, u[:, :2])
        return d, pdf > 0

    # quad_order 24: the pdf is piecewise constant in (u, v), its jumps cross the world cells
    passed, p_value, details = chi2_test(sample, lambda d: envmap_pdf(other, ocdf, ow, d), n=200_000, seed=3,
                                         sample_dim=2, quad_order=24, significance=0.01, test_count=1)
    assert passed == (pdf_of == "own"), (pdf_of, p_value, details["reason"])


def test04_map_is_reproducible(tmp_path):
    """scenes/make_envmap.py regenerates the committed map byte for byte."""
    from scenes import make_envmap
    written = make_envmap.write(tmp_path / "sky.hdr")
    assert written.read_bytes() == make_envmap.OUT.read_bytes(), "run python -m scenes.make_envmap"


def test05_black_map_samples_nothing(envmap):
    """A black map keeps a valid (uniform-patch) pdf: its samples are finite and carry no radiance,
    its pdf integrates to 1 (no NaN from a zero normalisation)."""
    from dataclasses import replace
    black = replace(envmap, data=np.zeros_like(envmap.data))
    cdf, w = envmap_tables(black)
    rng = np.random.default_rng(2)
    d, pdf = envmap_sample(black, cdf, w, rng.random((10_000, 2)))
    assert np.all(np.isfinite(d)) and np.all(pdf > 0) and not envmap_eval(black, d).any()
    x = envmap_pdf(black, cdf, w, _unit(rng, 200_000)) * 4.0 * np.pi
    assert abs(x.mean() - 1.0) < 4.0 * x.std() / np.sqrt(len(x)), x.mean()
