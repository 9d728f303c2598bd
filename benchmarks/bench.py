"""Performance benchmark of casadi_hbm (not a test): where the time of a frequency response goes.

Problem: the Table 1 bladed disk, N0 = 1100 N, Nh = 7, Nt = 256, 545-556 Hz, full model
(30 sectors, 120 DOFs) and cyclic one-sector model, CasADi virtual machine (VM) and generated C.

Sections (all ratios are measured in the same run):
  1. wall time: build (HBMResidual construction), compile (first run into a fresh temporary cache
     directory; cached run = a second HBMResidual(...).compile(directory=same)), solve
     (trace_frf and peak refinement separately), points, Newton iterations, R+J evaluations.
  2. evaluation rates: ``res.evaluate`` at a converged resonant solution, compiled vs VM; one
     contact (``res.contact_forces`` of the cyclic model) compiled vs VM vs a plain numpy AFT
     written here (inverse DFT, Python loop over the time samples for the Jenkins march with its
     tangent, DFT), checked against ``contact_forces`` to 1e-10, with the multiply-add count and
     the achieved rate.
  3. cost against Nh, Nt and the number of sectors (VM unless --compile-scaling): table, CSV and
     a log-log PNG.
  4. peak memory of the full-model run (child process: ru_maxrss, and tracemalloc for Python
     allocations).
  5. pyHarm (``pyharm-os``, optional): the same full-model problem, if it is importable.
  6. cost against Nh (Nh = 7, 15, 31, 63; Nt = auto_nt, a multiple of 30), cyclic and full model:
     build, compile, R+J per evaluation, start, points, Newton iterations, factorisations, trace,
     peak, stability at a few points; the cost exponents in Nh; the accuracy of Nt = 4 (Nh + 1);
     the plain-numpy and pyHarm peers per Nh.  ``--nh-cost``: this section only.
  targets (``--targets``): issue 14's five targets, measured vs limit.

Timings are the median of several repeats (the machine is shared and noisy).

    python benchmarks/bench.py [--out out/bench] [--quick] [--no-compile]
                                            [--compile-scaling] [--no-pyharm]
                                            [--nh-cost] [--targets] [--nh-table 7,15,31,63]
"""
from __future__ import annotations

import argparse
import contextlib
import csv
import dataclasses
import io
import json
import os
import platform
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def _early_blas_threads(argv):
    """--blas-threads N must act before numpy loads OpenBLAS: set the environment here."""
    for i, a in enumerate(argv):
        v = a.split("=", 1)[1] if a.startswith("--blas-threads=") else (
            argv[i + 1] if a == "--blas-threads" and i + 1 < len(argv) else None)
        if v is not None:       # the library's own setting too (it limits inside its calls)
            for k in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS",
                      "CASADI_HBM_BLAS_THREADS"):
                os.environ[k] = v


_early_blas_threads(sys.argv[1:])

import numpy as np  # noqa: E402
import scipy.sparse as sp_  # noqa: E402
import casadi as ca  # noqa: E402

import casadi_hbm as ch  # noqa: E402
from casadi_hbm.codegen import (DEFAULT_FLAGS, BufferedCall, compile_function,  # noqa: E402
                                compiler_version, find_compiler)
from casadi_hbm.continuation import bordered_factor  # noqa: E402
from casadi_hbm.harmonics import transfer  # noqa: E402
from casadi_hbm.records import default_records  # noqa: E402
from casadi_hbm.laws import (get_law, kernel_function, march_function, normal_load,  # noqa: E402
                             slip_limit)
from casadi_hbm.solve import DENSE_UNKNOWNS  # noqa: E402

N0 = 1100.0
NH, NT = 7, 256
F_RANGE = (545.0, 556.0)
N_SECTORS = 30
OPTS = ch.ContinuationOptions(progress=False, condense=False)   # uncondensed unless asked (1b)


# ------------------------------------------------------------------------------------------
# small helpers
# ------------------------------------------------------------------------------------------
def now():
    return time.perf_counter()


def median_time(fn, repeats=5, min_time=0.2, max_number=10000):
    """Median over ``repeats`` of the per-call time of fn(), each repeat calling it ``number``
    times, ``number`` chosen so that one repeat lasts about ``min_time``."""
    t0 = now()
    fn()
    one = max(now() - t0, 1e-7)
    number = int(np.clip(min_time / one, 1, max_number))
    out = []
    for _ in range(repeats):
        t0 = now()
        for _ in range(number):
            fn()
        out.append((now() - t0) / number)
    return float(np.median(out))


def fmt_t(s):
    if s != s:                      # nan
        return "n/a"
    if s >= 1:
        return f"{s:.2f} s"
    if s >= 1e-3:
        return f"{s * 1e3:.2f} ms"
    return f"{s * 1e6:.1f} us"


def table(rows, cols, title=None):
    """Print rows (list of dicts) as a fixed-width table; cols = [(key, header, fmt)]."""
    if title:
        print(title)
    cells = [[h for _, h, _ in cols]]
    for r in rows:
        line = []
        for k, _, f in cols:
            v = r.get(k, "")
            line.append("-" if v is None or (isinstance(v, str) and v == "") else
                        f(v) if callable(f) else f.format(v))
        cells.append(line)
    w = [max(len(c[i]) for c in cells) for i in range(len(cols))]
    for j, c in enumerate(cells):
        print("  " + "  ".join(s.rjust(w[i]) for i, s in enumerate(c)))
        if j == 0:
            print("  " + "  ".join("-" * w[i] for i in range(len(cols))))


def write_csv(path, rows):
    keys = []
    for r in rows:
        for k in r:
            if k not in keys:
                keys.append(k)
    with open(path, "w", newline="") as fh:
        wr = csv.DictWriter(fh, fieldnames=keys)
        wr.writeheader()
        for r in rows:
            wr.writerow(r)


class EvalTimer:
    """Times the R+J evaluations of one residual: while active, the instance's public
    ``evaluate`` (the residual contract every solver calls) is wrapped on this instance only.
    The counts of a trace come from its ``Branch.counters``; this counts the peak refinement,
    which reports none."""

    def __init__(self, res):
        self.res, self.f, self.n, self.t = res, res.evaluate, 0, 0.0
        res.evaluate = self

    def __call__(self, *a):
        t0 = now()
        try:
            return self.f(*a)
        finally:
            self.n += 1
            self.t += now() - t0

    def take(self):
        out = (self.n, self.t)
        self.n, self.t = 0, 0.0
        return out

    def close(self):
        del self.res.__dict__["evaluate"]


def bordered_args(res, X, w, p):
    """(R, (J, J_omega), border row) of one continuation iteration at (X, w): J dense when
    small, as the continuation's corrector has it."""
    R, J, Jw = res.evaluate(X, w, p)
    if sp_.issparse(J) and J.shape[0] + 1 <= DENSE_UNKNOWNS:
        J = J.toarray()
    return R, (J, Jw), np.ones(res.nx + 1) / np.sqrt(res.nx + 1)


def lin_share(res, X, w, p, trace_s, factorizations, rj_s, rj_n, repeats):
    """Estimated share of a trace's wall time ``trace_s`` in its ``factorizations`` linear
    solves: one bordered factorisation and solve (``continuation.bordered_factor``, the
    continuation's own) and one R+J evaluation are timed at (X, w) in alternation, and their
    ratio (median over ``repeats`` rounds, so that the machine's load cancels) times the
    trace's own time per R+J evaluation (``rj_s / rj_n``) is the time of one factorisation."""
    R, Jy, row = bordered_args(res, X, w, p)
    rhs = np.append(R, 0.0)
    ratio = []
    for _ in range(max(repeats, 3)):
        t_f = median_time(lambda: bordered_factor(Jy, row)(rhs), repeats=1, min_time=0.03,
                          max_number=50)
        t_e = median_time(lambda: res.evaluate(X, w, p), repeats=1, min_time=0.03,
                          max_number=50)
        ratio.append(t_f / t_e)
    return factorizations * float(np.median(ratio)) * rj_s / max(rj_n, 1) / trace_s


def disk(nb=N_SECTORS):
    return ch.BladedDisk(n_sectors=nb, n0=N0)


def f_range_for(nb):
    """545-556 Hz for 30 sectors; for another Nb the same window around its own ND1 resonance
    (frictionless - 4.07 Hz .. bonded + 4.24 Hz), so every branch crosses its resonance."""
    if nb == N_SECTORS:
        return F_RANGE
    m30, m = disk(N_SECTORS).modes(), disk(nb).modes()
    lo = F_RANGE[0] - m30["frictionless_hz"][1]
    hi = F_RANGE[1] - m30["bonded_hz"][1]
    return (round(m["frictionless_hz"][1] + lo, 2), round(m["bonded_hz"][1] + hi, 2))


def pad_x(X, ndof, nh_from, nh_to):
    """Coefficients of one Nh in the layout of another (truncated or zero-padded)."""
    Xr = np.asarray(X).reshape(ndof, 2 * nh_from + 1)
    out = np.zeros((ndof, 2 * nh_to + 1))
    m = min(Xr.shape[1], out.shape[1])
    out[:, :m] = Xr[:, :m]
    return out.ravel()


# ------------------------------------------------------------------------------------------
# 1. the frequency response, split into build / compile / trace / peak
# ------------------------------------------------------------------------------------------
def frf_run(res, p, repeats, f_range=F_RANGE, records=None, fact_repeats=3):
    """Trace + peak refinement ``repeats`` times; medians (times and the share of R+J) and the
    counts of the last run: the trace's R+J evaluations and factorisations from its
    ``Branch.counters``, the peak refinement's R+J evaluations by :class:`EvalTimer` (it
    reports no counters).  The linear solves' share of the last trace is estimated by
    :func:`lin_share` at the refined peak.  ``res`` is solved as given: a CondensedResidual
    condensed, an HBMResidual uncondensed."""
    tim = EvalTimer(res)
    opts = dataclasses.replace(OPTS, condense=bool(getattr(res, "condensed", False)))
    tt, tp, sh = [], [], []
    try:
        for _ in range(repeats):
            t0 = now()
            br = ch.trace_frf(res, p, *f_range, options=opts, records=records)
            tt.append(now() - t0)
            n_timed, t_rj = tim.take()
            t0 = now()
            amp, f_pk, X_pk, w_pk = br.peak("tip_amp_m")
            tp.append(now() - t0)
            n_peak, tp_rj = tim.take()
            sh.append((t_rj / tt[-1], tp_rj / tp[-1]))
    finally:
        tim.close()
    cnt = br.counters
    if n_timed != cnt["residual_evaluations"]:
        print(f"  note: {n_timed} timed R+J evaluations, the branch counts "
              f"{cnt['residual_evaluations']}")
    sh = np.median(np.array(sh), axis=0)
    trace_s = float(np.median(tt))
    lin = lin_share(res, res.reduce(X_pk), w_pk, p, tt[-1], cnt["factorizations"], t_rj,
                    n_timed, fact_repeats)
    return {"trace_s": trace_s, "peak_s": float(np.median(tp)),
            "trace_all_s": tt, "peak_all_s": tp, "status": br.status,
            "points": br.n_points, "newton": int(np.sum(br.newton_iterations)),
            "rj_trace": cnt["residual_evaluations"], "rj_peak": n_peak,
            "lin_trace": cnt["factorizations"], "lin_peak": None,
            "rj_share_trace": sh[0], "lin_share_trace": lin,
            "rj_share_peak": sh[1], "lin_share_peak": None, "peak_amp_m": amp, "peak_hz": f_pk,
            "X_peak": X_pk, "omega_peak": w_pk, "branch": br}


