"""Heavy-tail diagnostics of a render: is its image carried by a few rare samples?

A render's image is a mean of summands: each photon plane's contribution to the image (the sum over
its hits, pixels and channels), or, for the progressive pixel estimators, each pixel's value in one
pass (its channels summed), since with the pixel drawn uniformly the image mean is their mean.
Whether that mean is reliable is the question Pareto-smoothed importance sampling asks of
importance weights (Vehtari, Simpson, Gelman, Yao and Gabry, "Pareto smoothed importance
sampling", JMLR 25, 2024): fit a generalised Pareto distribution to the ``M = ⌈min(n/5, 3√n)⌉``
largest of the ``n`` nonzero summands (Zhang and Stephens 2009, with PSIS's weak prior); its
shape ``k̂`` estimates the inverse tail index. ``k̂ < 0.5``: finite variance; ``k̂ > 0.7``: the
mean is dominated by rare events and converges too slowly to be trusted, whatever ``n``; below
``n ≈ 2000`` the threshold is ``min(1 − 1/log10 n, 0.7)`` (the paper's sample-size rule). The fit
looks at the shape of the top ``M``; a single summand that carries most of the image (one huge
sample among many small ones) is caught by its share instead: more than :data:`MAX_SHARE` of the sum.

:class:`TailAccumulator` keeps the total, the count of nonzero summands and the largest values
(exact up to :data:`TOP_CAPACITY`), pass by pass, in O(pass + capacity) per pass. Its
:meth:`TailAccumulator.counters` go into the render's counters:

* ``tail_k`` — the Pareto shape ``k̂`` (0 when there are too few summands to fit);
* ``tail_top_share`` — share of the sum in the ``⌈√n⌉`` largest summands;
* ``tail_max_share`` — share of the single largest;
* ``tail_planes`` / ``tail_samples`` — ``n``, the planes or pixel samples that contributed;
* ``heavy_tail`` — 1 when ``n >= MIN_PLANES`` and ``k̂`` exceeds the threshold or the largest
  summand carries more than ``MAX_SHARE`` of the sum, else 0.
"""
from __future__ import annotations

import math

import numpy as np

__all__ = ["TailAccumulator", "heavy_tail_counters", "pareto_shape", "k_threshold", "MIN_PLANES",
           "MAX_SHARE", "TOP_CAPACITY"]

#: Below this many contributing summands no flag is raised (the fit has under 30 points).
MIN_PLANES = 100
#: One summand carrying more than this share of the image flags the render.
MAX_SHARE = 0.5
#: Largest contributions kept (``3√n`` of them stay exact up to ``n ≈ 1.8·10⁶``).
TOP_CAPACITY = 4096


def pareto_shape(exceedances: np.ndarray) -> float:
    """Shape ``k`` of a generalised Pareto fit to sorted (ascending) exceedances over a threshold
    (Zhang and Stephens 2009, as in PSIS: profile posterior over ``θ``, then a weak prior pulling
    ``k`` towards 0.5 with weight 10)."""
    x = np.asarray(exceedances, np.float64)
    n = len(x)
    if n < 5 or not x[-1] > 0:
        return 0.0
    x = x / x[-1]                                     # k is scale-free; keeps the logs tame
    m = 30 + int(math.sqrt(n))
    theta = 1.0 - np.sqrt(m / (np.arange(1, m + 1) - 0.5))
    q = x[int(n / 4 + 0.5) - 1]
    theta = theta / (3.0 * (q if q > 0 else x[x > 0][0])) + 1.0 / x[-1]
    k = np.log1p(-theta[:, None] * x[None, :]).mean(axis=1)
    ll = n * (np.log(-theta / k) - k - 1.0)
    with np.errstate(over="ignore"):                # exp → inf: that θ's weight is 0
        w = 1.0 / np.exp(ll[None, :] - ll[:, None]).sum(axis=1)
    keep = w >= 10 * np.finfo(float).eps
    w, theta = w[keep], theta[keep]
    theta_hat = float(np.sum(theta * (w / w.sum())))
    k_hat = float(np.log1p(-theta_hat * x).mean())
    return (n * k_hat + 10 * 0.5) / (n + 10)


def k_threshold(n: int) -> float:
    """The ``k̂`` above which a mean of ``n`` samples is rare-event dominated: ``min(1 − 1/log10 n, 0.7)``."""
    return min(1.0 - 1.0 / math.log10(n), 0.7) if n > 10 else 0.0


class TailAccumulator:
    """Running heavy-tail statistics over the summands of a render's passes; ``unit`` names the
    count counter (``tail_<unit>``)."""

    def __init__(self, unit: str = "planes"):
        self.unit = unit
        self.total = 0.0
        self.n = 0
        self.top = np.zeros(0)

    def add(self, contributions: np.ndarray) -> None:
        """Add one pass's summands (any order; zeros and negatives are ignored)."""
        x = np.asarray(contributions, np.float64).ravel()
        x = x[x > 0]
        self.total += float(x.sum())
        self.n += len(x)
        merged = np.concatenate([self.top, x])
        if len(merged) > TOP_CAPACITY:
            merged = np.partition(merged, len(merged) - TOP_CAPACITY)[-TOP_CAPACITY:]
        self.top = merged

    def counters(self) -> dict[str, float]:
        """The render counters of the module docstring."""
        if self.n == 0 or not self.total > 0:
            return {"tail_k": 0.0, "tail_top_share": 0.0, "tail_max_share": 0.0, f"tail_{self.unit}": 0.0,
                    "heavy_tail": 0.0}
        top = np.sort(self.top)                       # ascending
        k_top = min(int(math.ceil(math.sqrt(self.n))), len(top))
        m = min(int(math.ceil(min(0.2 * self.n, 3.0 * math.sqrt(self.n)))), len(top) - 1)
        k_hat = pareto_shape(top[-m:] - top[-m - 1]) if m >= 5 else 0.0
        max_share = float(top[-1] / self.total)
        flagged = self.n >= MIN_PLANES and (k_hat > k_threshold(self.n) or max_share > MAX_SHARE)
        return {"tail_k": k_hat, "tail_top_share": float(top[-k_top:].sum() / self.total),
                "tail_max_share": max_share, f"tail_{self.unit}": float(self.n),
                "heavy_tail": float(flagged)}


def heavy_tail_counters(contributions: np.ndarray) -> dict[str, float]:
    """:meth:`TailAccumulator.counters` of one set of contributions."""
    acc = TailAccumulator()
    acc.add(contributions)
    return acc.counters()
