"""The parametric blade-disk sector (casadi_hbm/fe/blade.py): its node sets, mass, stiffness,
rigid modes, the assembly against scikit-fem's own elasticity form, reproducibility, the
nodal-diameter frequencies of the bonded sector, and bad parameters."""
import math
import sys

import numpy as np
import pytest
import scipy.sparse as sp
import scipy.sparse.linalg as spla

gmsh = pytest.importorskip("gmsh")
skfem = pytest.importorskip("skfem")

from casadi_hbm.fe.blade import (DEFAULTS, assemble_elasticity, blade_sector,  # noqa: E402
                                 bonded, tie_stiffness)
from casadi_hbm.fe.cyclic import CyclicSector, rotation  # noqa: E402

COARSE = 3000


@pytest.fixture(scope="module")
def fe():
    return blade_sector(target_dofs=COARSE)


@pytest.fixture(scope="module")
def free():
    return blade_sector(target_dofs=COARSE, clamp_bore=False)


def lowest(K, M, n):
    """The n lowest eigenvalues of (K, M), shift-invert below zero (K may be singular): the
    shift -(2 pi 10 Hz)^2, far enough from the rigid modes' 0 that K - sigma M factors
    accurately (a shift of -1 (rad/s)^2 left it singular to round-off on the free sector and
    gave a spurious -2e8 in one CI run), and a fixed ARPACK start vector."""
    lam = spla.eigsh(K.tocsc(), k=n, M=M.tocsc(), sigma=-(2 * math.pi * 10.0) ** 2,
                     which="LM", v0=np.ones(K.shape[0]), return_eigenvectors=False)
    return np.sort(lam)


def test_cyclic_faces_contact_pairs_and_points(fe):
    p = DEFAULTS
    nb = fe.meta["n_sectors"]
    assert nb == p["n_sectors"] and tuple(fe.meta["axis"]) == (0.0, 0.0, 1.0)
    xl, xr = fe.node_coords("left"), fe.node_coords("right")
    assert len(xl) == len(xr) > 0
    Q = rotation((0, 0, 1), 2 * math.pi / nb)
    assert np.abs(xl @ Q.T - xr).max() <= 1e-9 * p["rim_radius"]
    th = np.arctan2(xl[:, 1], xl[:, 0])
    np.testing.assert_allclose(th, -math.pi / nb, atol=1e-12)
    # the contact pairs: coincident, on the rim, >= n_contact, radial normals
    cb, cd = fe.node_coords("contact_blade"), fe.node_coords("contact_disk")
    assert len(cb) == len(cd) >= p["n_contact"] >= 50
    assert np.abs(cb - cd).max() <= 1e-12 * p["rim_radius"]
    assert np.intersect1d(fe.node_set("contact_blade"), fe.node_set("contact_disk")).size == 0
    # on the rim: the vertices exactly, the P2 mid-edge points within the sagitta of their
    # straight edge (longest: the diagonal of a patch cell, sqrt(2) x the grid spacing)
    r = np.hypot(cd[:, 0], cd[:, 1])
    sag = (2 * fe.meta["patch_spacing"]) ** 2 / (8 * p["rim_radius"])
    assert np.all(r <= p["rim_radius"] * (1 + 1e-9))
    assert np.all(r >= p["rim_radius"] - sag)
    assert np.sum(np.abs(r / p["rim_radius"] - 1) < 1e-9) >= len(r) // 4
    n0 = np.asarray(fe.meta["contact_normal"])
    assert abs(np.linalg.norm(n0) - 1) < 1e-12 and n0[2] == 0.0
    nn = fe.meta["contact_normals"]
    np.testing.assert_allclose(nn[:, :2], cd[:, :2] / np.hypot(cd[:, 0], cd[:, 1])[:, None],
                               atol=1e-12)
    # the lumped areas sum to the patch: the root section (chord x thickness) on the rim
    areas = fe.meta["contact_areas"]
    assert areas.shape == (len(cd),) and np.all(areas > 0)
    assert abs(areas.sum() / (p["chord"] * p["blade_thickness"]) - 1) < 0.02
    # the blade's nodes are the contact's blade side and the rest of the blade, never the disk
    blade = set(fe.node_set("blade").tolist())
    assert set(fe.node_set("contact_blade").tolist()) <= blade
    assert not set(fe.node_set("contact_disk").tolist()) & blade
    # ... every node of it: K couples the set to nothing else (the joint is the contact's;
    # at order 2 the mid-edge points were missing from it)
    on = np.isin(fe.dofs[:, 0], fe.node_set("blade"))
    cross = sp.csr_matrix(fe.K)[on][:, ~on]
    assert on.sum() == 3 * len(blade) and (cross.nnz == 0 or abs(cross).max() == 0.0)
    # force near 80 % height on the leading edge, response on the tip
    xf = fe.node_coords("force")[0]
    hf = (xf[0] - p["rim_radius"]) / p["blade_height"]
    assert abs(hf - 0.8) < 0.15 and xf[2] < 0
    xt = fe.node_coords("response")[0]
    assert abs(xt[0] - (p["rim_radius"] + p["blade_height"])) < 1e-12
    assert fe.node_set("force")[0] in blade and fe.node_set("response")[0] in blade
    assert fe.node_set("fixed").size == 0


