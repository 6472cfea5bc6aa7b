"""``cmis-bench``: the benchmark's command line (one verb per stage, asv style).

Verbs::

    cmis-bench list                 scenes of the manifests and registered methods
    cmis-bench refs                 render (or load from cache) the Mitsuba references
    cmis-bench sweep                run every missing job of a profile into the results store
    cmis-bench report               write results/ from the store
    cmis-bench bench                the Fig. 2 study + refs + sweep + report (what `make bench` runs)
    cmis-bench compile              compile (or load from numba's disk cache) every compiled kernel

Errors in the user's request (unknown scene or method, a method that does not apply to a scene, a
malformed manifest, a bad flag value, a scene that cannot be loaded, an unreachable scheduler, a
store that cannot be written) print one line and exit with status 2, before any work starts; any
other failure prints one line too (status 1). ``-v`` shows the traceback.
"""
from __future__ import annotations

import argparse
import importlib
import importlib.util
import logging
import sys
import time
import traceback
from pathlib import Path

from .mitsuba_backend import backend, check
from . import coverage, oneoff

log = logging.getLogger("cmis_bench")

REPO = Path(__file__).resolve().parent.parent
EXIT_USAGE = 2
REPORT_RESERVE_S = 60  # bench: seconds kept for the report after the sweep's last job starts


def _load_deps(spec: str | None):
    from .runner import Deps
    if not spec:
        return Deps()
    mod, _, attr = spec.partition(":")
    return getattr(importlib.import_module(mod), attr or "DEPS")


