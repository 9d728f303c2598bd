"""Mistuning: amplitude magnification factor (worst mistuned peak / tuned peak) against the
mistuning level, for the optimal, a too-loose and a too-tight normal load N0.  Does the optimal
N0 stay optimal when the disk is mistuned?  Resumable: rerun to finish an interrupted study.

    python studies/mistuning.py [--out out/mistuning] [--workers N] [--seeds 6] [--quick]
"""
import argparse
from pathlib import Path

import matplotlib.pyplot as plt

import casadi_hbm as ch
from casadi_hbm.study import summarize, write_table


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="out/mistuning")
    ap.add_argument("--workers", type=int, default=None, help="processes (default: all cores)")
    ap.add_argument("--seeds", type=int, default=6, help="random disks per level (6)")
    ap.add_argument("--quick", action="store_true", help="6 sectors, Nh = 2: a smoke test")
    a = ap.parse_args()
    out = Path(a.out)
    n0s, levels = [600.0, 1124.0, 3000.0], [0.0, 0.01, 0.02, 0.03, 0.05]
    s = dict(model="full", nh=7, nt=240, f_start_hz=525.0, f_end_hz=575.0)   # Nt: multiple of 30
    if a.quick:
        n0s, levels = [600.0, 1124.0], [0.0, 0.02]
        s = dict(model="full", n_sectors=6, nh=2, nt=30, f_start_hz=577.0, f_end_hz=586.0)
    cases = ch.case_grid({"n0": n0s, "mistuning_level": levels,
                          "mistuning_seed": range(1, a.seeds + 1)}, **s)
    r = ch.run_study(cases, out / "study", workers=a.workers, compile=not a.quick)
    mag, peak = (summarize(r.rows, value=v) for v in ("magnification", "peak_amp_m"))
    table = [m | {"peak_mean_m": p["mean"], "peak_max_m": p["max"]} for m, p in zip(mag, peak)]
    write_table(out / "magnification.csv", table, columns=list(table[0]))
    fig, ax = plt.subplots(1, 2, figsize=(11, 4.2), layout="constrained")
    for n0 in n0s:
        m, p = ([g for g in t if g["n0"] == n0] for t in (mag, peak))
        lv = [100 * g["mistuning_level"] for g in m]
        ax[0].errorbar(lv, [g["mean"] for g in m], fmt="o-", capsize=3, label=f"N0 = {n0:g} N",
                       yerr=[[g["mean"] - g["min"] for g in m], [g["max"] - g["mean"] for g in m]])
        ax[1].plot(lv, [1e3 * g["max"] for g in p], "o-", label=f"N0 = {n0:g} N")
    ax[0].set(xlabel="mistuning level (std of blade stiffness, %)", ylabel="magnification factor",
              title=f"mean and range over {a.seeds} disks")
    ax[1].set(xlabel="mistuning level (%)", ylabel="worst peak tip amplitude (mm)",
              title="worst blade of the worst disk")
    for x in ax:
        x.legend(), x.grid(alpha=0.3)
    fig.savefig(out / "mistuning.png", dpi=120)
    print(f"{r.n_cases} cases ({r.n_run} run now) in {r.wall_s:.0f} s; table {r.path}\n"
          f"{'level %':>8} {'N0 N':>7} {'mean x':>7} {'max x':>7} {'worst peak mm':>14}")
    for m, p in zip(mag, peak):
        print(f"{100 * m['mistuning_level']:>8g} {m['n0']:>7g} {m['mean']:>7.3f} {m['max']:>7.3f} "
              f"{1e3 * p['max']:>14.4f}")
    best = {lv: min((p for p in peak if p["mistuning_level"] == lv), key=lambda p: p["max"])["n0"]
            for lv in levels}
    print("lowest worst-case peak by level: " + ", ".join(f"{100 * lv:g} % -> N0 = {n:g} N"
                                                          for lv, n in best.items()))
    stays = all(n == best[0.0] for n in best.values())
    print(f"does the tuned optimum N0 = {best[0.0]:g} N stay optimal when mistuned? "
          f"{'yes' if stays else 'no'} (among N0 = {', '.join(f'{n:g}' for n in n0s)} N)")
    print(f"peaks at an end of the range: {sum(row['peak_at_end'] for row in r.rows)}; cases not "
          f"completed: {sum(row['status'] != 'completed' for row in r.rows)}")


if __name__ == "__main__":
    main()
