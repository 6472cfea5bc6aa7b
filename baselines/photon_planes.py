"""Photon-plane baselines for single scattering (Deng et al. 2019; CMIS paper §6).

Three prior estimators over the shared generator/gatherer of :mod:`transport.photon_planes`:

* :class:`AnalyticPhotonPlanes` (``"pp_analytic"``) — the closed-form orientation weight of eq. 26
  (the chord length ``‖e‖`` assumed independent of the orientation); the baseline the tables
  compare against (the authors' ``cmis`` strategy).
* :class:`UAlphaPhotonPlanes` (``"pp_ualpha"``) — random orientation, no orientation MIS
  (``CMIS_u``; the authors' ``ualpha``).
* :class:`DiscreteMISPhotonPlanes` (``"pp_dmis"``) — the balance heuristic over three fixed plane
  families: u-aligned (``UT``), v-aligned (``VT``) and light-translated (``UV``) planes (the
  authors' ``discrete_mis``).

All three are unbiased. See :class:`transport.photon_planes.PhotonPlaneRenderer` for the pipeline
and the parameters (``samples_per_pass`` planes per pass, ``chunk``). Each ``hit_factor`` (numpy)
has its compiled twin here: a weight record (:class:`UAlphaWeight`, :class:`AnalyticWeight`,
:class:`DiscreteMISWeight`) registered with its per-hit function (``ualpha_weight``,
``analytic_weight``, ``dmis_weight``), which the shared gather kernel calls (``transport.photon_planes.weights``); the
tests check that both give the same images.
"""
from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from transport.jit import kernel
from transport.photon_planes import (UT, UV, VT, PhotonPlaneRenderer, compiled_weight, jacobian,
                                     orientation_mean_jacobian)
from transport.photon_planes.weights import nmax, no_plane_state, no_scratch

__all__ = ["UAlphaPhotonPlanes", "AnalyticPhotonPlanes", "DiscreteMISPhotonPlanes", "UAlphaWeight",
           "AnalyticWeight", "DiscreteMISWeight"]

_TWO_OVER_PI = 2.0 / np.pi


# ----- Compiled plane weights (the per-hit grey factor S; see transport.photon_planes.weights) -----

@kernel(inline="always")
def ualpha_weight(spec, scratch, P, pl, L, li, M, uv, a, t_ph, dx, dy, dz, J, L0, cx, cy, cz):
    """Random orientation, no MIS (eq. 22): ``S = π A / (‖e‖ J)``."""
    area = L.ul[li] * L.vl[li] * L.sin[li]
    return np.pi * area / (L0 * J)


@kernel(inline="always")
def analytic_weight(spec, scratch, P, pl, L, li, M, uv, a, t_ph, dx, dy, dz, J, L0, cx, cy, cz):
    """Eq. 26: ``S = π A / (‖e‖ (2/π) sqrt(((u × ω_l)·ω_e)² + ((w × ω_l)·ω_e)²))``, the
    denominator kept at least ``(2/π) J`` against rounding."""
    area = L.ul[li] * L.vl[li] * L.sin[li]
    a_ = L.u[li, 0] * cx + L.u[li, 1] * cy + L.u[li, 2] * cz
    b_ = L.w[li, 0] * cx + L.w[li, 1] * cy + L.w[li, 2] * cz
    mean_J = _TWO_OVER_PI * math.sqrt(a_ * a_ + b_ * b_)
    return np.pi * area / (L0 * nmax(mean_J, _TWO_OVER_PI * J))


@kernel(inline="always")
def dmis_weight(spec, scratch, P, pl, L, li, M, uv, a, t_ph, dx, dy, dz, J, L0, cx, cy, cz):
    """Balance heuristic over the UT, VT and UV families: ``S = N P_len,own / Σ_s n_s q_s``
    (:class:`DiscreteMISPhotonPlanes`)."""
    T_bar = math.exp(-M.sigma_bar * t_ph)
    q_ut = T_bar * abs(L.u[li, 0] * cx + L.u[li, 1] * cy + L.u[li, 2] * cz) / (np.pi * L.vl[li] * L.sin[li])
    q_vt = T_bar * abs(L.v[li, 0] * cx + L.v[li, 1] * cy + L.v[li, 2] * cz) / (np.pi * L.ul[li] * L.sin[li])
    q_uv = M.sigma_uv * math.exp(-M.sigma_uv * t_ph) * abs(
        L.n[li, 0] * dx + L.n[li, 1] * dy + L.n[li, 2] * dz) / np.pi
    den = spec.n_ut * q_ut + spec.n_vt * q_vt + spec.n_uv * q_uv
    p_len = M.sigma_uv * math.exp(-M.sigma_uv * t_ph) if uv else T_bar
    n_counts = spec.n_ut + spec.n_vt + spec.n_uv
    return n_counts * p_len / den if den > 0 else 0.0


class UAlphaWeight(NamedTuple):
    """Compiled weight record of :class:`UAlphaPhotonPlanes` (no parameters)."""


class AnalyticWeight(NamedTuple):
    """Compiled weight record of :class:`AnalyticPhotonPlanes` (no parameters)."""


class DiscreteMISWeight(NamedTuple):
    """Compiled weight record of :class:`DiscreteMISPhotonPlanes`: the pass's plane counts per family."""

    n_ut: int
    n_vt: int
    n_uv: int


