"""The compiled per-block spectral work (transport/spectral/spectrum_kernels.py) against the numpy
functions of transport/spectra.py it replaces: wavelength draws, spectra at a block's
wavelengths, the film. Each comparison has a twin: a 2 % change of the input fails it."""
from __future__ import annotations

import numpy as np
import pytest

from transport.spectra import (BlackbodySpectrum, ConstantSpectrum, IrregularSpectrum, MitsubaWavelengthPdf,
                               RegularSpectrum, RGBSpectrum, ScaledSpectrum, Spectrum, WavelengthPdf,
                               cie_fluorescent, film_srgb, line_spectrum, _d65_spectrum)
from transport.spectral.spectrum_kernels import SpectrumPack, film_table, k_film_srgb, spectra_at
from transport.spectral.strategy import draw_inverse, draw_stratified, pdf_of


def _pdfs():
    lines = [line_spectrum(436.0, 2.0), line_spectrum(589.0, 2.0, 3.0)]
    return {"uniform": WavelengthPdf.uniform(),
            "fl11": WavelengthPdf.from_spectra([cie_fluorescent("FL11")]),
            "lines_sky": WavelengthPdf.from_spectra(lines + [_d65_spectrum()], [0.45, 0.45, 0.1]),
            "d65_rgb": WavelengthPdf.from_spectra([RGBSpectrum([1e-4, -0.1, 20.0], 3.0, _d65_spectrum())])}


@pytest.mark.parametrize("name", list(_pdfs()))
def test01_piecewise_draws_equal_numpy(name):
    """Stratified and independent draws and the pdf give numpy's wavelengths and densities exactly
    (u at 0 and just below 1, and at the CDF's own nodes, included); twin: uniforms 2 % larger
    give other wavelengths."""
    p = _pdfs()[name]
    rng = np.random.default_rng(3)
    u = np.concatenate([rng.random(20000), [0.0, np.nextafter(1.0, 0.0)], p.cdf_nodes[:-1]])
    for C in (1, 4, 7):
        a, b = draw_stratified(p, u, C), p.sample_stratified(u, C)
        assert np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1])
    ui = rng.random((5000, 4))
    a, b = draw_inverse(p, ui), p.sample(ui)
    assert np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1])
    lam = np.concatenate([rng.uniform(340.0, 850.0, 4000), p.edges]).reshape(-1, 1)
    assert np.array_equal(pdf_of(p, lam), p.pdf(lam))
    shifted = np.minimum(u * 1.02, np.nextafter(1.0, 0.0))
    assert not np.array_equal(draw_stratified(p, shifted, 4)[0], p.sample_stratified(u, 4)[0])


def test02_mitsuba_draws_equal_numpy():
    """Mitsuba's visible-spectrum warp: the kernel's wavelengths and pdf equal numpy's to 1e-13
    (libm's atanh/cosh may differ from numpy's in the last bits); twin: u 2 % larger fails."""
    p = MitsubaWavelengthPdf()
    u = np.concatenate([np.random.default_rng(5).random(20000), [0.0, np.nextafter(1.0, 0.0)]])
    a, b = draw_stratified(p, u, 4), p.sample_stratified(u, 4)
    assert np.allclose(a[0], b[0], rtol=1e-13, atol=0) and np.allclose(a[1], b[1], rtol=1e-13, atol=0)
    ui = np.random.default_rng(6).random((3000, 3))
    a, b = draw_inverse(p, ui), p.sample(ui)
    assert np.allclose(a[0], b[0], rtol=1e-13, atol=0) and np.allclose(a[1], b[1], rtol=1e-13, atol=0)
    assert not np.allclose(draw_inverse(p, ui * 0.98)[0], b[0], rtol=1e-13, atol=0)


class _Odd(Spectrum):
    """A form the pack does not know: evaluated by its own ``eval``."""

    def eval(self, lam):
        return np.sin(np.asarray(lam) * 0.01) ** 2


