"""Parallelogram area lights from triangle meshes, and the scene checks of the single-scattering methods.

Photon planes (``transport.photon_planes``) and their brute-force cross-check
(``estimators.single_scatter_ref``) need every light as a corner ``o`` and two edge vectors
``p_u``, ``p_v`` whose cross product is the emitting side's normal (``RectLight``; the edges need
not be perpendicular). A Mitsuba ``rectangle`` has that form by construction;
:func:`parallelogram_corners` finds it in any emitting triangle mesh (a two-triangle OBJ or PLY,
or a finer triangulation) whose triangles together cover a planar parallelogram exactly once, and
says why when they do not. ``transport.scene`` runs it on every emitting mesh at load time (a
failure only leaves the mesh out of ``Scene.rect_lights``); :func:`rect_lights_of` turns a missing
light into the one-line error.

The corner and edge choice is a fixed rule, so that a mesh with the triangles of a Mitsuba
rectangle gets exactly the rectangle's parametrisation (then the lights sample identically and a
render is the same image seed for seed):

* the origin is the parallelogram corner of the first triangle (in face order) that has a whole
  parallelogram angle there (both of its edges at that vertex run along the sides); if no triangle
  has one, the first corner met in face order;
* ``p_u`` and ``p_v`` run to the two adjacent corners, ordered so that ``p_u × p_v`` points to the
  emitting side: that of the vertex normals, which Mitsuba computes from the winding when a mesh
  file has none (a mesh with normals facing against its winding emits on the normals' side).

:func:`check_single_scatter_scene` refuses, with one line, scenes whose Mitsuba meaning
(``volpath``) is not what single scattering computes (see its docstring).
"""
from __future__ import annotations

import numpy as np

from .errors import SceneError

__all__ = ["parallelogram_corners", "rect_lights_of", "check_single_scatter_scene", "PERPENDICULAR_TOL"]

# |û·v̂| at most this: the light is a rectangle, and the photon planes use its plain arithmetic
# (w = v, sin = 1, cot = 0 in transport.photon_planes.LightArrays).
PERPENDICULAR_TOL = 1e-6
_REL_TOL = 1e-5                 # planarity / corner / coverage tolerance, relative to the light's size
_F32_EPS = float(np.finfo(np.float32).eps)
_NORMAL_TOL = 1e-4              # 1 − cos of the largest accepted angle between a vertex normal and the plane's


def _hull_2d(q: np.ndarray, tol: float) -> list[int]:
    """Convex hull of 2-D points (monotone chain), counter-clockwise, dropping points within ``tol``
    of a hull edge (so that vertices along a side are not corners)."""
    order = sorted(range(len(q)), key=lambda i: (q[i, 0], q[i, 1]))

    def chain(idx):
        out: list[int] = []
        for i in idx:
            while len(out) >= 2:
                a, b = q[out[-2]], q[out[-1]]
                ab, ai = b - a, q[i] - a
                cross = ab[0] * ai[1] - ab[1] * ai[0]
                if cross <= tol * max(np.hypot(*ai), tol):
                    out.pop()
                else:
                    break
            out.append(i)
        return out

    lower, upper = chain(order), chain(order[::-1])
    return lower[:-1] + upper[:-1]


