"""The compiled eval-only entry (transport.bsdf_kernels.bsdf_eval, used by path reuse's pass 2) is
bsdf_eval_pdf's f: bit for bit on every configuration of tests/test_bsdfs.py and on a mixed table,
and against the numpy BSDFs to 1e-10 relative; a 2 % error in the reflectance fails the same check."""
from __future__ import annotations

import numpy as np
import pytest

from test_bsdfs import ALL_CONFIGS, load, scalar_rgb  # noqa: E402,F401  (the fixture sets the variant)
from test_bsdf_kernels import N, _seed, close, directions

from transport.bsdf_kernels import eval_local, eval_only_local, pack_bsdfs


@pytest.mark.parametrize("name", sorted(ALL_CONFIGS))
def test_eval_only_is_eval_pdfs_value(name):
    _, b = load(name)
    tab = pack_bsdfs([b])
    rng = np.random.default_rng(_seed(name))          # the directions of test_eval_pdf_match_numpy
    wi, wo = directions(rng, N), directions(rng, N)
    ids = np.zeros(N, np.int32)
    f = eval_only_local(*tab.args, ids, wi, wo)
    f_pdf, _ = eval_local(*tab.args, ids, wi, wo)
    assert np.array_equal(f, f_pdf, equal_nan=True), name
    close(f, b.eval(wi, wo), f"{name} eval-only")


def test_eval_only_mixed_table():
    names = ["diffuse-rgb", "twosided-pair", "rp-ggx-0.3", "mask-blend", "rd-ggx-0.3-tinted",
             "rc-beckmann-aniso", "plastic-nonlinear", "blend-twosided-rp"]
    bs = [load(n)[1] for n in names]
    tab = pack_bsdfs(bs)
    rng = np.random.default_rng(11)
    ids = rng.integers(0, len(bs), N).astype(np.int32)
    wi, wo = directions(rng, N), directions(rng, N)
    f = eval_only_local(*tab.args, ids, wi, wo)
    assert np.array_equal(f, eval_local(*tab.args, ids, wi, wo)[0], equal_nan=True)
    for k, b in enumerate(bs):
        m = ids == k
        close(f[m], b.eval(wi[m], wo[m]), f"{names[k]} eval-only")


@pytest.mark.parametrize("name, column", [("rp-ggx-0.3", 3), ("rc-ggx-0.3-etak", 6)])
def test_a_two_percent_error_is_detected(name, column):
    """The negative twin: the specular reflectance (red) of a rough plastic or a rough conductor
    off by 2 % fails the same check."""
    _, b = load(name)
    tab = pack_bsdfs([b])
    tab.params[0, column] *= 1.02
    rng = np.random.default_rng(4)
    wi, wo = directions(rng, 2000), directions(rng, 2000)
    f = eval_only_local(*tab.args, np.zeros(2000, np.int32), wi, wo)
    with pytest.raises(AssertionError):
        close(f, b.eval(wi, wo), f"perturbed {name}")
