"""Craig-Bampton reduction (casadi_hbm.fe.reduction): a cantilever Euler-Bernoulli beam against
its full FE model (frequencies converging with n_modes, the exact static receptance, the
dynamic receptance), the complex Hermitian nodal-diameter matrices of a ring of identical
sectors against the full ring, the HBM response with a Jenkins contact against the unreduced
model, a scikit-fem solid, and bad input."""
import importlib.util
from pathlib import Path

import numpy as np
import pytest
import scipy.linalg as sla
import scipy.sparse as sp

import casadi_hbm as ch
from casadi_hbm.fe.reduction import (F_MAX_MARGIN, CBReduction, TruncationCheck, craig_bampton,
                                     truncation_check)

EI, RHO_A, L = 41.7, 0.78, 0.3        # a 20 x 5 mm steel strip, 0.3 m: f1 ~ 45 Hz


def beam_element(l, ei=EI, rho_a=RHO_A):
    """Euler-Bernoulli element stiffness and consistent mass on (w1, theta1, w2, theta2)."""
    k = ei / l ** 3 * np.array([[12, 6 * l, -12, 6 * l], [6 * l, 4 * l * l, -6 * l, 2 * l * l],
                                [-12, -6 * l, 12, -6 * l], [6 * l, 2 * l * l, -6 * l, 4 * l * l]])
    m = rho_a * l / 420 * np.array([[156, 22 * l, 54, -13 * l],
                                    [22 * l, 4 * l * l, 13 * l, -3 * l * l],
                                    [54, 13 * l, 156, -22 * l],
                                    [-13 * l, -3 * l * l, -22 * l, 4 * l * l]])
    return k, m


def assemble(elements, ndof, l):
    """Sparse K, M of beam elements, each given by the global DOFs (w1, t1, w2, t2)."""
    k, m = beam_element(l)
    rows, cols, kv, mv = [], [], [], []
    for dofs in elements:
        rows.append(np.repeat(dofs, 4))
        cols.append(np.tile(dofs, 4))
        kv.append(k.ravel())
        mv.append(m.ravel())
    ij = (np.concatenate(rows), np.concatenate(cols))
    K = sp.csr_matrix((np.concatenate(kv), ij), shape=(ndof, ndof))
    M = sp.csr_matrix((np.concatenate(mv), ij), shape=(ndof, ndof))
    return K, M


def cantilever(n_el=60):
    """Clamped at x = 0; DOF 2j-2 is w of node j (j = 1..n_el), 2j-1 its rotation."""
    els = [np.array([2 * e, 2 * e + 1, 2 * e + 2, 2 * e + 3]) for e in range(n_el)]
    K, M = assemble(els, 2 * (n_el + 1), L / n_el)
    return K[2:, 2:].tocsr(), M[2:, 2:].tocsr()


def full_hz(K, M):
    return np.sqrt(sla.eigh(K.toarray(), M.toarray(), eigvals_only=True)) / (2 * np.pi)


N_EL = 60
TIP, MID, CONTACT = 2 * N_EL - 2, N_EL - 2, 2 * 40 - 2      # w of nodes 60, 30, 40
BOUNDARY = [TIP, MID, CONTACT]


@pytest.fixture(scope="module")
def beam():
    return cantilever(N_EL)


def test_frequencies_converge_with_n_modes_and_bound_the_full_ones(beam):
    K, M = beam
    f = full_hz(K, M)
    errs = []
    for m in (2, 5, 10, 20):
        cb = craig_bampton(K, M, BOUNDARY, n_modes=m)
        assert isinstance(cb, CBReduction) and cb.K.shape == (3 + m, 3 + m) and cb.n_modes == m
        fr = full_hz(sp.csr_matrix(cb.K), sp.csr_matrix(cb.M))[:4]
        rel = (fr - f[:4]) / f[:4]
        assert np.all(rel > -1e-10)               # Rayleigh-Ritz: upper bounds
        errs.append(rel.max())
    assert all(b < 0.2 * a for a, b in zip(errs, errs[1:])), errs
    assert errs[-1] < 1e-5


