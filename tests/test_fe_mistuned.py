"""The mistuned full disk of reduced FE sectors (casadi_hbm/fe/mistuned.py) against independent
truths: the tuned cyclic FESector (unreduced) for the linear and the friction response, the
UNREDUCED assembled disk (CyclicSector.disk()'s sector map, every sector rotated into place
here, with the same per-sector stiffness scaling) for the mistuned natural frequencies, and a
friction FRF of a mistuned truss ring traced with trace_frf, with its peak per blade."""
import math

import numpy as np
import pytest
import scipy.linalg as sla
import scipy.sparse as sp
import scipy.sparse.linalg as spla

import casadi_hbm as ch
from casadi_hbm.fe import FEModel
from casadi_hbm.fe.cyclic import CyclicSector, rotation
from casadi_hbm.fe.mistuned import MistunedDisk
from casadi_hbm.fe.sector import FESector

from fe_models import BARS, BLADE_BARS, EA, FACE, INNER, sector

NB, EO = 5, 2
PARAMS = {"kt": 3e5, "kn": 5e5, "mu": 0.3, "N0": 1.0, "E0": 5.0}
KW = dict(engine_order=EO, damping=(2.0, 2e-5), params=PARAMS)
DELTA = np.array([0.04, -0.03, 0.02, 0.0, -0.05])


def unreduced_disk(fe, delta, part=None):
    """(K, M) of the whole unreduced disk with K_j = K + delta_j K_part (part None: K) in
    sector j, each sector rotated into place (its DOFs' x, y, z turned by j alpha) and
    scattered by CyclicSector.disk()'s DOF map (the right face onto the next left face)."""
    cs = CyclicSector(fe)
    K0, _, _, dof_of = cs.disk()
    n, N = fe.ndof, K0.shape[0]
    P = fe.K if part is None else part
    R0 = {}
    for i, (node, d) in enumerate(fe.dofs):
        R0.setdefault(int(node), {})[int(d)] = i
    K, M = sp.csr_matrix((N, N)), sp.csr_matrix((N, N))
    for j in range(cs.n_sectors):
        Q = rotation(cs.axis, j * cs.alpha)
        r, c, v = [], [], []
        for dd in R0.values():
            idx = [dd[1], dd[2], dd[3]]
            for a in range(3):
                for b in range(3):
                    r.append(idx[a])
                    c.append(idx[b])
                    v.append(Q[a, b])
        Rj = sp.csr_matrix((v, (r, c)), shape=(n, n))
        S = sp.csr_matrix((np.ones(n), (np.arange(n), dof_of[j])), shape=(n, N))
        for A, out in ((fe.K + delta[j] * P, "K"), (fe.M, "M")):
            B = S.T @ (Rj @ A @ Rj.T) @ S
            if out == "K":
                K = K + B
            else:
                M = M + B
    return K, M, K0


def lowest_hz(K, M, n):
    lam = sla.eigh(K.toarray(), M.toarray(), eigvals_only=True)[:n]
    return np.sqrt(lam) / (2 * math.pi)


def blade_bars_stiffness(fe):
    """The stiffness of the truss sector's blade bars (every bar on the blade copy of interior
    node 1 or on the outermost node, interior node 2), from tests/fe_models.py's bar list."""
    nf, ni = len(FACE), len(INNER)
    idx = {("f", i): i for i in range(nf)} | {("i", i): nf + i for i in range(ni)} \
        | {("n", i): nf + ni + i for i in range(nf)} | {("b", 0): fe.nodes.size - 1}
    X = fe.coords
    K = np.zeros((fe.ndof, fe.ndof))
    for (a, b), ea in zip(BARS, EA):
        if (a, b) in BLADE_BARS:
            a = ("b", 0)
        if not {a, b} & {("b", 0), ("i", 2)}:
            continue
        na, nb_ = idx[a], idx[b]
        e = X[nb_] - X[na]
        L = np.linalg.norm(e)
        k = ea / L * np.outer(e, e) / L ** 2
        for p, q, s in ((na, na, 1), (nb_, nb_, 1), (na, nb_, -1), (nb_, na, -1)):
            K[3 * p:3 * p + 3, 3 * q:3 * q + 3] += s * k
    return sp.csr_matrix(K)


