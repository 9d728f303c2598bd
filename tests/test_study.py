"""The study runner: rows equal independent single traces, resume after kill -9 gives the same
table, the table does not depend on the number of workers, Dask runs the same study.

Small cases: 6 sectors, Nh = 2, Nt = 30 (a multiple of Nb = 6: the tuned full model samples
the friction law like the cyclic model), about 0.5 s per full-model response."""
import contextlib
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

import casadi_hbm as ch
from casadi_hbm import study as st
from casadi_hbm.cli import main
from casadi_hbm.harmonics import NT_MAX

ROOT = Path(__file__).resolve().parents[1]
SMALL = {"n_sectors": 6, "nh": 2, "nt": 30, "f_start_hz": 577.0, "f_end_hz": 586.0, "model": "full"}
GRID_TOML = """
[defaults]
model = "full"
n_sectors = 6
nh = 2
nt = 30
f_start_hz = 577.0
f_end_hz = 586.0

[grid]
n0 = [700.0, 1124.0]
mistuning_level = [0.0, 0.02]
mistuning_seed = [1, 2]

[[cases]]
model = "cyclic"
n0 = 1124.0
a0 = 300.0
"""


def _env():
    # the package is installed (pip install -e .): no PYTHONPATH
    return os.environ | {"OPENBLAS_NUM_THREADS": "1"}


def _cases():
    return st.case_grid({"n0": [700.0, 1124.0], "mistuning_level": [0.0, 0.02],
                    "mistuning_seed": [1, 2]}, **SMALL) + [
        st.Case(**(SMALL | {"model": "cyclic", "n0": 1124.0, "a0": 300.0}))]


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """The uninterrupted study, in this process (workers=1)."""
    out = tmp_path_factory.mktemp("reference")
    return st.run_study(_cases(), out, workers=1), out


def test_grid_order_and_merged_tuned_seeds():
    cases = _cases()
    # level 0: the seed is irrelevant, both seeds give one case
    assert [(c.n0, c.mistuning_level, c.mistuning_seed) for c in cases[:6]] == [
        (700.0, 0.0, 0), (700.0, 0.02, 1), (700.0, 0.02, 2),
        (1124.0, 0.0, 0), (1124.0, 0.02, 1), (1124.0, 0.02, 2)]
    assert len({st.case_id(c) for c in cases}) == len(cases) == 7


def test_rows_equal_single_traces(reference):
    result, out = reference
    assert result.n_cases == 7 and result.n_run == 7 and result.n_skipped == 0
    rows = st.read_table(out / "results.csv")
    assert [int(r["case_index"]) for r in rows] == list(range(7))
    cases = _cases()
    for r, c in zip(rows, cases):
        assert r["case_id"] == st.case_id(c) and r["status"] == "completed"
    # independent truth: trace the mistuned case (700 N, 2 %, seed 2) directly
    c = cases[2]
    disk = ch.BladedDisk.mistuned(level=0.02, seed=2, n_sectors=6)
    res = ch.HBMResidual(disk.system("full"), nh=2, nt=30)
    br = ch.trace_frf(res, res.system.p(N0=700.0), 577.0, 586.0,
                      options=ch.ContinuationOptions(progress=False))
    amp, f, X, w = br.peak("tip_amp_m")
    assert float(rows[2]["peak_amp_m"]) == pytest.approx(amp, rel=1e-12)
    assert float(rows[2]["peak_freq_hz"]) == pytest.approx(f, rel=1e-12)
    blades = ch.blade_amplitudes(res)(X, w, res.system.p(N0=700.0))
    assert int(rows[2]["worst_blade"]) == int(np.argmax(blades))
    tuned = ch.HBMResidual(ch.BladedDisk(n_sectors=6).system("cyclic"), nh=2, nt=30)
    tb = ch.trace_frf(tuned, tuned.system.p(N0=700.0), 577.0, 586.0,
                      options=ch.ContinuationOptions(progress=False))
    assert float(rows[2]["magnification"]) == pytest.approx(amp / tb.peak()[0], rel=1e-12)
    # the tuned full model reproduces its cyclic reference
    for i in (0, 3):
        assert float(rows[i]["magnification"]) == pytest.approx(1.0, abs=1e-8)
    # the branch files hold the traced responses, every blade's among them
    b = ch.Branch.load(out / rows[2]["branch_file"])
    assert b.n_points == br.n_points and np.array_equal(b.omega, br.omega)
    assert b.records["blade_amp_m"].shape == (b.n_points, 6)
    assert c.mistuned and json.loads((out / "study.json").read_text())["cases"][2]["case_id"] \
        == rows[2]["case_id"]


