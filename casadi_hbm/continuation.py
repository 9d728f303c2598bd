"""Frequency-response continuation as problem / algorithm / options / result.

- :class:`FRFProblem`: what is traced -- a residual at parameters ``p`` over a frequency range
  (Hz), the records evaluated at every point, the response measure, a start guess; checked
  once when it is made.
- The algorithms, objects with ``solve(problem) -> Branch``: :class:`PseudoArclength`
  (default: Hermite/tangent predictor, hyperplane corrector, adaptive step) and
  :class:`ArcLengthLagrange`, the paper's arc-length method (Section 2, Eqs. 9-16: a sphere
  corrector and a Lagrange extrapolation predictor; ``solver="paper"``).
- :class:`ContinuationOptions`: the options, validated once.
- The result: a :class:`~casadi_hbm.results.Branch`, plain data (peak refinement is
  :func:`casadi_hbm.peaks.refine_peak`, a function of the branch and the problem).

:func:`trace_frf` is the front door for all of them, and :class:`Tracer` the former interface.

Both algorithms work on the scaled unknown ``y = [X / x_scale, (omega - omega_start) /
omega_scale]`` (:class:`BorderedCorrector`) so that neither the displacements (~1e-6 m) nor the
frequency (~3e3 rad/s) dominates the arc length (the offset keeps the frequency's rounding at
eps * |range|, not eps * omega): ``omega_scale = |omega_end - omega_start|`` (the whole range
is one unit of arc) and ``x_scale = ||X_start||_2`` (the response at the start is one unit;
for condensed unknowns the larger of that and the frictionless contact motion at the start).
The residual is normalised by ``||Fe||_2``; a point is accepted when ``||R||_2 / ||Fe||_2 <=
tol``.  Every Newton iteration is :func:`casadi_hbm.solve.newton` (the bordered system is one
more ``fun_jac``).
"""
from __future__ import annotations

import sys
import time
from dataclasses import asdict, dataclass

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from ._threads import limit_blas
from ._validate import check_array, check_int, check_real
from .condense import condense
from .records import Record, default_records
from .results import Branch, utc_now, versions
from .solve import (AUTO_STARTS, DENSE_UNKNOWNS, KRYLOV_MIN, ReusedLU, coordinate_stiffnesses,
                    dense_lu, newton, solve_at)


X_SCALE_CAP = 20.0
"""A condensed trace scales its contact coordinates by their frictionless motion at the start
frequency, at most this many times the first solution's norm.  Measured: the Table 1 disk's
ratio is 5 (545 Hz) to 10 (548 Hz), unchanged; the FE blade on its root joint (fe.blade_sector,
75 pairs) has 1.3e4, where the uncapped scale reduced the pseudo-arclength to a continuation in
frequency that stopped at the first fold (step_too_small at 309.04 Hz)."""


@dataclass(frozen=True)
class ContinuationOptions:
    """Options of the continuation (scaled arc-length units, see the module docstring)."""

    ds: float = 0.05
    """Initial step size."""
    ds_min: float = 1e-6
    """Smallest step; a step that fails below it ends the branch (status step_too_small)."""
    ds_max: float = 0.5
    """Largest step."""
    max_points: int = 5000
    """Most accepted points; reaching it ends the branch (status max_points)."""
    tol: float = 1e-9
    """Residual tolerance ||R||_2 / ||Fe||_2 (the paper's err = 1e-9, Eq. 14)."""
    max_newton: int = 12
    """Most Newton iterations per corrector."""
    max_domega: float = 0.02
    """Largest frequency advance of one step as a fraction of the range (resolution of the
    curve: at least 1/max_domega points across the range)."""
    x_scale: float | None = None
    """Scale of X in the arc length (default ||X_start||_2)."""
    progress: bool | None = None
    """Progress line on stderr: None = only on a terminal and after 1 s, False = never."""
    condense: bool | str = "auto"
    """Solve on the contact coordinates (condense.py): True, False, or "auto" (when the
    nonlinearity is local and the contacts are few against the DOFs)."""

    def __post_init__(self):
        check_real("ds_min", self.ds_min, lo=0, lo_open=True)
        check_real("ds_max", self.ds_max, lo=self.ds_min, hint="ds_max must be >= ds_min")
        check_real("ds", self.ds, lo=self.ds_min, hi=self.ds_max,
                   hint="need ds_min <= ds <= ds_max")
        check_int("max_points", self.max_points, lo=2)
        check_real("tol", self.tol, lo=0, lo_open=True, hi=1e-2)
        check_int("max_newton", self.max_newton, lo=1, hi=1000)
        check_real("max_domega", self.max_domega, lo=0, lo_open=True, hi=1.0)
        if self.x_scale is not None:
            check_real("x_scale", self.x_scale, lo=0, lo_open=True)
        if self.condense not in (True, False, "auto"):
            raise ValueError(f"condense = {self.condense!r} is not allowed; allowed True, False "
                             "or 'auto'")


class TangentPredictor:
    """Euler predictor ``y + ds*t`` along the tangent of the bordered system."""

    def __call__(self, ys, ts, ds):
        return ys[-1] + ds * ts[-1]


class SecantPredictor:
    """Secant predictor along the chord of the last two points (the tangent at the start)."""

    def __call__(self, ys, ts, ds):
        if len(ys) < 2:
            return ys[-1] + ds * ts[-1]
        d = ys[-1] - ys[-2]
        return ys[-1] + ds * d / np.linalg.norm(d)


def hermite(ya, yb, ta, tb, h, s):
    """The cubic Hermite curve through ya (arc 0, unit tangent ta) and yb (arc h, tb) at arc
    position s (s > h extrapolates)."""
    u = s / h
    return ((2 * u ** 3 - 3 * u ** 2 + 1) * ya + (u ** 3 - 2 * u ** 2 + u) * h * ta
            + (-2 * u ** 3 + 3 * u ** 2) * yb + (u ** 3 - u ** 2) * h * tb)


class HermitePredictor:
    """The default predictor: the cubic Hermite curve through the last two points and their
    tangents, extrapolated by ds along the arc, where it predicted the last point better than
    the tangent did (checked on the point before); else the tangent ``y + ds*t``
    (:class:`TangentPredictor`).

    Where the branch is smooth (off resonance) the cubic's error is O(ds^4) against the
    tangent's O(ds^2), and one Newton iteration converges where the tangent needed two; in a
    stick/slip band the one-sided tangents jump between the pieces of the branch, the cubic
    through them is no better, and the check falls back on the tangent.  Measured on the
    Table 1 disk (545-556 Hz, ``benchmarks``): cyclic Nh = 7, Nt = 270: 225 -> 201 R+J
    evaluations; Nh = 31, Nt = 1024: 606 -> 575; full model Nh = 7, Nt = 256: 228 -> 203.
    A step more than ``max_ratio`` times the last chord is predicted by the tangent (a cubic
    extrapolated far is wild)."""

    max_ratio = 3.0

    def __call__(self, ys, ts, ds):
        if len(ys) < 3:
            return ys[-1] + ds * ts[-1]
        h0 = float(np.linalg.norm(ys[-2] - ys[-3]))
        h1 = float(np.linalg.norm(ys[-1] - ys[-2]))
        if not (h0 > 0 and h1 > 0) or ds > self.max_ratio * h1:
            return ys[-1] + ds * ts[-1]
        # which predictor would have found the last point from the one before
        e_tan = np.linalg.norm(ys[-2] + h1 * ts[-2] - ys[-1])
        e_her = np.linalg.norm(hermite(ys[-3], ys[-2], ts[-3], ts[-2], h0, h0 + h1) - ys[-1])
        if not e_her < e_tan:
            return ys[-1] + ds * ts[-1]
        return hermite(ys[-2], ys[-1], ts[-2], ts[-1], h1, h1 + ds)


