"""Craig-Bampton reduction of sparse FE matrices onto boundary DOFs, and its truncation check.

The Craig-Bampton basis (Craig & Bampton, AIAA J. 6, 1968) keeps the boundary DOFs ``x_b``
(contact, force and response DOFs) physically and replaces the interior ``x_i`` by static
constraint modes and fixed-interface normal modes::

    [x_b]   [ I    0 ] [q_b]        Psi = -K_ii^-1 K_ib          (static constraint modes)
    [x_i] = [ Psi Phi] [q_m],       K_ii Phi = M_ii Phi Omega^2   (boundary clamped),
                                    Phi^H M_ii Phi = I

so that ``K_r = T^H K T = blockdiag(K_bb + K_bi Psi, Omega^2)`` (the static condensation on the
boundary, the modal stiffnesses) and ``M_r = T^H M T`` with ``I`` in its modal block.  The
reduced model's static receptance at the boundary is the full model's exactly (``K_bb + K_bi
Psi`` is the Schur complement of ``K_ii``); its dynamic receptance and frequencies converge
with the number of modes, which :func:`truncation_check` measures against the full model.

K and M may be real symmetric or complex Hermitian (the nodal-diameter-k matrices of a cyclic
sector, ``T_k^H K T_k``).  Everything interior goes through ONE sparse factorisation of
``K_ii``: the shift-invert Lanczos/Arnoldi of the fixed-interface modes (ARPACK at shift 0) and
the ``nb`` solves of the constraint modes.  Two backends (``solver=``, :data:`SOLVERS`):
SuperLU (scipy; an LU with symmetric-mode minimum-degree ordering, always there) and Intel MKL
PARDISO (the optional extra ``fe-fast``, through pypardiso's MKL: a supernodal Cholesky with
METIS nested dissection of the real symmetric or the complex Hermitian K_ii as it is, so a
nodal diameter costs one complex factor, not a real one of twice the size), chosen
automatically for large interiors when installed.

Scale: the blade-disk sector's per-ND reduction (benchmarks/fe_reduction.py --model blade:
FESector, EO 3, Nh 7 -> NDs 0, 3, 6, 9, 12; nb = 456 kept DOFs, 20 modes; one BLAS and one
MKL thread, each backend in its own process on the shared 2-core machine): at 3e4 DOFs SuperLU
103 CPU s and 3.3 GiB peak, PARDISO 52 CPU s and 1.9 GiB; at 1e5 DOFs SuperLU 673 CPU s (996 s
wall on the busy machine) and 17.3 GiB, PARDISO 276 CPU s (421 s wall) and 5.4 GiB (the table
in benchmarks/README.md; PARDISO after a cheaper residual check: 192 CPU s, 277 s wall,
5.4 GiB; on the machine quieter, 189 s wall at one MKL thread, 135 s at MKL's default of
two).  Per complex ND at 1e5 with PARDISO (the first run): factor ~18 s, eigen ~23 s,
constraint modes ~46 s, projection ~15 s (wall).  The factor's fill is about SuperLU's (8.7e7
against 9.9e7 L + U at 1e5); the gain is the supernodal BLAS-3 factorisation and solves.  On
the 3D hexahedral solid of the block benchmark with SuperLU (nb = 306, 30 modes): 4-6 CPU s at
1e4 DOFs, 2.4-3.7 CPU min and 6.2-7.4 GiB at 1e5.
"""
from __future__ import annotations

import resource
import time
from contextlib import contextmanager
from dataclasses import dataclass, field

import numpy as np
import scipy.linalg as sla
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from .._validate import check_int, check_real

F_MAX_MARGIN = 2.0
"""With ``f_max`` (the top of the band of interest, Hz), :func:`craig_bampton` keeps every
fixed-interface mode below ``F_MAX_MARGIN * f_max``: the usual rule of keeping the interior
modes up to 1.5-2 times the highest frequency of interest, at its safe end (the modes above
are represented by the constraint modes only quasi-statically; :func:`truncation_check`
measures what the rule leaves)."""

HERMITIAN_RTOL = 1e-10
"""K, M, C are accepted as Hermitian when max |A - A^H| <= HERMITIAN_RTOL * max |A|."""

COND_LIMIT = 1e-2 / np.finfo(float).eps
"""K_ii with a 1-norm condition estimate above this (~4.5e13) is taken as singular: a free
interior part.  Legitimate FE stiffnesses (3D solids ~h^-2, slender beams ~h^-4, stiff
penalty ties) stay far below; a rigid-body or mechanism mode gives ~1/eps and more."""

DENSE_INTERIOR_MAX = 4000
"""The fixed-interface eigenproblem is solved densely (scipy.linalg.eigh) only when ARPACK
cannot be used (n_modes >= n_interior - 1) and the interior has at most this many DOFs."""

SOLVE_BLOCK = 64
"""Constraint modes are solved in blocks of this many right-hand sides (the dense RHS block
is the only temporary of that stage)."""


RESIDUAL_PROBES = 4
"""The constraint modes' residual (``info["constraint_residual"]``) is measured on this many
random combinations of them."""


def _rss_mib() -> tuple[float, float]:
    """(current RSS, peak RSS of the process so far), MiB (Linux /proc; else the peak twice)."""
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    try:
        with open("/proc/self/statm") as f:
            cur = int(f.read().split()[1]) * resource.getpagesize() / 2**20
    except (OSError, ValueError, IndexError):
        cur = peak
    return cur, peak


