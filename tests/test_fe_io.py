"""fe.io: FE matrices from and to Matrix Market, MATLAB, Nastran OP4/DMIG and Ansys .full files.

Every file here is written by the library that owns the format (scipy.io, hdf5storage,
pyNastran's OP4 writer and BDF object) or shipped with it (ansys-mapdl-reader's example .full),
and read back through casadi_hbm.fe.io; the optional libraries are skipped when absent."""
import json
import subprocess
import sys

import numpy as np
import pytest
import scipy.io as sio
import scipy.sparse as sp
from scipy.optimize import brentq

import casadi_hbm as ch
from casadi_hbm.fe.io import (UNIT_SYSTEMS, load_fe_model, save_fe_model)
from casadi_hbm.fe.model import FEModel


# --------------------------------------------------------------------------- models

def beam(n=10, L=0.5, E=2.1e11, rho=7800.0, b=0.02, h=0.01, units="SI"):
    """A clamped-free Euler-Bernoulli beam along x bending in y: DOFs (node, 2) and (node, 6)
    of nodes 2..n+1 (node 1 clamped, removed), consistent mass, C = 1e-5 K + 2 M.  ``units``
    builds the same beam in another consistent unit system (the inputs are given in SI and
    converted, so K and M come out in that system's units)."""
    lu, mu, tu = UNIT_SYSTEMS[units]
    L, b, h = L / lu, b / lu, h / lu
    E = E / (mu / (lu * tu ** 2))                       # Pa -> mass/(length time^2)
    rho = rho / (mu / lu ** 3)
    A, I, le = b * h, b * h ** 3 / 12, L / n
    k = E * I / le ** 3 * np.array([[12, 6 * le, -12, 6 * le],
                                    [6 * le, 4 * le ** 2, -6 * le, 2 * le ** 2],
                                    [-12, -6 * le, 12, -6 * le],
                                    [6 * le, 2 * le ** 2, -6 * le, 4 * le ** 2]])
    m = rho * A * le / 420 * np.array([[156, 22 * le, 54, -13 * le],
                                       [22 * le, 4 * le ** 2, 13 * le, -3 * le ** 2],
                                       [54, 13 * le, 156, -22 * le],
                                       [-13 * le, -3 * le ** 2, -22 * le, 4 * le ** 2]])
    N = 2 * (n + 1)
    K, M = np.zeros((N, N)), np.zeros((N, N))
    for e in range(n):
        s = slice(2 * e, 2 * e + 4)
        K[s, s] += k
        M[s, s] += m
    K, M = K[2:, 2:], M[2:, 2:]
    nodes = np.arange(1, n + 2)
    dofs = np.array([(nd, d) for nd in nodes[1:] for d in (2, 6)])
    coords = np.column_stack([np.linspace(0, L, n + 1), np.zeros(n + 1), np.zeros(n + 1)])
    return FEModel(K=K, M=M, C=1e-5 / tu * K + 2.0 * tu * M, dofs=dofs,     # 1e-5 s, 2 1/s
                   node_sets={"force": [n // 2 + 1], "response": [n + 1], "fixed": [],
                              "contact_blade": [n, n + 1]},
                   nodes=nodes, coords=coords, name="beam",
                   meta={"axis": [1.0, 0.0, 0.0], "n_sectors": 1,
                         "contact_normal": [0.0, 0.0, 1.0], "source": {"generator": "beam"}})


def chain():
    """Three masses in a chain, grounded at the first: M, C, K (SI)."""
    K = np.array([[2e4, -1e4, 0], [-1e4, 2e4, -1e4], [0, -1e4, 1e4]])
    return np.diag([1.0, 1.5, 0.7]), 0.02 * K + 0.1 * np.eye(3), K


def frf(M, C, K, omegas=(40.0, 95.0, 160.0)):
    """The linear HBM solution of the chain forced at its first DOF, at a few frequencies."""
    n = K.shape[0]
    f = np.zeros(n)
    f[0] = 1.0
    s = ch.MechanicalSystem(M=M, C=C, K=K, forcing=[ch.Forcing(1, f)])
    r = ch.HBMResidual(s, nh=2, nt=8)
    return np.array([r.linear_solution(w, s.p()) for w in omegas])


def same(a, b):
    """Bitwise-equal sparse matrices."""
    return a.shape == b.shape and (sp.csr_matrix(a) != sp.csr_matrix(b)).nnz == 0


def assert_same_model(g, fe, rtol=0.0):
    for k in "KMC":
        A, B = getattr(g, k), getattr(fe, k)
        if rtol == 0:
            assert same(A, B), k
        else:
            np.testing.assert_allclose(A.toarray(), B.toarray(), rtol=rtol,
                                       atol=rtol * abs(B).max())
    np.testing.assert_array_equal(g.dofs, fe.dofs)
    assert set(g.node_sets) == set(fe.node_sets)
    for k, v in fe.node_sets.items():
        np.testing.assert_array_equal(g.node_sets[k], v)
    np.testing.assert_array_equal(g.nodes, fe.nodes)
    np.testing.assert_allclose(g.coords, fe.coords, rtol=rtol, atol=1e-15)
    for k in ("axis", "n_sectors", "contact_normal"):
        assert g.meta[k] == fe.meta[k]
    assert g.meta["units"] == "SI"


def test_the_beam_is_a_cantilever():
    """The fixture's physics: its first frequency against the Euler-Bernoulli cantilever's."""
    fe = beam(n=20)
    lam = np.sqrt(np.sort(np.linalg.eigvals(np.linalg.solve(fe.M.toarray(), fe.K.toarray()))
                          .real)[0])
    b1 = brentq(lambda x: np.cos(x) * np.cosh(x) + 1, 1.0, 3.0)
    E, rho, b, h, L = 2.1e11, 7800.0, 0.02, 0.01, 0.5
    exact = b1 ** 2 * np.sqrt(E * b * h ** 3 / 12 / (rho * b * h * L ** 4))
    assert abs(lam / exact - 1) < 1e-5


# --------------------------------------------------------------------------- round trips

@pytest.mark.parametrize("fmt,name", [("mtx", "beam"), ("mat", "beam.mat"), ("op4", "beam.op4")])
def test_round_trip_is_identical(tmp_path, fmt, name):
    if fmt == "op4":
        pytest.importorskip("pyNastran")
    fe = beam()
    written = save_fe_model(fe, tmp_path / name)
    assert all(p.is_file() for p in written)
    g = load_fe_model(tmp_path / name)
    assert_same_model(g, fe)
    assert g.meta["source"]["format"] == fmt
    assert g.meta["origin"] == {"generator": "beam"}
    assert g.name == "beam"
    # and again from the reloaded model: still identical, the first origin kept
    save_fe_model(g, tmp_path / f"again_{name}")
    h = load_fe_model(tmp_path / f"again_{name}")
    assert_same_model(h, fe)
    assert h.meta["origin"] == {"generator": "beam"}


def test_mtx_names_and_folder(tmp_path):
    fe = beam()
    save_fe_model(fe, tmp_path / "b.mtx")                  # -> b_K.mtx, b_M.mtx, b_C.mtx
    assert sorted(p.name for p in tmp_path.iterdir()) == \
        ["b.sets.json", "b_C.mtx", "b_K.mtx", "b_M.mtx"]
    for p in ("b", "b_K.mtx", "b_M.mtx", "b_C.mtx"):
        assert_same_model(load_fe_model(tmp_path / p), fe)
    side = json.loads((tmp_path / "b.sets.json").read_text())    # node-major: written short
    assert side["dofs"] == {"directions": [2, 6], "nodes": list(range(2, 12))}
    folder = tmp_path / "model"
    folder.mkdir()
    save_fe_model(fe, folder)
    assert sorted(p.name for p in folder.iterdir()) == ["C.mtx", "K.mtx", "M.mtx", "sets.json"]
    assert_same_model(load_fe_model(folder), fe)
    # K and M exactly as scipy reads them: the files are plain Matrix Market
    assert same(sio.mmread(str(folder / "K.mtx")), fe.K)


def test_any_dof_order_round_trips(tmp_path):
    """A DOF table that is not node-major (here shuffled) is written as pairs and comes back."""
    fe = beam()
    p = np.random.default_rng(0).permutation(fe.ndof)
    sh = FEModel(K=fe.K[p][:, p], M=fe.M[p][:, p], C=fe.C[p][:, p], dofs=fe.dofs[p],
                 node_sets=fe.node_sets, nodes=fe.nodes, coords=fe.coords, meta=fe.meta)
    save_fe_model(sh, tmp_path / "sh")
    assert isinstance(json.loads((tmp_path / "sh.sets.json").read_text())["dofs"], list)
    assert_same_model(load_fe_model(tmp_path / "sh"), sh)


def test_mat_from_scipy_with_peer_names(tmp_path):
    """A .mat as NLvib saves a model struct (M, K, D) and as pyHarm/tmdsimpy keep K, M, C at the
    top level, written by scipy.io.savemat; the DOF table and sets from the sidecar (TOML)."""
    M, C, K = chain()
    sio.savemat(tmp_path / "nlvib.mat", {"model": {"M": M, "K": K, "D": C, "n": 3}})
    (tmp_path / "nlvib.sets.toml").write_text(
        'dofs = {directions = [1]}\nnode_sets = {response = [3]}\nunits = "SI"\n')
    g = load_fe_model(tmp_path / "nlvib.mat")
    np.testing.assert_array_equal(g.K.toarray(), K)
    np.testing.assert_array_equal(g.C.toarray(), C)
    np.testing.assert_array_equal(g.dofs, [[1, 1], [2, 1], [3, 1]])
    np.testing.assert_array_equal(g.node_set("response"), [3])
    sio.savemat(tmp_path / "pyharm.mat", {"M": sp.csc_matrix(M), "K": sp.csc_matrix(K),
                                          "C": sp.csc_matrix(C), "G": np.zeros((3, 3)),
                                          "dofs": np.array([[10, 1], [11, 1], [12, 1]])})
    g = load_fe_model(tmp_path / "pyharm.mat")
    assert same(g.M, M) and same(g.C, C)
    np.testing.assert_array_equal(g.dofs[:, 0], [10, 11, 12])
    assert g.meta["source"]["other_variables"] == ["G"]


def _write_dmig(path, fe, names=("KAAX", "MAAX", "BAAX"), spoints=False, origin=None,
                deck=False):
    """The model's matrices as symmetric DMIG cards (upper triangle) with its GRIDs, written by
    pyNastran's BDF object: a punch file, or with ``deck`` a whole SOL 103 input deck (executive
    and case control, K2GG/M2GG/B2GG selecting the matrices, BEGIN BULK); ``origin``: the GRIDs
    given in a rectangular system (CORD2R 1) whose origin is there, rotated 90 degrees about z."""
    from pyNastran.bdf.bdf import BDF, CaseControlDeck
    model = BDF(debug=None)
    if deck:
        model.sol = 103
        model.executive_control_lines = ["SOL 103", "CEND"]
        model.case_control_deck = CaseControlDeck(
            [f"{g} = {n}" for g, n in zip(("K2GG", "M2GG", "B2GG"), names)] + ["BEGIN BULK"])
    if spoints:
        model.add_spoint(sorted(set(fe.dofs[:, 0].tolist())))
    elif fe.nodes is not None:
        cp, xyz = 0, fe.coords
        if origin is not None:
            o = np.asarray(origin, dtype=float)
            model.add_cord2r(1, o, o + [0, 0, 1], o + [0, 1, 0])     # local x = basic y
            cp, xyz = 1, (fe.coords - o)[:, [1, 0, 2]] * [1, -1, 1]
        for nid, x in zip(fe.nodes.tolist(), xyz.tolist()):
            model.add_grid(nid, x, cp=cp)
    comp = (lambda d: 0) if spoints else (lambda d: int(d))
    for name, A in zip(names, (fe.K, fe.M, fe.C)):
        if A is None:
            continue
        U = sp.triu(A).tocoo()
        o = np.lexsort((U.row, U.col))
        gj = [(int(fe.dofs[c, 0]), comp(fe.dofs[c, 1])) for c in U.col[o]]
        gi = [(int(fe.dofs[r, 0]), comp(fe.dofs[r, 1])) for r in U.row[o]]
        model.add_dmig(name, 6, 2, 0, 0, None, gj, gi, U.data[o].tolist())
    model.write_bdf(str(path), enddata=True)


DMIG_RTOL = 1e-10
"""pyNastran writes DMIG values in 16-character double fields: 11 significant digits."""


def test_dmig_round_trip(tmp_path):
    pytest.importorskip("pyNastran")
    fe = beam()
    _write_dmig(tmp_path / "beam.pch", fe)
    (tmp_path / "beam.sets.json").write_text(json.dumps(
        {"node_sets": {k: v.tolist() for k, v in fe.node_sets.items()},
         "axis": [2.0, 0, 0], "n_sectors": 1, "contact_normal": [0, 0, 3.0]}))
    g = load_fe_model(tmp_path / "beam.pch")
    assert_same_model(g, fe, rtol=DMIG_RTOL)             # DOF table from the DMIG columns
    assert g.meta["source"]["dmig_matrices"] == ["BAAX", "KAAX", "MAAX"]
    # the symmetric storage gives exactly symmetric matrices
    for k in "KMC":
        assert (getattr(g, k) - getattr(g, k).T).nnz == 0
    # GRIDs in a local system: their positions come back in the basic system
    _write_dmig(tmp_path / "local.bdf", fe, origin=[1.0, 2.0, 3.0], deck=True)
    assert "BEGIN BULK" in (tmp_path / "local.bdf").read_text()
    h = load_fe_model(tmp_path / "local.bdf", sidecar=tmp_path / "beam.sets.json")
    np.testing.assert_allclose(h.coords, fe.coords, rtol=0, atol=1e-12)
    assert_same_model(h, fe, rtol=DMIG_RTOL)


def test_ansys_full_example_against_the_reader():
    reader = pytest.importorskip("ansys.mapdl.reader")
    from ansys.mapdl.reader import examples
    g = load_fe_model(examples.fullfile)
    full = reader.read_binary(examples.fullfile)
    dof_ref, k, m = full.load_km(as_sparse=True, sort=True)
    k = (k + sp.triu(k, 1).T).tocsr()                   # the file holds the upper triangle
    m = (m + sp.triu(m, 1).T).tocsr()
    free = k.diagonal() != 0                            # constrained rows/columns are empty
    assert g.ndof == free.sum() == full.neqn - len(full.const)
    assert same(g.K, k[free][:, free]) and same(g.M, m[free][:, free])
    np.testing.assert_array_equal(g.dofs, np.column_stack([dof_ref[free, 0],
                                                           dof_ref[free, 1] + 1]))
    assert sorted(map(tuple, g.meta["source"]["constrained_dofs"])) == \
        sorted((int(a), int(b) + 1) for a, b in full.const)
    # it builds a MechanicalSystem whose FRF is the direct complex solve of the reader's matrices
    f = np.zeros(g.ndof)
    f[g.dof_index([g.dofs[-1, 0]], [3])[0, 0]] = 1.0
    s = ch.MechanicalSystem(M=g.M, C=1e-6 * g.K, K=g.K, forcing=[ch.Forcing(1, f)])
    w = 2 * np.pi * 900.0
    X = ch.HBMResidual(s, nh=1, nt=4).linear_solution(w, s.p()).reshape(g.ndof, 3)
    kk, mm = k[free][:, free], m[free][:, free]
    Z = sp.linalg.spsolve(sp.csc_matrix(kk - w ** 2 * mm + 1j * w * 1e-6 * kk), f)
    np.testing.assert_allclose(X[:, 1] - 1j * X[:, 2], Z, rtol=1e-9, atol=1e-12 * abs(Z).max())


def test_chain_frf_through_every_format(tmp_path):
    """A spring-mass chain written by each library gives the original's linear FRF."""
    M, C, K = chain()
    ref = frf(M, C, K)
    got = {}
    # Matrix Market by scipy, the DOF table by the sidecar's node-major shortcut
    for k, A in (("K", K), ("M", M), ("C", C)):
        sio.mmwrite(str(tmp_path / f"chain_{k}.mtx"), sp.coo_matrix(A))
    (tmp_path / "chain.sets.json").write_text(json.dumps({"dofs": {"directions": [1]}}))
    got["mtx"] = load_fe_model(tmp_path / "chain")
    sio.savemat(tmp_path / "chain.mat", {"K": K, "M": M, "C": C,
                                         "dofs": np.array([[1, 1], [2, 1], [3, 1]])})
    got["mat"] = load_fe_model(tmp_path / "chain.mat", sidecar=False)
    try:
        from pyNastran.op4.op4 import write_op4
    except ImportError:
        pass
    else:
        write_op4(str(tmp_path / "chain.op4"), {"KAA": (6, K), "MAA": (6, M), "BAA": (6, C)},
                  is_binary=False)
        got["op4"] = load_fe_model(tmp_path / "chain.op4", sidecar=tmp_path / "chain.sets.json")
        _write_dmig(tmp_path / "chain.bdf", FEModel(K=K, M=M, C=C, dofs=[[1, 1], [2, 1], [3, 1]]),
                    spoints=True)
        got["dmig"] = load_fe_model(tmp_path / "chain.bdf", sidecar=False)
        assert got["dmig"].meta["source"]["scalar_points"] == [1, 2, 3]
    for fmt, g in got.items():
        np.testing.assert_array_equal(g.dofs, [[1, 1], [2, 1], [3, 1]])
        tol = DMIG_RTOL if fmt == "dmig" else 1e-14
        np.testing.assert_allclose(frf(g.M, g.C, g.K), ref, rtol=tol, atol=tol * abs(ref).max(),
                                   err_msg=fmt)


# --------------------------------------------------------------------------- units

@pytest.mark.parametrize("units", ["mm-t-s", "in-lbf-s", "mm-kg-ms"])
def test_units_convert_to_si(tmp_path, units):
    """The beam assembled in another unit system (its inputs converted there) and read with that
    system named gives the SI beam: translations and rotations each scaled right."""
    si, other = beam(), beam(units=units)
    other.meta.pop("source")
    save_fe_model(other, tmp_path / "b.mat")
    side = json.loads((tmp_path / "b.sets.json").read_text())
    side["units"] = units
    side["nodes"], side["coords"] = other.nodes.tolist(), other.coords.tolist()
    (tmp_path / "b.sets.json").write_text(json.dumps(side))
    sio.savemat(tmp_path / "b.mat", {"K": other.K, "M": other.M, "C": other.C,
                                     "dofs": other.dofs})
    g = load_fe_model(tmp_path / "b.mat")
    assert g.meta["units_from"] == units and g.meta["units"] == "SI"
    for k in "KMC":
        np.testing.assert_allclose(getattr(g, k).toarray(), getattr(si, k).toarray(),
                                   rtol=1e-12, atol=1e-12 * abs(getattr(si, k)).max())
    np.testing.assert_allclose(g.coords, si.coords, rtol=1e-12, atol=1e-15)
    # the keyword overrides the sidecar: SI read as SI gives the numbers unchanged
    h = load_fe_model(tmp_path / "b.mat", units="SI")
    assert same(h.K, other.K)


# --------------------------------------------------------------------------- errors

def test_unknown_format_and_extension(tmp_path):
    p = tmp_path / "m.mat"
    sio.savemat(p, {"K": np.eye(2), "M": np.eye(2)})
    with pytest.raises(ValueError, match=r"format='abaqus' is not known; allowed \['mtx', "
                                         r"'mat', 'op4', 'dmig', 'full'\]"):
        load_fe_model(p, format="abaqus")
    q = tmp_path / "m.inp"
    q.write_text("*NODE\n")
    with pytest.raises(ValueError, match=r"m.inp: cannot tell the format.*format= one of"):
        load_fe_model(q)
    with pytest.raises(ValueError, match=r"format='full' cannot be written; allowed \['mtx', "
                                         r"'mat', 'op4'\]"):
        save_fe_model(beam(), tmp_path / "x.full", format="full")
    with pytest.raises(ValueError, match=r"the full format cannot be written here"):
        save_fe_model(beam(), tmp_path / "x.full")


def test_missing_matrix_or_variable(tmp_path):
    p = tmp_path / "k.mat"
    sio.savemat(p, {"K": np.eye(2), "Mass": np.eye(2), "dofs": np.array([[1, 1], [2, 1]])})
    with pytest.raises(ValueError, match=r"k.mat: no mass matrix M: looked for \['M'\], the "
                                         r"file has \['K', 'Mass', 'dofs'\]; pass names="):
        load_fe_model(p)
    assert load_fe_model(p, names={"M": "Mass"}).ndof == 2
    with pytest.raises(ValueError, match=r"names\['K'\]='Kred' is not in the file"):
        load_fe_model(p, names={"K": "Kred", "M": "Mass"})
    with pytest.raises(ValueError, match=r"names must be a dict with keys among"):
        load_fe_model(p, names={"G": "Mass"})
    sio.mmwrite(str(tmp_path / "a_K.mtx"), sp.eye(2))
    with pytest.raises(ValueError, match=r"the M matrix file .*a_M.mtx does not exist"):
        load_fe_model(tmp_path / "a_K.mtx")
    sio.mmwrite(str(tmp_path / "a_M.mtx"), sp.eye(2))
    with pytest.raises(ValueError, match=r"names= does not apply to Matrix Market"):
        load_fe_model(tmp_path / "a", names={"K": "K"})
    with pytest.raises(ValueError, match=r"nope.mat does not exist"):
        load_fe_model(tmp_path / "nope.mat")


def test_size_mismatch_and_missing_dof_table(tmp_path):
    sio.savemat(tmp_path / "s.mat", {"K": np.eye(4), "M": np.eye(5)})
    with pytest.raises(ValueError, match=r"size mismatch: .*variable M is 5x5, .*variable K "
                                         r"\(K\) is 4x4"):
        load_fe_model(tmp_path / "s.mat")
    sio.savemat(tmp_path / "d.mat", {"K": np.eye(4), "M": np.eye(4), "dofs": [[1, 1], [2, 1]]})
    with pytest.raises(ValueError, match=r"size mismatch: the DOF table has 2 rows, K is 4x4"):
        load_fe_model(tmp_path / "d.mat")
    sio.savemat(tmp_path / "n.mat", {"K": np.eye(4), "M": np.eye(4)})
    with pytest.raises(ValueError, match=r"the mat format holds no DOF table; give it in the "
                                         r"sidecar \(.*n.sets.json or sidecar=\)"):
        load_fe_model(tmp_path / "n.mat")
    (tmp_path / "n.sets.json").write_text(json.dumps({"dofs": {"directions": [1, 2, 3]}}))
    with pytest.raises(ValueError, match=r"4 DOFs are not a whole number of nodes with 3 "
                                         r"directions"):
        load_fe_model(tmp_path / "n.mat")
    (tmp_path / "n.sets.json").write_text(json.dumps({"dofs": [[1, 1], [1, 2], [2, 1], [2, 9]]}))
    with pytest.raises(ValueError, match=r"n.mat: dofs directions must be in 1..6"):
        load_fe_model(tmp_path / "n.mat")


def test_non_symmetric_matrix(tmp_path):
    K = np.array([[2.0, -1.0], [-1.0 + 1e-3, 1.0]]) * 1e6
    sio.savemat(tmp_path / "a.mat", {"K": K, "M": np.eye(2), "dofs": [[1, 1], [2, 1]]})
    asym = abs(K[1, 0] - K[0, 1])
    with pytest.raises(ValueError, match=rf"variable K: K is not symmetric: max\|K - K\^T\| = "
                                         rf"{asym:.6g} at row \d, column \d \(node \d dir 1 / "
                                         rf"node \d dir 1\), 0.0005 of max\|K\| = 2e\+06; "
                                         r"allowed sym_tol = 1e-06"):
        load_fe_model(tmp_path / "a.mat")
    g = load_fe_model(tmp_path / "a.mat", sym_tol=1e-3)       # accepted and symmetrised
    assert g.K[0, 1] == g.K[1, 0] == (K[0, 1] + K[1, 0]) / 2
    with pytest.raises(ValueError, match=r"sym_tol must be a number >= 0"):
        load_fe_model(tmp_path / "a.mat", sym_tol=-1)


def test_mat_v73_is_refused_clearly(tmp_path):
    hdf5storage = pytest.importorskip("hdf5storage")
    p = tmp_path / "v73.mat"
    hdf5storage.savemat(str(p), {"K": np.eye(3), "M": np.eye(3)}, format="7.3")
    with pytest.raises(ValueError, match=r"v73.mat is a MATLAB v7.3 \(HDF5\) file, which "
                                         r"scipy.io cannot read; save it from MATLAB with "
                                         r"save\(..., '-v7'\)"):
        load_fe_model(p)


def test_sidecar_errors(tmp_path):
    fe = beam()
    save_fe_model(fe, tmp_path / "b.mat")
    side = tmp_path / "b.sets.json"
    good = side.read_text()
    side.write_text(json.dumps({"unit": "SI"}))
    with pytest.raises(ValueError, match=r"has unknown keys \['unit'\]; allowed \['units', "):
        load_fe_model(tmp_path / "b.mat")
    side.write_text(json.dumps({"units": "furlong"}))
    with pytest.raises(ValueError, match=r"units 'furlong' is not supported; allowed \['SI', "):
        load_fe_model(tmp_path / "b.mat")
    with pytest.raises(ValueError, match=r"units= 'cgs' is not supported"):
        load_fe_model(tmp_path / "b.mat", units="cgs", sidecar=False)
    side.write_text(json.dumps({"dofs": fe.dofs[::-1].tolist()}))
    with pytest.raises(ValueError, match=r"the DOF table of .*b.mat and that of sidecar .* "
                                         r"differ; give it in one"):
        load_fe_model(tmp_path / "b.mat")
    side.write_text(json.dumps({"node_sets": {"force": [2]}}))
    with pytest.raises(ValueError, match=r"node set 'force' differs between"):
        load_fe_model(tmp_path / "b.mat")
    side.write_text(json.dumps({"node_sets": {"extra": [99]}}))
    with pytest.raises(ValueError, match=r"b.mat: node_sets\['extra'\] has nodes with no DOF "
                                         r"in the model: \[99\]"):
        load_fe_model(tmp_path / "b.mat")
    side.write_text(json.dumps({"axis": [0, 0, 0]}))
    with pytest.raises(ValueError, match=r"axis must be a nonzero 3-vector"):
        load_fe_model(tmp_path / "b.mat")
    side.write_text(json.dumps({"contact_normals": [[0, 0, 1]] * 3}))
    with pytest.raises(ValueError, match=r"contact_normals has 3 rows, the contact set has 2 "
                                         r"nodes: one normal per contact node"):
        load_fe_model(tmp_path / "b.mat")
    side.write_text(json.dumps({"contact_normals": [[0, 0, 2], [0, 3, 0]]}))
    assert load_fe_model(tmp_path / "b.mat").meta["contact_normals"] == [[0, 0, 1], [0, 1, 0]]
    side.write_text(json.dumps({"n_sectors": 0}))
    with pytest.raises(ValueError, match=r"n_sectors must be an integer >= 1, got 0"):
        load_fe_model(tmp_path / "b.mat")
    side.write_text("{not json")
    with pytest.raises(ValueError, match=r"b.sets.json is not valid JSON"):
        load_fe_model(tmp_path / "b.mat")
    side.write_text(good)
    (tmp_path / "b.sets.toml").write_text("")
    with pytest.raises(ValueError, match=r"two sidecars beside the model"):
        load_fe_model(tmp_path / "b.mat")
    with pytest.raises(ValueError, match=r"sidecar='.*none.json' does not exist"):
        load_fe_model(tmp_path / "b.mat", sidecar=tmp_path / "none.json")
    assert_same_model(load_fe_model(tmp_path / "b.mat", sidecar=side), fe)


def test_save_errors(tmp_path):
    fe = beam()
    bad = FEModel(K=fe.K, M=fe.M, dofs=fe.dofs, node_sets={"contact blade": [2]})
    with pytest.raises(ValueError, match=r"node set name 'contact blade' is not a MATLAB name"):
        save_fe_model(bad, tmp_path / "b.mat")
    with pytest.raises(ValueError, match=r"fe must be a casadi_hbm.fe.FEModel"):
        save_fe_model({"K": fe.K}, tmp_path / "b.mat")
    pytest.importorskip("pyNastran")
    n = 65536
    big = FEModel(K=sp.identity(n), M=sp.identity(n),
                  dofs=np.column_stack([np.arange(1, n + 1), np.ones(n, int)]))
    with pytest.raises(ValueError, match=r"65536 DOFs: pyNastran's OP4 writer holds fewer than "
                                         r"65536 rows; save this model as mtx or mat"):
        save_fe_model(big, tmp_path / "big.op4")


def test_missing_extra_names_the_install(tmp_path, monkeypatch):
    fe = beam()
    for mod in ("pyNastran", "pyNastran.op4.op4", "pyNastran.bdf.bdf"):
        monkeypatch.setitem(sys.modules, mod, None)          # as if not installed
    for name in ("x.op4", "x.bdf"):
        (tmp_path / name).write_text("")
        with pytest.raises(ImportError, match=r'pip install "casadi-hbm\[nastran\]"'):
            load_fe_model(tmp_path / name)
    with pytest.raises(ImportError, match=r'pip install "casadi-hbm\[nastran\]"'):
        save_fe_model(fe, tmp_path / "y.op4")
    for mod in ("ansys", "ansys.mapdl", "ansys.mapdl.reader"):
        monkeypatch.setitem(sys.modules, mod, None)
    (tmp_path / "x.full").write_bytes(b"")
    with pytest.raises(ImportError, match=r'pip install "casadi-hbm\[ansys\]"'):
        load_fe_model(tmp_path / "x.full")


def test_package_imports_without_the_extras():
    code = ("import sys\n"
            "for m in ('pyNastran', 'ansys'):\n    sys.modules[m] = None\n"
            "import casadi_hbm, casadi_hbm.fe, casadi_hbm.fe.io\n"
            "assert 'pyvista' not in sys.modules\n")
    subprocess.run([sys.executable, "-c", code], check=True)


def test_a_truncated_mat_file_is_a_value_error(tmp_path):
    """A .mat file cut short raises the ValueError load_fe_model promises, naming the file (not
    scipy's own MatReadError)."""
    import numpy as np
    from casadi_hbm.fe import FEModel, load_fe_model, save_fe_model
    fe = FEModel(K=np.eye(3), M=np.eye(3), dofs=np.array([[1, 1], [1, 2], [1, 3]]))
    p = tmp_path / "cut.mat"
    save_fe_model(fe, p)
    p.write_bytes(p.read_bytes()[:len(p.read_bytes()) // 2])
    with pytest.raises(ValueError, match="cut.mat cannot be read as a MATLAB"):
        load_fe_model(p)
