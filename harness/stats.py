"""Statistics for parity tests: per-block z-tests of an image against a reference.

Both images are Monte Carlo means with an estimated per-pixel variance of the mean (from per-pass
estimates, :func:`harness.references.render_reference`). With a box reconstruction filter, pixels
are independent, so the mean of an ``n``-pixel block has variance ``Σ_pixels Var/n²``. For each
block b and colour channel c the two-sided z-test statistic is

    z_bc = (m_img − m_ref) / sqrt(v_img + v_ref),        p_bc = 2 Φ(−|z_bc|),

(optionally with the per-sample variance pooled over both images, ``pool_spp``), and the image
passes when every p_bc exceeds the Šidák-corrected level
``α₁ = 1 − (1 − α)^(1/T)`` over the ``T = blocks × channels`` tests. Under the null hypothesis
(same expectation) and normal block means with known variances the probability of a false alarm
for the whole image is ``1 − (1−α₁)^T = α`` for independent tests; tests on the channels of one
block are correlated, for which Šidák's inequality keeps the family rate ≤ α. With variances
estimated from P passes each block variance has about ``n·(P−1)`` degrees of freedom (448 for
8×8 blocks and 8 passes), which inflates the rate only slightly (≈10 % relative at α₁ ~ 3e-4).
Heavy-tailed pixel estimators (caustics, fireflies) break this: a low-spp image that missed its
rare paths has both a low mean and a low variance estimate, so the unpooled test raises too many
false alarms (negative z). When both images come from the same estimator (parity tests), pass
``pool_spp`` to pool the per-sample variance, dominated by the high-spp reference's estimate.

This follows Mitsuba's ``src/render/tests/test_renders.py`` (per-pixel z-test, Šidák) but works on
blocks so that an N-spp image can be tested against a 16N-spp reference without per-pixel noise
dominating.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy import special
from scipy import stats as sps

from .exr import write_exr

__all__ = ["ZTestResult", "SeedTTest", "block_ztest", "block_reduce", "seed_ttest", "sidak_level",
           "ztest_mean", "MeanZTest", "save_error_images"]


@dataclass(frozen=True)
class ZTestResult:
    """Result of :func:`block_ztest`.

    Attributes
    ----------
    passed : bool
        No test below the corrected level ``alpha_per_test``.
    p_values : ndarray (By, Bx, C)
        Two-sided p-value per block and channel.
    z : ndarray (By, Bx, C)
        z statistic per block and channel.
    n_blocks : int
        ``By · Bx``.
    n_tests : int
        ``By · Bx · C``.
    n_failed : int
        Blocks in which at least one channel fails.
    worst_block : tuple (int, int)
        ``(by, bx)`` of the smallest p-value (multiply by ``block`` for pixel coordinates).
    worst_p : float
        That p-value.
    alpha : float
        Family false-alarm rate asked for.
    alpha_per_test : float
        Šidák-corrected per-test level ``1 − (1 − alpha)^(1/n_tests)``.
    block : int
        Block edge in pixels.
    """

    passed: bool
    p_values: np.ndarray
    z: np.ndarray
    n_blocks: int
    n_tests: int
    n_failed: int
    worst_block: tuple
    worst_p: float
    alpha: float
    alpha_per_test: float
    block: int

    @property
    def failed_mask(self) -> np.ndarray:
        """(By, Bx) bool: blocks with a failing channel."""
        return (self.p_values < self.alpha_per_test).any(axis=-1)

    def summary(self) -> str:
        by, bx = self.worst_block
        return (f"block z-test {'passed' if self.passed else 'FAILED'}: {self.n_failed}/{self.n_blocks} "
                f"blocks of {self.block}x{self.block} below alpha_1={self.alpha_per_test:.3g} "
                f"(family alpha={self.alpha}); worst block (y={by * self.block}, x={bx * self.block}) "
                f"p={self.worst_p:.3g}, z={self.z[by, bx].round(2).tolist()}")


def sidak_level(alpha: float, n_tests: int) -> float:
    """Per-test level ``1 − (1 − α)^(1/T)`` giving family false-alarm rate α over T independent tests."""
    if not 0 < alpha < 1:
        raise ValueError(f"alpha must be in (0, 1), got {alpha}")
    if n_tests < 1:
        raise ValueError(f"n_tests must be >= 1, got {n_tests}")
    return float(-np.expm1(np.log1p(-alpha) / n_tests))


def _as_hwc(a, name: str) -> np.ndarray:
    a = np.asarray(a, dtype=np.float64)
    if a.ndim == 2:
        a = a[..., None]
    if a.ndim != 3:
        raise ValueError(f"{name} must have shape (H, W) or (H, W, C), got {a.shape}")
    return a


def block_reduce(a: np.ndarray, block: int) -> tuple[np.ndarray, np.ndarray]:
    """Sums of ``a`` (H, W, C) over ``block × block`` tiles (edge tiles may be smaller).

    Returns
    -------
    sums : ndarray (By, Bx, C)
    counts : ndarray (By, Bx, 1)
        Pixels per tile.
    """
    H, W = a.shape[:2]
    ry, rx = np.arange(0, H, block), np.arange(0, W, block)
    sums = np.add.reduceat(np.add.reduceat(a, ry, axis=0), rx, axis=1)
    ny = np.diff(np.append(ry, H))
    nx = np.diff(np.append(rx, W))
    counts = (ny[:, None] * nx[None, :])[..., None].astype(np.float64)
    return sums, counts


def block_ztest(img, img_var, ref, ref_var, *, block: int = 8, alpha: float = 0.01,
                rtol: float = 1e-5, pool_spp: tuple[int, int] | None = None) -> ZTestResult:
    """Two-sided per-block z-test of ``img`` against ``ref`` with a Šidák correction.

    Parameters
    ----------
    img, ref : array_like (H, W) or (H, W, C)
        The two Monte Carlo images (means).
    img_var, ref_var : array_like, same shape
        Per-pixel variances **of the means** (e.g. ``s²/P`` from P per-pass means).
    block : int, default 8
        Block edge in pixels; partial blocks at the right/bottom edges are kept.
    alpha : float, default 0.01
        Family false-alarm rate for the whole image: under the null hypothesis (equal
        expectations, normal block means, known variances) the test fails with probability α
        (≤ α for the correlated channels of a block; see the module notes for estimated variances).
    rtol : float, default 1e-5
        Floating-point floor: ``(rtol·max(|m_img|, |m_ref|))²`` is added to each block's variance,
        so that noiseless regions that differ only by float32 rounding pass (Mitsuba renders a
        constant environment of 0.3 as 0.29999962). It is negligible against Monte Carlo noise
        (block standard errors of parity tests are ~1e-3 relative).
    pool_spp : (int, int), optional
        ``(n_img, n_ref)`` samples per pixel of the two images. When given, both images are
        assumed to come from **the same estimator** (e.g. our PT against Mitsuba's ``path``), whose
        per-sample variance is pooled per pixel, ``σ² = (n_img²·img_var + n_ref²·ref_var)/(n_img + n_ref)``,
        and ``Var[m_img − m_ref]`` uses ``σ²·(1/n_img + 1/n_ref)``. This removes the correlation
        between a low-spp image's mean and its own variance estimate that makes the unpooled test
        too liberal for heavy-tailed pixels (caustics): measured on the parity scenes at 64² with
        10 seeds of Mitsuba 64 spp against Mitsuba 2048 spp, α = 0.01: unpooled 2/10 (glossy) and
        1/10 (glass_mirror) false alarms, pooled 0/10 and 0/10 with block-z std 0.99–1.0.

    Returns
    -------
    ZTestResult

    Notes
    -----
    Block mean ``m = Σ x/n``, its variance ``v = Σ Var/n²`` (independent pixels: box filter);
    ``z = (m_img − m_ref)/sqrt(v_img + v_ref + (rtol·max|m|)²)``; ``p = 2Φ(−|z|) = erfc(|z|/√2)``.
    A block with zero total variance has ``p = 1`` if the means are equal, else ``p = 0``; a
    non-finite pixel (NaN/inf) makes its block's p-value 0.
    """
    img, img_var = _as_hwc(img, "img"), _as_hwc(img_var, "img_var")
    ref, ref_var = _as_hwc(ref, "ref"), _as_hwc(ref_var, "ref_var")
    shapes = {a.shape for a in (img, img_var, ref, ref_var)}
    if len(shapes) != 1:
        raise ValueError(f"img, img_var, ref and ref_var must have the same shape, got "
                         f"{img.shape}, {img_var.shape}, {ref.shape}, {ref_var.shape}")
    block = int(block)
    if block < 1:
        raise ValueError(f"block must be >= 1, got {block}")
    for name, v in (("img_var", img_var), ("ref_var", ref_var)):
        if np.any(v < 0):
            raise ValueError(f"{name} has negative entries")
    if not 0 < alpha < 1:
        raise ValueError(f"alpha must be in (0, 1), got {alpha}")
    if rtol < 0:
        raise ValueError(f"rtol must be >= 0, got {rtol}")

    if pool_spp is not None:
        n_img, n_ref = (float(x) for x in pool_spp)
        if not (n_img > 0 and n_ref > 0):
            raise ValueError(f"pool_spp must be two positive sample counts, got {pool_spp}")
        sigma2 = (n_img**2 * img_var + n_ref**2 * ref_var) / (n_img + n_ref)  # pooled per-sample variance
        img_var, ref_var = sigma2 / n_img, sigma2 / n_ref

    bad = ~(np.isfinite(img) & np.isfinite(ref) & np.isfinite(img_var) & np.isfinite(ref_var))
    d = np.where(bad, 0.0, img - ref)
    v = np.where(bad, 0.0, img_var + ref_var)
    d_sum, n = block_reduce(d, block)
    v_sum, _ = block_reduce(v, block)
    bad_blk = block_reduce(bad.astype(np.float64), block)[0] > 0
    m_img = block_reduce(np.where(bad, 0.0, img), block)[0] / n
    m_ref = block_reduce(np.where(bad, 0.0, ref), block)[0] / n
    diff = d_sum / n                      # m_img − m_ref per block and channel
    var = v_sum / n**2                    # Var[m_img] + Var[m_ref]
    var = var + (rtol * np.maximum(np.abs(m_img), np.abs(m_ref))) ** 2  # float32 rounding floor
    with np.errstate(divide="ignore", invalid="ignore"):
        z = np.where(var > 0, diff / np.sqrt(var), np.where(diff == 0, 0.0, np.inf * np.sign(diff)))
    p = special.erfc(np.abs(z) / np.sqrt(2.0))
    p = np.where(bad_blk, 0.0, p)
    z = np.where(bad_blk, np.nan, z)

    n_tests = p.size
    a1 = sidak_level(alpha, n_tests)
    failed = (p < a1).any(axis=-1)
    flat = int(np.argmin(p.min(axis=-1)))
    worst = np.unravel_index(flat, p.shape[:2])
    return ZTestResult(passed=not bool(failed.any()), p_values=p, z=z,
                       n_blocks=int(p.shape[0] * p.shape[1]), n_tests=int(n_tests),
                       n_failed=int(failed.sum()), worst_block=(int(worst[0]), int(worst[1])),
                       worst_p=float(p[worst].min()), alpha=float(alpha), alpha_per_test=a1,
                       block=block)


@dataclass(frozen=True)
class MeanZTest:
    """Result of :func:`ztest_mean` (arrays broadcast like the inputs)."""

    z: np.ndarray
    p_value: np.ndarray
    mean: np.ndarray
    std_err: np.ndarray

    def passed(self, alpha: float) -> bool:
        """All components have ``p ≥ α`` (no correction: pass a Šidák level for several)."""
        return bool(np.all(self.p_value >= alpha))


def ztest_mean(samples_or_mean, var=None, expected=0.0, *, axis: int = 0) -> MeanZTest:
    """Two-sided z-test that a Monte Carlo mean equals ``expected``.

    Parameters
    ----------
    samples_or_mean : array_like
        Either i.i.d. samples along ``axis`` (when ``var`` is None), or already a mean.
    var : array_like, optional
        Variance **of the mean** given as ``samples_or_mean``. When None, the samples' mean
        and its variance ``s²/n`` (ddof=1) are computed along ``axis``.
    expected : array_like
        The expected value under the null hypothesis.

    Returns
    -------
    MeanZTest
        ``z = (mean − expected)/std_err`` and ``p = 2Φ(−|z|)``. Rejecting when ``p < α`` has
        false-alarm rate α (asymptotically; for n samples with estimated variance it is the
        t-distribution's rate, close to α for n ≳ 100).
    """
    x = np.asarray(samples_or_mean, dtype=np.float64)
    if var is None:
        n = x.shape[axis]
        if n < 2:
            raise ValueError(f"need at least 2 samples along axis {axis} to estimate the variance, got {n}")
        mean = x.mean(axis=axis)
        var = x.var(axis=axis, ddof=1) / n
    else:
        mean = x
        var = np.asarray(var, dtype=np.float64)
        if np.any(var < 0):
            raise ValueError("var has negative entries")
    se = np.sqrt(var)
    diff = mean - np.asarray(expected, dtype=np.float64)
    with np.errstate(divide="ignore", invalid="ignore"):
        z = np.where(se > 0, diff / se, np.where(diff == 0, 0.0, np.inf * np.sign(diff)))
    p = special.erfc(np.abs(z) / np.sqrt(2.0))
    return MeanZTest(z=z, p_value=p, mean=mean, std_err=se)


# ------------------------------------------------------------------------------------------------
# Failure artefacts
# ------------------------------------------------------------------------------------------------

# ------------------------------------------------------------------------------------------------
# t-tests across independent seeds (valid for estimators that correlate pixels)
# ------------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class SeedTTest:
    """Result of :func:`seed_ttest`.

    ``rel_bias`` (3,) relative difference of the image mean from the reference per channel, with
    its standard error ``rel_se``; ``p_mean`` the Šidák-adjusted (family) p-value of the three
    channel t-tests; ``p_block`` that of the block × channel t-tests, with the worst block
    ``worst_block`` (pixel coordinates y, x) and its ``t``."""

    rel_bias: np.ndarray
    rel_se: np.ndarray
    p_mean: float
    p_block: float
    worst_block: tuple
    worst_block_t: float
    n_seeds: int

    def summary(self) -> str:
        return (f"{self.n_seeds} seeds: image mean vs reference {np.round(100 * self.rel_bias, 2)}"
                f" % (SE {np.round(100 * self.rel_se, 2)} %), family p = {self.p_mean:.3g}; "
                f"blocks: family p = {self.p_block:.3g}, worst block (y, x) = {self.worst_block}, "
                f"t = {self.worst_block_t:.2f}")


def _family_p(p_min: float, n_tests: int) -> float:
    """Šidák-adjusted p-value of the smallest of ``n_tests`` p-values."""
    return float(-np.expm1(n_tests * np.log1p(-min(p_min, 1 - 1e-16))))


def _tstats(means: np.ndarray, ref: np.ndarray, ref_var_of_mean: np.ndarray, v_img=None, df_img=None):
    """t statistic and degrees of freedom of per-seed means (n, ...) against a reference mean with
    a known variance (its own df taken as infinite).

    ``v_img`` / ``df_img``: the variance of the seeds' grand mean and its degrees of freedom when
    known better than from the ``n`` means (pooled pixels, :func:`seed_ttest`). Without them the
    variance is the seeds' and the df is ``n − 1``: Welch–Satterthwaite's plug-in df would grow
    without bound whenever a few seeds agree by chance, while the reference term it would credit
    is, by the references' design (≥ 16× the samples), a small part of the truth."""
    n = means.shape[0]
    if v_img is None:
        v_img = means.var(axis=0, ddof=1) / n
        df_img = np.full(np.shape(v_img), n - 1.0)
    var = v_img + ref_var_of_mean
    diff = means.mean(axis=0) - ref
    floor = (1e-6 * np.maximum(np.abs(ref), np.abs(means.mean(axis=0)))) ** 2
    t = diff / np.sqrt(var + floor)
    return t, np.maximum(df_img, n - 1.0)


def _pooled_pixel_variance(images: np.ndarray, block: int | None):
    """Variance of the seeds' grand mean over each block (or the whole image: ``block`` None) from
    the per-pixel variances across seeds, and its Satterthwaite df. Valid for estimators whose
    pixels are independent: a block's variance is then the sum of its pixels'."""
    n = images.shape[0]
    pv = images.var(axis=0, ddof=1)                       # (H, W, C), n − 1 df each
    if block is None:
        npix = pv.shape[0] * pv.shape[1]
        s, s2 = pv.reshape(npix, -1).sum(axis=0), (pv ** 2).reshape(npix, -1).sum(axis=0)
        counts = float(npix)
    else:
        s, counts = block_reduce(pv, block)
        s2, _ = block_reduce(pv ** 2, block)
    v = s / counts ** 2 / n
    df = np.where(s2 > 0, (n - 1.0) * s ** 2 / np.maximum(s2, 1e-300), n - 1.0)
    return v, df


def seed_ttest(images, ref, ref_var=None, *, block: int = 8, expected_rel_bias=None,
               expected_rel_bias_se=None, independent_pixels: bool = False) -> SeedTTest:
    """t-tests of ``images`` (n_seeds, H, W, C; independent renders) against ``ref`` (H, W, C):
    per channel on the whole-image mean, and per ``block × block`` tile and channel, each with
    the variance across seeds plus the reference's variance of the mean (``ref_var``, per pixel;
    pixels of the reference are independent).

    The seeds' variance is, by default, that of the ``n`` per-seed means (no assumption on the
    correlation of pixels; ``n − 1`` df). ``independent_pixels`` (estimators whose pixels are
    independent, e.g. path tracing): the sum of the per-pixel variances across seeds instead, with
    its Satterthwaite df, so that 3 seeds give a block test of many df rather than 2.

    ``expected_rel_bias`` (C,) tests the image mean against ``m(ref) · (1 + b)`` instead, with
    ``expected_rel_bias_se`` (C,) the standard error of ``b`` added to the variance: a biased
    method's known bias (measured on long runs). ``rel_bias`` stays relative to ``ref``; the
    block test is against ``ref`` unchanged."""
    images = np.asarray(images, np.float64)
    ref = np.asarray(ref, np.float64)
    n, H, W, C = images.shape
    if n < 3:
        raise ValueError(f"seed t-test needs at least 3 independent renders, got {n}")
    rv = np.zeros_like(ref) if ref_var is None else np.asarray(ref_var, np.float64)
    npix = H * W
    m_img = images.reshape(n, npix, C).mean(axis=1)
    m_ref = ref.reshape(npix, C).mean(axis=0)
    v_ref = rv.reshape(npix, C).sum(axis=0) / npix ** 2
    v_mean, df_mean = _pooled_pixel_variance(images, None) if independent_pixels else (None, None)
    if expected_rel_bias is None:
        t, df = _tstats(m_img, m_ref, v_ref, v_mean, df_mean)
    else:
        b = np.asarray(expected_rel_bias, np.float64)
        b_se = (np.zeros(C) if expected_rel_bias_se is None
                else np.asarray(expected_rel_bias_se, np.float64))
        t, df = _tstats(m_img, m_ref * (1 + b), v_ref * (1 + b) ** 2 + (m_ref * b_se) ** 2, v_mean, df_mean)
    p = 2 * sps.t.sf(np.abs(t), df)
    se = np.sqrt((m_img.var(axis=0, ddof=1) / n if v_mean is None else v_mean) + v_ref)
    rel_bias = m_img.mean(axis=0) / np.where(m_ref != 0, m_ref, 1.0) - 1
    rel_se = se / np.where(m_ref != 0, np.abs(m_ref), 1.0)
    sums = np.stack([block_reduce(im, block)[0] for im in images])
    rsum, counts = block_reduce(ref, block)
    rvsum, _ = block_reduce(rv, block)
    v_blk, df_blk = _pooled_pixel_variance(images, block) if independent_pixels else (None, None)
    tb, dfb = _tstats(sums / counts, rsum / counts, rvsum / counts ** 2, v_blk, df_blk)
    pb = 2 * sps.t.sf(np.abs(tb), dfb)
    k = np.unravel_index(int(np.argmin(pb)), pb.shape)
    return SeedTTest(rel_bias=rel_bias, rel_se=rel_se, p_mean=_family_p(float(p.min()), C),
                     p_block=_family_p(float(pb.min()), pb.size),
                     worst_block=(int(k[0]) * block, int(k[1]) * block),
                     worst_block_t=float(tb[k]), n_seeds=n)


def _srgb8(img: np.ndarray, exposure: float = 1.0) -> np.ndarray:
    x = np.clip(np.nan_to_num(np.asarray(img, dtype=np.float64) * exposure, nan=0.0), 0, 1)
    y = np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1 / 2.4) - 0.055)
    return (y * 255 + 0.5).astype(np.uint8)


