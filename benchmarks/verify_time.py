"""Independent time-domain verification of the bladed-disk HBM (issue 7, part 1).

The cyclic one-sector HBM (Nh harmonics, Nt AFT samples) of the Table 1 disk against a time
integration of the FULL 30-sector model (120 DOFs, 30 Jenkins contacts, casadi_hbm.timesim:
Newmark average acceleration with an exact per-step return mapping), run to steady state.

For each case (N0, A0) the Nh = 7 HBM peak is located (``trace_frf(...).peak("tip_amp_m")``, the
reference configuration), and the response ``max_j max_t |x_tip,j(t)|`` is compared at three
frequencies (peak - df, peak, peak + df) for every HBM configuration.  The time integration is
run once per frequency, at successively doubled steps per period (each run seeded with the
previous run's final state; the first with the HBM solution of the largest Nh); the finest run
is the reference (``rel_err = HBM / time - 1``), the changes on doubling show that it is
converged, and their Richardson extrapolation gives its error estimate (``time_err_est``) and a
second reference (``rel_err_vs_extrapolated``).  ``--seed-check`` repeats one point seeded
with the Nh = 7 solution instead (the steady state must not depend on the seed).  The time
integration is independent of the HBM configurations: ``--reuse-time DIR`` takes it from an
earlier run's output to add or change HBM configurations in seconds.

Outputs (in --out): agreement.csv (one row per case, frequency and HBM configuration),
agreement_wide.csv, time_convergence.csv, harmonic_map.csv (harmonic -> nodal diameter ->
root-disk natural frequencies), summary.json (worst error per configuration, the smallest Nh
within --threshold, runtimes).

    python benchmarks/verify_time.py --seed-check --jobs 2 --out OUT
    python benchmarks/verify_time.py --reuse-time OUT --configs 7:256,33:528 --out OUT2
"""
from __future__ import annotations

import argparse
import csv
import json
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

import casadi_hbm as ch
from casadi_hbm.timesim import TimeOptions, compare, integrate

DEFAULT_CONFIGS = ("7:256,11:256,15:256,19:304,21:336,23:368,25:400,27:432,29:464,31:496,"
                   "31:992,33:528,35:560,37:592,39:624,41:656,41:1312,61:976,61:1952")
"""HBM configurations Nh:Nt (Nt = max(256, 16 Nh), and twice that for an AFT check)."""


def _pairs(text, conv=float):
    return [tuple(conv(v) for v in item.split(":")) for item in text.split(",") if item]


def _pad(X, nh_from, nh_to, ndof=4):
    """Coefficients of one Nh in the layout of another (truncated or zero-padded)."""
    Xr = np.asarray(X).reshape(ndof, 2 * nh_from + 1)
    out = np.zeros((ndof, 2 * nh_to + 1))
    m = min(Xr.shape[1], out.shape[1])
    out[:, :m] = Xr[:, :m]
    return out.ravel()


def _write_csv(path, rows, cols=None):
    cols = cols or list(rows[0])
    with open(path, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=cols, extrasaction="ignore")
        w.writeheader()
        for r in rows:
            w.writerow({k: (f"{v:.10g}" if isinstance(v, float) else v) for k, v in r.items()
                        if k in cols})


def _time_chain(job):
    """Time integration at one point for each steps-per-period value, each run seeded with
    the previous run's final state; returns (convergence records, finest TimeResult)."""
    full, (N0, A0, label, fz, seed), steps, tol, max_periods = job
    recs, prev_amp, tr = [], None, None
    for ns in steps:
        opt = TimeOptions(steps_per_period=ns, tol=tol, max_periods=max_periods)
        tr = integrate(full, full.p(N0=N0, A0=A0), 2 * np.pi * fz, seed=seed, options=opt,
                       amp_dofs="tip")
        seed = tr.final_state
        change = np.nan if prev_amp is None else tr.amplitude / prev_amp - 1
        recs.append({"N0": N0, "A0": A0, "position": label, "freq_hz": fz,
                     "steps_per_period": ns, "time_amp_m": tr.amplitude,
                     "rel_change_vs_coarser": change, "status": tr.status,
                     "periods": tr.periods, "last_change": tr.last_change,
                     "transient_estimate": tr.transient_estimate,
                     "qp_fallbacks": tr.stats["qp_fallbacks"],
                     "qp_patterns": tr.stats["qp_patterns"], "wall_s": tr.wall_s})
        ch_s = "" if prev_amp is None else f"  change {change:+.2e}"
        print(f"  N0 = {N0:g}, A0 = {A0:g}, {label:5s} {fz:9.4f} Hz, Ns = {ns:5d}: "
              f"{tr.amplitude * 1e3:.6f} mm  {tr.status} after {tr.periods} periods "
              f"(transient est. {tr.transient_estimate:.1e}), {tr.wall_s:.0f} s{ch_s}", flush=True)
        prev_amp = tr.amplitude
    tr.x = tr.v = tr.fe = None            # keep the returned object small
    return recs, tr


