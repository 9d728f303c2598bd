"""Elastic Coulomb (Jenkins) friction with a variable normal load, by AFT (Eqs. 17-19).

One contact acts on a scalar relative displacement r(t) with the normal load
``N(t) = N0 + A0*cos(w t + phase)`` (Eq. 19).  Per time sample n the law is marched as a
discrete map (stick: elastic predictor; slip: the force saturates at ``mu*N``; separation,
``N <= 0``: zero force, the slider re-sticks from where it is):

    a_n  = max(mu*N_n, 0)
    ft_n = f_{n-1} + kx*(r_n - r_{n-1})                 (stick trial, Eq. 17 first line)
    f_n  = ft_n            if |ft_n| <= a_n             (stick)
         = sign(ft_n)*a_n  otherwise                     (slip, Eq. 17 second line; a_n = 0: separation)

The contact force ``f`` is the force the contact exerts *against* r, so it enters the
equations of motion as ``-b^T f`` and the residual as ``+b^T F`` (see residual.py).

Steady loop: the march starts at sample 0 with the slider at the mean displacement
(``f_0 = clip(kx*(r_0 - R_0))``) and runs two periods; the second is kept.  A single slip event
erases the history, so the second period is exactly the periodic loop whenever the element
slips at least once; if it sticks all period, ``f = kx*(r - R_0)``, independent of where t = 0
falls.  CasADi differentiates this discrete map exactly (Eq. 18): stick carries the force
derivative over plus ``kx*(dr_n - dr_{n-1})``, slip follows ``mu*dN``, separation gives 0.

The *smoothed* variant replaces the hard clip by ``ft - sp(ft - a) + sp(-ft - a)`` with the
softplus ``sp(z) = w*log(1 + exp(z/w))`` of width ``w = eps*a`` (relative to the slip limit), and
``a`` by a smooth positive part; it is C-infinity (for Ipopt) and tends to the exact law as
eps -> 0.  (A ``mu*N*tanh(ft/(mu*N))`` per sample is *not* a regularisation: its error grows
with Nt.)
"""
from __future__ import annotations

import casadi as ca
import numpy as np

from ._validate import check_real
from .harmonics import HarmonicLayout

CONTACT_PARAMS = ("kx", "mu", "n0", "a0", "phase")
"""Order of the per-contact parameters of the contact functions."""

_TINY = 1e-30


def _softplus(z, w):
    # Stable form of w*log(1 + exp(z/w)); analytically smooth, derivative 0.5 at z = 0.
    return ca.fmax(z, 0) + w * ca.log1p(ca.exp(-ca.fabs(z) / w))


def jenkins_step(f, dr, a, kx, eps=None):
    """One sample of the Jenkins map: new force from the previous force ``f``, the increment
    ``dr`` of relative displacement and the slip limit ``a`` (exact if eps is None)."""
    ft = f + kx * dr
    if eps is None:
        # select by arithmetic on the 0/1 slip flag, not if_else: the generated C then has no
        # data-dependent branch (mispredicted branches made the march 2x slower on contacts
        # that change from call to call, benchmarks/bench.py); exact, since c is 0 or 1
        c = ca.fabs(ft) > a
        return c * (ca.sign(ft) * a) + (1 - c) * ft
    w = eps * a + _TINY
    return ft - _softplus(ft - a, w) + _softplus(-ft - a, w)


def slip_limit(mu, N, eps=None, n_ref=1.0):
    """max(mu*N, 0), or a smooth positive part of width eps*mu*n_ref."""
    if eps is None:
        return ca.fmax(mu * N, 0)
    w = eps * ca.fabs(mu * n_ref) + _TINY
    return _softplus(mu * N, w)


