"""Contact laws (laws.py): one definition per law, and everything generated from it agrees with
it -- the AFT graph, the tangent march of the fast engine, the reference march -- for the
Jenkins law and for a law added by writing one class (a unilateral gap spring)."""
import casadi as ca
import numpy as np
import pytest
import scipy.sparse as sp

import casadi_hbm as ch
from casadi_hbm import laws
from casadi_hbm.friction import jenkins_time
from casadi_hbm.harmonics import HarmonicLayout


@ch.register_law
class GapSpring(ch.ContactLaw):
    """f = kn (r - gap) once r exceeds the gap, 0 while it is open (no memory)."""

    name = "test_gap_spring"
    params = ("kn", "gap")
    ranges = {"kn": (0.0, None, False), "gap": (0.0, None, False)}

    def step(self, f, r, dr, w, q):
        return ca.fmax(q["kn"] * (r - q["gap"]), 0)


KN, GAP = 3e4, 1e-4


def gap_oscillator(with_jenkins=False):
    """m x'' + c x' + k x + f_gap(x) (+ a Jenkins element on x) = F cos(w t)."""
    contacts = [ch.Contact(b=np.array([1.0]), law="test_gap_spring",
                           law_params={"kn": KN, "gap": "gap"})]
    if with_jenkins:
        contacts.insert(0, ch.Contact(b=np.array([1.0]), kx=2e4, mu=0.3, n0=1.0, a0=0.5))
    return ch.MechanicalSystem(M=[[1.0]], C=[[0.5]], K=[[1e4]], contacts=contacts,
                               forcing=[ch.Forcing(1, np.array([1.0]), scale="F")],
                               params={"gap": GAP, "F": 2.0})


def fd_jacobian(res, X, w, p, h=1e-9):
    J = np.empty((res.nx, res.nx))
    for j in range(res.nx):
        d = np.zeros(res.nx)
        d[j] = h
        J[:, j] = (res.evaluate(X + d, w, p)[0] - res.evaluate(X - d, w, p)[0]) / (2 * h)
    return J


def dense(J):
    return J.toarray() if sp.issparse(J) else np.asarray(J)


@pytest.mark.parametrize("with_jenkins", [False, True])
def test_added_law_residual_jacobian_matches_finite_differences(with_jenkins):
    res = ch.HBMResidual(gap_oscillator(with_jenkins), nh=4, nt=64)
    p = res.system.p()
    X = np.zeros(res.nx)
    X[0], X[1], X[2] = 5e-5, 2.3e-4, -1.1e-4          # crosses the gap for part of the period
    w = 2 * np.pi * 17.0
    R, J, Jw = res.evaluate(X, w, p)
    Jfd = fd_jacobian(res, X, w, p)
    assert np.abs(dense(J) - Jfd).max() <= 1e-6 * np.abs(Jfd).max()
    # the unrolled AFT graph (f_R, its AD Jacobians) is the same law
    np.testing.assert_allclose(res.residual(X, w, p), R, rtol=0, atol=1e-12 * np.abs(R).max())
    ad = ch.HBMResidual(gap_oscillator(with_jenkins), nh=4, nt=64, jacobian="ad")
    Ra, Ja, _ = ad.evaluate(X, w, p)
    assert np.abs(dense(Ja) - dense(J)).max() <= 1e-12 * np.abs(dense(J)).max()
    # dR/dp (the gap, a named parameter) against central differences
    Jp = res.jacobian_p(X, w, p)
    k = res.system.param_names.index("gap")
    dp = np.zeros(p.size)
    dp[k] = 1e-9
    fd = (res.evaluate(X, w, p + dp)[0] - res.evaluate(X, w, p - dp)[0]) / 2e-9
    np.testing.assert_allclose(Jp[:, k], fd, rtol=1e-6, atol=1e-6 * np.abs(fd).max())


