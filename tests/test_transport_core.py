"""Transport core: scene loading, camera, ray queries, emitters, path tracer determinism.

BSDF parity and chi-square tests live in test_bsdfs.py; image parity against Mitsuba in test_parity.py.
"""
from __future__ import annotations

import textwrap

import numpy as np
import pytest

from transport.errors import SceneError, UnsupportedPluginError
from transport.scene import load_scene

BOX_SCENE = """\
<scene version="3.0.0">
  <default name="width" value="24"/>
  <default name="height" value="16"/>
  <default name="fov_axis" value="x"/>
  <integrator type="path"><integer name="max_depth" value="5"/><integer name="rr_depth" value="3"/></integrator>
  <sensor type="perspective">
    <float name="fov" value="45"/>
    <string name="fov_axis" value="$fov_axis"/>
    <transform name="to_world"><lookat origin="0.3,1,4" target="0,0.8,0" up="0,1,0"/></transform>
    <film type="hdrfilm"><integer name="width" value="$width"/><integer name="height" value="$height"/>
      {rfilter}</film>
  </sensor>
  <shape type="rectangle" id="light">
    <transform name="to_world"><scale x="0.5" y="0.3"/><rotate x="1" angle="90"/><translate y="2"/></transform>
    <emitter type="area"><rgb name="radiance" value="5,4,3"/></emitter>
  </shape>
  <shape type="cube" id="box"><bsdf type="diffuse"><rgb name="reflectance" value="0.2,0.3,0.4"/></bsdf></shape>
  <shape type="rectangle" id="floor">
    <transform name="to_world"><scale value="5"/><rotate x="1" angle="-90"/><translate y="-1"/></transform>
  </shape>
  {extra}
</scene>
"""


def write_scene(tmp_path, name="scene.xml", rfilter='<rfilter type="box"/>', extra=""):
    p = tmp_path / name
    p.write_text(BOX_SCENE.format(rfilter=rfilter, extra=extra))
    return p


@pytest.fixture(scope="module")
def box_scene(tmp_path_factory):
    return load_scene(write_scene(tmp_path_factory.mktemp("box")))


# ----- Loading -----

def test01_load_basic(box_scene):
    s = box_scene
    assert (s.width, s.height) == (24, 16)
    assert s.integrator.max_depth == 5 and s.integrator.rr_depth == 3 and not s.integrator.hide_emitters
    assert [sh.id for sh in s.shapes] == ["light", "box", "floor"]
    assert len(s.faces) == 2 + 12 + 2
    assert {"surfaces", "area_light", "rect_light"} <= s.features
    light = s.rect_lights[0]
    np.testing.assert_allclose(light.area, 1.0 * 0.6, rtol=1e-6)
    np.testing.assert_allclose(light.normal, [0, -1, 0], atol=1e-6)
    np.testing.assert_allclose(light.radiance, [5, 4, 3], rtol=1e-6)
    # Face normals agree with Mitsuba's winding: the floor faces up.
    floor = s.shapes[2]
    np.testing.assert_allclose(s.face_normals[floor.prim_offset], [0, 1, 0], atol=1e-6)


def test02_params_and_hash(tmp_path):
    p = write_scene(tmp_path)
    a = load_scene(p)
    b = load_scene(p, params={"width": 8})
    assert b.width == 8 and a.width == 24
    assert a.content_hash != b.content_hash
    assert load_scene(p).content_hash == a.content_hash
    p.write_text(p.read_text().replace("0.2,0.3,0.4", "0.2,0.3,0.5"))
    assert load_scene(p).content_hash != a.content_hash


@pytest.mark.parametrize("extra, plugin", [
    ('<shape type="shapegroup" id="g"><shape type="cube"/></shape><shape type="instance" id="m"><ref id="g"/>'
     '<transform name="to_world"><scale x="-1"/></transform></shape>', "'instance' .*shape 'm': a mirroring"),
    ('<shape type="cube"><bsdf type="roughconductor"><float name="alpha_u" value="0.1"/>'
     '<float name="alpha_v" value="0.3"/></bsdf></shape>', "anisotropic"),
    ('<emitter type="spot"><texture type="checkerboard" name="texture"/></emitter>', "'spot' .*spatially varying"),
])
def test03_unsupported_plugin(tmp_path, extra, plugin):
    p = write_scene(tmp_path, extra=extra)
    with pytest.raises(UnsupportedPluginError, match=plugin) as exc:
        load_scene(p)
    assert str(p) in str(exc.value)