def _add_common(p: argparse.ArgumentParser, *, selection: bool = True, run: bool = True) -> None:
    p.add_argument("--profile", default="quick",
                   help="profile of the manifests: 'quick' (minutes, default) or 'paper' (hours)")
    p.add_argument("--scenes-dir", type=Path, default=REPO / "scenes",
                   help="directory of the scene manifests (default: %(default)s)")
    p.add_argument("--store", type=Path, default=REPO / "cache" / "store",
                   help="results store directory (default: %(default)s)")
    p.add_argument("-v", "--verbose", action="count", default=0, help="more logging (-vv: debug)")
    p.add_argument("-q", "--quiet", action="store_true", help="warnings and errors only")
    p.add_argument("--deps", help=argparse.SUPPRESS)  # tests: "module:DEPS" dependency injection
    if selection:
        p.add_argument("--scene", action="append", metavar="NAME",
                       help="only this scene (repeatable); default: every scene of the profile")
        p.add_argument("--method", action="append", metavar="NAME",
                       help="only this method (repeatable); default: the methods each scene lists")
        p.add_argument("--application", action="append", metavar="APP",
                       help="only scenes of this application (a harness/apps/<APP>.py; "
                            "repeatable)")
        p.add_argument("--seeds", type=int, help="seeds per method and budget (override; >= 3 "
                                                 "for error bars)")
        p.add_argument("--root-seed", type=int, help="root of every job's seed (default 0)")
        p.add_argument("--resolution", type=int, nargs=2, metavar=("W", "H"),
                       help="override every scene's resolution")
        p.add_argument("--samples", type=int, nargs="+", metavar="N",
                       help="override the equal-sample budgets")
        p.add_argument("--seconds", type=float, nargs="+", metavar="S",
                       help="override the equal-time budgets")
        p.add_argument("--reference-spp", type=int, help="override the reference spp")
        p.add_argument("--budget-kind", choices=("samples", "seconds"),
                       help="only equal-sample ('samples') or only equal-time ('seconds') budgets")
    if run:
        p.add_argument("--jobs", "-j", type=int,
                       help="local worker processes (default, or 0: profiles.toml, else the "
                            "core count); equal-time jobs use at most one per core")
        p.add_argument("--scheduler", metavar="ADDRESS",
                       help="run on a Dask distributed scheduler (e.g. tcp://host:8786) instead "
                            "of the local pool")
        p.add_argument("--no-progress", action="store_true", help="no progress bar")
        p.add_argument("--keep-failed", action="store_true",
                       help="do not rerun jobs whose stored row failed")
        p.add_argument("--time-limit", type=float, metavar="MIN",
                       help="start no new job after MIN minutes (bench: default the profile's "
                            "time_limit_minutes); a rerun does the rest")
        p.add_argument("--job-timeout", type=float, metavar="S",
                       help="fail an equal-sample job that cannot finish its budget within S "
                            "seconds (checked after every pass; default: no limit)")
        p.add_argument("--dry-run", action="store_true",
                       help="print the plan (jobs, planned time) and run nothing")
        p.add_argument("--calibrate", action="store_true",
                       help="with --dry-run: time one small render per scene x method for the "
                            "estimate")


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog="cmis-bench",
        description="Benchmark harness of 'Continuous Multiple Importance Sampling' (West et al. "
                    "2020): equal-sample and equal-time sweeps against Mitsuba 3 references, a "
                    "resumable results store, SMAPE tables and plots under results/.",
        epilog="Examples: cmis-bench list; cmis-bench sweep --profile quick --scene cbox_diffuse "
               "-j 2; cmis-bench report; cmis-bench sweep --scheduler tcp://head:8786")
    sub = ap.add_subparsers(dest="command", required=True, metavar="COMMAND")
    p = sub.add_parser("backend", help="probe Mitsuba's LLVM backend (installing libllvm19 when "
                       "root) and print the variant references use; exit 1 on the scalar fallback")
    _add_common(p, selection=False, run=False)
    p.add_argument("--prefix", default="", help="text before each printed line")
    p = sub.add_parser("list", help="list scenes and registered methods")
    _add_common(p, selection=False, run=False)
    p = sub.add_parser("refs", help="render or load the Mitsuba references of the selected scenes")
    _add_common(p, run=False)
    p = sub.add_parser("sweep", help="run the missing jobs (scene x method x budget x seed)")
    _add_common(p)
    p = sub.add_parser("report", help="write tables and figures under results/ from the store")
    _add_common(p, selection=False, run=False)
    p.add_argument("--results", type=Path, default=REPO / "results",
                   help="output directory (default: %(default)s)")
    p.add_argument("--no-figures", action="store_true", help="tables only")
    p.add_argument("--page-budgets", choices=("all", "largest"), default="all",
                   help="renders in the HTML page's viewer: every budget, or only the largest "
                        "equal-sample and equal-time budget (a smaller page; default: %(default)s)")
    p.add_argument("--allow-empty", action="store_true",
                   help="write a report even from an empty or missing store (never over an "
                        "existing report)")
    p = sub.add_parser("claims", help="results/CLAIMS.md: the paper's claims with verdicts from the store")
    _add_common(p, selection=False, run=False)
    p.add_argument("--results", type=Path, default=REPO / "results",
                   help="output directory (default: %(default)s); reads its fig2/fig2.csv")
    p = sub.add_parser("bench", help="Fig. 2 study + refs + sweep + report (make bench)")
    _add_common(p)
    p.add_argument("--results", type=Path, default=REPO / "results",
                   help="output directory (default: %(default)s)")
    p.add_argument("--no-fig2", action="store_true", help="skip the Fig. 2 study")
    p = sub.add_parser("compile", help="compile every numba kernel once (make's set-up runs it)")
    _add_common(p, run=False)
    p = sub.add_parser("thresholds", help="check or re-measure scenes/thresholds/*.toml")
    p.add_argument("--update", action="store_true",
                   help="re-measure every check and rewrite the file(s) with fresh provenance")
    p.add_argument("--application", action="append", metavar="APP",
                   help="only scenes/thresholds/APP.toml (repeatable); default: every file")
    p.add_argument("--store", type=Path, default=REPO / "cache" / "threshold_store",
                   help="results store of the measuring renders (default: %(default)s)")
    p.add_argument("-v", "--verbose", action="count", default=0, help="more logging (-vv: debug)")
    p.add_argument("-q", "--quiet", action="store_true", help="warnings and errors only")
    p.add_argument("--deps", help=argparse.SUPPRESS)
    oneoff.add_parsers(sub)       # render / compare: one scene file, no manifest
    coverage.add_parser(sub)      # one-plugin variants against Mitsuba
    return ap


