"""One place for how compiled kernels are built (numba).

Kernels are per-lane loops over wavefront arrays, compiled once and cached on disk, so a fresh
process loads them instead of recompiling (``cmis-bench compile``, run by make's set-up, fills the
cache). ``nogil`` lets a kernel run beside Embree calls on another thread. ``fastmath`` stays off:
kernels must give the same floats as the numpy code they replace, and the same seed must give the
same image. ``error_model="numpy"``: a division by zero gives inf/NaN as in numpy (callers count and
drop non-finite values) instead of raising inside a kernel.

Cache invalidation. numba keys a cached kernel on the source of the file that *defines* it only;
a kernel that inlines helpers from another module, or bakes in a constant from one (``RAY_EPSILON``
from ``rays.py``), would silently keep stale machine code when only that other file changed. So
the cache directory itself is keyed by a hash of every module kernels are built from
(:data:`KERNEL_SOURCES`: every module of ``transport``, ``estimators`` and ``baselines`` that
imports :func:`kernel`, plus ``rays.py``'s constants; and the numba version): any edit to one of
them starts a fresh cache.
A user's own ``NUMBA_CACHE_DIR`` takes precedence (and then the caveat is theirs).

``NUMBA_DISABLE_JIT=1`` runs the same kernels as plain Python, for debugging only (very slow).
"""
from __future__ import annotations

import hashlib
import os
from pathlib import Path

import numba

__all__ = ["kernel", "KERNEL_SOURCES", "cache_dir"]

_HERE = Path(__file__).resolve().parent
_ROOT = _HERE.parent
# Modules whose constants are frozen into kernels without defining any.
_CONSTANT_SOURCES = ("transport/rays.py",)
_PACKAGES = ("transport", "estimators", "baselines")


def kernel_sources() -> list[Path]:
    """Every module whose code or constants end up inside a compiled kernel: this one, the
    constant sources, and every module of the packages that imports ``kernel`` from here."""
    found = {_HERE / "jit.py", *(_ROOT / s for s in _CONSTANT_SOURCES)}
    for pkg in _PACKAGES:
        for path in (_ROOT / pkg).rglob("*.py"):
            text = path.read_text(encoding="utf-8", errors="replace")
            if "jit import kernel" in text or "jit import (kernel" in text:
                found.add(path)
    return sorted(found)


KERNEL_SOURCES = tuple(str(p.relative_to(_ROOT)) for p in kernel_sources())


def cache_dir() -> Path:
    """``transport/__pycache__/numba-<hash of KERNEL_SOURCES and the numba version>``."""
    h = hashlib.sha256(numba.__version__.encode())
    for name in KERNEL_SOURCES:
        h.update(name.encode())
        h.update((_ROOT / name).read_bytes())
    return _HERE / "__pycache__" / f"numba-{h.hexdigest()[:16]}"


if not os.environ.get("NUMBA_CACHE_DIR"):
    # Read by numba when a cached function is decorated, i.e. after this import.
    numba.config.CACHE_DIR = str(cache_dir())


def kernel(fn=None, **options):
    """``numba.njit`` with the project's options (cache, nogil, no fastmath, numpy error model)."""
    opts = dict(cache=True, nogil=True, fastmath=False, error_model="numpy")
    opts.update(options)
    if fn is None:
        return lambda f: numba.njit(**opts)(f)
    return numba.njit(**opts)(fn)
