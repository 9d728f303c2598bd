"""Friction contacts with a normal coordinate: the 2D contact (one tangential and one normal
relative coordinate) and the 3D contact (two tangential, one normal), each one
:class:`~casadi_hbm.ContactLaw` (laws.py) registered by name.

Coordinates (``Contact.b`` has one row per coordinate): the tangential displacements ``u`` (2D)
or ``(u1, u2)`` (3D) and the normal approach ``v`` (v > 0 presses the surfaces together).  Per
time sample n of the AFT grid (theta_n = 2 pi n / Nt), with the per-sample load (Eq. 19,
:func:`~casadi_hbm.laws.normal_load`, the paper's prescribed part)

    w_n  = n0 + a0 cos(theta_n + phase)
    N_n  = max(w_n + kn (v_n - g0), 0)                        normal force (N = 0: open)
    t_n  = ft_{n-1} + kt (u_n - u_{n-1})                      tangential trial (stick)
    ft_n = t_n                         if |t_n| <= mu N_n      stick
         = mu N_n t_n / |t_n|          otherwise               slip (2D: sign(t_n) mu N_n)

``|t|`` is the absolute value (2D) or the Euclidean norm of the tangential vector (3D: the
isotropic Coulomb limit by radial return).  Separation (N = 0) gives zero forces; the slider
then sits where the surfaces are and re-sticks from there when the contact closes.  The state
is the forces ``(ft, fn)`` / ``(ft1, ft2, fn)``; each opposes its coordinate (stick: ft = +kt
u, fn = +kn v) and enters the residual as ``+B^T F``.

The paper's prescribed load is the special case ``kn = 0``: N_n = max(w_n, 0), and the
tangential force is the Jenkins law's (casadi_hbm.Jenkins with kx = kt) to the bit.  An initial
gap ``g0`` (with ``n0 = 0``) is the contact of ``N = max(kn (v - g0), 0)``.

The exact step selects stick / slip by the 0/1 flag arithmetic of :func:`laws.jenkins_step`
(no data-dependent branch in the generated C); the 3D norm is ``sqrt(|t|^2 + tiny^2)`` so that
CasADi's derivatives stay finite at t = 0.  The smoothed law (``eps > 0``, for Ipopt) takes the
positive parts with :func:`laws.slip_limit` (softplus of width ``eps mu n_ref``, ``n_ref = n0 +
kn g0``) and the clip with the symmetric softplus clip of the Jenkins law (on |t| in 3D); it is
C-infinity wherever n_ref > 0 and tends to the exact law as eps -> 0.
"""
from __future__ import annotations

import casadi as ca

from .laws import ContactLaw, jenkins_step, normal_load, register_law, slip_limit

_TINY = 1e-30

_RANGES = {"kt": (0.0, None, False), "mu": (0.0, None, False), "kn": (0.0, None, False),
           "n0": (0.0, None, False), "a0": (0.0, None, False), "phase": (None, None, False),
           "g0": (0.0, None, False)}


class _NormalContact(ContactLaw):
    """What the 2D and 3D contacts share: the parameters, the load, the normal force."""

    params = ("kt", "mu", "kn", "n0", "a0", "phase", "g0")
    ranges = _RANGES
    """kt >= 0 (tangential stick stiffness, N/m), mu >= 0, kn >= 0 (normal contact stiffness,
    N/m; 0: the paper's prescribed normal load), n0 >= 0 (static preload, N), a0 >= 0 (its
    fluctuation, N; a0 > n0 lets the prescribed load open the contact), any phase (rad),
    g0 >= 0 (initial gap, m: the normal approach v must exceed g0 before kn acts)."""

    def load(self, q, theta):
        """The prescribed normal load ``n0 + a0 cos(theta + phase)`` (Eq. 19)."""
        return normal_load(q["n0"], q["a0"], q["phase"], theta)

    def bonded_stiffness(self, values):
        """The stick stiffness of each coordinate of the closed, sticking contact (the bonded
        linear start and the frequency bands, solve.coordinate_stiffnesses): kt on the
        tangential coordinates, kn on the normal one."""
        return [values["kt"]] * (self.ncoord - 1) + [values["kn"]]

    def _normal(self, v, w, q):
        """(N, mu N): the normal force and the slip limit (smoothed with eps)."""
        n_lin = w + q["kn"] * (v - q["g0"])
        n_ref = q["n0"] + q["kn"] * q["g0"]
        return (slip_limit(1.0, n_lin, self.eps, n_ref=n_ref),
                slip_limit(q["mu"], n_lin, self.eps, n_ref=n_ref))

    def _open(self, v, w, q):
        return w + q["kn"] * (v - q["g0"]) <= 0


