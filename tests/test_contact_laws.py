"""The 2D and 3D friction contacts (contact_laws.py) against independent truths: the Jenkins law
they reduce to (kn = 0; kn large without separation), the closed-form energy per cycle, a plain
numpy march of the same discrete law with the contact opening, the closed-form steady slip on a
circular orbit (3D), and CasADi's derivatives against central differences."""
import casadi as ca
import numpy as np
import pytest

import casadi_hbm as ch
from casadi_hbm import contact_laws as cl
from casadi_hbm import laws
from casadi_hbm.harmonics import HarmonicLayout
from conftest import QUIET

KT, MU, N0 = 2e5, 0.3, 100.0            # mu N0 / kt = 1.5e-4 m
A_LIM = MU * N0 / KT
NAMES = ("kt", "mu", "kn", "n0", "a0", "phase", "g0")


def qvec(kt=KT, mu=MU, kn=0.0, n0=N0, a0=0.0, phase=0.0, g0=0.0):
    return [kt, mu, kn, n0, a0, phase, g0]


def step_function(law):
    """The law's step and status as one casadi.Function of numbers (SX symbols inside)."""
    d, s = law.ncoord, law.nstate
    f, r, dr = ca.SX.sym("f", s), ca.SX.sym("r", d), ca.SX.sym("dr", d)
    w = ca.SX.sym("w")
    q = {n: ca.SX.sym(n) for n in law.params}
    qv = ca.vertcat(*[q[n] for n in law.params])
    z = ca.vertcat(law.step(f, r, dr, w, q))
    return ca.Function("step", [f, r, dr, w, qv], [z, law.status(f, r, dr, w, q)])


def march(law, R, q, theta, periods=2):
    """State and status samples of the last period for the displacement samples R (Ns, d):
    :func:`laws.reference_march` (the law's CasADi step accumulated sample by sample, from z = 0
    with the previous displacement at the mean, as the residual's march) and the law's status
    of each sample from the previous sample's state."""
    w = laws.sample_loads(law, q, theta)
    Z = laws.reference_march(law, R, q, w, periods=periods, states=True)
    return Z, statuses(law, R, Z, q, theta)


def statuses(law, r_t, z_t, q, theta):
    """The status of each sample of a period (0 stick, 1 slip, 2 open), the previous state
    being the previous sample's (a steady period)."""
    st = step_function(law).map(r_t.shape[0])
    w = laws.sample_loads(law, q, theta)
    prev = np.roll(z_t, 1, axis=0)
    out = st(prev.T, r_t.T, (r_t - np.roll(r_t, 1, axis=0)).T, w[None, :],
             np.repeat(np.asarray(q, dtype=float)[:, None], r_t.shape[0], axis=1))[1]
    return np.asarray(out).ravel()


def plain_march(R, kt, mu, kn, n0, a0, phase, g0, theta, periods=2):
    """The same discrete law written out with numpy, sample by sample with if statements (2D
    with R (Ns, 2), 3D with R (Ns, 3)): the independent reference."""
    ns, d = R.shape
    ft, prev = np.zeros(d - 1), R.mean(axis=0)
    out = np.empty((ns, d))
    for k in range(periods * ns + 1):
        n = k % ns
        N = max(n0 + a0 * np.cos(theta[n] + phase) + kn * (R[n, -1] - g0), 0.0)
        t = ft + kt * (R[n, :-1] - prev[:-1])
        norm = np.sqrt(np.sum(t * t))
        ft = t * (mu * N / norm) if norm > mu * N else t
        prev = R[n]
        out[n, :-1], out[n, -1] = ft, N
    return out


def loop_work(r, f):
    """The work of the force on its coordinate over one closed period of samples: the loop area
    by the trapezoid rule, sum 0.5 (f_n + f_{n-1}) (r_n - r_{n-1})."""
    return float(np.sum(0.5 * (f + np.roll(f, 1)) * (r - np.roll(r, 1))))


def grid(nt):
    return 2 * np.pi * np.arange(nt) / nt


# -- 2D: the Jenkins law it contains --------------------------------------------------------------
@pytest.mark.parametrize("eps", [None, 1e-2])
def test_2d_with_kn_zero_is_the_jenkins_law_to_the_bit(eps):
    """kn = 0: the paper's prescribed load; the tangential force is Jenkins (kx = kt) whatever
    the normal motion, with A0 > N0 so that the load opens the contact part of the period."""
    nt = 128
    th = grid(nt)
    rng = np.random.default_rng(1)
    u = 4 * A_LIM * np.cos(th) + 1.5 * A_LIM * np.sin(3 * th + 0.2) + 3e-5
    v = rng.standard_normal(nt) * 1e-3                      # arbitrary: kn = 0 ignores it
    q = qvec(kn=0.0, a0=1.3 * N0, phase=0.4, g0=2e-4)
    Z, S = march(cl.Friction2D(eps), np.column_stack([u, v]), q, th)
    jen = laws.Jenkins(eps)
    qj = [KT, MU, N0, 1.3 * N0, 0.4]
    f1 = laws.reference_march(jen, u, qj, laws.sample_loads(jen, qj, th))
    np.testing.assert_array_equal(Z[:, 0], f1)
    N_t = laws.normal_load(N0, 1.3 * N0, 0.4, th)
    if eps is None:
        np.testing.assert_array_equal(Z[:, 1], np.maximum(N_t, 0))
        assert set(np.unique(S)) == {0, 1, 2}              # stick, slip and open all occur
        np.testing.assert_array_equal(S == 2, N_t <= 0)
        assert np.all(Z[S == 2] == 0)                        # open: zero forces


