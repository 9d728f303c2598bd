"""Fig. 4 of the paper: influence of the normal-load fluctuation A0 at the optimal N0.

Cyclic bladed disk, Nh = 7, Nt = 256, E0 = 5 N, N(t) = N0 + A0 cos(wt + 2 pi j/Nb) (Eq. 19)
with A0 = 0 ... 1000 N: responses, hysteresis loops at the peaks, peak amplitude against A0
and a separation check.  N0 is ``--n0``, or the optimum of a Fig. 3 run in the same ``--out``
directory, or else computed here.  Thin wrapper over ``casadi_hbm.paper.fig4_fluctuation``.

    python studies/fig4_fluctuation.py --out out/fig4 [--n0 N0] [--quick]
"""
import argparse

from casadi_hbm.paper import fig4_fluctuation


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description="Fig. 4: normal-load fluctuation (casadi_hbm)")
    ap.add_argument("--out", default="out/fig4", help="output directory (default out/fig4)")
    ap.add_argument("--n0", type=float, default=None,
                    help="static normal load N0, N (default: the optimum of Fig. 3)")
    ap.add_argument("--quick", action="store_true", help="reduced settings (smoke test)")
    args = ap.parse_args(argv)

    r = fig4_fluctuation(args.out, quick=args.quick, n0_opt=args.n0)

    print(f"N0 = {r['n0_opt']:.1f} N ({r['n0_source']})")
    print(f"{'A0 (N)':>7} {'peak (mm)':>11} {'converged':>10} {'f (Hz)':>10} {'change':>8} "
          f"{'min N (N)':>10}  status")
    for row in r["rows"]:
        conv = row.get("converged_peak_amp_m")      # the converged harmonic set (full settings)
        conv = f"{1e3 * conv:>10.6f}" if conv is not None else f"{'-':>10}"
        print(f"{row['a0']:>7.0f} {1e3 * row['peak_amp_m']:>11.6f} {conv} "
              f"{row['peak_freq_hz']:>10.4f} {100 * row['rel_amp_change_vs_a0_0']:>7.2f}% "
              f"{row['min_normal_load_n']:>10.2f}  {row['status']}")
    print(f"separation: {'yes' if r['separation_any'] else 'no'} "
          f"(min N = {r['min_normal_load_n']:.2f} N)")
    for a in r["anomalies"]:
        print(f"anomaly: {a}")
    print(f"wrote {args.out} in {r['wall_s']:.1f} s")
    return 0 if all(row["converged"] for row in r["rows"]) else 1


if __name__ == "__main__":
    raise SystemExit(main())
