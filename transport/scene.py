"""Scene loading through Mitsuba's own parser into a plain numpy scene.

Mitsuba is the source of truth for scene semantics: the XML (includes, ``$param`` defaults) is parsed
and instantiated by Mitsuba (``mi.load_file(path, optimize=False)`` in ``scalar_rgb``, so shapes that
share a BSDF are not merged), and the raw properties come from ``mitsuba.parser`` (for the ones
Mitsuba does not expose through ``traverse``, e.g. ``hide_emitters``). Anything this core does not
implement raises :class:`~transport.errors.UnsupportedPluginError` naming the plugin and the file;
nothing is silently ignored.
"""
from __future__ import annotations

import hashlib
import os
import threading
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .camera import Camera
from .emitters import (AreaEmitter, ConstantEmitter, DirectionalEmitter, EmitterSet, EnvmapEmitter, PointEmitter,
                       RectLight, SpotEmitter)
from .errors import SceneError, UnsupportedPluginError, rgb_spectrum_detail, xml_plugin_name
from .film import SUPPORTED_FILTERS, PixelFilter
from .shapes import ANALYTIC_SHAPES, tessellate

__all__ = ["Scene", "Shape", "HomogeneousMedium", "IntegratorSettings", "SurfaceInteraction",
           "load_scene", "SUPPORTED_INTEGRATORS"]

SUPPORTED_INTEGRATORS = ("path", "volpath", "volpathmis", "direct")
_SUPPORTED_SHAPES = {"Rectangle": "rectangle", "Cube": "cube", "OBJMesh": "obj", "PLYMesh": "ply",
                     "Mesh": "mesh"}
_SUPPORTED_SAMPLERS = ("independent", "stratified", "multijitter", "orthogonal", "ldsampler")
_mitsuba_lock = threading.Lock()


@dataclass
class Shape:
    id: str
    kind: str                         # rectangle | cube | obj | ply | mesh | sphere | disk | cylinder
    V: np.ndarray                     # (nv, 3) float64 world space
    F: np.ndarray                     # (nf, 3) int64 (local vertex indices)
    N: np.ndarray | None              # (nv, 3) vertex normals or None
    UV: np.ndarray | None
    bsdf: int
    emitter: int = -1
    interior: int = -1
    exterior: int = -1
    prim_offset: int = 0


@dataclass
class HomogeneousMedium:
    """Mitsuba's ``homogeneous`` medium in RGB: ``σt = scale·sigma_t``, ``σs = σt·albedo``."""

    id: str
    sigma_t: np.ndarray               # (3,) already multiplied by scale
    albedo: np.ndarray                # (3,)
    scale: float = 1.0
    g: float = 0.0                    # Henyey–Greenstein asymmetry (0 = isotropic)
    phase: str = "isotropic"

    @property
    def sigma_s(self) -> np.ndarray:
        return self.sigma_t * self.albedo

    @property
    def sigma_a(self) -> np.ndarray:
        return self.sigma_t - self.sigma_s


@dataclass
class IntegratorSettings:
    type: str = "path"
    max_depth: int = -1
    rr_depth: int = 5
    hide_emitters: bool = False


@dataclass
class SurfaceInteraction:
    """Surface points of a batch of hits (arrays of length n; only valid where ``valid``)."""

    valid: np.ndarray                 # (n,) bool
    p: np.ndarray                     # (n, 3)
    t: np.ndarray                     # (n,)
    prim: np.ndarray                  # (n,)
    ng: np.ndarray                    # (n, 3) geometric normal (winding)
    ns: np.ndarray                    # (n, 3) shading normal
    shape: np.ndarray                 # (n,)
    bsdf: np.ndarray                  # (n,)
    emitter: np.ndarray               # (n,) emitter index or -1


