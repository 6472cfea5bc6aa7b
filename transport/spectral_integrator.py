"""Spectral path tracing with C carried wavelengths and per-wavelength path pdfs (paper §5).

Each camera path carries ``C`` wavelengths ``λ_0..λ_{C-1}`` (``lam (n, C)``) drawn by a wavelength
strategy (:class:`WavelengthStrategy`), and is traced with the *driving* wavelength ``λ_0``: BSDF
lobes, dispersive refraction and NEE/BSDF MIS use λ_0. Per path the tracer keeps

* ``β_i = F(x̄, λ_i) / p(x̄|λ_0)`` — the throughput of wavelength i over the driving path pdf, and
* ``r_j = p(x̄|λ_j) / p(x̄|λ_0)`` — the path pdf under each carried wavelength relative to λ_0
  (direction pdfs at every vertex evaluated under λ_j; a delta dispersive refraction sets
  ``r_j = 0`` for the wavelengths whose index differs). Scenes without dispersion keep ``r ≡ 1``
  and never compute it (no cost for non-spectral features).

Every emission or NEE event adds ``Σ_i rgbbar(λ_i)·β_i·L_e(λ_i)·W_i`` (times MIS) to the pixel, with
the spectral weight ``W_i`` of the estimator:

* ``"smis"`` (paper §5.2, SMIS / SMIS_i / CMIS / single-wavelength):
  ``W_i = 1 / (p(λ_i) · Σ_j r_j)`` — i.e. ``Σ_i f(x̄,λ_i) / (p(λ_i) Σ_j p(x̄|λ_j))``;
* ``"hero"`` (Eq. 19, HeroMIS): ``W_i = 1 / Σ_j p(λ_j) r_j`` — ``Σ_i f(x̄,λ_i) / Σ_j p(λ_j)p(x̄|λ_j)``.

With ``r ≡ 1`` and Mitsuba's sampler both reduce to Mitsuba's spectral film estimator
``Y_norm · (1/C) Σ_i rgbbar(λ_i) L(λ_i) / p(λ_i)`` (``../shared/mitsuba/NOTES.md`` §5.2).

The scene's spectral data (BSDF spectra, emitter spectra, the wavelength pdf p(λ) ∝ sensor × light
mixture) comes from loading the same XML in Mitsuba's ``scalar_spectral`` variant
(:func:`spectral_view`). Surfaces only for now: scenes with media raise
:class:`~transport.errors.UnsupportedPluginError`.
"""
from __future__ import annotations

import re
import xml.etree.ElementTree as ET
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .emitters import AreaEmitter, ConstantEmitter, PointEmitter
from .errors import SceneError, UnsupportedPluginError
from .integrator import BLOCK_PIXELS, block_pool, camera_rays
from .progressive import ProgressiveRenderer
from .rays import spawn_offset
from .sampling import build_frame, dot, power_heuristic, to_local, to_world
from .spectra import (CIE_Y_NORMALIZATION, MitsubaWavelengthPdf, Spectrum, WavelengthPdf,
                      linear_rgb_rec, sensor_response, spectrum_from_mitsuba_params)
