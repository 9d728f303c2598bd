"""The FE benchmark of issue 17: file -> reduction -> cyclic-sector friction FRF on the shipped
blade-disk sector (casadi_hbm.fe.blade), per mesh size.

Each size runs in a fresh process (its own peak memory): the sector is generated (gmsh +
scikit-fem), written to a MATLAB file with its sidecar and read back (the import path a user's
model takes), reduced per nodal diameter (the cyclic ND-k matrices, Craig-Bampton onto the
contact, force and response DOFs), and traced around the first bending family at ND EO with the
3D friction patch (FESector), then the peak is refined.  Printed: a table of the stage times
(s), the peak resident memory (GiB), the points, Newton iterations, LU factorisations and GMRES
iterations of the trace, and the peak; ``--csv`` saves it.

    OPENBLAS_NUM_THREADS=1 python benchmarks/fe_frf.py --sizes 10000,100000 --csv fe_frf.csv
"""
from __future__ import annotations

import argparse
import csv
import json
import os
import resource
import subprocess
import sys
import tempfile
import time

COLUMNS = ["target_dofs", "dofs", "pairs", "nh", "nt", "eo", "n_modes", "generate_s", "write_s",
           "read_s", "reduce_s", "build_s", "trace_s", "peak_s", "frf_s", "peak_rss_gib",
           "points", "newton", "factorizations", "krylov", "status", "peak_m", "peak_hz",
           "f_bonded_hz", "unknowns", "condensed"]


def _rss():
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2 ** 20       # KiB -> GiB


def one(size, eo, n_modes, nhs, window):
    import casadi_hbm as ch
    from casadi_hbm.fe import FESector, blade_sector, load_fe_model, save_fe_model
    from casadi_hbm.harmonics import auto_nt
    T = time.perf_counter
    row = {"target_dofs": size, "eo": eo, "n_modes": n_modes}
    t = T()
    fe = blade_sector(target_dofs=size)
    row["generate_s"] = T() - t
    with tempfile.TemporaryDirectory() as tmp:
        path = os.path.join(tmp, "sector.mat")
        t = T()
        save_fe_model(fe, path)
        row["write_s"] = T() - t
        del fe
        t = T()
        fe = load_fe_model(path)
        row["read_s"] = T() - t
    row["dofs"] = fe.ndof
    row["pairs"] = int(fe.node_set("contact_blade").size)
    out = []
    t = T()
    fs = FESector(fe, engine_order=eo, n_modes=n_modes)
    for h in range(max(nhs) + 1):
        fs.harmonic_matrices(h)
    row["reduce_s"] = T() - t
    sysm = fs.system()
    p = sysm.p()
    fb = float(ch.natural_frequencies_hz(sysm, p, h=1, bonded=True)[0])
    row["f_bonded_hz"] = fb
    for nh in nhs:
        r = dict(row, nh=nh)
        t = T()
        res = ch.HBMResidual(sysm, nh=nh, nt=auto_nt(nh))
        r["nt"] = res.layout.nt
        r["build_s"] = T() - t
        opts = ch.ContinuationOptions(progress=False)
        t = T()
        br = ch.trace_frf(res, p, window[0] * fb, window[1] * fb, options=opts)
        r["trace_s"] = T() - t
        c = br.meta.get("counters", {})
        r.update(points=br.n_points, newton=c.get("newton_iterations"),
                 factorizations=c.get("factorizations"), krylov=c.get("krylov_iterations"),
                 status=br.status, condensed=bool(br.meta.get("condensed")),
                 unknowns=(br.Z.shape[1] if br.Z is not None else res.nx))
        t = T()
        if br.n_points >= 3:
            pk = br.peak()
            r.update(peak_m=pk.value, peak_hz=pk.f_hz)
        r["peak_s"] = T() - t
        r["frf_s"] = r["trace_s"] + r["peak_s"]
        r["peak_rss_gib"] = _rss()
        out.append(r)
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sizes", default="10000,100000", help="target DOFs, comma-separated")
    ap.add_argument("--eo", type=int, default=3, help="engine order (ND of harmonic 1)")
    ap.add_argument("--n-modes", type=int, default=20, help="CB modes per nodal diameter")
    ap.add_argument("--nh", default="7", help="harmonic counts, comma-separated")
    ap.add_argument("--window", default="0.9,1.02", help="frequency window / bonded frequency")
    ap.add_argument("--csv", default=None, help="write the table here")
    ap.add_argument("--one", type=int, default=None, help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    nhs = [int(v) for v in a.nh.split(",")]
    window = [float(v) for v in a.window.split(",")]
    if a.one is not None:
        print("ROWS " + json.dumps(one(a.one, a.eo, a.n_modes, nhs, window)), flush=True)
        return 0
    rows = []
    for size in [int(v) for v in a.sizes.split(",")]:
        cmd = [sys.executable, __file__, "--one", str(size), "--eo", str(a.eo), "--n-modes",
               str(a.n_modes), "--nh", a.nh, "--window", a.window]
        t = time.perf_counter()
        run = subprocess.run(cmd, capture_output=True, text=True)
        line = [ln for ln in run.stdout.splitlines() if ln.startswith("ROWS ")]
        if run.returncode or not line:
            print(f"size {size}: failed after {time.perf_counter() - t:.0f} s\n{run.stderr[-2000:]}")
            continue
        rows += json.loads(line[-1][5:])
    head = ["dofs", "pairs", "nh", "reduce_s", "build_s", "trace_s", "peak_s", "frf_s",
            "peak_rss_gib", "points", "newton", "factorizations", "krylov", "status", "peak_m",
            "peak_hz"]
    print(" | ".join(head))
    for r in rows:
        print(" | ".join(f"{r.get(k):.4g}" if isinstance(r.get(k), float) else str(r.get(k))
                         for k in head))
    if a.csv:
        with open(a.csv, "w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=COLUMNS)
            w.writeheader()
            for r in rows:
                w.writerow({k: r.get(k) for k in COLUMNS})
    return 0


if __name__ == "__main__":
    sys.exit(main())
