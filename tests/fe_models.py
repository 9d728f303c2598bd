"""Small FE models for the FE tests, built independently of casadi_hbm.fe's own assembly: a 3D
truss ring of identical sectors (bars k e e^T between nodes, lumped masses, isotropic ground
springs at the hub), as one sector or as the whole ring numbered on its own."""
import math

import numpy as np
import scipy.sparse as sp

from casadi_hbm.fe import FEModel

# sector-local nodes: (radius, angle as a fraction of the sector angle, z); fraction 0 is the
# left face (shared with the previous sector's right face, fraction 1)
FACE = [(1.0, 0.0, 0.0), (1.3, 0.0, 0.05)]
INNER = [(1.15, 0.5, 0.02), (1.6, 0.45, 0.0), (2.0, 0.55, -0.03)]   # interior + "blade" nodes
BARS = [(("f", 0), ("f", 1)), (("f", 0), ("i", 0)), (("f", 1), ("i", 0)), (("i", 0), ("n", 0)),
        (("i", 0), ("n", 1)), (("i", 0), ("i", 1)), (("f", 1), ("i", 1)), (("i", 1), ("n", 1)),
        (("i", 1), ("i", 2)), (("f", 1), ("i", 2)), (("n", 1), ("i", 2)), (("f", 0), ("n", 0))]
"""Bars of one sector: "f" its left-face nodes, "i" its interior nodes, "n" the next sector's
left-face nodes (= its right face)."""
EA = [3e6, 2e6, 2.5e6, 2e6, 2.2e6, 1.5e6, 1.8e6, 1.2e6, 1e6, 0.8e6, 0.9e6, 1.7e6]
MASS_FACE, MASS_INNER = [0.05, 0.04], [0.03, 0.02, 0.01]
K_GROUND = 4e5                                   # on the hub face node 0, all directions
K_SOFT = 2e3                                     # on every node (a truss has mechanisms)


BLADE_BARS = {(("i", 1), ("n", 1)), (("i", 1), ("i", 2))}
"""With ``contact``: these bars hang on the blade-side copy of interior node 1 (kind "b"), which
touches node 1 only through the contact pair (b, i1)."""
MASS_BLADE = 0.015


def _pos(r, frac, z, alpha, j):
    th = (j + frac) * alpha
    return np.array([r * math.cos(th), r * math.sin(th), z])


def _bar(xa, xb, ea):
    e = xb - xa
    L = np.linalg.norm(e)
    e = e / L
    return ea / L * np.outer(e, e)


def ring(nb: int, contact: bool = False):
    """The whole ring: (K, M, coords, node ids) with nodes numbered sector by sector (face
    nodes, then interior ones, then with ``contact`` the blade copy of interior node 1), 3
    DOFs each."""
    alpha = 2 * math.pi / nb
    per = len(FACE) + len(INNER) + int(contact)
    nn = nb * per
    K = np.zeros((3 * nn, 3 * nn))
    M = np.zeros(3 * nn)
    X = np.zeros((nn, 3))

    def node(kind, i, j):
        j %= nb
        if kind == "b":
            return j * per + len(FACE) + len(INNER)
        return j * per + (i if kind == "f" else len(FACE) + i)

    for j in range(nb):
        for i, (r, f, z) in enumerate(FACE):
            X[node("f", i, j)] = _pos(r, f, z, alpha, j)
            M[3 * node("f", i, j):3 * node("f", i, j) + 3] = MASS_FACE[i]
        for i, (r, f, z) in enumerate(INNER):
            X[node("i", i, j)] = _pos(r, f, z, alpha, j)
            M[3 * node("i", i, j):3 * node("i", i, j) + 3] = MASS_INNER[i]
        if contact:
            g = node("b", 0, j)
            X[g] = X[node("i", 1, j)]
            M[3 * g:3 * g + 3] = MASS_BLADE
    for j in range(nb):
        for (a, b), ea in zip(BARS, EA):
            if contact and (a, b) in BLADE_BARS:
                a = ("b", 0)
            na = node(a[0] if a[0] != "n" else "f", a[1], j + (a[0] == "n"))
            nb_ = node(b[0] if b[0] != "n" else "f", b[1], j + (b[0] == "n"))
            k = _bar(X[na], X[nb_], ea)
            for p, q, s in ((na, na, 1), (nb_, nb_, 1), (na, nb_, -1), (nb_, na, -1)):
                K[3 * p:3 * p + 3, 3 * q:3 * q + 3] += s * k
        g = node("f", 0, j)
        K[3 * g:3 * g + 3, 3 * g:3 * g + 3] += K_GROUND * np.eye(3)
    K += K_SOFT * np.eye(3 * nn)
    return K, np.diag(M), X, np.arange(nn)