def section_frf(args, cache_dir):
    print("\n" + "=" * 100)
    print(f"1. FREQUENCY RESPONSE  N0 = {N0:g} N, Nh = {NH}, Nt = {NT}, {F_RANGE[0]:g}-{F_RANGE[1]:g} Hz,"
          f" Table 1 disk, {N_SECTORS} sectors (median of {args.repeats} repeats of trace/peak for the full model, "
          f"{args.repeats_small} for the cyclic)")
    print("=" * 100)
    rows, keep = [], {}
    for model in ("full", "cyclic"):
        sysm = disk().system(model)
        p = sysm.p()
        tb = []
        for _ in range(max(args.repeats, 2)):
            t0 = now()
            res = ch.HBMResidual(sysm, nh=NH, nt=NT)
            tb.append(now() - t0)
        build = float(np.median(tb))
        reps = args.repeats if model == "full" else args.repeats_small
        r = frf_run(res, p, reps)
        ndof = sysm.ndof
        rows.append(dict(model=model, ndof=ndof, nx=res.nx, mode="VM", build_s=build,
                         compile_s=float("nan"), cached_s=float("nan"), **{k: r[k] for k in (
                             "trace_s", "peak_s", "points", "newton", "rj_trace", "rj_peak",
                             "peak_amp_m", "peak_hz", "status", "rj_share_trace", "lin_share_trace",
                             "rj_share_peak", "lin_share_peak", "lin_trace", "lin_peak")}))
        keep[(model, "VM")] = (res, p, r)
        if args.no_compile:
            continue
        t0 = now()
        resc = ch.HBMResidual(sysm, nh=NH, nt=NT)
        tbc = now() - t0
        t0 = now()
        resc.compile(directory=cache_dir)
        tc = now() - t0
        info = dict(resc.compile_info)
        if not info["compiled"]:
            print(f"  [{model}] compilation failed or no compiler: {info}; compiled rows skipped")
            continue
        res2 = ch.HBMResidual(sysm, nh=NH, nt=NT)
        t0 = now()
        res2.compile(directory=cache_dir)
        tcached = now() - t0
        assert res2.compile_info["cached"], res2.compile_info
        rc = frf_run(resc, p, reps)
        rows.append(dict(model=model, ndof=ndof, nx=resc.nx, mode="compiled", build_s=tbc,
                         compile_s=tc, cached_s=tcached, **{k: rc[k] for k in (
                             "trace_s", "peak_s", "points", "newton", "rj_trace", "rj_peak",
                             "peak_amp_m", "peak_hz", "status", "rj_share_trace", "lin_share_trace",
                             "rj_share_peak", "lin_share_peak", "lin_trace", "lin_peak")}))
        keep[(model, "compiled")] = (resc, p, rc)
        print(f"  [{model}] compiled {Path(info['path']).name} in {info['compile_s']:.1f} s "
              f"(flags {' '.join(DEFAULT_FLAGS)}); cached load {tcached:.3f} s")
    for r in rows:
        r["total_s"] = r["build_s"] + (0 if r["compile_s"] != r["compile_s"] else r["compile_s"]) \
            + r["trace_s"] + r["peak_s"]
        r["per_point_ms"] = 1e3 * r["trace_s"] / max(r["points"], 1)
    table(rows, [("model", "model", "{}"), ("ndof", "DOFs", "{}"), ("nx", "unknowns", "{}"),
                 ("mode", "eval", "{}"), ("build_s", "build", fmt_t),
                 ("compile_s", "compile(fresh)", fmt_t), ("cached_s", "compile(cached)", fmt_t),
                 ("trace_s", "trace_frf", fmt_t), ("peak_s", "peak refine", fmt_t),
                 ("total_s", "total(1st run)", fmt_t), ("points", "points", "{}"),
                 ("newton", "Newton its", "{}"), ("rj_trace", "R+J evals trace", "{}"),
                 ("rj_peak", "R+J evals peak", "{}"), ("per_point_ms", "ms/point", "{:.1f}"),
                 ("peak_hz", "peak Hz", "{:.4f}"), ("peak_amp_m", "peak tip amp (mm)",
                                                   lambda v: f"{1e3 * v:.6f}"),
                 ("status", "status", "{}")])
    table(rows, [("model", "model", "{}"), ("mode", "eval", "{}"),
                 ("rj_share_trace", "trace: R+J", "{:.0%}"), ("lin_trace", "lin.solves", "{}"),
                 ("lin_share_trace", "lin.solve", "{:.0%}"),
                 ("rj_share_peak", "peak: R+J", "{:.0%}"), ("lin_peak", "lin.solves", "{}"),
                 ("lin_share_peak", "lin.solve", "{:.0%}")],
          title="  where the solve time goes (share of wall time in R+J evaluations, timed, and in the "
                "linear solves -- bordered LU / Newton LU: the branch's factorisation count x one "
                "factorisation timed at the peak, estimated; the rest is predictor, records, "
                "Python; the peak refinement reports no factorisation count):")
    print("  condensation onto the contact DOFs: section 1b")
    ratios = {}
    for model in ("full", "cyclic"):
        if (model, "compiled") in keep:
            v, c = keep[(model, "VM")][2], keep[(model, "compiled")][2]
            ratios[f"{model} trace VM/compiled"] = v["trace_s"] / c["trace_s"]
            ratios[f"{model} peak VM/compiled"] = v["peak_s"] / c["peak_s"]
            dA = abs(v["peak_amp_m"] - c["peak_amp_m"]) / v["peak_amp_m"]
            print(f"  [{model}] VM vs compiled peak amplitude: relative difference {dA:.1e}")
    v_f, v_c = keep[("full", "VM")][2], keep[("cyclic", "VM")][2]
    ratios["trace full/cyclic (VM)"] = v_f["trace_s"] / v_c["trace_s"]
    print(f"  full vs cyclic peak amplitude (VM): relative difference "
          f"{abs(v_f['peak_amp_m'] - v_c['peak_amp_m']) / v_c['peak_amp_m']:.1e} "
          f"(Nt = {NT} is not a multiple of {N_SECTORS}: AFT discretisation difference expected)")
    for k, v in ratios.items():
        print(f"  ratio {k:30s} {v:6.2f}")
    return rows, keep, ratios


# ------------------------------------------------------------------------------------------
# 1b. condensation onto the contact coordinates
# ------------------------------------------------------------------------------------------
class _Rotated:
    """Tip-amplitude record of a system written in coordinates q with x = Q q."""

    def __init__(self, res, Q, tips):
        self.layout, self.Q, self.n = res.layout, Q, Q.shape[0]
        self.system = type("S", (), {"dof_groups": {"tip": list(tips)}})()

    def reshape(self, X):
        return self.Q @ np.asarray(X).reshape(self.n, -1)


def dense_disk(nb=N_SECTORS, seed=0):
    """The Table 1 full model written in dense coordinates x = Q q (Q a random orthogonal
    matrix): the same physics with dense M, C, K, a stand-in for a reduced finite-element model
    (a Craig-Bampton superelement is dense).  Returns (system, Q, tip DOFs)."""
    sysm = disk(nb).system("full")
    Q = np.linalg.qr(np.random.default_rng(seed).standard_normal((sysm.ndof,) * 2))[0]
    rot = lambda A: Q.T @ A.toarray() @ Q  # noqa: E731
    contacts = [ch.Contact(b=Q.T @ c.b, kx=c.kx, mu=c.mu, n0=c.n0, a0=c.a0, phase=c.phase)
                for c in sysm.contacts]
    forcing = [ch.Forcing(harmonic=f.harmonic, cos_amp=Q.T @ f.cos_amp,
                          sin_amp=None if f.sin_amp is None else Q.T @ f.sin_amp, scale=f.scale)
               for f in sysm.forcing]
    dense = ch.MechanicalSystem(M=rot(sysm.M), C=rot(sysm.C), K=rot(sysm.K), contacts=contacts,
                                forcing=forcing, params=sysm.params, name="bladed_disk_dense")
    return dense, Q, sysm.dof_groups["tip"]


def _iteration_ms(res, X, w, p, repeats):
    """One Newton iteration of the continuation at a new frequency: R+J (with the condensed
    residual's per-frequency receptance) and one bordered factorisation and solve (ms)."""
    row = bordered_args(res, X, w, p)[2]
    k = [0]

    def one():      # a new frequency each call: the condensed per-frequency work is included
        k[0] += 1
        R, Jy, _ = bordered_args(res, X, w * (1 + 1e-13 * k[0]), p)
        bordered_factor(Jy, row)(np.append(R, 0.0))
    return 1e3 * median_time(one, repeats=repeats, min_time=0.05, max_number=20)


def section_condense(args, keep, cache_dir):
    from casadi_hbm.condense import CondensedResidual, condense
    print("\n" + "=" * 100)
    print("1b. CONDENSATION onto the contact coordinates (condense.py; same problem as section 1, "
          "compiled march if available)")
    print("=" * 100)
    mode = "VM" if args.no_compile else "compiled"
    rows, ratios = [], {}
    cases = [(m, keep.get((m, mode), keep.get((m, "VM")))) for m in ("cyclic", "full")]
    dsys, Q, tips = dense_disk()
    t0 = now()
    dres = ch.HBMResidual(dsys, nh=NH, nt=NT)
    if not args.no_compile:
        dres.compile(directory=cache_dir)
    print(f"  dense-coordinates disk: build {now() - t0:.2f} s; auto rule -> "
          f"{'condensed' if getattr(condense(dres), 'condensed', False) else 'uncondensed'}")
    for model, (res, p, r_full) in cases:
        t0 = now()
        cres = CondensedResidual(res)
        t_c = now() - t0
        auto = "condensed" if getattr(condense(res), "condensed", False) else "uncondensed"
        reps = args.repeats if model == "full" else args.repeats_small
        rc = frf_run(cres, p, reps)
        X = r_full["X_peak"]
        w = r_full["omega_peak"]
        it_u = _iteration_ms(res, X, w, p, args.rate_repeats)
        it_c = _iteration_ms(cres, cres.reduce(X), w, p, args.rate_repeats)
        for name, rr, nx, it, tb in (("uncondensed", r_full, res.nx, it_u, float("nan")),
                                     ("condensed", rc, cres.nx, it_c, t_c)):
            rows.append(dict(model=model, solve=name, auto=auto, unknowns=nx, condense_s=tb,
                             trace_s=rr["trace_s"], peak_s=rr["peak_s"], points=rr["points"],
                             newton=rr["newton"], iter_ms=it, peak_amp_m=rr["peak_amp_m"],
                             peak_hz=rr["peak_hz"], status=rr["status"]))
        ratios[f"{model} trace uncond/cond"] = r_full["trace_s"] / rc["trace_s"]
        ratios[f"{model} iteration uncond/cond"] = it_u / it_c
        print(f"  [{model}] condensed vs uncondensed peak: amplitude {abs(rc['peak_amp_m'] - r_full['peak_amp_m']) / r_full['peak_amp_m']:.1e} relative, "
              f"frequency {abs(rc['peak_hz'] - r_full['peak_hz']):.1e} Hz; receptance {cres.method}")
    # the dense-coordinates disk: condensed trace; uncondensed only one iteration (its sparse
    # LU fills in completely: a trace would take minutes)
    pd = dsys.p()
    t0 = now()
    cd = CondensedResidual(dres)
    t_c = now() - t0
    rec = [ch.max_amplitude(_Rotated(dres, Q, tips), "tip")]
    rd = frf_run(cd, pd, args.repeats, records=rec)
    Xd = cd.expand(rd["branch"].Z[-1], rd["branch"].omega[-1], pd)
    it_c = _iteration_ms(cd, cd.reduce(Xd), rd["branch"].omega[-1], pd, args.rate_repeats)
    it_u = _iteration_ms(dres, Xd, rd["branch"].omega[-1], pd, 1)
    ref = keep.get(("full", mode), keep.get(("full", "VM")))[2]
    rows.append(dict(model="full, dense coords", solve="uncondensed", auto="condensed",
                     unknowns=dres.nx, condense_s=float("nan"), trace_s=float("nan"),
                     peak_s=float("nan"), points=0, newton=0, iter_ms=it_u,
                     peak_amp_m=float("nan"), peak_hz=float("nan"), status="one iteration timed"))
    rows.append(dict(model="full, dense coords", solve="condensed", auto="condensed",
                     unknowns=cd.nx, condense_s=t_c, trace_s=rd["trace_s"], peak_s=rd["peak_s"],
                     points=rd["points"], newton=rd["newton"], iter_ms=it_c,
                     peak_amp_m=rd["peak_amp_m"], peak_hz=rd["peak_hz"], status=rd["status"]))
    ratios["dense-coords iteration uncond/cond"] = it_u / it_c
    print(f"  [dense coords] peak vs the sparse full model: amplitude "
          f"{abs(rd['peak_amp_m'] - ref['peak_amp_m']) / ref['peak_amp_m']:.1e} relative, frequency "
          f"{abs(rd['peak_hz'] - ref['peak_hz']):.1e} Hz (same physics, rotated coordinates)")
    table(rows, [("model", "model", "{}"), ("solve", "solve", "{}"), ("auto", "auto picks", "{}"),
                 ("unknowns", "unknowns", "{}"), ("condense_s", "condense", fmt_t),
                 ("trace_s", "trace_frf", fmt_t), ("peak_s", "peak refine", fmt_t),
                 ("points", "points", "{}"), ("newton", "Newton its", "{}"),
                 ("iter_ms", "ms/iteration", "{:.2f}"),
                 ("peak_amp_m", "peak tip amp (mm)", lambda v: f"{1e3 * v:.6f}"),
                 ("peak_hz", "peak Hz", "{:.4f}"), ("status", "status", "{}")])
    for k, v in ratios.items():
        print(f"  ratio {k:36s} {v:7.2f}")
    return rows, ratios


# ------------------------------------------------------------------------------------------
# 2. evaluation rates and the plain-numpy AFT baseline
# ------------------------------------------------------------------------------------------
def numpy_aft(r, kx, mu, n0, a0, phase, layout, periods=2):
    """Plain numpy AFT of one Jenkins contact with its exact tangent: inverse DFT, a Python loop
    over the time samples (periods*Nt + 1 steps, the force and its row df/dr), DFT.  Same map as
    the residual's Jenkins march (laws.py): the slider starts at the mean X0, the last period is
    kept; the slip limit mu N(theta) is the library's (laws.normal_load, Eq. 19)."""
    E, P, nt = layout.idft, layout.dft, layout.nt
    m = layout.ncoef
    rt = E @ r                                            # inverse DFT: Nt*(2Nh+1)
    a = slip_limit(mu, normal_load(n0, a0, phase, layout.theta))   # Eq. 19, laws.py
    dE = kx * (E - np.roll(E, 1, axis=0))                 # kx*(E_n - E_{n-1}), constant
    e0 = E[0].copy()
    e0[0] -= 1.0
    f = kx * (rt[0] - r[0])
    g = kx * e0
    if abs(f) > a[0]:
        f, g = np.sign(f) * a[0], np.zeros(m)
    fs = np.empty(nt)
    G = np.empty((nt, m))
    keep_from = (periods - 1) * nt
    for k in range(1, periods * nt + 1):                  # the march: 2*(2Nh+1) per step
        n = k % nt
        ft = f + kx * (rt[n] - rt[n - 1])
        if abs(ft) > a[n]:                                # slip (or separation): df/dr = 0
            f = np.sign(ft) * a[n]
            g = np.zeros(m)
        else:                                             # stick: carry the row over
            f = ft
            g = g + dE[n]
        if k > keep_from:
            fs[n] = f
            G[n] = g
    return P @ fs, P @ G                                  # DFT: (2Nh+1)*Nt*(2Nh+2)


