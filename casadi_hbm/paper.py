"""The paper's studies (Section 5, Figs. 2-4) as data, computed end to end through the public
API (formerly ``casadi_hbm.studies``, which still imports as an alias of this module).

Three things in this package have "stud" in their names: this module is the *paper's* three
studies and their comparison table (``casadi-hbm reproduce``); :mod:`casadi_hbm.study` runs a
user's *parameter study* (a grid of cases from a TOML file, ``casadi-hbm study``); the scripts in
``studies/`` at the top of the repository run either from the command line.

Each study traces frequency responses of the tuned bladed disk (cyclic one-sector model, which is
exact for the tuned disk, docs/model.md) with the pseudo-arclength tracer, refines every resonance peak
between branch points (``Branch.peak``), writes PNG figures (drawn by :mod:`casadi_hbm.plot`:
``paper_fig2`` .. ``paper_fig4``) and CSV/JSON data into ``out_dir``, every file atomically, and
returns a JSON-serialisable dict (plain floats, lists, bools) with its wall time ``wall_s``.

- :func:`fig2_harmonics` -- retained harmonics Nh = 1, 3, 5, 7, 9 at N0 = 1100 N (the paper does
  not state the N0 of its Fig. 2; 1100 N is its optimum and our choice): responses, harmonic
  spectrum of the tip at each peak, hysteresis loops at each peak, convergence table.
- :func:`fig3_normal_load` -- normal load N0 at Nh = 7, Nt = 256: responses, compliance at the peak
  (peak amplitude / E0) on a grid of N0 with the optimum refined by a bounded Brent search (every
  evaluation a traced, peak-refined response), resonance frequency against the linear ND1
  frequencies (frictionless and bonded).
- :func:`fig4_fluctuation` -- normal-load fluctuation A0 (Eq. 19) at the optimal N0: responses,
  hysteresis loops at the peaks, peak amplitude against A0, and a separation check of
  ``N(t) = N0 + A0 cos(theta + phase)`` over the AFT samples.
- :func:`reproduce` -- all three (Fig. 4 at the optimum of Fig. 3), ``summary.json`` and
  ``summary.md`` comparing with the paper's quoted numbers (:data:`PAPER`).

A branch that does not cover the whole range (``Branch.converged`` False) is never treated as
complete: its status is written to the CSV header, the tables and ``anomalies``.
Matplotlib is used in :mod:`casadi_hbm.plot` only, never here nor in the numerical core.
"""
from __future__ import annotations

import contextlib
import csv
import io
import json
import math
import time
from pathlib import Path

import numpy as np
from scipy.optimize import minimize_scalar

from . import plot
from ._io import atomic_path, atomic_write, jsonable, write_json
from ._threads import limit_blas
from .bladed_disk import F_RANGE_HZ, TIP, BladedDisk
from .continuation import ContinuationOptions, trace_frf
from .harmonics import auto_nt
from .laws import normal_load
from .records import harmonic_amplitudes, hysteresis
from .residual import HBMResidual
from .residual_cache import cached_residual
from .results import Peak
from .truncation import estimate_truncation, reference_harmonics

PAPER = {
    "nd1_bonded_hz": 555.13,
    "nd1_frictionless_hz": 552.37,
    "optimal_n0_n": 1100.0,
    "peak_amp_opt_mm": 0.107,
    "reduction_vs_600_pct": 28.26,
    "peak_amp_a0_0_mm": 0.106,
    "peak_amp_a0_1000_mm": 0.119,
}
"""The numbers quoted in the paper's Section 5 -- the only typed-in results in this module,
used for comparison only, never as inputs."""

F_RANGE = F_RANGE_HZ
"""Frequency range of every response, Hz (the paper's figures: ``bladed_disk.F_RANGE_HZ``)."""
E0 = BladedDisk.e0
"""Excitation amplitude, N (Section 5; Table 1's ``BladedDisk.e0``)."""
FIG2_N0 = 1100.0
"""N0 of Fig. 2, N: the paper does not state it; we take its optimum."""
A0_THRESHOLD = 0.15
"""'Insensitive to A0' means max |a(A0) - a(0)| / a(0) below this fraction."""
CLOSE_FRACTION = 0.25
"""'Close to the bonded/frictionless frequency' means within this fraction of their gap."""
MONOTONE_FRACTION = 0.9
"""'Monotone-ish' means at least this fraction of grid steps move the peak frequency with N0."""


