"""`casadi-hbm fe-frf MODEL`: the friction FRF of a tuned FE sector from its matrix files, run by
the installed console script in an empty folder on models written by save_fe_model
(tests/fe_models.py): the lumped Table 1 sector in cylindrical frames gives `casadi-hbm frf`'s
peak, the truss ring with a contact pair gives FESector's own FRF; JSON keys, the default
window, exit 0 / 1 / 2, every bad flag named in one line."""
import contextlib
import importlib.util
import io
import json
import math
import re

import pytest

import casadi_hbm as ch
from casadi_hbm import cli
from casadi_hbm.fe.io import save_fe_model
from casadi_hbm.fe.sector import FESector
from casadi_hbm.harmonics import auto_nt
from conftest import run_cli
from fe_models import lumped_sector, sector

NB_RING = 5

JSON_KEYS = {"command", "model", "name", "ndof", "n_independent", "n_sectors", "engine_order",
             "law", "n_pairs", "n_modes", "hbm_dofs", "nodal_diameters", "peak_amp_m",
             "peak_freq_hz", "n_points", "converged", "status", "message", "nh", "nt",
             "harmonics", "fmin_hz", "fmax_hz", "f_bonded_hz", "kt", "kn", "mu", "n0", "a0",
             "e0", "damping", "condensed", "unknowns", "newton_iterations", "newton_per_point",
             "peak_at_edge", "read_s", "reduction_s", "reduction_total_s", "build_s", "trace_s", "peak_s",
             "wall_s"}


def _main(args):
    """casadi-hbm in this process (the same parser and code as the console script): (exit
    status, stdout, stderr)."""
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            rc = cli.main(args)
        except SystemExit as e:                  # argparse's own errors
            rc = e.code
    return rc, out.getvalue(), err.getvalue()


def _lumped_flags(disk):
    """fe-frf's flags for the Table 1 disk's root joint and excitation (from its fields)."""
    return ["--kt", repr(disk.kx), "--mu", repr(disk.mu), "--n0", repr(disk.n0),
            "--a0", repr(disk.a0), "--e0", repr(disk.e0), "--eo", str(disk.engine_order)]


@pytest.fixture
def lumped(tmp_path):
    save_fe_model(lumped_sector(ch.BladedDisk()), tmp_path / "lumped.mat")
    return tmp_path


@pytest.fixture
def ring(tmp_path):
    save_fe_model(sector(NB_RING, contact=True), tmp_path / "ring", format="mtx")
    return tmp_path


def test_lumped_table1_sector_file_gives_the_frf_peak(lumped):
    """The lumped Table 1 sector as a .mat file (cylindrical frames, Jenkins root joint chosen
    by --law auto) through fe-frf has `casadi-hbm frf`'s Nh 7 peak (same Nt rule)."""
    disk = ch.BladedDisk()
    lo, hi = ch.bladed_disk.F_RANGE_HZ
    rc, ref_out, _ = _main(["frf", "--json", "--no-estimate", "--nh", "7"])
    assert rc == 0
    ref = json.loads(ref_out)
    p = run_cli(["fe-frf", "lumped.mat", "--json", "--nh", "7", "--fmin", repr(lo),
                 "--fmax", repr(hi), *_lumped_flags(disk)], lumped)
    assert p.returncode == 0, p.stderr
    out = json.loads(p.stdout)
    assert set(out) == JSON_KEYS
    assert out["converged"] and out["status"] == "completed" and out["peak_at_edge"] is None
    assert p.stderr == ""
    assert out["law"] == "jenkins" and out["n_modes"] is None and out["damping"] is None
    assert out["nt"] == ref["nt"]
    assert abs(out["peak_amp_m"] / ref["peak_amp_m"] - 1) < 1e-6
    assert abs(out["peak_freq_hz"] / ref["peak_freq_hz"] - 1) < 1e-6
    assert out["nodal_diameters"] == [h * disk.engine_order % disk.n_sectors for h in range(8)]
    assert set(out["reduction_s"]) == {str(k) for k in set(out["nodal_diameters"])}
    assert out["n_points"] > 10 and out["newton_iterations"] >= out["n_points"]


