"""Regression tests on the thresholds of ``scenes/thresholds/*.toml`` (:mod:`harness.thresholds`).

* ``[[bias]]``: independent seeds of an unbiased method against the Mitsuba reference; a t-test
  per channel on the image mean and per block, with the variance across seeds (valid for
  estimators that correlate pixels). Each has negative twins: the same renders scaled by 1.02 and
  0.98 must fail the image-mean test, one block scaled by ``BLOCK_TWIN`` must fail the block test.
* ``[[smape]]``: mean SMAPE over the seeds below ``max`` (noise); ``noise_only`` for biased methods.
  Negative twin: the renders' error against the reference scaled by ``NOISE_TWIN`` fails it.
* ``[[ordering]]``: mean SMAPE(better) < factor · mean SMAPE(worse), significantly: the upper end
  of the ratio's 95 % interval over seeds (:func:`harness.claims.ratio_ci`) lies below the factor.
  Negative twin: the same renders with the two methods swapped fail it.
* ``[[bias_bound]]`` (biased methods): the bias measured on a long run lies within the bound, and
  the check's seeds agree with the reference × (1 + that bias). Negative twins: the same renders
  scaled by 1.02 and 0.98 fail it.

A check fails (never skips) when it names an unknown method or scene, lacks its measurement or
provenance, records a measurement that fails its own threshold, or was measured with another
version of the method. When the package source hash is the one that measured a check, the
recomputed value must equal the recorded one (equal-sample renders are deterministic), so a
recorded measurement is the current code's output (with another hash that test is skipped, naming
both hashes: re-measure). ``cmis-bench thresholds --update`` rewrites a
file with fresh measurements.
"""
from __future__ import annotations

import numpy as np
import pytest

from harness import thresholds as T
from harness.stats import block_reduce

#: Factor applied to one block in the block test's negative twin.
BLOCK_TWIN = 1.5


def _all_checks():
    params = []
    for path in sorted(T.THRESHOLD_DIR.glob("*.toml")):
        try:
            checks = T.parse_file(path)
        except T.ThresholdFileError as e:
            params.append(pytest.param({"kind": "error", "error": str(e)}, id=f"{path.stem}-error"))
            continue
        for c in checks:
            kind, value = c["budget"]
            unit = "spp" if kind == "samples" else "s"
            name = c["method"] if "method" in c else f"{c['better']}<{c['worse']}"
            params.append(pytest.param(c, id=f"{path.stem}-{c['kind']}-{c['scene']}-{name}-"
                                             f"{value:g}{unit}"))
    return params


CHECKS = _all_checks()
BIAS_CHECKS = [p for p in CHECKS if p.values[0]["kind"] == "bias"]
BOUND_CHECKS = [p for p in CHECKS if p.values[0]["kind"] == "bias_bound"]


def test_threshold_files_parse():
    """Every thresholds file is well formed, with provenance (a malformed file fails here)."""
    assert CHECKS, f"no thresholds under {T.THRESHOLD_DIR}"
    errors = [c.values[0]["error"] for c in CHECKS if c.values[0]["kind"] == "error"]
    assert not errors, errors


def test_every_unbiased_smape_check_has_a_bias_check():
    """An unbiased method checked for noise on a scene is also checked for bias there, unless its
    SMAPE check is labelled noise_only (a check that cannot see bias at its budget, said so)."""
    from harness.registry import load_all
    registered = load_all()
    checks = [c.values[0] for c in CHECKS if c.values[0]["kind"] != "error"]
    bias = {(c["scene"], c["method"]) for c in checks if c["kind"] == "bias"}
    missing = [c["where"] for c in checks if c["kind"] == "smape" and c["method"] in registered
               and not registered[c["method"]].biased and not c.get("noise_only")
               and (c["scene"], c["method"]) not in bias]
    assert not missing, f"SMAPE checks of unbiased methods without a [[bias]] check: {missing}"


