"""``checkerboard`` and ``bitmap`` textures in the RGB path tracer (``transport.textures``): a diffuse's
reflectance (scenes/pt/plugins/checkerboard.xml, bitmap.xml) and a (rough) conductor's
specular_reflectance (texture_conductor.xml).

Each check has a negative twin at the same budget:

* the texture functions against Mitsuba 3.9.1's own ``Texture.eval`` at random uvs (every filter and
  wrap mode of the scenes), and the compiled lookup against the numpy one;
* hit UVs: the reflectance at Embree's hits against Mitsuba's ``eval_diffuse_reflectance`` at its
  own intersections of the same rays;
* the compiled path loop against the numpy path tracer (tests/pt_reference.py), lane by lane;
* image parity with Mitsuba (``llvm_ad_rgb``) across 8 independent seeds × 64 spp;
* the one-line refusals of the methods and nestings that do not honour textures.
"""
from __future__ import annotations

import numpy as np
import pytest

from test_parity import PLUGINS, _mitsuba_seeds, _ours_seeds

from harness.coverage import seed_parity
from transport import Budget
from transport.film import PixelFilter
from transport.scene import load_scene
from transport.textures import hit_texture, k_texture_eval, pack_textures, texture_of

SCENES = ["checkerboard", "bitmap", "texture_conductor"]
DIFFUSE_SCENES = SCENES[:2]
UV_TOL = 1e-5                   # Mitsuba evaluates in float32


@pytest.fixture(scope="module")
def scalar_rgb():
    import mitsuba as mi
    mi.set_variant("scalar_rgb")
    return mi


def _textures(name):
    """``(shape id, our Texture, Mitsuba's texture object)`` of every textured shape of a scene."""
    import mitsuba as mi
    path = PLUGINS / f"{name}.xml"
    scene = load_scene(path)
    mi.set_variant("scalar_rgb")
    out = []
    for sh in mi.load_file(str(path), optimize=False).shapes():
        objs = [o for o in mi.traverse(sh.bsdf()).hierarchy if o.class_name().startswith(("BitmapTexture",
                                                                                            "Checkerboard"))]
        if objs:
            b = scene.bsdfs[[s.id for s in scene.shapes].index(sh.id())]
            out.append((sh.id(), texture_of(b), objs[0]))
    return out


def _mitsuba_eval(mi, tex, uv):
    si = mi.SurfaceInteraction3f()
    ref = np.zeros((len(uv), 3))
    for k, (u, v) in enumerate(uv):
        si.uv = mi.Point2f(float(u), float(v))
        ref[k] = np.array(tex.eval(si))
    return ref


# ---- The texture functions -------------------------------------------------------------------

@pytest.mark.parametrize("name", SCENES)
def test01_texture_matches_mitsuba(scalar_rgb, name):
    """At 400 uvs in [-1.5, 2.5)² (every wrap period), each texture equals Mitsuba's ``eval``."""
    uv = np.random.default_rng(1).uniform(-1.5, 2.5, (400, 2))
    found = _textures(name)
    assert len(found) >= 2
    for sid, ours, tex in found:
        err = np.abs(ours.eval(uv) - _mitsuba_eval(scalar_rgb, tex, uv)).max()
        assert err < UV_TOL, f"{name}/{sid}: {err:.3g}"


@pytest.mark.parametrize("twin", ["texel_shift", "v_flip", "colour_2pc", "wrap_mode"])
def test01_texture_comparison_negative_twins(scalar_rgb, twin):
    """The comparison sees a texture shifted by one texel, flipped in v, 2 % too bright, or with
    another wrap mode."""
    uv = np.random.default_rng(1).uniform(-1.5, 2.5, (400, 2))
    sid, ours, tex = _textures("bitmap")[0 if twin != "wrap_mode" else 1]
    if twin == "texel_shift":
        ours.data = np.roll(ours.data, 1, axis=1)
    elif twin == "v_flip":
        ours.data = ours.data[::-1].copy()
    elif twin == "colour_2pc":
        ours.data = ours.data * 1.02
    else:
        ours.wrap = "repeat"
    err = np.abs(ours.eval(uv) - _mitsuba_eval(scalar_rgb, tex, uv)).max()
    assert err > 100 * UV_TOL, f"{twin}: went undetected ({err:.3g})"


