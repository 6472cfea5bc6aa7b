"""Generate the parity scenes (Mitsuba XML + one OBJ mesh) and the manifest scenes/pt.toml.

Run ``python -m scenes.make_scenes`` from the repository root (or ``python scenes/make_scenes.py``
from anywhere). The other generators import its XML and manifest helpers (``from scenes import
make_scenes as ms``; ``scenes/`` is a package). The output is a pure function of this script (no
randomness, fixed number formatting), so re-running it reproduces the committed files byte for
byte; ``tests/test_references.py`` checks that.

Scenes (all under ``scenes/pt/``; every XML declares and uses ``$width``, ``$height``, ``$spp``,
``$max_depth``; box reconstruction filter, independent sampler, float32 RGB film, ``path``
integrator):

``cbox_diffuse.xml``
    The Cornell box of ``mi.cornell_box()`` (same geometry, colours and light) with a box filter:
    rectangles, two cubes, one rectangular area light. max_depth 8.
``glossy.xml``
    Eight icospheres (``meshes/icosphere.obj``, vertex normals) on a diffuse floor before a
    two-sided diffuse wall, under a rectangular area light: roughconductor GGX at alpha 0.05,
    0.2, 0.5; roughconductor Beckmann at alpha 0.05, 0.2, 0.5; plastic; roughplastic (Beckmann,
    alpha 0.3). max_depth 8.
``glass_mirror.xml``
    The Cornell box with a glass icosphere (dielectric, int_ior 1.5, ext_ior 1) and a mirror cube
    (conductor, material none: R = 1) under a 1.2 x 1 light (large, so the caustics
    that only BSDF sampling finds are not too heavy-tailed for z-tests). max_depth 12.
``point_env.xml``
    A point light and a constant environment emitter over a diffuse floor with a cube and an
    icosphere. max_depth 6.
"""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
OUT = HERE / "pt"

# ------------------------------------------------------------------------------------------------
# Geometry helpers
# ------------------------------------------------------------------------------------------------


def fmt(x: float) -> str:
    """Fixed, short number formatting (reproducible across platforms)."""
    x = float(x)
    if abs(x) < 5e-13:
        x = 0.0
    s = f"{x:.9g}"
    return "0" if s == "-0" else s


def matrix_xml(M: np.ndarray, indent: str) -> str:
    vals = " ".join(fmt(v) for v in np.asarray(M, dtype=np.float64).ravel())
    return f'{indent}<transform name="to_world">\n{indent}    <matrix value="{vals}"/>\n{indent}</transform>'


def rect_matrix(center, u, v) -> np.ndarray:
    """to_world of a ``rectangle`` (local [-1,1]² at z=0, normal +z) with half-axes u, v.

    The normal (front side) is ``normalize(cross(u, v))``; the determinant stays positive so the
    triangle winding agrees with the normal.
    """
    u, v, c = (np.asarray(a, dtype=np.float64) for a in (u, v, center))
    n = np.cross(u, v)
    n = n / np.linalg.norm(n)
    M = np.eye(4)
    M[:3, 0], M[:3, 1], M[:3, 2], M[:3, 3] = u, v, n, c
    return M


def trs_matrix(translate=(0, 0, 0), rotate_y_deg=0.0, scale=(1, 1, 1)) -> np.ndarray:
    """translate · rotate_y · scale (the order of Mitsuba's nested transform tags, innermost first)."""
    a = math.radians(rotate_y_deg)
    c, s = math.cos(a), math.sin(a)
    R = np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])
    M = np.eye(4)
    M[:3, :3] = R @ np.diag(np.asarray(scale, dtype=np.float64))
    M[:3, 3] = translate
    return M


