"""Damper design by Ipopt (casadi_hbm.optimize) at reduced settings (Nh = 3, Nt = 64).

At Nt = 64 the AFT sawtooth of the exact law (and of a narrow smoothing) is ~1e-3 of the peak
and makes several local maxima along the response; eps = 0.1 gives a truly smooth response, so
the NLP and a brute-force sweep of the *same* smoothed model can be compared tightly.
"""
import numpy as np
import pytest
from scipy.optimize import minimize_scalar

import casadi_hbm as ch
from casadi_hbm.design import _form, _resonance
from casadi_hbm.optimize import (IPOPT_SUCCESS, _residual, optimal_load, peak_sensitivity,
                                 robust_load)

NH, NT, EPS = 3, 64, 0.1
SMALL = dict(nh=NH, nt=NT, eps=EPS)


@pytest.fixture(scope="module")
def smooth():
    return _residual(ch.BladedDisk(), NH, NT, EPS)


@pytest.fixture(scope="module")
def nominal():
    return optimal_load(n_scan=3, **SMALL)


def _peak(res, n0, a0=0.0):
    br = ch.trace_frf(res, res.system.p(N0=n0, A0=a0), 545, 556,
                      options=ch.ContinuationOptions(progress=False))
    assert br.converged
    amp, f, _, _ = br.peak("tip_amp_m")
    return amp, f


def test_optimum_matches_brute_force_sweep(nominal, smooth):
    r = nominal
    assert r.success, r.message
    assert r.ipopt_status in IPOPT_SUCCESS and r.ipopt_iterations > 0
    # brute force on the same smoothed model: grid, then a bounded scalar search
    grid = np.arange(600.0, 3001.0, 400.0)
    amps = [_peak(smooth, n)[0] for n in grid]
    k = int(np.argmin(amps))
    bf = minimize_scalar(lambda n: _peak(smooth, n)[0], method="bounded",
                         bounds=(grid[max(k - 1, 0)], grid[min(k + 1, grid.size - 1)]),
                         options={"xatol": 5.0})
    assert r.n0_opt == pytest.approx(bf.x, rel=0.03)
    assert r.peak_amp_m == pytest.approx(bf.fun, rel=2e-3)
    assert r.peak_amp_m <= bf.fun * (1 + 1e-4)               # the NLP is not worse
    # the verification is the exact law at N0*, its peak traced and refined
    ex = _residual(ch.BladedDisk(), NH, NT, None)
    amp, f = _peak(ex, r.n0_opt)
    assert r.verified_peak_amp_m == pytest.approx(amp, rel=1e-9)
    assert r.verified_peak_freq_hz == pytest.approx(f, abs=1e-6)
    assert abs(r.peak_freq_hz - r.verified_peak_freq_hz) < 0.2
    d = r.as_dict()
    assert {"n0_opt", "peak_amp_m", "peak_freq_hz", "verified_peak_amp_m", "verified_peak_freq_hz",
            "ipopt_iterations", "ipopt_status", "success", "wall_s"} <= set(d)


def test_ipopt_is_silent(capfd):
    r = optimal_load(n0_start=1200.0, verify=False, **SMALL)
    out, err = capfd.readouterr()
    assert r.success, r.message
    assert "Ipopt" not in out + err and "EXIT" not in out + err


def test_sensitivity_matches_finite_differences(smooth):
    n0, h = 900.0, 10.0
    s = peak_sensitivity(smooth, n0)
    a0, f0 = _peak(smooth, n0)
    (ap, fp), (am, fm) = _peak(smooth, n0 + h), _peak(smooth, n0 - h)
    assert s.peak_amp_m == pytest.approx(a0, rel=1e-6)
    assert s.peak_freq_hz == pytest.approx(f0, abs=2e-3)
    assert s.d_amp_d_n0 == pytest.approx((ap - am) / (2 * h), rel=0.01)
    assert s.d_freq_d_n0 == pytest.approx((fp - fm) / (2 * h), rel=0.02)
    assert s.d_amp_dp["N0"] == s.d_amp_d_n0
    # the excitation scales a friction-damped response more than linearly? at least positively
    assert s.d_amp_dp["E0"] > 0
    # one resonance build serves every call on this residual
    tip = ch.measure("max", dof=0)                      # peak_sensitivity's "time_max"
    assert _resonance(smooth, _form(smooth, tip)) is _resonance(smooth, _form(smooth, tip))


def test_ipopt_failure_is_reported_with_its_status():
    r = optimal_load(n0_start=2400.0, ipopt={"max_iter": 1}, **SMALL)
    assert not r.success
    assert r.ipopt_status == "Maximum_Iterations_Exceeded"
    assert "Maximum_Iterations_Exceeded" in r.message and "not an optimum" in r.message


def test_resonance_leaving_the_range_is_reported():
    # the peak at N0 = 3000 N (551.5 Hz) is inside, the optimum's (550.6 Hz) is not
    r = optimal_load(n0_start=3000.0, f_range_hz=(551.0, 553.0), **SMALL)
    assert not r.success
    assert "end of the frequency range" in r.message