def _setup_logging(args) -> None:
    level = logging.WARNING if args.quiet else (logging.DEBUG if args.verbose > 1 else logging.INFO)
    logging.basicConfig(level=level, format="%(asctime)s %(levelname)s %(name)s: %(message)s",
                        datefmt="%H:%M:%S", stream=sys.stderr)


def _check_run_flags(args) -> None:
    """The flags the manifest does not see, checked before any work starts (ValueError)."""
    if getattr(args, "root_seed", None) is not None and args.root_seed < 0:
        raise ValueError(f"--root-seed must be a non-negative integer, got {args.root_seed}")
    if getattr(args, "jobs", None) is not None and args.jobs < 0:
        raise ValueError(f"--jobs must be >= 1 (or 0 for the default), got {args.jobs}")
    limit = getattr(args, "time_limit", None)
    if limit is not None and not (limit > 0 and limit != float("inf")):
        raise ValueError(f"--time-limit must be a positive number of minutes, got {limit:g} "
                         f"(leave it out for no limit)")
    timeout = getattr(args, "job_timeout", None)
    if timeout is not None and not (timeout > 0 and timeout != float("inf")):
        raise ValueError(f"--job-timeout must be a positive number of seconds, got {timeout:g}")
    if getattr(args, "scheduler", None):
        _check_scheduler(args.scheduler)


SCHEDULER_CONNECT_S = 5.0  # fail fast on a scheduler that does not answer


def _check_scheduler(address: str) -> None:
    """A ``tcp://host:port`` scheduler address that accepts a connection, else ValueError."""
    import socket
    from urllib.parse import urlsplit
    u = urlsplit(address if "://" in address else f"tcp://{address}")
    try:
        port = u.port
    except ValueError:
        port = None
    if u.scheme not in ("tcp", "tls") or not u.hostname or port is None:
        raise ValueError(f"--scheduler {address!r} is not an address of the form "
                         f"tcp://HOST:PORT")
    try:
        socket.create_connection((u.hostname, port), timeout=SCHEDULER_CONNECT_S).close()
    except OSError as e:
        raise ValueError(f"--scheduler {address}: cannot connect "
                         f"({e.strerror or type(e).__name__})") from None


def _check_store_writable(root: Path) -> None:
    """The store directory exists (or can be made) and takes a file, else ValueError."""
    import tempfile
    try:
        root.mkdir(parents=True, exist_ok=True)
        tempfile.TemporaryFile(dir=root).close()
    except OSError as e:
        raise ValueError(f"--store {root} cannot be written: {e.strerror or e}") from None


def _ensure_scene_meshes(scenes_dir: Path) -> None:
    """Write the meshes that scene scripts generate on demand instead of committing them
    (``scenes/make_paper_scenes.py``: ``ensure_meshes()``, a no-op when they are current)."""
    script = Path(scenes_dir) / "make_paper_scenes.py"
    if script.is_file():
        spec = importlib.util.spec_from_file_location("_make_paper_scenes", script)
        module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)
        for path in module.ensure_meshes():
            log.info("generated %s", path)


def _plan(args, deps):
    from .manifest import load_manifests
    from .runner import plan_sweep
    _check_run_flags(args)
    manifest = load_manifests(args.scenes_dir)
    _ensure_scene_meshes(manifest.scenes_dir)
    overrides = {"resolution": args.resolution, "samples": args.samples, "seconds": args.seconds,
                 "reference_spp": args.reference_spp}
    if args.budget_kind == "samples":
        overrides["seconds"] = ()
    elif args.budget_kind == "seconds":
        overrides["samples"] = ()
    plan = plan_sweep(manifest, args.profile, scenes=args.scene, methods=args.method,
                      applications=args.application, seeds=args.seeds, root_seed=args.root_seed,
                      overrides=overrides, deps=deps)
    if plan.errors:  # a scene that cannot be loaded, a method that cannot be made
        more = f" (and {len(plan.errors) - 1} more)" if len(plan.errors) > 1 else ""
        raise ValueError(plan.errors[0].removesuffix("; skipped") + more)
    if not plan.jobs:
        why = f": {plan.warnings[0]}" if plan.warnings else ""
        raise ValueError(f"profile {args.profile!r} gives no job to run{why}")
    return plan


