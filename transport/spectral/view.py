"""The spectral side of a scene: BSDF, emitter and medium spectra and the scene wavelength pdf.

The same XML that the RGB core loads is loaded again in Mitsuba's ``scalar_spectral`` variant, and
every spectrum is read from ``mi.traverse`` in the order :func:`transport.scene.load_scene` builds
its lists, so the spectral and RGB cores see one scene.
"""
from __future__ import annotations

import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..emitters import (AreaEmitter, DirectionalEmitter, EnvmapEmitter, PointEmitter, SpotEmitter, envmap_bilinear,
                        envmap_uv)
from ..errors import SceneError, UnsupportedPluginError
from ..spectra import (LAMBDA_MAX, LAMBDA_MIN, IrregularSpectrum, ScaledSpectrum, Spectrum, WavelengthPdf,
                       _d65_spectrum, sensor_response, spectrum_from_mitsuba_params, srgb_model_eval)
from .bsdf import SpectralBSDF, from_mitsuba_spectral
from .media import SpectralMedium
from .media import from_mitsuba_spectral as medium_from_mitsuba_spectral

__all__ = ["SpectralView", "SpectralEnvmap", "spectral_view", "load_spectral_scene", "tracks_pdf_ratios"]

@dataclass
class SpectralEnvmap:
    """The spectral texels of Mitsuba's ``envmap`` in spectral variants (``src/emitters/envmap.cpp``):
    per texel the Jakob–Hanika coefficients of ``rgb / (2·max(rgb))`` and the scale ``2·max(rgb)``,
    as Mitsuba stores them (its ``data`` tensor, halo columns dropped). The radiance from a direction
    is ``scale · D65(λ) · s(λ) · f`` with ``s`` the bilinear mix of the four neighbouring texels'
    *evaluated* spectra and ``f`` the bilinear mix of their scales (two separate mixes, as Mitsuba);
    ``scale · D65`` is the emitter's entry of :attr:`SpectralView.emitter_spectra`, the rest is
    :meth:`texture`. The lat-long mapping is the RGB emitter's (:func:`transport.emitters.envmap_uv`)."""

    coeffs: np.ndarray          # (H, W, 3)
    texel_scale: np.ndarray     # (H, W)

    def texture(self, e: EnvmapEmitter, d: np.ndarray, lam: np.ndarray) -> np.ndarray:
        """``s(λ)·f`` (n, C) of world directions ``d`` (n, 3) at wavelengths ``lam`` (n, C)."""
        _loc, u, v = envmap_uv(e, d)
        xa, xb, ya, fx, fy = envmap_bilinear(*self.texel_scale.shape, u, v)
        s = np.zeros(lam.shape)
        f = np.zeros(len(d))
        for yy, wy in ((ya, 1.0 - fy), (ya + 1, fy)):
            for xx, wx in ((xa, 1.0 - fx), (xb, fx)):
                w = wx * wy
                s += w[:, None] * srgb_model_eval(self.coeffs[yy, xx], lam)
                f += w * self.texel_scale[yy, xx]
        return s * f[:, None]

    def mean_spectrum(self, e: EnvmapEmitter) -> Spectrum:
        """The map's radiance averaged over the sphere (texel rows weighted by sin θ), for p(λ)."""
        H, W = self.texel_scale.shape
        lam = np.linspace(LAMBDA_MIN, LAMBDA_MAX, 471)
        w = np.sin(np.arange(H) / max(H - 1, 1) * np.pi)[:, None] * self.texel_scale
        s = srgb_model_eval(self.coeffs.reshape(-1, 3), lam[None, :])
        mean = (w.reshape(-1, 1) * s).sum(0) / max(w.sum() if w.sum() > 0 else 1.0, 1e-300)
        return IrregularSpectrum(lam, mean * e.scale * _d65_spectrum().eval(lam))


