"""Nonlinear modes by the extended periodic motion concept (EPMC; Krack, Comput. Struct. 2015).

The autonomous system with an artificial damping ``-xi M x'`` that compensates the dissipation
of one period,

    M x'' + (C - xi M) x' + K x + fn(x) = fs,

has periodic solutions: the nonlinear mode.  In harmonics, on the forced residual's own graph
(:class:`~casadi_hbm.HBMResidual`, with the excitation set to zero and static loads ``fs`` such as
a preload balance kept),

    E1 = R(X, w; p) - xi w Dm X = 0,           Dm = kron(M, d/dt on the harmonics),
    E2 = X1c^T W X1c + X1s^T W X1s - a^2 = 0    (amplitude; W = M: the modal amplitude),
    E3 = X1s[ref] = 0                           (phase: the sine of harmonic 1 at one DOF),

for the unknowns (X, w, xi) at a prescribed amplitude a.  The damping ratio of the mode is
``zeta = xi / (2 w)``; with the linear damping C in R it is, at small amplitude, the linear
modal damping of the stuck mode (exactly for mass/stiffness-proportional C, to first order in C
otherwise), and the friction's share of the dissipation grows with a.

Unknowns ``u`` with ``X = sc(a) u``: ``sc = a`` on every coefficient of a harmonic h >= 1 and 1
on the static ones (so ``u`` is the normalised mode shape, about constant while the contacts
stick, and the static deflection does not scale with a); the rows of E1 are scaled the same
way.  :func:`backbone` continues the solution in ``ln a`` from the stuck linear mode.
"""
from __future__ import annotations

import sys
import time
from dataclasses import dataclass, field
from functools import cached_property

import casadi as ca
import numpy as np
import scipy.sparse as sp

from ._io import atomic_path, jsonable, to_json
from ._validate import check_array, check_int, check_real
from .continuation import MODES_DENSE_LIMIT, bind_records, linear_modes
from .results import utc_now, versions
from .solve import coordinate_stiffnesses, lin_solve

STATUSES = ("complete", "failed", "interrupted")

ZETA_FLOOR = 5e-4
"""The step control resolves xi to ``max_dxi`` relative, or to ``max_dxi * 2 omega *
ZETA_FLOOR`` where the damping ratio is below this floor (an undamped structure that sticks)."""
"""``Backbone.status``: only ``complete`` reaches ``amax``."""


def _norm_matrix(system, norm):
    """(W, dofs, label): the amplitude norm ``a^2 = c^T W c + s^T W s`` of harmonic 1."""
    n = system.ndof
    if isinstance(norm, str) and norm == "modal":
        M = sp.csr_matrix(system.M)
        return M, np.arange(n), "modal"
    if isinstance(norm, str):
        groups = system.dof_groups
        if norm not in groups:
            raise ValueError(f"norm = {norm!r} is not allowed; allowed 'modal', a DOF index in "
                             f"[0, {n - 1}] or a DOF group of this system {sorted(groups)}")
        dofs = np.asarray(groups[norm], dtype=int)
        label = norm
    else:
        dofs = np.array([check_int("norm", norm, lo=0, hi=n - 1,
                                   hint="a DOF index, 'modal' or a DOF group name")])
        label = int(dofs[0])
    w = np.zeros(n)
    w[dofs] = 1.0
    return sp.diags(w).tocsr(), dofs, label


