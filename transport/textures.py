"""Mitsuba 3.9.1's ``checkerboard`` and ``bitmap`` textures (RGB variants) as a ``diffuse``'s
``reflectance`` or a ``conductor``/``roughconductor``'s ``specular_reflectance``.

Such a BSDF is packed with that colour 1 and the path tracer multiplies its ``eval`` and sample
weight by the texture's value at the hit's UV (exact for these BSDFs: the colour scales the whole
BSDF and their pdfs do not depend on it). :class:`Texture` is the numpy reference; :func:`pack_textures`
and :func:`texture_eval1` are the compiled twins (tests/test_textures.py compares them, and both
with Mitsuba's own ``Texture.eval``).

Semantics (``src/textures/{checkerboard,bitmap}.cpp``, Dr.Jit's ``texture_impl.h``):

* ``uv' = to_uv · uv`` (a 3×3 affine map);
* checkerboard: ``color0`` where ``frac(u') > ½`` equals ``frac(v') > ½``, else ``color1``;
* bitmap: texel ``(i, j)`` is column ``i``, row ``j`` from the image's top; nearest takes
  ``floor(uv'·res)``, bilinear blends the four texels around ``uv'·res − ½`` (texel centres);
  indices wrap by ``repeat`` (Euclidean modulo), ``mirror`` (reflect every other period) or
  ``clamp``; 8-bit sRGB data are decoded to linear per texel before blending (not with ``raw``).
* Hit UVs: the mesh's texcoords interpolated with Embree's barycentrics; a mesh without texcoords
  gets ``(b1, b2)`` as in Mitsuba's ``Mesh::compute_surface_interaction``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .jit import kernel

__all__ = ["Texture", "srgb_to_linear", "pack_textures", "pack_scene_textures", "texture_eval1", "hit_texture1",
           "k_texture_eval", "hit_uv", "hit_texture", "texture_of",
           "TEXTURE_PLUGINS", "WRAP_MODES"]

TEXTURE_PLUGINS = ("checkerboard", "bitmap")
WRAP_MODES = ("repeat", "mirror", "clamp")
K_CHECKER, K_BITMAP = 0, 1
NTP = 14        # packed parameters per texture (see pack_textures)


def srgb_to_linear(c: np.ndarray) -> np.ndarray:
    """The sRGB transfer function's inverse (Dr.Jit's ``srgb_to_linear``)."""
    c = np.asarray(c, np.float64)
    return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)


@dataclass
class Texture:
    """A checkerboard or bitmap texture; ``data`` is linear RGB ``(H, W, 3)`` float64 (bitmap)."""
    plugin: str
    to_uv: np.ndarray                                  # (3, 3) affine map of uv
    color0: np.ndarray = field(default_factory=lambda: np.full(3, 0.4))
    color1: np.ndarray = field(default_factory=lambda: np.full(3, 0.2))
    data: np.ndarray | None = None
    nearest: bool = False
    wrap: str = "repeat"

    def _uv(self, uv):
        M = self.to_uv
        return (uv[:, 0] * M[0, 0] + uv[:, 1] * M[0, 1] + M[0, 2],
                uv[:, 0] * M[1, 0] + uv[:, 1] * M[1, 1] + M[1, 2])

    def _wrap(self, i, res):
        if self.wrap == "clamp":
            return np.clip(i, 0, res - 1)
        div = np.floor_divide(i, res)
        mod = i - div * res
        if self.wrap == "mirror":
            mod = np.where(div % 2 == 0, mod, res - 1 - mod)
        return mod

    def eval(self, uv: np.ndarray) -> np.ndarray:
        """The texture's RGB value at ``uv (n, 2)`` (before ``to_uv``): ``(n, 3)``."""
        u, v = self._uv(np.asarray(uv, np.float64))
        if self.plugin == "checkerboard":
            same = (u - np.floor(u) > 0.5) == (v - np.floor(v) > 0.5)
            return np.where(same[:, None], self.color0, self.color1)
        H, W = self.data.shape[:2]
        if self.nearest:
            i = self._wrap(np.floor(u * W).astype(np.int64), W)
            j = self._wrap(np.floor(v * H).astype(np.int64), H)
            return self.data[j, i]
        x, y = u * W - 0.5, v * H - 0.5
        i0, j0 = np.floor(x).astype(np.int64), np.floor(y).astype(np.int64)
        wx, wy = (x - i0)[:, None], (y - j0)[:, None]
        i0w, i1w = self._wrap(i0, W), self._wrap(i0 + 1, W)
        j0w, j1w = self._wrap(j0, H), self._wrap(j0 + 1, H)
        d = self.data
        return ((1 - wy) * ((1 - wx) * d[j0w, i0w] + wx * d[j0w, i1w])
                + wy * ((1 - wx) * d[j1w, i0w] + wx * d[j1w, i1w]))


