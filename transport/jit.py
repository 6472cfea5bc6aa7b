"""One place for how compiled kernels are built (numba).

Kernels are per-lane loops over wavefront arrays, compiled once and cached on disk next to their
module (``__pycache__``), so a fresh process loads them instead of recompiling. ``nogil`` lets a
kernel run beside Embree calls on another thread. ``fastmath`` stays off: kernels must give the same
floats as the numpy code they replace, and the same seed must give the same image.

Randomness never comes from inside a kernel: callers draw uniforms with numpy's ``Generator`` (one
stream per block) and pass them in, so results stay deterministic for a seed.

``NUMBA_DISABLE_JIT=1`` runs the same kernels as plain Python, for debugging only (very slow).
``error_model="numpy"``: a division by zero gives inf/NaN as in numpy (callers count and drop
non-finite values) instead of raising inside a kernel.
"""
from __future__ import annotations

import numba

__all__ = ["kernel"]


def kernel(fn=None, **options):
    """``numba.njit`` with the project's options (cache, nogil, no fastmath, boundscheck off)."""
    opts = dict(cache=True, nogil=True, fastmath=False, error_model="numpy")
    opts.update(options)
    if fn is None:
        return lambda f: numba.njit(**opts)(f)
    return numba.njit(**opts)(fn)
