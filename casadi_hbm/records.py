"""Per-point records of a branch: response measures evaluated from X (and omega)."""
from __future__ import annotations

import numpy as np

from ._validate import check_array, check_int
from .laws import get_law, reference_march, reports_status, sample_loads
from .harmonics import basis


class Record:
    """A named quantity ``fn(X, omega, p) -> float or array`` evaluated at every branch point."""

    def __init__(self, name, fn, columns=None, response=True):
        self.name = name
        self.fn = fn
        self.columns = columns
        """Names of the entries of an array-valued record (None: unnamed), e.g. ``1, 3, 5``
        for the harmonics of :func:`harmonic_amplitudes` on the odd harmonics."""
        self.response = response
        """False for a scalar record that is not a response measure (e.g. the largest Floquet
        exponent): a branch never takes it as its default measure, the one ``peak()``
        maximises."""

    def __call__(self, X, omega, p):
        return self.fn(X, omega, p)

    def bind(self, residual) -> "Record":
        """This record for ``residual`` (a plain record is already bound: itself)."""
        return self

    def __repr__(self):
        return f"Record({self.name!r})"


def max_amplitude(residual, group="tip", n_time=None, name="tip_amp_m", per_dof=False) -> Record:
    """Largest displacement amplitude over the DOFs of a group and over one period,
    ``max_j max_t |x_j(t)|`` (the paper's response measure), in m; with ``per_dof`` the array
    of ``max_t |x_j(t)|``, one entry per DOF of the group (whose largest entry is the scalar
    record exactly).  ``group`` is the name of a DOF group or a list of DOF indices.  The series
    is sampled at ``n_time`` phases (default 16 per harmonic, at least 128) and the largest
    sample of each DOF is refined by two Newton steps on d|x|/dt = 0 (the exact extremum of
    the truncated series, to rounding)."""
    return _max_record(residual, _group(residual, group), n_time, name, per_dof)


def _max_record(residual, sel, n_time, name, per_dof):
    """max_t |x_j(t)| of the coordinates ``sel`` (DOF indices, or an (m, ndof) matrix whose
    rows are relative coordinates b).  Everything that depends on the layout alone (the
    sampled basis, the harmonic numbers and their columns) is built here, once per record: a
    call is a few array operations (the refinement's basis rows come from one cos and one sin
    of the (m, harmonics) phases, not from :func:`harmonics.basis`, the same numbers)."""
    lay = residual.layout
    hs = np.array(lay.harmonics)
    n_time = n_time or max(128, 16 * lay.nh)
    E = basis(lay, 2 * np.pi * np.arange(n_time) / n_time)
    pos = hs > 0
    ic, is_ = lay.cos_index[pos], lay.sin_index[pos]      # (cos, sin) columns of each h > 0
    hh = hs[pos].astype(float)
    hh2 = hh ** 2
    ncoef, mean = lay.ncoef, lay.has_mean

    def rows(th):
        """(c, s, B): cos and sin of h*th per harmonic h > 0, and the basis rows at th
        (the coefficient order of the layout, as basis(hs, th))."""
        ht = th[:, None] * hh
        c, s_ = np.cos(ht), np.sin(ht)
        B = np.zeros((th.size, ncoef))
        if mean:
            B[:, 0] = 1.0
        B[:, ic], B[:, is_] = c, s_
        return c, s_, B

    def fn(X, omega, p):
        Xd = _coords(residual, X, sel)
        ax = np.abs(Xd @ E.T)
        k = ax.argmax(axis=1)
        th = 2 * np.pi * k / n_time
        d1 = np.zeros_like(Xd)
        d2 = np.zeros_like(Xd)
        for _ in range(2):                       # Newton on x'(theta) = 0 per DOF
            c, s_, _B = rows(th)
            d1[:, ic], d1[:, is_] = -hh * s_, hh * c
            d2[:, ic], d2[:, is_] = -hh2 * c, -hh2 * s_
            g1 = np.einsum("ij,ij->i", Xd, d1)
            g2 = np.einsum("ij,ij->i", Xd, d2)
            th = th - np.where(g2 != 0, g1 / np.where(g2 != 0, g2, 1.0), 0.0)
        refined = np.maximum(np.abs(np.einsum("ij,ij->i", Xd, rows(th)[2])), ax.max(axis=1))
        return refined if per_dof else float(refined.max())

    return Record(name, fn)


