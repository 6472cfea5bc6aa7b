"""Orientation maths of photon planes (CMIS paper eqs. 22, 25, 26), in numpy.

The numpy twins of the compiled plane weights and the SMIS pdfs build on these.
"""
from __future__ import annotations

import numpy as np

__all__ = ["jacobian", "orientation_mean_jacobian", "light_local", "analytic_orientation_weight"]


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``a × b`` over the last axis (broadcasting), without ``np.cross``'s per-call overhead."""
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    return np.stack([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0], axis=-1)


def _dot(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``a · b`` over the last axis (broadcasting)."""
    return a[..., 0] * b[..., 0] + a[..., 1] * b[..., 1] + a[..., 2] * b[..., 2]


def jacobian(ehat: np.ndarray, omega_l: np.ndarray, omega_e: np.ndarray) -> np.ndarray:
    """``J(e, x̄) = |(ê × ω_l)·ω_e| = |ê · (ω_l × ω_e)|`` (eq. 25), broadcasting over ``(..., 3)``."""
    return np.abs(_dot(ehat, _cross(omega_l, omega_e)))


def orientation_mean_jacobian(u: np.ndarray, v: np.ndarray, omega_l: np.ndarray,
                              omega_e: np.ndarray) -> np.ndarray:
    """``(1/π) ∫_0^π |(ê(α) × ω_l)·ω_e| dα = (2/π) sqrt(a² + b²)`` with ``ê(α) = cos α u + sin α v``,
    ``a = (u × ω_l)·ω_e``, ``b = (v × ω_l)·ω_e`` — the denominator of eq. 26."""
    c = _cross(omega_l, omega_e)          # (u × ω_l)·ω_e = u · (ω_l × ω_e)
    a = _dot(u, c)
    b = _dot(v, c)
    return (2.0 / np.pi) * np.sqrt(a * a + b * b)


def light_local(lights: "LightArrays", li: np.ndarray, p: np.ndarray) -> np.ndarray:
    """Light coordinates ``(a, b)`` of points ``p = o + a u + b v`` of the light's plane (m, 2),
    clamped into the light (a rectangle: ``((p − o)·u, (p − o)·v)``)."""
    q = p - lights.origin[li]
    qw = np.einsum("ij,ij->i", q, lights.w[li])
    x = np.clip(np.einsum("ij,ij->i", q, lights.u[li]) - lights.cot[li] * qw, 0.0, lights.ul[li])
    y = np.clip(qw / lights.sin[li], 0.0, lights.vl[li])
    return np.stack([x, y], axis=1)


def analytic_orientation_weight(J: np.ndarray, u: np.ndarray, v: np.ndarray, omega_l: np.ndarray,
                                omega_e: np.ndarray) -> np.ndarray:
    """The closed-form CMIS orientation weight of eq. 26.

    ``w(e, x̄) = |(ê × ω_l)·ω_e| / ((2/π) sqrt(((u × ω_l)·ω_e)² + ((v × ω_l)·ω_e)²))`` — the
    balance heuristic over orientations ``α ∈ [0, π)`` under the assumption that ``‖e‖`` does not
    depend on ``α``; it integrates to one over the orientation measure ``dα/π``.

    Parameters
    ----------
    J : ndarray (m,)
        ``|(ê × ω_l)·ω_e|`` of the plane itself.
    u, v, omega_l, omega_e : ndarray (m, 3)

    Returns
    -------
    ndarray (m,); guarded so that the denominator is never below ``(2/π) J`` (mathematically
    ``sqrt(a² + b²) >= J``), hence finite wherever ``J > 0``.
    """
    den = np.maximum(orientation_mean_jacobian(u, v, omega_l, omega_e), (2.0 / np.pi) * J)
    return np.where(den > 0, J / np.where(den > 0, den, 1.0), 0.0)
