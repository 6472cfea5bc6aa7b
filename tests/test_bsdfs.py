"""BSDFs against Mitsuba 3.9.1 (``scalar_rgb``): eval/pdf parity, sampling parity, chi-square
goodness of fit of ``sample`` against ``pdf``, energy sanity and input validation.

Numbered like Mitsuba's own BSDF tests (``src/bsdfs/tests/test_*.py``).
"""
from __future__ import annotations


import numpy as np
import pytest

from chi2 import chi2_test  # noqa: E402

from transport import bsdfs  # noqa: E402
from transport.bsdfs import (BSDF, BlendBSDF, Conductor, Dielectric, Diffuse, Mask, Null, Plastic,  # noqa: E402
                             RoughConductor, RoughDielectric, RoughPlastic, TwoSided, from_mitsuba)
from transport.errors import UnsupportedPluginError  # noqa: E402
from transport.fresnel import fresnel_conductor, fresnel_dielectric  # noqa: E402

import mitsuba as mi  # noqa: E402  (a hard dependency: missing, these tests fail)

RTOL = 1e-4          # parity tolerance (relative)
FLOOR = 1e-8         # pairs where both values are below this are ignored


@pytest.fixture(scope="module", autouse=True)
def scalar_rgb():
    """Run this module in Mitsuba's ``scalar_rgb`` variant and restore the previous one after."""
    previous = mi.variant()
    mi.set_variant("scalar_rgb")
    yield
    if previous is not None and previous != "scalar_rgb":
        mi.set_variant(previous)


def rgb(*v):
    return {"type": "rgb", "value": list(v)}


# Mitsuba plugin dictionaries covering every plugin and their main parameter sets.
SMOOTH_CONFIGS = {
    "diffuse-default": {"type": "diffuse"},
    "diffuse-rgb": {"type": "diffuse", "reflectance": rgb(0.2, 0.5, 0.8)},
    "roughconductor-default": {"type": "roughconductor"},
    "rc-beckmann-0.05": {"type": "roughconductor", "distribution": "beckmann", "alpha": 0.05},
    "rc-beckmann-0.3": {"type": "roughconductor", "distribution": "beckmann", "alpha": 0.3},
    "rc-beckmann-0.7": {"type": "roughconductor", "distribution": "beckmann", "alpha": 0.7},
    "rc-ggx-0.05": {"type": "roughconductor", "distribution": "ggx", "alpha": 0.05},
    "rc-ggx-0.3-etak": {"type": "roughconductor", "distribution": "ggx", "alpha": 0.3,
                        "eta": rgb(0.2, 0.9, 1.1), "k": rgb(3.9, 2.4, 2.2)},
    "rc-ggx-0.7-Au": {"type": "roughconductor", "distribution": "ggx", "alpha": 0.7, "material": "Au"},
    "rc-ggx-aniso": {"type": "roughconductor", "distribution": "ggx", "alpha_u": 0.05, "alpha_v": 0.3,
                     "specular_reflectance": rgb(0.9, 0.8, 0.7)},
    "rc-beckmann-aniso": {"type": "roughconductor", "distribution": "beckmann", "alpha_u": 0.7, "alpha_v": 0.3},
    "rc-ggx-0.3-novis": {"type": "roughconductor", "distribution": "ggx", "alpha": 0.3, "sample_visible": False},
    "rc-beckmann-aniso-novis": {"type": "roughconductor", "distribution": "beckmann", "alpha_u": 0.3,
                                "alpha_v": 0.05, "sample_visible": False},
    "plastic-default": {"type": "plastic"},
    "plastic-nonlinear": {"type": "plastic", "nonlinear": True, "diffuse_reflectance": rgb(0.2, 0.5, 0.8)},
    "plastic-spec-ior": {"type": "plastic", "int_ior": 1.9, "ext_ior": 1.2,
                         "specular_reflectance": rgb(0.5, 0.6, 0.7)},
    "roughplastic-default": {"type": "roughplastic"},
    "rp-ggx-0.3": {"type": "roughplastic", "distribution": "ggx", "alpha": 0.3,
                   "diffuse_reflectance": rgb(0.2, 0.5, 0.8)},
    "rp-beckmann-0.05-nonlinear": {"type": "roughplastic", "distribution": "beckmann", "alpha": 0.05,
                                   "nonlinear": True, "diffuse_reflectance": rgb(0.7, 0.4, 0.1)},
    "rp-ggx-0.7-novis-ior": {"type": "roughplastic", "distribution": "ggx", "alpha": 0.7,
                             "sample_visible": False, "int_ior": 1.33, "specular_reflectance": 0.6},
    "twosided-diffuse": {"type": "twosided", "bsdf": {"type": "diffuse", "reflectance": rgb(0.3, 0.6, 0.9)}},
    "twosided-pair": {"type": "twosided", "a": {"type": "diffuse"},
                      "b": {"type": "roughconductor", "distribution": "ggx", "alpha": 0.3}},
    "twosided-roughplastic": {"type": "twosided", "bsdf": {"type": "roughplastic", "alpha": 0.3}},
    "roughdielectric-default": {"type": "roughdielectric"},
    "rd-ggx-0.3-tinted": {"type": "roughdielectric", "distribution": "ggx", "alpha": 0.3,
                          "specular_transmittance": rgb(0.5, 0.6, 0.7), "specular_reflectance": 0.9},
    "rd-beckmann-0.5-novis-water": {"type": "roughdielectric", "alpha": 0.5, "sample_visible": False,
                                    "int_ior": "water", "ext_ior": "air"},
    "rd-ggx-0.2-inverted-novis": {"type": "roughdielectric", "distribution": "ggx", "alpha": 0.2, "int_ior": 1.0,
                                  "ext_ior": 1.6, "sample_visible": False},
    "rd-beckmann-0.05": {"type": "roughdielectric", "alpha": 0.05, "int_ior": 1.33},
    "blend-diffuse-rc": {"type": "blendbsdf", "weight": 0.3,
                         "a": {"type": "diffuse", "reflectance": rgb(0.2, 0.5, 0.8)},
                         "b": {"type": "roughconductor", "distribution": "ggx", "alpha": 0.2, "material": "Au"}},
    "blend-twosided-rp": {"type": "twosided", "bsdf": {"type": "blendbsdf", "weight": 0.6,
                                                       "a": {"type": "diffuse"}, "b": {"type": "roughplastic"}}},
    "blend-of-twosided": {"type": "blendbsdf", "weight": 0.5, "a": {"type": "twosided", "bsdf": {"type": "diffuse"}},
                          "b": {"type": "roughconductor", "alpha": 0.3}},
    "blend-weight-0": {"type": "blendbsdf", "weight": 0.0, "a": {"type": "diffuse"},
                       "b": {"type": "roughconductor", "alpha": 0.3}},
    "blend-weight-clipped": {"type": "blendbsdf", "weight": 1.5, "a": {"type": "diffuse"},
                             "b": {"type": "roughplastic", "distribution": "ggx", "alpha": 0.3}},
}
# Mixtures with a delta part: blendbsdf around a delta BSDF, mask (its pass-through is a delta event).
MIXED_CONFIGS = {
    "blend-diffuse-conductor": {"type": "blendbsdf", "weight": 0.6, "a": {"type": "diffuse"},
                                "b": {"type": "conductor", "material": "Cu"}},
    "mask-twosided-diffuse": {"type": "mask", "opacity": 0.3,
                              "bsdf": {"type": "twosided",
                                       "bsdf": {"type": "diffuse", "reflectance": rgb(0.7, 0.5, 0.2)}}},
    "mask-roughdielectric": {"type": "mask", "opacity": 0.7, "bsdf": {"type": "roughdielectric", "alpha": 0.3}},
    "mask-blend": {"type": "mask", "opacity": 0.5, "bsdf": {"type": "blendbsdf", "weight": 0.4,
                                                           "a": {"type": "diffuse"},
                                                           "b": {"type": "dielectric"}}},
    "mask-default-diffuse": {"type": "mask", "bsdf": {"type": "diffuse"}},
    "mask-opacity-0": {"type": "mask", "opacity": 0.0, "bsdf": {"type": "diffuse"}},
    "mask-opacity-clipped": {"type": "mask", "opacity": 1.3, "bsdf": {"type": "roughconductor", "alpha": 0.2}},
}
DELTA_CONFIGS = {
    "conductor-none": {"type": "conductor"},
    "conductor-Au": {"type": "conductor", "material": "Au"},
    "conductor-etak": {"type": "conductor", "eta": rgb(0.5, 1.2, 1.6), "k": 2.5, "specular_reflectance": 0.8},
    "dielectric-default": {"type": "dielectric"},
    "dielectric-water-tinted": {"type": "dielectric", "int_ior": "water", "specular_reflectance": 0.9,
                                "specular_transmittance": rgb(0.5, 0.7, 0.9)},
    "dielectric-inverted": {"type": "dielectric", "int_ior": 1.0, "ext_ior": 1.6},
    "twosided-conductor": {"type": "twosided", "bsdf": {"type": "conductor", "material": "Cu"}},
    "null": {"type": "null"},
    "thindielectric-default": {"type": "thindielectric"},
    "thindielectric-tinted": {"type": "thindielectric", "int_ior": 1.33, "specular_reflectance": 0.8,
                              "specular_transmittance": rgb(0.4, 0.6, 0.9)},
}
ALL_CONFIGS = {**SMOOTH_CONFIGS, **DELTA_CONFIGS, **MIXED_CONFIGS}
TWO_SIDED = ("twosided", "dielectric", "null", "thindielectric", "roughdielectric", "mask")


