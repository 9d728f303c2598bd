"""Exact condensation onto the contact coordinates: the same solutions as the full residual,
exact derivatives, both receptance methods, the bonded linear limit, the auto rule, branches."""
import numpy as np
import pytest

import casadi_hbm as ch
from casadi_hbm.condense import CondensedResidual, condense

from conftest import jenkins_oscillator

W = 2 * np.pi * 550.3


@pytest.mark.parametrize("method", ["modal", "direct"])
@pytest.mark.parametrize("model", ["cyclic", "full"])
def test_condensed_solution_is_the_full_solution(disk, cyclic_small, full_small, model, method):
    res = cyclic_small if model == "cyclic" else full_small
    c = CondensedResidual(res, method=method)
    assert c.method == method and c.nx == len(res.system.contacts) * res.layout.ncoef
    p = res.system.p()
    full = ch.solve_at(res, W, p)
    assert full.success
    Z = c.reduce(full.x)
    scale = np.linalg.norm(res.excitation(p))
    # the full solution zeroes the condensed residual and is recovered from its Z
    assert np.linalg.norm(c.residual(Z, W, p)) / scale < 1e-8
    assert np.linalg.norm(c.expand(Z, W, p) - full.x) < 1e-10 * np.linalg.norm(full.x)
    # Newton on the condensed residual from its own linear start lands on the same solution
    sol = ch.solve_at(c, W, p)
    assert sol.success
    assert np.linalg.norm(c.expand(sol.x, W, p) - full.x) < 1e-9 * np.linalg.norm(full.x)


def test_modal_and_direct_receptances_agree(cyclic_small):
    p = cyclic_small.system.p()
    Z = CondensedResidual(cyclic_small).reduce(ch.solve_at(cyclic_small, W, p).x) * 1.3
    a = CondensedResidual(cyclic_small, method="modal").jacobian(Z, W, p)
    b = CondensedResidual(cyclic_small, method="direct").jacobian(Z, W, p)
    for u, v in zip(a, b):
        assert np.abs(u - v).max() <= 1e-9 * np.abs(v).max()


def test_condensed_jacobian_against_central_differences(cyclic_small):
    c = CondensedResidual(cyclic_small)
    p = cyclic_small.system.p()
    Z = c.reduce(ch.solve_at(cyclic_small, W, p).x)
    Z = Z * (1 + 0.3 * np.sin(np.arange(Z.size)))      # a stick-slip point off the solution
    R, J, Jw = c.jacobian(Z, W, p)
    h = 1e-6 * np.linalg.norm(Z) / np.sqrt(Z.size)
    Jfd = np.column_stack([(c.residual(Z + h * e, W, p) - c.residual(Z - h * e, W, p)) / (2 * h)
                           for e in np.eye(Z.size)])
    assert np.abs(Jfd - J).max() < 1e-6 * np.abs(J).max()
    hw = 1e-3
    Jwfd = (c.residual(Z, W + hw, p) - c.residual(Z, W - hw, p)) / (2 * hw)
    assert np.abs(Jwfd - Jw).max() < 1e-6 * np.abs(Jw).max()


def test_stuck_contact_gives_the_bonded_linear_solution(disk):
    """With a huge friction limit every contact sticks: the condensed solution is the exact
    linear solution with the contacts replaced by springs kx (an independent direct solve)."""
    res = ch.HBMResidual(disk.with_(mu=1e6).system("cyclic"), nh=3, nt=60)
    c = CondensedResidual(res)
    p = res.system.p()
    sol = ch.solve_at(c, W, p)
    assert sol.success
    X = c.expand(sol.x, W, p)
    ref = res.linear_solution(W, p, kx_bonded=disk.kx)
    assert np.linalg.norm(X - ref) < 1e-10 * np.linalg.norm(ref)


def test_condensed_trace_gives_the_same_peak(cyclic_small):
    p = cyclic_small.system.p()
    out = {}
    for mode in (False, True):
        opts = ch.ContinuationOptions(progress=False, condense=mode)
        br = ch.trace_frf(cyclic_small, p, 545, 556, options=opts)
        assert br.converged and br.meta["condensed"] is mode
        assert br.X.shape[1] == cyclic_small.nx                      # full X is recorded
        assert (br.Z is not None) is mode
        out[mode] = br.peak()
    (a1, f1, X1, _), (a2, f2, X2, _) = out[False], out[True]
    assert a2 == pytest.approx(a1, rel=1e-8)
    assert f2 == pytest.approx(f1, abs=1e-6)
    assert np.linalg.norm(X2 - X1) < 1e-6 * np.linalg.norm(X1)


