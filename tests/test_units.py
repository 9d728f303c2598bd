"""One unit convention: trace_frf takes Hz (f_start_hz, f_end_hz) and refuses a range that is
plainly rad/s; Branch.f_range_hz, Peak.f_hz in Hz and omega in rad/s."""
import re

import numpy as np
import pytest

import casadi_hbm as ch
from casadi_hbm.continuation import ContinuationOptions, natural_frequencies_hz
from conftest import jenkins_oscillator

QUIET = ContinuationOptions(progress=False)


def test_natural_frequencies_are_the_linear_modes(disk):
    s = disk.system("cyclic")
    p = s.p()
    m = disk.modes()
    free, bonded = natural_frequencies_hz(s, p, 1), natural_frequencies_hz(s, p, 1, bonded=True)
    assert free[0] == pytest.approx(m["frictionless_hz"][1], rel=1e-9)
    assert bonded[0] == pytest.approx(m["bonded_hz"][1], rel=1e-9)
    one = jenkins_oscillator()
    f0 = np.sqrt(1e4) / (2 * np.pi)
    fb = np.sqrt(1e4 + 5e4) / (2 * np.pi)
    assert natural_frequencies_hz(one, one.p())[0] == pytest.approx(f0, rel=1e-12)
    assert natural_frequencies_hz(one, one.p(), bonded=True)[0] == pytest.approx(fb, rel=1e-12)


def test_rad_per_s_passed_as_hz_is_refused(cyclic_small):
    res = cyclic_small
    p = res.system.p()
    lo, hi = 2 * np.pi * 545.0, 2 * np.pi * 556.0            # rad/s values, given as Hz
    with pytest.raises(ValueError) as e:
        ch.trace_frf(res, p, lo, hi, options=QUIET)
    msg = str(e.value)
    assert "f_start_hz" in msg and "f_end_hz" in msg and "pass frequencies in Hz" in msg
    assert f"{lo:g}" in msg and "545..556 Hz" in msg and "549.1" in msg
    # the same range in Hz traces
    br = ch.trace_frf(res, p, 545.0, 556.0, options=QUIET)
    assert br.converged and br.f_range_hz == (545.0, 556.0)
    # and the check can be switched off (it is a Hz range far above every mode)
    br = ch.trace_frf(res, p, lo, lo + 1.0, options=QUIET, check_units=False)
    assert br.n_points > 0


def test_off_resonance_sweeps_are_not_refused(cyclic_small):
    res = cyclic_small
    p = res.system.p()
    for lo, hi in [(100.0, 120.0), (300.0, 400.0), (2900.0, 3000.0), (20000.0, 20100.0)]:
        ch.check_frequency_range(res, p, lo, hi)        # no error
    one = jenkins_oscillator()                          # modes 15.9 Hz (free), 39 Hz (bonded)
    r1 = ch.HBMResidual(one, nh=3, nt=64)
    br = ch.trace_frf(r1, one.p(), 1.0, 5.0, options=QUIET)      # quasi-static, below both
    assert br.converged
    ch.check_frequency_range(r1, one.p(), 60.0, 70.0)            # within a factor 2 of 39 Hz
    with pytest.raises(ValueError, match="f_start_hz"):
        ch.check_frequency_range(r1, one.p(), 2 * np.pi * 14.0, 2 * np.pi * 18.0)
    lo, hi = 2 * np.pi * 14.0, 2 * np.pi * 18.0
    cli = (rf"^--fmin, --fmax = {re.escape(f'{lo:g}, {hi:g}')}: .*in Hz \(omega / 2 pi\), "
           r"or --no-unit-check if the range is meant$")
    with pytest.raises(ValueError, match=cli):
        ch.check_frequency_range(r1, one.p(), lo, hi, names=("--fmin", "--fmax"))


def test_wide_high_and_rigid_body_sweeps_pass():
    """A wide sweep above every mode and a structure held only by its friction contact (a
    rigid-body mode while frictionless) are not mistaken for rad/s."""
    w = 2 * np.pi * 10.0
    one = ch.MechanicalSystem(M=np.eye(1), C=0.01 * w * np.eye(1), K=w ** 2 * np.eye(1),
                              contacts=[ch.Contact(b=np.ones(1), kx=0.5 * w ** 2, mu=1.0, n0=1.0)],
                              forcing=[ch.Forcing(1, np.ones(1))])
    ch.check_frequency_range(ch.HBMResidual(one, nh=3, nt=32), one.p(), 30.0, 80.0)
    held = ch.MechanicalSystem(M=np.eye(1), C=np.zeros((1, 1)), K=np.zeros((1, 1)),
                               contacts=[ch.Contact(b=np.ones(1), kx=w ** 2, mu=1.0, n0=1.0)],
                               forcing=[ch.Forcing(1, np.ones(1))])
    ch.check_frequency_range(ch.HBMResidual(held, nh=3, nt=32), held.p(), 30.0, 50.0)