def test_every_biased_smape_check_has_a_bias_bound():
    """A biased method checked for noise on a scene also has its bias bounded there."""
    from harness.registry import load_all
    registered = load_all()
    checks = [c.values[0] for c in CHECKS if c.values[0]["kind"] != "error"]
    bound = {(c["scene"], c["method"]) for c in checks if c["kind"] == "bias_bound"}
    missing = [c["where"] for c in checks if c["kind"] == "smape" and c["method"] in registered
               and registered[c["method"]].biased and (c["scene"], c["method"]) not in bound]
    assert not missing, f"SMAPE checks of biased methods without a [[bias_bound]]: {missing}"


def test_bad_names_and_provenance_fail(tmp_path):
    """Unknown names are errors, and so are missing measurements and stale or self-failing ones."""
    from harness.registry import load_all
    c = {"scene": "no_such_scene", "method": "no_such_method", "where": "x"}
    assert len(T.name_errors(c, load_all(), {"cbox_diffuse"})) == 2
    f = tmp_path / "t.toml"
    f.write_text('[[smape]]\nscene = "cbox_diffuse"\nmethod = "pt"\nbudget = { samples = 4 }\n'
                 'max = 0.1\nsource = "s"\nmethod_version = "1"\npackage_hash = "h"\n')
    with pytest.raises(T.ThresholdFileError, match="'measured' is missing"):
        T.parse_file(f)
    check = T.parse_file(f, require_provenance=False)[0] | {"measured": 0.1, "where": "x"}
    errs = T.provenance_errors(check, {"pt": "2"}, {"pt": False})
    assert any("version '1'" in e for e in errs) and any("max 0.1 <= measured" in e for e in errs)
    bias = {**check, "kind": "bias", "method_version": "2", "measured": 0.5,
            "measured_block": 1e-4}
    assert T.provenance_errors(bias, {"pt": "2"}, {"pt": False}) == [
        "x: measured_block p = 0.0001 <= alpha 0.001"]
    assert any("biased method" in e
               for e in T.provenance_errors(bias, {"pt": "2"}, {"pt": True}))


# ----- Measuring -----
_MEMO: dict = {}


@pytest.fixture(scope="module")
def regression_store(tmp_path_factory):
    from harness.store import ResultsStore
    return ResultsStore(tmp_path_factory.mktemp("regression_store"))


def _renders(check: dict, method: str, store) -> T.Renders:
    key = (check["scene"], method, check["budget"], check["seeds"], str(check.get("resolution")),
           check.get("reference_spp"), check["profile"])
    if key not in _MEMO:
        _MEMO[key] = T.render_check(check, method, store)
    return _MEMO[key]


def _checked_renders(check: dict, store) -> list[T.Renders]:
    """The renders of a check's method(s), after its names and provenance are checked."""
    from harness.manifest import load_manifests
    from harness.registry import load_all
    registered = load_all()
    errors = T.name_errors(check, registered, load_manifests().scenes)
    assert not errors, errors
    methods = [check[k] for k in ("method", "better", "worse") if k in check]
    renders = [_renders(check, m, store) for m in methods]
    errors = T.provenance_errors(check, {m: r.method_version for m, r in zip(methods, renders)},
                                 {m: registered[m].biased for m in methods})
    assert not errors, errors
    return renders


def _measure(check: dict, renders: list[T.Renders]):
    """The check's statistic: mean SMAPE, [better, worse] SMAPEs, or the seed t-test."""
    if check["kind"] == "smape":
        return float(np.mean(renders[0].smape))
    if check["kind"] == "ordering":
        return [float(np.mean(r.smape)) for r in renders]
    r = renders[0]
    if check["kind"] == "bias_bound":
        return T.bias_bound_test(check, r.images, r.ref, r.ref_var)
    return T.check_ttest(check, r.images, r.ref, r.ref_var)


