"""casadi-hbm nma (the installed console script): the backbone of the Table 1 disk's ND1
nonlinear mode; its --json carries the same numbers as casadi_hbm.backbone called directly, its
limits are the linear stuck and free modes, its files are written; bad flags give one line and
status 2; an incomplete backbone says so (status 1).  The study studies/nonlinear_modes.py at
reduced settings (slow)."""
import json
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import casadi_hbm as ch
from casadi_hbm.bladed_disk import BladedDisk
from conftest import run_cli

ROOT = Path(__file__).resolve().parents[1]
SMALL = ["--nh", "3", "--nt", "60"]
"""Reduced settings of the runs here (the default, Nh = 7, is the command's)."""


def _api_backbone(n0, nd, nh, nt, amin, amax):
    """The backbone as the command computes it, through the public API."""
    disk = BladedDisk(n0=n0, e0=0.0, engine_order=nd)
    res = ch.HBMResidual(disk.system("cyclic"), nh=nh, nt=nt)
    near = disk.modes()["bonded_hz"][nd]
    return ch.backbone(res, res.system.p(), amin, amax, near_hz=near, norm="tip"), disk


@pytest.fixture(scope="module")
def json_run(tmp_path_factory):
    cwd = tmp_path_factory.mktemp("nma")
    p = run_cli(["nma", "--json", *SMALL, "--csv", "out/b.csv", "--plot", "out/b.png",
                 "--save", "out/b.npz"], cwd)
    return p, cwd


def test_json_is_the_api_backbone(json_run):
    p, cwd = json_run
    assert p.returncode == 0, p.stderr
    assert "Traceback" not in p.stderr
    out = json.loads(p.stdout)
    amin, amax = out["amin"], out["amax"]
    bb, disk = _api_backbone(out["n0"], out["nd"], 3, 60, amin, amax)
    assert (out["status"], out["success"], out["nd"], out["n0"]) == ("complete", True, 1,
                                                                     BladedDisk.n0)
    for key in ("a", "freq_hz", "zeta", "omega", "xi"):
        np.testing.assert_allclose(out[key], getattr(bb, key), rtol=1e-9, err_msg=key)
    assert out["counters"]["points"] == len(bb.a) == len(out["a"])
    # the limits: the linear ND1 stuck and free modes of BladedDisk.modes
    lin = disk.modes()
    stuck, free = out["f_bonded_hz"], out["f_free_hz"]
    assert stuck == pytest.approx(lin["bonded_hz"][1], rel=1e-9)
    assert free == pytest.approx(lin["frictionless_hz"][1], rel=1e-9)
    f = np.array(out["freq_hz"])
    assert abs(f[0] - stuck) < 1e-3 * (stuck - free)          # stuck at --amin (C shifts it)
    assert free < f[-1] < free + 0.05 * (stuck - free)        # nearly free at --amax
    assert out["a"][0] == pytest.approx(amin) and out["a"][-1] == pytest.approx(amax)
    # the damping ratio rises from the linear modal damping to a maximum in between
    z = np.array(out["zeta"])
    k = int(np.argmax(z))
    assert 0 < k < len(z) - 1 and z[k] > 3 * z[0]
    assert out["max_zeta"] == z[k] and out["max_zeta_a"] == out["a"][k]
    # the damping peaks just beyond the slip onset: where the joint's relative amplitude
    # reaches mu N0 / kx (the stuck mode's tip-to-joint ratio from the first point's shape)
    X0 = bb.X[0].reshape(4, -1)[:, 1:3]                     # harmonic 1 of tip, mid, root, disk
    joint_per_tip = np.hypot(*(X0[2] - X0[3])) / np.hypot(*X0[0])
    onset = BladedDisk.mu * BladedDisk.n0 / BladedDisk.kx / joint_per_tip
    assert 1.0 < out["max_zeta_a"] / onset < 4.0
    # the table: the points nearest to 10 log-spaced amplitudes, from amin to amax
    rows = out["table"]
    assert len(rows) == 10 and (rows[0]["index"], rows[-1]["index"]) == (0, len(bb.a) - 1)
    assert (rows[0]["stick"], rows[0]["slip"]) == (1.0, 0.0)      # stuck at amin
    assert rows[-1]["slip"] > 0.5 and all(r["open"] == 0.0 for r in rows)  # slips at amax
    gap = np.log(amax / amin) / 9
    for j, r in enumerate(rows):
        i = r["index"]
        assert (r["a"], r["freq_hz"], r["zeta"]) == (out["a"][i], out["freq_hz"][i],
                                                     out["zeta"][i])
        steps = np.abs(np.diff(np.log(bb.a)))
        assert abs(np.log(r["a"] / amin) - j * gap) <= steps.max()
    for key in ("nh", "nt", "contact", "kn", "contact_angle_deg", "message", "wall_s"):
        assert key in out, key
    assert (out["nh"], out["nt"], out["contact"]) == (3, 60, "jenkins")


