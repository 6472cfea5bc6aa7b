"""Generic DMIS / CMIS / SMIS estimators over a technique space, vectorised in numpy.

This module is the paper's Section 2–3 mathematics as a small library. Equation numbers refer to
West, Georgiev, Gruson, Hachisuka, *Continuous Multiple Importance Sampling*, ACM TOG 39(4) 2020.

* Discrete MIS (DMIS): one-sample (eq. 3) and multi-sample (eq. 4) estimators over a finite list of
  :class:`Technique` objects, with the balance heuristic (eq. 5), the power heuristic, or uniform
  weights.
* Continuous MIS (CMIS) over a :class:`TechniqueSpace` with joint density p(t, x) = p(t) p(x|t):
  uniform weights (CMIS_u, ``w = 1/|T|``, eq. 7) and the balance heuristic (CMIS_b, eqs. 9–10,
  ``⟨I⟩ = f(x)/p(x)``) with the marginal p(x) analytic or by Gauss–Legendre quadrature.
* Stochastic MIS (SMIS, eq. 12): draw n techniques t_j ~ p(t) (i.i.d., or stratified by rotating one
  uniform in primary-sample space), one sample x_i ~ p(x|t_i) each, and estimate
  ``Σ_i f(x_i) / Σ_j p(x_i|t_j)``; and the one-sample SMIS with "virtual" rotated techniques
  (paper §3.4): one sample, n techniques ``t_j = T((u + j/n) mod 1)``, ``⟨I⟩ = n f(x) / Σ_j p(x|t_j)``.

Robustness, by construction
---------------------------
* Pdfs and weights are float64.
* A sample whose candidate pdfs are all zero or underflow (below the smallest normal float64,
  ~2.2e-308) contributes 0 and is counted in :attr:`Estimate.n_degenerate`, as is a contribution
  that would overflow float64; nothing produces NaN or Inf.
* Sums of pdfs are taken after dividing each row by its maximum, and the power heuristic raises the
  rescaled pdfs to ``beta``, so ratios across 1e±300 neither overflow nor give ``inf/inf``; the
  helpers also accept log-pdfs (``log=True``) for ranges beyond float64.
* The technique that generated a sample is always part of its own denominator (the diagonal of the
  SMIS matrix, the selected technique's term in DMIS, ``j = 0`` in the rotated set).
"""
from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import Callable, Sequence

import numpy as np

__all__ = [
    "Estimate", "Technique", "TechniqueSpace",
    "balance_heuristic", "power_heuristic", "smis_weights", "smis_group_estimate",
    "robust_rowsum", "gauss_legendre_marginal",
    "dmis_one_sample", "dmis_multi_sample", "cmis_u", "cmis_b", "smis", "smis_one_sample",
    "smis_from_samples", "invert_cdf",
]

HEURISTICS = ("balance", "power", "uniform")


# ----------------------------------------------------------------------------------------------
# Result type
# ----------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class Estimate:
    """Independent realisations of an estimator, with its bookkeeping.

    Attributes
    ----------
    values : ndarray, shape (R,)
        R independent realisations of the estimator of ``I = ∫ f(x) dx``.
    n_degenerate : int
        Samples whose MIS denominator was zero or underflowed (all candidate pdfs < 2.2e-308), whose
        generating pdf was zero for a weight that needs it, or whose contribution overflowed
        float64; each contributed 0.
    pdf_evals : int
        Density evaluations spent in total (every p(t), p(x|t), p(x) or p_t(x) value counts one).
    """

    values: np.ndarray
    n_degenerate: int
    pdf_evals: int

    @property
    def mean(self) -> float:
        return float(np.mean(self.values))

    @property
    def variance(self) -> float:
        """Unbiased sample variance of one realisation."""
        return float(np.var(self.values, ddof=1))

    @property
    def stderr(self) -> float:
        """Standard error of :attr:`mean`."""
        return float(np.sqrt(self.variance / self.values.size))


