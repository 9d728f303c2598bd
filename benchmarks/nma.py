"""The cost of a nonlinear mode (EPMC backbone) against the cost of one forced response
(issue 16: "a backbone of the cyclic model should cost no more than one forced response").

    OPENBLAS_NUM_THREADS=1 python benchmarks/nma.py [--nh 7,15,31] [--repeats 3] [--full]
        [--n0 1100] [--no-compile]

Per Nh (Nt = auto_nt(Nh, 30), the multiple at which the full and cyclic disk agree), on the
Table 1 disk's ND1 family (the cyclic sector, engine order 1): the residual built and compiled
as ``compile="auto"`` would (``--no-compile``: the CasADi VM), then interleaved, minimum of
``--repeats``:

- the forced response ``trace_frf`` over 545-556 Hz with its refined peak (``Branch.peak``) at
  N0, E0 = 5 N: the baseline, measured in the same run;
- the backbone ``backbone`` from 1e-7 to 1e-2 (modal amplitude, m kg^0.5: stuck to slipping)
  at the same N0, E0 = 0, with its default records (those of a trace and the joint's
  stick/slip/open fractions, whose exact-law march per point is a large share at small Nh),
  and with the trace's records only (``same recs``: the like-for-like cost);

and the ratios backbone / forced response, with points and Newton iterations of each.
``--full`` adds the mistuned full disk (2 % stiffness mistuning, seed 1; the backbone of the
mode nearest 551 Hz, the full equations and the condensed ones) at Nh 7.
"""
from __future__ import annotations

import argparse
import time

import numpy as np

import casadi_hbm as ch
from casadi_hbm.harmonics import auto_nt
from casadi_hbm.records import default_records


def _min_time(fn, repeats):
    best, out = float("inf"), None
    for _ in range(repeats):
        t = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t)
    return best, out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--nh", default="7,15,31")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--n0", type=float, default=1100.0)
    ap.add_argument("--full", action="store_true")
    ap.add_argument("--no-compile", action="store_true")
    args = ap.parse_args(argv)
    nhs = [int(v) for v in args.nh.split(",")]
    disk = ch.BladedDisk(n0=args.n0)
    sysm = disk.system("cyclic")
    p_f, p_0 = sysm.p(), sysm.p(E0=0.0)
    print(f"Table 1 disk, ND1, N0 = {args.n0:g} N; min of {args.repeats} repeats, interleaved")
    print(f"{'Nh':>3} {'Nt':>5} {'frf+peak s':>10} {'pts':>4} {'its':>5} "
          f"{'backbone s':>10} {'pts':>4} {'its':>5} {'ratio':>6} {'same recs':>9} "
          f"{'ratio':>6}")
    for nh in nhs:
        res = ch.HBMResidual(sysm, nh=nh, nt=auto_nt(nh, 30))
        if not args.no_compile:
            res.compile()
        ch.trace_frf(res, p_f, 545.0, 556.0)                     # warm-up
        tf = tb = tr = float("inf")
        br = bb = None
        recs = default_records(res)
        for _ in range(args.repeats):
            t, (br, _) = _min_time(lambda: (lambda b: (b, b.peak()))(
                ch.trace_frf(res, p_f, 545.0, 556.0)), 1)
            tf = min(tf, t)
            t, bb = _min_time(lambda: ch.backbone(res, p_0, 1e-7, 1e-2), 1)
            tb = min(tb, t)
            t, _ = _min_time(lambda: ch.backbone(res, p_0, 1e-7, 1e-2, records=recs), 1)
            tr = min(tr, t)
        print(f"{nh:>3} {res.layout.nt:>5} {tf:>10.3f} {br.n_points:>4} "
              f"{br.counters.get('newton_iterations', 0):>5} {tb:>10.3f} {len(bb):>4} "
              f"{bb.counters['newton_iterations']:>5} {tb / tf:>6.2f} {tr:>9.3f} "
              f"{tr / tf:>6.2f}")
    if args.full:
        mis = ch.BladedDisk.mistuned(0.02, seed=1, n0=args.n0)
        fs = mis.system("full")
        res = ch.HBMResidual(fs, nh=7, nt=auto_nt(7, 30))
        if not args.no_compile:
            res.compile()
        p_f, p_0 = fs.p(), fs.p(E0=0.0)
        ch.trace_frf(res, p_f, 545.0, 556.0)
        tf, br = _min_time(lambda: ch.trace_frf(res, p_f, 545.0, 556.0), args.repeats)
        for cond in (False, True):
            tb, bb = _min_time(lambda: ch.backbone(res, p_0, 1e-6, 1e-1, near_hz=551.0,
                                                   condense=cond), args.repeats)
            print(f"mistuned full disk Nh 7: frf {tf:.3f} s ({br.n_points} pts), backbone "
                  f"{'condensed' if cond else 'full eqs'} {tb:.3f} s ({len(bb)} pts), ratio "
                  f"{tb / tf:.2f}; zeta max {np.max(bb.zeta):.5f}")


if __name__ == "__main__":
    main()
