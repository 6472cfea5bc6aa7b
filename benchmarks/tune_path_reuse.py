"""Matched parameter search of the path-reuse methods on calibration seeds (writes the tuned TOML).

Path space filtering's ``(r_0 = radius_px, α = radius_alpha, normal_threshold)`` and each SMIS
reuse variant's ``(K = max_neighbours, radius_px)`` are searched on a small grid per path-reuse
scene, so that neither side is tuned while the other is not. Every configuration is scored by the
SMAPE (luminance) of its image against the scene's Mitsuba reference of the quick profile, at the
quick profile's resolution, on **calibration seeds** that no reported run uses: seed ``i`` is
``harness.runner.job_seed(CALIBRATION_ROOT, scene, "calibration", i)``, and the reported runs use
the profile's ``root_seed`` (0), which must differ.

Objective: the geometric mean over the seeds and two budgets of SMAPE: equal samples at the
profile's largest sample budget, and **equal time** at ``--seconds`` (default: the profile's
largest time budget; the two budgets that ``results/README.md`` summarises). Equal time uses the measured cost: all configurations share each pass's
pass-1 records (a render of pass ``k`` with a seed draws the same records whatever its pass 2,
``transport.progressive.pass_seed``), each configuration's pass 2 is timed, and a configuration
gets the passes that a real render would run in that time (passes until its pass-1 plus pass-2
seconds reach the budget). So the search costs one pass-1 stream plus every configuration's
pass 2. Timings come from this machine under its load at the time of the run.

Usage (from the repository root)::

    .venv/bin/python -m benchmarks.tune_path_reuse [--scenes pr_cbox ...] [--seeds 2]
        [--methods psf smis_exact_groups ...] [--grid max_neighbours=8,16,32 psf.radius_px=3,6]
        [--merge] [--out scenes/path_reuse/tuned.toml]

``--grid`` narrows a grid (CPU is scarce); ``--merge`` adds this run's scenes to ``--out`` and keeps
its other scenes' tables (a narrowed grid is recorded in each table's score). Scenes without a
manifest entry (``UNLISTED``: ``pr_materials``) use the quick profile's settings of the others.

The output TOML (read by the manifest: each path-reuse entry's ``tuned`` key) holds the chosen
options per scene and method, their objective next to the untuned defaults', and the
calibration settings; the report prints them with every path-reuse table.
"""
from __future__ import annotations

import argparse
import itertools
import sys
import time
from collections import defaultdict
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
CALIBRATION_ROOT = 0xCA11B  # root seed of the calibration seeds (the reported runs use profiles.toml's)

PSF_GRID = {"radius_px": [1.5, 3.0, 6.0, 10.0, 16.0], "radius_alpha": [0.1, 0.25, 0.5],
            "normal_threshold": [0.95, 0.99, 0.999]}
SMIS_GRID = {"max_neighbours": [8, 16, 32, 64], "radius_px": [4.0, 6.0, 10.0, 16.0]}
TUNED = {"psf": PSF_GRID, "smis_practical": SMIS_GRID, "smis_exact": SMIS_GRID,
         "smis_practical_groups": SMIS_GRID, "smis_exact_groups": SMIS_GRID}
DEFAULT_METHODS = ("psf", "smis_practical", "smis_exact", "smis_exact_groups")   # the manifests' tuned methods
# Scenes without a manifest entry: the quick profile's settings of the path-reuse entries.
UNLISTED = {"pr_materials": dict(file="path_reuse/pr_materials.xml", resolution=(48, 48), reference_spp=2048,
                                 samples=8, seconds=2.0)}


