"""The compiled BSDFs (transport/bsdf_kernels.py) against the numpy BSDFs (transport/bsdfs.py) on
random inputs: eval, pdf and sample (direction, weight, pdf, eta, delta, valid) for every
configuration of tests/test_bsdfs.py (each plugin, several parameters, two-sided variants), to
1e-10 relative; plus the double-precision erfinv against scipy."""
from __future__ import annotations

import zlib

import numpy as np
import pytest
from scipy.special import erfinv as scipy_erfinv

from test_bsdfs import ALL_CONFIGS, load, scalar_rgb  # noqa: E402,F401  (the fixture sets the variant)

from transport.bsdf_kernels import eval_local, pack_bsdfs, sample_local
from transport.sampling_kernels import erfinv  # noqa: E402
from transport.jit import kernel  # noqa: E402

N = 4000
RTOL = 1e-10


def directions(rng, n):
    v = rng.normal(size=(n, 3))
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    # a few exact special cases: normal incidence, grazing, the pole
    v[:4] = [[0, 0, 1], [0, 0, -1], [1, 0, 0], [0.6, 0.0, 0.8]]
    return v


def _seed(name: str) -> int:
    """A fixed seed per configuration (``hash(str)`` is salted per process)."""
    return zlib.crc32(name.encode())


def close_dirs(a, b, what, rtol=RTOL, max_bad=0):
    """Unit directions, row by row, relative to their length: a component near 0 carries the
    rounding of the whole vector (the concentric map's inlined sin/cos differ from libm's by an ulp),
    so a per-component relative test would read ~1e-16 / |component| there."""
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    assert a.shape == b.shape, what
    same_nan = np.isnan(a).any(axis=1) & np.isnan(b).any(axis=1)
    err = np.abs(a - b).max(axis=1) / np.maximum(np.linalg.norm(b, axis=1), 1e-12)
    bad = ~same_nan & ~(err <= rtol)
    assert bad.sum() <= max_bad, f"{what}: {bad.sum()} lanes differ, worst {np.nanmax(np.where(same_nan, 0, err))}"


def close(a, b, what, rtol=RTOL, max_bad=0):
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    assert a.shape == b.shape, what
    same_nan = np.isnan(a) & np.isnan(b)
    err = np.abs(a - b) / np.maximum(np.abs(b), 1e-12)
    bad = ~same_nan & ~(err <= rtol)
    assert bad.sum() <= max_bad, f"{what}: {bad.sum()} lanes differ, worst {np.nanmax(np.where(same_nan, 0, err))}"


@pytest.mark.parametrize("name", sorted(ALL_CONFIGS))
def test_eval_pdf_match_numpy(name):
    _, b = load(name)
    tab = pack_bsdfs([b])
    rng = np.random.default_rng(_seed(name))
    wi, wo = directions(rng, N), directions(rng, N)
    ids = np.zeros(N, np.int32)
    f, pdf = eval_local(*tab.args, ids, wi, wo)
    close(f, b.eval(wi, wo), f"{name} eval")
    close(pdf, b.pdf(wi, wo), f"{name} pdf")


@pytest.mark.parametrize("name", sorted(ALL_CONFIGS))
def test_sample_matches_numpy(name):
    _, b = load(name)
    tab = pack_bsdfs([b])
    rng = np.random.default_rng(1 + _seed(name))
    wi = directions(rng, N)
    u1, u2 = rng.random(N), rng.random((N, 2))
    u2[:3] = [[0.5, 0.5], [0.0, 0.0], [1e-9, 0.999999]]
    wo, weight, pdf, eta, delta, valid = sample_local(*tab.args, np.zeros(N, np.int32), wi, u1, u2)
    ref = b.sample(wi, u1, u2)
    assert np.array_equal(valid, ref.valid), name
    assert np.array_equal(delta, ref.delta), name
    # Beckmann's visible-normal sampler inverts erf() by Newton steps: our erfinv and scipy's agree
    # to ~1e-15, which the three Newton steps can amplify at grazing incidence.
    rtol = 1e-8 if "beckmann" in str(ALL_CONFIGS[name]) or "roughconductor-default" == name else RTOL
    close_dirs(wo, ref.wo, f"{name} wo", rtol)
    close(weight, ref.weight, f"{name} weight", rtol)
    close(pdf, ref.pdf, f"{name} pdf", rtol)
    close(eta, ref.eta, f"{name} eta")


def test_table_dispatch_mixed_rows():
    """Several BSDFs in one table (twosided rows point at appended rows): each lane uses its own."""
    names = ["diffuse-rgb", "twosided-pair", "rp-ggx-0.3", "dielectric-default", "plastic-nonlinear",
             "rc-beckmann-aniso", "null"]
    bs = [load(n)[1] for n in names]
    tab = pack_bsdfs(bs)
    assert tab.n_scene == len(bs) and len(tab.types) > len(bs)
    rng = np.random.default_rng(7)
    ids = rng.integers(0, len(bs), N).astype(np.int32)
    wi, wo = directions(rng, N), directions(rng, N)
    u1, u2 = rng.random(N), rng.random((N, 2))
    f, pdf = eval_local(*tab.args, ids, wi, wo)
    s = sample_local(*tab.args, ids, wi, u1, u2)
    for k, b in enumerate(bs):
        m = ids == k
        close(f[m], b.eval(wi[m], wo[m]), f"{names[k]} eval")
        close(pdf[m], b.pdf(wi[m], wo[m]), f"{names[k]} pdf")
        ref = b.sample(wi[m], u1[m], u2[m])
        close(s[1][m], ref.weight, f"{names[k]} weight", 1e-8)
        assert np.array_equal(s[5][m], ref.valid)
    assert list(tab.smooth[:len(bs)]) == [b.has_smooth for b in bs]


def test_a_wrong_parameter_is_detected():
    """The comparison can fail: a 2 % change of the reflectance is seen."""
    _, b = load("diffuse-rgb")
    tab = pack_bsdfs([b])
    tab.params[0, 0] *= 1.02
    rng = np.random.default_rng(3)
    wi, wo = directions(rng, 500), directions(rng, 500)
    f, _ = eval_local(*tab.args, np.zeros(500, np.int32), wi, wo)
    with pytest.raises(AssertionError):
        close(f, b.eval(wi, wo), "perturbed diffuse")


@kernel(cache=False)
def _erfinv_batch(y):
    out = np.empty_like(y)
    for i in range(y.size):
        out[i] = erfinv(y[i])
    return out


def test_erfinv_matches_scipy():
    rng = np.random.default_rng(0)
    y = np.concatenate([rng.uniform(-1, 1, 20000), 1 - 10 ** rng.uniform(-16, -1, 2000),
                        -1 + 10 ** rng.uniform(-16, -1, 2000), rng.uniform(-1e-6, 1e-6, 100),
                        [0.0, 1.0, -1.0, 1.5, np.nan]])
    a, b = _erfinv_batch(y), scipy_erfinv(y)
    assert np.array_equal(np.isnan(a), np.isnan(b)) and np.array_equal(np.isinf(a), np.isinf(b))
    fin = np.isfinite(b)
    close(a[fin], b[fin], "erfinv", 1e-14)
