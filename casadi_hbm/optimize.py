"""Damper design by optimisation: the normal load N0 that minimises the resonance peak, posed as
one Ipopt NLP (``casadi.nlpsol('ipopt')``) on the same CasADi HBM residual (Eqs. 6-8, 17-19).

Formulation (why it looks like this)
------------------------------------
The objective "peak over frequency of the response" is a max over omega of a max over time:
a non-smooth, semi-infinite objective.  It is turned into a smooth NLP in three steps.

1. *Peak candidates as unknowns.*  Each candidate k carries its own periodic solution
   ``(omega_k, X_k)`` with ``R(X_k, omega_k; p(N0)) = 0`` (the HBM residual, Eq. 6) and the
   resonance condition ``d m / d omega = 0`` *along the solution curve*.  With ``V_k = dX/domega``
   (extra unknowns) this is the pair of constraints::

       J_X(X_k, omega_k) V_k + J_omega(X_k, omega_k) = 0          (implicit function theorem)
       grad_X m(X_k) . V_k + dm/domega|_X = 0                       (stationarity along the curve)

   ``J_X V`` is a forward directional derivative (``casadi.jtimes``) of the contact force, posed
   symbolically (:func:`_residual_pair`), so the NLP never forms J_X; Ipopt differentiates
   through it (L-BFGS: second derivatives of the smoothed contact law; exact Hessian: third).
   A frequency grid epigraph also works but is slow and grid-limited (docs/design-notes.md).
2. *Epigraph.*  ``minimise t  s.t.  t >= m_k`` for every candidate.  At an optimal load two peaks
   can be nearly equal (docs/design-notes.md, Den Hartog-like): minimising one tracked peak chases it
   until the other takes over, so every candidate is bounded by ``t``.
3. *Candidate exchange instead of a second-order condition.*  "R = 0 and dm/domega = 0" alone
   admits shoulders and valleys.  Here every candidate starts *on* a maximum of a traced response
   (continuation), where the stationary point is isolated, and after each solve the response at
   N0* is traced with the *exact* law: if its maximum is not one of the candidates, that peak is
   added and the NLP re-solved (warm start), as in exchange methods for semi-infinite programs.
   The check uses the exact measure on the whole range, so a candidate that slid to a shoulder
   (or a missed peak) cannot go unnoticed; the second-order condition would need d2X/domega2 as
   further unknowns (fourth derivatives in the Hessian) and still would not see a missed peak.

Measure.  ``measure="time_max"`` (default) is the exact response measure of the paper, the
largest tip displacement over one period ``max_t |x_tip(t)|``, made smooth by taking the phase
``theta_k`` of the maximum as an unknown with ``x_tip'(theta_k) = 0``: then ``m = x_tip(theta_k)^2``
and, by the envelope theorem, ``dm/domega = 2 x_tip(theta_k) e(theta_k) . V_tip`` (no
``dtheta/domega`` term), so the resonance condition is ``e(theta_k) . V_tip = 0``.  After every
solve ``theta_k`` is checked against a 4096-sample scan of the period (a switch to another
extremum restarts it there).  ``measure="h1"`` uses the first-harmonic amplitude squared
``X1c^2 + X1s^2`` of the tip (simpler, biased by the higher harmonics).

Contact law.  Ipopt assumes C2 functions; the exact Jenkins law makes the adjoint and second-order
terms jump (docs/design-notes.md), so the NLP and its start (continuation) use the smoothed law
``eps > 0`` (friction.py), and the answer is verified with the exact law by continuation.

Scaling.  Unknowns are O(1): ``N0 = 1e3 n`` (N), ``omega = omega_mid + omega_half u`` with u in
[-1, 1] the frequency range, ``X`` and ``V`` divided per DOF by the size of the start guess (X ~
1e-3 m at the tip, ~1e-6 m at the root), ``t`` by the squared start amplitude; residuals by ||Fe||,
the ``J V + J_omega`` rows by ||J_omega||, the resonance row by ||V_tip||, the stationarity row by
||X_tip||, all at the start point.

Public functions: :func:`optimal_load`, :func:`robust_load`, :func:`peak_sensitivity`.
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
from functools import cached_property, lru_cache
from itertools import product

import casadi as ca
import numpy as np
import scipy.sparse as sp
from scipy.signal import find_peaks

from . import _interrupts
from ._threads import limit_blas
from ._validate import check_int, check_real
from .bladed_disk import BladedDisk
from .continuation import ContinuationOptions, trace_frf
from .harmonics import basis, check_nh_nt
from .residual import HBMResidual
from .solve import lin_solve
from .system import check_contact_param

F_RANGE = (545.0, 556.0)
"""Default frequency range, Hz (the paper's figures, around the ND1 resonance)."""
EPS = 1e-3
"""Default width of the smoothed Jenkins law (relative to mu*N; model error ~1e-4)."""
N_SCALE = 1e3
"""Scale of N0 in the NLP, N."""
MEASURES = ("time_max", "h1")
HESSIANS = ("exact", "limited-memory", "auto")
PAIR_OPTS = {"max_num_dir": 4}
"""Options of the per-contact SX function (see _residual_pair)."""
IPOPT_SUCCESS = ("Solve_Succeeded", "Solved_To_Acceptable_Level")
N_TIME = 4096
"""Phase samples of the period scan that checks the time maximum (as records.max_amplitude)."""


# -- results ----------------------------------------------------------------------------------
@dataclass
class OptimalLoadResult:
    """Result of :func:`optimal_load` (all SI units; ``as_dict`` gives plain data)."""

    n0_opt: float
    """Optimal static normal load N0*, N (NaN if no NLP was solved)."""
    peak_amp_m: float
    """Largest peak of the NLP measure at N0* (smoothed law), m."""
    peak_freq_hz: float
    """Frequency of that peak, Hz."""
    verified_peak_amp_m: float
    """Exact-law peak at N0*, max over one period of |x_tip(t)|, refined on a traced response, m."""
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
    candidates: list = field(default_factory=list)
    """Per candidate at N0*: dict(freq_hz, amp_m, at_range_end)."""
    rounds: int = 0
    """NLP solves (1 + candidate exchanges)."""
    n0_start: float = math.nan
    timings: dict = field(default_factory=dict)
    settings: dict = field(default_factory=dict)
    scan: list = field(default_factory=list)
    """Start scan: dict(n0, peak_amp_m, peak_freq_hz) per traced N0 (smoothed law)."""

    def as_dict(self) -> dict:
        return _plain(asdict(self))


@dataclass
class RobustLoadResult:
    """Result of :func:`robust_load`."""

    n0_robust: float
    """N0 minimising the worst peak over the scenarios, N."""
    worst_peak_amp_m: float
    """Worst-case NLP peak over the scenarios at the robust N0 (smoothed law), m."""
    verified_worst_peak_amp_m: float
    """Worst exact-law peak over the scenarios at the robust N0, m."""
    verified_worst_scenario: dict
    n0_nominal: float
    """Nominal optimum (:func:`optimal_load` at A0 = 0, exact N0), N."""
    nominal_peak_amp_m: float
    """Verified nominal peak at the nominal optimum, m."""
    verified_worst_at_nominal_m: float
    """Worst exact-law peak over the scenarios if the nominal optimum is used, m."""
    nominal_peak_at_robust_m: float
    """Verified nominal-scenario peak (A0 = 0, no N0 error) at the robust N0, m."""
    price_of_robustness: float
    """Relative loss of nominal performance, peak_nominal(N0_rob)/peak_nominal(N0*) - 1."""
    robust_gain: float
    """Relative worst-case improvement, 1 - worst(N0_rob)/worst(N0*)."""
    ipopt_iterations: int
    ipopt_status: str
    success: bool
    message: str
    wall_s: float
    scenarios: list = field(default_factory=list)
    """Per scenario: its parameters and the verified peaks at the robust and nominal N0."""
    rounds: int = 0
    settings: dict = field(default_factory=dict)
    nominal: dict = field(default_factory=dict)

    def as_dict(self) -> dict:
        return _plain(asdict(self))


@dataclass
class PeakSensitivity:
    """A resonance peak and its derivatives by implicit differentiation (peak_sensitivity)."""

    n0: float
    peak_amp_m: float
    """Peak of the measure (amplitude, m) at the resonance point."""
    peak_freq_hz: float
    d_amp_d_n0: float
    """d(peak amplitude)/dN0, m/N."""
    d_freq_d_n0: float
    """d(peak frequency)/dN0, Hz/N."""
    d_amp_dp: dict
    """d(peak amplitude)/dp for every parameter of the system (``param_names``)."""
    d_freq_dp: dict
    """d(peak frequency, Hz)/dp for every parameter."""
    newton_iterations: int
    residual_norm: float
    X: np.ndarray = field(repr=False, default=None)
    omega: float = math.nan

    def as_dict(self) -> dict:
        d = asdict(self)
        d.pop("X")
        return _plain(d)


# -- the resonance equations of one residual ----------------------------------------------------
def _residual_pair(res: HBMResidual, X, V, omega, p):
    """MX expressions ``R(X, omega; p)`` and ``G = J_X V + J_omega`` of a residual.

    Structured form (docs/design-notes.md: MX outside, a small SX function inside): with
    ``R = A(omega) X + B^T F(B X; q(p)) - Fe(p)`` (residual.py),
    ``G = A(omega) V + (A1 + 2 omega A2) X + B^T F_r(B X; q) (B V)`` -- the contact force and its
    directional derivative as one SX function of (r, v, q) of one contact, mapped over the
    contacts, so every derivative Ipopt needs is built on that 2(2Nh+1)+5-input function and not
    on the whole unrolled graph (its ``max_num_dir`` keeps CasADi from building 64-direction
    forward functions of it: NLP build 6-11 s -> 0.6 s at Nh = 7, Nt = 256).  It is checked against
    the residual's own R, J_X, J_omega at a random point; if it disagrees (or the system has
    cubic springs) the generic form ``jtimes(res.f_R)`` is used.
    """
    def generic():
        R = res.f_R(X, omega, p)
        return R, ca.jtimes(R, X, V) + ca.jacobian(R, omega)

    sysm = res.system
    if sysm.cubic_springs or not sysm.contacts:
        return generic()
    try:
        from .friction import CONTACT_PARAMS, jenkins_aft
        from .residual import to_dm
        lay = res.layout
        cf = jenkins_aft(lay, eps=res.eps, periods=getattr(res, "periods", 2))
        r, v = ca.SX.sym("r", lay.ncoef), ca.SX.sym("v", lay.ncoef)
        q = [ca.SX.sym(n) for n in CONTACT_PARAMS]
        Fc = cf(r, *q)
        pair = ca.Function("contact_pair", [r, v, *q], [Fc, ca.jtimes(Fc, r, v)], PAIR_OPTS)
        ncont = len(sysm.contacts)
        names = sysm.param_names
        rows = [ca.horzcat(*[p[names.index(ref)] if isinstance(ref, str) else float(ref)
                             for ref in (c.ref(n) for c in sysm.contacts)])
                for n in CONTACT_PARAMS]
        B = to_dm(res.Bh)
        A0, A1, A2 = to_dm(res.A0), to_dm(res.A1), to_dm(res.A2)
        rc = ca.reshape(ca.mtimes(B, X), lay.ncoef, ncont)
        vc = ca.reshape(ca.mtimes(B, V), lay.ncoef, ncont)
        F, Fv = pair.map(ncont)(rc, vc, *rows)
        R = (ca.mtimes(A0, X) + omega * ca.mtimes(A1, X) + omega ** 2 * ca.mtimes(A2, X)
             + ca.mtimes(B.T, ca.vec(F)) - res.f_Fe(p))
        G = (ca.mtimes(A0, V) + omega * ca.mtimes(A1, V) + omega ** 2 * ca.mtimes(A2, V)
             + ca.mtimes(A1, X) + 2 * omega * ca.mtimes(A2, X) + ca.mtimes(B.T, ca.vec(Fv)))
        # check against the residual's own R, J_X, J_omega at a random point
        check = ca.Function("check", [X, V, omega, p], [R, G, ca.mtimes(A0, X), ca.mtimes(A0, V)])
        rng = np.random.default_rng(1)
        X0, V0, w0, p0 = (1e-5 * rng.standard_normal(res.nx), 1e-7 * rng.standard_normal(res.nx),
                          3e3, sysm.p())
        R0, G0, AX, AV = (np.asarray(o).ravel() for o in check(X0, V0, w0, p0))
        Rr, J, Jw = res.jacobian(X0, w0, p0)
        if (np.linalg.norm(R0 - Rr) <= 1e-9 * np.linalg.norm(AX)
                and np.linalg.norm(G0 - (J @ V0 + Jw)) <= 1e-9 * np.linalg.norm(AV + AX)):
            return R, G
    except (AttributeError, TypeError, ValueError, RuntimeError, IndexError):
        pass
    return generic()


class _Resonance:
    """CasADi functions of the resonance conditions of one residual, built once.

    ``parts(X, V, omega, theta, p) -> (R, G, g, s, m)`` with ``G = J_X V + J_omega``, ``g`` the
    resonance condition (proportional to dm/domega along the curve), ``s`` the time-maximum
    stationarity ``x'(theta)`` (zero for ``h1``) and ``m`` the squared amplitude measure.
    ``system(z, p) -> (F, dF/dz, dF/dp)`` is the square system in ``z = [X, V, omega, theta]``
    (theta omitted for ``h1``) used by peak_sensitivity (Newton, implicit differentiation).
    """

    def __init__(self, res: HBMResidual, dof: int, measure: str):
        self.res, self.dof, self.measure = res, dof, measure
        nx, nc = res.nx, res.layout.ncoef
        self.nx, self.nc = nx, nc
        self.has_theta = measure == "time_max"
        npar = len(res.system.params)
        X, V = ca.MX.sym("X", nx), ca.MX.sym("V", nx)
        w, th, p = ca.MX.sym("omega"), ca.MX.sym("theta"), ca.MX.sym("p", npar)
        R, G = _residual_pair(res, X, V, w, p)
        Xt, Vt = X[dof * nc:(dof + 1) * nc], V[dof * nc:(dof + 1) * nc]
        if self.has_theta:
            e = ca.vertcat(1, *[f(h * th) for h in range(1, res.layout.nh + 1)
                                for f in (ca.cos, ca.sin)])
            de = ca.vertcat(0, *[v for h in range(1, res.layout.nh + 1)
                                 for v in (-h * ca.sin(h * th), h * ca.cos(h * th))])
            x = ca.dot(e, Xt)
            m, g, s = x ** 2, ca.dot(e, Vt), ca.dot(de, Xt)
        else:
            m = Xt[1] ** 2 + Xt[2] ** 2
            g, s = Xt[1] * Vt[1] + Xt[2] * Vt[2], ca.MX(0)
        names = ["X", "V", "omega", "theta", "p"]
        self.parts = ca.Function("resonance_parts", [X, V, w, th, p], [R, G, g, s, m], names,
                                 ["R", "G", "g", "s", "m"])
        self.nz = 2 * nx + 1 + int(self.has_theta)

    @cached_property
    def system(self) -> ca.Function:
        """The square system and its Jacobians (built on first use: a few seconds, needed by
        :func:`peak_sensitivity` only -- the NLP starts from unpolished branch points)."""
        nx = self.nx
        z = ca.MX.sym("z", self.nz)
        p = ca.MX.sym("p", len(self.res.system.params))
        sc = ca.MX.sym("scales", 4)             # rows of R, G, g, s divided by these
        th = z[2 * nx + 1] if self.has_theta else 0
        R, G, g, s, m = self.parts(z[:nx], z[nx:2 * nx], z[2 * nx], th, p)
        F = ca.vertcat(R / sc[0], G / sc[1], g / sc[2], s / sc[3]) if self.has_theta else \
            ca.vertcat(R / sc[0], G / sc[1], g / sc[2])
        return ca.Function("resonance_system", [z, p, sc],
                           [F, ca.jacobian(F, z), ca.jacobian(F, p), m,
                            ca.jacobian(m, z), ca.jacobian(m, p)],
                           ["z", "p", "scales"], ["F", "F_z", "F_p", "m", "m_z", "m_p"])

    def pack(self, X, V, omega, theta):
        parts = [X, V, [omega]] + ([[theta]] if self.has_theta else [])
        return np.concatenate([np.ravel(a) for a in parts])

    def unpack(self, z):
        nx = self.nx
        theta = float(z[2 * nx + 1]) if self.has_theta else 0.0
        return z[:nx], z[nx:2 * nx], float(z[2 * nx]), theta

    def tip(self, X):
        return np.asarray(X)[self.dof * self.nc:(self.dof + 1) * self.nc]

    def time_max(self, X):
        """(max_t |x_tip|, phase of the maximum) on N_TIME samples."""
        th = 2 * np.pi * np.arange(N_TIME) / N_TIME
        x = basis(self.res.layout.nh, th) @ self.tip(X)
        k = int(np.argmax(np.abs(x)))
        return float(abs(x[k])), float(th[k])

    def amplitude(self, X, theta):
        """sqrt of the measure m at (X, theta)."""
        Xt = self.tip(X)
        if self.has_theta:
            return float(abs(basis(self.res.layout.nh, [theta])[0] @ Xt))
        return float(math.hypot(Xt[1], Xt[2]))

    def scales(self, X, omega, p):
        """Row scales of (R, G, g, s): ||Fe||, ||J_omega||, ||V_tip||, ||X_tip|| at a point."""
        r_s = max(float(np.linalg.norm(self.res.excitation(p))), 1e-300)
        _, J, Jw = self.res.evaluate(X, omega, p)
        V = lin_solve(J, -Jw)
        v_s = float(np.linalg.norm(self.tip(V))) if V is not None else 0.0
        x_s = float(np.linalg.norm(self.tip(X)))
        return (r_s, max(float(np.linalg.norm(Jw)), 1e-300), max(v_s, 1e-300), max(x_s, 1e-300))

    def start(self, X, omega, p):
        """Start vector at a branch point: V from J_X V = -J_omega, theta of the time maximum."""
        _, J, Jw = self.res.evaluate(X, omega, p)
        V = lin_solve(J, -Jw)
        if V is None:
            V = np.zeros(self.nx)
        return self.pack(X, V, omega, self.time_max(X)[1])

    def newton(self, z0, p, scales, tol=1e-10, max_iter=30):
        """Newton on the (row-scaled) square resonance system from z0; converged when
        ||F|| <= tol (R rows relative to ||Fe||, like the continuation's tolerance) and the
        step stopped shrinking (roundoff floor).  Returns (z, converged, iterations, ||F||)."""
        z = np.array(z0, dtype=float)
        nf = math.inf
        for it in range(max_iter + 1):
            F, Fz = (self.system(z, p, scales)[k] for k in (0, 1))
            F = np.asarray(F).ravel()
            nf_prev, nf = nf, float(np.linalg.norm(F))
            if not np.isfinite(nf):
                return z, False, it, nf
            if nf <= tol and (nf <= 1e-3 * tol or nf > 0.5 * nf_prev):
                return z, True, it, nf
            if it == max_iter:
                break
            dz = lin_solve(sp.csc_matrix(Fz.sparse()), -F)
            if dz is None or not np.all(np.isfinite(dz)):
                return z, False, it, nf
            t = 1.0
            for _ in range(12):                       # halve while ||F|| grows
                Fn = np.asarray(self.system(z + t * dz, p, scales)[0]).ravel()
                if np.linalg.norm(Fn) < nf or t < 1e-3:
                    break
                t *= 0.5
            z = z + t * dz
        return z, False, max_iter, nf


_RESONANCE = weakref.WeakKeyDictionary()


def _resonance(res, dof, measure) -> _Resonance:
    per = _RESONANCE.setdefault(res, {})
    key = (dof, measure)
    if key not in per:
        per[key] = _Resonance(res, dof, measure)
    return per[key]


@lru_cache(maxsize=8)
def _residual(disk: BladedDisk, nh: int, nt: int, eps):
    """One residual per (disk, Nh, Nt, eps); N0, A0, E0, mu, kx are symbolic parameters."""
    return HBMResidual(disk.system("cyclic"), nh=nh, nt=nt, eps=eps)


# -- candidates ---------------------------------------------------------------------------------
@dataclass
class _Candidate:
    """A peak candidate: scenario parameters (N0 entry = design N0 + delta), start vector."""

    p: np.ndarray
    delta: float
    z: np.ndarray
    scales: tuple
    scenario: int = 0


def _trace(res, p, f_range_hz):
    _interrupts.check()
    return trace_frf(res, p, f_range_hz[0], f_range_hz[1],
                     options=ContinuationOptions(progress=False))


def _branch_candidates(branch, fraction=0.8, prominence=1e-3):
    """Indices of the prominent interior maxima of the tip amplitude along a branch with at least
    ``fraction`` of the largest one (the global one always), and whether an end of the range is
    the overall maximum."""
    a = np.asarray(branch.records["tip_amp_m"])
    k = int(np.argmax(a))
    pk, _ = find_peaks(np.concatenate([[-np.inf], a, [-np.inf]]), prominence=prominence * a[k])
    pk = [i - 1 for i in pk if 0 < i - 1 < a.size - 1 and a[i - 1] >= fraction * a[k]]
    if 0 < k < a.size - 1 and k not in pk:
        pk.append(k)
    return sorted(pk), k in (0, a.size - 1)


def _make_candidates(reso, branch, p, delta, scenario, fraction=0.8):
    """Start candidates at the prominent maxima of a traced (smoothed-law) branch, or
    (None, message)."""
    if not branch.converged:
        return None, f"start trace failed ({branch.status}: {branch.message})"
    idx, end_max = _branch_candidates(branch, fraction)
    if not idx:
        return None, (f"no resonance peak inside {branch.f_range_hz[0]:g}-{branch.f_range_hz[1]:g} Hz "
                      f"(the response is largest at the end of the range); widen f_range_hz")
    cands = [_Candidate(p=p, delta=delta, z=reso.start(branch.X[i], branch.omega[i], p),
                        scales=reso.scales(branch.X[i], branch.omega[i], p), scenario=scenario)
             for i in idx]
    msg = "the largest response is at an end of the range" if end_max else ""
    return cands, msg


# -- the NLP ------------------------------------------------------------------------------------
class _PeakNLP:
    """min t s.t. t >= m_c, resonance conditions of every candidate c, N0 in [nmin, nmax].

    Unknowns ``[t, n, u (K), X (nx, K), V (nx, K), theta (K)]``, all scaled (module docstring).
    MX outside: the resonance function (structured, see :func:`_residual_pair`) mapped over
    the K candidates, so its derivative functions are built once whatever K.  ``hessian``:
    ``"exact"`` (third derivatives of the smoothed law; build ~3 s) or ``"limited-memory"``
    (L-BFGS, first derivatives of the constraints only; build ~0.6 s; both took 9-10 Ipopt
    iterations for the nominal optimum, Nh = 7, Nt = 256).  Expanding the
    whole resonance function into one SX graph (~9e4 nodes at Nh = 7, Nt = 256) made the exact
    Hessian ~4e6 nodes per candidate (20 s to build, >4 GB for 9 scenarios): avoided.
    """

    def __init__(self, reso: _Resonance, cands, n0_index, n0_bounds, f_range_hz, ipopt=None,
                 hessian="exact"):
        self.reso, self.cands = reso, cands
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
        self.m_s = max(reso.amplitude(z[0], z[3]) for z in Z) ** 2
        npar = len(reso.res.system.params)
        t, n = ca.MX.sym("t"), ca.MX.sym("n")
        U, Th = ca.MX.sym("u", 1, K), ca.MX.sym("theta", 1, K)
        Xm, Vm = ca.MX.sym("X", nx, K), ca.MX.sym("V", nx, K)
        P0 = np.column_stack([c.p for c in cands])
        P0[n0_index] = [c.delta for c in cands]              # scenario load N0 + delta
        sel = np.zeros((npar, K))
        sel[n0_index] = 1.0
        P = ca.DM(P0) + N_SCALE * n * ca.DM(sel)
        args = (ca.mtimes(ca.diag(ca.DM(self.dx)), Xm), ca.mtimes(ca.diag(ca.DM(self.dv)), Vm),
                self.w_mid + self.w_half * U, Th, P)
        R, G, g, s, m = reso.parts.map(K)(*args)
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
        self.lbx = np.concatenate([[0.0, n0_bounds[0] / N_SCALE], -np.ones(K),
                                   np.full(2 * nx * K + K, -inf)])
        self.ubx = np.concatenate([[inf, n0_bounds[1] / N_SCALE], np.ones(K),
                                   np.full(2 * nx * K + K, inf)])
        if not reso.has_theta:                                 # theta unused: pin it
            self.lbx[-K:] = self.ubx[-K:] = 0.0
        self.lbg = np.zeros(neq + K)
        self.ubg = np.concatenate([np.zeros(neq), np.full(K, inf)])
        opts = {"ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes",
                "ipopt.tol": 1e-9, "ipopt.max_iter": 500,
                "ipopt.hessian_approximation": hessian}
        opts = opts | _ipopt_opts(ipopt or {})
        self.solver = ca.nlpsol("optimal_load", "ipopt",
                                {"x": self.x, "f": t, "g": ca.vertcat(*cons)}, opts)

    def x0(self, n0):
        reso, K = self.reso, self.K
        Z = [reso.unpack(c.z) for c in self.cands]
        ms = [reso.amplitude(z[0], z[3]) ** 2 / self.m_s for z in Z]
        x = np.concatenate([[max(ms), n0 / N_SCALE],
                            [(z[2] - self.w_mid) / self.w_half for z in Z],
                            np.concatenate([z[0] / self.dx for z in Z]),
                            np.concatenate([z[1] / self.dv for z in Z]),
                            [z[3] if reso.has_theta else 0.0 for z in Z]])
        assert x.size == 2 + K * (2 * reso.nx + 2)
        return np.clip(x, self.lbx, self.ubx)

    def solve(self, n0):
        _interrupts.check()                  # noted while the NLP was built (C++ code)
        with _interruptible():
            sol = self.solver(x0=self.x0(n0), lbx=self.lbx, ubx=self.ubx, lbg=self.lbg,
                              ubg=self.ubg)
        st = self.solver.stats()
        x = np.asarray(sol["x"]).ravel()
        return x, st.get("return_status", "unknown"), int(st.get("iter_count", -1)), \
            bool(st.get("success", False))

    def unpack(self, x):
        """(n0, t, [(z, freq_hz, amp, at_range_end)] per candidate) from the NLP solution."""
        reso, nx, K = self.reso, self.reso.nx, self.K
        n0, t = float(x[1] * N_SCALE), float(x[0]) * self.m_s
        U = x[2:2 + K]
        Xm = x[2 + K:2 + K + nx * K].reshape(K, nx) * self.dx
        Vm = x[2 + K + nx * K:2 + K + 2 * nx * K].reshape(K, nx) * self.dv
        Th = x[2 + K + 2 * nx * K:]
        out = []
        for k in range(K):
            w = self.w_mid + self.w_half * float(U[k])
            z = reso.pack(Xm[k], Vm[k], w, float(Th[k]))
            out.append((z, w / (2 * np.pi), reso.amplitude(Xm[k], float(Th[k])),
                        abs(float(U[k])) > 1 - 1e-6))
        return n0, t, out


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


def _ipopt_opts(user):
    """User options: bare Ipopt names get the ``ipopt.`` prefix; ``defaults | user``."""
    return {(k if k.startswith("ipopt.") or k in ("print_time", "expand") else f"ipopt.{k}"): v
            for k, v in user.items()}


# -- argument checks ----------------------------------------------------------------------------
def _check_common(nmin, nmax, nh, nt, eps, f_range_hz, measure, hessian, names=None):
    """The argument rules of optimal_load and robust_load; ``names`` maps an argument to the
    name errors give it (the CLI passes its flags: "--nmin", ...)."""
    n = (names or {}).get
    nmin = check_real(n("nmin", "nmin"), nmin, lo=0, lo_open=True)
    nmax = check_real(n("nmax", "nmax"), nmax, lo=0, lo_open=True)
    if nmin >= nmax:
        raise ValueError(f"{n('nmin', 'nmin')} = {nmin:g} must be < {n('nmax', 'nmax')} = "
                         f"{nmax:g}; allowed 0 < {n('nmin', 'nmin')} < {n('nmax', 'nmax')}")
    nh, nt = check_nh_nt(nh, nt, n("nh", "nh"), n("nt", "nt"))
    eps = check_real(n("eps", "eps"), eps, lo=0, lo_open=True, hi=1.0,
                     hint="the NLP needs the smoothed (C2) law, eps > 0")
    if len(f_range_hz) != 2:
        raise ValueError("f_range_hz must be (f_lo, f_hi) in Hz")
    f_lo = check_real("f_range_hz[0]", f_range_hz[0], lo=0, lo_open=True)
    f_hi = check_real("f_range_hz[1]", f_range_hz[1], lo=f_lo, lo_open=True,
                      hint="need 0 < f_range_hz[0] < f_range_hz[1]")
    if measure not in MEASURES:
        raise ValueError(f"measure = {measure!r} is not allowed; allowed {MEASURES}")
    if hessian not in HESSIANS:
        raise ValueError(f"hessian = {hessian!r} is not allowed; allowed {HESSIANS}")
    return nmin, nmax, nh, nt, eps, (f_lo, f_hi)


def _check_scenarios(a0_max, n_a0, delta, nmin, names=None):
    """The scenario rules of robust_load (``names`` as in :func:`_check_common`)."""
    n = (names or {}).get
    a0_max = check_contact_param("a0", a0_max, n("a0_max", "a0_max"))
    n_a0 = check_int(n("n_a0", "n_a0"), n_a0, lo=1, hi=50)
    delta = check_real(n("delta", "delta"), delta, lo=0, hi=nmin, hi_open=True,
                       hint=f"the scenario load {n('nmin', 'nmin')} - {n('delta', 'delta')} "
                            "must stay positive")
    return a0_max, n_a0, delta


def scenario_text(scenario: dict, n0: float | None = None) -> str:
    """A robust_load scenario in words: its A0, its N0 offset (and the load it gives at ``n0``),
    and E0 and mu."""
    d = scenario["delta"]
    load = f" (N0 = {n0 + d:.2f} N)" if n0 is not None and np.isfinite(n0) else ""
    return (f"A0 = {scenario['a0']:g} N, N0 offset {d:+g} N{load}, E0 = {scenario['e0']:g} N, "
            f"mu = {scenario['mu']:g}")


def _n0_index(system):
    return system.param_names.index("N0")


# -- core solve loop ----------------------------------------------------------------------------
def _solve_nlp(reso, cands, n0_idx, bounds, f_range_hz, ipopt, hessian, n0):
    """One NLP solve: (n0, t, sols, status, iterations, ok).  ``hessian="auto"``: L-BFGS first
    (robust far from the optimum), then the exact Hessian warm-started from its solution (fast
    and accurate near it, e.g. at a min-max kink); if that second solve fails, the L-BFGS answer
    is kept and its status says so."""
    phases = ["limited-memory", "exact"] if hessian == "auto" else [hessian]
    best, iters = None, 0
    for h in phases:
        nlp = _PeakNLP(reso, cands, n0_idx, bounds, f_range_hz, ipopt, h)
        x, status, it, ok = nlp.solve(n0)
        iters += max(it, 0)
        ok = ok and status in IPOPT_SUCCESS
        n0_h, t, sols = nlp.unpack(x)
        if ok or best is None:
            tag = status if len(phases) == 1 else f"{status} ({h})"
            best = (n0_h, t, sols, tag, ok)
        if not ok:
            break
        n0 = n0_h
        cands = [_Candidate(p=c.p, delta=c.delta, z=sl[0], scales=c.scales, scenario=c.scenario)
                 for c, sl in zip(cands, sols)]
    n0_b, t, sols, status, ok = best
    return n0_b, t, sols, status, iters, ok


def _solve_exchange(reso, res_exact, cands, n0_start, bounds, f_range_hz, ipopt, max_rounds,
                    scenario_ps, tol_hz, hessian, say=lambda msg: None):
    """NLP + exact-law verification + candidate exchange.  Returns a dict of outcomes."""
    n0_idx = _n0_index(reso.res.system)
    iters, rounds, n0 = 0, 0, n0_start
    while True:
        rounds += 1
        say(f"Ipopt, round {rounds}: {len(cands)} peak candidate(s)")
        n0, t, sols, status, it, ok = _solve_nlp(reso, cands, n0_idx, bounds, f_range_hz, ipopt,
                                                 hessian, n0)
        iters += it
        out = {"n0": n0, "t": t, "sols": sols, "status": status, "iters": iters,
               "rounds": rounds, "ipopt_ok": ok, "cands": cands, "verified": None, "added": []}
        if not out["ipopt_ok"]:
            return out
        # the time maximum may have switched to another extremum: restart theta there
        switched = False
        for c, (z, _, amp, _) in zip(cands, sols):
            c.z = z
            if reso.has_theta:
                a_scan, th_scan = reso.time_max(reso.unpack(z)[0])
                if a_scan > amp * (1 + 1e-7):
                    X, V, w, _ = reso.unpack(z)
                    c.z = reso.pack(X, V, w, th_scan)
                    switched = True
        # exact-law verification of every scenario at the new N0
        ver = []
        for j, (p_s, delta) in enumerate(scenario_ps):
            say(f"exact-law check at N0 = {n0 + delta:.2f} N ({j + 1}/{len(scenario_ps)})")
            p = p_s.copy()
            p[n0_idx] = n0 + delta
            br = _trace(res_exact, p, f_range_hz)
            if br.n_points:
                amp, f, X, w = br.peak("tip_amp_m")
            else:
                amp = f = w = math.nan
                X = None
            ver.append({"scenario": j, "branch": br, "amp": amp, "freq": f, "X": X, "omega": w})
        out["verified"] = ver
        # exchange: a verified peak that none of the scenario's candidates tracks is added
        new = []
        for v in ver:
            if v["X"] is None or not v["branch"].converged:
                continue
            fs = [s[1] for c, s in zip(cands, sols) if c.scenario == v["scenario"]]
            if not fs or min(abs(np.array(fs) - v["freq"])) > tol_hz:
                p = scenario_ps[v["scenario"]][0].copy()
                delta = scenario_ps[v["scenario"]][1]
                p[n0_idx] = n0 + delta
                new.append(_Candidate(p=scenario_ps[v["scenario"]][0], delta=delta,
                                      z=reso.start(v["X"], v["omega"], p),
                                      scales=reso.scales(v["X"], v["omega"], p),
                                      scenario=v["scenario"]))
        out["added"] = new
        if (not new and not switched) or rounds >= max_rounds:
            out["exchange_pending"] = bool(new or switched)
            return out
        cands = cands + new
        for c in cands:
            X, V, w, th = reso.unpack(c.z)
            p = c.p.copy()
            p[n0_idx] = n0 + c.delta
            c.scales = reso.scales(X, w, p)


# -- public API ---------------------------------------------------------------------------------
@limit_blas
def optimal_load(nmin=600.0, nmax=3000.0, a0=0.0, nh=7, nt=256, eps=EPS, f_range_hz=F_RANGE,
                 e0=None, disk: BladedDisk | None = None, n_scan=5, n0_start=None,
                 measure="time_max", ipopt=None, max_rounds=3, verify=True,
                 tol_hz=None, hessian="limited-memory", progress=None) -> OptimalLoadResult:
    """The static normal load N0* in [nmin, nmax] minimising the resonance peak (max over
    frequency and over one period of |x_tip(t)|) of the tuned bladed disk (cyclic model).

    Steps: (1) trace the smoothed-law response (eps) at ``n_scan`` loads evenly spaced in
    [nmin, nmax] (or only at ``n0_start``) and take the prominent peaks of the best one as
    candidates (V from J_X V = -J_omega, theta from a scan of the period); (2) solve the epigraph
    NLP of the module docstring with Ipopt; (3) trace the exact-law response at N0* and take its
    refined peak (``verified_*``); if that peak is not one of the candidates, add it and re-solve
    (at most ``max_rounds`` solves; ``verify=False`` skips (3) and leaves ``verified_*`` NaN).
    ``ipopt`` are extra Ipopt options (``defaults | ipopt``, bare names get ``ipopt.``);
    ``hessian`` is ``"limited-memory"`` (default), ``"exact"`` (see _PeakNLP) or ``"auto"``
    (both in turn, see _solve_nlp).  ``progress``: None or a callable taking a one-line
    message at each stage (start traces, Ipopt rounds, exact-law checks).

    Failures are reported, not raised: ``success`` is False and ``ipopt_status``/``message`` say
    why (Ipopt's return status, a start trace without a peak in the range, a resonance pushed to
    the end of the frequency range, a failed verification).
    """
    t_wall = time.perf_counter()
    say = progress or (lambda msg: None)
    nmin, nmax, nh, nt, eps, f_range_hz = _check_common(nmin, nmax, nh, nt, eps, f_range_hz,
                                                         measure, hessian)
    a0 = check_contact_param("a0", a0)
    n_scan = check_int("n_scan", n_scan, lo=1, hi=100)
    max_rounds = check_int("max_rounds", max_rounds, lo=1, hi=20)
    if n0_start is not None:
        n0_start = check_real("n0_start", n0_start, lo=nmin, hi=nmax)
    tol_hz = 0.01 * (f_range_hz[1] - f_range_hz[0]) if tol_hz is None else \
        check_real("tol_hz", tol_hz, lo=0, lo_open=True)
    disk = disk or BladedDisk()
    t0 = time.perf_counter()
    say(f"building the residuals (Nh = {nh}, Nt = {nt})")
    res = _residual(disk, nh, nt, eps)
    res_exact = _residual(disk, nh, nt, None)
    reso = _resonance(res, 0, measure)
    timings = {"build_s": time.perf_counter() - t0}
    system = res.system
    over = {"A0": a0} | ({"E0": check_real("e0", e0)} if e0 is not None else {})
    settings = {"nmin": nmin, "nmax": nmax, "a0": a0, "nh": nh, "nt": nt, "eps": eps,
                "f_range_hz": list(f_range_hz), "measure": measure, "n_scan": n_scan,
                "hessian": hessian, "p": system.param_dict(system.p(**over))}

    def fail(status, message, n0s=math.nan, scan=()):
        return OptimalLoadResult(math.nan, math.nan, math.nan, math.nan, math.nan, 0, status,
                                 False, message, time.perf_counter() - t_wall, n0_start=n0s,
                                 timings=timings, settings=settings, scan=list(scan))

    # (1) start: continuation of the smoothed law at a few loads
    t0 = time.perf_counter()
    loads = [n0_start] if n0_start is not None else list(np.linspace(nmin, nmax, n_scan))
    scan, best = [], None
    for i, n0 in enumerate(loads):
        say(f"start: response at N0 = {n0:.2f} N ({i + 1}/{len(loads)}, smoothed law)")
        p = system.p(N0=n0, **over)
        br = _trace(res, p, f_range_hz)
        a = np.asarray(br.records["tip_amp_m"]) if br.n_points else np.array([np.nan])
        k = int(np.nanargmax(a)) if np.any(np.isfinite(a)) else 0
        row = {"n0": float(n0), "peak_amp_m": float(a[k]),
               "peak_freq_hz": float(br.freq_hz[k]) if br.n_points else math.nan,
               "status": br.status}
        scan.append(row)
        if br.converged and (best is None or row["peak_amp_m"] < best[0]["peak_amp_m"]):
            best = (row, br, p)
    timings["start_s"] = time.perf_counter() - t0
    if best is None:
        return fail("start_failed", "no start trace covered the frequency range: "
                    + "; ".join(f"N0={r['n0']:g}: {r['status']}" for r in scan), scan=scan)
    row, br, p = best
    cands, msg = _make_candidates(reso, br, p, 0.0, 0)
    if cands is None:
        return fail("no_peak_in_range", f"at N0 = {row['n0']:g} N: {msg}", row["n0"], scan)

    # (2)-(3) NLP, verification, exchange
    t0 = time.perf_counter()
    out = _solve_exchange(reso, res_exact, cands, row["n0"], (nmin, nmax), f_range_hz, ipopt,
                          max_rounds if verify else 1,
                          [(p, 0.0)] if verify else [], tol_hz, hessian, say)
    timings["nlp_and_verify_s"] = time.perf_counter() - t0
    sols = out["sols"]
    k = int(np.argmax([s[2] for s in sols]))
    cand_rows = [{"freq_hz": s[1], "amp_m": s[2], "at_range_end": s[3]} for s in sols]
    ver = (out["verified"] or [None])[0]
    v_amp = ver["amp"] if ver else math.nan
    v_freq = ver["freq"] if ver else math.nan
    problems = []
    if not out["ipopt_ok"]:
        problems.append(f"Ipopt did not converge: return status {out['status']} after "
                        f"{out['iters']} iterations (the N0 it stopped at is not an optimum)")
    else:
        if any(s[3] for s in sols):
            problems.append("a resonance was pushed to the end of the frequency range "
                            f"{f_range_hz[0]:g}-{f_range_hz[1]:g} Hz; widen f_range_hz")
        if ver is not None:
            if not ver["branch"].converged:
                problems.append(f"exact-law verification trace failed: {ver['branch'].status} "
                                f"({ver['branch'].message})")
            elif out.get("exchange_pending"):
                problems.append(f"the exact-law peak at {v_freq:.4f} Hz is not among the NLP "
                                f"candidates after {out['rounds']} rounds (raise max_rounds)")
            else:
                idx, end_max = _branch_candidates(ver["branch"])
                if end_max:
                    problems.append("the verified response is largest at an end of the range")
    success = not problems
    verified = (f"exact law {1e3 * v_amp:.6f} mm at {v_freq:.4f} Hz" if ver is not None
                else "not verified (verify=False)")
    message = ("; ".join(problems) if problems else
               f"N0* = {out['n0']:.2f} N, peak {1e3 * sols[k][2]:.6f} mm at {sols[k][1]:.4f} Hz "
               f"(NLP, eps = {eps:g}); {verified}; "
               f"Ipopt {out['status']} in {out['iters']} iterations, {out['rounds']} round(s)")
    return OptimalLoadResult(
        n0_opt=out["n0"], peak_amp_m=sols[k][2], peak_freq_hz=sols[k][1],
        verified_peak_amp_m=v_amp, verified_peak_freq_hz=v_freq,
        ipopt_iterations=out["iters"], ipopt_status=out["status"], success=success,
        message=message, wall_s=time.perf_counter() - t_wall, candidates=cand_rows,
        rounds=out["rounds"], n0_start=row["n0"], timings=timings, settings=settings, scan=scan)


@limit_blas
def robust_load(nmin=600.0, nmax=3000.0, a0_max=1000.0, n_a0=3, delta=50.0, e0=None, mu=None,
                nh=7, nt=256, eps=EPS, f_range_hz=F_RANGE, disk: BladedDisk | None = None,
                nominal: OptimalLoadResult | None = None, measure="time_max", ipopt=None,
                max_rounds=3, tol_hz=None, hessian="auto", progress=None) -> RobustLoadResult:
    """The N0 minimising the worst resonance peak over scenarios (min-max design).

    Scenarios: A0 in ``n_a0`` samples of [0, a0_max] x the clamp tolerance N0 - delta, N0,
    N0 + delta (``delta = 0``: none) x optional lists ``e0`` (excitation levels) and ``mu``
    (friction coefficients).  One NLP: one copy of (omega, X, V, theta) per scenario peak
    candidate, shared design N0, one epigraph variable t >= m_c for all of them.  The start is
    the nominal optimum (``nominal``, else :func:`optimal_load` at A0 = 0 is run first), where
    every scenario is traced (smoothed law) for its candidates.  The worst case is verified by
    tracing every scenario at the robust N0 with the exact law, and also at the nominal N0
    (``verified_worst_at_nominal_m``: what robustness buys).  Price of robustness:
    ``nominal_peak(N0_rob) / nominal_peak(N0*) - 1``.  ``hessian="auto"`` by default (L-BFGS,
    then the exact Hessian from its answer): at a min-max optimum two scenario peaks are active
    and equal (a kink of the worst case); with L-BFGS alone Ipopt stopped at
    "Solved_To_Acceptable_Level" 8 N short of it (Nh = 7, Nt = 256, 9 scenarios), the exact
    Hessian alone converged there (55 iterations, both peaks equal) but reported
    Infeasible_Problem_Detected from the start of a coarser model (Nh = 3, Nt = 64, 6 scenarios).
    ``progress`` as in :func:`optimal_load`.
    """
    t_wall = time.perf_counter()
    say = progress or (lambda msg: None)
    nmin, nmax, nh, nt, eps, f_range_hz = _check_common(nmin, nmax, nh, nt, eps, f_range_hz,
                                                         measure, hessian)
    a0_max, n_a0, delta = _check_scenarios(a0_max, n_a0, delta, nmin)
    e0s = [None] if e0 is None else [check_real("e0", v, lo=0, lo_open=True)
                                     for v in np.atleast_1d(e0)]
    mus = [None] if mu is None else [check_contact_param("mu", v)
                                     for v in np.atleast_1d(mu)]
    tol_hz = 0.01 * (f_range_hz[1] - f_range_hz[0]) if tol_hz is None else \
        check_real("tol_hz", tol_hz, lo=0, lo_open=True)
    disk = disk or BladedDisk()
    if nominal is None:
        say("nominal optimum (A0 = 0) first")
        nominal = optimal_load(nmin, nmax, 0.0, nh, nt, eps, f_range_hz, disk=disk, measure=measure,
                               ipopt=ipopt, progress=progress)
    settings = {"nmin": nmin, "nmax": nmax, "a0_max": a0_max, "n_a0": n_a0, "delta": delta,
                "e0": e0, "mu": mu, "nh": nh, "nt": nt, "eps": eps, "f_range_hz": list(f_range_hz),
                "measure": measure, "hessian": hessian}

    def fail(status, message):
        return RobustLoadResult(math.nan, math.nan, math.nan, {}, nominal.n0_opt,
                                nominal.verified_peak_amp_m, math.nan, math.nan, math.nan,
                                math.nan, 0, status, False, message,
                                time.perf_counter() - t_wall, settings=settings,
                                nominal=nominal.as_dict())

    if not nominal.success:
        return fail("nominal_failed", f"the nominal optimum failed: {nominal.message}")
    res = _residual(disk, nh, nt, eps)
    res_exact = _residual(disk, nh, nt, None)
    reso = _resonance(res, 0, measure)
    system = res.system
    n0_idx = _n0_index(system)
    a0s = list(np.linspace(0.0, a0_max, n_a0)) if n_a0 > 1 else [a0_max]
    deltas = [-delta, 0.0, delta] if delta > 0 else [0.0]
    scen, scen_ps = [], []
    for a0, d, e, m in product(a0s, deltas, e0s, mus):
        over = {"A0": float(a0)} | ({"E0": e} if e is not None else {}) | \
            ({"mu": m} if m is not None else {})
        p = system.p(**over)
        pd = system.param_dict(p)
        scen.append({"a0": float(a0), "delta": float(d), "e0": float(pd["E0"]),
                     "mu": float(pd["mu"])})
        scen_ps.append((p, float(d)))
    n0s = nominal.n0_opt
    # start: every scenario traced at the nominal optimum
    cands = []
    for j, (p0, d) in enumerate(scen_ps):
        say(f"start: scenario {j + 1}/{len(scen_ps)} at the nominal optimum "
            f"({scenario_text(scen[j], n0s)})")
        p = p0.copy()
        p[n0_idx] = n0s + d
        c, msg = _make_candidates(reso, _trace(res, p, f_range_hz), p, d, j)
        if c is None:
            return fail("no_peak_in_range", f"scenario {scen[j]} at N0 = {n0s + d:g} N: {msg}")
        for ci in c:
            ci.p = p0
        cands += c
    out = _solve_exchange(reso, res_exact, cands, n0s, (nmin, nmax), f_range_hz, ipopt, max_rounds,
                          scen_ps, tol_hz, hessian, say)
    sols = out["sols"]
    problems = []
    if not out["ipopt_ok"]:
        problems.append(f"Ipopt did not converge: return status {out['status']} after "
                        f"{out['iters']} iterations")
        return fail(out["status"], "; ".join(problems))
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
        say(f"exact law at the nominal N0* = {n0s:.2f} N: scenario {j + 1}/{len(scen_ps)}")
        p = p0.copy()
        p[n0_idx] = n0s + d
        br = _trace(res_exact, p, f_range_hz)
        at_nom.append(br.peak("tip_amp_m")[0] if br.n_points else math.nan)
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
    j_nom = next(j for j, s in enumerate(scen)
                 if s["a0"] == 0.0 and s["delta"] == 0.0) if any(
        s["a0"] == 0.0 and s["delta"] == 0.0 for s in scen) else None
    nom_at_rob = float(ver[j_nom]["amp"]) if j_nom is not None else math.nan
    if j_nom is None:
        nom_at_rob = float(_trace(res_exact, system.p(N0=out["n0"]),
                                  f_range_hz).peak("tip_amp_m")[0])
    price = nom_at_rob / nominal.verified_peak_amp_m - 1.0
    success = not problems
    message = ("; ".join(problems) if problems else
               f"robust N0 = {out['n0']:.2f} N: worst exact peak {1e3 * worst_rob:.6f} mm "
               f"(scenario {scenario_text(scen[jw], out['n0'])}) vs {1e3 * worst_nom:.6f} mm "
               f"at the nominal N0* = {n0s:.2f} N; price of robustness {100 * price:.3f} % "
               "(the nominal peak, A0 = 0 and no N0 error, at the robust N0 against the "
               "nominal optimum's)")
    return RobustLoadResult(
        n0_robust=out["n0"], worst_peak_amp_m=out["t"] ** 0.5,
        verified_worst_peak_amp_m=worst_rob, verified_worst_scenario=scen[jw],
        n0_nominal=n0s, nominal_peak_amp_m=nominal.verified_peak_amp_m,
        verified_worst_at_nominal_m=worst_nom, nominal_peak_at_robust_m=nom_at_rob,
        price_of_robustness=price, robust_gain=1.0 - worst_rob / worst_nom,
        ipopt_iterations=out["iters"], ipopt_status=out["status"], success=success,
        message=message, wall_s=time.perf_counter() - t_wall, scenarios=rows,
        rounds=out["rounds"], settings=settings, nominal=nominal.as_dict())


@limit_blas
def peak_sensitivity(res: HBMResidual, n0, p=None, f_range_hz=F_RANGE, x0=None, omega0=None,
                     dof=None, measure="time_max") -> PeakSensitivity:
    """Resonance peak at N0 = ``n0`` and its derivatives w.r.t. N0 (and every other parameter)
    by implicit differentiation of the resonance conditions.

    With ``z = (X, V, omega[, theta])`` the peak is the root of ``F(z; p) = [R, J_X V + J_omega,
    g, s] = 0`` (module docstring); then ``dz/dp = -F_z^{-1} F_p`` and
    ``d(amp)/dp = (m_z dz/dp + m_p) / (2 amp)`` with the CasADi Jacobians ``F_z, F_p, m_z``.
    The start is (x0, omega0) if given, else the largest peak of a traced response of ``res``.
    Use a smoothed residual (``eps > 0``): with the exact law the peak is piecewise (sawtooth) and
    its derivative is that of the current stick/slip pattern.  ``p`` defaults to the system's
    parameters with N0 = n0.
    """
    if not isinstance(res, HBMResidual):
        raise ValueError("res must be a casadi_hbm.HBMResidual")
    n0 = check_contact_param("n0", n0)
    if measure not in MEASURES:
        raise ValueError(f"measure = {measure!r} is not allowed; allowed {MEASURES}")
    system = res.system
    if "N0" not in system.param_names:
        raise ValueError("the system has no parameter named 'N0'")
    if dof is None:
        if "tip" not in system.dof_groups:
            raise ValueError("dof is required: the system has no 'tip' DOF group")
        dof = int(system.dof_groups["tip"][0])
    dof = check_int("dof", dof, lo=0, hi=system.ndof - 1)
    p = system.p(N0=n0) if p is None else np.array(p, dtype=float)
    p[_n0_index(system)] = n0
    reso = _resonance(res, dof, measure)
    if x0 is None or omega0 is None:
        br = _trace(res, p, f_range_hz)
        if "tip_amp_m" not in br.records:
            raise ValueError("x0 and omega0 are required: the system has no 'tip' DOF group")
        if not br.n_points:
            raise RuntimeError(f"the response at N0 = {n0:g} N could not be traced: {br.message}")
        _, _, x0, omega0 = br.peak("tip_amp_m")            # refined: on the curve, at the max
    scales = reso.scales(np.asarray(x0, float), float(omega0), p)
    z, ok, its, nf = reso.newton(reso.start(np.asarray(x0, float), float(omega0), p), p, scales)
    if not ok:
        raise RuntimeError(f"Newton on the resonance conditions failed at N0 = {n0:g} N "
                           f"(||F|| = {nf:.3g} after {its} iterations)")
    F, Fz, Fp, m, mz, mp = reso.system(z, p, scales)
    Fz = sp.csc_matrix(Fz.sparse())
    Fp = np.asarray(Fp)
    dz = np.column_stack([lin_solve(Fz, -Fp[:, j]) for j in range(Fp.shape[1])])
    amp = math.sqrt(float(m))
    d_amp = (np.asarray(mz) @ dz + np.asarray(mp)).ravel() / (2 * amp)
    d_freq = dz[2 * reso.nx] / (2 * np.pi)
    names = system.param_names
    i0 = _n0_index(system)
    X, _, w, _ = reso.unpack(z)
    return PeakSensitivity(n0=n0, peak_amp_m=amp, peak_freq_hz=w / (2 * np.pi),
                           d_amp_d_n0=float(d_amp[i0]), d_freq_d_n0=float(d_freq[i0]),
                           d_amp_dp=dict(zip(names, map(float, d_amp))),
                           d_freq_dp=dict(zip(names, map(float, d_freq))),
                           newton_iterations=its, residual_norm=nf, X=X, omega=w)


def _plain(d):
    """JSON-ready copy: numpy scalars/arrays to floats/lists."""
    if isinstance(d, dict):
        return {str(k): _plain(v) for k, v in d.items()}
    if isinstance(d, (list, tuple)):
        return [_plain(v) for v in d]
    if isinstance(d, np.ndarray):
        return d.tolist()
    if isinstance(d, (np.floating, np.integer, np.bool_)):
        return d.item()
    return d
