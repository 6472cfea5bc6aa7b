"""roughdielectric, blendbsdf and mask in the RGB path tracer: image parity with Mitsuba 3.9.1
(``llvm_ad_rgb``) across independent seeds, each with a 2 % negative twin at the same budget; the
compiled table dispatching mixed rows of the new types and the compiled path loop against the
numpy path tracer on the scenes; energy of the rough dielectric's sampler; and the one-line
refusals of the methods that do not render them.

The BSDF-level parity (eval/pdf/sample against Mitsuba, chi-square) is in tests/test_bsdfs.py, the
kernel-vs-numpy equality in tests/test_bsdf_kernels.py (both over test_bsdfs.ALL_CONFIGS).
"""
from __future__ import annotations

import numpy as np
import pytest

from test_bsdfs import ALL_CONFIGS, load, scalar_rgb  # noqa: F401  (the fixture sets the variant)
from test_bsdf_kernels import close, directions
from test_parity import PLUGINS, _mitsuba_seeds, _ours_seeds

from harness.coverage import seed_parity
from transport import Budget
from transport.bsdf_kernels import eval_local, pack_bsdfs, sample_local
from transport.bsdfs import BlendBSDF, Mask, RoughDielectric, TwoSided
from transport.film import PixelFilter
from transport.scene import load_scene

SCENES = ["roughdielectric", "blendbsdf", "mask"]


# ---- Image parity and its negative twins -----------------------------------------------------

@pytest.mark.parametrize("name", SCENES)
def test01_scene_matches_mitsuba(name):
    path = PLUGINS / f"{name}.xml"
    ok, why = seed_parity(_ours_seeds(load_scene(path)), _mitsuba_seeds(path))
    assert ok, f"{name}: {why}"


def _brighter(b, f: float) -> int:
    """Scale the colours of ``b`` (and of what it nests) by ``f``; returns how many were changed."""
    if isinstance(b, RoughDielectric):
        b.specular_transmittance = b.specular_transmittance * f
        return 1
    if isinstance(b, BlendBSDF):
        return _brighter(b.bsdf_0, f) + _brighter(b.bsdf_1, f)
    if isinstance(b, Mask):
        return _brighter(b.nested, f)
    if isinstance(b, TwoSided):
        return _brighter(b.front, f) + (0 if b.back is b.front else _brighter(b.back, f))
    for attr in ("reflectance", "specular_reflectance", "diffuse_reflectance"):
        if hasattr(b, attr):
            setattr(b, attr, getattr(b, attr) * f)
            return 1
    return 0


@pytest.mark.parametrize("name", SCENES)
def test02_parity_sees_a_2_percent_error(name):
    """Negative twin of test01: the new BSDFs 2 % off in the core (rough glass: transmittance x 1.02;
    blendbsdf and mask: their nested BSDFs' colours x 1.02) fail the same check at the same budget."""
    path = PLUGINS / f"{name}.xml"
    scene = load_scene(path)
    new_types = (RoughDielectric, BlendBSDF, Mask, TwoSided)
    changed = sum(_brighter(b, 1.02) for b in scene.bsdfs if isinstance(b, new_types))
    assert changed >= 2, f"{name}: nothing to perturb"
    ok, why = seed_parity(_ours_seeds(scene), _mitsuba_seeds(path))
    assert not ok, f"{name}: a 2 % error went undetected ({why})"


def test03_mask_pass_through_counts_as_a_bounce():
    """Mitsuba's ``path`` counts a mask's null event as a bounce (``depth += 1``): the mask scene
    (max_depth 4) rendered with one more bounce allowed, as if the pass-through were free, fails."""
    path = PLUGINS / "mask.xml"
    scene = load_scene(path)
    assert scene.integrator.max_depth == 4
    scene.integrator.max_depth = 5
    ok, why = seed_parity(_ours_seeds(scene), _mitsuba_seeds(path))
    assert not ok, f"a free pass-through went undetected ({why})"


# ---- Compiled table with the new row types ---------------------------------------------------

