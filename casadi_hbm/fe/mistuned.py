"""A mistuned bladed disk assembled from Craig-Bampton reduced FE sectors, with the friction
patch in every sector, as one :class:`~casadi_hbm.MechanicalSystem` for the HBM (docs/fe.md).

The tuned sector (an :class:`~casadi_hbm.fe.FEModel` with its cyclic faces, as for
:class:`~casadi_hbm.fe.sector.FESector`) is reduced ONCE, real, by Craig-Bampton
(:func:`~casadi_hbm.fe.reduction.craig_bampton`) onto the boundary

    left face + right face + the kept DOFs (contact pairs, forced and response nodes),

plus ``n_modes`` fixed-interface modes (or every mode below ``2 f_max``).  Sector j is that
reduced sector in its own frame (sector 0's frame turned by ``j alpha``, ``alpha = 2 pi /
Nb``); its right face is sector j+1's left face, ``u_R^(j) = G u_L^(j+1)``, with ``G`` the
face map of :meth:`CyclicSector.transform(0) <casadi_hbm.fe.cyclic.CyclicSector.transform>`
(the rotation ``Q`` by alpha of each face node's DOFs in a ``"cartesian"`` model, the identity
in ``"cylindrical"`` nodal frames).  The disk's unknowns, sector by sector, are the left face,
the kept DOFs not on it and the modal coordinates: ``Nb (n_face + n_kept + n_modes)`` DOFs.

Mistuning (per sector j, ``delta_j > -1``): ``K_j = K + delta_j K_part``, reduced with the
TUNED basis T (``T^T K_j T = K_r + delta_j T^T K_part T``):

- ``mistuned_part=None``: ``K_part = K``, a Young's modulus factor ``1 + delta_j`` of the whole
  sector.  Exact at any ``n_modes``: scaling K changes neither the constraint modes nor the
  fixed-interface mode shapes, so ``(1 + delta_j) K_r`` IS the reduction of the mistuned sector.
- ``mistuned_part=<node set>`` (e.g. ``"blade"``): ``K_part`` the block of K on the set's DOFs,
  allowed only when K couples the set to no other DOF (a blade that touches the disk only
  through its friction joint, as :func:`~casadi_hbm.fe.blade.blade_sector` builds it): then the
  block IS the blade's stiffness and ``1 + delta_j`` its Young's modulus factor.
- ``mistuned_part=<sparse matrix>`` (ndof x ndof, symmetric): the stiffness of the part whose
  modulus is scaled (e.g. the blade's elements assembled by the FE code).

For a part, the projection on the tuned basis is a Rayleigh-Ritz approximation of the
mistuned sector (the static constraint modes are the tuned ones): exact with every interior
mode kept (``n_modes=None``), converging in ``n_modes`` (tests/test_fe_mistuned.py measures it
against the unreduced assembled disk).  It costs one projection, not a reduction per sector.
(The common "modal stiffness mistuning", scaling only the fixed-interface modal stiffnesses,
is not built: those modes mix disk and blade motion here, and it does not converge to the FE
mistuned disk.)

The friction patch, the force and the response are those of :class:`FESector` (its parsing of
the contact sets, frames, weights, force and parameters is reused; the contact rows follow its
convention: tangential ``t . (u_blade - u_disk)``, normal approach ``n . (u_disk - u_blade)``),
in every sector.  A travelling wave of engine order EO excites sector j by ``E0 cos(w t + phi_j)``,
``phi_j = 2 pi EO j / Nb`` (the preload fluctuation A0 and the contact phases likewise), so a
tuned disk's sector j moves as sector 0 a time ``j EO / Nb`` of a period later.
"""
from __future__ import annotations

import math

import numpy as np
import scipy.sparse as sp

from .._validate import check_int
from ..system import Forcing, MechanicalSystem, contact_patch
from .model import FEModel
from .sector import FESector

DEFAULT_N_MODES = 20
"""Fixed-interface modes of the sector's reduction when neither ``n_modes`` nor ``f_max`` is
given (``f_max`` alone replaces it)."""

