"""Wavelength strategies: how a path's C wavelengths are drawn, and which spectral weight W_i
combines them.

The weight is a function ``weight(plam, r) -> W`` (``plam`` the technique densities p(λ_j) (n, C),
``r`` the per-technique path-pdf ratios or None where no path pdf depends on λ) that each method
defines in its own module (``baselines.spectral``, ``estimators.spectral``) and passes in here;
the shared tracer only calls it.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from ..spectra import MitsubaWavelengthPdf, WavelengthPdf
from .spectrum_kernels import k_pdf_piecewise, k_sample_mitsuba, k_sample_piecewise, search_guide
from .view import SpectralView

__all__ = ["WavelengthStrategy"]

@dataclass(frozen=True)
class WavelengthStrategy:
    """How a path's C wavelengths are drawn and weighted.

    Attributes
    ----------
    count : int
        C, wavelengths per path.
    draw : {"stratified", "iid", "hero"}
        ``stratified``: ``λ_j = P⁻¹((u + j/C) mod 1)``; ``iid``: ``λ_j = P⁻¹(u_j)``; ``hero``:
        ``λ_0 = P⁻¹(u)``, the others rotated equidistantly in λ (Wilkie et al. 2014).
    pdf : {"scene", "adaptive", "uniform", "mitsuba"}
        p(λ): the scene's ``SpectralView.wavelength_pdf`` (light
        mixture weighted by power), the same mixture weighted by a pilot's per-light image
        contributions (:mod:`transport.spectral.adaptive`; built by the renderer's ``prepare``),
        uniform on [360, 830], or Mitsuba's own visible-spectrum warp (for parity).
    weight : callable
        ``weight(plam, r) -> W`` (n, C), the method's spectral weight W_i (module docstring).
    weight_kernel : callable, optional
        The same weight compiled, ``weight_into(plam, lane, r, W, n)``, for the compiled path loop
        where ``r`` changes along a path (dispersion); None: such scenes use the numpy tracer.
    nodes : int
        N > 0: the wavelengths are drawn for a quadrature over techniques (CMIS,
        :meth:`sample_cmis`): N nodes of the marginal (a multiple of ``count``), lane 0 the
        driver, ``r`` tracked over the nodes; 0 otherwise.
    """

    weight: Callable | None = None
    weight_kernel: Callable | None = None
    count: int = 4
    draw: str = "stratified"
    pdf: str = "scene"
    nodes: int = 0

    def __post_init__(self):
        if not callable(self.weight):
            raise ValueError(f"a wavelength strategy needs a weight function weight(plam, r), got {self.weight!r}")
        if int(self.count) < 1:
            raise ValueError(f"wavelength count must be >= 1, got {self.count}")
        for name, valid in (("draw", ("stratified", "iid", "hero")),
                            ("pdf", ("scene", "adaptive", "uniform", "mitsuba"))):
            if getattr(self, name) not in valid:
                raise ValueError(f"unknown wavelength {name} {getattr(self, name)!r}; valid: {list(valid)}")
        if int(self.nodes) < 0:
            raise ValueError(f"quadrature node count must be >= 0, got {self.nodes}")
        if self.quadrature and (self.draw != "stratified" or int(self.nodes) % int(self.count)):
            raise ValueError(f"a quadrature over techniques needs stratified draws and a node count that is a "
                             f"positive multiple of the wavelength count, got draw {self.draw!r}, "
                             f"{self.nodes} nodes, {self.count} wavelengths")

    @property
    def quadrature(self) -> bool:
        """The wavelengths are drawn for a quadrature over techniques (CMIS): lane 0 only drives."""
        return int(self.nodes) > 0

    def sampler(self, view: SpectralView):
        """The wavelength sampler of a fixed pdf (the adaptive one comes from a pilot instead)."""
        if self.pdf == "adaptive":
            raise ValueError("the adaptive wavelength pdf is built by a pilot: use "
                             "transport.spectral.adaptive.adaptive_wavelength_pdf")
        if self.pdf == "scene":
            return view.wavelength_pdf
        if self.pdf == "uniform":
            return WavelengthPdf.uniform()
        return MitsubaWavelengthPdf()

    def sample(self, sampler, rng: np.random.Generator, n: int):
        """Draw ``(lam, plam)``, both ``(n, C)``: wavelengths and the technique density p(λ_j)."""
        C = int(self.count)
        if self.draw == "stratified":
            return draw_stratified(sampler, rng.random(n), C)
        if self.draw == "iid":
            return draw_inverse(sampler, rng.random((n, C)))
        lam_h, _ = draw_inverse(sampler, rng.random(n)[:, None])
        lam = sampler.rotate_hero(lam_h[:, 0], C)
        return lam, pdf_of(sampler, lam)

    def draw_wavelengths(self, sampler, rng: np.random.Generator, n: int, with_nodes: bool):
        """``(lam, plam, nodes)`` of ``n`` paths: :meth:`sample_cmis` for a quadrature strategy,
        else :meth:`sample` and no nodes."""
        if self.quadrature:
            return self.sample_cmis(sampler, rng, n, with_nodes)
        lam, plam = self.sample(sampler, rng, n)
        return lam, plam, None

    def sample_cmis(self, sampler, rng: np.random.Generator, n: int, with_nodes: bool):
        """Draw ``(lam, plam, nodes)`` for a quadrature over techniques (CMIS).

        ``u ~ U[0, 1)`` gives the evaluated wavelengths ``λ_j = P⁻¹((u + j/C) mod 1)`` (lanes
        ``1..C`` of ``lam``, SMIS's draw) and the quadrature nodes ``ξ_k = P⁻¹((u + k/N) mod 1)``;
        the driver (lane 0) is the node ``ξ_K`` with ``K`` uniform on ``0..N−1``, independent of u.
        So given the nodes the driver is uniformly one of them, and the evaluated set (a coset
        of the nodes) is independent of it: the estimate is SMIS over the N nodes with its
        numerator evaluated on a random C-subset, unbiased (paper App. B). ``nodes`` (n, N), lane 0
        the driver, or None when ``with_nodes`` is False (no pdf depends on λ: the quadrature is
        exact, ``r ≡ 1``).
        """
        C, N = int(self.count), int(self.nodes)
        u = rng.random(n)
        K = rng.integers(N, size=n)
        lam_e, p_e = draw_stratified(sampler, u, C)
        if with_nodes:
            s = u[:, None] + ((K[:, None] + np.arange(N)) % N) / N
            nodes, p_nodes = draw_inverse(sampler, np.where(s >= 1.0, s - 1.0, s))
            lam_d, p_d = nodes[:, :1], p_nodes[:, :1]
        else:
            s = u + K / N
            lam_d, p_d = draw_inverse(sampler, np.where(s >= 1.0, s - 1.0, s)[:, None])
            nodes = None
        return np.concatenate([lam_d, lam_e], axis=1), np.concatenate([p_d, p_e], axis=1), nodes


def _compiled_draw(sampler, u, C, stratified):
    """``(lam, pdf)`` (n, C) from the compiled inverse CDF of the project's two samplers, or None."""
    n = u.shape[0]
    lam, pdf = np.empty((n, C)), np.empty((n, C))
    flat = np.ascontiguousarray(u, np.float64).reshape(-1)
    if type(sampler) is WavelengthPdf:
        edges, cdf, density, (cg, cg_lo, cg_inv), _ = _piecewise_tables(sampler)
        k_sample_piecewise(edges, cdf, cg, cg_lo, cg_inv, density, flat, C, stratified, lam, pdf)
    elif type(sampler) is MitsubaWavelengthPdf:
        k_sample_mitsuba(flat, C, stratified, lam, pdf)
    else:
        return None
    return lam, pdf


def draw_stratified(sampler, u: np.ndarray, C: int):
    """``sampler.sample_stratified(u, C)`` for ``u (n,)``, compiled where the sampler allows."""
    out = _compiled_draw(sampler, u, C, True)
    return sampler.sample_stratified(u, C) if out is None else out


def draw_inverse(sampler, u: np.ndarray):
    """``sampler.sample(u)`` for ``u (n, k)``, compiled where the sampler allows."""
    out = _compiled_draw(sampler, u, u.shape[1], False)
    return sampler.sample(u) if out is None else out


def pdf_of(sampler, lam: np.ndarray) -> np.ndarray:
    """``sampler.pdf(lam)`` for ``lam (n, C)``, compiled for a piecewise-constant pdf."""
    if type(sampler) is not WavelengthPdf:
        return sampler.pdf(lam)
    edges, _, density, _, (eg, eg_lo, eg_inv) = _piecewise_tables(sampler)
    out = np.empty(lam.shape)
    k_pdf_piecewise(edges, eg, eg_lo, eg_inv, density, np.ascontiguousarray(lam, np.float64), out)
    return out


def _piecewise_tables(sampler):
    """A piecewise-constant pdf's arrays for the kernels, with search guides over its CDF and its
    edges (built once per pdf, kept on it)."""
    t = sampler.__dict__.get("_kernel_tables")
    if t is None:
        edges, cdf = np.ascontiguousarray(sampler.edges), np.ascontiguousarray(sampler.cdf_nodes)
        t = (edges, cdf, np.ascontiguousarray(sampler.density), search_guide(cdf), search_guide(edges))
        sampler.__dict__["_kernel_tables"] = t
    return t