def load(name):
    d = ALL_CONFIGS[name]
    m = mi.load_dict(d)
    return m, from_mitsuba(m, f"config {name}")


def f32(a):
    """Round to float32 (what Mitsuba sees) and back, so both sides get identical inputs."""
    return np.asarray(a, dtype=np.float32).astype(np.float64)


def random_pairs(rng, n, two_sided, bsdf=None):
    """Direction pairs: 80 % with both above the surface (or on a random common side for two-sided
    BSDFs), 20 % anywhere on the sphere (the black back sides). With ``bsdf``, half of the first
    group has ``wo`` drawn by ``bsdf.sample`` so that narrow lobes are hit too."""
    def sphere(k):
        v = rng.normal(size=(k, 3))
        return v / np.linalg.norm(v, axis=1)[:, None]
    wi, wo = sphere(n), sphere(n)
    k = int(0.8 * n)
    side = rng.choice([-1.0, 1.0], size=k) if two_sided else np.ones(k)
    wi[:k, 2] = np.abs(wi[:k, 2]) * side
    wo[:k, 2] = np.abs(wo[:k, 2]) * side
    if bsdf is not None:
        h = k // 2
        bs = bsdf.sample(wi[:h], rng.random(h), rng.random((h, 2)))
        use = bs.valid & ~bs.delta
        wo[:h][use] = bs.wo[use]
    wi, wo = f32(wi), f32(wo)
    return wi, wo


def mi_si(wi):
    si = mi.SurfaceInteraction3f()
    si.sh_frame = mi.Frame3f(mi.Vector3f(0, 0, 1))
    si.n = mi.Normal3f(0, 0, 1)
    si.wi = mi.Vector3f(*wi)
    return si


def mi_eval_pdf(m, wi, wo):
    ctx = mi.BSDFContext()
    vals, pdfs = np.zeros((len(wi), 3)), np.zeros(len(wi))
    for j in range(len(wi)):
        si = mi_si(wi[j])
        w = mi.Vector3f(*wo[j])
        vals[j] = np.array(m.eval(ctx, si, w))
        pdfs[j] = float(m.pdf(ctx, si, w))
    return vals, pdfs


def assert_rel_close(ours, ref, what):
    ours, ref = np.asarray(ours), np.asarray(ref)
    big = np.maximum(np.abs(ours), np.abs(ref))
    mask = big >= FLOOR
    rel = np.abs(ours - ref)[mask] / big[mask]
    worst = float(rel.max()) if rel.size else 0.0
    assert worst <= RTOL, f"{what}: max relative error {worst:.3g} > {RTOL} ({int((rel > RTOL).sum())} entries)"


# ---- 01: construction ------------------------------------------------------------------------

def test01_create_flags():
    classes = {"diffuse-default": Diffuse, "roughconductor-default": RoughConductor, "plastic-default": Plastic,
               "roughplastic-default": RoughPlastic, "twosided-pair": TwoSided, "conductor-none": Conductor,
               "dielectric-default": Dielectric, "null": Null}
    built = {name: load(name)[1] for name in classes}
    for name, cls in classes.items():
        assert type(built[name]) is cls, name
    flags = {name: (b.has_smooth, b.has_delta) for name, b in built.items()}
    assert flags == {"diffuse-default": (True, False), "roughconductor-default": (True, False),
                     "plastic-default": (True, True), "roughplastic-default": (True, False),
                     "twosided-pair": (True, False), "conductor-none": (False, True),
                     "dielectric-default": (False, True), "null": (False, True)}
    assert built["null"].is_null and not built["diffuse-default"].is_null


