"""Parameter studies as data: many frequency responses of the bladed disk, one tidy table.

Not to be confused with :mod:`casadi_hbm.paper` (formerly ``casadi_hbm.studies``): that module
is the *paper's* three studies (Figs. 2-4, ``casadi-hbm reproduce``); this one runs *your* grid of
cases (``casadi-hbm study GRID.toml``); the scripts in the repository's ``studies/`` folder call
either.

A study is a list of :class:`Case` objects (a Cartesian :func:`case_grid`, an explicit list, or
a TOML file read by :func:`load_grid`).  :func:`run_study` traces each case's frequency response
(``trace_frf``) and its refined peak (``Branch.peak``) and writes into ``out_dir``:

- ``results.csv``: the tidy table, one row per case in the order of the cases (inputs, peak
  amplitude and frequency, worst blade, tuned peak and magnification factor, status, message,
  points, wall time);
- ``branches/<case_id>.npz``: each branch (``Branch.save``);
- ``cases/<case_id>.json``: each finished row, the record a rerun resumes from.

Resumable: a case is keyed by :func:`case_id`, a hash of its inputs and of the continuation
options.  Each finished case is written at once, atomically (temporary file, fsync,
``os.replace``; its branch first, its row last), so an interrupted run -- Ctrl-C, SIGTERM,
``kill -9`` -- loses only the cases in flight and never leaves a half-written row; a rerun skips
every finished case.  ``results.csv`` is rewritten (atomically) from the finished rows, in the
cases' order, so an interrupted and resumed study ends with the same table as an uninterrupted
one, apart from the timing columns :data:`TIMING_COLUMNS`.

Parallel: the cases run through any ``concurrent.futures.Executor`` (default: a process pool
over ``os.cpu_count()`` workers; ``workers=1`` runs in-process; a Dask cluster through
``distributed.Client(...).get_executor()``).  Each worker keeps its built (and, with
``compile``, compiled) residuals in the package's shared cache of built residuals
(:func:`casadi_hbm.residual_cache.cached_residual`), keyed by the model structure (the disk with
its sectors and mistuning, the model, Nh, Nt): N0, A0, E0, mu and kx are inputs ``p`` of the
residual, so the cases that differ only in them share one build.  Every case is computed from scratch from its
inputs (no warm start from another case), so the table does not depend on the number of workers
or on which worker ran which case.  The compiled and the virtual-machine evaluations agree to
rounding only, and ``compile`` is not part of the case id: compare tables made with the same
setting.
"""
from __future__ import annotations

import concurrent.futures as cf
import contextlib
import csv
import hashlib
import itertools
import json
import math
import os
import threading
import time
from dataclasses import asdict, dataclass, fields, replace
from pathlib import Path

import numpy as np

from ._io import atomic_path, atomic_write, write_json
from ._threads import child_env, limit_blas
from ._validate import check_int, check_real
from .bladed_disk import F_RANGE_HZ, BladedDisk
from .continuation import ContinuationOptions, caused_by_interrupt, trace_frf
from .harmonics import (check_harmonics, check_nh_nt, harmonic_label, harmonic_set,
                        parse_harmonics)
from .mistuning import blade_amplitudes, magnification_factor, worst_blade
from .records import max_amplitude
from .residual_cache import cached_residual, compiles
from .system import check_contact_param

MODELS = ("cyclic", "full")
SOLVERS = ("pseudo", "paper")


