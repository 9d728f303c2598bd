"""Reading and writing FE matrices: Matrix Market, MATLAB, Nastran OP4 and DMIG, Ansys .full.

:func:`load_fe_model` reads the stiffness K, the mass M and (where the file has one) the viscous
damping C of an FE model with its DOF table, and returns a :class:`~casadi_hbm.fe.FEModel` in SI
units; :func:`save_fe_model` writes one (Matrix Market, MATLAB or OP4) so that it reads back
identical.  What a format does not hold (node sets, the DOF table of a Matrix Market or OP4
file, coordinates, the cyclic axis, the contact normal, the units) comes from a small *sidecar*.

Formats (``format=`` or guessed from the path):

| format | path | DOF table, node sets, coordinates |
|---|---|---|
| ``mtx`` | ``<stem>_K.mtx``, ``<stem>_M.mtx``, optional ``<stem>_C.mtx`` (any of them, or ``<stem>``, names the model); or a folder with ``K.mtx``, ``M.mtx``, optional ``C.mtx`` | the sidecar |
| ``mat`` | ``<stem>.mat``, MATLAB v4/v5/v7 (v7.3 is HDF5: refused, save with ``-v7``) | variables ``dofs``, ``nodes``, ``coords``, struct ``node_sets``; or the sidecar |
| ``op4`` | ``<stem>.op4``, Nastran OUTPUT4, text or binary (extra ``nastran``) | the sidecar |
| ``dmig`` | ``<stem>.bdf``/``.pch``/``.dat``/``.nas``/``.blk``: DMIG cards (IFO 1 or 6, real) in a bulk-data deck or a punch file (extra ``nastran``) | the DMIG's (GRID, C) rows and columns, sorted by grid and component (a scalar point, C = 0, becomes direction 1: listed in ``meta["source"]["scalar_points"]``); positions of the GRID cards in the basic system |
| ``full`` | ``<stem>.full``, Ansys MAPDL full file: K and M only (its damping is not read by ansys-mapdl-reader; extra ``ansys``) | its DOF reference (``dof_ref``, labels UX..ROTZ as 1..6); the constrained DOFs removed (listed in ``meta["source"]["constrained_dofs"]``) |

Matrix names looked for: MATLAB ``K``, ``M``, damping ``C`` or ``D`` (NLvib's name) at the top
level or in a single struct variable (e.g. NLvib's ``model``/``rom`` saved whole); OP4 and DMIG
the Nastran names ``KAA``/``KAAX``/``KGG``/``KHH``/``K``, ``MAA``/``MAAX``/``MGG``/``MHH``/``M``,
``BAA``/``BAAX``/``BGG``/``BHH``/``B``/``C`` (see :data:`MATRIX_NAMES`); ``names={"K": ...}``
picks others.  pyHarm's and tmdsimpy's ``.mat`` files use ``M``, ``K`` (and ``C``) too.  Other
matrices in a file (a gyroscopic ``G``, Nastran's structural damping ``K4AAX``, loads) are not
read; their names are listed in ``meta["source"]``.

Sidecar (JSON or TOML): ``sidecar=`` a path, or by default ``<stem>.sets.json`` (or
``<stem>.sets.toml``) beside the model file (``sets.json``/``sets.toml`` inside a Matrix Market
folder); ``sidecar=False`` reads none.  Keys, all optional::

    {"units": "mm-t-s",                      # the file's unit system (UNIT_SYSTEMS); default SI
     "dofs": [[node, direction], ...],       # or {"directions": [1, 2, 3], "nodes": [...]}:
                                             #   node-major, nodes 1..n/len(directions) if omitted
     "nodes": [...], "coords": [[x, y, z], ...],      # in the sidecar's units
     "node_sets": {"contact_blade": [...], "left": [...], ...},
     "axis": [0, 0, 1], "n_sectors": 24,
     "contact_normal": [0, 0, 1],            # or "contact_normals": [[nx, ny, nz], ...]
     "name": "...", "meta": {...}}           # free-form, kept in FEModel.meta

The sidecar adds to what the file holds; giving the same item (the DOF table, a node set,
coordinates) in both with different values is an error.

Units: FE codes are often run in mm-t-s (mm, tonne, s, N: Ansys "MPA", common with Nastran).
``units`` (sidecar, or the keyword) names the file's consistent unit system, one of
:data:`UNIT_SYSTEMS`; the matrices and coordinates are converted to SI (m, kg, s, N), with the
rotational DOFs (directions 4-6) scaled by their own length powers (K in N*m/rad, M in kg*m^2).
An Ansys file that records its unit system (SI, MKS, MPA, CSG, BIN, BFT, uMKS) is converted by
that; "User Defined" (and every other format) is taken as SI unless ``units`` says otherwise.
A non-consistent system (e.g. a Nastran deck with WTMASS) must be made consistent first.

For example, an Ansys sector in mm-t-s with its node sets in ``sector.sets.toml``::

    fe = load_fe_model("sector.full")            # reads sector.sets.toml beside it
    save_fe_model(fe, "sector.mat")              # K, M, dofs, node_sets for MATLAB; SI
"""
from __future__ import annotations

import json
import math
import re
from pathlib import Path

import numpy as np
import scipy.sparse as sp

from .._io import atomic_path, write_json
from .model import FEModel

