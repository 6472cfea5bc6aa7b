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

The numbers go to ``--json`` (default ``results/benchmarks/bench_pt-<host>.json``) with the
machine, the commit and the date, not into prose: one machine's speed drifts between runs, so a
ratio is only meaningful within one run.
"""
from __future__ import annotations

import argparse
import datetime
import json
import platform
import resource
import subprocess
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
    ap.add_argument("--json", type=Path, default=None,
                    help="where to write the measurements (default: "
                         "results/benchmarks/bench_pt-<host>.json)")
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
    record = {"scene": Path(args.scene).name, "resolution": args.res, "spp": args.spp,
              "cores": args.threads, "samples_per_s": results, "mitsuba_samples_per_s": theirs,
              "mitsuba_variant": mitsuba_variant("rgb")}
    if not args.skip_memory:
        peak = peak_memory_512(args.scene, 4)
        rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
        print(f"512x512 @ 4 spp: peak numpy allocations {peak / 2**20:.0f} MiB; process max RSS {rss:.0f} MiB "
              f"(limit 4096 MiB)")
        record.update(peak_numpy_mib_512=peak / 2**20, max_rss_mib=rss)
    write_record(record, args.json)


def write_record(record: dict, path: Path | None) -> Path:
    """Write one run's measurements with its machine, commit and date (asv's results pattern)."""
    commit = subprocess.run(["git", "rev-parse", "--short=10", "HEAD"], cwd=ROOT,
                            capture_output=True, text=True).stdout.strip() or "unknown"
    host = platform.node() or "unknown"
    path = path or ROOT / "results" / "benchmarks" / f"bench_pt-{host}.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps({**record, "machine": {"host": host, "cpu": platform.processor(),
                                                      "python": platform.python_version()},
                                "commit": commit,
                                "date": datetime.datetime.now(datetime.timezone.utc).isoformat(
                                    timespec="seconds")}, indent=1) + "\n")
    print(f"wrote {path}")
    return path


if __name__ == "__main__":
    main()