@dataclass(frozen=True)
class Case:
    """One frequency response of the bladed disk (Table 1 for every field not given here: the
    defaults of N0, A0, E0, mu, kx and the sectors are :class:`BladedDisk`'s, the range
    ``bladed_disk.F_RANGE_HZ``)."""

    n0: float = BladedDisk.n0
    """Static normal load N0, N, > 0."""
    a0: float = BladedDisk.a0
    """Normal-load fluctuation A0, N, >= 0."""
    e0: float = BladedDisk.e0
    """Excitation amplitude E0, N, > 0."""
    mu: float = BladedDisk.mu
    """Friction coefficient, >= 0."""
    kx: float = BladedDisk.kx
    """Tangential contact stiffness, N/m, >= 0."""
    mistuning_level: float = 0.0
    """Standard deviation of the blade stiffness deviations (BladedDisk.mistuned), [0, 0.2]."""
    mistuning_seed: int = 0
    """Seed of the deviations; irrelevant (and set to 0) for a tuned case."""
    model: str = "cyclic"
    """"cyclic" (tuned only) or "full" (needed for mistuning)."""
    n_sectors: int = BladedDisk.n_sectors
    """Number of blades Nb."""
    nh: int | None = None
    """Retained harmonics Nh (0..Nh); None: 7, or the highest harmonic of ``harmonics``."""
    nt: int = 256
    """AFT time samples Nt, in [2 Nh + 1, 65536]."""
    harmonics: str = ""
    """A harmonic set instead of 0..Nh, in :func:`~casadi_hbm.harmonics.parse_harmonics`
    syntax (e.g. ``"odd:31"``, ``"0-7,25-31"``) or a sequence of harmonics; stored in the
    compressed form (``"1,3,5,7"`` ranges as ``"0-7"``).  Empty: 0..Nh.  Given, ``nh`` is its
    highest harmonic."""
    f_start_hz: float = F_RANGE_HZ[0]
    """Start of the frequency range, Hz."""
    f_end_hz: float = F_RANGE_HZ[1]
    """End of the frequency range, Hz."""
    solver: str = "pseudo"
    """Continuation: "pseudo" or "paper"."""

    def __post_init__(self):
        set_ = object.__setattr__
        self._resolve_harmonics(set_)
        for name in ("n0", "a0", "e0", "mu", "kx", "mistuning_level", "f_start_hz", "f_end_hz"):
            set_(self, name, check_real(name, getattr(self, name)))
        for name in ("mistuning_seed", "n_sectors", "nh", "nt"):
            set_(self, name, check_int(name, getattr(self, name)))
        for name in ("n0", "a0", "mu", "kx"):           # the system's one rule (N0 > 0, ...)
            check_contact_param(name, getattr(self, name))
        check_real("e0", self.e0, lo=0, lo_open=True)
        check_real("mistuning_level", self.mistuning_level, lo=0, hi=0.2)
        check_int("mistuning_seed", self.mistuning_seed, lo=0)
        check_int("n_sectors", self.n_sectors, lo=3, hi=100000)
        check_nh_nt(self.nh, self.nt)
        check_real("f_start_hz", self.f_start_hz, lo=0, lo_open=True)
        check_real("f_end_hz", self.f_end_hz, lo=0, lo_open=True)
        if self.f_start_hz == self.f_end_hz:
            raise ValueError(f"f_start_hz = f_end_hz = {self.f_start_hz:g}: the range must not "
                             "be empty")
        if self.model not in MODELS:
            raise ValueError(f"model = {self.model!r} is not allowed; allowed {MODELS}")
        if self.solver not in SOLVERS:
            raise ValueError(f"solver = {self.solver!r} is not allowed; allowed {SOLVERS}")
        if self.mistuning_level == 0.0:
            set_(self, "mistuning_seed", 0)
        elif self.model != "full":
            raise ValueError(f"mistuning_level = {self.mistuning_level:g} needs model = 'full' "
                             "(the cyclic model is exact for the tuned disk only)")

    def _resolve_harmonics(self, set_):
        hs = self.harmonics
        if isinstance(hs, str):
            hs = parse_harmonics(hs, "harmonics") if hs.strip() else None
        elif hs is not None:
            hs = check_harmonics(hs, "harmonics")
        if hs is None:
            set_(self, "harmonics", "")
            if self.nh is None:
                set_(self, "nh", 7)
            return
        if self.nh is not None and check_int("nh", self.nh) != hs[-1]:
            raise ValueError(f"nh = {self.nh} and harmonics = {self.harmonics!r} (highest "
                             f"harmonic {hs[-1]}) disagree: give one of them")
        set_(self, "nh", hs[-1])
        if hs == harmonic_set(hs[-1]):              # 0..Nh written as a set: the plain case
            set_(self, "harmonics", "")
        else:
            set_(self, "harmonics", harmonic_label(hs))

    def harmonic_set(self) -> tuple | None:
        """The case's harmonic set, or None for 0..Nh."""
        return parse_harmonics(self.harmonics) if self.harmonics else None

    @property
    def mistuned(self) -> bool:
        return self.mistuning_level > 0

    def disk(self) -> BladedDisk:
        """The bladed disk of this case (its N0, A0, E0, mu, kx enter through ``p``)."""
        if self.mistuned:
            return BladedDisk.mistuned(self.mistuning_level, self.mistuning_seed,
                                       n_sectors=self.n_sectors)
        return BladedDisk(n_sectors=self.n_sectors)

    def structure(self) -> tuple:
        """What a residual is built from: every input except the parameters p."""
        return (self.model, self.n_sectors, self.nh, self.nt, self.harmonics,
                self.mistuning_level, self.mistuning_seed)

    def tuned(self) -> "Case":
        """The tuned reference of this case: the cyclic model at the same settings."""
        return replace(self, model="cyclic", mistuning_level=0.0, mistuning_seed=0)