def parallelogram_corners(V, F, N=None) -> tuple[int, int, int]:
    """Vertex indices ``(origin, u_end, v_end)`` of the parallelogram the triangles ``F`` cover.

    Parameters
    ----------
    V : ndarray (nv, 3)
        Vertex positions.
    F : ndarray (nf, 3)
        Triangles (indices into ``V``); their winding gives the emitting side, unless ``N`` is given.
    N : ndarray (nv, 3), optional
        Vertex normals: Mitsuba emits on their side. They must all be the plane's normal, on the
        winding's side or all on the other (then that is the emitting side).

    Returns
    -------
    The corner rule of the module docstring: ``V[u_end] − V[origin]`` and ``V[v_end] − V[origin]``
    are the edges, their cross product points to the emitting side.

    Raises
    ------
    ValueError
        With the reason: no triangles, zero area, not planar, triangles facing different sides,
        vertex normals off the plane's normal, an outline that is not a parallelogram, or triangles
        that do not cover it exactly once.
    """
    V = np.asarray(V, np.float64).reshape(-1, 3)
    F = np.asarray(F, np.int64).reshape(-1, 3)
    if len(F) == 0:
        raise ValueError("it has no triangles")
    used = np.unique(F)
    P = V[used]
    size = float(np.max(np.ptp(P, axis=0)))
    tol = _REL_TOL * size + 8.0 * _F32_EPS * float(np.max(np.abs(P)))
    cr = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])
    fa = np.linalg.norm(cr, axis=1)
    big = int(np.argmax(fa))
    if not (size > 0 and fa[big] > 2.0 * tol * size):
        raise ValueError("it has zero area")
    n = cr[big] / fa[big]                     # the largest triangle's side; all must agree with it
    off = np.abs((P - P[0]) @ n)
    if off.max() > tol:
        raise ValueError(f"it is not planar (a vertex lies {off.max():.3g} off the plane of the others)")
    if np.any((cr @ n <= 0) & (fa > 2.0 * tol * size)):
        raise ValueError("its triangles do not all face the same side (mixed winding)")
    n = cr.sum(axis=0)
    n /= np.linalg.norm(n)
    if N is not None:
        Nu = np.asarray(N, np.float64).reshape(-1, 3)[used]
        d = (Nu @ n) / np.maximum(np.linalg.norm(Nu, axis=1), 1e-300)
        if np.all(d < -(1.0 - _NORMAL_TOL)):
            n = -n                                # the normals' side emits
        elif not np.all(d > 1.0 - _NORMAL_TOL):
            raise ValueError("its vertex normals are not all the plane's normal (Mitsuba emits along them)")
    # Exact duplicates of a position (split vertices) are one point.
    pos, canon = np.unique(P, axis=0, return_inverse=True)
    canon = canon.reshape(-1)
    rep = np.full(len(pos), np.iinfo(np.int64).max, np.int64)
    np.minimum.at(rep, canon, used)                 # lowest vertex index per position
    vid = np.full(len(V), -1, np.int64)
    vid[used] = canon
    s_ax = np.cross(n, [1.0, 0.0, 0.0] if abs(n[0]) < 0.9 else [0.0, 1.0, 0.0])
    s_ax /= np.linalg.norm(s_ax)
    q = np.stack([pos @ s_ax, pos @ np.cross(n, s_ax)], axis=1)
    hull = _hull_2d(q, tol)
    if len(hull) != 4:
        raise ValueError(f"its outline has {len(hull)} corners, not 4")
    c = pos[hull]
    gap = float(np.linalg.norm(c[0] + c[2] - c[1] - c[3]))
    if gap > tol:
        raise ValueError(f"its four corners are not a parallelogram (the diagonals' midpoints are {gap:.3g} apart)")
    _check_cover(pos, vid[F], hull, fa, tol)
    corner_of = {int(h): k for k, h in enumerate(hull)}
    k0 = _origin_corner(pos, vid[F], hull, corner_of, tol)
    a, b = hull[(k0 + 1) % 4], hull[(k0 - 1) % 4]
    o = hull[k0]
    if np.dot(np.cross(pos[a] - pos[o], pos[b] - pos[o]), n) < 0:
        a, b = b, a
    return int(rep[o]), int(rep[a]), int(rep[b])


def _on_segment(p, a, b, tol) -> np.ndarray:
    """Whether the points ``p`` (..., 3) lie within ``tol`` of the segment ``a b``."""
    ab = b - a
    s = np.clip(((p - a) @ ab) / np.dot(ab, ab), 0.0, 1.0)
    return np.linalg.norm(p - (a + s[..., None] * ab), axis=-1) <= tol