def pack_textures(textures):
    """``(kinds (nt,) int32, params (nt, NTP), texels (N, 3))`` for :func:`texture_eval1`. A row of
    params: ``[0:6]`` the first two rows of ``to_uv``; a checkerboard's ``[6:9]`` color0 and
    ``[9:12]`` color1; a bitmap's ``[6]`` width, ``[7]`` height, ``[12]`` nearest + 2 × the wrap
    mode's index in WRAP_MODES and ``[13]`` its first texel's row in texels (row-major, top row first)."""
    nt = len(textures)
    kinds = np.zeros(max(nt, 1), np.int32)
    params = np.zeros((max(nt, 1), NTP))
    chunks = [np.zeros((1, 3))]
    offset = 1
    for t, tex in enumerate(textures):
        params[t, 0:6] = tex.to_uv[:2, :].ravel()
        if tex.plugin == "checkerboard":
            kinds[t] = K_CHECKER
            params[t, 6:9], params[t, 9:12] = tex.color0, tex.color1
        else:
            kinds[t] = K_BITMAP
            H, W = tex.data.shape[:2]
            params[t, 6], params[t, 7] = W, H
            params[t, 12] = float(tex.nearest) + 2.0 * WRAP_MODES.index(tex.wrap)
            params[t, 13] = offset
            chunks.append(np.ascontiguousarray(tex.data.reshape(-1, 3), np.float64))
            offset += H * W
    return kinds, params, np.ascontiguousarray(np.concatenate(chunks), np.float64)


@kernel(inline="always")
def _wrap1(i, res, mode):
    if mode == 2:
        return min(max(i, 0), res - 1)
    div = i // res
    mod = i - div * res
    if mode == 1 and div % 2 != 0:
        mod = res - 1 - mod
    return mod


@kernel(inline="always")
def _texel1(X, base, W, H, mode, i, j):
    k = base + _wrap1(j, H, mode) * W + _wrap1(i, W, mode)
    return X[k, 0], X[k, 1], X[k, 2]


@kernel(inline="always")
def texture_eval1(kinds, TP, X, t, u0, v0):
    """:meth:`Texture.eval` of texture ``t`` at one ``uv``: ``(r, g, b)``."""
    u = u0 * TP[t, 0] + v0 * TP[t, 1] + TP[t, 2]
    v = u0 * TP[t, 3] + v0 * TP[t, 4] + TP[t, 5]
    if kinds[t] == K_CHECKER:
        if (u - math.floor(u) > 0.5) == (v - math.floor(v) > 0.5):
            return TP[t, 6], TP[t, 7], TP[t, 8]
        return TP[t, 9], TP[t, 10], TP[t, 11]
    W, H = int(TP[t, 6]), int(TP[t, 7])
    flags = int(TP[t, 12])
    mode = flags >> 1
    base = int(TP[t, 13])
    if flags & 1:
        return _texel1(X, base, W, H, mode, int(math.floor(u * W)), int(math.floor(v * H)))
    x, y = u * W - 0.5, v * H - 0.5
    fi, fj = math.floor(x), math.floor(y)
    wx, wy = x - fi, y - fj
    i0, j0 = int(fi), int(fj)
    a0, a1, a2 = _texel1(X, base, W, H, mode, i0, j0)
    b0, b1, b2 = _texel1(X, base, W, H, mode, i0 + 1, j0)
    c0, c1, c2 = _texel1(X, base, W, H, mode, i0, j0 + 1)
    d0, d1, d2 = _texel1(X, base, W, H, mode, i0 + 1, j0 + 1)
    return ((1 - wy) * ((1 - wx) * a0 + wx * b0) + wy * ((1 - wx) * c0 + wx * d0),
            (1 - wy) * ((1 - wx) * a1 + wx * b1) + wy * ((1 - wx) * c1 + wx * d1),
            (1 - wy) * ((1 - wx) * a2 + wx * b2) + wy * ((1 - wx) * c2 + wx * d2))


