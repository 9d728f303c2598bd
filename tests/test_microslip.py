"""The unilateral gap spring and the discretised 4-parameter Iwan element (microslip.py) against
independent truths: the piecewise-linear oscillator's time integration (scipy), Segalman's
density integrated by quadrature, the closed forms of the backbone and of the dissipation per
cycle, M independent Jenkins sliders, and central finite differences."""
from functools import lru_cache

import casadi as ca
import numpy as np
import pytest
import scipy.sparse as sp
from scipy import integrate
from scipy.integrate import solve_ivp

import casadi_hbm as ch
from casadi_hbm import laws
from casadi_hbm.friction import jenkins_time
from casadi_hbm.microslip import IWAN4_M
from casadi_hbm.solve import coordinate_stiffnesses

# -- helpers ---------------------------------------------------------------------------------------


@lru_cache(maxsize=None)
def _step_acc(law, n):
    """The law's step and status on SX symbols, accumulated over n samples (mapaccum): a
    march that is not periodic (the initial loading curve)."""
    z = ca.SX.sym("z", law.nstate)
    r, dr, w = ca.SX.sym("r"), ca.SX.sym("dr"), ca.SX.sym("w")
    qv = ca.SX.sym("q", len(law.params))
    q = dict(zip(law.params, ca.vertsplit(qv)))
    z1 = law.step(z if law.nstate > 1 else z[0], r, dr, w, q)
    st = law.status(z if law.nstate > 1 else z[0], r, dr, w, q)
    f = ca.Function("step", [z, r, dr, w, qv], [ca.vertcat(z1), ca.SX(st)])
    return f.mapaccum(f"acc{n}", n)


def march(law, u, q, z0=None, prev=0.0):
    """States (n, s) and statuses (n,) of ``law`` under the displacement samples u, from the
    state z0 (default 0) with the previous displacement ``prev``."""
    u = np.asarray(u, dtype=float)
    n = u.size
    z0 = np.zeros(law.nstate) if z0 is None else z0
    Z, S = _step_acc(law, n)(z0, u[None], np.diff(u, prepend=prev)[None], np.zeros((1, n)),
                             np.repeat(np.asarray(q, dtype=float)[:, None], n, axis=1))
    return np.asarray(Z).T, np.asarray(S).ravel()


def loop(law, q, a, ns=2048, status=False):
    """The steady loop under u = a cos(theta) by the package's reference march (two periods
    from the unloaded element at the mean): (u, f, with ``status`` the status) over one closed period and the
    dissipated energy, the loop's area (trapezoid)."""
    u = a * np.cos(2 * np.pi * np.arange(ns) / ns)
    f = laws.reference_march(law, u, q, np.zeros(ns))
    st = laws.reference_march(law, u, q, np.zeros(ns), status=True) if status else None
    uu, ff = np.r_[u, u[:1]], np.r_[f, f[:1]]
    return uu, ff, st, float(np.sum(0.5 * (ff[1:] + ff[:-1]) * np.diff(uu)))


def quad(f, a, b):
    """scipy's adaptive quadrature to a relative 1e-12 (no absolute floor: the integrals are
    small numbers in SI units)."""
    return integrate.quad(f, a, b, epsabs=0, epsrel=1e-12, limit=200)


def dense(J):
    return J.toarray() if sp.issparse(J) else np.asarray(J)


def fd_jacobian(res, X, w, p, h):
    return np.column_stack([(res.evaluate(X + h * e, w, p)[0] - res.evaluate(X - h * e, w, p)[0])
                            / (2 * h) for e in np.eye(res.nx)])


# -- the unilateral gap spring -------------------------------------------------------------------
Mo, Co, Ko, KN, GAP, FO = 1.0, 10.0, 1e4, 3e4, 1e-4, 1.0
"""m x'' + c x' + k x + kn max(x - gap, 0) = F cos(w t): 15.9 Hz open, 31.8 Hz closed, 5 %."""


def unilateral_oscillator(gap=GAP, kn=KN):
    return ch.MechanicalSystem(
        M=[[Mo]], C=[[Co]], K=[[Ko]],
        contacts=[ch.Contact(b=np.array([1.0]), law="unilateral",
                             law_params={"kn": kn, "gap": "gap"})],
        forcing=[ch.Forcing(1, np.array([1.0]), scale="F")], params={"gap": gap, "F": FO})


def time_integration(f_hz, periods=80, ns=2048):
    """The oscillator integrated from rest by scipy (DOP853, rtol 1e-11, no events): x over the
    last period on ns samples, and its change from the period before (relative)."""
    w = 2 * np.pi * f_hz
    T = 2 * np.pi / w

    def rhs(t, y):
        return [y[1], (FO * np.cos(w * t) - Co * y[1] - Ko * y[0] - KN * max(y[0] - GAP, 0.0))
                / Mo]

    t = (periods - 2) * T + np.arange(2 * ns) * T / ns
    s = solve_ivp(rhs, (0, t[-1]), [0.0, 0.0], method="DOP853", rtol=1e-11, atol=1e-14,
                  t_eval=t)
    assert s.success
    x = s.y[0]
    return x[ns:], np.abs(x[ns:] - x[:ns]).max() / np.abs(x[ns:]).max()


def test_unilateral_is_registered_and_checks_its_parameters():
    law = ch.get_law("unilateral")
    assert isinstance(law, ch.Unilateral) and law.params == ("kn", "gap")
    with pytest.raises(ValueError, match=r"kn = -1 is out of range; allowed \[0, inf\)"):
        unilateral_oscillator(kn=-1.0)
    unilateral_oscillator(gap=-1e-4)                 # an interference is allowed


def test_unilateral_force_and_status_samples_are_the_law():
    law = ch.Unilateral()
    r = np.linspace(-3e-4, 4e-4, 701)
    Z, S = march(law, r, (KN, GAP))
    np.testing.assert_array_equal(Z[:, 0], np.maximum(KN * (r - GAP), 0.0))
    np.testing.assert_array_equal(S, np.where(r > GAP, 0.0, 2.0))
    w0 = np.zeros(r.size)
    np.testing.assert_array_equal(laws.reference_march(law, r, (KN, GAP), w0), Z[:, 0])
    np.testing.assert_array_equal(laws.reference_march(law, r, (KN, GAP), w0, status=True), S)
    # the smoothed law: above the exact one by at most w log 2 (w = eps kn gap), -> exact
    for eps in (1e-1, 1e-2, 1e-3):
        Zs, _ = march(ch.Unilateral(eps), r, (KN, GAP))
        d = Zs[:, 0] - Z[:, 0]
        assert d.min() >= 0 and d.max() <= eps * KN * GAP * np.log(2) * (1 + 1e-12)
        assert d.max() >= 0.99 * eps * KN * GAP * np.log(2)      # the bound is reached at r = gap
    # C^2: the smoothed stiffness df/dr is continuous (the exact one jumps from 0 to kn)
    rs = ca.SX.sym("r")
    k = ca.Function("k", [rs], [ca.jacobian(ch.Unilateral(1e-2).step(0, rs, 0, 0,
                                                                    {"kn": KN, "gap": GAP}), rs)])
    rf = GAP + 1e-2 * GAP * np.linspace(-40, 40, 2001)  # +-40 widths, 40 samples per width
    kr = np.asarray(k(ca.DM(rf).T)).ravel()
    assert np.all(np.diff(kr) >= 0) and kr[0] < 1e-12 * KN and kr[-1] > (1 - 1e-12) * KN
    assert np.abs(np.diff(kr)).max() < 0.01 * KN


