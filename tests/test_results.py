"""Branch results (results.py): the files other tools read — the CSV (one header line, names
with units) in csv, numpy.genfromtxt and pandas, its JSON sidecar, the .npz with the metadata
and the exact name given — repr, and the gap bound Branch.peak and refine_peak share."""
import csv
import json

import numpy as np
import pytest

import casadi_hbm as ch
from casadi_hbm.continuation import trace_frf

from conftest import QUIET


@pytest.fixture(scope="module")
def branch(cyclic_small):
    res = cyclic_small
    recs = [ch.max_amplitude(res, "tip"), ch.harmonic_amplitudes(res, 0), ch.hysteresis(res, 0)]
    return ch.trace_frf(res, res.system.p(N0=900.0), 548.0, 552.0, records=recs, options=QUIET,
                        measure=ch.measure("rms", group="tip"))


def _expected(br):
    cols = {"f_hz": br.freq_hz, "omega_rad_s": br.omega, "arc_length": br.s, "step": br.ds,
            "newton_iterations": br.newton_iterations, "residual_rel": br.residual_norm,
            "tip_rms_m": br.records["tip_rms_m"], "tip_amp_m": br.records["tip_amp_m"]}
    for i in range(br.records["dof0_harmonics_m"].shape[1]):
        cols[f"dof0_harmonics_m_{i}"] = br.records["dof0_harmonics_m"][:, i]
    return cols


