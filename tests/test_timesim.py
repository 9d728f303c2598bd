"""Time-domain verification (timesim.py): the integrator against exact solutions, the Jenkins
energy law, and HBM solutions of the 1-DOF Jenkins oscillator."""
import json
import os
import subprocess
import sys
from pathlib import Path

import casadi as ca
import numpy as np
import pytest
from scipy.optimize import lsq_linear

import casadi_hbm as ch
from casadi_hbm import timesim
from casadi_hbm.records import max_amplitude
from casadi_hbm.solve import solve_at
from casadi_hbm.timesim import (TimeOptions, TimeState, _StepQP, compare, hbm_state, integrate,
                                jenkins_march, peak_measure)

from conftest import complex_solution, jenkins_oscillator


def damped_chain():
    K = np.array([[2e4, -1e4], [-1e4, 1.5e4]])
    return ch.MechanicalSystem(
        M=np.diag([1.0, 0.5]), C=0.002 * K + 2 * np.eye(2), K=K,
        forcing=[ch.Forcing(1, np.array([1.0, 0]), np.array([0, 0.5]), scale="E"),
                 ch.Forcing(3, np.array([0, 2.0]), scale=0.3),
                 ch.Forcing(0, np.array([0.1, 0.0]))],
        params={"E": 2.0})


def test_linear_steady_state_converges_second_order():
    s = damped_chain()
    p, w = s.p(), 2 * np.pi * 15.0
    Xex = complex_solution(s, 3, w, p).reshape(2, 7)
    errs = []
    for ns in (32, 64, 128, 256):
        tr = integrate(s, p, w, seed=Xex.ravel(),
                       options=TimeOptions(steps_per_period=ns, tol=1e-12, max_periods=300),
                       amp_dofs=[0, 1])
        assert tr.converged
        errs.append(np.abs(tr.coefficients(3) - Xex).max() / np.abs(Xex).max())
    ratios = np.array(errs[:-1]) / np.array(errs[1:])
    assert np.all((ratios > 3.6) & (ratios < 4.4)), ratios          # O(h^2)
    assert errs[-1] < 5e-4
    # the amplitude measure of the exact waveform
    th = 2 * np.pi * np.arange(4096) / 4096
    exact_amp = np.abs(ch.harmonics.basis(3, th) @ Xex.T).max()
    assert tr.amplitude == pytest.approx(exact_amp, rel=2e-3)


def test_from_rest_reaches_the_same_steady_state():
    s = damped_chain()
    p, w = s.p(), 2 * np.pi * 15.0
    opt = TimeOptions(steps_per_period=128, tol=1e-10, max_periods=400)
    a = integrate(s, p, w, options=opt)
    b = integrate(s, p, w, seed=complex_solution(s, 3, w, p), options=opt)
    assert a.converged and b.converged and a.periods > b.periods
    assert a.amplitude == pytest.approx(b.amplitude, rel=1e-8)


def test_max_periods_status_is_reported():
    s = jenkins_oscillator()
    tr = integrate(s, s.p(), 2 * np.pi * 15.9,
                   options=TimeOptions(steps_per_period=64, max_periods=5, min_periods=1))
    assert tr.status == "max_periods" and not tr.converged and tr.periods == 5
    assert "max_periods" in tr.message and tr.amp_history.size == 5


def test_rejects_reduced_models_and_bad_options(disk):
    with pytest.raises(ValueError, match="harmonic_terms"):
        integrate(disk.system("cyclic"), disk.system("cyclic").p(), 3000.0)
    with pytest.raises(ValueError, match="steps_per_period"):
        TimeOptions(steps_per_period=4)
    with pytest.raises(ValueError, match="max_periods"):
        TimeOptions(min_periods=10, max_periods=5)
    s = jenkins_oscillator()
    with pytest.raises(ValueError, match="DOF group"):
        integrate(s, s.p(), 100.0, amp_dofs="tip")


# -- Jenkins law ---------------------------------------------------------------------------------
KX, MU, N0 = 5e4, 0.3, 10.0


def shaker(amp, w, a0=0.0, k=1e12, c=1e8):
    """A very stiff 1-DOF support carrying a Jenkins contact to ground, forced so that it moves
    as amp*cos(wt) up to the contact force / k (~1e-11 m): imposed harmonic motion through the
    integrator.  (Seed it with that motion: the trapezoidal rule does not damp its unresolved
    stiff transient.)"""
    return ch.MechanicalSystem(
        M=[[1.0]], C=[[c]], K=[[k]],
        contacts=[ch.Contact(b=np.array([1.0]), kx=KX, mu=MU, n0=N0, a0=a0)],
        forcing=[ch.Forcing(1, np.array([(k - w ** 2) * amp]), np.array([-c * w * amp]))])