@dataclass
class Scene:
    """A Mitsuba scene as plain numpy arrays; see :func:`load_scene`."""

    path: Path
    name: str
    params: dict
    shapes: list
    vertices: np.ndarray              # (NV, 3) float32, all shapes concatenated
    vertices64: np.ndarray            # (NV, 3) float64 (barycentric interpolation of hit points)
    faces: np.ndarray                 # (NF, 3) int32 global
    normals: np.ndarray | None        # (NV, 3) float64 vertex normals (face normals where a shape has none)
    prim_shape: np.ndarray            # (NF,) int32
    prim_bsdf: np.ndarray             # (NF,) int32
    prim_smooth_normals: np.ndarray   # (NF,) bool: interpolate vertex normals
    face_normals: np.ndarray          # (NF, 3) float64 unit
    bsdfs: list
    bsdf_names: list
    emitters: list
    rect_lights: list
    media: list
    camera: Camera
    integrator: IntegratorSettings
    default_spp: int
    features: frozenset
    content_hash: str
    files: list = field(default_factory=list)
    rfilter: PixelFilter = field(default_factory=PixelFilter)   # the film's reconstruction filter
    rgb_refusals: list = field(default_factory=list)  # one line per spectrum only spectral methods render
    texcoords: np.ndarray | None = None   # (NV, 2) float64 vertex UVs (zeros where a shape has none)
    prim_has_uv: np.ndarray | None = None  # (NF,) bool: the face's mesh has texcoords (else uv = (b1, b2))
    _tracer: Any = field(default=None, repr=False)
    _emitter_set: Any = field(default=None, repr=False)
    _edges: Any = field(default=None, repr=False)
    _kernel_data: Any = field(default=None, repr=False)

    # ----- Derived structures (built lazily, not pickled) -----
    @property
    def tracer(self):
        if self._tracer is None:
            from .rays import Tracer
            self._tracer = Tracer(self.vertices, self.faces)
        return self._tracer

    @property
    def emitter_set(self) -> EmitterSet:
        if self._emitter_set is None:
            self._emitter_set = EmitterSet(self.emitters, self.vertices64, self.faces, self.face_normals)
        return self._emitter_set

    @property
    def kernel_data(self):
        """Geometry, emitters and BSDFs packed for the compiled kernels (``transport.kernels_pt``)."""
        if self._kernel_data is None:
            from .kernels_pt import KernelScene
            self._kernel_data = KernelScene(self)
        return self._kernel_data

    def _face_edges(self):
        if self._edges is None:
            V = self.vertices64
            v0 = V[self.faces[:, 0]]
            self._edges = (v0, V[self.faces[:, 1]] - v0, V[self.faces[:, 2]] - v0)
        return self._edges

    def __getstate__(self):
        state = dict(self.__dict__)
        state["_edges"] = None
        state["_tracer"] = None
        state["_emitter_set"] = None
        state["_kernel_data"] = None
        return state

    @property
    def width(self) -> int:
        return self.camera.width

    @property
    def height(self) -> int:
        return self.camera.height

    def surface_interaction(self, hit, o: np.ndarray, d: np.ndarray) -> SurfaceInteraction:
        """Turn a :class:`~transport.rays.Hit` into surface points (float64, barycentric; compiled,
        ``transport.kernels_pt.k_surface``)."""
        from .kernels_pt import k_surface
        prim = hit.prim
        p, ng, ns, shape, bsdf, emitter = k_surface(self.kernel_data.G, prim, hit.u, hit.v)
        return SurfaceInteraction(valid=prim >= 0, p=p, t=hit.t, prim=np.where(prim >= 0, prim, -1), ng=ng,
                                  ns=ns, shape=shape, bsdf=bsdf, emitter=emitter)


# ---------------------------------------------------------------------------------------------
# Loading
# ---------------------------------------------------------------------------------------------

def _needs_interpolation(V, F, N) -> np.ndarray:
    """Per face: do the vertex normals differ from the face normal? (Mitsuba's rectangles and cubes
    carry vertex normals equal to their face normals; interpolating those is wasted work.)"""
    if N is None:
        return np.zeros(len(F), bool)
    fn = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])
    fn /= np.maximum(np.linalg.norm(fn, axis=1, keepdims=True), 1e-300)
    dev = np.abs(np.einsum("fkj,fj->fk", N[F], fn) - 1.0).max(axis=1)
    return dev > 1e-6


def _check_isotropic(bsdf, where: str, sid: str) -> None:
    """Anisotropic microfacets need Mitsuba's UV tangent frame, which the core does not build
    (it uses a frame around the shading normal): reject them rather than render them rotated."""
    for b in (bsdf, getattr(bsdf, "front", None), getattr(bsdf, "back", None)):
        distr = getattr(b, "distr", None)
        if distr is not None and distr.alpha_u != distr.alpha_v:
            raise UnsupportedPluginError(type(b).__name__, where,
                                         f"shape {sid!r}: anisotropic roughness (alpha_u != alpha_v) is not supported")


def _np(x) -> np.ndarray:
    return np.array(x, dtype=np.float64)


def _first_line(exc: BaseException) -> str:
    """The first line of Mitsuba's message; when it ends in ':' (a list follows, e.g. "Found
    unused parameters:"), the listed items too, so the message names the problem."""
    text = [t.strip() for t in str(exc).strip().splitlines() if t.strip()]
    if not text:
        return type(exc).__name__
    if text[0].endswith(":") and len(text) > 1:
        return " ".join(text[:6])
    return text[0]


def _hint(exc: BaseException) -> str:
    """What a cryptic Mitsuba message means, where we know it."""
    if "no probability mass found" in str(exc):
        return (" (a shape's surface has zero area, e.g. degenerate triangles, a 0 scale or a scene "
                "so small that the area underflows; Mitsuba cannot sample it)")
    return ""


def _hash_files(paths, params: dict) -> str:
    h = hashlib.sha256()
    for p in sorted({str(Path(p).resolve()) for p in paths}):
        h.update(Path(p).name.encode())  # names, not absolute paths: clones elsewhere hash equal
        try:
            h.update(Path(p).read_bytes())
        except OSError as exc:  # pragma: no cover - a listed file vanished
            raise SceneError(f"cannot read scene file {p}: {exc}") from None
    h.update(repr(sorted((k, str(v)) for k, v in params.items())).encode())
    return h.hexdigest()


def _referenced_files(state, scene_dir: Path) -> list[Path]:
    """Scene files parsed (includes) plus files named by ``filename`` properties (meshes)."""
    files = [Path(str(f)) for f in state.files]
    for node in state.nodes:
        props = node.props
        if "filename" in props.keys():
            f = Path(str(props["filename"]))
            files.append(f if f.is_absolute() else scene_dir / f)
    return files


