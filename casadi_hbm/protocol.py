"""The residual contract: what every solver (continuation, Newton, stability, optimisation)
may use of a residual, and all it may use.

Two classes implement it: :class:`~casadi_hbm.residual.HBMResidual` (unknowns X, every harmonic
coefficient of every DOF) and :class:`~casadi_hbm.condense.CondensedResidual` (unknowns Z, the
contacts' relative coordinates; the linear part condensed exactly).  A solver works on the
unknowns it is given and turns them into full coefficients with :meth:`Residual.expand` when it
records a point.  Anything else a solver needs belongs in this contract, documented here, not
in a private attribute of one implementation (``tests/test_contract.py`` checks both)."""
from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np


@runtime_checkable
class Residual(Protocol):
    """R(x, omega; p) = 0, the harmonic balance equations, with exact derivatives."""

    system: object
    """The :class:`~casadi_hbm.system.MechanicalSystem` (parameters, DOFs, contacts)."""
    layout: object
    """The :class:`~casadi_hbm.harmonics.HarmonicLayout` (Nh, Nt, coefficient order)."""
    nx: int
    """Number of unknowns."""
    condensed: bool
    """True if the unknowns are contact coordinates (:meth:`expand` gives X)."""
    tol_scale: float
    """Solve this residual to ``tol * tol_scale`` so that the full residual of the expanded X
    meets ``tol`` (1 for the full residual)."""

    def evaluate(self, x: np.ndarray, omega: float, p: np.ndarray):
        """``(R, J_x, J_omega)``, unchecked (the solvers' inner loop): J_x sparse CSC or dense."""

    def excitation(self, p: np.ndarray) -> np.ndarray:
        """The full excitation vector Fe(p) (its norm scales the tolerances)."""

    def linear_solution(self, omega: float, p: np.ndarray, kx_bonded: float | None = None
                        ) -> np.ndarray:
        """Unknowns of the exact linear solution (contacts removed, or bonded by springs)."""

    def expand(self, x: np.ndarray, omega: float, p: np.ndarray) -> np.ndarray:
        """Full harmonic coefficients X (DOF-major) of the unknowns x."""

    def reduce(self, X: np.ndarray) -> np.ndarray:
        """Unknowns x of full harmonic coefficients X."""
