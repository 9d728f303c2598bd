"""The Table 1 disk with its root-joint contact as a 2D contact (issue 15, item 7): how the
resonance peak and the optimal static normal load change from kn = 0 (the paper's prescribed
normal load) to a stiff normal contact, with separation marked.

    python studies/contact_2d.py --out out/contact_2d [--quick] [--angle-deg 20]
        [--kn 0,1e7,1e8,1e9] [--n0 300,600,1100,2000,3500,6000] [--nh 7]

The model (``BladedDisk(contact="friction2d", kn=..., contact_angle=...)``): the contact plane
of the root joint is inclined by ``angle`` to its relative motion r = x_root - x_disk, so r
has a tangential part u = r cos(angle) (Jenkins, stick stiffness kx, slip limit mu N) and a
normal approach v = r sin(angle) that loads the normal force N = max(N0 + kn v, 0); the preload
N0 is in equilibrium with the static load that creates it.  At kn = 0 the normal load is the
prescribed N0 alone: the paper's model (with the tangential stiffness seen along r scaled by
cos^2 of the angle).  With kn > 0 the normal force follows the vibration and the contact opens
(N = 0: separation, zero forces) for part of the period when the amplitude is large enough.

For every kn: the cyclic model's response (545-556 Hz widened to the linear ND1 band of that
kn) at each N0 of the grid, its peak (``Branch.peak``), the fraction of the period the contact
is open, slipping and stuck at the peak (the ``contact_status`` record), the smallest normal
force over the period; then the optimal N0 (the smallest peak) by a bounded Brent search on
log N0 around the grid's best, and at that optimum the truncation estimate of Nh
(``casadi_hbm.truncation.estimate_truncation``).  Writes ``contact_2d.csv`` (one row per kn and
N0), ``contact_2d.json`` (the optima and settings) and ``contact_2d.png``.
"""
from __future__ import annotations

import argparse
import csv
import json
import math
import time
from pathlib import Path

import numpy as np

import casadi_hbm as ch
from casadi_hbm.bladed_disk import BladedDisk
from casadi_hbm.harmonics import auto_nt
from casadi_hbm.truncation import estimate_truncation

QUIET = ch.ContinuationOptions(progress=False)


def nd1_band(disk: BladedDisk) -> tuple[float, float]:
    """The linear ND1 frequencies (Hz) of the disk with the joint free and with the 2D contact
    stuck (its stick stiffness along r: kx cos^2 + kn sin^2)."""
    import scipy.linalg as sla
    out = []
    for bonded in (False, True):               # bonded: BladedDisk.joint_stiffness
        K, _, M = disk.sector_matrices(1, bonded=bonded)
        lam = sla.eigh(K, M, eigvals_only=True)
        out.append(float(np.sqrt(lam[0]) / (2 * np.pi)))
    return out[0], out[1]


class Case:
    """One kn: its residual (built once, N0 and kn are parameters p) and its responses."""

    def __init__(self, kn, angle, nh):
        self.disk = BladedDisk(contact="friction2d", kn=kn, contact_angle=angle)
        self.nt = auto_nt(nh, self.disk.nt_multiple())
        self.res = ch.HBMResidual(self.disk.system("cyclic"), nh=nh, nt=self.nt)
        lo, hi = nd1_band(self.disk)
        self.f_range = (min(545.0, lo - 2.0), max(556.0, hi + 2.0))
        self.recs = None
        self.cache = {}

    def response(self, n0):
        if n0 in self.cache:
            return self.cache[n0]
        res = self.res
        p = res.system.p(N0=n0)
        if self.recs is None:
            self.recs = [ch.max_amplitude(res), ch.contact_status(res, 0)]
        br = ch.trace_frf(res, p, *self.f_range, records=self.recs, options=QUIET)
        pk = br.peak()
        frac = ch.contact_status(res, 0)(pk.X, pk.omega, p)
        _, f_t = res.contact_time_series(pk.X, p, 0)
        row = {"kn_n_per_m": self.disk.kn, "n0_n": n0, "status": br.status,
               "complete": br.status == "completed", "message": br.message,
               "points": len(br.omega), "f_reached_hz": [float(br.freq_hz.min()),
                                                         float(br.freq_hz.max())],
               "peak_amp_m": pk.value, "peak_freq_hz": pk.f_hz,
               "stick_frac": float(frac[0]), "slip_frac": float(frac[1]),
               "open_frac": float(frac[2]), "min_normal_force_n": float(f_t[:, 1].min()),
               "max_normal_force_n": float(f_t[:, 1].max()), "peak": pk, "p": p}
        self.cache[n0] = row
        return row