@pytest.mark.parametrize("name", SCENES)
def test02_compiled_lookup_matches_numpy(name):
    """``texture_eval1`` (compiled) equals ``Texture.eval`` to 1e-12 for all textures in one table."""
    texs = [t for _, t, _ in _textures(name)]
    rng = np.random.default_rng(2)
    uv = rng.uniform(-2.0, 3.0, (3000, 2))
    tids = rng.integers(0, len(texs), len(uv))
    got = k_texture_eval(pack_textures(texs), tids, uv)
    for t, tex in enumerate(texs):
        m = tids == t
        np.testing.assert_allclose(got[m], tex.eval(uv[m]), rtol=1e-12, atol=1e-12)


def test02_compiled_lookup_twin():
    """A 2 % brighter texel table is seen by the compiled-vs-numpy comparison."""
    texs = [t for _, t, _ in _textures("bitmap")]
    kinds, TP, X = pack_textures(texs)
    rng = np.random.default_rng(2)
    uv = rng.uniform(-2.0, 3.0, (500, 2))
    got = k_texture_eval((kinds, TP, X * 1.02), np.zeros(500, np.int32), uv)
    with pytest.raises(AssertionError):
        np.testing.assert_allclose(got, texs[0].eval(uv), rtol=1e-12, atol=1e-12)


# ---- UVs at hits -----------------------------------------------------------------------------

def _hit_reflectance(mi, name, shift_uv=0.0):
    """Reflectance at the first hits of 1024 camera rays: ours (Embree + hit_texture) and
    Mitsuba's (its intersection + ``eval_diffuse_reflectance``), where both hit the same shape."""
    path = PLUGINS / f"{name}.xml"
    scene = load_scene(path)
    ms = mi.load_file(str(path), optimize=False)
    rng = np.random.default_rng(3)
    o = scene.camera.origin + np.zeros((1024, 3))
    target = np.column_stack([rng.uniform(-2.0, 2.0, 1024), rng.uniform(-0.2, 1.8, 1024), rng.uniform(-2.0, 1.0, 1024)])
    d = target - o
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    hit = scene.tracer.intersect(o, d)
    ok = hit.prim >= 0
    prim = np.where(ok, hit.prim, 0)
    ours = hit_texture(scene, prim, hit.u + shift_uv, hit.v, scene.prim_bsdf[prim])
    ours *= np.array([getattr(b, "front", b).reflectance for b in scene.bsdfs])[scene.prim_bsdf[prim]]
    ref = np.zeros_like(ours)
    same = np.zeros(len(o), bool)
    for k in np.flatnonzero(ok):
        si = ms.ray_intersect(mi.Ray3f(mi.Point3f(*o[k]), mi.Vector3f(*d[k])))
        if not si.is_valid() or si.shape.id() != scene.shapes[scene.prim_shape[prim[k]]].id:
            continue
        same[k] = True
        ref[k] = np.array(si.bsdf().eval_diffuse_reflectance(si))
    return ours[same], ref[same]


@pytest.mark.parametrize("name", DIFFUSE_SCENES)
def test03_hit_reflectance_matches_mitsuba(scalar_rgb, name):
    """Interpolated texcoords (rectangle and cube UVs, the bitmap's row order) match Mitsuba's hits;
    at most 1 % of hits may differ (a texel or checker edge between float32 and float64 hits)."""
    ours, ref = _hit_reflectance(scalar_rgb, name)
    assert len(ours) > 800
    bad = np.abs(ours - ref).max(axis=1) > 1e-4
    assert bad.mean() <= 0.01, f"{name}: {bad.sum()} of {len(ours)} hits differ"


def test03_hit_reflectance_twin(scalar_rgb):
    """Negative twin: barycentrics off by 0.05 (a UV error of a fraction of a texel) are seen."""
    ours, ref = _hit_reflectance(scalar_rgb, "bitmap", shift_uv=0.05)
    bad = np.abs(ours - ref).max(axis=1) > 1e-4
    assert bad.mean() > 0.2, f"only {bad.sum()} of {len(ours)} hits differ"


# ---- Whole paths: compiled loop against the numpy path tracer ---------------------------------

@pytest.mark.parametrize("name", SCENES)
def test04_compiled_paths_match_numpy(name):
    """The compiled path loop and the numpy reference agree lane by lane (to 1e-9) on the
    textured scenes."""
    from test_kernels_pt import assert_paths_match
    assert_paths_match(load_scene(PLUGINS / f"{name}.xml"), name, spp=4)


def test04_path_comparison_twin():
    """Negative twin of test04: a checker colour 2 % brighter on the numpy side only is seen."""
    from test_kernels_pt import both_trace, camera, rows_close
    sc = load_scene(PLUGINS / "checkerboard.xml")
    o, d, tmax = camera(sc, 1, spp=4)
    sc.kernel_data                                 # the compiled side keeps the original table
    texture_of(sc.bsdfs[0]).color0 = texture_of(sc.bsdfs[0]).color0 * 1.02
    a, b, _, _ = both_trace(sc, o, d, 2, tmax=tmax)
    with pytest.raises(AssertionError):
        rows_close(a, b, "checkerboard radiance")


