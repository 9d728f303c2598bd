"""Speed-up of a study with 2 workers against 1, in one run, on the same cases.

    OPENBLAS_NUM_THREADS=1 python benchmarks/study_speedup.py [--workers 2] [--cases 12]
        [--no-compile] [--out DIR]

Full model (30 sectors), Nh = 7, Nt = 240, 545-556 Hz; the cases cycle through N0 = 600, 1124,
3000 N and tuned disks (A0 = 0, 100, 200 N, ...) / 2 % mistuned disks (a new seed each).  The
compiled march is built (or loaded from the disk cache) once before timing.  ``workers = 1``
runs in this process; the pool's time includes starting its processes (spawn, imports) and each
worker's own residual builds.
Both tables must agree (timing columns aside).  The machine's own 2-process scaling is probed
first (a pure-Python loop in 1 and in 2 processes): on a machine whose cores are shared with
other work it bounds what any pool can gain.  Run with OPENBLAS_NUM_THREADS=1 so that the
in-process run uses one BLAS thread like the pool's workers.
"""
import argparse
import concurrent.futures as cf
import multiprocessing as mp
import tempfile
import time
from pathlib import Path

import casadi_hbm as ch
from casadi_hbm import study as st


def cases(n):
    out = []
    for i in range(n):
        level = 0.0 if i % 2 == 0 else 0.02
        out.append(st.Case(model="full", nh=7, nt=240, n0=(600.0, 1124.0, 3000.0)[i % 3],
                           a0=50.0 * i if level == 0 else 0.0, mistuning_level=level,
                           mistuning_seed=i + 1))
    return out


def _spin(n=15_000_000):
    t0 = time.perf_counter()
    s = 0
    for i in range(n):
        s += i
    return time.perf_counter() - t0


def probe(workers):
    """Throughput of `workers` processes against one, on a pure-Python loop (ideal: workers)."""
    t1 = _spin()
    with cf.ProcessPoolExecutor(workers, mp_context=mp.get_context("spawn")) as ex:
        list(ex.map(_spin, [1000] * workers))              # start the processes first
        t0 = time.perf_counter()
        list(ex.map(_spin, [15_000_000] * workers))
        tw = time.perf_counter() - t0
    return workers * t1 / tw


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--cases", type=int, default=12)
    ap.add_argument("--no-compile", action="store_true")
    ap.add_argument("--out", default=None, help="folder for the two studies (default: temporary)")
    a = ap.parse_args()
    compile = not a.no_compile
    cs = cases(a.cases)
    if compile:          # warm the on-disk cache of the compiled march (the same for every case)
        ch.HBMResidual(cs[0].disk().system("full"), nh=7, nt=240).compile()
    print(f"machine probe: {a.workers} processes give {probe(a.workers):.2f}x the throughput "
          "of one (pure-Python loop)")
    root = Path(a.out or tempfile.mkdtemp(prefix="study_speedup_"))
    wall = {}
    for w in (1, a.workers):
        t0 = time.perf_counter()
        r = st.run_study(cs, root / f"workers{w}", workers=w, compile=compile)
        wall[w] = time.perf_counter() - t0
        busy = sum(row["wall_s"] for row in r.rows)
        print(f"workers = {w}: {wall[w]:.1f} s wall for {r.n_run} cases "
              f"(sum of case times {busy:.1f} s)")
    same = (st.read_table(root / "workers1" / "results.csv", drop_timing=True)
            == st.read_table(root / f"workers{a.workers}" / "results.csv", drop_timing=True))
    print(f"speed-up {a.workers} workers vs 1: {wall[1] / wall[a.workers]:.2f}x; "
          f"tables identical (timing aside): {same}; compiled: {compile}; in {root}")
    print(f"machine probe after: {probe(a.workers):.2f}x")


if __name__ == "__main__":
    main()