def _emitter_radiance(mi, emitter, where: str, rgb_refusals: list, name: str = "radiance") -> np.ndarray:
    """Radiance of an area/constant emitter as Mitsuba evaluates it in RGB (so uniform spectra,
    srgb values and scale factors are all handled by Mitsuba itself).

    An ``irregular``/``regular``/``blackbody`` spectrum, which Mitsuba's RGB variants cannot evaluate,
    gets its film RGB (``transport.spectra.emission_to_linear_srgb``) as a stand-in and a line in
    ``rgb_refusals``: RGB methods refuse such a scene, spectral ones read the spectrum itself."""
    params = mi.traverse(emitter)
    keys = [k for k in params.keys() if k not in ("sampling_weight",)]
    kind = _spectrum_kind(params, name)
    if kind is not None:
        from .spectra import emission_to_linear_srgb, spectrum_from_mitsuba_params
        label = f"{xml_plugin_name(emitter.class_name())} emitter {emitter.id() or ''}".replace("  ", " ").strip()
        rgb_refusals.append(f"{where}: {label}: {rgb_spectrum_detail(name, kind)}")
        values = {k: params[k] for k in params.keys()}
        return emission_to_linear_srgb(spectrum_from_mitsuba_params(values, name))
    if any(not (k.startswith("radiance.value") or k.startswith("scale")) for k in keys):
        raise UnsupportedPluginError(emitter.class_name(), where,
                                     f"'{name}' is a texture; only a constant radiance (<rgb>, <spectrum>) is "
                                     f"supported (parameters: {keys})")
    si = mi.SurfaceInteraction3f()
    si.wi = mi.Vector3f(0, 0, 1)
    return _check_finite(_np(emitter.eval(si))[:3], emitter, where, "radiance")


def _spectrum_kind(params, name: str):
    """The RGB-unrenderable spectrum plugin (``irregular``, ``regular``, ``blackbody``) that
    parameter ``name`` holds, from its traversed keys, or None."""
    sub = {k[len(name) + 1:] for k in params.keys() if k.startswith(name + ".")}
    if "temperature" in sub:
        return "blackbody"
    if "wavelengths" in sub and "values" in sub:
        return "irregular"
    if "range" in sub and "values" in sub:
        return "regular"
    return None


def _check_finite(value: np.ndarray, emitter, where: str, what: str) -> np.ndarray:
    """An emitter's radiance or intensity must be finite: NaN/Inf would only be zeroed per pixel
    (a silently black image) or poison the reference."""
    if not np.all(np.isfinite(value)):
        name = emitter.id() or emitter.class_name()
        raise SceneError(f"{where}: emitter {name!r} has a non-finite {what} {value.tolist()}")
    return value


def load_scene(path, *, params: dict | None = None) -> Scene:
    """Load a Mitsuba XML scene into a :class:`Scene`.

    Parameters
    ----------
    path : str or Path
        Mitsuba 3 XML scene file.
    params : dict, optional
        Values for the scene's ``<default name=...>`` parameters (e.g. ``width``, ``height``).

    Raises
    ------
    SceneError
        Missing file, malformed XML, missing mesh file: one line naming the file and Mitsuba's message.
    UnsupportedPluginError
        A plugin (shape, BSDF, emitter, film filter, sensor, medium, integrator) we do not implement.
    """
    import mitsuba as mi

    path = Path(path)
    params = {k: v for k, v in (params or {}).items()}
    if not path.is_file():
        raise SceneError(f"scene file not found: {path}")
    kwargs = {k: str(v) for k, v in params.items()}
    with _mitsuba_lock:
        mi.set_variant("scalar_rgb")
        resolver = mi.file_resolver()
        resolver.prepend(str(path.parent.resolve()))  # relative file names resolve next to the scene, as
        try:                                          # mi.load_file does for its own parse
            state = mi.parser.parse_file(mi.parser.ParserConfig("scalar_rgb"), str(path), **kwargs)
            mscene = mi.load_file(str(path), optimize=False, **kwargs)
        except Exception as exc:
            raise SceneError(f"cannot load scene {path}: {_first_line(exc)}{_hint(exc)}") from None
        finally:
            _drop_first_path(mi, resolver)
        return _convert(mi, mscene, state, path, params)


def _drop_first_path(mi, resolver) -> None:
    """Undo one ``resolver.prepend``: rebuild the search path without its first entry."""
    rest = [resolver[i] for i in range(1, len(resolver))]
    resolver.clear()
    for p in rest:
        resolver.append(p)


def _integrator_settings(plugin: str, p, where: str) -> IntegratorSettings:
    """The integrator's settings. ``direct`` (emitter samples and BSDF samples, MIS-weighted) has
    the expectation of ``path`` with ``max_depth`` 2: visible emitters, NEE at the first hit and the
    BSDF-sampled ray's emitter, the same ``hide_emitters`` pass-through and no roulette. With
    ``bsdf_samples`` 0 it drops what only BSDF sampling finds (lights seen through delta BSDFs), which
    no method here reproduces, so that is refused."""
    keys = set(p.keys())
    hide = bool(p["hide_emitters"]) if "hide_emitters" in keys else False
    if plugin == "direct":
        shading = int(p["shading_samples"]) if "shading_samples" in keys else 1
        bsdf_samples = int(p["bsdf_samples"]) if "bsdf_samples" in keys else shading
        if bsdf_samples < 1:
            raise UnsupportedPluginError("direct", where, "bsdf_samples = 0 (emitter sampling only) is not "
                                                          "supported; use bsdf_samples >= 1 or <integrator type=\"path\">")
        return IntegratorSettings(type=plugin, max_depth=2, rr_depth=5, hide_emitters=hide)
    return IntegratorSettings(type=plugin, max_depth=int(p["max_depth"]) if "max_depth" in keys else -1,
                              rr_depth=int(p["rr_depth"]) if "rr_depth" in keys else 5, hide_emitters=hide)