from .spectral_bsdf import SpectralBSDF, from_mitsuba_spectral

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
    """

    bsdfs: list
    emitter_spectra: list
    wavelength_pdf: WavelengthPdf
    dispersive: bool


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


def spectral_view(scene) -> SpectralView:
    """Build (once, cached on the scene) the spectral data of ``scene``.

    Loads ``scene.path`` with ``scene.params`` in Mitsuba's ``scalar_spectral`` variant and reads
    every BSDF and emitter spectrum from ``mi.traverse``, in the same order as
    :func:`transport.scene.load_scene` builds its lists.

    Raises
    ------
    UnsupportedPluginError
        For media (not yet supported in spectral mode) and unsupported BSDFs/emitter spectra.
    """
    cached = scene.__dict__.get("_spectral_view")
    if cached is not None:
        return cached
    import mitsuba as mi
    from .scene import _mitsuba_lock

    where = str(scene.path)
    if scene.media:
        raise UnsupportedPluginError("homogeneous", where, "media are not supported by the spectral path tracer yet")
    kwargs = {k: str(v) for k, v in scene.params.items()}
    with _mitsuba_lock:
        mi.set_variant("scalar_spectral")
        try:
            ms = mi.load_file(str(scene.path), optimize=False, **kwargs)
        except Exception as exc:
            raise SceneError(f"cannot load scene {scene.path} in scalar_spectral: "
                             f"{str(exc).strip().splitlines()[0]}") from None
        bsdfs: list[SpectralBSDF] = []
        seen: dict[str, int] = {}
        area_spectra: list[Spectrum] = []
        for si, mshape in enumerate(ms.shapes()):
            mb = mshape.bsdf()
            key = mb.id() or f"__shape_{si}"
            if key not in seen:
                seen[key] = len(bsdfs)
                bsdfs.append(from_mitsuba_spectral(mb, where=f"{where} (shape {mshape.id()!r})",
                                                   cauchy_b=_cauchy_b(scene, mb.id())))
            if mshape.emitter() is not None:
                area_spectra.append(_emitter_spectrum(mi, mshape.emitter(), "radiance", where))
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
    view = SpectralView(bsdfs=bsdfs, emitter_spectra=spectra, wavelength_pdf=pdf,
                        dispersive=any(b.dispersive for b in bsdfs))
    scene.__dict__["_spectral_view"] = view
    return view


def _emitter_spectrum(mi, emitter, name: str, where: str) -> Spectrum:
    params = dict(mi.traverse(emitter))
    if f"{name}.value" in params and np.size(params[f"{name}.value"]) == 1 and f"{name}.d65.values" not in params:
        # A plain float that is not D65-scaled (e.g. point intensity given as a spectrum value).
        pass
    try:
        return spectrum_from_mitsuba_params(params, name)
    except ValueError as exc:
        raise UnsupportedPluginError(emitter.class_name(), where, str(exc)) from None


@contextmanager
def _tolerant_emitter_loading():
    """Let :func:`transport.scene.load_scene` accept emitters with explicit spectra.

    Its RGB loader only accepts constant ``radiance.value`` emitters; an ``irregular``/``regular``
    spectrum is equally a constant radiance, which Mitsuba's RGB variant evaluates to RGB itself.
    (Workaround until ``transport/scene.py`` accepts them; see the spectral report.)
    """
    from . import scene as scene_mod

    original = scene_mod._emitter_radiance

    def tolerant(mi, emitter, where):
        params = mi.traverse(emitter)
        keys = [k for k in params.keys() if k != "sampling_weight"]
        if keys and all(re.match(r"(radiance|intensity)\.(wavelengths|values|range)$", k) for k in keys):
            si = mi.SurfaceInteraction3f()
            si.wi = mi.Vector3f(0, 0, 1)
            return np.array(emitter.eval(si), dtype=np.float64)[:3]
        return original(mi, emitter, where)

    scene_mod._emitter_radiance = tolerant
    try:
        yield
    finally:
        scene_mod._emitter_radiance = original


def load_spectral_scene(path, *, params: dict | None = None):
    """:func:`transport.scene.load_scene` that also accepts emitters with explicit spectra, plus
    the spectral view (built eagerly)."""
    from .scene import load_scene

    with _tolerant_emitter_loading():
        scene = load_scene(path, params=params)
    spectral_view(scene)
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
    weighting : {"smis", "hero"}
        The spectral weight W_i (module docstring).
    """

    count: int = 4
    draw: str = "stratified"
    pdf: str = "scene"
    weighting: str = "smis"

    def __post_init__(self):
        if int(self.count) < 1:
            raise ValueError(f"wavelength count must be >= 1, got {self.count}")
        for name, valid in (("draw", ("stratified", "iid", "hero")), ("pdf", ("scene", "uniform", "mitsuba")),
                            ("weighting", ("smis", "hero"))):
            if getattr(self, name) not in valid:
                raise ValueError(f"unknown wavelength {name} {getattr(self, name)!r}; valid: {list(valid)}")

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


def _spectral_weight(weighting: str, plam: np.ndarray, r: np.ndarray | None) -> np.ndarray:
    """``W_i`` (n, C): SMIS ``1/(p(λ_i) Σ_j r_j)`` or hero ``1/Σ_j p(λ_j) r_j``."""
    C = plam.shape[1]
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


