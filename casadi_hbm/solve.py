"""Newton's method at a fixed frequency on the sparse HBM Jacobian."""
from __future__ import annotations

from dataclasses import dataclass, field, replace

import threading
import weakref

import numpy as np
import scipy.linalg as sla
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from . import harmonics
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


SPARSE_PIVOT_THRESH = 0.1
"""SuperLU's threshold for keeping the diagonal pivot in the natural ordering (the bordered
continuation matrix's since it was measured there: strict partial pivoting, 1.0, grew the factor
8x near resonance at 120 sectors and fills more)."""

NATURAL_FILL_RATIO = 4.0
""":func:`sparse_lu` keeps the natural ordering of a pattern at once if its factor holds at most
this many times the non-zeros of the matrix (full bladed disk: 1.6x at Nh = 7, 2.2x at Nh = 31);
otherwise it compares with COLAMD (:data:`NATURAL_FILL_MAX`)."""

NATURAL_FILL_MAX = 1.5
""":func:`sparse_lu` keeps the natural ordering of a pattern that fills more than
:data:`NATURAL_FILL_RATIO` while its fill (nnz L + U) is at most this many times COLAMD's
(SuperLU's default, strict pivoting)."""

_ORDERING = {}
"""Sparsity pattern key -> the ordering :func:`sparse_lu` chose for it (a few patterns kept)."""
_ORDERING_MAX = 8
_ORDERING_LOCK = threading.Lock()


def _pattern_key(A):
    return (A.shape[0], A.indices.size, hash(A.indptr.tobytes()), hash(A.indices.tobytes()))


def _natural(A):
    return spla.splu(A, permc_spec="NATURAL", diag_pivot_thresh=SPARSE_PIVOT_THRESH)


def _choose(A):
    """(ordering, its factor of A) for A's pattern, chosen on the first matrix of a pattern."""
    key = _pattern_key(A)
    how = _ORDERING.get(key)
    if how is not None:
        return how, None
    fill = lambda lu: lu.L.nnz + lu.U.nnz                       # noqa: E731
    nat, col = _natural(A), None
    if fill(nat) > NATURAL_FILL_RATIO * max(A.nnz, 1):
        col = spla.splu(A)
    how = "NATURAL" if col is None or fill(nat) <= NATURAL_FILL_MAX * fill(col) else "COLAMD"
    with _ORDERING_LOCK:                   # studies may solve in threads: one writer at a time
        while len(_ORDERING) >= _ORDERING_MAX:
            _ORDERING.pop(next(iter(_ORDERING)))
        _ORDERING[key] = how
    return how, (nat if how == "NATURAL" else col)


def lu_ordering(A) -> str:
    """The ordering :func:`sparse_lu` factors matrices of A's sparsity pattern with:
    ``"NATURAL"`` (threshold pivoting) or ``"COLAMD"`` (chosen on the first one it sees)."""
    return _choose(sp.csc_matrix(A))[0]


def sparse_lu(A):
    """LU of a square scipy sparse matrix by SuperLU (``splu``); returns the solve
    ``b -> A^-1 b``.  The ordering is chosen once per sparsity pattern, on the first matrix of
    the pattern: the natural ordering (threshold pivoting, :data:`SPARSE_PIVOT_THRESH`) if its
    factor is sparse (:data:`NATURAL_FILL_RATIO`), else the sparser of it and COLAMD (strict
    partial pivoting, splu's default; natural kept within :data:`NATURAL_FILL_MAX`, both
    factored that once); later matrices of that pattern (every further Newton step) are
    factored the chosen way only.  Why: the DOF-major unknowns (harmonics.py) make the HBM Jacobian
    banded, and SuperLU's supernodes are then faster in the natural order than in any
    fill-reducing one, even one with less fill (full bladed disk, interleaved, minimum of
    repeats: Nh = 7, 1800 unknowns, natural 0.52x COLAMD's time at 0.77x its fill, minimum
    degree on A^T + A 0.78x at 0.67x the fill; Nh = 31, 7560 unknowns, natural 0.91x at 0.92x,
    minimum degree 3.2x at 1.6x; the bordered continuation matrix likewise: natural 1x, a
    precomputed minimum-degree or COLAMD ordering 2.1x / 2.5x at 0.88x / 0.91x the fill at
    Nh = 7, 3.9x / 2.2x at Nh = 31), while a system numbered without locality keeps COLAMD.
    Raises ``RuntimeError`` if A is singular."""
    A = sp.csc_matrix(A)
    how, lu = _choose(A)
    if lu is None:
        lu = _natural(A) if how == "NATURAL" else spla.splu(A)
    return lu.solve


