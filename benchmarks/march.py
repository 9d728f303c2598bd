"""The contact march, old (one unrolled SX graph, the tangent rows as literals) against new (a
4-sample step block iterated by ``mapaccum``, the rows as data; laws.march_function).

    OPENBLAS_NUM_THREADS=1 python benchmarks/march.py [--sizes 7x256,15x512,31x1024,63x2048]
        [--contacts 30] [--old-src /work/main] [--old-compile-max 8400] [--repeats 15]
        [--rj-sizes 7x256,15x512,31x1024] [--no-rj]

Part 1, in this process, per (Nh, Nt), old and new interleaved (the minimum over ``--repeats``
rounds): the build, the per-call time on CasADi's VM and compiled, for one contact and mapped
over ``--contacts`` contacts, the fresh compile time (an empty temporary cache) and the size of
the .so.  The old march is compiled only up to ``--old-compile-max`` coefficients x samples (its
gcc time grows faster than the layout: 52 s at 8370, not done after 54 min at 64512).

Part 2 (unless ``--no-rj``): one R+J ``HBMResidual.evaluate`` of the cyclic (1 contact) and
the full (30 contacts) Table 1 disk, VM and compiled (build, first evaluation -- the VM's
SX expansion is built there -- and fresh compile in s), in subprocesses that import the package
from ``--old-src`` (the old march) or from this checkout (the new), alternated twice; the
minimum per case.  Ratios are old / new.
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent


def old_march_function(law, layout, periods=2):
    """The former march: the whole march unrolled as one SX function, the tangent rows
    ``Dm_k``, ``Em_k`` as literal constants (``(dr, w, q[, r]) -> (f, G (Nt x 2Nh+1))``)."""
    import casadi as ca
    import numpy as np
    nt, nc = layout.nt, layout.ncoef
    nsteps = periods * nt + 1
    E = layout.idft
    n = np.arange(nsteps) % nt
    Em = E[n]
    Dm = np.empty((nsteps, nc))
    Dm[0] = E[0] - layout.mean_row
    Dm[1:] = E[n[1:]] - E[(n[1:] - 1) % nt]
    fs, rs, drs, ws = (ca.SX.sym(s) for s in ("f", "r", "dr", "w"))
    q = {nm: ca.SX.sym(nm) for nm in law.params}
    qv = ca.vertcat(*q.values())
    fn = ca.SX(law.step(fs, rs, drs, ws, q))
    parts = [ca.jacobian(fn, v) for v in (fs, drs, rs)]
    live = [not p.is_zero() for p in parts]
    step = ca.Function("step", [fs, rs, drs, ws, qv], [fn, *parts])
    dr, w = ca.SX.sym("dr", nsteps), ca.SX.sym("w", nsteps)
    qsym = ca.SX.sym("q", len(law.params))
    rm = ca.SX.zeros(nsteps)
    f, g = ca.SX(0), ca.SX.zeros(1, nc)
    F_rows, G_rows = [], []
    for k in range(nsteps):
        f, a, b, c = step(f, rm[k], dr[k], w[k], qsym)
        gk = ca.SX.zeros(1, nc)
        if live[0]:
            gk = a * g
        if live[1]:
            gk = gk + b * ca.DM(Dm[k:k + 1, :])
        if live[2]:
            gk = gk + c * ca.DM(Em[k:k + 1, :])
        g = gk
        if k >= nsteps - nt:
            F_rows.append(f)
            G_rows.append(g)
    return ca.Function("old_march", [dr, w, qsym], [ca.vertcat(*F_rows), ca.vertcat(*G_rows)])


def part1(sizes, ncont, old_max, repeats):
    import numpy as np
    from casadi_hbm.codegen import BufferedCall, compile_function
    from casadi_hbm.harmonics import HarmonicLayout
    from casadi_hbm.laws import Jenkins, march_function
    law = Jenkins()
    rows = []
    for nh, nt in sizes:
        lay = HarmonicLayout(nh, nt)
        t0 = time.perf_counter()
        old = old_march_function(law, lay)
        b_old = time.perf_counter() - t0
        t0 = time.perf_counter()
        new = march_function(law, lay)
        vm = new.vm
        b_new = time.perf_counter() - t0
        rng = np.random.default_rng(0)
        rc = rng.standard_normal(lay.ncoef) * 3e-6 / np.arange(1, lay.ncoef + 1)
        rc[1] = 6e-6
        qv = np.array([2e8, 0.3, 1100.0, 700.0, 0.4])
        w = np.asarray(new.loads(qv)).ravel()[new.n]
        dr = new.Dm @ rc
        data = [d.ravel(order="F") for d in new.data]
        nd = len(data)
        f_o, G_o = (np.asarray(v) for v in old(dr, w, qv))
        f_n, G_n = new.evaluate(dr, w, qv)
        err = max(np.abs(f_o.ravel() - f_n).max() / np.abs(f_o).max(),
                  np.abs(G_o - G_n).max() / np.abs(G_o).max())
        one_o, one_n = [dr, w, qv], [dr, w, qv] + data
        many_o = [np.tile(dr, ncont), np.tile(w, ncont), np.tile(qv, ncont)]
        many_n = [np.tile(dr, ncont), np.tile(w, ncont), np.tile(qv, ncont)]

        def mapped_new(g):
            return g.map("m", "serial", ncont, list(range(3, 3 + nd)), [])

        calls = {("VM", "old", 1): (BufferedCall(old), one_o),
                 ("VM", "new", 1): (BufferedCall(vm), one_n),
                 ("VM", "old", ncont): (BufferedCall(old.map(ncont)), many_o),
                 ("VM", "new", ncont): (BufferedCall(mapped_new(vm)), many_n + data)}
        comp = {}
        with tempfile.TemporaryDirectory() as tmp:
            for tag, fun in (("old", old), ("new", new.function)):
                if tag == "old" and lay.ncoef * nt > old_max:
                    comp[tag] = None
                    continue
                t0 = time.perf_counter()
                g, info = compile_function(fun, directory=tmp)
                comp[tag] = (time.perf_counter() - t0, os.path.getsize(info["path"]))
                args1 = one_o if tag == "old" else one_n
                calls[("C", tag, 1)] = (BufferedCall(g), args1)
                gm = g.map(ncont) if tag == "old" else mapped_new(g)
                calls[("C", tag, ncont)] = (BufferedCall(gm),
                                            many_o if tag == "old" else many_n + data)
            best = {k: np.inf for k in calls}
            for _ in range(repeats):
                for k, (bc, a) in calls.items():
                    t0 = time.perf_counter()
                    bc(*a)
                    best[k] = min(best[k], time.perf_counter() - t0)
        row = dict(nh=nh, nt=nt, ncoef_nt=lay.ncoef * nt, build_old=b_old, build_new=b_new,
                   rel_err=err, compile_old=comp["old"] and comp["old"][0],
                   so_old=comp["old"] and comp["old"][1], compile_new=comp["new"][0],
                   so_new=comp["new"][1])
        for (mode, tag, nc_), t in best.items():
            row[f"{mode}_{tag}_{nc_}"] = t
        rows.append(row)
        print(json.dumps(row), flush=True)
    return rows


WORKER = r"""
import json, sys, time, tempfile, numpy as np
import casadi_hbm as ch
spec = json.loads(sys.argv[1])
system = ch.BladedDisk().system(spec["model"])
t0 = time.perf_counter()
res = ch.HBMResidual(system, nh=spec["nh"], nt=spec["nt"])
out = {"build": time.perf_counter() - t0, "src": ch.__file__}
if spec["compile"]:
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        res.compile(directory=tmp)
        out["compile"] = time.perf_counter() - t0
        out["compiled"] = res.compiled
