"""Mistuned bladed disk: the tuned limit, an independent truth for uniform deviations, and
localisation by random mistuning.

Six sectors keep the full model small (24 DOFs); Nt = 60 is a multiple of Nb/gcd(Nb, EO) = 6,
so the full and the cyclic AFT sample the friction law at the same instants and a tuned full
model must reproduce the cyclic result to solver tolerance (docs/model.md)."""
import numpy as np
import pytest

import casadi_hbm as ch

NB, NH, NT = 6, 3, 60
F_RANGE = (577.0, 586.0)          # around the 6-sector ND1 family (580.1 / 582.9 Hz)
OPTS = ch.ContinuationOptions(progress=False)


def _peak(disk, model):
    res = ch.HBMResidual(disk.system(model), nh=NH, nt=NT)
    recs = [ch.max_amplitude(res, "tip"), ch.blade_amplitudes(res)]
    p = res.system.p(N0=1124.0)
    br = ch.trace_frf(res, p, *F_RANGE, records=recs, options=OPTS)
    assert br.converged, br.message
    amp, f, X, w = br.peak("tip_amp_m")
    return amp, f, recs[1](X, w, p), br


@pytest.fixture(scope="module")
def tuned_cyclic():
    return _peak(ch.BladedDisk(n_sectors=NB), "cyclic")


def test_tuned_full_model_reproduces_cyclic(tuned_cyclic):
    disk = ch.BladedDisk(n_sectors=NB, blade_stiffness_dev=(0.0,) * NB)
    assert not disk.is_mistuned
    amp, f, blades, br = _peak(disk, "full")
    assert amp == pytest.approx(tuned_cyclic[0], rel=1e-8)
    assert f == pytest.approx(tuned_cyclic[1], rel=1e-9)
    # every blade of the tuned disk has the same amplitude, the worst one is the peak
    np.testing.assert_allclose(blades, amp, rtol=1e-8)
    assert blades.max() == pytest.approx(amp, rel=1e-12)
    assert ch.magnification_factor(amp, tuned_cyclic[0]) == pytest.approx(1.0, abs=1e-8)


def test_uniform_deviation_equals_scaled_tuned_disk():
    """All blades stiffer by delta and heavier by eps: the same as a tuned disk whose k_tip,
    k_middle and m_tip, m_middle, m_root are scaled (computed by the cyclic model)."""
    dk, dm = 0.03, -0.02
    mis = ch.BladedDisk(n_sectors=NB, blade_stiffness_dev=[dk] * NB, blade_mass_dev=[dm] * NB)
    assert mis.is_mistuned
    ref = ch.BladedDisk(n_sectors=NB, k_tip=5e5 * (1 + dk), k_middle=2e6 * (1 + dk),
                        m_tip=0.02 * (1 + dm), m_middle=0.1 * (1 + dm), m_root=0.055 * (1 + dm))
    amp, f, blades, _ = _peak(mis, "full")
    amp_ref, f_ref, _, _ = _peak(ref, "cyclic")
    assert amp == pytest.approx(amp_ref, rel=1e-8)
    assert f == pytest.approx(f_ref, rel=1e-9)
    np.testing.assert_allclose(blades, amp_ref, rtol=1e-8)


def test_random_mistuning_localises(tuned_cyclic):
    disk = ch.BladedDisk.mistuned(level=0.02, seed=3, n_sectors=NB)
    amp, f, blades, br = _peak(disk, "full")
    assert br.records["blade_amp_m"].shape == (br.n_points, NB)
    assert np.allclose(br.records["blade_amp_m"].max(axis=1), br.records["tip_amp_m"], rtol=1e-12)
    j = ch.worst_blade(blades)
    assert blades[j] == pytest.approx(amp, rel=1e-12)
    # the worst blade responds more than the tuned disk, the blades no longer agree
    assert ch.magnification_factor(amp, tuned_cyclic[0]) > 1.02
    assert blades.max() / blades.min() > 1.1


def test_mistuned_draws_are_reproducible():
    a = ch.BladedDisk.mistuned(level=0.02, seed=3)
    assert a == ch.BladedDisk.mistuned(level=0.02, seed=3) and hash(a) == hash(
        ch.BladedDisk.mistuned(level=0.02, seed=3))
    assert a != ch.BladedDisk.mistuned(level=0.02, seed=4)
    dev = np.array(a.blade_stiffness_dev)
    assert dev.shape == (30,) and 0.5 * 0.02 < dev.std() < 1.5 * 0.02
    assert np.array_equal(dev, np.random.default_rng(3).normal(0.0, 0.02, 30))
    assert a.blade_mass_dev is None
    b = ch.BladedDisk.mistuned(level=0.02, seed=3, mass_level=0.01)
    assert b.blade_stiffness_dev == a.blade_stiffness_dev and len(b.blade_mass_dev) == 30
    assert not ch.BladedDisk.mistuned(level=0.0, seed=3).is_mistuned


def test_mistuned_stiffness_matrix():
    dev = (0.1, -0.2, 0.0, 0.05, 0.3, -0.5)
    K = ch.BladedDisk(n_sectors=NB, blade_stiffness_dev=dev).system("full").K.toarray()
    tuned = ch.BladedDisk(n_sectors=NB)
    K0 = tuned.system("full").K.toarray()
    for j, d in enumerate(dev):
        tip, mid, root = 4 * j, 4 * j + 1, 4 * j + 2
        assert K[tip, mid] == pytest.approx(-tuned.k_tip * (1 + d))
        assert K[mid, root] == pytest.approx(-tuned.k_middle * (1 + d))
        assert K[root, root] == pytest.approx(K0[root, root] + tuned.k_middle * d)
    assert np.array_equal(K[3::4, 3::4], K0[3::4, 3::4])      # the disk stays tuned


@pytest.mark.parametrize("kw, words", [
    ({"blade_stiffness_dev": (0.0,) * 5}, ["blade_stiffness_dev", "6"]),
    ({"blade_stiffness_dev": (0.0,) * 5 + (-1.0,)}, ["blade_stiffness_dev[5]", "(-1, inf)"]),
    ({"blade_mass_dev": (0.0,) * 5 + (float("nan"),)}, ["blade_mass_dev[5]", "finite"]),
    ({"blade_mass_dev": 0.1}, ["blade_mass_dev", "sequence"]),
])
def test_bad_deviations_name_the_parameter(kw, words):
    with pytest.raises(ValueError) as e:
        ch.BladedDisk(n_sectors=NB, **kw)
    for w in words:
        assert w in str(e.value)


def test_cyclic_model_refuses_a_mistuned_disk():
    disk = ch.BladedDisk.mistuned(level=0.01, seed=1, n_sectors=NB)
    with pytest.raises(ValueError, match="cyclic.*mistuned"):
        disk.system("cyclic")
    with pytest.raises(ValueError, match="tuned disk"):
        disk.modes()
    with pytest.raises(ValueError, match=r"level = 0.5 .*\[0, 0.2\]"):
        ch.BladedDisk.mistuned(level=0.5)