def _pixel_filter(film, where: str) -> PixelFilter:
    """The film's reconstruction filter (``transport.film``); others are refused."""
    rf = film.rfilter()
    name = xml_plugin_name(rf.class_name())
    if name not in SUPPORTED_FILTERS:
        raise UnsupportedPluginError(name, where, f"reconstruction filters supported: {list(SUPPORTED_FILTERS)} "
                                                  '(e.g. <rfilter type="gaussian"/>)')
    if film.sample_border():
        raise UnsupportedPluginError("hdrfilm", where, "sample_border = true is not supported")
    radius = float(rf.radius())
    stddev = radius / 4.0 if name == "gaussian" else 0.5
    return PixelFilter(type=name, radius=radius, stddev=stddev)


def _mesh_buffers(mshape):
    """``(V, F, N or None, UV or None)`` of a Mitsuba mesh (world space)."""
    V = _np(mshape.vertex_positions_buffer()).reshape(-1, 3)
    F = np.array(mshape.faces_buffer(), dtype=np.int64).reshape(-1, 3)
    N = _np(mshape.vertex_normals_buffer()).reshape(-1, 3) if mshape.has_vertex_normals() else None
    UV = _np(mshape.vertex_texcoords_buffer()).reshape(-1, 2) if mshape.has_vertex_texcoords() else None
    return V, F, N, UV


def _analytic_mesh(mi, mshape, cls: str, where: str, sid: str):
    """A sphere, disk or cylinder as a fine mesh (``transport.shapes``)."""
    M = _np(mi.traverse(mshape)["to_world"].matrix)
    if cls != "Disk" and np.linalg.det(M[:3, :3]) < 0:
        raise UnsupportedPluginError(cls, where, f"shape {sid!r}: a mirroring to_world (negative determinant) is "
                                                 "not supported; use flip_normals")
    return tessellate(cls, M, bool(mshape.has_flipped_normals()))


def _shape_pieces(mi, mscene, where: str) -> list:
    """``(Mitsuba shape, id, instance to_world or None)`` of every surface: the scene's shapes, each
    ``instance`` expanded into the shapes of its ``shapegroup`` (Mitsuba's Instance maps the group's
    local geometry by its full affine to_world; emitters in groups Mitsuba itself refuses)."""
    hierarchy = None
    pieces = []
    for si, mshape in enumerate(mscene.shapes()):
        sid = mshape.id() or f"shape{si}"
        if mshape.class_name() != "Instance":
            pieces.append((mshape, sid, None))
            continue
        if hierarchy is None:
            hierarchy = mi.traverse(mscene).hierarchy
        M = _np(mi.traverse(mshape)["to_world"].matrix)
        if np.linalg.det(M[:3, :3]) <= 0:
            raise UnsupportedPluginError("instance", where, f"shape {sid!r}: a mirroring or singular to_world "
                                                            "(determinant <= 0) is not supported")
        group = _group_name(mshape)
        members = [obj for obj, (parent, _depth) in hierarchy.items()
                   if parent is not None and isinstance(obj, mi.Shape) and parent.class_name().startswith("ShapeGroup")
                   and parent.id() == group]
        if not members:
            raise SceneError(f"{where}: instance {sid!r}: its shapegroup {group!r} has no shapes")
        pieces += [(m, f"{sid}/{m.id() or f'shape{k}'}", M) for k, m in enumerate(members)]
    return pieces


def _group_name(instance) -> str:
    """The id of the shapegroup an Mitsuba ``Instance`` refers to (its description names it)."""
    import re
    m = re.search(r'shapegroup\s*=\s*ShapeGroup\[\s*name\s*=\s*"([^"]*)"', str(instance))
    if m is None:  # pragma: no cover - Mitsuba's to_string changed
        raise SceneError(f"cannot find the shapegroup of instance {instance.id()!r}")
    return m.group(1)


def _transformed(V, N, M):
    """Vertices and normals of a shape mapped by the affine ``M`` (normals by its inverse transpose)."""
    V = V @ M[:3, :3].T + M[:3, 3]
    if N is not None:
        N = N @ np.linalg.inv(M[:3, :3])
        N /= np.maximum(np.linalg.norm(N, axis=1, keepdims=True), 1e-300)
    return V, N


def _parallelogram_or_none(V, F, N):
    """``transport.quad_lights.parallelogram_corners`` of an emitting mesh, or None if it is not one."""
    from .quad_lights import parallelogram_corners
    try:
        return parallelogram_corners(V, F, N)
    except ValueError:
        return None


def _integrator(nodes_by_type: dict, where: str) -> IntegratorSettings:
    integ_nodes = nodes_by_type.get("Integrator", [])
    if not integ_nodes:
        return IntegratorSettings()
    plugin = integ_nodes[0].props.plugin_name()
    if plugin not in SUPPORTED_INTEGRATORS:
        raise UnsupportedPluginError(plugin, where, f"integrators supported: {list(SUPPORTED_INTEGRATORS)}")
    return _integrator_settings(plugin, integ_nodes[0].props, where)