def settings(quick: bool = False) -> dict:
    """Study settings; ``quick`` gives reduced ones for smoke tests (a few seconds per study)."""
    if quick:
        return {"quick": True, "model": "cyclic", "solver": "pseudo", "f_range_hz": list(F_RANGE),
                "e0": E0, "tol": ContinuationOptions().tol,
                "fig2": {"n0": FIG2_N0, "nh": [1, 3], "nt_min": 64, "nt_per_nh": 16},
                "fig3": {"nh": 3, "nt": 64, "n0_show": [600.0, 1100.0, 3000.0],
                         "n0_grid": [600.0, 1100.0, 3000.0],
                         "refine_xatol": 25.0, "refine_maxiter": 2},
                "fig4": {"nh": 3, "nt": 64, "a0": [0.0, 1000.0]}}
    grid = [float(v) for v in np.arange(600.0, 3000.0 + 1e-9, 100.0)]
    return {"quick": False, "model": "cyclic", "solver": "pseudo", "f_range_hz": list(F_RANGE),
            "e0": E0, "tol": ContinuationOptions().tol,
            "fig2": {"n0": FIG2_N0, "nh": [1, 3, 5, 7, 9], "nt_min": 256, "nt_per_nh": 32,
                     "n0_check": [600.0, 3000.0]},
            "fig3": {"nh": 7, "nt": 256,
                     "n0_show": [600.0, 800.0, 1000.0, 1100.0, 1200.0, 1500.0, 2000.0, 2500.0,
                                 3000.0],
                     "n0_grid": grid, "refine_xatol": 1.0, "refine_maxiter": 12},
            "fig4": {"nh": 7, "nt": 256, "a0": [0.0, 250.0, 500.0, 750.0, 1000.0],
                     "converged": True}}


# -- computing --------------------------------------------------------------------------------
def _residual(nh: int, nt: int, model: str = "cyclic") -> HBMResidual:
    """One residual of the Table 1 disk per (model, Nh, Nt), from the shared cache
    (residual_cache.py): N0, A0 and E0 are symbolic parameters, never rebuilt."""
    return cached_residual(BladedDisk(), model, nh, nt)[0]


class _Response:
    """A traced response at one parameter vector and its refined tip-amplitude peak."""

    def __init__(self, res, p, f_range_hz):
        t0 = time.perf_counter()
        self.res, self.p = res, p
        self.branch = br = trace_frf(res, p, f_range_hz[0], f_range_hz[1],
                                     options=ContinuationOptions(progress=False))
        self.status, self.converged, self.message = br.status, br.converged, br.message
        if br.n_points:
            k = int(np.nanargmax(br.records["tip_amp_m"]))
            self.interior = 0 < k < br.n_points - 1
            self.amp, self.freq, self.X, self.omega = br.peak("tip_amp_m")
        else:
            self.interior, self.X, self.omega = False, None, None
            self.amp = self.freq = math.nan
        self.wall_s = time.perf_counter() - t0

    def spectrum(self):
        """Tip amplitude per harmonic 0..Nh at the peak (None without a peak)."""
        if self.X is None:
            return None
        return [float(v) for v in harmonic_amplitudes(self.res, TIP)(self.X, self.omega, self.p)]

    def loop(self):
        """(Nt, 2) hysteresis [r(t), f(t)] of contact 0 at the peak (None without a peak)."""
        return None if self.X is None else hysteresis(self.res, 0)(self.X, self.omega, self.p)

    def anomalies(self, label) -> list:
        out = []
        if not self.converged:
            out.append(f"{label}: branch status {self.status} ({self.message}); partial curve")
        if self.branch.n_points and not self.interior:
            out.append(f"{label}: the largest amplitude is at an end of the frequency range")
        return out


def _nt_for(nh, s2):
    return max(s2["nt_min"], s2["nt_per_nh"] * nh)


