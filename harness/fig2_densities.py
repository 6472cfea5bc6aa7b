"""Densities of the Fig. 2 study: 1D shapes, their exact samplers, and the joint spaces p(t, x).

Every joint density has the form ``p(t, x) = p(t) p(x|t)`` with ``p(t) = 1 + c_t h(t)`` and
``p(x|t) = 1 + a(t) g(x)``, where ``h`` and ``g`` are zero-mean shapes on [0, 1] with ``|g| ≤ 1``
and ``|a(t)| ≤ 1``. So the marginal is ``p(x) = 1 + A g(x)``, ``A = ∫ p(t) a(t) dt``, and the
SMIS denominator ``Σ_j p(x_i|t_j) = n + g(x_i) Σ_j a(t_j)`` costs O(n) instead of n² per group.

The sinusoids read off the paper's heat maps (``shared/paper/figures/exp2.png``)
---------------------------------------------------------------------------------
The figure draws each joint density as an image with x to the right and t *downwards* (row 0 is
t = 0, the matrix convention of ``imshow``): (c) is (b) transposed pixel for pixel, and in (d) the
linear x-dependence sits in the top rows. Inverting the ``magma`` colours gives values
proportional to the density (``v = p / max p``: the p(x|t) = 1 lines of (e) and the x = 1/2
column of (d) read 0.55 = 1/1.8 of the map's maximum). Least-squares fits of these sinusoids to
each map (rms 0.007–0.014 in colour units) give:

* (b) ``p(t) = 1``, ``p(x|t) = q_b(x) ∝ 1 + 0.83 cos(2π·(8/3)·(x − 0.162))``: 2.66 periods
  (measured 2.664) in x, maxima at x = 0.162, 0.537, 0.912, minimum just left of x = 0; the
  minimum is 0.17, 9 % of the maximum (black in the figure).
* (c) the transpose: ``p(t) = q_b(t)``, ``p(x|t) = 1`` (measured 2.72 periods, first maximum at
  t = 0.170).
* (d) ``p(t) ∝ 1 + 0.83 cos(2π·5.27·t)`` (5.27 periods, maximum at t = 0: bright top row) and
  ``p(x|t) = 1 + 0.78 (1 − t)(2x − 1)``: linear in x at t = 0 (near-zero at x = 0), uniform at
  t = 1; the fitted slope ``0.780 − 0.777 t`` is ``0.78 (1 − t)``.
* (e) ``p(t) = 1``, ``p(x|t) = 1 + 0.83 sin(4πt) sin(4πx)``: a 4×4 checkerboard (2 periods each
  way, measured 2.01 and 1.98, phases 0), bright blob at the top left; uniform marginals.

Periods, phases and orientation come straight from the colours. The amplitudes less so: the
darkest colours fall off the ``magma`` map (all four maps bottom out at the same off-map
blue-black), so the minima are only "near zero". The fits give 0.83 for (b), (c), (e) and 0.70 for
(d)'s p(t), whose fit has to leave out the darkest pixels. The variance curves settle it: in the
log–log panels the vertical gap between two curves of one row is their log variance ratio times
one scale per row. With f(x) = x, five such gaps of the top row ((b)/(c) CMIS_b, (c) CMIS_u,
(d) CMIS_u, (c)/(d) CMIS_b, (e) SMIS_1) give one consistent scale (3.19 ± 0.13 per panel height)
when every amplitude is 0.83, while 0.70 in (d) puts its CMIS_u gap 30 % below the others. So
all four use 0.83. The rest of the figure's gaps then follow without further fitting, (e)'s
SMIS_2 and SMIS_4 in both rows within 4 % (``harness.fig2.FIGURE_GAPS`` and the comparison table
of ``results/fig2/fig2.md``). What does not: (d)'s SMIS_1, 2, 4 sit further above CMIS_b in the
figure than here (with the oscillating integrand, SMIS_1/CMIS_b 1.76 against 1.27), which the
linear p(x|t) read off the colours does not reproduce.

The shapes with a non-integer number of periods are normalised exactly (``Z`` below). All
sinusoidal densities are sampled by inverting their closed-form CDFs with the safeguarded Newton
root finder :func:`estimators.mis.invert_cdf`, to float64 precision.

The triangle-wave variant
-------------------------
The earlier version of the study replaced the sinusoids by triangle waves ``tri_k`` so that all
densities are piecewise linear with closed-form inverse CDFs: (b) ``p(x|t) = 1 + 0.9 tri_3(x)``,
(c) ``p(t) = 1 + 0.9 tri_3(t)``, (d) ``p(t) = 1 + 0.9 tri_3(t)``, ``p(x|t) = 1 + t (2x − 1)``,
(e) ``p(x|t) = 1 + 0.9 tri_2(t) tri_2(x)``. It is kept as the ``triangle`` variant.
"""
from __future__ import annotations

