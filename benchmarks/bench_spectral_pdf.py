"""Equal-time SMAPE of the spectral methods with the power-weighted and the adaptive p(λ) on the
two-line lamp + sky street (``scenes/spectral/lines_sky.xml``) against a stock-Mitsuba reference.

The adaptive pdf's pilot runs inside each timed render, so it is paid out of the same budget.

Usage::

    python -m benchmarks.bench_spectral_pdf [--res 128] [--seconds 15] [--ref-spp 4096] [--seeds 1]
                                            [--json results/benchmarks/spectral_pdf.json]

Benchmarks are not tests.
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
SCENE = ROOT / "scenes" / "spectral" / "lines_sky.xml"
METHODS = "spec_uniform,spec_is,spec_is_adaptive,hero_uniform,hero_mis,hero_mis_adaptive,spec_smis,spec_smis_adaptive"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--res", type=int, default=128)
    ap.add_argument("--seconds", type=float, default=15.0)
    ap.add_argument("--ref-spp", type=int, default=4096)
    ap.add_argument("--seeds", type=int, default=1)
    ap.add_argument("--methods", default=METHODS)
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args(argv)

    from harness.metrics import smape
    from harness.references import render_reference
    from harness.registry import get_method
    from transport.result import Budget
    from transport.spectral import load_spectral_scene

    params = {"width": args.res, "height": args.res}
    ref = render_reference(SCENE, spp=args.ref_spp, passes=8, variant="spectral", params=params,
                           cache_dir=ROOT / "cache" / "refs")
    scene = load_spectral_scene(SCENE, params=params)
    for m in args.methods.split(","):               # compile and build tables outside the timing
        get_method(m).make(samples_per_pass=1).render(scene, Budget(samples=1), seed=999)
    out = {"scene": str(SCENE.relative_to(ROOT)), "res": args.res, "seconds": args.seconds,
           "ref_spp": args.ref_spp, "methods": {}}
    print(f"lines_sky {args.res}x{args.res}, {args.seconds} s equal time, SMAPE (luminance) vs Mitsuba "
          f"{args.ref_spp} spp")
    for m in args.methods.split(","):
        errs, spps = [], []
        for s in range(args.seeds):
            r = get_method(m).make(samples_per_pass=1).render(scene, Budget(seconds=args.seconds), seed=s)
            errs.append(smape(ref.image, r.image))
            spps.append(r.samples)
        out["methods"][m] = {"smape": float(np.mean(errs)), "spp": float(np.mean(spps)),
                             "pdf": get_method(m).make().strategy.pdf}
        print(f"  {m:20s} pdf {out['methods'][m]['pdf']:9s} spp {np.mean(spps):7.1f}  SMAPE {np.mean(errs):.4f}")
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(out, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
