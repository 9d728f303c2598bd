"""Peak refinement (peaks.py, Branch.peak): the global maximum of a measure along a branch, on a
system without the disk's tip group, a sawtooth of stick/slip teeth between branch points, and
separated humps (one inside a gap of a monotone stretch)."""
import numpy as np
import pytest

import casadi_hbm as ch
from casadi_hbm.continuation import ContinuationOptions, TangentPredictor

from conftest import QUIET, duffing


def test_peak_on_a_system_without_tip_group(chain_res):
    res = chain_res
    br = ch.trace_frf(res, res.system.p(), 0.05, 0.09, options=QUIET)
    assert br.converged, br.message
    assert br.default_measure == "amp_m" and "amp_m" in br.measures
    pk = br.peak()
    assert pk.value >= br.records["amp_m"].max()
    assert pk.value == pytest.approx(ch.measure("max").bind(res)(pk.X, pk.omega, res.system.p()))
    with pytest.raises(ValueError, match=r"measures are \['amp_m'\]"):
        br.peak("tip_amp_m")
    with pytest.raises(ValueError, match="'tip_amp' is now 'tip_amp_m'"):
        br.peak("tip_amp")
    # a measure the trace did not record is computed from the points' X
    rms = br.peak(ch.measure("rms", dof=2))
    assert rms.value >= max(ch.measure("rms", dof=2).bind(res)(X, w, res.system.p())
                            for X, w in zip(br.X, br.omega))


def _fine_max(res, p, rec, f_lo, f_hi, x0, n):
    """Largest measure on a uniform frequency grid by Newton, each from its neighbour."""
    best, x = (-np.inf, np.nan), x0
    for f in np.linspace(f_lo, f_hi, n):
        sol = ch.solve_at(res, 2 * np.pi * f, p, x0=x)
        assert sol.success, sol.message
        x = sol.x
        best = max(best, (rec(x, 2 * np.pi * f, p), f))
    return best


@pytest.fixture(scope="module")
def chain_top(chain_res):
    """Independent reference of the chain's highest RMS of mass 3: a fine trace through the
    resonance (2e-4 of 0.0008 Hz per step at most), then Newton on a grid of 2e-9 Hz around
    its best point, each solve from its neighbour."""
    res = chain_res
    p = res.system.p()
    rec = ch.measure("rms", dof=2).bind(res)
    dense = ch.trace_frf(res, p, 0.0700, 0.0708, records=[rec], options=ContinuationOptions(
        progress=False, max_domega=2e-4, ds=1e-3, ds_max=1e-3, max_points=20000))
    assert dense.converged
    k = int(np.argmax(dense.records[rec.name]))
    fk = dense.freq_hz[k]
    v_ref, f_ref = _fine_max(res, p, rec, fk - 4e-7, fk + 4e-7, dense.X[k], 401)
    return v_ref, f_ref, dense.records[rec.name].max()


@pytest.mark.parametrize("predictor", ["tangent", "default"])
@pytest.mark.parametrize("f_range", [(0.05, 0.5), (0.04, 0.2)])
def test_peak_finds_the_highest_tooth_between_branch_points(chain_res, chain_top, f_range,
                                                            predictor):
    """The issue's case: the third mass's RMS peaks in stick/slip teeth ~3e-5 Hz wide; the
    highest lies between two branch points.  Over 0.05-0.5 Hz the former refinement returned
    a lower tooth, 28.1157 at 0.070488 Hz, 4e-4 below the top (28.1270 at 0.070396 Hz)."""
    res = chain_res
    m = ch.measure("rms", dof=2)
    # the tangent predictor's branch: its best point lies on a lower tooth (the default
    # predictor's branch happens to put a point on the top tooth over 0.05-0.5 Hz)
    br = ch.trace_frf(res, res.system.p(), *f_range, measure=m, options=QUIET,
                      predictor=TangentPredictor() if predictor == "tangent" else None)
    assert br.converged, br.message
    pk = br.peak()
    v_ref, f_ref, dense_max = chain_top
    assert pk.value == pytest.approx(v_ref, rel=1e-6)
    assert abs(pk.f_hz - f_ref) < 1e-8
    assert pk.value >= dense_max * (1 - 1e-9)
    # the branch's best point sits on another, lower tooth
    kb = int(np.argmax(br.records[m.name]))
    if predictor == "tangent":
        assert abs(br.freq_hz[kb] - pk.f_hz) > 2e-5


