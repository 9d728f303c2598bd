"""Free decay by the time integration (timesim.free_decay, decay_analysis) against independent
truths: a proportionally damped linear 2-DOF system (closed-form damped modes, and the exact
eigenvalues of the trapezoidal scheme), and the 1-DOF Jenkins oscillator (the exact energy
balance of each half-cycle, and the describing function of the Jenkins element)."""
import numpy as np
import pytest
import scipy.linalg as sla

import casadi_hbm as ch
from casadi_hbm import decay_analysis, free_decay
from casadi_hbm.timesim import TimeOptions

from conftest import jenkins_oscillator

# -- a proportionally damped linear 2-DOF system ------------------------------------------------
K2 = np.array([[2e4, -1e4], [-1e4, 1.5e4]])
M2 = np.diag([1.0, 0.5])
ALPHA, BETA = 2.0, 2e-4                      # C = alpha M + beta K: zeta_i = alpha/2w + beta w/2
F0 = np.array([3.0, -1.0])                   # a static load (harmonic 0), kept by free_decay


def linear2(static=True):
    forcing = [ch.Forcing(1, np.array([1.0, 0.0]), scale="E")]
    if static:
        forcing.append(ch.Forcing(0, F0))
    return ch.MechanicalSystem(M=M2, C=ALPHA * M2 + BETA * K2, K=K2, forcing=forcing,
                               params={"E": 1.0})


def test_linear_modes_decay_with_their_damped_frequency_and_damping_ratio():
    """Started on each undamped mode shape (about the static deflection), the free decay is
    that mode's: omega_d = omega_n sqrt(1 - zeta^2), zeta = alpha / 2 omega_n + beta omega_n / 2.
    The fixed-step trapezoidal scheme adds its period error (omega h)^2 / 12 (3.1e-6 at 1024
    steps per period) and twice that to zeta; against the scheme's exact discrete eigenvalue
    ln((1 + h mu / 2) / (1 - h mu / 2)) / h the analysis is exact up to the sub-sample
    refinement of the extrema (measured 3e-8)."""
    s = linear2()
    w2, Phi = sla.eigh(K2, M2)
    x_static = np.linalg.solve(K2, F0)
    ns = 1024
    for i in range(2):
        wn = float(np.sqrt(w2[i]))
        zeta = ALPHA / (2 * wn) + BETA * wn / 2
        X = np.zeros((2, 3))
        X[:, 0] = x_static
        X[:, 1] = 1e-3 * Phi[:, i]
        fd = free_decay(s, s.p(), X.ravel(), wn, 20, options=TimeOptions(steps_per_period=ns))
        assert fd.status == "complete" and fd.t.size == 20 * ns + 1
        assert fd.t[-1] == pytest.approx(20 * 2 * np.pi / wn, rel=1e-12)
        h = fd.t[1]
        mu = complex(-zeta * wn, wn * np.sqrt(1 - zeta ** 2))
        mu_h = np.log((1 + h * mu / 2) / (1 - h * mu / 2)) / h        # the scheme's eigenvalue
        scheme = (wn * h) ** 2 / 12
        for y in (0, 1, M2 @ Phi[:, i]):                # each DOF and the modal coordinate
            an = fd.analysis(y)
            assert an.n_cycles >= 30
            np.testing.assert_allclose(an.omega_d, wn * np.sqrt(1 - zeta ** 2),
                                       rtol=1.1 * scheme)
            np.testing.assert_allclose(an.omega, wn, rtol=1.1 * scheme)
            np.testing.assert_allclose(an.zeta, zeta, rtol=2.2 * scheme)
            np.testing.assert_allclose(an.omega_d, mu_h.imag, rtol=1e-7)
            np.testing.assert_allclose(an.sigma, -mu_h.real, rtol=1e-7)
            # the amplitude: the modal coordinate's extrema are +-1e-3 exp(-sigma t) (sigma =
            # zeta wn: exact for x(0) = 1e-3 phi, x'(0) = 0), the mean half-swing
            # (1 + cosh(delta / 2)) / 2 times that (delta = sigma T_d); with the scheme's sigma
            if np.ndim(y):
                delta = -mu_h.real * 2 * np.pi / mu_h.imag
                env = 1e-3 * np.exp(mu_h.real * an.t) * (1 + np.cosh(delta / 2)) / 2
                np.testing.assert_allclose(an.amplitude, env, rtol=1e-6)


