"""Generate the path-reuse scenes (application 'path_reuse', paper §4) and scenes/path_reuse.toml.

Run ``python -m scenes.make_path_reuse``. The output is a pure function of this script (no
randomness, fixed number formatting). The XML helpers come from :mod:`scenes.make_scenes`.

Scenes (``scenes/path_reuse/``; every XML declares ``$width``, ``$height``, ``$spp``,
``$max_depth``; box filter, independent sampler, float32 RGB film, ``path`` integrator):

``pr_cbox.xml``
    The diffuse Cornell box of ``mi.cornell_box()`` (rectangles, two boxes, one area light).
``pr_glossy.xml``
    A Cornell-style room whose floor is gold roughconductor GGX α = 0.3, with a copper
    GGX α = 0.05 panel on the back wall and GGX icospheres at α = 0.05, 0.1 and 0.3 under a large
    light (1 × 0.8, the Cornell-box light's power): filtering smears the highlights and
    reflections, SMIS re-evaluates the query BSDF.
``pr_slats.xml``
    A room lit only indirectly (an up-facing light under the ceiling); a row of thin slats and
    two thin poles just above the floor cast fine *indirect* shadows, where assumed visibility
    (SMIS practical) and filtering (PSF) leak light.
``pr_detail.xml``
    Small geometric detail: a 9 × 9 grid of small studs (cubes of half-size 0.035) on the floor of
    the Cornell box, where neighbouring vertices have other normals and visibility.
``pr_materials.xml`` (benchmarks and tests only, not in the manifest)
    Every BSDF family of the path tracer in one room: a GGX roughplastic floor, smooth plastic,
    dielectric and Beckmann roughconductor spheres and a smooth conductor panel.
"""
from __future__ import annotations

from pathlib import Path

from scenes import make_scenes as ms

HERE = Path(__file__).resolve().parent

OUT = HERE / "path_reuse"
MAX_DEPTH = 6


def header(comment: str) -> str:
    return ms.header(MAX_DEPTH, comment).replace("make_scenes.py", "make_path_reuse.py")


def conductor(dist: str, alpha: float, eta, k) -> str:
    return f"""        <bsdf type="roughconductor">
            <string name="distribution" value="{dist}"/>
            <float name="alpha" value="{ms.fmt(alpha)}"/>
            {ms.rgb("eta", eta)}
            {ms.rgb("k", k)}
        </bsdf>"""


def room(floor_bsdf: str = "white") -> str:
    """Cornell-box walls; the floor may use another BSDF id."""
    s = ms.cbox_walls()
    if floor_bsdf != "white":
        s = s.replace('<shape type="rectangle" id="floor">', '<shape type="rectangle" id="floor">', 1)
        head, rest = s.split('<shape type="rectangle" id="floor">', 1)
        body, tail = rest.split("</shape>", 1)
        body = body.replace('<ref id="white"/>', f'<ref id="{floor_bsdf}"/>')
        s = head + '<shape type="rectangle" id="floor">' + body + "</shape>" + tail
    return s


def pr_cbox() -> str:
    s = header("Path reuse: the diffuse Cornell box of mi.cornell_box(), box filter.")
    s += ms.sensor((0, 0, 3.9), (0, 0, 0))
    s += ms.diffuse("white", ms.WHITE) + ms.diffuse("red", ms.RED) + ms.diffuse("green", ms.GREEN) + "\n"
    s += room()
    s += ms.shape("cube", "small-box", ms.trs_matrix((0.335, -0.7, 0.38), -17.0, (0.3, 0.3, 0.3)), "white")
    s += ms.shape("cube", "large-box", ms.trs_matrix((-0.33, -0.4, -0.28), 18.25, (0.3, 0.61, 0.3)), "white")
    s += ms.cbox_light()
    return s + "\n</scene>\n"