def test01_create_new_plugins():
    """roughdielectric, blendbsdf and mask: classes, flags and parameters as Mitsuba reads them."""
    rd = load("rd-ggx-0.3-tinted")[1]
    assert type(rd) is RoughDielectric and (rd.has_smooth, rd.has_delta) == (True, False)
    assert (rd.distr.kind, rd.distr.sample_visible) == ("ggx", True) and rd.distr.alpha_u == pytest.approx(0.3)
    np.testing.assert_allclose(rd.specular_transmittance, [0.5, 0.6, 0.7], rtol=1e-6)
    d = load("roughdielectric-default")[1]
    assert d.eta == pytest.approx(1.5046 / 1.000277, rel=1e-7) and d.distr.kind == "beckmann"
    assert load("rd-beckmann-0.5-novis-water")[1].eta == pytest.approx(1.333 / 1.000277, rel=1e-6)
    bl = load("blend-diffuse-rc")[1]
    assert type(bl) is BlendBSDF and bl.weight == pytest.approx(0.3) and (bl.has_smooth, bl.has_delta) == (True, False)
    assert type(bl.bsdf_0) is Diffuse and type(bl.bsdf_1) is RoughConductor and bl.bsdf_1.material == "Au"
    assert load("blend-diffuse-conductor")[1].has_delta
    assert load("blend-weight-clipped")[1].weight == 1.0                  # clipped to [0, 1] as Mitsuba
    tb = load("blend-twosided-rp")[1]
    assert type(tb) is TwoSided and type(tb.front) is BlendBSDF and tb.back is tb.front
    mk = load("mask-twosided-diffuse")[1]
    assert type(mk) is Mask and mk.opacity == pytest.approx(0.3) and (mk.has_smooth, mk.has_delta) == (True, True)
    assert type(mk.nested) is TwoSided and not mk.is_null
    assert load("mask-default-diffuse")[1].opacity == pytest.approx(0.5)    # Mitsuba's default
    assert load("mask-opacity-clipped")[1].opacity == 1.0


def test01_defaults_match_mitsuba():
    _, rc = load("roughconductor-default")
    assert (rc.distr.kind, rc.distr.sample_visible) == ("beckmann", True)
    assert rc.distr.alpha_u == rc.distr.alpha_v == pytest.approx(0.1, rel=1e-7)
    np.testing.assert_array_equal(rc.eta, 0.0)
    np.testing.assert_array_equal(rc.k, 1.0)
    assert rc.material is None
    _, d = load("dielectric-default")
    assert d.eta == pytest.approx(1.5046 / 1.000277, rel=1e-7)
    _, p = load("plastic-default")
    assert p.eta == pytest.approx(1.49 / 1.000277, rel=1e-7) and not p.nonlinear
    np.testing.assert_allclose(p.diffuse_reflectance, 0.5)
    assert load("plastic-nonlinear")[1].nonlinear
    _, au = load("conductor-Au")
    assert au.material == "Au"
    # Mitsuba's own RGB values for gold (NOTES.md §2), read from the traversed parameters
    np.testing.assert_allclose(au.eta, [0.143036, 0.375307, 1.44205], rtol=1e-5)
    np.testing.assert_allclose(au.k, [3.983, 2.38556, 1.60336], rtol=1e-5)
    assert load("twosided-conductor")[1].front.material == "Cu"
    ts = load("twosided-diffuse")[1]
    assert ts.front is ts.back
    tp = load("twosided-pair")[1]
    assert isinstance(tp.front, Diffuse) and isinstance(tp.back, RoughConductor)
    assert tp.back.distr.kind == "ggx"


# ---- 02: eval and pdf against Mitsuba --------------------------------------------------------

@pytest.mark.parametrize("name", list(ALL_CONFIGS))
def test02_eval_pdf_parity(name):
    m, ours = load(name)
    rng = np.random.default_rng(sum(map(ord, name)))
    wi, wo = random_pairs(rng, 250, ALL_CONFIGS[name]["type"] in TWO_SIDED, ours)
    ref_v, ref_p = mi_eval_pdf(m, wi, wo)
    v, p = ours.eval(wi, wo), ours.pdf(wi, wo)
    assert v.shape == (250, 3) and p.shape == (250,)
    assert v.dtype == np.float64 and p.dtype == np.float64
    assert_rel_close(v, ref_v, f"{name} eval")
    assert_rel_close(p, ref_p, f"{name} pdf")
    if name in SMOOTH_CONFIGS:
        assert np.count_nonzero(ref_p > FLOOR) >= 100, "too few informative pairs"


def test02_one_sided_black_from_back():
    rng = np.random.default_rng(7)
    wi, wo = random_pairs(rng, 200, False)
    for name in ("diffuse-rgb", "rc-ggx-0.3-etak", "plastic-nonlinear", "rp-ggx-0.3"):
        _, b = load(name)
        for a, c in ((-1, 1), (1, -1), (-1, -1)):
            v = b.eval(wi * [1, 1, a], wo * [1, 1, c])
            p = b.pdf(wi * [1, 1, a], wo * [1, 1, c])
            upper = (wi[:, 2] > 0) & (wo[:, 2] > 0)
            assert np.all(v[upper] == 0) and np.all(p[upper] == 0), (name, a, c)


def test02_twosided_back_side_mirrors_front():
    rng = np.random.default_rng(8)
    wi, wo = random_pairs(rng, 200, False)
    ts = load("twosided-roughplastic")[1]
    front = wi[:, 2] > 0
    wi, wo = wi[front], wo[front]
    np.testing.assert_array_equal(ts.eval(wi * [1, 1, -1], wo * [1, 1, -1]), ts.front.eval(wi, wo))
    np.testing.assert_array_equal(ts.pdf(wi * [1, 1, -1], wo * [1, 1, -1]), ts.front.pdf(wi, wo))
    assert np.all(ts.eval(wi * [1, 1, -1], wo)[(wi[:, 2] > 0) & (wo[:, 2] > 0)] == 0)