def _keep(br, keep):
    """The branch with only the points ``keep`` (converged solutions all; tracer kept)."""
    from dataclasses import replace
    return replace(br, omega=br.omega[keep], X=br.X[keep], s=br.s[keep], ds=br.ds[keep],
                   newton_iterations=br.newton_iterations[keep],
                   residual_norm=br.residual_norm[keep],
                   records={k: np.asarray(v)[keep] for k, v in br.records.items()})


def test_peak_takes_the_higher_of_two_separated_humps():
    """Two uncoupled oscillators, a broad hump and a narrow higher one.  With the points
    near the narrow top left out (as when it falls between two points) its points are lower
    than the broad hump's; the global maximum is still the exact peak of the narrow hump."""
    k2, c1, c2, f2 = 1.3, 0.06, 0.004, 0.07617
    s = ch.MechanicalSystem(M=np.eye(2), C=np.diag([c1, c2]), K=np.diag([1.0, k2]),
                            forcing=[ch.Forcing(1, np.array([1.0, f2]))])
    res = ch.HBMResidual(s, nh=1, nt=8)
    exact = [1 / (c1 * np.sqrt(1 - c1 ** 2 / 4)), f2 / (c2 * np.sqrt(k2 - c2 ** 2 / 4))]
    f_exact = [np.sqrt(1 - c1 ** 2 / 2) / (2 * np.pi), np.sqrt(k2 - c2 ** 2 / 2) / (2 * np.pi)]
    assert exact[1] > exact[0]
    full = ch.trace_frf(res, s.p(), 0.1, 0.25, options=QUIET)
    assert full.converged and full.default_measure == "amp_m"
    br = _keep(full, np.abs(full.freq_hz - f_exact[1]) > 1.5e-4)
    kb = int(np.argmax(br.records["amp_m"]))
    assert abs(br.freq_hz[kb] - f_exact[0]) < 0.005        # the best point: broad hump
    for b in (full, br):
        pk = b.peak()
        assert pk.value == pytest.approx(exact[1], rel=1e-8)
        assert pk.f_hz == pytest.approx(f_exact[1], abs=1e-7)
        # a smooth maximum: the extended system's solution, not a corner of the search
        assert pk.kind == "stationary" and pk.counters["trials"] > 0
    v, f, X, w = pk                                          # unpacks as before
    assert (v, f) == (pk.value, pk.f_hz) and w == pytest.approx(2 * np.pi * f)


def test_peak_finds_a_higher_hump_inside_a_gap_of_a_monotone_stretch():
    """A narrow higher hump on the rising flank of a broad one, with the branch points left
    out 1e-3 Hz around it: the points rise monotonically across it (no local maximum there)
    and all lie below the broad hump; the gap's arc is long (the narrow mode's phase turns
    within it), so its bound reaches the best and it is searched: the exact narrow peak."""
    k2, c1, c2, f2 = 0.9, 0.06, 0.004, 0.07
    s = ch.MechanicalSystem(M=np.eye(2), C=np.diag([c1, c2]), K=np.diag([1.0, k2]),
                            forcing=[ch.Forcing(1, np.array([1.0, f2]))])
    res = ch.HBMResidual(s, nh=1, nt=8)
    exact = [1 / (c1 * np.sqrt(1 - c1 ** 2 / 4)), f2 / (c2 * np.sqrt(k2 - c2 ** 2 / 4))]
    f_exact = np.sqrt(k2 - c2 ** 2 / 2) / (2 * np.pi)
    assert exact[1] > exact[0]
    full = ch.trace_frf(res, s.p(), 0.1, 0.25, options=QUIET)
    assert full.converged
    br = _keep(full, np.abs(full.freq_hz - f_exact) > 1e-3)
    v = br.records["amp_m"]
    j = int(np.searchsorted(br.freq_hz, f_exact))
    assert np.all(np.diff(v[j - 3:j + 3]) > 0)                 # monotone across the gap
    assert v.max() < exact[0] * (1 + 1e-9)
    pk = br.peak()
    assert pk.value == pytest.approx(exact[1], rel=1e-7)
    assert pk.f_hz == pytest.approx(f_exact, abs=1e-6)


def _scan_max(res, p, rec, f_lo, f_hi, x0, n):
    """Largest measure of Newton solutions on a uniform frequency grid (each from its
    neighbour), with the solution: (value, f_hz, X)."""
    best, x = (-np.inf, np.nan, None), x0
    for f in np.linspace(f_lo, f_hi, n):
        sol = ch.solve_at(res, 2 * np.pi * f, p, x0=x, tol=1e-12)
        assert sol.success, sol.message
        x = sol.x
        v = rec(x, 2 * np.pi * f, p)
        if v > best[0]:
            best = (v, f, x)
    return best


