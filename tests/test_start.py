"""The start of a fixed-frequency solve (solve.solve_at's starts) and of a trace: every harmonic
count of the Table 1 disk starts at 545 Hz, each start is reported, the first start costs what
it did alone, a law without a stick stiffness skips the bonded start."""
import numpy as np
import pytest
from conftest import QUIET, jenkins_oscillator, run_cli

import casadi_hbm as ch
from casadi_hbm.condense import CondensedResidual
from casadi_hbm.harmonics import transfer
from casadi_hbm.laws import jenkins_step, normal_load, slip_limit
from casadi_hbm.solve import STARTS, bonded_stiffness, coarse_nh, newton, solve_at

W545 = 2 * np.pi * 545.0
LOADS = (600.0, 1100.0, 3000.0)


def modest_nt(nh):
    """4 (Nh + 1) rounded up to a multiple of the disk's 30 sectors (the cheap end of the Nt
    range: the start is what is tested here, not the time-grid error)."""
    return -(-4 * (nh + 1) // 30) * 30


def check_solution(res, sol, omega, p, tol=1e-9):
    """The result is a converged point: the residual, evaluated anew, meets the tolerance, and
    the result names a start it tried."""
    assert sol.success, sol.message
    R = res.residual(sol.x, omega, p)
    assert np.linalg.norm(R) <= tol * np.linalg.norm(res.excitation(p)) * (1 + 1e-6)
    assert sol.start in STARTS and sol.attempts and sol.attempts[-1][0] == sol.start
    assert sol.attempts[-1][1] == "converged"
    here = [a for a in sol.attempts if not a[0].startswith("Nh=")]   # not the coarser solves
    assert [a[1] == "converged" for a in here].count(True) == 1


def start_at_545(disk, nhs):
    for nh in nhs:
        res = ch.HBMResidual(disk.system("cyclic"), nh=nh, nt=modest_nt(nh))
        for n0 in LOADS:
            p = res.system.p(N0=n0)
            check_solution(res, solve_at(res, W545, p), W545, p)


# the harmonic counts where the start changes on the disk at 545 Hz (frictionless up to 12 at
# 600 N and 20 at 1100 N, bonded from there; frictionless at 3000 N), and the ends
QUICK_NH = (1, 2, 12, 13, 27, 29, 31, 63)


def test_every_load_starts_at_545_hz_quick(disk):
    """solve_at with no x0 converges at 545 Hz for N0 = 600, 1100, 3000 N at the harmonic counts
    around each change of start (the whole range 1..63: the slow test below)."""
    start_at_545(disk, QUICK_NH)


@pytest.mark.slow
def test_every_harmonic_count_starts_at_545_hz(disk):
    """Every Nh = 1..63 (cyclic, 545 Hz, N0 = 600, 1100, 3000 N), ~25 s of residual builds."""
    start_at_545(disk, [nh for nh in range(1, 64) if nh not in QUICK_NH])


def test_bonded_start_is_the_stuck_solution(disk):
    """At 545 Hz, N0 = 1100 N, Nh = 31 the frictionless start fails and the bonded one is taken
    (reported, with the failed start in the message); the point is the one Newton finds from
    the padded Nh = 7 solution (the lead's measurement), and the contact sticks all period."""
    sysm = disk.system("cyclic")
    res = ch.HBMResidual(sysm, nh=31, nt=modest_nt(31))
    p = sysm.p(N0=1100.0)
    sol = solve_at(res, W545, p)
    check_solution(res, sol, W545, p)
    assert sol.start == "bonded" and sol.attempts[0][0] == "linear"
    assert sol.attempts[0][1] != "converged"
    assert "bonded linear start" in sol.message and "frictionless linear start" in sol.message
    r7 = ch.HBMResidual(sysm, nh=7, nt=modest_nt(31))
    s7 = solve_at(r7, W545, p)
    padded = solve_at(res, W545, p, x0=transfer(s7.x, r7.layout, res.layout))
    assert padded.success and padded.start == "given"
    assert np.linalg.norm(sol.x - padded.x) <= 1e-8 * np.linalg.norm(padded.x)
    r_t, f_t = res.contact_time_series(sol.x, p, 0)
    slip = disk.mu * 1100.0
    assert np.max(np.abs(f_t)) < slip                       # stuck: below the slip limit
    assert np.allclose(f_t, disk.kx * (r_t - r_t.mean()) + f_t.mean(), rtol=0, atol=1e-9 * slip)


def test_first_start_costs_what_it_did(disk):
    """Where the frictionless start converges the result is Newton's from it, counter for
    counter (no extra evaluation), with the plain message."""
    res = ch.HBMResidual(disk.system("cyclic"), nh=7, nt=240)
    p = res.system.p()
    sol = solve_at(res, W545, p)
    scale = np.linalg.norm(res.excitation(p))
    bare = newton(lambda x: res.evaluate(x, W545, p)[:2], res.linear_solution(W545, p),
                  r_scale=scale)
    assert sol.start == "linear" and sol.message == "converged"
    assert (sol.iterations, sol.nfev, sol.nfact) == (bare.iterations, bare.nfev, bare.nfact)
    assert np.array_equal(sol.x, bare.x)
    # a given x0 is one Newton, as the continuation's steps need
    given = solve_at(res, W545, p, x0=sol.x)
    assert given.start == "given" and given.iterations == 0 and given.attempts == (
        ("given", "converged", 0),)


def test_harmonic_start_full_and_condensed(disk):
    """The harmonic start alone (the solution at coarse_nh(Nh) harmonics, padded) converges to
    the point the automatic starts find, on the full and on the condensed residual (whose
    expanded coefficients are the full solution)."""
    sysm = disk.system("cyclic")
    res = ch.HBMResidual(sysm, nh=15, nt=modest_nt(15))
    w = 2 * np.pi * 550.0
    p = sysm.p(N0=1100.0)
    auto = solve_at(res, w, p)
    check_solution(res, auto, w, p)
    harm = solve_at(res, w, p, starts=("harmonics",))
    check_solution(res, harm, w, p)
    assert harm.start == "harmonics" and harm.attempts[0][0].startswith(f"Nh={coarse_nh(15)}:")
    assert np.linalg.norm(harm.x - auto.x) <= 1e-7 * np.linalg.norm(auto.x)
    con = CondensedResidual(res)
    zs = solve_at(con, w, p, tol=1e-11, starts=("harmonics",))
    assert zs.success and zs.start == "harmonics", zs.message
    X = con.expand(zs.x, w, p)
    assert np.linalg.norm(X - auto.x) <= 1e-6 * np.linalg.norm(auto.x)
    assert [coarse_nh(n) for n in (63, 31, 15, 7, 3, 2, 29, 1)] == [31, 15, 7, 3, 1, 1, 14, None]


class _SpringStick(ch.ContactLaw):
    """A Jenkins law whose stick stiffness is called ``k`` and given by the law's hook."""

    name = "start_test_stick"
    params = ("k", "mu", "n0")

    def load(self, q, theta):
        return slip_limit(q["mu"], normal_load(q["n0"], 0.0, 0.0, theta))

    def step(self, f, r, dr, w, q):
        return jenkins_step(f, dr, w, q["k"])

    def bonded_stiffness(self, values):
        return values["k"]


class _NoStiffness(_SpringStick):
    """The same law without the hook and without a ``kx``: no bonded start."""

    name = "start_test_no_stiffness"
    bonded_stiffness = None


def test_bonded_start_by_the_law():
    """The bonded start's stiffness: a Jenkins contact's kx, a law's bonded_stiffness hook; a
    law with neither skips the bonded start (never in the attempts), and solve_at still starts."""
    for cls in (_SpringStick, _NoStiffness):
        ch.register_law(cls)
    base = jenkins_oscillator()
    p = base.p()
    assert bonded_stiffness(base, p) == base.param_dict(p)["kx"]

    def oscillator(law):
        return ch.MechanicalSystem(
            M=[[1.0]], C=[[0.5]], K=[[1e4]],
            contacts=[ch.Contact(b=np.array([1.0]), law=law,
                                 law_params={"k": "kx", "mu": 0.3, "n0": 10.0})],
            forcing=[ch.Forcing(harmonic=1, cos_amp=np.array([1.0]), scale="E0")],
            params={"kx": 5e4, "E0": 5.0})

    hook, none = oscillator("start_test_stick"), oscillator("start_test_no_stiffness")
    assert bonded_stiffness(hook, hook.p()) == 5e4 and bonded_stiffness(none, none.p()) is None
    w = 2 * np.pi * 30.0
    for sysm in (hook, none):
        res = ch.HBMResidual(sysm, nh=5, nt=64)
        sol = solve_at(res, w, sysm.p(), starts=("bonded", "linear"))
        check_solution(res, sol, w, sysm.p())
        assert ("bonded" in [a[0] for a in sol.attempts]) == (sysm is hook)
    with pytest.raises(ValueError, match="starts"):
        solve_at(res, w, none.p(), starts=("nearest",))
    with pytest.raises(ValueError, match="x0"):
        solve_at(res, w, none.p(), starts=("given",))


def test_trace_records_its_start(disk):
    """A trace whose first point needs the bonded start (Nh = 31 at 545 Hz) records it in
    ``meta["start"]``; one that does not records "linear"."""
    res = ch.HBMResidual(disk.system("cyclic"), nh=31, nt=modest_nt(31))
    p = res.system.p()
    br = ch.trace_frf(res, p, 545.0, 545.3, options=QUIET)
    assert br.status == "completed", br.message
    assert br.meta["start"] == "bonded"
    br3 = ch.trace_frf(res, res.system.p(N0=3000.0), 545.0, 545.3, options=QUIET)
    assert br3.status == "completed" and br3.meta["start"] == "linear"


@pytest.mark.slow
def test_cli_frf_nh31_traces_the_range(tmp_path):
    """`casadi-hbm frf --nh 31` (the issue's failing command) traces 545-556 Hz."""
    out = run_cli(["frf", "--nh", "31", "--nt", "270", "--json"], tmp_path, timeout=600)
    assert out.returncode == 0, out.stderr
    import json
    rec = json.loads(out.stdout)
    assert rec["status"] == "completed", rec
    assert rec["nh"] == 31


@pytest.mark.slow
def test_full_model_starts_at_high_nh(disk):
    """The full 120-DOF model at Nh = 31 starts at 545 Hz (N0 = 1100 N) and its solution is the
    cyclic one expanded to the 30 sectors (Nt a multiple of 30: the two AFTs sample alike)."""
    nh, nt = 31, modest_nt(31)
    full = ch.HBMResidual(disk.system("full"), nh=nh, nt=nt)
    cyc = ch.HBMResidual(disk.system("cyclic"), nh=nh, nt=nt)
    p = full.system.p(N0=1100.0)
    sol = solve_at(full, W545, p)
    check_solution(full, sol, W545, p)
    sc = solve_at(cyc, W545, cyc.system.p(N0=1100.0))
    Xc = disk.expand_cyclic(sc.x, nh)
    assert np.linalg.norm(sol.x - Xc) <= 1e-6 * np.linalg.norm(Xc)


def test_harmonic_start_keeps_the_residuals_harmonic_set(disk):
    """A set residual's coarse start solves the set's own harmonics up to the coarse count (odd
    only stays odd), and the padded start converges at the set."""
    from casadi_hbm.harmonics import parse_harmonics
    from casadi_hbm.solve import coarse_residual
    res = ch.HBMResidual(disk.system("cyclic"), nt=modest_nt(31),
                         harmonics=parse_harmonics("odd:31"))
    lo = coarse_residual(res, coarse_nh(31))
    assert lo.layout.harmonics == tuple(range(1, coarse_nh(31) + 1, 2))
    p = res.system.p(N0=1100.0)
    check_solution(res, solve_at(res, W545, p), W545, p)
