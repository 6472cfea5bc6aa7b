"""Cost of pass 2 (gather + SMIS/PSF combination) against pass 1 (tracing) at 256×256.

Issue 5's performance criterion: pass 2 with 16–32 neighbours per vertex should cost no more than
pass 1. Usage::

    .venv/bin/python benchmarks/bench_path_reuse.py [--scene pr_cbox] [--res 256] [--reps 2]
                                                    [--json results/path_reuse/pass_cost.json]

Prints, per method and neighbour cap, the median seconds of pass 1 and of pass 2 over ``reps``
passes and their ratio, wall clock and CPU (this process, its threads and pass 1's forked block
workers), the mean neighbourhood size ``|S_i|`` (the query included) and the live pairs, technique
terms and shadow rays per pixel. Timings depend on this machine and its load: compare ratios
from one run.

Measured 2026-12-15, latest (idle 2-core VM, two runs of ``--reps 3`` per scene), after the exact
variants' shadow rays moved to Embree's 8-wide packets traced inside the kernels
(``transport.embree_packets``; pass 1's shadow rays use the same packets, so both sides of the
ratio trace shadow rays with the same code) and ``build_clusters`` found its runs by hashing
(8.1 → 4.6 ms). Pass 1 took 0.044–0.058 s wall. Ratio pass 2 / pass 1, wall (pass 2 seconds;
mean ``|S_i|``, the query included):

    method                 pr_cbox K=16                K=32                        pr_glossy K=16              K=32
    psf                    0.59–0.71 (0.031–0.033, 14.7) 0.69–1.09 (0.039–0.048, 25.4) 0.57–0.65 (0.033–0.036, 14.5) 0.72–0.73 (0.040–0.042, 25.1)
    smis_practical         1.69–1.86 (0.081–0.096, 14.8) 2.28–3.03 (0.129–0.133, 25.8) 1.77–1.90 (0.098–0.111, 14.5) 2.73–2.75 (0.152–0.159, 25.5)
    smis_exact             2.49–3.08 (0.135–0.141, 14.8) 4.09–6.27 (0.232–0.274, 25.8) 2.75–3.28 (0.152–0.191, 14.5) 4.86–5.28 (0.283–0.292, 25.5)
    practical/groups       0.49–0.61 (0.027–0.028, 13.9) 0.72–0.86 (0.037–0.041, 25.1) 0.62–0.74 (0.034–0.043, 13.6) 0.83–1.01 (0.048–0.056, 24.7)
    exact/groups           0.94–1.08 (0.047–0.054, 13.9) 1.38–1.61 (0.070–0.078, 25.1) 1.15–1.29 (0.064–0.075, 13.6) 1.74–1.84 (0.101–0.102, 24.7)
    psf/groups             0.42–0.50 (0.022–0.024, 13.5) 0.73–0.83 (0.036–0.042, 24.3) 0.42–0.42 (0.023–0.025, 12.8) 0.63–0.71 (0.037–0.039, 23.1)

Against the previous runs (below): grouped exact 1.33–2.04 / 1.74–2.85 → 0.94–1.08 / 1.38–1.61 on
``pr_cbox`` (and 1.73–1.88 / 2.28–3.09 → 1.15–1.29 / 1.74–1.84 on ``pr_glossy``), ball exact about
halved. In one process (same records, pass 2 alternating), packets against embreex: grouped exact
K=16 71 vs 97 ms, K=32 119 vs 199 ms, ball exact K=16 176 vs 303 ms; the images are identical.
The shadow rays are ~75 ns each in packets against ~115 ns one by one (embreex and a direct
``rtcOccluded1`` from a kernel differ by only ~3 ns: the gain is Embree's packet traversal). What stays above pass 1 is the work
the estimators need by construction: the exact variants' ``|S_i| − 1`` shadow rays per pixel
(8 / 15 per pixel grouped, 25 / 49 for the balls, against ~6.5 rays per pixel of all kinds in pass 1)
and the balls' ``Σ |S_i|²`` denominator slots (9.7 M / 28 M per pass) plus the gather (half of a
pass 1 on its own).

Measured 2026-12-15, earlier (idle 2-core VM), two runs of ``--reps 3`` per scene, after pass 1
was compiled (``transport.path_reuse_pass1_kernels``, on two threads): pass 1 takes 0.045–0.065 s
wall (0.17–0.20 s before; a 1-spp pass of the path tracer takes ~0.04 s), so the same pass-2
times now give ratios about three times as large. Ratio pass 2 / pass 1, wall (pass 2 seconds):

    method                 pr_cbox K=16          K=32                  pr_glossy K=16        K=32
    psf                    0.72–0.88 (0.039–0.040) 0.94–1.20 (0.051–0.054) 0.66–0.69 (0.035–0.043) 0.91–0.99 (0.050–0.060)
    smis_practical         1.45–1.94 (0.079–0.088) 3.19–3.45 (0.156–0.173) 1.35–1.71 (0.086–0.088) 3.08–3.33 (0.168–0.202)
    smis_exact             4.36–5.55 (0.236–0.251) 7.95–9.81 (0.432–0.444) 4.56–4.61 (0.233–0.298) 8.63–10.19 (0.515–0.564)
    practical/groups       0.66–0.87 (0.036–0.039) 0.85–0.97 (0.044–0.046) 0.72–0.76 (0.037–0.049) 0.99–1.06 (0.053–0.065)
    exact/groups           1.63–2.04 (0.089–0.092) 2.30–2.85 (0.125–0.129) 1.85–1.85 (0.093–0.121) 2.78–2.84 (0.144–0.182)
    psf/groups             0.54–0.67 (0.029–0.030) 0.83–0.99 (0.045–0.045) 0.52–0.57 (0.029–0.034) 0.73–1.01 (0.048–0.051)

Two more runs per scene after ``build_clusters`` was compiled (16.6 → 6.6 ms; a slower phase of
the VM, pass 1 0.053–0.080 s): psf 0.53–0.63 / 0.75–0.78 | 0.60–0.72 / 0.76–0.82, smis_practical
1.19–1.72 / 2.31–3.27 | 1.46–1.91 / 2.41–2.63, smis_exact 3.40–4.35 / 6.49–8.67 | 4.11–4.71 /
7.06–7.82, practical/groups 0.48–0.60 / 0.64–0.76 | 0.65–0.70 / 0.74–0.97, exact/groups 1.33–1.48 /
1.74–2.43 | 1.73–1.88 / 2.28–3.09, psf/groups 0.40–0.52 / 0.68–0.80 | 0.41–0.45 / 0.67–0.96
(pr_cbox K=16 / 32 | pr_glossy K=16 / 32).

Where pass 2 goes: the gather alone is 0.028 s (K=16) / 0.038 s (K=32) on two threads (0.040 /
0.062 s on one: ~0.5 µs per query, each scanning ~70 of the ~290 key-sorted candidates of its 27
cells for its ``cap − 1`` hits among the ~63 records of its ball), i.e. half to two thirds of a
pass 1 before any SMIS work; the exact variants trace 8 (groups) to 25–50 (balls) shadow rays per
pixel against ~6.5 rays per pixel of all kinds in pass 1, and the ball variants evaluate 25–50
technique pdfs per pixel. Only PSF and grouped SMIS practical stay at or under pass 1.

Measured 2026-12-15 (idle 2-core VM, load average 0.9–1.6 from these runs themselves), three runs
of ``--reps 3`` each; ranges over the runs, ratio = pass 2 / pass 1 in wall time (CPU ratios are
within ±0.1 of these). Pass 1 took 0.17–0.20 s wall, 0.28–0.34 s CPU:

    method            pr_cbox K=16   K=32          pr_glossy K=16   K=32
    psf               0.23–0.29      0.33–0.34     0.28–0.29        0.32–0.41
    smis_practical    0.51–0.69      1.03–1.18     0.61–0.66        0.84–1.36
    smis_exact        1.48–1.59      2.65–3.17     1.66–1.95        2.53–3.71
    practical/groups  0.24–0.25      0.30–0.43     0.30–0.33        0.41–0.43
    exact/groups      0.57–0.63      0.85–0.95     0.61–0.85        1.06–1.14
    psf/groups        0.17–0.20      0.29–0.32     0.18–0.25        0.29–0.34

Per pixel, K=16 / 32: the ball variants' live pairs 9.3 / 16.0 (pr_cbox), distinct technique terms
25 / 49 (47 / 78 the day before) and, exact, as many shadow rays; groups 8.2 / 15.2 of each.
What changed since the day before:

* one random key per record instead of one per (query, candidate rank): each query still keeps a
  uniformly random subset of its ball, but nearby queries now pick largely the same records (as
  the paper's full balls do), so the distinct technique terms and shadow rays per pixel fell by
  a third to a half; and the subset is taken from the whole ball within ``r_i`` (the
  ``candidates`` nearest only when asked), which at 6 px holds ~45 records on ``pr_cbox``;
* the gather lists each grid cell's 27-cell neighbourhood once, bucket-sorted by key, for all the
  cell's queries (each query stops at its first ``cap − 1`` hits): 0.124 → 0.044 s (K=16) and
  0.175 → 0.067 s (K=32) on one core;
* the practical ball variant evaluates each technique term the first time a use needs it, in the
  same sweep that sums the denominators (dense per-thread arrays instead of a per-sample list and
  position map): its pass 2 fell from 0.28 / 0.50 s to 0.10–0.13 / 0.15–0.23 s wall;
* per-use (CSR-ordered) numerator storage, a parallel CSR build, GGX technique pdfs from
  per-technique constants (one square root and two divisions per pair), shadow-ray set-up on the
  pool (the tracing thread only traces; embreex releases the GIL: two threads trace 1.4–1.6× as
  fast as one), record frames by a kernel.

Still above pass 1: the ball practical variant at K=32 (its denominators are Σ|S_i|² ≈ 28 M slot
visits per pass, ~110 ms of one core at ~4 ns each, plus a ~70 ms serial share: gather set-up,
CSR, record tables); grouped exact on ``pr_glossy`` at K=32 (15.3 shadow rays per pixel, 1 M per
pass, and three GGX evaluations with per-channel conductor Fresnel per pair); and the ball exact
variant at any K, whose own denominator alone needs ``|S_i| − 1`` shadow rays per pixel (25 / 49
traced per pixel with the sharing, against ~6.5 rays per pixel for all of pass 1): with Embree at
75–100 ns per ray that is 0.12–0.3 s of tracing alone, so no organisation of the other work can
bring it under pass 1.

Measured 2026-12-14 (2 cores shared with two other jobs, load average 2.3–2.7, so both passes
got about 1–1.5 cores), ``--reps 3``, after the compiled pass 1 (``transport.kernels_pt``) and
the compiled pass 2 (``transport.path_reuse_kernels``); ratio = pass 2 / pass 1, wall (CPU):

    pr_cbox 256²: pass 1 0.275 s wall, 0.30 s CPU       pr_glossy 256²: pass 1 0.186 s, 0.30 s CPU
    method          K=16         K=32                   K=16         K=32
    psf             0.70 (0.70)  0.85 (0.77)            0.69 (0.70)  0.94 (0.83)
    smis_practical  1.40 (1.37)  2.39 (2.63)            1.61 (1.70)  3.14 (3.13)
    smis_exact      2.66 (2.53)  4.66 (4.40)            3.01 (2.87)  7.22 (7.07)
    practical/grp   0.25 (0.23)  0.35 (0.33)            0.47 (0.37)  0.67 (0.57)
    exact/grp       0.56 (0.53)  1.04 (1.07)            1.12 (0.93)  1.86 (1.60)
    psf/groups      0.14 (0.13)  0.18 (0.20)            0.28 (0.17)  0.40 (0.23)

Measured 2026-12-14 (follow-up, 2 cores shared with two other jobs incl. a full test suite, load
average 1.0–2.3), K = 32, ``--reps 3 --caps 32 --methods psf smis_exact smis_exact/groups
smis_practical/groups``, the code before (``old``: commit 67e0d27's pass 2 on today's pass 1) and
after (``new``) run back to back; pass 1 is now 0.15–0.18 s wall (0.26–0.30 s CPU), faster than
above, so the ratios are against a smaller pass 1. Pass 2 seconds wall (CPU) and ratio wall (CPU):

    pr_glossy           old                        new
    smis_exact/groups   0.268 (0.37)  1.55 (1.23)  0.177 (0.27)  1.15 (1.04)
    smis_exact          1.091 (1.69)  6.31 (5.63)  0.831 (1.38)  5.39 (5.31)
    practical/groups    0.093 (0.13)  0.54 (0.43)  0.067 (0.10)  0.43 (0.38)
    pr_cbox
    smis_exact/groups   0.258 (0.34)  1.41 (1.13)  0.165 (0.24)  0.95 (0.83)
    smis_exact          0.944 (1.50)  5.17 (5.00)  0.869 (1.41)  5.02 (4.86)
    practical/groups    0.092 (0.11)  0.50 (0.37)  0.065 (0.10)  0.38 (0.34)

(psf, unchanged code, read 0.80–1.65 in the same runs: the noise of this load.) What changed:
embreex holds the GIL while tracing, so ``Tracer.occluded`` ran on one core; the exact variants now
trace one part's shadow rays while the pool computes the next part's technique terms and the
previous part's numerators; ray ends go to embree as float32 directly (about 35 % less embree
time per ray than float64 input); the grouped technique term of a general BSDF at ``x_k`` also
stores ``f`` (same half vector), which is the numerator of query ``k`` reusing ``j``; SMIS groups
skip the per-record neighbour table. Profile of grouped exact, pr_glossy K=32 (per pass, before
these changes): 1.04 M shadow rays ≈ 120–150 ms on one core, numerators ≈ 190 ms CPU (GGX +
conductor Fresnel per pair), technique terms ≈ 45 ms CPU, clusters ≈ 22 ms.

Before this work (same day, numpy pass 1 of 0.34 s and numpy/cKDTree pass 2, 1 pass, pr_cbox):
psf 4.2/5.8, smis_practical 7.4/23.1, smis_exact 17.5/54.2, practical/groups 1.4/2.1,
exact/groups 2.6/4.2, psf/groups 0.54/1.0 (K=16/32). Per pixel the exact ball variant now traces
47 (K=16) / 78 (K=32) shadow rays instead of 139/536: each distinct (technique k, sample j) pair
once for all queries reusing j. What remains in the ball variants is inherent O(K²) work per
pixel (the denominators of every (i, j) over S_i) plus the kNN gather (kc = 3K candidates).
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import time
from collections import defaultdict
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def _cpu() -> float:
    """CPU seconds of this process and its live children (pass 1's forked block workers)."""
    import psutil
    me = psutil.Process()
    total = sum(me.cpu_times()[:2])
    for c in me.children(recursive=True):
        try:
            total += sum(c.cpu_times()[:2])
        except psutil.NoSuchProcess:  # pragma: no cover
            pass
    return total


def main(argv=None) -> int:
    from baselines.path_space_filtering import PathSpaceFiltering
    from estimators.path_reuse import SMISExact, SMISPractical
    from transport.path_reuse_pass import trace_reuse_pass
    from transport.progressive import PassTimer, pass_seed
    from transport.scene import load_scene

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scene", default="pr_cbox")
    ap.add_argument("--res", type=int, default=256)
    ap.add_argument("--reps", type=int, default=2)
    ap.add_argument("--caps", type=int, nargs="+", default=[16, 32])
    ap.add_argument("--json", type=Path, default=None)
    ap.add_argument("--methods", nargs="+", default=None, help="subset of the method keys (e.g. psf smis_exact)")
    a = ap.parse_args(argv)

    sc = load_scene(ROOT / "scenes" / "path_reuse" / f"{a.scene}.xml",
                    params={"width": str(a.res), "height": str(a.res)})
    methods = {("psf/all", 0): PathSpaceFiltering()}        # every in-ball neighbour (cap 0 = none)
    for cap in a.caps:
        methods[("psf", cap)] = PathSpaceFiltering(max_neighbours=cap)
        methods[("smis_practical", cap)] = SMISPractical(max_neighbours=cap)
        methods[("smis_exact", cap)] = SMISExact(max_neighbours=cap)
        methods[("smis_practical/groups", cap)] = SMISPractical(max_neighbours=cap, neighbourhood="groups")
        methods[("smis_exact/groups", cap)] = SMISExact(max_neighbours=cap, neighbourhood="groups")
        methods[("psf/groups", cap)] = PathSpaceFiltering(max_neighbours=cap, neighbourhood="groups")
    if a.methods:
        methods = {k: m for k, m in methods.items() if k[0] in a.methods}
    states = {k: m.prepare(sc, 0, PassTimer()) for k, m in methods.items()}
    t1, t2, c1, c2 = [], defaultdict(list), [], defaultdict(list)
    counters = defaultdict(lambda: defaultdict(float))
    # Warm-up pass (thread pool, tracer, emitter tables) not timed.
    # Warm-up (compiled kernels loaded from the cache, pool forked) on a pass-1 of its own.
    rec, _ = trace_reuse_pass(sc, pass_seed(99, 0).spawn(2)[0])
    for key, m in methods.items():
        m.image_from_records(sc, states[key], rec, 0, np.random.default_rng(0), defaultdict(float), PassTimer())
    for k in range(a.reps):
        s_trace, s_gather = pass_seed(0, k).spawn(2)
        t0, u0 = time.perf_counter(), _cpu()
        rec, _ = trace_reuse_pass(sc, s_trace)
        t1.append(time.perf_counter() - t0)
        c1.append(_cpu() - u0)
        for key, m in methods.items():
            t0, u0 = time.perf_counter(), _cpu()
            m.image_from_records(sc, states[key], rec, k, np.random.default_rng(s_gather), counters[key], PassTimer())
            t2[key].append(time.perf_counter() - t0)
            c2[key].append(_cpu() - u0)
    p1, u1 = float(np.median(t1)), float(np.median(c1))
    rows = []
    print(f"scene {a.scene} {a.res}x{a.res}, {a.reps} passes, load average {os.getloadavg()[0]:.1f}")
    print(f"pass 1 (trace): {p1:.3f} s wall, {u1:.3f} s CPU")
    print(f"{'method':22s} {'cap':>4s} {'pass 2 [s]':>10s} {'CPU [s]':>8s} {'ratio':>6s} {'CPU ratio':>9s} "
          f"{'|S_i|':>6s} {'pairs/px':>9s} {'pdf/px':>7s} {'shadow/px':>9s}")
    npx = a.res * a.res * a.reps
    for key in methods:
        p2, u2 = float(np.median(t2[key])), float(np.median(c2[key]))
        c = counters[key]
        row = dict(method=key[0], cap=key[1], pass1_s=p1, pass2_s=p2, ratio=p2 / p1, pass1_cpu_s=u1,
                   pass2_cpu_s=u2, cpu_ratio=u2 / u1,
                   pairs_per_px=c.get("smis_pairs", 0) / npx, pdf_evals_per_px=c.get("smis_pdf_evals", 0) / npx,
                   shadow_rays_per_px=c.get("shadow_rays", 0) / npx, neighbours_per_px=c["neighbours"] / npx)
        rows.append(row)
        print(f"{key[0]:22s} {key[1]:4d} {p2:10.3f} {u2:8.3f} {p2 / p1:6.2f} {u2 / u1:9.2f} "
              f"{row['neighbours_per_px']:6.1f} {row['pairs_per_px']:9.1f} "
              f"{row['pdf_evals_per_px']:7.1f} {row['shadow_rays_per_px']:9.1f}")
    if a.json is not None:
        a.json.parent.mkdir(parents=True, exist_ok=True)
        a.json.write_text(json.dumps(dict(scene=a.scene, res=a.res, reps=a.reps, machine=platform.node(),
                                          cpus=os.cpu_count(), load=os.getloadavg()[0], rows=rows), indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
