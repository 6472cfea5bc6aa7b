"""Compiled (numba) kernels of the wavefront path tracer (:mod:`transport.integrator`) and the
compiled BSDFs and emitters they use.

Per bounce, Python only calls Embree between kernel calls; everything per lane happens here:

* :func:`k_bounce` — per lane after a closest hit: surface interaction, emission with MIS (area
  emitters and the constant environment), then emitter sampling (area / point / constant, as
  :meth:`transport.emitters.EmitterSet.sample`), BSDF eval/pdf for the NEE direction with the power
  heuristic, the shadow ray, BSDF sampling, Russian roulette, spawn offsets and the next rays
  (float64, and float32 for Embree), compacted in place (one pass over the lanes, no per-vertex
  buffers between kernels);
* :func:`k_shadow_add` — adds the unoccluded NEE contributions.

The same per-lane functions serve the batched helpers behind ``shade_nee``, ``sample_bsdf_world``,
``eval_bsdf_world``, ``camera_rays`` and ``Scene.surface_interaction``. They follow the numpy
implementations (``transport.bsdfs``, ``microfacet``, ``fresnel``, ``emitters``, ``rays``, ``camera``)
operation by operation, so they agree to rounding: tests/test_bsdf_kernels.py (each BSDF, random
inputs) and tests/test_kernels_pt.py (lane by lane, and whole path loops against the numpy loop kept
in tests/pt_reference.py).

Random numbers: ``k_bounce`` draws its uniforms itself from a counter-based per-lane stream
(:func:`lane_key`, :func:`uniform1`: SplitMix64 output number ``lane·2^24 + depth·2^4 + dim`` of a
64-bit stream seed), an exception to the project rule "no RNG inside kernels" made for this module
(issue 3: numpy's uniforms cost as much as a fifth of the kernels' time). A number depends only on
(seed, lane, bounce, dimension), so images stay deterministic for a seed and independent of the
worker schedule; the seed of a block comes from its ``SeedSequence``, that of a ``trace_paths`` call
from the caller's ``Generator``. The batched helpers (``shade_nee`` etc.) still take their uniforms
as arguments. tests/pt_reference.py has the generator in numpy, so the reference loop uses the same
numbers.

Performance notes (numba 0.68):

* Per-lane helpers that take arrays are ``inline="always"``, and the kernels that run them are
  compiled without NRT (``_nrt=False``: they allocate nothing; thin Python wrappers allocate their
  outputs). A non-inlined call with array arguments, or taking arrays out of a tuple inside a
  per-lane function under NRT, costs reference-count updates and argument marshalling per array and
  lane — measured 130 ns instead of 20–35 ns per emitter sample.
* Python 3.11 compiles a call with more than 30 arguments as ``f(*args)``, which numba cannot
  inline; helpers therefore take the packed tuples ``E`` / ``B`` where they would exceed that.
* All kernels live in this one module on purpose: numba's on-disk cache is invalidated only by
  changes to the file that defines a cached function, not by changes to the helpers it inlined from
  elsewhere. Constants imported from ``transport.rays`` (``RAY_EPSILON``, ``SHADOW_EPSILON``) are
  frozen into the cache too: after changing them, delete ``transport/__pycache__/kernels_pt.*.nb?``.
* A cold compile of all kernels takes about a minute; :func:`transport.integrator.warm_up` does it
  (or loads the cache) before block workers fork.
"""
from __future__ import annotations

import math

import numpy as np

from .jit import kernel
from .rays import RAY_EPSILON, SHADOW_EPSILON

__all__ = ["KernelScene", "BSDFTable", "pack_bsdfs", "bsdf_eval_pdf", "bsdf_sample", "eval_local", "sample_local",
           "erfinv", "k_bounce", "k_shadow_add", "k_surface", "k_nee_batch", "k_sample_world",
           "k_eval_world", "k_emitter_sample", "k_camera_rays", "k_camera_paths", "lane_key", "uniform1", "lane_uniforms"]

E_AREA, E_POINT, E_CONSTANT = 0, 1, 2



# =============================================================================================
# BSDFs: the per-lane twins of transport.bsdfs
# =============================================================================================
#
# Every BSDF of a scene is packed into one table (BSDFTable): an integer type id per row, a row of
# float parameters and, for roughplastic, its 64-entry transmittance table. twosided rows point at
# two more rows (front, back) appended after the scene's own BSDFs. bsdf_eval_pdf and bsdf_sample
# dispatch on the type id; they follow transport.bsdfs, transport.microfacet and transport.fresnel
# operation by operation (same formulas, same order), so they agree with them to rounding
# (tests/test_bsdf_kernels.py). Local shading frame, float64, wi towards the viewer. Colours are read
# through BSDF._colour when the table is packed (an RGB table).
#
# All kernels live in this one module on purpose: numba's on-disk cache is invalidated only by
# changes to the file that defines a cached function, so helpers that a cached kernel inlines must
# sit in the same file.

# Type ids
T_NONE, T_DIFFUSE, T_CONDUCTOR, T_ROUGHCONDUCTOR, T_DIELECTRIC, T_PLASTIC, T_ROUGHPLASTIC, T_TWOSIDED, \
    T_NULL = range(9)
NPAR = 20
TABLE_RES = 64
_INV_SQRT_PI = 1.0 / math.sqrt(math.pi)


class BSDFTable:
    """Packed BSDF parameters: ``types (nb,) int32``, ``params (nb, NPAR)``, ``tables (nb, 64)``,
    ``smooth (nb,) bool`` (rows ``0..n_scene-1`` are the scene's BSDFs, in order)."""

    def __init__(self, types, params, tables, smooth, n_scene):
        self.types, self.params, self.tables, self.smooth = types, params, tables, smooth
        self.n_scene = n_scene

    @property
    def args(self):
        return self.types, self.params, self.tables


def pack_bsdfs(bsdfs) -> BSDFTable:
    """Pack a list of :class:`transport.bsdfs.BSDF` into a :class:`BSDFTable`."""
    from . import bsdfs as B

    rows: list = [None] * len(bsdfs)          # the scene's BSDFs first; nested ones are appended

    def pack(b, i=None) -> int:
        if i is None:
            i = len(rows)
            rows.append(None)
        ptype, par, tab = T_NONE, np.zeros(NPAR), np.zeros(TABLE_RES)
        col = b._colour
        if isinstance(b, B.TwoSided):
            ptype = T_TWOSIDED
            front = pack(b.front)
            par[0] = front
            par[1] = front if b.back is b.front else pack(b.back)
        elif isinstance(b, B.Null):
            ptype = T_NULL
        elif isinstance(b, B.Diffuse):
            ptype = T_DIFFUSE
            par[0:3] = col("reflectance")
        elif isinstance(b, (B.Conductor, B.RoughConductor)):
            eta, k = col("eta"), col("k")
            par[0:3], par[3:6], par[6:9] = eta, k, col("specular_reflectance")
            par[9] = float(np.all(eta == 0.0) and np.all(k == 1.0))
            if isinstance(b, B.RoughConductor):
                ptype = T_ROUGHCONDUCTOR
                d = b.distr
                par[10], par[11], par[12], par[13] = d.kind == "ggx", d.alpha_u, d.alpha_v, d.sample_visible
            else:
                ptype = T_CONDUCTOR
        elif isinstance(b, B.Dielectric):
            ptype = T_DIELECTRIC
            par[0] = b.eta
            par[1:4], par[4:7] = col("specular_reflectance"), col("specular_transmittance")
        elif isinstance(b, B.Plastic):               # plastic and roughplastic
            par[0:3], par[3:6] = col("diffuse_reflectance"), col("specular_reflectance")
            par[6], par[7], par[8], par[9], par[10] = (b.eta, b.nonlinear, b.inv_eta_2,
                                                       b.specular_sampling_weight, b.fdr_int)
            if isinstance(b, B.RoughPlastic):
                ptype = T_ROUGHPLASTIC
                d = b.distr
                par[11], par[12], par[13], par[14] = d.kind == "ggx", d.alpha_u, d.alpha_v, d.sample_visible
                par[15] = b.internal_reflectance
                tab[:] = b.external_transmittance
            else:
                ptype = T_PLASTIC
        else:
            raise TypeError(f"no compiled BSDF for {type(b).__name__} ({getattr(b, 'plugin', '?')})")
        rows[i] = (ptype, par, tab, bool(b.has_smooth))
        return i

    for i, b in enumerate(bsdfs):
        pack(b, i)
    nb = max(len(rows), 1)
    types = np.zeros(nb, np.int32)
    params = np.zeros((nb, NPAR))
    tables = np.zeros((nb, TABLE_RES))
    smooth = np.zeros(nb, bool)
    for i, (t, par, tab, sm) in enumerate(rows):
        types[i], params[i], tables[i], smooth[i] = t, par, tab, sm
    return BSDFTable(types, params, tables, smooth, len(bsdfs))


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
# sincos call, which took 15 % of the bounce kernel (issue 3), at the tests' 1e-10 tolerance.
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


