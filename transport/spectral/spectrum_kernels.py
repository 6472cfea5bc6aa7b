"""Compiled per-block spectral work around the path loop: wavelength draws, spectra at a block's
wavelengths, and the spectral film.

Each kernel follows a numpy function of :mod:`transport.spectra`, which stays the reference
(tests/test_spectral_block_kernels.py compares them):

* :func:`k_sample_piecewise` / :func:`k_pdf_piecewise` — ``WavelengthPdf.sample`` / ``pdf``
  (optionally the stratified shift ``(u + j/C) mod 1`` of ``sample_stratified``), the same
  cell search and arithmetic, so the same wavelengths;
* :func:`k_sample_mitsuba` — ``MitsubaWavelengthPdf.sample`` (stratified as above);
* :class:`SpectrumPack` with :func:`k_eval_spectra` — constant, irregular/regular, Jakob–Hanika
  (optionally times a tabulated illuminant), blackbody and scaled spectra at ``lam (n, C)``;
  any other form is evaluated by its own ``eval``;
* :func:`k_film_srgb` — :func:`transport.spectra.film_srgb` for fewer than 32 wavelengths a path;
* :func:`path_uniforms` — the 8 uniforms of one path segment, the path kernels' counter-based
  generator (:mod:`transport.sampling_kernels`) keyed by the path's own index and the segment.
"""
from __future__ import annotations

import math

import numpy as np

from ..jit import kernel
from ..sampling_kernels import lane_key, uniform1
from ..spectra import (CIE_Y_NORMALIZATION, LAMBDA_MAX, LAMBDA_MIN, BlackbodySpectrum, ConstantSpectrum,
                       IrregularSpectrum, RGBSpectrum, ScaledSpectrum, _cmf_tables)

__all__ = ["SEGMENT_DIMS", "uniforms_into", "path_uniforms", "k_path_uniforms", "k_sample_piecewise", "k_pdf_piecewise", "k_sample_mitsuba", "SpectrumPack", "spectra_at",
           "k_eval_spectra", "k_film_srgb", "film_table"]

# spectra.py wraps the class in an lru_cache: its instances' type is the wrapped class
_MI_A, _MI_B, _MI_S = 0.8569106254698279, 1.8275019724092267, 138.88888888888889


@kernel(inline="always")
def _search_right(a, guide, lo, inv_w, v):
    """``np.searchsorted(a, v, side="right")`` (the number of entries ``<= v``) from the bucket
    guess of :func:`search_guide`, corrected by comparisons, so exactly numpy's answer."""
    M = guide.shape[0]
    b = (v - lo) * inv_w
    b = 0.0 if not b > 0.0 else (M - 1.0 if b > M - 1.0 else b)
    j = guide[int(b)]
    L = a.shape[0]
    while j < L and a[j] <= v:
        j += 1
    while j > 0 and a[j - 1] > v:
        j -= 1
    return j


def search_guide(a: np.ndarray, buckets_per_entry: int = 4):
    """A bucket table for :func:`_search_right` over the sorted ``a``: ``(guide, lo, inv_w)``,
    ``guide[b]`` the answer at bucket ``b``'s lower end (a few comparisons correct it)."""
    a = np.ascontiguousarray(a, np.float64)
    M = max(1, buckets_per_entry * a.size)
    lo, hi = float(a[0]), float(a[-1])
    inv_w = M / (hi - lo) if hi > lo else 0.0
    starts = lo + np.arange(M) / inv_w if inv_w > 0 else np.full(M, lo)
    return np.searchsorted(a, starts, side="right").astype(np.int64), lo, inv_w


@kernel(inline="always")
def _shifted(u, j, C, stratified):
    """Lane ``j``'s uniform: ``(u + j/C) mod 1`` (Mitsuba's ``sample_shifted``) or ``u`` itself."""
    if not stratified:
        return u
    s = u + j / C
    return s - 1.0 if s >= 1.0 else s