import math

import numpy as np

from estimators.mis import TechniqueSpace, invert_cdf

__all__ = ["tri", "tri_breakpoints", "sample_tri", "sample_linear", "Shape", "TriShape",
           "LinearShape", "CosineBump", "SineShape", "AffineSpace", "SINUSOID_CASES",
           "TRIANGLE_CASES"]


# ----------------------------------------------------------------------------------------------
# Piecewise-linear shapes with closed-form inverse CDFs (the triangle-wave variant)
# ----------------------------------------------------------------------------------------------

def tri(x, k: int):
    """Triangle wave with ``k`` periods on [0, 1]: 0 at 0, +1 at ``1/(4k)``, -1 at ``3/(4k)``; mean 0."""
    return 1.0 - 4.0 * np.abs(np.mod(k * np.asarray(x, dtype=np.float64) + 0.25, 1.0) - 0.5)


def tri_breakpoints(k: int):
    """Kinks of :func:`tri` inside (0, 1)."""
    return tuple((2 * j + 1) / (4 * k) for j in range(2 * k))


def _linear_piece(z0, q0, slope, m):
    """Offset ``z0 + s`` with ``∫_0^s (q0 + slope·r) dr = m`` (stable root of the quadratic)."""
    den = q0 * q0 + 2.0 * slope * m
    np.maximum(den, 0.0, out=den)
    np.sqrt(den, out=den)
    den += q0
    s = np.zeros(den.shape)
    np.divide(2.0 * m, den, out=s, where=den > 0)   # den = 0 only where q0 = 0 and m = 0
    return z0 + s


def sample_tri(u, a, k: int):
    """Inverse CDF of ``q(y) = 1 + a·tri_k(y)`` on [0, 1] (``|a| ≤ 1``; ``a`` broadcasts with ``u``).

    Each of the k periods carries mass 1/k; within a period the density is linear on
    [0, 1/4], [1/4, 3/4], [3/4, 1] with masses ``1/4 + a/8``, ``1/2``, ``1/4 - a/8``.
    """
    u = np.asarray(u, dtype=np.float64)
    a = np.asarray(a, dtype=np.float64)
    uk = u * k
    j = np.minimum(np.floor(uk), k - 1)
    v = uk - j                                       # uniform within the period
    c1 = 0.25 + 0.125 * a                            # CDF at z = 1/4
    first = v < c1
    last = v >= c1 + 0.5                             # CDF at z = 3/4 is c1 + 1/2
    mid = ~(first | last)
    z0 = 0.25 * ~first + 0.5 * last                  # piece start: 0, 1/4, 3/4
    q0 = 1.0 + a * (mid.astype(np.float64) - last)   # density there: 1, 1 + a, 1 - a
    slope = 4.0 * a * (1.0 - 2.0 * mid)              # 4a, -4a, 4a
    m = v - c1 * ~first - 0.5 * last                 # mass into the piece
    z = _linear_piece(z0, q0, slope, m)
    return np.clip((j + z) / k, 0.0, 1.0)


def sample_linear(u, a):
    """Inverse CDF of ``q(y) = 1 + a (2y - 1)`` on [0, 1], ``|a| ≤ 1``."""
    u = np.asarray(u, dtype=np.float64)
    a = np.asarray(a, dtype=np.float64)
    return np.clip(_linear_piece(0.0, 1.0 - a, 2.0 * a, u), 0.0, 1.0)