@pytest.mark.parametrize("f_hz", [12.0, 18.0])
def test_unilateral_oscillator_hbm_matches_time_integration(f_hz):
    """The piecewise-linear oscillator: the HBM response at Nh = 9 (Nt = 128) against the time
    integration from rest, within 0.5 % (max and min displacement, first-harmonic amplitude,
    largest contact force); Nh = 3 is visibly worse (the harmonics converge)."""
    x_ref, change = time_integration(f_hz)
    assert change < 1e-7                             # steady
    ref = np.array([x_ref.max(), -x_ref.min(), 2 * np.abs(np.fft.rfft(x_ref)[1]) / x_ref.size,
                    KN * (x_ref.max() - GAP)])
    assert x_ref.max() > 1.5 * GAP                   # the gap closes for part of the period
    sysm = unilateral_oscillator()
    p = sysm.p()
    errs = {}
    for nh in (3, 9):
        res = ch.HBMResidual(sysm, nh=nh, nt=128)
        sol = ch.solve_at(res, 2 * np.pi * f_hz, p)
        assert sol.success
        X = sol.x
        th = 2 * np.pi * np.arange(4096) / 4096
        x = X[0] + sum(X[2 * h - 1] * np.cos(h * th) + X[2 * h] * np.sin(h * th)
                       for h in range(1, nh + 1))
        r_t, f_t = res.contact_time_series(X, p, 0)
        np.testing.assert_array_equal(f_t, np.maximum(KN * (r_t - GAP), 0.0))
        got = np.array([x.max(), -x.min(), np.hypot(X[1], X[2]), KN * (x.max() - GAP)])
        errs[nh] = np.abs(got / ref - 1).max()
    assert errs[9] < 5e-3
    assert errs[3] > 2 * errs[9]


def test_unilateral_between_two_masses_hbm_matches_time_integration():
    """A 2-DOF chain (ground - m1 - m2, modes 12.2 and 29.4 Hz) with the stop between the
    masses (r = x2 - x1): the HBM at Nh = 9 against scipy's integration from rest within 0.5 %
    (max and min of both displacements, the largest r), between the modes at 20 Hz."""
    Mm = np.diag([1.0, 0.5])
    K = np.array([[2e4, -1e4], [-1e4, 1e4]])
    C = 1.5e-3 * K + np.diag([6.0, 0.0])
    b = np.array([-1.0, 1.0])
    F, f_hz, kn = 6.0, 20.0, 5e4
    sysm = ch.MechanicalSystem(
        M=Mm, C=C, K=K, contacts=[ch.Contact(b=b, law="unilateral",
                                             law_params={"kn": kn, "gap": GAP})],
        forcing=[ch.Forcing(1, np.array([1.0, 0.0]), scale="F")], params={"F": F})
    w = 2 * np.pi * f_hz
    Mi = np.linalg.inv(Mm)

    def rhs(t, y):
        x, v = y[:2], y[2:]
        f = kn * max(b @ x - GAP, 0.0)
        return np.r_[v, Mi @ (np.array([F * np.cos(w * t), 0.0]) - C @ v - K @ x - b * f)]

    ns, periods = 2048, 40
    T = 2 * np.pi / w
    t = (periods - 2) * T + np.arange(2 * ns) * T / ns
    sol = solve_ivp(rhs, (0, t[-1]), np.zeros(4), method="DOP853", rtol=1e-10, atol=1e-14,
                    t_eval=t)
    y, y_prev = sol.y[:2, ns:], sol.y[:2, :ns]
    assert np.abs(y - y_prev).max() < 1e-5 * np.abs(y).max()
    ref = np.r_[y.max(axis=1), -y.min(axis=1), (b @ y).max()]
    assert ref[-1] > 2 * GAP
    res = ch.HBMResidual(sysm, nh=9, nt=128)
    s = ch.solve_at(res, w, sysm.p())
    assert s.success
    Xr = res.reshape(s.x)
    th = 2 * np.pi * np.arange(4096) / 4096
    x = Xr[:, :1] + sum(Xr[:, 2 * h - 1:2 * h] * np.cos(h * th) + Xr[:, 2 * h:2 * h + 1]
                        * np.sin(h * th) for h in range(1, 10))
    got = np.r_[x.max(axis=1), -x.min(axis=1), (b @ x).max()]
    assert np.abs(got / ref - 1).max() < 5e-3


def test_unilateral_always_closed_is_the_linear_spring():
    """gap < every displacement: the stiffened linear oscillator k + kn, with the mean offset
    kn gap / (k + kn) (complex receptance, independent of the march)."""
    gap = -1e-3
    sysm = unilateral_oscillator(gap=gap)
    res = ch.HBMResidual(sysm, nh=3, nt=32)
    w = 2 * np.pi * 20.0
    sol = ch.solve_at(res, w, sysm.p())
    X = sol.x
    assert X[0] == pytest.approx(KN * gap / (Ko + KN), rel=1e-12)
    x1 = FO / (Ko + KN - Mo * w ** 2 + 1j * w * Co)
    np.testing.assert_allclose([X[1], X[2]], [x1.real, -x1.imag], rtol=1e-10)
    np.testing.assert_allclose(X[3:], 0, atol=1e-12 * abs(x1))


@pytest.mark.parametrize("case, gap, eps", [("closed", -1e-3, None), ("open", 1e-2, None),
                                             ("mixed", GAP, None), ("mixed smoothed", GAP, 1e-2)])