def test_added_law_force_is_the_law_and_solves():
    res = ch.HBMResidual(gap_oscillator(), nh=4, nt=64)
    p = res.system.p()
    sol = ch.solve_at(res, 2 * np.pi * 15.0, p)
    assert sol.success
    r_t, f_t = res.contact_time_series(sol.x, p, 0)
    np.testing.assert_array_equal(f_t, np.maximum(KN * (r_t - GAP), 0.0))
    assert (f_t == 0).any() and (f_t > 0).any()      # the gap opens and closes
    loop = ch.hysteresis(res, 0)(sol.x, 0.0, p)
    np.testing.assert_array_equal(loop[:, 1], f_t)


@pytest.mark.parametrize("law, q", [(laws.Jenkins(), (2e8, 0.3, 1100.0, 700.0, 0.4)),
                                    (GapSpring(), (KN, GAP))])
def test_reference_march_is_the_engines_march_to_the_bit(law, q):
    """The reference march (the law's step accumulated by CasADi, numpy in and out) and the
    engine's unrolled march with its tangent give the same force samples, bit for bit, from the
    same displacement samples."""
    lay = HarmonicLayout(5, 64)
    rc = np.random.default_rng(2).standard_normal(lay.ncoef) * 3e-6 / np.arange(1, 12)
    rc[0], rc[1] = 2e-5, 2.5e-4 if law.name != "jenkins" else 6e-6
    r_t = lay.idft @ rc
    w_t = laws.sample_loads(law, q, lay.theta)
    ref = laws.reference_march(law, r_t, q, w_t, r_mean=rc[0])
    m = laws.march_function(law, lay)
    Rm = r_t[m.n]
    dr = np.diff(Rm, prepend=rc[0])
    args = [dr, w_t[m.n], q] + ([Rm] if m.uses_r else [])
    f, _ = m.function(*args, *m.data)
    np.testing.assert_array_equal(ref[m.n[-lay.nt:]], np.asarray(f).ravel())
    np.testing.assert_array_equal(m.evaluate(*args)[0], np.asarray(f).ravel())   # VM = MX
    assert np.ptp(ref) > 0 and (law.name != "jenkins" or np.any(np.abs(ref) == w_t))  # slips
    assert np.array_equal(w_t, np.asarray(m.loads(q)).ravel())


def test_engine_and_reference_march_agree(cyclic7):
    r = cyclic7
    p = r.system.p(A0=700.0)
    X = np.random.default_rng(2).standard_normal(r.nx) * 2e-6
    r_t, f_t = r.contact_time_series(X, p, 0)
    kx, mu, n0, a0, ph = r.system.contact_values(p)[0]
    rc = np.asarray(r.system.contacts[0].b) @ r.reshape(X)
    ref = jenkins_time(r_t, kx, mu, laws.normal_load(n0, a0, ph, r.layout.theta), r_mean=rc[0])
    np.testing.assert_allclose(ref, f_t, rtol=0, atol=1e-12 * np.abs(f_t).max())


def test_normal_load_slip_limit_and_cubic_spring_are_one_definition_for_numpy_and_casadi():
    th = np.linspace(0, 2 * np.pi, 17)
    n0, a0, ph, mu = 100.0, 150.0, 0.4, 0.3
    s = ca.SX.sym("s", 3)
    N = laws.normal_load(s[0], s[1], s[2], th)
    Nf = ca.Function("N", [s], [N])
    np.testing.assert_array_equal(np.asarray(Nf([n0, a0, ph])).ravel(),
                                  laws.normal_load(n0, a0, ph, th))
    np.testing.assert_allclose(laws.normal_load(n0, a0, ph, th), n0 + a0 * np.cos(th + ph),
                               rtol=0, atol=0)
    for eps in (None, 1e-2):
        a_np = laws.slip_limit(mu, laws.normal_load(n0, a0, ph, th), eps, n_ref=n0)
        m = ca.SX.sym("mu")
        af = ca.Function("a", [m, s], [laws.slip_limit(m, N, eps, n_ref=s[0])])
        np.testing.assert_allclose(np.asarray(af(mu, [n0, a0, ph])).ravel(), a_np, rtol=1e-15,
                                   atol=0)
        assert np.all(a_np >= 0)
    assert np.all(laws.slip_limit(mu, laws.normal_load(n0, a0, ph, th))
                  == np.maximum(mu * (n0 + a0 * np.cos(th + ph)), 0))
    # the cubic spring: its stiffness is the derivative of its force
    k3, x = ca.SX.sym("k3"), ca.SX.sym("x")
    d = ca.Function("d", [k3, x], [ca.jacobian(laws.cubic_force(k3, x), x)])
    for kv, xv in ((2e9, 1e-3), (-5.0, 0.7), (1.0, 0.0)):
        assert float(d(kv, xv)) == pytest.approx(laws.cubic_stiffness(kv, xv), rel=1e-15)
        assert laws.cubic_force(kv, xv) == kv * xv ** 3


