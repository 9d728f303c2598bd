"""Cost of a harmonic set against the full list: the odd harmonics 1, 3, ..., Nh against 0..Nh
on the cyclic Table 1 disk at A0 = 0 (where the odd set is exact), Nt = 1024, 548-556 Hz.

The two residuals are timed interleaved and the minimum of the repeats is kept (the figures
of a shared machine vary by 2x from run to run; their ratio much less):

    OPENBLAS_NUM_THREADS=1 python benchmarks/harmonic_sets.py [--nh 31] [--nt 1024]
"""
import argparse
import time

import numpy as np

import casadi_hbm as ch


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--nh", type=int, default=31)
    ap.add_argument("--nt", type=int, default=1024)
    ap.add_argument("--repeats", type=int, default=4)
    a = ap.parse_args(argv)
    quiet = ch.ContinuationOptions(progress=False)
    sysc = ch.BladedDisk().system("cyclic")
    res = {"full": ch.HBMResidual(sysc, nh=a.nh, nt=a.nt),
           "odd": ch.HBMResidual(sysc, nt=a.nt, harmonics=range(1, a.nh + 1, 2))}
    p, w = sysc.p(A0=0.0), 2 * np.pi * 550.0
    X = {k: r.linear_solution(w, p) for k, r in res.items()}
    t_rj, t_tr, t_pk, peak = ({k: [] for k in res} for _ in range(4))
    for _ in range(15):
        for k, r in res.items():
            r.evaluate(X[k], w, p)
            t = time.perf_counter()
            for _ in range(20):
                r.evaluate(X[k], w, p)
            t_rj[k].append((time.perf_counter() - t) / 20)
    for _ in range(a.repeats):
        for k, r in res.items():
            t = time.perf_counter()
            br = ch.trace_frf(r, p, 548.0, 556.0, options=quiet)
            t_tr[k].append(time.perf_counter() - t)
            t = time.perf_counter()
            peak[k] = br.peak()
            t_pk[k].append(time.perf_counter() - t)
    m = {k: (min(t_rj[k]), min(t_tr[k]), min(t_pk[k])) for k in res}
    for k in res:
        print(f"{k:4s}: unknowns {res[k].nx}, R+J {m[k][0] * 1e3:.2f} ms, trace {m[k][1]:.2f} s, "
              f"peak {m[k][2]:.2f} s, peak amplitude {peak[k].value * 1e3:.9f} mm "
              f"at {peak[k].f_hz:.6f} Hz")
    o, f = m["odd"], m["full"]
    print(f"odd/full: R+J {o[0] / f[0]:.2f}, trace {o[1] / f[1]:.2f}, peak {o[2] / f[2]:.2f}, "
          f"trace + peak {(o[1] + o[2]) / (f[1] + f[2]):.2f}; peak amplitude differs by "
          f"{peak['odd'].value / peak['full'].value - 1:.1e}")


if __name__ == "__main__":
    main()