@dataclass(frozen=True)
class IterationStepRule:
    """Step adaptation from the Newton count: ``ds *= clip(target/iters, shrink, grow)``;
    a failed corrector halves the step."""

    target: int = 4
    grow: float = 2.0
    shrink: float = 0.5

    def after_success(self, ds, iterations):
        return ds * float(np.clip(self.target / max(iterations, 1), self.shrink, self.grow))

    def after_failure(self, ds):
        return 0.5 * ds


class TraceInterrupted(KeyboardInterrupt):
    """Ctrl-C (or SIGTERM under the CLI) during a trace: a KeyboardInterrupt, so that a loop of
    traces stops as Python code expects, that carries the points traced so far as ``branch``
    (status "interrupted"): ``except TraceInterrupted as e: e.branch.save(...)``."""

    def __init__(self, branch):
        super().__init__(branch.message)
        self.branch = branch


def caused_by_interrupt(exc: BaseException) -> bool:
    """True if ``exc`` is, or was raised from, a KeyboardInterrupt.  CasADi checks for signals
    inside its evaluations; when it swallows the KeyboardInterrupt that Ctrl-C raised there,
    Python reports "SystemError: ... returned a result with an exception set", caused by it."""
    seen = set()
    while exc is not None and id(exc) not in seen:
        if isinstance(exc, KeyboardInterrupt):
            return True
        seen.add(id(exc))
        exc = exc.__cause__ or exc.__context__
    return False




class _Progress:
    def __init__(self, enabled):
        self.enabled = sys.stderr.isatty() if enabled is None else bool(enabled)
        self.auto = enabled is None
        self.t0 = time.perf_counter()
        self.shown = False

    def __call__(self, n, f_hz, ds):
        if not self.enabled or (self.auto and time.perf_counter() - self.t0 < 1.0):
            return
        self.shown = True             # first: an interrupt during the write still ends the line
        sys.stderr.write(f"\r  points {n:5d}   f = {f_hz:10.4f} Hz   ds = {ds:9.3g}  ")
        sys.stderr.flush()

    def close(self):
        if self.shown:
            sys.stderr.write("\n")
            sys.stderr.flush()


def bordered_factor(Jy, row):
    """Factor [[Jx, jw], [row]] (Jy = (Jx, jw) from ``BorderedCorrector.evaluate``); returns
    its solve.

    Small or dense systems: one dense LU.  Large sparse ones: the bordered sparse matrix with
    natural ordering (DOF-major unknowns are banded; a fill-reducing ordering is spoilt by the
    dense border row, docs/design-notes.md) -- it stays regular at folds, where Jx alone is singular."""
    Jx, jw = Jy
    n = Jx.shape[0]
    if n + 1 <= DENSE_UNKNOWNS or not sp.issparse(Jx):
        return dense_lu(bordered_dense(Jy, row))
    # threshold pivoting (0.1) keeps the band: with strict partial pivoting the factor grew
    # 8x near resonance at 120 sectors (benchmarks/bench.py)
    lu = spla.splu(_bordered_csc(sp.csc_matrix(Jx), jw, row), permc_spec="NATURAL",
                   diag_pivot_thresh=0.1)
    return lu.solve


def bordered_dense(Jy, row) -> np.ndarray:
    """``[[Jx, jw], [row]]`` as a dense array."""
    Jx, jw = Jy
    n = Jx.shape[0]
    A = np.empty((n + 1, n + 1))
    A[:n, :n] = Jx.toarray() if sp.issparse(Jx) else Jx
    A[:n, n] = jw
    A[n] = row
    return A


_BORDER_PATTERN = {}


def _bordered_csc(Jx, jw, row):
    """[[Jx, jw], [row]] as CSC, by scattering the data into a pattern cached per Jx pattern
    (``scipy.sparse.bmat`` cost about as much as the LU itself on the 1800-unknown disk)."""
    n, ip, ix = Jx.shape[0], Jx.indptr, Jx.indices
    key = (n, ix.size, hash(ip.tobytes()), hash(ix.tobytes()))
    pat = _BORDER_PATTERN.get(key)
    if pat is None:
        counts = np.diff(ip) + 1                       # every column gains the border row
        nip = np.zeros(n + 2, dtype=np.int32)
        nip[1:n + 1] = np.cumsum(counts)
        nip[n + 1] = nip[n] + n + 1                    # the dense border column
        end = nip[1:n + 1] - 1
        keep = np.ones(nip[n], dtype=bool)
        keep[end] = False
        old = np.flatnonzero(keep)
        nind = np.empty(nip[n + 1], dtype=np.int32)
        nind[old] = ix
        nind[end] = n
        nind[nip[n]:] = np.arange(n + 1)
        _BORDER_PATTERN.clear()
        _BORDER_PATTERN[key] = pat = (nip, nind, old, end)
    nip, nind, old, end = pat
    data = np.empty(nind.size)
    data[old] = Jx.data
    data[end] = row[:n]
    data[nip[n]:nip[n] + n] = jw
    data[-1] = row[n]
    return sp.csc_matrix((data, nind, nip), shape=(n + 1, n + 1))



def lagrange(s, Y, s_new):
    """Lagrange extrapolation/interpolation of the points Y at arc positions s (Eq. 12)."""
    out = np.zeros_like(Y[0])
    for p_, (sp_, Yp) in enumerate(zip(s, Y)):
        L = 1.0
        for q, sq in enumerate(s):
            if q != p_:
                L *= (s_new - sq) / (sp_ - sq)
        out = out + L * Yp
    return out


@dataclass
class Counters:
    """Work of a trace (``Branch.meta["counters"]``): every residual evaluation with its
    Jacobian, every factorisation of a Newton or tangent matrix, every Newton iteration (of
    the rejected correctors too)."""

    residual_evaluations: int = 0
    factorizations: int = 0
    newton_iterations: int = 0
    krylov_iterations: int = 0
    """GMRES iterations of the large dense systems (solve.ReusedLU; 0 for the others)."""

    def add(self, result):
        """Add a :class:`~casadi_hbm.solve.NewtonResult`'s counters."""
        self.residual_evaluations += result.nfev
        self.factorizations += result.nfact
        self.newton_iterations += result.iterations

    def as_dict(self) -> dict:
        return asdict(self)


# -- the problem -------------------------------------------------------------------------------
def bind_records(full, records=None, measure=None):
    """(records bound to the full residual, name of the measure or None): ``records`` (default
    ``records.default_records``) with ``measure`` put first unless a record has its name;
    every one a :class:`Record`, their names distinct."""
    records = list(default_records(full) if records is None else records)
    for r in records + ([] if measure is None else [measure]):
        if not isinstance(r, Record):
            raise ValueError("records and measure must be casadi_hbm Record objects "
                             "(e.g. casadi_hbm.measure(...))")
    if measure is not None and all(r.name != measure.name for r in records):
        records.insert(0, measure)
    bound = [r.bind(full) for r in records]
    names = [r.name for r in bound]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise ValueError(f"records must have distinct names; repeated: {dup}")
    return bound, None if measure is None else measure.name


