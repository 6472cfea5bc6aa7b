"""Equal-time SMAPE of PT, PSF and the SMIS variants on one path-reuse scene against Mitsuba.

Every method renders the scene for ``--seconds`` of wall time (progressive passes; the overshoot
is at most one pass) with ``--seeds`` independent seeds; the table gives the passes run, the
milliseconds per pass and the SMAPE (luminance) of each seed's image against a converged stock
Mitsuba reference, mean over seeds. ``--json`` writes the rows with the machine's load.

    .venv/bin/python -m benchmarks.equal_time_path_reuse --scene pr_materials --res 128 --seconds 10
"""
from __future__ import annotations

import argparse
import json
import os
import platform
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
METHODS = ("pt", "psf", "smis_practical_groups", "smis_exact_groups", "smis_practical", "smis_exact")


def main(argv=None) -> int:
    from harness.metrics import smape
    from harness.references import render_reference
    from harness.registry import get_method
    from transport import Budget
    from transport.scene import load_scene

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scene", default="pr_materials")
    ap.add_argument("--res", type=int, default=128)
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--seeds", type=int, default=1)
    ap.add_argument("--ref-spp", type=int, default=4096)
    ap.add_argument("--methods", nargs="+", default=list(METHODS))
    ap.add_argument("--max-neighbours", type=int, default=16)
    ap.add_argument("--json", type=Path, default=None)
    a = ap.parse_args(argv)

    xml = ROOT / "scenes" / "path_reuse" / f"{a.scene}.xml"
    params = {"width": a.res, "height": a.res}
    ref = render_reference(xml, spp=a.ref_spp, passes=16, params=params).image.astype(np.float64)
    sc = load_scene(xml, params={k: str(v) for k, v in params.items()})
    rows = []
    print(f"scene {a.scene} {a.res}x{a.res}, {a.seconds} s per render, {a.seeds} seed(s), "
          f"load average {os.getloadavg()[0]:.1f}")
    print(f"{'method':24s} {'passes':>7s} {'ms/pass':>8s} {'SMAPE':>8s}")
    for name in a.methods:
        opts = {} if name == "pt" or name == "psf" else {"max_neighbours": a.max_neighbours}
        m = get_method(name).make(**opts)
        m.render(sc, Budget(samples=1), seed=10_000)              # warm-up: kernels, pools, tables
        errs, passes, wall = [], [], []
        for s in range(a.seeds):
            r = m.render(sc, Budget(seconds=a.seconds), seed=s)
            errs.append(smape(ref, r.image))
            passes.append(r.passes)
            wall.append(r.wall_time)
        row = dict(method=name, passes=float(np.mean(passes)), ms_per_pass=1e3 * sum(wall) / sum(passes),
                   smape=float(np.mean(errs)), smape_seeds=errs, options=opts)
        rows.append(row)
        print(f"{name:24s} {row['passes']:7.1f} {row['ms_per_pass']:8.1f} {row['smape']:8.4f}")
    pt = next((r for r in rows if r["method"] == "pt"), None)
    if pt is not None:
        # What limits a method at equal time: one of its passes is worth w PT passes (noise-limited
        # SMAPE ∝ 1/√passes, so w = (SMAPE_pt² passes_pt) / (SMAPE² passes)) and costs c PT passes;
        # it beats PT exactly when w > c.
        print(f"{'method':24s} {'worth [PT passes]':>18s} {'cost [PT passes]':>17s}")
        for r in rows:
            r["worth_pt_passes"] = pt["smape"] ** 2 * pt["passes"] / (r["smape"] ** 2 * r["passes"])
            r["cost_pt_passes"] = r["ms_per_pass"] / pt["ms_per_pass"]
            print(f"{r['method']:24s} {r['worth_pt_passes']:18.2f} {r['cost_pt_passes']:17.2f}")
    if a.json is not None:
        a.json.parent.mkdir(parents=True, exist_ok=True)
        a.json.write_text(json.dumps(dict(scene=a.scene, res=a.res, seconds=a.seconds, seeds=a.seeds,
                                          ref_spp=a.ref_spp, machine=platform.node(), cpus=os.cpu_count(),
                                          load=os.getloadavg()[0], rows=rows), indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