KRYLOV_MIN = 1000
"""Dense Newton matrices from this many unknowns (the condensed interface of a reduced finite-
element sector: ``nc (2Nh+1)``, e.g. 225 contact coordinates at Nh = 7 give 3375) are solved by
:class:`ReusedLU`: GMRES preconditioned with the LU of an earlier matrix of the same trace, a
new LU only when GMRES stalls.  Smaller ones (the bladed disk's) keep one LU per step."""

KRYLOV_MAXITER = 30
"""GMRES iterations before :class:`ReusedLU` gives up on its old factor and refactors (each
iteration costs two dense matrix-vector products, ~1/n of an LU)."""

KRYLOV_RTOL = 1e-11
"""Relative residual ``||A x - b|| / ||b||`` a GMRES solve must reach (checked on the true
residual): far below the Newton tolerance, so the steps are Newton's."""


def gmres(A, b, psolve, rtol=KRYLOV_RTOL, maxiter=KRYLOV_MAXITER):
    """Right-preconditioned GMRES for dense A: ``(x, iterations)`` with ``||A x - b|| <= rtol
    ||b||`` (the true residual), or ``(None, iterations)`` if ``maxiter`` iterations do not
    reach it.  ``psolve`` applies the preconditioner's inverse (an LU solve of a nearby
    matrix)."""
    beta = float(np.linalg.norm(b))
    n = b.size
    if beta == 0.0:
        return np.zeros(n), 0
    V = np.empty((maxiter + 1, n))
    Z = np.empty((maxiter, n))
    H = np.zeros((maxiter + 1, maxiter))
    V[0] = b / beta
    g = np.zeros(maxiter + 1)
    g[0] = beta
    for j in range(maxiter):
        Z[j] = psolve(V[j])
        w = A @ Z[j]
        for i in range(j + 1):                       # modified Gram-Schmidt, twice
            H[i, j] = V[i] @ w
            w -= H[i, j] * V[i]
        for i in range(j + 1):
            c = V[i] @ w
            H[i, j] += c
            w -= c * V[i]
        H[j + 1, j] = float(np.linalg.norm(w))
        if H[j + 1, j] > 0:
            V[j + 1] = w / H[j + 1, j]
        y, *_ = np.linalg.lstsq(H[:j + 2, :j + 1], g[:j + 2], rcond=None)
        est = float(np.linalg.norm(H[:j + 2, :j + 1] @ y - g[:j + 2]))
        if est <= 0.5 * rtol * beta or H[j + 1, j] == 0.0:
            x = Z[:j + 1].T @ y
            if np.linalg.norm(A @ x - b) <= rtol * beta:
                return x, j + 1
    return None, maxiter


class ReusedLU:
    """Solves with a sequence of nearby dense matrices (the Newton and tangent matrices of one
    trace): GMRES (:func:`gmres`) preconditioned with the LU of the last matrix it factored,
    which is refactored when GMRES does not converge in :data:`KRYLOV_MAXITER` iterations.
    ``factorizations`` and ``krylov_iterations`` count the work."""

    def __init__(self):
        self.solve = None
        self.factorizations = 0
        self.krylov_iterations = 0

    def __call__(self, A, b):
        if self.solve is not None and self.solve.n == A.shape[0]:
            x, k = gmres(A, b, self.solve)
            self.krylov_iterations += k
            if x is not None:
                return x
        solve = dense_lu(A)
        solve.n = A.shape[0]
        self.solve = solve
        self.factorizations += 1
        return solve(b)


def lin_solve(J, b):
    """Solve J x = b for sparse J (dense LU when small, :func:`sparse_lu` otherwise).

    Returns None if J is singular."""
    try:
        if J.shape[0] <= DENSE_UNKNOWNS or not sp.issparse(J):
            Jd = J.toarray() if sp.issparse(J) else np.asarray(J, dtype=float)
            return dense_lu(Jd)(b)
        return sparse_lu(J)(b)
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
    start: str = "given"
    """Where the Newton iterate that gave x started (:data:`STARTS`): ``"given"`` (the caller's
    x0), ``"linear"``, ``"bonded"`` or ``"harmonics"`` (:func:`solve_at`)."""
    attempts: tuple = ()
    """The starts :func:`solve_at` tried, in order: ``(start, status, iterations)`` each (empty
    for a bare :func:`newton`)."""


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


