"""Harmonic layout, DFT matrices and the linear dynamic stiffness A(omega) (Eqs. 2-8).

Layout (used everywhere in casadi_hbm)
--------------------------------------
A layout keeps a *set* of harmonics, ``harmonics`` (sorted, distinct, >= 0; by default
0, 1, ..., Nh; any other set such as the odd ones only, or 0..7 plus a band around a resonant
harmonic, is allowed).  Per DOF the real coefficients are ordered by harmonic: ``X0`` if 0 is
kept, then ``(Xhc, Xhs)`` for every kept h > 0, e.g. ``[X0, X1c, X1s, X2c, X2s, ..., XNhc,
XNhs]`` for 0..Nh, with ``x(t) = X0 + sum_h (Xhc cos(h w t) + Xhs sin(h w t))`` (Eq. 2).  The
global vector is **DOF-major**: ``X[i*ncoef + k]`` is coefficient ``k`` of DOF ``i``, i.e.
``X.reshape(ndof, ncoef)`` gives one row per DOF.  DOF-major ordering keeps the Jacobian
banded for natural-ordering sparse solvers (see docs/design-notes.md).  Everything else asks
the layout (``ncoef``, ``harmonic_of_coef``, ``cos_index``/``sin_index``, ``idft``, ``dft``,
``deriv``): no module assumes 0..Nh.

Time samples are ``theta_n = 2*pi*n/Nt`` (``t_n = theta_n/omega``), n = 0..Nt-1.
"""
from __future__ import annotations

import numbers
from dataclasses import dataclass
from functools import cached_property

import numpy as np
import scipy.sparse as sp

from ._validate import check_int

NH_MAX = 200
"""Largest number of retained harmonics Nh."""
NT_MAX = 1 << 16
"""Largest number of AFT time samples Nt."""


def check_nh_nt(nh, nt, nh_name="nh", nt_name="nt"):
    """The one rule for Nh and Nt (layouts, studies, optimisation, the CLI with its flag names):
    Nh in [1, NH_MAX], Nt in [2 Nh + 1, NT_MAX]."""
    nh = check_int(nh_name, nh, lo=1, hi=NH_MAX)
    nt = check_int(nt_name, nt, lo=2 * nh + 1, hi=NT_MAX,
                   hint=f"Nt must be >= 2*Nh+1 = {2 * nh + 1} to avoid aliasing")
    return nh, nt


def check_harmonics(harmonics, name="harmonics") -> tuple:
    """A harmonic set as a sorted tuple of distinct ints in [0, NH_MAX] with at least one
    h >= 1 (0, the mean, is optional); errors name ``name``."""
    if isinstance(harmonics, (str, bytes)) or not hasattr(harmonics, "__iter__"):
        raise ValueError(f"{name} must be a sequence of harmonic numbers (e.g. (1, 3, 5)) or "
                         f"parse_harmonics('0-7,25-31'), got {harmonics!r}")
    hs = []
    for h in harmonics:
        if isinstance(h, bool) or not isinstance(h, numbers.Integral):
            raise ValueError(f"{name} must hold integers, got {h!r}")
        hs.append(check_int(f"{name} entry", int(h), lo=0, hi=NH_MAX))
    dup = sorted({h for h in hs if hs.count(h) > 1})
    if dup:
        raise ValueError(f"{name} must hold distinct harmonics; repeated: {dup}")
    hs = tuple(sorted(hs))
    if not hs or hs[-1] < 1:
        raise ValueError(f"{name} = {hs} must contain at least one harmonic >= 1")
    return hs


def harmonic_set(spec, name="harmonics") -> tuple:
    """The harmonics of ``spec``: an int Nh means 0..Nh, a :class:`HarmonicLayout` its set, a
    sequence the checked set (:func:`check_harmonics`)."""
    if isinstance(spec, HarmonicLayout):
        return spec.harmonics
    if isinstance(spec, numbers.Integral) and not isinstance(spec, bool):
        return tuple(range(check_int("nh", spec, lo=1, hi=NH_MAX) + 1))
    return check_harmonics(spec, name)