@limit_blas
def optimal_normal_load(quick: bool = False, cache: dict | None = None) -> dict:
    """Compliance at the peak against N0 on the Fig. 3 grid, and the optimum by a bounded Brent
    search around the best grid point (each evaluation a traced, peak-refined response).

    The peak amplitude carries a sawtooth of a few 1e-4 (relative) from the stick/slip
    switching between the Nt AFT samples, and the compliance is flat at its minimum, so the
    optimum is defined to a few tens of newtons only; the vertex of a parabola through the grid
    points nearest the best is reported as a cross-check.  ``cache`` (N0 -> _Response) is
    filled with every evaluation.  Returns plain data."""
    s = settings(quick)
    s3 = s["fig3"]
    res = _residual(s3["nh"], s3["nt"], s["model"])
    cache = {} if cache is None else cache

    def evaluate(n0):
        n0 = float(n0)
        if n0 not in cache:
            cache[n0] = _Response(res, res.system.p(N0=n0, A0=0.0, E0=s["e0"]), s["f_range_hz"])
        return cache[n0]

    grid = list(s3["n0_grid"])
    for n0 in sorted(set(grid) | set(s3["n0_show"])):
        evaluate(n0)
    amps = np.array([evaluate(n0).amp for n0 in grid])
    kb = int(np.nanargmin(amps))
    lo, hi = grid[max(kb - 1, 0)], grid[min(kb + 1, len(grid) - 1)]
    refine_pts = []

    def objective(n0):
        r = evaluate(n0)
        refine_pts.append(float(n0))
        return r.amp if np.isfinite(r.amp) else np.inf

    opt = minimize_scalar(objective, bounds=(lo, hi), method="bounded",
                          options={"xatol": s3["refine_xatol"], "maxiter": s3["refine_maxiter"]})
    # the optimum is the lowest peak found by any evaluation (Brent's own point in practice)
    n_best = min(cache, key=lambda n: cache[n].amp if np.isfinite(cache[n].amp) else np.inf)
    anomalies = []
    if kb in (0, len(grid) - 1):
        anomalies.append(f"fig3: the lowest compliance on the grid is at its end "
                         f"(N0 = {grid[kb]:g} N)")
    # cross-check of Brent's optimum: vertex of the parabola through the best grid point and
    # its two neighbours (classic parabolic interpolation)
    n0_parabola = None
    if 0 < kb < len(grid) - 1:
        c2 = np.polyfit(grid[kb - 1:kb + 2], amps[kb - 1:kb + 2], 2)
        n0_parabola = float(-c2[1] / (2 * c2[0])) if c2[0] > 0 else None
    interior_minima = [grid[i] for i in range(1, len(grid) - 1)
                       if amps[i] < amps[i - 1] and amps[i] < amps[i + 1]]
    if len(interior_minima) > 1:
        anomalies.append(f"fig3: compliance has {len(interior_minima)} local minima on the grid "
                         f"(N0 = {interior_minima} N): not unimodal")
    return {"n0_opt": float(n_best), "peak_amp_opt_m": float(cache[n_best].amp),
            "peak_freq_opt_hz": float(cache[n_best].freq), "grid": grid,
            "grid_best_n0": float(grid[kb]), "n0_parabola": n0_parabola,
            "bracket": [float(lo), float(hi)],
            "refine_points": refine_pts, "refine_nfev": int(opt.nfev),
            "refine_success": bool(opt.success), "refine_message": str(opt.message),
            "anomalies": anomalies, "nh": s3["nh"], "nt": s3["nt"], "quick": quick}


# -- studies ----------------------------------------------------------------------------------
@limit_blas
def fig2_harmonics(out_dir, quick: bool = False) -> dict:
    """Fig. 2: influence of the number of retained harmonics Nh (N0 = 1100 N, E0 = 5 N)."""
    t0 = time.perf_counter()
    out = _out(out_dir)
    s = settings(quick)
    s2 = s["fig2"]
    resp, anomalies = {}, []
    for nh in s2["nh"]:
        res = _residual(nh, _nt_for(nh, s2), s["model"])
        r = resp[nh] = _Response(res, res.system.p(N0=s2["n0"], A0=0.0, E0=s["e0"]),
                                 s["f_range_hz"])
        r.branch.to_csv(out / f"fig2_frf_nh{nh}.csv")
        anomalies += r.anomalies(f"fig2 Nh={nh}")
    ref = max(resp)
    claim_nh = 7 if 7 in resp else ref        # the paper's choice of Nh, if computed
    table = []
    for nh, r in resp.items():
        table.append({"nh": nh, "nt": r.res.layout.nt, "peak_amp_m": r.amp, "peak_freq_hz": r.freq,
                      "rel_amp_change_vs_ref": (r.amp - resp[ref].amp) / resp[ref].amp,
                      "freq_change_vs_ref_hz": r.freq - resp[ref].freq,
                      "status": r.status, "converged": r.converged})
    spectra = {nh: r.spectrum() for nh, r in resp.items() if r.X is not None}
    loops = {nh: r.loop() for nh, r in resp.items() if r.X is not None}
    _write_csv(out / "fig2_table.csv", table)
    _write_csv(out / "fig2_spectrum.csv", [{"nh": nh, "harmonic": h, "tip_amp_m": a}
                                           for nh, sp in spectra.items() for h, a in enumerate(sp)])
    _write_loops(out / "fig2_hysteresis.csv", "nh", loops)

    # the Nh = 1 vs multi-harmonic comparison at other loads (the claim's sensitivity to N0)
    checks = []
    for n0 in s2.get("n0_check", []):
        row = {"n0": n0}
        for nh in (1, claim_nh):
            res = _residual(nh, _nt_for(nh, s2), s["model"])
            r = _Response(res, res.system.p(N0=n0, A0=0.0, E0=s["e0"]), s["f_range_hz"])
            row[f"peak_amp_nh{nh}_m"], row[f"converged_nh{nh}"] = r.amp, r.converged
            anomalies += r.anomalies(f"fig2 check N0={n0:g} Nh={nh}")
        checks.append(row)

    with _figure_file(out / "fig2_harmonics.png") as fh:
        plot.paper_fig2({nh: r.branch for nh, r in resp.items()}, spectra, loops, s2["n0"],
                        s["e0"], fh, peaks={nh: (r.amp, r.freq) for nh, r in resp.items()})

    amps = [row["peak_amp_m"] for row in table]
    result = {"settings": s2 | {"e0": s["e0"], "f_range_hz": s["f_range_hz"]}, "quick": quick,
              "ref_nh": ref, "claim_nh": claim_nh,
              "monotone_in_nh": bool(np.all(np.diff(amps) >= 0) or np.all(np.diff(amps) <= 0)),
              "table": table, "spectra_m": {str(k): v for k, v in spectra.items()},
              "nh1_vs_ref_by_n0": checks, "anomalies": anomalies,
              "wall_s": time.perf_counter() - t0}
    return _dump(out / "fig2.json", result)


