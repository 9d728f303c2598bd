"""Exact Jacobians dR/dX, dR/dw, dR/dp against central finite differences."""
import numpy as np
import pytest

from casadi_hbm.solve import solve_at

W = 2 * np.pi * 550.0


def state(res, regime):
    """A point in pure stick, in stick-slip (the resonant solution) or in full slip."""
    s = res.system
    if regime == "stick":
        return res.linear_solution(W, s.p(), kx_bonded=s.params["kx"]) * 1e-3, s.p()
    if regime == "stick-slip":
        sol = solve_at(res, W, s.p(N0=800.0))
        assert sol.success
        return sol.x, s.p(N0=800.0, A0=300.0)
    return res.linear_solution(W, s.p()), s.p(N0=20.0, A0=5.0)


def fd_columns(fun, x, cols, h):
    out = []
    for k in cols:
        e = np.zeros_like(x)
        e[k] = h[k]
        out.append((fun(x + e) - fun(x - e)) / (2 * h[k]))
    return np.array(out).T


@pytest.mark.parametrize("regime", ["stick", "stick-slip", "slip"])
def test_dRdX_against_fd(cyclic_small, regime):
    res = cyclic_small
    X, p = state(res, regime)
    _, J, Jw = res.jacobian(X, W, p)
    h = 1e-7 * np.maximum(np.abs(X), 1e-3 * np.abs(X).max())
    cols = range(res.nx)
    Jfd = fd_columns(lambda x: res.residual(x, W, p), X, cols, h)
    scale = np.abs(J.toarray()).max()
    assert np.abs(J.toarray() - Jfd).max() / scale < 1e-6
    dw = 1e-4
    Jw_fd = (res.residual(X, W + dw, p) - res.residual(X, W - dw, p)) / (2 * dw)
    assert np.abs(Jw - Jw_fd).max() / np.abs(Jw).max() < 1e-6


@pytest.mark.parametrize("regime", ["stick", "stick-slip", "slip"])
def test_dRdp_against_fd(cyclic_small, regime):
    res = cyclic_small
    X, p = state(res, regime)
    Jp = res.jacobian_p(X, W, p)
    h = 1e-6 * np.maximum(np.abs(p), 1.0)
    Jfd = fd_columns(lambda q: res.residual(X, W, q), p, range(p.size), h)
    for k, name in enumerate(res.system.param_names):
        ref = max(np.abs(Jfd[:, k]).max(), 1e-30)
        assert np.abs(Jp[:, k] - Jfd[:, k]).max() <= 1e-5 * ref + 1e-12, name


def test_jacobian_is_sparse(full7):
    _, J, _ = full7.jacobian(np.zeros(full7.nx), W, full7.system.p())
    # per contact a dense (2Nh+1)^2 block on root/disk plus the banded linear part
    assert J.nnz < 0.02 * J.shape[0] ** 2


def test_one_function_serves_many_parameter_values(disk, cyclic_small):
    import casadi_hbm as ch
    base = cyclic_small
    X = solve_at(base, W, disk.system("cyclic").p()).x
    for n0, a0, e0 in ((600.0, 0.0, 5.0), (2000.0, 700.0, 2.0)):
        other = ch.HBMResidual(disk.with_(n0=n0, a0=a0, e0=e0).system("cyclic"), nh=3, nt=60)
        p = base.system.p(N0=n0, A0=a0, E0=e0)
        np.testing.assert_allclose(base.residual(X, W, p), other.residual(X, W, other.system.p()),
                                   rtol=1e-13, atol=1e-12)


@pytest.mark.parametrize("eps", [None, 1e-2])
def test_kernel_jacobian_equals_casadi_ad(disk, eps):
    """The tangent kernel (default) and CasADi's AD of the unrolled law give the same R, J."""
    import casadi_hbm as ch
    s = disk.system("full")
    fast = ch.HBMResidual(s, nh=3, nt=60, eps=eps)
    ref = ch.HBMResidual(s, nh=3, nt=60, eps=eps, jacobian="ad")
    X = np.random.default_rng(2).standard_normal(fast.nx) * 2e-5
    p = s.p(A0=400.0)
    R1, J1, w1 = fast.jacobian(X, W, p)
    R2, J2, w2 = ref.jacobian(X, W, p)
    np.testing.assert_allclose(R1, R2, rtol=0, atol=1e-12 * np.abs(R2).max())
    assert abs(J1 - J2).max() <= 1e-12 * abs(J2).max()
    np.testing.assert_allclose(w1, w2, rtol=1e-12, atol=0)
    np.testing.assert_allclose(fast.residual(X, W, p), R1, rtol=0, atol=1e-12 * np.abs(R1).max())
