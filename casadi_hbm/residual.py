"""The HBM residual R(X, w; p) = A(w) X - Fn(X, w; p) - Fe(p) (Eqs. 6-8) as one CasADi graph.

Sign convention: a contact exerts ``-b^T f`` on the structure (f opposes r = b.x), so with
``Fn = -sum_c b_c^T F_c`` the residual reads ``R = A(w) X + sum_c b_c^T F_c - Fe``.

Graph structure (docs/design-notes.md): MX outside, one small SX function per contact (the AFT
of its contact law, laws.py) mapped over the contacts of that law.  The exact Jacobians dR/dX (sparse),
dR/dw and dR/dp are CasADi's derivatives of that same graph.  The design parameters p
(``system.param_names``) are symbolic inputs, so one built function serves every design.
"""
from __future__ import annotations

import copy
import time
from functools import cached_property

import casadi as ca
import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from ._validate import check_array, check_int, check_real
from .codegen import BufferedCall
from .solve import DENSE_UNKNOWNS
from .harmonics import HarmonicLayout, linear_operator
from .laws import aft_function, cubic_force, get_law, kernel_function, march_function
from .system import MechanicalSystem, split_ref


def to_dm(A) -> ca.DM:
    """scipy.sparse -> casadi.DM keeping only the structural non-zeros (no dense zeros)."""
    A = sp.csc_matrix(A, copy=True)       # never prune the caller's matrix in place
    A.eliminate_zeros()
    A.sort_indices()
    spars = ca.Sparsity(A.shape[0], A.shape[1], A.indptr.tolist(), A.indices.tolist())
    return ca.DM(spars, A.data.tolist())