@kernel(_nrt=False)
def k_sample_piecewise(edges, cdf_nodes, guide, g_lo, g_inv, density, u, C, stratified, lam, pdf):
    """``WavelengthPdf.sample`` into ``lam, pdf`` (n, C): from ``u (n,)`` shifted per lane when
    ``stratified``, else ``u (n, C)`` lane by lane (``u`` is then read as ``u[i * C + j]`` of the
    flat array). ``guide, g_lo, g_inv``: :func:`search_guide` of ``cdf_nodes``."""
    K = density.shape[0]
    n = lam.shape[0]
    for i in range(n):
        for j in range(C):
            v = _shifted(u[i], j, C, True) if stratified else u[i * C + j]
            k = _search_right(cdf_nodes, guide, g_lo, g_inv, v) - 1
            k = 0 if k < 0 else (K - 1 if k > K - 1 else k)
            d = density[k]
            t = (v - cdf_nodes[k]) / d if d > 0 else 0.0
            x = edges[k] + t
            lo, hi = edges[k], edges[k + 1]
            x = lo if x < lo else x
            x = hi if x > hi else x
            lam[i, j] = x
            pdf[i, j] = d


@kernel(_nrt=False)
def k_pdf_piecewise(edges, guide, g_lo, g_inv, density, lam, pdf):
    """``WavelengthPdf.pdf`` of ``lam (n, C)`` into ``pdf`` (``guide``: :func:`search_guide` of
    ``edges``)."""
    K = density.shape[0]
    lo, hi = edges[0], edges[K]
    for i in range(lam.shape[0]):
        for j in range(lam.shape[1]):
            x = lam[i, j]
            k = _search_right(edges, guide, g_lo, g_inv, x) - 1
            k = 0 if k < 0 else (K - 1 if k > K - 1 else k)
            pdf[i, j] = density[k] if (x >= lo and x <= hi) else 0.0


@kernel(_nrt=False)
def k_sample_mitsuba(u, C, stratified, lam, pdf):
    """``MitsubaWavelengthPdf.sample`` into ``lam, pdf`` (n, C) (``u`` as :func:`k_sample_piecewise`).
    Inside [360, 830] nm ``cosh(0.0072 (λ − 538)) = 1 / √(1 − y²)`` with ``y = A − B·u`` (0.0072 is
    1 / 138.888…), so the pdf is ``c (1 − y²)`` without a second transcendental call, and
    ``atanh(y)`` is half the log of ``(1 + y) / (1 − y)`` (libm's ``atanh``, through ``log1p``,
    took 29 ns a value against 8 ns; both within 1e-15)."""
    for i in range(lam.shape[0]):
        for j in range(C):
            v = _shifted(u[i], j, C, True) if stratified else u[i * C + j]
            y = _MI_A - _MI_B * v
            x = 538.0 - 0.5 * math.log((1.0 + y) / (1.0 - y)) * _MI_S    # atanh(y), |y| <= 0.971
            if x >= LAMBDA_MIN and x <= LAMBDA_MAX:
                lam[i, j] = x
                pdf[i, j] = 0.003939804229326285 * (1.0 - y * y)
                continue
            x = LAMBDA_MIN if not x >= LAMBDA_MIN else LAMBDA_MAX
            ch = math.cosh(0.0072 * (x - 538.0))
            lam[i, j] = x
            pdf[i, j] = 0.003939804229326285 / (ch * ch)


# ---- Spectra at a block's wavelengths ----------------------------------------------------------

class SpectrumPack:
    """Spectra as products the kernel evaluates: ``scale · s_JH(λ) · table(λ) · B_T(λ)`` on a
    range (each factor optional). ``packed[i]`` is False where spectrum ``i`` has another form
    (its ``eval`` is then used)."""

    def __init__(self, spectra):
        spectra = list(spectra)
        n = max(len(spectra), 1)
        self.spectra = spectra
        self.packed = np.zeros(n, np.bool_)
        self.scale = np.ones(n)
        self.jh = np.zeros((n, 3))
        self.jh_on = np.zeros(n, np.bool_)
        self.tab = np.zeros((n, 4), np.int64)          # first node, node count (0: none), guide start, size
        self.tab_guide = np.zeros((n, 2))              # the guide's lower end and buckets per nm
        self.bb_t = np.zeros(n)                        # blackbody temperature (0: none)
        self.range = np.tile([-np.inf, np.inf], (n, 1))
        nodes, values, guides = [], [], []
        at = g_at = 0
        for i, sp in enumerate(spectra):
            f = _factors(sp)
            if f is None:
                continue
            self.packed[i] = True
            self.scale[i] = f["scale"]
            if "jh" in f:
                self.jh_on[i], self.jh[i] = True, f["jh"]
            if "table" in f:
                wl, v = f["table"]
                guide, lo, inv_w = search_guide(wl)
                self.tab[i] = at, wl.size, g_at, guide.size
                self.tab_guide[i] = lo, inv_w
                nodes.append(wl)
                values.append(v)
                guides.append(guide)
                at += wl.size
                g_at += guide.size
            if "bb" in f:
                self.bb_t[i] = f["bb"]
            if "range" in f:
                self.range[i] = f["range"]
        self.nodes = np.concatenate(nodes) if nodes else np.zeros(1)
        self.values = np.concatenate(values) if values else np.zeros(1)
        self.guide = np.concatenate(guides) if guides else np.zeros(1, np.int64)

    @property
    def K(self):
        return (self.scale, self.jh_on, self.jh, self.tab, self.tab_guide, self.nodes, self.values, self.guide,
                self.bb_t, self.range)