# ----------------------------------------------------------------------------------------------
# Helpers: heuristics and robust sums
# ----------------------------------------------------------------------------------------------

def _as_f64(a) -> np.ndarray:
    return np.asarray(a, dtype=np.float64)


def robust_rowsum(pdfs, axis: int = -1):
    """``Σ_k pdfs[..., k]`` along ``axis`` computed as ``m · Σ_k (pdfs_k / m)``, ``m = max_k pdfs_k``.

    Returns ``(total, m, scaled_sum)``; ``total`` is 0 where every entry is 0 (``m = 0``).
    Negative or NaN pdfs are not allowed (they are a bug in the caller) and are treated as 0.
    """
    p = _as_f64(pdfs)
    p = np.where(p > 0, p, 0.0)                      # NaN and negatives -> 0
    m = np.max(p, axis=axis, keepdims=True)
    safe_m = np.where(m > 0, m, 1.0)
    with np.errstate(over="ignore", invalid="ignore"):
        scaled = np.sum(p / safe_m, axis=axis, keepdims=True)   # in [1, K] where m > 0
        total = np.where(m > 0, m * scaled, 0.0)
    return (np.squeeze(total, axis), np.squeeze(m, axis), np.squeeze(scaled, axis))


_TINY = np.finfo(np.float64).tiny     # below this a pdf has underflowed (subnormal): treated as 0


def _safe_quotient(num, m, scaled=1.0):
    """``num / (m · scaled)`` computed as ``(num / m) / scaled``, with the degenerate mask.

    A term is degenerate (contributes 0) where the denominator has underflowed (``m < tiny``,
    including 0 and NaN) or where the quotient overflows float64; callers count the mask.
    """
    ok = m >= _TINY
    with np.errstate(over="ignore", under="ignore", divide="ignore", invalid="ignore"):
        q = (num / np.where(ok, m, 1.0)) / np.where(ok, scaled, 1.0)
    ok = ok & np.isfinite(q)
    return np.where(ok, q, 0.0), ~ok


def _log_normalise(logp, axis):
    """``exp(logp - logsumexp(logp))`` along ``axis``; 0 where every entry is -inf."""
    lp = _as_f64(logp)
    lp = np.where(np.isnan(lp), -np.inf, lp)
    m = np.max(lp, axis=axis, keepdims=True)
    finite = np.isfinite(m)
    safe_m = np.where(finite, m, 0.0)
    e = np.exp(lp - safe_m)
    s = np.sum(e, axis=axis, keepdims=True)
    return np.where(finite & (s > 0), e / np.where(s > 0, s, 1.0), 0.0)


def balance_heuristic(pdfs, axis: int = -1, *, log: bool = False):
    """Balance-heuristic weights ``w_k = q_k / Σ_k' q_k'`` over ``axis`` (eqs. 5 and 9).

    Parameters
    ----------
    pdfs : array_like
        Candidate densities ``q_k`` of the same point, already multiplied by their technique
        probabilities / sample counts where those differ (``q_k = P_k p_k(x)`` in eq. 5,
        ``n_k p_k(x)`` in eq. 4). With ``log=True`` these are log-densities (``-inf`` for 0).
    axis : int
        The axis that enumerates the candidate techniques.

    Returns
    -------
    ndarray
        Same shape as ``pdfs``; sums to 1 along ``axis``, or is all 0 where every ``q_k`` is 0.

    Notes
    -----
    Each row is divided by its maximum before summing, so ratios up to 1e±300 are exact to
    rounding and never give ``inf/inf``.
    """
    if log:
        return _log_normalise(pdfs, axis)
    p = _as_f64(pdfs)
    p = np.where(p > 0, p, 0.0)
    m = np.max(p, axis=axis, keepdims=True)
    safe_m = np.where(m > 0, m, 1.0)
    r = p / safe_m
    s = np.sum(r, axis=axis, keepdims=True)
    return np.where(m > 0, r / np.where(s > 0, s, 1.0), 0.0)


