"""Dispersion against a closed form, independent of our Python Mitsuba plugin.

A camera looks through a thick plane-parallel slab of Cauchy glass, η(λ) = A + B/λ² (λ in µm),
at a huge black-backed lamp of constant spectral radiance L. A parallel slab leaves every ray's
direction unchanged, so each pixel sees the lamp attenuated by the slab's transmittance summed
over its internal reflections (an unpolarised renderer multiplies the averaged Fresnel
reflectance R at each interface; reflections towards the camera escape to black):

    T(λ, θ) = (1 − R)² Σ_k R^{2k} = (1 − R) / (1 + R),   R = R(θ, η(λ)),

and the film integrates ``L · T(λ, θ)`` against the CIE matching functions. With B = 0.2 µm²,
η runs from 2.75 (400 nm) to 1.91 (700 nm): the slab passes 13 / 18 / 26 % less red / green /
blue than without dispersion, so a renderer that ignored B fails by far. Pixel means are compared with the closed form by a z-test on
the image mean per channel (pixels of these estimators are independent); the negative twins are
the closed form 2 % off and the closed form without dispersion.
"""
from __future__ import annotations

import math

import numpy as np
import pytest

from transport import spectra as S

A, B = 1.5, 0.2          # Cauchy coefficients (B in µm²)
FOV = 10.0               # degrees, along x
RES = 48
SPP = 256
Z_MAX = 4.0              # |z| per channel; 3 channels x 3 methods: false alarm < 2e-4

SLAB_XML = f"""<?xml version="1.0" encoding="utf-8"?>
<scene version="3.0.0">
    <default name="glass_type" value="dielectric"/>
    <default name="cauchy_a" value="{A}"/>
    <default name="cauchy_b__glass" value="{B}"/>
    <integrator type="path"><integer name="max_depth" value="12"/></integrator>
    <sensor type="perspective">
        <float name="fov" value="{FOV}"/>
        <string name="fov_axis" value="x"/>
        <transform name="to_world"><lookat origin="0, 0, 5" target="0, 0, 0" up="0, 1, 0"/></transform>
        <sampler type="independent"><integer name="sample_count" value="{SPP}"/></sampler>
        <film type="hdrfilm">
            <integer name="width" value="{RES}"/>
            <integer name="height" value="{RES}"/>
            <rfilter type="box"/>
        </film>
    </sensor>
    <bsdf type="$glass_type" id="glass">
        <float name="int_ior" value="$cauchy_a"/>
        <float name="ext_ior" value="1"/>
    </bsdf>
    <shape type="cube" id="slab">
        <transform name="to_world"><scale value="4, 4, 0.25"/></transform>
        <ref id="glass"/>
    </shape>
    <shape type="rectangle" id="lamp">
        <transform name="to_world"><scale value="60, 60, 1"/><translate value="0, 0, -2"/></transform>
        <bsdf type="diffuse"><rgb name="reflectance" value="0"/></bsdf>
        <emitter type="area"><spectrum name="radiance" value="360:1, 830:1"/></emitter>
    </shape>
</scene>
"""


def fresnel_unpolarised(cos_i: np.ndarray, eta: np.ndarray) -> np.ndarray:
    """Average of the s and p reflectances entering a medium of relative IOR ``eta``."""
    sin_t2 = (1.0 - cos_i ** 2) / eta ** 2
    cos_t = np.sqrt(1.0 - sin_t2)
    rs = (cos_i - eta * cos_t) / (cos_i + eta * cos_t)
    rp = (eta * cos_i - cos_t) / (eta * cos_i + cos_t)
    return 0.5 * (rs ** 2 + rp ** 2)


def pixel_cosines() -> np.ndarray:
    """cos θ of the camera ray through each pixel, on a 4×4 grid inside every pixel (the box
    filter averages over the pixel)."""
    t = math.tan(math.radians(FOV) / 2)
    sub = (np.arange(RES * 4) + 0.5) / (RES * 4) * 2 - 1      # film coordinates in [-1, 1]
    x, y = np.meshgrid(sub * t, sub * t)
    return 1.0 / np.sqrt(1.0 + x ** 2 + y ** 2)


def closed_form_mean(b: float) -> np.ndarray:
    """Image-mean linear sRGB of the slab scene for Cauchy ``b``: film integral of T(λ, θ)."""
    step = 1.0
    lam = np.arange(S.LAMBDA_MIN + 0.5 * step, S.LAMBDA_MAX, step)
    eta = A + b / (lam / 1000.0) ** 2
    cos = pixel_cosines().ravel()
    R = fresnel_unpolarised(cos[:, None], eta[None, :])
    T = ((1.0 - R) / (1.0 + R)).mean(axis=0)                   # mean over the image's rays
    return S.CIE_Y_NORMALIZATION * step * (T[:, None] * S.linear_rgb_rec(lam)).sum(axis=0)


@pytest.fixture(scope="module")
def slab_scene(tmp_path_factory):
    from transport.spectral import load_spectral_scene
    path = tmp_path_factory.mktemp("slab") / "slab.xml"
    path.write_text(SLAB_XML)
    scene = load_spectral_scene(path)
    assert scene.__dict__["_spectral_view"].dispersive
    return scene


def _mean_z(image: np.ndarray, expected: np.ndarray) -> np.ndarray:
    px = image.reshape(-1, 3).astype(np.float64)
    se = px.std(axis=0, ddof=1) / math.sqrt(len(px))
    return (px.mean(axis=0) - expected) / se


@pytest.fixture(scope="module")
def renders(slab_scene):
    from harness.registry import get_method
    from transport.result import Budget
    return {m: get_method(m).make(samples_per_pass=32).render(slab_scene, Budget(samples=SPP), seed=11).image
            for m in ("spec_smis", "hero_mis", "spec_uniform")}


def test_closed_form_without_slab_is_the_lamp():
    """Sanity of the closed form itself: T = 1 gives the film integral of the constant lamp."""
    lam = np.arange(S.LAMBDA_MIN + 0.5, S.LAMBDA_MAX, 1.0)
    lamp = S.CIE_Y_NORMALIZATION * (S.linear_rgb_rec(lam)).sum(axis=0)
    np.testing.assert_allclose(lamp, S.emission_to_linear_srgb(S.ConstantSpectrum(1.0), step=1.0), rtol=1e-12)
    assert np.all(closed_form_mean(B) < lamp) and np.all(closed_form_mean(B) > 0.5 * lamp)


@pytest.mark.parametrize("method", ["spec_smis", "hero_mis", "spec_uniform"])
def test_slab_transmittance_matches_closed_form(renders, method):
    z = _mean_z(renders[method], closed_form_mean(B))
    assert np.all(np.abs(z) < Z_MAX), f"{method}: z per channel {np.round(z, 2)}"


@pytest.mark.parametrize("method", ["spec_smis", "hero_mis", "spec_uniform"])
def test_slab_negative_twins(renders, method):
    """The same renders against the closed form 2 % brighter, and against no dispersion (B = 0)."""
    expected = closed_form_mean(B)
    assert np.any(np.abs(_mean_z(renders[method], 1.02 * expected)) > Z_MAX), method
    assert np.any(np.abs(_mean_z(renders[method], closed_form_mean(0.0))) > Z_MAX), method
