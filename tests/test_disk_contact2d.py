"""The Table 1 disk with its root joint as a 2D contact (BladedDisk(contact="friction2d"), issue
15 items 6 and 7): at a zero angle it is the paper's model; the cyclic one-sector reduction of
the 2D contact equals the full 30-sector disk; the preload is in static equilibrium."""
import math

import numpy as np
import pytest

import casadi_hbm as ch
from casadi_hbm.bladed_disk import BladedDisk
from casadi_hbm.solve import solve_at


def dense(J):
    return J.toarray() if hasattr(J, "toarray") else np.asarray(J)


@pytest.mark.parametrize("model", ["cyclic", "full"])
def test_zero_angle_is_the_paper_model(model):
    """Angle 0: the normal coordinate is identically 0, so any kn gives the paper's residual."""
    paper = ch.HBMResidual(BladedDisk().system(model), nh=3, nt=60)
    two = ch.HBMResidual(BladedDisk(contact="friction2d", kn=1e9).system(model), nh=3, nt=60)
    rng = np.random.default_rng(3)
    X = 3e-6 * rng.standard_normal(paper.nx)
    w = 2 * np.pi * 550.0
    for N0, A0 in ((1100.0, 0.0), (600.0, 800.0)):           # A0 > N0: separation
        p1 = paper.system.p(N0=N0, A0=A0)
        p2 = two.system.p(N0=N0, A0=A0)
        R1, J1, _ = paper.evaluate(X, w, p1)
        R2, J2, _ = two.evaluate(X, w, p2)
        assert np.abs(R2 - R1).max() <= 1e-12 * np.abs(R1).max()
        assert np.abs(dense(J2) - dense(J1)).max() <= 1e-12 * np.abs(dense(J1)).max()


@pytest.fixture(scope="module")
def inclined():
    return BladedDisk(contact="friction2d", kn=1e8, contact_angle=math.radians(20.0))


def test_cyclic_reduction_of_the_2d_contact_equals_the_full_disk(inclined):
    disk = inclined
    nt = 60                                       # a multiple of Nb / gcd(EO, Nb) = 30
    cyc = ch.HBMResidual(disk.system("cyclic"), nh=3, nt=nt)
    full = ch.HBMResidual(disk.system("full"), nh=3, nt=nt)
    rng = np.random.default_rng(5)
    Xc = 1e-5 * rng.standard_normal(cyc.nx)      # opens the contact for part of the period
    w = 2 * np.pi * 550.5
    for N0 in (300.0, 2000.0):
        pc, pf = cyc.system.p(N0=N0), full.system.p(N0=N0)
        Rc = cyc.residual(Xc, w, pc)
        Rf = full.residual(disk.expand_cyclic(Xc, 3), w, pf)
        assert np.abs(Rf - disk.expand_cyclic(Rc, 3)).max() <= 1e-11 * np.abs(Rf).max()
    _, f_t = cyc.contact_time_series(Xc, cyc.system.p(N0=300.0), 0)
    assert np.any(f_t[:, 1] == 0) and np.any(f_t[:, 1] > 0)             # it does open
    sc = solve_at(cyc, w, cyc.system.p(N0=600.0))
    sf = solve_at(full, w, full.system.p(N0=600.0), x0=disk.expand_cyclic(sc.x, 3))
    assert sc.success and sf.success
    Xe = disk.expand_cyclic(sc.x, 3)
    assert np.abs(Xe - sf.x).max() <= 1e-8 * np.abs(sf.x).max()


def test_the_preload_is_in_static_equilibrium(inclined):
    """Without excitation the disk rests at X = 0 with the contact pressed by N0."""
    res = ch.HBMResidual(inclined.system("cyclic"), nh=3, nt=60)
    p = res.system.p(N0=1500.0, E0=0.0)
    R, _, _ = res.evaluate(np.zeros(res.nx), 2 * np.pi * 550.0, p)
    assert np.abs(R).max() <= 1e-12 * 1500.0
    _, f_t = res.contact_time_series(np.zeros(res.nx), p, 0)
    assert np.allclose(f_t[:, 1], 1500.0, rtol=0, atol=1e-9) and np.all(f_t[:, 0] == 0)


def test_disk_contact_errors_name_the_field():
    with pytest.raises(ValueError, match=r"contact = 'gap' is not allowed; allowed"):
        BladedDisk(contact="gap")
    with pytest.raises(ValueError, match=r"contact_angle = 1\.6 is out of range"):
        BladedDisk(contact="friction2d", contact_angle=1.6)
    with pytest.raises(ValueError, match=r"kn = -1 is out of range"):
        BladedDisk(contact="friction2d", kn=-1.0)


@pytest.mark.slow
def test_contact_2d_study_runs_quick(tmp_path):
    """studies/contact_2d.py --quick: kn = 0 gives the paper's optimum region; a stiff normal
    contact opens at low N0 and moves the optimum up."""
    import importlib.util
    import json
    from pathlib import Path
    path = Path(__file__).resolve().parents[1] / "studies" / "contact_2d.py"
    spec = importlib.util.spec_from_file_location("contact_2d", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    assert mod.main(["--quick", "--out", str(tmp_path)]) == 0
    s = json.loads((tmp_path / "contact_2d.json").read_text())
    soft, stiff = s["optima"]
    assert soft["kn_n_per_m"] == 0 and stiff["kn_n_per_m"] > 0
    assert soft["open_frac"] == 0
    assert stiff["n0_opt_n"] > soft["n0_opt_n"] and stiff["peak_amp_m"] > soft["peak_amp_m"]
    assert (tmp_path / "contact_2d.png").stat().st_size > 10000
    rows = (tmp_path / "contact_2d.csv").read_text().splitlines()
    assert len(rows) >= 9


def test_the_prescribed_fluctuation_presses_the_contact_without_moving_the_disk(inclined):
    """A0 on the inclined joint is a normal-load fluctuation, as in the paper, not a joint
    excitation: with E0 = 0 the disk stays at rest (the prescribed load is balanced, harmonic
    0 and 1), cyclic and full; and the bonded modes use the stuck 2D contact's stiffness along
    the joint, kx cos^2 + kn sin^2 (the review's findings)."""
    for model in ("cyclic", "full"):
        res = ch.HBMResidual(inclined.system(model), nh=3, nt=60)
        p = res.system.p(N0=1100.0, A0=500.0, E0=0.0)
        R = res.residual(np.zeros(res.nx), 2 * np.pi * 550.0, p)
        assert np.abs(R).max() <= 1e-12 * 1600.0
    c, s = math.cos(inclined.contact_angle), math.sin(inclined.contact_angle)
    assert inclined.joint_stiffness == pytest.approx(inclined.kx * c * c + inclined.kn * s * s)
    full = inclined.system("full")
    k = ch.solve.coordinate_stiffnesses(full, full.p())
    K, _, M = full.dynamic_matrices(1, kx_bonded=k)
    import scipy.linalg as sla
    f = np.sqrt(sla.eigh(K, M, eigvals_only=True)) / (2 * np.pi)
    assert f[1] == pytest.approx(inclined.modes()["bonded_hz"][1], rel=1e-10)