def test_rerun_skips_finished_cases(reference, tmp_path):
    _, out = reference
    before = (out / "results.csv").read_text()
    r = st.run_study(_cases(), out, workers=1)
    assert r.n_run == 0 and r.n_skipped == 7 and r.wall_s < 1.0
    assert (out / "results.csv").read_text() == before


def _children(pid):
    out = []
    for d in Path("/proc").iterdir():
        try:
            stat = (d / "stat").read_text()
        except (OSError, ValueError):
            continue
        fields = stat.rsplit(")", 1)[1].split()
        if d.name.isdigit() and int(fields[1]) == pid:
            out.append(int(d.name))
    return out


def _alive(pid):
    try:
        return (Path("/proc") / str(pid) / "stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="needs /proc (Linux)")
@pytest.mark.slow
def test_killed_study_resumes_to_the_same_table(reference, tmp_path):
    """kill -9 of the CLI (a 2-process pool) in the middle, then rerun: the same table as the
    uninterrupted in-process run (timing aside), and the orphaned workers exit."""
    grid = tmp_path / "grid.toml"
    grid.write_text(GRID_TOML)
    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "casadi_hbm", "study", str(grid), "--out", str(out),
           "--workers", "2", "--compile", "off", "--quiet"]     # like the VM reference
    proc = subprocess.Popen(cmd, env=_env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            start_new_session=True)
    try:
        t0 = time.time()
        while len(list(out.glob("cases/*.json"))) < 3:
            assert proc.poll() is None, proc.communicate()
            assert time.time() - t0 < 120
            time.sleep(0.02)
        workers = [c for c in _children(proc.pid) if b"spawn_main" in
                   (Path("/proc") / str(c) / "cmdline").read_bytes()]
        os.kill(proc.pid, signal.SIGKILL)             # the parent only, not its workers
        proc.communicate()
        assert len(workers) == 2
        t0 = time.time()
        while any(_alive(w) for w in workers):
            assert time.time() - t0 < 10, "pool workers outlived their killed parent"
            time.sleep(0.1)
    finally:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGKILL)
    n_done = len(list(out.glob("cases/*.json")))
    assert 3 <= n_done < 7
    # what is on disk is a valid table of finished rows only
    partial = st.read_table(out / "results.csv")
    assert all(r["status"] == "completed" for r in partial) and len(partial) <= n_done
    p = subprocess.run(cmd[:-1] + ["--json"], env=_env(), capture_output=True, text=True,
                       timeout=120)
    assert p.returncode == 0, p.stderr
    summary = json.loads(p.stdout)
    assert summary["n_skipped"] == n_done and summary["n_run"] == 7 - n_done
    # independent of the interruption and of the number of workers (reference: in-process)
    assert st.read_table(out / "results.csv", drop_timing=True) == \
        st.read_table(reference[1] / "results.csv", drop_timing=True)


def test_dask_local_cluster(reference, tmp_path):
    distributed = pytest.importorskip("distributed")
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=False,
                                  dashboard_address=None) as cluster, \
            distributed.Client(cluster) as client:
        r = st.run_study(_cases()[:3], tmp_path, executor=client.get_executor())
    assert r.n_run == 3
    assert st.read_table(tmp_path / "results.csv", drop_timing=True) == \
        st.read_table(reference[1] / "results.csv", drop_timing=True)[:3]


