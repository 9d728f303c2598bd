"""Continuation: Duffing against the analytic single-harmonic relation, the bladed disk with
both solvers and both models, branch invariants, failures, options, interrupts by keyword."""
import numpy as np
import pytest

import casadi_hbm as ch
from casadi_hbm.continuation import ContinuationOptions, SecantPredictor, Tracer, trace_frf
from casadi_hbm.records import harmonic_amplitudes

from conftest import C_, F_, K3, K_, M_, QUIET, duffing


def test_duffing_single_harmonic_against_analytic_relation():
    res = duffing(1)
    rec = harmonic_amplitudes(res, 0, name="amp")
    br = trace_frf(res, res.system.p(), 0.1, 0.35, records=[rec], options=QUIET)
    assert br.converged, br.message
    a = br.records["amp"][:, 1]
    w = br.omega
    lhs = ((K_ - M_ * w ** 2) * a + 0.75 * K3 * a ** 3) ** 2 + (C_ * w * a) ** 2
    assert np.abs(np.sqrt(lhs) - F_).max() / F_ < 1e-8
    # both folds passed: omega turns back and then forward again along the branch
    dw = np.sign(np.diff(w))
    turns = np.count_nonzero(dw[1:] != dw[:-1])
    assert turns == 2
    assert br.freq_hz[-1] == pytest.approx(0.35, abs=1e-12)
    # on the upper branch the amplitude reaches the backbone region (a > 0.5)
    assert a.max() > 0.5


@pytest.mark.parametrize("predictor", [None, SecantPredictor()])
def test_duffing_multiharmonic_every_point_converged(predictor):
    res = duffing(5)
    rec = harmonic_amplitudes(res, 0, name="amp")
    p = res.system.p()
    tr = Tracer(res, p, records=[rec], options=QUIET, predictor=predictor)
    br = tr.pseudo_arclength(0.1, 0.35)
    assert br.converged, br.message
    scale = np.linalg.norm(res.excitation(p))
    for X, w in zip(br.X, br.omega):
        assert np.linalg.norm(res.residual(X, w, p)) / scale < 1e-9
    # third harmonic present and small
    h3 = br.records["amp"][:, 3].max() / br.records["amp"][:, 1].max()
    assert 1e-4 < h3 < 0.1


def _invariants(br, res, p, opts, paper=False):
    scale = np.linalg.norm(res.excitation(p))
    assert np.all(br.residual_norm <= opts.tol)
    for X, w in zip(br.X, br.omega):
        assert np.linalg.norm(res.residual(X, w, p)) / scale <= 1e-8
    ds = br.ds[1:-1]
    assert np.all((ds >= opts.ds_min) & (ds <= opts.ds_max))
    xs, ws = br.meta["x_scale"], br.meta["omega_scale"]
    Y = np.column_stack([br.unknowns / xs, br.omega / ws])   # the continuation unknowns
    dist = np.linalg.norm(np.diff(Y, axis=0), axis=1)[:-1]
    if paper:   # the arc-length equation (Eq. 9) holds at every continued point
        m = 4
        np.testing.assert_allclose(dist[m - 1:], ds[m - 1:], rtol=1e-7)
    else:       # hyperplane corrector: the chord is at least the step, and not far more
        assert np.all(dist >= ds * (1 - 1e-9)) and np.all(dist < 3 * ds)


@pytest.fixture(scope="module")
def disk_branches(disk):
    res = ch.HBMResidual(disk.system("cyclic"), nh=7, nt=256)
    p = res.system.p(N0=1100.0)
    out = {s: trace_frf(res, p, 545, 556, solver=s, options=QUIET) for s in ("pseudo", "paper")}
    return res, p, out


