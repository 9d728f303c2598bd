"""Matplotlib figures (kept out of the numerical core)."""
from __future__ import annotations

import numpy as np


def pyplot():
    """matplotlib.pyplot, on the Agg backend when there is no display."""
    import matplotlib
    if matplotlib.get_backend().lower() not in ("agg", "pdf", "svg") and not _has_display():
        matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def _has_display():
    import os
    return bool(os.environ.get("DISPLAY"))


def _finish(plt, ax, own, path, title, labels):
    """Title, legend, grid; a figure made here is saved (if a path is given) and closed."""
    if title:
        ax.set_title(title)
    if any(labels):
        ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    if own:
        if path:
            ax.figure.tight_layout()
            ax.figure.savefig(path, dpi=130)
        plt.close(ax.figure)
        return None
    return ax


def frf(branches, labels=None, record="tip_amp_m", scale=1e3, ylabel="max tip amplitude (mm)",
        ax=None, path=None, title=None, peaks=True):
    """Frequency responses of several branches on one axis.  Without ``ax`` a figure is made,
    saved to ``path`` and closed (returns None); with ``ax`` it draws there and returns it.

    Plotting never solves: each branch is drawn through its points.  ``peaks``: True marks
    each branch's best point, False none, or a sequence with one entry per branch, each a
    :class:`~casadi_hbm.results.Peak` (e.g. ``branch.peak()``, refined between points), a
    ``(value, f_hz)`` pair, or None (no mark)."""
    plt = pyplot()
    own = ax is None
    if own:
        fig, ax = plt.subplots(figsize=(6.4, 4.2))
    labels = labels or [None] * len(branches)
    if peaks is True or peaks is False or peaks is None:
        marks = [(b.peak(record, refine=False)[:2] if peaks and b.n_points else None)
                 for b in branches]
    else:
        marks = [None if m is None else tuple(m)[:2] for m in peaks]
        if len(marks) != len(branches):
            raise ValueError(f"peaks must have one entry per branch ({len(branches)}), got "
                             f"{len(marks)}")
    for b, lab, mark in zip(branches, labels, marks):
        y = scale * np.asarray(b.records[record])
        if "max_real_floquet" in b.records:          # stable solid, unstable dashed
            from .stability import is_stable
            st = is_stable(b)
            line, = ax.plot(b.freq_hz, np.where(st, y, np.nan), label=lab, lw=1.3)
            uns = st.copy()
            uns[1:] &= st[:-1]                        # keep the joins of unstable segments
            ax.plot(b.freq_hz, np.where(~uns, y, np.nan), "--", lw=1.3, color=line.get_color())
        else:
            line, = ax.plot(b.freq_hz, y, label=lab, lw=1.3)
        if mark is not None:
            v, f = mark
            ax.plot([f], [scale * v], "o", ms=3, color=line.get_color())
    ax.set_xlabel("excitation frequency (Hz)")
    ax.set_ylabel(ylabel)
    return _finish(plt, ax, own, path, title, labels)


def hysteresis(loops, labels=None, ax=None, path=None, title=None):
    """Force vs relative displacement loops; each loop an (Nt, 2) array [r, f] (``ax`` and
    ``path`` as in :func:`frf`)."""
    plt = pyplot()
    own = ax is None
    if own:
        fig, ax = plt.subplots(figsize=(5.2, 4.2))
    labels = labels or [None] * len(loops)
    for L, lab in zip(loops, labels):
        L = np.asarray(L)
        ax.plot(np.append(L[:, 0], L[0, 0]) * 1e6, np.append(L[:, 1], L[0, 1]), label=lab, lw=1.2)
    ax.set_xlabel("relative displacement root-disk (µm)")
    ax.set_ylabel("friction force (N)")
    return _finish(plt, ax, own, path, title, labels)


