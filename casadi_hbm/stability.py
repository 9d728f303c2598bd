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

Two ways to the exponents:

- :func:`floquet_exponents` (dense): every eigenvalue of the companion matrix of size
  2*ndof*(2Nh+1), then the selection above.  The reference; for the full 120-DOF disk at
  Nh = 7 (3600 x 3600) one evaluation takes 17-60 s.
- :func:`hill_exponents` (sparse, :class:`HillSpectrum`): only the exponents of the strip
  ``|Im| <= omega/2`` whose real part lies in a band ``[max_real, reach]``, by shift-invert
  Arnoldi (ARPACK, ``scipy.sparse.linalg.eigs``) on the sparse companion pencil.  Each shift
  sigma needs one sparse LU of the quadratic matrix ``J + sigma Delta1 + sigma^2 Delta2``
  (size ndof*(2Nh+1)); the k eigenvalues nearest to sigma leave no other eigenvalue inside
  the disk through the k-th, and the shifts are placed until these disks cover the whole band
  rectangle ``[max_real, reach] x [0, omega/2]`` (the real matrices make the spectrum
  symmetric about the real axis: the upper half suffices).  That covering is the certificate:
  an eigenvalue of the strip with a larger real part than the one returned would lie in a
  covered disk and would have been found.  If the shifts run out first the result says so
  (``converged`` False, ``max_real`` NaN) rather than returning a number that may be wrong.
  Along a trace each point starts from the previous point's covering shifts and start
  vectors.  Cost on the full disk at Nh = 7 (2-core machine under load, one BLAS thread):
  about 5 shifts and 450 operator applications, 2-3 s per point against 78 s dense; a
  63-point trace with the stability record took 125 s against 3.6-5.1 s without it (the
  covering at every point; the record of :func:`stability_record` now costs 9-12x the trace,
  against 19-72x measured in the same runs, benchmarks/stability_cost.py).

Two things make the record cheap along a trace (:func:`stability_record`):

- Time-invariant points (every friction contact stuck for the whole period, 30 of the 63
  points of the full disk's 545-556 Hz trace at Nh = 7): J couples no two harmonics and
  commutes with a time shift, the Hill pencil is block diagonal by harmonic and each block's
  exponents are the modal exponents of K_h + mu C_h + mu^2 M shifted by i h omega
  (:func:`is_time_invariant`, :func:`lti_spectrum`).  Every exponent of the strip, exactly,
  from one real 2 ndof companion eigenproblem per distinct harmonic block, remembered between
  points (the full disk: one 240 x 240 problem for the whole trace).
- Stick-slip points: a full covering (above) at every point.  ``stability_record(...,
  track=True)`` follows the rightmost exponents of a covering from point to point instead (one
  small shift-invert run each) until det J changes sign, the record turns unstable, or the
  followers' drift allows an unfollowed exponent to have overtaken: faster, but a heuristic,
  not a certificate, and not the default (see :func:`stability_record`).

What is selected.  The dense selection (the 2*ndof smallest |Im|) and the strip agree on the
largest real part whenever each exponent has a copy in the strip: the strip holds one copy of
every exponent whose frequency is below (Nh + 1/2) omega, and the dense selection fills its
count of 2*ndof with the next copies (|Im| slightly above omega/2) of the same exponents.  With
stuck friction contacts the disk's root-disk modes lie at 8.5-15 kHz, far above
(Nh + 1/2) omega for Nh = 7: they have no copy in the strip at all, their Hill eigenvalues sit
at |Im| > 2 omega among the truncation's spurious ones (up to Re = +8000 1/s at a stick-slip
point), and the dense selection replaces them by copies of the soft modes.  Their real parts
interleave with the soft modes' (the dampers are viscous, -2 to -15 1/s for both), so a
criterion by real part would pick the wrong ones; the strip is the criterion here, tested
against the dense selection at stable and unstable points (tests/test_stability.py).  Where
the contacts slip the copies are not exact, and the dense selection's fill-ins just above
omega/2 can have a larger real part than any exponent of the strip: measured on the full disk
at Nh = 7, 550.42 Hz, -3.67 1/s against the strip's -4.22 1/s (both stable; every dense
eigenvalue of the strip agrees with the sparse methods, benchmarks/stability_cost.py).

