"""SMIS over photon-plane orientations (CMIS paper §6, eqs. 12 and 24–27).

One plane is generated per sample (uniform light point ``x0``, orientation ``α``, emission
direction ``ω_l``, truncated length). At each of its hits, ``k − 1`` *virtual* orientations
``α_j`` through the **same light point** describe the same path; the hit is weighted by the
balance heuristic over the ``k`` orientations (one-sample SMIS with ``P = 1/k``, eq. 12):

    ⟨I⟩ = k f(x̄) / Σ_j p(x̄ | α_j).

* :class:`SMISJacobianPhotonPlanes` (registered as ``pp_smis_jacobian_k2``/``_k4``): the pdfs use only the Jacobian,
  ``p(x̄|α_j) ∝ J(ê_j)`` — the approximation of eq. 26 (``‖e‖`` constant) — which gives the
  per-hit factor ``k W / Σ_j J(ê_j)``. Any partition of unity over the sampled set is unbiased, so
  the approximation costs variance, not bias.
* :class:`SMISAllPhotonPlanes` (``pp_smis_all_k2``/``_k4``): the exact balance heuristic,
  ``p(x̄|α_j) ∝ ‖e_j‖ J(ê_j)`` with the true chord lengths, factor ``k π L_e A / Σ_j ‖e_j‖ J(ê_j)``.

Virtual orientations are stratified, ``α_j = π ((ξ_α + j/k) mod 1)`` (the authors' ``-x``), or
independent uniform (``stratified=False``); both keep the generating orientation uniformly one of
the ``k`` members of an exchangeable set, which is what unbiasedness needs (paper §3.3–3.4).
The cost is ``k`` Jacobians (and for SMIS-all ``k`` chord clippings) per hit. With stratified
orientations the weight is also computed by the compiled gatherer: the record :class:`SMISWeight`
registered (``compiled_weight``) with :func:`smis_orientations` (per plane) and :func:`smis_weight`
(per hit); ``hit_factor`` is its numpy twin (tests compare them).
"""
from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from transport.jit import kernel
from transport.photon_planes import PhotonPlaneRenderer, compiled_weight, jacobian, light_local
from transport.photon_planes.weights import fmin, nmax

__all__ = ["SMISJacobianPhotonPlanes", "SMISAllPhotonPlanes", "SMISWeight", "virtual_orientations",
           "smis_orientation_pdfs", "chord_length_upper"]


def virtual_orientations(alpha_u: np.ndarray, k: int, *, stratified: bool = True,
                         rng: np.random.Generator | None = None) -> np.ndarray:
    """Orientations ``(m, k)`` in ``[0, π)``; column 0 is the generating one ``π ξ_α``.

    Parameters
    ----------
    alpha_u : ndarray (m,)
        The generating plane's primary sample ``ξ_α ∈ [0, 1)``.
    k : int
        Number of orientations (>= 1).
    stratified : bool
        ``α_j = π ((ξ_α + j/k) mod 1)`` if True, else ``α_j = π U`` (i.i.d., needs ``rng``).
    """
    if k < 1:
        raise ValueError(f"SMIS needs k >= 1 orientations, got {k}")
    a = np.asarray(alpha_u, np.float64)[:, None]
    if stratified:
        xi = np.mod(a + np.arange(k)[None, :] / k, 1.0)
    else:
        if rng is None:
            raise ValueError("random virtual orientations need an rng")
        xi = np.concatenate([a, rng.random((len(a), k - 1))], axis=1)
    return np.pi * xi


