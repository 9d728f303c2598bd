"""casadi-hbm: steady forced vibration of the friction-damped bladed disk of Table 1 by the
multi-harmonic balance method.

User errors print one line and exit with status 2; Ctrl-C or SIGTERM prints one line and exits
with status 130 (frf keeps the points traced so far in its output files); a computation that
does not finish (a trace that does not cover the range, an optimisation that fails) exits with
status 1.  Output files are written exactly at the path given (missing folders are created);
--plot takes its format from the extension, a path without one is written as PNG."""
from __future__ import annotations

import argparse
import contextlib
import io
import math
import os
import signal
import sys
import textwrap
import threading
import time

import numpy as np

from . import __version__, _interrupts, plot
from ._io import to_json
from ._threads import limited
from ._validate import check_int, check_real
from .bladed_disk import F_RANGE_HZ, BladedDisk
from .checks import frf_truncation, run_frf, verify
from .continuation import ContinuationOptions, caused_by_interrupt
from .harmonics import NH_MAX, NT_MAX, check_nh_nt, parse_harmonics
from .paper import reproduce
from .stability import folds, is_stable, stability_events
from .study import CASE_FIELDS, load_grid, run_study
from .truncation import DEFAULT_TOL, TOL_RANGE, check_tol
from .system import check_contact_param


class _Parser(argparse.ArgumentParser):
    def error(self, message):
        sys.stderr.write(f"casadi-hbm: error: {message}\n")
        raise SystemExit(2)


class _Help(argparse.ArgumentDefaultsHelpFormatter, argparse.RawDescriptionHelpFormatter):
    """Descriptions as written; "(default: X)" after every option that takes a value and has a
    default (not after on/off flags, nor after a default of None, which the help explains)."""

    def _get_help_string(self, action):
        h = action.help or ""
        if ("%(default)" in h or action.default in (None, argparse.SUPPRESS)
                or action.nargs == 0 or not action.option_strings):
            return h
        return h + " (default: %(default)s)"


class UserError(Exception):
    """A bad argument detected by a command: reported in one line, exit status 2."""


class Interrupted(Exception):
    """Ctrl-C/SIGTERM after a command saved what it had: reported in one line, exit status 130."""


def _stage(args):
    """Progress lines on stderr, one per stage, only on a terminal (and never with --json)."""
    if getattr(args, "json", False) or getattr(args, "quiet", False) or not sys.stderr.isatty():
        return None
    t0 = time.perf_counter()

    def say(msg):
        sys.stderr.write(f"  [{time.perf_counter() - t0:6.1f} s] {msg}\n")
        sys.stderr.flush()
    return say


def _user_path(text):
    """A path option's value with ``~`` expanded (the shell leaves it in ``--csv=~/x``)."""
    return os.path.expanduser(text)


def _writable(option, path, is_dir=False):
    """Check an output path before the computation and create its missing folders
    (``mkdir -p``: the folder itself, or a file's parent folder).  The path is made absolute
    first (the ancestors of a relative path end in the working folder, not in "") and
    symbolic links are followed (a link's target is what gets written)."""
    if path is None:
        return
    folder = os.path.realpath(path) if is_dir else os.path.dirname(os.path.realpath(path))
    probe = folder
    while not os.path.exists(probe):             # terminates: the root exists
        probe = os.path.dirname(probe)
    if not os.path.isdir(probe) or not os.access(probe, os.W_OK):
        raise UserError(f"{option} {path}: {probe} is not a writable folder")
    try:
        os.makedirs(folder, exist_ok=True)
    except OSError as e:
        raise UserError(f"{option} {path}: cannot create the folder {folder} ({e.strerror})") \
            from None


PLOT_DEFAULT_FORMAT = "png"
"""Format of a --plot path without an extension."""


def plot_formats() -> dict:
    """The file formats matplotlib can write: extension -> description."""
    import matplotlib.figure
    return matplotlib.figure.Figure().canvas.get_supported_filetypes()


def _output_file(option, path, formats=None):
    """Check an output file path before the work starts (the one rule for every output file:
    written exactly at the path given, missing folders created; ``formats``: the extensions
    allowed, a path without one taking the default format)."""
    if path is None:
        return
    if not path.strip():
        raise UserError(f"{option} needs a file path, got an empty one")
    if path.endswith(("/", os.sep)) or os.path.isdir(path):
        raise UserError(f"{option} {path}: is a folder; give a file path")
    _writable(option, path)
    if os.path.exists(path) and not os.access(path, os.W_OK):
        raise UserError(f"{option} {path}: the file exists and is not writable")
    ext = os.path.splitext(path)[1][1:].lower()
    if formats is not None and ext and ext not in formats:
        raise UserError(f"{option} {path}: unknown format '.{ext}'; allowed "
                        f"{', '.join(sorted(formats))} (no extension: {PLOT_DEFAULT_FORMAT})")


