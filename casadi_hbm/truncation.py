"""The harmonic-truncation error of a harmonic-balance response, estimated a posteriori, and the
adaptive choice of the harmonic set (``casadi-hbm frf --nh auto``).

The estimate (:func:`estimate_truncation`)
------------------------------------------
At the peak of a traced response the solution is re-solved, to convergence (Newton from the
solution padded with zeros, :func:`casadi_hbm.harmonics.transfer`), with a *reference set* of
harmonics, and the relative change of the response measure at the peak frequency is the
estimate: ``rel_err = A(retained) / A(reference) - 1`` (positive: the retained set overstates
the peak).  The frequency is held, so a shift of the peak between the two sets enters only to
second order (measured on the Table 1 disk: 2.57 / 3.21 / 3.75 % estimated against 2.56 / 3.21 /
3.68 % between the traced peaks at N0 = 600 / 1100 / 3000 N, Nh = 7 against Nh = 33).

The reference set is chosen from the physics, not from the convergence history: all harmonics
up to :data:`REFERENCE_MARGIN` times the highest natural frequency of the *bonded* linear system
(every contact replaced by its tangential stiffness: a stuck contact is what stick-slip
excites) divided by the peak frequency, and richer than the retained set (at least
:data:`RICHER` times its highest harmonic, plus one), capped at :data:`NH_REFERENCE_CAP`.  A
neglected harmonic above that frequency cannot meet a resonance of the structure in either
contact state, so its response is mass-controlled and small.  For the Table 1 disk the highest
bonded frequency is 15.4 kHz (the stuck root-disk modes), 28 times the 550 Hz peak, so the
reference is Nh = 33.  Raising Nh until the peak stops changing is fooled there: the peak at
1100 N is 1.058 / 1.078 / 1.096 / 1.040 / 1.042 mm for Nh = 1 / 3 / 5 / 7 / 9 and drops to 1.008
mm only when harmonics 25-28 meet those modes.

For a finite-element model the highest bonded frequency divided by the peak frequency can be in
the hundreds or thousands: the cap then bites, and :attr:`TruncationEstimate.capped` says so
(the estimate then covers the harmonics up to the cap only; a condensed or reduced model whose
highest frequency is in the range of interest is the remedy).  One Newton step of the
reference residual from the padded solution is not enough: on the Table 1 disk at 1100 N it
got the magnitude of the error but not its sign; the converged solve costs a few more
iterations of the same residual.

The harmonic that dominates the error (:attr:`TruncationEstimate.harmonic`) is the neglected
harmonic of the reference solution with the largest amplitude of the contacts' relative
displacement (of the DOFs, without contacts): the one that meets a resonance.

Adaptive selection (:func:`select_harmonics`)
---------------------------------------------
Trace with the starting set (default Nh = 7) and estimate; while the estimate is above the
tolerance (default :data:`DEFAULT_TOL` = 0.5 %), trace again with the reference set of that
estimate (started from the previous trace's first point, padded), and estimate that one against
its own, richer reference.  The reference residual of one step is the traced residual of the
next, so every set is built once.  It stops when the estimate is below the tolerance, or,
without meeting it, when the reference cannot grow (the cap).

Nt of every set here: :func:`casadi_hbm.harmonics.auto_nt` with the model's multiple
(``nt_multiple``; 30 for the Table 1 disk, for which its full and cyclic models agree).
"""
from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass, field

import numpy as np
import scipy.linalg as sla

from ._validate import check_int, check_real
from .harmonics import NH_MAX, auto_nt, transfer
from .records import default_records
from .solve import coordinate_stiffnesses, solve_at

