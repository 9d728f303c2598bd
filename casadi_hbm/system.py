"""A general mechanical system with friction contacts: M x'' + C x' + K x = fn(x) + fe(t) (Eq. 1).

Nothing here is specific to the bladed disk.  Contact and excitation parameters are either
numbers or *names of system parameters*; the named parameters become symbolic inputs ``p`` of
the residual, so one built (or compiled) residual serves every design.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Mapping, Sequence, Union

import numpy as np
import scipy.sparse as sp

from ._validate import check_array, check_int, check_real
from .laws import Jenkins, get_law

ParamRef = Union[float, str, tuple]
"""A contact or excitation parameter: a number, the name of a system parameter, or for a
contact a scaled system parameter ``(name, factor)`` (the value ``factor * p[name]``; e.g. the
share of one node of a contact patch in the patch's total preload, which stays one design
parameter)."""


def split_ref(ref) -> tuple:
    """``(name, factor, constant)`` of a parameter reference: the value is ``factor * p[name]
    + constant`` (name None for a number)."""
    if isinstance(ref, str):
        return ref, 1.0, 0.0
    if isinstance(ref, tuple):
        return ref[0], float(ref[1]), 0.0
    return None, 0.0, float(ref)


def resolve_ref(ref, values: Mapping[str, float]) -> float:
    """The value of a parameter reference for the parameter values ``values`` (by name)."""
    name, factor, const = split_ref(ref)
    return const if name is None else factor * float(values[name])

CONTACT_PARAMS = Jenkins.params
"""The parameters of a Jenkins contact (kx, mu, n0, a0, phase)."""

CONTACT_RANGES = Jenkins.ranges
"""The one rule for the physical parameters of a Jenkins contact, ``name -> (lo, hi,
lo_open)`` (:attr:`casadi_hbm.laws.Jenkins.ranges`): kx >= 0 (kx = 0: the element transmits no
force, e.g. to switch a contact off), mu >= 0, N0 > 0 (a static load that presses the surfaces
together), A0 >= 0 (A0 > N0 is allowed: the contact then separates for part of the period,
Eq. 19), any phase.  It is checked for contact constants, for parameter values
(:meth:`MechanicalSystem.p`), by ``BladedDisk``, by study cases and by the CLI (with its flag
names), all through :func:`check_contact_param`."""


def check_contact_param(pname: str, value, label: str | None = None, hint: str = "") -> float:
    """``value`` of the contact parameter ``pname`` (one of CONTACT_PARAMS) checked against
    :data:`CONTACT_RANGES`; errors name ``label`` (default ``pname``), e.g. the CLI's "--n0"."""
    lo, hi, lo_open = CONTACT_RANGES[pname]
    return check_real(label or pname, value, lo=lo, hi=hi, lo_open=lo_open, hint=hint)


@dataclass(frozen=True)
class Contact:
    """A contact on the relative displacement ``r = b . x``: by default a Jenkins contact
    (kx, mu, n0, a0, phase); ``law`` names another registered contact law
    (:func:`casadi_hbm.register_law`), whose parameters go in ``law_params``.

    Each parameter is a number, the name of a system parameter, or ``(name, factor)``: that
    parameter scaled (:data:`ParamRef`).
    """

    b: np.ndarray
    """Row vector (ndof,) giving r = b . x (e.g. +1 on the root DOF, -1 on the disk DOF); for
    a law with d relative coordinates (``ncoord``, e.g. tangential and normal) a (d, ndof)
    matrix, one row per coordinate in the law's order."""
    kx: ParamRef = None
    """Tangential (stick) stiffness, N/m, >= 0."""
    mu: ParamRef = None
    """Friction coefficient, >= 0."""
    n0: ParamRef = None
    """Static normal load N0, N, > 0 (the instantaneous load N(t) <= 0 means separation)."""
    a0: ParamRef = 0.0
    """Amplitude of the normal-load fluctuation A0, N, >= 0 (Eq. 19)."""
    phase: ParamRef = 0.0
    """Phase of the fluctuation, rad: N(t) = N0 + A0 cos(w t + phase)."""
    law: str = "jenkins"
    """The contact law's registered name (casadi_hbm.laws)."""
    law_params: Mapping[str, ParamRef] = field(default_factory=dict)
    """Parameters of a law other than the Jenkins fields above, ``name -> number or parameter
    name``."""

    def ref(self, name: str) -> ParamRef:
        if name in self.law_params:
            return self.law_params[name]
        return getattr(self, name, None)


