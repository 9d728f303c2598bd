"""Hill's method: the Duffing middle branch is unstable, the outer ones stable; folds found."""
import numpy as np
import pytest

import casadi_hbm as ch
from casadi_hbm.stability import floquet_exponents, folds, is_stable, stability_record

from conftest import C_, F_, K3, K_, M_, QUIET, duffing


def test_duffing_stability_changes_exactly_at_the_folds():
    res = duffing(3, nt=32)
    rec = ch.harmonic_amplitudes(res, 0, name="amp")
    b = ch.trace_frf(res, res.system.p(), 0.1, 0.35, records=[rec, stability_record(res)],
                     options=QUIET)
    assert b.converged
    fo = folds(b)
    assert len(fo) == 2
    st = is_stable(b)
    assert st[:fo[0] - 1].all() and st[fo[1] + 2:].all()
    assert not st[fo[0] + 1:fo[1] - 1].any()
    # the middle branch has one real positive exponent (a saddle)
    k = (fo[0] + fo[1]) // 2
    lam = floquet_exponents(res, b.X[k], b.omega[k], res.system.p())
    assert np.sum(lam.real > 0) == 1 and abs(lam[np.argmax(lam.real)].imag) < 1e-8


def test_linear_exponents_are_the_modal_ones():
    """Without nonlinearity the selected exponents are -zeta*w_n +- i*w_d of each mode, modulo
    i*omega (Floquet exponents are defined up to multiples of i*omega)."""
    K = np.array([[2.0, -1.0], [-1.0, 2.0]])
    C = 0.02 * K
    s = ch.MechanicalSystem(M=np.eye(2), C=C, K=K, forcing=[ch.Forcing(1, np.ones(2))])
    res = ch.HBMResidual(s, nh=3, nt=16)
    lam = floquet_exponents(res, np.zeros(res.nx), 1.3, s.p())
    w = np.array([1.0, np.sqrt(3.0)])
    c = 0.02 * w ** 2                                  # modal damping 2 zeta w = 0.02 w^2
    exact = np.concatenate([-c / 2 + 1j * np.sqrt(w ** 2 - c ** 2 / 4),
                            -c / 2 - 1j * np.sqrt(w ** 2 - c ** 2 / 4)])
    wrap = lambda z: z.real + 1j * ((z.imag + 0.65) % 1.3 - 0.65)   # Im into (-w/2, w/2]
    for e in exact:
        assert np.min(np.abs(wrap(lam) - wrap(e))) < 1e-10


def test_bladed_disk_resonance_is_stable(cyclic_small):
    res = cyclic_small
    b = ch.trace_frf(res, res.system.p(), 548, 552.5,
                     records=[ch.max_amplitude(res, "tip"), stability_record(res)], options=QUIET)
    assert b.converged and is_stable(b).all() and not folds(b)


def test_unstable_point_does_not_persist_in_time_integration():
    """Seeded exactly on the middle (unstable) branch, the time integration leaves it; seeded
    on a stable point at the same frequency, it stays."""
    from casadi_hbm.timesim import TimeOptions, compare
    res = duffing(3, nt=32)
    p = res.system.p()
    rec = ch.harmonic_amplitudes(res, 0, name="amp")
    b = ch.trace_frf(res, p, 0.1, 0.35, records=[rec, stability_record(res)], options=QUIET)
    fo = folds(b)
    st = is_stable(b)
    k = (fo[0] + fo[1]) // 2
    assert not st[k]
    f = b.freq_hz[k]
    stable = [i for i in range(b.n_points) if st[i] and abs(b.freq_hz[i] - f) < 2e-3 and i < fo[0]]
    opts = TimeOptions(steps_per_period=256, tol=1e-9, max_periods=3000)
    rows = compare(res.system, res, p, [b.freq_hz[k], b.freq_hz[stable[-1]]], group=[0],
                   options=opts, x0=np.array([b.X[k], b.X[stable[-1]]]))
    assert abs(rows[0]["rel_err"]) > 0.05          # left the unstable solution
    assert abs(rows[1]["rel_err"]) < 1e-3          # the stable one persists


