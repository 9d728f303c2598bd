"""Design by optimisation, for any system: the value of one symbolic parameter that minimises the
resonance peak of a response measure, posed as one Ipopt NLP (``casadi.nlpsol('ipopt')``) on the
residual's own CasADi graph (Eqs. 6-8).  :func:`optimal_design` (one parameter set) and
:func:`robust_design` (min-max over scenarios); the bladed disk's normal load is one caller
(:mod:`casadi_hbm.optimize`).

Formulation (why it looks like this)
------------------------------------
The objective "peak over frequency of the response" is a max over omega of a max over time:
a non-smooth, semi-infinite objective.  It is turned into a smooth NLP in three steps.

1. *Peak candidates as unknowns.*  Each candidate k carries its own periodic solution
   ``(omega_k, X_k)`` with ``R(X_k, omega_k; p) = 0`` (the HBM residual, Eq. 6) and the
   resonance condition ``d m / d omega = 0`` *along the solution curve*.  With ``V_k = dX/domega``
   (extra unknowns) this is the pair of constraints::

       J_X(X_k, omega_k) V_k + J_omega(X_k, omega_k) = 0          (implicit function theorem)
       grad_X m(X_k) . V_k + dm/domega|_X = 0                       (stationarity along the curve)

   ``R`` and ``G = J_X V + J_omega`` are the residual's own tangent graph ``residual.f_RG``
   (residual.py: per contact law, the law's AFT function and its forward derivative as one small
   SX function, mapped over the contacts, assembled with the linear part -- the structure of
   ``f_R``), so the NLP never forms J_X and there is no second copy of the residual; Ipopt
   differentiates through it (L-BFGS: second derivatives of the smoothed contact law; exact
   Hessian: third).  The resonance functions on it are called with ``max_num_dir = 4`` (their
   derivatives are built in at most 4 directions at a time).  Differentiating the whole
   unrolled ``f_R`` instead (``jtimes(f_R) + jacobian(f_R, omega)``, the same numbers to
   rounding) made the bladed disk's nominal NLP at Nh = 7, Nt = 256 ~2x slower to build and
   solve.  The min-max problem of :func:`robust_design` has nearby local solutions and Ipopt's
   L-BFGS path is sensitive to the rounding of these derivatives: a rounding-level change of
   them can end the bladed disk's robust load (``casadi-hbm robust-load --n-a0 2``) at the
   other of its two close local solutions (~1310 N and ~1320 N).
   A frequency grid epigraph also works but is slow and grid-limited (docs/design-notes.md).
2. *Epigraph.*  ``minimise t  s.t.  t >= m_k`` for every candidate.  At an optimum two peaks
   can be nearly equal (docs/design-notes.md, Den Hartog-like): minimising one tracked peak
   chases it until the other takes over, so every candidate is bounded by ``t``.
3. *Candidate exchange instead of a second-order condition.*  "R = 0 and dm/domega = 0" alone
   admits shoulders and valleys.  Here every candidate starts *on* a maximum of a traced response
   (continuation), where the stationary point is isolated, and after each solve the response at
   the answer is traced with the *exact* law: if its maximum is not one of the candidates, that
   peak is added and the NLP re-solved (warm start), as in exchange methods for semi-infinite
   programs.  The second-order condition would need d2X/domega2 as further unknowns (fourth
   derivatives in the Hessian) and still would not see a missed peak.

Measures.  Any ``casadi_hbm.measure(kind, dof=|group=|b=|contact=)`` (records.py).  Over several
coordinates (a group, every DOF) the measure's peak is the largest of the coordinates' peaks:
each candidate tracks one coordinate, and a peak of the traced response starts one candidate
per coordinate within 80 % of the largest there, all bounded by the epigraph (at an optimum
the peaks of two coordinates can be equal); a verified peak is new unless a candidate tracks
its largest coordinate within ``tol_hz``.  ``"max"`` is ``max_t |x(t)|`` made smooth by taking
the phase ``theta_k`` of the maximum as an unknown with ``x'(theta_k) = 0``: then
``m = x(theta_k)^2`` and, by the envelope theorem, ``dm/domega = 2 x(theta_k) e(theta_k) . V``
(no ``dtheta/domega`` term), so the resonance condition is ``e(theta_k) . V = 0``; theta is
checked against a 4096-sample scan of the period.  ``"harmonic"`` (``Xkc^2 + Xks^2``) and
``"rms"`` are quadratic in X (no theta).

Contact law.  Ipopt assumes C2 functions; the exact Jenkins law makes the adjoint and
second-order terms jump (docs/design-notes.md), so the NLP and its start (continuation) use the
residual built with the smoothed law ``eps > 0`` (friction.py), and the answer is verified with
the exact law (a residual built with ``eps=None``) by continuation.

Scaling.  Unknowns are O(1): the parameter ``= scale * n`` (``scale`` a power of ten of the
bounds), ``omega = omega_mid + omega_half u`` with u in [-1, 1] the frequency range, ``X`` and
``V`` divided per DOF by the size of the start guess, ``t`` by the squared start amplitude;
residuals by ||Fe||, the ``J V + J_omega`` rows by ||J_omega||, the resonance row by ||V_c||, the
stationarity row by ||X_c|| (c the tracked coordinate), all at the start point.

Public: :func:`optimal_design`, :func:`robust_design`, :func:`resonance_sensitivity`,
:class:`DesignResult`, :class:`RobustDesignResult`, :class:`Sensitivity`.
"""
from __future__ import annotations

import contextlib
import io
import math
import signal
import sys
import threading
import time
import weakref
from dataclasses import asdict, dataclass, field
from functools import cached_property

import casadi as ca
import numpy as np
import scipy.sparse as sp
from scipy.signal import find_peaks

from . import _interrupts
from ._io import jsonable
from ._threads import limit_blas
from ._validate import check_int, check_real
from .continuation import ContinuationOptions, trace_frf
from .harmonics import basis
from .records import Measure, measure as make_measure
from .residual import HBMResidual, to_dm
from .solve import lin_solve, newton
from .system import MechanicalSystem

EPS = 1e-3
"""Default width of the smoothed Jenkins law (relative to mu*N; model error ~1e-4)."""
HESSIANS = ("exact", "limited-memory", "auto")
IPOPT_SUCCESS = ("Solve_Succeeded", "Solved_To_Acceptable_Level")
N_TIME = 4096
"""Phase samples of the period scan that checks the time maximum (as records.max_amplitude)."""
R_OPTS = {"max_num_dir": 4}
"""Options of the resonance functions through which the NLP calls ``residual.f_RG`` (module
docstring)."""


# -- results ----------------------------------------------------------------------------------
@dataclass
class DesignResult:
    """Result of :func:`optimal_design` (SI units; the measure in m; ``as_dict``: plain data)."""

    param: str
    """The design parameter (a name of ``system.param_names``)."""
    value: float
    """Its optimal value (NaN if no NLP was solved)."""
    peak_amp_m: float
    """Largest peak of the measure at the optimum (smoothed law, NLP), m."""
    peak_freq_hz: float
    verified_peak_amp_m: float
    """Exact-law peak of the verification measure at the optimum, refined on a traced response."""
    verified_peak_freq_hz: float
    ipopt_iterations: int
    """Ipopt iterations summed over the exchange rounds."""
    ipopt_status: str
    """Ipopt's return status of the last solve (or the reason no solve ran)."""
    success: bool
    """True only if Ipopt succeeded, the verification traced the whole range and found its peak
    among the NLP's candidates, inside the frequency range."""
    message: str
    wall_s: float
    measure: str = ""
    """Name of the NLP measure (e.g. ``tip_amp_m``)."""
    candidates: list = field(default_factory=list)
    """Per candidate at the optimum: dict(freq_hz, amp_m, at_range_end)."""
    rounds: int = 0
    """NLP solves (1 + candidate exchanges)."""
    start_value: float = math.nan
    timings: dict = field(default_factory=dict)
    settings: dict = field(default_factory=dict)
    scan: list = field(default_factory=list)
    """Start scan: dict(value, peak_amp_m, peak_freq_hz, status) per traced value (smoothed)."""

    def as_dict(self) -> dict:
        return plain(asdict(self))


