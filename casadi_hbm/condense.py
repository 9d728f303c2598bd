"""Exact condensation of the HBM residual onto the contact coordinates (MODEL.md).

The friction forces depend only on the relative coordinates ``Z = Bh X`` (``r_c = b_c . x``
per contact, all 2Nh+1 coefficients).  The linear part ``A(w) X + Bh^T F(Z) = Fe`` is block
diagonal by harmonic, so per harmonic h (the (c, s) pair of every DOF, a real 2n x 2n block)

    X_h = A_h^-1 (Fe_h - B_h^T F_h),        Z_h = B_h X_h = z_h - G_h F_h,

with the receptance onto the contacts ``G_h = B_h A_h^-1 B_h^T`` and the linear response
``z_h = B_h A_h^-1 Fe_h``.  With the condensed dynamic stiffness ``D_h = G_h^-1`` the condensed
residual, in force units like the full one, is

    Rc(Z, w) = F(Z) + D(w) (Z - z(w)) = 0,      dRc/dZ = dF/dZ + D(w),

    dRc/dw = D'(w) (Z - z) - D z',   D' = -D G' D,   G' = -B A^-1 A' A^-1 B^T,
                                                   z' = -B A^-1 A' A^-1 Fe,   A' = A1 + 2 w A2.

``Rc = D (Z - Bh X(Z))``: it vanishes exactly when the recovered full solution ``X(Z)``
solves the uncondensed residual, so both give the same answers (tests/test_condense.py) with
nc*(2Nh+1) unknowns instead of ndof*(2Nh+1).  The per-harmonic factorisations are cached for
the last frequency, so records and Newton steps at one frequency share them.
"""
from __future__ import annotations

import numpy as np
import scipy.linalg as sla
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from ._validate import check_array, check_real
from .solve import DENSE_LIMIT

MODAL_LIMIT = 1000
"""Systems up to this many DOFs use the exact modal (state-space) receptance; larger ones a
sparse complex LU per harmonic and frequency."""

DENSE_CONDENSED = 256
"""``condense="auto"``: a condensed system up to this size is always cheap (dense LU < 1 ms)."""


class _ModalReceptance:
    """H(s) = (K + s C + s^2 M)^-1 = U diag(1/(s - lambda)) W, exact (the complete state-space
    eigenbasis, no truncation).  The state ``[Omega q, q']`` in mass-normalised undamped modal
    coordinates q keeps the state matrix's norm at the largest natural frequency (not its
    square), so the poles near the excitation are accurate to ~eps * omega_max."""

    def __init__(self, K, C, M):
        w2, Phi = sla.eigh(K, M)
        if w2.min() <= 0:
            raise np.linalg.LinAlgError("K is not positive definite")
        n = w2.size
        Om = np.sqrt(w2)
        Ct = Phi.T @ C @ Phi
        As = np.block([[np.zeros((n, n)), np.diag(Om)], [-np.diag(Om), -Ct]])
        lam, V = sla.eig(As)
        if np.linalg.cond(V) > 1e8:
            raise np.linalg.LinAlgError("ill-conditioned eigenbasis")
        Vi = np.linalg.inv(V)
        self.lam = lam
        self.U = (Phi / Om) @ V[:n]                      # x = Phi Omega^-1 y1
        self.W = Vi[:, n:] @ Phi.T                       # input [0; Phi^T f]

    def bind(self, B):
        self.BU, self.WB = B @ self.U, self.W @ B.T
        return self

    def at(self, s, ds_dw):
        """Closure giving (G, G', z, z') for a complex load and the recovery solve."""
        d = 1.0 / (s - self.lam)
        dd = -ds_dw * d * d
        BUd, BUdd = self.BU * d, self.BU * dd

        def terms(f):
            Wf = self.W @ f
            return BUd @ self.WB, BUdd @ self.WB, BUd @ Wf, BUdd @ Wf

        return terms, lambda r: self.U @ (d * (self.W @ r))


