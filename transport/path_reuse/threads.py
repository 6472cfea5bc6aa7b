"""How path reuse's pass-2 work is cut into parts for ``transport.parallel.run_threads``."""
from __future__ import annotations

import numpy as np

from ..parallel import default_workers

__all__ = ["spans", "parts"]


def spans(n: int, parts: int) -> list[tuple[int, int]]:
    """``[0, n)`` cut into ``parts`` consecutive non-empty spans of about equal length."""
    b = np.linspace(0, n, parts + 1).astype(np.int64)
    return [(int(b[i]), int(b[i + 1])) for i in range(parts) if b[i + 1] > b[i]]


def parts(n: int, per: int = 4096) -> int:
    """How many parts ``n`` work items are cut into: about ``per`` each, at most 4 per worker."""
    w = default_workers()
    return max(1, min(4 * w, -(-n // per))) if w > 1 else 1