def test_unilateral_residual_jacobian_matches_finite_differences(case, gap, eps):
    sysm = unilateral_oscillator(gap=gap)
    res = ch.HBMResidual(sysm, nh=4, nt=64, eps=eps)
    p = sysm.p()
    X = np.zeros(res.nx)
    X[0], X[1], X[2], X[3] = 5e-5, 2.3e-4, -1.1e-4, 3e-5
    w = 2 * np.pi * 17.0
    R, J, _ = res.evaluate(X, w, p)
    J = dense(J)
    Jfd = fd_jacobian(res, X, w, p, 1e-9)
    assert np.abs(J - Jfd).max() <= 1e-6 * np.abs(Jfd).max()
    r_t, f_t = res.contact_time_series(X, p, 0)
    frac = np.mean(r_t > gap)
    assert {"closed": frac == 1, "open": frac == 0}.get(case, 0 < frac < 1)


# -- the 4-parameter Iwan element ----------------------------------------------------------------
Q1 = (50.0, 2e6, -0.5, 0.2)
"""F_S = 50 N, K_T = 2e6 N/m, chi = -0.5, beta = 0.2."""
Q2 = (50.0, 2e6, -0.2, 1.0)


def _density(q):
    """Segalman's density as (R, chi, phi_max, S), computed from its definitions."""
    fs, kt, chi, beta = q
    # K_T = R pm^(chi+1)/(chi+1) (1 + beta), F_S = R pm^(chi+2) (1/(chi+2) + beta/(chi+1))
    pm = fs / kt * (1 + beta) / (1 / (chi + 2) + beta / (chi + 1)) / (chi + 1)
    R = kt * (chi + 1) / ((1 + beta) * pm ** (chi + 1))
    S = beta * R * pm ** (chi + 1) / (chi + 1)
    return R, chi, pm, S


@pytest.mark.parametrize("q", [Q1, Q2])
def test_iwan4_closed_forms_are_the_density_integrated(q):
    """The distribution's K_T and F_S, the backbone and the dissipation of the closed forms
    against Segalman's density integrated numerically (scipy.quad)."""
    R, chi, pm, S = _density(q)
    pm2, kc, S2 = ch.iwan4_distribution(*q)
    assert pm2 == pytest.approx(pm, rel=1e-13) and S2 == pytest.approx(S, rel=1e-12)
    rho = lambda x: R * x ** chi                                          # noqa: E731
    assert quad(rho, 0, pm)[0] + S == pytest.approx(q[1], rel=1e-10)      # K_T
    assert quad(lambda x: x * rho(x), 0, pm)[0] + S * pm == pytest.approx(q[0], rel=1e-10)
    for x in (1e-3 * pm, 0.1 * pm, 0.7 * pm, pm, 1.5 * pm):
        # backbone: the stuck elements (phi > u) carry u, the slipped ones their phi
        back = (quad(lambda s: s * rho(s), 0, min(x, pm))[0] + x * quad(rho, min(x, pm), pm)[0]
                + S * min(x, pm))
        assert ch.iwan4_backbone(*q, x) == pytest.approx(back, rel=1e-9)
        assert ch.iwan4_backbone(*q, -x) == pytest.approx(-back, rel=1e-9)
        diss = 4 * quad(lambda s: s * (x - s) * rho(s), 0, min(x, pm))[0] + (
            4 * S * pm * (x - pm) if x > pm else 0.0)
        assert ch.iwan4_dissipation(*q, x) == pytest.approx(diss, rel=1e-9)


@pytest.mark.parametrize("M", [2, 7, 32, 200])
def test_iwan4_sliders_are_the_density_discretised(M):
    """Equal-stiffness sliders: sum k = K_T and sum phi = F_S exactly; each slider's stiffness
    and slip force are its interval's integrals of rho and phi rho (scipy.quad)."""
    q = Q1
    k, phi = ch.iwan4_sliders(*q, M)
    assert k.shape == phi.shape == (M,)
    assert k.sum() == pytest.approx(q[1], rel=1e-13) and phi.sum() == pytest.approx(q[0],
                                                                                   rel=1e-13)
    R, chi, pm, S = _density(q)
    edges = pm * (np.arange(M) / (M - 1)) ** (1 / (chi + 1))
    for j in range(M - 1):
        a, b = edges[j], edges[j + 1]
        assert k[j] == pytest.approx(quad(lambda x: R * x ** chi, a, b)[0], rel=1e-9)
        assert phi[j] == pytest.approx(quad(lambda x: R * x ** (chi + 1), a, b)[0], rel=1e-9)
    assert (k[-1], phi[-1]) == pytest.approx((S, S * pm), rel=1e-12)
    assert np.all(np.diff(phi / k) > 0)                  # slip displacements in order


def test_iwan4_law_factory_and_errors():
    assert ch.iwan4_law(IWAN4_M) is ch.Iwan4 and ch.get_law("iwan4").M == IWAN4_M
    L = ch.iwan4_law(5)
    assert L is ch.iwan4_law(5) and L.name == "iwan4_m5" and L.nstate == 6 and L.M == 5
    assert isinstance(ch.get_law("iwan4_m5", 1e-2), ch.Iwan4)
    for bad, msg in ((1, r"M = 1 is out of range; allowed \[2, 2000\]"),
                     (2.5, "M must be an integer")):
        with pytest.raises(ValueError, match=msg):
            ch.iwan4_law(bad)
    class FiveSliders(ch.Iwan4):                       # a user's subclass: its state follows M
        name = "test_iwan_five"
        M = 5
    assert FiveSliders.nstate == 6 and FiveSliders.M == 5
    np.testing.assert_array_equal(
        laws.reference_march(FiveSliders(), np.cos(np.linspace(0, 6, 16)) * 1e-4, Q1,
                             np.zeros(16)),
        laws.reference_march(L(), np.cos(np.linspace(0, 6, 16)) * 1e-4, Q1, np.zeros(16)))
    with pytest.raises(ValueError, match=r"Bad.M = 1 is out of range; allowed \[2, 2000\]"):
        type("Bad", (ch.Iwan4,), {"M": 1})
    sysm = lambda chi: ch.MechanicalSystem(                               # noqa: E731
        M=[[1.0]], C=[[1.0]], K=[[1e6]],
        contacts=[ch.Contact(b=np.array([1.0]), law="iwan4",
                             law_params={"fs": 50.0, "kt": 2e6, "chi": chi, "beta": 0.2})])
    sysm(0.0)
    with pytest.raises(ValueError, match=r"chi = -1 is out of range; allowed \(-1, 0\]"):
        sysm(-1.0)
    with pytest.raises(ValueError, match=r"chi = 0.1 is out of range"):
        sysm(0.1)


