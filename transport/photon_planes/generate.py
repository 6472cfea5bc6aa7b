"""Photon-plane generation (Deng et al. 2019, the authors' ``plane_single.rs``).

Every plane: a uniformly chosen light, a cosine-sampled emission direction ``ω_l``, a length
truncated by an exponential sample of ``σ̄`` (the truncation replaces the photon-side transmittance
by an indicator), and one of the four families of :mod:`.setup`.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..sampling import build_frame, square_to_cosine_hemisphere
from .setup import KIND_NAMES, UALPHA, UT, UV, VT, LightArrays, MediumParams

__all__ = ["PlaneSet", "chord_through", "generate_planes"]


@dataclass
class PlaneSet:
    """N photon planes. ``origin + a·e0 + b·e1``, ``a, b ∈ [0, 1]``.

    For ``UALPHA``/``UT``/``VT``: ``e0`` is the chord on the light, ``e1 = ω_l · t_max``.
    For ``UV``: ``e0 = u·u_l``, ``e1 = v·v_l`` and the origin is ``o + ω_l · t_uv``.
    """

    kind: np.ndarray        # (N,) int8
    light: np.ndarray       # (N,) int32
    origin: np.ndarray      # (N, 3)
    e0: np.ndarray          # (N, 3)
    e1: np.ndarray          # (N, 3)
    len0: np.ndarray        # (N,)
    len1: np.ndarray        # (N,)
    omega_l: np.ndarray     # (N, 3) emission direction
    t_uv: np.ndarray        # (N,) translation distance (UV planes, else 0)
    alpha_u: np.ndarray     # (N,) primary sample of α (UALPHA planes, else 0)

    def __len__(self) -> int:
        return len(self.kind)

    def subset(self, a: int, b: int) -> "PlaneSet":
        """Planes ``a .. b-1`` (views, no copies)."""
        return PlaneSet(*(getattr(self, f)[a:b] for f in self.__dataclass_fields__))

    def take(self, idx: np.ndarray) -> "PlaneSet":
        """The planes ``idx`` (copies, in that order)."""
        return PlaneSet(*(getattr(self, f)[idx] for f in self.__dataclass_fields__))


def chord_through(x0: np.ndarray, dirs: np.ndarray, ul, vl):
    """Where the line ``x0 + s·dir`` leaves the rectangle ``[0, u_l] × [0, v_l]``.

    Parameters
    ----------
    x0 : ndarray (..., 2)
        Points inside the rectangle (light-local coordinates).
    dirs : ndarray (..., 2)
        Unit directions (broadcast against ``x0``).
    ul, vl : float or ndarray broadcastable to ``x0[..., 0]``

    Returns
    -------
    s_minus, s_plus : ndarray (...)
        Distances (>= 0) to the boundary along ``-dir`` and ``+dir``; the chord has length
        ``s_minus + s_plus`` (generator step 4).
    """
    dx, dy = dirs[..., 0], dirs[..., 1]
    x, y = x0[..., 0], x0[..., 1]
    with np.errstate(divide="ignore", invalid="ignore"):
        ax = np.abs(dx)
        ay = np.abs(dy)
        # distance to the x-boundary ahead (+dir) and behind (-dir)
        fx = np.where(dx > 0, ul - x, x) / ax
        bx = np.where(dx > 0, x, ul - x) / ax
        fy = np.where(dy > 0, vl - y, y) / ay
        by = np.where(dy > 0, y, vl - y) / ay
    fx = np.where(ax > 0, fx, np.inf)
    bx = np.where(ax > 0, bx, np.inf)
    fy = np.where(ay > 0, fy, np.inf)
    by = np.where(ay > 0, by, np.inf)
    return np.maximum(np.minimum(bx, by), 0.0), np.maximum(np.minimum(fx, fy), 0.0)


def _cosine_directions(n_world: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Cosine-weighted directions around unit normals ``(m, 3)``; ``cos = 0`` is redrawn (generator step 1)."""
    m = len(n_world)
    local = square_to_cosine_hemisphere(rng.random((m, 2)))
    bad = local[:, 2] <= 0
    while bad.any():
        local[bad] = square_to_cosine_hemisphere(rng.random((int(bad.sum()), 2)))
        bad = local[:, 2] <= 0
    s, t = build_frame(n_world)
    return local[:, 0:1] * s + local[:, 1:2] * t + local[:, 2:3] * n_world


