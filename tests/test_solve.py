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