# ---- Fresnel ---------------------------------------------------------------------------------

@kernel
def fresnel_dielectric1(cos_theta_i, eta):
    """``(r, cos_theta_t, eta_it, eta_ti)`` as :func:`transport.fresnel.fresnel_dielectric`."""
    outside = cos_theta_i >= 0.0
    rcp_eta = 1.0 / eta
    eta_it = eta if outside else rcp_eta
    eta_ti = rcp_eta if outside else eta
    cos_theta_t_sqr = 1.0 - (1.0 - cos_theta_i * cos_theta_i) * eta_ti * eta_ti
    cos_i = abs(cos_theta_i)
    cos_t = math.sqrt(npmax(cos_theta_t_sqr, 0.0))
    if eta == 1.0:
        r = 0.0
    elif cos_i == 0.0:
        r = 1.0
    else:
        a_s = (cos_i - eta_it * cos_t) / (cos_i + eta_it * cos_t)
        a_p = (cos_t - eta_it * cos_i) / (cos_t + eta_it * cos_i)
        r = 0.5 * (a_s * a_s + a_p * a_p)
    cos_theta_t = -cos_t if cos_theta_i >= 0.0 else cos_t
    return r, cos_theta_t, eta_it, eta_ti


@kernel
def fresnel_conductor1(c, eta, k):
    c2 = c * c
    s2 = 1.0 - c2
    s4 = s2 * s2
    temp_1 = eta * eta - k * k - s2
    a2pb2 = math.sqrt(npmax(temp_1 * temp_1 + 4.0 * k * k * eta * eta, 0.0))
    a = math.sqrt(npmax(0.5 * (a2pb2 + temp_1), 0.0))
    term_1 = a2pb2 + c2
    term_2 = 2.0 * c * a
    r_s = (term_1 - term_2) / (term_1 + term_2)
    term_3 = a2pb2 * c2 + s4
    term_4 = term_2 * s2
    r_p = r_s * (term_3 - term_4) / (term_3 + term_4)
    return 0.5 * (r_s + r_p)


@kernel(inline="always")
def _conductor_fresnel(P, b, c):
    """``specular_reflectance · F_conductor(c)`` (RGB) of conductor row ``b``."""
    if P[b, 9] != 0.0:
        return P[b, 6], P[b, 7], P[b, 8]
    return (P[b, 6] * fresnel_conductor1(c, P[b, 0], P[b, 3]),
            P[b, 7] * fresnel_conductor1(c, P[b, 1], P[b, 4]),
            P[b, 8] * fresnel_conductor1(c, P[b, 2], P[b, 5]))


# ---- Microfacet distributions ----------------------------------------------------------------

@kernel
def mf_D(ggx, au, av, mx, my, mz):
    z2 = mz * mz
    xa = mx / au
    ya = my / av
    if ggx:
        t = xa * xa + ya * ya + z2
        result = 1.0 / (np.pi * au * av * (t * t))
    else:
        result = math.exp(-(xa * xa + ya * ya) / z2) / (np.pi * au * av * z2 * z2)
    if result * mz > 1e-20:
        return result
    return 0.0


@kernel
def mf_G1(ggx, au, av, vx, vy, vz, mx, my, mz):
    ax = au * vx
    ay = av * vy
    xy_alpha_2 = ax * ax + ay * ay
    if xy_alpha_2 == 0.0:
        result = 1.0
    else:
        tan_theta_alpha_2 = xy_alpha_2 / (vz * vz)
        if ggx:
            result = 2.0 / (1.0 + math.sqrt(1.0 + tan_theta_alpha_2))
        else:
            a = 1.0 / math.sqrt(tan_theta_alpha_2)
            a2 = a * a
            if a >= 1.6:
                result = 1.0
            else:
                result = (3.535 * a + 2.181 * a2) / (1.0 + 2.276 * a + 2.577 * a2)
    vm = vx * mx + vy * my + vz * mz
    if vm * vz <= 0.0:
        return 0.0
    return result


@kernel
def _visible_11(ggx, cos_theta_i, u0, u1):
    if not ggx:
        tan_theta_i = math.sqrt(npmax(1.0 - cos_theta_i * cos_theta_i, 0.0)) / cos_theta_i
        cot_theta_i = 1.0 / tan_theta_i
        maxval = math.erf(cot_theta_i)
        u0 = clip(u0, 1e-6, 1.0 - 1e-6)
        u1 = clip(u1, 1e-6, 1.0 - 1e-6)
        x = maxval - (maxval + 1.0) * math.erf(math.sqrt(-math.log(u0)))
        ux = u0 * (1.0 + maxval + _INV_SQRT_PI * tan_theta_i * math.exp(-cot_theta_i * cot_theta_i))
        for _ in range(3):
            slope = erfinv(x)
            value = 1.0 + x + _INV_SQRT_PI * tan_theta_i * math.exp(-slope * slope) - ux
            derivative = 1.0 - slope * tan_theta_i
            x = x - value / derivative
        return erfinv(x), erfinv(2.0 * u1 - 1.0)
    px, py0 = concentric(u0, u1)
    s = 0.5 * (1.0 + cos_theta_i)
    h = math.sqrt(npmax(1.0 - px * px, 0.0))
    py = h + (py0 - h) * s
    z = math.sqrt(npmax(1.0 - px * px - py * py, 0.0))
    sin_theta_i = math.sqrt(npmax(1.0 - cos_theta_i * cos_theta_i, 0.0))
    norm = 1.0 / (sin_theta_i * py + cos_theta_i * z)
    return (cos_theta_i * py - sin_theta_i * z) * norm, px * norm


@kernel
def mf_sample(ggx, au, av, visible, wix, wiy, wiz, u0, u1):
    """Microfacet normal and its pdf ``(mx, my, mz, pdf)`` (MicrofacetDistribution.sample)."""
    if not visible:
        if au == av:
            phi = 2.0 * np.pi * u1
            sin_phi, cos_phi = math.sin(phi), math.cos(phi)
            alpha_2 = au * au
        else:
            ratio = av / au
            tmp = ratio * math.tan(2.0 * np.pi * u1)
            cos_phi = 1.0 / math.sqrt(tmp * tmp + 1.0)
            cos_phi = math.copysign(cos_phi, abs(u1 - 0.5) - 0.25)
            sin_phi = cos_phi * tmp
            ca = cos_phi / au
            sa = sin_phi / av
            alpha_2 = 1.0 / (ca * ca + sa * sa)
        if not ggx:
            cos_theta = 1.0 / math.sqrt(1.0 - alpha_2 * math.log(1.0 - u0))
            cos_theta_2 = cos_theta * cos_theta
            cos_theta_3 = npmax(cos_theta_2 * cos_theta, 1e-20)
            pdf = (1.0 - u0) / (np.pi * au * av * cos_theta_3)
        else:
            tan_theta_m_2 = alpha_2 * u0 / (1.0 - u0)
            cos_theta = 1.0 / math.sqrt(1.0 + tan_theta_m_2)
            cos_theta_2 = cos_theta * cos_theta
            temp = 1.0 + tan_theta_m_2 / alpha_2
            cos_theta_3 = npmax(cos_theta_2 * cos_theta, 1e-20)
            pdf = 1.0 / (np.pi * au * av * cos_theta_3 * temp * temp)
        sin_theta = math.sqrt(npmax(1.0 - cos_theta_2, 0.0))
        return cos_phi * sin_theta, sin_phi * sin_theta, cos_theta, pdf
    x, y, z = au * wix, av * wiy, wiz
    inv_norm = 1.0 / math.sqrt(x * x + y * y + z * z)
    x, y, z = x * inv_norm, y * inv_norm, z * inv_norm
    sin_theta_2 = x * x + y * y
    if sin_theta_2 <= 4.0 * 2.0 ** -24:
        cos_phi, sin_phi = 1.0, 0.0
    else:
        inv_sin_theta = 1.0 / math.sqrt(sin_theta_2)
        cos_phi = clip(x * inv_sin_theta, -1.0, 1.0)
        sin_phi = clip(y * inv_sin_theta, -1.0, 1.0)
    sx, sy = _visible_11(ggx, z, u0, u1)
    sx, sy = (cos_phi * sx - sin_phi * sy) * au, (sin_phi * sx + cos_phi * sy) * av
    inv_norm = 1.0 / math.sqrt(sx * sx + sy * sy + 1.0)
    mx, my, mz = -sx * inv_norm, -sy * inv_norm, inv_norm
    pdf = (mf_D(ggx, au, av, mx, my, mz) * mf_G1(ggx, au, av, wix, wiy, wiz, mx, my, mz)
           * abs(wix * mx + wiy * my + wiz * mz) / wiz)
    return mx, my, mz, pdf


