"""Hill's method: the Duffing middle branch is unstable, the outer ones stable; folds found."""
import numpy as np

import casadi_hbm as ch
from casadi_hbm.stability import floquet_exponents, folds, is_stable, stability_record

from conftest import QUIET, duffing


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