@contextmanager
def _stage(stages: dict, name: str):
    t0, c0 = time.perf_counter(), time.process_time()
    rec = {}
    stages[name] = rec
    yield rec
    cur, peak = _rss_mib()
    rec.update(s=time.perf_counter() - t0, cpu_s=time.process_time() - c0, rss_mib=cur,
               peak_rss_mib=peak)


# -- input checks -------------------------------------------------------------------------------
def _matrix(name, A, n=None):
    if A is None:
        return None
    if not sp.issparse(A):
        try:
            A = np.asarray(A)
        except (TypeError, ValueError):
            raise ValueError(f"{name} must be a numeric matrix") from None
        if A.ndim != 2 or not (np.issubdtype(A.dtype, np.number)):
            raise ValueError(f"{name} must be a numeric 2-D matrix, got {A.ndim}-D {A.dtype}")
    A = sp.csr_matrix(A)
    A = A.astype(complex if np.iscomplexobj(A.data) else float)
    if A.shape[0] != A.shape[1] or (n is not None and A.shape[0] != n):
        want = f"{n}x{n} like K" if n is not None else "square"
        raise ValueError(f"{name} must be {want}, got shape {A.shape}")
    if A.nnz and not np.all(np.isfinite(A.data)):
        raise ValueError(f"{name} must be finite (it contains NaN or inf)")
    if A.nnz:
        asym = abs(A - A.conj().T).max()
        scale = abs(A).max()
        if asym > HERMITIAN_RTOL * scale:
            kind = "Hermitian (A = A^H)" if np.iscomplexobj(A.data) else "symmetric"
            raise ValueError(f"{name} must be {kind}: max |{name} - {name}^H| = {asym:.3g} "
                             f"for max |{name}| = {scale:.3g} (allowed relative "
                             f"{HERMITIAN_RTOL:g})")
    A.sum_duplicates()
    return A


def _boundary(boundary, n):
    try:
        b = np.asarray(boundary)
    except (TypeError, ValueError):
        raise ValueError("boundary must be a sequence of DOF indices") from None
    if b.ndim != 1:
        b = b.ravel() if b.ndim == 2 else b
    if b.ndim != 1 or b.size == 0:
        raise ValueError(f"boundary must be a non-empty 1-D sequence of DOF indices in [0, "
                         f"{n - 1}], got {b.size} entries")
    if not np.issubdtype(b.dtype, np.integer):
        raise ValueError(f"boundary must hold integer DOF indices, got dtype {b.dtype}")
    bad = b[(b < 0) | (b >= n)]
    if bad.size:
        raise ValueError(f"boundary has DOF indices out of range: {bad[:5].tolist()}; allowed "
                         f"0..{n - 1} (the model has {n} DOFs)")
    u, counts = np.unique(b, return_counts=True)
    if u.size != b.size:
        raise ValueError(f"boundary has repeated DOF indices: {u[counts > 1][:5].tolist()}")
    if b.size == n:
        raise ValueError(f"boundary holds all {n} DOFs: there is no interior to reduce")
    return b.astype(np.int64)


# -- sparse direct backends ---------------------------------------------------------------------
SOLVERS = ("auto", "superlu", "pardiso")
"""``solver=`` of :func:`craig_bampton`: "superlu" (scipy's SuperLU, always there), "pardiso"
(Intel MKL PARDISO through the optional extra ``fe-fast``: supernodal, METIS nested-dissection
ordering, real symmetric and complex Hermitian matrices factored natively as such) or "auto"
(PARDISO when it is installed and the interior has at least :data:`PARDISO_MIN_DOFS` DOFs,
else SuperLU)."""

PARDISO_MIN_DOFS = 5000
"""``solver="auto"`` uses PARDISO from this many interior DOFs on (below, SuperLU is as fast
and the small models keep their bit-for-bit results)."""


def _mkl_pardiso():
    """The ``pardiso`` entry point of MKL's runtime library, found by pypardiso (the extra
    ``fe-fast``), or None when that is not installed."""
    global _PARDISO
    if _PARDISO is None:
        try:
            import pypardiso
            lib = pypardiso.PyPardisoSolver().libmkl
        except (ImportError, OSError):
            _PARDISO = False
        else:
            import ctypes
            f = lib.pardiso
            i32p = ctypes.POINTER(ctypes.c_int32)
            f.argtypes = [ctypes.POINTER(ctypes.c_int64), i32p, i32p, i32p, i32p, i32p,
                          ctypes.c_void_p, i32p, i32p, i32p, i32p, i32p, i32p, ctypes.c_void_p,
                          ctypes.c_void_p, i32p]
            f.restype = None
            _PARDISO = f
    return _PARDISO or None


_PARDISO = None

_PARDISO_ERRORS = {-1: "input inconsistent", -2: "not enough memory", -3: "reordering problem",
                   -4: "zero or negative pivot (the matrix is not positive definite)",
                   -5: "unclassified internal error", -6: "reordering failed",
                   -7: "diagonal matrix is singular", -8: "32-bit integer overflow",
                   -9: "not enough memory for out-of-core", -10: "error opening OOC files",
                   -11: "read/write error with OOC files", -12: "pardiso_64 called from 32-bit "
                   "library"}


