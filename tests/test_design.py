"""Generic design optimisation (casadi_hbm.design) on a system that is not the bladed disk: a
2-DOF friction oscillator whose Jenkins contact's normal load is the parameter "Nc" and whose
forcing is scaled by "Fs".

The classic friction damper: with a small load the contact slips freely (the free first mode,
~9.8 Hz, 3 % damping), with a large one it sticks (the bonded mode, ~18.7 Hz, 6 %); in between
the friction dissipates most and the peak has a minimum (Nc ~ 2 N at Fs = 1 N).  The law is homogeneous (the slip force mu*N and the forcing
scale together, the smoothing width eps*mu*N too): x(Fs = 2, Nc = 2n) = 2 x(Fs = 1, Nc = n).
"""
import numpy as np
import pytest

import casadi_hbm as ch
from casadi_hbm.design import IPOPT_SUCCESS, _form, _resonance

NH, NT, EPS = 3, 256, 3e-2
F_RANGE = (6.0, 24.0)
BOUNDS = (0.5, 8.0)


def oscillator():
    """Ground - k - m1 - k - m2, Jenkins contact from m2 to ground (kx = 2k, mu = 0.5, normal
    load "Nc"), force Fs cos(wt) on m1, stiffness-proportional damping."""
    m, k, alpha = 1.0, 1e4, 1e-3
    K = np.array([[2 * k, -k], [-k, k]])
    return ch.MechanicalSystem(
        M=np.diag([m, m]), C=alpha * K, K=K,
        contacts=[ch.Contact(b=np.array([0.0, 1.0]), kx=2 * k, mu=0.5, n0="Nc")],
        forcing=[ch.Forcing(harmonic=1, cos_amp=np.array([1.0, 0.0]), scale="Fs")],
        params={"Nc": 10.0, "Fs": 1.0}, name="two_dof_friction")


MEASURE = ch.measure("max", dof=1)
BOTH = ch.measure("max", dof=[0, 1])
STEP = 0.25
GRID = np.arange(1.0, 2.5 + STEP / 2, STEP)


@pytest.fixture(scope="module")
def system():
    return oscillator()


@pytest.fixture(scope="module")
def smooth(system):
    return ch.HBMResidual(system, nh=NH, nt=NT, eps=EPS)


@pytest.fixture(scope="module")
def exact(system):
    return ch.HBMResidual(system, nh=NH, nt=NT)


@pytest.fixture(scope="module")
def optimum(smooth, exact):
    return ch.optimal_design(smooth, "Nc", BOUNDS, F_RANGE, MEASURE, n_scan=4,
                             verify_residual=exact)


@pytest.fixture(scope="module")
def scan(system, exact):
    """Brute force: the exact law's peaks of MEASURE and BOTH on a grid of loads."""
    out = {MEASURE.name: [], BOTH.name: []}
    for n in GRID:
        br = ch.trace_frf(exact, system.p(Nc=n), *F_RANGE, records=[MEASURE, BOTH],
                          options=ch.ContinuationOptions(progress=False))
        assert br.converged, br.message
        for name in out:
            out[name].append(br.peak(name)[0])
    return {k: np.array(v) for k, v in out.items()}


def _peak(res, p, measure=MEASURE):
    br = ch.trace_frf(res, p, *F_RANGE, records=[measure],
                      options=ch.ContinuationOptions(progress=False))
    assert br.converged, br.message
    return br.peak(measure.name)[:2]


def _check_against_scan(r, peaks):
    k = int(np.argmin(peaks))
    assert 0 < k < GRID.size - 1                     # the grid brackets the optimum
    assert abs(r.value - GRID[k]) <= STEP            # the NLP's optimum to the scan's resolution
    assert r.verified_peak_amp_m <= peaks[k]         # and no worse than the scan's best