def mac_count(nh, nt, periods=2):
    m = 2 * nh + 1
    idft = nt * m
    march = (periods * nt + 1) * m * 2
    proj = m * nt * (m + 1)
    return {"idft": idft, "march": march, "projection": proj, "total": idft + march + proj}


def section_rates(args, keep, cache_dir):
    print("\n" + "=" * 100)
    print("2. EVALUATION RATES (at the converged, refined resonant solution of section 1)")
    print("=" * 100)
    rows = []
    for model in ("full", "cyclic"):
        res_v, p, r = keep[(model, "VM")]
        X, w = r["X_peak"], r["omega_peak"]
        for mode in ("VM", "compiled"):
            if (model, mode) not in keep:
                continue
            res = keep[(model, mode)][0]
            t = median_time(lambda: res.evaluate(X, w, p), repeats=args.rate_repeats)
            tf = median_time(lambda: res.contact_forces(res.Bh @ X, p), repeats=args.rate_repeats)
            nc = len(res.system.contacts)
            rows.append(dict(model=model, mode=mode, contacts=nc, rj_s=t, rj_per_s=1 / t,
                             forces_s=tf, forces_per_contact_s=tf / nc))
    table(rows, [("model", "model", "{}"), ("mode", "eval", "{}"), ("contacts", "contacts", "{}"),
                 ("rj_s", "R+J eval", fmt_t), ("rj_per_s", "R+J evals/s", "{:.0f}"),
                 ("forces_s", "contact_forces", fmt_t),
                 ("forces_per_contact_s", "forces/contact", fmt_t)])
    ratios = {}
    for model in ("full", "cyclic"):
        d = {r["mode"]: r for r in rows if r["model"] == model}
        if "compiled" in d:
            ratios[f"{model} R+J VM/compiled"] = d["VM"]["rj_s"] / d["compiled"]["rj_s"]

    # ---- one contact: compiled vs VM vs plain numpy -------------------------------------
    res_v, p, r = keep[("cyclic", "VM")]
    res_c = keep.get(("cyclic", "compiled"), (None,))[0]
    lay, sysm = res_v.layout, res_v.system
    X = r["X_peak"]
    law = get_law(sysm.contacts[0].law)
    qv = sysm.contact_law_values(p, 0)
    kx, mu, n0, a0, ph = (float(v) for v in qv)
    rcs = (res_v.Bh @ X).reshape(len(sysm.contacts), lay.ncoef)
    rc = rcs[0]
    F_ref, dF_ref = res_v.contact_forces(rcs, p)
    F_np, dF_np = numpy_aft(rc, kx, mu, n0, a0, ph, lay, periods=res_v.periods)
    eF = np.max(np.abs(F_np - F_ref[0])) / np.max(np.abs(F_ref[0]))
    eJ = np.max(np.abs(dF_np - dF_ref[0])) / np.max(np.abs(dF_ref[0]))
    ok = eF <= 1e-10 and eJ <= 1e-10
    mats = {}
    for name, res in (("VM", res_v), ("compiled", res_c)):
        if res is None:
            continue
        Fm, dFm = res.contact_forces(res.Bh @ X, p)
        mats[name] = (np.max(np.abs(Fm - F_ref)) / np.max(np.abs(F_ref)),
                      np.max(np.abs(dFm - dF_ref)) / np.max(np.abs(dF_ref)))
    print(f"\n  one contact (cyclic model, Nh = {lay.nh}, Nt = {lay.nt}, {res_v.periods} periods), at "
          f"the resonant solution:")
    print(f"  plain numpy vs contact_forces: max |dF|/max|F| = {eF:.1e}, max |d(dF/dr)|/max|dF/dr| "
          f"= {eJ:.1e}  -> {'OK (<= 1e-10)' if ok else 'MISMATCH (> 1e-10)'}")
    for k, (a, b) in mats.items():
        print(f"  contact_forces {k:8s} vs VM: F {a:.1e}, dF/dr {b:.1e}")

    macs = mac_count(lay.nh, lay.nt, res_v.periods)
    t_np = median_time(lambda: numpy_aft(rc, kx, mu, n0, a0, ph, lay, periods=res_v.periods),
                       repeats=args.rate_repeats)
    cands = [("plain numpy (Python loop)", t_np)]
    # the same F and dF/dr as one CasADi Function (laws.kernel_function: MX transforms around
    # the SX march) evaluated by CasADi's VM: a plain call, and into buffers
    kern = kernel_function(law, lay, res_v.periods)
    Fk, dFk = (np.asarray(v) for v in kern(rc, qv))
    ek = max(np.max(np.abs(Fk.ravel() - F_ref[0])) / np.max(np.abs(F_ref[0])),
             np.max(np.abs(dFk - dF_ref[0])) / np.max(np.abs(dF_ref[0])))
    print(f"  kernel_function (one CasADi Function) vs contact_forces: {ek:.1e}")
    t_kplain = median_time(lambda: kern(rc, qv), repeats=args.rate_repeats)
    kb = BufferedCall(kern)
    t_kbuf = median_time(lambda: kb(rc, qv), repeats=args.rate_repeats)
    cands.append(("CasADi VM: kernel Function, plain call", t_kplain))
    cands.append(("CasADi VM: kernel Function, buffered", t_kbuf))
    t_vm = median_time(lambda: res_v.contact_forces(res_v.Bh @ X, p), repeats=args.rate_repeats)
    cands.append(("contact_forces VM", t_vm))
    # the march call alone (laws.march_function, the residual's march of this law; no Python
    # pre/post-processing) and the numpy projections alone
    march = march_function(law, lay, res_v.periods)
    margs = [march.Dm @ rc, np.asarray(march.loads(qv)).ravel()[march.n], qv]
    if march.uses_r:
        margs.append(march.Em @ rc)
    margs += [d.ravel(order="F") for d in march.data]
    call_vm = BufferedCall(march.vm)
    t_vm_march = median_time(lambda: call_vm(*margs), repeats=args.rate_repeats)
    if res_c is not None:
        t_c = median_time(lambda: res_c.contact_forces(res_c.Bh @ X, p), repeats=args.rate_repeats)
        cands.append(("contact_forces compiled", t_c))
        g, _ = compile_function(march.function, directory=cache_dir)   # cached by res_c
        call_c = BufferedCall(g)
        t_c_march = median_time(lambda: call_c(*margs), repeats=args.rate_repeats)
    f_t, G_t = (a.copy() for a in call_vm(*margs))
    f2 = f_t.reshape(1, lay.nt)
    G2 = G_t.reshape(1, lay.nt, lay.ncoef)
    Pp = march.Pp
    F_m, dF_m = f2 @ Pp.T, np.matmul(Pp, G2)
    em = max(np.max(np.abs(F_m - F_ref[:1])) / np.max(np.abs(F_ref[0])),
             np.max(np.abs(dF_m - dF_ref[:1])) / np.max(np.abs(dF_ref[0])))
    print(f"  march_function + projection vs contact_forces: {em:.1e}")
    t_proj = median_time(lambda: (f2 @ Pp.T, np.matmul(Pp, G2)),
                         repeats=args.rate_repeats)
    print(f"  multiply-adds per contact evaluation: inverse DFT Nt(2Nh+1) = {macs['idft']}, march "
          f"(2Nt+1)(2Nh+1)*2 = {macs['march']}, projection (2Nh+1)Nt(2Nh+2) = {macs['projection']}; "
          f"total {macs['total']}")
    crow = []
    for name, t in cands:
        crow.append(dict(impl=name, t=t, rate=macs["total"] / t / 1e6, ns_per_mac=1e9 * t / macs["total"]))
    crow.append(dict(impl="  march call only, VM", t=t_vm_march,
                     rate=macs["march"] / t_vm_march / 1e6, ns_per_mac=1e9 * t_vm_march / macs["march"]))
    if res_c is not None:
        crow.append(dict(impl="  march call only, compiled", t=t_c_march,
                         rate=macs["march"] / t_c_march / 1e6,
                         ns_per_mac=1e9 * t_c_march / macs["march"]))
    crow.append(dict(impl="  projection only (numpy BLAS)", t=t_proj,
                     rate=macs["projection"] / t_proj / 1e6, ns_per_mac=1e9 * t_proj / macs["projection"]))
    table(crow, [("impl", "implementation (1 contact, F and dF/dr)", "{}"), ("t", "time", fmt_t),
                 ("rate", "M mult-add/s", "{:.1f}"), ("ns_per_mac", "ns per mult-add", "{:.2f}")])
    print("  (march/projection-only rows count only that part's multiply-adds)")
    ratios["1 contact numpy/VM"] = t_np / t_vm
    if res_c is not None:
        ratios["1 contact numpy/compiled"] = t_np / t_c
        ratios["1 contact VM/compiled"] = t_vm / t_c
        ratios["1 contact kernel VM/compiled"] = t_kbuf / t_c
        ratios["1 contact kernel VM plain/compiled"] = t_kplain / t_c
        ratios["march call VM/compiled"] = t_vm_march / t_c_march
    full = {r["mode"]: r for r in rows if r["model"] == "full"}
    if "compiled" in full:      # one contact's share of the 30-contact mapped call (full model)
        pc = full["compiled"]["forces_per_contact_s"]
        ratios["contact in batch VM/compiled"] = full["VM"]["forces_per_contact_s"] / pc
        ratios["contact in batch numpy/compiled"] = t_np / pc
        print(f"  one contact within the full model's mapped call: {fmt_t(pc)} compiled, "
              f"{fmt_t(full['VM']['forces_per_contact_s'])} VM ({1e9 * pc / macs['total']:.2f} ns "
              "per multiply-add compiled)")
    for k, v in ratios.items():
        print(f"  ratio {k:30s} {v:7.2f}")
    return rows, crow, ratios, dict(err_F=eF, err_dF=eJ, ok=ok, macs=macs)


# ------------------------------------------------------------------------------------------
# 3. scaling
# ------------------------------------------------------------------------------------------
def _rj_time(res, X, w, p, repeats):
    return median_time(lambda: res.evaluate(X, w, p), repeats=repeats, min_time=0.15)


