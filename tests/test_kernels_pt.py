"""The compiled path-tracing kernels (transport/kernels_pt.py) against the numpy implementation they
replaced (tests/pt_reference.py) on the parity scenes: whole path loops with the same rays and seeds
(every option of ``trace_paths``), NEE, BSDF sampling/evaluation in world space, surface
interactions, emitter sampling and camera rays, lane by lane.

Both sides use the same uniforms in the same order, so they agree to rounding (1e-9 relative); a
rounding difference could flip a discrete decision (Russian roulette, a lobe choice) only when a
uniform falls within ~1e-16 of a threshold, so at most ``MAX_FLIPS`` lanes per comparison may differ
(none did when this was written). A negative test shows the comparison detects a 2 % BSDF change."""
from __future__ import annotations

from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

import pt_reference as ref
from chi2 import uniform_p  # noqa: E402

from transport import integrator as I  # noqa: E402
from transport.kernels_pt import k_emitter_sample  # noqa: E402
from transport.scene import load_scene  # noqa: E402

SCENES = Path(__file__).resolve().parents[1] / "scenes" / "pt"
NAMES = ["cbox_diffuse", "glossy", "glass_mirror", "point_env"]
RES = 32
RTOL = 1e-9
MAX_FLIPS = 2


@pytest.fixture(scope="module")
def scenes():
    return {n: load_scene(SCENES / f"{n}.xml", params={"width": RES, "height": RES}) for n in NAMES}


def rows_close(a, b, what, rtol=RTOL, max_bad=MAX_FLIPS):
    a = np.asarray(a, np.float64).reshape(len(a), -1)
    b = np.asarray(b, np.float64).reshape(len(b), -1)
    assert a.shape == b.shape, what
    assert np.isfinite(a).all(), what
    err = np.abs(a - b) / np.maximum(np.abs(b), 1e-12)
    bad = (err > rtol).any(axis=1)
    assert bad.sum() <= max_bad, f"{what}: {bad.sum()} of {len(a)} lanes differ (worst {err.max():.3g})"


def camera(sc, seed=0, spp=1):
    pix = np.tile(np.arange(sc.width * sc.height), spp)
    return I.camera_rays(sc, pix, np.random.default_rng(seed))


def both_trace(sc, o, d, seed, **kw):
    st = I.PathStats()
    a = I.trace_paths(sc, o, d, np.random.default_rng(seed), stats=st, **kw)
    st_ref = SimpleNamespace(rays=0, invalid=0)
    b = ref.trace_paths(sc, o, d, np.random.default_rng(seed), stats=st_ref, **kw)
    return a, b, st, st_ref


def assert_paths_match(sc, what, spp):
    """Camera rays of ``sc`` through the compiled loop and the numpy reference: radiance rows
    equal, ray counts within the rounding flips, the same invalid count, a lit image. Returns
    the compiled side's stats."""
    o, d, tmax = camera(sc, 1, spp=spp)
    a, b, st, st_ref = both_trace(sc, o, d, 2, tmax=tmax)
    rows_close(a, b, f"{what} radiance")
    assert abs(st.rays - st_ref.rays) <= 8 * MAX_FLIPS and st.invalid == st_ref.invalid
    assert a.mean() > 0
    return st


@pytest.mark.parametrize("name", NAMES)
def test_trace_paths_matches_numpy(scenes, name):
    st = assert_paths_match(scenes[name], name, spp=2)
    assert 0 < st.embree_seconds


