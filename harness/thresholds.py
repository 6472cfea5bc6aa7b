"""Regression thresholds: ``scenes/thresholds/<application>.toml`` parsed, measured and rewritten.

Three kinds of check (schema in ``scenes/thresholds/README.md``):

* ``[[bias]]`` (unbiased methods only): ``seeds`` independent renders of a scene × method; per
  colour channel a t-test of the image mean against the Mitsuba reference, with the variance taken
  **across seeds** (valid for estimators that correlate pixels: path reuse, photon planes), plus the
  same t-test per ``block × block`` tile. Each family is Šidák-corrected to the level ``alpha``.
* ``[[smape]]``: mean SMAPE over the seeds below ``max`` (noise, not bias: a +2 % bias barely moves
  SMAPE at low spp). For biased methods it is labelled ``noise_only = true``: their bias against
  the reference is not a regression check (``benchmarks/bias_path_reuse.py`` measures it).
* ``[[ordering]]``: mean SMAPE(better) < factor · mean SMAPE(worse).
* ``[[bias_bound]]`` (biased methods only): the method's relative bias ``rel_bias`` per channel,
  measured on a long run (``long_seeds`` independent renders at the check's budget), lies within
  ``max_abs_bias`` (with three standard errors), and the ``seeds`` renders of the check agree with
  the reference × (1 + ``rel_bias``) (image-mean t-test across seeds): a 2 % change of the biased
  method fails it as a 2 % bias fails an unbiased method's ``[[bias]]`` check.

Every check carries its provenance, written by :func:`update_file` (``cmis-bench thresholds
--update``): the measured value, the method's ``version`` and the package source hash of the code
that measured it, the git commit and the date.
"""
from __future__ import annotations

import datetime
import math
import subprocess
import tomllib
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from .stats import seed_ttest

__all__ = ["ThresholdFileError", "THRESHOLD_DIR", "parse_file", "Renders", "render_check",
           "name_errors", "provenance_errors", "update_file"]

REPO = Path(__file__).resolve().parent.parent
THRESHOLD_DIR = REPO / "scenes" / "thresholds"

_SETTINGS_KEYS = {"profile", "seeds", "resolution", "reference_spp", "alpha", "block"}
_PROVENANCE = {"method_version", "package_hash", "commit", "date", "source"}
_KEYS = {
    "bias": {"scene", "method", "budget", "measured", "measured_block"} | _PROVENANCE,
    "smape": {"scene", "method", "budget", "max", "measured", "noise_only"} | _PROVENANCE,
    "ordering": {"scene", "budget", "better", "worse", "factor", "seeds", "measured"} | _PROVENANCE,
    "bias_bound": {"scene", "method", "budget", "measured", "rel_bias", "rel_bias_se",
                   "long_seeds", "max_abs_bias"} | _PROVENANCE,
}
KINDS = ("bias", "smape", "ordering", "bias_bound")
_REQUIRED = {
    "bias": ("scene", "method", "budget", "measured", "measured_block", "method_version",
             "package_hash", "source"),
    "smape": ("scene", "method", "budget", "max", "measured", "method_version", "package_hash",
              "source"),
    "ordering": ("scene", "budget", "better", "worse", "measured", "method_version",
                 "package_hash", "source"),
    "bias_bound": ("scene", "method", "budget", "measured", "rel_bias", "rel_bias_se",
                   "long_seeds", "max_abs_bias", "method_version", "package_hash", "source"),
}
#: Standard errors of the long run's bias that must fit inside ``max_abs_bias``.
BOUND_SE = 3.0
#: Defaults of [settings] keys a file may leave out.
DEFAULTS = {"profile": "quick", "seeds": 3, "alpha": 1e-3, "block": 8}


class ThresholdFileError(ValueError):
    """A thresholds file is malformed (one line naming the file, check and key)."""


def _budget(b, where: str) -> tuple[str, float]:
    if not isinstance(b, dict) or len(b) != 1 or next(iter(b)) not in ("samples", "seconds"):
        raise ThresholdFileError(f"{where}: 'budget' must be {{ samples = N }} or "
                                 f"{{ seconds = S }}, got {b!r}")
    (kind, value), = b.items()
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not value > 0:
        raise ThresholdFileError(f"{where}: budget {kind} must be a positive number, got {value!r}")
    return kind, float(value)


