"""The ``casadi-hbm`` command line.  User errors print one line and exit with status 2."""
from __future__ import annotations

import argparse
import json
import sys
import time

import numpy as np

from .bladed_disk import BladedDisk


class _Parser(argparse.ArgumentParser):
    def error(self, message):
        sys.stderr.write(f"casadi-hbm: error: {message}\n")
        raise SystemExit(2)


class UserError(Exception):
    """A bad argument detected by a command: reported in one line, exit status 2."""


def _finite(v):
    """JSON-safe: non-finite floats become null (json.dumps would write a bare NaN)."""
    if isinstance(v, dict):
        return {k: _finite(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_finite(x) for x in v]
    if isinstance(v, (bool, str)) or v is None:
        return v
    if isinstance(v, (int, np.integer)):
        return int(v)
    try:
        f = float(v)
    except (TypeError, ValueError):
        return str(v)
    return f if np.isfinite(f) else None


def _json(out) -> str:
    return json.dumps(_finite(out), allow_nan=False)


def _writable(option, path, is_dir=False):
    """Check an output path before the computation and create its missing folders
    (``mkdir -p``: the folder itself, or a file's parent folder).  The path is made absolute
    first: the ancestors of a relative path end in the working folder, not in ""."""
    import os
    if path is None:
        return
    folder = os.path.abspath(path) if is_dir else os.path.dirname(os.path.abspath(path))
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


def _cmd_modes(args):
    bd = BladedDisk(n_sectors=args.sectors)
    out = bd.modes()
    if args.nd is not None:
        if not 0 <= args.nd <= bd.n_sectors // 2:
            raise UserError(f"--nd = {args.nd} is out of range; allowed [0, {bd.n_sectors // 2}]")
        i = out["nd"].index(args.nd)
        out = {k: [v[i]] for k, v in out.items()}
    if args.json:
        print(_json(out))
        return
    print("first-family natural frequencies of the linear bladed disk (Table 1)")
    print(f"{'ND':>4} {'frictionless Hz':>16} {'bonded Hz':>12}")
    for nd, f0, f1 in zip(out["nd"], out["frictionless_hz"], out["bonded_hz"]):
        print(f"{nd:>4} {f0:>16.2f} {f1:>12.2f}")


def _check_frf_args(args):
    if not args.fmin > 0:
        raise UserError(f"--fmin = {args.fmin:g} is out of range; allowed (0, inf)")
    if not args.fmin < args.fmax:
        raise UserError(f"--fmin = {args.fmin:g} must be below --fmax = {args.fmax:g}")
    if args.n0 < 0:
        raise UserError(f"--n0 = {args.n0:g} is out of range; allowed [0, inf)")
    if args.a0 < 0:
        raise UserError(f"--a0 = {args.a0:g} is out of range; allowed [0, inf)")
    if args.nh < 1:
        raise UserError(f"--nh = {args.nh} is out of range; allowed [1, 200]")
    if args.nt < 2 * args.nh + 1:
        raise UserError(f"--nt = {args.nt} is out of range; allowed [2*nh+1 = {2 * args.nh + 1}, inf)")
    if not args.e0 > 0:
        raise UserError(f"--e0 = {args.e0:g} is out of range; allowed (0, inf)")
    if args.max_points < 2:
        raise UserError(f"--max-points = {args.max_points} is out of range; allowed [2, inf)")
    for opt, path in (("--csv", args.csv), ("--save", args.save), ("--plot", args.plot)):
        _writable(opt, path)


_SWITCH = {"auto": "auto", "on": True, "off": False}
"""The auto|on|off choices of --compile and --condense as the library's "auto"/True/False."""


def run_frf(disk: BladedDisk, model="cyclic", nh=7, nt=256, fmin=545.0, fmax=556.0,
            solver="pseudo", options=None, stability=False, compile=False):
    """Build the residual and trace one frequency response of the bladed disk; returns
    (branch, residual, build_s).  ``compile``: True, False, or "auto" = generated C when the
    model has more than one contact (the full model: 1.7x faster; the one-sector model gains
    1.3x on a ~50 ms response, less than its first compile of ~5-10 s; benchmarks/bench.py),
    if a compiler works."""
    from .continuation import trace_frf
    from .records import default_records
    from .residual import HBMResidual
    from .stability import stability_record
    t0 = time.perf_counter()
    res = HBMResidual(disk.system(model), nh=nh, nt=nt)
    if compile is True or (compile == "auto" and len(res.system.contacts) > 1):
        res.compile()
    build = time.perf_counter() - t0
    recs = default_records(res) + ([stability_record(res)] if stability else [])
    br = trace_frf(res, res.system.p(), fmin, fmax, solver=solver, options=options, records=recs)
    return br, res, build


def truncation_check(disk, model, res, branch, nh_check=None):
    """A-posteriori harmonic-truncation check of a traced response: the peak is re-solved with
    ``nh_check`` harmonics (default max(33, 4 Nh + 5): for the Table 1 disk the stick-slip
    transitions excite the root-disk modes at 8.5-15.4 kHz, harmonics up to ~28, and the time
    integration agrees within 0.5 % from Nh = 31 on) by Newton from the padded solution, and
    the relative change of the response measure is reported."""
    from .records import max_amplitude
    from .residual import HBMResidual
    from .solve import solve_at
    nh = res.layout.nh
    nh_check = nh_check or max(33, 4 * nh + 5)
    amp, f_pk, X, w = branch.peak("tip_amp")
    hi = HBMResidual(disk.system(model), nh=nh_check, nt=max(256, 16 * nh_check))
    nd = res.system.ndof
    X0 = np.zeros((nd, hi.layout.ncoef))
    X0[:, :res.layout.ncoef] = res.reshape(X)
    sol = solve_at(hi, w, res.system.p(), x0=X0.ravel())
    amp_hi = float(max_amplitude(hi, "tip")(sol.x, w, hi.system.p())) if sol.success else float("nan")
    return {"check_nh": nh_check, "check_peak_amp_m": amp_hi,
            "truncation_rel_err": amp / amp_hi - 1.0 if sol.success else float("nan"),
            "check_converged": bool(sol.success)}


def _cmd_frf(args):
    from .continuation import ContinuationOptions
    _check_frf_args(args)
    t0 = time.perf_counter()
    disk = BladedDisk(n0=args.n0, a0=args.a0, e0=args.e0)
    opts = ContinuationOptions(progress=False if (args.quiet or args.json) else None,
                               max_points=args.max_points,
                               condense=_SWITCH[args.condense])
    br, res, build = run_frf(disk, args.model, args.nh, args.nt, args.fmin, args.fmax,
                             args.solver, opts, stability=args.stability,
                             compile=_SWITCH[args.compile])
    amp, f_pk, _, _ = br.peak("tip_amp") if br.n_points else (float("nan"),) * 4
    has_points = br.n_points > 0
    out = {"peak_amp_m": amp, "peak_freq_hz": f_pk, "n_points": br.n_points,
           "wall_s": time.perf_counter() - t0, "build_s": build, "trace_s": br.wall_s,
           "converged": br.converged, "status": br.status, "message": br.message,
           "model": args.model, "solver": args.solver, "nh": args.nh, "nt": args.nt,
           "n0": args.n0, "a0": args.a0, "e0": args.e0,
           "condensed": bool(br.meta.get("condensed", False)),
           "unknowns": int(br.meta.get("unknowns", res.nx)),
           "newton_per_point": float(br.newton_iterations.mean()) if br.n_points else 0.0}
    if args.check and has_points:
        out.update(truncation_check(disk, args.model, res, br))
    if args.stability:
        from .stability import folds, is_stable
        out["n_unstable"] = int((~is_stable(br)).sum())
        out["folds_hz"] = [float(br.freq_hz[i]) for i in folds(br)]
    if args.csv:
        br.to_csv(args.csv)
    if args.save:
        br.save(args.save)
    if args.plot and has_points:
        from . import plot
        plot.frf([br], [f"N0 = {args.n0:g} N, A0 = {args.a0:g} N"], path=args.plot,
                 title=f"{args.model} model, Nh = {args.nh}, Nt = {args.nt}")
    if args.json:
        print(_json(out))
    else:
        print(f"{br.status}: {br.message}")
        print(f"peak tip amplitude {amp * 1e3:.6f} mm at {f_pk:.5f} Hz; {br.n_points} points, "
              f"{out['newton_per_point']:.2f} Newton iterations/point on {out['unknowns']} "
              f"{'condensed ' if out['condensed'] else ''}unknowns; "
              f"build {build:.2f} s, trace {br.wall_s:.2f} s")
        if args.check and has_points:
            print(f"truncation check: Nh = {out['check_nh']} gives "
                  f"{out['check_peak_amp_m'] * 1e3:.6f} mm at the peak frequency; Nh = {args.nh} "
                  f"is {100 * out['truncation_rel_err']:+.2f} % off")
    return 0 if br.converged else 1


def _check_load_range(args):
    if not 0 <= args.nmin < args.nmax:
        raise UserError(f"--nmin = {args.nmin:g} and --nmax = {args.nmax:g}: need 0 <= nmin < nmax")
    if args.nh < 1:
        raise UserError(f"--nh = {args.nh} is out of range; allowed [1, 200]")
    if args.nt < 2 * args.nh + 1:
        raise UserError(f"--nt = {args.nt} is out of range; allowed [2*nh+1 = {2 * args.nh + 1}, inf)")


def _cmd_optimize_load(args):
    from .optimize import optimal_load
    _check_load_range(args)
    if args.a0 < 0:
        raise UserError(f"--a0 = {args.a0:g} is out of range; allowed [0, inf)")
    t0 = time.perf_counter()
    r = optimal_load(nmin=args.nmin, nmax=args.nmax, a0=args.a0, nh=args.nh, nt=args.nt,
                     eps=args.eps)
    out = {"n0_opt": r.n0_opt, "peak_amp_m": r.peak_amp_m, "peak_freq_hz": r.peak_freq_hz,
           "verified_peak_amp_m": r.verified_peak_amp_m,
           "verified_peak_freq_hz": r.verified_peak_freq_hz,
           "ipopt_iterations": r.ipopt_iterations, "ipopt_status": r.ipopt_status,
           "success": r.success, "message": r.message, "wall_s": time.perf_counter() - t0}
    if args.json:
        print(_json(out))
    else:
        print(f"{r.ipopt_status}: {r.message}")
        print(f"optimal N0 = {r.n0_opt:.2f} N: NLP peak {r.peak_amp_m * 1e3:.6f} mm at "
              f"{r.peak_freq_hz:.4f} Hz; exact-law peak {r.verified_peak_amp_m * 1e3:.6f} mm at "
              f"{r.verified_peak_freq_hz:.4f} Hz; {r.ipopt_iterations} Ipopt iterations, "
              f"{out['wall_s']:.1f} s")
    return 0 if r.success else 1


def _cmd_robust_load(args):
    from .optimize import robust_load
    _check_load_range(args)
    if args.a0_max < 0 or args.delta < 0:
        raise UserError("--a0-max and --delta must be >= 0")
    t0 = time.perf_counter()
    r = robust_load(nmin=args.nmin, nmax=args.nmax, a0_max=args.a0_max, n_a0=args.n_a0,
                    delta=args.delta, nh=args.nh, nt=args.nt, eps=args.eps)
    out = {"n0_robust": r.n0_robust, "worst_peak_amp_m": r.worst_peak_amp_m,
           "verified_worst_peak_amp_m": r.verified_worst_peak_amp_m,
           "verified_worst_scenario": r.verified_worst_scenario,
           "n0_nominal": r.n0_nominal, "nominal_peak_amp_m": r.nominal_peak_amp_m,
           "verified_worst_at_nominal_m": r.verified_worst_at_nominal_m,
           "price_of_robustness": r.price_of_robustness, "robust_gain": r.robust_gain,
           "ipopt_iterations": r.ipopt_iterations, "ipopt_status": r.ipopt_status,
           "success": r.success, "message": r.message,
           "scenarios": [{k: v for k, v in sc.items()} for sc in r.scenarios],
           "wall_s": time.perf_counter() - t0}
    if args.json:
        print(_json(out))
    else:
        print(f"{r.ipopt_status}: {r.message}")
        print(f"robust N0 = {r.n0_robust:.2f} N: worst exact peak "
              f"{r.verified_worst_peak_amp_m * 1e3:.6f} mm (nominal N0* = {r.n0_nominal:.2f} N: "
              f"{r.verified_worst_at_nominal_m * 1e3:.6f} mm); price of robustness "
              f"{100 * r.price_of_robustness:.2f} %, {out['wall_s']:.1f} s")
    return 0 if r.success else 1


VERIFY_CASES = ((600.0, 0.0), (1100.0, 0.0), (3000.0, 0.0), (1100.0, 500.0))


def verify(quick=False, nh_list=(7, 33), steps_per_period=None, df_hz=1.0):
    """HBM (cyclic model) against a time integration of the FULL model (timesim.py) at the
    Nh = 7 peak and +-df_hz around it, for N0 = 600, 1100, 3000 N and (1100 N, A0 = 500 N);
    ``quick``: the 1100 N peak only, 512 steps per period.  Returns the --json dict."""
    from .continuation import ContinuationOptions, trace_frf
    from .residual import HBMResidual
    from .timesim import TimeOptions, compare
    t0 = time.perf_counter()
    disk = BladedDisk()
    full = disk.system("full")
    cases = VERIFY_CASES[1:2] if quick else VERIFY_CASES
    steps = steps_per_period or (512 if quick else 2048)
    opts = TimeOptions(steps_per_period=steps)
    res = {nh: HBMResidual(disk.system("cyclic"), nh=nh, nt=max(256, 16 * nh)) for nh in nh_list}
    rows = []
    for n0, a0 in cases:
        r7 = res[nh_list[0]]
        p = r7.system.p(N0=n0, A0=a0)
        br = trace_frf(r7, p, 545.0, 556.0, options=ContinuationOptions(progress=False))
        f_pk = br.peak("tip_amp")[1]
        freqs = [f_pk] if quick else [f_pk - df_hz, f_pk, f_pk + df_hz]
        ref = None
        for nh in nh_list:
            r = res[nh]
            out = compare(full, r, r.system.p(N0=n0, A0=a0), freqs, options=opts,
                          expand=lambda X, nh=nh: disk.expand_cyclic(X, nh), reference=ref)
            ref = ref or [o["time_result"] for o in out]
            for o in out:
                rows.append({"n0": n0, "a0": a0, "nh": nh, "freq_hz": o["freq_hz"],
                             "hbm_amp_m": o["hbm_amp_m"], "time_amp_m": o["time_amp_m"],
                             "rel_err": o["rel_err"], "time_status": o["time_status"]})
    by_nh = {str(nh): max(abs(r["rel_err"]) for r in rows if r["nh"] == nh) for nh in nh_list}
    return {"max_rel_err": by_nh[str(nh_list[0])], "max_rel_err_by_nh": by_nh,
            "steps_per_period": steps, "cases": rows, "wall_s": time.perf_counter() - t0}


def _cmd_verify(args):
    try:
        nh_list = tuple(int(v) for v in args.nh.split(","))
    except ValueError:
        raise UserError(f"--nh = {args.nh!r} must be a comma-separated list of integers") from None
    if not nh_list or min(nh_list) < 1:
        raise UserError("--nh values must be >= 1")
    out = verify(quick=args.quick, nh_list=nh_list)
    if args.json:
        print(_json(out))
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
    from .studies import reproduce
    _writable("--out", args.out, is_dir=True)
    out = reproduce(args.out, quick=args.quick)
    print(f"wrote {args.out}/summary.md and {args.out}/summary.json "
          f"({out['wall_s']['total']:.1f} s)")
    md = f"{args.out}/summary.md"
    with open(md, encoding="utf-8") as fh:
        print(fh.read())
    return 0


def _cmd_study(args):
    """Run a study grid (casadi_hbm.study); Ctrl-C/SIGTERM keep every finished case."""
    import os
    import signal
    from .study import load_grid, run_study
    cases, options = load_grid(args.grid)
    name = os.path.splitext(os.path.basename(args.grid))[0]
    out = args.out or os.path.join("out", "study", name)
    _writable("--out", out, is_dir=True)
    try:
        os.makedirs(out, exist_ok=True)
    except OSError as e:
        raise UserError(f"--out {out}: cannot create the folder ({e.strerror})") from None
    if args.workers is not None and args.workers < 1:
        raise UserError(f"--workers = {args.workers} is out of range; allowed [1, inf)")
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

    def show(n, total, row):
        sys.stderr.write(f"[{n}/{total}] N0 = {row.get('n0', float('nan')):g} N: "
                         f"{row['status']}, peak {row['peak_amp_m'] * 1e3:.6f} mm, "
                         f"x{row['magnification']:.4f}, {row['wall_s']:.1f} s\n")

    def on_term(signum, frame):
        raise KeyboardInterrupt

    old = signal.signal(signal.SIGTERM, on_term)
    try:
        r = run_study(cases, out, executor=executor, workers=args.workers, options=options,
                      compile=_SWITCH[args.compile],
                      progress=None if (args.json or args.quiet) else show)
    except KeyboardInterrupt:
        sys.stderr.write(f"casadi-hbm: interrupted; the finished cases are kept in {out}; "
                         "rerun the same command to resume\n")
        return 130
    finally:
        signal.signal(signal.SIGTERM, old)
        if client is not None:
            client.close()
    failed = sum(1 for row in r.rows if row["status"] != "completed")
    summary = {"results": str(r.path), "n_cases": r.n_cases, "n_run": r.n_run,
               "n_skipped": r.n_skipped, "n_not_completed": failed, "wall_s": r.wall_s}
    if args.json:
        print(_json(summary))
    else:
        print(f"{r.n_cases} cases ({r.n_run} run, {r.n_skipped} already finished, {failed} not "
              f"completed) in {r.wall_s:.1f} s -> {r.path}")
    return 0 if failed == 0 else 1


def _add_study_parser(sub):
    st = sub.add_parser("study", help="run a grid of frequency responses (TOML) into one table")
    st.add_argument("grid", help="study file (TOML; see studies/grids/example.toml)")
    st.add_argument("--out", default=None, help="output folder (out/study/<grid name>)")
    st.add_argument("--workers", type=int, default=None,
                    help="local worker processes (default: all cores; 1: in this process)")
    st.add_argument("--dask", metavar="ADDRESS", default=None,
                    help="run on the Dask scheduler at ADDRESS (optional extra 'dask')")
    st.add_argument("--compile", nargs="?", const="on", default="auto",
                    choices=("auto", "on", "off"),
                    help="generated C for the contact march, cached on disk, loaded once per "
                         "worker: auto (default: full-model cases, if a compiler works), on, off")
    st.add_argument("--json", action="store_true", help="print one JSON line")
    st.add_argument("--quiet", action="store_true", help="no progress lines")
    st.set_defaults(func=_cmd_study)


def build_parser() -> argparse.ArgumentParser:
    ap = _Parser(prog="casadi-hbm", description=__doc__)
    sub = ap.add_subparsers(dest="command", required=True, parser_class=_Parser)
    m = sub.add_parser("modes", help="linear natural frequencies per nodal diameter")
    m.add_argument("--nd", type=int, default=None, help="only this nodal diameter")
    m.add_argument("--sectors", type=int, default=30, help="number of sectors (default 30)")
    m.add_argument("--json", action="store_true", help="print one JSON line")
    m.set_defaults(func=_cmd_modes)

    f = sub.add_parser("frf", help="frequency response of the friction-damped bladed disk")
    f.add_argument("--n0", type=float, default=1100.0, help="static normal load N0, N (1100)")
    f.add_argument("--a0", type=float, default=0.0, help="normal-load fluctuation A0, N (0)")
    f.add_argument("--e0", type=float, default=5.0, help="excitation amplitude E0, N (5)")
    f.add_argument("--nh", type=int, default=7, help="retained harmonics Nh (7)")
    f.add_argument("--nt", type=int, default=256, help="AFT time samples Nt (256)")
    f.add_argument("--fmin", type=float, default=545.0, help="start frequency, Hz (545)")
    f.add_argument("--fmax", type=float, default=556.0, help="end frequency, Hz (556)")
    f.add_argument("--model", choices=("cyclic", "full"), default="cyclic")
    f.add_argument("--solver", choices=("pseudo", "paper"), default="pseudo")
    f.add_argument("--max-points", type=int, default=5000, help="point limit (5000)")
    f.add_argument("--csv", metavar="PATH", help="write the branch as CSV")
    f.add_argument("--save", metavar="PATH", help="write the branch as .npz")
    f.add_argument("--plot", metavar="PATH", help="write a PNG of the response")
    f.add_argument("--check", action="store_true",
                   help="re-solve the peak with many more harmonics and report the truncation error")
    f.add_argument("--stability", action="store_true",
                   help="Floquet exponents by Hill's method at every point (unstable dashed)")
    f.add_argument("--compile", nargs="?", const="on", default="auto", choices=("auto", "on", "off"),
                   help="generated C for the contact march, compiled once and cached on disk: "
                        "auto (default: for the full model, if a compiler works), on, off")
    f.add_argument("--condense", choices=("auto", "on", "off"), default="auto",
                   help="solve on the contact coordinates (exact condensation): auto (default: "
                        "when it pays), on, off")
    f.add_argument("--json", action="store_true", help="print one JSON line")
    f.add_argument("--quiet", action="store_true", help="no progress line")
    f.set_defaults(func=_cmd_frf)

    o = sub.add_parser("optimize-load", help="Ipopt: the N0 that minimises the resonance peak")
    o.add_argument("--nmin", type=float, default=600.0, help="lower bound of N0, N (600)")
    o.add_argument("--nmax", type=float, default=3000.0, help="upper bound of N0, N (3000)")
    o.add_argument("--a0", type=float, default=0.0, help="normal-load fluctuation A0, N (0)")
    o.add_argument("--nh", type=int, default=7)
    o.add_argument("--nt", type=int, default=256)
    o.add_argument("--eps", type=float, default=1e-3, help="smoothing width of the NLP law (1e-3)")
    o.add_argument("--json", action="store_true")
    o.set_defaults(func=_cmd_optimize_load)

    rb = sub.add_parser("robust-load", help="Ipopt: the N0 minimising the worst peak over "
                                            "A0 in [0, a0-max] and an N0 tolerance +-delta")
    rb.add_argument("--nmin", type=float, default=600.0)
    rb.add_argument("--nmax", type=float, default=3000.0)
    rb.add_argument("--a0-max", type=float, default=1000.0, help="largest fluctuation A0, N")
    rb.add_argument("--n-a0", type=int, default=3, help="A0 samples in [0, a0-max] (3)")
    rb.add_argument("--delta", type=float, default=50.0, help="N0 tolerance, N (50)")
    rb.add_argument("--nh", type=int, default=7)
    rb.add_argument("--nt", type=int, default=256)
    rb.add_argument("--eps", type=float, default=1e-3)
    rb.add_argument("--json", action="store_true")
    rb.set_defaults(func=_cmd_robust_load)

    v = sub.add_parser("verify", help="HBM against time integration of the full disk")
    v.add_argument("--quick", action="store_true", help="the N0 = 1100 N peak only")
    v.add_argument("--nh", default="7,33", help="HBM harmonic counts to compare (7,33)")
    v.add_argument("--json", action="store_true")
    v.set_defaults(func=_cmd_verify)

    r = sub.add_parser("reproduce", help="the paper's studies (Figs. 2-4) and a comparison table")
    r.add_argument("--out", default="out/reproduce", help="output folder (out/reproduce)")
    r.add_argument("--quick", action="store_true", help="reduced settings (smoke test)")
    r.set_defaults(func=_cmd_reproduce)
    _add_study_parser(sub)
    return ap


def main(argv=None) -> int:
    from ._threads import limited
    args = build_parser().parse_args(argv)
    try:
        with limited():                      # the library's BLAS threads (_threads.py)
            rc = args.func(args)
    except (UserError, ValueError, OSError) as e:
        sys.stderr.write(f"casadi-hbm: error: {e}\n")
        return 2
    return int(rc or 0)


if __name__ == "__main__":
    raise SystemExit(main())
