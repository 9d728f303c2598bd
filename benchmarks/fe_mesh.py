"""The parametric blade-disk sector (casadi_hbm.fe.blade, issue 17 item 4) against its mesh
density: DOFs, mesh time, assembly time and peak memory per size, and with ``--nd`` the
bonded structure's nodal-diameter frequencies (first family) converging under refinement.

    OPENBLAS_NUM_THREADS=1 python benchmarks/fe_mesh.py [--targets 3000,10000,30000,100000]
        [--nd 0,1,2,4,12] [--modes 1] [--refine-patch] [--csv out/fe_mesh.csv]

Each size runs in its own process (``--worker``), so its peak RSS (``ru_maxrss``) is its own:
the build (gmsh + scikit-fem) and, with ``--nd``, the cyclic eigen-solves too (one sparse
shift-invert factorisation per nodal diameter).  The bonded structure merges each blade-side
contact DOF into its disk-side twin (``blade.bonded``, exact).  ``rel. change`` is the change
of the ND frequency from the previous (coarser) row.

Measured on a loaded 2-core machine (OPENBLAS_NUM_THREADS=1, default sector: 24 blades, P2,
75 contact pairs at every size), the build alone (``--targets 3000,...,1000000``):

    DOFs      tets     h mm   mesh s   assembly s   peak RSS
    3345      505      29.1    1.7      0.3          0.2 GiB
    98703     19455    4.48    2.6      7.0          0.7 GiB
    292698    62316    3.01    9.1     21.0          1.3 GiB
    980946    220938   1.94   27.8     54.1          3.4 GiB
    2471370   573425   1.41   81.0    203.8          8.5 GiB    (--targets 2500000)

and the bonded first family (``--targets 3000,10000,30000,100000 --nd 0,1,2,4,12``), Hz:

    DOFs     ND 0      ND 1      ND 2      ND 4      ND 12     change (ND 0)
    3345     377.324   377.441   377.572   378.009   378.277
    10413    375.258   375.371   375.498   375.926   376.193   -5.5e-3
    29733    374.852   374.965   375.091   375.517   375.784   -1.1e-3
    98703    373.566   373.678   373.804   374.229   374.492   -3.4e-3

The family is flat in ND (the 40 mm disk is far stiffer than the 6 mm blade) and falls under
refinement (conforming elements are stiff); the steps do not shrink steadily, as the root's
re-entrant edge (a stress singularity) converges slowly and the fixed 75-pair patch grid
is not refined (``--refine-patch`` refines it: 377.3 / 375.3 / 373.8 / 372.3 Hz with 75 /
75 / 125 / 259 pairs).  The five ND solves of the 1e5 row (CyclicSector.frequencies, SuperLU
shift-invert) took 1180 s and 13 GiB, the build 9 s and 0.7 GiB.
"""
from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import time


def worker(target, nds, n_modes, refine_patch=False):
    from casadi_hbm.fe.blade import blade_sector, bonded
    from casadi_hbm.fe.cyclic import CyclicSector
    t0 = time.perf_counter()
    fe = blade_sector(target_dofs=target, refine_patch=refine_patch)
    t_build = time.perf_counter() - t0
    rss_build = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    row = {"target": target, "dofs": fe.ndof, "elements": fe.meta["n_elements"],
           "h_mm": 1e3 * fe.meta["mesh_size"],
           "pairs": int(fe.node_set("contact_blade").size),
           "mesh_s": fe.meta["timings"]["mesh"], "assembly_s": fe.meta["timings"]["assembly"],
           "build_s": t_build, "rss_build_MiB": rss_build}
    if nds:
        t1 = time.perf_counter()
        cs = CyclicSector(bonded(fe))
        freqs = {}
        for nd in nds:
            freqs[nd] = [float(f) for f in cs.frequencies(nd, n=n_modes)]
        row["nd_s"] = time.perf_counter() - t1
        row["freqs"] = freqs
        row["rss_MiB"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    print(json.dumps(row))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--targets", default="3000,10000,30000,100000",
                    help="comma-separated target DOF counts")
    ap.add_argument("--nd", default="", help="nodal diameters, e.g. 0,1,2,4,12 (bonded)")
    ap.add_argument("--modes", type=int, default=1, help="frequencies per nodal diameter")
    ap.add_argument("--refine-patch", action="store_true",
                    help="refine the contact patch with the blade (blade_sector(refine_patch="
                         "True)): more pairs on fine meshes")
    ap.add_argument("--csv", default="", help="also save the table as CSV")
    ap.add_argument("--worker", type=int, default=0, help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    nds = [int(x) for x in a.nd.split(",") if x.strip()]
    if a.worker:
        worker(a.worker, nds, a.modes, a.refine_patch)
        return 0
    rows = []
    for t in [int(x) for x in a.targets.split(",")]:
        cmd = [sys.executable, __file__, "--worker", str(t), "--nd", a.nd,
               "--modes", str(a.modes)] + (["--refine-patch"] if a.refine_patch else [])
        out = subprocess.run(cmd, capture_output=True, text=True, env=dict(os.environ))
        if out.returncode != 0:
            print(f"target {t}: failed\n{out.stderr[-2000:]}")
            break
        rows.append(json.loads(out.stdout.strip().splitlines()[-1]))
        r = rows[-1]
        print(f"target {t}: {r['dofs']} DOFs, build {r['build_s']:.1f} s", flush=True)
    head = (f"{'target':>8} {'DOFs':>8} {'tets':>8} {'h mm':>6} {'pairs':>5} {'mesh s':>7} "
            f"{'asm s':>7} {'RSS MiB':>8}")
    if nds:
        head += f" {'ND s':>7} {'RSS(ND)':>8}" + "".join(f" {'f ND' + str(k):>10}"
                                                          for k in nds)
    print()
    print(head)
    prev = None
    for r in rows:
        line = (f"{r['target']:>8} {r['dofs']:>8} {r['elements']:>8} {r['h_mm']:>6.2f} "
                f"{r['pairs']:>5} {r['mesh_s']:>7.2f} {r['assembly_s']:>7.2f} "
                f"{r['rss_build_MiB']:>8.0f}")
        if nds:
            line += f" {r['nd_s']:>7.1f} {r['rss_MiB']:>8.0f}"
            line += "".join(f" {r['freqs'][str(k)][0]:>10.3f}" for k in nds)
        print(line)
        if nds and prev is not None:
            ch = [r["freqs"][str(k)][0] / prev["freqs"][str(k)][0] - 1 for k in nds]
            print(" " * (len(head) - 11 * len(nds)) + "".join(f" {c:>+10.2e}" for c in ch)
                  + "  (rel. change)")
        prev = r
    if a.csv:
        os.makedirs(os.path.dirname(a.csv) or ".", exist_ok=True)
        keys = ["target", "dofs", "elements", "h_mm", "pairs", "mesh_s", "assembly_s",
                "rss_build_MiB"] + (["nd_s", "rss_MiB"] if nds else [])
        with open(a.csv, "w") as f:
            f.write(",".join(keys + [f"f_nd{k}_hz" for k in nds]) + "\n")
            for r in rows:
                f.write(",".join([str(r[k]) for k in keys]
                                 + [repr(r["freqs"][str(k)][0]) for k in nds]) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
