"""Branch results: arrays of a traced frequency response, records, status, save/load/CSV.

Units at the API boundary: frequencies in Hz carry ``_hz`` in their names (``f_range_hz``,
``freq_hz``, ``Peak.f_hz``); angular frequencies ``omega`` are rad/s; response measures are
in m (their names end in ``_m``, e.g. ``tip_amp_m``).
"""
from __future__ import annotations

import copy
import datetime
import io
import json
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import NamedTuple

import numpy as np

from ._io import atomic_path, atomic_write, jsonable, to_json, write_json
from ._threads import limit_blas

STATUSES = ("completed", "max_points", "step_too_small", "left_range", "start_failed", "failed",
            "interrupted")
"""``completed`` is the only status whose branch covers the whole requested range;
``interrupted``: stopped by Ctrl-C (or SIGTERM under the CLI), the points traced so far."""


class _PeakFields(NamedTuple):
    value: float
    """The measure at the peak (m for the amplitude measures)."""
    f_hz: float
    """Frequency of the peak, Hz."""
    X: np.ndarray
    """Harmonic coefficients at the peak (full, DOF-major)."""
    omega: float
    """Angular frequency of the peak, rad/s."""


PEAK_KINDS = ("point", "stationary", "corner")
"""How a :class:`Peak` was located: ``point`` a branch point (not refined, or the best point at
an end of the range), ``stationary`` the solution of the extended system R = 0, dm/ds = 0 (a
smooth maximum), ``corner`` the top of a stick/slip tooth, where the branch has a corner and
dm/ds jumps (searched tooth by tooth, ``peaks.refine_near``)."""


class Peak(_PeakFields):
    """The maximum of a response measure along a branch (unpacks as ``value, f_hz, X, omega``).

    Besides the four fields: ``counters``, the work of the refinement (``residual_evaluations``,
    ``factorizations``, ``newton_iterations`` of its correctors, ``trials``: corrected points;
    all 0 for an unrefined peak), and ``kind`` (one of :data:`PEAK_KINDS`)."""

    def __new__(cls, value, f_hz, X, omega, counters=None, kind="point"):
        self = super().__new__(cls, value, f_hz, X, omega)
        self.__dict__["counters"] = dict(counters or {})
        self.__dict__["kind"] = kind
        return self

    def __getattr__(self, name):         # a Peak made by _make / _replace: nothing counted
        if name == "counters":
            return {}
        if name == "kind":
            return "point"
        raise AttributeError(name)

    def __reduce__(self):
        return (type(self), (*self, self.counters, self.kind))


RENAMED_RECORDS = {"tip_amp": "tip_amp_m", "blade_amp": "blade_amp_m"}
"""Records renamed with their unit (old name -> new); old .npz files are read with the new."""

CSV_COLUMNS = {
    "f_hz": "excitation frequency, Hz",
    "omega_rad_s": "excitation angular frequency, rad/s",
    "arc_length": "arc length along the branch in the continuation's scaled units "
                  "(X / x_scale, (omega - omega_offset) / omega_scale; dimensionless)",
    "step": "arc length of the step that led to the point (scaled, dimensionless; 0 first)",
    "newton_iterations": "Newton iterations of the point's corrector",
    "residual_rel": "relative residual ||R||_2 / ||Fe||_2 of the point (dimensionless)",
}
"""The fixed leading columns of :meth:`Branch.to_csv` and what they hold."""


def versions() -> dict:
    """Versions of casadi_hbm, casadi, numpy and scipy (recorded with every branch)."""
    import casadi
    import scipy

    from . import __version__
    return {"casadi_hbm": __version__, "casadi": casadi.__version__, "numpy": np.__version__,
            "scipy": scipy.__version__}


def utc_now() -> str:
    return datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds")