def mitsuba_rough_plastic_tables(d, mu):
    """Mitsuba's own ``t(μ)`` and ``R_int``, recovered from ``eval`` of a ``roughplastic`` with no
    specular lobe: ``E(μi, μo) = K μo t(μi) t(μo)`` with ``K = R_d/((1 − R_int) π η²)`` (linear) or
    ``R_d/((1 − R_d R_int) π η²)`` (nonlinear); the ratio of the two gives ``R_int``."""
    plugins = {nl: mi.load_dict({**d, "specular_reflectance": 0.0, "diffuse_reflectance": 0.5, "nonlinear": nl})
               for nl in (False, True)}

    def E(mu_i, mu_o, nonlinear):
        m = plugins[nonlinear]
        wi = [np.sqrt(1 - mu_i ** 2), 0.0, mu_i]
        wo = [-np.sqrt(1 - mu_o ** 2), 0.0, mu_o]
        return mi_eval_pdf(m, np.array([wi]), np.array([wo]))[0][0, 0]
    eta = float(mi.traverse(mi.load_dict(d))["eta"])
    ratio = E(1.0, 1.0, False) / E(1.0, 1.0, True)           # (1 − R_d R_int)/(1 − R_int)
    r_int = (ratio - 1.0) / (ratio - 0.5)
    K = 0.5 / ((1.0 - r_int) * np.pi * eta ** 2)
    t1 = np.sqrt(E(1.0, 1.0, False) / K)
    t = np.array([E(x, 1.0, False) / (K * t1) for x in mu])
    return t, r_int


@pytest.mark.parametrize("d", [{"type": "roughplastic"},
                               {"type": "roughplastic", "distribution": "ggx", "alpha": 0.3},
                               {"type": "roughplastic", "distribution": "ggx", "alpha": 0.7, "int_ior": 1.33},
                               {"type": "roughplastic", "distribution": "beckmann", "alpha": 0.5,
                                "int_ior": 1.0, "ext_ior": 1.4}])
def test02_roughplastic_tables_match_mitsuba(d):
    """t(μ) at every table node (μ_0 = 1e-3 instead of 0) and R_int equal Mitsuba's to 1e-4."""
    ours = from_mitsuba(mi.load_dict(d))
    mu = np.maximum(np.linspace(0.0, 1.0, bsdfs.ROUGH_TRANSMITTANCE_RES), 1e-3)
    t_ref, r_int_ref = mitsuba_rough_plastic_tables(d, mu)
    assert ours.internal_reflectance == pytest.approx(r_int_ref, rel=1e-4)
    t = ours._t(f32(mu))
    # Relative 1e-4 where t ≥ 1e-3·max t; below (near total internal reflection when η < 1) Mitsuba's
    # float32 quadrature leaves ~1e-8 absolute noise, so those entries are compared to 1e-7·max t.
    scale = t_ref.max()
    big = t_ref >= 1e-3 * scale
    assert_rel_close(t[big], t_ref[big], "t(mu)")
    np.testing.assert_allclose(t[~big], t_ref[~big], rtol=0, atol=1e-7 * scale)


# ---- 03: sample() ----------------------------------------------------------------------------

def sample_inputs(rng, n, two_sided):
    wi = rng.normal(size=(n, 3))
    wi /= np.linalg.norm(wi, axis=1)[:, None]
    k = int(0.9 * n)
    wi[:k, 2] = np.abs(wi[:k, 2]) * (rng.choice([-1.0, 1.0], size=k) if two_sided else 1.0)
    return f32(wi), f32(rng.random(n)), f32(rng.random((n, 2)))


@pytest.mark.parametrize("name", list(SMOOTH_CONFIGS))
def test03_sample_weight_is_eval_over_pdf(name):
    _, b = load(name)
    rng = np.random.default_rng(sum(map(ord, name)) + 1)
    wi, u1, u2 = sample_inputs(rng, 4000, SMOOTH_CONFIGS[name]["type"] in TWO_SIDED)
    bs = b.sample(wi, u1, u2)
    for f, shape in (("wo", (4000, 3)), ("weight", (4000, 3)), ("pdf", (4000,)), ("eta", (4000,)),
                     ("delta", (4000,)), ("valid", (4000,))):
        assert getattr(bs, f).shape == shape, f
    assert np.all(np.isfinite(bs.weight)) and np.all(np.isfinite(bs.pdf))
    assert np.all(bs.weight[~bs.valid] == 0)
    smooth = bs.valid & ~bs.delta
    assert smooth.sum() > 2000
    np.testing.assert_allclose(np.linalg.norm(bs.wo[smooth], axis=1), 1.0, rtol=1e-6)  # wi is float32-rounded
    np.testing.assert_allclose(bs.pdf[smooth], b.pdf(wi[smooth], bs.wo[smooth]), rtol=1e-6)
    ev = b.eval(wi[smooth], bs.wo[smooth])
    if isinstance(b, RoughDielectric) and not b.distr.sample_visible:
        # Mitsuba samples normals with Walter's widened roughness but weights them as if drawn from
        # the BSDF's own D: the weight is eval/pdf times D_widened(m)/D(m) (kept for parity).
        m = b._half_vector(wi[smooth], bs.wo[smooth])[0]
        ev = ev * (b._sample_distr(wi[smooth, 2]).D(m) / b.distr.D(m))[:, None]
    np.testing.assert_allclose(bs.weight[smooth], ev / bs.pdf[smooth][:, None], rtol=1e-6, atol=1e-12)
    same_side = bs.valid & (wi[:, 2] * bs.wo[:, 2] > 0)
    np.testing.assert_array_equal(bs.eta[same_side], 1.0)
    crossed = bs.valid & ~same_side                  # refraction: η seen from the side of wi
    if crossed.any():
        eta = b.eta if isinstance(b, RoughDielectric) else np.nan
        np.testing.assert_allclose(bs.eta[crossed], np.where(wi[crossed, 2] > 0, eta, 1.0 / eta), rtol=1e-12)


def mi_sample(m, wi, u1, u2):
    ctx = mi.BSDFContext()
    n = len(wi)
    out = dict(wo=np.zeros((n, 3)), weight=np.zeros((n, 3)), pdf=np.zeros(n), eta=np.zeros(n),
               delta=np.zeros(n, dtype=bool))
    for j in range(n):
        bs, w = m.sample(ctx, mi_si(wi[j]), float(u1[j]), mi.Point2f(*u2[j]))
        out["wo"][j] = np.array(bs.wo)
        out["weight"][j] = np.array(w)
        out["pdf"][j] = float(bs.pdf)
        out["eta"][j] = float(bs.eta)
        out["delta"][j] = mi.has_flag(bs.sampled_type, mi.BSDFFlags.Delta)
    return out


@pytest.mark.parametrize("name", list(DELTA_CONFIGS) + ["plastic-default", "plastic-nonlinear",
                                                         "plastic-spec-ior", "blend-diffuse-conductor",
                                                         "mask-twosided-diffuse", "mask-blend",
                                                         "mask-default-diffuse", "mask-opacity-0"])
