"""Damper design of the bladed disk: the static normal load N0 that minimises the resonance
peak (:func:`optimal_load`), the robust load over scenarios of A0, clamp tolerance, excitation
and friction (:func:`robust_load`), and the peak's sensitivities (:func:`peak_sensitivity`).

These are one caller of the generic design optimisation of :mod:`casadi_hbm.design`
(``optimal_design`` / ``robust_design``: any residual, any symbolic parameter, any
``casadi_hbm.measure``), whose docstring gives the formulation (the epigraph NLP on the
residual's own CasADi graph, candidate exchange, exact-law verification).  Here the model is
the tuned cyclic bladed disk (:class:`~casadi_hbm.bladed_disk.BladedDisk`), the parameter
``"N0"`` (in N, scaled by ``N_SCALE`` in the NLP), and the measure

- ``measure="time_max"`` (default): the paper's, the largest tip displacement over one period
  ``max_t |x_tip(t)|`` = ``casadi_hbm.measure("max", group="tip")`` (``tip_amp_m``);
- ``measure="h1"``: the NLP on the first-harmonic amplitude of the tip,
  ``casadi_hbm.measure("harmonic", k=1, group="tip")`` (simpler, biased by the higher
  harmonics), its start and exact-law check on ``tip_amp_m`` as for "time_max";
- or any ``casadi_hbm.measure(...)`` of the disk.

Public functions: :func:`optimal_load`, :func:`robust_load`, :func:`peak_sensitivity`.
"""
from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass, field
from itertools import product

import numpy as np

from ._threads import limit_blas
from ._validate import check_int, check_real
from .bladed_disk import F_RANGE_HZ, BladedDisk
from .design import (EPS, HESSIANS, IPOPT_SUCCESS, DesignResult,  # noqa: F401 (re-exported)
                     optimal_design, plain, resonance_sensitivity, robust_design)
from .harmonics import check_harmonics, check_nh_nt, harmonic_label
from .records import Measure, measure as make_measure
from .residual import HBMResidual
from .residual_cache import cached_residual
from .system import check_contact_param

F_RANGE = F_RANGE_HZ
"""Default frequency range, Hz (the paper's figures, around the ND1 resonance)."""
N_SCALE = 1e3
"""Scale of N0 in the NLP, N."""
MEASURES = ("time_max", "h1")
"""The named measures of this module (any ``casadi_hbm.measure`` works too)."""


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
        return plain(asdict(self))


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
        return plain(asdict(self))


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
        return plain(d)


def _residual(disk: BladedDisk, nh: int, nt: int, eps, harmonics=None):
    """The cyclic residual of ``disk`` from the package's one cache (residual_cache); N0, A0,
    E0, mu, kx are symbolic parameters; ``harmonics`` a set instead of 0..nh."""
    return cached_residual(disk, "cyclic", nh, nt, eps=eps, harmonics=harmonics)[0]


def _disk_measures(measure):
    """(NLP measure, trace/check measure) of a ``measure=`` argument of this module."""
    if isinstance(measure, Measure):
        return measure, measure
    if measure == "time_max":
        m = make_measure("max", group="tip")
        return m, m
    if measure == "h1":
        return make_measure("harmonic", k=1, group="tip"), make_measure("max", group="tip")
    raise ValueError(f"measure = {measure!r} is not allowed; allowed {MEASURES} or a "
                     "casadi_hbm.measure(...)")


# -- argument checks ----------------------------------------------------------------------------
def _check_common(nmin, nmax, nh, nt, eps, f_range_hz, measure, hessian, names=None,
                  harmonics=None):
    """The argument rules of optimal_load and robust_load; ``names`` maps an argument to the
    name errors give it (the CLI passes its flags: "--nmin", ...).  With a harmonic set
    ``harmonics``, Nh is its highest harmonic (``nh`` ignored)."""
    n = (names or {}).get
    if harmonics is not None:
        harmonics = check_harmonics(harmonics, n("harmonics", "harmonics"))
        nh = harmonics[-1]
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
    _disk_measures(measure)
    if hessian not in HESSIANS:
        raise ValueError(f"hessian = {hessian!r} is not allowed; allowed {HESSIANS}")
    return nmin, nmax, nh, nt, eps, (f_lo, f_hi), harmonics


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


