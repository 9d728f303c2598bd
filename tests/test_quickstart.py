"""The first hour: relative output folders that do not exist yet are created (mkdir -p), by the
installed console script run in an empty working folder, as a new user types it.  (.ci/run also
runs the README's first command literally in a fresh clone and venv: .ci/quickstart.)"""
import json
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / ".ci"))
import readme_commands  # noqa: E402
from conftest import run_cli

README = (ROOT / "README.md").read_text(encoding="utf-8")


def test_quick_start_has_exactly_two_commands():
    cmds, _ = readme_commands.quick_start(README)
    assert cmds == ["pip install . && casadi-hbm reproduce", 'pip install ".[test]" && pytest']


def test_reproduce_default_out_in_an_empty_folder(tmp_path):
    """`casadi-hbm reproduce` (reduced settings) in a folder without out/: it writes what the
    README's quick start says, checked by the same code as .ci/quickstart."""
    p = run_cli(["reproduce", "--quick"], tmp_path)
    assert p.returncode == 0, p.stderr
    assert readme_commands.check_outputs(README, tmp_path) == 0
    assert json.loads((tmp_path / "out/reproduce/summary.json").read_text())


def test_study_relative_out_folders_are_created(tmp_path):
    (tmp_path / "small.toml").write_text(
        '[defaults]\nmodel = "cyclic"\nnh = 1\nnt = 32\n[grid]\nn0 = [1100.0]\n')
    p = run_cli(["study", "small.toml", "--quiet", "--workers", "1"], tmp_path)
    assert p.returncode == 0, p.stderr
    assert (tmp_path / "out/study/small/results.csv").is_file()
    p = run_cli(["study", "small.toml", "--quiet", "--workers", "1", "--out", "res/a"], tmp_path)
    assert p.returncode == 0, p.stderr
    assert (tmp_path / "res/a/results.csv").is_file()


@pytest.mark.parametrize("args", [["reproduce", "--quick", "--out", "f/sub"],
                                  ["frf", "--nh", "1", "--nt", "32", "--csv", "f/x.csv"]])
def test_an_output_below_a_file_is_refused_in_one_line(tmp_path, args):
    (tmp_path / "f").write_text("a file, not a folder")
    p = run_cli(args, tmp_path)
    assert p.returncode == 2
    assert "Traceback" not in p.stderr and len(p.stderr.strip().splitlines()) == 1
    assert args[-2] in p.stderr and "f" in p.stderr