def section_scaling(args, keep, cache_dir, out):
    comp = args.compile_scaling and not args.no_compile
    mode = "compiled (--compile-scaling)" if comp else "CasADi VM"
    print("\n" + "=" * 100)
    print(f"3. SCALING ({mode}; " + ("" if comp else
          "a fresh compile per configuration takes 1-4 s, so the tables use the VM unless "
          "--compile-scaling is given") + ")")
    print("=" * 100)
    Xc7 = keep[("cyclic", "VM")][2]["X_peak"]
    Xf7 = keep[("full", "VM")][2]["X_peak"]
    w7 = keep[("cyclic", "VM")][2]["omega_peak"]
    nh_rows, nt_rows = [], []

    def one(nh, nt):
        row = dict(nh=nh, nt=nt)
        for model, X7 in (("cyclic", Xc7), ("full", Xf7)):
            sysm = disk().system(model)
            p = sysm.p()
            t0 = now()
            res = ch.HBMResidual(sysm, nh=nh, nt=nt)
            row[f"{model}_build_s"] = now() - t0
            if comp:
                t0 = now()
                res.compile(directory=cache_dir)
                row[f"{model}_compile_s"] = now() - t0
            X = pad_x(X7, sysm.ndof, NH, nh)
            row[f"{model}_rj_s"] = _rj_time(res, X, w7, p, args.rate_repeats)
        row["macs_per_contact"] = mac_count(nh, nt)["total"]
        return row

    for nh in args.nh_list:
        nh_rows.append(one(nh, NT))
    for nt in args.nt_list:
        nt_rows.append(one(NH, nt))
    cols = [("cyclic_build_s", "build cyc", fmt_t), ("cyclic_rj_s", "R+J cyclic (1 contact)", fmt_t),
            ("full_build_s", "build full", fmt_t), ("full_rj_s", "R+J full (30 contacts)", fmt_t),
            ("macs_per_contact", "mult-add/contact", "{}")]
    if comp:
        cols[1:1] = [("cyclic_compile_s", "compile cyc", fmt_t)]
        cols[4:4] = [("full_compile_s", "compile full", fmt_t)]
    table(nh_rows, [("nh", "Nh", "{}"), ("nt", "Nt", "{}")] + cols, title=f"\n  Nh at Nt = {NT}:")
    table(nt_rows, [("nh", "Nh", "{}"), ("nt", "Nt", "{}")] + cols, title=f"\n  Nt at Nh = {NH}:")

    sec_rows = []
    for nb in args.sector_list:
        d = disk(nb)
        sysm = d.system("full")
        p = sysm.p()
        t0 = now()
        res = ch.HBMResidual(sysm, nh=NH, nt=NT)
        row = dict(sectors=nb, ndof=sysm.ndof, nx=res.nx, build_s=now() - t0)
        if comp:
            t0 = now()
            res.compile(directory=cache_dir)
            row["compile_s"] = now() - t0
        fr = f_range_for(nb)
        tim = EvalTimer(res)
        try:
            t0 = now()
            br = ch.trace_frf(res, p, *fr, options=OPTS)
            row["trace_s"] = now() - t0
            _, t_rj = tim.take()
        finally:
            tim.close()
        row["rj_trace"], row["lin_trace"] = (br.counters[c] for c in (
            "residual_evaluations", "factorizations"))
        k = int(np.nanargmax(br.records["tip_amp_m"]))
        X, w = br.X[k], br.omega[k]
        row["rj_share"] = t_rj / row["trace_s"]
        row["lin_share"] = lin_share(res, X, w, p, row["trace_s"], row["lin_trace"], t_rj,
                                     row["rj_trace"], args.rate_repeats)
        row.update(f_range=f"{fr[0]:g}-{fr[1]:g}", points=br.n_points,
                   newton=int(np.sum(br.newton_iterations)), status=br.status,
                   peak_hz=float(br.freq_hz[k]))
        row["per_point_s"] = row["trace_s"] / max(br.n_points, 1)
        row["rj_s"] = _rj_time(res, X, w, p, args.rate_repeats)
        sec_rows.append(row)
    cols = [("sectors", "sectors", "{}"), ("ndof", "DOFs", "{}"), ("nx", "unknowns", "{}"),
            ("build_s", "build", fmt_t)]
    if comp:
        cols.append(("compile_s", "compile", fmt_t))
    cols += [("rj_s", "R+J eval", fmt_t), ("f_range", "range Hz", "{}"), ("points", "points", "{}"),
             ("newton", "Newton", "{}"), ("rj_trace", "R+J evals", "{}"), ("trace_s", "trace", fmt_t),
             ("per_point_s", "per point", fmt_t), ("rj_share", "R+J share", "{:.0%}"),
             ("lin_share", "lin.solve share", "{:.0%}"),
             ("status", "status", "{}")]
    table(sec_rows, cols, title=f"\n  sectors (full model, Nh = {NH}, Nt = {NT}; each range is the "
                                "545-556 Hz window moved with that disk's ND1 resonance):")
    print("  shares of the trace's wall time spent in R+J evaluations (timed) and in the linear "
          "solves (bordered sparse LU, natural ordering: factorisations x one timed at the peak, "
          "estimated)")
    # slopes (log-log least squares)
    slopes = {}
    for name, rows_, xk in (("Nh", nh_rows, "nh"), ("Nt", nt_rows, "nt")):
        for model in ("cyclic", "full"):
            x = np.array([r[xk] for r in rows_], float)
            y = np.array([r[f"{model}_rj_s"] for r in rows_], float)
            if x.size >= 2:
                slopes[f"R+J {model} vs {name}"] = float(np.polyfit(np.log(x), np.log(y), 1)[0])
    x = np.array([r["sectors"] for r in sec_rows], float)
    if x.size >= 2:
        slopes["R+J full vs sectors"] = float(np.polyfit(np.log(x), np.log([r["rj_s"] for r in sec_rows]), 1)[0])
        slopes["time/point vs sectors"] = float(np.polyfit(np.log(x), np.log(
            [r["per_point_s"] for r in sec_rows]), 1)[0])
    print("\n  log-log slopes (time ~ x^slope):  " + ", ".join(f"{k}: {v:.2f}" for k, v in slopes.items()))
    tag = "compiled" if comp else "vm"
    write_csv(out / f"scaling_nh_{tag}.csv", nh_rows)
    write_csv(out / f"scaling_nt_{tag}.csv", nt_rows)
    write_csv(out / f"scaling_sectors_{tag}.csv", sec_rows)
    png = out / f"scaling_{tag}.png"
    plot_scaling(nh_rows, nt_rows, sec_rows, png, mode)
    print(f"  wrote {out / f'scaling_nh_{tag}.csv'}, scaling_nt_{tag}.csv, scaling_sectors_{tag}.csv, {png.name}")
    return nh_rows, nt_rows, sec_rows, slopes


def plot_scaling(nh_rows, nt_rows, sec_rows, path, mode):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(1, 3, figsize=(15, 4.5))

    def ref(a, x, y, p, label):
        x = np.asarray(x, float)
        a.loglog(x, y * (x / x[0]) ** p, "k:", lw=1, label=label)

    for a, rows, k, lab in ((ax[0], nh_rows, "nh", "Nh (Nt = 256)"), (ax[1], nt_rows, "nt", "Nt (Nh = 7)")):
        if not rows:
            continue
        x = [r[k] for r in rows]
        for model, mk in (("cyclic", "o-"), ("full", "s-")):
            a.loglog(x, [1e3 * r[f"{model}_rj_s"] for r in rows], mk, label=f"R+J {model}")
        if k == "nh":
            m = np.array([2 * v + 1 for v in x], float)
            y0 = 1e3 * rows[-1]["full_rj_s"]
            a.loglog(x, y0 * (m / m[-1]) ** 2, "k:", lw=1, label="~(2Nh+1)^2")
            a.loglog(x, y0 * (m / m[-1]), "k--", lw=1, label="~(2Nh+1)")
        else:
            ref(a, x, 1e3 * rows[0]["full_rj_s"], 1, "~Nt")
        a.set_xlabel(lab)
        a.set_ylabel("time per evaluation (ms)")
        a.grid(True, which="both", alpha=0.3)
        a.legend(fontsize=8)
    if sec_rows:
        x = [r["sectors"] for r in sec_rows]
        ax[2].loglog(x, [1e3 * r["rj_s"] for r in sec_rows], "s-", label="R+J eval (ms)")
        ax[2].loglog(x, [1e3 * r["per_point_s"] for r in sec_rows], "^-", label="time per point (ms)")
        ref(ax[2], x, 1e3 * sec_rows[0]["per_point_s"], 1, "~Nb")
        ax[2].set_xlabel("sectors (full model, Nh = 7, Nt = 256)")
        ax[2].set_ylabel("ms")
        ax[2].grid(True, which="both", alpha=0.3)
        ax[2].legend(fontsize=8)
    fig.suptitle(f"casadi_hbm cost scaling ({mode})")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


# ------------------------------------------------------------------------------------------
# 4. memory (child process)
# ------------------------------------------------------------------------------------------
def _proc_status():
    """(current RSS, peak RSS) in MB from /proc/self/status (Linux), else ru_maxrss twice."""
    try:
        with open("/proc/self/status") as fh:
            d = dict(line.split(":", 1) for line in fh if ":" in line)
        return int(d["VmRSS"].split()[0]) / 1024, int(d["VmHWM"].split()[0]) / 1024
    except (OSError, KeyError, ValueError):
        m = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / (1024 if sys.platform != "darwin" else 2**20)
        return m, m


