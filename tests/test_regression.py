"""Regression tests on error thresholds, read from ``scenes/thresholds/*.toml``.

Each ``[[smape]]`` check renders a scene × method at a small fixed budget with fixed seeds (the
runner's seed derivation, root seed 0, seed indices ``0 .. seeds-1``) and asserts that the mean
SMAPE over the seeds is below ``max``; each ``[[ordering]]`` check asserts ``mean SMAPE(better) <
factor · mean SMAPE(worse)`` at one budget. The schema is in ``scenes/thresholds/README.md``; every
threshold records where it came from (measured value + margin).

Equal-sample checks are deterministic (same seeds, same code -> the same SMAPE), so a threshold
set at the measured value plus a margin only fails when the code's error really changed. Checks of
methods that are not registered yet, or of scenes not in any manifest, are skipped with the reason.
"""
from __future__ import annotations

import tomllib
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parent.parent
THRESHOLD_DIR = REPO / "scenes" / "thresholds"

_SETTINGS_KEYS = {"profile", "seeds", "resolution", "reference_spp"}
_SMAPE_KEYS = {"scene", "method", "budget", "max", "measured", "source"} | _SETTINGS_KEYS
_ORDER_KEYS = ({"scene", "budget", "better", "worse", "factor", "measured", "source"}
               | _SETTINGS_KEYS)


class ThresholdFileError(ValueError):
    pass


def _budget(b, where: str) -> tuple[str, float]:
    if not isinstance(b, dict) or len(b) != 1 or next(iter(b)) not in ("samples", "seconds"):
        raise ThresholdFileError(f"{where}: 'budget' must be {{ samples = N }} or "
                                 f"{{ seconds = S }}, got {b!r}")
    (kind, value), = b.items()
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not value > 0:
        raise ThresholdFileError(f"{where}: budget {kind} must be a positive number, got {value!r}")
    return kind, float(value)


def _parse_file(path: Path) -> list[dict]:
    """The checks of one thresholds file, each a dict with ``kind`` "smape" or "ordering"."""
    with open(path, "rb") as f:
        try:
            d = tomllib.load(f)
        except tomllib.TOMLDecodeError as e:
            raise ThresholdFileError(f"{path.name}: invalid TOML: {e}") from None
    unknown = set(d) - {"settings", "smape", "ordering"}
    if unknown:
        raise ThresholdFileError(f"{path.name}: unknown top-level key(s) {sorted(unknown)}; valid: "
                                 f"['ordering', 'settings', 'smape']")
    settings = d.get("settings", {})
    bad = set(settings) - _SETTINGS_KEYS
    if bad:
        raise ThresholdFileError(f"{path.name}: [settings] has unknown key(s) {sorted(bad)}")
    checks = []
    for kind, valid, required in (("smape", _SMAPE_KEYS, ("scene", "method", "budget", "max",
                                                          "source")),
                                  ("ordering", _ORDER_KEYS, ("scene", "budget", "better", "worse",
                                                             "source"))):
        for i, c in enumerate(d.get(kind, [])):
            where = f"{path.name}: [[{kind}]] #{i + 1}"
            bad = set(c) - valid
            if bad:
                raise ThresholdFileError(f"{where} has unknown key(s) {sorted(bad)}; "
                                         f"valid: {sorted(valid)}")
            for k in required:
                if k not in c:
                    raise ThresholdFileError(f"{where}: key {k!r} is missing (every threshold "
                                             f"records its source)" if k == "source"
                                             else f"{where}: key {k!r} is missing")
            merged = {**settings, **c, "kind": kind, "where": where}
            merged["budget"] = _budget(c["budget"], where)
            if kind == "smape" and not (isinstance(c["max"], (int, float)) and c["max"] > 0):
                raise ThresholdFileError(f"{where}: 'max' must be a positive number")
            checks.append(merged)
    return checks


def _all_checks():
    params = []
    if not THRESHOLD_DIR.is_dir():
        return params
    for path in sorted(THRESHOLD_DIR.glob("*.toml")):
        try:
            checks = _parse_file(path)
        except ThresholdFileError as e:
            params.append(pytest.param({"kind": "error", "error": str(e)}, id=f"{path.stem}-error"))
            continue
        for c in checks:
            kind, value = c["budget"]
            unit = "spp" if kind == "samples" else "s"
            name = (c["method"] if c["kind"] == "smape" else f"{c['better']}<{c['worse']}")
            params.append(pytest.param(c, id=f"{path.stem}-{c['scene']}-{name}-{value:g}{unit}"))
    return params


CHECKS = _all_checks()


def test_threshold_files_parse():
    """Every thresholds file is well formed (a malformed file fails here and in its checks)."""
    errors = [c.values[0]["error"] for c in CHECKS if c.values[0]["kind"] == "error"]
    assert not errors, errors


# ----- Measuring -----
_MEMO: dict = {}


@pytest.fixture(scope="module")
def regression_store(tmp_path_factory):
    from harness.store import ResultsStore
    return ResultsStore(tmp_path_factory.mktemp("regression_store"))


def _mean_smape(check: dict, method: str, store) -> float:
    """Mean SMAPE over the seeds of one scene × method at the check's budget."""
    from harness.manifest import load_manifests
    from harness.registry import load_all
    from harness.runner import plan_sweep, run_sweep
    registered = load_all()
    if method not in registered:
        pytest.skip(f"method {method!r} is not registered (yet): no harness/apps module "
                    f"registers it")
    manifest = load_manifests()
    if check["scene"] not in manifest.scenes:
        pytest.skip(f"scene {check['scene']!r} is not in any scenes/*.toml manifest (yet)")
    kind, value = check["budget"]
    profile = check.get("profile", "quick")
    overrides = {"samples": (int(value),) if kind == "samples" else (),
                 "seconds": (value,) if kind == "seconds" else (),
                 "resolution": check.get("resolution"),
                 "reference_spp": check.get("reference_spp")}
    memo_key = (check["scene"], method, kind, value, profile, check.get("seeds"),
                str(check.get("resolution")), check.get("reference_spp"))
    if memo_key not in _MEMO:
        plan = plan_sweep(manifest, profile, scenes=[check["scene"]], methods=[method],
                          seeds=check.get("seeds", 3), root_seed=0, overrides=overrides)
        run_sweep(plan, store, jobs=1, progress=False)
        rows = [store.get(j.key) for j in plan.jobs]
        failed = [r for r in rows if r is None or r["status"] != "ok"]
        assert not failed, f"{check['where']}: jobs failed: {[r and r.get('error') for r in failed]}"
        _MEMO[memo_key] = float(np.mean([r["metrics"]["smape"] for r in rows]))
    return _MEMO[memo_key]


@pytest.mark.parametrize("check", CHECKS)
def test_threshold(check, regression_store):
    if check["kind"] == "error":
        pytest.fail(check["error"])
    if check["kind"] == "smape":
        got = _mean_smape(check, check["method"], regression_store)
        assert got < check["max"], (
            f"{check['where']}: mean SMAPE of {check['method']} on {check['scene']} is {got:.5f}, "
            f"threshold {check['max']} (set from: {check['source']})")
    else:
        better = _mean_smape(check, check["better"], regression_store)
        worse = _mean_smape(check, check["worse"], regression_store)
        factor = float(check.get("factor", 1.0))
        assert better < factor * worse, (
            f"{check['where']}: claimed ordering broken on {check['scene']}: "
            f"SMAPE({check['better']}) = {better:.5f} is not below {factor} x "
            f"SMAPE({check['worse']}) = {worse:.5f} (recorded: {check['source']})")