@pytest.mark.parametrize("ratio", [1.5, 5.0])
def test_imposed_motion_loop_dissipates_4muN(ratio):
    w = 2 * np.pi
    amp = ratio * MU * N0 / KX
    s = shaker(amp, w)
    errs = []
    for ns in (64, 256, 1024):
        tr = integrate(s, s.p(), w, seed=np.array([0.0, amp, 0.0]),
                       options=TimeOptions(steps_per_period=ns))
        assert tr.converged
        r, f = tr.loop(0).T
        assert np.abs(r - amp * np.cos(tr.theta)).max() < 1e-5 * amp        # motion imposed
        assert np.abs(f).max() == pytest.approx(MU * N0, rel=1e-12)
        exact = 4 * MU * N0 * (amp - MU * N0 / KX)
        errs.append(abs(tr.dissipated(0) - exact) / exact)
    assert errs[0] > errs[1] > errs[2] and errs[2] < 1e-4, errs


def test_imposed_motion_with_separation():
    w, amp = 2 * np.pi, 3e-4
    s = shaker(amp, w, a0=2 * N0)               # N(t) = N0 (1 + 2 cos wt) < 0 near wt = pi
    tr = integrate(s, s.p(), w, seed=np.array([0.0, amp, 0.0]),
                   options=TimeOptions(steps_per_period=720))
    assert tr.converged
    r, f = tr.loop(0).T
    N = N0 * (1 + 2 * np.cos(tr.theta))
    assert np.all(np.abs(f) <= np.maximum(MU * N, 0) * (1 + 1e-12))
    assert np.all(f[N <= 0] == 0.0) and np.any(N <= 0)
    # the same discrete law as the prescribed-motion march of the module
    ref = jenkins_march(r, KX, MU, N)
    assert np.abs(f - ref).max() < 1e-6 * MU * N0


def test_exact_step_qp_against_bvls():
    rng = np.random.default_rng(7)
    for trial in range(40):
        n = int(rng.integers(2, 9))
        A = rng.standard_normal((n, n))
        inv_kx = rng.uniform(0.5, 2.0, n)
        H = np.diag(inv_kx) + 0.3 * A @ A.T                 # contact + structural compliance
        c = rng.standard_normal(n)
        a = rng.uniform(0.0, 1.0, n)
        a[rng.random(n) < 0.15] = 0.0                       # some contacts separated
        qp = _StepQP(H, inv_kx)
        state = rng.integers(-1, 2, n).astype(np.int8)      # arbitrary starting pattern
        f = qp.solve(c, a, state)
        var = a > 0
        ref = np.zeros(n)
        if var.any():
            Lv = np.linalg.cholesky(H[np.ix_(var, var)])
            ref[var] = lsq_linear(Lv.T, np.linalg.solve(Lv, c[var]), bounds=(-a[var], a[var]),
                                  method="bvls", tol=1e-15).x
        assert np.abs(f - ref).max() < 1e-9, trial
        assert np.all(np.abs(f) <= a + 1e-15)
        g = H @ f - c                                       # KKT of the step
        free = np.abs(f) < a - 1e-12
        assert np.abs(g[free]).max(initial=0) < 1e-9
        assert np.all(g[(f >= a) & (a > 0)] <= 1e-9) and np.all(g[(f <= -a) & (a > 0)] >= -1e-9)
        fb = qp._fallback(c, a, state.copy())               # the BVLS safety net agrees
        assert np.abs(fb - ref).max() < 1e-9


# -- HBM of the 1-DOF Jenkins oscillator against the time integration ---------------------------
@pytest.fixture(scope="module")
def osc():
    s = jenkins_oscillator()
    return s, ch.HBMResidual(s, nh=21, nt=1024)


@pytest.mark.parametrize("f_hz", [15.0, 15.9, 16.5])
def test_jenkins_oscillator_hbm_equals_time_integration(osc, f_hz):
    s, res = osc
    rows = compare(s, res, s.p(), [f_hz], group=[0],
                   options=TimeOptions(steps_per_period=4096, tol=1e-10))
    row = rows[0]
    assert row["hbm_converged"] and row["time_status"] == "steady"
    assert abs(row["rel_err"]) < 1e-4, row["rel_err"]
    # the time integration is converged in the step: half the steps moves it by < 1e-4
    coarse = integrate(s, s.p(), 2 * np.pi * f_hz, seed=row["time_result"].final_state,
                       options=TimeOptions(steps_per_period=2048, tol=1e-10), amp_dofs=[0])
    assert abs(coarse.amplitude / row["time_amp_m"] - 1) < 1e-4