@pytest.mark.parametrize("kn", [1e6, 1e9, 1e12])
def test_2d_with_stiff_normal_contact_and_no_separation_is_jenkins_at_constant_load(kn):
    """The normal approach that carries the load N0 through a stiff kn against a gap g0
    (v = g0 + N0 / kn): the forces are the 1D Jenkins law's at constant N0."""
    nt = 96
    th = grid(nt)
    g0 = 5e-5
    u = 3 * A_LIM * np.cos(th) + A_LIM * np.cos(2 * th + 1.0)
    v = np.full(nt, g0 + N0 / kn)
    Z, S = march(cl.Friction2D(), np.column_stack([u, v]), qvec(kn=kn, n0=0.0, g0=g0), th)
    jen = laws.Jenkins()
    qj = [KT, MU, N0, 0.0, 0.0]
    f1 = laws.reference_march(jen, u, qj, laws.sample_loads(jen, qj, th))
    np.testing.assert_allclose(Z[:, 1], N0, rtol=1e-9 * 1e12 / kn + 1e-12, atol=0)
    np.testing.assert_allclose(Z[:, 0], f1, rtol=0, atol=1e-9 * MU * N0 * 1e12 / kn + 1e-12)
    assert not np.any(S == 2) and np.any(S == 1) and np.any(S == 0)


# -- 2D: energy per cycle -------------------------------------------------------------------------
@pytest.mark.parametrize("ratio", [1.5, 4.0])
def test_2d_energy_per_cycle_at_constant_load_is_4muN(ratio):
    """u = a cos(theta) with the load N = n0 + kn v held constant: W = 4 mu N (a - mu N / kt),
    the loop area of the force samples, converging with Nt."""
    a = ratio * A_LIM
    kn, v = 3e6, 0.6 * N0 / 3e6               # N = 0.4 N0 (preload) + 0.6 N0 (normal spring)
    exact = 4 * MU * N0 * (a - MU * N0 / KT)
    errs = []
    for nt in (128, 512, 2048):
        th = grid(nt)
        u = a * np.cos(th)
        Z, _ = march(cl.Friction2D(), np.column_stack([u, np.full(nt, v)]),
                     qvec(kn=kn, n0=0.4 * N0), th)
        np.testing.assert_allclose(Z[:, 1], N0, rtol=1e-14)
        errs.append(abs(loop_work(u, Z[:, 0]) - exact) / exact)
    assert errs[0] > errs[1] > errs[2]
    assert errs[2] < 1e-3


def test_2d_dissipation_with_the_contact_opening_equals_the_plain_numpy_loop():
    """Imposed tangential and normal motion; the normal motion opens the contact for part of
    the period.  The dissipation (the loop integral of both forces) and the samples equal the
    plain numpy march; the open fraction is the closed form of the normal motion."""
    nt = 512
    th = grid(nt)
    kn, n0, g0 = 1e6, 40.0, 2e-5
    vm, vb = g0 + 2e-5, 1.2e-4                 # N = n0 + kn (v - g0) < 0 part of the period
    u = 5 * A_LIM * np.cos(th)
    v = vm + vb * np.cos(th + 0.9)
    R = np.column_stack([u, v])
    q = qvec(kn=kn, n0=n0, g0=g0)
    Z, S = march(cl.Friction2D(), R, q, th)
    ref = plain_march(R, *q, theta=th)
    np.testing.assert_allclose(Z, ref, rtol=0, atol=1e-12 * np.abs(ref).max())
    W = loop_work(u, Z[:, 0]) + loop_work(v, Z[:, 1])
    W_ref = loop_work(u, ref[:, 0]) + loop_work(v, ref[:, 1])
    assert W == pytest.approx(W_ref, rel=1e-12)
    # the contact opens where n0 + kn (v - g0) <= 0, i.e. cos(theta + 0.9) <= c: a fraction
    # 1 - arccos(c) / pi of the period
    c = -(n0 + kn * (vm - g0)) / (kn * vb)
    frac = 1 - np.arccos(c) / np.pi
    assert abs(np.mean(S == 2) - frac) <= 2 / nt
    assert 0.2 < frac < 0.8 and np.all(Z[S == 2] == 0)
    # the normal force is elastic (a0 = 0): its loop encloses no area (to the quadrature's
    # O(1/Nt^2)); the dissipation is the tangential slip's
    Wn = loop_work(v, Z[:, 1])
    assert W > 0 and abs(Wn) < 1e-3 * W
    print(f"2D opening {frac:.3f} of the period: W = {W:.6e} J (numpy {W_ref:.6e}), "
          f"normal loop {Wn:.1e} J")


# -- 3D -------------------------------------------------------------------------------------------
def orbit_fixed_point(a, nt):
    """The discrete steady state of the radial return on u_n = a e^{i theta_n}, step d = 2 pi /
    Nt: f_n = mu N e^{i (theta_n + psi)} with mu N cos(d/2) = kt a cos(d/2 + psi) (the trial
    parallel to f_n), the trial's magnitude |t|, and the contraction of an angle error per
    sample, kappa = mu N cos(d) / |t| (radial errors are projected out at once)."""
    d = 2 * np.pi / nt
    psi = np.arccos(MU * N0 * np.cos(d / 2) / (KT * a)) - d / 2
    t = MU * N0 * np.cos(d) + KT * a * (np.cos(psi) - np.cos(d + psi))
    return psi, MU * N0 * np.cos(d) / t