def child_memory(args):
    import tracemalloc
    out = {}

    def mark(tag):
        cur, hwm = _proc_status()
        out[f"rss_{tag}_mb"] = cur
        out[f"hwm_{tag}_mb"] = hwm
        out[f"maxrss_{tag}_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024

    mark("import")
    sysm = disk().system("full")
    p = sysm.p()
    res = ch.HBMResidual(sysm, nh=NH, nt=NT)
    mark("build")
    br = ch.trace_frf(res, p, *F_RANGE, options=OPTS)
    mark("trace")
    br.peak("tip_amp_m")
    mark("peak")
    out["branch_mb"] = br.X.nbytes / 2**20
    print(json.dumps(out), flush=True)
    if args.child_tracemalloc:
        del br
        tracemalloc.start()
        br = ch.trace_frf(res, p, *F_RANGE, options=OPTS)
        br.peak("tip_amp_m")
        cur, peak = tracemalloc.get_traced_memory()
        tracemalloc.stop()
        out["tracemalloc_peak_mb"] = peak / 2**20
        out["tracemalloc_current_mb"] = cur / 2**20
        print(json.dumps(out), flush=True)


def run_child(argv, timeout):
    """Run this script as a child; returns (last JSON line as dict or None, stderr tail, wall)."""
    env = dict(os.environ)             # the child imports the installed package, as this one
    t0 = now()
    try:
        proc = subprocess.run([sys.executable, str(Path(__file__).resolve()), *argv], capture_output=True,
                              text=True, timeout=timeout, env=env)
        so, se, timed_out = proc.stdout, proc.stderr, False
    except subprocess.TimeoutExpired as e:
        so = e.stdout.decode() if isinstance(e.stdout, bytes) else (e.stdout or "")
        se = e.stderr.decode() if isinstance(e.stderr, bytes) else (e.stderr or "")
        timed_out = True
    last = None
    for line in so.splitlines():
        line = line.strip()
        if line.startswith("{"):
            try:
                last = json.loads(line)
            except json.JSONDecodeError:
                pass
    return last, se.strip().splitlines()[-5:], now() - t0, timed_out


def section_memory(args, cache_dir):
    print("\n" + "=" * 100)
    print("4. PEAK MEMORY of the full-model run (build + trace_frf + peak refinement, VM), in a "
          "child process")
    print("=" * 100)
    argv = ["--_child", "memory"] + (["--_child-tracemalloc"] if not args.quick else [])
    res, err, wall, to = run_child(argv, timeout=600)
    if res is None:
        print(f"  child failed ({'timeout' if to else 'error'}): {err}")
        return {}
    print("  resident set (Linux /proc/self/status: VmRSS now / VmHWM peak; resource.getrusage "
          "ru_maxrss = VmHWM), whole process: CasADi's C++ heap, numpy and Python included:")
    for tag, what in (("import", "after imports"), ("build", "after HBMResidual build"),
                      ("trace", "after trace_frf"), ("peak", "after peak refinement")):
        print(f"    {what:26s} RSS {res[f'rss_{tag}_mb']:6.0f} MB   peak {res[f'hwm_{tag}_mb']:6.0f} MB"
              f"   ru_maxrss {res[f'maxrss_{tag}_mb']:6.0f} MB")
    print(f"    -> the full-model run raises the peak by {res['hwm_peak_mb'] - res['hwm_import_mb']:.0f} MB "
          f"over the imports (RSS {res['rss_peak_mb'] - res['rss_import_mb']:+.0f} MB); the branch's X "
          f"array is {res['branch_mb']:.1f} MB")
    if "tracemalloc_peak_mb" in res:
        print(f"  tracemalloc (Python-level allocations only, numpy buffers included, CasADi's C++ "
              f"heap not) during a second trace + peak on the same residual: peak "
              f"{res['tracemalloc_peak_mb']:.1f} MB, still held after {res['tracemalloc_current_mb']:.1f} MB")
    else:
        print("  tracemalloc pass skipped in --quick")
    return res


# ------------------------------------------------------------------------------------------
# 5. pyHarm
# ------------------------------------------------------------------------------------------
def _import_pyharm():
    for name in ("pyharm", "pyHarm"):
        try:
            mod = __import__(name)
        except Exception as e:        # noqa: BLE001 -- any import failure means "not usable"
            err = f"{type(e).__name__}: {e}"
            continue
        if name == "pyharm" and not hasattr(mod, "Maestro") and not _has_submodule(mod, "Maestro"):
            err = "an unrelated package named 'pyharm' is installed"
            continue
        return name, mod, None
    return None, None, err


def _has_submodule(mod, name):
    import importlib.util
    try:
        return importlib.util.find_spec(f"{mod.__name__}.{name}") is not None
    except (ImportError, ValueError):
        return False


def pyharm_input(nh=NH, nt=NT, f_range=F_RANGE, ds0=0.5, ds_max=2.0):
    """pyHarm (pyharm-os) input dictionary of the same full-model problem: one 'blisk'
    substructure with the assembled M, C, K (1 DOF per node, node i = casadi_hbm DOF i), one
    Jenkins connector root_j - disk_j per sector (mu, N0, kx; constant normal load, A0 = 0),
    one cosine forcing E0 on middle_j with the travelling-wave phase, pseudo-arclength FRF with
    Newton-Raphson.  pyHarm's loadvec is (cos phi, sin phi) -> E0 cos(w t - phi), so phi = -psi_j."""
    d = disk()
    s = d.system("full")
    M, C, K = (np.asarray(a.toarray() if hasattr(a, "toarray") else a, float) for a in (s.M, s.C, s.K))
    conn = {}
    for j in range(d.n_sectors):
        conn[f"F_{j:03d}"] = {"type": "GOForcing", "connect": {"blisk": [4 * j + 1]}, "dirs": [0],
                              "amp": d.e0, "dto": 0, "ho": 1, "phi": -d.sector_phase(j)}
        conn[f"J_{j:03d}"] = {"type": "Jenkins", "connect": [("blisk", [4 * j + 2]), ("blisk", [4 * j + 3])],
                              "dirs": [0], "mu": d.mu, "N0": d.n0, "k": d.kx}
    w0, w1 = 2 * np.pi * f_range[0], 2 * np.pi * f_range[1]
    return {"system": {"type": "Base", "nh": nh, "nti": nt},
            "substructures": {"blisk": {"matrix": {"M": M, "C": C, "K": K, "G": 0 * K}, "ndofs": 1}},
            "connectors": conn,
            "analysis": {"FRF": {"study": "frf", "puls_inf": w0, "puls_sup": w1, "ds0": ds0,
                                 "ds_min": 1e-6, "ds_max": ds_max, "solver": "NewtonRaphson",
                                 "corrector": "pseudo_arc_length", "verbose": False}}}


def child_pyharm(args):
    """Runs in a child process; prints JSON lines as it goes (so a timeout keeps what it has)."""
    import logging
    out = {}
    t0 = now()
    name, mod, err = _import_pyharm()
    out["import_s"] = now() - t0
    if mod is None:
        out["error"] = err
        print(json.dumps(out), flush=True)
        return
    out["module"] = name
    out["version"] = getattr(mod, "__version__", "?")
    Maestro = __import__(f"{name}.Maestro", fromlist=["Maestro"]).Maestro
    logging.disable(logging.CRITICAL)
    nh, nt = args.child_nh, args.child_nt
    inp = pyharm_input(nh=nh, nt=nt)
    nsol = args.child_pyharm_solutions
    if nsol:
        inp["analysis"]["FRF"]["stopper"] = "solnumber"
        inp["analysis"]["FRF"]["stopper_options"] = {"max_solutions": nsol}
    t0 = now()
    with contextlib.redirect_stdout(io.StringIO()):
        mo = Maestro(inp)
    out["build_s"] = now() - t0
    sysm = mo.system
    out["ndofs_solve"] = int(sysm.ndofs_solve)
    # the same problem? pyHarm's residual at casadi_hbm's converged resonant solution
    x = np.zeros(sysm.ndofs_solve + 1)
    x[-1] = 2 * np.pi * 550.4
    if args.child_x:
        z = np.load(args.child_x)
        X, w = z["X"], float(z["omega"])
        e = sysm.expl_dofs
        Xr = X.reshape(-1, 2 * nh + 1)
        for h in range(nh + 1):
            for cs in (("c",) if h == 0 else ("c", "s")):
                k = 0 if h == 0 else (2 * h - 1 if cs == "c" else 2 * h)
                sel = e.index[(e["harm"] == h) & (e["cs"] == cs)]
                x[np.asarray(sel)] = Xr[e.loc[sel, "node_num"].to_numpy(), k]
        x[-1] = w
        R = np.asarray(sysm.Residual(x))
        R0 = np.asarray(sysm.Residual(np.concatenate([np.zeros(sysm.ndofs_solve), [w]])))
        out["rel_residual_at_ours"] = float(np.linalg.norm(R) / np.linalg.norm(R0))
    t0 = now()
    sysm.Residual(x)
    sysm.Jacobian(x)
    out["first_eval_s"] = now() - t0          # numba compilation (or its cache)
    ts = []
    for _ in range(3):
        t0 = now()
        sysm.Residual(x)
        sysm.Jacobian(x)
        ts.append(now() - t0)
    out["rj_s"] = float(np.median(ts))
    print(json.dumps(out), flush=True)
    if nsol == 0:
        return
    t0 = now()
    with contextlib.redirect_stdout(io.StringIO()):
        mo.operate()
    out["solve_s"] = now() - t0
    sl = mo.nls["FRF"].SolList
    acc = [s_ for s_ in sl if s_.flag_accepted]
    out["solutions"] = len(sl)
    out["accepted"] = len(acc)
    out["newton"] = int(sum(int(getattr(s_, "iter_numb", 0) or 0) for s_ in sl))
    om = np.array([s_.x[-1] for s_ in acc])
    out["f_first_hz"] = float(om[0] / 2 / np.pi) if om.size else None
    out["f_last_hz"] = float(om[-1] / 2 / np.pi) if om.size else None
    print(json.dumps(out), flush=True)


def section_pyharm(args, frf_rows, keep, out_dir):
    print("\n" + "=" * 100)
    print("5. pyHarm (PyPI 'pyharm-os', optional -- not a dependency)")
    print("=" * 100)
    name, mod, err = _import_pyharm()
    if mod is None:
        print(f"  pyHarm is not installed (import pyharm / import pyHarm failed: {err}); skipped. "
              "Install it by hand (pip install pyharm-os) to compare.")
        return {}
    print(f"  found module {name!r} (pyHarm {getattr(mod, '__version__', '?')}; the PyPI package "
          "pyharm-os installs as 'pyHarm', not 'pyharm')")
    if args.no_pyharm:
        print("  --no-pyharm: comparison skipped")
        return {}
    r = keep[("full", "VM")][2]
    xfile = out_dir / "pyharm_x.npz"
    np.savez(xfile, X=r["X_peak"], omega=r["omega_peak"])
    nsol = args.pyharm_solutions
    res, err, wall, to = run_child(["--_child", "pyharm", "--_child-x", str(xfile),
                                    "--_child-pyharm-solutions", str(nsol)],
                                   timeout=args.pyharm_timeout)
    xfile.unlink(missing_ok=True)
    if res is None or "error" in res:
        print(f"  pyHarm child failed ({'timeout' if to else 'error'}): {res or err}")
        return {}
    ours = {(r_["model"], r_["mode"]): r_ for r_ in frf_rows}
    print(f"  same problem: {N_SECTORS}-sector full model (120 DOFs, {res['ndofs_solve']} harmonic unknowns), "
          f"30 Jenkins contacts (constant N0; A0 = 0 here), Nh = {NH}, Nt = {NT}, "
          f"{F_RANGE[0]:g}-{F_RANGE[1]:g} Hz, Newton-Raphson + pseudo-arclength, tangent predictor")
    if "rel_residual_at_ours" in res:
        print(f"  check: pyHarm's residual at casadi_hbm's refined peak solution, ||R||/||Fe|| = "
              f"{res['rel_residual_at_ours']:.1e} (same equations)")
    rj_vm, rj_c = rate_full(args, "VM"), rate_full(args, "compiled")
    print(f"  import {res['import_s']:.1f} s, build (Maestro) {res['build_s']:.1f} s, first R+J "
          f"{res['first_eval_s']:.1f} s (numba), then R+J {fmt_t(res['rj_s'])} per evaluation "
          f"(casadi_hbm: VM {fmt_t(rj_vm)}, compiled {fmt_t(rj_c)})")
    print(f"  ratio pyHarm R+J / casadi_hbm R+J (full): VM {res['rj_s'] / rj_vm:.0f}"
          + (f", compiled {res['rj_s'] / rj_c:.0f}" if rj_c == rj_c else ""))
    if "solve_s" in res:
        per = res["solve_s"] / max(res["accepted"], 1)
        print(f"  pyHarm FRF capped at {nsol} solutions (the whole range takes far longer than this "
              f"benchmark's budget: > 20 min when tried): {res['solve_s']:.1f} s for "
              f"{res['accepted']} accepted points, {res['newton']} Newton iterations, "
              f"{res['f_first_hz']:.3f}-{res['f_last_hz']:.3f} Hz -> {per:.1f} s per point")
        for mode in ("VM", "compiled"):
            if ("full", mode) in ours:
                o = ours[("full", mode)]
                opp = o["trace_s"] / o["points"]
                print(f"  ratio pyHarm time per point / casadi_hbm ({mode}) {1e3 * opp:.0f} ms per point: "
                      f"{per / opp:.0f}; at casadi_hbm's {o['points']} points the pyHarm FRF would take "
                      f">= {per * o['points'] / 60:.0f} min (estimate) vs {o['trace_s']:.1f} s")
    elif nsol:
        print(f"  FRF did not finish {nsol} solutions within the {args.pyharm_timeout:.0f} s timeout")
    else:
        print("  FRF not run (--quick): per-evaluation comparison only")
    return res


# ------------------------------------------------------------------------------------------
# 6. cost that follows the work: the Nh table (Nh = 7, 15, 31, 63) and the issue's targets
# ------------------------------------------------------------------------------------------
NH_TABLE = (7, 15, 31, 63)
NH_MAX = 200
NT_MULTIPLE = N_SECTORS
"""Nt of the Nh table is a multiple of the sector count: the full and the cyclic model then
sample the friction law at the same instants and agree to ~1e-10 (top-level README)."""


def auto_nt(nh, multiple=NT_MULTIPLE):
    """Nt for ``nh`` harmonics: ``casadi_hbm.harmonics.auto_nt`` where the installed package
    has it, else the rule the issue's targets use, max(256, 32 (Nh + 1)) rounded up to a
    multiple of ``multiple``.  Returns (nt, where the rule came from)."""
    from casadi_hbm import harmonics
    lib = getattr(harmonics, "auto_nt", None)
    if lib is not None:
        try:
            return int(lib(nh, multiple)), "casadi_hbm.harmonics.auto_nt"
        except TypeError:
            return int(lib(nh)), "casadi_hbm.harmonics.auto_nt"
    nt = max(256, 32 * (nh + 1))
    return int(-(-nt // multiple) * multiple), "bench.py: max(256, 32(Nh+1)), multiple of 30"


def coarse_nt(nh, multiple=NT_MULTIPLE):
    """The issue's floor 4 (Nh + 1), rounded up to a multiple of ``multiple``."""
    return int(-(-4 * (nh + 1) // multiple) * multiple)


NA = "not available"
SPARSE_STABILITY = hasattr(ch.stability, "hill_exponents")
"""Whether the library has the sparse shift-invert Hill exponents (issue 14) or only the dense
eigenproblem of the whole companion matrix."""
_EIG400 = []


def predict_stability_s(nx, ref=None):
    """Predicted seconds of one stability evaluation with ``nx`` unknowns, for the
    affordability guess only: the dense eigenproblem of the 2 nx companion matrix, from a random
    400 x 400 eigvals timed here, times (2 nx / 400)^3; for the sparse method, from ``ref`` =
    (unknowns, s) of the largest case timed so far ~ unknowns^1.5 (NaN without one: time it)."""
    if SPARSE_STABILITY:
        return float("nan") if ref is None else ref[1] * (nx / ref[0]) ** 1.5
    if not _EIG400:
        A = np.random.default_rng(0).standard_normal((400, 400))
        _EIG400.append(median_time(lambda: np.linalg.eigvals(A), repeats=3, min_time=0.1,
                                   max_number=5))
    return _EIG400[0] * (2 * nx / 400) ** 3


def _fit_exponent(x, y):
    """Slope of log y against log x over the finite, positive entries (NaN with < 2)."""
    x, y = np.asarray(x, float), np.asarray(y, float)
    ok = np.isfinite(x) & np.isfinite(y) & (x > 0) & (y > 0)
    return float(np.polyfit(np.log(x[ok]), np.log(y[ok]), 1)[0]) if ok.sum() >= 2 else float("nan")


def build_timed(sysm, nh, nt, compile_mode, cache_dir):
    """(residual, build s, fresh compile s, cached compile s, eval mode): ``compile_mode`` by
    the library's rule (residual_cache.compiles); the fresh compile goes into ``cache_dir``
    (NaN when the library was already there, i.e. a persistent --compile-cache), the cached
    time is a second residual loading it."""
    from casadi_hbm.residual_cache import compiles
    t0 = now()
    res = ch.HBMResidual(sysm, nh=nh, nt=nt)
    build = now() - t0
    fresh = cached = float("nan")
    mode = "VM"
    if compiles(sysm, compile_mode, res.layout):
        t0 = now()
        res.compile(directory=cache_dir)
        t = now() - t0
        info = res.compile_info
        if info["compiled"]:
            mode = "compiled"
            if info["cached"]:
                cached = t
            else:
                fresh = t
                t0 = now()
                ch.HBMResidual(sysm, nh=nh, nt=nt).compile(directory=cache_dir)
                cached = now() - t0
    return res, build, fresh, cached, mode


def timed_trace(res, p, f_range, opts, x0=None, records=None):
    """trace_frf + Branch.peak once: (branch, trace s, peak s, peak, R+J evaluations of the
    peak refinement, R+J seconds in the trace)."""
    tim = EvalTimer(res)
    try:
        t0 = now()
        br = ch.trace_frf(res, p, *f_range, options=opts, x0=x0, records=records)
        tt = now() - t0
        _, t_rj = tim.take()
        pk, tp, n_pk = None, float("nan"), 0
        if br.n_points:
            t0 = now()
            pk = br.peak("tip_amp_m")
            tp = now() - t0
            n_pk, _ = tim.take()
    finally:
        tim.close()
    return br, tt, tp, pk, n_pk, t_rj


def start_and_trace(res, p, f_range, opts, prev, repeats, records=None):
    """The trace of the Nh table with its start: the library's own start first (x0 None); if
    it fails, x0 = the start solution of the previous Nh moved into this layout
    (``harmonics.transfer``), the workaround until every Nh starts by itself.  Repeats the
    trace + peak ``repeats`` times (fewer if one run is long).  Returns a dict."""
    from casadi_hbm.harmonics import transfer
    out = {"start": "default", "start_fail_s": float("nan")}
    br, tt, tp, pk, n_pk, t_rj = timed_trace(res, p, f_range, opts, records=records)
    x0 = None
    if br.status == "start_failed" and callable(prev):
        prev = prev()
    if br.status == "start_failed" and prev is not None:
        out["start_fail_s"] = tt
        x0 = transfer(prev[1], prev[0], res.layout)
        out["start"] = f"from Nh={prev[0].nh}"
        br, tt, tp, pk, n_pk, t_rj = timed_trace(res, p, f_range, opts, x0=x0, records=records)
    elif br.status == "start_failed":
        out["start"] = "failed"
    elif br.meta.get("start"):          # the library's own start names how it started
        out["start"] = f"default ({br.meta['start']})"
    tts, tps = [tt], [tp]
    for _ in range(repeats - 1):
        if tt + tp > 20.0:            # one long run is enough (the spread is small against it)
            break
        _, a, b, _, _, _ = timed_trace(res, p, f_range, opts, x0=x0, records=records)
        tts.append(a)
        tps.append(b)
    cnt = br.counters
    out.update(branch=br, peak=pk, trace_s=float(np.median(tts)), peak_s=float(np.median(tps)),
               runs=len(tts), status=br.status, points=br.n_points,
               newton=int(np.sum(br.newton_iterations)) if br.n_points else 0,
               rj_trace=cnt.get("residual_evaluations", 0), lin_trace=cnt.get("factorizations", 0),
               rj_peak=n_pk, rj_share=t_rj / tt if tt > 0 else float("nan"),
               peak_amp_m=pk.value if pk is not None else float("nan"),
               peak_hz=pk.f_hz if pk is not None else float("nan"))
    return out


def stability_points(res, p, br, k, predicted, budget):
    """Seconds per point of the stability record ``stability_record(res)`` (Hill's method, as
    ``frf --stability`` records it) at ``k`` points of the branch around its peak: (s per
    point, how many timed, note).  Skipped when ``predicted`` (s per point) exceeds
    ``budget``."""
    if predicted == predicted and predicted > budget:
        return float("nan"), 0, f"not affordable (~{predicted:.0f} s/point predicted)"
    rec = ch.stability_record(res)
    j = int(np.nanargmax(br.records["tip_amp_m"]))
    idx = sorted({int(i) for i in np.linspace(0, br.n_points - 1, k + 2)[1:-1]} | {j})[:k]
    ts = []
    for i in idx:
        t0 = now()
        rec(br.X[i], br.omega[i], p)
        ts.append(now() - t0)
        if ts[-1] > budget:
            break
    return float(np.median(ts)), len(ts), ""


def section_nh_cost(args, cache_dir, out):
    """The Nh table of the issue's item 6, cyclic and full model."""
    from casadi_hbm.residual_cache import compiles
    nts = {nh: auto_nt(nh) for nh in args.nh_table}
    print("\n" + "=" * 100)
    print(f"6. COST AGAINST Nh  N0 = {N0:g} N, {F_RANGE[0]:g}-{F_RANGE[1]:g} Hz, Nh in "
          f"{{{', '.join(map(str, args.nh_table))}}}, Nt = {', '.join(str(nts[n][0]) for n in args.nh_table)} "
          f"({nts[args.nh_table[0]][1]}); the library's compile rule (compile='auto': full model "
          f"compiled, cyclic VM{'; --no-compile: VM' if args.no_compile else ''}); uncondensed; "
          f"trace budget {args.trace_budget:g} s, stability budget {args.stab_budget:g} s/point")
    print("=" * 100)
    opts = OPTS
    rows, stab_ref = [], None           # stab_ref: (unknowns, s per point) of the largest timed
    for model in ("cyclic", "full"):
        sysm = disk().system(model)
        p = sysm.p()
        prev = None
        for nh in args.nh_table:
            nt = nts[nh][0]
            cmode = False if args.no_compile or nh > args.compile_max_nh else "auto"
            res, build, fresh, cached, mode = build_timed(sysm, nh, nt, cmode, cache_dir)
            row = dict(model=model, nh=nh, nt=nt, nx=res.nx, mode=mode, build_s=build,
                       compile_s=fresh, cached_s=cached)
            if cmode is False and not args.no_compile and compiles(sysm, "auto", res.layout):
                row["mode"] = "VM*"
            # affordable? one R+J near resonance (the previous Nh's peak moved into this
            # layout, or the linear solution) times the R+J count of the previous Nh (or 250)
            w_r = 2 * np.pi * 550.4
            X_r = res.linear_solution(w_r, p) if prev is None else transfer(
                prev[2], prev[0], res.layout)
            res.evaluate(X_r, w_r, p)            # the first call sets up buffers
            ts = []
            for _ in range(3):
                t0 = now()
                res.evaluate(X_r, w_r, p)
                ts.append(now() - t0)
            one = float(np.median(ts))
            n_exp = rows[-1]["rj_trace"] if rows and rows[-1]["model"] == model and \
                rows[-1].get("rj_trace") else 250
            est = 2.5 * n_exp * one             # R+J ~ 40 % of a trace (section 1)
            row["rj_s"] = one
            if est > args.trace_budget:
                row.update(status=f"not run (~{est:.0f} s estimated > budget)", start="-")
                rows.append(row)
                print(f"  [{model} Nh={nh}] trace skipped: ~{est:.0f} s estimated", flush=True)
                continue
            r = start_and_trace(res, p, F_RANGE, opts, prev, args.repeats_nh)
            br = r.pop("branch")
            pk = r.pop("peak")
            row.update(r)
            if br.n_points:
                prev = (res.layout, br.X[0], pk.X if pk is not None else br.X[-1])
                X_r, w_r = prev[2], (pk.omega if pk is not None else br.omega[-1])
            # R+J per evaluation, timed at this Nh's peak (median)
            row["rj_s"] = median_time(lambda: res.evaluate(X_r, w_r, p), repeats=args.rate_repeats,
                                      min_time=0.1, max_number=200)
            # stability: a few points, if affordable (predicted from the largest case timed so
            # far ~ unknowns^3 for the dense Hill eigenproblem, ~ unknowns^1.5 where the
            # library has the sparse shift-invert one)
            if br.n_points and not args.no_stability:
                pred = predict_stability_s(res.nx, stab_ref)
                sp, k, note = stability_points(res, p, br, args.stab_points, pred, args.stab_budget)
                row.update(stab_pt_s=sp, stab_n=k, stab_note=note)
                if k:
                    stab_ref = (res.nx, sp) if stab_ref is None or res.nx >= stab_ref[0] else stab_ref
                    row["stab_est_s"] = sp * br.n_points
                    row["stab_ratio"] = row["stab_est_s"] / row["trace_s"]
            row["tp_s"] = row["trace_s"] + row["peak_s"]
            rows.append(row)
            print(f"  [{model} Nh={nh} Nt={nt}] {row['status']}: trace {fmt_t(row['trace_s'])}, "
                  f"peak {fmt_t(row['peak_s'])}, {row['points']} points, start {row['start']}",
                  flush=True)
    cols = [("model", "model", "{}"), ("nh", "Nh", "{}"), ("nt", "Nt", "{}"),
            ("nx", "unknowns", "{}"), ("mode", "eval", "{}"), ("build_s", "build", fmt_t),
            ("compile_s", "compile(fresh)", fmt_t), ("cached_s", "compile(cached)", fmt_t),
            ("rj_s", "R+J/eval", fmt_t), ("start", "start", "{}"),
            ("points", "points", "{}"), ("newton", "Newton", "{}"),
            ("lin_trace", "factoris.", "{}"), ("rj_trace", "R+J trace", "{}"),
            ("rj_peak", "R+J peak", "{}"), ("trace_s", "trace", fmt_t), ("peak_s", "peak", fmt_t),
            ("tp_s", "trace+peak", fmt_t), ("rj_share", "R+J share", "{:.0%}"),
            ("stab_pt_s", "stab/point", fmt_t), ("stab_est_s", "stab (est.)", fmt_t),
            ("stab_ratio", "stab/trace", "{:.1f}"),
            ("peak_amp_m", "peak (mm)", lambda v: f"{1e3 * v:.6f}" if v == v else "-"),
            ("peak_hz", "peak Hz", "{:.4f}"), ("status", "status", "{}")]
    table(rows, cols, title="\n  (R+J/eval: evaluate() timed at the refined peak (median; one call at "
          "the previous Nh's peak where not traced); "
          "stab (est.) = stab/point x points, the stability record timed at a few points; "
          "trace and peak: median of the runs)")
    if any(r["mode"] == "VM*" for r in rows):
        print(f"  VM*: the library would compile this case; its fresh compile is not affordable "
              f"here (Nh > --compile-max-nh {args.compile_max_nh}), so it runs on the VM (a larger "
              f"--compile-max-nh compiles it, 1-4 s)")
    for r in rows:
        if r.get("stab_note"):
            print(f"  [{r['model']} Nh={r['nh']}] stability: {r['stab_note']}")
        if r.get("start_fail_s", float("nan")) == r.get("start_fail_s", float("nan")):
            print(f"  [{r['model']} Nh={r['nh']}] the default start failed "
                  f"({fmt_t(r['start_fail_s'])}); traced {r['start']} (harmonics.transfer)")
    slopes = {}
    for model in ("cyclic", "full"):
        mr = [r for r in rows if r["model"] == model]
        x = [r["nh"] for r in mr]
        for key, what in (("rj_s", "R+J/eval"), ("trace_s", "trace"), ("peak_s", "peak"),
                          ("tp_s", "trace+peak"), ("build_s", "build"), ("cached_s", "compile(cached)"),
                          ("compile_s", "compile(fresh)"), ("stab_pt_s", "stab/point")):
            slopes[f"{model} {what}"] = _fit_exponent(x, [r.get(key, float("nan")) for r in mr])
    print("\n  cost exponents in Nh (log-log least squares over the table, time ~ Nh^e; n/a: "
          "fewer than 2 measured entries):")
    for model in ("cyclic", "full"):
        print(f"    {model:6s} " + ", ".join(
            f"{k.split(' ', 1)[1]} {v:.2f}" if v == v else f"{k.split(' ', 1)[1]} n/a"
            for k, v in slopes.items() if k.startswith(model)))
    # the agreement of the models (same Nt multiple of 30) and the accuracy of Nt = 4(Nh+1)
    pk = {(r["model"], r["nh"]): r.get("peak_amp_m", float("nan")) for r in rows}
    for nh in args.nh_table:
        a, b = pk.get(("full", nh), float("nan")), pk.get(("cyclic", nh), float("nan"))
        if a == a and b == b:
            print(f"  Nh = {nh}: full vs cyclic peak {abs(a - b) / b:.1e} relative")
    nt_rows = section_coarse_nt(args, rows)
    peers = section_nh_peers(args, rows)
    write_csv(out / "nh_cost.csv", [{k: v for k, v in r.items()} for r in rows])
    print(f"  wrote {out / 'nh_cost.csv'}")
    return rows, slopes, nt_rows, peers


def section_coarse_nt(args, rows):
    """Accuracy of the coarse Nt = 4(Nh+1) (multiple of 30): cyclic peak against the table's."""
    print("\n  accuracy of the coarse Nt = 4(Nh+1), rounded up to a multiple of 30 (cyclic model, "
          "VM; relative to the peak at the table's Nt):")
    out = []
    ref = {r["nh"]: r for r in rows if r["model"] == "cyclic" and r.get("points")}
    sysm = disk().system("cyclic")
    p = sysm.p()
    prev = None
    for nh in args.nh_table:
        if nh not in ref:
            continue
        nt = coarse_nt(nh)
        res = ch.HBMResidual(sysm, nh=nh, nt=nt)
        r = start_and_trace(res, p, F_RANGE, OPTS, prev, 1)
        br = r.pop("branch")
        pk = r.pop("peak")
        if br.n_points:
            prev = (res.layout, br.X[0], pk.X)
        a = r["peak_amp_m"]
        row = dict(nh=nh, nt=nt, nt_ref=ref[nh]["nt"], peak_amp_m=a, peak_ref_m=ref[nh]["peak_amp_m"],
                   rel=a / ref[nh]["peak_amp_m"] - 1 if a == a else float("nan"),
                   dhz=r["peak_hz"] - ref[nh]["peak_hz"], trace_s=r["trace_s"], status=r["status"])
        out.append(row)
    table(out, [("nh", "Nh", "{}"), ("nt", "Nt coarse", "{}"), ("nt_ref", "Nt table", "{}"),
                ("peak_amp_m", "peak (mm)", lambda v: f"{1e3 * v:.6f}" if v == v else "-"),
                ("rel", "vs table", "{:+.2e}"), ("dhz", "dHz", "{:+.4f}"),
                ("trace_s", "trace", fmt_t), ("status", "status", "{}")])
    return out


def section_nh_peers(args, rows):
    """The peers along the Nh table: the plain-numpy (NLvib-style) AFT of one contact against
    casadi_hbm's contact_forces per contact, and pyHarm's R+J where it is installed."""
    print("\n  peers per Nh: one contact, F and dF/dr (cyclic model's contact at its peak):"
          " plain numpy (NLvib-style AFT, Python loop over the samples) vs casadi_hbm")
    sysm = disk().system("cyclic")
    p = sysm.p()
    out = []
    peaks = {r["nh"]: r for r in rows if r["model"] == "cyclic"}
    for nh in args.nh_table:
        nt = auto_nt(nh)[0]
        res = ch.HBMResidual(sysm, nh=nh, nt=nt)
        lay = res.layout
        X = res.linear_solution(2 * np.pi * 550.4, p)
        rcs = (res.Bh @ X).reshape(len(sysm.contacts), lay.ncoef)
        qv = sysm.contact_law_values(p, 0)
        kx, mu, n0, a0, ph = (float(v) for v in qv)
        F_ref, dF_ref = res.contact_forces(rcs, p)
        F_np, dF_np = numpy_aft(rcs[0], kx, mu, n0, a0, ph, lay, periods=res.periods)
        err = max(np.max(np.abs(F_np - F_ref[0])) / np.max(np.abs(F_ref[0])),
                  np.max(np.abs(dF_np - dF_ref[0])) / np.max(np.abs(dF_ref[0])))
        t_np = median_time(lambda: numpy_aft(rcs[0], kx, mu, n0, a0, ph, lay, periods=res.periods),
                           repeats=3, min_time=0.05, max_number=50)
        t_vm = median_time(lambda: res.contact_forces(rcs, p), repeats=3, min_time=0.05,
                           max_number=200)
        row = dict(nh=nh, nt=nt, numpy_s=t_np, vm_s=t_vm, ratio=t_np / t_vm, err=err)
        r = peaks.get(nh)
        if r and r.get("rj_trace"):
            row["numpy_trace_est_s"] = t_np * r["rj_trace"] * N_SECTORS
        out.append(row)
    table(out, [("nh", "Nh", "{}"), ("nt", "Nt", "{}"), ("numpy_s", "numpy AFT", fmt_t),
                ("vm_s", "contact_forces VM", fmt_t), ("ratio", "numpy/VM", "{:.1f}"),
                ("err", "numpy vs ours", "{:.1e}"),
                ("numpy_trace_est_s", "numpy: 30 contacts x R+J of a trace (est.)", fmt_t)])
    print("  (the last column: the plain-numpy AFT alone for 30 contacts times the cyclic trace's R+J "
          "count -- a lower bound of an NLvib-style full-model trace, its linear algebra left out)")
    name, mod, err = _import_pyharm()
    if mod is None:
        print(f"  pyHarm: not installed ({err}); no pyHarm column")
    elif args.no_pyharm:
        print("  pyHarm: --no-pyharm, skipped")
    else:
        for row in out:
            if row["nh"] > args.pyharm_max_nh:
                print(f"  pyHarm Nh = {row['nh']}: not run (> --pyharm-max-nh {args.pyharm_max_nh})")
                continue
            res_, err_, wall, to = run_child(["--_child", "pyharm", "--_child-pyharm-solutions", "0",
                                              "--_child-nh", str(row["nh"]),
                                              "--_child-nt", str(row["nt"])],
                                             timeout=args.pyharm_timeout)
            if res_ is None or "error" in res_ or "rj_s" not in res_:
                print(f"  pyHarm Nh = {row['nh']}: failed ({'timeout' if to else 'error'}): "
                      f"{res_ or err_}")
                continue
            row["pyharm_rj_s"] = res_["rj_s"]
            ours = [r for r in rows if r["model"] == "full" and r["nh"] == row["nh"]]
            if ours:
                row["pyharm_ratio"] = res_["rj_s"] / ours[0]["rj_s"]
            print(f"  pyHarm Nh = {row['nh']}, Nt = {row['nt']}: full-model R+J {fmt_t(res_['rj_s'])}"
                  + (f", {row['pyharm_ratio']:.0f}x casadi_hbm's ({ours[0]['mode']})" if ours else ""))
    return out


def _cli_json(argv, timeout, cwd):
    """Run the installed ``casadi-hbm`` with ``argv`` (+ --json): (dict or None, exit status,
    wall s, last stderr line)."""
    exe = shutil.which("casadi-hbm")
    if exe is None:
        return None, None, float("nan"), "the casadi-hbm console script is not installed"
    t0 = now()
    try:
        proc = subprocess.run([exe, *argv, "--json"], capture_output=True, text=True,
                              timeout=timeout, cwd=cwd, env=dict(os.environ))
    except subprocess.TimeoutExpired:
        return None, None, now() - t0, f"timeout after {timeout:.0f} s"
    last = None
    for line in proc.stdout.splitlines():
        if line.strip().startswith("{"):
            try:
                last = json.loads(line)
            except json.JSONDecodeError:
                pass
    tail = (proc.stderr.strip().splitlines() or [""])[-1]
    return last, proc.returncode, now() - t0, tail


def cpu_probe(n=2_000_000):
    """Seconds of a pure-Python loop of ``n`` additions (median of 3): how much of one core this
    process gets right now, printed beside the load average so that a busy machine shows."""
    ts = []
    for _ in range(3):
        t0 = now()
        k = 0
        for i in range(n):
            k += i
        ts.append(now() - t0)
    return float(np.median(ts))


def load_now():
    return f"{os.getloadavg()[0]:.1f}"


def _target_row(name, measured, target, what, note=""):
    ok = measured == measured and measured <= target
    return dict(target=name, measured=measured, limit=target, what=what,
                verdict=("met" if ok else "not met") if measured == measured else NA, note=note)


def _trace_peak_target(sysm, nh, nt, cache_dir, repeats, prev_nh=None, compile_max_nh=NH_MAX):
    """trace + peak of one target configuration as ``frf`` runs it (the library's compile
    rule, condense="auto"), after the build and a cached compile: (dict, note).  The start as
    the Nh table's (the library's own, else transferred from a trace at ``prev_nh``).  Above
    ``compile_max_nh`` the case runs on the VM (mode "VM*": its fresh compile not affordable)."""
    from casadi_hbm.residual_cache import compiles
    vm_star = nh > compile_max_nh and compiles(sysm, "auto", ch.HarmonicLayout(nh, nt))
    res, build, fresh, cached, mode = build_timed(sysm, nh, nt, False if vm_star else "auto",
                                                  cache_dir)
    if vm_star:
        mode = "VM*"
    p = sysm.p()
    opts = ch.ContinuationOptions(progress=False)
    note = ""

    def prev():             # only if the library's own start fails
        lo = ch.HBMResidual(sysm, nh=prev_nh, nt=auto_nt(prev_nh)[0])
        b0 = ch.trace_frf(lo, p, F_RANGE[0], F_RANGE[0] + 0.5, options=opts)
        return (lo.layout, b0.X[0], b0.X[0]) if b0.n_points else None
    r = start_and_trace(res, p, F_RANGE, opts, prev if prev_nh else None, repeats)
    br = r.pop("branch")
    r.pop("peak")
    r.update(build_s=build, compile_s=fresh, cached_s=cached, mode=mode, nx=res.nx,
             condensed=bool(br.meta.get("condensed", False)), tp_s=r["trace_s"] + r["peak_s"])
    if r["start_fail_s"] == r["start_fail_s"]:
        note = (f"default start failed ({fmt_t(r['start_fail_s'])}, not counted); started "
                f"{r['start']}")
    return r, note, res, br


def section_targets(args, cache_dir):
    """The five targets of issue 14, measured against their limits."""
    print("\n" + "=" * 100)
    print(f"TARGETS of issue 14 (N0 = {N0:g} N, {F_RANGE[0]:g}-{F_RANGE[1]:g} Hz; as `casadi-hbm frf` runs: "
          f"compile='auto', condense='auto'; median of {args.repeats_targets} run(s); load average "
          f"{', '.join(f'{v:.1f}' for v in os.getloadavg())})")
    print("=" * 100)
    rows, detail = [], []
    runs = {}
    probe0 = cpu_probe()
    # the baseline of this run: the cyclic model at Nh = 7, Nt = 256 (the paper's settings)
    ref, _, _, _ = _trace_peak_target(disk().system("cyclic"), NH, NT, cache_dir,
                                      max(args.repeats_targets, 3))
    print(f"  CPU probe (pure-Python loop, 2e6 additions): {probe0:.3f} s; baseline of this run: "
          f"cyclic Nh = {NH}, Nt = {NT} trace + peak {fmt_t(ref['tp_s'])} (load {load_now()})")

    def show(tag, r, note):
        r["load"] = load_now()
        r["x_baseline"] = r["tp_s"] / ref["tp_s"]
        detail.append(dict(case=tag, **{k: r.get(k) for k in (
            "nx", "mode", "condensed", "build_s", "compile_s", "cached_s", "start", "points", "newton",
            "rj_trace", "rj_peak", "trace_s", "peak_s", "tp_s", "x_baseline", "peak_amp_m", "peak_hz",
            "status", "load")}))
        print(f"  [{tag}] {r['status']}: trace {fmt_t(r['trace_s'])} + peak {fmt_t(r['peak_s'])} = "
              f"{fmt_t(r['tp_s'])} ({r['runs']} run(s)); build {fmt_t(r['build_s'])}, compile "
              f"fresh {fmt_t(r['compile_s'])} / cached {fmt_t(r['cached_s'])}; {r['points']} points"
              + (f"; {note}" if note else ""), flush=True)

    # T1: cyclic, Nh = 31, Nt = 1024
    cyc = disk().system("cyclic")
    if 1 in args.which:
        r, note, _, _ = _trace_peak_target(cyc, 31, 1024, cache_dir, args.repeats_targets,
                                           prev_nh=15)
        show("cyclic Nh=31 Nt=1024", r, note)
        ok = r["status"] == "completed"
        rows.append(_target_row("cyclic Nh=31 Nt=1024 trace+peak", r["tp_s"] if ok else float("nan"),
                                1.0, "s after build", note if ok else f"trace {r['status']}"))
    # T2: full, Nh = 7, Nt = 256, after build and cached compile
    full = disk().system("full")
    if {2, 5} & args.which:
        r, note, res7, br7 = _trace_peak_target(full, 7, 256, cache_dir, args.repeats_targets)
        show("full Nh=7 Nt=256", r, note)
        runs["full7"] = r
    if 2 in args.which:
        rows.append(_target_row("full Nh=7 Nt=256 trace+peak", r["tp_s"], 0.4,
                                "s after build + cached compile", note))
    # T3: full Nh = 31, Nt = 1024, tuned and mistuned
    for tag, d in (("tuned", disk()), ("mistuned 2 %, seed 3",
                                       ch.BladedDisk.mistuned(level=0.02, seed=3, n0=N0))):
        if 3 not in args.which:
            rows.append(_target_row(f"full Nh=31 Nt=1024 {tag} trace+peak", float("nan"), 30.0,
                                    "s", "not measured in this run (--which / --skip-full31)"))
            continue
        r, note, _, _ = _trace_peak_target(d.system("full"), 31, 1024, cache_dir, 1, prev_nh=15,
                                           compile_max_nh=args.compile_max_nh)
        if r["mode"] == "VM*":
            note = (note + "; " if note else "") + (f"on the VM: its fresh compile is not affordable "
                                                    f"here (Nh > --compile-max-nh {args.compile_max_nh})")
        show(f"full Nh=31 Nt=1024 {tag}", r, note)
        ok = r["status"] == "completed"
        rows.append(_target_row(f"full Nh=31 Nt=1024 {tag} trace+peak",
                                r["tp_s"] if ok else float("nan"), 30.0, "s (build "
                                f"{fmt_t(r['build_s'])}, compile {fmt_t(r['compile_s'])} apart)",
                                note if ok else f"trace {r['status']}"))
    # T4: --nh auto on the cyclic model at 1100 N vs one trace at the set it selects
    if 4 in args.which:
        rows.append(target_nh_auto(args))
    # T5: stability along the full-model trace (Nh = 7, Nt = 256) vs the trace
    if 5 in args.which:
        rows.append(target_stability(args, res7, br7, runs["full7"]))
    if detail:
        table(detail, [("case", "case", "{}"), ("nx", "unknowns", "{}"), ("mode", "eval", "{}"),
                       ("condensed", "condensed", "{}"), ("build_s", "build", fmt_t),
                       ("compile_s", "compile(fresh)", fmt_t), ("cached_s", "compile(cached)", fmt_t),
                       ("start", "start", "{}"), ("points", "points", "{}"), ("newton", "Newton", "{}"),
                       ("rj_trace", "R+J trace", "{}"), ("rj_peak", "R+J peak", "{}"),
                       ("trace_s", "trace", fmt_t), ("peak_s", "peak", fmt_t), ("tp_s", "trace+peak", fmt_t),
                       ("x_baseline", "x baseline", "{:.1f}"),
                       ("peak_amp_m", "peak (mm)", lambda v: f"{1e3 * v:.6f}" if v == v else "-"),
                       ("peak_hz", "peak Hz", "{:.4f}"), ("status", "status", "{}"),
                       ("load", "load avg", "{}")],
              title=f"\n  (x baseline: trace + peak over this run's cyclic Nh = {NH}, Nt = {NT} trace + "
                    f"peak, {fmt_t(ref['tp_s'])}; load avg: the 1-minute load average when it ended, "
                    f"{os.cpu_count()} CPUs)")
    print(f"  CPU probe at the end: {cpu_probe():.3f} s (at the start {probe0:.3f} s)")
    print()
    table(rows, [("target", "target", "{}"), ("measured", "measured", "{:.3g}"),
                 ("limit", "limit", "{:g}"), ("what", "unit", "{}"), ("verdict", "verdict", "{}"),
                 ("note", "note", "{}")], title="  measured vs target:")
    return rows, detail


def target_nh_auto(args):
    """`casadi-hbm frf --nh auto` (cyclic, 1100 N) against `frf` at the Nh and Nt it reports."""
    name = "frf --nh auto (cyclic) / one trace at its set"
    with tempfile.TemporaryDirectory(prefix="casadi_hbm_bench_cli_") as tmp:
        a, rc, wall_a, tail = _cli_json(["frf", "--nh", "auto"], args.cli_timeout, tmp)
        if a is None or rc not in (0, 1):
            return _target_row(name, float("nan"), 3.0, "x", f"{NA}: exit {rc}, {tail}")
        nh, nt = a.get("nh"), a.get("nt")
        if not isinstance(nh, int):
            return _target_row(name, float("nan"), 3.0, "x", f"{NA}: --json nh = {nh!r}")
        hs = a.get("harmonics")
        if isinstance(hs, list) and hs != list(range(nh + 1)):
            print(f"  [--nh auto] its set {hs} is not 0..{nh}: the fixed run keeps 0..{nh}")
        # the single trace at that set: without the truncation estimate (the part --nh auto adds)
        fixed = ["frf", "--nh", str(nh)] + (["--nt", str(nt)] if isinstance(nt, int) else []) \
            + ["--no-estimate"]
        ws_a, ws_f = [a["wall_s"]], []
        for i in range(args.repeats_targets):
            b, rcb, _, tailb = _cli_json(fixed, args.cli_timeout, tmp)
            if b is None and rcb == 2 and "--no-estimate" in fixed:
                fixed.remove("--no-estimate")       # a frf that has no estimate to leave out
                b, rcb, _, tailb = _cli_json(fixed, args.cli_timeout, tmp)
            if b is None:
                return _target_row(name, float("nan"), 3.0, "x", f"fixed run failed: {tailb}")
            ws_f.append(b["wall_s"])
            if i + 1 < args.repeats_targets:
                a2, _, _, _ = _cli_json(["frf", "--nh", "auto"], args.cli_timeout, tmp)
                if a2 is not None:
                    ws_a.append(a2["wall_s"])
    ta, tf = float(np.median(ws_a)), float(np.median(ws_f))
    est = a.get("truncation_error_est")
    print(f"  [--nh auto] picks Nh = {nh}, Nt = {nt}" + (f", truncation_error_est {est:.2e}"
                                                        if isinstance(est, float) else "")
          + f", peak {1e3 * a['peak_amp_m']:.6f} mm; wall_s {ta:.2f} s vs {tf:.2f} s at "
          f"{' '.join(fixed[1:])} (--json wall_s: build + trace + peak)")
    return _target_row(name, ta / tf, 3.0, "x", f"Nh = {nh}, Nt = {nt}: {ta:.2f} s / {tf:.2f} s")


def target_stability(args, res, br, run):
    """Stability along the full-model trace (Nh = 7, Nt = 256) against the trace: the trace
    with the stability record when it is affordable, else the record timed at a few points
    times the points (an estimate, so marked)."""
    name = "full Nh=7: stability along the trace / the trace"
    p = res.system.p()
    opts = ch.ContinuationOptions(progress=False)
    pred = predict_stability_s(res.nx)
    print(f"  [stability] {'sparse' if SPARSE_STABILITY else 'dense'} Hill exponents in this "
          f"casadi_hbm" + (f"; predicted ~{fmt_t(pred)} per point (a random 400 x 400 eigvals "
                           f"timed, x (2 nx / 400)^3)" if pred == pred else ""), flush=True)
    sp, k, note = stability_points(res, p, br, args.stab_points, pred, args.stab_budget)
    if not k:
        return _target_row(name, float("nan"), 3.0, "x",
                           f"{note} > --stab-budget {args.stab_budget:g} s: not measured; the "
                           f"prediction is ~{pred * br.n_points / run['trace_s']:.0f}x the trace")
    est = sp * br.n_points
    print(f"  [stability] {fmt_t(sp)} per point ({k} points timed) x {br.n_points} points = "
          f"{fmt_t(est)} vs trace {fmt_t(run['trace_s'])}", flush=True)
    if est > args.trace_budget:
        return _target_row(name, est / run["trace_s"], 3.0, "x",
                           f"estimate: {fmt_t(sp)}/point x {br.n_points} points (a trace with "
                           f"it would take ~{est:.0f} s > budget)")
    recs = default_records(res) + [ch.stability_record(res)]
    t0 = now()
    bs = ch.trace_frf(res, p, *F_RANGE, options=opts, records=recs)
    ts = now() - t0
    return _target_row(name, (ts - run["trace_s"]) / run["trace_s"], 3.0, "x",
                       f"trace with the stability record {fmt_t(ts)} vs {fmt_t(run['trace_s'])} "
                       f"({bs.n_points} points, {bs.status})")


_RATE = {}


def rate_full(args, mode):
    return _RATE.get(("full", mode), float("nan"))


def _blas_info():
    try:
        from threadpoolctl import threadpool_info
        return "; " + ", ".join(f"{d.get('internal_api')} {d.get('num_threads')} threads"
                                for d in threadpool_info() if d.get("user_api") == "blas")
    except Exception:                  # noqa: BLE001 -- threadpoolctl is optional
        return ""


# ------------------------------------------------------------------------------------------
def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", default="out/bench", help="output directory (CSV, PNG, summary.json)")
    ap.add_argument("--quick", action="store_true", help="reduced run (1 repeat, short scaling lists)")
    ap.add_argument("--no-compile", action="store_true", help="VM only (no generated C)")
    ap.add_argument("--compile-scaling", action="store_true",
                    help="compile every configuration of the scaling tables (slow: tens of s each)")
    ap.add_argument("--no-pyharm", action="store_true", help="skip the pyHarm comparison run")
    ap.add_argument("--blas-threads", type=int, default=None,
                    help="BLAS threads of this run and its children: OPENBLAS/OMP/MKL_NUM_THREADS and "
                         "casadi_hbm's CASADI_HBM_BLAS_THREADS (default: the library's "
                         "setting, one thread inside its calls)")
    ap.add_argument("--pyharm-solutions", type=int, default=None,
                    help="pyHarm FRF stops after this many solutions (default 4; --quick 0 = "
                         "residual/Jacobian timing only); its full range takes > 20 min")
    ap.add_argument("--pyharm-timeout", type=float, default=400.0,
                    help="seconds allowed to the pyHarm child process")
    ap.add_argument("--targets", action="store_true",
                    help="measure the five targets of issue 14 (measured vs target) and nothing else")
    ap.add_argument("--nh-cost", action="store_true",
                    help="section 6 only: the cost table against Nh (cyclic and full model)")
    ap.add_argument("--nh-table", default=None,
                    help="comma-separated Nh of section 6 (default 7,15,31,63; --quick 3,7)")
    ap.add_argument("--no-nh-cost", action="store_true", help="skip section 6")
    ap.add_argument("--trace-budget", type=float, default=None,
                    help="section 6 and the stability target: a trace estimated to take longer (s) "
                         "is not run (default 300; --quick 20)")
    ap.add_argument("--stab-budget", type=float, default=None,
                    help="stability: a point predicted to take longer (s) is not timed "
                         "(default 30; --quick 3)")
    ap.add_argument("--stab-points", type=int, default=3,
                    help="stability: points timed per branch (default 3)")
    ap.add_argument("--no-stability", action="store_true", help="section 6 without stability")
    ap.add_argument("--compile-cache", default=None, metavar="DIR",
                    help="compile into DIR and keep it (default: a fresh temporary directory, "
                         "deleted at the end; with DIR a second run measures cached compiles)")
    ap.add_argument("--repeats", type=int, default=None, dest="repeats_nh",
                    help="repeats of each trace + peak in section 6 and the targets (default 3; "
                         "--quick 1); a run longer than 20 s is not repeated")
    ap.add_argument("--compile-max-nh", type=int, default=None,
                    help="section 6 and the targets: the library's compile rule applies up to this "
                         "Nh, above it the case runs on the VM (default: no limit; --quick 0)")
    ap.add_argument("--which", default="1,2,3,4,5",
                    help="--targets: which of the five targets to measure (default 1,2,3,4,5)")
    ap.add_argument("--skip-full31", action="store_true",
                    help="--targets: leave out the full-model Nh = 31 targets")
    ap.add_argument("--cli-timeout", type=float, default=600.0,
                    help="--targets: seconds allowed to each casadi-hbm run (--nh auto target)")
    ap.add_argument("--pyharm-max-nh", type=int, default=15,
                    help="section 6: largest Nh at which pyHarm's R+J is timed (if installed)")
    ap.add_argument("--_child", dest="child", choices=("memory", "pyharm"), help=argparse.SUPPRESS)
    ap.add_argument("--_child-tracemalloc", dest="child_tracemalloc", action="store_true",
                    help=argparse.SUPPRESS)
    ap.add_argument("--_child-compiled-dir", dest="child_compiled_dir", default=None,
                    help=argparse.SUPPRESS)
    ap.add_argument("--_child-x", dest="child_x", default=None, help=argparse.SUPPRESS)
    ap.add_argument("--_child-pyharm-solutions", dest="child_pyharm_solutions", type=int, default=0,
                    help=argparse.SUPPRESS)
    ap.add_argument("--_child-nh", dest="child_nh", type=int, default=NH, help=argparse.SUPPRESS)
    ap.add_argument("--_child-nt", dest="child_nt", type=int, default=NT, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.child == "memory":
        return child_memory(args)
    if args.child == "pyharm":
        return child_pyharm(args)

    if args.quick:
        args.repeats, args.repeats_small, args.rate_repeats = 1, 3, 3
        args.nh_list, args.nt_list, args.sector_list = (1, 3, 7), (64, 256), (10, 30)
    else:
        args.repeats, args.repeats_small, args.rate_repeats = 3, 7, 5
        args.nh_list, args.nt_list = (1, 3, 5, 7, 9, 15), (64, 128, 256, 512, 1024)
        args.sector_list = (10, 30, 60, 120)
    if args.pyharm_solutions is None:
        args.pyharm_solutions = 0 if args.quick else 4
    if args.nh_table is None:
        args.nh_table = (3, 7) if args.quick else NH_TABLE
    else:
        try:
            args.nh_table = tuple(int(v) for v in args.nh_table.split(","))
        except ValueError:
            ap.error(f"--nh-table must be comma-separated integers, got {args.nh_table!r}")
        if not args.nh_table or any(v < 1 or v > 200 for v in args.nh_table):
            ap.error("--nh-table: every Nh must be in [1, 200]")
    if args.trace_budget is None:
        args.trace_budget = 20.0 if args.quick else 300.0
    if args.stab_budget is None:
        args.stab_budget = 3.0 if args.quick else 30.0
    if args.repeats_nh is None:
        args.repeats_nh = 1 if args.quick else 3
    args.repeats_targets = args.repeats_nh
    try:
        args.which = {int(v) for v in args.which.split(",")}
    except ValueError:
        ap.error(f"--which must be comma-separated integers 1-5, got {args.which!r}")
    if not args.which or not args.which <= {1, 2, 3, 4, 5}:
        ap.error("--which: every target number must be in [1, 5]")
    if args.skip_full31:
        args.which.discard(3)
    if args.compile_max_nh is None:
        args.compile_max_nh = 0 if args.quick and not args.targets else NH_MAX
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    t_all = now()
    cc = find_compiler()
    print(f"casadi_hbm benchmark  {time.strftime('%Y-%m-%d %H:%M:%S')}  "
          f"{'--quick' if args.quick else 'full run'}")
    print(f"python {platform.python_version()}, casadi {ca.__version__}, numpy {np.__version__}, "
          f"{os.cpu_count()} CPUs, load average {', '.join(f'{v:.1f}' for v in os.getloadavg())}; "
          f"compiler: {(compiler_version(cc) if cc else 'none')}, flags {' '.join(DEFAULT_FLAGS)}")
    print("BLAS threads: " + ", ".join(f"{k}={os.environ.get(k, 'unset')}" for k in (
        "OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS")) + _blas_info())
    summary = {"args": {k: v for k, v in vars(args).items() if not k.startswith("_")}}
    if args.compile_cache:
        cache_dir = str(Path(args.compile_cache).resolve())
        Path(cache_dir).mkdir(parents=True, exist_ok=True)
    else:
        cache_dir = tempfile.mkdtemp(prefix="casadi_hbm_bench_cache_")
    if args.targets or args.nh_cost:
        try:
            if args.nh_cost:
                nh_rows6, slopes6, nt6, peers6 = section_nh_cost(args, cache_dir, out)
                summary.update(nh_cost=nh_rows6, nh_cost_exponents=slopes6, coarse_nt=nt6,
                               nh_peers=peers6)
            if args.targets:
                trows, tdet = section_targets(args, cache_dir)
                summary.update(targets=trows, targets_detail=tdet)
        finally:
            if not args.compile_cache:
                shutil.rmtree(cache_dir, ignore_errors=True)
        wall = now() - t_all
        print(f"\nwall time of the benchmark: {wall:.0f} s; load average now "
              f"{', '.join(f'{v:.1f}' for v in os.getloadavg())}")
        summary["wall_s"] = wall
        name = "targets.json" if args.targets and not args.nh_cost else "summary.json"
        with open(out / name, "w") as fh:
            json.dump(summary, fh, indent=1, default=lambda o: o.tolist() if hasattr(o, "tolist") else str(o))
        print(f"wrote {out / name}")
        return 0
    try:
        frf_rows, keep, r1 = section_frf(args, cache_dir)
        cond_rows, r1b = section_condense(args, keep, cache_dir)
        r1 = {**r1, **r1b}
        rate_rows, crow, r2, chk = section_rates(args, keep, cache_dir)
        for r in rate_rows:
            _RATE[(r["model"], r["mode"])] = r["rj_s"]
        nh_rows, nt_rows, sec_rows, slopes = section_scaling(args, keep, cache_dir, out)
        mem = section_memory(args, cache_dir)
        ph = section_pyharm(args, frf_rows, keep, out)
        nh6 = None if args.no_nh_cost else section_nh_cost(args, cache_dir, out)
    finally:
        if not args.compile_cache:
            shutil.rmtree(cache_dir, ignore_errors=True)
    print("\n" + "=" * 100)
    print("RATIOS (same run)")
    for k, v in {**r1, **r2}.items():
        print(f"  {k:32s} {v:7.2f}")
    wall = now() - t_all
    print(f"\nwall time of the benchmark: {wall:.0f} s; main process ru_maxrss "
          f"{resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024:.0f} MB")
    summary.update(frf=frf_rows, condense=cond_rows, rates=rate_rows, one_contact=crow, check=chk, ratios={**r1, **r2},
                   scaling_nh=nh_rows, scaling_nt=nt_rows, scaling_sectors=sec_rows, slopes=slopes,
                   memory=mem, pyharm=ph, wall_s=wall)
    if nh6 is not None:
        summary.update(nh_cost=nh6[0], nh_cost_exponents=nh6[1], coarse_nt=nh6[2], nh_peers=nh6[3])
    with open(out / "summary.json", "w") as fh:
        json.dump(summary, fh, indent=1, default=lambda o: o.tolist() if hasattr(o, "tolist") else str(o))
    print(f"wrote {out / 'summary.json'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