# -- the sparse shift-invert method against the dense one ---------------------------------------
from casadi_hbm.bladed_disk import BladedDisk  # noqa: E402
from casadi_hbm.stability import (EVENT_KINDS, hill_exponents, stability_events)  # noqa: E402


def _duffing_branch():
    res = duffing(7, nt=64)
    rec = ch.harmonic_amplitudes(res, 0, name="amp")
    b = ch.trace_frf(res, res.system.p(), 0.1, 0.35, records=[rec, stability_record(res)],
                     options=QUIET)
    assert b.converged and len(folds(b)) == 2
    return res, b


def _agree(res, X, w, p, k=8):
    d = hill_exponents(res, X, w, p, method="dense")
    s = hill_exponents(res, X, w, p, method="sparse", k=k, lti=False)   # the covering itself
    assert s.converged and s.method == "sparse" and s.n_shifts >= 1, s.message
    # the default (stuck points exactly from the modal problems) agrees as well
    s2 = hill_exponents(res, X, w, p, method="sparse", k=k)
    assert s2.converged and abs(s2.max_real - d.max_real) <= 1e-7 * w, (s2.method, s2.max_real)
    # the dense selection (2 ndof smallest |Im|) and the covered band give the same largest
    # real part, and the same critical exponent
    assert abs(s.max_real - d.max_real) <= 1e-7 * w, (s.max_real, d.max_real)
    assert abs(s.critical - d.critical) <= 1e-6 * w
    # every exponent the sparse method returns in its band is one of the dense ones
    band = s.exponents[s.exponents.real >= s.max_real - 1e-9 * w]
    for z in band:
        assert np.min(np.abs(d.exponents - z)) <= 1e-6 * w
    return d, s


def test_sparse_equals_dense_along_the_duffing_branch_stable_and_unstable():
    """Every point of the branch through both folds: the stable outer parts and the unstable
    middle (a real exponent > 0) give the same largest real part both ways."""
    res, b = _duffing_branch()
    p = res.system.p()
    fo = folds(b)
    signs = set()
    for i in range(0, b.n_points, 3):
        d, s = _agree(res, b.X[i], b.omega[i], p, k=4)
        signs.add(bool(s.max_real > 0))
    assert signs == {True, False}                  # both stable and unstable points compared
    k = (fo[0] + fo[1]) // 2
    _, s = _agree(res, b.X[k], b.omega[k], p, k=4)
    assert s.max_real > 0 and abs(s.critical.imag) < 1e-8 * b.omega[k]