@limit_blas
def fig3_normal_load(out_dir, quick: bool = False) -> dict:
    """Fig. 3: influence of the static normal load N0 (Nh = 7, Nt = 256, E0 = 5 N)."""
    t0 = time.perf_counter()
    out = _out(out_dir)
    s = settings(quick)
    s3 = s["fig3"]
    cache = {}
    opt = optimal_normal_load(quick, cache)
    anomalies = list(opt["anomalies"])
    for n0 in sorted(cache):
        anomalies += cache[n0].anomalies(f"fig3 N0={n0:g} N")
    for n0 in s3["n0_show"]:
        cache[n0].branch.to_csv(out / f"fig3_frf_n0_{n0:g}.csv")
    rows = [{"n0": n0, "peak_amp_m": r.amp, "compliance_m_per_n": r.amp / s["e0"],
             "peak_freq_hz": r.freq, "source": "grid" if n0 in opt["grid"] else "refinement",
             "status": r.status, "converged": r.converged} for n0, r in sorted(cache.items())]
    _write_csv(out / "fig3_compliance.csv", rows)
    modes = BladedDisk().modes()
    f_free, f_bond = modes["frictionless_hz"][1], modes["bonded_hz"][1]
    n600 = min(cache, key=lambda n: abs(n - 600.0))
    reduction = 100.0 * (cache[n600].amp - opt["peak_amp_opt_m"]) / cache[n600].amp

    with _figure_file(out / "fig3_normal_load.png") as fh:
        plot.paper_fig3({n: cache[n].branch for n in s3["n0_show"]}, rows, opt["n0_opt"],
                        f_free, f_bond, s3["nh"], s3["nt"], s["e0"], fh,
                        peaks={n: (cache[n].amp, cache[n].freq) for n in s3["n0_show"]})

    result = {"settings": s3 | {"e0": s["e0"], "f_range_hz": s["f_range_hz"]}, "quick": quick,
              "n0_opt": opt["n0_opt"], "peak_amp_opt_m": opt["peak_amp_opt_m"],
              "peak_freq_opt_hz": opt["peak_freq_opt_hz"],
              "compliance_opt_m_per_n": opt["peak_amp_opt_m"] / s["e0"],
              "n0_low": n600, "peak_amp_low_m": cache[n600].amp,
              "reduction_vs_low_pct": reduction,
              "nd1_frictionless_hz": f_free, "nd1_bonded_hz": f_bond,
              "optimisation": {k: opt[k] for k in ("grid_best_n0", "n0_parabola", "bracket",
                                                   "refine_points",
                                                   "refine_nfev", "refine_success",
                                                   "refine_message")},
              "rows": rows, "anomalies": anomalies, "wall_s": time.perf_counter() - t0}
    return _dump(out / "fig3.json", result)


@limit_blas
def _converged_peak(r, wanted) -> dict:
    """The converged peak beside the paper's Nh = 7 one: the response at its Nh = 7 peak
    frequency re-solved with the reference set of harmonics (truncation.py: the set that
    ``frf --nh auto`` traces, Nh = 33 for Table 1; its traced peak differs from this by < 0.1 %
    at 600/1100/3000 N), and the truncation estimate of Nh = 7.  Empty if not ``wanted`` (quick
    settings) or without a peak."""
    if not wanted or r.X is None:
        return {}
    nh = r.res.layout.nh
    nh_ref = reference_harmonics(r.res.system, r.p, r.freq, nh)[0]
    est = estimate_truncation(r.res, r.p, Peak(r.amp, r.freq, r.X, r.omega),
                              reference=_residual(nh_ref, auto_nt(nh_ref, BladedDisk().nt_multiple())))
    return {"converged_peak_amp_m": est.ref_amp, "converged_nh": est.reference_nh,
            "truncation_error_est": est.rel_err}


