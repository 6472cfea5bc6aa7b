"""Emitters: area (mesh, front side only), point, spot, directional, constant, envmap — sampling
for next-event estimation and evaluation for MIS, matching Mitsuba 3.9.1
(``src/emitters/{area,point,spot,directional,constant,envmap}.cpp``, ``../shared/mitsuba/NOTES.md`` §3).
Spot and directional lights are delta lights: only NEE reaches them.

Emitter selection for NEE is proportional to each emitter's ``sampling_weight`` (uniform by
default), as in ``src/render/scene.cpp``.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .sampling import dot, square_to_uniform_sphere

__all__ = ["AreaEmitter", "PointEmitter", "SpotEmitter", "DirectionalEmitter", "ConstantEmitter", "EnvmapEmitter", "RectLight",
           "DirectSample", "EmitterSet", "spot_falloff", "envmap_tables", "envmap_bilinear", "envmap_eval", "envmap_pdf",
           "envmap_sample"]


@dataclass
class AreaEmitter:
    """Uniform-radiance area light on a triangle mesh (emits on the front side of the shading normal)."""

    shape: int
    radiance: np.ndarray                 # (3,) RGB
    sampling_weight: float = 1.0
    prims: np.ndarray = field(default=None, repr=False)      # (m,) global triangle ids
    areas: np.ndarray = field(default=None, repr=False)      # (m,) triangle areas
    area: float = 0.0
    is_delta = False
    is_environment = False
    plugin = "area"  # the XML plugin name


@dataclass
class PointEmitter:
    position: np.ndarray                 # (3,)
    intensity: np.ndarray                # (3,) W/sr
    sampling_weight: float = 1.0
    is_delta = True
    is_environment = False
    plugin = "point"  # the XML plugin name


@dataclass
class SpotEmitter:
    """Mitsuba's ``spot``: a point light at ``position`` with ``intensity`` (W/sr on its axis) times
    the falloff of :func:`spot_falloff`. ``to_local`` is the inverse of ``to_world``'s linear part
    (the light's axis is local +z); angles in radians."""

    position: np.ndarray                 # (3,)
    intensity: np.ndarray                # (3,)
    to_local: np.ndarray                 # (3, 3)
    cutoff: float                        # cutoff_angle
    beam_width: float
    sampling_weight: float = 1.0
    is_delta = True
    is_environment = False
    plugin = "spot"  # the XML plugin name

    @property
    def cos_cutoff(self) -> float:
        return float(np.cos(self.cutoff))

    @property
    def cos_beam_width(self) -> float:
        return float(np.cos(self.beam_width))

    @property
    def inv_transition_width(self) -> float:
        w = self.cutoff - self.beam_width
        return 1.0 / w if w > 0 else np.inf


@dataclass
class DirectionalEmitter:
    """Mitsuba's ``directional``: irradiance ``irradiance`` (W/m² on a surface facing the light)
    arriving from the unit direction ``to_light`` everywhere (a delta light at infinity)."""

    to_light: np.ndarray                 # (3,) unit, towards the light (= -to_world·(0, 0, 1))
    irradiance: np.ndarray               # (3,)
    sampling_weight: float = 1.0
    is_delta = True
    is_environment = False
    plugin = "directional"  # the XML plugin name


def spot_falloff(e: SpotEmitter, local: np.ndarray) -> np.ndarray:
    """Mitsuba's ``SpotLight::falloff_curve`` for light-space directions ``local`` (n, 3), any
    length: 1 inside the beam, linear in the angle down to 0 at the cutoff."""
    ln = np.sqrt(local[:, 0] * local[:, 0] + local[:, 1] * local[:, 1] + local[:, 2] * local[:, 2])
    cos_t = local[:, 2] / np.where(ln > 0, ln, 1.0)
    with np.errstate(invalid="ignore", over="ignore"):
        ramp = (e.cutoff - np.arccos(np.clip(cos_t, -1.0, 1.0))) * e.inv_transition_width
    return np.where(cos_t > e.cos_cutoff, np.where(cos_t >= e.cos_beam_width, 1.0, ramp), 0.0)


@dataclass
class ConstantEmitter:
    radiance: np.ndarray                 # (3,)
    sampling_weight: float = 1.0
    is_delta = False
    is_environment = True
    plugin = "constant"  # the XML plugin name


@dataclass
class EnvmapEmitter:
    """Mitsuba's ``envmap`` (``src/emitters/envmap.cpp``): a latitude-longitude map at infinity.

    ``data`` (H, W, 3) holds the texels as Mitsuba stores them (linear RGB, without the halo
    columns), ``scale`` multiplies them, ``to_world`` is a rotation (local direction ``d`` maps to
    world ``to_world @ d``). A local direction has ``u = atan2(d.x, −d.z)/2π`` (periodic,
    texel-centred: ``x = u·W − 0.5``) and ``v = acos(d.y)/π`` (align-corners: ``y = v·(H − 1)``),
    bilinearly filtered. Sampling (:func:`envmap_tables`) is piecewise constant over the bilinear
    patches, each weighted by its corners' mean luminance times sin θ at its centre (Mitsuba's
    warp interpolates those weights instead: a different pdf, the same expectation)."""

    data: np.ndarray                     # (H, W, 3)
    scale: float
    to_world: np.ndarray                 # (3, 3) rotation
    sampling_weight: float = 1.0
    id: str = ""
    is_delta = False
    is_environment = True
    plugin = "envmap"  # the XML plugin name

    @property
    def to_local(self) -> np.ndarray:
        return np.ascontiguousarray(np.asarray(self.to_world, np.float64).T)


def envmap_tables(e: EnvmapEmitter) -> tuple[np.ndarray, np.ndarray]:
    """``(cdf, weight)`` over the ``W·(H − 1)`` bilinear patches of ``e`` (patch ``j·W + i`` spans
    texel columns ``i, i + 1 mod W`` and rows ``j, j + 1``); each patch has uv area ``1/(W(H−1))``."""
    H, W = e.data.shape[:2]
    lum = e.data[..., 0] * 0.212671 + e.data[..., 1] * 0.715160 + e.data[..., 2] * 0.072169
    corners = lum[:-1] + lum[1:]
    corners = 0.25 * (corners + np.roll(corners, -1, axis=1))
    sin_mid = np.sin((np.arange(H - 1) + 0.5) / (H - 1) * np.pi)
    weight = np.maximum(corners * sin_mid[:, None], 0.0).ravel()
    if not weight.sum() > 0:            # a black map: any valid pdf (its samples carry 0)
        weight = np.ones_like(weight)
    return np.cumsum(weight), weight


def envmap_uv(e: EnvmapEmitter, d: np.ndarray):
    """Local directions, ``u`` in [0, 1) and ``v`` in [0, 1] of world directions ``d`` (n, 3)."""
    M = e.to_local
    loc = np.stack([M[j, 0] * d[:, 0] + M[j, 1] * d[:, 1] + M[j, 2] * d[:, 2] for j in range(3)], 1)
    u = np.arctan2(loc[:, 0], -loc[:, 2]) * (0.5 / np.pi)
    u = u - np.floor(u)
    v = np.arccos(np.clip(loc[:, 1], -1.0, 1.0)) * (1.0 / np.pi)
    return loc, u, v


def envmap_bilinear(H: int, W: int, u: np.ndarray, v: np.ndarray):
    """Mitsuba's bilinear lookup of an ``H × W`` lat-long map at ``(u, v)``: the left and right
    texel columns ``xa, xb`` (wrapping), the upper row ``ya`` (the lower is ``ya + 1``) and the
    fractions ``fx, fy`` towards the right and lower texels."""
    x = u * W - 0.5
    y = v * (H - 1)
    x0 = np.floor(x)
    y0 = np.minimum(np.floor(y), H - 2)
    xa = x0.astype(np.int64) % W
    return xa, (xa + 1) % W, y0.astype(np.int64), x - x0, y - y0


def envmap_eval(e: EnvmapEmitter, d: np.ndarray) -> np.ndarray:
    """Radiance (n, 3) arriving from world directions ``d`` (Mitsuba's bilinear lookup)."""
    _loc, u, v = envmap_uv(e, d)
    xa, xb, ya, fx, fy = envmap_bilinear(*e.data.shape[:2], u, v)
    D = e.data
    top = D[ya, xa] * (1.0 - fx)[:, None] + D[ya, xb] * fx[:, None]
    bot = D[ya + 1, xa] * (1.0 - fx)[:, None] + D[ya + 1, xb] * fx[:, None]
    return (top * (1.0 - fy)[:, None] + bot * fy[:, None]) * e.scale


def envmap_pdf(e: EnvmapEmitter, cdf: np.ndarray, weight: np.ndarray, d: np.ndarray) -> np.ndarray:
    """Solid-angle pdf of :func:`envmap_sample` for world directions ``d`` (selection excluded)."""
    loc, u, v = envmap_uv(e, d)
    H, W = e.data.shape[:2]
    i = np.floor(u * W - 0.5).astype(np.int64) % W
    j = np.minimum(np.floor(v * (H - 1)), H - 2).astype(np.int64)
    sin_t = np.sqrt(loc[:, 0] * loc[:, 0] + loc[:, 2] * loc[:, 2])
    pdf_uv = weight[j * W + i] * ((W * (H - 1)) / cdf[-1])
    return pdf_uv / (2.0 * np.pi * np.pi * np.maximum(sin_t, 1e-12))


def envmap_sample(e: EnvmapEmitter, cdf: np.ndarray, weight: np.ndarray, u2: np.ndarray):
    """World directions (n, 3) and their solid-angle pdfs for uniforms ``u2`` (n, 2): a patch by
    ``u2[:, 0]`` (its remainder places u in the patch), v in the patch by ``u2[:, 1]``."""
    H, W = e.data.shape[:2]
    total = cdf[-1]
    k = np.minimum(np.searchsorted(cdf, u2[:, 0] * total, side="right"), len(cdf) - 1)
    lo = np.where(k > 0, cdf[np.maximum(k - 1, 0)], 0.0)
    ww = weight[k]
    fx = np.clip((u2[:, 0] * total - lo) / np.where(ww > 0, ww, 1.0), 0.0, 1.0 - 1e-16)
    i, j = k % W, k // W
    u = (i + 0.5 + fx) / W
    u = u - np.floor(u)
    v = (j + u2[:, 1]) / (H - 1)
    theta, phi = v * np.pi, u * (2.0 * np.pi)
    sin_t = np.sin(theta)
    loc = np.stack([np.sin(phi) * sin_t, np.cos(theta), -np.cos(phi) * sin_t], 1)
    M = np.asarray(e.to_world, np.float64)
    d = np.stack([M[r, 0] * loc[:, 0] + M[r, 1] * loc[:, 1] + M[r, 2] * loc[:, 2] for r in range(3)], 1)
    pdf_uv = ww * ((W * (H - 1)) / total)
    pdf = np.where(ww > 0, pdf_uv / (2.0 * np.pi * np.pi * np.maximum(sin_t, 1e-12)), 0.0)
    return d, pdf


@dataclass
class RectLight:
    """An area light on a Mitsuba ``rectangle`` (or a mesh forming a parallelogram): origin corner
    ``origin``, unit edges ``u``, ``v`` with lengths ``u_len``, ``v_len``, front normal ``normal``
    (photon planes need this form)."""

    emitter: int
    origin: np.ndarray
    u: np.ndarray
    v: np.ndarray
    u_len: float
    v_len: float
    normal: np.ndarray
    radiance: np.ndarray

    @property
    def area(self) -> float:
        return self.u_len * self.v_len


@dataclass
class DirectSample:
    """Result of sampling an emitter from reference points ``p`` (all arrays have length n).

    ``weight`` = emitted radiance (or intensity / d²) divided by the solid-angle pdf (selection
    probability included), with no visibility, no BSDF and no MIS. ``pdf`` is the solid-angle pdf
    (0 for delta lights, which have ``delta`` True). ``dist`` is the distance to the sampled point
    (``inf`` for the environment); ``q``/``nq`` the sampled point and its normal (zeros for point
    and environment lights).
    """

    wi: np.ndarray
    dist: np.ndarray
    weight: np.ndarray
    pdf: np.ndarray
    delta: np.ndarray
    emitter: np.ndarray
    q: np.ndarray
    nq: np.ndarray


class EmitterSet:
    """All emitters of a scene with the tables NEE needs."""

    def __init__(self, emitters, vertices, faces, face_normals):
        self.emitters = list(emitters)
        self.V = np.asarray(vertices, np.float64)
        self.F = np.asarray(faces)
        self.face_normals = face_normals
        w = np.array([e.sampling_weight for e in self.emitters], np.float64)
        self.select_pmf = w / w.sum() if len(w) and w.sum() > 0 else w
        self.select_cdf = np.cumsum(self.select_pmf)
        self.prim_emitter = np.full(len(self.F), -1, np.int32)
        for i, e in enumerate(self.emitters):
            if isinstance(e, AreaEmitter):
                self.prim_emitter[e.prims] = i
        self.environment = next((i for i, e in enumerate(self.emitters) if e.is_environment), -1)
        self._tables: dict = {}

    def _area_tables(self, i):
        """Per-triangle ``(cdf, v0, e1, e2, normal)`` of area emitter ``i`` (built once)."""
        tab = self._tables.get(i)
        if tab is None:
            e = self.emitters[i]
            tri = self.F[e.prims]
            v0 = self.V[tri[:, 0]]
            tab = (np.cumsum(e.areas), v0, self.V[tri[:, 1]] - v0, self.V[tri[:, 2]] - v0,
                   self.face_normals[e.prims])
            self._tables[i] = tab
        return tab

    def _envmap_tables(self, i):
        """``envmap_tables`` of envmap emitter ``i`` (built once)."""
        tab = self._tables.get(i)
        if tab is None:
            tab = self._tables[i] = envmap_tables(self.emitters[i])
        return tab

    def __len__(self):
        return len(self.emitters)

    # ----- Sampling (NEE) -----
    def sample(self, p: np.ndarray, u_sel: np.ndarray, u2: np.ndarray) -> DirectSample:
        n = len(p)
        wi = np.zeros((n, 3))
        dist = np.zeros(n)
        weight = np.zeros((n, 3))
        pdf = np.zeros(n)
        delta = np.zeros(n, bool)
        q = np.zeros((n, 3))
        nq = np.zeros((n, 3))
        if not self.emitters:
            return DirectSample(wi, dist, weight, pdf, delta, np.full(n, -1), q, nq)
        single = len(self.emitters) == 1
        idx = np.zeros(n, np.int64) if single else np.minimum(
            np.searchsorted(self.select_cdf, u_sel * self.select_cdf[-1], side="right"), len(self.emitters) - 1)
        for i, e in enumerate(self.emitters):
            m = slice(None) if single else np.nonzero(idx == i)[0]
            if not single and len(m) == 0:
                continue
            sel = self.select_pmf[i]
            if isinstance(e, AreaEmitter):
                # Pick a triangle proportional to area, then a uniform point on it.
                cdf, v0s, e1s, e2s, nrms = self._area_tables(i)
                um = u2[m]
                k = np.minimum(np.searchsorted(cdf, um[:, 0] * cdf[-1], side="right"), len(cdf) - 1)
                # Reuse the remainder of u2[:, 0] for the barycentrics (Mitsuba's DiscreteDistribution.sample_reuse).
                lo = np.where(k > 0, cdf[np.maximum(k - 1, 0)], 0.0)
                u_re = np.clip((um[:, 0] * cdf[-1] - lo) / e.areas[k], 0.0, 1.0 - 1e-16)
                t = np.sqrt(1.0 - u_re)
                b1, b2 = 1.0 - t, t * um[:, 1]
                pts = v0s[k] + e1s[k] * b1[:, None] + e2s[k] * b2[:, None]
                nrm = nrms[k]
                d = pts - p[m]
                d2 = dot(d, d)
                dd = np.sqrt(d2)
                w = d / np.where(dd > 0, dd, 1.0)[:, None]
                cos_l = -dot(w, nrm)               # > 0: the point faces the receiver
                pdf_sa = sel * d2 / (np.maximum(np.abs(cos_l), 1e-300) * e.area)
                ok = (cos_l > 0) & (dd > 0)
                wi[m], dist[m], q[m], nq[m] = w, dd, pts, nrm
                pdf[m] = np.where(ok, pdf_sa, 0.0)
                weight[m] = np.where(ok[:, None], e.radiance[None, :] / np.where(ok, pdf_sa, 1.0)[:, None], 0.0)
            elif isinstance(e, PointEmitter):
                d = e.position[None, :] - p[m]
                d2 = dot(d, d)
                dd = np.sqrt(d2)
                wi[m] = d / np.where(dd > 0, dd, 1.0)[:, None]
                dist[m] = dd
                q[m] = e.position
                weight[m] = e.intensity[None, :] / (sel * np.where(d2 > 0, d2, np.inf))[:, None]
                delta[m] = True
            elif isinstance(e, SpotEmitter):
                d = e.position[None, :] - p[m]
                d2 = dot(d, d)
                dd = np.sqrt(d2)
                w = d / np.where(dd > 0, dd, 1.0)[:, None]
                wi[m] = w
                dist[m] = dd
                q[m] = e.position
                M = e.to_local       # the kernel's order of operations, so both agree to rounding
                local = np.stack([-(M[j, 0] * w[:, 0] + M[j, 1] * w[:, 1] + M[j, 2] * w[:, 2]) for j in range(3)], 1)
                fall = spot_falloff(e, local)
                weight[m] = e.intensity[None, :] * (fall / (sel * np.where(d2 > 0, d2, np.inf)))[:, None]
                delta[m] = True
            elif isinstance(e, DirectionalEmitter):
                wi[m] = e.to_light
                dist[m] = np.inf
                weight[m] = e.irradiance[None, :] / sel
                delta[m] = True
            elif isinstance(e, ConstantEmitter):
                w = square_to_uniform_sphere(u2[m])
                wi[m] = w
                dist[m] = np.inf
                pdf_sa = sel / (4.0 * np.pi)
                pdf[m] = pdf_sa
                weight[m] = e.radiance[None, :] / pdf_sa
            elif isinstance(e, EnvmapEmitter):
                cdf, wt = self._envmap_tables(i)
                w, pdf_d = envmap_sample(e, cdf, wt, u2[m])
                pdf_sa = sel * pdf_d
                ok = pdf_sa > 0
                wi[m] = w
                dist[m] = np.inf
                pdf[m] = pdf_sa
                weight[m] = np.where(ok[:, None], envmap_eval(e, w) / np.where(ok, pdf_sa, 1.0)[:, None], 0.0)
        return DirectSample(wi, dist, weight, pdf, delta, idx, q, nq)

    # ----- Evaluation (emitter hit by a BSDF-sampled ray) -----
    def eval_area(self, prim: np.ndarray, wi_view: np.ndarray, ns: np.ndarray) -> np.ndarray:
        """Radiance leaving area-emitter triangles ``prim`` towards ``wi_view`` (unit, pointing
        away from the surface, i.e. back towards the previous vertex); 0 on back sides and
        non-emitters."""
        out = np.zeros((len(prim), 3))
        em = self.prim_emitter[prim]
        front = dot(wi_view, ns) > 0
        for i, e in enumerate(self.emitters):
            if isinstance(e, AreaEmitter):
                m = (em == i) & front
                out[m] = e.radiance
        return out

    def pdf_area(self, prim: np.ndarray, p_prev: np.ndarray, q: np.ndarray, nq: np.ndarray) -> np.ndarray:
        """Solid-angle pdf with which NEE from ``p_prev`` would have sampled the point ``q`` on
        emitter triangle ``prim`` (selection probability included)."""
        out = np.zeros(len(prim))
        em = self.prim_emitter[prim]
        d = q - p_prev
        d2 = dot(d, d)
        cos_l = np.abs(dot(d, nq)) / np.sqrt(np.where(d2 > 0, d2, 1.0))
        for i, e in enumerate(self.emitters):
            if isinstance(e, AreaEmitter):
                m = em == i
                out[m] = self.select_pmf[i] * d2[m] / (np.maximum(cos_l[m], 1e-300) * e.area)
        return out

    def eval_environment(self, d: np.ndarray) -> np.ndarray:
        """Radiance arriving from world directions ``d`` (n, 3) of escaped rays."""
        out = np.zeros((len(d), 3))
        if self.environment >= 0:
            e = self.emitters[self.environment]
            out[:] = envmap_eval(e, d) if isinstance(e, EnvmapEmitter) else e.radiance
        return out

    def pdf_environment(self, n: int, d: np.ndarray | None = None) -> np.ndarray:
        """Solid-angle pdf (selection included) with which NEE samples the directions ``d`` (n, 3)
        of the environment; a constant environment's needs only ``n``."""
        if self.environment < 0:
            return np.zeros(n)
        e, sel = self.emitters[self.environment], self.select_pmf[self.environment]
        if isinstance(e, EnvmapEmitter):
            if d is None:
                raise ValueError("the envmap's pdf depends on the direction: pass d")
            return sel * envmap_pdf(e, *self._envmap_tables(self.environment), d)
        return np.full(n, sel / (4.0 * np.pi))
