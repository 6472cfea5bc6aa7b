"""Time the Fig. 2 study at its default size and print the time.

Usage: ``.venv/bin/python benchmarks/bench_fig2.py [--realisations N] [--workers W] [--out DIR]
[--variant sinusoid|triangle]``.
Writes into a temporary folder unless ``--out`` is given. Not a test (the acceptance target is
< 2 minutes on 2 cores).
"""
from __future__ import annotations

import argparse
import os
import resource
import tempfile
import time
from pathlib import Path

from harness.fig2 import DEFAULT_REALISATIONS, VARIANTS, run_fig2


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--realisations", type=int, default=DEFAULT_REALISATIONS)
    ap.add_argument("--variant", choices=list(VARIANTS), default="sinusoid")
    ap.add_argument("--workers", type=int, default=None)
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        out = args.out or Path(tmp) / "fig2"
        t0, c0 = time.perf_counter(), time.process_time()
        run_fig2(out, realisations=args.realisations, workers=args.workers, variant=args.variant)
        wall = time.perf_counter() - t0
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    child = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = time.process_time() - c0 + child.ru_utime + child.ru_stime
    print(f"fig2 ({args.variant}): {args.realisations} realisations, workers={args.workers or 'default'}, "
          f"cores={os.cpu_count()}: {wall:.1f} s wall, {cpu:.1f} s CPU in all processes "
          f"(1-min load average {load:.2f})")


if __name__ == "__main__":
    main()