MEASURES = ("max", "rms", "harmonic")
"""Kinds of :func:`measure`."""


def measure(kind="max", *, dof=None, group=None, b=None, contact=None, k=1, name=None,
            n_time=None) -> "Measure":
    """A scalar response measure chosen by name, for ``trace_frf(..., measure=)``,
    ``records=`` and ``Branch.peak``; the value is in m (the unit of the DOFs).

    ``kind``:

    - ``"max"``: the largest displacement over one period, ``max_t |x(t)|`` (as
      :func:`max_amplitude`);
    - ``"rms"``: the root mean square over one period, ``sqrt(X0^2 + sum_h (Xhc^2 + Xhs^2)/2)``
      (the mean included);
    - ``"harmonic"``: the amplitude ``sqrt(Xkc^2 + Xks^2)`` of harmonic ``k`` (``|X0|`` for
      k = 0).

    The coordinate is at most one of: ``dof`` (an index or a list of indices), ``group`` (a
    name of ``system.dof_groups``), ``b`` (a relative coordinate ``r = b . x``, an (ndof,)
    vector, e.g. ``[0, 1, -1]`` for x1 - x2), ``contact`` (the relative displacement ``b . x``
    of that friction contact); none given: every DOF.  Over several coordinates the measure
    is the largest of theirs (the worst DOF).

    The default ``name`` says what it is, with its unit: ``<coordinate>_<kind>_m`` with the
    coordinate ``dof2``, ``dof0_1`` (a list), the group's name (characters other than letters
    and digits as ``_``), ``rel`` (b), ``contact0``, or nothing (every DOF), and the kind
    ``amp`` (max), ``rms`` or ``h<k>_amp``: e.g.
    ``tip_amp_m`` (the bladed disk's default record), ``dof2_rms_m``, ``dof0_h1_amp_m``,
    ``contact0_amp_m``, ``amp_m``.  Names are valid CSV column names.

    The measure is bound to a residual where it is used (``trace_frf`` does it); to evaluate
    it directly, ``measure(...).bind(residual)(X, omega, p)``.
    """
    if kind not in MEASURES:
        raise ValueError(f"kind = {kind!r} is not allowed; allowed {list(MEASURES)}")
    given = [n for n, v in (("dof", dof), ("group", group), ("b", b), ("contact", contact))
             if v is not None]
    if len(given) > 1:
        raise ValueError(f"give at most one of dof, group, b, contact (got {', '.join(given)})")
    if dof is not None:
        idx = np.atleast_1d(np.asarray(dof))
        if idx.ndim != 1 or idx.size == 0 or not np.issubdtype(idx.dtype, np.integer):
            raise ValueError(f"dof = {dof!r} must be a DOF index or a non-empty list of them")
        label = "dof" + "_".join(str(int(d)) for d in idx)
    elif group is not None:
        if not isinstance(group, str) or not group:
            raise ValueError(f"group = {group!r} must be the name of a DOF group; use dof= "
                             "for indices")
        label = "".join(c if c.isalnum() else "_" for c in group)    # a valid column name
    elif b is not None:
        label = "rel"
    elif contact is not None:
        contact = check_int("contact", contact, lo=0)
        label = f"contact{contact}"
    else:
        label = ""
    if kind == "harmonic":
        k = check_int("k", k, lo=0)
    pre = label + "_" if label else ""
    suffix = {"max": "amp_m", "rms": "rms_m", "harmonic": f"h{k}_amp_m"}[kind]
    name = name or pre + suffix
    if not isinstance(name, str) or not name:
        raise ValueError("name must be a non-empty string")
    return Measure(name, dict(kind=kind, dof=dof, group=group, b=b, contact=contact, k=k,
                              n_time=n_time))