@register_law
class Friction2D(_NormalContact):
    """2D friction contact: one tangential coordinate u (row 0 of ``b``) and the normal
    approach v (row 1), state ``(ft, fn)``; module docstring for the equations.

    Parameters ``kt, mu, kn, n0, a0, phase, g0`` (:attr:`ranges`).  With ``kn = 0`` the normal
    force is the prescribed ``max(n0 + a0 cos(theta + phase), 0)`` and the tangential force is
    the Jenkins law (Eqs. 17-19) with ``kx = kt``.
    """

    name = "friction2d"
    ncoord = 2
    nstate = 2

    def step(self, f, r, dr, w, q):
        n, a = self._normal(r[1], w, q)
        return ca.vertcat(jenkins_step(f[0], dr[0], a, q["kt"], self.eps), n)

    def status(self, f, r, dr, w, q):
        """0 stick, 1 slip, 2 open, by the exact law's criteria at this sample."""
        o = self._open(r[1], w, q)
        a = ca.fmax(q["mu"] * (w + q["kn"] * (r[1] - q["g0"])), 0)
        s = ca.fabs(f[0] + q["kt"] * dr[0]) > a
        return 2 * o + (1 - o) * s


def _radial_return(t1, t2, a, eps):
    """The tangential force vector from the trial (t1, t2) and the slip limit a (>= 0)."""
    nrm = ca.sqrt(t1 * t1 + t2 * t2 + _TINY * _TINY)      # finite derivative at t = 0
    if eps is None:
        c = nrm > a
        s = c * (a / nrm) + (1 - c)                        # a / nrm <= 1 where selected
    else:
        s = jenkins_step(nrm, 0, a, 0, eps) / nrm          # the odd smooth clip of |t|
    return t1 * s, t2 * s


@register_law
class Friction3D(_NormalContact):
    """3D friction contact: tangential coordinates u1, u2 (rows 0, 1 of ``b``) and the normal
    approach v (row 2), state ``(ft1, ft2, fn)``; isotropic Coulomb limit ``|ft| <= mu N`` by
    radial return; module docstring for the equations."""

    name = "friction3d"
    ncoord = 3
    nstate = 3
    periods = 4
    """Radial return does not erase where the march started: the direction error shrinks by a
    factor kappa^Nt per period (tests/test_contact_laws.py: 1.6e-2, 2.6e-4, 4.2e-6 rad after 2,
    3, 4 periods on a circular orbit at 1.2 mu N / kt, Nt = 256), so the residual marches 4."""

    def step(self, f, r, dr, w, q):
        n, a = self._normal(r[2], w, q)
        kt = q["kt"]
        f1, f2 = _radial_return(f[0] + kt * dr[0], f[1] + kt * dr[1], a, self.eps)
        return ca.vertcat(f1, f2, n)

    def status(self, f, r, dr, w, q):
        """0 stick, 1 slip, 2 open, by the exact law's criteria at this sample."""
        o = self._open(r[2], w, q)
        a = ca.fmax(q["mu"] * (w + q["kn"] * (r[2] - q["g0"])), 0)
        t1, t2 = f[0] + q["kt"] * dr[0], f[1] + q["kt"] * dr[1]
        s = t1 * t1 + t2 * t2 > a * a
        return 2 * o + (1 - o) * s
