"""Image error metrics: SMAPE (the paper's), relMSE, MAPE, MSE, and a chromaticity SMAPE.

Every metric takes a reference ``ref`` and a test image ``img`` of the same shape ``(H, W, 3)``
(linear RGB, float) and returns a Python float; :func:`smape_map` returns the per-pixel image.

SMAPE follows the paper (§3.5): ``E = (1/P) Σ_i |r_i - e_i| / (|r_i| + |e_i|)`` with no
factor 2, so ``E ∈ [0, 1]``; a pixel where both values are 0 scores 0. Like the authors' figure
script (rustlight ``scripts/paper_figures.py``) it is computed on luminance
``Y = 0.21268 R + 0.7152 G + 0.0722 B`` by default, or per channel and averaged.
"""
from __future__ import annotations

import numpy as np

__all__ = ["LUMINANCE_WEIGHTS", "RELMSE_EPS", "MAPE_EPS", "luminance", "smape_map", "smape",
           "smape_chroma", "relmse", "mape", "mse"]

#: Rec. 709 / sRGB luminance weights used by the authors' SMAPE script.
LUMINANCE_WEIGHTS = np.array([0.21268, 0.7152, 0.0722])
#: Default epsilon of :func:`relmse` (added to ``ref²``).
RELMSE_EPS = 1e-2
#: Default epsilon of :func:`mape` (added to ``|ref|``).
MAPE_EPS = 1e-2

_MODES = ("luminance", "channel")


def _check_pair(ref, img):
    r = np.asarray(ref, dtype=np.float64)
    e = np.asarray(img, dtype=np.float64)
    if r.ndim != 3 or r.shape[-1] != 3:
        raise ValueError(f"ref must have shape (H, W, 3), got {r.shape}")
    if e.shape != r.shape:
        raise ValueError(f"img shape {e.shape} does not match ref shape {r.shape}")
    if r.size == 0:
        raise ValueError("images are empty")
    for name, a in (("ref", r), ("img", e)):
        bad = np.count_nonzero(~np.isfinite(a))
        if bad:
            raise ValueError(f"{name} contains {bad} non-finite values")
    return r, e


def luminance(rgb):
    """``Y = 0.21268 R + 0.7152 G + 0.0722 B`` of an ``(..., 3)`` array."""
    return np.asarray(rgb, dtype=np.float64) @ LUMINANCE_WEIGHTS


def _smape_terms(r, e):
    """``|r - e| / (|r| + |e|)`` elementwise, 0 where both are 0."""
    den = np.abs(r) + np.abs(e)
    out = np.zeros(den.shape)
    np.divide(np.abs(r - e), den, out=out, where=den > 0)
    return out


def smape_map(ref, img, mode: str = "luminance"):
    """Per-pixel SMAPE image ``(H, W)``: on luminance, or the mean over the three channels.

    Parameters
    ----------
    ref, img : array_like, shape (H, W, 3)
    mode : {"luminance", "channel"}
    """
    r, e = _check_pair(ref, img)
    if mode == "luminance":
        return _smape_terms(luminance(r), luminance(e))
    if mode == "channel":
        return _smape_terms(r, e).mean(axis=-1)
    raise ValueError(f"unknown SMAPE mode {mode!r}; valid: {list(_MODES)}")


def smape(ref, img, mode: str = "luminance") -> float:
    """Symmetric mean absolute percentage error (the paper's metric, §3.5).

    ``E = (1/P) Σ_i |r_i - e_i| / (|r_i| + |e_i|)`` over pixels ``i`` (``mode="luminance"``, on
    ``Y``) or over pixels and channels (``mode="channel"``); a term is 0 where ``r_i = e_i = 0``.
    Range [0, 1]; no factor 2.

    Notes
    -----
    The authors' script sets a pixel to 0 where ``ref == 0`` even if ``img != 0``; here such a pixel
    scores 1, as the formula gives. The two agree whenever the reference has no black pixels.
    """
    return float(np.mean(smape_map(ref, img, mode)))


def _chromaticity(rgb):
    s = rgb.sum(axis=-1, keepdims=True)
    out = np.zeros(rgb.shape[:-1] + (2,))
    np.divide(rgb[..., :2], s, out=out, where=s != 0)
    return out


def smape_chroma(ref, img) -> float:
    """SMAPE of the chromaticities ``(r, g) = (R, G) / (R + G + B)``, averaged over pixels and the
    two coordinates — colour noise independent of brightness (spectral application).

    A pixel with ``R + G + B = 0`` has chromaticity (0, 0).
    """
    r, e = _check_pair(ref, img)
    return float(np.mean(_smape_terms(_chromaticity(r), _chromaticity(e))))


def relmse(ref, img, eps: float = RELMSE_EPS) -> float:
    """Relative MSE ``mean((e - r)² / (r² + eps))`` over pixels and channels, ``eps = 1e-2``
    by default (keeps black reference pixels finite)."""
    if not eps > 0:
        raise ValueError(f"relmse eps must be > 0, got {eps}")
    r, e = _check_pair(ref, img)
    return float(np.mean((e - r) ** 2 / (r * r + eps)))


def mape(ref, img, eps: float = MAPE_EPS) -> float:
    """Mean absolute percentage error ``mean(|e - r| / (|r| + eps))`` over pixels and channels,
    ``eps = 1e-2`` by default."""
    if not eps > 0:
        raise ValueError(f"mape eps must be > 0, got {eps}")
    r, e = _check_pair(ref, img)
    return float(np.mean(np.abs(e - r) / (np.abs(r) + eps)))


def mse(ref, img) -> float:
    """Mean squared error ``mean((e - r)²)`` over pixels and channels."""
    r, e = _check_pair(ref, img)
    return float(np.mean((e - r) ** 2))