class FRFProblem:
    """A frequency response to trace: ``residual`` at parameters ``p`` from ``f_start_hz`` to
    ``f_end_hz`` (both in Hz, either direction), checked once here.

    ``records``: :class:`Record` objects evaluated at every accepted point on the full
    coefficients X (default ``records.default_records``: ``tip_amp_m`` if the system has a
    "tip" group, else ``amp_m``, and the hysteresis of contact 0); ``measure`` (a
    ``casadi_hbm.measure(...)`` or scalar Record) is added to them and becomes the branch's
    default measure (``meta["measure"]``, used by ``Branch.peak()``).  Records are bound to the
    full residual here (:attr:`records`).  ``x0``: starting guess at ``f_start_hz`` (full
    coefficients, or the solved residual's unknowns).  ``check_units``: refuse a range that is
    plainly angular frequencies passed as Hz (:func:`check_frequency_range`).

    ``residual`` may be a full or a condensed residual; the residual actually solved
    (:meth:`solved_residual`) follows the algorithm's ``options.condense`` and is built once
    per problem, so the branch's peak refinement reuses it."""

    def __init__(self, residual, p, f_start_hz, f_end_hz, *, measure=None, records=None,
                 x0=None, check_units=True):
        self.f_start_hz, self.f_end_hz = _check_range(f_start_hz, f_end_hz)
        self.residual = residual
        self.full = residual.full if getattr(residual, "condensed", False) else residual
        self.p = check_array("p", p, shape=(len(residual.system.params),))
        self.records, self.measure = bind_records(self.full, records, measure)
        """The records bound to the full residual; ``measure``: the name of the default
        measure (None: the first scalar record)."""
        self.x0 = x0
        self.r_scale = max(float(np.linalg.norm(residual.excitation(self.p))), 1e-300)
        """||Fe||_2, the scale of the residual."""
        if check_units:
            check_frequency_range(self.full, self.p, self.f_start_hz, self.f_end_hz)
        self._solved = {}

    @property
    def f_range_hz(self) -> tuple:
        return self.f_start_hz, self.f_end_hz

    def solved_residual(self, condense_mode="auto"):
        """The residual the algorithms solve: :func:`~casadi_hbm.condense.condense` of the
        problem's residual (True, False or "auto"), built once per problem and mode; True or
        False also find one that "auto" built."""
        if condense_mode in (True, False):
            for r in self._solved.values():
                if bool(getattr(r, "condensed", False)) is condense_mode:
                    return r
        if condense_mode not in self._solved:
            self._solved[condense_mode] = condense(self.residual, condense_mode)
        return self._solved[condense_mode]

    def record(self, name):
        """The bound record called ``name``, or None."""
        return next((r for r in self.records if r.name == name), None)

    @classmethod
    def for_branch(cls, residual, branch, measure=None) -> "FRFProblem":
        """The problem a branch was traced from, rebuilt from its data: ``residual`` (the
        traced one, or its full residual), the parameters and range of ``branch.meta`` and
        ``branch.f_range_hz``, the default records and ``measure`` (a Record, or None)."""
        sysm = residual.system
        vals = branch.meta.get("p")
        if not vals:
            raise ValueError("the branch does not record its parameters (meta['p'])")
        p = np.array([float(vals[n]) for n in sysm.param_names])
        return cls(residual, p, *branch.f_range_hz, check_units=False,
                   measure=measure if isinstance(measure, Record) else None)


# -- the scaled system and its corrector --------------------------------------------------------
class BorderedCorrector:
    """The scaled unknowns ``y = [x / xs, (omega - w0) / ws]`` of one residual at parameters
    ``p`` (module docstring) and the Newton corrector on the bordered system ``[R(y); c(y)] =
    0`` with one constraint row c (a hyperplane, or the paper's sphere, Eq. 9).  The scales
    ``xs``, ``ws``, ``w0`` are set by the algorithm's start, or from a branch
    (:meth:`for_branch`).  Work is added to ``counters``."""

    def __init__(self, res, p, r_scale, tol, max_newton, counters=None):
        self.res, self.p, self.r_scale = res, p, r_scale
        self.tol, self.max_newton = tol, max_newton
        self.counters = counters if counters is not None else Counters()
        self.xs = self.ws = None
        self.w0 = 0.0
        self.last_factor = None
        """(solve, row) of the corrector's last factorisation (reused by :meth:`tangent`)."""
        self.reuse = ReusedLU()
        """The large dense systems' solver (solve.KRYLOV_MIN): GMRES on an old LU."""

    def _krylov(self, Jy) -> bool:
        Jx = Jy[0]
        return not sp.issparse(Jx) and Jx.shape[0] + 1 >= KRYLOV_MIN

    def _reused_solve(self, Jy, row):
        """A solve with [[Jy], [row]] by :attr:`reuse`, its work added to the counters."""
        A = bordered_dense(Jy, row)

        def solve(b):
            f0, k0 = self.reuse.factorizations, self.reuse.krylov_iterations
            x = self.reuse(A, b)
            self.counters.factorizations += self.reuse.factorizations - f0
            self.counters.krylov_iterations += self.reuse.krylov_iterations - k0
            return x

        return solve

    def solver(self, Jy, row):
        """A solve with the bordered matrix [[Jy], [row]], its work counted: GMRES on an old LU
        (:attr:`reuse`) for the large dense systems (solve.KRYLOV_MIN), else a new factor."""
        if self._krylov(Jy):
            return self._reused_solve(Jy, row)
        solve = bordered_factor(Jy, row)
        self.counters.factorizations += 1
        return solve

    @classmethod
    def for_branch(cls, problem, branch) -> "BorderedCorrector":
        """The corrector of a branch traced from ``problem``: its solved residual, tolerance,
        Newton limit and scales from ``branch.meta``."""
        meta = branch.meta
        if "x_scale" not in meta or "omega_scale" not in meta:
            raise ValueError("the branch does not record its continuation scales")
        names = problem.full.system.param_names
        if meta.get("p") and any(float(meta["p"][n]) != float(v)
                                 for n, v in zip(names, problem.p) if n in meta["p"]):
            raise ValueError("the branch was traced at other parameters than the problem's "
                             f"(branch {meta['p']})")
        res = problem.solved_residual(bool(meta.get("condensed", False)))
        cor = cls(res, problem.p, problem.r_scale,
                  float(meta.get("tol", ContinuationOptions.tol)) * res.tol_scale,
                  int(meta.get("max_newton", ContinuationOptions.max_newton)))
        cor.xs, cor.ws = meta["x_scale"], meta["omega_scale"]
        cor.w0 = meta.get("omega_offset", 0.0)
        return cor

    def unpack(self, y):
        return y[:-1] * self.xs, float(self.w0 + y[-1] * self.ws)

    def pack(self, X, omega):
        return np.append(X / self.xs, (omega - self.w0) / self.ws)

    def full_X(self, X, omega):
        """Full harmonic coefficients of the unknowns X at omega."""
        return self.res.expand(X, omega, self.p)

    def evaluate(self, y):
        """(R / ||Fe||, (dR/dx, dR/domega) scaled) at y."""
        X, w = self.unpack(y)
        R, J, Jw = self.res.evaluate(X, w, self.p)
        self.counters.residual_evaluations += 1
        c = 1.0 / self.r_scale
        if J.shape[0] + 1 <= DENSE_UNKNOWNS and sp.issparse(J):
            J = J.toarray()
        Jx = J * (self.xs * c)
        return R * c, (Jx, Jw * (self.ws * c))

    def tangent(self, Jy, t_ref):
        """Unit tangent of R(y) = 0 oriented like t_ref: [Jy; t_ref^T] t = [0; 1].  When the
        corrector's last factorisation has the same border row (its hyperplane normal is the
        previous tangent) it is reused: its Jacobian is one converged Newton step away."""
        rhs = np.zeros(t_ref.size)
        rhs[-1] = 1.0
        last = self.last_factor
        solve = last[0] if last is not None and last[1] is t_ref else self.solver(Jy, t_ref)
        t = solve(rhs)
        return t / np.linalg.norm(t)

    def correct(self, y0, normal, y_ref, arc=None):
        """Newton (:func:`~casadi_hbm.solve.newton`, full steps) on [R(y); c(y)] = 0 from y0,
        with c(y) = normal.(y - y_ref) (hyperplane) or, if arc is given, c(y) = ||y - y_ref||
        - arc (the paper's sphere, Eq. 9); converged when ||R|| <= tol and |c| <= 1e-9
        max(arc, 1), abandoned when ||R|| grows 1e6-fold.  Returns (y, iterations, ||R||, Jy)
        or None."""
        self.last_factor = None
        ctol = 1e-9 * max(arc or 1.0, 1.0)

        def fun_jac(y):
            R, Jy = self.evaluate(y)
            d = y - y_ref
            if arc is None:
                c, row = float(normal @ d), normal
            else:
                nd = float(np.linalg.norm(d))
                c, row = nd - arc, d / max(nd, 1e-300)
            return np.append(R, c), (Jy, row)

        def linear_solve(J, rhs):
            try:
                solve = self.solver(*J)
                dy = solve(rhs)
            except (RuntimeError, ValueError, np.linalg.LinAlgError):
                return None
            self.last_factor = (solve, J[1])
            return dy

        out = newton(fun_jac, y0, tol=self.tol, max_iter=self.max_newton, max_backtracks=0,
                     linear_solve=linear_solve, norm=lambda F: float(np.linalg.norm(F[:-1])),
                     converged=lambda F, nr, prev: abs(F[-1]) <= ctol, max_growth=1e6)
        self.counters.newton_iterations += out.iterations
        if not out.success:
            return None
        return out.x, out.iterations, out.residual_norm, out.jac[0]

    def solve_at(self, omega, x0=None, max_iter=50, starts=None):
        """Newton at the fixed angular frequency omega (unscaled unknowns), counted: from x0, or
        from the automatic starts (:func:`~casadi_hbm.solve.solve_at`)."""
        sol = solve_at(self.res, omega, self.p, x0=x0, tol=self.tol, max_iter=max_iter,
                       starts=starts)
        self.counters.add(sol)
        return sol


