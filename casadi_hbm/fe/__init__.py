"""Finite-element models: import, Craig-Bampton reduction, cyclic sectors, a parametric
blade-disk sector (issue 17)."""
from .model import DIRECTIONS, FEModel

__all__ = ["DIRECTIONS", "FEModel"]
