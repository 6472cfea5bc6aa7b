"""A thread pool for path reuse's pass-2 kernels (numba releases the GIL), and how work is cut.

``transport.parallel.run_blocks`` maps over a scene's blocks (``fn(scene, *args)``); these kernels
take no scene, so they keep this small map of their own on the same worker count.
"""
from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor

import numpy as np

from ..parallel import default_workers

__all__ = ["run_threads", "executor", "spans", "parts"]

_POOL: dict[int, ThreadPoolExecutor] = {}


def run_threads(fn, arg_list, workers: int | None = None) -> list:
    """``[fn(*args) for args in arg_list]`` on ``default_workers()`` threads, results in order."""
    workers = default_workers() if workers is None else workers
    if workers <= 1 or len(arg_list) <= 1:
        return [fn(*a) for a in arg_list]
    pool = executor(workers)
    return [f.result() for f in [pool.submit(fn, *a) for a in arg_list]]


def executor(workers: int) -> ThreadPoolExecutor:
    """The shared pool of ``workers`` threads (created on first use)."""
    pool = _POOL.get(workers)
    if pool is None:
        pool = _POOL[workers] = ThreadPoolExecutor(workers)
    return pool


def spans(n: int, parts: int) -> list[tuple[int, int]]:
    """``[0, n)`` cut into ``parts`` consecutive non-empty spans of about equal length."""
    b = np.linspace(0, n, parts + 1).astype(np.int64)
    return [(int(b[i]), int(b[i + 1])) for i in range(parts) if b[i + 1] > b[i]]


def parts(n: int, per: int = 4096) -> int:
    """How many parts ``n`` work items are cut into: about ``per`` each, at most 4 per worker."""
    w = default_workers()
    return max(1, min(4 * w, -(-n // per))) if w > 1 else 1
