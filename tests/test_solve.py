"""Newton's method (solve.py): statuses, counters and the converged() test."""
import numpy as np

from casadi_hbm.solve import newton


def test_newton_statuses_and_counters():
    """solve.newton on x^2 = 2: converged (with its counters), out of iterations, singular;
    with a stricter converged() test it goes on to the roundoff floor."""
    fj = lambda x: (x ** 2 - 2.0, np.array([[2 * x[0]]]))  # noqa: E731
    out = newton(fj, [1.0], tol=1e-12)
    assert out.success and out.status == "converged" and abs(out.x[0] - np.sqrt(2)) < 1e-12
    assert out.nfact == out.iterations and out.nfev >= out.iterations + 1
    assert out.jac[0, 0] == 2 * out.x[0]
    few = newton(fj, [1.0], tol=1e-12, max_iter=1)
    assert not few.success and few.status == "max_iter" and few.iterations == 1
    flat = newton(lambda x: (x ** 2 + 1.0, np.zeros((1, 1))), [0.0])
    assert not flat.success and flat.status == "singular"
    # the optimisation's test: below tol, and far below it or no longer falling fast
    plain = newton(fj, [1.0], tol=1e-5)
    floor = newton(fj, [1.0], tol=1e-5, converged=lambda R, nr, prev: nr <= 1e-3 * 1e-5
                   or nr > 0.5 * prev, decrease=0.0, max_backtracks=10)
    assert plain.success and floor.success and floor.iterations == plain.iterations + 1
    assert plain.residual_norm > 1e-8 and floor.residual_norm <= 1e-8


def test_sparse_lu_orders_once_per_pattern(full_small):
    """solve.sparse_lu on the full disk's Newton matrix (DOF-major, banded): the natural
    ordering is kept for its pattern and solves to rounding; the same matrix with its unknowns
    shuffled (no locality) keeps COLAMD and gives the same solution; lin_solve uses it."""
    import scipy.sparse as sp

    import casadi_hbm as ch
    from casadi_hbm.solve import lin_solve, lu_ordering, sparse_lu
    res = full_small
    p = res.system.p()
    w = 2 * np.pi * 550.0
    X = ch.solve_at(res, w, p).x
    _, J, _ = res.evaluate(X, w, p)
    assert sp.issparse(J) and J.shape[0] > 400
    b = np.random.default_rng(0).standard_normal(J.shape[0])
    ref = np.linalg.solve(J.toarray(), b)
    assert lu_ordering(J) == "NATURAL"
    for _ in range(2):                     # the first (choosing) and a later factorisation
        x = sparse_lu(J)(b)
        assert np.linalg.norm(x - ref) <= 1e-9 * np.linalg.norm(ref)
    np.testing.assert_allclose(lin_solve(J, b), x, rtol=0, atol=0)
    q = np.random.default_rng(1).permutation(J.shape[0])
    Jq = sp.csc_matrix(J[q][:, q])
    assert lu_ordering(Jq) == "COLAMD"
    xq = sparse_lu(Jq)(b[q])
    assert np.linalg.norm(xq - ref[q]) <= 1e-9 * np.linalg.norm(ref)


def test_gmres_on_an_old_lu_solves_the_new_matrix():
    from casadi_hbm.solve import ReusedLU, dense_lu, gmres
    rng = np.random.default_rng(3)
    n = 300
    A0 = rng.normal(size=(n, n)) + n * np.eye(n)
    A1 = A0 + 0.05 * rng.normal(size=(n, n)) * np.sqrt(n)       # a nearby matrix
    b = rng.normal(size=n)
    x, k = gmres(A1, b, dense_lu(A0))
    assert x is not None and 1 < k < 30
    np.testing.assert_allclose(x, np.linalg.solve(A1, b), rtol=1e-9)
    r = ReusedLU()
    np.testing.assert_allclose(r(A0, b), np.linalg.solve(A0, b), rtol=1e-12)
    np.testing.assert_allclose(r(A1, b), np.linalg.solve(A1, b), rtol=1e-9)
    assert r.factorizations == 1 and r.krylov_iterations == k
    far = rng.normal(size=(n, n))                                # unrelated: refactored
    np.testing.assert_allclose(r(far, b), np.linalg.solve(far, b), rtol=1e-8)
    assert r.factorizations == 2