@pytest.fixture(scope="module")
def fe():
    return sector(NB, contact=True)


def test_unreduced_reference_assembly_is_cyclic_disk(fe):
    """The test's own rotated assembly with delta = 0 is CyclicSector.disk()'s K."""
    K, _, K0 = unreduced_disk(fe, np.zeros(NB))
    assert abs(K - K0).max() <= 1e-12 * abs(K0).max()


def harmonic_errors(rs, xs, rd, md, X):
    """max over sectors j and harmonics h of |Z_j,h - Z_0,h e^{i h phi_j}| at the response
    DOFs (Z = X_cos - i X_sin): a tuned disk's sector j is sector 0 a time j EO / Nb of a
    period later."""
    lay = rs.layout
    err = 0.0
    for j in range(md.n_sectors):
        xj = X[md.response_dofs(j)]
        for h, c, s in zip(lay.harmonics, lay.cos_index, lay.sin_index):
            if h == 0:
                err = max(err, np.abs(xj[:, c] - xs[:, c]).max())
                continue
            z0, zj = xs[:, c] - 1j * xs[:, s], xj[:, c] - 1j * xj[:, s]
            err = max(err, np.abs(zj - z0 * np.exp(1j * h * md.phase(j))).max())
    return err / np.abs(xs).max()


def test_tuned_disk_with_every_mode_is_the_fe_sector(fe):
    """delta = 0 and every interior mode kept (the reduction exact): stuck (mu = 50) and with
    stick-slip and separation (mu = 0.3), near the first two bonded ND-2 modes, every blade's
    response is the unreduced cyclic FESector's, phase-shifted by h * 2 pi EO j / Nb, to
    1e-9; the friction changes it."""
    fs = FESector(fe, **KW)
    s0 = fs.system()
    md = MistunedDisk(fe, n_modes=None, **KW)
    assert md.n_modes == fe.ndof - md.boundary.size
    sd = md.system()
    assert sd.ndof == NB * (md.left_dofs.size + 9 + md.n_modes)
    nh, nt = 3, 10 * NB
    rs, rd = ch.HBMResidual(s0, nh=nh, nt=nt), ch.HBMResidual(sd, nh=nh, nt=nt)
    change = []
    for f in ch.natural_frequencies_hz(s0, s0.p(), h=1, bonded=True)[:2]:
        w = 2 * math.pi * 1.005 * f
        tips = []
        for mu in (50.0, 0.3):
            a, b = ch.solve_at(rs, w, s0.p(mu=mu)), ch.solve_at(rd, w, sd.p(mu=mu))
            assert a.success and b.success
            xs = rs.reshape(a.x)[[6, 7, 8]]              # FESector's kept: blade, disk, tip
            assert harmonic_errors(rs, xs, rd, md, rd.reshape(b.x)) < 1e-9
            tips.append(np.abs(xs[2]).max())               # the tip
        change.append(abs(tips[1] / tips[0] - 1))
    assert max(change) > 1e-3                         # far above the 1e-9 agreement


