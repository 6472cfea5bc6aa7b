"""Generate the photon-plane scenes (Mitsuba XML) and the manifest scenes/photon_planes.toml.

Run ``python -m scenes.make_photon_planes`` from the repository root (or the script from
anywhere). The output is a pure function of this script (no randomness, fixed formatting), so
re-running it reproduces the committed files.

Every scene: a closed room ``[-1, 1] × [0, 2] × [-1, 1]`` (y up) with **black** walls (diffuse
reflectance 0), a rectangular area light just below the ceiling facing down, a homogeneous
isotropic medium that the camera sits in (``<ref name="medium" id="fog"/>`` in the sensor; no
surface is a medium boundary, so every ray stays in the fog), box filter, independent sampler, ``volpath`` with ``max_depth = 2`` and
``hide_emitters = true``: with black surfaces and the directly seen light hidden, what remains is
exactly single scattering in the medium. ``$width``/``$height``/``$spp`` are parameters.

Checked on ``pp_room`` at 32 × 32 (mean over the image, 4096 spp in 8 passes, ``llvm_ad_rgb``):
``volpath`` max_depth 2 gives 0.05029 ± 0.00008, max_depth 3 gives 0.06688 ± 0.00011 (so depth 2
stops after one medium scattering event), and our independent brute-force single-scattering
estimator (``estimators/single_scatter_ref.py``, 1024 spp) gives 0.05032 ± 0.00010;
``tests/test_photon_planes.py`` z-tests the two per block.

``pp_room.xml``
    σt = 0.5, albedo 0.9 (σs = 0.45), a 0.5 × 0.5 light, a black cube under the light casting a
    volumetric shadow; camera at the room's front looking in.
``pp_grazing.xml``
    The same room and medium; the camera sits just below the light's plane and looks along it, so
    camera rays run nearly parallel to the light's plane (the photon-plane singularity), and the
    light is a 1.6 × 0.16 strip (aspect 1 : 10).
``pp_dense.xml``
    The room of ``pp_room`` with a denser medium: σt = 2, albedo 0.9 (σs = 1.8).
``pp_room_obj.xml`` + ``pp_room_light.obj``
    ``pp_room`` with its light as a two-triangle OBJ mesh: the rectangle's four corners and its two
    triangles, in the order Mitsuba's rectangle has them (Mitsuba's OBJ loader numbers vertices by
    first use in the faces, so the triangles come out vertex for vertex the same). Photon planes
    then derive the rectangle's corner and edges from the mesh and render the same image seed for
    seed (``tests/test_photon_planes.py``). Not in the manifest: it would repeat ``pp_room``.
``pp_fig11.xml``
    The room of ``pp_room`` (light, occluder, camera) with the medium of the paper's Fig. 11:
    σs = 0.2, σa = 0. ``paper-full`` profile only: 256², 40,960 planes, every plane weight in
    pass-based mode and in 1-spp mode (the ``_1spp`` methods: all planes against one camera ray
    per pixel, as the authors' code). The ``paper`` profile's Fig. 11 scene is the cluttered
    ``scenes/paper/pp_fig11_room.xml`` with the four weightings the claims compare.
``pp_mixed.xml``
    ``pp_room`` with what the other scenes lack: a chromatic medium (σt = 1.6·(0.1875, 0.5, 1) = (0.3, 0.8, 1.6), albedo
    (0.9, 0.7, 0.5)), a Henyey–Greenstein phase (g = 0.3) and a second, smaller and coloured light
    (0.4 × 0.2, radiance (8, 4, 2)) off the ceiling. ``tests/test_photon_planes.py`` checks the
    photon planes on it against stock Mitsuba ``volpath``. Not in the manifest (a test scene).
"""
from __future__ import annotations

from pathlib import Path

from scenes import make_scenes as ms

HERE = Path(__file__).resolve().parent
OUT = HERE / "photon_planes"
MANIFEST = HERE / "photon_planes.toml"

# Single scattering only: one medium scattering event, the directly seen light hidden.
INTEGRATOR = """
    <integrator type="volpath">
        <integer name="max_depth" value="2"/>
        <boolean name="hide_emitters" value="true"/>
    </integrator>
"""


def homogeneous(sigma_t: str, albedo: str) -> str:
    """The isotropic homogeneous medium ``fog``."""
    return f"""    <medium type="homogeneous" id="fog">
        <float name="sigma_t" value="{sigma_t}"/>
        <float name="albedo" value="{albedo}"/>
        <phase type="isotropic"/>
    </medium>
"""


