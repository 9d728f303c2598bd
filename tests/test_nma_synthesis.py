"""Single-nonlinear-mode synthesis (casadi_hbm/modal.py) against independent truths: the exact
linear receptance of an isolated mode (where the synthesis is exact), and the forced HBM
response (trace_frf + Branch.peak) of a lightly damped 2-DOF friction oscillator near its
resonance, within the size of what the one-mode model neglects (the other mode)."""
import json
import math

import numpy as np
import pytest
import scipy.linalg as sla

import casadi_hbm as ch
from casadi_hbm.modal import modal_quantities, synthesize

QUIET = ch.ContinuationOptions(progress=False)


# -- a linear system forced on one mode: the synthesis is exact -----------------------------------
def linear_two_dof():
    """2-DOF chain, Rayleigh damping (its modes stay uncoupled), excitation F = M phi_1 (mode 1
    only) with a cosine and a sine part (0.6 cos + 0.8 sin: modal force of magnitude E, the
    sign convention of the sine part checked by the phase of every point): the forced
    response is exactly mode 1's single-DOF response."""
    K = np.array([[2e4, -1e4], [-1e4, 1e4]])
    M = np.diag([1.0, 0.5])
    lam, V = sla.eigh(K, M)
    return ch.MechanicalSystem(M=M, C=2.0 * M + 1e-5 * K, K=K,
                               forcing=[ch.Forcing(harmonic=1, cos_amp=0.6 * M @ V[:, 0],
                                                   sin_amp=0.8 * M @ V[:, 0], scale="E")],
                               params={"E": 1.0}), lam, V


@pytest.fixture(scope="module")
def linear():
    sysm, lam, V = linear_two_dof()
    res = ch.HBMResidual(sysm, nh=3, nt=16)
    return sysm, res, lam, V


