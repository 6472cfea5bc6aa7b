"""Heavy-tail diagnostics of a render: is its image carried by a few rare samples?

A render's image is a mean of summands. Whether that mean is reliable is the question
Pareto-smoothed importance sampling asks of importance weights (Vehtari, Simpson, Gelman, Yao and
Gabry, "Pareto smoothed importance sampling", JMLR 25, 2024): fit a generalised Pareto
distribution to the ``M = ⌈min(n/5, 3√n)⌉`` largest of the ``n`` nonzero summands (Zhang and
Stephens 2009, with PSIS's weak prior); its shape ``k̂`` estimates the inverse tail index.
``k̂ < 0.5``: finite variance; ``k̂ > 0.7``: the mean is dominated by rare events and converges too
slowly to be trusted, whatever ``n``; below ``n ≈ 2000`` the threshold is ``min(1 − 1/log10 n,
0.7)`` (the paper's sample-size rule). The fit looks at the shape of the top ``M``; a single
summand that carries most of the image (one huge sample among many small ones) is caught by its
share instead: more than :data:`MAX_SHARE` of the sum.

Two kinds of summand:

* :class:`TailAccumulator` — photon planes: each plane's contribution to the image (the sum over
  its hits, pixels and channels). It keeps the total, the count and the largest values (exact up
  to :data:`TOP_CAPACITY`), pass by pass, in O(pass + capacity).
* :class:`PixelTail` — every other progressive render: each pixel's value in one pass (channels
  summed), the summands of the 8 × 8 block means the tests compare. Pixels of very different
  brightness do not share one scale, and a directly seen lamp repeats one value every pass (ties
  that no Pareto fit survives), so each value is divided by its block's mean, and pixels whose
  passes never vary are left out (they cannot hold a rare event); the fit then pools the blocks'
  unit-mean summands. The largest-share test uses the raw values.

Their ``counters`` go into the render's counters:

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

__all__ = ["TailAccumulator", "PixelTail", "heavy_tail_counters", "MAX_PIXEL_SAMPLES", "PIXEL_BLOCK", "pareto_shape", "k_threshold", "MIN_PLANES",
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
    """Running heavy-tail statistics over the per-plane contributions of a render's passes."""

    def __init__(self):
        self.total = 0.0
        self.n = 0
        self.top = np.zeros(0)

    def add(self, contributions: np.ndarray) -> None:
        """Add one pass's per-plane contributions (any order; zeros and negatives are ignored)."""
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
            return {"tail_k": 0.0, "tail_top_share": 0.0, "tail_max_share": 0.0, "tail_planes": 0.0,
                    "heavy_tail": 0.0}
        top = np.sort(self.top)                       # ascending
        k_hat, top_share = _top_fit(top, self.n, self.total)
        max_share = float(top[-1] / self.total)
        flagged = self.n >= MIN_PLANES and (k_hat > k_threshold(self.n) or max_share > MAX_SHARE)
        return {"tail_k": k_hat, "tail_top_share": top_share, "tail_max_share": max_share,
                "tail_planes": float(self.n), "heavy_tail": float(flagged)}


def _top_fit(top: np.ndarray, n: int, total: float) -> tuple[float, float]:
    """``k̂`` of the ``M`` largest of ``n`` summands and the share of ``total`` in the ``⌈√n⌉``
    largest, from ``top`` (ascending), the largest summands kept."""
    k_top = min(int(math.ceil(math.sqrt(n))), len(top))
    m = min(int(math.ceil(min(0.2 * n, 3.0 * math.sqrt(n)))), len(top) - 1)
    k_hat = pareto_shape(top[-m:] - top[-m - 1]) if m >= 5 else 0.0
    return k_hat, float(top[-k_top:].sum() / total)


def _tail_fit(values: np.ndarray, total: float, largest: float) -> dict[str, float]:
    """``k̂`` of the positive ``values`` (any order), top share among them, and the flag with the
    largest summand's share ``largest / total``."""
    x = values[values > 0]
    n = len(x)
    max_share = float(largest / total) if total > 0 else 0.0
    if n == 0:
        return {"tail_k": 0.0, "tail_top_share": 0.0, "tail_max_share": max_share, "n": 0}
    m = min(int(math.ceil(min(0.2 * n, 3.0 * math.sqrt(n)))), n - 1)
    k_top = min(int(math.ceil(math.sqrt(n))), n)
    top = np.sort(np.partition(x, n - max(m + 1, k_top))[n - max(m + 1, k_top):])
    k_hat, top_share = _top_fit(top, n, float(x.sum()))
    return {"tail_k": k_hat, "tail_top_share": top_share, "tail_max_share": max_share, "n": n}


#: Pixel samples a render keeps for :class:`PixelTail` (float32: 64 MiB); later passes are not fitted.
MAX_PIXEL_SAMPLES = 1 << 24
#: Block size of :class:`PixelTail`'s local scale (the tests' block).
PIXEL_BLOCK = 8


class PixelTail:
    """Heavy-tail statistics of a progressive render's pixel samples (module docstring)."""

    def __init__(self):
        self.passes: list[np.ndarray] = []
        self.kept = 0
        self.positive = 0
        self.total = 0.0
        self.largest = 0.0

    def add(self, values: np.ndarray) -> None:
        """Add one pass's pixel values ``(H, W)`` (channels summed)."""
        x = np.asarray(values, np.float64)
        pos = x[x > 0]
        self.positive += pos.size
        if pos.size:
            self.total += float(pos.sum())
            self.largest = max(self.largest, float(pos.max()))
        if self.kept + x.size <= MAX_PIXEL_SAMPLES:
            self.passes.append(x.astype(np.float32))
            self.kept += x.size

    def counters(self, mean: np.ndarray, varies: np.ndarray) -> dict[str, float]:
        """The counters, given the render's mean image ``(H, W)`` (channels summed) and which
        pixels' passes vary ``(H, W)`` bool."""
        if not self.passes:
            return {"tail_k": 0.0, "tail_top_share": 0.0, "tail_max_share": 0.0, "tail_samples": 0.0,
                    "heavy_tail": 0.0}
        H, W = mean.shape
        ry, rx = np.arange(0, H, PIXEL_BLOCK), np.arange(0, W, PIXEL_BLOCK)
        sums = np.add.reduceat(np.add.reduceat(mean, ry, axis=0), rx, axis=1)
        counts = np.diff(np.append(ry, H))[:, None] * np.diff(np.append(rx, W))[None, :]
        scale = np.repeat(np.repeat(sums / counts, np.diff(np.append(ry, H)), axis=0),
                          np.diff(np.append(rx, W)), axis=1)
        keep = varies & (scale > 0)
        z = np.concatenate([p[keep] / scale[keep] for p in self.passes])
        fit = _tail_fit(z.astype(np.float64), self.total, self.largest)
        n = fit.pop("n")
        flagged = ((n >= MIN_PLANES and fit["tail_k"] > k_threshold(n))
                   or (self.positive >= MIN_PLANES and fit["tail_max_share"] > MAX_SHARE))
        return {**fit, "tail_samples": float(n), "heavy_tail": float(flagged)}


def heavy_tail_counters(contributions: np.ndarray) -> dict[str, float]:
    """:meth:`TailAccumulator.counters` of one set of contributions."""
    acc = TailAccumulator()
    acc.add(contributions)
    return acc.counters()