@pytest.mark.parametrize("name", ["cbox_diffuse", "glossy"])
def test_trace_paths_options_match_numpy(scenes, name):
    """Mid-path starts as path reuse uses them: throughput, depth, previous-vertex MIS state, η,
    skipped first emission, hidden emitters, other max_depth/rr_depth."""
    sc = scenes[name]
    rng = np.random.default_rng(5)
    o, d, tmax = camera(sc, 3)
    n = len(o)
    hit = sc.tracer.intersect(o, d, tmax)
    si = sc.surface_interaction(hit, o, d)
    k = np.flatnonzero(si.valid)
    wo, w, pdf, eta, delta, valid = I.sample_bsdf_world(sc, si.bsdf[k], si.ns[k], -d[k], rng.random(len(k)),
                                                        rng.random((len(k), 2)))
    k2 = np.flatnonzero(valid)
    kk = k[k2]
    from transport.rays import spawn_offset
    o2 = spawn_offset(si.p[kk], si.ng[kk], wo[k2])
    opts = [dict(beta0=w[k2] * 0.7, depth0=1, prev_p=si.p[kk], prev_pdf=pdf[k2], prev_delta=delta[k2],
                 eta0=eta[k2], skip_first_emission=True),
            dict(depth0=2, max_depth=5, rr_depth=2, prev_p=si.p[kk], prev_pdf=pdf[k2], prev_delta=delta[k2]),
            dict(hide_emitters=True, max_depth=3)]
    for i, kw in enumerate(opts):
        if i < 2:
            a, b, st, st_ref = both_trace(sc, o2, wo[k2], 10 + i, **kw)
        else:
            a, b, st, st_ref = both_trace(sc, o, d, 10 + i, tmax=tmax, **kw)
        rows_close(a, b, f"{name} options {i}")
        assert st.invalid == st_ref.invalid
    assert n > 0


def test_comparison_detects_a_changed_bsdf(scenes):
    """Negative test: a 2 % larger reflectance in the compiled table is seen by the comparison."""
    sc = load_scene(SCENES / "cbox_diffuse.xml", params={"width": 16, "height": 16})
    sc.kernel_data.table.params[: sc.kernel_data.table.n_scene, 0:3] *= 1.02
    o, d, tmax = camera(sc, 1, spp=2)
    a, b, _, _ = both_trace(sc, o, d, 2, tmax=tmax)
    with pytest.raises(AssertionError):
        rows_close(a, b, "perturbed")


def vertices(sc, seed):
    """Surface points from camera hits, as the path loop sees them."""
    o, d, tmax = camera(sc, seed)
    hit = sc.tracer.intersect(o, d, tmax)
    si = sc.surface_interaction(hit, o, d)
    k = np.flatnonzero(si.valid)
    return si, k, -d[k], hit, o, d


@pytest.mark.parametrize("name", NAMES)
def test_surface_interaction_matches_numpy(scenes, name):
    sc = scenes[name]
    o, d, tmax = camera(sc, 4)
    hit = sc.tracer.intersect(o, d, tmax)
    a, b = sc.surface_interaction(hit, o, d), ref.surface_interaction(sc, hit)
    for f in ("valid", "prim", "shape", "bsdf", "emitter"):
        np.testing.assert_array_equal(getattr(a, f), getattr(b, f), err_msg=f)
    for f in ("p", "ng", "ns"):
        rows_close(getattr(a, f)[a.valid], getattr(b, f)[b.valid], f"{name} {f}", 1e-12, 0)


@pytest.mark.parametrize("name", NAMES)
@pytest.mark.parametrize("mis", [True, False])
def test_shade_nee_matches_numpy(scenes, name, mis):
    sc = scenes[name]
    si, k, wi, *_ = vertices(sc, 6)
    rng = np.random.default_rng(7)
    u_sel, u2 = rng.random(len(k)), rng.random((len(k), 2))
    active = rng.random(len(k)) < 0.8
    args = (si.p[k], si.ng[k], si.ns[k], si.bsdf[k], wi, u_sel, u2)
    La, na = I.shade_nee(sc, *args, mis=mis, active=active)
    Lb, nb = ref.shade_nee(sc, *args, mis=mis, active=active)
    rows_close(La, Lb, f"{name} NEE")
    assert na == nb


@pytest.mark.parametrize("name", NAMES)
def test_bsdf_world_matches_numpy(scenes, name):
    sc = scenes[name]
    si, k, wi, *_ = vertices(sc, 8)
    rng = np.random.default_rng(9)
    u1, u2 = rng.random(len(k)), rng.random((len(k), 2))
    ids, ns = si.bsdf[k], si.ns[k]
    a = I.sample_bsdf_world(sc, ids, ns, wi, u1, u2)
    b = ref.sample_bsdf_world(sc, ids, ns, wi, u1, u2)
    for x, y, what in zip(a, b, ("wo", "weight", "pdf", "eta", "delta", "valid")):
        if what in ("delta", "valid"):
            np.testing.assert_array_equal(x, y, err_msg=what)
        else:
            rows_close(x, y, f"{name} {what}", 1e-8)
    wo = rng.normal(size=(len(k), 3))
    wo /= np.linalg.norm(wo, axis=1, keepdims=True)
    fa, pa = I.eval_bsdf_world(sc, ids, ns, wi, wo)
    fb, pb = ref.eval_bsdf_world(sc, ids, ns, wi, wo)
    rows_close(fa, fb, f"{name} eval", max_bad=0)
    rows_close(pa, pb, f"{name} pdf", max_bad=0)


