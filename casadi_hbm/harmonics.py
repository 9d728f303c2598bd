"""Harmonic layout, DFT matrices and the linear dynamic stiffness A(omega) (Eqs. 2-8).

Layout (used everywhere in casadi_hbm)
--------------------------------------
Per DOF the 2*Nh+1 real coefficients are ``[X0, X1c, X1s, X2c, X2s, ..., XNhc, XNhs]`` with
``x(t) = X0 + sum_h (Xhc cos(h w t) + Xhs sin(h w t))`` (Eq. 2).  The global vector is
**DOF-major**: ``X[i*(2Nh+1) + k]`` is coefficient ``k`` of DOF ``i``, i.e.
``X.reshape(ndof, 2*Nh+1)`` gives one row per DOF.  DOF-major ordering keeps the Jacobian
banded for natural-ordering sparse solvers (see docs/design-notes.md).

Time samples are ``theta_n = 2*pi*n/Nt`` (``t_n = theta_n/omega``), n = 0..Nt-1.
"""
from __future__ import annotations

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


@dataclass(frozen=True)
class HarmonicLayout:
    """Number of retained harmonics and time samples of the AFT procedure."""

    nh: int
    """Highest retained harmonic Nh (>= 1); harmonics 0..Nh are kept."""
    nt: int
    """Time samples per period for the AFT (>= 2*Nh+1; generously more for friction)."""

    def __post_init__(self):
        check_nh_nt(self.nh, self.nt)

    @property
    def ncoef(self) -> int:
        """Real coefficients per DOF, 2*Nh+1."""
        return 2 * self.nh + 1

    @cached_property
    def harmonic_of_coef(self) -> np.ndarray:
        """Harmonic number of each coefficient: [0, 1, 1, 2, 2, ...]."""
        return np.concatenate([[0], np.repeat(np.arange(1, self.nh + 1), 2)])

    @cached_property
    def theta(self) -> np.ndarray:
        """Phase samples 2*pi*n/Nt of one period."""
        return 2.0 * np.pi * np.arange(self.nt) / self.nt

    @cached_property
    def idft(self) -> np.ndarray:
        """(Nt, 2Nh+1) matrix E with x(theta_n) = E @ X_dof (frequency -> time)."""
        return basis(self.nh, self.theta)

    @cached_property
    def dft(self) -> np.ndarray:
        """(2Nh+1, Nt) matrix P with X_dof = P @ x(theta_n) (time -> frequency); P @ E = I."""
        E = self.idft
        w = np.full(self.ncoef, 2.0 / self.nt)
        w[0] = 1.0 / self.nt
        return w[:, None] * E.T

    @cached_property
    def deriv(self) -> np.ndarray:
        """(2Nh+1, 2Nh+1) matrix D with d/d(theta) coefficients = D @ X_dof (so xdot = w*D@X)."""
        D = np.zeros((self.ncoef, self.ncoef))
        for h in range(1, self.nh + 1):
            c, s = 2 * h - 1, 2 * h
            D[c, s] = h     # d/dt (Xs sin) -> h Xs cos
            D[s, c] = -h    # d/dt (Xc cos) -> -h Xc sin
        return D

    def amplitudes(self, X_dof: np.ndarray) -> np.ndarray:
        """Amplitude per harmonic, |X0| and sqrt(Xhc^2 + Xhs^2) (last axis = coefficients)."""
        X_dof = np.asarray(X_dof)
        out = np.empty(X_dof.shape[:-1] + (self.nh + 1,))
        out[..., 0] = np.abs(X_dof[..., 0])
        out[..., 1:] = np.hypot(X_dof[..., 1::2], X_dof[..., 2::2])
        return out

    def harmonic_factors(self, g) -> np.ndarray:
        """Per-coefficient vector [g(0), g(1), g(1), g(2), g(2), ...] for a function g(h)."""
        return np.array([g(int(h)) for h in self.harmonic_of_coef], dtype=float)


def transfer(X, src: HarmonicLayout, dst: HarmonicLayout) -> np.ndarray:
    """Coefficients ``X`` (DOF-major, layout ``src``) in the layout ``dst``: every harmonic kept
    by both is copied, a harmonic only ``dst`` keeps starts at zero, one only ``src`` keeps is
    dropped (the start of a harmonic continuation, or a truncated copy of a richer solution)."""
    X = np.asarray(X, dtype=float)
    if X.size % src.ncoef:
        raise ValueError(f"X has {X.size} entries, not a multiple of the {src.ncoef} "
                         "coefficients per DOF of the source layout")
    A = X.reshape(-1, src.ncoef)
    B = np.zeros((A.shape[0], dst.ncoef))
    n = 2 * min(src.nh, dst.nh) + 1
    B[:, :n] = A[:, :n]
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


def basis(nh: int, theta) -> np.ndarray:
    """Fourier basis [1, cos th, sin th, ..., cos Nh th, sin Nh th] at the phases theta."""
    theta = np.atleast_1d(np.asarray(theta, dtype=float))
    E = np.empty((theta.size, 2 * nh + 1))
    E[:, 0] = 1.0
    for h in range(1, nh + 1):
        E[:, 2 * h - 1] = np.cos(h * theta)
        E[:, 2 * h] = np.sin(h * theta)
    return E


def linear_operator(layout: HarmonicLayout, K, C, M, harmonic_terms=()):
    """Sparse matrices (A0, A1, A2) with A(omega) = A0 + omega*A1 + omega^2*A2 (Eqs. 7-8).

    For harmonic h the (c, s) block of DOF pair (i, j) is
    ``[[K - (h w)^2 M, h w C], [-h w C, K - (h w)^2 M]]``.  ``harmonic_terms`` are extra
    ``(dK, dC, g)`` whose contribution to harmonic h is ``g(h)*(dK + d/dt dC)`` (the cyclic
    coupling of a one-sector model).
    """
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
