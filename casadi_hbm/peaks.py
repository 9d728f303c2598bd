"""Peak refinement: the maximum of a response measure along a traced branch, located between
its points by corrected solutions on the branch.

A function of the branch (plain data: points, records, the continuation's scales in
``branch.meta``) and of the problem it was traced from (:class:`~casadi_hbm.continuation.
FRFProblem`: the residual, parameters and records), so a saved, loaded or unpickled branch is
refined as well as one straight from a trace once its problem is given again.
``Branch.peak()`` calls :func:`refine_peak` with the problem the trace attached to the branch.
"""
from __future__ import annotations

import numpy as np
from scipy.optimize import minimize_scalar

from ._threads import limit_blas
from .continuation import BorderedCorrector, FRFProblem, lagrange
from .results import Peak, gap_bounds

WINDOW_FRACTION = 5e-3
"""Half-width of the band scanned around a peak, as a fraction of the range."""


def peak_band(branch, window_fraction=WINDOW_FRACTION) -> float:
    """Half-width (rad/s) of the frequency band one :func:`refine_near` scans."""
    return window_fraction * float(branch.meta["omega_scale"])


def as_problem(branch, problem=None) -> FRFProblem:
    """The problem to refine ``branch`` with: ``problem`` (an :class:`FRFProblem`, or the
    residual the branch was traced with, rebuilt by :meth:`FRFProblem.for_branch`), else the
    problem the trace attached to the branch (``branch.problem``)."""
    if problem is None:
        problem = branch.problem
    if problem is None:
        raise ValueError("refining a peak needs the branch's problem: pass problem= (the "
                         "FRFProblem or the residual it was traced with); a loaded or unpickled "
                         "branch does not keep it")
    if not isinstance(problem, FRFProblem):
        problem = FRFProblem.for_branch(problem, branch)
    return problem


