"""Response measures of a mistuned disk: per-blade amplitudes, the worst blade and the amplitude
magnification factor (worst mistuned peak / tuned peak).

For a tuned disk under a travelling wave every blade has the same amplitude, so the default
record ``tip_amp_m`` (the largest tip amplitude over all blades, records.max_amplitude) is the
response of any blade.  Mistuning localises the vibration: ``tip_amp_m`` then follows the worst
blade, and :func:`blade_amplitudes` records every blade's amplitude at every branch point (so
``branch.records["blade_amp_m"][:, j]`` is the frequency response of blade j).
"""
from __future__ import annotations

import numpy as np

from .records import Record, max_amplitude


def blade_amplitudes(residual, group: str = "tip", name: str = "blade_amp_m") -> Record:
    """Amplitude ``max_t |x_j(t)|`` of each DOF of ``group`` (one per blade for the bladed
    disk's "tip" group; blade j is sector j, numbered from 0), as an (Nb,) array per point.
    One vectorised records.max_amplitude (``per_dof``), so the largest entry equals the
    ``tip_amp_m`` record exactly."""
    groups = residual.system.dof_groups
    if group not in groups:
        raise ValueError(f"group = {group!r} is not a DOF group of this system; "
                         f"allowed {sorted(groups)}")
    return max_amplitude(residual, group, name=name, per_dof=True)


def worst_blade(amplitudes) -> int:
    """Index of the blade with the largest amplitude (the first one on a tie: for a tuned disk
    all blades agree to rounding and the index carries no information)."""
    a = np.asarray(amplitudes, dtype=float)
    if a.ndim != 1 or a.size == 0:
        raise ValueError("amplitudes must be a non-empty 1-D array (one entry per blade)")
    return int(np.nanargmax(a))


def magnification_factor(mistuned_peak: float, tuned_peak: float) -> float:
    """Amplitude magnification factor: worst-blade peak of the mistuned disk over the peak of
    the tuned disk at the same settings (1 for a tuned disk; nan if either is missing)."""
    if not (np.isfinite(mistuned_peak) and np.isfinite(tuned_peak)) or tuned_peak <= 0:
        return float("nan")
    return float(mistuned_peak) / float(tuned_peak)