@dataclass
class Branch:
    """A traced solution branch (one row per accepted point)."""

    omega: np.ndarray
    """Excitation frequency per point, rad/s."""
    X: np.ndarray
    """(npoints, nx) harmonic coefficients (DOF-major layout)."""
    s: np.ndarray
    """Arc length (scaled units) at each point."""
    ds: np.ndarray
    """Step size that led to each point (0 for the first)."""
    newton_iterations: np.ndarray
    residual_norm: np.ndarray
    """||R||_2 / ||Fe||_2 at each point."""
    status: str
    message: str
    f_range_hz: tuple = (np.nan, np.nan)
    """Requested frequency range (f_start_hz, f_end_hz), Hz."""
    records: dict = field(default_factory=dict)
    """name -> array with one leading row per point."""
    meta: dict = field(default_factory=dict)
    """Settings of the run: solver, nh, nt, system, p (parameters by name), measure (the
    default measure of ``peak``), scales, tol, condensed, versions, timestamp_utc."""
    wall_s: float = float("nan")
    problem: object = field(default=None, repr=False, compare=False)
    """The :class:`~casadi_hbm.continuation.FRFProblem` it was traced from (residual,
    parameters, range, records), so that ``peak()`` can refine between points; not a solver.
    Neither saved nor pickled (a loaded or unpickled branch has None: pass ``problem=`` to
    ``peak``)."""
    Z: np.ndarray | None = None
    """(npoints, nz) contact coordinates, the unknowns of a condensed trace (else None)."""

    def __post_init__(self):
        if self.status not in STATUSES:
            raise ValueError(f"status = {self.status!r} is not allowed; allowed {STATUSES}")

    def __getstate__(self):
        # plain data only: the problem holds the residual (CasADi functions, compiled code)
        state = self.__dict__.copy()
        state["problem"] = None
        return state

    def __copy__(self):
        return replace(self)

    def __deepcopy__(self, memo):
        """A deep copy of the data that shares the problem (the model is not copied)."""
        new = copy.copy(self)
        for k, v in self.__dict__.items():
            if k != "problem":
                setattr(new, k, copy.deepcopy(v, memo))
        return new

    @property
    def success(self) -> bool:
        """True only if the whole requested frequency range was traced (status completed)."""
        return self.status == "completed"

    @property
    def converged(self) -> bool:
        """The same as :attr:`success` (the former name)."""
        return self.success

    @property
    def counters(self) -> dict:
        """Work of the trace: ``residual_evaluations``, ``factorizations``,
        ``newton_iterations`` (``meta["counters"]``; empty for a branch saved before them)."""
        return dict(self.meta.get("counters", {}))

    @property
    def freq_hz(self) -> np.ndarray:
        """Excitation frequency per point, Hz."""
        return self.omega / (2 * np.pi)

    @property
    def unknowns(self) -> np.ndarray:
        """The continuation's unknowns per point: Z if condensed, else X."""
        return self.X if self.Z is None else self.Z

    @property
    def n_points(self) -> int:
        return int(self.omega.size)

    def __len__(self):
        return self.n_points

    @property
    def measures(self) -> list:
        """Names of the scalar records (one value per point): the measures ``peak`` takes."""
        return [k for k, v in self.records.items() if np.ndim(v) == 1]

    @property
    def default_measure(self) -> str | None:
        """The measure ``peak()`` uses without an argument: the trace's ``measure`` (by default
        ``tip_amp_m`` if the system has a "tip" group, else ``amp_m``), or the first scalar
        record that is a response measure (not e.g. the stability record's largest Floquet
        exponent)."""
        m = self.measures
        for name in (self.meta.get("measure"), "tip_amp_m"):
            if name in m:
                return name
        m = [k for k in m if k not in set(self.meta.get("not_measures", ()))]
        return m[0] if m else None

    def resolve_measure(self, measure=None, problem=None):
        """(name, values per point, bound record or None) of a measure given by name (default
        :attr:`default_measure`) or as a ``casadi_hbm.measure(...)``; the record is the
        problem's (``problem`` or :attr:`problem`), None without one.  A measure the branch
        does not record is computed from the points' X (needs the problem)."""
        problem = self.problem if problem is None else problem
        name = getattr(measure, "name", measure)
        if name is None:
            name = self.default_measure
            if name is None:
                raise ValueError("the branch has no scalar measure; trace it with "
                                 "measure=casadi_hbm.measure(...)")
        rec = None if problem is None else problem.record(name)
        if name in self.records:
            vals = np.asarray(self.records[name])
            if vals.ndim != 1:
                raise ValueError(f"record {name!r} is not scalar per point (shape "
                                 f"{vals.shape[1:]} per point); scalar measures: "
                                 f"{self.measures}")
            if rec is None and problem is not None and hasattr(measure, "bind"):
                rec = measure.bind(problem.full)
            return name, vals, rec
        if not isinstance(name, str):
            raise ValueError(f"measure must be a record name or a casadi_hbm.measure(...), got "
                             f"{measure!r}")
        if hasattr(measure, "bind") and problem is not None:   # computed from the points' X
            rec = measure.bind(problem.full)
            vals = np.array([float(rec(X, w, problem.p)) for X, w in zip(self.X, self.omega)])
            return name, vals, rec
        hint = ""
        if name in RENAMED_RECORDS:
            hint = f" ({name!r} is now {RENAMED_RECORDS[name]!r})"
        raise ValueError(f"measure {name!r} is not a record of this branch{hint}; its scalar "
                         f"measures are {self.measures}")

    @limit_blas
    def peak(self, measure=None, refine: bool = True, problem=None) -> Peak:
        """The largest value of a scalar measure along the whole branch, as a :class:`Peak`
        ``(value, f_hz, X, omega)``.

        ``measure`` is a record name (default: :attr:`default_measure`) or a
        ``casadi_hbm.measure(...)`` (computed from the points' X if the branch does not hold
        it; needs the problem).  With ``refine`` and a problem (``problem``: the
        :class:`~casadi_hbm.continuation.FRFProblem` or the residual the branch was traced
        with; default :attr:`problem`, which a trace attaches and a loaded or unpickled branch
        lacks) the maximum is located between points by
        :func:`casadi_hbm.peaks.refine_peak`; without, the best point is returned."""
        given = problem is not None
        problem = self.problem if problem is None else problem
        if problem is not None and not hasattr(problem, "record"):      # a residual
            from .continuation import FRFProblem
            problem = FRFProblem.for_branch(problem, self, measure=measure)
        name, vals, rec = self.resolve_measure(measure, problem)
        if vals.size == 0:
            raise ValueError("the branch has no points")
        k = int(np.nanargmax(vals))
        if refine and given and rec is None:
            raise ValueError(f"measure {name!r} is not a record of the problem given; pass it "
                             "as measure=casadi_hbm.measure(...) to refine it")
        if not (refine and rec is not None and vals.size >= 3):
            return self._point_peak(vals, k)
        from .peaks import refine_peak      # the solver's side: results.py imports no solver
        return refine_peak(self, problem, measure)

    def _point_peak(self, vals, k) -> Peak:
        return Peak(float(vals[k]), float(self.freq_hz[k]), self.X[k].copy(),
                    float(self.omega[k]))

    def __repr__(self):
        lo, hi = (float(v) for v in self.f_range_hz)
        out = f"Branch(status={self.status!r}, {lo:g}-{hi:g} Hz, {self.n_points} points"
        name = self.default_measure
        if name is not None and self.n_points and np.any(np.isfinite(self.records[name])):
            v = np.asarray(self.records[name], dtype=float)
            k = int(np.nanargmax(v))
            out += f", peak {name} = {v[k]:.6g} at {self.freq_hz[k]:.6g} Hz (best point)"
        return out + ")"

    # -- persistence --------------------------------------------------------------------------
    def metadata(self) -> dict:
        """The run's metadata as plain JSON types: status, message, requested range (Hz),
        parameters by name, nh, nt, solver, versions, timestamp (what ``save`` and the CSV
        sidecar hold)."""
        m = self.meta
        out = {"status": self.status, "success": self.success, "converged": self.converged,
               "message": self.message,
               "f_range_hz": [float(v) for v in self.f_range_hz], "n_points": self.n_points,
               "parameters": m.get("p", {}), "nh": m.get("nh"), "nt": m.get("nt"),
               "harmonics": m.get("harmonics"),
               "solver": m.get("solver"), "system": m.get("system"),
               "default_measure": self.default_measure, "condensed": m.get("condensed"),
               "tol": m.get("tol"), "wall_s": self.wall_s,
               "versions": m.get("versions", {}), "timestamp_utc": m.get("timestamp_utc"),
               "counters": m.get("counters", {})}
        return jsonable(out)

    # -- persistence --------------------------------------------------------------------------
    def save(self, path):
        """Save to ``.npz`` at exactly ``path`` (no extension is added): the arrays, records,
        status, message, ``f_range_hz``, meta (parameters, nh, nt, solver, versions,
        timestamp) in a JSON header."""
        arrays = {f"rec__{k}": np.asarray(v) for k, v in self.records.items()}
        if self.Z is not None:
            arrays["Z"] = self.Z
        head = {"format": "casadi_hbm.Branch", "version": 2, "status": self.status,
                "message": self.message, "f_range_hz": list(map(float, self.f_range_hz)),
                "meta": self.meta, "wall_s": self.wall_s, "saved_utc": utc_now(),
                "saved_by": versions()}
        # atomically, through a file object (numpy must not append ".npz")
        with atomic_path(path) as tmp, open(tmp, "wb") as fh:
            np.savez_compressed(fh, omega=self.omega, X=self.X, s=self.s, ds=self.ds,
                                newton_iterations=self.newton_iterations,
                                residual_norm=self.residual_norm,
                                header=np.array(to_json(head)), **arrays)

    @classmethod
    def load(cls, path) -> "Branch":
        """A branch written by ``save`` (also version-1 files: ``f_range`` and the records
        ``tip_amp``/``blade_amp`` are read as ``f_range_hz``, ``tip_amp_m``/``blade_amp_m``).
        It has no problem: ``peak`` returns the best point unless given ``problem=``."""
        try:
            with np.load(path, allow_pickle=False) as z:
                head = json.loads(str(z["header"]))
                if head.get("format") != "casadi_hbm.Branch":
                    raise ValueError("not a casadi_hbm branch file")
                recs = {RENAMED_RECORDS.get(k[5:], k[5:]): z[k] for k in z.files
                        if k.startswith("rec__")}
                f_range = head["f_range_hz"] if "f_range_hz" in head else head["f_range"]
                return cls(omega=z["omega"], X=z["X"], s=z["s"], ds=z["ds"],
                           newton_iterations=z["newton_iterations"],
                           residual_norm=z["residual_norm"], status=head["status"],
                           message=head["message"], f_range_hz=tuple(f_range),
                           records=recs, meta=head.get("meta", {}),
                           wall_s=_float_or_nan(head.get("wall_s")),
                           Z=z["Z"] if "Z" in z.files else None)
        except (OSError, KeyError, ValueError, json.JSONDecodeError, EOFError) as e:
            raise ValueError(f"cannot load branch from {path!s}: {e}") from None

    def csv_columns(self) -> dict:
        """Column name -> 1-D array of :meth:`to_csv`, in order."""
        cols = {"f_hz": self.freq_hz, "omega_rad_s": self.omega, "arc_length": self.s,
                "step": self.ds, "newton_iterations": self.newton_iterations,
                "residual_rel": self.residual_norm}
        for k, v in self.records.items():
            v = np.asarray(v)
            if v.ndim == 1:
                cols[k] = v
            elif v.ndim == 2 and v.shape[1] <= 64:
                names = self.meta.get("record_columns", {}).get(k)    # e.g. harmonics 1, 3
                if names is None or len(names) != v.shape[1]:
                    names = range(v.shape[1])
                for i, c in enumerate(names):
                    cols[f"{k}_{c}"] = v[:, i]
        return cols

    def to_csv(self, path):
        """Write the branch as a plain table and its metadata as a JSON sidecar.

        ``path``: one header line (the column names, no comment lines), then one row per
        point, comma-separated, full precision (``%.17g``); it reads as a table in pandas,
        ``numpy.genfromtxt(names=True, delimiter=",")`` and ``csv.DictReader``.  Columns:
        ``f_hz``, ``omega_rad_s``, ``arc_length``, ``step``, ``newton_iterations``,
        ``residual_rel`` (see ``CSV_COLUMNS``), then every scalar record under its name (e.g.
        ``tip_amp_m``) and every per-point vector record of at most 64 entries as
        ``<name>_0``, ``<name>_1``, ... (e.g. ``blade_amp_m_0``), or by the names the record
        gives its entries (``meta["record_columns"]``: ``dof0_harmonics_m_1``, ``_3``, ... for
        :func:`~casadi_hbm.records.harmonic_amplitudes` on the odd harmonics, the harmonic
        numbers); larger records (the
        hysteresis loop) are left out and listed in the sidecar.

        ``<path>.json`` (e.g. ``b.csv.json``; the full name plus ``.json``, so it never
        collides with another file of the same stem): :meth:`metadata` (status, message,
        ``f_range_hz``, parameters by name, nh, nt, harmonics, solver, versions, timestamp), the column
        descriptions and the omitted records.  Returns the sidecar's path."""
        cols = self.csv_columns()
        names = list(cols)
        data = np.column_stack([np.asarray(cols[n], dtype=float) for n in names]) \
            if self.n_points else np.zeros((0, len(names)))
        text = io.StringIO()
        np.savetxt(text, data, delimiter=",", header=",".join(names), comments="", fmt="%.17g")
        atomic_write(path, text.getvalue())
        desc = dict(CSV_COLUMNS)
        for n in names[len(CSV_COLUMNS):]:
            desc[n] = "record" if n in self.records else "entry of a vector record"
        side = Path(str(path) + ".json")
        omitted = {k: list(np.shape(v)[1:]) for k, v in self.records.items()
                   if k not in cols and not any(c.startswith(k + "_") for c in cols)}
        meta = {"format": "casadi_hbm.Branch.csv", "csv": Path(path).name} | self.metadata() \
            | {"columns": desc, "omitted_records": omitted, "written_utc": utc_now()}
        write_json(side, meta)
        return side