def power_heuristic(pdfs, axis: int = -1, beta: float = 2.0, *, log: bool = False):
    """Power-heuristic weights ``w_k = q_k^β / Σ_k' q_k'^β`` over ``axis`` (Veach; eq. 5 with β).

    Parameters as :func:`balance_heuristic`; ``beta = 1`` is the balance heuristic. The rescaling by
    the row maximum comes before the power, so ``q^β`` cannot overflow (``(1e200)^2`` would).
    """
    if beta <= 0:
        raise ValueError(f"power heuristic needs beta > 0, got {beta}")
    if log:
        return _log_normalise(beta * _as_f64(pdfs), axis)
    p = _as_f64(pdfs)
    p = np.where(p > 0, p, 0.0)
    m = np.max(p, axis=axis, keepdims=True)
    safe_m = np.where(m > 0, m, 1.0)
    r = (p / safe_m) ** beta
    s = np.sum(r, axis=axis, keepdims=True)
    return np.where(m > 0, r / np.where(s > 0, s, 1.0), 0.0)


def smis_weights(pdf_matrix, *, log: bool = False):
    """SMIS balance weights of the drawn samples (eq. 12).

    Parameters
    ----------
    pdf_matrix : array_like, shape (..., n, n)
        ``pdf_matrix[..., i, j] = p(x_i | t_j)``: sample ``i`` (drawn from technique ``t_i``) under
        technique ``j``. Log-densities with ``log=True``.

    Returns
    -------
    ndarray, shape (..., n)
        ``ẇ(t_i, x_i) = p(x_i|t_i) / Σ_j p(x_i|t_j)``: the weight of sample ``i`` for the technique
        that generated it. The generating technique is the diagonal, always in its denominator. 0
        where the whole row is 0.
    """
    P = np.asarray(pdf_matrix)
    if P.ndim < 2 or P.shape[-1] != P.shape[-2]:
        raise ValueError(f"pdf_matrix must have shape (..., n, n), got {P.shape}")
    w = balance_heuristic(P, axis=-1, log=log)
    return np.diagonal(w, axis1=-2, axis2=-1).copy()


def smis_group_estimate(f_values, pdf_matrix, *, log: bool = False):
    """One SMIS estimate per group, ``Σ_i f(x_i) / Σ_j p(x_i|t_j)`` (eq. 12), robustly.

    Parameters
    ----------
    f_values : array_like, shape (..., n)
        ``f(x_i)``.
    pdf_matrix : array_like, shape (..., n, n)
        As in :func:`smis_weights` (log-densities with ``log=True``).

    Returns
    -------
    estimate : ndarray, shape (...)
    n_degenerate : int
        Samples whose whole row is zero or underflowed (< 2.2e-308), or whose term overflows
        float64; they contribute 0.
    """
    fx = _as_f64(f_values)
    P = np.asarray(pdf_matrix)
    if P.ndim < 2 or P.shape[-1] != P.shape[-2] or fx.shape != P.shape[:-1]:
        raise ValueError(f"f_values (..., n) and pdf_matrix (..., n, n) disagree: "
                         f"{fx.shape} vs {P.shape}")
    if log:
        lp = np.where(np.isnan(P), -np.inf, _as_f64(P))
        m = np.max(lp, axis=-1)
        ok = np.isfinite(m)
        safe_m = np.where(ok, m, 0.0)
        s = np.sum(np.exp(lp - safe_m[..., None]), axis=-1)
        # f / (e^m s) = (f e^-m) / s, computed as sign(f) exp(log|f| - m) / s
        with np.errstate(divide="ignore", over="ignore", invalid="ignore"):
            mag = np.exp(np.log(np.abs(fx)) - safe_m) / np.where(ok, s, 1.0)
        ok = ok & np.isfinite(mag)
        contrib = np.where(ok & (fx != 0), np.sign(fx) * np.where(ok, mag, 0.0), 0.0)
    else:
        _, m, scaled = robust_rowsum(P, axis=-1)
        contrib, bad = _safe_quotient(fx, m, scaled)
        ok = ~bad
    return np.sum(contrib, axis=-1), int(np.count_nonzero(~ok))


