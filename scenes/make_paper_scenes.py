"""Generate the paper-scale scenes (profile ``paper``) and their meshes: ``scenes/paper/``.

``python -m scenes.make_paper_scenes`` writes the XML files (committed) and the
meshes; :func:`ensure_meshes` writes only missing or outdated meshes and is what the harness calls
before it plans a sweep. The meshes (about 10 MB of binary PLY) are not committed: they are a pure
function of this script (closed-form displacement, no randomness), so every clone regenerates
the same bytes in a few seconds; ``scenes/paper/meshes/MANIFEST`` records the hash of the script
they came from.

Scenes (every XML declares ``$width``, ``$height``, ``$spp``, ``$max_depth``; box filter,
independent sampler, float32 RGB film):

``paper/reuse_room.xml`` (path reuse, ``path``, max_depth 16)
    A closed room with bright, high-albedo walls (0.85; the camera's wall too, so paths are long),
    lit mostly through a window behind 9 thin slats (fine shadow detail on the floor and the
    furniture) plus a dim ceiling panel. Displaced floor (a 420 × 420 height field, 352,800
    triangles), two displaced glossy blobs (roughconductor GGX α 0.06 and 0.15, 81,920 triangles
    each), a glossy copper panel (α 0.2), and furniture-like clutter (table, chair, shelf, boxes).
    About 517k triangles.
``paper/spectral_room.xml`` (spectral, ``volpath``, max_depth 16)
    The same room and clutter (two diffuse blobs; about 522k triangles) under a CIE F11 tri-band ceiling lamp (line spectrum) and a broad
    window light (a smooth ``λ:v`` spectrum), with a dispersive glass sphere (Cauchy B = 0.03,
    ``$glass_type``, see ``harness/spectral_refs.py``) and a chromatic medium cube (σt from rgb
    (0, 0.02, 1) × 4, HG g = 0.4, null boundary).
``paper/pp_fig11_room.xml`` (photon planes)
    Fig. 11's medium, σs = 0.2 and σa = 0 (σt = 0.2, albedo 1), in the black room of
    ``make_photon_planes.py`` with a ceiling light, an occluder cube under it and a table (single
    scattering only: volpath max_depth 2, emitters hidden). Few triangles (< 4096, the compiled
    photon-plane gatherer's limit).
"""
from __future__ import annotations

import hashlib
import sys
from pathlib import Path

import numpy as np

from scenes import make_photon_planes as pp
from scenes import make_scenes as ms
from scenes import make_spectral as spec

HERE = Path(__file__).resolve().parent
OUT = HERE / "paper"
MESHES = OUT / "meshes"
MAX_DEPTH = 16


matrix_xml, rect, trs_matrix = ms.matrix_xml, ms.rect, ms.trs_matrix

# ------------------------------------------------------------------------------------------------
# Meshes (pure functions of their parameters)
# ------------------------------------------------------------------------------------------------
FLOOR_N = 420           # height-field cells per side: 2 · 420² = 352,800 triangles
BLOB_LEVEL = 6          # icosphere subdivision: 20 · 4⁶ = 81,920 triangles
GLASS_LEVEL = 4         # smooth glass sphere: 5,120 triangles


def floor_heightfield(n: int = FLOOR_N) -> tuple[np.ndarray, np.ndarray]:
    """A displaced floor over ``[-1, 1]²`` at y = -1: a rug-like relief of 0–2.4 cm (weave plus
    waves), faces wound so the normal points up (+y)."""
    t = np.linspace(-1.0, 1.0, n + 1)
    X, Z = np.meshgrid(t, t, indexing="xy")
    h = (0.006 * (np.sin(71.0 * X) * np.sin(67.0 * Z) + 1.0)
         + 0.004 * (np.sin(9.0 * X + 2.0 * Z) + 1.0) + 0.002 * (np.cos(23.0 * Z - 5.0 * X) + 1.0))
    V = np.stack([X.ravel(), (-1.0 + h).ravel(), Z.ravel()], axis=1)
    i, j = np.meshgrid(np.arange(n), np.arange(n), indexing="xy")
    a = (j * (n + 1) + i).ravel()
    b, c, d = a + 1, a + n + 1, a + n + 2
    F = np.concatenate([np.stack([a, c, b], 1), np.stack([b, c, d], 1)])
    return V, F


