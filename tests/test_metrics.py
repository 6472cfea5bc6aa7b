"""Error metrics on hand-computed values (harness.metrics)."""
import numpy as np
import pytest

from harness import metrics


def img(values):
    """(1, n, 3) image from a list of RGB triples."""
    return np.array(values, dtype=np.float64)[None, :, :]


def test01_smape_luminance_hand_values():
    # grey pixels: Y = value (weights sum to 1.00008 -> use exact weights)
    w = metrics.LUMINANCE_WEIGHTS.sum()
    ref = img([[1, 1, 1], [2, 2, 2], [0, 0, 0], [0, 0, 0]])
    test = img([[3, 3, 3], [2, 2, 2], [0, 0, 0], [1, 1, 1]])
    # pixel terms: |1-3|/(1+3) = 0.5; 0; both zero -> 0; |0 - w|/(0 + w) = 1
    assert metrics.smape(ref, test) == pytest.approx((0.5 + 0 + 0 + 1) / 4, rel=1e-14)
    np.testing.assert_allclose(metrics.smape_map(ref, test), [[0.5, 0.0, 0.0, 1.0]])
    assert w == pytest.approx(1.00008)


def test02_smape_luminance_weights():
    ref = img([[1, 0, 0]])
    test = img([[0, 1, 0]])
    yr, ye = 0.21268, 0.7152
    assert metrics.smape(ref, test) == pytest.approx(abs(yr - ye) / (yr + ye), rel=1e-14)


def test03_smape_channel_hand_values():
    ref = img([[1, 2, 0], [4, 0, 1]])
    test = img([[3, 2, 0], [0, 0, -1]])
    # terms: 2/4, 0, 0 | 4/4, 0, 2/2
    assert metrics.smape(ref, test, mode="channel") == pytest.approx((0.5 + 1 + 1) / 6)
    np.testing.assert_allclose(metrics.smape_map(ref, test, mode="channel"),
                               [[0.5 / 3, 2 / 3]])


def test04_smape_chroma():
    ref = img([[1, 1, 2], [0, 0, 0]])             # chroma (1/4, 1/4); black -> (0, 0)
    test = img([[2, 2, 4], [1, 0, 0]])            # same chroma; (1, 0)
    # pixel 1: 0, 0; pixel 2: |0-1|/1 = 1, 0 -> mean over 4 terms
    assert metrics.smape_chroma(ref, test) == pytest.approx(0.25)


def test05_relmse_mape_mse():
    ref = img([[1, 0, 2]])
    test = img([[2, 1, 2]])
    assert metrics.mse(ref, test) == pytest.approx((1 + 1 + 0) / 3)
    assert metrics.relmse(ref, test) == pytest.approx((1 / 1.01 + 1 / 0.01 + 0) / 3)
    assert metrics.relmse(ref, test, eps=1.0) == pytest.approx((1 / 2 + 1 / 1) / 3)
    assert metrics.mape(ref, test) == pytest.approx((1 / 1.01 + 1 / 0.01) / 3)
    assert metrics.mape(ref, test, eps=0.5) == pytest.approx((1 / 1.5 + 1 / 0.5) / 3)


def test06_identical_images_score_zero():
    rng = np.random.default_rng(0)
    a = rng.random((4, 5, 3))
    for fn in (metrics.smape, metrics.smape_chroma, metrics.relmse, metrics.mape, metrics.mse):
        assert fn(a, a) == 0.0
    assert metrics.smape(np.zeros((2, 2, 3)), np.zeros((2, 2, 3))) == 0.0


def test07_bad_inputs_raise():
    a = np.zeros((2, 2, 3))
    with pytest.raises(ValueError, match=r"ref must have shape \(H, W, 3\), got \(2, 2\)"):
        metrics.smape(np.zeros((2, 2)), np.zeros((2, 2)))
    with pytest.raises(ValueError, match=r"img shape \(2, 3, 3\) does not match ref shape"):
        metrics.mse(a, np.zeros((2, 3, 3)))
    with pytest.raises(ValueError, match="unknown SMAPE mode 'lum'"):
        metrics.smape(a, a, mode="lum")
    b = a.copy()
    b[0, 0, 0] = np.nan
    with pytest.raises(ValueError, match="img contains 1 non-finite values"):
        metrics.smape(a, b)
    with pytest.raises(ValueError, match="relmse eps must be > 0"):
        metrics.relmse(a, a, eps=0)