def test_truss_ring_text_output_and_files_equal_the_api(ring):
    """The truss ring with a contact pair (Matrix Market + sidecar, friction3d): the text
    output has each stage time and the peak of FESector's own FRF of the same file; --csv
    written."""
    from casadi_hbm.fe.io import load_fe_model
    lo, hi, damping = 52.0, 53.0, (0.0, 2e-5)
    p = run_cli(["fe-frf", "ring", "--format", "mtx", "--nh", "1", "--fmin", str(lo),
                 "--fmax", str(hi), "--damping", ",".join(map(str, damping)),
                 "--csv", "out/r.csv"], ring)
    assert p.returncode == 0, p.stderr
    for word in ("read", "reduction ND 0", "ND 1", "residual build", "trace", "peak",
                 "completed", "friction3d", "unreduced"):
        assert word in p.stdout, (word, p.stdout)
    m = re.search(r"peak: response amplitude ([0-9.e+-]+) m at ([0-9.]+) Hz; (\d+) points, "
                  r"(\d+) Newton iterations", p.stdout)
    assert m, p.stdout
    fs = FESector(load_fe_model(ring / "ring", format="mtx"), engine_order=1, damping=damping)
    s = fs.system()
    res = ch.HBMResidual(s, nh=1, nt=auto_nt(1, NB_RING))
    br = ch.trace_frf(res, s.p(), lo, hi)
    pk = br.peak()
    assert abs(float(m.group(1)) / pk.value - 1) < 1e-6
    assert abs(float(m.group(2)) - pk.f_hz) < 1e-5
    assert int(m.group(3)) == br.n_points
    assert (ring / "out/r.csv").stat().st_size > 0 and "wrote out/r.csv" in p.stdout


@pytest.mark.slow
def test_plot_and_save_files(ring):
    p = run_cli(["fe-frf", "ring", "--format", "mtx", "--nh", "1", "--fmin", "52",
                 "--fmax", "53", "--damping", "0,2e-5", "--plot", "f/r", "--save", "f/r.npz",
                 "--quiet"], ring)
    assert p.returncode == 0, p.stderr
    assert (ring / "f/r").read_bytes()[:4] == b"\x89PNG"
    br = ch.Branch.load(ring / "f/r.npz")
    assert br.status == "completed" and br.n_points > 2


def test_incomplete_trace_exits_1_and_says_so(ring):
    """A trace stopped early (--max-points) exits 1, is labelled incomplete in the text, and
    its JSON has converged false; the default window is 0.9-1.03 x the first bonded ND 1
    mode that the force excites (here the lowest)."""
    p = run_cli(["fe-frf", "ring", "--format", "mtx", "--nh", "1", "--max-points", "3"], ring)
    assert p.returncode == 1, p.stderr
    assert "max_points" in p.stdout and "INCOMPLETE" in p.stdout
    assert "peak:" not in p.stdout
    rc, js, _ = _main(["fe-frf", str(ring / "ring"), "--format", "mtx", "--nh", "1",
                       "--max-points", "3", "--json"])
    out = json.loads(js)
    assert rc == 1 and not out["converged"] and out["status"] == "max_points"
    fs = FESector(sector(NB_RING, contact=True), engine_order=1)
    s = fs.system()
    f1 = ch.natural_frequencies_hz(s, s.p(), h=1, bonded=True)[0]
    assert out["f_bonded_hz"] == pytest.approx(f1, rel=1e-9)
    assert out["fmin_hz"] == pytest.approx(0.9 * f1, rel=1e-12)
    assert out["fmax_hz"] == pytest.approx(1.03 * f1, rel=1e-12)


@pytest.mark.parametrize("args, words", [
    (["garbage.mat"], ["MODEL garbage.mat", "cannot read it"]),
    (["lumped.mat", "--response-set", "tip"], ["--response-set tip", "no (non-empty) node set",
                                               "response"]),
])
def test_bad_model_file_or_node_set_exits_2_in_one_line(lumped, args, words):
    (lumped / "garbage.mat").write_text("not a MATLAB file")
    p = run_cli(["fe-frf", *args], lumped)
    assert p.returncode == 2 and "Traceback" not in p.stderr, p.stderr
    assert len(p.stderr.strip().splitlines()) == 1 and p.stdout == ""
    for w in words:
        assert w in p.stderr, p.stderr


BAD_FLAGS = [
    (["--format", "mat", "--sidecar", "none", "--eo", "1"], ["MODEL lumped.mat", "n_sectors"]),
    (["--law", "coulomb"], ["--law", "invalid choice"]),
    (["--law", "friction3d"], ["--law friction3d", "allowed jenkins"]),
    (["--format", "xyz"], ["--format", "invalid choice"]),
    (["--units", "furlong"], ["--units", "invalid choice"]),
    (["--eo", "30"], ["--eo = 30", "[0, 29]"]),
    (["--eo=-1"], ["--eo = -1"]),
    (["--contact-sets", "contact_blade"], ["--contact-sets", "BLADE,DISK"]),
    (["--contact-sets", "a,contact_disk"], ["--contact-sets a", "node set"]),
    (["--force-set", "nope"], ["--force-set nope", "node set"]),
    (["--force-dir", "0,1"], ["--force-dir", "X,Y,Z"]),
    (["--force-dir", "0,0,0"], ["--force-dir", "non-zero"]),
    (["--damping", "1"], ["--damping", "ALPHA,BETA"]),
    (["--damping=-1,0"], ["--damping alpha = -1"]),
    (["--n-modes", "x"], ["--n-modes", "none"]),
    (["--n-modes", "5"], ["--n-modes = 5", "[0, 0]", "interior"]),
    (["--kt", "0"], ["--kt = 0", "(0, inf)"]),
    (["--kn=-1"], ["--kn = -1", "[0, inf)"]),
    (["--mu", "nan"], ["--mu must be finite"]),
    (["--n0", "0"], ["--n0 = 0"]),
    (["--a0=-5"], ["--a0 = -5"]),
    (["--e0", "inf"], ["--e0 must be finite"]),
    (["--fmin", "556", "--fmax", "545"], ["--fmin = 556", "--fmax = 545"]),
    (["--fmin=-1"], ["--fmin = -1"]),
    (["--fmin", "3440", "--fmax", "3500"], ["--fmin", "rad/s"]),
    (["--nh", "0"], ["--nh = 0"]),
    (["--nt", "5"], ["--nt", "allowed [15,"]),
    (["--max-points", "1"], ["--max-points = 1"]),
    (["--sidecar", "missing.json"], ["--sidecar missing.json", "no such file"]),
    (["--csv", "sub/"], ["--csv sub/", "folder"]),
    (["--plot", "f.xyz"], ["--plot f.xyz", "unknown format"]),
]


