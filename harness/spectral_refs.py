"""Mitsuba references for dispersive scenes: a Python ``dispersive`` BSDF for the spectral variants.

Mitsuba 3.9.1 has no wavelength-dependent index of refraction, so the reference registers a
Python BSDF, :class:`DispersiveDielectric`, with Cauchy's ``η(λ) = A + B/λ_µm²``, ``A = int_ior/ext_ior``. It is a stateless, per-event unbiased
estimator: pick a lane k uniformly, reflect or refract with lane k's Fresnel term, weight
reflection ``R_i / mean_j R_j`` and refraction towards lane k's direction
``[η_i = η_k]·(1−R_i)·η_ti,i² / ((1/N) Σ_{j: η_j = η_k} (1−R_j))``. At ``B = 0`` it equals the stock
``dielectric`` (tested in ``tests/test_spectral.py``).

The scenes written by ``scenes/make_spectral.py`` declare their glass as
``<bsdf type="$glass_type" id="glass">`` and the dispersion as the parameter ``cauchy_b__glass``;
:func:`render_dispersive_reference` registers the plugin with that B and renders the scene with
``glass_type = "dispersive"`` through :func:`harness.references.render_reference` (cached like
every reference). A manifest entry chooses it with ``reference = { plugin = "dispersive" }``
(the spectral application's reference plugin, ``harness/apps/spectral.py``).
"""
from __future__ import annotations

import xml.etree.ElementTree as ET
from pathlib import Path

from .references import DEFAULT_CACHE_DIR, Reference, mitsuba_variant, render_reference

__all__ = ["PLUGIN_VERSION", "register_dispersive", "render_dispersive_reference", "scene_cauchy_b",
           "is_dispersive_scene", "get_reference"]

#: Bump when the plugin's output changes; it is part of the reference cache key.
PLUGIN_VERSION = "1"


def _make_plugin_class(mi, dr, B: float):
    N = mi.MI_WAVELENGTH_SAMPLES

    class DispersiveDielectric(mi.BSDF):
        """Smooth dielectric with Cauchy dispersion, ``η(λ) = A + B/λ_µm²``."""

        def __init__(self, props):
            mi.BSDF.__init__(self, props)
            int_ior = props.get("int_ior", 1.5)
            ext_ior = props.get("ext_ior", 1.0)
            self.A = float(int_ior) / float(ext_ior)
            self.B = float(props.get("cauchy_b", B))
            refl = mi.BSDFFlags.DeltaReflection | mi.BSDFFlags.FrontSide | mi.BSDFFlags.BackSide
            trans = (mi.BSDFFlags.DeltaTransmission | mi.BSDFFlags.FrontSide | mi.BSDFFlags.BackSide
                     | mi.BSDFFlags.NonSymmetric)
            self.m_components = [refl, trans]
            self.m_flags = refl | trans

        def sample(self, ctx, si, sample1, sample2, active):
            lam = si.wavelengths * 1e-3
            eta = self.A + self.B / (lam * lam)
            cos_i = mi.Frame3f.cos_theta(si.wi)
            fr = [mi.fresnel(cos_i, eta[i]) for i in range(N)]          # (r, cos_t, eta_it, eta_ti)
            k = dr.minimum(mi.UInt32(sample2.x * N), N - 1)

            def pick(j):
                v = fr[0][j]
                for i in range(1, N):
                    v = dr.select(k == i, fr[i][j], v)
                return v

            r_k, cos_t_k, eta_it_k, eta_ti_k = pick(0), pick(1), pick(2), pick(3)
            eta_k = eta[0]
            for i in range(1, N):
                eta_k = dr.select(k == i, eta[i], eta_k)
            sel_r = active & (sample1 <= r_k)
            bs = dr.zeros(mi.BSDFSample3f)
            bs.wo = dr.select(sel_r, mi.reflect(si.wi), mi.refract(si.wi, cos_t_k, eta_ti_k))
            bs.eta = dr.select(sel_r, 1.0, eta_it_k)
            bs.sampled_component = dr.select(sel_r, mi.UInt32(0), mi.UInt32(1))
            bs.sampled_type = dr.select(sel_r, mi.UInt32(+mi.BSDFFlags.DeltaReflection),
                                        mi.UInt32(+mi.BSDFFlags.DeltaTransmission))
            radiance = ctx.mode == mi.TransportMode.Radiance
            R = [fr[i][0] for i in range(N)]
            T = [(1.0 - fr[i][0]) * dr.select(radiance, dr.square(fr[i][3]), 1.0) for i in range(N)]
            same = [eta[i] == eta_k for i in range(N)]
            pdf_r = sum(R) / N
            pdf_t = sum(dr.select(same[i], 1.0 - R[i], 0.0) for i in range(N)) / N
            bs.pdf = dr.select(sel_r, pdf_r, pdf_t)
            w = mi.Spectrum([dr.select(sel_r, R[i] / pdf_r, dr.select(same[i], T[i] / pdf_t, 0.0))
                             for i in range(N)])
            return bs, dr.select(active & (bs.pdf > 0), w, 0.0)

        def eval(self, ctx, si, wo, active):
            return mi.Spectrum(0.0)

        def pdf(self, ctx, si, wo, active):
            return mi.Float(0.0)

        def eval_pdf(self, ctx, si, wo, active):
            return mi.Spectrum(0.0), mi.Float(0.0)

        def traverse(self, callback):
            pass

        def to_string(self):
            return f"DispersiveDielectric[A={self.A}, B={self.B}]"

    return DispersiveDielectric


