"""Free decay by the time integration (timesim.free_decay, decay_analysis, compare_backbone)
against independent truths: a proportionally damped linear 2-DOF system (closed-form damped
modes, and the exact eigenvalues of the trapezoidal scheme), the 1-DOF Jenkins oscillator (the
exact energy balance of each half-cycle, and the describing function of the Jenkins element),
and started on nonlinear modes (EPMC backbones, nma.backbone) of the Jenkins oscillator, a
2-DOF friction oscillator and the Table 1 disk: the instantaneous frequency and the decay rate
against omega(a) and zeta(a)."""
import numpy as np
import pytest
import scipy.linalg as sla

import casadi_hbm as ch
from casadi_hbm import compare_backbone, decay_analysis, free_decay
from casadi_hbm.nma import backbone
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
    assert fd.analysis(0).n_cycles == 0                  # no extrema: no cycles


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


# -- started on the nonlinear mode: against the backbone ---------------------------------------
def test_jenkins_decay_on_the_backbone():
    """The 1-DOF Jenkins oscillator's backbone (Nh = 7, norm: the DOF's harmonic-1 amplitude),
    the decay started on it at a = 4 FS / kt: per cycle the frequency is omega(a) to 1e-5
    (measured 4e-6: the scheme's 3e-6), and zeta_decay = zeta(a) omega(a)^2 / omega_free^2
    to 1e-3 (measured 6e-4; omega_free = sqrt(k / m), the backbone's slipping limit): the
    exact slow-decay factor (k + k_eq) / k derived in the describing-function test above,
    which the EPMC's energy balance (like the describing function's) leaves out."""
    kt = 200.0
    s = jenkins_oscillator(m=MJ, c=0.0, k=KJ, kx=kt, mu=0.5, n0=2 * FS)
    p = s.p(E0=0.0)
    bb = backbone(ch.HBMResidual(s, nh=7, nt=256), p, 0.3 * FS / kt, 6 * FS / kt, norm=0)
    assert bb.success
    w_free = 2 * np.pi * bb.f_free_hz
    assert w_free == pytest.approx(np.sqrt(KJ / MJ), rel=1e-12)
    out = compare_backbone(s, bb, 4 * FS / kt, 150)
    u = out["a"] * kt / FS
    cyc = u > 1.1
    assert cyc.sum() >= 100 and u.max() > 3.8
    assert np.abs(out["omega_rel_err"][cyc]).max() < 1e-5
    factor = (out["omega_backbone"][cyc] / w_free) ** 2
    np.testing.assert_allclose(out["zeta"][cyc], out["zeta_backbone"][cyc] * factor, rtol=1e-3)
    assert out["zeta_rel_err"][cyc].max() > 0.015        # the factor matters: up to 2 % here


def friction2():
    """2-DOF chain, a light Jenkins contact to ground on DOF 1 (kt = 300 against k = 1e4;
    the mode 15.9 -> 16.2 Hz from slipping to stuck), mass-proportional damping 0.2 M."""
    M = np.diag([1.0, 0.5])
    K = np.array([[3e4, -1e4], [-1e4, 1e4]])
    return ch.MechanicalSystem(
        M=M, C=0.2 * M, K=K,
        contacts=[ch.Contact(b=np.array([0.0, 1.0]), kx="kt", mu=0.5, n0="N0")],
        forcing=[ch.Forcing(harmonic=1, cos_amp=np.array([1.0, 0.0]), scale="F")],
        params={"kt": 300.0, "N0": 2.0, "F": 1.0})


def test_two_dof_friction_decay_on_the_backbone():
    """The first mode's backbone (Nh = 7, norm: DOF 1's amplitude, from 0.2 to 8 times the
    stick limit FS / kt), the decay started at 4 FS / kt for 40 periods: per slipping cycle
    the frequency is omega(a) to 1e-4 (measured 4.3e-5), and zeta_decay / zeta(a) - 1 lies
    between g and 1.25 g, g = omega(a)^2 / omega_free^2 - 1 (the 1-DOF's exact factor;
    measured 1.14 g .. 1.18 g, 1 % .. 4.3 %)."""
    s = friction2()
    p = s.p(F=0.0)
    xs = FS / 300.0
    bb = backbone(ch.HBMResidual(s, nh=7, nt=224), p, 0.2 * xs, 8 * xs, norm=1)
    assert bb.success
    out = compare_backbone(s, bb, 4 * xs, 40, y=1)
    cyc = out["a"] > 1.1 * xs
    assert cyc.sum() >= 50
    assert np.abs(out["omega_rel_err"][cyc]).max() < 1e-4
    g = (out["omega_backbone"][cyc] / (2 * np.pi * bb.f_free_hz)) ** 2 - 1
    ez = out["zeta_rel_err"][cyc]
    assert np.all(ez > g) and np.all(ez < 1.25 * g)