def test_files_are_written(json_run):
    p, cwd = json_run
    png = cwd / "out" / "b.png"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 10000
    out = json.loads(p.stdout)
    rows = np.genfromtxt(cwd / "out" / "b.csv", names=True, delimiter=",")
    np.testing.assert_allclose(rows["freq_hz"], out["freq_hz"], rtol=1e-9)
    np.testing.assert_allclose(rows["zeta"], out["zeta"], rtol=1e-9)
    back = ch.Backbone.load(cwd / "out" / "b.npz")
    np.testing.assert_allclose(back.a, out["a"], rtol=1e-12)


def test_text_output(tmp_path):
    p = run_cli(["nma", *SMALL, "--n0", "600"], tmp_path)
    assert p.returncode == 0, p.stderr
    j = json.loads(run_cli(["nma", *SMALL, "--n0", "600", "--json"], tmp_path).stdout)
    lines = p.stdout.splitlines()
    assert lines[0].startswith("complete:")
    assert (f"stuck (bonded) {j['f_bonded_hz']:.4f} Hz, free (frictionless) "
            f"{j['f_free_hz']:.4f} Hz") in p.stdout
    for r in j["table"]:
        assert (f"{r['a']:>18.4e} {r['freq_hz']:>15.5f} {100 * r['zeta']:>14.5f} "
                f"{100 * r['slip']:>9.1f}") in lines
    assert f"largest damping ratio {100 * j['max_zeta']:.5f} %" in p.stdout
    assert "incomplete" not in p.stdout and p.stderr == "" and j["starts_stuck"] is True


def test_a_backbone_that_starts_slipping_is_flagged(tmp_path):
    """--amin above the slip onset (mu N0 / kx at the joint, ~0.15 mm of tip at 300 N): the
    first point already slips, the JSON says so and the text warns on stderr."""
    args = ["nma", *SMALL, "--n0", "300", "--amin", "1e-3", "--amax", "1e-2"]
    j = json.loads(run_cli([*args, "--json"], tmp_path).stdout)
    assert j["starts_stuck"] is False and j["table"][0]["slip"] > 0
    p = run_cli(args, tmp_path)
    assert p.returncode == 0
    assert p.stderr.startswith("casadi-hbm: warning: the joint already slips at --amin 0.001 m")


def test_backbones_of_two_loads_are_one_curve(tmp_path):
    """The Jenkins joint at a constant normal load is homogeneous, f(k r; k N0) = k f(r; N0),
    and the rest is linear: the backbone at 10 N0 over 10 times the amplitudes is the same
    curve (frequency and damping ratio at every point, to the solver's tolerance)."""
    runs = []
    for n0, amin, amax in (("300", "1e-5", "1e-2"), ("3000", "1e-4", "1e-1")):
        p = run_cli(["nma", *SMALL, "--n0", n0, "--amin", amin, "--amax", amax, "--json"],
                    tmp_path)
        assert p.returncode == 0, p.stderr
        runs.append(json.loads(p.stdout))
    lo, hi = runs
    assert len(lo["a"]) == len(hi["a"])
    np.testing.assert_allclose(np.array(hi["a"]) / np.array(lo["a"]), 10.0, rtol=1e-12)
    np.testing.assert_allclose(hi["freq_hz"], lo["freq_hz"], rtol=1e-12)
    np.testing.assert_allclose(hi["zeta"], lo["zeta"], rtol=1e-9)
    assert hi["max_zeta_a"] / lo["max_zeta_a"] == pytest.approx(10.0, rel=1e-12)


def test_an_incomplete_backbone_says_so(tmp_path):
    """--max-points 5 stops the backbone early: status 1, the points it has in the files, the
    text says it is incomplete and how far it got."""
    p = run_cli(["nma", *SMALL, "--max-points", "5", "--csv", "b.csv"], tmp_path)
    assert p.returncode == 1, p.stderr
    assert p.stdout.startswith("failed: max_points = 5 reached")
    rows = np.genfromtxt(tmp_path / "b.csv", names=True, delimiter=",")
    assert len(rows) == 5
    assert (f"the backbone is incomplete: it reaches a tip amplitude of {rows['a'][-1]:.4e} m"
            in p.stdout)
    j = run_cli(["nma", *SMALL, "--max-points", "5", "--json"], tmp_path)
    assert j.returncode == 1
    out = json.loads(j.stdout)
    assert (out["status"], out["success"], out["counters"]["points"]) == ("failed", False, 5)