@limit_blas
def refine_peak(branch, problem=None, measure=None) -> Peak:
    """The largest value of a scalar measure along the whole branch, located between points,
    as a :class:`~casadi_hbm.results.Peak` ``(value, f_hz, X, omega)`` with its ``counters``
    (the refinement's residual evaluations, factorisations, Newton iterations and corrected
    trials) and ``kind`` (``stationary``, ``corner`` or ``point``).

    ``problem``: see :func:`as_problem` (default: ``branch.problem``).  ``measure``: a record
    name (default ``branch.default_measure``) or a ``casadi_hbm.measure(...)``.

    The peak is solved, not scanned: from the best point, the extended system R = 0, dm/ds = 0
    (the stationarity of the measure along the branch; :class:`_Stationary`) by secant steps
    on the slope along a tangent chart centred on the point -- a few corrected trials.  Then
    the global check: every gap between points where the measure could exceed that peak
    (:func:`~casadi_hbm.results.gap_bounds`, a slope bound of twice the steepest neighbouring
    slope), highest bound first, is bounded again with the exact slopes at its two points
    (one evaluation each: a gap whose slope changes sign holds a maximum, one of a single
    sign shows a hump inside as a trapezoid defect), then screened by a few bisections, and
    where a trial beats the peak (or the screen could not rule the gap out) the extended
    system is solved from its best trial; the largest wins (a best point at an end of the
    range is not solved around, its gap is).  Where the solution closes on a corner of the
    branch instead (an AFT sample switching between stick and slip, or the measure's
    maximising blade or instant changing: the slope jumps, and the measure is a sawtooth of
    teeth with no stationary point, e.g. the bladed disk at Nt = 256) the teeth in a fixed
    band around it are searched with their slopes (:func:`_teeth`; each tooth's top solved
    where its two sides' tangent lines meet): no equation tells which tooth is the highest.
    ``Peak.kind`` says which case the peak is.  A hump that lies wholly inside one gap is
    found only if the gap's arc or slopes betray it: the bound uses the points alone."""
    problem = as_problem(branch, problem)
    name, vals, rec = branch.resolve_measure(measure, problem)
    if vals.size == 0:
        raise ValueError("the branch has no points")
    k = int(np.nanargmax(vals))
    best = _point_peak(branch, vals, k)
    n = vals.size
    if rec is None or n < 3:
        return best
    cor = BorderedCorrector.for_branch(problem, branch)
    st = _Stationary(cor, rec)
    band = peak_band(branch)
    covered = np.zeros(n - 1, bool)       # gaps searched already
    Y = [cor.pack(x, w) for x, w in zip(branch.unknowns, branch.omega)]

    def solve(y, i, j, known, step=None):
        """The extended system from y (on the branch, in the arc of points i..j); a corner:
        the teeth searched around the branch point of i..j nearest to y (:func:`_teeth`)."""
        out = st.solve(y, Y[j] - Y[i], known=known, step=step)
        if out is not None and not out[1]:
            return out[0]
        m = min(range(i, j + 1), key=lambda q: np.linalg.norm(y - Y[q]))
        lo, hi = _peak_window(branch, m, band)
        covered[lo:hi] = True
        st.corners += 1
        pk = _teeth(st, branch, m, band)
        cands = [q for q in (pk, None if out is None else out[0]) if q is not None]
        return max(cands, key=lambda q: q.value) if cands else _point_peak(branch, vals, m)

    slopes = {}

    def _slope_bound(g):
        """How high the measure could rise in the gap between points g and g + 1, from the
        exact slopes at both (one evaluation each, no correction): as in :func:`_teeth`."""
        for i in (g, g + 1):
            if i not in slopes:
                orient = Y[min(i + 1, n - 1)] - Y[max(i - 1, 0)]
                out = cor.correct(Y[i], orient, Y[i])
                slopes[i] = None if out is None else st.slope(out[0], out[3], orient)[:2]
        if slopes[g] is None or slopes[g + 1] is None:
            return np.inf
        (ga, va), (gb, vb) = slopes[g], slopes[g + 1]
        h = max(float(np.linalg.norm(Y[g + 1] - Y[g])), abs(branch.s[g + 1] - branch.s[g]))
        return _gap_bound(va, ga, vb, gb, h)

    if 0 < k < n - 1:
        covered[k - 1:k + 1] = True
        corners = st.corners
        best = max(best, solve(Y[k], k - 1, k + 1, [Y[k - 1], Y[k + 1]]),
                   key=lambda q: q.value)
        if st.corners == corners and problem.full.system.contacts:
            # a friction contact makes the measure piecewise smooth (an AFT sample switching
            # between stick and slip is a corner): a stationary point found near the best
            # point need not be the highest tooth near it (Table 1 disk, Nt = 270: a smooth
            # maximum 0.036 % below a corner 0.02 Hz away, between points), so the teeth in
            # the band around it are searched as for a corner
            lo, hi = _peak_window(branch, k, band)
            covered[lo:hi] = True
            st.corners += 1
            pk = _teeth(st, branch, k, band)
            if pk is not None and pk.value > best.value:
                best = pk
    # every other gap between points where the measure could exceed the best so far
    # (gap_bounds: arithmetic only), highest bound first: screened by a few bisections,
    # solved from its best trial only if it still could
    v = np.where(np.isfinite(vals), vals, -np.inf)
    bound = gap_bounds(v, branch.omega, branch.s)
    for g in np.argsort(-bound, kind="stable"):
        if bound[g] <= best.value:
            break
        if covered[g]:
            continue
        covered[g] = True
        if _slope_bound(g) <= best.value * (1 + 1e-10):
            continue
        pk, y, step, could = _screen(cor, branch, rec, g, best.value)
        if could:
            start = y if y is not None else Y[g if v[g] >= v[g + 1] else g + 1]
            q = solve(start, g, g + 1, [Y[g], Y[g + 1]], step)
            pk = q if pk is None else max(pk, q, key=lambda c: c.value)
        if pk is not None and pk.value > best.value:
            best = pk
    counts = dict(cor.counters.as_dict(), trials=st.trials, corners=st.corners)
    return Peak(*best, counters=counts, kind=best.kind)


