"""Nonlinear modes of the Table 1 disk (issue 16, item 5): the backbone of the ND1 travelling
wave of the first family, frequency and modal damping ratio against the tip amplitude, at
several static normal loads, by the extended periodic motion concept (casadi_hbm.nma).

    python studies/nonlinear_modes.py --out out/nonlinear_modes [--quick]
        [--n0 300,600,1100,3000] [--nd 1] [--nh 7] [--amin 1e-5] [--amax 3e-2]

One residual of the cyclic model (N0 is a parameter; E0 = 0: the EPMC is autonomous), one
backbone per N0 from the stuck ND1 mode (``BladedDisk.modes``' bonded frequency) in the tip's
harmonic-1 amplitude (``norm="tip"``, m).  Printed: per N0 the largest modal damping ratio and
the amplitude where it occurs, the frequency at both ends against the linear stuck and free
frequencies, the points and the time; the harmonic truncation of the backbone (each backbone
re-solved with the reference set of ``casadi_hbm.truncation.reference_harmonics``, the
harmonics that reach past the highest stuck natural frequency, at the damping peak, a decade
either side and amax: ``casadi_hbm.backbone_truncation``);
and the cost of one backbone against one forced response (E0 = 5 N, 545-556 Hz) on the same
residual.  Writes ``nonlinear_modes.csv`` (one row per backbone point and N0, with the
fractions of the period the joint sticks, slips and is open),
``nonlinear_modes.json`` (the summary) and ``nonlinear_modes.png`` (the figure).
"""
from __future__ import annotations

import argparse
import csv
import json
import sys
import time
from pathlib import Path

import numpy as np

import casadi_hbm as ch
from casadi_hbm import plot
from casadi_hbm.bladed_disk import DISK, F_RANGE_HZ, ROOT, TIP
from casadi_hbm.harmonics import auto_nt

QUIET = ch.ContinuationOptions(progress=False)


def backbones(disk, nh, n0s, amin, amax):
    """One backbone per N0 on one residual: ({N0: Backbone}, the residual, build seconds)."""
    t0 = time.perf_counter()
    nt = auto_nt(nh, disk.nt_multiple())
    res = ch.HBMResidual(disk.system("cyclic"), nh=nh, nt=nt)
    build = time.perf_counter() - t0
    near = disk.modes()["bonded_hz"][disk.engine_order]
    out = {n0: ch.backbone(res, res.system.p(N0=n0, E0=0.0), amin, amax, near_hz=near,
                           norm="tip") for n0 in n0s}
    return out, res, build


def cost(res, disk, n0, amin, amax, repeats=3):
    """Seconds of one backbone and of one forced response (E0 = 5 N over F_RANGE_HZ) on the
    same residual at N0 = ``n0``, interleaved, the least of ``repeats`` each (a shared
    machine's timings are noisy)."""
    near = disk.modes()["bonded_hz"][disk.engine_order]
    tb, tf = [], []
    for _ in range(repeats):
        t = time.perf_counter()
        bb = ch.backbone(res, res.system.p(N0=n0, E0=0.0), amin, amax, near_hz=near,
                         norm="tip")
        tb.append(time.perf_counter() - t)
        t = time.perf_counter()
        br = ch.trace_frf(res, res.system.p(N0=n0, E0=5.0), *F_RANGE_HZ, options=QUIET)
        tf.append(time.perf_counter() - t)
    return {"n0_n": n0, "backbone_s": min(tb), "backbone_points": len(bb.a),
            "forced_s": min(tf), "forced_points": br.n_points, "forced_status": br.status,
            "repeats": repeats}