CASE_FIELDS = tuple(f.name for f in fields(Case))
OUTPUT_COLUMNS = ("status", "converged", "message", "peak_amp_m", "peak_freq_hz", "peak_at_end",
                  "worst_blade", "tuned_peak_amp_m", "magnification", "n_points",
                  "newton_per_point", "branch_file", "wall_s", "build_s")
COLUMNS = ("case_index", "case_id") + CASE_FIELDS + OUTPUT_COLUMNS
"""Columns of ``results.csv``, in order."""
TIMING_COLUMNS = ("wall_s", "build_s")
"""Columns that vary from run to run (wall time; the build time is 0 when the worker had the
residual already): compare tables without them."""


def _options_key(options: ContinuationOptions) -> dict:
    d = asdict(options)
    d.pop("progress")
    return d


def case_id(case: Case, options: ContinuationOptions | None = None) -> str:
    """Stable id of a case: a hash of its inputs and of the continuation options (the same in
    every Python process and on every machine)."""
    c = asdict(case)
    if not c["harmonics"]:
        del c["harmonics"]          # 0..Nh: the id of a case written before the field existed
    payload = {"case": c, "options": _options_key(options or ContinuationOptions())}
    text = json.dumps(payload, sort_keys=True, allow_nan=False)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def case_grid(axes: dict, **defaults) -> list[Case]:
    """Cases of the Cartesian product of ``axes`` (field -> values; the first axis varies
    slowest) over ``defaults`` (fields fixed for every case).  Tuned cases that differ only in
    their (irrelevant) seed are merged, keeping the first."""
    _check_keys("grid", axes)
    _check_keys("defaults", defaults)
    names = list(axes)
    values = [_values(n, axes[n]) for n in names]
    out = [Case(**(defaults | dict(zip(names, combo)))) for combo in itertools.product(*values)]
    return _unique(out)


def _values(name, v):
    if isinstance(v, dict):
        if set(v) != {"start", "stop", "num"}:
            raise ValueError(f"grid {name} = {v!r}: a range is {{start, stop, num}}")
        num = check_int(f"grid {name}.num", v["num"], lo=1, hi=100000)
        start = check_real(f"grid {name}.start", v["start"])
        stop = check_real(f"grid {name}.stop", v["stop"])
        return [float(x) for x in np.linspace(start, stop, num)]
    if isinstance(v, (list, tuple, range)):
        if len(v) == 0:
            raise ValueError(f"grid {name} is empty; give at least one value")
        return list(v)
    return [v]


def _check_keys(where, d):
    unknown = [k for k in d if k not in CASE_FIELDS]
    if unknown:
        k = unknown[0]
        hint = f" ({k!r} is now {k + '_hz'!r}: frequencies in Hz say so)" \
            if k + "_hz" in CASE_FIELDS else ""
        raise ValueError(f"unknown key {k!r} in [{where}]{hint}; allowed {list(CASE_FIELDS)}")


def _unique(cases, options=None):
    seen, out = set(), []
    for c in cases:
        k = case_id(c, options)
        if k not in seen:
            seen.add(k)
            out.append(c)
    return out


