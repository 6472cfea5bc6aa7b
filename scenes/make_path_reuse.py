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


def start(comment: str, target=(0, -0.1, 0)) -> str:
    """Header, the Cornell-box camera looking at ``target`` and the Cornell-box BSDFs."""
    s = ms.header(MAX_DEPTH, comment, "make_path_reuse.py")
    return s + ms.sensor((0, 0, 3.9), target) + ms.cbox_bsdfs()


# The light of pr_glossy and pr_materials: large (1 x 0.8) with the Cornell-box light's power, so the
# caustics of glossy and glass objects on the diffuse walls are not too heavy-tailed for block z-tests.
LARGE_LIGHT = ms.cbox_light(0.5, 0.4, tuple(c * ((0.23 * 0.19) / (0.5 * 0.4)) for c in ms.CBOX_LIGHT))


def spheres(bsdfs: list[tuple[float, str]], r: float) -> str:
    """Icospheres of radius ``r`` on the floor at z = 0.25: one per ``(x, nested BSDF)``."""
    return "".join(ms.shape("obj", f"sphere-{i}", ms.trs_matrix((x, -1 + r, 0.25), 0.0, (r, r, r)),
                            bsdf_inline=bsdf, filename="meshes/icosphere.obj") for i, (x, bsdf) in enumerate(bsdfs))


def pr_cbox() -> str:
    s = start("Path reuse: the diffuse Cornell box of mi.cornell_box(), box filter.", (0, 0, 0)) + "\n"
    s += ms.cbox_walls() + ms.cbox_boxes() + ms.cbox_light()
    return s + "\n</scene>\n"


def pr_glossy() -> str:
    s = start("Path reuse: glossy room (GGX alpha 0.05-0.3 floor, panel and spheres).")
    s += ms.roughconductor("ggx", 0.3, ms.AU_ETA, ms.AU_K, "gold-floor") + "\n"
    s += ms.cbox_walls(floor="gold-floor")
    s += ms.shape("rectangle", "panel", ms.rect_matrix((0.0, -0.1, -0.99), (0.6, 0, 0), (0, 0.45, 0)),
                  bsdf_inline=ms.roughconductor("ggx", 0.05, ms.CU_ETA, ms.CU_K))
    s += spheres([(x, ms.roughconductor("ggx", alpha, (1.5, 1.5, 1.5), (3.0, 3.0, 3.0)))
                  for x, alpha in [(-0.55, 0.05), (0.0, 0.1), (0.55, 0.3)]], 0.24)
    return s + LARGE_LIGHT + "\n</scene>\n"


def pr_slats() -> str:
    s = start("Path reuse: indirect light only (up-facing light under the ceiling); thin slats and "
              "poles just above the floor cast fine indirect shadows.", (0, -0.15, 0))
    s += ms.diffuse("dark", (0.2, 0.2, 0.2)) + ms.diffuse("black", (0, 0, 0)) + "\n"
    s += ms.cbox_walls()
    # The light faces +y (the ceiling) just below it; its back side is black.
    s += ms.rect("uplight", (0, 0.9, 0.0), (0.35, 0, 0), (0, 0, -0.35), "black", (30.0, 28.0, 24.0))
    for i in range(7):
        z = -0.6 + 0.2 * i
        s += ms.shape("cube", f"slat-{i}", ms.trs_matrix((-0.3, -0.8, z), 0.0, (0.55, 0.012, 0.03)), "dark")
    for i, x in enumerate((0.5, 0.7)):
        s += ms.shape("cube", f"pole-{i}", ms.trs_matrix((x, -0.6, 0.1), 0.0, (0.015, 0.4, 0.015)), "dark")
    return s + "\n</scene>\n"