def test_oscillator_energy_balance_and_loop(osc):
    s, res = osc
    w = 2 * np.pi * 15.9
    sol = solve_at(res, w, s.p())
    tr = integrate(s, s.p(), w, seed=sol.x, options=TimeOptions(steps_per_period=2048, tol=1e-10))
    x, v = tr.x[:, 0], tr.v[:, 0]
    dt = 2 * np.pi / w / tr.steps_per_period
    W_in = np.sum(tr.fe[:, 0] * v) * dt
    W_visc = np.sum(0.5 * v ** 2) * dt                           # c = 0.5
    W_fric = tr.dissipated(0)
    assert W_fric == pytest.approx(W_in - W_visc, rel=1e-3)
    r = tr.r[:, 0]
    a_r = 0.5 * (r.max() - r.min())
    assert W_fric == pytest.approx(4 * MU * N0 * (a_r - MU * N0 / KX), rel=1e-3)
    assert tr.amplitude == pytest.approx(peak_measure(x), rel=1e-15)


def test_hbm_seed_state_and_restart():
    s = jenkins_oscillator()
    X = np.array([0.0, 2e-3, -1e-3])
    st = hbm_state(s, X, 100.0, s.p())
    assert st.x[0] == pytest.approx(2e-3) and st.v[0] == pytest.approx(100.0 * -1e-3)
    assert abs(st.f[0]) <= MU * N0
    tr = integrate(s, s.p(), 100.0, seed=TimeState(st.x, st.v, st.f),
                   options=TimeOptions(steps_per_period=128, max_periods=3))
    assert tr.final_state.x.shape == (1,) and tr.x.shape == (128, 1) and tr.f.shape == (128, 1)
    with pytest.raises(ValueError, match="2Nh\\+1"):
        hbm_state(s, np.zeros(4), 100.0, s.p())


def test_coupled_contacts_against_hbm():
    """Two Jenkins contacts coupled through the structure (generic path, exact step QP)."""
    K = np.array([[3e4, -1e4, 0], [-1e4, 2e4, -1e4], [0, -1e4, 1e4]])
    b1, b2 = np.array([1.0, 0, 0]), np.array([0, 1.0, -1.0])
    s = ch.MechanicalSystem(
        M=np.diag([1.0, 0.8, 0.5]), C=0.01 * K, K=K,
        contacts=[ch.Contact(b=b1, kx=4e4, mu=0.3, n0=10.0),
                  ch.Contact(b=b2, kx=2e4, mu=0.2, n0="N", a0=4.0, phase=0.5)],
        forcing=[ch.Forcing(1, np.array([0, 0, 1.0]), scale="E")], params={"E": 6.0, "N": 8.0})
    p, w = s.p(), 2 * np.pi * 14.0
    res = ch.HBMResidual(s, nh=15, nt=1024)
    rows = compare(s, res, p, [14.0], group=[0, 1, 2],
                   options=TimeOptions(steps_per_period=1024, tol=1e-9))
    row = rows[0]
    assert row["time_status"] == "steady" and row["hbm_converged"]
    assert abs(row["rel_err"]) < 5e-4, row["rel_err"]
    tr = row["time_result"]
    assert tr.stats["qp_pattern_updates"] > 0 and tr.stats["qp_fallbacks"] == 0
    assert np.abs(tr.f[:, 0]).max() == pytest.approx(3.0, rel=1e-12)      # both contacts slip
    N2 = 8.0 + 4.0 * np.cos(tr.theta + 0.5)
    assert np.all(np.abs(tr.f[:, 1]) <= 0.2 * N2 * (1 + 1e-12))
    assert w > 0


