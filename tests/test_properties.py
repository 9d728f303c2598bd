"""Property tests: random valid inputs give finite answers within the friction bound; random
invalid inputs give a clean ValueError."""
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import casadi_hbm as ch
from casadi_hbm.friction import jenkins_aft, jenkins_time
from casadi_hbm.harmonics import HarmonicLayout

SET = settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
LAY = HarmonicLayout(3, 32)
JEN = jenkins_aft(LAY)
finite = st.floats(-1e3, 1e3, allow_nan=False)
positive = st.floats(1e-3, 1e9, allow_nan=False)


@SET
@given(r=st.lists(st.floats(-1e-3, 1e-3), min_size=LAY.ncoef, max_size=LAY.ncoef),
       kx=positive, mu=st.floats(0, 2), n0=st.floats(-500, 5000), a0=st.floats(0, 3000),
       phase=st.floats(-7, 7))
def test_jenkins_force_is_finite_and_bounded(r, kx, mu, n0, a0, phase):
    r = np.array(r)
    N_t = n0 + a0 * np.cos(LAY.theta + phase)
    f = jenkins_time(LAY.idft @ r, kx, mu, N_t, r_mean=r[0])
    assert np.all(np.isfinite(f))
    assert np.all(np.abs(f) <= np.maximum(mu * N_t, 0) * (1 + 1e-12) + 1e-12)
    F = np.asarray(JEN(r, kx, mu, n0, a0, phase)).ravel()
    np.testing.assert_allclose(F, LAY.dft @ f, rtol=1e-9, atol=1e-9 * (1 + np.abs(F).max()))


@SET
@given(n_sectors=st.integers(3, 12), m=st.floats(1e-3, 1.0), k=st.floats(1e3, 1e9),
       c=st.floats(0, 10), kx=st.floats(0, 1e9), mu=st.floats(0, 1), eo=st.integers(0, 2))
def test_valid_bladed_disks_build_and_have_real_modes(n_sectors, m, k, c, kx, mu, eo):
    d = ch.BladedDisk(n_sectors=n_sectors, m_tip=m, k_tip=k, c_root=c, kx=kx, mu=mu,
                      engine_order=min(eo, n_sectors - 1))
    modes = d.modes()
    assert all(np.isfinite(modes["frictionless_hz"])) and all(np.isfinite(modes["bonded_hz"]))
    assert all(b >= f - 1e-9 for f, b in zip(modes["frictionless_hz"], modes["bonded_hz"]))
    s = d.system("cyclic")
    assert s.ndof == 4 and len(s.contacts) == 1


@SET
@given(field=st.sampled_from(["m_tip", "m_middle", "m_root", "m_disk", "k_tip", "k_root",
                              "c_disk", "kx", "mu", "a0"]),
       value=st.one_of(st.floats(max_value=-1e-12), st.just(float("nan")), st.just(float("inf"))))
def test_invalid_bladed_disk_parameters_raise(field, value):
    with pytest.raises(ValueError, match=field):
        ch.BladedDisk(**{field: value})


@pytest.fixture(scope="module")
def res():
    return ch.HBMResidual(ch.BladedDisk().system("cyclic"), nh=3, nt=32)


@SET
@given(x=st.lists(st.floats(-1e-3, 1e-3), min_size=28, max_size=28),
       w=st.floats(1.0, 1e5), n0=st.floats(0, 5000, exclude_min=True), a0=st.floats(0, 3000),
       e0=finite)
def test_residual_is_finite_for_valid_inputs(res, x, w, n0, a0, e0):
    p = res.system.p(N0=n0, A0=a0, E0=e0)
    R, J, Jw = res.jacobian(np.array(x), w, p)
    assert np.all(np.isfinite(R)) and np.all(np.isfinite(J.data)) and np.all(np.isfinite(Jw))


@SET
@given(bad=st.sampled_from(["nan_x", "short_x", "omega", "kx", "mu", "a0", "p_len"]))
def test_residual_rejects_invalid_inputs(res, bad):
    x, w, p = np.zeros(res.nx), 3000.0, res.system.p()
    with pytest.raises(ValueError):
        if bad == "nan_x":
            res.residual(np.full(res.nx, np.nan), w, p)
        elif bad == "short_x":
            res.residual(np.zeros(res.nx - 1), w, p)
        elif bad == "omega":
            res.jacobian(x, -1.0, p)
        elif bad in ("kx", "mu", "a0"):
            res.system.p(**{{"kx": "kx", "mu": "mu", "a0": "A0"}[bad]: -1.0})
        else:
            res.residual(x, w, p[:-1])