compiled_weight(UAlphaWeight, scratch=no_scratch, per_plane=no_plane_state, per_hit=ualpha_weight)
compiled_weight(AnalyticWeight, scratch=no_scratch, per_plane=no_plane_state, per_hit=analytic_weight)
compiled_weight(DiscreteMISWeight, scratch=no_scratch, per_plane=no_plane_state, per_hit=dmis_weight,
                handles_uv=True)


class UAlphaPhotonPlanes(PhotonPlaneRenderer):
    """Photon planes with a uniformly random orientation and no MIS (``CMIS_u``, eq. 22).

    Each hit contributes ``W / J`` with the stored weight ``W = π L_e A / ‖e‖`` and
    ``J = |(ê × ω_l)·ω_e|``, which diverges where the camera ray runs parallel to the plane.
    See ``PhotonPlaneRenderer`` for the parameters.
    """

    name = "pp_ualpha"

    def hit_factor(self, planes, hits, setup, counts, rng):
        A = hits.per_light(setup.lights.area)
        return np.pi * A / (hits.len0 * hits.J)

    def weight_spec(self, counts):
        return UAlphaWeight()


class AnalyticPhotonPlanes(PhotonPlaneRenderer):
    """Photon planes weighted by the closed-form CMIS orientation weight (eq. 26).

    ``w = J / ((2/π) sqrt(((u × ω_l)·ω_e)² + ((v × ω_l)·ω_e)²))`` replaces ``1/J`` by the inverse
    mean Jacobian over orientations, so each hit contributes ``W / ((2/π) sqrt(a² + b²))``. The
    weight is exact CMIS balance heuristic only if ``‖e‖`` were constant; it is a valid partition of
    unity over orientations either way, so the estimator is unbiased. ``u``, ``v``: an orthonormal
    frame of the light's plane (a parallelogram's ``u`` and ``w``, ``LightArrays``).
    See ``PhotonPlaneRenderer`` for the parameters.
    """

    name = "pp_analytic"

    def hit_factor(self, planes, hits, setup, counts, rng):
        L = setup.lights
        A = hits.per_light(L.area)
        mean_J = orientation_mean_jacobian(hits.per_light(L.u), hits.per_light(L.w), hits.omega_l,
                                           hits.omega_e)
        # sqrt(a² + b²) >= J mathematically; guard against rounding so the factor stays finite.
        den = np.maximum(mean_J, (2.0 / np.pi) * hits.J)
        return np.pi * A / (hits.len0 * den)

    def weight_spec(self, counts):
        return AnalyticWeight()


class DiscreteMISPhotonPlanes(PhotonPlaneRenderer):
    """Balance heuristic over the fixed plane families UT, VT and UV (multi-sample MIS, eq. 4).

    A pass of ``n`` planes generates ``n_t`` planes of each family (``n // 3``, the remainder going
    to UT then VT). For a path through light point ``x0``, direction ``ω_l`` and photon distance
    ``t``, the families' densities (per unit of the shared path measure) are

    * ``q_UT = T̄(t) |(u × ω_l)·ω_e| / (π v_l sin θ)``, ``q_VT = T̄(t) |(v × ω_l)·ω_e| / (π u_l sin θ)``
      (``T̄(t) = e^{-σ̄ t}``: the probability that the truncated plane reaches ``t``; ``θ`` the
      light's corner angle, 90° for a rectangle: ``v_l sin θ`` is the width across the UT planes);
    * ``q_UV = σ_uv e^{-σ_uv t} |n·ω_e| / π`` (the translation distance is sampled),

    and every hit contributes ``f / Σ_s n_s q_s``. See ``PhotonPlaneRenderer`` for the parameters.
    """

    name = "pp_dmis"
    families = (UT, VT, UV)

    def plane_counts(self, n):
        if n < 3:
            raise ValueError(f"pp_dmis needs at least 3 planes per pass (one per family), got {n}")
        base, rem = divmod(int(n), 3)
        return {k: base + (i < rem) for i, k in enumerate(self.families)}

    def hit_factor(self, planes, hits, setup, counts, rng):
        L, med = setup.lights, setup.medium
        li = hits.light
        t = hits.t_ph
        T_bar = np.exp(-med.sigma_bar * t)
        q = {
            UT: T_bar * jacobian(L.u[li], hits.omega_l, hits.omega_e) / (np.pi * L.vl[li] * L.sin[li]),
            VT: T_bar * jacobian(L.v[li], hits.omega_l, hits.omega_e) / (np.pi * L.ul[li] * L.sin[li]),
            UV: med.sigma_uv * np.exp(-med.sigma_uv * t) * np.abs(
                np.einsum("ij,ij->i", L.n[li], hits.omega_e)) / np.pi,
        }
        den = sum(counts[k] * q[k] for k in self.families)
        # The own family's length probability (S = N · P_len,own / Σ n_s q_s, see the module notes).
        p_len = np.where(hits.kind == UV, med.sigma_uv * np.exp(-med.sigma_uv * t), T_bar)
        n_total = float(sum(counts.values()))
        return np.where(den > 0, n_total * p_len / np.where(den > 0, den, 1.0), 0.0)

    def weight_spec(self, counts):
        return DiscreteMISWeight(int(counts.get(UT, 0)), int(counts.get(VT, 0)), int(counts.get(UV, 0)))
