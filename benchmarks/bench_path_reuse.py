"""Pass-2 cost of the path-reuse methods against pass 1 (the path-tracing pass), per scene.

Pass 1 traces one path per pixel (the records); pass 2 is each method's gather and combination
from the same records. Prints, per method and neighbour cap, the median wall and CPU seconds of
pass 2 over ``--reps`` passes, their ratio to pass 1, and per pixel the neighbours, SMIS pairs,
technique pdf evaluations and shadow rays; ``--json`` writes the same rows with the machine's
load, so numbers are never quoted without their conditions.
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
    """CPU seconds of this process (all threads, ``time.process_time``: finer than the 10 ms
    ticks of ``psutil``) and of its live children (forked block workers)."""
    import psutil
    me = psutil.Process()
    total = time.process_time()
    for c in me.children(recursive=True):
        try:
            total += sum(c.cpu_times()[:2])
        except psutil.NoSuchProcess:  # pragma: no cover
            pass
    return total


def _pt_pass_seconds(scene, reps: int) -> tuple[float, float]:
    """Median wall and CPU seconds of the path tracer's one-sample-per-pixel pass (the ``pt``
    method's ``render_pass``), after one untimed warm-up pass."""
    from baselines.pt import render_pt_pass
    from transport.progressive import pass_seed
    render_pt_pass(scene, pass_seed(98, 0), spp=1)
    wall, cpu = [], []
    for k in range(reps):
        t0, u0 = time.perf_counter(), _cpu()
        render_pt_pass(scene, pass_seed(1, k), spp=1)
        wall.append(time.perf_counter() - t0)
        cpu.append(_cpu() - u0)
    return float(np.median(wall)), float(np.median(cpu))


def _best(fn, reps):
    """Smallest wall seconds of ``reps`` calls of ``fn`` and its last result."""
    best, out = np.inf, None
    for _ in range(reps):
        t0 = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t0)
    return best, out


