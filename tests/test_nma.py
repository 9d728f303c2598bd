"""Nonlinear modes (EPMC, casadi_hbm/nma.py) against independent truths: finite differences,
the linear modes (state space, proportional damping), the Jenkins describing function, the
frictionless limit, and the full disk against its cyclic sector."""
import numpy as np
import pytest

import casadi_hbm as ch
from casadi_hbm.nma import Backbone, BackboneOptions, EPMCResidual, backbone


def jenkins_oscillator(m=1.0, k=1e4, kt=3e4, mu=0.3, n0=10.0, c=0.0):
    return ch.MechanicalSystem(M=np.array([[m]]), C=np.array([[c]]), K=np.array([[k]]),
                               contacts=[ch.Contact(b=np.array([1.0]), kx=kt, mu=mu, n0=n0)],
                               forcing=[], params={})


def two_dof(alpha=2.0, beta=1e-5, kt=5e4):
    """2-DOF chain with a Jenkins contact to ground on DOF 1 and damping proportional to the
    mass and to the stuck stiffness (K + kt on DOF 1): its stuck linear modes have the exact
    damping ratio (alpha/w + beta w)/2."""
    M = np.diag([1.0, 0.5])
    K = np.array([[3e4, -1e4], [-1e4, 1e4]])
    Kb = K + np.diag([0.0, kt])
    return ch.MechanicalSystem(M=M, C=alpha * M + beta * Kb, K=K,
                               contacts=[ch.Contact(b=np.array([0.0, 1.0]), kx="kt", mu=0.3,
                                                    n0="N0")],
                               forcing=[ch.Forcing(harmonic=1, cos_amp=np.array([1.0, 0.0]),
                                                   scale="F")],
                               params={"kt": kt, "N0": 5.0, "F": 0.0})


@pytest.fixture(scope="module")
def disk_backbone():
    disk = ch.BladedDisk()
    sysm = disk.system("cyclic")
    res = ch.HBMResidual(sysm, nh=5, nt=120)       # the full disk: nt a multiple of 30
    p = sysm.p(E0=0.0)
    return disk, res, p, backbone(res, p, 1e-6, 1e-2)


def _fd_jacobian(ep, y, a, p, h=1e-6):
    """Central differences, each step relative to its unknown's own scale (the static
    coefficients are displacements of ~1e-6 m, the shape ~1, omega ~3e3)."""
    J = np.zeros((y.size, y.size))
    floor = 1e-3 * np.abs(y[:ep.nx]).max()
    for j in range(y.size):
        e = np.zeros(y.size)
        e[j] = h * max(abs(y[j]), floor if j < ep.nx else 1.0)
        J[:, j] = (ep.evaluate(y + e, a, p)[0] - ep.evaluate(y - e, a, p)[0]) / (2 * e[j])
    return J


@pytest.mark.parametrize("contact", ["jenkins", "friction2d"])
def test_jacobian_and_graph_against_finite_differences(contact):
    kw = {} if contact == "jenkins" else {"contact": "friction2d", "kn": 2e8,
                                          "contact_angle": 0.3}
    disk = ch.BladedDisk(**kw)
    sysm = disk.system("cyclic")
    res = ch.HBMResidual(sysm, nh=3, nt=64)
    ep = EPMCResidual(res)
    p = sysm.p(E0=0.0)
    bb = backbone(ep, p, 1e-6, 1e-3)
    assert bb.success, bb.message
    k = int(np.argmax(bb.zeta))              # stick-slip: every branch of the law active
    a = bb.a[k]
    y = np.r_[bb.u[k], bb.omega[k], bb.xi[k]]
    y = y * (1 + 1e-3 * np.random.default_rng(1).standard_normal(y.size))
    E, J, dE = ep.evaluate(y, a, p)
    J = J.toarray() if hasattr(J, "toarray") else J
    Jfd = _fd_jacobian(ep, y, a, p)
    assert np.abs(J - Jfd).max() <= 1e-7 * np.abs(J).max()
    h = 1e-6
    dfd = (ep.evaluate(y, a * np.exp(h), p)[0] - ep.evaluate(y, a * np.exp(-h), p)[0]) / (2 * h)
    assert np.abs(dE - dfd).max() <= 1e-6 * np.abs(dE).max()
    Eg = np.asarray(ep.f_E(y[:ep.nx], y[ep.nx], y[ep.nx + 1], a, p)).ravel()
    assert np.abs(Eg - E).max() <= 1e-11 * np.abs(E).max()
    if contact == "friction2d":      # stick-slip drifts the static part (unscaled by a)
        assert np.abs(bb.X[k][ep.h0]).max() > 1e-8
        assert np.abs(bb.X[0][ep.h0]).max() < 1e-20      # at rest: the preload balanced