def cases_from_spec(spec: dict) -> tuple[list[Case], ContinuationOptions]:
    """Cases and continuation options from a study specification (the TOML file's tables):
    ``[defaults]`` (Case fields for every case), ``[grid]`` (field -> list of values, or
    ``{start, stop, num}``; Cartesian product, first key slowest), ``[[cases]]`` (explicit cases
    over the defaults, after the grid) and ``[options]`` (ContinuationOptions fields)."""
    allowed = ("defaults", "grid", "cases", "options")
    for k in spec:
        if k not in allowed:
            raise ValueError(f"unknown table [{k}]; allowed {list(allowed)}")
    defaults = dict(spec.get("defaults", {}))
    _check_keys("defaults", defaults)
    opt = dict(spec.get("options", {}))
    opt_fields = [f.name for f in fields(ContinuationOptions) if f.name != "progress"]
    for k in opt:
        if k not in opt_fields:
            raise ValueError(f"unknown key {k!r} in [options]; allowed {opt_fields}")
    options = ContinuationOptions(**opt)
    cases = []
    if "grid" in spec:
        cases += case_grid(dict(spec["grid"]), **defaults)
    for i, c in enumerate(spec.get("cases", [])):
        if not isinstance(c, dict):
            raise ValueError(f"[[cases]] entry {i} must be a table of Case fields")
        _check_keys(f"cases {i}", c)
        cases.append(Case(**(defaults | c)))
    if not cases:
        raise ValueError("the study has no cases: give a [grid] table or [[cases]] entries")
    return _unique(cases, options), options


def load_grid(path) -> tuple[list[Case], ContinuationOptions]:
    """Read a study TOML file (format: :func:`cases_from_spec`, example
    ``studies/grids/example.toml``)."""
    try:
        import tomllib
    except ModuleNotFoundError:                  # Python 3.10
        import tomli as tomllib
    try:
        with open(path, "rb") as fh:
            spec = tomllib.load(fh)
    except FileNotFoundError:
        raise ValueError(f"grid file {path} does not exist") from None
    except tomllib.TOMLDecodeError as e:
        raise ValueError(f"grid file {path} is not valid TOML: {e}") from None
    try:
        return cases_from_spec(spec)
    except (ValueError, TypeError) as e:
        raise ValueError(f"{path}: {e}") from None


# -- one case, in a worker ----------------------------------------------------------------------
_local = threading.local()


def _tuned_peaks() -> dict:
    """This worker thread's peaks of tuned references (case key -> peak amplitude)."""
    peaks = getattr(_local, "tuned_peaks", None)
    if peaks is None:
        peaks = _local.tuned_peaks = {}
    return peaks


def _residual(case: Case, compile):
    """The worker's residual for the case's structure: (residual, build seconds, 0 if cached),
    from the shared per-thread cache of built residuals (residual_cache.py)."""
    return cached_residual(case.disk(), case.model, case.nh, case.nt, compile=compile,
                           harmonics=case.harmonic_set())


def _trace(case, options, compile):
    res, build_s = _residual(case, compile)
    p = res.system.p(N0=case.n0, A0=case.a0, E0=case.e0, mu=case.mu, kx=case.kx)
    recs = [max_amplitude(res, "tip"), blade_amplitudes(res)]
    br = trace_frf(res, p, case.f_start_hz, case.f_end_hz, solver=case.solver, records=recs,
                   options=options)
    out = {"status": br.status, "converged": bool(br.converged), "message": br.message,
           "peak_amp_m": math.nan, "peak_freq_hz": math.nan, "peak_at_end": False,
           "worst_blade": -1, "n_points": br.n_points,
           "newton_per_point": float(br.newton_iterations.mean()) if br.n_points else math.nan}
    if br.n_points:
        k = int(np.nanargmax(br.records["tip_amp_m"]))
        amp, f_pk, X, w = br.peak("tip_amp_m")
        out.update(peak_amp_m=float(amp), peak_freq_hz=float(f_pk),
                   peak_at_end=k in (0, br.n_points - 1), worst_blade=worst_blade(recs[1](X, w, p)))
    return out, br, build_s


def _tuned_peak(case, options, compile):
    """Peak of the tuned reference (cyclic model), cached per worker thread."""
    tuned = case.tuned()
    key = (tuned, case_id(tuned, options), compiles(tuned.disk().system(tuned.model), compile))
    peaks = _tuned_peaks()
    if key not in peaks:
        peaks[key] = _trace(case.tuned(), options, compile)[0]["peak_amp_m"]
    return peaks[key]