def smis_orientation_pdfs(x_local: np.ndarray, alphas: np.ndarray, u: np.ndarray, v: np.ndarray,
                          ul: np.ndarray, vl: np.ndarray, omega_l: np.ndarray, omega_e: np.ndarray,
                          *, exact: bool, sin: np.ndarray | None = None, cot: np.ndarray | None = None):
    """Per-orientation pdfs of the path, up to a factor common to all orientations.

    Returns ``(m, k)``: ``‖e_j‖ J(ê_j)`` if ``exact`` (``p(x̄|α_j) = p(ω_l) ‖e_j‖/A · J_j``
    without the common factors) else ``J(ê_j)`` (eq. 26's approximation). ``ê_j = cos α_j u +
    sin α_j v``: for a parallelogram light pass its in-plane ``w`` as ``v`` and its ``sin``/``cot``
    (``transport.photon_planes.LightArrays``), so that the chords are clipped in its light
    coordinates; without them the light is a rectangle.
    """
    c, s = np.cos(alphas), np.sin(alphas)
    ehat = c[..., None] * u[:, None, :] + s[..., None] * v[:, None, :]
    J = jacobian(ehat, omega_l[:, None, :], omega_e[:, None, :])
    if not exact:
        return J
    if sin is not None:
        c, s = c - s * cot[:, None], s / sin[:, None]
    return chord_length_upper(x_local, c, s, ul, vl) * J


def chord_length_upper(x_local: np.ndarray, c: np.ndarray, s: np.ndarray, ul: np.ndarray,
                       vl: np.ndarray) -> np.ndarray:
    """Chord lengths ``‖e‖`` through light-local points ``(m, 2)`` for orientations ``α ∈ [0, π)``
    given as ``c = cos α``, ``s = sin α >= 0`` of shape ``(m, k)``; the same values as
    :func:`transport.photon_planes.chord_through` (``s_minus + s_plus``), specialised to the upper
    half-circle of directions (``sin α >= 0``) so it needs fewer passes over the arrays."""
    x = x_local[:, 0:1]
    y = x_local[:, 1:2]
    ul, vl = ul[:, None], vl[:, None]
    ax = np.abs(c)
    xf = np.where(c > 0, ul - x, x)          # distance to the x-boundary ahead, along x
    with np.errstate(divide="ignore", invalid="ignore"):
        # fmin ignores the 0/0 of a point on a boundary parallel to the direction.
        ahead = np.fmin(xf / ax, (vl - y) / s)
        behind = np.fmin((ul - xf) / ax, y / s)
    return np.maximum(ahead, 0.0) + np.maximum(behind, 0.0)


# ----- Compiled plane weight (see transport.photon_planes.weights) -----

class SMISWeight(NamedTuple):
    """Compiled weight record of the SMIS methods: ``k`` stratified orientations, ``exact``: the
    true chord lengths in the pdfs."""

    k: int
    exact: bool


@kernel(inline="always")
def smis_scratch(spec):
    """Per plane: cos, sin, ê's light coordinate a, 1/|a|, 1/b of the ``k − 1`` virtual orientations."""
    return np.empty((5, max(spec.k - 1, 1)))


@kernel(inline="always")
def smis_orientations(spec, scratch, alpha_u, li, L):
    """The plane's virtual orientations ``α_j = π ((ξ_α + j/k) mod 1)``, ``j = 1 … k−1``, and what the
    chord clipping multiplies by (a rectangle: ``1/|cos α_j|``, ``1/sin α_j``)."""
    k = spec.k
    for j in range(1, k):
        al = np.pi * ((alpha_u + j / k) % 1.0)
        scratch[0, j - 1] = math.cos(al)
        scratch[1, j - 1] = math.sin(al)
        scratch[2, j - 1] = scratch[0, j - 1] - scratch[1, j - 1] * L.cot[li]
        scratch[3, j - 1] = 1.0 / abs(scratch[2, j - 1])
        scratch[4, j - 1] = 1.0 / (scratch[1, j - 1] / L.sin[li])