class EPMCResidual:
    """The EPMC equations (module docstring) on a built :class:`~casadi_hbm.HBMResidual`:
    unknowns ``y = (u, omega, xi)`` (``ny = nx + 2``) at the amplitude ``a``.

    ``norm``: ``"modal"`` (``a`` is the mass-normalised modal amplitude of harmonic 1, in
    m kg^0.5; for a cyclic sector, the sector's), or a DOF index or a DOF group name (``a`` is
    the harmonic-1 amplitude ``sqrt(c1^2 + s1^2)`` there, root-sum-square over a group, in m).
    ``ref_dof``: the DOF whose harmonic-1 sine is zero (the phase); :func:`backbone` takes the
    largest DOF of the start mode in the norm when it is None.

    The numeric path (:meth:`evaluate`) calls the residual's own ``evaluate`` (its contact
    engine or compiled C); :attr:`f_E` is the same equations as one CasADi graph on
    ``residual.f_R``, differentiable to any order (Ipopt, exact sensitivities)."""

    def __init__(self, residual, norm="modal", ref_dof: int | None = None):
        if getattr(residual, "condensed", False) or not hasattr(residual, "A0"):
            raise ValueError("residual must be a casadi_hbm.HBMResidual (the EPMC is built on "
                             "the full residual; a condensed EPMC is not built)")
        lay = residual.layout
        if 1 not in lay.harmonics:
            raise ValueError(f"the residual's harmonics {lay.label} lack harmonic 1; a nonlinear "
                             "mode needs its fundamental harmonic")
        self.residual = residual
        self.system = sysm = residual.system
        if sysm.harmonic_matrices is not None:
            raise ValueError("nonlinear modes (EPMC) are not available for a system with "
                             "harmonic_matrices (an FE sector reduced per nodal diameter) yet; "
                             "assemble the full disk (casadi_hbm.fe.cyclic) for them")
        self.layout = lay
        self.nx = residual.nx
        self.ny = self.nx + 2
        n = sysm.ndof
        self.W, self.norm_dofs, self.norm = _norm_matrix(sysm, norm)
        self.Dm = sp.csc_matrix(sp.kron(sp.csr_matrix(sysm.M), sp.csr_matrix(lay.deriv)))
        """The x' operator on M: ``omega Dm X`` are the harmonics of ``M x'``."""
        self.h0 = np.tile(np.asarray(lay.harmonic_of_coef) == 0, n)
        """True on the static coefficients (harmonic 0) of X."""
        self.h0_full = self.h0
        c1, s1 = lay.columns(1)
        self.ic = np.arange(n) * lay.ncoef + c1
        self.is_ = np.arange(n) * lay.ncoef + s1
        self.ref_dof = None if ref_dof is None else check_int("ref_dof", ref_dof, lo=0,
                                                               hi=n - 1)

    condensed = False
    """The unknowns are the full coefficients (scaled); :class:`CondensedEPMC` condenses."""

    @cached_property
    def shape_scale(self) -> float:
        """The size of a normalised shape's entries, ``1 / sqrt(mean weight of the norm)``
        (the phase condition's tolerance scale)."""
        w = self.W.diagonal()[self.norm_dofs]
        return float(1.0 / np.sqrt(max(np.mean(np.abs(w)), 1e-300)))

    def force_scale(self, y, a, p) -> float:
        """``||A0 X|| / a``: the size of E1's terms (its Newton tolerance scale)."""
        return max(float(np.linalg.norm((self.residual.A0 @ self.X(y[:self.nx], a))
                                        / self.scale(a))), 1e-300)

    def full_X(self, y, a, p) -> np.ndarray:
        """Full coefficients X of the unknowns y at amplitude a."""
        return self.X(y[:self.nx], a)

    def start(self, p, mode=0, near_hz=None):
        """:meth:`linear_start` in this residual's unknowns."""
        return self.linear_start(p, mode, near_hz)

    # -- scaling --------------------------------------------------------------------------
    def scale(self, a) -> np.ndarray:
        """``sc(a)``: a on the coefficients of h >= 1, 1 on the static ones."""
        return np.where(self.h0, 1.0, float(a))

    def X(self, u, a) -> np.ndarray:
        """Full coefficients ``X = sc(a) u``."""
        return self.scale(a) * np.asarray(u, dtype=float)

    def u(self, X, a) -> np.ndarray:
        """Normalised unknowns ``u = X / sc(a)``."""
        return np.asarray(X, dtype=float) / self.scale(a)

    def amplitude(self, X) -> float:
        """The amplitude ``a`` of full coefficients X in this norm."""
        X = np.asarray(X, dtype=float)
        c, s = X[self.ic], X[self.is_]
        return float(np.sqrt(c @ (self.W @ c) + s @ (self.W @ s)))

    # -- the equations --------------------------------------------------------------------
    def _ref(self):
        if self.ref_dof is None:
            raise ValueError("ref_dof is not set (backbone() chooses it from the start mode)")
        return int(self.is_[self.ref_dof])

    def evaluate(self, y, a, p):
        """``(E, J, dE/dln a)`` at ``y = (u, omega, xi)`` and amplitude ``a``: E (ny,), its
        exact Jacobian J (ny, ny; sparse CSC, or dense when the residual's is) and the
        derivative in ln a at fixed y.  No argument checks (the solver's inner loop)."""
        nx = self.nx
        u, w, xi = y[:nx], float(y[nx]), float(y[nx + 1])
        sc = self.scale(a)
        X = sc * u
        R, J, Jw = self.residual.evaluate(X, w, p)
        DmX = self.Dm @ X
        E1 = (R - xi * w * DmX) / sc
        gX = ~self.h0                           # dX/dln a = X on the harmonics h >= 1
        if sp.issparse(J):
            J = sp.csc_matrix(J)
            dE1 = (J @ (X * gX) - (xi * w) * (self.Dm @ (X * gX))) / sc - E1 * gX
        else:
            Jx = np.asarray(J) - (xi * w) * self._Dm_dense
            J1 = Jx * (sc[None, :] / sc[:, None])
            dE1 = (Jx @ (X * gX)) / sc - E1 * gX
        c, s = u[self.ic], u[self.is_]
        Wc, Ws = self.W @ c, self.W @ s
        E2 = c @ Wc + s @ Ws - 1.0
        ref = self._ref()
        E = np.concatenate([E1, [E2, u[ref]]])
        row2 = np.zeros(nx)
        row2[self.ic], row2[self.is_] = 2 * Wc, 2 * Ws
        cw = (Jw - xi * DmX) / sc
        cxi = -w * DmX / sc
        if sp.issparse(J):
            Jy = self._assemble(J, xi * w, sc, cw, cxi, row2, ref)
        else:
            Jy = np.zeros((self.ny, self.ny))
            Jy[:nx, :nx] = J1
            Jy[:nx, nx], Jy[:nx, nx + 1] = cw, cxi
            Jy[nx, :nx] = row2
            Jy[nx + 1, ref] = 1.0
        return E, Jy, np.concatenate([dE1, [0.0, 0.0]])

    def _assemble(self, J, xw, sc, cw, cxi, row2, ref):
        """The sparse (ny, ny) Jacobian ``[[S^-1 (J - xw Dm) S, cw, cxi], [row2], [e_ref]]``
        (S = diag(sc)) by filling the data of a pattern built once per pattern of J: the
        same numbers as assembling it with scipy's bmat, without its cost per call."""
        key = (J.indptr.tobytes(), J.indices.tobytes())
        if getattr(self, "_pat_key", None) != key:
            nx, ny = self.nx, self.ny
            Jc = J.tocoo()
            Dc = self.Dm.tocoo()
            rows = np.concatenate([Jc.row, Dc.row, np.arange(nx), np.arange(nx),
                                   np.full(nx, nx), [nx + 1]])
            cols = np.concatenate([Jc.col, Dc.col, np.full(nx, nx), np.full(nx, nx + 1),
                                   np.arange(nx), [ref]])
            pat = sp.csc_matrix((np.ones(rows.size), (rows, cols)), shape=(ny, ny))
            pat.sum_duplicates()
            # each source entry's position in pat.data (CSC: column-major, rows sorted)
            lin = cols.astype(np.int64) * ny + rows
            order = np.argsort(lin, kind="stable")
            uniq, first = np.unique(lin[order], return_index=True)
            pos_sorted = np.repeat(np.arange(uniq.size), np.diff(np.r_[first, lin.size]))
            pos = np.empty(rows.size, dtype=np.int64)
            pos[order] = pos_sorted
            # J.data is in the order of J.tocoo() (CSC order), as the rows above
            self._pat = (pat.indptr, pat.indices, pos, Jc.row, Jc.col, Dc.row, Dc.col,
                         Dc.data)
            self._pat_key = key
        indptr, indices, pos, jr, jc, dr, dcol, dd = self._pat
        vals = np.concatenate([J.data * (sc[jc] / sc[jr]), -xw * dd * (sc[dcol] / sc[dr]),
                               cw, cxi, row2, [1.0]])
        data = np.bincount(pos, weights=vals, minlength=indptr[-1])
        return sp.csc_matrix((data, indices, indptr), shape=(self.ny, self.ny))

    @cached_property
    def _Dm_dense(self):
        return self.Dm.toarray()

    @cached_property
    def f_E(self) -> ca.Function:
        """``epmc_residual(u, omega, xi, a, p) -> E`` on ``residual.f_R`` (one CasADi graph)."""
        from .residual import to_dm
        res = self.residual
        u = ca.MX.sym("u", self.nx)
        w, xi, a = ca.MX.sym("omega"), ca.MX.sym("xi"), ca.MX.sym("a")
        p = ca.MX.sym("p", len(self.system.params))
        h0 = ca.DM(self.h0.astype(float))
        sc = h0 + (1 - h0) * a
        X = sc * u
        R = res.f_R(X, w, p)
        E1 = (R - xi * w * ca.mtimes(to_dm(self.Dm), X)) / sc
        c, s = u[self.ic.tolist()], u[self.is_.tolist()]
        Wd = to_dm(self.W)
        E2 = ca.dot(c, ca.mtimes(Wd, c)) + ca.dot(s, ca.mtimes(Wd, s)) - 1
        E = ca.vertcat(E1, E2, u[self._ref()])
        return ca.Function("epmc_residual", [u, w, xi, a, p], [E],
                           ["u", "omega", "xi", "a", "p"], ["E"])

    # -- checks and the linear start --------------------------------------------------------
    def check_autonomous(self, p):
        """ValueError unless the system at ``p`` is autonomous: no excitation at a harmonic
        >= 1 and no prescribed normal-load fluctuation (a forcing at the response
        frequency)."""
        sysm = self.system
        Fe = self.residual.excitation(p)
        dyn = np.abs(Fe[~self.h0])
        if dyn.size and dyn.max() > 0:
            names = sorted({f.scale for f in sysm.forcing if isinstance(f.scale, str)
                            and f.harmonic >= 1})
            hint = f" (set {', '.join(names)} to 0)" if names else ""
            raise ValueError("p excites the system at a harmonic >= 1; a nonlinear mode is "
                             f"the unforced motion: the excitation must be zero{hint}")
        from .laws import get_law
        for i, c in enumerate(sysm.contacts):
            law = get_law(c.law)
            if "a0" in law.params:
                vals = dict(zip(law.params, sysm.contact_law_values(p, i)))
                if vals["a0"] != 0.0:
                    raise ValueError(f"contact {i} has a normal-load fluctuation a0 = "
                                     f"{vals['a0']:g}; a nonlinear mode needs a0 = 0 (the "
                                     "fluctuation is a forcing at the response frequency)")

    def linear_start(self, p, mode=0, near_hz=None):
        """The stuck linear mode of harmonic 1 as a start: ``(y0, info)`` with y0 the EPMC
        unknowns (shape normalised, omega its undamped frequency, xi its first-order damping
        ``phi^T C phi / phi^T M phi``) and info the bonded and free frequencies (Hz) of the
        mode (the free one: frictionless mode k, which the stuck contacts' stiffness raises
        to stuck mode k)."""
        sysm = self.system
        n = sysm.ndof
        big = n > MODES_DENSE_LIMIT
        fb, Vb = linear_modes(sysm, p, 1, bonded=True, near_hz=near_hz)
        if near_hz is not None:
            near_hz = check_real("near_hz", near_hz, lo=0, lo_open=True)
            k = int(np.argmin(np.abs(fb - near_hz)))
        else:
            k = check_int("mode", mode, lo=0, hi=fb.size - 1,
                          hint="the index of the stuck linear mode, ascending frequency")
        twins = np.flatnonzero(np.abs(fb - fb[k]) <= DOUBLE_MODE_RTOL * fb[k])
        if twins.size > 1:
            raise ValueError(
                f"the stuck mode {k} at {fb[k]:.6g} Hz is a multiple mode ({twins.size} modes "
                "at one frequency, e.g. the pair of a nodal diameter of a tuned cyclic disk): "
                "its nonlinear mode is not isolated and the EPMC has no unique start there; "
                "trace the travelling wave on the cyclic sector (BladedDisk(engine_order=k)."
                "system('cyclic')) or a mistuned disk")
        phi = Vb[:, k].copy()
        ff, Vf = linear_modes(sysm, p, 1, bonded=False, near_hz=fb[k] if big else None)
        M = sp.csr_matrix(sysm.M)
        if not big:
            # stiffening by the stuck contacts raises every mode (interlacing): mode k's
            # frictionless limit is free mode k
            f_free = float(ff[k])
        else:           # of the few nearest modes: the one of the most similar shape
            f_free = float(ff[int(np.argmax(np.abs(Vf.T @ (M @ phi))))])
        wn = np.sqrt(np.abs(phi @ (self.W @ phi)))
        if wn == 0.0:
            raise ValueError(f"the stuck mode {k} ({fb[k]:.6g} Hz) has no motion in the "
                             f"norm's DOFs {self.norm_dofs.tolist()}; choose another norm")
        phi /= wn
        if self.ref_dof is None:
            weight = np.sqrt(np.abs(M.diagonal())) if self.norm == "modal" else np.ones(n)
            cand = self.norm_dofs
            self.ref_dof = int(cand[np.argmax(np.abs(phi[cand]) * weight[cand])])
        if phi[self.ref_dof] < 0:
            phi = -phi
        C1 = sysm.C + sum(t[2](1) * t[1] for t in sysm.harmonic_terms)
        xi0 = float(phi @ (sp.csr_matrix(C1) @ phi)) / float(phi @ (M @ phi))
        u = np.zeros(self.nx)
        u[self.ic] = phi
        # the static deflection, every contact stuck: one Newton step of the static rows
        # from rest, X0 = -K_bonded^-1 R0(0) (R0(0): the static loads less the contacts'
        # forces at rest, e.g. a preload in equilibrium with its balance gives X0 = 0)
        i0 = np.flatnonzero(self.h0)
        if i0.size:
            R0 = self.residual.evaluate(np.zeros(self.nx), 2 * np.pi * fb[k], p)[0][i0]
            if np.any(R0 != 0):
                K = sp.csr_matrix(sysm.K) + sum(t[2](0) * sp.csr_matrix(t[0])
                                                for t in sysm.harmonic_terms)
                if sysm.contacts:
                    B = sysm.contact_matrix()
                    K = K + B.T @ sp.diags(coordinate_stiffnesses(sysm, p)) @ B
                x0 = lin_solve(sp.csc_matrix(K), -R0)
                if x0 is not None:
                    u[i0] = x0
        y0 = np.concatenate([u, [2 * np.pi * fb[k], xi0]])
        return y0, {"mode": k, "f_bonded_hz": float(fb[k]), "f_free_hz": f_free}