@pytest.mark.parametrize("spec, words", [
    ({"grid": {"n0": [600.0], "nx": [1]}}, ["unknown key 'nx'", "[grid]"]),
    ({"defaults": {"f_start": 540.0}, "grid": {"n0": [600.0]}}, ["'f_start' is now 'f_start_hz'"]),
    ({"defaults": {"model": "cyclic"}, "grid": {"mistuning_level": [0.01]}},
     ["mistuning_level", "full"]),
    ({"grid": {"mistuning_level": [0.5]}, "defaults": {"model": "full"}},
     ["mistuning_level = 0.5", "[0, 0.2]"]),
    ({"grid": {"nt": [5]}, "defaults": {"nh": 3}}, ["nt = 5", f"[7, {NT_MAX}]", "2*Nh+1"]),
    ({"grid": {"n0": {"start": 600, "stop": 900}}}, ["n0", "start, stop, num"]),
    ({"grid": {"n0": []}}, ["n0", "empty"]),
    ({"options": {"tol": 1.0}, "grid": {"n0": [600.0]}}, ["tol = 1", "0.01]"]),
    ({"sweep": {}}, ["unknown table [sweep]"]),
    ({"defaults": {"n0": 600.0}}, ["no cases"]),
])
def test_bad_specs_name_the_problem(spec, words):
    with pytest.raises(ValueError) as e:
        st.cases_from_spec(spec)
    for w in words:
        assert w in str(e.value)


def test_grid_ranges_and_stable_ids():
    cases, _ = st.cases_from_spec({"grid": {"n0": {"start": 600, "stop": 1000, "num": 3}}})
    assert [c.n0 for c in cases] == [600.0, 800.0, 1000.0]
    # the id is a hash of the inputs: the same in another process
    code = ("from casadi_hbm.study import Case, case_id; "
            "print(case_id(Case(n0=800, model='full', mistuning_level=0.01, mistuning_seed=4)))")
    p = subprocess.run([sys.executable, "-c", code], env=_env(), capture_output=True, text=True)
    assert p.stdout.strip() == st.case_id(st.Case(n0=800.0, model="full", mistuning_level=0.01,
                                                  mistuning_seed=4))
    assert st.case_id(st.Case()) != st.case_id(st.Case(), ch.ContinuationOptions(tol=1e-8))


@pytest.mark.parametrize("content, args, words", [
    (None, [], ["does not exist"]),
    ("[grid]\nn0 = [600.0]\nfoo = 1\n", [], ["unknown key 'foo'"]),
    ("[grid\n", [], ["not valid TOML"]),
    ("[grid]\nn0 = [600.0]\n", ["--out", "{tmp}/g.toml/sub"], ["--out", "not a writable folder"]),
    ("[grid]\nn0 = [600.0]\na0 = [-2.0]\n", [], ["a0 = -2", "[0, inf)"]),
    ("[grid]\nn0 = [-600.0]\n", [], ["n0 = -600", "(0, inf)"]),
    ("[grid]\nn0 = [0.0]\n", [], ["n0 = 0", "(0, inf)"]),
    ("[grid]\nn0 = [600.0]\n", ["--workers", "0"], ["--workers"]),
])
def test_cli_bad_input_one_line_status_2(tmp_path, capsys, content, args, words):
    grid = tmp_path / "g.toml"
    if content is not None:
        grid.write_text(content)
    args = [a.replace("{tmp}", str(tmp_path)) for a in args]
    assert main(["study", str(grid), "--out", str(tmp_path / "out"), *args]) == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1
    for w in words:
        assert w in err


