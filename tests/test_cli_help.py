"""Help and messages: --version, a description for every command and a help text with a
default for every option that takes a value, no reStructuredText in --help; errors name the
flag the user typed and give one allowed range per option; the N0 > 0 rule is the same in the
CLI, the API and study grids; the text output says what happened (stability, no peak, the
robust load's worst scenario and price of robustness, every input that varies in a study)."""
import argparse
import json
import re

import pytest

import casadi_hbm as ch
from casadi_hbm import cli
from casadi_hbm import study as st
from casadi_hbm.harmonics import NH_MAX, NT_MAX
from conftest import run_cli


def _subparsers():
    ap = cli.build_parser()
    sub = next(a for a in ap._actions if isinstance(a, argparse._SubParsersAction))
    return ap, sub.choices


def test_version(tmp_path):
    p = run_cli(["--version"], tmp_path)
    assert p.returncode == 0 and p.stdout.strip() == f"casadi-hbm {ch.__version__}"


def test_every_command_and_option_is_described():
    _, commands = _subparsers()
    assert set(commands) == {"modes", "frf", "optimize-load", "robust-load", "verify",
                             "reproduce", "study", "nma", "fe-frf"}
    for name, p in commands.items():
        assert p.description and len(p.description) > 40, name
        fmt = p._get_formatter()
        for a in p._actions:
            if isinstance(a, argparse._HelpAction):
                continue
            assert a.help and a.help.strip(), (name, a.dest)
            if a.option_strings and a.nargs != 0:         # takes a value: its default is said
                assert "default" in fmt._expand_help(a), (name, a.option_strings)


@pytest.mark.parametrize("command", [None, "modes", "frf", "optimize-load", "robust-load",
                                     "verify", "reproduce", "study", "nma", "fe-frf"])
def test_help_has_no_markup(tmp_path, command):
    p = run_cli(([command] if command else []) + ["--help"], tmp_path)
    assert p.returncode == 0
    assert "``" not in p.stdout and ":func:" not in p.stdout and ":class:" not in p.stdout
    assert "usage: casadi-hbm" in p.stdout


def _error(tmp_path, *args):
    p = run_cli(list(args), tmp_path)
    assert p.returncode == 2 and "Traceback" not in p.stderr, p.stderr
    assert len(p.stderr.strip().splitlines()) == 1 and p.stdout == ""
    return p.stderr


@pytest.mark.parametrize("args, words", [
    (["frf", "--n0", "nan"], ["--n0 must be finite"]),
    (["frf", "--n0", "0"], ["--n0 = 0", "(0, inf)"]),
    (["frf", "--e0", "inf"], ["--e0 must be finite"]),
    (["frf", "--max-points", "1"], ["--max-points = 1"]),
    (["optimize-load", "--nmin", "900", "--nmax", "800"], ["--nmin = 900", "--nmax = 800"]),
    (["optimize-load", "--eps", "0"], ["--eps = 0"]),
    (["robust-load", "--delta", "700"], ["--delta = 700", "--nmin"]),
    (["robust-load", "--a0-max", "-1"], ["--a0-max = -1"]),
    (["verify", "--nh", "0"], ["--nh = 0"]),
    (["modes", "--sectors", "2"], ["--sectors = 2"]),
    (["frf", "--kn", "1e8"], ["--kn needs --contact friction2d"]),
    (["frf", "--contact", "friction2d", "--kn", "-3"], ["--kn = -3", "[0, inf)"]),
    (["optimize-load", "--contact", "friction2d", "--contact-angle", "90"],
     ["--contact-angle = 90", "[0, 90)", "degrees"]),
])
def test_errors_name_the_flag(tmp_path, args, words):
    err = _error(tmp_path, *args)
    for w in words:
        assert w in err, err


def test_one_allowed_range_per_option(tmp_path):
    """--nt too small and too large, in frf and in the optimisation, all give the one rule
    (harmonics.check_nh_nt)."""
    nh = 7
    want = f"allowed [{2 * nh + 1}, {NT_MAX}]"
    for args in (["frf", "--nt", "10"], ["frf", "--nt", str(NT_MAX + 1)],
                 ["robust-load", "--nt", "5"]):
        err = _error(tmp_path, *args)
        assert want in err and "--nt" in err, err
    assert f"allowed [1, {NH_MAX}]" in _error(tmp_path, "optimize-load", "--nh",
                                                str(NH_MAX + 1))


