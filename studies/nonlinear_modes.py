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
traced again with the reference set of ``casadi_hbm.truncation.reference_harmonics``, the
harmonics that reach past the highest stuck natural frequency: the damping peak, both ends and
the largest frequency change compared; ``casadi_hbm.truncation`` estimates a forced
response's peak only);
and the cost of one backbone against one forced response (E0 = 5 N, 545-556 Hz) on the same
residual.  Writes ``nonlinear_modes.csv`` (one row per backbone point and N0),
``nonlinear_modes.json`` (the summary) and ``nonlinear_modes.png`` (the figure).
"""
from __future__ import annotations

import argparse
import csv
import json
import time
from pathlib import Path

import numpy as np

import casadi_hbm as ch
from casadi_hbm import plot
from casadi_hbm.bladed_disk import F_RANGE_HZ
from casadi_hbm.harmonics import auto_nt
from casadi_hbm.truncation import reference_harmonics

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


def truncation(bb, ref):
    """The backbone against the same backbone with the reference set: the largest damping
    ratio (value and amplitude, on each one's points), the frequency and damping ratio at
    amax (a point of both), and the largest frequency change along the curve (the backbone
    interpolated linearly in ln a at the reference's points: no spline, whose ringing at the
    slip-onset kink would be taken for a truncation error)."""
    i, j = int(np.argmax(bb.zeta)), int(np.argmax(ref.zeta))
    s, sr = np.log(bb.a), np.log(ref.a)
    inside = (sr >= s[0]) & (sr <= s[-1])
    df = np.interp(sr[inside], s, bb.freq_hz) / ref.freq_hz[inside] - 1.0
    k = int(np.argmax(np.abs(df)))
    return {"zeta_max_rel": float(bb.zeta[i] / ref.zeta[j] - 1.0),
            "zeta_max_ref": float(ref.zeta[j]), "zeta_max_a_ref_m": float(ref.a[j]),
            "zeta_max_a_rel": float(bb.a[i] / ref.a[j] - 1.0),
            "freq_end_rel": float(bb.freq_hz[-1] / ref.freq_hz[-1] - 1.0),
            "zeta_end_rel": float(bb.zeta[-1] / ref.zeta[-1] - 1.0),
            "freq_rel_max": float(df[k]), "freq_rel_max_at_m": float(ref.a[inside][k])}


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
    lin = disk.modes()
    summary = {"nd": nd, "nh": nh, "nt": res.layout.nt, "amin_m": amin, "amax_m": amax,
               "build_s": build, "linear_stuck_hz": lin["bonded_hz"][nd],
               "linear_free_hz": lin["frictionless_hz"][nd], "loads": []}
    for n0, bb in bbs.items():
        k = int(np.argmax(bb.zeta))
        summary["loads"].append({
            "n0_n": n0, "status": bb.status, "message": bb.message, "points": len(bb.a),
            "a_reached_m": [float(bb.a[0]), float(bb.a[-1])],
            "zeta_max": float(bb.zeta[k]), "zeta_max_a_m": float(bb.a[k]),
            "zeta_max_freq_hz": float(bb.freq_hz[k]),
            "freq_first_hz": float(bb.freq_hz[0]), "freq_last_hz": float(bb.freq_hz[-1]),
            "zeta_first": float(bb.zeta[0]), "zeta_last": float(bb.zeta[-1]),
            "wall_s": float(bb.counters["wall_s"]),
            "newton_iterations": int(bb.counters["newton_iterations"])})
    if not quick:                 # the truncation: the same backbones with the reference set
        f_hz = summary["linear_stuck_hz"]
        ref_nh, capped, _ = reference_harmonics(res.system, res.system.p(), f_hz, nh)
        ref_bbs, ref_res, ref_build = backbones(disk, ref_nh, n0s, amin, amax)
        summary.update({"reference_nh": ref_nh, "reference_capped": capped,
                        "reference_nt": ref_res.layout.nt,
                        "reference_build_s": ref_build})
        for row, (n0, bb) in zip(summary["loads"], bbs.items()):
            ref = ref_bbs[n0]
            row["reference_status"] = ref.status
            row["reference_wall_s"] = float(ref.counters["wall_s"])
            if len(ref.a) > 1 and len(bb.a) > 1:
                row["truncation"] = truncation(bb, ref)
        summary["cost"] = cost(res, disk, min(n0s, key=lambda n: abs(n - 1100.0)), amin, amax)
    with open(out / "nonlinear_modes.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["n0_n", "a_tip_m", "freq_hz", "omega_rad_s", "xi_1_s", "zeta"])
        for n0, bb in bbs.items():
            for row in zip(bb.a, bb.freq_hz, bb.omega, bb.xi, bb.zeta):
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
             "damping ratio zeta in %; its largest value on the backbone's points",
             f"{'N0 (N)':>8} {'zeta max':>9} {'at a (m)':>11} {'a / N0 (m/N)':>13} "
             f"{'f there (Hz)':>13} "
             f"{'f(amin) Hz':>11} {'f(amax) Hz':>11} {'zeta(amin)':>11} {'points':>7}  status"]
    for r in s["loads"]:
        lines.append(f"{r['n0_n']:>8g} {100 * r['zeta_max']:>9.5f} {r['zeta_max_a_m']:>11.4e} "
                     f"{r['zeta_max_a_m'] / r['n0_n']:>13.4e} "
                     f"{r['zeta_max_freq_hz']:>13.4f} {r['freq_first_hz']:>11.4f} "
                     f"{r['freq_last_hz']:>11.4f} {100 * r['zeta_first']:>11.5f} "
                     f"{r['points']:>7d}  {r['status']}")
    if "reference_nh" in s:
        lines.append(f"truncation: each backbone against the same with Nh = {s['reference_nh']} "
                     f"(Nt = {s['reference_nt']}; casadi_hbm.truncation.reference_harmonics):")
        for r in s["loads"]:
            t = r.get("truncation")
            if t is None:
                lines.append(f"  N0 = {r['n0_n']:g} N: no comparison (reference "
                             f"{r['reference_status']})")
                continue
            lines.append(f"  N0 = {r['n0_n']:g} N: zeta max {100 * t['zeta_max_ref']:.5f} % at "
                         f"{t['zeta_max_a_ref_m']:.4e} m with Nh = {s['reference_nh']}, so Nh = "
                         f"{s['nh']} is {100 * t['zeta_max_rel']:+.2f} % (its amplitude "
                         f"{100 * t['zeta_max_a_rel']:+.2f} %); at amax frequency "
                         f"{100 * t['freq_end_rel']:+.5f} %, zeta {100 * t['zeta_end_rel']:+.2f} %; "
                         f"largest frequency change {100 * t['freq_rel_max']:+.4f} % (at "
                         f"{t['freq_rel_max_at_m']:.3e} m)")
    times = ", ".join(f"{r['wall_s']:.2f}" for r in s["loads"])
    lines.append(f"time: backbones {times} s (Nh = {s['nh']}; residual built in "
                 f"{s['build_s']:.2f} s)")
    if "reference_nh" in s:
        times = ", ".join(f"{r['reference_wall_s']:.2f}" for r in s["loads"])
        lines.append(f"time: reference backbones {times} s (Nh = {s['reference_nh']}; built in "
                     f"{s['reference_build_s']:.2f} s)")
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
    n0s = floats(args.n0) if args.n0 else ([600.0, 3000.0] if args.quick
                                           else [300.0, 600.0, 1100.0, 3000.0])
    nh = args.nh or (3 if args.quick else 7)
    try:
        s = run(args.out, n0s, args.nd, nh, args.amin, args.amax, args.quick)
    except ValueError as e:
        print(f"nonlinear_modes: {e}")
        return 2
    print(report(s))
    print(f"time: wrote {args.out} in {s['wall_s']:.1f} s")
    return 0 if all(r["status"] == "complete" for r in s["loads"]) else 1


if __name__ == "__main__":
    raise SystemExit(main())