def fig4_fluctuation(out_dir, quick: bool = False, n0_opt: float | None = None) -> dict:
    """Fig. 4: influence of the normal-load fluctuation A0 at the optimal N0.

    ``n0_opt=None`` takes the optimum from ``out_dir/fig3.json`` if a Fig. 3 run with the same
    ``quick`` setting left one there, and otherwise computes it (:func:`optimal_normal_load`)."""
    t0 = time.perf_counter()
    out = _out(out_dir)
    s = settings(quick)
    s4 = s["fig4"]
    if n0_opt is not None:
        source = "argument"
    else:
        prev = _load(out / "fig3.json")
        if prev is not None and prev.get("settings", {}).get("nh") == s["fig3"]["nh"] \
                and prev.get("quick", quick) == quick and "n0_opt" in prev:
            n0_opt, source = float(prev["n0_opt"]), "fig3.json"
        else:
            n0_opt, source = optimal_normal_load(quick)["n0_opt"], "computed"
    res = _residual(s4["nh"], s4["nt"], s["model"])
    resp, anomalies, rows = {}, [], []
    theta = res.layout.theta
    for a0 in s4["a0"]:
        p = res.system.p(N0=n0_opt, A0=a0, E0=s["e0"])
        r = resp[a0] = _Response(res, p, s["f_range_hz"])
        r.branch.to_csv(out / f"fig4_frf_a0_{a0:g}.csv")
        anomalies += r.anomalies(f"fig4 A0={a0:g} N")
        # separation check on the AFT samples of every contact (Eq. 19, N <= 0: no force)
        n_min = min(float(np.min(normal_load(n0, a0_, ph, theta)))
                    for _, _, n0, a0_, ph in res.system.contact_values(p))
        rows.append({"a0": a0, "peak_amp_m": r.amp, "peak_freq_hz": r.freq,
                     "min_normal_load_n": n_min,
                     "separation": bool(n_min <= 0.0), "status": r.status,
                     "converged": r.converged} | _converged_peak(r, s4.get("converged", False)))
    a_ref = rows[0]["peak_amp_m"]
    for row in rows:
        row["rel_amp_change_vs_a0_0"] = (row["peak_amp_m"] - a_ref) / a_ref
    loops = {a0: r.loop() for a0, r in resp.items() if r.X is not None}
    _write_csv(out / "fig4_table.csv", rows)
    _write_loops(out / "fig4_hysteresis.csv", "a0", loops)

    with _figure_file(out / "fig4_fluctuation.png") as fh:
        plot.paper_fig4({a0: r.branch for a0, r in resp.items()}, loops, rows, n0_opt, s4["nh"],
                        fh, peaks={a0: (r.amp, r.freq) for a0, r in resp.items()})

    max_rel = max(abs(r["rel_amp_change_vs_a0_0"]) for r in rows)
    d = np.diff([r["peak_amp_m"] for r in rows])
    result = {"settings": s4 | {"e0": s["e0"], "f_range_hz": s["f_range_hz"]}, "quick": quick,
              "monotone_in_a0": bool(np.all(d >= 0) or np.all(d <= 0)),
              "n0_opt": float(n0_opt), "n0_source": source, "rows": rows,
              "max_rel_amp_change": max_rel,
              "separation_any": any(r["separation"] for r in rows),
              "min_normal_load_n": min(r["min_normal_load_n"] for r in rows),
              "anomalies": anomalies, "wall_s": time.perf_counter() - t0}
    return _dump(out / "fig4.json", result)


@limit_blas
def reproduce(out_dir, quick: bool = False, progress=None) -> dict:
    """Figs. 2-4 (Fig. 4 at the optimum of Fig. 3) and ``summary.json`` / ``summary.md``.
    ``progress``: None or a callable taking a one-line message as each figure starts."""
    t0 = time.perf_counter()
    say = progress or (lambda msg: None)
    out = _out(out_dir)
    say("Fig. 2: harmonic convergence (1/3)")
    r2 = fig2_harmonics(out, quick)
    say("Fig. 3: peak against the normal load N0 and the optimal N0 (2/3)")
    r3 = fig3_normal_load(out, quick)
    say(f"Fig. 4: normal-load fluctuation A0 at N0 = {r3['n0_opt']:.1f} N (3/3)")
    r4 = fig4_fluctuation(out, quick, n0_opt=r3["n0_opt"])
    summary = {"rows": _rows(r3, r4), "claims": _claims(r2, r3, r4),
               "wall_s": {"fig2": r2["wall_s"], "fig3": r3["wall_s"], "fig4": r4["wall_s"],
                          "total": time.perf_counter() - t0},
               "settings": settings(quick),
               "anomalies": r2["anomalies"] + r3["anomalies"] + r4["anomalies"],
               "observations": _observations(r2, r3, r4)}
    _dump(out / "summary.json", summary)
    atomic_write(out / "summary.md", markdown(summary))
    return jsonable(summary)