class CondensedEPMC:
    """The EPMC equations condensed onto the contact coordinates (as
    :class:`~casadi_hbm.CondensedResidual` for the forced response): the linear part is
    solved exactly per harmonic h with the EPMC's damping,

        A_h = K_h + s (C_h - xi M) + s^2 M,   s = i h w,    X_h = A_h^-1 (Fs_h - B^T F_h(Z)),

    and the unknowns are ``v = Z / sc(a)`` (the contact coordinates, scaled as in
    :class:`EPMCResidual`), omega and xi, with

        E1 = [F(Z) + D(w, xi) (Z - z)] / sc,   D_h = (B A_h^-1 B^T)^-1,  z = B A_0^-1 Fs_0,

    and the amplitude and phase conditions on the recovered harmonic 1, ``X_1 = -A_1^-1 B^T
    F_1(Z)`` (exact for any Z, not only at a solution).  E1 vanishes exactly when the
    recovered X solves the full EPMC equations, so both give the same backbone, with nc
    (2Nh+1) + 2 unknowns instead of ndof (2Nh+1) + 2.  The derivatives in omega and xi are
    exact (``dD = -D dG D``, ``dG = -(A^-1 B^T)^T dA (A^-1 B^T)``: A is complex symmetric).
    The linear solves are dense up to ``DENSE_SOLVE`` DOFs, sparse LU beyond."""

    condensed = True

    def __init__(self, epmc: "EPMCResidual"):
        res = epmc.residual
        if not getattr(res, "local_contacts", False):
            raise ValueError("condensation needs a residual with contacts, jacobian='kernel' "
                             "and no cubic springs (the nonlinearity local to the contacts)")
        self.full = epmc
        self.residual, self.system, self.layout = res, epmc.system, epmc.layout
        self.norm, self.norm_dofs, self.W = epmc.norm, epmc.norm_dofs, epmc.W
        sysm, lay = self.system, self.layout
        mats = [sysm.K, sysm.C, sysm.M] + [m for t in sysm.harmonic_terms for m in t[:2]]
        for A in mats:
            A = sp.csr_matrix(A)
            if abs(A - A.T).max() > 1e-12 * max(abs(A).max(), 1e-300):
                raise ValueError("condensation needs symmetric K, C, M (and harmonic_terms): "
                                 "its derivatives use A_h^T = A_h; use condense=False")
        self.B = sysm.contact_matrix().toarray()
        self.nc = self.B.shape[0]
        rank = np.linalg.matrix_rank(self.B)
        if rank < self.nc:
            raise ValueError(f"the {self.nc} contact coordinates are linearly dependent (rank "
                             f"{rank}): condensation needs independent coordinates (e.g. "
                             "the inclined 2D joint's u and v are both multiples of one "
                             "relative displacement); use condense=False")
        ncoef = lay.ncoef
        self.nx = self.nc * ncoef
        self.ny = self.nx + 2
        self.h0 = np.tile(np.asarray(lay.harmonic_of_coef) == 0, self.nc)
        self.h0_full = epmc.h0
        self.hs = [h for h in lay.harmonics]
        self.cols = {h: lay.columns(h) for h in self.hs}
        offs = np.cumsum((0,) + sysm.contact_ncoords) * ncoef
        self._blocks = list(zip(offs[:-1], offs[1:]))
        self._mats = self._harmonic_matrices()
        self._key, self._lin = None, None

    @property
    def ref_dof(self):
        return self.full.ref_dof

    @property
    def shape_scale(self) -> float:
        return self.full.shape_scale

    def scale(self, a) -> np.ndarray:
        return np.where(self.h0, 1.0, float(a))

    def _harmonic_matrices(self):
        """(K_h, C_h) of every harmonic (harmonic_terms included) and M, dense or sparse."""
        sysm = self.system
        dense = sysm.ndof <= DENSE_SOLVE
        conv = (lambda A: sp.csr_matrix(A).toarray()) if dense else \
            (lambda A: sp.csc_matrix(A, dtype=complex))
        out = {}
        for h in self.hs:
            K = sp.csr_matrix(sysm.K) + sum(t[2](h) * sp.csr_matrix(t[0])
                                            for t in sysm.harmonic_terms)
            C = sp.csr_matrix(sysm.C) + sum(t[2](h) * sp.csr_matrix(t[1])
                                            for t in sysm.harmonic_terms)
            out[h] = (conv(K), conv(C))
        return out, conv(sp.csr_matrix(sysm.M)), dense

    def _linear(self, w, xi, p):
        """Per harmonic: (HBt = A^-1 B^T, D, dD/dw, dD/dxi, solve with A), and z, cached for
        the last (w, xi, p)."""
        key = (float(w), float(xi), p.tobytes())
        if key == self._key:
            return self._lin
        import scipy.linalg as sla
        import scipy.sparse.linalg as spla
        mats, M, dense = self._mats
        BT = self.B.T
        per = {}
        for h in self.hs:
            K, C = mats[h]
            s_ = 1j * h * w
            A = K + s_ * (C - xi * M) + s_ * s_ * M if h else K
            if dense:
                lu = sla.lu_factor(A, check_finite=False)
                solve = lambda b, lu=lu: sla.lu_solve(lu, b, check_finite=False)   # noqa: E731
            else:
                f = spla.splu(sp.csc_matrix(A))
                solve = f.solve
            HBt = solve(BT.astype(A.dtype))
            G = self.B @ HBt
            D = np.linalg.inv(G)
            if h:
                dA_w = 1j * h * (C - xi * M) + 2 * s_ * 1j * h * M
                dA_xi = -s_ * M
                Gw = -HBt.T @ (dA_w @ HBt)
                Gxi = -HBt.T @ (dA_xi @ HBt)
                per[h] = (HBt, D, -D @ Gw @ D, -D @ Gxi @ D, solve, dA_w, dA_xi)
            else:
                per[h] = (HBt, D, None, None, solve, None, None)
        fs = self._static_load(p)
        x0 = per[0][4](fs) if (0 in per and np.any(fs)) else np.zeros(self.system.ndof)
        z0 = self.B @ x0 if 0 in per else np.zeros(self.nc)
        self._key, self._lin = key, (per, x0, z0)
        return self._lin

    def _static_load(self, p):
        Fe = self.residual.excitation(p)
        n, ncoef = self.system.ndof, self.layout.ncoef
        if 0 not in self.hs:
            return np.zeros(n)
        return Fe.reshape(n, ncoef)[:, self.cols[0][0]]

    def _real(self, per, which):
        """The real (nz, nz) matrix in the Z layout of the complex per-harmonic D (which=1),
        dD/dw (2) or dD/dxi (3)."""
        ncoef = self.layout.ncoef
        out = np.zeros((self.nc, ncoef, self.nc, ncoef))
        for h in self.hs:
            Dh = per[h][which]
            if Dh is None:
                continue
            if h == 0:
                c0 = self.cols[0][0]
                out[:, c0, :, c0] = Dh.real
                continue
            c, s_ = self.cols[h]
            P, Q = Dh.real, Dh.imag
            out[:, c, :, c] = P
            out[:, c, :, s_] = Q
            out[:, s_, :, c] = -Q
            out[:, s_, :, s_] = P
        return out.reshape(self.nx, self.nx)

    def _forces(self, Z, p):
        F, dF = self.residual.contact_forces(Z.reshape(self.nc, -1), p)
        J = np.zeros((self.nx, self.nx))
        blocks = dF if isinstance(dF, list) else list(dF)
        for (lo, hi), b in zip(self._blocks, blocks):
            J[lo:hi, lo:hi] = b
        return F, J

    def evaluate(self, y, a, p):
        """``(E, J, dE/dln a)`` as :meth:`EPMCResidual.evaluate` (J dense)."""
        nx, ncoef = self.nx, self.layout.ncoef
        v, w, xi = y[:nx], float(y[nx]), float(y[nx + 1])
        sc = self.scale(a)
        Z = sc * v
        per, x0, z0 = self._linear(w, xi, p)
        F, dF = self._forces(Z, p)
        D, Dw, Dxi = (self._real(per, k) for k in (1, 2, 3))
        zfull = np.zeros((self.nc, ncoef))
        if 0 in self.hs:
            zfull[:, self.cols[0][0]] = z0
        zfull = zfull.ravel()
        Rc = F.ravel() + D @ (Z - zfull)
        E1 = Rc / sc
        Jz = dF + D
        g = ~self.h0
        J11 = Jz * (sc[None, :] / sc[:, None])
        dE1 = (Jz @ (Z * g)) / sc - E1 * g
        # the recovered harmonic 1 and its derivatives
        c1, s1 = self.cols[1]
        HBt1, _, _, _, solve1, dA_w, dA_xi = per[1]
        F1c = F[:, c1] - 1j * F[:, s1]
        X1 = -HBt1 @ F1c
        dF3 = dF.reshape(self.nc, ncoef, nx)
        dX1_dZ = -HBt1 @ (dF3[:, c1, :] - 1j * dF3[:, s1, :])
        dX1_w = -solve1(dA_w @ X1)
        dX1_xi = -solve1(dA_xi @ X1)
        dX1_lna = dX1_dZ @ (Z * g)
        W = self.W
        WX1 = W @ X1
        nrm = float(np.real(np.vdot(X1, WX1)))
        E2 = nrm / a ** 2 - 1.0
        ref = self.ref_dof
        E3 = -X1[ref].imag / a
        E = np.concatenate([E1, [E2, E3]])
        J = np.zeros((self.ny, self.ny))
        J[:nx, :nx] = J11
        J[:nx, nx] = (Dw @ Z) / sc
        J[:nx, nx + 1] = (Dxi @ Z) / sc
        d2 = lambda dX: 2 * np.real(np.conj(WX1) @ dX) / a ** 2          # noqa: E731
        J[nx, :nx] = d2(dX1_dZ) * sc
        J[nx, nx], J[nx, nx + 1] = d2(dX1_w), d2(dX1_xi)
        J[nx + 1, :nx] = -dX1_dZ[ref].imag / a * sc
        J[nx + 1, nx], J[nx + 1, nx + 1] = -dX1_w[ref].imag / a, -dX1_xi[ref].imag / a
        dE = np.concatenate([dE1, [d2(dX1_lna) - 2 * nrm / a ** 2,
                                   -dX1_lna[ref].imag / a - E3]])
        return E, J, dE

    def force_scale(self, y, a, p) -> float:
        """``||D Z|| / a``: the size of E1's terms."""
        per = self._linear(float(y[self.nx]), float(y[self.nx + 1]), p)[0]
        Z = self.scale(a) * y[:self.nx]
        return max(float(np.linalg.norm(self._real(per, 1) @ Z / self.scale(a))), 1e-300)

    def full_X(self, y, a, p) -> np.ndarray:
        """The recovered full coefficients ``X_h = A_h^-1 (Fs_h - B^T F_h(Z))`` (DOF-major)."""
        nx, lay = self.nx, self.layout
        Z = self.scale(a) * y[:nx]
        per, x0, _ = self._linear(float(y[nx]), float(y[nx + 1]), p)
        F, _ = self.residual.contact_forces(Z.reshape(self.nc, -1), p)
        X = np.zeros((self.system.ndof, lay.ncoef))
        for h in self.hs:
            HBt = per[h][0]
            if h == 0:
                c0 = self.cols[0][0]
                X[:, c0] = x0 - (HBt @ F[:, c0]).real
                continue
            c, s_ = self.cols[h]
            xh = -HBt @ (F[:, c] - 1j * F[:, s_])
            X[:, c], X[:, s_] = xh.real, -xh.imag
        return X.ravel()

    def start(self, p, mode=0, near_hz=None):
        """The full EPMC's linear start, condensed (Z = B X)."""
        y, info = self.full.linear_start(p, mode, near_hz)
        X = self.full.X(y[:self.full.nx], 1.0)
        Z = (self.B @ X.reshape(self.system.ndof, -1)).ravel()
        return np.concatenate([Z, y[-2:]]), info

    def check_autonomous(self, p):
        self.full.check_autonomous(p)


