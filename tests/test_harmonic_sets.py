"""Harmonic sets (HarmonicLayout(harmonics=...)): a set gives the same answer as the full list
0..Nh when the harmonics it drops are zero, in the cyclic and the full model, the residual, the
condensation and the records."""
import json
from pathlib import Path

import numpy as np
import pytest
from conftest import QUIET, jenkins_oscillator, run_cli

import casadi_hbm as ch
from casadi_hbm.harmonics import HarmonicLayout, transfer
from casadi_hbm.residual_cache import cached_residual
from casadi_hbm.solve import solve_at

ODD7 = (1, 3, 5, 7)


@pytest.fixture(scope="module")
def cyclic_odd(disk):
    return ch.HBMResidual(disk.system("cyclic"), nt=240, harmonics=ODD7)


def test_odd_only_equals_the_full_list_on_the_cyclic_disk(cyclic7, cyclic_odd):
    """A0 = 0 (a constant normal load), a symmetric Jenkins loop and no static force: the
    response has half-wave symmetry, its even harmonics vanish and the odd set is exact."""
    p = cyclic7.system.p(A0=0.0)
    rec = ch.harmonic_amplitudes(cyclic7, 0)
    bf = ch.trace_frf(cyclic7, p, 545, 556, options=QUIET,
                      records=[ch.max_amplitude(cyclic7, "tip"), rec])
    bo = ch.trace_frf(cyclic_odd, p, 545, 556, options=QUIET)
    assert bf.converged and bo.converged
    pf, po = bf.peak(), bo.peak()
    assert po.value == pytest.approx(pf.value, rel=1e-9)
    assert po.f_hz == pytest.approx(pf.f_hz, rel=1e-9)
    amp = bf.records["dof0_harmonics_m"]                    # columns: harmonics 0..7
    even = [h for h in cyclic7.layout.harmonics if h % 2 == 0]
    assert np.abs(amp[:, even]).max() < 1e-12 * np.abs(amp).max()
    # the odd solution is the full one without its (zero) even harmonics
    lo, hi = cyclic_odd.layout, cyclic7.layout
    np.testing.assert_allclose(transfer(po.X, lo, hi), pf.X, rtol=0,
                               atol=1e-7 * np.abs(pf.X).max())
    assert bo.metadata()["harmonics"] == list(ODD7)
    assert bf.metadata()["harmonics"] == list(range(8))


def test_odd_set_is_not_exact_with_a_fluctuating_load(cyclic7, cyclic_odd):
    """A0 > 0 at the excitation's frequency breaks the half-wave symmetry: the even harmonics
    are excited and the odd set is an approximation (the test above is not vacuous)."""
    p = cyclic7.system.p(A0=800.0)
    w = 2 * np.pi * 550.0
    sf = solve_at(cyclic7, w, p)
    assert sf.success
    amp = cyclic7.layout.amplitudes(cyclic7.reshape(sf.x)[0])
    assert amp[2] > 1e-4 * amp[1]                # (at A0 = 0: below 1e-12, above)


def test_odd_only_on_the_full_model_equals_the_cyclic_and_the_full_list(disk, full7,
                                                                         cyclic_odd):
    full_odd = ch.HBMResidual(disk.system("full"), nt=240, harmonics=ODD7)
    assert full_odd.nx == 120 * 8
    p = full7.system.p(A0=0.0)
    for f_hz in (548.0, 550.3):
        w = 2 * np.pi * f_hz
        so, sf = solve_at(full_odd, w, p), solve_at(full7, w, p)
        sc = solve_at(cyclic_odd, w, cyclic_odd.system.p(A0=0.0))
        assert so.success and sf.success and sc.success
        scale = np.abs(sf.x).max()
        np.testing.assert_allclose(transfer(so.x, full_odd.layout, full7.layout), sf.x,
                                   rtol=0, atol=1e-8 * scale)
        # the cyclic reduction of the set, expanded: the full model's solution of the set
        np.testing.assert_allclose(disk.expand_cyclic(sc.x, ODD7), so.x, rtol=0,
                                   atol=1e-8 * scale)