GAP_SAFETY = 2.0
"""Factor on the steepest neighbouring slope in :func:`gap_bounds`."""


def gap_bounds(v, w, s, safety=GAP_SAFETY):
    """How high a measure could rise inside each gap between samples ``v`` at frequencies ``w``
    and arc positions ``s`` (one value per gap, ``len(v) - 1``): ``(v_a + v_b + safety * L * h)
    / 2``, the bound of a function with slope at most ``safety * L`` through both ends, with h
    the gap's width and L the steepest slope ``|v_b - v_a| / h`` of the gap and its two
    neighbours, the larger of the bounds per arc length (a hump that lies wholly inside one
    gap lengthens its arc) and per frequency (the arc's density per Hz varies wildly across a
    stick/slip sawtooth), the latter only where the frequency is monotone over those three
    gaps (not at a fold).  A gap with an end that is not finite gets -inf (its neighbours'
    slopes then come from their other sides).  Used by ``Branch.peak`` over the branch's
    points and by ``peaks.refine_near`` over its trials."""
    v = np.asarray(v, float)
    w = np.asarray(w, float)
    s = np.asarray(s, float)
    if v.size < 2:
        return np.zeros(0)
    dv = np.abs(np.diff(v))
    dw = np.diff(w)
    hs = np.abs(np.diff(s))
    sg = np.sign(np.where(np.isfinite(dw), dw, 0.0))
    mono = (sg != 0) & (np.r_[sg[:1], sg[:-1]] == sg) & (np.r_[sg[1:], sg[-1:]] == sg)
    out = np.full(dv.size, -np.inf)
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
        for h, use in ((hs, np.ones_like(mono)), (np.abs(dw), mono)):
            d = np.where(h > 0, dv / np.where(h > 0, h, 1.0), 0.0)
            d[~np.isfinite(d)] = np.nan                 # next to a failed sample: unknown
            L = np.fmax(d, np.fmax(np.r_[d[1:], np.nan], np.r_[np.nan, d[:-1]]))
            b = 0.5 * (v[:-1] + v[1:] + safety * L * h)
            out = np.where(use, np.maximum(out, b), out)
    out[~np.isfinite(out)] = -np.inf
    return out


def _float_or_nan(x):
    """A float read from JSON, where a non-finite value was written as null."""
    return float("nan") if x is None else float(x)