class HBMResidual:
    """Built-once HBM residual of a :class:`MechanicalSystem` with Nh harmonics and Nt samples.

    ``nh`` keeps the harmonics 0..Nh (default 7); ``harmonics`` any other set instead (e.g.
    ``(1, 3, ..., 31)``, odd only, or ``parse_harmonics("0-7,25-31")``; ``nh`` is then the
    set's largest harmonic and may be omitted), see :class:`~casadi_hbm.HarmonicLayout`.  A
    forced harmonic (``system.forcing``) must be in the set: the residual refuses to drop an
    excitation silently.

    Attributes ``f_R``, ``f_RG``, ``f_RJ`` and ``f_Jp`` are the named ``casadi.Function`` objects:

    - ``hbm_residual(X, omega, p) -> R``
    - ``hbm_residual_tangent(X, V, omega, p) -> (R, G)`` with ``G = J_X V + J_omega``
    - ``hbm_residual_jac(X, omega, p) -> (R, J_X, J_omega)`` with sparse ``J_X = dR/dX``
    - ``hbm_residual_jac_p(X, omega, p) -> J_p = dR/dp``

    Each contact is evaluated by its law (``Contact.law``, laws.py; the Jenkins law by
    default).  ``eps=None`` uses the exact laws, ``eps > 0`` the smoothed-regularised ones.
    ``jacobian="kernel"`` (default) assembles J_X from the per-contact tangent kernel
    (laws.kernel_function); ``"ad"`` lets CasADi differentiate the unrolled law (reference).
    """

    condensed = False
    """The unknowns are the full coefficients X (the residual contract, protocol.py)."""
    tol_scale = 1.0

    def __init__(self, system: MechanicalSystem, nh: int | None = None, nt: int = 256,
                 eps: float | None = None, periods: int | None = None, jacobian: str = "kernel",
                 harmonics=None):
        if not isinstance(system, MechanicalSystem):
            raise ValueError("system must be a casadi_hbm.MechanicalSystem")
        t0 = time.perf_counter()
        self.system = system
        self.layout = lay = HarmonicLayout(7 if nh is None and harmonics is None else nh, nt,
                                           harmonics)
        self.eps = eps
        n, nc, npar = system.ndof, len(system.contacts), len(system.params)
        self.nx = n * lay.ncoef
        self.A0, self.A1, self.A2 = linear_operator(
            lay, system.K, system.C, system.M, system.harmonic_terms,
            system.harmonic_operator if system.harmonic_matrices is not None else None)
        self.Bh = sp.csc_matrix(sp.kron(system.contact_matrix(), sp.identity(lay.ncoef)))
        self._groups = _law_groups(system, eps, lay.ncoef)
        self.fe_matrix = self._forcing_matrix()            # Fe = fe_matrix @ [1, p]

        if periods is None:        # what the laws need (ContactLaw.periods; 2 for Jenkins)
            periods = max([2] + [grp.law.periods for grp in self._groups])
        periods = check_int("periods", periods, lo=2, hint="march periods, the last one kept")
        self.periods = periods
        """Periods of the contact march (the last one kept)."""
        if jacobian not in ("kernel", "ad"):
            raise ValueError(f"jacobian = {jacobian!r} is not allowed; allowed 'kernel' or 'ad'")
        self.jacobian_mode = jacobian
        self._X = ca.MX.sym("X", self.nx)
        self._omega = ca.MX.sym("omega")
        self._p = p = ca.MX.sym("p", npar)
        fe = ca.mtimes(to_dm(self.fe_matrix), ca.vertcat(1, p))
        self.f_Fe = ca.Function("hbm_excitation", [p], [fe], ["p"], ["Fe"])
        self._call = None                      # buffered f_RJ, made on first use
        self._engine = None
        if jacobian == "kernel" and nc and not system.cubic_springs:
            self._engine = _ContactEngine(self)
        self.compiled = False
        self.compile_info = {"compiled": False, "cached": False, "compile_s": 0.0, "path": None}
        self.build_time = time.perf_counter() - t0

    def compile(self, flags=None, directory=None) -> "HBMResidual":
        """Replace the evaluation of (R, J_X, J_omega) by generated, compiled C (codegen.py),
        cached on disk; falls back to the virtual machine with a one-time warning if no C
        compiler works.  Returns self; ``compile_info`` tells what happened."""
        from .codegen import DEFAULT_FLAGS, compile_function
        if self._engine is None:
            g, info = compile_function(self.f_RJ, flags or DEFAULT_FLAGS, directory)
            if info["compiled"]:
                self._call = BufferedCall(g)
        else:                           # one library per contact law (the march of one contact)
            built = [compile_function(grp.march.function, flags or DEFAULT_FLAGS, directory)
                     for grp in self._engine.groups]
            infos = [i for _, i in built]
            info = {"compiled": all(i["compiled"] for i in infos),
                    "cached": all(i["cached"] for i in infos),
                    "compile_s": sum(i["compile_s"] for i in infos), "path": infos[0]["path"]}
            if info["compiled"]:
                for grp, (g, _) in zip(self._engine.groups, built):
                    self._engine.set_march(grp, g)
        self.compile_info = info
        self.compiled = info["compiled"]
        return self

    # -- construction helpers -------------------------------------------------------
    @cached_property
    def f_RJ(self) -> ca.Function:
        """``hbm_residual_jac(X, omega, p) -> (R, J_X, J_omega)`` as one CasADi graph (built on
        first use; the default numeric path evaluates the same numbers through the contact
        engine).  ``jacobian="ad"``: CasADi differentiates the unrolled law; ``"kernel"``: the
        tangent kernel with J assembled as ``A(w) + Bh^T blockdiag(dF/dr) Bh``."""
        X, omega = self._X, self._omega
        if self.jacobian_mode == "ad":
            R = self._graph()
            J, Jw = ca.jacobian(R, X), ca.jacobian(R, omega)
        else:
            R, J, Jw = self._kernel_graph()
        return ca.Function("hbm_residual_jac", [X, omega, self._p],
                           [ca.densify(R), J, ca.densify(Jw)], ["X", "omega", "p"],
                           ["R", "J_X", "J_omega"])

    @cached_property
    def _J_pattern(self):
        spJ = self.f_RJ.sparsity_out(1)
        return np.array(spJ.colind(), dtype=np.int64), np.array(spJ.row(), dtype=np.int64)

    @cached_property
    def f_R(self) -> ca.Function:
        """``hbm_residual(X, omega, p) -> R`` on the unrolled per-contact SX law (built on first
        use), differentiable to any order by CasADi (for Ipopt and dR/dp)."""
        R = self._graph()
        return ca.Function("hbm_residual", [self._X, self._omega, self._p], [R],
                           ["X", "omega", "p"], ["R"])

    @cached_property
    def f_RG(self) -> ca.Function:
        """``hbm_residual_tangent(X, V, omega, p) -> (R, G)`` with ``G = J_X V + J_omega``: the
        residual and its tangent in the direction (V, 1), as one graph differentiable to any
        order (the damper optimisation's constraints, design.py).  Built on first use with the
        structure of :attr:`f_R`: per law, one small SX function of one contact,
        ``(F, dF/dr v) = (r, v, *params)``, from the law's own :func:`laws.aft_function` and its
        forward derivative (``casadi.jtimes``), mapped over that law's contacts and assembled
        with the linear part, ``G = A(w) V + (A1 + 2 w A2) X + Bh^T (dF/dr v)`` (+ the cubic
        springs' directional derivative).  The same numbers as ``jtimes(f_R) + jacobian(f_R,
        omega)`` and as :meth:`evaluate`'s ``J_X V + J_omega`` to rounding (tested), but its
        derivatives are built on the per-contact function, not on the whole unrolled graph:
        the optimisation's NLP builds and solves ~2x faster (docs/design-notes.md)."""
        X, omega, p = self._X, self._omega, self._p
        V = ca.MX.sym("V", self.nx)
        A0, A1, A2 = (to_dm(a) for a in (self.A0, self.A1, self.A2))
        R = self._linear_part()
        G = (ca.mtimes(A0, V) + omega * ca.mtimes(A1, V) + omega ** 2 * ca.mtimes(A2, V)
             + ca.mtimes(A1, X) + 2 * omega * ca.mtimes(A2, X))
        lay = self.layout
        for grp in self._groups:
            pair = _aft_tangent(grp.law, lay, self.periods)
            vc = ca.reshape(ca.mtimes(to_dm(grp.Bh), V), grp.d * lay.ncoef, grp.idx.size)
            F, Fv = pair.map(grp.idx.size)(self._rc(grp), vc,
                                           *ca.vertsplit(self._contact_q(grp)))
            BhT = to_dm(grp.Bh.T)
            R = R + ca.mtimes(BhT, ca.vec(F))
            G = G + ca.mtimes(BhT, ca.vec(Fv))
        if self.system.cubic_springs:
            G = G + ca.jtimes(self._cubic_forces(X, p), X, V)
        return ca.Function("hbm_residual_tangent", [X, V, omega, p], [self._tail(R), G],
                           ["X", "V", "omega", "p"], ["R", "G"])

    @cached_property
    def f_Jp(self) -> ca.Function:
        """``hbm_residual_jac_p(X, omega, p) -> J_p = dR/dp`` (CasADi AD of :attr:`f_R`)."""
        R = self.f_R(self._X, self._omega, self._p)
        return ca.Function("hbm_residual_jac_p", [self._X, self._omega, self._p],
                           [ca.jacobian(R, self._p)], ["X", "omega", "p"], ["J_p"])

    def _linear_part(self):
        X, omega = self._X, self._omega
        return (ca.mtimes(to_dm(self.A0), X) + omega * ca.mtimes(to_dm(self.A1), X)
                + omega ** 2 * ca.mtimes(to_dm(self.A2), X))

    def _contact_q(self, grp):
        """(nparams, ncontacts) MX matrix of the parameters of one law's contacts."""
        return ca.vertcat(*[(ca.mtimes(to_dm(S), self._p) + ca.DM(c0)).T
                            for S, c0 in zip(grp.S, grp.c0)])

    def _rc(self, grp):
        """(d (2Nh+1), ncontacts): each column one contact's coordinates, coordinate-major."""
        return ca.reshape(ca.mtimes(to_dm(grp.Bh), self._X), grp.d * self.layout.ncoef,
                          grp.idx.size)

    def _tail(self, R):
        """Cubic springs and the excitation, common to both graphs."""
        if self.system.cubic_springs:
            R = R + self._cubic_forces(self._X, self._p)
        return R - ca.mtimes(to_dm(self.fe_matrix), ca.vertcat(1, self._p))

    def _graph(self):
        """R(X, omega, p) with each law's F-only AFT function mapped over its contacts."""
        R = self._linear_part()
        for grp in self._groups:
            f = aft_function(grp.law, self.layout, self.periods)
            F = f.map(grp.idx.size)(self._rc(grp), *ca.vertsplit(self._contact_q(grp)))
            R = R + ca.mtimes(to_dm(grp.Bh.T), ca.vec(F))
        return self._tail(R)

    def _kernel_graph(self):
        """(R, J_X, J_omega) with each law's kernel (F, dF/dr) mapped over its contacts and the
        exact Jacobian assembled as ``A(w) + Bh^T blockdiag(dF/dr) Bh`` (+ cubic part)."""
        X, omega = self._X, self._omega
        lay = self.layout
        R = self._linear_part()
        J = to_dm(self.A0) + omega * to_dm(self.A1) + omega ** 2 * to_dm(self.A2)
        Jw = ca.mtimes(to_dm(self.A1), X) + 2 * omega * ca.mtimes(to_dm(self.A2), X)
        for grp in self._groups:
            kernel = kernel_function(grp.law, lay, self.periods)
            F, dF = kernel.map(grp.idx.size)(self._rc(grp), self._contact_q(grp))
            Bh = to_dm(grp.Bh)
            R = R + ca.mtimes(Bh.T, ca.vec(F))
            BD = ca.diagcat(*ca.horzsplit(dF, grp.d * lay.ncoef))
            J = J + ca.mtimes(Bh.T, ca.mtimes(BD, Bh))
        if self.system.cubic_springs:
            J = J + ca.jacobian(self._cubic_forces(X, self._p), X)
        return self._tail(R), J, Jw

    def _cubic_forces(self, X, p):
        """sum_c b_c^T F_c with F_c the harmonics of k3*r(t)^3 (AFT, exact for Nt > 4Nh)."""
        lay, sysm = self.layout, self.system
        ns = len(sysm.cubic_springs)
        r = ca.SX.sym("r", lay.ncoef)
        k3 = ca.SX.sym("k3")
        rt = ca.mtimes(ca.DM(lay.idft), r)
        cub = ca.Function("cubic", [r, k3], [ca.mtimes(ca.DM(lay.dft), cubic_force(k3, rt))])
        Bc = sp.csc_matrix(sp.kron(sp.csr_matrix(np.vstack([c.b for c in sysm.cubic_springs])),
                                   sp.identity(lay.ncoef)))
        rc = ca.reshape(ca.mtimes(to_dm(Bc), X), lay.ncoef, ns)
        names = sysm.param_names
        k3row = ca.horzcat(*[p[names.index(c.k3)] if isinstance(c.k3, str) else float(c.k3)
                             for c in sysm.cubic_springs])
        return ca.mtimes(to_dm(Bc.T), ca.vec(cub.map(ns)(rc, k3row)))

    def _forcing_matrix(self):
        """(nx, 1 + npar) sparse matrix G with Fe = G @ [1, p] (each forcing is linear in its scale)."""
        sysm, lay = self.system, self.layout
        names = sysm.param_names
        G = sp.lil_matrix((self.nx, 1 + len(names)))
        for i, f in enumerate(sysm.forcing):
            if f.harmonic not in lay.harmonics:
                allowed = f"[0, {lay.nh}] (Nh of this residual)" if lay.is_full else \
                    f"the residual's harmonics {lay.label}"
                raise ValueError(f"forcing[{i}].harmonic = {f.harmonic} is out of range; allowed "
                                 f"{allowed}")
            col = 1 + names.index(f.scale) if isinstance(f.scale, str) else 0
            s = 1.0 if isinstance(f.scale, str) else float(f.scale)
            cols = lay.columns(f.harmonic)
            for dof in range(sysm.ndof):
                base = dof * lay.ncoef
                G[base + cols[0], col] += s * f.cos_amp[dof]
                if len(cols) == 2 and f.sin_amp is not None:
                    G[base + cols[1], col] += s * f.sin_amp[dof]
        G = G.tocsc()
        G.eliminate_zeros()
        return G

    # -- numeric evaluation -----------------------------------------------------------
    def _args(self, X, omega, p):
        X = check_array("X", X, shape=(self.nx,))
        omega = check_real("omega", omega, lo=0, lo_open=True)
        p = check_array("p", p, shape=(len(self.system.params),))
        return X, omega, p

    def A(self, omega) -> sp.csc_matrix:
        """Linear dynamic stiffness A(omega) (Eq. 7) as a sparse matrix."""
        return sp.csc_matrix(self.A0 + omega * self.A1 + omega ** 2 * self.A2)

    def residual(self, X, omega, p) -> np.ndarray:
        X, omega, p = self._args(X, omega, p)
        return np.asarray(self.f_R(X, omega, p)).ravel()

    def jacobian(self, X, omega, p):
        """(R, J_X as scipy.sparse.csc_matrix, J_omega) at one point."""
        X, omega, p = self._args(X, omega, p)
        R, J, Jw = self.evaluate(X, omega, p)
        return R, sp.csc_matrix(J), Jw

    def evaluate(self, X, omega, p):
        """``(R, J_X, J_omega)`` at one point: the residual contract every solver uses
        (docs/design-notes.md).  No argument checks (the solvers' inner loop): X (nx,) and p
        float arrays, omega a float.  ``J_X`` is a ``scipy.sparse.csc_matrix``, or a dense
        array for small systems (``solve.DENSE_UNKNOWNS``); the arrays are the caller's."""
        if self._engine is not None:
            return self._engine.rj(X, omega, p)
        if self._call is None:
            self._call = BufferedCall(self.f_RJ)
        R, J, Jw = self._call(X, omega, p)
        indptr, indices = self._J_pattern
        Jsp = sp.csc_matrix((J.copy(), indices, indptr), shape=(self.nx, self.nx))
        return R.copy(), Jsp, Jw.copy()

    @property
    def local_contacts(self) -> bool:
        """True if the nonlinearity is the contacts' alone, evaluated contact by contact
        (:meth:`contact_forces`): the residual can then be condensed onto its contacts."""
        return self._engine is not None

    def contact_forces(self, rc, p):
        """``(F, dF/dr)`` of every contact from the relative-displacement coefficients ``rc``
        (n_coords, 2Nh+1) of its coordinates (``system.contact_matrix()`` rows): F (n_coords,
        2Nh+1) and dF/dr (ncontacts, d (2Nh+1), d (2Nh+1)) when every contact has d
        coordinates (one block per contact, coordinate-major; a list of the blocks if the
        contacts' d differ).  Only for :attr:`local_contacts`."""
        if self._engine is None:
            raise ValueError("contact_forces needs local contacts (jacobian='kernel', no cubic "
                             "springs)")
        eng = self._engine
        F, dF = eng.forces_r(np.asarray(rc, dtype=float).reshape(eng.ncoord, self.layout.ncoef),
                             np.asarray(p, dtype=float))
        return F, dF if eng.uniform else [eng.block(dF, c) for c in range(eng.nc)]

    def contact_time_series(self, X, p, contact: int):
        """``(r_t, f_t)``: relative displacement and contact force of one contact on the Nt
        samples of the steady period ((Nt,) each; (Nt, d) for a law with d coordinates), from
        the residual's own law (exact or smoothed).  Only for :attr:`local_contacts`."""
        if self._engine is None:
            raise ValueError("contact_time_series needs local contacts (jacobian='kernel', no "
                             "cubic springs)")
        return self._engine.time_series(np.asarray(X, dtype=float), np.asarray(p, dtype=float),
                                        int(contact))

    def jacobian_p(self, X, omega, p) -> np.ndarray:
        """dR/dp (nx, npar), columns in ``system.param_names`` order."""
        X, omega, p = self._args(X, omega, p)
        return np.asarray(self.f_Jp(X, omega, p))

    def excitation(self, p) -> np.ndarray:
        p = check_array("p", p, shape=(len(self.system.params),))
        return np.asarray(self.f_Fe(p)).ravel()

    def expand(self, X, omega, p) -> np.ndarray:
        """The full coefficients of the unknowns: X itself (the residual contract)."""
        return np.asarray(X, dtype=float)

    def reduce(self, X) -> np.ndarray:
        """The unknowns of full coefficients X: X itself (the residual contract)."""
        return np.asarray(X, dtype=float)

    # -- convenience --------------------------------------------------------------------
    def reshape(self, X) -> np.ndarray:
        """X as (ndof, layout.ncoef) (2Nh+1 for 0..Nh), one row per DOF."""
        return np.asarray(X).reshape(self.system.ndof, self.layout.ncoef)

    def linear_solution(self, omega, p, kx_bonded=None) -> np.ndarray:
        """Exact linear HBM solution with every contact removed (None) or replaced by springs:
        ``kx_bonded`` one stiffness for every contact coordinate, or one per coordinate (the
        rows of ``system.contact_matrix()``)."""
        Fe = self.excitation(p)
        A = self.A(omega)
        if kx_bonded is not None:
            A = A + sp.kron(self.system.bonded_matrix(kx_bonded), sp.identity(self.layout.ncoef))
        return spla.spsolve(sp.csc_matrix(A), Fe)