def test04_table_dispatch_mixed_new_rows():
    """Masks, blends (also twosided(blend), packed as a blend of twosided rows) and rough glass in
    one table beside older rows: each lane uses its own BSDF, to the numpy BSDFs' values."""
    names = ["mask-blend", "rd-ggx-0.3-tinted", "blend-twosided-rp", "diffuse-rgb", "mask-roughdielectric",
             "blend-of-twosided", "twosided-pair", "blend-diffuse-conductor"]
    bs = [load(n)[1] for n in names]
    tab = pack_bsdfs(bs)
    assert tab.n_scene == len(bs) and len(tab.types) > len(bs)
    assert list(tab.smooth[:len(bs)]) == [b.has_smooth for b in bs]
    rng = np.random.default_rng(21)
    n = 6000
    ids = rng.integers(0, len(bs), n).astype(np.int32)
    wi, wo = directions(rng, n), directions(rng, n)
    u1, u2 = rng.random(n), rng.random((n, 2))
    f, pdf = eval_local(*tab.args, ids, wi, wo)
    s = sample_local(*tab.args, ids, wi, u1, u2)
    for k, b in enumerate(bs):
        m = ids == k
        close(f[m], b.eval(wi[m], wo[m]), f"{names[k]} eval")
        close(pdf[m], b.pdf(wi[m], wo[m]), f"{names[k]} pdf")
        ref = b.sample(wi[m], u1[m], u2[m])
        assert np.array_equal(s[5][m], ref.valid), names[k]
        close(s[1][m], ref.weight, f"{names[k]} weight", 1e-8)
        close(s[2][m], ref.pdf, f"{names[k]} sample pdf", 1e-8)


def test04_table_twin_sees_a_wrong_opacity():
    """The comparison can fail: a mask's opacity 2 % off in the table is seen."""
    _, b = load("mask-twosided-diffuse")
    tab = pack_bsdfs([b])
    tab.params[0, 0] *= 1.02
    rng = np.random.default_rng(4)
    wi, wo = directions(rng, 500), directions(rng, 500)
    f, _ = eval_local(*tab.args, np.zeros(500, np.int32), wi, wo)
    with pytest.raises(AssertionError):
        close(f, b.eval(wi, wo), "mask eval")


# ---- Energy of the rough dielectric ----------------------------------------------------------

def _sphere_integral(b, wi1, n=1500):
    """``∫_{S²} f(wi, wo)·|cos θo| dωo`` by the midpoint rule in (θo, φo) over the whole sphere
    (``dω = sin θ dθ dφ``; in θ, so that lobes around the poles are resolved)."""
    theta = np.pi * (np.arange(n) + 0.5) / n
    phi = 2 * np.pi * (np.arange(n) + 0.5) / n
    tt, pp = np.meshgrid(theta, phi, indexing="ij")
    wo = np.stack([np.sin(tt) * np.cos(pp), np.sin(tt) * np.sin(pp), np.cos(tt)], axis=-1).reshape(-1, 3)
    f = b.eval(np.repeat(wi1, len(wo), axis=0), wo)[:, 0]
    return (f * np.sin(tt).ravel()).sum() * 2 * np.pi ** 2 / n ** 2


def _furnace(b, theta, rng, n=100_000, scale=1.0, inside=False):
    t = np.deg2rad(theta)
    wi1 = np.array([[np.sin(t), 0.0, -np.cos(t) if inside else np.cos(t)]])
    wi = np.repeat(wi1, n, axis=0)
    bs = b.sample(wi, rng.random(n), rng.random((n, 2)))
    w = scale * bs.weight[:, 0]
    power = w * np.where(bs.wo[:, 2] * wi[:, 2] < 0, bs.eta ** 2, 1.0)    # undo radiance scaling
    return w.mean(), w.std(ddof=1) / np.sqrt(n), power.mean(), power.std(ddof=1) / np.sqrt(n), \
        _sphere_integral(b, wi1)