def test_optimal_normal_load_matches_exact_law_scan(system, exact, optimum, scan):
    r = optimum
    assert r.success, r.message
    assert r.param == "Nc" and r.measure == "dof1_amp_m"
    assert r.ipopt_status in IPOPT_SUCCESS and r.ipopt_iterations > 0
    _check_against_scan(r, scan[MEASURE.name])
    # the verification is the exact law at the optimum, its peak traced and refined
    amp, f = _peak(exact, system.p(Nc=r.value))
    assert r.verified_peak_amp_m == pytest.approx(amp, rel=1e-9)
    assert r.verified_peak_freq_hz == pytest.approx(f, abs=1e-6)
    # the NLP's smoothed peak is the smoothed law's traced peak at the optimum
    amp_s, f_s = _peak(ch.HBMResidual(system, nh=NH, nt=NT, eps=EPS), system.p(Nc=r.value))
    assert r.peak_amp_m == pytest.approx(amp_s, rel=1e-5)
    assert r.peak_freq_hz == pytest.approx(f_s, abs=0.01)


def test_built_from_the_system_and_homogeneous(system, optimum):
    """optimal_design on the MechanicalSystem itself (residuals built there), at twice the
    forcing: by homogeneity the optimal load and the peak double."""
    r2 = ch.optimal_design(system, "Nc", (1.0, 16.0), F_RANGE, MEASURE, p=system.p(Fs=2.0),
                           nh=NH, nt=NT, eps=EPS, start=4.0)
    assert r2.success, r2.message
    assert r2.value == pytest.approx(2 * optimum.value, rel=1e-4)
    assert r2.peak_amp_m == pytest.approx(2 * optimum.peak_amp_m, rel=1e-6)
    assert r2.verified_peak_amp_m == pytest.approx(2 * optimum.verified_peak_amp_m, rel=1e-6)


def test_robust_design_over_forcing_scenarios(smooth, exact, optimum):
    """Scenarios Fs = 1 and Fs = 2: the Fs = 2 peak is the larger one at every load near the
    optima, so the min-max design is the Fs = 2 optimum, twice the nominal load."""
    r = ch.robust_design(smooth, "Nc", (0.5, 16.0), F_RANGE, [{"Fs": 1.0}, {"Fs": 2.0}],
                         measure=MEASURE, verify_residual=exact, nominal=optimum)
    assert r.success, r.message
    assert [s["overrides"] for s in r.scenarios] == [{"Fs": 1.0}, {"Fs": 2.0}]
    assert r.verified_worst_scenario["overrides"] == {"Fs": 2.0}
    assert r.value == pytest.approx(2 * optimum.value, rel=1e-3)
    assert r.worst_peak_amp_m == pytest.approx(2 * optimum.peak_amp_m, rel=1e-5)
    assert r.verified_worst_peak_amp_m <= r.verified_worst_at_nominal_m
    # the base parameters (Fs = 1) are scenario 0: its peak at the robust load, against the
    # nominal optimum's
    assert r.nominal_peak_at_robust_m == r.scenarios[0]["verified_peak_amp_m"]
    assert r.price_of_robustness == pytest.approx(
        r.nominal_peak_at_robust_m / optimum.verified_peak_amp_m - 1)


def test_measure_over_several_coordinates(smooth, exact, scan):
    """The largest amplitude over both DOFs: above Nc ~ 1.6 m1's peak is the larger, below it
    m2's, and the optimum is where the two are equal (a kink): one candidate per DOF, both
    bounded by the epigraph."""
    reso = _resonance(smooth, _form(smooth, BOTH))
    assert reso is _resonance(smooth, _form(smooth, ch.measure("max", dof=[0, 1])))
    r = ch.optimal_design(smooth, "Nc", BOUNDS, F_RANGE, BOTH, start=2.0, verify_residual=exact)
    assert r.success, r.message
    assert r.measure == "dof0_1_amp_m"
    _check_against_scan(r, scan[BOTH.name])
    # at the kink the two DOFs' peaks are equal
    top = sorted(c["amp_m"] for c in r.candidates)[-2:]
    assert top[0] == pytest.approx(top[1], rel=1e-8)