FORMATS = ("mtx", "mat", "op4", "dmig", "full")
"""The formats :func:`load_fe_model` reads."""
WRITABLE = ("mtx", "mat", "op4")
"""The formats :func:`save_fe_model` writes."""
EXTENSIONS = {".mtx": "mtx", ".mat": "mat", ".op4": "op4", ".bdf": "dmig", ".pch": "dmig",
              ".dat": "dmig", ".nas": "dmig", ".blk": "dmig", ".full": "full"}
"""File extensions and the format they mean."""

MATRIX_NAMES = {
    "mat": {"K": ("K",), "M": ("M",), "C": ("C", "D")},
    "nastran": {"K": ("KAA", "KAAX", "KGG", "KHH", "KLL", "KFF", "K"),
                "M": ("MAA", "MAAX", "MGG", "MHH", "MLL", "MFF", "M"),
                "C": ("BAA", "BAAX", "BGG", "BHH", "BLL", "BFF", "B", "C")},
}
"""The variable/matrix names looked for, in order, per matrix (``names=`` overrides)."""

_LBF = 0.45359237 * 9.80665             # N: the pound-force, by definition
UNIT_SYSTEMS = {
    "SI": (1.0, 1.0, 1.0),
    "m-kg-s": (1.0, 1.0, 1.0),
    "mm-t-s": (1e-3, 1e3, 1.0),
    "mm-kg-ms": (1e-3, 1.0, 1e-3),
    "mm-g-ms": (1e-3, 1e-3, 1e-3),
    "cm-g-s": (1e-2, 1e-3, 1.0),
    "um-kg-s": (1e-6, 1.0, 1.0),
    "in-lbf-s": (0.0254, _LBF / 0.0254, 1.0),
    "ft-lbf-s": (0.3048, _LBF / 0.3048, 1.0),
}
"""Consistent unit systems: name -> (length in m, mass in kg, time in s) of one unit.  Force is
mass*length/time^2: N in SI and mm-t-s, kN in mm-kg-ms, N in mm-g-ms, dyn in cm-g-s, uN in
um-kg-s, lbf in in-lbf-s (mass unit lbf*s^2/in) and ft-lbf-s (the slug)."""
ANSYS_UNITS = {"SI": "SI", "MKS": "SI", "MPA": "mm-t-s", "CSG": "cm-g-s", "uMKS": "um-kg-s",
               "U.S. Customary units (inches)": "in-lbf-s",
               "U.S. Customary units (feet)": "ft-lbf-s"}
"""The unit systems an Ansys file header names (``/UNITS``) and their names here."""

SYM_TOL = 1e-6
"""Default largest relative asymmetry max|A - A^T| / max|A| accepted (then A is symmetrised)."""

_EXTRA = {"nastran": ("pyNastran", "Nastran OP4/DMIG"), "ansys": ("ansys-mapdl-reader",
                                                                  "Ansys .full")}


def _need(extra):
    pkg, what = _EXTRA[extra]
    return ImportError(f"reading/writing {what} files needs the optional package {pkg}: "
                       f'pip install "casadi-hbm[{extra}]"')


# --------------------------------------------------------------------------- paths, formats

def _format(path: Path, format):
    if format is not None:
        if format not in FORMATS:
            raise ValueError(f"format={format!r} is not known; allowed {list(FORMATS)}")
        return format
    if path.is_dir():
        return "mtx"
    suf = path.suffix.lower()
    if suf in EXTENSIONS:
        return EXTENSIONS[suf]
    if Path(f"{path}_K.mtx").exists():
        return "mtx"
    raise ValueError(f"{path}: cannot tell the format from the name; give format= one of "
                     f"{list(FORMATS)} (extensions {sorted(EXTENSIONS)}, or a Matrix Market "
                     "folder or <stem> with <stem>_K.mtx)")


def _mtx_files(path: Path):
    """(stem or folder, {"K": path, "M": path, "C": path or None}, default sidecar stem)."""
    if path.is_dir():
        files = {k: path / f"{k}.mtx" for k in "KMC"}
        side = (path / "sets.json", path / "sets.toml")
    else:
        s = str(path)
        if s.lower().endswith(".mtx"):
            s = s[:-4]
        m = re.fullmatch(r"(.*)_([KMC])", s)
        if m:
            s = m.group(1)
        files = {k: Path(f"{s}_{k}.mtx") for k in "KMC"}
        side = _beside(s)
    for k in "KM":
        if not files[k].exists():
            raise ValueError(f"Matrix Market model {path}: the {k} matrix file {files[k]} does "
                             "not exist (a model is <stem>_K.mtx, <stem>_M.mtx, optional "
                             "<stem>_C.mtx, or a folder with K.mtx, M.mtx, optional C.mtx)")
    if not files["C"].exists():
        files["C"] = None
    return files, side


def _beside(stem):
    return Path(f"{stem}.sets.json"), Path(f"{stem}.sets.toml")


def _sidecar_paths(path: Path, fmt):
    """The default sidecar paths (JSON, TOML) of the model at ``path``."""
    if fmt == "mtx":
        return _mtx_files(path)[1]
    return _beside(path.with_suffix(""))


def _find_sidecar(defaults, sidecar):
    """The sidecar path (or None)."""
    if sidecar is False:
        return None
    if sidecar is not None and sidecar is not True:
        p = Path(sidecar)
        if not p.is_file():
            raise ValueError(f"sidecar={str(sidecar)!r} does not exist")
        return p
    found = [p for p in defaults if p.is_file()]
    if len(found) > 1:
        raise ValueError(f"two sidecars beside the model: {found[0]} and {found[1]}; keep one "
                         "or pass sidecar=")
    return found[0] if found else None