def parse_grid(items, methods):
    """``{method: grid}`` for ``methods``: ``TUNED``'s grids with ``[method.]param=v1,v2,...``
    overrides (a reduced grid; without ``method.`` it applies to every method with that parameter)."""
    grids = {m: dict(TUNED[m]) for m in methods}
    for item in items or ():
        key, eq, vals = item.partition("=")
        meth, dot, param = key.rpartition(".")
        targets = [meth] if dot else [m for m in methods if param in grids[m]]
        if not eq or not targets or any(m not in grids or param not in grids[m] for m in targets):
            raise ValueError(f"--grid {item!r}: expected [method.]param=v1,v2 with a method of {list(methods)} "
                             f"and one of its parameters")
        kind = type(TUNED[targets[0]][param][0])
        for m in targets:
            grids[m][param] = [kind(v) for v in vals.split(",")]
    return grids


def configs(methods, grids=None):
    """``[(method, options)]`` over each method's grid (``grids``: ``parse_grid``'s, default ``TUNED``)."""
    out = []
    for m in methods:
        grid = (grids or TUNED)[m]
        for values in itertools.product(*grid.values()):
            out.append((m, dict(zip(grid, values))))
    return out


def run_seed(scene, ref, cfgs, seed, *, samples, seconds):
    """SMAPE of every configuration at ``samples`` passes and at ``seconds`` (measured cost) for
    one seed: ``(smape_samples (C,), smape_time (C,), passes_time (C,), t2 per pass (C,), t1)``."""
    from harness.metrics import smape
    from harness.registry import get_method
    from transport.path_reuse.pass1 import trace_reuse_pass
    from transport.progressive import PassTimer, pass_seed
    ms = [get_method(m).make(**o) for m, o in cfgs]
    states = [m.prepare(scene, seed, PassTimer()) for m in ms]
    C = len(ms)
    shape = (scene.camera.height, scene.camera.width, 3)
    acc_s, acc_t = np.zeros((C,) + shape), np.zeros((C,) + shape)
    n_t, spent, t2_sum = np.zeros(C, int), np.zeros(C), np.zeros(C)
    t1_sum, k = 0.0, 0
    e_samples = np.full(C, np.nan)
    while k < samples or np.any(spent < seconds):
        s_trace, s_gather = pass_seed(seed, k).spawn(2)
        t0 = time.perf_counter()
        rec, _ = trace_reuse_pass(scene, s_trace)
        t1 = time.perf_counter() - t0
        t1_sum += t1
        for c, (m, st) in enumerate(zip(ms, states)):
            if k >= samples and spent[c] >= seconds:
                continue
            t0 = time.perf_counter()
            img = m.image_from_records(scene, st, rec, k, np.random.default_rng(s_gather), defaultdict(float),
                                       PassTimer())
            t2 = time.perf_counter() - t0
            if k < samples:
                acc_s[c] += img
            if spent[c] < seconds:
                acc_t[c] += img
                n_t[c] += 1
                spent[c] += t1 + t2
                t2_sum[c] += t2
        k += 1
        if k == samples:
            e_samples = np.array([smape(ref, acc_s[c] / samples) for c in range(C)])
    e_time = np.array([smape(ref, acc_t[c] / n_t[c]) if n_t[c] else np.nan for c in range(C)])
    return e_samples, e_time, n_t, t2_sum / np.maximum(n_t, 1), t1_sum / k


def _scene_and_reference(name):
    """``(scene, reference image, samples, seconds)``: the quick profile of the manifest entry, or
    ``UNLISTED``'s settings."""
    from harness.runner import default_get_reference, default_load_scene
    if name in UNLISTED:
        from harness.references import render_reference
        from transport.scene import load_scene
        u = UNLISTED[name]
        params = {"width": u["resolution"][0], "height": u["resolution"][1]}
        xml = ROOT / "scenes" / u["file"]
        ref = render_reference(xml, spp=u["reference_spp"], passes=16, params=params).image.astype(np.float64)
        return load_scene(xml, params={k: str(v) for k, v in params.items()}), ref, u["samples"], u["seconds"]
    from harness.manifest import load_manifests
    entry = load_manifests(ROOT / "scenes", tuned=False).scene(name)
    prof = entry.profile("quick")
    params = entry.scene_params(prof)
    ref, _, _ = default_get_reference(entry, prof, params)
    return default_load_scene(str(entry.file), params), ref, int(max(prof.samples)), float(max(prof.seconds))


