"""The Table 1 disk's ND1 nonlinear mode (issue 16, items 3 and 4): the forced response
synthesised from the backbone against the HBM forced response, and damper design on modal
properties against the forced-response optimum.

    python studies/nma_synthesis.py --out out/nma_synthesis [--quick] [--nh 7] [--nt 240]
        [--n0 600,1100,3000] [--e0 5] [--repeats 2]

1. At each N0: the backbone of the cyclic model (``BladedDisk().system("cyclic")``: the ND1
   travelling-wave mode, from the stuck linear mode near 550 Hz; ``norm="tip"``, so the
   amplitude a is the tip's harmonic-1 amplitude in m, from 1e-7 to 1e-2 m) with the exact
   Jenkins law, the single-mode synthesis for E0 (:func:`casadi_hbm.modal.synthesize`; its
   peak refined on the EPMC equations), and the HBM forced response ``trace_frf`` 545-556 Hz
   + ``Branch.peak`` at the same N0 and E0.  The measure is ``tip_amp_m``, the largest tip
   displacement over a period, for both.
2. The modal damper design (:func:`casadi_hbm.modal.modal_optimal_load`, smoothed law eps =
   1e-3): the N0 in [600, 3000] N minimising the synthesised peak (the tip's harmonic-1
   amplitude at the peak), and the N0 maximising the modal damping ratio at the amplitude of
   that peak; against ``casadi_hbm.optimal_load`` (the forced-response optimum of the tip's
   peak, its start traces, Ipopt and its exact-law check); both verified by the exact-law
   forced response at their N0 (trace + peak).  Timings: each design run ``--repeats`` times,
   interleaved, the minimum reported (the machine is shared).

Nt: 240 (a multiple of the 30 sectors) for part 1 (``--nt``; written when ``optimal_load``
at Nt = 256 still ended Infeasible_Problem_Detected, since fixed by starting its NLP from the
refined peak; 240 kept so the study's numbers stay comparable).  The designs run at
``--design-nt`` = 960 by default: at Nt = 240 the modal damping ratio at a fixed amplitude,
flat at its top (0.1 % over 80 N), carries ripples of ~1e-4 from the AFT's time sampling
with two local maxima ~30 N apart (1105 and 1134 N at Nh = 7); at Nt = 960 it is unimodal
(1120 N), and the optimal loads of the three designs agree to a few N.

Writes ``nma_synthesis.csv`` (one row per N0), ``nma_synthesis.json`` (the rows, the designs,
the settings) and prints the tables.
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
from casadi_hbm.modal import modal_optimal_load, synthesize
from casadi_hbm.residual_cache import cached_residual

QUIET = ch.ContinuationOptions(progress=False)
F_RANGE = (545.0, 556.0)
AMIN, AMAX = 1e-7, 1e-2
NEAR_HZ = 550.0
BOUNDS = (600.0, 3000.0)
EPS = 1e-3


def forced_peak(res, p):
    """(peak value, peak Hz, trace + peak wall s, branch status) of the HBM forced response."""
    t0 = time.perf_counter()
    br = ch.trace_frf(res, p, *F_RANGE, options=QUIET)
    pk = br.peak()
    return float(pk.value), float(pk.f_hz), time.perf_counter() - t0, br.status


def compare(res, n0s, e0):
    """Part 1: per N0 the backbone, the synthesis and the HBM forced peak."""
    sysm = res.system
    rows = []
    for n0 in n0s:
        t0 = time.perf_counter()
        bb = ch.backbone(res, sysm.p(N0=n0, E0=0.0), AMIN, AMAX, norm="tip", near_hz=NEAR_HZ)
        t_bb = time.perf_counter() - t0
        t0 = time.perf_counter()
        syn = synthesize(bb, res, sysm.p(N0=n0, E0=e0))
        t_syn = time.perf_counter() - t0
        pk = syn.peak
        amp, f, t_frf, status = forced_peak(res, sysm.p(N0=n0, E0=e0))
        rows.append({
            "n0_n": n0, "e0_n": e0, "backbone_status": bb.status, "backbone_points": len(bb),
            "f_bonded_hz": bb.f_bonded_hz, "f_free_hz": bb.f_free_hz,
            "syn_found": pk.found, "syn_peak_amp_m": pk.value, "syn_peak_freq_hz": pk.freq_hz,
            "syn_peak_a_m": pk.a, "syn_zeta": pk.zeta, "syn_mode_freq_hz": pk.mode_freq_hz,
            "syn_message": pk.message, "hbm_status": status, "hbm_peak_amp_m": amp,
            "hbm_peak_freq_hz": f, "d_amp_rel": pk.value / amp - 1,
            "d_freq_hz": pk.freq_hz - f, "backbone_s": t_bb, "synthesis_s": t_syn,
            "hbm_s": t_frf})
    return rows


def designs(disk, nh, nt, e0, repeats):
    """Part 2: the modal designs and optimal_load, interleaved ``repeats`` times (minimum
    wall times), each verified by the exact-law forced peak at its N0."""
    smooth = cached_residual(disk, "cyclic", nh, nt, eps=EPS)[0]
    exact = cached_residual(disk, "cyclic", nh, nt, eps=None)[0]
    sysm = smooth.system
    walls = {"modal_peak": [], "modal_damping": [], "optimal_load": []}
    for _ in range(repeats):
        t0 = time.perf_counter()
        mp = modal_optimal_load(smooth, sysm.p(E0=0.0), "N0", BOUNDS, objective="peak",
                                p_forced=sysm.p(E0=e0), amin=AMIN, amax=AMAX, norm="tip",
                                near_hz=NEAR_HZ, verify_residual=exact)
        walls["modal_peak"].append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        # the damping design at the peak design's amplitude (its own start at AMAX / 10 if
        # the peak design found none)
        md = modal_optimal_load(smooth, sysm.p(E0=0.0), "N0", BOUNDS, objective="damping",
                                amplitude=mp.a if np.isfinite(mp.a) else AMAX / 10,
                                amin=AMIN, norm="tip", near_hz=NEAR_HZ, verify_residual=exact)
        walls["modal_damping"].append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        ol = ch.optimal_load(BOUNDS[0], BOUNDS[1], nh=nh, nt=nt, eps=EPS, e0=e0, disk=disk)
        walls["optimal_load"].append(time.perf_counter() - t0)
    out = {}
    for name, r in (("modal_peak", mp), ("modal_damping", md)):
        amp, f, _, status = (forced_peak(exact, sysm.p(N0=r.value, E0=e0)) if r.success
                             else (np.nan, np.nan, np.nan, "not run"))
        out[name] = {"n0_opt_n": r.value, "success": r.success, "message": r.message,
                     "zeta": r.zeta, "a_m": r.a, "freq_hz": r.freq_hz,
                     "syn_peak_freq_hz": r.peak_freq_hz, "syn_peak_amp_m": r.peak_value,
                     "verified": r.verified, "ipopt_iterations": r.ipopt_iterations,
                     "timings": r.timings, "wall_s": min(walls[name]),
                     "walls_s": walls[name], "exact_forced_peak_amp_m": amp,
                     "exact_forced_peak_freq_hz": f, "exact_forced_status": status}
    out["optimal_load"] = {"n0_opt_n": ol.n0_opt, "success": ol.success, "message": ol.message,
                           "peak_amp_m": ol.peak_amp_m, "peak_freq_hz": ol.peak_freq_hz,
                           "exact_forced_peak_amp_m": ol.verified_peak_amp_m,
                           "exact_forced_peak_freq_hz": ol.verified_peak_freq_hz,
                           "ipopt_iterations": ol.ipopt_iterations, "timings": ol.timings,
                           "wall_s": min(walls["optimal_load"]),
                           "walls_s": walls["optimal_load"]}
    return out


def run(out_dir, n0s, nh, nt, e0, repeats=2, design=True, design_nt=None):
    t_all = time.perf_counter()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    disk = ch.BladedDisk()
    res = cached_residual(disk, "cyclic", nh, nt, eps=None)[0]
    rows = compare(res, n0s, e0)
    with open(out / "nma_synthesis.csv", "w", newline="") as fh:
        keys = [k for k in rows[0] if k != "syn_message"]
        w = csv.DictWriter(fh, fieldnames=keys, extrasaction="ignore")
        w.writeheader()
        w.writerows(rows)
    design_nt = design_nt or nt
    des = designs(disk, nh, design_nt, e0, repeats) if design else {}
    summary = {"settings": {"nh": nh, "nt": nt, "design_nt": design_nt, "e0_n": e0,
                            "n0s_n": n0s, "norm": "tip",
                            "amin_m": AMIN, "amax_m": AMAX, "f_range_hz": list(F_RANGE),
                            "bounds_n": list(BOUNDS), "eps": EPS, "repeats": repeats,
                            "measure": "tip_amp_m"},
               "rows": rows, "designs": des, "wall_s": time.perf_counter() - t_all}
    (out / "nma_synthesis.json").write_text(json.dumps(ch.design.plain(summary), indent=2,
                                                       default=float))
    return summary


def floats(text):
    vals = [float(v) for v in text.split(",") if v.strip()]
    if not vals:
        raise ValueError(f"--n0 = {text!r}: allowed one or more loads, e.g. 600,1100,3000")
    return vals


def positive(name, v):
    if v is not None and v < 1:
        raise ValueError(f"{name} = {v} is out of range; allowed [1, inf)")
    return v


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description="ND1 nonlinear mode of the Table 1 disk: "
                                             "synthesis vs HBM, modal vs forced design")
    ap.add_argument("--out", default="out/nma_synthesis")
    ap.add_argument("--quick", action="store_true", help="Nh = 3, one repeat")
    ap.add_argument("--nh", type=int, default=None, help="harmonics (default 7; 3 with --quick)")
    ap.add_argument("--nt", type=int, default=240, help="time samples (a multiple of 30)")
    ap.add_argument("--n0", default="600,1100,3000", help="static normal loads, N")
    ap.add_argument("--e0", type=float, default=5.0, help="excitation amplitude, N")
    ap.add_argument("--repeats", type=int, default=None, help="timing repeats (default 2)")
    ap.add_argument("--design-nt", type=int, default=None,
                    help="time samples of the designs (default 960; --nt with --quick)")
    ap.add_argument("--no-design", action="store_true", help="part 1 only")
    args = ap.parse_args(argv)
    try:
        n0s = floats(args.n0)
        for name in ("nh", "repeats", "design_nt"):
            positive("--" + name.replace("_", "-"), getattr(args, name))
    except ValueError as e:
        print(f"nma_synthesis: {e}", file=sys.stderr)
        return 2
    nh = (3 if args.quick else 7) if args.nh is None else args.nh
    repeats = (1 if args.quick else 2) if args.repeats is None else args.repeats
    design_nt = (args.nt if args.quick else 960) if args.design_nt is None else args.design_nt
    try:
        s = run(args.out, n0s, nh, args.nt, args.e0, repeats, design=not args.no_design,
                design_nt=design_nt)
    except ValueError as e:          # the library's checks of --nh, --nt, --e0, ...
        print(f"nma_synthesis: {e}", file=sys.stderr)
        return 2
    print(f"Table 1 disk, cyclic ND1, Nh = {nh}, Nt = {args.nt}, E0 = {args.e0:g} N, norm tip; "
          "measure tip_amp_m (max over the period)")
    print(f"{'N0 (N)':>7} {'syn (mm)':>10} {'syn f (Hz)':>11} {'HBM (mm)':>10} "
          f"{'HBM f (Hz)':>11} {'d amp':>9} {'d f (Hz)':>9} {'zeta':>8} "
          f"{'bb s':>5} {'HBM s':>5}")
    ok = True
    for r in s["rows"]:
        print(f"{r['n0_n']:>7.0f} {1e3 * r['syn_peak_amp_m']:>10.6f} "
              f"{r['syn_peak_freq_hz']:>11.4f} {1e3 * r['hbm_peak_amp_m']:>10.6f} "
              f"{r['hbm_peak_freq_hz']:>11.4f} {100 * r['d_amp_rel']:>8.4f}% "
              f"{r['d_freq_hz']:>9.4f} {r['syn_zeta']:>8.5f} {r['backbone_s']:>5.2f} "
              f"{r['hbm_s']:>5.2f}")
        if not r.get("syn_found", True) or r.get("hbm_status") != "completed":
            ok = False
            print(f"  N0 = {r['n0_n']:g} N incomplete: synthesis "
                  f"{r.get('syn_message', '')!s}; HBM {r.get('hbm_status')}")
    d = s["designs"]
    if d:
        print(f"designs at Nt = {s['settings']['design_nt']}")
        print(f"{'design':>14} {'N0* (N)':>9} {'exact forced peak (mm)':>23} {'at (Hz)':>9} "
              f"{'wall s':>7} {'Ipopt it':>8}")
        for name in ("optimal_load", "modal_peak", "modal_damping"):
            r = d[name]
            print(f"{name:>14} {r['n0_opt_n']:>9.2f} {1e3 * r['exact_forced_peak_amp_m']:>23.6f} "
                  f"{r['exact_forced_peak_freq_hz']:>9.4f} {r['wall_s']:>7.2f} "
                  f"{r['ipopt_iterations']:>8d}" + ("" if r["success"] else "  FAILED: "
                                                     + r["message"]))
            ok = ok and bool(r["success"])
        mp, md = d["modal_peak"], d["modal_damping"]
        exact_syn = 1e3 * mp["verified"].get("exact_peak_value", np.nan)
        print(f"modal peak design: synthesised peak {exact_syn:.6f} mm "
              f"(exact law; smoothed {1e3 * mp['syn_peak_amp_m']:.6f} mm) at "
              f"{mp['syn_peak_freq_hz']:.4f} Hz, zeta {mp['zeta']:.5f}; max damping at a = "
              f"{1e3 * md['a_m']:.4f} mm: zeta {md['zeta']:.5f}")
    print(f"wrote {args.out} in {s['wall_s']:.1f} s")
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