# ---- Per-type eval / pdf / sample ------------------------------------------------------------

@kernel(inline="always")
def _lerp_gather(T, b, x):
    size = T.shape[1]
    x = x * (size - 1)
    index = min(int(npmax(x, 0.0)), size - 2)
    v0 = T[b, index]
    v1 = T[b, index + 1]
    return v0 + (v1 - v0) * (x - index)


@kernel(inline="always")
def _prob_specular_t(P, b, t_i):
    w = P[b, 9]
    p_s = (1.0 - t_i) * w
    p_d = t_i * (1.0 - w)
    return p_s / (p_s + p_d)


@kernel(inline="always")
def _prob_specular(P, b, f_i):
    w = P[b, 9]
    p_s = f_i * w
    p_d = (1.0 - f_i) * (1.0 - w)
    return p_s / (p_s + p_d)


@kernel(inline="always")
def _diffuse_scale(P, b, c, r_int):
    rd = P[b, c]
    if P[b, 7] != 0.0:
        return rd / (1.0 - rd * r_int)
    return rd / (1.0 - r_int)


@kernel(inline="always")
def _rc_eval_pdf(P, b, wix, wiy, wiz, wox, woy, woz):
    ggx, au, av, vis = P[b, 10] != 0.0, P[b, 11], P[b, 12], P[b, 13] != 0.0
    ci = wiz
    hx, hy, hz = _normalize3(wix + wox, wiy + woy, wiz + woz)
    f0 = f1 = f2 = 0.0
    pdf = 0.0
    if ci > 0.0 and woz > 0.0:
        D = mf_D(ggx, au, av, hx, hy, hz)
        if D != 0.0:
            G = mf_G1(ggx, au, av, wix, wiy, wiz, hx, hy, hz) * mf_G1(ggx, au, av, wox, woy, woz, hx, hy, hz)
            s = D * G / (4.0 * ci)
            F0, F1, F2 = _conductor_fresnel(P, b, wix * hx + wiy * hy + wiz * hz)
            f0, f1, f2 = s * F0, s * F1, s * F2
        wim = wix * hx + wiy * hy + wiz * hz
        wom = wox * hx + woy * hy + woz * hz
        if wim > 0.0 and wom > 0.0:
            if vis:
                pdf = D * mf_G1(ggx, au, av, wix, wiy, wiz, hx, hy, hz) / (4.0 * ci)
            else:
                pdf = D * hz / (4.0 * wom)
    return f0, f1, f2, pdf


@kernel(inline="always")
def _rp_eval_pdf(P, T, b, wix, wiy, wiz, wox, woy, woz):
    ggx, au, av, vis = P[b, 11] != 0.0, P[b, 12], P[b, 13], P[b, 14] != 0.0
    ci, co = wiz, woz
    if not (ci > 0.0 and co > 0.0):
        return 0.0, 0.0, 0.0, 0.0
    hx, hy, hz = _normalize3(wix + wox, wiy + woy, wiz + woz)
    D = mf_D(ggx, au, av, hx, hy, hz)
    F = fresnel_dielectric1(wix * hx + wiy * hy + wiz * hz, P[b, 6])[0]
    G1i = mf_G1(ggx, au, av, wix, wiy, wiz, hx, hy, hz)
    G = G1i * mf_G1(ggx, au, av, wox, woy, woz, hx, hy, hz)
    s = F * D * G / (4.0 * ci)
    t_i = _lerp_gather(T, b, clip(ci, 0.0, 1.0))
    t_o = _lerp_gather(T, b, clip(co, 0.0, 1.0))
    r_int = P[b, 15]
    k = P[b, 8] / np.pi * co * t_i * t_o
    f0 = P[b, 3] * s + _diffuse_scale(P, b, 0, r_int) * k
    f1 = P[b, 4] * s + _diffuse_scale(P, b, 1, r_int) * k
    f2 = P[b, 5] * s + _diffuse_scale(P, b, 2, r_int) * k
    ps = _prob_specular_t(P, b, t_i)
    if vis:
        p = D * G1i / (4.0 * ci)
    else:
        p = D * hz / (4.0 * (wox * hx + woy * hy + woz * hz))
    pdf = ps * p + (1.0 - ps) * co / np.pi
    return f0, f1, f2, pdf


@kernel(inline="always")
def _eval_pdf_onesided(types, P, T, b, wix, wiy, wiz, wox, woy, woz):
    t = types[b]
    if t == T_DIFFUSE:
        if wiz > 0.0 and woz > 0.0:
            c = woz / np.pi
            return P[b, 0] * c, P[b, 1] * c, P[b, 2] * c, woz / np.pi
        return 0.0, 0.0, 0.0, 0.0
    if t == T_ROUGHCONDUCTOR:
        return _rc_eval_pdf(P, b, wix, wiy, wiz, wox, woy, woz)
    if t == T_PLASTIC:
        if wiz > 0.0 and woz > 0.0:
            eta = P[b, 6]
            f_i = fresnel_dielectric1(wiz, eta)[0]
            f_o = fresnel_dielectric1(woz, eta)[0]
            k = P[b, 8] * (1.0 - f_i) * (1.0 - f_o)
            c = woz / np.pi
            r_int = P[b, 10]
            pdf = woz / np.pi * (1.0 - _prob_specular(P, b, f_i))
            return (_diffuse_scale(P, b, 0, r_int) * k * c, _diffuse_scale(P, b, 1, r_int) * k * c,
                    _diffuse_scale(P, b, 2, r_int) * k * c, pdf)
        return 0.0, 0.0, 0.0, 0.0
    if t == T_ROUGHPLASTIC:
        return _rp_eval_pdf(P, T, b, wix, wiy, wiz, wox, woy, woz)
    return 0.0, 0.0, 0.0, 0.0              # delta-only BSDFs (conductor, dielectric, null)


@kernel(inline="always")
def bsdf_eval_pdf(types, P, T, b, wix, wiy, wiz, wox, woy, woz):
    """``(f·|cos θo| RGB, pdf)`` of row ``b`` for one local direction pair (BSDF.eval, BSDF.pdf)."""
    if types[b] == T_TWOSIDED:
        if wiz > 0.0:
            return _eval_pdf_onesided(types, P, T, int(P[b, 0]), wix, wiy, wiz, wox, woy, woz)
        if wiz < 0.0:
            return _eval_pdf_onesided(types, P, T, int(P[b, 1]), wix, wiy, -wiz, wox, woy, -woz)
        return 0.0, 0.0, 0.0, 0.0
    return _eval_pdf_onesided(types, P, T, b, wix, wiy, wiz, wox, woy, woz)