@pytest.mark.parametrize("args, words", [
    (["--nd", "16"], ["--nd = 16", "[0, 15]"]),
    (["--nd", "x"], ["--nd", "invalid int value"]),
    (["--mode", "4"], ["--mode = 4", "[0, 3]"]),
    (["--amin", "0"], ["--amin = 0", "(0, inf)", "m"]),
    (["--amax=-1e-3"], ["--amax = -0.001", "(0, inf)"]),
    (["--amin", "1e-2", "--amax", "1e-3"], ["--amin = 0.01", "--amax = 0.001"]),
    (["--amax", "nan"], ["--amax must be finite"]),
    (["--n0", "0"], ["--n0 = 0", "(0, inf)"]),
    (["--nh", "0"], ["--nh = 0", "[1, 200]"]),
    (["--nh", "7", "--nt", "10"], ["--nt = 10", "[15, "]),
    (["--nt", "many"], ["--nt", "'auto'"]),
    (["--max-points", "1"], ["--max-points = 1", "[2, inf)"]),
    (["--kn", "1e8"], ["--kn needs --contact friction2d"]),
    (["--contact", "2d", "--contact-angle", "90"], ["--contact-angle = 90", "[0, 90)"]),
    (["--plot", "b.xyz"], ["--plot b.xyz", "unknown format"]),
    (["--csv", "f/b.csv"], ["--csv f/b.csv", "not a writable folder"]),
])
def test_bad_flags_one_line_status_2(tmp_path, args, words):
    (tmp_path / "f").write_text("a file, not a folder")
    p = run_cli(["nma", *args], tmp_path)
    assert p.returncode == 2, (p.stdout, p.stderr)
    assert "Traceback" not in p.stderr and p.stdout == ""
    assert len(p.stderr.strip().splitlines()) == 1, p.stderr
    for w in words:
        assert w in p.stderr, p.stderr
    assert not any(tmp_path.glob("b.*"))


@pytest.mark.slow
def test_study_script_quick(tmp_path):
    """studies/nonlinear_modes.py --quick as a script, warnings as errors: every backbone
    complete, the damping peak at a tip amplitude that grows with N0 (the slip onset mu N0 / kx),
    the CSV and the figure written."""
    env = os.environ | {"MPLBACKEND": "Agg"}
    p = subprocess.run([sys.executable, "-W", "error", str(ROOT / "studies" / "nonlinear_modes.py"),
                        "--quick", "--out", str(tmp_path)], capture_output=True, text=True,
                       env=env, timeout=600)
    assert p.returncode == 0, p.stdout + p.stderr
    s = json.loads((tmp_path / "nonlinear_modes.json").read_text())
    loads = s["loads"]
    assert all(r["status"] == "complete" for r in loads)
    a = [r["zeta_max_a_m"] for r in loads]
    n0 = [r["n0_n"] for r in loads]
    assert a[1] / a[0] == pytest.approx(n0[1] / n0[0], rel=0.2)      # the peak scales with N0
    assert (tmp_path / "nonlinear_modes.png").stat().st_size > 10000
    rows = np.genfromtxt(tmp_path / "nonlinear_modes.csv", names=True, delimiter=",")
    assert len(rows) == sum(r["points"] for r in loads)
    assert all(math.isfinite(v) for v in rows["zeta"])
    assert f"{100 * loads[0]['zeta_max']:>9.5f}" in p.stdout


@pytest.mark.slow
def test_docs_quote_the_study_output(tmp_path):
    """docs/nonlinear-modes.md quotes the output of the study's command: every line but the
    timings is what the study prints now."""
    import re
    import shlex
    page = (ROOT / "docs" / "nonlinear-modes.md").read_text(encoding="utf-8")
    m = re.search(r"```bash\n(python studies/nonlinear_modes.py[^\n]*)\n```\s*```text\n(.*?)```",
                  page, re.S)
    assert m, "the page no longer quotes the study's command and output"
    args = shlex.split(m.group(1))[2:]
    out_dir = args[args.index("--out") + 1]
    p = subprocess.run([sys.executable, "-W", "error", str(ROOT / "studies" / "nonlinear_modes.py"),
                        *args], cwd=tmp_path, capture_output=True, text=True, timeout=900,
                       env=os.environ | {"MPLBACKEND": "Agg"})
    assert p.returncode == 0, p.stdout + p.stderr
    quoted = [ln for ln in m.group(2).splitlines() if not ln.startswith("time:")]
    printed = [ln for ln in p.stdout.splitlines() if not ln.startswith("time:")]
    assert quoted == printed
    assert (tmp_path / out_dir / "nonlinear_modes.png").is_file()
    readme = (ROOT / "README.md").read_text(encoding="utf-8")
    section = readme[readme.index("## Nonlinear modes"):]
    table = re.search(r"```text\n(.*?)```", section, re.S).group(1).splitlines()
    assert table and all(ln in printed for ln in table), "README's table is not the study's"