def test03_delta_lobes_match_mitsuba(name):
    """Delta lobes (and the lobe choice ``u1 < p``) give Mitsuba's wo, weight, pdf and eta."""
    m, b = load(name)
    rng = np.random.default_rng(sum(map(ord, name)) + 2)
    wi, u1, u2 = sample_inputs(rng, 300, ALL_CONFIGS[name]["type"] in TWO_SIDED)
    ref = mi_sample(m, wi, u1, u2)
    bs = b.sample(wi, u1, u2)
    ok = ref["pdf"] > 0
    np.testing.assert_array_equal(bs.valid, ok)
    np.testing.assert_array_equal(bs.delta[ok], ref["delta"][ok])
    d = ok & ref["delta"]
    assert d.sum() > 20
    np.testing.assert_allclose(bs.wo[d], ref["wo"][d], rtol=0, atol=2e-6)
    assert_rel_close(bs.weight[d], ref["weight"][d], f"{name} delta weight")
    assert_rel_close(bs.pdf[d], ref["pdf"][d], f"{name} delta pdf")
    assert_rel_close(bs.eta[d], ref["eta"][d], f"{name} eta")
    s = ok & ~ref["delta"]                          # plastic's diffuse lobe: same warp as Mitsuba
    if s.any():
        np.testing.assert_allclose(bs.wo[s], ref["wo"][s], rtol=0, atol=2e-6)
        assert_rel_close(bs.weight[s], ref["weight"][s], f"{name} diffuse weight")
        assert_rel_close(bs.pdf[s], ref["pdf"][s], f"{name} diffuse pdf")


@pytest.mark.parametrize("name", ["diffuse-rgb", "rc-beckmann-0.3", "rc-ggx-0.05", "rc-ggx-aniso",
                                  "rc-beckmann-aniso-novis", "rc-ggx-0.3-novis", "rp-ggx-0.3",
                                  "rp-ggx-0.7-novis-ior", "twosided-pair", "roughdielectric-default",
                                  "rd-ggx-0.3-tinted", "rd-beckmann-0.5-novis-water", "rd-ggx-0.2-inverted-novis",
                                  "rd-beckmann-0.05", "blend-diffuse-rc", "blend-twosided-rp", "blend-of-twosided",
                                  "mask-roughdielectric", "blend-weight-0", "blend-weight-clipped",
                                  "mask-opacity-clipped"])
def test03_smooth_samples_match_mitsuba(name):
    """Our warps are Mitsuba's: the same uniforms give the same wo (Mitsuba's float32 erf/erfinv
    approximations in the Beckmann VNDF sampler limit the agreement to ~1e-4)."""
    m, b = load(name)
    rng = np.random.default_rng(sum(map(ord, name)) + 3)
    wi, u1, u2 = sample_inputs(rng, 300, ALL_CONFIGS[name]["type"] in TWO_SIDED)
    ref = mi_sample(m, wi, u1, u2)
    bs = b.sample(wi, u1, u2)
    ref_valid = np.any(ref["weight"] > 0, axis=1)   # Mitsuba masks the weight, not bs.pdf
    both = bs.valid & ref_valid
    assert both.sum() > 150
    horizon = np.minimum(np.abs(bs.wo[:, 2]), np.abs(ref["wo"][:, 2]))
    flips = bs.valid != ref_valid                    # float32 vs float64: only at the horizon
    assert np.all(horizon[flips] < 1e-3), (name, np.flatnonzero(flips & (horizon >= 1e-3)))
    atol = 5e-4 if "beckmann" in name else 2e-5
    np.testing.assert_allclose(bs.wo[both], ref["wo"][both], rtol=0, atol=atol)
    close = np.all(np.abs(bs.wo - ref["wo"]) < 1e-5, axis=1) & both & (np.abs(bs.wo[:, 2]) > 1e-2)
    glass = getattr(b, "nested", b)
    if isinstance(glass, RoughDielectric):           # grazing on the microfacet: Mitsuba's float32
        with np.errstate(divide="ignore", invalid="ignore"):   # 1 − F keeps few digits there
            close &= np.abs(glass._half_vector(wi, bs.wo)[3]) > 1e-2
    assert_rel_close(bs.pdf[close], ref["pdf"][close], f"{name} pdf")
    assert_rel_close(bs.weight[close], ref["weight"][close], f"{name} weight")


# ---- 04: chi-square goodness of fit of sample() against pdf() --------------------------------

CHI2_CONFIGS = ["diffuse-rgb", "rc-beckmann-0.05", "rc-beckmann-0.3", "rc-beckmann-0.7", "rc-ggx-0.05",
                "rc-ggx-0.3-etak", "rc-ggx-0.7-Au", "rc-ggx-aniso", "rc-beckmann-aniso",
                "rc-ggx-0.3-novis", "rc-beckmann-aniso-novis", "plastic-nonlinear", "plastic-spec-ior",
                "roughplastic-default", "rp-ggx-0.3", "rp-beckmann-0.05-nonlinear", "rp-ggx-0.7-novis-ior",
                "twosided-pair", "rd-ggx-0.3-tinted", "rd-beckmann-0.5-novis-water", "rd-ggx-0.2-inverted-novis",
                "blend-diffuse-rc", "blend-of-twosided", "blend-twosided-rp"]
# Rough dielectrics seen from inside too (the exact Beckmann VNDF sampler's pdf is not ours: see
# sampling_density; visible-normal Beckmann configurations stay out of the glass tests).
CHI2_BACK_CONFIGS = ["rd-ggx-0.3-tinted", "rd-beckmann-0.5-novis-water", "rd-ggx-0.2-inverted-novis"]
CHI2_ANGLES = [0.0, 30.0, 60.0, 85.0]                   # incident θi in degrees (85°: grazing)
CHI2_COUNT = (len(CHI2_CONFIGS) + len(CHI2_BACK_CONFIGS)) * len(CHI2_ANGLES)
# Family-wise false-alarm rate 1 % over all CHI2_COUNT tests (Šidák: each runs at 1 - 0.99^(1/CHI2_COUNT)).
CHI2_SIGNIFICANCE = 0.01


def incident(theta_deg, back=False):
    t = np.deg2rad(theta_deg)
    wi = np.array([[np.sin(t) * np.cos(0.3), np.sin(t) * np.sin(0.3), np.cos(t)]])
    return wi * [1, 1, -1] if back else wi