def test_reduced_matrices_have_the_craig_bampton_structure(beam):
    K, M = beam
    cb = craig_bampton(K, M, BOUNDARY, n_modes=8, C=1e-5 * K + 2.0 * M)
    nb, m = 3, 8
    for A in (cb.K, cb.M, cb.C):
        assert np.array_equal(A, A.conj().T)
    assert np.abs(cb.M[nb:, nb:] - np.eye(m)).max() < 1e-12
    lam = (2 * np.pi * cb.fixed_interface_hz) ** 2
    assert np.allclose(np.diag(cb.K)[nb:], lam, rtol=1e-12) and not cb.K[:nb, nb:].any()
    # the fixed-interface modes are those of the clamped-boundary model
    inner = np.setdiff1d(np.arange(K.shape[0]), BOUNDARY)
    ref = full_hz(K[inner][:, inner], M[inner][:, inner])[:m]
    assert np.allclose(cb.fixed_interface_hz, ref, rtol=1e-9)
    # the ordering: the boundary DOFs in the order given, then the modes; T q = expand(q)
    T = cb.T
    assert np.array_equal(T[BOUNDARY, :nb], np.eye(nb)) and not T[BOUNDARY, nb:].any()
    for A, Ar in ((K, cb.K), (M, cb.M)):
        P = T.T @ (A @ T)
        assert np.abs(P - Ar).max() < 1e-9 * np.abs(Ar).max()
    assert np.abs(T.T @ ((1e-5 * K + 2.0 * M) @ T) - cb.C).max() < 1e-9 * np.abs(cb.C).max()
    q = np.random.default_rng(2).standard_normal(nb + m)
    assert np.allclose(cb.expand(q), T @ q, rtol=0, atol=1e-14 * np.abs(T @ q).max())
    for st in ("factor", "eigen", "constraint", "projection", "total"):
        assert cb.stages[st]["s"] >= 0 and cb.stages[st]["peak_rss_mib"] > 0


def test_static_response_is_exact_everywhere(beam):
    """A static load on the boundary: K_r^-1 f_r expanded is the full K^-1 f at every DOF
    (the constraint modes span the static response), at any n_modes."""
    K, M = beam
    f = np.zeros(K.shape[0])
    f[[TIP, CONTACT]] = [1.0, -0.4]
    x = sp.linalg.spsolve(K.tocsc(), f)
    for m in (0, 4):
        cb = craig_bampton(K, M, BOUNDARY, n_modes=m)
        xr = cb.expand(np.linalg.solve(cb.K, cb.reduce_force(f)))
        assert np.abs(xr - x).max() < 1e-8 * np.abs(x).max()


def test_truncation_check_exact_static_and_shrinking_dynamic_receptance(beam):
    K, M = beam
    f_max = 3000.0
    dyn = []
    for m in (5, 10, 20):
        tc = truncation_check(craig_bampton(K, M, BOUNDARY, n_modes=m), K, M, f_max)
        assert isinstance(tc, TruncationCheck)
        f = full_hz(K, M)
        # the dense reference itself is good to ~ eps * cond(K) ~ 1e-8 on the lowest mode
        assert np.allclose(tc.f_full_hz, f[f < f_max], rtol=1e-7)
        assert tc.static_rel_err < 1e-8
        dyn.append(tc.dynamic_rel_err)
        assert f[f < f_max][-2] < tc.dynamic_f_hz < f[f < f_max][-1]
    assert dyn[0] > 5 * dyn[1] > 25 * dyn[2], dyn
    text = str(tc)
    assert "static receptance" in text and f"{tc.dynamic_f_hz:.6g}" in text
    assert len(text.splitlines()) == 4 + tc.f_full_hz.size


def test_f_max_keeps_every_fixed_interface_mode_below_the_margin(beam):
    K, M = beam
    inner = np.setdiff1d(np.arange(K.shape[0]), BOUNDARY)
    fi = full_hz(K[inner][:, inner], M[inner][:, inner])
    for f_max in (500.0, 4000.0, 20000.0):
        cb = craig_bampton(K, M, BOUNDARY, f_max=f_max)
        want = fi[fi < F_MAX_MARGIN * f_max]
        assert cb.n_modes == want.size and np.allclose(cb.fixed_interface_hz, want, rtol=1e-9)
        # the rule leaves ~1 % on the highest mode in the band here (0.3-1.2 % measured)
        tc = truncation_check(cb, K, M, f_max)
        assert tc.max_rel_err < 2e-2, str(tc)


# -- a ring of identical sectors: complex Hermitian nodal-diameter matrices ----------------------
NS, NE_RING, NE_BLADE = 8, 4, 6        # sectors; ring and blade elements per sector
K_GROUND = 2e3                          # hub springs on w of each sector's first ring node


