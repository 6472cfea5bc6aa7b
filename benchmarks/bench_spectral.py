"""Cost per sample of the spectral path tracer against the RGB path tracer on the same scenes.

Target: spectral PT (C = 4 wavelengths, Mitsuba's sampler) ≤ 1.5× RGB PT per sample. Also times
every spectral method, so the equal-time tables can be read against it, and prints the cost per
sample of CMIS (its 512-node marginal) against SMIS's. On a medium scene (the RGB path tracer has
no media) it also times SMIS through the numpy reference tracer in the same repeats and prints
numpy / compiled.

Usage::

    .venv/bin/python -m benchmarks.bench_spectral [--res 64] [--spp 16] [--repeats 3]

Runs are interleaved and the minimum over ``--repeats`` is reported, of both the wall time and the
CPU time (the machine is shared; the minimum is the least disturbed run, and CPU time is less
sensitive to other processes than wall time), with the range of the per-repeat ratios (each
method against the RGB render of the same repeat). CPU time is this process's (every thread) plus
its block workers' (forked workers, live or reaped, ``--mode processes``). ``--numpy`` times the
numpy reference tracer instead of the compiled loop. The numbers, with the load average, go to
``--json`` (default ``results/benchmarks/bench_spectral-<host>.json``). Benchmarks are not tests.
"""
from __future__ import annotations

import argparse
import os
import platform
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

SCENES = {
    "cbox_diffuse": ROOT / "scenes" / "pt" / "cbox_diffuse.xml",
    "spectral_checker_fl11": ROOT / "scenes" / "spectral" / "checker_fl11.xml",
    "spectral_chromatic_medium": ROOT / "scenes" / "spectral" / "chromatic_medium.xml",
    "spectral_glass_dispersion": ROOT / "scenes" / "spectral" / "glass_dispersion.xml",
}


def cpu_seconds() -> float:
    """CPU seconds of this process (all threads, at the clock's full resolution) and of its
    children: live ones (forked block workers, via psutil, in clock ticks) and exited, reaped ones."""
    import psutil
    total = time.process_time()
    t = os.times()
    total += t.children_user + t.children_system
    for c in psutil.Process().children(recursive=True):
        try:
            ct = c.cpu_times()
            total += ct.user + ct.system
        except psutil.NoSuchProcess:  # exited between the listing and the read: counted once reaped
            pass
    return total


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--res", type=int, default=64)
    ap.add_argument("--spp", type=int, default=16)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--methods",
                    default="spec_uniform,spec_is,hero_mis,hero_uniform,spec_smis,spec_smis_i,spec_cmis")
    ap.add_argument("--scenes", default="cbox_diffuse,spectral_checker_fl11,spectral_chromatic_medium")
    ap.add_argument("--json", type=Path, default=None,
                    help="where to write the numbers (default results/benchmarks/bench_spectral-<host>.json)")
    ap.add_argument("--mode", choices=("threads", "processes"), default="threads",
                    help="block workers (CPU time counts threads only)")
    ap.add_argument("--numpy", action="store_true", help="the numpy reference tracer, not the compiled loop")
    args = ap.parse_args(argv)
    os.environ["CMIS_PARALLEL"] = args.mode

    from baselines.pt import PathTracer
    from harness.registry import get_method
    from transport.result import Budget
    from transport.spectral import load_spectral_scene

    compiled = not args.numpy
    load0 = os.getloadavg()
    out = {"mode": args.mode, "compiled": compiled, "resolution": args.res, "spp": args.spp,
           "repeats": args.repeats, "scenes": {}}
    for sname in args.scenes.split(","):
        out["scenes"][sname] = _bench_scene(sname, args, compiled)
    out["load_average_1min"] = {"start": load0[0], "end": os.getloadavg()[0]}
    print(f"\nload average (1 min): {load0[0]:.1f} at the start, {os.getloadavg()[0]:.1f} at the end")
    from benchmarks.bench_pt import write_record
    write_record(out, args.json or ROOT / "results" / "benchmarks" / f"bench_spectral-{platform.node() or 'unknown'}.json")
    return 0


