"""Benchmark: our path tracer against Mitsuba (``llvm_ad_rgb`` where LLVM works) on the same scene.

Measured in one run, on one machine, as ratios: samples per second of each renderer (same scene,
resolution, max depth and number of cores), the share of our time spent inside Embree, and the peak
memory of a 512×512 render (bounded wavefront blocks).

    .venv/bin/python benchmarks/bench_pt.py [--scene scenes/pt/cbox_diffuse.xml] [--res 256] [--spp 32]

The Embree share is measured where the blocks run (per block, in each forked worker or thread, returned
in ``PathStats``): ``embree_seconds`` (wall time inside embreex calls) over ``block_seconds`` (wall
time of the blocks). It is also reported against the whole render (``embree_seconds / (workers ·
wall)``), which includes the scheduling gaps between blocks. CPU time is the blocks' thread CPU time;
on a loaded machine wall time exceeds it.

``--per-pass N`` renders N samples per ``render_pt_pass`` call (default: all of them in one call, as
Mitsuba's single ``mi.render``).

Measured 2026-12-15, latest (idle 2-core VM; the VM's speed drifts by up to 30 % between runs, so
each ratio comes from one run). Two changes since the runs below:

* the concentric map's sin/cos are inlined Taylor polynomials on ``|φ| <= π/4``
  (``sampling_kernels.sincos_quarter``, within 2 ulp of libm; glibc's ``__sincos_fma`` call had been 15 %
  of ``k_bounce``). Old and new kernel file alternated, 4 pairs (threads, 4 spp per pass): Embree
  55–59 % → 60–62 % of block time, 1.24–1.64 → 1.58–1.70 M samples/s;
* a block's camera rays and their path state are written straight into the path loop's workspace
  by one kernel (``k_camera_paths``, pixels stepped along without integer division; bit-identical
  to ``k_camera_rays`` + ``trace_paths``): one thread's block time went from Embree 58 % / bounce
  kernel 35.5 % / camera 2 % / Python and copies 3.2 % to 64–65 % / 31 % / 2.1 % / 1.1 %.

Five runs at the default (all 32 spp in one ``render_pt_pass`` call, as Mitsuba's one
``mi.render``): ours 1.59–1.94 M samples/s with threads (the path tracer's default now), 1.40–1.82
with forked workers, against Mitsuba 2.97–3.93: **ratio 0.42–0.61** (threads), 0.38–0.49
(processes). **Embree 61–64 % of block time and 60–62 % of workers × wall** (threads); about 20
more runs later the same day (A/B pairs of this code and of it without the ``roulette1`` /
``camera_ray1`` helpers, indistinguishable) in a slower phase of the VM read 59–64 % and 57–63 %,
medians 61 % and 60 %: the kernels slow down more than Embree when the VM does. Processes
60–65 % / 55–59 % (their results are pickled back between blocks). With ``--per-pass 4``: 60 % /
57 % in a slow moment of the VM. Reciprocals in the area-emitter sample (one division for the
three direction components, one for the three weights) were A/B'd and gained nothing.
512×512 @ 4 spp: 42 MiB numpy peak, 317–330 MiB max RSS.

Measured 2026-12-14 (issue 3 follow-up: kernels draw their own uniforms, one fused bounce kernel,
Mitsuba-style shadow rays) on the 2-core VM (Xeon), shared with two other helpers (load average
1.9–2.2 during the runs, so absolute rates vary by ±40 % from run to run; each ratio comes from one
run), Cornell box 256², depth 8, 32 spp, 2 workers / 2 Dr.Jit threads:

    run  ours threads  ours processes  Mitsuba    ratio thr/proc  Embree share (block time) thr/proc
    1    0.929 M/s     0.839 M/s       2.217 M/s  0.42 / 0.38     55 % / 57 %   (53 % / 51 % of workers x wall)
    2    0.882         0.725           2.040      0.43 / 0.36     54 % / 58 %   (53 % / 53 %)
    3    1.591         1.431           3.717      0.43 / 0.39     59 % / 58 %   (57 % / 51 %)
    512x512 @ 4 spp: peak numpy allocations 36 MiB, process max RSS 318 MiB.
(Runs 1–2: the thread mode's block CPU time equals its wall time, i.e. the other jobs held about one
core.) Before these changes (same machine, 2026-12-14 morning): ratios 0.26–0.48, Embree 45–58 %.

Single process (CMIS_WORKERS=1, 16384-path blocks, CPU/wall 0.98–0.99, load 1.9–2.1): 0.64–0.73 M
paths/s, Embree 55–57 % of block time (59 % on a quieter moment, 0.91 M paths/s). Old (094d813) and
new code alternated, 32 spp each, load 2.0–2.4: old 0.61 / 0.87 / 0.86 M paths/s with Embree
52 / 55 / 55 %, new 0.94 / 0.57 / 0.96 M paths/s with Embree 60.4 / 56.6 / 60.2 %. Time per bounce
and lane, thread CPU time on captured bounces (tmp scripts, not in the repository): the fused
``k_bounce`` 96 ns per ray (NEE ≈ 45 ns per ray, i.e. ≈ 64 ns per NEE lane; diffuse BSDF sampling
≈ 29 ns; hit, emission and compaction ≈ 22 ns) against 128 ns for the former ``k_hits`` +
``k_scatter`` pair; the per-lane generator costs ≈ 1.5 ns per uniform (numpy's PCG64 uniforms were
5.3 % of the loop). Embree: ≈ 145 ns per closest-hit ray, ≈ 75 ns per shadow ray.
Tried and dropped (no gain): blocks of 4096 or 65536 paths (65536: 3–5 % slower, cache misses), a
separate NEE loop inside the kernel (8 % slower), reciprocals instead of the three divisions by
the same value (no change: the kernel is latency-bound, not division-throughput-bound), branchless
CDF search. The 60 % Embree target is still not reached: the remaining per-lane work is spread over
NEE (emitter sampling, two square roots and about ten divisions on one dependency chain), sincos of
the concentric map, and the compaction stores, with no single part above ≈ 5 ns left to remove
without changing the arithmetic.

Measured 2026-12-15 (issue 3, the 60 % Embree target; same 2-core VM, Sapphire-Rapids-class Xeon,
shared with the lead's jobs, load average 1.4-2.0). ``k_bounce`` alone, replayed on 32 captured
bounces of 4 Cornell-box blocks (16384 paths) in one process, each variant imported as its own package
copy and the calls alternated rep by rep (20-40 paired reps, median of the per-rep time ratios; all
variants bit-identical to the original on every output array): original 23.4-24.5 ms (median),
i.e. ~96 ns per ray. A sampling profile (perf, cpu-clock, instruction addresses mapped onto the
kernel's machine code) shows glibc's ``__sincos_fma`` (the concentric map's sin/cos, one call per
diffuse sample) at 15 % of the samples, emitter sampling in NEE (two square roots and six divisions on
one chain) at about 35 %, and ~720 hot instructions per ray, three quarters of them integer/memory
work of numba's array indexing (array metadata reloaded from the stack, negative-index wraparound,
row-stride multiplies). Removing sin/cos altogether (ablation, wrong results) saves 21 %: no
bit-identical change comes near the 25-30 % asked for. Ratios against the original (< 1: faster):

    branch-free selects (emitter cos test, power heuristic, NEE live store, RR, compaction)  1.03
    numba-level inline="always" on the 13 small helpers (LLVM had inlined all but spawn1)    1.02-1.07
    BSDF sampling before NEE (reordered, same operations)                                 0.97-1.06
    unsigned indices (no wraparound) in surface1, emitter sampling, BSDF rows, stores     0.97-1.02
      + wi's local frame computed once for NEE and BSDF sampling                          0.98
      + one-emitter shortcut of the emitter selection                                     0.99
      + 1-D views of the (n, 3) lane arrays (3·row + c)                                    1.10
    concentric map + sincos at the top of the lane (fewer live registers at the call)     1.06

None is outside the ±3 % the same comparison gives between equivalent builds, so none was kept. Full
pipeline, single-threaded (CMIS_WORKERS=1, 64 blocks, 128², original code): Embree share 55-61 %
depending on the load (59-61 % in quiet moments; k_bounce 0.37-0.58 s, closest hit 0.46-0.60 s,
occlusion 0.19-0.24 s, other 0.05-0.07 s: "other" is the camera kernel, 0.3 ms per block, and the
workspace set-up, 0.2 ms).
``bench_pt.py`` at load 1.5-1.7: ours 1.262 M samples/s (threads) / 1.227 (processes), Mitsuba 3.640,
ratios 0.347 / 0.337, Embree 56 % / 57 % of block time (54 % / 52 % of workers × wall); 512×512 @ 4 spp:
36 MiB numpy peak, 690 MiB max RSS. The remaining per-ray cost is the arithmetic itself (libm sincos,
the division/square-root chains) plus numba's indexing overhead; going further means changing the
arithmetic (not allowed: images must stay bit-identical) or leaving numba for hand-written code.
"""
from __future__ import annotations