@pytest.mark.parametrize("nt", [64, 67])
def test_jenkins_march_tangent_matches_the_aft_graph_for_the_smoothed_law(nt):
    """Nt = 67 is not a multiple of laws.MARCH_BLOCK: the march ends each period with the
    remaining samples one by one."""
    assert nt % laws.MARCH_BLOCK == (0 if nt == 64 else 3)
    lay = HarmonicLayout(5, nt)
    law = laws.Jenkins(eps=1e-2)
    r = np.random.default_rng(4).standard_normal(lay.ncoef) * 3e-6
    q = [2e8, 0.3, 1100.0, 600.0, 0.3]
    F, dF = laws.kernel_function(law, lay)(r, q)
    rs = ca.SX.sym("r", lay.ncoef)
    aft = laws.aft_function(law, lay)
    J = ca.Function("J", [rs], [aft(rs, *q), ca.jacobian(aft(rs, *q), rs)])(r)
    np.testing.assert_allclose(np.asarray(F).ravel(), np.asarray(J[0]).ravel(), rtol=0,
                               atol=1e-12 * np.abs(np.asarray(J[0])).max())
    np.testing.assert_allclose(np.asarray(dF), np.asarray(J[1]), rtol=0,
                               atol=1e-12 * np.abs(np.asarray(J[1])).max())


def test_registry_and_contact_errors_name_the_field():
    assert "jenkins" in laws.law_names() and "test_gap_spring" in laws.law_names()
    assert isinstance(ch.get_law("jenkins"), ch.Jenkins)
    with pytest.raises(ValueError, match=r"law = 'nope' is not a registered contact law"):
        ch.get_law("nope")
    with pytest.raises(ValueError, match="already registered"):
        ch.register_law(type("Other", (ch.ContactLaw,), {"name": "jenkins", "params": ("k",),
                                                         "step": GapSpring.step}))
    with pytest.raises(ValueError, match="must define step"):
        ch.register_law(type("NoStep", (ch.ContactLaw,), {"name": "no_step"}))
    with pytest.raises(ValueError, match="distinct identifiers"):
        ch.register_law(type("Bad", (ch.ContactLaw,), {"name": "bad", "params": ("b",),
                                                       "step": GapSpring.step}))
    one = dict(M=[[1.0]], C=[[0.0]], K=[[1.0]], params={"gap": 1e-4})
    with pytest.raises(ValueError, match=r"contacts\[0\].kn is required by its law"):
        ch.MechanicalSystem(**one, contacts=[ch.Contact(b=np.ones(1), law="test_gap_spring",
                                                        law_params={"gap": 1e-4})])
    with pytest.raises(ValueError, match=r"contacts\[0\].kn = -1 is out of range"):
        ch.MechanicalSystem(**one, contacts=[ch.Contact(b=np.ones(1), law="test_gap_spring",
                                                        law_params={"kn": -1.0, "gap": 0.0})])
    with pytest.raises(ValueError, match=r"contacts\[0\] sets \['kx'\]"):
        ch.MechanicalSystem(**one, contacts=[ch.Contact(b=np.ones(1), kx=1.0,
                                                        law="test_gap_spring",
                                                        law_params={"kn": 1.0, "gap": 0.0})])
    with pytest.raises(ValueError, match=r"contacts\[0\].kx is required by its law 'jenkins'"):
        ch.MechanicalSystem(**one, contacts=[ch.Contact(b=np.ones(1), mu=0.3, n0=1.0)])
    s = gap_oscillator()
    with pytest.raises(ValueError, match="gap = -1 is out of range"):
        s.p(gap=-1.0)
    with pytest.raises(ValueError, match="supports only law = 'jenkins'"):
        ch.integrate(s, s.p(), 2 * np.pi * 15.0,
                     options=ch.TimeOptions(contact_solver="qp"))


