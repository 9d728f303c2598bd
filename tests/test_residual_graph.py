"""The residual's tangent graph ``HBMResidual.f_RG(X, V, omega, p) -> (R, J_X V + J_omega)``
(the design optimisation's constraints) is the same residual as ``f_R`` and ``evaluate``: R to
rounding, the tangent equal to evaluate's ``J_X V + J_omega``, and its own derivatives (what
Ipopt differentiates) equal to those of ``jtimes(f_R) + jacobian(f_R, omega)`` -- for the
bladed disk (smoothed and exact law), a system with two contact laws and numeric contact
parameters, and one with a cubic spring (no contact engine)."""
import casadi as ca
import numpy as np
import pytest

import casadi_hbm as ch


@ch.register_law
class SoftMemory(ch.ContactLaw):
    """A smooth law whose step uses all of (f_prev, r, dr): a relaxing force with a stiffness."""

    name = "test_rg_soft_memory"
    params = ("k", "g")

    def step(self, f, r, dr, w, q):
        return q["k"] * r + q["g"] * ca.tanh(0.5 * f + q["k"] * dr)


def two_laws():
    """2 DOFs: a Jenkins element on DOF 1 (numeric kx, mu; load "Nc"), the soft law between the
    DOFs (k numeric, g a parameter), a cubic-free chain forced on DOF 0."""
    k = 1e4
    K = np.array([[2 * k, -k], [-k, k]])
    contacts = [ch.Contact(b=np.array([0.0, 1.0]), kx=2 * k, mu=0.5, n0="Nc", a0="Ac"),
                ch.Contact(b=np.array([1.0, -1.0]), law="test_rg_soft_memory",
                           law_params={"k": 3e3, "g": "g"})]
    return ch.MechanicalSystem(M=np.eye(2), C=1e-3 * K, K=K, contacts=contacts,
                               forcing=[ch.Forcing(1, np.array([1.0, 0.0]), scale="Fs")],
                               params={"Nc": 2.0, "Ac": 0.5, "g": 0.7, "Fs": 1.0})


def duffing_jenkins():
    """1 DOF with a Jenkins element and a cubic spring (the f_RJ path of evaluate)."""
    return ch.MechanicalSystem(
        M=[[1.0]], C=[[0.5]], K=[[1e4]],
        contacts=[ch.Contact(b=np.array([1.0]), kx=5e4, mu=0.3, n0="N0")],
        cubic_springs=[ch.CubicSpring(b=np.ones(1), k3="k3")],
        forcing=[ch.Forcing(1, np.array([1.0]), scale="E0")],
        params={"N0": 10.0, "k3": 1e9, "E0": 5.0})


CASES = {
    "disk_smooth": lambda disk: (ch.HBMResidual(disk.system("cyclic"), nh=3, nt=60, eps=1e-3),
                                 550.0),
    "disk_exact": lambda disk: (ch.HBMResidual(disk.system("cyclic"), nh=3, nt=60), 550.0),
    "two_laws": lambda disk: (ch.HBMResidual(two_laws(), nh=3, nt=32, eps=1e-2), 12.0),
    "cubic": lambda disk: (ch.HBMResidual(duffing_jenkins(), nh=3, nt=32, eps=1e-2), 17.0),
}


def _point(res, f_hz, seed):
    """A point with partial slip: the linear solution (contacts removed) perturbed, and a
    random direction V of the size of dX/domega."""
    rng = np.random.default_rng(seed)
    omega = 2 * np.pi * f_hz
    p = res.system.p() * (1 + 0.1 * rng.standard_normal(len(res.system.params)))
    X0 = res.linear_solution(omega, p)
    X = X0 * (0.5 + 0.3 * rng.standard_normal(res.nx))
    V = np.linalg.norm(X) / omega * rng.standard_normal(res.nx) / np.sqrt(res.nx)
    return X, V, omega, p


@pytest.fixture(scope="module", params=sorted(CASES))
def case(request, disk):
    return CASES[request.param](disk)


def test_tangent_graph_is_the_residual_and_its_jacobian(case):
    res, f_hz = case
    for seed in range(3):
        X, V, omega, p = _point(res, f_hz, seed)
        R, G = (np.asarray(o).ravel() for o in res.f_RG(X, V, omega, p))
        R_ref = np.asarray(res.f_R(X, omega, p)).ravel()
        R_ev, J, Jw = res.evaluate(X, omega, p)
        AX = res.A(omega) @ X
        scale = np.linalg.norm(AX) + np.linalg.norm(R_ref)
        assert np.linalg.norm(R - R_ref) <= 1e-14 * scale, seed      # (equal to the bit today)
        assert np.linalg.norm(R - R_ev) <= 1e-13 * scale, seed
        G_ref = J @ V + Jw
        assert np.linalg.norm(G - G_ref) <= 1e-10 * np.linalg.norm(G_ref), seed
        JV = J @ V                   # the contacts' (and springs') share of it is not small
        assert np.linalg.norm(JV - res.A(omega) @ V) > 1e-2 * np.linalg.norm(JV), seed


