"""The FE sector on one sector (casadi_hbm/fe/sector.py) against the whole FE disk: the truss
ring of tests/fe_models.py with a 3D friction pair per sector, linear and with stick-slip."""
import math

import numpy as np
import pytest
import scipy.sparse as sp

import casadi_hbm as ch
from casadi_hbm.fe.cyclic import CyclicSector, rotation
from casadi_hbm.fe.sector import FESector, contact_frames

from fe_models import ring, sector

NB, EO = 5, 2


def full_ring_system(fs: FESector):
    """The whole ring as a MechanicalSystem, built from fe_models.ring (its own numbering):
    per sector the pair's frame, the force direction and the preload rotated by j alpha, the
    excitation and the load phase-lagged by j EO alpha."""
    K, M, X, _ = ring(NB, contact=True)
    al, be = fs.damping
    C = al * M + be * K
    n = K.shape[0]
    per = n // 3 // NB
    alpha = 2 * math.pi / NB
    f0 = fs.frames[0]
    contacts, fc, fs_, st = [], np.zeros(n), np.zeros(n), np.zeros(n)
    for j in range(NB):
        Q = rotation((0, 0, 1), j * alpha)
        fr = f0 @ Q.T                                # rows t1, t2, n turned with the sector
        b = np.zeros((3, n))
        blade, disk = j * per + per - 1, j * per + 3  # blade copy; interior node 1
        b[:, 3 * blade:3 * blade + 3] = fr
        b[:, 3 * disk:3 * disk + 3] = -fr
        b[2] *= -1.0                                 # the normal approach n . (u_disk - u_blade)
        ph = j * EO * alpha
        contacts.append(ch.Contact(b=b, law="friction3d", law_params={
            "kt": "kt", "kn": "kn", "mu": "mu", "n0": "N0", "a0": "A0", "phase": ph, "g0": 0.0}))
        st += b[2]
        d = Q @ fs.force_direction
        node = j * per + 4                            # interior node 2, the outermost
        fc[3 * node:3 * node + 3] += math.cos(ph) * d
        fs_[3 * node:3 * node + 3] += -math.sin(ph) * d
    sysm = ch.MechanicalSystem(
        M=M, C=C, K=K, contacts=contacts,
        forcing=[ch.Forcing(harmonic=1, cos_amp=fc, sin_amp=fs_, scale="E0"),
                 ch.Forcing(harmonic=0, cos_amp=st, scale="N0")],
        params=fs.params, dof_groups={"response": [3 * 4, 3 * 4 + 1, 3 * 4 + 2]})
    return sysm


@pytest.fixture(scope="module")
def pair():
    fe = sector(NB, contact=True)
    fs = FESector(fe, engine_order=EO, damping=(2.0, 2e-5),
                  params={"kt": 3e5, "kn": 5e5, "mu": 0.3, "N0": 1.0, "E0": 5.0})
    return fs, fs.system(), full_ring_system(fs)


def test_sector_equals_full_ring(pair):
    """Stuck (mu = 50: the bonded linear response) and with slip and separation (mu = 0.3): the
    sector's response coefficients (blade copy, disk node, tip) are the full ring's sector 0,
    to 1e-9, near the first four bonded ND-2 modes; and friction matters there."""
    fs, sysm, full = pair
    nh, nt = 3, 10 * NB                      # Nt a multiple of Nb: the same sampling instants
    rs = ch.HBMResidual(sysm, nh=nh, nt=nt)
    rf = ch.HBMResidual(full, nh=nh, nt=nt)
    f1 = ch.natural_frequencies_hz(sysm, sysm.p(), h=1, bonded=True)[:4]
    change = []
    for f in f1:
        w = 2 * math.pi * 1.005 * f
        tips = []
        for mu in (50.0, 0.3):
            p = sysm.p(mu=mu)
            s1, s2 = ch.solve_at(rs, w, p), ch.solve_at(rf, w, p)
            assert s1.success and s2.success
            xs = rs.reshape(s1.x)[[6, 7, 8]]        # kept DOFs: blade copy, disk node, tip
            xf = rf.reshape(s2.x)[[12, 13, 14]]
            np.testing.assert_allclose(xs, xf, atol=1e-9 * np.abs(xf).max())
            tips.append(np.abs(xs[2]).max())
        change.append(abs(tips[1] / tips[0] - 1))
    assert max(change) > 3e-3                        # the friction changes the response