class PardisoFactor:
    """An MKL PARDISO factorisation of a sparse real symmetric or complex Hermitian matrix
    (its upper triangle, METIS nested-dissection ordering), with SuperLU's ``solve`` interface.
    ``definite``: the matrix is positive definite (Cholesky; a non-definite one raises
    RuntimeError), else Bunch-Kaufman pivoting (symmetric indefinite, e.g. a shifted pencil).
    The factor lives in PARDISO's memory until :meth:`free` (or garbage collection)."""

    def __init__(self, A, definite=True):
        import ctypes
        self._f = _mkl_pardiso()
        if self._f is None:
            raise ImportError('solver="pardiso" needs the extra fe-fast: pip install '
                              '"casadi-hbm[fe-fast]" (pypardiso and MKL)')
        A = sp.csr_matrix(A)
        self.n = n = A.shape[0]
        self.dtype = np.dtype(complex if np.iscomplexobj(A.data) else float)
        # the upper triangle with every diagonal entry stored, sorted, 0-based
        U = sp.triu(A, format="csr") + sp.diags(np.zeros(n, dtype=self.dtype), format="csr")
        U = sp.csr_matrix((U.data.astype(self.dtype), U.indices, U.indptr), shape=(n, n))
        U.sort_indices()
        if U.nnz >= 2**31:
            raise ValueError(f"the matrix has {U.nnz} upper-triangle entries: more than "
                             "PARDISO's 32-bit interface takes")
        self._a = np.ascontiguousarray(U.data)
        self._ia = U.indptr.astype(np.int32)
        self._ja = U.indices.astype(np.int32)
        cplx = self.dtype == complex
        self._mtype = (4 if cplx else 2) if definite else (-4 if cplx else -2)
        self._pt = np.zeros(64, dtype=np.int64)
        ip = np.zeros(64, dtype=np.int32)
        ip[0] = 1            # these settings, not the defaults
        ip[1] = 2            # METIS nested dissection
        ip[7] = 0            # iterative refinement only after perturbed pivots
        ip[9] = 8            # pivot perturbation 1e-8 (indefinite only)
        ip[17] = -1          # report the factor's nonzeros
        ip[20] = 1           # Bunch-Kaufman pivoting (indefinite only)
        ip[26] = 0           # no matrix checker
        ip[34] = 1           # 0-based indices
        self._iparm = ip
        self._c = ctypes
        self._live = True
        self._call(12, np.zeros(0, self.dtype), 0)          # analysis + factorisation
        self.nnz = int(ip[17])
        """Nonzeros of the factor (L, the upper triangle counted once)."""
        self.peak_kib = int(max(ip[14], ip[15] + ip[16]))
        """PARDISO's peak memory of the analysis / the factorisation and solve, KiB."""

    def _call(self, phase, b, nrhs):
        c = self._c
        i32 = lambda v: c.byref(c.c_int32(v))       # noqa: E731
        err = c.c_int32(0)
        x = np.zeros_like(b)
        perm = np.zeros(1, dtype=np.int32)
        self._f(self._pt.ctypes.data_as(c.POINTER(c.c_int64)), i32(1), i32(1),
                i32(self._mtype), i32(phase), i32(self.n), self._a.ctypes.data,
                self._ia.ctypes.data_as(c.POINTER(c.c_int32)),
                self._ja.ctypes.data_as(c.POINTER(c.c_int32)),
                perm.ctypes.data_as(c.POINTER(c.c_int32)), i32(max(nrhs, 1)),
                self._iparm.ctypes.data_as(c.POINTER(c.c_int32)), i32(0),
                b.ctypes.data if b.size else None, x.ctypes.data if x.size else None,
                c.byref(err))
        if err.value:
            if phase != -1:
                self.free()
            raise RuntimeError(f"PARDISO error {err.value} in phase {phase}: "
                               f"{_PARDISO_ERRORS.get(err.value, 'unknown')}")
        return x

    def solve(self, rhs, trans="N"):
        """A^-1 rhs, rhs (n,) or (n, k) (A is Hermitian: every ``trans`` is the same solve)."""
        if not self._live:
            raise RuntimeError("the PARDISO factor was freed")
        rhs = np.asarray(rhs)
        dt = np.result_type(rhs.dtype, self.dtype)
        if dt != self.dtype:            # a complex right-hand side of a real factor
            return self.solve(rhs.real) + 1j * self.solve(rhs.imag)
        b = np.asfortranarray(rhs, dtype=self.dtype)
        return self._call(33, b, 1 if b.ndim == 1 else b.shape[1])

    def free(self):
        """Release PARDISO's memory of this factor."""
        if getattr(self, "_live", False):
            self._live = False
            self._call(-1, np.zeros(0, self.dtype), 0)

    def __del__(self):
        try:
            self.free()
        except Exception:       # noqa: BLE001 - interpreter shutdown
            pass


# -- the interior factorisation -------------------------------------------------------------------
def _splu(A, pivot):
    return spla.splu(A.tocsc(), permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=pivot,
                     options={"SymmetricMode": True})


def _solver_op(lu, n, dtype):
    return spla.LinearOperator((n, n), matvec=lu.solve, rmatvec=lambda x: lu.solve(x, trans="H"),
                               dtype=dtype)


