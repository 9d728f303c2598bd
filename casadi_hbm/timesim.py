"""Independent time-domain verification of HBM solutions: fixed-step implicit integration of

    M x'' + C x' + K x + sum_c b_c f_c + sum_s b_s k3_s (b_s . x)^3 = fe(t)          (Eq. 1)

with the contacts carried as internal states -- the Jenkins contacts (Eq. 17) by an exact
contact QP per step, any other registered law by Newton on its own step -- marched to steady
state.

Scheme
------
Newmark's average-acceleration rule (trapezoidal, gamma = 1/2, beta = 1/4) with a fixed step
``h = T / steps_per_period``: second order and A-stable, so the step is set by accuracy alone
(the stiff root-disk modes at 8.5-15 kHz, harmonics 15-27 of ~550 Hz, get 38-68 steps per
cycle at 1024 steps per period), and free of numerical damping, so their physical response is
not damped away.  (Nor is it L-stable: a transient of a mode far beyond resolution is not
damped by the scheme, which is one reason to start from a consistent seed.)  Equilibrium is
enforced at the end of every step:

    Keff x_{n+1} + B^T f_{n+1} (+ cubic) = fe(t_{n+1}) + M (c0 x_n + c1 v_n + a_n) + C (c2 x_n + v_n)
    Keff = K + c2 C + c0 M,   c0 = 4/h^2, c1 = 4/h, c2 = 2/h,

with Keff factorised once (scipy ``splu``; up to DENSE_DOFS DOFs the products
``Keff^-1 [M, C]`` are formed once from that factorisation, so a step costs one
matrix-vector product).  The state is carried as ``p = c0 x + c1 v + a`` and
``q = c2 x + v``: the right-hand side is ``M p + C q + fe`` and the update
``p <- 4 c0 x_{n+1} - p - c1 q``, ``q <- 2 c2 x_{n+1} - q`` is the Newmark update rewritten.

Friction (exact per step, no iteration tolerance)
-------------------------------------------------
Per contact the Jenkins law at the step end is the same discrete map as the AFT of
laws.py (its slip limit and normal load are the same functions): ``f_{n+1} = clip(f_n + kx (r_{n+1} - r_n), -a, a)``, ``a = max(mu N(t_{n+1}), 0)``,
``N(t) = n0 + a0 cos(w t + phase)``; ``a = 0`` (separation) gives ``f = 0`` and the slider
re-sticks from where it is.  The contacts couple through the structure:
``x_{n+1} = x_lin - W f`` with ``W = Keff^-1 B^T`` and ``r_{n+1} = r_lin - G f``,
``G = B Keff^-1 B^T``.  Substituting, the law becomes ``f = clip(t - Kx G f)`` with the
trial ``t = f_n + Kx (r_lin - r_n)`` (Kx = diag(kx)), which is exactly the optimality condition
of the strictly convex box-constrained QP

    min_f 1/2 f^T (Kx^-1 + G) f - (Kx^-1 f_n + r_lin - r_n)^T f,   -a <= f <= a

(the contact compliance plus the structural compliance).  Its unique solution is found by an
active-set method (stick = free, slip = at a bound): starting from the previous step's
stick/slip pattern, the pattern's linear system is solved (factors cached per pattern, the
patterns repeat every period) and the KKT conditions are checked; a violated condition updates
the pattern.  It terminates with the exact solution of the piecewise-linear step (to roundoff);
if the pattern update ever cycles, scipy's bounded-variable least squares (BVLS, a finite
active-set method) solves the same QP.  So the return mapping is *solved*, not iterated to a
tolerance.  Cubic springs (smooth) are the one exception: they are handled by Newton
iterations on the cubic coordinates (to 1e-13 relative), each Newton iterate solving the
contact QP exactly with the linearised cubic stiffness condensed in.

Any other contact law (exact per step, Newton on the law's own step)
---------------------------------------------------------------------
Every registered law (:mod:`casadi_hbm.laws`) is integrated through its own CasADi step, the
same discrete map as the HBM's AFT: per contact, with its state ``z`` (``nstate`` values, the
first ``ncoord`` the forces on its coordinates), its displacements ``r`` (its rows of
``system.contact_matrix()``) and its load ``w`` (``laws.sample_loads`` at the step-end phase),

    z_{n+1} = law.step(z_n, r_{n+1}, r_{n+1} - r_n, w(theta_{n+1}), q),   f_{n+1} = z_{n+1}[:d]

(a law with ``nstate > ncoord`` carries its internal states from step to step).  The
contacts couple through the structure as above, so the step is the equation
``r = r_lin - G f(r)`` on all nonlinear coordinates (the contacts' coordinates, then the cubic
springs', whose force ``k3 s^3`` joins the same iteration).  It is solved by semi-smooth
Newton with the exact derivative of the step, ``df/dr = d step/dr + d step/d(dr)`` (CasADi's
jacobian; block diagonal over the contacts): ``(I + G df/dr) delta = -(r - r_lin + G f(r))``.
A step is accepted only when ``max |r - r_lin + G f(r)| <= NEWTON_RTOL scale`` (a few hundred
roundoffs of the largest term): a piecewise-linear law (Jenkins, a gap spring, sliders) is
solved on its final piece exactly, so the answer is the exact solution to roundoff, like the
QP's (tested: the Jenkins law under another name gives the QP path's answer within 100x the
effect of one ulp of the seed).  First attempt: the predictor ``r_lin - G f_n`` (forces held)
and ``FUSED_ITER`` plain Newton steps in one CasADi call (the laws' steps inlined and the
Newton matrix solved symbolically, up to ``FUSED_MAX`` coordinates).  If its residual fails
the test, the safeguarded iteration runs in numpy: Newton with a backtracking (Armijo) line
search on ``|r - r_lin + G f(r)|^2``, up to ``NEWTON_MAX_ITER`` iterations from each of three
starts (forces held, displacements held, free motion ``r_lin``).  If none passes, the run
stops with a RuntimeError naming the laws and the residual reached (a discontinuous or
non-monotone step, or too large a time step), never a silent wrong answer.  (The test is on
the residual: for a step monotone in r, as every passive law's is -- a force that grows with
the displacement at the step end -- the root is unique; for a non-monotone one Newton returns
a root.)
``TimeOptions.contact_solver`` chooses the path: "auto" (the QP if every contact is a
Jenkins contact, else Newton), "qp" or "newton" (also for Jenkins contacts).  The Newton path
keeps every contact (also one with kx = 0) and costs ~25 us per step for one contact (~30x
the scalar QP path).  A seed from HBM coefficients carries each law's state: the law marched
over the seed's period (:func:`hbm_state`).

Steady state
------------
After every period the amplitude measure ``max over amp_dofs and over the period of |x|`` is
computed (the sampled maximum refined by a parabola through the largest sample and its two
neighbours).  The run stops when its relative change between consecutive periods stays below
``tol`` for ``n_consecutive`` periods (status ``steady``) or at ``max_periods`` (status
``max_periods``).  The last period is returned sampled at ``theta_k = 2 pi k / Ns``
(k = 0..Ns-1, the AFT's phase grid).  A seed (HBM coefficients, DOF-major, or the final
:class:`TimeState` of another run) shortens the transient; the default is rest.

Free decay
----------
:func:`free_decay` runs the same steps on the unforced system (the forcing at harmonics >= 1
removed, the static loads kept) from an HBM state at phase 0 -- a nonlinear mode's point, for
instance -- for a given number of periods, and keeps every sample.  :func:`decay_analysis`
reads the frequency and the damping ratio of each cycle off the parabola-refined extrema
(exact for a linear viscously damped oscillator), and :func:`compare_backbone` sets them beside
a backbone's omega(a) and zeta(a) (:mod:`casadi_hbm.nma`).  They agree in frequency (1e-5 ..
1e-4 measured); the decay's zeta exceeds the EPMC's by the friction element's share of the
stiffness, exactly (k + k_eq) / k = omega^2 / omega_free^2 for the 1-DOF Jenkins oscillator
(the EPMC's energy balance counts m omega^2 a^2 / 2 as the energy that decays, the element
stores only (mu N)^2 / 2 kt at a turning point); on the Table 1 disk (ND1, Nh = 11) within
1 % (the inclined 2D joint 2 %) except near the onset of slip (+7 %).
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field, replace
from functools import lru_cache

import casadi as ca
import numpy as np
import scipy.linalg as sla
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from scipy.optimize import lsq_linear

from ._threads import limit_blas
from ._validate import check_array, check_int, check_real
from .codegen import BufferedCall
from .friction import jenkins_time
from .harmonics import HarmonicLayout, basis, harmonic_set, transfer
from .laws import (Jenkins, cubic_force, cubic_stiffness, get_law, normal_load, reference_march,
                   sample_loads, slip_limit)
from .system import MechanicalSystem

DENSE_DOFS = 2000
"""Systems of up to this many DOFs use the dense inverse of Keff (formed once from its LU)."""

STATUSES = ("steady", "max_periods", "not_finite")

CONTACT_SOLVERS = ("auto", "qp", "newton")
"""The values of :attr:`TimeOptions.contact_solver`."""

NEWTON_RTOL = 1e-13
"""The Newton path's acceptance test: ``max |r - r_lin + G f(r)| <= NEWTON_RTOL * scale``
(``scale`` the largest of ``|r_lin|``, ``|r|`` and ``|G f|``: a few hundred roundoffs)."""

NEWTON_MAX_ITER = 60
"""Safeguarded Newton iterations per start of one step (module docstring); then the next
start."""

FUSED_ITER = 3
"""Plain Newton steps of the fused first attempt of every step (one CasADi call)."""

FUSED_MAX = 12
"""Nonlinear coordinates up to which the fused attempt is built (its SX graph holds the
symbolic solve of the n x n Newton matrix, ~n^3); above, every step takes the numpy iteration.
12: the measured break-even (a chain of Jenkins contacts on the Newton path, 2-core machine:
~26 against ~120 us per step at 4 contacts, ~95 against ~100 at 12)."""


@dataclass(frozen=True)
class TimeOptions:
    """Options of :func:`integrate`."""

    steps_per_period: int = 1024
    """Fixed time steps per excitation period (h = T / steps_per_period)."""
    tol: float = 1e-7
    """Steady-state test: relative change of the per-period amplitude between periods."""
    n_consecutive: int = 3
    """Periods in a row that must pass the test (guards against a beat passing through zero)."""
    min_periods: int = 3
    """Periods always integrated."""
    max_periods: int = 3000
    """Most periods; reaching it ends the run with status max_periods."""
    contact_solver: str = "auto"
    """How each step's contact equations are solved: ``"qp"`` the exact box-constrained QP of
    the Jenkins law (Jenkins contacts only), ``"newton"`` the exact semi-smooth Newton on the
    laws' own CasADi steps (any registered law), ``"auto"`` the QP if every contact is a
    Jenkins contact, else Newton (module docstring)."""

    def __post_init__(self):
        check_int("steps_per_period", self.steps_per_period, lo=8, hi=1 << 16)
        check_real("tol", self.tol, lo=0, lo_open=True, hi=1e-1)
        check_int("n_consecutive", self.n_consecutive, lo=1, hi=1000)
        check_int("min_periods", self.min_periods, lo=1)
        check_int("max_periods", self.max_periods, lo=self.min_periods,
                  hint="max_periods must be >= min_periods")
        if self.contact_solver not in CONTACT_SOLVERS:
            raise ValueError(f"contact_solver = {self.contact_solver!r} is not allowed; allowed "
                             f"{list(CONTACT_SOLVERS)}")


@dataclass
class TimeState:
    """State at a period boundary (phase 0): displacements, velocities and contact states."""

    x: np.ndarray
    v: np.ndarray
    f: np.ndarray
    """The contacts' law states stacked in contact order (``nstate`` per contact; the forces
    for the laws without internal states, such as the Jenkins law: one per contact)."""


@dataclass
class TimeResult:
    """The last period of a time integration (samples at theta_k = 2 pi k / Ns)."""

    omega: float
    steps_per_period: int
    status: str
    """``steady`` (the amplitude test passed), ``max_periods`` or ``not_finite``."""
    message: str
    periods: int
    """Periods integrated."""
    amplitude: float
    """max over amp_dofs and over the last period of |x(t)| (parabola-refined sample maximum)."""
    amp_dofs: np.ndarray
    amp_history: np.ndarray
    """Amplitude measure of every integrated period."""
    theta: np.ndarray
    """(Ns,) phases of the samples; t = theta / omega after the start of the last period."""
    x: np.ndarray
    """(Ns, ndof) displacements over the last period."""
    v: np.ndarray
    """(Ns, ndof) velocities."""
    r: np.ndarray
    """(Ns, ncoords) contact relative displacements B x, one column per contact coordinate
    (the rows of ``system.contact_matrix()``: one per contact for 1D laws)."""
    f: np.ndarray
    """(Ns, ncoords) contact forces on those coordinates (opposing r; enter the equations as
    -B^T f)."""
    fe: np.ndarray
    """(Ns, ndof) excitation."""
    final_state: TimeState
    wall_s: float
    stats: dict = field(default_factory=dict)
    """Counters: ``solver`` ("qp" or "newton"); qp_pattern_updates, qp_fallbacks,
    qp_patterns, newton_iterations (the QP path: of the cubic springs; the Newton path: of the
    steps' equations), and on the Newton path newton_evaluations (law evaluations),
    line_search_cuts (step halvings) and newton_restarts (steps solved from a second start)."""
    z: np.ndarray | None = None
    """(Ns, nstates) the contacts' law states stacked in contact order (the forces for laws
    without internal states)."""
    coords: tuple = ()
    """Per contact, the indices of its columns of ``r`` and ``f`` (empty: one column each)."""
    contact_status: np.ndarray | None = None
    """(Ns, ncontacts) each contact's status per sample, 0 stick, 1 slip, 2 open, from its
    law's :meth:`~casadi_hbm.ContactLaw.status` on the recorded samples (the state before
    sample 0 is the last sample's: exact at the periodic steady state); -1 for a law that
    reports none."""

    def status_fractions(self, contact: int = 0) -> np.ndarray:
        """``[stick, slip, open]``: the fraction of the last period one contact spends in each
        status (the samples of :attr:`contact_status`; the HBM's ``records.contact_status``)."""
        code = self.contact_status[:, contact]
        if np.any(code < 0):
            raise ValueError(f"contact {contact}'s law reports no contact status")
        return np.bincount(code, minlength=3)[:3] / code.size

    @property
    def converged(self) -> bool:
        return self.status == "steady"

    @property
    def t(self) -> np.ndarray:
        return self.theta / self.omega

    @property
    def last_change(self) -> float:
        """Relative amplitude change between the last two periods."""
        h = self.amp_history
        return float(abs(h[-1] - h[-2]) / max(abs(h[-1]), 1e-300)) if h.size > 1 else np.inf

    @property
    def transient_estimate(self) -> float:
        """Estimated remaining relative distance of the amplitude to its limit, from the
        geometric decay of the amplitude changes over the last two windows of w periods
        (w = min(50, periods // 3)): ``|D1| rho / (1 - rho)``, ``rho = |D1 / D0|``."""
        h = self.amp_history
        w = min(50, h.size // 3)
        if w < 1:
            return np.inf
        d1, d0 = h[-1] - h[-1 - w], h[-1 - w] - h[-1 - 2 * w]
        if d1 == 0:
            return 0.0
        rho = min(abs(d1 / d0), 0.999) if d0 != 0 else 0.999
        return float(abs(d1) * rho / (1 - rho) / max(abs(h[-1]), 1e-300))

    def coefficients(self, nh, dofs=None) -> np.ndarray:
        """Fourier coefficients (rows per DOF, layout [X0, X1c, X1s, ...]) of the last period;
        ``nh`` is Nh (harmonics 0..Nh) or a harmonic set (the layout of that set)."""
        lay = HarmonicLayout(nt=self.steps_per_period, harmonics=harmonic_set(nh))
        x = self.x if dofs is None else self.x[:, np.atleast_1d(dofs)]
        return (lay.dft @ x).T

    def _columns(self, contact: int):
        if not self.coords:
            return [contact]
        return list(self.coords[contact])

    def loop(self, contact: int = 0) -> np.ndarray:
        """Hysteresis loop of one contact over the last period: (Ns, 2) [r(t), f(t)] for a
        one-coordinate contact, (Ns, 2d) [r_1..r_d, f_1..f_d] for d coordinates."""
        c = self._columns(contact)
        return np.column_stack([self.r[:, c], self.f[:, c]])

    def dissipated(self, contact: int = 0) -> float:
        """Energy dissipated per period by one contact, the closed-loop integral of f . dr
        (trapezoidal on the samples, consistent with the scheme; summed over its
        coordinates)."""
        c = self._columns(contact)
        r, f = (self.r[:, c[0]], self.f[:, c[0]]) if len(c) == 1 else (self.r[:, c], self.f[:, c])
        dr = np.roll(r, -1, axis=0) - r
        return float(np.sum(0.5 * (f + np.roll(f, -1, axis=0)) * dr))


# -- the Jenkins law under prescribed motion -----------------------------------------------------
def jenkins_march(r_t, kx, mu, N_t, periods: int = 2, f0=None):
    """Steady Jenkins force samples for prescribed relative-displacement samples ``r_t``
    ((Ns,) or (Ns, nc)) over one period and normal loads ``N_t`` (broadcastable): the law
    ``f = clip(f_prev + kx dr, +-max(mu N, 0))`` marched ``periods`` times around the loop
    from ``f0`` (default: the slider at the mean displacement).  Returns the last period
    (:func:`casadi_hbm.friction.jenkins_time`, the law's one definition)."""
    return jenkins_time(r_t, kx, mu, N_t, periods=periods, f0=f0)


# -- exact box-constrained QP of one step -------------------------------------------------------
class _Pattern:
    """Precomputed solve of one stick/slip pattern.  ``y = Z @ [c; a]`` gives the forces
    ``f = y[:n]`` and the signed bound multipliers ``y[n:]`` (> 0: the bound must be released;
    0 on the free rows).  ``Zall`` stacks, below the forces, the KKT test rows in displacement
    units: ``(f - a)/kx``, ``(-f - a)/kx`` and the multipliers; the pattern is the solution iff
    ``max(Zall[n:] @ [c; a]) <= tol``."""

    __slots__ = ("Z", "Zall")

    def __init__(self, H, inv_kx, state):
        n = H.shape[0]
        fr = np.flatnonzero(state == 0)
        ac = np.flatnonzero(state != 0)
        s_a = state[ac].astype(float)
        Z = np.zeros((2 * n, 2 * n))
        if fr.size:
            Hinv = np.linalg.inv(H[np.ix_(fr, fr)])
            R2 = Hinv @ H[np.ix_(fr, ac)]
            S1 = H[np.ix_(ac, fr)] @ Hinv
            S2 = H[np.ix_(ac, ac)] - H[np.ix_(ac, fr)] @ R2
            Z[np.ix_(fr, fr)] = Hinv                                  # f_free from c_free
            Z[np.ix_(fr, n + ac)] = -R2 * s_a[None, :]                # ... and the slip forces
            Z[np.ix_(n + ac, fr)] = s_a[:, None] * S1
        else:
            S2 = H[np.ix_(ac, ac)]
        Z[ac, n + ac] = s_a                                           # f = +-a on the bounds
        Z[n + ac, ac] = -s_a
        Z[np.ix_(n + ac, n + ac)] = s_a[:, None] * S2 * s_a[None, :]
        self.Z = Z
        Ia = np.hstack([np.zeros((n, n)), np.eye(n)])                 # picks a from [c; a]
        Zf = Z[:n]
        self.Zall = np.vstack([Zf, inv_kx[:, None] * (Zf - Ia), inv_kx[:, None] * (-Zf - Ia),
                               Z[n:]])


class _StepQP:
    """min 1/2 f^T H f - c^T f subject to -a <= f <= a, solved exactly (module docstring).

    ``state``: +1 at the upper bound (slip +), -1 at the lower bound (slip -), 0 free (stick).
    Each pattern's solve is cached (the patterns repeat every period)."""

    def __init__(self, H, inv_kx, cache=True, max_cache=20000):
        self.H = np.asarray(H, dtype=float)
        self.inv_kx = np.asarray(inv_kx, dtype=float)
        self.n = self.H.shape[0]
        self.cache = {}
        self.use_cache = cache
        self.max_cache = max_cache
        self.pattern_updates = 0
        self.fallbacks = 0
        self.max_iter = 4 * self.n + 20

    def _pattern(self, state):
        key = state.tobytes()
        pat = self.cache.get(key)
        if pat is None:
            pat = _Pattern(self.H, self.inv_kx, state)
            if self.use_cache and len(self.cache) < self.max_cache:
                self.cache[key] = pat
        return pat

    def solve(self, c, a, state, any_fixed=None, gtol=None):
        """Solution f for the linear term c and bounds +-a (a >= 0); updates ``state``.
        ``gtol`` (displacement units) is the roundoff allowance of the KKT tests."""
        n = self.n
        if n == 1:
            return np.clip(c / self.H[0, 0], -a, a)
        ca = np.concatenate((c, a))
        if gtol is None:
            gtol = 1e-12 * float(np.abs(c).max() + (a * self.inv_kx).max()) + 1e-300
        fixed = a <= 0.0
        if any_fixed is None:
            any_fixed = bool(fixed.any())
        if any_fixed:
            state[fixed] = 1                              # separation: f = 0 (a bound)
        seen = set()
        for it in range(self.max_iter):
            pat = self._pattern(state)
            y = pat.Zall @ ca
            over_hi = y[n:2 * n] > gtol                   # stick force above +a
            over_lo = y[2 * n:3 * n] > gtol               # ... below -a
            release = y[3 * n:] > gtol                    # slip multiplier of the wrong sign
            if any_fixed:
                release &= ~fixed
            if not (over_hi.any() or over_lo.any() or release.any()):
                return y[:n]
            self.pattern_updates += 1
            seen.add(state.tobytes())
            state[over_hi] = 1
            state[over_lo] = -1
            state[release] = 0
            if state.tobytes() in seen:
                break
        return self._fallback(c, a, state)

    def _fallback(self, c, a, state):
        """BVLS on 1/2 ||L^T f - L^-1 c||^2 (H = L L^T), the same QP."""
        self.fallbacks += 1
        f = np.zeros(self.n)
        var = a > 0
        if var.any():
            H = self.H[np.ix_(var, var)]
            L = np.linalg.cholesky(H)
            b = sla.solve_triangular(L, c[var], lower=True)
            sol = lsq_linear(L.T, b, bounds=(-a[var], a[var]), method="bvls", tol=1e-15)
            f[var] = sol.x
        on = np.isclose(np.abs(f), a, rtol=1e-12, atol=1e-300) & (a > 0)
        state[:] = 0
        state[on] = np.sign(f[on]).astype(state.dtype)
        state[~var] = 1
        return f


# -- the integrator -----------------------------------------------------------------------------
def _param(system, ref, d):
    return d[ref] if isinstance(ref, str) else float(ref)


def _dof_set(system, dofs):
    if dofs is None:
        if "tip" in system.dof_groups:
            return np.asarray(system.dof_groups["tip"], dtype=int)
        return np.arange(system.ndof)
    if isinstance(dofs, str):
        if dofs not in system.dof_groups:
            raise ValueError(f"DOF group {dofs!r} is not in this system; allowed "
                             f"{sorted(system.dof_groups)}")
        return np.asarray(system.dof_groups[dofs], dtype=int)
    out = np.atleast_1d(np.asarray(dofs, dtype=int))
    if out.size == 0 or out.min() < 0 or out.max() >= system.ndof:
        raise ValueError(f"DOF indices must lie in [0, {system.ndof - 1}]")
    return out


def peak_measure(x: np.ndarray) -> float:
    """max over columns and rows of |x| for periodic samples (rows = time), the largest sample
    refined by the vertex of the parabola through it and its two periodic neighbours."""
    y = np.abs(np.asarray(x, dtype=float))
    if y.ndim == 1:
        y = y[:, None]
    k = np.argmax(y, axis=0)
    j = np.arange(y.shape[1])
    y0 = y[k, j]
    ym, yp = y[(k - 1) % y.shape[0], j], y[(k + 1) % y.shape[0], j]
    den = ym - 2 * y0 + yp
    ok = den < 0
    corr = np.zeros_like(y0)
    corr[ok] = -(yp[ok] - ym[ok]) ** 2 / (8 * den[ok])
    return float(np.max(y0 + corr))


class _Model:
    """Numeric matrices of one system at one parameter vector and step size.

    The Newmark state is carried as ``p = c0 x + c1 v + a`` and ``q = c2 x + v``, for which the
    step reads ``x_lin = Keff^-1 (M p + C q + fe(t_{n+1}))`` and, with the new x,
    ``p' = 4 c0 x - p - c1 q``, ``q' = 2 c2 x - q`` (an exact rewrite of the average-acceleration
    update that needs one matrix-vector product per step)."""

    def __init__(self, system: MechanicalSystem, p, omega, ns, general=False):
        d = system.param_dict(p)
        self.omega, self.ns = omega, ns
        self.h = h = 2 * np.pi / omega / ns
        self.c0, self.c1, self.c2 = 4 / h ** 2, 4 / h, 2 / h
        M, C, K = system.M, system.C, system.K
        self.M, self.C, self.K = M, C, K
        n = self.n = system.ndof
        self.lu = spla.splu(sp.csc_matrix(K + self.c2 * C + self.c0 * M))
        self.Mlu = spla.splu(sp.csc_matrix(M))
        self.dense = n <= DENSE_DOFS
        # forcing fe(t) = Fq @ g(t), g = [cos(h w t) | sin(h w t)] per forcing
        cols, hs, kinds = [], [], []
        for fo in system.forcing:
            s = _param(system, fo.scale, d)
            cols.append(s * np.asarray(fo.cos_amp, float))
            hs.append(fo.harmonic)
            kinds.append(0)
            if fo.sin_amp is not None and fo.harmonic > 0:
                cols.append(s * np.asarray(fo.sin_amp, float))
                hs.append(fo.harmonic)
                kinds.append(1)
        self.Fq = np.column_stack(cols) if cols else np.zeros((n, 0))
        self.fh, self.fkind = np.array(hs, dtype=float), np.array(kinds, dtype=int)
        self.Qf = self.solve(self.Fq)
        self.Ball = system.contact_matrix()
        if general:
            # the Newton path: every contact coordinate (a row of the contact matrix) kept
            self.n_all = self.Ball.shape[0]
            self.keep = np.arange(self.n_all)
        else:
            # Jenkins contacts; a contact with kx = 0 carries no force from rest and is dropped
            self.n_all = len(system.contacts)
            cv = system.contact_values(p) if self.n_all else np.zeros((0, 5))
            self.keep = np.flatnonzero(cv[:, 0] > 0)
            self.kx, self.mu, self.n0, self.a0, self.phase = (cv[self.keep, i]
                                                              for i in range(5))
        self.B = self.Ball[self.keep]
        self.nc = nc = self.keep.size
        # cubic springs
        self.ncub = len(system.cubic_springs)
        if self.ncub:
            self.Bc = sp.csr_matrix(np.vstack([c.b for c in system.cubic_springs]))
            self.k3 = np.array([_param(system, c.k3, d) for c in system.cubic_springs])
        else:
            self.Bc, self.k3 = sp.csr_matrix((0, n)), np.zeros(0)
        Bnl = sp.vstack([self.B, self.Bc]).tocsr()
        # W = Keff^-1 [B; Bc]^T, G = [B; Bc] W (structural compliance at the nonlinear DOFs)
        self.W = self.solve(Bnl.T.toarray())
        G = np.asarray(Bnl @ self.W)
        self.G = 0.5 * (G + G.T)
        if general:
            self.Bnl = Bnl
            if self.dense:
                KMC = self.solve(np.hstack([M.toarray(), C.toarray()]))
                self.Zx = np.vstack([KMC, Bnl @ KMC])         # -> [x_lin; r_lin; s_lin]
            return
        self.H = self.G[:nc, :nc] + np.diag(1.0 / self.kx)      # QP matrix of the contacts
        if self.dense:
            KMC = self.solve(np.hstack([M.toarray(), C.toarray()]))   # Keff^-1 [M, C]
            self.Zx = np.vstack([KMC, self.B @ KMC])                  # -> [x_lin; r_lin]

    def solve(self, rhs):
        rhs = np.asarray(rhs, dtype=float)
        return self.lu.solve(rhs) if rhs.size else rhs

    def g(self, theta):
        """Forcing basis values at the phases theta: (len(theta), nq)."""
        th = np.atleast_1d(theta)[:, None] * self.fh[None, :]
        return np.where(self.fkind[None, :] == 0, np.cos(th), np.sin(th))

    def slip_limit(self, theta):
        """(len(theta), nc) max(mu N, 0) at the phases theta."""
        th = np.atleast_1d(theta)[:, None]
        return slip_limit(self.mu[None, :], normal_load(self.n0[None, :], self.a0[None, :],
                                                        self.phase[None, :], th))

    def cubic_force(self, x):
        if not self.ncub:
            return np.zeros(self.n)
        return self.Bc.T @ cubic_force(self.k3, self.Bc @ x)

    def acceleration(self, x, v, f, theta):
        """a from the equation of motion at the phase theta."""
        fe = self.Fq @ self.g(theta)[0]
        rhs = fe - self.C @ v - self.K @ x - self.B.T @ f - self.cubic_force(x)
        return self.Mlu.solve(rhs)


def hbm_state(system: MechanicalSystem, X, omega, p, ns: int = 1024,
              harmonics=None) -> TimeState:
    """Phase-0 state from HBM coefficients X (DOF-major, 2Nh+1 per DOF, or the coefficients
    of the harmonic set ``harmonics``): x(0), x'(0) from the Fourier series and the contacts'
    states at theta = 0 from their steady loops of r(theta) sampled at ``ns`` points: the
    Jenkins loop (:func:`jenkins_march`) if every contact is a Jenkins contact, else each
    contact's own law marched over the period (:func:`casadi_hbm.laws.reference_march`, its
    whole state for a law with internal states)."""
    X = np.asarray(X, dtype=float).ravel()
    n = system.ndof
    if harmonics is not None:
        hs = harmonic_set(harmonics)
        lay = HarmonicLayout(nt=2 * hs[-1] + 1, harmonics=hs)
        if X.size != n * lay.ncoef:
            raise ValueError(f"X must hold {lay.ncoef} coefficients (harmonics {lay.label}) "
                             f"for each of the {n} DOFs, got {X.size} values")
    elif X.size % n or (X.size // n) % 2 == 0:
        raise ValueError(f"X must hold 2Nh+1 coefficients for each of the {n} DOFs, "
                         f"got {X.size} values")
    else:
        nh = (X.size // n - 1) // 2
        lay = HarmonicLayout(nh, 2 * nh + 1)
    nh = lay.harmonics
    Xr = X.reshape(n, lay.ncoef)
    E0 = basis(nh, 0.0)[0]
    D = lay.deriv
    x0 = Xr @ E0
    v0 = omega * (Xr @ D.T) @ E0
    nc = len(system.contacts)
    f0 = np.zeros(nc)
    if nc and not _jenkins_only(system):
        f0 = _seed_states(system, Xr, nh, p, ns)
    elif nc:
        cv = system.contact_values(p)
        th = 2 * np.pi * np.arange(ns) / ns
        r_t = basis(nh, th) @ (system.contact_matrix() @ Xr).T           # (ns, nc)
        N_t = normal_load(cv[:, 2][None, :], cv[:, 3][None, :], cv[:, 4][None, :], th[:, None])
        f0 = jenkins_march(r_t, cv[:, 0], cv[:, 1], N_t)[0]
    return TimeState(x=x0, v=v0, f=f0)


def _steady(hist, period, opt, count):
    """After a period's amplitude measure was appended to ``hist``: (the count of consecutive
    periods within ``opt.tol``, the "steady" message or None) -- the stopping rule of the
    module docstring, shared by both contact solvers."""
    A = hist[-1]
    if len(hist) >= 2 and abs(hist[-1] - hist[-2]) <= opt.tol * max(abs(A), 1e-300):
        count += 1
    else:
        count = 0
    if period >= opt.min_periods and count >= opt.n_consecutive:
        return count, (f"steady after {period} periods (relative amplitude change "
                       f"{abs(hist[-1] - hist[-2]) / max(abs(A), 1e-300):.2e} <= {opt.tol:g} "
                       f"for {opt.n_consecutive} periods)")
    return count, None


@limit_blas
def integrate(system: MechanicalSystem, p, omega, seed=None, options: TimeOptions | None = None,
              amp_dofs=None) -> TimeResult:
    """Integrate ``system`` at parameters ``p`` under its excitation at ``omega`` (rad/s) until
    the periodic steady state (module docstring).

    ``seed``: None (rest), HBM coefficients X (DOF-major, any Nh; :func:`hbm_state`; for
    another harmonic set, its ``hbm_state(..., harmonics=)``) or a :class:`TimeState` at phase 0 (e.g. ``final_state`` of a coarser run).  ``amp_dofs``: a DOF
    group name or DOF indices for the amplitude measure (default the "tip" group if the system
    has one, else all DOFs).  A contact with kx = 0 carries no force (it cannot load from
    rest) and is left out (on the QP path).  Every registered contact law is accepted: the
    Jenkins contacts' steps are solved as an exact QP, any other law's by Newton on its own
    step (``options.contact_solver``, module docstring).  Returns a :class:`TimeResult`."""
    t_wall = time.perf_counter()
    p, omega, opt, newton = _checked(system, p, omega, options)
    amp_dofs = _dof_set(system, amp_dofs)
    if newton:
        return _integrate_newton(system, p, omega, seed, opt, amp_dofs, t_wall)
    return _integrate_qp(system, p, omega, seed, opt, amp_dofs, t_wall)


def _checked(system, p, omega, options):
    """The checked arguments of :func:`integrate` and :func:`free_decay`: ``(p, omega,
    options, newton)``, ``newton`` True where the run takes the Newton path."""
    if not isinstance(system, MechanicalSystem):
        raise ValueError("system must be a casadi_hbm.MechanicalSystem")
    if system.per_harmonic:
        raise ValueError("the system has harmonic_terms or harmonic_matrices (a cyclic "
                         "one-sector reduction: lumped or FE); "
                         "time integration needs a physical model such as "
                         "BladedDisk().system('full')")
    opt = options or TimeOptions()
    if not isinstance(opt, TimeOptions):
        raise ValueError("options must be a casadi_hbm.timesim.TimeOptions")
    jenkins = _jenkins_only(system)
    if opt.contact_solver == "qp" and not jenkins:
        other = [i for i, c in enumerate(system.contacts) if c.law != Jenkins.name]
        raise ValueError(f"contacts {other} have law {system.contacts[other[0]].law!r}; "
                         "contact_solver = 'qp' solves the Jenkins law's step exactly (a "
                         "contact QP) and supports only law = 'jenkins'; allowed for this "
                         "system: contact_solver = 'auto' or 'newton'")
    omega = check_real("omega", omega, lo=0, lo_open=True)
    p = check_array("p", p, shape=(len(system.params),))
    system.check_params(system.param_dict(p))
    return p, omega, opt, opt.contact_solver == "newton" or not jenkins


def _integrate_qp(system, p, omega, seed, opt, amp_dofs, t_wall, recorder=None):
    """:func:`integrate` on the QP path (Jenkins contacts, module docstring); ``recorder``
    (a :class:`_Recorder`) keeps every period's samples (:func:`free_decay`)."""
    ns = opt.steps_per_period
    mdl = _Model(system, p, omega, ns)
    n, nc = mdl.n, mdl.nc

    if seed is None:
        st = TimeState(np.zeros(n), np.zeros(n), np.zeros(mdl.n_all))
    elif isinstance(seed, TimeState):
        st = seed
    else:
        st = hbm_state(system, seed, omega, p, ns=max(ns, 256))
    x = check_array("seed.x", st.x, shape=(n,)).copy()
    v = check_array("seed.v", st.v, shape=(n,)).copy()
    f_seed = check_array("seed.f", st.f, shape=(mdl.n_all,))
    theta = 2 * np.pi * np.arange(ns) / ns
    th_end = 2 * np.pi * np.arange(1, ns + 1) / ns            # phase at the end of step k
    alim = mdl.slip_limit(th_end)                               # (ns, nc) slip limits
    a0 = mdl.slip_limit(np.zeros(1))[0]
    f = np.clip(f_seed[mdl.keep], -a0, a0)
    a = mdl.acceleration(x, v, f, 0.0)
    c0, c1, c2 = mdl.c0, mdl.c1, mdl.c2
    w2 = np.vstack([c0 * x + c1 * v + a, c2 * x + v])          # Newmark state [p; q]
    cvec = np.array([[4 * c0], [2 * c2]])
    A2 = np.array([[1.0, c1], [0.0, 1.0]])
    inv_kx = 1.0 / mdl.kx
    e = mdl.B @ x - inv_kx * f                                  # r - f/kx
    Qg = mdl.g(th_end) @ mdl.Qf.T if mdl.Qf.size else np.zeros((ns, n))   # Keff^-1 fe(t_k+1)
    qp = _StepQP(mdl.H, inv_kx) if nc else None
    state = np.zeros(nc, dtype=np.int8)
    any_fixed = (alim <= 0).any(axis=1)
    gscale = float(np.max(a0 * inv_kx, initial=0.0) + np.abs(e).max(initial=0.0)) + 1e-300

    X_buf = np.empty((ns, n))
    Q_buf = np.empty((ns, n))
    F_buf = np.empty((ns, nc))
    if recorder is not None:
        recorder.start(x, v, f, mdl.keep, mdl.n_all)
    hist = []
    count = 0
    status, message = "max_periods", f"stopped at max_periods = {opt.max_periods}"
    scalar = n == 1 and nc <= 1 and mdl.ncub == 0 and mdl.dense
    newton_its = 0
    period = 0
    for period in range(1, opt.max_periods + 1):
        if scalar:
            f = _scalar_period(mdl, w2, e, f, Qg, alim, X_buf, Q_buf, F_buf)
        elif mdl.ncub:
            for k in range(ns):
                xl = mdl.solve(mdl.M @ w2[0] + mdl.C @ w2[1]) + Qg[k]
                xn, f, e, its = _cubic_step(mdl, xl, x, f, e, alim[k], qp, state)
                x = xn
                newton_its += its
                w2 = cvec * xn[None, :] - A2 @ w2
                j = (k + 1) % ns
                X_buf[j] = xn
                Q_buf[j] = w2[1]
                F_buf[j] = f
        else:
            w2, e, f = _generic_period(mdl, w2, e, f, Qg, alim, any_fixed, 1e-11 * gscale,
                                       qp, state, X_buf, Q_buf, F_buf)
        if nc:
            gscale = float(np.max(a0 * inv_kx)
                           + np.abs(mdl.B @ X_buf[0]).max() + np.abs(F_buf).max() * inv_kx.max())
        if recorder is not None:
            recorder.period(X_buf, Q_buf - c2 * X_buf, F_buf)
        A = peak_measure(X_buf[:, amp_dofs])
        if not np.isfinite(A):
            status, message = "not_finite", f"the solution is not finite in period {period}"
            break
        hist.append(A)
        count, steady = _steady(hist, period, opt, count)
        if steady is not None:
            status, message = "steady", steady
            break
    V_buf = Q_buf - c2 * X_buf
    f_full = np.zeros(mdl.n_all)
    f_full[mdl.keep] = f
    R_full = np.asarray((mdl.Ball @ X_buf.T).T) if mdl.n_all else np.zeros((ns, 0))
    F_full = np.zeros((ns, mdl.n_all))
    F_full[:, mdl.keep] = F_buf
    fe_tab = mdl.g(theta) @ mdl.Fq.T if mdl.Fq.size else np.zeros((ns, n))
    stats = {"solver": "qp", "qp_pattern_updates": qp.pattern_updates if qp else 0,
             "qp_fallbacks": qp.fallbacks if qp else 0,
             "qp_patterns": len(qp.cache) if qp else 0,
             "newton_iterations": newton_its, "steps": period * ns,
             "h_s": mdl.h}
    return TimeResult(omega=omega, steps_per_period=ns, status=status, message=message,
                      periods=period, amplitude=float(hist[-1]) if hist else np.nan,
                      amp_dofs=amp_dofs, amp_history=np.array(hist), theta=theta,
                      x=X_buf, v=V_buf, r=R_full, f=F_full, fe=fe_tab,
                      final_state=TimeState(X_buf[0].copy(), V_buf[0].copy(), f_full),
                      wall_s=time.perf_counter() - t_wall, stats=stats, z=F_full,
                      contact_status=_status_samples(system, p, R_full, F_full,
                                                     [[i] for i in range(mdl.n_all)],
                                                     np.arange(mdl.n_all)))


def _generic_period(mdl, w2, e, f, Qg, alim, any_fixed, gtol, qp, state, X_buf, Q_buf, F_buf):
    """One period of steps (numpy; the cached solve of the current stick/slip pattern is tried
    first, inline; any KKT violation goes to the exact active-set solver)."""
    n, nc, ns = mdl.n, mdl.nc, mdl.ns
    cvec = np.array([[4 * mdl.c0], [2 * mdl.c2]])
    A2 = np.array([[1.0, mdl.c1], [0.0, 1.0]])
    cache = qp.cache if qp is not None else None
    dense = mdl.dense
    if dense:
        Zx = mdl.Zx
        Qgx = list(np.hstack([Qg, Qg @ mdl.B.T.toarray()]) if nc else Qg)
    else:
        Qgx = list(Qg)
    WH = np.vstack([mdl.W[:, :nc], mdl.H]) if nc else None
    al = list(alim)
    fixed = any_fixed.tolist()
    concat = np.concatenate
    for k in range(ns):
        if dense:
            y1 = Zx @ w2.ravel() + Qgx[k]                     # [x_lin; r_lin]
        else:
            xl = mdl.solve(mdl.M @ w2[0] + mdl.C @ w2[1]) + Qgx[k]
            y1 = concat([xl, mdl.B @ xl]) if nc else xl
        if nc:
            c = y1[n:] - e
            ak = al[k]
            pat = None if fixed[k] else cache.get(state.tobytes())
            if pat is not None:
                y = pat.Zall @ concat((c, ak))
                if y[nc:].max() <= gtol:
                    f = y[:nc]
                else:
                    pat = None
            if pat is None:
                f = qp.solve(c, ak, state, fixed[k], gtol=gtol)
            y2 = y1 - WH @ f
            xn = y2[:n]
            e = y2[n:]
            F_buf[(k + 1) % ns] = f
        else:
            xn = y1
        w2 = cvec * xn - A2 @ w2
        j = (k + 1) % ns
        X_buf[j] = xn
        Q_buf[j] = w2[1]
    return w2, e, f


def _scalar_period(mdl, w2, e, f, Qg, alim, X_buf, Q_buf, F_buf):
    """One period for a single DOF with at most one contact, in Python floats."""
    ns = mdl.ns
    km, kc = float(mdl.Zx[0, 0]), float(mdl.Zx[0, 1])
    c0, c1, c2 = mdl.c0, mdl.c1, mdl.c2
    p, q = float(w2[0, 0]), float(w2[1, 0])
    qg = Qg[:, 0].tolist()
    nc = mdl.nc
    if nc:
        b = float(mdl.B[0, 0]) if mdl.B.nnz else 0.0
        wf = float(mdl.W[0, 0])
        H = float(mdl.H[0, 0])
        al = alim[:, 0].tolist()
        ee, ff = float(e[0]), float(f[0])
    xs, qs, fs = [0.0] * ns, [0.0] * ns, [0.0] * ns
    for k in range(ns):
        xl = km * p + kc * q + qg[k]
        if nc:
            rl = b * xl
            ff = (rl - ee) / H
            lim = al[k]
            if ff > lim:
                ff = lim
            elif ff < -lim:
                ff = -lim
            xl -= wf * ff
            ee = rl - H * ff
        p = 4 * c0 * xl - p - c1 * q
        q = 2 * c2 * xl - q
        j = (k + 1) % ns
        xs[j], qs[j], fs[j] = xl, q, (ff if nc else 0.0)
    X_buf[:, 0] = xs
    Q_buf[:, 0] = qs
    if nc:
        F_buf[:, 0] = fs
        e[0] = ee
        f = np.array([ff])
    w2[0, 0], w2[1, 0] = p, q
    return f


def _cubic_step(mdl, xl, x_prev, f_prev, e, alim, qp, state, tol=1e-13, max_iter=50):
    """One step with cubic springs: Newton on the cubic coordinates s = Bc x, the contact QP
    solved exactly inside each iterate with the linearised cubic stiffness condensed in.
    Returns (x, f, e = r - f/kx, iterations)."""
    nc, ncub = mdl.nc, mdl.ncub
    G = mdl.G
    Gbc, Gcb, Gcc = G[:nc, nc:], G[nc:, :nc], G[nc:, nc:]
    rl = mdl.B @ xl
    sl = mdl.Bc @ xl
    s = mdl.Bc @ x_prev
    k3 = mdl.k3
    inv_kx = 1.0 / mdl.kx
    f = f_prev
    for it in range(1, max_iter + 1):
        q = cubic_force(k3, s)
        D = cubic_stiffness(k3, s)
        Amat = np.eye(ncub) + Gcc * D[None, :]
        s0 = np.linalg.solve(Amat, sl - Gcc @ (q - D * s))
        if nc:
            E = np.linalg.solve(Amat, Gcb)
            q0 = q + D * (s0 - s)
            Heff = mdl.H - Gbc @ (D[:, None] * E)
            sub = _StepQP(0.5 * (Heff + Heff.T), inv_kx, cache=False)
            f = sub.solve(rl - Gbc @ q0 - e, alim, state)
            if qp is not None:
                qp.pattern_updates += sub.pattern_updates
                qp.fallbacks += sub.fallbacks
            s_new = s0 - E @ f
        else:
            s_new = s0
        done = np.max(np.abs(s_new - s)) <= tol * (np.max(np.abs(s_new)) + 1e-300)
        s = s_new
        if done:
            break
    xn = xl - mdl.W[:, :nc] @ f - mdl.W[:, nc:] @ cubic_force(k3, s)
    e_new = mdl.B @ xn - inv_kx * f if nc else e
    return xn, f, e_new, it


# -- any contact law: Newton on the laws' own steps ---------------------------------------------
def _jenkins_only(system) -> bool:
    return all(c.law == Jenkins.name for c in system.contacts)


def _law_dims(law):
    """(ncoord d, nstate s) of a law."""
    return law.ncoord, law.ns


def _contact_coords(system):
    """Per contact, the indices of its rows of ``system.contact_matrix()`` (its coordinates,
    ``system.contact_rows``)."""
    out = []
    for i in range(len(system.contacts)):
        sl = system.contact_rows(i)
        out.append(np.arange(sl.start, sl.stop))
    return out


@lru_cache(maxsize=64)
def _status_function(law, ns: int):
    """The law's status ``(z_prev, r, dr, w, q) -> code`` mapped over ``ns`` samples, or None
    if the law reports none."""
    d, s = _law_dims(law)
    z, r, dr, w = ca.SX.sym("z", s), ca.SX.sym("r", d), ca.SX.sym("dr", d), ca.SX.sym("w")
    q = {nm: ca.SX.sym(nm) for nm in law.params}
    qv = ca.vertcat(*q.values()) if q else ca.SX(0, 1)
    if d == 1 and s == 1:
        st = law.status(z[0], r[0], dr[0], w, q)
    else:
        st = law.status(z, r, dr, w, q)
    if st is None:
        return None
    return ca.Function(f"{law.name}_time_status", [z, r, dr, w, qv], [ca.SX(st)]).map(ns)


def _status_samples(system, p, R, Z, coords, soff):
    """(Ns, ncontacts) status codes of the recorded samples (TimeResult.contact_status): R the
    displacements (Ns, ncoords), Z the states (Ns, nstates), the previous sample of sample 0
    the last one."""
    ns = R.shape[0]
    th = 2 * np.pi * np.arange(ns) / ns
    out = -np.ones((ns, len(system.contacts)), dtype=int)
    for i, c in enumerate(system.contacts):
        law = get_law(c.law)
        fn = _status_function(law, ns)
        if fn is None:
            continue
        q = system.contact_law_values(p, i)
        ri = R[:, coords[i]].T
        zi = Z[:, soff[i]:soff[i] + law.ns].T
        code = fn(np.roll(zi, 1, axis=1), ri, ri - np.roll(ri, 1, axis=1),
                  sample_loads(law, q, th)[None, :], np.repeat(q[:, None], ns, axis=1))
        out[:, i] = np.rint(np.asarray(code)).astype(int).ravel()
    return out


def _seed_states(system, Xr, harmonics, p, ns):
    """Each contact's law state at theta = 0 from its law marched over the period of the
    coefficients Xr (rows per DOF) sampled at ``ns`` points (``law.periods`` periods, the
    march the law needs), stacked in contact order."""
    th = 2 * np.pi * np.arange(ns) / ns
    RC = basis(harmonics, th) @ np.asarray(system.contact_matrix() @ Xr).T     # (ns, ncoords)
    coords = _contact_coords(system)
    out = []
    for i, c in enumerate(system.contacts):
        law = get_law(c.law)
        d, s = _law_dims(law)
        q = system.contact_law_values(p, i)
        w = sample_loads(law, q, th)
        r_i = RC[:, coords[i]]
        if d == 1 and s == 1:
            out.append(reference_march(law, r_i[:, 0], q, w, periods=law.periods)[:1])
        else:
            z = reference_march(law, r_i if d > 1 else r_i[:, 0], q, w, periods=law.periods,
                                states=True)
            out.append(np.asarray(z, dtype=float)[0].reshape(s))
    return np.concatenate(out) if out else np.zeros(0)


@lru_cache(maxsize=64)
def _step_function(law) -> ca.Function:
    """``(z_new, J) = step(z, r, dr, w, q)`` of one contact: the law's own step (the AFT's
    discrete map) and ``J = d z_new[:d] / dr_end``, the exact derivative of its forces with
    respect to the displacement at the step end (which moves r and dr = r - r_prev together:
    CasADi's ``jacobian`` w.r.t. r plus w.r.t. dr)."""
    d, s = _law_dims(law)
    z, r, dr, w = ca.SX.sym("z", s), ca.SX.sym("r", d), ca.SX.sym("dr", d), ca.SX.sym("w")
    q = {nm: ca.SX.sym(nm) for nm in law.params}
    qv = ca.vertcat(*q.values()) if q else ca.SX(0, 1)
    if d == 1 and s == 1:
        out = law.step(z[0], r[0], dr[0], w, q)
    else:
        out = law.step(z, r, dr, w, q)
    if isinstance(out, (list, tuple)):
        out = ca.vertcat(*out)
    zn = ca.SX(out)
    if zn.numel() != s:
        raise ValueError(f"{type(law).__name__}.step returns {zn.numel()} values; the law has "
                         f"nstate = {s}")
    zn = ca.densify(ca.reshape(zn, s, 1))
    J = ca.densify(ca.jacobian(zn[:d], r) + ca.jacobian(zn[:d], dr))   # dense: buffered call
    return ca.Function(f"{law.name}_time_step", [z, r, dr, w, qv], [zn, J],
                       ["z", "r", "dr", "w", "q"], ["z_new", "dF_dr"])


class _LawGroup:
    """The contacts of one law on the Newton path: the law's step (:func:`_step_function`)
    mapped over them as a buffered call, their coordinates ``cidx`` and states ``sidx``
    (contact-major), their parameters ``Q`` (nparams x nc) and loads ``W`` (ns x nc) at the
    step ends, and where each entry of the derivative goes in the block-diagonal dF/dr
    (``Dr``, ``Dc``, in the column-major order of the mapped output)."""

    def __init__(self, law, contacts, coords, soff, Q, W):
        self.law = law
        self.d, self.s = d, s = _law_dims(law)
        self.nc = nc = len(contacts)
        self.contacts = list(contacts)
        self.cidx = np.concatenate([coords[i] for i in contacts])
        self.sidx = np.concatenate([soff[i] + np.arange(s) for i in contacts])
        self.Q, self.W = Q, W
        fn = _step_function(law)
        self.call = BufferedCall(fn.map(nc) if nc > 1 else fn)
        self.call.args[4][...] = Q.ravel(order="F")
        blk = self.cidx.reshape(nc, d)
        self.Dr = np.broadcast_to(blk[:, None, :], (nc, d, d)).ravel()   # (j, b, a) -> a
        self.Dc = np.broadcast_to(blk[:, :, None], (nc, d, d)).ravel()   # ... -> b


class _NewtonStep:
    """The coupled equations of one step on the Newton path, ``r = r_lin - G f(r)`` on every
    nonlinear coordinate (the contacts' coordinates, then the cubic springs'), solved by
    semi-smooth Newton (module docstring): first :data:`FUSED_ITER` plain Newton steps in one
    CasADi call, accepted if the residual test passes; else the safeguarded iteration
    (line search, three starts) in numpy around the laws' buffered steps."""

    def __init__(self, system, p, mdl, th_end):
        coords = _contact_coords(system)
        self.nco, self.ncub = mdl.nc, mdl.ncub
        self.n = self.nco + self.ncub
        self.G, self.k3 = mdl.G, mdl.k3
        self.eye = np.eye(self.n)
        laws = [get_law(c.law) for c in system.contacts]
        sizes = [_law_dims(law)[1] for law in laws]
        self.soff = soff = np.concatenate([[0], np.cumsum(sizes)]).astype(int)
        self.nstate = int(soff[-1])
        self.fidx = np.zeros(self.nco, dtype=int)               # the forces among the states
        for i, law in enumerate(laws):
            self.fidx[coords[i]] = soff[i] + np.arange(_law_dims(law)[0])
        order = {}
        for i, c in enumerate(system.contacts):
            order.setdefault(c.law, []).append(i)
        self.groups = []
        self.W = np.zeros((len(th_end), len(system.contacts)))   # loads per contact
        for name, idx in order.items():
            law = laws[idx[0]]
            Q = np.array([system.contact_law_values(p, i) for i in idx]).reshape(
                len(idx), len(law.params)).T
            W = np.column_stack([sample_loads(law, Q[:, j], th_end) for j in range(len(idx))])
            self.W[:, idx] = W
            self.groups.append(_LawGroup(law, idx, coords, soff, Q, W))
        self.names = sorted(order)
        self.fused = self._fused(coords, soff) if 0 < self.n <= FUSED_MAX else None
        self.iterations = self.evaluations = self.cuts = self.restarts = 0
        self.fused_steps = self.safeguarded_steps = 0

    def _fused(self, coords, soff):
        """``(r, F, z, res, scale) = f(r_lin, r_prev, z_prev, F_prev, w)``: the predictor
        ``r_lin - G F_prev`` and FUSED_ITER Newton steps, then the forces, states and the
        residual ``max |r - r_lin + G F(r)|`` at the last iterate, as one SX function (the
        laws' steps inlined, the Newton matrix solved symbolically)."""
        n, G = self.n, ca.DM(self.G)
        rl, rp, Fp = ca.SX.sym("rl", n), ca.SX.sym("rp", n), ca.SX.sym("Fp", n)
        zp, w = ca.SX.sym("zp", self.nstate), ca.SX.sym("w", self.W.shape[1])

        def forces(r):
            F, D, z = [None] * n, ca.SX(n, n), [None] * self.nstate
            for g in self.groups:
                fn = _step_function(g.law)
                for j, i in enumerate(g.contacts):
                    c, sl = coords[i], soff[i] + np.arange(g.s)
                    ri = ca.vertcat(*[r[int(m)] for m in c])
                    dri = ca.vertcat(*[r[int(m)] - rp[int(m)] for m in c])
                    zi, Ji = fn(ca.vertcat(*[zp[int(m)] for m in sl]), ri, dri, w[i],
                                ca.DM(g.Q[:, j]))
                    for a, m in enumerate(sl):
                        z[int(m)] = zi[a]
                    for a, ma in enumerate(c):
                        F[int(ma)] = zi[a]
                        for b, mb in enumerate(c):
                            D[int(ma), int(mb)] = Ji[a, b]
            for j in range(self.ncub):
                m = self.nco + j
                F[m] = cubic_force(self.k3[j], r[m])
                D[m, m] = cubic_stiffness(self.k3[j], r[m])
            return ca.vertcat(*F), D, ca.vertcat(*z) if z else ca.SX(0, 1)

        r = rl - ca.mtimes(G, Fp)
        for _ in range(FUSED_ITER):
            F, D, _z = forces(r)
            phi = r - rl + ca.mtimes(G, F)
            r = r - ca.solve(ca.DM.eye(n) + ca.mtimes(G, D), phi)
        F, _D, z = forces(r)
        GF = ca.mtimes(G, F)
        res = ca.mmax(ca.fabs(r - rl + GF))
        scale = ca.fmax(ca.fmax(ca.mmax(ca.fabs(rl)), ca.mmax(ca.fabs(r))), ca.mmax(ca.fabs(GF)))
        f = ca.Function("newton_step", [rl, rp, zp, Fp, w], [r, F, z, res, scale])
        return BufferedCall(f)

    def forces(self, z, s_cub):
        """The forces on the nonlinear coordinates from the states z and the cubic
        coordinates s."""
        return np.concatenate([z[self.fidx], cubic_force(self.k3, s_cub)])

    def evaluate(self, r, r_prev, z_prev, k):
        """(F, dF/dr, z) at the end-of-step displacements r of step k (z_prev, r_prev: the
        states and displacements at its start)."""
        self.evaluations += 1
        F = np.empty(self.n)
        D = np.zeros((self.n, self.n))
        z = np.empty(self.nstate)
        for g in self.groups:
            R = r[g.cidx]
            zn, J = g.call(z_prev[g.sidx], R, R - r_prev[g.cidx], g.W[k])
            z[g.sidx] = zn
            D[g.Dr, g.Dc] = J
        F[:self.nco] = z[self.fidx]
        if self.ncub:
            s = r[self.nco:]
            F[self.nco:] = cubic_force(self.k3, s)
            j = np.arange(self.nco, self.n)
            D[j, j] = cubic_stiffness(self.k3, s)
        return F, D, z

    def solve(self, r_lin, r_prev, z_prev, k, F_prev):
        """``(r, F, z)`` of step k: the solution of ``r = r_lin - G F(r)`` with its forces and
        the contacts' new states.  The fused Newton steps first; then the safeguarded
        iteration from the forces held (``r_lin - G F_prev``), the displacements held
        (``r_prev``) and the free motion ``r_lin``; a RuntimeError if none converges."""
        if self.fused is not None:
            r, F, z, res, scl = self.fused(r_lin, r_prev, z_prev, F_prev, self.W[k])
            if res[0] <= NEWTON_RTOL * (scl[0] + 1e-300):
                self.fused_steps += 1
                return r.copy(), F.copy(), z.copy()
        self.safeguarded_steps += 1
        best = np.inf
        for attempt, r0 in enumerate((r_lin - self.G @ F_prev, r_prev, r_lin)):
            out, res = self._newton(r0, r_lin, r_prev, z_prev, k)
            if out is not None:
                self.restarts += attempt > 0
                return out
            best = min(best, res)
        raise _StepFailure(best, self.names)

    def _newton(self, r, r_lin, r_prev, z_prev, k):
        G = self.G
        F, D, z = self.evaluate(r, r_prev, z_prev, k)
        phi = r - r_lin + G @ F
        scl = float(max(np.abs(r_lin).max(), np.abs(r).max(), np.abs(G @ F).max())) + 1e-300
        for _ in range(NEWTON_MAX_ITER):
            try:
                delta = np.linalg.solve(self.eye + G @ D, -phi)
            except np.linalg.LinAlgError:
                delta = np.linalg.lstsq(self.eye + G @ D, -phi, rcond=None)[0]
            m0 = float(phi @ phi)
            t = 1.0
            while True:                                           # backtracking (Armijo)
                rt = r + t * delta
                Ft, Dt, zt = self.evaluate(rt, r_prev, z_prev, k)
                GF = G @ Ft
                phit = rt - r_lin + GF
                scl = float(max(np.abs(r_lin).max(), np.abs(rt).max(),
                                np.abs(GF).max())) + 1e-300
                done = np.abs(phit).max() <= NEWTON_RTOL * scl
                if done or float(phit @ phit) <= (1 - 1e-4 * t) * m0:
                    break
                t *= 0.5
                self.cuts += 1
                if t < 2.0 ** -30:
                    return None, np.abs(phi).max() / scl
            self.iterations += 1
            r, F, D, z, phi = rt, Ft, Dt, zt, phit
            if done:
                return (r, F, z), 0.0
        return None, np.abs(phi).max() / scl


class _StepFailure(RuntimeError):
    def __init__(self, best, names):
        super().__init__(best, names)
        self.best, self.names = best, names


def _newton_period(mdl, nst, w2, r_prev, z, F, Qgx, X_buf, Q_buf, F_buf, Z_buf):
    """One period of steps on the Newton path (module docstring)."""
    n, nco, ns = mdl.n, mdl.nc, mdl.ns
    cvec = np.array([[4 * mdl.c0], [2 * mdl.c2]])
    A2 = np.array([[1.0, mdl.c1], [0.0, 1.0]])
    G, W, nl = mdl.G, mdl.W, nst.n
    for k in range(ns):
        if mdl.dense:
            y1 = mdl.Zx @ w2.ravel() + Qgx[k]                    # [x_lin; r_lin]
            xl, rl = y1[:n], y1[n:]
        else:
            xl = mdl.solve(mdl.M @ w2[0] + mdl.C @ w2[1]) + Qgx[k]
            rl = mdl.Bnl @ xl
        if nl:
            r, F, z = nst.solve(rl, r_prev, z, k, F)
            xn = xl - W @ F
            r_prev = rl - G @ F                                  # = [B; Bc] x_{n+1}
        else:
            xn = xl
        w2 = cvec * xn - A2 @ w2
        j = (k + 1) % ns
        X_buf[j] = xn
        Q_buf[j] = w2[1]
        F_buf[j] = F[:nco]
        Z_buf[j] = z
    return w2, r_prev, z, F


def _integrate_newton(system, p, omega, seed, opt, amp_dofs, t_wall, recorder=None):
    """:func:`integrate` on the Newton path (every law, module docstring); ``recorder`` as in
    :func:`_integrate_qp`."""
    ns = opt.steps_per_period
    mdl = _Model(system, p, omega, ns, general=True)
    n, nco = mdl.n, mdl.nc
    th_end = 2 * np.pi * np.arange(1, ns + 1) / ns            # phase at the end of step k
    nst = _NewtonStep(system, p, mdl, th_end)
    if seed is None:
        st = TimeState(np.zeros(n), np.zeros(n), np.zeros(nst.nstate))
    elif isinstance(seed, TimeState):
        st = seed
    else:
        st = hbm_state(system, seed, omega, p, ns=max(ns, 256))
    x = check_array("seed.x", st.x, shape=(n,)).copy()
    v = check_array("seed.v", st.v, shape=(n,)).copy()
    z = check_array("seed.f", st.f, shape=(nst.nstate,)).copy()
    r_prev = np.asarray(mdl.Bnl @ x)
    F = nst.forces(z, r_prev[nco:])
    a = mdl.acceleration(x, v, F[:nco], 0.0)
    w2 = np.vstack([mdl.c0 * x + mdl.c1 * v + a, mdl.c2 * x + v])
    Qg = mdl.g(th_end) @ mdl.Qf.T if mdl.Qf.size else np.zeros((ns, n))   # Keff^-1 fe(t_k+1)
    Qgx = list(np.hstack([Qg, Qg @ mdl.Bnl.T.toarray()]) if mdl.dense else Qg)
    X_buf, Q_buf = np.empty((ns, n)), np.empty((ns, n))
    F_buf, Z_buf = np.empty((ns, nco)), np.empty((ns, nst.nstate))
    if recorder is not None:
        recorder.start(x, v, F[:nco], np.arange(nco), nco)
    hist, count = [], 0
    status, message = "max_periods", f"stopped at max_periods = {opt.max_periods}"
    period = 0
    for period in range(1, opt.max_periods + 1):
        try:
            w2, r_prev, z, F = _newton_period(mdl, nst, w2, r_prev, z, F, Qgx, X_buf, Q_buf,
                                              F_buf, Z_buf)
        except _StepFailure as exc:
            raise RuntimeError(
                f"time integration, period {period}: the contact equations of one step "
                f"(r = r_lin - G f(r), laws {exc.names}) did not converge by Newton from any "
                f"of its 3 starts (best relative residual {exc.best:.3g}, tolerance "
                f"{NEWTON_RTOL:g}); the law's step is discontinuous or not monotone there, or "
                "steps_per_period is too small") from None
        if recorder is not None:
            recorder.period(X_buf, Q_buf - mdl.c2 * X_buf, F_buf)
        A = peak_measure(X_buf[:, amp_dofs])
        if not np.isfinite(A):
            status, message = "not_finite", f"the solution is not finite in period {period}"
            break
        hist.append(A)
        count, steady = _steady(hist, period, opt, count)
        if steady is not None:
            status, message = "steady", steady
            break
    theta = 2 * np.pi * np.arange(ns) / ns
    V_buf = Q_buf - mdl.c2 * X_buf
    R = np.asarray((mdl.B @ X_buf.T).T) if nco else np.zeros((ns, 0))
    coords = _contact_coords(system)
    fe_tab = mdl.g(theta) @ mdl.Fq.T if mdl.Fq.size else np.zeros((ns, n))
    stats = {"solver": "newton", "qp_pattern_updates": 0, "qp_fallbacks": 0, "qp_patterns": 0,
             "newton_iterations": nst.iterations, "newton_evaluations": nst.evaluations,
             "line_search_cuts": nst.cuts, "newton_restarts": nst.restarts,
             "fused_steps": nst.fused_steps, "safeguarded_steps": nst.safeguarded_steps,
             "steps": period * ns, "h_s": mdl.h}
    return TimeResult(omega=omega, steps_per_period=ns, status=status, message=message,
                      periods=period, amplitude=float(hist[-1]) if hist else np.nan,
                      amp_dofs=amp_dofs, amp_history=np.array(hist), theta=theta,
                      x=X_buf, v=V_buf, r=R, f=F_buf.copy(), fe=fe_tab,
                      final_state=TimeState(X_buf[0].copy(), V_buf[0].copy(), Z_buf[0].copy()),
                      wall_s=time.perf_counter() - t_wall, stats=stats, z=Z_buf,
                      coords=tuple(tuple(int(j) for j in c) for c in coords),
                      contact_status=_status_samples(system, p, R, Z_buf, coords, nst.soff))


# -- HBM against time integration ---------------------------------------------------------------
@limit_blas
def compare(system: MechanicalSystem, residual, p, freqs_hz, *, group="tip",
            options: TimeOptions | None = None, expand=None, x0=None, hbm_tol=1e-9,
            reference=None, seed="hbm"):
    """HBM vs time integration at each frequency of ``freqs_hz``.

    ``residual`` is an :class:`HBMResidual` (of ``system`` or of a reduced model of it, e.g. the
    cyclic one-sector model, with ``expand`` mapping its X to ``system``'s DOF-major X, e.g.
    ``lambda X: disk.expand_cyclic(X, nh)``); ``p`` is the residual's parameter vector (passed
    to ``system`` by name).  Each HBM solution is Newton's (``solve_at``) seeded by the previous
    frequency's solution (continuation in the given order); ``x0`` seeds the first frequency,
    or, as an (nfreq, nx) array, every frequency.  The time integration is seeded by the HBM
    solution (``seed="hbm"``) or starts from rest (``seed=None``); with ``reference`` (one
    earlier row, TimeResult or bare time amplitude per frequency) it is not repeated.

    Returns one dict per frequency: ``freq_hz, hbm_amp_m, time_amp_m, rel_err``
    (= hbm/time - 1), ``hbm_converged, newton_iterations, time_status, periods,
    steps_per_period, last_change, time_wall_s`` and the objects ``hbm_X`` and ``time_result``.
    """
    from .records import max_amplitude
    from .solve import solve_at

    p = check_array("p", p, shape=(len(residual.system.params),))
    names = residual.system.param_dict(p)
    missing = set(system.params) - set(names)
    if missing:
        raise ValueError(f"parameters {sorted(missing)} of the time-domain system are not "
                         "parameters of the residual's system")
    p_sys = system.p(**{k: names[k] for k in system.params})
    rec = max_amplitude(residual, group)
    freqs = [check_real("freqs_hz", f, lo=0, lo_open=True) for f in np.atleast_1d(freqs_hz)]
    if reference is not None and len(reference) != len(freqs):
        raise ValueError("reference must hold one result per frequency")
    rows = []
    seeds = [None] * len(freqs)
    if x0 is not None:
        x0a = np.asarray(x0, dtype=float)
        if x0a.ndim == 2:
            if x0a.shape != (len(freqs), residual.nx):
                raise ValueError(f"x0 must have shape ({residual.nx},) or "
                                 f"({len(freqs)}, {residual.nx})")
            seeds = [check_array("x0", s, shape=(residual.nx,)) for s in x0a]
        else:
            seeds[0] = check_array("x0", x0a, shape=(residual.nx,))
    Xprev = None
    for i, fz in enumerate(freqs):
        w = 2 * np.pi * fz
        start = seeds[i] if seeds[i] is not None else Xprev
        sol = solve_at(residual, w, p, x0=start, tol=hbm_tol)
        if not sol.success and start is not None:
            sol = solve_at(residual, w, p, tol=hbm_tol)
        Xprev = sol.x if sol.success else Xprev
        hbm_amp = float(rec(sol.x, w, p))
        if reference is not None:
            tr = reference[i]
            tr = tr["time_result"] if isinstance(tr, dict) else tr
            if not isinstance(tr, TimeResult):          # a bare amplitude
                amp = check_real("reference amplitude", tr, lo=0, lo_open=True)
                rows.append({"freq_hz": fz, "hbm_amp_m": hbm_amp, "time_amp_m": amp,
                             "rel_err": hbm_amp / amp - 1.0, "hbm_converged": bool(sol.success),
                             "newton_iterations": sol.iterations, "time_status": None,
                             "periods": None, "steps_per_period": None, "last_change": None,
                             "time_wall_s": None, "hbm_X": sol.x, "time_result": None})
                continue
        else:
            sd = None
            if seed == "hbm":
                sd = expand(sol.x) if expand is not None else sol.x
                lay = residual.layout
                if not lay.is_full:          # a harmonic set: the seed as 0..Nh coefficients
                    sd = transfer(sd, lay, HarmonicLayout(lay.nh, 2 * lay.nh + 1))
            elif seed is not None:
                raise ValueError("seed must be 'hbm' or None")
            tr = integrate(system, p_sys, w, seed=sd, options=options, amp_dofs=group)
        rows.append({"freq_hz": fz, "hbm_amp_m": hbm_amp, "time_amp_m": tr.amplitude,
                     "rel_err": hbm_amp / tr.amplitude - 1.0,
                     "hbm_converged": bool(sol.success), "newton_iterations": sol.iterations,
                     "time_status": tr.status, "periods": tr.periods,
                     "steps_per_period": tr.steps_per_period, "last_change": tr.last_change,
                     "time_wall_s": tr.wall_s, "hbm_X": sol.x, "time_result": tr})
    return rows


# -- free decay of the unforced system ----------------------------------------------------------
class _Recorder:
    """The whole time history of a run (:func:`free_decay`): the initial state, then each
    period's step-end samples in time order (the buffers hold the period's end in row 0)."""

    def __init__(self):
        self.x, self.v, self.f = [], [], []
        self.keep, self.ncoords = None, 0

    def start(self, x, v, f, keep, ncoords):
        self.keep, self.ncoords = np.asarray(keep, dtype=int), int(ncoords)
        self._add(x[None, :], v[None, :], np.asarray(f, dtype=float)[None, :])

    def period(self, X, V, F):
        order = np.r_[1:X.shape[0], 0]
        self._add(X[order], V[order], F[order])

    def _add(self, x, v, f):
        full = np.zeros((x.shape[0], self.ncoords))
        full[:, self.keep] = f
        self.x.append(x.copy())
        self.v.append(v.copy())
        self.f.append(full)


@dataclass
class FreeDecay:
    """The free decay of the unforced system (:func:`free_decay`): every step-end sample from
    t = 0 (the HBM state at phase 0) to ``periods`` periods of ``2 pi / omega``."""

    omega: float
    """The reference frequency (rad/s) that set the step, h = 2 pi / (omega steps_per_period)."""
    steps_per_period: int
    periods: int
    status: str
    """``complete`` (all periods integrated) or ``not_finite``."""
    message: str
    t: np.ndarray
    """(nt,) sample times, nt = periods * steps_per_period + 1, t[0] = 0."""
    x: np.ndarray
    """(nt, ndof) displacements."""
    v: np.ndarray
    """(nt, ndof) velocities."""
    r: np.ndarray
    """(nt, ncoords) contact relative displacements (the rows of ``system.contact_matrix()``)."""
    f: np.ndarray
    """(nt, ncoords) contact forces on those coordinates (0 for a Jenkins contact with kx = 0,
    which the QP path leaves out)."""
    final_state: TimeState
    """The state at the last sample (a seed for :func:`integrate` or a longer run)."""
    wall_s: float
    stats: dict = field(default_factory=dict)
    """The integrator's counters (:attr:`TimeResult.stats`)."""

    def coordinate(self, y) -> np.ndarray:
        """The response coordinate y(t): ``y`` a DOF index or a weight vector w of ndof values
        (y = x(t) . w, e.g. ``M phi`` for the modal coordinate of an M-orthonormal shape
        phi)."""
        n = self.x.shape[1]
        if np.ndim(y) == 0:
            return self.x[:, check_int("dof", y, lo=0, hi=n - 1)].copy()
        w = check_array("coordinate weights", y, shape=(n,))
        return self.x @ w

    def analysis(self, y=0, level=None, measure=None) -> DecayAnalysis:
        """:func:`decay_analysis` of the coordinate ``y`` (:meth:`coordinate`)."""
        return decay_analysis(self.t, self.coordinate(y), level=level, measure=measure)


@dataclass
class DecayAnalysis:
    """Per cycle of a free decay y(t) (:func:`decay_analysis`).  Cycle k runs from extremum k
    to extremum k + 2 of the same kind (maxima and minima both start cycles: consecutive cycles
    overlap by half a period)."""

    t: np.ndarray
    """(ncycles,) mid-cycle times (the middle extremum's)."""
    amplitude: np.ndarray
    """(ncycles,) the cycle's amplitude sqrt(A_k A_{k+2}) (the swing amplitude at mid-cycle
    under an exponential decay)."""
    period: np.ndarray
    """(ncycles,) T_k = t_{k+2} - t_k, s."""
    omega_d: np.ndarray
    """(ncycles,) observed (damped) angular frequency 2 pi / T_k, rad/s."""
    sigma: np.ndarray
    """(ncycles,) decay rate -d ln A / dt = ln(A_k / A_{k+2}) / T_k, 1/s."""
    omega: np.ndarray
    """(ncycles,) the undamped-equivalent frequency sqrt(omega_d^2 + sigma^2), rad/s: the
    natural frequency of the linear oscillator with this decay (the EPMC's omega)."""
    zeta: np.ndarray
    """(ncycles,) damping ratio sigma / omega = delta / sqrt(4 pi^2 + delta^2), delta =
    ln(A_k / A_{k+2}) (the EPMC's xi / (2 omega))."""
    t_ext: np.ndarray
    """(next,) times of the extrema (parabola-refined), alternating maxima and minima."""
    y_ext: np.ndarray
    """(next,) their values."""
    amp_ext: np.ndarray
    """(next,) swing amplitude at each extremum, A_k = (|y_k - y_{k-1}| + |y_k - y_{k+1}|) / 4
    (NaN at the first and last)."""
    level: float
    """The level whose crossings separate the half-cycles."""

    @property
    def freq_hz(self) -> np.ndarray:
        """omega / (2 pi)."""
        return self.omega / (2 * np.pi)

    @property
    def n_cycles(self) -> int:
        return int(self.t.size)


def _vertex(t0, t1, t2, y0, y1, y2):
    """The vertex (t, y) of the parabola through three points (t1 the middle sample)."""
    h1, h2 = t0 - t1, t2 - t1
    d1, d2 = y0 - y1, y2 - y1
    det = h1 * h2 * (h2 - h1)
    c = (d2 * h1 - d1 * h2) / det
    b = (d1 * h2 * h2 - d2 * h1 * h1) / det
    if c == 0:
        return t1, y1
    s = -b / (2 * c)
    s = min(max(s, h1), h2)                 # the vertex within the three samples
    return t1 + s, y1 + b * s + c * s * s


def decay_analysis(t, y, level=None, measure=None) -> DecayAnalysis:
    """Instantaneous frequency and decay rate of a free decay y(t), per cycle.

    The half-cycles are the runs of samples on one side of ``level`` (default the median of
    y); in each the extreme sample is refined to the vertex of the parabola through it and its
    two neighbours (an extreme at the first or last sample is not an extremum and is left
    out).  At each extremum k the swing amplitude is ``A_k = (|y_k - y_{k-1}| + |y_k -
    y_{k+1}|) / 4`` (independent of a static offset), and cycle k runs from extremum k to
    k + 2: ``T_k = t_{k+2} - t_k``, ``delta_k = ln(A_k / A_{k+2})``.

    The relation used, exact for a viscously damped linear oscillator ``y = c + Y
    exp(-zeta omega t) cos(omega_d t + phi)``: its extrema are half a damped period apart and
    successive values shrink by ``exp(-zeta omega T_d / 2)``, so ``A_k / A_{k+2} = exp(zeta
    omega T_d)`` exactly, whatever c; hence ``sigma = zeta omega = delta / T``, ``omega_d =
    2 pi / T``, ``omega = sqrt(omega_d^2 + sigma^2)`` (``omega_d = omega sqrt(1 - zeta^2)``)
    and ``zeta = sigma / omega = delta / sqrt(4 pi^2 + delta^2)`` (~ delta / 2 pi for light
    damping), i.e. ``zeta = -d ln A / d(omega t)``.  For a nonlinear decay these are the
    cycle's equivalent linear values at its amplitude ``sqrt(A_k A_{k+2})``: under a slow
    decay, the EPMC's omega(a) and xi / (2 omega) (Krack 2015), whose artificial damping
    ``-xi M x'`` is exactly the linear mode's ``2 zeta omega M x'``.

    ``measure``: optional, a monotone function applied to the swing amplitudes A_k (an array)
    before the decrement is taken: the amplitude in another measure, e.g. a backbone's
    amplitude a as a function of the swing of y on its periodic motions
    (:func:`compare_backbone`), so that ``zeta = -d ln a / d(omega t)``; ``amplitude`` and
    ``amp_ext`` are then in that measure."""
    t = check_array("t", t)
    y = check_array("y", y)
    if t.ndim != 1 or y.shape != t.shape or t.size < 8:
        raise ValueError(f"t and y must be 1-D of the same length >= 8, got shapes {t.shape} "
                         f"and {y.shape}")
    if np.any(np.diff(t) <= 0):
        raise ValueError("t must be strictly increasing")
    lev = float(np.median(y)) if level is None else check_real("level", level)
    side = y >= lev
    cut = np.flatnonzero(side[1:] != side[:-1]) + 1            # first sample of each run
    starts, stops = np.r_[0, cut], np.r_[cut, y.size]
    te, ye = [], []
    N = y.size
    for a, b in zip(starts, stops):
        seg = y[a:b]
        j = a + int(np.argmax(seg) if side[a] else np.argmin(seg))
        if j == 0 or j == N - 1:
            continue
        tv, yv = _vertex(t[j - 1], t[j], t[j + 1], y[j - 1], y[j], y[j + 1])
        te.append(tv)
        ye.append(yv)
    te, ye = np.array(te), np.array(ye)
    amp = np.full(te.size, np.nan)
    if te.size >= 3:
        amp[1:-1] = (np.abs(ye[1:-1] - ye[:-2]) + np.abs(ye[1:-1] - ye[2:])) / 4
        if measure is not None:
            amp[1:-1] = np.asarray(measure(amp[1:-1]), dtype=float).reshape(-1)
    k = np.arange(1, max(te.size - 3, 1))                      # cycles k -> k + 2, A known
    k = k[k + 2 <= te.size - 2]
    T = te[k + 2] - te[k]
    delta = np.log(amp[k] / amp[k + 2])
    sigma = delta / T
    omega_d = 2 * np.pi / T
    omega = np.sqrt(omega_d ** 2 + sigma ** 2)
    return DecayAnalysis(t=te[k + 1], amplitude=np.sqrt(amp[k] * amp[k + 2]), period=T,
                         omega_d=omega_d, sigma=sigma, omega=omega, zeta=sigma / omega,
                         t_ext=te, y_ext=ye, amp_ext=amp, level=lev)


def _unforced(system, p):
    """``system`` without its excitation (the forcing terms at harmonics >= 1; the static
    harmonic-0 loads kept); a ValueError if a contact's load varies over the period (a normal
    load fluctuation a0: a forcing at the response frequency, not a free motion)."""
    th = 2 * np.pi * np.arange(16) / 16
    for i, c in enumerate(system.contacts):
        law = get_law(c.law)
        q = system.contact_law_values(p, i)
        w = sample_loads(law, q, th)
        if np.ptp(w) > 1e-12 * (np.abs(w).max() + 1e-300):
            a0 = (f" (a0 = {q[list(law.params).index('a0')]:g})" if "a0" in law.params
                  else "")
            raise ValueError(f"contacts[{i}] (law {c.law!r}) has a load that varies over the "
                             f"period{a0}: a forcing at the response frequency; a free decay "
                             "needs the autonomous system (set the normal-load fluctuation "
                             "a0 = 0)")
    return replace(system, forcing=[f for f in system.forcing if f.harmonic == 0])


@limit_blas
def free_decay(system: MechanicalSystem, p, X, omega, periods: int,
               options: TimeOptions | None = None, harmonics=None) -> FreeDecay:
    """Integrate the UNFORCED ``system`` for ``periods`` periods of ``2 pi / omega`` from the
    state of the HBM coefficients ``X`` at phase 0 (e.g. a nonlinear mode's: a backbone point
    at frequency omega).

    The excitation (every forcing term at harmonics >= 1) is removed and the static
    (harmonic-0) loads kept; a contact whose load varies over the period (a0 != 0) is refused.
    The start is :func:`hbm_state`'s, as for ``integrate(..., seed=X)``: x(0) and x'(0) of the
    Fourier series at frequency omega, and each contact's state at phase 0 of its steady loop
    under the periodic motion of X (``harmonics``: X in that harmonic set's layout; a cyclic
    model's X expanded first, e.g. ``BladedDisk.expand_cyclic``).  The same fixed-step scheme
    and contact solvers as :func:`integrate` (``options.steps_per_period`` steps per period,
    ``options.contact_solver``; its steady-state settings are not used).  Returns a
    :class:`FreeDecay` with every sample; :meth:`FreeDecay.analysis` gives the per-cycle
    frequency and damping (:func:`decay_analysis`)."""
    t_wall = time.perf_counter()
    p, omega, opt, newton = _checked(system, p, omega, options)
    periods = check_int("periods", periods, lo=1, hi=1_000_000)
    sys0 = _unforced(system, p)
    ns = opt.steps_per_period
    run = replace(opt, min_periods=periods, max_periods=periods)
    st = hbm_state(sys0, X, omega, p, ns=max(ns, 256), harmonics=harmonics)
    rec = _Recorder()
    go = _integrate_newton if newton else _integrate_qp
    tr = go(sys0, p, omega, st, run, _dof_set(sys0, None), t_wall, recorder=rec)
    x, v, f = (np.concatenate(a) for a in (rec.x, rec.v, rec.f))
    if tr.status == "not_finite":
        status, message = "not_finite", tr.message
    else:
        status, message = "complete", f"{tr.periods} periods of {ns} steps"
    nt = x.shape[0]
    t = np.arange(nt) * (2 * np.pi / omega / ns)
    r = np.asarray((sys0.contact_matrix() @ x.T).T) if sys0.contacts else np.zeros((nt, 0))
    z = tr.final_state.f
    return FreeDecay(omega=omega, steps_per_period=ns, periods=tr.periods, status=status,
                     message=message, t=t, x=x, v=v, r=r, f=f,
                     final_state=TimeState(x[-1].copy(), v[-1].copy(), z.copy()),
                     wall_s=time.perf_counter() - t_wall, stats=tr.stats)


def compare_backbone(system: MechanicalSystem, backbone, a, periods: int, *, y=0, expand=None,
                     options: TimeOptions | None = None, swing_samples: int = 4096) -> dict:
    """The free decay started on a nonlinear mode against the mode's backbone.

    ``backbone``: a :class:`~casadi_hbm.nma.Backbone` of a model of ``system`` (``expand``
    maps its X to ``system``'s coefficients, e.g. ``lambda X: disk.expand_cyclic(X, nh)`` for
    the cyclic sector; its parameters are passed to ``system`` by name).  The decay is
    :func:`free_decay` from the backbone's X at amplitude ``a`` (``Backbone.at``) at its
    frequency, for ``periods`` periods; ``y`` the response coordinate (a DOF index or a weight
    vector, :meth:`FreeDecay.coordinate`).  Each cycle's amplitude is carried to the
    backbone's measure through the swing amplitude of y on the backbone's own periodic motions
    (``(max y - min y) / 2`` over ``swing_samples`` phases, interpolated monotonically in
    ln-ln; it must increase along the backbone), so the decay's zeta is ``-d ln a / d(omega
    t)`` in the backbone's amplitude a (:func:`decay_analysis`).  Cycles outside the traced
    amplitudes are left out.

    Returns a dict of per-cycle arrays ``t, a, omega, omega_backbone, zeta, zeta_backbone,
    omega_rel_err, zeta_rel_err`` (decay / backbone - 1) and the objects ``decay``
    (:class:`FreeDecay`) and ``analysis`` (:class:`DecayAnalysis`)."""
    from scipy.interpolate import PchipInterpolator

    names = dict(backbone.meta.get("p", {}))
    missing = sorted(set(system.params) - set(names))
    if missing:
        raise ValueError(f"parameters {missing} of the time-domain system are not parameters "
                         "of the backbone's system")
    p_sys = system.p(**{k: float(names[k]) for k in system.params})
    hs = harmonic_set(list(backbone.meta["harmonics"]))
    swing_samples = check_int("swing_samples", swing_samples, lo=64, hi=1 << 20)
    a = check_real("a", a, lo=0, lo_open=True)
    pt = backbone.at(a)

    def full(X):
        return np.asarray(expand(X) if expand is not None else X, dtype=float)

    n = system.ndof
    th = 2 * np.pi * np.arange(swing_samples) / swing_samples
    E = basis(hs, th)
    w = np.zeros(n)
    if np.ndim(y) == 0:
        w[check_int("y", y, lo=0, hi=n - 1)] = 1.0
    else:
        w = check_array("y", y, shape=(n,))
    swing = np.empty(backbone.a.size)
    for i, X in enumerate(backbone.X):
        yt = E @ (w @ full(X).reshape(n, -1))
        swing[i] = (yt.max() - yt.min()) / 2
    if np.any(np.diff(swing) <= 0):
        raise ValueError("the swing amplitude of y does not increase along the backbone; "
                         "choose another response coordinate y")
    to_a = PchipInterpolator(np.log(swing), np.log(backbone.a), extrapolate=True)
    fd = free_decay(system, p_sys, full(pt["X"]), float(pt["omega"]), periods,
                    options=options, harmonics=hs)
    an = fd.analysis(w, measure=lambda A: np.exp(to_a(np.log(A))))
    inside = (an.amplitude >= backbone.a[0]) & (an.amplitude <= backbone.a[-1])
    ref = backbone.at(an.amplitude[inside]) if inside.any() else {
        "omega": np.zeros(0), "zeta": np.zeros(0)}
    om, ze = an.omega[inside], an.zeta[inside]
    return {"t": an.t[inside], "a": an.amplitude[inside], "omega": om,
            "omega_backbone": ref["omega"], "zeta": ze, "zeta_backbone": ref["zeta"],
            "omega_rel_err": om / ref["omega"] - 1, "zeta_rel_err": ze / ref["zeta"] - 1,
            "decay": fd, "analysis": an}
