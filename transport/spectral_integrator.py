"""Spectral path tracing with C carried wavelengths and per-wavelength path pdfs (paper §5).

Each camera path carries ``C`` wavelengths ``λ_0..λ_{C-1}`` (``lam (n, C)``) drawn by a wavelength
strategy (:class:`WavelengthStrategy`), and is traced with the *driving* wavelength ``λ_0``: BSDF
lobes, dispersive refraction and NEE/BSDF MIS use λ_0. Per path the tracer keeps

* ``β_i = F(x̄, λ_i) / p(x̄|λ_0)`` — the throughput of wavelength i over the driving path pdf, and
* ``r_j = p(x̄|λ_j) / p(x̄|λ_0)`` — the path pdf under each carried wavelength relative to λ_0
  (direction pdfs at every vertex evaluated under λ_j; a delta dispersive refraction sets
  ``r_j = 0`` for the wavelengths whose index differs; free-flight distance pdfs in chromatic
  media). Scenes without dispersion or chromatic media keep ``r ≡ 1`` and never compute it (no
  cost for spectral features a scene does not have).

Every emission or NEE event adds ``Σ_i rgbbar(λ_i)·β_i·L_e(λ_i)·W_i`` (times MIS) to the pixel, with
the spectral weight ``W_i`` of the estimator:

* ``"smis"`` (paper Eq. 12 applied to §5.2; SMIS / SMIS_i / single-wavelength):
  ``W_i = 1 / (p(λ_i) · Σ_j r_j)`` — i.e. ``Σ_i f(x̄,λ_i) / (p(λ_i) Σ_j p(x̄|λ_j))``;
* ``"hero"`` (Eq. 19, HeroMIS): ``W_i = 1 / Σ_j p(λ_j) r_j`` — ``Σ_i f(x̄,λ_i) / Σ_j p(λ_j)p(x̄|λ_j)``;
* ``"cmis"`` (the CMIS balance heuristic, brute force): lane 0 only drives the path (``W_0 = 0``),
  lanes ``1..C`` are evaluated, and the denominator is the marginal ``p̄(x̄) = ∫ p(ξ) p(x̄|ξ) dξ``
  by an N-node quadrature over techniques ``ξ_k`` (``nodes``, lane 0 the driver, r tracked over
  them): ``W_i = 1 / (C p(λ_i) · (1/N) Σ_k r_k)`` (:meth:`WavelengthStrategy.sample_cmis`).

With ``r ≡ 1`` and Mitsuba's stratified sampler, the SMIS weighting is Mitsuba's own spectral film
estimator
``Y_norm · (1/C) Σ_i rgbbar(λ_i) L(λ_i) / p(λ_i)`` (``../shared/mitsuba/NOTES.md`` §5.2).

The scene's spectral data (BSDF spectra, emitter spectra, the wavelength pdf p(λ) ∝ sensor × light
mixture) comes from loading the same XML in Mitsuba's ``scalar_spectral`` variant
(:func:`spectral_view`); homogeneous chromatic media with null boundaries are supported
(:mod:`transport.spectral_media`).
"""
from __future__ import annotations

import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .emitters import AreaEmitter, PointEmitter
from .errors import SceneError, UnsupportedPluginError
from .integrator import BLOCK_PIXELS, camera_rays, path_depth_bound
from .parallel import run_blocks
from .progressive import ProgressiveRenderer
from .rays import SHADOW_EPSILON, spawn_offset
from .sampling import build_frame, dot, power_heuristic, to_local, to_world
from .spectra import (MitsubaWavelengthPdf, Spectrum, WavelengthPdf, film_srgb, sensor_response,
                      spectrum_from_mitsuba_params)
from .spectral_bsdf import SpectralBSDF, from_mitsuba_spectral
from .spectral_media import SpectralMedium, free_flight_factors, sample_free_flight, transmittance
from .spectral_media import from_mitsuba_spectral as medium_from_mitsuba_spectral

__all__ = ["SpectralView", "spectral_view", "load_spectral_scene", "WavelengthStrategy",
           "SpectralPathStats", "trace_spectral", "render_spectral_pass", "SpectralPathTracer"]


# ---------------------------------------------------------------------------------------------
# Scene data in spectral form
# ---------------------------------------------------------------------------------------------

@dataclass
class SpectralView:
    """The spectral side of a :class:`transport.scene.Scene` (indices match the scene's lists).

    Attributes
    ----------
    bsdfs : list of SpectralBSDF, aligned with ``scene.bsdfs``.
    emitter_spectra : list of Spectrum, aligned with ``scene.emitters`` (radiance, or intensity
        for point lights).
    wavelength_pdf : WavelengthPdf
        p(λ) ∝ (x̄+ȳ+z̄) × mixture of the light spectra (paper §5.2), mixture weights ∝ each
        light's sensor-weighted power (area × ∫S·L for area lights, 4π·∫S·I for point lights,
        equal otherwise), 1 % uniform share.
    dispersive : bool
        Some BSDF's pdfs depend on the wavelength (``r_j`` must be tracked).
    media : list of SpectralMedium, aligned with ``scene.media`` (matched by Mitsuba id).
    chromatic_media : bool
        Some medium's σt varies with the wavelength (distance pdfs differ: ``r_j`` is tracked).
    """

    bsdfs: list
    emitter_spectra: list
    wavelength_pdf: WavelengthPdf
    dispersive: bool
    media: list = field(default_factory=list)
    chromatic_media: bool = False


def _xml_defaults(path: Path) -> dict[str, str]:
    """``<default name=... value=...>`` of the top-level scene file."""
    try:
        root = ET.parse(path).getroot()
    except (ET.ParseError, OSError) as exc:
        raise SceneError(f"cannot parse scene {path}: {exc}") from None
    return {e.get("name"): e.get("value") for e in root.iter("default")}