# ---- Image parity with Mitsuba and its negative twins ----------------------------------------

@pytest.mark.parametrize("name", SCENES)
def test05_scene_matches_mitsuba(name):
    path = PLUGINS / f"{name}.xml"
    ok, why = seed_parity(_ours_seeds(load_scene(path)), _mitsuba_seeds(path))
    assert ok, f"{name}: {why}"


def _perturbed(name, twin):
    scene = load_scene(PLUGINS / f"{name}.xml")
    tex = texture_of(scene.bsdfs[0])                  # the floor's texture
    if twin == "all_2pc":                             # every texture of the scene
        for b in scene.bsdfs:
            t = texture_of(b)
            if t is not None and t.plugin == "bitmap":
                t.data = t.data * 1.02
            elif t is not None:
                t.color0, t.color1 = t.color0 * 1.02, t.color1 * 1.02
    elif twin == "colour":
        tex.color0 = tex.color0 * 1.02
    elif twin == "to_uv":
        tex.to_uv = tex.to_uv.copy()
        tex.to_uv[0, 2] += 0.125                      # half a checker cell
    elif twin == "texel":
        tex.data = np.roll(tex.data, 1, axis=1)       # one texel
    return scene


@pytest.mark.parametrize("name, twin", [("checkerboard", "colour"), ("checkerboard", "to_uv"),
                                        ("bitmap", "texel"), ("texture_conductor", "all_2pc")])
def test06_parity_sees_texture_errors(name, twin):
    """Negative twins of test05 at the same budget: color0 × 1.02, the checker's to_uv offset by
    an eighth of its period, the floor bitmap shifted by one texel, the conductors' textures × 1.02."""
    path = PLUGINS / f"{name}.xml"
    ok, why = seed_parity(_ours_seeds(_perturbed(name, twin)), _mitsuba_seeds(path))
    assert not ok, f"{name}/{twin}: went undetected ({why})"


# ---- Refusals --------------------------------------------------------------------------------

@pytest.mark.parametrize("method", ["spec_smis", "hero_mis"])
def test07_other_methods_refuse(method):
    """Methods that do not honour textures (the spectral ones; path reuse renders them,
    tests/test_path_reuse_textures.py) refuse in one line naming the texture plugin, the file, the
    BSDF and shape, and the alternative."""
    from harness.registry import get_method
    scene = load_scene(PLUGINS / "bitmap.xml")
    scene.rfilter = PixelFilter("box")
    with pytest.raises(ValueError, match=rf"^method '{method}' does not render the 'bitmap' texture of .*bitmap\.xml "
                                         r"\(bsdf 'floor_mat', shape 'floor'\): use method 'pt', or a constant "
                                         r"<rgb> colour in its BSDF$"):
        get_method(method).make().render(scene, Budget(samples=1))


def test07_photon_planes_refuse():
    from harness.registry import get_method
    scene = load_scene(PLUGINS / "checkerboard.xml")
    scene.rfilter = PixelFilter("box")
    with pytest.raises(ValueError, match=r"^method '\w+' does not render the 'checkerboard' texture of "):
        get_method("pp_smis_all_k2").make().render(scene, Budget(samples=1))


def _write(tmp_path, bsdf: str, shape: str = '<shape type="rectangle" id="thing">') -> str:
    src = (PLUGINS / "checkerboard.xml").read_text()
    start = src.index('    <shape type="rectangle" id="floor">')
    end = src.index('    <shape type="rectangle" id="light">')
    body = f"    {shape}\n        {bsdf}\n    </shape>\n"
    p = tmp_path / "t.xml"
    p.write_text(src[:start] + body + src[end:])
    return str(p)


CHECKER = '<texture type="checkerboard" name="reflectance"/>'


