"""The a-posteriori truncation estimate and the adaptive harmonic selection (truncation.py):
exact cases (a linear system: no truncation error; the 1-DOF Jenkins oscillator against its
solution at Nh = 63), the physics rule of the reference set, ``frf --nh auto`` and its flags,
and (slow) the Table 1 disk against the time integration: the estimate flags Nh = 7 and the
set ``--nh auto`` picks is within 0.5 % of the time integration at N0 = 600, 1100, 3000 N."""
import json

import numpy as np
import pytest

import casadi_hbm as ch
from casadi_hbm.harmonics import auto_nt, transfer
from casadi_hbm.records import default_records
from casadi_hbm.solve import solve_at
from casadi_hbm.truncation import (NH_REFERENCE_CAP, REFERENCE_MARGIN, estimate_truncation,
                                   highest_bonded_hz, reference_harmonics)
from conftest import QUIET, jenkins_oscillator, run_cli


def test_linear_system_has_no_truncation_error():
    """A contact that never slips (mu N huge) leaves the system linear: only harmonic 1 is
    excited, so the estimate is zero to rounding (and the reference solve converges)."""
    s = jenkins_oscillator(mu=1e6)
    p = s.p()
    res = ch.HBMResidual(s, nh=3, nt=64)
    pk = ch.trace_frf(res, p, 10.0, 50.0, options=QUIET).peak()
    est = estimate_truncation(res, p, pk)
    assert est.converged and abs(est.rel_err) < 1e-9
    assert est.reference_nh > 3 and est.harmonics == (0, 1, 2, 3)


def test_jenkins_estimate_matches_the_converged_answer():
    """Stick-slip at the peak (N0 = 18 N): the estimate has the sign and, within 25 %, the size
    of the true error A(Nh)/A(31) - 1 at the peak frequency (+6 % at Nh = 1, -0.3 % at Nh = 3:
    the convergence is not monotone, and the estimate follows it)."""
    s = jenkins_oscillator(n0=18.0)
    p = s.p()
    hi = ch.HBMResidual(s, nh=31, nt=512)
    signs = []
    for nh in (1, 3):
        res = ch.HBMResidual(s, nh=nh, nt=256)
        pk = ch.trace_frf(res, p, 10.0, 50.0, options=QUIET).peak()
        est = estimate_truncation(res, p, pk)
        sol = solve_at(hi, pk.omega, p, x0=transfer(pk.X, res.layout, hi.layout))
        assert sol.success and est.converged
        true = pk.value / default_records(hi)[0](sol.x, pk.omega, p) - 1.0
        assert abs(true) > 2e-3
        assert np.sign(est.rel_err) == np.sign(true)
        assert abs(est.rel_err - true) < 0.25 * abs(true)
        assert nh < est.harmonic <= est.reference_nh
        signs.append(np.sign(true))
    assert signs == [1, -1]


def test_reference_set_from_the_bonded_frequencies():
    """Table 1 (cyclic): the highest bonded natural frequency over the nodal diameters is the
    largest eigenfrequency of the bonded sector matrices (15.4 kHz, the stuck root-disk modes);
    the reference set reaches REFERENCE_MARGIN times it over the peak frequency (Nh = 33 at
    550 Hz), is richer than the retained set, and reports when the cap bites."""
    disk = ch.BladedDisk()
    s = disk.system("cyclic")
    p = s.p()
    fb = highest_bonded_hz(s, p)
    direct = max(np.sqrt(np.linalg.eigvals(np.linalg.solve(M, K)).real.max()) / (2 * np.pi)
                 for K, _, M in (disk.sector_matrices(nd, bonded=True) for nd in range(16)))
    assert fb == pytest.approx(direct, rel=1e-9)
    nh_ref, capped, _ = reference_harmonics(s, p, 550.4, 7)
    assert nh_ref == int(np.ceil(REFERENCE_MARGIN * fb / 550.4)) == 33 and not capped
    assert reference_harmonics(s, p, 550.4, 33)[0] == int(np.ceil(1.25 * 33)) + 1
    nh_cap, capped, _ = reference_harmonics(s, p, 550.4, 7, cap=20)
    assert nh_cap == 20 and capped
    assert reference_harmonics(s, p, 550.4, 60)[0] == NH_REFERENCE_CAP


