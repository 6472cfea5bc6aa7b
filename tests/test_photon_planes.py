"""Tests of the photon-plane application: photon planes for single scattering.

* Orientation maths: eq. 26 integrates to one over orientations; SMIS weights sum to one; chords.
* Unbiasedness: every photon-plane method against the stock-Mitsuba reference (``volpath``,
  ``max_depth = 2``, emitters hidden) and against our brute-force single-scattering estimator,
  with block z-tests on 8 × 8 block means, Šidák-corrected family false-alarm rate α = 0.01 per
  comparison. The brute force has independent pixels, so ``harness.stats.block_ztest`` applies.
  Photon-plane pixels are **not** independent (one plane lights a streak of pixels), so a block's
  variance is estimated from the spread of the block means of 16 independent renders, and the
  p-values are Student-t with Welch–Satterthwaite degrees of freedom (the variances are estimated).
* Stiff cases without NaN/Inf: a camera ray exactly parallel to a plane, a 1 : 100 light, σt → 0
  and large σt, planes grazing the light.
* Media helpers: truncated exponential and HG sampling against their pdfs.
"""
from __future__ import annotations

from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from transport.camera import Camera
from transport.emitters import RectLight
from transport.errors import SceneError
from transport.media import (hg_phase, sample_hg, sample_truncated_exponential, transmittance,
                             truncated_exponential_pdf)
from transport.photon_planes import (UALPHA, UT, UV, VT, CameraView, LightArrays, MediumParams,
                                     PhotonPlaneSetup, PlaneSet, analytic_orientation_weight, chord_through,
                                     jacobian, orientation_mean_jacobian)
from transport.result import Budget
from transport.scene import HomogeneousMedium

ROOT = Path(__file__).resolve().parent.parent
SCENES = ROOT / "scenes" / "photon_planes"
RES = 32
REF_SPP = 4096
REF_INTEGRATOR = {"type": "volpath", "max_depth": 2, "hide_emitters": True}


def _method(name, **overrides):
    from harness.registry import get_method
    return get_method(name).make(**overrides)


# ------------------------------------------------------------------------------------------------
# 1. Orientation maths
# ------------------------------------------------------------------------------------------------

def _random_unit(rng, n):
    v = rng.normal(size=(n, 3))
    return v / np.linalg.norm(v, axis=1, keepdims=True)


def test01_eq26_integrates_to_one():
    """(1/π) ∫_0^π w(α) dα = 1 for eq. 26, for random light frames, ω_l and ω_e (midpoint rule,
    4096 nodes; the integrand |a cos α + b sin α| is piecewise smooth, error O(1e-7))."""
    rng = np.random.default_rng(1)
    m = 64
    n = _random_unit(rng, m)
    u = np.cross(n, _random_unit(rng, m))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    v = np.cross(n, u)
    wl = _random_unit(rng, m)
    wl = np.where((np.einsum("ij,ij->i", wl, n) < 0)[:, None], -wl, wl)   # emission hemisphere
    we = _random_unit(rng, m)
    K = 4096
    alpha = (np.arange(K) + 0.5) * np.pi / K
    ehat = np.cos(alpha)[None, :, None] * u[:, None, :] + np.sin(alpha)[None, :, None] * v[:, None, :]
    J = jacobian(ehat, wl[:, None, :], we[:, None, :])                     # (m, K)
    w = analytic_orientation_weight(J, u[:, None, :], v[:, None, :], wl[:, None, :], we[:, None, :])
    integral = w.mean(axis=1)                                              # (1/π) ∫ dα
    np.testing.assert_allclose(integral, 1.0, rtol=0, atol=2e-6)
    # and the denominator is the mean Jacobian over orientations
    np.testing.assert_allclose(orientation_mean_jacobian(u, v, wl, we), J.mean(axis=1), rtol=2e-6)


def test02_smis_weights_sum_to_one():
    from estimators.mis import balance_heuristic
    from estimators.photon_planes import smis_orientation_pdfs, virtual_orientations

    rng = np.random.default_rng(2)
    m, k = 200, 4
    u = np.tile([1.0, 0, 0], (m, 1))
    v = np.tile([0, 0, 1.0], (m, 1))
    wl = _random_unit(rng, m)
    wl[:, 1] = -np.abs(wl[:, 1])
    we = _random_unit(rng, m)
    ul, vl = np.full(m, 2.0), np.full(m, 0.5)
    x = np.stack([rng.random(m) * 2.0, rng.random(m) * 0.5], axis=1)
    for stratified in (True, False):
        al = virtual_orientations(rng.random(m), k, stratified=stratified, rng=rng)
        assert al.shape == (m, k) and np.all((al >= 0) & (al < np.pi))
        if stratified:   # equally spaced by π/k (mod π)
            gaps = np.mod(np.diff(al, axis=1), np.pi)
            np.testing.assert_allclose(gaps, np.pi / k, atol=1e-12)
        for exact in (True, False):
            w = balance_heuristic(smis_orientation_pdfs(x, al, u, v, ul, vl, wl, we, exact=exact))
            np.testing.assert_allclose(w.sum(axis=1), 1.0, atol=1e-12)
            assert np.all(w >= 0)
    with pytest.raises(ValueError, match="k >= 1"):
        virtual_orientations(np.zeros(3), 0)


def test03_chords():
    ul, vl = 2.0, 0.5
    x0 = np.array([[0.5, 0.25], [1.0, 0.1], [0.0, 0.0]])
    s_m, s_p = chord_through(x0, np.array([[1.0, 0.0], [0.0, 1.0], [np.sqrt(0.5), np.sqrt(0.5)]]), ul, vl)
    np.testing.assert_allclose(s_m + s_p, [2.0, 0.5, np.sqrt(2) * 0.5])
    np.testing.assert_allclose(s_m, [0.5, 0.1, 0.0])
    # Chord density p(offset | α) = ‖e‖ / A (the generator's chord step): then E_{x0, α}[A / ‖e(x0, α)‖] is the
    # mean width of the rectangle across α, (1/π) ∫_0^π (u_l |sin α| + v_l |cos α|) dα
    # = 2 (u_l + v_l) / π (Crofton).
    rng = np.random.default_rng(3)
    n = 400_000
    x = np.stack([rng.random(n) * ul, rng.random(n) * vl], axis=1)
    a = np.pi * rng.random(n)
    s_m, s_p = chord_through(x, np.stack([np.cos(a), np.sin(a)], axis=1), ul, vl)
    est = ul * vl / (s_m + s_p)
    # the SMIS specialisation to sin α >= 0 agrees with the general chord
    from estimators.photon_planes import chord_length_upper
    L = chord_length_upper(x[:1000], np.cos(a[:1000, None]), np.sin(a[:1000, None]),
                           np.full(1000, ul), np.full(1000, vl))[:, 0]
    np.testing.assert_allclose(L, (s_m + s_p)[:1000], rtol=1e-12, atol=1e-12)
    edge = chord_length_upper(np.array([[0.0, 0.0], [ul, 0.3]]), np.array([[0.0], [1.0]]),
                              np.array([[1.0], [0.0]]), np.full(2, ul), np.full(2, vl))
    np.testing.assert_allclose(edge[:, 0], [vl, ul])
    expect = 2.0 * (ul + vl) / np.pi
    # z-test at 4.5 sigma (false alarm 7e-6); the estimator has finite variance (only
    # log-weak corner singularity of 1/‖e‖ in the second moment) — the std is estimated.
    z = (est.mean() - expect) / (est.std() / np.sqrt(n))
    assert abs(z) < 4.5, (est.mean(), expect, z)