DENSE_FREQ_MAX = 2000
"""The disk's natural frequencies are computed densely up to this many DOFs (else ARPACK)."""

MEASURE_SAMPLES = 256
"""The least number of phases per period of :meth:`MistunedDisk.blade_measures`."""

PART_COUPLING_RTOL = 1e-12
"""A node set is a mistuned part only if max |K[set, rest]| <= this x max |K|."""


class MistunedDisk:
    """The whole disk of ``Nb`` reduced sectors, each with its friction patch (module
    docstring).

    ``delta``: ``Nb`` stiffness factors (``K_j = K + delta_j K_part``, each > -1; default
    zeros: the tuned disk).  ``mistuned_part``: None (the whole sector), a node-set name or a
    sparse ndof x ndof matrix.  ``n_modes``: fixed-interface modes of the one real reduction
    (None: every interior mode, the exact disk), or ``f_max`` (Hz): every mode below 2 f_max
    (given alone, it replaces the default ``n_modes``).
    Every other argument is :class:`~casadi_hbm.fe.sector.FESector`'s (same meaning, same
    defaults).  ``system()`` gives the MechanicalSystem; DOF groups ``"response"`` (= ``"tip"``,
    every blade's response DOFs: its max is the largest blade amplitude) and ``"response_j"``
    (blade j's).
    """

    def __init__(self, fe: FEModel, delta=None, mistuned_part=None,
                 n_modes: int | None = DEFAULT_N_MODES,
                 f_max: float | None = None, engine_order: int = 1,
                 contact=("contact_blade", "contact_disk"), law: str = "friction3d", normal=None,
                 tangent=None, force="force", force_direction=None, response="response",
                 damping=(0.0, 2e-6), weights=None, params=None, n_sectors=None, left="left",
                 right="right", static_stick="auto"):
        # the contact, force, response, parameters: FESector's parsing (no matrices built)
        fs = FESector(fe, engine_order=engine_order, contact=contact, law=law, normal=normal,
                      tangent=tangent, force=force, force_direction=force_direction,
                      response=response, damping=damping, n_modes=None, weights=weights,
                      params=params, n_sectors=n_sectors, left=left, right=right)
        self.sector = fs
        """The FESector of the tuned sector (its contact frames, weights, kept DOFs...)."""
        self.fe, self.cyclic = fe, fs.cyclic
        cs = fs.cyclic
        nb = self.n_sectors = cs.n_sectors
        self.engine_order, self.law, self.params = fs.engine_order, fs.law, fs.params
        try:
            d = np.zeros(nb) if delta is None else np.asarray(delta, dtype=float).ravel()
        except (TypeError, ValueError):
            d = np.full(1, np.nan)
        if d.shape != (nb,) or not np.all(np.isfinite(d)) or np.any(d <= -1.0):
            raise ValueError(f"delta must be {nb} finite stiffness factors > -1 (one per "
                             f"sector: K_j = K + delta_j K_part), got {np.asarray(delta)!r}")
        self.delta = d
        self._static_stick = static_stick
        if static_stick not in ("auto", True, False):
            raise ValueError(f"static_stick = {static_stick!r} is not allowed; allowed 'auto', "
                             "True or False")
        if f_max is not None and n_modes == DEFAULT_N_MODES:
            n_modes = None                 # f_max given: it replaces the default mode count
        if n_modes is not None and f_max is not None:
            raise ValueError(f"give n_modes or f_max, not both (n_modes = {n_modes}, "
                             f"f_max = {f_max})")
        self._dirs = ((int(fe.dofs[np.flatnonzero(fe.dofs[:, 0] == fs.blade_nodes[0])[0], 1]),)
                      if fs.scalar else (1, 2, 3))

        # -- the faces: u_R = G u_L of the next sector (ND 0's transform) ---------------------
        T0 = cs.transform(0).tocsr()
        sub = T0[cs.right_dofs].tocsc()
        sub.eliminate_zeros()
        cols = np.flatnonzero(np.diff(sub.indptr))
        self.left_dofs = cs.independent[cols]
        """The sector's left-face DOFs (global indices), the first disk DOFs of each sector."""
        self.right_dofs = cs.right_dofs
        self.face_map = np.asarray(sub[:, cols].toarray(), dtype=float)
        """G (n_right x n_left): sector j's right face = G x sector j+1's left face."""
        kept = [int(g) for g in fs.kept_dofs]
        on_left = {int(g): i for i, g in enumerate(self.left_dofs)}
        extra = [g for g in kept if g not in on_left]
        nl, nr, ne = self.left_dofs.size, self.right_dofs.size, len(extra)
        boundary = np.concatenate([self.left_dofs, self.right_dofs,
                                   np.array(extra, dtype=np.int64)]).astype(np.int64)
        self.boundary = boundary

        # -- the one real Craig-Bampton reduction ---------------------------------------------
        from .reduction import CBReduction, craig_bampton
        part = self._part(mistuned_part)
        if part is not None and part.count_nonzero() == 0 and np.any(d != 0):
            what = repr(mistuned_part) if isinstance(mistuned_part, str) else "(a matrix)"
            raise ValueError(f"mistuned_part = {what} holds no stiffness (an empty node set or "
                             "a zero matrix), so delta would mistune nothing; allowed: a part "
                             "with stiffness, or None (the whole sector)")
        n_int = fe.ndof - boundary.size
        if n_int == 0:
            # every DOF is on the boundary (a lumped sector): nothing to reduce, T = identity
            K_b, M_b, C_b = (None if A is None else
                             sp.csr_matrix(A)[boundary][:, boundary].toarray()
                             for A in (fe.K, fe.M, fe.C))
            cb = CBReduction(K=K_b, M=M_b, C=C_b, boundary=boundary,
                             interior=np.zeros(0, dtype=np.int64),
                             fixed_interface_hz=np.zeros(0), Psi=np.zeros((0, boundary.size)),
                             Phi=np.zeros((0, 0)), n=fe.ndof)
        elif f_max is not None:
            cb = craig_bampton(fe.K, fe.M, boundary, f_max=f_max, C=fe.C)
        else:
            m = n_int if n_modes is None else check_int(
                "n_modes", n_modes, lo=0, hi=n_int, hint=f"the sector's interior (every DOF "
                f"but the faces and the kept ones) has {n_int} DOFs; None keeps them all")
            cb = craig_bampton(fe.K, fe.M, boundary, n_modes=m, C=fe.C)
        self.reduction = cb
        """The CBReduction of the tuned sector (boundary: left, right, kept not on the left)."""
        self.n_modes = cb.n_modes
        self.mistuned_part = mistuned_part
        KP = cb.K if part is None else self._project(part)
        al, be = fs.damping
        self.sector_matrices = []
        """Per sector ``(K_j, C_j, M_j)``, reduced (the sector's boundary + modal coordinates);
        C_j = alpha M_r + beta K_j (Rayleigh of the mistuned sector) without fe.C, else T^T C T."""
        for j in range(nb):
            Kj = cb.K + d[j] * KP
            Cj = cb.C if cb.C is not None else al * cb.M + be * Kj
            self.sector_matrices.append((_sym(Kj), _sym(Cj), _sym(cb.M)))

        # -- the disk: per sector [left face, kept not on it, modes] --------------------------
        s = self.sector_size = nl + ne + cb.n_modes
        self.ndof = nb * s
        self._P = []
        G = sp.csr_matrix(self.face_map)
        for j in range(nb):
            nxt = (j + 1) % nb
            own = sp.identity(s, format="csr")
            rows_own = sp.vstack([own[:nl], sp.csr_matrix((nr, s)), own[nl:]])
            rows_nxt = sp.vstack([sp.csr_matrix((nl, s)),
                                  sp.hstack([G, sp.csr_matrix((nr, s - nl))]),
                                  sp.csr_matrix((ne + cb.n_modes, s))])
            blocks = [sp.csr_matrix(rows_own.shape) for _ in range(nb)]
            blocks[j] = rows_own
            blocks[nxt] = rows_nxt
            self._P.append(sp.hstack(blocks).tocsr())
        self.K, self.C, self.M = (self._assemble(i) for i in range(3))
        self._local = {g: on_left[g] if g in on_left else nl + extra.index(g) for g in kept}
        self._kept = kept

    # -- construction helpers --------------------------------------------------------------
    def _part(self, part):
        fe = self.fe
        if part is None:
            return None
        if isinstance(part, str):
            idx = np.flatnonzero(np.isin(fe.dofs[:, 0], fe.node_set(part)))
            K = sp.csr_matrix(fe.K)
            mask = np.zeros(fe.ndof, dtype=bool)
            mask[idx] = True
            cross = K[mask][:, ~mask]
            scale = abs(K).max()
            c = abs(cross).max() if cross.nnz else 0.0
            if c > PART_COUPLING_RTOL * scale:
                raise ValueError(f"mistuned_part = {part!r}: K couples the node set to other "
                                 f"DOFs (max |K[set, rest]| = {c:.3g}, max |K| = {scale:.3g}), "
                                 "so its block is not that part's stiffness; pass the part's "
                                 "element stiffness as a sparse matrix instead")
            D = sp.diags(mask.astype(float))
            return sp.csr_matrix(D @ K @ D)
        if not sp.issparse(part) and not isinstance(part, np.ndarray):
            raise ValueError("mistuned_part must be None (the whole sector), a node-set name or "
                             f"a sparse {fe.ndof}x{fe.ndof} matrix")
        P = sp.csr_matrix(part, dtype=float)
        if P.shape != (fe.ndof, fe.ndof):
            raise ValueError(f"mistuned_part must be {fe.ndof}x{fe.ndof} like K, got {P.shape}")
        if P.nnz and (not np.all(np.isfinite(P.data))
                      or abs(P - P.T).max() > 1e-10 * abs(P).max()):
            raise ValueError("mistuned_part must be a finite symmetric matrix")
        return P

    def _project(self, A):
        """T^T A T of a sparse sector matrix on the tuned basis (no dense n x n)."""
        cb = self.reduction
        b, i = cb.boundary, cb.interior
        AT = np.hstack([(A[:, b] + A[:, i] @ cb.Psi), A[:, i] @ cb.Phi])      # n x size
        AT = np.asarray(AT)
        out = np.vstack([AT[b] + cb.Psi.T @ AT[i], cb.Phi.T @ AT[i]])
        return _sym(out)

    def _assemble(self, which):
        nb = self.n_sectors
        out = sp.csr_matrix((self.ndof, self.ndof))
        for j in range(nb):
            P = self._P[j]
            out = out + P.T @ sp.csr_matrix(self.sector_matrices[j][which]) @ P
        out = sp.csr_matrix(0.5 * (out + out.T))
        out.eliminate_zeros()
        return out

    # -- indices and shapes ------------------------------------------------------------------
    def dof(self, sector: int, global_dofs) -> np.ndarray:
        """The disk DOFs of kept sector DOFs (global sector indices, e.g. ``fe.dof_index``)
        in sector ``sector``."""
        sector = check_int("sector", sector, lo=0, hi=self.n_sectors - 1)
        g = np.asarray(global_dofs, dtype=np.int64)
        try:
            loc = np.vectorize(lambda x: self._local[int(x)], otypes=[np.int64])(g)
        except KeyError as e:
            raise ValueError(f"sector DOF {e.args[0]} is not a kept DOF (contact, force or "
                             "response)") from None
        return sector * self.sector_size + loc

    def response_dofs(self, sector: int) -> np.ndarray:
        """Blade ``sector``'s response DOFs in the disk (the response node(s), x y z)."""
        return self.dof(sector, self.fe.dof_index(self.sector.response_nodes, self._dirs).ravel())

    def expand(self, z, sector: int) -> np.ndarray:
        """The full DOFs of sector ``sector`` (its own frame) from disk coordinates ``z``."""
        sector = check_int("sector", sector, lo=0, hi=self.n_sectors - 1)
        return self.reduction.expand(self._P[sector] @ np.asarray(z))

    def frequencies(self, n: int = 6) -> np.ndarray:
        """The lowest ``n`` natural frequencies of the disk without contacts, Hz (at most
        ``ndof - 2`` of them above DENSE_FREQ_MAX DOFs: ARPACK's limit)."""
        n = check_int("n", n, lo=1, hi=self.ndof)
        if self.ndof <= DENSE_FREQ_MAX:
            import scipy.linalg as sla
            lam = sla.eigh(self.K.toarray(), self.M.toarray(), eigvals_only=True)
        else:
            import scipy.sparse.linalg as spla
            K, M = self.K.tocsc(), self.M.tocsc()
            # a small negative shift: a disk that only its joints hold is free without them
            sigma = -1e-6 * float(abs(K.diagonal()).max() / abs(M.diagonal()).max())
            lam = spla.eigsh(K, k=min(n, self.ndof - 2), M=M, sigma=sigma, which="LM",
                             return_eigenvectors=False)
        lam = np.sort(np.real(lam))[:n]
        return np.sqrt(np.maximum(lam, 0.0)) / (2 * math.pi)

    # -- the system --------------------------------------------------------------------------
    def _pair_rows(self, sector):
        """(npairs, d, ndof) rows of sector ``sector``'s pairs: (t1, t2, n-approach) or the
        scalar u_blade - u_disk (FESector's convention, docs/fe.md)."""
        fs, fe = self.sector, self.fe
        db = self.dof(sector, fe.dof_index(fs.blade_nodes, self._dirs))
        dd = self.dof(sector, fe.dof_index(fs.disk_nodes, self._dirs))
        npairs = db.shape[0]
        if fs.scalar:
            out = np.zeros((npairs, 1, self.ndof))
            for i in range(npairs):
                out[i, 0, db[i, 0]], out[i, 0, dd[i, 0]] = 1.0, -1.0
            return out
        out = np.zeros((npairs, 3, self.ndof))
        for i in range(npairs):
            out[i][:, db[i]] = fs.frames[i]
            out[i][:, dd[i]] = -fs.frames[i]
            out[i, 2] *= -1.0               # the approach n . (u_disk - u_blade): > 0 presses
        return out

    def phase(self, sector: int) -> float:
        """The travelling wave's phase of sector j, ``2 pi EO j / Nb`` (rad)."""
        return 2 * math.pi * self.engine_order * sector / self.n_sectors

    def system(self) -> MechanicalSystem:
        """The MechanicalSystem of the whole mistuned disk: Nb friction patches, the
        travelling-wave excitation of engine order EO, DOF groups "response"/"tip" (all
        blades) and "response_j" (blade j)."""
        fs, fe, n = self.sector, self.fe, self.ndof
        w = fs.weights
        refs = lambda name: [(name, float(x)) for x in w]     # noqa: E731
        contacts, forcing = [], []
        fdofs = fe.dof_index(fs.force_nodes, self._dirs)
        fc0 = np.zeros(fe.ndof)
        for node_dofs in fdofs:
            for c in range(len(self._dirs)):
                fc0[int(node_dofs[c])] += fs.force_direction[c] / len(fdofs)
        f_kept = [g for g in self._kept if fc0[g] != 0.0]
        tang_rows = []
        for j in range(self.n_sectors):
            rows = self._pair_rows(j)
            ph = self.phase(j)
            common = dict(mu="mu", n0=refs("N0"), a0=refs("A0"), phase=ph)
            if self.law == "friction3d":
                contacts += contact_patch(rows, "friction3d", kt=refs("kt"), kn=refs("kn"),
                                          g0=0.0, **common)
                normal_rows = rows[:, 2]
                tang_rows.append(rows[:, :2])
            elif self.law == "friction2d":
                contacts += contact_patch(rows[:, [0, 2]], "friction2d", kt=refs("kt"),
                                          kn=refs("kn"), g0=0.0, **common)
                normal_rows = rows[:, 2]
                tang_rows.append(rows[:, :1])
            else:
                contacts += contact_patch(rows[:, 0], "jenkins", kx=refs("kt"), **common)
                normal_rows = None
                tang_rows.append(rows[:, :1])
            fc = np.zeros(n)
            fc[self.dof(j, f_kept)] = fc0[f_kept]
            forcing.append(Forcing(harmonic=1, cos_amp=math.cos(ph) * fc,
                                   sin_amp=-math.sin(ph) * fc, scale="E0"))
            if normal_rows is not None:
                st = (w[:, None] * normal_rows).sum(axis=0)
                forcing += [Forcing(harmonic=0, cos_amp=st, scale="N0"),
                            Forcing(harmonic=1, cos_amp=math.cos(ph) * st,
                                    sin_amp=-math.sin(ph) * st, scale="A0")]
        groups = {f"response_{j}": self.response_dofs(j) for j in range(self.n_sectors)}
        every = np.concatenate(list(groups.values()))
        groups = {"response": every, "tip": every} | groups
        K, C, M = self.K, self.C, self.M
        hm = None
        if self._static_stick_needed():
            # harmonic 0 with the joints' tangential stick stiffness (FESector.static_stick)
            B = np.concatenate([r.reshape(-1, n) for r in tang_rows])
            nt = tang_rows[0].shape[1]
            kt = np.tile(np.repeat(w * self.params["kt"], nt), self.n_sectors)
            K0 = K + sp.csr_matrix(B.T @ (kt[:, None] * B))
            mats = {0: (K0, C, M), 1: (K, C, M)}
            hm = lambda h: mats[0 if h == 0 else 1]          # noqa: E731
            K = K0
        return MechanicalSystem(M=M, C=C, K=K, contacts=contacts, forcing=forcing,
                                params=self.params, dof_groups=groups, harmonic_matrices=hm,
                                name=f"mistuned_disk_{fe.name}")

    def _static_stick_needed(self) -> bool:
        """FESector's ``static_stick`` rule on the disk: ``"auto"`` when the disk without its
        contacts is statically free (K not positive definite)."""
        if self._static_stick == "auto":
            from ..condense import positive_definite
            self._static_stick = not positive_definite(self.K)
        return bool(self._static_stick)

    def blade_measures(self, kind: str = "max") -> list:
        """Response measures for ``trace_frf(..., records=...)``: first the largest over every
        blade (``blades_amp_m``, the branch's default measure then: what ``branch.peak()``
        gives), then one per blade (``blade<j>_amp_m``: ``branch.peak(measure="blade3_amp_m")``
        is blade 3's peak).  ``kind``: "max" (the largest displacement over a period of the
        response DOFs) or "rms" (``..._rms_m``).  The period is sampled at a multiple of
        ``Nb / gcd(EO, Nb)`` phases (at least :data:`MEASURE_SAMPLES`), so that every blade of a
        tuned disk is sampled at the same phases of its motion and reads the same value."""
        from ..records import measure
        suffix = {"max": "amp_m", "rms": "rms_m"}.get(kind)
        if suffix is None:
            raise ValueError(f"kind = {kind!r} is not allowed; allowed ['max', 'rms']")
        m = self.n_sectors // math.gcd(self.engine_order, self.n_sectors)
        n_time = m * -(-MEASURE_SAMPLES // m)
        return [measure(kind, group="response", name=f"blades_{suffix}", n_time=n_time)] + [
            measure(kind, group=f"response_{j}", name=f"blade{j}_{suffix}", n_time=n_time)
            for j in range(self.n_sectors)]

    def __repr__(self):
        cb = self.reduction
        return (f"MistunedDisk({self.n_sectors} sectors x {self.sector_size} DOFs = "
                f"{self.ndof}: face {self.left_dofs.size}, kept {len(self._kept)}, "
                f"{cb.n_modes} modes; delta in [{self.delta.min():.3g}, "
                f"{self.delta.max():.3g}])")


def _sym(A):
    A = np.asarray(A)
    return 0.5 * (A + A.T)
