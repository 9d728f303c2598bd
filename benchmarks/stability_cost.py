"""Cost of the stability record along a trace against the trace itself (issue 14, item 5).

For each case (default: the full 120-DOF Table 1 disk at Nh = 7, Nt = 256, the target; the
cyclic sector at Nh = 7, Nt = 256 and at Nh = 31, Nt = 1024), 545-556 Hz:

- the trace alone (default records), the library's compile rule (a cached compile);
- the same trace with the stability record of this casadi_hbm (``stability_record(res)``:
  time-invariant points exactly from the modal problems, the others by the shift-invert
  covering or followed from the last covering) and with the covering at every point
  (``stability_record(res, track=False, lti=False)``: the algorithm of the previous version),
  interleaved; the record's own seconds are timed inside the trace (a wrapper around it), and
  the ratio is the record's seconds over the trace-alone seconds of the same round;
- the verdicts: the new record against the covering at every point (the same sign at every
  point, the largest difference of max_real), against the dense Hill eigenproblem at a few
  points (``--dense-points``; the full model's dense eig takes 20-80 s a point), and the
  stability events (folds, Neimark-Sacker) of both branches.

Run (one BLAS thread; the machine's load is printed, timings on a loaded machine are noisy):

    OPENBLAS_NUM_THREADS=1 python benchmarks/stability_cost.py [--cases full7,cyclic7,cyclic31]
        [--rounds 2] [--dense-points 2] [--json out.json]
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402

import casadi_hbm as ch  # noqa: E402
from casadi_hbm.bladed_disk import BladedDisk  # noqa: E402
from casadi_hbm.records import Record, default_records  # noqa: E402
from casadi_hbm.residual_cache import compiles  # noqa: E402
from casadi_hbm.stability import (hill_eigenvalues, stability_events,  # noqa: E402
                                  stability_record)

CASES = {"full7": ("full", 7, 256), "cyclic7": ("cyclic", 7, 256),
         "cyclic31": ("cyclic", 31, 1024)}
F_RANGE = (545.0, 556.0)


def load():
    try:
        return os.getloadavg()[0]
    except OSError:
        return float("nan")


def timed(rec):
    """(a record that times rec's calls, the list of their seconds)."""
    secs = []

    def fn(X, omega, p):
        t0 = time.perf_counter()
        v = rec(X, omega, p)
        secs.append(time.perf_counter() - t0)
        return v
    return Record(rec.name, fn), secs


def trace(res, p, records=None):
    opts = ch.ContinuationOptions(progress=False)
    t0 = time.perf_counter()
    br = ch.trace_frf(res, p, *F_RANGE, options=opts, records=records)
    return br, time.perf_counter() - t0


def run_case(tag, rounds, dense_points, cache_dir):
    model, nh, nt = CASES[tag]
    sysm = BladedDisk().system(model)
    res = ch.HBMResidual(sysm, nh=nh, nt=nt)
    if compiles(sysm, "auto", res.layout):
        res.compile(directory=cache_dir)
    p = sysm.p()
    print(f"[{tag}] {model} Nh = {nh}, Nt = {nt}: {res.nx} unknowns "
          f"({'compiled' if res.compile_info.get('compiled') else 'VM'})", flush=True)
    trace(res, p)                                      # warm-up (first-call costs)
    rows = []
    old_br = old_s = None
    for r in range(rounds):
        br0, t_trace = trace(res, p)
        new, s_new = timed(stability_record(res))
        br_new, t_new = trace(res, p, default_records(res) + [new])
        row = {"round": r, "trace_s": t_trace, "n_points": br0.n_points,
               "new_s": float(np.sum(s_new)), "new_x": float(np.sum(s_new)) / t_trace,
               "load": load()}
        if r == 0:                                     # the old way once (it is slow)
            old, s_old = timed(stability_record(res, track=False, lti=False))
            old_br, t_old = trace(res, p, default_records(res) + [old])
            old_s = float(np.sum(s_old))
            row.update(old_s=old_s, old_x=old_s / t_trace)
        rows.append(row)
        print(f"  round {r}: trace {t_trace:.2f} s ({br0.n_points} points); stability new "
              f"{row['new_s']:.2f} s = {row['new_x']:.2f}x the trace"
              + (f", old {row['old_s']:.1f} s = {row['old_x']:.1f}x" if "old_s" in row else "")
              + f" (load {row['load']:.1f})", flush=True)
    # per-point counts of how the new record computed (one more record pass on the branch)
    probe = stability_record(res)
    for i in range(br_new.n_points):
        probe(br_new.X[i], br_new.omega[i], p)
    out = {"case": tag, "model": model, "nh": nh, "nt": nt, "nx": res.nx, "rounds": rows,
           "counts": dict(probe.counts)}
    # verdicts: new vs old at every point (same branch points: the traces are identical)
    a = np.asarray(br_new.records["max_real_floquet"])
    b = np.asarray(old_br.records["max_real_floquet"])
    same_pts = br_new.n_points == old_br.n_points and np.allclose(br_new.omega, old_br.omega)
    out["same_points"] = bool(same_pts)
    if same_pts:
        tol = 1e-9 * br_new.omega
        out["verdict_mismatch"] = int(np.sum((a < tol) != (b < tol)))
        out["max_abs_diff_max_real"] = float(np.nanmax(np.abs(a - b)))
        out["n_nan_new"], out["n_nan_old"] = int(np.isnan(a).sum()), int(np.isnan(b).sum())
    ev_new = [e.as_dict() for e in stability_events(br_new)]
    ev_old = [e.as_dict() for e in stability_events(old_br)]
    out["events_new"], out["events_old"] = ev_new, ev_old
    print(f"  new vs covering at every point: {out.get('verdict_mismatch')} verdicts differ of "
          f"{br_new.n_points}; max |delta max_real| = {out.get('max_abs_diff_max_real'):.3g} 1/s; "
          f"events new {ev_new} old {ev_old}; counts {out['counts']}", flush=True)
    # against the dense eigenproblem at a few points: the first, the peak, the record's
    # largest value
    k_pk = int(np.argmax(br_new.records["tip_amp_m"]))
    picks = [k_pk, int(np.nanargmax(a)), 0, br_new.n_points - 1][:dense_points]
    dense = []
    for i in dict.fromkeys(picks):
        t0 = time.perf_counter()
        lam = hill_eigenvalues(res, br_new.X[i], br_new.omega[i], p)
        td = time.perf_counter() - t0
        w = br_new.omega[i]
        sel = lam[np.argsort(np.abs(lam.imag), kind="stable")[:2 * res.system.ndof]]
        strip = lam[np.abs(lam.imag) <= w / 2 * (1 + 1e-9)]
        dense.append({"index": i, "f_hz": float(br_new.freq_hz[i]),
                      "dense_selection": float(sel.real.max()),
                      "dense_strip": float(strip.real.max()),
                      "new": float(a[i]), "old": float(b[i]) if same_pts else None,
                      "dense_s": td})
        print(f"  dense at point {i} ({br_new.freq_hz[i]:.3f} Hz, {td:.1f} s): max_real of the "
              f"dense strip |Im| <= w/2 {strip.real.max():.10g} (of its selection of the 2 ndof "
              f"smallest |Im| {sel.real.max():.10g}), new {a[i]:.10g}, old {b[i]:.10g} 1/s",
              flush=True)
    out["dense"] = dense
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", default="full7,cyclic7,cyclic31")
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--dense-points", type=int, default=2)
    ap.add_argument("--json", default=None)
    ap.add_argument("--compile-cache", default=None,
                    help="directory of the compiled residuals (default: a temporary one)")
    args = ap.parse_args(argv)
    cases = args.cases.split(",")
    for c in cases:
        if c not in CASES:
            sys.exit(f"--cases: {c!r} is not one of {list(CASES)}")
    with tempfile.TemporaryDirectory() as tmp:
        cache = args.compile_cache or tmp
        out = [run_case(c, args.rounds, args.dense_points, cache) for c in cases]
    print("\ncase      unknowns  points  trace s  stab new s  new/trace  stab old s  old/trace")
    for o in out:
        r0 = o["rounds"][0]
        best = min(o["rounds"], key=lambda r: r["new_x"])
        print(f"{o['case']:9s} {o['nx']:8d} {r0['n_points']:7d} {best['trace_s']:8.2f} "
              f"{best['new_s']:11.2f} {best['new_x']:10.2f} {r0.get('old_s', float('nan')):11.1f} "
              f"{r0.get('old_x', float('nan')):10.1f}")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(out, f, indent=1, default=float)


if __name__ == "__main__":
    main()