def ring_sector():
    """One sector's K, M on [ring nodes 0..NE_RING (the last is the next sector's node 0),
    blade nodes 1..NE_BLADE (root: ring node NE_RING // 2)], two DOFs (w, theta) a node."""
    nr = NE_RING + 1
    blade = lambda j: nr + j - 1 if j else NE_RING // 2          # noqa: E731
    node_dofs = lambda a: [2 * a, 2 * a + 1]                      # noqa: E731
    els = [node_dofs(e) + node_dofs(e + 1) for e in range(NE_RING)]
    els += [node_dofs(blade(j)) + node_dofs(blade(j + 1)) for j in range(NE_BLADE)]
    ndof = 2 * (nr + NE_BLADE)
    K, M = assemble([np.array(e) for e in els], ndof, 0.05)
    K = K + sp.csr_matrix(([K_GROUND], ([0], [0])), shape=K.shape)
    right = np.array(node_dofs(NE_RING))
    return K, M, np.array(node_dofs(0)), right, 2 * (nr + NE_BLADE - 1)   # tip w last


def nodal_diameter(K, M, left, right, k):
    """T^H K T, T^H M T with the right face u_right = exp(i k 2 pi / NS) u_left."""
    n = K.shape[0]
    keep = np.setdiff1d(np.arange(n), right)
    T = sp.lil_matrix((n, keep.size), dtype=complex)
    T[keep, np.arange(keep.size)] = 1.0
    pos = {d: j for j, d in enumerate(keep)}
    for r, lft in zip(right, left):
        T[r, pos[lft]] = np.exp(1j * k * 2 * np.pi / NS)
    T = T.tocsr()
    return (T.conj().T @ K @ T).tocsr(), (T.conj().T @ M @ T).tocsr(), keep


def full_ring(K, M, right):
    """The NS sectors assembled: sector s's right face is sector s+1's left (node 0)."""
    n = K.shape[0]
    keep = np.setdiff1d(np.arange(n), right)
    per = keep.size
    shape = (NS * per, NS * per)
    out = []
    for A in (K.tocoo(), M.tocoo()):
        rows, cols = [], []
        for s in range(NS):
            glob = np.empty(n, dtype=int)
            glob[keep] = s * per + np.arange(per)
            glob[right] = ((s + 1) % NS) * per + np.arange(right.size)  # left DOFs come first
            rows.append(glob[A.row])
            cols.append(glob[A.col])
        out.append(sp.csr_matrix((np.tile(A.data, NS), (np.concatenate(rows),
                                                         np.concatenate(cols))), shape=shape))
    return out


def test_complex_hermitian_nodal_diameter_against_the_full_ring():
    K, M, left, right, tip = ring_sector()
    assert np.array_equal(left, [0, 1])
    f_ring = full_hz(*full_ring(K, M, right))
    nd = 2
    Kk, Mk, keep = nodal_diameter(K, M, left, right, nd)
    assert np.iscomplexobj(Kk.data) and abs(Kk - Kk.conj().T).max() < 1e-12 * abs(Kk).max()
    f_nd = np.sqrt(sla.eigh(Kk.toarray(), Mk.toarray(), eigvals_only=True)) / (2 * np.pi)
    # the ND-2 family is in the ring's spectrum, twice (ND 2 and ND NS - 2)
    for f in f_nd[:6]:
        assert np.sum(np.isclose(f_ring, f, rtol=1e-9)) == 2
    boundary = [int(np.flatnonzero(keep == tip)[0]), 0]       # blade tip w, the hub's w
    errs = []
    for m in (2, 6, 12):
        cb = craig_bampton(Kk, Mk, boundary, n_modes=m)
        assert np.iscomplexobj(cb.K) and np.array_equal(cb.K, cb.K.conj().T)
        assert np.abs(cb.M[2:, 2:] - np.eye(m)).max() < 1e-12
        fr = np.sqrt(sla.eigvalsh(cb.K, cb.M)[:3]) / (2 * np.pi)
        ring = np.array([f_ring[np.argmin(abs(f_ring - f))] for f in f_nd[:3]])
        rel = (fr - ring) / ring
        assert np.all(rel > -1e-9)
        errs.append(rel.max())
        tc = truncation_check(cb, Kk, Mk, f_nd[3])
        assert tc.static_rel_err < 1e-9 and np.allclose(tc.f_full_hz, f_nd[f_nd < f_nd[3]])
    assert errs[0] > 10 * errs[1] > 100 * errs[2] and errs[2] < 2e-5, errs