def test_tuned_disk_converges_in_n_modes(fe):
    """Truncated reductions: the disk's frequencies are upper bounds of the unreduced disk's
    (Rayleigh-Ritz) that fall as modes are added and are exact with every mode; the response
    with the friction contacts (N0 = 200 N) converges to the unreduced FESector's."""
    kw = KW | {"params": PARAMS | {"N0": 200.0}}
    K, M, _ = unreduced_disk(fe, np.zeros(NB))
    f_ref = lowest_hz(K, M, 15)
    fs = FESector(fe, **kw)
    s0 = fs.system()
    rs = ch.HBMResidual(s0, nh=3, nt=50)
    w = 2 * math.pi * 1.005 * ch.natural_frequencies_hz(s0, s0.p(), h=1, bonded=True)[0]
    a = ch.solve_at(rs, w, s0.p())
    xs = rs.reshape(a.x)[[6, 7, 8]]
    n_int = fe.ndof - MistunedDisk(fe, n_modes=0, **KW).boundary.size
    f_err, x_err = [], []
    for m in range(n_int + 1):
        md = MistunedDisk(fe, n_modes=m, **kw)
        e = md.frequencies(15) / f_ref - 1
        assert e.min() > -1e-10
        f_err.append(e.max())
        sd = md.system()
        rd = ch.HBMResidual(sd, nh=3, nt=50)
        b = ch.solve_at(rd, w, sd.p())
        assert b.success
        x_err.append(harmonic_errors(rs, xs, rd, md, rd.reshape(b.x)))
    assert all(f_err[i + 1] <= f_err[i] + 1e-12 for i in range(n_int))
    assert f_err[0] > 1e-4 and f_err[-1] < 1e-10
    assert x_err[0] > 1e-4 and x_err[-1] < 1e-9


@pytest.mark.parametrize("part", ["sector", "blade_bars"])
def test_mistuned_frequencies_equal_the_unreduced_disk(fe, part):
    """Per-sector stiffness mistuning (the whole sector, or the blade's bars) of the reduced
    disk against the unreduced assembled disk with the same scaling: exact (1e-10) with every
    interior mode, upper bounds falling with n_modes otherwise; the mistuning splits the
    tuned disk's pairs."""
    Kp = None if part == "sector" else blade_bars_stiffness(fe)
    K, M, _ = unreduced_disk(fe, DELTA, Kp)
    f_ref = lowest_hz(K, M, 45)                  # up to the bar modes (the low ones are
    #                                              the truss's mechanisms on its soft springs)
    md0 = MistunedDisk(fe, delta=DELTA, mistuned_part=Kp, n_modes=0, **KW)
    n_int = fe.ndof - md0.boundary.size
    errs = []
    for m in range(n_int + 1):
        md = MistunedDisk(fe, delta=DELTA, mistuned_part=Kp, n_modes=m, **KW)
        e = md.frequencies(45) / f_ref - 1
        assert e.min() > -1e-10
        errs.append(e.max())
    assert all(errs[i + 1] <= errs[i] + 1e-12 for i in range(n_int))
    assert errs[-1] < 1e-10
    tuned = MistunedDisk(fe, n_modes=None, **KW).frequencies(45)
    assert np.abs(f_ref / tuned - 1).max() > 5e-3               # the mistuning matters
    if part == "sector":
        # the tuned disk has repeated (travelling-wave) pairs, the mistuned one none
        assert np.min(np.diff(tuned)) < 1e-8 * tuned.max()
        assert np.min(np.diff(f_ref)) > 1e-5 * f_ref.max()


def test_whole_sector_scaling_is_exact_at_any_n_modes(fe):
    """A Young's modulus factor 1 + c of every sector scales every frequency of the reduced
    disk by sqrt(1 + c), whatever n_modes (scaling K changes neither the constraint modes nor
    the fixed-interface shapes); a node set covering the whole sector is the same part."""
    c = 0.07
    for m in (0, 1):
        f0 = MistunedDisk(fe, n_modes=m, **KW).frequencies(20)
        f1 = MistunedDisk(fe, delta=np.full(NB, c), n_modes=m, **KW).frequencies(20)
        np.testing.assert_allclose(f1, math.sqrt(1 + c) * f0, rtol=1e-11)
    fe_all = FEModel(K=fe.K, M=fe.M, dofs=fe.dofs, nodes=fe.nodes, coords=fe.coords,
                     node_sets=dict(fe.node_sets) | {"all": fe.nodes}, meta=fe.meta,
                     name=fe.name)
    a = MistunedDisk(fe_all, delta=DELTA, mistuned_part="all", n_modes=1, **KW)
    b = MistunedDisk(fe, delta=DELTA, n_modes=1, **KW)
    assert abs(a.K - b.K).max() <= 1e-12 * abs(b.K).max()