# ------------------------------------------------------------------------------------------------
# 2. Unbiasedness against Mitsuba and the brute-force estimator
# ------------------------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def room():
    from transport.scene import load_scene
    return load_scene(SCENES / "pp_room.xml", params={"width": RES, "height": RES})


@pytest.fixture(scope="module")
def room_reference():
    from harness.references import render_reference
    ref = render_reference(SCENES / "pp_room.xml", spp=REF_SPP, passes=16, seed=7, variant="rgb",
                           integrator=REF_INTEGRATOR, params={"width": RES, "height": RES})
    return np.asarray(ref.image, np.float64), np.asarray(ref.variance, np.float64)


@pytest.fixture(scope="module")
def room_bruteforce(room):
    r = _method("ss_bruteforce", samples_scale=1.0, samples_per_pass=16).render(
        room, Budget(samples=256), seed=11)
    assert r.passes == 16
    return r.image.astype(np.float64), r.variance


def _ztest(img, var, ref, ref_var):
    from harness.stats import block_ztest
    return block_ztest(img, var, ref, ref_var, block=8, alpha=0.01)


def _blocks(x, b=8):
    H, W, C = x.shape
    return x.reshape(H // b, b, W // b, b, C)


def _pass_ztest(pass_images, ref, ref_var, ref_passes, *, alpha=0.01, block=8, min_nonzero=0.75,
                max_skipped=0.25):
    """Block-mean test of K independent renders against a reference with per-pixel variance.

    Returns ``(passed, worst_p, z)``: two-sided Student-t p-values (Welch–Satterthwaite df),
    Šidák-corrected to the family rate ``alpha`` over the tested blocks and channels.

    Blocks in which fewer than ``min_nonzero`` of the renders are nonzero are rare-event blocks
    (e.g. lit only by planes grazing the light): their block means are far from normal and a
    variance from K renders means nothing, so they are skipped — at most ``max_skipped`` of all
    blocks, else the test fails (it cannot become vacuous)."""
    from scipy import stats
    imgs = np.asarray(pass_images, np.float64)
    K = len(imgs)
    bm = np.array([_blocks(im, block).mean(axis=(1, 3)) for im in imgs])      # (K, By, Bx, C)
    m = bm.mean(axis=0)
    v1 = bm.var(axis=0, ddof=1) / K
    rb = _blocks(ref, block).mean(axis=(1, 3))
    v2 = _blocks(ref_var, block).sum(axis=(1, 3)) / block ** 4
    v = v1 + v2
    df = v ** 2 / np.maximum(v1 ** 2 / (K - 1) + v2 ** 2 / (ref_passes - 1), 1e-300)
    z = (m - rb) / np.sqrt(np.where(v > 0, v, 1.0))
    p = 2.0 * stats.t.sf(np.abs(z), df)
    tested = (bm != 0).mean(axis=0) >= min_nonzero
    if (~tested).mean() > max_skipped:
        return False, 0.0, z
    p = np.where(tested, p, 1.0)
    a_per = 1.0 - (1.0 - alpha) ** (1.0 / max(int(tested.sum()), 1))
    return bool(np.all(p >= a_per)), float(p.min()), z


def _independent_renders(name, scene, *, renders=16, planes=256, seed=5, **opts):
    m = _method(name, samples_per_pass=planes, **opts)
    out = []
    for k in range(renders):
        r = m.render(scene, Budget(samples=planes), seed=seed * 1000 + k)
        assert r.counters.get("nonfinite_pixels", 0) == 0
        out.append(r.image.astype(np.float64))
    return out


def test04_bruteforce_matches_mitsuba(room_bruteforce, room_reference):
    img, var = room_bruteforce
    res = _ztest(img, var, *room_reference)
    assert res.passed, res
    assert img.mean() > 0.01   # the scene is lit: the test can fail


PLANE_METHODS = [("pp_analytic", {}), ("pp_ualpha", {}), ("pp_dmis", {}), ("pp_smis_jacobian_k2", {}),
                 ("pp_smis_jacobian_k4", {}), ("pp_smis_all_k2", {}), ("pp_smis_all_k4", {}),
                 ("pp_smis_all_k2", {"stratified": False})]


@pytest.mark.parametrize("name,opts", PLANE_METHODS)
def test05_planes_unbiased(name, opts, room, room_reference, room_bruteforce):
    """Each method, 16 independent renders of 256 planes, against Mitsuba and the brute force."""
    imgs = _independent_renders(name, room, **opts)
    ok, p, z = _pass_ztest(imgs, *room_reference, 16)
    assert ok, ("vs Mitsuba", p, np.round(z[..., 0], 2))
    ok, p, z = _pass_ztest(imgs, *room_bruteforce, 16)
    assert ok, ("vs brute force", p, np.round(z[..., 0], 2))


def test06_biased_plane_weight_is_caught(room, room_reference):
    """The test can fail: a 10 % error in the weight (e.g. a wrong constant) is detected."""
    from baselines.photon_planes import AnalyticPhotonPlanes

    class Wrong(AnalyticPhotonPlanes):
        def hit_factor(self, planes, hits, setup, counts, rng):
            return 1.10 * super().hit_factor(planes, hits, setup, counts, rng)

    from harness.registry import get_method
    imgs = []
    for k in range(16):
        imgs.append(Wrong(samples_per_pass=256, compiled=False).render(room, Budget(samples=256), seed=5000 + k)
                    .image.astype(np.float64))
    ok, p, z = _pass_ztest(imgs, *room_reference, 16)
    assert not ok, p


@pytest.mark.parametrize("scene_name", ["pp_grazing", "pp_dense"])
def test07_other_scenes_vs_mitsuba(scene_name):
    from harness.references import render_reference
    from transport.scene import load_scene
    params = {"width": RES, "height": RES}
    ref = render_reference(SCENES / f"{scene_name}.xml", spp=REF_SPP, passes=16, seed=7, variant="rgb",
                           integrator=REF_INTEGRATOR, params=params)
    scene = load_scene(SCENES / f"{scene_name}.xml", params=params)
    for name in ("pp_smis_all_k2", "pp_dmis"):
        imgs = _independent_renders(name, scene, seed=9)
        ok, p, z = _pass_ztest(imgs, np.asarray(ref.image, np.float64), np.asarray(ref.variance, np.float64), 16)
        assert ok, (scene_name, name, p, np.round(z[..., 0], 2))


# ------------------------------------------------------------------------------------------------
# 3. Stiff cases: hand-built scenes (no Mitsuba), no NaN/Inf
# ------------------------------------------------------------------------------------------------

def _hand_scene(*, ul=0.5, vl=0.5, sigma_t=0.5, res=16, look_y=1.0, cam_y=1.0):
    """A 2 × 2 floor at y = 0, a light facing down at y = 2, the camera looking at the light column."""
    from transport.rays import Tracer
    o = np.array([-ul / 2, 2.0, -vl / 2])
    u, v = np.array([1.0, 0, 0]), np.array([0, 0, 1.0])
    light = RectLight(emitter=0, origin=o, u=u, v=v, u_len=ul, v_len=vl, normal=np.cross(u, v),
                      radiance=np.array([5.0, 5.0, 5.0]))
    floor = np.array([[-2, 0, -2], [2, 0, -2], [2, 0, 2], [-2, 0, 2]], float)
    lq = np.array([o, o + u * ul, o + u * ul + v * vl, o + v * vl])
    V = np.concatenate([floor, lq])
    F = np.array([[0, 1, 2], [0, 2, 3], [4, 5, 6], [4, 6, 7]])
    fwd = np.array([0.0, look_y - cam_y, -3.0])
    fwd /= np.linalg.norm(fwd)
    up0 = np.array([0.0, 1.0, 0.0])
    left = np.cross(up0, fwd)
    left /= np.linalg.norm(left)
    up = np.cross(fwd, left)
    T = np.eye(4)
    T[:3, 0], T[:3, 1], T[:3, 2], T[:3, 3] = left, up, fwd, [0.0, cam_y, 2.0]
    med = HomogeneousMedium(id="m", sigma_t=np.full(3, float(sigma_t)), albedo=np.full(3, 0.8))
    return SimpleNamespace(path="hand-built", camera=Camera(to_world=T, x_fov=60.0, width=res, height=res, medium=0),
                           tracer=Tracer(V, F), rect_lights=[light], emitters=[object()], media=[med],
                           vertices64=V, vertices=V.astype(np.float32), faces=F)


ALL_PLANE_METHODS = ["pp_analytic", "pp_ualpha", "pp_dmis", "pp_smis_jacobian_k2", "pp_smis_jacobian_k4",
                     "pp_smis_all_k2", "pp_smis_all_k4"]


@pytest.mark.parametrize("case", ["aspect_1_100", "sigma_zero", "sigma_tiny", "sigma_large", "grazing_view"])
def test08_stiff_scenes_finite(case):
    kw = {"aspect_1_100": dict(ul=2.0, vl=0.02), "sigma_zero": dict(sigma_t=0.0),
          "sigma_tiny": dict(sigma_t=1e-12), "sigma_large": dict(sigma_t=60.0),
          "grazing_view": dict(cam_y=1.999, look_y=1.999)}[case]
    scene = _hand_scene(**kw)
    for name in ALL_PLANE_METHODS:
        r = _method(name, samples_per_pass=256).render(scene, Budget(samples=512), seed=1)
        assert r.counters.get("nonfinite_pixels", 0) == 0, (case, name)
        assert np.all(np.isfinite(r.image)) and np.all(r.image >= 0), (case, name)
        if case == "sigma_zero":      # σs = σt·albedo = 0: planes are hit, nothing scatters
            assert r.counters["plane_hits"] > 0 and r.image.max() == 0, (case, name)
        elif case == "sigma_large":   # every light path is >= 1 long: T <= e^-60, the image is ~0
            assert r.counters["plane_hits"] > 0 and r.image.max() < 1e-20, (case, name)
        else:
            assert r.counters["plane_hits"] > 0 and r.image.max() > 0, (case, name)


def _hand_medium_scene(medium: str, res: int):
    """The hand-built scene with a chromatic medium, an HG medium or a second light."""
    scene = _hand_scene(res=res)
    if medium == "two_lights":
        o2 = np.array([0.4, 1.7, -0.6])
        u2, v2 = np.array([0.0, 0.0, 1.0]), np.array([1.0, 0.0, 0.0])     # u2 × v2 = -y: faces down
        scene.rect_lights = scene.rect_lights + [RectLight(emitter=1, origin=o2, u=u2, v=v2, u_len=0.3, v_len=0.15,
                                                           normal=np.cross(u2, v2),
                                                           radiance=np.array([12.0, 4.0, 1.0]))]
        scene.emitters = [object(), object()]
    elif medium == "chromatic":
        scene.media = [HomogeneousMedium(id="m", sigma_t=np.array([0.3, 0.8, 1.6]),
                                         albedo=np.array([0.9, 0.7, 0.5]))]
    else:
        scene.media = [HomogeneousMedium(id="m", sigma_t=np.full(3, 0.6), albedo=np.full(3, 0.9), g=0.6,
                                         phase="hg")]
    return scene


@pytest.mark.parametrize("medium", ["chromatic", "hg", "two_lights"])
def test08b_medium_variants_planes_vs_bruteforce(medium):
    """σt = (0.3, 0.8, 1.6) — the per-channel path (T_c(t)/T̄(t), σ̄ = min σt) —, a
    Henyey–Greenstein phase (g = 0.6) and two lights of different size and colour (uniform light
    selection): photon planes against the brute force."""
    scene = _hand_medium_scene(medium, res=16)
    bf = _method("ss_bruteforce", samples_scale=1.0, samples_per_pass=32).render(scene, Budget(samples=512), seed=3)
    for name in ("pp_smis_all_k2", "pp_dmis"):
        imgs = _independent_renders(name, scene, renders=16, planes=256, seed=21)
        ok, p, z = _pass_ztest(imgs, bf.image.astype(np.float64), bf.variance, 16)
        assert ok, (name, p)
        m = np.mean(imgs, axis=0).mean(axis=(0, 1))
        if medium == "chromatic":
            assert m[0] > m[1] > m[2] > 0      # red has the least extinction: brightest in this view


def _single_plane_setup(omega_l, alpha_u=0.3, kind=UALPHA):
    ul = vl = 1.0
    lights = LightArrays(origin=np.zeros((1, 3)), u=np.array([[1.0, 0, 0]]), v=np.array([[0, 1.0, 0]]),
                         n=np.array([[0, 0, 1.0]]), ul=np.array([ul]), vl=np.array([vl]),
                         radiance=np.ones((1, 3)))
    med = MediumParams(sigma_t=np.full(3, 0.5), sigma_s=np.full(3, 0.4), g=0.0, phase="isotropic",
                       sigma_bar=0.5, sigma_uv=0.5, length_cap=100.0)
    a = np.pi * alpha_u
    ehat = np.array([np.cos(a), np.sin(a), 0.0])
    x0 = np.array([0.5, 0.5])
    s_m, s_p = chord_through(x0[None], ehat[None, :2], ul, vl)
    origin = np.array([*(x0 - ehat[:2] * s_m[0]), 0.0])
    L = s_m[0] + s_p[0]
    omega_l = np.asarray(omega_l, float) / np.linalg.norm(omega_l)
    planes = PlaneSet(kind=np.array([kind], np.int8), light=np.zeros(1, np.int32), origin=origin[None],
                      e0=(ehat * L)[None], e1=(omega_l * 10.0)[None], len0=np.array([L]), len1=np.array([10.0]),
                      omega_l=omega_l[None], t_uv=np.zeros(1), alpha_u=np.array([alpha_u]))
    return planes, PhotonPlaneSetup(lights=lights, medium=med, bbox=(np.full(3, -20.0), np.full(3, 20.0)))


def _view(dirs, c=np.array([0.5, -5.0, 2.0])):
    """A 'camera' with explicit ray directions (one pixel each) from centre c, near = 0."""
    dirs = np.asarray(dirs, float)
    dirs = dirs / np.linalg.norm(dirs, axis=1, keepdims=True)
    fwd = np.array([0.0, 1.0, 0.0])
    R = np.stack([np.array([-1.0, 0, 0]), np.array([0, 0, 1.0]), fwd], axis=1)
    P = len(dirs)
    return CameraView(c=c, R=R, tx=1e6, ty=1e6, width=P, height=1, o=np.repeat(c[None], P, 0), d=dirs,
                      near=np.zeros(P), tfar=np.full(P, 50.0), z_clip=1e-9)


class _NoOcclusion:
    def occluded(self, o, d, tmax):
        return np.zeros(len(o), bool)

    def occluded_between(self, p, ng_p, q, ng_q=None):
        return np.zeros(len(p), bool)


def test09a_raster_finds_every_hit(room):
    """Rasterised candidates find exactly the hits of the exhaustive (plane × ray) test."""
    from transport.photon_planes import camera_view, gather_planes, generate_planes, photon_plane_setup
    from transport.scene import load_scene
    scene = load_scene(SCENES / "pp_room.xml", params={"width": 24, "height": 20})
    setup = photon_plane_setup(scene)
    rng = np.random.default_rng(8)
    view = camera_view(scene, rng.random((24 * 20, 2)), setup.bbox)
    planes = generate_planes(setup.lights, setup.medium, {UALPHA: 150, UT: 30, VT: 30, UV: 40}, rng)
    found = {}
    for exhaustive in (False, True):
        pairs = []
        gather_planes(planes, setup.lights, view, _NoOcclusion(),
                      lambda h: pairs.append(h.plane * 10_000 + h.pixel), exhaustive=exhaustive)
        found[exhaustive] = np.sort(np.concatenate(pairs))
    assert len(found[True]) > 1000
    np.testing.assert_array_equal(found[False], found[True])


def test09_ray_parallel_to_plane():
    """A plane containing the x axis and ω_l ∝ (0, 1, -1) (α = 0); camera rays exactly in the plane
    (J = 0) give no hit, rays at 1e-9 rad from it give a finite contribution."""
    planes, setup = _single_plane_setup([0.0, 1.0, -1.0], alpha_u=0.0)
    c = np.array([0.5, 0.5 - 5.0, 5.0])          # on the plane: (0.5, 0.5, 0) + 5·(0, -1, 1)
    d_par = np.array([0.0, 1.0, -1.0])           # within the plane
    tilt = np.array([0.0, 1.0, 1.0]) / np.sqrt(2.0)
    dirs = [d_par, d_par / np.sqrt(2.0) + 1e-9 * tilt, [0.0, 1.0, -0.2]]
    view = _view(dirs, c=c)
    view.width, view.height, view.tx, view.ty = 1, 3, 1e6, 1e6
    counts = {UALPHA: 1}
    for name in ALL_PLANE_METHODS:
        if name == "pp_dmis":
            continue
        m = _method(name)
        img = m.gather_image(planes, setup, view, _NoOcclusion(), counts, np.random.default_rng(0),
                                 exhaustive=True)
        assert np.all(np.isfinite(img)), name
        assert img[0].max() == 0.0, name           # exactly parallel: no intersection


def test10_grazing_planes_finite():
    """ω_l at 1e-9 from the light's plane (and the UT/VT/UV families) give finite factors."""
    from baselines.photon_planes import DiscreteMISPhotonPlanes
    rng = np.random.default_rng(4)
    dirs = _random_unit(rng, 400)
    dirs[:, 2] = np.abs(dirs[:, 2]) + 0.05       # towards the light's side (z > 0)
    for kind in (UALPHA, UT, VT, UV):
        planes, setup = _single_plane_setup([1.0, 0.3, 1e-9], kind=kind)
        if kind == UT:
            planes.e0 = np.array([[1.0, 0, 0]])
        if kind == VT:
            planes.e0 = np.array([[0, 1.0, 0]])
        if kind == UV:
            planes.origin = planes.omega_l * 0.2
            planes.e0, planes.e1 = np.array([[1.0, 0, 0]]), np.array([[0, 1.0, 0]])
            planes.len0, planes.len1, planes.t_uv = np.ones(1), np.ones(1), np.array([0.2])
        c = np.array([0.5, 0.5, 3.0])
        view = _view(-dirs, c=c)
        view.width, view.height = 1, len(dirs)
        names = ["pp_dmis"] if kind != UALPHA else [n for n in ALL_PLANE_METHODS if n != "pp_dmis"]
        for name in names:
            m = _method(name)
            counts = {UT: 1, VT: 1, UV: 1} if isinstance(m, DiscreteMISPhotonPlanes) else {UALPHA: 1}
            img = m.gather_image(planes, setup, view, _NoOcclusion(), counts, np.random.default_rng(0),
                                 exhaustive=True)
            assert np.all(np.isfinite(img)), (kind, name)
            assert img.max() > 0, (kind, name)          # the rays do hit the plane


def test10b_grazing_plane_is_shadowed():
    """A plane at cos θ_l = 1e-5 from the light's plane, an occluder between the light and the hit:
    the shadow test must still see the occluder (the light-end offset, 1.8e-4/cos θ_l = 18 along the
    ray by the tracer's rule, is capped at half the segment), and without the occluder the hit is
    lit. (An occluder in the half of such a segment next to the light is missed: planes that
    grazing occur with probability (2·offset/t)² ≈ 1e-7.)"""
    from transport.rays import Tracer
    planes, setup = _single_plane_setup([1.0, 0.0, 1e-5], alpha_u=0.5)      # chord along v, ω_l ≈ +x
    c = np.array([2.5, 0.5, 3.0])
    view = _view([[0.0, 0.0, -1.0]], c=c)
    light = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], float)
    wall = np.array([[2.0, -1, -1], [2.0, 2, -1], [2.0, 2, 1], [2.0, -1, 1]], float)   # 0.5 from the hit
    F = np.array([[0, 1, 2], [0, 2, 3]])
    lit = {}
    for name, V, Fs in (("occluded", np.concatenate([light, wall]), np.concatenate([F, F + 4])),
                        ("open", light, F)):
        img = _method("pp_ualpha").gather_image(planes, setup, view, Tracer(V, Fs), {UALPHA: 1},
                                                np.random.default_rng(0), exhaustive=True)
        lit[name] = float(img.max())
    assert lit["open"] > 0 and lit["occluded"] == 0.0, lit