def backbones(curves, labels=None, path=None, title=None, xlabel=None):
    """Nonlinear modes (:class:`~casadi_hbm.nma.Backbone`): the frequency (top) and the modal
    damping ratio in % (bottom) against the amplitude on a log axis, one line per backbone,
    the linear stuck (bonded) and free (frictionless) frequencies of the backbones as dashed
    lines.  Saved at ``path`` (a path, or a binary file object: PNG) and closed.  ``xlabel``
    None: from the backbones' norm (a DOF group's harmonic-1 amplitude in m, or the modal
    amplitude in m sqrt(kg))."""
    plt = pyplot()
    fig, (af, az) = plt.subplots(2, 1, figsize=(6.4, 6.4), sharex=True, layout="constrained")
    labels = labels or [None] * len(curves)
    for b, lab in zip(curves, labels):
        line, = af.plot(b.a, b.freq_hz, lw=1.3, label=lab)
        az.plot(b.a, 100 * np.asarray(b.zeta), lw=1.3, color=line.get_color())
    lines = {}
    for b in curves:                # the limits, once each (equal for loads on one model)
        for key, f in (("stuck", b.f_bonded_hz), ("free", b.f_free_hz)):
            if np.isfinite(f) and not any(abs(f - g) <= 1e-9 * f for k, g in lines
                                          if k == key):
                lines[(key, f)] = None
    for key, f in lines:
        af.axhline(f, ls="--" if key == "stuck" else ":", lw=1.0, color="k",
                   label=f"linear {key} {f:.2f} Hz")
    norm = curves[0].norm if curves else "modal"
    if xlabel is None:
        xlabel = ("modal amplitude (m sqrt(kg))" if norm == "modal"
                  else f"{norm if isinstance(norm, str) else f'DOF {norm}'} amplitude, "
                       "harmonic 1 (m)")
    af.set_xscale("log")
    af.set_ylabel("frequency (Hz)")
    az.set_ylabel("modal damping ratio ζ (%)")
    az.set_xlabel(xlabel)
    af.legend(fontsize=8)
    for a in (af, az):
        a.grid(alpha=0.3, which="both")
    if title:
        af.set_title(title)
    _save_figure(plt, fig, path)


# -- the paper's figures (Figs. 2-4; computed by casadi_hbm.paper) ------------------------------
def _save_figure(plt, fig, path):
    """Save a figure at 120 dpi (``path``: a file path or a binary file object, then PNG) and
    close it."""
    import os
    fig.savefig(path, dpi=120, format=None if isinstance(path, (str, os.PathLike)) else "png")
    plt.close(fig)


def _marks(branches: dict, peaks):
    """The peak marks of the paper's figures: ``peaks`` maps a branch key to its refined
    (value, f_hz) (the studies' own, so the figure does not solve); None marks best points."""
    if peaks is None:
        return True
    return [peaks[k] if k in peaks and np.all(np.isfinite(peaks[k])) else None for k in branches]


def paper_fig2(branches: dict, spectra: dict, loops: dict, n0, e0, path, peaks=None):
    """Fig. 2, retained harmonics: the responses (``branches``: Nh -> Branch), the harmonic
    spectrum of the tip at each peak (``spectra``: Nh -> amplitude per harmonic 0..Nh, m) and
    the hysteresis loops at each peak (``loops``: Nh -> (Nt, 2) array), at N0 = ``n0`` and E0 =
    ``e0`` (N); saved at ``path`` (a path, or a binary file object: PNG)."""
    plt = pyplot()
    fig, ax = plt.subplots(1, 3, figsize=(16, 4.6), layout="constrained")
    frf(list(branches.values()), [f"Nh = {nh}" for nh in branches], ax=ax[0],
        peaks=_marks(branches, peaks),
        title=f"retained harmonics, N0 = {n0:g} N, E0 = {e0:g} N")
    # even harmonics vanish (odd-symmetric loop at A0 = 0): bars are floored below the axis
    width = 0.8 / len(branches)
    floor = 1e-12 * max((max(v) for v in spectra.values()), default=1.0)
    for i, nh in enumerate(branches):
        if nh in spectra:
            sp = np.maximum(np.asarray(spectra[nh]), floor)
            ax[1].bar(np.arange(sp.size) + (i - (len(branches) - 1) / 2) * width, sp * 1e3,
                      width, label=f"Nh = {nh}")
    ax[1].set_yscale("log")
    ax[1].set_ylim(bottom=floor * 1e3 * 10)
    ax[1].set_xlabel("harmonic")
    ax[1].set_ylabel("tip amplitude at the peak (mm)")
    ax[1].set_title("harmonic spectrum of the tip response at the peak")
    ax[1].set_xticks(range(max(branches) + 1))
    ax[1].legend(fontsize=8)
    ax[1].grid(alpha=0.3, axis="y")
    hysteresis(list(loops.values()), [f"Nh = {nh}" for nh in loops], ax=ax[2],
               title="friction hysteresis at the peak (contact of blade 1)")
    _save_figure(plt, fig, path)


