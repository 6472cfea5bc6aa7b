"""Photon planes for single scattering from parallelogram lights (Deng et al. 2019; CMIS paper §6).

A light is a ``rectangle`` shape or any emitting triangle mesh that forms a planar parallelogram
(``transport.quad_lights``); a parallelogram that is not a rectangle is handled in its light
coordinates ``(a, b)`` (``LightArrays``), a rectangle with exactly the rectangle's arithmetic.

Shared machinery of every photon-plane method, baselines and estimators alike:

* :func:`generate_planes` — the plane generator of ``../shared/paper/NOTES.md`` §6.2 (the authors'
  ``plane_single.rs``): a uniformly chosen light, a cosine-sampled emission direction ``ω_l``, a
  length truncated by an exponential sample of ``σ̄`` (the truncation replaces the photon-side
  transmittance by an indicator), and one of four plane families — ``UALPHA`` (uniform point,
  uniform orientation ``α``, the chord through the rectangle), ``UT``/``VT`` (a whole light edge
  swept along ``ω_l``) and ``UV`` (the light translated by a free-flight distance).
* :func:`gather_planes` — every plane intersection along every camera ray up to its first
  surface. Planes are rasterised into the (pinhole) image: each plane is clipped to the near plane,
  projected, and for every image row its exact x-extent gives the candidate pixels; each candidate is
  then tested exactly against that pixel's jittered ray (float64). Work is chunked so memory stays
  bounded. Visibility between the point on the camera ray and the point on the light chord uses the
  scene's embreex tracer. This numpy gatherer is the reference (and the path of strategies without
  a compiled weight, and of scenes with more than ``COMPILED_MAX_TRIANGLES`` triangles).
* :func:`gather_planes_compiled` — the same rasterisation, exact tests and weights fused into one
  numba kernel (``transport.photon_plane_kernels``) that adds each hit straight into the image
  (memory O(image + planes)); visibility of chord-plane hits is a lookup in the lower envelope of
  the scene triangles' cuts with the plane (the shadow segment lies in the plane). Image rows are
  interleaved over the cores.
* :class:`PhotonPlaneRenderer` — the :class:`~transport.progressive.ProgressiveRenderer` pipeline
  (camera rays with per-pass jitter, plane generation, gathering; phases "camera", "generate",
  "raster" (set-up / candidate pixels), "gather" (compiled: tests, visibility, weights) or, on the
  numpy path, "intersect" (exact ray/plane tests), "visibility", "shade"); a strategy implements
  :meth:`PhotonPlaneRenderer.plane_counts`, :meth:`PhotonPlaneRenderer.hit_factor` and, for the
  compiled path, :meth:`PhotonPlaneRenderer.weight_spec`.

Notation (NOTES §6): light origin ``o``, unit edges ``u``, ``v`` with lengths ``u_l``, ``v_l``,
area ``A``, normal ``n = u × v`` (normalised; ``w``: the unit in-plane vector ⊥ ``u``, ``= v`` on a
rectangle, in which orientations ``α`` are measured); plane edges ``e0`` (the chord ``e``, length
``‖e‖``) and ``e1`` (``ω_l`` times the truncated length); camera ray direction ``ω_e``; Jacobian
``J = |(ê × ω_l)·ω_e|``. A hit's contribution is

    L_e · σ_s · ρ · T(t_cam) · V · [T(t)/P_len(t)] · S / N_planes · N_lights,

where ``t`` is the photon-side distance, ``P_len`` the probability (density, for ``UV``) of the
plane reaching ``t`` and ``S`` the strategy's grey factor (``S = π A / (‖e‖ J)`` for random
orientation without MIS, eq. 22).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .errors import SceneError
from .media import phase_eval, sampling_coefficient
from .photon_plane_kernels import W_DMIS
from .progressive import PassTimer, ProgressiveRenderer
from .quad_lights import PERPENDICULAR_TOL, check_single_scatter_scene, rect_lights_of
from .sampling import build_frame, square_to_cosine_hemisphere

__all__ = [
    "UALPHA", "UT", "VT", "UV", "KIND_NAMES",
    "LightArrays", "MediumParams", "PlaneSet", "CameraView", "PlaneHits",
    "chord_through", "generate_planes", "gather_planes", "camera_view",
    "jacobian", "analytic_orientation_weight", "orientation_mean_jacobian", "PhotonPlaneRenderer",
    "PhotonPlaneSetup", "photon_plane_setup", "light_local", "WeightSpec", "gather_planes_compiled",
    "COMPILED_MAX_TRIANGLES",
]

UALPHA, UT, VT, UV = 0, 1, 2, 3
KIND_NAMES = {UALPHA: "ualpha", UT: "ut", VT: "vt", UV: "uv"}


# ---------------------------------------------------------------------------------------------
# Inputs: lights, medium, camera
# ---------------------------------------------------------------------------------------------

@dataclass
class LightArrays:
    """Parallelogram lights as arrays (L lights): ``origin + a·u + b·v``, ``a ∈ [0, u_l]``,
    ``b ∈ [0, v_l]`` (``(a, b)``: the light coordinates, a chord's end points and the light point
    are clipped and found in them).

    ``w`` completes ``u`` to an orthonormal frame of the light's plane (orientations ``α`` are
    angles in it: ``ê = cos α u + sin α w``); ``v = cot·u·sin + sin·w``, i.e. ``sin = |u × v|``
    and ``cot = (u·v)/sin``. A rectangle (``|u·v| <= PERPENDICULAR_TOL``) has ``w = v``,
    ``sin = 1`` and ``cot = 0`` exactly, so its arithmetic is the plain rectangle's.
    """

    origin: np.ndarray      # (L, 3) corner
    u: np.ndarray           # (L, 3) unit edge
    v: np.ndarray           # (L, 3) unit edge
    n: np.ndarray           # (L, 3) front normal (unit; u × v for a rectangle)
    ul: np.ndarray          # (L,) edge lengths
    vl: np.ndarray          # (L,)
    radiance: np.ndarray    # (L, 3)
    w: np.ndarray | None = None       # (L, 3) unit, in the plane, ⊥ u (default: from u, v)
    sin: np.ndarray | None = None     # (L,) |u × v|
    cot: np.ndarray | None = None     # (L,) (u·v) / |u × v|

    def __post_init__(self):
        if self.w is None or self.sin is None or self.cot is None:
            cos = np.einsum("ij,ij->i", self.u, self.v)
            rect = np.abs(cos) <= PERPENDICULAR_TOL
            sin = np.where(rect, 1.0, np.linalg.norm(np.cross(self.u, self.v), axis=1))
            w = np.cross(self.n, self.u)
            w /= np.linalg.norm(w, axis=1, keepdims=True)
            self.w = np.where(rect[:, None], self.v, w)
            self.sin = sin
            self.cot = np.where(rect, 0.0, cos / sin)

    @property
    def area(self) -> np.ndarray:
        return self.ul * self.vl * self.sin

    def __len__(self) -> int:
        return len(self.ul)

    @classmethod
    def from_rect_lights(cls, rect_lights) -> "LightArrays":
        """From ``Scene.rect_lights`` (``RectLight(origin, u, v, u_len, v_len, normal, radiance)``;
        the edges need not be perpendicular)."""
        if not rect_lights:
            raise SceneError("photon planes need at least one parallelogram area light")
        o = np.array([np.asarray(r.origin, np.float64) for r in rect_lights])
        u = np.array([np.asarray(r.u, np.float64) for r in rect_lights])
        v = np.array([np.asarray(r.v, np.float64) for r in rect_lights])
        u /= np.linalg.norm(u, axis=1, keepdims=True)
        v /= np.linalg.norm(v, axis=1, keepdims=True)
        n = np.cross(u, v)
        skew = np.abs(np.einsum("ij,ij->i", u, v)) > PERPENDICULAR_TOL
        n[skew] /= np.linalg.norm(n[skew], axis=1, keepdims=True)
        return cls(origin=o, u=u, v=v, n=n,
                   ul=np.array([float(r.u_len) for r in rect_lights]),
                   vl=np.array([float(r.v_len) for r in rect_lights]),
                   radiance=np.array([np.broadcast_to(np.asarray(r.radiance, np.float64), (3,))
                                      for r in rect_lights]))


@dataclass
class MediumParams:
    """The homogeneous medium as the planes use it.

    Attributes
    ----------
    sigma_t, sigma_s : ndarray (3,)
    sigma_bar : float
        Scalar coefficient of the plane-length truncation, ``min_c σt_c`` (NOTES §6.2 step 2).
    sigma_uv : float
        Rate of the ``UV`` planes' translation distance, ``max(σ̄, 1/length_cap)`` (so it is
        defined in a vacuum too).
    length_cap : float
        Planes never extend beyond this length (the scene's bounding-box diagonal): no camera ray
        segment lies further from a light, so the cap changes nothing.
    """

    sigma_t: np.ndarray
    sigma_s: np.ndarray
    g: float
    phase: str
    sigma_bar: float
    sigma_uv: float
    length_cap: float

    @classmethod
    def from_medium(cls, medium, length_cap: float) -> "MediumParams":
        st = np.broadcast_to(np.asarray(medium.sigma_t, np.float64), (3,)).copy()
        ss = np.broadcast_to(np.asarray(medium.sigma_s, np.float64), (3,)).copy()
        sbar = sampling_coefficient(st)
        return cls(sigma_t=st, sigma_s=ss, g=float(getattr(medium, "g", 0.0)),
                   phase=str(getattr(medium, "phase", "isotropic")), sigma_bar=sbar,
                   sigma_uv=max(sbar, 1.0 / length_cap), length_cap=float(length_cap))

    def phase_eval(self, cos_theta) -> np.ndarray:
        return phase_eval(self, cos_theta)


@dataclass
class CameraView:
    """One pass's camera rays (one per pixel, index ``iy·W + ix``) of a pinhole camera.

    ``o = c + near·d`` (origins on the near plane, as Mitsuba); ``tfar`` is the distance from ``o``
    to the first surface (clipped to the scene's bounding box where a ray escapes).
    """

    c: np.ndarray        # (3,) camera centre
    R: np.ndarray        # (3, 3) columns: left, up, forward
    tx: float
    ty: float
    width: int
    height: int
    o: np.ndarray        # (P, 3)
    d: np.ndarray        # (P, 3) unit
    near: np.ndarray     # (P,)
    tfar: np.ndarray     # (P,)
    z_clip: float        # smallest camera-space depth of any ray origin

    def project(self, q: np.ndarray):
        """Camera-space points ``(..., 3)`` with ``z > 0`` -> continuous film coordinates."""
        px = 0.5 * self.width * (1.0 - q[..., 0] / (q[..., 2] * self.tx))
        py = 0.5 * self.height * (1.0 - q[..., 1] / (q[..., 2] * self.ty))
        return px, py


def camera_view(scene, jitter: np.ndarray, bbox: tuple[np.ndarray, np.ndarray]) -> CameraView:
    """Camera rays through pixel ``(ix, iy) + jitter`` and their first-surface distances.

    Parameters
    ----------
    scene : transport.scene.Scene
    jitter : ndarray (H·W, 2)
        Sub-pixel offsets in ``[0, 1)``.
    bbox : (lo, hi)
        Scene bounding box; rays that hit nothing end where they leave it.
    """
    cam = scene.camera
    W, H = cam.width, cam.height
    iy, ix = np.divmod(np.arange(W * H), W)
    o, d, tmax = cam.generate_rays(ix + jitter[:, 0], iy + jitter[:, 1])
    hit = scene.tracer.intersect(o, d, tmax)
    tfar = np.minimum(hit.t, _box_exit(o, d, *bbox))
    tfar = np.minimum(tfar, tmax)
    c = cam.origin
    near = np.einsum("ij,ij->i", o - c[None, :], d)
    tx, ty = cam.tan_half_fov
    R = np.asarray(cam.to_world, np.float64)[:3, :3]
    z_clip = float(np.min((o - c[None, :]) @ R[:, 2]))
    return CameraView(c=c, R=R, tx=float(tx), ty=float(ty), width=W, height=H, o=o, d=d,
                      near=near, tfar=tfar, z_clip=z_clip * (1.0 - 1e-9))


def _box_exit(o, d, lo, hi) -> np.ndarray:
    """Distance along ``o + t d`` to the exit of the box ``[lo, hi]`` (0 if outside)."""
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / d
        t1 = (lo[None, :] - o) * inv
        t2 = (hi[None, :] - o) * inv
    tmax = np.where(np.isnan(t1) | np.isnan(t2), np.inf, np.maximum(t1, t2))
    return np.maximum(np.min(tmax, axis=1), 0.0)


# ---------------------------------------------------------------------------------------------
# Plane generation (NOTES §6.2)
# ---------------------------------------------------------------------------------------------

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
        ``s_minus + s_plus`` (NOTES §6.2 step 4).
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
    """Cosine-weighted directions around unit normals ``(m, 3)``; ``cos = 0`` is redrawn (§6.2 step 1)."""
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
    """Generate photon planes, ``counts[kind]`` of each family (NOTES §6.2).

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


# ---------------------------------------------------------------------------------------------
# Orientation maths (eqs. 22, 25, 26)
# ---------------------------------------------------------------------------------------------

def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``a × b`` over the last axis (broadcasting), without ``np.cross``'s per-call overhead."""
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    return np.stack([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0], axis=-1)


def _dot(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``a · b`` over the last axis (broadcasting)."""
    return a[..., 0] * b[..., 0] + a[..., 1] * b[..., 1] + a[..., 2] * b[..., 2]


def jacobian(ehat: np.ndarray, omega_l: np.ndarray, omega_e: np.ndarray) -> np.ndarray:
    """``J(e, x̄) = |(ê × ω_l)·ω_e| = |ê · (ω_l × ω_e)|`` (eq. 25), broadcasting over ``(..., 3)``."""
    return np.abs(_dot(ehat, _cross(omega_l, omega_e)))


def orientation_mean_jacobian(u: np.ndarray, v: np.ndarray, omega_l: np.ndarray,
                              omega_e: np.ndarray) -> np.ndarray:
    """``(1/π) ∫_0^π |(ê(α) × ω_l)·ω_e| dα = (2/π) sqrt(a² + b²)`` with ``ê(α) = cos α u + sin α v``,
    ``a = (u × ω_l)·ω_e``, ``b = (v × ω_l)·ω_e`` — the denominator of eq. 26."""
    c = _cross(omega_l, omega_e)          # (u × ω_l)·ω_e = u · (ω_l × ω_e)
    a = _dot(u, c)
    b = _dot(v, c)
    return (2.0 / np.pi) * np.sqrt(a * a + b * b)


def light_local(lights: "LightArrays", li: np.ndarray, p: np.ndarray) -> np.ndarray:
    """Light coordinates ``(a, b)`` of points ``p = o + a u + b v`` of the light's plane (m, 2),
    clamped into the light (a rectangle: ``((p − o)·u, (p − o)·v)``)."""
    q = p - lights.origin[li]
    qw = np.einsum("ij,ij->i", q, lights.w[li])
    x = np.clip(np.einsum("ij,ij->i", q, lights.u[li]) - lights.cot[li] * qw, 0.0, lights.ul[li])
    y = np.clip(qw / lights.sin[li], 0.0, lights.vl[li])
    return np.stack([x, y], axis=1)


def analytic_orientation_weight(J: np.ndarray, u: np.ndarray, v: np.ndarray, omega_l: np.ndarray,
                                omega_e: np.ndarray) -> np.ndarray:
    """The closed-form CMIS orientation weight of eq. 26.

    ``w(e, x̄) = |(ê × ω_l)·ω_e| / ((2/π) sqrt(((u × ω_l)·ω_e)² + ((v × ω_l)·ω_e)²))`` — the
    balance heuristic over orientations ``α ∈ [0, π)`` under the assumption that ``‖e‖`` does not
    depend on ``α``; it integrates to one over the orientation measure ``dα/π``.

    Parameters
    ----------
    J : ndarray (m,)
        ``|(ê × ω_l)·ω_e|`` of the plane itself.
    u, v, omega_l, omega_e : ndarray (m, 3)

    Returns
    -------
    ndarray (m,); guarded so that the denominator is never below ``(2/π) J`` (mathematically
    ``sqrt(a² + b²) >= J``), hence finite wherever ``J > 0``.
    """
    den = np.maximum(orientation_mean_jacobian(u, v, omega_l, omega_e), (2.0 / np.pi) * J)
    return np.where(den > 0, J / np.where(den > 0, den, 1.0), 0.0)


# ---------------------------------------------------------------------------------------------
# Gathering
# ---------------------------------------------------------------------------------------------

class PlaneHits:
    """The visible plane intersections of one gather chunk (m hits).

    Stored: ``plane`` (index into ``planes``), ``pixel``, ``omega_e`` (camera ray direction),
    ``t_cam`` (distance from the ray origin), ``t_ph`` (photon-side distance from the light point),
    ``p_hit``, the plane coordinates ``a``, ``b`` and ``dn = ω_e·(e0 × e1)``. Derived on first
    use (so strategies pay only for what they read): ``kind``, ``light``, ``omega_l``, ``len0``
    (``‖e‖``; ``u_l`` for UV), ``J = |dn| / (len0·len1)`` (``|(ê0 × ê1)·ω_e|``; UV: ``|n·ω_e|``)
    and ``p_light`` (the point on the light).
    """

    def __init__(self, *, planes, plane, pixel, omega_e, t_cam, t_ph, p_hit, a, b, dn):
        self.planes = planes
        self.plane, self.pixel, self.omega_e = plane, pixel, omega_e
        self.t_cam, self.t_ph, self.p_hit = t_cam, t_ph, p_hit
        self.a, self.b, self.dn = a, b, dn
        self._cache = {}

    def __len__(self) -> int:
        return len(self.plane)

    def per_light(self, values: np.ndarray) -> np.ndarray:
        """``values[light]`` per hit — or just ``values[0]`` (broadcast) when there is one light."""
        values = np.asarray(values)
        return values[0] if len(values) == 1 else values[self.light]

    def _get(self, key, fn):
        if key not in self._cache:
            self._cache[key] = fn()
        return self._cache[key]

    @property
    def kind(self):
        return self._get("kind", lambda: self.planes.kind[self.plane])

    @property
    def light(self):
        return self._get("light", lambda: self.planes.light[self.plane])

    @property
    def omega_l(self):
        return self._get("omega_l", lambda: self.planes.omega_l[self.plane])

    @property
    def len0(self):
        return self._get("len0", lambda: self.planes.len0[self.plane])

    @property
    def J(self):
        return self._get("J", lambda: np.abs(self.dn) / (self.len0 * self.planes.len1[self.plane]))

    @property
    def p_light(self):
        return self._get("p_light", lambda: _light_point(self.planes, self.plane, self.a, self.b))


def _clip_project(view: CameraView, corners: np.ndarray):
    """Clip quads (n, 4, 3 world) against ``z >= z_clip`` and project: (n, 8) film x, y, valid.

    Sutherland–Hodgman against one plane, vectorised: edge ``i`` contributes its start vertex
    (if inside) and its crossing point (if it crosses); the valid slots, in order, are the clipped
    convex polygon (at most 5 vertices)."""
    q = (corners - view.c[None, None, :]) @ view.R          # camera space
    z = q[..., 2]
    inside = z >= view.z_clip
    A, B = q, np.roll(q, -1, axis=1)
    zA, zB = z, np.roll(z, -1, axis=1)
    inA, inB = inside, np.roll(inside, -1, axis=1)
    cross = inA != inB
    with np.errstate(divide="ignore", invalid="ignore"):
        s = np.where(cross, (view.z_clip - zA) / np.where(cross, zB - zA, 1.0), 0.0)
    P = A + s[..., None] * (B - A)
    P[..., 2] = np.where(cross, view.z_clip, P[..., 2])
    slots = np.stack([A, P], axis=2).reshape(len(q), 8, 3)
    valid = np.stack([inA, cross], axis=2).reshape(len(q), 8)
    zs = np.where(valid, slots[..., 2], 1.0)
    slots[..., 2] = zs
    px, py = view.project(slots)
    return px, py, valid


def _compact_polygon(px, py, valid):
    """Move valid slots first (order kept) and pad with the first vertex (closes the polygon)."""
    order = np.argsort(~valid, axis=1, kind="stable")
    px = np.take_along_axis(px, order, axis=1)
    py = np.take_along_axis(py, order, axis=1)
    cnt = valid.sum(axis=1)
    pad = np.arange(8)[None, :] >= cnt[:, None]
    px = np.where(pad, px[:, :1], px)
    py = np.where(pad, py[:, :1], py)
    return px, py


def _row_extents(px, py, rows):
    """x-extent of convex polygons (m, 8) within the bands ``[row, row + 1]`` (m,)."""
    y0 = rows.astype(np.float64)[:, None]
    y1 = y0 + 1.0
    inband = (py >= y0) & (py <= y1)
    xmin = np.where(inband, px, np.inf).min(axis=1)
    xmax = np.where(inband, px, -np.inf).max(axis=1)
    xa, ya = px, py
    xb, yb = np.roll(px, -1, axis=1), np.roll(py, -1, axis=1)
    dy = yb - ya
    ok = dy != 0
    inv = np.where(ok, 1.0 / np.where(ok, dy, 1.0), 0.0)
    lo_e, hi_e = np.minimum(ya, yb), np.maximum(ya, yb)
    for Y in (y0, y1):
        crosses = ok & (Y >= lo_e) & (Y <= hi_e)
        xc = xa + (Y - ya) * (xb - xa) * inv
        xmin = np.minimum(xmin, np.where(crosses, xc, np.inf).min(axis=1))
        xmax = np.maximum(xmax, np.where(crosses, xc, -np.inf).max(axis=1))
    return xmin, xmax


def _expand(starts: np.ndarray, counts: np.ndarray):
    """Flattened ``(owner, start + k)`` for ``k < counts[owner]``."""
    total = int(counts.sum())
    owner = np.repeat(np.arange(len(counts)), counts)
    first = np.cumsum(counts) - counts
    k = np.arange(total) - np.repeat(first, counts)
    return owner, np.repeat(starts, counts) + k


def _exact_test_constants(planes: PlaneSet, view: CameraView) -> np.ndarray:
    """Per-plane constants ``(N, 10)`` of the exact ray/plane test: ``Nrm, A, B, h``.

    Relative to the camera centre ``c``: the ray ``c + τ d`` meets the plane at ``τ = h / (d·Nrm)``,
    where its plane coordinates are ``a = α0 + τ d·g0`` and ``b = β0 + τ d·g1``, i.e.
    ``a = d·A / d·Nrm`` and ``b = d·B / d·Nrm`` with ``A = α0 Nrm + h g0``, ``B = β0 Nrm + h g1``
    (``g0``, ``g1``: the dual basis of ``e0``, ``e1`` in the plane)."""
    Nrm = np.cross(planes.e0, planes.e1)
    nn = np.einsum("ij,ij->i", Nrm, Nrm)
    g0 = np.cross(planes.e1, Nrm) / nn[:, None]
    g1 = np.cross(Nrm, planes.e0) / nn[:, None]
    cP = view.c[None, :] - planes.origin
    h = -np.einsum("ij,ij->i", cP, Nrm)
    A = np.einsum("ij,ij->i", cP, g0)[:, None] * Nrm + h[:, None] * g0
    B = np.einsum("ij,ij->i", cP, g1)[:, None] * Nrm + h[:, None] * g1
    return np.concatenate([Nrm, A, B, h[:, None]], axis=1)


def _shadow_offsets(planes: PlaneSet, lights: LightArrays) -> np.ndarray:
    """Light-end shadow offsets per plane ``(N, 2)``: ``δ / cos θ_l`` and ``δ`` (see :func:`_occluded`;
    ``cos θ_l`` is constant over a plane, ``δ = (1 + max|p_light|)·RAY_EPSILON`` per light)."""
    from .rays import RAY_EPSILON
    corners = np.stack([lights.origin, lights.origin + lights.u * lights.ul[:, None],
                        lights.origin + lights.v * lights.vl[:, None],
                        lights.origin + lights.u * lights.ul[:, None] + lights.v * lights.vl[:, None]], 1)
    mag = 1.0 + np.abs(corners).max(axis=(1, 2))                      # (L,) >= 1 + max|p_light|
    cos_l = np.abs(_dot(planes.omega_l, lights.n[planes.light]))
    delta = mag[planes.light] * RAY_EPSILON
    return np.stack([delta / np.maximum(cos_l, 1e-300), delta], axis=1)


def gather_planes(planes: PlaneSet, lights: LightArrays, view: CameraView, tracer,
                  on_hits, *, chunk: int = 1 << 20, exhaustive: bool = False,
                  timer: PassTimer | None = None, counters: dict | None = None) -> None:
    """Find every visible plane intersection of every camera ray and hand them to ``on_hits``.

    Parameters
    ----------
    planes : PlaneSet
    lights : LightArrays
    view : CameraView
        One ray per pixel; hits with ``0 < t_cam < tfar`` count.
    tracer : transport.rays.Tracer
        For the visibility test between ``p_hit`` and ``p_light`` (the light's own surface
        excluded by the tracer's shadow epsilon).
    on_hits : callable(PlaneHits)
        Called once per chunk with the visible hits.
    chunk : int
        Bound on the candidate (plane, pixel) pairs handled at once (memory is O(chunk)).
    exhaustive : bool
        Test every (plane, ray) pair instead of rasterising (for tests: rays need not come from
        the pinhole ``view.c``/``view.R``; O(planes × rays)).
    """
    timer = timer or PassTimer()
    counters = counters if counters is not None else {}
    counters["planes"] = counters.get("planes", 0) + len(planes)
    with timer("raster"):
        # One contiguous array per component: 1-D gathers are cheaper than strided ones.
        consts = [np.ascontiguousarray(x) for x in _exact_test_constants(planes, view).T]
        d_cols = [np.ascontiguousarray(view.d[:, i]) for i in range(3)]
        tau_lim = np.stack([view.near, view.near + view.tfar], axis=1)   # hits: near < τ < near + tfar
    if exhaustive:
        P = len(view.d)
        chunks = ((np.repeat(np.arange(a, b), P), np.tile(np.arange(P), b - a))
                  for a, b in _chunk_bounds(np.full(len(planes), P), chunk))
    else:
        chunks = _raster_candidates(planes, view, chunk, timer)
    with timer("raster"):
        shadow_off = _shadow_offsets(planes, lights)
    any_uv_plane = bool(np.any(planes.kind == UV))
    for own, pix in chunks:
        with timer("intersect"):
            counters["candidates"] = counters.get("candidates", 0) + len(pix)
            Nx, Ny, Nz, Ax, Ay, Az, Bx, By, Bz, hh = (c[own] for c in consts)
            dx, dy, dz = (c[pix] for c in d_cols)
            dn = dx * Nx
            dn += dy * Ny
            dn += dz * Nz
            aa = dx * Ax
            aa += dy * Ay
            aa += dz * Az
            bb = dx * Bx
            bb += dy * By
            bb += dz * Bz
            with np.errstate(divide="ignore", invalid="ignore"):
                inv = 1.0 / dn
                aa *= inv
                bb *= inv
                tau = hh * inv
            lim = tau_lim[pix]
            hit = ((dn != 0) & (aa >= 0) & (aa <= 1) & (bb >= 0) & (bb <= 1)
                   & (tau > lim[:, 0]) & (tau < lim[:, 1]))
            sel = np.nonzero(hit)[0]
            if len(sel) == 0:
                continue
            pl = own[sel]
            pix = pix[sel]
            aa, bb, dn = aa[sel], bb[sel], dn[sel]
            t_cam = tau[sel] - view.near[pix]
            d = view.d[pix]
            p_hit = view.o[pix] + d * t_cam[:, None]
            t_ph = bb * planes.len1[pl]
            is_uv = planes.kind[pl] == UV if any_uv_plane else None
            if is_uv is not None and is_uv.any():
                t_ph[is_uv] = planes.t_uv[pl[is_uv]]
            counters["plane_hits"] = counters.get("plane_hits", 0) + len(pl)
        with timer("visibility"):
            vis = ~_occluded(tracer, planes, pl, p_hit, aa, bb, t_ph, shadow_off, is_uv, lights)
        if not vis.any():
            continue
        with timer("shade"):
            if not vis.all():
                pl, pix, d, t_cam, t_ph = pl[vis], pix[vis], d[vis], t_cam[vis], t_ph[vis]
                aa, bb, dn, p_hit = aa[vis], bb[vis], dn[vis], p_hit[vis]
            on_hits(PlaneHits(planes=planes, plane=pl, pixel=pix, omega_e=d, t_cam=t_cam, t_ph=t_ph,
                              p_hit=p_hit, a=aa, b=bb, dn=dn))


def _occluded(tracer, planes, pl, p_hit, aa, bb, t_ph, shadow_off, is_uv, lights) -> np.ndarray:
    """Shadow test from the medium point ``p_hit`` to the light point.

    For chord planes the segment runs along ``-ω_l`` over the photon distance ``t``, so the shadow
    ray needs no normalisation; it stops short of the light by (at least) the offset the tracer's
    own rule (``transport.rays.spawn_offset`` plus ``SHADOW_EPSILON``, as
    ``Tracer.occluded_between``) gives the light end: ``(1 + max|p|)·RAY_EPSILON / cos θ_l`` along
    the ray, with ``max|p|`` bounded per light (capped for grazing planes, see below). ``UV`` planes
    (whose light point is off the plane) use ``Tracer.occluded_between``."""
    from .rays import SHADOW_EPSILON
    occ = np.zeros(len(p_hit), bool)
    chord = slice(None) if is_uv is None else np.nonzero(~is_uv)[0]
    off = shadow_off[pl[chord]]
    # A grazing plane (cos θ_l → 0) would need an unbounded along-ray offset; cap it at half the
    # segment (its far end then stays 0.5·t·cos θ_l off the light's plane, far above float32
    # precision for any t that is not itself within the epsilon of the light).
    off = np.minimum(off[:, 0], np.maximum(0.5 * t_ph[chord], off[:, 1]))
    tmax = t_ph[chord] * (1.0 - SHADOW_EPSILON) - off
    ok = tmax > 0
    o_c = tracer.occluded(p_hit[chord], -planes.omega_l[pl[chord]], np.where(ok, tmax, 0.0))
    occ[chord] = o_c & ok           # within the epsilon of the light: visible
    if is_uv is not None and is_uv.any():
        q = np.nonzero(is_uv)[0]
        p_light = _light_point(planes, pl[q], aa[q], bb[q])
        occ[q] = tracer.occluded_between(p_hit[q], None, p_light, lights.n[planes.light[pl[q]]])
    return occ


def _light_point(planes: PlaneSet, pl, aa, bb) -> np.ndarray:
    """The light point of hits at plane coordinates ``(a, b)``: ``origin + a·e0`` on chord planes,
    ``origin + a·e0 + b·e1 − t_uv·ω_l`` on ``UV`` planes."""
    p = planes.origin[pl] + planes.e0[pl] * aa[:, None]
    uv = planes.kind[pl] == UV
    if uv.any():
        q = pl[uv]
        p[uv] += planes.e1[q] * bb[uv, None] - planes.omega_l[q] * planes.t_uv[q, None]
    return p


def _raster_candidates(planes: PlaneSet, view: CameraView, chunk: int, timer: PassTimer):
    """Yield ``(plane, pixel)`` candidate chunks: every pixel whose (jittered) ray may meet a plane.

    Each plane is clipped to ``z >= z_clip`` and projected; for each image row its exact x-extent
    over the band ``[row, row + 1]`` gives the pixels (a pixel's sample lies in its own square, so
    nothing is missed; ``tests/test_photon_planes.py`` checks this against the exhaustive test)."""
    W = view.width
    with timer("raster"):
        idx, px, py, r0, nrows = _raster_setup(planes, view)
    # Chunk the (plane, row) pairs so that each chunk's candidate pixels stay bounded.
    for a, b in _chunk_bounds(nrows, max(1, chunk // 16)):     # rows are split again below
        with timer("raster"):
            owner, rows = _expand(r0[a:b], nrows[a:b])
            owner += a
            xmin, xmax = _row_extents(px[owner], py[owner], rows)
            ok = (xmax >= 0) & (xmin < W) & (xmin <= xmax)
            owner, rows, xmin, xmax = owner[ok], rows[ok], xmin[ok], xmax[ok]
            c0 = np.clip(np.floor(xmin), 0, W - 1).astype(np.int64)
            ncols = np.clip(np.floor(xmax), 0, W - 1).astype(np.int64) - c0 + 1
        for ca, cb in _chunk_bounds(ncols, chunk):
            with timer("raster"):
                pr, cols = _expand(c0[ca:cb], ncols[ca:cb])
                pr += ca
                pix = rows[pr] * W + cols
                own = idx[owner[pr]]
            yield own, pix


def _raster_setup(planes: PlaneSet, view: CameraView):
    """Planes that project into the image: ``idx``, their clipped, projected, compacted polygons
    ``px``, ``py`` (len(idx), 8), first row ``r0`` and row count ``nrows``."""
    W, H = view.width, view.height
    corners = np.stack([planes.origin, planes.origin + planes.e0,
                        planes.origin + planes.e0 + planes.e1, planes.origin + planes.e1], axis=1)
    px, py, valid = _clip_project(view, corners)
    with np.errstate(invalid="ignore"):
        ymin = np.where(valid, py, np.inf).min(axis=1)
        ymax = np.where(valid, py, -np.inf).max(axis=1)
        keep = (valid.any(axis=1) & (ymax >= 0) & (ymin < H)
                & (np.where(valid, px, -np.inf).max(axis=1) >= 0)
                & (np.where(valid, px, np.inf).min(axis=1) < W))
    idx = np.nonzero(keep)[0]
    px, py = _compact_polygon(px[idx], py[idx], valid[idx])
    r0 = np.clip(np.floor(ymin[idx]), 0, H - 1).astype(np.int64)
    nrows = np.clip(np.floor(ymax[idx]), 0, H - 1).astype(np.int64) - r0 + 1
    return idx, px, py, r0, nrows


def _chunk_bounds(sizes: np.ndarray, limit: int):
    """Consecutive index ranges whose summed ``sizes`` stay near ``limit`` (one item may exceed it)."""
    n = len(sizes)
    if n == 0:
        return []
    cum = np.cumsum(sizes)
    bounds = []
    a = 0
    while a < n:
        base = cum[a - 1] if a > 0 else 0
        b = int(np.searchsorted(cum, base + limit, side="right"))
        b = max(b, a + 1)
        bounds.append((a, min(b, n)))
        a = b
    return bounds


# ---------------------------------------------------------------------------------------------
# Compiled gathering of chord planes (transport.photon_plane_kernels)
# ---------------------------------------------------------------------------------------------

# Above this many scene triangles the per-plane envelope (O(triangles) per plane) stops paying
# off against embreex shadow rays: the numpy path is used.
COMPILED_MAX_TRIANGLES = 4096


@dataclass(frozen=True)
class WeightSpec:
    """A strategy's grey factor ``S`` in compiled form (``transport.photon_plane_kernels.W_*``).

    ``mode``: ``W_UALPHA`` (``π A/(‖e‖ J)``), ``W_ANALYTIC`` (eq. 26), ``W_DMIS`` (balance
    heuristic over UT/VT/UV with plane counts ``n_ut``, ``n_vt``, ``n_uv``) or ``W_SMIS`` (``k``
    stratified orientations, ``exact``: true chord lengths in the pdfs)."""

    mode: int
    k: int = 1
    exact: bool = False
    n_ut: int = 0
    n_vt: int = 0
    n_uv: int = 0


def gather_planes_compiled(planes: PlaneSet, setup: PhotonPlaneSetup, view: CameraView,
                           weight: WeightSpec, n_total: float, *, timer: PassTimer | None = None,
                           counters: dict | None = None, threads: int | None = None) -> np.ndarray:
    """Gather planes with the fused kernel: the flat image ``(H·W, 3)``.

    The same hits as :func:`gather_planes` (rasterised candidates, the exact float64 test) and the
    same weights as the strategies' ``hit_factor``; visibility of chord-plane hits from the in-plane
    lower envelope of ``setup.triangles``, of ``UV``-plane hits (``W_DMIS`` only) from float64
    shadow rays against the triangles near the plane's prism (module
    ``transport.photon_plane_kernels``). ``threads`` (default: the cores) each take every
    ``threads``-th image row, so the image does not depend on it. ``n_total``: planes of the whole
    pass. Counters: ``planes``, ``candidates``, ``plane_hits`` (before visibility),
    ``visible_hits``; phases "raster" (set-up) and "gather" (the kernel)."""
    from concurrent.futures import ThreadPoolExecutor

    from .parallel import default_workers
    from .photon_plane_kernels import gather_planes_kernel
    from .rays import RAY_EPSILON, SHADOW_EPSILON

    timer = timer if timer is not None else PassTimer()
    counters = counters if counters is not None else {}
    is_uv = np.ascontiguousarray(planes.kind == UV)
    if weight.mode != W_DMIS and is_uv.any():
        raise ValueError("the compiled gatherer weights UV planes for W_DMIS only")
    med, lights = setup.medium, setup.lights
    W, H = view.width, view.height
    P = W * H
    grey = bool(np.all(med.sigma_t == med.sigma_t[0]))
    isotropic = med.phase == "isotropic" or med.g == 0.0
    scalar = grey and len(lights) == 1       # one colour for every hit: accumulate one channel
    acc = np.zeros((P, 1 if scalar else 3))
    colw = np.ascontiguousarray(lights.radiance * med.sigma_s[None, :], np.float64)
    counters["planes"] = counters.get("planes", 0) + len(planes)
    if len(planes):
        with timer("raster"):
            consts = _exact_test_constants(planes, view)
            idx, px, py, r0, nrows = _raster_setup(planes, view)
            shadow_off = np.ascontiguousarray(_shadow_offsets(planes, lights))
            lim1 = view.near + view.tfar
            tris = setup.triangles if setup.triangles is not None else np.zeros((0, 3, 3))
            c = np.ascontiguousarray
            args = (c(idx, np.int64), c(px, np.float64), c(py, np.float64), c(r0, np.int64),
                    c(r0 + nrows - 1, np.int64), c(consts), c(planes.origin, np.float64), c(planes.e0, np.float64),
                    c(planes.e1, np.float64), c(planes.omega_l, np.float64), c(planes.len0, np.float64),
                    c(planes.len1, np.float64), c(planes.light, np.int64), c(planes.alpha_u, np.float64),
                    is_uv, c(planes.t_uv, np.float64), shadow_off, c(view.o, np.float64), c(view.d, np.float64), c(view.near, np.float64), c(lim1, np.float64), int(W),
                    c(tris, np.float64), c(lights.origin, np.float64),
                    c(lights.u, np.float64), c(lights.v, np.float64), c(lights.n, np.float64),
                    c(lights.ul, np.float64), c(lights.vl, np.float64), c(lights.w, np.float64),
                    c(lights.sin, np.float64), c(lights.cot, np.float64), colw, c(med.sigma_t, np.float64),
                    float(med.sigma_bar), float(med.sigma_uv), grey, bool(isotropic), float(med.g),
                    int(weight.mode), int(weight.k), bool(weight.exact), int(weight.n_ut), int(weight.n_vt),
                    int(weight.n_uv), float(len(lights)) / float(n_total), float(SHADOW_EPSILON), float(RAY_EPSILON),
                    acc)
        G = max(1, min(int(threads or default_workers()), H))
        stats = np.zeros((G, 3), np.int64)
        with timer("gather"):
            if G == 1:
                gather_planes_kernel(*args, 0, 1, stats[0])
            else:
                with ThreadPoolExecutor(G) as ex:
                    list(ex.map(lambda t: gather_planes_kernel(*args, t, G, stats[t]), range(G)))
        tot = stats.sum(axis=0)
        for key, v in zip(("candidates", "plane_hits", "visible_hits"), tot):
            counters[key] = counters.get(key, 0) + int(v)
    if scalar:
        return acc * colw[0][None, :]
    return acc


# ---------------------------------------------------------------------------------------------
# The renderer pipeline shared by every strategy
# ---------------------------------------------------------------------------------------------

@dataclass
class PhotonPlaneSetup:
    """Per-render state: lights, medium, bounding box."""

    lights: LightArrays
    medium: MediumParams
    bbox: tuple[np.ndarray, np.ndarray]
    # The tracer's triangles (T, 3, 3) as Embree holds them (float32 vertices, here in float64), for
    # the compiled in-plane visibility; None: unknown (the numpy path traces shadow rays instead).
    triangles: np.ndarray | None = None


def photon_plane_setup(scene) -> PhotonPlaneSetup:
    """Check that ``scene`` is a photon-plane scene and collect what the planes need.

    Raises
    ------
    SceneError
        One line: no light, an emitter that is not a parallelogram (a ``rectangle`` shape or a
        mesh forming one), a light of zero area, a camera outside a homogeneous medium, or a scene
        whose Mitsuba meaning is not single scattering
        (``transport.quad_lights.check_single_scatter_scene``).
    """
    check_single_scatter_scene(scene, "photon planes")
    lights = LightArrays.from_rect_lights(rect_lights_of(scene, "photon planes"))
    pts = np.concatenate([np.asarray(scene.vertices64, np.float64), scene.camera.origin[None, :]])
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    pad = 1e-4 * max(float(np.max(hi - lo)), 1e-6)
    lo, hi = lo - pad, hi + pad
    cap = float(np.linalg.norm(hi - lo)) * 1.001
    medium = MediumParams.from_medium(scene.media[scene.camera.medium], cap)
    tris = None
    if getattr(scene, "vertices", None) is not None and getattr(scene, "faces", None) is not None:
        faces = np.asarray(scene.faces, np.int64).reshape(-1, 3)
        tris = np.ascontiguousarray(np.asarray(scene.vertices, np.float32)[faces], np.float64).reshape(-1, 3, 3)
    return PhotonPlaneSetup(lights=lights, medium=medium, bbox=(lo, hi), triangles=tris)


class PhotonPlaneRenderer(ProgressiveRenderer):
    """Base class of the photon-plane methods: single scattering from parallelogram lights.

    Budget unit: planes (``sample_unit = "planes"``); a pass generates ``samples`` planes and
    gathers them along one jittered camera ray per pixel, so each pass image is an independent
    unbiased estimate. A strategy implements :meth:`plane_counts` (how many planes of each family)
    and :meth:`hit_factor` (the grey factor ``S`` of each visible hit, see the module docstring).

    Parameters
    ----------
    samples_per_pass : int
        Planes per pass (default 256).
    chunk : int
        Numpy path: candidate (plane, pixel) pairs per gather chunk and thread (memory bound,
        default 2^17).
    groups : int
        Numpy path: plane groups gathered on parallel threads (default 2, the core count of the
        target machine); part of the result's definition (each group draws its own random numbers,
        which only i.i.d. SMIS orientations use).
    compiled : bool
        Gather with the compiled kernel where the strategy has a :meth:`weight_spec` (default
        True; False forces the numpy reference path, for tests and debugging).
    """

    sample_unit = "planes"
    biased = False

    def __init__(self, *, samples_per_pass: int = 256, chunk: int = 1 << 17, groups: int = 2,
                 compiled: bool = True, **options):
        if int(groups) != groups or groups < 1:
            raise ValueError(f'"groups" must be an integer >= 1, got {groups!r}')
        super().__init__(samples_per_pass=samples_per_pass, **options)
        self.chunk = int(chunk)
        self.groups = int(groups)
        self.compiled = bool(compiled)

    # ----- Strategy duties -----
    def plane_counts(self, n: int) -> dict[int, int]:
        """Planes of each family for a pass of ``n`` planes (default: all ``UALPHA``)."""
        return {UALPHA: n}

    def hit_factor(self, planes: PlaneSet, hits: PlaneHits, setup: PhotonPlaneSetup,
                   counts: dict[int, int], rng: np.random.Generator) -> np.ndarray:
        """Grey factor ``S`` (m,) of every hit: the estimator is ``F·E(t)·S/N`` (module docstring)."""
        raise NotImplementedError(f"{type(self).__name__} must implement hit_factor()")

    def weight_spec(self, counts: dict[int, int]) -> WeightSpec | None:
        """The compiled form of :meth:`hit_factor` (None: the strategy has none, gather in numpy)."""
        return None

    # ----- Pipeline -----
    def prepare(self, scene, seed, timer):
        return photon_plane_setup(scene)

    def render_pass(self, scene, state: PhotonPlaneSetup, pass_index, samples, rng_seed, timer, counters):
        cam_seed, plane_seed, strat_seed = rng_seed.spawn(3)
        W, H = scene.camera.width, scene.camera.height
        with timer("camera"):
            view = camera_view(scene, np.random.default_rng(cam_seed).random((W * H, 2)), state.bbox)
        counts = self.plane_counts(int(samples))
        with timer("generate"):
            planes = generate_planes(state.lights, state.medium, counts, np.random.default_rng(plane_seed))
        image = self.gather_image(planes, state, view, scene.tracer, counts, np.random.default_rng(strat_seed),
                                  timer, counters)
        return image.reshape(H, W, 3)

    def _compiled_weight(self, counts, setup: PhotonPlaneSetup) -> WeightSpec | None:
        """The weight spec if the compiled gatherer applies: enabled, the scene's triangles known and
        at most ``COMPILED_MAX_TRIANGLES``, and ``hit_factor`` not overridden below ``weight_spec``
        (a subclass that changes the weight in numpy only keeps the numpy path)."""
        if not self.compiled or setup.triangles is None or len(setup.triangles) > COMPILED_MAX_TRIANGLES:
            return None
        mro = type(self).__mro__
        owner_hf = next(c for c in mro if "hit_factor" in c.__dict__)
        owner_ws = next(c for c in mro if "weight_spec" in c.__dict__)
        if not issubclass(owner_ws, owner_hf):
            return None
        return self.weight_spec(counts)

    def gather_image(self, planes: PlaneSet, setup: PhotonPlaneSetup, view: CameraView, tracer,
                     counts: dict[int, int], rng: np.random.Generator, timer: PassTimer | None = None,
                     counters: dict | None = None, exhaustive: bool = False) -> np.ndarray:
        """Gather ``planes`` along ``view``'s rays: the flat image ``(H·W, 3)`` of this estimate.

        The compiled gatherer (:func:`gather_planes_compiled`, visibility from ``setup.triangles``)
        runs when :meth:`weight_spec` gives the strategy's weight; strategies without a compiled
        weight, scenes whose triangles are unknown or too many, and ``exhaustive`` (tests) use the
        numpy path (:meth:`gather_image_numpy`, shadow rays through ``tracer``). Both give the same
        hits and weights (``tests/test_photon_planes.py``)."""
        timer = timer if timer is not None else PassTimer()
        counters = counters if counters is not None else {}
        spec = None if exhaustive else self._compiled_weight(counts, setup)
        if spec is not None and spec.mode != W_DMIS and bool(np.any(planes.kind == UV)):
            spec = None      # the kernel weights UV planes for discrete MIS only
        n_total = float(len(planes))
        if spec is None:
            return self.gather_image_numpy(planes, setup, view, tracer, counts, rng, timer, counters,
                                           exhaustive, n_total=n_total)
        return gather_planes_compiled(planes, setup, view, spec, n_total, timer=timer, counters=counters)

    def gather_image_numpy(self, planes: PlaneSet, setup: PhotonPlaneSetup, view: CameraView, tracer,
                           counts: dict[int, int], rng: np.random.Generator, timer: PassTimer | None = None,
                           counters: dict | None = None, exhaustive: bool = False,
                           n_total: float | None = None) -> np.ndarray:
        """The numpy gatherer (:func:`gather_planes` and :meth:`hit_factor`): flat image ``(H·W, 3)``.

        The planes are split into ``self.groups`` fixed groups, gathered on as many threads (numpy
        and embreex release the GIL), each with its own image, counters and a child of ``rng``; the
        images are summed in group order, so the result does not depend on the scheduling. Phase
        times are summed over the threads. ``n_total``: planes of the whole pass (default: these)."""
        timer = timer if timer is not None else PassTimer()
        counters = counters if counters is not None else {}
        n_total = float(len(planes)) if n_total is None else float(n_total)
        G = max(1, min(self.groups, len(planes)))
        bounds = np.linspace(0, len(planes), G + 1).astype(int)
        rngs = rng.spawn(G)

        def work(g):
            t_g, c_g = PassTimer(), {}
            acc_g = self._gather_group(planes.subset(bounds[g], bounds[g + 1]), setup, view, tracer, counts,
                                       rngs[g], n_total, t_g, c_g, exhaustive)
            return acc_g, t_g, c_g

        if G == 1:
            results = [work(0)]
        else:
            from concurrent.futures import ThreadPoolExecutor
            with ThreadPoolExecutor(G) as ex:
                results = list(ex.map(work, range(G)))
        acc = results[0][0]
        for acc_g, t_g, c_g in results[1:]:
            acc += acc_g
        for _, t_g, c_g in results:
            for k, v in t_g.times.items():
                timer.times[k] += v
            for k, v in c_g.items():
                counters[k] = counters.get(k, 0) + v
        return acc

    def _gather_group(self, planes, setup, view, tracer, counts, rng, n_total, timer, counters, exhaustive):
        """Gather one group of planes (``n_total``: planes in the whole pass) into a flat image."""
        med, lights = setup.medium, setup.lights
        n_lights = float(len(lights))
        P = view.width * view.height
        acc = np.zeros((P, 3))

        grey = bool(np.all(med.sigma_t == med.sigma_t[0]))
        isotropic = med.phase == "isotropic" or med.g == 0.0
        # Grey medium and one light: every hit's colour is the same, so accumulate one channel.
        scalar = grey and len(lights) == 1
        acc1 = np.zeros(P) if scalar else None
        has_uv = bool(np.any(planes.kind == UV))

        def on_hits(h: PlaneHits):
            S = self.hit_factor(planes, h, setup, counts, rng)
            # Colour factors: L_e σ_s ρ T(t_cam) and the photon-side term T(t)/P_len(t).
            scale = S * (n_lights / n_total)
            if isotropic:
                scale *= 1.0 / (4.0 * np.pi)
            else:
                scale *= med.phase_eval(-_dot(h.omega_l, h.omega_e))
            is_uv = h.kind == UV if has_uv else None
            any_uv = has_uv and bool(is_uv.any())
            s_ref = np.where(is_uv, med.sigma_uv, med.sigma_bar) if any_uv else med.sigma_bar
            if any_uv:
                scale = np.where(is_uv, scale / med.sigma_uv, scale)
            if grey:   # one exponential per hit instead of six
                st = med.sigma_t[0]
                scale *= np.exp(-(st - s_ref) * h.t_ph - st * h.t_cam)
                if scalar:
                    acc1[:] += np.bincount(h.pixel, weights=scale, minlength=P)
                    return
                col = lights.radiance[h.light] * med.sigma_s[None, :]
                w = [scale * col[:, ch] for ch in range(3)]
            else:
                s_ref = np.asarray(s_ref)[..., None] if any_uv else s_ref
                val = (lights.radiance[h.light] * med.sigma_s[None, :]
                       * np.exp(-(med.sigma_t[None, :] - s_ref) * h.t_ph[:, None]
                                - med.sigma_t[None, :] * h.t_cam[:, None]) * scale[:, None])
                w = [val[:, ch] for ch in range(3)]
            for ch in range(3):
                acc[:, ch] += np.bincount(h.pixel, weights=w[ch], minlength=P)

        gather_planes(planes, lights, view, tracer, on_hits, chunk=self.chunk, exhaustive=exhaustive,
                      timer=timer, counters=counters)
        if scalar:
            acc += acc1[:, None] * (lights.radiance[0] * med.sigma_s)[None, :]
        return acc