def _cauchy_b(scene, bsdf_id: str) -> float:
    """Dispersion of dielectric ``bsdf_id``: the XML ``<default name="cauchy_b__<id>">`` (default 0).

    It is a ``<default>`` that the XML does not use (stock Mitsuba rejects unknown BSDF
    properties and unused ``$parameters``), so it is read from the top-level file itself.
    """
    key = f"cauchy_b__{bsdf_id}"
    if key in scene.params:
        return float(scene.params[key])
    return float(_xml_defaults(Path(scene.path)).get(key, 0.0))


def spectral_view(scene, *, source=None) -> SpectralView:
    """Build (once, cached on the scene) the spectral data of ``scene``.

    Loads ``scene.path`` (or ``source``: an XML with the same structure whose spectra differ, e.g.
    explicit σt spectra that the RGB loader cannot read) with ``scene.params`` in Mitsuba's
    ``scalar_spectral`` variant and reads every BSDF, emitter and medium spectrum from
    ``mi.traverse``, in the same order as :func:`transport.scene.load_scene` builds its lists
    (media matched by id).

    Raises
    ------
    UnsupportedPluginError
        For unsupported BSDFs, emitter spectra or media.
    """
    cached = scene.__dict__.get("_spectral_view")
    if cached is not None:
        return cached
    import mitsuba as mi
    from .scene import _mitsuba_lock

    where = str(scene.path)
    src = Path(source) if source is not None else Path(scene.path)
    kwargs = {k: str(v) for k, v in scene.params.items()}
    with _mitsuba_lock:
        mi.set_variant("scalar_spectral")
        try:
            ms = mi.load_file(str(src), optimize=False, **kwargs)
        except Exception as exc:
            raise SceneError(f"cannot load scene {scene.path} in scalar_spectral: "
                             f"{str(exc).strip().splitlines()[0]}") from None
        bsdfs: list[SpectralBSDF] = []
        seen: dict[str, int] = {}
        area_spectra: list[Spectrum] = []
        media_by_id: dict[str, SpectralMedium] = {}
        for si, mshape in enumerate(ms.shapes()):
            mb = mshape.bsdf()
            key = mb.id() or f"__shape_{si}"
            if key not in seen:
                seen[key] = len(bsdfs)
                bsdfs.append(from_mitsuba_spectral(mb, where=f"{where} (shape {mshape.id()!r})",
                                                   cauchy_b=_cauchy_b(scene, mb.id())))
            if mshape.emitter() is not None:
                area_spectra.append(_emitter_spectrum(mi, mshape.emitter(), "radiance", where))
            for mm in (mshape.interior_medium(), mshape.exterior_medium()):
                if mm is not None and mm.id() not in media_by_id:
                    media_by_id[mm.id()] = medium_from_mitsuba_spectral(mm, where=where)
        sensor = ms.sensors()[0]
        mm = sensor.get_medium() if hasattr(sensor, "get_medium") else None
        if mm is not None and mm.id() not in media_by_id:
            media_by_id[mm.id()] = medium_from_mitsuba_spectral(mm, where=where)
        others = []
        for me in ms.emitters():
            cls = me.class_name()
            if cls == "AreaLight":
                continue
            if cls == "PointLight":
                others.append(_emitter_spectrum(mi, me, "intensity", where))
            elif cls == "ConstantBackgroundEmitter":
                others.append(_emitter_spectrum(mi, me, "radiance", where))
            else:
                raise UnsupportedPluginError(cls, where, "spectral emitters supported: area, point, constant")
    if len(bsdfs) != len(scene.bsdfs):
        raise SceneError(f"{where}: spectral and RGB loads disagree on the BSDF list "
                         f"({len(bsdfs)} vs {len(scene.bsdfs)})")
    spectra, ai, oi = [], iter(area_spectra), iter(others)
    weights = []
    for e in scene.emitters:
        s = next(ai) if isinstance(e, AreaEmitter) else next(oi)
        spectra.append(s)
        power = s.integral(sensor_response)
        if isinstance(e, AreaEmitter):
            power *= e.area * np.pi
        elif isinstance(e, PointEmitter):
            power *= 4.0 * np.pi
        weights.append(max(power, 0.0))
    w = np.asarray(weights) if weights and sum(weights) > 0 else None
    pdf = WavelengthPdf.from_spectra(spectra, w, uniform_share=0.01)
    media = []
    for hm in scene.media:
        if hm.id not in media_by_id:
            raise SceneError(f"{where}: medium {hm.id!r} not found in the spectral load "
                             f"(media need an id in spectral mode; found {sorted(media_by_id)})")
        media.append(media_by_id[hm.id])
    grid = np.linspace(360.0, 830.0, 95)
    chromatic = any(np.ptp(md.sigma_t.eval(grid)) > 0 for md in media)
    view = SpectralView(bsdfs=bsdfs, emitter_spectra=spectra, wavelength_pdf=pdf,
                        dispersive=any(b.dispersive for b in bsdfs), media=media, chromatic_media=chromatic)
    scene.__dict__["_spectral_view"] = view
    return view


def _emitter_spectrum(mi, emitter, name: str, where: str) -> Spectrum:
    """The ``name`` spectrum (radiance or intensity) of a spectral-variant Mitsuba emitter."""
    params = dict(mi.traverse(emitter))
    try:
        return spectrum_from_mitsuba_params(params, name)
    except ValueError as exc:
        raise UnsupportedPluginError(emitter.class_name(), where, str(exc)) from None