def _factors(sp):
    """The product form of one spectrum (a dict of factors), or None where it has no such form."""
    t = type(sp)
    if t is ConstantSpectrum:
        return {"scale": sp.value, "range": (LAMBDA_MIN, LAMBDA_MAX)}
    if t is ScaledSpectrum:
        f = _factors(sp.base)
        if f is not None:
            f["scale"] = sp.scale * f["scale"]
        return f
    if t is IrregularSpectrum or isinstance(sp, IrregularSpectrum) and t.eval is IrregularSpectrum.eval:
        return {"scale": 1.0, "table": (sp.wavelengths, sp.values)}
    if t is RGBSpectrum:
        f = {"scale": sp.scale, "jh": sp.coeffs}
        if sp.illuminant is not None:
            g = _factors(sp.illuminant)
            if g is None or set(g) != {"scale", "table"} or g["scale"] != 1.0:
                return None
            f["table"] = g["table"]
        return f
    if t is BlackbodySpectrum:
        return {"scale": 1.0, "bb": sp.temperature, "range": sp.range}
    return None


@kernel(inline="always")
def _lerp1(nodes, values, guide, a, m, g, M, lo, inv_w, x):
    """``np.interp(x, nodes[a:a+m], values[a:a+m], left=0, right=0)`` (numpy's arithmetic); the
    node search starts from bucket guess ``guide[g:g+M]`` (:func:`search_guide`)."""
    if not (x >= nodes[a] and x <= nodes[a + m - 1]):
        return 0.0
    b = (x - lo) * inv_w
    b = 0.0 if not b > 0.0 else (M - 1.0 if b > M - 1.0 else b)
    j = a + guide[g + int(b)]          # entries <= x, as an index into nodes
    while j < a + m and nodes[j] <= x:
        j += 1
    while j > a and nodes[j - 1] > x:
        j -= 1
    j -= 1
    if j >= a + m - 1 or nodes[j] == x:
        return values[j]
    slope = (values[j + 1] - values[j]) / (nodes[j + 1] - nodes[j])
    return slope * (x - nodes[j]) + values[j]


_BB_C0 = BlackbodySpectrum.C0
_BB_C1 = BlackbodySpectrum.C1


@kernel(_nrt=False)
def k_eval_spectra(K, rows, lam, out):
    """Spectra ``rows[r]`` of the pack at ``lam (n, C)`` into ``out[r]`` (R, n, C); rows ``< 0``
    are left alone."""
    scale, jh_on, jh, tab, tab_guide, nodes, values, guide, bb_t, rng = K
    for r in range(rows.shape[0]):
        s = rows[r]
        if s < 0:
            continue
        for i in range(lam.shape[0]):
            for c in range(lam.shape[1]):
                x = lam[i, c]
                v = 1.0
                if jh_on[s]:
                    q = (jh[s, 0] * x + jh[s, 1]) * x + jh[s, 2]
                    v = max(0.0, 0.5 + 0.5 * q / math.sqrt(1.0 + q * q))
                v = v * scale[s]
                if tab[s, 1] > 0:
                    v = v * _lerp1(nodes, values, guide, tab[s, 0], tab[s, 1], tab[s, 2], tab[s, 3],
                                   tab_guide[s, 0], tab_guide[s, 1], x)
                if bb_t[s] > 0:
                    xm = x * 1e-9
                    v = v * (1e-9 * _BB_C0 / (xm ** 5 * math.expm1(_BB_C1 / (xm * bb_t[s]))))
                if not (x >= rng[s, 0] and x <= rng[s, 1]):
                    v = 0.0
                out[r, i, c] = v