# -- the HBM response with a Jenkins contact ---------------------------------------------------
def _jenkins_system(M, C, K, b, f):
    return ch.MechanicalSystem(
        M=M, C=C, K=K,
        contacts=[ch.Contact(b=b, kx=3e4, mu=0.3, n0=2.0)],
        forcing=[ch.Forcing(harmonic=1, cos_amp=f)])


def test_hbm_response_with_a_jenkins_contact_equals_the_unreduced_one(beam):
    """A grounded Jenkins contact on w of node 40 (kept in the boundary), forced at the tip:
    the CB model's periodic solutions at stick-slip frequencies across the first resonance
    converge to the unreduced model's with n_modes."""
    K, M = beam
    n = K.shape[0]
    C = 1e-5 * K + 2.0 * M
    b = np.zeros(n)
    b[CONTACT] = 1.0
    f = np.zeros(n)
    f[TIP] = 1.0
    nh = 3
    res = ch.HBMResidual(_jenkins_system(M, C, K, b, f), nh=nh, nt=64)
    p = res.system.p()
    omegas = 2 * np.pi * np.array([56.0, 60.0, 66.0])
    full = []
    for w in omegas:
        sol = ch.solve_at(res, w, p)
        assert sol.success
        full.append(sol.x.reshape(n, 2 * nh + 1)[[CONTACT, TIP]])
    # the contact slips: the response is not the bonded or the free linear one
    lin = res.linear_solution(omegas[1], p, kx_bonded=3e4).reshape(n, -1)[[CONTACT, TIP]]
    assert np.abs(full[1] - lin).max() > 0.05 * np.abs(full[1]).max()
    errs = []
    for m in (1, 3, 8):
        cb = craig_bampton(K, M, BOUNDARY, n_modes=m, C=C)
        rres = ch.HBMResidual(_jenkins_system(cb.M, cb.C, cb.K, cb.reduce_rows(b).real,
                                              cb.reduce_force(f).real), nh=nh, nt=64)
        err = 0.0
        for w, xf in zip(omegas, full):
            sol = ch.solve_at(rres, w, rres.system.p())
            assert sol.success
            xr = sol.x.reshape(cb.size, 2 * nh + 1)[[2, 0]]      # CONTACT, TIP in the boundary
            err = max(err, np.abs(xr - xf).max() / np.abs(xf).max())
        errs.append(err)
    assert errs[0] > 5 * errs[1] > 25 * errs[2] and errs[2] < 1e-4, errs