REFERENCE_MARGIN = 1.15
"""The reference set reaches this factor beyond (highest bonded natural frequency) / (peak
frequency): a harmonic just above the highest resonance still responds to it."""
RICHER = 1.25
"""A reference set's highest harmonic is at least RICHER * Nh + 1 of the retained set's."""
NH_REFERENCE_CAP = 64
"""The highest harmonic a reference set may use (its residual's build and Newton iterations
grow with it; reported when it bites)."""
DEFAULT_TOL = 5e-3
"""Default tolerance of the relative truncation error at the peak (0.5 %)."""
TOL_RANGE = (1e-5, 0.5)
"""Allowed tolerances."""


DENSE_EIG = 2000
"""Up to this many DOFs the highest natural frequency comes from a dense eigenproblem, beyond it
from scipy's Lanczos (largest eigenvalue of K x = lambda M x)."""


def highest_bonded_hz(system, p, nh_max=NH_REFERENCE_CAP) -> float:
    """Highest undamped natural frequency (Hz) of the linear system with every contact bonded
    (replaced by its tangential stiffness kx), over the harmonics 0..nh_max when the stiffness
    depends on the harmonic (the cyclic model: nodal diameter h * EO)."""
    import scipy.sparse as sp
    import scipy.sparse.linalg as spla
    # each contact coordinate bonded by its stick stiffness (0 where a law has none)
    kx = coordinate_stiffnesses(system, p)
    hs = range(nh_max + 1) if system.per_harmonic else (0,)
    lam = 0.0
    for h in hs:
        if system.ndof <= DENSE_EIG:
            K, _, M = system.dynamic_matrices(h, kx_bonded=kx)
            lam = max(lam, float(sla.eigh(K, M, eigvals_only=True)[-1]))
        else:
            K, _, Mh = system.harmonic_operator(h)
            K = sp.csc_matrix(K + system.bonded_matrix(kx))
            lam = max(lam, float(np.real(spla.eigsh(K, k=1, M=sp.csc_matrix(Mh), which="LA",
                                                    return_eigenvectors=False)[0])))
    return math.sqrt(max(lam, 0.0)) / (2 * math.pi)


def reference_harmonics(system, p, f_hz, nh, cap=NH_REFERENCE_CAP):
    """The reference set for a response with Nh harmonics peaking at ``f_hz``: ``(nh_ref,
    capped, f_bonded_hz)``, nh_ref = min(cap, max(ceil(REFERENCE_MARGIN f_bonded / f_hz),
    ceil(RICHER Nh) + 1)); ``capped`` if the cap cut it."""
    f_hz = check_real("f_hz", f_hz, lo=0, lo_open=True)
    cap = check_int("cap", cap, lo=2, hi=NH_MAX)
    fb = highest_bonded_hz(system, p, cap)
    want = max(math.ceil(REFERENCE_MARGIN * fb / f_hz), math.ceil(RICHER * nh) + 1)
    return min(want, cap), want > cap, fb


@dataclass(frozen=True)
class TruncationEstimate:
    """The a-posteriori truncation error of one response at its peak (:func:`estimate_truncation`)."""

    rel_err: float
    """A(retained) / A(reference) - 1 at the peak frequency (NaN without a converged reference)."""
    harmonic: int | None
    """The neglected harmonic that dominates the error (None without one)."""
    harmonics: tuple
    """The retained harmonics (0..Nh)."""
    reference: tuple
    """The harmonics of the reference set (0..Nh_ref)."""
    reference_nt: int
    """Nt of the reference residual."""
    converged: bool
    """The reference solve converged."""
    capped: bool
    """The physics rule asked for more harmonics than :data:`NH_REFERENCE_CAP`."""
    f_hz: float
    """Frequency of the estimate (the retained set's peak), Hz."""
    amp: float
    """The response measure of the retained set there."""
    ref_amp: float
    """The response measure of the reference set there (NaN if not converged)."""
    f_bonded_hz: float
    """Highest natural frequency of the bonded linear system, Hz."""
    newton_iterations: int
    wall_s: float
    """Cost of the estimate (reference build included)."""
    ref_x: np.ndarray | None = field(default=None, repr=False, compare=False)
    """The converged reference solution (a start for a trace with the reference set)."""

    @property
    def nh(self) -> int:
        return max(self.harmonics)

    @property
    def reference_nh(self) -> int:
        return max(self.reference)

    def as_dict(self) -> dict:
        """Plain data (the ``frf --json`` keys are built from it)."""
        d = asdict(self)
        d.pop("ref_x")
        d["harmonics"], d["reference"] = list(self.harmonics), list(self.reference)
        return d