def test_n0_rule_is_the_same_for_cli_api_and_study(tmp_path):
    msgs = []
    sys_ = ch.BladedDisk().system("cyclic")
    for make in (lambda: sys_.p(N0=-1.0), lambda: ch.BladedDisk(n0=-1.0),
                 lambda: st.Case(n0=-1.0)):
        with pytest.raises(ValueError) as e:
            make()
        msgs.append(str(e.value))
    (tmp_path / "g.toml").write_text("[grid]\nn0 = [-1.0]\n")
    msgs.append(_error(tmp_path, "study", "g.toml", "--out", "res"))
    msgs.append(_error(tmp_path, "frf", "--n0", "-1"))
    assert all("= -1 is out of range; allowed (0, inf)" in m for m in msgs), msgs
    assert not (tmp_path / "res" / "results.csv").exists()
    with pytest.raises(ValueError, match=r"N0 = 0 is out of range"):
        sys_.p(N0=0.0)
    # A0 > N0 is allowed: the contact separates for part of the period (Eq. 19)
    assert sys_.param_dict(sys_.p(N0=100.0, A0=500.0))["A0"] == 500.0


def test_frf_stability_in_text_mode(tmp_path):
    p = run_cli(["frf", "--nh", "3", "--nt", "64", "--stability", "--quiet"], tmp_path)
    assert p.returncode == 0, p.stderr
    j = run_cli(["frf", "--nh", "3", "--nt", "64", "--stability", "--json"], tmp_path)
    out = json.loads(j.stdout)
    line = next(ln for ln in p.stdout.splitlines() if ln.startswith("stability"))
    assert f"{out['n_unstable']} of {out['n_points']} points unstable" in line
    assert "folds" in line


@pytest.mark.slow
def test_robust_load_says_its_worst_scenario_and_price(tmp_path):
    p = run_cli(["robust-load", "--n-a0", "2", "--delta", "20", "--nh", "3", "--nt", "64"],
             tmp_path)
    assert p.returncode == 0, p.stderr
    assert "{" not in p.stdout and "'a0'" not in p.stdout          # no raw dict
    m = re.search(r"robust N0 = ([0-9.]+) N: .* in the scenario A0 = ([0-9.]+) N, N0 offset "
                  r"([+-][0-9.]+) N \(N0 = ([0-9.]+) N\)", p.stdout)
    assert m, p.stdout
    n0, a0, delta, load = map(float, m.groups())
    assert a0 in (0.0, 1000.0) and delta in (-20.0, 0.0, 20.0)    # one of the scenarios
    assert load == pytest.approx(n0 + delta, abs=0.011)
    assert re.search(r"price of robustness -?[0-9.]+ %: how much higher the nominal peak "
                     r"\(A0 = 0, no N0 error\) is at the robust N0 than at N0\*", p.stdout)
    assert "nan" not in p.stdout
    assert p.stderr == ""                           # no progress lines when not a terminal


def test_study_progress_shows_every_varying_input(tmp_path):
    (tmp_path / "g.toml").write_text(
        "[defaults]\nnh = 1\nnt = 32\n[grid]\nn0 = [900.0, 1100.0]\ne0 = [4.0, 5.0]\n")
    p = run_cli(["study", "g.toml", "--workers", "1", "--out", "res"], tmp_path)
    assert p.returncode == 0, p.stderr
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 4
    for n0 in (900, 1100):
        for e0 in (4, 5):
            assert sum(f"n0 = {n0}, e0 = {e0}:" in ln for ln in lines) == 1, lines
    assert all("nan" not in ln for ln in lines)


@pytest.mark.slow
def test_reproduce_summary_says_full_settings(tmp_path):
    """summary.md names the settings, not "full" alone (which reads as the full model)."""
    from casadi_hbm.paper import markdown
    p = run_cli(["reproduce", "--quick", "--out", "rep"], tmp_path)
    assert p.returncode == 0, p.stderr
    md = (tmp_path / "rep" / "summary.md").read_text()
    assert "Settings: quick (reduced) settings;" in md
    summary = json.loads((tmp_path / "rep" / "summary.json").read_text())
    summary["settings"]["quick"] = False
    assert "Settings: full settings;" in markdown(summary)
    assert p.stderr == ""                           # no progress lines when not a terminal