# ------------------------------------------------------------------------------------------------
# 4. Media helpers and input validation
# ------------------------------------------------------------------------------------------------

def test11_truncated_exponential_chi2():
    """Chi-square test of the truncated exponential sampler against its pdf (false alarm 1e-3)."""
    from scipy import stats
    rng = np.random.default_rng(5)
    for sigma in (0.0, 1e-9, 0.7, 40.0):
        tmax = 2.0
        t = sample_truncated_exponential(sigma, rng.random(200_000), np.full(200_000, tmax))
        assert np.all((t >= 0) & (t < tmax))
        edges = np.linspace(0, tmax, 41)
        if sigma >= 40:
            edges = np.linspace(0, 0.2, 41)
        mid = np.linspace(edges[0], edges[-1], 40 * 64 + 1)
        pdf = truncated_exponential_pdf(sigma, mid, tmax)
        cdf = np.concatenate([[0], np.cumsum((pdf[1:] + pdf[:-1]) / 2 * np.diff(mid))])
        expected = np.diff(np.interp(edges, mid, cdf)) * len(t)
        observed = np.histogram(t, bins=edges)[0]
        keep = expected > 5
        chi2 = ((observed[keep] - expected[keep]) ** 2 / expected[keep]).sum()
        assert chi2 < stats.chi2.ppf(0.999, keep.sum()), (sigma, chi2)


