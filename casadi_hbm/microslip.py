"""Contact laws of a clearance and of micro-slip: the unilateral gap spring and the discretised
Iwan element (the 4-parameter model of Segalman), each one :class:`~casadi_hbm.ContactLaw`
registered by name (casadi_hbm.laws generates everything the package evaluates from their
steps).

**Unilateral gap spring** (:class:`Unilateral`, ``law="unilateral"``, one coordinate, no
memory): a spring of stiffness ``kn`` that acts once the relative displacement ``r`` closes the
gap,

    f = kn (r - gap)   if r > gap   (closed, status 0)
      = 0              otherwise    (open, status 2)

(``gap < 0``: an interference, the spring is compressed at r = 0).  The force opposes r (it
enters the residual as ``+b^T F`` as every law's).  Smoothed (``eps > 0``): the positive part
of ``kn (r - gap)`` by the package's softplus (:func:`casadi_hbm.laws.slip_limit`) of width
``eps kn |gap|``, C-infinity and tending to the exact law as eps -> 0; with ``gap = 0`` the law
has no length to smooth with and the smoothed law is the exact one.

**Iwan element** (:class:`Iwan4`, ``law="iwan4"`` with M = :data:`IWAN4_M` sliders,
:func:`iwan4_law` for another M; one coordinate, 1 + M states): M Jenkins sliders in parallel,
slider i of stiffness ``k_i`` and slip force ``phi_i``, all under the same displacement r.
Segalman's 4-parameter model (D. J. Segalman, "A four-parameter Iwan model for lap-type
joints", J. Appl. Mech. 72 (2005) 752-760) writes the joint force as a continuum of unit
stiffness sliders with slip displacements phi distributed by the density

    rho(phi) = R phi^chi (H(phi) - H(phi - phi_max)) + S delta(phi - phi_max),   -1 < chi <= 0

and parametrises it by the macro-slip force ``F_S = int phi rho``, the joint stiffness
``K_T = int rho``, the exponent ``chi`` and ``beta = S / (R phi_max^(chi+1)/(chi+1))`` (the
ratio of the delta's stiffness to the power law's), so that, with ``theta = (chi+1)/(chi+2)``,

    phi_max = F_S (1 + beta) / (K_T (beta + theta)),   K_c = K_T / (1 + beta),   S = beta K_c,

``K_c = R phi_max^(chi+1)/(chi+1)`` the stiffness of the power-law part.  Its closed forms
(:func:`iwan4_backbone`, :func:`iwan4_dissipation`): the initial loading curve
``F(u) = K_T u - K_c phi_max (u/phi_max)^(chi+2)/(chi+2)`` for ``0 <= u < phi_max`` and
``F_S`` beyond; the energy dissipated per cycle of an imposed ``u = a cos(wt)``,
``D = 4 K_c (chi+1) phi_max^2 (a/phi_max)^(chi+3) / ((chi+2)(chi+3))`` in micro-slip
(``a <= phi_max``: the power law ``a^(chi+3)``) and
``4 K_c (chi+1) phi_max (a/(chi+2) - phi_max/(chi+3)) + 4 S phi_max (a - phi_max)`` in macro-slip.

The discretisation (:func:`iwan4_sliders`): M - 1 sliders of *equal stiffness* ``K_c/(M-1)``
share the power-law part and one slider (``k_M = S``, ``phi_M = S phi_max``) is the delta.  In
the variable ``s = (phi/phi_max)^(chi+1)`` the power-law density is uniform; slider j
(j = 1..M-1) takes the interval ``s_{j-1} <= s <= s_j``, ``s_j = j/(M-1)``, with its stiffness
and its slip force equal to the interval's (``int rho`` and ``int phi rho``):

    k_j = K_c/(M-1),   phi_j = theta K_c phi_max (s_j^p - s_{j-1}^p),   p = (chi+2)/(chi+1).

So ``sum k_i = K_T`` and ``sum phi_i = F_S`` for every M (the initial stiffness and the
macro-slip force are exact), and the sliders crowd towards small slip displacements, where the
micro-slip dissipation lives: the weakest slips at ``delta_1 = theta phi_max (M-1)^(-1/(chi+1))``
(``phi_max/(3 (M-1)^2)`` for chi = -0.5); below it the discretised element is linear and
dissipates nothing.  Measured (tests/test_microslip.py, chi = -0.5, beta = 0.2): the backbone's
error relative to F_S falls as 1/M^2 (4.6e-4 at M = 32, 2.8e-5 at M = 128), its relative error,
largest just above delta_1, as 1/M (1.0e-2, 2.5e-3); the dissipation per cycle is within
0.7 % of the closed form for ``a >= 0.1 phi_max`` at M = 32 and within 0.04 % at M = 128
(5 % down to ``a = 10^-3 phi_max``).

The state is ``z = (f, f_1, ..., f_M)``: the contact force ``f = sum f_i`` first (as every
law's state), then the slider forces.  Per sample each slider takes the step of
:func:`casadi_hbm.laws.jenkins_step` (the elastic predictor ``f_i + k_i dr`` clipped to
``+-phi_i`` by the 0/1 slip flag's arithmetic: no data-dependent branch in the generated C),
the smoothed one with ``eps > 0`` (softplus of width ``eps phi_i``).  The march starts from
``z = 0`` (every slider unloaded) at the mean displacement.  Status: 0 when every slider
sticks, 1 when at least one slips (partial slip, the micro-slip regime, up to macro-slip when
all do).

In micro-slip the steady state has a memory: a slider that never slips keeps the force it was
left with by the transient, so the periodic response is not unique.  The march (and so the
HBM) takes every slider unloaded at the mean displacement; a time integration from rest locks
other forces in (0.7 % on the amplitude of tests/test_microslip.py's oscillator at 0.5
phi_max), while in macro-slip, where every slider slips each cycle, the history is erased.

M sets the size of the state, so it is a property of the law class, not a per-contact
parameter: ``iwan4_law(M)`` returns the registered subclass with M sliders (named
``"iwan4_m<M>"``; ``iwan4_law(IWAN4_M)`` is :class:`Iwan4`).  Call it in every process that
builds a system with that name (as for any law registered outside the package).  A subclass of
:class:`Iwan4` that sets ``M`` (and its own ``name``) gets the state size ``1 + M`` by itself.
"""
from __future__ import annotations