# -- accepted points ---------------------------------------------------------------------------
class _Points:
    """Accumulates the accepted points of a run and their records, and makes the Branch."""

    def __init__(self, run):
        self.run = run
        self.y, self.X, self.ds, self.it, self.nr = [], [], [], [], []
        self.rec = {r.name: [] for r in run.problem.records}

    @property
    def n(self):
        return len(self.y)

    @property
    def last_f(self):
        return self.run.cor.unpack(self.y[-1])[1] / (2 * np.pi) if self.y else float("nan")

    def trim(self):
        """Drop a point whose add() was cut short (by an interrupt): all lists equally long."""
        n = min(map(len, [self.y, self.X, self.ds, self.it, self.nr, *self.rec.values()]))
        for v in [self.y, self.X, self.ds, self.it, self.nr, *self.rec.values()]:
            del v[n:]

    def add(self, y, ds, its, nr):
        cor, pb = self.run.cor, self.run.problem
        self.y.append(y)
        self.ds.append(float(ds))
        self.it.append(int(its))
        self.nr.append(float(nr))
        X, w = cor.unpack(y)
        X = cor.full_X(X, w)
        self.X.append(X)
        for r in pb.records:
            self.rec[r.name].append(r(X, w, pb.p))

    def branch(self, status, message, solver):
        run = self.run
        cor, pb, res = run.cor, run.problem, run.cor.res
        condensed = bool(getattr(res, "condensed", False))
        nx = pb.full.nx
        Z = None
        if self.y:
            Yarr = np.array(self.y)
            X = np.array(self.X)
            if condensed:
                Z = Yarr[:, :-1] * cor.xs
            omega = cor.w0 + Yarr[:, -1] * cor.ws
            s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(Yarr, axis=0), axis=1))])
        else:
            X, omega, s = np.zeros((0, nx)), np.zeros(0), np.zeros(0)
            if condensed:
                Z = np.zeros((0, res.nx))
        recs = {k: np.array(v) for k, v in self.rec.items()}
        other = {r.name for r in pb.records if getattr(r, "response", True) is False}
        opt = run.options
        meta = {"solver": solver, "nh": res.layout.nh, "nt": res.layout.nt,
                "harmonics": list(res.layout.harmonics),
                "record_columns": {r.name: list(r.columns) for r in pb.records
                                   if getattr(r, "columns", None)},
                "system": res.system.name, "p": dict(zip(res.system.param_names,
                                                         map(float, pb.p))),
                "x_scale": cor.xs, "omega_scale": cor.ws, "omega_offset": cor.w0,
                "tol": opt.tol,
                "condensed": condensed, "unknowns": res.nx,
                "measure": pb.measure or next((k for k, v in recs.items() if v.ndim == 1
                                               and k not in other), None),
                "not_measures": sorted(other),
                "versions": versions(), "timestamp_utc": utc_now(),
                "max_newton": opt.max_newton, "counters": cor.counters.as_dict(),
                "start": None if run.first is None else run.first.start}
        return Branch(omega=omega, X=X, s=s, ds=np.array(self.ds), newton_iterations=np.array(
            self.it, dtype=int), residual_norm=np.array(self.nr), status=status, message=message,
            f_range_hz=pb.f_range_hz, records=recs, meta=meta,
            wall_s=time.perf_counter() - run.t_wall, problem=pb, Z=Z)