def _plugin_scene(name):
    return load_scene(SCENES / "plugins" / f"{name}.xml", params={"width": RES, "height": RES})


@pytest.mark.parametrize("name", ["cbox_diffuse", "point_env", "glossy", "spot", "directional", "envmap"])
def test_emitter_sampling_matches_numpy(scenes, name):
    sc = scenes[name] if name in scenes else _plugin_scene(name)
    rng = np.random.default_rng(11)
    lo, hi = sc.vertices64.min(axis=0), sc.vertices64.max(axis=0)
    p = lo + (hi - lo) * rng.random((3000, 3))
    u_sel, u2 = rng.random(3000), rng.random((3000, 2))
    a = k_emitter_sample(sc.kernel_data.E, p, u_sel, u2)
    b = sc.emitter_set.sample(p, u_sel, u2)
    for x, y in zip(a, (b.wi, b.dist, b.weight, b.pdf, b.delta, b.q, b.nq, b.emitter)):
        fin = np.isfinite(y)
        np.testing.assert_array_equal(np.isfinite(x), fin)
        rows_close(np.where(fin, x, 0), np.where(fin, y, 0), f"{name} emitter sample", 1e-12, 0)


@pytest.mark.parametrize("name", ["spot", "directional"])
def test_trace_paths_with_delta_lights_matches_numpy(name):
    """Spot (inside, on and beyond its falloff ramp) and directional lights: the compiled path
    loop equals the numpy one; a spot 2 % brighter in the kernels' table only is seen."""
    sc = _plugin_scene(name)
    o, d, tmax = camera(sc, 1, spp=2)
    a, b, st, st_ref = both_trace(sc, o, d, 2, tmax=tmax)
    rows_close(a, b, f"{name} radiance")
    assert st.invalid == st_ref.invalid and a.mean() > 0
    if name == "spot":
        u = np.random.default_rng(3).random((20000, 2))
        p = np.column_stack([5 * u[:, 0] - 2.5, np.zeros(len(u)), 5 * u[:, 1] - 2.5])   # the floor
        w = sc.emitter_set.sample(p, u[:, 0], u).weight[:, 0] * np.sum((p - sc.emitters[0].position) ** 2, 1)
        ramp = (w > 0) & (w < 0.999 * sc.emitters[0].intensity[0])
        assert ramp.sum() > 1000 and (w == 0).sum() > 1000, "the floor points miss the falloff ramp"
        sc.kernel_data.E[3][:] *= 1.02
        a, b, _, _ = both_trace(sc, o, d, 2, tmax=tmax)
        with pytest.raises(AssertionError):
            rows_close(a, b, "perturbed spot")


def test_trace_paths_with_envmap_matches_numpy():
    """An envmap (seen directly, through a rough metal sphere and by NEE): the compiled path loop
    equals the numpy one (emission on escape with its MIS pdf, the sampler's weights); the map 2 %
    brighter, or turned by one texel, in the kernels' table only is seen."""
    from transport.kernels_pt import E_ENVMAP
    sc = _plugin_scene("envmap")
    o, d, tmax = camera(sc, 1, spp=2)
    a, b, st, st_ref = both_trace(sc, o, d, 2, tmax=tmax)
    rows_close(a, b, "envmap radiance")
    assert st.invalid == st_ref.invalid and a.mean() > 0
    E = sc.kernel_data.E
    env = int(E[13][0])
    assert E[0][env] == E_ENVMAP
    lo = E[6][env]
    H, W = sc.emitters[env].data.shape[:2]
    texels = E[9][lo:lo + H * W].copy()
    for change in ("x1.02", "one texel"):
        if change == "x1.02":
            E[3][env] *= 1.02
        else:
            E[9][lo:lo + H * W] = np.roll(texels.reshape(H, W, 3), 1, axis=1).reshape(-1, 3)
        a, b, _, _ = both_trace(sc, o, d, 2, tmax=tmax)
        with pytest.raises(AssertionError):
            rows_close(a, b, f"envmap {change}")
        E[3][env] = sc.emitters[env].scale
        E[9][lo:lo + H * W] = texels


