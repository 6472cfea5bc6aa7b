"""Compiled (numba) per-lane sampling primitives shared by every kernel module: the counter-based
random stream of each lane, small numeric helpers, shading frames and square-to-disk/hemisphere
warps. Each follows its numpy twin in :mod:`transport.bsdfs` / :mod:`transport.rays` operation by
operation, so they agree to rounding.
"""
from __future__ import annotations

import math

import numpy as np

from .jit import kernel

__all__ = ["lane_key", "uniform1", "lane_uniforms", "npmax", "npmin", "clip", "erfinv", "build_frame1",
           "to_local1", "to_world1", "sincos_quarter", "concentric", "cosine_hemisphere"]


# ---- Random numbers: a counter-based stream per lane -----------------------------------------
#
# The path kernels draw their own uniforms: dimension ``dim`` (0..15) of bounce ``depth`` of lane
# ``lane`` of a stream ``seed`` is SplitMix64's output number ``lane·2^24 + depth·2^4 + dim`` after
# ``seed``: ``mix64(seed + index·γ)`` (γ the golden-ratio increment, mix64 SplitMix64's finaliser),
# the top 53 bits as a double in [0, 1). It depends only on (seed, lane, depth, dim), not on the
# order in which lanes are processed or on which worker runs a block, and nothing is drawn that is
# not used. ``depth`` wraps at 2^20 (no path gets that deep: RR) and lanes may number up to 2^39.
# tests/pt_reference.py has the same generator in numpy; tests/test_kernels_pt.py tests it
# (chi-square uniformity, independence across lanes, bounces and dimensions).

_GAMMA = np.uint64(0x9E3779B97F4A7C15)
_M1 = np.uint64(0xBF58476D1CE4E5B9)
_M2 = np.uint64(0x94D049BB133111EB)
_S30, _S27, _S31, _S11 = np.uint64(30), np.uint64(27), np.uint64(31), np.uint64(11)
_TWO_M53 = 2.0 ** -53


@kernel
def lane_key(seed, lane, depth):
    """The stream position of dimension 0 of ``(lane, depth)``: ``seed + (lane·2^24 + depth·2^4)·γ``."""
    return seed + np.uint64((np.int64(lane) << 24) | ((np.int64(depth) & 0xFFFFF) << 4)) * _GAMMA


@kernel
def uniform1(key, dim):
    """Uniform ``dim`` of the lane and bounce whose :func:`lane_key` is ``key``: ``[0, 1)``, 53 bits."""
    z = key + np.uint64(dim) * _GAMMA
    z = (z ^ (z >> _S30)) * _M1
    z = (z ^ (z >> _S27)) * _M2
    z = z ^ (z >> _S31)
    return np.float64(z >> _S11) * _TWO_M53


@kernel(_nrt=False)
def _uniforms_into(seed, lane0, depth, dim, out):
    for i in range(out.shape[0]):
        out[i] = uniform1(lane_key(seed, lane0 + i, depth), dim)


def lane_uniforms(seed, lane0: int, n: int, depth: int, dim: int) -> np.ndarray:
    """Uniform ``dim`` of bounce ``depth`` for lanes ``lane0 .. lane0 + n - 1`` of stream ``seed``."""
    out = np.empty(n)
    _uniforms_into(np.uint64(seed), int(lane0), int(depth), int(dim), out)
    return out


# ---- Small helpers ---------------------------------------------------------------------------

@kernel
def npmax(a, b):
    """``np.maximum`` for scalars (NaN propagates)."""
    if a != a:
        return a
    if b != b:
        return b
    return a if a >= b else b


@kernel
def npmin(a, b):
    if a != a:
        return a
    if b != b:
        return b
    return a if a <= b else b


@kernel
def clip(x, lo, hi):
    return npmin(npmax(x, lo), hi)


@kernel
def erfinv(y):
    """Inverse error function in double precision (Giles' single-precision start, then Newton
    steps on ``erf`` or, for ``|y| ≥ 0.5``, on ``erfc`` against the exact ``1 − |y|``, until the
    step is below rounding; agrees with ``scipy.special.erfinv`` to ~1e-15)."""
    if y != y or y < -1.0 or y > 1.0:
        return np.nan
    if y == 1.0:
        return np.inf
    if y == -1.0:
        return -np.inf
    w = -math.log((1.0 - y) * (1.0 + y))
    if w < 5.0:
        w -= 2.5
        p = 2.81022636e-08
        p = 3.43273939e-07 + p * w
        p = -3.5233877e-06 + p * w
        p = -4.39150654e-06 + p * w
        p = 0.00021858087 + p * w
        p = -0.00125372503 + p * w
        p = -0.00417768164 + p * w
        p = 0.246640727 + p * w
        p = 1.50140941 + p * w
    else:
        w = math.sqrt(w) - 3.0
        p = -0.000200214257
        p = 0.000100950558 + p * w
        p = 0.00134934322 + p * w
        p = -0.00367342844 + p * w
        p = 0.00573950773 + p * w
        p = -0.0076224613 + p * w
        p = 0.00943887047 + p * w
        p = 1.00167406 + p * w
        p = 2.83297682 + p * w
    x = p * y
    ay = abs(y)
    ax = abs(x)
    c = 2.0 / math.sqrt(math.pi)
    for _ in range(12):
        dfx = c * math.exp(-ax * ax)
        if dfx == 0.0:
            break
        if ay >= 0.5:
            step = (math.erfc(ax) - (1.0 - ay)) / dfx     # solve erfc(ax) = 1 - ay (exact for ay >= 0.5)
        else:
            step = -(math.erf(ax) - ay) / dfx
        ax = ax + step
        if abs(step) <= 1e-17 * ax:
            break
    return ax if y >= 0.0 else -ax


