"""Benchmark: gathering photon planes (issue 7) — wall time, peak memory, and SMIS's extra cost.

Gathers ``--planes`` planes (default 40,960, the paper's Fig. 11) for a ``--res``² image (default
256²) at 1 camera ray per pixel, one pass, for each method, each in its own subprocess so that its
peak resident memory is its own. Prints per method: wall time, CPU time (all threads; on a
machine shared with other work, CPU time / 2 estimates the idle 2-core wall time), the phase split (raster = candidate
pixels + exact ray/plane tests, visibility = embreex shadow rays, shade = strategy weights and
accumulation), the numbers of candidate pairs and plane hits, time per hit, and peak RSS. The extra
cost of SMIS's k pdf evaluations per hit (k² per group of k planes) is the difference of its CPU
time to the analytic baseline's (same planes, same hits).

    .venv/bin/python benchmarks/bench_photon_planes.py [--scene scenes/photon_planes/pp_room.xml]
        [--res 256] [--planes 40960] [--methods pp_analytic,pp_smis_all_k2,...]

Not a test; the acceptance target is < 30 s on 2 cores with bounded memory.

Measured 2026-12-14 (2 vCPU shared with other jobs, load 2-8, so wall times are inflated; the
CPU time of all threads is the steadier number), 256², 40,960 planes, 1 spp:

* ``pp_room.xml`` (σt 0.5, planes span the room): 227.6 M candidate pairs, 198.4 M plane hits
  (~3000 per pixel). CPU s (wall s): pp_analytic 86 (86), pp_ualpha 87 (71), pp_dmis 83 (89, 150 M
  hits), pp_smis_jacobian_k2 131 (187), pp_smis_all_k2 128 (213), pp_smis_all_k4 154 (266);
  i.e. 0.43 µs of CPU per hit for the analytic weight, +0.22 µs (k = 2) and +0.34 µs (k = 4) for
  SMIS's extra pdf evaluations. Peak RSS 240–320 MB.
* ``pp_dense.xml`` (σt 2, shorter planes): 79.6 M candidates, 68.0 M hits. pp_analytic 30.5 s CPU
  (23.3 s wall), pp_smis_all_k2 43.5 s CPU (33.6 s wall). Peak RSS 231–244 MB.

So the 30 s target holds for ``pp_dense`` and not for ``pp_room`` (about 45–60 s on two idle cores).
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


def _one(scene_path: str, res: int, planes: int, method: str, seed: int) -> dict:
    sys.path.insert(0, str(ROOT))
    from harness.registry import get_method
    from transport.result import Budget
    from transport.scene import load_scene

    scene = load_scene(scene_path, params={"width": res, "height": res})
    scene.tracer  # build the BVH outside the clock
    rss0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    renderer = get_method(method).make(samples_per_pass=planes)
    t0, c0 = time.perf_counter(), time.process_time()
    r = renderer.render(scene, Budget(samples=planes), seed=seed)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    rss1 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    hits = float(r.counters.get("plane_hits", 0))
    return dict(method=method, wall_s=round(wall, 3), cpu_s=round(cpu, 3),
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
    ap.add_argument("--_child", default=None, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args._child:
        print(json.dumps(_one(args.scene, args.res, args.planes, args._child, args.seed)))
        return
    rows = []
    print(f"scene {args.scene}  {args.res}x{args.res}  {args.planes} planes  1 spp  "
          f"cpus {os.cpu_count()}  load {os.getloadavg()[0]:.2f}")
    for m in args.methods.split(","):
        out = subprocess.run([sys.executable, __file__, "--scene", args.scene, "--res", str(args.res),
                              "--planes", str(args.planes), "--seed", str(args.seed), "--_child", m],
                             capture_output=True, text=True, check=True)
        row = json.loads(out.stdout.strip().splitlines()[-1])
        rows.append(row)
        print(f"{m:22s} wall {row['wall_s']:8.2f} s  cpu {row['cpu_s']:8.2f} s  {row['phases']}  "
              f"candidates {row['candidates']:,}  hits {row['plane_hits']:,}  {row['us_per_hit']:.3f} us/hit wall, "
              f"{row['cpu_us_per_hit']:.3f} us/hit cpu  peak RSS {row['peak_rss_mb']} MB")
    base = next((r for r in rows if r["method"] == "pp_analytic"), None)
    if base:
        for r in rows:
            if r["method"].startswith("pp_smis"):
                extra = r["cpu_s"] - base["cpu_s"]
                print(f"{r['method']:22s} extra CPU time vs pp_analytic: {extra:+.2f} s "
                      f"({extra / max(r['plane_hits'], 1) * 1e9:+.1f} ns/hit, x{r['cpu_s'] / base['cpu_s']:.2f}); "
                      f"wall ratio {r['wall_s'] / base['wall_s']:.2f}")
    print(f"load at end {os.getloadavg()[0]:.2f}")
    if args.json:
        args.json.write_text(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()