For friction contacts the linearisation is that of the AFT force map, as in every HBM
stability analysis of hysteretic elements; the time integration (timesim.py) is the
independent check.
"""
from __future__ import annotations

import weakref
from dataclasses import dataclass, field

import numpy as np
import scipy.linalg as sla
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from . import _interrupts
from ._threads import limit_blas
from ._validate import check_int, check_real
from .records import Record

METHODS = ("auto", "dense", "sparse")
"""Methods of :func:`hill_exponents` and :func:`stability_record`."""

DENSE_MAX = 200
"""``method="auto"`` is dense up to this many unknowns ndof*(2Nh+1) (a 400 x 400 companion
eigenproblem, ~0.05 s), sparse above (measured: the one-sector disk at Nh = 31, 252 unknowns,
0.5 s dense, 0.1 s sparse; the full disk at Nh = 7, 1800 unknowns, 78 s dense, 2-3 s
sparse)."""

K_MAX = 64
"""Largest number of eigenvalues per shift (the cap of the doubling in a cluster)."""

ARPACK_TOL = 1e-10
"""Relative accuracy of the shift-invert Ritz values 1/(lambda - sigma): an exponent within the
radius r of a disk is found to about 1e-10 r (1e-8 1/s on the disk; machine precision would
cost twice the restarts)."""


def hill_matrices(residual, omega):
    """(Delta2, Delta1) of the quadratic eigenvalue problem, dense."""
    D2, D1 = hill_pencil(residual, omega)
    return D2.toarray(), D1.toarray()


def hill_pencil(residual, omega):
    """(Delta2, Delta1) of the quadratic eigenvalue problem as sparse CSC matrices."""
    lay, sysm = residual.layout, residual.system
    if sysm.harmonic_matrices is not None:
        raise ValueError("Hill stability is not available for a system with harmonic_matrices "
                         "(an FE sector reduced per nodal diameter) yet: its M differs per "
                         "harmonic; assemble the full disk (casadi_hbm.fe.cyclic) instead")
    I = sp.identity(lay.ncoef, format="csr")
    D = sp.csr_matrix(lay.deriv)
    Delta2 = sp.kron(sysm.M, I)
    Delta1 = sp.kron(sysm.C, I) + 2 * omega * sp.kron(sysm.M, D)
    for dK, dC, g in sysm.harmonic_terms:
        Delta1 = Delta1 + sp.kron(dC, sp.diags(lay.harmonic_factors(g)))
    return sp.csc_matrix(Delta2), sp.csc_matrix(Delta1)


def _jacobian(residual, X, omega, p):
    _, J, _ = residual.evaluate(np.asarray(X, float), float(omega), np.asarray(p, float))
    return J


@limit_blas
def floquet_exponents(residual, X, omega, p):
    """The 2*ndof Hill eigenvalues closest to the real axis (approximate Floquet exponents),
    from the dense companion eigenproblem of the whole Hill matrix (the reference)."""
    J = _jacobian(residual, X, omega, p)
    return _dense_selection(residual, J, omega)


def hill_eigenvalues(residual, X, omega, p) -> np.ndarray:
    """Every eigenvalue of the dense companion linearisation of the whole Hill pencil at the
    solution (X, omega): 2 x unknowns of them, the Floquet exponents repeated at + i k omega,
    the reference the strip and sparse methods are checked against (dense: O(unknowns^3)).
    Only those near the strip |Im| <= omega/2 approximate Floquet exponents: the truncated
    pencil's far copies are inaccurate (on the Table 1 sector some have real parts of
    thousands 1/s), so select before reading a verdict (:func:`hill_exponents`)."""
    return _dense_all(residual, _jacobian(residual, X, omega, p), omega)


def _dense_all(residual, J, omega):
    J = J.toarray() if sp.issparse(J) else np.asarray(J)
    D2, D1 = hill_matrices(residual, omega)
    nx = J.shape[0]
    # companion linearisation with Delta2 = M (x) I symmetric positive definite
    L = sla.cho_factor(D2)
    A = np.zeros((2 * nx, 2 * nx))
    A[:nx, nx:] = np.eye(nx)
    A[nx:, :nx] = -sla.cho_solve(L, J)
    A[nx:, nx:] = -sla.cho_solve(L, D1)
    return sla.eigvals(A, check_finite=False)


def _dense_selection(residual, J, omega):
    lam = _dense_all(residual, J, omega)
    keep = np.argsort(np.abs(lam.imag), kind="stable")[: 2 * residual.system.ndof]
    return lam[keep]


@dataclass
class HillSpectrum:
    """The exponents :func:`hill_exponents` found at one point, and how far they are known."""

    max_real: float
    """Largest real part of the exponents of the strip |Im| <= omega/2, 1/s (NaN if not
    converged); negative: stable."""
    critical: complex
    """The exponent with that real part (Im >= 0; NaN if not converged)."""
    exponents: np.ndarray
    """The exponents found in the strip (both halves: conjugates included), sorted by
    decreasing real part; the dense method gives all 2*ndof of them, the sparse one those of
    the searched band (and some more)."""
    converged: bool
    reach: float
    """The searched band of real parts is [max_real, reach] (1/s): the sparse method looked
    for no exponent with a real part above it (inf for the dense method)."""
    method: str
    n_shifts: int = 0
    """Shift-invert runs (sparse LU factorisations) used."""
    message: str = ""
    centres: list = field(default_factory=list, repr=False)
    """The shifts used (complex, 1/s) with their eigenvalue counts k: the next point's first
    guesses."""


def _check_method(method):
    if method not in METHODS:
        raise ValueError(f"method = {method!r} is not allowed; allowed {list(METHODS)}")


@limit_blas
def hill_exponents(residual, X, omega, p, method="auto", *, k=8, reach=None, max_shifts=80,
                   hint=None, lti=True) -> HillSpectrum:
    """The Floquet exponents of the strip ``|Im| <= omega/2`` that decide stability, as a
    :class:`HillSpectrum`.

    ``method``: "dense" (every Hill eigenvalue, :func:`floquet_exponents`), "sparse"
    (shift-invert Arnoldi covering the band, module docstring) or "auto" (dense up to
    :data:`DENSE_MAX` unknowns).  Sparse settings: ``k`` eigenvalues per shift (doubled where
    a cluster makes the disks small, up to 64), ``reach`` the right end of the searched band
    of real parts, 1/s (default ``max(-max_real, 2 max_real, 1e-3 omega)``: at least as far
    right of the axis as the exponents are left of it), ``max_shifts`` the budget of
    shift-invert runs before the result is reported as not converged, ``hint`` the shifts of a
    neighbouring point (``HillSpectrum.centres``) to start from.  ``lti``: where the sparse
    method would run and the linearisation is time invariant (every contact stuck, or no
    nonlinearity; :func:`is_time_invariant`), every exponent comes exactly from the
    per-harmonic modal problems instead (:func:`lti_spectrum`, ``method`` "lti" in the
    result)."""
    _check_method(method)
    k = check_int("k", k, lo=1, hi=64)
    max_shifts = check_int("max_shifts", max_shifts, lo=1)
    if reach is not None:
        reach = check_real("reach", reach, lo=0, lo_open=True)
    omega = float(omega)
    J = _jacobian(residual, X, omega, p)
    nx = J.shape[0]
    if method == "dense" or (method == "auto" and nx <= DENSE_MAX) or 2 * nx <= 2 * k + 4:
        return _dense_spectrum(residual, J, omega)
    if lti and is_time_invariant(residual, J):
        return lti_spectrum(residual, J, omega)
    return _sparse_spectrum(residual, J, omega, k, reach, max_shifts, hint)


def _dense_spectrum(residual, J, omega):
    lam = _dense_selection(residual, J, omega)
    lam = lam[np.argsort(-lam.real, kind="stable")]
    c = lam[0]
    return HillSpectrum(float(c.real), complex(c.real, abs(c.imag)), lam, True, np.inf,
                        "dense", 0, "dense companion eigenproblem")


LTI_TOL = 1e-12
"""Relative size (to the largest entry of J) below which the parts of J that couple different
harmonics, or break the invariance under a time shift, count as rounding: the linearisation is
then time invariant (:func:`is_time_invariant`)."""


def _rotation(layout, ndof, theta):
    """The time shift by theta/omega on the coefficients, I_ndof (x) R(theta) (sparse)."""
    R = np.eye(layout.ncoef)
    for h, c, s in zip(layout.harmonics, layout.cos_index, layout.sin_index):
        if h > 0:
            a = h * theta
            R[np.ix_([c, s], [c, s])] = [[np.cos(a), np.sin(a)], [-np.sin(a), np.cos(a)]]
    return sp.kron(sp.identity(ndof, format="csr"), sp.csr_matrix(R), format="csr")


_PARTS = weakref.WeakKeyDictionary()      # residual -> its omega-independent pieces


def _parts(residual):
    """The pieces of a residual that do not depend on omega, made once: the time-shift matrix
    of :func:`is_time_invariant`, and the harmonic blocks of Delta2 and of
    Delta1 = D1a + omega D1b (:func:`hill_pencil`)."""
    try:
        return _PARTS[residual]
    except (KeyError, TypeError):
        pass
    lay, n = residual.layout, residual.system.ndof
    D2, D1a = hill_pencil(residual, 0.0)
    _, D1c = hill_pencil(residual, 1.0)
    out = {"T": _rotation(lay, n, 1.0), "D2": _harmonic_blocks(residual, D2)[0],
           "D1a": _harmonic_blocks(residual, D1a), "D1b": _harmonic_blocks(residual, D1c - D1a),
           "sparse": (D2, D1a, sp.csc_matrix(D1c - D1a))}
    try:
        _PARTS[residual] = out
    except TypeError:
        pass
    return out


def _harmonic_blocks(residual, A):
    """(CC, CS): arrays (number of kept harmonics, ndof, ndof) of the cosine-cosine and
    cosine-sine blocks of a matrix in the HBM layout (the mean's block in CC, CS zero there);
    the entries coupling different harmonics are dropped (none for a time-invariant J)."""
    lay, n = residual.layout, residual.system.ndof
    nc = lay.ncoef
    A = sp.coo_matrix(A)
    r, c, v = A.row, A.col, A.data
    pos = np.full(nc, -1)
    sin = np.zeros(nc, bool)
    for j, (h, ci, si) in enumerate(zip(lay.harmonics, lay.cos_index, lay.sin_index)):
        pos[ci] = j
        if h > 0:
            pos[si] = j
            sin[si] = True
    cr, cc = r % nc, c % nc
    keep = (pos[cr] == pos[cc]) & ~sin[cr]
    out = []
    for m in (keep & ~sin[cc], keep & sin[cc]):
        B = np.zeros((len(lay.harmonics), n, n))
        np.add.at(B, (pos[cr[m]], r[m] // nc, c[m] // nc), v[m])
        out.append(B)
    return tuple(out)


def is_time_invariant(residual, J) -> bool:
    """True when the HBM Jacobian J is that of a time-invariant linearisation (every friction
    contact stuck for the whole period, or no nonlinearity at all), to :data:`LTI_TOL`: J couples
    no two different harmonics and commutes with a time shift (here by 1 rad/omega, which no
    harmonic's rotation h*1 rad leaves invariant).  Its Hill exponents are then exactly the
    modal exponents of each harmonic's block shifted by i*h*omega (:func:`lti_spectrum`)."""
    lay = residual.layout
    Jc = sp.coo_matrix(J)
    v = np.abs(Jc.data)
    if not v.size:
        return True
    tol = LTI_TOL * v.max()
    hoc = lay.harmonic_of_coef
    off = hoc[Jc.row % lay.ncoef] != hoc[Jc.col % lay.ncoef]
    if off.any() and v[off].max() > tol:
        return False
    Jr = sp.csr_matrix(J)
    T = _parts(residual)["T"]
    E = (Jr @ T - T @ Jr).tocoo()
    return not E.nnz or float(np.abs(E.data).max()) <= tol


_MODAL_MEMO = []               # (K, C, M, exponents): the modal problems already solved
_MODAL_MEMO_MAX = 64
_MODAL_TOL = 1e-12


def _quadratic_eig(K, C, M):
    """Every eigenvalue of K + mu C + mu^2 M (M symmetric positive definite), dense."""
    n = K.shape[0]
    L = sla.cho_factor(M)
    A = np.zeros((2 * n, 2 * n), dtype=np.result_type(K, C, float))
    A[:n, n:] = np.eye(n)
    A[n:, :n] = -sla.cho_solve(L, K)
    A[n:, n:] = -sla.cho_solve(L, C)
    return sla.eigvals(A, check_finite=False)


def _modal_exponents(K, C, M):
    """_quadratic_eig of a real pencil, remembered: along a trace the stuck points of a system
    repeat the same (K, C, M) (equal to _MODAL_TOL relative; their exponents then agree to
    about that relative accuracy times the conditioning)."""
    def close(a, b):
        return a.shape == b.shape and np.max(np.abs(a - b), initial=0.0) <= \
            _MODAL_TOL * max(np.max(np.abs(a), initial=0.0), 1e-300)
    for k_, c_, m_, lam in _MODAL_MEMO:
        if close(K, k_) and close(C, c_) and close(M, m_):
            return lam
    lam = _quadratic_eig(K, C, M)
    _MODAL_MEMO.append((K.copy(), C.copy(), M.copy(), lam))
    del _MODAL_MEMO[:-_MODAL_MEMO_MAX]
    return lam


def lti_spectrum(residual, J, omega) -> HillSpectrum:
    """Every Hill exponent of the strip |Im| <= omega/2 of a time-invariant linearisation
    (:func:`is_time_invariant`), exactly: the Hill pencil is then block diagonal by harmonic,
    harmonic h's block [[A, B], [-B, A]] (cosines, sines) has the eigenvalues of the complex
    n x n pencil A + iB and their conjugates, and lambda = mu + i tau with tau = +-h omega turns
    that pencil into the real modal one K_h + mu C_h + mu^2 M (the same at every frequency: its
    eigenvalues are remembered, :func:`_modal_exponents`).  No shift-invert, nothing omitted."""
    lay = residual.layout
    pt = _parts(residual)
    JCC, JCS = _harmonic_blocks(residual, J)
    D1CC = pt["D1a"][0] + omega * pt["D1b"][0]
    D1CS = pt["D1a"][1] + omega * pt["D1b"][1]
    lam = []
    for j, h in enumerate(lay.harmonics):
        M = pt["D2"][j]
        if h == 0:
            lam.append(_modal_exponents(JCC[j], D1CC[j], M))
            continue
        A0 = JCC[j] + 1j * JCS[j]
        A1 = D1CC[j] + 1j * D1CS[j]
        best = None
        for tau in (h * omega, -h * omega):
            B1 = A1 + 2j * tau * M
            B0 = A0 + 1j * tau * A1 - tau ** 2 * M
            scale0 = np.abs(A0).max() + abs(tau) * np.abs(A1).max() + tau ** 2 * np.abs(M).max()
            scale1 = np.abs(A1).max() + 2 * abs(tau) * np.abs(M).max()
            bad = max(np.abs(B0.imag).max() / scale0, np.abs(B1.imag).max() / scale1)
            if best is None or bad < best[0]:
                best = (bad, tau, B0, B1)
        bad, tau, B0, B1 = best
        if bad <= 1e-10:
            mu = _modal_exponents(np.ascontiguousarray(B0.real), np.ascontiguousarray(B1.real), M)
            z = mu + 1j * tau
        else:                            # (not a real modal pencil: solve this block as it is)
            z = _quadratic_eig(A0, A1, M)
        lam.append(z)
        lam.append(np.conj(z))
    lam = np.concatenate(lam)
    strip = lam[np.abs(lam.imag) <= omega / 2 + 1e-9 * omega]
    strip = strip[np.argsort(-strip.real, kind="stable")]
    if not strip.size:
        return HillSpectrum(float("nan"), complex("nan"), strip, False, np.inf, "lti", 0,
                            "no exponent in the strip")
    c = strip[0]
    return HillSpectrum(float(c.real), complex(c.real, abs(c.imag)), strip, True, np.inf, "lti",
                        0, "time-invariant linearisation: the per-harmonic modal exponents")


class _Shift:
    """Shift-invert operator (A - sigma B)^{-1} B of the companion pencil
    A = [[0, I], [-J, -D1]], B = [[I, 0], [0, D2]] through one LU of
    Q(sigma) = J + sigma D1 + sigma^2 D2: for z = [c; d] the image [a; c + sigma a] with
    Q a = -(D1 + sigma D2) c - D2 d."""

    def __init__(self, J, D1, D2, sigma):
        self.sigma, self.D1, self.D2 = sigma, D1, D2
        self.nx = J.shape[0]
        for nudge in (0.0, 1e-9, 1e-6):
            s = sigma + nudge * (1 + abs(sigma)) * 1j
            try:            # sigma on an eigenvalue: Q(sigma) singular; a nudge moves it off
                self.lu = spla.splu(sp.csc_matrix(J + s * D1 + s ** 2 * D2, dtype=complex))
                break
            except RuntimeError:
                if nudge == 1e-6:
                    raise
        self.sigma = s

    def matvec(self, z):
        _interrupts.check()                 # ARPACK calls back here: a Ctrl-C stops it
        z = np.asarray(z).ravel()
        c, d = z[:self.nx], z[self.nx:]
        a = self.lu.solve(-(self.D1 @ c + self.sigma * (self.D2 @ c)) - self.D2 @ d)
        return np.concatenate([a, c + self.sigma * a])

    def nearest(self, k, v0=None):
        """(the k eigenvalues nearest to sigma, sorted by distance, and the sum of their unit
        eigenvectors: a start vector for a neighbouring point) or (None, None) if ARPACK did
        not converge."""
        n = 2 * self.nx
        op = spla.LinearOperator((n, n), matvec=self.matvec, dtype=complex)
        if v0 is None:
            # a fixed start, not ARPACK's own random one (which depends on every earlier ARPACK
            # call of the process): the same point gives the same spectrum in any run or order
            g = np.random.default_rng(n)
            v0 = g.standard_normal(n) + 1j * g.standard_normal(n)
        try:
            mu, V = spla.eigs(op, k=k, which="LM", v0=v0, tol=ARPACK_TOL,
                              ncv=min(n - 1, max(2 * k + 1, 20)), maxiter=max(300, 20 * k))
        except spla.ArpackNoConvergence:
            return None, None
        lam = self.sigma + 1.0 / mu
        o = np.argsort(np.abs(lam - self.sigma))
        v = (V / np.linalg.norm(V, axis=0)).sum(axis=1)
        return lam[o], v / np.linalg.norm(v)


def _covered(disks, lo, hi):
    """Intervals of Im on which the rows [lo, hi] x {y} lie inside one of the disks."""
    out = []
    for c, r, *_ in disks:
        dx = max(abs(lo - c.real), abs(hi - c.real))
        if r > dx:
            h = np.sqrt(r * r - dx * dx)
            out.append((c.imag - h, c.imag + h))
    return sorted(out)


def _cover(disks, lo, hi, top):
    """(centre, k, start vector) of a smallest subset of the disks that still covers the band
    (greedy interval cover): the next point's first guesses, without the probing shifts."""
    iv = []
    for d in disks:
        (a, b), = _covered([d], lo, hi) or [(None, None)]
        if a is not None:
            iv.append((a, b, d))
    iv.sort(key=lambda t: t[0])
    out, y, i = [], 0.0, 0
    while y < top and i < len(iv):
        best = None
        while i < len(iv) and iv[i][0] <= y:
            if best is None or iv[i][1] > best[1]:
                best = iv[i]
            i += 1
        if best is None:
            break
        out.append((best[2][0], best[2][2], best[2][3]))
        y = best[1]
    return out


def _first_gap(intervals, top):
    """The lowest y in [0, top] not inside the intervals, or None."""
    y = 0.0
    for a, b in intervals:
        if a > y:
            break
        y = max(y, b)
        if y >= top:
            return None
    return y if y < top else None


def _sparse_spectrum(residual, J, omega, k, reach, max_shifts, hint, depth=0.0):
    """The covering of the module docstring; ``depth`` (a fraction) lowers the band's left edge
    to max_real - depth*|max_real| (for max_real < 0): every exponent down to there is then
    found too (the tracked record's certified set)."""
    D2, D1 = hill_pencil(residual, omega)
    J = sp.csc_matrix(J)
    top = omega / 2
    strip_tol = 1e-9 * omega
    found = []                 # complex, Im >= 0 (the conjugates are eigenvalues too)
    disks = []                 # (centre, radius): every eigenvalue inside was found
    guesses = list(hint or [])
    n_shifts = 0
    kk = k
    span = 0.0                 # the half-height the next disk may cover (0: start on Im = 0)

    def band():
        strip = [z for z in found if z.imag <= top + strip_tol]
        rho = max((z.real for z in strip), default=0.0)
        right = reach if reach is not None else max(-rho, 2 * rho, 1e-3 * omega)
        return rho - depth * max(-rho, 0.0), max(right, rho + 1e-12 * omega)

    stuck = None               # the gap the last disk failed to cover
    v0 = None
    while True:
        rho, right = band()
        gap = _first_gap(_covered(disks, rho, right), top) if found else 0.0
        if gap is None:
            break
        if n_shifts >= max_shifts:
            return HillSpectrum(float("nan"), complex("nan"), _sorted(found, top, strip_tol),
                                False, right, "sparse", n_shifts,
                                f"the shifts did not cover the band within {max_shifts} "
                                f"shift-invert runs (covered up to Im = {gap:.6g} of "
                                f"{top:.6g} 1/s)", [(d[0], d[2], d[3]) for d in disks])
        guesses = [g for g in guesses if g[0].imag >= gap]
        if stuck is not None and gap <= stuck:
            # the disk placed above the gap did not reach it: a cluster; centre on the gap
            # itself (the disk always covers it then) with more eigenvalues per shift
            kk = min(2 * kk, K_MAX)
            c = complex(0.5 * (rho + right), gap)
        elif guesses and guesses[0][0].imag <= gap + 2 * span:
            c, kk, v0 = guesses.pop(0)
        else:
            c = complex(0.5 * (rho + right), min(gap + span, top))
        if v0 is not None and v0.size != 2 * J.shape[0]:
            v0 = None
        shift = _Shift(J, D1, D2, c)
        c = shift.sigma                 # (nudged if it fell on an eigenvalue)
        res, v0 = shift.nearest(min(kk, 2 * J.shape[0] - 2), v0)
        n_shifts += 1
        if res is None:
            kk = min(2 * kk, K_MAX)
            stuck = gap
            continue
        found.extend(complex(z.real, abs(z.imag)) for z in res)
        r = float(np.abs(res[-1] - c)) * (1 - 1e-9)
        disks.append((c, r, kk, v0))
        v0 = None
        rho, right = band()
        dx = max(abs(rho - c.real), abs(right - c.real))
        h = np.sqrt(max(r * r - dx * dx, 0.0))
        stuck = gap if not c.imag - h <= gap else None
        span = min(max(h, 1e-4 * omega), omega / 8)
    strip = _sorted(found, top, strip_tol)
    c = strip[0] if strip.size else complex("nan")
    if not strip.size:
        return HillSpectrum(float("nan"), c, strip, False, right, "sparse", n_shifts,
                            "no exponent in the strip", [(d[0], d[2], d[3]) for d in disks])
    return HillSpectrum(float(c.real), complex(c.real, abs(c.imag)), strip, True, right,
                        "sparse", n_shifts, "band covered",
                        _cover(disks, rho, right, top))


def _sorted(found, top, strip_tol):
    """Distinct exponents of the strip (with conjugates), by decreasing real part."""
    z = np.array([f for f in found if f.imag <= top + strip_tol], dtype=complex)
    if not z.size:
        return z
    z = z[np.argsort(-z.real, kind="stable")]
    keep = [0]
    for i in range(1, z.size):          # the same eigenvalue found from two shifts
        if np.min(np.abs(z[keep] - z[i])) > 1e-9 * max(1.0, abs(z[i])):
            keep.append(i)
    z = z[keep]
    both = np.concatenate([z, np.conj(z[z.imag > strip_tol])])
    return both[np.argsort(-both.real, kind="stable")]


TRACK_DEPTH = 0.5
"""Tracked record: at a full covering every exponent down to max_real - 0.5 |max_real| is
found (the certified set the followed exponents come from)."""

TRACK_K = 16
"""Tracked record: eigenvalues per shift of its full coverings (measured on the full disk at
Nh = 7, stick-slip points: k = 16 took 5-6 shifts and 1.3-1.6 s, k = 8 8 shifts and 2.2-2.5 s,
k = 32 and 64 3-5 shifts and 1.7-2.6 s, on a loaded 2-core machine)."""

TRACK_MAX = 6
"""Tracked record: at most this many exponents (Im >= 0) are followed from point to point."""


def _det_sign(J):
    """Sign of det J (0 if the sparse LU finds J singular), from its sparse LU: the product of
    the signs of U's diagonal and of the two permutations' parities."""
    try:
        lu = spla.splu(sp.csc_matrix(J, dtype=float))
    except RuntimeError:
        return 0
    s = np.prod(np.sign(lu.U.diagonal()))

    def parity(perm):
        seen = np.zeros(perm.size, bool)
        odd = 0
        for i in range(perm.size):
            if not seen[i]:
                j, n = i, 0
                while not seen[j]:
                    seen[j] = True
                    j = perm[j]
                    n += 1
                odd ^= (n - 1) & 1
        return -1 if odd else 1
    return int(s * parity(lu.perm_r) * parity(lu.perm_c))


class _Tracker:
    """The state of a tracked stability record (:func:`stability_record`): the certified set
    of the last full covering and the exponents followed since."""

    def __init__(self, residual, method, lti):
        self.residual, self.method, self.lti = residual, method, lti
        self.prev = None
        self.centres = None
        self.counts = {"dense": 0, "lti": 0, "full": 0, "tracked": 0}

    def spectrum(self, X, omega, p) -> HillSpectrum:
        res = self.residual
        J = _jacobian(res, X, omega, p)
        nx = J.shape[0]
        if self.method == "dense" or (self.method == "auto" and nx <= DENSE_MAX) \
                or 2 * nx <= 2 * 8 + 4:
            self.prev = None
            self.counts["dense"] += 1
            return _dense_spectrum(res, J, omega)
        if self.lti and is_time_invariant(res, J):
            self.prev = None                     # the slipping stretch restarts with a covering
            self.counts["lti"] += 1
            return lti_spectrum(res, J, omega)
        spec = self._follow(J, omega) if self.prev is not None else None
        if spec is not None:
            self.counts["tracked"] += 1
            return spec
        spec = _sparse_spectrum(res, J, omega, TRACK_K, None, 80, self.centres,
                                depth=TRACK_DEPTH)
        self.counts["full"] += 1
        self.centres = spec.centres
        self._start(spec, J, omega)
        return spec

    def _start(self, spec, J, omega):
        self.prev = None
        if not spec.converged or spec.max_real >= 0:
            return                               # unstable or unknown: every point covered
        rho = spec.max_real
        lo = rho - TRACK_DEPTH * (-rho)
        up = spec.exponents[(spec.exponents.imag >= 0) & (spec.exponents.real >= lo)]
        up = up[np.argsort(-up.real, kind="stable")][:TRACK_MAX + 1]
        if not up.size:
            return
        j = min(TRACK_MAX, up.size)
        below = float(up[j].real) if up.size > j else lo    # the best an untracked one had
        sign = _det_sign(J)
        if sign == 0:
            return
        self.prev = {"z": list(up[:j]), "v0": [None] * j, "below": below,
                     "drift": 0.0, "rho": rho, "sign": sign, "omega": omega}

    def _follow(self, J, omega):
        """The followed exponents at this point (a HillSpectrum, method "tracked"), or None
        when a full covering is needed: not the next point of a trace, det J changed sign (a
        real exponent crossed 0), a follower left the strip, an exponent not followed could
        have overtaken (the best one not followed at the covering, raised by the followers'
        accumulated drift, reaches their largest real part), or the largest reached 0."""
        pv = self.prev
        if abs(omega - pv["omega"]) > 0.05 * abs(pv["omega"]):
            return None                          # not the next point of a trace
        sign = _det_sign(J)
        if sign != pv["sign"]:
            return None
        D2, D1a, D1b = _parts(self.residual)["sparse"]
        D1 = sp.csc_matrix(D1a + omega * D1b)
        Jc = sp.csc_matrix(J)
        top = omega / 2
        found, new_z, new_v, drift, n_shifts = [], [], [], 0.0, 0
        # followers within omega/100 of each other share one shift (double modes of a
        # cyclic structure, a family's close pairs)
        groups = []
        for i in np.argsort([z.imag for z in pv["z"]], kind="stable"):
            z = pv["z"][i]
            if groups and abs(z - pv["z"][groups[-1][0]]) <= 0.01 * omega:
                groups[-1].append(i)
            else:
                groups.append([i])
        new_z, new_v = list(pv["z"]), list(pv["v0"])
        for g in groups:
            zs = [pv["z"][i] for i in g]
            v0 = pv["v0"][g[0]]
            if v0 is not None and v0.size != 2 * Jc.shape[0]:
                v0 = None
            shift = _Shift(Jc, D1, D2, complex(np.mean(zs)))
            vals, v = shift.nearest(min(2 + 2 * len(g), K_MAX), v0)
            n_shifts += 1
            if vals is None:
                return None
            vals = np.array([complex(x.real, abs(x.imag)) for x in vals])
            for i, z in zip(g, zs):
                z1 = vals[np.argmin(np.abs(vals - z))]   # (a double exponent: its nearest copy)
                if z1.imag > top + 1e-9 * omega:
                    return None                          # the follower left the strip
                drift = max(drift, abs(z1.real - z.real))
                new_z[i], new_v[i] = z1, v
            found.extend(vals)
        pv["drift"] += drift
        strip = np.array([x for x in found if x.imag <= top + 1e-9 * omega])
        rho = float(strip.real.max())
        if pv["below"] + pv["drift"] >= rho or rho >= 0:
            return None
        pv.update(z=new_z, v0=new_v, omega=omega, sign=sign)
        ex = _sorted(list(strip), top, 1e-9 * omega)
        c = ex[0]
        return HillSpectrum(rho, complex(c.real, abs(c.imag)), ex, True, float("nan"), "tracked",
                            n_shifts, f"followed {len(new_z)} exponents from the last covering "
                            f"(drift {pv['drift']:.3g} 1/s; the best untracked one had "
                            f"{pv['below']:.6g} 1/s)")


def stability_record(residual, name="max_real_floquet", method="auto", track=False,
                     lti=True) -> Record:
    """Record of the largest real part of the selected Floquet exponents (1/s): negative means
    stable (:func:`is_stable` reads it with its tolerance relative to omega); NaN where the
    sparse method did not converge (not known to be stable).  ``method`` as in
    :func:`hill_exponents` ("auto": dense for small systems, sparse shift-invert above
    :data:`DENSE_MAX` unknowns; each point starts from the previous point's shifts); ``lti``
    as there (stuck points exactly from the modal problems).

    ``track=False`` (the default) covers every sparse point that is not time invariant.
    ``track=True`` (sparse points only) is a faster **heuristic, not a certificate**: after a
    full covering, whose band reaches
    :data:`TRACK_DEPTH` |max_real| below max_real, the rightmost exponents of that certified set
    (at most :data:`TRACK_MAX`, Im >= 0) are followed to the next points, one shift-invert run
    (k = 4, or 2 + 2 per follower for followers within omega/100 of each other) at their last
    positions, the record being the largest real part found.  It assumes that no exponent
    came up from below: the best exponent not followed had the real part b at the covering, and
    none is assumed to move faster than the fastest follower, so while b plus the followers'
    accumulated drift (the largest change of a follower's real part, summed over the points)
    stays below the record, none is taken to have overtaken.  That assumption can fail: a
    review found 26 of 79 points of a converged trace reported stable while unstable (two
    identical negatively damped Jenkins oscillators and a linear mode: the followed linear
    exponent never drifts, and a double real pair crossing 0 together leaves sign det J
    unchanged; the tuned disk has such double modes).  A full covering is redone
    when that fails, when det J changes sign (a real exponent crosses 0: folds, branch points;
    sparse LU of J), when a follower leaves the strip, at every unstable or unconverged point,
    at the first point after a time-invariant one, and when the record is not called at the next
    point of a trace (omega jumped by more than 5 %).
    ``record.counts`` counts the points by how they were computed ("dense", "lti", "full",
    "tracked")."""
    _check_method(method)
    if track not in (True, False):
        raise ValueError(f"track = {track!r} is not allowed; allowed True or False")
    tracker = _Tracker(residual, method, bool(lti))
    last = {}

    @limit_blas
    def fn(X, omega, p):
        if track:
            return tracker.spectrum(X, float(omega), p).max_real
        spec = hill_exponents(residual, X, omega, p, method=method, hint=last.get("centres"),
                              lti=lti)
        last["centres"] = spec.centres
        tracker.counts[{"dense": "dense", "lti": "lti"}.get(spec.method, "full")] += 1
        return spec.max_real

    rec = Record(name, fn, response=False)          # not a measure for peak()
    rec.counts = tracker.counts
    return rec


EVENT_KINDS = ("fold", "branch_point", "neimark_sacker", "period_doubling")
"""Kinds of :class:`StabilityEvent`: ``fold`` the frequency turns (a real exponent crosses 0
there), ``branch_point`` a real exponent crosses 0 where the frequency does not turn,
``neimark_sacker`` a complex pair crosses the imaginary axis (0 < |Im| < omega/2: a
quasi-periodic branch is born), ``period_doubling`` an exponent with Im = omega/2 crosses (a
Floquet multiplier -1)."""


@dataclass(frozen=True)
class StabilityEvent:
    """A fold or a change of stability along a branch, located between its points."""

    kind: str
    """One of :data:`EVENT_KINDS`."""
    f_hz: float
    """Frequency of the event, Hz (interpolated between the points)."""
    index: int
    """A fold: the point where the frequency turns (between points index-1 and index+1); a
    stability change: it lies between points index and index+1."""
    exponent: complex = complex("nan")
    """The critical exponent on the unstable side, 1/s (Im >= 0; NaN for a fold of a
    branch without the stability record)."""

    def as_dict(self) -> dict:
        """JSON-ready: kind, f_hz, index, and the exponent as [real, imag] (or None)."""
        e = self.exponent
        return {"kind": self.kind, "f_hz": float(self.f_hz), "index": int(self.index),
                "exponent": None if np.isnan(e) else [float(e.real), float(e.imag)]}


def _fold_frequency(branch, i):
    """The turning frequency near point i: the vertex of the parabola omega(s) through the
    points i-1, i, i+1 (rad/s), kept within their range."""
    s, w = branch.s[i - 1:i + 2], branch.omega[i - 1:i + 2]
    a, b, _ = np.polyfit(s - s[1], w, 2)
    if a == 0:
        return float(w[1])
    s_star = float(np.clip(-b / (2 * a), s[0] - s[1], s[2] - s[1]))
    return float(np.polyval(np.polyfit(s - s[1], w, 2), s_star))


def stability_events(branch, problem=None, record="max_real_floquet", method="auto"):
    """Folds and stability changes along a traced branch, as a list of
    :class:`StabilityEvent` sorted along the branch.

    Folds come from the frequency turning (:func:`folds`), at the vertex of the parabola
    omega(s) through the three points around the turn.  With the stability record (``record``,
    from :func:`stability_record`) every change of sign of the largest real part between two
    points that is not a fold's own (a real exponent crosses 0 at a fold) is located by linear
    interpolation of that real part along the arc length, and classified by the critical
    exponent on the unstable side, recomputed with ``method`` on the residual of ``problem``
    (an :class:`~casadi_hbm.continuation.FRFProblem` or an HBM residual; default
    ``branch.problem``): real (Im ~ 0) a ``branch_point``, Im ~ omega/2 ``period_doubling``,
    otherwise ``neimark_sacker``.  Points where the record is NaN (not converged) bound no
    event."""
    if not hasattr(branch, "omega") or not hasattr(branch, "records"):
        raise ValueError(f"branch must be a Branch, got {type(branch).__name__}")
    _check_method(method)
    events = [StabilityEvent("fold", _fold_frequency(branch, i) / (2 * np.pi), i)
              for i in folds(branch)]
    fold_at = {e.index for e in events}
    if record in branch.records:
        re = np.asarray(branch.records[record], dtype=float)
        if re.ndim != 1:
            raise ValueError(f"record {record!r} is not the scalar stability record")
        st = re < 1e-9 * branch.omega
        residual = None
        for i in range(branch.n_points - 1):
            if not (np.isfinite(re[i]) and np.isfinite(re[i + 1])) or st[i] == st[i + 1]:
                continue
            if fold_at & {i - 1, i, i + 1, i + 2}:
                continue                       # the fold's own real exponent
            if residual is None:
                residual = _residual_of(problem if problem is not None else branch.problem)
            j = i if not st[i] else i + 1      # the unstable side
            spec = hill_exponents(residual, branch.X[j], branch.omega[j], _params(
                problem if problem is not None else branch.problem, branch, residual),
                method=method)
            if not spec.converged:
                continue
            crit, w = spec.critical, branch.omega[j]
            if abs(crit.imag) <= 1e-6 * w:
                kind = "branch_point"
            elif abs(abs(crit.imag) - w / 2) <= 1e-6 * w:
                kind = "period_doubling"
            else:
                kind = "neimark_sacker"
            a = re[i] / (re[i] - re[i + 1])          # zero of the linear interpolant
            w_ev = branch.omega[i] + a * (branch.omega[i + 1] - branch.omega[i])
            events.append(StabilityEvent(kind, float(w_ev / (2 * np.pi)), i, crit))
    return sorted(events, key=lambda e: e.index)


def _residual_of(problem):
    if problem is None:
        raise ValueError("problem is needed to classify a stability change (the branch has "
                         "none: it was loaded from a file); pass the FRFProblem or the residual")
    full = getattr(problem, "full", None)
    if full is not None:
        return full
    if hasattr(problem, "evaluate") and hasattr(problem, "layout"):
        return problem
    raise ValueError(f"problem must be an FRFProblem or an HBM residual, got "
                     f"{type(problem).__name__}")


def _params(problem, branch, residual):
    p = getattr(problem, "p", None)
    if p is not None and not callable(p):
        return np.asarray(p, float)
    names = residual.system.param_names
    bp = branch.meta.get("p")
    if bp and all(n in bp for n in names):
        return np.array([bp[n] for n in names], float)
    return residual.system.p()


def is_stable(branch, record="max_real_floquet", tol=1e-9):
    """Boolean per point from a branch carrying the stability record (False where the record
    is NaN: not known to be stable)."""
    re = np.asarray(branch.records[record])
    return re < tol * branch.omega


def folds(branch):
    """Indices i where the frequency turns back between points i-1, i, i+1 (turning points)."""
    dw = np.diff(branch.omega)
    s = np.sign(dw)
    return [int(i + 1) for i in range(len(s) - 1) if s[i] != 0 and s[i + 1] != 0 and s[i] != s[i + 1]]