def test04_filters_read_and_others_rejected(tmp_path):
    p = write_scene(tmp_path, rfilter="")  # hdrfilm's default is gaussian
    f = load_scene(p).rfilter
    assert (f.type, f.radius, f.stddev) == ("gaussian", 2.0, 0.5)
    p = write_scene(tmp_path, rfilter='<rfilter type="lanczos"/>')
    with pytest.raises(UnsupportedPluginError, match="'lanczos' .*reconstruction filters supported"):
        load_scene(p)


def test05_bad_files(tmp_path):
    with pytest.raises(SceneError, match="not found"):
        load_scene(tmp_path / "nope.xml")
    bad = tmp_path / "bad.xml"
    bad.write_text("<scene version='3.0.0'><shape type='cube'></scene>")
    with pytest.raises(SceneError, match="bad.xml"):
        load_scene(bad)
    missing = write_scene(tmp_path, name="mesh.xml",
                          extra='<shape type="obj"><string name="filename" value="missing.obj"/></shape>')
    with pytest.raises(SceneError, match="mesh.xml") as exc:
        load_scene(missing)
    assert "\n" not in str(exc.value)


def test06_scene_pickles(box_scene):
    import pickle
    s2 = pickle.loads(pickle.dumps(box_scene))
    assert s2.content_hash == box_scene.content_hash
    o = np.array([[0.0, 0.0, 5.0]])
    d = np.array([[0.0, 0.0, -1.0]])
    assert s2.tracer.intersect(o, d).prim[0] >= 0


# ----- Camera -----

@pytest.mark.parametrize("fov_axis", ["x", "y", "diagonal", "smaller", "larger"])
def test07_camera_matches_mitsuba(tmp_path, fov_axis):
    import mitsuba as mi
    p = write_scene(tmp_path)
    s = load_scene(p, params={"fov_axis": fov_axis})
    mi.set_variant("scalar_rgb")
    sensor = mi.load_file(str(p), fov_axis=fov_axis).sensors()[0]
    rng = np.random.default_rng(3)
    film = rng.random((50, 2))
    o, d, tmax = s.camera.generate_rays(film[:, 0] * s.width, film[:, 1] * s.height)
    for k in range(len(film)):
        ray, _ = sensor.sample_ray(0.0, 0.5, mi.Point2f(*film[k]), mi.Point2f(0.5, 0.5))
        np.testing.assert_allclose(d[k], np.array(ray.d), atol=2e-6)
        np.testing.assert_allclose(o[k], np.array(ray.o), atol=2e-5)


def test08_camera_project_roundtrip(box_scene):
    cam = box_scene.camera
    rng = np.random.default_rng(0)
    px, py = rng.random(100) * cam.width, rng.random(100) * cam.height
    o, d, _ = cam.generate_rays(px, py)
    q = o + d * rng.uniform(1, 5, 100)[:, None]
    qx, qy, depth = cam.project(q)
    # Mitsuba's to_world is float32, so its rotation is orthonormal only to ~1e-7.
    np.testing.assert_allclose(qx, px, atol=1e-5)
    np.testing.assert_allclose(qy, py, atol=1e-5)
    assert (depth > 0).all()


# ----- Rays -----

