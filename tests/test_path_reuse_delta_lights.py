"""Path reuse with spot and directional lights: pass 1 shares the path tracer's emitter sampling
(``transport.kernels_pt.emitter_sample1``), so the unbiased SMIS variant must match Mitsuba on the
spot and directional parity scenes (box-filtered, as path reuse renders). SMIS correlates pixels
within a render, so the test is across independent seeds (``harness.coverage.seed_parity``); its
twin, every light 2 % brighter in the core, fails at the same budget."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from harness.coverage import seed_parity
from harness.registry import get_method
from test_parity import PLUGIN_SPP, SEEDS, _mitsuba_seeds
from transport import Budget
from transport.scene import load_scene

PLUGINS = Path(__file__).resolve().parents[1] / "scenes" / "pt" / "plugins"


def _box_variant(tmp_path, name):
    path = tmp_path / f"{name}_box.xml"
    path.write_text((PLUGINS / f"{name}.xml").read_text().replace("</film>", '<rfilter type="box"/></film>'))
    return path


def _smis_seeds(scene):
    return np.stack([get_method("smis_exact_groups").make().render(scene, Budget(samples=PLUGIN_SPP), seed=100 + k).image
                     for k in range(SEEDS)])


@pytest.mark.parametrize("name", ["spot", "directional"])
def test_smis_exact_matches_mitsuba_with_delta_lights(tmp_path, name):
    path = _box_variant(tmp_path, name)
    ref = _mitsuba_seeds(path)
    ok, why = seed_parity(_smis_seeds(load_scene(path)), ref)
    assert ok, f"{name}: {why}"
    scene = load_scene(path)
    for e in scene.emitters:
        for attr in ("intensity", "irradiance"):
            if hasattr(e, attr):
                setattr(e, attr, getattr(e, attr) * 1.02)
    ok, why = seed_parity(_smis_seeds(scene), ref)
    assert not ok, f"{name}: a 2 % brighter light went undetected ({why})"
