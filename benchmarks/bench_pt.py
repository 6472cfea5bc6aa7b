"""Benchmark: our path tracer against Mitsuba ``llvm_ad_rgb`` on the same scene (issue 3).

Measured in one run, on one machine, as ratios: samples per second of each renderer (same scene,
resolution, max depth and thread count), the share of our wall time spent inside Embree, and the peak
memory of a 512×512 render (bounded wavefront blocks).

    .venv/bin/python benchmarks/bench_pt.py [--scene scenes/pt/cbox_diffuse.xml] [--res 256] [--spp 16]
"""
from __future__ import annotations

import argparse
import resource
import time
import tracemalloc
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def bench_ours(scene_path, res, spp, threads, mode):
    import os
    from baselines.pt import PathTracer
    from transport import Budget
    from transport.scene import load_scene

    os.environ["CMIS_WORKERS"] = str(threads)
    os.environ["CMIS_PARALLEL"] = mode
    scene = load_scene(scene_path, params={"width": res, "height": res})
    PathTracer().render(scene, Budget(samples=1), seed=0)  # warm-up: BVH build, tables
    e0 = scene.tracer.embree_seconds
    t0 = time.perf_counter()
    r = PathTracer(samples_per_pass=min(spp, 4)).render(scene, Budget(samples=spp), seed=1)
    wall = time.perf_counter() - t0
    return res * res * spp / wall, (scene.tracer.embree_seconds - e0) / wall, r


def bench_mitsuba(scene_path, res, spp, threads):
    import drjit as dr
    import mitsuba as mi

    mi.set_variant("llvm_ad_rgb")
    dr.set_thread_count(threads)
    scene = mi.load_file(str(scene_path), width=res, height=res)
    img = mi.render(scene, spp=4, seed=0)
    dr.eval(img)
    dr.sync_thread()
    t0 = time.perf_counter()
    img = mi.render(scene, spp=spp, seed=1)
    dr.eval(img)
    dr.sync_thread()
    wall = time.perf_counter() - t0
    return res * res * spp / wall


def peak_memory_512(scene_path, spp):
    from baselines.pt import PathTracer
    from transport import Budget
    from transport.scene import load_scene

    scene = load_scene(scene_path, params={"width": 512, "height": 512})
    tracemalloc.start()
    PathTracer(samples_per_pass=spp).render(scene, Budget(samples=spp), seed=0)
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    return peak


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scene", default=str(ROOT / "scenes/pt/cbox_diffuse.xml"))
    ap.add_argument("--res", type=int, default=256)
    ap.add_argument("--spp", type=int, default=16)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--skip-memory", action="store_true")
    args = ap.parse_args(argv)

    print(f"scene {Path(args.scene).name}  {args.res}x{args.res}  {args.spp} spp  {args.threads} threads")
    results = {}
    for mode in ("threads", "processes"):
        ours, embree_share, r = bench_ours(args.scene, args.res, args.spp, args.threads, mode)
        results[mode] = ours
        share = f"Embree share of wall time {embree_share:.0%}, " if mode == "threads" else ""
        print(f"ours ({mode:9s}) {ours / 1e6:8.3f} Msamples/s   ({share}"
              f"{r.counters.get('rays', 0) / r.wall_time / 1e6:.2f} Mrays/s)")
    theirs = bench_mitsuba(args.scene, args.res, args.spp, args.threads)
    print(f"mitsuba              {theirs / 1e6:8.3f} Msamples/s   (llvm_ad_rgb)")
    for mode, ours in results.items():
        print(f"ratio ours ({mode}) / mitsuba = {ours / theirs:.3f}  (target >= 1/6 = 0.167)")
    if not args.skip_memory:
        peak = peak_memory_512(args.scene, 4)
        rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
        print(f"512x512 @ 4 spp: peak numpy allocations {peak / 2**20:.0f} MiB; process max RSS {rss:.0f} MiB "
              f"(limit 4096 MiB)")


if __name__ == "__main__":
    main()