def contact_patch(b, law: str = "jenkins", **params) -> list:
    """The contacts of a patch of contact nodes, one :class:`Contact` per node, all with the
    same law (the residual maps the law over them in one call and assembles a sparse J: the
    cost grows with the number of nodes, benchmarks/patch.py).

    ``b``: the nodes' relative coordinates, (nnodes, ndof) for a one-coordinate law or
    (nnodes, d, ndof).  Each keyword is a parameter of the law: a number, a system parameter
    name or ``(name, factor)`` shared by every node, or a sequence of those, one per node
    (e.g. ``n0=[("N0", w) for w in weights]``: node shares of one total preload ``N0``, which
    stays one parameter of the residual and of the load optimisation)."""
    lw = get_law(law)
    b = np.asarray(b, dtype=float)
    if b.ndim != (2 if lw.ncoord == 1 else 3) or (lw.ncoord > 1 and b.shape[1] != lw.ncoord):
        raise ValueError(f"b has shape {b.shape}; allowed (nnodes, ndof) for a law with one "
                         f"coordinate, (nnodes, d, ndof) for d (law {law!r} has "
                         f"{lw.ncoord})")
    n = b.shape[0]
    unknown = sorted(set(params) - set(lw.params))
    if unknown:
        raise ValueError(f"contact_patch got {unknown}, which are not parameters of law "
                         f"{law!r} (parameters {list(lw.params)})")

    def per_node(name, v):
        ref = isinstance(v, tuple) and len(v) == 2 and isinstance(v[0], str)
        if isinstance(v, str) or ref or (not isinstance(v, (list, tuple)) and np.ndim(v) == 0):
            return [v] * n
        v = list(v)
        if len(v) != n:
            raise ValueError(f"{name} has {len(v)} values for {n} nodes; allowed one value or "
                             "one per node")
        return v

    cols = {k: per_node(k, v) for k, v in params.items()}
    out = []
    for i in range(n):
        vals = {k: v[i] for k, v in cols.items()}
        if law == Jenkins.name:
            out.append(Contact(b=b[i], **vals))
        else:
            out.append(Contact(b=b[i], law=law, law_params=vals))
    return out


@dataclass(frozen=True)
class CubicSpring:
    """A cubic (Duffing) spring force ``k3 * r^3`` on ``r = b . x``, evaluated by AFT too."""

    b: np.ndarray
    k3: ParamRef
    """Cubic stiffness, N/m^3 (a number or a parameter name)."""


@dataclass(frozen=True)
class Forcing:
    """Harmonic excitation ``scale * (cos_amp cos(h w t) + sin_amp sin(h w t))`` (or the mean,
    h = 0).  ``scale`` is a number or the name of a system parameter (e.g. "E0").  A residual
    whose harmonic set does not keep h refuses the system (a ValueError naming
    ``forcing[i].harmonic``): an excitation is never dropped silently."""

    harmonic: int
    cos_amp: np.ndarray
    sin_amp: np.ndarray | None = None
    scale: ParamRef = 1.0


