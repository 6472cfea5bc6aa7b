"""Benchmark: gathering photon planes — wall time, peak memory, and SMIS's extra cost.

Gathers ``--planes`` planes (default 40,960, the paper's Fig. 11) for a ``--res``² image (default
256²) at 1 camera ray per pixel, one pass, for each method, each in its own subprocess so that its
peak resident memory is its own. Prints per method: wall time, CPU time (all threads; on a
machine shared with other work, CPU time / 2 estimates the idle 2-core wall time), the phase split
(compiled path: raster = set-up, gather = the fused kernel: candidate pixels, exact ray/plane
tests, visibility, weights and accumulation; numpy path: raster = candidate pixels, intersect =
exact tests, visibility = embreex shadow rays, shade = weights and accumulation), the numbers of
candidate pairs and plane hits, time per hit, and peak RSS. ``--numpy m1,m2`` also runs those
methods on the numpy reference path (``compiled=False``) and prints the speed-up. The extra cost
of SMIS's k pdf evaluations per hit is the difference of its CPU time to the analytic baseline's
(same planes, same hits).

    .venv/bin/python -m benchmarks.bench_photon_planes [--scene scenes/photon_planes/pp_room.xml]
        [--res 256] [--planes 40960] [--methods pp_analytic,pp_smis_all_k2,...] [--numpy pp_analytic]

Not a test; the acceptance target is < 30 s on 2 cores with bounded memory. ``--json`` writes the
rows (e.g. to ``results/benchmarks/photon_planes.json``); measurements live there, not here.
"""
from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
DEFAULT_METHODS = "pp_analytic,pp_ualpha,pp_dmis,pp_smis_jacobian_k2,pp_smis_all_k2,pp_smis_all_k4"


def _one(scene_path: str, res: int, planes: int, method: str, seed: int, numpy_path: bool = False) -> dict:
    from harness.registry import get_method
    from transport.result import Budget
    from transport.scene import load_scene

    scene = load_scene(scene_path, params={"width": res, "height": res})
    scene.tracer  # build the BVH outside the clock
    rss0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    renderer = get_method(method).make(samples_per_pass=planes, **({"compiled": False} if numpy_path else {}))
    t0, c0 = time.perf_counter(), time.process_time()
    r = renderer.render(scene, Budget(samples=planes), seed=seed)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    rss1 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    hits = float(r.counters.get("plane_hits", 0))
    return dict(method=method + (" (numpy)" if numpy_path else ""), wall_s=round(wall, 3), cpu_s=round(cpu, 3),
                cpu_us_per_hit=round(1e6 * cpu / max(float(r.counters.get("plane_hits", 0)), 1), 4), phases={k: round(v, 3) for k, v in r.phase_times.items()},
                candidates=int(r.counters.get("candidates", 0)), plane_hits=int(hits),
                us_per_hit=round(1e6 * wall / max(hits, 1), 4), peak_rss_mb=round(rss1 / 1024, 1),
                rss_before_render_mb=round(rss0 / 1024, 1), mean=float(r.image.mean()))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--scene", default=str(ROOT / "scenes/photon_planes/pp_room.xml"))
    ap.add_argument("--res", type=int, default=256)
    ap.add_argument("--planes", type=int, default=40960)
    ap.add_argument("--methods", default=DEFAULT_METHODS)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", type=Path, default=None, help="also write the rows to this file")
    ap.add_argument("--numpy", default="", help="methods to run on the numpy reference path as well "
                    "(comma-separated; e.g. pp_analytic, for the speed-up of the compiled gatherer)")
    ap.add_argument("--_child", default=None, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args._child:
        name, _, tag = args._child.partition(":")
        print(json.dumps(_one(args.scene, args.res, args.planes, name, args.seed, numpy_path=tag == "numpy")))
        return
    rows = []
    print(f"scene {args.scene}  {args.res}x{args.res}  {args.planes} planes  1 spp  "
          f"cpus {os.cpu_count()}  load {os.getloadavg()[0]:.2f}")
    scene = str(Path(args.scene).resolve())
    jobs = args.methods.split(",") + [f"{m}:numpy" for m in args.numpy.split(",") if m]
    for m in jobs:
        # Run as a module from the repository root, so the child imports this checkout's packages.
        out = subprocess.run([sys.executable, "-m", "benchmarks.bench_photon_planes", "--scene", scene,
                              "--res", str(args.res), "--planes", str(args.planes), "--seed", str(args.seed),
                              "--_child", m], cwd=ROOT, capture_output=True, text=True, check=True)
        row = json.loads(out.stdout.strip().splitlines()[-1])
        rows.append(row)
        print(f"{row['method']:30s} wall {row['wall_s']:8.2f} s  cpu {row['cpu_s']:8.2f} s  {row['phases']}  "
              f"candidates {row['candidates']:,}  hits {row['plane_hits']:,}  {row['us_per_hit']:.3f} us/hit wall, "
              f"{row['cpu_us_per_hit']:.3f} us/hit cpu  peak RSS {row['peak_rss_mb']} MB")
    base = next((r for r in rows if r["method"] == "pp_analytic"), None)
    if base:
        for r in rows:
            if r["method"].startswith("pp_smis") and not r["method"].endswith("(numpy)"):
                extra = r["cpu_s"] - base["cpu_s"]
                print(f"{r['method']:30s} extra CPU time vs pp_analytic: {extra:+.2f} s "
                      f"({extra / max(r['plane_hits'], 1) * 1e9:+.1f} ns/hit, x{r['cpu_s'] / base['cpu_s']:.2f}); "
                      f"wall ratio {r['wall_s'] / base['wall_s']:.2f}")
    for r in rows:
        if r["method"].endswith(" (numpy)"):
            c = next((x for x in rows if x["method"] == r["method"][:-len(" (numpy)")]), None)
            if c:
                print(f"{c['method']:30s} compiled vs numpy path: wall x{r['wall_s'] / c['wall_s']:.1f} faster, "
                      f"CPU x{r['cpu_s'] / c['cpu_s']:.1f}")
    print(f"load at end {os.getloadavg()[0]:.2f}")
    if args.json:
        args.json.write_text(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()
