"""An FE sector of a tuned bladed disk as a :class:`~casadi_hbm.MechanicalSystem` for the HBM
(docs/fe.md).

Harmonic h of a travelling wave of engine order EO sits on nodal diameter ``k(h) = h EO mod
Nb``, so the system's linear part differs per harmonic (``MechanicalSystem.harmonic_matrices``):
harmonic h sees the sector's ND-k(h) matrices (:class:`~casadi_hbm.fe.cyclic.CyclicSector`),
optionally Craig-Bampton reduced onto the contact, force and response DOFs
(:func:`casadi_hbm.fe.reduction.craig_bampton`, ``n_modes`` fixed-interface modes of ND k).  The
contact pairs, the forced and the response DOFs are physical DOFs of sector 0 (none on the right
cut face) and the same coordinates at every harmonic; the modal coordinates of harmonic h are
ND k(h)'s (they never enter a contact, so the AFT does not see them).

The contact: node pairs (blade node, disk node) of a patch, each pair one contact on the
relative displacement ``u_blade - u_disk`` in its local frame: the law's tangential
coordinates ``t . (u_blade - u_disk)``, then the normal approach ``v = n . (u_disk - u_blade)``
(n from disk into blade, so v > 0 presses the surfaces together, as the laws define it).  The patch's total stiffnesses ``kt``, ``kn`` and preload
``N0`` are shared by the nodes in proportion to ``weights`` (default equal): each stays one
design parameter of the residual.  A static load ``N0`` per node along the normal, applied at
the pair, balances the preload (the centrifugal load that makes it), so that at rest the
prescribed load presses the contact without moving the structure.
"""
from __future__ import annotations

import math

import numpy as np
import scipy.sparse as sp

from .._validate import check_int, check_real
from ..laws import get_law
from ..system import Forcing, MechanicalSystem, contact_patch
from .cyclic import CyclicSector
from .model import FEModel

LAWS = ("friction3d", "friction2d", "jenkins")
"""Contact laws of an FE patch: 3D (two tangential coordinates + normal), 2D (the tangential
``tangent`` + normal), Jenkins (the tangential ``tangent`` only, prescribed normal load)."""


def _unit(name, v):
    v = np.asarray(v, dtype=float).ravel()
    if v.shape != (3,) or not np.all(np.isfinite(v)) or np.linalg.norm(v) == 0:
        raise ValueError(f"{name} must be a non-zero 3-vector, got {v!r}")
    return v / np.linalg.norm(v)


def contact_frames(normals, tangent=None):
    """Per pair an orthonormal frame ``(t1, t2, n)`` (npairs, 3, 3): ``t1`` is ``tangent``
    projected on the contact plane (default the axis direction most normal to n), ``t2 = n x
    t1``."""
    N = np.atleast_2d(np.asarray(normals, dtype=float))
    out = np.empty((N.shape[0], 3, 3))
    for i, n in enumerate(N):
        n = _unit("contact normal", n)
        t = np.eye(3)[np.argmin(np.abs(n))] if tangent is None else _unit("tangent", tangent)
        t1 = t - (t @ n) * n
        if np.linalg.norm(t1) < 1e-8:
            raise ValueError("tangent is parallel to the contact normal")
        t1 /= np.linalg.norm(t1)
        out[i] = (t1, np.cross(n, t1), n)
    return out


