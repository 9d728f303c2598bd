"""Newton's method at a fixed frequency on the sparse HBM Jacobian."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg as sla
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from ._threads import limit_blas
from ._validate import check_array, check_int, check_real

DENSE_UNKNOWNS = 400
"""Systems of up to this many unknowns are factored densely (faster than sparse LU when tiny)."""
DENSE_LIMIT = DENSE_UNKNOWNS
"""Former name of :data:`DENSE_UNKNOWNS` (residual, condense and continuation import it)."""


_GETRF, _GETRS = sla.get_lapack_funcs(("getrf", "getrs"), dtype=np.float64)


def dense_lu(A):
    """LU of a dense matrix by LAPACK getrf directly (scipy's lu_factor/lu_solve wrappers cost
    ~40 us a call, as much as the factorisation of the one-sector disk); returns the solve
    ``b -> A^-1 b``.  Raises ``numpy.linalg.LinAlgError`` if A is singular."""
    lu, piv, info = _GETRF(A)
    if info != 0:
        raise np.linalg.LinAlgError(f"dense LU failed (getrf info = {info}): singular matrix")

    def solve(b):
        x, info = _GETRS(lu, piv, b)
        return x

    return solve


def lin_solve(J, b):
    """Solve J x = b for sparse J (dense LU when small, scipy splu/COLAMD otherwise).

    Returns None if J is singular."""
    try:
        if J.shape[0] <= DENSE_UNKNOWNS or not sp.issparse(J):
            Jd = J.toarray() if sp.issparse(J) else np.asarray(J, dtype=float)
            return dense_lu(Jd)(b)
        return spla.splu(sp.csc_matrix(J)).solve(b)
    except (RuntimeError, np.linalg.LinAlgError, ValueError):
        return None


@dataclass
class NewtonResult:
    x: np.ndarray
    """Solution (the last iterate if not converged)."""
    success: bool
    iterations: int
    residual_norm: float
    """||R||_2 / r_scale at x."""
    message: str


def newton(fun_jac, x0, r_scale=1.0, tol=1e-9, max_iter=50, max_backtracks=8):
    """Damped Newton on R(x) = 0 with ``fun_jac(x) -> (R, J)``.

    Converged when ``||R||_2 <= tol * r_scale``.  Backtracking halves the step while the
    residual norm grows (the exact Jenkins Jacobian makes full steps terminate once the
    stick/slip pattern settles; halving guards the first iterations)."""
    tol = check_real("tol", tol, lo=0, lo_open=True)
    max_iter = check_int("max_iter", max_iter, lo=1)
    x = np.array(x0, dtype=float)
    R, J = fun_jac(x)
    nr = np.linalg.norm(R) / r_scale
    for it in range(max_iter + 1):
        if not np.isfinite(nr):
            return NewtonResult(x, False, it, nr, "residual is not finite")
        if nr <= tol:
            return NewtonResult(x, True, it, nr, "converged")
        if it == max_iter:
            break
        dx = lin_solve(J, -R)
        if dx is None or not np.all(np.isfinite(dx)):
            return NewtonResult(x, False, it, nr, "singular Jacobian")
        t = 1.0
        for _ in range(max_backtracks + 1):
            xn = x + t * dx
            Rn, Jn = fun_jac(xn)
            nrn = np.linalg.norm(Rn) / r_scale
            if np.isfinite(nrn) and nrn < nr * (1 - 1e-4 * t) or t < 2 ** -max_backtracks:
                break
            t *= 0.5
        x, R, J, nr = xn, Rn, Jn, nrn
    return NewtonResult(x, False, max_iter, nr,
                        f"no convergence in {max_iter} iterations (||R||/scale = {nr:.3g})")


@limit_blas
def solve_at(residual, omega, p, x0=None, tol=1e-9, max_iter=50) -> NewtonResult:
    """Periodic solution at a fixed angular frequency ``omega`` (rad/s, i.e. 2 pi f_hz; unlike
    ``trace_frf``, which takes Hz) by Newton from ``x0`` (default: the frictionless linear
    solution).  Tolerance relative to ||Fe||_2.

    No unit check here: a single frequency cannot tell rad/s from Hz (a quasi-static or
    off-resonance solve is legitimate anywhere)."""
    omega = check_real("omega", omega, lo=0, lo_open=True)
    p = check_array("p", p, shape=(len(residual.system.params),))
    if x0 is None:
        x0 = residual.linear_solution(omega, p)
    x0 = check_array("x0", x0, shape=(residual.nx,))
    scale = max(np.linalg.norm(residual.excitation(p)), 1e-300)

    def fj(x):
        R, J, _ = residual.evaluate(x, omega, p)
        return R, J

    return newton(fj, x0, r_scale=scale, tol=tol, max_iter=max_iter)
