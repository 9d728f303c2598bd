"""Ctrl-C (SIGINT) and SIGTERM in every command: one line on stderr, exit status 130, never a
traceback; frf keeps the points traced so far in its --csv/--save files, status "interrupted".
The installed console script runs in a temporary folder with stderr on a pseudo-terminal, so
that its progress display is on: the signal is sent once the command shows it is working (a
progress line), not at a guessed moment."""
import os
import pty
import select
import shutil
import signal
import subprocess
import time

import pytest

import casadi_hbm as ch

SLOW_FRF = ["frf", "--model", "full", "--nh", "15", "--nt", "256", "--fmin", "530",
            "--fmax", "570", "--compile", "off", "--condense", "off"]
"""A full-model trace that runs for several seconds (about 10 s on the 2-core machine)."""


def _run_and_signal(args, cwd, sig, ready, timeout=600):
    """Start the console script, wait until its stderr (a pty) shows ``ready``, send ``sig``;
    returns (returncode, stdout, stderr lines other than progress lines, seen before)."""
    exe = shutil.which("casadi-hbm")
    assert exe, "the console script casadi-hbm is not installed"
    master, slave = pty.openpty()
    env = os.environ | {"MPLBACKEND": "Agg"}
    p = subprocess.Popen([exe, *args], cwd=cwd, env=env, stdout=subprocess.PIPE,
                         stderr=slave, stdin=subprocess.DEVNULL, text=True)
    # the slave stays open here too: the terminal never hangs up, so nothing the child wrote
    # before it exited can be discarded; read until it has exited and the terminal is drained
    buf, sent, t0 = b"", False, time.monotonic()
    while True:
        if not sent and ready in buf.decode(errors="replace"):
            p.send_signal(sig)
            sent = True
        done = p.poll() is not None             # checked before the read: no output lost
        r, _, _ = select.select([master], [], [], 0.2)
        if r:
            buf += os.read(master, 4096)
        elif done:
            break
        assert time.monotonic() - t0 < timeout, "the command did not end"
    os.close(slave)
    os.close(master)
    with p.stdout:
        out = p.stdout.read()
    p.wait(timeout=60)
    text = buf.decode(errors="replace").replace("\r\n", "\n")
    lines = [ln.strip() for part in text.split("\n") for ln in part.split("\r")]
    lines = [ln for ln in lines if ln and not ln.startswith(("points ", "[", "backbone: "))]
    return p.returncode, out, lines, sent


def _assert_one_line_130(rc, lines, sent):
    assert sent, "the command ended before it showed progress"
    assert rc == 130, lines
    assert not any("Traceback" in ln for ln in lines), lines
    assert len(lines) == 1 and lines[0].startswith("casadi-hbm: interrupted"), lines


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_frf_interrupted_keeps_its_points(tmp_path, sig):
    (tmp_path / "old.csv").write_text("an earlier result\n")
    rc, out, lines, sent = _run_and_signal(
        SLOW_FRF + ["--csv", "res/b.csv", "--save", "res/b.npz"], tmp_path, sig, "points ")
    _assert_one_line_130(rc, lines, sent)
    br = ch.Branch.load(tmp_path / "res/b.npz")
    assert br.status == "interrupted" and not br.converged
    assert br.n_points >= 2
    assert br.freq_hz.max() < 570.0                # stopped before the end of the range
    assert f"{br.n_points} points" in lines[0] and "res/b.csv" in lines[0]
    rows = [ln for ln in (tmp_path / "res/b.csv").read_text().splitlines()
            if ln.strip() and not ln.startswith("#")]
    assert len(rows) >= br.n_points                # the CSV has the rows (its layout aside)


@pytest.mark.parametrize("args, ready", [
    (["optimize-load"], "Ipopt"),
    # robust-load is interrupted in every run by test_robust_load_sigterm_is_not_a_solver_failure
    pytest.param(["robust-load", "--n-a0", "2"], "Ipopt", marks=pytest.mark.slow),
    (["verify", "--quick"], "case 1/1"),
    (["reproduce", "--quick", "--out", "rep"], "Fig. 3"),
])
def test_long_commands_interrupted_in_one_line(tmp_path, args, ready):
    rc, out, lines, sent = _run_and_signal(args, tmp_path, signal.SIGINT, ready)
    _assert_one_line_130(rc, lines, sent)
    assert "NonIpopt" not in out and "nan" not in out


def test_nma_interrupted_in_one_line_keeps_its_points(tmp_path):
    """nma: one line, status 130, the points traced before the signal in --save."""
    rc, out, lines, sent = _run_and_signal(
        ["nma", "--nh", "31", "--amax", "1", "--compile", "off", "--save", "res/b.npz"],
        tmp_path, signal.SIGINT, "backbone: 5 points")
    _assert_one_line_130(rc, lines, sent)
    bb = ch.Backbone.load(tmp_path / "res/b.npz")
    assert bb.status == "interrupted" and bb.n_points >= 5 and bb.a[-1] < 1.0
    assert "res/b.npz" in lines[0] and out == ""