SIDECAR_KEYS = ("units", "dofs", "nodes", "coords", "node_sets", "axis", "n_sectors",
                "contact_normal", "contact_normals", "name", "meta")
"""The keys a sidecar may hold."""


def read_sidecar(path) -> dict:
    """The sidecar at ``path`` (``.json`` or ``.toml``) as a dict, its keys checked against
    :data:`SIDECAR_KEYS`."""
    path = Path(path)
    suf = path.suffix.lower()
    try:
        if suf == ".json":
            data = json.loads(path.read_text())
        elif suf == ".toml":
            try:
                import tomllib
            except ModuleNotFoundError:             # Python < 3.11
                import tomli as tomllib
            data = tomllib.loads(path.read_text())
        else:
            raise ValueError(f"sidecar {path}: the extension must be .json or .toml")
    except (json.JSONDecodeError, ValueError) as e:
        if isinstance(e, ValueError) and "extension" in str(e):
            raise
        raise ValueError(f"sidecar {path} is not valid {suf[1:].upper()}: {e}") from None
    if not isinstance(data, dict):
        raise ValueError(f"sidecar {path} must hold one object (a table of keys)")
    bad = sorted(set(data) - set(SIDECAR_KEYS))
    if bad:
        raise ValueError(f"sidecar {path} has unknown keys {bad}; allowed {list(SIDECAR_KEYS)}")
    return data


# --------------------------------------------------------------------------- helpers

def _csr(A):
    if sp.issparse(A):
        A = sp.csr_matrix(A)
    else:
        A = sp.csr_matrix(np.asarray(A))
    if np.iscomplexobj(A.data):
        if A.nnz and np.abs(A.data.imag).max() > 0:
            raise ValueError("complex")
        A = sp.csr_matrix(A.real)
    return A.astype(float)


def _pick(available, key, fmt_names, names, where):
    """The name of matrix ``key`` among ``available`` (None if optional C is absent)."""
    if names and key in names:
        if names[key] not in available:
            raise ValueError(f"{where}: names[{key!r}]={names[key]!r} is not in the file; it "
                             f"has {sorted(available)}")
        return names[key]
    for n in fmt_names[key]:
        if n in available:
            return n
    if key == "C":
        return None
    raise ValueError(f"{where}: no {'stiffness' if key == 'K' else 'mass'} matrix {key}: "
                     f"looked for {list(fmt_names[key])}, the file has {sorted(available)}; "
                     f"pass names={{{key!r}: '...'}}")