def test_no_peak_in_range_is_reported():
    r = optimal_load(n0_start=1200.0, f_range_hz=(553.0, 556.0), **SMALL)
    assert not r.success and r.ipopt_status == "no_peak_in_range"
    assert "no resonance peak" in r.message and np.isnan(r.n0_opt)


def test_robust_load_small(nominal):
    r = robust_load(a0_max=1000.0, n_a0=2, delta=0.0, nominal=nominal, **SMALL)
    assert r.success, r.message
    assert len(r.scenarios) == 2
    assert 600.0 <= r.n0_robust <= 3000.0
    # min-max: the robust design is not worse in the worst case than the nominal one
    assert r.verified_worst_peak_amp_m <= r.verified_worst_at_nominal_m * (1 + 2e-3)
    assert r.price_of_robustness >= -2e-3
    assert r.worst_peak_amp_m == pytest.approx(max(s["nlp_peak_amp_m"] for s in r.scenarios),
                                               rel=1e-6)


@pytest.mark.parametrize("kw, name", [
    (dict(nmin=3000.0, nmax=600.0), "nmin"),
    (dict(nmin=-1.0), "nmin"),
    (dict(nmax=0.0), "nmax"),
    (dict(nh=0), "nh"),
    (dict(nt=5), "nt"),
    (dict(eps=0.0), "eps"),
    (dict(a0=-5.0), "a0"),
    (dict(measure="rms"), "measure"),
    (dict(f_range_hz=(556.0, 545.0)), "f_range_hz"),
    (dict(n0_start=5000.0), "n0_start"),
])
def test_bad_arguments(kw, name):
    args = SMALL | kw
    with pytest.raises(ValueError, match=name):
        optimal_load(**args)


def test_odd_harmonics_give_the_full_sets_optimum(nominal):
    """At A0 = 0 the loop is symmetric, the even harmonics and the mean vanish exactly, so the
    odd set (1, 3) poses the same NLP with fewer unknowns: the same optimum and exact-law peak."""
    odd = optimal_load(n_scan=3, harmonics=(1, 3), **SMALL)
    assert odd.success and nominal.success
    assert odd.settings["harmonics"] == [1, 3] and nominal.settings["harmonics"] == [0, 1, 2, 3]
    assert odd.n0_opt == pytest.approx(nominal.n0_opt, rel=1e-6)
    assert odd.verified_peak_amp_m == pytest.approx(nominal.verified_peak_amp_m, rel=1e-9)
    with pytest.raises(ValueError, match="harmonics"):
        optimal_load(harmonics=(0,), **SMALL)


def test_bad_arguments_robust_and_sensitivity(smooth):
    with pytest.raises(ValueError, match="delta"):
        robust_load(delta=700.0, **SMALL)
    with pytest.raises(ValueError, match="a0_max"):
        robust_load(a0_max=-1.0, **SMALL)
    with pytest.raises(ValueError, match="n0"):
        peak_sensitivity(smooth, -3.0)
    with pytest.raises(ValueError, match="res"):
        peak_sensitivity("not a residual", 1000.0)


def test_optimal_load_study_script_quick(tmp_path):
    import os
    import subprocess
    import sys
    from pathlib import Path
    root = Path(__file__).resolve().parents[1]
    env = os.environ | {"MPLBACKEND": "Agg"}
    p = subprocess.run([sys.executable, "-W", "error", str(root / "studies" / "optimal_load.py"),
                        "--out", str(tmp_path), "--quick"], capture_output=True, text=True, env=env,
                       timeout=600)
    assert p.returncode == 0, p.stderr[-2000:]
    assert (tmp_path / "optimal_load.png").stat().st_size > 1000
    assert (tmp_path / "optimal_load.json").exists()


@pytest.mark.parametrize("argv", [["optimize-load", "--nmin", "3000", "--nmax", "600"],
                                  ["optimize-load", "--nh", "0"], ["robust-load", "--delta", "-1"],
                                  ["optimize-load", "--a0", "-5"],
                                  ["optimize-load", "--harmonics", "odd:3", "--nh", "3"],
                                  ["robust-load", "--harmonics", "1-x"],
                                  ["optimize-load", "--harmonics", "odd:31", "--nt", "32"]])
def test_cli_bad_arguments(argv):
    import subprocess
    import sys
    p = subprocess.run([sys.executable, "-m", "casadi_hbm", *argv], capture_output=True, text=True)
    assert p.returncode == 2 and "Traceback" not in p.stderr
    assert len(p.stderr.strip().splitlines()) == 1


def test_default_settings_converge():
    """The command's defaults (Nh = 7, Nt = 256): the NLP starts from the start trace's refined
    peak and converges (from the best traced point it ended Infeasible_Problem_Detected at
    607.9 N after 297 iterations); the exact-law peak at N0* is within 0.05 % of the refined
    sweep's best (1.039583 mm at 1124.1 N, README): the peak is flat around the optimum."""
    r = optimal_load()
    assert r.success, r.message
    assert 1050.0 < r.n0_opt < 1200.0
    assert abs(r.verified_peak_amp_m / 1.039583e-3 - 1) < 5e-4