def load_spectral_scene(path, *, params: dict | None = None, source=None):
    """:func:`transport.scene.load_scene` plus the spectral view, built eagerly (``source`` as in
    :func:`spectral_view`). Explicit spectra in the XML (``<spectrum value="λ:v, ...">``) load in
    the RGB core too: Mitsuba's RGB variant converts them to RGB while parsing."""
    from .scene import load_scene

    scene = load_scene(path, params=params)
    spectral_view(scene, source=source)
    return scene


# ---------------------------------------------------------------------------------------------
# Wavelength strategies
# ---------------------------------------------------------------------------------------------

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
    pdf : {"scene", "uniform", "mitsuba"}
        p(λ): the scene's :attr:`SpectralView.wavelength_pdf`, uniform on [360, 830], or Mitsuba's
        own visible-spectrum warp (for parity).
    weighting : {"smis", "hero", "cmis"}
        The spectral weight W_i (module docstring).
    nodes : int
        ``"cmis"`` only: N, the quadrature nodes of the marginal over techniques (a multiple of
        ``count``); 0 otherwise.
    """

    count: int = 4
    draw: str = "stratified"
    pdf: str = "scene"
    weighting: str = "smis"
    nodes: int = 0

    def __post_init__(self):
        if int(self.count) < 1:
            raise ValueError(f"wavelength count must be >= 1, got {self.count}")
        for name, valid in (("draw", ("stratified", "iid", "hero")), ("pdf", ("scene", "uniform", "mitsuba")),
                            ("weighting", ("smis", "hero", "cmis"))):
            if getattr(self, name) not in valid:
                raise ValueError(f"unknown wavelength {name} {getattr(self, name)!r}; valid: {list(valid)}")
        if self.weighting == "cmis":
            if self.draw != "stratified" or int(self.nodes) < 1 or int(self.nodes) % int(self.count):
                raise ValueError(f"cmis weighting needs stratified draws and a node count that is a positive "
                                 f"multiple of the wavelength count, got draw {self.draw!r}, "
                                 f"{self.nodes} nodes, {self.count} wavelengths")
        elif int(self.nodes) != 0:
            raise ValueError(f"quadrature nodes apply to the cmis weighting only, got {self.nodes} with "
                             f"{self.weighting!r}")

    def sampler(self, view: SpectralView):
        if self.pdf == "scene":
            return view.wavelength_pdf
        if self.pdf == "uniform":
            return WavelengthPdf.uniform()
        return MitsubaWavelengthPdf()

    def sample(self, sampler, rng: np.random.Generator, n: int):
        """Draw ``(lam, plam)``, both ``(n, C)``: wavelengths and the technique density p(λ_j)."""
        C = int(self.count)
        if self.draw == "stratified":
            return sampler.sample_stratified(rng.random(n), C)
        if self.draw == "iid":
            return sampler.sample_iid(rng.random((n, C)))
        lam_h, _ = sampler.sample(rng.random(n))
        lam = sampler.rotate_hero(lam_h, C)
        return lam, sampler.pdf(lam)

    def sample_cmis(self, sampler, rng: np.random.Generator, n: int, with_nodes: bool):
        """Draw ``(lam, plam, nodes)`` for the ``"cmis"`` weighting.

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
        lam_e, p_e = sampler.sample_stratified(u, C)
        if with_nodes:
            s = u[:, None] + ((K[:, None] + np.arange(N)) % N) / N
            nodes, p_nodes = sampler.sample(np.where(s >= 1.0, s - 1.0, s))
            lam_d, p_d = nodes[:, :1], p_nodes[:, :1]
        else:
            s = u + K / N
            lam_d, p_d = sampler.sample(np.where(s >= 1.0, s - 1.0, s)[:, None])
            nodes = None
        return np.concatenate([lam_d, lam_e], axis=1), np.concatenate([p_d, p_e], axis=1), nodes


def _spectral_weight(weighting: str, plam: np.ndarray, r: np.ndarray | None) -> np.ndarray:
    """``W_i`` (n, C): SMIS ``1/(p(λ_i) Σ_j r_j)``, hero ``1/Σ_j p(λ_j) r_j`` or CMIS
    ``1/(C p(λ_i) mean_k r_k)`` on lanes ``1..C`` (``r`` over the nodes; lane 0 only drives)."""
    C = plam.shape[1]
    if weighting == "cmis":
        denom = plam * ((C - 1) * (1.0 if r is None else r.mean(axis=1, keepdims=True)))
        W = np.divide(1.0, denom, out=np.zeros(plam.shape), where=denom > 0)
        W[:, 0] = 0.0
        return W
    if weighting == "smis":
        denom = plam * (C if r is None else r.sum(axis=1, keepdims=True))
    else:
        denom = np.broadcast_to((plam.sum(axis=1) if r is None else (plam * r).sum(axis=1))[:, None], plam.shape)
    return np.divide(1.0, denom, out=np.zeros(plam.shape), where=denom > 0)


# ---------------------------------------------------------------------------------------------
# The path loop
# ---------------------------------------------------------------------------------------------

@dataclass
class SpectralPathStats:
    rays: int = 0
    invalid: int = 0

    def add(self, other: "SpectralPathStats"):
        self.rays += other.rays
        self.invalid += other.invalid


def _group(ids: np.ndarray):
    if len(ids) == 0:
        return
    order = np.argsort(ids, kind="stable")
    s = ids[order]
    cuts = np.flatnonzero(np.diff(s)) + 1
    for a, b in zip(np.concatenate([[0], cuts]), np.concatenate([cuts, [len(order)]])):
        yield int(s[a]), order[a:b]