def test_static_equilibrium_stays_at_rest_without_the_excitation():
    """The excitation (harmonic 1) is removed, the static load kept: started at the static
    deflection the system stays there; the forced system's own X at its frequency decays."""
    s = linear2()
    X = np.zeros((2, 3))
    X[:, 0] = np.linalg.solve(K2, F0)
    fd = free_decay(s, s.p(), X.ravel(), 100.0, 3, options=TimeOptions(steps_per_period=64))
    np.testing.assert_allclose(fd.x, np.broadcast_to(X[:, 0], fd.x.shape), rtol=1e-12,
                               atol=1e-15)
    np.testing.assert_allclose(fd.v, 0.0, atol=1e-12)


# -- the 1-DOF Jenkins oscillator -----------------------------------------------------------------
MJ, KJ, FS = 1.0, 1e4, 1.0                   # mass, spring to ground, slip force mu N0


def jenkins_df(A, kt):
    """The describing function of the Jenkins element (stiffness kt, slip force FS) under
    x = A cos(theta): the stick-slip switch at cos(theta*) = 1 - 2 FS / (kt A) gives the
    first-harmonic force (kt A / pi) (theta* - sin(2 theta*) / 2) cos(theta) + ..., i.e.
    k_eq = kt (theta* - sin 2 theta* / 2) / pi (kt while stuck, A <= FS / kt), and the loop
    area W = 4 FS (A - FS / kt).  The single-harmonic nonlinear mode: omega^2 = (k + k_eq) / m
    and, from the energy balance xi m omega pi A^2 = W, zeta = xi / 2 omega =
    W / (2 pi (k + k_eq) A^2).  Returns (omega, zeta, k_eq, W)."""
    A = np.asarray(A, dtype=float)
    u = np.maximum(A * kt / FS, 1.0)
    th = np.arccos(1 - 2 / u)
    keq = kt / np.pi * (th - 0.5 * np.sin(2 * th))
    W = 4 * FS * np.maximum(A - FS / kt, 0.0)
    return np.sqrt((KJ + keq) / MJ), W / (2 * np.pi * (KJ + keq) * A ** 2), keq, W


def jenkins_decay(kt, u0, periods, solver="auto"):
    """The free decay of m x'' + k x + f_jenkins = 0 (no viscous damping) from the
    single-harmonic state x = A0 cos(omega t), A0 = u0 FS / kt, at the describing function's
    omega(A0)."""
    s = jenkins_oscillator(m=MJ, c=0.0, k=KJ, kx=kt, mu=0.5, n0=2 * FS)
    A0 = u0 * FS / kt
    w0 = float(jenkins_df(A0, kt)[0])
    return free_decay(s, s.p(), np.array([0.0, A0, 0.0]), w0, periods,
                      options=TimeOptions(steps_per_period=1024, contact_solver=solver))


@pytest.mark.parametrize("solver", ["qp", "newton"])
def test_jenkins_free_decay_obeys_the_energy_balance_of_each_half_cycle(solver):
    """Exact, for any amplitude that slips in every half-cycle: between turning points the
    velocity is 0 and the slider slips, so the energy there is k A^2 / 2 + FS^2 / (2 kt), and
    the slip between turning points A_n and -A_{n+1} is A_n + A_{n+1} - 2 FS / kt.  The energy
    balance gives A_n - A_{n+1} = (2 FS / k) (1 - 2 FS / (kt (A_n + A_{n+1}))).  Both contact
    solvers; the tolerance is the scheme's O(h^2) and the extrema's refinement (measured
    < 6e-5); the contact state at t = 0 is the periodic loop's (f = +FS at the turning
    point)."""
    kt = 1e3
    fd = jenkins_decay(kt, 4.0, 30 if solver == "qp" else 12, solver)
    assert fd.stats["solver"] == solver
    assert fd.f[0, 0] == pytest.approx(FS, rel=1e-12)
    assert np.abs(fd.f).max() <= FS * (1 + 1e-12)
    np.testing.assert_allclose(fd.r[:, 0], fd.x[:, 0], rtol=0, atol=0)
    an = fd.analysis(0)
    A = np.abs(an.y_ext)                               # no static load: swings about x = 0
    An, An1 = A[:-1], A[1:]
    slips = (An + An1) / 2 > 1.2 * FS / kt
    assert slips.sum() >= (20 if solver == "qp" else 10)
    lhs = (An - An1)[slips]
    rhs = (2 * FS / KJ) * (1 - 2 * FS / (kt * (An + An1)))[slips]
    np.testing.assert_allclose(lhs, rhs, rtol=1e-4)


