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
  63-point trace with the stability record took 125 s against 3.6-5.1 s without it.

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
against the dense selection at stable and unstable points (tests/test_stability.py).

For friction contacts the linearisation is that of the AFT force map, as in every HBM
stability analysis of hysteretic elements; the time integration (timesim.py) is the
independent check.
"""
from __future__ import annotations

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
                   hint=None) -> HillSpectrum:
    """The Floquet exponents of the strip ``|Im| <= omega/2`` that decide stability, as a
    :class:`HillSpectrum`.

    ``method``: "dense" (every Hill eigenvalue, :func:`floquet_exponents`), "sparse"
    (shift-invert Arnoldi covering the band, module docstring) or "auto" (dense up to
    :data:`DENSE_MAX` unknowns).  Sparse settings: ``k`` eigenvalues per shift (doubled where
    a cluster makes the disks small, up to 64), ``reach`` the right end of the searched band
    of real parts, 1/s (default ``max(-max_real, 2 max_real, 1e-3 omega)``: at least as far
    right of the axis as the exponents are left of it), ``max_shifts`` the budget of
    shift-invert runs before the result is reported as not converged, ``hint`` the shifts of a
    neighbouring point (``HillSpectrum.centres``) to start from."""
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
    return _sparse_spectrum(residual, J, omega, k, reach, max_shifts, hint)


def _dense_spectrum(residual, J, omega):
    lam = _dense_selection(residual, J, omega)
    lam = lam[np.argsort(-lam.real, kind="stable")]
    c = lam[0]
    return HillSpectrum(float(c.real), complex(c.real, abs(c.imag)), lam, True, np.inf,
                        "dense", 0, "dense companion eigenproblem")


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


def _sparse_spectrum(residual, J, omega, k, reach, max_shifts, hint):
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
        return rho, max(right, rho + 1e-12 * omega)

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


def stability_record(residual, name="max_real_floquet", method="auto") -> Record:
    """Record of the largest real part of the selected Floquet exponents (1/s): negative means
    stable (:func:`is_stable` reads it with its tolerance relative to omega); NaN where the
    sparse method did not converge (not known to be stable).  ``method`` as in
    :func:`hill_exponents` ("auto": dense for small systems, sparse shift-invert above
    :data:`DENSE_MAX` unknowns; each point starts from the previous point's shifts)."""
    _check_method(method)
    last = {}

    def fn(X, omega, p):
        spec = hill_exponents(residual, X, omega, p, method=method,
                              hint=last.get("centres"))
        last["centres"] = spec.centres
        return spec.max_real

    return Record(name, fn)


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