def test_condensed_branch_points_solve_the_full_residual(cyclic_small, tmp_path):
    p = cyclic_small.system.p()
    opts = ch.ContinuationOptions(progress=False, condense=True)
    br = ch.trace_frf(cyclic_small, p, 548, 552, options=opts)
    scale = np.linalg.norm(cyclic_small.excitation(p))
    for X, w in zip(br.X[::7], br.omega[::7]):
        assert np.linalg.norm(cyclic_small.residual(X, w, p)) / scale < 1e-8
    br.save(tmp_path / "b.npz")
    back = ch.Branch.load(tmp_path / "b.npz")
    assert np.array_equal(back.Z, br.Z) and np.array_equal(back.X, br.X)


def test_auto_rule_and_errors(disk, cyclic_small):
    cyc = cyclic_small
    full = ch.HBMResidual(disk.system("full"), nh=7, nt=64)
    ten = ch.HBMResidual(disk.with_(n_sectors=10).system("full"), nh=7, nt=64)
    assert condense(cyc) is cyc                      # tiny: nothing to gain
    assert isinstance(condense(cyc, True), CondensedResidual)
    assert condense(full, "auto") is full            # a dense 450 against a banded 1800
    assert isinstance(condense(ten), CondensedResidual)   # 600 -> 150 unknowns
    assert condense(condense(cyc, True), False) is cyc
    one = ch.HBMResidual(jenkins_oscillator(), nh=3, nt=64)
    assert condense(one) is one                       # nothing to condense away
    with pytest.raises(ValueError, match="condense"):
        condense(cyc, "yes")
    with pytest.raises(ValueError, match="condense"):
        ch.ContinuationOptions(condense="sometimes")
    two = ch.MechanicalSystem(
        M=np.eye(2), C=0.1 * np.eye(2), K=[[2.0, -1.0], [-1.0, 2.0]],
        contacts=[ch.Contact(b=np.array([1.0, 0.0]), kx=10.0, mu=0.3, n0=1.0),
                  ch.Contact(b=np.array([2.0, 0.0]), kx=10.0, mu=0.3, n0=1.0)],
        forcing=[ch.Forcing(1, np.array([1.0, 0.0]))])
    with pytest.raises(ValueError, match="linearly independent"):
        CondensedResidual(ch.HBMResidual(two, nh=1, nt=16))
    with pytest.raises(ValueError, match="method"):
        CondensedResidual(cyc, method="fast")


def test_dense_coordinates_give_the_same_contact_motion(disk):
    """The full 6-sector disk written in dense coordinates x = Q q (Q orthogonal, a stand-in
    for a reduced finite-element model; its tuned cyclic symmetry leaves doubly repeated modes)
    condensed gives the contact motion of the sparse model solved uncondensed."""
    sysm = disk.with_(n_sectors=6).system("full")
    Q = np.linalg.qr(np.random.default_rng(1).standard_normal((sysm.ndof,) * 2))[0]
    rot = lambda A: Q.T @ A.toarray() @ Q  # noqa: E731
    dense = ch.MechanicalSystem(
        M=rot(sysm.M), C=rot(sysm.C), K=rot(sysm.K), params=sysm.params,
        contacts=[ch.Contact(b=Q.T @ c.b, kx=c.kx, mu=c.mu, n0=c.n0, a0=c.a0, phase=c.phase)
                  for c in sysm.contacts],
        forcing=[ch.Forcing(f.harmonic, Q.T @ f.cos_amp, Q.T @ f.sin_amp, scale=f.scale)
                 for f in sysm.forcing])
    res = ch.HBMResidual(sysm, nh=3, nt=60)
    c = CondensedResidual(ch.HBMResidual(dense, nh=3, nt=60))
    assert c.method == "modal"
    p = res.system.p()
    w = 2 * np.pi * 560.0
    ref = ch.solve_at(res, w, p)
    sol = ch.solve_at(c, w, p)
    assert ref.success and sol.success
    Zref = c.reduce(np.kron(Q.T, np.eye(7)) @ ref.x)
    assert np.linalg.norm(sol.x - Zref) < 1e-9 * np.linalg.norm(Zref)
    Xq = c.expand(sol.x, w, p)
    assert np.linalg.norm(np.kron(Q, np.eye(7)) @ Xq - ref.x) < 1e-9 * np.linalg.norm(ref.x)