class _DirectReceptance:
    """H(s) by a sparse complex LU of K + s C + s^2 M at each frequency (any size)."""

    def __init__(self, K, C, M):
        self.K, self.C, self.M = (sp.csc_matrix(a, dtype=complex) for a in (K, C, M))

    def bind(self, B):
        self.B = np.asarray(B, dtype=complex)
        return self

    def at(self, s, ds_dw):
        lu = spla.splu(sp.csc_matrix(self.K + s * self.C + s * s * self.M))
        Ad = ds_dw * (self.C + 2 * s * self.M)           # dA/dw
        BT = self.B.T.copy()

        def terms(f):
            W = lu.solve(np.column_stack([BT, f]))
            V = lu.solve(BT, trans="T")
            Gz = self.B @ W
            Gzp = -V.T @ (Ad @ W)
            return Gz[:, :-1], Gzp[:, :-1], Gz[:, -1], Gzp[:, -1]

        return terms, lu.solve


class CondensedResidual:
    """The residual of an :class:`~casadi_hbm.HBMResidual` condensed onto its contact
    coordinates.  Same numeric interface as the full residual (``nx``, ``_rj``,
    ``linear_solution``, ``excitation``), with unknowns ``Z`` (contact-major, ``c*(2Nh+1)+k``)
    and ``expand(Z, omega, p)`` giving the full coefficients for the records.

    Per harmonic the algebra is complex (``x = Re[(X_c - i X_s) e^{i h w t}]``, so the real
    (c, s) block of a complex matrix ``P + iQ`` is ``[[P, Q], [-Q, P]]``); the receptance is
    modal (exact state-space eigenbasis) up to ``MODAL_LIMIT`` DOFs when the basis is well
    conditioned, else a sparse complex LU per frequency (``method`` forces either).
    """

    condensed = True
    tol_scale = 1e-2
    """The continuation solves Rc to ``tol * tol_scale``: an error in Rc reaches the full
    residual of the recovered X amplified by |Bh^T dF/dr G(w)| (up to ~50 on the disk), and the
    tighter tolerance keeps the recovered X within ``tol`` of the full residual."""

    def __init__(self, residual, method: str = "auto"):
        eng = getattr(residual, "_engine", None)
        if eng is None:
            raise ValueError("condensation needs a residual with contacts, jacobian='kernel' and "
                             "no cubic springs (the nonlinearity must be local to the contacts)")
        if method not in ("auto", "modal", "direct"):
            raise ValueError(f"method = {method!r} is not allowed; allowed 'auto', 'modal' or "
                             "'direct'")
        self.full = residual
        self.system, self.layout = sysm, lay = residual.system, residual.layout
        n, m = sysm.ndof, lay.ncoef
        self.nc = nc = len(sysm.contacts)
        B = sysm.contact_matrix().toarray()
        if np.linalg.matrix_rank(B) < nc:
            raise ValueError("condensation needs linearly independent contact directions b_c "
                             f"(rank {np.linalg.matrix_rank(B)} < {nc} contacts)")
        self.nx = nc * m
        self.B = B
        self.method = method
        # one receptance per distinct (K_h, C_h): the full model shares one across harmonics
        self._rec, cache = [], {}
        for h in range(lay.nh + 1):
            key = tuple(float(t[2](h)) for t in sysm.harmonic_terms)
            if key not in cache:
                cache[key] = self._receptance(*sysm.dynamic_matrices(h), method)
            self._rec.append(cache[key])
        self.method = "modal" if all(isinstance(r, _ModalReceptance) for r in self._rec) \
            else "direct"
        # coefficient indices of harmonic h (cos, sin) in X (DOF-major) and Z (contact-major)
        self._xi = [(np.arange(n) * m + (0 if h == 0 else 2 * h - 1),
                     None if h == 0 else np.arange(n) * m + 2 * h) for h in range(lay.nh + 1)]
        self._zi = [(np.arange(nc) * m + (0 if h == 0 else 2 * h - 1),
                     None if h == 0 else np.arange(nc) * m + 2 * h) for h in range(lay.nh + 1)]
        # padded (cos, sin) index tables, harmonic-major: sin of h = 0 points at a zero slot
        H = lay.nh + 1
        self._xcs = np.array([[c, np.full(n, n * m) if s is None else s]
                              for c, s in self._xi])                         # (H, 2, n)
        self._zcs = np.array([[c, np.full(nc, nc * m) if s is None else s]
                              for c, s in self._zi])                         # (H, 2, nc)
        if self.method == "modal":
            same = all(r is self._rec[0] for r in self._rec)      # no harmonic terms
            self._stack = [np.broadcast_to(getattr(self._rec[0], a), (H,) + getattr(
                self._rec[0], a).shape) if same else np.stack([getattr(r, a) for r in self._rec])
                for a in ("lam", "U", "W", "BU", "WB")]              # views: one copy if same
            # scatter of the complex (H, nc, nc) D into the real Z layout
            zc, zs = self._zcs[:, 0], self._zcs[:, 1]
            hh = np.arange(H)[:, None, None]
            ii, jj = np.arange(nc)[None, :, None], np.arange(nc)[None, None, :]
            src = np.broadcast_to(hh * nc * nc + ii * nc + jj, (H, nc, nc))
            nz_ = self.nx
            rr = lambda a, b: (a[:, :, None] * nz_ + b[:, None, :])  # noqa: E731  flat (row, col)
            sin = np.arange(H) > 0
            self._re_t = np.concatenate([rr(zc, zc).ravel(), rr(zs, zs)[sin].ravel()])
            self._re_s = np.concatenate([src.ravel(), src[sin].ravel()])
            self._im_t = np.concatenate([rr(zc, zs)[sin].ravel(), rr(zs, zc)[sin].ravel()])
            self._im_s = np.concatenate([src[sin].ravel(), src[sin].ravel()])
            self._im_g = np.concatenate([np.ones(src[sin].size), -np.ones(src[sin].size)])
        self._key = None
        self._lin = None
        self._last_F = (None, None, None)     # (Z, p, F) of the last evaluation, for expand

    def _receptance(self, K, C, M, method):
        if method != "direct" and K.shape[0] <= MODAL_LIMIT:
            try:
                r = _ModalReceptance(K, C, M)
                # self-check against a direct solve at a frequency inside the modal range
                s = 1j * float(np.sqrt(np.median(np.abs(r.lam) ** 2)))
                Gd = self.B @ np.linalg.solve(K + s * C + s * s * M, self.B.T)
                Gm = (self.B @ r.U) * (1.0 / (s - r.lam)) @ (r.W @ self.B.T)
                if np.linalg.norm(Gm - Gd) <= 1e-9 * np.linalg.norm(Gd):
                    return r.bind(self.B)
            except (np.linalg.LinAlgError, ValueError):
                pass
            if method == "modal":
                raise ValueError("method = 'modal' is not possible for this system (K not "
                                 "positive definite or an ill-conditioned eigenbasis); use "
                                 "'direct' or 'auto'")
        return _DirectReceptance(K, C, M).bind(self.B)

    def _cplx(self, v, h, idx):
        """Complex harmonic-h amplitude (c - i s) of a real coefficient vector."""
        c, s = idx[h]
        return v[c].astype(complex) if s is None else v[c] - 1j * v[s]

    # -- the linear part per frequency --------------------------------------------------------
    def _to_real(self, vh, cs):
        """(H, k) complex harmonic amplitudes -> real coefficient vector (index table cs)."""
        out = np.zeros(cs.max() + 1)
        out[cs[:, 1]] = -vh.imag
        out[cs[:, 0]] = vh.real
        return out[:-1]

    def _from_real(self, v, cs):
        """Real coefficient vector -> (H, k) complex amplitudes c - i s."""
        v = np.append(v, 0.0)
        return v[cs[:, 0]] - 1j * v[cs[:, 1]]

    def _linear(self, omega, p):
        """Real (D, D', L, L', z) in the Z layout and the recovery solves at (omega, p), cached
        for the last (omega, p)."""
        key = (float(omega), p.tobytes())
        if key == self._key:
            return self._lin
        Fe = self.full.fe_matrix @ np.concatenate([[1.0], p])
        if self.method == "modal":
            self._key, self._lin = key, self._linear_modal(omega, Fe)
            return self._lin
        nz = self.nx
        D, Dp = np.zeros((nz, nz)), np.zeros((nz, nz))
        L, Lp, z = np.zeros(nz), np.zeros(nz), np.zeros(nz)
        solves = []
        for h, rec in enumerate(self._rec):
            terms, solve = rec.at(1j * h * omega, 1j * h)
            G, Gp, zh, zph = terms(self._cplx(Fe, h, self._xi))
            Dh = np.linalg.inv(G)
            Dph = -Dh @ Gp @ Dh
            Lh, Lph = Dh @ zh, Dph @ zh + Dh @ zph
            c, s = self._zi[h]
            if s is None:
                D[np.ix_(c, c)], Dp[np.ix_(c, c)] = Dh.real, Dph.real
                L[c], Lp[c], z[c] = Lh.real, Lph.real, zh.real
            else:
                for A, Ah in ((D, Dh), (Dp, Dph)):
                    A[np.ix_(c, c)] = A[np.ix_(s, s)] = Ah.real
                    A[np.ix_(c, s)] = Ah.imag
                    A[np.ix_(s, c)] = -Ah.imag
                for v, vh in ((L, Lh), (Lp, Lph), (z, zh)):
                    v[c], v[s] = vh.real, -vh.imag
            solves.append(solve)
        self._key, self._lin = key, (D, Dp, L, Lp, z, solves, Fe)
        return self._lin

    def _linear_modal(self, omega, Fe):
        """All harmonics at once on the stacked modal data (a few batched numpy calls)."""
        lam, U, W, BU, WB = self._stack
        H, nz = lam.shape[0], self.nx
        hw = 1j * np.arange(H)[:, None]
        d = 1.0 / (hw * omega - lam)                       # (H, 2n)
        dd = -hw * d * d
        fe = self._from_real(Fe, self._xcs)                 # (H, n)
        Wf = np.einsum("hrn,hn->hr", W, fe)
        BUd, BUdd = BU * d[:, None, :], BU * dd[:, None, :]
        G, Gp = BUd @ WB, BUdd @ WB
        zh = np.einsum("hcr,hr->hc", BUd, Wf)
        zph = np.einsum("hcr,hr->hc", BUdd, Wf)
        Dh = np.linalg.inv(G)
        Dph = -Dh @ Gp @ Dh
        Lh = np.einsum("hij,hj->hi", Dh, zh)
        Lph = np.einsum("hij,hj->hi", Dph, zh) + np.einsum("hij,hj->hi", Dh, zph)
        out = []
        for A in (Dh, Dph):
            M = np.zeros(nz * nz)
            M[self._re_t] = A.real.ravel()[self._re_s]
            M[self._im_t] = self._im_g * A.imag.ravel()[self._im_s]
            out.append(M.reshape(nz, nz))
        vec = [self._to_real(v, self._zcs) for v in (Lh, Lph, zh)]
        return (*out, *vec, d, Fe)

    # -- numeric interface (as HBMResidual) ---------------------------------------------------
    def _args(self, Z, omega, p):
        Z = check_array("Z", Z, shape=(self.nx,))
        omega = check_real("omega", omega, lo=0, lo_open=True)
        p = check_array("p", p, shape=(len(self.system.params),))
        return Z, omega, p

    def _rj(self, Z, omega, p):
        D, Dp, L, Lp = self._linear(omega, p)[:4]
        F, dF = self.full._engine.forces_r(Z.reshape(self.nc, -1), p)
        self._last_F = (Z.copy(), p.copy(), F)
        m = self.layout.ncoef
        J = D.copy()
        for c in range(self.nc):
            J[c * m:(c + 1) * m, c * m:(c + 1) * m] += dF[c]
        return F.ravel() + D @ Z - L, J, Dp @ Z - Lp

    def residual(self, Z, omega, p) -> np.ndarray:
        """Condensed residual Rc(Z, omega; p) (force units)."""
        return self._rj(*self._args(Z, omega, p))[0]

    def jacobian(self, Z, omega, p):
        """(Rc, dRc/dZ dense, dRc/domega)."""
        return self._rj(*self._args(Z, omega, p))

    def excitation(self, p) -> np.ndarray:
        """The full excitation vector (its norm scales the tolerance, as for the full residual)."""
        return self.full.excitation(p)

    def linear_solution(self, omega, p, kx_bonded: float | None = None) -> np.ndarray:
        """Contact coordinates of the exact linear solution (contacts removed or bonded)."""
        if kx_bonded is not None:
            return self.full.Bh @ self.full.linear_solution(omega, p, kx_bonded)
        omega = check_real("omega", omega, lo=0, lo_open=True)
        return self._linear(omega, check_array("p", p))[4].copy()

    def expand(self, Z, omega, p) -> np.ndarray:
        """Full harmonic coefficients X(Z) = A^-1 (Fe - Bh^T F(Z)) per harmonic (DOF-major)."""
        Z, omega, p = self._args(Z, omega, p)
        solves, Fe = self._linear(omega, p)[5:]
        Zl, pl, F = self._last_F
        if Zl is None or not (np.array_equal(Zl, Z) and np.array_equal(pl, p)):
            F, _ = self.full._engine.forces_r(Z.reshape(self.nc, -1), p)
        F = F.ravel()
        if self.method == "modal":
            _, U, W, _, _ = self._stack
            r = self._from_real(Fe, self._xcs) - self._from_real(F, self._zcs) @ self.B
            xh = np.einsum("hnr,hr->hn", U, solves * np.einsum("hrn,hn->hr", W, r))
            return self._to_real(xh, self._xcs)
        X = np.empty(self.full.nx)
        for h, solve in enumerate(solves):
            xh = solve(self._cplx(Fe, h, self._xi) - self.B.T @ self._cplx(F, h, self._zi))
            c, s = self._xi[h]
            X[c] = xh.real
            if s is not None:
                X[s] = -xh.imag
        return X

    def reduce(self, X) -> np.ndarray:
        """Contact coordinates Z = Bh X of full coefficients X."""
        return self.full.Bh @ np.asarray(X, dtype=float)