DOUBLE_MODE_RTOL = 1e-8
"""Stuck linear modes this close (relative) are one multiple mode: no isolated start."""

CONDENSE_MIN_DOF = 1000
"""``backbone(condense="auto")`` condenses only above this many DOFs: below it the full
equations are faster (measured, Nh 7: the Table 1 sector 0.16 s full against 0.86 s condensed,
the mistuned 120-DOF disk 2.2 s against 8.9 s; the per-harmonic complex solves of the
condensation cost more than the sparse LU of the full Jacobian at this size)."""

CONDENSE_MAX = 1500
"""``backbone(condense="auto")`` condenses up to this many contact unknowns (dense Newton)."""

DENSE_SOLVE = 2000
""":class:`CondensedEPMC` solves the per-harmonic linear systems densely up to this many DOFs."""


# -- the backbone ------------------------------------------------------------------------------
@dataclass
class BackboneOptions:
    """Options of :func:`backbone` (steps in ln a)."""

    tol: float = 1e-10
    """Newton tolerance: ``||E1|| <= tol ||K-part of E1||`` and the normalisations to ``tol``."""
    max_newton: int = 20
    """Most Newton iterations per point."""
    ds: float | None = None
    """First step in ln a (default the range / 40)."""
    ds_min: float | None = None
    """Smallest step (default the range * 1e-5)."""
    ds_max: float | None = None
    """Largest step (default the range / 20: at least 20 points)."""
    max_points: int = 2000
    max_dxi: float = 0.1
    """Largest relative change of xi in one step (resolution of the damping curve; an
    absolute one below the damping ratio ``ZETA_FLOOR``)."""
    max_domega: float = 0.1
    """Largest change of omega in one step, as a fraction of the stuck-to-free gap."""

    def __post_init__(self):
        check_real("tol", self.tol, lo=0, lo_open=True, hi=1e-2)
        check_int("max_newton", self.max_newton, lo=1, hi=1000)
        check_int("max_points", self.max_points, lo=2)
        check_real("max_dxi", self.max_dxi, lo=0, lo_open=True)
        check_real("max_domega", self.max_domega, lo=0, lo_open=True)
        for name in ("ds", "ds_min", "ds_max"):
            v = getattr(self, name)
            if v is not None:
                check_real(name, v, lo=0, lo_open=True)