class _EmissionTable:
    """``L_e(λ)`` of every emitter at each path's wavelengths, evaluated once per block of paths
    (the wavelengths of a path never change), or on demand when the table would be large."""

    MAX_ENTRIES = 1 << 22

    def __init__(self, view, lam):
        self.view, self.lam = view, lam
        E = len(view.emitter_spectra)
        self.table = None
        if 0 < E and E * lam.size <= self.MAX_ENTRIES:
            self.table = np.stack([sp.eval(lam) for sp in view.emitter_spectra])   # (E, n, C)

    def __call__(self, emitter_ids, lanes):
        """``L_e`` (m, C) of emitters ``emitter_ids`` (m,) (−1: none) for original paths ``lanes``."""
        if self.table is not None:
            e = np.maximum(emitter_ids, 0)
            return np.where((emitter_ids >= 0)[:, None], self.table[e, lanes], 0.0)
        Le = np.zeros((len(lanes), self.lam.shape[1]))
        for e, g in _group(emitter_ids):
            if e >= 0:
                Le[g] = self.view.emitter_spectra[e].eval(self.lam[lanes[g]])
        return Le


class _QuadratureNodes:
    """The ``"cmis"`` quadrature nodes ``ξ_k`` (n, N) of each original path, and the path pdfs under
    them: free-flight distance pdfs (σt at the nodes cached per medium: a path's nodes never
    change) and dispersive BSDF sampling pdfs."""

    def __init__(self, view, nodes):
        self.view, self.nodes, self.sigma_t = view, nodes, {}

    def free_flight_pdf(self, med_ids, lanes, t, scattered):
        """``p(t | ξ_k)`` (m, N) of the free flights of paths ``lanes`` in media ``med_ids``."""
        st = np.zeros((len(lanes), self.nodes.shape[1]))
        for mid, g in _group(med_ids):
            if mid >= 0:
                if mid not in self.sigma_t:
                    self.sigma_t[mid] = np.maximum(self.view.media[mid].sigma_t.eval(self.nodes), 0.0)
                st[g] = self.sigma_t[mid][lanes[g]]
        return free_flight_factors(st, 0.0, t, scattered)[1]

    def bsdf_pdf(self, bsdf, wi, u1, u2, lanes):
        """Pdfs (m, N) under the nodes of the direction ``bsdf`` samples under lane 0 (the driver)."""
        return bsdf.sample(wi, u1, u2, self.nodes[lanes]).pdf


def _medium_coeffs(view, med_ids, lam):
    """``(σt, σs)`` (m, C) of media ``med_ids`` (m,) (−1: vacuum, zeros) at ``lam`` (m, C)."""
    st = np.zeros(lam.shape)
    ss = np.zeros(lam.shape)
    for mid, g in _group(med_ids):
        if mid >= 0:
            st[g], ss[g] = view.media[mid].coefficients(lam[g])
    return st, ss


class _MediumTopology:
    """Per-primitive medium transitions: interior/exterior medium of each triangle's shape."""

    def __init__(self, scene, view):
        interior = np.array([s.interior for s in scene.shapes], np.int64)
        exterior = np.array([s.exterior for s in scene.shapes], np.int64)
        self.prim_interior = interior[scene.prim_shape]
        self.prim_exterior = exterior[scene.prim_shape]
        self.prim_transition = (self.prim_interior >= 0) | (self.prim_exterior >= 0)
        self.prim_null = np.array([b.is_null for b in view.bsdfs], bool)[scene.prim_bsdf]

    def target(self, prim, ng, d, current):
        """Medium a ray in direction ``d`` enters after crossing triangle ``prim`` (Mitsuba's
        ``si.target_medium(d)``: exterior on the normal's side); unchanged on non-transitions."""
        tr = self.prim_transition[prim]
        side = np.where(dot(d, ng) < 0, self.prim_interior[prim], self.prim_exterior[prim])
        return np.where(tr, side, current)


def _shadow_transmittance(scene, view, topo, p, ng, q, nq, med0, lam, stats):
    """Spectral transmittance (m, C) from points ``p`` to ``q`` through media and null surfaces.

    ``ng``/``nq`` are normals to offset the ends off their surfaces (None or zero rows for medium
    points and point lights); ``q`` may be at infinity (``nq`` ignored, then ``q`` is a direction
    given as ``p + d·inf`` is not representable, see ``directions``). A non-null surface on the
    segment blocks it (transmittance 0).
    """
    m = len(p)
    T = np.ones(lam.shape)
    d = q - p
    dist = np.sqrt(dot(d, d))
    d = d / np.where(dist > 0, dist, 1.0)[:, None]
    o = p.copy()
    if ng is not None:
        has = np.any(ng != 0, axis=1)
        o[has] = spawn_offset(p[has], ng[has], d[has])
    tgt = q.copy()
    if nq is not None:
        has = np.any(nq != 0, axis=1)
        tgt[has] = spawn_offset(q[has], nq[has], -d[has])
    rem = np.sqrt(dot(tgt - o, tgt - o)) * (1.0 - SHADOW_EPSILON)
    med = med0.copy()
    live = np.arange(m)
    for _ in range(64):
        if not len(live):
            break
        hit = scene.tracer.intersect(o[live], d[live], rem[live])
        stats.rays += len(live)
        valid = hit.prim >= 0
        seg = np.where(valid, hit.t, rem[live])
        st, _ = _medium_coeffs(view, med[live], lam[live])
        T[live] *= transmittance(st, seg)
        prim = np.where(valid, hit.prim, 0)
        blocked = valid & ~topo.prim_null[prim]
        T[live[blocked]] = 0.0
        through = valid & ~blocked
        idx = live[through]
        if len(idx):
            ph = o[idx] + hit.t[through][:, None] * d[idx]
            ngh = scene.face_normals[hit.prim[through]]
            med[idx] = topo.target(hit.prim[through], ngh, d[idx], med[idx])
            o[idx] = spawn_offset(ph, ngh, d[idx])
            rem[idx] = rem[idx] - hit.t[through]
        live = idx
    if len(live):
        T[live] = 0.0   # more than 64 null crossings: give up (counted as blocked)
    return T