def test_cli_refuses_rad_per_s_and_no_unit_check_traces(tmp_path):
    import shutil
    import subprocess
    lo, hi = (f"{2 * np.pi * f:.1f}" for f in (545.0, 556.0))
    cmd = [shutil.which("casadi-hbm"), "frf", "--fmin", lo, "--fmax", hi, "--nh", "1",
           "--nt", "32", "--json"]
    p = subprocess.run(cmd, cwd=tmp_path, capture_output=True, text=True, timeout=120)
    assert p.returncode == 2 and "--fmin, --fmax" in p.stderr and "--no-unit-check" in p.stderr
    p = subprocess.run(cmd + ["--no-unit-check"], cwd=tmp_path, capture_output=True, text=True,
                       timeout=120)
    assert p.returncode == 0, p.stderr


def test_peak_units_and_names(cyclic_small):
    res = cyclic_small
    br = ch.trace_frf(res, res.system.p(), 548.0, 552.0, options=QUIET)
    pk = br.peak()
    assert isinstance(pk, ch.Peak) and pk._fields == ("value", "f_hz", "X", "omega")
    assert pk.omega == pytest.approx(2 * np.pi * pk.f_hz, rel=1e-15)
    assert 548.0 < pk.f_hz < 552.0
    with pytest.raises(ValueError, match="f_start_hz"):
        ch.trace_frf(res, res.system.p(), -1.0, 552.0)
    with pytest.raises(ValueError, match="f_start_hz and f_end_hz must differ"):
        ch.trace_frf(res, res.system.p(), 550.0, 550.0)
    # keyword callers use the new names
    b2 = ch.trace_frf(res, res.system.p(), f_start_hz=548.0, f_end_hz=549.0, options=QUIET)
    assert b2.f_range_hz == (548.0, 549.0)


def test_full_model_and_large_systems(disk, monkeypatch):
    """The full disk: only forced modes count; a mistuned disk (every mode forced, a dense
    spectrum) cannot tell and passes.  Above MODES_DENSE_LIMIT DOFs only the modes nearest
    each reading are computed (sparse shift-invert); they are modes of the dense problem and
    give the same decisions."""
    import casadi_hbm.continuation as cont
    s = disk.system("full")                                   # 120 DOFs
    p = s.p()
    dense = cont.natural_frequencies_hz(s, p, 1)
    res = ch.HBMResidual(s, nh=1, nt=30)
    # dense: every mode, but only the forced ones count (EO 1 forces ND 1 only; the full
    # disk has modes of other nodal diameters at 3468 Hz)
    assert np.min(np.abs(dense - 3467.9)) < 0.1
    with pytest.raises(ValueError, match="pass frequencies in Hz"):
        ch.check_frequency_range(res, p, 2 * np.pi * 545.0, 2 * np.pi * 556.0)
    mis = ch.BladedDisk.mistuned(level=0.02, seed=3).system("full")   # every mode forced
    ch.check_frequency_range(ch.HBMResidual(mis, nh=1, nt=30), mis.p(), 3424.0, 3493.0)
    monkeypatch.setattr(cont, "MODES_DENSE_LIMIT", 50)
    near = cont.natural_frequencies_hz(s, p, 1, near_hz=550.0)
    assert near.size == 6 and np.all(np.min(np.abs(near[:, None] - dense), axis=1) < 1e-6)
    assert np.all(np.abs(near - 550.0) <= np.sort(np.abs(dense - 550.0))[5] + 1e-6)
    with pytest.raises(ValueError, match="near_hz"):
        cont.natural_frequencies_hz(s, p, 1)
    with pytest.raises(ValueError, match="pass frequencies in Hz"):
        ch.check_frequency_range(res, p, 2 * np.pi * 545.0, 2 * np.pi * 556.0)
    ch.check_frequency_range(res, p, 545.0, 556.0)
    ch.check_frequency_range(res, p, 100.0, 200.0)