def test09_intersect_and_occlusion(box_scene):
    tr = box_scene.tracer
    o = np.array([[0.0, 0.0, 5.0], [0.0, 0.0, 5.0], [3.0, 3.0, 3.0]])
    d = np.array([[0.0, 0.0, -1.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])
    hit = tr.intersect(o, d)
    np.testing.assert_allclose(hit.t[0], 4.0, rtol=1e-6)
    assert hit.prim[1] == -1 and hit.prim[2] == -1 and np.isinf(hit.t[1])
    assert tr.occluded(o[:1], d[:1], np.array([4.5]))[0]
    assert not tr.occluded(o[:1], d[:1], np.array([3.5]))[0]
    # Large batch split over threads gives identical results to one call per ray.
    rng = np.random.default_rng(1)
    n = 3 * tr.chunk
    ob = rng.normal(size=(n, 3)) * 3
    db = rng.normal(size=(n, 3))
    db /= np.linalg.norm(db, axis=1, keepdims=True)
    big = tr.intersect(ob, db)
    small = tr.intersect(ob[:100], db[:100])
    np.testing.assert_array_equal(big.prim[:100], small.prim)


# ----- Emitters -----

def test10_area_sampling_pdf_consistent(box_scene):
    """The pdf NEE reports equals what MIS evaluates for the same point, and the sampled points are
    uniform on the light (mean position at the centre: z-test, 6σ so false alarms ~1e-9)."""
    es = box_scene.emitter_set
    rng = np.random.default_rng(2)
    n = 20000
    p = np.tile([[0.1, 0.0, 0.2]], (n, 1))
    ds = es.sample(p, rng.random(n), rng.random((n, 2)))
    ok = ds.pdf > 0
    assert ok.all()
    prim = box_scene.shapes[0].prim_offset + (ds.q[:, 0] * 0).astype(int)  # any triangle of the light
    pdf2 = es.pdf_area(prim, p, ds.q, ds.nq)
    np.testing.assert_allclose(pdf2, ds.pdf, rtol=1e-9)
    centre = box_scene.rect_lights[0].origin + 0.5 * (box_scene.rect_lights[0].u * box_scene.rect_lights[0].u_len
                                                      + box_scene.rect_lights[0].v * box_scene.rect_lights[0].v_len)
    se = ds.q.std(axis=0) / np.sqrt(n) + 1e-12
    assert np.all(np.abs(ds.q.mean(axis=0) - centre) < 6 * se + 1e-9)
    # Unbiased irradiance-like integral: E[weight·cos] over NEE equals the analytic solid-angle integral
    # estimated by brute force on a grid over the light.
    L = box_scene.rect_lights[0]
    g = (np.arange(400) + 0.5) / 400
    uu, vv = np.meshgrid(g, g)
    pts = L.origin + uu.reshape(-1, 1) * L.u * L.u_len + vv.reshape(-1, 1) * L.v * L.v_len
    dv = pts - p[0]
    r2 = np.einsum("ij,ij->i", dv, dv)
    cos_l = -(dv @ L.normal) / np.sqrt(r2)
    exact = np.sum(np.maximum(cos_l, 0) / r2) * L.area / len(pts)  # ∫ dω over the light
    est = ds.weight[:, 0] / L.radiance[0]
    z = (est.mean() - exact) / (est.std() / np.sqrt(n))
    assert abs(z) < 4.5, z  # two-sided, false-alarm rate ~7e-6


def test11b_parallel_mode_choice(monkeypatch):
    """``CMIS_PARALLEL`` overrides a caller's preference; without it the preference holds; a bad
    value is named in the error."""
    from transport.parallel import default_mode
    monkeypatch.delenv("CMIS_PARALLEL", raising=False)
    assert default_mode(prefer="threads") == "threads"
    assert default_mode() in ("threads", "processes")
    monkeypatch.setenv("CMIS_PARALLEL", "processes")
    assert default_mode(prefer="threads") == "processes"
    monkeypatch.setenv("CMIS_PARALLEL", "fibres")
    with pytest.raises(ValueError, match="fibres"):
        default_mode(prefer="threads")


def test11_pt_deterministic_and_thread_independent(box_scene):
    from baselines.pt import PathTracer
    from transport import Budget
    import transport.integrator as ti
    a = PathTracer(samples_per_pass=2).render(box_scene, Budget(samples=4), seed=7)
    b = PathTracer(samples_per_pass=2).render(box_scene, Budget(samples=4), seed=7)
    np.testing.assert_array_equal(a.image, b.image)
    old = ti.BLOCK_PIXELS
    try:
        ti.BLOCK_PIXELS = 97  # many blocks over the thread pool
        c = PathTracer(samples_per_pass=2).render(box_scene, Budget(samples=4), seed=7)
        d = PathTracer(samples_per_pass=2).render(box_scene, Budget(samples=4), seed=7)
        # Forked worker processes give the same image as threads.
        import os
        from transport import parallel
        os.environ["CMIS_PARALLEL"] = "processes"
        try:
            f = PathTracer(samples_per_pass=2).render(box_scene, Budget(samples=4), seed=7)
        finally:
            os.environ.pop("CMIS_PARALLEL")
            parallel.shutdown()
    finally:
        ti.BLOCK_PIXELS = old
    np.testing.assert_array_equal(c.image, d.image)
    np.testing.assert_array_equal(c.image, f.image)
    e = PathTracer(samples_per_pass=2).render(box_scene, Budget(samples=4), seed=8)
    assert not np.array_equal(a.image, e.image)
    assert a.passes == 2 and a.samples == 4 and a.variance is not None
    assert np.isfinite(a.image).all() and a.counters["invalid_samples"] == 0


def test12_max_depth_semantics(box_scene):
    """max_depth = 1 renders only directly visible emitters; 2 adds direct light only."""
    from transport.integrator import camera_rays, trace_paths
    rng = np.random.default_rng(0)
    pix = np.arange(box_scene.width * box_scene.height)
    o, d, tmax = camera_rays(box_scene, pix, rng)
    L1 = trace_paths(box_scene, o, d, np.random.default_rng(1), max_depth=1, tmax=tmax)
    hit = box_scene.tracer.intersect(o, d, tmax)
    si = box_scene.surface_interaction(hit, o, d)
    on_light = si.emitter >= 0
    assert np.all(L1[~on_light] == 0)
    L0 = trace_paths(box_scene, o, d, np.random.default_rng(1), max_depth=0, tmax=tmax)
    assert np.all(L0 == 0)


def _direct_light_means(scene, tmp_path):
    """Image means per channel, with their variances, of our max_depth = 2 render (emission +
    direct light; 16384 spp) and of Mitsuba's ``path`` at max_depth = 2 (16384 spp)."""
    from harness.references import render_reference
    from transport.integrator import camera_rays, trace_paths
    n_pix, chunk, chunks = scene.width * scene.height, 4096, 4
    s1 = np.zeros((n_pix, 3))
    s2 = np.zeros((n_pix, 3))
    for k in range(chunks):     # the camera sees the lit floor in few pixels: many samples
        pix = np.tile(np.arange(n_pix), chunk)
        o, d, tmax = camera_rays(scene, pix, np.random.default_rng([3, k]))
        L = trace_paths(scene, o, d, np.random.default_rng([4, k]), max_depth=2, tmax=tmax)
        L = L.reshape(chunk, n_pix, 3)
        s1 += L.sum(axis=0)
        s2 += (L ** 2).sum(axis=0)
    n = chunk * chunks
    var_of_mean = (s2 / n - (s1 / n) ** 2) / (n - 1)
    ref = render_reference(tmp_path / "scene.xml", spp=16384, passes=8,
                           cache_dir=tmp_path / "refs", integrator={"type": "path", "max_depth": 2})
    return (s1.mean(axis=0) / n, var_of_mean.sum(axis=0) / n_pix ** 2,
            ref.image.reshape(-1, 3).mean(axis=0), ref.variance.reshape(-1, 3).sum(axis=0) / n_pix ** 2)


def test12b_max_depth_2_is_direct_light(tmp_path):
    """max_depth = 2 renders emission plus direct light: its image mean equals Mitsuba's at
    max_depth = 2 (|z| < 4.5 per channel, false-alarm rate ~2e-5); the twins, 2 % brighter or
    darker, fail."""
    scene = load_scene(write_scene(tmp_path))
    ours, var, ref, ref_var = _direct_light_means(scene, tmp_path)
    for scale in (1.0, 1.02, 0.98):
        z = (scale * ours - ref) / np.sqrt(scale ** 2 * var + ref_var)
        assert np.all(np.abs(z) < 4.5) == (scale == 1.0), (scale, z)


# ----- Emitter sampling: chi-square goodness of fit of NEE directions against the solid-angle pdf -----

EMITTER_SCENE = """\
<scene version="3.0.0">
  <sensor type="perspective"><float name="fov" value="45"/>
    <film type="hdrfilm"><integer name="width" value="8"/><integer name="height" value="8"/><rfilter type="box"/></film>
  </sensor>
  <shape type="rectangle" id="light1">
    <transform name="to_world"><scale x="0.8" y="0.3"/><rotate x="1" angle="90"/><translate y="1.5"/></transform>
    <emitter type="area"><rgb name="radiance" value="1,1,1"/></emitter>
  </shape>
  <shape type="cube" id="light2">
    <transform name="to_world"><scale value="0.2"/><translate x="1.2" y="0.3" z="-0.4"/></transform>
    <emitter type="area"><rgb name="radiance" value="2,2,2"/><float name="sampling_weight" value="3"/></emitter>
  </shape>
  <emitter type="constant"><rgb name="radiance" value="0.1,0.1,0.1"/></emitter>
</scene>
"""


def test13_emitter_sampling_chi2(tmp_path):
    """NEE directions from a point follow the pdf that MIS evaluates (area lights with
    sampling weights, a cube light seen from outside, and the environment). Šidák-corrected to a
    family false-alarm rate of 1 % over the 2 reference points."""
    from chi2 import chi2_test
    p = tmp_path / "emitters.xml"
    p.write_text(EMITTER_SCENE)
    s = load_scene(p)
    es = s.emitter_set
    area_idx = [i for i, e in enumerate(s.emitters) if not e.is_environment]
    for k, ref in enumerate([np.array([0.1, 0.0, 0.2]), np.array([0.9, 0.2, 0.5])]):
        def sample(u, ref=ref):
            ds = es.sample(np.tile(ref, (len(u), 1)), u[:, 0], u[:, 1:3])
            return ds.wi, ds.pdf > 0

        def pdf(w, ref=ref):
            # Density of the mixture: the environment's (every direction) plus the area light's that
            # the direction first hits on its front side (back-facing samples are invalid).
            o = np.tile(ref, (len(w), 1))
            hit = s.tracer.intersect(o, w)
            si = s.surface_interaction(hit, o, w)
            out = es.pdf_environment(len(w))
            on = si.valid & (si.emitter >= 0) & (np.einsum("ij,ij->i", -w, si.ng) > 0)
            out[on] += es.pdf_area(si.prim[on], o[on], si.p[on], si.ng[on])
            return out

        # quad_order 24: the pdf jumps at the lights' silhouettes, and a coarser cell quadrature
        # misestimates the cells those edges cross by ~1 % of the light mass (a false alarm).
        passed, p_value, details = chi2_test(sample, pdf, n=200_000, seed=10 + k, significance=0.01, quad_order=24,
                                             test_count=2)
        assert passed, (k, p_value, details)
    assert len(area_idx) == 2


class _SyntheticPasses:
    """A stand-in scene and a renderer whose pass images are drawn by ``draw(rng, pass_index)``."""

    @staticmethod
    def renderer(draw):
        from transport.progressive import ProgressiveRenderer

        class Synthetic(ProgressiveRenderer):
            name = "synthetic"

            def render_pass(self, scene, state, pass_index, samples, rng_seed, timer, counters):
                return draw(np.random.default_rng(rng_seed), pass_index)
        return Synthetic()


def test40_pixel_heavy_tail_flag_synthetic():
    """Every progressive render records heavy-tail counters over its pixel samples (a pixel's
    value in one pass, over its 8 × 8 block's mean; constant pixels left out). Not flagged:
    Gaussian or exponential pixels, and a mixture of blocks 1000× apart in brightness with
    constant lamp pixels (the ties and scales a whole-image fit mistook for a tail). Flagged: one
    pixel of one pass carrying most of the image; Pareto(1.2) pixels (k̂ > 0.7, no dominant
    sample); and Pareto pixels in one 8 × 8 block of an otherwise Gaussian image."""
    from transport.result import Budget
    scene = type("S", (), {})()
    def render(draw, spp=8):
        return _SyntheticPasses.renderer(draw).render(scene, Budget(samples=spp), seed=1).counters
    def gauss(rng, k):
        return 1.0 + 0.1 * rng.standard_normal((32, 32, 3))
    c = render(gauss)
    assert c["heavy_tail"] == 0 and c["tail_samples"] == 8 * 32 * 32
    assert render(lambda rng, k: rng.exponential(1.0, (32, 32, 3)))["heavy_tail"] == 0
    scale = np.kron(10.0 ** np.arange(4).reshape(2, 2), np.ones((16, 16)))[..., None]

    def mixture(rng, k):
        img = scale * gauss(rng, k)
        img[:4, :4] = 1e4                                  # a lamp seen directly
        return img
    c = render(mixture, spp=32)
    assert c["heavy_tail"] == 0 and c["tail_samples"] == 32 * (32 * 32 - 16), c

    def spike(rng, k):
        img = gauss(rng, k)
        if k == 3:
            img[5, 7] = 1e6
        return img
    c = render(spike)
    assert c["heavy_tail"] == 1 and c["tail_max_share"] > 0.5
    c = render(lambda rng, k: np.repeat(rng.pareto(1.2, (32, 32, 1)) + 1.0, 3, axis=-1), spp=32)
    assert c["heavy_tail"] == 1 and c["tail_k"] > 0.7 and c["tail_max_share"] < 0.5

    def local(rng, k):
        img = gauss(rng, k)
        img[8:16, 8:16] = np.repeat(rng.pareto(1.2, (8, 8, 1)) + 1.0, 3, axis=-1)
        return img
    c = render(local, spp=64)
    assert c["heavy_tail"] == 1 and c["tail_k"] > 0.7, c


def test41_pixel_tail_is_the_planes_own_for_photon_planes():
    """Photon planes keep their per-plane statistic (``tail_planes``), not the pixel one."""
    from transport.photon_planes.renderer import PhotonPlaneRenderer
    from transport.path_reuse.renderer import PathReuseRenderer
    from baselines.pt import PathTracer
    assert not PhotonPlaneRenderer.pixel_tail and PathTracer.pixel_tail and PathReuseRenderer.pixel_tail
    assert PhotonPlaneRenderer.correlates_pixels and PathReuseRenderer.correlates_pixels
    assert not PathTracer.correlates_pixels
