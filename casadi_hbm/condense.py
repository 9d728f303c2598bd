"""Exact condensation of the HBM residual onto the contact coordinates (docs/model.md).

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

from ._threads import limit_blas
from ._validate import check_array, check_real
from .solve import DENSE_UNKNOWNS

MODAL_LIMIT = 1000
"""Systems up to this many DOFs use the exact modal (state-space) receptance; larger ones a
sparse complex LU per harmonic and frequency."""

DENSE_CONDENSED = 256
"""``condense="auto"``: a condensed system up to this size is always cheap (dense LU < 1 ms)."""

DENSE_ROW_NNZ = 64
"""``condense="auto"``: a linear part with at least this many non-zeros per row on average is
a reduced model's (dense modal blocks, e.g. a Craig-Bampton FE sector): its full Jacobian fills
in whole, so the condensed one, smaller, is always the cheaper to solve."""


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
        Ct = Phi.conj().T @ C @ Phi                     # Hermitian K, C, M allowed
        As = np.block([[np.zeros((n, n)), np.diag(Om)], [-np.diag(Om), -Ct]])
        lam, V = sla.eig(As)
        if np.linalg.cond(V) > 1e8:
            raise np.linalg.LinAlgError("ill-conditioned eigenbasis")
        Vi = np.linalg.inv(V)
        self.lam = lam
        self.U = (Phi / Om) @ V[:n]                      # x = Phi Omega^-1 y1
        self.W = Vi[:, n:] @ Phi.conj().T                # input [0; Phi^H f]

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
    coordinates.  Same numeric interface as the full residual (``nx``, ``evaluate``,
    ``linear_solution``, ``excitation``), with unknowns ``Z`` (contact-major, ``c*(2Nh+1)+k``)
    and ``expand(Z, omega, p)`` giving the full coefficients for the records.

    Per harmonic the algebra is complex (``x = Re[(X_c - i X_s) e^{i h w t}]``, so the real
    (c, s) block of a complex matrix ``P + iQ`` is ``[[P, Q], [-Q, P]]``); the receptance is
    modal (exact state-space eigenbasis) up to ``MODAL_LIMIT`` DOFs when the basis is well
    conditioned, else a sparse complex LU per frequency (``method`` forces either).

    ``reference``: stick stiffnesses ``k_ref`` (one per contact coordinate) moved into the
    linear part, ``A_h + B^T diag(k_ref) B``, with the contact forces less ``k_ref Z`` left to
    the AFT: the same equations (exact for any k_ref), but a structure that the contacts alone
    hold (a blade on its root joint: statically free without them) keeps a regular receptance.
    ``"auto"`` (default) uses the contacts' stick stiffnesses at the system's default
    parameters when the structure without its contacts is not positive definite at some
    harmonic (then the exact modal receptance needs it), and none otherwise; ``None`` never;
    or an array.
    """

    condensed = True
    tol_scale = 1e-2
    """The continuation solves Rc to ``tol * tol_scale``: an error in Rc reaches the full
    residual of the recovered X amplified by |Bh^T dF/dr G(w)| (up to ~50 on the disk), and the
    tighter tolerance keeps the recovered X within ``tol`` of the full residual."""

    @limit_blas
    def __init__(self, residual, method: str = "auto", reference="auto"):
        if not getattr(residual, "local_contacts", False):
            raise ValueError("condensation needs a residual with contacts, jacobian='kernel' and "
                             "no cubic springs (the nonlinearity must be local to the contacts)")
        if method not in ("auto", "modal", "direct"):
            raise ValueError(f"method = {method!r} is not allowed; allowed 'auto', 'modal' or "
                             "'direct'")
        self.full = residual
        self.system, self.layout = sysm, lay = residual.system, residual.layout
        n, m = sysm.ndof, lay.ncoef
        self.nc = nc = sysm.n_coords                  # the contacts' relative coordinates
        B = sysm.contact_matrix().toarray()
        if np.linalg.matrix_rank(B) < nc:
            raise ValueError("condensation needs linearly independent contact directions b_c "
                             f"(rank {np.linalg.matrix_rank(B)} < {nc} contact coordinates)")
        self.nx = nc * m
        self.B = B
        self.reference = self._reference(reference)
        kref = self.reference
        self._kz = None if kref is None else np.repeat(kref, m)
        # one receptance per distinct (K_h, C_h): the full model shares one across harmonics
        self._rec, cache = [], {}
        for h in lay.harmonics:
            key = sysm.harmonic_key(h)
            if key not in cache:
                cache[key] = self._receptance(*sysm.dynamic_matrices(h, kx_bonded=kref), method)
            self._rec.append(cache[key])
        self.method = "modal" if all(isinstance(r, _ModalReceptance) for r in self._rec) \
            else "direct"
        # (cos, sin) coefficient indices of each harmonic, harmonic-major: X is DOF-major, Z
        # contact-major; the sine of h = 0 points at a zero slot one past the end
        hs = self._hs = np.array(lay.harmonics)
        H = hs.size
        cos_k, sin_k = lay.cos_index, lay.sin_index

        def table(k):
            idx = np.arange(k) * m
            return np.stack([idx[None, :] + cos_k[:, None],
                             np.where(sin_k[:, None] < 0, k * m, idx[None, :] + sin_k[:, None])],
                            axis=1)                                   # (H, 2, k)

        self._xcs, self._zcs = table(n), table(nc)
        if self.method == "modal":
            same = all(r is self._rec[0] for r in self._rec)      # no harmonic terms
            self._stack = [np.broadcast_to(getattr(self._rec[0], a), (H,) + getattr(
                self._rec[0], a).shape) if same else np.stack([getattr(r, a) for r in self._rec])
                for a in ("lam", "U", "W", "BU", "WB")]              # views: one copy if same
        # scatter of a complex (H, nc, nc) stack into the real Z layout: the (c, s) block of
        # P + iQ is [[P, Q], [-Q, P]]
        zc, zs = self._zcs[:, 0], self._zcs[:, 1]
        src = np.broadcast_to(np.arange(H)[:, None, None] * nc * nc
                              + np.arange(nc)[None, :, None] * nc
                              + np.arange(nc)[None, None, :], (H, nc, nc))
        flat = lambda a, b: a[:, :, None] * self.nx + b[:, None, :]  # noqa: E731  (row, col)
        sin = hs > 0
        self._re_t = np.concatenate([flat(zc, zc).ravel(), flat(zs, zs)[sin].ravel()])
        self._re_s = np.concatenate([src.ravel(), src[sin].ravel()])
        self._im_t = np.concatenate([flat(zc, zs)[sin].ravel(), flat(zs, zc)[sin].ravel()])
        self._im_s = np.concatenate([src[sin].ravel(), src[sin].ravel()])
        self._im_g = np.concatenate([np.ones(src[sin].size), -np.ones(src[sin].size)])
        # the contacts' diagonal blocks of the Z Jacobian (dF/dZ is block diagonal: one block
        # of d m x d m per contact, its coordinates' rows contiguous in Z), in the order of
        # the flattened blocks of contact_forces' dF
        offs = np.cumsum((0,) + sysm.contact_ncoords) * m
        self._dF_at = np.concatenate([
            ((lo + np.arange(hi - lo))[:, None] * self.nx + lo + np.arange(hi - lo)[None, :])
            .ravel() for lo, hi in zip(offs[:-1], offs[1:])])
        self._key = None
        self._lin = None
        self._last_F = (None, None, None)     # (Z, p, F) of the last evaluation, for expand

    def _reference(self, reference):
        """The reference stiffnesses (n_coords,) or None (class docstring)."""
        from .solve import coordinate_stiffnesses
        sysm = self.system
        if reference is None:
            return None
        if isinstance(reference, str):
            if reference != "auto":
                raise ValueError(f"reference = {reference!r} is not allowed; allowed 'auto', "
                                 "None or one stiffness per contact coordinate")
            keys, free = set(), False
            for h in self.layout.harmonics:          # each distinct K_h once
                key = sysm.harmonic_key(h)
                if key not in keys:
                    keys.add(key)
                    free = free or not positive_definite(sysm.harmonic_operator(h)[0])
            if not free:
                return None
            k = coordinate_stiffnesses(sysm, sysm.p())
            if not np.any(k > 0):
                return None
            return k
        k = check_array("reference", reference, shape=(self.nc,), lo=0.0)
        return k if np.any(k > 0) else None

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

    # -- the linear part per frequency --------------------------------------------------------
    def _to_real(self, vh, cs):
        """(H, k) complex harmonic amplitudes -> real coefficient vector (index table cs)."""
        out = np.zeros(cs.shape[2] * self.layout.ncoef + 1)     # + the zero slot
        out[cs[:, 1]] = -vh.imag
        out[cs[:, 0]] = vh.real
        return out[:-1]

    def _from_real(self, v, cs):
        """Real coefficient vector -> (H, k) complex amplitudes c - i s."""
        v = np.append(v, 0.0)
        return v[cs[:, 0]] - 1j * v[cs[:, 1]]

    def _linear(self, omega, p):
        """Real (D, jw, L, z) in the Z layout and what the recovery needs at (omega, p),
        cached for the last (omega, p): ``jw(Z)`` is dRc/domega at Z, ``D' (Z - z) - D z' =
        -D (G' D (Z - z) + z')`` by products with vectors (no D' matrix: at a condensed FE
        interface of hundreds of coordinates the matrix products were most of the cost)."""
        key = (float(omega), p.tobytes())
        if key == self._key:
            return self._lin
        Fe = self.full.fe_matrix @ np.concatenate([[1.0], p])
        fe = self._from_real(Fe, self._xcs)                 # (H, n) complex loads
        G, gp, zh, zph, recover = (self._modal if self.method == "modal" else self._direct)(
            omega, fe)
        Dh = np.linalg.inv(G)
        Lh = np.einsum("hij,hj->hi", Dh, zh)
        D = self._scatter(Dh)
        L, z = (self._to_real(v, self._zcs) for v in (Lh, zh))

        def jw(Z):
            v = np.einsum("hij,hj->hi", Dh, self._from_real(Z, self._zcs) - zh)
            return self._to_real(-np.einsum("hij,hj->hi", Dh, gp(v) + zph), self._zcs)

        self._key, self._lin = key, (D, jw, L, z, recover, fe)
        return self._lin

    def _scatter(self, A):
        """Complex (H, nc, nc) stack -> real (nz, nz) matrix in the Z layout."""
        M = np.zeros(self.nx * self.nx)
        M[self._re_t] = A.real.ravel()[self._re_s]
        M[self._im_t] = self._im_g * A.imag.ravel()[self._im_s]
        return M.reshape(self.nx, self.nx)

    def _modal(self, omega, fe):
        """(G, G', z, z') of all harmonics at once on the stacked modal data, and the
        recovery ``r (H, n) -> H(ihw) r``."""
        lam, U, W, BU, WB = self._stack
        hw = 1j * self._hs[:, None]
        d = 1.0 / (hw * omega - lam)                       # (H, 2n)
        dd = -hw * d * d
        Wf = np.einsum("hrn,hn->hr", W, fe)
        BUd = BU * d[:, None, :]
        recover = lambda r: np.einsum("hnr,hr->hn", U, d * np.einsum("hrn,hn->hr", W, r))  # noqa: E731
        gp = lambda v: np.einsum("hcr,hr->hc", BU, dd * np.einsum("hrc,hc->hr", WB, v))  # noqa: E731
        return (BUd @ WB, gp, np.einsum("hcr,hr->hc", BUd, Wf),
                np.einsum("hcr,hr->hc", BU, dd * Wf), recover)

    def _direct(self, omega, fe):
        """The same, harmonic by harmonic, by a sparse complex LU at this frequency."""
        out = [rec.at(1j * h * omega, 1j * h) for h, rec in zip(self._hs, self._rec)]
        G, Gp, zh, zph = (np.stack(t) for t in zip(*[terms(f) for (terms, _), f in zip(out, fe)]))
        solves = [solve for _, solve in out]
        recover = lambda r: np.stack([solve(rh) for solve, rh in zip(solves, r)])  # noqa: E731
        gp = lambda v: np.einsum("hij,hj->hi", Gp, v)       # noqa: E731
        return G, gp, zh, zph, recover

    # -- numeric interface (as HBMResidual) ---------------------------------------------------
    def _args(self, Z, omega, p):
        Z = check_array("Z", Z, shape=(self.nx,))
        omega = check_real("omega", omega, lo=0, lo_open=True)
        p = check_array("p", p, shape=(len(self.system.params),))
        return Z, omega, p

    def evaluate(self, Z, omega, p):
        """``(Rc, dRc/dZ dense, dRc/domega)``, unchecked: the residual contract (as
        :meth:`HBMResidual.evaluate`)."""
        D, jw, L = self._linear(omega, p)[:3]
        F, dF = self.full.contact_forces(Z.reshape(self.nc, -1), p)
        self._last_F = (Z.copy(), p.copy(), F)
        J = D.copy()
        J.flat[self._dF_at] += dF.ravel() if isinstance(dF, np.ndarray) else np.concatenate(
            [b.ravel() for b in dF])
        F = F.ravel()
        if self._kz is not None:                   # the reference stiffness is in D already
            F = F - self._kz * Z
            J.flat[::self.nx + 1] -= self._kz
        return F + D @ Z - L, J, jw(Z)

    def residual(self, Z, omega, p) -> np.ndarray:
        """Condensed residual Rc(Z, omega; p) (force units)."""
        return self.evaluate(*self._args(Z, omega, p))[0]

    def jacobian(self, Z, omega, p):
        """(Rc, dRc/dZ dense, dRc/domega)."""
        return self.evaluate(*self._args(Z, omega, p))

    def excitation(self, p) -> np.ndarray:
        """The full excitation vector (its norm scales the tolerance, as for the full residual)."""
        return self.full.excitation(p)

    def linear_solution(self, omega, p, kx_bonded: float | None = None) -> np.ndarray:
        """Contact coordinates of the exact linear solution (contacts removed or bonded)."""
        if kx_bonded is not None or self._kz is not None:
            return self.full.Bh @ self.full.linear_solution(omega, p, kx_bonded)
        omega = check_real("omega", omega, lo=0, lo_open=True)
        return self._linear(omega, check_array("p", p))[3].copy()

    def expand(self, Z, omega, p) -> np.ndarray:
        """Full harmonic coefficients X(Z) = A^-1 (Fe - Bh^T F(Z)) per harmonic (DOF-major)."""
        Z, omega, p = self._args(Z, omega, p)
        recover, fe = self._linear(omega, p)[4:]
        Zl, pl, F = self._last_F
        if Zl is None or not (np.array_equal(Zl, Z) and np.array_equal(pl, p)):
            F, _ = self.full.contact_forces(Z.reshape(self.nc, -1), p)
        F = F.ravel() if self._kz is None else F.ravel() - self._kz * Z
        xh = recover(fe - self._from_real(F, self._zcs) @ self.B)
        return self._to_real(xh, self._xcs)

    def reduce(self, X) -> np.ndarray:
        """Contact coordinates Z = Bh X of full coefficients X."""
        return self.full.Bh @ np.asarray(X, dtype=float)