def test_resonance_sensitivity_matches_finite_differences(system, smooth):
    p, h = system.p(Nc=3.0), 0.02
    s = ch.design.resonance_sensitivity(smooth, p, F_RANGE, MEASURE)
    (ap, _), (am, _) = (_peak(smooth, system.p(Nc=3.0 + d)) for d in (h, -h))
    assert s.peak_amp_m == pytest.approx(_peak(smooth, p)[0], rel=1e-6)
    assert s.d_amp_dp["Nc"] == pytest.approx((ap - am) / (2 * h), rel=0.01)
    # homogeneity: d(peak)/dFs at Fs = 1 is (peak - Nc d(peak)/dNc) (Euler's theorem, degree 1)
    assert s.d_amp_dp["Fs"] == pytest.approx(s.peak_amp_m - 3.0 * s.d_amp_dp["Nc"], rel=1e-6)


def test_bad_arguments(system, smooth):
    with pytest.raises(ValueError, match="param"):
        ch.optimal_design(smooth, "N0", BOUNDS, F_RANGE, MEASURE)
    with pytest.raises(ValueError, match="bounds"):
        ch.optimal_design(smooth, "Nc", (3.0, 1.0), F_RANGE, MEASURE)
    with pytest.raises(ValueError, match="Nc"):                  # a load must stay > 0
        ch.optimal_design(smooth, "Nc", (-1.0, 3.0), F_RANGE, MEASURE)
    with pytest.raises(ValueError, match="measure"):
        ch.optimal_design(smooth, "Nc", BOUNDS, F_RANGE, "time_max")
    with pytest.raises(ValueError, match="tolerance"):
        ch.robust_design(smooth, "Nc", BOUNDS, F_RANGE, [{}], tolerance=1.0)
    with pytest.raises(ValueError, match="scenarios"):
        ch.robust_design(smooth, "Nc", BOUNDS, F_RANGE, [{"Nc": 2.0}])


def test_a_residual_without_a_differentiable_graph_is_refused(system):
    """No silent fallback: the exact law (eps = None) and a condensed residual are refused
    with the reason."""
    with pytest.raises(ValueError, match="eps > 0"):
        ch.optimal_design(ch.HBMResidual(system, nh=NH, nt=NT), "Nc", BOUNDS, F_RANGE, MEASURE)
    cond = ch.condense(ch.HBMResidual(system, nh=NH, nt=NT, eps=EPS), True)
    with pytest.raises(ValueError, match="differentiable CasADi graph f_R"):
        ch.optimal_design(cond, "Nc", BOUNDS, F_RANGE, MEASURE)


def test_the_nlp_constraints_are_the_residual_tangent_graph(system, smooth):
    """One definition of the physics: the NLP's resonance functions give R and
    G = J_X V + J_omega of the residual's own tangent graph f_RG (equal to the bit), which are
    evaluate's R and J_X V + J_omega."""
    reso = _resonance(smooth, _form(smooth, MEASURE))
    rng = np.random.default_rng(3)
    omega, p = 2 * np.pi * 12.0, system.p(Nc=2.0)
    X = smooth.linear_solution(omega, p) * (0.5 + 0.3 * rng.standard_normal(smooth.nx))
    V = np.linalg.norm(X) / omega * rng.standard_normal(smooth.nx)
    R, G = (np.asarray(o).ravel() for o in reso.parts(0)(X, V, omega, 0.3, p)[:2])
    R_g, G_g = (np.asarray(o).ravel() for o in smooth.f_RG(X, V, omega, p))
    np.testing.assert_array_equal(R, R_g)
    np.testing.assert_array_equal(G, G_g)
    R_ev, J, Jw = smooth.evaluate(X, omega, p)
    scale = np.linalg.norm(smooth.A(omega) @ X) + np.linalg.norm(R_ev)
    assert np.linalg.norm(R - R_ev) <= 1e-13 * scale
    assert np.linalg.norm(G - (J @ V + Jw)) <= 1e-10 * np.linalg.norm(J @ V + Jw)