def tune_scene(name, *, seeds, seconds, methods, log, grids=None):
    """Scores of every configuration on one scene: ``(cfgs, objective (C,), details)``."""
    from harness.runner import job_seed
    scene, ref, samples, seconds_quick = _scene_and_reference(name)
    seconds = seconds_quick if seconds is None else float(seconds)
    cfgs = configs(methods, grids)
    # Warm-up (compiled kernels, Embree scene): one pass of each configuration, not timed.
    run_seed(scene, ref, cfgs, 12345, samples=1, seconds=0.0)
    logs = []
    seed_list = [job_seed(CALIBRATION_ROOT, name, "calibration", i)[0] for i in range(seeds)]
    for i, seed in enumerate(seed_list):
        t0 = time.perf_counter()
        es, et, nt, t2, t1 = run_seed(scene, ref, cfgs, seed, samples=samples, seconds=seconds)
        logs.append((es, et, nt, t2, t1))
        log(f"{name}: seed {i} done in {time.perf_counter() - t0:.0f} s (pass 1 {1e3 * t1:.1f} ms)")
    es = np.array([l[0] for l in logs])
    et = np.array([l[1] for l in logs])
    objective = np.exp(0.5 * (np.log(es).mean(0) + np.log(et).mean(0)))
    details = {"smape_samples": es.mean(0), "smape_time": et.mean(0),
               "passes_time": np.array([l[2] for l in logs]).mean(0),
               "ms_pass2": 1e3 * np.array([l[3] for l in logs]).mean(0),
               "ms_pass1": 1e3 * float(np.mean([l[4] for l in logs])),
               "samples": samples, "seconds": seconds, "seed_list": seed_list,
               "resolution": [scene.camera.width, scene.camera.height]}
    return cfgs, objective, details


def _toml_value(v):
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    if isinstance(v, (float, np.floating)):
        return repr(float(v))
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return _inline(v)
    raise TypeError(type(v))


def _inline(d):
    return "{ " + ", ".join(f"{k} = {_toml_value(v)}" for k, v in d.items()) + " }"