def icosphere(level: int) -> tuple[np.ndarray, np.ndarray]:
    """Unit icosphere: vertices (V, 3) on the sphere and outward-wound faces (F, 3)."""
    t = (1 + math.sqrt(5)) / 2
    V = [(-1, t, 0), (1, t, 0), (-1, -t, 0), (1, -t, 0), (0, -1, t), (0, 1, t), (0, -1, -t),
         (0, 1, -t), (t, 0, -1), (t, 0, 1), (-t, 0, -1), (-t, 0, 1)]
    V = [np.array(p, dtype=np.float64) / np.linalg.norm(p) for p in V]
    F = [(0, 11, 5), (0, 5, 1), (0, 1, 7), (0, 7, 10), (0, 10, 11), (1, 5, 9), (5, 11, 4),
         (11, 10, 2), (10, 7, 6), (7, 1, 8), (3, 9, 4), (3, 4, 2), (3, 2, 6), (3, 6, 8),
         (3, 8, 9), (4, 9, 5), (2, 4, 11), (6, 2, 10), (8, 6, 7), (9, 8, 1)]
    for _ in range(level):
        cache: dict[tuple[int, int], int] = {}

        def mid(i, j):
            key = (min(i, j), max(i, j))
            if key not in cache:
                m = V[i] + V[j]
                V.append(m / np.linalg.norm(m))
                cache[key] = len(V) - 1
            return cache[key]

        F2 = []
        for a, b, c in F:
            ab, bc, ca = mid(a, b), mid(b, c), mid(c, a)
            F2 += [(a, ab, ca), (b, bc, ab), (c, ca, bc), (ab, bc, ca)]
        F = F2
    V, F = np.array(V), np.array(F, dtype=np.int64)
    # Outward winding check: cross(v1-v0, v2-v0) · centroid > 0 for every face.
    n = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])
    assert np.all(np.einsum("ij,ij->i", n, V[F].mean(axis=1)) > 0)
    return V, F


def write_obj(path: Path, V: np.ndarray, F: np.ndarray):
    """OBJ with per-vertex normals (= positions on the unit sphere), faces ``f a//a b//b c//c``."""
    lines = ["# unit icosphere written by scenes/make_scenes.py (vertex normals = positions)"]
    lines += [f"v {x:.6f} {y:.6f} {z:.6f}" for x, y, z in V]
    lines += [f"vn {x:.6f} {y:.6f} {z:.6f}" for x, y, z in V]
    lines += [f"f {a + 1}//{a + 1} {b + 1}//{b + 1} {c + 1}//{c + 1}" for a, b, c in F]
    path.write_text("\n".join(lines) + "\n")


# ------------------------------------------------------------------------------------------------
# XML pieces (shared by every generator in scenes/)
# ------------------------------------------------------------------------------------------------


def vec(values) -> str:
    """``x, y, z`` with :func:`fmt`; a string is taken as already written."""
    return values if isinstance(values, str) else ", ".join(fmt(x) for x in values)


def scene_start(comment: str, script: str, size: int, spp: int) -> str:
    """XML declaration, the comment naming ``scenes/<script>``, ``<scene>`` and the ``$width``,
    ``$height`` (both ``size``) and ``$spp`` defaults."""
    return f"""<?xml version="1.0" encoding="utf-8"?>
<!-- {comment}
     Generated by scenes/{script}: do not edit by hand. -->
<scene version="3.0.0">
    <default name="width" value="{size}"/>
    <default name="height" value="{size}"/>
    <default name="spp" value="{spp}"/>
"""


def header(max_depth: int, comment: str, script: str = "make_scenes.py", size: int = 128,
           extra_defaults: str = "", integrator: str = "path") -> str:
    """:func:`scene_start`, the ``$max_depth`` default (and ``extra_defaults``, whole lines) and an
    integrator that reads ``$max_depth``."""
    return scene_start(comment, script, size, 16) + f"""    <default name="max_depth" value="{max_depth}"/>
{extra_defaults}
    <integrator type="{integrator}">
        <integer name="max_depth" value="$max_depth"/>
    </integrator>
"""


def sensor(origin, target, up=(0, 1, 0), fov=39.3077, medium: str | None = None) -> str:
    """Perspective camera, independent sampler, float32 RGB film with a box filter; ``medium``: the
    id of the medium the camera sits in."""
    inside = f'        <ref name="medium" id="{medium}"/>\n' if medium else ""
    return f"""
    <sensor type="perspective">
        <float name="fov" value="{fmt(fov)}"/>
        <string name="fov_axis" value="x"/>
        <transform name="to_world">
            <lookat origin="{vec(origin)}" target="{vec(target)}" up="{vec(up)}"/>
        </transform>
{inside}        <sampler type="independent">
            <integer name="sample_count" value="$spp"/>
        </sampler>
        <film type="hdrfilm">
            <integer name="width" value="$width"/>
            <integer name="height" value="$height"/>
            <string name="pixel_format" value="rgb"/>
            <string name="component_format" value="float32"/>
            <rfilter type="box"/>
        </film>
    </sensor>
"""


def rgb(name: str, value) -> str:
    return f'<rgb name="{name}" value="{vec(value)}"/>'


def bsdf(kind: str, params: list[str], id_: str | None = None) -> str:
    """A BSDF with the given parameter elements: with ``id_`` a top-level one (after a newline),
    else one nested in a shape (as ``shape``'s ``bsdf_inline``)."""
    if id_ is None:
        return "\n".join([f'        <bsdf type="{kind}">', *(f"            {p}" for p in params), "        </bsdf>"])
    return "\n".join(["", f'    <bsdf type="{kind}" id="{id_}">', *(f"        {p}" for p in params), "    </bsdf>"])