def sector(nb: int, contact: bool = False) -> FEModel:
    """Sector 0 as an FEModel: its face nodes (left), interior nodes, the next sector's face
    nodes (right), and with ``contact`` the blade copy of interior node 1 (last), with the bars
    of sector 0 only; node sets "left", "right", "blade" (the outermost interior node), with
    ``contact`` also "contact_blade"/"contact_disk" (the pair), "force" and "response" (the
    outermost node); meta n_sectors and axis (and contact_normal, radial)."""
    alpha = 2 * math.pi / nb
    pts = ([_pos(r, f, z, alpha, 0) for r, f, z in FACE] + [_pos(r, f, z, alpha, 0) for r, f, z in INNER]
           + [_pos(r, f, z, alpha, 1) for r, f, z in FACE])
    nf, ni = len(FACE), len(INNER)
    idx = {("f", i): i for i in range(nf)} | {("i", i): nf + i for i in range(ni)} \
        | {("n", i): nf + ni + i for i in range(nf)}
    if contact:
        pts.append(pts[nf + 1])
        idx[("b", 0)] = len(pts) - 1
    nn = len(pts)
    X = np.array(pts)
    K = np.zeros((3 * nn, 3 * nn))
    m = np.zeros(3 * nn)
    for (a, b), ea in zip(BARS, EA):
        if contact and (a, b) in BLADE_BARS:
            a = ("b", 0)
        na, nb_ = idx[a], idx[b]
        k = _bar(X[na], X[nb_], ea)
        for p, q, s in ((na, na, 1), (nb_, nb_, 1), (na, nb_, -1), (nb_, na, -1)):
            K[3 * p:3 * p + 3, 3 * q:3 * q + 3] += s * k
    K[0:3, 0:3] += K_GROUND * np.eye(3)            # the hub face node (its right copy: none)
    K[:3 * (nf + ni), :3 * (nf + ni)] += K_SOFT * np.eye(3 * (nf + ni))
    for i in range(nf):
        m[3 * i:3 * i + 3] = MASS_FACE[i]          # a face node's mass once (left side)
    for i in range(ni):
        m[3 * (nf + i):3 * (nf + i) + 3] = MASS_INNER[i]
    if contact:
        m[3 * (nn - 1):3 * nn] = MASS_BLADE
        K[3 * (nn - 1):, 3 * (nn - 1):] += K_SOFT * np.eye(3)
    ids = np.arange(nn) + 1
    dofs = np.array([(n, d) for n in ids for d in (1, 2, 3)])
    sets = {"left": ids[:nf], "right": ids[nf + ni:nf + ni + nf], "blade": [ids[nf + ni - 1]]}
    meta = {"n_sectors": nb, "axis": (0.0, 0.0, 1.0)}
    if contact:
        sets |= {"contact_blade": [ids[-1]], "contact_disk": [ids[nf + 1]],
                 "force": [ids[nf + ni - 1]], "response": [ids[nf + ni - 1]]}
        r = X[nf + 1] * [1, 1, 0]
        meta |= {"contact_normal": tuple(r / np.linalg.norm(r)), "force_direction": (0, 0.6, 0.8)}
    return FEModel(K=sp.csr_matrix(K), M=sp.diags(m).tocsr(), dofs=dofs, node_sets=sets,
                   nodes=ids, coords=X, name="truss_ring_sector", meta=meta)


def lumped_sector(disk) -> FEModel:
    """The lumped Table 1 sector (casadi_hbm.BladedDisk) as an FE sector: nodes tip, middle,
    root, disk at angle 0 and the next sector's disk node at the sector angle (the right face),
    one tangential DOF each (direction 2 in cylindrical nodal frames), the disk-disk spring
    and dashpot between the two disk nodes; node sets for FESector (the root joint is the
    contact pair root/disk)."""
    import casadi_hbm.bladed_disk as bd
    K4, C4, M4 = disk._sector_kc()
    K, C, M = (np.zeros((5, 5)) for _ in range(3))
    K[:4, :4], C[:4, :4], M[:4, :4] = K4, C4, M4
    for A, v in ((K, disk.k_disk), (C, disk.c_disk)):
        A[np.ix_([bd.DISK, 4], [bd.DISK, 4])] += v * np.array([[1.0, -1.0], [-1.0, 1.0]])
    alpha = 2 * math.pi / disk.n_sectors
    ids = np.arange(1, 6)
    radius = [0.4, 0.3, 0.2, 0.1, 0.1]
    ang = [0.0, 0.0, 0.0, 0.0, alpha]
    X = np.array([[r * math.cos(a), r * math.sin(a), 0.0] for r, a in zip(radius, ang)])
    return FEModel(K=sp.csr_matrix(K), M=sp.csr_matrix(M), C=sp.csr_matrix(C),
                   dofs=np.array([(i, 2) for i in ids]), nodes=ids, coords=X,
                   node_sets={"left": [4], "right": [5], "contact_blade": [3],
                              "contact_disk": [4], "force": [2], "response": [1]},
                   name="table1_lumped_sector",
                   meta={"n_sectors": disk.n_sectors, "axis": (0, 0, 1), "frame": "cylindrical"})