def _free_dofs(A, solve=None):
    """Interior positions where a near-null vector of A is large: the free part."""
    d = np.asarray(abs(A).sum(axis=1)).ravel()
    zero = np.flatnonzero(d == 0)
    if zero.size:
        return zero
    if solve is None:       # exactly singular: a shifted factor finds the null space
        shift = 1e-10 * abs(A.diagonal()).max()
        lu = _splu(A + shift * sp.identity(A.shape[0], format="csc"), 1.0)
        solve = lu.solve
    v = np.random.default_rng(0).standard_normal(A.shape[0]).astype(A.dtype)
    for _ in range(4):
        v = solve(v)
        v /= np.abs(v).max()
    return np.flatnonzero(np.abs(v) > 1e-3)


def _singular_error(A, interior, detail, solve=None):
    idx = interior[_free_dofs(A, solve)]
    shown = ", ".join(map(str, idx[:10].tolist())) + (" ..." if idx.size > 10 else "")
    return ValueError(
        f"K_ii (the stiffness of the interior: every DOF not in boundary) is singular "
        f"({detail}): {idx.size} interior DOFs move freely, global DOFs {shown} (a rigid-body "
        "or mechanism motion that the boundary DOFs do not hold); constrain that part or add "
        "some of its DOFs to boundary")


def _pick_solver(solver, n):
    """The backend "superlu" or "pardiso" that ``solver`` (one of :data:`SOLVERS`) means for an
    n-DOF interior."""
    if solver not in SOLVERS:
        raise ValueError(f"solver = {solver!r} is not allowed; allowed {list(SOLVERS)}")
    if solver == "auto":
        return "pardiso" if n >= PARDISO_MIN_DOFS and _mkl_pardiso() is not None else "superlu"
    if solver == "pardiso" and _mkl_pardiso() is None:
        raise ImportError('solver="pardiso" needs the extra fe-fast: pip install '
                          '"casadi-hbm[fe-fast]" (pypardiso and MKL)')
    return solver


def _factor(A, solver, pivot):
    """A sparse factor of the Hermitian A with a ``solve``: SuperLU (``pivot`` its diagonal
    pivot threshold) or PARDISO (Cholesky with ``pivot`` 0, else or when A is not definite
    Bunch-Kaufman)."""
    if solver == "superlu":
        return _splu(A, pivot)
    if pivot == 0.0:
        try:
            return PardisoFactor(A, definite=True)
        except RuntimeError:                       # not positive definite: pivot
            pass
    return PardisoFactor(A, definite=False)


def _factor_nnz(lu):
    """L + U nonzeros (PARDISO stores L only: U = L^H counted as well)."""
    if isinstance(lu, PardisoFactor):
        return 2 * lu.nnz - lu.n
    return int(lu.L.nnz + lu.U.nnz)


def _free(lu):
    if isinstance(lu, PardisoFactor):
        lu.free()


def _factor_interior(Kii, interior, solver="superlu"):
    try:
        lu = _factor(Kii, solver, 0.0)
    except RuntimeError as e:                      # SuperLU: "Factor is exactly singular"
        raise _singular_error(Kii, interior, str(e)) from None
    op = _solver_op(lu, Kii.shape[0], Kii.dtype)
    cond = spla.onenormest(op) * spla.norm(Kii, 1)
    if not np.isfinite(cond) or cond > COND_LIMIT:
        raise _singular_error(Kii, interior, f"1-norm condition estimate {cond:.2e} > "
                              f"{COND_LIMIT:.1e}", lu.solve)
    return lu, float(cond)


# -- fixed-interface modes ------------------------------------------------------------------------
def _rayleigh_ritz(Kii, Mii, Phi):
    """M-orthonormal modes with exactly diagonal projections from ARPACK's vectors (complex
    Arnoldi vectors of a Hermitian pencil are not M-orthogonal within a cluster)."""
    Kp = Phi.conj().T @ (Kii @ Phi)
    Mp = Phi.conj().T @ (Mii @ Phi)
    lam, V = sla.eigh((Kp + Kp.conj().T) / 2, (Mp + Mp.conj().T) / 2)
    return lam, Phi @ V


def _arpack(Kii, Mii, k, sigma, op):
    n = Kii.shape[0]
    v0 = np.random.default_rng(0).standard_normal(n).astype(Kii.dtype)
    try:
        lam, Phi = spla.eigsh(Kii, k=k, M=Mii, sigma=sigma, which="LM", OPinv=op, v0=v0)
    except spla.ArpackNoConvergence as e:
        raise RuntimeError(f"ARPACK found only {len(e.eigenvalues)} of the {k} fixed-interface "
                           "modes asked; lower n_modes or f_max") from None
    lam, Phi = _rayleigh_ritz(Kii, Mii, Phi)
    return lam, Phi


def _dense_modes(Kii, Mii, name):
    if Kii.shape[0] > DENSE_INTERIOR_MAX:
        raise ValueError(f"{name} asks for (nearly) every interior mode of a {Kii.shape[0]}-DOF "
                         f"interior; allowed at most {Kii.shape[0] - 2} (ARPACK) unless the "
                         f"interior has <= {DENSE_INTERIOR_MAX} DOFs")
    return sla.eigh(Kii.toarray(), Mii.toarray())