# -- the comparison with the paper --------------------------------------------------------------
def _row(quantity, paper, ours, unit, note="", converged=None):
    """One row of the comparison; ``converged``: ours with the converged harmonic set (None
    where the harmonic count does not enter, or not computed)."""
    diff = None if paper is None else ours - paper
    rel = None if paper is None or paper == 0 else (ours - paper) / paper
    return {"quantity": quantity, "paper": paper, "ours": float(ours), "unit": unit,
            "difference": diff, "relative_difference": rel, "note": note,
            "converged": None if converged is None else float(converged)}


def _rows(r3, r4):
    amp_note = ("ours ~{:.0f}x the paper's; the paper's model drawing (Fig. 1) is missing, "
                "Table 1 kept unchanged (docs/model.md)")
    opt_mm = 1e3 * r3["peak_amp_opt_m"]
    # fig4's A0 = 0 response is the optimum of fig3 (same N0, same settings)
    opt_conv = next((r.get("converged_peak_amp_m") for r in r4["rows"] if r["a0"] == 0.0
                     and r4["n0_opt"] == r3["n0_opt"]), None)
    par = r3["optimisation"]["n0_parabola"]
    rows = [
        _row("ND1 natural frequency, bonded interface", PAPER["nd1_bonded_hz"],
             r3["nd1_bonded_hz"], "Hz", "linear modes of Table 1 with kx stuck"),
        _row("ND1 natural frequency, frictionless interface", PAPER["nd1_frictionless_hz"],
             r3["nd1_frictionless_hz"], "Hz", "linear modes of Table 1, contact removed"),
        _row("optimal static normal load N0", PAPER["optimal_n0_n"], r3["n0_opt"], "N",
             "minimum of the peak compliance: grid + bounded Brent refinement; the parabola "
             "through the best grid point and its neighbours gives "
             + ("none" if par is None else f"{par:.1f} N")),
        _row("peak tip amplitude at the optimal N0", PAPER["peak_amp_opt_mm"], opt_mm, "mm",
             amp_note.format(opt_mm / PAPER["peak_amp_opt_mm"]),
             None if opt_conv is None else 1e3 * opt_conv),
        _row("resonance frequency at the optimal N0", None, r3["peak_freq_opt_hz"], "Hz",
             "not quoted in the paper"),
        _row(f"reduction of the peak amplitude vs N0 = {r3['n0_low']:g} N",
             PAPER["reduction_vs_600_pct"], r3["reduction_vs_low_pct"], "%",
             "(a(600 N) - a(N0_opt)) / a(600 N)"),
    ]
    paper_a0 = {0.0: PAPER["peak_amp_a0_0_mm"], 1000.0: PAPER["peak_amp_a0_1000_mm"]}
    for row in r4["rows"]:
        mm = 1e3 * row["peak_amp_m"]
        paper = paper_a0.get(row["a0"])
        conv = row.get("converged_peak_amp_m")
        note = "not quoted in the paper" if paper is None else amp_note.format(mm / paper)
        if conv is not None:
            note += (f"; converged (Nh = {row['converged_nh']}): Nh = 7 is "
                     f"{100 * row['truncation_error_est']:+.1f} % off")
        rows.append(_row(f"peak tip amplitude at A0 = {row['a0']:g} N (N0 = {r4['n0_opt']:.1f} N)",
                         paper, mm, "mm", note, None if conv is None else 1e3 * conv))
    a_max = max(r["a0"] for r in r4["rows"])
    if a_max == 1000.0:
        p_rel = 100.0 * (PAPER["peak_amp_a0_1000_mm"] - PAPER["peak_amp_a0_0_mm"]) \
            / PAPER["peak_amp_a0_0_mm"]
        last = next(r for r in r4["rows"] if r["a0"] == a_max)
        rows.append(_row("relative change of the peak amplitude, A0 = 0 -> 1000 N", p_rel,
                         100.0 * last["rel_amp_change_vs_a0_0"], "%",
                         "paper value derived from its 0.106 and 0.119 mm"))
    return rows