class Measure(Record):
    """A :func:`measure` not yet bound to a residual (``bind`` makes the :class:`Record`)."""

    def __init__(self, name, spec):
        super().__init__(name, None)
        self.spec = spec

    def __call__(self, X, omega, p):
        raise ValueError(f"measure {self.name!r} is not bound to a residual: use "
                         "measure(...).bind(residual)(X, omega, p)")

    def __repr__(self):
        return f"measure({self.name!r})"

    def bind(self, residual) -> Record:
        sp_, sysm = self.spec, residual.system
        if sp_["dof"] is not None:
            idx = np.atleast_1d(np.asarray(sp_["dof"]))
            for d in idx:
                check_int("dof", int(d), lo=0, hi=sysm.ndof - 1)
            sel = idx.astype(int)
        elif sp_["group"] is not None:
            sel = _group(residual, sp_["group"])
        elif sp_["b"] is not None:
            bb = check_array("b", sp_["b"], shape=(sysm.ndof,))
            if not np.any(bb):
                raise ValueError("b must not be all zeros")
            sel = np.atleast_2d(bb)
        elif sp_["contact"] is not None:
            if not sysm.contacts:
                raise ValueError("contact is given but the system has no contacts")
            c = check_int("contact", sp_["contact"], lo=0, hi=len(sysm.contacts) - 1)
            sel = np.atleast_2d(np.asarray(sysm.contacts[c].b, dtype=float))
        else:
            sel = np.arange(sysm.ndof)
        kind, lay = sp_["kind"], residual.layout
        if kind == "max":
            return _max_record(residual, sel, sp_["n_time"], self.name, per_dof=False)
        if kind == "rms":
            w = np.where(lay.harmonic_of_coef == 0, 1.0, 0.5)

            def fn(X, omega, p):
                return float(np.sqrt((_coords(residual, X, sel) ** 2 @ w).max()))

            return Record(self.name, fn)
        k = check_int("k", sp_["k"], lo=0, hi=lay.nh, hint="k is a harmonic of the residual")
        if k not in lay.harmonics:
            raise ValueError(f"k = {k} is not one of the residual's harmonics {lay.label}")
        cols = lay.columns(k)

        def fn_h(X, omega, p):
            Xd = _coords(residual, X, sel)[:, cols]
            return float(np.sqrt((Xd ** 2).sum(axis=1)).max())

        return Record(self.name, fn_h)


def _coords(residual, X, sel):
    """(m, ncoef) harmonic coefficients of the selected DOFs (index array) or relative
    coordinates (rows of a matrix)."""
    Xr = residual.reshape(X)
    if sel.ndim == 2:
        return sel @ Xr
    return Xr[sel]


def harmonic_amplitudes(residual, dof: int, name=None) -> Record:
    """Amplitude per kept harmonic of one DOF, m (an array per point, entry j the harmonic
    ``residual.layout.harmonics[j]``, e.g. 0..Nh; default name ``dof<dof>_harmonics_m``).  The
    record's ``columns`` are the harmonic numbers (``"0"``, ``"1"``, ``"3"``, ...): the branch
    keeps them in ``meta["record_columns"]`` and its CSV columns are ``<name>_<h>``, h the
    harmonic (``dof0_harmonics_m_1``, ``_3``, ... for the odd harmonics; for 0..Nh the entry
    index and the harmonic coincide)."""
    dof = check_int("dof", dof, lo=0, hi=residual.system.ndof - 1)

    def fn(X, omega, p):
        return residual.layout.amplitudes(residual.reshape(X)[dof])

    return Record(name or f"dof{dof}_harmonics_m", fn,
                  columns=tuple(str(h) for h in residual.layout.harmonics))