# ----------------------------------------------------------------------------------------------
# Zero-mean shapes g on [0, 1] with |g| <= 1, and exact samplers of 1 + a g
# ----------------------------------------------------------------------------------------------

class Shape:
    """A zero-mean shape ``g`` on [0, 1] with ``|g| ≤ 1``: ``g(y)``, its integral
    ``G(y) = ∫_0^y g``, and :meth:`sample`, the inverse CDF of the density ``1 + a g`` (``|a| ≤ 1``),
    whose CDF is ``y + a G(y)``. ``breakpoints`` are its kinks (quadrature splits there)."""

    breakpoints: tuple = ()
    label: str = "g"

    def g(self, y):
        raise NotImplementedError

    def G(self, y):
        raise NotImplementedError

    _TABLE_A, _TABLE_U = 65, 2049                     # start table: a in [-1, 1] x u in [0, 1]

    def G_and_g(self, y):
        """``(G(y), g(y))`` together (subclasses share the work)."""
        return self.G(y), self.g(y)

    def _invert(self, u, a, x0=None):
        def cdf_pdf(y, i):
            ai = a if i is None or np.ndim(a) == 0 else a[i]
            G, g = self.G_and_g(y)
            G *= ai
            G += y
            g *= ai
            g += 1.0
            return G, g
        return invert_cdf(cdf_pdf, u, x0=x0)

    def _start_table(self):
        """The exact inverse on a grid of (a, u), built once; bilinear interpolation in it is the
        root finder's start (a few Newton steps from there instead of tens from ``y = u``)."""
        if getattr(self, "_table", None) is None:
            ag = np.linspace(-1.0, 1.0, self._TABLE_A)
            ug = np.linspace(0.0, 1.0, self._TABLE_U)
            A, U = np.meshgrid(ag, ug, indexing="ij")
            self._table = self._invert(U.ravel(), A.ravel()).reshape(A.shape)
        return self._table

    _FINE_U = 16385                                   # start table for one fixed a

    def _start_1d(self, a: float):
        """The exact inverse at ``_FINE_U`` values of u for one amplitude ``a`` (cached)."""
        cache = self.__dict__.setdefault("_tables_1d", {})
        if a not in cache:
            ug = np.linspace(0.0, 1.0, self._FINE_U)
            cache[a] = (ug, self._invert(ug, np.full(ug.shape, a)))
        return cache[a]

    def sample(self, u, a):
        """Inverse CDF of ``1 + a g`` by root finding on ``y + a G(y) = u`` (float64 precision)."""
        u = np.asarray(u, dtype=np.float64)
        shape = u.shape
        u = u.ravel()
        a_arr = np.asarray(a, dtype=np.float64)
        if a_arr.size == 1 or np.all(a_arr == a_arr.flat[0]):      # one density: 1D table
            a0 = float(a_arr.flat[0]) if a_arr.size else 0.0
            x0 = np.interp(u, *self._start_1d(a0))
            return self._invert(u, a0, x0).reshape(shape)
        a = np.broadcast_to(a_arr, shape).ravel()
        T = self._start_table()
        fa = (np.clip(a, -1.0, 1.0) + 1.0) * (0.5 * (self._TABLE_A - 1))
        fu = np.clip(u, 0.0, 1.0) * (self._TABLE_U - 1)
        ia = np.minimum(fa.astype(np.int64), self._TABLE_A - 2)
        iu = np.minimum(fu.astype(np.int64), self._TABLE_U - 2)
        wa, wu = fa - ia, fu - iu
        flat = T.ravel()
        k = ia * self._TABLE_U + iu
        x0 = ((1 - wa) * ((1 - wu) * flat[k] + wu * flat[k + 1])
              + wa * ((1 - wu) * flat[k + self._TABLE_U] + wu * flat[k + self._TABLE_U + 1]))
        return self._invert(u, a, x0).reshape(shape)


class TriShape(Shape):
    """``g = tri_k`` (closed-form sampler :func:`sample_tri`)."""

    def __init__(self, k: int):
        self.k = int(k)
        self.breakpoints = tri_breakpoints(self.k)
        self.label = f"tri_{self.k}"

    def g(self, y):
        return tri(y, self.k)

    def sample(self, u, a):
        return sample_tri(u, a, self.k)