def _check_cover(pos, G, hull, fa, tol) -> None:
    """The triangles ``G`` (position ids) cover the convex outline ``hull`` exactly once: no two
    share an edge in the same direction, every unmatched edge lies on a side of the outline, and
    their areas add up to the outline's (that all face the same side is checked before)."""
    e = np.concatenate([G[:, [0, 1]], G[:, [1, 2]], G[:, [2, 0]]])
    e = e[e[:, 0] != e[:, 1]]
    m = len(pos)
    key = e[:, 0] * m + e[:, 1]
    if len(np.unique(key)) < len(key):
        raise ValueError("its triangles overlap (two share an edge in the same direction)")
    open_e = e[~np.isin(e[:, 1] * m + e[:, 0], key)]
    on_side = np.zeros(len(open_e), bool)
    for k in range(4):
        a, b = pos[hull[k]], pos[hull[(k + 1) % 4]]
        on_side |= _on_segment(pos[open_e[:, 0]], a, b, tol) & _on_segment(pos[open_e[:, 1]], a, b, tol)
    if not on_side.all():
        raise ValueError("its triangles leave a hole or a crack (an open edge inside the outline)")
    area = float(np.linalg.norm(np.cross(pos[hull[1]] - pos[hull[0]], pos[hull[3]] - pos[hull[0]])))
    covered = 0.5 * float(np.sum(fa))
    if abs(covered - area) > 4.0 * tol * np.sqrt(area) + 1e-6 * area:
        raise ValueError(f"its triangles do not cover the parallelogram exactly once (area {covered:.6g} "
                         f"vs {area:.6g})")


def _origin_corner(pos, G, hull, corner_of, tol) -> int:
    """Index into ``hull`` of the origin corner (the module docstring's rule)."""
    first = None
    for tri in G:
        for j in range(3):
            k = corner_of.get(int(tri[j]))
            if k is None:
                continue
            if first is None:
                first = k
            o, nxt, prv = pos[hull[k]], pos[hull[(k + 1) % 4]], pos[hull[(k - 1) % 4]]
            x, y = pos[tri[(j + 1) % 3]], pos[tri[(j + 2) % 3]]
            if ((_on_segment(x, o, nxt, tol) and _on_segment(y, o, prv, tol))
                    or (_on_segment(x, o, prv, tol) and _on_segment(y, o, nxt, tol))):
                return k
    if first is None:
        raise ValueError("no triangle has a corner of its outline")
    return first


_ONLY = "support parallelogram area lights only (a rectangle or a mesh forming one)"


def _where(scene) -> str:
    return str(getattr(scene, "path", "scene"))


def _unsupported_emitter(scene, index: int) -> str:
    """Why emitter ``index`` of ``scene`` has no rectangle form (for the one-line error)."""
    from .emitters import AreaEmitter
    em = scene.emitters[index]
    shapes = getattr(scene, "shapes", None)
    if not isinstance(em, AreaEmitter) or shapes is None:
        kind = type(em).__name__.replace("Emitter", "").lower() or "unknown"
        return f"emitter {index} is a {kind} light"
    shape = shapes[em.shape]
    try:
        parallelogram_corners(shape.V, shape.F, shape.N)
        reason = "its edges could not be derived"
    except ValueError as exc:
        reason = str(exc)
    return f"the emitting shape {shape.id!r} ({shape.kind}) is not a planar parallelogram: {reason}"


def rect_lights_of(scene, who: str = "photon planes") -> list:
    """The scene's lights as ``RectLight`` s, each checked: a parallelogram of positive, finite area.

    Every emitter must be an area light on a ``rectangle`` or on a triangle mesh that forms a
    parallelogram (``transport.scene`` derives the corner and edges with
    :func:`parallelogram_corners`); the edges need not be perpendicular.

    Raises
    ------
    SceneError
        One line naming the scene, the offending emitter or shape, and why.
    """
    lights = list(getattr(scene, "rect_lights", []) or [])
    where = _where(scene)
    if not scene.emitters or not lights:
        if scene.emitters:
            raise SceneError(f"{where}: {who} {_ONLY}: {_unsupported_emitter(scene, 0)}")
        raise SceneError(f"{where}: {who} need at least one parallelogram area light (the scene has no emitter)")
    if len(scene.emitters) != len(lights):
        covered = {int(r.emitter) for r in lights}
        bad = next((i for i in range(len(scene.emitters)) if i not in covered), None)
        detail = (_unsupported_emitter(scene, bad) if bad is not None else
                  f"{len(scene.emitters)} emitters, {len(lights)} rectangles")
        raise SceneError(f"{where}: {who} {_ONLY}: {detail}")
    shapes = getattr(scene, "shapes", None)
    for r in lights:
        name = repr(shapes[scene.emitters[r.emitter].shape].id) if shapes is not None else f"of emitter {r.emitter}"
        area = float(r.u_len) * float(r.v_len)
        if not (np.isfinite(area) and area > 0):
            raise SceneError(f"{where}: {who} need lights of positive area; the light {name} has area {area:g}")
    return lights