def _claims(r2, r3, r4):
    t2 = {row["nh"]: row for row in r2["table"]}
    ref = r2["claim_nh"]
    a1, aref = t2[1]["peak_amp_m"], t2[ref]["peak_amp_m"]
    ev1 = (f"N0 = {r2['settings']['n0']:g} N: Nh=1 peak {1e3 * a1:.4f} mm at "
           f"{t2[1]['peak_freq_hz']:.3f} Hz, Nh={ref} peak {1e3 * aref:.4f} mm at "
           f"{t2[ref]['peak_freq_hz']:.3f} Hz ({100 * (a1 - aref) / aref:+.2f} %)")
    for c in r2["nh1_vs_ref_by_n0"]:
        ev1 += (f"; N0 = {c['n0']:g} N: Nh=1 {1e3 * c['peak_amp_nh1_m']:.4f} mm, Nh={ref} "
                f"{1e3 * c[f'peak_amp_nh{ref}_m']:.4f} mm")

    rows = [r for r in r3["rows"] if r["source"] == "grid" and r["converged"]]
    n0 = np.array([r["n0"] for r in rows])
    fr = np.array([r["peak_freq_hz"] for r in rows])
    steps = np.diff(fr)
    frac_up = float(np.mean(steps > 0)) if steps.size else 0.0
    gap = r3["nd1_bonded_hz"] - r3["nd1_frictionless_hz"]
    hi_close = abs(fr[-1] - r3["nd1_bonded_hz"]) <= CLOSE_FRACTION * gap
    lo_close = abs(fr[0] - r3["nd1_frictionless_hz"]) <= CLOSE_FRACTION * gap
    ev2 = (f"peak frequency rises with N0 on {100 * frac_up:.0f} % of the {steps.size} grid steps "
           f"(need >= {100 * MONOTONE_FRACTION:.0f} %); at N0 = {n0[-1]:g} N {fr[-1]:.3f} Hz vs "
           f"bonded {r3['nd1_bonded_hz']:.3f} Hz, at N0 = {n0[0]:g} N {fr[0]:.3f} Hz vs "
           f"frictionless {r3['nd1_frictionless_hz']:.3f} Hz ('close' = within "
           f"{100 * CLOSE_FRACTION:.0f} % of the {gap:.3f} Hz gap)")

    grid = [r for r in r3["rows"] if r["source"] == "grid"]
    interior = grid[0]["n0"] < r3["n0_opt"] < grid[-1]["n0"]
    ev3 = (f"minimum compliance {r3['compliance_opt_m_per_n']:.4g} m/N at N0 = "
           f"{r3['n0_opt']:.1f} N inside [{grid[0]['n0']:g}, {grid[-1]['n0']:g}] N")

    ev4 = (f"max |a(A0) - a(0)| / a(0) = {100 * r4['max_rel_amp_change']:.2f} % over A0 = "
           f"{[r['a0'] for r in r4['rows']]} N (threshold {100 * A0_THRESHOLD:.0f} %)")
    ev5 = (f"min N(t) over the AFT samples = {r4['min_normal_load_n']:.2f} N at N0 = "
           f"{r4['n0_opt']:.1f} N, A0 up to {max(r['a0'] for r in r4['rows']):g} N")
    return [
        {"claim": f"single-harmonic (Nh=1) peak lower than multi-harmonic (Nh={ref}) near "
                  "resonance", "paper": True, "ours": bool(a1 < aref), "evidence": ev1},
        {"claim": "resonance frequency moves from bonded toward frictionless as N0 falls",
         "paper": True, "ours": bool(frac_up >= MONOTONE_FRACTION and hi_close and lo_close),
         "evidence": ev2},
        {"claim": "an optimal N0 inside the studied range minimises the peak amplitude",
         "paper": True, "ours": bool(interior), "evidence": ev3},
        {"claim": f"response insensitive to the fluctuation A0 (max relative change of the "
                  f"peak amplitude below {100 * A0_THRESHOLD:.0f} %)",
         "paper": True, "ours": bool(r4["max_rel_amp_change"] < A0_THRESHOLD), "evidence": ev4},
        {"claim": "no separation of the contact (N(t) > 0) in the fluctuation study",
         "paper": True, "ours": bool(not r4["separation_any"]), "evidence": ev5},
    ]