import argparse
import resource
import time
import tracemalloc
from pathlib import Path

import numpy as np

from harness.references import mitsuba_variant

ROOT = Path(__file__).resolve().parents[1]


def bench_ours(scene_path, res, spp, workers, mode, per_pass):
    from transport.integrator import PathStats, render_pt_pass
    from transport.parallel import shutdown
    from transport.scene import load_scene

    scene = load_scene(scene_path, params={"width": res, "height": res})
    render_pt_pass(scene, np.random.SeedSequence(0), 1, workers=workers, mode=mode)  # warm-up: BVH, kernels
    stats = PathStats()
    per_pass = max(1, min(spp, per_pass))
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

    variant = mitsuba_variant("rgb")
    mi.set_variant(variant)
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
    ap.add_argument("--per-pass", type=int, default=None,
                    help="our samples per render_pt_pass call (default: all spp in one call, as Mitsuba's "
                         "one mi.render call; the progressive renderer's passes use fewer)")
    ap.add_argument("--skip-memory", action="store_true")
    args = ap.parse_args(argv)

    print(f"scene {Path(args.scene).name}  {args.res}x{args.res}  {args.spp} spp  {args.threads} cores")
    results = {}
    for mode in ("threads", "processes"):
        r = bench_ours(args.scene, args.res, args.spp, args.threads, mode, args.per_pass or args.spp)
        results[mode] = r["samples_per_s"]
        st = r["stats"]
        print(f"ours ({mode:9s}) {r['samples_per_s'] / 1e6:8.3f} Msamples/s  wall {r['wall']:.2f} s, "
              f"block CPU {st.cpu_seconds:.2f} s, {st.rays / r['wall'] / 1e6:.2f} Mrays/s; "
              f"Embree share: {st.embree_seconds / st.block_seconds:.0%} of block time, "
              f"{st.embree_seconds / (r['workers'] * r['wall']):.0%} of workers x wall")
    theirs, their_cpu = bench_mitsuba(args.scene, args.res, args.spp, args.threads)
    print(f"mitsuba              {theirs / 1e6:8.3f} Msamples/s   ({mitsuba_variant('rgb')}, CPU {their_cpu:.2f} s)")
    for mode, ours in results.items():
        print(f"ratio ours ({mode}) / mitsuba = {ours / theirs:.3f}  (target >= 1/6 = 0.167)")
    if not args.skip_memory:
        peak = peak_memory_512(args.scene, 4)
        rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
        print(f"512x512 @ 4 spp: peak numpy allocations {peak / 2**20:.0f} MiB; process max RSS {rss:.0f} MiB "
              f"(limit 4096 MiB)")


if __name__ == "__main__":
    main()