# -- a 3D scikit-fem solid (the benchmark's structure) --------------------------------------------
def _benchmark_module():
    path = Path(__file__).resolve().parents[1] / "benchmarks" / "fe_reduction.py"
    spec = importlib.util.spec_from_file_location("fe_reduction_bench", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_scikit_fem_solid_block():
    pytest.importorskip("skfem")
    bench = _benchmark_module()
    K, M, boundary = bench.elastic_block(2000, n_patch=4)
    cb = craig_bampton(K, M, boundary, n_modes=30)
    tc = truncation_check(cb, K, M, float(cb.fixed_interface_hz[0]))
    assert tc.f_full_hz.size >= 3 and tc.max_rel_err < 1e-3, str(tc)
    assert tc.static_rel_err < 1e-9 and tc.dynamic_rel_err < 1e-2, str(tc)


# -- bad input ----------------------------------------------------------------------------------
def test_bad_boundary_and_mode_counts(beam):
    K, M = beam
    n = K.shape[0]
    cases = [
        (dict(boundary=[]), "non-empty"),
        (dict(boundary=[0, n]), r"out of range: \[120\]; allowed 0..119"),
        (dict(boundary=[-1]), "out of range"),
        (dict(boundary=[3, 5, 3]), r"repeated DOF indices: \[3\]"),
        (dict(boundary=[0.5]), "integer"),
        (dict(boundary=list(range(n))), "no interior"),
        (dict(boundary=[0], n_modes=n), r"n_modes = 120 is out of range; allowed \[0, 119\]"),
        (dict(boundary=[0], n_modes=-1), "n_modes"),
        (dict(boundary=[0], n_modes=None), "neither"),
        (dict(boundary=[0], n_modes=3, f_max=100.0), "both"),
        (dict(boundary=[0], n_modes=None, f_max=-1.0), "f_max"),
        (dict(boundary=[0], n_modes=None, f_max=100.0, sigma=1.0), "sigma"),
    ]
    for kw, msg in cases:
        kw = {"n_modes": 2} | kw
        with pytest.raises(ValueError, match=msg):
            craig_bampton(K, M, **kw)


def test_non_hermitian_input(beam):
    K, M = beam
    Ka = K.tolil()
    Ka[0, 2] *= 1.001
    with pytest.raises(ValueError, match=r"K must be symmetric: max \|K - K\^H\|"):
        craig_bampton(Ka.tocsr(), M, [0], n_modes=2)
    with pytest.raises(ValueError, match="M must be Hermitian"):
        craig_bampton(K, (M * (1 + 0.01j)).tocsr(), [0], n_modes=2)
    with pytest.raises(ValueError, match="C must be 120x120"):
        craig_bampton(K, M, [0], n_modes=2, C=np.eye(3))


def test_free_interior_is_named(beam):
    K, M = beam
    # a free-free beam held only at w of its middle node: the interior rotates about it
    els = [np.array([2 * e, 2 * e + 1, 2 * e + 2, 2 * e + 3]) for e in range(20)]
    Kf, Mf = assemble(els, 42, L / 20)
    with pytest.raises(ValueError, match=r"K_ii .* is singular \(1-norm condition estimate"
                                         r".*: 41 interior DOFs move freely"):
        craig_bampton(Kf, Mf, [20], n_modes=2)
    # a DOF without stiffness: exactly singular, that DOF named
    Kz = K.tolil()
    Kz[5, :] = 0
    Kz[:, 5] = 0
    with pytest.raises(ValueError, match=r"1 interior DOFs move freely, global DOFs 5 "):
        craig_bampton(Kz.tocsr(), M, BOUNDARY, n_modes=2)


@pytest.mark.slow
def test_benchmark_script_small(tmp_path):
    """benchmarks/fe_reduction.py as a script at a small size: its table and its check."""
    pytest.importorskip("skfem")
    import subprocess
    import sys
    script = Path(__file__).resolve().parents[1] / "benchmarks" / "fe_reduction.py"
    r = subprocess.run([sys.executable, str(script), "--dofs", "3000", "--modes", "12",
                        "--n-patch", "4", "--check"], capture_output=True, text=True,
                       cwd=tmp_path, timeout=600)
    assert r.returncode == 0, r.stderr
    lines = r.stdout.splitlines()
    head = [i for i, ln in enumerate(lines) if ln.split()[:3] == ["DOFs", "nb", "m"]][0]
    row = lines[head + 1].split()
    assert int(row[1]) == 3 * (4 * 4 + 2) and int(row[2]) == 12
    static = [ln for ln in lines if ln.startswith("static receptance")][0]
    assert float(static.split("rel err")[1].split()[0]) < 1e-9


def test_shift_and_dense_paths_give_the_same_modes(beam):
    """A shift below the spectrum (its own factor) and the dense solver (n_modes = the whole
    interior) find the same fixed-interface modes as ARPACK at shift 0 (the K_ii factor)."""
    K, M = beam
    a = craig_bampton(K, M, BOUNDARY, n_modes=6)
    b = craig_bampton(K, M, BOUNDARY, n_modes=6, sigma=-(2 * np.pi * 10.0) ** 2)
    assert a.info["eigen_solver"] == b.info["eigen_solver"] == "arpack"
    assert np.allclose(a.fixed_interface_hz, b.fixed_interface_hz, rtol=1e-10)
    ni = K.shape[0] - len(BOUNDARY)
    c = craig_bampton(K, M, BOUNDARY, n_modes=ni)
    assert c.info["eigen_solver"] == "dense" and c.n_modes == ni
    assert np.allclose(c.fixed_interface_hz[:6], a.fixed_interface_hz, rtol=1e-7)
    # every mode kept: the reduced model is the full one (a change of basis)
    assert np.allclose(full_hz(sp.csr_matrix(c.K), sp.csr_matrix(c.M))[:10],
                       full_hz(K, M)[:10], rtol=1e-7)


# -- the sparse backends (solver=): MKL PARDISO against SuperLU -----------------------------------
def _receptance(cb, w):
    """The reduced model's damped receptance at its boundary DOFs (nb x nb) at w rad/s."""
    A = cb.K - w ** 2 * cb.M + (0 if cb.C is None else 1j * w * cb.C)
    return np.linalg.solve(A, np.eye(cb.size)[:, :cb.nb])[:cb.nb]


def _ring_nd2():
    K, M, left, right, tip = ring_sector()
    Kk, Mk, keep = nodal_diameter(K, M, left, right, 2)
    return Kk, Mk, [int(np.flatnonzero(keep == tip)[0]), 0]


@pytest.mark.parametrize("case", ["real beam", "complex ring ND 2", "real beam, shifted"])
def test_pardiso_reduction_equals_superlu(beam, case):
    """The PARDISO path (Cholesky of K_ii, real or complex Hermitian; Bunch-Kaufman of the
    shifted pencil) gives SuperLU's reduction: fixed-interface frequencies, the constraint
    modes, the reduced matrices and their receptance at the boundary."""
    pytest.importorskip("pypardiso")
    if case.startswith("real"):
        K, M = beam
        boundary = BOUNDARY
    else:
        K, M, boundary = _ring_nd2()
    C = 1e-5 * K + 2.0 * M
    kw = dict(n_modes=8, C=C, sigma=-(2 * np.pi * 10.0) ** 2 if "shifted" in case else None)
    a = craig_bampton(K, M, boundary, solver="superlu", **kw)
    b = craig_bampton(K, M, boundary, solver="pardiso", **kw)
    assert (a.info["solver"], b.info["solver"]) == ("superlu", "pardiso")
    assert b.K.dtype == a.K.dtype == (complex if "complex" in case else float)
    assert np.allclose(b.fixed_interface_hz, a.fixed_interface_hz, rtol=1e-11, atol=0)
    assert np.abs(b.Psi - a.Psi).max() < 1e-11 * np.abs(a.Psi).max()
    nb = a.nb
    # the boundary blocks, and the modal coupling summed over the modes (each mode's sign or
    # phase is the eigensolver's choice)
    for X, Y in ((b.K[:nb, :nb], a.K[:nb, :nb]), (b.M[:nb, :nb], a.M[:nb, :nb]),
                 (b.C[:nb, :nb], a.C[:nb, :nb]), (b.M[:nb, nb:] @ b.M[nb:, :nb],
                                                  a.M[:nb, nb:] @ a.M[nb:, :nb])):
        assert np.abs(X - Y).max() < 1e-10 * np.abs(Y).max()
    w = np.pi * a.fixed_interface_hz[0]
    Ga, Gb = _receptance(a, w), _receptance(b, w)
    assert np.linalg.norm(Gb - Ga) < 1e-10 * np.linalg.norm(Ga)
    assert b.info["constraint_residual"] < 1e-12
    assert b.stages["factor"]["lu_nnz"] > K.shape[0] - len(boundary)


def test_pardiso_factor_solves_and_frees():
    pytest.importorskip("pypardiso")
    from casadi_hbm.fe.reduction import PardisoFactor
    Kk, _, _ = _ring_nd2()
    A = (Kk + 10.0 * sp.identity(Kk.shape[0])).tocsr()
    rhs = np.random.default_rng(3).standard_normal((A.shape[0], 3)) * (1 + 0.5j)
    for mat, definite in ((A, True), (A, False), (A.real.tocsr(), True)):
        f = PardisoFactor(mat, definite=definite)
        for r in (rhs, rhs[:, 0]):             # a complex right-hand side of a real factor too
            x = f.solve(r)
            assert x.shape == r.shape
            ref = np.linalg.solve(mat.toarray(), r)
            assert np.abs(x - ref).max() < 1e-10 * np.abs(ref).max()
        f.free()
        with pytest.raises(RuntimeError, match="freed"):
            f.solve(rhs)
    # an indefinite matrix is not taken for a positive definite one
    with pytest.raises(RuntimeError, match="PARDISO error -4"):
        PardisoFactor(A.real.tocsr() - 2 * abs(A).max() * sp.identity(A.shape[0]))


def test_solver_choice(beam, monkeypatch):
    import casadi_hbm.fe.reduction as red
    K, M = beam
    with pytest.raises(ValueError, match=r"solver = 'mumps' is not allowed; allowed \['auto', "
                                         r"'superlu', 'pardiso'\]"):
        craig_bampton(K, M, BOUNDARY, n_modes=2, solver="mumps")
    # "auto": SuperLU below PARDISO_MIN_DOFS interior DOFs (the beam has 117)
    assert craig_bampton(K, M, BOUNDARY, n_modes=2).info["solver"] == "superlu"
    pytest.importorskip("pypardiso")
    monkeypatch.setattr(red, "PARDISO_MIN_DOFS", 100)
    assert craig_bampton(K, M, BOUNDARY, n_modes=2).info["solver"] == "pardiso"


def test_pardiso_names_a_free_interior(beam):
    """The singular K_ii is reported as with SuperLU: the free DOFs named."""
    pytest.importorskip("pypardiso")
    K, M = beam
    els = [np.array([2 * e, 2 * e + 1, 2 * e + 2, 2 * e + 3]) for e in range(20)]
    Kf, Mf = assemble(els, 42, L / 20)
    with pytest.raises(ValueError, match=r"K_ii .* is singular .*: 41 interior DOFs move "
                                         "freely"):
        craig_bampton(Kf, Mf, [20], n_modes=2, solver="pardiso")
    Kz = K.tolil()
    Kz[5, :] = 0
    Kz[:, 5] = 0
    with pytest.raises(ValueError, match=r"1 interior DOFs move freely, global DOFs 5 "):
        craig_bampton(Kz.tocsr(), M, BOUNDARY, n_modes=2, solver="pardiso")


def test_fe_sector_nd_matrices_are_the_same_with_pardiso():
    """FESector's reduced ND matrices (real ND 0 and complex ND 3 of the blade-disk sector,
    Rayleigh damping) with PARDISO equal SuperLU's."""
    pytest.importorskip("pypardiso")
    pytest.importorskip("gmsh")
    pytest.importorskip("skfem")
    from casadi_hbm.fe.blade import blade_sector
    from casadi_hbm.fe.sector import FESector
    fe = blade_sector(target_dofs=3000)
    fss = [FESector(fe, engine_order=3, n_modes=10, solver=s) for s in ("superlu", "pardiso")]
    for nd in (0, 3):
        (Ka, Ca, Ma), (Kb, Cb, Mb) = (fs.nd_matrices(nd) for fs in fss)
        assert [fs._reductions[nd].info["solver"] for fs in fss] == ["superlu", "pardiso"]
        assert np.iscomplexobj(Kb) == (nd == 3)
        nk = fss[0].kept_dofs.size
        for X, Y in ((Kb, Ka), (Cb, Ca), (Mb, Ma)):
            assert np.abs(X[:nk, :nk] - Y[:nk, :nk]).max() < 1e-9 * np.abs(Y).max()
        assert np.allclose(np.diag(Kb)[nk:], np.diag(Ka)[nk:], rtol=1e-10, atol=0)
        w = 2 * np.pi * 0.5 * fss[0]._reductions[nd].fixed_interface_hz[0]
        Ga, Gb = (np.linalg.solve(K_ - w ** 2 * M_ + 1j * w * C_, np.eye(K_.shape[0])[:, :nk])
                  [:nk] for K_, C_, M_ in ((Ka, Ca, Ma), (Kb, Cb, Mb)))
        assert np.linalg.norm(Gb - Ga) < 1e-9 * np.linalg.norm(Ga)


@pytest.mark.slow
def test_benchmark_script_compares_the_backends_on_the_blade(tmp_path):
    """benchmarks/fe_reduction.py --model blade at a small size: a row per backend and the
    ND-3 agreement line (both reductions the same to round-off)."""
    for mod in ("pypardiso", "gmsh", "skfem"):
        pytest.importorskip(mod)
    import subprocess
    import sys
    script = Path(__file__).resolve().parents[1] / "benchmarks" / "fe_reduction.py"
    r = subprocess.run([sys.executable, str(script), "--model", "blade", "--dofs", "2000",
                        "--modes", "6", "--solver", "superlu", "pardiso"], capture_output=True,
                       text=True, cwd=tmp_path, timeout=600)
    assert r.returncode == 0, r.stderr
    lines = r.stdout.splitlines()
    rows = [ln.split() for ln in lines if ln.split()[3:4] in (["superlu"], ["pardiso"])]
    assert [row[3] for row in rows] == ["superlu", "pardiso"]
    agree = [ln for ln in lines if "pardiso vs superlu" in ln][0]
    import re
    rels = [float(v) for v in re.findall(r"rel ([-+0-9.e]+[0-9])", agree)]
    assert len(rels) == 3 and max(rels) < 1e-8, agree