class LinearShape(Shape):
    """``g = 2y − 1`` (closed-form sampler :func:`sample_linear`)."""

    label = "(2x-1)"

    def g(self, y):
        return 2.0 * np.asarray(y, dtype=np.float64) - 1.0

    def G(self, y):
        y = np.asarray(y, dtype=np.float64)
        return y * y - y

    def sample(self, u, a):
        return sample_linear(u, a)


class CosineBump(Shape):
    """``g = q − 1`` for the normalised sinusoidal density
    ``q(y) = (1 + amp cos(2πk (y − peak))) / Z`` on [0, 1] (any real ``k``; ``Z`` makes ∫q = 1).

    So ``1 + g = q`` (use ``a = 1``); ``|g| ≤ 1`` requires ``0 ≤ q ≤ 2``, checked here.
    """

    def __init__(self, k: float, peak: float, amp: float):
        if not 0.0 <= amp < 1.0:
            raise ValueError(f"CosineBump: need 0 <= amp < 1 (a positive density), got {amp}")
        self.k, self.peak, self.amp = float(k), float(peak), float(amp)
        self.omega = 2.0 * math.pi * self.k
        self.Z = 1.0 + amp * (math.sin(self.omega * (1.0 - peak)) + math.sin(self.omega * peak)) / self.omega
        if (1.0 + amp) / self.Z > 2.0:
            raise ValueError(f"CosineBump: max density {(1 + amp) / self.Z:.3f} > 2, |g| <= 1 fails")
        self.label = f"q[{self.k:g} periods]"

    def q(self, y):
        """The density ``q(y)`` (``= 1 + g(y)``)."""
        y = np.asarray(y, dtype=np.float64)
        return (1.0 + self.amp * np.cos(self.omega * (y - self.peak))) / self.Z

    def Q(self, y):
        """The CDF ``∫_0^y q``."""
        y = np.asarray(y, dtype=np.float64)
        s = np.sin(self.omega * (y - self.peak)) + math.sin(self.omega * self.peak)
        return (y + self.amp * s / self.omega) / self.Z

    def g(self, y):
        return self.q(y) - 1.0

    def G(self, y):
        return self.Q(y) - np.asarray(y, dtype=np.float64)

    def G_and_g(self, y):
        th = self.omega * np.asarray(y, dtype=np.float64)
        th -= self.omega * self.peak
        s, c = np.sin(th), np.cos(th)
        s += math.sin(self.omega * self.peak)
        s *= self.amp / (self.omega * self.Z)             # Q(y) - y/Z
        s += y * (1.0 / self.Z - 1.0)
        c *= self.amp / self.Z
        c += 1.0 / self.Z - 1.0
        return s, c


class SineShape(Shape):
    """``g = sin(2πk y)`` with an integer number of periods ``k`` (zero mean)."""

    def __init__(self, k: int):
        self.k = int(k)
        self.omega = 2.0 * math.pi * self.k
        self.label = f"sin({2 * self.k}πx)"

    def g(self, y):
        return np.sin(self.omega * np.asarray(y, dtype=np.float64))

    def G(self, y):
        return (1.0 - np.cos(self.omega * np.asarray(y, dtype=np.float64))) / self.omega

    def G_and_g(self, y):
        th = self.omega * np.asarray(y, dtype=np.float64)
        c = np.cos(th)
        np.subtract(1.0, c, out=c)
        c /= self.omega
        return c, np.sin(th)


# ----------------------------------------------------------------------------------------------
# Joint densities p(t, x) = (1 + c_t h(t)) (1 + a(t) g(x))
# ----------------------------------------------------------------------------------------------

def _inside(x):
    return (x >= 0.0) & (x <= 1.0)


def _gl_integral(fn, breakpoints, panels: int = 64, order: int = 8) -> float:
    """``∫_0^1 fn`` by composite Gauss–Legendre, split at ``breakpoints`` (exact to rounding for
    the smooth or piecewise-polynomial integrands here)."""
    e = np.unique(np.concatenate([[0.0, 1.0], np.asarray(breakpoints, dtype=np.float64)]))
    e = np.unique(np.concatenate([np.linspace(lo, hi, panels + 1) for lo, hi in zip(e[:-1], e[1:])]))
    g, w = np.polynomial.legendre.leggauss(order)
    h = np.diff(e)[:, None]
    nodes = 0.5 * h * g + 0.5 * (e[1:] + e[:-1])[:, None]
    return float(np.sum(0.5 * h * w * fn(nodes)))


