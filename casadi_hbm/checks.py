"""One frequency response of the bladed disk as ``casadi-hbm frf`` computes it, and the two
a-posteriori checks of a harmonic-balance result:

- :func:`run_frf`: build the residual of the Table 1 disk (compiled by the one "auto" rule,
  :func:`casadi_hbm.residual_cache.compiles`) and trace one response with the default records
  (and, on request, Floquet stability);
- :func:`truncation_check`: the harmonic-truncation error at the traced peak (the peak re-solved
  with many more harmonics);
- :func:`verify`: the harmonic balance (cyclic model) against a time integration of the full
  30-sector disk (``casadi-hbm verify``).

The command line only parses its flags, calls these and prints their results.
"""
from __future__ import annotations

import time

import numpy as np

from .bladed_disk import F_RANGE_HZ, BladedDisk
from .continuation import (ContinuationOptions, TraceInterrupted, check_frequency_range,
                           trace_frf)
from .harmonics import auto_nt, transfer
from .records import default_records, max_amplitude
from .residual import HBMResidual
from .residual_cache import build_residual
from .solve import solve_at
from .stability import stability_record
from .timesim import TimeOptions, compare


def run_frf(disk: BladedDisk, model="cyclic", nh=7, nt=None, fmin=F_RANGE_HZ[0],
            fmax=F_RANGE_HZ[1], solver="pseudo", options=None, stability=False, compile=False,
            check_units=True, names=("fmin", "fmax")):
    """Build the residual and trace one frequency response of the bladed disk from ``fmin`` to
    ``fmax`` (Hz); returns (branch, residual, build_s), the branch of an interrupted trace too
    (status "interrupted").  ``compile``: True, False, or "auto" (the rule of
    :func:`casadi_hbm.residual_cache.compiles`: generated C when the model has more than one
    contact, if a compiler works).  ``check_units``: refuse a range that is plainly rad/s
    (``check_frequency_range``, its error naming the range by ``names``).  ``nt`` None: the
    rule of :func:`casadi_hbm.harmonics.auto_nt` with the disk's ``nt_multiple()``."""
    if nt is None:
        nt = auto_nt(nh, disk.nt_multiple())
    t0 = time.perf_counter()
    res = build_residual(disk.system(model), nh, nt, compile=compile)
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


def truncation_check(disk, model, res, branch, nh_check=None):
    """A-posteriori harmonic-truncation check of a traced response: the peak is re-solved with
    ``nh_check`` harmonics (default max(33, 4 Nh + 5): for the Table 1 disk the stick-slip
    transitions excite the root-disk modes at 8.5-15.4 kHz, harmonics up to ~28, and the time
    integration agrees within 0.5 % from Nh = 31 on) by Newton from the padded solution, and
    the relative change of the response measure is reported: a dict with ``check_nh``,
    ``check_peak_amp_m``, ``truncation_rel_err`` (NaN if Newton failed) and
    ``check_converged``."""
    nh = res.layout.nh
    nh_check = nh_check or max(33, 4 * nh + 5)
    amp, f_pk, X, w = branch.peak("tip_amp_m")
    hi = HBMResidual(disk.system(model), nh=nh_check, nt=max(256, 16 * nh_check))
    sol = solve_at(hi, w, res.system.p(), x0=transfer(X, res.layout, hi.layout))
    amp_hi = float(max_amplitude(hi, "tip")(sol.x, w, hi.system.p())) if sol.success else float("nan")
    return {"check_nh": nh_check, "check_peak_amp_m": amp_hi,
            "truncation_rel_err": amp / amp_hi - 1.0 if sol.success else float("nan"),
            "check_converged": bool(sol.success)}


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