class _Run:
    """The state of one trace: problem, options, corrector, points, progress line."""

    def __init__(self, problem, options):
        self.t_wall = time.perf_counter()
        self.problem, self.options = problem, options
        res = problem.solved_residual(options.condense)
        # a condensed residual is solved tighter: its error reaches the full residual of the
        # recovered X amplified by |Bh^T dF/dr G(w)| (up to ~50 on the disk)
        self.cor = BorderedCorrector(res, problem.p, problem.r_scale,
                                     options.tol * res.tol_scale, options.max_newton)
        self.points = _Points(self)
        self.progress = None
        self.first = None
        """The NewtonResult of the first point (its ``start``: which start gave it)."""

    def start(self):
        """The first point at f_start (Hz) and the scales of the range f_start..f_end (Hz):
        (NewtonResult, "") or (None, message)."""
        pb, cor = self.problem, self.cor
        w0, w1 = 2 * np.pi * pb.f_start_hz, 2 * np.pi * pb.f_end_hz
        cor.ws, cor.w0 = abs(w1 - w0), w0
        x0 = pb.x0
        if cor.res.condensed and x0 is not None and np.size(x0) == pb.full.nx:
            x0 = cor.res.reduce(x0)             # full coefficients given: start from their Z
        # a given guess first, then the automatic starts (solve.solve_at); the branch records
        # which start gave its first point (meta["start"])
        first = cor.solve_at(w0, x0=x0, starts=None if x0 is None else ("given",) + AUTO_STARTS)
        self.first = first
        if not first.success:
            return None, first.message
        xs = float(np.linalg.norm(first.x))
        if cor.res.condensed:
            # contact coordinates start almost stuck and grow far more than X along the
            # branch; their frictionless motion is the natural scale (about half the points),
            # up to X_SCALE_CAP times the start's: a structure that only its contacts hold (a
            # blade on its root joint) moves without them by orders of magnitude more, and
            # that scale made the arc length the frequency alone (no fold passed)
            lin = float(np.linalg.norm(cor.res.linear_solution(w0, pb.p)))
            xs = max(xs, min(lin, X_SCALE_CAP * xs)) if xs > 0 else lin
        cor.xs = self.options.x_scale or max(xs, 1e-300)
        return first, ""

    def range_exit(self, y_prev, y_new, ds, its, nr, direction, w_beg, w_end):
        """Shared end handling of both algorithms: a point past the end is replaced by the
        solution exactly at the end (status completed); a point before the start ends the
        branch (status left_range).  Returns (status, message) or None to go on."""
        pts, pb = self.points, self.problem
        if direction * (y_new[-1] - w_end) >= 0:
            fin = self._land(y_prev, y_new, w_end)
            if fin is None:
                return "failed", "could not converge the end point"
            pts.add(fin[0], np.linalg.norm(fin[0] - y_prev), fin[1], fin[2])
            return "completed", f"traced {pb.f_start_hz:g} -> {pb.f_end_hz:g} Hz"
        if direction * (y_new[-1] - w_beg) < 0:
            pts.add(y_new, ds, its, nr)
            return "left_range", (f"the branch turned back out of the range at "
                                  f"{pb.f_start_hz:g} Hz")
        return None

    def _land(self, y_prev, y_new, w_end):
        """The point at omega = omega_end, by Newton at fixed frequency from the chord."""
        cor = self.cor
        a = (w_end - y_prev[-1]) / (y_new[-1] - y_prev[-1])
        yg = y_prev + a * (y_new - y_prev)
        X0, w = cor.unpack(yg)
        sol = cor.solve_at(cor.w0 + w_end * cor.ws, x0=X0, max_iter=self.options.max_newton)
        if not sol.success:
            return None
        return cor.pack(sol.x, cor.w0 + w_end * cor.ws), sol.iterations, sol.residual_norm


# -- the algorithms ----------------------------------------------------------------------------
class _Continuation:
    """An algorithm: ``solve(problem) -> Branch``.  On Ctrl-C (KeyboardInterrupt, also when
    CasADi swallowed it, :func:`caused_by_interrupt`) it raises :class:`TraceInterrupted` with
    the points accepted so far (status "interrupted") instead of losing them."""

    name = ""
    """The branch's ``meta["solver"]``."""

    def __init__(self, options: ContinuationOptions | None = None):
        if options is not None and not isinstance(options, ContinuationOptions):
            raise ValueError(f"options must be a ContinuationOptions, got "
                             f"{type(options).__name__}")
        self.options = options or ContinuationOptions()

    @limit_blas
    def solve(self, problem: FRFProblem) -> Branch:
        """Trace ``problem``; the branch ends at ``f_end_hz`` exactly (status completed), or
        with another status (``results.STATUSES``) and what it has."""
        if not isinstance(problem, FRFProblem):
            raise ValueError(f"problem must be an FRFProblem, got {type(problem).__name__}")
        self._check(problem)
        run = _Run(problem, self.options)
        try:
            return self._trace(run)
        except Exception as e:
            if not caused_by_interrupt(e):
                raise
            self._interrupted(run)
        except KeyboardInterrupt:
            self._interrupted(run)

    def _check(self, problem):
        """Checks of the algorithm's settings against the problem (before any solve)."""

    def _interrupted(self, run):
        if run.progress is not None:
            run.progress.close()
        pts = run.points
        pts.trim()
        where = f", the last at {pts.last_f:.6f} Hz" if pts.n else ""
        raise TraceInterrupted(pts.branch(
            "interrupted", f"interrupted after {pts.n} points{where}", self.name)) from None

    @staticmethod
    def _start_failed(run, msg):
        return run.points.branch(
            "start_failed",
            f"Newton failed at the start frequency {run.problem.f_start_hz} Hz: {msg}", "none")


class PseudoArclength(_Continuation):
    """Pseudo-arclength continuation (the default): predictor (``HermitePredictor`` by default,
    ``TangentPredictor`` or ``SecantPredictor``), corrector on the hyperplane through the predictor orthogonal to
    the tangent, step adapted by ``step_rule`` (``IterationStepRule``) and limited by
    ``options.max_domega``.  Folds are passed in both directions (the tangent orientation is
    carried by the bordered system)."""

    name = "pseudo"

    def __init__(self, options: ContinuationOptions | None = None, predictor=None,
                 step_rule=None):
        super().__init__(options)
        self.predictor = predictor or HermitePredictor()
        self.step_rule = step_rule or IterationStepRule()

    def _trace(self, run):
        opt, cor, pb = self.options, run.cor, run.problem
        first, msg = run.start()
        if first is None:
            return self._start_failed(run, msg)
        f_start, f_end = pb.f_range_hz
        direction = np.sign(f_end - f_start)
        w_end = (2 * np.pi * f_end - cor.w0) / cor.ws
        w_beg = 0.0
        y = cor.pack(first.x, 2 * np.pi * f_start)
        R, Jy = cor.evaluate(y)
        e = np.zeros_like(y)
        e[-1] = direction
        t = cor.tangent(Jy, e)
        pts = run.points
        pts.add(y, 0.0, first.iterations, first.residual_norm)
        ys, ts = [y], [t]
        ds = opt.ds
        prog = run.progress = _Progress(opt.progress)
        status, message = "max_points", f"stopped at max_points = {opt.max_points}"
        may_step_over = False           # a corrector step was accepted since the last one
        while pts.n < opt.max_points:
            yp = self.predictor(ys, ts, ds)
            # the hyperplane ds along the tangent (the step), Newton from the prediction
            out = cor.correct(yp, ts[-1], ys[-1] + ds * ts[-1])
            ok = out is not None
            if ok:
                yn, its, nr, Jn = out
                step = yn - ys[-1]
                # reject a corrector that jumped backwards or far away (another branch)
                ok = step @ ts[-1] > 0 and np.linalg.norm(step) < 3 * ds
            t_ref = ts[-1]
            if ok:
                may_step_over = True
            else:
                ds = self.step_rule.after_failure(ds)
                if ds >= opt.ds_min:
                    continue
                over = self._step_over(cor, ys[-1], ts[-1], direction) if may_step_over \
                    else None
                if over is None:
                    status = "step_too_small"
                    message = (f"corrector failed with ds < ds_min = {opt.ds_min:g} "
                               f"at {pts.last_f:.6f} Hz")
                    break
                yn, its, nr, Jn = over
                ds = float(np.linalg.norm(yn - ys[-1]))
                t_ref = (yn - ys[-1]) / ds              # orients the tangent past the corner
                may_step_over = False
            end = run.range_exit(ys[-1], yn, ds, its, nr, direction, w_beg, w_end)
            if end is not None:
                status, message = end
                break
            pts.add(yn, ds, its, nr)
            ts.append(cor.tangent(Jn, t_ref))
            ys.append(yn)
            if len(ys) > 3:
                ys.pop(0)
                ts.pop(0)
            prog(pts.n, pts.last_f, ds)
            ds = self.step_rule.after_success(ds, its)
            ds = min(ds, opt.max_domega / max(abs(ts[-1][-1]), 1e-12))
            ds = float(np.clip(ds, opt.ds_min, opt.ds_max))
        prog.close()
        return pts.branch(status, message, self.name)

    STEP_OVER = (1e-5, 1e-4, 1e-3)
    """Frequency steps (fractions of the range) tried by :meth:`_step_over`, smallest first."""

    def _step_over(self, cor, y, t, direction):
        """The last resort when no corrector step converges down to ds_min: a step at fixed
        frequency from the last point, as small as converges (``STEP_OVER``).  It passes a
        corner of the branch -- an AFT sample switching between stick and slip, where the
        Jacobian is one-sided: the tangent of one side points off the other side's piece, and
        Newton on the hyperplane alternates between the two sides' linearisations at any step
        size, while the branch goes on smoothly in frequency.  Taken at most once between two
        accepted corrector steps (a corrector that never converges still ends the branch),
        only where the branch advances towards the end of the range (not past a fold, going
        back), and only if the solution found is as near as the branch's slope says: within 3
        times the length of a step along the last tangent ``t`` that advances the frequency as
        much, or farther only where the solutions at a tenth and a hundredth of the step show
        one continuous branch (:meth:`_continuous`; else it is another branch, or the branch
        turns there).  Returns (y, iterations, ||R||, Jy) or None."""
        if np.sign(t[-1]) != direction:
            return None                       # past a fold, going back: not a corner
        X, w = cor.unpack(y)

        def at(h):
            wn = w + direction * h * cor.ws
            sol = cor.solve_at(wn, x0=X, max_iter=self.options.max_newton)
            return (sol, cor.pack(sol.x, wn)) if sol.success else (None, None)

        for h in self.STEP_OVER:
            sol, yn = at(h)
            if sol is None:
                continue
            d = float(np.linalg.norm(yn - y))
            if d > 3 * h / max(abs(t[-1]), 1e-12) and not self._continuous(at, y, h, d):
                continue
            return yn, sol.iterations, sol.residual_norm, cor.evaluate(yn)[1]
        return None

    @staticmethod
    def _continuous(at, y, h, d):
        """The solutions at fixed frequency lie on one branch through ``y`` although farther
        than the last tangent's slope says (the side past the corner is steeper, e.g. a near
        vertical flank of a stick/slip tooth): their distance from ``y`` shrinks in proportion
        to the step at h/10 and h/100 (each ratio within [0.05, 0.2]: the branch is Lipschitz
        in frequency there), where a jump to another branch would not shrink."""
        for k in (1, 2):
            _, yk = at(h / 10 ** k)
            if yk is None:
                return False
            dk = float(np.linalg.norm(yk - y))
            if not 0.05 * d <= dk <= 0.2 * d:
                return False
            d = dk
        return True