def hysteresis(residual, contact: int = 0, name="hysteresis") -> Record:
    """Relative displacement and contact force of one contact over one period on the AFT's
    Nt samples: an (Nt, 2) array [r(t), f(t)] per point (the exact law of the contact,
    laws.py); for a law with d coordinates (Nt, 2d), [r_1..r_d, f_1..f_d]."""
    sysm = residual.system
    contact = check_int("contact", contact, lo=0, hi=len(sysm.contacts) - 1)
    lay = residual.layout
    b = np.atleast_2d(np.asarray(sysm.contacts[contact].b, dtype=float))

    if residual.local_contacts and residual.eps is None:      # the residual's own (exact) march
        return Record(name, lambda X, omega, p: np.column_stack(
            residual.contact_time_series(X, p, contact)))
    law = get_law(sysm.contacts[contact].law)                 # the exact law

    def fn(X, omega, p):
        q = sysm.contact_law_values(p, contact)
        rc = b @ residual.reshape(X)                          # (d, ncoef)
        r_t = lay.idft @ rc.T                                 # (Nt, d)
        if law.ncoord == 1:
            r_t = r_t[:, 0]
        f_t = reference_march(law, r_t, q, sample_loads(law, q, lay.theta),
                              periods=getattr(residual, "periods", law.periods),
                              r_mean=rc @ lay.mean_row)
        return np.column_stack([r_t, f_t])

    return Record(name, fn)


STATUS_NAMES = ("stick", "slip", "open")
"""The contact status codes 0, 1, 2 (:meth:`casadi_hbm.ContactLaw.status`)."""


def contact_status(residual, contact: int = 0, name=None) -> Record:
    """The fraction of the period one contact spends in each status, ``[stick, slip, open]``
    per point (the record's columns; default name ``contact<i>_status``), from its exact law's
    status on the AFT's Nt samples of the steady period (:meth:`ContactLaw.status`, e.g. the
    Jenkins law: open where the slip limit is 0, slip where the stick trial exceeds it).  An
    error if the law reports no status."""
    sysm = residual.system
    if not sysm.contacts:
        raise ValueError("contact_status needs a system with contacts")
    contact = check_int("contact", contact, lo=0, hi=len(sysm.contacts) - 1)
    lay = residual.layout
    b = np.atleast_2d(np.asarray(sysm.contacts[contact].b, dtype=float))
    law = get_law(sysm.contacts[contact].law)                 # the exact law
    if not reports_status(law):
        raise ValueError(f"contacts[{contact}] has law {law.name!r}, which reports no contact "
                         "status (its class defines no status method)")

    def fn(X, omega, p):
        q = sysm.contact_law_values(p, contact)
        rc = b @ residual.reshape(X)
        r_t = lay.idft @ rc.T
        if law.ncoord == 1:
            r_t = r_t[:, 0]
        code = reference_march(law, r_t, q, sample_loads(law, q, lay.theta),
                               periods=getattr(residual, "periods", law.periods),
                               r_mean=rc @ lay.mean_row, status=True)
        return np.bincount(code, minlength=3)[:3] / lay.nt

    return Record(name or f"contact{contact}_status", fn, columns=STATUS_NAMES)


def default_records(residual, group="tip"):
    """The default records of a trace: a scalar response measure, then the hysteresis of
    contact 0 (if the system has contacts).  The measure is ``tip_amp_m``, the largest
    amplitude of the DOFs of ``group`` (if the system names it, as the bladed disk does), and
    otherwise ``amp_m``, the largest amplitude over every DOF (``measure(residual, "max")``),
    so ``Branch.peak()`` works on any system."""
    recs = []
    if group in residual.system.dof_groups:
        recs.append(max_amplitude(residual, group))
    else:
        recs.append(measure("max").bind(residual))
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