@limit_blas
def run_case(case: Case, options: ContinuationOptions | None = None, compile=False):
    """Trace one case: ``(row, branch)``, the row a dict of :data:`OUTPUT_COLUMNS` (without
    ``branch_file``).  The tuned reference of a full-model case is the cyclic model at the same
    settings (its peak is cached per worker), so ``magnification`` = worst mistuned peak /
    tuned peak; a tuned full-model case gives 1 to solver tolerance when Nt is a multiple of
    Nb/gcd(Nb, EO), else 1 within the AFT's time-discretisation error (~1e-4).  An exception
    inside the computation gives status "error" and its message, not a failed study."""
    t0 = time.perf_counter()
    options = replace(options or ContinuationOptions(), progress=False)
    try:
        out, branch, build_s = _trace(case, options, compile)
        if case.model == "cyclic":
            tuned = out["peak_amp_m"]
        else:
            tuned = _tuned_peak(case, options, compile)
    except Exception as e:            # noqa: BLE001 -- one bad case must not end the study
        if caused_by_interrupt(e):    # Ctrl-C inside CasADi: an interrupt, not a failed case
            raise KeyboardInterrupt from None
        out = {"status": "error", "converged": False, "message": f"{type(e).__name__}: {e}",
               "peak_amp_m": math.nan, "peak_freq_hz": math.nan, "peak_at_end": False,
               "worst_blade": -1, "n_points": 0, "newton_per_point": math.nan}
        branch, build_s, tuned = None, 0.0, math.nan
    out["tuned_peak_amp_m"] = tuned
    out["magnification"] = magnification_factor(out["peak_amp_m"], tuned)
    out["build_s"] = build_s
    out["wall_s"] = time.perf_counter() - t0
    return out, branch


def _run_in_worker(case, options, compile):
    return run_case(case, options, compile)


def _exit_with_parent(ppid):
    while True:
        time.sleep(0.5)
        if os.getppid() != ppid:
            os._exit(1)


def init_worker():
    """Pool initializer: the worker exits when its parent dies (a pool whose parent was killed
    by SIGKILL otherwise idles forever) and ignores SIGINT (the parent cancels the pending
    cases).  Its BLAS threads are the library's setting (_threads.py): the pool starts its
    children under ``child_env()``, and every case runs under ``limit_blas``."""
    import signal
    threading.Thread(target=_exit_with_parent, args=(os.getppid(),), daemon=True,
                     name="casadi_hbm-exit-with-parent").start()
    signal.signal(signal.SIGINT, signal.SIG_IGN)     # Ctrl-C is the parent's to handle


# -- the study ----------------------------------------------------------------------------------
@dataclass
class StudyResult:
    """What :func:`run_study` did."""

    rows: list
    """The table: one dict per finished case, in the cases' order."""
    path: Path
    """results.csv."""
    n_cases: int
    n_run: int
    """Cases computed in this run."""
    n_skipped: int
    """Cases found finished from an earlier run."""
    wall_s: float


def _save_branch(path: Path, branch):
    with atomic_path(path) as tmp:
        branch.save(tmp)


def _fmt(v):
    if isinstance(v, (bool, np.bool_)):
        return "true" if v else "false"
    if isinstance(v, (float, np.floating)):
        return repr(float(v))               # round-trips exactly
    if isinstance(v, np.integer):
        return str(int(v))
    return str(v)


def write_table(path, rows, columns=COLUMNS):
    """Write the rows (dicts) as CSV with the given columns (default the study table's
    :data:`COLUMNS`), atomically; floats are written exactly (``repr``)."""
    import io
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(columns)
    for r in rows:
        w.writerow([_fmt(r.get(c, "")) for c in columns])
    atomic_write(Path(path), buf.getvalue())


def read_table(path, drop_timing: bool = False) -> list[dict]:
    """Rows of a results.csv as dicts of strings (``drop_timing``: without TIMING_COLUMNS)."""
    with open(path, newline="", encoding="utf-8") as fh:
        rows = list(csv.DictReader(fh))
    if drop_timing:
        rows = [{k: v for k, v in r.items() if k not in TIMING_COLUMNS} for r in rows]
    return rows


def summarize(rows, by=("n0", "mistuning_level"), value="magnification") -> list[dict]:
    """Mean, min, max and count of a numeric column per group of ``by`` columns, over the rows
    with a finite value (e.g. magnification per N0 and mistuning level, over the seeds)."""
    groups = {}
    for r in rows:
        v = float(r[value])
        if np.isfinite(v):
            groups.setdefault(tuple(r[b] for b in by), []).append(v)
    out = []
    for key, vals in groups.items():
        out.append(dict(zip(by, key)) | {"count": len(vals), "mean": float(np.mean(vals)),
                                         "min": float(np.min(vals)),
                                         "max": float(np.max(vals))})
    return out