def test_robust_load_sigterm_is_not_a_solver_failure(tmp_path):
    rc, out, lines, sent = _run_and_signal(["robust-load", "--n-a0", "2"], tmp_path,
                                           signal.SIGTERM, "Ipopt")
    _assert_one_line_130(rc, lines, sent)
    assert out == ""


def test_study_interrupted_keeps_finished_cases(tmp_path):
    (tmp_path / "g.toml").write_text(
        '[defaults]\nmodel = "full"\nnh = 7\nnt = 240\nf_start_hz = 530.0\nf_end_hz = 570.0\n'
        '[grid]\nn0 = [600.0, 800.0, 1000.0, 1200.0, 1400.0, 1600.0]\n')
    rc, out, lines, sent = _run_and_signal(["study", "g.toml", "--workers", "1", "--compile",
                                            "off", "--out", "res"], tmp_path, signal.SIGTERM,
                                           "[1/6]")
    _assert_one_line_130(rc, lines, sent)
    assert "rerun the same command" in lines[0]
    assert len(list((tmp_path / "res/cases").glob("*.json"))) >= 1


@pytest.mark.parametrize("solver", ["pseudo", "paper"])
def test_trace_interrupted_carries_its_points(cyclic_small, solver):
    """In the library, Ctrl-C during a trace is a KeyboardInterrupt (a loop of traces stops)
    that carries the points accepted so far: each one a solution to the tolerance."""
    import numpy as np
    from casadi_hbm.continuation import TraceInterrupted
    from casadi_hbm.records import Record
    k_stop = 7

    def ctrl_c_at(X, omega, p, seen=[]):
        seen.append(omega)
        if len(seen) == k_stop:
            os.kill(os.getpid(), signal.SIGINT)    # a real SIGINT, handled by Python's default
        return 0.0

    res = cyclic_small
    p = res.system.p()
    opts = ch.ContinuationOptions(progress=False)
    with pytest.raises(KeyboardInterrupt) as e:
        ch.trace_frf(res, p, 545.0, 556.0, solver=solver, options=opts,
                     records=[Record("ctrl_c", ctrl_c_at)])
    assert isinstance(e.value, TraceInterrupted)
    br = e.value.branch
    assert br.status == "interrupted" and not br.converged
    assert k_stop - 1 <= br.n_points <= k_stop + 1
    assert f"after {br.n_points} points" in br.message
    fe = np.linalg.norm(res.excitation(p))
    for X, w in zip(br.X, br.omega):
        assert np.linalg.norm(res.residual(X, w, p)) / fe < 1e-8


def test_an_interrupt_swallowed_inside_casadi_is_still_an_interrupt():
    """CasADi may swallow the KeyboardInterrupt raised inside an evaluation and return with
    the error still set: Python then raises SystemError *from* it; that is an interrupt too."""
    from casadi_hbm.continuation import caused_by_interrupt
    try:
        try:
            raise KeyboardInterrupt
        except KeyboardInterrupt as ki:
            raise SystemError("<built-in function ...> returned a result with an exception "
                              "set") from ki
    except SystemError as e:
        assert caused_by_interrupt(e)
    assert not caused_by_interrupt(RuntimeError("a real failure"))


def test_a_swallowed_interrupt_still_ends_the_command_as_one(monkeypatch, capsys):
    """A Ctrl-C that something on the way catches (CasADi turns one inside its evaluations
    into its own exceptions) still ends the command with status 130 and one line."""
    from casadi_hbm import cli

    def swallowing(args):
        try:
            os.kill(os.getpid(), signal.SIGINT)
            time.sleep(1.0)
        except KeyboardInterrupt:
            pass                                    # as a solver's catch-all would
        return 0

    monkeypatch.setattr(cli, "_cmd_modes", swallowing)
    assert cli.main(["modes"]) == 130
    err = capsys.readouterr().err
    assert err.strip() == "casadi-hbm: interrupted"
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler   # restored


def test_swallowed_interrupt_prints_no_result(monkeypatch, capsys):
    """C++ code (CasADi, Ipopt) can swallow the KeyboardInterrupt that the handler raised in it
    while the computation goes on: the noted signal still ends the command as an interrupt, and
    nothing the command prints afterwards reaches stdout (CI once saw robust-load print its
    answer after a SIGTERM that arrived while an NLP was built)."""
    from casadi_hbm import _interrupts, cli

    def swallowing(args):
        print("before the signal")
        try:
            cli._interrupt(signal.SIGTERM, None)
        except KeyboardInterrupt:
            pass                                   # what a C++ catch-all does
        print("Ipopt: Solve_Succeeded")
        return 0
    ap = cli.build_parser()
    ap._subparsers._group_actions[0].choices["reproduce"].set_defaults(func=swallowing)
    monkeypatch.setattr(cli, "build_parser", lambda: ap)
    assert cli.main(["reproduce"]) == 130
    out, err = capsys.readouterr()
    assert out == "before the signal\n"
    assert err == "casadi-hbm: interrupted\n"
    with pytest.raises(KeyboardInterrupt):         # what the long computations check
        _interrupts.check()
    _interrupts.clear()
