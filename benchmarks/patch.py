"""The cost of a contact patch against its number of nodes, for every built-in law (issue 15,
item 5): 100 nodes should cost about 100 x one node, not more.

    OPENBLAS_NUM_THREADS=1 python benchmarks/patch.py [--nodes 1,10,30,100] [--nh 7]
        [--nt 256] [--laws jenkins,friction2d,friction3d,unilateral,iwan4] [--repeats 15]
        [--paths vm,compiled]

The model: a chain of masses (one per node, plus a free end), each node a contact of the law
between its mass and the ground (``casadi_hbm.contact_patch``; the coordinates of a law with
d > 1 are projections of the mass's motion: 2D (1, 0.3), 3D (1, 0.5, 0.3)), under a harmonic
force at the free end.  Per law, path (CasADi's VM or the generated C) and node count: the
residual's build (and compile), one R+J ``HBMResidual.evaluate`` and its part in the contacts
alone (``contact_forces``), each the minimum of ``--repeats``, the number of nonzeros of J, the
contacts' cost per node, and the per-node cost relative to the law's one-node row
(``per-node ratio``: 1.0 is linear scaling).  Each law's first row is its baseline, measured
in the same run.
"""
from __future__ import annotations

import argparse
import tempfile
import time

import numpy as np
import scipy.sparse as sp

import casadi_hbm as ch

DEFAULTS = {
    "jenkins": {"kx": 1e5, "mu": 0.3, "n0": ("N0", None)},
    "friction2d": {"kt": 1e5, "mu": 0.3, "kn": 1e5, "n0": ("N0", None), "a0": 0.0,
                   "phase": 0.0, "g0": 0.0},
    "friction3d": {"kt": 1e5, "mu": 0.3, "kn": 1e5, "n0": ("N0", None), "a0": 0.0,
                   "phase": 0.0, "g0": 0.0},
    "unilateral": {"kn": 1e5, "gap": 5e-5},
    "iwan4": {"fs": ("N0", None), "kt": 1e5, "chi": -0.5, "beta": 1.0},
}
"""Each law's node parameters (``("N0", None)``: the node's share of the total preload N0;
for the Iwan element of the slip force)."""

ROWS = {2: (1.0, 0.3), 3: (1.0, 0.5, 0.3)}
"""The coordinates of a d-coordinate node as multiples of its mass's motion."""


def chain(n_nodes, law="jenkins", extra=None):
    n = n_nodes + 1
    k = 1e5
    K = sp.diags([-k * np.ones(n - 1), 2 * k * np.ones(n), -k * np.ones(n - 1)], [-1, 0, 1])
    K = sp.csr_matrix(K)
    K[n - 1, n - 1] = k
    M = sp.identity(n) * (1.0 / n)
    C = 1e-4 * K + 1.0 * M
    lw = ch.get_law(law)
    e = np.eye(n)
    if lw.ncoord == 1:
        b = e[:n_nodes]
    else:
        b = np.zeros((n_nodes, lw.ncoord, n))
        for i, w in enumerate(ROWS[lw.ncoord]):
            b[:, i, :] = w * e[:n_nodes]
    params = dict(DEFAULTS.get(law, {}))
    params.update(extra or {})
    params = {name: (("N0", 0.3 / n_nodes if name == "fs" else 1.0 / n_nodes)
                     if v == ("N0", None) else v) for name, v in params.items()}
    contacts = ch.contact_patch(b, law=law, **params)
    return ch.MechanicalSystem(M=M, C=C, K=K, contacts=contacts,
                               forcing=[ch.Forcing(1, e[n - 1], scale="F")],
                               params={"N0": 50.0, "F": 30.0})


def best_time(fn, repeats):
    """The minimum over ``repeats`` calls (the machine is shared: the minimum is the cost)."""
    fn()
    out = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        out.append(time.perf_counter() - t0)
    return float(np.min(out))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--nodes", default="1,10,30,100")
    ap.add_argument("--nh", type=int, default=7)
    ap.add_argument("--nt", type=int, default=256)
    ap.add_argument("--laws", default=",".join(DEFAULTS))
    ap.add_argument("--repeats", type=int, default=15)
    ap.add_argument("--paths", default="vm,compiled")
    args = ap.parse_args(argv)
    nodes = [int(v) for v in args.nodes.split(",")]
    laws = [v for v in args.laws.split(",") if v]
    paths = [v for v in args.paths.split(",") if v]
    bad = [v for v in laws if v not in DEFAULTS] + [v for v in paths if v not in ("vm",
                                                                                  "compiled")]
    if bad:
        raise SystemExit(f"unknown --laws/--paths entries {bad}; allowed laws {list(DEFAULTS)}, "
                         "paths vm, compiled")
    print(f"contact patches, Nh = {args.nh}, Nt = {args.nt}, minimum of {args.repeats}")
    print(f"{'law':>11} {'path':>9} {'nodes':>6} {'nx':>6} {'build s':>8} {'R+J ms':>9} "
          f"{'contacts ms':>12} {'nnz(J)':>9} {'us/node':>9} {'per-node ratio':>15}")
    tmp = tempfile.mkdtemp(prefix="patch_bench_")
    for law in laws:
        for path in paths:
            base = None
            for nn in nodes:
                sysm = chain(nn, law)
                t0 = time.perf_counter()
                res = ch.HBMResidual(sysm, nh=args.nh, nt=args.nt)
                if path == "compiled":
                    res.compile(directory=tmp)
                    if not res.compiled:
                        print(f"{law:>11} {path:>9}  no C compiler: skipped")
                        break
                build = time.perf_counter() - t0
                p = sysm.p()
                X = 2e-4 * np.random.default_rng(0).standard_normal(res.nx)   # partly slipping
                w = 2 * np.pi * 20.0
                _, J, _ = res.evaluate(X, w, p)
                nnz = J.nnz if sp.issparse(J) else int(np.count_nonzero(J))
                t_rj = best_time(lambda: res.evaluate(X, w, p), args.repeats)
                rc = res.Bh @ X
                t_c = best_time(lambda: res.contact_forces(rc, p), args.repeats)
                if base is None:
                    base = t_c
                print(f"{law:>11} {path:>9} {nn:>6} {res.nx:>6} {build:>8.2f} "
                      f"{1e3 * t_rj:>9.3f} {1e3 * t_c:>12.3f} {nnz:>9} {1e6 * t_c / nn:>9.1f} "
                      f"{(t_c / nn) / base:>15.2f}", flush=True)


if __name__ == "__main__":
    main()