def test_hysteresis_of_a_smoothed_residual_is_the_exact_law(cyclic7):
    """records.hysteresis of a smoothed residual marches the exact law (reference march)."""
    from casadi_hbm.residual import HBMResidual
    r = HBMResidual(cyclic7.system, nh=7, nt=128, eps=1e-2)
    p = r.system.p(A0=900.0)
    X = np.random.default_rng(5).standard_normal(r.nx) * 2e-6
    loop = ch.hysteresis(r, 0)(X, 0.0, p)
    kx, mu, n0, a0, ph = r.system.contact_values(p)[0]
    rc = np.asarray(r.system.contacts[0].b) @ r.reshape(X)
    N_t = n0 + a0 * np.cos(r.layout.theta + ph)
    ref = jenkins_time(r.layout.idft @ rc, kx, mu, N_t, r_mean=rc[0])
    np.testing.assert_allclose(loop[:, 1], ref, rtol=0, atol=1e-12 * np.abs(ref).max())
    assert np.all(np.abs(loop[:, 1]) <= np.maximum(mu * N_t, 0) * (1 + 1e-12))


@pytest.mark.skipif(ch.codegen.find_compiler() is None, reason="no C compiler")
def test_added_law_compiles_to_the_same_numbers(tmp_path):
    vm = ch.HBMResidual(gap_oscillator(True), nh=3, nt=32)
    cc = ch.HBMResidual(gap_oscillator(True), nh=3, nt=32).compile(directory=tmp_path)
    assert cc.compiled
    X = np.array([1e-5, 2e-4, -5e-5, 3e-5, 0, 0, 1e-5])
    p, w = vm.system.p(), 2 * np.pi * 16.0
    R0, J0, _ = vm.evaluate(X, w, p)
    R1, J1, _ = cc.evaluate(X, w, p)
    np.testing.assert_array_equal(R1, R0)
    np.testing.assert_array_equal(dense(J1), dense(J0))


def test_engine_marches_contacts_one_by_one_above_serial_min(monkeypatch):
    """Above laws.SERIAL_MIN the engine marches and projects the contacts one by one (each
    tangent projected while in cache): the same forces and tangents as the mapped march, for
    the Jenkins contacts of the full disk and for a law whose step uses r (the gap spring)."""
    disk = ch.BladedDisk(n_sectors=3)
    gaps = gap_oscillator(True)
    gaps = ch.MechanicalSystem(M=gaps.M, C=gaps.C, K=gaps.K, forcing=gaps.forcing,
                               params={"gap": GAP, "F": 2.0},
                               contacts=list(gaps.contacts) + [ch.Contact(
                                   b=np.array([1.0]), law="test_gap_spring",
                                   law_params={"kn": 2 * KN, "gap": 0.5 * GAP})])
    cases = [(disk.system("full"), disk.system("full").p(A0=700.0), 4e-6),
             (gaps, gaps.p(), 2e-4)]
    for system, p, scale in cases:
        res = ch.HBMResidual(system, nh=3, nt=30)
        X = np.random.default_rng(6).standard_normal(res.nx) * scale
        rc = (res.Bh @ X).reshape(len(system.contacts), -1)
        monkeypatch.setattr(laws, "SERIAL_MIN", 10 ** 9)
        F0, dF0 = (a.copy() for a in res.contact_forces(rc, p))
        monkeypatch.setattr(laws, "SERIAL_MIN", 0)
        F1, dF1 = res.contact_forces(rc, p)
        np.testing.assert_array_equal(F1, F0)
        np.testing.assert_array_equal(dF1, dF0)
        assert np.abs(dF0).max() > 0
        assert max(sum(c.law == k.law for c in system.contacts) for k in system.contacts) > 1