PD_PIVOT_RTOL = 1e-12
""":func:`positive_definite`: the smallest pivot of a definite matrix's factor is above this
fraction of the largest (a bare Cholesky also succeeds on many singular matrices, whose last
pivot is round-off: a free chain gave 6e-17 of the largest, the Table 1 sector 4e-3)."""


def positive_definite(K) -> bool:
    """Whether the symmetric (Hermitian) matrix K is positive definite, with its pivots checked
    against :data:`PD_PIVOT_RTOL` (a singular matrix is not): a dense Cholesky up to
    MODAL_LIMIT rows, else a sparse LU's pivots (all positive for a definite matrix in the
    natural order)."""
    n = K.shape[0]
    if n <= MODAL_LIMIT:
        try:
            L = np.linalg.cholesky(K.toarray() if sp.issparse(K) else np.asarray(K))
        except np.linalg.LinAlgError:
            return False
        d = np.abs(np.diagonal(L)) ** 2
        return bool(d.size == 0 or d.min() > PD_PIVOT_RTOL * d.max())
    try:
        lu = spla.splu(sp.csc_matrix(K), permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0,
                       options={"SymmetricMode": True})
    except RuntimeError:
        return False
    d = lu.U.diagonal()
    return bool(np.all(np.real(d) > PD_PIVOT_RTOL * np.abs(d).max()))