def _mis_contribution(fx, Q, sel, heuristic: str, beta: float):
    """``w_sel(x) f(x) / Q_sel(x)`` for rows of candidate densities ``Q`` (n_samples, T).

    ``Q[:, k] = c_k p_k(x)`` with ``c_k`` the technique probability (eq. 3) or sample count (eq. 4);
    ``sel`` is the generating technique. Returns ``(contribution, degenerate_mask)``.
    """
    rows = np.arange(Q.shape[0])
    q_sel = Q[rows, sel]
    _, m, scaled = robust_rowsum(Q, axis=1)
    if heuristic == "balance":
        # w f / q_sel = f / Σ_k q_k                                                (eq. 5)
        return _safe_quotient(fx, m, scaled)
    if heuristic == "power":
        # w f / q_sel = q_sel^(β-1) f / Σ_k q_k^β, every q rescaled by the row maximum m
        safe_m = np.where(m >= _TINY, m, 1.0)
        with np.errstate(under="ignore"):
            r = Q / safe_m[:, None]
            num = fx * r[rows, sel] ** (beta - 1.0)
            sb = np.sum(r ** beta, axis=1)
        c, bad = _safe_quotient(num, m, sb)
        bad = bad | ~(q_sel >= _TINY)
        return np.where(bad, 0.0, c), bad
    # uniform: w = 1/T
    return _safe_quotient(fx, Q.shape[1] * q_sel)


def invert_cdf(cdf_pdf, u, lo: float = 0.0, hi: float = 1.0, *, x0=None, max_iter: int = 200):
    """Solve ``cdf(x) = u`` elementwise on ``[lo, hi]``: the exact inverse-CDF warp of a density.

    Safeguarded Newton: each element keeps a bracket ``[l, h]`` with ``cdf(l) ≤ u ≤ cdf(h)``; a
    Newton step ``x − (cdf(x) − u)/pdf(x)`` that leaves the bracket (or meets ``pdf ≤ 0``) is
    replaced by bisection, so it converges for any increasing ``cdf``, quadratically near the
    root. An element stops after the step from a residual ``|cdf(x) − u|`` at rounding level
    (``≤ 2 eps``, the CDF's own float64 precision), or when its step is below 2 ulp of ``x`` or its
    bracket has collapsed. Only the unconverged elements are evaluated in each iteration.

    Parameters
    ----------
    cdf_pdf : callable
        ``cdf_pdf(x, idx) -> (cdf, pdf)`` at points ``x`` (1D) that belong to elements ``idx`` of
        ``u`` (``idx`` is ``None`` while all elements are evaluated), so per-element parameters
        can be gathered as ``param[idx]``.
    u : array_like, 1D
        Targets in ``[cdf(lo), cdf(hi)]``.
    x0 : array_like, optional
        Starting points (e.g. an interpolated table of the inverse); default the uniform warp.
        A good start only saves iterations: the bracket is always ``[lo, hi]`` at first.

    Returns
    -------
    ndarray
        ``x`` with ``cdf(x) = u`` to float64 precision, in ``[lo, hi]``.
    """
    u = _as_f64(u)
    if u.ndim != 1:
        raise ValueError(f"invert_cdf: u must be 1D, got shape {u.shape}")
    eps = np.finfo(np.float64).eps
    x = np.clip(lo + (hi - lo) * u if x0 is None else _as_f64(x0), lo, hi)
    l, h = np.full(u.shape, float(lo)), np.full(u.shape, float(hi))
    act = None                                          # None: every element is active
    for _ in range(max_iter):
        xa, ua, la, ha = (x, u, l, h) if act is None else (x[act], u[act], l[act], h[act])
        F, d = cdf_pdf(xa, act)
        r = F - ua
        la = np.where(r <= 0, xa, la)                   # shrink the bracket
        ha = np.where(r >= 0, xa, ha)
        with np.errstate(divide="ignore", invalid="ignore"):
            xn = xa - r / d
        ok = (d > 0) & (xn >= la) & (xn <= ha)          # a step onto an end: converged
        small = np.abs(r) <= 2 * eps                    # residual at rounding level
        xn = np.where(ok, xn, np.where(small, xa, 0.5 * (la + ha)))
        done = small | (np.abs(xn - xa) <= 2 * eps * np.abs(xn)) | (ha - la <= 2 * eps * np.abs(ha))
        if act is None:
            x, l, h = xn, la, ha
            act = np.flatnonzero(~done)
        else:
            x[act], l[act], h[act] = xn, la, ha
            act = act[~done]
        if act.size == 0:
            break
    return x


