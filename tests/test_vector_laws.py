"""Contact laws with several relative coordinates and internal states (laws.py, issue 15): a
law on d coordinates with an s-entry state goes through the same march with its exact tangent,
the same engine (dense and sparse J), the condensation, the graphs and the compiled path as a
one-coordinate law.  The truths: the same physics written as separate one-coordinate Jenkins
contacts (two elements on two coordinates as one law; two sliders in parallel on one
coordinate as one law with an internal state), and central finite differences."""
import casadi as ca
import numpy as np
import pytest
import scipy.sparse as sp

import casadi_hbm as ch
from casadi_hbm import laws
from casadi_hbm.harmonics import HarmonicLayout


@ch.register_law
class JenkinsPair(ch.ContactLaw):
    """Two Jenkins elements (stiffness kx, slip force mu n0 and mu n1) on two coordinates."""

    name = "test_jenkins_pair"
    params = ("kx", "mu", "n0", "n1")
    ncoord = 2

    def step(self, f, r, dr, w, q):
        return ca.vertcat(laws.jenkins_step(f[0], dr[0], q["mu"] * q["n0"], q["kx"]),
                          laws.jenkins_step(f[1], dr[1], q["mu"] * q["n1"], q["kx"]))


@ch.register_law
class TwoSliders(ch.ContactLaw):
    """Two Jenkins sliders in parallel on one coordinate: the state (f, f1, f2), f = f1 + f2."""

    name = "test_two_sliders"
    params = ("k1", "k2", "s1", "s2")
    nstate = 3

    def step(self, f, r, dr, w, q):
        f1 = laws.jenkins_step(f[1], dr[0], q["s1"], q["k1"])
        f2 = laws.jenkins_step(f[2], dr[0], q["s2"], q["k2"])
        return ca.vertcat(f1 + f2, f1, f2)


KX, MU, N0, N1 = 4e4, 0.3, 2.0, 1.2


def chain(vector: bool, kind="pair"):
    """Two masses on springs to the ground and to each other; the contacts as one vector law
    or as the equivalent one-coordinate Jenkins contacts."""
    K = np.array([[2e4, -1e4], [-1e4, 1.5e4]])
    M = np.diag([1.0, 0.7])
    C = 1e-4 * K + 0.2 * M
    e0, e01 = np.array([1.0, 0.0]), np.array([-1.0, 1.0])
    if kind == "pair":
        if vector:
            contacts = [ch.Contact(b=np.vstack([e0, e01]), law="test_jenkins_pair",
                                   law_params={"kx": KX, "mu": MU, "n0": "N0", "n1": N1})]
        else:
            contacts = [ch.Contact(b=e0, kx=KX, mu=MU, n0="N0"),
                        ch.Contact(b=e01, kx=KX, mu=MU, n0=N1)]
    else:
        if vector:
            contacts = [ch.Contact(b=e0, law="test_two_sliders",
                                   law_params={"k1": KX, "k2": 0.5 * KX, "s1": MU * N0,
                                               "s2": MU * N1})]
        else:
            contacts = [ch.Contact(b=e0, kx=KX, mu=MU, n0=N0),
                        ch.Contact(b=e0, kx=0.5 * KX, mu=MU, n0=N1)]
    return ch.MechanicalSystem(M=M, C=C, K=K, contacts=contacts,
                               forcing=[ch.Forcing(1, np.array([0.0, 1.0]), scale="F")],
                               params={"N0": N0, "F": 3.0})


def dense(J):
    return J.toarray() if sp.issparse(J) else np.asarray(J)


def state_X(res, seed=0):
    rng = np.random.default_rng(seed)
    return 4e-5 * rng.standard_normal(res.nx)       # slips part of the period