@dataclass
class RobustDesignResult:
    """Result of :func:`robust_design`."""

    param: str
    value: float
    """The parameter value minimising the worst peak over the scenarios."""
    worst_peak_amp_m: float
    """Worst-case NLP peak over the scenarios at that value (smoothed law), m."""
    verified_worst_peak_amp_m: float
    """Worst exact-law peak over the scenarios at that value, m."""
    verified_worst_scenario: dict
    """The worst scenario's row of :attr:`scenarios`."""
    nominal_value: float
    """Nominal optimum (:func:`optimal_design` on the base parameters, no offset)."""
    nominal_peak_amp_m: float
    """Verified nominal peak at the nominal optimum, m."""
    verified_worst_at_nominal_m: float
    """Worst exact-law peak over the scenarios if the nominal optimum is used, m."""
    nominal_peak_at_robust_m: float
    """Verified peak of the base parameters (no offset) at the robust value, m."""
    price_of_robustness: float
    """Relative loss of nominal performance, peak_nominal(robust)/peak_nominal(nominal) - 1."""
    robust_gain: float
    """Relative worst-case improvement, 1 - worst(robust)/worst(nominal)."""
    ipopt_iterations: int
    ipopt_status: str
    success: bool
    message: str
    wall_s: float
    scenarios: list = field(default_factory=list)
    """Per scenario: dict(overrides, offset, params, nlp_peak_amp_m, verified_peak_amp_m,
    verified_peak_freq_hz, verified_peak_at_nominal_m)."""
    rounds: int = 0
    settings: dict = field(default_factory=dict)
    nominal: dict = field(default_factory=dict)

    def as_dict(self) -> dict:
        return plain(asdict(self))


@dataclass
class Sensitivity:
    """A resonance peak and its derivatives by implicit differentiation
    (:func:`resonance_sensitivity`)."""

    peak_amp_m: float
    peak_freq_hz: float
    d_amp_dp: dict
    """d(peak amplitude)/dp for every parameter of the system (``param_names``)."""
    d_freq_dp: dict
    """d(peak frequency, Hz)/dp for every parameter."""
    newton_iterations: int
    residual_norm: float
    X: np.ndarray = field(repr=False, default=None)
    omega: float = math.nan


# -- the measure's form in the NLP --------------------------------------------------------------
@dataclass(frozen=True)
class _Form:
    """The NLP form of a scalar measure: its coordinates (rows b, r = b . x), and either the
    time maximum (``kind == "max"``) or a quadratic ``sum_i w_i Xc_i^2`` (``terms``)."""

    name: str
    kind: str
    rows: tuple
    terms: tuple = ()

    @property
    def has_theta(self):
        return self.kind == "max"


def _form(residual, m: Measure) -> _Form:
    """The NLP form of ``m`` (a ``casadi_hbm.measure``) for ``residual``; the coordinates as
    ``Measure.bind`` selects them (binding also checks the spec)."""
    m.bind(residual)
    s, sysm, lay = m.spec, residual.system, residual.layout
    n = sysm.ndof
    if s["dof"] is not None:
        idx = [int(d) for d in np.atleast_1d(np.asarray(s["dof"]))]
    elif s["group"] is not None:
        idx = [int(d) for d in sysm.dof_groups[s["group"]]]
    elif s["b"] is not None:
        idx = [np.asarray(s["b"], dtype=float)]
    elif s["contact"] is not None:
        idx = list(np.atleast_2d(np.asarray(sysm.contacts[s["contact"]].b, dtype=float)))
    else:
        idx = list(range(n))
    rows = tuple(i if isinstance(i, int) else tuple(float(v) for v in i) for i in idx)
    if not rows:
        raise ValueError(f"measure {m.name!r} selects no coordinate")
    if s["kind"] == "max":
        return _Form(m.name, "max", rows)
    if s["kind"] == "rms":
        h = lay.harmonic_of_coef
        terms = tuple((i, 1.0 if h[i] == 0 else 0.5) for i in range(lay.ncoef))
    else:
        terms = tuple((i, 1.0) for i in lay.columns(s["k"]))
    return _Form(m.name, "quad", rows, terms)


def differentiable(residual) -> HBMResidual:
    """``residual`` if the NLP can differentiate it: an :class:`HBMResidual` (its ``f_R`` and
    ``f_RG`` are the CasADi graphs of R(X, omega, p) and of its tangent) built with the smoothed
    law (``eps > 0``); otherwise a ValueError saying why (no silent fallback)."""
    if not isinstance(residual, HBMResidual) or not isinstance(
            getattr(residual, "f_RG", None), ca.Function):
        raise ValueError(f"the design optimisation needs a residual with a differentiable CasADi "
                         f"graph f_R and its tangent f_RG (a casadi_hbm.HBMResidual); "
                         f"{type(residual).__name__} has "
                         "none (a CondensedResidual: optimise the HBMResidual it condenses)")
    if residual.eps is None:
        raise ValueError("the design optimisation needs the smoothed (C2) contact law: build "
                         "the residual with eps > 0 (HBMResidual(system, nh, nt, eps=1e-3))")
    return residual