TANGENT_OPTS = {"max_num_dir": 4}
"""Options of the per-contact tangent function of :attr:`HBMResidual.f_RG`: its derivatives are
built in at most 4 directions at a time (CasADi's default of 64 made the optimisation's NLP
build 6-11 s instead of ~0.6 s at Nh = 7, Nt = 256)."""


def _aft_tangent(law, layout, periods):
    """``(F, dF/dr v) = <aft>_tangent(r, v, *law.params)``: the law's AFT function of one contact
    (laws.aft_function, inlined into one SX graph) and its forward derivative in direction v."""
    f = aft_function(law, layout, periods)
    n = law.ncoord * layout.ncoef
    r, v = ca.SX.sym("r", n), ca.SX.sym("v", n)
    q = [ca.SX.sym(n) for n in law.params]
    F = f(r, *q)
    return ca.Function(f"{f.name()}_tangent", [r, v, *q], [F, ca.jtimes(F, r, v)],
                       ["r", "v", *law.params], ["F", "F_v"], TANGENT_OPTS)


class _LawGroup:
    """The contacts of one law: their indices, their rows of Bh, the selection of their
    parameters from p (value = S p + c0 per parameter) and the law's march."""

    def __init__(self, law, idx, system, ncoef):
        self.law, self.idx = law, idx
        self.d = law.ncoord
        names = system.param_names
        offs = np.cumsum((0,) + system.contact_ncoords)
        self.rows = (offs[idx][:, None] + np.arange(self.d)[None, :]).ravel()
        """The group's coordinate rows of the contact matrix, contact after contact."""
        B = system.contact_matrix()[self.rows]
        self.Bh = sp.csc_matrix(sp.kron(B, sp.identity(ncoef)))
        self.S, self.c0 = [], []
        for pname in law.params:
            Sk = sp.lil_matrix((idx.size, len(names)))
            ck = np.zeros(idx.size)
            for i, c in enumerate(system.contacts[j] for j in idx):
                name, factor, const = split_ref(c.ref(pname))
                if name is not None:
                    Sk[i, names.index(name)] = factor
                else:
                    ck[i] = const
            self.S.append(Sk.tocsc())
            self.c0.append(ck)
        self.march = None