def harmonic_label(harmonics) -> str:
    """A harmonic set as a short string, ranges compressed: '0-7', '1,3,5,7', '0-7,25-31'
    (:func:`parse_harmonics` reads it back)."""
    hs = check_harmonics(harmonics)
    runs = []
    start = prev = hs[0]
    for h in hs[1:] + (None,):
        if h is not None and h == prev + 1:
            prev = h
            continue
        runs.append(str(start) if start == prev else f"{start}-{prev}")
        if h is not None:
            start = prev = h
    return ",".join(runs)


def parse_harmonics(text: str, name: str = "harmonics") -> tuple:
    """A harmonic set from a user string: comma-separated items, each a harmonic ``5``, an
    inclusive range ``0-7``, or ``odd:N`` / ``even:N`` (the odd harmonics 1, 3, ... <= N; the
    even ones 0, 2, ... <= N; ``odd:A-B`` within [A, B]).  Items are merged (union):
    ``"0-7,25-31"``, ``"odd:31"``, ``"odd:31,0"``.  Clear ``ValueError`` naming ``name`` (for
    the CLI: the flag, e.g. "--harmonics") on anything else."""
    if not isinstance(text, str) or not text.strip():
        raise ValueError(f"{name} must be a non-empty list like '0-7,25-31' or 'odd:31', "
                         f"got {text!r}")

    def num(s, item):
        s = s.strip()
        if not s.isdigit():
            raise ValueError(f"{name} = {text!r}: {item.strip()!r} is not a harmonic, a range "
                             "A-B or odd:N / even:N (non-negative integers)")
        v = int(s)
        if v > NH_MAX:
            raise ValueError(f"{name} = {text!r}: harmonic {v} is out of range; allowed "
                             f"[0, {NH_MAX}]")
        return v

    def span(s, item):
        if "-" in s:
            a, b = s.split("-", 1)
            a, b = num(a, item), num(b, item)
            if b < a:
                raise ValueError(f"{name} = {text!r}: the range {item.strip()!r} is reversed "
                                 "(need A <= B)")
            return a, b
        return num(s, item), None

    out = set()
    for item in text.split(","):
        s = item.strip().lower()
        if s.startswith(("odd:", "even:")):
            kind, rest = s.split(":", 1)
            a, b = span(rest, item)
            lo, hi = (0, a) if b is None else (a, b)
            par = 1 if kind == "odd" else 0
            out.update(h for h in range(lo, hi + 1) if h % 2 == par)
        else:
            a, b = span(s, item)
            out.update(range(a, (a if b is None else b) + 1))
    return check_harmonics(sorted(out), name)