def test_tangent_graph_derivatives_match_those_of_f_R(case):
    """Ipopt differentiates G once (L-BFGS) or twice (exact Hessian): the first derivatives of
    G in X, V, omega and p and a second directional derivative equal those of the generic form
    ``jtimes(f_R) + jacobian(f_R, omega)``."""
    res, f_hz = case
    nx, npar = res.nx, len(res.system.params)
    X, V = ca.MX.sym("X", nx), ca.MX.sym("V", nx)
    w, p = ca.MX.sym("omega"), ca.MX.sym("p", npar)
    R_f = res.f_R(X, w, p)
    G_f = ca.jtimes(R_f, X, V) + ca.jacobian(R_f, w)
    R_g, G_g = res.f_RG(X, V, w, p)
    z = ca.vertcat(X, V, w, p)
    lam = ca.MX.sym("lam", nx)
    d = ca.MX.sym("d", z.numel())

    def derivs(R, G):
        L = ca.dot(lam, G)
        return ca.Function("d", [X, V, w, p, lam, d],
                           [ca.jacobian(G, z), ca.jacobian(R, z),
                            ca.jtimes(ca.gradient(L, z), z, d)])

    f_ref, f_new = derivs(R_f, G_f), derivs(R_g, G_g)
    rng = np.random.default_rng(7)
    Xn, Vn, wn, pn = _point(res, f_hz, 11)
    args = [Xn, Vn, wn, pn, rng.standard_normal(nx), rng.standard_normal(z.numel())]
    for a, b in zip(f_ref(*args), f_new(*args)):
        a, b = np.asarray(ca.densify(a)), np.asarray(ca.densify(b))
        assert np.linalg.norm(a - b) <= 1e-9 * np.linalg.norm(a)
        assert np.linalg.norm(a) > 0


def weighted_contacts():
    """3 DOFs, two Jenkins contacts that share DOF 1, with weights other than +-1."""
    k = 1e4
    K = np.array([[2 * k, -k, 0.0], [-k, 2 * k, -k], [0.0, -k, k]])
    contacts = [ch.Contact(b=np.array([0.5, -1.0, 0.0]), kx=3e4, mu=0.3, n0=5.0, a0=2.0),
                ch.Contact(b=np.array([0.0, 1.0, -0.7]), kx=2e4, mu=0.4, n0=3.0)]
    return ch.MechanicalSystem(M=np.eye(3), C=1e-3 * K, K=K, contacts=contacts,
                               forcing=[ch.Forcing(1, np.array([1.0, 0.0, 0.0]))])


@pytest.mark.parametrize("which", ["cyclic", "weighted", "full"])
def test_evaluate_assembles_the_kernel_jacobian(which, cyclic_small, full_small):
    """evaluate's J_X (dense: A(w) scattered plus the contact blocks added DOF pair by DOF
    pair; sparse: on its fixed pattern) is A(w) + Bh^T blockdiag(dF/dr) Bh with the dense
    triple product, to rounding, and R is A(w) X + Bh^T F - Fe: on the one-sector disk
    (dense), a system whose contacts share a DOF with weights 0.5 and -0.7 (dense) and the
    full disk (sparse), at a point where the contacts stick and slip."""
    res = {"cyclic": cyclic_small, "full": full_small,
           "weighted": ch.HBMResidual(weighted_contacts(), nh=5, nt=64)}[which]
    p = res.system.p()
    w = 2 * np.pi * (550.0 if which != "weighted" else 12.0)
    X = ch.solve_at(res, w, p).x
    X = X + 0.2 * np.abs(X).max() * np.random.default_rng(3).standard_normal(X.size)
    R, J, Jw = res.evaluate(X, w, p)
    assert isinstance(J, np.ndarray) == (which != "full")
    J0 = J.copy()
    J2 = res.evaluate(0.5 * X, 1.1 * w, p)[1]        # the arrays are the caller's
    if which == "full":
        assert J2.indices is not J.indices and J2.data is not J.data
        J2.data[:] = 0.0
        J2.eliminate_zeros()                            # pruning one leaves the next intact
        assert res.evaluate(X, w, p)[1].nnz == J.nnz
    J = J if isinstance(J, np.ndarray) else J.toarray()
    J0 = J0 if isinstance(J0, np.ndarray) else J0.toarray()
    np.testing.assert_array_equal(J, J0)
    nc, m = len(res.system.contacts), res.layout.ncoef
    F, dF = res.contact_forces(res.Bh @ X, p)
    BD = np.zeros((nc * m, nc * m))
    for c in range(nc):
        BD[c * m:(c + 1) * m, c * m:(c + 1) * m] = dF[c]
    assert np.abs(dF).max() > 0 and np.abs(BD - np.diag(np.diag(BD))).max() > 0   # not linear
    Bh = res.Bh.toarray()
    ref = res.A(w).toarray() + Bh.T @ BD @ Bh
    assert np.abs(J - ref).max() <= 1e-13 * np.abs(ref).max()
    Rref = res.A(w) @ X + Bh.T @ F.ravel() - res.excitation(p)
    assert np.abs(R - Rref).max() <= 1e-13 * np.abs(Rref).max()
    np.testing.assert_allclose(Jw, (res.A1 + 2 * w * res.A2) @ X, rtol=1e-13, atol=0)