def _spectra():
    d65 = _d65_spectrum()
    return [ConstantSpectrum(0.7), IrregularSpectrum([400.0, 500.0, 501.0, 700.0], [0.1, 2.0, 0.5, 0.3]),
            RegularSpectrum(380.0, 780.0, np.linspace(0.2, 1.4, 81)), RGBSpectrum([2e-4, -0.2, 30.0], 0.8),
            RGBSpectrum([-1e-4, 0.1, -20.0], 5.0, d65), BlackbodySpectrum(3000.0), BlackbodySpectrum(6500.0, 400, 700),
            ScaledSpectrum(cie_fluorescent("FL11"), 2.5), ScaledSpectrum(ScaledSpectrum(ConstantSpectrum(2.0), 3.0), 0.5),
            _Odd(), ScaledSpectrum(_Odd(), 2.0)]


def test03_spectra_at_equal_eval():
    """Every spectrum form at random wavelengths (inside and outside 360–830 nm and at table nodes)
    equals its ``eval`` to 1e-14 relative; the unknown form goes through ``eval`` itself; twin: a
    table value 2 % larger fails."""
    sp = _spectra()
    pack = SpectrumPack(sp)
    assert pack.packed.tolist() == [True] * 9 + [False, False]
    rng = np.random.default_rng(7)
    lam = np.concatenate([rng.uniform(350.0, 840.0, (3000, 4)),
                          np.array([[400.0, 500.0, 501.0, 700.0], [360.0, 830.0, 380.0, 780.0]])])
    out = spectra_at(pack, np.arange(len(sp)), lam, np.empty((len(sp),) + lam.shape))
    for k, s in enumerate(sp):
        ref = s.eval(lam)
        assert np.allclose(out[k], ref, rtol=1e-14, atol=1e-300), f"{k}: {type(s).__name__}"
    out2 = spectra_at(pack, np.array([4, 9, 1]), lam, np.empty((3,) + lam.shape))
    assert np.array_equal(out2, out[[4, 9, 1]])
    bumped = IrregularSpectrum([400.0, 500.0, 501.0, 700.0], [0.1, 2.04, 0.5, 0.3])
    got = spectra_at(SpectrumPack([bumped]), [0], lam, np.empty((1,) + lam.shape))[0]
    assert not np.allclose(got, sp[1].eval(lam), rtol=1e-14, atol=1e-300)


def test04_film_equals_numpy():
    """The compiled film equals ``film_srgb`` to 1e-14 of the largest value, counts and zeroes
    non-finite rows as the tracers do; twin: one wavelength's value 2 % larger fails."""
    rng = np.random.default_rng(9)
    for C in (1, 4, 5):
        lam = rng.uniform(340.0, 850.0, (5000, C))
        S = rng.normal(size=(5000, C))
        S[7, 0], S[11, C - 1] = np.nan, np.inf
        out = np.empty((5000, 3))
        bad = k_film_srgb(S, lam, film_table(), out)
        ref_S = S.copy()
        ref_S[~np.isfinite(S).all(axis=1)] = 0.0
        ref = film_srgb(ref_S, lam)
        assert bad == 2
        assert np.allclose(out, ref, rtol=0, atol=1e-14 * np.abs(ref).max())
        S2 = ref_S.copy()
        S2[:, 0] *= 1.02
        assert not np.allclose(film_srgb(S2, lam), out, rtol=0, atol=1e-14 * np.abs(ref).max())


def test05_segment_uniforms_are_the_path_kernels_generator():
    """A path segment's 8 uniforms are the path kernels' counter-based numbers of (seed, path,
    segment), computed in numpy by tests/pt_reference.py, bit for bit, whatever the lane order;
    twin: the next segment's numbers differ."""
    from pt_reference import lane_uniforms
    from transport.spectral.spectrum_kernels import SEGMENT_DIMS, path_uniforms
    seed = np.uint64(0x1234_5678_9ABC_DEF0)
    lanes = np.random.default_rng(2).permutation(5000)[:3000]
    for segment in (1, 2, 17):
        got = path_uniforms(seed, lanes, segment)
        ref = lane_uniforms(seed, lanes, segment, np.arange(SEGMENT_DIMS))
        assert got.shape == (3000, SEGMENT_DIMS) and np.array_equal(got, ref)
        assert not np.array_equal(path_uniforms(seed, lanes, segment + 1), ref)