@pytest.mark.parametrize("ratio", [1.2, 3.0])
def test_3d_circular_orbit_slips_at_mu_n_in_the_closed_form_direction(ratio):
    """u = a (cos theta, sin theta): in steady sliding |f| = mu N at every sample and f is
    tangent to the slider's circle; f . u_hat = mu N cos(psi), continuous cos(psi) = mu N /
    (kt a), discrete psi of :func:`orbit_fixed_point`.  Unlike the 1D clip, the radial return
    keeps a memory of the start: the error of the direction decays by kappa^Nt per period, so
    the march here runs 8 periods (not the engine's default 2; the next test)."""
    a = ratio * A_LIM
    errs = []
    for nt in (256, 1024):
        th = grid(nt)
        R = np.column_stack([a * np.cos(th), a * np.sin(th), np.zeros(nt)])
        Z, S = march(cl.Friction3D(), R, qvec(kn=1e7), th, periods=8)
        f = Z[:, :2]
        fm = np.hypot(f[:, 0], f[:, 1])
        np.testing.assert_allclose(fm, MU * N0, rtol=1e-13)
        np.testing.assert_allclose(Z[:, 2], N0, rtol=1e-14)
        assert np.all(S == 1)
        radial = np.column_stack([np.cos(th), np.sin(th)])
        tangent = np.column_stack([-np.sin(th), np.cos(th)])
        cos_r = np.sum(f * radial, axis=1) / fm
        cos_t = np.sum(f * tangent, axis=1) / fm
        psi, _ = orbit_fixed_point(a, nt)
        np.testing.assert_allclose(cos_r, np.cos(psi), rtol=0, atol=1e-10)
        np.testing.assert_allclose(cos_t, np.sin(psi), rtol=0, atol=1e-10)
        slider = R[:, :2] - f / KT
        tang = np.sum(f * slider, axis=1) / (fm * np.hypot(slider[:, 0], slider[:, 1]))
        errs.append(max(np.abs(cos_r - MU * N0 / (KT * a)).max(), np.abs(tang).max()))
        # the energy per cycle: mu N times the slider's path 2 pi rho
        d = 2 * np.pi / nt
        rho = np.sqrt(a ** 2 - (MU * N0 / KT) ** 2)
        W = loop_work(R[:, 0], f[:, 0]) + loop_work(R[:, 1], f[:, 1])
        assert W == pytest.approx(2 * np.pi * MU * N0 * rho, rel=10 * d)
    assert errs[1] < errs[0] / 3 and errs[1] < 2e-2        # first order in 1/Nt


def test_3d_circular_orbit_transient_decays_by_the_closed_form_factor():
    """The start's memory after P periods: the direction error shrinks by kappa^Nt per period
    (orbit_fixed_point); near the slip threshold that is slow: at a = 1.2 mu N / kt, Nt = 256,
    two periods leave an error ~1e-2 in the direction cosine."""
    nt, a = 256, 1.2 * A_LIM
    th = grid(nt)
    R = np.column_stack([a * np.cos(th), a * np.sin(th), np.zeros(nt)])
    psi, kappa = orbit_fixed_point(a, nt)
    err = []
    for P in (2, 3, 4):
        f = march(cl.Friction3D(), R, qvec(kn=1e7), th, periods=P)[0][:, :2]
        err.append(np.abs(np.angle((f[:, 0] + 1j * f[:, 1]) * np.exp(-1j * (th + psi)))).max())
    print(f"3D orbit at 1.2 mu N / kt: direction error after 2, 3, 4 periods {err}, "
          f"kappa^Nt = {kappa ** nt:.4f}")
    for e0, e1 in zip(err, err[1:]):
        assert e1 / e0 == pytest.approx(kappa ** nt, rel=0.05)
    assert err[0] > 1e-3


def test_3d_along_one_direction_is_the_2d_contact():
    """A tangential motion along a fixed direction e in the contact plane: the 3D force is the
    2D contact's force along e (radial return = clip), with separation."""
    nt = 160
    th = grid(nt)
    s = 4 * A_LIM * np.cos(th) + A_LIM * np.sin(2 * th)
    v = 2e-5 + 1e-4 * np.cos(th + 2.0)
    q = qvec(kn=1e6, n0=30.0, a0=20.0, phase=0.3)
    Z2, S2 = march(cl.Friction2D(), np.column_stack([s, v]), q, th)
    e = np.array([np.cos(0.7), np.sin(0.7)])
    Z3, S3 = march(cl.Friction3D(), np.column_stack([s * e[0], s * e[1], v]), q, th)
    np.testing.assert_allclose(Z3[:, :2], Z2[:, :1] * e, rtol=0, atol=1e-12 * MU * N0)
    np.testing.assert_array_equal(Z3[:, 2], Z2[:, 1])
    assert set(np.unique(S2)) == {0, 1, 2}
    np.testing.assert_array_equal(S3, S2)
    np.testing.assert_allclose(Z3, plain_march(np.column_stack([s * e[0], s * e[1], v]), *q,
                                               theta=th), rtol=0, atol=1e-12 * MU * N0)