def test_duffing_against_hbm():
    """Cubic springs (Newton per step) with a contact against HBM (3rd harmonic ~3 %)."""
    s = ch.MechanicalSystem(
        M=[[1.0]], C=[[6.0]], K=[[1e4]],
        cubic_springs=[ch.CubicSpring(b=np.array([1.0]), k3="k3")],
        contacts=[ch.Contact(b=np.array([1.0]), kx=5e4, mu=0.3, n0=5.0)],
        forcing=[ch.Forcing(1, np.array([1.0]), scale=8.0)], params={"k3": 4e9})
    res = ch.HBMResidual(s, nh=15, nt=512)
    amps = []
    for ns in (128, 256):
        row = compare(s, res, s.p(), [17.0], group=[0],
                      options=TimeOptions(steps_per_period=ns, tol=1e-10))[0]
        assert row["time_status"] == "steady"
        assert row["time_result"].stats["newton_iterations"] > 0
        amps.append(row["time_amp_m"])
    assert abs(row["rel_err"]) < 1e-4, row["rel_err"]
    assert abs(amps[1] / amps[0] - 1) < 3e-4


def test_verify_time_benchmark_quick(tmp_path):
    root = Path(__file__).resolve().parents[1]
    env = os.environ | {"PYTHONPATH": os.pathsep.join(
        p for p in (str(root), os.environ.get("PYTHONPATH")) if p)}
    proc = subprocess.run([sys.executable, "-W", "error", str(root / "benchmarks" /
                                                                "verify_time.py"),
                           "--quick", "--out", str(tmp_path)], env=env, text=True,
                          capture_output=True, timeout=300)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    for f in ("agreement.csv", "agreement_wide.csv", "time_convergence.csv", "harmonic_map.csv"):
        assert (tmp_path / f).stat().st_size > 0
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["quick"] and [c["nh"] for c in summary["configs"]] == [7, 15]


# -- every contact law: Newton on the law's own step ----------------------------------------------
@ch.register_law
class JenkinsCopy(ch.Jenkins):
    """The Jenkins law under another name: the time integration takes its Newton path."""

    name = "test_time_jenkins_copy"


@ch.register_law
class TimeGapSpring(ch.ContactLaw):
    """A unilateral spring (docs/contact-laws.md): f = kn (r - gap) once r exceeds the gap."""

    name = "test_time_gap_spring"
    params = ("kn", "gap")
    ranges = {"kn": (0.0, None, False), "gap": (0.0, None, False)}

    def step(self, f, r, dr, w, q):
        return ca.fmax(q["kn"] * (r - q["gap"]), 0)


@ch.register_law
class TwoSliders(ch.ContactLaw):
    """Two Jenkins sliders in parallel on one coordinate as one law with an internal state:
    z = (f1 + f2, f1), the second slider's force is z[0] - z[1]."""

    name = "test_time_two_sliders"
    params = ("k1", "a1", "k2", "a2")
    nstate = 2

    def step(self, f, r, dr, w, q):
        f1 = ch.laws.jenkins_step(f[1], dr, q["a1"], q["k1"])
        f2 = ch.laws.jenkins_step(f[0] - f[1], dr, q["a2"], q["k2"])
        return [f1 + f2, f1]


@ch.register_law
class CubicLaw(ch.ContactLaw):
    """k3 r^3 as a contact law (smooth, no memory)."""

    name = "test_time_cubic"
    params = ("k3",)

    def step(self, f, r, dr, w, q):
        return q["k3"] * r ** 3


@ch.register_law
class Relay(ch.ContactLaw):
    """f = a sign(r): discontinuous, r = r_lin - G f(r) has no solution for small r_lin."""

    name = "test_time_relay"
    params = ("a",)

    def step(self, f, r, dr, w, q):
        return q["a"] * ca.sign(r)


def coupled_system(law="jenkins"):
    """Three DOFs, two Jenkins contacts coupled through the structure (one with a varying
    normal load that separates part of the period)."""
    K = np.array([[3e4, -1e4, 0], [-1e4, 2e4, -1e4], [0, -1e4, 1e4]])
    b1, b2 = np.array([1.0, 0, 0]), np.array([0, 1.0, -1.0])
    return ch.MechanicalSystem(
        M=np.diag([1.0, 0.8, 0.5]), C=0.01 * K, K=K,
        contacts=[ch.Contact(b=b1, kx=4e4, mu=0.3, n0=10.0, law=law),
                  ch.Contact(b=b2, kx=2e4, mu=0.2, n0="N", a0=12.0, phase=0.5, law=law)],
        forcing=[ch.Forcing(1, np.array([0, 0, 1.0]), scale="E")], params={"E": 6.0, "N": 8.0})


