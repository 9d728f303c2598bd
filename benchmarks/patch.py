"""The cost of a contact patch against its number of nodes (issue 15, item 5): 100 nodes should
cost about 100 x one node, not more.

    OPENBLAS_NUM_THREADS=1 python benchmarks/patch.py [--nodes 1,10,30,100,300] [--nh 7]
        [--nt 256] [--law jenkins] [--repeats 5] [--compile]

The model: a chain of masses (one per node, plus a free end), each node a contact of ``--law``
between its mass and the ground (``casadi_hbm.contact_patch``; a law with d > 1 coordinates
gets its tangential row on the mass and zero rows for the others), under a harmonic force at
the free end.  Per node count: the residual's build, one R+J ``HBMResidual.evaluate`` (minimum of
``--repeats``, VM or with ``--compile`` the generated C), its part in the contacts alone
(``contact_forces``), the number of nonzeros of J, and the cost per node relative to one node
(``per-node ratio``; 1.0 is linear scaling).  The first row is the baseline, measured in the
same run.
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
}
"""Each law's node parameters (``("N0", None)``: the node's share of the total preload N0)."""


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
        b[:, 0, :] = e[:n_nodes]
    params = dict(DEFAULTS.get(law, {}))
    params.update(extra or {})
    params = {name: (("N0", 1.0 / n_nodes) if v == ("N0", None) else v)
              for name, v in params.items()}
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
    ap.add_argument("--nodes", default="1,10,30,100,300")
    ap.add_argument("--nh", type=int, default=7)
    ap.add_argument("--nt", type=int, default=256)
    ap.add_argument("--law", default="jenkins")
    ap.add_argument("--repeats", type=int, default=15)
    ap.add_argument("--compile", action="store_true")
    args = ap.parse_args(argv)
    nodes = [int(v) for v in args.nodes.split(",")]
    print(f"patch of {args.law!r} nodes, Nh = {args.nh}, Nt = {args.nt}, "
          f"{'compiled' if args.compile else 'VM'}")
    print(f"{'nodes':>6} {'nx':>6} {'build s':>8} {'R+J ms':>9} {'contacts ms':>12} "
          f"{'nnz(J)':>9} {'R+J/node ratio':>15} {'contacts/node ratio':>20}")
    base = None
    tmp = tempfile.mkdtemp(prefix="patch_bench_")
    for nn in nodes:
        sysm = chain(nn, args.law)
        t0 = time.perf_counter()
        res = ch.HBMResidual(sysm, nh=args.nh, nt=args.nt)
        if args.compile:
            res.compile(directory=tmp)
        build = time.perf_counter() - t0
        p = sysm.p()
        X = 2e-4 * np.random.default_rng(0).standard_normal(res.nx)      # partly slipping
        w = 2 * np.pi * 20.0
        _, J, _ = res.evaluate(X, w, p)
        nnz = J.nnz if sp.issparse(J) else int(np.count_nonzero(J))
        t_rj = best_time(lambda: res.evaluate(X, w, p), args.repeats)
        rc = res.Bh @ X
        t_c = best_time(lambda: res.contact_forces(rc, p), args.repeats)
        if base is None:
            base = (nn, t_rj, t_c)
        r1 = (t_rj / nn) / (base[1] / base[0])
        r2 = (t_c / nn) / (base[2] / base[0])
        print(f"{nn:>6} {res.nx:>6} {build:>8.2f} {1e3 * t_rj:>9.3f} {1e3 * t_c:>12.3f} "
              f"{nnz:>9} {r1:>15.2f} {r2:>20.2f}", flush=True)


if __name__ == "__main__":
    main()