# The medium of pp_mixed: chromatic, Henyey-Greenstein.
MIXED_MEDIUM = """    <medium type="homogeneous" id="fog">
        <rgb name="sigma_t" value="0.1875, 0.5, 1.0"/>
        <float name="scale" value="1.6"/>
        <rgb name="albedo" value="0.9, 0.7, 0.5"/>
        <phase type="hg">
            <float name="g" value="0.3"/>
        </phase>
    </medium>
"""


def shape(kind: str, id_: str, *transforms: str, radiance: str | None = None, filename: str | None = None) -> str:
    """A black shape, an area light when ``radiance`` is given, then a newline; ``transforms``: the
    tags of its ``to_world``, innermost first."""
    to_world = None
    if transforms:
        to_world = "\n".join(['        <transform name="to_world">', *(f"            {t}" for t in transforms),
                              "        </transform>"])
    emitter = None if radiance is None else ms.rgb("radiance", radiance)
    return ms.shape(kind, id_, to_world, "black", emitter_radiance=emitter, filename=filename) + "\n"


def rect_light(id_: str, lsx: str, lsy: str, lpos: str, radiance: str) -> str:
    """A rectangle light of half-sizes ``lsx`` × ``lsy`` at ``lpos``, facing down."""
    return shape("rectangle", id_, f'<scale value="{lsx}, {lsy}, 1"/>', '<rotate x="1" angle="90"/>',
                 f'<translate value="{lpos}"/>', radiance=radiance)


def occluder(s: str, pos: str) -> str:
    return shape("cube", "occluder", f'<scale value="{s}"/>', f'<translate value="{pos}"/>')


def header(doc: str, medium: str, fov: str, origin: str, target: str, script: str = "make_photon_planes.py") -> str:
    """Everything before the lights: the integrator, ``medium`` (id ``fog``), the camera inside it,
    the black BSDF and the room."""
    return (ms.scene_start(doc, script, 64, 64) + INTEGRATOR + "\n" + medium
            + ms.sensor(origin, target, fov=fov, medium="fog") + ms.diffuse("black", (0, 0, 0)) + "\n"
            + shape("cube", "room", '<translate value="0, 1, 0"/>'))


# The camera, light and occluder of pp_room, pp_dense and pp_fig11.
ROOM = dict(fov="70", origin="0, 1.0, 0.99", target="0, 1.15, -1", lsx="0.25", lsy="0.25", lpos="0, 1.98, 0",
            radiance="10, 10, 10", occluder=dict(s="0.15", pos="0.1, 1.45, -0.1"))

SCENES = {
    "pp_room": dict(ROOM, doc="Photon-plane room: 0.5 x 0.5 ceiling light, black occluder, sigma_t 0.5, albedo 0.9.",
                    sigma_t="0.5", albedo="0.9"),
    "pp_grazing": dict(doc="Photon-plane grazing view: camera rays nearly parallel to the light plane; "
                           "1.6 x 0.16 strip light.",
                       sigma_t="0.5", albedo="0.9", fov="60", origin="0, 1.9, 0.99", target="0, 1.84, -1",
                       lsx="0.8", lsy="0.08", lpos="0, 1.98, -0.2", radiance="20, 20, 20", occluder=None),
    "pp_dense": dict(ROOM, doc="Photon-plane room with a dense medium: sigma_t 2, albedo 0.9.",
                     sigma_t="2.0", albedo="0.9"),
    "pp_fig11": dict(ROOM, doc="Photon-plane room with the medium of the paper's Fig. 11: sigma_s 0.2, sigma_a 0.",
                     sigma_t="0.2", albedo="1.0"),
}

# Scenes of the paper-full profile only (their manifest entries have no quick profile).
PAPER_ONLY = {"pp_fig11"}

METHODS = ["pp_analytic", "pp_ualpha", "pp_dmis", "pp_smis_jacobian_k2", "pp_smis_jacobian_k4",
           "pp_smis_all_k2", "pp_smis_all_k4", "ss_bruteforce"]
PLANE_METHODS = [m for m in METHODS if m.startswith("pp_")]
PAPER_METHODS = PLANE_METHODS + [f"{m}_1spp" for m in PLANE_METHODS]

