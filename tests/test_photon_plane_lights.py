"""Photon planes from mesh lights, parallelogram lights and the scene's single-scattering meaning.

* Lights from triangle meshes: pp_room with its light as a two-triangle OBJ renders the rectangle's
  image seed for seed with every registered photon-plane method; any triangulation, vertex order,
  diagonal or orientation of a rectangle gives its corners; vertex normals decide the emitting side;
  meshes that are not planar parallelograms get a one-line error naming the shape and why.
* Parallelogram (skewed) lights: light coordinates, chord density, compiled = numpy, and every
  method unbiased against Mitsuba, with twins that fail.
* Scenes whose Mitsuba meaning is not single scattering (max_depth, hide_emitters, integrator, lit
  surfaces, camera outside the medium) and bad budgets / resolutions: one-line errors.

Helpers and budgets are those of ``tests/test_photon_planes.py``.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from test_photon_planes import (ALL_PLANE_METHODS, REF_INTEGRATOR, REF_SPP, RES, SCENES, _compiled_vs_numpy,
                                _hand_scene, _independent_renders, _method, _pass_ztest, _ztest)
from transport.errors import SceneError
from transport.photon_planes import UALPHA
from transport.result import Budget
from transport.scene import HomogeneousMedium


def _plane_method_names():
    """Every registered photon-plane method but the 1-spp twins (same weights, one camera ray)."""
    from harness.registry import methods_for
    return sorted(m.name for m in methods_for("photon_planes") if not m.name.endswith("_1spp"))


def _render_all(scene, seed):
    return {name: _method(name, samples_per_pass=256).render(scene, Budget(samples=512), seed=seed).image
            for name in _plane_method_names()}


def test01_obj_light_renders_like_the_rectangle(tmp_path):
    """pp_room_obj (pp_room with its light as a two-triangle OBJ) gives the rectangle's light
    parametrisation exactly, and every registered photon-plane method renders the same image seed
    for seed. Twin: the same OBJ split along the other diagonal is the same parallelogram with
    another origin corner, so the images differ seed for seed (the comparison can fail)."""
    from transport.photon_planes import photon_plane_setup
    from transport.scene import load_scene
    p = {"width": 24, "height": 20}
    rect = load_scene(SCENES / "pp_room.xml", params=p)
    mesh = load_scene(SCENES / "pp_room_obj.xml", params=p)
    assert mesh.shapes[1].kind == "obj" and "rect_light" in mesh.features
    a, b = rect.rect_lights[0], mesh.rect_lights[0]
    for f in ("origin", "u", "v", "u_len", "v_len", "normal", "radiance"):
        assert np.array_equal(getattr(a, f), getattr(b, f)), f
    sa, sb = photon_plane_setup(rect), photon_plane_setup(mesh)
    for f in ("origin", "u", "v", "n", "ul", "vl", "radiance"):
        assert np.array_equal(getattr(sa.lights, f), getattr(sb.lights, f)), f
    assert np.array_equal(sa.triangles, sb.triangles)
    names = _plane_method_names()
    assert len(names) >= 8
    for seed in (1, 2):
        ia, ib = _render_all(rect, seed), _render_all(mesh, seed)
        for name in names:
            assert ia[name].max() > 0, name
            assert np.array_equal(ia[name], ib[name]), (name, seed, np.abs(ia[name] - ib[name]).max())
    # Twin: the other diagonal (faces 1 2 4 / 1 4 3): origin corner moves, the sampling changes.
    other = _mesh_light_scene(tmp_path, "other_diagonal", p)
    c = other.rect_lights[0]
    assert not np.array_equal(c.origin, a.origin)
    assert np.isclose(c.u_len * c.v_len, a.u_len * a.v_len) and np.allclose(c.normal, a.normal)
    io = _render_all(other, 1)
    ia = _render_all(rect, 1)
    assert not np.array_equal(io["pp_ualpha"], ia["pp_ualpha"])
    assert abs(io["pp_ualpha"].mean() / ia["pp_ualpha"].mean() - 1) < 0.2   # the same light, other noise


def test01b_ply_light_renders_like_the_rectangle(tmp_path):
    """The same light as an ASCII PLY (Mitsuba keeps a PLY's vertex order): the rectangle's
    parametrisation and image, seed for seed."""
    from transport.scene import load_scene
    p = {"width": 16, "height": 12}
    rect = load_scene(SCENES / "pp_room.xml", params=p)
    V = rect.shapes[1].V
    ply = ["ply", "format ascii 1.0", "element vertex 4", "property float x", "property float y",
           "property float z", "element face 2", "property list uchar int vertex_indices", "end_header"]
    ply += [" ".join(f"{float(np.float32(c))!r}" for c in row) for row in V] + ["3 1 2 0", "3 1 3 2"]
    (tmp_path / "light.ply").write_text("\n".join(ply) + "\n")
    xml = (SCENES / "pp_room_obj.xml").read_text().replace('<shape type="obj" id="light">',
                                                           '<shape type="ply" id="light">')
    (tmp_path / "ply.xml").write_text(xml.replace('value="pp_room_light.obj"', f'value="{tmp_path / "light.ply"}"'))
    mesh = load_scene(tmp_path / "ply.xml", params=p)
    assert mesh.shapes[1].kind == "ply"
    a, b = rect.rect_lights[0], mesh.rect_lights[0]
    for f in ("origin", "u", "v", "u_len", "v_len", "normal"):
        assert np.array_equal(getattr(a, f), getattr(b, f)), f
    for name in ("pp_smis_all_k2", "pp_dmis", "ss_bruteforce"):
        ia = _method(name, samples_per_pass=256).render(rect, Budget(samples=256), seed=3).image
        ib = _method(name, samples_per_pass=256).render(mesh, Budget(samples=256), seed=3).image
        assert ia.max() > 0 and np.array_equal(ia, ib), name


_LIGHT_OBJS = {
    # corners of pp_room's light (y = 1.98, facing down), as OBJ text
    "other_diagonal": ["v -0.25 1.98 -0.25", "v 0.25 1.98 -0.25", "v -0.25 1.98 0.25", "v 0.25 1.98 0.25",
                       "f 1 2 4", "f 1 4 3"],
    "trapezoid": ["v -0.25 1.98 -0.25", "v 0.25 1.98 -0.25", "v -0.1 1.98 0.25", "v 0.1 1.98 0.25",
                  "f 2 3 1", "f 2 4 3"],
    "non_planar": ["v -0.25 1.98 -0.25", "v 0.25 1.98 -0.25", "v -0.25 1.98 0.25", "v 0.25 1.9 0.25",
                   "f 2 3 1", "f 2 4 3"],
    "skewed": ["v -0.25 1.98 -0.25", "v 0.25 1.98 -0.25", "v -0.1 1.98 0.25", "v 0.4 1.98 0.25",
               "f 2 3 1", "f 2 4 3"],
    "triangle": ["v -0.25 1.98 -0.25", "v 0.25 1.98 -0.25", "v -0.25 1.98 0.25", "f 2 3 1"],
    "overlap": ["v -0.25 1.98 -0.25", "v 0.25 1.98 -0.25", "v -0.25 1.98 0.25", "v 0.25 1.98 0.25",
                "f 2 3 1", "f 2 4 3", "f 2 3 1"],
    "mixed_winding": ["v -0.25 1.98 -0.25", "v 0.25 1.98 -0.25", "v -0.25 1.98 0.25", "v 0.25 1.98 0.25",
                      "f 2 3 1", "f 2 3 4"],
    "normals_up": ["v -0.25 1.98 -0.25", "v 0.25 1.98 -0.25", "v -0.25 1.98 0.25", "v 0.25 1.98 0.25",
                   "vn 0 1 0", "f 2//1 3//1 1//1", "f 2//1 4//1 3//1"],
    "normals_tilted": ["v -0.25 1.98 -0.25", "v 0.25 1.98 -0.25", "v -0.25 1.98 0.25", "v 0.25 1.98 0.25",
                       "vn 0.3 -1 0", "f 2//1 3//1 1//1", "f 2//1 4//1 3//1"],
}


def _mesh_light_scene(tmp_path, case, params):
    """pp_room_obj with its OBJ replaced by ``_LIGHT_OBJS[case]`` (written to ``tmp_path``)."""
    from transport.scene import load_scene
    d = Path(tmp_path)
    obj = d / f"{case}.obj"
    obj.write_text("\n".join(_LIGHT_OBJS[case]) + "\n")
    xml = (SCENES / "pp_room_obj.xml").read_text().replace('value="pp_room_light.obj"', f'value="{obj}"')
    path = d / f"{case}.xml"
    path.write_text(xml)
    return load_scene(path, params=params)


@pytest.mark.parametrize("case,reason", [
    ("trapezoid", "its four corners are not a parallelogram"),
    ("non_planar", "it is not planar"),
    ("triangle", "its outline has 3 corners, not 4"),
    ("overlap", "its triangles overlap"),
    ("mixed_winding", "its triangles do not all face the same side"),
    ("normals_tilted", "its vertex normals are not all the plane's normal"),
])
def test02_bad_mesh_lights_one_line_error(tmp_path, case, reason):
    """A mesh light that is not a planar rectangle: every single-scattering method refuses it with
    one line naming the shape and why; the scene itself still loads (other methods take any mesh)."""
    scene = _mesh_light_scene(tmp_path, case, {"width": 8, "height": 8})
    for name in ("pp_analytic", "pp_smis_all_k2", "ss_bruteforce"):
        with pytest.raises(SceneError) as exc:
            _method(name).render(scene, Budget(samples=16))
        msg = str(exc.value)
        assert "'light'" in msg and reason in msg and "\n" not in msg, msg


def _rect(n_seed=0):
    """A rotated 0.7 × 0.3 rectangle in 3-D: corners c0..c3 (counter-clockwise about its normal)."""
    rng = np.random.default_rng(n_seed)
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    u, v = q[:, 0] * 0.7, q[:, 1] * 0.3
    o = rng.normal(size=3)
    return np.array([o, o + u, o + u + v, o + v]), np.cross(u, v) / np.linalg.norm(np.cross(u, v))


def _triangulations(C):
    """(V, F, facing) triangulations of the quad ``C`` (counter-clockwise): both diagonals, rotated
    and reordered faces, reversed winding, split vertices, a centre fan and a 3 × 3 grid."""
    out = []
    for diag in ([[0, 1, 2], [0, 2, 3]], [[1, 2, 3], [1, 3, 0]]):
        F = np.array(diag)
        out += [(C, F, 1), (C, np.roll(F, 1, axis=1), 1), (C, F[::-1], 1), (C, F[:, ::-1], -1)]
    perm = np.array([2, 0, 3, 1])              # vertex buffer in another order
    inv = np.argsort(perm)
    out.append((C[perm], inv[np.array([[0, 1, 2], [0, 2, 3]])], 1))
    out.append((np.concatenate([C, C[[0, 2]]]), np.array([[0, 1, 2], [4, 5, 3]]), 1))     # split vertices
    centre = C.mean(axis=0)
    out.append((np.concatenate([C, centre[None]]), np.array([[k, (k + 1) % 4, 4] for k in range(4)]), 1))
    s = np.linspace(0, 1, 4)
    G = np.array([C[0] + a * (C[1] - C[0]) + b * (C[3] - C[0]) for b in s for a in s])
    F = []
    for j in range(3):
        for i in range(3):
            k = 4 * j + i
            F += [[k, k + 1, k + 5], [k, k + 5, k + 4]]
    out.append((G, np.array(F), 1))
    return out


def test03_parallelogram_corners_any_triangulation():
    """Any triangulation, vertex order, diagonal or face order of a rectangle gives its four corners,
    its area and the emitting side of the winding; Mitsuba's rectangle triangles give the
    rectangle's own parametrisation (vertex 0, edges to vertices 1 and 2)."""
    from transport.quad_lights import parallelogram_corners
    for seed in range(3):
        C, n = _rect(seed)
        area = float(np.linalg.norm(np.cross(C[1] - C[0], C[3] - C[0])))
        for V, F, facing in _triangulations(C):
            i0, i1, i2 = parallelogram_corners(V, F)
            o, pu, pv = V[i0], V[i1] - V[i0], V[i2] - V[i0]
            got = np.array([o, o + pu, o + pv, o + pu + pv])
            dist = np.linalg.norm(got[:, None, :] - C[None, :, :], axis=2)
            assert np.all(dist.min(axis=1) < 1e-12) and np.all(dist.min(axis=0) < 1e-12)
            cr = np.cross(pu, pv)
            assert np.isclose(np.linalg.norm(cr), area, rtol=1e-12)
            assert np.dot(cr, n) * facing > 0
    # Mitsuba's rectangle: vertices (-1,-1), (1,-1), (-1,1), (1,1), faces (1,2,0), (1,3,2).
    V = np.array([[-1.0, -1, 0], [1, -1, 0], [-1, 1, 0], [1, 1, 0]])
    assert parallelogram_corners(V, np.array([[1, 2, 0], [1, 3, 2]])) == (0, 1, 2)
    with pytest.raises(ValueError, match="zero area"):
        parallelogram_corners(V * [1.0, 0.0, 1.0], np.array([[1, 2, 0], [1, 3, 2]]))
    G, F, _ = _triangulations(_rect(0)[0])[-1]
    with pytest.raises(ValueError, match="hole or a crack"):
        parallelogram_corners(G, np.delete(F, 7, axis=0))
    # Vertex normals decide the emitting side (Mitsuba emits along them): all against the winding
    # flips it, mixed ones are refused.
    C, n = _rect(1)
    F = np.array([[0, 1, 2], [0, 2, 3]])
    i0, i1, i2 = parallelogram_corners(C, F, np.tile(-n, (4, 1)))
    assert np.dot(np.cross(C[i1] - C[i0], C[i2] - C[i0]), n) < 0
    assert parallelogram_corners(C, F, np.tile(n, (4, 1))) == parallelogram_corners(C, F)
    with pytest.raises(ValueError, match="vertex normals"):
        parallelogram_corners(C, F, np.array([n, n, -n, n]))


def test04_mesh_light_emits_on_its_normals_side(tmp_path):
    """An OBJ light whose vertex normals face up, against its downward winding: Mitsuba emits
    upwards, and so does the light the photon planes build from it."""
    scene = _mesh_light_scene(tmp_path, "normals_up", {"width": 8, "height": 8})
    np.testing.assert_allclose(scene.rect_lights[0].normal, [0, 1, 0], atol=1e-7)


_INTEGRATOR_XML = ('<integer name="max_depth" value="2"/>\n        <boolean name="hide_emitters" value="true"/>')


@pytest.mark.parametrize("case,edit,reason", [
    ("max_depth_0", ('value="2"/>\n        <boolean', 'value="0"/>\n        <boolean'), "max_depth = 0"),
    ("max_depth_1", ('value="2"/>\n        <boolean', 'value="1"/>\n        <boolean'), "max_depth = 1"),
    ("max_depth_3", ('value="2"/>\n        <boolean', 'value="3"/>\n        <boolean'), "max_depth = 3"),
    ("max_depth_inf", ('value="2"/>\n        <boolean', 'value="-1"/>\n        <boolean'), "max_depth = -1"),
    ("emitters_shown", ('name="hide_emitters" value="true"', 'name="hide_emitters" value="false"'),
     "set hide_emitters = true"),
    ("path_integrator", ('<integrator type="volpath">', '<integrator type="path">'), "which ignores media"),
    ("grey_walls", ('<rgb name="reflectance" value="0, 0, 0"/>', '<rgb name="reflectance" value="0.5, 0.5, 0.5"/>'),
     "non-black BSDF 'black'"),
    ("camera_outside", ('<ref name="medium" id="fog"/>', ''), "need the camera inside a homogeneous medium"),
])
def test05_scenes_that_are_not_single_scattering_are_refused(tmp_path, case, edit, reason):
    """The methods compute Mitsuba volpath's max_depth = 2, hide_emitters = true, black surfaces:
    any other meaning (max_depth 0, 1, 3 or ∞, emitters shown, a media-blind integrator, lit
    surfaces) or a camera outside the medium is refused with one line, by every photon-plane method
    and the brute force."""
    from transport.scene import load_scene
    text = (SCENES / "pp_room.xml").read_text()
    assert edit[0] in text
    path = tmp_path / f"{case}.xml"
    path.write_text(text.replace(edit[0], edit[1], 1))
    scene = load_scene(path, params={"width": 8, "height": 8})
    for name in _plane_method_names():
        with pytest.raises(SceneError) as exc:
            _method(name).render(scene, Budget(samples=16))
        msg = str(exc.value)
        assert reason in msg and "\n" not in msg, (name, msg)


def test06_bad_budgets_resolution_and_light_area(tmp_path):
    """Zero planes (per pass or in the budget), an image without pixels and a light of zero area
    (Mitsuba refuses to load an emitter without area; a hand-built one is refused here): one-line
    errors."""
    from transport.scene import load_scene
    text = (SCENES / "pp_room.xml").read_text().replace('<scale value="0.25, 0.25, 1"/>',
                                                        '<scale value="0.25, 0, 1"/>')
    (tmp_path / "flat.xml").write_text(text)
    with pytest.raises(SceneError, match="no probability mass") as exc:
        load_scene(tmp_path / "flat.xml", params={"width": 8, "height": 8})
    assert "\n" not in str(exc.value)
    flat = _hand_scene(ul=0.0)
    for name in _plane_method_names():
        with pytest.raises(SceneError, match="need lights of positive area; the light of emitter 0 has area 0"):
            _method(name).render(flat, Budget(samples=16))
    for name in _plane_method_names():
        with pytest.raises(ValueError, match='"samples_per_pass" must be >= 1'):
            _method(name, samples_per_pass=0)
    with pytest.raises(ValueError, match="Budget.samples must be a positive integer"):
        Budget(samples=0)
    with pytest.raises(SceneError, match="film width must be >= 1 pixel, got 0"):
        load_scene(SCENES / "pp_room.xml", params={"width": 0, "height": 16})
    scene = load_scene(SCENES / "pp_room.xml", params={"width": 4, "height": 16})
    scene.camera.width = 0  # a scene built by hand, past the loader's check
    for name in _plane_method_names():
        with pytest.raises(SceneError, match="need an image of at least 1 x 1 pixels, got 0 x 16"):
            _method(name).render(scene, Budget(samples=16))


def _skewed_scene(tmp_path, res):
    """pp_room with a parallelogram light of corner angle 73.3° (edges 0.5 and 0.522, OBJ)."""
    return _mesh_light_scene(tmp_path, "skewed", {"width": res, "height": res})


def test07_parallelogram_light_geometry(tmp_path):
    """A skewed parallelogram light: its corner and edges from the mesh; light coordinates round
    trip; the generator's chords have density ‖e‖/A (Crofton: E[A/‖e‖] = perimeter/π); and the
    compiled gatherer agrees with the numpy one for every stratified method."""
    from transport.photon_planes import LightArrays, MediumParams, generate_planes, light_local
    scene = _skewed_scene(tmp_path, 40)
    r = scene.rect_lights[0]
    np.testing.assert_allclose(r.origin, [-0.25, 1.98, -0.25], atol=1e-7)
    np.testing.assert_allclose(r.u * r.u_len, [0.5, 0, 0], atol=1e-7)
    np.testing.assert_allclose(r.v * r.v_len, [0.15, 0, 0.5], atol=1e-7)
    L = LightArrays.from_rect_lights([r])
    np.testing.assert_allclose(L.area, [0.25], rtol=1e-6)
    np.testing.assert_allclose(L.n, [[0, -1, 0]], atol=1e-7)
    rng = np.random.default_rng(4)
    ab = rng.random((100, 2)) * [L.ul[0], L.vl[0]]
    p = L.origin[0] + ab[:, :1] * L.u[0] + ab[:, 1:] * L.v[0]
    np.testing.assert_allclose(light_local(L, np.zeros(100, int), p), ab, atol=1e-12)
    med = MediumParams.from_medium(HomogeneousMedium(id="m", sigma_t=np.full(3, 0.5), albedo=np.full(3, 0.9)), 10.0)
    planes = generate_planes(L, med, {UALPHA: 400_000}, np.random.default_rng(5))
    est = L.area[0] / planes.len0
    mean_width = 2.0 * (L.ul[0] + L.vl[0]) / np.pi
    assert abs(est.mean() - mean_width) < 4 * est.std() / np.sqrt(len(est)), (est.mean(), mean_width)
    # the chord ends lie on the light's boundary, its start inside: light coordinates in [0, u_l] × [0, v_l]
    li = np.zeros(1000, int)
    for q in (planes.origin[:1000], planes.origin[:1000] + planes.e0[:1000]):
        x = light_local(L, li, q)
        raw = q - L.origin[0]
        assert np.allclose(L.origin[0] + x[:, :1] * L.u[0] + x[:, 1:] * L.v[0] - L.origin[0], raw, atol=1e-9)
        on_edge = np.minimum.reduce([x[:, 0], L.ul[0] - x[:, 0], x[:, 1], L.vl[0] - x[:, 1]])
        assert np.all(on_edge < 1e-9)
    for name in ALL_PLANE_METHODS:
        (a, ca), (b, cb) = _compiled_vs_numpy(scene, name).values()
        assert ca["plane_hits"] == cb["plane_hits"] > 10_000, name
        assert a.max() > 0 and np.all(np.isfinite(b)), name
        np.testing.assert_allclose(b, a, rtol=0, atol=1e-9 * a.max(), err_msg=name)


def test08_parallelogram_light_unbiased(tmp_path):
    """Every photon-plane method and the brute force on the skewed light, against Mitsuba (the
    tests of test_photon_planes.py test04/test05; 16 renders of 4096 planes; twin: those of
    pp_analytic 10 % too bright fail, as test06 there). pp_smis_all_k2 also with 32768 planes;
    twins: the same renders 2 % too bright, and with the error of treating the light as its
    u_l × v_l rectangle (the area 1/sin θ = 4.4 % too large, a constant factor), fail."""
    from harness.references import render_reference
    scene = _skewed_scene(tmp_path, RES)
    ref = render_reference(scene.path, spp=REF_SPP, passes=16, seed=7, variant="rgb",
                           integrator=REF_INTEGRATOR, params={"width": RES, "height": RES})
    ref = (np.asarray(ref.image, np.float64), np.asarray(ref.variance, np.float64))
    bf = _method("ss_bruteforce", samples_scale=1.0, samples_per_pass=16).render(scene, Budget(samples=256), seed=11)
    res = _ztest(bf.image.astype(np.float64), bf.variance, *ref)
    assert res.passed, res
    for name in ALL_PLANE_METHODS:
        imgs = _independent_renders(name, scene, seed=13, planes=4096)
        ok, p, z = _pass_ztest(imgs, *ref, 16)
        assert ok, (name, p, np.round(z[..., 0], 2))
        if name == "pp_analytic":
            assert not _pass_ztest([1.10 * im for im in imgs], *ref, 16)[0]
    imgs = _independent_renders("pp_smis_all_k2", scene, seed=17, planes=32768)
    ok, p, z = _pass_ztest(imgs, *ref, 16)
    assert ok, ("pp_smis_all_k2, 32768 planes", p)
    r = scene.rect_lights[0]
    rectangle_error = r.u_len * r.v_len / float(np.linalg.norm(np.cross(r.u * r.u_len, r.v * r.v_len)))
    assert rectangle_error > 1.04                     # u_l v_l / A = 1 / sin θ
    for factor in (1.02, rectangle_error):
        ok, p, z = _pass_ztest([factor * im for im in imgs], *ref, 16)
        assert not ok, (factor, p)