from functools import lru_cache

import casadi as ca
import numpy as np

from ._validate import check_int
from .laws import ContactLaw, jenkins_step, register_law, register_law_family, slip_limit

IWAN4_M = 32
"""The number of sliders of the registered ``"iwan4"`` law (:class:`Iwan4`)."""

IWAN4_M_MAX = 2000
"""The largest number of sliders :func:`iwan4_law` builds (the state has 1 + M entries)."""

_CASADI = (ca.SX, ca.MX, ca.DM)


def _symbolic(*xs) -> bool:
    return any(isinstance(x, _CASADI) for x in xs)


# -- the unilateral gap spring -------------------------------------------------------------------
@register_law
class Unilateral(ContactLaw):
    """The unilateral gap spring (module docstring): ``f = kn max(r - gap, 0)``; status 0
    closed, 2 open.  ``eps > 0``: the smooth positive part of width ``eps kn |gap|``."""

    name = "unilateral"
    params = ("kn", "gap")
    ranges = {"kn": (0.0, None, False), "gap": (None, None, False)}
    """kn >= 0 (N/m), any gap (m; < 0: an interference, the spring is compressed at r = 0)."""
    ncoord = 1
    nstate = 1

    def step(self, f, r, dr, w, q):
        return slip_limit(q["kn"], r - q["gap"], self.eps, n_ref=q["gap"])

    def bonded_stiffness(self, values):
        """``kn``: the closed stop, the stiff linear limit (the bonded linear start and the
        frequency bands, solve.coordinate_stiffnesses; the free limit is the open stop)."""
        return values["kn"]

    def status(self, f, r, dr, w, q):
        """0 (closed, the spring acts) if ``r > gap``, else 2 (open)."""
        return 2 * (r <= q["gap"])