@pytest.mark.parametrize("inside", [False, True])
def test05_rough_glass_furnace(inside):
    """The mean sample weight of a colourless rough glass (GGX, visible normals: an exact sampler)
    equals ``∫ f|cos| dω`` over the whole sphere from ``eval`` (4 standard errors + 0.3 %
    quadrature), from outside and inside, and it passes on no more power than it receives (the
    transmitted weights times η² sum to ≤ 1)."""
    rng = np.random.default_rng(31)
    for alpha in (0.3, 0.6):
        b = RoughDielectric("ggx", alpha, 1.5)
        for theta in (0.0, 45.0, 80.0):
            mean, se, power, se_p, quad = _furnace(b, theta, rng, inside=inside)
            assert abs(mean - quad) <= 4 * se + 3e-3 * quad, (alpha, theta, mean, se, quad)
            assert power <= 1.0 + 4 * se_p, (alpha, theta, power, se_p)


def test05_rough_glass_furnace_negative_twin():
    """The furnace sees a sampler that loses 2 % of its energy."""
    rng = np.random.default_rng(31)
    mean, se, _, _, quad = _furnace(RoughDielectric("ggx", 0.4, 1.5), 45.0, rng, scale=0.98)
    assert abs(mean - quad) > 4 * se + 3e-3 * quad, (mean, se, quad)


# ---- Methods that do not render them refuse in one line --------------------------------------

@pytest.mark.parametrize("name, plugin", [("roughdielectric", "roughdielectric"), ("blendbsdf", "blendbsdf"),
                                          ("mask", "mask")])
def test06_other_methods_refuse(name, plugin):
    """Path reuse (and any method but 'pt') refuses these BSDFs with one line naming the plugin."""
    from harness.registry import get_method
    scene = load_scene(PLUGINS / f"{name}.xml")
    scene.rfilter = PixelFilter("box")           # path reuse renders box films only
    for method in ("psf", "smis_exact", "smis_practical_groups"):
        with pytest.raises(ValueError, match=rf"^method '{method}' does not render the '{plugin}' BSDF of "
                                             rf".*{name}\.xml; method 'pt' does$"):
            get_method(method).make().render(scene, Budget(samples=1))


@pytest.mark.parametrize("name, plugin", [("roughdielectric", "roughdielectric"), ("blendbsdf", "blendbsdf"),
                                          ("mask", "mask")])
def test06_spectral_core_refuses(name, plugin):
    """The spectral core refuses them in one line (plugin, file, shape) saying that 'pt' renders them."""
    from transport.errors import UnsupportedPluginError
    from transport.spectral.view import spectral_view
    scene = load_scene(PLUGINS / f"{name}.xml")
    with pytest.raises(UnsupportedPluginError, match=rf"^unsupported Mitsuba plugin '{plugin}' in .*{name}\.xml"
                                                     rf".*: the spectral methods do not render it \(the RGB path "
                                                     rf"tracer 'pt' does\)") as err:
        spectral_view(scene)
    assert "\n" not in str(err.value)


# ---- Whole paths: compiled loop against the numpy path tracer ---------------------------------

@pytest.mark.parametrize("name", SCENES)
def test07_compiled_paths_match_numpy(name):
    """The compiled path loop (transport.kernels_pt) and the numpy reference (tests/pt_reference.py)
    agree lane by lane on the new BSDFs' scenes: NEE through rough glass, blends, null pass-throughs."""
    from test_kernels_pt import assert_paths_match
    assert_paths_match(load_scene(PLUGINS / f"{name}.xml"), name, spp=4)


def test07_path_comparison_sees_a_changed_opacity():
    """Negative twin of test07: a mask's opacity changed by 2 % on one side only is seen."""
    from test_kernels_pt import both_trace, camera, rows_close
    sc = load_scene(PLUGINS / "mask.xml")
    o, d, tmax = camera(sc, 1, spp=4)
    sc.kernel_data                                 # the compiled side keeps the original table
    for b in sc.bsdfs:
        if isinstance(b, Mask):
            b.opacity *= 1.02
    a, b_, _, _ = both_trace(sc, o, d, 2, tmax=tmax)
    with pytest.raises(AssertionError):
        rows_close(a, b_, "mask radiance")