def _ordering_holds(check: dict, better: T.Renders, worse: T.Renders) -> tuple[bool, str]:
    """Mean SMAPE ratio better/worse and its 95 % interval over seeds: the upper end below the factor."""
    from harness.claims import ratio_ci
    factor = float(check.get("factor", 1.0))
    r, lo, hi = ratio_ci(better.smape, worse.smape)
    return hi < factor, (f"SMAPE({check['better']}) / SMAPE({check['worse']}) = {r:.4f} "
                         f"[{lo:.4f}, {hi:.4f}], factor {factor}")


ORDERING_CHECKS = [p for p in CHECKS if p.values[0]["kind"] == "ordering"]


@pytest.mark.parametrize("check", ORDERING_CHECKS)
def test_ordering_negative_twin(check, regression_store):
    """The same renders with the two methods swapped break the ordering: the check sees which
    method is better, not only that both rendered."""
    better, worse = _checked_renders(check, regression_store)
    ok, why = _ordering_holds(check, worse, better)
    assert not ok, f"{check['where']}: the swapped ordering passes too: {why}"


@pytest.mark.parametrize("check", CHECKS)
def test_threshold(check, regression_store):
    if check["kind"] == "error":
        pytest.fail(check["error"])
    renders = _checked_renders(check, regression_store)
    got = _measure(check, renders)
    if check["kind"] == "smape":
        assert got < check["max"], (
            f"{check['where']}: mean SMAPE of {check['method']} on {check['scene']} is {got:.5f}, "
            f"threshold {check['max']} ({check['source']})")
    elif check["kind"] == "ordering":
        ok, why = _ordering_holds(check, *renders)
        assert ok, f"{check['where']}: claimed ordering broken on {check['scene']}: {why} ({check['source']})"
    elif check["kind"] == "bias_bound":
        assert got.p_mean > check["alpha"], (
            f"{check['where']}: {check['method']} on {check['scene']} moved from its measured bias "
            f"{check['rel_bias']}: {got.summary()} (alpha {check['alpha']}; the p-value is "
            f"against the reference x (1 + that bias))")
    else:
        assert got.p_mean > check["alpha"] and got.p_block > check["alpha"], (
            f"{check['where']}: {check['method']} on {check['scene']} differs from the reference: "
            f"{got.summary()} (alpha {check['alpha']})")


@pytest.mark.parametrize("check", CHECKS)
def test_measurement_reproduced(check, regression_store):
    """With the package source that measured a check (same hash), equal-sample renders are
    deterministic, so the recomputed value equals the recorded one: the recorded measurement
    is this code's output. (With another hash the check's threshold still applies.)"""
    if check["kind"] == "error":
        pytest.fail(check["error"])
    renders = _checked_renders(check, regression_store)
    if check["budget"][0] != "samples":
        pytest.skip("equal-time renders are not deterministic")
    if check["package_hash"] != renders[0].package_hash:
        pytest.skip(f"measured with package hash {check['package_hash']}, the code is now "
                    f"{renders[0].package_hash}: re-measure (cmis-bench thresholds --update)")
    got = _measure(check, renders)
    recorded = check["measured"]
    if check["kind"] == "bias":
        got, recorded = [got.p_mean, got.p_block], [recorded, check["measured_block"]]
    elif check["kind"] == "bias_bound":
        got = got.p_mean
    np.testing.assert_allclose(got, recorded, rtol=1e-3, err_msg=(
        f"{check['where']}: recorded measurement is not this code's output "
        f"(same package hash {check['package_hash']})"))