def spectra_at(pack: SpectrumPack, which, lam: np.ndarray, out: np.ndarray) -> np.ndarray:
    """Spectra ``which`` (indices into the pack) at ``lam (n, C)`` into ``out (len(which), n, C)``:
    packed ones in one kernel call, the others by their own ``eval``."""
    which = np.asarray(which, np.int64)
    rows = np.where(pack.packed[which], which, -1)
    k_eval_spectra(pack.K, rows, lam, out)
    for r in np.flatnonzero(rows < 0):
        out[r] = pack.spectra[which[r]].eval(lam)
    return out


# ---- Film ------------------------------------------------------------------------------------

def film_table() -> np.ndarray:
    """The sRGB colour-matching table (96, 3) of :func:`transport.spectra.film_srgb`, contiguous."""
    return np.ascontiguousarray(_cmf_tables()[1])


@kernel(_nrt=False)
def k_film_srgb(S, lam, table, out):
    """:func:`transport.spectra.film_srgb` of ``S, lam (n, C)`` into ``out (n, 3)`` (C < 32); a
    non-finite row of ``S`` gives 0 (the tracers drop it first). Returns the count of such rows."""
    n, C = S.shape
    scale = (94.0 / (LAMBDA_MAX - LAMBDA_MIN))
    bad = 0
    for p in range(n):
        fin = True
        for c in range(C):
            fin = fin and math.isfinite(S[p, c])
        if not fin:
            bad += 1
            out[p, 0] = out[p, 1] = out[p, 2] = 0.0
            continue
        a0 = a1 = a2 = b0 = b1 = b2 = 0.0
        for c in range(C):
            x = (lam[p, c] - LAMBDA_MIN) * scale
            s = S[p, c] if (x >= 0.0 and x <= 94.0) else 0.0
            x = 0.0 if x < 0.0 else (94.0 if x > 94.0 else x)
            i = min(int(x), 93)
            w = x - i
            sw = s * w
            s0 = s - sw
            a0 += s0 * table[i, 0]
            a1 += s0 * table[i, 1]
            a2 += s0 * table[i, 2]
            b0 += sw * table[i + 1, 0]
            b1 += sw * table[i + 1, 1]
            b2 += sw * table[i + 1, 2]
        out[p, 0] = CIE_Y_NORMALIZATION * (a0 + b0)
        out[p, 1] = CIE_Y_NORMALIZATION * (a1 + b1)
        out[p, 2] = CIE_Y_NORMALIZATION * (a2 + b2)
    return bad


# ---- A path segment's uniforms ---------------------------------------------------------------

SEGMENT_DIMS = 8   # 0-2 NEE, 3-5 BSDF or phase sampling, 6 roulette, 7 free flight


@kernel(inline="always")
def uniforms_into(u, r, seed, lane, segment, dims):
    """Uniforms ``0..dims-1`` of segment ``segment`` of path ``lane`` into row ``r`` of ``u``:
    dimension ``k`` is the path kernels' ``uniform1(lane_key(seed, lane, segment), k)``, so a
    path's numbers depend on nothing but the stream, its index and the segment."""
    key = lane_key(seed, lane, segment)
    for k in range(dims):
        u[r, k] = uniform1(key, k)


@kernel(_nrt=False)
def k_path_uniforms(seed, lane, segment, u):
    """:func:`uniforms_into` of paths ``lane (m,)`` into ``u (m, 8)``."""
    for i in range(lane.shape[0]):
        uniforms_into(u, i, seed, lane[i], segment, SEGMENT_DIMS)


def path_uniforms(seed, lane: np.ndarray, segment: int) -> np.ndarray:
    """The ``(m, 8)`` uniforms of segment ``segment`` (1 for the camera rays' segment) of paths
    ``lane`` of stream ``seed``."""
    u = np.empty((len(lane), SEGMENT_DIMS))
    k_path_uniforms(np.uint64(seed), np.ascontiguousarray(lane, np.int64), int(segment), u)
    return u