@kernel
def build_frame1(nx, ny, nz):
    """One lane of :func:`transport.sampling.build_frame`: ``(s, t)`` as 6 floats."""
    sign = 1.0 if nz >= 0 else -1.0
    a = -1.0 / (sign + nz)
    b = nx * ny * a
    return (1.0 + sign * (nx * nx) * a, sign * b, -sign * nx, b, sign + (ny * ny) * a, -ny)


@kernel
def to_local1(vx, vy, vz, sx, sy, sz, tx, ty, tz, nx, ny, nz):
    return (vx * sx + vy * sy + vz * sz, vx * tx + vy * ty + vz * tz, vx * nx + vy * ny + vz * nz)


@kernel
def to_world1(vx, vy, vz, sx, sy, sz, tx, ty, tz, nx, ny, nz):
    return (vx * sx + vy * tx + vz * nx, vx * sy + vy * ty + vz * ny, vx * sz + vy * tz + vz * nz)


@kernel
def _normalize3(x, y, z):
    n = math.sqrt(x * x + y * y + z * z)
    return x / n, y / n, z / n


# Taylor coefficients 1/n! of sin (odd n <= 15) and cos (even n <= 16). On |x| <= π/4 the
# truncation error is below (π/4)^17/17! = 4.6e-17 (sin) and (π/4)^18/18! = 2e-18 (cos), so with
# Horner's rounding the result is within a few ulp of libm's: inlined polynomials instead of glibc's
# sincos call, which took 15 % of the bounce kernel, at the tests' 1e-10 tolerance.
_SIN3, _SIN5, _SIN7, _SIN9 = -1.0 / 6.0, 1.0 / 120.0, -1.0 / 5040.0, 1.0 / 362880.0
_SIN11, _SIN13, _SIN15 = -1.0 / 39916800.0, 1.0 / 6227020800.0, -1.0 / 1307674368000.0
_COS2, _COS4, _COS6, _COS8 = -0.5, 1.0 / 24.0, -1.0 / 720.0, 1.0 / 40320.0
_COS10, _COS12, _COS14, _COS16 = -1.0 / 3628800.0, 1.0 / 479001600.0, -1.0 / 87178291200.0, 1.0 / 20922789888000.0


@kernel
def sincos_quarter(x):
    """``(sin x, cos x)`` for ``|x| <= π/4`` (no range reduction; see the coefficients above)."""
    z = x * x
    s = x + x * z * (_SIN3 + z * (_SIN5 + z * (_SIN7 + z * (_SIN9 + z * (_SIN11 + z * (_SIN13 + z * _SIN15))))))
    c = 1.0 + z * (_COS2 + z * (_COS4 + z * (_COS6 + z * (_COS8 + z * (_COS10 + z * (_COS12 + z * (_COS14 + z * _COS16)))))))
    return s, c


@kernel
def concentric(u0, u1):
    """:func:`transport.microfacet.square_to_uniform_disk_concentric` for one lane. The angle
    ``π/2 − φ`` of the second pair of quadrants is taken as the swap ``cos(π/2 − φ) = sin φ``, so
    sin and cos are only needed on ``|φ| <= π/4`` (:func:`sincos_quarter`)."""
    x = 2.0 * u0 - 1.0
    y = 2.0 * u1 - 1.0
    q13 = abs(x) < abs(y)
    r = y if q13 else x
    rp = x if q13 else y
    if x == 0.0 and y == 0.0:
        return 0.0, 0.0
    s, c = sincos_quarter(0.25 * np.pi * rp / r)
    if q13:
        return r * s, r * c
    return r * c, r * s


@kernel
def cosine_hemisphere(u0, u1):
    """:func:`transport.bsdfs.square_to_cosine_hemisphere` for one lane."""
    px, py = concentric(u0, u1)
    z = math.sqrt(npmax(1.0 - px * px - py * py, 0.0))
    return px, py, z
