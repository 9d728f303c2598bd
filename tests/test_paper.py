"""Smoke tests of the paper's studies (Figs. 2-4) at reduced settings.

The three study scripts run as scripts (their path, not ``-m``) under ``MPLBACKEND=Agg`` and with
warnings as errors; ``reproduce(quick=True)`` runs in-process and its summary is
checked for computed numbers beside the paper's.
"""
import json
import os
import subprocess
import sys
from pathlib import Path

import matplotlib
import pytest

matplotlib.use("Agg")

from casadi_hbm.paper import PAPER, reproduce  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]

EXPECTED = {
    "fig2_harmonics": ["fig2_harmonics.png", "fig2_table.csv", "fig2_spectrum.csv",
                       "fig2_hysteresis.csv", "fig2_frf_nh1.csv", "fig2.json"],
    "fig3_normal_load": ["fig3_normal_load.png", "fig3_compliance.csv", "fig3_frf_n0_600.csv",
                         "fig3.json"],
    "fig4_fluctuation": ["fig4_fluctuation.png", "fig4_table.csv", "fig4_hysteresis.csv",
                         "fig4_frf_a0_0.csv", "fig4.json"],
}


def _env():
    # the package is installed (pip install -e .): no PYTHONPATH
    return os.environ | {"MPLBACKEND": "Agg"}


def _start(name, out, cwd):
    cmd = [sys.executable, "-W", "error", str(ROOT / "studies" / f"{name}.py"),
           "--out", str(out), "--quick"]
    return subprocess.Popen(cmd, cwd=cwd, env=_env(), text=True, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE)


def _finish(name, out, proc):
    stdout, stderr = proc.communicate(timeout=120)
    assert proc.returncode == 0, f"{name} failed:\n{stdout}\n{stderr}"
    assert "Traceback" not in stderr
    for f in EXPECTED[name]:
        assert (out / f).is_file() and (out / f).stat().st_size > 0, f"{name}: no {f}"
    data = json.loads((out / f"{name[:4]}.json").read_text())
    assert data["wall_s"] > 0
    return data


@pytest.mark.slow
def test_study_scripts_quick(tmp_path):
    # Figs. 2 and 3 side by side; Fig. 4 then runs in Fig. 3's directory and takes its optimum
    out2, out3 = tmp_path / "fig2", tmp_path / "fig3"
    p2 = _start("fig2_harmonics", out2, tmp_path)
    p3 = _start("fig3_normal_load", out3, tmp_path)
    fig3 = _finish("fig3_normal_load", out3, p3)
    p4 = _start("fig4_fluctuation", out3, tmp_path)
    _finish("fig2_harmonics", out2, p2)
    fig4 = _finish("fig4_fluctuation", out3, p4)
    assert fig4["n0_source"] == "fig3.json" and fig4["n0_opt"] == fig3["n0_opt"]
    assert 600 <= fig3["n0_opt"] <= 3000


def test_reproduce_quick_summary(tmp_path):
    summary = reproduce(tmp_path, quick=True)
    on_disk = json.loads((tmp_path / "summary.json").read_text())
    assert on_disk == summary
    assert (tmp_path / "summary.md").read_text().count("|") > 20
    rows = {r["quantity"]: r for r in on_disk["rows"]}
    for r in on_disk["rows"]:
        assert isinstance(r["ours"], float) and not isinstance(r["ours"], bool)
        assert r["paper"] is None or isinstance(r["paper"], (int, float))
        if r["paper"] is not None:
            assert r["difference"] == pytest.approx(r["ours"] - r["paper"])
    # the paper's values sit beside ours
    assert rows["ND1 natural frequency, bonded interface"]["paper"] == PAPER["nd1_bonded_hz"]
    assert rows["optimal static normal load N0"]["paper"] == PAPER["optimal_n0_n"]
    peak = rows["peak tip amplitude at the optimal N0"]
    assert peak["unit"] == "mm" and peak["paper"] == PAPER["peak_amp_opt_mm"]
    # ours are computed: the linear frequencies of Table 1 (docs/model.md), not the paper's
    bonded = rows["ND1 natural frequency, bonded interface"]["ours"]
    free = rows["ND1 natural frequency, frictionless interface"]["ours"]
    assert bonded == pytest.approx(551.76, abs=0.01) and free == pytest.approx(549.07, abs=0.01)
    assert all(isinstance(c["ours"], bool) and c["paper"] is True for c in on_disk["claims"])
    assert set(on_disk["wall_s"]) == {"fig2", "fig3", "fig4", "total"}
    assert on_disk["settings"]["quick"] is True
    # Fig. 4 ran at Fig. 3's optimum
    fig3 = json.loads((tmp_path / "fig3.json").read_text())
    fig4 = json.loads((tmp_path / "fig4.json").read_text())
    assert fig4["n0_opt"] == fig3["n0_opt"] and fig4["n0_source"] == "argument"