def _load_result(d: DesignResult, settings) -> OptimalLoadResult:
    """The bladed disk's result of a design on N0 (its message in mm and N)."""
    message = d.message
    if d.success:
        verified = (f"exact law {1e3 * d.verified_peak_amp_m:.6f} mm at "
                    f"{d.verified_peak_freq_hz:.4f} Hz" if np.isfinite(d.verified_peak_amp_m)
                    else "not verified (verify=False)")
        message = (f"N0* = {d.value:.2f} N, peak {1e3 * d.peak_amp_m:.6f} mm at "
                   f"{d.peak_freq_hz:.4f} Hz (NLP, eps = {settings['eps']:g}); {verified}; "
                   f"Ipopt {d.ipopt_status} in {d.ipopt_iterations} iterations, {d.rounds} "
                   "round(s)")
    scan = [{"n0": r["value"], "peak_amp_m": r["peak_amp_m"], "peak_freq_hz": r["peak_freq_hz"],
             "status": r["status"]} for r in d.scan]
    return OptimalLoadResult(
        n0_opt=d.value, peak_amp_m=d.peak_amp_m, peak_freq_hz=d.peak_freq_hz,
        verified_peak_amp_m=d.verified_peak_amp_m, verified_peak_freq_hz=d.verified_peak_freq_hz,
        ipopt_iterations=d.ipopt_iterations, ipopt_status=d.ipopt_status, success=d.success,
        message=message, wall_s=d.wall_s, candidates=d.candidates, rounds=d.rounds,
        n0_start=d.start_value, timings=d.timings, settings=settings, scan=scan)


def _design_result(r: OptimalLoadResult) -> DesignResult:
    """The generic view of an :class:`OptimalLoadResult` (robust_load's ``nominal``)."""
    return DesignResult(
        "N0", r.n0_opt, r.peak_amp_m, r.peak_freq_hz, r.verified_peak_amp_m,
        r.verified_peak_freq_hz, r.ipopt_iterations, r.ipopt_status, r.success, r.message,
        r.wall_s, r.settings.get("measure", ""), r.candidates, r.rounds, r.n0_start, r.timings,
        r.settings, [{"value": s["n0"]} | {k: v for k, v in s.items() if k != "n0"}
                     for s in r.scan])


