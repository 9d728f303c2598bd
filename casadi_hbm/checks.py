"""One frequency response of the bladed disk as ``casadi-hbm frf`` computes it, and the two
a-posteriori checks of a harmonic-balance result:

- :func:`run_frf`: build the residual of the Table 1 disk (compiled by the one "auto" rule,
  :func:`casadi_hbm.residual_cache.compiles`) and trace one response with the default records
  (and, on request, Floquet stability);
- :func:`frf_truncation`: the a-posteriori truncation estimate at the traced peak
  (:mod:`casadi_hbm.truncation`: the peak re-solved with the reference set of harmonics chosen
  from the bonded system's highest natural frequency), reported by ``frf`` with every
  response; :func:`truncation_check` is its older dict form (``frf --check``);
- ``run_frf(..., nh="auto")``: the harmonic set chosen adaptively until that estimate is below a
  tolerance (``frf --nh auto``);
- :func:`verify`: the harmonic balance (cyclic model) against a time integration of the full
  30-sector disk (``casadi-hbm verify``).

The command line only parses its flags, calls these and prints their results.
"""
from __future__ import annotations

import time
from dataclasses import replace

import numpy as np

from .bladed_disk import F_RANGE_HZ, BladedDisk
from .continuation import (ContinuationOptions, TraceInterrupted, check_frequency_range,
                           trace_frf)
from .harmonics import auto_nt
from .records import default_records
from .residual import HBMResidual
from .residual_cache import build_residual, cached_residual
from .stability import stability_record
from .timesim import TimeOptions, compare
from .truncation import (DEFAULT_TOL, NH_REFERENCE_CAP, estimate_truncation,
                         reference_harmonics, select_harmonics)
from .results import Peak


def run_frf(disk: BladedDisk, model="cyclic", nh=7, nt=None, fmin=F_RANGE_HZ[0],
            fmax=F_RANGE_HZ[1], solver="pseudo", options=None, stability=False, compile=False,
            check_units=True, names=("fmin", "fmax"), tol=DEFAULT_TOL, progress=None,
            harmonics=None):
    """Build the residual and trace one frequency response of the bladed disk from ``fmin`` to
    ``fmax`` (Hz); returns (branch, residual, build_s), the branch of an interrupted trace too
    (status "interrupted").  ``compile``: True, False, or "auto" (the rule of
    :func:`casadi_hbm.residual_cache.compiles`: generated C when the model has more than one
    contact, if a compiler works).  ``check_units``: refuse a range that is plainly rad/s
    (``check_frequency_range``, its error naming the range by ``names``).  ``nt`` None: the
    rule of :func:`casadi_hbm.harmonics.auto_nt` with the disk's ``nt_multiple()``.
    ``harmonics``: a harmonic set (e.g. ``parse_harmonics("odd:31")``) instead of 0..``nh``.

    ``nh="auto"``: the harmonic set is chosen adaptively
    (:func:`casadi_hbm.truncation.select_harmonics`, from Nh = 7, each set's Nt at least
    ``nt`` and :func:`casadi_hbm.harmonics.auto_nt` with the disk's multiple) until the truncation
    estimate at the peak is below ``tol`` (relative); the branch's ``meta`` then holds
    ``harmonic_selection`` (the tolerance, whether it was met, one row per set tried) and
    ``truncation`` (the selected set's estimate, :meth:`TruncationEstimate.as_dict`); build_s
    is the time spent building residuals.  ``progress``: None or a callable taking one line per
    set."""
    if nh == "auto":
        if harmonics is not None:
            raise ValueError("harmonics cannot be given with nh='auto' (the estimate chooses "
                             "the set)")
        return _run_frf_auto(disk, model, nt, fmin, fmax, solver, options, stability, compile,
                             check_units, names, tol, progress)
    if harmonics is not None:
        nh = None
    if nt is None:
        nt = auto_nt(max(harmonics) if harmonics is not None else nh, disk.nt_multiple())
    t0 = time.perf_counter()
    res = build_residual(disk.system(model), nh, nt, compile=compile, harmonics=harmonics)
    build = time.perf_counter() - t0
    recs = default_records(res) + ([stability_record(res)] if stability else [])
    if check_units:
        check_frequency_range(res, res.system.p(), fmin, fmax, names=names)
    try:
        br = trace_frf(res, res.system.p(), fmin, fmax, solver=solver, options=options,
                       records=recs, check_units=False)
    except TraceInterrupted as e:
        br = e.branch
    return br, res, build