def _sensor(mi, mscene, nodes_by_type: dict, where: str):
    """The one perspective sensor, its film's size and filter, checked for what we support."""
    sensors = mscene.sensors()
    if len(sensors) != 1:
        raise SceneError(f"{where}: expected exactly one sensor, found {len(sensors)}")
    sensor = sensors[0]
    if sensor.class_name() != "PerspectiveCamera":
        raise UnsupportedPluginError(sensor.class_name(), where, "only the 'perspective' sensor is supported")
    sp = mi.traverse(sensor)
    for key in ("principal_point_offset_x", "principal_point_offset_y"):
        if key in sp.keys() and abs(float(sp[key])) > 0:
            raise UnsupportedPluginError("perspective", where, f"'{key}' must be 0")
    film = sensor.film()
    if film.class_name() != "HDRFilm":
        raise UnsupportedPluginError(film.class_name(), where, "only 'hdrfilm' is supported")
    rfilter = _pixel_filter(film, where)
    size = [int(x) for x in film.size()]
    for axis, n in zip(("width", "height"), size):
        if n < 1:
            raise SceneError(f"{where}: film {axis} must be >= 1 pixel, got {n}")
    sampler_nodes = nodes_by_type.get("Sampler", [])
    if sampler_nodes and sampler_nodes[0].props.plugin_name() not in _SUPPORTED_SAMPLERS:
        raise UnsupportedPluginError(sampler_nodes[0].props.plugin_name(), where, "unknown sampler")
    crop = [int(x) for x in film.crop_size()] + [int(x) for x in film.crop_offset()]
    return sensor, sp, size, crop, rfilter


class _Media:
    """Homogeneous media of a scene, indexed in order of first use (``-1``: none)."""

    def __init__(self, mi, where: str, rgb_refusals: list):
        self.mi, self.where, self.rgb_refusals = mi, where, rgb_refusals
        self.index: dict[str, int] = {}
        self.media: list[HomogeneousMedium] = []

    def id(self, med) -> int:
        mi, where, rgb_refusals = self.mi, self.where, self.rgb_refusals
        media_index, media = self.index, self.media
        if med is None:
            return -1
        key = med.id() or str(med)
        if key not in media_index:
            if med.class_name() != "HomogeneousMedium":
                raise UnsupportedPluginError(med.class_name(), where, "only the 'homogeneous' medium is supported")
            mp = mi.traverse(med)
            keys = set(mp.keys())
            values = {k: mp[k] for k in keys}
            coeffs = {}
            for name in ("sigma_t", "albedo"):
                kind = _spectrum_kind(mp, name + ".value")      # a constant volume holding the spectrum
                if kind is not None:
                    # Spectral methods read the medium themselves; RGB methods refuse the scene. The
                    # stand-in is the spectrum's mean over 400-700 nm.
                    from .spectra import spectrum_from_mitsuba_params
                    label = key.splitlines()[0].rstrip("[")             # unnamed: keyed by its description
                    rgb_refusals.append(f"{where}: homogeneous medium {label!r}: {rgb_spectrum_detail(name, kind)}")
                    spectrum = spectrum_from_mitsuba_params(values, name + ".value")
                    coeffs[name] = np.full(3, float(spectrum.eval(np.linspace(400, 700, 301)).mean()))
                elif name + ".value.value" in keys and np.size(mp[name + ".value.value"]) in (1, 3):
                    coeffs[name] = np.broadcast_to(_np(mp[name + ".value.value"]).ravel(), (3,)).copy()
                else:
                    raise UnsupportedPluginError("homogeneous", where, f"{name} must be a constant or a spectrum "
                                                                       f"(parameters: {sorted(keys)})")
            sig, alb = coeffs["sigma_t"], coeffs["albedo"]
            scale = float(mp["scale"]) if "scale" in keys else 1.0
            g = float(mp["phase_function.g"]) if "phase_function.g" in keys else 0.0
            phase = "hg" if "phase_function.g" in keys else "isotropic"
            other = [k for k in keys if not (k.startswith("sigma_t") or k.startswith("albedo") or k == "scale"
                                              or k.startswith("phase_function"))]
            if other:
                raise UnsupportedPluginError("homogeneous", where, f"unsupported medium parameters {other}")
            media_index[key] = len(media)
            media.append(HomogeneousMedium(id=key, sigma_t=sig * scale, albedo=alb, scale=scale, g=g, phase=phase))
        return media_index[key]


def _rect_light(V, F, N, cls: str, e_idx: int, rad) -> RectLight | None:
    """The emitter as a parallelogram light, or None when its triangles do not form one."""
    # Mitsuba's rectangle: local [-1,1]^2 at z=0 mapped by to_world; vertices 0..3 = (-1,-1),(1,-1),(-1,1),(1,1).
    # A mesh whose triangles form a planar parallelogram gets the same form (transport.quad_lights).
    corners = (0, 1, 2) if cls == "Rectangle" else _parallelogram_or_none(V, F, N)
    if corners is not None:
        i0, i1, i2 = corners
        o, pu, pv = V[i0], V[i1] - V[i0], V[i2] - V[i0]
        ul, vl = np.linalg.norm(pu), np.linalg.norm(pv)
        nrm = np.cross(pu, pv)
        if ul > 0 and vl > 0 and np.linalg.norm(nrm) > 0:     # zero area: photon planes say why
            nrm /= np.linalg.norm(nrm)
            return RectLight(emitter=e_idx, origin=o, u=pu / ul, v=pv / vl, u_len=float(ul),
                             v_len=float(vl), normal=nrm, radiance=rad)
    return None