@dataclass
class SpectralView:
    """The spectral side of a :class:`transport.scene.Scene` (indices match the scene's lists).

    Attributes
    ----------
    bsdfs : list of SpectralBSDF, aligned with ``scene.bsdfs``.
    emitter_spectra : list of Spectrum, aligned with ``scene.emitters`` (radiance; intensity for
        point and spot lights, without the spot's falloff; irradiance for directional lights;
        ``scale · D65`` for an envmap, whose texels are :attr:`envmap`).
    wavelength_pdf : WavelengthPdf
        p(λ) ∝ (x̄+ȳ+z̄) × mixture of the light spectra (paper §5.2; an envmap's is its mean over
        the sphere), mixture weights ∝ each light's sensor-weighted power: π·area·∫S·L for area
        lights, 4π·∫S·I for point lights, 2π(1 − cos cutoff)·∫S·I for spot lights (the solid angle
        it lights), π r²·∫S·E for directional lights (r: the scene's bounding-sphere radius, the
        power crossing the scene), ∫S·L for constant and envmap skies; 1 % uniform share.
    dispersive : bool
        Some BSDF's pdfs depend on the wavelength (``r_j`` must be tracked).
    media : list of SpectralMedium, aligned with ``scene.media`` (matched by Mitsuba id).
    chromatic_media : bool
        Some medium's σt varies with the wavelength (distance pdfs differ: ``r_j`` is tracked).
    light_shapes : list of Spectrum, aligned with ``scene.emitters``: each light's component of the
        p(λ) mixture (its emitted spectrum; an envmap's mean over the sphere).
    """

    bsdfs: list
    emitter_spectra: list
    wavelength_pdf: WavelengthPdf
    dispersive: bool
    media: list = field(default_factory=list)
    chromatic_media: bool = False
    envmap: SpectralEnvmap | None = None
    light_shapes: list = field(default_factory=list)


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
    from ..scene import _mitsuba_lock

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
            if mshape.class_name() == "Instance":
                raise UnsupportedPluginError("instance", where, f"shape {mshape.id()!r}: the spectral core does not "
                                                                "expand instances of shapegroups; render the scene "
                                                                "with an RGB method (e.g. 'pt'), or copy the shapes")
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
        envmap = None
        for me in ms.emitters():
            cls = me.class_name()
            if cls == "AreaLight":
                continue
            if cls in ("PointLight", "SpotLight"):
                others.append(_emitter_spectrum(mi, me, "intensity", where))
            elif cls == "DirectionalEmitter":
                others.append(_emitter_spectrum(mi, me, "irradiance", where))
            elif cls == "ConstantBackgroundEmitter":
                others.append(_emitter_spectrum(mi, me, "radiance", where))
            elif cls == "EnvironmentMapEmitter":
                envmap, sp = _envmap_spectral(mi, me, where)
                others.append(sp)
            else:
                label = f"emitter {me.id()!r}" if me.id() else "emitter without an id"
                raise UnsupportedPluginError(cls, where, f"{label}: spectral emitters supported: area, point, spot, "
                                                         "directional, constant, envmap (e.g. <emitter "
                                                         "type=\"constant\"> for a uniform sky)")
    if len(bsdfs) != len(scene.bsdfs):
        raise SceneError(f"{where}: spectral and RGB loads disagree on the BSDF list "
                         f"({len(bsdfs)} vs {len(scene.bsdfs)})")
    spectra, ai, oi = [], iter(area_spectra), iter(others)
    pdf_spectra, weights = [], []
    for e in scene.emitters:
        s = next(ai) if isinstance(e, AreaEmitter) else next(oi)
        spectra.append(s)
        if isinstance(e, EnvmapEmitter):
            s = envmap.mean_spectrum(e)
        pdf_spectra.append(s)
        weights.append(max(s.integral(sensor_response) * _power_factor(scene, e), 0.0))
    w = np.asarray(weights) if weights and sum(weights) > 0 else None
    pdf = WavelengthPdf.from_spectra(pdf_spectra, w, uniform_share=0.01)
    media = []
    for hm in scene.media:
        if hm.id not in media_by_id:
            raise SceneError(f"{where}: medium {hm.id!r} not found in the spectral load "
                             f"(media need an id in spectral mode; found {sorted(media_by_id)})")
        media.append(media_by_id[hm.id])
    grid = np.linspace(360.0, 830.0, 95)
    chromatic = any(np.ptp(md.sigma_t.eval(grid)) > 0 for md in media)
    view = SpectralView(bsdfs=bsdfs, emitter_spectra=spectra, wavelength_pdf=pdf, light_shapes=pdf_spectra,
                        dispersive=any(b.dispersive for b in bsdfs), media=media, chromatic_media=chromatic,
                        envmap=envmap)
    scene.__dict__["_spectral_view"] = view
    return view


def _power_factor(scene, e) -> float:
    """What turns a light's sensor-weighted spectrum integral into its power weight of p(λ)."""
    if isinstance(e, AreaEmitter):
        return e.area * np.pi
    if isinstance(e, PointEmitter):
        return 4.0 * np.pi
    if isinstance(e, SpotEmitter):
        return 2.0 * np.pi * (1.0 - e.cos_cutoff)
    if isinstance(e, DirectionalEmitter):
        V = np.asarray(scene.vertices64).reshape(-1, 3)
        r = 0.5 * float(np.linalg.norm(np.ptp(V, axis=0))) if len(V) else 1.0
        return np.pi * max(r, 1e-6) ** 2
    return 1.0


def _envmap_spectral(mi, emitter, where: str):
    """``(SpectralEnvmap, scale · D65)`` of a spectral-variant ``envmap`` from its traversed
    ``data`` (H, W + 2, 4): coefficients and per-texel scale, the two halo columns dropped."""
    params = dict(mi.traverse(emitter))
    data = np.array(params["data"], np.float64)
    if data.ndim != 3 or data.shape[2] != 4:
        label = f"emitter {emitter.id()!r}" if emitter.id() else "emitter without an id"
        raise UnsupportedPluginError("envmap", where, f"{label}: spectral texel data of shape {data.shape}, "
                                                      "expected (H, W + 2, 4); render it with 'pt'")
    data = data[:, 1:-1]
    env = SpectralEnvmap(coeffs=np.ascontiguousarray(data[..., :3]), texel_scale=np.ascontiguousarray(data[..., 3]))
    return env, ScaledSpectrum(_d65_spectrum(), float(params["scale"]))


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
    from ..scene import load_scene

    scene = load_scene(path, params=params)
    spectral_view(scene, source=source)
    return scene


def tracks_pdf_ratios(view: SpectralView) -> bool:
    """Some path pdf depends on the wavelength (dispersion or chromatic media): ``r_j`` is tracked."""
    return bool(view.dispersive or view.chromatic_media)