def harmonic_map(disk, f_hz, nh_max):
    """Harmonic h -> nodal diameter and the root-disk (4th family) natural frequencies there."""
    fam3 = disk.modes(family=3)
    rows = []
    for h in range(1, nh_max + 1):
        nd = disk.nodal_diameter(h)
        rows.append({"h": h, "nd": nd, "h_times_f_hz": h * f_hz,
                     "rootdisk_frictionless_hz": fam3["frictionless_hz"][nd],
                     "rootdisk_bonded_hz": fam3["bonded_hz"][nd]})
    return rows


def _read_time_csv(path):
    """Rows of an earlier run's time_convergence.csv (numbers parsed)."""
    rows = []
    with open(path, newline="") as fh:
        for r in csv.DictReader(fh):
            for k, v in r.items():
                try:
                    r[k] = float(v)
                except ValueError:
                    pass
            rows.append(r)
    return rows


def _extrapolate(recs):
    """Richardson extrapolation of the finest two step levels (2nd-order scheme, steps doubled)
    and the order observed over the finest three: (A_finest, A_extrapolated, err_est, order)."""
    recs = sorted(recs, key=lambda r: r["steps_per_period"])
    a = [r["time_amp_m"] for r in recs]
    if len(a) < 2:
        return a[-1], np.nan, np.nan, np.nan
    ext = a[-1] + (a[-1] - a[-2]) / 3.0
    order = np.nan
    if len(a) >= 3 and a[-1] != a[-2]:
        order = float(np.log2(abs((a[-2] - a[-3]) / (a[-1] - a[-2]))))
    return a[-1], ext, abs(a[-1] / ext - 1), order


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", default="benchmarks/out/verify_time", help="output folder")
    ap.add_argument("--cases", default="600:0,1100:0,3000:0,1100:500", help="N0:A0 list")
    ap.add_argument("--configs", default=DEFAULT_CONFIGS, help="HBM Nh:Nt list (7:256 first)")
    ap.add_argument("--df", type=float, default=1.0, help="offset of the off-peak frequencies, Hz")
    ap.add_argument("--steps", default="1024,2048,4096",
                    help="time steps per period, successively refined")
    ap.add_argument("--tol", type=float, default=1e-7, help="steady-state tolerance")
    ap.add_argument("--max-periods", type=int, default=6000)
    ap.add_argument("--threshold", type=float, default=0.005, help="agreement criterion")
    ap.add_argument("--seed-check", action="store_true",
                    help="repeat the first case's peak seeded with the Nh = 7 solution")
    ap.add_argument("--jobs", type=int, default=1, help="parallel time integrations")
    ap.add_argument("--reuse-time", default=None, metavar="DIR",
                    help="take the time integrations from DIR/time_convergence.csv of an "
                         "earlier run with the same cases, df and steps (HBM part only)")
    ap.add_argument("--quick", action="store_true", help="smoke-test settings (not converged)")
    args = ap.parse_args(argv)
    if args.quick:
        args.cases, args.configs, args.steps = "1100:0", "7:256,15:256", "128,256"
        args.max_periods = min(args.max_periods, 4)
    t_all = time.perf_counter()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    cases = _pairs(args.cases)
    configs = [(int(a), int(b)) for a, b in _pairs(args.configs)]
    steps = [int(s) for s in args.steps.split(",")]
    if configs[0] != (7, 256):
        configs.insert(0, (7, 256))
    disk = ch.BladedDisk()
    cyc, full = disk.system("cyclic"), disk.system("full")

    residuals, build_s = {}, {}
    for cfg in configs:
        t0 = time.perf_counter()
        residuals[cfg] = ch.HBMResidual(cyc, nh=cfg[0], nt=cfg[1])
        build_s[f"{cfg[0]}:{cfg[1]}"] = time.perf_counter() - t0
    print(f"built {len(configs)} cyclic HBM residuals in {sum(build_s.values()):.1f} s", flush=True)
    ref = residuals[(7, 256)]
    seed_cfg = max(configs, key=lambda c: (c[0], c[1]))

    # 1) Nh = 7 peaks and the HBM solutions of every configuration (cheap: cyclic model)
    peaks, points = [], []
    timing = {"trace_s": 0.0, "hbm_solve_s": 0.0, "time_s": 0.0}
    labels = ["below", "peak", "above"]
    for N0, A0 in cases:
        p = cyc.p(N0=N0, A0=A0)
        t0 = time.perf_counter()
        br = ch.trace_frf(ref, p, 545, 556, options=ch.ContinuationOptions(progress=False))
        amp_pk, f_pk = br.peak("tip_amp_m")[:2]
        timing["trace_s"] += time.perf_counter() - t0
        peaks.append({"N0": N0, "A0": A0, "peak_hz": f_pk, "peak_amp_m": amp_pk,
                      "branch_status": br.status})
        freqs = [f_pk - args.df, f_pk, f_pk + args.df]
        print(f"N0 = {N0:g} N, A0 = {A0:g} N: Nh = 7 peak {amp_pk * 1e3:.5f} mm at "
              f"{f_pk:.4f} Hz", flush=True)
        t0 = time.perf_counter()
        sols, prev = {}, None
        for cfg in configs:                   # each seeded by the previous one, padded
            X = []
            for i, fz in enumerate(freqs):
                x0 = None if prev is None else _pad(prev[1][i], prev[0][0], cfg[0])
                s = ch.solve_at(residuals[cfg], 2 * np.pi * fz, p, x0=x0)
                if not s.success:
                    s = ch.solve_at(residuals[cfg], 2 * np.pi * fz, p)
                X.append(s.x)
            sols[cfg] = np.array(X)
            prev = (cfg, X)
        timing["hbm_solve_s"] += time.perf_counter() - t0
        points.append({"N0": N0, "A0": A0, "p": p, "freqs": freqs, "sols": sols})

    # 2) time integration of the FULL model at every point, successively refined
    tasks = [(pt["N0"], pt["A0"], labels[i], fz,
              disk.expand_cyclic(pt["sols"][seed_cfg][i], seed_cfg[0]))
             for pt in points for i, fz in enumerate(pt["freqs"])]
    if args.seed_check and points:
        pt = points[0]
        tasks.append((pt["N0"], pt["A0"], "peak/Nh7-seed", pt["freqs"][1],
                      disk.expand_cyclic(pt["sols"][(7, 256)][1], 7)))
    t0 = time.perf_counter()
    if args.reuse_time:
        old = _read_time_csv(Path(args.reuse_time) / "time_convergence.csv")
        tconv = []
        for N0, A0, lab, fz, _ in tasks:
            recs = [r for r in old if (r["N0"], r["A0"], r["position"]) == (N0, A0, lab)
                    and r["steps_per_period"] in steps]
            if len(recs) != len(steps) or any(abs(r["freq_hz"] - fz) > 1e-6 for r in recs):
                raise SystemExit(f"--reuse-time: no matching records for N0 = {N0}, "
                                 f"A0 = {A0}, {lab} at {fz} Hz with steps {steps}")
            tconv.extend(recs)
        print(f"time integrations reused from {args.reuse_time}")
    else:
        run = [(full, task, steps, args.tol, args.max_periods) for task in tasks]
        if args.jobs > 1:
            with ProcessPoolExecutor(max_workers=args.jobs) as ex:
                chains = list(ex.map(_time_chain, run))
        else:
            chains = [_time_chain(r) for r in run]
        tconv = [rec for recs, _ in chains for rec in recs]
    timing["time_s"] = time.perf_counter() - t0
    timing["time_integration_wall_s_sum"] = float(sum(r["wall_s"] for r in tconv))
    tref = {}
    for N0, A0, lab, fz, _ in tasks:
        recs = [r for r in tconv if (r["N0"], r["A0"], r["position"]) == (N0, A0, lab)]
        tref[(N0, A0, lab)] = _extrapolate(recs)
    seed_check = None
    if args.seed_check and points:
        pt = points[0]
        a = tref[(pt["N0"], pt["A0"], "peak/Nh7-seed")][0]
        b = tref[(pt["N0"], pt["A0"], "peak")][0]
        seed_check = {"N0": pt["N0"], "A0": pt["A0"], "freq_hz": pt["freqs"][1],
                      "time_amp_m_nh7_seed": a, "time_amp_m_default_seed": b,
                      "rel_diff": a / b - 1}
        print(f"seed check: seeded with the Nh = 7 solution {a * 1e3:.6f} mm vs "
              f"{b * 1e3:.6f} mm ({seed_check['rel_diff']:+.2e})")

    # 3) agreement of every configuration (compare() re-solves each HBM from its solution)
    agree, wide = [], []
    for pt in points:
        N0, A0, freqs = pt["N0"], pt["A0"], pt["freqs"]
        tr = [tref[(N0, A0, lab)] for lab in labels]
        wrow = [{"N0": N0, "A0": A0, "position": labels[i], "freq_hz": fz,
                 "time_amp_m": tr[i][0], "time_amp_extrapolated_m": tr[i][1],
                 "time_err_est": tr[i][2], "time_observed_order": tr[i][3],
                 "time_steps_per_period": steps[-1]} for i, fz in enumerate(freqs)]
        for cfg in configs:
            nh = cfg[0]
            rows = compare(full, residuals[cfg], pt["p"], freqs, x0=pt["sols"][cfg],
                           reference=[t[0] for t in tr])
            for i, r in enumerate(rows):
                agree.append({"N0": N0, "A0": A0, "position": labels[i], "freq_hz": r["freq_hz"],
                              "nh": nh, "nt": cfg[1], "hbm_amp_m": r["hbm_amp_m"],
                              "time_amp_m": r["time_amp_m"], "rel_err": r["rel_err"],
                              "rel_err_vs_extrapolated": r["hbm_amp_m"] / tr[i][1] - 1,
                              "hbm_converged": r["hbm_converged"],
                              "time_steps_per_period": steps[-1]})
                wrow[i][f"rel_err_nh{nh}_nt{cfg[1]}"] = r["rel_err"]
        wide.extend(wrow)

    # summary: worst agreement per configuration, smallest Nh within the threshold
    per_cfg = []
    for cfg in configs:
        sel = [a for a in agree if (a["nh"], a["nt"]) == cfg]
        per_cfg.append({"nh": cfg[0], "nt": cfg[1],
                        "max_abs_rel_err": max(abs(a["rel_err"]) for a in sel),
                        "max_abs_rel_err_vs_extrapolated": max(
                            abs(a["rel_err_vs_extrapolated"]) for a in sel),
                        "mean_abs_rel_err": float(np.mean([abs(a["rel_err"]) for a in sel])),
                        "all_hbm_converged": all(a["hbm_converged"] for a in sel),
                        "build_s": build_s[f"{cfg[0]}:{cfg[1]}"]})
    ok = sorted({c["nh"] for c in per_cfg if c["max_abs_rel_err"] <= args.threshold})
    nhs = sorted({c["nh"] for c in per_cfg})
    # the smallest Nh from which every larger configuration agrees as well
    stable = next((n for n in nhs if all(c["max_abs_rel_err"] <= args.threshold
                                        for c in per_cfg if c["nh"] >= n)), None)
    f_ref = peaks[0]["peak_hz"] if peaks else 550.0
    hmap = harmonic_map(disk, f_ref, max(c[0] for c in configs))
    _write_csv(out / "agreement.csv", agree)
    _write_csv(out / "agreement_wide.csv", wide, list(wide[0]))
    _write_csv(out / "time_convergence.csv", tconv)
    _write_csv(out / "harmonic_map.csv", hmap)
    summary = {"threshold": args.threshold, "configs": per_cfg,
               "nh_within_threshold": ok, "smallest_nh_within_threshold_from_on": stable,
               "max_time_err_est": float(np.nanmax([w["time_err_est"] for w in wide])),
               "peaks_nh7": peaks, "steps_per_period": steps, "tol": args.tol,
               "seed_config": list(seed_cfg), "seed_check": seed_check, "timing_s": timing,
               "reused_time_from": args.reuse_time,
               "wall_s": time.perf_counter() - t_all, "quick": args.quick}
    (out / "summary.json").write_text(json.dumps(summary, indent=2, default=float))

    print("\nAgreement with the full-model time integration (Ns = "
          f"{steps[-1]}), rel_err = HBM / time - 1:")
    head = f"{'N0':>6} {'A0':>5} {'pos':>5} {'f [Hz]':>9} {'time [mm]':>10} {'t.err':>7}"
    for cfg in configs:
        head += f" {'Nh' + str(cfg[0]) + '/' + str(cfg[1]):>9}"
    print(head)
    for r in wide:
        line = (f"{r['N0']:6g} {r['A0']:5g} {r['position']:>5} {r['freq_hz']:9.4f} "
                f"{r['time_amp_m'] * 1e3:10.6f} {r['time_err_est']:7.1e}")
        for cfg in configs:
            line += f" {r[f'rel_err_nh{cfg[0]}_nt{cfg[1]}'] * 100:8.3f}%"
        print(line)
    print("\nworst |rel_err| per configuration (vs the finest run; vs its Richardson value):")
    for c in per_cfg:
        print(f"  Nh = {c['nh']:3d}, Nt = {c['nt']:5d}: {c['max_abs_rel_err'] * 100:7.3f} %"
              f"  {c['max_abs_rel_err_vs_extrapolated'] * 100:7.3f} %   (build {c['build_s']:.1f} s)")
    print(f"\nNh within {args.threshold * 100:g} % at every point: {ok}; smallest Nh from which "
          f"all larger configurations agree: {stable}")
    print(f"wall time {summary['wall_s']:.0f} s (time integration {timing['time_s']:.0f} s); "
          f"results in {out}")
    return summary


if __name__ == "__main__":
    main(sys.argv[1:])