@pytest.mark.parametrize("kind", ["pair", "sliders"])
def test_vector_law_equals_the_same_physics_as_one_coordinate_contacts(kind):
    """R and J of the vector law equal those of the separate Jenkins contacts (rounding)."""
    a = ch.HBMResidual(chain(True, kind), nh=5, nt=64)
    b = ch.HBMResidual(chain(False, kind), nh=5, nt=64)
    p = a.system.p()
    assert np.array_equal(p, b.system.p())
    w = 2 * np.pi * 21.0
    for seed in range(3):
        X = state_X(a, seed)
        Ra, Ja, Jwa = a.evaluate(X, w, p)
        Rb, Jb, Jwb = b.evaluate(X, w, p)
        scale = np.abs(Rb).max()
        assert np.abs(Ra - Rb).max() <= 1e-12 * scale
        assert np.abs(dense(Ja) - dense(Jb)).max() <= 1e-12 * np.abs(dense(Jb)).max()
        assert np.array_equal(Jwa, Jwb)


@pytest.mark.parametrize("kind", ["pair", "sliders"])
def test_vector_law_jacobian_matches_finite_differences_and_the_graphs(kind):
    res = ch.HBMResidual(chain(True, kind), nh=4, nt=48)
    p = res.system.p()
    w = 2 * np.pi * 19.0
    X = state_X(res, 5)
    R, J, _ = res.evaluate(X, w, p)
    J = dense(J)
    h = 1e-10
    Jfd = np.column_stack([(res.evaluate(X + h * e, w, p)[0] - res.evaluate(X - h * e, w, p)[0])
                           / (2 * h) for e in np.eye(res.nx)])
    assert np.abs(J - Jfd).max() <= 1e-6 * np.abs(J).max()
    # the CasADi graphs (F-only AFT, the kernel graph, the AD reference, the tangent graph)
    assert np.abs(res.residual(X, w, p) - R).max() <= 1e-12 * np.abs(R).max()
    _, Jk, _ = (np.asarray(v) for v in res.f_RJ(X, w, p))
    assert np.abs(dense(Jk) - J).max() <= 1e-10 * np.abs(J).max()
    ad = ch.HBMResidual(res.system, nh=4, nt=48, jacobian="ad")
    _, Jad, _ = ad.evaluate(X, w, p)
    assert np.abs(dense(Jad) - J).max() <= 1e-10 * np.abs(J).max()
    V = np.random.default_rng(1).standard_normal(res.nx)
    Rg, G = (np.asarray(v).ravel() for v in res.f_RG(X, V, w, p))
    assert np.abs(G - (J @ V + res.evaluate(X, w, p)[2])).max() <= 1e-10 * np.abs(G).max()


def test_vector_law_kernel_reference_march_and_time_series_agree():
    law = ch.get_law("test_jenkins_pair")
    lay = HarmonicLayout(5, 64)
    rng = np.random.default_rng(2)
    r = 3e-5 * rng.standard_normal(2 * lay.ncoef)
    q = [KX, MU, N0, N1]
    F, dF = (np.asarray(v) for v in laws.kernel_function(law, lay)(r, q))
    Fa = np.asarray(laws.aft_function(law, lay)(r, *q)).ravel()
    assert np.abs(F.ravel() - Fa).max() <= 1e-12 * np.abs(Fa).max()
    # each coordinate is a 1D Jenkins with its own slip force
    jl = ch.get_law("jenkins")
    for i, n in enumerate((N0, N1)):
        Fi, dFi = (np.asarray(v) for v in laws.kernel_function(jl, lay)(
            r[i * lay.ncoef:(i + 1) * lay.ncoef], [KX, MU, n, 0.0, 0.0]))
        sl = slice(i * lay.ncoef, (i + 1) * lay.ncoef)
        assert np.abs(F.ravel()[sl] - Fi.ravel()).max() <= 1e-12 * np.abs(Fi).max()
        assert np.abs(dF[sl, sl] - dFi).max() <= 1e-12 * np.abs(dFi).max()
        other = slice((1 - i) * lay.ncoef, (2 - i) * lay.ncoef)
        assert np.all(dF[sl, other] == 0)
    # reference march: force samples (Nt, 2) and the state
    r_t = lay.idft @ r.reshape(2, lay.ncoef).T
    ft = laws.reference_march(law, r_t, q, 0.0)
    assert ft.shape == (lay.nt, 2)
    assert np.abs(lay.dft @ ft - F.reshape(2, lay.ncoef).T).max() <= 1e-12 * np.abs(F).max()
    # the residual's own series
    sysm = chain(True)
    res = ch.HBMResidual(sysm, nh=5, nt=64)
    X = state_X(res, 3)
    r_s, f_s = res.contact_time_series(X, sysm.p(), 0)
    assert r_s.shape == f_s.shape == (64, 2)
    f_ref = laws.reference_march(law, r_s, q, 0.0)
    np.testing.assert_allclose(f_s, f_ref, rtol=0, atol=1e-12 * np.abs(f_s).max())
    assert np.any(np.abs(f_s[:, 0]) == MU * N0) and np.ptp(f_s[:, 1]) > 0     # slips
    # the march itself, from the reference's own increments: the same numbers to the bit
    m = laws.march_function(law, lay)
    Rm = r_s[m.n]
    dr = np.diff(Rm, axis=0, prepend=r_s.mean(axis=0)[None, :])
    f, G = m.evaluate(dr, np.zeros(m.n.size), q)
    assert f.shape == (lay.nt, 2) and G.shape == (lay.nt, 2, 2 * lay.ncoef)
    np.testing.assert_array_equal(f, f_ref[m.n[-lay.nt:]])
    fm, _ = m.function(dr, np.zeros(m.n.size), q, *m.data)
    np.testing.assert_array_equal(np.asarray(fm), f)                   # VM = MX


