"""BLAS threads: the library's own setting (one thread) against the BLAS's default, in one run.

    python benchmarks/blas_threads.py [--repeats 3] [--quick]

Run it WITHOUT OPENBLAS_NUM_THREADS/OMP_NUM_THREADS set: the "BLAS default" column is then what
a user gets without casadi_hbm's limit (OpenBLAS: one thread per core).  Each case is timed
alternately under ``set_blas_threads(1)`` (the library's default) and ``set_blas_threads(None)``
(the BLAS left as loaded), the median of the repeats is printed with the ratio, and the load
average before and after tells how quiet the machine was.  Cases (Table 1 disk, N0 = 1100 N):

- cyclic model, Nh = 31, Nt = 1024, 548-553 Hz (the converged harmonic count);
- full model (120 DOFs), Nh = 7, Nt = 256, 545-556 Hz, condensed (``condense=True``);
- full model, Nh = 7, Nt = 256, 545-556 Hz, uncondensed, VM.
"""
from __future__ import annotations

import argparse
import os
import statistics
import time

import casadi_hbm as ch


def cases(quick):
    disk = ch.BladedDisk()
    nh_c, nt_c = (15, 512) if quick else (31, 1024)
    out = [(f"cyclic, Nh = {nh_c}, Nt = {nt_c}, 548-553 Hz",
            ch.HBMResidual(disk.system("cyclic"), nh=nh_c, nt=nt_c), (548.0, 553.0), "auto")]
    full = ch.HBMResidual(disk.system("full"), nh=7, nt=256)
    out.append(("full, Nh = 7, Nt = 256, 545-556 Hz, condensed", full, (545.0, 556.0), True))
    out.append(("full, Nh = 7, Nt = 256, 545-556 Hz, uncondensed", full, (545.0, 556.0), False))
    return out


def trace(res, f_range, condense):
    opts = ch.ContinuationOptions(progress=False, condense=condense)
    t0 = time.perf_counter()
    br = ch.trace_frf(res, res.system.p(), *f_range, options=opts)
    dt = time.perf_counter() - t0
    if not br.converged:
        raise RuntimeError(f"trace did not complete: {br.status} {br.message}")
    return dt, br.peak()[0]


def blas_default():
    from threadpoolctl import threadpool_info
    return ", ".join(f"{d['internal_api']} {d['num_threads']} threads"
                     for d in threadpool_info() if d["user_api"] == "blas")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--repeats", type=int, default=3, help="timings per setting and case (3)")
    ap.add_argument("--quick", action="store_true", help="cyclic case at Nh = 15, Nt = 512")
    args = ap.parse_args(argv)
    preset = {k: os.environ[k] for k in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS",
                                         "MKL_NUM_THREADS") if k in os.environ}
    print(f"cores {os.cpu_count()}, load average {os.getloadavg()[0]:.2f}; BLAS as loaded: "
          f"{blas_default()}" + (f"; preset {preset} (the default column is not the "
                                 "BLAS's own default)" if preset else ""))
    rows = []
    for name, res, f_range, condense in cases(args.quick):
        trace(res, f_range, condense)                      # warm-up: build caches, condense
        times = {1: [], None: []}
        peaks = {}
        for _ in range(args.repeats):
            for n in (1, None):
                ch.set_blas_threads(n)
                dt, peaks[n] = trace(res, f_range, condense)
                times[n].append(dt)
        ch.set_blas_threads(1)
        t1, td = statistics.median(times[1]), statistics.median(times[None])
        rows.append((name, t1, td, td / t1, abs(peaks[1] / peaks[None] - 1)))
        print(f"  {name}: 1 thread {t1:.2f} s, BLAS default {td:.2f} s, ratio {td / t1:.2f}x "
              f"(peaks agree to {rows[-1][4]:.1e})", flush=True)
    print("\n| case | 1 BLAS thread (casadi_hbm default) | BLAS default | ratio |")
    print("|---|---|---|---|")
    for name, t1, td, r, _ in rows:
        print(f"| {name} | {t1:.2f} s | {td:.2f} s | {r:.2f}x |")
    print(f"\nload average after: {os.getloadavg()[0]:.2f}; median of {args.repeats} alternating "
          "repeats per setting")


if __name__ == "__main__":
    main()