def _bench_scene(sname, args, compiled) -> dict:
    """Times of every method on one scene: minima over the repeats and per-repeat ratios to RGB."""
    from baselines.pt import PathTracer
    from harness.registry import get_method
    from transport.result import Budget
    from transport.spectral import load_spectral_scene

    scene = load_spectral_scene(SCENES[sname], params={"width": args.res, "height": args.res})
    n_paths = args.res * args.res
    makers = {"rgb_pt": lambda: PathTracer(samples_per_pass=args.spp),
              "spectral_pt_mitsuba": lambda: get_method("spec_smis").make(samples_per_pass=args.spp,
                                                                          pdf="mitsuba", compiled=compiled)}
    if "medium" in sname:
        makers.pop("rgb_pt")   # the RGB core's path tracer has no media
    for m in args.methods.split(","):
        makers[m] = (lambda m=m: (get_method(m).make(samples_per_pass=args.spp, compiled=compiled)))
    if "medium" in sname and compiled and "spec_smis" in makers:
        makers["spec_smis_numpy"] = lambda: get_method("spec_smis").make(samples_per_pass=args.spp, compiled=False)
    wall = {k: [] for k in makers}
    cpu = {k: [] for k in makers}
    for rep in range(args.repeats):
        for k, mk in makers.items():
            r = mk()
            spp_k = r.samples_per_pass
            r.render(scene, Budget(samples=spp_k), seed=rep)          # warm (tables, tracer)
            t0, c0 = time.perf_counter(), cpu_seconds()
            r.render(scene, Budget(samples=spp_k), seed=100 + rep)
            wall[k].append(1e6 * (time.perf_counter() - t0) / (n_paths * spp_k))
            cpu[k].append(1e6 * (cpu_seconds() - c0) / (n_paths * spp_k))
    us = {k: min(v) for k, v in wall.items()}
    cu = {k: min(v) for k, v in cpu.items()}
    rec = {"wall_us_per_sample": us, "cpu_us_per_sample": cu, "wall_us_per_sample_repeats": wall,
           "cpu_us_per_sample_repeats": cpu}
    print(f"\n{sname} {args.res}x{args.res}, {args.spp} spp: microseconds per sample (min of {args.repeats}); "
          f"ratios to RGB PT: of the minima [range over the repeats]")
    print(f"  {'method':22s} {'wall':>8s} {'ratio':>7s} {'(range)':>13s} {'cpu':>8s} {'ratio':>7s} {'(range)':>13s}")
    if "rgb_pt" in makers:
        rec["wall_ratio"] = {k: us[k] / us["rgb_pt"] for k in makers}
        rec["cpu_ratio"] = {k: cu[k] / cu["rgb_pt"] for k in makers}
        rec["wall_ratio_repeats"] = {k: [a / b for a, b in zip(wall[k], wall["rgb_pt"])] for k in makers}
        rec["cpu_ratio_repeats"] = {k: [a / b for a, b in zip(cpu[k], cpu["rgb_pt"])] for k in makers}
    for k in makers:
        if "rgb_pt" in makers:
            rw, rc = rec["wall_ratio_repeats"][k], rec["cpu_ratio_repeats"][k]
            cols = (f"{rec['wall_ratio'][k]:6.2f}x [{min(rw):4.2f}-{max(rw):4.2f}]",
                    f"{rec['cpu_ratio'][k]:6.2f}x [{min(rc):4.2f}-{max(rc):4.2f}]")
        else:
            cols = ("      -              ", "      -              ")
        print(f"  {k:22s} {us[k]:8.2f} {cols[0]} {cu[k]:8.2f} {cols[1]}")
    if "spec_smis_numpy" in us:
        rec["numpy_over_compiled"] = {"wall": us["spec_smis_numpy"] / us["spec_smis"],
                                      "cpu": cu["spec_smis_numpy"] / cu["spec_smis"],
                                      "wall_repeats": [a / b for a, b in zip(wall["spec_smis_numpy"], wall["spec_smis"])]}
        print(f"  spec_smis numpy / compiled per sample: wall {us['spec_smis_numpy'] / us['spec_smis']:.2f}x, "
              f"cpu {cu['spec_smis_numpy'] / cu['spec_smis']:.2f}x")
    if "spec_cmis" in us and "spec_smis" in us:
        rec["cmis_over_smis"] = {"wall": us["spec_cmis"] / us["spec_smis"], "cpu": cu["spec_cmis"] / cu["spec_smis"]}
        print(f"  spec_cmis / spec_smis per sample: wall {us['spec_cmis'] / us['spec_smis']:.2f}x, "
              f"cpu {cu['spec_cmis'] / cu['spec_smis']:.2f}x")
    return rec


if __name__ == "__main__":
    raise SystemExit(main())