def test_internal_state_reference_march_returns_the_state():
    law = ch.get_law("test_two_sliders")
    th = 2 * np.pi * np.arange(64) / 64
    r_t = 3e-5 * np.cos(th)
    q = [KX, 0.5 * KX, MU * N0, MU * N1]
    z = laws.reference_march(law, r_t, q, 0.0, states=True)
    assert z.shape == (64, 3)
    assert np.allclose(z[:, 0], z[:, 1] + z[:, 2], rtol=0, atol=1e-15)
    f = laws.reference_march(law, r_t, q, 0.0)
    assert np.array_equal(f, z[:, 0])
    # each slider is the 1D Jenkins law at its own stiffness and slip force
    jl = ch.get_law("jenkins")
    for k, (kx, s) in enumerate(((KX, MU * N0), (0.5 * KX, MU * N1))):
        fj = laws.reference_march(jl, r_t, [kx, 1.0, s, 0.0, 0.0], s)
        assert np.array_equal(fj, z[:, k + 1])


def test_vector_law_condensed_and_compiled_agree(tmp_path):
    sysm = chain(True)
    res = ch.HBMResidual(sysm, nh=4, nt=48)
    p = sysm.p()
    w = 2 * np.pi * 20.0
    cond = ch.CondensedResidual(res)
    assert cond.nx == 2 * res.layout.ncoef
    sol = ch.solve_at(cond, w, p)
    assert sol.success
    X = cond.expand(sol.x, w, p)
    R = res.evaluate(X, w, p)[0]
    assert np.linalg.norm(R) <= 1e-7 * np.linalg.norm(res.excitation(p))
    Rv, Jv, _ = res.evaluate(X, w, p)
    comp = ch.HBMResidual(sysm, nh=4, nt=48).compile(directory=str(tmp_path))
    if not comp.compiled:
        pytest.skip("no C compiler")
    Rc, Jc, _ = comp.evaluate(X, w, p)
    assert np.abs(Rc - Rv).max() <= 1e-12 * np.abs(Rv).max()
    assert np.abs(dense(Jc) - dense(Jv)).max() <= 1e-12 * np.abs(dense(Jv)).max()