def test_bore_clamped_and_mass_is_rho_volume(fe, free):
    p = DEFAULTS
    # the clamped model has no DOF on the bore; the free one has them
    bore = free.node_coords("bore")
    np.testing.assert_allclose(np.hypot(bore[:, 0], bore[:, 1]), p["bore_radius"], rtol=1e-2)
    assert not np.isin(free.node_set("bore"), fe.dofs[:, 0]).any()
    assert free.ndof - fe.ndof == 3 * free.node_set("bore").size
    # a rigid translation carries the whole mass: rho x gmsh's mesh volume
    for d in (1, 2, 3):
        u = (free.dofs[:, 1] == d).astype(float)
        m = u @ free.M @ u
        assert abs(m / (p["rho"] * free.meta["volume"]) - 1) < 1e-9
    # the mesh volume is the geometry's (faceting of the cylinders only)
    assert abs(free.meta["volume"] / free.meta["volume_cad"] - 1) < 2e-3


def test_symmetric_psd_and_rigid_modes(fe, free):
    for A in (fe.K, fe.M, free.K, free.M):
        assert abs(A - A.T).max() <= 1e-12 * abs(A).max()
    w2 = (2 * math.pi * 10.0) ** 2           # far below the first elastic mode (~370 Hz)
    # clamped: the loose blade's 6 rigid modes (it touches the disk only through the pairs),
    # then elastic; bonded: positive definite
    lam = lowest(fe.K, fe.M, 8)
    assert np.all(np.abs(lam[:6]) < w2) and np.all(lam[6:] > 100 * w2)
    lam = lowest(bonded(fe).K, bonded(fe).M, 2)
    assert lam[0] > 100 * w2
    # unclamped: 12 rigid modes (disk + blade) loose, 6 bonded
    lam = lowest(free.K, free.M, 14)
    assert np.all(np.abs(lam[:12]) < w2) and np.all(lam[12:] > 100 * w2)
    bf = bonded(free)
    lam = lowest(bf.K, bf.M, 8)
    assert np.all(np.abs(lam[:6]) < w2) and np.all(lam[6:] > 100 * w2)


@pytest.mark.parametrize("element", ["P1", "P2"])
def test_assembly_equals_scikit_fems_elasticity_form(element):
    from skfem.helpers import dot
    from skfem.models.elasticity import lame_parameters, linear_elasticity
    m = skfem.MeshTet.init_tensor(np.linspace(0, 1, 4), np.linspace(0, 0.5, 3),
                                  np.linspace(0, 0.3, 3))
    m = skfem.MeshTet(m.p + 0.05 * np.sin(7 * m.p[[1, 2, 0]]), m.t)     # distorted tets
    el = skfem.ElementTetP2() if element == "P2" else skfem.ElementTetP1()
    E, nu, rho = 2e11, 0.3, 7800.0
    K, M, sd = assemble_elasticity(m, el, E, nu, rho, chunk=7)          # several chunks
    bv = skfem.Basis(m, skfem.ElementVector(el))
    K2 = skfem.asm(linear_elasticity(*lame_parameters(E, nu)), bv)

    @skfem.BilinearForm
    def mass(u, v, w):
        return rho * dot(u, v)

    M2 = skfem.asm(mass, bv)
    perm = np.empty(K.shape[0], dtype=int)
    for a in range(3):
        perm[3 * sd.nodal_dofs[0] + a] = bv.nodal_dofs[a]
        if element == "P2":
            perm[3 * sd.edge_dofs[0] + a] = bv.edge_dofs[a]
    assert abs(K - K2[perm][:, perm]).max() <= 1e-13 * abs(K2).max()
    assert abs(M - M2[perm][:, perm]).max() <= 1e-13 * abs(M2).max()


