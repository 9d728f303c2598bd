"""Craig-Bampton reduction at scale: time and memory of each stage on a 3D FE solid.

The structure: a steel block of trilinear hexahedra (scikit-fem linear elasticity, consistent
mass), 0.2 m long, ``--shape a:b:c`` giving a s x b s x c s elements of one size (default 4:2:1,
0.2 x 0.1 x 0.05 m, a compact solid; 8:4:1 a plate ten elements thick), clamped at x = 0,
with a contact patch of n_patch x n_patch nodes on its top face near the free end (3 DOFs
each), a force node and a response node (the two free-end corners) as the boundary: nb = 3
(n_patch^2 + 2).  Each size runs in a fresh process, so its peak RSS is its own.

    OPENBLAS_NUM_THREADS=1 python benchmarks/fe_reduction.py            # 1e4 and 1e5 DOFs
    OPENBLAS_NUM_THREADS=1 python benchmarks/fe_reduction.py --dofs 3e4 --modes 30 --check
    OPENBLAS_NUM_THREADS=1 python benchmarks/fe_reduction.py --dofs 1e4 1e5 --shape 8:4:1
    OPENBLAS_NUM_THREADS=1 MKL_NUM_THREADS=1 python benchmarks/fe_reduction.py --model blade \
        --dofs 3e4 1e5 --solver superlu pardiso    # FESector's 5 NDs, the two backends

``--model blade`` times FESector's per-nodal-diameter reduction of the shipped blade-disk
sector (NDs 0, 3, 6, 9, 12 of EO 3, Nh 7; 20 modes) per ``--solver`` (reduction.SOLVERS), each
in a fresh process, and compares the backends' ND-3 models (fixed-interface frequencies, the
reduced natural frequencies, the damped receptance at the kept DOFs); the measured table is in
benchmarks/README.md.  The table below is the block (``--model block``, SuperLU).

Measured (Dec 2026, the shared 2-core machine with other jobs on it, one BLAS thread, nb = 306,
30 modes): per stage wall s / CPU s, and the peak RSS (MiB) at the end of the call:

    shape  DOFs    factor         eigen        constraint    proj.  total          peak  L+U
    4:2:1   10080    2.8 /   0.9   3.0 /  1.0   6.0 /  1.9   0.3     12.1 /   3.9   365  6.9e6
    4:2:1  107712  161.2 / 138.5  28.7 / 28.1  60.8 / 51.2   2.0    253.2 / 219.2  7589  3.1e8
    8:4:1   15120    2.6 /   1.5   2.9 /  2.0   3.4 /  2.6   0.3      9.3 /   6.2   496  1.1e7
    8:4:1  108240  126.0 /  80.4  40.0 / 23.8  67.5 / 38.2   1.4    235.4 / 143.6  6342  2.5e8

The sparse LU of K_ii (SuperLU, minimum degree on A^T + A, single-threaded) dominates: its
fill (L + U) sets the factorisation time, the memory and the cost of every solve (the nb
constraint-mode solves, ARPACK's shift-invert solves).  At 1e5 DOFs this is 2.4-3.7 min of
CPU and 6-7.5 GiB for these solids, not the minute and few GiB aimed at.  A probe with the
supernodal Cholesky CHOLMOD (cvxopt's bundled one, not a dependency) on the 4:2:1 K_ii: the
factorisation 43 s wall (SuperLU 161-203 s) and 3.7 GiB peak, but its 306 solves 132 s wall
(SuperLU 61-73 s): a faster factor alone does not reach the aim; the solves need a blocked,
multithreaded backend too.
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time

import numpy as np

LX = 0.2
E, NU, RHO = 2.1e11, 0.3, 7850.0


def elastic_block(target_dofs, n_patch=10, shape=(4, 2, 1)):
    """(K, M, boundary) of the block with about ``target_dofs`` free DOFs (elements a s x b s x
    c s for ``shape`` (a, b, c)): sparse csr K, M and the boundary DOF indices (patch, force
    node, response node)."""
    try:
        import skfem
        from skfem.helpers import dot
        from skfem.models.elasticity import lame_parameters, linear_elasticity
    except ImportError:
        raise SystemExit('this benchmark needs scikit-fem: pip install "casadi-hbm[fe]"') from None
    a, b, c = shape
    s = max(2, int(round((target_dofs / (3.0 * a * b * c)) ** (1.0 / 3.0))))
    ex, ey, ez = a * s, b * s, c * s
    h = LX / ex
    LY, LZ = ey * h, ez * h
    mesh = skfem.MeshHex.init_tensor(np.linspace(0, LX, ex + 1), np.linspace(0, LY, ey + 1),
                                     np.linspace(0, LZ, ez + 1))
    # 2 x 2 x 2 Gauss points integrate the trilinear stiffness and mass exactly
    basis = skfem.Basis(mesh, skfem.ElementVector(skfem.ElementHex1()), intorder=3)
    K = skfem.asm(linear_elasticity(*lame_parameters(E, NU)), basis)

    @skfem.BilinearForm
    def mass(u, v, w):
        return RHO * dot(u, v)

    M = skfem.asm(mass, basis)
    x = mesh.p
    clamped = basis.get_dofs(lambda p: np.isclose(p[0], 0.0)).all()
    free = np.setdiff1d(np.arange(basis.N), clamped)
    pos = -np.ones(basis.N, dtype=np.int64)
    pos[free] = np.arange(free.size)
    # the node ids of the patch: the n_patch x n_patch top-face nodes nearest the free end
    top = np.flatnonzero(np.isclose(x[2], LZ))
    ix = np.rint(x[0, top] / h).astype(int)
    iy = np.rint(x[1, top] / h).astype(int)
    j0 = ey // 2 - n_patch // 2
    patch = top[(ix > ex - 1 - n_patch) & (ix <= ex - 1) & (iy >= j0) & (iy < j0 + n_patch)]
    if patch.size != n_patch ** 2:
        raise SystemExit(f"n_patch = {n_patch} does not fit on a {ey + 1}-node wide face")
    end = np.isclose(x[0], LX) & np.isclose(x[2], LZ)
    corners = [int(np.flatnonzero(end & np.isclose(x[1], y))[0]) for y in (0.0, LY)]
    nodes = np.concatenate([patch, corners])
    boundary = pos[basis.nodal_dofs[:, nodes].T.ravel()]
    return K[free][:, free].tocsr(), M[free][:, free].tocsr(), boundary


def run_one(dofs, modes, n_patch, check, shape):
    import resource

    from casadi_hbm.fe.reduction import craig_bampton, truncation_check
    t0 = time.perf_counter()
    K, M, boundary = elastic_block(dofs, n_patch, shape)
    build_s = time.perf_counter() - t0
    build_rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    cb = craig_bampton(K, M, boundary, n_modes=modes)
    out = dict(n=K.shape[0], nnz=K.nnz, nb=cb.nb, modes=cb.n_modes, build_s=build_s,
               build_peak_mib=build_rss, stages=cb.stages,
               f1_hz=float(cb.fixed_interface_hz[0]), fm_hz=float(cb.fixed_interface_hz[-1]))
    if check:
        tc = truncation_check(cb, K, M, float(cb.fixed_interface_hz[0]))
        out.update(check_s=tc.full_s, check_max_rel=tc.max_rel_err,
                   check_static=tc.static_rel_err, check_dynamic=tc.dynamic_rel_err,
                   check_table=str(tc))
    return out


def run_sector(dofs, modes, solver, save):
    """The per-nodal-diameter reduction of FESector on the blade-disk sector: every distinct ND
    of Nh = 7 harmonics at EO 3 on 24 sectors (0, 3, 6, 9, 12), with ``solver``; ND 3's reduced
    matrices saved to ``save`` (npz) for the comparison of the backends."""
    import resource

    from casadi_hbm.fe.blade import blade_sector
    from casadi_hbm.fe.sector import FESector
    t0 = time.perf_counter()
    fe = blade_sector(target_dofs=int(dofs))
    fs = FESector(fe, engine_order=3, n_modes=modes, solver=solver)
    build_s = time.perf_counter() - t0
    build_rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    nds = sorted({min(fs.nodal_diameter(h), 24 - fs.nodal_diameter(h)) for h in range(8)})
    per_nd = {}
    t0, c0 = time.perf_counter(), time.process_time()
    for nd in nds:
        t1, c1 = time.perf_counter(), time.process_time()
        fs.nd_matrices(nd)
        per_nd[nd] = dict(s=time.perf_counter() - t1, cpu_s=time.process_time() - c1)
    red_s, red_cpu = time.perf_counter() - t0, time.process_time() - c0
    K, C, M = fs.nd_matrices(3)
    nk = fs.kept_dofs.size          # the modal block of K is diag(omega^2), increasing
    np.savez(save, K=K, M=M, C=C, f=np.sqrt(np.diag(K)[nk:].real) / (2 * np.pi))
    return dict(n=fe.ndof, nb=int(fs.kept_dofs.size), face=int(fs.cyclic.right_dofs.size),
                modes=modes, build_s=build_s, build_peak_mib=build_rss, reduction_s=red_s,
                reduction_cpu_s=red_cpu,
                peak_mib=resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
                nds=per_nd, solver=solver)


def compare_nd3(a, b, nb):
    """Relative differences of two ND-3 reductions: fixed-interface frequencies, the reduced
    system's 20 lowest natural frequencies above 1 Hz (the blade without its contacts has
    rigid-body modes) and its damped receptance at the kept DOFs at half the first
    fixed-interface frequency."""
    import scipy.linalg as sla
    A, B = np.load(a), np.load(b)
    df = float(np.max(np.abs(A["f"] - B["f"]) / A["f"]))
    la = sla.eigh(A["K"], A["M"], eigvals_only=True)
    lb = sla.eigh(B["K"], B["M"], eigvals_only=True)
    el = np.flatnonzero(la > (2 * np.pi) ** 2)[:20]
    dn = float(np.max(np.abs(lb[el] - la[el]) / la[el]))
    w = np.pi * A["f"][0]
    G = [np.linalg.solve(X["K"] - w ** 2 * X["M"] + 1j * w * X["C"], np.eye(X["K"].shape[0])
                         )[:nb, :nb] for X in (A, B)]
    dg = float(np.linalg.norm(G[1] - G[0]) / np.linalg.norm(G[0]))
    return df, dn, dg


def main_sector(a):
    import tempfile
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for d in a.dofs:
            for solver in a.solver:
                save = os.path.join(tmp, f"{d:g}_{solver}.npz")
                cmd = [sys.executable, __file__, "--one", "--model", "blade", "--dofs", str(d),
                       "--modes", str(a.modes), "--solver", solver, "--save", save]
                r = subprocess.run(cmd, capture_output=True, text=True)
                if r.returncode:
                    sys.stderr.write(r.stderr)
                    return r.returncode
                row = json.loads(r.stdout.strip().splitlines()[-1])
                row["save"] = save
                rows.append(row)
                print(json.dumps(row), file=sys.stderr, flush=True)
        print(f"blade_sector, FESector(engine_order=3, n_modes={a.modes}): the distinct NDs of "
              f"Nh = 7, OPENBLAS_NUM_THREADS={os.environ.get('OPENBLAS_NUM_THREADS')}, "
              f"MKL_NUM_THREADS={os.environ.get('MKL_NUM_THREADS')}")
        print("per ND wall s (CPU s); peak RSS of the process (mesh, assembly and all the "
              "NDs), MiB")
        print(f"{'DOFs':>7} {'face':>5} {'kept':>4} {'solver':>8} {'build s':>7} | "
              + " ".join(f"{'ND ' + str(k):>13}" for k in rows[0]["nds"])
              + f" | {'all NDs s (CPU)':>16} {'peak MiB':>8}")
        for r in rows:
            print(f"{r['n']:>7} {r['face']:>5} {r['nb']:>4} {r['solver']:>8} {r['build_s']:>7.1f}"
                  " | " + " ".join(f"{v['s']:>6.1f} ({v['cpu_s']:>4.0f})"
                                   for v in r["nds"].values())
                  + f" | {r['reduction_s']:>7.1f} ({r['reduction_cpu_s']:>5.0f}) "
                  f"{r['peak_mib']:>8.0f}")
        for d in a.dofs:
            same = [r for r in rows if r["save"].startswith(os.path.join(tmp, f"{d:g}_"))]
            for r in same[1:]:
                df, dn, dg = compare_nd3(same[0]["save"], r["save"], same[0]["nb"])
                print(f"{same[0]['n']} DOFs, ND 3, {r['solver']} vs {same[0]['solver']}: fixed-"
                      f"interface Hz rel {df:.1e}, reduced natural frequencies rel {dn:.1e}, "
                      f"receptance at the kept DOFs (f1/2) rel {dg:.1e}")
    return 0


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--dofs", type=float, nargs="+", default=[1e4, 1e5])
    ap.add_argument("--modes", type=int, default=30)
    ap.add_argument("--n-patch", type=int, default=10)
    ap.add_argument("--shape", default="4:2:1", help="element counts a:b:c (x, y, z)")
    ap.add_argument("--check", action="store_true", help="also run truncation_check")
    ap.add_argument("--model", choices=("block", "blade"), default="block",
                    help="block: craig_bampton on the clamped solid; blade: FESector's "
                    "per-ND reduction of the blade-disk sector")
    ap.add_argument("--solver", nargs="+", default=None,
                    help="sparse backends to compare (reduction.SOLVERS; each in its own "
                    "process); default auto, and superlu pardiso with --model blade")
    ap.add_argument("--save", help=argparse.SUPPRESS)
    ap.add_argument("--one", action="store_true", help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if a.model == "blade":
        if a.one:
            print(json.dumps(run_sector(a.dofs[0], a.modes, a.solver[0], a.save)))
            return 0
        a.solver = a.solver or ["superlu", "pardiso"]
        return main_sector(a)
    if a.one:
        shape = tuple(int(v) for v in a.shape.split(":"))
        print(json.dumps(run_one(a.dofs[0], a.modes, a.n_patch, a.check, shape)))
        return 0
    rows = []
    for d in a.dofs:
        cmd = [sys.executable, __file__, "--one", "--dofs", str(d), "--modes", str(a.modes),
               "--n-patch", str(a.n_patch), "--shape", a.shape] + (["--check"] if a.check else [])
        r = subprocess.run(cmd, capture_output=True, text=True)
        if r.returncode:
            sys.stderr.write(r.stderr)
            return r.returncode
        rows.append(json.loads(r.stdout.strip().splitlines()[-1]))
    print(f"shape {a.shape}, OPENBLAS_NUM_THREADS={os.environ.get('OPENBLAS_NUM_THREADS')}")
    print("per stage: wall s / CPU s / peak RSS MiB (CPU below wall: the machine was busy)")
    print(f"{'DOFs':>8} {'nb':>4} {'m':>3} {'build s':>8} {'MiB':>6} | " + " | ".join(
        f"{st:>20}" for st in ("factor", "eigen", "constraint", "projection", "total"))
        + " | L+U nnz")
    for r in rows:
        st = r["stages"]
        print(f"{r['n']:>8} {r['nb']:>4} {r['modes']:>3} {r['build_s']:>8.1f} "
              f"{r['build_peak_mib']:>6.0f} | " + " | ".join(
            f"{st[k]['s']:>6.1f} /{st[k]['cpu_s']:>6.1f} /{st[k]['peak_rss_mib']:>6.0f}"
            for k in ("factor", "eigen", "constraint", "projection", "total"))
            + f" | {st['factor']['lu_nnz']:.3g}")
    for r in rows:
        if "check_table" in r:
            print(f"\n{r['n']} DOFs ({r['check_s']:.1f} s):\n{r['check_table']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