@pytest.mark.parametrize("fused", [True, False])
def test_newton_path_equals_the_jenkins_qp_to_roundoff(fused, monkeypatch):
    """The Jenkins law solved by Newton on its CasADi step (as a copy under another name, and
    by contact_solver="newton") gives the exact QP's answer to roundoff: the difference is
    within 100x what one ulp of the seed changes on the QP path itself.  Both the fused
    first attempt and (FUSED_MAX = 0) the safeguarded numpy iteration alone."""
    if not fused:
        monkeypatch.setattr(timesim, "FUSED_MAX", 0)
    s, copy = coupled_system(), coupled_system(JenkinsCopy.name)
    p, w = s.p(), 2 * np.pi * 14.0
    X = solve_at(ch.HBMResidual(s, nh=7, nt=256), w, p).x
    st = hbm_state(s, X, w, p, ns=512)
    opt = TimeOptions(steps_per_period=512, min_periods=1, max_periods=8)
    qp = integrate(s, p, w, seed=st, options=opt)
    nw = integrate(copy, p, w, seed=st, options=opt)
    forced = integrate(s, p, w, seed=st, options=TimeOptions(
        steps_per_period=512, min_periods=1, max_periods=8, contact_solver="newton"))
    ulp = integrate(s, p, w, seed=TimeState(st.x * (1 + 2.0 ** -52), st.v, st.f), options=opt)
    assert qp.stats["solver"] == "qp" and nw.stats["solver"] == "newton"
    assert nw.stats["fused_steps" if fused else "safeguarded_steps"] == 8 * 512
    assert nw.stats["newton_restarts"] == 0
    assert np.array_equal(forced.x, nw.x) and np.array_equal(forced.f, nw.f)
    assert np.abs(qp.f[:, 1]).max() > 0 and np.any(qp.f[:, 1] == 0)    # slip and separation
    dx_ulp = np.abs(ulp.x - qp.x).max()
    df_ulp = np.abs(ulp.f - qp.f).max()
    assert 0 < dx_ulp < 1e-12 * np.abs(qp.x).max()
    assert np.abs(nw.x - qp.x).max() <= 100 * dx_ulp
    assert np.abs(nw.f - qp.f).max() <= 100 * df_ulp
    assert nw.z.shape == (512, 2) and np.array_equal(nw.z, nw.f)
    # the Jenkins law's status on both paths; open exactly where the slip limit is 0
    assert np.array_equal(nw.contact_status, qp.contact_status)
    N2 = 8.0 + 12.0 * np.cos(qp.theta + 0.5)
    assert np.array_equal(qp.contact_status[:, 1] == 2, N2 <= 0)
    slip = qp.contact_status[:, 0] == 1
    assert slip.any() and np.all(np.abs(qp.f[slip, 0]) == pytest.approx(3.0, rel=1e-12))
    assert nw.final_state.f.shape == (2,)


def gap_oscillator(c=4.0):
    """The page's oscillator against a stop (1 kg, 1e4 N/m, stop 0.1 mm away, kn = 3e4 N/m),
    damped to 2 %."""
    return ch.MechanicalSystem(
        M=[[1.0]], C=[[c]], K=[[1e4]],
        contacts=[ch.Contact(b=np.array([1.0]), law=TimeGapSpring.name,
                             law_params={"kn": 3e4, "gap": "gap"})],
        forcing=[ch.Forcing(harmonic=1, cos_amp=np.array([1.0]), scale="F")],
        params={"gap": 1e-4, "F": 2.0})


@pytest.mark.parametrize("f_hz", [14.0, 18.0])
def test_unilateral_spring_oscillator_hbm_equals_time_integration(f_hz):
    """The piecewise-linear oscillator (issue 15): HBM at a converged harmonic count against
    the time integration (Newton path) within 0.5 %; the law holds at every sample."""
    s = gap_oscillator()
    p = s.p()
    res = ch.HBMResidual(s, nh=21, nt=256)
    w = 2 * np.pi * f_hz
    fine = ch.HBMResidual(s, nh=31, nt=256)
    amp = [max_amplitude(r, [0])(solve_at(r, w, p).x, w, p) for r in (res, fine)]
    assert abs(amp[0] / amp[1] - 1) < 2e-4                         # converged in Nh
    row = compare(s, res, p, [f_hz], group=[0],
                  options=TimeOptions(steps_per_period=512, tol=1e-9))[0]
    tr = row["time_result"]
    assert row["hbm_converged"] and row["time_status"] == "steady"
    assert tr.stats["solver"] == "newton" and tr.stats["newton_restarts"] == 0
    assert abs(row["rel_err"]) < 5e-3, row["rel_err"]
    r, f = tr.loop(0).T
    assert np.any(f == 0) and np.any(f > 0)                         # opens and closes
    np.testing.assert_allclose(f, np.maximum(3e4 * (r - 1e-4), 0), rtol=0,
                               atol=1e-9 * f.max())
    assert tr.final_state.f[0] == tr.f[0, 0]