def sampling_density(b, wi, wo):
    """The density ``b.sample`` really draws from: ``b.pdf``, except that Mitsuba's Beckmann VNDF
    sampler inverts the VNDF with the *exact* Smith ``G1`` while its pdf uses the rational fit
    (≤ 0.35 % apart, visible at grazing incidence). We keep both as Mitsuba has them (parity tests
    above), so here the glossy part is re-weighted by ``G1_exact(wi, h)/G1(wi, h)``."""
    p = b.pdf(wi, wo)
    if isinstance(b, TwoSided):
        back = wi[:, 2] < 0
        p[back] = sampling_density(b.back, wi[back] * [1, 1, -1], wo[back] * [1, 1, -1])
        front = wi[:, 2] > 0
        p[front] = sampling_density(b.front, wi[front], wo[front])
        return p
    distr = getattr(b, "distr", None)
    if distr is None or distr.kind != "beckmann" or not distr.sample_visible:
        return p
    with np.errstate(divide="ignore", invalid="ignore"):
        h = (wi + wo) / np.linalg.norm(wi + wo, axis=1)[:, None]
        g1, g1_exact = distr.G1(wi, h), distr.G1_exact(wi, h)
        glossy = distr.D(h) * g1 / (4.0 * wi[:, 2])              # VNDF pdf of the glossy lobe
        if isinstance(b, RoughPlastic):
            glossy = glossy * b._prob_specular_t(b._t(np.clip(wi[:, 2], 0, 1)))
        extra = np.where(g1 > 0, glossy * (g1_exact / np.where(g1 > 0, g1, 1.0) - 1.0), 0.0)
    return np.where(p > 0, p + extra, 0.0)


def bsdf_adapter(b, wi, density=sampling_density):
    """``(sample_func, pdf_func)`` for :func:`chi2_test` at a fixed ``wi`` (Mitsuba's BSDFAdapter).
    Delta samples count as "no sample": ``pdf`` only covers the non-delta lobes."""
    def sample_func(u):
        bs = b.sample(np.repeat(wi, len(u), axis=0), u[:, 0], u[:, 1:])
        return bs.wo, bs.valid & ~bs.delta

    def pdf_func(w):
        return density(b, np.repeat(wi, len(w), axis=0), w)
    return sample_func, pdf_func


@pytest.mark.parametrize("name", CHI2_CONFIGS)
def test04_chi2(name):
    _, b = load(name)
    back = ALL_CONFIGS[name]["type"] == "twosided"
    for k, theta in enumerate(CHI2_ANGLES):
        passed, p, details = chi2_test(*bsdf_adapter(b, incident(theta, back)), n=200_000,
                                       significance=CHI2_SIGNIFICANCE, test_count=CHI2_COUNT,
                                       seed=1000 + 10 * CHI2_CONFIGS.index(name) + k)
        assert passed, f"{name} at θi = {theta}°: {details['reason']}"


@pytest.mark.parametrize("name", CHI2_BACK_CONFIGS)
def test04_chi2_from_inside(name):
    _, b = load(name)
    for k, theta in enumerate(CHI2_ANGLES):
        passed, p, details = chi2_test(*bsdf_adapter(b, incident(theta, back=True)), n=200_000,
                                       significance=CHI2_SIGNIFICANCE, test_count=CHI2_COUNT,
                                       seed=3000 + 10 * CHI2_BACK_CONFIGS.index(name) + k)
        assert passed, f"{name} at θi = {theta}° from inside: {details['reason']}"


def test04_chi2_detects_a_wrong_pdf():
    """The test can fail: a 4 % roughness mismatch between sampler and pdf is rejected."""
    class Mismatched(BSDF):
        def __init__(self, sampler, density):
            self.sampler, self.density = sampler, density

        def sample(self, wi, u1, u2):
            return self.sampler.sample(wi, u1, u2)

        def pdf(self, wi, wo):
            return self.density.pdf(wi, wo)

    for sampler, density, theta in ((RoughConductor("beckmann", 0.05), RoughConductor("beckmann", 0.052), 85.0),
                                    (RoughConductor("ggx", 0.3), RoughConductor("ggx", 0.31), 30.0),
                                    (RoughConductor("ggx", 0.3, 0.31), RoughConductor("ggx", 0.31, 0.3), 60.0)):
        passed, p, details = chi2_test(*bsdf_adapter(Mismatched(sampler, density), incident(theta)),
                                       n=200_000, significance=CHI2_SIGNIFICANCE,
                                       test_count=CHI2_COUNT, seed=5)
        assert not passed, details["reason"]     # rejected at test04's own (Šidák) level


def test04_chi2_beckmann_rational_g1_is_visible():
    """Documents the sampler/pdf mismatch ``sampling_density`` corrects for: against Mitsuba's own
    (rational-G1) pdf, Beckmann α = 0.7 at θi = 85° is rejected, against the exact one it passes."""
    b = RoughConductor("beckmann", 0.7)
    wi = incident(85.0)
    passed, _, details = chi2_test(*bsdf_adapter(b, wi, density=lambda b, wi, wo: b.pdf(wi, wo)), n=200_000, seed=9)
    assert not passed, details["reason"]
    assert details["observed_none"] > 2 * details["expected_none"]    # more samples below the horizon
    passed, _, details = chi2_test(*bsdf_adapter(b, wi), n=200_000, seed=9)
    assert passed, details["reason"]


# ---- 05: energy and albedo -------------------------------------------------------------------

def _hemisphere_albedo(b, wi1, n=1000):
    """``∫ f(wi, wo)·cos θo dωo`` by the midpoint rule on a grid in (cos θo, φo) (dω = dcos dφ),
    from ``eval`` alone: independent of the BSDF's sampler."""
    c = (np.arange(n) + 0.5) / n
    phi = 2 * np.pi * (np.arange(n) + 0.5) / n
    cc, pp = np.meshgrid(c, phi, indexing="ij")
    s_ = np.sqrt(np.maximum(0.0, 1 - cc ** 2))
    wo = np.stack([s_ * np.cos(pp), s_ * np.sin(pp), cc], axis=-1).reshape(-1, 3)
    return b.eval(np.repeat(wi1, len(wo), axis=0), wo)[:, 0].sum() * 2 * np.pi / n ** 2