# -- derivatives and the smoothed laws -------------------------------------------------------------
STATES = {   # (f, r, dr, w) of one sample of the 3D law; the 2D law takes (u1, v)
    "stick": ([3.0, -2.0, 50.0], [1e-5, 2e-5, 1e-4], [1e-5, -2e-5, 1e-6], 20.0),
    "slip": ([25.0, -12.0, 50.0], [1e-5, 2e-5, 1e-4], [1e-4, -5e-5, 1e-6], 20.0),
    "open": ([25.0, -12.0, 50.0], [1e-5, 2e-5, -1e-4], [1e-4, -5e-5, 1e-6], 20.0),
    "zero": ([0.0, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0], 0.0),
}


def as2d(f, r, dr):
    return [f[0], f[2]], [r[0], r[2]], [dr[0], dr[2]]


@pytest.mark.parametrize("eps", [None, 1e-2])
@pytest.mark.parametrize("law_cls", [cl.Friction2D, cl.Friction3D])
@pytest.mark.parametrize("state", list(STATES))
def test_step_derivatives_against_central_differences(law_cls, eps, state):
    law = law_cls(eps)
    f, r, dr, w = STATES[state]
    if law.ncoord == 2:
        f, r, dr = as2d(f, r, dr)
    d = law.ncoord
    x = ca.SX.sym("x", 3 * d + 1)
    q = {n: v for n, v in zip(NAMES, qvec(kn=1e6, n0=0.0))}
    z = ca.vertcat(law.step(x[:d], x[d:2 * d], x[2 * d:3 * d], x[3 * d], q))
    fun = ca.Function("z", [x], [z, ca.jacobian(z, x)])
    x0 = np.array([*f, *r, *dr, w], dtype=float)
    z0, J = (np.asarray(v) for v in fun(x0))
    assert np.all(np.isfinite(J))
    status = float(step_function(law)(f, r, dr, w, list(q.values()))[1])
    assert status == {"stick": 0, "slip": 1, "open": 2, "zero": 2}[state]
    if state == "zero":                   # a tie of every switch: only finiteness is asked
        return
    scale = np.maximum(np.abs(x0), [10.0] * d + [1e-5] * (2 * d) + [10.0])
    h = 1e-6 * scale
    Jfd = np.column_stack([(np.asarray(fun(x0 + h[j] * e)[0]) - np.asarray(fun(x0 - h[j] * e)[0]))
                           .ravel() / (2 * h[j]) for j, e in enumerate(np.eye(x0.size))])
    np.testing.assert_allclose(J, Jfd, rtol=1e-6, atol=1e-7 * np.abs(J).max())


@pytest.mark.parametrize("law_cls", [cl.Friction2D, cl.Friction3D])
def test_smoothed_law_tends_to_the_exact_law(law_cls):
    nt = 128
    th = grid(nt)
    d = law_cls.ncoord
    R = np.column_stack([3 * A_LIM * np.cos(th + k) for k in range(d - 1)]
                        + [2e-5 + 1e-4 * np.cos(th + 2.0)])
    q = qvec(kn=1e6, n0=30.0, a0=20.0, phase=0.3)
    Z, _ = march(law_cls(), R, q, th)
    errs = [np.abs(march(law_cls(eps), R, q, th)[0] - Z).max() for eps in (1e-1, 1e-2, 1e-3)]
    assert errs[0] > errs[1] > errs[2] and errs[2] < 1e-2 * np.abs(Z).max()


def test_registered_and_exported():
    assert {"friction2d", "friction3d"} <= set(laws.law_names())
    assert isinstance(ch.get_law("friction2d"), ch.Friction2D)
    assert isinstance(ch.get_law("friction3d", eps=1e-3), ch.Friction3D)
    for law in (ch.Friction2D(), ch.Friction3D()):
        assert law.params == NAMES and law.nstate == law.ncoord
        with pytest.raises(ValueError, match=r"kn = -1 is out of range"):
            law.check("kn", -1.0)
        with pytest.raises(ValueError, match=r"g0 = -0.001 is out of range"):
            law.check("g0", -1e-3)
        assert law.check("n0", 0.0) == 0.0                 # a gap contact has no preload


def fd_jacobian(res, X, w, p, h):
    J = np.empty((res.nx, res.nx))
    for j in range(res.nx):
        e = np.zeros(res.nx)
        e[j] = h
        J[:, j] = (res.evaluate(X + e, w, p)[0] - res.evaluate(X - e, w, p)[0]) / (2 * h)
    return J


def dense(J):
    return J.toarray() if hasattr(J, "toarray") else np.asarray(J)


# -- in the residual: the Table 1 disk, the derivatives, closed-form HBM responses ---------------
def with_contacts(system, contacts, **kw):
    return ch.MechanicalSystem(M=system.M, C=system.C, K=system.K, contacts=contacts,
                               forcing=kw.get("forcing", system.forcing),
                               params=kw.get("params", system.params),
                               harmonic_terms=system.harmonic_terms,
                               dof_groups=system.dof_groups, name=system.name)