@kernel(inline="always")
def _sample_onesided(types, P, T, b, wix, wiy, wiz, u1, u2a, u2b):
    """``(wo xyz, weight RGB, pdf, eta, delta, valid)`` before the invalid-lane clean-up."""
    t = types[b]
    if t == T_DIFFUSE:
        wox, woy, woz = cosine_hemisphere(u2a, u2b)
        pdf = woz / np.pi
        valid = wiz > 0.0 and pdf > 0.0
        return wox, woy, woz, P[b, 0], P[b, 1], P[b, 2], pdf, 1.0, False, valid
    if t == T_CONDUCTOR:
        w0, w1, w2 = _conductor_fresnel(P, b, wiz)
        return -wix, -wiy, wiz, w0, w1, w2, 1.0, 1.0, True, wiz > 0.0
    if t == T_ROUGHCONDUCTOR:
        ggx, au, av, vis = P[b, 10] != 0.0, P[b, 11], P[b, 12], P[b, 13] != 0.0
        mx, my, mz, pdf = mf_sample(ggx, au, av, vis, wix, wiy, wiz, u2a, u2b)
        d = wix * mx + wiy * my + wiz * mz
        wox, woy, woz = 2.0 * d * mx - wix, 2.0 * d * my - wiy, 2.0 * d * mz - wiz
        valid = wiz > 0.0 and pdf != 0.0 and woz > 0.0 and math.isfinite(pdf)
        if vis:
            weight = mf_G1(ggx, au, av, wox, woy, woz, mx, my, mz)
        else:
            weight = (mf_G1(ggx, au, av, wix, wiy, wiz, mx, my, mz) * mf_G1(ggx, au, av, wox, woy, woz, mx, my, mz)
                      * d / (wiz * mz))
        pdf = pdf / (4.0 * (wox * mx + woy * my + woz * mz))
        F0, F1, F2 = _conductor_fresnel(P, b, d)
        return wox, woy, woz, weight * F0, weight * F1, weight * F2, pdf, 1.0, False, valid
    if t == T_DIELECTRIC:
        r_i, cos_theta_t, eta_it, eta_ti = fresnel_dielectric1(wiz, P[b, 0])
        if u1 <= r_i:
            return -wix, -wiy, wiz, P[b, 1], P[b, 2], P[b, 3], r_i, 1.0, True, r_i > 0.0
        s = eta_ti * eta_ti
        pdf = 1.0 - r_i
        return (-eta_ti * wix, -eta_ti * wiy, cos_theta_t, P[b, 4] * s, P[b, 5] * s, P[b, 6] * s, pdf,
                eta_it, True, pdf > 0.0)
    if t == T_PLASTIC:
        eta = P[b, 6]
        f_i = fresnel_dielectric1(wiz, eta)[0]
        ps = _prob_specular(P, b, f_i)
        pd = 1.0 - ps
        if u1 < ps:
            k = f_i / ps
            return (-wix, -wiy, wiz, P[b, 3] * k, P[b, 4] * k, P[b, 5] * k, ps, 1.0, True,
                    wiz > 0.0 and ps > 0.0)
        wox, woy, woz = cosine_hemisphere(u2a, u2b)
        f_o = fresnel_dielectric1(woz, eta)[0]
        k = P[b, 8] * (1.0 - f_i) * (1.0 - f_o)
        r_int = P[b, 10]
        pdf = pd * woz / np.pi
        return (wox, woy, woz, _diffuse_scale(P, b, 0, r_int) * k / pd, _diffuse_scale(P, b, 1, r_int) * k / pd,
                _diffuse_scale(P, b, 2, r_int) * k / pd, pdf, 1.0, False, wiz > 0.0 and pdf > 0.0)
    if t == T_ROUGHPLASTIC:
        ci = wiz
        t_i = _lerp_gather(T, b, clip(ci, 0.0, 1.0))
        wox, woy, woz = cosine_hemisphere(u2a, u2b)
        if u1 < _prob_specular_t(P, b, t_i) and ci > 0.0:
            ggx, au, av, vis = P[b, 11] != 0.0, P[b, 12], P[b, 13], P[b, 14] != 0.0
            mx, my, mz, _p = mf_sample(ggx, au, av, vis, wix, wiy, wiz, u2a, u2b)
            d = wix * mx + wiy * my + wiz * mz
            wox, woy, woz = 2.0 * d * mx - wix, 2.0 * d * my - wiy, 2.0 * d * mz - wiz
        if not math.isfinite(wox):
            wox = 0.0
        if not math.isfinite(woy):
            woy = 0.0
        if not math.isfinite(woz):
            woz = 0.0
        f0, f1, f2, pdf = _rp_eval_pdf(P, T, b, wix, wiy, wiz, wox, woy, woz)
        valid = ci > 0.0 and pdf > 0.0
        den = pdf if valid else 1.0
        return wox, woy, woz, f0 / den, f1 / den, f2 / den, pdf, 1.0, False, valid
    if t == T_NULL:
        return -wix, -wiy, -wiz, 1.0, 1.0, 1.0, 1.0, 1.0, True, True
    return 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0, False, False


@kernel(inline="always")
def bsdf_sample(types, P, T, b, wix, wiy, wiz, u1, u2a, u2b):
    """Sample row ``b``: ``(wo xyz, weight RGB, pdf, eta, delta, valid)``; invalid lanes have zero
    ``wo``, weight and pdf, ``eta = 1`` and ``delta = False`` (``BSDFSample._finish``)."""
    flip = False
    if types[b] == T_TWOSIDED:
        if wiz > 0.0:
            b = int(P[b, 0])
        elif wiz < 0.0:
            b = int(P[b, 1])
            flip = True
            wiz = -wiz
        else:
            return 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0, False, False
    wox, woy, woz, w0, w1, w2, pdf, eta, delta, valid = _sample_onesided(types, P, T, b, wix, wiy, wiz,
                                                                         u1, u2a, u2b)
    if not valid:
        return 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0, False, False
    if flip:
        woz = -woz
    return wox, woy, woz, w0, w1, w2, pdf, eta, delta, valid


# ---- Batched entry points (tests, world-space helpers) ---------------------------------------
# Kernels without NRT (no allocation inside, no reference counting per lane) write into arrays
# that thin Python wrappers allocate.

@kernel(_nrt=False)
def _eval_local_into(types, P, T, ids, wi, wo, f, pdf):
    for i in range(ids.shape[0]):
        f0, f1, f2, p = bsdf_eval_pdf(types, P, T, ids[i], wi[i, 0], wi[i, 1], wi[i, 2],
                                      wo[i, 0], wo[i, 1], wo[i, 2])
        f[i, 0], f[i, 1], f[i, 2], pdf[i] = f0, f1, f2, p


def eval_local(types, P, T, ids, wi, wo):
    """``(f (n, 3), pdf (n,))`` for local direction pairs, BSDF row ``ids[i]`` per lane."""
    n = len(ids)
    f, pdf = np.zeros((n, 3)), np.zeros(n)
    _eval_local_into(types, P, T, _i32(ids), _f64(wi), _f64(wo), f, pdf)
    return f, pdf


@kernel(_nrt=False)
def _sample_local_into(types, P, T, ids, wi, u1, u2, wo, weight, pdf, eta, delta, valid):
    for i in range(ids.shape[0]):
        r = bsdf_sample(types, P, T, ids[i], wi[i, 0], wi[i, 1], wi[i, 2], u1[i], u2[i, 0], u2[i, 1])
        wo[i, 0], wo[i, 1], wo[i, 2] = r[0], r[1], r[2]
        weight[i, 0], weight[i, 1], weight[i, 2] = r[3], r[4], r[5]
        pdf[i], eta[i], delta[i], valid[i] = r[6], r[7], r[8], r[9]


def _sample_outputs(n):
    return np.zeros((n, 3)), np.zeros((n, 3)), np.zeros(n), np.ones(n), np.zeros(n, bool), np.zeros(n, bool)


def sample_local(types, P, T, ids, wi, u1, u2):
    """``(wo, weight, pdf, eta, delta, valid)`` for local ``wi``, BSDF row ``ids[i]`` per lane."""
    out = _sample_outputs(len(ids))
    _sample_local_into(types, P, T, _i32(ids), _f64(wi), _f64(u1), _f64(u2), *out)
    return out


def _f64(a):
    return np.ascontiguousarray(a, np.float64)


def _i32(a):
    return np.ascontiguousarray(a, np.int32)


# =============================================================================================
# Scene packing and the path-tracing kernels
# =============================================================================================