def test_reproducible_and_gmsh_left_clean(fe, capfd):
    assert not gmsh.isInitialized()
    capfd.readouterr()
    again = blade_sector(target_dofs=COARSE)
    out, err = capfd.readouterr()                 # gmsh's C++ output too (file descriptors)
    assert out == "" and err == ""
    assert again.ndof == fe.ndof
    np.testing.assert_array_equal(again.dofs, fe.dofs)
    assert abs(again.K - fe.K).max() == 0.0 and abs(again.M - fe.M).max() == 0.0
    for k, v in fe.node_sets.items():
        np.testing.assert_array_equal(again.node_sets[k], v)
    assert not gmsh.isInitialized()
    # a user's gmsh session is kept, with its current model
    gmsh.initialize(readConfigFiles=False, interruptible=False)
    try:
        gmsh.option.setNumber("General.Terminal", 0)
        gmsh.model.add("mine")
        gmsh.model.occ.addBox(0, 0, 0, 1, 1, 1)
        gmsh.model.occ.synchronize()
        inside = blade_sector(target_dofs=COARSE)
        assert gmsh.isInitialized() and gmsh.model.getCurrent() == "mine"
        assert gmsh.model.getEntities(3) == [(3, 1)]
        assert inside.ndof == fe.ndof
    finally:
        gmsh.finalize()


def test_target_dofs_and_mesh_size(fe):
    assert abs(fe.ndof / COARSE - 1) < 0.15
    by_size = blade_sector(target_dofs=None, mesh_size=fe.meta["mesh_size"])
    assert by_size.ndof == fe.ndof
    assert fe.meta["source"]["generator"] == "casadi_hbm.fe.blade.blade_sector"
    assert fe.meta["source"]["parameters"]["target_dofs"] == COARSE


def test_linear_tets_lock_in_bending(fe):
    """P1 tets of the same DOF count put the first (bending) family far too high: the reason
    the default is P2."""
    p1 = blade_sector(target_dofs=COARSE, order=1)
    assert len(p1.node_set("contact_blade")) >= 50
    f1 = CyclicSector(bonded(p1)).frequencies(0, n=1)[0]
    f2 = CyclicSector(bonded(fe)).frequencies(0, n=1)[0]
    assert f1 > 1.3 * f2