def test_iwan4_march_is_independent_jenkins_sliders():
    """The Iwan step under a random periodic motion = M Jenkins sliders marched one by one by
    the package's Jenkins reference (kx = k_i, mu N = phi_i); the state's first entry is their
    sum; status 1 exactly when some slider's force is at its limit."""
    M = 9
    law = ch.iwan4_law(M)()
    q = Q1
    k, phi = ch.iwan4_sliders(*q, M)
    pm = ch.iwan4_distribution(*q)[0]
    ns = 256
    th = 2 * np.pi * np.arange(ns) / ns
    rng = np.random.default_rng(4)
    u = 0.2 * pm + 0.6 * pm * np.cos(th) + sum(0.1 * pm * rng.standard_normal() * np.cos(h * th + h)
                                               for h in (2, 3, 5))
    Z = laws.reference_march(law, u, q, np.zeros(ns), states=True)
    S = laws.reference_march(law, u, q, np.zeros(ns), status=True)
    assert Z.shape == (ns, M + 1) and S.dtype.kind == "i"
    np.testing.assert_array_equal(Z[:, 0], laws.reference_march(law, u, q, np.zeros(ns)))
    # the same by the step on SX symbols, marched here (two periods and one sample)
    Zo, So = march(law, np.r_[u, u, u[:1]], q, prev=u.mean())
    np.testing.assert_array_equal(Z, np.r_[Zo[-1:], Zo[ns + 1:-1]])
    np.testing.assert_array_equal(S, np.r_[So[-1:], So[ns + 1:-1]])
    for i in range(M):
        ref = jenkins_time(u, k[i], 1.0, phi[i])
        np.testing.assert_allclose(Z[:, 1 + i], ref, rtol=0, atol=1e-12 * phi.max())
    np.testing.assert_allclose(Z[:, 0], Z[:, 1:].sum(axis=1), rtol=0, atol=1e-13 * q[0])
    at_limit = (np.abs(Z[:, 1:]) >= phi * (1 - 1e-12)).any(axis=1)
    np.testing.assert_array_equal(S, at_limit.astype(float))
    assert 0 < S.mean() < 1


def test_iwan4_backbone_converges_in_M():
    """The initial loading curve (a monotonic march from the unloaded element, u from
    1e-6 phi_max to 1.2 phi_max) against the closed form: the error relative to F_S falls as
    1/M^2 (at least 12x each time M is multiplied by 4), the relative error (largest at the
    first slider's slip displacement) as 1/M (at least 3.5x); beyond phi_max the force is
    F_S; the status is 0 until the first slider slips, then 1."""
    q = Q1
    pm = ch.iwan4_distribution(*q)[0]
    u = np.r_[np.geomspace(1e-6, 1e-2, 100), np.linspace(0.01, 1.2, 600)[1:]] * pm
    exact = ch.iwan4_backbone(*q, u)
    err, rel = {}, {}
    for M in (8, 32, 128):
        Z, S = march(ch.iwan4_law(M)(), u, q)
        err[M] = np.abs(Z[:, 0] - exact).max() / q[0]
        rel[M] = np.abs(Z[:, 0] / exact - 1).max()
        np.testing.assert_allclose(Z[u > pm, 0], q[0], rtol=1e-13)
        k, phi = ch.iwan4_sliders(*q, M)
        d1 = phi[0] / k[0]                                # the first slip displacement
        assert np.all(S[u < d1 * (1 - 1e-9)] == 0) and np.all(S[u > d1 * (1 + 1e-9)] == 1)
    assert err[32] < err[8] / 12 and err[128] < err[32] / 12 and err[128] < 5e-5
    assert rel[32] < rel[8] / 3.5 and rel[128] < rel[32] / 3.5 and rel[128] < 3e-3


@pytest.mark.parametrize("q", [Q1, Q2])
def test_iwan4_dissipation_converges_in_M_and_follows_the_power_law(q):
    """Energy per cycle of the steady loop under u = a cos(wt) (the loop's area) against the
    closed forms: micro-slip (a < phi_max) and macro-slip; the worst relative error over
    a in [0.1, 1.5] phi_max falls as M grows; at M = 128 the micro-slip dissipation's log-log
    slope is chi + 3 and the macro-slip loop's force saturates at F_S."""
    fs, kt, chi, beta = q
    pm = ch.iwan4_distribution(*q)[0]
    amps = pm * np.array([0.1, 0.3, 0.6, 0.9, 1.5])
    err = {}
    for M in (8, 32, 128):
        law = ch.iwan4_law(M)()
        D = np.array([loop(law, q, a)[3] for a in amps])
        err[M] = np.abs(D / ch.iwan4_dissipation(*q, amps) - 1).max()
    assert err[32] < err[8] / 4 and err[128] < err[32] / 4 and err[128] < 2e-3
    law = ch.iwan4_law(128)()
    a1, a2 = 0.05 * pm, 0.5 * pm
    slope = np.log(loop(law, q, a2)[3] / loop(law, q, a1)[3]) / np.log(a2 / a1)
    assert slope == pytest.approx(chi + 3, rel=2e-3)
    u, f, st, D = loop(law, q, 2 * pm, status=True)
    assert np.abs(f).max() == pytest.approx(fs, rel=1e-12)
    assert st.mean() > 0.5                               # mostly slipping


def test_iwan4_smoothed_tends_to_the_exact_law():
    law = ch.iwan4_law(16)
    q = Q1
    pm = ch.iwan4_distribution(*q)[0]
    _, f, _, D = loop(law(), q, 0.8 * pm, ns=512)
    dev = []
    for eps in (1e-2, 1e-3, 1e-4):
        _, fs_, _, Ds = loop(law(eps), q, 0.8 * pm, ns=512)
        dev.append(np.abs(fs_ - f).max() / q[0])
    assert dev[0] < 2e-2 and dev[1] < dev[0] / 5 and dev[2] < dev[1] / 5


# -- the Iwan element in the harmonic balance ------------------------------------------------------
QO = (1.0, 3e4, -0.5, 0.2)
"""The oscillator's joint: F_S = 1 N, K_T = 3e4 N/m (phi_max = 75 um), chi = -0.5, beta = 0.2."""
MO = 8


def iwan_oscillator(F, eps=None, M=MO):
    """m x'' + c x' + k x + f_iwan(x) = F cos(w t): 15.9 Hz free, 31.8 Hz stuck, c = 10."""
    law = ch.iwan4_law(M)
    return ch.MechanicalSystem(
        M=[[Mo]], C=[[Co]], K=[[Ko]],
        contacts=[ch.Contact(b=np.array([1.0]), law=law.name,
                             law_params=dict(zip(law.params, QO)))],
        forcing=[ch.Forcing(1, np.array([1.0]), scale="F")], params={"F": F})