def test_disk_paper_and_pseudo_agree(disk_branches):
    res, p, brs = disk_branches
    peaks = {}
    for s, br in brs.items():
        assert br.converged, br.message
        _invariants(br, res, p, QUIET, paper=(s == "paper"))
        peaks[s] = br.peak("tip_amp_m")
    (a1, f1, *_), (a2, f2, *_) = peaks["pseudo"], peaks["paper"]
    assert abs(a1 - a2) / a2 < 1e-3
    assert abs(f1 - f2) < 0.02
    # the refined peak is above every traced point and inside the resonance region
    assert a1 >= brs["pseudo"].records["tip_amp_m"].max()
    assert 549.0 < f1 < 551.8


def test_peak_is_resolved_to_1e3_hz(disk_branches):
    """Refining twice (from the refined point's neighbourhood) moves the peak < 1e-3 Hz."""
    res, p, brs = disk_branches
    br = brs["pseudo"]
    a, f, X, w = br.peak("tip_amp_m")
    # a dense independent scan by fixed-frequency Newton around the peak
    from casadi_hbm.records import max_amplitude
    rec = max_amplitude(res, "tip")
    x = X
    best = (0.0, 0.0)
    for fk in np.linspace(f - 0.004, f + 0.004, 17):
        sol = ch.solve_at(res, 2 * np.pi * fk, p, x0=x)
        assert sol.success
        v = rec(sol.x, 2 * np.pi * fk, p)
        best = max(best, (v, fk))
    assert best[0] <= a * (1 + 1e-6)
    assert abs(best[1] - f) <= 1e-3 + 0.008 / 16


def test_peak_is_not_below_a_dense_scan(disk_branches):
    """The refined peak of the cyclic disk (Nh 7, Nt 256, N0 1100, 545-556 Hz) is at least
    the largest value of an independent dense scan: Newton at fixed frequencies every 2e-4 Hz
    over +-0.08 Hz around the best branch point, each solve from its neighbour (a search
    that stops early on the stick/slip sawtooth returns a lower tooth)."""
    from casadi_hbm.records import max_amplitude
    res, p, brs = disk_branches
    br = brs["pseudo"]
    pk = br.peak("tip_amp_m")
    rec = max_amplitude(res, "tip")
    k = int(np.argmax(br.records["tip_amp_m"]))
    best = -np.inf
    for step in (2e-4, -2e-4):
        x = br.X[k]
        for fk in br.freq_hz[k] + step * np.arange(401):
            sol = ch.solve_at(res, 2 * np.pi * fk, p, x0=x)
            assert sol.success, sol.message
            x = sol.x
            best = max(best, rec(x, 2 * np.pi * fk, p))
    assert best > br.records["tip_amp_m"].max()         # the scan sees between the points
    assert pk.value >= best * (1 - 1e-9)


def test_full_and_cyclic_peaks_agree(cyclic_small, full_small):
    pk = {}
    for model in ("cyclic", "full"):
        res = {"cyclic": cyclic_small, "full": full_small}[model]
        br = trace_frf(res, res.system.p(), 548, 552.5, options=QUIET)
        assert br.converged, br.message
        pk[model] = br.peak("tip_amp_m")
    assert abs(pk["full"][0] - pk["cyclic"][0]) / pk["cyclic"][0] < 1e-6
    assert abs(pk["full"][1] - pk["cyclic"][1]) < 1e-4


def test_impossible_runs_return_partial_branches(cyclic_small):
    res = cyclic_small
    p = res.system.p()
    br = trace_frf(res, p, 545, 556, options=ContinuationOptions(ds=0.4, ds_max=5.0,
                                                                 max_points=3, progress=False))
    assert br.status == "max_points" and not br.converged and br.n_points == 3
    assert "max_points" in br.message
    br = trace_frf(res, p, 545, 556, options=ContinuationOptions(ds=0.4, ds_min=0.1, max_newton=1,
                                                                 progress=False))
    assert br.status == "step_too_small" and not br.converged and br.n_points >= 1
    assert "ds_min" in br.message


def test_options_validation():
    with pytest.raises(ValueError, match="ds"):
        ContinuationOptions(ds=1.0, ds_max=0.5)
    with pytest.raises(ValueError, match="max_points"):
        ContinuationOptions(max_points=0)
    with pytest.raises(ValueError, match="solver"):
        trace_frf(duffing(1), duffing(1).system.p(), 0.1, 0.2, solver="newton")