@dataclass
class Backbone:
    """A traced nonlinear mode: one row per amplitude (increasing)."""

    a: np.ndarray
    """(n,) amplitude in the norm's units (modal: m kg^0.5; a DOF or group: m)."""
    omega: np.ndarray
    """(n,) frequency, rad/s."""
    xi: np.ndarray
    """(n,) the EPMC's artificial damping coefficient, 1/s."""
    X: np.ndarray
    """(n, nx) full harmonic coefficients (DOF-major)."""
    p: np.ndarray
    """The parameter vector (the excitation zeroed)."""
    status: str
    message: str
    norm: object = "modal"
    f_bonded_hz: float = float("nan")
    """The stuck linear mode's frequency (the small-amplitude limit)."""
    f_free_hz: float = float("nan")
    """The frictionless linear mode's frequency (the slipping limit of a Jenkins contact)."""
    records: dict = field(default_factory=dict)
    """name -> array with one leading row per point (e.g. ``tip_amp_m``: max over time)."""
    newton_iterations: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=int))
    counters: dict = field(default_factory=dict)
    meta: dict = field(default_factory=dict)
    h0: np.ndarray | None = None
    """True on the static coefficients of X (those not scaled by a)."""
    tangent: np.ndarray | None = None
    """(n, 2) the exact derivatives d omega / d ln a and d xi / d ln a at each point (from
    the converged Jacobian; NaN where not computed), for :meth:`at`."""
    tangent_u: np.ndarray | None = None
    """(n, nx) d u / d ln a of the normalised shapes (the full equations only, else None)."""

    def __post_init__(self):
        if self.status not in STATUSES:
            raise ValueError(f"status = {self.status!r} is not allowed; allowed {STATUSES}")

    @property
    def success(self) -> bool:
        """True if the backbone reached ``amax``."""
        return self.status == "complete"

    @property
    def zeta(self) -> np.ndarray:
        """(n,) modal damping ratio ``xi / (2 omega)``."""
        return self.xi / (2 * self.omega)

    @property
    def freq_hz(self) -> np.ndarray:
        return self.omega / (2 * np.pi)

    @property
    def n_points(self) -> int:
        return int(self.a.size)

    def __len__(self):
        return self.n_points

    @property
    def u(self) -> np.ndarray:
        """(n, nx) normalised shapes ``X / sc(a)``."""
        sc = np.where(self.h0[None, :], 1.0, self.a[:, None])
        return self.X / sc

    def at(self, a) -> dict:
        """omega, freq_hz, xi, zeta and X at amplitude(s) ``a`` inside the traced range,
        interpolated in ln a: piecewise cubic Hermite on the exact tangents of every point
        (:attr:`tangent`, :attr:`tangent_u`), else shape-preserving PCHIP (also with fewer
        than 2 tangents).  Between points the error is that of the curve's smoothness: small
        where it is smooth (the Table 1 disk, Nh 7: < 1e-4 in xi against a re-solved point
        while stuck), larger in the one interval holding the stick-slip onset of a Jenkins
        contact, where xi has a kink (up to a few %): re-solve there (``backbone`` between
        two points) when that interval matters."""
        from scipy.interpolate import PchipInterpolator
        from .continuation import hermite
        a_arr = np.atleast_1d(np.asarray(a, dtype=float))
        if self.n_points < 2:
            raise ValueError("the backbone has fewer than 2 points")
        lo, hi = float(self.a[0]), float(self.a[-1])
        if np.any(~np.isfinite(a_arr)) or a_arr.min() < lo * (1 - 1e-12) or \
                a_arr.max() > hi * (1 + 1e-12):
            raise ValueError(f"a = {a_arr.min():g}..{a_arr.max():g} is out of range; allowed "
                             f"[{lo:g}, {hi:g}] (the traced amplitudes)")
        s = np.log(self.a)
        t = np.log(np.clip(a_arr, lo, hi))
        i = np.clip(np.searchsorted(s, t, side="right") - 1, 0, s.size - 2)
        hseg = s[i + 1] - s[i]
        off = (t - s[i])[:, None]

        def interp(v, dv):
            v2 = v.reshape(v.shape[0], -1)
            if dv is None or not np.all(np.isfinite(dv)):
                return PchipInterpolator(s, v2, axis=0)(t)
            d2 = dv.reshape(v2.shape)
            return hermite(v2[i], v2[i + 1], d2[i], d2[i + 1], hseg[:, None], off)

        tg = self.tangent
        w = interp(self.omega, None if tg is None else tg[:, 0])[:, 0]
        xi = interp(self.xi, None if tg is None else tg[:, 1])[:, 0]
        u = interp(self.u, self.tangent_u)
        X = u * np.where(self.h0[None, :], 1.0, a_arr[:, None])
        out = {"a": a_arr, "omega": w, "freq_hz": w / (2 * np.pi), "xi": xi,
               "zeta": xi / (2 * w), "X": X}
        if np.ndim(a) == 0:
            out = {k: v[0] for k, v in out.items()}
        return out

    def __repr__(self):
        return (f"Backbone({self.n_points} points, a {self.a[0]:.3g}..{self.a[-1]:.3g}, "
                f"{self.freq_hz[-1] if self.n_points else float('nan'):.6g} Hz at the end, "
                f"status={self.status!r})") if self.n_points else \
            f"Backbone(0 points, status={self.status!r}: {self.message})"

    def as_dict(self) -> dict:
        """JSON-ready summary: the curves (no X), the limits, status, counters, meta."""
        recs = self._scalar_records()
        return jsonable({"status": self.status, "success": self.success,
                         "message": self.message, "norm": self.norm, "a": self.a,
                         "freq_hz": self.freq_hz, "omega": self.omega, "xi": self.xi,
                         "zeta": self.zeta, "f_bonded_hz": self.f_bonded_hz,
                         "f_free_hz": self.f_free_hz, "records": recs,
                         "newton_iterations": self.newton_iterations,
                         "counters": self.counters, "meta": self.meta})

    def csv_columns(self) -> dict:
        cols = {"a": self.a, "freq_hz": self.freq_hz, "omega": self.omega, "xi": self.xi,
                "zeta": self.zeta}
        cols.update(self._scalar_records())
        return cols

    def _scalar_records(self) -> dict:
        """The scalar records, and the columns of a record with named columns (e.g.
        ``contact0_status`` as ``contact0_status_stick``, ``_slip``, ``_open``)."""
        names = self.meta.get("record_columns", {})
        out = {}
        for k, v in self.records.items():
            v = np.asarray(v)
            if v.ndim == 1:
                out[k] = v
            elif v.ndim == 2 and names.get(k) and len(names[k]) == v.shape[1]:
                for j, c in enumerate(names[k]):
                    out[f"{k}_{c}"] = v[:, j]
        return out

    def to_csv(self, path):
        """Write the scalar columns (a, freq_hz, omega, xi, zeta, scalar records)."""
        from ._io import atomic_write
        cols = self.csv_columns()
        lines = [",".join(cols)]
        for i in range(self.n_points):
            lines.append(",".join(repr(float(c[i])) for c in cols.values()))
        atomic_write(path, "\n".join(lines) + "\n")

    def save(self, path):
        """Save to ``.npz`` at exactly ``path``: arrays, records and a JSON header."""
        arrays = {f"rec__{k}": np.asarray(v) for k, v in self.records.items()}
        head = {"format": "casadi_hbm.Backbone", "version": 1, "status": self.status,
                "message": self.message, "norm": self.norm, "f_bonded_hz": self.f_bonded_hz,
                "f_free_hz": self.f_free_hz, "counters": self.counters, "meta": self.meta,
                "saved_utc": utc_now(), "saved_by": versions()}
        with atomic_path(path) as tmp, open(tmp, "wb") as fh:
            extra = {k: v for k, v in (("tangent", self.tangent),
                                       ("tangent_u", self.tangent_u)) if v is not None}
            np.savez_compressed(fh, a=self.a, omega=self.omega, xi=self.xi, X=self.X, p=self.p,
                                h0=self.h0, newton_iterations=self.newton_iterations,
                                header=np.array(to_json(head)), **extra, **arrays)

    @classmethod
    def load(cls, path) -> "Backbone":
        import json
        with np.load(path, allow_pickle=False) as z:
            head = json.loads(str(z["header"]))
            if head.get("format") != "casadi_hbm.Backbone":
                raise ValueError(f"{path} is not a casadi_hbm backbone file")
            recs = {k[5:]: z[k] for k in z.files if k.startswith("rec__")}
            return cls(a=z["a"], omega=z["omega"], xi=z["xi"], X=z["X"], p=z["p"],
                       status=head["status"], message=head["message"], norm=head["norm"],
                       f_bonded_hz=head["f_bonded_hz"], f_free_hz=head["f_free_hz"],
                       records=recs, newton_iterations=z["newton_iterations"],
                       counters=head["counters"], meta=head["meta"], h0=z["h0"],
                       tangent=z["tangent"] if "tangent" in z.files else None,
                       tangent_u=z["tangent_u"] if "tangent_u" in z.files else None)