@pytest.mark.parametrize("check", BIAS_CHECKS)
def test_bias_negative_twin(check, regression_store):
    """The same renders 2 % brighter or darker fail the image-mean test; one block scaled by
    BLOCK_TWIN fails the block test."""
    r = _checked_renders(check, regression_store)[0]
    for f in (1.02, 0.98):
        res = T.check_ttest(check, r.images * f, r.ref, r.ref_var)
        assert res.p_mean <= check["alpha"], (
            f"{check['where']}: a {100 * (f - 1):+.0f} % change passes: {res.summary()}")
    b = int(check["block"])
    H, W = r.ref.shape[:2]
    lum = block_reduce(r.ref, b)[0].sum(axis=-1)
    by, bx = np.unravel_index(int(np.argmax(lum)), lum.shape)   # the brightest block
    scaled = r.images.copy()
    scaled[:, by * b:(by + 1) * b, bx * b:(bx + 1) * b] *= BLOCK_TWIN
    res = T.check_ttest(check, scaled, r.ref, r.ref_var)
    assert res.p_block <= check["alpha"], (
        f"{check['where']}: block ({by * b}, {bx * b}) x{BLOCK_TWIN} passes: {res.summary()}")


@pytest.mark.parametrize("check", BOUND_CHECKS)
def test_bias_bound_negative_twin(check, regression_store):
    """The same renders of the biased method 2 % brighter or darker fail its bias bound check."""
    r = _checked_renders(check, regression_store)[0]
    for f in (1.02, 0.98):
        res = T.bias_bound_test(check, r.images * f, r.ref, r.ref_var)
        assert res.p_mean <= check["alpha"], (
            f"{check['where']}: a {100 * (f - 1):+.0f} % change passes: {res.summary()}")


def test_bias_bound_schema(tmp_path):
    """A bias bound's measured bias must fit its bound, on an at least as long run, for a
    biased method (each broken in turn)."""
    f = tmp_path / "t.toml"
    f.write_text('[[bias_bound]]\nscene = "pr_cbox"\nmethod = "psf"\nbudget = { samples = 32 }\n'
                 'rel_bias = [-0.02, -0.01, 0.0]\nrel_bias_se = [0.001, 0.001, 0.001]\n'
                 'long_seeds = 40\nmax_abs_bias = 0.03\nmeasured = 0.5\nmethod_version = "5"\n'
                 'package_hash = "h"\nsource = "s"\n')
    c = T.parse_file(f)[0]
    assert T.provenance_errors(c, {"psf": "5"}, {"psf": True}) == []
    errs = T.provenance_errors({**c, "max_abs_bias": 0.02, "long_seeds": 2}, {"psf": "5"},
                               {"psf": False})
    assert len(errs) == 3 and "exceeds the bound" in errs[1] and "is unbiased" in errs[0]
    f.write_text(f.read_text().replace("rel_bias = [-0.02, -0.01, 0.0]", "rel_bias = 0.1"))
    with pytest.raises(T.ThresholdFileError, match="'rel_bias' must be 3 numbers"):
        T.parse_file(f)


def test_thresholds_command(capsys):
    """``cmis-bench thresholds`` lists every file's checks; an unknown application is a one-line
    usage error naming the valid ones."""
    from harness import cli
    assert cli.main(["thresholds", "-q"]) == 0
    assert "pt.toml:" in capsys.readouterr().out
    assert cli.main(["thresholds", "--application", "no_such_app", "-q"]) == cli.EXIT_USAGE
    err = capsys.readouterr().err
    assert "no_such_app" in err and "'pt'" in err and len(err.strip().splitlines()) == 1


#: Factor applied to each seed's error image in the SMAPE checks' negative twin (noise std × 1.5).
NOISE_TWIN = 1.5
SMAPE_CHECKS = [p for p in CHECKS if p.values[0]["kind"] == "smape"]


@pytest.mark.parametrize("check", SMAPE_CHECKS)
def test_smape_negative_twin(check, regression_store):
    """The SMAPE checks see noise (not bias): the same renders with their error against the
    reference scaled by NOISE_TWIN fail the threshold."""
    from harness.metrics import smape
    r = _checked_renders(check, regression_store)[0]
    noisier = [smape(r.ref, r.ref + NOISE_TWIN * (im - r.ref)) for im in r.images]
    assert np.mean(noisier) >= check["max"], (
        f"{check['where']}: noise x{NOISE_TWIN} passes: SMAPE {np.mean(noisier):.4f} < "
        f"{check['max']}")