def breakdown(sc, cap: int, reps: int) -> list[dict]:
    """Stage times of grouped SMIS pass 2 (practical and exact) on one pass's records: the
    clusters, the record set-up, each kernel on one thread over all groups (technique terms and
    denominators, shadow rays in Embree packets, numerators) and the whole of ``smis_groups`` on
    every worker; best of ``reps``. Returns one row per variant and stage."""
    from estimators.path_reuse import SMISExact, group_sample_masks
    from estimators.path_reuse_groups import _groups_den, _groups_num, smis_groups
    from transport.path_reuse.bsdf_terms import PassTwoRecords
    from transport.path_reuse.pass1 import SceneBSDF, trace_reuse_pass
    from transport.path_reuse.records import build_clusters
    from transport.path_reuse.shadow_rays import groups_visibility
    from transport.progressive import PassTimer, pass_seed

    bsdf = SceneBSDF(sc)
    rec, _ = trace_reuse_pass(sc, pass_seed(5, 0).spawn(2)[0])
    m = SMISExact(max_neighbours=cap, neighbourhood="groups")
    r = m.radius(sc, rec, 0)
    t_cl, M = _best(lambda: build_clusters(rec.x, rec.valid, r, cap=cap, rng=np.random.default_rng(0),
                                           key=m.group_key(rec)), reps)
    t_rec, C = _best(lambda: PassTwoRecords(rec, bsdf), reps)
    npx = len(rec)
    G, K = M.shape
    rows = []
    for exact in (False, True):
        shared = np.ascontiguousarray(group_sample_masks(rec, exact)[1])

        def terms():
            Q, QD, BD, FQ = np.zeros((G, K, K)), np.zeros((G, K)), np.zeros((G, K, K)), np.empty((G, K, K, 3))
            ev = _groups_den(0, G, 0, M, shared, C.z_tr, C.x, C.n_s, C.wi, C.t, C.bsdf, C.z, C.z_ng, C.pdf_wi,
                             C.cos_i, C.frame, C.wo_loc, C.kinds, C.B, Q, QD, BD, FQ)
            return Q, QD, BD, FQ, ev
        t_den, (Q, QD, BD, FQ, ev) = _best(terms, reps)
        t_vis, rays = 0.0, 0
        if exact:
            P = sc.tracer.packets
            Q0 = Q.copy()

            def vis():
                Q[...] = Q0
                return groups_visibility(0, G, 0, Q, Q.reshape(-1), M, C.x, C.n_g, C.z, C.z_ng, np.uint64(P.fn),
                                         np.uint64(P.handle), *P.buffers(), np.empty(8, np.int64))
            t_vis, rays = _best(vis, reps)

        def num():
            out = np.zeros((npx, 3))
            return _groups_num(0, G, 0, M, shared, C.z_tr, exact, C.x, C.n_s, C.wo, C.wi, C.t, C.f_wi, C.bsdf, C.z,
                               C.z_ng, C.z_bsdf, C.z_fr, C.nee_lo, C.nee_w, C.cont_lo, C.cont_L, C.L_hat, C.z_Rc, C.frame,
                               C.kinds, C.albedo, C.B, Q, QD, BD, FQ, out, np.zeros((G, K)),
                               np.empty((G * K * K, 3), np.int64))
        t_num, (pairs, _) = _best(num, reps)

        def per_part_arrays():
            # The schedule before _groups_fused: each part's (groups, K, K) arrays through the three
            # kernels on a pool thread (the same sums).
            from transport.parallel import default_workers, run_threads
            from transport.path_reuse.threads import spans
            out = np.zeros((npx, 3))

            def part(g0, g1):
                B, Mb = g1 - g0, M[g0:g1]
                Qp, QDp, BDp, FQp = np.zeros((B, K, K)), np.zeros((B, K)), np.zeros((B, K, K)), np.empty((B, K, K, 3))
                _groups_den(0, B, 0, Mb, shared, C.z_tr, C.x, C.n_s, C.wi, C.t, C.bsdf, C.z, C.z_ng, C.pdf_wi,
                            C.cos_i, C.frame, C.wo_loc, C.kinds, C.B, Qp, QDp, BDp, FQp)
                if exact:
                    P = sc.tracer.packets
                    groups_visibility(0, B, 0, Qp, Qp.reshape(-1), Mb, C.x, C.n_g, C.z, C.z_ng, np.uint64(P.fn),
                                      np.uint64(P.handle), *P.buffers(), np.empty(8, np.int64))
                return _groups_num(0, B, 0, Mb, shared, C.z_tr, exact, C.x, C.n_s, C.wo, C.wi, C.t, C.f_wi, C.bsdf,
                                   C.z, C.z_ng, C.z_bsdf, C.z_fr, C.nee_lo, C.nee_w, C.cont_lo, C.cont_L, C.L_hat, C.z_Rc,
                                   C.frame, C.kinds, C.albedo, C.B, Qp, QDp, BDp, FQp, out, np.zeros((B, K)),
                                   np.empty((B * K * K, 3), np.int64))
            w = default_workers()
            return run_threads(part, spans(G, min(4 * max(w, 2), -(-G // (128 if exact else 256)))), w)
        t_old, _ = _best(per_part_arrays, reps)
        occ = sc.tracer if exact else None
        t_all, _ = _best(lambda: smis_groups(rec, M, bsdf, exact=exact, occluded=occ, shared=shared,
                                             out=np.zeros((npx, 3))), reps)
        name = "smis_exact/groups" if exact else "smis_practical/groups"
        for stage, t, count in (("clusters (1 thread)", t_cl, G), ("records (all workers)", t_rec, npx),
                                ("terms (1 thread)", t_den, int(ev)), ("shadow rays (1 thread)", t_vis, int(rays)),
                                ("numerators (1 thread)", t_num, int(pairs)),
                                ("per-part arrays (all workers)", t_old, 0),
                                ("smis_groups (all workers)", t_all, 0)):
            rows.append(dict(method=name, cap=cap, stage=stage, seconds=t, items=count,
                             items_per_px=count / npx, ns_per_item=1e9 * t / count if count else None,
                             ns_per_px=1e9 * t / npx))
    return rows


def _write_json(a, rows, argv) -> None:
    """The rows, the machine and the command, to ``--json`` (when given)."""
    if a.json is None:
        return
    a.json.parent.mkdir(parents=True, exist_ok=True)
    a.json.write_text(json.dumps(dict(scene=a.scene, res=a.res, reps=a.reps, machine=platform.node(),
                                      cpus=os.cpu_count(), load=os.getloadavg()[0], rows=rows,
                                      command=" ".join(["benchmarks/bench_path_reuse.py"] + list(argv or []))),
                                 indent=1))


def main(argv=None) -> int:
    from baselines.path_space_filtering import PathSpaceFiltering
    from estimators.path_reuse import SMISExact, SMISPractical
    from transport.path_reuse.pass1 import trace_reuse_pass
    from transport.progressive import PassTimer, pass_seed
    from transport.scene import load_scene

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scene", default="pr_cbox")
    ap.add_argument("--res", type=int, default=256)
    ap.add_argument("--reps", type=int, default=2)
    ap.add_argument("--caps", type=int, nargs="+", default=[16, 32])
    ap.add_argument("--json", type=Path, default=None)
    ap.add_argument("--methods", nargs="+", default=None, help="subset of the method keys (e.g. psf smis_exact)")
    ap.add_argument("--breakdown", action="store_true",
                    help="stage times of grouped SMIS pass 2 (breakdown()) at each cap instead")
    a = ap.parse_args(argv)

    sc = load_scene(ROOT / "scenes" / "path_reuse" / f"{a.scene}.xml",
                    params={"width": str(a.res), "height": str(a.res)})
    if a.breakdown:
        breakdown(sc, a.caps[0], 1)                              # warm-up: kernels, pools, tracer
        pt_wall, pt_cpu = _pt_pass_seconds(sc, a.reps)
        # The same pass on one thread: the unit of the one-thread stage times.
        os.environ["CMIS_WORKERS"], before = "1", os.environ.get("CMIS_WORKERS")
        try:
            pt_one, _ = _pt_pass_seconds(sc, a.reps)
        finally:
            os.environ.pop("CMIS_WORKERS") if before is None else os.environ.__setitem__("CMIS_WORKERS", before)
        from transport.path_reuse.pass1 import trace_reuse_pass
        from transport.progressive import pass_seed
        pt_rays = trace_reuse_pass(sc, pass_seed(5, 0).spawn(2)[0])[1].rays / a.res ** 2
        rows = [row for cap in a.caps for row in breakdown(sc, cap, a.reps)]
        print(f"scene {a.scene} {a.res}x{a.res}, best of {a.reps}, load average {os.getloadavg()[0]:.1f}; "
              f"PT pass (1 spp): all workers {pt_wall:.4f} s wall = {1e9 * pt_wall / a.res ** 2:.0f} ns/px, "
              f"one thread {pt_one:.4f} s = {1e9 * pt_one / a.res ** 2:.0f} ns/px; pass 1 rays {pt_rays:.2f}/px")
        print(f"{'method':22s} {'cap':>4s} {'stage':30s} {'ms':>8s} {'ns/px':>7s} {'items/px':>8s} {'ns/item':>8s} "
              f"{'/PT pass':>8s}")
        for r in rows:
            r["pt_pass_s"], r["pt_pass_one_thread_s"], r["pass1_rays_per_px"] = pt_wall, pt_one, pt_rays
            # One-thread stages against the one-thread PT pass, all-worker ones against all workers.
            r["ratio_to_pt_pass"] = r["seconds"] / (pt_wall if "all workers" in r["stage"] else pt_one)
            ni = f"{r['ns_per_item']:8.1f}" if r["ns_per_item"] else f"{'':8s}"
            print(f"{r['method']:22s} {r['cap']:4d} {r['stage']:30s} {1e3 * r['seconds']:8.2f} {r['ns_per_px']:7.0f} "
                  f"{r['items_per_px']:8.2f} {ni} {r['ratio_to_pt_pass']:8.2f}")
        _write_json(a, rows, argv)
        return 0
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
    stages = defaultdict(lambda: defaultdict(list))     # per method: the renderer's timer phases
    counters = defaultdict(lambda: defaultdict(float))
    # Warm-up (compiled kernels loaded from the cache, thread pool, tracer) on a pass 1 of its own.
    rec, _ = trace_reuse_pass(sc, pass_seed(99, 0).spawn(2)[0])
    for key, m in methods.items():
        m.image_from_records(sc, states[key], rec, 0, np.random.default_rng(0), defaultdict(float), PassTimer())
    pt_wall, pt_cpu = _pt_pass_seconds(sc, a.reps)
    for k in range(a.reps):
        s_trace, s_gather = pass_seed(0, k).spawn(2)
        t0, u0 = time.perf_counter(), _cpu()
        rec, _ = trace_reuse_pass(sc, s_trace)
        t1.append(time.perf_counter() - t0)
        c1.append(_cpu() - u0)
        for key, m in methods.items():
            t0, u0, timer = time.perf_counter(), _cpu(), PassTimer()
            m.image_from_records(sc, states[key], rec, k, np.random.default_rng(s_gather), counters[key], timer)
            t2[key].append(time.perf_counter() - t0)
            c2[key].append(_cpu() - u0)
            for phase, sec in timer.times.items():
                stages[key][phase].append(sec)
    p1, u1 = float(np.median(t1)), float(np.median(c1))
    rows = []
    print(f"scene {a.scene} {a.res}x{a.res}, {a.reps} passes, load average {os.getloadavg()[0]:.1f}")
    print(f"pass 1 (trace): {p1:.3f} s wall, {u1:.3f} s CPU; a path-tracing pass (1 spp): {pt_wall:.3f} s wall, "
          f"{pt_cpu:.3f} s CPU")
    print(f"{'method':22s} {'cap':>4s} {'pass 2 [s]':>10s} {'CPU [s]':>8s} {'ratio':>6s} {'CPU ratio':>9s} "
          f"{'/PT pass':>8s} {'CPU/PT':>7s} {'us/px':>6s} {'|S_i|':>6s} {'pairs/px':>9s} {'pdf/px':>7s} "
          f"{'shadow/px':>9s} {'gather/PT':>9s}")
    npx = a.res * a.res * a.reps
    for key in methods:
        p2, u2 = float(np.median(t2[key])), float(np.median(c2[key]))
        c = counters[key]
        row = dict(method=key[0], cap=key[1], pass1_s=p1, pass2_s=p2, ratio=p2 / p1, pass1_cpu_s=u1,
                   pass2_cpu_s=u2, cpu_ratio=u2 / u1, pt_pass_s=pt_wall, pt_pass_cpu_s=pt_cpu,
                   ratio_to_pt_pass=p2 / pt_wall, cpu_ratio_to_pt_pass=u2 / pt_cpu,
                   pass2_us_per_px=1e6 * p2 / (a.res * a.res),
                   pairs_per_px=c.get("smis_pairs", 0) / npx, pdf_evals_per_px=c.get("smis_pdf_evals", 0) / npx,
                   shadow_rays_per_px=c.get("shadow_rays", 0) / npx, neighbours_per_px=c["neighbours"] / npx,
                   stages_s={ph: float(np.median(v)) for ph, v in stages[key].items()})
        # Pass 2 split into the renderer's phases (gather: neighbour table or groups; the rest).
        row["stage_ratio_to_pt_pass"] = {ph: v / pt_wall for ph, v in row["stages_s"].items()}
        rows.append(row)
        print(f"{key[0]:22s} {key[1]:4d} {p2:10.3f} {u2:8.3f} {p2 / p1:6.2f} {u2 / u1:9.2f} "
              f"{row['ratio_to_pt_pass']:8.2f} {row['cpu_ratio_to_pt_pass']:7.2f} {row['pass2_us_per_px']:6.2f} "
              f"{row['neighbours_per_px']:6.1f} {row['pairs_per_px']:9.1f} "
              f"{row['pdf_evals_per_px']:7.1f} {row['shadow_rays_per_px']:9.1f} "
              f"{row['stage_ratio_to_pt_pass'].get('gather', 0.0):9.2f}")
    _write_json(a, rows, argv)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