def _observations(r2, r3, r4) -> list:
    """Computed facts worth a reader's attention that are not claims of the paper."""
    obs = []
    if not r2["monotone_in_nh"]:
        obs.append("fig2: the peak amplitude is not monotone in Nh: " + ", ".join(
            f"Nh={r['nh']} {1e3 * r['peak_amp_m']:.4f} mm" for r in r2["table"]))
    if not r4["monotone_in_a0"]:
        obs.append("fig4: the peak amplitude is not monotone in A0: " + ", ".join(
            f"A0={r['a0']:g} N {1e3 * r['peak_amp_m']:.4f} mm" for r in r4["rows"]))
    par = r3["optimisation"]["n0_parabola"]
    if par is not None:
        g = r3["optimisation"]["bracket"]
        obs.append(f"fig3: Brent optimum {r3['n0_opt']:.1f} N; the parabola through the best grid "
                   f"point and its neighbours ({g[0]:g} ... {g[1]:g} N) gives {par:.1f} N. The "
                   "peak amplitude carries a stick/slip sawtooth of a few 1e-4 (relative) from "
                   "the AFT sampling, which limits how sharply the flat minimum is located")
    return obs


def _fmt(v, digits=5):
    if v is None:
        return "—"
    if isinstance(v, bool):
        return "yes" if v else "no"
    return f"{v:.{digits}g}"


def _cell(v) -> str:
    return str(v).replace("|", "\\|")


def markdown(summary) -> str:
    """The comparison table of a :func:`reproduce` summary as Markdown (``summary.md``)."""
    kind = "quick (reduced) settings" if summary["settings"]["quick"] else "full settings"
    f_lo, f_hi = summary["settings"]["f_range_hz"]
    lines = ["# Reproduction of the paper's Figs. 2-4", "",
             f"Settings: {kind}; "
             f"{summary['settings']['model']} model, {summary['settings']['solver']} "
             f"continuation, E0 = {summary['settings']['e0']:g} N, "
             f"{f_lo:g}-{f_hi:g} Hz. "
             "Paper values are the numbers quoted in the paper's Section 5.", "",
             "Ours are at the paper's Nh = 7; *converged* is the same peak with the converged "
             "harmonic set (the reference set of the truncation estimate, which "
             "`casadi-hbm frf --nh auto` selects): trust the converged column.", "",
             "| quantity | paper | ours (Nh = 7) | converged | unit | difference | relative | "
             "note |",
             "|---|---|---|---|---|---|---|---|"]
    for r in summary["rows"]:
        rel = r["relative_difference"]
        rel = "—" if rel is None else f"{100 * rel:+.1f} %"
        conv = "—" if r.get("converged") is None else _fmt(r["converged"])
        lines.append(f"| {_cell(r['quantity'])} | {_fmt(r['paper'])} | {_fmt(r['ours'])} | "
                     f"{conv} | {r['unit']} | {_fmt(r['difference'], 4)} | {rel} | "
                     f"{_cell(r['note'])} |")
    lines += ["", "| claim | paper | ours | evidence |", "|---|---|---|---|"]
    for c in summary["claims"]:
        lines.append(f"| {_cell(c['claim'])} | {_fmt(c['paper'])} | {_fmt(c['ours'])} | "
                     f"{_cell(c['evidence'])} |")
    w = summary["wall_s"]
    lines += ["", "Wall time (s): " + ", ".join(f"{k} {v:.1f}" for k, v in w.items()), ""]
    lines += ["Anomalies (failed or partial branches, boundary peaks, non-unimodal compliance):"]
    lines += [f"- {a}" for a in summary["anomalies"]] or ["- none"]
    lines += ["", "Observations:"] + ([f"- {o}" for o in summary["observations"]] or ["- none"])
    lines.append("")
    return "\n".join(lines)


# -- files --------------------------------------------------------------------------------------
def _out(out_dir) -> Path:
    p = Path(out_dir)
    p.mkdir(parents=True, exist_ok=True)
    return p


@contextlib.contextmanager
def _figure_file(path):
    """A binary file to draw a PNG figure into, put at ``path`` atomically when it closes."""
    with atomic_path(path) as tmp, open(tmp, "wb") as fh:
        yield fh


def _dump(path, result) -> dict:
    return write_json(path, result, indent=1)


def _load(path):
    try:
        return json.loads(Path(path).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None


def _write_csv(path, rows):
    """The rows (dicts with the same keys) as CSV, non-finite numbers as empty cells; written
    atomically (an empty file when there are no rows, e.g. no loop when every branch failed to
    start)."""
    rows = jsonable(rows)
    buf = io.StringIO(newline="")
    if rows:
        w = csv.DictWriter(buf, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    atomic_write(path, buf.getvalue())


def _write_loops(path, key, loops):
    _write_csv(path, [{key: k, "sample": i, "r_m": float(L[i, 0]), "f_n": float(L[i, 1])}
                      for k, L in loops.items() for i in range(len(L))])
