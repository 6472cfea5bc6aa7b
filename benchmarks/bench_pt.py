"""Benchmark: our path tracer against Mitsuba ``llvm_ad_rgb`` on the same scene (issue 3).

Measured in one run, on one machine, as ratios: samples per second of each renderer (same scene,
resolution, max depth and number of cores), the share of our time spent inside Embree, and the peak
memory of a 512×512 render (bounded wavefront blocks).

    .venv/bin/python benchmarks/bench_pt.py [--scene scenes/pt/cbox_diffuse.xml] [--res 256] [--spp 32]

The Embree share is measured where the blocks run (per block, in each forked worker or thread, returned
in ``PathStats``): ``embree_seconds`` (wall time inside embreex calls) over ``block_seconds`` (wall
time of the blocks). It is also reported against the whole render (``embree_seconds / (workers ·
wall)``), which includes the scheduling gaps between blocks. CPU time is the blocks' thread CPU time;
on a loaded machine wall time exceeds it.

Measured 2026-12-14 on the 2-core VM (Xeon, 2.6 GHz), shared with two other jobs (load average
1.3–2.7 during the runs, so absolute rates vary by ±30 % from run to run; each ratio comes from one
run), Cornell box 256², depth 8, 32 spp, 2 workers / 2 Dr.Jit threads:

    run  ours threads  ours processes  Mitsuba   ratio thr/proc  Embree share (block time) thr/proc
    1    0.563 M/s     0.744 M/s       2.167 M/s  0.26 / 0.34     45 % / 58 %   (51 % of workers x wall)
    2    0.870         0.763           1.816      0.48 / 0.42     52 % / 56 %   (47 %)
    3    0.931         0.804           2.605      0.36 / 0.31     49 % / 48 %   (43 %)
    512x512 @ 4 spp: peak numpy allocations 44 MiB, process max RSS 336 MiB.

Single process (CMIS_WORKERS=1, blocks of 16384 paths, machine momentarily free, CPU/wall = 1.0):
0.87–0.90 M paths/s, Embree 55 % of wall time. perf profile of that loop: Embree 47 % (+2.5 % in
the embreex wrapper), compiled kernels 31 % (k_scatter 26 %: NEE ≈ 55 ns and diffuse BSDF sampling
≈ 30 ns per lane), libm sincos 4.4 %, numpy's PCG64 uniforms 5.3 %, Python 5 %, other numpy 2.7 %.
Before the kernels (numpy per-bounce work): 0.19 M paths/s per process, Embree 12–19 %, ratio 0.088.
The 60 % Embree target is not reached: the remaining per-lane work (≈ 100 ns per scattering lane,
exact Mitsuba/numpy arithmetic, division/sqrt latency bound) and the 7 uniforms per bounce cost
about as much as Embree's ≈ 150 ns per closest-hit ray.
"""
from __future__ import annotations

import argparse
import resource
import time
import tracemalloc
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def bench_ours(scene_path, res, spp, workers, mode):
    from transport.integrator import PathStats, render_pt_pass
    from transport.parallel import shutdown
    from transport.scene import load_scene

    scene = load_scene(scene_path, params={"width": res, "height": res})
    render_pt_pass(scene, np.random.SeedSequence(0), 1, workers=workers, mode=mode)  # warm-up: BVH, kernels
    stats = PathStats()
    per_pass = min(spp, 4)
    t0, c0 = time.perf_counter(), time.process_time()
    for k in range(spp // per_pass):
        _, st = render_pt_pass(scene, np.random.SeedSequence([1, k]), per_pass, workers=workers, mode=mode)
        stats.add(st)
    wall = time.perf_counter() - t0
    shutdown()
    return {"samples_per_s": res * res * (spp // per_pass) * per_pass / wall, "wall": wall, "stats": stats,
            "workers": workers, "parent_cpu": time.process_time() - c0}


def bench_mitsuba(scene_path, res, spp, threads):
    import drjit as dr
    import mitsuba as mi

    mi.set_variant("llvm_ad_rgb")
    dr.set_thread_count(threads)
    scene = mi.load_file(str(scene_path), width=res, height=res)
    img = mi.render(scene, spp=4, seed=0)
    dr.eval(img)
    dr.sync_thread()
    t0, c0 = time.perf_counter(), time.process_time()
    img = mi.render(scene, spp=spp, seed=1)
    dr.eval(img)
    dr.sync_thread()
    wall = time.perf_counter() - t0
    return res * res * spp / wall, time.process_time() - c0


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
    ap.add_argument("--spp", type=int, default=32)
    ap.add_argument("--threads", type=int, default=2, help="cores: our workers and Mitsuba's threads")
    ap.add_argument("--skip-memory", action="store_true")
    args = ap.parse_args(argv)

    print(f"scene {Path(args.scene).name}  {args.res}x{args.res}  {args.spp} spp  {args.threads} cores")
    results = {}
    for mode in ("threads", "processes"):
        r = bench_ours(args.scene, args.res, args.spp, args.threads, mode)
        results[mode] = r["samples_per_s"]
        st = r["stats"]
        print(f"ours ({mode:9s}) {r['samples_per_s'] / 1e6:8.3f} Msamples/s  wall {r['wall']:.2f} s, "
              f"block CPU {st.cpu_seconds:.2f} s, {st.rays / r['wall'] / 1e6:.2f} Mrays/s; "
              f"Embree share: {st.embree_seconds / st.block_seconds:.0%} of block time, "
              f"{st.embree_seconds / (r['workers'] * r['wall']):.0%} of workers x wall")
    theirs, their_cpu = bench_mitsuba(args.scene, args.res, args.spp, args.threads)
    print(f"mitsuba              {theirs / 1e6:8.3f} Msamples/s   (llvm_ad_rgb, CPU {their_cpu:.2f} s)")
    for mode, ours in results.items():
        print(f"ratio ours ({mode}) / mitsuba = {ours / theirs:.3f}  (target >= 1/6 = 0.167)")
    if not args.skip_memory:
        peak = peak_memory_512(args.scene, 4)
        rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
        print(f"512x512 @ 4 spp: peak numpy allocations {peak / 2**20:.0f} MiB; process max RSS {rss:.0f} MiB "
              f"(limit 4096 MiB)")


if __name__ == "__main__":
    main()