def cmd_backend(args, deps) -> int:
    return check(args.prefix)


def cmd_list(args, deps) -> int:
    from .manifest import load_manifests
    manifest = load_manifests(args.scenes_dir)
    print("Scenes:")
    for e in sorted(manifest.scenes.values(), key=lambda e: (e.application, e.name)):
        methods = ", ".join(e.methods) if e.methods else "(every method of the application)"
        print(f"  {e.name:<24} {e.application:<14} profiles: {', '.join(sorted(e.profiles)):<12} "
              f"methods: {methods}")
    print("Methods:")
    from .registry import application_names
    for app in application_names():
        for m in sorted(deps.methods_for(app), key=lambda m: m.name):
            flags = [m.role] + (["biased"] if m.biased else [])
            if m.baseline_of:
                flags.append(f"vs {m.baseline_of}")
            req = f" requires {sorted(m.requires)}" if m.requires else ""
            print(f"  {m.name:<24} {app:<14} {', '.join(flags)}{req}  {m.description}")
    return 0


def cmd_refs(args, deps) -> int:
    from .runner import ensure_references
    from .store import ResultsStore
    plan = _plan(args, deps)
    _check_store_writable(args.store)
    for w in plan.warnings:
        log.warning(w)
    metas = ensure_references(plan, ResultsStore(args.store), deps=deps)
    n = sum(1 for r in plan.scene_runs if r.methods)
    log.info("references: %d of %d ready", len(metas), n)
    return 0 if len(metas) == n else 1


def cmd_sweep(args, deps) -> int:
    from .runner import run_sweep
    from .store import ResultsStore
    plan = _plan(args, deps)
    if args.dry_run:
        _print_plan(plan, ResultsStore(args.store), args.jobs, deps,
                    calibrate_first=args.calibrate)
        return 0
    _check_store_writable(args.store)
    deadline = None
    limit = args.time_limit
    if limit is None and args.command == "bench":
        limit = plan.time_limit_minutes
    if limit:
        # Leave time for the report after the last job (bench counts from its own start).
        t0 = getattr(args, "_t0", time.monotonic())
        deadline = t0 + 60 * limit - (REPORT_RESERVE_S if args.command == "bench" else 0)
    rows = run_sweep(plan, ResultsStore(args.store), jobs=args.jobs, scheduler=args.scheduler,
                     deps=deps, retry_failed=not args.keep_failed, progress=not args.no_progress,
                     deadline=deadline, job_time_limit=args.job_timeout)
    failed = sum(r["status"] != "ok" for r in rows)
    if failed:
        log.warning("%d job(s) failed; their rows record the error (see results/README.md after "
                    "`cmis-bench report`)", failed)
    return 0


def _print_plan(plan, store, jobs, deps, *, calibrate_first: bool = False) -> None:
    from .runner import available_cores, calibrate, estimate_plan_seconds, estimate_reference_seconds
    workers = jobs or plan.jobs_default or available_cores()
    done = store.keys()
    todo = [j for j in plan.jobs if j.key not in done]
    for w in plan.warnings:
        log.warning(w)
    for e in plan.errors:
        log.error(e)
    print(f"profile {plan.profile!r}: {len(plan.jobs)} job(s), {len(todo)} not in the store, "
          f"{workers} worker(s)")
    for run in plan.scene_runs:
        n = [j for j in plan.jobs if j.scene == run.entry.name]
        w, h = run.settings.resolution
        ref = "cached" if store.reference_problem(run.ref_key) is None else "to render"
        print(f"  {run.entry.name:<26} {w}x{h}  methods: {', '.join(m.name for m in run.methods)}"
              f"  jobs: {len(n)}  reference {run.settings.reference_spp} spp ({ref})")
    cal = calibrate(plan, deps=deps) if calibrate_first else None
    if cal:
        for (scene, method), t in sorted(cal.items()):
            print(f"  calibration {scene:<26} {method:<22} {t * 1e6:8.3f} us per sample and pixel")
    est = estimate_plan_seconds(todo, store, workers, calibration=cal)
    unknown = (f" + {est['unknown_cost_jobs']} equal-sample job(s) of unknown cost"
               if est["unknown_cost_jobs"] else "")
    print(f"planned render time: ~{est['wall_s']:.0f} s (equal-time {est['equal_time_s']:.0f} s "
          f"of budgets, equal-sample ~{est['equal_sample_s']:.0f} s){unknown}")
    ref = estimate_reference_seconds(plan, store)
    total = est["wall_s"] + ref["reference_s"]
    print(f"planned reference time: ~{ref['reference_s']:.0f} s"
          + (f" + {ref['unknown_references']} reference(s) of unknown cost" if ref["unknown_references"] else ""))
    print(f"planned total: ~{total:.0f} s")
    if plan.time_limit_minutes:
        fits = "within" if total <= 60 * plan.time_limit_minutes else "EXCEEDS"
        print(f"profile time limit: {plan.time_limit_minutes:g} min ({fits} it)")