# -- the 4-parameter Iwan model: its distribution, closed forms and sliders ------------------------
def iwan4_distribution(fs, kt, chi, beta):
    """``(phi_max, K_c, S)`` of Segalman's density (module docstring) from the parameters
    ``F_S, K_T, chi, beta``: the largest slip displacement, the stiffness of the power-law
    part (``R phi_max^(chi+1)/(chi+1)``, so ``R = K_c (chi+1)/phi_max^(chi+1)``) and the
    delta's stiffness.  numpy or CasADi arguments."""
    theta = (chi + 1) / (chi + 2)
    phi_max = fs * (1 + beta) / (kt * (beta + theta))
    kc = kt / (1 + beta)
    return phi_max, kc, beta * kc


def iwan4_backbone(fs, kt, chi, beta, u):
    """The initial loading curve of the continuous 4-parameter model (numpy): the force after
    a monotonic displacement from 0 to ``u`` (odd in u), ``K_T u - K_c phi_max
    (u/phi_max)^(chi+2)/(chi+2)`` up to ``phi_max``, ``F_S`` beyond."""
    phi_max, kc, _ = iwan4_distribution(fs, kt, chi, beta)
    u = np.asarray(u, dtype=float)
    x = np.minimum(np.abs(u), phi_max)
    f = kt * x - kc * phi_max * (x / phi_max) ** (chi + 2) / (chi + 2)
    return np.sign(u) * f


def iwan4_dissipation(fs, kt, chi, beta, a):
    """The energy dissipated per cycle by the continuous 4-parameter model under an imposed
    displacement of amplitude ``a >= 0`` (numpy): ``4 int_0^a phi (a - phi) rho(phi) dphi``, the
    power law ``4 K_c (chi+1) phi_max^2 (a/phi_max)^(chi+3)/((chi+2)(chi+3))`` up to
    ``phi_max`` (micro-slip) and ``4 K_c (chi+1) phi_max (a/(chi+2) - phi_max/(chi+3)) +
    4 S phi_max (a - phi_max)`` beyond (macro-slip)."""
    phi_max, kc, s = iwan4_distribution(fs, kt, chi, beta)
    a = np.asarray(a, dtype=float)
    c = 4 * kc * (chi + 1)
    micro = c * phi_max ** 2 * (np.minimum(a, phi_max) / phi_max) ** (chi + 3) / (
        (chi + 2) * (chi + 3))
    macro = (c * phi_max * (a / (chi + 2) - phi_max / (chi + 3))
             + 4 * s * phi_max * (a - phi_max))
    return np.where(a <= phi_max, micro, macro)


def iwan4_sliders(fs, kt, chi, beta, M: int):
    """The M sliders of the discretised model (module docstring): ``(k, phi)``, their
    stiffnesses and slip forces (numpy arrays (M,) for numbers, lists of M expressions for
    CasADi arguments); ``sum k = K_T`` and ``sum phi = F_S`` exactly."""
    M = check_int("M", M, lo=2, hi=IWAN4_M_MAX)
    sym = _symbolic(fs, kt, chi, beta)
    exp = ca.exp if sym else np.exp
    phi_max, kc, s = iwan4_distribution(fs, kt, chi, beta)
    fc = (chi + 1) / (chi + 2) * kc * phi_max          # int phi rho over the power-law part
    p = (chi + 2) / (chi + 1)
    # s_j^p = exp(p log s_j) with log s_j a number: one exp per slider, no pow(0, p) (whose
    # derivative in chi is 0 * log 0 = NaN) -- s_0 = 0 contributes the literal 0
    sp = [0] + [exp(p * np.log(j / (M - 1))) for j in range(1, M - 1)] + [1]
    k = [kc / (M - 1)] * (M - 1) + [s]
    phi = [fc * (sp[j] - sp[j - 1]) for j in range(1, M)] + [s * phi_max]
    if sym:
        return k, phi
    return (np.array([np.broadcast_to(x, np.shape(fs)) for x in k], dtype=float),
            np.array([np.broadcast_to(x, np.shape(fs)) for x in phi], dtype=float))