def _emission(view, emitter_ids, lam):
    """``L_e(λ)`` (m, C) of emitters ``emitter_ids`` (m,) at wavelengths ``lam`` (m, C)."""
    Le = np.zeros(lam.shape)
    for e, lanes in _group(emitter_ids):
        if e >= 0:
            Le[lanes] = view.emitter_spectra[e].eval(lam[lanes])
    return Le


def trace_spectral(scene, view: SpectralView, o, d, lam, plam, rng: np.random.Generator, *,
                   weighting: str = "smis", tmax=None, stats: SpectralPathStats | None = None) -> np.ndarray:
    """Trace camera rays ``(o, d)`` carrying wavelengths ``lam`` and return linear sRGB (n, 3).

    Mitsuba ``path`` semantics (``max_depth``, ``rr_depth``, ``hide_emitters``, power-heuristic MIS
    between NEE and BSDF sampling computed under the driving wavelength, NEE only on BSDFs with a
    smooth lobe); the spectral weighting is described in the module docstring.

    Parameters
    ----------
    lam, plam : ndarray (n, C)
        Wavelengths (nm) and their technique densities p(λ_j); lane 0 drives the path.
    weighting : {"smis", "hero"}
    """
    integ = scene.integrator
    max_depth = integ.max_depth if integ.max_depth >= 0 else np.iinfo(np.int32).max
    rr_depth, hide_emitters = integ.rr_depth, integ.hide_emitters
    stats = stats if stats is not None else SpectralPathStats()
    n, C = lam.shape
    S = np.zeros((n, C))                            # Σ over events of β_i L_e,i W_i (MIS included)
    lane = np.arange(n)
    beta = np.ones((n, C))                          # F(x̄, λ_i) / p(x̄ | λ_0)
    track_r = view.dispersive and C > 1
    r = np.ones((n, C)) if track_r else None        # p(x̄ | λ_j) / p(x̄ | λ_0)
    W = _spectral_weight(weighting, plam, r)        # spectral weights W_i at the current prefix
    eta = np.ones(n)
    lam_l, plam_l = lam, plam
    p_prev = np.zeros((n, 3))
    pdf_prev = np.ones(n)
    delta_prev = np.ones(n, bool)
    es = scene.emitter_set
    bsdfs = view.bsdfs
    smooth_of = np.array([b.has_smooth for b in bsdfs], bool)
    null_of = np.array([b.is_null for b in bsdfs], bool)
    depth = 0
    ray_tmax = tmax
    o = np.asarray(o, np.float64)
    d = np.asarray(d, np.float64)
    while len(lane):
        hit = scene.tracer.intersect(o, d, ray_tmax)
        stats.rays += len(lane)
        ray_tmax = None
        si = scene.surface_interaction(hit, o, d)

        # ----- Emission at the hit (MIS against the previous vertex's NEE) -----
        if not (hide_emitters and depth == 0):
            on_em = si.valid & (si.emitter >= 0)
            if on_em.any():
                k = np.flatnonzero(on_em)
                front = dot(-d[k], si.ns[k]) > 0
                Le = _emission(view, np.where(front, si.emitter[k], -1), lam_l[k])
                pdf_em = np.where(delta_prev[k], 0.0, es.pdf_area(si.prim[k], p_prev[k], si.p[k], si.ng[k]))
                w = power_heuristic(pdf_prev[k], pdf_em)
                S[lane[k]] += beta[k] * Le * W[k] * w[:, None]
            if es.environment >= 0:
                k = np.flatnonzero(~si.valid)
                if len(k):
                    Le = _emission(view, np.full(len(k), es.environment), lam_l[k])
                    pdf_em = np.where(delta_prev[k], 0.0, es.pdf_environment(len(k)))
                    w = power_heuristic(pdf_prev[k], pdf_em)
                    S[lane[k]] += beta[k] * Le * W[k] * w[:, None]

        alive = si.valid & (depth + 1 < max_depth)
        if not alive.any():
            break
        k = np.flatnonzero(alive)
        lane, beta, eta, W, lam_l, plam_l = lane[k], beta[k], eta[k], W[k], lam_l[k], plam_l[k]
        if track_r:
            r = r[k]
        p, ng, ns, bids = si.p[k], si.ng[k], si.ns[k], si.bsdf[k]
        wi_w = -d[k]
        m = len(k)
        u = rng.random((m, 7))
        s_f, t_f = build_frame(ns)
        wi = to_local(wi_w, s_f, t_f, ns)

        # ----- Emitter sampling (NEE) on smooth BSDFs -----
        nee = np.flatnonzero(smooth_of[bids])
        if len(nee) and len(es):
            ds = es.sample(p[nee], u[nee, 0], u[nee, 1:3])
            wo_l = to_local(ds.wi, s_f[nee], t_f[nee], ns[nee])
            f = np.zeros((len(nee), C))
            pdf_b = np.zeros(len(nee))
            for b, g in _group(bids[nee]):
                f[g] = bsdfs[b].eval(wi[nee][g], wo_l[g], lam_l[nee][g])
                pdf_b[g] = bsdfs[b].pdf(wi[nee][g], wo_l[g], lam_l[nee][g][:, :1])[:, 0]
            sel = es.select_pmf[np.maximum(ds.emitter, 0)]
            geo = np.where(ds.delta, 1.0 / np.maximum(sel * ds.dist ** 2, 1e-300),
                           np.divide(1.0, ds.pdf, out=np.zeros(len(nee)), where=ds.pdf > 0))
            w_mis = np.where(ds.delta, 1.0, power_heuristic(ds.pdf, pdf_b))
            Le = _emission(view, ds.emitter, lam_l[nee])
            contrib = beta[nee] * f * Le * W[nee] * (geo * w_mis)[:, None]
            live = np.flatnonzero(np.any(contrib != 0, axis=1))
            if len(live):
                pl, ngl, wil, dl = p[nee][live], ng[nee][live], ds.wi[live], ds.dist[live]
                occl = np.zeros(len(live), bool)
                fin = np.isfinite(dl)
                if fin.any():
                    q, nq = ds.q[live][fin], ds.nq[live][fin]
                    has_n = np.any(nq != 0, axis=1)
                    q = np.where(has_n[:, None], spawn_offset(q, np.where(has_n[:, None], nq, 1.0), -wil[fin]), q)
                    occl[fin] = scene.tracer.occluded_between(pl[fin], ngl[fin], q, None)
                if (~fin).any():
                    o_inf = spawn_offset(pl[~fin], ngl[~fin], wil[~fin])
                    occl[~fin] = scene.tracer.occluded(o_inf, wil[~fin], np.inf)
                stats.rays += len(live)
                contrib[live[occl]] = 0.0
                S[lane[nee][live]] += contrib[live]

        # ----- BSDF sampling under the driving wavelength -----
        wo_w = np.zeros((m, 3))
        f_s = np.zeros((m, C))
        pdf_s = np.zeros((m, C))
        delta = np.zeros(m, bool)
        valid = np.zeros(m, bool)
        bs_eta = np.ones(m)
        for b, g in _group(bids):
            bs = bsdfs[b].sample(wi[g], u[g, 3], u[g, 4:6], lam_l[g])
            wo_w[g] = to_world(bs.wo, s_f[g], t_f[g], ns[g])
            f_s[g], pdf_s[g], delta[g], valid[g], bs_eta[g] = bs.f, bs.pdf, bs.delta, bs.valid, bs.eta
        pdf0 = pdf_s[:, 0]
        safe0 = np.where(pdf0 > 0, pdf0, 1.0)
        beta = beta * np.where(valid[:, None], f_s / safe0[:, None], 0.0)
        if track_r:
            r = r * np.where(valid[:, None], pdf_s / safe0[:, None], 0.0)
            W = _spectral_weight(weighting, plam_l, r)
        eta = eta * bs_eta
        is_null = null_of[bids]
        depth += 1
        # A null boundary is not a scattering vertex (Mitsuba's null BSDF): do not count it.
        if is_null.any():
            raise UnsupportedPluginError("null", str(scene.path), "null boundaries need media support")

        # ----- Russian roulette (Mitsuba: after depth += 1, active when depth >= rr_depth) -----
        beta_max = beta.max(axis=1)
        if depth >= rr_depth:
            q = np.minimum(beta_max * eta * eta, 0.95)
            survive = u[:, 6] < q
            beta = np.where(survive[:, None], beta / np.where(q > 0, q, 1.0)[:, None], 0.0)
        else:
            survive = np.ones(m, bool)
        keep = valid & survive & (beta_max > 0)
        bad = ~np.isfinite(beta).all(axis=1)
        if bad.any():
            stats.invalid += int(bad.sum())
            keep &= ~bad
        k2 = np.flatnonzero(keep)
        lane, beta, eta, W, lam_l, plam_l = lane[k2], beta[k2], eta[k2], W[k2], lam_l[k2], plam_l[k2]
        if track_r:
            r = r[k2]
        d = wo_w[k2]
        o = spawn_offset(p[k2], ng[k2], d)
        p_prev, pdf_prev, delta_prev = p[k2], pdf0[k2], delta[k2]

    # ----- Film: rgb = Y_norm · Σ_i rgbbar(λ_i) S_i  (the 1/C and 1/p(λ_i) are inside W) -----
    bad = ~np.isfinite(S).all(axis=1)
    if bad.any():
        stats.invalid += int(bad.sum())
        S[bad] = 0.0
    return CIE_Y_NORMALIZATION * np.einsum("nc,nck->nk", S, linear_rgb_rec(lam))