class _Resonance:
    """CasADi functions of the resonance conditions of one residual and one measure form.

    ``parts(j)(X, V, omega, theta, p) -> (R, G, g, s, m)`` for coordinate j of the form, with
    ``G = J_X V + J_omega`` (the residual's tangent graph ``residual.f_RG``), ``g`` the resonance
    condition (proportional to dm/domega along the curve), ``s`` the time-maximum stationarity
    ``x'(theta)`` (zero for a quadratic measure) and ``m`` the squared amplitude measure.
    ``system(j)(z, p, scales) -> (F, dF/dz, dF/dp, m, dm/dz, dm/dp)``: the square system in
    ``z = [X, V, omega, theta]`` (theta omitted for a quadratic measure) for
    :func:`resonance_sensitivity` (Newton, implicit differentiation).
    """

    def __init__(self, res: HBMResidual, form: _Form):
        self.res, self.form = res, form
        self.nx, self.nc = res.nx, res.layout.ncoef
        self.has_theta = form.has_theta
        self.nz = 2 * self.nx + 1 + int(self.has_theta)
        self._parts, self._systems = {}, {}

    @cached_property
    def _rg(self):
        """``(R, G)`` as a function of (X, V, omega, p): the residual's own tangent graph
        ``residual.f_RG`` (module docstring)."""
        return self.res.f_RG

    def coord(self, Z, j):
        """Coefficients (2Nh+1) of coordinate j of the form from DOF-major coefficients Z
        (MX or numpy)."""
        row, nc = self.form.rows[j], self.nc
        if isinstance(row, int):
            return Z[row * nc:(row + 1) * nc]
        b = np.asarray(row)
        if isinstance(Z, np.ndarray):
            return b @ self.res.reshape(Z)
        return ca.mtimes(ca.reshape(Z, nc, b.size), to_dm(sp.csc_matrix(b).T))

    def parts(self, j):
        if j not in self._parts:
            res, nx = self.res, self.nx
            X, V = ca.MX.sym("X", nx), ca.MX.sym("V", nx)
            w, th = ca.MX.sym("omega"), ca.MX.sym("theta")
            p = ca.MX.sym("p", len(res.system.params))
            R, G = self._rg(X, V, w, p)
            Xt, Vt = self.coord(X, j), self.coord(V, j)
            if self.has_theta:
                hs = res.layout.harmonics          # the layout's order: [1 if h = 0], c, s, ...
                e = ca.vertcat(*([1] if hs[0] == 0 else []),
                               *[f(h * th) for h in hs if h > 0 for f in (ca.cos, ca.sin)])
                de = ca.vertcat(*([0] if hs[0] == 0 else []),
                                *[v for h in hs if h > 0
                                  for v in (-h * ca.sin(h * th), h * ca.cos(h * th))])
                x = ca.dot(e, Xt)
                m, g, s = x ** 2, ca.dot(e, Vt), ca.dot(de, Xt)
            else:
                m = sum((Xt[i] ** 2 if wi == 1.0 else wi * Xt[i] ** 2)
                        for i, wi in self.form.terms)
                g = sum((Xt[i] * Vt[i] if wi == 1.0 else wi * Xt[i] * Vt[i])
                        for i, wi in self.form.terms)
                s = ca.MX(0)
            self._parts[j] = ca.Function("resonance_parts", [X, V, w, th, p], [R, G, g, s, m],
                                         ["X", "V", "omega", "theta", "p"],
                                         ["R", "G", "g", "s", "m"], R_OPTS)
        return self._parts[j]

    def system(self, j) -> ca.Function:
        """The square system and its Jacobians (built on first use: a few seconds, needed by
        :func:`resonance_sensitivity` only -- the NLP starts from unpolished branch points)."""
        if j not in self._systems:
            nx = self.nx
            z = ca.MX.sym("z", self.nz)
            p = ca.MX.sym("p", len(self.res.system.params))
            sc = ca.MX.sym("scales", 4)             # rows of R, G, g, s divided by these
            th = z[2 * nx + 1] if self.has_theta else 0
            R, G, g, s, m = self.parts(j)(z[:nx], z[nx:2 * nx], z[2 * nx], th, p)
            F = ca.vertcat(R / sc[0], G / sc[1], g / sc[2], s / sc[3]) if self.has_theta else \
                ca.vertcat(R / sc[0], G / sc[1], g / sc[2])
            self._systems[j] = ca.Function(
                "resonance_system", [z, p, sc],
                [F, ca.jacobian(F, z), ca.jacobian(F, p), m, ca.jacobian(m, z),
                 ca.jacobian(m, p)], ["z", "p", "scales"], ["F", "F_z", "F_p", "m", "m_z", "m_p"])
        return self._systems[j]

    def pack(self, X, V, omega, theta):
        parts = [X, V, [omega]] + ([[theta]] if self.has_theta else [])
        return np.concatenate([np.ravel(a) for a in parts])

    def unpack(self, z):
        nx = self.nx
        theta = float(z[2 * nx + 1]) if self.has_theta else 0.0
        return z[:nx], z[nx:2 * nx], float(z[2 * nx]), theta

    def time_max(self, X, j):
        """(max_t |x_j|, phase of the maximum) on N_TIME samples."""
        th = 2 * np.pi * np.arange(N_TIME) / N_TIME
        x = basis(self.res.layout.harmonics, th) @ self.coord(np.asarray(X), j)
        k = int(np.argmax(np.abs(x)))
        return float(abs(x[k])), float(th[k])

    def value(self, X, j):
        """The measure of coordinate j at X (the time maximum on the scan for ``"max"``)."""
        if self.has_theta:
            return self.time_max(X, j)[0]
        return self.amplitude(X, 0.0, j)

    def best_coord(self, X):
        """The coordinate with the largest measure at X (0 for a single one)."""
        if len(self.form.rows) == 1:
            return 0
        return int(np.argmax([self.value(X, j) for j in range(len(self.form.rows))]))

    def amplitude(self, X, theta, j):
        """sqrt of the measure m at (X, theta) for coordinate j."""
        Xt = self.coord(np.asarray(X), j)
        if self.has_theta:
            return float(abs(basis(self.res.layout.harmonics, [theta])[0] @ Xt))
        return float(math.sqrt(sum(wi * Xt[i] ** 2 for i, wi in self.form.terms)))

    def scales(self, X, omega, p, j):
        """Row scales of (R, G, g, s): ||Fe||, ||J_omega||, ||V_c||, ||X_c|| at a point."""
        r_s = max(float(np.linalg.norm(self.res.excitation(p))), 1e-300)
        _, J, Jw = self.res.evaluate(X, omega, p)
        V = lin_solve(J, -Jw)
        v_s = float(np.linalg.norm(self.coord(V, j))) if V is not None else 0.0
        x_s = float(np.linalg.norm(self.coord(np.asarray(X), j)))
        return (r_s, max(float(np.linalg.norm(Jw)), 1e-300), max(v_s, 1e-300), max(x_s, 1e-300))

    def start(self, X, omega, p, j):
        """Start vector at a branch point: V from J_X V = -J_omega, theta of the time maximum."""
        _, J, Jw = self.res.evaluate(X, omega, p)
        V = lin_solve(J, -Jw)
        if V is None:
            V = np.zeros(self.nx)
        return self.pack(X, V, omega, self.time_max(X, j)[1])

    def correct(self, z0, p, scales, j, tol=1e-10, max_iter=30):
        """Newton (solve.newton) on the row-scaled square resonance system from z0; converged
        when ||F|| <= tol (R rows relative to ||Fe||, like the continuation's tolerance)."""
        fun = self.system(j)

        def fj(z):
            F, Fz = fun(z, p, scales)[:2]
            return np.asarray(F).ravel(), sp.csc_matrix(Fz.sparse())

        return newton(fj, z0, tol=tol, max_iter=max_iter, max_backtracks=12)


_RESONANCE = weakref.WeakKeyDictionary()


def _resonance(res, form: _Form) -> _Resonance:
    """One :class:`_Resonance` per (residual, measure form), built once."""
    per = _RESONANCE.setdefault(res, {})
    if form not in per:
        per[form] = _Resonance(res, form)
    return per[form]


# -- candidates ---------------------------------------------------------------------------------
@dataclass
class _Candidate:
    """A peak candidate: scenario parameters (design entry = design value + offset), start
    vector, row scales, the scenario and the tracked coordinate of the measure."""

    p: np.ndarray
    delta: float
    z: np.ndarray
    scales: tuple
    scenario: int = 0
    coord: int = 0


def _trace(res, p, f_range_hz, rec):
    _interrupts.check()
    return trace_frf(res, p, f_range_hz[0], f_range_hz[1], records=[rec],
                     options=ContinuationOptions(progress=False))


def _branch_candidates(branch, name, fraction=0.8, prominence=1e-3):
    """Indices of the prominent interior maxima of the measure along a branch with at least
    ``fraction`` of the largest one (the global one always), and whether an end of the range is
    the overall maximum."""
    a = np.asarray(branch.records[name])
    k = int(np.argmax(a))
    pk, _ = find_peaks(np.concatenate([[-np.inf], a, [-np.inf]]), prominence=prominence * a[k])
    pk = [i - 1 for i in pk if 0 < i - 1 < a.size - 1 and a[i - 1] >= fraction * a[k]]
    if 0 < k < a.size - 1 and k not in pk:
        pk.append(k)
    return sorted(pk), k in (0, a.size - 1)


def _new_candidates(reso, X, omega, p_s, p, delta, scenario, skip=(), fraction=0.8):
    """Candidates at a branch point: one per coordinate of the measure whose value there is at
    least ``fraction`` of the largest (the largest always), except the coordinates ``skip``.
    Each converges to its own coordinate's peak; the measure's peak is the largest of them."""
    vals = [reso.value(X, j) for j in range(len(reso.form.rows))]
    top = max(vals)
    return [_Candidate(p=p_s, delta=delta, z=reso.start(X, omega, p, j),
                       scales=reso.scales(X, omega, p, j), scenario=scenario, coord=j)
            for j, v in enumerate(vals) if (v >= fraction * top or v == top) and j not in skip]