# ----------------------------------------------------------------------------------------------
# Discrete MIS (eqs. 3-5)
# ----------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class Technique:
    """A discrete sampling technique: ``warp(u) -> x`` (inverse CDF of its density) and ``pdf(x)``.

    Both are vectorised over 1D arrays; ``pdf`` must return 0 outside the technique's support.
    """

    warp: Callable[[np.ndarray], np.ndarray]
    pdf: Callable[[np.ndarray], np.ndarray]


def _check_heuristic(heuristic):
    if heuristic not in HEURISTICS:
        raise ValueError(f"unknown heuristic {heuristic!r}; valid: {list(HEURISTICS)}")


def _candidate_pdfs(techniques, x, scale):
    """``Q[:, k] = scale_k p_k(x)`` for every technique (float64)."""
    return np.stack([_as_f64(tq.pdf(x)) for tq in techniques], axis=1) * scale[None, :]


def dmis_one_sample(f, techniques: Sequence[Technique], n_realisations: int, n_samples: int, rng,
                    *, probs=None, heuristic: str = "balance", beta: float = 2.0) -> Estimate:
    """One-sample DMIS (eq. 3), averaged over ``n_samples`` draws per realisation.

    Each draw picks technique t with probability ``P_t`` and x ~ p_t, and estimates
    ``w_t(x) f(x) / (P_t p_t(x))``. The weights are the balance heuristic (eq. 5, optimal for this
    model), the power heuristic over ``P_t p_t`` with exponent ``beta``, or uniform ``1/T`` (valid
    only when every technique covers the support of f).

    Returns
    -------
    Estimate
        ``values`` has shape ``(n_realisations,)``; ``T`` pdf evaluations per sample.
    """
    _check_heuristic(heuristic)
    T = len(techniques)
    P = np.full(T, 1.0 / T) if probs is None else _as_f64(probs)
    if P.shape != (T,) or np.any(P < 0) or not np.isclose(P.sum(), 1.0):
        raise ValueError(f"probs must be {T} non-negative numbers summing to 1, got {probs!r}")
    S = n_realisations * n_samples
    sel = rng.choice(T, size=S, p=P)
    u = rng.random(S)
    x = np.empty(S)
    for k, tq in enumerate(techniques):           # loop over techniques, not samples
        mask = sel == k
        x[mask] = tq.warp(u[mask])
    Q = _candidate_pdfs(techniques, x, P)
    c, bad = _mis_contribution(_as_f64(f(x)), Q, sel, heuristic, beta)
    return Estimate(c.reshape(n_realisations, n_samples).mean(axis=1), int(bad.sum()), S * T)