def estimate_truncation(residual, p, peak, *, reference=None, cap=NH_REFERENCE_CAP,
                        build=None, nt_multiple=1) -> TruncationEstimate:
    """The relative truncation error of a response at its peak (module docstring).

    ``residual``: the (uncondensed) residual the response was traced with; ``peak``: its
    :class:`~casadi_hbm.results.Peak` (``branch.peak()``: value, f_hz, X, omega) of the
    residual's default measure (``tip_amp_m`` for the bladed disk, else ``amp_m``);
    ``reference``: the reference residual (default: built by ``build(nh, nt)``, by default
    ``HBMResidual(residual.system, nh_ref, auto_nt(nh_ref, nt_multiple))``, for the set of
    :func:`reference_harmonics`)."""
    from .residual import HBMResidual
    t0 = time.perf_counter()
    system = residual.system
    nh = residual.layout.nh
    amp, f_hz, X, omega = peak
    nh_ref, capped, fb = reference_harmonics(system, p, f_hz, nh, cap)
    if reference is None and nh_ref > nh:
        build = build or (lambda n, t: HBMResidual(system, nh=n, nt=t))
        reference = build(nh_ref, auto_nt(nh_ref, nt_multiple))
    if reference is None or reference.layout.nh <= nh:
        return TruncationEstimate(float("nan"), None, residual.layout.harmonics,
                                  reference.layout.harmonics if reference else (),
                                  reference.layout.nt if reference else 0, False, capped,
                                  float(f_hz), float(amp), float("nan"), fb, 0,
                                  time.perf_counter() - t0)
    sol = solve_at(reference, omega, p, x0=transfer(X, residual.layout, reference.layout))
    rec = default_records(reference)[0]
    ref_amp = float(rec(sol.x, omega, p)) if sol.success else float("nan")
    harmonic = (dominant_harmonic(reference, sol.x, residual.layout.harmonics)
                if sol.success else None)
    return TruncationEstimate(amp / ref_amp - 1.0 if sol.success else float("nan"), harmonic,
                              residual.layout.harmonics, reference.layout.harmonics,
                              reference.layout.nt, bool(sol.success), capped, float(f_hz),
                              float(amp), ref_amp, fb, int(sol.iterations),
                              time.perf_counter() - t0, sol.x if sol.success else None)


def dominant_harmonic(reference, x, retained):
    """The neglected harmonic (in the reference set, not in ``retained``) with the largest
    amplitude of the contacts' relative displacement (of any DOF if there are no contacts)."""
    Xd = reference.reshape(x)
    B = reference.system.contact_matrix()
    coords = B @ Xd if B.shape[0] else Xd
    amps = reference.layout.amplitudes(np.atleast_2d(coords)).max(axis=0)
    hs = reference.layout.harmonics
    out = [(a, h) for a, h in zip(amps, hs) if h not in set(retained)]
    return int(max(out)[1]) if out else None


def check_tol(tol, name="tol") -> float:
    """A truncation tolerance in :data:`TOL_RANGE` (relative)."""
    return check_real(name, tol, lo=TOL_RANGE[0], hi=TOL_RANGE[1],
                      hint="a relative error, e.g. 0.005 for 0.5 %")