def _make_candidates(reso, branch, name, p, delta, scenario, fraction=0.8, refine=False):
    """Start candidates at the prominent maxima of a traced (smoothed-law) branch, or
    (None, message); ``refine``: the global maximum's from its refined peak."""
    if not branch.converged:
        return None, f"start trace failed ({branch.status}: {branch.message})"
    idx, end_max = _branch_candidates(branch, name, fraction)
    if not idx:
        return None, (f"no resonance peak inside {branch.f_range_hz[0]:g}-"
                      f"{branch.f_range_hz[1]:g} Hz (the response is largest at the end of the "
                      "range); widen f_range_hz")
    k = int(np.argmax(np.asarray(branch.records[name])))
    starts = {i: (branch.X[i], branch.omega[i]) for i in idx}
    if refine and k in starts and branch.problem is not None:
        # the global maximum from its refined peak (Branch.peak: the stationary point or the
        # top of the highest AFT tooth), not from the best traced point: at Nt = 256 the
        # disk's measure is a sawtooth near the peak, and Ipopt started 0.01 Hz off it (the
        # best point of the Hermite-predicted trace) ended Infeasible_Problem_Detected
        try:
            pk = branch.peak(name)
            if np.isfinite(pk.value) and pk.value >= np.asarray(branch.records[name])[k]:
                starts[k] = (pk.X, pk.omega)
        except (ValueError, RuntimeError, np.linalg.LinAlgError):
            pass
    cands = [c for i in idx
             for c in _new_candidates(reso, starts[i][0], starts[i][1], p, p, delta, scenario)]
    msg = "the largest response is at an end of the range" if end_max else ""
    return cands, msg


# -- the NLP ------------------------------------------------------------------------------------
class _PeakNLP:
    """min t s.t. t >= m_c, resonance conditions of every candidate c, parameter in bounds.

    Unknowns ``[t, n, u (K), X (nx, K), V (nx, K), theta (K)]``, all scaled (module docstring).
    MX outside: the resonance function of each tracked coordinate mapped over its candidates,
    so its derivative functions are built once whatever K.  ``hessian``: ``"exact"`` (third
    derivatives of the smoothed law) or ``"limited-memory"`` (L-BFGS, first derivatives of the
    constraints only; both took 9-10 Ipopt iterations for the bladed disk's nominal optimum,
    Nh = 7, Nt = 256).  Expanding the whole resonance function into one SX graph (~9e4 nodes
    at Nh = 7, Nt = 256) made the exact Hessian ~4e6 nodes per candidate (20 s to build, >4 GB
    for 9 scenarios): avoided.
    """

    def __init__(self, reso: _Resonance, cands, index, bounds, scale, f_range_hz, ipopt=None,
                 hessian="exact"):
        self.reso, self.cands, self.scale = reso, cands, scale
        nx, nc, ndof = reso.nx, reso.nc, reso.res.system.ndof
        K = self.K = len(cands)
        self.w_mid = np.pi * (f_range_hz[0] + f_range_hz[1])
        self.w_half = np.pi * abs(f_range_hz[1] - f_range_hz[0])
        # per-DOF scales of X and V from the start guesses (floored: some DOFs barely move)
        Z = [reso.unpack(c.z) for c in cands]
        Xs = np.array([z[0] for z in Z]).reshape(K, ndof, nc)
        Vs = np.array([z[1] for z in Z]).reshape(K, ndof, nc)
        dx, dv = np.abs(Xs).max(axis=(0, 2)), np.abs(Vs).max(axis=(0, 2))
        self.dx = np.repeat(np.maximum(dx, 1e-6 * dx.max()), nc)
        self.dv = np.repeat(np.maximum(dv, 1e-6 * dv.max()), nc)
        self.m_s = max(reso.amplitude(z[0], z[3], c.coord) for z, c in zip(Z, cands)) ** 2
        npar = len(reso.res.system.params)
        t, n = ca.MX.sym("t"), ca.MX.sym("n")
        U, Th = ca.MX.sym("u", 1, K), ca.MX.sym("theta", 1, K)
        Xm, Vm = ca.MX.sym("X", nx, K), ca.MX.sym("V", nx, K)
        P0 = np.column_stack([c.p for c in cands])
        P0[index] = [c.delta for c in cands]                 # scenario value = design + offset
        sel = np.zeros((npar, K))
        sel[index] = 1.0
        P = ca.DM(P0) + scale * n * ca.DM(sel)
        args = (ca.mtimes(ca.diag(ca.DM(self.dx)), Xm), ca.mtimes(ca.diag(ca.DM(self.dv)), Vm),
                self.w_mid + self.w_half * U, Th, P)
        R, G, g, s, m = self._mapped(args)
        S = np.array([c.scales for c in cands])                # (K, 4) row scales
        cons = [ca.vec(R / ca.repmat(ca.DM(S[:, 0]).T, nx, 1)),
                ca.vec(G / ca.repmat(ca.DM(S[:, 1]).T, nx, 1)),
                ca.vec(g / ca.DM(S[:, 2]).T)]
        if reso.has_theta:
            cons.append(ca.vec(s / ca.DM(S[:, 3]).T))
        neq = sum(int(c_.numel()) for c_ in cons)
        cons.append(ca.vec(t - m / self.m_s))                  # epigraph t >= m_c
        self.x = ca.vertcat(t, n, ca.vec(U), ca.vec(Xm), ca.vec(Vm), ca.vec(Th))
        inf = np.inf
        self.lbx = np.concatenate([[0.0, bounds[0] / scale], -np.ones(K),
                                   np.full(2 * nx * K + K, -inf)])
        self.ubx = np.concatenate([[inf, bounds[1] / scale], np.ones(K),
                                   np.full(2 * nx * K + K, inf)])
        if not reso.has_theta:                                 # theta unused: pin it
            self.lbx[-K:] = self.ubx[-K:] = 0.0
        self.lbg = np.zeros(neq + K)
        self.ubg = np.concatenate([np.zeros(neq), np.full(K, inf)])
        opts = {"ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes",
                "ipopt.tol": 1e-9, "ipopt.max_iter": 500,
                "ipopt.hessian_approximation": hessian}
        opts = opts | ipopt_options(ipopt or {})
        self.solver = ca.nlpsol("optimal_design", "ipopt",
                                {"x": self.x, "f": t, "g": ca.vertcat(*cons)}, opts)

    def _mapped(self, args):
        """(R, G, g, s, m), one column per candidate: each coordinate's function mapped over
        the candidates that track it."""
        coords = [c.coord for c in self.cands]
        groups = sorted(set(coords))
        if len(groups) == 1:
            return self.reso.parts(groups[0]).map(self.K)(*args)
        cols = [None] * self.K
        for j in groups:
            idx = [k for k, c in enumerate(coords) if c == j]
            sub = [a[:, idx] for a in args]
            out = self.reso.parts(j).map(len(idx))(*sub)
            for pos, k in enumerate(idx):
                cols[k] = [o[:, pos] for o in out]
        return tuple(ca.horzcat(*[cols[k][i] for k in range(self.K)]) for i in range(5))

    def x0(self, value):
        reso, K = self.reso, self.K
        Z = [reso.unpack(c.z) for c in self.cands]
        ms = [reso.amplitude(z[0], z[3], c.coord) ** 2 / self.m_s for z, c in zip(Z, self.cands)]
        x = np.concatenate([[max(ms), value / self.scale],
                            [(z[2] - self.w_mid) / self.w_half for z in Z],
                            np.concatenate([z[0] / self.dx for z in Z]),
                            np.concatenate([z[1] / self.dv for z in Z]),
                            [z[3] if reso.has_theta else 0.0 for z in Z]])
        assert x.size == 2 + K * (2 * reso.nx + 2)
        return np.clip(x, self.lbx, self.ubx)

    def solve(self, value):
        _interrupts.check()                  # noted while the NLP was built (C++ code)
        with _interruptible():
            sol = self.solver(x0=self.x0(value), lbx=self.lbx, ubx=self.ubx, lbg=self.lbg,
                              ubg=self.ubg)
        st = self.solver.stats()
        x = np.asarray(sol["x"]).ravel()
        return x, st.get("return_status", "unknown"), int(st.get("iter_count", -1)), \
            bool(st.get("success", False))

    def unpack(self, x):
        """(value, t, [(z, freq_hz, amp, at_range_end)] per candidate) from the NLP solution."""
        reso, nx, K = self.reso, self.reso.nx, self.K
        value, t = float(x[1] * self.scale), float(x[0]) * self.m_s
        U = x[2:2 + K]
        Xm = x[2 + K:2 + K + nx * K].reshape(K, nx) * self.dx
        Vm = x[2 + K + nx * K:2 + K + 2 * nx * K].reshape(K, nx) * self.dv
        Th = x[2 + K + 2 * nx * K:]
        out = []
        for k in range(K):
            w = self.w_mid + self.w_half * float(U[k])
            z = reso.pack(Xm[k], Vm[k], w, float(Th[k]))
            out.append((z, w / (2 * np.pi), reso.amplitude(Xm[k], float(Th[k]),
                                                           self.cands[k].coord),
                        abs(float(U[k])) > 1 - 1e-6))
        return value, t, out