def diffuse(id_: str, refl) -> str:
    return bsdf("diffuse", [rgb("reflectance", refl)], id_)


def roughconductor(dist: str, alpha: float, eta, k, id_: str | None = None) -> str:
    return bsdf("roughconductor", [f'<string name="distribution" value="{dist}"/>',
                                   f'<float name="alpha" value="{fmt(alpha)}"/>', rgb("eta", eta), rgb("k", k)], id_)


#: int_ior 1.5 (glass) in air, the parameters of the dielectric and plastic BSDFs.
GLASS_IOR = ['<float name="int_ior" value="1.5"/>', '<float name="ext_ior" value="1"/>']


def shape(kind: str, id_: str, M=None, bsdf_ref: str | None = None, bsdf_inline: str | None = None,
          emitter_radiance=None, filename: str | None = None) -> str:
    """A shape: ``M`` is its to_world matrix (or the ``<transform>`` XML, or None); an area light
    when ``emitter_radiance`` is given (an RGB triple, or the radiance element's XML)."""
    body = []
    if filename is not None:
        body.append(f'        <string name="filename" value="{filename}"/>')
    if M is not None:
        body.append(M if isinstance(M, str) else matrix_xml(M, "        "))
    if bsdf_ref is not None:
        body.append(f'        <ref id="{bsdf_ref}"/>')
    if bsdf_inline is not None:
        body.append(bsdf_inline)
    if emitter_radiance is not None:
        radiance = emitter_radiance if isinstance(emitter_radiance, str) else rgb("radiance", emitter_radiance)
        body.append(f'        <emitter type="area">\n            {radiance}\n        </emitter>')
    return f'\n    <shape type="{kind}" id="{id_}">\n' + "\n".join(body) + "\n    </shape>"


def rect(id_: str, center, u, v, bsdf_ref: str, emitter_radiance=None) -> str:
    """A ``rectangle`` (see :func:`rect_matrix`)."""
    return shape("rectangle", id_, rect_matrix(center, u, v), bsdf_ref, emitter_radiance=emitter_radiance)


# Colours and light of mi.cornell_box()
WHITE = (0.885809, 0.698859, 0.666422)
RED = (0.570068, 0.0430135, 0.0443706)
GREEN = (0.105421, 0.37798, 0.076425)
CBOX_LIGHT = (18.387, 13.9873, 6.75357)
# RGB eta/k of gold and copper as Mitsuba's RGB variants convert the presets, given
# explicitly so no spectral preset lookup is needed.
AU_ETA, AU_K = (0.143, 0.375, 1.442), (3.983, 2.386, 1.603)
CU_ETA, CU_K = (0.200, 0.924, 1.102), (3.912, 2.452, 2.142)


def cbox_bsdfs(white=WHITE) -> str:
    """The BSDFs ``white``, ``red`` and ``green`` of :func:`cbox_walls`."""
    return diffuse("white", white) + diffuse("red", RED) + diffuse("green", GREEN)


def cbox_walls(floor: str = "white") -> str:
    """Floor, ceiling, back wall, red (left) and green (right) walls of the Cornell box, facing in."""
    return "".join([
        rect("floor", (0, -1, 0), (1, 0, 0), (0, 0, -1), floor),
        rect("ceiling", (0, 1, 0), (1, 0, 0), (0, 0, 1), "white"),
        rect("back", (0, 0, -1), (1, 0, 0), (0, 1, 0), "white"),
        rect("red-wall", (-1, 0, 0), (0, 0, -1), (0, 1, 0), "red"),
        rect("green-wall", (1, 0, 0), (0, 0, 1), (0, 1, 0), "green"),
    ])


def cbox_boxes() -> str:
    """The two boxes of ``mi.cornell_box()``."""
    return (shape("cube", "small-box", trs_matrix((0.335, -0.7, 0.38), -17.0, (0.3, 0.3, 0.3)), "white")
            + shape("cube", "large-box", trs_matrix((-0.33, -0.4, -0.28), 18.25, (0.3, 0.61, 0.3)), "white"))


def cbox_light(half_x=0.23, half_z=0.19, radiance=CBOX_LIGHT, bsdf_ref="white") -> str:
    """The ceiling light, facing down (u = +x, v = +z: cross(u, v) = -y)."""
    return rect("light", (0, 0.99, 0.01), (half_x, 0, 0), (0, 0, half_z), bsdf_ref, radiance)