def pr_detail() -> str:
    s = start("Path reuse: a 9 x 9 grid of small studs on the floor of the Cornell box.", (0, -0.15, 0))
    s += ms.diffuse("stud", (0.75, 0.7, 0.3)) + "\n"
    s += ms.cbox_walls()
    h = 0.035
    for i in range(9):
        for j in range(9):
            x, z = -0.8 + 0.2 * i, -0.8 + 0.2 * j
            s += ms.shape("cube", f"stud-{i}-{j}", ms.trs_matrix((x, -1 + h, z), 15.0 * ((i + j) % 3), (h, h, h)),
                          "stud")
    s += ms.cbox_light()
    return s + "\n</scene>\n"


def pr_materials() -> str:
    s = start("Path reuse: every BSDF family of the path tracer (roughplastic floor, plastic, "
              "dielectric and Beckmann roughconductor spheres, a smooth conductor panel).")
    s += ms.bsdf("roughplastic", ['<string name="distribution" value="ggx"/>', '<float name="alpha" value="0.2"/>',
                                  ms.rgb("diffuse_reflectance", (0.45, 0.4, 0.3))], "floor-plastic") + "\n"
    s += ms.cbox_walls(floor="floor-plastic")
    s += ms.shape("rectangle", "mirror", ms.rect_matrix((0.0, -0.1, -0.99), (0.5, 0, 0), (0, 0.4, 0)),
                  bsdf_inline=ms.bsdf("conductor", [ms.rgb("eta", ms.CU_ETA), ms.rgb("k", ms.CU_K)]))
    s += spheres([(-0.55, ms.bsdf("plastic", [ms.rgb("diffuse_reflectance", (0.2, 0.35, 0.7))])),
                  (0.0, ms.bsdf("dielectric", ['<float name="int_ior" value="1.5"/>'])),
                  (0.55, ms.roughconductor("beckmann", 0.15, ms.CU_ETA, ms.CU_K))], 0.22)
    return s + LARGE_LIGHT + "\n</scene>\n"


#: Scenes of benchmarks and tests only (not in the manifest, so no sweep renders them).
EXTRA_SCENES = {"pr_materials": pr_materials}

SCENES = {"pr_cbox": (pr_cbox, "diffuse Cornell box"),
          "pr_glossy": (pr_glossy, "glossy room: GGX alpha 0.05-0.3 floor, panel, spheres"),
          "pr_slats": (pr_slats, "indirect light only; thin slats and poles cast fine indirect shadows"),
          "pr_detail": (pr_detail, "small geometric detail: a grid of studs on the floor")}

METHODS = ["pt", "psf", "smis_practical", "smis_exact", "smis_exact_groups"]
PROFILES = {
    "quick": dict(resolution=[48, 48], reference_spp=2048, samples=[2, 4, 8], seconds=[0.5, 1.0, 2.0], seeds=3),
    "paper-full": dict(resolution=[256, 256], reference_spp=8192, samples=[4, 16, 64],
                       seconds=[10.0, 30.0, 90.0], seeds=3),
}


def manifest() -> str:
    s = ("# Path-reuse scenes (application 'path_reuse'). Generated by scenes/make_path_reuse.py.\n"
         "# References: Mitsuba's path integrator (the XML's max_depth).\n")
    for name, (_, desc) in SCENES.items():
        keys = dict(file=f"path_reuse/{name}.xml", application="path_reuse", methods=METHODS,
                    tuned=ms.Raw('"path_reuse/tuned.toml"  # benchmarks/tune_path_reuse.py (calibration seeds)'),
                    reference={"variant": "rgb"}, params={})
        s += ms.manifest_entry(name, desc, keys, PROFILES)
    return s


def generate(root: Path = HERE) -> list[Path]:
    """Write every scene, the mesh and the manifest under ``root``; return the written paths."""
    scenes = {k: v[0] for k, v in SCENES.items()} | EXTRA_SCENES
    return ms.write_scenes(root / "path_reuse", scenes, root / "path_reuse.toml", manifest())


if __name__ == "__main__":
    for p in generate():
        print(p.relative_to(HERE.parent))