def iwan_time_integration(F, f_hz, y0, periods, ns=2048):
    """The Iwan oscillator integrated by scipy (RK45, rtol 1e-8, no events), its slider
    forces as states: df_i/dt = k_i v, or 0 while the slider slips (|f_i| at phi_i and moving
    outwards).  x over the last period on ns samples and its change from the period before."""
    k, phi = ch.iwan4_sliders(*QO, MO)
    w = 2 * np.pi * f_hz
    T = 2 * np.pi / w

    def rhs(t, y):
        x, v, fi = y[0], y[1], y[2:]
        slip = ((fi >= phi) & (v > 0)) | ((fi <= -phi) & (v < 0))
        return np.r_[v, (F * np.cos(w * t) - Co * v - Ko * x - fi.sum()) / Mo,
                     np.where(slip, 0.0, k * v)]

    t = (periods - 2) * T + np.arange(2 * ns) * T / ns
    s = solve_ivp(rhs, (0, t[-1]), y0, method="RK45", rtol=1e-8, atol=1e-14, t_eval=t)
    assert s.success
    x = s.y[0]
    return x[ns:], np.abs(x[ns:] - x[:ns]).max() / np.abs(x[ns:]).max()


def _hbm(F, f_hz, nh, nt=128):
    res = ch.HBMResidual(iwan_oscillator(F), nh=nh, nt=nt)
    p = res.system.p()
    sol = ch.solve_at(res, 2 * np.pi * f_hz, p)
    assert sol.success
    X = sol.x
    th = 2 * np.pi * np.arange(4096) / 4096
    x = X[0] + sum(X[2 * h - 1] * np.cos(h * th) + X[2 * h] * np.sin(h * th)
                   for h in range(1, nh + 1))
    return res, p, X, np.array([x.max(), -x.min(), np.hypot(X[1], X[2])])


def _ref_measures(x):
    return np.array([x.max(), -x.min(), 2 * np.abs(np.fft.rfft(x)[1]) / x.size])


@pytest.mark.parametrize("case, a", [("stick", 0.003), ("partial slip", 0.4),
                                     ("macro slip", 3.0), ("smoothed", 0.4)])
def test_iwan4_kernel_jacobian_matches_finite_differences(case, a):
    """dF/dr of the kernel (the march's exact tangent) against central differences of its F,
    in the stick (all sliders stuck: dF/dr = K_T on the harmonics), partial-slip and
    macro-slip regimes, and for the smoothed law."""
    lay = ch.HarmonicLayout(5, 64)
    law = ch.iwan4_law(MO)(1e-2 if case == "smoothed" else None)
    pm = ch.iwan4_distribution(*QO)[0]
    fj = laws.kernel_function(law, lay)
    rc = np.zeros(lay.ncoef)
    rc[0], rc[1], rc[2], rc[3], rc[6] = 0.3 * pm, a * pm, -0.2 * a * pm, 0.1 * a * pm, 0.05 * a * pm
    F, J = (np.asarray(v) for v in fj(rc, QO))
    h = 1e-7 * pm
    Jfd = np.column_stack([(np.asarray(fj(rc + h * e, QO)[0]) - np.asarray(fj(rc - h * e, QO)[0]))
                           .ravel() / (2 * h) for e in np.eye(lay.ncoef)])
    assert np.abs(J - Jfd).max() <= 1e-6 * np.abs(Jfd).max()
    # the force harmonics are those of the reference march
    r_t = lay.idft @ rc
    f_t = laws.reference_march(law, r_t, QO, np.zeros(lay.nt), r_mean=rc[0])
    np.testing.assert_allclose(F.ravel(), lay.dft @ f_t, rtol=0, atol=1e-12 * QO[0])
    st = laws.reference_march(law, r_t, QO, np.zeros(lay.nt), r_mean=rc[0], status=True)
    if case == "stick":
        assert np.all(st == 0)
        np.testing.assert_allclose(J, QO[1] * np.diag(np.r_[0.0, np.ones(lay.ncoef - 1)]),
                                   rtol=0, atol=1e-9 * QO[1])
    elif case == "macro slip":
        assert np.abs(f_t).max() == pytest.approx(QO[0], rel=1e-12)
    else:
        assert 0 < st.mean() < 1


@pytest.mark.parametrize("eps", [None, 1e-2])
def test_iwan4_residual_jacobian_matches_finite_differences(eps):
    res = ch.HBMResidual(iwan_oscillator(1.0), nh=4, nt=64, eps=eps)
    p = res.system.p()
    pm = ch.iwan4_distribution(*QO)[0]
    X = np.zeros(res.nx)
    X[0], X[1], X[2], X[3], X[6] = 0.1 * pm, 0.6 * pm, -0.3 * pm, 0.05 * pm, 0.02 * pm
    w = 2 * np.pi * 20.0
    R, J, _ = res.evaluate(X, w, p)
    Jfd = fd_jacobian(res, X, w, p, 1e-7 * pm)
    assert np.abs(dense(J) - Jfd).max() <= 1e-6 * np.abs(Jfd).max()
    ad = ch.HBMResidual(iwan_oscillator(1.0), nh=4, nt=64, eps=eps, jacobian="ad")
    Ra, Ja, _ = ad.evaluate(X, w, p)
    np.testing.assert_allclose(Ra, R, rtol=0, atol=1e-12 * np.abs(R).max())
    assert np.abs(dense(Ja) - dense(J)).max() <= 1e-12 * np.abs(dense(J)).max()


def test_iwan4_oscillator_hbm_is_a_periodic_orbit_of_the_time_integration():
    """Micro-slip (amplitude ~0.5 phi_max, the stronger sliders never slip): the time
    integration started on the HBM solution at t = 0 (x, v and the slider forces of the
    reference march) stays on it: after 12 periods its max, min and first harmonic are those
    of the HBM at Nh = 9 within 0.5 %.  (In micro-slip the steady state remembers the sliders
    that never slip: from rest it differs by ~0.7 % here, the locked-in forces of the
    transient; the HBM's march starts every slider unloaded at the mean.)"""
    F, f_hz = 0.5, 20.0
    res, p, X, got = _hbm(F, f_hz, nh=9)
    pm = ch.iwan4_distribution(*QO)[0]
    assert got[0] < 0.7 * pm
    lay = res.layout
    r_t, f_t = res.contact_time_series(X, p, 0)
    law = ch.get_law(res.system.contacts[0].law)
    z = laws.reference_march(law, r_t, QO, np.zeros(lay.nt), r_mean=X[0], states=True)
    np.testing.assert_allclose(z[:, 0], f_t, rtol=0, atol=1e-14 * QO[0])
    st = laws.reference_march(law, r_t, QO, np.zeros(lay.nt), r_mean=X[0], status=True)
    phi = ch.iwan4_sliders(*QO, MO)[1]
    never = np.abs(z[:, 1:]).max(axis=0) < phi * (1 - 1e-9)      # the sliders that never slip
    assert 0 < st.mean() < 1 and never[-2:].all() and not never[0]
    w = 2 * np.pi * f_hz
    h = np.arange(1, 10)
    y0 = np.r_[X[0] + X[1:19:2].sum(), w * (h * X[2:19:2]).sum(), z[0, 1:]]
    x, change = iwan_time_integration(F, f_hz, y0, periods=12)
    assert change < 1e-5
    assert np.abs(got / _ref_measures(x) - 1).max() < 5e-3


