"""Mutation check of the regression tests: one area light 2 % brighter in the transport core.

Runs ``pytest tests/test_regression.py`` twice in subprocesses:

1. unchanged: every check must pass;
2. mutated: the first area light of every scene the core loads gets ``SCALE`` x its radiance, by
   wrapping the core's emitter code (``transport.scene._emitter_radiance``, reset per
   ``load_scene``; in the spectral core ``transport.spectral.view._emitter_spectrum``, reset
   per ``spectral_view``) before anything else is imported. The scene files, and so the Mitsuba
   references, are unchanged. Every ``[[bias]]`` check (unbiased methods) and every
   ``[[bias_bound]]`` check (biased methods: their bias measured on long runs) of a scene lit by
   an area light must fail.

Prints which checks fail in each run and exits non-zero when the regression tests missed the
mutation or failed without it::

    python -m benchmarks.mutation_check [--scale 1.02] [-k EXPR]
"""
from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import xml.etree.ElementTree as ET
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent

#: Code run in the mutated subprocess before pytest: wraps the core's area-light radiance.
MUTATION = """
import transport.scene as S
_radiance, _load = S._emitter_radiance, S.load_scene
_area_lights = [0]
def load_scene(*args, **kwargs):
    _area_lights[0] = 0
    return _load(*args, **kwargs)
def _emitter_radiance(mi, emitter, *args, **kwargs):
    value = _radiance(mi, emitter, *args, **kwargs)
    if emitter.class_name() == "AreaLight":
        _area_lights[0] += 1
        if _area_lights[0] == 1:
            value = value * {scale!r}
    return value
S.load_scene, S._emitter_radiance = load_scene, _emitter_radiance
import transport.spectral.view as SI
import transport.spectral.tracer as ST
from transport.spectra import ScaledSpectrum
_spectrum, _view = SI._emitter_spectrum, SI.spectral_view
_area_spectra = [0]
def spectral_view(*args, **kwargs):
    _area_spectra[0] = 0
    return _view(*args, **kwargs)
def _emitter_spectrum(mi, emitter, *args, **kwargs):
    value = _spectrum(mi, emitter, *args, **kwargs)
    if emitter.class_name() == "AreaLight":
        _area_spectra[0] += 1
        if _area_spectra[0] == 1:
            value = ScaledSpectrum(value, {scale!r})
    return value
SI._emitter_spectrum, SI.spectral_view, ST.spectral_view = _emitter_spectrum, spectral_view, spectral_view
"""


def run_pytest(args: list[str], scale: float | None) -> dict[str, str]:
    """``{test id: outcome}`` of one pytest run (outcome "passed", "failed", "error", "skipped")."""
    with tempfile.TemporaryDirectory() as tmp:
        xml = Path(tmp) / "junit.xml"
        pre = MUTATION.format(scale=scale) if scale is not None else ""
        code = (pre + "\nimport sys, pytest\n"
                f"sys.exit(pytest.main({['tests/test_regression.py', '-q', '-p', 'no:cacheprovider', '--tb=no', f'--junitxml={xml}', *args]!r}))")
        subprocess.run([sys.executable, "-c", code], cwd=REPO)
        outcomes = {}
        for case in ET.parse(xml).getroot().iter("testcase"):
            outcome = "passed"
            for tag in ("failure", "error", "skipped"):
                if case.find(tag) is not None:
                    outcome = tag if tag != "failure" else "failed"
            outcomes[case.get("name")] = outcome
        return outcomes


def lit_bias_checks() -> list[str]:
    """Test ids of the ``[[bias]]`` and ``[[bias_bound]]`` checks whose scene has an area light."""
    from harness.manifest import load_manifests
    from transport.emitters import AreaEmitter
    from transport.scene import load_scene
    from tests.test_regression import BIAS_CHECKS, BOUND_CHECKS
    scenes = load_manifests().scenes
    ids, lit = [], {}
    for p in BIAS_CHECKS + BOUND_CHECKS:
        name = p.values[0]["scene"]
        if name not in lit:
            entry = scenes[name]
            scene = load_scene(entry.file, params=entry.scene_params(entry.profile("quick")))
            lit[name] = any(isinstance(e, AreaEmitter) for e in scene.emitters)
        if lit[name]:
            ids.append(f"test_threshold[{p.id}]")
    return ids


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scale", type=float, default=1.02, help="radiance factor (default 1.02)")
    ap.add_argument("-k", default=None, help="pytest -k expression (a subset of the checks)")
    args = ap.parse_args(argv)
    extra = ["-k", args.k] if args.k else []
    expected = lit_bias_checks()
    clean = run_pytest(extra, None)
    mutated = run_pytest(extra, args.scale)
    bad_clean = sorted(t for t, o in clean.items() if o != "passed")
    missed = sorted(t for t in expected if t in mutated and mutated[t] == "passed")
    # The other checks (SMAPE, orderings, scenes without an area light) must still pass: a mutation
    # that breaks loading (e.g. a wrapper out of step with the core's signature) fails every check.
    others = sorted(t for t in mutated if t.startswith("test_threshold[") and t not in expected)
    broken = sorted(t for t in others if mutated[t] != "passed")
    print(f"unchanged: {len(clean)} tests, not passed: {bad_clean or 'none'}")
    print(f"area light x{args.scale}: not passed, by test:")
    for test in sorted({t.split("[")[0] for t in mutated}):
        failed = sorted(t[len(test):] for t, o in mutated.items()
                        if t.startswith(test + "[") and o != "passed")
        total = sum(t.startswith(test + "[") or t == test for t in mutated)
        print(f"  {test}: {len(failed)}/{total}: {failed}")
    print(f"bias checks of area-lit scenes: {len(expected)}; missed the mutation: "
          f"{missed or 'none'}")
    print(f"other checks (SMAPE, orderings, scenes without an area light): {len(others)}; failed under the "
          f"mutation: {broken or 'none'}")
    return 1 if bad_clean or missed or broken or not others or not any(t in mutated for t in expected) else 0

if __name__ == "__main__":
    sys.exit(main())