class AffineSpace(TechniqueSpace):
    """``p(t) = 1 + c_t h(t)``, ``p(x|t) = 1 + a(t) g(x)`` on [0, 1]² (module docstring).

    Parameters
    ----------
    name : str
    t_shape : Shape, optional
        ``h`` (None: ``p(t) = 1``); ``c_t`` its amplitude, ``0 ≤ c_t ≤ 1``.
    a_kind : {"const", "ramp", "ramp_down", "shape"}
        ``a(t) = alpha``, ``alpha·t``, ``alpha·(1 − t)`` or ``alpha·a_shape.g(t)``; ``|alpha| ≤ 1``.
    g_shape : Shape, optional
        ``g`` (None: ``p(x|t) = 1``).
    description : str
        The formula, for tables.
    """

    has_analytic_marginal = True

    def __init__(self, name, *, t_shape=None, c_t=0.0, a_kind="const", alpha=0.0, a_shape=None,
                 g_shape=None, description=""):
        if not (0 <= c_t <= 1 and abs(alpha) <= 1):
            raise ValueError(f"space {name!r}: need 0 <= c_t <= 1 and |alpha| <= 1")
        if a_kind not in ("const", "ramp", "ramp_down", "shape") or (a_kind == "shape") != (a_shape is not None):
            raise ValueError(f"space {name!r}: a_kind in const/ramp/ramp_down/shape, "
                             "a_shape given exactly when a_kind is 'shape'")
        self.name, self.description = name, description
        self.t_shape, self.c_t = t_shape, float(c_t) if t_shape is not None else 0.0
        self.a_kind, self.alpha, self.a_shape = a_kind, float(alpha), a_shape
        self.g_shape = g_shape
        bps = set()
        for s in (t_shape, a_shape):
            if s is not None:
                bps.update(s.breakpoints)
        self.t_breakpoints = tuple(sorted(bps))
        self.x_breakpoints = tuple(g_shape.breakpoints) if g_shape is not None else ()
        self.A = _gl_integral(lambda t: self.pdf_t(t) * self.a(t), self.t_breakpoints)

    def __repr__(self):
        return f"AffineSpace({self.name!r})"

    # ----- densities -----
    def a(self, t):
        t = np.asarray(t, dtype=np.float64)
        if self.a_kind == "const":
            return np.full(t.shape, self.alpha)
        if self.a_kind == "ramp":
            return self.alpha * t
        if self.a_kind == "ramp_down":
            return self.alpha * (1.0 - t)
        return self.alpha * self.a_shape.g(t)

    def g(self, x):
        x = np.asarray(x, dtype=np.float64)
        return self.g_shape.g(x) if self.g_shape is not None else np.zeros(x.shape)

    def pdf_t(self, t):
        t = np.asarray(t, dtype=np.float64)
        p = 1.0 + self.c_t * self.t_shape.g(t) if self.t_shape is not None else np.ones(t.shape)
        return np.where(_inside(t), p, 0.0)

    def pdf_x_given_t(self, x, t):
        x = np.asarray(x, dtype=np.float64)
        return np.where(_inside(x), 1.0 + self.a(t) * self.g(x), 0.0)

    def pdf_x(self, x):
        x = np.asarray(x, dtype=np.float64)
        return np.where(_inside(x), 1.0 + self.A * self.g(x), 0.0)

    def pdf_joint(self, t, x):
        return self.pdf_t(t) * self.pdf_x_given_t(x, t)

    # ----- warps (exact inverse CDFs) -----
    def warp_t(self, u):
        u = np.asarray(u, dtype=np.float64)
        return self.t_shape.sample(u, self.c_t) if self.t_shape is not None else u.copy()

    def warp_x(self, t, u):
        u = np.asarray(u, dtype=np.float64)
        return self.g_shape.sample(u, self.a(t)) if self.g_shape is not None else u.copy()

    # ----- O(n) SMIS denominators: Σ_j (1 + a(t_j) g(x_i)) = n + g(x_i) Σ_j a(t_j) -----
    def smis_denominators(self, x, t):
        x = np.asarray(x, dtype=np.float64)
        t = np.asarray(t, dtype=np.float64)
        n = t.shape[-1]
        sa = np.sum(self.a(t), axis=-1, keepdims=True)
        D = np.where(_inside(x), np.maximum(n + self.g(x) * sa, 0.0), 0.0)
        return D, D, np.ones_like(D)

    def smis_denominators_nested(self, x, t, ns):
        """``{n: D_n}`` with ``D_n`` of shape ``(..., N/n, n)``: :meth:`smis_denominators` for
        consecutive groups of n of the last axis, for every n in ``ns`` (each dividing N), sharing
        a(t), g(x) and the group sums ``Σ_j a(t_j)`` (built by pairwise addition when n doubles)."""
        x = np.asarray(x, dtype=np.float64)
        t = np.asarray(t, dtype=np.float64)
        lead, N = t.shape[:-1], t.shape[-1]
        inside = _inside(x)
        all_inside = bool(inside.all())
        gx = self.g(x)
        a_t = self.a(t)
        out, sums, size = {}, a_t, 1                      # sums[..., k] = Σ over group k of size
        for n in sorted(ns):
            if N % n:
                raise ValueError(f"group size {n} does not divide {N}")
            if n == 2 * size:
                sums = sums[..., 0::2] + sums[..., 1::2]
            elif n != size:
                sums = a_t.reshape(lead + (N // n, n)).sum(axis=-1)
            size = n
            D = gx.reshape(lead + (N // n, n)) * sums[..., None]
            D += n
            if not all_inside:
                D[~inside.reshape(D.shape)] = 0.0
            out[n] = D                               # >= 0 up to rounding; <= 0 counts degenerate
        return out


# ----- The paper's sinusoids (module docstring) -----
BUMP_BC = CosineBump(8.0 / 3.0, 0.162, 0.83)       # (b) in x, (c) in t
BUMP_D = CosineBump(5.27, 0.0, 0.83)               # (d) in t

SINUSOID_CASES = {
    "b": AffineSpace("b", a_kind="const", alpha=1.0, g_shape=BUMP_BC,
                     description="p(t)=1, p(x|t)=q(x) ∝ 1+0.83 cos(2π(8/3)(x-0.162))"),
    "c": AffineSpace("c", t_shape=BUMP_BC, c_t=1.0,
                     description="p(t)=q(t) ∝ 1+0.83 cos(2π(8/3)(t-0.162)), p(x|t)=1"),
    "d": AffineSpace("d", t_shape=BUMP_D, c_t=1.0, a_kind="ramp_down", alpha=0.78,
                     g_shape=LinearShape(),
                     description="p(t) ∝ 1+0.83 cos(2π·5.27 t), p(x|t)=1+0.78(1-t)(2x-1)"),
    "e": AffineSpace("e", a_kind="shape", alpha=0.83, a_shape=SineShape(2), g_shape=SineShape(2),
                     description="p(t)=1, p(x|t)=1+0.83 sin(4πt) sin(4πx)"),
}

TRIANGLE_CASES = {
    "b": AffineSpace("b", a_kind="const", alpha=0.9, g_shape=TriShape(3),
                     description="p(t)=1, p(x|t)=1+0.9 tri_3(x)"),
    "c": AffineSpace("c", t_shape=TriShape(3), c_t=0.9,
                     description="p(t)=1+0.9 tri_3(t), p(x|t)=1"),
    "d": AffineSpace("d", t_shape=TriShape(3), c_t=0.9, a_kind="ramp", alpha=1.0,
                     g_shape=LinearShape(),
                     description="p(t)=1+0.9 tri_3(t), p(x|t)=1+t(2x-1)"),
    "e": AffineSpace("e", a_kind="shape", alpha=0.9, a_shape=TriShape(2), g_shape=TriShape(2),
                     description="p(t)=1, p(x|t)=1+0.9 tri_2(t) tri_2(x)"),
}