def test_sparse_equals_dense_on_the_cyclic_sector_in_stick_slip(cyclic7):
    """The one-sector model through its friction-damped resonance: stuck (very stiff root-disk
    modes) and stick-slip points."""
    res = cyclic7
    p = res.system.p()
    b = ch.trace_frf(res, p, 548, 553, options=QUIET)
    assert b.converged
    idx = sorted({0, b.n_points // 3, int(np.argmax(b.records["tip_amp_m"])), b.n_points - 1})
    for i in idx:
        _agree(res, b.X[i], b.omega[i], p)


def test_sparse_equals_dense_on_a_few_sector_full_model():
    """A 4-sector full disk (16 DOF, 240 unknowns at Nh = 7): the double modes of the cyclic
    symmetry, stuck and slipping points."""
    disk = BladedDisk(n_sectors=4)
    res = ch.HBMResidual(disk.system("full"), nh=7, nt=240)
    p = res.system.p()
    lo, hi = 540.0, 560.0
    b = ch.trace_frf(res, p, lo, hi, options=QUIET)
    assert b.converged
    for i in sorted({0, int(np.argmax(b.records["tip_amp_m"])), b.n_points - 1}):
        _agree(res, b.X[i], b.omega[i], p)


def test_sparse_reports_when_it_did_not_cover_the_band(cyclic7):
    """Too few shifts: converged False and NaN, never a number that may be wrong; the record
    is NaN there and is_stable says "not known to be stable"."""
    res = cyclic7
    p = res.system.p()
    X = np.zeros(res.nx)
    w = 2 * np.pi * 550.0
    s = hill_exponents(res, X, w, p, method="sparse", k=2, max_shifts=1, lti=False)
    assert not s.converged and np.isnan(s.max_real) and "did not cover" in s.message
    full = hill_exponents(res, X, w, p, method="sparse", k=2, lti=False)
    assert full.converged and full.n_shifts > 1


def test_stability_events_of_the_duffing_branch_are_its_two_folds():
    """Two folds, no other event; each fold frequency is the turning point of the curve: it
    lies beyond the frequencies of the three points around the turn, and it matches the fold
    of the single-harmonic Duffing relation
    [(K - M w^2) a + 3/4 K3 a^3]^2 + (C w a)^2 = F^2 (where d w / d a = 0) for Nh = 1."""
    res, b = _duffing_branch()
    ev = stability_events(b)
    fo = folds(b)
    assert [e.kind for e in ev] == ["fold", "fold"] and [e.index for e in ev] == fo
    assert all(e.kind in EVENT_KINDS for e in ev)
    for e in ev:
        f3 = b.freq_hz[e.index - 1:e.index + 2]
        turn_up = b.freq_hz[e.index] > b.freq_hz[e.index - 1]
        assert (e.f_hz >= f3.max() - 1e-12) if turn_up else (e.f_hz <= f3.min() + 1e-12)
    st = is_stable(b)                                # the stability changes at the folds
    for i in fo:
        assert st[i - 2] != st[i + 2]
    # Nh = 1 against the analytic relation
    from scipy.optimize import fsolve
    r1 = duffing(1, nt=16)
    b1 = ch.trace_frf(r1, r1.system.p(), 0.1, 0.35, records=[stability_record(r1)],
                      options=QUIET)
    ev1 = stability_events(b1)
    assert [e.kind for e in ev1] == ["fold", "fold"]

    def G(z):
        a, w = z
        g = ((K_ - M_ * w ** 2) * a + 0.75 * K3 * a ** 3) ** 2 + (C_ * w * a) ** 2 - F_ ** 2
        da = 2 * ((K_ - M_ * w ** 2) * a + 0.75 * K3 * a ** 3) * (K_ - M_ * w ** 2
                                                                 + 2.25 * K3 * a ** 2) \
            + 2 * (C_ * w) ** 2 * a
        return [g, da]

    for e in ev1:
        X = b1.X[e.index]
        a0 = float(np.hypot(X[1], X[2]))
        a, w = fsolve(G, [a0, 2 * np.pi * e.f_hz], xtol=1e-13)
        assert abs(e.f_hz - w / (2 * np.pi)) < 2e-4 * e.f_hz


def test_stability_events_of_a_stable_resonance_are_none(cyclic_small):
    res = cyclic_small
    b = ch.trace_frf(res, res.system.p(), 548, 552.5,
                     records=[ch.max_amplitude(res, "tip"), stability_record(res)], options=QUIET)
    assert stability_events(b) == []
    with __import__("pytest").raises(ValueError, match="method"):
        stability_events(b, method="qr")


def test_interrupting_the_stability_record_keeps_the_points(full_small):
    """A SIGINT that arrives while the sparse stability record of the 3rd point computes (the
    full disk, 840 unknowns: sparse) ends the trace within a second with TraceInterrupted;
    its branch keeps the points before, their records complete.  The signal is also noted as
    the command line's handler notes it (casadi_hbm._interrupts): the shift-invert loop stops
    on a noted signal even if CasADi swallowed the KeyboardInterrupt in an evaluation."""
    import os
    import signal
    import threading
    import time
    from casadi_hbm import _interrupts
    from casadi_hbm.continuation import TraceInterrupted
    from casadi_hbm.records import Record

    res = full_small
    p = res.system.p()
    sent = {}

    def trigger(X, omega, q):
        sent.setdefault("calls", 0)
        sent["calls"] += 1
        if sent["calls"] == 3:       # the 3rd point: signal while its stability record runs
            def fire():
                sent["t"] = time.perf_counter()
                _interrupts.note(signal.SIGINT)
                os.kill(os.getpid(), signal.SIGINT)
            threading.Timer(0.05, fire).start()
        return 0.0

    # the shift-invert covering at every point (lti=False: these stuck points would otherwise
    # take milliseconds, over before the signal comes)
    stab = stability_record(res, lti=False)
    assert res.nx > ch.stability.DENSE_MAX                         # the sparse method
    recs = [ch.max_amplitude(res, "tip"), Record("trigger", trigger), stab]
    try:
        with __import__("pytest").raises(TraceInterrupted) as exc:
            ch.trace_frf(res, p, 545, 556, records=recs, options=QUIET)
            time.sleep(5)             # (not reached: the signal comes during the trace)
        t_caught = time.perf_counter()
    finally:
        _interrupts.clear()
    br = exc.value.branch
    assert br.status == "interrupted" and br.n_points in (2, 3)
    assert t_caught - sent["t"] < 2.0
    for name in ("tip_amp_m", "trigger", "max_real_floquet"):
        assert len(br.records[name]) == br.n_points
    assert np.all(np.isfinite(br.records["max_real_floquet"]))


def test_frf_stability_json_reports_events(tmp_path):
    """The installed command: ``frf --stability --json`` has the events (here none: the
    friction-damped resonance is stable) and the count of points without converged
    exponents."""
    import json
    from conftest import run_cli
    args = ["frf", "--nh", "3", "--nt", "64", "--fmin", "548", "--fmax", "553", "--stability"]
    j = run_cli(args + ["--json"], tmp_path)
    assert j.returncode == 0, j.stderr
    out = json.loads(j.stdout)
    assert out["stability_events"] == [] and out["n_stability_unknown"] == 0
    assert out["n_unstable"] == 0 and out["folds_hz"] == []


@__import__("pytest").mark.slow
def test_frf_full_model_stability_finishes(tmp_path):
    """The issue's case on a shorter range: the full 120-DOF disk with --stability (sparse
    exponents at every point) finishes, every point's exponents converged and stable."""
    import json
    from conftest import run_cli
    j = run_cli(["frf", "--model", "full", "--nh", "3", "--nt", "60", "--fmin", "549",
                 "--fmax", "551", "--stability", "--json"], tmp_path, timeout=1200)
    assert j.returncode == 0, j.stderr
    out = json.loads(j.stdout)
    assert out["converged"] and out["n_stability_unknown"] == 0 and out["n_unstable"] == 0
    assert out["stability_events"] == []


@__import__("pytest").mark.slow
def test_sparse_equals_dense_at_nh31_where_the_stuck_modes_have_strip_copies():
    """At Nh = 31 the stuck root-disk modes (8.5-15 kHz, harmonics up to ~28) have copies in
    the strip, interleaved with the soft modes': the same largest real part both ways, from
    the stuck ends of the range through the stick-slip resonance."""
    disk = BladedDisk()
    res = ch.HBMResidual(disk.system("cyclic"), nh=31, nt=1024)
    p = res.system.p()
    b = ch.trace_frf(res, p, 548, 556, options=QUIET)
    assert b.converged
    for i in sorted({0, int(np.argmax(b.records["tip_amp_m"])), b.n_points - 1}):
        _agree(res, b.X[i], b.omega[i], p)


# -- time-invariant points exactly, and the tracked record (issue 14) -------------------------
from casadi_hbm.stability import hill_eigenvalues, is_time_invariant, lti_spectrum  # noqa: E402


def _jac(res, X, w, p):
    _, J, _ = res.evaluate(np.asarray(X, float), float(w), np.asarray(p, float))
    return J


def _strip_of_dense(res, J, w):
    """Every Hill eigenvalue of the dense companion matrix (built here from the public
    hill_matrices) in the strip |Im| <= w/2, sorted."""
    import scipy.linalg as sla
    from casadi_hbm.stability import hill_matrices
    J = J.toarray() if hasattr(J, "toarray") else np.asarray(J)
    D2, D1 = hill_matrices(res, w)
    n = J.shape[0]
    A = np.zeros((2 * n, 2 * n))
    A[:n, n:] = np.eye(n)
    A[n:, :n] = -np.linalg.solve(D2, J)
    A[n:, n:] = -np.linalg.solve(D2, D1)
    lam = sla.eigvals(A)
    return np.sort_complex(lam[np.abs(lam.imag) <= w / 2 * (1 + 1e-9)])


def test_time_invariant_points_give_every_exponent_of_the_strip_exactly(cyclic7):
    """Stuck contacts (X = 0: the whole period in stick) make the linearisation time
    invariant: every Hill exponent of the strip from the per-harmonic modal problems equals the
    dense eigenproblem's, for the full 4-sector disk (240 unknowns) and for the cyclic sector
    (its disk coupling differs per harmonic); a stick-slip point is not time invariant."""
    for res in (ch.HBMResidual(BladedDisk(n_sectors=4).system("full"), nh=7, nt=240), cyclic7):
        p = res.system.p()
        for f in (545.0, 551.0):
            w = 2 * np.pi * f
            J = _jac(res, np.zeros(res.nx), w, p)
            assert is_time_invariant(res, J)
            a = lti_spectrum(res, J, w)
            d = _strip_of_dense(res, J, w)
            assert a.method == "lti" and a.converged and a.exponents.size == d.size
            assert np.max(np.abs(np.sort_complex(a.exponents) - d)) <= 1e-8 * w
            s = hill_exponents(res, np.zeros(res.nx), w, p, method="sparse")
            assert s.method == "lti" and s.max_real == a.max_real
            assert abs(a.max_real - hill_exponents(res, np.zeros(res.nx), w, p,
                                                   method="dense").max_real) <= 1e-9 * w
    res = cyclic7
    p = res.system.p()
    b = ch.trace_frf(res, p, 548, 553, options=QUIET)
    k = int(np.argmax(b.records["tip_amp_m"]))
    assert not is_time_invariant(res, _jac(res, b.X[k], b.omega[k], p))


def _compare_tracked(res, b, p, rec):
    """The tracked record's values along a branch against the dense eigenproblem at every
    point: the same verdict, the same largest real part of the strip |Im| <= omega/2 (the
    sparse methods' criterion; at stick-slip points of the 4-sector disk the dense selection of
    the 2 ndof smallest |Im| differs from it by up to 1.7 1/s, both stable: its extra
    eigenvalues just above omega/2 stand in for the stuck root-disk modes, which have no copy
    in the strip at Nh = 7, module docstring)."""
    tr = np.array([rec(b.X[i], b.omega[i], p) for i in range(b.n_points)])
    de = np.array([_strip_of_dense(res, _jac(res, b.X[i], b.omega[i], p), b.omega[i]).real.max()
                   for i in range(b.n_points)])
    tol = 1e-9 * b.omega
    assert np.array_equal(tr < tol, de < tol)
    assert np.max(np.abs(tr - de) / b.omega) <= 1e-7, np.max(np.abs(tr - de) / b.omega)
    return tr, de


def test_tracked_record_equals_dense_through_the_duffing_folds():
    """The tracked sparse record (Nh = 15: 31 unknowns, sparse forced) along the Duffing branch
    through both folds: the same verdict and largest real part as the dense eigenproblem at
    every point, points were followed (not all covered), the folds' det J sign changes forced
    new coverings, and the events are the two folds at the same frequencies."""
    res = duffing(15, nt=64)
    p = res.system.p()
    rec = stability_record(res, method="sparse", track=True)
    b = ch.trace_frf(res, p, 0.1, 0.35, records=[ch.harmonic_amplitudes(res, 0, name="amp"),
                                                   rec], options=QUIET)
    assert b.converged and len(folds(b)) == 2
    assert rec.counts["tracked"] > 0 and rec.counts["full"] >= 3
    _compare_tracked(res, b, p, stability_record(res, method="sparse", track=True))
    bd = ch.trace_frf(res, p, 0.1, 0.35, records=[ch.harmonic_amplitudes(res, 0, name="amp"),
                                                    stability_record(res, method="dense")],
                      options=QUIET)
    ev, evd = stability_events(b), stability_events(bd)
    assert [e.kind for e in ev] == [e.kind for e in evd] == ["fold", "fold"]
    assert np.allclose([e.f_hz for e in ev], [e.f_hz for e in evd], rtol=1e-12)


@__import__("pytest").mark.slow
def test_tracked_record_equals_dense_on_a_few_sector_full_model():
    """The 4-sector full disk at Nh = 7 (240 unknowns: sparse) through its friction-damped
    nodal-diameter-1 resonance (586 Hz bonded): stuck points exactly (time invariant),
    stick-slip points covered or followed; at every point the dense eigenproblem's verdict and
    largest real part."""
    res = ch.HBMResidual(BladedDisk(n_sectors=4).system("full"), nh=7, nt=240)
    p = res.system.p()
    b = ch.trace_frf(res, p, 578, 592, options=QUIET)
    assert b.converged
    rec = stability_record(res, track=True)
    tr, de = _compare_tracked(res, b, p, rec)
    assert rec.counts["lti"] > 0 and rec.counts["full"] > 0 and rec.counts["tracked"] > 0
    assert rec.counts["lti"] + rec.counts["full"] + rec.counts["tracked"] == b.n_points


def test_tracked_record_equals_dense_on_the_cyclic_sector(cyclic7):
    """The one-sector model (60 unknowns, the sparse method forced) through its stick-slip
    resonance: at every point the dense eigenproblem's verdict and largest real part."""
    res = cyclic7
    p = res.system.p()
    b = ch.trace_frf(res, p, 548, 553, options=QUIET)
    rec = stability_record(res, method="sparse", track=True)
    _compare_tracked(res, b, p, rec)
    assert rec.counts["lti"] > 0 and rec.counts["full"] > 0 and rec.counts["tracked"] > 0


def test_default_record_is_not_fooled_by_a_double_real_pair_crossing_zero():
    """Two identical friction-stabilised oscillators with negative damping and a linear mode
    (a review's counter-example to the tracked record): along a converged trace a double real
    pair crosses 0 together, which leaves sign(det J) unchanged, while the followed linear
    exponent never drifts.  The default record (a covering at every stick-slip point) gives the
    dense strip's verdict at every point, and some points are unstable."""
    wn = [130.0, 131, 129, 132, 128]
    n = 2 + len(wn)
    I = np.eye(n)
    s = ch.MechanicalSystem(M=I, C=np.diag([-0.4, -0.4, 1.0] + [6.0] * (len(wn) - 1)),
                            K=np.diag([1e4, 1e4] + [x * x for x in wn]),
                            contacts=[ch.Contact(b=I[0], kx=5e4, mu=10.0, n0=1.0),
                                      ch.Contact(b=I[1], kx=5e4, mu=10.0, n0=1.0)],
                            forcing=[ch.Forcing(1, I[0] + I[1], scale="E0")],
                            params={"E0": 1.0})
    res = ch.HBMResidual(s, nh=3, nt=64)
    p = s.p(E0=12.0)
    rec = stability_record(res, name="rec", method="sparse")
    b = ch.trace_frf(res, p, 15.0, 20.0, records=[rec],
                     options=ch.ContinuationOptions(progress=False))
    assert b.converged and rec.counts["tracked"] == 0
    got = np.asarray(b.records["rec"])
    ref = []
    for X, w in zip(b.X, b.omega):
        lam = hill_eigenvalues(res, X, w, p)
        ref.append(lam[np.abs(lam.imag) <= w / 2 * (1 + 1e-9)].real.max())
    ref = np.array(ref)
    assert np.all((got < 0) == (ref < 0))
    assert np.allclose(got, ref, rtol=1e-6, atol=1e-6)
    assert (ref > 0).sum() > 5 and (ref < 0).sum() > 5


def test_the_stability_record_is_never_the_default_measure():
    """records=[stability_record(res)] alone: peak() does not maximise the Floquet exponent
    (a user's trap: 90 s of peak refinement on the wrong quantity); with a response measure
    beside it, that one is the default."""
    from conftest import QUIET, jenkins_oscillator
    res = ch.HBMResidual(jenkins_oscillator(), nh=5, nt=64)
    p = res.system.p()
    b = ch.trace_frf(res, p, 12.0, 20.0, records=[stability_record(res)], options=QUIET)
    assert b.status == "completed" and b.default_measure is None
    with pytest.raises(ValueError, match="the branch has no scalar measure"):
        b.peak()
    b2 = ch.trace_frf(res, p, 12.0, 20.0, records=[stability_record(res),
                                                   ch.measure("max").bind(res)], options=QUIET)
    assert b2.default_measure == "amp_m" and b2.meta["not_measures"] == ["max_real_floquet"]