@pytest.mark.parametrize("norm", ["modal", 1])
def test_linear_isolated_mode_is_exact(linear, norm):
    sysm, res, lam, V = linear
    E = 0.05
    bb = ch.backbone(res, sysm.p(E=0.0), 1e-6, 1.0, norm=norm)
    assert bb.success, bb.message
    syn = synthesize(bb, res, sysm.p(E=E), measure=ch.measure("harmonic", k=1, dof=1))
    w0 = math.sqrt(lam[0])
    zeta = (2.0 + 1e-5 * lam[0]) / (2 * w0)          # (alpha / w + beta w) / 2
    # the modal (mass-normalised) force of F = E M phi_1 is E; the peak of |q| is
    # E / (2 zeta sqrt(1 - zeta^2) w0^2) at w0 sqrt(1 - 2 zeta^2)
    q_peak = E / (2 * zeta * math.sqrt(1 - zeta ** 2) * w0 ** 2)
    f_peak = w0 * math.sqrt(1 - 2 * zeta ** 2) / (2 * np.pi)
    pk = syn.peak
    assert pk.found
    assert pk.zeta == pytest.approx(zeta, rel=1e-10)
    assert pk.freq_hz == pytest.approx(f_peak, rel=1e-12)
    assert pk.value == pytest.approx(q_peak * abs(V[1, 0]), rel=1e-10)
    if norm == "modal":                                # mass-normalised: m = 1
        assert pk.a == pytest.approx(q_peak, rel=1e-10)
        np.testing.assert_allclose(syn.modal_mass, 1.0, rtol=1e-12)
    else:                                              # a = |x_1|; m = Psi^H M Psi
        assert pk.a == pytest.approx(q_peak * abs(V[1, 0]), rel=1e-10)
        np.testing.assert_allclose(syn.modal_mass, 1.0 / V[1, 0] ** 2, rtol=1e-10)
    # every point of the curve, phase included, is the exact linear solution there
    assert np.any(syn.branch < 0) and np.any(syn.branch > 0)
    for k in range(0, syn.omega.size, max(1, syn.omega.size // 7)):
        Xl = res.linear_solution(syn.omega[k], sysm.p(E=E))
        np.testing.assert_allclose(syn.X[k], Xl, rtol=0, atol=1e-10 * np.abs(Xl).max())
    # the lower branch lies below the peak frequency, the upper above, and the peak is the
    # largest amplitude of the curve
    assert syn.freq_hz[syn.branch < 0].max() < pk.freq_hz < syn.freq_hz[syn.branch > 0].min()
    assert syn.a.max() == pk.a
    d = json.loads(json.dumps(syn.as_dict()))          # plain data, without the coefficients
    assert d["peak"]["a"] == pk.a and len(d["omega"]) == syn.omega.size and "X" not in d
    # and the HBM forced response's refined peak agrees
    br = ch.trace_frf(res, sysm.p(E=E), 10.0, 14.0, options=QUIET,
                      measure=ch.measure("harmonic", k=1, dof=1))
    hp = br.peak()
    assert hp.value == pytest.approx(pk.value, rel=1e-8)
    assert hp.f_hz == pytest.approx(pk.freq_hz, rel=1e-7)


def test_bad_input(linear):
    sysm, res, lam, V = linear
    bb = ch.backbone(res, sysm.p(E=0.0), 1e-6, 1e-3)
    with pytest.raises(ValueError, match="no harmonic-1 excitation"):
        synthesize(bb, res, sysm.p(E=0.0))
    with pytest.raises(ValueError, match="p_forced must have shape"):
        synthesize(bb, res, np.zeros(3))
    other = ch.HBMResidual(sysm, nh=2, nt=16)
    with pytest.raises(ValueError, match="not of this residual"):
        synthesize(bb, other, sysm.p(E=1.0))
    # the excitation does not reach the backbone's amplitudes, or its peak lies beyond them
    weak = synthesize(bb, res, sysm.p(E=1e-12)).peak
    assert not weak.found and "too weak" in weak.message
    strong = synthesize(bb, res, sysm.p(E=1e3)).peak
    assert not strong.found and "beyond the backbone" in strong.message


# -- the 2-DOF friction oscillator against HBM ----------------------------------------------------
ALPHA = 1e-4
NH, NT = 5, 256


def friction_two_dof():
    """Ground - k - m1 - k - m2, a Jenkins contact from m2 to ground (kx = 2k, mu = 0.5, load
    "Nc"), force Fs cos(wt) on m1 and stiffness-proportional damping alpha K (0.6 % in the
    stuck first mode, 0.3 % in the free one): the test_design oscillator, less damped."""
    m, k = 1.0, 1e4
    K = np.array([[2 * k, -k], [-k, k]])
    return ch.MechanicalSystem(
        M=np.diag([m, m]), C=ALPHA * K, K=K,
        contacts=[ch.Contact(b=np.array([0.0, 1.0]), kx=2 * k, mu=0.5, n0="Nc")],
        forcing=[ch.Forcing(harmonic=1, cos_amp=np.array([1.0, 0.0]), scale="Fs")],
        params={"Nc": 16.0, "Fs": 1.0}, name="two_dof_friction")


def neglected_mode_ratio(sysm, p, omega, dof):
    """The size of what the one-mode model drops, from the linear modes (stuck and free):
    the second mode's receptance contribution at ``dof`` at the frequency omega,
    |phi_2[dof] phi_2.F| / |w_2^2 - omega^2|, relative to the first mode's resonant one
    at the same amplitude level, the larger of the stuck and the free system's."""
    F = np.array([1.0, 0.0]) * p[sysm.param_names.index("Fs")]
    out = []
    for bonded in (True, False):
        f, V = ch.linear_modes(sysm, p, 1, bonded=bonded)
        w = 2 * np.pi * f
        out.append(abs(V[dof, 1] * (V[:, 1] @ F)) / abs(w[1] ** 2 - omega ** 2))
    return max(out)


@pytest.fixture(scope="module")
def friction():
    sysm = friction_two_dof()
    return sysm, ch.HBMResidual(sysm, nh=NH, nt=NT)


@pytest.mark.parametrize("nc", [16.0, 64.0])
def test_friction_oscillator_against_hbm(friction, nc):
    sysm, res = friction
    meas = ch.measure("max", dof=1)
    bb = ch.backbone(res, sysm.p(Nc=nc, Fs=0.0), 1e-6, 1e-2, norm=1)
    assert bb.success, bb.message
    pf = sysm.p(Nc=nc, Fs=1.0)
    syn = synthesize(bb, res, pf, measure=meas)
    pk = syn.peak
    assert pk.found, pk.message
    br = ch.trace_frf(res, pf, 14.0, 22.0, measure=meas, options=QUIET)
    assert br.converged, br.message
    hp = br.peak()
    # friction makes the response much more damped than the linear 0.6 %: the synthesis
    # must see it (zeta at the peak well above the linear stuck mode's), and the HBM peak
    # must be a friction peak too (below the stuck frequency)
    f_b = ch.linear_modes(sysm, pf, 1, bonded=True)[0][0]
    assert pk.zeta > 1.5 * bb.zeta[0] and hp.f_hz < f_b
    # tolerances: what the one-mode model neglects, the second mode's share r of the
    # response at the peak (relative to the peak value; its linear receptance, stuck or
    # free).  That share is in phase with the force, the resonant one in quadrature: with
    # x ~ 1/(nu + i) + r (nu = (w^2 - W^2) / (2 zeta w^2)) the peak moves to nu = r, i.e. by
    # zeta r f in frequency, and grows by r^2 / 2.  Twice these are the tolerances (the
    # nonlinear coupling of the two modes through the contact is of the same order).
    r = neglected_mode_ratio(sysm, pf, hp.omega, 1) / hp.value
    assert 1e-3 < r < 0.2                   # a separated resonance, but not trivially
    assert abs(pk.value / hp.value - 1) <= r ** 2
    assert abs(pk.freq_hz - hp.f_hz) <= 2 * pk.zeta * r * hp.f_hz


def test_p_forced_must_match_the_backbone(friction):
    sysm, res = friction
    bb = ch.backbone(res, sysm.p(Nc=16.0, Fs=0.0), 1e-6, 1e-5, norm=1)
    with pytest.raises(ValueError, match=r"p_forced\['Nc'\] = 8 differs"):
        synthesize(bb, res, sysm.p(Nc=8.0, Fs=1.0))


def test_modal_quantities_of_a_mass_normalised_shape(friction):
    sysm, res = friction
    p = sysm.p(Nc=16.0, Fs=0.0)
    bb = ch.backbone(res, p, 1e-6, 1e-4)                                 # norm "modal"
    ep = ch.EPMCResidual(res, ref_dof=bb.meta["ref_dof"])
    F1 = np.array([1.0, 0.0], dtype=complex)
    for X, a, w, xi in zip(bb.X, bb.a, bb.omega, bb.xi):
        m, f = modal_quantities(res, X, a, F1)
        # m - 1 is the EPMC's amplitude condition (mass norm), which the backbone solved
        E = ep.evaluate(np.concatenate([ep.u(X, a), [w, xi]]), a, p)[0]
        assert m - 1 == pytest.approx(E[ep.nx], abs=1e-14)
        assert abs(m - 1) < 1e-8
        # the modal force of F1 = e_0 is the shape's harmonic 1 at DOF 0, conjugated
        c, s = X[ep.ic[0]] / a, X[ep.is_[0]] / a
        assert f == pytest.approx(c + 1j * s, abs=1e-15)


@pytest.mark.slow
def test_nma_synthesis_study_runs_quick(tmp_path):
    """studies/nma_synthesis.py --quick (Nh = 3): on the Table 1 disk the synthesised ND1 peak
    agrees with the HBM peak to within the damping ratio in amplitude (the forced shape
    differs from the autonomous one by O(zeta) with a non-proportional friction damping; the
    other mode families are kHz away) and to a tenth of the half-power bandwidth 2 zeta f in
    frequency; the modal design's load gives an exact-law forced peak within 0.1 % of
    optimal_load's (the forced peak is flat at its minimum)."""
    import importlib.util
    import json
    from pathlib import Path
    path = Path(__file__).resolve().parents[1] / "studies" / "nma_synthesis.py"
    spec = importlib.util.spec_from_file_location("nma_synthesis", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    assert mod.main(["--quick", "--out", str(tmp_path)]) == 0
    s = json.loads((tmp_path / "nma_synthesis.json").read_text())
    assert [r["n0_n"] for r in s["rows"]] == [600.0, 1100.0, 3000.0]
    for r in s["rows"]:
        assert r["syn_found"] and r["hbm_status"] == "completed"
        assert abs(r["d_amp_rel"]) <= r["syn_zeta"]
        assert abs(r["d_freq_hz"]) <= 0.1 * 2 * r["syn_zeta"] * r["hbm_peak_freq_hz"]
    d = s["designs"]
    assert all(d[k]["success"] for k in ("optimal_load", "modal_peak", "modal_damping"))
    best = d["optimal_load"]["exact_forced_peak_amp_m"]
    for k in ("modal_peak", "modal_damping"):
        # (not below it by more than the smoothed law's model error, ~1e-4 at eps = 1e-3: the
        # NLPs optimise the smoothed model, the peaks compared are the exact law's)
        assert best * (1 - 1e-4) <= d[k]["exact_forced_peak_amp_m"] <= best * 1.001
    assert len((tmp_path / "nma_synthesis.csv").read_text().splitlines()) == 4