@dataclass
class HarmonicSelection:
    """The result of :func:`select_harmonics`."""

    branch: object
    """The response traced with the selected set."""
    residual: object
    """Its residual."""
    estimate: TruncationEstimate
    """The estimate of the selected set."""
    steps: list
    """One dict per set tried: nh, nt, harmonics, peak_amp_m, peak_freq_hz, status,
    truncation_error_est, truncation_harmonic, reference_nh, trace_s, estimate_s."""
    tol: float
    build_s: float
    """Seconds spent building residuals."""
    wall_s: float

    @property
    def nh(self) -> int:
        return self.residual.layout.nh

    @property
    def harmonics(self) -> tuple:
        return self.residual.layout.harmonics

    @property
    def met(self) -> bool:
        """The selected set's estimate is below the tolerance."""
        return bool(abs(self.estimate.rel_err) <= self.tol)


def select_harmonics(trace, build, p, nh0=7, tol=DEFAULT_TOL, cap=NH_REFERENCE_CAP,
                     progress=None, estimate=None, nt_multiple=1) -> HarmonicSelection:
    """Adaptive harmonic selection (module docstring): ``trace(residual, x0) -> Branch`` traces a
    response (x0 None or a start), ``build(nh, nt) -> residual`` builds a residual, ``p`` the
    parameters.  Starts from Nh = ``nh0`` (Nt :func:`casadi_hbm.harmonics.auto_nt` with ``nt_multiple``) and stops below ``tol``; a set
    chosen from a reference is traced with the reference's residual.  ``progress``: None or a
    callable taking a one-line message per step.  ``estimate``: None (:func:`estimate_truncation`
    with a reference residual from ``build``) or a function ``(residual, p, peak, cap) ->
    (TruncationEstimate, reference residual or None)`` (e.g. a tuned full model estimated on
    its cyclic model; the next set is then built by ``build``)."""
    t0 = time.perf_counter()
    tol = check_tol(tol)
    nh0 = check_int("nh", nh0, lo=1, hi=NH_MAX)
    steps = []
    build_s = 0.0

    def timed_build(nh, nt):
        nonlocal build_s
        tb = time.perf_counter()
        r = build(nh, nt)
        build_s += time.perf_counter() - tb
        return r

    res = timed_build(nh0, auto_nt(nh0, nt_multiple))
    x0 = None
    while True:
        br = trace(res, x0)
        if not br.n_points:
            raise RuntimeError(f"the trace with Nh = {res.layout.nh} has no points: "
                               f"{br.status}: {br.message}")
        pk = br.peak()
        te = time.perf_counter()
        if estimate is None:
            nh_ref = reference_harmonics(res.system, p, pk.f_hz, res.layout.nh, cap)[0]
            ref = timed_build(nh_ref, auto_nt(nh_ref, nt_multiple)) if nh_ref > res.layout.nh else None
            est = estimate_truncation(res, p, pk, reference=ref, cap=cap)
        else:
            est, ref = estimate(res, p, pk, cap)
        steps.append({"nh": res.layout.nh, "nt": res.layout.nt,
                      "harmonics": list(res.layout.harmonics), "peak_amp_m": pk.value,
                      "peak_freq_hz": pk.f_hz, "status": br.status,
                      "truncation_error_est": est.rel_err, "truncation_harmonic": est.harmonic,
                      "reference_nh": est.reference_nh if est.reference else None,
                      "trace_s": br.wall_s, "estimate_s": time.perf_counter() - te})
        if progress:
            progress(f"Nh = {res.layout.nh}: peak {pk.value:.6g} at {pk.f_hz:.4f} Hz, "
                     f"truncation estimate {est.rel_err:+.2%} (reference Nh = "
                     f"{est.reference_nh if est.reference else '-'})")
        if abs(est.rel_err) <= tol or not est.converged or est.reference_nh <= res.layout.nh:
            break
        if ref is None:
            ref = timed_build(est.reference_nh, auto_nt(est.reference_nh, nt_multiple))
        # not met: the next set is this estimate's reference set (its residual is built),
        # started from the first point of this trace, padded
        x0 = transfer(br.X[0], res.layout, ref.layout)
        res = ref
    return HarmonicSelection(br, res, est, steps, tol, build_s, time.perf_counter() - t0)
