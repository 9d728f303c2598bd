"""Damper design on modal properties (casadi_hbm.modal.modal_optimal_load) against dense scans
of the same quantity over the load, and against the forced-response optimum
(casadi_hbm.optimal_design), on the 2-DOF friction oscillator of test_design.py (the Jenkins
contact's normal load "Nc", forcing scale "Fs")."""
import json
import math
import time

import numpy as np
import pytest

import casadi_hbm as ch
from casadi_hbm.modal import modal_optimal_load, synthesize

NH, NT, EPS = 3, 256, 3e-2
BOUNDS = (0.5, 8.0)
A_DAMP = 1e-4          # the amplitude of the damping design, m (harmonic 1 of DOF 1)
AMIN, AMAX = 1e-6, 1e-2
QUIET = ch.ContinuationOptions(progress=False)


def oscillator():
    """test_design.oscillator: ground - k - m1 - k - m2, Jenkins contact from m2 to ground
    (kx = 2k, mu = 0.5, load "Nc"), force Fs cos(wt) on m1, damping 1e-3 K."""
    m, k, alpha = 1.0, 1e4, 1e-3
    K = np.array([[2 * k, -k], [-k, k]])
    return ch.MechanicalSystem(
        M=np.diag([m, m]), C=alpha * K, K=K,
        contacts=[ch.Contact(b=np.array([0.0, 1.0]), kx=2 * k, mu=0.5, n0="Nc")],
        forcing=[ch.Forcing(harmonic=1, cos_amp=np.array([1.0, 0.0]), scale="Fs")],
        params={"Nc": 10.0, "Fs": 1.0}, name="two_dof_friction")


@pytest.fixture(scope="module")
def system():
    return oscillator()


@pytest.fixture(scope="module")
def smooth(system):
    return ch.HBMResidual(system, nh=NH, nt=NT, eps=EPS)


def zeta_at(res, system, nc, a=A_DAMP):
    """zeta(a) at load nc from its own backbone (the brute-force scan)."""
    bb = ch.backbone(res, system.p(Nc=nc, Fs=0.0), AMIN, a, norm=1)
    assert bb.success, bb.message
    return float(bb.zeta[-1])


def peak_at(res, system, nc):
    """The synthesised peak amplitude at load nc from its own backbone and synthesis."""
    bb = ch.backbone(res, system.p(Nc=nc, Fs=0.0), AMIN, AMAX, norm=1)
    assert bb.success, bb.message
    pk = synthesize(bb, res, system.p(Nc=nc, Fs=1.0)).peak
    assert pk.found, pk.message
    return pk.a


def vertex(x, y):
    """The abscissa of the parabola through three points."""
    c = np.polyfit(x, y, 2)
    return -c[1] / (2 * c[0])


def test_max_damping_against_a_dense_scan(system, smooth):
    r = modal_optimal_load(smooth, system.p(Fs=0.0), "Nc", BOUNDS, objective="damping",
                           amplitude=A_DAMP, amin=AMIN, norm=1, n_scan=4)
    assert r.success, r.message
    assert r.ipopt_status in ("Solve_Succeeded", "Solved_To_Acceptable_Level")
    assert r.verified["zeta"] == pytest.approx(r.zeta, rel=1e-8)
    grid = np.linspace(0.6, 1.2, 13)             # around the optimum, 0.05 apart
    h = grid[1] - grid[0]
    z = np.array([zeta_at(smooth, system, v) for v in grid])
    k = int(np.argmax(z))
    assert 0 < k < grid.size - 1                        # an interior maximum
    assert z.max() <= r.zeta * (1 + 1e-9)               # no load of the scan does better
    assert abs(r.value - grid[k]) <= h
    # the scan's maximum located between its points agrees with the NLP to the parabola's
    # error (third order in the spacing)
    v = vertex(grid[k - 1:k + 2], z[k - 1:k + 2])
    assert r.value == pytest.approx(v, abs=0.05 * h)
    # and a stationary maximum: both neighbours of N* are lower
    for d in (-0.02, 0.02):
        assert zeta_at(smooth, system, r.value + d) < r.zeta


