"""Parity of our path tracer with stock Mitsuba 3 on the parity scenes (issue 3).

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
that the check fails.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from scipy import special

from baselines.pt import PathTracer
from harness.references import render_reference
from harness.stats import block_ztest, sidak_level
from harness.metrics import smape
from transport import Budget
from transport.scene import load_scene

SCENES = Path(__file__).resolve().parents[1] / "scenes" / "pt"
RES = {"width": 64, "height": 64}
N_SPP = 128          # ours
REF_SPP = 16 * N_SPP  # Mitsuba (>= 16 N, issue 3)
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
def references():
    cache = {}

    def get(name):
        if name not in cache:
            cache[name] = render_reference(SCENES / f"{name}.xml", spp=REF_SPP, passes=8, seed=0,
                                           params=RES)
        return cache[name]
    return get


@pytest.mark.parametrize("name", ["cbox_diffuse", "glossy", "glass_mirror", "point_env"])
def test01_pt_matches_mitsuba(name, references):
    ref = references(name)
    ours = render_ours(SCENES / f"{name}.xml")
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