def _render_block(scene, view, strategy, sampler, items, n_pix, seed_seq):
    rng = np.random.default_rng(seed_seq)
    stats = SpectralPathStats()
    pixels = items % n_pix
    o, d, tmax = camera_rays(scene, pixels, rng)
    lam, plam = strategy.sample(sampler, rng, len(pixels))
    rgb = trace_spectral(scene, view, o, d, lam, plam, rng, weighting=strategy.weighting, tmax=tmax, stats=stats)
    return pixels, rgb, stats


def render_spectral_pass(scene, strategy: WavelengthStrategy, seed_seq: np.random.SeedSequence,
                         spp: int = 1):
    """One pass of spectral path tracing: ``spp`` paths per pixel; returns ``(image (H,W,3), stats)``.

    Paths are cut into fixed blocks (fewer paths per block when C is large, to bound memory), each
    with its own stream from ``seed_seq.spawn``, so the image does not depend on thread scheduling.
    """
    view = spectral_view(scene)
    sampler = strategy.sampler(view)
    W, H = scene.camera.width, scene.camera.height
    n_pix = W * H
    n_items = n_pix * spp
    block = max(256, min(BLOCK_PIXELS, (BLOCK_PIXELS * 4) // int(strategy.count)))
    starts = list(range(0, n_items, block))
    children = seed_seq.spawn(len(starts))
    scene.tracer
    scene.emitter_set
    futs = [block_pool().submit(_render_block, scene, view, strategy, sampler,
                                np.arange(a, min(a + block, n_items)), n_pix, ss)
            for a, ss in zip(starts, children)]
    img = np.zeros((3, n_pix))
    stats = SpectralPathStats()
    for f in futs:
        pixels, rgb, st = f.result()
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
    weighting : {"smis", "hero"}, default "smis"
    samples_per_pass : int, default 1

    See :class:`WavelengthStrategy` and the module docstring. Subclasses in ``baselines.spectral``
    and ``estimators.spectral`` fix these to the paper's methods.
    """

    name = "spectral_pt"
    version = "1"
    default_strategy = WavelengthStrategy()

    def __init__(self, *, wavelengths: int | None = None, draw: str | None = None, pdf: str | None = None,
                 weighting: str | None = None, samples_per_pass: int = 1, **options):
        super().__init__(samples_per_pass=samples_per_pass, **options)
        ds = self.default_strategy
        self.strategy = WavelengthStrategy(
            count=ds.count if wavelengths is None else int(wavelengths),
            draw=ds.draw if draw is None else draw,
            pdf=ds.pdf if pdf is None else pdf,
            weighting=ds.weighting if weighting is None else weighting)

    def prepare(self, scene, seed, timer):
        return spectral_view(scene)

    def render_pass(self, scene, state, pass_index, samples, rng_seed, timer, counters):
        with timer("trace"):
            img, stats = render_spectral_pass(scene, self.strategy, rng_seed, spp=samples)
        counters["rays"] += stats.rays
        counters["invalid_samples"] += stats.invalid
        return img
