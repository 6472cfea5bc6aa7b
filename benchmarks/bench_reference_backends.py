"""Benchmark: how much slower the scalar fallback renders references than Mitsuba's LLVM variants.

Renders the same reference (same scene, spp, passes, seed, thread count) with ``llvm_ad_*`` and with
``scalar_*`` (``CMIS_MITSUBA_VARIANT=scalar``), uncached, and prints each wall time (kernel
compilation excluded, as in every reference) and the ratio. Needs a working LLVM for the first.

    .venv/bin/python benchmarks/bench_reference_backends.py [--spp 64] [--res 64]
"""
from __future__ import annotations

import argparse
import os
import tempfile
from pathlib import Path

from harness.references import mitsuba_variant, render_reference

ROOT = Path(__file__).resolve().parents[1]
SCENES = {"rgb": ["scenes/pt/cbox_diffuse.xml", "scenes/pt/glossy.xml"],
          "spectral": ["scenes/spectral/checker_fl11.xml"]}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--spp", type=int, default=64)
    ap.add_argument("--res", type=int, default=64)
    args = ap.parse_args()
    params = {"width": args.res, "height": args.res}
    print(f"{'scene':40s} {'variant':>18s} {'wall s':>8s} {'scalar/llvm':>11s}")
    for colour, scenes in SCENES.items():
        for scene in scenes:
            times = {}
            for forced in ("auto", "scalar"):
                os.environ["CMIS_MITSUBA_VARIANT"] = forced
                with tempfile.TemporaryDirectory() as cache:
                    ref = render_reference(ROOT / scene, spp=args.spp, passes=4, seed=0, variant=colour,
                                           params=params, cache_dir=cache)
                times[forced] = ref.wall_time
                print(f"{scene:40s} {mitsuba_variant(colour):>18s} {ref.wall_time:8.2f}", end="")
                print(f" {times['scalar'] / times['auto']:11.1f}" if forced == "scalar" else "")
    os.environ.pop("CMIS_MITSUBA_VARIANT")


if __name__ == "__main__":
    main()