def _cmd_modes(args):
    check_int("--sectors", args.sectors, lo=3, hi=100000)
    bd = BladedDisk(n_sectors=args.sectors)
    out = bd.modes()
    if args.nd is not None:
        check_int("--nd", args.nd, lo=0, hi=bd.n_sectors // 2)
        i = out["nd"].index(args.nd)
        out = {k: [v[i]] for k, v in out.items()}
    if args.json:
        print(to_json(out))
        return
    print("first-family natural frequencies of the linear bladed disk (Table 1)")
    print(f"{'ND':>4} {'frictionless Hz':>16} {'bonded Hz':>12}")
    for nd, f0, f1 in zip(out["nd"], out["frictionless_hz"], out["bonded_hz"]):
        print(f"{nd:>4} {f0:>16.2f} {f1:>12.2f}")


def _check_frf_args(args):
    """Every frf argument by the library's own rules, named by its flag."""
    check_real("--fmin", args.fmin, lo=0, lo_open=True)
    check_real("--fmax", args.fmax, lo=0, lo_open=True)
    if not args.fmin < args.fmax:
        raise UserError(f"--fmin = {args.fmin:g} must be below --fmax = {args.fmax:g}")
    check_contact_param("n0", args.n0, "--n0")
    check_contact_param("a0", args.a0, "--a0")
    check_real("--e0", args.e0, lo=0, lo_open=True)
    _resolve_harmonics(args)
    if args.nh == "auto":
        if args.nt is not None:
            check_int("--nt", args.nt, lo=3, hi=NT_MAX)
        if args.no_estimate:
            raise UserError("--no-estimate cannot be used with --nh auto (the estimate chooses "
                            "the harmonics)")
    else:
        if args.nt is None:                   # --nt auto (the default): harmonics.auto_nt
            from .harmonics import auto_nt
            args.nt = auto_nt(check_int("--nh", args.nh, lo=1, hi=NH_MAX),
                              BladedDisk().nt_multiple())
        check_nh_nt(args.nh, args.nt, "--nh", "--nt")
    check_tol(args.trunc_tol, "--trunc-tol")
    check_int("--max-points", args.max_points, lo=2)
    _output_file("--csv", args.csv)
    _output_file("--save", args.save)
    if args.plot is not None:
        _output_file("--plot", args.plot, plot_formats())


_SWITCH = {"auto": "auto", "on": True, "off": False}
"""The auto|on|off choices of --compile and --condense as the library's "auto"/True/False."""


def _write_frf_files(args, br, title=None, labels=None, **plot_kw):
    """The requested --csv/--save/--plot files, or none if the branch has no points (a failed
    trace must not replace an earlier result with an empty one).  Returns the paths written
    and a note on the files not written ("" if none).  ``title``/``labels``/``plot_kw``: the
    plot's (default: the bladed disk's, from ``args``); fe-frf passes its own."""
    wanted = [(o, p) for o, p in (("--csv", args.csv), ("--save", args.save),
                                  ("--plot", args.plot)) if p is not None]
    if not br.n_points:
        return [], (f"the trace has no points; {', '.join(o + ' ' + p for o, p in wanted)} "
                    "not written" if wanted else "")
    if args.csv is not None:
        br.to_csv(args.csv)
    if args.save is not None:
        br.save(args.save)
    if args.plot is not None:
        if title is None:
            title = f"{args.model} model, Nh = {args.nh}, Nt = {args.nt}"
            labels = [f"N0 = {args.n0:g} N, A0 = {args.a0:g} N"]
        if br.status != "completed":
            title += f" ({br.status})"
        if os.path.splitext(args.plot)[1]:
            plot.frf([br], labels, path=args.plot, title=title, **plot_kw)
        else:              # matplotlib would append ".png" to a name without an extension
            with open(args.plot, "wb") as fh:
                plot.frf([br], labels, path=fh, title=title, **plot_kw)
    return [p for _, p in wanted], ""


def _truncation_out(args, disk, res, br, auto, has_points):
    """The truncation keys of frf's output: the estimate at the peak (truncation.py), the
    selection steps of --nh auto, and with --check the older check_* keys (same numbers)."""
    out = {"truncation_error_est": float("nan"), "truncation_harmonic": None,
           "truncation_reference_nh": None, "truncation_converged": False,
           "truncation_capped": False, "truncation_tol": args.trunc_tol, "truncation_s": 0.0}
    if auto:
        sel = br.meta.get("harmonic_selection")
        out["harmonic_selection"] = sel["steps"] if sel else []
        out["truncation_met"] = bool(sel and sel["met"])
        est = br.meta.get("truncation")
    elif has_points and not args.no_estimate:
        est = frf_truncation(disk, args.model, res, br, compile=_SWITCH[args.compile]).as_dict()
    else:
        est = None
    if est:
        out.update({"truncation_error_est": est["rel_err"], "truncation_harmonic": est["harmonic"],
                    "truncation_reference_nh": max(est["reference"]) if est["reference"] else None,
                    "truncation_converged": est["converged"], "truncation_capped": est["capped"],
                    "truncation_s": est["wall_s"]})
    if args.check and est:
        out.update({"check_nh": out["truncation_reference_nh"], "check_peak_amp_m": est["ref_amp"],
                    "truncation_rel_err": est["rel_err"], "check_converged": est["converged"]})
    return out


def _print_truncation(args, out):
    """frf's text lines of the truncation estimate (one line; the steps of --nh auto; a warning
    on stderr above --trunc-tol)."""
    e, tol = out["truncation_error_est"], args.trunc_tol
    for st in out.get("harmonic_selection", []):
        print(f"--nh auto: Nh = {st['nh']} (Nt = {st['nt']}): peak "
              f"{st['peak_amp_m'] * 1e3:.6f} mm at {st['peak_freq_hz']:.5f} Hz, truncation "
              f"estimate {100 * st['truncation_error_est']:+.3f} %")
    if out["truncation_reference_nh"] is None:
        if not args.no_estimate and out["n_points"]:
            print("truncation estimate: none (the reference set cannot be richer than "
                  f"Nh = {args.nh})")
        return
    if not out["truncation_converged"]:
        print(f"truncation estimate: Newton with the reference set Nh = "
              f"{out['truncation_reference_nh']} did not converge at the peak; no estimate")
        return
    cap = " (reference capped)" if out["truncation_capped"] else ""
    print(f"truncation estimate: {100 * e:+.3f} % at the peak against Nh = "
          f"{out['truncation_reference_nh']}{cap} (the neglected harmonic that dominates "
          f"it: {out['truncation_harmonic']}; {out['truncation_s']:.2f} s)")
    if abs(e) > tol:
        hint = ("" if out["nh_auto"] else "; --nh auto chooses a set that meets it")
        sys.stderr.write(f"casadi-hbm: warning: the truncation estimate {100 * e:+.2f} % exceeds "
                         f"--trunc-tol {100 * tol:g} %{hint}\n")


def _nh_arg(text):
    """--nh: an integer or "auto" (range checked with the other flags)."""
    if text.strip().lower() == "auto":
        return "auto"
    try:
        return int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is neither an integer 1 to {NH_MAX} nor "
                                         "'auto'") from None


def _nt_arg(text):
    """--nt: an integer or "auto" (None: harmonics.auto_nt's rule)."""
    if text == "auto":
        return None
    try:
        return int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be an integer or 'auto', got {text!r}") from None