def _fixed_interface_modes(Kii, Mii, lu, n_modes, f_max, sigma, info, solver="superlu"):
    ni = Kii.shape[0]
    lus = None
    if sigma == 0.0:
        op = _solver_op(lu, ni, Kii.dtype)
    else:
        try:
            lus = _factor(Kii - sigma * Mii, solver, 0.1)
        except RuntimeError as e:
            raise ValueError(f"K_ii - sigma M_ii is singular at sigma = {sigma:g} ({e}); "
                             "move sigma off the eigenvalue") from None
        op = _solver_op(lus, ni, Kii.dtype)
    arpack_max = ni - 2
    if n_modes is not None:
        if n_modes == 0:
            return np.zeros(0), np.zeros((ni, 0), dtype=Kii.dtype)
        if n_modes <= arpack_max:
            info["eigen_solver"] = "arpack"
            lam, Phi = _arpack(Kii, Mii, n_modes, sigma, op)
        else:
            info["eigen_solver"] = "dense"
            lam, Phi = _dense_modes(Kii, Mii, "n_modes")
        order = np.argsort(np.abs(lam - sigma), kind="stable")[:n_modes]
        order = order[np.argsort(lam[order], kind="stable")]
        return lam[order], Phi[:, order]
    cut = (2 * np.pi * F_MAX_MARGIN * f_max) ** 2
    k = min(16, arpack_max)
    info["eigen_solver"] = "arpack"
    while True:
        if k < 1:
            lam, Phi = _dense_modes(Kii, Mii, "f_max")
            info["eigen_solver"] = "dense"
            break
        lam, Phi = _arpack(Kii, Mii, k, sigma, op)
        if lam.max() > cut:
            break
        if k == arpack_max:
            if ni <= DENSE_INTERIOR_MAX:
                lam, Phi = _dense_modes(Kii, Mii, "f_max")
                info["eigen_solver"] = "dense"
                break
            raise ValueError(f"f_max = {f_max:g} Hz keeps more than {arpack_max} fixed-"
                             f"interface modes (all below {F_MAX_MARGIN:g} f_max); lower it")
        k = min(2 * k, arpack_max)
    keep = lam <= cut
    return lam[keep], Phi[:, keep]


def _hz(lam):
    lam = np.asarray(lam, dtype=float)
    return np.sign(lam) * np.sqrt(np.abs(lam)) / (2 * np.pi)


def _herm(A):
    return (A + A.conj().T) / 2


# -- the result ----------------------------------------------------------------------------------
@dataclass
class CBReduction:
    """A Craig-Bampton reduced model.  Reduced coordinates ``q = (q_b, q_m)``: the ``nb``
    boundary DOFs in the order given, then the ``n_modes`` modal coordinates.

    The basis is kept memory-lean: only its interior rows, ``Psi`` (n_i x nb) and ``Phi`` (n_i x
    m), are stored (its boundary rows are ``[I 0]``); :attr:`T` builds the dense n x (nb + m)
    matrix on request, and :meth:`expand` never forms it (at 1e5 DOFs and 350 reduced
    coordinates T alone is 0.28 GB real, 0.56 GB complex)."""

    K: np.ndarray
    """(nb + m) square reduced stiffness: blockdiag(K_bb + K_bi Psi, diag(omega^2))."""
    M: np.ndarray
    """(nb + m) square reduced mass T^H M T (identity in the modal block)."""
    C: np.ndarray | None
    """T^H C T when C was given."""
    boundary: np.ndarray
    """The boundary DOFs (global indices), in the order of the first nb reduced DOFs."""
    interior: np.ndarray
    """The interior DOFs (global indices, increasing): the rows of Psi and Phi."""
    fixed_interface_hz: np.ndarray
    """The kept fixed-interface natural frequencies, Hz (increasing)."""
    Psi: np.ndarray = field(repr=False)
    """Static constraint modes, interior rows: -K_ii^-1 K_ib."""
    Phi: np.ndarray = field(repr=False)
    """Mass-normalised fixed-interface modes, interior rows."""
    n: int = 0
    """DOFs of the full model."""
    stages: dict = field(default_factory=dict)
    """Per stage ("factor", "eigen", "constraint", "projection"): ``s`` wall seconds,
    ``cpu_s`` the process's CPU seconds (all threads; below ``s`` on a busy machine),
    ``rss_mib`` resident memory after it and ``peak_rss_mib`` the process's peak so far
    (MiB); "factor" also has ``lu_nnz`` (L + U nonzeros) and ``cond_1`` (K_ii's 1-norm
    condition estimate); "total" the whole call."""
    info: dict = field(default_factory=dict)
    """``solver`` (the sparse backend that ran: "superlu" or "pardiso"), ``eigen_solver``
    ("arpack" or "dense"), ``sigma``, ``f_cut_hz`` (with f_max),
    ``constraint_residual`` (max |(K_ii Psi + K_ib) z| / max |K_ib z| over
    :data:`RESIDUAL_PROBES` random vectors z)."""

    @property
    def nb(self) -> int:
        return int(self.boundary.size)

    @property
    def n_modes(self) -> int:
        return int(self.Phi.shape[1])

    @property
    def size(self) -> int:
        """nb + n_modes, the reduced model's size."""
        return self.nb + self.n_modes

    @property
    def T(self) -> np.ndarray:
        """The dense basis n x (nb + m), x = T q (built on each access)."""
        T = np.zeros((self.n, self.size), dtype=np.result_type(self.Psi, self.Phi))
        T[self.boundary, np.arange(self.nb)] = 1.0
        T[self.interior, :self.nb] = self.Psi
        T[self.interior, self.nb:] = self.Phi
        return T

    def expand(self, q) -> np.ndarray:
        """Full DOFs x = T q of reduced coordinates q, shape (nb + m,) or (nb + m, k)."""
        q = np.asarray(q)
        if q.shape[:1] != (self.size,) or q.ndim > 2:
            raise ValueError(f"q must have shape ({self.size},) or ({self.size}, k) (nb = "
                             f"{self.nb} boundary DOFs + {self.n_modes} modes), got {q.shape}")
        x = np.zeros((self.n,) + q.shape[1:], dtype=np.result_type(q, self.Psi, self.Phi))
        x[self.boundary] = q[:self.nb]
        x[self.interior] = self.Psi @ q[:self.nb] + self.Phi @ q[self.nb:]
        return x

    def reduce_force(self, f) -> np.ndarray:
        """T^H f of a full load vector (n,) or (n, k): the generalised forces on q."""
        f = np.asarray(f)
        if f.shape[:1] != (self.n,):
            raise ValueError(f"f must have {self.n} rows (the full model's DOFs), got {f.shape}")
        fi = f[self.interior]
        return np.concatenate([f[self.boundary] + self.Psi.conj().T @ fi,
                               self.Phi.conj().T @ fi])

    def reduce_rows(self, B) -> np.ndarray:
        """B T of rows acting on x, (n,) or (k, n): e.g. a contact's relative coordinate
        r = b . x = (b T) . q."""
        B = np.asarray(B)
        if B.shape[-1:] != (self.n,):
            raise ValueError(f"B must have {self.n} columns (the full model's DOFs), got "
                             f"{B.shape}")
        Bi = B[..., self.interior]
        return np.concatenate([B[..., self.boundary] + Bi @ self.Psi, Bi @ self.Phi], axis=-1)

    def __repr__(self):
        t = self.stages.get("total", {}).get("s", float("nan"))
        return (f"CBReduction(n={self.n}, nb={self.nb}, n_modes={self.n_modes}, "
                f"dtype={self.K.dtype}, {t:.3g} s)")