def test_mixed_coordinate_counts_in_one_system():
    """A 2-coordinate contact beside a 1-coordinate one: the engine's flat blocks."""
    e0, e01 = np.array([1.0, 0.0]), np.array([-1.0, 1.0])
    base = chain(True)
    mixed = ch.MechanicalSystem(
        M=base.M, C=base.C, K=base.K, forcing=base.forcing, params=base.params,
        contacts=[ch.Contact(b=np.vstack([e0, e01]), law="test_jenkins_pair",
                             law_params={"kx": KX, "mu": MU, "n0": "N0", "n1": N1}),
                  ch.Contact(b=e01, kx=0.5 * KX, mu=MU, n0=1.0)])
    split = ch.MechanicalSystem(
        M=base.M, C=base.C, K=base.K, forcing=base.forcing, params=base.params,
        contacts=[ch.Contact(b=e0, kx=KX, mu=MU, n0="N0"), ch.Contact(b=e01, kx=KX, mu=MU, n0=N1),
                  ch.Contact(b=e01, kx=0.5 * KX, mu=MU, n0=1.0)])
    assert mixed.n_coords == 3 and mixed.contact_rows(1) == slice(2, 3)
    a, b = ch.HBMResidual(mixed, nh=3, nt=40), ch.HBMResidual(split, nh=3, nt=40)
    X = state_X(a, 4)
    w, p = 2 * np.pi * 22.0, mixed.p()
    Ra, Ja, _ = a.evaluate(X, w, p)
    Rb, Jb, _ = b.evaluate(X, w, p)
    assert np.abs(Ra - Rb).max() <= 1e-12 * np.abs(Rb).max()
    assert np.abs(dense(Ja) - dense(Jb)).max() <= 1e-12 * np.abs(dense(Jb)).max()
    F, dF = a.contact_forces(a.Bh @ X, p)
    assert F.shape == (3, a.layout.ncoef)
    assert [blk.shape for blk in dF] == [(2 * a.layout.ncoef,) * 2, (a.layout.ncoef,) * 2]


def test_vector_law_errors_name_the_field():
    with pytest.raises(ValueError, match=r"contacts\[0\]\.b must have shape \(2, 2\).*2 relative"):
        ch.MechanicalSystem(M=np.eye(2), C=np.eye(2), K=np.eye(2),
                            contacts=[ch.Contact(b=np.array([1.0, 0.0]), law="test_jenkins_pair",
                                                 law_params={"kx": 1, "mu": 1, "n0": 1,
                                                             "n1": 1})])

    class Bad(ch.ContactLaw):
        name = "test_bad_ncoord"
        ncoord = 0

        def step(self, f, r, dr, w, q):
            return f
    with pytest.raises(ValueError, match=r"Bad\.ncoord = 0 is out of range"):
        ch.register_law(Bad)

    class Short(ch.ContactLaw):
        name = "test_short_state"
        ncoord = 2

        def step(self, f, r, dr, w, q):
            return f[0]
    ch.register_law(Short)
    with pytest.raises(ValueError, match=r"Short\.step returned shape \(1, 1\).*allowed \(2, 1\)"):
        laws.aft_function(Short(), HarmonicLayout(2, 16))