def icosphere_fast(level: int) -> tuple[np.ndarray, np.ndarray]:
    """Unit icosphere with outward faces; level 0–2 from ``make_scenes.icosphere``, then
    vectorised midpoint subdivision (same topology rule)."""
    V, F = ms.icosphere(min(level, 2))
    for _ in range(level - 2):
        e = np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]])
        key = np.sort(e, axis=1)
        uniq, inv = np.unique(key, axis=0, return_inverse=True)
        inv = inv.ravel()
        m = V[uniq[:, 0]] + V[uniq[:, 1]]
        mid = len(V) + inv.reshape(3, -1)
        V = np.concatenate([V, m / np.linalg.norm(m, axis=1, keepdims=True)])
        ab, bc, ca = mid
        F = np.concatenate([np.stack([F[:, 0], ab, ca], 1), np.stack([F[:, 1], bc, ab], 1),
                            np.stack([F[:, 2], ca, bc], 1), np.stack([ab, bc, ca], 1)])
    return V, F


def blob(level: int = BLOB_LEVEL, amplitude: float = 0.12) -> tuple[np.ndarray, np.ndarray]:
    """An icosphere displaced radially by a few low-frequency harmonics (a knobbly pebble)."""
    V, F = icosphere_fast(level)
    x, y, z = V.T
    r = 1.0 + amplitude * (np.sin(5.0 * x) * np.sin(4.0 * y + 1.0) * np.sin(6.0 * z + 0.5)
                           + 0.5 * np.sin(11.0 * x + 13.0 * z))
    return V * r[:, None], F


def write_ply(path: Path, V: np.ndarray, F: np.ndarray, normals: np.ndarray | None = None) -> None:
    """Binary little-endian PLY: float32 positions (and normals), uchar/int32 face lists."""
    cols = [V.astype("<f4")] + ([normals.astype("<f4")] if normals is not None else [])
    props = "property float x\nproperty float y\nproperty float z\n"
    if normals is not None:
        props += "property float nx\nproperty float ny\nproperty float nz\n"
    head = (f"ply\nformat binary_little_endian 1.0\nelement vertex {len(V)}\n{props}"
            f"element face {len(F)}\nproperty list uchar int vertex_indices\nend_header\n")
    faces = np.zeros(len(F), dtype=[("n", "u1"), ("i", "<i4", (3,))])
    faces["n"], faces["i"] = 3, F
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp")
    with open(tmp, "wb") as f:
        f.write(head.encode("ascii"))
        f.write(np.ascontiguousarray(np.concatenate(cols, axis=1)).tobytes())
        f.write(faces.tobytes())
    tmp.replace(path)


def _meshes() -> dict:
    """``{file name: () -> (V, F, normals or None)}`` of every generated mesh."""
    def glass():
        V, F = icosphere_fast(GLASS_LEVEL)
        return V, F, V
    return {"floor.ply": lambda: (*floor_heightfield(), None),
            "blob_a.ply": lambda: (*blob(amplitude=0.12), None),
            "blob_b.ply": lambda: (*blob(amplitude=0.08), None),
            "glass_sphere.ply": glass}


def _script_hash() -> str:
    return hashlib.sha256(Path(__file__).read_bytes() + (HERE / "make_scenes.py").read_bytes()).hexdigest()[:16]


def ensure_meshes(out: Path = MESHES) -> list[Path]:
    """Write the meshes that are missing or came from another version of this script; returns
    the files written (empty when all were current). Cheap when nothing is to do."""
    stamp = out / "MANIFEST"
    current = stamp.is_file() and stamp.read_text().split()[:1] == [_script_hash()]
    written = []
    for name, make in _meshes().items():
        path = out / name
        if current and path.is_file():
            continue
        V, F, N = make()
        write_ply(path, V, F, N)
        written.append(path)
    if written or not current:
        stamp.write_text(f"{_script_hash()} meshes written by scenes/make_paper_scenes.py\n")
    return written


# ------------------------------------------------------------------------------------------------
# XML pieces
# ------------------------------------------------------------------------------------------------
ROOM_WHITE = (0.85, 0.85, 0.85)
FLOOR_TINT = (0.8, 0.75, 0.65)
WOOD = (0.6, 0.42, 0.25)


def header(integrator: str, comment: str, extra_defaults: str = "") -> str:
    """:func:`scenes.make_scenes.header` at 256 × 256 and the room's camera."""
    return (ms.header(MAX_DEPTH, comment, "make_paper_scenes.py", 256, extra_defaults, integrator)
            + ms.sensor((0.35, 0.05, 0.95), (-0.15, -0.45, -0.6), fov=68.0))


