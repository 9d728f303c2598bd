"""Frequency-response continuation: a pseudo-arclength tracer (default) and the paper's
arc-length solver with Lagrange predictor (Section 2, Eqs. 9-16).

Both work on the scaled unknown ``y = [X / x_scale, (omega - omega_start) / omega_scale]`` so
that neither the displacements (~1e-6 m) nor the frequency (~3e3 rad/s) dominates the arc
length (the offset keeps the frequency's rounding at eps * |range|, not eps * omega):
``omega_scale = |omega_end - omega_start|`` (the whole range is one unit of arc) and
``x_scale = ||X_start||_2`` (the response at the start is one unit; for condensed unknowns
the larger of that and the frictionless contact motion at the start).  The residual is
normalised by ``||Fe||_2``; a point is accepted when ``||R||_2 / ||Fe||_2 <= tol``.
"""
from __future__ import annotations

import functools
import inspect
import sys
import time
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from scipy.optimize import minimize_scalar

from ._threads import limit_blas
from ._validate import check_array, check_int, check_real
from .condense import condense
from .records import Record, default_records
from .results import Branch, Peak, _utc_now, gap_bounds, versions
from .solve import DENSE_LIMIT, dense_lu, solve_at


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


def _keeps_partial(solver):
    """A tracing method that, on Ctrl-C (KeyboardInterrupt), raises :class:`TraceInterrupted`
    with the points accepted so far (status "interrupted") instead of losing them.  The method
    registers its point list as ``self._live`` and its progress line as ``self._prog``."""
    def wrap(method):
        sig = inspect.signature(method)
        start, end = list(sig.parameters)[1:3]       # the range, by position or keyword

        @functools.wraps(method)
        def traced(self, *args, **kw):
            bound = sig.bind(self, *args, **kw)
            f_start, f_end = bound.arguments[start], bound.arguments[end]
            self._live = self._prog = None
            t_wall = time.perf_counter()
            try:
                return method(self, *args, **kw)
            except Exception as e:
                if not caused_by_interrupt(e):
                    raise
                _interrupted(self, f_start, f_end, solver, t_wall)
            except KeyboardInterrupt:
                _interrupted(self, f_start, f_end, solver, t_wall)
            finally:
                self._live = self._prog = None
        return traced
    return wrap


def _interrupted(tracer, f_start, f_end, solver, t_wall):
    """Raise TraceInterrupted with the tracer's points so far (see _keeps_partial)."""
    if tracer._prog is not None:
        tracer._prog.close()
    pts = tracer._live if tracer._live is not None else _Points(tracer)
    pts.trim()
    where = f", the last at {pts.last_f:.6f} Hz" if pts.n else ""
    raise TraceInterrupted(pts.branch(
        "interrupted", f"interrupted after {pts.n} points{where}",
        (float(f_start), float(f_end)), solver, t_wall)) from None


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


def _bordered_solve(Jy, row, rhs):
    """Solve [[Jx, jw], [row]] z = rhs with Jy = (Jx, jw) from ``Tracer._eval``."""
    return _bordered_factor(Jy, row)(rhs)


def _bordered_factor(Jy, row):
    """Factor [[Jx, jw], [row]] (Jy = (Jx, jw) from ``Tracer._eval``); returns its solve.

    Small or dense systems: one dense LU.  Large sparse ones: the bordered sparse matrix with
    natural ordering (DOF-major unknowns are banded; a fill-reducing ordering is spoilt by the
    dense border row, docs/design-notes.md) -- it stays regular at folds, where Jx alone is singular."""
    Jx, jw = Jy
    n = Jx.shape[0]
    if n + 1 <= DENSE_LIMIT or not sp.issparse(Jx):
        A = np.empty((n + 1, n + 1))
        A[:n, :n] = Jx
        A[:n, n] = jw
        A[n] = row
        return dense_lu(A)
    # threshold pivoting (0.1) keeps the band: with strict partial pivoting the factor grew
    # 8x near resonance at 120 sectors (benchmarks/bench.py)
    lu = spla.splu(_bordered_csc(sp.csc_matrix(Jx), jw, row), permc_spec="NATURAL",
                   diag_pivot_thresh=0.1)
    return lu.solve


_BORDER_PATTERN = {}


def _bordered_csc(Jx, jw, row):
    """[[Jx, jw], [row]] as CSC, by scattering the data into a pattern cached per Jx pattern
    (``scipy.sparse.bmat`` cost about as much as the LU itself on the 1800-unknown disk)."""
    n, ip, ix = Jx.shape[0], Jx.indptr, Jx.indices
    key = (n, ix.size, hash(ip.tobytes()), hash(ix.tobytes()))
    pat = _BORDER_PATTERN.get(key)
    if pat is None:
        counts = np.diff(ip) + 1                       # every column gains the border row
        nip = np.zeros(n + 2, dtype=np.int64)
        nip[1:n + 1] = np.cumsum(counts)
        nip[n + 1] = nip[n] + n + 1                    # the dense border column
        end = nip[1:n + 1] - 1
        keep = np.ones(nip[n], dtype=bool)
        keep[end] = False
        old = np.flatnonzero(keep)
        nind = np.empty(nip[n + 1], dtype=np.int64)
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