class _Stationary:
    """The extended system of a peak, ``R(y) = 0`` and ``g(y) = dm/ds = 0`` (m the measure, s
    the arc length of the branch), solved with the R block eliminated: each trial is a point
    corrected onto R = 0 (:meth:`BorderedCorrector.correct`, a few Newton iterations from a
    Lagrange prediction of the trials before) on a hyperplane of a chart of the branch; at it
    ``g = grad m . t`` with the exact unit tangent t (the null vector of the bordered Jacobian
    [J_X, J_omega; t_c], one factorisation) and grad m . t by a central difference of the
    measure along the tangent line (the measure is any record; m is smooth along the tangent
    line even where the branch has a stick/slip corner).  The scalar equation g = 0 is solved
    in a bracket g > 0 > g by secant steps (the second derivative of the extended system by
    differences of the exact g in the tangent direction), safeguarded by bisection; where the
    branch has a corner instead (an AFT sample switching between stick and slip: J and so g
    jump, and the maximum is the corner) the step is the intersection of the two sides' tangent
    lines -- the corner is where the two smooth pieces of the branch meet, so this converges as
    fast.  Either way the iteration stops when the intersection of the bracket's tangent lines
    (an upper bound of a concave maximum) exceeds the better end by at most 1e-10 relative."""

    H = 1e-6
    """Step of the central difference of the measure along the unit tangent (scaled units)."""

    def __init__(self, cor, rec):
        self.cor, self.rec = cor, rec
        self.trials = 0
        self.corners = 0

    def measure(self, y):
        X, w = self.cor.unpack(y)
        X = self.cor.full_X(X, w)
        return float(self.rec(X, w, self.cor.p)), X, w

    def step(self, y):
        return self.H * max(1.0, float(np.linalg.norm(y)))

    def slope(self, y, Jy, orient):
        """(g, v, X, omega, unit tangent) at a point y on the branch with Jacobian Jy.  The
        tangent comes from the corrector's last factorisation when it has the same border row
        and its null vector is one of Jy to 1e-9 (its Jacobian is one converged Newton step
        away; the exact Jenkins Jacobian is the same once the stick/slip pattern settled),
        else from a new one."""
        rhs = np.zeros(y.size)
        rhs[-1] = 1.0
        last = self.cor.last_factor
        t = None
        if last is not None and last[1] is orient:
            t = last[0](rhs)
            Jx, jw = Jy
            r = Jx @ t[:-1] + jw * t[-1]
            if not np.linalg.norm(r) <= 1e-9 * _norm1(Jx, jw) * np.linalg.norm(t):
                t = None
        if t is None:
            t = self.cor.solver(Jy, orient)(rhs)
        t /= np.linalg.norm(t)
        v, X, w = self.measure(y)
        h = self.step(y)
        g = (self.measure(y + h * t)[0] - self.measure(y - h * t)[0]) / (2 * h)
        return g, v, X, w, t

    def corrected(self, yp, normal, y_ref, dref):
        """The trial corrected from yp on the hyperplane normal . (y - y_ref) = 0, with y_ref
        moving by ``dref`` per unit of the chart's parameter: (dm/dparameter, v, X, omega, y)
        or None."""
        out = self.cor.correct(yp, normal, y_ref)
        self.trials += 1
        if out is None:
            return None
        y = out[0]
        g, v, X, w, t = self.slope(y, out[3], normal)
        # ds/dparameter on the moving hyperplane: normal . dy = normal . dref, dy = t ds
        ds = float(normal @ dref) / float(normal @ t)
        return g * ds, v, X, w, y, t * ds

    def noise(self, c):
        """The rounding of the difference quotient of trial c."""
        return 64 * np.finfo(float).eps * abs(c[1]) / self.step(c[4])

    def bracket_max(self, trial, cache, a, b, max_iter=40, rtol=1e-10):
        """The maximum in [a, b] (``cache[a]``, ``cache[b]``: trials with slopes > 0 > 0):
        secant steps on the slope through the last two trials while it shrinks, the
        intersection of the bracket's two tangent lines once it has not shrunk twice (a
        corner), bisection when a step leaves the bracket; until the slope vanishes (to its
        rounding) or the tangent lines' intersection is within ``rtol`` of the better end.
        Returns (the best trial, smooth)."""
        ca, cb = cache[a], cache[b]
        last = [(a, ca), (b, cb)]
        scale = max(abs(ca[0]), abs(cb[0]))
        stuck = 0
        for _ in range(max_iter):
            ga, va, gb, vb = ca[0], ca[1], cb[0], cb[1]
            h = b - a
            s_int = (vb - va + ga * a - gb * b) / (ga - gb)
            top = max(va, vb)
            if not va + ga * (s_int - a) - top > rtol * abs(top) \
                    or h <= 1e-13 * max(abs(a), abs(b), 1.0):
                break
            if stuck >= 2:
                s = s_int
            else:
                (s1, c1), (s2, c2) = last[-2:]
                s = s2 - c2[0] * (s2 - s1) / (c2[0] - c1[0]) if c2[0] != c1[0] else np.nan
            if not (a + 1e-3 * h < s < b - 1e-3 * h):
                s = 0.5 * (a + b)
            c = trial(s)
            if c is None:
                break
            if abs(c[0]) <= max(1e-9 * scale, self.noise(c)):
                return c, True
            old = ca if c[0] > 0 else cb
            stuck = stuck + 1 if abs(c[0]) > 0.5 * abs(old[0]) else 0
            if c[0] > 0:
                a, ca = s, c
            else:
                b, cb = s, c
            last.append((s, c))
        best = max((ca, cb), key=lambda c: c[1])
        smooth = min(abs(ca[0]), abs(cb[0])) <= 1e-4 * scale
        return best, smooth

    def solve(self, yc, orient, known=(), step=None, max_expand=16):
        """The local maximum nearest uphill of the point yc on the branch: a chart centred on
        yc with its unit tangent ``t_c`` (oriented like ``orient``; trials on the hyperplanes
        t_c . (y - y_c) = tau), a bracket slope > 0 > slope found from tau = 0 by steps uphill
        (the first of length ``step``, default the distance to the nearest of the ``known``
        points on the branch, then doubling), then :meth:`bracket_max`.  Returns (Peak,
        corner) or None."""
        cor = self.cor
        out = cor.correct(yc, orient, yc)
        if out is None:
            return None
        yc = out[0]
        g0, v0, X0, w0, tc = self.slope(yc, out[3], orient)
        pts = {0.0: yc}
        cache = {0.0: (g0, v0, X0, w0, yc)}
        for y in known:
            tau = float(tc @ (y - yc))
            if abs(tau) > 1e-12:
                pts[tau] = y

        def predict(tau):
            ks = sorted(sorted(pts, key=lambda q: abs(q - tau))[:3])
            if len(ks) == 1:
                return yc + tau * tc
            return lagrange(np.array(ks), [pts[q] for q in ks], tau)

        def trial(tau):
            if tau not in cache:
                cache[tau] = c = self.corrected(predict(tau), tc, yc + tau * tc, tc)
                if c is not None:
                    pts[tau] = c[4]
            return cache[tau]

        if abs(g0) <= self.noise(cache[0.0]):
            return Peak(v0, w0 / (2 * np.pi), X0, w0, kind="stationary"), False
        sgn = 1.0 if g0 > 0 else -1.0
        side = [q for q in pts if q * sgn > 0]
        h = step if step is not None else (min(abs(q) for q in side) if side else 1e-3)
        # uphill: double the step while the slope keeps its sign and the measure rises;
        # halve it after a failed trial or a lower one (the maximum was stepped over)
        a, b, va = 0.0, None, v0
        for _ in range(max_expand):
            c = trial(a + sgn * h)
            if c is not None and c[0] * sgn < 0:
                b = a + sgn * h
                break
            if c is None or c[1] < va:
                h *= 0.5
                continue
            a, va, h = a + sgn * h, c[1], 2 * h
        if b is None:
            return None
        c, smooth = self.bracket_max(trial, cache, min(a, b), max(a, b))
        return Peak(c[1], c[3] / (2 * np.pi), c[2], c[3],
                    kind="stationary" if smooth else "corner"), not smooth


