"""Photon planes for single scattering from parallelogram lights (Deng et al. 2019; CMIS paper §6).

The machinery every photon-plane method shares, baselines and estimators alike:

* :mod:`.setup` — lights, medium, camera rays and triangles of a scene (:func:`photon_plane_setup`);
* :mod:`.generate` — the plane generator (:func:`generate_planes`);
* :mod:`.geometry` — orientation maths (Jacobian, eq. 26's mean Jacobian, light coordinates);
* :mod:`.gather` — the numpy gatherer (:func:`gather_planes`), the reference;
* :mod:`.gather_kernel`, :mod:`.visibility_kernels` — the compiled gatherer and visibility;
* :mod:`.weights` — how a method hands its compiled plane weight to the gatherer;
* :mod:`.renderer` — :class:`PhotonPlaneRenderer`, the progressive pipeline.

A light is a ``rectangle`` shape or any emitting triangle mesh that forms a planar parallelogram
(``transport.quad_lights``); a parallelogram that is not a rectangle is handled in its light
coordinates ``(a, b)`` (:class:`LightArrays`), a rectangle with exactly the rectangle's arithmetic.

Notation (paper §6): light origin ``o``, unit edges ``u``, ``v`` with lengths ``u_l``, ``v_l``,
area ``A``, normal ``n = u × v`` (normalised; ``w``: the unit in-plane vector ⊥ ``u``, ``= v`` on a
rectangle, in which orientations ``α`` are measured); plane edges ``e0`` (the chord ``e``, length
``‖e‖``) and ``e1`` (``ω_l`` times the truncated length); camera ray direction ``ω_e``; Jacobian
``J = |(ê × ω_l)·ω_e|``. A hit's contribution is

    L_e · σ_s · ρ · T(t_cam) · V · [T(t)/P_len(t)] · S / N_planes · N_lights,

where ``t`` is the photon-side distance, ``P_len`` the probability (density, for ``UV``) of the
plane reaching ``t`` and ``S`` the method's grey factor (``S = π A / (‖e‖ J)`` for random
orientation without MIS, eq. 22).
"""
from __future__ import annotations

from .gather import PlaneHits, gather_planes
from .gather_kernel import COMPILED_MAX_TRIANGLES, gather_planes_compiled
from .generate import PlaneSet, chord_through, generate_planes
from .geometry import analytic_orientation_weight, jacobian, light_local, orientation_mean_jacobian
from .renderer import PhotonPlaneRenderer
from .setup import (KIND_NAMES, UALPHA, UT, UV, VT, CameraView, LightArrays, MediumParams, PhotonPlaneSetup,
                    camera_view, photon_plane_setup)
from .weights import compiled_weight

__all__ = [
    "UALPHA", "UT", "VT", "UV", "KIND_NAMES",
    "LightArrays", "MediumParams", "PlaneSet", "CameraView", "PlaneHits",
    "chord_through", "generate_planes", "gather_planes", "camera_view",
    "jacobian", "analytic_orientation_weight", "orientation_mean_jacobian", "PhotonPlaneRenderer",
    "PhotonPlaneSetup", "photon_plane_setup", "light_local", "gather_planes_compiled",
    "COMPILED_MAX_TRIANGLES", "compiled_weight",
]