def _check_report_input(args, store) -> None:
    """Refuse to write a report from a missing or empty store (a mistyped --store would otherwise
    overwrite results/ with an empty report), unless --allow-empty; and never replace an existing
    report with an empty one. Damaged rows are named (they are left out of the report)."""
    for path, why in store.damaged():
        log.warning("results store row %s %s: left out of the report (a sweep reruns it)",
                    path.name, why)
    rows = store.rows()
    if any(r.get("profile") == args.profile for r in rows):
        return
    what = ("does not exist" if not store.root.is_dir()
            else f"holds no valid row of profile {args.profile!r}")
    if not getattr(args, "allow_empty", False):
        raise ValueError(f"results store {store.root} {what}; nothing to report (check --store, "
                         f"or pass --allow-empty to write an empty report)")
    if (args.results / "README.md").exists():
        raise ValueError(f"results store {store.root} {what}; refusing to replace the report in "
                         f"{args.results} with an empty one")


def cmd_report(args, deps) -> int:
    from .report import write_reports
    from .store import ResultsStore
    store = ResultsStore(args.store)
    _check_report_input(args, store)
    write_reports(store, args.results, profile=args.profile, figures=not args.no_figures)
    try:
        html = importlib.import_module("harness.html_report")
    except ImportError:
        return 0
    page = html.write_html_report(store, args.results / "index.html", profile=args.profile,
                                  results_dir=args.results, budgets=getattr(args, "page_budgets", "all"))
    log.info("results page: %s", page)
    return 0


COMPILE_RESOLUTION = 8  # pixels per side of the throw-away renders that trigger compilation


def cmd_compile(args, deps) -> int:
    """Render one tiny pass of every (scene, method) of the profile, untimed and discarded.

    numba compiles a kernel for the argument types it is first called with and caches the machine
    code on disk (``__pycache__``). Running the real methods on the real scenes, only smaller,
    compiles exactly the specialisations a sweep uses, once, before any timed or parallel work:
    otherwise every fresh worker process on a cold cache would compile the same kernels (about a
    minute each) inside its first job.
    """
    from .runner import one_pass_budget
    t0 = time.perf_counter()
    plan = _plan(args, deps)
    seen = set()
    for job in plan.jobs:
        params = {**job.params, "width": COMPILE_RESOLUTION, "height": COMPILE_RESOLUTION}
        key = (job.scene_file, tuple(sorted(params.items())), job.method,
               tuple(sorted(job.method_options.items())))
        if key in seen:
            continue
        seen.add(key)
        scene = deps.load_scene(job.scene_file, params)
        renderer = deps.get_method(job.method).make(**job.method_options)
        renderer.render(scene, one_pass_budget(renderer), seed=0)
    log.info("kernels compiled or loaded for %d scene x method pairs in %.0f s", len(seen),
             time.perf_counter() - t0)
    return 0