_VOLUMETRIC_INTEGRATORS = ("volpath", "volpathmis")


def _is_black(bsdf) -> bool:
    """Whether ``bsdf`` reflects and transmits nothing (its albedo is 0 from both sides)."""
    z = np.linspace(-1.0, 1.0, 9)
    wi = np.stack([np.sqrt(1.0 - z * z), np.zeros_like(z), z], axis=1)
    try:
        return bool(np.all(np.asarray(bsdf.albedo(wi)) == 0))
    except NotImplementedError:
        return False


def check_single_scatter_scene(scene, who: str = "photon planes") -> None:
    """Refuse, with one line, a scene whose Mitsuba image is not single scattering in the medium.

    These methods compute exactly what Mitsuba's ``volpath`` renders with ``max_depth = 2``,
    ``hide_emitters = true`` and black surfaces: one scattering event in the medium around the
    camera, lit directly by the lights. So the scene must say that: a ``volpath`` (or
    ``volpathmis``) integrator (``path`` and ``direct`` ignore media), ``max_depth = 2`` (1 renders
    only the emitters seen directly, 0 nothing, more or -1 adds multiple scattering),
    ``hide_emitters = true`` (the lights seen directly are not computed here), and black BSDFs
    (surfaces only occlude; with ``max_depth = 2`` Mitsuba would add their direct lighting). Russian
    roulette (``rr_depth``) changes only the noise, so any value is accepted. The camera must sit
    in a medium and the image must have at least one pixel. Scenes without an ``integrator``
    (hand-built test scenes) skip the integrator and BSDF checks.
    """
    where = _where(scene)
    cam = scene.camera
    if int(cam.width) < 1 or int(cam.height) < 1:
        raise SceneError(f"{where}: {who} need an image of at least 1 x 1 pixels, got {cam.width} x {cam.height}")
    if cam.medium < 0 or not getattr(scene, "media", None):
        raise SceneError(f"{where}: {who} need the camera inside a homogeneous medium "
                         "(<ref name=\"medium\" .../> in the sensor)")
    integ = getattr(scene, "integrator", None)
    if integ is None:
        return
    if integ.type not in _VOLUMETRIC_INTEGRATORS:
        raise SceneError(f"{where}: {who} compute volumetric single scattering, which Mitsuba renders with "
                         f"'volpath'; the scene's integrator is {integ.type!r}, which ignores media")
    if integ.max_depth != 2:
        raise SceneError(f"{where}: {who} compute single scattering only, i.e. volpath max_depth = 2 (1 renders "
                         f"only the emitters seen directly, 0 nothing, more or -1 adds multiple scattering); "
                         f"the scene has max_depth = {integ.max_depth}")
    if not integ.hide_emitters:
        raise SceneError(f"{where}: {who} do not render emitters seen directly: set hide_emitters = true "
                         "in the scene's integrator")
    for shape in getattr(scene, "shapes", []):
        bsdf = scene.bsdfs[shape.bsdf]
        if not _is_black(bsdf):
            raise SceneError(f"{where}: {who} treat surfaces as black occluders, but shape {shape.id!r} has the "
                             f"non-black BSDF {scene.bsdf_names[shape.bsdf]!r} (Mitsuba would add its lighting)")