def _teeth(st, branch, m, band, n_grid=9, budget=200, rtol=1e-10, rtol_lip=1e-7,
           split_at_corner=True, secant_factor=2.0):
    """The highest tooth of a stick/slip sawtooth around branch point m: trials with their
    slopes (:meth:`_Stationary.corrected`) at the branch points within ``band`` (rad/s) of m
    and its neighbours and on a grid of ``n_grid`` over their arc (each on the hyperplane
    through the Lagrange interpolant of the points orthogonal to the local chord, corrected
    from that point shifted by the last correction), then, highest bound first, every gap
    between trials whose bound exceeds the best trial by more than ``rtol`` relative is
    split, at most ``budget`` trials.  The bounds use the slopes (:func:`_gap_bound`): a gap
    whose slope changes from + to - holds a maximum, a corner where the two sides' tangent
    lines meet (the split is there) or a smooth top below it, or several pieces steeper than
    its ends (bounded by twice the steeper end's slope, split in the middle while that bound
    exceeds the best by more than ``rtol_lip``); a gap of one sign rises at most by twice its
    trapezoid defect ``|v_b - v_a - (g_a + g_b) h / 2|`` (a tooth hidden inside shows as that
    defect) above its higher end; a gap from - to + (a valley) by ``max(|g_a|, |g_b|) h / 2``
    (to ``rtol_lip``).  Returns the best trial as a Peak (kind ``corner``, or ``stationary``
    if its slope vanished) or None."""
    cor = st.cor
    lo, hi = _peak_window(branch, m, band)
    Y, s = _arc(cor, branch, lo, hi)
    shift = [np.zeros_like(Y[0])]

    def predict(sig):
        i = int(np.clip(np.searchsorted(s, sig) - 1, 0, len(Y) - 2))
        j = int(np.clip(i - 1 if sig - s[i] < s[i + 1] - sig else i, 0, len(Y) - 3))
        return lagrange(s[j:j + 3], Y[j:j + 3], sig), i, j

    cache = {}

    def trial(sig):
        if sig in cache:
            return cache[sig]
        yl, i, j = predict(sig)
        e = 1e-7 * (s[-1] - s[0])
        dref = (lagrange(s[j:j + 3], Y[j:j + 3], sig + e)
                - lagrange(s[j:j + 3], Y[j:j + 3], sig - e)) / (2 * e)
        chord = (Y[i + 1] - Y[i]) / np.linalg.norm(Y[i + 1] - Y[i])
        # the hyperplane through the interpolant's point (a function of sig alone, so the
        # slopes are consistent), started from the cubic Hermite interpolant of the two
        # trials around sig (their points and tangents) if there are such, else from the
        # interpolant's point shifted by the last correction
        keys = sorted(q for q, c in cache.items() if c is not None)
        r = int(np.searchsorted(keys, sig))
        y0 = yl + shift[0]
        if 0 < r < len(keys):
            a, b = keys[r - 1], keys[r]
            ca, cb = cache[a], cache[b]
            h, u = b - a, (sig - a) / (b - a)
            y0 = ((2 * u ** 3 - 3 * u ** 2 + 1) * ca[4] + (u ** 3 - 2 * u ** 2 + u) * h * ca[5]
                  + (-2 * u ** 3 + 3 * u ** 2) * cb[4] + (u ** 3 - u ** 2) * h * cb[5])
        c = st.corrected(y0, chord, yl, dref)
        if c is not None:
            shift[0] = c[4] - yl
        cache[sig] = c
        return c

    for g in np.union1d(s, np.linspace(s[0], s[-1], n_grid)):
        trial(float(g))
    xmin = 1e-12 * (s[-1] - s[0])
    for _ in range(budget):
        keys = sorted(q for q, c in cache.items() if c is not None)
        if not keys:
            return None
        best = max(cache[q][1] for q in keys)
        top, split = 0.0, None
        for a, b in zip(keys, keys[1:]):
            ca, cb = cache[a], cache[b]
            h = b - a
            if h <= xmin:
                continue
            ga, va, gb, vb = ca[0], ca[1], cb[0], cb[1]
            mid, v_lip = 0.5 * (a + b), max(va, vb)
            lip_at = mid
            if ga > 0 > gb:
                # a corner where the tangent lines meet (a smooth top below them), or
                # several pieces steeper than the ends (twice the steeper end's slope)
                si = (vb - va + ga * a - gb * b) / (ga - gb)
                ex = va + ga * (si - a) - best - rtol * abs(best)
                inside = a + 1e-3 * h < si < b - 1e-3 * h
                if ex > top and inside:
                    top, split = ex, si
                # the slope bound: twice the steeper end's slope, or the chord's slope if
                # steeper (the ends' slopes then do not explain the gap: pieces inside
                # are steeper still; Nh = 3, Nt = 60, condensed: a tooth 4e-5 higher hid
                # in such a gap)
                v_lip = 0.5 * (va + vb + max(2 * max(ga, -gb), secant_factor
                                             * abs(vb - va) / h) * h)
                if inside and split_at_corner:
                    # the slope bound is split where the tangent lines meet too: a corner
                    # converges there in a few trials, as a bisection in ~10; a piece
                    # hidden inside is still bounded, by the two parts' own bounds
                    lip_at = si
            elif ga < 0 < gb:           # a valley: a tooth inside rises at most so much
                v_lip = max(va, vb) + max(-ga, gb, secant_factor / 2 * abs(vb - va) / h) \
                    * h / 2
            else:                       # one sign: a tooth inside shows as the defect
                ex = max(va, vb) + 2 * abs(vb - va - 0.5 * (ga + gb) * h) - best \
                    - rtol * abs(best)
                if ex > top:
                    top, split = ex, mid
            ex = v_lip - best - rtol_lip * abs(best)
            if ex > top:
                top, split = ex, lip_at
        if split is None:
            break
        trial(float(split))
    good = [c for c in cache.values() if c is not None]
    c = max(good, key=lambda c: c[1])
    smooth = abs(c[0]) <= max(1e-6 * max(abs(q[0]) for q in good), st.noise(c))
    return Peak(c[1], c[3] / (2 * np.pi), c[2], c[3],
                kind="stationary" if smooth else "corner")