@limit_blas
def condense(residual, mode="auto"):
    """The residual to solve: ``mode=True`` condensed (error if not possible), ``False`` the
    full residual, ``"auto"`` condensed when the nonlinearity is local to the contacts, the
    full system is not tiny (more than ``solve.DENSE_UNKNOWNS`` unknowns), the condensed unknowns
    nz = nc (2Nh+1) are at most a quarter of the full ones, and its dense Newton matrix is
    cheap: nz <= ``DENSE_CONDENSED`` or no larger than the full sparse one (nz^2 <= nnz(A));
    or, whatever nz, when the linear part is a reduced model's (``DENSE_ROW_NNZ`` non-zeros
    per row: the full Jacobian is dense too, and larger).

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
    nz = residual.system.n_coords * residual.layout.ncoef
    dense_rows = (abs(residual.A0) + abs(residual.A1) + abs(residual.A2)).nnz \
        >= DENSE_ROW_NNZ * residual.nx
    if (not residual.local_contacts or (4 * nz > residual.nx and not dense_rows)
            or residual.nx + 1 <= DENSE_UNKNOWNS):
        return residual
    nnz = (abs(residual.A0) + abs(residual.A1) + abs(residual.A2)).nnz
    if nz > DENSE_CONDENSED and nz * nz > nnz and nnz < DENSE_ROW_NNZ * residual.nx:
        return residual
    try:
        return CondensedResidual(residual)
    except ValueError:
        return residual