def test_paper_initial_points_must_fit_the_range(cyclic_small):
    with pytest.raises(ValueError, match="df_init_hz"):
        trace_frf(cyclic_small, cyclic_small.system.p(), 545, 546, solver="paper", df_init_hz=1.0)


@pytest.mark.parametrize("method", ["pseudo_arclength", "paper"])
def test_tracing_methods_take_the_range_by_keyword(cyclic_small, method):
    """The interrupt wrapper passes any call through: the range by keyword, as positional, and
    on Ctrl-C the partial branch carries the range given by keyword."""
    from casadi_hbm.continuation import TraceInterrupted
    from casadi_hbm.records import Record
    res = cyclic_small
    p = res.system.p()
    tr = Tracer(res, p, options=QUIET)
    by_kw = getattr(tr, method)(f_start_hz=545.0, f_end_hz=556.0)
    by_pos = getattr(tr, method)(545.0, 556.0)
    assert by_kw.converged and by_kw.f_range_hz == (545.0, 556.0)
    np.testing.assert_array_equal(by_kw.omega, by_pos.omega)
    with pytest.raises(TypeError, match="f_end_hz"):
        getattr(tr, method)(f_start_hz=545.0)

    def ctrl_c(X, omega, p, seen=[]):
        seen.append(omega)
        if len(seen) == 3:
            raise KeyboardInterrupt
        return 0.0

    tr = Tracer(res, p, records=[Record("ctrl_c", ctrl_c)], options=QUIET)
    with pytest.raises(TraceInterrupted) as e:
        getattr(tr, method)(f_end_hz=556.0, f_start_hz=545.0)
    assert e.value.branch.status == "interrupted" and e.value.branch.f_range_hz == (545.0, 556.0)


def test_corner_of_a_stick_slip_switch_is_passed():
    """2-DOF chain, Jenkins on x1 to ground, forced on x2 (issue 13): at 8.4177 Hz an AFT
    sample switches between stick and slip, the Jacobian is one-sided, and Newton on the
    hyperplane alternated between the two sides at every step size (the trace stopped there
    with step_too_small).  The branch goes on smoothly in frequency; with one fixed-frequency
    step over the corner the whole range is traced, and every point is the solution an
    independent fixed-frequency sweep (each solve from the previous one, not from the branch)
    finds at its frequency."""
    K = np.array([[3e4, -2e4], [-2e4, 2e4]])
    s = ch.MechanicalSystem(M=np.diag([1.0, 0.5]), C=1e-4 * K + 0.5 * np.eye(2), K=K,
                            contacts=[ch.Contact(b=np.array([1.0, 0.0]), kx=5e4, mu=0.3,
                                                 n0="N0")],
                            forcing=[ch.Forcing(1, np.array([0.0, 1.0]), scale="F")],
                            params={"N0": 5.0, "F": 2.0})
    res = ch.HBMResidual(s, nh=7, nt=128)
    p = res.system.p()
    br = trace_frf(res, p, 8.0, 40.0, options=QUIET)
    assert br.converged, br.message
    assert np.all(np.diff(br.omega) > 0)                    # no fold: a sweep can follow it
    scale = np.linalg.norm(res.excitation(p))
    x = None
    for X, w, v in zip(br.X, br.omega, br.records["amp_m"]):
        assert np.linalg.norm(res.residual(X, w, p)) / scale <= 1e-8
        sol = ch.solve_at(res, w, p, x0=x)
        assert sol.success, sol.message
        x = sol.x
        assert np.linalg.norm(x - X) <= 1e-6 * np.linalg.norm(X)
    pk = br.peak()
    assert pk.value >= br.records["amp_m"].max() and 12.0 < pk.f_hz < 13.5


