"""Run independent blocks of work on both cores: threads or forked worker processes.

Wavefront blocks are independent (each has its own random stream), so results never depend on the
schedule. Threads are cheap and share the scene, but numpy work between Embree calls holds the GIL
for its many small operations; forked workers scale across cores without it. A forked worker
inherits the scene at pool creation (no pickling) and rebuilds its own Embree scene lazily.

``CMIS_PARALLEL=threads|processes`` (default: processes where ``fork`` exists, threads for callers
whose per-lane work is compiled, see :func:`default_mode`) and ``CMIS_WORKERS=N`` choose the default; the harness sets
``CMIS_WORKERS=1`` inside a job when it runs one job per core.
"""
from __future__ import annotations

import multiprocessing as mp
import os
from concurrent.futures import ProcessPoolExecutor, ThreadPoolExecutor

__all__ = ["run_blocks", "default_workers", "default_mode", "shutdown"]

_THREADS: dict[int, ThreadPoolExecutor] = {}
_PROCS: dict[int, tuple] = {}        # 0 -> (scene, executor, workers, cached attribute names)
_WORKER_SCENE = None


def default_workers() -> int:
    env = os.environ.get("CMIS_WORKERS")
    if env:
        return max(1, int(env))
    try:  # the cores this process may run on (a pinned harness worker gets one)
        cores = len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - not Linux
        cores = os.cpu_count() or 1
    return max(1, min(cores, 8))


def default_mode(prefer: str | None = None) -> str:
    """``CMIS_PARALLEL`` if set, else ``prefer``, else forked workers where the platform has fork.

    Callers whose per-lane work is compiled and releases the GIL (the path tracer, path reuse's
    pass 1) prefer threads: no pickling of results, and measured faster (benchmarks/bench_pt.py:
    1.6-1.8 vs 1.3-1.5 M samples/s; path reuse's pass 1 at 256²: 0.06 vs 0.11 s). Numpy-heavy
    work (the spectral tracer) keeps forked workers: there the GIL serialises threads."""
    fallback = prefer or ("processes" if "fork" in mp.get_all_start_methods() else "threads")
    mode = os.environ.get("CMIS_PARALLEL", fallback)
    if mode not in ("threads", "processes"):
        raise ValueError(f"CMIS_PARALLEL must be 'threads' or 'processes', got {mode!r}")
    return mode


def _init_worker(scene):
    global _WORKER_SCENE
    scene._tracer = None  # the parent's Embree scene is not usable after fork
    _WORKER_SCENE = scene
    os.environ["CMIS_WORKERS"] = "1"


def _call(fn, args):
    return fn(_WORKER_SCENE, *args)


def run_blocks(scene, fn, arg_list, *, workers: int | None = None, mode: str | None = None) -> list:
    """``[fn(scene, *args) for args in arg_list]``, in parallel, results in order.

    ``fn`` must be a module-level function (picklable) when ``mode == "processes"``.
    """
    workers = default_workers() if workers is None else max(1, int(workers))
    mode = default_mode() if mode is None else mode
    if workers == 1 or len(arg_list) <= 1:
        return [fn(scene, *args) for args in arg_list]
    if mode == "threads":
        pool = _THREADS.get(workers)
        if pool is None:
            pool = _THREADS[workers] = ThreadPoolExecutor(workers)
        scene.tracer  # build once, before the threads race for it
        return [f.result() for f in [pool.submit(fn, scene, *args) for args in arg_list]]
    # One process pool at a time, bound to the scene it was forked with (a sweep moves on to the
    # next scene and the old workers go away).
    # Workers are re-forked when the scene has gained cached data since (e.g. its spectral view),
    # so they never have to build it themselves.
    cached = frozenset(k for k, v in scene.__dict__.items() if v is not None)
    entry = _PROCS.get(0)
    if entry is None or entry[0] is not scene or entry[2] != workers or entry[3] != cached:
        if entry is not None:
            entry[1].shutdown(cancel_futures=True)
        ex = ProcessPoolExecutor(workers, mp_context=mp.get_context("fork"), initializer=_init_worker,
                                 initargs=(scene,))
        entry = _PROCS[0] = (scene, ex, workers, cached)
    return [f.result() for f in [entry[1].submit(_call, fn, args) for args in arg_list]]


def shutdown():
    for pool in _THREADS.values():
        pool.shutdown()
    _THREADS.clear()
    for _, ex, *_ in _PROCS.values():
        ex.shutdown(cancel_futures=True)
    _PROCS.clear()