FRF_KW = KW | {"params": PARAMS | {"N0": 200.0, "E0": 4.0}}
FRF = dict(lo=69.5, hi=73.0, nh=3, nt=10 * NB)
"""The friction FRFs: the truss ring's blade-mode family near 71 Hz, E0 = 4 N, N0 = 200 N (the
contacts' nonlinearity lowers the tuned peak by 3 % from the stuck one), Nt a multiple of Nb
(every blade sampled at the same phases of its motion).  (At E0 = 5 N the mistuned trace stops
with step_too_small near 70.8 Hz: a limit of the continuation, not of the model.)"""


def trace_disk(fe, delta):
    md = MistunedDisk(fe, delta=delta, n_modes=None, **FRF_KW)
    sd = md.system()
    br = ch.trace_frf(ch.HBMResidual(sd, nh=FRF["nh"], nt=FRF["nt"]), sd.p(), FRF["lo"],
                      FRF["hi"], records=md.blade_measures())
    assert br.status == "completed"
    return br


def blade_curves(br):
    """(Nb, points): each blade's amplitude along the branch."""
    return np.array([br.records[f"blade{j}_amp_m"] for j in range(NB)])


def test_friction_frf_peak_per_blade(fe):
    """Friction FRFs of the whole disk traced with trace_frf, per blade: tuned (delta = 0)
    every blade's refined peak is the same (1e-8; the points between, converged to the
    trace's tolerance, agree to 1e-3); mistuned (every sector's Young's modulus by +-2.5 %;
    the truss's blade bars hardly strain in this family) the blades' peaks differ by more
    than 20 % and the largest (the branch's default measure, refined) is above the tuned
    peak."""
    br0 = trace_disk(fe, np.zeros(NB))
    c0 = blade_curves(br0)
    assert np.abs(c0 - c0[0]).max() < 1e-3 * c0.max()
    peaks = [br0.peak(measure=f"blade{j}_amp_m") for j in range(NB)]
    v0 = np.array([p.value for p in peaks])
    assert np.ptp(v0) < 1e-8 * v0.max()
    assert max(abs(p.f_hz / peaks[0].f_hz - 1) for p in peaks) < 1e-6
    pk0 = br0.peak()
    assert FRF["lo"] < pk0.f_hz < FRF["hi"] and abs(pk0.value / v0.max() - 1) < 1e-8
    br = trace_disk(fe, 0.5 * DELTA)
    v = blade_curves(br).max(axis=1)                    # each blade's best point
    assert np.ptp(v) > 0.2 * v.max()
    pk = br.peak()
    assert FRF["lo"] < pk.f_hz < FRF["hi"] and pk.value >= v.max() > pk0.value


@pytest.mark.slow
def test_tuned_friction_frf_peak_is_the_fe_sector_peak(fe):
    """The tuned disk's friction FRF peak on every blade is the cyclic FESector's (value 1e-8,
    frequency 1e-6), and the contacts lower it below the stuck one."""
    fs = FESector(fe, **FRF_KW)
    s0 = fs.system()
    lo, hi, nh, nt = FRF["lo"], FRF["hi"], FRF["nh"], FRF["nt"]
    b0 = ch.trace_frf(ch.HBMResidual(s0, nh=nh, nt=nt), s0.p(), lo, hi)
    stuck = ch.trace_frf(ch.HBMResidual(s0, nh=nh, nt=nt), s0.p(mu=50.0), lo, hi)
    pk0 = b0.peak()
    assert b0.status == "completed" and lo < pk0.f_hz < hi
    assert pk0.value < 0.99 * stuck.peak().value
    br = trace_disk(fe, np.zeros(NB))
    for j in range(NB):
        p = br.peak(measure=f"blade{j}_amp_m")
        assert abs(p.value / pk0.value - 1) < 1e-8 and abs(p.f_hz / pk0.f_hz - 1) < 1e-6