def test05_white_furnace():
    """With unit reflectance the mean sample weight (an unbiased estimate of the directional
    albedo) equals the albedo integrated from ``eval`` by quadrature, two-sided within 4 standard
    errors (+0.2 % quadrature error), so energy gain and energy loss of the sampler both fail;
    and no BSDF reflects more than it receives (albedo ≤ 1); diffuse is exactly 1."""
    rng = np.random.default_rng(11)
    n = 100_000
    cases = [Diffuse(1.0), RoughConductor("beckmann", 0.3), RoughConductor("ggx", 0.7),
             RoughConductor("ggx", 0.05, 0.5), RoughConductor("beckmann", 0.7, sample_visible=False)]
    for b in cases:
        for theta in (0.0, 45.0, 85.0):
            wi = np.repeat(incident(theta), n, axis=0)
            bs = b.sample(wi, rng.random(n), rng.random((n, 2)))
            w = bs.weight[:, 0]
            mean, se = w.mean(), w.std(ddof=1) / np.sqrt(n)
            quad = _hemisphere_albedo(b, incident(theta))
            assert abs(mean - quad) <= 4 * se + 2e-3 * quad + 1e-12, (b, theta, mean, se, quad)
            assert quad <= 1.0 + 2e-3 and mean <= 1.0 + 4 * se + 1e-12, (b, theta, mean, quad)
            if isinstance(b, Diffuse):
                np.testing.assert_allclose(bs.weight[bs.valid], 1.0)


def test05_white_furnace_negative_twin():
    """The furnace test sees a sampler that loses 2 % of its energy (weights × 0.98)."""
    rng = np.random.default_rng(11)
    n = 100_000
    b = RoughConductor("ggx", 0.7)
    wi = np.repeat(incident(45.0), n, axis=0)
    w = 0.98 * b.sample(wi, rng.random(n), rng.random((n, 2))).weight[:, 0]
    mean, se = w.mean(), w.std(ddof=1) / np.sqrt(n)
    quad = _hemisphere_albedo(b, incident(45.0))
    assert abs(mean - quad) > 4 * se + 2e-3 * quad, (mean, se, quad)


def test05_albedo():
    rng = np.random.default_rng(12)
    wi = rng.normal(size=(1000, 3))
    wi /= np.linalg.norm(wi, axis=1)[:, None]
    up = wi[:, 2] > 0
    for b in (Conductor(), RoughConductor("ggx", 0.3)):
        a = b.albedo(wi)
        assert a.shape == (1000, 3) and np.all(a <= 1.0 + 1e-12) and np.all(a >= 0)
        assert np.all(a[~up] == 0)
    np.testing.assert_allclose(Conductor().albedo(wi)[up], 1.0, rtol=1e-12)   # η = 0, k = 1: F ≡ 1
    au = load("conductor-Au")[1]
    np.testing.assert_allclose(au.albedo(wi)[up], fresnel_conductor(wi[up, 2:3], au.eta, au.k), rtol=1e-12)
    assert np.all(au.albedo(wi) <= 1.0)
    np.testing.assert_allclose(Diffuse([0.1, 0.2, 0.3]).albedo(wi)[up], np.broadcast_to([0.1, 0.2, 0.3], (up.sum(), 3)))
    d = Dielectric(1.5)
    np.testing.assert_allclose(d.albedo(wi), 1.0, rtol=1e-12)        # F + (1 - F) with unit colours
    ts = TwoSided(Diffuse(0.4))
    np.testing.assert_allclose(ts.albedo(wi), 0.4)
    np.testing.assert_allclose(Null().albedo(wi), 1.0)
    for b in (Plastic(), RoughPlastic()):
        a = b.albedo(wi)
        assert np.all(a[up] > 0) and np.all(a[up] <= 1.0) and np.all(a[~up] == 0)
    # At normal incidence Ks·F0 + Kd·(1 − F0) with F0 = ((η − 1)/(η + 1))²; every other value
    # against quadrature of eval in tests/test_bsdf_albedo.py.
    normal = np.array([[0.0, 0.0, 1.0]])
    p = Plastic(diffuse_reflectance=0.5)
    f0 = ((p.eta - 1) / (p.eta + 1)) ** 2
    np.testing.assert_allclose(p.albedo(normal), f0 + 0.5 * (1 - f0), rtol=1e-6)


def test05_dielectric_radiance_scaling():
    """Refraction into glass scales the weight by 1/η² (radiance mode), reflection by 1."""
    d = Dielectric(1.5)
    wi = np.repeat(incident(30.0), 2, axis=0)
    r = fresnel_dielectric(wi[0, 2], 1.5)[0]
    bs = d.sample(wi, np.array([r * 0.5, (1 + r) / 2]), np.zeros((2, 2)))
    np.testing.assert_allclose(bs.weight[0], 1.0)
    np.testing.assert_allclose(bs.weight[1], 1 / 1.5 ** 2)
    np.testing.assert_allclose(bs.eta, [1.0, 1.5])
    np.testing.assert_allclose(bs.pdf, [r, 1 - r])
    assert bs.wo[1, 2] < 0 and np.all(bs.delta)


def test05_null_passes_through():
    wi = np.array([[0.3, 0.4, np.sqrt(0.75)], [0.0, 0.6, -0.8]])
    bs = Null().sample(wi, np.zeros(2), np.zeros((2, 2)))
    np.testing.assert_array_equal(bs.wo, -wi)
    np.testing.assert_array_equal(bs.weight, 1.0)
    assert np.all(bs.delta & bs.valid) and np.all(bs.eta == 1) and np.all(bs.pdf == 1)


# ---- 06: bad input ---------------------------------------------------------------------------

def test06_bad_parameters_raise():
    with pytest.raises(ValueError, match=r"^diffuse: 'reflectance' must be a scalar or 3 RGB values, got 2 values$"):
        Diffuse([0.1, 0.2])
    with pytest.raises(ValueError, match=r"^diffuse: 'reflectance' must be finite, got \[nan, nan, nan\]$"):
        Diffuse(np.nan)
    with pytest.raises(ValueError, match=r"^dielectric: 'eta' must be a positive finite number, got -1.0$"):
        Dielectric(-1.0)
    with pytest.raises(ValueError, match=r"^roughconductor: invalid distribution 'phong', must be 'beckmann' or 'ggx'$"):
        RoughConductor("phong")
    with pytest.raises(ValueError, match=r"^roughconductor: 'alpha_v' must be a finite number >= 0, got -0.1$"):
        RoughConductor("ggx", 0.1, -0.1)
    with pytest.raises(ValueError, match=r"^roughplastic: 'eta' must differ from 1 \(int_ior == ext_ior\)$"):
        RoughPlastic(eta=1.0)
    with pytest.raises(ValueError, match=r"^twosided: only materials without a transmission component can be "
                                         r"nested, got 'dielectric'$"):
        TwoSided(Dielectric())
    with pytest.raises(ValueError, match=r"^twosided: only materials without a transmission component can be "
                                         r"nested, got 'blendbsdf'$"):
        TwoSided(BlendBSDF(0.5, Diffuse(), RoughDielectric()))
    with pytest.raises(ValueError, match=r"^roughdielectric: 'eta' must differ from 1 \(int_ior == ext_ior\)$"):
        RoughDielectric(eta=1.0)
    with pytest.raises(ValueError, match=r"^mask: 'opacity' must be a finite number, got nan$"):
        Mask(np.nan, Diffuse())
    with pytest.raises(ValueError, match=r"^blendbsdf: nested BSDFs must be BSDF instances, got str$"):
        BlendBSDF(0.5, Diffuse(), "diffuse")
    with pytest.raises(ValueError, match=r"^plastic: the diffuse and specular reflectances must not both average to 0$"):
        Plastic(0.0, 0.0)