def _cmd_frf(args):
    _check_frf_args(args)
    t0 = time.perf_counter()
    disk = BladedDisk(n0=args.n0, a0=args.a0, e0=args.e0, **_contact_kw(args))
    opts = ContinuationOptions(progress=False if (args.quiet or args.json) else None,
                               max_points=args.max_points,
                               condense=_SWITCH[args.condense])
    br, res, build = run_frf(disk, args.model, args.nh, args.nt, args.fmin, args.fmax,
                             args.solver, opts, stability=args.stability,
                             compile=_SWITCH[args.compile], check_units=args.unit_check,
                             names=("--fmin", "--fmax"), tol=args.trunc_tol,
                             harmonics=args.harmonics,
                             progress=_stage(args))
    has_points = br.n_points > 0
    auto = args.nh == "auto"
    if auto:                                # the chosen set, for the files and the output
        args.nh, args.nt = int(br.meta.get("nh", 0) or 0), int(br.meta.get("nt", 0) or 0)
    written, not_written = _write_frf_files(args, br)      # first: a later Ctrl-C keeps them
    if br.status == "interrupted":
        where = f"; the points so far are in {', '.join(written)}" if written else ""
        raise Interrupted(f"{br.message}{where}{'; ' + not_written if not_written else ''}")
    if not_written:
        sys.stderr.write(f"casadi-hbm: {not_written}\n")
    amp, f_pk, _, _ = br.peak("tip_amp_m") if has_points else (float("nan"),) * 4
    out = {"peak_amp_m": amp, "peak_freq_hz": f_pk, "n_points": br.n_points,
           "wall_s": time.perf_counter() - t0, "build_s": build, "trace_s": br.wall_s,
           "converged": br.converged, "status": br.status, "message": br.message,
           "model": args.model, "solver": args.solver, "nh": args.nh, "nt": args.nt,
           "n0": args.n0, "a0": args.a0, "e0": args.e0, **_contact_json(disk),
           "condensed": bool(br.meta.get("condensed", False)),
           "unknowns": int(br.meta.get("unknowns", res.nx if res is not None else 0)),
           "newton_per_point": float(br.newton_iterations.mean()) if br.n_points else 0.0,
           "harmonics": (list(res.layout.harmonics) if res is not None
                         else list(args.harmonics or range(args.nh + 1))), "nh_auto": auto}
    out.update(_truncation_out(args, disk, res, br, auto, has_points))
    if args.stability:
        out["n_unstable"] = int((~is_stable(br)).sum())
        out["folds_hz"] = [float(br.freq_hz[i]) for i in folds(br)]
        out["n_stability_unknown"] = int(np.isnan(br.records["max_real_floquet"]).sum()) \
            if br.n_points else 0
        out["stability_events"] = [e.as_dict() for e in stability_events(br)] \
            if br.n_points else []
    if args.json:
        print(to_json(out))
        return 0 if br.converged else 1
    print(f"{br.status}: {br.message}")
    peak = (f"peak tip amplitude {amp * 1e3:.6f} mm at {f_pk:.5f} Hz" if has_points
            else "no points traced, so there is no peak")
    print(f"{peak}; {br.n_points} points, "
          f"{out['newton_per_point']:.2f} Newton iterations/point on {out['unknowns']} "
          f"{'condensed ' if out['condensed'] else ''}unknowns; "
          f"build {build:.2f} s, trace {br.wall_s:.2f} s")
    if args.stability:
        folds_txt = (", ".join(f"{f:.5f}" for f in out["folds_hz"]) + " Hz"
                     if out["folds_hz"] else "none")
        print(f"stability (Hill's method): {out['n_unstable']} of {br.n_points} points "
              f"unstable; folds (turning points): {folds_txt}")
        if out["n_stability_unknown"]:
            print(f"stability: the exponents did not converge at {out['n_stability_unknown']} "
                  "points (counted unstable)")
        for e in out["stability_events"]:
            where = (f"point {e['index']}" if e["kind"] == "fold"
                     else f"between points {e['index']} and {e['index'] + 1}")
            print(f"stability event: {e['kind']} at {e['f_hz']:.5f} Hz ({where})")
    _print_truncation(args, out)
    for path in written:
        print(f"wrote {path}")
    return 0 if br.converged else 1


_LOAD_FLAGS = {"nmin": "--nmin", "nmax": "--nmax", "nh": "--nh", "nt": "--nt", "eps": "--eps",
               "a0_max": "--a0-max", "n_a0": "--n-a0", "delta": "--delta"}
"""The optimisation commands' flags by the library's argument names (its errors name them)."""


def _resolve_harmonics(args):
    """--harmonics SET or --nh (default 7), not both: sets args.harmonics (a tuple or None)
    and args.nh (the set's highest harmonic)."""
    if args.harmonics is not None:
        if args.nh is not None:
            raise UserError("--harmonics replaces --nh (the set's largest harmonic is its Nh); "
                            "give one of them")
        args.harmonics = parse_harmonics(args.harmonics, "--harmonics")
        args.nh = max(args.harmonics)
    elif args.nh is None:
        args.nh = 7


def _check_load_args(args):
    from .optimize import F_RANGE, _check_common
    _resolve_harmonics(args)
    _check_common(args.nmin, args.nmax, args.nh, args.nt, args.eps, F_RANGE, "time_max",
                  "auto", names=_LOAD_FLAGS | {"harmonics": "--harmonics"},
                  harmonics=args.harmonics)


def _cmd_optimize_load(args):
    from .optimize import optimal_load
    _check_load_args(args)
    check_contact_param("a0", args.a0, "--a0")
    kw = _contact_kw(args)
    t0 = time.perf_counter()
    r = optimal_load(nmin=args.nmin, nmax=args.nmax, a0=args.a0, nh=args.nh, nt=args.nt,
                     eps=args.eps, progress=_stage(args), harmonics=args.harmonics,
                     disk=BladedDisk(**kw) if kw else None)
    out = {"n0_opt": r.n0_opt, "peak_amp_m": r.peak_amp_m, "peak_freq_hz": r.peak_freq_hz,
           "verified_peak_amp_m": r.verified_peak_amp_m,
           "verified_peak_freq_hz": r.verified_peak_freq_hz,
           "ipopt_iterations": r.ipopt_iterations, "ipopt_status": r.ipopt_status,
           "success": r.success, "message": r.message, "nh": r.settings["nh"],
           "harmonics": r.settings["harmonics"], **_contact_json(BladedDisk(**kw)),
           "wall_s": time.perf_counter() - t0}
    if args.json:
        print(to_json(out))
    elif not r.success:
        print(f"{r.ipopt_status}: {r.message}")
        print(f"no optimal N0 ({out['wall_s']:.1f} s)")
    else:
        print(f"Ipopt: {r.ipopt_status}, {r.rounds} round(s)")
        print(f"optimal N0 = {r.n0_opt:.2f} N: NLP peak {r.peak_amp_m * 1e3:.6f} mm at "
              f"{r.peak_freq_hz:.4f} Hz; exact-law peak {r.verified_peak_amp_m * 1e3:.6f} mm at "
              f"{r.verified_peak_freq_hz:.4f} Hz; {r.ipopt_iterations} Ipopt iterations, "
              f"{out['wall_s']:.1f} s")
    return 0 if r.success else 1