def test_expand_joins_the_faces(fe):
    """expand(z, j) of a disk vector (the static response to a load on every blade's tip):
    the kept DOFs are z's, and sector j's right face is sector j+1's left face turned by the
    sector angle (the DOFs of each sector are in its own frame)."""
    md = MistunedDisk(fe, delta=DELTA, n_modes=2, **KW)
    f = np.zeros(md.ndof)
    for j in range(NB):
        f[md.response_dofs(j)] = [0.0, 0.6, 0.8]
    z = spla.spsolve(md.K.tocsc(), f)
    Q = rotation((0, 0, 1), 2 * math.pi / NB)
    L, R = fe.dof_index("left"), fe.dof_index("right")
    for j in range(NB):
        x, x_next = md.expand(z, j), md.expand(z, (j + 1) % NB)
        kept = md.sector.kept_dofs
        np.testing.assert_allclose(x[kept], z[md.dof(j, kept)], rtol=0, atol=1e-15)
        np.testing.assert_allclose(x[R], x_next[L] @ Q.T, rtol=0,
                                   atol=1e-12 * np.abs(x).max())


def test_static_stick_of_a_blade_held_by_its_joint_only():
    """The lumped disk without its root spring (the blade held by the Jenkins joint only):
    the disk's static problem gets the joints' stick stiffness as FESector's does, and the
    tuned disk's blades solve as the FESector's, phase-shifted (1e-9)."""
    from fe_models import lumped_sector
    disk = ch.BladedDisk(k_root=0.0)
    kw = dict(engine_order=disk.engine_order, law="jenkins",
              params={"kt": disk.kx, "mu": disk.mu, "N0": disk.n0, "E0": disk.e0})
    fs = FESector(lumped_sector(disk), **kw)
    md = MistunedDisk(lumped_sector(disk), **kw)
    s0, sd = fs.system(), md.system()
    assert fs.static_stick and sd.harmonic_matrices is not None
    rs, rd = ch.HBMResidual(s0, nh=1, nt=30), ch.HBMResidual(sd, nh=1, nt=30)
    w = 2 * math.pi * 540.0
    a, b = ch.solve_at(rs, w, s0.p()), ch.solve_at(rd, w, sd.p())
    assert a.success and b.success
    xs = rs.reshape(a.x)[[3]]                          # FESector's kept: root, disk, middle, tip
    assert harmonic_errors(rs, xs, rd, md, rd.reshape(b.x)) < 1e-9


def test_errors(fe):
    with pytest.raises(ValueError, match="delta must be 5 finite"):
        MistunedDisk(fe, delta=[0.1, 0.2])
    with pytest.raises(ValueError, match="delta must be 5 finite"):
        MistunedDisk(fe, delta=[0.1, -1.0, 0, 0, 0])
    with pytest.raises(ValueError, match="n_modes = 4 is out of range"):
        MistunedDisk(fe, n_modes=4)
    with pytest.raises(ValueError, match="not both"):
        MistunedDisk(fe, n_modes=2, f_max=100.0)
    with pytest.raises(ValueError, match="K couples the node set"):
        MistunedDisk(fe, delta=DELTA, mistuned_part="contact_blade", n_modes=1)
    with pytest.raises(ValueError, match="mistuned_part must be 24x24"):
        MistunedDisk(fe, delta=DELTA, mistuned_part=sp.identity(3), n_modes=1)
    with pytest.raises(ValueError, match="law = 'coulomb' is not allowed"):
        MistunedDisk(fe, law="coulomb")
    with pytest.raises(ValueError, match="delta must be 5 finite"):
        MistunedDisk(fe, delta=["a"] * 5)
    with pytest.raises(ValueError, match=r"mistuned_part = \(a matrix\) holds no stiffness"):
        MistunedDisk(fe, delta=DELTA, mistuned_part=sp.csr_matrix((24, 24)), n_modes=1)
    # f_max alone replaces the default mode count
    assert MistunedDisk(fe, f_max=1e6).reduction.n_modes == MistunedDisk(fe, n_modes=None) \
        .reduction.n_modes
    md = MistunedDisk(fe, n_modes=1)
    with pytest.raises(ValueError, match="not a kept DOF"):
        md.dof(0, [int(md.boundary[0]) + 100])
    with pytest.raises(ValueError, match="sector = 5 is out of range"):
        md.response_dofs(5)