@dataclass(frozen=True)
class HarmonicLayout:
    """The retained harmonics and the time samples of the AFT procedure.

    ``HarmonicLayout(7, 256)`` keeps 0..7; ``HarmonicLayout(nt=256, harmonics=(1, 3, 5, 7))``
    keeps a set (``nh`` is then its largest harmonic; if given it must be that).  Layouts of the
    same set and Nt are equal (``HarmonicLayout(3, 64) == HarmonicLayout(nt=64,
    harmonics=(0, 1, 2, 3))``)."""

    nh: int | None = None
    """Highest retained harmonic Nh (>= 1); with ``harmonics`` None, harmonics 0..Nh are kept."""
    nt: int | None = None
    """Time samples per period for the AFT (>= 2*Nh+1; generously more for friction)."""
    harmonics: tuple | None = None
    """The retained harmonics, sorted and distinct (None: 0..Nh)."""

    def __post_init__(self):
        if self.harmonics is None:
            if self.nh is None:
                raise ValueError("give nh (harmonics 0..Nh) or harmonics (a set)")
            nh, nt = check_nh_nt(self.nh, self.nt)
            hs = tuple(range(nh + 1))
        else:
            hs = check_harmonics(self.harmonics)
            nh = hs[-1]
            if self.nh is not None and (check_int("nh", self.nh) != nh):
                raise ValueError(f"nh = {self.nh} must be the largest harmonic of harmonics "
                                 f"({nh}), or None")
            nt = check_int("nt", self.nt, lo=2 * nh + 1, hi=NT_MAX,
                           hint=f"Nt must be >= 2*max(harmonics)+1 = {2 * nh + 1} to avoid "
                                "aliasing")
        object.__setattr__(self, "nh", nh)
        object.__setattr__(self, "nt", nt)
        object.__setattr__(self, "harmonics", hs)

    @property
    def is_full(self) -> bool:
        """True for the harmonics 0..Nh (no gap)."""
        return len(self.harmonics) == self.nh + 1

    @property
    def has_mean(self) -> bool:
        """True if harmonic 0 (the mean X0) is kept."""
        return self.harmonics[0] == 0

    @property
    def ncoef(self) -> int:
        """Real coefficients per DOF: 2 per kept harmonic h > 0, 1 for h = 0 (2*Nh+1 for
        0..Nh)."""
        return 2 * len(self.harmonics) - int(self.has_mean)

    @cached_property
    def harmonic_of_coef(self) -> np.ndarray:
        """Harmonic number of each coefficient: [0, 1, 1, 2, 2, ...] for 0..Nh."""
        pos = [h for h in self.harmonics if h > 0]
        return np.concatenate([[0] if self.has_mean else [], np.repeat(pos, 2)]).astype(int)

    @cached_property
    def cos_index(self) -> np.ndarray:
        """Per kept harmonic (in ``harmonics`` order) the index of its cosine coefficient (of
        X0 for h = 0)."""
        m = int(self.has_mean)
        return np.array([0 if h == 0 else m + 2 * (j - m) for j, h in enumerate(self.harmonics)],
                        dtype=int)

    @cached_property
    def sin_index(self) -> np.ndarray:
        """Per kept harmonic the index of its sine coefficient (-1 for h = 0, which has none)."""
        return np.where(np.array(self.harmonics) > 0, self.cos_index + 1, -1)

    def columns(self, h: int) -> list:
        """The coefficient indices of harmonic ``h`` (``[0]`` for the mean, ``[c, s]``
        otherwise); a ValueError if h is not kept."""
        if h not in self.harmonics:
            raise ValueError(f"harmonic {h} is not in this layout's harmonics {self.label}")
        j = self.harmonics.index(h)
        return [0] if h == 0 else [int(self.cos_index[j]), int(self.sin_index[j])]

    @property
    def label(self) -> str:
        """The set as a short string, ranges compressed: '0-7', '1,3,5,7', '0-7,25-31'."""
        return harmonic_label(self.harmonics)

    @cached_property
    def mean_row(self) -> np.ndarray:
        """(ncoef,) vector m with mean of the series = m @ X_dof (zeros without harmonic 0)."""
        m = np.zeros(self.ncoef)
        if self.has_mean:
            m[0] = 1.0
        return m

    @cached_property
    def theta(self) -> np.ndarray:
        """Phase samples 2*pi*n/Nt of one period."""
        return 2.0 * np.pi * np.arange(self.nt) / self.nt

    @cached_property
    def idft(self) -> np.ndarray:
        """(Nt, ncoef) matrix E with x(theta_n) = E @ X_dof (frequency -> time)."""
        return basis(self.harmonics, self.theta)

    @cached_property
    def dft(self) -> np.ndarray:
        """(ncoef, Nt) matrix P with X_dof = P @ x(theta_n) (time -> frequency); P @ E = I (the
        Galerkin projection onto the kept harmonics)."""
        E = self.idft
        w = np.where(self.harmonic_of_coef == 0, 1.0 / self.nt, 2.0 / self.nt)
        return w[:, None] * E.T

    @cached_property
    def deriv(self) -> np.ndarray:
        """(ncoef, ncoef) matrix D with d/d(theta) coefficients = D @ X_dof (so xdot = w*D@X)."""
        D = np.zeros((self.ncoef, self.ncoef))
        for h, c, s in zip(self.harmonics, self.cos_index, self.sin_index):
            if h > 0:
                D[c, s] = h     # d/dt (Xs sin) -> h Xs cos
                D[s, c] = -h    # d/dt (Xc cos) -> -h Xc sin
        return D

    def amplitudes(self, X_dof: np.ndarray) -> np.ndarray:
        """Amplitude per kept harmonic (column j is harmonic ``harmonics[j]``), |X0| and
        sqrt(Xhc^2 + Xhs^2) (last axis = coefficients)."""
        X_dof = np.asarray(X_dof)
        out = np.empty(X_dof.shape[:-1] + (len(self.harmonics),))
        for j, (h, c, s) in enumerate(zip(self.harmonics, self.cos_index, self.sin_index)):
            out[..., j] = np.abs(X_dof[..., 0]) if h == 0 else np.hypot(X_dof[..., c],
                                                                        X_dof[..., s])
        return out

    def harmonic_factors(self, g) -> np.ndarray:
        """Per-coefficient vector [g(0), g(1), g(1), g(2), g(2), ...] for a function g(h)."""
        return np.array([g(int(h)) for h in self.harmonic_of_coef], dtype=float)


