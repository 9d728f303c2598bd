"""Craig-Bampton reduction at scale: time and memory of each stage on a 3D FE solid.

The structure: a steel block 0.2 x 0.1 x 0.05 m of trilinear hexahedra (scikit-fem linear
elasticity, consistent mass), clamped at x = 0, with a contact patch of n_patch x n_patch
nodes on its top face near the free end (3 DOFs each), a force node and a response node (the
two free-end corners) as the boundary: nb = 3 (n_patch^2 + 2).  Each size runs in a fresh
process, so its peak RSS is its own.

    OPENBLAS_NUM_THREADS=1 python benchmarks/fe_reduction.py            # 1e4 and 1e5 DOFs
    OPENBLAS_NUM_THREADS=1 python benchmarks/fe_reduction.py --dofs 3e4 --modes 30 --check
"""
from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time

import numpy as np

LX, LY, LZ = 0.2, 0.1, 0.05
E, NU, RHO = 2.1e11, 0.3, 7850.0


def elastic_block(target_dofs, n_patch=10):
    """(K, M, boundary) of the block with about ``target_dofs`` free DOFs (elements 4s x 2s x
    s): sparse csr K, M and the boundary DOF indices (patch, force node, response node)."""
    try:
        import skfem
        from skfem.helpers import dot
        from skfem.models.elasticity import lame_parameters, linear_elasticity
    except ImportError:
        raise SystemExit('this benchmark needs scikit-fem: pip install "casadi-hbm[fe]"') from None
    s = max(2, int(round((target_dofs / 24.0) ** (1.0 / 3.0))))
    mesh = skfem.MeshHex.init_tensor(np.linspace(0, LX, 4 * s + 1), np.linspace(0, LY, 2 * s + 1),
                                     np.linspace(0, LZ, s + 1))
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
    h = LX / (4 * s)
    top = np.flatnonzero(np.isclose(x[2], LZ))
    ix = np.rint(x[0, top] / h).astype(int)
    iy = np.rint(x[1, top] / h).astype(int)
    j0 = s - n_patch // 2
    patch = top[(ix > 4 * s - 1 - n_patch) & (ix <= 4 * s - 1) & (iy >= j0) & (iy < j0 + n_patch)]
    if patch.size != n_patch ** 2:
        raise SystemExit(f"n_patch = {n_patch} does not fit on a {2 * s + 1}-node wide face")
    corner = lambda y: int(np.flatnonzero(np.isclose(x[0], LX) & np.isclose(x[1], y)     # noqa: E731
                                          & np.isclose(x[2], LZ))[0])
    nodes = np.concatenate([patch, [corner(0.0), corner(LY)]])
    boundary = pos[basis.nodal_dofs[:, nodes].T.ravel()]
    return K[free][:, free].tocsr(), M[free][:, free].tocsr(), boundary


def run_one(dofs, modes, n_patch, check):
    import resource

    from casadi_hbm.fe.reduction import craig_bampton, truncation_check
    t0 = time.perf_counter()
    K, M, boundary = elastic_block(dofs, n_patch)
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


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--dofs", type=float, nargs="+", default=[1e4, 1e5])
    ap.add_argument("--modes", type=int, default=30)
    ap.add_argument("--n-patch", type=int, default=10)
    ap.add_argument("--check", action="store_true", help="also run truncation_check")
    ap.add_argument("--one", action="store_true", help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if a.one:
        print(json.dumps(run_one(a.dofs[0], a.modes, a.n_patch, a.check)))
        return 0
    rows = []
    for d in a.dofs:
        cmd = [sys.executable, __file__, "--one", "--dofs", str(d), "--modes", str(a.modes),
               "--n-patch", str(a.n_patch)] + (["--check"] if a.check else [])
        r = subprocess.run(cmd, capture_output=True, text=True)
        if r.returncode:
            sys.stderr.write(r.stderr)
            return r.returncode
        rows.append(json.loads(r.stdout.strip().splitlines()[-1]))
    print(f"{'DOFs':>8} {'nb':>4} {'m':>3} {'build s':>8} | " + " | ".join(
        f"{st:>10} s  peak MiB" for st in ("factor", "eigen", "constraint", "projection", "total"))
        + " | L+U nnz")
    for r in rows:
        st = r["stages"]
        print(f"{r['n']:>8} {r['nb']:>4} {r['modes']:>3} {r['build_s']:>8.1f} | " + " | ".join(
            f"{st[k]['s']:>12.2f} {st[k]['peak_rss_mib']:>9.0f}"
            for k in ("factor", "eigen", "constraint", "projection", "total"))
            + f" | {st['factor']['lu_nnz']:.3g}")
    for r in rows:
        if "check_table" in r:
            print(f"\n{r['n']} DOFs ({r['check_s']:.1f} s):\n{r['check_table']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