def cmd_bench(args, deps) -> int:
    t0 = time.perf_counter()
    args._t0 = time.monotonic()
    _plan(args, deps)  # every check (flags, manifests, scenes) before the Fig. 2 study
    _check_store_writable(args.store)
    if not args.no_fig2:
        try:
            fig2 = importlib.import_module("harness.fig2")
        except ImportError as e:
            log.warning("Fig. 2 study skipped: harness.fig2 is not available (%s)", e)
        else:
            log.info("Fig. 2 study -> %s", args.results / "fig2")
            try:
                fig2.run_fig2(args.results / "fig2")
            except Exception as e:  # noqa: BLE001 - the sweep still runs
                log.error("Fig. 2 study failed: %s: %s", type(e).__name__, e)
    cmd_compile(args, deps)  # before any worker process or timed job
    log.info("references + sweep of profile %r", args.profile)
    cmd_sweep(args, deps)  # the sweep renders missing references first
    args.no_figures = False
    cmd_report(args, deps)
    log.info("bench done in %.0f s; see %s", time.perf_counter() - t0, args.results / "README.md")
    return 0


def cmd_thresholds(args, deps) -> int:
    """Parse every thresholds file (names and provenance are checked by the regression tests);
    with ``--update``, re-measure the selected files' checks and rewrite them."""
    from . import thresholds
    files = sorted(thresholds.THRESHOLD_DIR.glob("*.toml"))
    if args.application:
        wanted = {f"{a}.toml" for a in args.application}
        missing = sorted(wanted - {f.name for f in files})
        if missing:
            raise ValueError(f"no thresholds file(s) {missing} in {thresholds.THRESHOLD_DIR}; "
                             f"valid: {[f.stem for f in files]}")
        files = [f for f in files if f.name in wanted]
    for f in files:
        if args.update:
            from .store import ResultsStore
            thresholds.update_file(f, ResultsStore(args.store), log=log.info)
        checks = thresholds.parse_file(f)
        print(f"{f.name}: {len(checks)} check(s) with provenance")
    return 0


NEEDS_REFERENCES = ("refs", "sweep", "bench", "thresholds", "compare", "coverage")


def cmd_claims(args, deps) -> int:
    from .claims import write_claims
    from .store import ResultsStore
    store = ResultsStore(args.store)
    if not any(r.get("profile") == args.profile for r in store.rows()):
        raise ValueError(f"results store {store.root} holds no valid row of profile {args.profile!r}; "
                         f"run `cmis-bench sweep --profile {args.profile}` first (check --store)")
    path = write_claims(store, args.results / "CLAIMS.md", profile=args.profile,
                        fig2_csv=args.results / "fig2" / "fig2.csv")
    log.info("claims: %s", path)
    return 0


COMMANDS = {"backend": cmd_backend, "list": cmd_list, "refs": cmd_refs, "sweep": cmd_sweep,
            "report": cmd_report, "bench": cmd_bench, "compile": cmd_compile,
            "thresholds": cmd_thresholds, "claims": cmd_claims, "render": oneoff.cmd_render,
            "compare": oneoff.cmd_compare, "coverage": coverage.cmd_coverage}


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    _setup_logging(args)
    try:
        if args.command in NEEDS_REFERENCES:  # decide before anything imports Dr.Jit
            try:
                log.info("%s", backend().describe())
            except RuntimeError as e:  # CMIS_MITSUBA_VARIANT=llvm without a working LLVM
                raise ValueError(str(e)) from e
        deps = _load_deps(args.deps)
        return COMMANDS[args.command](args, deps)
    except ValueError as e:  # a bad request: unknown scene/method, malformed manifest, ...
        if args.verbose:
            traceback.print_exc(file=sys.stderr)
        print(f"cmis-bench {args.command}: error: {_one_line(e)}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print("cmis-bench: interrupted; finished jobs are in the store, rerun to resume",
              file=sys.stderr)
        return 130
    except Exception as e:  # noqa: BLE001 - one line; the traceback with -v
        if args.verbose:
            traceback.print_exc(file=sys.stderr)
        print(f"cmis-bench {args.command}: error: {type(e).__name__}: {_one_line(e)} "
              f"(-v shows the traceback)", file=sys.stderr)
        return 1


def _one_line(e: BaseException) -> str:
    lines = str(e).strip().splitlines()
    return " ".join(x.strip() for x in lines[:3]) if lines else type(e).__name__


if __name__ == "__main__":
    sys.exit(main())
