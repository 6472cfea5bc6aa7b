"""Mitsuba's analytic shapes (``sphere``, ``disk``, ``cylinder``) as fine triangle meshes.

Each is tessellated in its local frame and mapped by the shape's ``to_world`` as Mitsuba defines it:

* ``sphere``: centre ``to_world·0`` and radius ``|to_world·x|`` (Mitsuba ignores shear and
  non-uniform scale too), vertex normals ``±(p − c)/r`` (``flip_normals`` points them inwards),
  uv = ``(φ/2π, θ/π)``;
* ``disk``: the unit disk at z = 0 facing +z (``flip_normals`` is folded into ``to_world`` by Mitsuba),
  uv = ``(r, φ/2π)``;
* ``cylinder``: the open unit tube along z ∈ [0, 1] (no caps, as Mitsuba's), normals radial,
  uv = ``(φ/2π, z)``.

Shading normals are the exact surface normals at the vertices (interpolated inside triangles); the
triangles wind so their geometric normal agrees with them. At the default resolution the area and
the silhouette differ from the exact surface by < 0.1 %, well inside parity tests' noise.
"""
from __future__ import annotations

import numpy as np

__all__ = ["tessellate", "ANALYTIC_SHAPES"]

#: Mitsuba class name -> XML plugin name of the shapes this module tessellates.
ANALYTIC_SHAPES = {"Sphere": "sphere", "Disk": "disk", "Cylinder": "cylinder"}


def _grid_faces(n_rows: int, n_cols: int) -> np.ndarray:
    """Two triangles per cell of a ``(n_rows + 1) × (n_cols + 1)`` vertex grid (row-major)."""
    r, c = np.meshgrid(np.arange(n_rows), np.arange(n_cols), indexing="ij")
    a = (r * (n_cols + 1) + c).ravel()
    b, d = a + 1, a + n_cols + 1
    return np.concatenate([np.stack([a, d, b], 1), np.stack([b, d, d + 1], 1)])


def _sphere(n_theta: int, n_phi: int):
    theta = np.linspace(0.0, np.pi, n_theta + 1)
    phi = np.linspace(0.0, 2 * np.pi, n_phi + 1)
    T, P = np.meshgrid(theta, phi, indexing="ij")
    V = np.stack([np.sin(T) * np.cos(P), np.sin(T) * np.sin(P), np.cos(T)], -1).reshape(-1, 3)
    UV = np.stack([P / (2 * np.pi), T / np.pi], -1).reshape(-1, 2)
    return V, _grid_faces(n_theta, n_phi), V.copy(), UV


def _disk(n_phi: int):
    phi = np.linspace(0.0, 2 * np.pi, n_phi + 1)[:-1]
    V = np.concatenate([[[0.0, 0.0, 0.0]], np.stack([np.cos(phi), np.sin(phi), np.zeros_like(phi)], 1)])
    i = np.arange(n_phi)
    F = np.stack([np.zeros(n_phi, np.int64), 1 + i, 1 + (i + 1) % n_phi], 1)
    N = np.tile([0.0, 0.0, 1.0], (len(V), 1))
    UV = np.concatenate([[[0.0, 0.0]], np.stack([np.ones_like(phi), phi / (2 * np.pi)], 1)])
    return V, F, N, UV


def _cylinder(n_phi: int):
    phi = np.linspace(0.0, 2 * np.pi, n_phi + 1)
    Z, P = np.meshgrid(np.array([0.0, 1.0]), phi, indexing="ij")
    V = np.stack([np.cos(P), np.sin(P), Z], -1).reshape(-1, 3)
    N = np.stack([np.cos(P), np.sin(P), np.zeros_like(P)], -1).reshape(-1, 3)
    UV = np.stack([P / (2 * np.pi), Z], -1).reshape(-1, 2)
    return V, _grid_faces(1, n_phi), N, UV


def tessellate(kind: str, to_world: np.ndarray, flipped: bool, *, n_phi: int = 256):
    """``(V, F, N, UV)`` in world space for Mitsuba shape ``kind`` (``"Sphere"``, ``"Disk"`` or
    ``"Cylinder"``) with 4×4 ``to_world`` and Mitsuba's ``has_flipped_normals()``."""
    M = np.asarray(to_world, np.float64)
    if kind == "Sphere":
        V, F, N, UV = _sphere(n_phi // 2, n_phi)
        c, r = M[:3, 3], float(np.linalg.norm(M[:3, 0]))
        V = c + r * V
    else:
        V, F, N, UV = _disk(n_phi) if kind == "Disk" else _cylinder(n_phi)
        V = V @ M[:3, :3].T + M[:3, 3]
        N = N @ np.linalg.inv(M[:3, :3])          # normals by the inverse transpose
        N /= np.maximum(np.linalg.norm(N, axis=1, keepdims=True), 1e-300)
    if flipped and kind != "Disk":
        N = -N
    fn = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])
    area = np.linalg.norm(fn, axis=1)
    F = F[area > 1e-12 * max(float(area.max()), 1e-300)]          # the sphere's pole cells
    fn = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])
    wrong = np.einsum("fj,fj->f", fn, N[F].sum(axis=1)) < 0
    F[wrong] = F[wrong][:, [0, 2, 1]]
    return V, F.astype(np.int64), N, UV