p = system.p()
X = np.random.default_rng(1).standard_normal(res.nx) * 2e-6
om = 2 * np.pi * 550.0
t0 = time.perf_counter()
res.evaluate(X, om, p)
out["first"] = time.perf_counter() - t0
ts = []
for _ in range(spec["repeats"]):
    t0 = time.perf_counter(); res.evaluate(X, om, p); ts.append(time.perf_counter() - t0)
out["rj"] = min(ts)
print(json.dumps(out))
"""


def rj_case(src, model, nh, nt, compile_, repeats):
    env = dict(os.environ, OPENBLAS_NUM_THREADS="1")
    if src is not None:
        env["PYTHONPATH"] = str(src)
    spec = json.dumps(dict(model=model, nh=nh, nt=nt, compile=compile_, repeats=repeats))
    with tempfile.TemporaryDirectory() as cwd:      # not this checkout: '' leads sys.path
        proc = subprocess.run([sys.executable, "-c", WORKER, spec], env=env, cwd=cwd,
                              capture_output=True, text=True, timeout=3600)
    if proc.returncode:
        return {"error": proc.stderr.strip().splitlines()[-1:]}
    return json.loads(proc.stdout.strip().splitlines()[-1])


def part2(sizes, old_src, old_max, repeats):
    rows = []
    for nh, nt in sizes:
        ncoef = 2 * nh + 1
        for model in ("cyclic", "full"):
            for comp in (False, True):
                best = {}
                for _ in range(2):
                    for tag, src in (("old", old_src), ("new", None)):
                        if tag == "old" and comp and ncoef * nt > old_max:
                            continue
                        r = rj_case(src, model, nh, nt, comp, repeats)
                        if "rj" not in r:
                            best[tag] = r
                            continue
                        if tag not in best or r["rj"] < best[tag]["rj"]:
                            best[tag] = r
                row = dict(nh=nh, nt=nt, model=model, compiled=comp,
                           **{f"{k}_{t}": v for t, r in best.items() for k, v in r.items()})
                rows.append(row)
                print(json.dumps(row), flush=True)
    return rows


def fmt(x, scale=1e3, d=3):
    return "-" if x is None else f"{x * scale:.{d}f}"


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default="7x256,15x512,31x1024,63x2048")
    ap.add_argument("--contacts", type=int, default=30)
    ap.add_argument("--old-src", default="/work/main",
                    help="a checkout whose casadi_hbm has the old march (Part 2)")
    ap.add_argument("--old-compile-max", type=int, default=8400)
    ap.add_argument("--repeats", type=int, default=15)
    ap.add_argument("--rj-sizes", default=None, help="the sizes of Part 2 (default --sizes)")
    ap.add_argument("--no-rj", action="store_true")
    a = ap.parse_args(argv)
    sizes = [tuple(int(v) for v in s.split("x")) for s in a.sizes.split(",")]
    print(f"# march per call (ms, min of {a.repeats} interleaved rounds), Jenkins law, one "
          f"contact and mapped over {a.contacts}; compile = fresh, s; .so in kB")
    rows = part1(sizes, a.contacts, a.old_compile_max, a.repeats)
    nc = a.contacts
    hdr = (f"{'Nh':>3} {'Nt':>5} | {'VM old':>8} {'VM new':>8} {'x':>5} | {'C old':>8} "
           f"{'C new':>8} {'x':>5} | {'VM30 old':>9} {'VM30 new':>9} {'x':>5} | {'C30 old':>8} "
           f"{'C30 new':>8} {'x':>5} | {'comp old':>8} {'comp new':>8} | {'so old':>7} "
           f"{'so new':>7} | {'build o':>7} {'build n':>7} | rel.err")
    print(hdr)
    for r in rows:
        def g(k):
            return r.get(k)

        def ratio(o, n):
            return "-" if g(o) is None or g(n) is None else f"{g(o) / g(n):.2f}"
        print(f"{r['nh']:>3} {r['nt']:>5} | {fmt(g('VM_old_1')):>8} {fmt(g('VM_new_1')):>8} "
              f"{ratio('VM_old_1', 'VM_new_1'):>5} | {fmt(g('C_old_1')):>8} "
              f"{fmt(g('C_new_1')):>8} {ratio('C_old_1', 'C_new_1'):>5} | "
              f"{fmt(g(f'VM_old_{nc}')):>9} {fmt(g(f'VM_new_{nc}')):>9} "
              f"{ratio(f'VM_old_{nc}', f'VM_new_{nc}'):>5} | {fmt(g(f'C_old_{nc}')):>8} "
              f"{fmt(g(f'C_new_{nc}')):>8} {ratio(f'C_old_{nc}', f'C_new_{nc}'):>5} | "
              f"{fmt(r['compile_old'], 1, 1):>8} {fmt(r['compile_new'], 1, 1):>8} | "
              f"{fmt(r['so_old'], 1e-3, 0):>7} {fmt(r['so_new'], 1e-3, 0):>7} | "
              f"{r['build_old']:>7.2f} {r['build_new']:>7.2f} | {r['rel_err']:.1e}")
    if a.no_rj:
        return
    print(f"\n# R+J HBMResidual.evaluate (ms, min of {a.repeats} x 2 alternated processes); "
          f"old = {a.old_src}")
    rj_sizes = sizes if a.rj_sizes is None else [tuple(int(v) for v in s.split("x"))
                                                 for s in a.rj_sizes.split(",")]
    rows = part2(rj_sizes, a.old_src, a.old_compile_max, a.repeats)
    print(f"{'Nh':>3} {'Nt':>5} {'model':>6} {'mode':>4} | {'R+J old':>9} {'R+J new':>9} "
          f"{'x':>5} | {'build o':>7} {'build n':>7} | {'1st o':>7} {'1st n':>7} | {'comp o':>7} "
          f"{'comp n':>7}")
    for r in rows:
        o, n = r.get("rj_old"), r.get("rj_new")
        x = "-" if o is None or n is None else f"{o / n:.2f}"
        print(f"{r['nh']:>3} {r['nt']:>5} {r['model']:>6} {'C' if r['compiled'] else 'VM':>4} | "
              f"{fmt(o, 1e3, 2):>9} {fmt(n, 1e3, 2):>9} {x:>5} | {fmt(r.get('build_old'), 1, 2):>7} "
              f"{fmt(r.get('build_new'), 1, 2):>7} | {fmt(r.get('first_old'), 1, 2):>7} "
              f"{fmt(r.get('first_new'), 1, 2):>7} | {fmt(r.get('compile_old'), 1, 1):>7} "
              f"{fmt(r.get('compile_new'), 1, 1):>7}")


if __name__ == "__main__":
    main()
