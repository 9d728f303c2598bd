import numpy as np
import pytest

from casadi_hbm.harmonics import HarmonicLayout, basis, linear_operator, parse_harmonics, transfer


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


# -- harmonic sets ------------------------------------------------------------------------------
def test_default_layout_is_the_full_set():
    lay = HarmonicLayout(7, 256)
    assert lay.harmonics == tuple(range(8)) and lay.is_full and lay.has_mean
    assert lay == HarmonicLayout(nt=256, harmonics=range(8)) == HarmonicLayout(7, 256, range(8))
    assert hash(lay) == hash(HarmonicLayout(nt=256, harmonics=list(range(8))))
    assert lay.ncoef == 2 * 7 + 1 and lay.label == "0-7"
    np.testing.assert_array_equal(lay.cos_index, [0] + [2 * h - 1 for h in range(1, 8)])
    np.testing.assert_array_equal(lay.sin_index, [-1] + [2 * h for h in range(1, 8)])


@pytest.mark.parametrize("hs", [(1, 3, 5, 7), (0, 1, 2, 3, 9, 10, 11), (2, 6, 10), (0, 5)])
def test_set_layout_transforms(hs):
    lay = HarmonicLayout(nt=64, harmonics=hs)
    assert lay.nh == max(hs) and lay.ncoef == 2 * len(hs) - (0 in hs)
    assert [int(h) for h in np.unique(lay.harmonic_of_coef)] == list(hs)
    np.testing.assert_allclose(lay.dft @ lay.idft, np.eye(lay.ncoef), atol=1e-13)
    rng = np.random.default_rng(3)
    X = rng.standard_normal(lay.ncoef)
    th = lay.theta
    # the series term by term, in the layout's order [X0 if kept, then (c, s) per harmonic]
    x = np.zeros_like(th)
    for h in hs:
        cols = lay.columns(h)
        x += X[cols[0]] if h == 0 else X[cols[0]] * np.cos(h * th) + X[cols[1]] * np.sin(h * th)
    np.testing.assert_allclose(lay.idft @ X, x, atol=1e-12)
    # d/dtheta of the series: the derivative matrix against the analytic derivative
    dx = sum(h * (-X[lay.columns(h)[0]] * np.sin(h * th) + X[lay.columns(h)[1]] * np.cos(h * th))
             for h in hs if h > 0)
    np.testing.assert_allclose(lay.idft @ (lay.deriv @ X), dx, atol=1e-11)
    amp = lay.amplitudes(X)
    for j, h in enumerate(hs):
        assert amp[j] == pytest.approx(np.linalg.norm(X[lay.columns(h)]))
    assert lay.mean_row @ X == pytest.approx(x.mean(), abs=1e-12)


def test_set_layout_is_a_sub_layout_of_the_full_one():
    """The set's linear operator is the full one restricted to the set's coefficients."""
    rng = np.random.default_rng(4)
    n = 2
    Q = rng.standard_normal((n, n))
    K, C, M = Q @ Q.T + 3 * np.eye(n), 0.1 * (Q + Q.T), np.diag([1.0, 2.0])
    g = lambda h: 1.0 + 0.1 * h ** 2          # noqa: E731  (a harmonic term as in the cyclic model)
    full, sub = HarmonicLayout(9, 64), HarmonicLayout(nt=64, harmonics=(1, 3, 4, 9))
    keep = np.concatenate([[i * full.ncoef + c for c in np.concatenate(
        [full.columns(h) for h in sub.harmonics])] for i in range(n)])
    for Af, As in zip(linear_operator(full, K, C, M, [(K, C, g)]),
                      linear_operator(sub, K, C, M, [(K, C, g)])):
        np.testing.assert_array_equal(Af.toarray()[np.ix_(keep, keep)], As.toarray())


@pytest.mark.parametrize("kw,word", [
    (dict(nt=64, harmonics=(1, 1, 3)), "distinct"),
    (dict(nt=64, harmonics=(-1, 1)), "harmonics entry"),
    (dict(nt=64, harmonics=(0,)), "at least one harmonic >= 1"),
    (dict(nt=64, harmonics=()), "at least one harmonic >= 1"),
    (dict(nt=64, harmonics=(1, 2.5)), "integers"),
    (dict(nt=64, harmonics="1,3"), "sequence"),
    (dict(nt=64, harmonics=(1, 201)), "harmonics entry = 201"),
    (dict(nt=14, harmonics=(1, 7)), r"nt = 14 .*2\*max\(harmonics\)\+1 = 15"),
    (dict(nh=5, nt=64, harmonics=(1, 3)), "largest harmonic"),
    (dict(nt=64), "give nh"),
])
def test_bad_harmonic_set(kw, word):
    with pytest.raises(ValueError, match=word):
        HarmonicLayout(**kw)