def test_csv_reads_as_a_table_everywhere(tmp_path, branch):
    br = branch
    path = tmp_path / "b.csv"
    side = br.to_csv(path)
    exp = _expected(br)
    lines = path.read_text().splitlines()
    assert lines[0] == ",".join(exp) and len(lines) == br.n_points + 1    # one header line
    with open(path, newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == br.n_points and list(rows[0]) == list(exp)
    for name, v in exp.items():
        np.testing.assert_array_equal([float(r[name]) for r in rows], v)
    g = np.genfromtxt(path, delimiter=",", names=True)
    assert g.dtype.names == tuple(exp)
    for name, v in exp.items():
        np.testing.assert_array_equal(g[name], v)
    pd = pytest.importorskip("pandas")
    df = pd.read_csv(path)
    assert list(df.columns) == list(exp)
    for name, v in exp.items():
        np.testing.assert_array_equal(df[name].to_numpy(), v)
    # the sidecar: the full name plus .json
    assert side == tmp_path / "b.csv.json"
    meta = json.loads(side.read_text())
    assert meta["status"] == "completed" and meta["converged"] is True
    assert meta["f_range_hz"] == [548.0, 552.0] and meta["n_points"] == br.n_points
    assert meta["parameters"]["N0"] == 900.0 and meta["nh"] == 3 and meta["nt"] == 60
    assert meta["solver"] == "pseudo" and meta["default_measure"] == "tip_rms_m"
    assert meta["versions"]["casadi_hbm"] == ch.__version__
    assert set(meta["versions"]) == {"casadi_hbm", "casadi", "numpy", "scipy"}
    assert meta["timestamp_utc"].endswith("+00:00")
    assert set(meta["columns"]) == set(exp) and "hysteresis" in meta["omitted_records"]
    assert "Hz" in meta["columns"]["f_hz"] and "||Fe||" in meta["columns"]["residual_rel"]


def test_npz_keeps_the_metadata_and_the_exact_name(tmp_path, branch):
    br = branch
    br.save(tmp_path / "sub")
    assert (tmp_path / "sub").is_file() and not (tmp_path / "sub.npz").exists()
    back = ch.Branch.load(tmp_path / "sub")
    assert back.f_range_hz == br.f_range_hz and back.status == br.status
    assert back.meta["versions"] == br.meta["versions"] and back.meta["p"] == br.meta["p"]
    assert back.metadata() == br.metadata()
    assert back.default_measure == "tip_rms_m"
    np.testing.assert_array_equal(back.records["tip_rms_m"], br.records["tip_rms_m"])
    assert back.peak().value == br.records["tip_rms_m"].max()      # no tracer: best point


def test_old_npz_files_load_under_the_new_names(tmp_path, branch):
    """A version-1 file (f_range, records tip_amp) reads as f_range_hz, tip_amp_m."""
    br = branch
    head = {"format": "casadi_hbm.Branch", "version": 1, "status": br.status,
            "message": br.message, "f_range": [548.0, 552.0], "meta": {"nh": 3},
            "wall_s": 1.0}
    np.savez_compressed(tmp_path / "old.npz", omega=br.omega, X=br.X, s=br.s, ds=br.ds,
                        newton_iterations=br.newton_iterations,
                        residual_norm=br.residual_norm, header=np.array(json.dumps(head)),
                        rec__tip_amp=br.records["tip_amp_m"])
    old = ch.Branch.load(tmp_path / "old.npz")
    assert old.f_range_hz == (548.0, 552.0) and list(old.records) == ["tip_amp_m"]
    assert old.peak().value == br.records["tip_amp_m"].max()


def test_repr_is_a_short_summary(branch):
    r = repr(branch)
    assert "\n" not in r and len(r) < 200 and "array" not in r
    k = int(np.argmax(branch.records["tip_rms_m"]))
    assert r.startswith("Branch(status='completed', 548-552 Hz, ")
    assert f"{branch.n_points} points" in r
    assert f"peak tip_rms_m = {branch.records['tip_rms_m'][k]:.6g}" in r
    assert f"{branch.freq_hz[k]:.6g} Hz" in r
    z = np.zeros(0)
    empty = ch.Branch(omega=z, X=np.zeros((0, 4)), s=z, ds=z, newton_iterations=z,
                      residual_norm=z, status="start_failed", message="no start",
                      f_range_hz=(548.0, 552.0))
    assert repr(empty) == "Branch(status='start_failed', 548-552 Hz, 0 points)"


def test_gap_bounds_cover_each_gap_of_smooth_samples():
    """The slope bound Branch.peak and refine_peak share: on samples of smooth humps it lies
    above the true maximum of every gap; a failed sample (nan) gives -inf; at a fold (the
    frequency turns) only the arc length counts."""
    from casadi_hbm.results import gap_bounds
    for x in (np.linspace(0.0, np.pi, 9), np.r_[0.0, 0.2, 1.0, 1.1, 1.9, 2.5, np.pi]):
        for f in (np.sin, lambda t: np.sin(t) ** 8):
            b = gap_bounds(f(x), x, x)
            top = [f(np.linspace(a, c, 1001)).max() for a, c in zip(x, x[1:])]
            assert np.all(b >= np.array(top)), (b, top)
    v = np.array([1.0, 2.0, np.nan, 2.0, 1.0])
    b = gap_bounds(v, np.arange(5.0), np.arange(5.0))
    assert np.all(b[1:3] == -np.inf) and np.all(np.isfinite(b[[0, 3]]))
    w = np.array([0.0, 1.0, 2.0, 1.5, 1.0])                    # a fold at the third sample
    s = np.array([0.0, 1.0, 2.0, 10.0, 11.0])
    v = np.array([0.0, 1.0, 2.0, 3.0, 4.0])
    b = gap_bounds(v, w, s)
    assert b[2] == pytest.approx(0.5 * (2.0 + 3.0 + 2.0 * 1.0 * 8.0))   # per arc: L = 1/1


def test_save_load_csv(tmp_path, cyclic_small):
    res = cyclic_small
    br = trace_frf(res, res.system.p(), 548, 552, options=QUIET)
    br.save(tmp_path / "b.npz")
    back = ch.Branch.load(tmp_path / "b.npz")
    np.testing.assert_array_equal(back.X, br.X)
    np.testing.assert_array_equal(back.records["tip_amp_m"], br.records["tip_amp_m"])
    assert back.status == br.status and back.converged
    assert back.peak("tip_amp_m", refine=False)[0] == br.records["tip_amp_m"].max()
    br.to_csv(tmp_path / "b.csv")
    data = np.loadtxt(tmp_path / "b.csv", delimiter=",", skiprows=1)
    assert data.shape[0] == br.n_points
    np.testing.assert_allclose(data[:, 0], br.freq_hz, rtol=1e-9)
    (tmp_path / "bad.npz").write_bytes(b"not a file")
    with pytest.raises(ValueError, match="cannot load"):
        ch.Branch.load(tmp_path / "bad.npz")
    np.savez(tmp_path / "foreign.npz", a=np.zeros(3))
    with pytest.raises(ValueError, match="cannot load"):
        ch.Branch.load(tmp_path / "foreign.npz")


def test_save_keeps_the_given_name(tmp_path, cyclic_small):
    br = trace_frf(cyclic_small, cyclic_small.system.p(), 548, 549, options=QUIET)
    br.save(tmp_path / "branch.dat")
    assert (tmp_path / "branch.dat").exists() and not (tmp_path / "branch.dat.npz").exists()
    assert ch.Branch.load(tmp_path / "branch.dat").n_points == br.n_points