class KernelScene:
    """A scene's arrays packed for the kernels: geometry ``G``, emitters ``E`` and BSDFs ``B``."""

    def __init__(self, scene):
        from .emitters import AreaEmitter, ConstantEmitter, PointEmitter

        F = np.asarray(scene.faces, np.int64).reshape(-1, 3)
        v0, e1, e2 = scene._face_edges() if len(F) else (np.zeros((0, 3)),) * 3
        normals = scene.normals if scene.normals is not None else np.zeros((1, 3))
        es = scene.emitter_set
        c = np.ascontiguousarray
        self.G = (c(v0, np.float64), c(e1, np.float64), c(e2, np.float64),
                  c(np.asarray(scene.face_normals, np.float64).reshape(-1, 3)), c(normals, np.float64), c(F),
                  c(scene.prim_smooth_normals, np.bool_), c(scene.prim_bsdf, np.int32),
                  c(es.prim_emitter, np.int32), c(scene.prim_shape, np.int32))
        ne = len(es.emitters)
        em_type = np.zeros(ne, np.int32)
        em_rad = np.zeros((ne, 3))
        em_pos = np.zeros((ne, 3))
        em_area = np.zeros(ne)
        tri_off = np.zeros(ne + 1, np.int64)
        tri = []
        for i, e in enumerate(es.emitters):
            if isinstance(e, AreaEmitter):
                em_type[i] = E_AREA
                em_rad[i] = e.radiance
                em_area[i] = e.area
                cdf, tv0, te1, te2, tn = es._area_tables(i)
                tri.append((cdf, np.asarray(e.areas, np.float64), tv0, te1, te2, tn))
                tri_off[i + 1] = tri_off[i] + len(cdf)
            else:
                if isinstance(e, PointEmitter):
                    em_type[i] = E_POINT
                    em_rad[i] = e.intensity
                    em_pos[i] = e.position
                elif isinstance(e, ConstantEmitter):
                    em_type[i] = E_CONSTANT
                    em_rad[i] = e.radiance
                else:  # pragma: no cover - EmitterSet only holds these three
                    raise TypeError(f"no compiled emitter for {type(e).__name__}")
                tri_off[i + 1] = tri_off[i]

        def cat(j, shape):
            return c(np.concatenate([t[j] for t in tri]) if tri else np.zeros(shape), np.float64)

        env = es.environment
        env_info = np.array([env, es.select_pmf[env] if env >= 0 else 0.0], np.float64)
        self.E = (em_type, c(np.asarray(es.select_pmf, np.float64)), c(np.asarray(es.select_cdf, np.float64)),
                  em_rad, em_pos, em_area, tri_off, cat(0, 0), cat(1, 0), cat(2, (0, 3)), cat(3, (0, 3)),
                  cat(4, (0, 3)), cat(5, (0, 3)), env_info)
        self.table = pack_bsdfs(scene.bsdfs)
        t = self.table
        self.B = (t.types, t.params, t.tables, t.smooth)


# ---- Per-lane building blocks ------------------------------------------------------------------

@kernel(inline="always")
def _search_right(a, lo, hi, x):
    """``lo + np.searchsorted(a[lo:hi], x, side="right")``."""
    while lo < hi:
        mid = (lo + hi) >> 1
        if x < a[mid]:
            hi = mid
        else:
            lo = mid + 1
    return lo


@kernel
def spawn1(px, py, pz, nx, ny, nz, dx, dy, dz):
    """:func:`transport.rays.spawn_offset` for one lane."""
    mag = (1.0 + npmax(npmax(abs(px), abs(py)), abs(pz))) * RAY_EPSILON
    side = 1.0 if dx * nx + dy * ny + dz * nz >= 0.0 else -1.0
    s = mag * side
    return px + nx * s, py + ny * s, pz + nz * s


@kernel
def power_heuristic1(a, b):
    a2 = a * a
    d = a2 + b * b
    return a2 / d if d > 0 else 0.0


@kernel(inline="always")
def roulette1(b0, b1, b2, e, depth, rr_depth, key):
    """Russian roulette as Mitsuba after a bounce to ``depth`` (throughput ``b`` after the BSDF
    weight, relative IOR ``e``): ``q = min(max(b)·e², 0.95)`` from ``depth >= rr_depth`` on, with
    uniform 6 of ``key``. Returns ``(b / q or 0, survived, max(b) before the division)``."""
    beta_max = npmax(npmax(b0, b1), b2)
    survive = True
    if depth >= rr_depth:
        q = npmin(beta_max * e * e, 0.95)
        survive = uniform1(key, 6) < q
        if survive:
            qq = q if q > 0 else 1.0
            b0, b1, b2 = b0 / qq, b1 / qq, b2 / qq
        else:
            b0 = b1 = b2 = 0.0
    return b0, b1, b2, survive, beta_max


@kernel(inline="always")
def surface1(v0, e1, e2, fn, vn, faces, smooth_n, prim, b1, b2):
    """Point, geometric and shading normal of a hit (``Scene.surface_interaction``, one lane)."""
    px = v0[prim, 0] + e1[prim, 0] * b1 + e2[prim, 0] * b2
    py = v0[prim, 1] + e1[prim, 1] * b1 + e2[prim, 1] * b2
    pz = v0[prim, 2] + e1[prim, 2] * b1 + e2[prim, 2] * b2
    ngx, ngy, ngz = fn[prim, 0], fn[prim, 1], fn[prim, 2]
    nsx, nsy, nsz = ngx, ngy, ngz
    if smooth_n[prim]:
        i0, i1, i2 = faces[prim, 0], faces[prim, 1], faces[prim, 2]
        b0 = 1.0 - b1 - b2
        x = vn[i0, 0] * b0 + vn[i1, 0] * b1 + vn[i2, 0] * b2
        y = vn[i0, 1] * b0 + vn[i1, 1] * b1 + vn[i2, 1] * b2
        z = vn[i0, 2] * b0 + vn[i1, 2] * b1 + vn[i2, 2] * b2
        ln = math.sqrt(x * x + y * y + z * z)
        if not ln > 0:
            ln = 1.0
        nsx, nsy, nsz = x / ln, y / ln, z / ln
    return px, py, pz, ngx, ngy, ngz, nsx, nsy, nsz


@kernel(inline="always")
def emitter_sample1(em_type, sel_pmf, sel_cdf, em_rad, em_pos, em_area, tri_off, tri_cdf, tri_area, tv0, te1, te2, tn,
                    px, py, pz, u_sel, u0, u1):
    """One lane of ``EmitterSet.sample``: ``(wi xyz, dist, weight RGB, pdf, delta, q xyz, nq xyz,
    emitter)``. The emitter tables are ``KernelScene.E`` (arrays passed one by one: taking them out
    of a tuple inside a per-lane function costs a reference-count update per array and lane)."""
    ne = em_type.shape[0]
    idx = min(_search_right(sel_cdf, 0, ne, u_sel * sel_cdf[ne - 1]), ne - 1)
    sel = sel_pmf[idx]
    t = em_type[idx]
    r0, r1, r2 = em_rad[idx, 0], em_rad[idx, 1], em_rad[idx, 2]
    if t == E_AREA:
        a, b = tri_off[idx], tri_off[idx + 1]
        total = tri_cdf[b - 1]
        k = min(_search_right(tri_cdf, a, b, u0 * total), b - 1)
        lo = tri_cdf[k - 1] if k > a else 0.0
        u_re = npmin(npmax((u0 * total - lo) / tri_area[k], 0.0), 1.0 - 1e-16)
        tt = math.sqrt(1.0 - u_re)
        b1, b2 = 1.0 - tt, tt * u1
        qx = tv0[k, 0] + te1[k, 0] * b1 + te2[k, 0] * b2
        qy = tv0[k, 1] + te1[k, 1] * b1 + te2[k, 1] * b2
        qz = tv0[k, 2] + te1[k, 2] * b1 + te2[k, 2] * b2
        nx, ny, nz = tn[k, 0], tn[k, 1], tn[k, 2]
        dx, dy, dz = qx - px, qy - py, qz - pz
        d2 = dx * dx + dy * dy + dz * dz
        dd = math.sqrt(d2)
        s = dd if dd > 0 else 1.0
        wx, wy, wz = dx / s, dy / s, dz / s
        cos_l = -(wx * nx + wy * ny + wz * nz)
        pdf_sa = sel * d2 / (npmax(abs(cos_l), 1e-300) * em_area[idx])
        if cos_l > 0 and dd > 0:
            return (wx, wy, wz, dd, r0 / pdf_sa, r1 / pdf_sa, r2 / pdf_sa, pdf_sa, False,
                    qx, qy, qz, nx, ny, nz, idx)
        return wx, wy, wz, dd, 0.0, 0.0, 0.0, 0.0, False, qx, qy, qz, nx, ny, nz, idx
    if t == E_POINT:
        qx, qy, qz = em_pos[idx, 0], em_pos[idx, 1], em_pos[idx, 2]
        dx, dy, dz = qx - px, qy - py, qz - pz
        d2 = dx * dx + dy * dy + dz * dz
        dd = math.sqrt(d2)
        s = dd if dd > 0 else 1.0
        den = sel * (d2 if d2 > 0 else np.inf)
        return (dx / s, dy / s, dz / s, dd, r0 / den, r1 / den, r2 / den, 0.0, True,
                qx, qy, qz, 0.0, 0.0, 0.0, idx)
    # constant environment: uniform sphere
    z = 1.0 - 2.0 * u0
    r = math.sqrt(npmax(0.0, 1.0 - z * z))
    phi = 2.0 * np.pi * u1
    pdf_sa = sel / (4.0 * np.pi)
    return (r * math.cos(phi), r * math.sin(phi), z, np.inf, r0 / pdf_sa, r1 / pdf_sa, r2 / pdf_sa, pdf_sa,
            False, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, idx)