# -- public API ---------------------------------------------------------------------------------
@limit_blas
def optimal_load(nmin=600.0, nmax=3000.0, a0=0.0, nh=7, nt=256, eps=EPS, f_range_hz=F_RANGE,
                 e0=None, disk: BladedDisk | None = None, n_scan=5, n0_start=None,
                 measure="time_max", ipopt=None, max_rounds=3, verify=True,
                 tol_hz=None, hessian="limited-memory", progress=None,
                 harmonics=None) -> OptimalLoadResult:
    """The static normal load N0* in [nmin, nmax] minimising the resonance peak (max over
    frequency and over one period of |x_tip(t)|) of the tuned bladed disk (cyclic model):
    :func:`casadi_hbm.design.optimal_design` on the parameter ``"N0"``.

    Steps: (1) trace the smoothed-law response (eps) at ``n_scan`` loads evenly spaced in
    [nmin, nmax] (or only at ``n0_start``) and take the prominent peaks of the best one as
    candidates; (2) solve the epigraph NLP (casadi_hbm.design) with Ipopt; (3) trace the
    exact-law response at N0* and take its refined peak (``verified_*``); if that peak is not
    one of the candidates, add it and re-solve (at most ``max_rounds`` solves; ``verify=False``
    skips (3) and leaves ``verified_*`` NaN).  ``measure``: "time_max", "h1" (module docstring)
    or a ``casadi_hbm.measure(...)``.  ``ipopt`` are extra Ipopt options (``defaults | ipopt``,
    bare names get ``ipopt.``); ``hessian`` is ``"limited-memory"`` (default), ``"exact"`` or
    ``"auto"`` (both in turn).  ``progress``: None or a callable taking a one-line message at
    each stage (start traces, Ipopt rounds, exact-law checks).  ``harmonics``: a harmonic set
    instead of 0..nh (e.g. ``parse_harmonics("odd:31")``, exact at A0 = 0; ``nh`` is then its
    highest harmonic), for the NLP and the exact-law check alike.

    Failures are reported, not raised: ``success`` is False and ``ipopt_status``/``message`` say
    why (Ipopt's return status, a start trace without a peak in the range, a resonance pushed to
    the end of the frequency range, a failed verification).
    """
    say = progress or (lambda msg: None)
    nmin, nmax, nh, nt, eps, f_range_hz, harmonics = _check_common(
        nmin, nmax, nh, nt, eps, f_range_hz, measure, hessian, harmonics=harmonics)
    a0 = check_contact_param("a0", a0)
    n_scan = check_int("n_scan", n_scan, lo=1, hi=100)
    max_rounds = check_int("max_rounds", max_rounds, lo=1, hi=20)
    if n0_start is not None:
        n0_start = check_real("n0_start", n0_start, lo=nmin, hi=nmax)
    m_nlp, m_check = _disk_measures(measure)
    disk = disk or BladedDisk()
    say(f"building the residuals (Nh = {nh}, Nt = {nt}"
        + (f", harmonics {harmonic_label(harmonics)})" if harmonics else ")"))
    t0 = time.perf_counter()
    res = _residual(disk, nh, nt, eps, harmonics)
    res_exact = _residual(disk, nh, nt, None, harmonics)
    build_s = time.perf_counter() - t0
    system = res.system
    over = {"A0": a0} | ({"E0": check_real("e0", e0)} if e0 is not None else {})
    p = system.p(**over)
    settings = {"nmin": nmin, "nmax": nmax, "a0": a0, "nh": nh, "nt": nt, "eps": eps,
                "harmonics": list(res.layout.harmonics), "f_range_hz": list(f_range_hz), "measure": measure if isinstance(measure, str)
                else measure.name, "n_scan": n_scan, "hessian": hessian,
                "p": system.param_dict(p)}
    d = optimal_design(res, "N0", (nmin, nmax), f_range_hz, m_nlp, p=p,
                       verify_residual=res_exact, verify_measure=m_check, n_scan=n_scan,
                       start=n0_start, scale=N_SCALE, ipopt=ipopt, max_rounds=max_rounds,
                       verify=verify, tol_hz=tol_hz, hessian=hessian, progress=progress)
    d.timings["build_s"] += build_s
    d.wall_s += build_s
    return _load_result(d, settings)