def _gap_bound(va, ga, vb, gb, h):
    """How high a measure with values va, vb and slopes ga, gb at the ends of a gap of length
    h could rise inside it (the rules of :func:`_teeth`, at their conservative ends): from +
    to -, the higher of the tangent lines' meeting point and the slope bound of twice the
    steeper end; from - to + (a valley), the higher end plus ``max(|ga|, |gb|) h / 2``; of one
    sign, the higher end plus twice the trapezoid defect."""
    if ga > 0 > gb:
        si = (vb - va + ga * 0.0 - gb * h) / (ga - gb)
        return max(va + ga * si, 0.5 * (va + vb + 2 * max(ga, -gb) * h), va, vb)
    if ga < 0 < gb:
        return max(va, vb) + max(-ga, gb) * h / 2
    return max(va, vb) + 2 * abs(vb - va - 0.5 * (ga + gb) * h)


def _norm1(Jx, jw) -> float:
    """The largest absolute column sum of [Jx, jw] (dense or sparse Jx)."""
    col = np.asarray(abs(Jx).sum(axis=0)).ravel()
    return max(float(col.max(initial=0.0)), float(np.abs(jw).sum()))


def _point_peak(branch, vals, k) -> Peak:
    return Peak(float(vals[k]), float(branch.freq_hz[k]), branch.X[k].copy(),
                float(branch.omega[k]))