@pytest.mark.parametrize("args, words", BAD_FLAGS, ids=lambda a: " ".join(a)
                         if isinstance(a, list) and a and a[0].startswith("--") else "")
def test_each_bad_flag_names_itself(lumped, monkeypatch, args, words):
    """Each bad flag: status 2, one line on stderr naming the flag (and what is allowed),
    nothing on stdout (in this process: the console script's code; the slow test below runs
    them all through the installed script)."""
    monkeypatch.chdir(lumped)
    rc, out, err = _main(["fe-frf", "lumped.mat", *args])
    assert rc == 2
    assert len(err.strip().splitlines()) == 1 and out == "", err
    for w in words:
        assert w in err, err


@pytest.mark.slow
def test_each_bad_flag_through_the_installed_script(lumped):
    for args, words in BAD_FLAGS + [(["blade:nope=1"], ["MODEL blade:nope=1"])]:
        model = [] if args[0].startswith("blade") else ["lumped.mat"]
        p = run_cli(["fe-frf", *model, *args], lumped)
        assert p.returncode == 2 and "Traceback" not in p.stderr, (args, p.stderr)
        assert len(p.stderr.strip().splitlines()) == 1 and p.stdout == "", (args, p.stderr)
        for w in words:
            assert w in p.stderr, (args, p.stderr)


HAS_CB = importlib.util.find_spec("casadi_hbm.fe.reduction") is not None


@pytest.mark.slow
@pytest.mark.skipif(not HAS_CB, reason="casadi_hbm.fe.reduction (issue 17 item 2) not merged")
def test_blade_generator_coarse(tmp_path):
    """The shipped blade-disk sector, coarse, Craig-Bampton per ND (--n-modes auto = 20): the
    model, the reduction per ND of each harmonic and the window around the first forced
    bonded mode are reported, and the exit status says whether the range was traced."""
    pytest.importorskip("gmsh")
    pytest.importorskip("skfem")
    spec = "blade:target_dofs=2000,n_contact=12"
    p = run_cli(["fe-frf", spec, "--nh", "1", "--json"], tmp_path, timeout=1200)
    assert p.returncode in (0, 1) and "Traceback" not in p.stderr, p.stderr
    out = json.loads(p.stdout)
    assert out["converged"] == (p.returncode == 0) == (out["status"] == "completed")
    assert out["n_pairs"] >= 12 and out["n_modes"] == 20 and out["engine_order"] == 1
    assert set(out["reduction_s"]) == {"0", "1"}
    # physical: x, y, z of both sides of every pair and of the force and response nodes
    assert out["hbm_dofs"] - 20 - 6 * out["n_pairs"] in (3, 6)
    assert out["fmin_hz"] == pytest.approx(0.9 * out["f_bonded_hz"], rel=1e-12)
    assert out["n_points"] > 0 and math.isfinite(out["peak_amp_m"])


def test_a_missing_model_file_is_named(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    rc, out, err = _main(["fe-frf", "nothere.mat"])
    assert rc == 2 and out == "" and len(err.strip().splitlines()) == 1
    assert "nothere.mat does not exist" in err, err


def test_a_peak_at_the_end_of_the_range_is_flagged(lumped, monkeypatch):
    """A range that stops below the resonance: the largest amplitude is at --fmax, which the
    JSON says (peak_at_edge) and a warning on stderr tells."""
    monkeypatch.chdir(lumped)
    disk = ch.BladedDisk()
    lo = ch.bladed_disk.F_RANGE_HZ[0]
    rc, out, err = _main(["fe-frf", "lumped.mat", "--json", "--fmin", repr(lo), "--fmax", "549",
                          *_lumped_flags(disk)])
    res = json.loads(out)
    assert rc == 0 and res["peak_at_edge"] == "--fmax"
    assert res["peak_freq_hz"] == pytest.approx(549.0, rel=1e-9)
    assert "warning" in err and "--fmax" in err