def _cmd_robust_load(args):
    from .optimize import _check_scenarios, robust_load, scenario_text
    _check_load_args(args)
    _check_scenarios(args.a0_max, args.n_a0, args.delta, args.nmin, names=_LOAD_FLAGS)
    kw = _contact_kw(args)
    t0 = time.perf_counter()
    r = robust_load(nmin=args.nmin, nmax=args.nmax, a0_max=args.a0_max, n_a0=args.n_a0,
                    delta=args.delta, nh=args.nh, nt=args.nt, eps=args.eps,
                    progress=_stage(args), harmonics=args.harmonics,
                    disk=BladedDisk(**kw) if kw else None)
    out = {"n0_robust": r.n0_robust, "worst_peak_amp_m": r.worst_peak_amp_m,
           "verified_worst_peak_amp_m": r.verified_worst_peak_amp_m,
           "verified_worst_scenario": r.verified_worst_scenario,
           "n0_nominal": r.n0_nominal, "nominal_peak_amp_m": r.nominal_peak_amp_m,
           "verified_worst_at_nominal_m": r.verified_worst_at_nominal_m,
           "price_of_robustness": r.price_of_robustness, "robust_gain": r.robust_gain,
           "ipopt_iterations": r.ipopt_iterations, "ipopt_status": r.ipopt_status,
           "success": r.success, "message": r.message,
           "scenarios": [{k: v for k, v in sc.items()} for sc in r.scenarios],
           "nh": r.settings["nh"], "harmonics": r.settings["harmonics"],
           **_contact_json(BladedDisk(**kw)), "wall_s": time.perf_counter() - t0}
    if args.json:
        print(to_json(out))
        return 0 if r.success else 1
    if not r.success or not r.verified_worst_scenario:
        print(f"{r.ipopt_status}: {r.message}")
        print(f"no robust N0 ({out['wall_s']:.1f} s)")
        return 1
    print(f"Ipopt: {r.ipopt_status}, {r.ipopt_iterations} iterations, {r.rounds} round(s), "
          f"{len(r.scenarios)} scenarios")
    print(f"robust N0 = {r.n0_robust:.2f} N: worst exact peak "
          f"{r.verified_worst_peak_amp_m * 1e3:.6f} mm, in the scenario "
          f"{scenario_text(r.verified_worst_scenario, r.n0_robust)}")
    print(f"nominal optimum N0* = {r.n0_nominal:.2f} N: worst exact peak "
          f"{r.verified_worst_at_nominal_m * 1e3:.6f} mm over the same scenarios "
          f"(robustness lowers it by {100 * r.robust_gain:.2f} %)")
    print(f"price of robustness {100 * r.price_of_robustness:.2f} %: how much higher the "
          "nominal peak (A0 = 0, no N0 error) is at the robust N0 than at N0*; "
          f"{out['wall_s']:.1f} s")
    return 0


NMA_AMIN_M, NMA_AMAX_M = 1e-5, 1e-2
"""Default tip-amplitude range of ``casadi-hbm nma``, m: from well inside the stuck range to
well into slipping for the Table 1 disk at the default N0 (the slip starts where the root
joint's relative amplitude reaches mu N0 / kx; studies/nonlinear_modes.py prints that onset as
a tip amplitude per load)."""
NMA_TABLE_ROWS = 10
"""Rows of the text table of ``casadi-hbm nma``: the points nearest to as many log-spaced
amplitudes over the backbone."""