def backbone_records(residual) -> list:
    """The default records of a backbone: those of a trace
    (:func:`~casadi_hbm.records.default_records`: the response measure, the hysteresis of
    contact 0) and, if contact 0's law reports its status, its stick / slip / open fractions
    of the period (:func:`~casadi_hbm.records.contact_status`)."""
    from .laws import get_law, reports_status
    from .records import contact_status, default_records
    recs = list(default_records(residual))
    sysm = residual.system
    if sysm.contacts and reports_status(get_law(sysm.contacts[0].law)):
        recs.append(contact_status(residual, 0))
    return recs


class BackboneInterrupted(KeyboardInterrupt):
    """Ctrl-C during :func:`backbone`: ``.backbone`` holds the points traced so far (status
    ``interrupted``)."""

    def __init__(self, backbone):
        super().__init__("backbone interrupted")
        self.backbone = backbone


def _newton(epmc, y, a, p, opt, counters):
    """Newton on the EPMC equations at amplitude a: ``(y, iterations, tangent)`` with the
    tangent dy/dln a at the solution (from its Jacobian), or ``(None, iterations, None)``.
    Converged when ``||E1|| <= tol force_scale`` and the normalisations hold to ``10 tol``
    (the phase relative to the shape's scale)."""
    nx = epmc.nx
    ref = epmc.force_scale(y, a, p)
    for it in range(opt.max_newton + 1):
        with np.errstate(all="ignore"):       # a diverging iterate is caught just below
            E, J, dE = epmc.evaluate(y, a, p)
        counters["evaluations"] += 1
        if not np.all(np.isfinite(E)):
            return None, it, None
        if it > 0 and (np.linalg.norm(E[:nx]) <= opt.tol * ref and abs(E[nx]) <= opt.tol * 10
                       and abs(E[nx + 1]) <= opt.tol * 10 * epmc.shape_scale):
            t = lin_solve(J, -dE)
            return y, it, t if t is not None and np.all(np.isfinite(t)) else None
        if it == opt.max_newton:
            break
        dy = lin_solve(J, -E)
        if dy is None or not np.all(np.isfinite(dy)):
            return None, it + 1, None
        y = y + dy
    return None, opt.max_newton, None