def optimum(case: Case, grid):
    """The N0 of the smallest peak over the responses traced over the whole range (a trace
    that stopped early has no peak to compare: its largest point is a lower bound only):
    bounded Brent on log N0 between the grid's neighbours of its best point (the grid's best
    at an end of the grid, or next to an incomplete trace, is reported as it is).  None if no
    trace of the grid completed."""
    from scipy.optimize import minimize_scalar
    rows = [case.response(n) for n in grid]
    ok = [i for i, r in enumerate(rows) if r["complete"]]
    if not ok:
        return None, "no complete trace"
    k = min(ok, key=lambda i: rows[i]["peak_amp_m"])
    if k in (0, len(grid) - 1) or not (rows[k - 1]["complete"] and rows[k + 1]["complete"]):
        return grid[k], "grid"
    worst = max(rows[i]["peak_amp_m"] for i in ok)

    def objective(t):
        r = case.response(float(math.exp(t)))
        return r["peak_amp_m"] if r["complete"] else 10.0 * worst     # never chosen
    lo, hi = math.log(grid[k - 1]), math.log(grid[k + 1])
    r = minimize_scalar(objective, bounds=(lo, hi), method="bounded", options={"xatol": 2e-3})
    n = float(math.exp(r.x))
    return (n, "brent") if case.response(n)["complete"] else (grid[k], "grid")