@kernel(inline="always")
def smis_weight(spec, scratch, P, pl, L, li, M, uv, a, t_ph, dx, dy, dz, J, L0, cx, cy, cz):
    """``S = k π A / Σ_j ‖e_j‖ J_j`` (exact) or ``k π A / (‖e‖ Σ_j J_j)`` (Jacobian-only), the
    generating orientation's term as the gatherer measured it."""
    k = spec.k
    exact = spec.exact
    area = L.ul[li] * L.vl[li] * L.sin[li]
    if k == 1:
        return np.pi * area / (L0 * J)
    ux, uy, uz = L.u[li, 0], L.u[li, 1], L.u[li, 2]
    wx, wy, wz = L.w[li, 0], L.w[li, 1], L.w[li, 2]
    den = L0 * J if exact else J
    xl = 0.0
    yl = 0.0
    if exact:
        qx = P.origin[pl, 0] + P.e0[pl, 0] * a - L.origin[li, 0]
        qy = P.origin[pl, 1] + P.e0[pl, 1] * a - L.origin[li, 1]
        qz = P.origin[pl, 2] + P.e0[pl, 2] * a - L.origin[li, 2]
        qw = qx * wx + qy * wy + qz * wz
        xl = min(max(qx * ux + qy * uy + qz * uz - L.cot[li] * qw, 0.0), L.ul[li])
        yl = min(max(qw / L.sin[li], 0.0), L.vl[li])
    others = 0.0
    for j in range(k - 1):
        c_, s_ = scratch[0, j], scratch[1, j]
        Jj = abs((c_ * ux + s_ * wx) * cx + (c_ * uy + s_ * wy) * cy + (c_ * uz + s_ * wz) * cz)
        if exact:
            xf = L.ul[li] - xl if scratch[2, j] > 0 else xl
            ahead = fmin(xf * scratch[3, j], (L.vl[li] - yl) * scratch[4, j])
            behind = fmin((L.ul[li] - xf) * scratch[3, j], yl * scratch[4, j])
            Jj = (nmax(ahead, 0.0) + nmax(behind, 0.0)) * Jj
        others += Jj
    den = den + others
    num = k * np.pi * area
    if not exact:
        num = num / L0
    return num / den


compiled_weight(SMISWeight, scratch=smis_scratch, per_plane=smis_orientations, per_hit=smis_weight)


class _SMISPhotonPlanes(PhotonPlaneRenderer):
    """Shared SMIS machinery. Parameters: ``k`` (orientations, default 2), ``stratified``
    (default True), plus those of ``PhotonPlaneRenderer``."""

    exact: bool = NotImplemented

    def __init__(self, *, k: int = 2, stratified: bool = True, **options):
        if int(k) != k or k < 1:
            raise ValueError(f'"k" must be an integer >= 1, got {k!r}')
        super().__init__(**options)
        self.k = int(k)
        self.stratified = bool(stratified)

    def hit_factor(self, planes, hits, setup, counts, rng):
        L = setup.lights
        li = hits.light
        A = hits.per_light(L.area)
        # The generating plane's own pdf term, exactly as the gatherer measured it ...
        own = hits.len0 * hits.J if self.exact else hits.J
        if self.k == 1:
            return np.pi * A / (hits.len0 * hits.J)
        # ... plus the k − 1 virtual orientations through the same light point.
        alphas = virtual_orientations(planes.alpha_u[hits.plane], self.k, stratified=self.stratified,
                                      rng=rng)[:, 1:]
        x_local = light_local(L, li, hits.p_light)
        others = smis_orientation_pdfs(x_local, alphas, L.u[li], L.w[li], L.ul[li], L.vl[li],
                                       hits.omega_l, hits.omega_e, exact=self.exact, sin=L.sin[li],
                                       cot=L.cot[li])
        den = own + others.sum(axis=1)
        num = self.k * np.pi * A
        if not self.exact:
            num = num / hits.len0       # k W / Σ_j J_j with W = π L_e A / ‖e‖
        return num / den

    def weight_spec(self, counts):
        # Compiled twin of hit_factor for stratified orientations (a function of the plane's α);
        # i.i.d. virtual orientations draw random numbers per hit and stay in numpy.
        return SMISWeight(self.k, bool(self.exact)) if self.stratified else None


class SMISJacobianPhotonPlanes(_SMISPhotonPlanes):
    """SMIS over ``k`` orientations with Jacobian-only pdfs:
    per-hit factor ``k W / Σ_j J(ê_j)``. Options ``k`` (default 2) and ``stratified`` (default True)."""

    name = "pp_smis_jacobian"
    exact = False


class SMISAllPhotonPlanes(_SMISPhotonPlanes):
    """SMIS over ``k`` orientations with the exact pdfs ``‖e_j‖ J(ê_j)``:
    per-hit factor ``k π L_e A / Σ_j ‖e_j‖ J(ê_j)``. Options ``k`` (default 2) and
    ``stratified`` (default True)."""

    name = "pp_smis_all"
    exact = True