class ArcLengthLagrange(_Continuation):
    """The arc-length method of the paper's Section 2 with a Lagrange extrapolation predictor
    (Eqs. 9-16), step by step (``solver="paper"``).

    1) m Newton solutions at fixed frequencies ``f_start_hz + q*df_init_hz`` (weakly nonlinear
       region; default ``df_init_hz`` 2 % of the range / m), arc-length control variables
       ``s_q = sum ||Y_{p+1} - Y_p||`` (Eq. 10).
    2) Outer loop ``s_j = s_{j-1} + ds`` (Eq. 11).
    3) Lagrange extrapolation over the last m solutions at ``s_j`` (Eq. 12) initialises Y.
    4-7) Newton on the HBM residual augmented by the arc-length equation (Eq. 9)
       ``R1 = ||Y - Y_{j-1}|| - ds = 0``, ``R2 = A X - Fn - Fe = 0`` (Eq. 14), with the
       bordered Jacobian (Eq. 13): first row ``(Y - Y_{j-1})^T / ||Y - Y_{j-1}||``, then
       ``[dA/dw X - dFn/dw, A - dFn/dX]``; update ``Y <- Y - J^{-1} R`` (Eqs. 15-16).

    Reading of the garbled equations: Eq. 13's first row is the gradient of Eq. 9, i.e.
    ``(w - w_{j-1}, (X - X_{j-1})^T)`` divided by ``||Y - Y_{j-1}||``; Eq. 14's
    ``R1 = ||Y|| - ds`` is read as ``||Y - Y_{j-1}|| - ds`` (Eq. 9).  Norms are Euclidean
    on the scaled Y of the module docstring, and the stopping test ``||R|| < err`` uses
    ``max(||R2||_2 / ||Fe||_2, |R1|)`` with err = ``options.tol`` (1e-9 as in Section 5).
    The paper keeps ds fixed; here ds is ``options.ds`` and is halved (and then regrown)
    only when a corrector fails or converges backwards, which the paper leaves open.
    """

    name = "paper"

    def __init__(self, options: ContinuationOptions | None = None, m: int = 4,
                 df_init_hz: float | None = None):
        super().__init__(options)
        self.m = check_int("m", m, lo=2, hi=10)
        self.df_init_hz = df_init_hz

    def _df_init(self, problem):
        f_start, f_end = problem.f_range_hz
        m = self.m
        direction = np.sign(f_end - f_start)
        df = self.df_init_hz
        if df is None:
            df = 0.02 * (f_end - f_start) / m
        return direction * abs(check_real(
            "df_init_hz", df, lo=0, lo_open=True, hi=abs(f_end - f_start) / (m - 1),
            hi_open=True, hint="the m initial solutions must lie inside the range"))

    def _check(self, problem):
        self._df_init(problem)

    def _trace(self, run):
        opt, cor, pb, m = self.options, run.cor, run.problem, self.m
        first, msg = run.start()
        if first is None:
            return self._start_failed(run, msg)
        f_start, f_end = pb.f_range_hz
        direction = np.sign(f_end - f_start)
        df_init = self._df_init(pb)
        pts = run.points
        Ys, S = [], []
        x = first.x
        for q in range(m):                                   # step 1
            f = f_start + q * df_init
            sol = first if q == 0 else cor.solve_at(2 * np.pi * f, x0=x)
            if not sol.success:
                return pts.branch("start_failed", f"initial Newton solution {q} failed at {f} Hz",
                                  self.name)
            x = sol.x
            Y = cor.pack(sol.x, 2 * np.pi * f)
            S.append(0.0 if q == 0 else S[-1] + float(np.linalg.norm(Y - Ys[-1])))   # Eq. 10
            Ys.append(Y)
            pts.add(Y, 0.0 if q == 0 else S[-1] - S[-2], sol.iterations, sol.residual_norm)
        w_end = (2 * np.pi * f_end - cor.w0) / cor.ws
        w_beg = 0.0
        ds0 = ds = opt.ds
        prog = run.progress = _Progress(opt.progress)
        status, message = "max_points", f"stopped at max_points = {opt.max_points}"
        while pts.n < opt.max_points:
            s_j = S[-1] + ds                                               # Eq. 11
            Yp = lagrange(S[-m:], Ys[-m:], s_j)                            # Eq. 12
            out = cor.correct(Yp, None, Ys[-1], arc=ds)                    # Eqs. 13-16
            ok = out is not None
            if ok:
                Yn, its, nr, _ = out
                ok = (Yn - Ys[-1]) @ (Ys[-1] - Ys[-2]) > 0                 # no turning back
            if not ok:
                ds *= 0.5
                if ds < opt.ds_min:
                    status = "step_too_small"
                    message = f"corrector failed with ds < ds_min at {pts.last_f:.6f} Hz"
                    break
                continue
            end = run.range_exit(Ys[-1], Yn, ds, its, nr, direction, w_beg, w_end)
            if end is not None:
                status, message = end
                break
            pts.add(Yn, ds, its, nr)
            Ys.append(Yn)
            S.append(s_j)
            prog(pts.n, pts.last_f, ds)
            ds = min(2 * ds, ds0)
        prog.close()
        return pts.branch(status, message, self.name)


