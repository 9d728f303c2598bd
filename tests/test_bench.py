"""benchmarks/bench.py as a script (slow): section 6, the cost table against Nh, on a short Nh
list.  The benchmark asserts nothing; this test checks that its table holds real answers: every
row traced the whole range, and the full and the cyclic model (Nt a multiple of the 30 sectors)
give the same peak."""
import csv
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.slow
def test_bench_nh_cost_section_quick(tmp_path):
    env = dict(os.environ, OPENBLAS_NUM_THREADS="1")
    proc = subprocess.run([sys.executable, "-W", "error", str(ROOT / "benchmarks" / "bench.py"),
                           "--nh-cost", "--quick", "--nh-table", "1,3", "--no-pyharm",
                           "--trace-budget", "1e9",
                           "--out", str(tmp_path / "bench")],
                          capture_output=True, text=True, timeout=900, cwd=tmp_path, env=env)
    assert proc.returncode == 0, proc.stderr[-2000:]
    with open(tmp_path / "bench" / "nh_cost.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert [(r["model"], int(r["nh"])) for r in rows] == [
        ("cyclic", 1), ("cyclic", 3), ("full", 1), ("full", 3)]
    for r in rows:
        assert r["status"] == "completed", r
        assert int(r["nt"]) % 30 == 0 and int(r["nt"]) >= 4 * (int(r["nh"]) + 1)
        assert int(r["points"]) > 10 and int(r["rj_trace"]) >= int(r["newton"]) > 0
        assert float(r["trace_s"]) > 0 and float(r["rj_s"]) > 0
    peak = {(r["model"], int(r["nh"])): float(r["peak_amp_m"]) for r in rows}
    for nh in (1, 3):
        assert abs(peak[("full", nh)] / peak[("cyclic", nh)] - 1) < 1e-8
    assert "cost exponents in Nh" in proc.stdout
    assert "accuracy of the coarse Nt = 4(Nh+1)" in proc.stdout