def write_toml(path, results, *, seeds, methods, argv, grids=None, keep=None):
    """The tuned options (one table per scene and method) and the calibration settings.
    ``keep``: the parsed file this run adds to (``--merge``): its other scenes' tables stay as they
    were, and this run's command is listed under ``merged``."""
    from harness.registry import get_method
    grids = grids or {m: TUNED[m] for m in methods}
    command = ("python -m benchmarks.tune_path_reuse " + " ".join(argv)).strip()
    cal = dict(keep["calibration"]) if keep else {}
    header_grid = cal.get("grid") or {m: TUNED[m] for m in methods}
    merged = list(cal.get("merged", [])) + [command] if keep else None
    lines = ["# Path-reuse parameters chosen by benchmarks/tune_path_reuse.py on calibration seeds: do not edit",
             "# by hand (rerun the script). Read by scenes/path_reuse.toml (each entry's 'tuned' key).", "",
             "[calibration]",
             f"root_seed = {CALIBRATION_ROOT}",
             f"seeds = {seeds}",
             'seed_rule = "harness.runner.job_seed(root_seed, scene, \\"calibration\\", i), i < seeds"',
             'objective = "geometric mean of SMAPE (luminance, vs the quick profile\'s Mitsuba reference) over '
             'the seeds at the largest equal-sample budget and at one equal-time budget (shared pass-1 records, '
             'measured per-pass cost)"',
             f"command = {_toml_value(cal.get('command', command))}",
             "grid = { " + ", ".join(f"{m} = {_inline(g)}" for m, g in header_grid.items()) + " }"]
    if merged:
        lines.append(f"merged = {_toml_value(merged)}   # later runs, each adding the scenes it names")
    lines.append("")
    for name, tables in (keep or {}).get("scene", {}).items():
        if name in results:
            continue
        for m, opts in tables.items():
            lines += [f"[scene.{name}.{m}]"] + [f"{k} = {_toml_value(v)}" for k, v in opts.items()] + [""]
    for name, (cfgs, obj, det) in results.items():
        for m in methods:
            idx = [c for c, (mm, _) in enumerate(cfgs) if mm == m]
            best = min(idx, key=lambda c: obj[c])
            defaults = get_method(m).make()
            dflt = [c for c in idx if all(getattr(defaults, k) == v for k, v in cfgs[c][1].items())]
            score = {"objective": round(float(obj[best]), 5),
                     "smape_samples": round(float(det["smape_samples"][best]), 5),
                     "smape_time": round(float(det["smape_time"][best]), 5),
                     "passes_time": round(float(det["passes_time"][best]), 1),
                     "ms_pass2": round(float(det["ms_pass2"][best]), 3),
                     "ms_pass1": round(float(det["ms_pass1"]), 3), "samples": det["samples"],
                     "seconds": det["seconds"]}
            if grids[m] != header_grid.get(m):
                score["grid"] = grids[m]
                score["resolution"] = det["resolution"]
            if dflt:
                score["default_objective"] = round(float(obj[dflt[0]]), 5)
            lines += [f"[scene.{name}.{m}]"] + [f"{k} = {_toml_value(v)}" for k, v in cfgs[best][1].items()]
            lines += [f"score = {_inline(score)}", ""]
    Path(path).write_text("\n".join(lines))


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenes", nargs="+", default=["pr_cbox", "pr_glossy", "pr_slats", "pr_detail"])
    ap.add_argument("--seeds", type=int, default=2, help="calibration seeds per scene")
    ap.add_argument("--seconds", type=float, default=None, help="equal-time budget (default: the quick "
                    "profile's largest)")
    ap.add_argument("--methods", nargs="+", default=list(DEFAULT_METHODS), choices=list(TUNED))
    ap.add_argument("--grid", nargs="+", default=None, metavar="[METHOD.]PARAM=V1,V2",
                    help="reduced grid, e.g. max_neighbours=8,16,32 radius_px=6,10 psf.radius_alpha=0.25")
    ap.add_argument("--merge", action="store_true", help="add the scenes of this run to --out (its other "
                    "scenes stay)")
    ap.add_argument("--out", default=str(ROOT / "scenes" / "path_reuse" / "tuned.toml"))
    a = ap.parse_args(argv)
    if a.seeds < 1:
        ap.error(f"--seeds must be >= 1, got {a.seeds}")
    try:
        grids = parse_grid(a.grid, a.methods)
    except ValueError as e:
        ap.error(str(e))
    keep = None
    if a.merge and Path(a.out).is_file():
        import tomllib
        keep = tomllib.loads(Path(a.out).read_text())
    from harness.manifest import load_manifests
    roots = {p.get("root_seed", 0) for p in load_manifests(ROOT / "scenes", tuned=False).profile_defaults.values()}
    if CALIBRATION_ROOT in roots:
        ap.error(f"the calibration root seed {CALIBRATION_ROOT} is a reported profile's root_seed")
    results = {}
    t0 = time.perf_counter()
    for name in a.scenes:
        results[name] = tune_scene(name, seeds=a.seeds, seconds=a.seconds, methods=a.methods,
                                   log=lambda s: print(s, flush=True), grids=grids)
        cfgs, obj, det = results[name]
        for m in a.methods:
            idx = [c for c, (mm, _) in enumerate(cfgs) if mm == m]
            best = min(idx, key=lambda c: obj[c])
            print(f"  {m:18s} best {cfgs[best][1]}  objective {obj[best]:.4f} "
                  f"(samples {det['smape_samples'][best]:.4f}, time {det['smape_time'][best]:.4f}, "
                  f"{det['passes_time'][best]:.0f} passes)", flush=True)
    write_toml(a.out, results, seeds=a.seeds, methods=a.methods, argv=argv, grids=grids, keep=keep)
    print(f"wrote {a.out} in {time.perf_counter() - t0:.0f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
