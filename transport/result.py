"""Shared result types: what every estimator and baseline returns.

An estimator and its baseline take the same inputs ``(scene, budget, seed, progress)`` and return a
:class:`RenderResult`, so the harness treats them alike.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

__all__ = ["Budget", "RenderResult"]


@dataclass(frozen=True)
class Budget:
    """How much work a render may do.

    Exactly one of the two is set:

    * ``samples`` — equal-sample budget, in the method's own sample unit (samples per pixel for the
      path tracers, photon planes for the photon-plane methods). The render does exactly
      ``ceil(samples / samples_per_pass)`` passes.
    * ``seconds`` — equal-time budget: progressive passes until the wall time is spent; the overshoot
      is at most one pass (the pass that was running when the budget ran out is kept).
    """

    samples: int | None = None
    seconds: float | None = None

    def __post_init__(self):
        if (self.samples is None) == (self.seconds is None):
            raise ValueError("Budget needs exactly one of 'samples' or 'seconds'")
        if self.samples is not None and (int(self.samples) != self.samples or self.samples < 1):
            raise ValueError(f"Budget.samples must be a positive integer, got {self.samples!r}")
        if self.seconds is not None and not (self.seconds > 0 and np.isfinite(self.seconds)):
            raise ValueError(f"Budget.seconds must be positive and finite, got {self.seconds!r}")

    @property
    def kind(self) -> str:
        """``"samples"`` (equal-sample) or ``"seconds"`` (equal-time)."""
        return "samples" if self.samples is not None else "seconds"

    @property
    def value(self) -> float:
        return float(self.samples if self.samples is not None else self.seconds)

    @classmethod
    def parse(cls, kind: str, value: float) -> "Budget":
        if kind in ("samples", "spp", "equal_sample"):
            return cls(samples=int(value))
        if kind in ("seconds", "time", "equal_time"):
            return cls(seconds=float(value))
        raise ValueError(f"unknown budget kind {kind!r}; valid: 'samples', 'seconds'")


@dataclass
class RenderResult:
    """One finished render.

    Attributes
    ----------
    image : ndarray (H, W, 3) float32
        Linear RGB (Rec.709 primaries), the mean over all passes.
    samples : int
        Samples done, in the method's sample unit (spp, or photon planes).
    passes : int
        Progressive passes done.
    wall_time : float
        Seconds spent in ``render`` (set-up included).
    phase_times : dict[str, float]
        Seconds per named phase (e.g. ``"trace"``, ``"gather"``, ``"prepare"``).
    counters : dict[str, int | float]
        Event counts beside the code that counts them, e.g. ``"invalid_samples"`` (NaN/Inf or
        all-zero-pdf samples that contributed 0), ``"rays"``.
    variance : ndarray (H, W, 3) float64 or None
        Per-pixel variance of ``image`` as an estimate of its expectation, from the spread of the
        per-pass images (None with fewer than 2 passes).
    biased : bool
        True for consistent-but-biased methods (path space filtering, SMIS practical).
    extras : dict
        Method-specific arrays (e.g. per-channel images); not stored by the harness.
    """

    image: np.ndarray
    samples: int
    passes: int
    wall_time: float
    phase_times: dict[str, float] = field(default_factory=dict)
    counters: dict[str, Any] = field(default_factory=dict)
    variance: np.ndarray | None = None
    biased: bool = False
    extras: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self):
        img = np.asarray(self.image)
        if img.ndim != 3 or img.shape[2] != 3:
            raise ValueError(f"RenderResult.image must be (H, W, 3), got shape {img.shape}")
        self.image = img.astype(np.float32, copy=False)

    @property
    def time_per_sample(self) -> float:
        return self.wall_time / max(self.samples, 1)