def _other_emitters(mi, mscene, where: str, rgb_refusals: list) -> list:
    """The scene's point, spot, directional, constant and envmap emitters (area lights come with
    their shapes)."""
    emitters = []
    for me in mscene.emitters():
        cls = me.class_name()
        if cls == "AreaLight":
            continue
        mp = mi.traverse(me)
        sw = float(mp["sampling_weight"]) if "sampling_weight" in mp.keys() else 1.0
        if cls == "PointLight" and _spectrum_kind(mp, "intensity") is not None:
            pos = _np(mp["position"]).ravel()
            intensity = _emitter_radiance(mi, me, where, rgb_refusals, "intensity")
            emitters.append(PointEmitter(position=pos, intensity=intensity, sampling_weight=sw))
        elif cls == "PointLight":
            pos = _np(mp["position"]).ravel()
            it = mi.Interaction3f()
            it.p = mi.Point3f(*(pos + np.array([0.0, 0.0, 1.0])))
            ds, spec = me.sample_direction(it, mi.Point2f(0.5, 0.5))
            intensity = _check_finite(_np(spec)[:3], me, where, "intensity")  # = I / d² at d = 1
            emitters.append(PointEmitter(position=pos, intensity=intensity, sampling_weight=sw))
        elif cls == "SpotLight":
            emitters.append(_spot(mi, me, mp, where, rgb_refusals, sw))
        elif cls == "DirectionalEmitter":
            emitters.append(_directional(mi, me, mp, where, rgb_refusals, sw))
        elif cls == "ConstantBackgroundEmitter":
            emitters.append(ConstantEmitter(radiance=_emitter_radiance(mi, me, where, rgb_refusals),
                                            sampling_weight=sw))
        elif cls == "EnvironmentMapEmitter":
            emitters.append(_envmap(me, mp, where, sw))
        else:
            raise UnsupportedPluginError(cls, where, f"{_emitter_label(me)}: emitters supported: area, point, spot, "
                                                     "directional, constant, envmap")
    return emitters


def _emitter_label(me) -> str:
    """``emitter 'id'`` for error lines (or ``emitter without an id``)."""
    return f"emitter {me.id()!r}" if me.id() else "emitter without an id"


def _spot(mi, me, mp, where: str, rgb_refusals: list, sw: float) -> SpotEmitter:
    """A ``spot`` light; its intensity as Mitsuba evaluates it on the axis (distance 1)."""
    textured = sorted(k for k in mp.keys() if k.startswith("texture.") and k != "texture.value")
    if textured:
        raise UnsupportedPluginError("spot", where, f"{_emitter_label(me)}: a spatially varying 'texture' is not "
                                                    f"supported (parameters: {textured}); use a uniform 'intensity'")
    M = _np(mp["to_world"].matrix)
    pos = M[:3, 3].copy()
    if _spectrum_kind(mp, "intensity") is not None:
        intensity = _emitter_radiance(mi, me, where, rgb_refusals, "intensity")
    else:
        axis = M[:3, 2] / np.linalg.norm(M[:3, 2])
        it = mi.Interaction3f()
        it.p = mi.Point3f(*(pos + axis))
        _ds, spec = me.sample_direction(it, mi.Point2f(0.5, 0.5))
        intensity = _check_finite(_np(spec)[:3], me, where, "intensity")  # falloff 1 on the axis, d = 1
    return SpotEmitter(position=pos, intensity=intensity, to_local=np.linalg.inv(M[:3, :3]),
                       cutoff=float(np.deg2rad(float(mp["cutoff_angle"]))),
                       beam_width=float(np.deg2rad(float(mp["beam_width"]))), sampling_weight=sw)


def _envmap(me, mp, where: str, sw: float) -> EnvmapEmitter:
    """An ``envmap``: its texels as Mitsuba loaded them (the traversed ``data`` tensor without its
    two halo columns), ``scale`` and a rotation ``to_world`` (Mitsuba does not normalise the
    direction it maps, so a scaling or shearing to_world is refused)."""
    data = np.array(mp["data"], np.float64)
    if data.ndim != 3 or data.shape[2] != 3 or data.shape[1] < 3 or data.shape[0] < 2:
        raise UnsupportedPluginError("envmap", where, f"{_emitter_label(me)}: texel data of shape {data.shape}; "
                                                      "an RGB map at least 2 texels high is needed")
    data = np.ascontiguousarray(data[:, 1:-1])
    if not np.all(np.isfinite(data)):
        raise SceneError(f"{where}: envmap {_emitter_label(me)}: the map has non-finite texels (NaN or Inf); "
                         "repair or clamp the image")
    M = _np(mp["to_world"].matrix)[:3, :3]
    if np.abs(M.T @ M - np.eye(3)).max() > 1e-5 or np.linalg.det(M) < 0:
        raise UnsupportedPluginError("envmap", where, f"{_emitter_label(me)}: to_world is not a rotation "
                                                      "(it scales, shears or mirrors directions); use <rotate> or "
                                                      "<lookat> only")
    return EnvmapEmitter(data=data, scale=float(mp["scale"]), to_world=np.ascontiguousarray(M, np.float64),
                         sampling_weight=sw, id=me.id() or "")


def _directional(mi, me, mp, where: str, rgb_refusals: list, sw: float) -> DirectionalEmitter:
    """A ``directional`` light; Mitsuba's direction ``to_world·(0, 0, 1)`` must be a unit vector
    (Mitsuba does not normalise it, so a scaling to_world would change its shading)."""
    d = _np(mp["to_world"].matrix)[:3, 2]
    if abs(np.linalg.norm(d) - 1.0) > 1e-5:
        raise UnsupportedPluginError("directional", where, f"{_emitter_label(me)}: to_world scales the direction "
                                                           f"(|to_world·z| = {np.linalg.norm(d):.6g}); give "
                                                           "<vector name=\"direction\"> or a rotation")
    if _spectrum_kind(mp, "irradiance") is not None:
        irradiance = _emitter_radiance(mi, me, where, rgb_refusals, "irradiance")
    else:
        it = mi.Interaction3f()
        it.p = mi.Point3f(0.0, 0.0, 0.0)
        _ds, spec = me.sample_direction(it, mi.Point2f(0.5, 0.5))
        irradiance = _check_finite(_np(spec)[:3], me, where, "irradiance")
    return DirectionalEmitter(to_light=-d / np.linalg.norm(d), irradiance=irradiance, sampling_weight=sw)