def test_crop_window_rays_are_the_whole_films():
    """A crop window's pixel (i, j) gets the rays of the whole film's pixel (crop_x + i, crop_y + j),
    compiled and in numpy (Mitsuba's crop), and a window one pixel off does not."""
    from dataclasses import replace
    from transport.kernels_pt import k_camera_rays
    cam = load_scene(SCENES / "plugins" / "crop.xml").camera
    assert cam.is_cropped and (cam.width, cam.height) == (24, 16)
    full = replace(cam, width=cam.film_width, height=cam.film_height, crop_x=0, crop_y=0)
    rng = np.random.default_rng(4)
    pix = np.arange(cam.width * cam.height)
    r1, r2 = rng.random(len(pix)), rng.random(len(pix))
    fpix = (pix // cam.width + cam.crop_y) * full.width + pix % cam.width + cam.crop_x
    a = k_camera_rays(cam, pix, r1, r2)
    b = k_camera_rays(full, fpix, r1, r2)
    c = cam.generate_rays(pix % cam.width + r1, pix // cam.width + r2)
    for x, y, z in zip(a, b, c):
        np.testing.assert_allclose(x, y, rtol=1e-14, atol=1e-14)
        np.testing.assert_allclose(x, z, rtol=1e-13, atol=1e-13)
    off = k_camera_rays(full, fpix + 1, r1, r2)
    assert np.abs(off[1] - a[1]).max() > 1e-3
    px, py, _ = cam.project(a[0] + 2.0 * a[1])     # Mitsuba's float32 to_world: R^T inverts it to ~1e-6
    np.testing.assert_allclose(px, pix % cam.width + r1, atol=1e-5)
    np.testing.assert_allclose(py, pix // cam.width + r2, atol=1e-5)


def test_camera_rays_match_numpy(scenes):
    sc = scenes["glossy"]
    pix = np.arange(sc.width * sc.height)
    o, d, tmax = I.camera_rays(sc, pix, np.random.default_rng(3))
    rng = np.random.default_rng(3)
    r1, r2 = rng.random(len(pix)), rng.random(len(pix))
    o2, d2, t2 = sc.camera.generate_rays(pix % sc.width + r1, pix // sc.width + r2)
    np.testing.assert_allclose(d, d2, rtol=0, atol=1e-14)
    np.testing.assert_allclose(o, o2, rtol=0, atol=1e-13)
    np.testing.assert_allclose(tmax, t2, rtol=1e-14)


def test_render_block_stats(scenes):
    sc = scenes["cbox_diffuse"]
    I.warm_up(sc)
    start, L, st = I._render_block(sc, 0, 512, RES * RES, np.random.SeedSequence(1))
    assert np.isfinite(L).all() and st.rays >= 512
    assert (L >= 0).all() and L.shape == (512, 3) and (L.sum(axis=1) > 0).mean() > 0.5  # lit
    assert 0 < st.embree_seconds <= st.block_seconds and st.cpu_seconds > 0


# ----- The kernels' per-lane generator (transport.sampling_kernels.lane_key / uniform1) -----

from scipy import stats  # noqa: E402

from transport.sampling_kernels import lane_uniforms  # noqa: E402

SEEDS = [0, 1, 0x9E3779B97F4A7C15, 2 ** 64 - 1, 123456789123456789]
N_GEN = 1 << 17
# Every statistical test below is one of GEN_TESTS Pearson tests run at the Šidák-corrected level,
# so that the chance of any false alarm among them is GEN_ALPHA (seeds fixed: the outcome is fixed
# too; the level says how unlikely a failure of a good generator would be).
GEN_ALPHA = 1e-3
GEN_TESTS = 4 * len(SEEDS)
GEN_LEVEL = 1 - (1 - GEN_ALPHA) ** (1 / GEN_TESTS)


def test_generator_matches_numpy_bitwise():
    """The compiled generator and its numpy twin in pt_reference give the same doubles."""
    for seed in SEEDS:
        for depth, dim, lane0 in [(0, 0, 0), (1, 3, 17), (7, 6, 1 << 30), (2 ** 20 + 3, 15, 5)]:
            a = lane_uniforms(seed, lane0, 1000, depth, dim)
            b = ref.lane_uniforms(seed, np.arange(lane0, lane0 + 1000), depth, [dim])[:, 0]
            np.testing.assert_array_equal(a, b)
            assert (a >= 0).all() and (a < 1).all()


@pytest.mark.parametrize("seed", SEEDS)
def test_generator_uniform_and_independent(seed):
    """Uniformity (1-D, 256 bins) and independence (2-D 16×16 histograms) across dimensions of a
    lane, neighbouring lanes, and consecutive bounces."""
    u = {(depth, dim): lane_uniforms(seed, 0, N_GEN, depth, dim) for depth in (1, 2) for dim in (0, 1, 6)}
    p_uniform = uniform_p(np.bincount((u[1, 0] * 256).astype(int), minlength=256))

    def pair_p(a, b):
        return uniform_p(np.histogram2d(a, b, bins=16, range=[[0, 1], [0, 1]])[0])

    p_dims = pair_p(u[1, 0], u[1, 6])                 # two dimensions of the same lane and bounce
    p_lanes = pair_p(u[1, 1][:-1], u[1, 1][1:])       # neighbouring lanes, same dimension
    p_depth = pair_p(u[1, 1], u[2, 1])                # the same lane and dimension, next bounce
    for what, p in [("uniform", p_uniform), ("dims", p_dims), ("lanes", p_lanes), ("bounces", p_depth)]:
        assert p > GEN_LEVEL, f"seed {seed}: {what} p = {p:.3g}"


def test_generator_tests_detect_a_bad_stream():
    """Negative test: the same checks reject a generator with correlated neighbours (a stream that
    repeats every other lane) and a non-uniform one (u²)."""
    u = lane_uniforms(1, 0, N_GEN, 1, 1)
    bad = np.repeat(u[::2], 2)
    assert uniform_p(np.histogram2d(bad[:-1], bad[1:], bins=16, range=[[0, 1], [0, 1]])[0]) < GEN_LEVEL
    assert uniform_p(np.bincount((u ** 1.05 * 256).astype(int), minlength=256)) < GEN_LEVEL


def test_render_deterministic_across_schedules(scenes, monkeypatch):
    """The same seed gives the same bits with 1 worker, 2 threads and 2 forked processes (blocks
    of 300 paths: many blocks per worker); another seed gives another image."""
    from transport import parallel
    sc = scenes["glossy"]
    monkeypatch.setattr(I, "BLOCK_PIXELS", 300)
    ss = lambda: np.random.SeedSequence(42)  # noqa: E731 (spawn() advances a SeedSequence)
    one, _ = I.render_pt_pass(sc, ss(), 2, workers=1)
    thr, _ = I.render_pt_pass(sc, ss(), 2, workers=2, mode="threads")
    try:
        proc, _ = I.render_pt_pass(sc, ss(), 2, workers=2, mode="processes")
    finally:
        parallel.shutdown()
    again, _ = I.render_pt_pass(sc, np.random.SeedSequence(42), 2, workers=1)
    other, _ = I.render_pt_pass(sc, np.random.SeedSequence(43), 2, workers=1)
    np.testing.assert_array_equal(one, thr)
    np.testing.assert_array_equal(one, proc)
    np.testing.assert_array_equal(one, again)
    assert np.isfinite(one).all() and one.mean() > 0 and not np.array_equal(one, other)


def test_polynomial_sincos_and_concentric_map_match_libm():
    """The concentric map's inlined sin/cos (``sincos_quarter``, Taylor to degree 15/16 on
    ``|x| <= π/4``) agrees with libm to 2 ulp of 1 over the whole interval, endpoints included, and
    the kernel's concentric map with numpy's (quadrant swap included) to 1e-15 on random points,
    the square's centre, corners and edge midpoints. A polynomial one term shorter fails the first
    check (its truncation error at π/4 is ~3e-15)."""
    import math

    from transport.sampling_kernels import concentric, sincos_quarter
    from transport.microfacet import square_to_uniform_disk_concentric

    x = np.concatenate([np.linspace(-np.pi / 4, np.pi / 4, 20001), [np.pi / 4, -np.pi / 4, 0.0, 1e-300]])
    got = np.array([sincos_quarter(v) for v in x])
    want = np.stack([np.sin(x), np.cos(x)], axis=1)
    assert np.abs(got - want).max() <= 2 * np.finfo(float).eps
    # relative accuracy of sin near 0 (no cancellation)
    small = x[(np.abs(x) > 0) & (np.abs(x) < 1e-3)]
    assert np.all(np.abs(got[np.isin(x, small), 0] / np.sin(small) - 1) <= 2 * np.finfo(float).eps)
    # a degree-13 truncation is measurably worse at the interval's end
    v = np.pi / 4
    short = sum((-1) ** k * v ** (2 * k + 1) / math.factorial(2 * k + 1) for k in range(7))
    assert abs(short - math.sin(v)) > 10 * np.finfo(float).eps

    rng = np.random.default_rng(3)
    u = np.concatenate([rng.random((20000, 2)),
                        [[0.5, 0.5], [0, 0], [1, 1], [0, 1], [1, 0], [0.5, 0], [0, 0.5], [1, 0.5], [0.5, 1]]])
    got = np.array([concentric(a, b) for a, b in u])
    assert np.abs(got - square_to_uniform_disk_concentric(u)).max() <= 1e-15


def test_camera_paths_into_workspace_equal_camera_rays_then_trace_paths():
    """A block's camera rays written straight into the workspace (``k_camera_paths``: pixels stepped
    along without integer division, uniforms 0/1 of depth 0) give the bits of ``k_camera_rays`` with
    ``lane_uniforms`` followed by ``trace_paths``: mid-image starts, wrap-around over several passes
    of the image, non-square images, a glass scene (delta bounces) and a point light."""
    from transport.kernels_pt import k_camera_rays
    from transport.sampling_kernels import lane_uniforms
    for name, W, H in (("cbox_diffuse", 24, 17), ("glass_mirror", 13, 21), ("point_env", 16, 16)):
        sc = load_scene(SCENES / f"{name}.xml", params={"width": W, "height": H})
        n_pix = W * H
        lit = 0
        for start, count in ((5, 100), (0, 3 * n_pix + 7), (n_pix - 1, 3)):
            _, L, _ = I._render_block(sc, start, count, n_pix, np.random.SeedSequence(start))
            seed = np.random.SeedSequence(start).generate_state(1, np.uint64)[0]
            pixels = np.arange(start, start + count) % n_pix
            o, d, tmax = k_camera_rays(sc.camera, pixels, lane_uniforms(seed, 0, count, 0, 0),
                                       lane_uniforms(seed, 0, count, 0, 1))
            want = I.trace_paths(sc, o, d, None, tmax=tmax, seed=seed)
            assert np.array_equal(L, want), (name, start, count)
            lit += int(np.count_nonzero(L.sum(axis=1) > 0))
        assert lit > n_pix  # not a comparison of black images


def test_filtered_render_is_the_ratio_of_sums_over_passes():
    """``pt`` with a gaussian film develops Σ num / Σ den over its passes (Mitsuba's estimator): one
    sample per pass gives the same image as the sums of the passes rendered one by one; the mean of
    the per-pass ratios, a biased estimator, differs."""
    from baselines.pt import PathTracer
    from transport import Budget
    from transport.progressive import pass_seed
    sc = load_scene(SCENES / "plugins" / "gaussian_default.xml", params={"width": 16, "height": 16})
    passes = [I.render_pt_pass(sc, pass_seed(5, k), 1, film_sums=True)[0] for k in range(3)]
    want = sum(p.num for p in passes) / sum(p.den for p in passes)[..., None]
    got = PathTracer(samples_per_pass=1).render(sc, Budget(samples=3), seed=5).image
    np.testing.assert_allclose(got, want, rtol=1e-6, atol=1e-7)
    per_pass = np.mean([p.image() for p in passes], axis=0)
    assert np.abs(per_pass - want).max() > 1e-3 * want.max()
