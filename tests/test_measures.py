"""Response measures by name (casadi_hbm.measure), the default measure of any system, and
Branch.peak's global maximum: separated humps and a sawtooth of teeth between branch points."""
import numpy as np
import pytest

import casadi_hbm as ch
from casadi_hbm.continuation import ContinuationOptions

QUIET = ContinuationOptions(progress=False)


def jenkins_chain():
    """ground - m1 - m2 - m3, unit masses and springs, c = 0.02 k on every spring; Jenkins
    elements (kx = 20, mu N = 1) in parallel with the m1-m2 and m2-m3 springs; unit force on
    m2 (issue 12)."""
    K = np.array([[2.0, -1, 0], [-1, 2, -1], [0, -1, 1]])
    contacts = [ch.Contact(b=np.array(b, float), kx=20.0, mu=1.0, n0=1.0)
                for b in ([-1, 1, 0], [0, -1, 1])]
    return ch.MechanicalSystem(M=np.eye(3), C=0.02 * K, K=K, contacts=contacts,
                               forcing=[ch.Forcing(1, np.array([0.0, 1.0, 0.0]))])


@pytest.fixture(scope="module")
def chain_res():
    return ch.HBMResidual(jenkins_chain(), nh=7, nt=128)


def _samples(res, X, dof=None, b=None, n=4096):
    """x(t) of a DOF (or b . x) on a dense time grid, from the harmonic series."""
    from casadi_hbm.harmonics import basis
    Xr = res.reshape(X)
    c = Xr[dof] if b is None else np.asarray(b, float) @ Xr
    return basis(res.layout.nh, 2 * np.pi * np.arange(n) / n) @ c


def test_measure_values_against_time_samples(chain_res):
    res = chain_res
    p = res.system.p()
    X = ch.solve_at(res, 2 * np.pi * 0.09, p).x
    w = 2 * np.pi * 0.09
    x2 = _samples(res, X, dof=2)
    rel = _samples(res, X, b=[0, 1, -1])
    vals = {m.name: m.bind(res)(X, w, p) for m in (
        ch.measure("rms", dof=2), ch.measure("max", dof=2), ch.measure("harmonic", dof=2, k=3),
        ch.measure("rms", b=[0, 1, -1]), ch.measure("max", contact=1), ch.measure("max"),
        ch.measure("rms", dof=[0, 2]))}
    assert set(vals) == {"dof2_rms_m", "dof2_amp_m", "dof2_h3_amp_m", "rel_rms_m",
                         "contact1_amp_m", "amp_m", "dof0_2_rms_m"}
    assert vals["dof2_rms_m"] == pytest.approx(np.sqrt(np.mean(x2 ** 2)), rel=1e-12)
    assert vals["dof2_amp_m"] == pytest.approx(np.abs(x2).max(), rel=1e-7)
    spec = np.fft.rfft(x2) / x2.size
    assert vals["dof2_h3_amp_m"] == pytest.approx(2 * abs(spec[3]), rel=1e-10)
    assert vals["rel_rms_m"] == pytest.approx(np.sqrt(np.mean(rel ** 2)), rel=1e-12)
    # contact 1 is b = (0, -1, 1): max |x3 - x2|
    assert vals["contact1_amp_m"] == pytest.approx(np.abs(rel).max(), rel=1e-7)
    every = [np.abs(_samples(res, X, dof=d)).max() for d in range(3)]
    assert vals["amp_m"] == pytest.approx(max(every), rel=1e-7)
    rms02 = max(np.sqrt(np.mean(_samples(res, X, dof=d) ** 2)) for d in (0, 2))
    assert vals["dof0_2_rms_m"] == pytest.approx(rms02, rel=1e-12)


def test_measure_errors(chain_res):
    with pytest.raises(ValueError, match="kind"):
        ch.measure("peak")
    with pytest.raises(ValueError, match="at most one of dof, group"):
        ch.measure("rms", dof=1, group="tip")
    with pytest.raises(ValueError, match="dof"):
        ch.measure("rms", dof=3).bind(chain_res)
    with pytest.raises(ValueError, match="k"):
        ch.measure("harmonic", dof=0, k=8).bind(chain_res)
    with pytest.raises(ValueError, match="group"):
        ch.measure("max", group="tip").bind(chain_res)
    with pytest.raises(ValueError, match="not bound"):
        ch.measure("rms", dof=0)(np.zeros(chain_res.nx), 1.0, chain_res.system.p())


def test_group_measure_is_the_disk_record(cyclic_small):
    res = cyclic_small
    p = res.system.p()
    X = ch.solve_at(res, 2 * np.pi * 550.0, p).x
    m = ch.measure("max", group="tip")
    assert m.name == "tip_amp_m"
    assert m.bind(res)(X, 1.0, p) == ch.max_amplitude(res, "tip")(X, 1.0, p)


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


@pytest.mark.parametrize("f_range", [(0.05, 0.5), (0.04, 0.2)])
def test_peak_finds_the_highest_tooth_between_branch_points(chain_res, chain_top, f_range):
    """The issue's case: the third mass's RMS peaks in stick/slip teeth ~3e-5 Hz wide; the
    highest lies between two branch points.  Over 0.05-0.5 Hz the former refinement returned
    a lower tooth, 28.1157 at 0.070488 Hz, 4e-4 below the top (28.1270 at 0.070396 Hz)."""
    res = chain_res
    m = ch.measure("rms", dof=2)
    br = ch.trace_frf(res, res.system.p(), *f_range, measure=m, options=QUIET)
    assert br.converged, br.message
    pk = br.peak()
    v_ref, f_ref, dense_max = chain_top
    assert pk.value == pytest.approx(v_ref, rel=1e-6)
    assert abs(pk.f_hz - f_ref) < 1e-8
    assert pk.value >= dense_max * (1 - 1e-9)
    # the branch's best point sits on another, lower tooth
    kb = int(np.argmax(br.records[m.name]))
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


def test_gap_bounds_cover_each_gap_of_smooth_samples():
    """The slope bound Branch.peak and refine_peak share: on samples of smooth humps it lies
    above the true maximum of every gap; a failed sample (nan) gives -inf; at a fold (the
    frequency turns) only the arc length counts."""
    from casadi_hbm.results import gap_bounds
    for x in (np.linspace(0.0, np.pi, 9), np.r_[0.0, 0.2, 1.0, 1.1, 1.9, 2.5, np.pi]):
        for f in (np.sin, lambda t: np.sin(t) ** 8):
            b = gap_bounds(f(x), x, x)
            top = [f(np.linspace(a, c, 1001)).max() for a, c in zip(x, x[1:])]
            assert np.all(b >= np.array(top)), (b, top)
    v = np.array([1.0, 2.0, np.nan, 2.0, 1.0])
    b = gap_bounds(v, np.arange(5.0), np.arange(5.0))
    assert np.all(b[1:3] == -np.inf) and np.all(np.isfinite(b[[0, 3]]))
    w = np.array([0.0, 1.0, 2.0, 1.5, 1.0])                    # a fold at the third sample
    s = np.array([0.0, 1.0, 2.0, 10.0, 11.0])
    v = np.array([0.0, 1.0, 2.0, 3.0, 4.0])
    b = gap_bounds(v, w, s)
    assert b[2] == pytest.approx(0.5 * (2.0 + 3.0 + 2.0 * 1.0 * 8.0))   # per arc: L = 1/1