@pytest.mark.slow
def test_mistuning_study_script_quick(tmp_path):
    """studies/mistuning.py at reduced settings, as a script, with warnings as errors."""
    out = tmp_path / "mis"
    cmd = [sys.executable, "-W", "error", str(ROOT / "studies" / "mistuning.py"), "--quick",
           "--seeds", "2", "--workers", "1", "--out", str(out)]
    p = subprocess.run(cmd, env=_env() | {"MPLBACKEND": "Agg"}, capture_output=True, text=True,
                       cwd=tmp_path, timeout=120)
    assert p.returncode == 0, p.stderr
    assert (out / "mistuning.png").stat().st_size > 0
    rows = st.read_table(out / "magnification.csv")
    assert [(float(r["n0"]), float(r["mistuning_level"]), int(r["count"])) for r in rows] == [
        (600.0, 0.0, 1), (600.0, 0.02, 2), (1124.0, 0.0, 1), (1124.0, 0.02, 2)]
    assert float(rows[0]["mean"]) == pytest.approx(1.0, abs=1e-8)     # tuned full = cyclic
    assert "stay optimal when mistuned? " in p.stdout


def test_case_defaults_are_the_disks_and_the_default_range():
    """Case re-types nothing: its defaults are BladedDisk's (Table 1) and F_RANGE_HZ."""
    from casadi_hbm.bladed_disk import F_RANGE_HZ
    c, d = st.Case(), ch.BladedDisk()
    assert (c.n0, c.a0, c.e0, c.mu, c.kx, c.n_sectors) == (d.n0, d.a0, d.e0, d.mu, d.kx,
                                                          d.n_sectors)
    assert (c.f_start_hz, c.f_end_hz) == F_RANGE_HZ


def test_case_harmonic_set_gives_the_full_lists_answer_and_keeps_old_ids():
    """A case with the odd harmonics (exact at A0 = 0, where the loop is symmetric) gives the
    0..Nh case's peak; the default case's id is the hash of its fields without the new
    ``harmonics`` key, so study folders written before it resume."""
    import hashlib
    import json
    from dataclasses import asdict

    odd = st.Case(a0=0.0, harmonics="odd:7")
    full = st.Case(a0=0.0, nh=7)
    assert (odd.nh, odd.harmonics, odd.harmonic_set()) == (7, "1,3,5,7", (1, 3, 5, 7))
    assert odd.structure() != full.structure() and st.case_id(odd) != st.case_id(full)
    r_odd, b_odd = st.run_case(odd)
    r_full, _ = st.run_case(full)
    assert r_odd["status"] == r_full["status"] == "completed"
    assert b_odd.X.shape[1] == 4 * 8          # 4 DOFs x (4 harmonics x cos, sin): no mean
    assert r_odd["peak_amp_m"] == pytest.approx(r_full["peak_amp_m"], rel=1e-9)
    assert r_odd["peak_freq_hz"] == pytest.approx(r_full["peak_freq_hz"], rel=1e-9)
    # 0..Nh given as a set is the plain case
    assert st.case_id(st.Case(harmonics=range(8))) == st.case_id(st.Case())
    d = asdict(st.Case())
    del d["harmonics"]
    payload = {"case": d, "options": {k: v for k, v in asdict(ch.ContinuationOptions()).items()
                                      if k != "progress"}}
    text = json.dumps(payload, sort_keys=True, allow_nan=False)
    assert st.case_id(st.Case()) == hashlib.sha256(text.encode()).hexdigest()[:16]


@pytest.mark.parametrize("kw, words", [
    (dict(harmonics="odd:31", nh=7), ["nh = 7", "harmonics", "disagree"]),
    (dict(harmonics="1-x"), ["harmonics = '1-x'", "not a harmonic"]),
    (dict(harmonics="odd:31", nt=32), ["nt = 32", "63"]),
    (dict(harmonics=[0]), ["harmonics", ">= 1"]),
])
def test_case_bad_harmonics_name_the_problem(kw, words):
    with pytest.raises(ValueError) as e:
        st.Case(**kw)
    for w in words:
        assert w in str(e.value)