def test_proportional_damping_linear_limit_is_exact():
    sysm = two_dof()
    p = sysm.p()
    res = ch.HBMResidual(sysm, nh=3, nt=64)
    f_b, _ = ch.linear_modes(sysm, p, 1, bonded=True)
    for mode in (0, 1):
        bb = backbone(res, p, 1e-9, 1e-8, mode=mode)
        w = 2 * np.pi * f_b[mode]
        assert abs(bb.omega[0] / w - 1) <= 1e-10
        assert abs(bb.zeta[0] / ((2.0 / w + 1e-5 * w) / 2) - 1) <= 1e-10


def _damped_mode(disk, bonded, f_hz):
    """The state-space eigenvalue of the sector's ND1 linear mode nearest f_hz."""
    K, C, M = disk.sector_matrices(1, bonded=bonded)
    n = K.shape[0]
    A = np.block([[np.zeros((n, n)), np.eye(n)],
                  [-np.linalg.solve(M, K), -np.linalg.solve(M, C)]])
    lam = np.linalg.eigvals(A)
    lam = lam[lam.imag > 0]
    return lam[np.argmin(abs(abs(lam) / 2 / np.pi - f_hz))]


def test_disk_small_amplitude_is_the_stuck_mode(disk_backbone):
    disk, res, p, bb = disk_backbone
    lam = _damped_mode(disk, True, bb.f_bonded_hz)
    # the EPMC frequency of the linear damped mode is |lambda|; its zeta = xi / 2w equals the
    # state-space -Re(lambda)/|lambda| to O(zeta^2) (damping not proportional)
    assert abs(bb.omega[0] / abs(lam) - 1) <= 1e-10
    assert abs(bb.zeta[0] / (-lam.real / abs(lam)) - 1) <= 1e-5
    assert abs(bb.freq_hz[0] / bb.f_bonded_hz - 1) <= 1e-6


def test_disk_large_amplitude_tends_to_the_frictionless_mode(disk_backbone):
    disk, res, p, bb = disk_backbone
    free = ch.natural_frequencies_hz(res.system, p, 1, bonded=False)
    assert bb.f_free_hz == free[bb.meta["mode"]]
    lam = _damped_mode(disk, False, bb.f_free_hz)
    more = backbone(res, p, 1e-2, 10.0)
    gaps = np.abs(more.freq_hz - abs(lam) / 2 / np.pi)
    # the friction force is bounded by mu N0: its effect on the mode vanishes as a grows
    # (the stiffness share like a^-1.5, the damping share like 1/a)
    assert np.all(np.diff(gaps) < 0)
    assert gaps[-1] < 1e-3 * gaps[0]
    assert abs(more.zeta[-1] / (-lam.real / abs(lam)) - 1) < 2e-3
    assert bb.zeta.max() > 3 * bb.zeta[0]          # friction damping at intermediate a


def test_jenkins_oscillator_single_harmonic_closed_form():
    m, k, kt, mu, n0 = 1.0, 1e4, 3e4, 0.3, 10.0
    sysm = jenkins_oscillator(m, k, kt, mu, n0)
    res = ch.HBMResidual(sysm, nh=1, nt=2048)
    bb = backbone(res, sysm.p(), 1e-5, 1.0, norm=0)
    assert bb.success
    A, xs = bb.a, mu * n0 / kt
    beta = np.arccos(np.clip(1 - 2 * xs / A, -1, 1))
    keq = np.where(A <= xs, kt, kt / np.pi * (beta - np.sin(2 * beta) / 2))
    W = np.where(A <= xs, 0.0, 4 * mu * n0 * (A - xs))        # dissipation per cycle
    w = np.sqrt((k + keq) / m)
    xi = W / (np.pi * w * m * A ** 2)
    assert np.abs(bb.omega / w - 1).max() < 1e-6
    assert np.abs(bb.xi - xi).max() < 2e-6 * xi.max()
    assert (A <= xs).sum() >= 3 and (A > xs).sum() >= 30


