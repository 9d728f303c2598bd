"""Per-point records of a branch: response measures evaluated from X (and omega)."""
from __future__ import annotations

import numpy as np

from ._validate import check_int
from .friction import jenkins_time
from .harmonics import basis


class Record:
    """A named quantity ``fn(X, omega, p) -> float or array`` evaluated at every branch point."""

    def __init__(self, name, fn):
        self.name = name
        self.fn = fn

    def __call__(self, X, omega, p):
        return self.fn(X, omega, p)


def max_amplitude(residual, group="tip", n_time=None, name="tip_amp", per_dof=False) -> Record:
    """Largest displacement amplitude over the DOFs of a group and over one period,
    ``max_j max_t |x_j(t)|`` (the paper's response measure); with ``per_dof`` the array of
    ``max_t |x_j(t)|``, one entry per DOF of the group (whose largest entry is the scalar
    record exactly).  The series is sampled at ``n_time`` phases (default 16 per harmonic, at
    least 128) and the largest sample of each DOF is refined by two Newton steps on
    d|x|/dt = 0 (the exact extremum of the truncated series, to rounding)."""
    dofs = _group(residual, group)
    nh = residual.layout.nh
    n_time = n_time or max(128, 16 * nh)
    E = basis(nh, 2 * np.pi * np.arange(n_time) / n_time)
    h = residual.layout.harmonic_of_coef

    def fn(X, omega, p):
        Xd = residual.reshape(X)[dofs]
        x = Xd @ E.T
        k = np.abs(x).argmax(axis=1)
        th = 2 * np.pi * k / n_time
        for _ in range(2):                       # Newton on x'(theta) = 0 per DOF
            B = basis(nh, th)                    # (ndofs, ncoef) rows at each DOF's phase
            c, s_ = B[:, 1::2], B[:, 2::2]
            d1 = np.zeros_like(B)
            d2 = np.zeros_like(B)
            hh = h[1::2]
            d1[:, 1::2], d1[:, 2::2] = -hh * s_, hh * c
            d2[:, 1::2], d2[:, 2::2] = -hh ** 2 * c, -hh ** 2 * s_
            g1 = np.einsum("ij,ij->i", Xd, d1)
            g2 = np.einsum("ij,ij->i", Xd, d2)
            th = th - np.where(g2 != 0, g1 / np.where(g2 != 0, g2, 1.0), 0.0)
        refined = np.maximum(np.abs(np.einsum("ij,ij->i", Xd, basis(nh, th))),
                             np.abs(x).max(axis=1))
        return refined if per_dof else float(refined.max())

    return Record(name, fn)


def harmonic_amplitudes(residual, dof: int, name=None) -> Record:
    """Amplitude per harmonic 0..Nh of one DOF."""
    dof = check_int("dof", dof, lo=0, hi=residual.system.ndof - 1)

    def fn(X, omega, p):
        return residual.layout.amplitudes(residual.reshape(X)[dof])

    return Record(name or f"harmonics_dof{dof}", fn)


def hysteresis(residual, contact: int = 0, name="hysteresis") -> Record:
    """Relative displacement and friction force of one contact over one period on the AFT's
    Nt samples: an (Nt, 2) array [r(t), f(t)] per point (the exact law, friction.py)."""
    sysm = residual.system
    contact = check_int("contact", contact, lo=0, hi=len(sysm.contacts) - 1)
    lay = residual.layout
    b = np.asarray(sysm.contacts[contact].b, dtype=float)

    engine = getattr(residual, "_engine", None)
    if engine is not None and residual.eps is None:      # the residual's own (exact) march
        return Record(name, lambda X, omega, p: np.column_stack(engine.time_series(X, p, contact)))

    def fn(X, omega, p):
        kx, mu, n0, a0, ph = sysm.contact_values(p)[contact]
        rc = b @ residual.reshape(X)
        r_t = lay.idft @ rc
        f_t = jenkins_time(r_t, kx, mu, n0 + a0 * np.cos(lay.theta + ph), r_mean=rc[0])
        return np.column_stack([r_t, f_t])

    return Record(name, fn)


def default_records(residual, group="tip"):
    """The largest amplitude of ``group`` (if the system names it) and the hysteresis of contact 0."""
    recs = []
    if group in residual.system.dof_groups:
        recs.append(max_amplitude(residual, group))
    if residual.system.contacts:
        recs.append(hysteresis(residual, 0))
    return recs


def _group(residual, group):
    groups = residual.system.dof_groups
    if isinstance(group, str):
        if group not in groups:
            raise ValueError(f"group = {group!r} is not a DOF group of this system; "
                             f"allowed {sorted(groups)}")
        return np.asarray(groups[group])
    return np.atleast_1d(np.asarray(group, dtype=int))