def _shadow_transmittance_env(scene, view, topo, p, ng, d, med0, lam, stats):
    """As :func:`_shadow_transmittance` for directions ``d`` to an environment (infinite segments)."""
    far = p + d * 1e7
    T = _shadow_transmittance(scene, view, topo, p, ng, far, None, med0, lam, stats)
    # The last segment runs to infinity: any medium left is opaque unless σt = 0 (handled by
    # transmittance() with the 1e7 length to machine precision).
    return T


def _tracks_pdf_ratios(view: SpectralView) -> bool:
    """Some path pdf depends on the wavelength (dispersion or chromatic media): ``r_j`` is tracked."""
    return bool(view.dispersive or view.chromatic_media)


def trace_spectral(scene, view: SpectralView, o, d, lam, plam, rng: np.random.Generator, *,
                   weighting: str = "smis", tmax=None, stats: SpectralPathStats | None = None,
                   nodes=None) -> np.ndarray:
    """Trace camera rays ``(o, d)`` carrying wavelengths ``lam`` and return linear sRGB (n, 3).

    Mitsuba ``path``/``volpath`` semantics (``max_depth``, ``rr_depth``, ``hide_emitters``;
    power-heuristic MIS between NEE and BSDF/phase sampling computed under the driving wavelength;
    NEE only on BSDFs with a smooth lobe; medium scattering counts as a bounce, null boundaries do
    not); the spectral weighting is described in the module docstring. In media, free-flight
    distances are sampled with σt(λ_0) and NEE shadow rays carry the spectral transmittance
    through media and null boundaries (:mod:`transport.spectral_media`).

    Parameters
    ----------
    lam, plam : ndarray (n, C)
        Wavelengths (nm) and their technique densities p(λ_j); lane 0 drives the path.
    weighting : {"smis", "hero", "cmis"}
    nodes : ndarray (n, N), optional
        ``"cmis"``: the quadrature nodes ``ξ_k`` of the marginal, lane 0 equal to ``lam[:, 0]``
        (None where no pdf depends on λ); ``r`` is then tracked over the nodes, not over ``lam``.
    """
    integ = scene.integrator
    max_depth = path_depth_bound(integ.max_depth)  # -1: unbounded, up to the hard bound
    rr_depth, hide_emitters = integ.rr_depth, integ.hide_emitters
    stats = stats if stats is not None else SpectralPathStats()
    n, C = lam.shape
    if max_depth == 0 or n == 0:     # Mitsuba returns nothing at all for max_depth = 0
        return np.zeros((n, 3))
    S = np.zeros((n, C))                            # Σ over events of β_i L_e,i W_i (MIS included)
    lane = np.arange(n)
    beta = np.ones((n, C))                          # F(x̄, λ_i) / p(x̄ | λ_0)
    has_media = bool(view.media)
    if nodes is not None and not np.array_equal(nodes[:, 0], lam[:, 0]):
        raise ValueError("trace_spectral: the first quadrature node must be the driving wavelength")
    if weighting == "cmis" and nodes is None and _tracks_pdf_ratios(view):
        raise ValueError("trace_spectral: the cmis weighting needs its quadrature nodes in a scene whose "
                         "path pdfs depend on the wavelength")
    quad = None if nodes is None else _QuadratureNodes(view, nodes)
    track_r = _tracks_pdf_ratios(view) and (C if nodes is None else nodes.shape[1]) > 1
    r = np.ones((n, C) if nodes is None else nodes.shape) if track_r else None   # p(x̄|λ_j) / p(x̄|λ_0)
    W = _spectral_weight(weighting, plam, r)        # spectral weights W_i at the current prefix
    eta = np.ones(n)
    depth = np.zeros(n, np.int64)
    lam_l, plam_l = lam, plam
    p_prev = np.zeros((n, 3))
    pdf_prev = np.ones(n)
    delta_prev = np.ones(n, bool)
    med = np.full(n, scene.camera.medium if has_media else -1, np.int64)
    topo = _MediumTopology(scene, view) if has_media else None
    es = scene.emitter_set
    emission = _EmissionTable(view, lam)
    bsdfs = view.bsdfs
    # (one dummy entry for a scene without shapes: its rays all miss, the lookups are then masked)
    smooth_of = np.array([b.has_smooth for b in bsdfs] or [False], bool)
    null_of = np.array([b.is_null for b in bsdfs] or [False], bool)
    ray_tmax = tmax
    o = np.asarray(o, np.float64)
    d = np.asarray(d, np.float64)

    def shadow(pp, ngp, ds, live, med_start, lam_s):
        """Visibility (no media) or spectral transmittance (media) of the NEE samples ``ds[live]``
        from points ``pp``: (m, 1) or (m, C)."""
        m = len(pp)
        wi_s, dist_s, q_s, nq_s = ds.wi[live], ds.dist[live], ds.q[live], ds.nq[live]
        fin = np.isfinite(dist_s)
        all_fin = bool(fin.all())
        if not has_media:
            vis = np.ones(m)
            occl = np.zeros(m, bool)
            if all_fin:
                has_n = np.any(nq_s != 0, axis=1)
                q = np.where(has_n[:, None], spawn_offset(q_s, np.where(has_n[:, None], nq_s, 1.0), -wi_s), q_s)
                occl = scene.tracer.occluded_between(pp, ngp, q, None)
            else:
                if fin.any():
                    q, nq = q_s[fin], nq_s[fin]
                    has_n = np.any(nq != 0, axis=1)
                    q = np.where(has_n[:, None], spawn_offset(q, np.where(has_n[:, None], nq, 1.0), -wi_s[fin]), q)
                    occl[fin] = scene.tracer.occluded_between(pp[fin], ngp[fin] if ngp is not None else None, q, None)
                o_inf = pp[~fin] if ngp is None else spawn_offset(pp[~fin], ngp[~fin], wi_s[~fin])
                occl[~fin] = scene.tracer.occluded(o_inf, wi_s[~fin], np.inf)
            stats.rays += m
            vis[occl] = 0.0
            return vis[:, None]
        T = np.zeros(lam_s.shape)
        if fin.any():
            f = np.flatnonzero(fin)
            T[f] = _shadow_transmittance(scene, view, topo, pp[f], None if ngp is None else ngp[f], q_s[f],
                                         nq_s[f], med_start[f], lam_s[f], stats)
        if (~fin).any():
            f = np.flatnonzero(~fin)
            T[f] = _shadow_transmittance_env(scene, view, topo, pp[f], None if ngp is None else ngp[f], wi_s[f],
                                             med_start[f], lam_s[f], stats)
        return T

    while len(lane):
        m = len(lane)
        hit = scene.tracer.intersect(o, d, ray_tmax)
        stats.rays += m
        ray_tmax = None
        si = scene.surface_interaction(hit, o, d)
        u = rng.random((m, 8))

        # ----- Free flight in media, sampled with σt(λ_0) -----
        scat = np.zeros(m, bool)
        if has_media:
            k = np.flatnonzero(med >= 0)
            if len(k):
                st, ss = _medium_coeffs(view, med[k], lam_l[k])
                t_surf = np.where(si.valid[k], hit.t[k], np.inf)
                t = sample_free_flight(st[:, 0], u[k, 7])
                sc = t < t_surf
                f_ff, p_ff = free_flight_factors(st, ss, np.where(sc, t, t_surf), sc)
                p0 = p_ff[:, 0]
                ok = p0 > 0
                beta[k] *= np.where(ok[:, None], f_ff / np.where(ok, p0, 1.0)[:, None], 0.0)
                if track_r:
                    if quad is not None:            # distance pdfs under the nodes' σt
                        p_ff = quad.free_flight_pdf(med[k], lane[k], np.where(sc, t, t_surf), sc)
                    r[k] *= np.where(ok[:, None], p_ff / np.where(ok, p0, 1.0)[:, None], 0.0)
                    W[k] = _spectral_weight(weighting, plam_l[k], r[k])
                scat[k] = sc & ok
                pos_med = np.zeros((m, 3))
                pos_med[k] = o[k] + np.where(sc & ok, t, 0.0)[:, None] * d[k]
        surf = si.valid & ~scat

        # ----- Emission at surface hits (MIS against the previous vertex's NEE) -----
        show = ~(hide_emitters & (depth == 0))
        on_em = surf & (si.emitter >= 0) & show
        if on_em.any():
            k = np.flatnonzero(on_em)
            front = dot(-d[k], si.ns[k]) > 0
            Le = emission(np.where(front, si.emitter[k], -1), lane[k])
            pdf_em = np.where(delta_prev[k], 0.0, es.pdf_area(si.prim[k], p_prev[k], si.p[k], si.ng[k]))
            w = power_heuristic(pdf_prev[k], pdf_em)
            S[lane[k]] += beta[k] * Le * W[k] * w[:, None]
        if es.environment >= 0:
            k = np.flatnonzero(~si.valid & ~scat & show)
            if len(k):
                Le = emission(np.full(len(k), es.environment), lane[k])
                pdf_em = np.where(delta_prev[k], 0.0, es.pdf_environment(len(k)))
                w = power_heuristic(pdf_prev[k], pdf_em)
                S[lane[k]] += beta[k] * Le * W[k] * w[:, None]

        # ----- Split the lanes: medium vertices, null crossings, surface vertices -----
        bid_all = np.where(surf, si.bsdf, 0)
        is_null = surf & null_of[bid_all]
        deep_ok = depth + 1 < max_depth
        next_parts = []     # (lane idx into current arrays, new o, new d, new p_prev, pdf_prev, delta_prev, med)

        # ----- Null boundaries: continue straight on, no bounce -----
        kn = np.flatnonzero(is_null)
        if len(kn):
            pn, ngn = si.p[kn], si.ng[kn]
            new_med = topo.target(si.prim[kn], ngn, d[kn], med[kn]) if has_media else med[kn]
            next_parts.append((kn, spawn_offset(pn, ngn, d[kn]), d[kn], p_prev[kn], pdf_prev[kn],
                               delta_prev[kn], new_med, np.ones(len(kn), bool)))

        # ----- Medium scattering vertices -----
        if has_media and scat.any():
            ks = np.flatnonzero(scat & deep_ok)
            if len(ks):
                x = pos_med[ks]
                dm = d[ks]
                # NEE through media (phase function, power heuristic vs phase sampling)
                ds = es.sample(x, u[ks, 0], u[ks, 1:3]) if len(es) else None
                ph_nee = np.zeros(len(ks))
                if ds is not None:
                    for mid, g in _group(med[ks]):
                        ph_nee[g] = view.media[mid].phase(dot(dm[g], ds.wi[g]))
                    sel = es.select_pmf[np.maximum(ds.emitter, 0)]
                    geo = np.where(ds.delta, 1.0 / np.maximum(sel * ds.dist ** 2, 1e-300),
                                   np.divide(1.0, ds.pdf, out=np.zeros(len(ks)), where=ds.pdf > 0))
                    w_mis = np.where(ds.delta, 1.0, power_heuristic(ds.pdf, ph_nee))
                    Le = emission(ds.emitter, lane[ks])
                    contrib = beta[ks] * Le * W[ks] * (ph_nee * geo * w_mis)[:, None]
                    live = np.flatnonzero(np.any(contrib != 0, axis=1))
                    if len(live):
                        Tr = shadow(x[live], None, ds, live, med[ks][live], lam_l[ks][live])
                        S[lane[ks][live]] += contrib[live] * Tr
                # Phase sampling: f/p = 1 for every wavelength (the phase function is achromatic)
                wo = np.zeros((len(ks), 3))
                pdf_ph = np.zeros(len(ks))
                for mid, g in _group(med[ks]):
                    wo[g] = view.media[mid].sample_phase(dm[g], u[ks[g], 3:5])
                    pdf_ph[g] = view.media[mid].phase(dot(dm[g], wo[g]))
                next_parts.append((ks, x, wo, x, pdf_ph, np.zeros(len(ks), bool), med[ks], np.zeros(len(ks), bool)))

        # ----- Surface vertices -----
        kb = np.flatnonzero(surf & ~is_null & deep_ok)
        if len(kb):
            p, ng, ns, bids = si.p[kb], si.ng[kb], si.ns[kb], si.bsdf[kb]
            wi_w = -d[kb]
            mb = len(kb)
            s_f, t_f = build_frame(ns)
            wi = to_local(wi_w, s_f, t_f, ns)
            lam_b = lam_l[kb]

            # NEE on smooth BSDFs
            nee = np.flatnonzero(smooth_of[bids])
            if len(nee) and len(es):
                ds = es.sample(p[nee], u[kb[nee], 0], u[kb[nee], 1:3])
                wo_l = to_local(ds.wi, s_f[nee], t_f[nee], ns[nee])
                f = np.zeros((len(nee), C))
                pdf_b = np.zeros(len(nee))
                wi_n, lam_n = wi[nee], lam_b[nee]
                for b, g in _group(bids[nee]):
                    wi_g, wo_g = wi_n[g], wo_l[g]
                    f[g] = bsdfs[b].eval(wi_g, wo_g, lam_n[g])
                    pdf_b[g] = bsdfs[b].pdf(wi_g, wo_g, lam_n[g, :1])[:, 0]
                sel = es.select_pmf[np.maximum(ds.emitter, 0)]
                geo = np.where(ds.delta, 1.0 / np.maximum(sel * ds.dist ** 2, 1e-300),
                               np.divide(1.0, ds.pdf, out=np.zeros(len(nee)), where=ds.pdf > 0))
                w_mis = np.where(ds.delta, 1.0, power_heuristic(ds.pdf, pdf_b))
                Le = emission(ds.emitter, lane[kb[nee]])
                kk = kb[nee]
                contrib = beta[kk] * f * Le * W[kk] * (geo * w_mis)[:, None]
                live = np.flatnonzero(np.any(contrib != 0, axis=1))
                if len(live):
                    if has_media:
                        start = topo.target(si.prim[kk][live], ng[nee][live], ds.wi[live], med[kk][live])
                    else:
                        start = None
                    Tr = shadow(p[nee][live], ng[nee][live], ds, live, start, lam_b[nee][live])
                    S[lane[kk][live]] += contrib[live] * Tr

            # BSDF sampling under the driving wavelength
            wo_w = np.zeros((mb, 3))
            f_s = np.zeros((mb, C))
            pdf_s = np.zeros((mb, r.shape[1] if track_r else 1))
            delta = np.zeros(mb, bool)
            valid = np.zeros(mb, bool)
            bs_eta = np.ones(mb)
            u_b = u[kb]
            for b, g in _group(bids):
                bs = bsdfs[b].sample(wi[g], u_b[g, 3], u_b[g, 4:6], lam_b[g])
                wo_w[g] = to_world(bs.wo, s_f[g], t_f[g], ns[g])
                f_s[g], delta[g], valid[g], bs_eta[g] = bs.f, bs.delta, bs.valid, bs.eta
                if not track_r or (nodes is not None and not bsdfs[b].dispersive):
                    pdf_s[g] = bs.pdf[:, :1]        # the same for every wavelength
                elif nodes is None:
                    pdf_s[g] = bs.pdf
                else:                               # same direction (lane 0 drives), pdfs under the nodes
                    pdf_s[g] = quad.bsdf_pdf(bsdfs[b], wi[g], u_b[g, 3], u_b[g, 4:6], lane[kb[g]])
            pdf0 = pdf_s[:, 0]
            safe0 = np.where(pdf0 > 0, pdf0, 1.0)
            beta[kb] *= np.where(valid[:, None], f_s / safe0[:, None], 0.0)
            if track_r:
                r[kb] *= np.where(valid[:, None], pdf_s / safe0[:, None], 0.0)
                W[kb] = _spectral_weight(weighting, plam_l[kb], r[kb])
            eta[kb] *= bs_eta
            beta[kb[~valid]] = 0.0
            new_med = topo.target(si.prim[kb], ng, wo_w, med[kb]) if has_media else med[kb]
            next_parts.append((kb, spawn_offset(p, ng, wo_w), wo_w, p, pdf0, delta, new_med,
                               np.zeros(mb, bool)))

        if not next_parts:
            break
        if len(next_parts) == 1:
            idx, o, d, p_prev, pdf_prev, delta_prev, med, crossing = next_parts[0]
        else:
            idx, o, d, p_prev, pdf_prev, delta_prev, med, crossing = (
                np.concatenate([pt[j] for pt in next_parts]) for j in range(8))
        beta, eta = beta[idx], eta[idx]
        depth = depth[idx] + np.where(crossing, 0, 1)

        # ----- Russian roulette (Mitsuba: after depth += 1, active when depth >= rr_depth) -----
        beta_max = beta.max(axis=1)
        rr = (depth >= rr_depth) & ~crossing
        if rr.any():
            q = np.minimum(beta_max * eta * eta, 0.95)
            survive = ~rr | (u[idx, 6] < q)
            beta = np.where((rr & survive)[:, None], beta / np.where(q > 0, q, 1.0)[:, None], beta)
            keep = survive & (beta_max > 0)
        else:
            keep = beta_max > 0
        bad = ~np.isfinite(beta).all(axis=1)
        if bad.any():
            stats.invalid += int(bad.sum())
            keep &= ~bad
        k2 = np.flatnonzero(keep)
        final = idx[k2]                              # one gather from this bounce's arrays
        lane, W, lam_l = lane[final], W[final], lam_l[final]
        if track_r:                                  # p(λ_j) and r_j are only needed to update W
            r, plam_l = r[final], plam_l[final]
        beta, eta, depth, med = beta[k2], eta[k2], depth[k2], med[k2]
        o, d, p_prev, pdf_prev, delta_prev = o[k2], d[k2], p_prev[k2], pdf_prev[k2], delta_prev[k2]

    # ----- Film: rgb = Y_norm · Σ_i rgbbar(λ_i) S_i  (the 1/C and 1/p(λ_i) are inside W) -----
    bad = ~np.isfinite(S).all(axis=1)
    if bad.any():
        stats.invalid += int(bad.sum())
        S[bad] = 0.0
    return film_srgb(S, lam)


