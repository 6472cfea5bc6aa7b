"""Image reconstruction filters as Mitsuba 3's ``hdrfilm`` applies them (``src/render/imageblock.cpp``).

A camera sample at continuous film position ``x = pixel + U[0,1)²`` adds ``w·L`` and ``w`` to every
pixel ``q`` within the filter radius, ``w = f(q_x + ½ − x_x)·f(q_y + ½ − x_y)``; the developed pixel
is ``Σ w·L / Σ w``. Weights that would land outside the film are dropped (Mitsuba's border is
cropped), and samples are drawn inside the film only (``sample_border`` false, which the loader
checks). The box filter (radius ½) keeps each sample in its own pixel with weight 1: the plain mean.

Filters, as Mitsuba's JIT variants evaluate them (``eval``, not the discretised table):

* ``gaussian``: ``max(0, exp(−x²/(2σ²)) − exp(−r²/(2σ²)))`` with ``r = 4σ`` (σ = ``stddev``, 0.5 by default);
* ``tent``: ``max(0, 1 − |x|/r)`` (``radius`` 1 by default).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["PixelFilter", "FilmSums", "splat_samples", "SUPPORTED_FILTERS"]

SUPPORTED_FILTERS = ("box", "gaussian", "tent")


@dataclass(frozen=True)
class PixelFilter:
    """A film's reconstruction filter: ``type`` (an XML plugin name), ``radius`` and, for the
    gaussian, ``stddev``."""

    type: str = "box"
    radius: float = 0.5
    stddev: float = 0.5

    @property
    def is_box(self) -> bool:
        return self.type == "box"

    def eval(self, x: np.ndarray) -> np.ndarray:
        """The 1-D filter at offsets ``x`` (pixels)."""
        x = np.asarray(x, np.float64)
        if self.type == "gaussian":
            a = -1.0 / (2.0 * self.stddev * self.stddev)
            return np.maximum(np.exp(a * x * x) - math.exp(a * self.radius * self.radius), 0.0)
        if self.type == "tent":
            return np.maximum(1.0 - np.abs(x) / self.radius, 0.0)
        if self.type == "box":
            return (np.abs(x) <= self.radius).astype(np.float64)
        raise ValueError(f"unknown reconstruction filter {self.type!r}; supported: {list(SUPPORTED_FILTERS)}")

    @property
    def reach(self) -> int:
        """Pixels on either side of a sample's own pixel that its weights may touch."""
        return max(int(math.ceil(self.radius - 0.5)), 0)


def splat_samples(rfilter: PixelFilter, pixel: np.ndarray, jx: np.ndarray, jy: np.ndarray, L: np.ndarray,
                  width: int, height: int) -> tuple[np.ndarray, np.ndarray]:
    """Weighted sums of samples ``L`` (n, 3) taken at pixels ``pixel`` (flat, row-major) with
    in-pixel offsets ``(jx, jy)`` in [0, 1): ``(Σ w·L (H·W, 3), Σ w (H·W,))`` (see the module)."""
    n_pix = width * height
    num = np.zeros((3, n_pix))
    den = np.zeros(n_pix)
    px, py = pixel % width, pixel // width
    r = rfilter.reach
    wx = [rfilter.eval(k + 0.5 - jx) for k in range(-r, r + 1)]
    wy = [rfilter.eval(k + 0.5 - jy) for k in range(-r, r + 1)]
    for a, kx in enumerate(range(-r, r + 1)):
        qx = px + kx
        okx = (qx >= 0) & (qx < width)
        for b, ky in enumerate(range(-r, r + 1)):
            qy = py + ky
            ok = okx & (qy >= 0) & (qy < height)
            w = (wx[a] * wy[b])[ok]
            target = (qy * width + qx)[ok]
            den += np.bincount(target, weights=w, minlength=n_pix)
            for c in range(3):
                num[c] += np.bincount(target, weights=w * L[ok, c], minlength=n_pix)
    return num.T, den


@dataclass
class FilmSums:
    """One pass's splatted samples, ``num = Σ w·L`` ``(H, W, 3)`` and ``den = Σ w`` ``(H, W)``.

    A pass may return these instead of an image: ``ProgressiveRenderer.render`` adds them over all
    passes and develops ``Σ num / Σ den``, which is Mitsuba's estimator; the mean of per-pass
    ratios is another (biased) one. Pixels that received no weight develop to 0.
    """

    num: np.ndarray
    den: np.ndarray

    @classmethod
    def splat(cls, rfilter: PixelFilter, image: np.ndarray, offsets: np.ndarray) -> "FilmSums":
        """One sample per pixel: ``image (H, W, 3)`` taken at in-pixel ``offsets (H·W, 2)``."""
        H, W = image.shape[:2]
        num, den = splat_samples(rfilter, np.arange(H * W), offsets[:, 0], offsets[:, 1],
                                 image.reshape(-1, 3), W, H)
        return cls(num.reshape(H, W, 3), den.reshape(H, W))

    def image(self) -> np.ndarray:
        """The developed image ``num / den`` (0 where ``den`` is 0), float64."""
        return self.num / np.where(self.den > 0, self.den, 1.0)[..., None]