def run(out_dir, n0s, nd, nh, amin, amax, quick=False):
    t0 = time.perf_counter()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    disk = ch.BladedDisk(engine_order=nd, e0=0.0)
    bbs, res, build = backbones(disk, nh, n0s, amin, amax)
    short = [f"N0 = {n0:g} N: {len(bb)} point(s), {bb.status}: {bb.message}"
             for n0, bb in bbs.items() if len(bb) < 2]
    if short:                       # nothing to summarise, plot or estimate on
        raise RuntimeError("a backbone has fewer than 2 points: " + "; ".join(short))
    lin = disk.modes()
    summary = {"nd": nd, "nh": nh, "nt": res.layout.nt, "amin_m": amin, "amax_m": amax,
               "build_s": build, "linear_stuck_hz": lin["bonded_hz"][nd],
               "linear_free_hz": lin["frictionless_hz"][nd], "loads": []}
    # the slip onset: the joint's relative amplitude reaches mu N0 / kx; in the stuck mode's
    # shape (the first point's) the joint moves joint_per_tip times the tip
    X0 = next(iter(bbs.values())).X[0].reshape(res.system.ndof, -1)
    c, s_ = res.layout.columns(1)
    joint = X0[ROOT] - X0[DISK]
    joint_per_tip = float(np.hypot(joint[c], joint[s_]) / np.hypot(X0[TIP, c], X0[TIP, s_]))
    summary["joint_per_tip"] = joint_per_tip
    for n0, bb in bbs.items():
        k = int(np.argmax(bb.zeta))
        onset = disk.mu * n0 / disk.kx
        summary["loads"].append({
            "slip_onset_joint_m": onset, "slip_onset_tip_m": onset / joint_per_tip,
            "n0_n": n0, "status": bb.status, "message": bb.message, "points": len(bb.a),
            "a_reached_m": [float(bb.a[0]), float(bb.a[-1])],
            "zeta_max": float(bb.zeta[k]), "zeta_max_a_m": float(bb.a[k]),
            "zeta_max_freq_hz": float(bb.freq_hz[k]),
            "zeta_max_slip": float(bb.records["contact0_status"][k, 1]),
            "freq_first_hz": float(bb.freq_hz[0]), "freq_last_hz": float(bb.freq_hz[-1]),
            "zeta_first": float(bb.zeta[0]), "zeta_last": float(bb.zeta[-1]),
            "wall_s": float(bb.counters["wall_s"]),
            "newton_iterations": int(bb.counters["newton_iterations"])})
    if not quick:
        for row, bb in zip(summary["loads"], bbs.values()):
            row["truncation"] = ch.backbone_truncation(bb, res,
                                                       nt_multiple=disk.nt_multiple()).as_dict()
        summary["cost"] = cost(res, disk, min(n0s, key=lambda n: abs(n - 1100.0)), amin, amax)
    with open(out / "nonlinear_modes.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["n0_n", "a_tip_m", "freq_hz", "omega_rad_s", "xi_1_s", "zeta", "stick",
                    "slip", "open"])
        for n0, bb in bbs.items():
            st = bb.records["contact0_status"]            # fractions of the period
            for row in zip(bb.a, bb.freq_hz, bb.omega, bb.xi, bb.zeta, *st.T):
                w.writerow([n0, *(f"{v:.10g}" for v in row)])
    summary["wall_s"] = time.perf_counter() - t0
    (out / "nonlinear_modes.json").write_text(json.dumps(summary, indent=2))
    plot.backbones(list(bbs.values()), [f"N0 = {n0:g} N" for n0 in bbs],
                   path=str(out / "nonlinear_modes.png"),
                   title=f"ND{nd} nonlinear modes of the Table 1 disk, Nh = {nh}")
    return summary