def test12_hg_sampling_matches_pdf():
    """HG: the pdf integrates to one, and the sampled mean cosine equals g (z-test, 5e-5 false alarm)."""
    mu = np.linspace(-1, 1, 200_001)
    rng = np.random.default_rng(6)
    d_in = _random_unit(rng, 100_000)
    for g in (-0.6, 0.0, 0.3, 0.9):
        f = hg_phase(mu, g) * 2 * np.pi
        assert abs(np.trapezoid(f, mu) - 1.0) < 1e-5
        wo = sample_hg(d_in, g, rng.random((len(d_in), 2)))
        c = np.einsum("ij,ij->i", wo, d_in)
        z = (c.mean() - g) / (c.std() / np.sqrt(len(c)))
        assert abs(z) < 4.0, (g, c.mean())
    np.testing.assert_allclose(transmittance(np.array([0.0, 1.0, 2.0]), np.array([0.0, np.inf, 1.0])),
                               [[1, 1, 1], [1, 0, 0], [1, np.exp(-1), np.exp(-2)]])


def test13_bad_input_messages():
    with pytest.raises(ValueError, match="pp_dmis needs at least 3 planes per pass"):
        _method("pp_dmis").plane_counts(2)
    with pytest.raises(ValueError, match='"k" must be an integer >= 1'):
        _method("pp_smis_all_k2", k=0)
    with pytest.raises(ValueError, match="Henyey-Greenstein g must be in"):
        hg_phase(np.zeros(2), 1.0)
    scene = _hand_scene()
    scene.camera.medium = -1
    with pytest.raises(SceneError, match="photon planes need the camera inside a homogeneous medium"):
        _method("pp_analytic").render(scene, Budget(samples=16))
    scene = _hand_scene()
    scene.emitters = [object(), object()]
    with pytest.raises(SceneError, match="photon planes support parallelogram area lights only"):
        _method("pp_ualpha").render(scene, Budget(samples=16))


