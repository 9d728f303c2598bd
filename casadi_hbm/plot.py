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