def pr_glossy() -> str:
    s = header("Path reuse: glossy room (GGX alpha 0.05-0.3 floor, panel and spheres).")
    s += ms.sensor((0, 0, 3.9), (0, -0.1, 0))
    s += ms.diffuse("white", ms.WHITE) + ms.diffuse("red", ms.RED) + ms.diffuse("green", ms.GREEN)
    s += f"""
    <bsdf type="roughconductor" id="gold-floor">
        <string name="distribution" value="ggx"/>
        <float name="alpha" value="0.3"/>
        {ms.rgb("eta", ms.AU_ETA)}
        {ms.rgb("k", ms.AU_K)}
    </bsdf>
"""
    s += room("gold-floor")
    s += ms.shape("rectangle", "panel", ms.rect_matrix((0.0, -0.1, -0.99), (0.6, 0, 0), (0, 0.45, 0)),
                  bsdf_inline=conductor("ggx", 0.05, ms.CU_ETA, ms.CU_K))
    for i, (x, alpha) in enumerate([(-0.55, 0.05), (0.0, 0.1), (0.55, 0.3)]):
        r = 0.24
        s += ms.shape("obj", f"sphere-{i}", ms.trs_matrix((x, -1 + r, 0.25), 0.0, (r, r, r)),
                      bsdf_inline=conductor("ggx", alpha, (1.5, 1.5, 1.5), (3.0, 3.0, 3.0)),
                      filename="meshes/icosphere.obj")
    # A large light (same power as the Cornell-box light) keeps the caustics of the glossy spheres
    # and panel on the diffuse walls from being too heavy-tailed for block z-tests.
    scale = (0.23 * 0.19) / (0.5 * 0.4)
    s += ms.cbox_light(0.5, 0.4, tuple(c * scale for c in ms.CBOX_LIGHT))
    return s + "\n</scene>\n"


def pr_slats() -> str:
    s = header("Path reuse: indirect light only (up-facing light under the ceiling); thin slats and "
               "poles just above the floor cast fine indirect shadows.")
    s += ms.sensor((0, 0, 3.9), (0, -0.15, 0))
    s += ms.diffuse("white", ms.WHITE) + ms.diffuse("red", ms.RED) + ms.diffuse("green", ms.GREEN)
    s += ms.diffuse("dark", (0.2, 0.2, 0.2)) + ms.diffuse("black", (0, 0, 0)) + "\n"
    s += room()
    # The light faces +y (the ceiling) just below it; its back side is black.
    s += ms.shape("rectangle", "uplight", ms.rect_matrix((0, 0.9, 0.0), (0.35, 0, 0), (0, 0, -0.35)),
                  "black", emitter_radiance=(30.0, 28.0, 24.0))
    for i in range(7):
        z = -0.6 + 0.2 * i
        s += ms.shape("cube", f"slat-{i}", ms.trs_matrix((-0.3, -0.8, z), 0.0, (0.55, 0.012, 0.03)), "dark")
    for i, x in enumerate((0.5, 0.7)):
        s += ms.shape("cube", f"pole-{i}", ms.trs_matrix((x, -0.6, 0.1), 0.0, (0.015, 0.4, 0.015)), "dark")
    return s + "\n</scene>\n"


def pr_detail() -> str:
    s = header("Path reuse: a 9 x 9 grid of small studs on the floor of the Cornell box.")
    s += ms.sensor((0, 0, 3.9), (0, -0.15, 0))
    s += ms.diffuse("white", ms.WHITE) + ms.diffuse("red", ms.RED) + ms.diffuse("green", ms.GREEN)
    s += ms.diffuse("stud", (0.75, 0.7, 0.3)) + "\n"
    s += room()
    h = 0.035
    for i in range(9):
        for j in range(9):
            x, z = -0.8 + 0.2 * i, -0.8 + 0.2 * j
            s += ms.shape("cube", f"stud-{i}-{j}", ms.trs_matrix((x, -1 + h, z), 15.0 * ((i + j) % 3), (h, h, h)),
                          "stud")
    s += ms.cbox_light()
    return s + "\n</scene>\n"