def test14_registration():
    from harness.registry import methods_for
    names = {m.name for m in methods_for("photon_planes")}
    assert {"pp_analytic", "pp_ualpha", "pp_dmis", "pp_smis_jacobian_k2", "pp_smis_jacobian_k4",
            "pp_smis_all_k2", "pp_smis_all_k4", "ss_bruteforce"} <= names
    for m in methods_for("photon_planes"):
        assert m.requires == frozenset({"medium", "rect_light"})
        if m.role == "ours":
            assert m.baseline_of == ("pp_analytic_1spp" if m.name.endswith("_1spp") else "pp_analytic")
        assert m.name.endswith("_1spp") == m.make().one_spp if m.name.startswith("pp_") else True
        assert getattr(m.make(), "sample_unit") in ("planes", "spp")


# ------------------------------------------------------------------------------------------------
# 5. The compiled gatherer (transport.photon_planes.gather_kernel) against the numpy path
# ------------------------------------------------------------------------------------------------

def _compiled_vs_numpy(scene, name, *, planes=1024, res_seed=8, **opts):
    from transport.photon_planes import camera_view, generate_planes, photon_plane_setup
    setup = photon_plane_setup(scene)
    W, H = scene.camera.width, scene.camera.height
    view = camera_view(scene, np.random.default_rng(res_seed).random((W * H, 2)), setup.bbox)
    m = _method(name, **opts)
    counts = m.plane_counts(planes)
    pl = generate_planes(setup.lights, setup.medium, counts, np.random.default_rng(res_seed + 1))
    out = {}
    for compiled in (False, True):
        m.compiled = compiled
        c = {}
        out[compiled] = (m.gather_image(pl, setup, view, scene.tracer, counts, np.random.default_rng(0),
                                        counters=c), c)
    return out


@pytest.mark.parametrize("scene_name", ["pp_room", "pp_grazing", "pp_dense"])
def test15_compiled_gather_matches_numpy(scene_name):
    """Same candidates, same hits and the same image (to 1e-9 of the image maximum) from the fused
    kernel as from gather_planes + hit_factor + embreex shadow rays, for every stratified method."""
    from transport.scene import load_scene
    scene = load_scene(SCENES / f"{scene_name}.xml", params={"width": 40, "height": 36})
    for name in ALL_PLANE_METHODS:
        out = _compiled_vs_numpy(scene, name)
        (a, ca), (b, cb) = out[False], out[True]
        assert ca["plane_hits"] == cb["plane_hits"] > 10_000, name
        assert ca["candidates"] == cb["candidates"], name
        assert cb["visible_hits"] < cb["plane_hits"] or scene_name == "pp_grazing", name   # occluders matter
        assert a.max() > 0 and np.all(np.isfinite(b)), name
        np.testing.assert_allclose(b, a, rtol=0, atol=1e-9 * a.max(), err_msg=name)


@pytest.mark.parametrize("medium", ["chromatic", "hg", "two_lights"])
def test15b_compiled_gather_matches_numpy_media(medium):
    """The per-channel, HG and multi-light colour paths of the kernel (hand-built scene)."""
    scene = _hand_medium_scene(medium, res=24)
    for name in ALL_PLANE_METHODS:
        (a, ca), (b, cb) = _compiled_vs_numpy(scene, name, planes=512).values()
        assert ca["plane_hits"] == cb["plane_hits"] > 1000, name
        assert a.max() > 0, name
        np.testing.assert_allclose(b, a, rtol=0, atol=1e-9 * a.max(), err_msg=(medium, name))
        if medium == "chromatic":
            assert len(np.unique(np.round(b.sum(axis=0), 12))) == 3