def test06_unsupported_mitsuba_plugins_raise():
    with pytest.raises(UnsupportedPluginError, match=r"^unsupported Mitsuba plugin 'principled' in "
                                                     r"scene\.xml \(shape 'glass'\): not implemented in the RGB "
                                                     r"core; the nearest supported BSDFs are roughplastic \(a "
                                                     r"dielectric base\), roughconductor \(metallic\), "
                                                     r"roughdielectric \(spec_trans\) and a blendbsdf of them$"):
        from_mitsuba(mi.load_dict({"type": "principled"}), "scene.xml (shape 'glass')")
    with pytest.raises(UnsupportedPluginError, match=r"^unsupported Mitsuba plugin 'pplastic' in j\.xml: supported "
                                                     r"BSDFs are diffuse, "):
        from_mitsuba(mi.load_dict({"type": "pplastic"}), "j.xml")
    with pytest.raises(UnsupportedPluginError, match=r"^unsupported Mitsuba plugin 'roughdielectric' in d\.xml: "
                                                     r"anisotropic roughness \(alpha_u != alpha_v\) is not supported; "
                                                     r"give one isotropic 'alpha'$"):
        from_mitsuba(mi.load_dict({"type": "roughdielectric", "alpha_u": 0.1, "alpha_v": 0.3}), "d.xml")
    nested_aniso = mi.load_dict({"type": "mask", "bsdf": {"type": "roughconductor", "alpha_u": 0.1, "alpha_v": 0.3}})
    with pytest.raises(UnsupportedPluginError, match=r"^unsupported Mitsuba plugin 'roughconductor' in e\.xml "
                                                     r"\(mask bsdf\): anisotropic roughness"):
        from_mitsuba(nested_aniso, "e.xml")
    blend_in_blend = mi.load_dict({"type": "blendbsdf", "weight": 0.5, "a": {"type": "diffuse"},
                                   "b": {"type": "blendbsdf", "weight": 0.5, "a": {"type": "diffuse"},
                                         "b": {"type": "conductor"}}})
    with pytest.raises(UnsupportedPluginError, match=r"^unsupported Mitsuba plugin 'blendbsdf' in f\.xml: a "
                                                     r"'blendbsdf' nested in 'blendbsdf' is not supported; nest them "
                                                     r"in the order mask > blendbsdf > twosided > the other BSDFs$"):
        from_mitsuba(blend_in_blend, "f.xml")
    mask_in_mask = mi.load_dict({"type": "mask", "bsdf": {"type": "mask", "bsdf": {"type": "diffuse"}}})
    with pytest.raises(UnsupportedPluginError, match=r"^unsupported Mitsuba plugin 'mask' in g\.xml: a 'mask' "
                                                     r"nested in 'mask' is not supported"):
        from_mitsuba(mask_in_mask, "g.xml")
    mask_in_blend = mi.load_dict({"type": "blendbsdf", "weight": 0.5, "a": {"type": "diffuse"},
                                  "b": {"type": "mask", "bsdf": {"type": "diffuse"}}})
    with pytest.raises(UnsupportedPluginError, match=r"^unsupported Mitsuba plugin 'blendbsdf' in h\.xml: a 'mask' "
                                                     r"nested in 'blendbsdf' is not supported"):
        from_mitsuba(mask_in_blend, "h.xml")
    textured_weight = mi.load_dict({"type": "blendbsdf", "weight": {"type": "checkerboard"},
                                    "a": {"type": "diffuse"}, "b": {"type": "conductor"}})
    with pytest.raises(UnsupportedPluginError, match=r"^unsupported Mitsuba plugin 'blendbsdf' in i\.xml: parameter "
                                                     r"'weight' is a 'checkerboard' texture"):
        from_mitsuba(textured_weight, "i.xml")
    checker = mi.load_dict({"type": "plastic", "diffuse_reflectance": {"type": "checkerboard"}})
    with pytest.raises(UnsupportedPluginError, match=r"^unsupported Mitsuba plugin 'plastic' in a\.xml: "
                                                     r"parameter 'diffuse_reflectance' is a 'checkerboard' texture; "
                                                     r"only constant \(uniform/rgb\) values are supported here "
                                                     r"\(textures: a diffuse's reflectance, a conductor's "
                                                     r"specular_reflectance\)$"):
        from_mitsuba(checker, "a.xml")
    loose = mi.load_dict({"type": "diffuse", "reflectance": {"type": "bitmap", "bitmap": mi.Bitmap(
        np.full((2, 2, 3), 0.3, dtype=np.float32))}})
    with pytest.raises(UnsupportedPluginError, match=r"^unsupported Mitsuba plugin 'bitmap' in d\.xml: cannot read "
                                                     r"the filter_type/wrap_mode of the 'reflectance' bitmap"):
        from_mitsuba(loose, "d.xml")                 # no scene file: its settings are unknown
    bitmap = mi.Bitmap(np.full((2, 2, 1), 0.3, dtype=np.float32))
    textured = mi.load_dict({"type": "roughconductor", "alpha": {"type": "bitmap", "bitmap": bitmap}})
    with pytest.raises(UnsupportedPluginError, match=r"parameter 'alpha' is a 'bitmap' texture"):
        from_mitsuba(textured, "b.xml")
    nested = mi.load_dict({"type": "twosided", "bsdf": {"type": "plastic", "diffuse_reflectance": {"type": "checkerboard"}}})
    with pytest.raises(UnsupportedPluginError, match=r"in c\.xml \(twosided brdf\[0\]\): parameter 'diffuse_reflectance'"):
        from_mitsuba(nested, "c.xml")
    with pytest.raises(UnsupportedPluginError, match=r"^unsupported Mitsuba plugin 'bumpmap'"):
        from_mitsuba(mi.load_dict({"type": "bumpmap", "arbitrary": {"type": "bitmap", "bitmap": bitmap},
                                   "bsdf": {"type": "diffuse"}}))