@pytest.mark.slow
def test_iwan4_oscillator_hbm_matches_time_integration_from_rest():
    """Macro-slip (every slider slips each cycle, the history is erased): the time integration
    from rest (40 periods) against the HBM within 0.5 % at Nh = 9, Nh = 1 visibly worse."""
    F, f_hz = 2.0, 20.0
    x, change = iwan_time_integration(F, f_hz, np.zeros(2 + MO), periods=40)
    assert change < 1e-5
    ref = _ref_measures(x)
    assert ref[0] > 2 * ch.iwan4_distribution(*QO)[0]
    err = {nh: np.abs(_hbm(F, f_hz, nh)[3] / ref - 1).max() for nh in (1, 9)}
    assert err[9] < 5e-3 and err[1] > 10 * err[9]


def test_contact_status_records_of_the_unilateral_and_iwan_laws():
    """The status record (stick / slip / open fractions of the period) against the samples:
    the unilateral spring is open where r <= gap; the Iwan element slips where the reference
    march's status says so and is never open."""
    sysm = unilateral_oscillator()
    res = ch.HBMResidual(sysm, nh=5, nt=64)
    p = sysm.p()
    sol = ch.solve_at(res, 2 * np.pi * 18.0, p)
    r_t, _ = res.contact_time_series(sol.x, p, 0)
    fr = ch.contact_status(res, 0)(sol.x, 2 * np.pi * 18.0, p)
    np.testing.assert_allclose(fr, [np.mean(r_t > GAP), 0.0, np.mean(r_t <= GAP)], rtol=0,
                               atol=1e-15)
    assert 0 < fr[2] < 1
    res, p, X, _ = _hbm(0.5, 20.0, nh=5)
    fr = ch.contact_status(res, 0)(X, 2 * np.pi * 20.0, p)
    assert fr[2] == 0 and 0 < fr[1] < 1 and fr.sum() == pytest.approx(1.0, abs=1e-15)


@pytest.mark.parametrize("M", [3, 8])
def test_iwan4_residual_is_M_jenkins_contacts(M):
    """The Iwan joint's residual and Jacobian are those of M Jenkins contacts on the same
    coordinate (kx = k_i, mu = 1, N0 = phi_i), to rounding, and so is the solution."""
    k, phi = ch.iwan4_sliders(*QO, M)
    jen = ch.MechanicalSystem(
        M=[[Mo]], C=[[Co]], K=[[Ko]],
        contacts=[ch.Contact(b=np.array([1.0]), kx=ki, mu=1.0, n0=fi) for ki, fi in zip(k, phi)],
        forcing=[ch.Forcing(1, np.array([1.0]), scale="F")], params={"F": 0.5})
    ri = ch.HBMResidual(iwan_oscillator(0.5, M=M), nh=5, nt=64)
    rj = ch.HBMResidual(jen, nh=5, nt=64)
    pm = ch.iwan4_distribution(*QO)[0]
    X = np.zeros(ri.nx)
    X[0], X[1], X[2], X[3] = 0.1 * pm, 0.6 * pm, -0.3 * pm, 0.05 * pm
    w, p = 2 * np.pi * 20.0, ri.system.p()
    Ri, Ji, _ = ri.evaluate(X, w, p)
    Rj, Jj, _ = rj.evaluate(X, w, p)
    np.testing.assert_allclose(Ri, Rj, rtol=0, atol=1e-14 * np.abs(Rj).max())
    np.testing.assert_allclose(dense(Ji), dense(Jj), rtol=0, atol=1e-14 * np.abs(dense(Jj)).max())
    si, sj = ch.solve_at(ri, w, p), ch.solve_at(rj, w, p)
    np.testing.assert_allclose(si.x, sj.x, rtol=0, atol=1e-12 * np.abs(sj.x).max())


def test_iwan4_small_forcing_is_the_stuck_linear_oscillator():
    """Below the first slip displacement every slider sticks: the traced response is the
    linear oscillator with k + K_T (complex receptance), peak at sqrt((k + K_T)/m)/(2 pi)."""
    k, phi = ch.iwan4_sliders(*QO, MO)
    delta1 = phi[0] / k[0]
    kt = QO[1]
    zeta = Co / (2 * np.sqrt((Ko + kt) * Mo))
    F = 0.5 * delta1 * 2 * zeta * (Ko + kt)            # resonant amplitude delta1 / 2
    res = ch.HBMResidual(iwan_oscillator(F), nh=3, nt=32)
    p = res.system.p()
    br = ch.trace_frf(res, p, 25.0, 40.0, options=ch.ContinuationOptions(progress=False),
                      records=[ch.measure("max").bind(res), ch.contact_status(res, 0)])
    assert br.status == "completed"
    for pt in range(0, br.n_points, 5):
        w = br.omega[pt]
        x1 = F / (Ko + kt - Mo * w ** 2 + 1j * w * Co)
        np.testing.assert_allclose(br.X[pt][1:3], [x1.real, -x1.imag], rtol=0,
                                   atol=1e-7 * abs(x1))          # Newton's tolerance
    pk = br.peak()
    f_lin = np.sqrt((Ko + kt) / Mo) / (2 * np.pi) * np.sqrt(1 - 2 * zeta ** 2)
    assert pk.f_hz == pytest.approx(f_lin, rel=1e-4)
    assert np.all(np.asarray(br.records["contact0_status"])[:, 0] == 1)     # all stick