def test16_compiled_threads_give_the_same_image(room):
    """Rows are interleaved over threads, each pixel written by one thread: bitwise the same image."""
    from baselines.photon_planes import DiscreteMISWeight
    from estimators.photon_planes import SMISWeight
    from transport.photon_planes import camera_view, gather_planes_compiled, generate_planes, photon_plane_setup
    setup = photon_plane_setup(room)
    view = camera_view(room, np.random.default_rng(2).random((RES * RES, 2)), setup.bbox)
    for counts, spec in (({UALPHA: 600}, SMISWeight(4, True)),
                         ({UT: 200, VT: 200, UV: 200}, DiscreteMISWeight(200, 200, 200))):
        planes = generate_planes(setup.lights, setup.medium, counts, np.random.default_rng(3))
        imgs = [gather_planes_compiled(planes, setup, view, spec, 600.0, threads=t) for t in (1, 2, 5)]
        assert imgs[0].max() > 0
        for img in imgs[1:]:
            np.testing.assert_array_equal(img, imgs[0])


# Gathers once with every registered compiled weight in a fresh process and prints, per weight,
# the gather kernel's signatures loaded from numba's disk cache and those compiled.
_CACHE_PROBE = """
import json
import numpy as np
from baselines.photon_planes import AnalyticWeight, DiscreteMISWeight, UAlphaWeight
from estimators.photon_planes import SMISWeight
from transport.photon_planes import (UALPHA, UT, UV, VT, camera_view, gather_planes_compiled,
                                     generate_planes, photon_plane_setup)
from transport.photon_planes.gather_kernel import gather_planes_kernel
from transport.scene import load_scene
scene = load_scene("scenes/photon_planes/pp_room.xml", params={"width": 8, "height": 8})
setup = photon_plane_setup(scene)
view = camera_view(scene, np.random.default_rng(0).random((64, 2)), setup.bbox)
out = {}
for counts, spec in (({UALPHA: 8}, UAlphaWeight()), ({UALPHA: 8}, AnalyticWeight()),
                     ({UT: 3, VT: 3, UV: 2}, DiscreteMISWeight(3, 3, 2)),
                     ({UALPHA: 8}, SMISWeight(2, True))):
    planes = generate_planes(setup.lights, setup.medium, counts, np.random.default_rng(1))
    before_hits = sum(gather_planes_kernel.stats.cache_hits.values())
    before_misses = sum(gather_planes_kernel.stats.cache_misses.values())
    gather_planes_compiled(planes, setup, view, spec, 8.0, threads=1)
    out[type(spec).__name__] = [sum(gather_planes_kernel.stats.cache_hits.values()) - before_hits,
                                sum(gather_planes_kernel.stats.cache_misses.values()) - before_misses]
print(json.dumps(out))
"""


def test16b_weight_dispatch_is_explicit_and_cached_across_processes():
    """Every method's weight record is found in the explicit table (an unregistered record is a
    one-line ValueError, and cannot be registered twice), and a fresh process loads each record's
    gather kernel from numba's disk cache instead of compiling it (a probe that had to compile,
    on a cold cache, is run again: the second must not)."""
    import json
    import subprocess
    import sys
    from typing import NamedTuple

    from baselines.photon_planes import DiscreteMISWeight, UAlphaWeight
    from estimators.photon_planes import SMISWeight
    from transport.photon_planes.weights import compiled_weight, no_plane_state, no_scratch, weight_functions
    assert weight_functions(DiscreteMISWeight(1, 1, 1)).handles_uv
    assert not weight_functions(SMISWeight(2, True)).handles_uv

    class Unregistered(NamedTuple):
        k: int

    with pytest.raises(ValueError, match="Unregistered is not a registered compiled plane weight"):
        weight_functions(Unregistered(1))
    with pytest.raises(ValueError, match="the plane weight UAlphaWeight is registered twice"):
        compiled_weight(UAlphaWeight, scratch=no_scratch, per_plane=no_plane_state, per_hit=None)

    def probe():
        done = subprocess.run([sys.executable, "-c", _CACHE_PROBE], cwd=ROOT, capture_output=True, text=True,
                              check=True, timeout=900)
        return json.loads(done.stdout.splitlines()[-1])

    run = probe()
    if any(misses for _, misses in run.values()):      # a cold cache: this probe filled it
        run = probe()
    assert set(run) == {"UAlphaWeight", "AnalyticWeight", "DiscreteMISWeight", "SMISWeight"}
    for name, (hits, misses) in run.items():
        assert (hits, misses) == (1, 0), (name, run)


def _visibility_both_ways(tracer, tris, planes, lights, view, exhaustive=True):
    """All hits (no occlusion), then embreex's _occluded and the in-plane envelope test."""
    from transport.photon_planes import gather_planes
    from transport.photon_planes.gather import _occluded, _shadow_offsets
    from transport.photon_planes.visibility_kernels import occluded_chord_hits
    from transport.rays import SHADOW_EPSILON
    hs = []
    gather_planes(planes, lights, view, _NoOcclusion(), hs.append, exhaustive=exhaustive)
    pl = np.concatenate([h.plane for h in hs])
    order = np.argsort(pl, kind="stable")
    pl = pl[order]
    aa, bb = (np.concatenate([getattr(h, k) for h in hs])[order] for k in ("a", "b"))
    t_ph = np.concatenate([h.t_ph for h in hs])[order]
    p_hit = np.concatenate([h.p_hit for h in hs])[order]
    off = _shadow_offsets(planes, lights)
    emb = _occluded(tracer, planes, pl, p_hit, aa, bb, t_ph, off, None, lights)
    env = np.zeros(len(pl), bool)
    occluded_chord_hits(np.ascontiguousarray(tris, np.float64), planes.origin, planes.e0, planes.e1, planes.len1,
                        off, pl.astype(np.int64), aa, t_ph, SHADOW_EPSILON, env)
    return emb, env


def test17_in_plane_visibility_matches_embreex(room):
    """The lower-envelope shadow test against embreex shadow rays (_occluded) on every hit of 1500
    chord planes in the room (64 × 48 rays): they differ only where float32 (Embree) and float64
    disagree, i.e. a shadow ray within rounding of a triangle edge — measured: 0 of 286,015 hits
    (14 % of them occluded);
    allowed: 1e-4 of the hits."""
    from transport.photon_planes import camera_view, generate_planes, photon_plane_setup
    from transport.scene import load_scene
    scene = load_scene(SCENES / "pp_room.xml", params={"width": 64, "height": 48})
    setup = photon_plane_setup(scene)
    view = camera_view(scene, np.random.default_rng(4).random((64 * 48, 2)), setup.bbox)
    planes = generate_planes(setup.lights, setup.medium, {UALPHA: 1000, UT: 250, VT: 250}, np.random.default_rng(6))
    emb, env = _visibility_both_ways(scene.tracer, setup.triangles, planes, setup.lights, view, exhaustive=False)
    assert len(emb) > 200_000
    assert 0.05 < emb.mean() < 0.95          # both outcomes occur: the test can fail
    assert np.count_nonzero(emb != env) <= 1e-4 * len(emb), (np.count_nonzero(emb != env), len(emb))