def _bitmap_props(mi, state, scene_dir: Path) -> dict:
    """Per bitmap file name: ``(filter_type, wrap_mode, srgb)`` from the parser nodes (Mitsuba's
    texture objects print neither mode); "conflict" where one name has two settings."""
    out: dict = {}
    for node in state.nodes:
        props = node.props
        if props.plugin_name() != "bitmap" or "filename" not in props.keys():
            continue
        keys = props.keys()
        f = Path(str(props["filename"]))
        full = f if f.is_absolute() else scene_dir / f
        raw = bool(props["raw"]) if "raw" in keys else False
        try:
            srgb = bool(mi.Bitmap(str(full)).srgb_gamma()) and not raw
        except Exception:             # noqa: BLE001 - Mitsuba itself reports an unreadable file
            srgb = not raw
        value = (str(props["filter_type"]) if "filter_type" in keys else "bilinear",
                 str(props["wrap_mode"]) if "wrap_mode" in keys else "repeat", srgb)
        name = f.name
        out[name] = value if out.get(name, value) == value else "conflict"
    return out


def _check_textures(bsdf, where: str, sid: str) -> None:
    """Textures scale a diffuse's reflectance or a (rough) conductor's specular_reflectance per hit:
    only such a BSDF, or a twosided around one, can carry one (the compiled path tracer multiplies
    the whole BSDF by it, which is exact for these: their pdfs do not depend on the colour)."""
    from .bsdfs import Conductor, Diffuse, RoughConductor, TwoSided
    scaled = (Diffuse, Conductor, RoughConductor)

    def textured(b):
        return getattr(b, "texture", None) is not None

    def walk(b):
        yield b
        for name in ("front", "back", "bsdf_0", "bsdf_1", "nested"):
            part = getattr(b, name, None)
            if part is not None:
                yield from walk(part)
    if isinstance(bsdf, scaled) or (isinstance(bsdf, TwoSided) and bsdf.back in (None, bsdf.front)
                                    and isinstance(bsdf.front, scaled)):
        return
    for part in walk(bsdf):
        if textured(part):
            kind = part.texture.plugin
            raise UnsupportedPluginError(kind, where, f"shape {sid!r}: a {kind!r} texture is supported as the "
                                         f"reflectance of a diffuse or the specular_reflectance of a conductor "
                                         f"(alone or in a twosided), not inside {bsdf.plugin!r}; use a constant "
                                         f"<rgb> colour there")


