"""Linear limits: the HBM solution equals the complex receptance solve harmonic by harmonic."""
import numpy as np

import casadi_hbm as ch
from casadi_hbm.solve import solve_at

from conftest import complex_solution


def chain_system():
    n = 3
    K = np.array([[2e4, -1e4, 0], [-1e4, 2e4, -1e4], [0, -1e4, 1e4]])
    C = 0.02 * K + 0.1 * np.eye(n)
    M = np.diag([1.0, 1.5, 0.7])
    b = np.array([0.0, 1.0, -1.0])
    return ch.MechanicalSystem(
        M=M, C=C, K=K,
        forcing=[ch.Forcing(1, np.array([1.0, 0, 0]), np.array([0, 0.5, 0]), scale="E"),
                 ch.Forcing(3, np.array([0, 0, 2.0]), scale=0.3),
                 ch.Forcing(0, np.array([0.1, 0, 0]))],
        contacts=[ch.Contact(b=b, kx=3e4, mu="mu", n0="N")],
        params={"E": 2.0, "mu": 0.3, "N": 1.0})


def test_no_contact_equals_complex_solve():
    s = chain_system()
    lin = ch.MechanicalSystem(M=s.M, C=s.C, K=s.K, forcing=s.forcing, params={"E": 2.0})
    r = ch.HBMResidual(lin, nh=4, nt=16)
    for w in (5.0, 80.0, 140.0):
        X = r.linear_solution(w, lin.p())
        Xc = complex_solution(lin, 4, w, lin.p())
        np.testing.assert_allclose(X, Xc, rtol=1e-12, atol=1e-14)
        np.testing.assert_allclose(r.residual(Xc, w, lin.p()), 0, atol=1e-11)


def test_huge_slip_limit_is_bonded_and_zero_limit_is_frictionless():
    s = chain_system()
    r = ch.HBMResidual(s, nh=4, nt=32)
    for w in (30.0, 120.0):
        bonded = solve_at(r, w, s.p(N=1e9))
        assert bonded.success
        np.testing.assert_allclose(bonded.x, complex_solution(s, 4, w, s.p(), kx_bonded=3e4),
                                   rtol=1e-10, atol=1e-14)
        free = solve_at(r, w, s.p(mu=0.0))
        assert free.success
        np.testing.assert_allclose(free.x, complex_solution(s, 4, w, s.p()), rtol=1e-10, atol=1e-14)


def test_cyclic_linear_limits_per_nodal_diameter(disk):
    """The cyclic coupling k_d(2 - 2cos(2 pi h EO/Nb)) per harmonic, against a complex solve."""
    s = disk.system("cyclic")
    r = ch.HBMResidual(s, nh=3, nt=32)
    w = 2 * np.pi * 550.0
    np.testing.assert_allclose(solve_at(r, w, s.p(mu=0.0)).x, complex_solution(s, 3, w, s.p()),
                               rtol=1e-10, atol=1e-16)
    np.testing.assert_allclose(solve_at(r, w, s.p(N0=1e9)).x,
                               complex_solution(s, 3, w, s.p(), kx_bonded=disk.kx),
                               rtol=1e-10, atol=1e-16)