@contextlib.contextmanager
def _interruptible():
    """Ctrl-C during an Ipopt solve raises KeyboardInterrupt, as anywhere else.  CasADi checks
    for signals inside Ipopt's iterations, and Ipopt catches the resulting exception and returns
    "NonIpopt_Exception_Thrown" (with a CasADi warning on stderr): an interrupt looked like a
    solver failure.  So, while the solve runs, the Python handlers of SIGINT and SIGTERM (if
    callable, e.g. the CLI's) are wrapped to note the signal and CasADi's messages are held
    back; after a noted signal KeyboardInterrupt is raised, else the messages are passed on.
    Outside the main thread (no signal handlers there) the solve runs as it is."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    seen, old = [], {}

    def note(signum, frame):
        seen.append(signum)
        old[signum](signum, frame)

    for sig in (signal.SIGINT, signal.SIGTERM):
        h = signal.getsignal(sig)
        if callable(h):
            old[sig] = h
            signal.signal(sig, note)
    held, stderr = io.StringIO(), sys.stderr
    sys.stderr = held
    try:
        yield
    finally:
        sys.stderr = stderr
        for sig, h in old.items():
            signal.signal(sig, h)
        if not seen:
            stderr.write(held.getvalue())
    if seen:
        raise KeyboardInterrupt


def ipopt_options(user):
    """User Ipopt options: bare Ipopt names get the ``ipopt.`` prefix."""
    return {(k if k.startswith("ipopt.") or k in ("print_time", "expand") else f"ipopt.{k}"): v
            for k, v in user.items()}


# -- core solve loop ----------------------------------------------------------------------------
def _solve_nlp(reso, cands, index, bounds, scale, f_range_hz, ipopt, hessian, value):
    """One NLP solve: (value, t, sols, status, iterations, ok).  ``hessian="auto"``: L-BFGS
    first (robust far from the optimum), then the exact Hessian warm-started from its solution
    (fast and accurate near it, e.g. at a min-max kink); if that second solve fails, or ends at
    another local solution with a higher objective (a min-max problem has several), the L-BFGS
    answer is kept and its status says so."""
    phases = ["limited-memory", "exact"] if hessian == "auto" else [hessian]
    best, iters = None, 0
    for h in phases:
        nlp = _PeakNLP(reso, cands, index, bounds, scale, f_range_hz, ipopt, h)
        x, status, it, ok = nlp.solve(value)
        iters += max(it, 0)
        ok = ok and status in IPOPT_SUCCESS
        v_h, t, sols = nlp.unpack(x)
        if ok and best is not None and best[4] and t > best[1] * (1 + 1e-9):
            break       # a local solution with a higher worst peak (min-max: several exist)
        if ok or best is None:
            tag = status if len(phases) == 1 else f"{status} ({h})"
            best = (v_h, t, sols, tag, ok)
        if not ok:
            break
        value = v_h
        cands = [_Candidate(p=c.p, delta=c.delta, z=sl[0], scales=c.scales, scenario=c.scenario,
                            coord=c.coord) for c, sl in zip(cands, sols)]
    v_b, t, sols, status, ok = best
    return v_b, t, sols, status, iters, ok


def _solve_exchange(prob, cands, value, max_rounds, scenario_ps, tol_hz, hessian, say):
    """NLP + exact-law verification + candidate exchange.  Returns a dict of outcomes."""
    reso, index, param = prob.reso, prob.index, prob.param
    iters, rounds = 0, 0
    while True:
        rounds += 1
        say(f"Ipopt, round {rounds}: {len(cands)} peak candidate(s)")
        value, t, sols, status, it, ok = _solve_nlp(reso, cands, index, prob.bounds, prob.scale,
                                                    prob.f_range_hz, prob.ipopt, hessian, value)
        iters += it
        out = {"value": value, "t": t, "sols": sols, "status": status, "iters": iters,
               "rounds": rounds, "ipopt_ok": ok, "cands": cands, "verified": None, "added": []}
        if not ok:
            return out
        # the time maximum may have switched to another extremum: restart theta there
        switched = False
        for c, (z, _, amp, _) in zip(cands, sols):
            c.z = z
            if reso.has_theta:
                X, V, w, _ = reso.unpack(z)
                a_scan, th_scan = reso.time_max(X, c.coord)
                if a_scan > amp * (1 + 1e-7):
                    c.z, switched = reso.pack(X, V, w, th_scan), True
        # exact-law verification of every scenario at the new value
        ver = []
        for j, (p_s, delta) in enumerate(scenario_ps):
            say(f"exact-law check at {param} = {value + delta:.2f} ({j + 1}/{len(scenario_ps)})")
            p = p_s.copy()
            p[index] = value + delta
            br = _trace(prob.exact, p, prob.f_range_hz, prob.check)
            if br.n_points:
                amp, f, X, w = br.peak(prob.check.name)
            else:
                amp = f = w = math.nan
                X = None
            ver.append({"scenario": j, "branch": br, "amp": amp, "freq": f, "X": X, "omega": w})
        out["verified"] = ver
        # exchange: a verified peak that none of the scenario's candidates tracks (on the
        # coordinate that is largest there) is added
        new = []
        for v in ver:
            if v["X"] is None or not v["branch"].converged:
                continue
            j = reso.best_coord(v["X"])
            near = {c.coord for c, s in zip(cands, sols) if c.scenario == v["scenario"]
                    and abs(s[1] - v["freq"]) <= tol_hz}
            if j not in near:
                p_s, delta = scenario_ps[v["scenario"]]
                p = p_s.copy()
                p[index] = value + delta
                new += _new_candidates(reso, v["X"], v["omega"], p_s, p, delta, v["scenario"],
                                       skip=near)
        out["added"] = new
        if (not new and not switched) or rounds >= max_rounds:
            out["exchange_pending"] = bool(new or switched)
            return out
        cands = cands + new
        for c in cands:
            X, V, w, th = reso.unpack(c.z)
            p = c.p.copy()
            p[index] = value + c.delta
            c.scales = reso.scales(X, w, p, c.coord)


# -- the problem ----------------------------------------------------------------------------------
@dataclass
class _Problem:
    """What both designs share: the residuals, the measure forms, the parameter and options."""

    res: HBMResidual
    exact: object
    reso: _Resonance
    check: Measure
    param: str
    index: int
    bounds: tuple
    scale: float
    f_range_hz: tuple
    ipopt: dict | None
    p: np.ndarray


def _problem(model, param, bounds, f_range_hz, measure, p, nh, nt, eps, exact, verify_measure,
             scale, ipopt, hessian):
    """Checks the arguments of optimal_design / robust_design and builds the residuals."""
    if isinstance(model, MechanicalSystem):
        res = HBMResidual(model, nh=nh, nt=nt, eps=check_real(
            "eps", eps, lo=0, lo_open=True, hi=1.0,
            hint="the NLP needs the smoothed (C2) law, eps > 0"))
    else:
        res = differentiable(model)
    system = res.system
    names = system.param_names
    if param not in names:
        raise ValueError(f"param = {param!r} is not a parameter of the system; allowed "
                         f"{list(names)}")
    if len(bounds) != 2:
        raise ValueError("bounds must be (lo, hi)")
    lo, hi = check_real("bounds[0]", bounds[0]), check_real("bounds[1]", bounds[1])
    if lo >= hi:
        raise ValueError(f"bounds = ({lo:g}, {hi:g}): need bounds[0] < bounds[1]")
    p = system.p() if p is None else np.array(p, dtype=float)
    if p.shape != (len(names),):
        raise ValueError(f"p must have {len(names)} entries {list(names)}, got shape {p.shape}")
    base = system.param_dict(p)
    for b in (lo, hi):                        # the parameter's own range (e.g. a load > 0)
        system.check_params(base | {param: b})
    if len(f_range_hz) != 2:
        raise ValueError("f_range_hz must be (f_lo, f_hi) in Hz")
    f_lo = check_real("f_range_hz[0]", f_range_hz[0], lo=0, lo_open=True)
    f_hi = check_real("f_range_hz[1]", f_range_hz[1], lo=f_lo, lo_open=True,
                      hint="need 0 < f_range_hz[0] < f_range_hz[1]")
    if hessian not in HESSIANS:
        raise ValueError(f"hessian = {hessian!r} is not allowed; allowed {HESSIANS}")
    if measure is None:
        measure = make_measure("max", group="tip") if "tip" in system.dof_groups else \
            make_measure("max")
    for nm, m in (("measure", measure), ("verify_measure", verify_measure)):
        if m is not None and not isinstance(m, Measure):
            raise ValueError(f"{nm} must be a casadi_hbm.measure(...), got {m!r}")
    check = verify_measure or measure
    if exact is None:
        exact = HBMResidual(system, nh=res.layout.nh, nt=res.layout.nt, eps=None,
                            periods=res.periods, harmonics=res.layout.harmonics)
    elif exact.system.param_names != system.param_names or exact.nx != res.nx:
        raise ValueError("verify_residual must be a residual of the same system (parameters "
                         "and unknowns) as the residual")
    if scale is None:
        scale = 10.0 ** math.floor(math.log10(max(abs(lo), abs(hi))))
    scale = check_real("scale", scale, lo=0, lo_open=True)
    return _Problem(res, exact, _resonance(res, _form(res, measure)), check, param,
                    names.index(param), (lo, hi), scale, (f_lo, f_hi), ipopt, p)


def _tol_hz(tol_hz, f_range_hz):
    return 0.01 * (f_range_hz[1] - f_range_hz[0]) if tol_hz is None else \
        check_real("tol_hz", tol_hz, lo=0, lo_open=True)


# -- public API ---------------------------------------------------------------------------------
@limit_blas
def optimal_design(model, param, bounds, f_range_hz, measure=None, *, p=None, nh=7, nt=256,
                   eps=EPS, verify_residual=None, verify_measure=None, n_scan=5, start=None,
                   scale=None, ipopt=None, max_rounds=3, verify=True, tol_hz=None,
                   hessian="limited-memory", progress=None) -> DesignResult:
    """The value of the symbolic parameter ``param`` in ``bounds`` that minimises the resonance
    peak (max over ``f_range_hz``) of ``measure``, for any system.

    ``model``: an :class:`HBMResidual` built with the smoothed law (``eps > 0``; its ``f_RG`` is
    the NLP's residual) or a :class:`MechanicalSystem` (then built here with ``nh``, ``nt``,
    ``eps``).  ``param``: a name of ``system.param_names``; the other parameters are ``p``
    (default ``system.p()``).  ``measure``: a ``casadi_hbm.measure(...)`` (default: the largest
    amplitude of the "tip" group if the system names it, else of every DOF).
    ``verify_residual``: the exact-law residual of the check (default: built with ``eps=None``
    and the same Nh, Nt); ``verify_measure``: the measure of the traces (start candidates,
    check; default ``measure``).

    Steps: (1) trace the smoothed-law response at ``n_scan`` values evenly spaced in ``bounds``
    (or only at ``start``) and take the prominent peaks of the best one as candidates; (2) solve
    the epigraph NLP of the module docstring with Ipopt; (3) trace the exact-law response at the
    optimum and take its refined peak (``verified_*``); if that peak is not one of the
    candidates, add it and re-solve (at most ``max_rounds`` solves; ``verify=False`` skips (3)).
    ``scale``: the parameter's unit in the NLP (default a power of ten of the bounds);
    ``ipopt``: extra Ipopt options (bare names get ``ipopt.``); ``hessian``:
    ``"limited-memory"``, ``"exact"`` or ``"auto"`` (both in turn); ``progress``: None or a
    callable taking a one-line message at each stage.

    Failures are reported, not raised: ``success`` is False and ``ipopt_status``/``message`` say
    why (Ipopt's return status, a start trace without a peak in the range, a resonance pushed to
    the end of the frequency range, a failed verification).  Bad arguments raise ValueError.
    """
    t_wall = time.perf_counter()
    say = progress or (lambda msg: None)
    t0 = time.perf_counter()
    prob = _problem(model, param, bounds, f_range_hz, measure, p, nh, nt, eps, verify_residual,
                    verify_measure, scale, ipopt, hessian)
    n_scan = check_int("n_scan", n_scan, lo=1, hi=100)
    max_rounds = check_int("max_rounds", max_rounds, lo=1, hi=20)
    lo, hi = prob.bounds
    if start is not None:
        start = check_real("start", start, lo=lo, hi=hi)
    tol_hz = _tol_hz(tol_hz, prob.f_range_hz)
    res, reso, index, system = prob.res, prob.reso, prob.index, prob.res.system
    timings = {"build_s": time.perf_counter() - t0}
    settings = {"param": param, "bounds": [lo, hi], "nh": res.layout.nh, "nt": res.layout.nt,
                "harmonics": list(res.layout.harmonics),
                "eps": res.eps, "f_range_hz": list(prob.f_range_hz), "measure": reso.form.name,
                "n_scan": n_scan, "hessian": hessian, "p": system.param_dict(prob.p)}

    def fail(status, message, v_start=math.nan, scan=()):
        return DesignResult(param, math.nan, math.nan, math.nan, math.nan, math.nan, 0, status,
                            False, message, time.perf_counter() - t_wall, reso.form.name,
                            start_value=v_start, timings=timings, settings=settings,
                            scan=list(scan))

    # (1) start: continuation of the smoothed law at a few values
    t0 = time.perf_counter()
    values = [start] if start is not None else list(np.linspace(lo, hi, n_scan))
    scan, best = [], None
    name = prob.check.name
    for i, v in enumerate(values):
        say(f"start: response at {param} = {v:.2f} ({i + 1}/{len(values)}, smoothed law)")
        pv = prob.p.copy()
        pv[index] = v
        br = _trace(res, pv, prob.f_range_hz, prob.check)
        a = np.asarray(br.records[name]) if br.n_points else np.array([np.nan])
        k = int(np.nanargmax(a)) if np.any(np.isfinite(a)) else 0
        row = {"value": float(v), "peak_amp_m": float(a[k]),
               "peak_freq_hz": float(br.freq_hz[k]) if br.n_points else math.nan,
               "status": br.status}
        scan.append(row)
        if br.converged and (best is None or row["peak_amp_m"] < best[0]["peak_amp_m"]):
            best = (row, br, pv)
    timings["start_s"] = time.perf_counter() - t0
    if best is None:
        return fail("start_failed", "no start trace covered the frequency range: "
                    + "; ".join(f"{param}={r['value']:g}: {r['status']}" for r in scan),
                    scan=scan)
    row, br, pv = best
    cands, msg = _make_candidates(reso, br, name, pv, 0.0, 0, refine=True)
    if cands is None:
        return fail("no_peak_in_range", f"at {param} = {row['value']:g}: {msg}", row["value"],
                    scan)

    # (2)-(3) NLP, verification, exchange
    t0 = time.perf_counter()
    out = _solve_exchange(prob, cands, row["value"], max_rounds if verify else 1,
                          [(pv, 0.0)] if verify else [], tol_hz, hessian, say)
    timings["nlp_and_verify_s"] = time.perf_counter() - t0
    sols = out["sols"]
    k = int(np.argmax([s[2] for s in sols]))
    cand_rows = [{"freq_hz": s[1], "amp_m": s[2], "at_range_end": s[3]} for s in sols]
    ver = (out["verified"] or [None])[0]
    v_amp = ver["amp"] if ver else math.nan
    v_freq = ver["freq"] if ver else math.nan
    problems = []
    f_lo, f_hi = prob.f_range_hz
    if not out["ipopt_ok"]:
        problems.append(f"Ipopt did not converge: return status {out['status']} after "
                        f"{out['iters']} iterations (the {param} it stopped at is not an "
                        "optimum)")
    else:
        if any(s[3] for s in sols):
            problems.append("a resonance was pushed to the end of the frequency range "
                            f"{f_lo:g}-{f_hi:g} Hz; widen f_range_hz")
        if ver is not None:
            if not ver["branch"].converged:
                problems.append(f"exact-law verification trace failed: {ver['branch'].status} "
                                f"({ver['branch'].message})")
            elif out.get("exchange_pending"):
                problems.append(f"the exact-law peak at {v_freq:.4f} Hz is not among the NLP "
                                f"candidates after {out['rounds']} rounds (raise max_rounds)")
            elif _branch_candidates(ver["branch"], name)[1]:
                problems.append("the verified response is largest at an end of the range")
    verified = (f"exact law {v_amp:.6g} m at {v_freq:.4f} Hz" if ver is not None
                else "not verified (verify=False)")
    message = ("; ".join(problems) if problems else
               f"{param}* = {out['value']:.6g}, peak of {reso.form.name} {sols[k][2]:.6g} m at "
               f"{sols[k][1]:.4f} Hz (NLP, eps = {res.eps:g}); {verified}; "
               f"Ipopt {out['status']} in {out['iters']} iterations, {out['rounds']} round(s)")
    return DesignResult(
        param=param, value=out["value"], peak_amp_m=sols[k][2], peak_freq_hz=sols[k][1],
        verified_peak_amp_m=v_amp, verified_peak_freq_hz=v_freq,
        ipopt_iterations=out["iters"], ipopt_status=out["status"], success=not problems,
        message=message, wall_s=time.perf_counter() - t_wall, measure=reso.form.name,
        candidates=cand_rows, rounds=out["rounds"], start_value=row["value"], timings=timings,
        settings=settings, scan=scan)


@limit_blas
def robust_design(model, param, bounds, f_range_hz, scenarios, tolerance=0.0, measure=None, *,
                  p=None, nh=7, nt=256, eps=EPS, verify_residual=None, verify_measure=None,
                  nominal: DesignResult | None = None, scale=None, ipopt=None, max_rounds=3,
                  tol_hz=None, hessian="auto", progress=None) -> RobustDesignResult:
    """The value of ``param`` in ``bounds`` minimising the worst resonance peak of ``measure``
    over scenarios (min-max design), for any system.

    ``scenarios``: a list of parameter overrides (dicts ``{name: value}`` applied to the base
    parameters ``p``; ``{}`` is the base itself); ``tolerance``: an error of the design
    parameter, each scenario then taken at value - tolerance, value, value + tolerance
    (``0``: exact).  One NLP: one copy of (omega, X, V, theta) per scenario peak candidate, the
    shared design value, one epigraph variable t >= m_c for all of them.  The start is the
    nominal optimum (``nominal``, else :func:`optimal_design` on ``p`` is run first), where
    every scenario is traced (smoothed law) for its candidates.  The worst case is verified by
    tracing every scenario at the robust value with the exact law, and also at the nominal
    optimum (``verified_worst_at_nominal_m``: what robustness buys).  Price of robustness:
    ``nominal_peak(robust) / nominal_peak(nominal) - 1``, the nominal peak that of the base
    parameters with no offset.  ``hessian="auto"`` by default (L-BFGS, then the exact Hessian
    from its answer): at a min-max optimum two scenario peaks are active and equal (a kink of
    the worst case), where L-BFGS alone stops short (docs/design-notes.md).  The other arguments
    as in :func:`optimal_design`.
    """
    t_wall = time.perf_counter()
    say = progress or (lambda msg: None)
    prob = _problem(model, param, bounds, f_range_hz, measure, p, nh, nt, eps, verify_residual,
                    verify_measure, scale, ipopt, hessian)
    res, reso, index, system = prob.res, prob.reso, prob.index, prob.res.system
    lo, hi = prob.bounds
    tolerance = check_real("tolerance", tolerance, lo=0)
    base = system.param_dict(prob.p)
    if tolerance > 0:
        try:
            system.check_params(base | {param: lo - tolerance})
        except ValueError as e:
            raise ValueError(f"tolerance = {tolerance:g}: the scenario value bounds[0] - "
                             f"tolerance = {lo - tolerance:g} is not allowed ({e})") from None
    if isinstance(scenarios, dict) or not len(scenarios):
        raise ValueError("scenarios must be a non-empty list of parameter overrides (dicts)")
    scen_p = []
    for i, over in enumerate(scenarios):
        if not isinstance(over, dict):
            raise ValueError(f"scenarios[{i}] must be a dict of parameter overrides")
        if param in over:
            raise ValueError(f"scenarios[{i}] overrides the design parameter {param!r}; use "
                             "tolerance for its error")
        scen_p.append(system.p(**(base | dict(over))))
    tol_hz = _tol_hz(tol_hz, prob.f_range_hz)
    max_rounds = check_int("max_rounds", max_rounds, lo=1, hi=20)
    if nominal is None:
        say("nominal optimum (the base parameters) first")
        nominal = optimal_design(res, param, prob.bounds, prob.f_range_hz, measure, p=prob.p,
                                 verify_residual=prob.exact, verify_measure=verify_measure,
                                 scale=prob.scale, ipopt=ipopt, progress=progress)
    settings = {"param": param, "bounds": [lo, hi], "scenarios": [dict(s) for s in scenarios],
                "tolerance": tolerance, "nh": res.layout.nh, "nt": res.layout.nt,
                "harmonics": list(res.layout.harmonics), "eps": res.eps,
                "f_range_hz": list(prob.f_range_hz), "measure": reso.form.name,
                "hessian": hessian, "p": base}

    def fail(status, message):
        return RobustDesignResult(param, math.nan, math.nan, math.nan, {}, nominal.value,
                                  nominal.verified_peak_amp_m, math.nan, math.nan, math.nan,
                                  math.nan, 0, status, False, message,
                                  time.perf_counter() - t_wall, settings=settings,
                                  nominal=nominal.as_dict())

    if not nominal.success:
        return fail("nominal_failed", f"the nominal optimum failed: {nominal.message}")
    offsets = [-tolerance, 0.0, tolerance] if tolerance > 0 else [0.0]
    scen, scen_ps = [], []
    for over, ps in zip(scenarios, scen_p):
        for d in offsets:
            scen.append({"overrides": dict(over), "offset": float(d),
                         "params": system.param_dict(ps)})
            scen_ps.append((ps, float(d)))
    v_nom = nominal.value
    name = prob.check.name
    # start: every scenario traced at the nominal optimum
    cands = []
    for j, (p0, d) in enumerate(scen_ps):
        say(f"start: scenario {j + 1}/{len(scen_ps)} at the nominal optimum "
            f"({scen[j]['overrides']}, {param} offset {d:+g})")
        pj = p0.copy()
        pj[index] = v_nom + d
        c, msg = _make_candidates(reso, _trace(res, pj, prob.f_range_hz, prob.check), name, pj,
                                  d, j)
        if c is None:
            return fail("no_peak_in_range", f"scenario {scen[j]['overrides']} at {param} = "
                        f"{v_nom + d:g}: {msg}")
        for ci in c:
            ci.p = p0
        cands += c
    out = _solve_exchange(prob, cands, v_nom, max_rounds, scen_ps, tol_hz, hessian, say)
    sols = out["sols"]
    problems = []
    if not out["ipopt_ok"]:
        return fail(out["status"], f"Ipopt did not converge: return status {out['status']} "
                    f"after {out['iters']} iterations")
    if any(s[3] for s in sols):
        problems.append("a resonance was pushed to the end of the frequency range; "
                        "widen f_range_hz")
    if out.get("exchange_pending"):
        problems.append("a verified peak is not among the NLP candidates (raise max_rounds)")
    ver = out["verified"]
    if any(not v["branch"].converged for v in ver):
        problems.append("an exact-law verification trace failed")
    # exact-law peaks of every scenario at the nominal optimum (the price/gain of robustness)
    at_nom = []
    for j, (p0, d) in enumerate(scen_ps):
        say(f"exact law at the nominal {param}* = {v_nom:.2f}: scenario {j + 1}/{len(scen_ps)}")
        pj = p0.copy()
        pj[index] = v_nom + d
        br = _trace(prob.exact, pj, prob.f_range_hz, prob.check)
        at_nom.append(br.peak(name)[0] if br.n_points else math.nan)
        if not br.converged:
            problems.append("an exact-law trace at the nominal optimum failed")
    rows = []
    for j, s in enumerate(scen):
        nlp_amp = max((sl[2] for c, sl in zip(out["cands"], sols) if c.scenario == j),
                      default=math.nan)
        rows.append(s | {"nlp_peak_amp_m": nlp_amp, "verified_peak_amp_m": ver[j]["amp"],
                         "verified_peak_freq_hz": ver[j]["freq"],
                         "verified_peak_at_nominal_m": at_nom[j]})
    jw = int(np.nanargmax([v["amp"] for v in ver]))
    worst_rob = float(ver[jw]["amp"])
    worst_nom = float(np.nanmax(at_nom))
    j_nom = next((j for j, (ps, d) in enumerate(scen_ps)
                  if d == 0.0 and np.array_equal(np.delete(ps, index), np.delete(prob.p, index))),
                 None)
    if j_nom is not None:
        nom_at_rob = float(ver[j_nom]["amp"])
    else:
        pj = prob.p.copy()
        pj[index] = out["value"]
        nom_at_rob = float(_trace(prob.exact, pj, prob.f_range_hz, prob.check).peak(name)[0])
    price = nom_at_rob / nominal.verified_peak_amp_m - 1.0
    message = ("; ".join(problems) if problems else
               f"robust {param} = {out['value']:.6g}: worst exact peak {worst_rob:.6g} m "
               f"(scenario {scen[jw]['overrides']}, offset {scen[jw]['offset']:+g}) vs "
               f"{worst_nom:.6g} m at the nominal {param}* = {v_nom:.6g}; price of robustness "
               f"{100 * price:.3f} %")
    return RobustDesignResult(
        param=param, value=out["value"], worst_peak_amp_m=out["t"] ** 0.5,
        verified_worst_peak_amp_m=worst_rob, verified_worst_scenario=rows[jw],
        nominal_value=v_nom, nominal_peak_amp_m=nominal.verified_peak_amp_m,
        verified_worst_at_nominal_m=worst_nom, nominal_peak_at_robust_m=nom_at_rob,
        price_of_robustness=price, robust_gain=1.0 - worst_rob / worst_nom,
        ipopt_iterations=out["iters"], ipopt_status=out["status"], success=not problems,
        message=message, wall_s=time.perf_counter() - t_wall, scenarios=rows,
        rounds=out["rounds"], settings=settings, nominal=nominal.as_dict())


@limit_blas
def resonance_sensitivity(residual, p, f_range_hz=None, measure=None, x0=None, omega0=None
                          ) -> Sensitivity:
    """A resonance peak of ``measure`` at parameters ``p`` and its derivatives w.r.t. every
    parameter by implicit differentiation of the resonance conditions.

    With ``z = (X, V, omega[, theta])`` the peak is the root of ``F(z; p) = [R, J_X V + J_omega,
    g, s] = 0`` (module docstring), found by Newton (``solve.newton``); then
    ``dz/dp = -F_z^{-1} F_p`` and ``d(amp)/dp = (m_z dz/dp + m_p) / (2 amp)`` with the CasADi
    Jacobians ``F_z, F_p, m_z``.  The start is (x0, omega0) if given, else the largest peak of a
    response of ``residual`` traced over ``f_range_hz``.  ``residual``: an HBMResidual with the
    smoothed law (with the exact law the peak is piecewise, a sawtooth).  ``measure`` as in
    :func:`optimal_design`.
    """
    res = differentiable(residual)
    system = res.system
    p = np.array(p, dtype=float)
    if p.shape != (len(system.params),):
        raise ValueError(f"p must have {len(system.params)} entries, got shape {p.shape}")
    if measure is None:
        measure = make_measure("max", group="tip") if "tip" in system.dof_groups else \
            make_measure("max")
    reso = _resonance(res, _form(res, measure))
    if x0 is None or omega0 is None:
        if f_range_hz is None:
            raise ValueError("f_range_hz is required when x0 and omega0 are not given")
        br = _trace(res, p, f_range_hz, measure)
        if not br.n_points:
            raise RuntimeError(f"the response at p = {system.param_dict(p)} could not be traced:"
                               f" {br.message}")
        _, _, x0, omega0 = br.peak(measure.name)            # refined: on the curve, at the max
    x0, omega0 = np.asarray(x0, float), float(omega0)
    j = reso.best_coord(x0)
    scales = reso.scales(x0, omega0, p, j)
    nr = reso.correct(reso.start(x0, omega0, p, j), p, scales, j)
    if not nr.success:
        raise RuntimeError(f"Newton on the resonance conditions failed at "
                           f"{system.param_dict(p)}: {nr.message} (||F|| = "
                           f"{nr.residual_norm:.3g} after {nr.iterations} iterations)")
    F, Fz, Fp, m, mz, mp = reso.system(j)(nr.x, p, scales)
    Fz = sp.csc_matrix(Fz.sparse())
    Fp = np.asarray(Fp)
    dz = np.column_stack([lin_solve(Fz, -Fp[:, i]) for i in range(Fp.shape[1])])
    amp = math.sqrt(float(m))
    d_amp = (np.asarray(mz) @ dz + np.asarray(mp)).ravel() / (2 * amp)
    d_freq = dz[2 * reso.nx] / (2 * np.pi)
    names = system.param_names
    X, _, w, _ = reso.unpack(nr.x)
    return Sensitivity(peak_amp_m=amp, peak_freq_hz=w / (2 * np.pi),
                       d_amp_dp=dict(zip(names, map(float, d_amp))),
                       d_freq_dp=dict(zip(names, map(float, d_freq))),
                       newton_iterations=nr.iterations, residual_norm=nr.residual_norm, X=X,
                       omega=w)


def plain(d):
    """Plain Python data of a result (numpy scalars/arrays to floats/lists; NaN kept): the
    package's one converter, ``_io.jsonable``."""
    return jsonable(d, nonfinite="keep")