@limit_blas
def robust_load(nmin=600.0, nmax=3000.0, a0_max=1000.0, n_a0=3, delta=50.0, e0=None, mu=None,
                nh=7, nt=256, eps=EPS, f_range_hz=F_RANGE, disk: BladedDisk | None = None,
                nominal: OptimalLoadResult | None = None, measure="time_max", ipopt=None,
                max_rounds=3, tol_hz=None, hessian="auto", progress=None,
                harmonics=None) -> RobustLoadResult:
    """The N0 minimising the worst resonance peak over scenarios (min-max design):
    :func:`casadi_hbm.design.robust_design` on ``"N0"``.

    Scenarios: A0 in ``n_a0`` samples of [0, a0_max] (x optional lists ``e0``, excitation
    levels, and ``mu``, friction coefficients), each with the clamp tolerance N0 - delta, N0,
    N0 + delta (``delta = 0``: none).  One NLP: one copy of (omega, X, V, theta) per scenario
    peak candidate, shared design N0, one epigraph variable t >= m_c for all of them.  The start
    is the nominal optimum (``nominal``, else :func:`optimal_load` at A0 = 0 is run first), where
    every scenario is traced (smoothed law) for its candidates.  The worst case is verified by
    tracing every scenario at the robust N0 with the exact law, and also at the nominal N0
    (``verified_worst_at_nominal_m``: what robustness buys).  Price of robustness:
    ``nominal_peak(N0_rob) / nominal_peak(N0*) - 1``.  ``hessian="auto"`` by default (L-BFGS,
    then the exact Hessian from its answer): at a min-max optimum two scenario peaks are active
    and equal (a kink of the worst case); with L-BFGS alone Ipopt stopped at
    "Solved_To_Acceptable_Level" 8 N short of it (Nh = 7, Nt = 256, 9 scenarios), the exact
    Hessian alone converged there (55 iterations, both peaks equal) but reported
    Infeasible_Problem_Detected from the start of a coarser model (Nh = 3, Nt = 64, 6 scenarios).
    ``progress`` and ``harmonics`` as in :func:`optimal_load` (a set with A0 > 0 scenarios
    should keep the even harmonics: the fluctuating load breaks the odd symmetry).
    """
    t0 = time.perf_counter()
    say = progress or (lambda msg: None)
    nmin, nmax, nh, nt, eps, f_range_hz, harmonics = _check_common(
        nmin, nmax, nh, nt, eps, f_range_hz, measure, hessian, harmonics=harmonics)
    a0_max, n_a0, delta = _check_scenarios(a0_max, n_a0, delta, nmin)
    e0s = [None] if e0 is None else [check_real("e0", v, lo=0, lo_open=True)
                                     for v in np.atleast_1d(e0)]
    mus = [None] if mu is None else [check_contact_param("mu", v)
                                     for v in np.atleast_1d(mu)]
    if tol_hz is not None:
        check_real("tol_hz", tol_hz, lo=0, lo_open=True)
    m_nlp, m_check = _disk_measures(measure)
    disk = disk or BladedDisk()
    if nominal is None:
        say("nominal optimum (A0 = 0) first")
        nominal = optimal_load(nmin, nmax, 0.0, nh, nt, eps, f_range_hz, disk=disk, measure=measure,
                               ipopt=ipopt, progress=progress, harmonics=harmonics)
    settings = {"nmin": nmin, "nmax": nmax, "a0_max": a0_max, "n_a0": n_a0, "delta": delta,
                "e0": e0, "mu": mu, "nh": nh, "nt": nt, "eps": eps, "f_range_hz": list(f_range_hz),
                "measure": measure if isinstance(measure, str) else measure.name,
                "hessian": hessian}
    res = _residual(disk, nh, nt, eps, harmonics)
    settings["harmonics"] = list(res.layout.harmonics)
    a0s = list(np.linspace(0.0, a0_max, n_a0)) if n_a0 > 1 else [a0_max]
    scenarios = [{"A0": float(a)} | ({"E0": e} if e is not None else {})
                 | ({"mu": m} if m is not None else {}) for a, e, m in product(a0s, e0s, mus)]
    r = robust_design(res, "N0", (nmin, nmax), f_range_hz, scenarios, delta, m_nlp,
                      p=res.system.p(A0=0.0), verify_residual=_residual(disk, nh, nt, None, harmonics),
                      verify_measure=m_check, nominal=_design_result(nominal), scale=N_SCALE,
                      ipopt=ipopt, max_rounds=max_rounds, tol_hz=tol_hz, hessian=hessian,
                      progress=progress)
    rows = [_disk_scenario(s) | {k: s[k] for k in ("nlp_peak_amp_m", "verified_peak_amp_m",
                                                     "verified_peak_freq_hz",
                                                     "verified_peak_at_nominal_m")}
            for s in r.scenarios]
    worst = _disk_scenario(r.verified_worst_scenario) if r.verified_worst_scenario else {}
    message = r.message
    if r.success:
        message = (f"robust N0 = {r.value:.2f} N: worst exact peak "
                   f"{1e3 * r.verified_worst_peak_amp_m:.6f} mm (scenario "
                   f"{scenario_text(worst, r.value)}) vs {1e3 * r.verified_worst_at_nominal_m:.6f}"
                   f" mm at the nominal N0* = {r.nominal_value:.2f} N; price of robustness "
                   f"{100 * r.price_of_robustness:.3f} % (the nominal peak, A0 = 0 and no N0 "
                   "error, at the robust N0 against the nominal optimum's)")
    return RobustLoadResult(
        n0_robust=r.value, worst_peak_amp_m=r.worst_peak_amp_m,
        verified_worst_peak_amp_m=r.verified_worst_peak_amp_m, verified_worst_scenario=worst,
        n0_nominal=r.nominal_value, nominal_peak_amp_m=r.nominal_peak_amp_m,
        verified_worst_at_nominal_m=r.verified_worst_at_nominal_m,
        nominal_peak_at_robust_m=r.nominal_peak_at_robust_m,
        price_of_robustness=r.price_of_robustness, robust_gain=r.robust_gain,
        ipopt_iterations=r.ipopt_iterations, ipopt_status=r.ipopt_status, success=r.success,
        message=message, wall_s=time.perf_counter() - t0, scenarios=rows, rounds=r.rounds,
        settings=settings, nominal=nominal.as_dict())