def test_harmonic_set_order_does_not_matter():
    assert HarmonicLayout(nt=32, harmonics=(5, 1, 3)).harmonics == (1, 3, 5)


@pytest.mark.parametrize("text,expected", [
    ("0-7,25-31", tuple(range(8)) + tuple(range(25, 32))),
    ("odd:31", tuple(range(1, 32, 2))),
    ("odd:31,0", (0,) + tuple(range(1, 32, 2))),
    ("even:6", (0, 2, 4, 6)),
    ("odd:5-11", (5, 7, 9, 11)),
    ("1, 3 ,5", (1, 3, 5)),
    ("0-3,2-5", tuple(range(6))),
    ("ODD:3", (1, 3)),
    ("7", (7,)),
])
def test_parse_harmonics(text, expected):
    assert parse_harmonics(text) == expected


@pytest.mark.parametrize("text,word", [
    ("", "non-empty"), ("  ", "non-empty"), ("1,,3", "is not a harmonic"),
    ("a-3", "is not a harmonic"), ("7-3", "reversed"), ("-1", "is not a harmonic"),
    ("odd:", "is not a harmonic"), ("0", "at least one harmonic >= 1"), ("1,300", "300"),
    ("1.5", "is not a harmonic"), ("prime:7", "is not a harmonic"),
])
def test_parse_harmonics_errors(text, word):
    with pytest.raises(ValueError, match=word):
        parse_harmonics(text)
    with pytest.raises(ValueError, match="--harmonics"):       # the CLI's flag in the message
        parse_harmonics(text, "--harmonics")


def test_transfer_between_sets_by_harmonic_number():
    odd = HarmonicLayout(nt=64, harmonics=(1, 3, 5, 7))
    band = HarmonicLayout(nt=64, harmonics=(0, 1, 2, 3, 6, 7, 8))
    full = HarmonicLayout(8, 64)
    rng = np.random.default_rng(2)
    X = rng.standard_normal(3 * odd.ncoef)               # three DOFs
    Y = transfer(X, odd, full)
    for i in range(3):                                     # the same time signal
        np.testing.assert_allclose(full.idft @ Y.reshape(3, -1)[i],
                                   odd.idft @ X.reshape(3, -1)[i], atol=1e-12)
    np.testing.assert_array_equal(transfer(Y, full, odd), X)    # round trip exact
    # between two sets: the common harmonics 1, 3, 7 copied, 5 dropped, 0, 2, 6, 8 zero
    Z = transfer(X, odd, band).reshape(3, -1)
    Xr = X.reshape(3, -1)
    for h in (1, 3, 7):
        np.testing.assert_array_equal(Z[:, band.columns(h)], Xr[:, odd.columns(h)])
    for h in (0, 2, 6, 8):
        assert not Z[:, band.columns(h)].any()
    back = transfer(Z.ravel(), band, odd).reshape(3, -1)
    assert not back[:, odd.columns(5)].any()
    np.testing.assert_array_equal(back[:, odd.columns(3)], Xr[:, odd.columns(3)])
    # padding with the same set is the identity; no common harmonic gives zeros
    np.testing.assert_array_equal(transfer(X, odd, odd), X)
    even = HarmonicLayout(nt=64, harmonics=(2, 4))
    assert not transfer(X, odd, even).any() and transfer(X, odd, even).size == 3 * 4


def test_basis_of_a_set():
    np.testing.assert_array_equal(basis((1, 3), [0.3]), [[np.cos(0.3), np.sin(0.3),
                                                           np.cos(3 * 0.3), np.sin(3 * 0.3)]])
    np.testing.assert_array_equal(basis(HarmonicLayout(3, 16), [0.2]), basis(3, [0.2]))


@pytest.mark.parametrize("hs", [(0, 1, 2, 3, 4, 5, 6, 7), (1, 3, 5, 31), (0, 2, 25, 26)])
def test_basis_columns_are_cos_and_sin_of_h_theta(hs):
    """basis() fills the layout's columns from one cos and one sin of the (phase, harmonic)
    products: bit for bit the columns cos(h th), sin(h th) (1 for h = 0), for an int, a set
    and a layout alike."""
    th = np.linspace(-3.0, 40.0, 37)
    cols = []
    for h in hs:
        cols += [np.ones_like(th)] if h == 0 else [np.cos(h * th), np.sin(h * th)]
    ref = np.column_stack(cols)
    np.testing.assert_array_equal(basis(hs, th), ref)
    np.testing.assert_array_equal(basis(HarmonicLayout(nt=64, harmonics=hs), th), ref)
    if hs == tuple(range(len(hs))):
        np.testing.assert_array_equal(basis(len(hs) - 1, th), ref)
    assert basis(hs, 0.5).shape == (1, ref.shape[1])