def test_linear_operator_of_a_real_nd_equals_harmonic_terms():
    """A lumped cyclic model given by harmonic_matrices (its own dynamic matrices per
    harmonic) has the residual of the harmonic_terms model: A0, A1, A2 equal."""
    disk = ch.BladedDisk()
    s1 = disk.system("cyclic")
    mats = {}

    def hm(h):
        return mats.setdefault(h, s1.dynamic_matrices(h))

    s2 = ch.MechanicalSystem(M=s1.M, C=s1.C, K=s1.K, contacts=s1.contacts, forcing=s1.forcing,
                             params=s1.params, dof_groups=s1.dof_groups, harmonic_matrices=hm)
    r1, r2 = ch.HBMResidual(s1, nh=5, nt=64), ch.HBMResidual(s2, nh=5, nt=64)
    for a, b in ((r1.A0, r2.A0), (r1.A1, r2.A1), (r1.A2, r2.A2)):
        assert abs(a - b).max() <= 1e-12 * abs(a).max()
    X = np.random.default_rng(0).normal(size=r1.nx) * 1e-5
    p, w = s1.p(), 2 * math.pi * 550
    np.testing.assert_allclose(r2.residual(X, w, p), r1.residual(X, w, p), rtol=1e-12, atol=1e-9)


def test_errors():
    fe = sector(NB, contact=True)
    with pytest.raises(ValueError, match="law = 'coulomb' is not allowed"):
        FESector(fe, law="coulomb")
    with pytest.raises(ValueError, match="engine_order = 5 is out of range"):
        FESector(fe, engine_order=5)
    with pytest.raises(ValueError, match="params has 'k'"):
        FESector(fe, params={"k": 1.0})
    with pytest.raises(ValueError, match="node set 'tip'"):
        FESector(fe, response="tip")
    with pytest.raises(ValueError, match="not both"):
        s = FESector(fe).system()
        ch.MechanicalSystem(M=s.M, C=s.C, K=s.K, harmonic_matrices=s.harmonic_matrices,
                            harmonic_terms=[(s.K, s.C, lambda h: 1.0)])


def test_lumped_table1_disk_as_an_fe_sector_gives_its_peak():
    """The paper's lumped sector written as an FE model (cylindrical nodal frames, the disk-disk
    spring to the right-face node) and run through FESector has the cyclic BladedDisk's
    residual and FRF peak (Nh 7, Nt 270)."""
    from fe_models import lumped_sector
    disk = ch.BladedDisk()
    fs = FESector(lumped_sector(disk), engine_order=disk.engine_order, law="jenkins",
                  params={"kt": disk.kx, "mu": disk.mu, "N0": disk.n0, "E0": disk.e0})
    s_fe, s_ref = fs.system(), disk.system("cyclic")
    r_fe = ch.HBMResidual(s_fe, nh=7, nt=270)
    r_ref = ch.HBMResidual(s_ref, nh=7, nt=270)
    # the FE sector keeps (root, disk, middle, tip): map the reference's (tip, middle, root,
    # disk) rows onto them
    perm = [2, 3, 1, 0]
    p_fe, p_ref = s_fe.p(), s_ref.p()
    X = np.random.default_rng(1).normal(size=r_ref.nx) * 1e-4
    Xf = r_ref.reshape(X)[perm].ravel()
    w = 2 * math.pi * 550.0
    np.testing.assert_allclose(r_fe.reshape(r_fe.residual(Xf, w, p_fe)),
                               r_ref.reshape(r_ref.residual(X, w, p_ref))[perm],
                               rtol=1e-11, atol=1e-9)
    b_fe = ch.trace_frf(r_fe, p_fe, 545.0, 556.0)
    b_ref = ch.trace_frf(r_ref, p_ref, 545.0, 556.0)
    pk_fe, pk_ref = b_fe.peak(), b_ref.peak()
    assert b_fe.status == b_ref.status == "completed"
    assert abs(pk_fe.value / pk_ref.value - 1) < 1e-9
    assert abs(pk_fe.f_hz / pk_ref.f_hz - 1) < 1e-10


