"""Fig. 3 of the paper: influence of the static normal load N0 and its optimum.

Cyclic bladed disk, Nh = 7, Nt = 256, E0 = 5 N: responses for N0 = 600 ... 3000 N, the
compliance at the peak on a grid of N0 with the optimum refined by a bounded Brent search, and
the resonance frequency against the linear ND1 frequencies (frictionless, bonded).
Thin wrapper over ``casadi_hbm.paper.fig3_normal_load``.

    python studies/fig3_normal_load.py --out out/fig3 [--quick]
"""
import argparse

from casadi_hbm.paper import fig3_normal_load


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description="Fig. 3: normal load (casadi_hbm)")
    ap.add_argument("--out", default="out/fig3", help="output directory (default out/fig3)")
    ap.add_argument("--quick", action="store_true", help="reduced settings (smoke test)")
    args = ap.parse_args(argv)

    r = fig3_normal_load(args.out, quick=args.quick)

    print(f"{'N0 (N)':>9} {'peak (mm)':>11} {'f (Hz)':>10} {'source':>11}  status")
    for row in r["rows"]:
        print(f"{row['n0']:>9.1f} {1e3 * row['peak_amp_m']:>11.6f} {row['peak_freq_hz']:>10.4f} "
              f"{row['source']:>11}  {row['status']}")
    print(f"optimal N0 = {r['n0_opt']:.1f} N: peak {1e3 * r['peak_amp_opt_m']:.6f} mm at "
          f"{r['peak_freq_opt_hz']:.4f} Hz, {r['reduction_vs_low_pct']:.2f} % below "
          f"N0 = {r['n0_low']:g} N")
    print(f"ND1 linear frequencies: frictionless {r['nd1_frictionless_hz']:.2f} Hz, "
          f"bonded {r['nd1_bonded_hz']:.2f} Hz")
    for a in r["anomalies"]:
        print(f"anomaly: {a}")
    print(f"wrote {args.out} in {r['wall_s']:.1f} s")
    return 0 if all(row["converged"] for row in r["rows"]) else 1


if __name__ == "__main__":
    raise SystemExit(main())
