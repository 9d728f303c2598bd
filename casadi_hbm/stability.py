"""Stability of periodic HBM solutions by Hill's method, and fold detection along a branch.

A perturbation ``y = e^{lambda t} u(t)`` of the periodic solution, with u expanded in the same
harmonics, satisfies the quadratic eigenvalue problem

    (lambda^2 * Delta2 + lambda * Delta1 + J_X) U = 0,
    Delta2 = M (x) I,   Delta1 = C (x) I + 2 omega M (x) D,

with J_X the exact HBM Jacobian dR/dX (it carries the linearised friction forces) and D the
derivative matrix of harmonics.py (xdot = omega D X).  Of its 2*ndof*(2Nh+1) eigenvalues only
2*ndof approximate Floquet exponents; the others are copies shifted by +-i*k*omega.  The usual
selection keeps the 2*ndof eigenvalues with the smallest |Im(lambda)| (Moore 2005; von Groll &
Ewins 2001).  The solution is stable when all of them have Re(lambda) < 0.

For friction contacts the linearisation is that of the AFT force map, as in every HBM
stability analysis of hysteretic elements; the time integration (timesim.py) is the
independent check.
"""
from __future__ import annotations

import numpy as np
import scipy.linalg as sla
import scipy.sparse as sp

from ._threads import limit_blas
from .records import Record


def hill_matrices(residual, omega):
    """(Delta2, Delta1) of the quadratic eigenvalue problem, dense."""
    lay, sysm = residual.layout, residual.system
    n = lay.ncoef
    I = np.eye(n)
    D = lay.deriv
    M = sysm.M.toarray()
    C = sysm.C.toarray()
    Delta2 = np.kron(M, I)
    Delta1 = np.kron(C, I) + 2 * omega * np.kron(M, D)
    for dK, dC, g in sysm.harmonic_terms:
        Delta1 = Delta1 + np.kron(dC.toarray(), np.diag(lay.harmonic_factors(g)))
    return Delta2, Delta1


@limit_blas
def floquet_exponents(residual, X, omega, p):
    """The 2*ndof Hill eigenvalues closest to the real axis (approximate Floquet exponents)."""
    _, J, _ = residual.evaluate(np.asarray(X, float), float(omega), np.asarray(p, float))
    J = J.toarray() if sp.issparse(J) else np.asarray(J)
    D2, D1 = hill_matrices(residual, omega)
    nx = J.shape[0]
    # companion linearisation with Delta2 = M (x) I symmetric positive definite
    L = sla.cho_factor(D2)
    A = np.zeros((2 * nx, 2 * nx))
    A[:nx, nx:] = np.eye(nx)
    A[nx:, :nx] = -sla.cho_solve(L, J)
    A[nx:, nx:] = -sla.cho_solve(L, D1)
    lam = sla.eigvals(A, check_finite=False)
    keep = np.argsort(np.abs(lam.imag), kind="stable")[: 2 * residual.system.ndof]
    return lam[keep]


def stability_record(residual, name="max_real_floquet") -> Record:
    """Record of the largest real part of the selected Floquet exponents (1/s): negative means
    stable (:func:`is_stable` reads it with its tolerance relative to omega)."""

    def fn(X, omega, p):
        lam = floquet_exponents(residual, X, omega, p)
        return float(lam.real.max())

    return Record(name, fn)


def is_stable(branch, record="max_real_floquet", tol=1e-9):
    """Boolean per point from a branch carrying the stability record."""
    re = np.asarray(branch.records[record])
    return re < tol * branch.omega


def folds(branch):
    """Indices i where the frequency turns back between points i-1, i, i+1 (turning points)."""
    dw = np.diff(branch.omega)
    s = np.sign(dw)
    return [int(i + 1) for i in range(len(s) - 1) if s[i] != 0 and s[i + 1] != 0 and s[i] != s[i + 1]]