def box(id_: str, center, half, bsdf: str, rotate_y: float = 0.0) -> str:
    return ms.shape("cube", id_, trs_matrix(center, rotate_y, half), bsdf)


def mesh(id_: str, filename: str, M, bsdf: str, face_normals: bool = True) -> str:
    fn = '\n        <boolean name="face_normals" value="true"/>' if face_normals else ""
    return (f'\n    <shape type="ply" id="{id_}">\n        <string name="filename" value="meshes/{filename}"/>{fn}\n'
            f'{matrix_xml(M, "        ")}\n        <ref id="{bsdf}"/>\n    </shape>')


def room_shell() -> str:
    """Walls and ceiling (the floor is the height field), all facing in; the camera's wall closes
    the room so light keeps bouncing."""
    return "".join([
        rect("ceiling", (0, 1, 0), (1, 0, 0), (0, 0, 1), "wall"),
        rect("back", (0, 0, -1), (1, 0, 0), (0, 1, 0), "wall"),
        rect("front", (0, 0, 1), (-1, 0, 0), (0, 1, 0), "wall"),
        rect("left", (-1, 0, 0), (0, 0, -1), (0, 1, 0), "wall"),
        rect("right", (1, 0, 0), (0, 0, 1), (0, 1, 0), "wall"),
        mesh("floor-relief", "floor.ply", np.eye(4), "floor"),
    ])


def window_with_slats(radiance_xml: str) -> str:
    """A window light on the left wall (facing +x) behind 9 thin horizontal slats."""
    s = rect("window", (-0.995, 0.25, -0.3), (0, 0, -0.35), (0, 0.4, 0), "black", radiance_xml)
    for k in range(9):
        y = -0.1 + 0.0875 * k
        s += box(f"slat{k}", (-0.95, y, -0.3), (0.03, 0.006, 0.37), "wall")
    return s


def furniture() -> str:
    """Table, chair, a shelf against the right wall and two boxes: clutter of thin parts."""
    s = box("table-top", (-0.2, -0.52, -0.45), (0.38, 0.02, 0.26), "wood")
    for k, (dx, dz) in enumerate([(-0.34, -0.22), (0.34, -0.22), (-0.34, 0.22), (0.34, 0.22)]):
        s += box(f"table-leg{k}", (-0.2 + dx, -0.77, -0.45 + dz), (0.02, 0.23, 0.02), "wood")
    s += box("chair-seat", (0.35, -0.7, -0.2), (0.16, 0.015, 0.16), "wood", 20.0)
    s += box("chair-back", (0.42, -0.45, -0.06), (0.15, 0.22, 0.012), "wood", 20.0)
    for k, (dx, dz) in enumerate([(-0.13, -0.13), (0.13, -0.13), (-0.13, 0.13), (0.13, 0.13)]):
        s += box(f"chair-leg{k}", (0.35 + dx, -0.86, -0.2 + dz), (0.012, 0.14, 0.012), "wood", 20.0)
    for k in range(4):
        s += box(f"shelf-board{k}", (0.85, -0.9 + 0.35 * k, -0.55), (0.13, 0.012, 0.4), "wood")
    s += box("shelf-side0", (0.85, -0.38, -0.96), (0.13, 0.6, 0.012), "wood")
    s += box("shelf-side1", (0.85, -0.38, -0.14), (0.13, 0.6, 0.012), "wood")
    for k in range(6):
        s += box(f"book{k}", (0.86, -0.78 + 0.35 * (k % 3), -0.85 + 0.1 * k), (0.09, 0.1, 0.025), "wall")
    s += box("crate0", (-0.7, -0.88, 0.35), (0.12, 0.12, 0.12), "wood", 30.0)
    s += box("crate1", (-0.68, -0.66, 0.33), (0.08, 0.08, 0.08), "wall", 10.0)
    return s


def blob_matrix(center, radius: float, rotate_y: float = 0.0) -> np.ndarray:
    return trs_matrix(center, rotate_y, (radius, radius, radius))


def materials() -> str:
    return (ms.diffuse("wall", ROOM_WHITE) + ms.diffuse("floor", FLOOR_TINT) + ms.diffuse("wood", WOOD)
            + ms.diffuse("black", (0, 0, 0)))


