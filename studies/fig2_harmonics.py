"""Fig. 2 of the paper: influence of the number of retained harmonics Nh.

Cyclic bladed disk, N0 = 1100 N (the paper does not state the N0 of its Fig. 2), E0 = 5 N,
545-556 Hz, Nh = 1, 3, 5, 7, 9: responses, harmonic spectrum of the tip at each peak and
hysteresis loops at each peak.  Thin wrapper over ``casadi_hbm.paper.fig2_harmonics``.

    python studies/fig2_harmonics.py --out out/fig2 [--quick]
"""
import argparse

from casadi_hbm.paper import fig2_harmonics


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description="Fig. 2: retained harmonics (casadi_hbm)")
    ap.add_argument("--out", default="out/fig2", help="output directory (default out/fig2)")
    ap.add_argument("--quick", action="store_true", help="reduced settings (smoke test)")
    args = ap.parse_args(argv)

    r = fig2_harmonics(args.out, quick=args.quick)

    print(f"Fig. 2 at N0 = {r['settings']['n0']:g} N, E0 = {r['settings']['e0']:g} N "
          f"(reference Nh = {r['ref_nh']})")
    print(f"{'Nh':>3} {'Nt':>4} {'peak (mm)':>11} {'f (Hz)':>10} {'d amp':>9} "
          f"{'d f (Hz)':>9}  status")
    for row in r["table"]:
        print(f"{row['nh']:>3} {row['nt']:>4} {1e3 * row['peak_amp_m']:>11.6f} "
              f"{row['peak_freq_hz']:>10.4f} {100 * row['rel_amp_change_vs_ref']:>8.3f}% "
              f"{row['freq_change_vs_ref_hz']:>9.4f}  {row['status']}")
    for a in r["anomalies"]:
        print(f"anomaly: {a}")
    print(f"wrote {args.out} in {r['wall_s']:.1f} s")
    return 0 if all(row["converged"] for row in r["table"]) else 1


if __name__ == "__main__":
    raise SystemExit(main())