def disk_2d(disk, normal_row):
    """The cyclic Table 1 disk with its damper as a 2D contact of kn = 0: the 1D row tangential,
    ``normal_row`` normal, the paper's prescribed load."""
    s = disk.system("cyclic")
    c = s.contacts[0]
    contact = ch.Contact(b=np.vstack([c.b, normal_row]), law="friction2d", mu=c.mu, n0=c.n0,
                         a0=c.a0, phase=c.phase, law_params={"kt": c.kx, "kn": 0.0, "g0": 0.0})
    return with_contacts(s, [contact])


def test_disk_with_a_2d_contact_of_kn_zero_is_the_paper_model(disk, cyclic_small):
    """The Table 1 disk (cyclic, Nh = 3) with the damper a 2D contact of kn = 0 and a zero
    normal row: the same residual and Jacobian to rounding, the same peak; with an
    arbitrary normal row the same tangential force samples (kn = 0 ignores v; the prescribed
    N(t) then acts on the normal row's DOFs, so the response is another one)."""
    r1 = cyclic_small
    r2 = ch.HBMResidual(disk_2d(disk, np.zeros(4)), nh=3, nt=60)
    p = r1.system.p(A0=700.0)
    assert np.array_equal(r2.system.p(A0=700.0), p)
    X = np.random.default_rng(3).standard_normal(r1.nx) * 2e-6
    w = 2 * np.pi * 550.0
    R1, J1, Jw1 = r1.evaluate(X, w, p)
    R2, J2, Jw2 = r2.evaluate(X, w, p)
    # the same law (test_2d_with_kn_zero_is_the_jenkins_law_to_the_bit) on increments from
    # one BLAS product over two coordinates instead of one: the last bit may differ
    f1 = r1.contact_time_series(X, p, 0)[1]
    np.testing.assert_allclose(r2.contact_time_series(X, p, 0)[1][:, 0], f1, rtol=0,
                               atol=1e-14 * np.abs(f1).max())
    np.testing.assert_allclose(R2, R1, rtol=0, atol=1e-14 * np.abs(R1).max())
    np.testing.assert_allclose(dense(J2), dense(J1), rtol=0, atol=1e-14 * np.abs(dense(J1)).max())
    np.testing.assert_allclose(Jw2, Jw1, rtol=0, atol=1e-14 * np.abs(Jw1).max())
    b1 = ch.trace_frf(r1, p, 545, 556, options=QUIET)
    b2 = ch.trace_frf(r2, p, 545, 556, options=QUIET)
    pk1, pk2 = b1.peak(), b2.peak()
    print(f"disk peak 1D {pk1.value:.9e} m at {pk1.f_hz:.6f} Hz, 2D kn = 0: relative "
          f"differences {pk2.value / pk1.value - 1:.1e}, {pk2.f_hz / pk1.f_hz - 1:.1e}")
    assert pk2.value == pytest.approx(pk1.value, rel=1e-10)
    assert pk2.f_hz == pytest.approx(pk1.f_hz, rel=1e-10)
    r3 = ch.HBMResidual(disk_2d(disk, np.random.default_rng(4).standard_normal(4)), nh=3, nt=60)
    ft3 = r3.contact_time_series(X, p, 0)[1]
    np.testing.assert_allclose(ft3[:, 0], f1, rtol=0, atol=1e-14 * np.abs(f1).max())
    np.testing.assert_array_equal(ft3[:, 1], np.maximum(laws.normal_load(
        *r1.system.contact_values(p)[0][2:], r1.layout.theta), 0))


def pressed_oscillator(law="friction2d", kn=1e6, P=10.1, F=5.0, n0=0.0):
    """Tangential DOFs (1 for 2D, 2 for 3D) of mass 1 kg, spring 1e4 N/m, damper 1 N s/m, on a
    normal DOF (1 kg, ky = 1e4 N/m) pressed by the static force P against the contact (kn, n0):
    N = n0 + kn (P - n0) / (ky + kn).  Forcing F cos(w t) on u1 (and F sin(w t) on u2: a
    circular orbit)."""
    d = 2 if law == "friction2d" else 3
    fc, fs, f0 = np.zeros(d), np.zeros(d), np.zeros(d)
    fc[0], f0[-1] = 1.0, 1.0
    if d == 3:
        fs[1] = 1.0
    return ch.MechanicalSystem(
        M=np.eye(d), C=np.eye(d), K=1e4 * np.eye(d),
        contacts=[ch.Contact(b=np.eye(d), law=law, mu=0.3, n0=n0,
                             law_params={"kt": 5e4, "kn": "kn", "g0": 0.0})],
        forcing=[ch.Forcing(1, fc, fs, scale="F"), ch.Forcing(0, f0, scale="P")],
        params={"kn": kn, "F": F, "P": P})


def normal_force(kn, P=10.1, n0=0.0, ky=1e4):
    return n0 + kn * (P - n0) / (ky + kn)


def jenkins_1dof(n0):
    """The tangential DOF alone with a 1D Jenkins contact at the constant load n0."""
    return ch.MechanicalSystem(M=[[1.0]], C=[[1.0]], K=[[1e4]],
                               contacts=[ch.Contact(b=np.array([1.0]), kx=5e4, mu=0.3, n0=n0)],
                               forcing=[ch.Forcing(1, np.array([1.0]), scale=5.0)])