def save_error_images(directory, img, ref, *, img_var=None, ref_var=None,
                      result: ZTestResult | None = None, name: str = "") -> list[Path]:
    """Write failure artefacts of a parity test into ``directory``.

    Files (prefixed ``<name>_`` when ``name`` is given): ``img.exr``, ``ref.exr``, ``error.exr``
    (``img − ref``, float32), ``img.png`` and ``ref.png`` (sRGB, clipped), ``error.png`` (relative
    error ``(img − ref)/(ref + 1e-2)`` on a diverging colour map over ±20 %), and, when ``result``
    is given, ``pvalues.png`` (−log10 of the per-block minimum p-value, failed blocks outlined)
    and ``pvalues.exr``. When both variances are given, ``zscore.exr`` holds the per-pixel z.

    Returns
    -------
    list of Path
        The files written.
    """
    import matplotlib
    matplotlib.use("Agg", force=False)
    from matplotlib import cm, image as mimage

    d = Path(directory)
    d.mkdir(parents=True, exist_ok=True)
    pre = f"{name}_" if name else ""
    img = np.asarray(img, dtype=np.float64)
    ref = np.asarray(ref, dtype=np.float64)
    if img.shape != ref.shape:
        raise ValueError(f"img and ref must have the same shape, got {img.shape} and {ref.shape}")
    out = []

    def put(fname, writer, arr):
        p = d / f"{pre}{fname}"
        writer(p, arr)
        out.append(p)

    put("img.exr", write_exr, img)
    put("ref.exr", write_exr, ref)
    put("error.exr", write_exr, img - ref)
    put("img.png", lambda p, a: mimage.imsave(p, a), _srgb8(img))
    put("ref.png", lambda p, a: mimage.imsave(p, a), _srgb8(ref))
    rel = (img - ref) / (np.abs(ref) + 1e-2)
    rel_y = rel.mean(axis=-1) if rel.ndim == 3 else rel
    put("error.png", lambda p, a: mimage.imsave(p, a, cmap=cm.RdBu_r, vmin=-0.2, vmax=0.2), rel_y)
    if img_var is not None and ref_var is not None:
        v = np.asarray(img_var, dtype=np.float64) + np.asarray(ref_var, dtype=np.float64)
        with np.errstate(divide="ignore", invalid="ignore"):
            zpix = np.where(v > 0, (img - ref) / np.sqrt(v), 0.0)
        put("zscore.exr", write_exr, zpix)
    if result is not None:
        pmin = result.p_values.min(axis=-1)
        put("pvalues.exr", write_exr, pmin)
        score = -np.log10(np.maximum(pmin, 1e-300))
        vmax = max(float(-np.log10(result.alpha_per_test)) * 1.5, 1.0)
        rgba = cm.viridis(np.clip(score / vmax, 0, 1))
        rgba[result.failed_mask] = (1.0, 0.0, 0.0, 1.0)  # failed blocks in red
        put("pvalues.png", lambda p, a: mimage.imsave(p, a), rgba)
    return out