# -- the start of a fixed-frequency solve ------------------------------------------------------
STARTS = ("given", "linear", "bonded", "harmonics")
"""The starts of :func:`solve_at`: the caller's ``x0``; the frictionless linear solution (every
contact removed); the bonded linear solution (every contact replaced by its stick stiffness:
exact while the contacts stick all period); the solution at fewer harmonics, padded with zeros
(a continuation in the harmonic count, each coarser solve started the same way)."""

AUTO_STARTS = ("linear", "bonded", "harmonics")
"""The starts tried, in order, when no ``x0`` is given."""

START_MAX_ITER = 12
"""Newton iterations a linear start gets while another start is left to try.  Measured on the
Table 1 disk (cyclic, Nt = 8 (Nh + 1), N0 = 600-3000 N, A0 = 0-1000 N, 545/550/556 Hz): from the
frictionless start Newton converges in 1-10 iterations up to Nh = 7 and in up to 24 at Nh = 15,
wanders 17-38 iterations at Nh = 31 near 550 Hz and fails from Nh = 27 on at 545 Hz and 600 or
1100 N, where the contact sticks all period and the bonded start is exact (0 iterations).  The
other starts get the caller's ``max_iter``; if every start fails, the frictionless one is run
once more with ``max_iter`` (what solve_at did before it had other starts)."""

START_PROBE_ITER = 4
"""Iterations from the frictionless start before the bonded start is looked at (one residual
evaluation): if the bonded start's residual is smaller than the iterate's, Newton goes on from
the bonded start, else from the iterate (to :data:`START_MAX_ITER` in all)."""

COARSE_NH_MAX = 7
"""The harmonic start halves Nh down to this count and then on (:func:`coarse_nh`); from the
frictionless start Newton converges in at most 10 iterations up to Nh = 7 on the disk."""


def coordinate_stiffnesses(system, p) -> np.ndarray:
    """The stick stiffness of each contact coordinate (the rows of ``system.contact_matrix()``):
    the law's ``bonded_stiffness(values)`` (a number, or one per coordinate) or its parameter
    ``kx``, else 0 (a law with neither is taken as free, e.g. an open gap); for the bands in
    which the linear resonances lie, frictionless .. bonded."""
    from .laws import get_law
    out = []
    for i, c in enumerate(system.contacts):
        law = get_law(c.law)
        vals = dict(zip(law.params, system.contact_law_values(p, i)))
        hook = getattr(law, "bonded_stiffness", None)
        k = hook(vals) if callable(hook) else vals.get("kx", 0.0)
        k = np.broadcast_to(np.asarray(0.0 if k is None else k, dtype=float), (law.ncoord,))
        out.append(np.where(np.isfinite(k), k, 0.0))
    return np.concatenate(out) if out else np.zeros(0)


def bonded_stiffness(system, p) -> float | None:
    """The one stick stiffness of the bonded linear start: each contact's law gives it by a
    method ``bonded_stiffness(values)`` (values: the contact's parameters by name), or else its
    parameter ``kx``; None if a contact's law has neither (the bonded start is then skipped) or
    the system has no contacts.  A hook may return one stiffness per coordinate of its
    contact (each counts in the mean); the bonded start itself bonds each coordinate with its
    own (:func:`coordinate_stiffnesses`)."""
    from .laws import get_law
    if not system.contacts:
        return None
    ks = []
    for i, c in enumerate(system.contacts):
        law = get_law(c.law)
        vals = dict(zip(law.params, system.contact_law_values(p, i)))
        hook = getattr(law, "bonded_stiffness", None)
        if callable(hook):
            k = hook(vals)
        elif "kx" in vals:
            k = vals["kx"]
        else:
            return None
        if k is None:
            return None
        k = np.broadcast_to(np.asarray(k, dtype=float), (law.ncoord,))   # one per coordinate
        if not np.all(np.isfinite(k)):
            return None
        ks.extend(float(v) for v in k)
    return float(np.mean(ks))


_COARSE = weakref.WeakKeyDictionary()
"""residual -> {nh: the same residual with nh harmonics} (built once for the harmonic start)."""