def _number(c: dict, key: str, where: str, *, lo: float = 0.0, hi: float = math.inf) -> None:
    v = c[key]
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not lo < v <= hi:
        raise ThresholdFileError(f"{where}: {key!r} must be a number in ({lo}, {hi}], got {v!r}")


def parse_file(path: Path, *, require_provenance: bool = True) -> list[dict]:
    """The checks of one thresholds file, each a dict with ``kind`` one of :data:`KINDS`,
    the [settings] defaults merged in, ``budget`` as ``(kind, value)`` and ``where`` (file + index).
    ``require_provenance=False`` reads a file that is about to be (re)measured."""
    with open(path, "rb") as f:
        try:
            d = tomllib.load(f)
        except tomllib.TOMLDecodeError as e:
            raise ThresholdFileError(f"{path.name}: invalid TOML: {e}") from None
    unknown = set(d) - {"settings", *_KEYS}
    if unknown:
        raise ThresholdFileError(f"{path.name}: unknown top-level key(s) {sorted(unknown)}; valid: "
                                 f"{sorted({'settings', *_KEYS})}")
    settings = d.get("settings", {})
    bad = set(settings) - _SETTINGS_KEYS
    if bad:
        raise ThresholdFileError(f"{path.name}: [settings] has unknown key(s) {sorted(bad)}")
    checks = []
    for kind in KINDS:
        for i, c in enumerate(d.get(kind, [])):
            where = f"{path.name}: [[{kind}]] #{i + 1}"
            bad = set(c) - _KEYS[kind] - _SETTINGS_KEYS
            if bad:
                raise ThresholdFileError(f"{where} has unknown key(s) {sorted(bad)}; "
                                         f"valid: {sorted(_KEYS[kind] | _SETTINGS_KEYS)}")
            required = _REQUIRED[kind] if require_provenance else ("scene", "budget")
            for k in required:
                if k not in c:
                    raise ThresholdFileError(f"{where}: key {k!r} is missing (every threshold "
                                             f"records its measurement and provenance)")
            merged = {**DEFAULTS, **settings, **c, "kind": kind, "where": where}
            merged["budget"] = _budget(c["budget"], where)
            if kind == "smape" and "max" in c:
                _number(c, "max", where)
            if kind == "ordering":
                if "factor" in c:
                    _number(c, "factor", where, hi=1.0)
                if "measured" in c and not (isinstance(c["measured"], list)
                                            and len(c["measured"]) == 2):
                    raise ThresholdFileError(f"{where}: 'measured' must be [better, worse]")
            if kind == "bias_bound":
                _bias_bound_keys(c, where)
            _number(merged, "alpha", where, hi=0.5)
            checks.append(merged)
    return checks


def _bias_bound_keys(c: dict, where: str) -> None:
    if "max_abs_bias" in c:
        _number(c, "max_abs_bias", where, hi=1.0)
    for key in ("rel_bias", "rel_bias_se"):
        v = c.get(key)
        if v is not None and not (isinstance(v, list) and len(v) == 3 and all(
                isinstance(x, (int, float)) and not isinstance(x, bool) for x in v)):
            raise ThresholdFileError(f"{where}: {key!r} must be 3 numbers (one per channel)")
    if "long_seeds" in c and not (isinstance(c["long_seeds"], int) and c["long_seeds"] >= 3):
        raise ThresholdFileError(f"{where}: 'long_seeds' must be an integer >= 3")


def check_ttest(check: dict, images, ref, ref_var, **options):
    """:func:`harness.stats.seed_ttest` of a check's renders, with the check's block size and
    pooled pixel variances for a method whose pixels are independent."""
    from .registry import get_method
    return seed_ttest(images, ref, ref_var, block=int(check["block"]),
                      independent_pixels=not get_method(check["method"]).correlates_pixels, **options)


def bias_bound_test(check: dict, images, ref, ref_var):
    """The ``[[bias_bound]]`` statistic: :func:`check_ttest` of the check's renders against the
    reference times (1 + the recorded ``rel_bias``)."""
    return check_ttest(check, images, ref, ref_var, expected_rel_bias=check["rel_bias"],
                       expected_rel_bias_se=check["rel_bias_se"])


