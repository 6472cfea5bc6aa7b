"""The project's one pool: independent blocks of work on every core, as threads or forked workers.

Wavefront blocks are independent (each has its own random stream), so results never depend on the
schedule. Threads are cheap and share the scene, but numpy work between Embree calls holds the GIL
for its many small operations; forked workers scale across cores without it. A forked worker
inherits the scene at pool creation (no pickling) and rebuilds its own Embree scene lazily.

* :func:`run_blocks` ``(scene, fn, arg_list)``: blocks of one scene, threads or processes;
* :func:`run_threads` ``(fn, arg_list)``: calls on the shared thread pool (compiled kernels that
  release the GIL), in order; a call made from a pool thread runs inline, so nesting never
  deadlocks;
* :func:`thread_pool` the shared executor itself, for callers that pipeline with ``submit``.

``CMIS_PARALLEL=threads|processes`` (:func:`default_mode`) and ``CMIS_WORKERS=N``
(:func:`default_workers`) choose the defaults; the harness sets ``CMIS_WORKERS=1`` inside a job
when it runs one job per core.
"""
from __future__ import annotations

import multiprocessing as mp
import os
import threading
from concurrent.futures import ProcessPoolExecutor, ThreadPoolExecutor

__all__ = ["run_blocks", "run_threads", "thread_pool", "on_pool_thread", "default_workers", "default_mode",
           "shutdown"]

_THREADS: dict[int, ThreadPoolExecutor] = {}
_LOCK = threading.Lock()
_ON_POOL = threading.local()        # .active is True on the shared pool's threads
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
    pass 1) prefer threads: no pickling of results, and faster (``benchmarks/bench_pt.py``
    measures both). Numpy-heavy work keeps forked workers: there the GIL serialises threads."""
    fallback = prefer or ("processes" if "fork" in mp.get_all_start_methods() else "threads")
    mode = os.environ.get("CMIS_PARALLEL", fallback)
    if mode not in ("threads", "processes"):
        raise ValueError(f"CMIS_PARALLEL must be 'threads' or 'processes', got {mode!r}")
    return mode


def _mark_pool_thread():
    _ON_POOL.active = True


def thread_pool(workers: int | None = None) -> ThreadPoolExecutor:
    """The shared thread pool of ``workers`` threads (default :func:`default_workers`), made once.

    Do not block on its futures from one of its own threads (use :func:`run_threads`, which runs
    such calls inline)."""
    workers = default_workers() if workers is None else max(1, int(workers))
    with _LOCK:
        pool = _THREADS.get(workers)
        if pool is None:
            pool = _THREADS[workers] = ThreadPoolExecutor(
                workers, thread_name_prefix="cmis", initializer=_mark_pool_thread)
    return pool


def on_pool_thread() -> bool:
    """True when called from a thread of the shared pool."""
    return getattr(_ON_POOL, "active", False)


def run_threads(fn, arg_list, workers: int | None = None) -> list:
    """``[fn(*args) for args in arg_list]`` on the shared thread pool, results in order.

    Serial for one worker, one item, or when already on a pool thread (no nested deadlock)."""
    workers = default_workers() if workers is None else max(1, int(workers))
    if workers <= 1 or len(arg_list) <= 1 or on_pool_thread():
        return [fn(*a) for a in arg_list]
    pool = thread_pool(workers)
    return [f.result() for f in [pool.submit(fn, *a) for a in arg_list]]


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
        scene.tracer  # build once, before the threads race for it
        return run_threads(fn, [(scene, *args) for args in arg_list], workers)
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
