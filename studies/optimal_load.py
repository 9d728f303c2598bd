"""Optimal and robust normal load by Ipopt (casadi_hbm.optimize) against the brute-force sweep.

Left: compliance at the peak (peak / E0) against N0 from the refined exact-law sweep of Fig. 3
(``casadi_hbm.paper.optimal_normal_load``), with the NLP optimum (verified by the exact law) on
top.  Right: the A0 study, worst exact-law peaks against A0 for the clamp tolerance N0 - delta,
N0, N0 + delta at the nominal and at the robust N0.  Both computations are timed in one run.

    python studies/optimal_load.py --out out/optimal_load [--quick]
"""
import argparse
import json
import time
from pathlib import Path

import matplotlib.pyplot as plt

from casadi_hbm.optimize import optimal_load, robust_load
from casadi_hbm.paper import optimal_normal_load


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description="optimal and robust normal load (casadi_hbm)")
    ap.add_argument("--out", default="out/optimal_load", help="output directory")
    ap.add_argument("--quick", action="store_true", help="reduced settings (smoke test)")
    a = ap.parse_args(argv)
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    nh, nt, eps = (3, 64, 0.1) if a.quick else (7, 256, 1e-3)   # eps: smooth response at Nt = 64

    t0 = time.perf_counter()
    nlp = optimal_load(nh=nh, nt=nt, eps=eps)
    t_nlp = time.perf_counter() - t0
    cache = {}
    t0 = time.perf_counter()
    sweep = optimal_normal_load(quick=a.quick, cache=cache)     # same Nh, Nt (Fig. 3 settings)
    t_sweep = time.perf_counter() - t0
    rob = robust_load(nh=nh, nt=nt, eps=eps, nominal=nlp, n_a0=2 if a.quick else 3)

    cmp = {"nlp_wall_s": t_nlp, "sweep_wall_s": t_sweep, "speedup": t_sweep / t_nlp,
           "sweep_n0_opt": sweep["n0_opt"], "sweep_peak_amp_m": sweep["peak_amp_opt_m"],
           "n0_rel_diff": nlp.n0_opt / sweep["n0_opt"] - 1,
           "verified_peak_rel_diff": nlp.verified_peak_amp_m / sweep["peak_amp_opt_m"] - 1,
           "sweep_evaluations": len(cache)}
    e0 = nlp.settings["p"]["E0"]
    fig, ax = plt.subplots(1, 2, figsize=(12, 4.6), layout="constrained")
    n0s = sorted(cache)
    ax[0].plot(n0s, [cache[n].amp / e0 for n in n0s], "o-", ms=3, label="exact-law sweep")
    ax[0].plot([nlp.n0_opt], [nlp.verified_peak_amp_m / e0], "r*", ms=12,
               label=f"Ipopt N0* = {nlp.n0_opt:.1f} N (verified)")
    ax[0].axvline(rob.n0_robust, ls=":", color="C2", label=f"robust N0 = {rob.n0_robust:.1f} N")
    ax[0].set(xlabel="static normal load N0 (N)", ylabel="compliance at the peak (m/N)",
              title=f"NLP vs sweep, Nh = {nh}, Nt = {nt}")
    for n0, key, style in ((nlp.n0_opt, "verified_peak_at_nominal_m", "--"),
                           (rob.n0_robust, "verified_peak_amp_m", "-")):
        for i, d in enumerate(sorted({s["delta"] for s in rob.scenarios})):
            rows = [s for s in rob.scenarios if s["delta"] == d]
            ax[1].plot([s["a0"] for s in rows], [1e3 * s[key] for s in rows], style + "o", ms=3,
                       color=f"C{i}", label=f"N0 = {n0:.0f} {d:+.0f} N")
    ax[1].axhline(1e3 * rob.verified_worst_peak_amp_m, color="C2", lw=0.8, label="robust worst")
    ax[1].set(xlabel="normal-load fluctuation A0 (N)", ylabel="peak tip amplitude (mm)",
              title="A0 study: nominal (dashed) vs robust (solid) N0")
    for x in ax:
        x.legend(fontsize=7)
        x.grid(alpha=0.3)
    fig.savefig(out / "optimal_load.png", dpi=130)
    result = {"optimal_load": nlp.as_dict(), "robust_load": rob.as_dict(), "comparison": cmp,
              "sweep": {k: sweep[k] for k in ("n0_opt", "peak_amp_opt_m", "peak_freq_opt_hz",
                                              "nh", "nt")}}
    (out / "optimal_load.json").write_text(json.dumps(result, indent=1))
    print(nlp.message)
    print(f"sweep: N0 = {sweep['n0_opt']:.2f} N, peak {1e3 * sweep['peak_amp_opt_m']:.6f} mm "
          f"({len(cache)} traces, {t_sweep:.1f} s) vs Ipopt {t_nlp:.1f} s; N0 differs by "
          f"{100 * cmp['n0_rel_diff']:+.2f} %, verified peak by "
          f"{100 * cmp['verified_peak_rel_diff']:+.3f} %")
    print(rob.message)
    return 0 if nlp.success and rob.success else 1


if __name__ == "__main__":
    raise SystemExit(main())