@pytest.mark.parametrize("hs", [ODD7, (0, 1, 2, 3, 9, 10, 11), (1, 4, 5, 17)])
def test_cyclic_reduction_of_a_set_equals_the_full_model(disk, hs):
    """Harmonic h of the sector on nodal diameter h*EO mod Nb: the full residual at the expanded
    motion is the expanded cyclic residual, for any set (EO = 3: h = 5 on ND 15, h = 17 on ND
    51 mod 30 = 21, folded to 9).  Nt = 40, a multiple of Nb/gcd(Nb, EO) = 10, so both sample
    the friction law at the same instants (bladed_disk.py)."""
    disk = disk.with_(engine_order=3)
    nt = 40
    cyc = ch.HBMResidual(disk.system("cyclic"), nt=nt, harmonics=hs)
    full = ch.HBMResidual(disk.system("full"), nt=nt, harmonics=hs)
    rng = np.random.default_rng(7)
    Xc = rng.standard_normal(cyc.nx) * 2e-5
    for N0, A0 in ((1100.0, 0.0), (600.0, 400.0)):
        pc, pf = cyc.system.p(N0=N0, A0=A0), full.system.p(N0=N0, A0=A0)
        w = 2 * np.pi * 549.5
        Rc = cyc.residual(Xc, w, pc)
        Rf = full.residual(disk.expand_cyclic(Xc, hs), w, pf)
        assert np.abs(Rf - disk.expand_cyclic(Rc, cyc.layout)).max() < 1e-12 * np.abs(Rf).max()


def _harmonic2_oscillator():
    """The Jenkins oscillator forced at harmonic 2 only: the response holds harmonics 2, 6, 10,
    ... (period T/2, antisymmetric over T/4); 0, 1, 3, 4, 5 and 7 are exactly zero."""
    s = jenkins_oscillator()
    return ch.MechanicalSystem(M=s.M, C=s.C, K=s.K, contacts=s.contacts, params=s.params,
                               forcing=[ch.Forcing(harmonic=2, cos_amp=np.array([1.0]),
                                                   scale="E0")])


def test_a_set_with_a_gap_where_the_gap_is_zero():
    system = _harmonic2_oscillator()
    full = ch.HBMResidual(system, nh=7, nt=128)
    gap = ch.HBMResidual(system, nt=128, harmonics=(0, 1, 2, 3, 6, 7))      # no 4, 5
    p = system.p()
    for f_hz in (5.0, 8.0, 12.0):                  # h w around the first resonance, 15.9 Hz
        w = 2 * np.pi * f_hz
        sf, sg = solve_at(full, w, p), solve_at(gap, w, p)
        assert sf.success and sg.success
        amp = full.layout.amplitudes(sf.x)
        assert amp[6] > 1e-4 * amp[2]              # the band harmonic carries something
        assert max(amp[h] for h in (0, 1, 3, 4, 5, 7)) < 1e-12 * amp[2]
        np.testing.assert_allclose(transfer(sg.x, gap.layout, full.layout), sf.x, rtol=0,
                                   atol=1e-9 * np.abs(sf.x).max())
        # and the full list's solution, restricted to the set, solves the set's residual
        Rg = gap.residual(transfer(sf.x, full.layout, gap.layout), w, p)
        assert np.abs(Rg).max() < 1e-9 * np.abs(gap.excitation(p)).max()


def test_condensed_residual_of_a_set(chain_res):
    """The condensation per kept harmonic (h w in the receptance) gives the set's solution."""
    sysm = chain_res.system
    res = ch.HBMResidual(sysm, nt=128, harmonics=(1, 3, 5, 7))
    cond = ch.CondensedResidual(res)
    assert cond.nx == 2 * res.layout.ncoef
    p = sysm.p()
    w = 2 * np.pi * 0.15
    sx, sz = solve_at(res, w, p), solve_at(cond, w, p)
    assert sx.success and sz.success
    X = cond.expand(sz.x, w, p)
    np.testing.assert_allclose(X, sx.x, rtol=0, atol=1e-8 * np.abs(sx.x).max())
    assert np.abs(res.residual(X, w, p)).max() < 1e-8 * np.abs(res.excitation(p)).max()
    np.testing.assert_allclose(cond.reduce(X), sz.x, rtol=0, atol=1e-12 * np.abs(sz.x).max())