@dataclass
class MechanicalSystem:
    """Linear structure (M, C, K; dense or scipy.sparse) with friction contacts and a
    periodic excitation given per harmonic.

    ``harmonic_terms`` are optional ``(dK, dC, g)`` triples adding ``g(h)*dK`` and ``g(h)*dC``
    to harmonic h only (used by the cyclic-symmetry reduction, where each harmonic sees its
    own nodal diameter).  ``dof_groups`` names sets of DOFs for records (e.g. "tip").

    ``harmonic_matrices``, instead of ``harmonic_terms``: a callable ``h -> (K_h, C_h, M_h)``
    giving the whole linear structure seen by harmonic h, complex Hermitian allowed (an FE
    sector reduced per nodal diameter, casadi_hbm.fe.sector: ``x = Re[(X_c - i X_s) e^{i h w
    t}]``, so harmonic h balances ``(K_h + i h w C_h - (h w)^2 M_h) (X_c - i X_s)``).  ``K``,
    ``C``, ``M`` are then harmonic 0's (real).  It should return the same tuple object for
    harmonics that share their matrices (a cache of the caller's): the condensation factors
    once per distinct tuple.
    """

    M: object
    C: object
    K: object
    contacts: Sequence[Contact] = ()
    forcing: Sequence[Forcing] = ()
    params: Mapping[str, float] = field(default_factory=dict)
    harmonic_terms: Sequence[tuple] = ()
    dof_groups: Mapping[str, Sequence[int]] = field(default_factory=dict)
    name: str = "system"
    cubic_springs: Sequence[CubicSpring] = ()
    harmonic_matrices: object = None

    def __post_init__(self):
        self.M = _matrix("M", self.M)
        n = self.M.shape[0]
        self.C = _matrix("C", self.C, n)
        self.K = _matrix("K", self.K, n)
        _check_spd("M", self.M)
        self.params = {str(k): check_real(f"params[{k!r}]", v) for k, v in dict(self.params).items()}
        self.contacts = tuple(self.contacts)
        for i, c in enumerate(self.contacts):
            if not isinstance(c, Contact):
                raise ValueError(f"contacts[{i}] must be a casadi_hbm.Contact")
            law = self._law(i, c)
            check_array(f"contacts[{i}].b", c.b,
                        shape=(n,) if law.ncoord == 1 else (law.ncoord, n),
                        hint="" if law.ncoord == 1 else f" (law {c.law!r} has {law.ncoord} "
                        "relative coordinates: one row of b each)")
            for pname in law.params:
                if c.ref(pname) is None:
                    raise ValueError(f"contacts[{i}].{pname} is required by its law "
                                     f"{c.law!r} (parameters {list(law.params)})")
                self._check_ref(f"contacts[{i}].{pname}", c.ref(pname), law, pname)
        self.cubic_springs = tuple(self.cubic_springs)
        for i, c in enumerate(self.cubic_springs):
            if not isinstance(c, CubicSpring):
                raise ValueError(f"cubic_springs[{i}] must be a casadi_hbm.CubicSpring")
            check_array(f"cubic_springs[{i}].b", c.b, shape=(n,))
            self._check_ref(f"cubic_springs[{i}].k3", c.k3)
        self.forcing = tuple(self.forcing)
        for i, f in enumerate(self.forcing):
            check_int(f"forcing[{i}].harmonic", f.harmonic, lo=0)
            check_array(f"forcing[{i}].cos_amp", f.cos_amp, shape=(n,))
            if f.sin_amp is not None:
                check_array(f"forcing[{i}].sin_amp", f.sin_amp, shape=(n,))
            self._check_ref(f"forcing[{i}].scale", f.scale)
        terms = []
        for i, t in enumerate(self.harmonic_terms):
            dK, dC, g = t
            if not callable(g):
                raise ValueError(f"harmonic_terms[{i}] must be (dK, dC, g) with g callable")
            terms.append((_matrix(f"harmonic_terms[{i}].dK", dK, n),
                          _matrix(f"harmonic_terms[{i}].dC", dC, n), g))
        self.harmonic_terms = tuple(terms)
        if self.harmonic_matrices is not None:
            if not callable(self.harmonic_matrices):
                raise ValueError("harmonic_matrices must be a callable h -> (K_h, C_h, M_h)")
            if terms:
                raise ValueError("give harmonic_terms or harmonic_matrices, not both (put the "
                                 "terms into the matrices)")
            self._hm_cache = {}
        self.dof_groups = {k: np.asarray(v, dtype=int) for k, v in dict(self.dof_groups).items()}
        for k, v in self.dof_groups.items():
            if v.size and (v.min() < 0 or v.max() >= n):
                raise ValueError(f"dof_groups[{k!r}] has indices outside [0, {n - 1}]")
        self.check_params(self.params)

    @staticmethod
    def _law(i, c):
        """The law of contact i, with its fields checked against the law's parameters."""
        law = get_law(c.law)
        extra = sorted(set(c.law_params) - set(law.params))
        if c.law != Jenkins.name:
            extra += [k for k in ("kx", "mu", "n0") if getattr(c, k) is not None
                      and k not in law.params]
        if extra:
            raise ValueError(f"contacts[{i}] sets {extra}, which are not parameters of its law "
                             f"{c.law!r} (parameters {list(law.params)})")
        return law

    def _check_ref(self, label, value, law=None, contact_param=None):
        """A number (in the range of ``contact_param`` of ``law``, if given), or the name of
        one of ``params``, or for a contact parameter ``(name, factor)``."""
        if isinstance(value, tuple) and contact_param is not None:
            if not (len(value) == 2 and isinstance(value[0], str)):
                raise ValueError(f"{label} = {value!r} must be a number, a parameter name or "
                                 "(parameter name, factor)")
            check_real(f"{label} factor", value[1])
            value = value[0]
        if isinstance(value, str):
            if value not in self.params:
                raise ValueError(f"{label} names parameter {value!r}, which is not in params "
                                 f"{sorted(self.params)}")
        elif contact_param is not None:
            law.check(contact_param, value, label)
        else:
            check_real(label, value)

    @property
    def ndof(self) -> int:
        return self.M.shape[0]

    @property
    def param_names(self) -> tuple[str, ...]:
        """Order of the symbolic parameter vector p of the residual."""
        return tuple(self.params)

    def p(self, **overrides) -> np.ndarray:
        """Parameter vector (defaults of ``params`` with ``overrides``), validated."""
        unknown = set(overrides) - set(self.params)
        if unknown:
            raise ValueError(f"unknown parameter(s) {sorted(unknown)}; "
                             f"this system has {list(self.params)}")
        vals = self.params | {k: check_real(k, v) for k, v in overrides.items()}
        self.check_params(vals)
        return np.array([vals[k] for k in self.params], dtype=float)

    def param_dict(self, p) -> dict:
        p = np.asarray(p, dtype=float).ravel()
        if p.size != len(self.params):
            raise ValueError(f"p must have {len(self.params)} entries {list(self.params)}, got {p.size}")
        return dict(zip(self.params, p))

    def check_params(self, vals: Mapping[str, float]):
        """Range checks of parameter values through the contacts that use them."""
        for i, c in enumerate(self.contacts):
            law = get_law(c.law)
            for pname in law.params:
                name, factor, _ = split_ref(c.ref(pname))
                if name is None:
                    continue
                if factor == 1.0:
                    law.check(pname, vals[name], name, hint=f"used as {pname} of contact {i}")
                else:
                    law.check(pname, factor * vals[name], f"{factor:g} x {name}",
                              hint=f"used as {pname} of contact {i}")

    def contact_law_values(self, p, contact: int) -> np.ndarray:
        """The numeric parameters of one contact for p, in its law's ``params`` order."""
        d = self.param_dict(p)
        c = self.contacts[contact]
        return np.array([resolve_ref(c.ref(n), d) for n in get_law(c.law).params])

    def contact_values(self, p) -> np.ndarray:
        """(ncontacts, 5) numeric contact parameters (kx, mu, n0, a0, phase) for p (Jenkins
        contacts; :meth:`contact_law_values` for any law)."""
        other = [i for i, c in enumerate(self.contacts) if c.law != Jenkins.name]
        if other:
            raise ValueError(f"contact_values gives the Jenkins parameters; contacts {other} "
                             "have another law (use contact_law_values)")
        d = self.param_dict(p)
        return np.array([[resolve_ref(c.ref(n), d) for n in CONTACT_PARAMS]
                         for c in self.contacts]).reshape(len(self.contacts), len(CONTACT_PARAMS))

    def contact_matrix(self) -> sp.csr_matrix:
        """(n_coords, ndof) matrix B whose rows are the contacts' relative coordinates: each
        contact's b (one row, or d rows for a law with d coordinates) in contact order."""
        if not self.contacts:
            return sp.csr_matrix((0, self.ndof))
        return sp.csr_matrix(np.vstack([np.atleast_2d(np.asarray(c.b, float))
                                        for c in self.contacts]))

    @property
    def contact_ncoords(self) -> tuple[int, ...]:
        """The number of relative coordinates of each contact (its law's ``ncoord``)."""
        return tuple(get_law(c.law).ncoord for c in self.contacts)

    @property
    def n_coords(self) -> int:
        """The contacts' relative coordinates in all (the rows of :meth:`contact_matrix`)."""
        return sum(self.contact_ncoords)

    def contact_rows(self, contact: int) -> slice:
        """The rows of :meth:`contact_matrix` that are contact ``contact``'s coordinates."""
        d = self.contact_ncoords
        lo = sum(d[:contact])
        return slice(lo, lo + d[contact])

    def bonded_matrix(self, k) -> sp.csr_matrix:
        """``B^T diag(k) B``: the stiffness of the contacts replaced by linear springs, ``k``
        one stiffness for every coordinate or one per coordinate (the rows of
        :meth:`contact_matrix`)."""
        B = self.contact_matrix()
        k = np.broadcast_to(np.asarray(k, dtype=float), (B.shape[0],))
        return sp.csr_matrix(B.T @ sp.diags(k) @ B)

    @property
    def per_harmonic(self) -> bool:
        """Whether the structure's matrices depend on the harmonic (``harmonic_terms`` or
        ``harmonic_matrices``)."""
        return bool(self.harmonic_terms) or self.harmonic_matrices is not None

    def harmonic_operator(self, h: int):
        """``(K_h, C_h, M_h)`` of harmonic h as scipy.sparse matrices (complex Hermitian for a
        ``harmonic_matrices`` system at a complex nodal diameter), checked once per h."""
        h = check_int("h", h, lo=0)
        if self.harmonic_matrices is None:
            K = self.K + sum(t[2](h) * t[0] for t in self.harmonic_terms)
            C = self.C + sum(t[2](h) * t[1] for t in self.harmonic_terms)
            return sp.csr_matrix(K), sp.csr_matrix(C), self.M
        if h in self._hm_cache:
            return self._hm_cache[h][1]
        raw = self.harmonic_matrices(h)
        try:
            K, C, M = raw
        except (TypeError, ValueError):
            raise ValueError(f"harmonic_matrices({h}) must return (K_h, C_h, M_h)") from None
        n = self.ndof
        out = []
        for name, A in (("K", K), ("C", C), ("M", M)):
            if A is None:
                A = sp.csr_matrix((n, n))
            A = sp.csr_matrix(A)
            if A.shape != (n, n):
                raise ValueError(f"harmonic_matrices({h}) gives {name}_h of shape {A.shape}; "
                                 f"allowed ({n}, {n}) like M")
            if A.nnz and not np.all(np.isfinite(A.data)):
                raise ValueError(f"harmonic_matrices({h}) gives a {name}_h that is not finite")
            scale = abs(A).max() if A.nnz else 0.0
            asym = abs(A - A.conj().T).max() if A.nnz else 0.0
            if asym > 1e-10 * max(scale, 1e-300):
                raise ValueError(f"harmonic_matrices({h}) gives a {name}_h that is not "
                                 f"Hermitian (max |A - A^H| = {asym:.3g})")
            if h == 0 and np.iscomplexobj(A.data) and A.nnz and abs(A.data.imag).max() > 0:
                raise ValueError(f"harmonic_matrices(0) gives a complex {name}_0: the static "
                                 "harmonic must be real (nodal diameter 0)")
            out.append(A.real.tocsr() if h == 0 else A)
        self._hm_cache[h] = (raw, tuple(out))
        return tuple(out)

    def harmonic_key(self, h: int):
        """A key equal for harmonics that see the same matrices (the condensation factors once
        per key)."""
        if self.harmonic_matrices is not None:
            self.harmonic_operator(h)
            return ("matrices", id(self._hm_cache[h][0]))
        return tuple(float(t[2](h)) for t in self.harmonic_terms)

    def dynamic_matrices(self, h: int, kx_bonded=None):
        """Dense (K_h, C_h, M_h) seen by harmonic h; with ``kx_bonded`` every contact is
        replaced by linear springs of that stiffness (one for all coordinates or one per
        coordinate; None: contacts removed)."""
        K, C, M = (a.toarray() for a in self.harmonic_operator(h))
        if kx_bonded is not None:
            K = K + self.bonded_matrix(kx_bonded).toarray()
        return K, C, M