def test_a_structure_held_by_its_contact_alone_condenses_on_a_reference():
    """A mass that only its Jenkins contact connects to a grounded one (free without the
    contact at every harmonic h >= 1; a static-only spring fixes its mean, as FESector's static
    stick does): the condensation moves the contact's stick stiffness into the linear part
    (reference "auto"), keeps the exact modal receptance, and gives the full residual's
    solutions, stuck and slipping; its Jacobian against central differences."""
    k1, m1, m2, kx = 1e5, 1.0, 0.2, 4e4
    mats = {}

    def hm(h):
        return mats.setdefault(min(h, 1), (np.diag([k1, kx if h == 0 else 0.0]),
                                           np.diag([2.0, 0.5]), np.diag([m1, m2])))

    sysm = ch.MechanicalSystem(
        M=np.diag([m1, m2]), C=np.diag([2.0, 0.5]), K=np.diag([k1, kx]), harmonic_matrices=hm,
        contacts=[ch.Contact(b=np.array([1.0, -1.0]), kx=kx, mu="mu", n0=10.0)],
        forcing=[ch.Forcing(harmonic=1, cos_amp=np.array([1.0, 0.0]), scale="E0")],
        params={"mu": 0.3, "E0": 5.0})
    res = ch.HBMResidual(sysm, nh=5, nt=128)
    cres = CondensedResidual(res)
    assert cres.reference is not None and cres.reference[0] == kx and cres.method == "modal"
    assert CondensedResidual(res, reference=None).method == "direct"
    p = sysm.p()
    f0 = np.sqrt(k1 / (m1 + m2)) / (2 * np.pi)          # the stuck pair's frequency
    slipped = 0
    for f in (0.5 * f0, 0.95 * f0, 1.1 * f0):
        w = 2 * np.pi * f
        s1, s2 = ch.solve_at(res, w, p), ch.solve_at(cres, w, p)
        assert s1.success and s2.success
        X2 = cres.expand(s2.x, w, p)
        np.testing.assert_allclose(X2, s1.x, atol=1e-9 * np.abs(s1.x).max())
        Zb = cres.reduce(res.linear_solution(w, p, kx_bonded=kx))
        slipped += np.linalg.norm(s2.x - Zb) > 1e-3 * np.linalg.norm(Zb)
    assert slipped >= 1                                  # a slipping point among them
    R, J, _ = cres.evaluate(s2.x, w, p)
    h = 1e-7 * np.abs(s2.x).max()
    for i in (0, 1, 3):
        e = np.zeros(cres.nx)
        e[i] = h
        fd = (cres.evaluate(s2.x + e, w, p)[0] - cres.evaluate(s2.x - e, w, p)[0]) / (2 * h)
        np.testing.assert_allclose(J[:, i], fd, rtol=1e-5, atol=1e-6 * np.abs(J).max())


def test_krylov_solves_give_the_lu_trace(full_small, monkeypatch):
    """The condensed full disk (450 unknowns) traced with GMRES on an old LU (solve.ReusedLU,
    forced below its size threshold) has the LU trace's points and peak."""
    import casadi_hbm.continuation as cont
    p = full_small.system.p()
    opts = ch.ContinuationOptions(progress=False, condense=True)
    b1 = ch.trace_frf(full_small, p, 548, 552, options=opts)
    monkeypatch.setattr(cont, "KRYLOV_MIN", 100)
    b2 = ch.trace_frf(full_small, p, 548, 552, options=opts)
    c1, c2 = b1.meta["counters"], b2.meta["counters"]
    assert c1["krylov_iterations"] == 0 < c2["krylov_iterations"]
    assert c2["factorizations"] < 0.5 * c1["factorizations"]
    assert b1.n_points == b2.n_points
    np.testing.assert_allclose(b2.omega, b1.omega, rtol=1e-9)
    assert b2.peak().value == pytest.approx(b1.peak().value, rel=1e-9)