class FESector:
    """A tuned FE bladed disk on one sector, with a friction patch and a travelling-wave
    excitation (module docstring).

    ``fe``: the sector (FEModel with the node sets named below, coordinates, meta axis and
    n_sectors).  ``contact``: (blade node set, disk node set), paired i <-> i.  ``law`` one of
    :data:`LAWS`.  ``normal``: the contact normal (3-vector, or per pair (npairs, 3); default
    ``fe.meta["contact_normal(s)"]``), from disk into blade; ``tangent`` the first tangential
    direction (default: projected axis).  ``force``: node set and direction (3-vector) of the
    excitation ``E0 cos(w t)`` on sector 0 (total force shared by the set's nodes).
    ``response``: node set whose DOFs form the record group "response" (and "tip", the
    records' default measure).  ``weights``: the pairs' shares of the patch totals (default
    ``fe.meta["contact_areas"]``, the lumped areas, else equal).  ``damping``: Rayleigh
    ``(alpha, beta)``, ``C = alpha M + beta K``, used when the model has no C.  ``n_modes``:
    Craig-Bampton fixed-interface modes per nodal diameter (None: no reduction, every DOF of the
    ND matrices kept).  ``params``: defaults of the design parameters (kt, kn, mu, N0, A0, E0;
    totals for the patch).  ``solver``: the reduction's sparse factorisation
    (:data:`casadi_hbm.fe.reduction.SOLVERS`: "auto" takes MKL PARDISO, the extra ``fe-fast``,
    for interiors from PARDISO_MIN_DOFS DOFs when it is installed, else SuperLU).
    """

    PARAMS = {"kt": 5e9, "kn": 5e9, "mu": 0.3, "N0": 5000.0, "A0": 0.0, "E0": 20.0}
    """Default design parameters: patch stiffnesses (N/m), friction coefficient, preload (N),
    its fluctuation (N), excitation (N)."""

    def __init__(self, fe: FEModel, engine_order: int = 1, contact=("contact_blade", "contact_disk"),
                 law: str = "friction3d", normal=None, tangent=None, force="force",
                 force_direction=None, response="response", damping=(0.0, 2e-6),
                 n_modes: int | None = None, weights=None, params=None, n_sectors=None,
                 left="left", right="right", static_stick="auto", solver="auto"):
        self.solver = solver    # craig_bampton's sparse backend (reduction.SOLVERS)
        self.cyclic = cs = CyclicSector(fe, n_sectors=n_sectors, left=left, right=right)
        self.fe = fe
        nb = cs.n_sectors
        self.engine_order = check_int("engine_order", engine_order, lo=0, hi=nb - 1)
        if law not in LAWS:
            raise ValueError(f"law = {law!r} is not allowed; allowed {list(LAWS)}")
        self.law = law
        a, b = contact
        self.blade_nodes, self.disk_nodes = fe.node_set(a), fe.node_set(b)
        if self.blade_nodes.size != self.disk_nodes.size or self.blade_nodes.size == 0:
            raise ValueError(f"contact sets {a!r} and {b!r} must pair one to one: "
                             f"{self.blade_nodes.size} and {self.disk_nodes.size} nodes")
        npairs = self.blade_nodes.size
        # scalar contact nodes (one DOF each, e.g. the tangential DOF of a lumped model in
        # cylindrical frames): a 1D Jenkins pair on u_blade - u_disk
        nd_b = {int(n): 0 for n in self.blade_nodes}
        for node, d in fe.dofs:
            if int(node) in nd_b:
                nd_b[int(node)] += 1
        self.scalar = all(v == 1 for v in nd_b.values())
        if self.scalar:
            if law != "jenkins":
                raise ValueError(f"law = {law!r} needs x, y, z at the contact nodes; these carry "
                                 "one DOF each: allowed law 'jenkins'")
            d0 = int(fe.dofs[np.flatnonzero(fe.dofs[:, 0] == self.blade_nodes[0])[0], 1])
            self._dirs = (d0,)
            self.frames = None
        else:
            self._dirs = (1, 2, 3)
            if normal is None:
                normal = fe.meta.get("contact_normals", fe.meta.get("contact_normal"))
                if normal is None:
                    raise ValueError("normal is needed (not given and not in fe.meta"
                                     "['contact_normal'])")
            normal = np.asarray(normal, dtype=float)
            normals = np.broadcast_to(normal, (npairs, 3)) if normal.ndim == 1 else normal
            if normals.shape != (npairs, 3):
                raise ValueError(f"normal must be a 3-vector or ({npairs}, 3), got "
                                 f"{normal.shape}")
            self.frames = contact_frames(normals, tangent)
        if weights is None:
            weights = fe.meta.get("contact_areas", np.ones(npairs))
        w = np.asarray(weights, dtype=float).ravel()
        if w.shape != (npairs,) or np.any(w <= 0) or not np.all(np.isfinite(w)):
            raise ValueError(f"weights must be {npairs} positive numbers (one per pair)")
        self.weights = w / w.sum()
        self.params = dict(self.PARAMS)
        for k, v in dict(params or {}).items():
            if k not in self.params:
                raise ValueError(f"params has {k!r}; allowed {sorted(self.params)}")
            self.params[k] = check_real(f"params[{k!r}]", v)
        self.damping = tuple(check_real(f"damping[{i}]", v, lo=0.0)
                             for i, v in enumerate(damping))
        if len(self.damping) != 2:
            raise ValueError("damping must be Rayleigh (alpha, beta)")
        self.n_modes = None if n_modes is None else check_int("n_modes", n_modes, lo=0)
        # the physical DOFs the HBM keeps: contact pairs (blade, then disk, x y z per node),
        # forced and response nodes; all must be independent (not on the right face)
        fn = fe.node_set(force) if isinstance(force, str) else np.asarray(force, np.int64)
        rn = fe.node_set(response) if isinstance(response, str) else np.asarray(response, np.int64)
        self.force_nodes, self.response_nodes = fn, rn
        if self.scalar:
            self.force_direction = np.ones(1)
        else:
            if force_direction is None:
                force_direction = fe.meta.get("force_direction", (0.0, 0.0, 1.0))
            self.force_direction = _unit("force_direction", force_direction)
        dirs = self._dirs
        dof_b = fe.dof_index(self.blade_nodes, dirs)
        dof_d = fe.dof_index(self.disk_nodes, dirs)
        extra = [i for i in np.concatenate([fe.dof_index(fn, dirs).ravel(),
                                            fe.dof_index(rn, dirs).ravel()])
                 if i not in set(dof_b.ravel()) | set(dof_d.ravel())]
        keep = list(dof_b.ravel()) + list(dof_d.ravel())
        for i in extra:
            if i not in keep:
                keep.append(int(i))
        keep = np.array(keep, dtype=np.int64)
        ind_pos = -np.ones(fe.ndof, dtype=np.int64)
        ind_pos[cs.independent] = np.arange(cs.n_independent)
        if np.any(ind_pos[keep] < 0):
            raise ValueError("the contact, force and response nodes must not lie on the right "
                             "cyclic face (use the left face's copy)")
        self.kept_dofs = keep                   # global sector DOFs of the physical unknowns
        self._kept_ind = ind_pos[keep]          # their positions among cs.independent
        self._nd_cache = {}
        self._reductions = {}
        nk = keep.size
        self.ndof = nk + (self.n_modes or 0) if self.n_modes is not None else cs.n_independent
        self._hm = {}
        if static_stick not in ("auto", True, False):
            raise ValueError(f"static_stick = {static_stick!r} is not allowed; allowed 'auto', "
                             "True or False")
        self._static_stick = static_stick
        self._n_tangential = {"friction3d": 2, "friction2d": 1, "jenkins": 1}[law]

    # -- nodal diameters -----------------------------------------------------------------
    def nodal_diameter(self, h: int) -> int:
        """The nodal diameter of harmonic h: ``h EO mod Nb``."""
        return (h * self.engine_order) % self.cyclic.n_sectors

    def _order(self):
        """Permutation of the independent DOFs: kept physical DOFs first, then the rest."""
        ni = self.cyclic.n_independent
        rest = np.setdiff1d(np.arange(ni), self._kept_ind, assume_unique=False)
        return np.concatenate([self._kept_ind, rest])

    def nd_matrices(self, nd: int):
        """``(K, C, M)`` of nodal diameter ``nd`` on the HBM's unknowns (dense): the ND
        matrices permuted (kept DOFs first) or their Craig-Bampton reduction."""
        if nd in self._nd_cache:
            return self._nd_cache[nd]
        conj = (self.cyclic.n_sectors - nd) % self.cyclic.n_sectors
        if conj in self._nd_cache and conj != nd:
            K, C, M = (np.conj(a) for a in self._nd_cache[conj])
            self._nd_cache[nd] = (K, C, M)
            return self._nd_cache[nd]
        K, M, C = self.cyclic.matrices(nd)
        rayleigh = C is None
        al, be = self.damping
        if rayleigh and self.n_modes is None:
            C = al * M + be * K
        P = self._order()
        K, M = (sp.csr_matrix(A)[P][:, P] for A in (K, M))
        C = None if C is None else sp.csr_matrix(C)[P][:, P]
        if self.n_modes is None:
            out = tuple(A.toarray() for A in (K, C, M))
        else:
            from .reduction import craig_bampton
            nk = self.kept_dofs.size
            cb = craig_bampton(K.tocsc(), M.tocsc(), np.arange(nk), n_modes=self.n_modes,
                               C=None if C is None else C.tocsc(), solver=self.solver)
            self._reductions[nd] = cb
            # Rayleigh damping reduces as itself: T^H (al M + be K) T = al M_r + be K_r (one
            # dense projection fewer per ND)
            Cr = al * cb.M + be * cb.K if rayleigh else cb.C
            out = (np.asarray(cb.K), np.asarray(Cr), np.asarray(cb.M))
        if self.cyclic.is_real(nd):
            out = tuple(np.real(a) for a in out)
        self._nd_cache[nd] = out
        return out

    def harmonic_matrices(self, h: int):
        """``(K_h, C_h, M_h)`` of harmonic h (the same tuple object for harmonics that share a
        nodal diameter); harmonic 0 with the static stick stiffness (:attr:`static_stick`)."""
        if h == 0 and self.static_stick:
            if "static" not in self._hm:
                K, C, M = self.nd_matrices(0)
                B = self._rows()[:, :self._n_tangential].reshape(-1, self.ndof)
                kt = np.repeat(self.weights * self.params["kt"], self._n_tangential)
                self._hm["static"] = (K + B.T @ (kt[:, None] * B), C, M)
            return self._hm["static"]
        return self.nd_matrices(self.nodal_diameter(h))

    @property
    def static_stick(self) -> bool:
        """Whether harmonic 0 carries the contacts' tangential stick stiffness (at the default
        kt): a blade that only its friction joint holds has no static tangential stiffness in
        the Jenkins law (its march sees increments only, so every static offset is an
        equilibrium), and its static problem is singular.  The static state is then taken as
        stuck at assembly: with no static tangential load (the preload is normal) the joint's
        mean tangential displacement is zero, whatever this stiffness.  ``"auto"`` (the
        constructor's default): only when the structure without its contacts is statically
        free (its ND-0 stiffness is not positive definite)."""
        if self._static_stick == "auto":
            from ..condense import positive_definite
            self._static_stick = not positive_definite(self.nd_matrices(0)[0])
        return bool(self._static_stick)

    # -- the system --------------------------------------------------------------------
    def _rows(self):
        """(npairs, 3, ndof) relative coordinates of every pair in its frame (t1, t2, n)."""
        n = self.ndof
        npairs = self.blade_nodes.size
        if self.scalar:
            out = np.zeros((npairs, 1, n))
            for i in range(npairs):
                out[i, 0, i], out[i, 0, npairs + i] = 1.0, -1.0
            return out
        out = np.zeros((npairs, 3, n))
        for i in range(npairs):
            for c in range(3):
                out[i, :, 3 * i + c] = self.frames[i][:, c]
                out[i, :, 3 * (npairs + i) + c] = -self.frames[i][:, c]
            out[i, 2] *= -1.0       # the normal approach v = n . (u_disk - u_blade): v > 0 presses
        return out

    def system(self) -> MechanicalSystem:
        """The MechanicalSystem of the tuned disk on sector 0 (harmonic h on ND h EO)."""
        rows = self._rows()
        w = self.weights
        refs = lambda name: [(name, float(x)) for x in w]     # noqa: E731
        if self.law == "friction3d":
            contacts = contact_patch(rows, "friction3d", kt=refs("kt"), kn=refs("kn"),
                                     mu="mu", n0=refs("N0"), a0=refs("A0"), phase=0.0, g0=0.0)
            normal_rows = rows[:, 2]
        elif self.law == "friction2d":
            contacts = contact_patch(rows[:, [0, 2]], "friction2d", kt=refs("kt"),
                                     kn=refs("kn"), mu="mu", n0=refs("N0"), a0=refs("A0"),
                                     phase=0.0, g0=0.0)
            normal_rows = rows[:, 2]
        else:
            # the first tangential coordinate (the pair's DOF itself for scalar nodes)
            contacts = contact_patch(rows[:, 0], "jenkins", kx=refs("kt"), mu="mu",
                                     n0=refs("N0"), a0=refs("A0"), phase=0.0)
            normal_rows = None
        n = self.ndof
        fc = np.zeros(n)
        fdofs = self.fe.dof_index(self.force_nodes, self._dirs)
        pos = {int(g): i for i, g in enumerate(self.kept_dofs)}
        for node_dofs in fdofs:
            for c in range(len(self._dirs)):
                fc[pos[int(node_dofs[c])]] += self.force_direction[c] / len(fdofs)
        forcing = [Forcing(harmonic=1, cos_amp=fc, sin_amp=np.zeros(n), scale="E0")]
        if normal_rows is not None:
            # the static load that balances the prescribed preload at rest, and its fluctuation
            st = (w[:, None] * normal_rows).sum(axis=0)
            forcing += [Forcing(harmonic=0, cos_amp=st, scale="N0"),
                        Forcing(harmonic=1, cos_amp=st, sin_amp=np.zeros(n), scale="A0")]
        K0, C0, M0 = self.harmonic_matrices(0)
        resp = [pos[int(d)] for d in self.fe.dof_index(self.response_nodes, self._dirs).ravel()]
        groups = {"response": resp, "tip": resp}     # "tip": the records' default measure
        if not self.scalar:
            for c, name in enumerate(("x", "y", "z")):
                groups[f"response_{name}"] = [
                    pos[int(d)] for d in self.fe.dof_index(self.response_nodes, (c + 1,)).ravel()]
        return MechanicalSystem(M=M0, C=C0, K=K0, contacts=contacts, forcing=forcing,
                                params=self.params, dof_groups=groups,
                                harmonic_matrices=self.harmonic_matrices,
                                name=f"fe_sector_{self.fe.name}")