def condense(residual, mode="auto"):
    """The residual to solve: ``mode=True`` condensed (error if not possible), ``False`` the
    full residual, ``"auto"`` condensed when the nonlinearity is local to the contacts, the
    full system is not tiny (more than ``solve.DENSE_LIMIT`` unknowns), the condensed unknowns
    nz = nc (2Nh+1) are at most a quarter of the full ones, and its dense Newton matrix is
    cheap: nz <= ``DENSE_CONDENSED`` or no larger than the full sparse one (nz^2 <= nnz(A)).

    Measured (benchmarks/bench.py, section 1b): the one-sector disk (60 -> 15 unknowns) traces
    at the same speed either way, so it stays full; the 120-DOF disk (a dense 450 against a
    banded 1800) is no faster condensed and stays full; the same disk in dense coordinates (a
    stand-in for a reduced finite-element model) is ~100x faster per iteration condensed."""
    if isinstance(residual, CondensedResidual):
        if mode is False:
            return residual.full
        return residual
    if mode is True:
        return CondensedResidual(residual)
    if mode is False:
        return residual
    if mode != "auto":
        raise ValueError(f"condense = {mode!r} is not allowed; allowed True, False or 'auto'")
    nz = len(residual.system.contacts) * residual.layout.ncoef
    if (getattr(residual, "_engine", None) is None or 4 * nz > residual.nx
            or residual.nx + 1 <= DENSE_LIMIT):
        return residual
    nnz = (abs(residual.A0) + abs(residual.A1) + abs(residual.A2)).nnz
    if nz > DENSE_CONDENSED and nz * nz > nnz:
        return residual
    try:
        return CondensedResidual(residual)
    except ValueError:
        return residual