def test_two_sliders_with_internal_state_equal_two_jenkins_contacts():
    """A law with an internal state (two parallel sliders, nstate = 2 on one coordinate)
    equals the same sliders as two Jenkins contacts on the same b (the QP path) to roundoff."""
    K = np.array([[2e4, -1e4], [-1e4, 1e4]])
    b = np.array([1.0, 0.0])
    base = dict(M=np.diag([1.0, 0.5]), C=0.02 * K, K=K,
                forcing=[ch.Forcing(1, np.array([0, 1.0]), scale=4.0)])
    two = ch.MechanicalSystem(**base, contacts=[
        ch.Contact(b=b, kx=3e4, mu=1.0, n0=1.0), ch.Contact(b=b, kx=1e4, mu=1.0, n0=3.0)])
    one = ch.MechanicalSystem(**base, contacts=[ch.Contact(
        b=b, law=TwoSliders.name, law_params={"k1": 3e4, "a1": 1.0, "k2": 1e4, "a2": 3.0})])
    w = 2 * np.pi * 16.0
    opt = TimeOptions(steps_per_period=256, min_periods=30, max_periods=30)
    a = integrate(two, two.p(), w, options=opt)
    c = integrate(one, one.p(), w, options=opt)
    scale = np.abs(a.x).max()
    assert np.abs(c.x - a.x).max() < 1e-11 * scale
    np.testing.assert_allclose(c.f[:, 0], a.f.sum(axis=1), rtol=0, atol=1e-9 * np.abs(a.f).max())
    np.testing.assert_allclose(c.z[:, 1], a.f[:, 0], rtol=0, atol=1e-9 * np.abs(a.f).max())
    assert np.abs(a.f[:, 0]).max() == pytest.approx(1.0, rel=1e-12)  # the weak slider slips
    assert a.periods == c.periods == 30
    assert c.final_state.f.shape == (2,) and c.r.shape == (256, 1)
    assert c.dissipated(0) == pytest.approx(a.dissipated(0) + a.dissipated(1), rel=1e-9)


def test_smooth_law_and_cubic_springs_on_the_newton_path():
    """A cubic written as a contact law equals the same cubic spring on the QP path's Newton
    (to its 1e-13 tolerance); contact_solver="newton" on the Duffing system with a Jenkins
    contact equals its QP path."""
    base = dict(M=[[1.0]], C=[[6.0]], K=[[1e4]],
                forcing=[ch.Forcing(1, np.array([1.0]), scale=8.0)])
    spring = ch.MechanicalSystem(**base, cubic_springs=[ch.CubicSpring(b=np.ones(1), k3=4e9)])
    law = ch.MechanicalSystem(**base, contacts=[ch.Contact(b=np.ones(1), law=CubicLaw.name,
                                                           law_params={"k3": 4e9})])
    w = 2 * np.pi * 17.0
    opt = TimeOptions(steps_per_period=256, min_periods=1, max_periods=20)
    a, b = integrate(spring, spring.p(), w, options=opt), integrate(law, law.p(), w, options=opt)
    assert b.stats["solver"] == "newton"
    assert np.abs(b.x - a.x).max() < 1e-10 * np.abs(a.x).max()
    both = ch.MechanicalSystem(**base, cubic_springs=[ch.CubicSpring(b=np.ones(1), k3=4e9)],
                               contacts=[ch.Contact(b=np.ones(1), kx=5e4, mu=0.3, n0=5.0)])
    c = integrate(both, both.p(), w, options=opt)
    d = integrate(both, both.p(), w, options=TimeOptions(
        steps_per_period=256, min_periods=1, max_periods=20, contact_solver="newton"))
    assert c.stats["newton_iterations"] > 0 and d.stats["solver"] == "newton"
    assert np.abs(d.x - c.x).max() < 1e-10 * np.abs(c.x).max()
    assert np.abs(d.f - c.f).max() < 1e-8 * np.abs(c.f).max()