def _convert(mi, mscene, state, path: Path, params: dict) -> Scene:
    from .bsdfs import from_mitsuba
    from .textures import texture_of

    where = str(path)
    nodes_by_type: dict[str, list] = {}
    for node in state.nodes:
        nodes_by_type.setdefault(str(node.type).split(".")[-1], []).append(node)

    integrator = _integrator(nodes_by_type, where)
    sensor, sp, size, crop, rfilter = _sensor(mi, mscene, nodes_by_type, where)
    rgb_refusals: list[str] = []      # what Mitsuba's RGB variants cannot render (spectra only)
    media = _Media(mi, where, rgb_refusals)
    medium_id = media.id
    cam_medium = medium_id(sensor.get_medium()) if hasattr(sensor, "get_medium") else -1
    camera = Camera(to_world=_np(sp["to_world"].matrix), x_fov=float(sp["x_fov"]), width=crop[0], height=crop[1],
                    near_clip=float(sp["near_clip"]), far_clip=float(sp["far_clip"]), medium=cam_medium,
                    film_width=size[0], film_height=size[1], crop_x=crop[2], crop_y=crop[3])
    default_spp = int(sensor.sampler().sample_count())

    # ----- Shapes, BSDFs, area emitters -----
    shapes: list[Shape] = []
    bsdfs: list = []
    bsdf_names: list[str] = []
    bsdf_key: dict[str, int] = {}
    emitters: list = []
    rect_lights: list[RectLight] = []
    Vs, Fs, Ns, smooth_flags, prim_shape, prim_bsdf = [], [], [], [], [], []
    UVs, prim_uv = [], []
    texture_props = _bitmap_props(mi, state, path.parent)
    v_off = 0
    f_off = 0
    for si, (mshape, sid, outer) in enumerate(_shape_pieces(mi, mscene, where)):
        cls = mshape.class_name()
        if cls in ANALYTIC_SHAPES:
            V, F, N, UV = _analytic_mesh(mi, mshape, cls, where, sid)
        elif not mshape.is_mesh() or cls not in _SUPPORTED_SHAPES:
            raise UnsupportedPluginError(cls, where, f"shape {sid!r}: supported shapes are rectangle, cube, obj, ply, "
                                                     "sphere, disk, cylinder and instances of shapegroups of them")
        else:
            V, F, N, UV = _mesh_buffers(mshape)
        if outer is not None:
            V, N = _transformed(V, N, outer)
        if not np.isfinite(V).all():  # e.g. a NaN/Inf transform: the shape would silently vanish
            raise SceneError(f"{where}: shape {sid!r} has {int((~np.isfinite(V)).sum())} non-finite "
                             f"vertex coordinates (check its transform)")
        mb = mshape.bsdf()
        key = mb.id() or f"__shape_{si}"
        if key not in bsdf_key:
            bsdf_key[key] = len(bsdfs)
            ours = from_mitsuba(mb, where=f"{where} (shape {sid!r})", rgb_refusals=rgb_refusals,
                                texture_props=texture_props)
            _check_isotropic(ours, where, sid)
            _check_textures(ours, where, sid)
            bsdfs.append(ours)
            bsdf_names.append(mb.id() or mb.class_name())
        b = bsdf_key[key]
        if cls in ANALYTIC_SHAPES and texture_of(bsdfs[b]) is not None:
            raise UnsupportedPluginError(texture_of(bsdfs[b]).plugin, where, f"shape {sid!r}: textures on a "
                                         f"tessellated {ANALYTIC_SHAPES[cls]!r} are not supported (its UVs are "
                                         "analytic in Mitsuba); use a mesh (obj/ply/rectangle/cube) with texcoords")
        e_idx = -1
        if mshape.emitter() is not None:
            me = mshape.emitter()
            if me.class_name() != "AreaLight":
                raise UnsupportedPluginError(me.class_name(), where, f"emitter on shape {sid!r}")
            rad = _emitter_radiance(mi, me, where, rgb_refusals)
            e0, e1 = V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]]
            areas = 0.5 * np.linalg.norm(np.cross(e0, e1), axis=1)
            sw = float(mi.traverse(me)["sampling_weight"]) if "sampling_weight" in mi.traverse(me).keys() else 1.0
            e_idx = len(emitters)
            emitters.append(AreaEmitter(shape=si, radiance=rad, sampling_weight=sw,
                                        prims=np.arange(f_off, f_off + len(F)), areas=areas, area=float(areas.sum())))
            rect = _rect_light(V, F, N, cls, e_idx, rad)
            if rect is not None:
                rect_lights.append(rect)
        interior = medium_id(mshape.interior_medium())
        exterior = medium_id(mshape.exterior_medium())
        shapes.append(Shape(id=sid, kind=_SUPPORTED_SHAPES.get(cls) or ANALYTIC_SHAPES[cls], V=V, F=F, N=N, UV=UV, bsdf=b, emitter=e_idx,
                            interior=interior, exterior=exterior, prim_offset=f_off))
        Vs.append(V)
        Fs.append(F + v_off)
        Ns.append(N)
        UVs.append(UV if UV is not None else np.zeros((len(V), 2)))
        prim_uv.append(np.full(len(F), UV is not None))
        smooth_flags.append(_needs_interpolation(V, F, N))
        prim_shape.append(np.full(len(F), si, np.int32))
        prim_bsdf.append(np.full(len(F), b, np.int32))
        v_off += len(V)
        f_off += len(F)

    emitters += _other_emitters(mi, mscene, where, rgb_refusals)

    vertices64 = np.concatenate(Vs) if Vs else np.zeros((0, 3))
    faces = (np.concatenate(Fs) if Fs else np.zeros((0, 3), np.int64)).astype(np.int32)
    if any(n is not None for n in Ns):
        normals = np.concatenate([n if n is not None else np.zeros_like(v) for n, v in zip(Ns, Vs)])
    else:
        normals = None
    e0 = vertices64[faces[:, 1]] - vertices64[faces[:, 0]]
    e1 = vertices64[faces[:, 2]] - vertices64[faces[:, 0]]
    fn = np.cross(e0, e1)
    ln = np.linalg.norm(fn, axis=1)
    face_normals = fn / np.where(ln > 0, ln, 1.0)[:, None]

    features = {"surfaces"} if len(faces) else set()
    for e in emitters:
        features.add({AreaEmitter: "area_light", PointEmitter: "point_light", SpotEmitter: "spot_light",
                      DirectionalEmitter: "directional_light", ConstantEmitter: "constant_light",
                      EnvmapEmitter: "envmap_light"}[type(e)])
    if rect_lights:
        features.add("rect_light")
    if media.media:
        features.add("medium")
    if any(getattr(b, "has_delta", False) for b in bsdfs):
        features.add("delta_bsdf")
    if any(texture_of(b) is not None for b in bsdfs):
        features.add("texture")

    files = _referenced_files(state, path.parent)
    return Scene(
        path=path, name=path.stem, params=params, shapes=shapes,
        vertices=vertices64.astype(np.float32), vertices64=vertices64, faces=faces, normals=normals,
        prim_shape=np.concatenate(prim_shape) if prim_shape else np.zeros(0, np.int32),
        prim_bsdf=np.concatenate(prim_bsdf) if prim_bsdf else np.zeros(0, np.int32),
        prim_smooth_normals=np.concatenate(smooth_flags) if smooth_flags else np.zeros(0, bool),
        face_normals=face_normals, bsdfs=bsdfs, bsdf_names=bsdf_names, emitters=emitters,
        rect_lights=rect_lights, media=media.media, camera=camera, integrator=integrator, default_spp=default_spp,
        features=frozenset(features), content_hash=_hash_files(files, params), files=[str(f) for f in files],
        rfilter=rfilter, rgb_refusals=rgb_refusals,
        texcoords=np.concatenate(UVs) if UVs else np.zeros((0, 2)),
        prim_has_uv=np.concatenate(prim_uv) if prim_uv else np.zeros(0, bool))