def _fold_frequencies(br):
    """omega at the folds of a branch: the vertex of the parabola omega(s) through the three
    points around each turn of omega."""
    w, s = br.omega, br.s
    dw = np.sign(np.diff(w))
    out = []
    for i in np.flatnonzero(dw[1:] != dw[:-1]) + 1:
        c = np.polyfit(s[i - 1:i + 2] - s[i], w[i - 1:i + 2], 2)
        out.append(np.polyval(c, -c[1] / (2 * c[0])))
    return np.array(out)


def test_default_predictor_traces_a_fold_branch_as_a_dense_reference():
    """The default (Hermite) predictor passes both Duffing folds on the branch a dense
    tangent-predictor trace finds, with fewer evaluations than the tangent predictor."""
    from dataclasses import replace

    from casadi_hbm.continuation import HermitePredictor, PseudoArclength, TangentPredictor
    assert isinstance(PseudoArclength().predictor, HermitePredictor)
    res = duffing(5)
    rec = harmonic_amplitudes(res, 0, name="amp")
    p = res.system.p()
    br = trace_frf(res, p, 0.1, 0.35, records=[rec], options=QUIET)
    tan = trace_frf(res, p, 0.1, 0.35, records=[rec], options=QUIET,
                    predictor=TangentPredictor())
    dense = replace(QUIET, ds=0.01, ds_max=0.01, max_domega=0.005)
    ref = trace_frf(res, p, 0.1, 0.35, records=[rec], options=dense,
                    predictor=TangentPredictor())
    for b in (br, tan, ref):
        assert b.converged, b.message
    _invariants(br, res, p, QUIET)
    ws = br.meta["omega_scale"]
    fb, fr = _fold_frequencies(br), _fold_frequencies(ref)
    assert fb.size == fr.size == 2
    assert np.abs(fb - fr).max() / ws < 2e-4
    # every point lies on the reference curve (its polyline, in omega / range and amplitude /
    # peak): the same branch, folds included, not a jump to another one
    A = ref.records["amp"][:, 1].max()
    P = np.column_stack([br.omega / ws, br.records["amp"][:, 1] / A])
    Q = np.column_stack([ref.omega / ws, ref.records["amp"][:, 1] / A])
    a, d = Q[:-1], np.diff(Q, axis=0)
    t = np.clip(np.einsum("ijk,jk->ij", P[:, None] - a[None], d) / np.einsum("jk,jk->j", d, d),
                0, 1)
    dist = np.linalg.norm(P[:, None] - (a[None] + t[..., None] * d[None]), axis=2).min(axis=1)
    assert dist.max() < 1e-4
    ev = {k: b.meta["counters"]["residual_evaluations"] for k, b in (("hermite", br),
                                                                      ("tangent", tan))}
    assert ev["hermite"] < ev["tangent"], ev


def test_a_corner_steeper_on_its_far_side_is_stepped_over():
    """The Jenkins oscillator at Nh = 3, Nt = 32: at 15.956 Hz the branch's far side of a
    stick/slip corner is ~3x steeper than the near side's tangent, no corrector step converges
    and the step at fixed frequency lands farther than that tangent says; the solutions at a
    tenth and a hundredth of the step show one continuous branch, so it is taken (before: the
    trace ended there, step_too_small).  The peak is the dense scan's maximum."""
    from conftest import jenkins_oscillator
    res = ch.HBMResidual(jenkins_oscillator(), nh=3, nt=32)
    p = res.system.p()
    b = ch.trace_frf(res, p, 12.0, 20.0, options=QUIET)
    assert b.status == "completed", b.message
    pk = b.peak()
    m = ch.measure("max").bind(res)
    x, best = None, 0.0
    for f in np.linspace(15.90, 15.95, 501):
        s = ch.solve_at(res, 2 * np.pi * f, p, x0=x)
        assert s.success
        x = s.x
        best = max(best, m(s.x, 2 * np.pi * f, p))
    assert best <= pk.value * (1 + 1e-9) and pk.value <= best * (1 + 1e-4)