@pytest.mark.slow
def test_iwan4_between_two_masses_hbm_matches_time_integration_from_rest():
    """The 2-DOF chain of the unilateral test with an Iwan joint (8 sliders) between the
    masses, near the first mode in macro-slip: HBM at Nh = 9 against scipy's integration from
    rest (40 periods, the sliders' forces as states) within 0.5 %, Nh = 1 visibly worse."""
    Mm = np.diag([1.0, 0.5])
    K = np.array([[2e4, -1e4], [-1e4, 1e4]])
    C = 1.5e-3 * K + np.diag([6.0, 0.0])
    b = np.array([-1.0, 1.0])
    F, f_hz = 3.0, 14.0
    law = ch.iwan4_law(MO)
    k, phi = ch.iwan4_sliders(*QO, MO)
    sysm = ch.MechanicalSystem(
        M=Mm, C=C, K=K, contacts=[ch.Contact(b=b, law=law.name,
                                             law_params=dict(zip(law.params, QO)))],
        forcing=[ch.Forcing(1, np.array([1.0, 0.0]), scale="F")], params={"F": F})
    w = 2 * np.pi * f_hz
    Mi = np.linalg.inv(Mm)

    def rhs(t, y):
        x, v, fi = y[:2], y[2:4], y[4:]
        vr = b @ v
        slip = ((fi >= phi) & (vr > 0)) | ((fi <= -phi) & (vr < 0))
        return np.r_[v, Mi @ (np.array([F * np.cos(w * t), 0.0]) - C @ v - K @ x - b * fi.sum()),
                     np.where(slip, 0.0, k * vr)]

    ns, periods = 2048, 40
    T = 2 * np.pi / w
    t = (periods - 2) * T + np.arange(2 * ns) * T / ns
    sol = solve_ivp(rhs, (0, t[-1]), np.zeros(4 + MO), method="RK45", rtol=1e-8, atol=1e-14,
                    t_eval=t)
    y, y_prev = sol.y[:2, ns:], sol.y[:2, :ns]
    assert np.abs(y - y_prev).max() < 1e-5 * np.abs(y).max()
    ref = np.r_[y.max(axis=1), -y.min(axis=1), (b @ y).max()]
    assert ref[-1] > 2 * ch.iwan4_distribution(*QO)[0]           # every slider slips
    err = {}
    for nh in (1, 9):
        res = ch.HBMResidual(sysm, nh=nh, nt=128)
        s = ch.solve_at(res, w, sysm.p())
        assert s.success
        Xr = res.reshape(s.x)
        th = 2 * np.pi * np.arange(4096) / 4096
        x = Xr[:, :1] + sum(Xr[:, 2 * h - 1:2 * h] * np.cos(h * th) + Xr[:, 2 * h:2 * h + 1]
                            * np.sin(h * th) for h in range(1, nh + 1))
        got = np.r_[x.max(axis=1), -x.min(axis=1), (b @ x).max()]
        err[nh] = np.abs(got / ref - 1).max()
    assert err[9] < 5e-3 and err[1] > 10 * err[9]


@pytest.mark.parametrize("eps", [None, 1e-2])
def test_residual_at_rest_has_a_finite_jacobian(eps):
    """X = 0 puts every switch at its tie (the unilateral spring with gap = 0 at r = gap, each
    slider's trial at 0, the beta = 0 delta slider of zero stiffness and slip force): R, J and
    dR/dp (by the gap, chi and beta as system parameters) are finite."""
    law = ch.iwan4_law(4)
    sysm = ch.MechanicalSystem(
        M=np.eye(2), C=np.eye(2), K=1e4 * np.eye(2),
        contacts=[ch.Contact(b=np.array([1.0, 0.0]), law="unilateral",
                             law_params={"kn": KN, "gap": "gap"}),
                  ch.Contact(b=np.array([-1.0, 1.0]), law=law.name,
                             law_params={"fs": 1.0, "kt": 3e4, "chi": "chi", "beta": "beta"})],
        forcing=[ch.Forcing(1, np.array([1.0, 0.0]))],
        params={"gap": 0.0, "chi": -0.5, "beta": 0.0})
    res = ch.HBMResidual(sysm, nh=3, nt=32, eps=eps)
    R, J, Jw = res.evaluate(np.zeros(res.nx), 2 * np.pi * 20.0, sysm.p())
    assert np.all(np.isfinite(R)) and np.all(np.isfinite(dense(J))) and np.all(np.isfinite(Jw))
    ad = ch.HBMResidual(sysm, nh=3, nt=32, eps=eps, jacobian="ad")
    assert np.all(np.isfinite(dense(ad.evaluate(np.zeros(res.nx), 2 * np.pi * 20.0,
                                                sysm.p())[1])))
    Jp = res.jacobian_p(np.zeros(res.nx), 2 * np.pi * 20.0, sysm.p())
    assert Jp.shape == (res.nx, 3) and np.all(np.isfinite(Jp))


def test_iwan4_parameter_sensitivity_matches_finite_differences():
    """dR/dp by F_S, K_T, chi and beta as system parameters (CasADi's derivative of the AFT
    graph through the sliders' quadrature) against central differences, in partial slip."""
    law = ch.iwan4_law(MO)
    sysm = ch.MechanicalSystem(
        M=[[Mo]], C=[[Co]], K=[[Ko]],
        contacts=[ch.Contact(b=np.array([1.0]), law=law.name,
                             law_params={n: n for n in law.params})],
        forcing=[ch.Forcing(1, np.array([1.0]))], params=dict(zip(law.params, QO)))
    res = ch.HBMResidual(sysm, nh=3, nt=64)
    p = sysm.p()
    pm = ch.iwan4_distribution(*QO)[0]
    X = np.zeros(res.nx)
    X[0], X[1], X[2], X[3] = 0.1 * pm, 0.6 * pm, -0.3 * pm, 0.05 * pm
    w = 2 * np.pi * 20.0
    Jp = res.jacobian_p(X, w, p)
    for j in range(p.size):
        h = 1e-7 * max(abs(p[j]), 1.0)
        dp = np.zeros(p.size)
        dp[j] = h
        fd = (res.evaluate(X, w, p + dp)[0] - res.evaluate(X, w, p - dp)[0]) / (2 * h)
        np.testing.assert_allclose(Jp[:, j], fd, rtol=0, atol=1e-6 * np.abs(fd).max())


