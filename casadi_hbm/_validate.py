"""Argument checks that raise ValueError naming the parameter and the allowed range."""
from __future__ import annotations

import numbers

import numpy as np


def check_int(name, value, lo=None, hi=None, hint=""):
    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        raise ValueError(f"{name} must be an integer, got {value!r}")
    _range(name, value, lo, hi, hint)
    return int(value)


def check_real(name, value, lo=None, hi=None, lo_open=False, hi_open=False, hint=""):
    """A finite real number in [lo, hi] (open ends where asked)."""
    if isinstance(value, bool):
        raise ValueError(f"{name} must be a real number, got {value!r}")
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a real number, got {value!r}") from None
    if not np.isfinite(v):
        raise ValueError(f"{name} must be finite, got {value!r}")
    _range(name, v, lo, hi, hint, lo_open, hi_open)
    return v


def _range(name, v, lo, hi, hint, lo_open=False, hi_open=False):
    bad = ((lo is not None and (v < lo or (lo_open and v == lo)))
           or (hi is not None and (v > hi or (hi_open and v == hi))))
    if bad:
        left = "(" if lo_open or lo is None else "["        # an infinite end is open
        right = ")" if hi_open or hi is None else "]"
        lo_s = "-inf" if lo is None else f"{lo:g}"
        hi_s = "inf" if hi is None else f"{hi:g}"
        msg = f"{name} = {v:g} is out of range; allowed {left}{lo_s}, {hi_s}{right}"
        raise ValueError(msg + (f" ({hint})" if hint else ""))


def check_array(name, value, shape=None, lo=None, hint=""):
    """A finite float array, optionally with a given shape and lower bound."""
    try:
        a = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a numeric array") from None
    if shape is not None and a.shape != tuple(shape):
        raise ValueError(f"{name} must have shape {tuple(shape)}, got {a.shape}{hint}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name} must be finite (it contains NaN or inf)")
    if lo is not None and np.any(a < lo):
        raise ValueError(f"{name} must be >= {lo:g} everywhere, got min {a.min():g}")
    return a