@kernel(inline="always")
def nee1(E, B, b, px, py, pz, ngx, ngy, ngz, nsx, nsy, nsz, sx, sy, sz, tx, ty, tz, wix, wiy, wiz, u_sel, u0, u1,
         mis, offset_q):
    """Next-event estimation at one surface point (``shade_nee``, one lane): the (MIS-weighted)
    contribution before visibility, whether a shadow ray is needed, and that ray
    ``(origin, direction, far)`` as Embree gets it: towards a point, Mitsuba's unnormalised segment
    ``q − o`` with ``far = 1 − ShadowEpsilon`` (with ``offset_q`` the emitter point ``q`` is first
    offset off its surface, as ``shade_nee`` does for path reuse; the path loop does not, as
    Mitsuba's ``spawn_ray_to``); towards the environment a unit direction. ``(s, t)``:
    ``build_frame1(ns)``."""
    em_type, sel_pmf, sel_cdf, em_rad, em_pos, em_area, tri_off, tri_cdf, tri_area, tv0, te1, te2, tn, _env = E
    types, P, T, _smooth = B
    (lx, ly, lz, dist, w0, w1, w2, pdf_e, delta, qx, qy, qz, nqx, nqy, nqz,
     _em) = emitter_sample1(em_type, sel_pmf, sel_cdf, em_rad, em_pos, em_area, tri_off, tri_cdf, tri_area, tv0, te1, te2, tn,
                            px, py, pz, u_sel, u0, u1)
    ax, ay, az = to_local1(wix, wiy, wiz, sx, sy, sz, tx, ty, tz, nsx, nsy, nsz)
    bx, by, bz = to_local1(lx, ly, lz, sx, sy, sz, tx, ty, tz, nsx, nsy, nsz)
    f0, f1, f2, pdf_b = bsdf_eval_pdf(types, P, T, b, ax, ay, az, bx, by, bz)
    c0, c1, c2 = f0 * w0, f1 * w1, f2 * w2
    live = c0 != 0 or c1 != 0 or c2 != 0
    if mis:
        w = 1.0 if delta else power_heuristic1(pdf_e, pdf_b)
        c0, c1, c2 = c0 * w, c1 * w, c2 * w
    ox = oy = oz = 0.0
    far = 0.0
    if live:
        ox, oy, oz, lx, ly, lz, far = shadow_ray1(px, py, pz, ngx, ngy, ngz, lx, ly, lz, dist, qx, qy, qz,
                                                  nqx, nqy, nqz, offset_q)
    return c0, c1, c2, live, ox, oy, oz, lx, ly, lz, far


@kernel
def shadow_ray1(px, py, pz, ngx, ngy, ngz, lx, ly, lz, dist, qx, qy, qz, nqx, nqy, nqz, offset_q):
    """The shadow ray of an emitter sample ``(l, dist, q, nq)`` at ``p`` as Embree gets it:
    ``(origin, direction, far)`` (see :func:`nee1`)."""
    if math.isfinite(dist):
        if offset_q and (nqx != 0 or nqy != 0 or nqz != 0):
            qx, qy, qz = spawn1(qx, qy, qz, nqx, nqy, nqz, -lx, -ly, -lz)
        ox, oy, oz = spawn1(px, py, pz, ngx, ngy, ngz, qx - px, qy - py, qz - pz)
        # Mitsuba's spawn_ray_to: the unnormalised segment, t in (0, 1 - ShadowEpsilon)
        return ox, oy, oz, qx - ox, qy - oy, qz - oz, 1.0 - SHADOW_EPSILON
    ox, oy, oz = spawn1(px, py, pz, ngx, ngy, ngz, lx, ly, lz)
    return ox, oy, oz, lx, ly, lz, 1e36


# ---- The path loop ---------------------------------------------------------------------------

@kernel(_nrt=False)
def k_bounce(G, E, B, n, prim, hu, hv, seed, depth, rr_depth, count_emission, cont, d, lane, beta, eta,
             p_prev, pdf_prev, delta_prev, L, o32, d32, so32, sd32, sfar, slane, sc):
    """One bounce of rays ``0..n-1`` after Embree's closest hits ``prim, hu, hv``: emission at the hit
    (MIS against the previous vertex's NEE; area emitters and the constant environment), then, where
    one more vertex is allowed (``cont``), NEE, BSDF sampling and Russian roulette (``depth`` is the
    depth after this bounce). Survivors are compacted in place into the ray arrays (``d, lane, beta,
    eta, p_prev, pdf_prev, delta_prev`` and ``o32, d32`` for Embree: slot ``j <= i`` is written only
    after lane ``i`` has been read); NEE shadow rays go to ``so32, sd32, sfar`` with their lane and
    throughput-weighted contribution ``slane, sc``. Uniforms: dimensions 0–2 (NEE: emitter, point),
    3–5 (BSDF: lobe, direction) and 6 (RR) of ``lane_key(seed, lane, depth)``, each drawn only where
    it is used. Returns ``(n_next, n_shadow, n_invalid)``."""
    v0, e1, e2, fn, vn, faces, smooth_n, prim_bsdf, prim_em, _prim_shape = G
    em_type, sel_pmf, sel_cdf, em_rad, em_pos, em_area, tri_off, tri_cdf, tri_area, tv0, te1, te2, tn, env_info = E
    types, P, T, smooth = B
    env = int(env_info[0])
    env_sel = env_info[1]
    do_nee = em_type.shape[0] > 0
    n_next = 0
    n_sh = 0
    n_bad = 0
    for i in range(n):
        pr = prim[i]
        dx, dy, dz = d[i, 0], d[i, 1], d[i, 2]
        ln = lane[i]
        b0, b1, b2 = beta[i, 0], beta[i, 1], beta[i, 2]
        if pr < 0:
            if count_emission and env >= 0:
                pdf_em = 0.0 if delta_prev[i] else env_sel / (4.0 * np.pi)
                w = power_heuristic1(pdf_prev[i], pdf_em)
                L[ln, 0] += b0 * em_rad[env, 0] * w
                L[ln, 1] += b1 * em_rad[env, 1] * w
                L[ln, 2] += b2 * em_rad[env, 2] * w
            continue
        px, py, pz, ngx, ngy, ngz, nsx, nsy, nsz = surface1(v0, e1, e2, fn, vn, faces, smooth_n, pr, np.float64(hu[i]),
                                                                  np.float64(hv[i]))
        em = prim_em[pr]
        if count_emission and em >= 0:
            front = (-dx) * nsx + (-dy) * nsy + (-dz) * nsz > 0
            r0 = em_rad[em, 0] if front else 0.0
            r1 = em_rad[em, 1] if front else 0.0
            r2 = em_rad[em, 2] if front else 0.0
            if delta_prev[i]:
                pdf_em = 0.0
            else:
                qx, qy, qz = px - p_prev[i, 0], py - p_prev[i, 1], pz - p_prev[i, 2]
                d2 = qx * qx + qy * qy + qz * qz
                cos_l = abs(qx * ngx + qy * ngy + qz * ngz) / math.sqrt(d2 if d2 > 0 else 1.0)
                pdf_em = sel_pmf[em] * d2 / (npmax(cos_l, 1e-300) * em_area[em])
            w = power_heuristic1(pdf_prev[i], pdf_em)
            L[ln, 0] += b0 * r0 * w
            L[ln, 1] += b1 * r1 * w
            L[ln, 2] += b2 * r2 * w
        if not cont:
            continue
        # ----- Scattering at the hit -----
        b = prim_bsdf[pr]
        eta_i = eta[i]
        wix, wiy, wiz = -dx, -dy, -dz
        sx, sy, sz, tx, ty, tz = build_frame1(nsx, nsy, nsz)
        key = lane_key(seed, ln, depth)
        if do_nee and smooth[b]:
            c0, c1, c2, live, ox, oy, oz, lx, ly, lz, far = nee1(
                E, B, b, px, py, pz, ngx, ngy, ngz, nsx, nsy, nsz, sx, sy, sz, tx, ty, tz, wix, wiy, wiz,
                uniform1(key, 0), uniform1(key, 1), uniform1(key, 2), True, False)
            if live:
                so32[n_sh, 0], so32[n_sh, 1], so32[n_sh, 2] = ox, oy, oz
                sd32[n_sh, 0], sd32[n_sh, 1], sd32[n_sh, 2] = lx, ly, lz
                sfar[n_sh] = far
                slane[n_sh] = ln
                sc[n_sh, 0], sc[n_sh, 1], sc[n_sh, 2] = b0 * c0, b1 * c1, b2 * c2
                n_sh += 1
        ax, ay, az = to_local1(wix, wiy, wiz, sx, sy, sz, tx, ty, tz, nsx, nsy, nsz)
        (wox, woy, woz, w0, w1, w2, pdf, bs_eta, bs_delta,
         valid) = bsdf_sample(types, P, T, b, ax, ay, az, uniform1(key, 3), uniform1(key, 4), uniform1(key, 5))
        dx, dy, dz = to_world1(wox, woy, woz, sx, sy, sz, tx, ty, tz, nsx, nsy, nsz)
        e = eta_i * bs_eta
        b0, b1, b2, survive, beta_max = roulette1(b0 * w0, b1 * w1, b2 * w2, e, depth, rr_depth, key)
        keep = valid and survive and beta_max > 0
        if not math.isfinite(b0 + b1 + b2):
            n_bad += 1
            keep = False
        if not keep:
            continue
        j = n_next
        lane[j] = ln
        beta[j, 0], beta[j, 1], beta[j, 2] = b0, b1, b2
        eta[j] = e
        d[j, 0], d[j, 1], d[j, 2] = dx, dy, dz
        ox, oy, oz = spawn1(px, py, pz, ngx, ngy, ngz, dx, dy, dz)
        o32[j, 0], o32[j, 1], o32[j, 2] = ox, oy, oz
        d32[j, 0], d32[j, 1], d32[j, 2] = dx, dy, dz
        p_prev[j, 0], p_prev[j, 1], p_prev[j, 2] = px, py, pz
        pdf_prev[j] = pdf
        delta_prev[j] = bs_delta
        n_next += 1
    return n_next, n_sh, n_bad