def test_duffing_peak_is_the_extended_system_solution():
    """The Duffing oscillator's peak is a smooth maximum: the extended system R = 0, dm/ds = 0
    solved in a few corrected trials, equal to the maximum of a dense scan (Newton solutions
    1e-8 Hz apart around it) and cheaper than a tenth of the trace."""
    res = duffing(5)
    p = res.system.p()
    br = ch.trace_frf(res, p, 0.1, 0.3, options=QUIET)
    assert br.converged, br.message
    pk = br.peak()
    assert pk.kind == "stationary"
    c = pk.counters
    assert 0 < c["trials"] <= 12 and c["corners"] == 0
    assert 0 < c["residual_evaluations"] < 0.1 * br.counters["residual_evaluations"]
    assert c["factorizations"] <= c["residual_evaluations"] and c["newton_iterations"] >= 0
    rec = ch.measure("max").bind(res)
    k = int(np.argmax(br.records["amp_m"]))
    assert pk.value > br.records["amp_m"][k]                  # between points
    v, f, _ = _scan_max(res, p, rec, pk.f_hz - 1e-6, pk.f_hz + 1e-6, pk.X, 201)
    assert pk.value == pytest.approx(v, rel=1e-11)
    assert pk.value >= v * (1 - 1e-13)
    assert abs(pk.f_hz - f) <= 2e-8
    assert pk.value == pytest.approx(rec(pk.X, pk.omega, p), rel=1e-14)
    # the trace's own counters are those of the branch, the peak's its own
    assert br.peak(refine=False).counters == {} and br.peak(refine=False).kind == "point"


def test_disk_peak_equals_a_dense_scan(cyclic_small):
    """The bladed disk's peak sits on a stick/slip corner (the AFT sawtooth): no stationary
    point, so the teeth are searched with their slopes and the corner solved where its two
    sides meet.  A dense scan (Newton solutions 2e-4 Hz apart over the band, then 2e-7 Hz
    apart around its best) finds the same tooth and value, at a fraction of the residual
    evaluations of the value-only search."""
    res = cyclic_small
    p = res.system.p()
    br = ch.trace_frf(res, p, 545.0, 556.0, options=QUIET)
    assert br.converged, br.message
    pk = br.peak()
    assert pk.kind in ("corner", "stationary") and pk.counters["trials"] > 0
    rec = ch.max_amplitude(res, "tip")
    band_hz = 5e-3 * (556.0 - 545.0)
    v1, f1, x1 = _scan_max(res, p, rec, pk.f_hz - band_hz, pk.f_hz + band_hz,
                           pk.X, 551)
    v, f, _ = _scan_max(res, p, rec, f1 - 2e-4, f1 + 2e-4, x1, 2001)
    assert pk.value >= v * (1 - 1e-9)
    assert pk.value == pytest.approx(v, rel=1e-8)
    assert abs(pk.f_hz - f) < 1e-6


def test_disk_peak_searches_the_teeth_beside_a_stationary_point(disk):
    """Table 1 disk, Nh = 7, Nt = 270 (the frf default): near the best branch point the measure
    has a smooth local maximum, but a stick/slip corner 0.02 Hz away is 0.036 % higher.  The
    peak must be that corner: no point of a dense scan of the band around the best point
    (Newton solutions 4e-4 Hz apart, then 2e-6 Hz apart around its best) is higher."""
    res = ch.HBMResidual(disk.system("cyclic"), nh=7, nt=270)
    p = res.system.p()
    br = ch.trace_frf(res, p, 545.0, 556.0, options=QUIET)
    assert br.converged, br.message
    pk = br.peak()
    rec = ch.max_amplitude(res, "tip")
    k = int(np.argmax(br.records["tip_amp_m"]))
    band_hz = 5e-3 * (556.0 - 545.0)
    v1, f1, x1 = _scan_max(res, p, rec, br.freq_hz[k] - band_hz, br.freq_hz[k] + band_hz,
                           br.X[k], 276)
    v, f, _ = _scan_max(res, p, rec, f1 - 4e-4, f1 + 4e-4, x1, 401)
    assert pk.value >= v * (1 - 1e-9)
    assert abs(pk.f_hz - f) < 1e-3
    assert pk.value > br.records["tip_amp_m"][k] * (1 + 2e-4)     # well above the best point