def test_jenkins_qp_and_newton_paths_give_the_same_decay():
    a, b = jenkins_decay(1e3, 4.0, 4, "qp"), jenkins_decay(1e3, 4.0, 4, "newton")
    np.testing.assert_allclose(b.x, a.x, rtol=0, atol=1e-10 * np.abs(a.x).max())
    np.testing.assert_allclose(b.f, a.f, rtol=0, atol=1e-10 * FS)


def test_jenkins_free_decay_against_the_describing_function():
    """Per cycle, at its amplitude A: the frequency is the describing function's
    sqrt((k + k_eq(A)) / m) up to the higher harmonics (second order in the friction force,
    O((kt / k)^2)) and the scheme (3e-6); measured < 4e-6 at kt = k / 50.

    The decay rate: the energy balance of the test above gives, for a slow decay, the
    decrement ln(A_n / A_{n+2}) = W / (k A^2), so zeta_decay = W / (2 pi k A^2) = zeta_DF
    (k + k_eq) / k: the describing function's (and the single-harmonic EPMC's) modal damping
    ratio W / (2 pi (k + k_eq) A^2) is low by the factor k / (k + k_eq) = omega_0^2 / omega^2
    (it takes the energy stored at the turning point as m omega^2 A^2 / 2, while the Jenkins
    element stores only FS^2 / 2 kt there, independent of A).  Both are asserted: zeta_decay
    against W / (2 pi k A^2) to 1e-3 (the slow-decay approximation, O((kt/k)^2); measured
    < 3.5e-4), and zeta_decay / zeta_DF - 1 within [0, 1.05 k_eq / k] (<= 2 % here)."""
    kt = 200.0
    fd = jenkins_decay(kt, 4.0, 150)
    an = fd.analysis(0)
    u = an.amplitude * kt / FS
    cyc = u > 1.1                                      # slipping cycles (W well above 0)
    assert cyc.sum() >= 100 and u[0] > 3.5
    w, z, keq, W = jenkins_df(an.amplitude[cyc], kt)
    np.testing.assert_allclose(an.omega[cyc], w, rtol=1e-5)
    np.testing.assert_allclose(an.zeta[cyc], W / (2 * np.pi * KJ * an.amplitude[cyc] ** 2),
                               rtol=1e-3)
    rel = an.zeta[cyc] / z - 1
    assert np.all(rel > 0) and np.all(rel <= 1.05 * keq / KJ)


# -- input errors -------------------------------------------------------------------------------
def test_free_decay_and_analysis_input_errors(disk):
    s = linear2()
    X = np.zeros(6)
    X[1] = 1e-3
    with pytest.raises(ValueError, match="periods"):
        free_decay(s, s.p(), X, 100.0, 0)
    with pytest.raises(ValueError, match="omega"):
        free_decay(s, s.p(), X, -1.0, 3)
    with pytest.raises(ValueError, match="X must hold"):
        free_decay(s, s.p(), X[:5], 100.0, 3)
    with pytest.raises(ValueError, match="harmonic_terms"):
        cyc = disk.system("cyclic")
        free_decay(cyc, cyc.p(), np.zeros(4 * 3), 3000.0, 2)
    j = jenkins_oscillator(a0=1.0)
    with pytest.raises(ValueError, match=r"contacts\[0\].*a0 = 1"):
        free_decay(j, j.p(), np.array([0.0, 1e-3, 0.0]), 100.0, 2)
    fd = free_decay(s, s.p(), X, 100.0, 2, options=TimeOptions(steps_per_period=64))
    with pytest.raises(ValueError, match="dof"):
        fd.analysis(2)
    with pytest.raises(ValueError, match="weights"):
        fd.analysis(np.ones(3))
    with pytest.raises(ValueError, match="same length"):
        decay_analysis(fd.t, fd.x[:-1, 0])
    with pytest.raises(ValueError, match="increasing"):
        decay_analysis(fd.t[::-1], fd.x[:, 0])
