"""Fingerprints of every registered method's image on every manifest scene, to prove that a
refactor changes no image: run it before and after, then compare.

    python -m benchmarks.image_fingerprints --out before.json
    python -m benchmarks.image_fingerprints --out after.json --compare before.json

Each (scene, method) pair the quick profile plans renders ``--passes`` passes at its planned
seed, at the scene's quick resolution, and records the SHA-256 of the float64 image bytes. The
comparison lists every pair whose bytes differ (with the largest relative pixel difference), and
every pair present on one side only; it exits non-zero when any differs.
"""
from __future__ import annotations

import argparse
import hashlib
import json
import sys
import time
from pathlib import Path

import numpy as np


def fingerprints(applications=None, scenes=None, methods=None, passes: int = 2) -> dict:
    from harness.manifest import load_manifests
    from harness.runner import Deps, _cached_scene, plan_sweep
    from harness.registry import get_method
    from transport.result import Budget

    plan = plan_sweep(load_manifests(), "quick", scenes=scenes, methods=methods,
                      applications=applications)
    seen, out = set(), {}
    for job in plan.jobs:
        pair = f"{job.scene}/{job.method}"
        if pair in seen:
            continue
        seen.add(pair)
        t0 = time.perf_counter()
        scene = _cached_scene(Deps().load_scene, job.scene_file, job.params)
        renderer = get_method(job.method).make(**job.method_options)
        budget = Budget(samples=passes * max(1, int(renderer.samples_per_pass)))
        image = np.ascontiguousarray(renderer.render(scene, budget, seed=job.seed).image,
                                     dtype=np.float64)
        out[pair] = {"sha256": hashlib.sha256(image.tobytes()).hexdigest(),
                     "shape": list(image.shape), "mean": float(image.mean()),
                     "image": image.ravel().tolist() if image.size <= 64 * 64 * 3 else None}
        print(f"{pair:45s} {out[pair]['sha256'][:12]}  mean {out[pair]['mean']:.6g}  "
              f"{time.perf_counter() - t0:.1f} s", flush=True)
    return out


def compare(before: dict, after: dict) -> list[str]:
    problems = []
    for pair in sorted(set(before) | set(after)):
        a, b = before.get(pair), after.get(pair)
        if a is None or b is None:
            problems.append(f"{pair}: only in {'after' if a is None else 'before'}")
        elif a["sha256"] != b["sha256"]:
            detail = ""
            if a.get("image") and b.get("image"):
                x, y = np.asarray(a["image"]), np.asarray(b["image"])
                rel = np.abs(x - y) / np.maximum(np.abs(x), 1e-30)
                detail = f" (max relative pixel difference {rel.max():.3g})"
            problems.append(f"{pair}: image differs{detail}")
    return problems


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", required=True)
    ap.add_argument("--compare", help="an earlier --out file")
    ap.add_argument("--application", action="append")
    ap.add_argument("--scene", action="append")
    ap.add_argument("--method", action="append")
    ap.add_argument("--passes", type=int, default=2)
    args = ap.parse_args(argv)
    prints = fingerprints(args.application, args.scene, args.method, args.passes)
    Path(args.out).write_text(json.dumps(prints))
    if args.compare:
        before = json.loads(Path(args.compare).read_text())
        if args.application or args.scene or args.method:
            before = {k: v for k, v in before.items() if k in prints}
        problems = compare(before, prints)
        print("\n".join(problems) if problems else f"all {len(prints)} images bit-identical")
        return 1 if problems else 0
    return 0


if __name__ == "__main__":
    sys.exit(main())
