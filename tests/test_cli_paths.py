"""Output paths are checked before the work starts, naming the option; every output file is
written exactly at the path given (missing folders created; --plot takes its format from the
extension, none meaning PNG); a trace without points never replaces an earlier result; study
files respect the umask.  The installed console script runs in a temporary folder."""
import argparse
import os
import shutil
import stat
import subprocess

import numpy as np
import pytest

import casadi_hbm as ch
from casadi_hbm import cli
from conftest import run_cli

SMALL = ["frf", "--nh", "1", "--nt", "32", "--quiet"]
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def _one_line_error(p, *words):
    assert p.returncode == 2, p.stderr
    assert "Traceback" not in p.stderr and len(p.stderr.strip().splitlines()) == 1, p.stderr
    assert p.stdout == ""                         # refused before any work
    for w in words:
        assert w in p.stderr, p.stderr


@pytest.mark.parametrize("option", ["--csv", "--save", "--plot"])
def test_a_folder_as_output_file_is_refused_before_the_trace(tmp_path, option):
    (tmp_path / "d").mkdir()
    _one_line_error(run_cli(SMALL + [option, "d"], tmp_path), option, "d", "folder")
    _one_line_error(run_cli(SMALL + [option, str(tmp_path)], tmp_path), option, "folder")


@pytest.mark.parametrize("option", ["--csv", "--save", "--plot"])
def test_an_empty_path_is_an_error(tmp_path, option):
    _one_line_error(run_cli(SMALL + [option, ""], tmp_path), option, "empty")


def test_unknown_plot_format_is_refused_before_the_trace(tmp_path):
    p = run_cli(SMALL + ["--plot", "bad.xyz"], tmp_path)
    _one_line_error(p, "--plot", "bad.xyz", "'.xyz'")
    for ext in cli.plot_formats():                # the allowed list is matplotlib's own
        assert ext in p.stderr
    assert not (tmp_path / "bad.xyz").exists()


def test_files_are_written_exactly_at_the_path_given(tmp_path):
    p = run_cli(SMALL + ["--csv", "a/b/table", "--save", "sub", "--plot", "noext"], tmp_path)
    assert p.returncode == 0, p.stderr
    assert sorted(os.listdir(tmp_path / "a" / "b"))[0] == "table"     # folders created
    assert not (tmp_path / "sub.npz").exists() and not (tmp_path / "noext.png").exists()
    br = ch.Branch.load(tmp_path / "sub")
    assert br.status == "completed" and br.n_points > 2
    assert (tmp_path / "noext").read_bytes()[:8] == PNG_MAGIC           # no extension: PNG
    for path in ("a/b/table", "sub", "noext"):
        assert f"wrote {path}" in p.stdout


def test_plot_format_from_the_extension(tmp_path):
    p = run_cli(SMALL + ["--plot", "f.svg"], tmp_path)
    assert p.returncode == 0, p.stderr
    assert b"<svg" in (tmp_path / "f.svg").read_bytes()[:2000]


def test_a_failed_trace_keeps_its_points_with_an_honest_status(tmp_path):
    """Nt = 2 Nh + 1 (no oversampling) makes the corrector fail part way: the points up to
    there are written, with the status that says so, and the exit status is 1."""
    p = run_cli(["frf", "--nh", "1", "--nt", "3", "--quiet", "--save", "b.npz"], tmp_path)
    assert p.returncode == 1, p.stderr
    br = ch.Branch.load(tmp_path / "b.npz")
    assert br.status == "step_too_small" and br.n_points > 0
    assert br.status in p.stdout and "nan" not in p.stdout


def test_a_trace_without_points_does_not_replace_earlier_files(tmp_path):
    old = {"x.csv": "an earlier result\n", "x.npz": "an earlier branch\n"}
    for name, text in old.items():
        (tmp_path / name).write_text(text)
    args = argparse.Namespace(csv=str(tmp_path / "x.csv"), save=str(tmp_path / "x.npz"),
                              plot=None, model="cyclic", nh=1, nt=32, n0=1.0, a0=0.0)
    empty = ch.Branch(omega=np.zeros(0), X=np.zeros((0, 12)), s=np.zeros(0), ds=np.zeros(0),
                      newton_iterations=np.zeros(0, int), residual_norm=np.zeros(0),
                      status="start_failed", message="Newton failed at the start frequency")
    written, note = cli._write_frf_files(args, empty)
    assert written == [] and "--csv" in note and "--save" in note and "not written" in note
    for name, text in old.items():
        assert (tmp_path / name).read_text() == text


@pytest.mark.parametrize("umask", [0o022, 0o027, 0o002])
def test_study_files_respect_the_umask(tmp_path, umask):
    (tmp_path / "g.toml").write_text('[defaults]\nnh = 1\nnt = 32\n[grid]\nn0 = [1100.0]\n')
    p = run_cli(["study", "g.toml", "--quiet", "--workers", "1", "--out", "res"], tmp_path,
             umask=umask)
    assert p.returncode == 0, p.stderr
    want = 0o666 & ~umask
    files = [f for f in (tmp_path / "res").rglob("*") if f.is_file()]
    assert {f.name for f in files} >= {"results.csv", "study.json"}
    assert any(f.suffix == ".npz" for f in files) and any(f.suffix == ".json" for f in files)
    for f in files:
        assert stat.S_IMODE(f.stat().st_mode) == want, (f, oct(f.stat().st_mode))


def test_tilde_and_symbolic_links(tmp_path):
    """`--csv=~/x` (which the shell leaves alone) is the home folder's; a link to a file in a
    missing folder writes the target, creating its folder."""
    home = tmp_path / "home"
    home.mkdir()
    (tmp_path / "link.csv").symlink_to("missing/target.csv")
    exe = shutil.which("casadi-hbm")
    p = subprocess.run([exe, *SMALL, "--csv=~/r/b.csv", "--save", "link.csv"], cwd=tmp_path,
                       env=os.environ | {"HOME": str(home)}, capture_output=True, text=True,
                       timeout=300)
    assert p.returncode == 0, p.stderr
    assert (home / "r" / "b.csv").is_file() and not (tmp_path / "~").exists()
    assert ch.Branch.load(tmp_path / "missing" / "target.csv").converged


def test_reproduce_out_that_is_a_file(tmp_path):
    (tmp_path / "afile").write_text("x")
    _one_line_error(run_cli(["reproduce", "--out", "afile"], tmp_path), "--out afile", "is a file")