def test_nodal_diameters_of_the_bonded_sector(fe):
    """The stuck structure's first family, ND 0 .. Nb/2, with the pairs merged and with a
    stiff penalty tie (which tends to the merged DOFs)."""
    nb = fe.meta["n_sectors"]
    cs = CyclicSector(bonded(fe))
    f = np.array([cs.frequencies(k, n=1)[0] for k in (0, 1, 2, nb // 2)])
    # one blade family: the disk (40 mm thick) is far stiffer than the blade, so the ND
    # frequencies of the family lie within 1 %, rising with the nodal diameter
    assert np.all(np.diff(f) > 0) and f[-1] / f[0] - 1 < 0.01
    # the free-standing blade's cantilever estimate (1.875^2 / (2 pi L^2) sqrt(EI / rho A) of
    # the root section) is of the same order
    p = DEFAULTS
    beam = 1.875 ** 2 / (2 * math.pi * p["blade_height"] ** 2) * math.sqrt(
        p["E"] * p["blade_thickness"] ** 2 / (12 * p["rho"]))
    assert 0.5 < f[0] / beam < 2.0
    cs_loose = CyclicSector(fe)
    for k, fk in ((0, f[0]), (nb // 2, f[-1])):
        kt = 1e4 * fe.K.diagonal().max()
        fp = cs_loose.frequencies(k, n=7, extra_stiffness=tie_stiffness(fe, kt))
        assert abs(fp[0] / fk - 1) < 1e-4


@pytest.mark.slow
def test_refinement_trend():
    """ND 0 and Nb/2 first-family frequencies against the mesh density: falling (conforming
    elements are stiff) with shrinking steps, and within 1 % between the two finest."""
    rows = []
    for t in (3000, 10000, 30000):
        fe = blade_sector(target_dofs=t)
        cs = CyclicSector(bonded(fe))
        rows.append([cs.frequencies(k, n=1)[0] for k in (0, fe.meta["n_sectors"] // 2)])
    rows = np.array(rows)
    d = np.abs(np.diff(rows, axis=0)) / rows[1:]
    assert np.all(np.diff(rows, axis=0) < 0)
    assert np.all(d[1] < d[0]) and np.all(d[-1] < 0.01)


@pytest.mark.parametrize("kw, words", [
    ({"n_sectors": 2}, ["n_sectors", "[3, 360]"]),
    ({"nu": 0.5}, ["nu", "0.5)"]),
    ({"E": -1.0}, ["E", "(0, inf)"]),
    ({"rim_radius": 0.05}, ["rim_radius", "(0.1, inf)"]),
    ({"order": 3}, ["order", "[1, 2]"]),
    ({"taper": 0.1}, ["taper", "[0.2, 1]"]),
    ({"n_contact": 2}, ["n_contact", "[4, 5000]"]),
    ({"target_dofs": 10}, ["target_dofs", "[1000, 2e+07]"]),
    ({"mesh_size": 0.01}, ["target_dofs or mesh_size, not both"]),
    ({"target_dofs": None}, ["target_dofs or mesh_size"]),
    ({"target_dofs": None, "mesh_size": 1.0}, ["mesh_size", "[0.0002, 0.1]"]),
    ({"chord": 0.05, "stagger_deg": 0.0}, ["chord", "disk_thickness"]),
    ({"n_sectors": 90}, ["tangentially", "n_sectors = 90"]),
    ({"blade_thickness": 0.03}, ["blade_thickness", "(0, 0.02]"]),
    ({"clamp_bore": 1}, ["clamp_bore", "True or False"]),
])
def test_bad_parameters_name_the_parameter(kw, words):
    with pytest.raises(ValueError) as e:
        blade_sector(**kw)
    for w in words:
        assert w in str(e.value)


def test_bonded_and_tie_errors(fe):
    with pytest.raises(ValueError, match="must pair"):
        bonded(fe, blade="contact_blade", disk="left")
    with pytest.raises(ValueError, match=r"k = 0 is out of range"):
        tie_stiffness(fe, 0.0)
    with pytest.raises(ValueError, match="'nope'"):
        bonded(fe, blade="nope")


def test_missing_extra_names_it(monkeypatch):
    monkeypatch.setitem(sys.modules, "gmsh", None)
    with pytest.raises(ImportError, match=r'casadi-hbm\[fe\]'):
        blade_sector(target_dofs=COARSE)


@pytest.mark.slow
def test_nd_family_is_the_full_disks(fe):
    """The bonded sector's first family over every nodal diameter (k and Nb - k each) is the
    lowest Nb frequencies of the whole disk assembled from Nb rotated sectors."""
    nb = fe.meta["n_sectors"]
    cs = CyclicSector(bonded(fe))
    fam = np.sort([cs.frequencies(k, n=1)[0] for k in range(nb)])
    K, M, _, _ = cs.disk()
    lam = spla.eigsh(K.tocsc(), k=nb + 2, M=M.tocsc(), sigma=0.0, which="LM",
                     return_eigenvectors=False)
    full = np.sort(np.sqrt(lam)) / (2 * math.pi)
    np.testing.assert_allclose(full[:nb], fam, rtol=1e-8)
    assert full[nb] > 1.5 * fam[-1]
