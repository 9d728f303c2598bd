import numpy as np
import pytest

from casadi_hbm.harmonics import HarmonicLayout, basis, linear_operator, transfer


def test_dft_round_trip():
    lay = HarmonicLayout(5, 32)
    rng = np.random.default_rng(0)
    X = rng.standard_normal(lay.ncoef)
    x = lay.idft @ X
    np.testing.assert_allclose(lay.dft @ x, X, rtol=0, atol=1e-13)
    np.testing.assert_allclose(lay.dft @ lay.idft, np.eye(lay.ncoef), atol=1e-13)
    # the series evaluated directly
    th = lay.theta[7]
    direct = X[0] + sum(X[2 * h - 1] * np.cos(h * th) + X[2 * h] * np.sin(h * th) for h in range(1, 6))
    assert abs(x[7] - direct) < 1e-12


def test_dynamic_stiffness_sign_against_time_domain():
    """A(w) X must equal the harmonics of M x'' + C x' + K x evaluated in time."""
    rng = np.random.default_rng(1)
    n, nh = 3, 4
    lay = HarmonicLayout(nh, 64)
    Q = rng.standard_normal((n, n))
    K, C, M = Q @ Q.T + 3 * np.eye(n), 0.1 * (Q + Q.T), np.diag([1.0, 2.0, 0.5])
    A0, A1, A2 = linear_operator(lay, K, C, M)
    w = 3.7
    X = rng.standard_normal(n * lay.ncoef)
    AX = (A0 + w * A1 + w ** 2 * A2) @ X
    Xr = X.reshape(n, lay.ncoef)
    t = lay.theta / w
    h = lay.harmonic_of_coef
    # exact derivatives of the Fourier series in time
    x = Xr @ lay.idft.T
    xd = np.zeros_like(x)
    xdd = np.zeros_like(x)
    for k in range(1, nh + 1):
        c, s = Xr[:, 2 * k - 1:2 * k], Xr[:, 2 * k:2 * k + 1]
        xd += k * w * (-c * np.sin(k * w * t) + s * np.cos(k * w * t))
        xdd += -(k * w) ** 2 * (c * np.cos(k * w * t) + s * np.sin(k * w * t))
    ft = M @ xdd + C @ xd + K @ x
    np.testing.assert_allclose(AX, (ft @ lay.dft.T).ravel(), rtol=1e-10, atol=1e-10)
    assert h[0] == 0 and h[-1] == nh


def test_basis_shape():
    assert basis(3, [0.0, 1.0]).shape == (2, 7)


@pytest.mark.parametrize("nh,nt,word", [(0, 16, "nh"), (3, 6, "nt"), (2.5, 16, "nh"), (-1, 16, "nh")])
def test_bad_layout(nh, nt, word):
    with pytest.raises(ValueError, match=word):
        HarmonicLayout(nh, nt)


def test_transfer_keeps_the_time_signal_of_the_common_harmonics():
    lo, hi = HarmonicLayout(3, 16), HarmonicLayout(6, 32)
    rng = np.random.default_rng(1)
    X = rng.standard_normal(2 * lo.ncoef)            # two DOFs
    Y = transfer(X, lo, hi)
    # the padded coefficients give the same time signal on the richer grid
    for i in range(2):
        x_lo = basis(lo.nh, hi.theta) @ X.reshape(2, -1)[i]
        np.testing.assert_allclose(hi.idft @ Y.reshape(2, -1)[i], x_lo, atol=1e-12)
    # and back: the dropped harmonics were zero, so the round trip is exact
    np.testing.assert_array_equal(transfer(Y, hi, lo), X)
    with pytest.raises(ValueError, match="multiple"):
        transfer(X[:-1], lo, hi)