class _Stop(Exception):
    """An interrupted or empty trace inside the adaptive selection (carries the branch)."""

    def __init__(self, branch):
        super().__init__(branch.message)
        self.branch = branch


def _run_frf_auto(disk, model, nt, fmin, fmax, solver, options, stability, compile,
                  check_units, names, tol, progress):
    system = disk.system(model)
    if check_units:
        check_frequency_range(HBMResidual(system, nh=1, nt=8), system.p(), fmin, fmax,
                              names=names)

    def build(n, t):
        return build_residual(system, n, max(t, nt or 0), compile=compile)

    def trace(res, x0):
        recs = default_records(res) + ([stability_record(res)] if stability else [])
        try:
            br = trace_frf(res, res.system.p(), fmin, fmax, solver=solver, options=options,
                           records=recs, check_units=False, x0=x0)
        except TraceInterrupted as e:
            raise _Stop(e.branch) from None
        if not br.n_points:
            raise _Stop(br)
        return br

    if model == "full" and not disk.is_mistuned:
        estimate = _cyclic_proxy_estimator(_loads_neutral(disk), compile)
    else:
        estimate = None
    try:
        sel = select_harmonics(trace, build, system.p(), tol=tol, progress=progress,
                               estimate=estimate, nt_multiple=disk.nt_multiple())
    except _Stop as e:
        return e.branch, None, float("nan")
    br = sel.branch
    br.meta["harmonic_selection"] = {"tol": sel.tol, "met": sel.met, "steps": sel.steps,
                                     "wall_s": sel.wall_s}
    br.meta["truncation"] = sel.estimate.as_dict()
    return br, sel.residual, sel.build_s


def _sector0(X, cyclic):
    """The one-sector coefficients of a tuned full-model solution (sector 0 is the cyclic
    model's reference sector, :meth:`BladedDisk.expand_cyclic`), in the layout of ``cyclic``."""
    return np.asarray(X, dtype=float)[:cyclic.nx]


def _cyclic_proxy_estimator(disk, compile):
    """The truncation estimate of a tuned full-model response computed on the cyclic model
    (exactly equivalent for a tuned disk, Nt a multiple of 30; 30x fewer unknowns): a function
    (residual, p, peak, cap) -> (TruncationEstimate, reference residual or None)."""
    def estimate(res, p, pk, cap):
        nh = res.layout.nh
        cyc, _ = cached_residual(disk, "cyclic", nh, res.layout.nt,
                                 harmonics=res.layout.harmonics)
        pc = cyc.system.p(**res.system.param_dict(p))
        nh_ref = reference_harmonics(cyc.system, pc, pk.f_hz, nh, cap)[0]
        ref = (cached_residual(disk, "cyclic", nh_ref, auto_nt(nh_ref, disk.nt_multiple()))[0]
               if nh_ref > nh else None)
        est = estimate_truncation(cyc, pc, Peak(pk.value, pk.f_hz, _sector0(pk.X, cyc),
                                                pk.omega), reference=ref, cap=cap)
        return est, None
    return estimate


def frf_truncation(disk, model, res, branch, compile=False, cap=NH_REFERENCE_CAP):
    """The truncation estimate (:class:`casadi_hbm.truncation.TruncationEstimate`) of a traced
    bladed-disk response at its peak, as ``frf`` reports it: the reference residual comes from
    this thread's cache (:func:`casadi_hbm.residual_cache.cached_residual`), and a tuned
    full-model response is estimated on the cyclic model (exactly equivalent, 30x cheaper).
    Its ``wall_s`` includes building the reference residual (if it was not cached)."""
    t0 = time.perf_counter()
    est = _frf_truncation(disk, model, res, branch, compile, cap)
    return replace(est, wall_s=time.perf_counter() - t0)


def _loads_neutral(disk):
    """The disk with the default loads: N0, A0 and E0 are symbolic parameters of a residual (the
    branch's own values go in through p), so one cached reference serves every load."""
    return replace(disk, n0=BladedDisk.n0, a0=BladedDisk.a0, e0=BladedDisk.e0)


def _frf_truncation(disk, model, res, branch, compile, cap):
    disk = _loads_neutral(disk)
    pk = branch.peak("tip_amp_m")
    p = res.system.p() if branch.meta.get("p") is None else res.system.p(**branch.meta["p"])
    if model == "full" and not disk.is_mistuned:
        return _cyclic_proxy_estimator(disk, compile)(res, p, pk, cap)[0]
    nh = res.layout.nh
    nh_ref = reference_harmonics(res.system, p, pk.f_hz, nh, cap)[0]
    ref = (cached_residual(disk, model, nh_ref, auto_nt(nh_ref, disk.nt_multiple()), compile=compile)[0]
           if nh_ref > nh else None)
    return estimate_truncation(res, p, pk, reference=ref, cap=cap)