def register_dispersive(cauchy_b: float = 0.0, *, variant: str | None = None) -> str:
    """Register the ``dispersive`` BSDF (default Cauchy B = ``cauchy_b``) in a spectral variant.

    Returns the variant it was registered in (default: :func:`mitsuba_variant` ``("spectral")``);
    that variant is left active.
    """
    import drjit as dr
    import mitsuba as mi

    variant = variant or mitsuba_variant("spectral")
    if not variant.endswith("spectral"):
        raise ValueError(f"the dispersive BSDF needs a spectral variant, got {variant!r}")
    mi.set_variant(variant)
    cls = _make_plugin_class(mi, dr, float(cauchy_b))
    mi.register_bsdf("dispersive", lambda props: cls(props))
    return variant


def scene_cauchy_b(scene_path, params: dict | None = None, bsdf_id: str = "glass") -> float:
    """The scene's ``cauchy_b__<bsdf_id>``: from ``params``, else the XML's ``<default>``, else 0."""
    key = f"cauchy_b__{bsdf_id}"
    if params and key in params:
        return float(params[key])
    root = ET.parse(scene_path).getroot()
    for e in root.iter("default"):
        if e.get("name") == key:
            return float(e.get("value"))
    return 0.0


def render_dispersive_reference(scene_path, *, spp: int, passes: int = 8, seed: int = 0,
                                params: dict | None = None, integrator: dict | None = None,
                                bsdf_id: str = "glass", cache_dir=DEFAULT_CACHE_DIR,
                                overwrite: bool = False) -> Reference:
    """A spectral Mitsuba reference of a dispersive scene (glass ``$glass_type`` → ``dispersive``).

    Parameters are those of :func:`harness.references.render_reference` (``variant`` is always
    ``"spectral"``). The cache key covers the scene files (the Cauchy B is an XML ``<default>``),
    ``params`` and the integrator; the cache folder is ``cache_dir/dispersive_v<PLUGIN_VERSION>_B<B>``.
    """
    params = dict(params or {})
    B = scene_cauchy_b(scene_path, params, bsdf_id)
    params.pop(f"cauchy_b__{bsdf_id}", None)      # an XML <default>, not a $parameter the XML uses
    register_dispersive(B)
    params["glass_type"] = "dispersive"
    cache = Path(cache_dir) / f"dispersive_v{PLUGIN_VERSION}_B{B:g}"
    return render_reference(Path(scene_path), spp=spp, passes=passes, seed=seed, variant="spectral",
                            integrator=integrator, params=params, cache_dir=cache, overwrite=overwrite)


def is_dispersive_scene(scene_path) -> bool:
    """True for scenes that declare a ``glass_type`` default and a ``cauchy_b__<id>`` dispersion
    (the convention of ``scenes/make_spectral.py``)."""
    root = ET.parse(scene_path).getroot()
    names = {e.get("name") for e in root.iter("default")}
    return "glass_type" in names and any(n and n.startswith("cauchy_b__") for n in names)


def get_reference(entry, profile, params: dict):
    """The spectral application's ``dispersive`` reference plugin (a manifest entry chooses it
    with ``reference = { plugin = "dispersive" }``), with the signature of
    ``harness.runner.Deps.get_reference``: :func:`render_dispersive_reference` at the profile's
    settings, ``(image, variance, meta)``. A scene without Cauchy dispersion is a ``ValueError``."""
    if not is_dispersive_scene(entry.file):
        raise ValueError(f"{entry.file}: the 'dispersive' reference plugin needs a scene with a "
                         f"'glass_type' default and a 'cauchy_b__<id>' dispersion "
                         f"(scenes/make_spectral.py's convention)")
    ref = render_dispersive_reference(entry.file, spp=profile.reference_spp, passes=profile.reference_passes,
                                      seed=0, params=params, integrator=entry.reference.get("integrator"))
    meta = {"spp": int(ref.spp), "passes": int(ref.passes), "variant": ref.variant,
            "mitsuba_variant": ref.mitsuba_variant, "wall_time": float(ref.wall_time),
            "path": str(ref.path), "dispersive_plugin_version": PLUGIN_VERSION}
    return ref.image, ref.variance, meta