def craig_bampton(K, M, boundary, n_modes=None, f_max=None, C=None, sigma=None,
                  solver="auto") -> CBReduction:
    """Craig-Bampton reduction of (K, M[, C]) onto the DOFs ``boundary`` (indices, kept
    physically in this order) plus fixed-interface normal modes.

    ``n_modes``: the number of fixed-interface modes (0: Guyan static condensation), or
    ``f_max`` (Hz, the top of the band of interest): every fixed-interface mode below
    :data:`F_MAX_MARGIN` * f_max; exactly one of the two.  ``sigma``: the eigenvalue shift,
    (rad/s)^2, of the shift-invert eigensolver; None or 0 (the default) reuses the factor of
    K_ii, the modes nearest sigma are kept (with ``f_max`` sigma must be <= 0, so that they
    are the lowest).  K, M, C: sparse or dense, real symmetric or complex Hermitian.
    ``solver``: the sparse direct backend of the interior, one of :data:`SOLVERS` ("auto":
    MKL PARDISO when the extra ``fe-fast`` is installed and the interior is large, else
    SuperLU); ``.info["solver"]`` says which ran.

    Cost: one sparse factorisation of K_ii, ARPACK shift-invert on it, nb block solves for the
    constraint modes, dense products n_i x (nb + m); times and memory per stage are in
    ``.stages``.  The factor is freed on return."""
    t_all, c_all = time.perf_counter(), time.process_time()
    K = _matrix("K", K)
    n = K.shape[0]
    M = _matrix("M", M, n)
    C = _matrix("C", C, n)
    b = _boundary(boundary, n)
    if (n_modes is None) == (f_max is None):
        raise ValueError("give exactly one of n_modes (the number of fixed-interface modes) or "
                         "f_max (Hz: keep the modes below "
                         f"{F_MAX_MARGIN:g} f_max), got "
                         f"{'both' if n_modes is not None else 'neither'}")
    interior = np.setdiff1d(np.arange(n), b)
    ni = interior.size
    if n_modes is not None:
        n_modes = check_int("n_modes", n_modes, lo=0, hi=ni,
                            hint=f"the interior has {ni} DOFs")
    else:
        f_max = check_real("f_max", f_max, lo=0, lo_open=True)
    sigma = 0.0 if sigma is None else check_real("sigma", sigma)
    backend = _pick_solver(solver, ni)
    if f_max is not None and sigma > 0:
        raise ValueError(f"sigma = {sigma:g} must be <= 0 with f_max (the modes below the cut "
                         "are found upwards from a shift at or below the spectrum)")
    cplx = any(A is not None and np.iscomplexobj(A.data) for A in (K, M, C))
    dt = complex if cplx else float
    K, M = K.astype(dt), M.astype(dt)
    C = None if C is None else C.astype(dt)

    stages, info = {}, {"sigma": sigma, "solver": backend}
    with _stage(stages, "factor") as rec:
        Kr_rows = K[interior]
        Kii = Kr_rows[:, interior].tocsc()
        Kib = Kr_rows[:, b].tocsc()
        del Kr_rows
        lu, cond = _factor_interior(Kii, interior, backend)
        rec.update(lu_nnz=_factor_nnz(lu), cond_1=cond, n_interior=int(ni))
    Mi_rows = M[interior]
    Mii = Mi_rows[:, interior].tocsr()
    del Mi_rows
    with _stage(stages, "eigen") as rec:
        if f_max is not None:
            info["f_cut_hz"] = F_MAX_MARGIN * f_max
        lam, Phi = _fixed_interface_modes(Kii.tocsr(), Mii, lu, n_modes, f_max, sigma, info,
                                          backend)
        rec["n_modes"] = int(lam.size)
    with _stage(stages, "constraint") as rec:
        nb = b.size
        Psi = np.empty((ni, nb), dtype=dt)
        for j in range(0, nb, SOLVE_BLOCK):
            Psi[:, j:j + SOLVE_BLOCK] = -lu.solve(Kib[:, j:j + SOLVE_BLOCK].toarray())
        # the residual of RESIDUAL_PROBES random combinations of the columns (one sparse
        # product with a few vectors instead of K_ii Psi: that cost a quarter of the solves)
        Z = np.random.default_rng(2).standard_normal((nb, RESIDUAL_PROBES))
        KZ = Kib @ Z
        res = np.abs(Kii @ (Psi @ Z) + KZ).max()
        info["constraint_residual"] = float(res / (np.abs(KZ).max() if Kib.nnz else 1.0))
        _free(lu)
        del lu
    with _stage(stages, "projection"):
        Kr = _project_k(K, b, interior, Kib, Psi, lam)
        Mr = _project(M, b, interior, Psi, Phi, Mii)
        Cr = None if C is None else _project(C, b, interior, Psi, Phi)
    cur, peak = _rss_mib()
    stages["total"] = dict(s=time.perf_counter() - t_all, cpu_s=time.process_time() - c_all,
                           rss_mib=cur, peak_rss_mib=peak)
    return CBReduction(K=Kr, M=Mr, C=Cr, boundary=b, interior=interior,
                       fixed_interface_hz=_hz(lam), Psi=Psi, Phi=Phi, n=n, stages=stages,
                       info=info)