@limit_blas
def refine_near(branch, problem, record, k, window_fraction=None, grid_fraction=2e-4,
                max_extra=200) -> Peak:
    """Maximise a scalar record (a bound Record, or a name of the problem's records) along the
    branch around point k; returns a :class:`~casadi_hbm.results.Peak`.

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
    problem = as_problem(branch, problem)
    rec = problem.record(record) if isinstance(record, str) else record
    if rec is None:
        raise ValueError(f"record {record!r} is not one of the problem's records "
                         f"{[r.name for r in problem.records]}")
    cor = BorderedCorrector.for_branch(problem, branch)
    return _refine_near(cor, branch, rec, k, window_fraction, grid_fraction, max_extra)


def _refine_near(cor, branch, rec, k, window_fraction=None, grid_fraction=2e-4, max_extra=200):
    name = rec.name
    wf = WINDOW_FRACTION if window_fraction is None else window_fraction
    band = wf * cor.ws
    lo, hi = _peak_window(branch, k, band)
    vk = float(rec(branch.X[k], branch.omega[k], cor.p)) if name not in branch.records \
        else float(branch.records[name][k])
    out = _refine_on_arc(cor, branch, rec, lo, hi, band, grid_fraction * cor.ws, max_extra)
    if out is not None and out[0] >= vk:
        return Peak(*out)
    return Peak(vk, float(branch.freq_hz[k]), branch.X[k].copy(), float(branch.omega[k]))


def _peak_window(branch, k, band):
    """First and last point of the arc refine_near searches around point k: the points
    within ``band`` (rad/s) of it and its two neighbours."""
    w = branch.omega
    near = np.flatnonzero(np.abs(w - w[k]) <= band)
    return (max(min(near.min(), k - 1), 0),
            min(max(near.max(), k + 1), branch.n_points - 1))


def _arc(cor, branch, lo, hi):
    """Packed unknowns of points lo..hi and their arc positions from point lo."""
    U = branch.unknowns
    Y = [cor.pack(U[i], branch.omega[i]) for i in range(lo, hi + 1)]
    s = np.concatenate([[0.0], np.cumsum([np.linalg.norm(b - a) for a, b in zip(Y, Y[1:])])])
    return Y, s


def _between(cor, rec, cache):
    """Trial function for _bisect_gaps: at arc position sig, the middle of the chord of two
    corrected trials ya, yb, corrected on the hyperplane orthogonal to it."""
    def between(sig, ya, yb):
        chord = yb - ya
        nc = np.linalg.norm(chord)
        if not nc > 0:
            return np.inf
        yp = 0.5 * (ya + yb)
        out = cor.correct(yp, chord / nc, yp)
        if out is None:
            cache[sig] = (-np.inf, None, None, None)
            return np.inf
        X, w = cor.unpack(out[0])
        X = cor.full_X(X, w)
        v = float(rec(X, w, cor.p))
        cache[sig] = (v, X, w, out[0])
        return -v
    return between


def _screen(cor, branch, rec, g, beat, budget=12):
    """Whether the measure could exceed ``beat`` in the gap between branch points g and
    g + 1: bisect it (as refine_near does, slopes from the neighbouring gaps too) while
    a part could, at most ``budget`` trials.  Returns (the best trial as a Peak or None, its
    packed unknowns y, the arc distance to its nearest trial (or None, None),
    True if a trial exceeds ``beat`` or the budget ran out first)."""
    lo, hi = max(g - 1, 0), min(g + 2, branch.n_points - 1)
    Y, _ = _arc(cor, branch, lo, hi)
    s = np.asarray(branch.s[lo:hi + 1], float) - float(branch.s[lo])   # the traced arc
    vals = branch.records.get(rec.name)
    cache = {}
    for j, i in enumerate(range(lo, hi + 1)):
        v = float(vals[i]) if vals is not None else float(rec(branch.X[i], branch.omega[i],
                                                              cor.p))
        cache[float(s[j])] = (v if np.isfinite(v) else -np.inf, branch.X[i],
                              float(branch.omega[i]), Y[j])
    points = set(cache)
    a, b = s[g - lo], s[g + 1 - lo]
    done = _bisect_gaps(_between(cor, rec, cache), cache, a, b,
                        1e-7 * (s[-1] - s[0]) + 1e-14, budget, target=beat, context=True)
    trials = [c for q, c in cache.items() if q not in points and c[1] is not None]
    top = max(trials, key=lambda c: c[0]) if trials else None
    if top is None:
        return None, None, None, not done
    q = next(q for q, c in cache.items() if c is top)
    step = min(abs(q2 - q) for q2 in cache if q2 != q)
    pk = Peak(top[0], top[2] / (2 * np.pi), top[1], top[2])
    return pk, top[3], step, (not done) or pk.value > beat


def _refine_on_arc(cor, branch, rec, lo, hi, band, dw, max_extra):
    Y, s = _arc(cor, branch, lo, hi)
    cache = {}
    shift = [np.zeros_like(Y[0])]

    def predict(sig):
        i = int(np.clip(np.searchsorted(s, sig) - 1, 0, len(Y) - 2))
        j = int(np.clip(i - 1 if sig - s[i] < s[i + 1] - sig else i, 0, len(Y) - 3))
        return lagrange(s[j:j + 3], Y[j:j + 3], sig), i

    def neg(sig):
        yl, i = predict(sig)
        yp = yl + shift[0]
        chord = (Y[i + 1] - Y[i]) / np.linalg.norm(Y[i + 1] - Y[i])
        out = cor.correct(yp, chord, yp)
        if out is None:
            return np.inf
        shift[0] = out[0] - yl                      # the next trial starts corrected
        X, w = cor.unpack(out[0])
        X = cor.full_X(X, w)
        v = float(rec(X, w, cor.p))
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
    wf = cor.w0 + np.array([predict(g)[0][-1] for g in fine]) * cor.ws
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
    between = _between(cor, rec, cache)
    n0 = len(cache)
    _bisect_gaps(between, cache, grid[0], grid[-1], xatol, max_extra, rtol=1e-7)
    if max((c[0] for c in cache.values()), default=-np.inf) > top:
        _bisect_gaps(between, cache, grid[0], grid[-1], xatol, max_extra - (len(cache) - n0))
    good = [t for t in cache.values() if t[1] is not None]
    if not good:
        return None
    v, X, w, _ = max(good, key=lambda t: t[0])
    return v, w / (2 * np.pi), X, w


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