def dmis_multi_sample(f, techniques: Sequence[Technique], n_realisations: int, counts, rng,
                      *, heuristic: str = "balance", beta: float = 2.0) -> Estimate:
    """Multi-sample DMIS (eq. 4): ``Σ_t (1/n_t) Σ_i w_t(x_ti) f(x_ti) / p_t(x_ti)``.

    ``counts[t] = n_t`` samples from technique t; the heuristics use ``n_t p_t`` (Veach's
    multi-sample balance / power heuristics).
    """
    _check_heuristic(heuristic)
    n = np.asarray(counts, dtype=np.int64)
    T = len(techniques)
    if n.shape != (T,) or np.any(n < 1):
        raise ValueError(f"counts must be {T} positive integers, got {counts!r}")
    sel = np.repeat(np.arange(T), n)                       # (n_total,)
    n_total = int(n.sum())
    x = np.empty((n_realisations, n_total))
    for k, tq in enumerate(techniques):
        cols = sel == k
        x[:, cols] = tq.warp(rng.random((n_realisations, int(n[k]))).ravel()).reshape(
            n_realisations, int(n[k]))
    xf = x.ravel()
    Q = _candidate_pdfs(techniques, xf, n.astype(np.float64))
    c, bad = _mis_contribution(_as_f64(f(xf)), Q, np.tile(sel, n_realisations), heuristic, beta)
    return Estimate(c.reshape(n_realisations, n_total).sum(axis=1), int(bad.sum()),
                    n_realisations * n_total * T)


# ----------------------------------------------------------------------------------------------
# Technique spaces
# ----------------------------------------------------------------------------------------------

class TechniqueSpace(ABC):
    """A continuous technique space 𝒯 with joint density ``p(t, x) = p(t) p(x|t)`` (eq. 7).

    A subclass implements the two warps (inverse CDFs) and two densities:

    * :meth:`warp_t` maps a primary sample ``u ∈ [0, 1)`` to ``t ~ p(t)``;
    * :meth:`warp_x` maps ``(t, u)`` to ``x ~ p(x|t)``;
    * :meth:`pdf_t` and :meth:`pdf_x_given_t` evaluate the densities, with numpy broadcasting, so
      ``pdf_x_given_t(x[..., :, None], t[..., None, :])`` is the n×n matrix SMIS needs in one call;
    * optionally :meth:`pdf_x`, the analytic marginal ``p(x) = ∫ p(t) p(x|t) dt`` (set
      ``has_analytic_marginal = True``); otherwise :func:`gauss_legendre_marginal` integrates it.

    Attributes
    ----------
    t_domain : (float, float)
        The interval of t (for quadrature).
    t_breakpoints : tuple of float
        Points inside ``t_domain`` where ``p(t) p(x|t)`` has kinks; quadrature splits there.
    t_measure : float
        ``|𝒯| = ∫_𝒯 dt``; CMIS_u uses ``w = 1/|𝒯|``.
    """

    t_domain: tuple = (0.0, 1.0)
    t_breakpoints: tuple = ()
    has_analytic_marginal: bool = False

    @property
    def t_measure(self) -> float:
        return float(self.t_domain[1] - self.t_domain[0])

    @abstractmethod
    def warp_t(self, u):
        """Primary sample ``u ∈ [0,1)`` (any shape) -> ``t ~ p(t)`` (same shape)."""

    @abstractmethod
    def warp_x(self, t, u):
        """``(t, u)`` (same shape) -> ``x ~ p(x|t)``."""

    @abstractmethod
    def pdf_t(self, t):
        """``p(t)``, broadcasting."""

    @abstractmethod
    def pdf_x_given_t(self, x, t):
        """``p(x|t)``, broadcasting ``x`` against ``t``."""

    def pdf_x(self, x):
        """Analytic marginal ``p(x)`` (eq. 9's denominator); not every space has one."""
        raise NotImplementedError(f"{type(self).__name__} has no analytic marginal p(x); "
                                  "use marginal='quadrature'")

    def sample_techniques(self, n_groups: int, n: int, rng, stratified: bool = False):
        """Draw ``n`` techniques per group, shape ``(n_groups, n)``.

        i.i.d. ``t_j ~ p(t)``, or stratified: one uniform ``u`` per group and
        ``t_j = warp_t((u + j/n) mod 1)`` (rotation in primary-sample space; each ``t_j`` is still
        marginally ``~ p(t)``). Column 0 is the unrotated technique.
        """
        if stratified:
            u = (rng.random((n_groups, 1)) + np.arange(n) / n) % 1.0
        else:
            u = rng.random((n_groups, n))
        return self.warp_t(u)

    def sample_x(self, t, rng):
        """One ``x ~ p(x|t)`` per technique, same shape as ``t``."""
        t = np.asarray(t)
        return self.warp_x(t, rng.random(t.shape))

    def smis_denominators(self, x, t):
        """``D[..., i] = Σ_j p(x_i | t_j)`` for x ``(..., m)`` and techniques t ``(..., n)``.

        Returns ``(D, m_row, scaled)`` as :func:`robust_rowsum` (``D = m_row * scaled``). The default
        builds the m×n matrix (m·n evaluations); spaces with a low-rank ``p(x|t)`` may override it
        with an O(m + n) formula that must agree with the default.
        """
        P = self.pdf_x_given_t(np.asarray(x)[..., :, None], np.asarray(t)[..., None, :])
        return robust_rowsum(P, axis=-1)