@pytest.mark.slow
def test_blade_mistuning_of_the_shipped_blade_disk_converges():
    """The shipped gmsh + scikit-fem blade-disk sector (order 1, ~2000 DOFs, 12 sectors), the
    contact pairs tied by a stiff penalty: blade-only mistuning by the node set "blade" (the
    blade touches the disk only through the pairs, so K's block on it is the blade's
    stiffness) against the unreduced assembled disk (21672 DOFs, ARPACK): the 30 lowest
    frequencies of the reduced disk are upper bounds whose error falls with n_modes (below
    1e-4 at 40 modes); the mistuning moves them by more than that."""
    pytest.importorskip("gmsh")
    pytest.importorskip("skfem")
    from casadi_hbm.fe import blade_sector, tie_stiffness
    nb = 12
    fe = blade_sector(n_sectors=nb, target_dofs=2000, n_contact=12, order=1)
    mask = np.isin(fe.dofs[:, 0], fe.node_set("blade"))
    D = sp.diags(mask.astype(float))
    Kb = sp.csr_matrix(D @ fe.K @ D)
    delta = 0.05 * np.sin(2.3 * np.arange(nb))
    a = MistunedDisk(fe, delta=delta, mistuned_part="blade", n_modes=5)
    b = MistunedDisk(fe, delta=delta, mistuned_part=Kb, n_modes=5)
    assert abs(a.K - b.K).max() == 0.0
    fe_t = FEModel(K=fe.K + tie_stiffness(fe, 1e9), M=fe.M, dofs=fe.dofs, nodes=fe.nodes,
                   coords=fe.coords, node_sets=fe.node_sets, meta=fe.meta, name="tied")
    K, M, _ = unreduced_disk(fe_t, delta, Kb)
    lam = spla.eigsh(K.tocsc(), k=30, M=M.tocsc(), sigma=0.0, which="LM",
                     return_eigenvectors=False)
    f_ref = np.sort(np.sqrt(lam)) / (2 * math.pi)
    errs = []
    for m in (5, 10, 20, 40):
        e = MistunedDisk(fe_t, delta=delta, mistuned_part=Kb, n_modes=m).frequencies(30) \
            / f_ref - 1
        assert e.min() > -1e-9
        errs.append(e.max())
    assert all(errs[i + 1] < errs[i] for i in range(len(errs) - 1)) and errs[-1] < 1e-4
    tuned = MistunedDisk(fe_t, n_modes=40).frequencies(30)
    assert np.abs(f_ref / tuned - 1).max() > 1e-3


def lumped_mistuned(seed=3, level=0.03):
    """The Table 1 disk mistuned (BladedDisk.mistuned: blade j's k_tip and k_middle by
    1 + delta_j), its lumped sector as an FE model and the MistunedDisk of it with the blade
    springs as the mistuned part; the map of BladedDisk's full-model DOFs (4 j + tip, middle,
    root, disk) onto the MistunedDisk's."""
    from fe_models import lumped_sector
    disk = ch.BladedDisk.mistuned(level=level, seed=seed)
    fe = lumped_sector(disk)
    Kp = np.zeros((5, 5))
    for (a, b), k in (((0, 1), disk.k_tip), ((1, 2), disk.k_middle)):   # tip-middle-root
        Kp[np.ix_([a, b], [a, b])] += k * np.array([[1.0, -1.0], [-1.0, 1.0]])
    md = MistunedDisk(fe, delta=disk.blade_stiffness_dev, mistuned_part=sp.csr_matrix(Kp),
                      engine_order=disk.engine_order, law="jenkins",
                      params={"kt": disk.kx, "mu": disk.mu, "N0": disk.n0, "E0": disk.e0})
    idx = np.concatenate([md.dof(j, fe.dof_index([1, 2, 3, 4], (2,)).ravel())
                          for j in range(disk.n_sectors)])
    return disk, md, idx