def _project_k(K, b, interior, Kib, Psi, lam):
    """T^H K T in closed form: K_bb + K_bi Psi (= K_bb - K_bi K_ii^-1 K_ib) and diag(lam),
    zero coupling (K_bi + Psi^H K_ii) Phi = 0: no cancellation of the large Psi^H K_ii Psi."""
    nb, m = b.size, lam.size
    Kr = np.zeros((nb + m, nb + m), dtype=Psi.dtype)
    Kbb = K[b][:, b].toarray()
    Kr[:nb, :nb] = _herm(Kbb + Kib.conj().T @ Psi)
    Kr[nb:, nb:] = np.diag(lam)
    return Kr


def _project(A, b, interior, Psi, Phi, Aii=None):
    """T^H A T of a Hermitian sparse A, blockwise (the dense temporaries are n_i x nb and
    n_i x m)."""
    nb, m = b.size, Phi.shape[1]
    rows_b = A[b]
    Abb = rows_b[:, b].toarray()
    Abi = rows_b[:, interior]
    if Aii is None:
        Aii = A[interior][:, interior].tocsr()
    AP = Aii @ Psi
    W = Abi @ Psi
    out = np.zeros((nb + m, nb + m), dtype=np.result_type(Psi, A.dtype))
    out[:nb, :nb] = Abb + W + W.conj().T + Psi.conj().T @ AP
    if m:
        APhi = Aii @ Phi
        out[:nb, nb:] = Abi @ Phi + Psi.conj().T @ APhi
        out[nb:, :nb] = out[:nb, nb:].conj().T
        out[nb:, nb:] = Phi.conj().T @ APhi
    return _herm(out)


# -- the truncation check -------------------------------------------------------------------------
@dataclass
class TruncationCheck:
    """The reduced model against the full one (:func:`truncation_check`); ``str()`` is a
    small table."""

    f_max_hz: float
    f_full_hz: np.ndarray
    """The full model's natural frequencies compared (shift-invert), Hz."""
    f_reduced_hz: np.ndarray
    """The reduced model's (boundary free), same count, Hz."""
    rel_err: np.ndarray
    """(f_reduced - f_full) / f_full (>= 0 up to round-off: CB is a Rayleigh-Ritz basis);
    rigid-body modes (f_full < 1e-6 f_max) relative to f_max instead."""
    static_rel_err: float
    """||G_r - G||_F / ||G||_F of the static receptance at the boundary (nb x nb); nan when
    the full K is singular (a free structure has none)."""
    dynamic_f_hz: float
    dynamic_rel_err: float
    """The same for the dynamic receptance (K - w^2 M [+ i w C])^-1 at dynamic_f_hz."""
    nb: int
    n_modes: int
    full_s: float
    """Seconds spent on the full model's eigenproblem and solves."""

    @property
    def max_rel_err(self) -> float:
        return float(np.max(np.abs(self.rel_err))) if self.rel_err.size else 0.0

    def __str__(self):
        lines = [f"Craig-Bampton truncation check: {self.nb} boundary DOFs + {self.n_modes} "
                 f"modes, band 0-{self.f_max_hz:g} Hz",
                 f"{'mode':>5} {'full Hz':>14} {'reduced Hz':>14} {'rel err':>10}"]
        for j, (a, r, e) in enumerate(zip(self.f_full_hz, self.f_reduced_hz, self.rel_err)):
            lines.append(f"{j + 1:>5} {a:>14.6g} {r:>14.6g} {e:>10.2e}")
        lines.append(f"static receptance at the boundary:  rel err {self.static_rel_err:.2e} "
                     "(exact in Craig-Bampton)")
        lines.append(f"dynamic receptance at {self.dynamic_f_hz:.6g} Hz: rel err "
                     f"{self.dynamic_rel_err:.2e}")
        return "\n".join(lines)