def _matrix(name, A, n=None) -> sp.csr_matrix:
    if sp.issparse(A):
        A = sp.csr_matrix(A, dtype=float)
        data = A.data
    else:
        try:
            A = np.asarray(A, dtype=float)
        except (TypeError, ValueError):
            raise ValueError(f"{name} must be a numeric matrix") from None
        if A.ndim != 2:
            raise ValueError(f"{name} must be a 2-D matrix, got {A.ndim}-D")
        data = A
    if A.shape[0] != A.shape[1]:
        raise ValueError(f"{name} must be square, got shape {A.shape}")
    if n is not None and A.shape[0] != n:
        raise ValueError(f"{name} must be {n}x{n} like M, got {A.shape}")
    if not np.all(np.isfinite(data)):
        raise ValueError(f"{name} must be finite (it contains NaN or inf)")
    A = sp.csr_matrix(A)
    asym = abs(A - A.T).max() if A.nnz else 0.0
    scale = abs(A).max() if A.nnz else 0.0
    if asym > 1e-12 * max(scale, 1e-300):
        raise ValueError(f"{name} must be symmetric (max |{name} - {name}^T| = {asym:.3g})")
    return A


def _check_spd(name, A):
    if A.shape[0] > 4000:
        d = A.diagonal()
        if np.any(d <= 0):
            raise ValueError(f"{name} must be positive definite (diagonal entry <= 0)")
        return
    try:
        np.linalg.cholesky(A.toarray())
    except np.linalg.LinAlgError:
        raise ValueError(f"{name} must be symmetric positive definite "
                         "(e.g. every mass > 0)") from None