def _law_groups(system, eps, ncoef):
    """The contacts grouped by law, in the order the laws first appear."""
    order = {}
    for i, c in enumerate(system.contacts):
        order.setdefault(c.law, []).append(i)
    return [_LawGroup(get_law(name, eps), np.array(idx), system, ncoef)
            for name, idx in order.items()]


class _ContactEngine:
    """Numeric evaluation of (R, J_X, J_omega) for the default path: per contact law, its march
    with the tangent (laws.march_function, mapped over that law's contacts; CasADi VM or
    generated C) in one buffered call, the DFT projections as one batched BLAS product, and the
    sparse assembly ``J = A(w) + Bh^T blockdiag(dF/dr) Bh`` on a fixed pattern.  Same numbers
    as ``f_RJ`` (tested); ~10x less overhead than evaluating the MX graph."""

    def __init__(self, res: HBMResidual):
        self.res = res
        lay, sysm = res.layout, res.system
        self.nc, self.ncoef = len(sysm.contacts), lay.ncoef
        self.ncoord = sysm.n_coords
        self.groups = res._groups
        self.whole = len(self.groups) == 1          # one law: its contacts are all, in order
        # dF/dr is one (d m x d m) block per contact, stored flat contact after contact
        dims = np.array(sysm.contact_ncoords) * lay.ncoef
        self.dims = dims
        self.blk_off = np.concatenate([[0], np.cumsum(dims ** 2)])
        self.row_off = np.concatenate([[0], np.cumsum(dims)])
        self.uniform = bool(np.all(dims == dims[0]))
        """Every contact has the same number of coordinates: dF is an (nc, dm, dm) array."""
        for grp in self.groups:
            grp.march = march_function(grp.law, lay, res.periods)
            grp.S_dense = [s_.toarray() for s_ in grp.S]
            grp.order = np.argsort(grp.march.n[-lay.nt:])
            grp.where = {int(c): j for j, c in enumerate(grp.idx)}
            grp.loads = grp.march.loads.map(grp.idx.size)
            self.set_march(grp, grp.march.function)
        self.Bh = res.Bh.tocsr()
        self.BhT = sp.csr_matrix(res.Bh.T)
        self.A = [sp.csr_matrix(a) for a in (res.A0, res.A1, res.A2)]
        self.Astack = sp.csr_matrix(sp.vstack(self.A))     # A0 X, A1 X, A2 X in one product
        self.dense = res.nx + 1 <= DENSE_UNKNOWNS    # tiny systems: dense arithmetic is cheaper
        if self.dense:
            self._dense_pattern()
        self._fe = None                 # (p bytes, Fe) of the last p
        self.indptr = None              # sparse assembly pattern, built on the first sparse J
        self._rows = {}

    def set_march(self, grp, f):
        """Use ``f`` (the one-contact march of ``grp``'s law: ``grp.march.function`` for
        CasADi's VM, which then evaluates its SX expansion, or the compiled library) mapped over
        the group's contacts: one compiled library serves any number of contacts.  The march's
        data (its rows) are set into the buffers once and shared by the contacts (map
        ``reduce_in``); the calls pass the other inputs.  Built on first use."""
        from .codegen import LazyCall
        m = grp.march
        nd = len(m.data)

        def buffered(n):
            g = m.vm if f is m.function else f
            if n is not None:
                g = g.map(f"{g.name()}_map", "serial", n,
                          list(range(m.n_args, m.n_args + nd)), [])
            call = BufferedCall(g)
            for i, d in enumerate(m.data):
                call.args[m.n_args + i][...] = d.ravel(order="F")
            return call

        grp.call = LazyCall(lambda: buffered(grp.idx.size))
        grp.single = LazyCall(lambda: buffered(None))
        grp.last = None
        grp.lim = None

    def _dense_pattern(self):
        """The dense J's assembly, once: A(w) on the union pattern of A0, A1, A2 (flat
        indices, one scatter of A0 + w A1 + w^2 A2 per call) and the contact part by DOF-pair
        blocks.  Bh = kron(B, I) selects relative coordinates, so Bh^T blockdiag(dF_c) Bh has
        the (ncoef x ncoef) block sum_c B[c, i] B[c, j] dF_c at DOF pair (i, j): added block
        by block over the pairs some contact couples (no dense triple product; a weight of
        +-1, a relative coordinate's, adds or subtracts dF_c as it is)."""
        res, nx = self.res, self.res.nx
        U = (abs(res.A0) + abs(res.A1) + abs(res.A2)).tocsr()
        U.sum_duplicates()
        r, c = np.repeat(np.arange(nx), np.diff(U.indptr)), U.indices
        self.Aflat = r * nx + c                                  # row-major flat index
        self.Avals = [np.asarray(a[r, c]).ravel() for a in (res.A0, res.A1, res.A2)]
        B = res.system.contact_matrix().toarray()
        m = self.ncoef
        pairs = {}
        for ci in range(self.nc):
            d = self.dims[ci] // m
            rows = range(self.row_off[ci] // m, self.row_off[ci] // m + d)
            for k, rk in enumerate(rows):
                for l, rl in enumerate(rows):
                    # the (k, l) coordinate block of contact ci's dF (all of it if d = 1)
                    blk = (ci, slice(k * m, (k + 1) * m), slice(l * m, (l + 1) * m))
                    for i in np.flatnonzero(B[rk]):
                        for j in np.flatnonzero(B[rl]):
                            pairs.setdefault((int(i), int(j)), []).append(
                                (blk, B[rk, i] * B[rl, j]))
        self.pairs = [(slice(i * m, (i + 1) * m), slice(j * m, (j + 1) * m), terms)
                      for (i, j), terms in sorted(pairs.items())]

    def _pattern(self):
        res, nx = self.res, self.res.nx
        rows, cols, w, src = [], [], [], []
        Bh = self.Bh
        for c in range(self.nc):
            blk = Bh[self.row_off[c]:self.row_off[c + 1]].tocoo()
            k, i, v = blk.row, blk.col, blk.data
            n = self.dims[c]
            rows.append(np.repeat(i, k.size))
            cols.append(np.tile(i, k.size))
            w.append(np.outer(v, v).ravel())
            src.append(self.blk_off[c] + (k[:, None] * n + k[None, :]).ravel())
        rows, cols = np.concatenate(rows), np.concatenate(cols)
        w, src = np.concatenate(w), np.concatenate(src)
        U = (abs(res.A0) + abs(res.A1) + abs(res.A2)
             + sp.csc_matrix((np.ones(rows.size), (rows, cols)), shape=(nx, nx))).tocsc()
        U.sort_indices()
        lin = np.repeat(np.arange(nx), np.diff(U.indptr)) * nx + U.indices    # col*nx + row

        def where(r, c):
            pos = np.minimum(np.searchsorted(lin, c * nx + r), lin.size - 1)
            assert np.all(lin[pos] == c * nx + r), "pattern lookup failed"
            return pos

        self.indptr, self.indices = U.indptr, U.indices
        self.Jpattern = sp.csc_matrix((np.zeros(U.nnz), U.indices, U.indptr), shape=(nx, nx))
        self.Jpattern.sum_duplicates()                   # canonical (flag kept by the copies)
        self.Smap = sp.csr_matrix((w, (where(rows, cols), src)), shape=(lin.size, self.blk_off[-1]))
        self.Adata = []
        for a in (res.A0, res.A1, res.A2):
            a = sp.coo_matrix(a)
            keep = a.data != 0
            a = sp.coo_matrix((a.data[keep], (a.row[keep], a.col[keep])), shape=a.shape)
            d = np.zeros(lin.size)
            np.add.at(d, where(a.row, a.col), a.data)
            self.Adata.append(d)

    def block(self, dF, c):
        """Contact c's (d m x d m) block of the forces' tangent ``dF`` (:meth:`forces_r`)."""
        if self.uniform:
            return dF[c]
        n = self.dims[c]
        return dF[self.blk_off[c]:self.blk_off[c + 1]].reshape(n, n)

    def forces(self, X, p):
        """(F (n_coords, 2Nh+1), dF/dr) of all contacts at X (:meth:`forces_r`)."""
        return self.forces_r((self.Bh @ X).reshape(self.ncoord, self.ncoef), p)

    def _limits(self, grp, p):
        """(parameters q, per-sample loads w in march order) of a group's contacts, both
        flattened contact by contact; they depend on p only, so the last ones are kept (a trace
        evaluates hundreds of times at one p)."""
        key = p.tobytes()
        if grp.lim is None or grp.lim[0] != key:
            Q = np.array([S @ p + c for S, c in zip(grp.S_dense, grp.c0)])   # (npar, ng)
            W = np.asarray(grp.loads(Q)).T           # (ng, nt)
            grp.lim = (key, Q.T.ravel(), W[:, grp.march.n].ravel())
        return grp.lim[1], grp.lim[2]

    def forces_r(self, rc, p):
        """The same from the coordinates' coefficients ``rc`` (n_coords, 2Nh+1): F (n_coords,
        2Nh+1) and dF/dr, one (d m x d m) block per contact (m = 2Nh+1): an (nc, dm, dm) array
        when every contact has the same d (:attr:`uniform`), else the blocks flat, contact
        after contact (:meth:`block`).  Each contact's ``dF/dr = Pp @ G`` (BLAS); above
        ``laws.SERIAL_MIN`` coefficients x samples the contacts are marched and projected one
        by one, so that each G (~0.5 MB at Nh = 31, Nt = 1024) is projected while it is in
        cache (1.3x faster than the mapped march at 30 contacts, benchmarks/march.py)."""
        from .laws import SERIAL_MIN
        nt, m_ = self.res.layout.nt, self.ncoef
        out = None
        if not self.whole:
            out = (np.empty((self.ncoord, m_)),
                   np.empty((self.nc,) + (self.dims[0],) * 2) if self.uniform
                   else np.empty(self.blk_off[-1]))
        for grp in self.groups:
            rg = rc if self.whole else rc[grp.rows]
            q, w = self._limits(grp, p)
            m = grp.march
            ng, d = grp.idx.size, grp.d
            dr = rg @ m.Dm.T                              # (ng d, nsteps)
            rr = rg @ m.Em.T if m.uses_r else None
            if ng > 1 and nt * m_ > SERIAL_MIN:
                dF, f = np.empty((ng, d * m_, d * m_)), np.empty((ng, d, nt))
                nq, W = q.size // ng, w.reshape(ng, -1)
                for j in range(ng):
                    sl = slice(j * d, (j + 1) * d)
                    args = [dr[sl].ravel(), W[j], q[j * nq:(j + 1) * nq]]
                    if rr is not None:
                        args.append(rr[sl].ravel())
                    fj, GT = grp.single(*args)
                    f[j] = fj.reshape(d, nt)
                    dF[j] = m.project(GT)[0]
            else:
                args = [dr.ravel(), w, q] + ([rr.ravel()] if rr is not None else [])
                f, GT = grp.call(*args)
                f = f.reshape(ng, d, nt)
                dF = m.project(GT, ng)
            F = f.reshape(ng * d, nt) @ m.Pp.T               # one GEMM over the contacts
            grp.last = (rg.copy(), p.copy(), f)    # f stays valid until the next call
            if self.whole:
                return F, dF
            out[0][grp.rows] = F
            if self.uniform:
                out[1][grp.idx] = dF
            else:
                for j, c in enumerate(grp.idx):
                    out[1][self.blk_off[c]:self.blk_off[c + 1]] = dF[j].ravel()
        return out

    def time_series(self, X, p, contact):
        """Relative displacement and force samples (Nt) of one contact over the steady period,
        from the same march as the residual."""
        if contact not in self._rows:               # sparse row slicing costs ~50 us: once
            self._rows[contact] = self.Bh[self.row_off[contact]:self.row_off[contact + 1]]
        grp = next(g for g in self.groups if contact in g.where)
        j, d = grp.where[contact], grp.d
        rc = (self._rows[contact] @ X).reshape(d, self.ncoef)
        last = grp.last
        if last is not None and np.array_equal(last[0][j * d:(j + 1) * d], rc) \
                and np.array_equal(last[1], p):
            f = last[2][j]                # the residual's last march at this point: no re-march
        else:
            q, w = self._limits(grp, p)
            m = grp.march
            npar, nw = len(grp.law.params), w.size // grp.idx.size
            args = [(rc @ m.Dm.T).ravel(), w[j * nw:(j + 1) * nw], q[j * npar:(j + 1) * npar]]
            if m.uses_r:
                args.append((rc @ m.Em.T).ravel())
            f, _ = grp.single(*args)
            f = f.reshape(d, -1)
        r_t, f_t = self.res.layout.idft @ rc.T, f[:, grp.order].T.copy()      # (Nt, d)
        return (r_t[:, 0], f_t[:, 0].copy()) if d == 1 else (r_t, f_t)

    def _excitation(self, p):
        """Fe at p (the last one kept: a trace evaluates hundreds of times at one p)."""
        key = p.tobytes()
        if self._fe is None or self._fe[0] != key:
            self._fe = (key, self.res.fe_matrix @ np.concatenate([[1.0], p]))
        return self._fe[1]

    def rj(self, X, omega, p):
        F, dF = self.forces(X, p)
        nx = self.res.nx
        a0x, a1x, a2x = (self.Astack @ X).reshape(3, nx)
        R = a0x + omega * a1x + omega ** 2 * a2x + self.BhT @ F.ravel() - self._excitation(p)
        if self.dense:
            v0, v1, v2 = self.Avals
            J = np.zeros((nx, nx))
            J.flat[self.Aflat] = v0 + omega * v1 + omega ** 2 * v2
            for ri, cj, terms in self.pairs:   # sum_c,k,l B[ck, i] B[cl, j] dF_c[k, l] per pair
                for (c, bk, bl), w in terms:
                    blk = self.block(dF, c)
                    if blk.shape[0] != self.ncoef:
                        blk = blk[bk, bl]
                    if w == 1.0:
                        J[ri, cj] += blk
                    elif w == -1.0:
                        J[ri, cj] -= blk
                    else:
                        J[ri, cj] += w * blk
            return R, J, a1x + 2 * omega * a2x
        if self.indptr is None:
            self._pattern()             # (a condensed solve never needs it)
        data = self.Adata[0] + omega * self.Adata[1] + omega ** 2 * self.Adata[2]
        data += self.Smap @ dF.ravel()
        # a copy of the pattern's matrix with this data and its own index arrays (the caller's
        # to keep or prune): no re-validation, 0.4x the cost of the csc constructor
        J = copy.copy(self.Jpattern)
        J.data, J.indices, J.indptr = data, self.indices.copy(), self.indptr.copy()
        return R, J, a1x + 2 * omega * a2x
