"""The cyclic FE sector: one sector's matrices and its two cut faces give the matrices of every
nodal diameter (docs/fe.md).

The sector is sector 0 of a disk of ``Nb`` identical sectors around ``axis`` (through the
origin); sector j is sector 0 rotated by ``j * alpha``, ``alpha = 2 pi / Nb``.  Its right cut
face coincides with the left face of sector 1.  In a motion of nodal diameter k every sector
moves as sector 0 rotated and phase-shifted by ``e^{i j k alpha}``, so the right face's DOFs are
fixed by the left face's,

    u_R = e^{i k alpha} Q u_L,        Q = the rotation by alpha (per node, on x, y, z and on
                                      rx, ry, rz),

and the sector's independent DOFs (all but the right face) carry the motion:
``u = T_k u_ind``, ``K_k = T_k^H K T_k``, ``M_k = T_k^H M T_k`` (Hermitian; real for k = 0 and,
for even Nb, k = Nb/2).  A travelling wave of engine order EO puts harmonic h on nodal diameter
``h * EO mod Nb`` (sector j moves as sector 0 a time ``j EO / Nb`` of a period later: ``x_j(t) =
x_0(t + j EO T / Nb)``, its excitation ``cos(w t + 2 pi j EO / Nb)``), as in the lumped model.
"""
from __future__ import annotations

import math

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from .._validate import check_int, check_real
from .model import FEModel


def rotation(axis, angle: float) -> np.ndarray:
    """The 3x3 rotation by ``angle`` (rad) about the unit vector ``axis`` (Rodrigues)."""
    a = np.asarray(axis, dtype=float).ravel()
    if a.shape != (3,) or not np.all(np.isfinite(a)) or np.linalg.norm(a) == 0.0:
        raise ValueError(f"axis must be a non-zero 3-vector, got {axis!r}")
    a = a / np.linalg.norm(a)
    A = np.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])
    return np.eye(3) + math.sin(angle) * A + (1.0 - math.cos(angle)) * (A @ A)


def pair_faces(fe: FEModel, left, right, axis, angle, rtol: float = 1e-6) -> np.ndarray:
    """The right-face node of every left-face node: ``right_of[i]`` is the node of ``right``
    at left node i's position rotated by ``angle`` about ``axis`` (within ``rtol`` of the
    model's size).  A ValueError names the first unmatched node."""
    from scipy.spatial import cKDTree
    L = np.asarray(fe.node_set(left) if isinstance(left, str) else left, dtype=np.int64)
    R = np.asarray(fe.node_set(right) if isinstance(right, str) else right, dtype=np.int64)
    if L.size == 0 or L.size != R.size:
        raise ValueError(f"the cyclic faces must have the same, non-zero number of nodes: left "
                         f"has {L.size}, right {R.size}")
    both = np.intersect1d(L, R)
    if both.size:
        raise ValueError(f"nodes {both[:5].tolist()} are on both cyclic faces (a node on the "
                         "axis): the sector must not contain the axis")
    xl, xr = fe.node_coords(L), fe.node_coords(R)
    size = float(np.ptp(fe.coords, axis=0).max()) if fe.coords.size else 1.0
    xl_rot = xl @ rotation(axis, angle).T
    dist, idx = cKDTree(xr).query(xl_rot)
    bad = np.flatnonzero(dist > rtol * size)
    if bad.size:
        i = bad[0]
        raise ValueError(f"left-face node {L[i]} rotated by {angle:.6g} rad about {axis} has no "
                         f"right-face node within {rtol:g} x the model size (nearest: node "
                         f"{R[idx[i]]} at {dist[i]:.3g} m)")
    if np.unique(idx).size != idx.size:
        raise ValueError("two left-face nodes map to the same right-face node: the faces do "
                         "not match one to one")
    return R[idx]