def coarse_residual(residual, nh: int):
    """``residual`` with ``nh`` harmonics (same system, Nt, law smoothing, Jacobian mode and,
    for a condensed residual, receptance method), built once and kept while ``residual`` lives;
    None for a residual type this cannot rebuild (the harmonic start is then skipped)."""
    from .condense import CondensedResidual
    from .residual import HBMResidual
    cache = _COARSE.setdefault(residual, {})
    if nh in cache:
        return cache[nh]
    full = residual.full if isinstance(residual, CondensedResidual) else residual
    if type(full) is not HBMResidual:
        return None
    # the coarse set: the residual's own harmonics up to nh (a forced harmonic above nh
    # would be refused: no harmonic start then)
    hs = [h for h in full.layout.harmonics if h <= nh]
    if not any(h >= 1 for h in hs) or any(f.harmonic > nh for f in full.system.forcing):
        return None
    res = HBMResidual(full.system, nt=full.layout.nt, eps=full.eps, harmonics=hs,
                      periods=full.periods, jacobian=full.jacobian_mode)
    if isinstance(residual, CondensedResidual):
        res = CondensedResidual(res, method=residual.method)
    cache[nh] = res
    return res


def coarse_nh(nh: int) -> int | None:
    """The harmonic count the harmonic start solves first: half of Nh, but not below
    :data:`COARSE_NH_MAX` while Nh is above it (63 -> 31 -> 15 -> 7 -> 3 -> 1, 29 -> 14 -> 7);
    None for Nh = 1."""
    if nh <= 1:
        return None
    return nh // 2 if nh <= COARSE_NH_MAX else max(nh // 2, COARSE_NH_MAX)


_LABELS = {"given": "the given x0", "linear": "the frictionless linear start",
           "bonded": "the bonded linear start"}