def test_full_disk_residual_vanishes_on_the_cyclic_mode(disk_backbone):
    disk, res, p, bb = disk_backbone
    full = ch.HBMResidual(disk.system("full"), nh=5, nt=120)
    ef = EPMCResidual(full)
    for k in (0, len(bb) // 2, len(bb) - 1):
        Xf = disk.expand_cyclic(bb.X[k], 5)
        assert abs(ef.amplitude(Xf) / bb.a[k] / np.sqrt(disk.n_sectors) - 1) < 1e-9
        R = full.evaluate(Xf, bb.omega[k], p)[0] - bb.xi[k] * bb.omega[k] * (ef.Dm @ Xf)
        # the full residual is the expansion of the sector's (which is at Newton tolerance)
        ec = EPMCResidual(res)
        Rc = res.evaluate(bb.X[k], bb.omega[k], p)[0] - bb.xi[k] * bb.omega[k] * (ec.Dm @ bb.X[k])
        scale = np.linalg.norm(full.A0 @ Xf)
        assert np.linalg.norm(R - disk.expand_cyclic(Rc, 5)) <= 1e-13 * scale
        assert np.linalg.norm(R) <= 1e-9 * scale


def test_tip_norm_and_records(disk_backbone):
    disk, res, p, bb = disk_backbone
    tip = backbone(res, p, 1e-6, 1e-2, norm="tip")
    ep = EPMCResidual(res, norm="tip")
    assert all(abs(ep.amplitude(X) / a - 1) < 1e-9 for X, a in zip(tip.X, tip.a))
    # the same mode in another norm: frequency at equal tip amplitude
    at = bb.at(bb.a[len(bb) // 2])
    a_tip = ep.amplitude(at["X"])
    assert abs(tip.at(a_tip)["freq_hz"] / at["freq_hz"] - 1) < 1e-6
    assert tip.records["tip_amp_m"].shape == (len(tip),)
    st = tip.records["contact0_status"]          # stick / slip / open fractions
    assert st.shape == (len(tip), 3) and np.allclose(st.sum(axis=1), 1.0)
    assert st[0, 0] == 1.0 and st[-1, 1] > 0.8 and np.all(st[:, 2] == 0.0)
    # the tip's largest displacement over the period is its harmonic-1 amplitude up to the
    # small higher harmonics of the stick-slip motion
    assert np.allclose(tip.records["tip_amp_m"], tip.a, rtol=1e-3, atol=0)


def test_at_save_load_csv(disk_backbone, tmp_path):
    disk, res, p, bb = disk_backbone
    k = len(bb) // 2
    got = bb.at(bb.a[k])
    assert abs(got["omega"] - bb.omega[k]) < 1e-9 * bb.omega[k]
    assert np.allclose(got["X"], bb.X[k], rtol=0, atol=1e-12 * np.abs(bb.X[k]).max())
    with pytest.raises(ValueError, match="a = .* out of range"):
        bb.at(10 * bb.a[-1])
    bb.save(tmp_path / "b.npz")
    back = Backbone.load(tmp_path / "b.npz")
    assert np.array_equal(back.X, bb.X) and back.status == bb.status
    assert np.array_equal(back.records["tip_amp_m"], bb.records["tip_amp_m"])
    bb.to_csv(tmp_path / "b.csv")
    rows = (tmp_path / "b.csv").read_text().splitlines()
    assert rows[0].startswith("a,freq_hz,omega,xi,zeta") and len(rows) == len(bb) + 1
    d = bb.as_dict()
    assert d["status"] == "complete" and len(d["zeta"]) == len(bb)


def test_bad_input_and_failure_is_reported(disk_backbone):
    disk, res, p, bb = disk_backbone
    sysm = res.system
    with pytest.raises(ValueError, match="E0"):
        backbone(res, sysm.p(), 1e-6, 1e-3)
    with pytest.raises(ValueError, match="a0"):
        backbone(res, sysm.p(E0=0.0, A0=100.0), 1e-6, 1e-3)
    with pytest.raises(ValueError, match="amax"):
        backbone(res, p, 1e-3, 1e-6)
    with pytest.raises(ValueError, match="amin"):
        backbone(res, p, 0.0, 1e-6)
    with pytest.raises(ValueError, match="norm"):
        backbone(res, p, 1e-6, 1e-3, norm="blade")
    with pytest.raises(ValueError, match="mode"):
        backbone(res, p, 1e-6, 1e-3, mode=9)
    with pytest.raises(ValueError, match="harmonic 1"):
        EPMCResidual(ch.HBMResidual(jenkins_oscillator(), harmonics=(0, 2, 3), nt=64))
    with pytest.raises(ValueError, match="HBMResidual"):
        EPMCResidual(ch.condense(ch.HBMResidual(disk.system("full"), nh=1, nt=16), True))
    # a continuation that cannot go on returns its points, never as complete
    short = backbone(res, p, 1e-6, 1e-2, options=BackboneOptions(max_newton=2, ds_min=0.5))
    assert short.status == "failed" and not short.success
    assert 1 <= len(short) < len(bb) and "a =" in short.message


def test_truncation_estimate_flags_nh7_at_the_damping_peak():
    """Nh = 7 underestimates the friction damping of the Table 1 disk's ND1 mode by ~3 % at
    its peak (the stuck root-disk modes near harmonic 28, as for the forced peak): the
    estimate against the physics' reference set says so; the converged set (slow test)
    agrees with its own reference to 0.5 %."""
    disk = ch.BladedDisk()
    sysm = disk.system("cyclic")
    res = ch.HBMResidual(sysm, nh=7, nt=270)
    bb = backbone(res, sysm.p(E0=0.0, N0=600.0), 1e-6, 1e-2)
    k = int(np.argmax(bb.zeta))
    tr = ch.backbone_truncation(bb, res, amplitudes=[bb.a[k]], nt_multiple=30)
    assert tr.reference[-1] >= 28 and not tr.capped
    assert -0.04 < tr.zeta_rel_err[0] < -0.02
    assert abs(tr.freq_rel_err[0]) < 1e-3
    assert tr.harmonic[0] > 7


@pytest.mark.slow
def test_truncation_estimate_accepts_nh31():
    disk = ch.BladedDisk()
    sysm = disk.system("cyclic")
    res = ch.HBMResidual(sysm, nh=31, nt=540)
    for n0 in (600.0, 3000.0):
        bb = backbone(res, sysm.p(E0=0.0, N0=n0), 1e-6, 1e-2)
        k = int(np.argmax(bb.zeta))
        tr = ch.backbone_truncation(bb, res, amplitudes=[bb.a[k], bb.a[-1]], nt_multiple=30)
        assert np.all(np.abs(tr.zeta_rel_err) < 5e-3)
        assert np.all(np.abs(tr.freq_rel_err) < 1e-5)


def _condensed_point_solves_full(ce, ep, bb, k):
    """The condensed backbone's recovered X at point k solves the full EPMC equations."""
    a = bb.a[k]
    y = np.r_[ep.u(bb.X[k], a), bb.omega[k], bb.xi[k]]
    E = ep.evaluate(y, a, bb.p)[0]
    return np.linalg.norm(E[:ep.nx]) / ep.force_scale(y, a, bb.p), abs(E[ep.nx]), \
        abs(E[ep.nx + 1]) / ep.shape_scale


def test_condensed_epmc_equals_the_full_one():
    from casadi_hbm.nma import CondensedEPMC
    disk = ch.BladedDisk()
    sysm = disk.system("cyclic")
    res = ch.HBMResidual(sysm, nh=5, nt=120)
    p = sysm.p(E0=0.0)
    ep = EPMCResidual(res)
    ce = CondensedEPMC(ep)
    bc = backbone(ce, p, 1e-6, 1e-2)
    bf = backbone(ep, p, 1e-6, 1e-2)
    assert bc.success and len(bc) == len(bf)
    assert np.allclose(bc.a, bf.a, rtol=1e-12, atol=0)       # the same steps were taken
    assert np.abs(bc.omega / bf.omega - 1).max() < 1e-10
    assert np.abs(bc.zeta / bf.zeta - 1).max() < 1e-6
    assert np.abs(bc.X - bf.X).max() < 1e-7 * np.abs(bf.X).max()
    for k in (0, int(np.argmax(bc.zeta)), len(bc) - 1):
        e1, e2, e3 = _condensed_point_solves_full(ce, ep, bc, k)
        assert e1 < 1e-9 and e2 < 1e-8 and e3 < 1e-8
    # its Jacobian against central differences, mid stick-slip
    k = int(np.argmax(bc.zeta))
    a = bc.a[k]
    Z = (ce.B @ bc.X[k].reshape(4, -1)).ravel()
    y = np.r_[Z / ce.scale(a), bc.omega[k], bc.xi[k]]
    y = y * (1 + 1e-3 * np.random.default_rng(2).standard_normal(y.size))
    E, J, dE = ce.evaluate(y, a, p)
    assert np.abs(J - _fd_jacobian(ce, y, a, p)).max() <= 1e-6 * np.abs(J).max()
    h = 1e-6
    dfd = (ce.evaluate(y, a * np.exp(h), p)[0] - ce.evaluate(y, a * np.exp(-h), p)[0]) / (2 * h)
    assert np.abs(dE - dfd).max() <= 1e-7 * np.abs(dE).max()


def test_condensed_epmc_on_the_mistuned_full_disk():
    disk = ch.BladedDisk.mistuned(0.02, seed=1)
    sysm = disk.system("full")
    res = ch.HBMResidual(sysm, nh=1, nt=30)
    p = sysm.p(E0=0.0)
    bc = backbone(res, p, 1e-5, 1e-2, near_hz=551.0, condense=True)
    bf = backbone(res, p, 1e-5, 1e-2, near_hz=551.0)
    assert bc.success and bf.success
    assert bc.f_bonded_hz == bf.f_bonded_hz
    ac = bc.a[(bc.a >= bf.a[0]) & (bc.a <= bf.a[-1])]
    assert np.abs(bf.at(ac[:1])["omega"] / bc.omega[:1] - 1).max() < 1e-10
    ep = EPMCResidual(res, ref_dof=bc.meta["ref_dof"])
    for k in (0, int(np.argmax(bc.zeta)), len(bc) - 1):
        e1, e2, e3 = _condensed_point_solves_full(None, ep, bc, k)
        assert e1 < 1e-9 and e2 < 1e-8 and e3 < 1e-8


def test_a_double_mode_is_refused_with_the_way_out():
    disk = ch.BladedDisk()
    res = ch.HBMResidual(disk.system("full"), nh=1, nt=30)
    with pytest.raises(ValueError, match="multiple mode.*cyclic sector"):
        backbone(res, res.system.p(E0=0.0), 1e-6, 1e-3, near_hz=551.0)


def test_condensation_refuses_dependent_coordinates():
    from casadi_hbm.nma import CondensedEPMC
    disk = ch.BladedDisk(contact="friction2d", kn=2e8, contact_angle=0.3)
    res = ch.HBMResidual(disk.system("cyclic"), nh=1, nt=16)
    with pytest.raises(ValueError, match="linearly dependent"):
        CondensedEPMC(EPMCResidual(res))


def test_at_between_points_against_re_solved_points(disk_backbone):
    """at() interpolates on the exact tangents: to rounding while stuck, to the curve's
    smoothness in slip; the one interval with the stick-slip onset (a kink of xi) is the
    exception the docstring names."""
    from casadi_hbm.nma import _newton
    disk, res, p, bb = disk_backbone
    ep = EPMCResidual(res, ref_dof=bb.meta["ref_dof"])
    slip = bb.records["contact0_status"][:, 1] > 0
    errs = {"stuck": [], "slip": []}
    for i in range(len(bb) - 1):
        if slip[i] != slip[i + 1]:
            continue                                   # the kink's interval
        am = np.sqrt(bb.a[i] * bb.a[i + 1])
        pt = bb.at(am)
        y, _, _ = _newton(ep, np.r_[ep.u(pt["X"], am), pt["omega"], pt["xi"]], am, p,
                          BackboneOptions(), {"evaluations": 0})
        errs["slip" if slip[i] else "stuck"].append(
            (abs(pt["xi"] / y[-1] - 1), abs(pt["omega"] / y[-2] - 1)))
    st, sl = np.array(errs["stuck"]), np.array(errs["slip"])
    assert len(st) >= 5 and len(sl) >= 10
    assert st.max() < 1e-10
    assert sl[:, 0].max() < 1e-2 and np.median(sl[:, 0]) < 1e-3 and sl[:, 1].max() < 1e-5


def test_condensed_goes_on_with_the_full_equations_near_the_frictionless_limit():
    disk = ch.BladedDisk()
    sysm = disk.system("cyclic")
    res = ch.HBMResidual(sysm, nh=3, nt=60)
    p = sysm.p(E0=0.0)
    bb = backbone(res, p, 1e-6, 1e3, condense=True)
    # A_1(w, xi) of the condensation tends to a singular matrix as the mode tends to the
    # frictionless one: the backbone switches, completes, and says where
    assert bb.success and bb.meta["condensed"]
    assert 1e-2 < bb.counters["switched_to_full_at_a"] < 1e3
    full = backbone(res, p, 1e-6, 1e3)
    assert abs(bb.freq_hz[-1] / full.freq_hz[-1] - 1) < 1e-9


def test_interrupt_and_max_points_keep_the_points(disk_backbone):
    from casadi_hbm.nma import BackboneInterrupted

    class Stop(EPMCResidual):
        calls = 0

        def evaluate(self, y, a, p):
            Stop.calls += 1
            if Stop.calls > 40:
                raise KeyboardInterrupt
            return super().evaluate(y, a, p)

    disk, res, p, bb = disk_backbone
    with pytest.raises(BackboneInterrupted) as info:
        backbone(Stop(res), p, 1e-6, 1e-2)
    got = info.value.backbone
    assert got.status == "interrupted" and not got.success and 1 <= len(got) < len(bb)
    assert np.allclose(got.omega, bb.omega[:len(got)], rtol=1e-12)
    short = backbone(res, p, 1e-6, 1e-2, options=BackboneOptions(max_points=5))
    assert short.status == "failed" and len(short) == 5 and "max_points" in short.message


def test_status_columns_in_json_and_csv(disk_backbone, tmp_path):
    import json
    disk, res, p, bb = disk_backbone
    d = json.loads(json.dumps(bb.as_dict(), allow_nan=False))
    st = np.array(d["records"]["contact0_status_slip"])
    assert st.shape == (len(bb),) and st[0] == 0.0 and st[-1] > 0.5
    bb.to_csv(tmp_path / "b.csv")
    head = (tmp_path / "b.csv").read_text().splitlines()[0].split(",")
    assert {"contact0_status_stick", "contact0_status_slip", "contact0_status_open"} <= set(head)


def test_sparse_jacobian_of_the_full_disk_against_finite_differences():
    """Above solve.DENSE_UNKNOWNS the Jacobian is assembled sparse (one pattern, data filled
    per call): its columns against central differences, on a stick-slip point."""
    import scipy.sparse as sp
    disk = ch.BladedDisk.mistuned(0.02, seed=1)
    sysm = disk.system("full")
    res = ch.HBMResidual(sysm, nh=2, nt=30)
    p = sysm.p(E0=0.0)
    ep = EPMCResidual(res)
    bb = backbone(ep, p, 1e-5, 1e-3, near_hz=551.0)
    k = int(np.argmax(bb.zeta))
    a = bb.a[k]
    y = np.r_[bb.u[k], bb.omega[k], bb.xi[k]]
    E, J, dE = ep.evaluate(y, a, p)
    assert sp.issparse(J) and J.shape == (ep.ny, ep.ny)
    J = J.toarray()
    floor = 1e-3 * np.abs(y[:ep.nx]).max()
    rng = np.random.default_rng(3)
    cols = np.r_[rng.choice(ep.nx, 25, replace=False), ep.nx, ep.nx + 1]
    for j in cols:
        e = np.zeros(y.size)
        e[j] = 1e-6 * max(abs(y[j]), floor if j < ep.nx else 1.0)
        fd = (ep.evaluate(y + e, a, p)[0] - ep.evaluate(y - e, a, p)[0]) / (2 * e[j])
        assert np.abs(J[:, j] - fd).max() <= 1e-6 * np.abs(J).max(), j


@pytest.mark.skipif(ch.codegen.find_compiler() is None, reason="no C compiler")
def test_backbone_on_the_generated_c_equals_the_vm(tmp_path):
    """The EPMC evaluates the residual's own contact engine: with the march compiled to C it
    traces the same backbone as on CasADi's virtual machine (the same steps and numbers)."""
    sysm = ch.BladedDisk().system("cyclic")
    vm = ch.HBMResidual(sysm, nh=5, nt=120)
    cc = ch.HBMResidual(sysm, nh=5, nt=120).compile(directory=str(tmp_path))
    assert cc.compiled
    p = sysm.p(E0=0.0)
    a, b = backbone(vm, p, 1e-6, 1e-2), backbone(cc, p, 1e-6, 1e-2)
    assert b.meta["compiled"] and not a.meta["compiled"]
    assert len(a) == len(b) and np.allclose(a.a, b.a, rtol=1e-12, atol=0)
    assert np.abs(a.omega / b.omega - 1).max() < 1e-12
    assert np.abs(a.zeta / b.zeta - 1).max() < 1e-9