def test_table1_disk_decay_on_the_nd1_backbone(disk):
    """The Table 1 disk's ND1 travelling-wave backbone (cyclic sector, Nh = 11, tip norm),
    the full disk's free decay (120 DOFs, 30 Jenkins contacts, the expanded mode at phase 0)
    measured on the ND1 coordinate of the tips: over the first 10 cycles omega(a) to 1e-4 and
    zeta(a) to 1.5 % (measured: N0 = 600 N at a = 0.7 mm, 2.5e-5 and -0.4 .. +0.2 %; 1100 N
    at 1.3 mm, 2.2e-5 and -0.4 .. +0.3 %; from the Nh = 5 backbone 2.1e-4 and +3 .. +6 %:
    its truncation).  The tolerance: the slow-decay factor of the tests above and the
    truncation at Nh = 11."""
    cyc_sys = disk.system("cyclic")
    nh = 11
    res = ch.HBMResidual(cyc_sys, nh=nh, nt=360)
    full = disk.system("full")
    tips = np.asarray(full.dof_groups["tip"])
    w = np.zeros(full.ndof)
    w[tips] = np.cos([disk.sector_phase(j) for j in range(disk.n_sectors)])
    for n0, a0 in ((600.0, 7e-4), (1100.0, 1.3e-3)):
        bb = backbone(res, cyc_sys.p(E0=0.0, N0=n0), 1e-6, 1e-2, norm="tip")
        assert bb.success
        out = compare_backbone(full, bb, a0, 12, y=w,
                               expand=lambda X: disk.expand_cyclic(X, nh),
                               options=TimeOptions(steps_per_period=1024))
        assert out["decay"].status == "complete" and out["a"].size >= 10
        assert np.abs(out["omega_rel_err"][:10]).max() < 1e-4
        assert np.abs(out["zeta_rel_err"][:10]).max() < 1.5e-2
        # friction damping: well above the linear damping of the stuck mode
        assert out["zeta"][:10].min() > 2.5 * bb.zeta[0]


def test_inclined_2d_joint_disk_decay_on_the_nd1_backbone():
    """The same on the disk with the inclined 2D joint (Friction2D, kn = 2e8 N/m, angle 0.3:
    the Newton path of the time integration, 60 contact coordinates, the static preload
    balance at harmonic 0 kept), N0 = 1100 N, from a tip amplitude of 1 mm (near the largest
    zeta, 1.09 mm): over the first 10 cycles omega(a) to 1e-4 (measured 6e-5) and zeta_decay
    above zeta(a) by at most 3 % (measured 1.7 .. 2.6 %; the excess grows towards the slip
    onset, 3.1 .. 6.5 % from 0.7 mm, and falls above it, 1.0 .. 1.7 % from 1.5 mm: the
    slow-decay factor of the tests above)."""
    disk = ch.BladedDisk(contact="friction2d", kn=2e8, contact_angle=0.3)
    cyc_sys = disk.system("cyclic")
    nh = 11
    bb = backbone(ch.HBMResidual(cyc_sys, nh=nh, nt=360), cyc_sys.p(E0=0.0), 1e-6, 1e-2,
                  norm="tip")
    assert bb.success
    full = disk.system("full")
    tips = np.asarray(full.dof_groups["tip"])
    w = np.zeros(full.ndof)
    w[tips] = np.cos([disk.sector_phase(j) for j in range(disk.n_sectors)])
    out = compare_backbone(full, bb, 1e-3, 12, y=w,
                           expand=lambda X: disk.expand_cyclic(X, nh))
    assert out["decay"].stats["solver"] == "newton" and out["a"].size >= 10
    assert np.abs(out["omega_rel_err"][:10]).max() < 1e-4
    ez = out["zeta_rel_err"][:10]
    assert np.all(ez > 0) and np.all(ez < 0.03)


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
    kt = 200.0
    jo = jenkins_oscillator(m=MJ, c=0.0, k=KJ, kx=kt, mu=0.5, n0=2 * FS)
    bb = backbone(ch.HBMResidual(jo, nh=1, nt=64), jo.p(E0=0.0), 0.5 * FS / kt, 4 * FS / kt,
                  norm=0)
    with pytest.raises(ValueError, match=r"parameters \['E'\]"):
        compare_backbone(s, bb, 2 * FS / kt, 2)
    with pytest.raises(ValueError, match="out of range"):
        compare_backbone(jo, bb, 8 * FS / kt, 2)
