"""Continuation robustness grid on the bladed disk (issue 7): does every case trace 545-556 Hz?

    python benchmarks/robustness.py [--out out/robustness] [--quick]

Grid: N0 in 600..3000 N, A0 in 0..1000 N, Nh in 1..9, E0 in 0.5..50 N (cyclic model, Nt =
max(64, 32*Nh)), the default pseudo-arclength options.  Prints how many runs complete, their
points and Newton iterations, and every failure with its status and message; writes a CSV.
"""
import argparse
import csv
import itertools
import os
import time

import numpy as np

import casadi_hbm as ch


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="out/robustness")
    ap.add_argument("--quick", action="store_true")
    args = ap.parse_args(argv)
    if args.quick:
        grid = dict(nh=[1, 5], n0=[600.0, 3000.0], a0=[0.0, 1000.0], e0=[0.5, 50.0])
    else:
        grid = dict(nh=[1, 3, 5, 7, 9], n0=[600.0, 1100.0, 1500.0, 2000.0, 3000.0],
                    a0=[0.0, 250.0, 500.0, 750.0, 1000.0], e0=[0.5, 2.0, 5.0, 20.0, 50.0])
    os.makedirs(args.out, exist_ok=True)
    disk = ch.BladedDisk()
    opts = ch.ContinuationOptions(progress=False)
    rows = []
    t_all = time.perf_counter()
    for nh in grid["nh"]:
        res = ch.HBMResidual(disk.system("cyclic"), nh=nh, nt=max(64, 32 * nh))
        for n0, a0, e0 in itertools.product(grid["n0"], grid["a0"], grid["e0"]):
            p = res.system.p(N0=n0, A0=a0, E0=e0)
            t0 = time.perf_counter()
            b = ch.trace_frf(res, p, 545.0, 556.0, options=opts)
            rows.append(dict(nh=nh, n0=n0, a0=a0, e0=e0, status=b.status, converged=b.converged,
                             n_points=b.n_points,
                             newton_per_point=float(b.newton_iterations.mean()) if b.n_points else 0,
                             wall_s=time.perf_counter() - t0,
                             peak_amp_m=float(b.records["tip_amp_m"].max()) if b.n_points else np.nan,
                             message=b.message))
    with open(os.path.join(args.out, "robustness.csv"), "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    ok = [r for r in rows if r["converged"]]
    print(f"{len(ok)} of {len(rows)} runs traced the whole range "
          f"({time.perf_counter() - t_all:.1f} s)")
    pts = np.array([r["n_points"] for r in ok])
    its = np.array([r["newton_per_point"] for r in ok])
    if ok:
        print(f"points per run: min {pts.min()}, median {np.median(pts):.0f}, max {pts.max()}; "
              f"Newton iterations per point: median {np.median(its):.2f}, max {its.max():.2f}")
    for r in rows:
        if not r["converged"]:
            print(f"FAILED nh={r['nh']} N0={r['n0']:g} A0={r['a0']:g} E0={r['e0']:g}: "
                  f"{r['status']}: {r['message']}")
    return 0 if len(ok) == len(rows) else 1


if __name__ == "__main__":
    raise SystemExit(main())