def test_records_name_their_harmonics(cyclic_odd, tmp_path):
    p = cyclic_odd.system.p()
    rec = ch.harmonic_amplitudes(cyclic_odd, 0)
    assert rec.columns == ("1", "3", "5", "7")
    br = ch.trace_frf(cyclic_odd, p, 549, 551, options=QUIET,
                      records=[ch.max_amplitude(cyclic_odd, "tip"), rec,
                               ch.measure("harmonic", group="tip", k=3).bind(cyclic_odd)])
    assert br.records["dof0_harmonics_m"].shape == (br.n_points, 4)
    cols = br.csv_columns()
    for j, h in enumerate(ODD7):
        np.testing.assert_array_equal(cols[f"dof0_harmonics_m_{h}"],
                                      br.records["dof0_harmonics_m"][:, j])
    assert "dof0_harmonics_m_0" not in cols
    # the third harmonic's measure reads the harmonic 3 columns of the layout
    Xtip = cyclic_odd.reshape(br.X[-1])[0]
    assert br.records["tip_h3_amp_m"][-1] == pytest.approx(
        np.linalg.norm(Xtip[cyclic_odd.layout.columns(3)]))
    side = br.to_csv(tmp_path / "b.csv")
    assert json.loads(Path(side).read_text())["harmonics"] == list(ODD7)
    header = (tmp_path / "b.csv").read_text().splitlines()[0].split(",")
    assert [c for c in header if c.startswith("dof0_harmonics_m_")] == [
        f"dof0_harmonics_m_{h}" for h in ODD7]
    with pytest.raises(ValueError, match="k = 2 is not one of the residual's harmonics 1,3,5,7"):
        ch.measure("harmonic", group="tip", k=2).bind(cyclic_odd)


def test_a_forced_harmonic_outside_the_set_is_an_error(disk):
    with pytest.raises(ValueError, match=r"forcing\[0\].harmonic = 1 .*harmonics 0,2-3"):
        ch.HBMResidual(disk.system("cyclic"), nt=64, harmonics=(0, 2, 3))
    with pytest.raises(ValueError, match=r"forcing\[0\].harmonic = 2 .*\[0, 1\]"):
        ch.HBMResidual(_harmonic2_oscillator(), nh=1, nt=64)


def test_residual_api_of_a_set(disk):
    sysm = disk.system("cyclic")
    res = ch.HBMResidual(sysm, nt=64, harmonics=[5, 1, 3])
    assert res.layout.harmonics == (1, 3, 5) and res.layout.nh == 5 and res.nx == 4 * 6
    assert ch.HBMResidual(sysm, nh=5, nt=64, harmonics=(1, 3, 5)).layout == res.layout
    with pytest.raises(ValueError, match="largest harmonic"):
        ch.HBMResidual(sysm, nh=7, nt=64, harmonics=(1, 3, 5))
    with pytest.raises(ValueError, match=r"nt = 10 .*2\*max\(harmonics\)\+1 = 11"):
        ch.HBMResidual(sysm, nt=10, harmonics=(1, 3, 5))
    assert ch.HBMResidual(sysm, nt=64).layout == HarmonicLayout(7, 64)     # default Nh = 7


def test_cached_residual_keys_the_set(disk):
    a, _ = cached_residual(disk, "cyclic", 3, 64)
    b, t = cached_residual(disk, "cyclic", nt=64, harmonics=(0, 1, 2, 3))
    assert b is a and t == 0.0                   # 0..3 given either way: one residual
    c, _ = cached_residual(disk, "cyclic", nt=64, harmonics=(1, 3))
    assert c is not a and c.layout.harmonics == (1, 3)
    assert cached_residual(disk, "cyclic", nt=64, harmonics=(3, 1))[0] is c


def test_time_state_of_a_set_equals_the_full_list():
    """hbm_state of the set's coefficients = hbm_state of the same motion in 0..Nh."""
    from casadi_hbm.timesim import hbm_state
    system = jenkins_oscillator()
    odd, full = HarmonicLayout(nt=64, harmonics=(1, 3)), HarmonicLayout(3, 64)
    X = np.array([2e-4, -1e-4, 3e-5, 1e-5])
    a = hbm_state(system, X, 100.0, system.p(), harmonics=odd.harmonics)
    b = hbm_state(system, transfer(X, odd, full), 100.0, system.p())
    np.testing.assert_allclose(a.x, b.x, atol=1e-18)
    np.testing.assert_allclose(a.v, b.v, atol=1e-15)
    np.testing.assert_allclose(a.f, b.f, atol=1e-12)
    with pytest.raises(ValueError, match="4 coefficients"):
        hbm_state(system, X[:3], 100.0, system.p(), harmonics=(1, 3))