def backbone(residual, p, amin, amax, *, mode=0, near_hz=None, norm="modal", records=None,
             options: BackboneOptions | None = None, progress=False,
             condense=False) -> Backbone:
    """The backbone of one nonlinear mode from amplitude ``amin`` to ``amax`` (the norm's
    units, :class:`EPMCResidual`) by continuation in ln a, started from the stuck linear mode
    ``mode`` of harmonic 1 (ascending frequency; or the one nearest ``near_hz``).

    ``residual``: an :class:`~casadi_hbm.HBMResidual` (compiled or not, any contact law; for a
    tuned disk the cyclic sector of engine order k gives the nodal-diameter-k travelling-wave
    mode).  ``p``: its parameter vector with the excitation zero (``ValueError`` otherwise).
    ``records``: Record objects evaluated per point (default :func:`backbone_records`).
    ``condense``: solve the condensed equations (:class:`CondensedEPMC`, the same backbone;
    ``"auto"``: above ``CONDENSE_MIN_DOF`` DOFs, when the contact coordinates are independent,
    at most a quarter of the unknowns and at most ``CONDENSE_MAX``).
    Step control on the Newton iterations; a failure ends the backbone with what it has
    (status ``failed``, the message says where); Ctrl-C raises
    :class:`BackboneInterrupted` carrying it."""
    t0 = time.perf_counter()
    opt = options or BackboneOptions()
    if not isinstance(opt, BackboneOptions):
        raise ValueError("options must be a casadi_hbm.nma.BackboneOptions")
    amin = check_real("amin", amin, lo=0, lo_open=True)
    amax = check_real("amax", amax, lo=amin, lo_open=True, hint="need amax > amin")
    if condense not in (True, False, "auto"):
        raise ValueError(f"condense = {condense!r} is not allowed; allowed True, False or "
                         "'auto'")
    epmc = residual if isinstance(residual, (EPMCResidual, CondensedEPMC)) else \
        EPMCResidual(residual, norm)
    if condense and not epmc.condensed:
        res0 = epmc.residual
        nz = res0.system.n_coords * res0.layout.ncoef
        if condense is True or (getattr(res0, "local_contacts", False)
                                and res0.system.ndof > CONDENSE_MIN_DOF
                                and 4 * nz <= res0.nx and nz <= CONDENSE_MAX
                                and np.linalg.matrix_rank(
                                    res0.system.contact_matrix().toarray()) == nz
                                // res0.layout.ncoef):
            epmc = CondensedEPMC(epmc)
    full = epmc.residual
    p = check_array("p", p, shape=(len(epmc.system.params),))
    epmc.system.check_params(epmc.system.param_dict(p))
    epmc.check_autonomous(p)
    if records is None:
        records = backbone_records(full)
    bound, _ = bind_records(full, records)
    y, info = epmc.start(p, mode, near_hz)
    w_gap = 2 * np.pi * max(abs(info["f_bonded_hz"] - info["f_free_hz"]),
                            1e-6 * info["f_bonded_hz"])
    s0, s1 = np.log(amin), np.log(amax)
    span = s1 - s0
    ds = opt.ds or span / 40
    ds_min = opt.ds_min or span * 1e-5
    ds_max = opt.ds_max or span / 20
    ds = min(ds, ds_max)
    counters = {"points": 0, "newton_iterations": 0, "evaluations": 0, "failed_steps": 0}
    pts, its_all = [], []       # pts: (s, y, tangent) in the current equations' unknowns
    acc = []                    # per point: (a, X full, omega, xi, d(omega, xi)/ds, du/ds)
    status, message = "failed", ""
    col_names = {r.name: list(r.columns) for r in bound if getattr(r, "columns", None)}

    def accept(sv, yv, tv):
        a = float(np.exp(sv))
        X = epmc.full_X(yv, a, p)
        nx = epmc.nx
        dwx = tv[nx:nx + 2].copy() if tv is not None else np.full(2, np.nan)
        du = tv[:nx].copy() if tv is not None and not epmc.condensed else None
        acc.append((a, X, yv[nx], yv[nx + 1], dwx, du))

    def make(status, message):
        n = len(acc)
        a = np.array([q[0] for q in acc]) if n else np.zeros(0)
        X = np.array([q[1] for q in acc]) if n else np.zeros((0, full.nx))
        w = np.array([q[2] for q in acc], dtype=float)
        xi = np.array([q[3] for q in acc], dtype=float)
        recs = {}
        for r in bound:
            vals = [r(X[k], w[k], p) for k in range(n)]
            recs[r.name] = np.array(vals) if n else np.zeros(0)
        counters["points"] = n
        counters["wall_s"] = time.perf_counter() - t0
        lay = epmc.layout
        meta = {"nh": lay.nh, "nt": lay.nt, "harmonics": list(lay.harmonics),
                "system": epmc.system.name, "norm": epmc.norm, "ref_dof": epmc.ref_dof,
                "mode": info["mode"], "p": epmc.system.param_dict(p), "tol": opt.tol,
                "amin": amin, "amax": amax, "compiled": bool(getattr(full, "compiled", False)),
                "condensed": condensed_used, "record_columns": col_names,
                "versions": versions(), "timestamp_utc": utc_now()}
        du = [q[5] for q in acc]
        return Backbone(a=a, omega=w, xi=xi, X=X, p=p.copy(), status=status, message=message,
                        norm=epmc.norm, f_bonded_hz=info["f_bonded_hz"],
                        f_free_hz=info["f_free_hz"], records=recs,
                        newton_iterations=np.array(its_all, dtype=int),
                        counters=dict(counters), meta=meta, h0=epmc.h0_full.copy(),
                        tangent=np.array([q[4] for q in acc]) if n else np.zeros((0, 2)),
                        tangent_u=np.array(du) if n and all(d is not None for d in du)
                        else None)

    condensed_used = bool(epmc.condensed)
    try:
        yc, its, tc = _newton(epmc, y, amin, p, opt, counters)
        counters["newton_iterations"] += its
        if yc is None:
            return make("failed", f"Newton failed at the start amplitude a = {amin:g} from the "
                                  f"stuck linear mode ({info['f_bonded_hz']:.6g} Hz)")
        pts.append((s0, yc, tc))
        accept(s0, yc, tc)
        its_all.append(its)
        s = s0
        while s < s1 - 1e-12 * abs(span):
            if len(acc) >= opt.max_points:
                return make("failed", f"max_points = {opt.max_points} reached at a = "
                                      f"{np.exp(s):g}")
            h = min(ds, s1 - s)
            sb, yb, tb = pts[-1]
            if tb is not None:          # tangent predictor in ln a
                yp = yb + h * tb
            elif len(pts) >= 2:         # secant
                sa, ya = pts[-2][:2]
                yp = yb + (yb - ya) * (h / (sb - sa))
            else:
                yp = yb.copy()
            yn, its, tn = _newton(epmc, yp, np.exp(s + h), p, opt, counters)
            counters["newton_iterations"] += its
            if yn is None:
                counters["failed_steps"] += 1
                ds = h / 2
                if ds < ds_min and epmc.condensed:
                    # near the frictionless limit A_1(w, xi) of the condensation tends to a
                    # singular matrix: go on with the full equations from the last point
                    ab = float(np.exp(sb))
                    epmc = epmc.full
                    yf = np.concatenate([epmc.u(acc[-1][1], ab), yb[-2:]])
                    pts = [(sb, yf, None)]
                    ds = max(h, 4 * ds_min)
                    counters["switched_to_full_at_a"] = ab
                    continue
                if ds < ds_min:
                    return make("failed", f"the step in ln a fell below {ds_min:.3g} at a = "
                                          f"{np.exp(s):g} ({yb[epmc.nx] / 2 / np.pi:.6g}"
                                          " Hz): no converged point beyond it")
                continue
            xi_s = max(abs(yb[epmc.nx + 1]), abs(yn[epmc.nx + 1]),
                       2 * yb[epmc.nx] * ZETA_FLOOR)
            dxi = abs(yn[epmc.nx + 1] - yb[epmc.nx + 1]) / xi_s
            dw = abs(yn[epmc.nx] - yb[epmc.nx]) / w_gap
            if max(dxi / opt.max_dxi, dw / opt.max_domega) > 1.0 and h > 2 * ds_min:
                ds = h / 2              # resolve the curve: too large a change in one step
                continue
            s = s + h
            pts.append((s, yn, tn))
            pts = pts[-2:]
            accept(s, yn, tn)
            its_all.append(its)
            if progress:
                print(f"\rbackbone: {len(acc)} points, a = {np.exp(s):.3g}", end="",
                      file=sys.stderr, flush=True)
            smooth = max(dxi / opt.max_dxi, dw / opt.max_domega) < 0.5
            ds = min(ds_max, h * (1.5 if its <= 4 and smooth else 1.0 if its <= 8 else 0.6))
        status, message = "complete", f"reached amax = {amax:g}"
    except KeyboardInterrupt:
        raise BackboneInterrupted(make("interrupted", "interrupted by the user at a = "
                                       f"{acc[-1][0] if acc else amin:g}")) from None
    finally:
        if progress:
            print("", file=sys.stderr, flush=True)
    return make(status, message)


# -- the truncation error of a backbone ---------------------------------------------------------
@dataclass(frozen=True)
class BackboneTruncation:
    """The harmonic-truncation error of a backbone at a few amplitudes
    (:func:`backbone_truncation`): the retained set's frequency and damping ratio against a
    reference set's, re-solved at the same amplitude."""

    a: np.ndarray
    """The amplitudes of the estimate."""
    freq_rel_err: np.ndarray
    """f(retained) / f(reference) - 1 per amplitude (NaN where the reference did not converge)."""
    zeta_rel_err: np.ndarray
    """zeta(retained) / zeta(reference) - 1 per amplitude."""
    harmonic: tuple
    """Per amplitude, the neglected harmonic with the largest contact-coordinate amplitude in
    the reference solution (None if not converged)."""
    harmonics: tuple
    reference: tuple
    reference_nt: int
    capped: bool
    """The physics rule (truncation.reference_harmonics) asked for more than the cap."""
    wall_s: float

    @property
    def max_abs_zeta_err(self) -> float:
        return float(np.nanmax(np.abs(self.zeta_rel_err))) if self.a.size else float("nan")

    @property
    def max_abs_freq_err(self) -> float:
        return float(np.nanmax(np.abs(self.freq_rel_err))) if self.a.size else float("nan")

    def as_dict(self) -> dict:
        return jsonable({"a": self.a, "freq_rel_err": self.freq_rel_err,
                         "zeta_rel_err": self.zeta_rel_err, "harmonic": list(self.harmonic),
                         "harmonics": list(self.harmonics), "reference": list(self.reference),
                         "reference_nt": self.reference_nt, "capped": self.capped,
                         "max_abs_freq_err": self.max_abs_freq_err,
                         "max_abs_zeta_err": self.max_abs_zeta_err, "wall_s": self.wall_s})


def backbone_truncation(bb: Backbone, residual, amplitudes=None, *, reference=None,
                        nt_multiple=1, cap=None) -> BackboneTruncation:
    """Estimate the truncation error of the backbone ``bb`` traced on ``residual``: at each
    amplitude (default: the amplitude of the largest damping ratio, a decade either side and
    the largest amplitude, within the traced range), the EPMC is re-solved with a reference set of harmonics (default
    the set of :func:`casadi_hbm.truncation.reference_harmonics` for the backbone's frequency:
    up to the highest bonded natural frequency with a margin, built as ``HBMResidual(system,
    nh_ref, auto_nt(nh_ref, nt_multiple))``), from the backbone's point padded with zeros
    (or, if Newton fails from there, by a backbone of the reference set from the stuck
    limit), and the relative differences of frequency and damping ratio are reported."""
    from .harmonics import auto_nt, transfer
    from .residual import HBMResidual
    from .truncation import NH_REFERENCE_CAP, dominant_harmonic, reference_harmonics
    t0 = time.perf_counter()
    if not isinstance(bb, Backbone) or bb.n_points < 2:
        raise ValueError("bb must be a casadi_hbm.Backbone with at least 2 points")
    system = residual.system
    lay = residual.layout
    if amplitudes is None:
        k = int(np.argmax(bb.zeta))
        cand = np.r_[bb.a[k] * np.array([0.1, 1.0, 10.0]), bb.a[-1]]
        amplitudes = np.unique(cand[(cand >= bb.a[0]) & (cand <= bb.a[-1])])
    amps = np.atleast_1d(np.asarray(amplitudes, dtype=float))
    capped = False
    if reference is None:
        nh_ref, capped, _ = reference_harmonics(system, bb.p, float(np.median(bb.freq_hz)),
                                                lay.nh, cap or NH_REFERENCE_CAP)
        if nh_ref <= lay.nh:
            raise ValueError(f"the reference set would have Nh = {nh_ref}, not more than the "
                             f"backbone's {lay.nh}: pass reference= a richer residual")
        reference = HBMResidual(system, nh=nh_ref, nt=auto_nt(nh_ref, nt_multiple))
    if reference.layout.nh <= lay.nh:
        raise ValueError("reference must have more harmonics than the backbone's residual")
    norm = bb.norm
    ep = EPMCResidual(reference, norm, ref_dof=bb.meta.get("ref_dof"))
    opt = BackboneOptions(tol=bb.meta.get("tol", 1e-10), max_newton=30)
    counters = {"evaluations": 0}
    fe, ze, hs = [], [], []
    own = EPMCResidual(residual, norm, ref_dof=bb.meta.get("ref_dof"))
    big = system.ndof > MODES_DENSE_LIMIT
    for a in amps:
        pt = bb.at(float(a))
        # the retained set's own solution at a (re-solved: between the backbone's points
        # at() interpolates, and that error is not truncation)
        y, _, _ = _newton(own, np.concatenate([own.u(pt["X"], a), [pt["omega"], pt["xi"]]]),
                          float(a), bb.p, opt, counters)
        if y is not None:
            pt = {"X": own.X(y[:own.nx], a), "omega": y[own.nx], "xi": y[own.nx + 1]}
        X = transfer(pt["X"], lay, reference.layout)
        y0 = np.concatenate([ep.u(X, a), [pt["omega"], pt["xi"]]])
        y, _, _ = _newton(ep, y0, float(a), bb.p, opt, counters)
        if y is None and a > bb.a[0]:       # trace the reference from the stuck limit instead
            ref_bb = backbone(ep, bb.p, float(bb.a[0]), float(a), records=[],
                              mode=bb.meta.get("mode", 0),
                              near_hz=bb.f_bonded_hz if big else None)
            if ref_bb.success:
                y = np.concatenate([ep.u(ref_bb.X[-1], a), [ref_bb.omega[-1], ref_bb.xi[-1]]])
        if y is None:
            fe.append(np.nan), ze.append(np.nan), hs.append(None)
            continue
        w, xi = y[ep.nx], y[ep.nx + 1]
        fe.append(pt["omega"] / w - 1.0)
        ze.append((pt["xi"] / pt["omega"]) / (xi / w) - 1.0)
        hs.append(dominant_harmonic(reference, ep.X(y[:ep.nx], a), lay.harmonics))
    return BackboneTruncation(amps, np.array(fe), np.array(ze), tuple(hs), lay.harmonics,
                              reference.layout.harmonics, reference.layout.nt, bool(capped),
                              time.perf_counter() - t0)