def test_both_laws_in_one_system_condensed_and_compiled(tmp_path):
    """The unilateral stop, an Iwan joint and a Jenkins contact in one 3-DOF chain: the
    condensed residual's solution is a solution of the full one, and the compiled residual
    gives the VM's R and J."""
    law = ch.iwan4_law(MO)
    K = 1e4 * np.array([[2.0, -1.0, 0.0], [-1.0, 2.0, -1.0], [0.0, -1.0, 1.0]])
    sysm = ch.MechanicalSystem(
        M=np.diag([1.0, 0.5, 0.5]), C=1.5e-3 * K + np.diag([6.0, 0.0, 0.0]), K=K,
        contacts=[ch.Contact(b=np.array([-1.0, 1.0, 0.0]), law="unilateral",
                             law_params={"kn": 5e4, "gap": GAP}),
                  ch.Contact(b=np.array([1.0, 0.0, 0.0]), law=law.name,
                             law_params=dict(zip(law.params, QO))),
                  ch.Contact(b=np.array([0.0, -1.0, 1.0]), kx=2e4, mu=0.3, n0=2.0)],
        forcing=[ch.Forcing(1, np.array([1.0, 0.0, 0.0]), scale="F")], params={"F": 6.0})
    res = ch.HBMResidual(sysm, nh=4, nt=48)
    p = sysm.p()
    w = 2 * np.pi * 20.0
    cond = ch.CondensedResidual(res)
    assert cond.nx == 3 * res.layout.ncoef
    sol = ch.solve_at(cond, w, p)
    assert sol.success
    X = cond.expand(sol.x, w, p)
    Rv, Jv, _ = res.evaluate(X, w, p)
    assert np.linalg.norm(Rv) <= 1e-7 * np.linalg.norm(res.excitation(p))
    fr = [ch.contact_status(res, i)(X, w, p) for i in range(2)]
    assert 0 < fr[0][2] < 1 and 0 < fr[1][1] < 1          # the stop opens, the joint slips
    comp = ch.HBMResidual(sysm, nh=4, nt=48).compile(directory=str(tmp_path))
    if not comp.compiled:
        pytest.skip("no C compiler")
    Rc, Jc, _ = comp.evaluate(X, w, p)
    assert np.abs(Rc - Rv).max() <= 1e-12 * np.abs(Rv).max()
    assert np.abs(dense(Jc) - dense(Jv)).max() <= 1e-12 * np.abs(dense(Jv)).max()


def test_bonded_stiffnesses_give_the_stuck_and_closed_linear_starts():
    """Each law's stick stiffness (kn for the closed stop, K_T for the stuck joint) is the one
    of its coordinate for the bonded start and the frequency bands; below the first slip
    displacement the bonded start is the Iwan oscillator's solution (Newton from it stops at
    once)."""
    law = ch.iwan4_law(MO)
    sysm = ch.MechanicalSystem(
        M=np.eye(2), C=np.eye(2), K=1e4 * np.eye(2),
        contacts=[ch.Contact(b=np.array([1.0, 0.0]), law="unilateral",
                             law_params={"kn": KN, "gap": GAP}),
                  ch.Contact(b=np.array([-1.0, 1.0]), law=law.name,
                             law_params=dict(zip(law.params, QO)))])
    np.testing.assert_array_equal(coordinate_stiffnesses(sysm, sysm.p()), [KN, QO[1]])
    k, phi = ch.iwan4_sliders(*QO, MO)
    res = ch.HBMResidual(iwan_oscillator(1e-3 * phi[0]), nh=3, nt=32)
    sol = ch.solve_at(res, 2 * np.pi * 20.0, res.system.p(), starts=("bonded",))
    assert sol.success and sol.iterations <= 1


@pytest.mark.parametrize("case", ["unilateral from rest", "iwan macro-slip from rest",
                                  "iwan micro-slip from the HBM seed"])
def test_package_time_integration_agrees_with_the_hbm(case):
    """casadi_hbm.integrate (Newmark, Newton on each law's own step) to its steady state
    against the HBM at Nh = 9 within 0.5 % (max and min displacement); it is started from rest
    except in micro-slip, whose steady state remembers the start (module docstring), from the
    HBM's seed (timesim.hbm_state: the sliders' states of the reference march)."""
    sysm, f_hz, seeded = {
        "unilateral from rest": (unilateral_oscillator(), 18.0, False),
        "iwan macro-slip from rest": (iwan_oscillator(2.0), 20.0, False),
        "iwan micro-slip from the HBM seed": (iwan_oscillator(0.5), 20.0, True)}[case]
    p, w = sysm.p(), 2 * np.pi * f_hz
    res = ch.HBMResidual(sysm, nh=9, nt=128)
    sol = ch.solve_at(res, w, p)
    assert sol.success
    tr = ch.integrate(sysm, p, w, seed=sol.x if seeded else None,
                      options=ch.TimeOptions(steps_per_period=1024))
    assert tr.converged
    x_t = np.asarray(tr.x).reshape(len(tr.theta), -1)[:, 0]
    Xr = res.reshape(sol.x)[0]
    th = 2 * np.pi * np.arange(4096) / 4096
    x = Xr[0] + sum(Xr[2 * h - 1] * np.cos(h * th) + Xr[2 * h] * np.sin(h * th)
                    for h in range(1, 10))
    err = np.abs(np.array([x.max(), -x.min()]) / np.array([x_t.max(), -x_t.min()]) - 1).max()
    assert err < 5e-3


@pytest.mark.slow
def test_iwan4_micro_slip_memory_from_rest():
    """In micro-slip the sliders that never slip keep what the transient left them: from rest,
    scipy's integration and casadi_hbm.integrate reach the same steady state (within 0.01 %),
    which differs from the HBM's (every slider unloaded at the mean) by more than 0.3 %."""
    F, f_hz = 0.5, 20.0
    sysm = iwan_oscillator(F)
    p, w = sysm.p(), 2 * np.pi * f_hz
    x_ivp, change = iwan_time_integration(F, f_hz, np.zeros(2 + MO), periods=40)
    assert change < 1e-5
    tr = ch.integrate(sysm, p, w, options=ch.TimeOptions(steps_per_period=2048))
    assert tr.converged
    x_ts = np.asarray(tr.x).reshape(len(tr.theta), -1)[:, 0]
    m_ivp, m_ts = (np.array([x.max(), -x.min()]) for x in (x_ivp, x_ts))
    assert np.abs(m_ts / m_ivp - 1).max() < 1e-4
    got = _hbm(F, f_hz, nh=9)[3][:2]
    assert np.abs(got / m_ivp - 1).max() > 3e-3


def test_an_iwan_law_by_name_alone_in_a_fresh_process():
    """A study worker knows the law by name only: get_law("iwan4_m8") makes it on demand."""
    import subprocess
    import sys
    code = ("import casadi_hbm as ch; law = ch.get_law('iwan4_m8'); "
            "print(law.name, law.M, law.ns)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == ["iwan4_m8", "8", "9"]
    with pytest.raises(ValueError, match=r"'iwan4_mx': M must be written as a plain integer"):
        ch.get_law("iwan4_mx")
    with pytest.raises(ValueError, match=r"'iwan4_m007': M must be written as a plain"):
        ch.get_law("iwan4_m007")
    with pytest.raises(ValueError, match=r"M = 1 is out of range"):
        ch.get_law("iwan4_m1")
    assert type(ch.get_law("iwan4_m32")) is type(ch.get_law("iwan4"))      # the default M