def test_vector_law_sparse_assembly_equals_the_separate_contacts():
    """A chain large enough for the sparse J (beyond solve.DENSE_UNKNOWNS), with pair contacts
    along it: the same sparse J as the separate one-coordinate contacts."""
    n = 60
    K = sp.diags([-1e4 * np.ones(n - 1), 2e4 * np.ones(n), -1e4 * np.ones(n - 1)], [-1, 0, 1])
    M = sp.identity(n)
    C = 1e-4 * K + 0.2 * M
    e = np.eye(n)
    pair, split = [], []
    for j in range(0, n - 2, 3):
        b0, b1 = e[j], e[j + 2] - e[j + 1]
        pair.append(ch.Contact(b=np.vstack([b0, b1]), law="test_jenkins_pair",
                               law_params={"kx": KX, "mu": MU, "n0": "N0", "n1": N1}))
        split += [ch.Contact(b=b0, kx=KX, mu=MU, n0="N0"), ch.Contact(b=b1, kx=KX, mu=MU, n0=N1)]
    kw = dict(M=M, C=C, K=K, forcing=[ch.Forcing(1, e[n // 2], scale="F")],
              params={"N0": N0, "F": 3.0})
    a = ch.HBMResidual(ch.MechanicalSystem(contacts=pair, **kw), nh=3, nt=32)
    b = ch.HBMResidual(ch.MechanicalSystem(contacts=split, **kw), nh=3, nt=32)
    X = state_X(a, 7)
    w, p = 2 * np.pi * 15.0, a.system.p()
    Ra, Ja, _ = a.evaluate(X, w, p)
    Rb, Jb, _ = b.evaluate(X, w, p)
    assert sp.issparse(Ja) and sp.issparse(Jb)
    assert np.abs(Ra - Rb).max() <= 1e-12 * np.abs(Rb).max()
    assert abs(Ja - Jb).max() <= 1e-12 * abs(Jb).max()


def test_vector_law_traces_the_same_response_as_the_separate_contacts():
    """The response and its Hill stability (the default record) along it."""
    q = ch.ContinuationOptions(progress=False)
    peaks, stab = [], []
    for vector in (True, False):
        res = ch.HBMResidual(chain(vector), nh=3, nt=32)
        b = ch.trace_frf(res, res.system.p(), 13.0, 17.0, options=q,
                         records=[ch.measure("max").bind(res), ch.stability_record(res)])
        assert b.status == "completed"
        peaks.append(b.peak())
        stab.append(np.asarray(b.records["max_real_floquet"], dtype=float))
    assert abs(peaks[0].value / peaks[1].value - 1) <= 1e-9
    assert abs(peaks[0].f_hz / peaks[1].f_hz - 1) <= 1e-9
    assert stab[0].shape == stab[1].shape
    assert np.abs(stab[0] - stab[1]).max() <= 1e-9 * np.abs(stab[1]).max()


@ch.register_law
class PressedJenkins(ch.ContactLaw):
    """A 2D law whose normal force depends on v alone (N = max(n0 + kn v, 0)) and whose
    bonded stiffness is one per coordinate: the march's tangent has structural zeros (the
    normal force's rows by the tangential coordinate), the review's crash (densified now)."""

    name = "test_pressed_jenkins"
    params = ("kt", "mu", "kn", "n0")
    ncoord = 2

    def step(self, f, r, dr, w, q):
        n = ca.fmax(q["n0"] + q["kn"] * r[1], 0)
        return ca.vertcat(laws.jenkins_step(f[0], dr[0], q["mu"] * n, q["kt"]), n)

    def bonded_stiffness(self, values):
        return [values["kt"], values["kn"]]


def test_law_with_structural_zeros_in_its_tangent_evaluates_and_starts():
    e0, e01 = np.array([1.0, 0.0]), np.array([-1.0, 1.0])
    base = chain(False)
    sysm = ch.MechanicalSystem(
        M=base.M, C=base.C, K=base.K, forcing=base.forcing, params=base.params,
        contacts=[ch.Contact(b=np.vstack([e0, e01]), law="test_pressed_jenkins",
                             law_params={"kt": KX, "kn": 3e4, "mu": MU, "n0": "N0"})])
    res = ch.HBMResidual(sysm, nh=4, nt=48)
    p, w = sysm.p(), 2 * np.pi * 19.0
    X = state_X(res, 11)
    R, J, _ = res.evaluate(X, w, p)
    J = dense(J)
    h = 1e-10
    Jfd = np.column_stack([(res.evaluate(X + h * e, w, p)[0] - res.evaluate(X - h * e, w, p)[0])
                           / (2 * h) for e in np.eye(res.nx)])
    assert np.abs(J - Jfd).max() <= 1e-6 * np.abs(J).max()
    assert ch.solve.bonded_stiffness(sysm, p) == pytest.approx((KX + 3e4) / 2)
    assert np.array_equal(ch.solve.coordinate_stiffnesses(sysm, p), [KX, 3e4])
    assert ch.solve_at(res, w, p).success
    with pytest.raises(ValueError, match="states=True and status=True are exclusive"):
        laws.reference_march(ch.get_law("jenkins"), np.zeros(8), [1, 1, 1, 0, 0], 1.0,
                             states=True, status=True)
