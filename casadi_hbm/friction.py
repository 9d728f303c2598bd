"""Elastic Coulomb (Jenkins) friction with a variable normal load, by AFT (Eqs. 17-19).

The law itself is written once, as the :class:`~casadi_hbm.laws.Jenkins` contact law of
laws.py (its per-sample step :func:`jenkins_step`, its slip limit :func:`slip_limit` of the
normal load of Eq. 19); the functions here are what laws.py generates from it, under the names
the rest of the package and the documentation use:

- :func:`jenkins_aft` -- the per-contact AFT function ``F = jenkins(r, kx, mu, n0, a0, phase)``;
- :func:`jenkins_kernel` -- ``(F, dF/dr) = jenkins_fj(r, q)`` with the tangent marched along;
- :func:`jenkins_march` -- that march alone (the residual's fast path, VM or generated C);
- :func:`jenkins_time` -- force samples for prescribed displacement samples (numpy arrays).

The contact force ``f`` is the force the contact exerts *against* r, so it enters the
equations of motion as ``-b^T f`` and the residual as ``+b^T F`` (see residual.py).
"""
from __future__ import annotations

import casadi as ca
import numpy as np

from .harmonics import HarmonicLayout
from .laws import (Jenkins, aft_function, jenkins_step, kernel_function, march_function,
                   reference_march, slip_limit)

__all__ = ["CONTACT_PARAMS", "jenkins_step", "slip_limit", "jenkins_aft", "jenkins_time",
           "jenkins_kernel", "jenkins_march"]

CONTACT_PARAMS = Jenkins.params
"""Order of the per-contact parameters of the Jenkins contact functions (kx, mu, n0, a0, phase)."""


def jenkins_aft(layout: HarmonicLayout, eps: float | None = None, periods: int = 2) -> ca.Function:
    """The per-contact AFT function ``F = jenkins(r, kx, mu, n0, a0, phase)``.

    ``r`` and ``F`` are the 2Nh+1 harmonic coefficients of the relative displacement and of
    the contact force (layout of harmonics.py).  Built once as a small SX graph (the time loop
    unrolled for ``periods`` periods); map it over the contacts, never unroll the whole model.
    ``eps=None`` gives the exact law, ``eps > 0`` the smoothed-regularised one
    (:func:`casadi_hbm.laws.aft_function` of the Jenkins law).
    """
    return aft_function(Jenkins(eps), layout, periods)


def jenkins_kernel(layout: HarmonicLayout, eps: float | None = None, periods: int = 2) -> ca.Function:
    """Fast per-contact AFT function ``(F, dF_dr) = jenkins_fj(r, q)``, q = (kx, mu, n0, a0, phase).

    The same discrete map as :func:`jenkins_aft`, with its exact derivative carried along the
    march in tangent (forward) form: with ``m_n = df_n/dft_n`` (1 in stick, 0 in slip and
    separation; the smooth clip's slope for eps > 0, obtained by CasADi from the step),
    ``g_n = m_n*(g_{n-1} + kx*dE_n)`` is the row ``df_n/dr`` (dE_n the increment of the inverse
    DFT rows), and ``dF/dr = P G``.  That costs ~2*(2Nh+1) operations per sample, where
    differentiating the unrolled graph of :func:`jenkins_aft` costs ~10x more; the two agree to
    rounding (tested).  (:func:`casadi_hbm.laws.kernel_function` of the Jenkins law.)
    """
    return kernel_function(Jenkins(eps), layout, periods)


def jenkins_march(layout: HarmonicLayout, eps: float | None = None, periods: int = 2):
    """The time march of the Jenkins law with its tangent, as one unrolled SX function
    ``(f, G) = jenkins_march(dr, w, q)``: ``dr`` (periods*Nt+1) the increments r_n - r_{n-1} in
    march order (the first from the mean), ``w`` the slip limits in march order, ``q`` the
    parameters; outputs the force ``f`` (Nt) and ``G = df/dr`` (Nt x 2Nh+1) over the last
    period.  Returns the :class:`casadi_hbm.laws.March` (the function with its constant
    matrices ``Dm``, ``Pp`` and the sample index ``n`` of each step)."""
    return march_function(Jenkins(eps), layout, periods)


def jenkins_time(r_t, kx, mu, N_t, r_mean=None, periods=2, f0=None):
    """Steady Jenkins force samples (exact law) for relative-displacement samples ``r_t``
    ((Ns,) or (Ns, nc)) over one period and normal-load samples ``N_t`` (broadcastable): the
    law's step marched ``periods`` times around the loop from the slider at ``r_mean`` (default
    the mean of ``r_t``) or from the force ``f0``; returns the last period
    (:func:`casadi_hbm.laws.reference_march`, the same arithmetic as the residual)."""
    law = Jenkins()
    r_t = np.asarray(r_t, dtype=float)
    N_t = np.broadcast_to(np.asarray(N_t, dtype=float), r_t.shape)
    a = slip_limit(np.asarray(mu, dtype=float), N_t)
    zero = np.zeros(1 if r_t.ndim == 1 else r_t.shape[1])
    q = (kx, mu, zero, zero, zero)          # n0, a0, phase enter through the loads a only
    return reference_march(law, r_t, q, a, periods=periods, r_mean=r_mean, f0=f0)