class Tracer:
    """Traces frequency responses of one residual at one parameter vector ``p``.

    ``records`` are :class:`Record` objects evaluated at every accepted point on the full
    coefficients X (default ``records.default_records``: ``tip_amp_m`` if the system has a
    "tip" group, else ``amp_m``, and the hysteresis of contact 0); ``measure`` (a
    ``casadi_hbm.measure(...)`` or scalar Record) is added to them and becomes the branch's
    default measure (``meta["measure"]``, used by ``Branch.peak()``).  Measures are bound to
    the full residual here.  With ``options.condense`` the unknowns are the contact
    coordinates (``self.res`` is then a :class:`~casadi_hbm.condense.CondensedResidual`) and
    X is recovered at every accepted point.
    """

    def __init__(self, residual, p, records=None, options: ContinuationOptions | None = None,
                 predictor=None, step_rule=None, measure=None):
        self.opt = options or ContinuationOptions()
        self.res = condense(residual, self.opt.condense)
        self.condensed = self.res.condensed
        self.full = self.res.full if self.condensed else self.res
        self.p = check_array("p", p, shape=(len(residual.system.params),))
        # a condensed residual is solved tighter: its error reaches the full residual of the
        # recovered X amplified by |Bh^T dF/dr G(w)| (up to ~50 on the disk)
        self.tol = self.opt.tol * self.res.tol_scale
        records = list(default_records(self.full) if records is None else records)
        for r in records + ([] if measure is None else [measure]):
            if not isinstance(r, Record):
                raise ValueError("records and measure must be casadi_hbm Record objects "
                                 "(e.g. casadi_hbm.measure(...))")
        if measure is not None and all(r.name != measure.name for r in records):
            records.insert(0, measure)
        self.records = [r.bind(self.full) for r in records]
        names = [r.name for r in self.records]
        dup = sorted({n for n in names if names.count(n) > 1})
        if dup:
            raise ValueError(f"records must have distinct names; repeated: {dup}")
        self.measure = None if measure is None else measure.name
        self.predictor = predictor or TangentPredictor()
        self.step_rule = step_rule or IterationStepRule()
        self.r_scale = max(float(np.linalg.norm(residual.excitation(self.p))), 1e-300)
        self.xs = self.ws = None
        self.w0 = 0.0
        self._last_factor = None

    # -- scaled problem ---------------------------------------------------------------------
    def _unpack(self, y):
        return y[:-1] * self.xs, float(self.w0 + y[-1] * self.ws)

    def _pack(self, X, omega):
        return np.append(X / self.xs, (omega - self.w0) / self.ws)

    def full_X(self, X, omega):
        """Full harmonic coefficients of the unknowns X at omega."""
        return self.res.expand(X, omega, self.p)

    def _eval(self, y):
        X, w = self._unpack(y)
        R, J, Jw = self.res.evaluate(X, w, self.p)
        c = 1.0 / self.r_scale
        if J.shape[0] + 1 <= DENSE_LIMIT and sp.issparse(J):
            J = J.toarray()
        Jx = J * (self.xs * c)
        return R * c, (Jx, Jw * (self.ws * c))

    def _tangent(self, Jy, t_ref):
        """Unit tangent of R(y) = 0 oriented like t_ref: [Jy; t_ref^T] t = [0; 1].  When the
        corrector's last factorisation has the same border row (its hyperplane normal is the
        previous tangent) it is reused: its Jacobian is one converged Newton step away."""
        rhs = np.zeros(t_ref.size)
        rhs[-1] = 1.0
        last = self._last_factor
        solve = last[0] if last is not None and last[1] is t_ref else _bordered_factor(Jy, t_ref)
        t = solve(rhs)
        return t / np.linalg.norm(t)

    def _correct(self, y0, normal, y_ref, arc=None):
        """Newton on [R(y); c(y)] = 0 from y0, with c(y) = normal.(y - y_ref) (hyperplane) or,
        if arc is given, c(y) = ||y - y_ref|| - arc (the paper's sphere, Eq. 9).
        Returns (y, iterations, ||R||, Jy) or None."""
        y = y0.copy()
        best = np.inf
        self._last_factor = None
        for it in range(self.opt.max_newton + 1):
            R, Jy = self._eval(y)
            nr = float(np.linalg.norm(R))
            if not np.isfinite(nr) or nr > 1e6 * max(best, 1.0):
                return None
            best = min(best, nr)
            d = y - y_ref
            if arc is None:
                c, row = float(normal @ d), normal
            else:
                nd = float(np.linalg.norm(d))
                c, row = nd - arc, d / max(nd, 1e-300)
            if nr <= self.tol and abs(c) <= 1e-9 * max(arc or 1.0, 1.0):
                return y, it, nr, Jy
            if it == self.opt.max_newton:
                return None
            try:
                solve = _bordered_factor(Jy, row)
                dy = solve(-np.append(R, c))
            except (RuntimeError, ValueError, np.linalg.LinAlgError):
                return None
            self._last_factor = (solve, row)
            if not np.all(np.isfinite(dy)):
                return None
            y = y + dy
        return None

    def _start(self, f_start, f_end, x0=None):
        """The first point at f_start (Hz) and the scales of the range f_start..f_end (Hz)."""
        w0, w1 = 2 * np.pi * f_start, 2 * np.pi * f_end
        self.ws, self.w0 = abs(w1 - w0), w0
        if self.condensed and x0 is not None and np.size(x0) == self.full.nx:
            x0 = self.res.reduce(x0)             # full coefficients given: start from their Z
        first = solve_at(self.res, w0, self.p, x0=x0, tol=self.tol)
        if not first.success:
            return None, first.message
        xs = float(np.linalg.norm(first.x))
        if self.condensed:
            # contact coordinates start almost stuck and grow far more than X along the
            # branch; their frictionless motion is the natural scale (about half the points)
            xs = max(xs, float(np.linalg.norm(self.res.linear_solution(w0, self.p))))
        self.xs = self.opt.x_scale or max(xs, 1e-300)
        return first, ""

    # -- pseudo-arclength ---------------------------------------------------------------------
    @limit_blas
    @_keeps_partial("pseudo")
    def pseudo_arclength(self, f_start_hz, f_end_hz, x0=None) -> Branch:
        """Trace from ``f_start_hz`` to ``f_end_hz`` (Hz; either direction) by pseudo-arclength
        continuation: predictor (tangent by default), corrector on the hyperplane through the
        predictor orthogonal to the tangent, step adapted by ``step_rule``.  Folds are passed
        in both directions (the tangent orientation is carried by the bordered system).
        The branch ends at ``f_end_hz`` exactly (status completed), or with another status and
        what it has.  ``x0``: starting guess of the full coefficients at ``f_start_hz``."""
        t_wall = time.perf_counter()
        f_start, f_end = self._check_range(f_start_hz, f_end_hz)
        first, msg = self._start(f_start, f_end, x0)
        if first is None:
            return self._empty(f_start, f_end, "start_failed",
                               f"Newton failed at the start frequency {f_start} Hz: {msg}", t_wall)
        direction = np.sign(f_end - f_start)
        w_end = (2 * np.pi * f_end - self.w0) / self.ws
        w_beg = 0.0
        y = self._pack(first.x, 2 * np.pi * f_start)
        R, Jy = self._eval(y)
        e = np.zeros_like(y)
        e[-1] = direction
        t = self._tangent(Jy, e)
        pts = self._live = _Points(self)
        pts.add(y, 0.0, first.iterations, first.residual_norm)
        ys, ts = [y], [t]
        ds = self.opt.ds
        prog = self._prog = _Progress(self.opt.progress)
        status, message = "max_points", f"stopped at max_points = {self.opt.max_points}"
        while pts.n < self.opt.max_points:
            yp = self.predictor(ys, ts, ds)
            out = self._correct(yp, ts[-1], yp)
            ok = out is not None
            if ok:
                yn, its, nr, Jn = out
                step = yn - ys[-1]
                # reject a corrector that jumped backwards or far away (another branch)
                ok = step @ ts[-1] > 0 and np.linalg.norm(step) < 3 * ds
            if not ok:
                ds = self.step_rule.after_failure(ds)
                if ds < self.opt.ds_min:
                    status = "step_too_small"
                    message = (f"corrector failed with ds < ds_min = {self.opt.ds_min:g} "
                               f"at {pts.last_f:.6f} Hz")
                    break
                continue
            end = self._range_exit(pts, ys[-1], yn, ds, its, nr, direction, w_beg, w_end,
                                   f_start, f_end)
            if end is not None:
                status, message = end
                break
            pts.add(yn, ds, its, nr)
            ts.append(self._tangent(Jn, ts[-1]))
            ys.append(yn)
            if len(ys) > 3:
                ys.pop(0)
                ts.pop(0)
            prog(pts.n, pts.last_f, ds)
            ds = self.step_rule.after_success(ds, its)
            ds = min(ds, self.opt.max_domega / max(abs(ts[-1][-1]), 1e-12))
            ds = float(np.clip(ds, self.opt.ds_min, self.opt.ds_max))
        prog.close()
        return pts.branch(status, message, (f_start, f_end), "pseudo", t_wall)

    def _range_exit(self, pts, y_prev, y_new, ds, its, nr, direction, w_beg, w_end, f_start,
                    f_end):
        """Shared end handling of both solvers: a point past the end is replaced by the
        solution exactly at the end (status completed); a point before the start ends the
        branch (status left_range).  Returns (status, message) or None to go on."""
        if direction * (y_new[-1] - w_end) >= 0:
            fin = self._land(y_prev, y_new, w_end)
            if fin is None:
                return "failed", "could not converge the end point"
            pts.add(fin[0], np.linalg.norm(fin[0] - y_prev), fin[1], fin[2])
            return "completed", f"traced {f_start:g} -> {f_end:g} Hz"
        if direction * (y_new[-1] - w_beg) < 0:
            pts.add(y_new, ds, its, nr)
            return "left_range", f"the branch turned back out of the range at {f_start:g} Hz"
        return None

    def _land(self, y_prev, y_new, w_end):
        """The point at omega = omega_end, by Newton at fixed frequency from the chord."""
        a = (w_end - y_prev[-1]) / (y_new[-1] - y_prev[-1])
        yg = y_prev + a * (y_new - y_prev)
        X0, w = self._unpack(yg)
        sol = solve_at(self.res, self.w0 + w_end * self.ws, self.p, x0=X0, tol=self.tol,
                       max_iter=self.opt.max_newton)
        if not sol.success:
            return None
        return self._pack(sol.x, self.w0 + w_end * self.ws), sol.iterations, sol.residual_norm

    # -- the paper's solver -------------------------------------------------------------------
    @limit_blas
    @_keeps_partial("paper")
    def paper(self, f_start_hz, f_end_hz, m: int = 4, df_init_hz: float | None = None,
              x0=None) -> Branch:
        """The arc-length solver of Section 2, step by step.

        1) m Newton solutions at fixed frequencies ``f_start_hz + q*df_init_hz`` (weakly nonlinear
           region), arc-length control variables ``s_q = sum ||Y_{p+1} - Y_p||`` (Eq. 10).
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
        t_wall = time.perf_counter()
        f_start, f_end = self._check_range(f_start_hz, f_end_hz)
        m = check_int("m", m, lo=2, hi=10)
        first, msg = self._start(f_start, f_end, x0)
        if first is None:
            return self._empty(f_start, f_end, "start_failed",
                               f"Newton failed at the start frequency {f_start} Hz: {msg}", t_wall)
        direction = np.sign(f_end - f_start)
        if df_init_hz is None:
            df_init_hz = 0.02 * (f_end - f_start) / m
        df_init = direction * abs(check_real(
            "df_init_hz", df_init_hz, lo=0, lo_open=True, hi=abs(f_end - f_start) / (m - 1),
            hi_open=True, hint="the m initial solutions must lie inside the range"))
        pts = self._live = _Points(self)
        Ys, S = [], []
        x = first.x
        for q in range(m):                                   # step 1
            f = f_start + q * df_init
            sol = first if q == 0 else solve_at(self.res, 2 * np.pi * f, self.p, x0=x,
                                                tol=self.tol)
            if not sol.success:
                return pts.branch("start_failed", f"initial Newton solution {q} failed at {f} Hz",
                                  (f_start, f_end), "paper", t_wall)
            x = sol.x
            Y = self._pack(sol.x, 2 * np.pi * f)
            S.append(0.0 if q == 0 else S[-1] + float(np.linalg.norm(Y - Ys[-1])))   # Eq. 10
            Ys.append(Y)
            pts.add(Y, 0.0 if q == 0 else S[-1] - S[-2], sol.iterations, sol.residual_norm)
        w_end = (2 * np.pi * f_end - self.w0) / self.ws
        w_beg = 0.0
        ds0 = ds = self.opt.ds
        prog = self._prog = _Progress(self.opt.progress)
        status, message = "max_points", f"stopped at max_points = {self.opt.max_points}"
        while pts.n < self.opt.max_points:
            s_j = S[-1] + ds                                               # Eq. 11
            Yp = _lagrange(S[-m:], Ys[-m:], s_j)                           # Eq. 12
            out = self._correct(Yp, None, Ys[-1], arc=ds)                  # Eqs. 13-16
            ok = out is not None
            if ok:
                Yn, its, nr, _ = out
                ok = (Yn - Ys[-1]) @ (Ys[-1] - Ys[-2]) > 0                 # no turning back
            if not ok:
                ds *= 0.5
                if ds < self.opt.ds_min:
                    status = "step_too_small"
                    message = f"corrector failed with ds < ds_min at {pts.last_f:.6f} Hz"
                    break
                continue
            end = self._range_exit(pts, Ys[-1], Yn, ds, its, nr, direction, w_beg, w_end,
                                   f_start, f_end)
            if end is not None:
                status, message = end
                break
            pts.add(Yn, ds, its, nr)
            Ys.append(Yn)
            S.append(s_j)
            prog(pts.n, pts.last_f, ds)
            ds = min(2 * ds, ds0)
        prog.close()
        return pts.branch(status, message, (f_start, f_end), "paper", t_wall)

    # -- peak refinement ----------------------------------------------------------------------
    WINDOW_FRACTION = 5e-3
    """Half-width of the band scanned around a peak, as a fraction of the range."""

    def peak_band(self, branch) -> float:
        """Half-width (rad/s) of the frequency band one ``refine_peak`` scans."""
        return self.WINDOW_FRACTION * float(branch.meta["omega_scale"])

    @limit_blas
    def refine_peak(self, branch, record, k, window_fraction=None, grid_fraction=2e-4,
                    max_extra=200) -> Peak:
        """Maximise a scalar record (a name or a bound Record) along the branch around
        point k; returns a :class:`~casadi_hbm.results.Peak`.

        The peak of a friction-damped response carries a fine sawtooth (stick/slip switching
        between AFT time samples, ~1e-4 relative and ~0.01 Hz wide on the disk; on a small
        chain ~1e-3 and 3e-5 Hz wide), so a local search from the best point would stop on
        whichever tooth is nearest.  The search therefore covers a fixed band of frequency,
        the same for any branch of the same response: a coarse scan of the arc through the
        neighbouring points (and all points within the band of point k) finds the envelope's
        maximum, the band ``+- window_fraction * |range|`` around it is scanned with trials
        at the absolute frequencies ``j * grid_fraction * |range|`` (the same for any
        branch), and the best of them is refined by a bounded Brent search between its two
        grid neighbours.  Then every gap between trials where the measure could exceed the
        best trial -- by :func:`~casadi_hbm.results.gap_bounds`, ``(v_a + v_b + 2 L h) / 2``
        with h the gap's width and L the steepest slope of the gap and its two neighbours, per
        arc length (h the longer of the chord between the two trials and their arc positions'
        gap) and per frequency -- is bisected, highest bound first, until no gap can (by more
        than 1e-7 relative) or is shorter than 2e-7 of the arc, at most ``max_extra``
        trials: a tooth narrower than the grid is found; if one was, the bisection goes on to
        1e-9 relative and so converges on its top (the gaps next to the best trial always
        could).  Each grid and Brent trial is the quadratic Lagrange interpolant (Eq. 12) of
        the nearest points, shifted by the previous trial's correction, each bisection trial
        the middle of its gap's two trials, corrected onto R = 0 on the hyperplane orthogonal
        to the local chord (so folds are fine).  The largest trial wins; the grid and Brent
        trials are those of the search before the bisection was added, so the result is never
        below that search's.
        """
        if isinstance(record, str):
            rec = next((r for r in self.records if r.name == record), None)
            if rec is None:
                raise ValueError(f"record {record!r} is not one of this tracer's records "
                                 f"{[r.name for r in self.records]}")
        else:
            rec = record
        name = rec.name
        self._set_scales(branch)
        wf = self.WINDOW_FRACTION if window_fraction is None else window_fraction
        band = wf * self.ws
        lo, hi = self._peak_window(branch, k, band)
        vk = float(rec(branch.X[k], branch.omega[k], self.p)) if name not in branch.records \
            else float(branch.records[name][k])
        out = self._refine_on_arc(branch, rec, lo, hi, band, grid_fraction * self.ws, max_extra)
        if out is not None and out[0] >= vk:
            return Peak(*out)
        return Peak(vk, float(branch.freq_hz[k]), branch.X[k].copy(), float(branch.omega[k]))

    def _set_scales(self, branch):
        if branch.meta.get("condensed", False) != self.condensed:
            raise ValueError("the branch was traced with another condensation setting")
        self.xs = branch.meta["x_scale"]
        self.ws = branch.meta["omega_scale"]
        self.w0 = branch.meta.get("omega_offset", 0.0)

    @staticmethod
    def _peak_window(branch, k, band):
        """First and last point of the arc refine_peak searches around point k: the points
        within ``band`` (rad/s) of it and its two neighbours."""
        w = branch.omega
        near = np.flatnonzero(np.abs(w - w[k]) <= band)
        return (max(min(near.min(), k - 1), 0),
                min(max(near.max(), k + 1), branch.n_points - 1))

    def _arc(self, branch, lo, hi):
        """Packed unknowns of points lo..hi and their arc positions from point lo."""
        U = branch.unknowns
        Y = [self._pack(U[i], branch.omega[i]) for i in range(lo, hi + 1)]
        s = np.concatenate([[0.0], np.cumsum([np.linalg.norm(b - a) for a, b in zip(Y, Y[1:])])])
        return Y, s

    def _between(self, rec, cache):
        """Trial function for _bisect_gaps: at arc position sig, the middle of the chord of two
        corrected trials ya, yb, corrected on the hyperplane orthogonal to it."""
        def between(sig, ya, yb):
            chord = yb - ya
            nc = np.linalg.norm(chord)
            if not nc > 0:
                return np.inf
            yp = 0.5 * (ya + yb)
            out = self._correct(yp, chord / nc, yp)
            if out is None:
                cache[sig] = (-np.inf, None, None, None)
                return np.inf
            X, w = self._unpack(out[0])
            X = self.full_X(X, w)
            v = float(rec(X, w, self.p))
            cache[sig] = (v, X, w, out[0])
            return -v
        return between

    def _screen(self, branch, record, g, beat, budget=12):
        """Whether the measure could exceed ``beat`` in the gap between branch points g and
        g + 1: bisect it (as refine_peak does, slopes from the neighbouring gaps too) while
        a part could, at most ``budget`` trials.  Returns (the best trial as a Peak or None,
        True if a trial exceeds ``beat`` or the budget ran out first)."""
        self._set_scales(branch)
        rec = record
        lo, hi = max(g - 1, 0), min(g + 2, branch.n_points - 1)
        Y, _ = self._arc(branch, lo, hi)
        s = np.asarray(branch.s[lo:hi + 1], float) - float(branch.s[lo])   # the traced arc
        vals = branch.records.get(rec.name)
        cache = {}
        for j, i in enumerate(range(lo, hi + 1)):
            v = float(vals[i]) if vals is not None else float(rec(branch.X[i], branch.omega[i],
                                                                  self.p))
            cache[float(s[j])] = (v if np.isfinite(v) else -np.inf, branch.X[i],
                                  float(branch.omega[i]), Y[j])
        points = set(cache)
        a, b = s[g - lo], s[g + 1 - lo]
        done = self._bisect_gaps(self._between(rec, cache), cache, a, b,
                                 1e-7 * (s[-1] - s[0]) + 1e-14, budget, target=beat,
                                 context=True)
        trials = [c for q, c in cache.items() if q not in points and c[1] is not None]
        top = max(trials, key=lambda c: c[0]) if trials else None
        pk = None if top is None else Peak(top[0], top[2] / (2 * np.pi), top[1], top[2])
        return pk, (not done) or (pk is not None and pk.value > beat)

    def _refine_on_arc(self, branch, rec, lo, hi, band, dw, max_extra):
        Y, s = self._arc(branch, lo, hi)
        cache = {}
        shift = [np.zeros_like(Y[0])]

        def predict(sig):
            i = int(np.clip(np.searchsorted(s, sig) - 1, 0, len(Y) - 2))
            j = int(np.clip(i - 1 if sig - s[i] < s[i + 1] - sig else i, 0, len(Y) - 3))
            return _lagrange(s[j:j + 3], Y[j:j + 3], sig), i

        def neg(sig):
            yl, i = predict(sig)
            yp = yl + shift[0]
            chord = (Y[i + 1] - Y[i]) / np.linalg.norm(Y[i + 1] - Y[i])
            out = self._correct(yp, chord, yp)
            if out is None:
                return np.inf
            shift[0] = out[0] - yl                      # the next trial starts corrected
            X, w = self._unpack(out[0])
            X = self.full_X(X, w)
            v = float(rec(X, w, self.p))
            cache[sig] = (v, X, w, out[0])
            return -v

        coarse = np.linspace(s[0], s[-1], 17)
        cv = -np.array([neg(g) for g in coarse])
        ok = np.isfinite(cv)
        w_lo, w_hi = _envelope_max(np.array([cache[g][2] for g in coarse[ok]]), cv[ok])
        # trials at the absolute frequencies j*dw inside the band around the envelope's
        # maximum (the same frequencies for any branch), placed on the arc where the
        # interpolant crosses them (no solves; several crossings near a fold)
        fine = np.linspace(s[0], s[-1], 2001)
        wf = self.w0 + np.array([predict(g)[0][-1] for g in fine]) * self.ws
        targets = dw * np.arange(np.ceil((w_lo - band) / dw), np.floor((w_hi + band) / dw) + 1)
        grid = []
        for wt in targets:
            d = wf - wt
            i = np.flatnonzero(d[:-1] * d[1:] <= 0)
            i = i[d[i] != d[i + 1]]
            grid.extend(fine[i] + (fine[i + 1] - fine[i]) * d[i] / (d[i] - d[i + 1]))
        grid = np.unique(grid)
        if grid.size < 3:
            grid = np.linspace(s[0], s[-1], 9)
        vals = np.array([neg(g) for g in grid])
        xatol = 1e-7 * (s[-1] - s[0]) + 1e-14
        # Brent between the best grid trial's grid neighbours: the envelope's peak tooth
        g = int(np.argmin(vals))
        minimize_scalar(neg, bounds=(grid[max(g - 1, 0)], grid[min(g + 1, grid.size - 1)]),
                        method="bounded", options={"xatol": xatol})
        # teeth narrower than the grid: bisect the gaps that could hold a value higher by
        # 1e-7 relative, and, if one did, converge on it to 1e-9 (Brent has converged on the
        # grid's best tooth: proving it to 1e-9 cost the corrections of a second search)
        top = max((c[0] for c in cache.values()), default=-np.inf)
        between = self._between(rec, cache)
        n0 = len(cache)
        self._bisect_gaps(between, cache, grid[0], grid[-1], xatol, max_extra, rtol=1e-7)
        if max((c[0] for c in cache.values()), default=-np.inf) > top:
            self._bisect_gaps(between, cache, grid[0], grid[-1], xatol,
                              max_extra - (len(cache) - n0))
        good = [t for t in cache.values() if t[1] is not None]
        if not good:
            return None
        v, X, w, _ = max(good, key=lambda t: t[0])
        return v, w / (2 * np.pi), X, w

    @staticmethod
    def _bisect_gaps(between, cache, a, b, xatol, budget, rtol=1e-9, target=-np.inf,
                     context=False):
        """Bisect (in arc length), highest bound first, the gaps between the trials in [a, b]
        (``cache``: arc position -> (v, X, omega, y)) whose bound
        :func:`~casadi_hbm.results.gap_bounds` exceeds the best trial and ``target`` by more
        than ``rtol`` relative, while wider than 2 xatol of arc, at most ``budget`` trials.
        With ``context`` the trials just outside [a, b] give the outer gaps' slopes.
        Returns True if it stopped because no gap could, False if the budget ran out."""
        lo, hi = a, b
        if context:
            keys = np.array(sorted(cache))
            lo = keys[max(np.searchsorted(keys, a) - 1, 0)]
            hi = keys[min(np.searchsorted(keys, b, side="right"), keys.size - 1)]
        for _ in range(budget):
            sig = np.array(sorted(g for g in cache if lo <= g <= hi))
            if sig.size < 2:
                return True
            v = np.array([cache[g][0] for g in sig])
            w = np.array([np.nan if cache[g][2] is None else cache[g][2] for g in sig])
            # the gaps' lengths: the chords between the trials, or their arc positions' gap
            # if longer (the positions are keys: the predictor can jump along the branch
            # within a tiny step of them; a traced arc is longer than its chord)
            ys = [cache[g][3] for g in sig]
            h = np.array([np.nan if ya is None or yb is None else np.linalg.norm(yb - ya)
                          for ya, yb in zip(ys, ys[1:])])
            h = np.maximum(h, np.diff(sig))
            bound = gap_bounds(v, w, np.r_[0.0, np.cumsum(np.nan_to_num(h, nan=0.0))])
            best = max(v.max(), target)
            mid = 0.5 * (sig[:-1] + sig[1:])
            bound[~(h > 2 * xatol) | (mid <= sig[:-1]) | (mid >= sig[1:])
                  | (sig[:-1] < a) | (sig[1:] > b)] = -np.inf
            j = int(np.argmax(bound))
            if not np.isfinite(bound[j]) or bound[j] <= best + rtol * abs(best):
                return True
            between(mid[j], ys[j], ys[j + 1])
        return False

    # -- helpers ------------------------------------------------------------------------------
    def _check_range(self, f_start_hz, f_end_hz):
        return _check_range(f_start_hz, f_end_hz)

    def _empty(self, f_start, f_end, status, message, t_wall):
        pts = _Points(self)
        return pts.branch(status, message, (f_start, f_end), "none", t_wall)


class _Points:
    """Accumulates accepted points and their records."""

    def __init__(self, tracer):
        self.tr = tracer
        self.y, self.X, self.ds, self.it, self.nr = [], [], [], [], []
        self.rec = {r.name: [] for r in tracer.records}

    @property
    def n(self):
        return len(self.y)

    @property
    def last_f(self):
        return self.tr._unpack(self.y[-1])[1] / (2 * np.pi) if self.y else float("nan")

    def trim(self):
        """Drop a point whose add() was cut short (by an interrupt): all lists equally long."""
        n = min(map(len, [self.y, self.X, self.ds, self.it, self.nr, *self.rec.values()]))
        for v in [self.y, self.X, self.ds, self.it, self.nr, *self.rec.values()]:
            del v[n:]

    def add(self, y, ds, its, nr):
        self.y.append(y)
        self.ds.append(float(ds))
        self.it.append(int(its))
        self.nr.append(float(nr))
        X, w = self.tr._unpack(y)
        X = self.tr.full_X(X, w)
        self.X.append(X)
        for r in self.tr.records:
            self.rec[r.name].append(r(X, w, self.tr.p))

    def branch(self, status, message, f_range, solver, t_wall):
        tr = self.tr
        nx = tr.full.nx
        Z = None
        if self.y:
            Yarr = np.array(self.y)
            X = np.array(self.X)
            if tr.condensed:
                Z = Yarr[:, :-1] * tr.xs
            omega = tr.w0 + Yarr[:, -1] * tr.ws
            s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(Yarr, axis=0), axis=1))])
        else:
            X, omega, s = np.zeros((0, nx)), np.zeros(0), np.zeros(0)
            if tr.condensed:
                Z = np.zeros((0, tr.res.nx))
        recs = {k: np.array(v) for k, v in self.rec.items()}
        meta = {"solver": solver, "nh": tr.res.layout.nh, "nt": tr.res.layout.nt,
                "system": tr.res.system.name, "p": dict(zip(tr.res.system.param_names,
                                                            map(float, tr.p))),
                "x_scale": tr.xs, "omega_scale": tr.ws, "omega_offset": tr.w0,
                "tol": tr.opt.tol,
                "condensed": tr.condensed, "unknowns": tr.res.nx,
                "measure": tr.measure or next((k for k, v in recs.items() if v.ndim == 1), None),
                "versions": versions(), "timestamp_utc": _utc_now()}
        return Branch(omega=omega, X=X, s=s, ds=np.array(self.ds), newton_iterations=np.array(
            self.it, dtype=int), residual_norm=np.array(self.nr), status=status, message=message,
            f_range_hz=f_range, records=recs, meta=meta, wall_s=time.perf_counter() - t_wall,
            tracer=tr, Z=Z)


def _envelope_max(w, v):
    """Frequency interval that holds the maximum of samples (w, v) of a sawtoothed curve: the
    vertex of a least-squares parabola (the smooth envelope; a plain argmax of coarse samples
    follows the stick/slip teeth) together with every sample within twice the fit's largest
    deviation (the teeth's height) of the best one."""
    if w.size == 0:
        return float("nan"), float("nan")
    k = int(np.argmax(v))
    lo = hi = float(w[k])
    if w.size >= 5:
        c = np.polyfit(w - w[k], v, 2)
        dev = np.abs(np.polyval(c, w - w[k]) - v).max()
        near = w[v >= v[k] - 2 * dev]
        lo, hi = float(near.min()), float(near.max())
        if c[0] < 0:
            wv = float(w[k] - c[1] / (2 * c[0]))
            if w.min() <= wv <= w.max():
                lo, hi = min(lo, wv), max(hi, wv)
    return lo, hi


def _lagrange(s, Y, s_new):
    """Lagrange extrapolation/interpolation of the points Y at arc positions s (Eq. 12)."""
    out = np.zeros_like(Y[0])
    for p_, (sp_, Yp) in enumerate(zip(s, Y)):
        L = 1.0
        for q, sq in enumerate(s):
            if q != p_:
                L *= (s_new - sq) / (sp_ - sq)
        out = out + L * Yp
    return out


@limit_blas
def trace_frf(residual, p, f_start_hz, f_end_hz, solver="pseudo", records=None,
              options: ContinuationOptions | None = None, measure=None, check_units=True,
              **kw) -> Branch:
    """Frequency response of ``residual`` at parameters ``p`` from ``f_start_hz`` to
    ``f_end_hz`` (both in Hz; either direction) with the ``"pseudo"`` (default) or
    ``"paper"`` solver (``**kw``: ``x0``, and ``m``, ``df_init_hz`` of the paper's solver).

    ``records``: :class:`Record` objects evaluated at every point (default
    ``records.default_records``: ``tip_amp_m`` if the system has a "tip" DOF group, else
    ``amp_m``, the largest amplitude over every DOF; and the hysteresis of contact 0).
    ``measure``: a ``casadi_hbm.measure(...)`` (or any scalar Record) recorded as well and
    made the branch's default for ``Branch.peak()``.

    ``check_units``: refuse a range that is plainly angular frequencies passed as Hz (see
    :func:`check_frequency_range`); ``False`` skips the check."""
    f_start_hz, f_end_hz = _check_range(f_start_hz, f_end_hz)
    if solver not in ("pseudo", "paper"):
        raise ValueError(f"solver = {solver!r} is not allowed; allowed 'pseudo' or 'paper'")
    tr = Tracer(residual, p, records=records, options=options, measure=measure)
    if check_units:
        check_frequency_range(tr.full, tr.p, f_start_hz, f_end_hz)
    if solver == "pseudo":
        return tr.pseudo_arclength(f_start_hz, f_end_hz, **kw)
    return tr.paper(f_start_hz, f_end_hz, **kw)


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


def _modes(system, p, h, bonded, near_hz=None, k=6):
    """(frequencies in Hz, modal force of harmonic h's excitation per mode relative to the
    modal forces' root sum of squares), ascending."""
    import scipy.linalg as sla
    n = system.ndof
    K = system.K + sum(t[2](h) * t[0] for t in system.harmonic_terms)
    if bonded and system.contacts:
        kx = system.contact_values(p)[:, 0]
        B = system.contact_matrix()
        K = K + B.T @ sp.diags(kx) @ B
    if n <= MODES_DENSE_LIMIT:
        lam, V = sla.eigh(sp.csr_matrix(K).toarray(), system.M.toarray(), check_finite=False)
    else:
        if near_hz is None:
            raise ValueError("near_hz is required for a system this large")
        lam, V = spla.eigsh(sp.csc_matrix(K), k=min(k, n - 2), M=sp.csc_matrix(system.M),
                            sigma=(2 * np.pi * near_hz) ** 2, which="LM")
    order = np.argsort(lam.real)
    lam, V = lam.real[order], V[:, order]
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
    Minv_F = spla.spsolve(sp.csc_matrix(system.M), F.T).reshape(n, 2)
    ref = float(np.sqrt(max(np.sum(F.T * Minv_F), 0.0)))
    return np.sqrt(np.clip(lam, 0.0, None)) / (2 * np.pi), q / ref if ref > 0 else q * 0.0


def _mode_bands(residual, p, lo, hi, rtol=1e-6):
    """(a, b) Hz intervals where a resonance of a forced harmonic can lie, for ranges near
    [lo, hi] Hz and near [lo, hi] / (2 pi): per mode that the excitation of harmonic h
    forces (relative modal force above ``rtol``; the modes of the other nodal diameters
    of a tuned disk are not), frictionless .. bonded, divided by h (cached on the residual
    per harmonic and contact stiffnesses)."""
    sysm = residual.system
    kx = tuple(float(v) for v in sysm.contact_values(p)[:, 0]) if sysm.contacts else ()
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