def test_2d_pressed_oscillator_is_the_1d_jenkins_oscillator_and_tends_to_it_as_kn_grows():
    """The normal DOF carries the static load P: N = kn P / (ky + kn) exactly, and the
    tangential HBM response is the 1D Jenkins oscillator's at N0 = N (to the solver's
    tolerance) for every kn; as kn -> inf, N -> P and the response tends to the 1D one at
    N0 = P, the difference falling like 1 / kn."""
    P, errs = 10.1, []
    for kn in (1e5, 1e7, 1e9):
        s2 = pressed_oscillator(kn=kn, P=P)
        r2 = ch.HBMResidual(s2, nh=5, nt=64)
        s1, sP = jenkins_1dof(normal_force(kn, P)), jenkins_1dof(P)
        r1, rP = ch.HBMResidual(s1, nh=5, nt=64), ch.HBMResidual(sP, nh=5, nt=64)
        err = 0.0
        for f_hz in (12.0, 20.0, 30.0):
            w = 2 * np.pi * f_hz
            x2 = ch.solve_at(r2, w, s2.p()).x.reshape(2, -1)
            x1 = ch.solve_at(r1, w, s1.p()).x
            xP = ch.solve_at(rP, w, sP.p()).x
            np.testing.assert_allclose(x2[0], x1, rtol=0, atol=1e-8 * np.abs(x1).max())
            np.testing.assert_allclose(x2[1, 1:], 0, atol=1e-12 * np.abs(x1).max())
            _, f_t = r2.contact_time_series(x2.ravel(), s2.p(), 0)
            np.testing.assert_allclose(f_t[:, 1], normal_force(kn, P), rtol=1e-9)
            err = max(err, np.abs(x2[0] - xP).max() / np.abs(xP).max())
        errs.append(err)
    print(f"pressed 2D oscillator against 1D Jenkins at N0 = P, kn = 1e5, 1e7, 1e9: {errs}")
    for e0, e1 in zip(errs, errs[1:]):                    # first order in 1 / kn
        assert 50 < e0 / e1 < 200
    assert errs[2] < 1e-4


def orbit_amplitude(w, F=5.0, N=normal_force(1e6), nt=64):
    """The 3D pressed oscillator's circular orbit u = a e^{i w t}: (k - m w^2 + i c w) a +
    mu N e^{i psi_d(a)} = F e^{i alpha} (orbit_fixed_point), |.| = F solved for a."""
    from scipy.optimize import brentq

    kt, mu, k, m, c = 5e4, 0.3, 1e4, 1.0, 1.0
    d = 2 * np.pi / nt

    def g(a):
        psi = np.arccos(mu * N * np.cos(d / 2) / (kt * a)) - d / 2
        return abs((k - m * w ** 2 + 1j * c * w) * a + mu * N * np.exp(1j * psi)) - F

    return brentq(g, mu * N * np.cos(d / 2) / kt * (1 + 1e-12), 1.0, xtol=1e-16, rtol=1e-14)


@pytest.mark.parametrize("f_hz", [12.0, 20.0])
def test_3d_pressed_oscillator_circular_orbit_is_the_closed_form(f_hz):
    """Forcing F e^{i w t} on the isotropic tangential plane: the HBM solution is a pure first
    harmonic circle of the closed-form radius (the discrete radial return's fixed point), with
    |ft| = mu N at every sample (4 periods in the march: the start's memory decays by kappa^Nt
    per period)."""
    s = pressed_oscillator("friction3d")
    res = ch.HBMResidual(s, nh=3, nt=64, periods=4)
    w = 2 * np.pi * f_hz
    sol = ch.solve_at(res, w, s.p())
    assert sol.success
    X = sol.x.reshape(3, -1)
    a = orbit_amplitude(w)
    print(f"3D orbit at {f_hz} Hz: HBM radius {np.hypot(*X[0, 1:3]):.12e}, closed form {a:.12e}")
    for i in range(2):
        assert np.hypot(*X[i, 1:3]) == pytest.approx(a, rel=1e-9)
        np.testing.assert_allclose(X[i, 3:], 0, atol=1e-9 * a)
    np.testing.assert_allclose(X[1, 1:3], [-X[0, 2], X[0, 1]], rtol=0, atol=1e-9 * a)  # u2 lags
    _, f_t = res.contact_time_series(sol.x, s.p(), 0)
    np.testing.assert_allclose(np.hypot(f_t[:, 0], f_t[:, 1]), 0.3 * normal_force(1e6),
                               rtol=1e-9)


JSTATES = {"stick": (2e-6, 1e-5), "slip": (3e-3, 1e-5), "open": (3e-3, -5e-3),
           "mixed": (2e-4, 0.0)}