@pytest.mark.parametrize("bsdf, shape, pattern", [
    (f'<bsdf type="blendbsdf"><float name="weight" value="0.5"/><bsdf type="diffuse">{CHECKER}</bsdf>'
     '<bsdf type="conductor"/></bsdf>', None, r"'checkerboard' in .*t\.xml: shape 'thing': a 'checkerboard' texture "
                                             r"is supported as the reflectance of a diffuse or the specular_reflectance of a "
                                             r"conductor .* not inside 'blendbsdf'"),
    (f'<bsdf type="plastic">{CHECKER.replace("reflectance", "diffuse_reflectance")}</bsdf>', None,
     r"'plastic' in .*t\.xml.*'diffuse_reflectance' is a 'checkerboard' texture"),
    (f'<bsdf type="diffuse">{CHECKER}</bsdf>', '<shape type="sphere" id="thing">',
     r"'checkerboard' in .*t\.xml: shape 'thing': textures on a tessellated 'sphere' are not supported"),
])
def test08_unsupported_texture_uses_refuse(tmp_path, bsdf, shape, pattern):
    """Textures where the path tracer cannot honour them are refused at load, in one line."""
    from transport.errors import UnsupportedPluginError
    args = (tmp_path, bsdf) if shape is None else (tmp_path, bsdf, shape)
    with pytest.raises(UnsupportedPluginError, match=pattern) as err:
        load_scene(_write(*args))
    assert "\n" not in str(err.value)


def test09_coverage_rows_of_textures():
    """``cmis-bench coverage``'s texture rows: a checkerboard and a bitmap as the box's diffuse
    reflectance are at parity; a textured plastic is refused in one line naming the XML plugin."""
    from test_parity import PLUGIN_SPP, SEEDS

    from harness.coverage import VARIANTS, coverage_rows
    pick = {"checkerboard reflectance", "bitmap reflectance (nearest, mirror)", "plastic textured diffuse_reflectance"}
    rows = {r["plugin"]: r for r in coverage_rows([v for v in VARIANTS if v[0] in pick], seeds=SEEDS,
                                                  spp=PLUGIN_SPP)}
    assert set(rows) == pick
    assert rows["checkerboard reflectance"]["status"] == "parity", rows["checkerboard reflectance"]
    assert rows["bitmap reflectance (nearest, mirror)"]["status"] == "parity", rows
    plastic = rows["plastic textured diffuse_reflectance"]
    assert plastic["status"] == "refused" and "'diffuse_reflectance' is a 'checkerboard' texture" in plastic["detail"]


def test10_mesh_without_texcoords_uses_barycentrics(scalar_rgb, tmp_path):
    """A mesh without texcoords (the icosphere OBJ) gets ``uv = (b1, b2)`` as in Mitsuba: our hit UVs
    equal Mitsuba's ``si.uv`` at its own intersections; swapping the barycentrics (the twin) does not."""
    from transport.textures import hit_uv
    mi = scalar_rgb
    mesh = PLUGINS.parent / "meshes" / "icosphere.obj"
    src = (PLUGINS / "checkerboard.xml").read_text().replace(
        '<shape type="cube" id="box">', f'<shape type="obj" id="box"><string name="filename" value="{mesh}"/>')
    path = tmp_path / "nouv.xml"
    path.write_text(src)
    scene = load_scene(path)
    ms = mi.load_file(str(path), optimize=False)
    box = [s.id for s in scene.shapes].index("box")
    assert not scene.prim_has_uv[scene.prim_shape == box].any()
    rng = np.random.default_rng(3)
    n = 600
    o = scene.camera.origin + np.zeros((n, 3))
    d = np.column_stack([rng.uniform(-0.6, 0.6, n), rng.uniform(0.0, 1.1, n), rng.uniform(-0.6, 0.6, n)]) - o
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    hit = scene.tracer.intersect(o, d)
    ours, swapped, ref = [], [], []
    for k in np.flatnonzero((hit.prim >= 0) & (scene.prim_shape[np.maximum(hit.prim, 0)] == box)):
        si = ms.ray_intersect(mi.Ray3f(mi.Point3f(*o[k]), mi.Vector3f(*d[k])))
        if si.is_valid() and si.shape.id() == "box":
            ours.append(hit_uv(scene, hit.prim[k:k + 1], hit.u[k:k + 1], hit.v[k:k + 1])[0])
            swapped.append(hit_uv(scene, hit.prim[k:k + 1], hit.v[k:k + 1], hit.u[k:k + 1])[0])
            ref.append(np.array(si.uv))
    assert len(ref) > 200
    assert np.abs(np.array(ours) - np.array(ref)).max() < 1e-4
    assert np.abs(np.array(swapped) - np.array(ref)).max() > 1e-2


def test11_bitmaps_are_generated(tmp_path):
    """scenes/make_textures.py regenerates the committed PNGs byte for byte."""
    from scenes import make_textures
    written = make_textures.write(tmp_path / "a.png", tmp_path / "b.png", tmp_path / "c.png")
    for new, old in zip(written, (make_textures.OUT_A, make_textures.OUT_B, make_textures.OUT_C)):
        assert new.read_bytes() == old.read_bytes(), "run python -m scenes.make_textures"