def run(out_dir, kns, n0s, angle, nh, quick=False):
    t0 = time.perf_counter()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    rows, optima, cases = [], [], {}
    for kn in kns:
        case = Case(kn, angle, nh)
        cases[kn] = case
        for n0 in n0s:
            rows.append(case.response(n0))
        n_opt, how = optimum(case, n0s)
        incomplete = [r["n0_n"] for r in case.cache.values() if not r["complete"]]
        if n_opt is None:
            optima.append({"kn_n_per_m": kn, "n0_opt_n": None, "how": how,
                           "incomplete_n0_n": sorted(incomplete)})
            continue
        best = case.response(n_opt)
        est = estimate_truncation(case.res, best["p"], best["peak"],
                                  nt_multiple=case.disk.nt_multiple()) if not quick else None
        optima.append({"kn_n_per_m": kn, "n0_opt_n": n_opt, "how": how,
                       "incomplete_n0_n": sorted(incomplete),
                       "peak_amp_m": best["peak_amp_m"], "peak_freq_hz": best["peak_freq_hz"],
                       "open_frac": best["open_frac"], "slip_frac": best["slip_frac"],
                       "f_range_hz": list(case.f_range),
                       "truncation_error_est": None if est is None else est.rel_err,
                       "truncation_harmonic": None if est is None else est.harmonic,
                       "reference_nh": None if est is None else max(est.reference)})
    keys = [k for k in rows[0] if k not in ("peak", "p", "f_reached_hz")]
    with open(out / "contact_2d.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=keys)
        w.writeheader()
        for r in rows:
            w.writerow({k: r[k] for k in keys})
    summary = {"angle_rad": angle, "nh": nh, "nt": {str(k): c.nt for k, c in cases.items()},
               "kn": list(kns), "n0": list(n0s), "optima": optima,
               "wall_s": time.perf_counter() - t0}
    (out / "contact_2d.json").write_text(json.dumps(summary, indent=2))
    plot(out / "contact_2d.png", cases, n0s, optima, angle)
    summary["rows"] = rows
    return summary


def plot(path, cases, n0s, optima, angle):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, (a, b) = plt.subplots(1, 2, figsize=(11, 4.2))
    for (kn, case), opt in zip(cases.items(), optima):
        pts = sorted((r for r in case.cache.values() if r["complete"]),
                     key=lambda r: r["n0_n"])
        n0 = np.array([r["n0_n"] for r in pts])
        amp = np.array([1e3 * r["peak_amp_m"] for r in pts])
        sep = np.array([r["open_frac"] > 0 for r in pts], dtype=bool)
        (line,) = a.plot(n0, amp, "-", label=f"kn = {kn:.0e} N/m" if kn else "kn = 0 (paper)")
        if sep.any():
            a.plot(n0[sep], amp[sep], "x", color=line.get_color(), ms=9)
        bad = [r for r in case.cache.values() if not r["complete"]]
        for r in bad:              # an incomplete trace: its largest point is a lower bound
            a.plot(r["n0_n"], 1e3 * r["peak_amp_m"], "^", color=line.get_color(), ms=7)
        if opt["n0_opt_n"] is None:
            continue
        a.plot(opt["n0_opt_n"], 1e3 * opt["peak_amp_m"], "o", mfc="none", ms=9,
               color=line.get_color())
        r = case.response(opt["n0_opt_n"])
        res, p, pk = case.res, r["p"], r["peak"]
        _, f_t = res.contact_time_series(pk.X, p, 0)
        th = res.layout.theta
        b.plot(th / (2 * np.pi), f_t[:, 1], color=line.get_color())
    a.set_xscale("log")
    a.set_xlabel("static normal load N0 (N)")
    a.set_ylabel("resonance peak, tip (mm)")
    a.set_title("peak vs N0 (x: opens at the peak; o: optimum; ^: trace incomplete)",
                fontsize=10)
    a.legend(fontsize=8)
    b.set_xlabel("t / T at the optimal N0's peak")
    b.set_ylabel("normal force N(t) (N)")
    b.set_title(f"normal force over a period (contact angle {math.degrees(angle):.0f} deg)")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def floats(text):
    return [float(v) for v in text.split(",") if v.strip()]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description="Table 1 disk with a 2D root-joint contact")
    ap.add_argument("--out", default="out/contact_2d")
    ap.add_argument("--quick", action="store_true", help="two kn, four N0, no truncation estimate")
    ap.add_argument("--angle-deg", type=float, default=20.0)
    ap.add_argument("--kn", default=None, help="normal stiffnesses, N/m (comma separated)")
    ap.add_argument("--n0", default=None, help="static normal loads, N (comma separated)")
    ap.add_argument("--nh", type=int, default=7)
    args = ap.parse_args(argv)
    kns = floats(args.kn) if args.kn else ([0.0, 1e9] if args.quick else [0.0, 1e7, 1e8, 1e9])
    n0s = floats(args.n0) if args.n0 else ([300.0, 1100.0, 3500.0, 10000.0] if args.quick
                                           else [300.0, 600.0, 1100.0, 2000.0, 3500.0, 6000.0,
                                                 10000.0])
    try:
        s = run(args.out, kns, n0s, math.radians(args.angle_deg), args.nh, args.quick)
    except ValueError as e:
        print(f"contact_2d: {e}")
        return 2
    print(f"contact angle {args.angle_deg:g} deg, Nh = {args.nh}")
    print(f"{'kn (N/m)':>10} {'N0 (N)':>8} {'peak (mm)':>10} {'f (Hz)':>9} {'open':>6} "
          f"{'slip':>6} {'min N (N)':>10}  status")
    for r in sorted(s["rows"], key=lambda r: (r["kn_n_per_m"], r["n0_n"])):
        print(f"{r['kn_n_per_m']:>10.3g} {r['n0_n']:>8.1f} {1e3 * r['peak_amp_m']:>10.5f} "
              f"{r['peak_freq_hz']:>9.3f} {r['open_frac']:>6.3f} {r['slip_frac']:>6.3f} "
              f"{r['min_normal_force_n']:>10.2f}  {r['status']}"
              + ("" if r["complete"] else f" (reached {r['f_reached_hz'][0]:.2f}-"
                 f"{r['f_reached_hz'][1]:.2f} Hz: the peak is a lower bound)"))
    for o in s["optima"]:
        bad = (f"; incomplete traces (no peak) at N0 = {o['incomplete_n0_n']}"
               if o["incomplete_n0_n"] else "")
        if o["n0_opt_n"] is None:
            print(f"kn = {o['kn_n_per_m']:.3g} N/m: no trace completed{bad}")
            continue
        est = o["truncation_error_est"]
        est = "" if est is None else f", Nh truncation est. {100 * est:+.2f} % (h {o['truncation_harmonic']})"
        print(f"kn = {o['kn_n_per_m']:.3g} N/m: optimal N0 = {o['n0_opt_n']:.1f} N ({o['how']}), "
              f"peak {1e3 * o['peak_amp_m']:.5f} mm at {o['peak_freq_hz']:.3f} Hz, open "
              f"{o['open_frac']:.3f} of the period{est}{bad}")
    print(f"wrote {args.out} in {s['wall_s']:.1f} s")
    return 0 if all(r["status"] == "completed" for r in s["rows"]) else 1


if __name__ == "__main__":
    raise SystemExit(main())