def test_craig_bampton_per_nodal_diameter_converges_to_the_unreduced_sector(pair):
    """FESector with n_modes fixed-interface modes per nodal diameter: with every interior mode
    kept it is the unreduced sector (to 1e-8), and the error falls as modes are added."""
    fs0, s0, _ = pair
    fe = fs0.fe
    r0 = ch.HBMResidual(s0, nh=3, nt=50)
    p = s0.p()
    w = 2 * math.pi * 1.005 * ch.natural_frequencies_hz(s0, p, h=1, bonded=True)[1]
    x0 = r0.reshape(ch.solve_at(r0, w, p).x)[:3]          # the blade copy's x, y, z (kept first)
    n_int = fs0.cyclic.n_independent - fs0.kept_dofs.size
    errs = []
    for m in (2, 6, n_int):
        fs = FESector(fe, engine_order=EO, damping=fs0.damping, n_modes=m, params=fs0.params)
        s = fs.system()
        assert s.ndof == fs.kept_dofs.size + m
        r = ch.HBMResidual(s, nh=3, nt=50)
        x = r.reshape(ch.solve_at(r, w, p).x)[:3]
        errs.append(np.abs(x - x0).max() / np.abs(x0).max())
    assert errs[-1] < 1e-8
    assert errs[0] > errs[1] > errs[-1]


def test_pressing_the_blade_into_the_disk_raises_the_normal_force(pair):
    """The normal coordinate is the approach: the blade moved towards the disk by d (against
    the normal, static) gives N = N0 + kn d at the pair (the whole patch here: one pair)."""
    fs, sysm, _ = pair
    res = ch.HBMResidual(sysm, nh=1, nt=16)
    p = sysm.p()
    d = 1e-6
    X = res.reshape(np.zeros(res.nx))
    X[0:3, 0] = -d * fs.frames[0][2]                 # the blade copy's static x, y, z
    _, f = res.contact_time_series(X.ravel(), p, 0)
    np.testing.assert_allclose(f[:, 2], fs.params["N0"] + fs.params["kn"] * d, rtol=1e-12)


def test_a_blade_its_joint_alone_holds_gets_the_static_stick():
    """The lumped sector with no root spring (k_root = 0: the blade held by the Jenkins joint
    alone) is statically free: FESector gives harmonic 0 the joint's stick stiffness and the
    static problem solves (a bare Cholesky had passed this singular K)."""
    from fe_models import lumped_sector
    disk = ch.BladedDisk(k_root=0.0)
    fs = FESector(lumped_sector(disk), law="jenkins",
                  params={"kt": disk.kx, "mu": disk.mu, "N0": disk.n0, "E0": disk.e0})
    assert fs.static_stick
    assert not FESector(lumped_sector(ch.BladedDisk()), law="jenkins").static_stick
    sysm = fs.system()
    res = ch.HBMResidual(sysm, nh=3, nt=60)
    sol = ch.solve_at(res, 2 * math.pi * 540.0, sysm.p())
    assert sol.success


def test_the_blade_on_its_root_joint_is_traced_past_the_fold_of_its_opening_contact():
    """The shipped blade sector (coarse: 15 pairs, Nh 3): its root opens as the response grows
    (the normal motion at the root is several times the tangential), the joint softens and the
    branch folds back towards lower frequencies.  Without its contacts the blade is free, and
    its frictionless motion at the start frequency is 1e4 times the stuck one: taken as the
    scale of the contact coordinates it made the arc length the frequency alone, and the trace
    stopped at the fold (step_too_small, 317 Newton iterations); capped at
    continuation.X_SCALE_CAP times the start's, the trace turns at the fold and leaves the range
    at its start, every point a solution of the full residual."""
    pytest.importorskip("gmsh")
    pytest.importorskip("skfem")
    from casadi_hbm.continuation import X_SCALE_CAP
    from casadi_hbm.fe import blade_sector
    fs = FESector(blade_sector(target_dofs=2000, n_contact=12), engine_order=3, n_modes=20)
    sysm = fs.system()
    p = sysm.p()
    fb = float(ch.natural_frequencies_hz(sysm, p, h=1, bonded=True)[0])
    res = ch.HBMResidual(sysm, nh=3, nt=32)
    br = ch.trace_frf(res, p, 0.9 * fb, 1.02 * fb, options=ch.ContinuationOptions(
        progress=False))
    assert br.meta["condensed"]
    assert br.status == "left_range", br.message
    f = br.omega / (2 * np.pi)
    top = int(np.argmax(f))
    assert 0 < top < f.size - 1 and f[-1] < f[0]            # up to the fold, then back
    assert br.meta["x_scale"] <= X_SCALE_CAP * np.linalg.norm(br.Z[0]) * (1 + 1e-12)
    fe = np.linalg.norm(res.excitation(p))
    for k in (top - 1, top + 1, f.size - 2):                # before, past the fold, back
        R = res.residual(br.X[k], br.omega[k], p)
        assert np.linalg.norm(R) <= 1e-8 * fe