def reuse_room() -> str:
    s = header("path", "Paper-scale path-reuse room: window light behind slats, displaced floor and "
                       "glossy blobs, furniture clutter, max_depth 16.")
    s += materials()
    s += ms.roughconductor("ggx", 0.06, ms.AU_ETA, ms.AU_K, "gold")
    s += ms.roughconductor("ggx", 0.15, (0.155, 0.117, 0.138), (4.83, 3.12, 2.15), "silver")
    s += ms.roughconductor("ggx", 0.2, ms.CU_ETA, ms.CU_K, "copper")
    s += room_shell() + furniture()
    s += window_with_slats(ms.rgb("radiance", (14, 13, 11)))
    s += rect("ceiling-light", (0.3, 0.995, 0.3), (0.12, 0, 0), (0, 0, 0.12), "black", (3, 3, 3))
    s += rect("glossy-panel", (0.1, 0.05, -0.995), (0.35, 0, 0), (0, 0.25, 0), "copper")
    s += mesh("blob-gold", "blob_a.ply", blob_matrix((-0.25, -0.38, -0.45), 0.12, 15.0), "gold")
    s += mesh("blob-silver", "blob_b.ply", blob_matrix((0.05, -0.85, 0.1), 0.14, -30.0), "silver")
    return s + "\n</scene>\n"


# A smooth daylight-like window spectrum (radiance per nm; about the reuse room's window).
BROAD_SPD = "380:7, 420:10, 460:12.5, 500:13, 540:13, 580:12.5, 620:12, 660:11, 700:10.5, 780:9.5"


def spectral_room() -> str:
    defaults = (f'    <default name="lamp_spd" value="{spec.fl11_spd(20.0)}"/>\n'
                f'    <default name="window_spd" value="{BROAD_SPD}"/>\n'
                '    <default name="window_scale" value="8"/>\n' + spec.GLASS_DEFAULTS + spec.MEDIUM_DEFAULTS)
    s = header("volpath", "Paper-scale spectral room: F11 line-spectrum lamp and broad window light, "
                          "dispersive glass, chromatic medium, displaced floor and clutter, max_depth 16.",
               defaults)
    s += materials() + ms.diffuse("clay", (0.7, 0.3, 0.15)) + spec.BOUNDARY_BSDF + spec.GLASS_BSDF
    s += room_shell() + furniture()
    s += window_with_slats('<spectrum name="radiance" value="$window_spd"/>')
    s += rect("lamp", (0.3, 0.995, 0.3), (0.2, 0, 0), (0, 0, 0.2), "black",
              '<spectrum name="radiance" value="$lamp_spd"/>')
    s += mesh("glass-sphere", "glass_sphere.ply", blob_matrix((-0.05, -0.38, -0.42), 0.12), "glass", face_normals=False)
    s += mesh("blob-clay", "blob_a.ply", blob_matrix((0.05, -0.85, 0.1), 0.14, -30.0), "clay")
    s += mesh("blob-stone", "blob_b.ply", blob_matrix((0.45, -0.88, 0.45), 0.1, 40.0), "wall")
    s += spec.medium_box((-0.55, -0.55, -0.05), 0.15)
    return s + "\n</scene>\n"


def pp_fig11_room() -> str:
    text = pp.header("Fig. 11 medium (sigma_s 0.2, sigma_a 0) in a black room with a ceiling light, an occluder "
                     "and a table.", pp.homogeneous("0.2", "1"), "70", "0, 1.0, 0.99", "0, 1.1, -1",
                     script="make_paper_scenes.py")
    text += pp.rect_light("light", "0.3", "0.3", "0, 1.98, -0.1", "20, 20, 20") + pp.occluder("0.15", "0.1, 1.5, -0.2")
    parts = [("table-top", (-0.1, 0.72, -0.4), (0.45, 0.02, 0.3))]
    parts += [(f"table-leg{k}", (-0.1 + dx, 0.35, -0.4 + dz), (0.025, 0.35, 0.025))
              for k, (dx, dz) in enumerate([(-0.4, -0.25), (0.4, -0.25), (-0.4, 0.25), (0.4, 0.25)])]
    for id_, c, h in parts:
        text += box(id_, c, h, "black") + "\n"
    return text + "</scene>\n"


REUSE_METHODS = ["pt", "psf", "smis_practical", "smis_exact", "smis_exact_groups"]
SPECTRAL_METHODS = ["spec_uniform", "spec_is", "hero_mis", "spec_smis", "spec_smis_i", "spec_cmis"]
# The weightings the claims compare (eq. 26, ualpha, SMIS-Jacobian and SMIS-all at k = 2); pp_dmis and
# k = 4 run on the photon-plane scenes of profile paper-full.
PP_METHODS = ["pp_analytic", "pp_ualpha", "pp_smis_jacobian_k2", "pp_smis_all_k2"]
FIG11_PLANES = 40960

