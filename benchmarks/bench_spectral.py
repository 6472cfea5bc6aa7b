"""Cost per sample of the spectral path tracer against the RGB path tracer on the same scenes.

Target: spectral PT (C = 4 wavelengths, Mitsuba's sampler) ≤ 1.5× RGB PT per sample. Also times
every spectral method, so the equal-time tables can be read against it, and prints the cost per
sample of CMIS (its 512-node marginal) against SMIS's.

Usage::

    .venv/bin/python -m benchmarks.bench_spectral [--res 64] [--spp 16] [--repeats 3]

Runs are interleaved and the minimum over ``--repeats`` is reported, of both the wall time and the
process CPU time of all threads (the machine is shared; the minimum is the least disturbed run,
and CPU time is less sensitive to other processes than wall time). Blocks run on threads
(``--mode threads``, the default here) so that the CPU column counts every worker: forked workers'
CPU time is not the benchmark process's. ``--numpy`` times the numpy reference tracer instead of
the compiled loop. Benchmarks are not tests.
"""
from __future__ import annotations

import argparse
import json
import os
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


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--res", type=int, default=64)
    ap.add_argument("--spp", type=int, default=16)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--methods",
                    default="spec_uniform,spec_is,hero_mis,hero_uniform,spec_smis,spec_smis_i,spec_cmis")
    ap.add_argument("--scenes", default="cbox_diffuse,spectral_checker_fl11")
    ap.add_argument("--json", type=Path, default=None, help="also write the numbers here")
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
    out = {"mode": args.mode, "compiled": compiled}
    for sname in args.scenes.split(","):
        scene = load_spectral_scene(SCENES[sname], params={"width": args.res, "height": args.res})
        n_paths = args.res * args.res
        makers = {"rgb_pt": lambda: PathTracer(samples_per_pass=args.spp),
                  "spectral_pt_mitsuba": lambda: get_method("spec_smis").make(samples_per_pass=args.spp,
                                                                              pdf="mitsuba", compiled=compiled)}
        if "medium" in sname:
            makers.pop("rgb_pt")   # the RGB core's path tracer has no media
        for m in args.methods.split(","):
            makers[m] = (lambda m=m: (get_method(m).make(samples_per_pass=args.spp, compiled=compiled)))
        best = {k: float("inf") for k in makers}
        best_cpu = {k: float("inf") for k in makers}
        spp_of = {}
        for rep in range(args.repeats):
            for k, mk in makers.items():
                r = mk()
                spp_k = r.samples_per_pass
                spp_of[k] = spp_k
                r.render(scene, Budget(samples=spp_k), seed=rep)          # warm (tables, tracer)
                t0, c0 = time.perf_counter(), time.process_time()
                r.render(scene, Budget(samples=spp_k), seed=100 + rep)
                best[k] = min(best[k], time.perf_counter() - t0)
                best_cpu[k] = min(best_cpu[k], time.process_time() - c0)
        us = {k: 1e6 * best[k] / (n_paths * spp_of[k]) for k in makers}
        cpu = {k: 1e6 * best_cpu[k] / (n_paths * spp_of[k]) for k in makers}
        out[sname] = {"wall_us_per_sample": us, "cpu_us_per_sample": cpu}
        print(f"\n{sname} {args.res}x{args.res}: microseconds per sample (min of {args.repeats})")
        print(f"  {'method':22s} {'wall':>9s} {'ratio':>7s} {'cpu':>9s} {'ratio':>7s}")
        base, base_c = us.get("rgb_pt"), cpu.get("rgb_pt")
        for k in makers:
            r1 = f"{us[k] / base:6.2f}x" if base else "      -"
            r2 = f"{cpu[k] / base_c:6.2f}x" if base_c else "      -"
            print(f"  {k:22s} {us[k]:9.2f} {r1} {cpu[k]:9.2f} {r2}")
        if "spec_cmis" in us and "spec_smis" in us:
            print(f"  spec_cmis / spec_smis per sample: wall {us['spec_cmis'] / us['spec_smis']:.2f}x, "
                  f"cpu {cpu['spec_cmis'] / cpu['spec_smis']:.2f}x")
    if args.json:
        args.json.write_text(json.dumps(out, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