def _check_nma_args(args):
    """Every nma argument by the library's rules, named by its flag."""
    disk = BladedDisk()
    check_int("--nd", args.nd, lo=0, hi=disk.n_sectors // 2)
    check_int("--mode", args.mode, lo=0, hi=3, hint="the mode family of the 4-DOF sector, "
              "0 = first bending")
    check_contact_param("n0", args.n0, "--n0")
    hint = "m, the tip's harmonic-1 amplitude"
    check_real("--amin", args.amin, lo=0, lo_open=True, hint=hint)
    check_real("--amax", args.amax, lo=0, lo_open=True, hint=hint)
    if not args.amin < args.amax:
        raise UserError(f"--amin = {args.amin:g} must be below --amax = {args.amax:g}")
    check_int("--nh", args.nh, lo=1, hi=NH_MAX)
    if args.nt is None:
        from .harmonics import auto_nt
        args.nt = auto_nt(args.nh, BladedDisk(engine_order=args.nd).nt_multiple())
    check_nh_nt(args.nh, args.nt, "--nh", "--nt")
    check_int("--max-points", args.max_points, lo=2)
    _output_file("--csv", args.csv)
    _output_file("--save", args.save)
    if args.plot is not None:
        _output_file("--plot", args.plot, plot_formats())


def _nma_table(bb, rows=NMA_TABLE_ROWS) -> list:
    """The backbone's points nearest to ``rows`` log-spaced amplitudes over the range it
    covers (computed points, not interpolated: the damping curve has a kink at the slip
    onset): dicts index, a, freq_hz, zeta and, if the backbone records the root joint's
    status, the fractions of the period it sticks, slips and is open."""
    if not len(bb.a):
        return []
    s = np.log(bb.a)
    idx = sorted({int(np.argmin(np.abs(s - t))) for t in np.linspace(s[0], s[-1], rows)})
    status = bb.records.get("contact0_status")
    out = []
    for i in idx:
        row = {"index": i, "a": float(bb.a[i]), "freq_hz": float(bb.freq_hz[i]),
               "zeta": float(bb.zeta[i])}
        if status is not None:
            row.update(zip(("stick", "slip", "open"), map(float, status[i])))
        out.append(row)
    return out


def _write_nma_files(args, bb, title):
    """--csv/--save/--plot, none if the backbone has no point; (paths written, note)."""
    wanted = [(o, p) for o, p in (("--csv", args.csv), ("--save", args.save),
                                  ("--plot", args.plot)) if p is not None]
    if not len(bb.a):
        return [], (f"the backbone has no points; {', '.join(o + ' ' + p for o, p in wanted)} "
                    "not written" if wanted else "")
    if args.csv is not None:
        bb.to_csv(args.csv)
    if args.save is not None:
        bb.save(args.save)
    if args.plot is not None:
        label = [f"N0 = {args.n0:g} N"]
        if os.path.splitext(args.plot)[1]:
            plot.backbones([bb], label, path=args.plot, title=title)
        else:              # matplotlib would append ".png" to a name without an extension
            with open(args.plot, "wb") as fh:
                plot.backbones([bb], label, path=fh, title=title)
    return [p for _, p in wanted], ""


def _cmd_nma(args):
    _check_nma_args(args)
    kw = _contact_kw(args)
    from .nma import BackboneInterrupted, BackboneOptions, backbone
    from .residual_cache import build_residual
    t0 = time.perf_counter()
    disk = BladedDisk(n0=args.n0, e0=0.0, engine_order=args.nd, **kw)
    say = _stage(args)
    res = build_residual(disk.system("cyclic"), args.nh, args.nt, compile=_SWITCH[args.compile])
    build = time.perf_counter() - t0
    if say:
        say(f"built the residual (Nh = {args.nh}, Nt = {args.nt}) in {build:.1f} s")
    near = disk.modes(family=args.mode)["bonded_hz"][args.nd]
    if say:
        say(f"tracing the backbone from the stuck ND{args.nd} mode at {near:.4f} Hz")
    try:                           # its progress line on stderr, on a terminal only
        bb = backbone(res, res.system.p(), args.amin, args.amax, near_hz=near, norm="tip",
                      options=BackboneOptions(max_points=args.max_points),
                      progress=say is not None)
    except BackboneInterrupted as e:
        bb = e.backbone
    title = (f"ND{args.nd} nonlinear mode (family {args.mode}), cyclic model, Nh = {args.nh}, "
             f"Nt = {args.nt}" + ("" if bb.success else f" ({bb.status})"))
    written, not_written = _write_nma_files(args, bb, title)   # first: a later Ctrl-C keeps them
    if bb.status == "interrupted":
        where = f"; the points so far are in {', '.join(written)}" if written else ""
        raise Interrupted(f"{bb.message}{where}{'; ' + not_written if not_written else ''}")
    if not_written:
        sys.stderr.write(f"casadi-hbm: {not_written}\n")
    table = _nma_table(bb)
    k = int(np.argmax(bb.zeta)) if len(bb.a) else None
    status = bb.records.get("contact0_status")
    stick0 = float(status[0][0]) if status is not None and len(bb.a) else None
    out = {**bb.as_dict(), "command": "nma", "nd": args.nd, "mode": args.mode, "n0": args.n0,
           "amin": args.amin, "amax": args.amax, "model": "cyclic", "nh": args.nh,
           "nt": args.nt, "norm": "tip", **_contact_json(disk),
           "a_reached": [float(bb.a[0]), float(bb.a[-1])] if len(bb.a) else None,
           "max_zeta": float(bb.zeta[k]) if k is not None else float("nan"),
           "max_zeta_a": float(bb.a[k]) if k is not None else float("nan"),
           "max_zeta_freq_hz": float(bb.freq_hz[k]) if k is not None else float("nan"),
           "table": table, "starts_stuck": None if stick0 is None else stick0 == 1.0,
           "build_s": build,
           "wall_s": time.perf_counter() - t0}
    if args.json:
        print(to_json(out))
        return 0 if bb.success else 1
    print(f"{bb.status}: {bb.message}")
    print(f"ND{args.nd} nonlinear mode of family {args.mode}, Table 1 disk (cyclic model), "
          f"N0 = {args.n0:g} N, {disk.contact} contact; Nh = {args.nh}, Nt = {args.nt}")
    print(f"linear limits: stuck (bonded) {bb.f_bonded_hz:.4f} Hz, free (frictionless) "
          f"{bb.f_free_hz:.4f} Hz")
    if table:
        cols = [c for c in ("slip", "open") if c in table[0]]
        if "open" in cols and not any(r["open"] for r in table):
            cols.remove("open")                  # a joint that never opens: no column
        print(f"{'tip amplitude (m)':>18} {'frequency (Hz)':>15} {'zeta (%)':>14}"
              + "".join(f" {c + ' (%)':>9}" for c in cols))
        for r in table:
            print(f"{r['a']:>18.4e} {r['freq_hz']:>15.5f} {100 * r['zeta']:>14.5f}"
                  + "".join(f" {100 * r[c]:>9.1f}" for c in cols))
        print(f"largest damping ratio {100 * out['max_zeta']:.5f} % at a tip amplitude of "
              f"{out['max_zeta_a']:.4e} m ({out['max_zeta_freq_hz']:.5f} Hz; on the backbone's "
              "points)")
    c = bb.counters
    print(f"{c.get('points', len(bb.a))} points, {c.get('newton_iterations', 0)} Newton "
          f"iterations; build {build:.2f} s, backbone {c.get('wall_s', 0.0):.2f} s")
    if stick0 is not None and stick0 < 1.0:
        sys.stderr.write(f"casadi-hbm: warning: the joint already slips at --amin {args.amin:g} m "
                         f"(stuck {100 * stick0:.1f} % of the period): the backbone does not start "
                         "from the stuck mode; lower --amin\n")
    if not bb.success:
        reached = (f"it reaches a tip amplitude of {bb.a[-1]:.4e} m" if len(bb.a)
                   else "it has no points")
        print(f"the backbone is incomplete: {reached} of --amin {args.amin:g} to --amax "
              f"{args.amax:g} m")
    for path in written:
        print(f"wrote {path}")
    return 0 if bb.success else 1


def _cmd_verify(args):
    try:
        nh_list = tuple(int(v) for v in args.nh.split(","))
    except ValueError:
        raise UserError(f"--nh = {args.nh!r} must be a comma-separated list of integers") from None
    for v in nh_list:
        check_int("--nh", v, lo=1, hi=NH_MAX)
    out = verify(quick=args.quick, nh_list=nh_list, progress=_stage(args))
    if args.json:
        print(to_json(out))
        return 0
    print(f"HBM (cyclic) vs time integration (full model, {out['steps_per_period']} steps/period)")
    print(f"{'N0':>6} {'A0':>6} {'Nh':>4} {'f (Hz)':>10} {'HBM (mm)':>10} {'time (mm)':>10} {'rel err':>9}")
    for r in out["cases"]:
        print(f"{r['n0']:>6g} {r['a0']:>6g} {r['nh']:>4d} {r['freq_hz']:>10.4f} "
              f"{r['hbm_amp_m'] * 1e3:>10.6f} {r['time_amp_m'] * 1e3:>10.6f} "
              f"{100 * r['rel_err']:>8.3f}%")
    for nh, e in out["max_rel_err_by_nh"].items():
        print(f"Nh = {nh}: max |rel err| = {100 * e:.3f} %")
    print(f"({out['wall_s']:.1f} s)")
    return 0


def _cmd_reproduce(args):
    if not args.out.strip():
        raise UserError("--out needs a folder path, got an empty one")
    if os.path.exists(args.out) and not os.path.isdir(args.out):
        raise UserError(f"--out {args.out}: is a file; give a folder")
    _writable("--out", args.out, is_dir=True)
    out = reproduce(args.out, quick=args.quick, progress=_stage(args))
    print(f"wrote {args.out}/summary.md and {args.out}/summary.json "
          f"({out['wall_s']['total']:.1f} s)")
    md = f"{args.out}/summary.md"
    with open(md, encoding="utf-8") as fh:
        print(fh.read())
    return 0


def _varying(cases) -> list:
    """The Case fields that differ between the cases (what a progress line must show)."""
    return [f for f in CASE_FIELDS if len({getattr(c, f) for c in cases}) > 1]


def _cmd_study(args):
    """Run a study grid (casadi_hbm.study); Ctrl-C/SIGTERM keep every finished case."""
    cases, options = load_grid(args.grid)
    name = os.path.splitext(os.path.basename(args.grid))[0]
    out = args.out or os.path.join("out", "study", name)
    if not out.strip():
        raise UserError("--out needs a folder path, got an empty one")
    _writable("--out", out, is_dir=True)
    if args.workers is not None:
        check_int("--workers", args.workers, lo=1, hi=4096)
    executor = client = None
    if args.dask:
        try:
            import distributed
        except ImportError:
            raise UserError("--dask needs the optional extra: "
                            "pip install 'casadi-hbm[dask]'") from None
        try:
            client = distributed.Client(args.dask, timeout="10s")
        except (OSError, TimeoutError) as e:
            raise UserError(f"--dask {args.dask}: cannot connect ({e})") from None
        executor = client.get_executor()
    shown = _varying(cases)

    def show(n, total, row):
        inputs = ", ".join(f"{k} = {row[k]:g}" if isinstance(row[k], float) else
                           f"{k} = {row[k]}" for k in shown)
        if np.isfinite(row["peak_amp_m"]):
            result = f"peak {row['peak_amp_m'] * 1e3:.6f} mm"
            if np.isfinite(row["magnification"]):
                result += f", x{row['magnification']:.4f}"
        else:
            result = "no peak"
        sys.stderr.write(f"[{n}/{total}] {inputs + ': ' if inputs else ''}{row['status']}, "
                         f"{result}, {row['wall_s']:.1f} s\n")

    args.on_interrupt = (f"; the finished cases are kept in {out}; rerun the same command to "
                         "resume")
    try:
        r = run_study(cases, out, executor=executor, workers=args.workers, options=options,
                      compile=_SWITCH[args.compile],
                      progress=None if (args.json or args.quiet) else show)
    finally:
        if client is not None:
            client.close()
    failed = sum(1 for row in r.rows if row["status"] != "completed")
    summary = {"results": str(r.path), "n_cases": r.n_cases, "n_run": r.n_run,
               "n_skipped": r.n_skipped, "n_not_completed": failed, "wall_s": r.wall_s}
    if args.json:
        print(to_json(summary))
    else:
        print(f"{r.n_cases} cases ({r.n_run} run, {r.n_skipped} already finished, {failed} not "
              f"completed) in {r.wall_s:.1f} s -> {r.path}")
    return 0 if failed == 0 else 1


_SWITCH_HELP = {
    "compile": "generated C for the contact march, compiled once and cached on disk: auto = "
               "for the full model, and for the cyclic model from (2 Nh + 1) Nt = 30000, "
               "if a compiler works; on; off",
    "condense": "solve on the contact coordinates (exact condensation): auto = when it pays; "
                "on; off",
}


def _sub(sub, name, help, description):
    return sub.add_parser(name, help=help, description=textwrap.fill(description, 88),
                          formatter_class=_Help)


def _add_json(p, what="the result"):
    p.add_argument("--json", action="store_true", help=f"print {what} as one JSON line")


def _add_study_parser(sub):
    st = _sub(sub, "study", "run a grid of frequency responses (TOML) into one table",
              "Run many frequency responses of the bladed disk, a grid of cases read from a TOML "
              "file, into one table (results.csv) with each branch saved. Finished cases are "
              "kept: an interrupted study resumes where it stopped when the command is run "
              "again.")
    st.add_argument("grid", type=_user_path,
                    help="study file (TOML; see studies/grids/example.toml)")
    st.add_argument("--out", metavar="DIR", type=_user_path, default=None,
                    help="output folder, created if missing (default: out/study/<grid name>)")
    st.add_argument("--workers", metavar="N", type=int, default=None,
                    help="local worker processes, >= 1; 1 runs the cases in this process "
                         "(default: all cores)")
    st.add_argument("--dask", metavar="ADDRESS", default=None,
                    help="run on the Dask scheduler at ADDRESS (optional extra 'dask') "
                         "(default: local processes)")
    st.add_argument("--compile", nargs="?", const="on", default="auto",
                    choices=("auto", "on", "off"),
                    help=_SWITCH_HELP["compile"] + " (loaded once per worker)")
    _add_json(st, "a summary")
    st.add_argument("--quiet", action="store_true", help="no progress lines")
    st.set_defaults(func=_cmd_study)


def _add_nma_parser(sub):
    n = _sub(sub, "nma", "nonlinear mode (EPMC): frequency and damping against amplitude",
             "Trace the backbone of a nonlinear mode of the friction-damped bladed disk "
             "(Table 1, cyclic model, the travelling wave of nodal diameter --nd) by the "
             "extended periodic motion concept: its frequency and modal damping ratio against "
             "the tip's harmonic-1 amplitude, from the linear mode with the joint stuck (small "
             "amplitude) into slipping (large amplitude). No excitation (E0 = 0). Ctrl-C keeps "
             "the points traced so far in the --csv/--save/--plot files.")
    n.add_argument("--n0", type=float, default=BladedDisk.n0, help="static normal load N0, N, > 0")
    n.add_argument("--nd", type=int, default=1,
                   help="nodal diameter of the travelling wave, 0 to sectors/2 (the model's "
                        "engine order)")
    n.add_argument("--mode", type=int, default=0,
                   help="mode family, 0 to 3 (0: the first bending family); the backbone starts "
                        "from its stuck ND mode")
    n.add_argument("--amin", type=float, default=NMA_AMIN_M,
                   help="smallest tip amplitude (harmonic 1), m, > 0")
    n.add_argument("--amax", type=float, default=NMA_AMAX_M,
                   help="largest tip amplitude (harmonic 1), m, > --amin")
    n.add_argument("--nh", type=int, default=7, help=f"retained harmonics 0..Nh, 1 to {NH_MAX}")
    n.add_argument("--nt", type=_nt_arg, default="auto",
                   help=f"AFT time samples per period Nt, 2 Nh + 1 to {NT_MAX}; auto: the rule "
                        "of frf --nt")
    n.add_argument("--max-points", type=int, default=2000,
                   help="most points of the backbone, >= 2 (status failed when reached)")
    n.add_argument("--csv", metavar="PATH", type=_user_path, default=None,
                   help="write the backbone as CSV, one row per point (default: not written)")
    n.add_argument("--save", metavar="PATH", type=_user_path, default=None,
                   help="write the backbone in NumPy .npz format, for casadi_hbm.Backbone.load "
                        "(default: not written)")
    n.add_argument("--plot", metavar="PATH", type=_user_path, default=None,
                   help="write a figure of frequency and damping ratio against amplitude with "
                        "the linear stuck and free frequencies; format from the extension (png, "
                        "pdf, svg, ...; none: PNG) (default: not written)")
    n.add_argument("--compile", nargs="?", const="on", default="auto",
                   choices=("auto", "on", "off"), help=_SWITCH_HELP["compile"])
    _add_contact(n)
    _add_json(n)
    n.add_argument("--quiet", action="store_true", help="no progress lines")
    n.set_defaults(func=_cmd_nma)


def _add_contact(parser):
    """--contact / --kn / --contact-angle: the root joint as the paper's Jenkins contact or as
    a 2D contact with normal motion (BladedDisk's contact, kn, contact_angle)."""
    from .bladed_disk import CONTACTS
    parser.add_argument("--contact", choices=CONTACTS + ("2d",), default="jenkins",
                        help="the root-joint contact: jenkins (the paper's, prescribed normal "
                             "load) or friction2d, also written 2d (the contact plane "
                             "inclined by --contact-angle to the joint's motion, normal force "
                             "max(N0 + A0 cos + kn v, 0): separation)")
    parser.add_argument("--kn", type=float, default=None,
                        help="normal contact stiffness of --contact friction2d, N/m, >= 0 "
                             "(default 0: the prescribed normal load)")
    parser.add_argument("--contact-angle", type=float, default=None, metavar="DEG",
                        help="inclination of the friction2d contact plane, degrees, in [0, 90) "
                             "(default 0: the paper's model)")


def _contact_kw(args) -> dict:
    """BladedDisk's contact fields from --contact / --kn / --contact-angle (errors name the
    flag)."""
    if args.contact == "2d":
        args.contact = "friction2d"
    if args.contact == "jenkins":
        for flag, v in (("--kn", args.kn), ("--contact-angle", args.contact_angle)):
            if v is not None:
                raise UserError(f"{flag} needs --contact friction2d (the Jenkins contact has "
                                "no normal motion)")
        return {}
    kn = check_real("--kn", 0.0 if args.kn is None else args.kn, lo=0)
    deg = check_real("--contact-angle", 0.0 if args.contact_angle is None
                     else args.contact_angle, lo=0, hi=90, hi_open=True, hint="degrees")
    return {"contact": args.contact, "kn": kn, "contact_angle": math.radians(deg)}


def _contact_json(disk) -> dict:
    """The root-joint contact of a result (the --json keys contact, kn, contact_angle_deg)."""
    return {"contact": disk.contact, "kn": disk.kn,
            "contact_angle_deg": math.degrees(disk.contact_angle)}


def _add_load_bounds(parser):
    """--nmin/--nmax of the load optimisations."""
    parser.add_argument("--nmin", type=float, default=600.0, help="lower bound of N0, N, > 0")
    parser.add_argument("--nmax", type=float, default=3000.0,
                        help="upper bound of N0, N, > --nmin")


def _add_nlp_settings(parser):
    """--nh/--nt/--eps of the load optimisations."""
    parser.add_argument("--nh", type=int, default=None,
                        help=f"retained harmonics Nh, 1 to {NH_MAX} (default 7)")
    parser.add_argument("--harmonics", metavar="SET", default=None,
                        help="a harmonic set instead of 0..Nh, e.g. odd:31 (exact at A0 = 0) or "
                             "0-7,25-31 (default: none, the harmonics 0..Nh of --nh)")
    parser.add_argument("--nt", type=int, default=256,
                        help=f"AFT time samples per period Nt, 2 Nh + 1 to {NT_MAX}")
    parser.add_argument("--eps", type=float, default=1e-3,
                        help="width of the smoothed friction law of the NLP, relative to mu N, "
                             "in (0, 1]")


def build_parser() -> argparse.ArgumentParser:
    ap = _Parser(prog="casadi-hbm", description=__doc__, formatter_class=_Help)
    ap.add_argument("--version", action="version", version=f"casadi-hbm {__version__}",
                    help="print the version and exit")
    sub = ap.add_subparsers(dest="command", required=True, parser_class=_Parser,
                            metavar="COMMAND")
    m = _sub(sub, "modes", "linear natural frequencies per nodal diameter",
             "Natural frequencies (Hz) of the first mode family of the linear bladed disk per "
             "nodal diameter, with the contact removed (frictionless) and stuck (bonded).")
    m.add_argument("--nd", type=int, default=None,
                   help="only this nodal diameter, 0 to sectors/2 (default: all)")
    m.add_argument("--sectors", type=int, default=BladedDisk.n_sectors,
                   help="number of sectors (blades), >= 3")
    _add_json(m)
    m.set_defaults(func=_cmd_modes)

    f = _sub(sub, "frf", "frequency response of the friction-damped bladed disk",
             "Trace the frequency response of the friction-damped bladed disk (Table 1) by "
             "harmonic balance and continuation, and report its peak tip amplitude. Ctrl-C "
             "keeps the points traced so far in the --csv/--save/--plot files (status "
             "interrupted).")
    f.add_argument("--n0", type=float, default=BladedDisk.n0, help="static normal load N0, N, > 0")
    f.add_argument("--a0", type=float, default=BladedDisk.a0,
                   help="normal-load fluctuation amplitude A0, N, >= 0 (A0 > N0: the contact "
                        "separates for part of the period)")
    f.add_argument("--e0", type=float, default=BladedDisk.e0, help="excitation amplitude E0, N, > 0")
    f.add_argument("--nh", type=_nh_arg, default=None,
                   help=f"retained harmonics 0..Nh, Nh 1 to {NH_MAX} (default 7), or auto: from "
                        "7 harmonics, richer sets until the truncation estimate is below "
                        "--trunc-tol")
    f.add_argument("--harmonics", metavar="SET", default=None,
                   help="a harmonic set instead of 0..Nh: comma-separated harmonics, ranges A-B "
                        "and odd:N / even:N, e.g. odd:31 (exact for a constant normal load, "
                        "A0 = 0) or 0-7,25-31 (default: none, the harmonics 0..Nh of --nh)")

    from .harmonics import NT_MIN, NT_PER_HARMONIC

    f.add_argument("--nt", type=_nt_arg, default="auto",
                   help=f"AFT time samples per period Nt, 2 Nh + 1 to {NT_MAX}; auto: "
                        f"max({NT_MIN}, {NT_PER_HARMONIC} (Nh + 1)) rounded up to a multiple of "
                        f"Nb / gcd(EO, Nb) = {BladedDisk().nt_multiple()}, for which the full "
                        "and cyclic models agree (casadi_hbm.harmonics.auto_nt); with --nh auto the "
                        "least Nt of every set")
    f.add_argument("--trunc-tol", type=float, default=DEFAULT_TOL,
                   help="tolerance of the truncation estimate at the peak, relative, "
                        f"{TOL_RANGE[0]:g} to {TOL_RANGE[1]:g}: the target of --nh auto, and "
                        "a warning above it")
    f.add_argument("--no-estimate", action="store_true",
                   help="skip the truncation estimate (the peak re-solved with the reference "
                        "set of harmonics)")
    f.add_argument("--fmin", type=float, default=F_RANGE_HZ[0], help="start frequency, Hz")
    f.add_argument("--fmax", type=float, default=F_RANGE_HZ[1], help="end frequency, Hz, > --fmin")
    f.add_argument("--model", choices=("cyclic", "full"), default="cyclic",
                   help="cyclic: one sector (exact for the tuned disk); full: all sectors")
    f.add_argument("--solver", choices=("pseudo", "paper"), default="pseudo",
                   help="pseudo: pseudo-arclength continuation; paper: the paper's arc-length "
                        "solver with Lagrange predictor (Section 2)")
    f.add_argument("--max-points", type=int, default=5000,
                   help="most points of the branch, >= 2 (status max_points when reached)")
    f.add_argument("--csv", metavar="PATH", type=_user_path, default=None,
                   help="write the branch as CSV, one row per point (default: not written)")
    f.add_argument("--save", metavar="PATH", type=_user_path, default=None,
                   help="write the branch in NumPy .npz format, for casadi_hbm.Branch.load "
                        "(default: not written)")
    f.add_argument("--plot", metavar="PATH", type=_user_path, default=None,
                   help="write a figure of the response; format from the extension (png, pdf, "
                        "svg, ...; none: PNG) (default: not written)")
    f.add_argument("--check", action="store_true",
                   help="also report the truncation estimate under its older keys "
                        "(check_nh, check_peak_amp_m, truncation_rel_err, check_converged)")
    f.add_argument("--stability", action="store_true",
                   help="Floquet exponents by Hill's method at every point: unstable points "
                        "and folds (unstable parts dashed in --plot)")
    f.add_argument("--compile", nargs="?", const="on", default="auto",
                   choices=("auto", "on", "off"), help=_SWITCH_HELP["compile"])
    f.add_argument("--condense", choices=("auto", "on", "off"), default="auto",
                   help=_SWITCH_HELP["condense"])
    _add_contact(f)
    _add_json(f)
    f.add_argument("--quiet", action="store_true", help="no progress line")
    f.add_argument("--no-unit-check", dest="unit_check", action="store_false",
                   help="trace the range even if it looks like rad/s passed as Hz (a range far "
                        "from every natural frequency whose rad/s reading is a sweep around "
                        "one)")
    f.set_defaults(func=_cmd_frf)

    o = _sub(sub, "optimize-load", "Ipopt: the N0 that minimises the resonance peak",
             "The static normal load N0 in [--nmin, --nmax] that minimises the resonance peak "
             "of the tip amplitude, as one Ipopt NLP on the smoothed friction law, verified "
             "with the exact law by continuation.")
    _add_load_bounds(o)
    o.add_argument("--a0", type=float, default=0.0,
                   help="normal-load fluctuation amplitude A0, N, >= 0")
    _add_nlp_settings(o)
    _add_contact(o)
    _add_json(o)
    o.set_defaults(func=_cmd_optimize_load)

    rb = _sub(sub, "robust-load", "Ipopt: the N0 minimising the worst peak over scenarios",
              "The static normal load N0 that minimises the worst resonance peak over the "
              "scenarios A0 in [0, --a0-max] (--n-a0 samples) and an N0 error of -delta, 0, "
              "+delta (min-max design, one Ipopt NLP from the nominal optimum), verified with "
              "the exact law. Reports the worst scenario and the price of robustness: how much "
              "higher the nominal peak (A0 = 0, no N0 error) is at the robust N0 than at the "
              "nominal optimum.")
    _add_load_bounds(rb)
    rb.add_argument("--a0-max", type=float, default=1000.0,
                    help="largest normal-load fluctuation A0 of the scenarios, N, >= 0")
    rb.add_argument("--n-a0", type=int, default=3,
                    help="A0 samples evenly spaced in [0, --a0-max], 1 to 50 (1: --a0-max only)")
    rb.add_argument("--delta", type=float, default=50.0,
                    help="N0 tolerance of the clamp: scenarios at N0 - delta, N0, N0 + delta, "
                         "N, in [0, --nmin)")
    _add_nlp_settings(rb)
    _add_contact(rb)
    _add_json(rb)
    rb.set_defaults(func=_cmd_robust_load)

    _add_nma_parser(sub)

    v = _sub(sub, "verify", "HBM against time integration of the full disk",
             "Check the harmonic balance (cyclic model) against a time integration of the full "
             "30-sector disk at the Nh = 7 peak and 1 Hz either side, for N0 = 600, 1100, "
             "3000 N and (1100 N, A0 = 500 N).")
    v.add_argument("--quick", action="store_true",
                   help="the N0 = 1100 N peak only, 512 time steps per period")
    v.add_argument("--nh", default="7,33",
                   help="comma-separated harmonic counts Nh of the HBM, each 1 to "
                        f"{NH_MAX}; the first one locates the peak")
    _add_json(v)
    v.set_defaults(func=_cmd_verify)

    r = _sub(sub, "reproduce", "the paper's studies (Figs. 2-4) and a comparison table",
             "Reproduce the paper's studies (Figs. 2-4) into a folder: figures (PNG), the data "
             "behind them (CSV/JSON) and summary.md/summary.json, a table that puts the "
             "paper's quoted numbers beside ours.")
    r.add_argument("--out", metavar="DIR", type=_user_path, default="out/reproduce",
                   help="output folder, created if missing")
    r.add_argument("--quick", action="store_true",
                   help="reduced settings (a smoke test, seconds)")
    r.set_defaults(func=_cmd_reproduce)
    _add_study_parser(sub)
    from .fe.cli import add_parser as add_fe_frf_parser    # fe-frf: casadi_hbm/fe/cli.py
    add_fe_frf_parser(sub)
    return ap


def _interrupt(signum, frame):
    _interrupts.note(signum)
    raise KeyboardInterrupt


class _MuteAfterSignal(io.TextIOBase):
    """stdout of a command: once an interrupting signal is noted, nothing more is written (an
    interrupted command prints no result, even if a solver swallowed the interrupt)."""

    def __init__(self, stream):
        self.stream = stream

    def write(self, s):
        if _interrupts.noted():
            return len(s)
        return self.stream.write(s)

    def flush(self):
        self.stream.flush()

    def isatty(self):
        return self.stream.isatty()


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    # Ctrl-C and SIGTERM end a command in one line, status 130, partial results kept.  The
    # signal is also noted: an interrupt that a solver swallowed (CasADi turns one inside its
    # evaluations into its own exceptions) still ends the command as an interrupt.
    in_main = threading.current_thread() is threading.main_thread()
    _interrupts.clear()
    old = {sig: signal.signal(sig, _interrupt) for sig in (signal.SIGINT, signal.SIGTERM)} \
        if in_main else {}

    def interrupted():                       # the command may have said what it kept
        return f"casadi-hbm: interrupted{getattr(args, 'on_interrupt', '')}\n"
    try:
        with limited(), contextlib.redirect_stdout(_MuteAfterSignal(sys.stdout)):
            rc = args.func(args)             # limited(): the library's BLAS threads
    except Interrupted as e:
        sys.stderr.write(f"casadi-hbm: {e}\n")
        return 130
    except KeyboardInterrupt:
        sys.stderr.write(interrupted())
        return 130
    except Exception as e:
        if _interrupts.noted() or caused_by_interrupt(e):
            sys.stderr.write(interrupted())
            return 130
        if isinstance(e, (UserError, ValueError, OSError)):
            sys.stderr.write(f"casadi-hbm: error: {e}\n")
            return 2
        raise
    finally:
        for sig, h in old.items():
            signal.signal(sig, h)
    if _interrupts.noted():                  # swallowed on the way, but the user's Ctrl-C
        sys.stderr.write(interrupted())
        return 130
    return int(rc or 0)


if __name__ == "__main__":
    raise SystemExit(main())