#: (entry, file, application, methods, method options, reference, comment, {profile: settings}).
#: ``paper`` fits 2 hours on 2 cores (``cmis-bench sweep --profile paper --dry-run``); its
#: references have >= 64x the samples of the largest equal-sample budget (path reuse 2048 spp vs
#: 32; spectral 384 vs 4, 96x) and photon planes 10,240 spp, 16x the 640 spp that 40,960 planes are worth
#: at ``ss_bruteforce``'s 64 planes per spp. Equal-time renders may reach more samples than that
#: (PT at 60 s); CLAIMS.md's ratios then include the reference's noise. ``paper-full`` is for
#: clusters (``--scheduler``).
ENTRIES = [
    ("paper_reuse_room", "paper/reuse_room.xml", "path_reuse", REUSE_METHODS, {},
     {"variant": "rgb"},
     "path reuse: glossy blobs and panel, slat shadows, 517k triangles, max_depth 16",
     {"paper": dict(resolution=[256, 256], reference_spp=2048, samples=[4, 16, 32], seconds=[5.0, 20.0, 40.0], seeds=3),
      "paper-full": dict(resolution=[512, 512], reference_spp=32768, samples=[4, 16, 64, 256],
                         seconds=[5.0, 20.0, 60.0, 180.0], seeds=8)}),
    ("paper_spectral_room", "paper/spectral_room.xml", "spectral", SPECTRAL_METHODS, {},
     {"variant": "spectral", "plugin": "dispersive", "integrator": {"type": "volpathmis", "max_depth": 16}},
     "spectral: F11 lines + broad window, dispersive glass, chromatic medium, 522k triangles, max_depth 16",
     {"paper": dict(resolution=[256, 256], reference_spp=384, samples=[2, 4], seconds=[5.0, 20.0, 40.0], seeds=3),
      "paper-full": dict(resolution=[512, 512], reference_spp=16384, samples=[4, 16, 64],
                         seconds=[5.0, 20.0, 60.0, 180.0], seeds=8)}),
    ("paper_pp_fig11_1spp", "paper/pp_fig11_room.xml", "photon_planes", PP_METHODS,
     {m: {"samples_per_pass": FIG11_PLANES} for m in PP_METHODS},
     pp.REFERENCE,
     "photon planes, Fig. 11 setting: all 40,960 planes against one camera sample per pixel (one pass)",
     {"paper": dict(resolution=[256, 256], reference_spp=10240, samples=[FIG11_PLANES], seeds=3),
      "paper-full": dict(resolution=[512, 512], reference_spp=65536, samples=[FIG11_PLANES], seeds=8)}),
    ("paper_pp_fig11_passes", "paper/pp_fig11_room.xml", "photon_planes", PP_METHODS, {},
     pp.REFERENCE,
     "photon planes, pass-based: 256 planes per jittered camera pass, equal planes and equal time",
     {"paper": dict(resolution=[256, 256], reference_spp=10240, samples=[FIG11_PLANES], seconds=[5.0, 20.0], seeds=3),
      "paper-full": dict(resolution=[512, 512], reference_spp=65536, samples=[4096, FIG11_PLANES, 409600],
                         seconds=[5.0, 20.0, 60.0], seeds=8)}),
]


def manifest_text() -> str:
    s = ("# Paper-scale scenes (profiles 'paper' and 'paper-full'). Generated by scenes/make_paper_scenes.py:\n"
         "# do not edit by hand. The meshes under scenes/paper/meshes/ are written by the same script\n"
         "# (the harness runs it before planning); they are not committed.\n")
    for name, file, app, methods, opts, ref, comment, profiles in ENTRIES:
        keys = dict(file=file, application=app, methods=methods)
        if opts:
            keys["method_options"] = opts
        keys.update(reference=ref, params={})
        s += ms.manifest_entry(name, comment, keys, profiles)
    return s


SCENES = {"reuse_room.xml": reuse_room, "spectral_room.xml": spectral_room, "pp_fig11_room.xml": pp_fig11_room}


def generate(out: Path = OUT) -> list[Path]:
    """Write every XML and mesh; returns the XML paths."""
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    for name, make in SCENES.items():
        p = out / name
        p.write_text(make())
        paths.append(p)
    ensure_meshes(out / "meshes")
    (out.parent / "paper.toml").write_text(manifest_text())
    return paths


if __name__ == "__main__":
    for p in generate():
        print(p.relative_to(HERE))
    sys.exit(0)