def gauss_legendre_marginal(space: TechniqueSpace, x, *, order: int = 8, panels: int = 16):
    """``p(x) = ∫_𝒯 p(t) p(x|t) dt`` by composite Gauss–Legendre quadrature (eq. 9 denominator).

    The t domain is split at ``space.t_breakpoints`` and each piece into ``panels`` equal panels of
    ``order`` nodes; exact for integrands that are polynomials of degree < 2·order between the
    breakpoints.

    Returns
    -------
    p_x : ndarray
        The marginal, same shape as ``x``.
    n_nodes : int
        Quadrature nodes per x, ``order · panels · (#pieces)``; each costs one p(t) and one p(x|t).
    """
    x = _as_f64(x)
    a, b = space.t_domain
    edges = np.unique(np.concatenate([[a, b], [c for c in space.t_breakpoints if a < c < b]]))
    edges = np.unique(np.concatenate([np.linspace(lo, hi, panels + 1)
                                      for lo, hi in zip(edges[:-1], edges[1:])]))
    g, gw = np.polynomial.legendre.leggauss(order)
    lo, hi = edges[:-1, None], edges[1:, None]
    nodes = (0.5 * (hi - lo) * g[None, :] + 0.5 * (hi + lo)).ravel()
    weights = (0.5 * (hi - lo) * gw[None, :]).ravel()
    vals = space.pdf_t(nodes) * space.pdf_x_given_t(x[..., None], nodes)
    return np.sum(vals * weights, axis=-1), nodes.size


# ----------------------------------------------------------------------------------------------
# Continuous MIS (eqs. 7-10)
# ----------------------------------------------------------------------------------------------

def _draw_joint(space, n_total, rng):
    t = space.warp_t(rng.random(n_total))
    x = space.warp_x(t, rng.random(n_total))
    return t, x


def cmis_u(f, space: TechniqueSpace, n_realisations: int, n_samples: int, rng) -> Estimate:
    """CMIS with uniform weights (CMIS_u): ``⟨I⟩ = (1/|𝒯|) f(x) / (p(t) p(x|t))`` (eq. 7).

    Unbiased only if ``p(t, x) > 0`` for every ``t`` wherever ``f(x) ≠ 0`` (condition C2, eq. 8b,
    fails otherwise). Two evaluations (p(t), p(x|t)) per sample.
    """
    S = n_realisations * n_samples
    t, x = _draw_joint(space, S, rng)
    p_joint = _as_f64(space.pdf_t(t)) * _as_f64(space.pdf_x_given_t(x, t))
    c, bad = _safe_quotient(_as_f64(f(x)), space.t_measure * p_joint)
    return Estimate(c.reshape(n_realisations, n_samples).mean(axis=1), int(bad.sum()), 2 * S)


