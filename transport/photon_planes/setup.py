"""What every photon-plane method reads from a scene: parallelogram lights, the homogeneous medium,
one pass's camera rays and the scene's triangles (:func:`photon_plane_setup`).

Plane families: ``UALPHA`` (a chord through a uniform light point at a uniform orientation ``α``),
``UT``/``VT`` (a whole light edge swept along ``ω_l``) and ``UV`` (the light translated by a
free-flight distance).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import SceneError
from ..media import phase_eval, sampling_coefficient
from ..quad_lights import PERPENDICULAR_TOL, check_single_scatter_scene, rect_lights_of

__all__ = ["UALPHA", "UT", "VT", "UV", "KIND_NAMES", "LightArrays", "MediumParams", "CameraView",
           "camera_view", "PhotonPlaneSetup", "photon_plane_setup"]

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
        Scalar coefficient of the plane-length truncation, ``min_c σt_c`` (generator step 2).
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


@dataclass
class PhotonPlaneSetup:
    """Per-render state: lights, medium, bounding box."""

    lights: LightArrays
    medium: MediumParams
    bbox: tuple[np.ndarray, np.ndarray]
    # The tracer's triangles (T, 3, 3) as Embree holds them (float32 vertices, here in float64), for
    # the compiled in-plane visibility; None: unknown (the numpy path traces shadow rays instead).
    triangles: np.ndarray | None = None
    # One camera ray per pixel for the whole render (``one_spp`` mode); None: a fresh one per pass.
    view: CameraView | None = None
    # The render's heavy-tail statistics (``tail.TailAccumulator``); None: not kept.
    tail: object | None = None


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