@limit_blas
def solve_at(residual, omega, p, x0=None, tol=1e-9, max_iter=50, starts=None) -> NewtonResult:
    """Periodic solution at a fixed angular frequency ``omega`` (rad/s, i.e. 2 pi f_hz; unlike
    ``trace_frf``, which takes Hz) by Newton.  Tolerance relative to ||Fe||_2.

    ``starts``: the starts tried in order until one converges (:data:`STARTS`); default
    ``("given",)`` when ``x0`` is given (one Newton from x0, as a continuation step needs) and
    :data:`AUTO_STARTS` otherwise: the frictionless linear solution; the bonded linear solution
    (skipped for a law without a stick stiffness, :func:`bonded_stiffness`); the solution at
    fewer harmonics (:func:`coarse_nh`, :func:`coarse_residual`; itself solved by these starts)
    padded with zeros.  While another start is left, a linear start gets
    :data:`START_MAX_ITER` iterations (the frictionless one looks at the bonded start after
    :data:`START_PROBE_ITER`); if every start fails, the frictionless one is run again with
    ``max_iter``.  A frictionless start that converges within :data:`START_PROBE_ITER`
    iterations costs what it did alone (two residual evaluations more if it takes longer).

    The result says which start gave it (``start``), every start tried (``attempts``, those of
    the coarser solves prefixed ``Nh=<n>:``) and, in ``message``, the starts that failed before
    ("converged from the bonded linear start (the frictionless linear start: ...)");
    ``iterations``, ``nfev`` and ``nfact`` count the work of all starts (the coarser residuals'
    too).  If none converges, it is the failed last attempt, ``success`` False, its message
    naming every start's failure.

    No unit check here: a single frequency cannot tell rad/s from Hz (a quasi-static or
    off-resonance solve is legitimate anywhere)."""
    omega = check_real("omega", omega, lo=0, lo_open=True)
    p = check_array("p", p, shape=(len(residual.system.params),))
    max_iter = check_int("max_iter", max_iter, lo=1)
    if starts is None:
        starts = ("given",) if x0 is not None else AUTO_STARTS
    starts = tuple(starts)
    bad = [s for s in starts if s not in STARTS]
    if bad or not starts:
        raise ValueError(f"starts = {starts!r} is not allowed; allowed a non-empty sequence of "
                         f"{STARTS}")
    if "given" in starts:
        if x0 is None:
            raise ValueError("starts has 'given' but no x0 is given")
        x0 = check_array("x0", x0, shape=(residual.nx,))
    scale = max(np.linalg.norm(residual.excitation(p)), 1e-300)

    def fj(x):
        R, J, _ = residual.evaluate(x, omega, p)
        return R, J

    # the starts that apply here, each a function giving (x0, label) or None (skipped)
    def given():
        return x0, _LABELS["given"]

    def linear():
        try:
            return residual.linear_solution(omega, p), _LABELS["linear"]
        except np.linalg.LinAlgError as e:        # a structure its contacts alone hold
            failed.append(f"{_LABELS['linear']}: {e}")
            return None

    def bonded():
        if bonded_stiffness(residual.system, p) is None:
            return None
        k = coordinate_stiffnesses(residual.system, p)        # each coordinate its own
        return residual.linear_solution(omega, p, kx_bonded=k), _LABELS["bonded"]

    work = [0, 0, 0]                              # iterations, nfev, nfact of all starts

    def harmonic():
        nh = residual.layout.nh
        nc = coarse_nh(nh)
        if nc is None:
            return None
        lo = coarse_residual(residual, nc)
        if lo is None:
            return None
        sol = solve_at(lo, omega, p, tol=tol, max_iter=max_iter)
        tried.extend((f"Nh={nc}:{a}", st, it) for a, st, it in sol.attempts)
        work[0] += sol.iterations
        work[1] += sol.nfev
        work[2] += sol.nfact
        label = f"the Nh = {nc} solution ({sol.start} start there)"
        if not sol.success:
            failed.append(f"{label}: {sol.message}")
            return None
        return harmonics.transfer(sol.x, lo.layout, residual.layout), label

    make = {"given": given, "linear": linear, "bonded": bonded, "harmonics": harmonic}
    tried, failed, made = [], [], {}

    def run(name, xs, iters):
        sol = newton(fj, xs, r_scale=scale, tol=tol, max_iter=iters)
        work[0] += sol.iterations
        work[1] += sol.nfev
        work[2] += sol.nfact
        tried.append((name, sol.status, sol.iterations))
        return sol

    def done(sol, name, label):
        msg = f"converged from {label} ({'; '.join(failed)})" if failed else sol.message
        return replace(sol, start=name, attempts=tuple(tried), message=msg,
                       iterations=work[0], nfev=work[1], nfact=work[2])

    plan = list(starts)
    retry = len(plan) > 1 and "linear" in plan and plan[-1] != "linear"
    out = None
    while plan:
        name = plan.pop(0)
        start = made.pop(name) if name in made else make[name]()
        if start is None:
            continue
        xs, label = start
        more = bool(plan) or retry
        if not (more and name in ("linear", "bonded")):
            out = run(name, xs, max_iter)
        elif name == "linear" and "bonded" in plan and START_PROBE_ITER < START_MAX_ITER:
            # a few iterations, then on with whichever is nearer: this iterate or the bonded start
            out = run(name, xs, min(max_iter, START_PROBE_ITER))
            if not out.success and out.status == "max_iter" and max_iter > START_PROBE_ITER:
                made["bonded"] = b = bonded()
                nb = np.inf
                if b is not None:
                    nb = np.linalg.norm(fj(b[0])[0]) / scale
                    work[1] += 1
                if nb < out.residual_norm:
                    plan.remove("bonded")
                    plan.insert(0, "bonded")
                else:
                    out = run(name, out.x, min(max_iter, START_MAX_ITER) - START_PROBE_ITER)
        else:
            out = run(name, xs, min(max_iter, START_MAX_ITER))
        if out.success:
            return done(out, name, label)
        failed.append(f"{label}: {out.message}")
    lin = linear() if retry else None
    if lin is not None:                           # the frictionless start again, at max_iter
        xs, label = lin
        out = run("linear", xs, max_iter)
        if out.success:
            return done(out, "linear", label + f" with {max_iter} iterations")
        failed.append(f"{label} with {max_iter} iterations: {out.message}")
    if out is None:                               # no start applied: Newton from rest
        out = run("rest", np.zeros(residual.nx), max_iter)
        if out.success:
            return done(out, "rest", "rest")
        failed.append(f"rest: {out.message}")
    msg = failed[0].split(": ", 1)[1] if len(failed) == 1 else \
        "no start converged: " + "; ".join(failed)
    return replace(out, start=tried[-1][0], attempts=tuple(tried), message=msg,
                   iterations=work[0], nfev=work[1], nfact=work[2])