def test_newton_path_fails_loudly_and_options_are_checked():
    relay = ch.MechanicalSystem(
        M=[[1.0]], C=[[1.0]], K=[[1e4]],
        contacts=[ch.Contact(b=np.ones(1), law=Relay.name, law_params={"a": 1.0})],
        forcing=[ch.Forcing(1, np.array([1.0]), scale=0.5)])
    with pytest.raises(RuntimeError, match="did not converge by Newton"):
        integrate(relay, relay.p(), 2 * np.pi * 10.0, options=TimeOptions(steps_per_period=64))
    with pytest.raises(ValueError, match="contact_solver = 'qp' .* supports only law = "
                                         "'jenkins'"):
        integrate(gap_oscillator(), gap_oscillator().p(), 100.0,
                  options=TimeOptions(contact_solver="qp"))
    with pytest.raises(ValueError, match=r"contact_solver = 'exact' is not allowed; allowed "
                                         r"\['auto', 'qp', 'newton'\]"):
        TimeOptions(contact_solver="exact")


@ch.register_law
class TimeJenkinsPair(ch.ContactLaw):
    """Two Jenkins elements (stiffness kx, slip forces mu n0 and mu n1) on two coordinates as
    one law."""

    name = "test_time_jenkins_pair"
    params = ("kx", "mu", "n0", "n1")
    ncoord = 2

    def step(self, f, r, dr, w, q):
        return ca.vertcat(ch.laws.jenkins_step(f[0], dr[0], q["mu"] * q["n0"], q["kx"]),
                          ch.laws.jenkins_step(f[1], dr[1], q["mu"] * q["n1"], q["kx"]))


def pair_chain(kind):
    """Two masses; two Jenkins elements as two 1D contacts ("jenkins"), as one two-coordinate
    law ("pair"), or two sliders in parallel on one coordinate as two 1D contacts ("sliders1")
    or as one law with an internal state ("sliders")."""
    K = np.array([[2e4, -1e4], [-1e4, 1.5e4]])
    M = np.diag([1.0, 0.7])
    e0, e01 = np.array([1.0, 0.0]), np.array([-1.0, 1.0])
    kx, mu, n0, n1 = 4e4, 0.3, 2.0, 1.2
    contacts = {
        "jenkins": [ch.Contact(b=e0, kx=kx, mu=mu, n0=n0), ch.Contact(b=e01, kx=kx, mu=mu, n0=n1)],
        "pair": [ch.Contact(b=np.vstack([e0, e01]), law=TimeJenkinsPair.name,
                            law_params={"kx": kx, "mu": mu, "n0": n0, "n1": n1})],
        "sliders1": [ch.Contact(b=e0, kx=kx, mu=mu, n0=n0),
                     ch.Contact(b=e0, kx=0.5 * kx, mu=mu, n0=n1)],
        "sliders": [ch.Contact(b=e0, law=TwoSliders.name, law_params={
            "k1": kx, "a1": mu * n0, "k2": 0.5 * kx, "a2": mu * n1})]}[kind]
    return ch.MechanicalSystem(M=M, C=1e-4 * K + 0.2 * M, K=K, contacts=contacts,
                               forcing=[ch.Forcing(1, np.array([0.0, 1.0]), scale=1.5)])


def test_two_coordinate_law_equals_two_jenkins_contacts():
    """A law on two coordinates (two Jenkins elements as one law, b (2, ndof)) against the same
    elements as two 1D Jenkins contacts on the QP path: the HBM seed's states agree, the
    integrations from one seed agree to roundoff, and the vector law's HBM agrees with its
    time integration."""
    one, vec = pair_chain("jenkins"), pair_chain("pair")
    w = 2 * np.pi * 17.0
    res = ch.HBMResidual(vec, nh=15, nt=512)
    X = solve_at(res, w, vec.p()).x
    s1, sv = hbm_state(one, X, w, one.p(), ns=512), hbm_state(vec, X, w, vec.p(), ns=512)
    np.testing.assert_allclose(sv.f, s1.f, rtol=0, atol=1e-12 * np.abs(s1.f).max())
    opt = TimeOptions(steps_per_period=512, min_periods=8, max_periods=8)
    a = integrate(one, one.p(), w, seed=s1, options=opt)
    b = integrate(vec, vec.p(), w, seed=s1, options=opt)
    ulp = integrate(one, one.p(), w, seed=TimeState(s1.x * (1 + 2.0 ** -52), s1.v, s1.f),
                    options=opt)
    assert a.stats["solver"] == "qp" and b.stats["solver"] == "newton"
    assert b.r.shape == (512, 2) and b.coords == ((0, 1),) and b.loop(0).shape == (512, 4)
    assert np.abs(b.x - a.x).max() <= 100 * np.abs(ulp.x - a.x).max()
    assert np.abs(b.f - a.f).max() <= 100 * np.abs(ulp.f - a.f).max()
    assert b.dissipated(0) == pytest.approx(a.dissipated(0) + a.dissipated(1), rel=1e-9)
    assert np.any(a.contact_status == 0) and np.any(a.contact_status == 1)   # stick and slip
    row = compare(vec, res, vec.p(), [17.0], group=[0, 1],
                  options=TimeOptions(steps_per_period=512, tol=1e-9))[0]
    assert row["time_status"] == "steady" and abs(row["rel_err"]) < 5e-3, row["rel_err"]


