"""Counters of a spectral render (rays traced, invalid samples), shared by the numpy tracer and
the compiled loop."""
from __future__ import annotations

from dataclasses import dataclass

__all__ = ["SpectralPathStats"]


@dataclass
class SpectralPathStats:
    rays: int = 0
    invalid: int = 0

    def add(self, other: "SpectralPathStats"):
        self.rays += other.rays
        self.invalid += other.invalid