class CyclicSector:
    """Nodal-diameter matrices of one FE sector (module docstring).

    ``fe``: the sector (its ``coords`` pair the faces).  ``n_sectors`` and ``axis`` default to
    ``fe.meta["n_sectors"]`` and ``fe.meta["axis"]`` (else (0, 0, 1)); ``left``/``right`` are
    node-set names or node-id arrays.  The right face's DOFs must have the same directions as
    the left face's, node by node.  ``frame``: ``"cartesian"`` (DOFs in the global x, y, z:
    the right face's are the left face's rotated by alpha) or ``"cylindrical"`` (DOFs in nodal
    frames that turn with the sector, e.g. radial, tangential, axial, or the one tangential DOF
    of a lumped model: no rotation, any directions); default ``fe.meta["frame"]`` or
    cartesian."""

    FRAMES = ("cartesian", "cylindrical")

    def __init__(self, fe: FEModel, n_sectors: int | None = None, left="left", right="right",
                 axis=None, frame=None):
        if not isinstance(fe, FEModel):
            raise ValueError("fe must be a casadi_hbm.fe.FEModel")
        if fe.coords is None:
            raise ValueError("the cyclic sector pairs its faces by node coordinates: the model "
                             "has none (FEModel nodes/coords)")
        nb = n_sectors if n_sectors is not None else fe.meta.get("n_sectors")
        if nb is None:
            raise ValueError("n_sectors is needed (not given and not in fe.meta['n_sectors'])")
        self.n_sectors = check_int("n_sectors", nb, lo=2)
        self.axis = np.asarray(axis if axis is not None else fe.meta.get("axis", (0, 0, 1)),
                               dtype=float)
        self.fe = fe
        self.frame = frame if frame is not None else fe.meta.get("frame", "cartesian")
        if self.frame not in self.FRAMES:
            raise ValueError(f"frame = {self.frame!r} is not allowed; allowed {list(self.FRAMES)}")
        self.alpha = 2.0 * math.pi / self.n_sectors
        self.Q = rotation(self.axis, self.alpha)
        L = np.asarray(fe.node_set(left) if isinstance(left, str) else left, dtype=np.int64)
        Rn = pair_faces(fe, L, right, self.axis, self.alpha)
        self.left_nodes, self.right_nodes = L, Rn
        # DOF pairs, node by node: the right DOF of each left DOF, per direction block
        self._lr = []                 # (left dof indices (3,), right dof indices (3,), rotational?)
        rows = {(int(n), int(d)): i for i, (n, d) in enumerate(fe.dofs)}
        right_dofs = []
        for nl, nr in zip(L.tolist(), Rn.tolist()):
            if self.frame == "cylindrical":
                dl = sorted(d for (n, d) in rows if n == nl)
                dr = sorted(d for (n, d) in rows if n == nr)
                if dl != dr:
                    raise ValueError(f"cyclic nodes {nl} (left) and {nr} (right) must carry the "
                                     f"same directions: {dl} and {dr}")
                for d in dl:
                    self._lr.append((np.array([rows[(nl, d)]]), np.array([rows[(nr, d)]])))
                    right_dofs.append(rows[(nr, d)])
                continue
            for base in (1, 4):
                il = [rows.get((nl, base + c)) for c in range(3)]
                ir = [rows.get((nr, base + c)) for c in range(3)]
                if all(v is None for v in il) and all(v is None for v in ir):
                    continue
                if any(v is None for v in il) or any(v is None for v in ir):
                    raise ValueError(f"cyclic nodes {nl} (left) and {nr} (right) must carry all "
                                     f"three {'translations' if base == 1 else 'rotations'} "
                                     "(the rotation mixes x, y and z)")
                self._lr.append((np.array(il), np.array(ir)))
                right_dofs += ir
        self.right_dofs = np.array(sorted(right_dofs), dtype=np.int64)
        mask = np.ones(fe.ndof, dtype=bool)
        mask[self.right_dofs] = False
        self.independent = np.flatnonzero(mask)
        """Global DOF indices of the sector kept as unknowns (all but the right face)."""
        self._pos = -np.ones(fe.ndof, dtype=np.int64)
        self._pos[self.independent] = np.arange(self.independent.size)
        self._T = {}

    @property
    def n_independent(self) -> int:
        return int(self.independent.size)

    def check_nd(self, nd) -> int:
        return check_int("nd", nd, lo=0, hi=self.n_sectors - 1,
                         hint=f"nodal diameter of a disk of {self.n_sectors} sectors")

    def is_real(self, nd: int) -> bool:
        """Whether nodal diameter ``nd``'s matrices are real (nd = 0, or Nb/2 for even Nb)."""
        nd = self.check_nd(nd)
        return nd == 0 or 2 * nd == self.n_sectors

    def transform(self, nd: int) -> sp.csr_matrix:
        """``T_k`` (ndof x n_independent): the sector's DOFs from the independent ones."""
        nd = self.check_nd(nd)
        if nd in self._T:
            return self._T[nd]
        ph = np.exp(1j * nd * self.alpha)
        if self.is_real(nd):
            ph = ph.real
        n, ni = self.fe.ndof, self.n_independent
        r = list(self.independent)
        c = list(range(ni))
        v = [1.0] * ni
        for il, ir in (self._lr if self.frame == "cartesian" else ()):
            for a in range(3):
                for b in range(3):
                    if self.Q[a, b] != 0.0:
                        r.append(ir[a])
                        c.append(self._pos[il[b]])
                        v.append(ph * self.Q[a, b])
        if self.frame == "cylindrical":
            for il, ir in self._lr:
                r.append(ir[0])
                c.append(self._pos[il[0]])
                v.append(ph)
        T = sp.csr_matrix((np.array(v), (r, c)), shape=(n, ni))
        self._T[nd] = T
        return T

    def project(self, A, nd: int):
        """``T_k^H A T_k`` of a sector matrix A (sparse, Hermitian to round-off)."""
        if A is None:
            return None
        T = self.transform(nd)
        B = (T.conj().T @ sp.csr_matrix(A) @ T).tocsr()
        B = 0.5 * (B + B.conj().T)
        B.eliminate_zeros()
        return B.tocsr()

    def matrices(self, nd: int, extra_stiffness=None):
        """``(K_k, M_k, C_k)`` of nodal diameter ``nd`` on :attr:`independent` (C_k None
        without C); ``extra_stiffness`` (ndof x ndof, e.g. the bonded contact) is added to K."""
        K = self.fe.K if extra_stiffness is None else self.fe.K + sp.csr_matrix(extra_stiffness)
        return self.project(K, nd), self.project(self.fe.M, nd), self.project(self.fe.C, nd)

    def frequencies(self, nd: int, n: int = 6, extra_stiffness=None) -> np.ndarray:
        """The lowest ``n`` natural frequencies of nodal diameter ``nd``, Hz (undamped; shift-
        invert about 0, so the structure must be clamped: no rigid-body motion)."""
        n = check_int("n", n, lo=1)
        K, M, _ = self.matrices(nd, extra_stiffness)
        nn = K.shape[0]
        if nn <= 400:
            import scipy.linalg as sla
            lam = sla.eigh(K.toarray(), M.toarray(), eigvals_only=True, check_finite=False)
        else:
            lam = spla.eigsh(K.tocsc(), k=min(n, nn - 2), M=M.tocsc(), sigma=0.0,
                             which="LM", return_eigenvectors=False)
        lam = np.sort(np.real(lam))[:n]
        return np.sqrt(np.maximum(lam, 0.0)) / (2.0 * math.pi)

    def expand(self, u, nd: int, sector: int = 0) -> np.ndarray:
        """The complex DOFs of sector ``sector`` (its own global-frame x, y, z) from the
        independent DOFs ``u`` of nodal diameter ``nd``: rotated by ``sector * alpha`` and
        phase-shifted by ``e^{i sector nd alpha}``."""
        sector = check_int("sector", sector, lo=0, hi=self.n_sectors - 1)
        x = self.transform(nd) @ np.asarray(u)
        x = np.array(x, dtype=complex) * np.exp(1j * sector * nd * self.alpha)
        return self.rotate(x, sector)

    def rotate(self, x, sector: int) -> np.ndarray:
        """Sector-0 DOF values ``x`` (ndof, ...) rotated to sector ``sector``'s position (the
        translations and rotations of every node turned by ``sector * alpha``; nothing in
        cylindrical nodal frames)."""
        x = np.array(x, copy=True)
        if self.frame == "cylindrical":
            return x
        Qj = rotation(self.axis, sector * self.alpha)
        for idx in self._node_blocks():
            x[idx] = np.tensordot(Qj, x[idx], axes=(1, 0))
        return x

    def _node_blocks(self):
        if not hasattr(self, "_blocks"):
            rows = {}
            for i, (nd_, d) in enumerate(self.fe.dofs):
                rows.setdefault((int(nd_), (int(d) - 1) // 3), {})[int(d)] = i
            blocks = []
            for (node, g), dd in rows.items():
                base = 3 * g + 1
                if len(dd) != 3:
                    raise ValueError(f"node {node} must carry all three "
                                     f"{'translations' if g == 0 else 'rotations'} to be "
                                     "rotated")
                blocks.append(np.array([dd[base], dd[base + 1], dd[base + 2]]))
            self._blocks = blocks
        return self._blocks

    def disk(self):
        """``(K, M, C, dof_of)`` of the whole disk assembled from Nb rotated copies of the
        sector, each right face merged with the next sector's left face: ``dof_of[j]`` maps
        sector j's DOFs to the disk's (its right face onto sector j+1's left face).  For
        checks on small meshes (the disk has Nb x n_independent DOFs)."""
        nb, n, ni = self.n_sectors, self.fe.ndof, self.n_independent
        dof_of = np.empty((nb, n), dtype=np.int64)
        left_of_right = {}
        for il, ir in self._lr:
            for a in range(len(il)):
                left_of_right[int(ir[a])] = int(il[a])
        for j in range(nb):
            dof_of[j, self.independent] = j * ni + np.arange(ni)
        for j in range(nb):
            nxt = (j + 1) % nb
            for r, l_ in left_of_right.items():
                dof_of[j, r] = dof_of[nxt, l_]
        out = []
        for A in (self.fe.K, self.fe.M, self.fe.C):
            if A is None:
                out.append(None)
                continue
            parts = []
            for j in range(nb):
                Rj = self._rotation_matrix(j)
                Aj = (Rj @ A @ Rj.T).tocoo()
                parts.append((dof_of[j, Aj.row], dof_of[j, Aj.col], Aj.data))
            r = np.concatenate([p[0] for p in parts])
            c = np.concatenate([p[1] for p in parts])
            v = np.concatenate([p[2] for p in parts])
            out.append(sp.csr_matrix((v, (r, c)), shape=(nb * ni, nb * ni)))
        return out[0], out[1], out[2], dof_of

    def _rotation_matrix(self, sector: int) -> sp.csr_matrix:
        """The block-diagonal rotation of every node's DOFs by ``sector * alpha`` (the identity
        in cylindrical nodal frames)."""
        Qj = rotation(self.axis, sector * self.alpha)
        n = self.fe.ndof
        if self.frame == "cylindrical":
            return sp.identity(n, format="csr")
        r, c, v = [], [], []
        for idx in self._node_blocks():
            for a in range(3):
                for b in range(3):
                    r.append(idx[a])
                    c.append(idx[b])
                    v.append(Qj[a, b])
        return sp.csr_matrix((v, (r, c)), shape=(n, n))