def _disk_scenario(row) -> dict:
    """A robust_design scenario row as robust_load's scenario: a0, delta, e0, mu."""
    pd = row["params"]
    return {"a0": float(pd["A0"]), "delta": float(row["offset"]), "e0": float(pd["E0"]),
            "mu": float(pd["mu"])}


@limit_blas
def peak_sensitivity(res: HBMResidual, n0, p=None, f_range_hz=F_RANGE, x0=None, omega0=None,
                     dof=None, measure="time_max") -> PeakSensitivity:
    """Resonance peak at N0 = ``n0`` and its derivatives w.r.t. N0 (and every other parameter)
    by implicit differentiation of the resonance conditions
    (:func:`casadi_hbm.design.resonance_sensitivity`).

    With ``z = (X, V, omega[, theta])`` the peak is the root of ``F(z; p) = [R, J_X V + J_omega,
    g, s] = 0`` (casadi_hbm.design); then ``dz/dp = -F_z^{-1} F_p`` and
    ``d(amp)/dp = (m_z dz/dp + m_p) / (2 amp)`` with the CasADi Jacobians ``F_z, F_p, m_z``.
    The start is (x0, omega0) if given, else the largest peak of a traced response of ``res``.
    Use a smoothed residual (``eps > 0``): with the exact law the peak is piecewise (sawtooth) and
    its derivative is that of the current stick/slip pattern.  ``p`` defaults to the system's
    parameters with N0 = n0.  ``measure``: "time_max" or "h1" of DOF ``dof`` (default the
    system's "tip" DOF), or a ``casadi_hbm.measure(...)``.
    """
    if not isinstance(res, HBMResidual):
        raise ValueError("res must be a casadi_hbm.HBMResidual")
    n0 = check_contact_param("n0", n0)
    system = res.system
    if "N0" not in system.param_names:
        raise ValueError("the system has no parameter named 'N0'")
    if not isinstance(measure, Measure):
        if measure not in MEASURES:
            raise ValueError(f"measure = {measure!r} is not allowed; allowed {MEASURES} or a "
                             "casadi_hbm.measure(...)")
        if dof is None:
            if "tip" not in system.dof_groups:
                raise ValueError("dof is required: the system has no 'tip' DOF group")
            dof = int(system.dof_groups["tip"][0])
        dof = check_int("dof", dof, lo=0, hi=system.ndof - 1)
        measure = (make_measure("max", dof=dof) if measure == "time_max" else
                   make_measure("harmonic", k=1, dof=dof))
    p = system.p(N0=n0) if p is None else np.array(p, dtype=float)
    p[system.param_names.index("N0")] = n0
    s = resonance_sensitivity(res, p, f_range_hz, measure, x0, omega0)
    return PeakSensitivity(n0=n0, peak_amp_m=s.peak_amp_m, peak_freq_hz=s.peak_freq_hz,
                           d_amp_d_n0=s.d_amp_dp["N0"], d_freq_d_n0=s.d_freq_dp["N0"],
                           d_amp_dp=s.d_amp_dp, d_freq_dp=s.d_freq_dp,
                           newton_iterations=s.newton_iterations,
                           residual_norm=s.residual_norm, X=s.X, omega=s.omega)
