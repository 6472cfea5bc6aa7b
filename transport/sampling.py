"""Sampling helpers and local frames, vectorised over ``(n, ...)`` arrays.

Samplers take their uniforms explicitly (pbrt-v4's convention), and come with their pdfs.
Directions are float64 ``(n, 3)`` arrays.
"""
from __future__ import annotations

import numpy as np

__all__ = [
    "normalize", "dot", "max3", "cross", "build_frame", "to_local", "to_world",
    "square_to_cosine_hemisphere", "cosine_hemisphere_pdf",
    "square_to_uniform_sphere", "uniform_sphere_pdf",
    "square_to_uniform_triangle", "power_heuristic", "balance_heuristic",
]


def dot(a, b):
    """Row-wise dot product of ``(n, 3)`` arrays -> ``(n,)`` (column-wise: faster than einsum)."""
    return a[:, 0] * b[:, 0] + a[:, 1] * b[:, 1] + a[:, 2] * b[:, 2]


def max3(a):
    """Row-wise maximum of an ``(n, 3)`` array (``a.max(axis=1)`` is ~25x slower)."""
    return np.maximum(np.maximum(a[:, 0], a[:, 1]), a[:, 2])


def cross(a, b):
    return np.cross(a, b)


def normalize(v):
    n = np.sqrt(dot(v, v))
    return v / np.where(n > 0, n, 1.0)[:, None]


def build_frame(n):
    """Orthonormal frame ``(s, t)`` around unit normals ``n`` (Duff et al. 2017, branchless).

    Returns ``s, t`` with ``(s, t, n)`` right-handed, matching Mitsuba's ``coordinate_system``.
    """
    sign = np.where(n[:, 2] >= 0, 1.0, -1.0)
    a = -1.0 / (sign + n[:, 2])
    b = n[:, 0] * n[:, 1] * a
    s = np.stack([1.0 + sign * n[:, 0] ** 2 * a, sign * b, -sign * n[:, 0]], axis=1)
    t = np.stack([b, sign + n[:, 1] ** 2 * a, -n[:, 1]], axis=1)
    return s, t


def to_local(v, s, t, n):
    return np.stack([dot(v, s), dot(v, t), dot(v, n)], axis=1)


def to_world(v, s, t, n):
    return v[:, 0:1] * s + v[:, 1:2] * t + v[:, 2:3] * n


def square_to_cosine_hemisphere(u):
    """Cosine-weighted hemisphere around +z via the concentric disk map (Shirley-Chiu)."""
    x = 2.0 * u[:, 0] - 1.0
    y = 2.0 * u[:, 1] - 1.0
    ax, ay = np.abs(x), np.abs(y)
    use_x = ax > ay
    r = np.where(use_x, x, y)
    with np.errstate(divide="ignore", invalid="ignore"):
        phi = np.where(use_x, (np.pi / 4) * (y / np.where(x == 0, 1.0, x)),
                       np.pi / 2 - (np.pi / 4) * (x / np.where(y == 0, 1.0, y)))
    dx, dy = r * np.cos(phi), r * np.sin(phi)
    z = np.sqrt(np.maximum(0.0, 1.0 - dx * dx - dy * dy))
    return np.stack([dx, dy, z], axis=1)


def cosine_hemisphere_pdf(v):
    return np.maximum(v[:, 2], 0.0) / np.pi


def square_to_uniform_sphere(u):
    z = 1.0 - 2.0 * u[:, 0]
    r = np.sqrt(np.maximum(0.0, 1.0 - z * z))
    phi = 2.0 * np.pi * u[:, 1]
    return np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=1)


def uniform_sphere_pdf(n):
    return np.full(n, 1.0 / (4.0 * np.pi))


def square_to_uniform_triangle(u):
    """Barycentrics ``(b1, b2)`` uniform on the triangle (Mitsuba's square_to_uniform_triangle)."""
    t = np.sqrt(1.0 - u[:, 0])
    return 1.0 - t, t * u[:, 1]


def power_heuristic(pdf_a, pdf_b):
    """``pdf_a² / (pdf_a² + pdf_b²)``, 0 where both vanish (Mitsuba's mis_weight, β = 2)."""
    a2 = pdf_a * pdf_a
    d = a2 + pdf_b * pdf_b
    return np.where(d > 0, a2 / np.where(d > 0, d, 1.0), 0.0)


def balance_heuristic(pdf_a, pdf_b):
    d = pdf_a + pdf_b
    return np.where(d > 0, pdf_a / np.where(d > 0, d, 1.0), 0.0)