REFERENCE = {"variant": "rgb", "integrator": {"type": "volpath", "max_depth": 2, "hide_emitters": True}}
PROFILES = {
    "quick": dict(resolution=[64, 64], reference_spp=4096, samples=[1024, 4096], seconds=[0.5, 1.0], seeds=3),
    "paper-full": dict(resolution=[256, 256], reference_spp=16384, samples=[4096, 40960], seconds=[5.0, 20.0], seeds=5),
}
PAPER_PROFILES = {
    "paper-full": dict(resolution=[256, 256], reference_spp=16384, samples=[40960], seconds=[10.0], seeds=3),
}

# The second, smaller and coloured light of pp_mixed.
SECOND_LIGHT = rect_light("light2", "0.2", "0.1", "-0.45, 1.9, -0.35", "8, 4, 2")

# Test scenes: pp_room with a chromatic HG medium and two lights (not in the manifest).
MIXED_VARIANTS = {"pp_mixed": "pp_room"}

# Scenes that are another scene with its light as an OBJ mesh (not in the manifest).
OBJ_VARIANTS = {"pp_room_obj": "pp_room"}


def rectangle_light_obj(name: str) -> str:
    """The light of scene ``name`` as a two-triangle OBJ.

    Corners of Mitsuba's rectangle (local ``(-1,-1), (1,-1), (-1,1), (1,1)``) under the scene's
    ``scale``/``rotate x 90``/``translate``: ``(x, y, 0) -> (lsx·x + px, py, lsy·y + pz)``. Faces
    ``(1, 2, 0)`` and ``(1, 3, 2)`` (0-based) are Mitsuba's rectangle triangles."""
    s = SCENES[name]
    lsx, lsy = float(s["lsx"]), float(s["lsy"])
    px, py, pz = (float(c) for c in s["lpos"].split(","))
    local = [(-1, -1), (1, -1), (-1, 1), (1, 1)]
    lines = [f"# The light of {name}.xml as two triangles. Generated by scenes/make_photon_planes.py."]
    lines += [f"v {lsx * x + px:.9g} {py:.9g} {lsy * y + pz:.9g}" for x, y in local]
    lines += ["f 2 3 1", "f 2 4 3"]
    return "\n".join(lines) + "\n"


def scene_xml(name: str) -> str:
    base = OBJ_VARIANTS.get(name) or MIXED_VARIANTS.get(name)
    s = SCENES[base or name]
    doc, medium = s["doc"], homogeneous(s["sigma_t"], s["albedo"])
    light = rect_light("light", s["lsx"], s["lsy"], s["lpos"], s["radiance"])
    if name in OBJ_VARIANTS:
        doc = f"{base} with its light as the two-triangle OBJ {base}_light.obj."
        light = shape("obj", "light", radiance=s["radiance"], filename=f"{base}_light.obj")
    elif name in MIXED_VARIANTS:
        doc = (f"{base} with a chromatic HG medium (sigma_t 0.3, 0.8, 1.6; albedo 0.9, 0.7, 0.5; "
               "g 0.3) and a second, coloured light.")
        medium, light = MIXED_MEDIUM, light + SECOND_LIGHT
    text = header(doc, medium, s["fov"], s["origin"], s["target"]) + light
    if s["occluder"]:
        text += occluder(**s["occluder"])
    return text + "</scene>\n"


def manifest_text() -> str:
    s = ("# Photon-plane scenes (application 'photon_planes'). Generated by\n"
         "# scenes/make_photon_planes.py. Budgets are in planes (ss_bruteforce: samples per pixel).\n"
         "# The reference is Mitsuba volpath, max_depth 2, emitters hidden: single scattering only\n"
         "# (black surfaces).\n")
    for name in SCENES:
        paper = name in PAPER_ONLY
        keys = dict(file=f"photon_planes/{name}.xml", application="photon_planes",
                    methods=PAPER_METHODS if paper else METHODS, reference=REFERENCE, params={})
        s += ms.manifest_entry(name, None, keys, PAPER_PROFILES if paper else PROFILES)
    return s


def main() -> None:
    OUT.mkdir(parents=True, exist_ok=True)
    for name in [*SCENES, *OBJ_VARIANTS, *MIXED_VARIANTS]:
        (OUT / f"{name}.xml").write_text(scene_xml(name))
    for base in OBJ_VARIANTS.values():
        (OUT / f"{base}_light.obj").write_text(rectangle_light_obj(base))
    MANIFEST.write_text(manifest_text())


if __name__ == "__main__":
    main()
