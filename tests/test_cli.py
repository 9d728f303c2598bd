"""The command line (cli.py) in-process and as ``python -m casadi_hbm``: modes and frf --json,
bad arguments in one line with status 2, JSON without NaN, a bad output path before tracing.
Help texts, paths and interrupts: test_cli_help.py, test_cli_paths.py, test_cli_interrupts.py."""
import json
import subprocess
import sys

import pytest

from casadi_hbm.cli import main


def test_modes_json(capsys):
    assert main(["modes", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["nd"] == list(range(16))
    assert round(out["frictionless_hz"][1], 2) == 549.07
    assert round(out["bonded_hz"][1], 2) == 551.76


@pytest.mark.parametrize("argv", [["modes", "--nd", "40"], ["modes", "--nd", "x"], ["nonsense"]])
def test_bad_arguments_one_line_status_2(argv):
    p = subprocess.run([sys.executable, "-m", "casadi_hbm", *argv], capture_output=True, text=True)
    assert p.returncode == 2
    assert "Traceback" not in p.stderr
    assert len(p.stderr.strip().splitlines()) == 1


def test_cli_frf_json(capsys, tmp_path):
    from casadi_hbm.cli import main
    rc = main(["frf", "--nh", "3", "--nt", "64", "--json", "--csv", str(tmp_path / "f.csv"),
               "--plot", str(tmp_path / "f.png")])
    out = json.loads(capsys.readouterr().out)
    assert rc == 0
    for k in ("peak_amp_m", "peak_freq_hz", "n_points", "wall_s", "converged", "model", "nh", "nt"):
        assert k in out
    assert out["converged"] is True and out["model"] == "cyclic" and out["nh"] == 3
    assert 5e-4 < out["peak_amp_m"] < 5e-3
    assert (tmp_path / "f.csv").exists() and (tmp_path / "f.png").stat().st_size > 1000


@pytest.mark.parametrize("argv", [["frf", "--fmin", "556", "--fmax", "545"], ["frf", "--n0", "-5"],
                                  ["frf", "--nh", "0"], ["frf", "--nh", "7", "--nt", "10"],
                                  ["frf", "--model", "half"]])
def test_cli_frf_bad_arguments(argv):
    import subprocess
    import sys
    p = subprocess.run([sys.executable, "-m", "casadi_hbm", *argv], capture_output=True, text=True)
    assert p.returncode == 2
    assert "Traceback" not in p.stderr and len(p.stderr.strip().splitlines()) == 1


def test_cli_bad_output_path_fails_before_tracing(tmp_path):
    import subprocess
    import sys
    (tmp_path / "f").write_text("a file, not a folder")
    p = subprocess.run([sys.executable, "-m", "casadi_hbm", "frf", "--csv",
                        str(tmp_path / "f" / "x.csv")], capture_output=True, text=True,
                       timeout=60)
    assert p.returncode == 2 and "Traceback" not in p.stderr and "--csv" in p.stderr


def test_cli_frf_with_a_2d_contact(capsys):
    """--contact friction2d at angle 0 is the paper's response; inclined with a stiff normal
    contact the peak rises (the normal force follows the motion)."""
    from casadi_hbm.cli import main
    out = {}
    for name, extra in (("paper", []), ("flat", ["--contact", "friction2d", "--kn", "1e8"]),
                        ("inclined", ["--contact", "2d", "--kn", "1e8",
                                      "--contact-angle", "20"])):
        rc = main(["frf", "--nh", "3", "--nt", "60", "--json", "--no-estimate", *extra])
        assert rc == 0
        out[name] = json.loads(capsys.readouterr().out)
    assert abs(out["flat"]["peak_amp_m"] / out["paper"]["peak_amp_m"] - 1) < 1e-9
    assert (out["paper"]["contact"], out["inclined"]["contact"]) == ("jenkins", "friction2d")
    assert out["inclined"]["kn"] == 1e8 and abs(out["inclined"]["contact_angle_deg"] - 20) < 1e-12
    assert out["inclined"]["peak_amp_m"] > 1.05 * out["paper"]["peak_amp_m"]