# -- the Iwan law --------------------------------------------------------------------------------
@register_law
class Iwan4(ContactLaw):
    """The discretised 4-parameter Iwan element with :attr:`M` sliders (module docstring):
    state ``(f, f_1, ..., f_M)``, each slider the Jenkins step; status 0 all stick, 1 at least
    one slips.  ``eps > 0``: each slider's smoothed step (width ``eps phi_i``)."""

    name = "iwan4"
    params = ("fs", "kt", "chi", "beta")
    ranges = {"fs": (0.0, None, True), "kt": (0.0, None, True), "chi": (-1.0, 0.0, True),
              "beta": (0.0, None, False)}
    """F_S > 0 (N, the macro-slip force), K_T > 0 (N/m, the stiffness before any slip),
    -1 < chi <= 0 (the exponent: the micro-slip dissipation grows as a^(chi+3)), beta >= 0 (the
    delta's share; beta = 0: no delta, the joint's stiffness falls to 0 at phi_max)."""
    M = IWAN4_M
    """The number of sliders (a property of the class: it sets the state size)."""
    ncoord = 1
    nstate = 1 + IWAN4_M

    def __init_subclass__(cls, **kw):
        # a subclass that sets M gets the matching state size (and M is checked)
        super().__init_subclass__(**kw)
        cls.M = check_int(f"{cls.__name__}.M", cls.M, lo=2, hi=IWAN4_M_MAX)
        cls.nstate = 1 + cls.M

    def bonded_stiffness(self, values):
        """``K_T``: every slider stuck (the bonded linear start and the frequency bands,
        solve.coordinate_stiffnesses)."""
        return values["kt"]

    def sliders(self, q):
        """``(k, phi)`` of the M sliders for the parameters ``q`` (:func:`iwan4_sliders`)."""
        return iwan4_sliders(q["fs"], q["kt"], q["chi"], q["beta"], self.M)

    def step(self, f, r, dr, w, q):
        k, phi = self.sliders(q)
        fi = [jenkins_step(f[1 + i], dr, phi[i], k[i], self.eps) for i in range(self.M)]
        total = fi[0]
        for x in fi[1:]:
            total = total + x
        return ca.vertcat(total, *fi)

    def status(self, f, r, dr, w, q):
        """0 if every slider's elastic trial stays within its slip force, else 1."""
        k, phi = self.sliders(q)
        slip = [ca.fabs(f[1 + i] + k[i] * dr) > phi[i] for i in range(self.M)]
        out = slip[0]
        for c in slip[1:]:
            out = ca.fmax(out, c)
        return out


@lru_cache(maxsize=None)
def iwan4_law(M: int) -> type:
    """The registered 4-parameter Iwan law with ``M`` sliders (2 <= M <= :data:`IWAN4_M_MAX`):
    :class:`Iwan4` for ``M = IWAN4_M``, otherwise its subclass named ``"iwan4_m<M>"`` (use
    ``Contact(law=iwan4_law(M).name, ...)``); the same class on every call."""
    M = check_int("M", M, lo=2, hi=IWAN4_M_MAX)
    if M == Iwan4.M:
        return Iwan4
    cls = type(f"Iwan4_M{M}", (Iwan4,), {
        "name": f"iwan4_m{M}", "M": M, "__module__": __name__,
        "__qualname__": f"Iwan4_M{M}",
        "__doc__": f"The discretised 4-parameter Iwan element with {M} sliders (Iwan4)."})
    return register_law(cls)


def _iwan4_family(suffix: str):
    """``"iwan4_m<M>"`` made on demand (laws.register_law_family); ``iwan4_m<IWAN4_M>`` is the
    default ``"iwan4"``."""
    if not suffix.isdigit() or suffix != str(int(suffix)):
        raise ValueError(f"law = 'iwan4_m{suffix}': M must be written as a plain integer, "
                         "e.g. 'iwan4_m8'")
    return iwan4_law(int(suffix))


register_law_family("iwan4_m", _iwan4_family)