def pr_materials() -> str:
    s = header("Path reuse: every BSDF family of the path tracer (roughplastic floor, plastic, "
               "dielectric and Beckmann roughconductor spheres, a smooth conductor panel).")
    s += ms.sensor((0, 0, 3.9), (0, -0.1, 0))
    s += ms.diffuse("white", ms.WHITE) + ms.diffuse("red", ms.RED) + ms.diffuse("green", ms.GREEN)
    s += f"""
    <bsdf type="roughplastic" id="floor-plastic">
        <string name="distribution" value="ggx"/>
        <float name="alpha" value="0.2"/>
        {ms.rgb("diffuse_reflectance", (0.45, 0.4, 0.3))}
    </bsdf>
"""
    s += room("floor-plastic")
    s += ms.shape("rectangle", "mirror", ms.rect_matrix((0.0, -0.1, -0.99), (0.5, 0, 0), (0, 0.4, 0)),
                  bsdf_inline=f"""        <bsdf type="conductor">
            {ms.rgb("eta", ms.CU_ETA)}
            {ms.rgb("k", ms.CU_K)}
        </bsdf>""")
    spheres = [(-0.55, f"""        <bsdf type="plastic">
            {ms.rgb("diffuse_reflectance", (0.2, 0.35, 0.7))}
        </bsdf>"""), (0.0, """        <bsdf type="dielectric">
            <float name="int_ior" value="1.5"/>
        </bsdf>"""), (0.55, conductor("beckmann", 0.15, ms.CU_ETA, ms.CU_K))]
    for i, (x, bsdf) in enumerate(spheres):
        r = 0.22
        s += ms.shape("obj", f"sphere-{i}", ms.trs_matrix((x, -1 + r, 0.25), 0.0, (r, r, r)), bsdf_inline=bsdf,
                      filename="meshes/icosphere.obj")
    # The large light of pr_glossy: the glass sphere's caustic stays light-tailed.
    scale = (0.23 * 0.19) / (0.5 * 0.4)
    s += ms.cbox_light(0.5, 0.4, tuple(c * scale for c in ms.CBOX_LIGHT))
    return s + "\n</scene>\n"


#: Scenes of benchmarks and tests only (not in the manifest, so no sweep renders them).
EXTRA_SCENES = {"pr_materials": pr_materials}

SCENES = {"pr_cbox": (pr_cbox, "diffuse Cornell box"),
          "pr_glossy": (pr_glossy, "glossy room: GGX alpha 0.05-0.3 floor, panel, spheres"),
          "pr_slats": (pr_slats, "indirect light only; thin slats and poles cast fine indirect shadows"),
          "pr_detail": (pr_detail, "small geometric detail: a grid of studs on the floor")}

METHODS = '["pt", "psf", "smis_practical", "smis_exact", "smis_exact_groups"]'


def manifest() -> str:
    out = ["# Path-reuse scenes (application 'path_reuse'). Generated by scenes/make_path_reuse.py.",
           "# References: Mitsuba's path integrator (the XML's max_depth).", ""]
    for name, (_, desc) in SCENES.items():
        out += [
            f"# {desc}",
            f"[scene.{name}]",
            f'file = "path_reuse/{name}.xml"',
            'application = "path_reuse"',
            f"methods = {METHODS}",
            'tuned = "path_reuse/tuned.toml"  # benchmarks/tune_path_reuse.py (calibration seeds)',
            'reference = { variant = "rgb" }',
            "params = { }",
            "",
            f"[scene.{name}.profile.quick]",
            "resolution = [48, 48]",
            "reference_spp = 2048",
            "samples = [2, 4, 8]",
            "seconds = [0.5, 1.0, 2.0]",
            "seeds = 3",
            "",
            f"[scene.{name}.profile.paper-full]",
            "resolution = [256, 256]",
            "reference_spp = 8192",
            "samples = [4, 16, 64]",
            "seconds = [10.0, 30.0, 90.0]",
            "seeds = 3",
            "",
        ]
    return "\n".join(out)


def generate(root: Path = HERE) -> list[Path]:
    out = root / "path_reuse"
    (out / "meshes").mkdir(parents=True, exist_ok=True)
    V, F = ms.icosphere(2)
    obj = out / "meshes" / "icosphere.obj"
    ms.write_obj(obj, V, F)
    written = [obj]
    for stem, fn in [(k, v[0]) for k, v in SCENES.items()] + list(EXTRA_SCENES.items()):
        p = out / f"{stem}.xml"
        p.write_text(fn())
        written.append(p)
    toml = root / "path_reuse.toml"
    toml.write_text(manifest())
    written.append(toml)
    return written


if __name__ == "__main__":
    for p in generate():
        print(p.relative_to(HERE.parent))