def test_cli_frf_reports_the_estimate(tmp_path):
    """Every frf response carries the estimate (one text line; a warning on stderr above
    --trunc-tol), and --check keeps its older keys with the same numbers."""
    p = run_cli(["frf", "--nh", "3", "--nt", "64"], tmp_path)
    assert p.returncode == 0, p.stderr
    lines = [ln for ln in p.stdout.splitlines() if ln.startswith("truncation estimate")]
    assert len(lines) == 1 and "against Nh = 33" in lines[0]
    assert "warning: the truncation estimate" in p.stderr and "--trunc-tol" in p.stderr
    p = run_cli(["frf", "--nh", "3", "--nt", "64", "--json", "--check"], tmp_path)
    out = json.loads(p.stdout)
    assert out["truncation_error_est"] > 5e-3 and out["truncation_converged"]
    assert 3 < out["truncation_harmonic"] <= 33 == out["truncation_reference_nh"]
    assert out["truncation_rel_err"] == out["truncation_error_est"] and out["check_nh"] == 33
    assert out["harmonics"] == [0, 1, 2, 3] and out["nh_auto"] is False
    p = run_cli(["frf", "--nh", "3", "--nt", "64", "--json", "--no-estimate"], tmp_path)
    assert json.loads(p.stdout)["truncation_error_est"] is None


def test_cli_nh_auto_json_keys(tmp_path):
    """--nh auto --json: the set used, the estimate and one row per set tried (a loose
    tolerance stops at the first set: the keys, not the convergence, are tested here)."""
    p = run_cli(["frf", "--nh", "auto", "--trunc-tol", "0.5", "--json"], tmp_path)
    assert p.returncode == 0, p.stderr
    out = json.loads(p.stdout)
    assert out["nh_auto"] is True and out["nh"] == 7 and out["harmonics"] == list(range(8))
    assert out["nt"] == auto_nt(7, ch.BladedDisk().nt_multiple()) and out["truncation_met"]
    assert abs(out["truncation_error_est"]) <= 0.5 == out["truncation_tol"]
    (step,) = out["harmonic_selection"]
    assert step["nh"] == 7 and step["truncation_error_est"] == out["truncation_error_est"]
    assert step["peak_amp_m"] == out["peak_amp_m"]


@pytest.mark.parametrize("argv, flag", [
    (["--nh", "autox"], "--nh"), (["--nh", "0"], "--nh"), (["--trunc-tol", "0"], "--trunc-tol"),
    (["--trunc-tol", "0.9"], "--trunc-tol"), (["--trunc-tol", "x"], "--trunc-tol"),
    (["--nh", "auto", "--no-estimate"], "--no-estimate"), (["--nh", "auto", "--nt", "1"], "--nt")])
def test_cli_truncation_flags_bad_input(tmp_path, argv, flag):
    p = run_cli(["frf", *argv], tmp_path)
    assert p.returncode == 2 and "Traceback" not in p.stderr
    (line,) = p.stderr.strip().splitlines()
    assert flag in line


@pytest.mark.slow
def test_table1_estimate_flags_nh7_and_accepts_the_auto_set():
    """The Table 1 disk (cyclic): the estimate flags Nh = 7 (above 0.5 %, as the time
    integration says: +2.5 to +3.7 %), --nh auto goes beyond Nh = 9 and its peak agrees with
    the time integration of the full disk (2048 steps per period) within 0.5 % at N0 = 600,
    1100 and 3000 N."""
    from casadi_hbm.checks import run_frf
    from casadi_hbm.timesim import TimeOptions, compare
    for n0 in (600.0, 1100.0, 3000.0):
        disk = ch.BladedDisk(n0=n0)
        br, res, _ = run_frf(disk, "cyclic", "auto", 256, options=QUIET)
        sel = br.meta["harmonic_selection"]
        first, last = sel["steps"][0], sel["steps"][-1]
        assert first["nh"] == 7 and first["truncation_error_est"] > 5e-3
        assert sel["met"] and res.layout.nh > 9 and last["nh"] == res.layout.nh
        pk = br.peak()
        nh = res.layout.nh
        (c,) = compare(disk.system("full"), res, res.system.p(), [pk.f_hz],
                       options=TimeOptions(steps_per_period=2048), x0=pk.X,
                       expand=lambda X: disk.expand_cyclic(X, nh))
        assert c["time_status"] == "steady"
        assert abs(pk.value / c["time_amp_m"] - 1.0) < 5e-3
        assert abs(first["peak_amp_m"] / c["time_amp_m"] - 1.0) > 5e-3     # Nh = 7 is off
