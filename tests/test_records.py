"""Per-point records and response measures (records.py): measures by name
(casadi_hbm.measure) against time samples of the harmonic series, their errors, and the group
measure that is the disk's tip record."""
import numpy as np
import pytest

import casadi_hbm as ch


def _samples(res, X, dof=None, b=None, n=4096):
    """x(t) of a DOF (or b . x) on a dense time grid, from the harmonic series."""
    from casadi_hbm.harmonics import basis
    Xr = res.reshape(X)
    c = Xr[dof] if b is None else np.asarray(b, float) @ Xr
    return basis(res.layout.nh, 2 * np.pi * np.arange(n) / n) @ c


def test_measure_values_against_time_samples(chain_res):
    res = chain_res
    p = res.system.p()
    X = ch.solve_at(res, 2 * np.pi * 0.09, p).x
    w = 2 * np.pi * 0.09
    x2 = _samples(res, X, dof=2)
    rel = _samples(res, X, b=[0, 1, -1])
    vals = {m.name: m.bind(res)(X, w, p) for m in (
        ch.measure("rms", dof=2), ch.measure("max", dof=2), ch.measure("harmonic", dof=2, k=3),
        ch.measure("rms", b=[0, 1, -1]), ch.measure("max", contact=1), ch.measure("max"),
        ch.measure("rms", dof=[0, 2]))}
    assert set(vals) == {"dof2_rms_m", "dof2_amp_m", "dof2_h3_amp_m", "rel_rms_m",
                         "contact1_amp_m", "amp_m", "dof0_2_rms_m"}
    assert vals["dof2_rms_m"] == pytest.approx(np.sqrt(np.mean(x2 ** 2)), rel=1e-12)
    assert vals["dof2_amp_m"] == pytest.approx(np.abs(x2).max(), rel=1e-7)
    spec = np.fft.rfft(x2) / x2.size
    assert vals["dof2_h3_amp_m"] == pytest.approx(2 * abs(spec[3]), rel=1e-10)
    assert vals["rel_rms_m"] == pytest.approx(np.sqrt(np.mean(rel ** 2)), rel=1e-12)
    # contact 1 is b = (0, -1, 1): max |x3 - x2|
    assert vals["contact1_amp_m"] == pytest.approx(np.abs(rel).max(), rel=1e-7)
    every = [np.abs(_samples(res, X, dof=d)).max() for d in range(3)]
    assert vals["amp_m"] == pytest.approx(max(every), rel=1e-7)
    rms02 = max(np.sqrt(np.mean(_samples(res, X, dof=d) ** 2)) for d in (0, 2))
    assert vals["dof0_2_rms_m"] == pytest.approx(rms02, rel=1e-12)


def test_measure_errors(chain_res):
    with pytest.raises(ValueError, match="kind"):
        ch.measure("peak")
    with pytest.raises(ValueError, match="at most one of dof, group"):
        ch.measure("rms", dof=1, group="tip")
    with pytest.raises(ValueError, match="dof"):
        ch.measure("rms", dof=3).bind(chain_res)
    with pytest.raises(ValueError, match="k"):
        ch.measure("harmonic", dof=0, k=8).bind(chain_res)
    with pytest.raises(ValueError, match="group"):
        ch.measure("max", group="tip").bind(chain_res)
    with pytest.raises(ValueError, match="not bound"):
        ch.measure("rms", dof=0)(np.zeros(chain_res.nx), 1.0, chain_res.system.p())


def test_group_measure_is_the_disk_record(cyclic_small):
    res = cyclic_small
    p = res.system.p()
    X = ch.solve_at(res, 2 * np.pi * 550.0, p).x
    m = ch.measure("max", group="tip")
    assert m.name == "tip_amp_m"
    assert m.bind(res)(X, 1.0, p) == ch.max_amplitude(res, "tip")(X, 1.0, p)


@pytest.mark.parametrize("harmonics", [None, (1, 3, 5, 7)])
def test_max_record_is_the_extremum_of_the_series(chain_res, harmonics):
    """The max-amplitude record (its basis built once, the refinement's rows from one cos/sin
    of the phases) is the exact extremum of the truncated series, per DOF: never below the
    largest of 2^16 samples and above it by at most the grid's error; with and without the
    mean (an odd harmonic set), and repeated calls give the same numbers."""
    res = chain_res if harmonics is None else ch.HBMResidual(chain_res.system, nt=128,
                                                             harmonics=harmonics)
    p = res.system.p()
    w = 2 * np.pi * 0.09
    X = ch.solve_at(res, w, p).x
    rec = ch.max_amplitude(res, [0, 1, 2], per_dof=True)
    vals = rec(X, w, p)
    from casadi_hbm.harmonics import basis
    n = 1 << 16
    grid = np.abs(basis(res.layout, 2 * np.pi * np.arange(n) / n) @ res.reshape(X).T).max(axis=0)
    assert np.all(vals >= grid * (1 - 1e-15)) and np.all(vals <= grid * (1 + 1e-7))
    assert np.array_equal(rec(X, w, p), vals)
    assert ch.max_amplitude(res, [0, 1, 2])(X, w, p) == vals.max()


def test_contact_status_fractions_against_the_law_by_hand():
    """The stick / slip / open fractions of a Jenkins contact whose normal load drops below 0
    for part of the period (A0 > N0): open exactly where N(theta_n) <= 0, slip where the
    stick trial exceeds mu N, from a plain numpy march of the same discrete law."""
    from conftest import jenkins_oscillator
    sysm = jenkins_oscillator(n0=10.0, a0=14.0)
    res = ch.HBMResidual(sysm, nh=5, nt=96)
    p = sysm.p()
    w = 2 * np.pi * 16.0
    X = ch.solve_at(res, w, p).x
    rec = ch.contact_status(res, 0)
    assert rec.name == "contact0_status" and rec.columns == ("stick", "slip", "open")
    frac = rec(X, w, p)
    # by hand: march the law two periods from the mean, keep the last
    lay = res.layout
    kx, mu, n0, a0, ph = sysm.contact_values(p)[0]
    r = lay.idft @ X
    a = np.maximum(mu * (n0 + a0 * np.cos(lay.theta + ph)), 0.0)
    f, prev, code = 0.0, X[0], np.zeros(lay.nt, int)
    for k in range(2 * lay.nt + 1):
        n = k % lay.nt
        ft = f + kx * (r[n] - prev)
        c = 2 if a[n] <= 0 else (1 if abs(ft) > a[n] else 0)
        f = float(np.clip(ft, -a[n], a[n]))
        prev = r[n]
        if k > lay.nt:
            code[n] = c
    want = np.bincount(code, minlength=3) / lay.nt
    np.testing.assert_array_equal(frac, want)
    assert frac[2] == np.mean(n0 + a0 * np.cos(lay.theta + ph) <= 0) > 0    # the open part
    assert frac[1] > 0 and frac[0] > 0
    with pytest.raises(ValueError, match=r"contact = 1 is out of range"):
        ch.contact_status(res, 1)
