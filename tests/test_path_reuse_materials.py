"""SMIS path reuse on every BSDF family of the path tracer (``scenes/path_reuse/pr_materials.xml``):
the exact variants stay unbiased against Mitsuba, tested across independent seeds."""
from __future__ import annotations

import numpy as np

from test_path_reuse import SCENES, load, pass_images

RES, SEEDS, REF_SPP = 32, 384, 4096
ALPHA = 0.01


def test01_exact_variants_unbiased_against_mitsuba_on_every_bsdf():
    """Each pass of ``pass_images`` is an independent render (its own seed), so the passes are the
    seeds of ``harness.stats.seed_ttest`` (whole-image mean per channel and 8×8 tiles, variance
    across seeds plus the reference's). ``smis_exact``, ``smis_exact_groups`` and the records' own
    PT agree with Mitsuba's path; the same images 2 % brighter fail the image-mean test."""
    from estimators.path_reuse import SMISExact
    from harness.references import render_reference
    from harness.stats import seed_ttest
    sc = load("pr_materials", RES)
    ref = render_reference(SCENES / "path_reuse" / "pr_materials.xml", spp=REF_SPP, passes=16,
                           params={"width": RES, "height": RES})
    imgs = pass_images(sc, {"smis_exact": SMISExact(), "smis_exact_groups": SMISExact(neighbourhood="groups")},
                       SEEDS, seed=41)
    for k in ("smis_exact", "smis_exact_groups", "pt"):
        res = seed_ttest(imgs[k], ref.image, ref.variance, block=8)
        bad = seed_ttest(1.02 * imgs[k], ref.image, ref.variance, block=8)
        print(k, "rel. bias", np.round(res.rel_bias, 4), "±", np.round(res.rel_se, 4), "p", res.p_mean,
              res.p_block, "| +2 %: p", bad.p_mean)
        assert res.p_mean > ALPHA and res.p_block > ALPHA, (k, res)
        assert bad.p_mean < ALPHA, (k, bad)