def cmis_b(f, space: TechniqueSpace, n_realisations: int, n_samples: int, rng, *,
           marginal: str = "analytic", order: int = 8, panels: int = 16) -> Estimate:
    """CMIS with the balance heuristic (CMIS_b): ``⟨I⟩ = f(x) / p(x)`` (eqs. 9–10).

    ``marginal="analytic"`` uses ``space.pdf_x``; ``"quadrature"`` uses
    :func:`gauss_legendre_marginal` (``order``, ``panels``), costing its node count per sample.
    """
    if marginal not in ("analytic", "quadrature"):
        raise ValueError(f"unknown marginal {marginal!r}; valid: ['analytic', 'quadrature']")
    S = n_realisations * n_samples
    _, x = _draw_joint(space, S, rng)
    if marginal == "analytic":
        px, per = _as_f64(space.pdf_x(x)), 1
    else:
        px, per = gauss_legendre_marginal(space, x, order=order, panels=panels)
        per *= 2
    c, bad = _safe_quotient(_as_f64(f(x)), px)
    return Estimate(c.reshape(n_realisations, n_samples).mean(axis=1), int(bad.sum()), per * S)


# ----------------------------------------------------------------------------------------------
# Stochastic MIS (eqs. 11-12, paper §3.4)
# ----------------------------------------------------------------------------------------------

def smis_from_samples(f_values, x, t, space: TechniqueSpace):
    """SMIS group estimates ``Σ_i f(x_i) / Σ_j p(x_i|t_j)`` (eq. 12) from drawn samples.

    Parameters
    ----------
    f_values, x, t : ndarray, shape (..., n)
        ``x[..., i] ~ p(x | t[..., i])`` and ``f_values = f(x)``.

    Returns
    -------
    estimates : ndarray, shape (...)
    n_degenerate : int
        Samples whose denominator was 0 (contributed 0).
    """
    _, m, scaled = space.smis_denominators(x, t)
    contrib, bad = _safe_quotient(_as_f64(f_values), m, scaled)
    return contrib.sum(axis=-1), int(np.count_nonzero(bad))


def smis(f, space: TechniqueSpace, n_realisations: int, n: int, rng, *, groups: int = 1,
         stratified: bool = False) -> Estimate:
    """SMIS_n (eq. 12): ``groups`` groups of ``n`` techniques, one sample each, per realisation.

    Each group draws ``t_1..t_n`` (i.i.d. ``~ p(t)`` or stratified by rotation), one
    ``x_i ~ p(x|t_i)`` each, and estimates ``Σ_i f(x_i) / Σ_j p(x_i|t_j)`` — DMIS with the balance
    heuristic over the drawn techniques. Unbiased for I whenever the drawn set covers the support of
    f (App. B, eq. 33); a realisation averages its groups. n² pdf evaluations per group.
    """
    G = n_realisations * groups
    t = space.sample_techniques(G, n, rng, stratified)
    x = space.sample_x(t, rng)
    est, deg = smis_from_samples(f(x), x, t, space)
    return Estimate(est.reshape(n_realisations, groups).mean(axis=1), deg, G * n * n)


def smis_one_sample(f, space: TechniqueSpace, n_realisations: int, n: int, rng, *,
                    n_samples: int = 1) -> Estimate:
    """One-sample SMIS with ``n`` "virtual" rotated techniques (paper §3.4).

    Draw ``u``; the techniques are ``t_j = warp_t((u + j/n) mod 1)``, ``j = 0..n-1``; draw one
    ``x ~ p(x|t_0)`` and estimate ``n f(x) / Σ_j p(x|t_j)``. Given the rotated set the generating
    technique is uniformly one of its members, so this is one-sample DMIS (eq. 3) with ``P = 1/n``
    and the balance heuristic: unbiased whenever the rotated set covers the support of f.
    ``n`` pdf evaluations per sample.
    """
    S = n_realisations * n_samples
    t = space.sample_techniques(S, n, rng, stratified=True)          # (S, n), column 0 generates
    x0 = space.warp_x(t[:, :1], rng.random((S, 1)))                   # (S, 1)
    est, deg = smis_from_samples(_as_f64(f(x0)) * n, x0, t, space)
    return Estimate(est.reshape(n_realisations, n_samples).mean(axis=1), deg, S * n)