# ----- Rendering -----
@dataclass
class Renders:
    """The per-seed images of one scene × method at one budget, with the reference.

    ``images`` (n_seeds, H, W, 3); ``ref`` (H, W, 3) and ``ref_var`` (its per-pixel variance of
    the mean, or None); ``smape`` per seed; ``method_version`` and ``package_hash`` of the code
    that rendered them (the runner's job fields); ``biased`` from the registry."""

    images: np.ndarray
    ref: np.ndarray
    ref_var: np.ndarray | None
    smape: list
    method_version: str
    package_hash: str
    biased: bool


def _manifest_with(manifest, scene: str, method: str):
    """``manifest`` with ``method`` added to ``scene``'s method list: a check may measure a method
    of the scene's application that its sweep leaves out (e.g. ``smis_practical_groups``); the
    runner still refuses one of another application or one whose scene features are missing."""
    entry = manifest.scenes.get(scene)
    if entry is None or entry.methods is None or method in entry.methods:
        return manifest
    entry = replace(entry, methods=(*entry.methods, method))
    return replace(manifest, scenes={**manifest.scenes, scene: entry})


def render_check(check: dict, method: str, store) -> Renders:
    """Render the seeds of ``check`` for ``method`` with the sweep runner (root seed 0, seed
    indices ``0 .. seeds-1``) into ``store``; a failed job raises ``RuntimeError``."""
    from .manifest import load_manifests
    from .runner import plan_sweep, run_sweep
    kind, value = check["budget"]
    overrides = {"samples": (int(value),) if kind == "samples" else (),
                 "seconds": (value,) if kind == "seconds" else (),
                 "resolution": check.get("resolution"),
                 "reference_spp": check.get("reference_spp")}
    plan = plan_sweep(_manifest_with(load_manifests(), check["scene"], method), check["profile"],
                      scenes=[check["scene"]], methods=[method], seeds=int(check["seeds"]),
                      root_seed=0, overrides=overrides)
    run_sweep(plan, store, jobs=1, progress=False)
    rows = [store.get(j.key) for j in plan.jobs]
    failed = [r for r in rows if r is None or r["status"] != "ok"]
    if failed:
        raise RuntimeError(f"{check['where']}: {method} jobs failed: "
                           f"{[r and r.get('error') for r in failed]}")
    ref, ref_var = store.load_reference(plan.jobs[0].ref_key)
    images = np.stack([store.load_image(r["key"]) for r in rows]).astype(np.float64)
    job = plan.jobs[0]
    return Renders(images=images, ref=np.asarray(ref, np.float64),
                   ref_var=None if ref_var is None else np.asarray(ref_var, np.float64),
                   smape=[float(r["metrics"]["smape"]) for r in rows],
                   method_version=str(job.method_version), package_hash=str(job.package_hash),
                   biased=bool(job.biased))


# ----- Names and provenance -----
def name_errors(check: dict, registered: dict, scenes) -> list[str]:
    """Why a check names something that does not exist (unknown method or scene)."""
    names = [check[k] for k in ("method", "better", "worse") if k in check]
    out = [f"{check['where']}: method {m!r} is not registered; valid: {sorted(registered)}"
           for m in names if m not in registered]
    if check["scene"] not in scenes:
        out.append(f"{check['where']}: scene {check['scene']!r} is not in any scenes/*.toml "
                   f"manifest")
    return out