def test_odd_set_against_the_time_integration():
    """The odd set's HBM answer seeds and matches the time integration as the full list's does
    (the Jenkins oscillator at A0 = 0 below and at its stick-slip resonance)."""
    system = jenkins_oscillator()
    full = ch.HBMResidual(system, nh=7, nt=128)
    odd = ch.HBMResidual(system, nt=128, harmonics=ODD7)
    p = system.p()
    rf = ch.compare(system, full, p, [14.0, 16.0], group=[0])
    ro = ch.compare(system, odd, p, [14.0, 16.0], group=[0])
    for a, b in zip(rf, ro):
        assert b["time_status"] == "steady"
        assert b["hbm_amp_m"] == pytest.approx(a["hbm_amp_m"], rel=1e-10)
        assert b["time_amp_m"] == pytest.approx(a["time_amp_m"], rel=1e-8)
        assert abs(b["rel_err"]) < 5e-3               # Nh = 7 against the time integration


def test_stability_of_an_odd_set_equals_the_full_list():
    """Duffing's cubic spring is odd: the odd set is exact, and Hill's exponents (stable below
    the first fold, unstable between the folds) are those of the full list."""
    from conftest import duffing
    full = duffing(7)
    odd = ch.HBMResidual(full.system, nt=full.layout.nt, harmonics=ODD7)
    p = full.system.p()
    bf, bo = (ch.trace_frf(r, p, 0.1, 0.35, options=QUIET, records=[ch.measure("max").bind(r)])
              for r in (full, odd))
    assert bo.peak().value == pytest.approx(bf.peak().value, rel=1e-9)
    assert ch.folds(bo) == ch.folds(bf) and len(ch.folds(bo)) == 2
    k1, k2 = ch.folds(bo)
    for i, unstable in ((k1 - 3, False), ((k1 + k2) // 2, True), (k2 + 3, False)):
        lo = ch.floquet_exponents(odd, bo.X[i], bo.omega[i], p)
        lf = ch.floquet_exponents(full, transfer(bo.X[i], odd.layout, full.layout),
                                  bo.omega[i], p)
        np.testing.assert_allclose(np.sort(lo.real), np.sort(lf.real), rtol=1e-8, atol=1e-12)
        assert (lo.real.max() > 1e-9 * bo.omega[i]) == unstable


@pytest.mark.slow
def test_odd_only_peak_of_the_full_model(disk, full7):
    """The full 120-DOF disk traced with the odd harmonics: the peak of the full list."""
    full_odd = ch.HBMResidual(disk.system("full"), nt=240, harmonics=ODD7)
    p = full7.system.p(A0=0.0)
    bf = ch.trace_frf(full7, p, 545, 556, options=QUIET)
    bo = ch.trace_frf(full_odd, p, 545, 556, options=QUIET)
    assert bf.converged and bo.converged
    pf, po = bf.peak(), bo.peak()
    assert po.value == pytest.approx(pf.value, rel=1e-9)
    assert po.f_hz == pytest.approx(pf.f_hz, rel=1e-9)


def test_cli_frf_harmonics_flag(tmp_path):
    """frf --harmonics odd:7 at A0 = 0 gives the peak of 0..7 on half the unknowns; a bad set or
    a set beside --nh is one line naming the flag, exit status 2."""
    odd = json.loads(run_cli(["frf", "--harmonics", "odd:7", "--json", "--no-estimate"],
                             tmp_path).stdout)
    full = json.loads(run_cli(["frf", "--json", "--no-estimate"], tmp_path).stdout)
    assert odd["harmonics"] == [1, 3, 5, 7] and full["harmonics"] == list(range(8))
    assert odd["unknowns"] == 32 and full["unknowns"] == 60 and odd["nt"] == full["nt"]
    assert odd["peak_amp_m"] == pytest.approx(full["peak_amp_m"], rel=1e-9)
    for argv, word in ((["--harmonics", "2-1"], "--harmonics"),
                       (["--harmonics", "odd:7", "--nh", "7"], "--harmonics"),
                       (["--harmonics", "odd:7", "--nh", "auto"], "--harmonics")):
        p = run_cli(["frf", *argv], tmp_path)
        assert p.returncode == 2 and word in p.stderr and len(p.stderr.splitlines()) == 1