@kernel(_nrt=False)
def k_shadow_add(L, n, occ, slane, sc):
    """Add the contributions of the shadow rays that reached their light (``occ < 0``)."""
    for j in range(n):
        if occ[j] < 0:
            ln = slane[j]
            L[ln, 0] += sc[j, 0]
            L[ln, 1] += sc[j, 1]
            L[ln, 2] += sc[j, 2]


# ---- Batched helpers behind the public functions ----------------------------------------------

@kernel(inline="always")
def camera_ray1(R, org, tan_x, tan_y, near, far, sx, sy):
    """``Camera.generate_rays`` at film position ``(sx, sy)`` in [0, 1)²: direction, origin on the
    near plane and the distance to the far plane."""
    x = -(2.0 * sx - 1.0) * tan_x
    y = -(2.0 * sy - 1.0) * tan_y
    inv_len = 1.0 / math.sqrt(x * x + y * y + 1.0)
    x, y, z = x * inv_len, y * inv_len, inv_len
    dist_near = near / inv_len
    dx = x * R[0, 0] + y * R[0, 1] + z * R[0, 2]
    dy = x * R[1, 0] + y * R[1, 1] + z * R[1, 2]
    dz = x * R[2, 0] + y * R[2, 1] + z * R[2, 2]
    return (dx, dy, dz, org[0] + dx * dist_near, org[1] + dy * dist_near, org[2] + dz * dist_near,
            far / inv_len - dist_near)