SOLVERS = {"pseudo": PseudoArclength, "paper": ArcLengthLagrange}
"""``solver=`` names of :func:`trace_frf` (and the CLI's ``--solver``) -> algorithm class."""


class Tracer:
    """The former interface, kept: traces frequency responses of one residual at one parameter
    vector ``p`` with :meth:`pseudo_arclength` (:class:`PseudoArclength`) or :meth:`paper`
    (:class:`ArcLengthLagrange`); records, measure, options as in :class:`FRFProblem` and the
    algorithms.  ``self.res`` is the solved residual (condensed per ``options.condense``)."""

    def __init__(self, residual, p, records=None, options: ContinuationOptions | None = None,
                 predictor=None, step_rule=None, measure=None):
        self.opt = options or ContinuationOptions()
        self.res = condense(residual, self.opt.condense)
        self.condensed = self.res.condensed
        self.full = self.res.full if self.condensed else self.res
        self.p = check_array("p", p, shape=(len(residual.system.params),))
        self.tol = self.opt.tol * self.res.tol_scale
        self.records, self.measure = bind_records(self.full, records, measure)
        self.predictor = predictor or HermitePredictor()
        self.step_rule = step_rule or IterationStepRule()
        self.r_scale = max(float(np.linalg.norm(residual.excitation(self.p))), 1e-300)

    def problem(self, f_start_hz, f_end_hz, x0=None) -> FRFProblem:
        """This tracer's :class:`FRFProblem` over a range (no unit check, as before)."""
        meas = None if self.measure is None else next(r for r in self.records
                                                      if r.name == self.measure)
        return FRFProblem(self.res, self.p, f_start_hz, f_end_hz, records=self.records,
                          measure=meas, x0=x0, check_units=False)

    def pseudo_arclength(self, f_start_hz, f_end_hz, x0=None) -> Branch:
        """Trace from ``f_start_hz`` to ``f_end_hz`` (Hz; either direction) by
        :class:`PseudoArclength`; ``x0``: starting guess of the full coefficients."""
        return PseudoArclength(self.opt, self.predictor, self.step_rule).solve(
            self.problem(f_start_hz, f_end_hz, x0))

    def paper(self, f_start_hz, f_end_hz, m: int = 4, df_init_hz: float | None = None,
              x0=None) -> Branch:
        """Trace by the paper's arc-length method, :class:`ArcLengthLagrange`."""
        pb = self.problem(f_start_hz, f_end_hz, x0)
        return ArcLengthLagrange(self.opt, m=m, df_init_hz=df_init_hz).solve(pb)

    def refine_peak(self, branch, record, k, **kw):
        """The local peak search around point k (:func:`casadi_hbm.peaks.refine_near`)."""
        from .peaks import refine_near
        pb = self.problem(*branch.f_range_hz)
        rec = pb.record(record) if isinstance(record, str) else record
        if rec is None:
            raise ValueError(f"record {record!r} is not one of this tracer's records "
                             f"{[r.name for r in self.records]}")
        return refine_near(branch, pb, rec, k, **kw)


def trace_frf(residual, p, f_start_hz, f_end_hz, solver="pseudo", records=None,
              options: ContinuationOptions | None = None, measure=None, check_units=True,
              **kw) -> Branch:
    """Frequency response of ``residual`` at parameters ``p`` from ``f_start_hz`` to
    ``f_end_hz`` (both in Hz; either direction) with the ``"pseudo"`` (default,
    :class:`PseudoArclength`) or ``"paper"`` solver (:class:`ArcLengthLagrange`) -- the front
    door to ``SOLVERS[solver](options, ...).solve(FRFProblem(...))``.  ``**kw``: ``x0`` (the
    problem's start guess), and ``m``, ``df_init_hz`` of the paper's solver, ``predictor``,
    ``step_rule`` of the pseudo-arclength one.

    ``records``: :class:`Record` objects evaluated at every point (default
    ``records.default_records``: ``tip_amp_m`` if the system has a "tip" DOF group, else
    ``amp_m``, the largest amplitude over every DOF; and the hysteresis of contact 0).
    ``measure``: a ``casadi_hbm.measure(...)`` (or any scalar Record) recorded as well and
    made the branch's default for ``Branch.peak()``.

    ``check_units``: refuse a range that is plainly angular frequencies passed as Hz (see
    :func:`check_frequency_range`); ``False`` skips the check."""
    f_start_hz, f_end_hz = _check_range(f_start_hz, f_end_hz)
    if solver not in SOLVERS:
        raise ValueError(f"solver = {solver!r} is not allowed; allowed 'pseudo' or 'paper'")
    x0 = kw.pop("x0", None)
    algo = SOLVERS[solver](options, **kw)
    problem = FRFProblem(residual, p, f_start_hz, f_end_hz, measure=measure, records=records,
                         x0=x0, check_units=check_units)
    return algo.solve(problem)


def _check_range(f_start_hz, f_end_hz):
    f_start_hz = check_real("f_start_hz", f_start_hz, lo=0, lo_open=True)
    f_end_hz = check_real("f_end_hz", f_end_hz, lo=0, lo_open=True)
    if f_start_hz == f_end_hz:
        raise ValueError(f"f_start_hz and f_end_hz must differ (both {f_start_hz:g} Hz)")
    return f_start_hz, f_end_hz


# -- unit check ------------------------------------------------------------------------------
MODES_DENSE_LIMIT = 1000
"""Up to this many DOFs the unit check takes every undamped mode (dense eigh), beyond it the
few modes nearest each reading (scipy.sparse.linalg.eigsh, shift-invert)."""

NEAR_FACTOR = 2.0
"""A range within this factor of a natural frequency counts as plausible in Hz.  (Not its
superharmonic fractions 1/k: the wide frictionless-to-bonded bands of stiff contact modes,
e.g. the disk's 8.5-14.7 kHz root modes, divided by k = 2..Nh cover every frequency, and the
check could never tell.  A sweep around a superharmonic resonance of a high mode far from
every mode may therefore be refused: ``check_units=False``, or ``--no-unit-check``.)"""
SWEEP_SPAN = 0.5
"""The rad/s reading must be a sweep around a mode: its span at most this fraction of the
mode's (bonded) frequency, as a resonance sweep is."""


def natural_frequencies_hz(system, p, h=1, bonded=False, near_hz=None, k=6) -> np.ndarray:
    """Undamped natural frequencies (Hz, ascending) of the linear system seen by harmonic h
    (its ``harmonic_terms`` included), with every contact removed (frictionless) or, with
    ``bonded``, replaced by a spring of its kx at ``p``.  Above ``MODES_DENSE_LIMIT`` DOFs
    only the ``k`` modes nearest ``near_hz`` (required then).  Rigid-body modes give 0."""
    return _modes(system, p, h, bonded, near_hz, k)[0]


