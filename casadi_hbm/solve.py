"""Newton's method at a fixed frequency on the sparse HBM Jacobian."""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import scipy.linalg as sla
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from ._threads import limit_blas
from ._validate import check_array, check_int, check_real

DENSE_UNKNOWNS = 400
"""Systems of up to this many unknowns are factored densely (faster than sparse LU when tiny)."""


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


NEWTON_STATUSES = ("converged", "max_iter", "not_finite", "singular", "diverged")
"""``status`` of a :class:`NewtonResult`; only ``converged`` is a success."""


@dataclass
class NewtonResult:
    """The outcome of :func:`newton` (scipy's vocabulary: ``success``, ``status``, ``message``
    and the counters ``nfev``, ``nfact``)."""

    x: np.ndarray
    """Solution (the last iterate if not converged)."""
    success: bool
    iterations: int
    """Newton iterations (steps) taken."""
    residual_norm: float
    """The norm tested against ``tol`` at x (default ||R||_2 / r_scale)."""
    message: str
    status: str = "converged"
    """One of ``NEWTON_STATUSES``."""
    nfev: int = 0
    """Residual (with Jacobian) evaluations, backtracking trials included."""
    nfact: int = 0
    """Linear solves with a new Jacobian (factorisations)."""
    jac: object = field(default=None, repr=False, compare=False)
    """The Jacobian at x, as ``fun_jac`` returned it (reused by the continuation's tangent)."""


def newton(fun_jac, x0, r_scale=1.0, tol=1e-9, max_iter=50, max_backtracks=8, *,
           linear_solve=None, norm=None, converged=None, max_growth=None,
           decrease=1e-4) -> NewtonResult:
    """Damped Newton on R(x) = 0 with ``fun_jac(x) -> (R, J)``: the one Newton loop of the
    package (fixed-frequency solves, the continuation's bordered corrector, and any square
    system such as the optimisation's resonance conditions).

    Converged when ``norm(R) <= tol`` and, if given, ``converged(R, norm(R), previous norm)``
    (e.g. the arc-length condition, or a roundoff-floor test); ``norm`` defaults to
    ``||R||_2 / r_scale``.  Each step ``dx = linear_solve(J, -R)`` (default :func:`lin_solve`;
    None means singular) is halved while the norm does not fall by ``decrease * t`` (Armijo),
    at most ``max_backtracks`` times, the last trial taken anyway (the exact Jenkins Jacobian
    makes full steps terminate once the stick/slip pattern settles; halving guards the first
    iterations); ``max_backtracks=0`` takes full steps.  ``max_growth``: give up (status
    ``diverged``) when the norm exceeds ``max_growth * max(smallest norm so far, 1)``.
    Every trial point is evaluated with its Jacobian, so an accepted trial costs nothing more.
    """
    tol = check_real("tol", tol, lo=0, lo_open=True)
    max_iter = check_int("max_iter", max_iter, lo=1)
    linear_solve = lin_solve if linear_solve is None else linear_solve
    if norm is None:
        def norm(R):
            return np.linalg.norm(R) / r_scale
    x = np.array(x0, dtype=float)
    R, J = fun_jac(x)
    nfev, nfact = 1, 0
    nr = norm(R)
    best, prev = nr, np.inf

    def result(success, it, status, message):
        return NewtonResult(x, success, it, nr, message, status, nfev, nfact, J)

    for it in range(max_iter + 1):
        if not np.isfinite(nr):
            return result(False, it, "not_finite", "residual is not finite")
        if max_growth is not None and nr > max_growth * max(best, 1.0):
            return result(False, it, "diverged", f"the residual grew to {nr:.3g}")
        best = min(best, nr)
        if nr <= tol and (converged is None or converged(R, nr, prev)):
            return result(True, it, "converged", "converged")
        if it == max_iter:
            break
        dx = linear_solve(J, -R)
        nfact += 1
        if dx is None or not np.all(np.isfinite(dx)):
            return result(False, it, "singular", "singular Jacobian")
        t = 1.0
        for _ in range(max_backtracks + 1):
            xn = x + t * dx
            Rn, Jn = fun_jac(xn)
            nfev += 1
            nrn = norm(Rn)
            if np.isfinite(nrn) and nrn < nr * (1 - decrease * t) or t < 2 ** -max_backtracks:
                break
            t *= 0.5
        x, R, J, prev, nr = xn, Rn, Jn, nr, nrn
    return result(False, max_iter, "max_iter",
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