def report(s) -> str:
    lines = [f"ND{s['nd']} backbones, cyclic model, Nh = {s['nh']}, Nt = {s['nt']}, tip "
             f"amplitude {s['amin_m']:g} to {s['amax_m']:g} m",
             f"linear ND{s['nd']}: stuck {s['linear_stuck_hz']:.4f} Hz, free "
             f"{s['linear_free_hz']:.4f} Hz",
             f"slip onset: the joint's relative amplitude reaches mu N0 / kx; the stuck mode "
             f"moves the joint {s['joint_per_tip']:.6f} times the tip",
             "damping ratio zeta in %; its largest value on the backbone's points",
             f"{'N0 (N)':>8} {'onset (um)':>10} {'at tip (m)':>11} {'zeta max':>9} "
             f"{'at a (m)':>11} {'/ onset':>8} {'slip there':>10} "
             f"{'f there (Hz)':>13} "
             f"{'f(amin) Hz':>11} {'f(amax) Hz':>11} {'zeta(amin)':>11} {'points':>7}  status"]
    for r in s["loads"]:
        lines.append(f"{r['n0_n']:>8g} {1e6 * r['slip_onset_joint_m']:>10.4f} "
                     f"{r['slip_onset_tip_m']:>11.4e} {100 * r['zeta_max']:>9.5f} "
                     f"{r['zeta_max_a_m']:>11.4e} "
                     f"{r['zeta_max_a_m'] / r['slip_onset_tip_m']:>8.3f} "
                     f"{100 * r['zeta_max_slip']:>9.1f}% "
                     f"{r['zeta_max_freq_hz']:>13.4f} {r['freq_first_hz']:>11.4f} "
                     f"{r['freq_last_hz']:>11.4f} {100 * r['zeta_first']:>11.5f} "
                     f"{r['points']:>7d}  {r['status']}")
    tr = [r["truncation"] for r in s["loads"] if "truncation" in r]
    if tr:
        lines.append(f"truncation (casadi_hbm.backbone_truncation): Nh = {s['nh']} against "
                     f"Nh = {max(tr[0]['reference'])} (Nt = {tr[0]['reference_nt']}), relative, "
                     "at the damping peak, a decade below and above it, and amax")
        for r in s["loads"]:
            t = r["truncation"]
            pts = "; ".join(f"{a:.3e} m: f {100 * df:+.4f} %, zeta {100 * dz:+.3f} % (h {h})"
                            for a, df, dz, h in zip(t["a"], t["freq_rel_err"],
                                                    t["zeta_rel_err"], t["harmonic"]))
            lines.append(f"  N0 = {r['n0_n']:g} N: {pts}")
    times = ", ".join(f"{r['wall_s']:.2f}" for r in s["loads"])
    lines.append(f"time: backbones {times} s (Nh = {s['nh']}; residual built in "
                 f"{s['build_s']:.2f} s)")
    if tr:
        lines.append("time: truncation estimates "
                     + ", ".join(f"{t['wall_s']:.2f}" for t in tr) + " s")
    if "cost" in s:
        c = s["cost"]
        lines.append(f"time: at N0 = {c['n0_n']:g} N on the same residual (least of "
                     f"{c['repeats']}, interleaved): backbone {c['backbone_s']:.3f} s "
                     f"({c['backbone_points']} points), forced response {F_RANGE_HZ[0]:g}-"
                     f"{F_RANGE_HZ[1]:g} Hz {c['forced_s']:.3f} s ({c['forced_points']} "
                     f"points, {c['forced_status']})")
    return "\n".join(lines)


def floats(text):
    return [float(v) for v in text.split(",") if v.strip()]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description="ND1 nonlinear modes of the Table 1 disk")
    ap.add_argument("--out", default="out/nonlinear_modes")
    ap.add_argument("--quick", action="store_true",
                    help="two loads, Nh = 3, no truncation comparison or forced response")
    ap.add_argument("--n0", default=None, help="static normal loads, N (comma separated)")
    ap.add_argument("--nd", type=int, default=1)
    ap.add_argument("--nh", type=int, default=None, help="harmonics 0..Nh (default 7; quick 3)")
    ap.add_argument("--amin", type=float, default=1e-5, help="smallest tip amplitude, m")
    ap.add_argument("--amax", type=float, default=3e-2, help="largest tip amplitude, m")
    args = ap.parse_args(argv)
    try:
        n0s = floats(args.n0) if args.n0 is not None else (
            [600.0, 3000.0] if args.quick else [300.0, 600.0, 1100.0, 3000.0])
        if not n0s:
            raise ValueError(f"--n0 = {args.n0!r}: allowed one or more loads, e.g. 600,3000")
        if args.nh is not None and args.nh < 1:
            raise ValueError(f"--nh = {args.nh} is out of range; allowed [1, inf)")
    except ValueError as e:
        print(f"nonlinear_modes: {e}", file=sys.stderr)
        return 2
    nh = (3 if args.quick else 7) if args.nh is None else args.nh
    try:
        s = run(args.out, n0s, args.nd, nh, args.amin, args.amax, args.quick)
    except ValueError as e:          # the library's checks of --nd, --amin, --amax, ...
        print(f"nonlinear_modes: {e}", file=sys.stderr)
        return 2
    except RuntimeError as e:
        print(f"nonlinear_modes: {e}", file=sys.stderr)
        return 1
    print(report(s))
    print(f"time: wrote {args.out} in {s['wall_s']:.1f} s")
    return 0 if all(r["status"] == "complete" for r in s["loads"]) else 1


if __name__ == "__main__":
    raise SystemExit(main())