def test_law_with_internal_state_seeded_from_hbm():
    """Two sliders as one law with an internal state: the HBM seed carries the whole state
    (the law marched over the seed's period), equal to the two 1D contacts' forces; HBM and
    time integration agree."""
    one, sl = pair_chain("sliders1"), pair_chain("sliders")
    w = 2 * np.pi * 15.0
    res = ch.HBMResidual(sl, nh=15, nt=512)
    X = solve_at(res, w, sl.p()).x
    f1, z = hbm_state(one, X, w, one.p(), ns=512).f, hbm_state(sl, X, w, sl.p(), ns=512).f
    assert z.shape == (2,)
    np.testing.assert_allclose(z, [f1.sum(), f1[0]], rtol=0, atol=1e-12 * np.abs(f1).max())
    row = compare(sl, res, sl.p(), [15.0], group=[0, 1],
                  options=TimeOptions(steps_per_period=512, tol=1e-9))[0]
    tr = row["time_result"]
    assert tr.stats["solver"] == "newton" and tr.z.shape == (512, 2)
    assert row["time_status"] == "steady" and abs(row["rel_err"]) < 5e-3, row["rel_err"]
    assert np.all(tr.contact_status == -1)                    # the law reports no status


def normal_contact_system(law):
    """A 2D (u, v) or 3D (u1, u2, v) friction contact to the ground on 2 or 3 DOFs, the normal
    force following the normal motion (kn, preload n0) and opening part of the period; the 3D
    one driven on an elliptical tangential orbit."""
    if law == "friction2d":
        K = np.array([[1e4, -2e3], [-2e3, 2e4]])
        fc, fs = np.array([4.0, 8.0]), None
    else:
        K = np.array([[1e4, 0, -2e3], [0, 1.2e4, -2e3], [-2e3, -2e3, 2e4]])
        fc, fs = np.array([4.0, 0.0, 8.0]), np.array([0.0, 4.0, 0.0])
    n = K.shape[0]
    return ch.MechanicalSystem(
        M=np.eye(n), C=2e-4 * K + np.eye(n), K=K,
        contacts=[ch.Contact(b=np.eye(n), law=law, mu=0.3, n0=5.0,
                             law_params={"kt": 4e4, "kn": 3e4, "g0": 0.0})],
        forcing=[ch.Forcing(1, fc, fs)])


@pytest.mark.parametrize("law", ["friction2d", "friction3d"])
def test_normal_contact_hbm_equals_time_integration(law):
    """The 2D and 3D friction contacts with normal motion and separation (contact_laws.py):
    HBM at a converged harmonic count against the time integration within 0.5 %, and the
    time integration's stick / slip / open fractions against the HBM record's."""
    s = normal_contact_system(law)
    p, f_hz = s.p(), 16.0
    w = 2 * np.pi * f_hz
    dofs = list(range(s.ndof))
    res, fine = ch.HBMResidual(s, nh=15, nt=512), ch.HBMResidual(s, nh=31, nt=512)
    amp = [max_amplitude(r, dofs)(solve_at(r, w, p).x, w, p) for r in (res, fine)]
    assert abs(amp[0] / amp[1] - 1) < 1e-4                         # converged in Nh
    row = compare(s, res, p, [f_hz], group=dofs,
                  options=TimeOptions(steps_per_period=512, tol=1e-9))[0]
    tr = row["time_result"]
    assert row["time_status"] == "steady" and tr.stats["solver"] == "newton"
    assert abs(row["rel_err"]) < 5e-3, row["rel_err"]
    frac = tr.status_fractions(0)
    hbm = ch.records.contact_status(res, 0)(row["hbm_X"], w, p)
    assert frac[2] > 0.1 and frac[1] > 0.1                          # opens and slips
    assert np.abs(frac - hbm).max() <= 2 / 512
    fn = tr.f[:, -1]
    assert np.all(fn >= 0) and np.all(fn[tr.contact_status[:, 0] == 2] == 0)