# ------------------------------------------------------------------------------------------------
# Scenes
# ------------------------------------------------------------------------------------------------


def cbox_diffuse() -> str:
    s = header(8, "Diffuse Cornell box (geometry and colours of mi.cornell_box()), box filter.")
    s += sensor((0, 0, 3.9), (0, 0, 0))
    s += cbox_bsdfs() + "\n"
    s += cbox_walls() + cbox_boxes() + cbox_light()
    return s + "\n</scene>\n"


def glossy() -> str:
    s = header(8, "Glossy parity scene: roughconductor GGX/Beckmann at several alphas, plastic, "
                  "roughplastic on icospheres under a rectangular area light.")
    s += sensor((0, 1.3, 4.4), (0, -0.45, 0), fov=42.0)
    s += diffuse("floor-bsdf", (0.5, 0.5, 0.5))
    s += ('\n    <bsdf type="twosided" id="wall-bsdf">\n' + bsdf("diffuse", [rgb("reflectance", (0.35, 0.4, 0.45))])
          + "\n    </bsdf>\n")
    s += rect("floor", (0, -1, 0), (3, 0, 0), (0, 0, -3), "floor-bsdf")
    s += rect("wall", (0, 0.5, -1.5), (3, 0, 0), (0, 1.5, 0), "wall-bsdf")
    s += diffuse("black", (0, 0, 0)) + "\n"
    s += rect("light", (0, 2.2, 0.6), (1.2, 0, 0), (0, 0, 0.5), "black", (6.0, 5.6, 5.0))
    materials = [
        ("ggx-a005", roughconductor("ggx", 0.05, AU_ETA, AU_K)),
        ("ggx-a02", roughconductor("ggx", 0.2, AU_ETA, AU_K)),
        ("ggx-a05", roughconductor("ggx", 0.5, AU_ETA, AU_K)),
        ("plastic", bsdf("plastic", [rgb("diffuse_reflectance", (0.1, 0.25, 0.6)), *GLASS_IOR])),
        ("beckmann-a005", roughconductor("beckmann", 0.05, CU_ETA, CU_K)),
        ("beckmann-a02", roughconductor("beckmann", 0.2, CU_ETA, CU_K)),
        ("beckmann-a05", roughconductor("beckmann", 0.5, CU_ETA, CU_K)),
        ("roughplastic", bsdf("roughplastic", ['<string name="distribution" value="beckmann"/>',
                                               '<float name="alpha" value="0.3"/>',
                                               rgb("diffuse_reflectance", (0.6, 0.15, 0.1)), *GLASS_IOR])),
    ]
    r = 0.32
    for i, (name, material) in enumerate(materials):
        row, col = divmod(i, 4)
        x = -1.2 + 0.8 * col
        z = -0.55 + 1.0 * row
        s += shape("obj", f"sphere-{name}", trs_matrix((x, -1 + r, z), 0.0, (r, r, r)),
                   bsdf_inline=material, filename="meshes/icosphere.obj")
    return s + "\n</scene>\n"


def glass_mirror() -> str:
    s = header(12, "Glass (dielectric icosphere) and mirror (conductor cube) in the Cornell box.")
    s += sensor((0, 0, 3.9), (0, 0, 0))
    s += cbox_bsdfs() + "\n"
    s += cbox_walls()
    s += shape("obj", "glass-sphere", trs_matrix((0.4, -0.62, 0.3), 0.0, (0.38, 0.38, 0.38)),
               bsdf_inline=bsdf("dielectric", GLASS_IOR), filename="meshes/icosphere.obj")
    s += shape("cube", "mirror-box", trs_matrix((-0.4, -0.45, -0.35), 40.0, (0.3, 0.55, 0.3)),
               bsdf_inline=bsdf("conductor", ['<string name="material" value="none"/>']))
    s += cbox_light(0.6, 0.5, (3.5, 3.0, 2.0))
    return s + "\n</scene>\n"


def point_env() -> str:
    s = header(6, "Point light and constant environment over a diffuse floor with a cube and an icosphere.")
    s += sensor((0, 1.0, 4.0), (0, -0.4, 0))
    s += diffuse("grey", (0.6, 0.6, 0.6)) + diffuse("orange", (0.8, 0.4, 0.1))
    s += diffuse("blue", (0.15, 0.3, 0.7)) + "\n"
    s += rect("floor", (0, -1, 0), (2.5, 0, 0), (0, 0, -2.5), "grey")
    s += shape("cube", "cube", trs_matrix((-0.55, -0.6, -0.2), 30.0, (0.4, 0.4, 0.4)), "orange")
    s += shape("obj", "sphere", trs_matrix((0.6, -0.55, 0.3), 0.0, (0.45, 0.45, 0.45)), "blue",
               filename="meshes/icosphere.obj")
    s += f"""
    <emitter type="point" id="point-light">
        <point name="position" x="0.3" y="1.6" z="1.2"/>
        {rgb("intensity", (6.0, 5.5, 4.5))}
    </emitter>

    <emitter type="constant" id="sky">
        {rgb("radiance", (0.25, 0.3, 0.4))}
    </emitter>
"""
    return s + "\n</scene>\n"