def jenkins_aft(layout: HarmonicLayout, eps: float | None = None, periods: int = 2) -> ca.Function:
    """The per-contact AFT function ``F = jenkins(r, kx, mu, n0, a0, phase)``.

    ``r`` and ``F`` are the 2Nh+1 harmonic coefficients of the relative displacement and of
    the contact force (layout of harmonics.py).  Built once as a small SX graph (the time loop
    unrolled for ``periods`` periods); map it over the contacts, never unroll the whole model.
    ``eps=None`` gives the exact law, ``eps > 0`` the smoothed-regularised one.
    """
    if eps is not None:
        eps = check_real("eps", eps, lo=0, lo_open=True, hi=1.0)
    if periods < 2:
        raise ValueError(f"periods = {periods} is out of range; allowed [2, inf) "
                         "(one period leaves the transient in the loop)")
    nt = layout.nt
    r = ca.SX.sym("r", layout.ncoef)
    kx, mu, n0, a0, phase = (ca.SX.sym(n) for n in CONTACT_PARAMS)
    E = ca.DM(layout.idft)
    P = ca.DM(layout.dft)
    rt = ca.mtimes(E, r)                                 # r(theta_n)
    th = layout.theta
    N = [n0 + a0 * ca.cos(th[n] + phase) for n in range(nt)]
    a = [slip_limit(mu, N[n], eps, n_ref=n0) for n in range(nt)]
    f = jenkins_step(0, rt[0] - r[0], a[0], kx, eps)     # slider starts at the mean, X0
    out = [None] * nt
    for k in range(1, periods * nt + 1):
        n = k % nt
        f = jenkins_step(f, rt[n] - rt[n - 1], a[n], kx, eps)
        if k > (periods - 1) * nt:
            out[n] = f
    ft = ca.vertcat(*out)
    F = ca.mtimes(P, ft)
    name = "jenkins" if eps is None else "jenkins_smooth"
    return ca.Function(name, [r, kx, mu, n0, a0, phase], [F],
                       ["r", *CONTACT_PARAMS], ["F"])


def jenkins_time(r_t, kx, mu, N_t, r_mean=None, periods=2):
    """Numpy reference of the exact law: steady force samples for relative-displacement
    samples ``r_t`` and normal-load samples ``N_t`` over one period (same map as the CasADi
    graph).  Used for records (hysteresis loops) and as an independent check."""
    r_t = np.asarray(r_t, dtype=float)
    N_t = np.broadcast_to(np.asarray(N_t, dtype=float), r_t.shape)
    nt = r_t.size
    a = np.maximum(mu * N_t, 0.0)
    r0 = r_t.mean() if r_mean is None else r_mean
    ft = kx * (r_t[0] - r0)
    f = np.sign(ft) * a[0] if abs(ft) > a[0] else ft
    out = np.empty(nt)
    for k in range(1, periods * nt + 1):
        n = k % nt
        ft = f + kx * (r_t[n] - r_t[n - 1])
        f = np.sign(ft) * a[n] if abs(ft) > a[n] else ft
        if k > (periods - 1) * nt:
            out[n] = f
    return out