def transfer(X, src: HarmonicLayout, dst: HarmonicLayout) -> np.ndarray:
    """Coefficients ``X`` (DOF-major, layout ``src``) in the layout ``dst``, mapped by harmonic
    number: every harmonic kept by both is copied, a harmonic only ``dst`` keeps starts at zero,
    one only ``src`` keeps is dropped (the start of a harmonic continuation, a truncated copy
    of a richer solution, or a move between two harmonic sets)."""
    X = np.asarray(X, dtype=float)
    if X.size % src.ncoef:
        raise ValueError(f"X has {X.size} entries, not a multiple of the {src.ncoef} "
                         "coefficients per DOF of the source layout")
    A = X.reshape(-1, src.ncoef)
    B = np.zeros((A.shape[0], dst.ncoef))
    common = sorted(set(src.harmonics) & set(dst.harmonics))
    if common:
        i = np.concatenate([src.columns(h) for h in common])
        j = np.concatenate([dst.columns(h) for h in common])
        B[:, j] = A[:, i]
    return B.ravel()


NT_MIN = 256
"""The fewest AFT samples :func:`auto_nt` gives (the stick-slip transitions' resolution)."""
NT_PER_HARMONIC = 16
"""AFT samples per retained harmonic and the mean, :func:`auto_nt`."""