def provenance_errors(check: dict, versions: dict, biased: dict) -> list[str]:
    """Why a check's recorded measurement cannot stand for the current code: the method's
    version changed since it was measured, the measured value fails its own threshold, or a
    biased method carries a bias check (or an unlabelled SMAPE check)."""
    w = check["where"]
    out = []
    version = ",".join(versions[m] for m in (check.get("method"), check.get("better"),
                                              check.get("worse")) if m)
    if str(check["method_version"]) != version:
        out.append(f"{w}: measured with method version {check['method_version']!r}, the method "
                   f"is now version {version!r}: re-measure (cmis-bench thresholds --update)")
    kind = check["kind"]
    if kind == "smape" and not check["max"] > check["measured"]:
        out.append(f"{w}: max {check['max']} <= measured {check['measured']}")
    if kind == "ordering" and not (check["measured"][0]
                                   < check.get("factor", 1.0) * check["measured"][1]):
        out.append(f"{w}: measured {check['measured']} already breaks the ordering")
    if kind == "bias":
        if biased[check["method"]]:
            out.append(f"{w}: {check['method']} is a biased method: it has no bias check against "
                       f"the reference (benchmarks/bias_path_reuse.py measures its bias)")
        for key in ("measured", "measured_block"):
            if not check[key] > check["alpha"]:
                out.append(f"{w}: {key} p = {check[key]} <= alpha {check['alpha']}")
    if kind == "bias_bound":
        if not biased[check["method"]]:
            out.append(f"{w}: {check['method']} is unbiased: it gets a [[bias]] check, not a "
                       f"bias bound")
        reach = max(abs(b) + BOUND_SE * s for b, s in zip(check["rel_bias"], check["rel_bias_se"]))
        if not reach <= check["max_abs_bias"]:
            out.append(f"{w}: measured bias {check['rel_bias']} (SE {check['rel_bias_se']}) "
                       f"exceeds the bound max_abs_bias = {check['max_abs_bias']}")
        if check["long_seeds"] < check["seeds"]:
            out.append(f"{w}: long_seeds {check['long_seeds']} < seeds {check['seeds']}: the "
                       f"bias is measured on a longer run than the check")
        if not check["measured"] > check["alpha"]:
            out.append(f"{w}: measured p = {check['measured']} <= alpha {check['alpha']}")
    if kind == "smape" and biased[check["method"]] and check.get("noise_only") is not True:
        out.append(f"{w}: SMAPE check of the biased method {check['method']} must be labelled "
                   f"noise_only = true")
    return out


# ----- Writing -----
def _git_commit() -> str:
    try:
        out = subprocess.run(["git", "rev-parse", "--short=10", "HEAD"], cwd=REPO,
                             capture_output=True, text=True, timeout=10)
        dirty = subprocess.run(["git", "status", "--porcelain", "--", "transport", "estimators",
                                "baselines", "harness"], cwd=REPO, capture_output=True,
                               text=True, timeout=10).stdout.strip()
        return out.stdout.strip() + ("+dirty" if dirty else "")
    except (OSError, subprocess.SubprocessError):
        return "unknown"


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(v)
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{ " + ", ".join(f"{k} = {_toml_value(x)}" for k, x in v.items()) + " }"
    raise TypeError(f"cannot write {v!r} to TOML")


def _sig(x: float, digits: int = 4) -> float:
    return float(f"{x:.{digits}g}")


def _header(path: Path) -> list[str]:
    lines = []
    for line in path.read_text().splitlines():
        if not line.startswith("#"):
            break
        lines.append(line)
    return lines


def _measure_bias_bound(c: dict, old: dict, r: Renders, renders) -> dict:
    """A bias bound's long run (``long_seeds`` seeds, default 4 × ``seeds``) and the check's
    p-value against it; ``max_abs_bias`` is kept, or for a new check the long run's reach
    (|bias| + BOUND_SE standard errors) × 1.5, rounded up to 0.5 %."""
    long_seeds = int(old.get("long_seeds", 4 * int(c["seeds"])))
    long = renders({**c, "seeds": long_seeds}, c["method"])
    res = check_ttest(c, long.images, long.ref, long.ref_var)
    rel_bias = [_sig(float(b)) for b in res.rel_bias]
    rel_se = [_sig(float(s)) for s in res.rel_se]
    reach = max(abs(b) + BOUND_SE * s for b, s in zip(rel_bias, rel_se))
    bound = old.get("max_abs_bias", math.ceil(1.5 * reach * 200) / 200)
    p = bias_bound_test({**c, "rel_bias": rel_bias, "rel_bias_se": rel_se}, r.images, r.ref,
                        r.ref_var).p_mean
    return {"rel_bias": rel_bias, "rel_bias_se": rel_se, "long_seeds": long_seeds,
            "max_abs_bias": bound, "measured": _sig(p)}