def test17b_uv_visibility_matches_embreex(room):
    """UV planes: the kernel's float64 shadow rays (triangles culled by the plane's prism) against
    Tracer.occluded_between on every hit of 5000 UV planes in the room (64 × 48 rays) — measured:
    0 of 141,466 hits differ (9 % occluded); allowed: 1e-4 of the hits."""
    from transport.photon_planes import camera_view, gather_planes, generate_planes, photon_plane_setup
    from transport.photon_planes.gather import _light_point
    from transport.photon_planes.visibility_kernels import occluded_uv_hits
    from transport.rays import RAY_EPSILON, SHADOW_EPSILON
    from transport.scene import load_scene
    scene = load_scene(SCENES / "pp_room.xml", params={"width": 64, "height": 48})
    setup = photon_plane_setup(scene)
    view = camera_view(scene, np.random.default_rng(4).random((64 * 48, 2)), setup.bbox)
    planes = generate_planes(setup.lights, setup.medium, {UV: 5000}, np.random.default_rng(7))
    hs = []
    gather_planes(planes, setup.lights, view, _NoOcclusion(), hs.append)
    pl = np.concatenate([h.plane for h in hs])
    p_hit = np.concatenate([h.p_hit for h in hs])
    p_light = _light_point(planes, pl, np.concatenate([h.a for h in hs]), np.concatenate([h.b for h in hs]))
    L = setup.lights
    emb = scene.tracer.occluded_between(p_hit, None, p_light, L.n[planes.light[pl]])
    ker = np.zeros(len(pl), bool)
    occluded_uv_hits(setup.triangles, planes.origin, planes.e0, planes.e1, planes.omega_l, planes.t_uv, L.n,
                     planes.light.astype(np.int64), pl.astype(np.int64), p_hit, p_light, RAY_EPSILON,
                     SHADOW_EPSILON, ker)
    assert len(pl) > 100_000
    assert 0.02 < emb.mean() < 0.98
    assert np.count_nonzero(emb != ker) <= 1e-4 * len(pl), (np.count_nonzero(emb != ker), len(pl))


@pytest.mark.parametrize("case", ["grazing", "sliver", "near_light_occluder", "open"])
def test17c_in_plane_visibility_special_cases(case):
    """Hand-built planes: a grazing plane (the light-end offset capped at half the segment), an
    occluder 1e-3 from the light (it shadows short segments only: for long ones it lies within the
    light-end offset and is ignored), the same with an occluder behind it (the envelope's scan
    fallback must see that one), no occluder. Envelope and embreex agree on every hit, and both
    outcomes occur where expected."""
    from transport.rays import Tracer
    light = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], float)
    F = np.array([[0, 1, 2], [0, 2, 3]])
    if case == "grazing":
        planes, setup = _single_plane_setup([1.0, 0.0, 1e-5], alpha_u=0.5)
        wall = np.array([[2.0, -1, -1], [2.0, 2, -1], [2.0, 2, 1], [2.0, -1, 1]], float)
        V, Fs = np.concatenate([light, wall]), np.concatenate([F, F + 4])
        c = np.array([2.5, 0.5, 3.0])
    else:
        planes, setup = _single_plane_setup([0.2, 0.1, 1.0], alpha_u=0.3)
        # a sliver 1e-3 above the light (inside the offset of long segments) over part of the chord,
        # and a half-plane occluder at z = 2
        sliver = np.array([[-1, -1, 1e-3], [0.5, -1, 1e-3], [0.5, 2, 1e-3], [-1, 2, 1e-3]], float)
        block = np.array([[-1, -1, 2.0], [0.6, -1, 2.0], [0.6, 3, 2.0], [-1, 3, 2.0]], float)
        parts = [light] + {"sliver": [sliver], "near_light_occluder": [sliver, block], "open": []}[case]
        V = np.concatenate(parts)
        Fs = np.concatenate([F + 4 * i for i in range(len(parts))])
        c = np.array([0.5, -6.0, 4.0])
    rng = np.random.default_rng(9)
    tgt = planes.origin[0] + rng.random((4000, 1)) * planes.e0[0] + rng.random((4000, 1)) * planes.e1[0] * 0.5
    view = _view(tgt - c, c=c)
    tris = np.asarray(V, np.float32)[Fs].astype(np.float64)
    emb, env = _visibility_both_ways(Tracer(V, Fs), tris, planes, setup.lights, view)
    assert len(emb) == 4000
    np.testing.assert_array_equal(env, emb)
    if case == "open":
        assert not emb.any()
    else:
        assert 0.05 < emb.mean() < 0.95



# ------------------------------------------------------------------------------------------------
# 7. 1-spp mode, Mitsuba checks of HG / chromatic / two-light media, heavy-tail diagnostics
# ------------------------------------------------------------------------------------------------

SEED_ALPHA = 0.01         # family false-alarm rate of each seed t-test (whole-image mean; blocks)
SEED_RENDERS = 16
LOW = RES // 2            # seed tests render at 16²; the 32² references are box-downsampled to it