def truncation_check(disk, model, res, branch, nh_check=None):
    """A-posteriori harmonic-truncation check of a traced response (the dict form of
    :func:`frf_truncation`, kept for ``frf --check``): the peak is re-solved with ``nh_check``
    harmonics (default: the reference set of :mod:`casadi_hbm.truncation`, Nh = 33 for the Table
    1 disk, whose stick-slip transitions excite the root-disk modes at 8.5-15.4 kHz) by Newton
    from the padded solution, and the relative change of the response measure is reported: a
    dict with ``check_nh``, ``check_peak_amp_m``, ``truncation_rel_err`` (NaN if Newton failed)
    and ``check_converged``."""
    if nh_check is None:
        est = frf_truncation(disk, model, res, branch)
    else:
        pk = branch.peak("tip_amp_m")
        ref = HBMResidual(disk.system(model), nh=nh_check, nt=auto_nt(nh_check, disk.nt_multiple()))
        p = res.system.p(**branch.meta["p"]) if branch.meta.get("p") else res.system.p()
        est = estimate_truncation(res, p, pk, reference=ref)
    return {"check_nh": est.reference_nh if est.reference else None,
            "check_peak_amp_m": est.ref_amp, "truncation_rel_err": est.rel_err,
            "check_converged": est.converged}


VERIFY_CASES = ((600.0, 0.0), (1100.0, 0.0), (3000.0, 0.0), (1100.0, 500.0))
"""(N0, A0) of the verification, N."""


def verify(quick=False, nh_list=(7, 33), steps_per_period=None, df_hz=1.0, progress=None):
    """HBM (cyclic model) against a time integration of the FULL model (timesim.py) at the
    Nh = 7 peak and +-df_hz around it, for N0 = 600, 1100, 3000 N and (1100 N, A0 = 500 N);
    ``quick``: the 1100 N peak only, 512 steps per period.  ``progress``: None or a callable
    taking a one-line message per case.  Returns plain data (the --json output): the largest
    |relative error| of the first Nh and of each Nh, the steps per period, one row per case and
    frequency, and the wall time."""
    t0 = time.perf_counter()
    disk = BladedDisk()
    full = disk.system("full")
    cases = VERIFY_CASES[1:2] if quick else VERIFY_CASES
    steps = steps_per_period or (512 if quick else 2048)
    opts = TimeOptions(steps_per_period=steps)
    res = {nh: HBMResidual(disk.system("cyclic"), nh=nh, nt=max(256, 16 * nh)) for nh in nh_list}
    rows = []
    for i, (n0, a0) in enumerate(cases):
        if progress:
            progress(f"case {i + 1}/{len(cases)}: N0 = {n0:g} N, A0 = {a0:g} N (HBM trace, "
                     f"then {len(nh_list)} x time integration of the full disk)")
        r7 = res[nh_list[0]]
        p = r7.system.p(N0=n0, A0=a0)
        br = trace_frf(r7, p, *F_RANGE_HZ, options=ContinuationOptions(progress=False))
        f_pk = br.peak("tip_amp_m")[1]
        freqs = [f_pk] if quick else [f_pk - df_hz, f_pk, f_pk + df_hz]
        ref = None
        for nh in nh_list:
            r = res[nh]
            out = compare(full, r, r.system.p(N0=n0, A0=a0), freqs, options=opts,
                          expand=lambda X, nh=nh: disk.expand_cyclic(X, nh), reference=ref)
            ref = ref or [o["time_result"] for o in out]
            for o in out:
                rows.append({"n0": n0, "a0": a0, "nh": nh, "freq_hz": o["freq_hz"],
                             "hbm_amp_m": o["hbm_amp_m"], "time_amp_m": o["time_amp_m"],
                             "rel_err": o["rel_err"], "time_status": o["time_status"]})
    by_nh = {str(nh): max(abs(r["rel_err"]) for r in rows if r["nh"] == nh) for nh in nh_list}
    return {"max_rel_err": by_nh[str(nh_list[0])], "max_rel_err_by_nh": by_nh,
            "steps_per_period": steps, "cases": rows, "wall_s": time.perf_counter() - t0}