def auto_nt(nh: int, multiple: int = 1) -> int:
    """The default number of AFT time samples for ``nh`` harmonics: ``max(NT_MIN,
    NT_PER_HARMONIC * (Nh + 1))`` rounded up to a multiple of ``multiple`` (e.g.
    ``BladedDisk.nt_multiple()``, for which the full and the cyclic bladed-disk models sample
    their contacts alike), at most :data:`NT_MAX` (rounded down to the multiple there).

    Why: a stick-slip march locates each transition to within a sample, an error in the peak
    that falls with Nt and grows with Nh.  Measured on the Table 1 disk (cyclic, N0 = 1100 N,
    the refined ND1 peak, against Nt = 3840 at Nh = 7 and 4080 at Nh = 31; docs/design-notes.md):
    at Nh = 7, +2.5 % at Nt = 4 (Nh + 1) = 32, +0.54 % at 64, +0.084 % at 128, +0.031 % at 256;
    at Nh = 31, Nt = 4 (Nh + 1) = 128 fails to trace, +0.097 % at 256, +0.015 % at 510, +0.003 %
    at 1024.  The rule keeps this error below 0.03 % (with the disk's multiple of 30: Nh = 7,
    Nt = 270, +0.026 %; Nh = 31, Nt = 540, +0.022 %), a sixteenth of the 0.5 % truncation
    tolerance, at half the samples (and build time) of 32 (Nh + 1).  Always at least 4 (Nh + 1)
    and 2 Nh + 1 (no aliasing)."""
    nh = check_int("nh", nh, lo=1, hi=NH_MAX)
    multiple = check_int("multiple", multiple, lo=1, hi=NT_MAX)
    nt = max(NT_MIN, NT_PER_HARMONIC * (nh + 1))
    nt = -(-nt // multiple) * multiple
    if nt > NT_MAX:
        nt = NT_MAX // multiple * multiple
        if nt < 2 * nh + 1:
            raise ValueError(f"no multiple of {multiple} between 2*Nh+1 = {2 * nh + 1} and "
                             f"NT_MAX = {NT_MAX}")
    return nt


def basis(nh, theta) -> np.ndarray:
    """Fourier basis at the phases theta in the layout's coefficient order: ``nh`` an int
    (harmonics 0..Nh: [1, cos th, sin th, ..., cos Nh th, sin Nh th]), a harmonic set or a
    :class:`HarmonicLayout` (whose set is already checked: no validation per call)."""
    if isinstance(nh, HarmonicLayout):
        hs = nh.harmonics
    elif isinstance(nh, numbers.Integral) and not isinstance(nh, bool):
        hs = tuple(range(int(nh) + 1))
    else:
        hs = harmonic_set(nh)
    theta = np.atleast_1d(np.asarray(theta, dtype=float))
    m = int(hs[0] == 0)
    h = np.array(hs[m:], dtype=float)
    ht = theta[:, None] * h                      # h * theta per harmonic h >= 1 (contiguous)
    out = np.empty((theta.size, m + 2 * h.size))
    if m:
        out[:, 0] = 1.0
    out[:, m::2] = np.cos(ht)
    out[:, m + 1::2] = np.sin(ht)
    return out


def linear_operator(layout: HarmonicLayout, K, C, M, harmonic_terms=(), harmonic_operator=None):
    """Sparse matrices (A0, A1, A2) with A(omega) = A0 + omega*A1 + omega^2*A2 (Eqs. 7-8).

    For harmonic h the (c, s) block of DOF pair (i, j) is
    ``[[K - (h w)^2 M, h w C], [-h w C, K - (h w)^2 M]]``.  ``harmonic_terms`` are extra
    ``(dK, dC, g)`` whose contribution to harmonic h is ``g(h)*(dK + d/dt dC)`` (the cyclic
    coupling of a one-sector model).  ``harmonic_operator``, instead of K, C, M: a callable
    ``h -> (K_h, C_h, M_h)`` (sparse, complex allowed): harmonic h's block is then the real
    (c, s) form ``[[P, Q], [-Q, P]]`` of ``P + iQ = K_h + i h w C_h - (h w)^2 M_h`` (the
    convention ``x = Re[(X_c - i X_s) e^{i h w t}]``).
    """
    if harmonic_operator is not None:
        return _per_harmonic_operator(layout, harmonic_operator)
    n = layout.ncoef
    I = sp.identity(n, format="csr")
    D = sp.csr_matrix(layout.deriv)
    D2 = sp.csr_matrix(layout.deriv @ layout.deriv)
    A0 = sp.kron(sp.csr_matrix(K), I)
    A1 = sp.kron(sp.csr_matrix(C), D)
    A2 = sp.kron(sp.csr_matrix(M), D2)
    for dK, dC, g in harmonic_terms:
        G = sp.diags(layout.harmonic_factors(g))
        A0 = A0 + sp.kron(sp.csr_matrix(dK), G)
        A1 = A1 + sp.kron(sp.csr_matrix(dC), G @ D)
    return tuple(sp.csc_matrix(a) for a in (A0, A1, A2))


def _per_harmonic_operator(layout, op):
    n = layout.ncoef
    parts = ([], [], [])

    def E(a, b, v=1.0):
        return sp.csr_matrix(([v], ([a], [b])), shape=(n, n))

    for h, c, s_ in zip(layout.harmonics, layout.cos_index, layout.sin_index):
        K, C, M = (sp.csr_matrix(a) for a in op(h))
        if h == 0:
            parts[0].append(sp.kron(K.real, E(c, c)))
            continue
        same, skew = E(c, c) + E(s_, s_), E(c, s_) - E(s_, c)
        # P + iQ with P = Kr - h^2 w^2 Mr - h w Ci, Q = Ki - h^2 w^2 Mi + h w Cr
        parts[0].extend([sp.kron(K.real, same), sp.kron(K.imag, skew)])
        parts[1].extend([sp.kron(-h * C.imag, same), sp.kron(h * C.real, skew)])
        parts[2].extend([sp.kron(-h * h * M.real, same), sp.kron(-h * h * M.imag, skew)])
    ndof = sp.csr_matrix(op(layout.harmonics[0])[0]).shape[0]
    out = []
    for ps in parts:
        A = sp.csc_matrix((ndof * n, ndof * n))
        for a in ps:
            A = A + a
        A = sp.csc_matrix(A)
        A.eliminate_zeros()
        out.append(A)
    return tuple(out)