def paper_fig3(branches: dict, rows, n0_opt, f_frictionless_hz, f_bonded_hz, nh, nt, e0, path,
               peaks=None):
    """Fig. 3, static normal load: the responses (``branches``: N0 -> Branch), the compliance at
    the peak against N0 and the resonance frequency against N0 with the linear ND1 frequencies
    (``rows``: dicts with n0, compliance_m_per_n, peak_freq_hz and source "grid" or
    "refinement"), the optimum ``n0_opt`` marked; saved at ``path`` as in :func:`paper_fig2`."""
    plt = pyplot()
    fig, ax = plt.subplots(1, 3, figsize=(16, 4.6), layout="constrained")
    frf(list(branches.values()), [f"N0 = {n:g} N" for n in branches], ax=ax[0],
        peaks=_marks(branches, peaks),
        title=f"normal load, Nh = {nh}, Nt = {nt}, E0 = {e0:g} N")
    grid = [r for r in rows if r["source"] == "grid"]
    ref = [r for r in rows if r["source"] == "refinement"]
    ax[1].plot([r["n0"] for r in grid], [r["compliance_m_per_n"] for r in grid], "o-", ms=3,
               label="grid")
    if ref:
        ax[1].plot([r["n0"] for r in ref], [r["compliance_m_per_n"] for r in ref], "x", ms=5,
                   label="Brent refinement")
    ax[1].axvline(n0_opt, ls=":", color="k", label=f"optimum {n0_opt:.0f} N")
    ax[1].set_xlabel("static normal load N0 (N)")
    ax[1].set_ylabel("compliance at the peak (m/N)")
    ax[1].set_title("tip compliance at resonance")
    ax[1].legend(fontsize=8)
    ax[1].grid(alpha=0.3)
    ax[2].plot([r["n0"] for r in rows], [r["peak_freq_hz"] for r in rows], "o-", ms=3,
               label="resonance (peak) frequency")
    ax[2].axhline(f_bonded_hz, ls="--", color="C3", label=f"bonded ND1 {f_bonded_hz:.2f} Hz")
    ax[2].axhline(f_frictionless_hz, ls="--", color="C2",
                  label=f"frictionless ND1 {f_frictionless_hz:.2f} Hz")
    ax[2].set_xlabel("static normal load N0 (N)")
    ax[2].set_ylabel("frequency (Hz)")
    ax[2].set_title("resonance frequency against N0")
    ax[2].legend(fontsize=8)
    ax[2].grid(alpha=0.3)
    _save_figure(plt, fig, path)


def paper_fig4(branches: dict, loops: dict, rows, n0_opt, nh, path, peaks=None):
    """Fig. 4, normal-load fluctuation: the responses (``branches``: A0 -> Branch), the
    hysteresis loops at the peaks (``loops``: A0 -> (Nt, 2) array) and the peak amplitude
    against A0 (``rows``: dicts with a0 and peak_amp_m) at N0 = ``n0_opt``; saved at ``path``
    as in :func:`paper_fig2`."""
    plt = pyplot()
    fig, ax = plt.subplots(1, 3, figsize=(16, 4.6), layout="constrained")
    frf(list(branches.values()), [f"A0 = {a:g} N" for a in branches], ax=ax[0],
        peaks=_marks(branches, peaks),
        title=f"normal-load fluctuation, N0 = {n0_opt:.1f} N, Nh = {nh}")
    hysteresis(list(loops.values()), [f"A0 = {a:g} N" for a in loops], ax=ax[1],
               title="friction hysteresis at the peak (contact of blade 1)")
    ax[2].plot([r["a0"] for r in rows], [1e3 * r["peak_amp_m"] for r in rows], "o-")
    ax[2].set_xlabel("normal-load fluctuation A0 (N)")
    ax[2].set_ylabel("peak tip amplitude (mm)")
    ax[2].set_title("peak amplitude against A0")
    ax[2].grid(alpha=0.3)
    _save_figure(plt, fig, path)