@pytest.mark.parametrize("eps", [None, 1e-2])
@pytest.mark.parametrize("law", ["friction2d", "friction3d"])
@pytest.mark.parametrize("state", list(JSTATES))
def test_residual_jacobian_against_central_differences(law, state, eps):
    """dR/dX of the pressed oscillator against central differences with its contact sticking,
    slipping, open, or all three over the period (the normal DOF moving)."""
    s = pressed_oscillator(law, kn=1e6, n0=5.0)
    res = ch.HBMResidual(s, nh=3, nt=48, eps=eps)
    d = s.ndof
    rng = np.random.default_rng(7)
    ut, y0 = JSTATES[state]
    X = np.zeros((d, res.layout.ncoef))
    X[:-1, 1:] = rng.standard_normal((d - 1, res.layout.ncoef - 1)) * ut
    X[-1, 0] = y0
    if state == "mixed":
        X[-1, 1:3] = [1.5e-5, 1e-5]                    # opens when y < -n0 / kn = -5e-6
    X = X.ravel()
    w, p = 2 * np.pi * 20.0, s.p()
    _, J, _ = res.evaluate(X, w, p)
    J = dense(J)
    Jfd = fd_jacobian(res, X, w, p, h=1e-10)
    np.testing.assert_allclose(J, Jfd, rtol=0, atol=2e-6 * np.abs(J).max())
    if eps is None:
        law_ = ch.get_law(law)
        r_t, f_t = res.contact_time_series(X, p, 0)
        S = statuses(law_, r_t, f_t, list(s.contact_law_values(p, 0)), res.layout.theta)
        if state == "slip":
            assert np.mean(S == 1) > 0.5 and not np.any(S == 2)
        else:
            assert set(np.unique(S)) == {"stick": {0}, "open": {2}, "mixed": {0, 1, 2}}[state]


@pytest.mark.parametrize("eps", [None, 1e-2])
@pytest.mark.parametrize("law_cls", [cl.Friction2D, cl.Friction3D])
def test_kernel_tangent_is_the_ad_derivative_of_the_aft_graph(law_cls, eps):
    """The march's carried tangent (kernel_function) against CasADi's derivative of the
    unrolled AFT graph: two routes to dF/dr, in a period that sticks, slips and opens."""
    law = law_cls(eps)
    lay = HarmonicLayout(4, 40)
    d = law.ncoord
    rng = np.random.default_rng(8)
    rc = rng.standard_normal((d, lay.ncoef)) * 3 * A_LIM / np.arange(1, lay.ncoef + 1)
    rc[-1] = 0
    rc[-1, 0], rc[-1, 1] = 2e-5, 6e-5                      # N = kn v opens part of the period
    q = qvec(kn=1e6, n0=0.0, a0=0.0)
    F, dF = (np.asarray(x) for x in laws.kernel_function(law, lay)(rc.ravel(), q))
    rs = ca.SX.sym("r", d * lay.ncoef)
    aft = laws.aft_function(law, lay)
    Fa, Ja = (np.asarray(x) for x in ca.Function("J", [rs], [aft(rs, *q), ca.jacobian(
        aft(rs, *q), rs)])(rc.ravel()))
    np.testing.assert_allclose(F, Fa, rtol=0, atol=1e-12 * np.abs(Fa).max())
    np.testing.assert_allclose(dF, Ja, rtol=0, atol=1e-12 * np.abs(Ja).max())
    r_t = (lay.idft @ rc.T)
    Z, S = march(law, r_t, q, lay.theta)
    np.testing.assert_allclose((lay.dft @ Z[:, :d]).T.ravel(), F.ravel(), rtol=0,
                               atol=1e-12 * np.abs(F).max())
    if eps is None:
        assert set(np.unique(S)) == {0, 1, 2}


def mixed_system():
    """The 3D pressed oscillator with a 2D contact on (u2, v) and a 1D Jenkins contact on u1
    as well: three laws of 3, 2 and 1 coordinates in one residual."""
    s = pressed_oscillator("friction3d", kn=1e6, n0=5.0)
    extra = [ch.Contact(b=np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]), law="friction2d",
                        mu=0.2, n0=2.0, a0=1.0, law_params={"kt": 3e4, "kn": 5e5, "g0": 1e-6}),
             ch.Contact(b=np.array([1.0, 0.0, 0.0]), kx=2e4, mu=0.3, n0=1.0)]
    return with_contacts(s, list(s.contacts) + extra)


def test_mixed_laws_jacobian_against_central_differences():
    s = mixed_system()
    res = ch.HBMResidual(s, nh=3, nt=48)
    assert s.n_coords == 6
    rng = np.random.default_rng(9)
    X = (rng.standard_normal((3, res.layout.ncoef)) * [[2e-4], [2e-4], [1e-5]]).ravel()
    w, p = 2 * np.pi * 20.0, s.p()
    _, J, _ = res.evaluate(X, w, p)
    Jfd = fd_jacobian(res, X, w, p, h=1e-10)
    np.testing.assert_allclose(dense(J), Jfd, rtol=0, atol=2e-6 * np.abs(Jfd).max())
    assert ch.solve_at(res, w, p).success


@pytest.mark.parametrize("law", ["friction2d", "friction3d"])
def test_condensed_onto_the_contact_coordinates_is_the_full_solution(law):
    s = pressed_oscillator(law, kn=1e6, n0=5.0)
    res = ch.HBMResidual(s, nh=3, nt=48)
    cres = ch.condense(res, True)
    for f_hz in (12.0, 20.0):
        w, p = 2 * np.pi * f_hz, s.p()
        sol, csol = ch.solve_at(res, w, p), ch.solve_at(cres, w, p)
        assert sol.success and csol.success
        np.testing.assert_allclose(cres.expand(csol.x, w, p), sol.x, rtol=0,
                                   atol=1e-8 * np.abs(sol.x).max())