@kernel(_nrt=False)
def _camera_into(R, org, tan_x, tan_y, width, height, near, far, pix, r1, r2, o, d, tmax):
    for i in range(pix.shape[0]):
        sx = ((pix[i] % width) + r1[i]) / width
        sy = ((pix[i] // width) + r2[i]) / height
        d[i, 0], d[i, 1], d[i, 2], o[i, 0], o[i, 1], o[i, 2], tmax[i] = camera_ray1(R, org, tan_x, tan_y, near, far,
                                                                                   sx, sy)


@kernel(_nrt=False)
def _camera_paths_into(R, org, tan_x, tan_y, width, height, near, far, far_max, start, count, n_pix, seed,
                       lane, beta, eta, p_prev, pdf_prev, delta_prev, d, o32, d32, farr):
    """Work items ``start .. start + count − 1`` (item ``i`` is pixel ``i % n_pix``): jittered camera
    rays (uniforms 0 and 1 of depth 0 of lane ``i − start``, as ``_render_block`` drew them with
    :func:`lane_uniforms`) straight into ``trace_paths``' workspace, with its camera-ray path state."""
    pix = start % n_pix
    px, py = pix % width, pix // width      # stepped along, no integer division per ray
    for k in range(count):
        key = lane_key(seed, k, 0)
        sx = (px + uniform1(key, 0)) / width
        sy = (py + uniform1(key, 1)) / height
        px += 1
        if px == width:
            px = 0
            py += 1
            if py == height:
                py = 0
        dx, dy, dz, ox, oy, oz, tmax = camera_ray1(R, org, tan_x, tan_y, near, far, sx, sy)
        d[k, 0], d[k, 1], d[k, 2] = dx, dy, dz
        d32[k, 0], d32[k, 1], d32[k, 2] = dx, dy, dz
        o32[k, 0], o32[k, 1], o32[k, 2] = ox, oy, oz
        farr[k] = min(tmax, far_max)
        lane[k] = k
        beta[k, 0] = beta[k, 1] = beta[k, 2] = 1.0
        eta[k] = 1.0
        p_prev[k, 0] = p_prev[k, 1] = p_prev[k, 2] = 0.0
        pdf_prev[k] = 1.0
        delta_prev[k] = True


def k_camera_paths(camera, start, count, n_pix, seed, ws, far_max):
    """Camera rays of work items ``start ..`` into the path tracer's workspace ``ws`` (compiled,
    no temporaries): the same rays and path state as ``k_camera_rays`` + ``trace_paths``' set-up."""
    tx, ty = camera.tan_half_fov
    _camera_paths_into(np.ascontiguousarray(camera.to_world[:3, :3], np.float64), _f64(camera.origin), float(tx),
                       float(ty), int(camera.width), int(camera.height), float(camera.near_clip),
                       float(camera.far_clip), float(far_max), int(start), int(count), int(n_pix), np.uint64(seed),
                       ws.lane, ws.beta, ws.eta, ws.p_prev, ws.pdf_prev, ws.delta_prev, ws.d, ws.o32, ws.d32, ws.far)


def k_camera_rays(camera, pixel_index, r1, r2):
    """``Camera.generate_rays(pixel % W + r1, pixel // W + r2)`` compiled: ``(o, d, tmax)``."""
    n = len(pixel_index)
    o, d, tmax = np.empty((n, 3)), np.empty((n, 3)), np.empty(n)
    tx, ty = camera.tan_half_fov
    _camera_into(np.ascontiguousarray(camera.to_world[:3, :3], np.float64), _f64(camera.origin), float(tx), float(ty),
                 int(camera.width), int(camera.height), float(camera.near_clip), float(camera.far_clip),
                 np.ascontiguousarray(pixel_index, np.int64), _f64(r1), _f64(r2), o, d, tmax)
    return o, d, tmax


@kernel(_nrt=False)
def _surface_into(G, prim, u, v, p, ng, ns, shape, bsdf, emitter):
    v0, e1, e2, fn, vn, faces, smooth_n, prim_bsdf, prim_em, prim_shape = G
    nf = v0.shape[0]
    for i in range(prim.shape[0]):
        pr = prim[i]
        valid = pr >= 0
        if not valid:
            if nf == 0:
                continue
            pr = 0
        px, py, pz, ngx, ngy, ngz, nsx, nsy, nsz = surface1(v0, e1, e2, fn, vn, faces, smooth_n, pr, u[i], v[i])
        if not valid:
            nsx, nsy, nsz = ngx, ngy, ngz
        p[i, 0], p[i, 1], p[i, 2] = px, py, pz
        ng[i, 0], ng[i, 1], ng[i, 2] = ngx, ngy, ngz
        ns[i, 0], ns[i, 1], ns[i, 2] = nsx, nsy, nsz
        if valid:
            shape[i] = prim_shape[pr]
            bsdf[i] = prim_bsdf[pr]
            emitter[i] = prim_em[pr]


def k_surface(G, prim, u, v):
    """``Scene.surface_interaction`` arrays: ``(p, ng, ns, shape, bsdf, emitter)`` (misses: the
    values of triangle 0 for ``p``/normals, -1 for the ids, as the numpy version)."""
    n = len(prim)
    out = (np.zeros((n, 3)), np.zeros((n, 3)), np.zeros((n, 3)), np.full(n, -1, np.int32),
           np.full(n, -1, np.int32), np.full(n, -1, np.int32))
    _surface_into(G, _i32(prim), _f64(u), _f64(v), *out)
    return out


@kernel(_nrt=False)
def _emitter_sample_into(E, p, u_sel, u2, wi, dist, weight, pdf, delta, q, nq, idx):
    em_type, sel_pmf, sel_cdf, em_rad, em_pos, em_area, tri_off, tri_cdf, tri_area, tv0, te1, te2, tn, _env = E
    for i in range(p.shape[0]):
        r = emitter_sample1(em_type, sel_pmf, sel_cdf, em_rad, em_pos, em_area, tri_off, tri_cdf, tri_area, tv0, te1, te2, tn,
                            p[i, 0], p[i, 1], p[i, 2], u_sel[i], u2[i, 0], u2[i, 1])
        wi[i, 0], wi[i, 1], wi[i, 2], dist[i] = r[0], r[1], r[2], r[3]
        weight[i, 0], weight[i, 1], weight[i, 2], pdf[i], delta[i] = r[4], r[5], r[6], r[7], r[8]
        q[i, 0], q[i, 1], q[i, 2] = r[9], r[10], r[11]
        nq[i, 0], nq[i, 1], nq[i, 2] = r[12], r[13], r[14]
        idx[i] = r[15]


def k_emitter_sample(E, p, u_sel, u2):
    """``EmitterSet.sample`` for a batch: ``(wi, dist, weight, pdf, delta, q, nq, emitter)``
    (tests compare it with the numpy version)."""
    n = len(p)
    out = (np.zeros((n, 3)), np.zeros(n), np.zeros((n, 3)), np.zeros(n), np.zeros(n, bool), np.zeros((n, 3)),
           np.zeros((n, 3)), np.zeros(n, np.int64))
    if n and len(E[0]):
        _emitter_sample_into(E, _f64(p), _f64(u_sel), _f64(u2), *out)
    return out


@kernel(_nrt=False)
def _nee_into(E, B, p, ng, ns, bsdf_ids, wi, u_sel, u2, mis, active, L, lanes, so, sd, sf):
    smooth = B[3]
    m = 0
    for i in range(p.shape[0]):
        b = bsdf_ids[i]
        if not (active[i] and smooth[b]):
            continue
        nx, ny, nz = ns[i, 0], ns[i, 1], ns[i, 2]
        sx, sy, sz, tx, ty, tz = build_frame1(nx, ny, nz)
        c0, c1, c2, live, ox, oy, oz, lx, ly, lz, far = nee1(
            E, B, b, p[i, 0], p[i, 1], p[i, 2], ng[i, 0], ng[i, 1], ng[i, 2], nx, ny, nz, sx, sy, sz, tx, ty, tz,
            wi[i, 0], wi[i, 1], wi[i, 2], u_sel[i], u2[i, 0], u2[i, 1], mis, True)
        L[i, 0], L[i, 1], L[i, 2] = c0, c1, c2
        if live:
            lanes[m] = i
            so[m, 0], so[m, 1], so[m, 2] = ox, oy, oz
            sd[m, 0], sd[m, 1], sd[m, 2] = lx, ly, lz
            sf[m] = far
            m += 1
    return m


def k_nee_batch(E, B, p, ng, ns, bsdf_ids, wi, u_sel, u2, mis, active):
    """``shade_nee`` before visibility: contributions ``(n, 3)`` and the shadow rays of the live
    lanes ``(lanes, o32, d32, far32, count)``."""
    n = len(p)
    L, lanes = np.zeros((n, 3)), np.zeros(n, np.int64)
    so, sd, sf = np.zeros((n, 3), np.float32), np.zeros((n, 3), np.float32), np.zeros(n, np.float32)
    m = 0
    if len(E[0]):
        m = _nee_into(E, B, _f64(p), _f64(ng), _f64(ns), _i32(bsdf_ids), _f64(wi), _f64(u_sel), _f64(u2), bool(mis),
                      np.ascontiguousarray(active, bool), L, lanes, so, sd, sf)
    return L, lanes, so, sd, sf, m


@kernel(_nrt=False)
def _sample_world_into(B, bsdf_ids, ns, wi, u1, u2, wo, weight, pdf, eta, delta, valid):
    types, P, T, _smooth = B
    for i in range(bsdf_ids.shape[0]):
        nx, ny, nz = ns[i, 0], ns[i, 1], ns[i, 2]
        sx, sy, sz, tx, ty, tz = build_frame1(nx, ny, nz)
        ax, ay, az = to_local1(wi[i, 0], wi[i, 1], wi[i, 2], sx, sy, sz, tx, ty, tz, nx, ny, nz)
        r = bsdf_sample(types, P, T, bsdf_ids[i], ax, ay, az, u1[i], u2[i, 0], u2[i, 1])
        wx, wy, wz = to_world1(r[0], r[1], r[2], sx, sy, sz, tx, ty, tz, nx, ny, nz)
        wo[i, 0], wo[i, 1], wo[i, 2] = wx, wy, wz
        weight[i, 0], weight[i, 1], weight[i, 2] = r[3], r[4], r[5]
        pdf[i], eta[i], delta[i], valid[i] = r[6], r[7], r[8], r[9]


def k_sample_world(B, bsdf_ids, ns, wi, u1, u2):
    """``sample_bsdf_world``: ``(wo_world, weight, pdf, eta, delta, valid)``."""
    out = _sample_outputs(len(bsdf_ids))
    _sample_world_into(B, _i32(bsdf_ids), _f64(ns), _f64(wi), _f64(u1), _f64(u2), *out)
    return out


@kernel(_nrt=False)
def _eval_world_into(B, bsdf_ids, ns, wi, wo, f, pdf):
    types, P, T, smooth = B
    for i in range(bsdf_ids.shape[0]):
        b = bsdf_ids[i]
        if not smooth[b]:
            continue
        nx, ny, nz = ns[i, 0], ns[i, 1], ns[i, 2]
        sx, sy, sz, tx, ty, tz = build_frame1(nx, ny, nz)
        ax, ay, az = to_local1(wi[i, 0], wi[i, 1], wi[i, 2], sx, sy, sz, tx, ty, tz, nx, ny, nz)
        bx, by, bz = to_local1(wo[i, 0], wo[i, 1], wo[i, 2], sx, sy, sz, tx, ty, tz, nx, ny, nz)
        f0, f1, f2, p = bsdf_eval_pdf(types, P, T, b, ax, ay, az, bx, by, bz)
        f[i, 0], f[i, 1], f[i, 2], pdf[i] = f0, f1, f2, p


def k_eval_world(B, bsdf_ids, ns, wi, wo):
    """``eval_bsdf_world``: ``(f·|cos θo| (n, 3), pdf (n,))`` for world-space direction pairs."""
    n = len(bsdf_ids)
    f, pdf = np.zeros((n, 3)), np.zeros(n)
    _eval_world_into(B, _i32(bsdf_ids), _f64(ns), _f64(wi), _f64(wo), f, pdf)
    return f, pdf