def hit_uv(scene, prim, b1, b2) -> np.ndarray:
    """UVs ``(n, 2)`` of hits on triangles ``prim`` (valid ids) at barycentrics ``(b1, b2)``."""
    b1, b2 = np.asarray(b1, np.float64), np.asarray(b2, np.float64)
    tri = scene.faces[prim]
    T = scene.texcoords
    b0 = 1.0 - b1 - b2
    uv = T[tri[:, 0]] * b0[:, None] + T[tri[:, 1]] * b1[:, None] + T[tri[:, 2]] * b2[:, None]
    own = scene.prim_has_uv[prim]
    return np.where(own[:, None], uv, np.stack([b1, b2], axis=1))


def hit_texture(scene, prim, b1, b2, bsdf_ids) -> np.ndarray:
    """The reflectance factor ``(n, 3)`` of hits (1 where the BSDF has no texture)."""
    out = np.ones((len(bsdf_ids), 3))
    for b, bsdf in enumerate(scene.bsdfs):
        tex = texture_of(bsdf)
        sel = np.flatnonzero(bsdf_ids == b)
        if tex is not None and len(sel):
            out[sel] = tex.eval(hit_uv(scene, prim[sel], b1[sel], b2[sel]))
    return out


def texture_of(bsdf):
    """The texture scaling a (twosided) diffuse or (rough) conductor, or None."""
    inner = getattr(bsdf, "front", bsdf)
    return getattr(inner, "texture", None)


def pack_scene_textures(scene):
    """The kernels' texture tuple ``X = (bsdf_texture (nb,), texcoords (NV, 2), prim_has_uv (NF,),
    kinds, params, texels)``: ``bsdf_texture[b]`` is the texture of scene BSDF ``b`` or -1."""
    textures, ids = [], np.full(max(len(scene.bsdfs), 1), -1, np.int32)
    for b, bsdf in enumerate(scene.bsdfs):
        tex = texture_of(bsdf)
        if tex is not None:
            ids[b] = len(textures)
            textures.append(tex)
    nv, nf = len(scene.vertices64), len(scene.faces)
    T = scene.texcoords if scene.texcoords is not None else np.zeros((nv, 2))
    own = scene.prim_has_uv if scene.prim_has_uv is not None else np.zeros(nf, bool)
    c = np.ascontiguousarray
    return (ids, c(np.asarray(T, np.float64).reshape(-1, 2)), c(own, np.bool_)) + pack_textures(textures)


@kernel(inline="always")
def hit_texture1(X, faces, b, prim, b1, b2):
    """The reflectance factor of BSDF ``b`` at a hit on ``prim`` (:func:`hit_texture`, one lane)."""
    ids, T, own, kinds, TP, texels = X
    t = ids[b]
    if t < 0:
        return 1.0, 1.0, 1.0
    u, v = b1, b2
    if own[prim]:
        i0, i1, i2 = faces[prim, 0], faces[prim, 1], faces[prim, 2]
        b0 = 1.0 - b1 - b2
        u = T[i0, 0] * b0 + T[i1, 0] * b1 + T[i2, 0] * b2
        v = T[i0, 1] * b0 + T[i1, 1] * b1 + T[i2, 1] * b2
    return texture_eval1(kinds, TP, texels, t, u, v)


@kernel(_nrt=False)
def _texture_eval_into(kinds, TP, X, tids, uv, out):
    for i in range(tids.shape[0]):
        out[i, 0], out[i, 1], out[i, 2] = texture_eval1(kinds, TP, X, tids[i], uv[i, 0], uv[i, 1])


def k_texture_eval(packed, tids, uv) -> np.ndarray:
    """:func:`texture_eval1` for a batch (tests compare it with :meth:`Texture.eval`): ``(n, 3)``."""
    kinds, TP, X = packed
    out = np.zeros((len(tids), 3))
    _texture_eval_into(kinds, TP, X, np.ascontiguousarray(tids, np.int32), np.ascontiguousarray(uv, np.float64), out)
    return out
