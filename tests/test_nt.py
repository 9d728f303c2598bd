"""The automatic number of AFT time samples (harmonics.auto_nt), the bladed disk's multiple for
which the full and the cyclic model sample their contacts alike (BladedDisk.nt_multiple), and
the default of `casadi-hbm frf --nt` and `checks.run_frf`."""
import json

import numpy as np
import pytest
from conftest import run_cli

import casadi_hbm as ch
from casadi_hbm.bladed_disk import BladedDisk
from casadi_hbm.harmonics import NT_MAX, NT_MIN, NT_PER_HARMONIC, auto_nt


def test_auto_nt_rule():
    """The smallest multiple of ``multiple`` at or above max(NT_MIN, NT_PER_HARMONIC (Nh + 1)):
    never below the issue's 4 (Nh + 1) or the aliasing bound 2 Nh + 1; capped at NT_MAX."""
    for nh in (1, 2, 7, 15, 16, 31, 63, 200):
        for m in (1, 7, 30):
            nt = auto_nt(nh, m)
            base = max(NT_MIN, NT_PER_HARMONIC * (nh + 1))
            assert nt % m == 0 and base <= nt < base + m
            assert nt >= 4 * (nh + 1) and nt >= 2 * nh + 1
    assert auto_nt(7) == NT_MIN and auto_nt(31) == NT_PER_HARMONIC * 32
    assert auto_nt(1, NT_MAX) == NT_MAX
    for bad, name in (((0,), "nh"), ((7, 0), "multiple"), ((7.5,), "nh"),
                      ((7, NT_MAX + 1), "multiple")):
        with pytest.raises(ValueError, match=name):
            auto_nt(*bad)


def test_nt_multiple():
    """Nb / gcd(EO, Nb): 30 for Table 1, 1 when every sector moves in phase (EO = 0)."""
    assert BladedDisk().nt_multiple() == 30
    assert BladedDisk(engine_order=0).nt_multiple() == 1
    assert BladedDisk(engine_order=6).nt_multiple() == 5
    assert BladedDisk(n_sectors=7, engine_order=3).nt_multiple() == 7


@pytest.mark.parametrize("nt", [60, 64])
def test_full_and_cyclic_agree_exactly_at_the_multiple(disk, nt):
    """The cyclic solution expanded to the 30 sectors solves the full residual to rounding when
    Nt is a multiple of nt_multiple() (60), and only to the AFT's time-grid error otherwise
    (64: sector j's contact is sampled 64 j / 30 samples off its own grid)."""
    nh, w = 3, 2 * np.pi * 550.0
    cyc = ch.HBMResidual(disk.system("cyclic"), nh=nh, nt=nt)
    full = ch.HBMResidual(disk.system("full"), nh=nh, nt=nt)
    p = cyc.system.p()
    sol = ch.solve_at(cyc, w, p, tol=1e-12)
    assert sol.success, sol.message
    X = disk.expand_cyclic(sol.x, nh)
    rel = np.linalg.norm(full.residual(X, w, full.system.p())) / np.linalg.norm(
        full.excitation(full.system.p()))
    if nt % disk.nt_multiple() == 0:
        assert rel < 1e-9
    else:
        assert rel > 1e-6


def test_run_frf_default_nt(disk):
    """checks.run_frf(nt=None) builds the residual at auto_nt(nh, disk.nt_multiple())."""
    from casadi_hbm.checks import run_frf
    br, res, _ = run_frf(disk, "cyclic", 1, None, 550.0, 550.5,
                         options=ch.ContinuationOptions(progress=False))
    assert res.layout.nt == auto_nt(1, disk.nt_multiple()) and br.meta["nt"] == res.layout.nt


def test_cli_nt_default_auto_and_errors(tmp_path, capsys):
    """`frf` without --nt (or with --nt auto) uses the rule, --nt N overrides; a bad --nt is one
    line naming --nt (the installed script for the default and one error, main() for the rest)."""
    from casadi_hbm.cli import main
    base = ["frf", "--nh", "1", "--fmin", "550", "--fmax", "550.5", "--json"]
    want = auto_nt(1, BladedDisk().nt_multiple())
    p = run_cli(base, tmp_path)
    assert p.returncode == 0, p.stderr
    assert json.loads(p.stdout)["nt"] == want
    p = run_cli(base + ["--nt", "abc"], tmp_path)
    assert p.returncode == 2 and "--nt" in p.stderr and "auto" in p.stderr, p.stderr
    assert "Traceback" not in p.stderr and len(p.stderr.strip().splitlines()) == 1
    for extra, nt in ((["--nt", "auto"], want), (["--nt", "32"], 32)):
        assert main(base + extra) == 0
        assert json.loads(capsys.readouterr().out)["nt"] == nt
    for bad in ("2.5", "2"):                     # argparse's type, then the range check
        try:
            rc = main(base + ["--nt", bad])
        except SystemExit as e:
            rc = e.code
        err = capsys.readouterr().err
        assert rc == 2 and "--nt" in err and len(err.strip().splitlines()) == 1, err