def _full_frequencies(K, M, f_max, n):
    """The full model's lowest natural frequencies, Hz: all below f_max (or the lowest n), by
    shift-invert from a shift below the spectrum (a free structure's K is singular)."""
    N = K.shape[0]
    sigma = -(2 * np.pi * 0.1 * f_max) ** 2
    lu = _splu(K - sigma * M, 0.1)
    op = _solver_op(lu, N, K.dtype)
    cut = (2 * np.pi * f_max) ** 2
    lim = N - 2
    k = min(n if n is not None else 12, lim)
    while True:
        if k >= lim and N <= DENSE_INTERIOR_MAX:
            lam = sla.eigh(K.toarray(), M.toarray(), eigvals_only=True)
        else:
            v0 = np.random.default_rng(1).standard_normal(N).astype(K.dtype)
            lam = np.sort(spla.eigsh(K, k=k, M=M, sigma=sigma, which="LM", OPinv=op, v0=v0,
                                     return_eigenvectors=False))
        if n is not None:
            return _hz(lam[:n])
        if lam.max() > cut or k >= lim:
            return _hz(lam[lam <= cut])
        k = min(2 * k, lim)


def _receptance_err(Afull, Ared, b, nb):
    N = Afull.shape[0]
    E = sp.csc_matrix((np.ones(nb), (b, np.arange(nb))), shape=(N, nb)).toarray()
    try:
        G = spla.splu(Afull.tocsc(), permc_spec="MMD_AT_PLUS_A").solve(E.astype(Afull.dtype))[b]
    except RuntimeError:
        return float("nan")
    Er = np.zeros((Ared.shape[0], nb))
    Er[:nb] = np.eye(nb)
    Gr = np.linalg.solve(Ared, Er)[:nb]
    return float(np.linalg.norm(Gr - G) / np.linalg.norm(G))


def truncation_check(cb: CBReduction, K, M, f_max, n=None, C=None, f_test_hz=None
                     ) -> TruncationCheck:
    """The reduced model ``cb`` against the full (K, M[, C]) up to ``f_max`` Hz.

    - Natural frequencies, boundary free: the reduced model's (all, dense) against the full
      model's lowest (ARPACK shift-invert): every full one below f_max, or the lowest ``n``.
    - The static receptance K^-1 at the boundary DOFs (exact in Craig-Bampton: checks it).
    - The dynamic receptance at ``f_test_hz``: by default the midpoint of the two highest full
      frequencies below f_max (0 and the only one if one, f_max / 2 if none): near the top of
      the band, away from resonances; the full one by a direct sparse LU."""
    t0 = time.perf_counter()
    K = _matrix("K", K, cb.n)
    M = _matrix("M", M, cb.n)
    C = _matrix("C", C, cb.n)
    f_max = check_real("f_max", f_max, lo=0, lo_open=True)
    if n is not None:
        n = check_int("n", n, lo=1, hi=cb.size, hint="at most the reduced model's size")
    dt = np.result_type(K.dtype, M.dtype, cb.K.dtype, *(() if C is None else (C.dtype,)))
    K, M = K.astype(dt), M.astype(dt)
    f_full = _full_frequencies(K, M, f_max, n)
    lam_r = sla.eigh(cb.K, cb.M, eigvals_only=True)
    k = min(f_full.size, lam_r.size)
    f_full, f_red = f_full[:k], _hz(lam_r[:k])
    den = np.where(np.abs(f_full) < 1e-6 * f_max, f_max, np.abs(f_full))
    rel = (f_red - f_full) / den
    b, nb = cb.boundary, cb.nb
    static = _receptance_err(K, cb.K, b, nb)
    if f_test_hz is None:
        pts = np.concatenate([[0.0], f_full[f_full < f_max]])
        f_test_hz = 0.5 * (pts[-2] + pts[-1]) if pts.size >= 2 else 0.5 * f_max
    f_test_hz = check_real("f_test_hz", f_test_hz, lo=0)
    w = 2 * np.pi * f_test_hz
    Af = K - w ** 2 * M
    Ar = cb.K - w ** 2 * cb.M
    if C is not None:
        if cb.C is None:
            raise ValueError("C is given but cb was reduced without C; reduce C too")
        Af = Af + 1j * w * C
        Ar = Ar + 1j * w * cb.C
    dyn = _receptance_err(Af, Ar, b, nb)
    return TruncationCheck(f_max_hz=f_max, f_full_hz=f_full, f_reduced_hz=f_red, rel_err=rel,
                           static_rel_err=static, dynamic_f_hz=f_test_hz, dynamic_rel_err=dyn,
                           nb=nb, n_modes=cb.n_modes, full_s=time.perf_counter() - t0)