@pytest.mark.skipif(ch.codegen.find_compiler() is None, reason="no C compiler")
def test_mixed_laws_compile_to_the_same_numbers(tmp_path):
    s = mixed_system()
    vm = ch.HBMResidual(s, nh=3, nt=32)
    cc = ch.HBMResidual(s, nh=3, nt=32).compile(directory=tmp_path)
    assert cc.compiled
    X = (np.random.default_rng(10).standard_normal((3, vm.layout.ncoef))
         * [[2e-4], [2e-4], [1e-5]]).ravel()
    w, p = 2 * np.pi * 20.0, s.p()
    R0, J0, _ = vm.evaluate(X, w, p)
    R1, J1, _ = cc.evaluate(X, w, p)
    np.testing.assert_array_equal(R1, R0)
    np.testing.assert_array_equal(dense(J1), dense(J0))


@pytest.mark.parametrize("law", ["friction2d", "friction3d"])
def test_bonded_modes_have_kt_on_the_tangential_and_kn_on_the_normal_coordinates(law):
    """The law's stick stiffnesses per coordinate (bonded_stiffness): the bonded linear
    system's natural frequencies are sqrt((k + kt) / m) / 2 pi (tangential) and
    sqrt((ky + kn) / m) / 2 pi (normal); the frictionless ones sqrt(k / m) / 2 pi."""
    s = pressed_oscillator(law, kn=1e6)
    d = s.ndof
    free = ch.natural_frequencies_hz(s, s.p(), 1)
    bonded = ch.natural_frequencies_hz(s, s.p(), 1, bonded=True)
    np.testing.assert_allclose(free, np.sqrt(1e4) / (2 * np.pi), rtol=1e-12)
    want = np.sort([np.sqrt(1e4 + 5e4)] * (d - 1) + [np.sqrt(1e4 + 1e6)]) / (2 * np.pi)
    np.testing.assert_allclose(bonded, want, rtol=1e-12)


@pytest.mark.parametrize("law", ["friction2d", "friction3d"])
def test_contact_status_record_fractions(law):
    """records.contact_status on a period that sticks, slips and opens: the fractions of the
    law's status samples, and the open fraction is the closed form of the normal motion y =
    ya cos(theta) + yb sin(theta): open where n0 + kn y <= 0."""
    s = pressed_oscillator(law, kn=1e6, n0=5.0)
    res = ch.HBMResidual(s, nh=3, nt=240)
    X = np.zeros((s.ndof, res.layout.ncoef))
    X[:-1, 1:] = np.random.default_rng(7).standard_normal((s.ndof - 1, 6)) * 2e-4
    ya, yb = 1.5e-5, 1e-5
    X[-1, 1:3] = [ya, yb]
    X = X.ravel()
    p = s.p()
    frac = ch.contact_status(res, 0)(X, 2 * np.pi * 20.0, p)
    r_t, f_t = res.contact_time_series(X, p, 0)
    S = statuses(ch.get_law(law), r_t, f_t, list(s.contact_law_values(p, 0)), res.layout.theta)
    np.testing.assert_array_equal(frac, [np.mean(S == k) for k in range(3)])
    c = -5.0 / (1e6 * np.hypot(ya, yb))
    assert abs(frac[2] - (1 - np.arccos(c) / np.pi)) <= 1 / res.layout.nt
    assert frac[0] > 0 and frac[1] > 0


@pytest.mark.parametrize("eps", [None, 1e-2])
@pytest.mark.parametrize("law", ["friction2d", "friction3d"])
def test_residual_at_rest_has_finite_derivatives(law, eps):
    """X = 0 and no load (P = 0, n0 = 0): every increment, trial force and normal force is 0,
    the ties of every switch (the 3D norm at t = 0): the Jacobian is finite and the forces 0
    (the smoothed law: its softplus of width tiny, as n_ref = n0 + kn g0 = 0)."""
    s = pressed_oscillator(law, kn=1e6, n0=0.0, P=0.0)
    res = ch.HBMResidual(s, nh=2, nt=16, eps=eps)
    X, w, p = np.zeros(res.nx), 2 * np.pi * 20.0, s.p()
    R, J, Jw = res.evaluate(X, w, p)
    assert np.all(np.isfinite(dense(J))) and np.all(np.isfinite(Jw))
    _, f_t = res.contact_time_series(X, p, 0)
    assert np.all(np.abs(f_t) <= (0.0 if eps is None else 1e-29))


def test_a_residual_marches_the_periods_its_laws_need():
    """friction3d needs 4 periods (its start fades geometrically), the Jenkins law 2: a
    residual takes the largest of its laws' unless told."""
    assert ch.get_law("jenkins").periods == 2 and cl.Friction3D.periods == 4
    M = np.eye(3)
    b3 = np.eye(3)
    s3 = ch.MechanicalSystem(M=M, C=0.1 * M, K=1e4 * M, contacts=[ch.Contact(
        b=b3, law="friction3d", law_params=dict(kt=1e4, mu=0.3, kn=1e4, n0=1.0, a0=0.0,
                                                phase=0.0, g0=0.0))],
        forcing=[ch.Forcing(1, np.array([1.0, 0.0, 0.0]))])
    assert ch.HBMResidual(s3, nh=2, nt=16).periods == 4
    assert ch.HBMResidual(s3, nh=2, nt=16, periods=3).periods == 3
    s1 = ch.MechanicalSystem(M=M[:1, :1], C=M[:1, :1], K=M[:1, :1],
                             contacts=[ch.Contact(b=np.ones(1), kx=1.0, mu=0.3, n0=1.0)])
    assert ch.HBMResidual(s1, nh=2, nt=16).periods == 2