def linear_modes(system, p, h=1, bonded=True, near_hz=None, k=6):
    """``(freq_hz, shapes)``: the undamped modes of the linear system seen by harmonic h (its
    ``harmonic_terms`` included, e.g. nodal diameter h*EO of a cyclic sector), with every
    contact coordinate stuck (``bonded``: a spring of its stick stiffness at ``p``,
    :func:`~casadi_hbm.solve.coordinate_stiffnesses`) or removed.  Frequencies ascending (Hz,
    rigid-body modes 0), shapes (ndof, k) M-orthonormal.  Above ``MODES_DENSE_LIMIT`` DOFs
    only the ``k`` modes nearest ``near_hz`` (required then); below it every mode."""
    import scipy.linalg as sla
    n = system.ndof
    h = check_int("h", h, lo=0)
    K, _, Mh = system.harmonic_operator(h)
    if bonded and system.contacts:
        kx = coordinate_stiffnesses(system, p)
        B = system.contact_matrix()
        K = K + B.T @ sp.diags(kx) @ B
    if n <= MODES_DENSE_LIMIT:
        lam, V = sla.eigh(sp.csr_matrix(K).toarray(), Mh.toarray(), check_finite=False)
    else:
        if near_hz is None:
            raise ValueError("near_hz is required for a system this large")
        lam, V = spla.eigsh(sp.csc_matrix(K), k=min(k, n - 2), M=sp.csc_matrix(Mh),
                            sigma=(2 * np.pi * near_hz) ** 2, which="LM")
    order = np.argsort(lam.real)
    lam, V = lam.real[order], V[:, order]
    return np.sqrt(np.clip(lam, 0.0, None)) / (2 * np.pi), V


def _modes(system, p, h, bonded, near_hz=None, k=6):
    """(frequencies in Hz, modal force of harmonic h's excitation per mode relative to the
    modal forces' root sum of squares), ascending."""
    n = system.ndof
    f_hz, V = linear_modes(system, p, h, bonded, near_hz, k)
    vals = system.param_dict(p)
    F = np.zeros((2, n))
    for f in system.forcing:
        if f.harmonic == h:
            sc = vals[f.scale] if isinstance(f.scale, str) else float(f.scale)
            F[0] += sc * np.asarray(f.cos_amp, dtype=float)
            if f.sin_amp is not None:
                F[1] += sc * np.asarray(f.sin_amp, dtype=float)
    # V is M-orthonormal: modal forces, relative to their root sum of squares over all
    # modes, sqrt(F M^-1 F^T)
    q = np.linalg.norm(F @ V, axis=0)
    Minv_F = spla.spsolve(sp.csc_matrix(system.harmonic_operator(h)[2]), F.T).reshape(n, 2)
    ref = float(np.sqrt(max(np.sum(F.T * Minv_F).real, 0.0)))
    return f_hz, q / ref if ref > 0 else q * 0.0


def _mode_bands(residual, p, lo, hi, rtol=1e-6):
    """(a, b) Hz intervals where a resonance of a forced harmonic can lie, for ranges near
    [lo, hi] Hz and near [lo, hi] / (2 pi): per mode that the excitation of harmonic h
    forces (relative modal force above ``rtol``; the modes of the other nodal diameters
    of a tuned disk are not), frictionless .. bonded, divided by h (cached on the residual
    per harmonic and contact stiffnesses)."""
    sysm = residual.system
    kx = tuple(float(v) for v in coordinate_stiffnesses(sysm, p))
    cache = residual.__dict__.setdefault("_mode_band_cache", {})
    bands = []
    for h in sorted({int(f.harmonic) for f in sysm.forcing if f.harmonic >= 1}):
        big = sysm.ndof > MODES_DENSE_LIMIT
        centres = (np.sqrt(lo * hi) * h, np.sqrt(lo * hi) * h / (2 * np.pi)) if big else (None,)
        for c in centres:
            key = (h, kx, c)          # relative modal forces do not depend on the scale
            if key not in cache:
                free = _modes(sysm, p, h, False, c)
                bond = _modes(sysm, p, h, True, c) if kx else free
                if len(cache) > 64:
                    cache.clear()
                cache[key] = (free, bond)
            (ff, qf), (fb, qb) = cache[key]
            if big:      # nearest modes only: each forced mode its own point band
                bands += [(f / h, f / h) for f, q in zip(np.r_[ff, fb], np.r_[qf, qb])
                          if q > rtol]
            else:        # adding the contact springs raises every mode (interlacing)
                bands += [(a / h, b / h) for a, b, u, v in zip(ff, fb, qf, qb)
                          if max(u, v) > rtol]
    return bands


def check_frequency_range(residual, p, f_start_hz, f_end_hz, names=("f_start_hz", "f_end_hz")):
    """Refuse a frequency range that is plainly in rad/s although the argument is Hz.

    It is refused only when both hold: read in Hz, the range lies farther than a factor
    ``NEAR_FACTOR`` (2) from every possible resonance of a forced harmonic h (the undamped
    natural frequencies of the system seen by h whose modes that harmonic's excitation
    forces, from frictionless to bonded contacts, divided by h); read as rad/s (divided by
    2 pi), it is a sweep around one of them (an elastic mode inside it, the span at most
    ``SWEEP_SPAN`` of its frequency).  A sweep merely off resonance (below the first mode,
    within a factor 2 of a mode, or wide above all modes) passes.  Systems
    with cubic springs (whose resonances move with the amplitude) or without harmonic forcing
    are not checked.  Raises ValueError naming the arguments (``names``, e.g. the CLI's
    ``("--fmin", "--fmax")``) with both readings."""
    sysm = residual.system
    if sysm.cubic_springs or not any(f.harmonic >= 1 for f in sysm.forcing):
        return
    lo, hi = sorted((float(f_start_hz), float(f_end_hz)))
    rlo, rhi = lo / (2 * np.pi), hi / (2 * np.pi)
    bands = [b for b in _mode_bands(residual, p, lo, hi) if b[1] > 0]
    if not bands:
        return
    near_hz = [b for b in bands if b[0] / NEAR_FACTOR <= hi and b[1] * NEAR_FACTOR >= lo]
    # a rad/s reading "contains a mode" only for an elastic mode (not a rigid-body one, 0 Hz
    # while frictionless) and a sweep around it, not a wide range that happens to cover it
    in_rad = [b for b in bands if 0 < b[0] <= rhi and b[1] >= rlo
              and rhi - rlo <= SWEEP_SPAN * b[1]]
    if near_hz or not in_rad:
        return
    nearest = min(bands, key=lambda b: min(abs(np.log(b[0] / hi)), abs(np.log(b[1] / lo)))
                  if b[0] > 0 else abs(np.log(b[1] / lo)))
    shown = ", ".join(_band_str(b) for b in in_rad[:3])
    way_out = (", or check_units=False if the range is meant"
               if tuple(names) == ("f_start_hz", "f_end_hz")
               else ", or --no-unit-check if the range is meant")
    raise ValueError(
        f"{names[0]}, {names[1]} = {f_start_hz:g}, {f_end_hz:g}: {lo:g}..{hi:g} Hz is more than "
        f"a factor {NEAR_FACTOR:g} from every natural frequency of the system (nearest "
        f"{_band_str(nearest)}); read as rad/s it would be {rlo:.4g}..{rhi:.4g} Hz, which "
        f"contains the mode at {shown}: pass frequencies in Hz (omega / 2 pi){way_out}")


def _band_str(b):
    return f"{b[0]:.4g} Hz" if abs(b[1] - b[0]) <= 1e-9 * b[1] else \
        f"{b[0]:.4g}-{b[1]:.4g} Hz (frictionless-bonded)"