def update_file(path: Path, store, *, log=print) -> list[dict]:
    """Re-measure every check of one thresholds file and rewrite it with fresh provenance.

    SMAPE maxima keep the file's margin (``max / measured`` of the old entry, else 1.25); bias
    checks record the family p-values of the current code; orderings their two SMAPEs. Returns
    the new checks (as written)."""
    checks = parse_file(path, require_provenance=False)
    with open(path, "rb") as f:
        raw = tomllib.load(f)
    settings = raw.get("settings", {})
    date = datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d")
    commit = _git_commit()
    memo: dict = {}

    def renders(c, method):
        key = (c["scene"], method, c["budget"], c["seeds"], str(c.get("resolution")),
               c.get("reference_spp"), c["profile"])
        if key not in memo:
            memo[key] = render_check(c, method, store)
        return memo[key]

    out_tables: dict[str, list[dict]] = {k: [] for k in KINDS}
    for c, old in zip(checks, [t for k in KINDS for t in raw.get(k, [])]):
        entry = {k: v for k, v in old.items() if k not in _PROVENANCE | {
            "measured", "measured_block", "rel_bias", "rel_bias_se"}}
        how = (f"{c['seeds']} seeds, {c['budget'][1]:g} "
               f"{'spp' if c['budget'][0] == 'samples' else 's'}, resolution "
               f"{c.get('resolution', 'of the profile')}, reference "
               f"{c.get('reference_spp', 'of the profile')} spp")
        if c["kind"] == "ordering":
            rb, rw = renders(c, c["better"]), renders(c, c["worse"])
            entry["measured"] = [_sig(np.mean(rb.smape)), _sig(np.mean(rw.smape))]
            entry["method_version"] = f"{rb.method_version},{rw.method_version}"
            entry["package_hash"] = rb.package_hash
            ratio = entry["measured"][0] / entry["measured"][1]
            entry["source"] = f"thresholds --update: {how}; ratio {ratio:.3f}"
        else:
            r = renders(c, c["method"])
            entry["method_version"], entry["package_hash"] = r.method_version, r.package_hash
            if c["kind"] == "smape":
                measured = float(np.mean(r.smape))
                margin = (old["max"] / old["measured"] if "max" in old and old.get("measured")
                          else 1.25)
                entry["measured"] = _sig(measured, 6)
                entry["max"] = _sig(measured * margin)
                if r.biased:
                    entry["noise_only"] = True
                entry["source"] = (f"thresholds --update: {how}; mean SMAPE {measured:.4f} "
                                   f"(std {np.std(r.smape, ddof=1):.4f}) x {margin:.3f}")
            elif c["kind"] == "bias_bound":
                entry.update(_measure_bias_bound(c, old, r, renders))
                entry["source"] = (f"thresholds --update: {how}; long run of "
                                   f"{entry['long_seeds']} seeds: rel. bias "
                                   f"{np.round(100 * np.array(entry['rel_bias']), 2).tolist()} % "
                                   f"(SE {np.round(100 * np.array(entry['rel_bias_se']), 2).tolist()}"
                                   f" %)")
            else:
                res = check_ttest(c, r.images, r.ref, r.ref_var)
                entry["measured"] = _sig(res.p_mean)
                entry["measured_block"] = _sig(res.p_block)
                entry["source"] = (f"thresholds --update: {how}; rel. bias "
                                   f"{np.round(100 * res.rel_bias, 2).tolist()} % (SE "
                                   f"{np.round(100 * res.rel_se, 2).tolist()} %)")
        entry["commit"], entry["date"] = commit, date
        out_tables[c["kind"]].append(entry)
        log(f"{c['where']}: {entry['source']}")
    lines = _header(path) + ["", "[settings]"]
    lines += [f"{k} = {_toml_value(v)}" for k, v in settings.items()]
    order = ["scene", "method", "better", "worse", "budget", "factor", "max", "max_abs_bias",
             "rel_bias", "rel_bias_se", "long_seeds", "measured", "measured_block", "noise_only",
             "method_version", "package_hash", "commit", "date", "source"]
    for kind in KINDS:
        for e in out_tables[kind]:
            lines += ["", f"[[{kind}]]"]
            keys = [k for k in order if k in e] + [k for k in e if k not in order]
            lines += [f"{k} = {_toml_value(e[k])}" for k in keys]
    path.write_text("\n".join(lines) + "\n")
    parse_file(path)  # what was written reads back
    return [e for t in out_tables.values() for e in t]