def _render_block(scene, view, strategy, sampler, items, n_pix, seed_seq):
    rng = np.random.default_rng(seed_seq)
    stats = SpectralPathStats()
    pixels = items % n_pix
    o, d, tmax = camera_rays(scene, pixels, rng)
    nodes = None
    if strategy.weighting == "cmis":
        lam, plam, nodes = strategy.sample_cmis(sampler, rng, len(pixels), _tracks_pdf_ratios(view))
    else:
        lam, plam = strategy.sample(sampler, rng, len(pixels))
    rgb = trace_spectral(scene, view, o, d, lam, plam, rng, weighting=strategy.weighting, tmax=tmax, stats=stats,
                         nodes=nodes)
    return pixels, rgb, stats


def _render_block_of_strategy(scene, strategy, items, n_pix, seed_seq):
    """A block for :func:`transport.parallel.run_blocks`: the view and sampler come from the scene
    (cached on it, so forked workers inherit them instead of unpickling them per block)."""
    view = spectral_view(scene)
    return _render_block(scene, view, strategy, strategy.sampler(view), items, n_pix, seed_seq)


def render_spectral_pass(scene, strategy: WavelengthStrategy, seed_seq: np.random.SeedSequence,
                         spp: int = 1):
    """One pass of spectral path tracing: ``spp`` paths per pixel; returns ``(image (H,W,3), stats)``.

    Paths are cut into fixed blocks (fewer paths per block when C is large, to bound memory), each
    with its own stream from ``seed_seq.spawn``, so the image does not depend on thread scheduling.
    """
    view = spectral_view(scene)  # build (and cache on the scene) before any worker forks
    W, H = scene.camera.width, scene.camera.height
    n_pix = W * H
    n_items = n_pix * spp
    lanes = int(strategy.count)
    if strategy.weighting == "cmis":
        lanes += 1                   # the driver's lane
        if _tracks_pdf_ratios(view):  # the nodes' arrays, ~37 kB a path: 4096-path blocks (~150 MB)
            lanes = max(lanes, 16)
    block = max(1024, min(BLOCK_PIXELS, (BLOCK_PIXELS * 4) // lanes))
    starts = list(range(0, n_items, block))
    children = seed_seq.spawn(len(starts))
    scene.tracer
    scene.emitter_set
    results = run_blocks(scene, _render_block_of_strategy,
                         [(strategy, np.arange(a, min(a + block, n_items)), n_pix, ss)
                          for a, ss in zip(starts, children)])
    img = np.zeros((3, n_pix))
    stats = SpectralPathStats()
    for pixels, rgb, st in results:
        for c in range(3):
            img[c] += np.bincount(pixels, weights=rgb[:, c], minlength=n_pix)
        stats.add(st)
    return (img.T / spp).reshape(H, W, 3), stats


class SpectralPathTracer(ProgressiveRenderer):
    """Spectral path tracer with a configurable wavelength strategy (the spectral methods' core).

    Parameters
    ----------
    wavelengths : int, default 4
        C, wavelengths carried per path.
    draw : {"stratified", "iid", "hero"}, default "stratified"
    pdf : {"scene", "uniform", "mitsuba"}, default "scene"
    weighting : {"smis", "hero", "cmis"}, default "smis"
    nodes : int, default 0
        Quadrature nodes of the ``"cmis"`` marginal.
    samples_per_pass : int, default 1

    See :class:`WavelengthStrategy` and the module docstring. Subclasses in ``baselines.spectral``
    and ``estimators.spectral`` fix these to the paper's methods.
    """

    name = "spectral_pt"
    version = "1"
    default_strategy = WavelengthStrategy()

    def __init__(self, *, wavelengths: int | None = None, draw: str | None = None, pdf: str | None = None,
                 weighting: str | None = None, nodes: int | None = None, samples_per_pass: int = 1,
                 **options):
        super().__init__(samples_per_pass=samples_per_pass, **options)
        ds = self.default_strategy
        self.strategy = WavelengthStrategy(
            count=ds.count if wavelengths is None else int(wavelengths),
            draw=ds.draw if draw is None else draw,
            pdf=ds.pdf if pdf is None else pdf,
            weighting=ds.weighting if weighting is None else weighting,
            nodes=ds.nodes if nodes is None else int(nodes))

    def prepare(self, scene, seed, timer):
        return spectral_view(scene)

    def render_pass(self, scene, state, pass_index, samples, rng_seed, timer, counters):
        with timer("trace"):
            img, stats = render_spectral_pass(scene, self.strategy, rng_seed, spp=samples)
        counters["rays"] += stats.rays
        counters["invalid_samples"] += stats.invalid
        return img