def jenkins_kernel(layout: HarmonicLayout, eps: float | None = None, periods: int = 2) -> ca.Function:
    """Fast per-contact AFT function ``(F, dF_dr) = jenkins_fj(r, q)``, q = (kx, mu, n0, a0, phase).

    The same discrete map as :func:`jenkins_aft`, with its exact derivative carried along the
    march in tangent (forward) form: with ``m_n = df_n/dft_n`` (1 in stick, 0 in slip and
    separation; the smooth clip's slope for eps > 0, obtained by CasADi from the step),
    ``g_n = m_n*(g_{n-1} + kx*dE_n)`` is the row ``df_n/dr`` (dE_n the increment of the inverse
    DFT rows), and ``dF/dr = P G``.  That costs ~2*(2Nh+1) operations per sample, where
    differentiating the unrolled graph of :func:`jenkins_aft` costs ~10x more; the two agree to
    rounding (tested).  The time loop is an unrolled SX function (compact, compiles in seconds
    at -O1); the transforms are MX products with constant matrices.
    """
    if eps is not None:
        eps = check_real("eps", eps, lo=0, lo_open=True, hi=1.0)
    if periods < 2:
        raise ValueError(f"periods = {periods} is out of range; allowed [2, inf)")
    march, Dm, Pp, n = jenkins_march(layout, eps, periods)
    nc = layout.ncoef
    r = ca.MX.sym("r", nc)
    q = ca.MX.sym("q", len(CONTACT_PARAMS))
    kx, mu, n0, a0, ph = ca.vertsplit(q)
    N = n0 + a0 * (ca.DM(np.cos(layout.theta)) * ca.cos(ph) - ca.DM(np.sin(layout.theta)) * ca.sin(ph))
    lim = slip_limit(mu, N, eps, n_ref=n0)
    Fs, Gs = march(kx * ca.mtimes(ca.DM(Dm), r), lim[n.tolist()], kx)
    name = "jenkins_fj" if eps is None else "jenkins_smooth_fj"
    return ca.Function(name, [r, q], [ca.mtimes(ca.DM(Pp), Fs), ca.mtimes(ca.DM(Pp), Gs)],
                       ["r", "q"], ["F", "dF_dr"])


def jenkins_march(layout: HarmonicLayout, eps: float | None = None, periods: int = 2):
    """The time march of the Jenkins law with its tangent, as one unrolled SX function
    ``(f, G) = jenkins_march(dr, a, kx)``: ``dr`` (periods*Nt+1) the increments kx*(r_n - r_{n-1})
    in march order (the first from the mean), ``a`` the slip limits in march order; outputs the
    force ``f`` (Nt) and ``G = df/dr`` (Nt x 2Nh+1) over the last period.  Also returns the
    constant matrices ``Dm`` (increments of the inverse DFT, so dr = kx*Dm@r), ``Pp`` (the DFT of
    the last period in march order, F = Pp@f, dF/dr = Pp@G) and the sample index ``n`` of each
    step."""
    if eps is not None:
        eps = check_real("eps", eps, lo=0, lo_open=True, hi=1.0)
    if periods < 2:
        raise ValueError(f"periods = {periods} is out of range; allowed [2, inf)")
    nt, nc = layout.nt, layout.ncoef
    nsteps = periods * nt + 1
    E = layout.idft
    n = np.arange(nsteps) % nt
    Dm = np.empty((nsteps, nc))
    Dm[0] = E[0]
    Dm[0, 0] -= 1.0                      # step 0 starts the slider at the mean X0
    Dm[1:] = E[n[1:]] - E[(n[1:] - 1) % nt]
    Pp = layout.dft[:, n[-nt:]]
    ft_s, a_s, kx_s = ca.SX.sym("ft"), ca.SX.sym("a"), ca.SX.sym("kx")
    fn = jenkins_step(ft_s, 0, a_s, kx_s, eps)          # clip(ft, a)
    clip = ca.Function("jenkins_clip", [ft_s, a_s], [fn, ca.jacobian(fn, ft_s)])
    dr = ca.SX.sym("dr", nsteps)
    a = ca.SX.sym("a", nsteps)
    kx = ca.SX.sym("kx")
    f = ca.SX(0)
    g = ca.SX.zeros(1, nc)
    F_rows, G_rows = [], []
    for k in range(nsteps):
        f, m = clip(f + dr[k], a[k])
        g = m * (g + kx * ca.DM(Dm[k:k + 1, :]))
        if k >= nsteps - nt:
            F_rows.append(f)
            G_rows.append(g)
    name = "jenkins_march" if eps is None else "jenkins_smooth_march"
    march = ca.Function(name, [dr, a, kx], [ca.vertcat(*F_rows), ca.vertcat(*G_rows)],
                        ["dr", "a", "kx"], ["f", "G"])
    return march, Dm, Pp, n