def _load_done(case_dir: Path, ids):
    """The finished rows of an earlier run; a NaN output was written as null (JSON has no NaN)
    and is NaN again here, so a resumed table equals an uninterrupted one."""
    done = {}
    for k in ids:
        f = case_dir / f"{k}.json"
        if f.is_file():
            try:
                row = json.loads(f.read_text(encoding="utf-8"))
            except (OSError, ValueError):
                continue        # cannot happen with atomic writes; recompute if it does
            done[k] = {c: math.nan if v is None else v for c, v in row.items()}
    return done


@limit_blas
def run_study(cases, out_dir, executor: cf.Executor | None = None, workers: int | None = None,
              options: ContinuationOptions | None = None, compile=False,
              save_branches: bool = True, progress=None) -> StudyResult:
    """Run the cases (see the module docstring) and write the table and branches into
    ``out_dir``.  ``executor``: any ``concurrent.futures.Executor`` (not shut down here);
    otherwise ``workers`` processes (default ``os.cpu_count()``; 1: in this process).
    ``compile``: True, False or "auto" (full-model cases only): the compiled contact march
    (cached on disk by codegen.py; an execution choice, not part of the case id).
    ``progress``: None or a callable ``(n_done, n_cases, row)`` called after each finished case
    (``row``: the case's inputs and outputs)."""
    t0 = time.perf_counter()
    options = options or ContinuationOptions()
    cases = [c if isinstance(c, Case) else Case(**c) for c in cases]
    cases = _unique(cases, options)
    if not cases:
        raise ValueError("the study has no cases")
    if workers is not None:
        workers = check_int("workers", workers, lo=1, hi=4096)
    out = Path(out_dir)
    case_dir, br_dir = out / "cases", out / "branches"
    for d in (out, case_dir, br_dir):
        d.mkdir(parents=True, exist_ok=True)
    ids = [case_id(c, options) for c in cases]
    write_json(out / "study.json",
               {"options": _options_key(options), "cases": [{"case_id": k} | asdict(c)
                                                           for k, c in zip(ids, cases)]})
    done = _load_done(case_dir, ids)
    n_skipped = len(done)
    todo = [(k, c) for k, c in zip(ids, cases) if k not in done]
    table = out / "results.csv"

    def rows():
        return [{"case_index": i, "case_id": k} | asdict(c) | done[k]
                for i, (k, c) in enumerate(zip(ids, cases)) if k in done]

    def finish(k, case, row, branch):
        if branch is not None and save_branches:
            _save_branch(br_dir / f"{k}.npz", branch)
            row["branch_file"] = f"branches/{k}.npz"
        else:
            row["branch_file"] = ""
        write_json(case_dir / f"{k}.json", row, indent=None)     # the case is done
        done[k] = row
        if progress:
            progress(len(done), len(cases), asdict(case) | row)
        write_table(table, rows())          # the table on disk is always complete and valid

    try:
        if todo and executor is None and (workers == 1 or len(todo) == 1):
            for k, c in todo:
                finish(k, c, *run_case(c, options, compile))
        elif todo:
            _run_parallel(todo, executor, workers, options, compile, finish)
    finally:
        write_table(table, rows())
    return StudyResult(rows=rows(), path=table, n_cases=len(cases), n_run=len(done) - n_skipped,
                       n_skipped=n_skipped, wall_s=time.perf_counter() - t0)


def _run_parallel(todo, executor, workers, options, compile, finish):
    own = executor is None
    env = child_env() if own else contextlib.nullcontext()
    with env:
        if own:
            import multiprocessing as mp
            n = min(workers or os.cpu_count() or 1, len(todo))
            # spawn: fresh workers (fork would copy this process's BLAS threads and state)
            executor = cf.ProcessPoolExecutor(n, mp_context=mp.get_context("spawn"),
                                              initializer=init_worker)
        futures = {}
        try:
            for k, c in todo:
                futures[executor.submit(_run_in_worker, c, options, compile)] = (k, c)
            for fut in cf.as_completed(futures):
                finish(*futures[fut], *fut.result())
        finally:
            for f in futures:
                f.cancel()
            if own:
                executor.shutdown(wait=True, cancel_futures=True)