def generate_planes(lights: LightArrays, medium: MediumParams, counts: dict[int, int],
                    rng: np.random.Generator) -> PlaneSet:
    """Generate photon planes, ``counts[kind]`` of each family.

    Every plane: a light chosen uniformly; ``ω_l`` cosine-distributed about its normal; then

    * ``UALPHA``: a uniform point ``x0`` on the light, ``α = π ξ``, the chord through ``x0`` in
      direction ``(cos α, sin α)``; the plane length ``t_max ~ Exp(σ̄)`` (capped at
      ``length_cap``, which changes nothing inside the scene).
    * ``UT`` / ``VT``: the edge ``u`` (at ``v = ξ v_l``) / the edge ``v`` (at ``u = ξ u_l``),
      length ``t_max ~ Exp(σ̄)``.
    * ``UV``: the light rectangle translated along ``ω_l`` by ``t ~ Exp(σ_uv)``.
    """
    parts = []
    for kind, cnt in sorted(counts.items()):
        cnt = int(cnt)
        if cnt <= 0:
            continue
        if kind not in KIND_NAMES:
            raise ValueError(f"unknown plane kind {kind}; valid: {sorted(KIND_NAMES)}")
        li = rng.integers(0, len(lights), cnt).astype(np.int32)
        omega = _cosine_directions(lights.n[li], rng)
        xi = rng.random((cnt, 3))
        if medium.sigma_bar > 0:
            tmax = -np.log1p(-rng.random(cnt)) / medium.sigma_bar
        else:
            rng.random(cnt)
            tmax = np.full(cnt, np.inf)
        tmax = np.minimum(tmax, medium.length_cap)
        L_o, L_u, L_v = lights.origin[li], lights.u[li], lights.v[li]
        ul, vl = lights.ul[li], lights.vl[li]
        zeros = np.zeros(cnt)
        if kind == UALPHA:
            x0 = np.stack([xi[:, 0] * ul, xi[:, 1] * vl], axis=1)
            alpha = np.pi * xi[:, 2]
            ca, sa = np.cos(alpha), np.sin(alpha)
            # ê = cos α u + sin α w in the light coordinates (a, b) (exactly (cos α, sin α) on a rectangle)
            d2 = np.stack([ca - sa * lights.cot[li], sa / lights.sin[li]], axis=1)
            s_m, s_p = chord_through(x0, d2, ul, vl)
            p1 = x0 - d2 * s_m[:, None]
            ehat = ca[:, None] * L_u + sa[:, None] * lights.w[li]
            length0 = s_m + s_p
            origin = L_o + p1[:, 0:1] * L_u + p1[:, 1:2] * L_v
            e0 = ehat * length0[:, None]
            parts.append((np.full(cnt, kind, np.int8), li, origin, e0, omega * tmax[:, None], length0, tmax,
                          omega, zeros, xi[:, 2]))
        elif kind in (UT, VT):
            if kind == UT:
                origin = L_o + L_v * (xi[:, 1] * vl)[:, None]
                e0, length0 = L_u * ul[:, None], ul
            else:
                origin = L_o + L_u * (xi[:, 0] * ul)[:, None]
                e0, length0 = L_v * vl[:, None], vl
            parts.append((np.full(cnt, kind, np.int8), li, origin, e0, omega * tmax[:, None], length0.copy(),
                          tmax, omega, zeros, zeros))
        else:  # UV
            t_uv = -np.log1p(-xi[:, 2]) / medium.sigma_uv
            origin = L_o + omega * t_uv[:, None]
            parts.append((np.full(cnt, kind, np.int8), li, origin, L_u * ul[:, None], L_v * vl[:, None],
                          ul.copy(), vl.copy(), omega, t_uv, zeros))
    if not parts:
        raise ValueError("generate_planes needs at least one plane")
    cols = [np.concatenate(c) for c in zip(*parts)]
    return PlaneSet(*cols)