SCENES = {
    "cbox_diffuse": cbox_diffuse,
    "glossy": glossy,
    "glass_mirror": glass_mirror,
    "point_env": point_env,
}

# ------------------------------------------------------------------------------------------------
# Manifests (shared by every generator in scenes/)
# ------------------------------------------------------------------------------------------------


class Raw(str):
    """A manifest value that is already TOML (written as is)."""


def toml_value(v) -> str:
    """TOML of a manifest value: str, bool, int, float, list or (inline) dict."""
    if isinstance(v, Raw):
        return v
    if isinstance(v, dict):
        items = ", ".join(f"{k} = {toml_value(x)}" for k, x in v.items())
        return f"{{ {items} }}" if items else "{ }"
    if isinstance(v, list):
        return "[" + ", ".join(toml_value(x) for x in v) + "]"
    if isinstance(v, str):
        return f'"{v}"'
    if isinstance(v, bool):
        return "true" if v else "false"
    return repr(v)


def manifest_entry(name: str, comment: str | None, keys: dict, profiles: dict[str, dict]) -> str:
    """The table ``[scene.<name>]`` (after a blank line and the comment) and one table
    ``[scene.<name>.profile.<profile>]`` per profile."""
    s = f"\n# {comment}\n" if comment else "\n"
    s += f"[scene.{name}]\n" + "".join(f"{k} = {toml_value(v)}\n" for k, v in keys.items())
    for profile, settings in profiles.items():
        s += f"\n[scene.{name}.profile.{profile}]\n" + "".join(f"{k} = {toml_value(v)}\n" for k, v in settings.items())
    return s


# Manifest entry name -> (file stem, one-line description)
MANIFEST = {
    "cbox_diffuse": ("cbox_diffuse", "diffuse Cornell box, area light"),
    "pt_glossy": ("glossy", "roughconductor GGX/Beckmann alpha 0.05-0.5, plastic, roughplastic"),
    "pt_glass_mirror": ("glass_mirror", "dielectric icosphere and conductor mirror cube in a Cornell box"),
    "pt_point_env": ("point_env", "point light and constant environment"),
}
PROFILES = {
    "quick": dict(resolution=[64, 64], reference_spp=2048, samples=[4, 16, 64], seconds=[0.5, 1.0, 2.0], seeds=3),
    "paper-full": dict(resolution=[256, 256], reference_spp=8192, samples=[4, 16, 64, 256],
                       seconds=[2.0, 5.0, 10.0, 20.0], seeds=5),
}


def manifest() -> str:
    s = ("# Parity scenes (application 'pt'). Generated by scenes/make_scenes.py.\n"
         "# Quick: our PT at <= 64 spp against Mitsuba at 2048 spp (>= 16x the samples).\n")
    for name, (stem, desc) in MANIFEST.items():
        keys = dict(file=f"pt/{stem}.xml", application="pt", methods=["pt"], reference={"variant": "rgb"}, params={})
        s += manifest_entry(name, desc, keys, PROFILES)
    return s


def write_scenes(out: Path, scenes: dict, manifest_path: Path, manifest_text: str,
                 icosphere_level: int = 2) -> list[Path]:
    """Write ``out/meshes/icosphere.obj``, ``out/<stem>.xml`` of every ``{stem: () -> XML}`` and the
    manifest; return the written paths."""
    (out / "meshes").mkdir(parents=True, exist_ok=True)
    obj = out / "meshes" / "icosphere.obj"
    write_obj(obj, *icosphere(icosphere_level))
    written = [obj]
    for stem, make in scenes.items():
        p = out / f"{stem}.xml"
        p.write_text(make())
        written.append(p)
    manifest_path.write_text(manifest_text)
    return written + [manifest_path]


def generate(root: Path = HERE) -> list[Path]:
    """Write every scene, the mesh and the manifest under ``root``; return the written paths."""
    return write_scenes(root / "pt", SCENES, root / "pt.toml", manifest())


if __name__ == "__main__":
    for p in generate():
        print(p.relative_to(HERE.parent))