def test_min_synthesised_peak_against_a_dense_scan(system, smooth):
    r = modal_optimal_load(smooth, system.p(Fs=0.0), "Nc", BOUNDS, objective="peak",
                           p_forced=system.p(Fs=1.0), amin=AMIN, amax=AMAX, norm=1,
                           n_scan=4)
    assert r.success, r.message
    assert r.verified["found"] and r.verified["a"] == pytest.approx(r.a, rel=1e-8)
    d = json.loads(json.dumps(r.as_dict()))            # plain data
    assert d["value"] == r.value and d["scan"][0]["value"] == BOUNDS[0] and "X" not in d
    grid = np.linspace(1.5, 2.4, 10)             # around the optimum, 0.1 apart
    h = grid[1] - grid[0]
    pk = np.array([peak_at(smooth, system, v) for v in grid])
    k = int(np.argmin(pk))
    assert 0 < k < grid.size - 1
    assert pk.min() >= r.a * (1 - 1e-9)
    assert abs(r.value - grid[k]) <= h
    assert r.value == pytest.approx(vertex(grid[k - 1:k + 2], pk[k - 1:k + 2]), abs=0.05 * h)
    # the peak condition: at the optimum the synthesis' peak frequency is omega sqrt(1 - 2
    # zeta^2) of the mode there
    assert r.peak_freq_hz == pytest.approx(r.freq_hz * math.sqrt(1 - 2 * r.zeta ** 2),
                                           rel=1e-12)


def test_modal_optimum_against_the_forced_response_optimum(system, smooth):
    """The forced-response optimum (optimal_design on the HBM peak of DOF 1's harmonic 1, the
    same measure as the modal peak with norm = 1) against the modal one: the forced peak at
    the modal optimum is within the single-mode model's error of the forced optimum's peak."""
    meas = ch.measure("harmonic", k=1, dof=1)
    t0 = time.perf_counter()
    forced = ch.optimal_design(smooth, "Nc", BOUNDS, (6.0, 24.0), meas, p=system.p(Fs=1.0),
                               n_scan=4)
    t_forced = time.perf_counter() - t0
    assert forced.success, forced.message
    t0 = time.perf_counter()
    modal = modal_optimal_load(smooth, system.p(Fs=0.0), "Nc", BOUNDS, objective="peak",
                               p_forced=system.p(Fs=1.0), amin=AMIN, amax=AMAX, norm=1,
                               n_scan=4)
    t_modal = time.perf_counter() - t0
    assert modal.success, modal.message
    br = ch.trace_frf(smooth, system.p(Nc=modal.value, Fs=1.0), 6.0, 24.0, measure=meas,
                      options=QUIET)
    at_modal = br.peak().value
    # the forced optimum is the forced minimum: the modal design cannot beat it ...
    assert at_modal >= forced.peak_amp_m * (1 - 1e-6)
    # ... and loses little: the forced peak is flat at its minimum, so the modal design's
    # offset in N (the single-mode error moves the optimum) costs a small fraction
    assert at_modal <= forced.peak_amp_m * 1.01
    # the modal peak model itself differs from the forced one by the single-mode error
    assert modal.a == pytest.approx(forced.peak_amp_m, rel=0.05)
    print(f"forced N* = {forced.value:.4f} ({t_forced:.2f} s), modal N* = {modal.value:.4f} "
          f"({t_modal:.2f} s); forced peak at the modal N* / optimum - 1 = "
          f"{at_modal / forced.peak_amp_m - 1:.2e}")


def test_bad_input(system, smooth):
    exact = ch.HBMResidual(system, nh=NH, nt=NT)
    p = system.p(Fs=0.0)
    with pytest.raises(ValueError, match="eps > 0"):
        modal_optimal_load(exact, p, "Nc", BOUNDS, amplitude=A_DAMP)
    with pytest.raises(ValueError, match="objective = 'max'"):
        modal_optimal_load(smooth, p, "Nc", BOUNDS, objective="max")
    with pytest.raises(ValueError, match="param = 'N0' is not a parameter"):
        modal_optimal_load(smooth, p, "N0", BOUNDS, amplitude=A_DAMP)
    with pytest.raises(ValueError, match="amplitude is required"):
        modal_optimal_load(smooth, p, "Nc", BOUNDS)
    with pytest.raises(ValueError, match="p_forced is required"):
        modal_optimal_load(smooth, p, "Nc", BOUNDS, objective="peak", amin=AMIN, amax=AMAX)
    with pytest.raises(ValueError, match=r"bounds\[1\] = 0.1 is out of range"):
        modal_optimal_load(smooth, p, "Nc", (0.5, 0.1), amplitude=A_DAMP)