def test_lumped_table1_mistuned_disk_is_the_bladed_disk_full_model():
    """The paper's lumped sector written as an FE model (every DOF on the boundary: no
    reduction), mistuned by its blade springs, is BladedDisk.mistuned's full model: the same
    residual (1e-11) at random harmonics, and the same bonded natural frequencies."""
    disk, md, idx = lumped_mistuned()
    s_fe, s_ref = md.system(), disk.system("full")
    assert md.n_modes == 0 and s_fe.ndof == s_ref.ndof == 4 * disk.n_sectors
    r_fe, r_ref = ch.HBMResidual(s_fe, nh=3, nt=90), ch.HBMResidual(s_ref, nh=3, nt=90)
    X = np.random.default_rng(1).normal(size=r_ref.reshape(np.zeros(r_ref.nx)).shape) * 1e-4
    Xf = np.zeros_like(X)
    Xf[idx] = X
    w = 2 * math.pi * 550.0
    R_fe = r_fe.reshape(r_fe.residual(Xf.ravel(), w, s_fe.p()))
    R_ref = r_ref.reshape(r_ref.residual(X.ravel(), w, s_ref.p()))
    np.testing.assert_allclose(R_fe[idx], R_ref, rtol=1e-11, atol=1e-9 * np.abs(R_ref).max())
    f_fe = ch.natural_frequencies_hz(s_fe, s_fe.p(), h=1, bonded=True)
    f_ref = ch.natural_frequencies_hz(s_ref, s_ref.p(), h=1, bonded=True)
    np.testing.assert_allclose(f_fe, f_ref, rtol=1e-10)


@pytest.mark.slow
def test_lumped_table1_mistuned_frf_peaks_per_blade_are_the_bladed_disks():
    """Friction FRF (Jenkins joints, Nh 3, Nt 90) of the mistuned lumped disk as MistunedDisk
    and as BladedDisk's full model: the peaks of the most and the least responding blades
    agree (1e-8 in value, 1e-7 in frequency), and mistuning (3 %) amplifies the largest
    above the tuned disk's peak."""
    disk, md, idx = lumped_mistuned()
    s_fe, s_ref = md.system(), disk.system("full")
    nb, lo, hi = disk.n_sectors, 535.0, 560.0
    ref_measures = [ch.measure("max", dof=[4 * j], name=f"blade{j}_amp_m") for j in range(nb)]
    b_fe = ch.trace_frf(ch.HBMResidual(s_fe, nh=3, nt=90), s_fe.p(), lo, hi,
                        records=md.blade_measures())
    b_ref = ch.trace_frf(ch.HBMResidual(s_ref, nh=3, nt=90), s_ref.p(), lo, hi,
                         records=ref_measures)
    assert b_fe.status == b_ref.status == "completed"
    best = np.array([np.max(b_ref.records[f"blade{j}_amp_m"]) for j in range(nb)])
    for j in (int(best.argmax()), int(best.argmin())):
        p_fe = b_fe.peak(measure=f"blade{j}_amp_m")
        p_ref = b_ref.peak(measure=f"blade{j}_amp_m")
        assert abs(p_fe.value / p_ref.value - 1) < 1e-8
        assert abs(p_fe.f_hz / p_ref.f_hz - 1) < 1e-7
    tuned = ch.BladedDisk()
    s_t = tuned.system("cyclic")
    pk_t = ch.trace_frf(ch.HBMResidual(s_t, nh=3, nt=90), s_t.p(), lo, hi).peak().value
    assert b_fe.peak().value > 1.5 * pk_t
