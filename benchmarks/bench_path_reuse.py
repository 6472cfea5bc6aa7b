"""Pass-2 cost of the path-reuse methods against pass 1 (the path-tracing pass), per scene.

Pass 1 traces one path per pixel (the records); pass 2 is each method's gather and combination
from the same records. Prints, per method and neighbour cap, the median wall and CPU seconds of
pass 2 over ``--reps`` passes, their ratio to pass 1, and per pixel the neighbours, SMIS pairs,
technique pdf evaluations and shadow rays; ``--json`` writes the same rows with the machine's
load, so numbers are never quoted without their conditions.
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import time
from collections import defaultdict
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def _cpu() -> float:
    """CPU seconds of this process and its live children (pass 1's forked block workers)."""
    import psutil
    me = psutil.Process()
    total = sum(me.cpu_times()[:2])
    for c in me.children(recursive=True):
        try:
            total += sum(c.cpu_times()[:2])
        except psutil.NoSuchProcess:  # pragma: no cover
            pass
    return total


def _pt_pass_seconds(scene, reps: int) -> tuple[float, float]:
    """Median wall and CPU seconds of the path tracer's one-sample-per-pixel pass (the ``pt``
    method's ``render_pass``), after one untimed warm-up pass."""
    from baselines.pt import render_pt_pass
    from transport.progressive import pass_seed
    render_pt_pass(scene, pass_seed(98, 0), spp=1)
    wall, cpu = [], []
    for k in range(reps):
        t0, u0 = time.perf_counter(), _cpu()
        render_pt_pass(scene, pass_seed(1, k), spp=1)
        wall.append(time.perf_counter() - t0)
        cpu.append(_cpu() - u0)
    return float(np.median(wall)), float(np.median(cpu))


def main(argv=None) -> int:
    from baselines.path_space_filtering import PathSpaceFiltering
    from estimators.path_reuse import SMISExact, SMISPractical
    from transport.path_reuse.pass1 import trace_reuse_pass
    from transport.progressive import PassTimer, pass_seed
    from transport.scene import load_scene

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scene", default="pr_cbox")
    ap.add_argument("--res", type=int, default=256)
    ap.add_argument("--reps", type=int, default=2)
    ap.add_argument("--caps", type=int, nargs="+", default=[16, 32])
    ap.add_argument("--json", type=Path, default=None)
    ap.add_argument("--methods", nargs="+", default=None, help="subset of the method keys (e.g. psf smis_exact)")
    a = ap.parse_args(argv)

    sc = load_scene(ROOT / "scenes" / "path_reuse" / f"{a.scene}.xml",
                    params={"width": str(a.res), "height": str(a.res)})
    methods = {("psf/all", 0): PathSpaceFiltering()}        # every in-ball neighbour (cap 0 = none)
    for cap in a.caps:
        methods[("psf", cap)] = PathSpaceFiltering(max_neighbours=cap)
        methods[("smis_practical", cap)] = SMISPractical(max_neighbours=cap)
        methods[("smis_exact", cap)] = SMISExact(max_neighbours=cap)
        methods[("smis_practical/groups", cap)] = SMISPractical(max_neighbours=cap, neighbourhood="groups")
        methods[("smis_exact/groups", cap)] = SMISExact(max_neighbours=cap, neighbourhood="groups")
        methods[("psf/groups", cap)] = PathSpaceFiltering(max_neighbours=cap, neighbourhood="groups")
    if a.methods:
        methods = {k: m for k, m in methods.items() if k[0] in a.methods}
    states = {k: m.prepare(sc, 0, PassTimer()) for k, m in methods.items()}
    t1, t2, c1, c2 = [], defaultdict(list), [], defaultdict(list)
    counters = defaultdict(lambda: defaultdict(float))
    # Warm-up (compiled kernels loaded from the cache, thread pool, tracer) on a pass 1 of its own.
    rec, _ = trace_reuse_pass(sc, pass_seed(99, 0).spawn(2)[0])
    for key, m in methods.items():
        m.image_from_records(sc, states[key], rec, 0, np.random.default_rng(0), defaultdict(float), PassTimer())
    pt_wall, pt_cpu = _pt_pass_seconds(sc, a.reps)
    for k in range(a.reps):
        s_trace, s_gather = pass_seed(0, k).spawn(2)
        t0, u0 = time.perf_counter(), _cpu()
        rec, _ = trace_reuse_pass(sc, s_trace)
        t1.append(time.perf_counter() - t0)
        c1.append(_cpu() - u0)
        for key, m in methods.items():
            t0, u0 = time.perf_counter(), _cpu()
            m.image_from_records(sc, states[key], rec, k, np.random.default_rng(s_gather), counters[key], PassTimer())
            t2[key].append(time.perf_counter() - t0)
            c2[key].append(_cpu() - u0)
    p1, u1 = float(np.median(t1)), float(np.median(c1))
    rows = []
    print(f"scene {a.scene} {a.res}x{a.res}, {a.reps} passes, load average {os.getloadavg()[0]:.1f}")
    print(f"pass 1 (trace): {p1:.3f} s wall, {u1:.3f} s CPU; a path-tracing pass (1 spp): {pt_wall:.3f} s wall, "
          f"{pt_cpu:.3f} s CPU")
    print(f"{'method':22s} {'cap':>4s} {'pass 2 [s]':>10s} {'CPU [s]':>8s} {'ratio':>6s} {'CPU ratio':>9s} "
          f"{'/PT pass':>8s} {'us/px':>6s} {'|S_i|':>6s} {'pairs/px':>9s} {'pdf/px':>7s} {'shadow/px':>9s}")
    npx = a.res * a.res * a.reps
    for key in methods:
        p2, u2 = float(np.median(t2[key])), float(np.median(c2[key]))
        c = counters[key]
        row = dict(method=key[0], cap=key[1], pass1_s=p1, pass2_s=p2, ratio=p2 / p1, pass1_cpu_s=u1,
                   pass2_cpu_s=u2, cpu_ratio=u2 / u1, pt_pass_s=pt_wall, pt_pass_cpu_s=pt_cpu,
                   ratio_to_pt_pass=p2 / pt_wall, pass2_us_per_px=1e6 * p2 / (a.res * a.res),
                   pairs_per_px=c.get("smis_pairs", 0) / npx, pdf_evals_per_px=c.get("smis_pdf_evals", 0) / npx,
                   shadow_rays_per_px=c.get("shadow_rays", 0) / npx, neighbours_per_px=c["neighbours"] / npx)
        rows.append(row)
        print(f"{key[0]:22s} {key[1]:4d} {p2:10.3f} {u2:8.3f} {p2 / p1:6.2f} {u2 / u1:9.2f} "
              f"{row['ratio_to_pt_pass']:8.2f} {row['pass2_us_per_px']:6.2f} "
              f"{row['neighbours_per_px']:6.1f} {row['pairs_per_px']:9.1f} "
              f"{row['pdf_evals_per_px']:7.1f} {row['shadow_rays_per_px']:9.1f}")
    if a.json is not None:
        a.json.parent.mkdir(parents=True, exist_ok=True)
        a.json.write_text(json.dumps(dict(scene=a.scene, res=a.res, reps=a.reps, machine=platform.node(),
                                          cpus=os.cpu_count(), load=os.getloadavg()[0], rows=rows,
                                          command=" ".join(["benchmarks/bench_path_reuse.py"] + list(argv or []))),
                                     indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