def _dofs_table(spec, n, where):
    """A DOF table from a sidecar's ``dofs`` (pairs, or the node-major shortcut)."""
    if isinstance(spec, dict):
        bad = sorted(set(spec) - {"directions", "nodes"})
        if bad or "directions" not in spec:
            raise ValueError(f"{where}: dofs as a table must be {{'directions': [...], "
                             f"'nodes': [...] (optional)}}, got keys {sorted(spec)}")
        dirs = np.asarray(spec["directions"], dtype=np.int64).ravel()
        if dirs.size == 0 or n % dirs.size:
            raise ValueError(f"{where}: dofs: {n} DOFs are not a whole number of nodes with "
                             f"{dirs.size} directions {dirs.tolist()}")
        nodes = np.asarray(spec.get("nodes", np.arange(1, n // dirs.size + 1)),
                           dtype=np.int64).ravel()
        if nodes.size * dirs.size != n:
            raise ValueError(f"{where}: dofs: {nodes.size} nodes x {dirs.size} directions = "
                             f"{nodes.size * dirs.size} DOFs, but the matrices have {n}")
        return np.column_stack([np.repeat(nodes, dirs.size), np.tile(dirs, nodes.size)])
    d = np.asarray(spec)
    if d.ndim != 2 or d.shape[1] != 2 or (d.size and not np.all(d == np.round(d))):
        raise ValueError(f"{where}: dofs must be [[node id, direction], ...] (integers), got "
                         f"shape {d.shape}")
    return d.astype(np.int64)


def _vector3(v, key, where):
    a = np.asarray(v, dtype=float)
    if a.shape != (3,) or not np.all(np.isfinite(a)) or not np.linalg.norm(a) > 0:
        raise ValueError(f"{where}: {key} must be a nonzero 3-vector [x, y, z], got {v!r}")
    return a / np.linalg.norm(a)


def _conflict(a, b):
    a, b = np.asarray(a), np.asarray(b)
    return a.shape != b.shape or not np.array_equal(a, b)


def _symmetric(A, name, dofs, where, sym_tol):
    """A symmetrised, after refusing an asymmetry above ``sym_tol`` (relative)."""
    D = (A - A.T).tocoo()
    if D.nnz == 0:
        return A
    k = int(np.argmax(np.abs(D.data)))
    amax = abs(A).max() if A.nnz else 0.0
    rel = abs(D.data[k]) / amax if amax > 0 else math.inf
    if rel > sym_tol:
        i, j = int(D.row[k]), int(D.col[k])
        at = ""
        if dofs is not None and len(dofs) == A.shape[0]:
            at = (f" (node {dofs[i][0]} dir {dofs[i][1]} / node {dofs[j][0]} dir "
                  f"{dofs[j][1]})")
        raise ValueError(f"{where}: {name} is not symmetric: max|{name} - {name}^T| = "
                         f"{abs(D.data[k]):.6g} at row {i}, column {j}{at}, {rel:.3g} of "
                         f"max|{name}| = {amax:.6g}; allowed sym_tol = {sym_tol:g} (relative; "
                         "pass sym_tol= to accept and symmetrise)")
    return ((A + A.T) * 0.5).tocsr()


def _unit_scale(units, dofs):
    """(length, mass, time) of ``units`` and the per-DOF length power (1 for rotations)."""
    if units not in UNIT_SYSTEMS:
        raise ValueError(f"units={units!r} is not supported; allowed {list(UNIT_SYSTEMS)}")
    L, Mu, T = UNIT_SYSTEMS[units]
    rot = (np.asarray(dofs)[:, 1] >= 4).astype(float)
    return L, Mu, T, L ** rot


# --------------------------------------------------------------------------- readers

def _read_mtx(path, names):
    import scipy.io as sio
    if names:
        raise ValueError(f"{path}: names= does not apply to Matrix Market (its files are named "
                         "by the matrix: _K, _M, _C)")
    files, _ = _mtx_files(path)
    out = {"meta": {}}
    for k, f in files.items():
        if f is None:
            out[k] = None
            continue
        try:
            out[k] = sio.mmread(str(f))
        except (ValueError, OSError) as e:
            raise ValueError(f"{f} is not a readable Matrix Market file: {e}") from None
        out[f"{k}_where"] = str(f)
    return out


def _read_mat(path, names):
    import scipy.io as sio
    from scipy.io.matlab import matfile_version
    try:
        with open(path, "rb") as fh:
            major, minor = matfile_version(fh)
    except (ValueError, OSError) as e:
        raise ValueError(f"{path} is not a MATLAB .mat file: {e}") from None
    if major == 2:
        raise ValueError(f"{path} is a MATLAB v7.3 (HDF5) file, which scipy.io cannot read; "
                         "save it from MATLAB with save(..., '-v7') (or '-v6'), variables "
                         "K, M (C), dofs, nodes, coords, node_sets")
    try:
        data = sio.loadmat(str(path), simplify_cells=True)
    except Exception as e:                     # e.g. MatReadError on a truncated file
        raise ValueError(f"{path} cannot be read as a MATLAB .mat file: {e}") from None
    data = {k: v for k, v in data.items() if not k.startswith("__")}
    where = str(path)
    src = data
    k_names = [n for n in ((names or {}).get("K"),) + MATRIX_NAMES["mat"]["K"] if n]
    if not any(n in data for n in k_names):     # a whole model saved as one struct
        structs = [k for k, v in data.items() if isinstance(v, dict)
                   and any(n in v for n in k_names)]
        if len(structs) == 1:
            src = data[structs[0]]
            where = f"{path} (struct {structs[0]})"
        elif len(structs) > 1:
            raise ValueError(f"{path}: several structs hold a K: {structs}; save one model "
                             "per file")
    out = {"meta": {}}
    for key in "KMC":
        n = _pick([k for k in src if not isinstance(src[k], dict)], key, MATRIX_NAMES["mat"],
                  names, where)
        out[key] = None if n is None else src[n]
        out[f"{key}_where"] = f"{where} variable {n}"
    for key in ("dofs", "nodes", "coords"):
        if key in src:
            out[key] = np.asarray(src[key])
    if "node_sets" in src:
        ns = src["node_sets"]
        if not isinstance(ns, dict):
            raise ValueError(f"{where}: node_sets must be a struct of node-id vectors")
        out["node_sets"] = {k: np.atleast_1d(np.asarray(v)).ravel() for k, v in ns.items()}
    extra = sorted(k for k in src if k not in ("K", "M", "C", "D", "dofs", "nodes", "coords",
                                               "node_sets") and k not in
                   [(names or {}).get(m) for m in "KMC"])
    if extra:
        out["meta"]["other_variables"] = extra
    return out


def _read_op4(path, names):
    try:
        from pyNastran.op4.op4 import read_op4
    except ImportError:
        raise _need("nastran") from None
    try:
        mats = read_op4(str(path), debug=None)
    except Exception as e:          # pyNastran raises bare exceptions on malformed files
        raise ValueError(f"{path} is not a readable OP4 file: {type(e).__name__}: {e}") from None
    out = {"meta": {"op4_matrices": sorted(mats)}}
    for key in "KMC":
        n = _pick(list(mats), key, MATRIX_NAMES["nastran"], names, str(path))
        if n is None:
            out[key] = None
            continue
        m = mats[n]
        if isinstance(m.form, list):
            raise ValueError(f"{path}: the OP4 holds {len(m.form)} matrices named {n}; pass "
                             "names= to pick one with a unique name")
        out[key] = m.data
        out[f"{key}_where"] = f"{path} matrix {n}"
    return out


def _is_punch(path):
    with open(path, errors="replace") as fh:
        for line in fh:
            u = line.strip().upper()
            if u.startswith("BEGIN") and "BULK" in u:
                return False
            if u[:4] in ("DMIG", "GRID"):
                return True
    return True


def _read_dmig(path, names):
    try:
        from pyNastran.bdf.bdf import read_bdf
    except ImportError:
        raise _need("nastran") from None
    try:
        model = read_bdf(str(path), xref=False, validate=False, punch=_is_punch(path),
                         debug=None)
    except Exception as e:          # pyNastran raises bare exceptions on malformed decks
        raise ValueError(f"{path} is not a readable Nastran bulk-data/punch file: "
                         f"{type(e).__name__}: {e}") from None
    dmigs = model.dmig
    picked = {k: _pick(list(dmigs), k, MATRIX_NAMES["nastran"], names, f"{path} (DMIG)")
              for k in "KMC"}
    entries, keys = {}, []
    for k, n in picked.items():
        if n is None:
            continue
        d = dmigs[n]
        if d.is_complex:
            raise ValueError(f"{path}: DMIG {n} is complex (TIN={d.tin}); K, M, C must be real")
        if d.matrix_form not in (1, 6):
            raise ValueError(f"{path}: DMIG {n} has IFO={d.matrix_form}; allowed 1 (square) "
                             "or 6 (symmetric)")
        gi = np.asarray(d.GCi, dtype=np.int64).reshape(-1, 2)
        gj = np.asarray(d.GCj, dtype=np.int64).reshape(-1, 2)
        entries[k] = (n, d.matrix_form, gi, gj, np.asarray(d.Real, dtype=float).ravel())
        keys.append(gi)
        keys.append(gj)
    # the DOF table: every (GRID, C) of any row or column, sorted by grid then component
    table = np.unique(np.concatenate(keys), axis=0) if keys else np.zeros((0, 2), np.int64)
    code = table[:, 0] * 8 + table[:, 1]
    scalar = table[:, 1] == 0
    nd = len(table)
    out = {"meta": {"dmig_matrices": sorted(dmigs)}}
    for k in "KMC":
        if k not in entries:
            out[k] = None
            continue
        n, form, gi, gj, val = entries[k]
        r = np.searchsorted(code, gi[:, 0] * 8 + gi[:, 1])
        c = np.searchsorted(code, gj[:, 0] * 8 + gj[:, 1])
        A = sp.csr_matrix((val, (r, c)), shape=(nd, nd))
        if form == 6:
            lo, up = sp.tril(A, -1), sp.triu(A, 1)
            if lo.nnz and up.nnz:           # both triangles given: must be one symmetric matrix
                if abs(A - A.T).max() > 0:
                    raise ValueError(f"{path}: DMIG {n} is symmetric (IFO=6) but gives both "
                                     "triangles with different values")
            else:
                A = (A + (lo + up).T).tocsr()
        out[k] = A
        out[f"{k}_where"] = f"{path} DMIG {n}"
    if scalar.any():                        # SPOINTs (e.g. modal coordinates): one DOF each
        out["meta"]["scalar_points"] = table[scalar, 0].tolist()
        table[scalar, 1] = 1
    out["dofs"] = table
    if model.nodes:                         # GRID positions in the basic system
        ids = np.array(sorted(model.nodes), dtype=np.int64)
        try:
            xyz = np.array([model.nodes[i].get_position_no_xref(model) for i in ids.tolist()],
                           dtype=float)
        except Exception as e:      # a CP system missing from the deck
            raise ValueError(f"{path}: GRID positions cannot be resolved: {type(e).__name__}: "
                             f"{e}") from None
        out["nodes"], out["coords"] = ids, xyz.reshape(-1, 3)
    return out


def _read_full(path, names):
    try:
        from ansys.mapdl.reader import read_binary
        from ansys.mapdl.reader.common import read_standard_header, read_table
        from ansys.mapdl.reader.full import FullFile
    except ImportError:
        raise _need("ansys") from None
    if names:
        raise ValueError(f"{path}: names= does not apply to an Ansys .full file (it holds one "
                         "K and one M)")
    try:
        full = read_binary(str(path))
    except NotImplementedError as e:
        raise ValueError(f"{path}: ansys-mapdl-reader cannot read it: {e}") from None
    except Exception as e:          # the reader raises bare exceptions on other files
        raise ValueError(f"{path} is not a readable Ansys file: {type(e).__name__}: {e}") \
            from None
    if not isinstance(full, FullFile):
        raise ValueError(f"{path} is an Ansys {type(full).__name__}, not a full file (.full)")
    try:
        dof_ref, k, m = full.load_km(as_sparse=True, sort=True)
    except NotImplementedError as e:
        raise ValueError(f"{path}: ansys-mapdl-reader cannot read it: {e}") from None
    if k is None or m is None:
        raise ValueError(f"{path}: the full file has no {'stiffness' if k is None else 'mass'} "
                         "matrix")
    with open(path, "rb") as fh:            # standard header, full header, DOF labels
        read_table(fh, skip=True)
        read_table(fh, skip=True)
        labels = np.asarray(read_table(fh), dtype=np.int64).ravel()
    dref = np.asarray(dof_ref, dtype=np.int64)
    if dref[:, 1].max() >= labels.size or labels[dref[:, 1]].max() > 6:
        raise ValueError(f"{path}: the model has DOFs other than UX..ROTZ (DOF labels "
                         f"{labels.tolist()}); only structural DOFs 1-6 are supported")
    table = np.column_stack([dref[:, 0], labels[dref[:, 1]]])
    const = np.asarray(full.const, dtype=np.int64).reshape(-1, 2)
    keep = ~np.isin(dref[:, 0] * 64 + dref[:, 1], const[:, 0] * 64 + const[:, 1])

    def mirror(A):                          # the file holds the upper triangle
        A = sp.csr_matrix(A)
        A = (A + sp.triu(A, 1).T).tocsr()
        return A[keep][:, keep]
    units = read_standard_header(str(path)).get("units", "User Defined")
    out = {"K": mirror(k), "M": mirror(m), "C": None, "dofs": table[keep],
           "K_where": f"{path} (stiffness)", "M_where": f"{path} (mass)",
           "meta": {"constrained_dofs": table[~keep].tolist(), "ansys_units": units}}
    if units in ANSYS_UNITS:
        out["file_units"] = ANSYS_UNITS[units]
    return out


_READERS = {"mtx": _read_mtx, "mat": _read_mat, "op4": _read_op4, "dmig": _read_dmig,
            "full": _read_full}


# --------------------------------------------------------------------------- load

def load_fe_model(path, format=None, sidecar=None, *, names=None, units=None,
                  sym_tol=SYM_TOL) -> FEModel:
    """Read an FE model's K, M (and C) with its DOF table and node sets, in SI units.

    ``path``: the model file (or a Matrix Market stem or folder, see the module docstring);
    ``format``: one of :data:`FORMATS` (None: from the extension); ``sidecar``: a JSON/TOML
    path, None for ``<stem>.sets.json``/``.toml`` beside the file if there is one, False for
    none; ``names``: ``{"K": ..., "M": ..., "C": ...}`` variable/matrix names where the file's
    differ from :data:`MATRIX_NAMES`; ``units``: the file's unit system (one of
    :data:`UNIT_SYSTEMS`; overrides the sidecar's); ``sym_tol``: the largest relative asymmetry
    max|A - A^T| / max|A| of K, M, C accepted (>= 0; default 1e-6: the round-off of an
    exporting code passes, an unsymmetric model does not), the matrix is then symmetrised.

    Returns an :class:`~casadi_hbm.fe.FEModel` with ``meta`` holding ``source`` (format, file,
    sidecar, and what the file had besides: the matrix names, constrained DOFs, scalar points),
    ``units`` ("SI"), ``units_from`` (the file's system), and from the sidecar ``axis`` and
    ``contact_normal`` (made unit vectors), ``n_sectors``, ``contact_normals`` (unit rows, one
    per node of the contact set) and the sidecar's ``meta`` (a ``source`` there, the model's
    own origin when it was saved by :func:`save_fe_model`, is kept as ``origin``).

    Raises ValueError (naming the file, the variable and what is allowed) on an unknown format,
    a missing matrix, mismatched sizes, a non-symmetric matrix, or a DOF table that is missing
    or does not fit; ImportError naming the extra to install when the format needs
    ``pyNastran`` or ``ansys-mapdl-reader``.
    """
    path = Path(path)
    fmt = _format(path, format)
    if fmt != "mtx" and not path.is_file():
        raise ValueError(f"{path} does not exist (or is not a file)")
    if names is not None:
        if not isinstance(names, dict) or set(names) - {"K", "M", "C"}:
            raise ValueError(f"names must be a dict with keys among 'K', 'M', 'C', got {names!r}")
    if not (isinstance(sym_tol, (int, float)) and not isinstance(sym_tol, bool)
            and sym_tol >= 0):
        raise ValueError(f"sym_tol must be a number >= 0, got {sym_tol!r}")
    raw = _READERS[fmt](path, names)
    side_path = _find_sidecar(_sidecar_paths(path, fmt), sidecar)
    side = read_sidecar(side_path) if side_path is not None else {}
    sw = f"sidecar {side_path}"

    mats = {}
    for k in "KMC":
        if raw.get(k) is None:
            continue
        try:
            mats[k] = _csr(raw[k])
        except ValueError:
            raise ValueError(f"{raw[f'{k}_where']}: {k} is complex; K, M, C must be real") \
                from None
    n = mats["K"].shape[0]
    for k, A in mats.items():
        if A.shape != (n, n):
            raise ValueError(f"size mismatch: {raw[f'{k}_where']} is {A.shape[0]}x{A.shape[1]}"
                             f", {raw['K_where']} (K) is {mats['K'].shape[0]}x"
                             f"{mats['K'].shape[1]}; K, M, C must be square and of one size")
    # the DOF table: from the file, or the sidecar
    dofs = raw.get("dofs")
    if "dofs" in side:
        sd = _dofs_table(side["dofs"], n, sw)
        if dofs is not None and _conflict(dofs, sd):
            raise ValueError(f"the DOF table of {path} and that of {sw} differ; give it in one")
        dofs = sd
    if dofs is None:
        raise ValueError(f"{path}: the {fmt} format holds no DOF table; give it in the sidecar "
                         f"({_sidecar_paths(path, fmt)[0]} or sidecar=) as "
                         '"dofs": [[node, direction], ...] or {"directions": [1, 2, 3]} '
                         "(node-major)")
    dofs = np.asarray(dofs)
    if dofs.ndim != 2 or dofs.shape[1] != 2:
        raise ValueError(f"{path}: dofs must be (n, 2) [node id, direction], got shape "
                         f"{dofs.shape}")
    if len(dofs) != n:
        raise ValueError(f"size mismatch: the DOF table has {len(dofs)} rows, K is {n}x{n} "
                         f"({raw['K_where']})")
    dofs = dofs.astype(np.int64)
    for k in list(mats):
        mats[k] = _symmetric(mats[k], k, dofs, raw[f"{k}_where"], sym_tol)

    # units
    file_units = raw.get("file_units")
    want = units if units is not None else side.get("units")
    if want is not None and want not in UNIT_SYSTEMS:
        src = "units=" if units is not None else f"{sw}: units"
        raise ValueError(f"{src} {want!r} is not supported; allowed {list(UNIT_SYSTEMS)}")
    if want is not None and file_units is not None and \
            UNIT_SYSTEMS[want] != UNIT_SYSTEMS[file_units]:
        raise ValueError(f"{path} says its units are {file_units} "
                         f"({raw['meta'].get('ansys_units', file_units)}), but "
                         f"{'units=' if units is not None else sw} says {want}")
    sys_units = want or file_units or "SI"
    L, Mu, T, dl = _unit_scale(sys_units, dofs)
    if sys_units != "SI" and UNIT_SYSTEMS[sys_units] != UNIT_SYSTEMS["SI"]:
        D = sp.diags(dl)
        scale = {"K": Mu / T ** 2, "M": Mu, "C": Mu / T}
        mats = {k: (D @ A @ D * scale[k]).tocsr() for k, A in mats.items()}

    # node sets, coordinates
    node_sets = {k: np.asarray(v, dtype=np.int64).ravel()
                 for k, v in (raw.get("node_sets") or {}).items()}
    for k, v in (side.get("node_sets") or {}).items():
        v = np.asarray(v, dtype=np.int64).ravel()
        if k in node_sets and _conflict(node_sets[k], v):
            raise ValueError(f"node set {k!r} differs between {path} and {sw}; give it in one")
        node_sets[k] = v
    nodes, coords = raw.get("nodes"), raw.get("coords")
    if "coords" in side or "nodes" in side:
        if "coords" not in side or "nodes" not in side:
            raise ValueError(f"{sw}: nodes and coords go together: give both or neither")
        sn = np.asarray(side["nodes"], dtype=np.int64).ravel()
        sc = np.asarray(side["coords"], dtype=float)
        if nodes is not None and (_conflict(nodes, sn) or not np.allclose(coords, sc)):
            raise ValueError(f"the coordinates of {path} and those of {sw} differ; give them "
                             "in one")
        nodes, coords = sn, sc
    if coords is not None:
        coords = np.asarray(coords, dtype=float)
        if coords.ndim == 1 and coords.size == 3:
            coords = coords.reshape(1, 3)
        coords = coords * L
        nodes = np.atleast_1d(np.asarray(nodes, dtype=np.int64)).ravel()

    source = {"format": fmt, "file": str(path),
              "sidecar": None if side_path is None else str(side_path)}
    source.update(raw["meta"])
    meta = dict(side.get("meta") or {})
    if "source" in meta:                    # a saved model's own origin: kept as the first one
        meta.setdefault("origin", meta["source"])
    meta.update(source=source, units="SI", units_from=sys_units)
    if "axis" in side:
        meta["axis"] = _vector3(side["axis"], "axis", sw).tolist()
    if "contact_normal" in side:
        meta["contact_normal"] = _vector3(side["contact_normal"], "contact_normal", sw).tolist()
    if "contact_normals" in side:
        a = np.asarray(side["contact_normals"], dtype=float)
        nr = np.linalg.norm(a, axis=1) if a.ndim == 2 and a.shape[1] == 3 else None
        if nr is None or not np.all(np.isfinite(a)) or not np.all(nr > 0):
            raise ValueError(f"{sw}: contact_normals must be nonzero rows [nx, ny, nz], got "
                             f"shape {a.shape}")
        pairs = next((node_sets[k] for k in ("contact_blade", "contact_disk") if k in node_sets),
                     None)
        if pairs is not None and len(pairs) != len(a):
            raise ValueError(f"{sw}: contact_normals has {len(a)} rows, the contact set has "
                             f"{len(pairs)} nodes: one normal per contact node")
        meta["contact_normals"] = (a / nr[:, None]).tolist()
    if "n_sectors" in side:
        ns = side["n_sectors"]
        if isinstance(ns, bool) or not isinstance(ns, int) or ns < 1:
            raise ValueError(f"{sw}: n_sectors must be an integer >= 1, got {ns!r}")
        meta["n_sectors"] = ns
    name = side.get("name") or (path.name if path.is_dir() else
                                re.sub(r"_[KMC]$", "", path.with_suffix("").name))
    try:
        return FEModel(K=mats["K"], M=mats["M"], C=mats.get("C"), dofs=dofs,
                       node_sets=node_sets, nodes=nodes, coords=coords, name=str(name),
                       meta=meta)
    except ValueError as e:
        raise ValueError(f"{path}: {e}") from None


# --------------------------------------------------------------------------- save

_MATLAB_NAME = re.compile(r"[A-Za-z][A-Za-z0-9_]{0,62}")


def _compact_dofs(dofs):
    """The DOF table as the sidecar's node-major shortcut where it is one (every node with the
    same directions, in order), else as pairs."""
    d = np.asarray(dofs)
    if len(d):
        first = d[:, 0] != np.roll(d[:, 0], 1)
        first[0] = True
        nodes = d[first, 0]
        if len(d) % len(nodes) == 0:
            dirs = d[: len(d) // len(nodes), 1]
            if np.array_equal(_dofs_table({"directions": dirs, "nodes": nodes}, len(d), ""), d):
                return {"directions": dirs, "nodes": nodes}
    return d


def _sidecar_data(fe: FEModel, with_dofs: bool, with_sets: bool):
    meta = dict(fe.meta)
    out = {"units": "SI", "name": fe.name}
    for k in ("axis", "n_sectors", "contact_normal", "contact_normals"):
        if k in meta:
            out[k] = meta.pop(k)
    for k in ("units", "units_from"):
        meta.pop(k, None)
    if with_dofs:
        out["dofs"] = _compact_dofs(fe.dofs)
    if with_sets and fe.node_sets:
        out["node_sets"] = fe.node_sets
    if with_sets and fe.nodes is not None:
        out["nodes"], out["coords"] = fe.nodes, fe.coords
    if meta:
        out["meta"] = meta
    return out


def save_fe_model(fe: FEModel, path, format=None, sidecar=True) -> list:
    """Write ``fe`` so that :func:`load_fe_model` reads it back identical (matrices to the
    last bit, DOF table, node sets, coordinates, ``meta``), in SI units.

    ``format``: one of :data:`WRITABLE` (None: from the extension ``.mtx``/``.mat``/``.op4``,
    or ``mtx`` for a folder or a bare stem).  ``mtx``: ``path`` a stem (``out/beam`` or
    ``out/beam.mtx`` gives ``out/beam_K.mtx``, ``_M.mtx``, ``_C.mtx``) or an existing folder
    (``K.mtx``, ...), symmetric storage; ``mat``: MATLAB v5 with variables ``K``, ``M``, ``C``
    (sparse), ``dofs``, ``nodes``, ``coords`` and the struct ``node_sets`` (set names must be
    MATLAB names); ``op4``: Nastran OUTPUT4 text (pyNastran's writer: sparse, fewer than 65536
    rows; binary and larger matrices are not written by it), matrices ``KAA``, ``MAA``, ``BAA``.
    ``sidecar``: True writes ``<stem>.sets.json`` (``sets.json`` in a folder) with what the
    format does not hold (the DOF table of mtx/op4, node sets, coordinates, axis, n_sectors,
    contact normal(s), units "SI", the rest of ``meta``); False writes none.
    Returns the paths written.
    """
    if not isinstance(fe, FEModel):
        raise ValueError("fe must be a casadi_hbm.fe.FEModel")
    path = Path(path)
    if format is None:
        suf = path.suffix.lower()
        format = {".mtx": "mtx", ".mat": "mat", ".op4": "op4"}.get(suf)
        if format is None:
            if suf and suf in EXTENSIONS:
                raise ValueError(f"{path}: the {EXTENSIONS[suf]} format cannot be written here; "
                                 f"writable formats {list(WRITABLE)}")
            format = "mtx"
    if format not in WRITABLE:
        raise ValueError(f"format={format!r} cannot be written; allowed {list(WRITABLE)}")
    mats = {"K": fe.K, "M": fe.M, "C": fe.C}
    written = []
    if format == "mtx":
        import scipy.io as sio
        if path.is_dir():
            files = {k: path / f"{k}.mtx" for k in "KMC"}
            side_path = path / "sets.json"
        else:
            s = str(path)[:-4] if str(path).lower().endswith(".mtx") else str(path)
            s = re.sub(r"_[KMC]$", "", s)
            files = {k: Path(f"{s}_{k}.mtx") for k in "KMC"}
            side_path = _beside(s)[0]
        for k, A in mats.items():
            if A is None:
                continue
            sym = "symmetric" if (A - A.T).nnz == 0 else "general"
            with atomic_path(files[k]) as tmp, open(tmp, "wb") as fh:
                sio.mmwrite(fh, sp.coo_matrix(A), symmetry=sym,
                            comment=f"casadi_hbm FEModel {fe.name!r}: {k}, SI units")
            written.append(files[k])
        side = _sidecar_data(fe, True, True)
    elif format == "mat":
        import scipy.io as sio
        side_path = _beside(path.with_suffix(""))[0]
        data = {k: sp.csc_matrix(A) for k, A in mats.items() if A is not None}
        data["dofs"] = fe.dofs
        if fe.nodes is not None:
            data["nodes"], data["coords"] = fe.nodes, fe.coords
        if fe.node_sets:
            for k in fe.node_sets:
                if not _MATLAB_NAME.fullmatch(k):
                    raise ValueError(f"node set name {k!r} is not a MATLAB name (a letter, then "
                                     "letters, digits, _; at most 63): rename it to save .mat")
            data["node_sets"] = {k: np.asarray(v, dtype=np.int64).reshape(-1, 1)
                                 for k, v in fe.node_sets.items()}
        with atomic_path(path) as tmp, open(tmp, "wb") as fh:
            sio.savemat(fh, data, format="5", do_compression=True, oned_as="column")
        written.append(path)
        side = _sidecar_data(fe, False, False)
    else:
        try:
            from pyNastran.op4.op4 import write_op4
        except ImportError:
            raise _need("nastran") from None
        if fe.ndof >= 65536:
            raise ValueError(f"{fe.ndof} DOFs: pyNastran's OP4 writer holds fewer than 65536 "
                             "rows; save this model as mtx or mat")
        side_path = _beside(path.with_suffix(""))[0]
        op4 = {}
        for k, nm in (("K", "KAA"), ("M", "MAA"), ("C", "BAA")):
            A = mats[k]
            if A is None:
                continue
            A = sp.coo_matrix(sp.csc_matrix(A))         # column-sorted for the writer
            if A.nnz == 0:
                A = sp.coo_matrix(([0.0], ([0], [0])), shape=A.shape)
            sym = (mats[k] - mats[k].T).nnz == 0
            op4[nm] = (6 if sym else 1, A)
        with atomic_path(path) as tmp:
            write_op4(str(tmp), op4, name_order=list(op4), is_binary=False, debug=None)
        written.append(path)
        side = _sidecar_data(fe, True, True)
    if sidecar:
        write_json(side_path, side)
        written.append(side_path)
    return written