def _downsample(ref, ref_var):
    """A 32² box-filtered reference as the 16² one: 2 × 2 pixel means (variances / 16)."""
    H, W, C = ref.shape
    r = ref.reshape(H // 2, 2, W // 2, 2, C).mean(axis=(1, 3))
    v = ref_var.reshape(H // 2, 2, W // 2, 2, C).sum(axis=(1, 3)) / 16.0
    return r, v


def _seed_renders(name, scene, *, planes, seed, **opts):
    """``SEED_RENDERS`` independent renders (seeds ``seed·1000 + k``) of ``planes`` planes each."""
    m = _method(name, samples_per_pass=min(planes, 4096), **opts)
    out, counters = [], []
    for k in range(SEED_RENDERS):
        r = m.render(scene, Budget(samples=planes), seed=seed * 1000 + k)
        assert r.counters.get("nonfinite_pixels", 0) == 0
        out.append(r.image.astype(np.float64))
        counters.append(r.counters)
    return np.array(out), counters


def _seed_check(imgs, ref, ref_var):
    """Seed t-tests (``harness.stats.seed_ttest``): per-channel whole-image mean and 8 × 8 blocks,
    and the twin: the same renders times 1.02 (a light 2 % too bright, by linearity in L_e)."""
    from harness.stats import seed_ttest
    return seed_ttest(imgs, ref, ref_var), seed_ttest(imgs * 1.02, ref, ref_var)


@pytest.fixture(scope="module")
def mixed():
    from harness.references import render_reference
    from transport.scene import load_scene
    ref = render_reference(SCENES / "pp_mixed.xml", spp=REF_SPP, passes=16, seed=7, variant="rgb",
                           integrator=REF_INTEGRATOR, params={"width": RES, "height": RES})
    scene = load_scene(SCENES / "pp_mixed.xml", params={"width": LOW, "height": LOW})
    return (scene, *_downsample(np.asarray(ref.image, np.float64), np.asarray(ref.variance, np.float64)))


def test22_mixed_scene_is_what_it_claims(mixed):
    """pp_mixed has a chromatic σt, an HG phase and two lights of different colour."""
    from transport.photon_planes import photon_plane_setup
    setup = photon_plane_setup(mixed[0])
    np.testing.assert_allclose(setup.medium.sigma_t, [0.3, 0.8, 1.6], rtol=1e-6)
    assert setup.medium.phase == "hg" and abs(setup.medium.g - 0.3) < 1e-6
    assert len(setup.lights) == 2 and not np.allclose(setup.lights.radiance[0], setup.lights.radiance[1])


def test23_hg_chromatic_two_lights_vs_mitsuba(mixed):
    """Photon planes (SMIS-all, k = 2) on pp_mixed (chromatic σt, HG g = 0.3, two lights) against
    stock Mitsuba ``volpath`` max_depth 2: seed t-tests over 16 renders of 61,440 planes, family
    rate 0.01 each; the 2 % twin must fail the whole-image test at the same budget."""
    scene, ref, ref_var = mixed
    imgs, _ = _seed_renders("pp_smis_all_k2", scene, planes=61440, seed=31)
    res, twin = _seed_check(imgs, ref, ref_var)
    assert res.p_mean >= SEED_ALPHA and res.p_block >= SEED_ALPHA, res
    assert twin.p_mean < SEED_ALPHA, ("2 % twin not caught", twin)


@pytest.fixture(scope="module")
def room_low(room_reference):
    from transport.scene import load_scene
    return (load_scene(SCENES / "pp_room.xml", params={"width": LOW, "height": LOW}),
            *_downsample(*room_reference))


def test24_one_spp_mode_unbiased_across_seeds(room_low):
    """1-spp mode (all planes of a render against one camera ray per pixel, as the authors' code
    renders Fig. 11), pp_analytic: unbiased across 16 seeds of 24,576 planes against Mitsuba; the
    2 % twin fails. Within a render the passes share the rays: ``camera_rays_per_pixel`` is 1."""
    scene, ref, ref_var = room_low
    imgs, counters = _seed_renders("pp_analytic_1spp", scene, planes=24576, seed=41)
    assert all(c["camera_rays_per_pixel"] == 1 for c in counters)
    res, twin = _seed_check(imgs, ref, ref_var)
    assert res.p_mean >= SEED_ALPHA and res.p_block >= SEED_ALPHA, res
    assert twin.p_mean < SEED_ALPHA, ("2 % twin not caught", twin)


def test24b_one_spp_mode_options(room):
    """1-spp mode reports one camera ray per pixel and no pass variance; seed for seed it differs
    from pass-based mode (same planes, other camera rays); a bad option value is a one-line error."""
    from harness.registry import get_method
    one = get_method("pp_analytic_1spp").make(samples_per_pass=64)
    r = one.render(room, Budget(samples=128), seed=3)
    assert r.variance is None and r.counters["camera_rays_per_pixel"] == 1
    pass_based = get_method("pp_analytic").make(samples_per_pass=64).render(room, Budget(samples=128), seed=3)
    assert pass_based.counters["camera_rays_per_pixel"] == 2 and pass_based.variance is not None
    first_one = one.render(room, Budget(samples=64), seed=3).image
    first_pb = get_method("pp_analytic").make(samples_per_pass=64).render(room, Budget(samples=64), seed=3).image
    assert not np.array_equal(first_one, first_pb)
    with pytest.raises(ValueError, match="one_spp"):
        get_method("pp_analytic").make(one_spp="yes")


def test25_heavy_tail_flag_synthetic():
    """One huge contribution among many small ones is flagged; Gaussian and exponential ones are
    not; pass-by-pass accumulation gives the statistics of all contributions at once."""
    from transport.tail import TailAccumulator, heavy_tail_counters
    rng = np.random.default_rng(20)
    gauss = np.abs(rng.normal(10.0, 1.0, 4096))
    assert heavy_tail_counters(gauss)["heavy_tail"] == 0
    assert heavy_tail_counters(rng.exponential(1.0, 4096))["heavy_tail"] == 0
    assert heavy_tail_counters(rng.lognormal(0.0, 1.0, 4096))["heavy_tail"] == 0
    spike = np.concatenate([rng.uniform(0.5, 1.5, 4095), [1e6]])
    c = heavy_tail_counters(spike)
    assert c["heavy_tail"] == 1 and c["tail_max_share"] > 0.99
    # Pareto tails: index 1.2 (infinite variance, k = 0.83) is flagged by the shape fit, index 3
    # (k = 0.33, finite variance) is not
    c = heavy_tail_counters(rng.pareto(1.2, 40960) + 1.0)
    assert c["heavy_tail"] == 1 and c["tail_k"] > 0.7 and c["tail_max_share"] < 0.5
    c = heavy_tail_counters(rng.pareto(3.0, 40960) + 1.0)
    assert c["heavy_tail"] == 0 and 0.2 < c["tail_k"] < 0.5
    acc = TailAccumulator()
    for part in np.array_split(rng.permutation(spike), 37):
        acc.add(part)
    for k, v in heavy_tail_counters(spike).items():
        assert acc.counters()[k] == pytest.approx(v, rel=1e-12), k
    assert heavy_tail_counters(np.zeros(10))["heavy_tail"] == 0
    assert heavy_tail_counters(np.ones(10))["heavy_tail"] == 0       # too few planes to say


def test26_heavy_tail_counters_in_renders(room):
    """Every photon-plane render records the heavy-tail statistics; on the room they are light, and
    the per-plane contributions add up to the image's sum (compiled and numpy paths)."""
    for compiled in (True, False):
        r = _method("pp_analytic", samples_per_pass=256, compiled=compiled).render(room, Budget(samples=512), seed=2)
        c = r.counters
        assert c["tail_planes"] > 64 and c["heavy_tail"] == 0, c
        assert 0 < c["tail_max_share"] <= c["tail_top_share"] < 0.5
    from transport.photon_planes import camera_view, generate_planes, photon_plane_setup
    from harness.registry import get_method
    setup = photon_plane_setup(room)
    rng = np.random.default_rng(4)
    view = camera_view(room, rng.random((RES * RES, 2)), setup.bbox)
    planes = generate_planes(setup.lights, setup.medium, {UALPHA: 300}, rng)
    for compiled in (True, False):
        m = get_method("pp_smis_all_k2").make(compiled=compiled)
        sums = []
        img = m.gather_image(planes, setup, view, room.tracer, {UALPHA: 300}, np.random.default_rng(0),
                             plane_sums=sums)
        assert len(sums) == 1 and sums[0].shape == (300,)
        np.testing.assert_allclose(sums[0].sum(), img.sum(), rtol=1e-9)
