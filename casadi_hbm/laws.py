"""Contact laws, each written once: one class per law (its parameters and its per-sample CasADi
step), registered by name; everything the package evaluates is generated from that step.

A contact acts on a scalar relative displacement ``r(t) = b . x(t)``.  Its law is a discrete
map per time sample n of the AFT grid (theta_n = 2 pi n / Nt):

    w_n = law.load(q, theta_n)                   known before the march (parameters and phase)
    f_n = law.step(f_{n-1}, r_n, r_n - r_{n-1}, w_n, q)

with ``q`` the contact's parameters (``law.params``).  The force ``f`` opposes r: it enters the
equations of motion as ``-b^T f`` and the residual as ``+b^T F`` (residual.py).  The march
starts at sample 0 from ``f = 0`` with the previous displacement at the mean ``R_0`` (for the
Jenkins law: the slider at the mean displacement) and runs ``periods`` periods; the last one
is kept (docs/model.md).

From this one definition (:class:`ContactLaw`) the package derives

- :func:`aft_function` -- ``F = law_aft(r, *params)``: the harmonics F of the force from the
  harmonics r, the time loop unrolled as one small SX graph (differentiable to any order:
  dR/dp, Ipopt, the ``jacobian="ad"`` reference);
- :func:`march_function` -- the march with its exact tangent ``df_n/dr`` carried forward
  (``g_n = df_n/df_{n-1} g_{n-1} + df_n/d(dr_n) dE_n + df_n/dr_n E_n``, the partial derivatives
  are CasADi's derivatives of the step), a small step block iterated by ``mapaccum`` with the
  rows dE_n, E_n as data: the fast numeric path of the residual (CasADi's VM or generated C
  that compiles in about a second at any Nh and Nt, mapped over the contacts);
- :func:`kernel_function` -- ``(F, dF/dr) = law_fj(r, q)``: that march between the transforms,
  as one CasADi function (the ``f_RJ`` graph);
- :func:`reference_march` -- force samples for prescribed displacement samples (numpy in,
  numpy out): the step as a ``casadi.Function`` accumulated over the samples (``mapaccum``), so
  the records, the time integration's seed and the tests use the same arithmetic as the
  residual (equal to the bit, tested).

Adding a law means writing one subclass and registering it (:func:`register_law`); the docs
page "Contact laws" shows it with a small example.  The normal load of Eq. 19
(:func:`normal_load`), the slip limit (:func:`slip_limit`) and the cubic spring
(:func:`cubic_force`) are written here once, for numpy and CasADi arguments alike.
"""
from __future__ import annotations

import keyword
from functools import lru_cache

import casadi as ca
import numpy as np

from ._validate import check_real
from .harmonics import HarmonicLayout

_TINY = 1e-30
_CASADI = (ca.SX, ca.MX, ca.DM)


def _symbolic(*xs) -> bool:
    return any(isinstance(x, _CASADI) for x in xs)


# -- the element laws shared by several places ---------------------------------------------------
def normal_load(n0, a0, phase, theta):
    """The normal load ``N(theta) = n0 + a0 cos(theta + phase)`` (Eq. 19, theta = w t), for
    numpy arrays (broadcast as numpy does) or CasADi expressions (a numpy ``theta`` becomes a
    DM column)."""
    if _symbolic(n0, a0, phase, theta):
        if isinstance(theta, np.ndarray):
            theta = ca.DM(theta.ravel())
        return n0 + a0 * ca.cos(theta + phase)
    return n0 + a0 * np.cos(theta + phase)


def _softplus(z, w):
    # Stable form of w*log(1 + exp(z/w)); analytically smooth, derivative 0.5 at z = 0.
    if _symbolic(z, w):
        return ca.fmax(z, 0) + w * ca.log1p(ca.exp(-ca.fabs(z) / w))
    return np.maximum(z, 0.0) + w * np.log1p(np.exp(-np.abs(z) / w))


def slip_limit(mu, N, eps=None, n_ref=1.0):
    """The slip limit ``max(mu N, 0)`` (N <= 0: separation), or with ``eps`` a smooth positive
    part of width ``eps mu n_ref``; numpy or CasADi arguments."""
    if eps is None:
        return ca.fmax(mu * N, 0) if _symbolic(mu, N) else np.maximum(mu * N, 0.0)
    w = eps * (ca.fabs(mu * n_ref) if _symbolic(mu, n_ref) else np.abs(mu * n_ref)) + _TINY
    return _softplus(mu * N, w)


def jenkins_step(f, dr, a, kx, eps=None):
    """One sample of the Jenkins map: new force from the previous force ``f``, the increment
    ``dr`` of relative displacement and the slip limit ``a`` (exact if eps is None; CasADi)."""
    ft = f + kx * dr
    if eps is None:
        # select by arithmetic on the 0/1 slip flag, not if_else: the generated C then has no
        # data-dependent branch (mispredicted branches made the march 2x slower on contacts
        # that change from call to call, benchmarks/bench.py); exact, since c is 0 or 1
        c = ca.fabs(ft) > a
        return c * (ca.sign(ft) * a) + (1 - c) * ft
    w = eps * a + _TINY
    return ft - _softplus(ft - a, w) + _softplus(-ft - a, w)


def cubic_force(k3, r):
    """The cubic (Duffing) spring force ``k3 r^3`` (numpy or CasADi)."""
    return k3 * r ** 3


def cubic_stiffness(k3, r):
    """Its derivative ``d(k3 r^3)/dr = 3 k3 r^2`` (tested against CasADi's derivative of
    :func:`cubic_force`)."""
    return 3 * k3 * r ** 2


# -- the law class and its registry ----------------------------------------------------------------
class ContactLaw:
    """One contact law: its parameters and its per-sample step (module docstring).

    Subclass it, set ``name`` (the registry name, e.g. ``Contact(..., law=name)``), ``params``
    (the names of its per-contact parameters, each a number or a system parameter name in the
    :class:`~casadi_hbm.Contact`) and optionally ``ranges``, and write :meth:`step` (and
    :meth:`load` if the law needs a per-sample quantity known before the march).  Both receive
    CasADi SX or MX symbols; ``q`` maps each parameter name to its symbol.  ``eps`` (None: the
    exact law) is the width of the law's smoothing, for a law that has one (Ipopt needs C^2
    functions); a law without kinks ignores it.
    """

    name: str = ""
    """The registry name."""
    params: tuple = ()
    """Names of the per-contact parameters, in the order of the parameter vector q."""
    ranges: dict = {}
    """``name -> (lo, hi, lo_open)``: the allowed values of a parameter (None: unbounded)."""
    ncoord: int = 1
    """d: the relative coordinates the law acts on (the rows of its contact's ``b``, (d, ndof);
    e.g. one tangential and one normal for a 2D friction contact)."""
    nstate: int | None = None
    """s >= d: the size of the law's state z (None: d).  ``z[:d]`` are the forces on the d
    coordinates; ``z[d:]`` internal states the law carries from sample to sample (e.g. the
    forces of an Iwan element's sliders)."""
    periods: int = 2
    """The march periods the law needs for the kept last period to be its periodic loop: 2 for
    a law whose slip erases its history (the Jenkins law: one slip event and the second period
    is the loop); more for a law whose start fades only geometrically (the 3D radial return).
    A residual marches ``max(periods)`` of its laws unless told otherwise."""

    def __init__(self, eps: float | None = None):
        if eps is not None:
            eps = check_real("eps", eps, lo=0, lo_open=True, hi=1.0)
        self.eps = eps

    def load(self, q, theta):
        """Per-sample quantity w_n at the phase theta (depends on the parameters only; e.g. the
        slip limit).  Default 0 (the law needs none)."""
        return 0 * theta

    def step(self, f, r, dr, w, q):
        """The force at this sample from the previous force ``f``, the displacement ``r``, its
        increment ``dr`` since the previous sample and the sample's ``w``.

        For a law with one coordinate and one state these are scalars; otherwise ``f`` is the
        previous state (an (s, 1) SX), ``r`` and ``dr`` are (d, 1) and ``w`` a scalar, and the
        step returns the new state ((s, 1), or a list of s scalars)."""
        raise NotImplementedError(f"{type(self).__name__} must define step(f, r, dr, w, q)")

    def status(self, f, r, dr, w, q):
        """The contact status of a sample, from the same arguments as :meth:`step` (``f`` the
        previous state): 0 stick, 1 slip, 2 open (separated).  None (the default): the law
        reports none."""
        return None

    @property
    def ns(self) -> int:
        """The state size s (:attr:`nstate`, or d)."""
        return self.ncoord if self.nstate is None else self.nstate

    @property
    def key(self) -> tuple:
        """What identifies the generated functions: the class and eps."""
        return (type(self), self.eps)

    def __eq__(self, other):
        return isinstance(other, ContactLaw) and self.key == other.key

    def __hash__(self):
        return hash(self.key)

    def __repr__(self):
        return f"{type(self).__name__}(eps={self.eps!r})"

    def check(self, pname: str, value, label: str | None = None, hint: str = "") -> float:
        """``value`` of the parameter ``pname`` checked against :attr:`ranges`; errors name
        ``label`` (default ``pname``)."""
        lo, hi, lo_open = self.ranges.get(pname, (None, None, False))
        return check_real(label or pname, value, lo=lo, hi=hi, lo_open=lo_open, hint=hint)


class Jenkins(ContactLaw):
    """Elastic Coulomb (Jenkins) friction with a variable normal load (Eqs. 17-19).

    Per sample (stick: elastic predictor; slip: the force saturates at ``mu N``; separation,
    ``N <= 0``: zero force, the slider re-sticks from where it is):

        a_n  = max(mu N_n, 0),   N_n = n0 + a0 cos(theta_n + phase)          (Eq. 19)
        ft_n = f_{n-1} + kx (r_n - r_{n-1})                 (stick trial, Eq. 17 first line)
        f_n  = ft_n            if |ft_n| <= a_n             (stick)
             = sign(ft_n) a_n  otherwise                     (slip, Eq. 17 second line)

    A single slip event erases the history, so the second period of the march is exactly the
    periodic loop whenever the element slips at least once; if it sticks all period,
    ``f = kx (r - R_0)``, independent of where t = 0 falls.  CasADi differentiates this map
    exactly (Eq. 18): stick carries the force derivative over plus ``kx (dr_n - dr_{n-1})``,
    slip follows ``mu dN``, separation gives 0.

    The *smoothed* law (``eps > 0``) replaces the hard clip by ``ft - sp(ft - a) + sp(-ft - a)``
    with the softplus ``sp(z) = w log(1 + exp(z/w))`` of width ``w = eps a`` and ``a`` by a smooth
    positive part; it is C-infinity (for Ipopt) and tends to the exact law as eps -> 0.  (A
    ``mu N tanh(ft/(mu N))`` per sample is *not* a regularisation: its error grows with Nt.)
    """

    name = "jenkins"
    params = ("kx", "mu", "n0", "a0", "phase")
    ranges = {"kx": (0.0, None, False), "mu": (0.0, None, False), "n0": (0.0, None, True),
              "a0": (0.0, None, False), "phase": (None, None, False)}
    """kx >= 0 (kx = 0: the element transmits no force, e.g. to switch a contact off), mu >= 0,
    N0 > 0 (a static load that presses the surfaces together), A0 >= 0 (A0 > N0 is allowed:
    the contact then separates for part of the period, Eq. 19), any phase."""

    def load(self, q, theta):
        """The slip limit ``max(mu N(theta), 0)`` (smoothed with eps, width relative to mu n0)."""
        return slip_limit(q["mu"], normal_load(q["n0"], q["a0"], q["phase"], theta), self.eps,
                          n_ref=q["n0"])

    def step(self, f, r, dr, w, q):
        return jenkins_step(f, dr, w, q["kx"], self.eps)

    def status(self, f, r, dr, w, q):
        """2 where the slip limit is 0 (separation), 1 where the stick trial exceeds it, else
        0 (the exact law's states, also for the smoothed law)."""
        ft = f + q["kx"] * dr
        return ca.if_else(w <= 0, 2, ca.if_else(ca.fabs(ft) > w, 1, 0))


_REGISTRY: dict[str, type] = {}


def register_law(cls):
    """Register a :class:`ContactLaw` subclass under its ``name`` (usable as a decorator;
    returns the class).  Redefining a class of the same module and name replaces it (a page
    of code run twice); another class under a taken name is an error."""
    if not (isinstance(cls, type) and issubclass(cls, ContactLaw)):
        raise ValueError("register_law takes a subclass of casadi_hbm.ContactLaw")
    name = cls.name
    if not isinstance(name, str) or not name.isidentifier():
        raise ValueError(f"{cls.__name__}.name = {name!r} must be an identifier such as "
                         "'jenkins'")
    params = tuple(cls.params)
    bad = [p for p in params if not isinstance(p, str) or not p.isidentifier()
           or keyword.iskeyword(p) or p in ("b", "law", "law_params")]
    if bad or len(set(params)) != len(params):
        raise ValueError(f"{cls.__name__}.params = {params!r} must be distinct identifiers "
                         "(not 'b', 'law' or 'law_params')")
    if cls.step is ContactLaw.step:
        raise ValueError(f"{cls.__name__} must define step(f, r, dr, w, q)")
    d, s_ = cls.ncoord, cls.nstate
    if not (isinstance(cls.periods, (int, np.integer)) and cls.periods >= 2):
        raise ValueError(f"{cls.__name__}.periods = {cls.periods!r} is out of range; allowed an "
                         "integer in [2, inf)")
    if not (isinstance(d, (int, np.integer)) and not isinstance(d, bool) and d >= 1):
        raise ValueError(f"{cls.__name__}.ncoord = {d!r} is out of range; allowed an integer "
                         "in [1, inf)")
    if s_ is not None and not (isinstance(s_, (int, np.integer)) and not isinstance(s_, bool)
                               and s_ >= d):
        raise ValueError(f"{cls.__name__}.nstate = {s_!r} is out of range; allowed None or an "
                         f"integer in [ncoord = {d}, inf)")
    old = _REGISTRY.get(name)
    if old is not None and (old.__module__, old.__qualname__) != (cls.__module__,
                                                                   cls.__qualname__):
        raise ValueError(f"a contact law named {name!r} is already registered "
                         f"({old.__module__}.{old.__qualname__})")
    cls.params = params
    _REGISTRY[name] = cls
    return cls


_FAMILIES: dict = {}


def register_law_family(prefix: str, factory):
    """Laws made on demand: an unregistered name ``prefix + suffix`` is resolved by
    ``factory(suffix)``, which registers and returns the class (or returns None: no such law).
    E.g. the Iwan element with M sliders, ``"iwan4_m<M>"`` (microslip.py), so that a process
    that only knows the name (a study worker) gets the law."""
    if not (isinstance(prefix, str) and prefix.isidentifier() and callable(factory)):
        raise ValueError("register_law_family takes an identifier prefix and a callable")
    _FAMILIES[prefix] = factory


def _from_family(name):
    """The class of ``name`` from a law family (its factory's ValueError, e.g. an M out of
    range, passes through), or None."""
    for prefix, factory in _FAMILIES.items():
        if name.startswith(prefix) and len(name) > len(prefix):
            return factory(name[len(prefix):])
    return None


def law_names() -> tuple[str, ...]:
    """The registered law names."""
    return tuple(_REGISTRY)


def get_law(name: str, eps: float | None = None) -> ContactLaw:
    """The registered law ``name`` (an instance, exact if eps is None)."""
    cls = _REGISTRY.get(name) if isinstance(name, str) else None
    if cls is None and isinstance(name, str):
        cls = _from_family(name)
    if cls is None:
        raise ValueError(f"law = {name!r} is not a registered contact law; allowed "
                         f"{sorted(_REGISTRY)} (casadi_hbm.register_law adds one)")
    return cls(eps)


register_law(Jenkins)


# -- what is generated from a law ------------------------------------------------------------------
def _check_periods(periods):
    if periods < 2:
        raise ValueError(f"periods = {periods} is out of range; allowed [2, inf) "
                         "(one period leaves the transient in the loop)")


def _symbols(law):
    """The parameters as SX scalars by name, and stacked in ``law.params`` order."""
    q = {n: ca.SX.sym(n) for n in law.params}
    return q, ca.vertcat(*[q[n] for n in law.params]) if q else ca.SX(0, 1)


def _scalar(law) -> bool:
    """One coordinate and one state: the step takes and returns scalars."""
    return law.ncoord == 1 and law.ns == 1


def _step(law, f, r, dr, w, q):
    """``law.step`` as an SX column of the state size (its shape checked)."""
    z = law.step(f, r, dr, w, q)
    if isinstance(z, (list, tuple)):
        z = ca.vertcat(*z)
    z = ca.SX(z) if not isinstance(z, ca.SX) else z
    if z.shape != (law.ns, 1):
        raise ValueError(f"{type(law).__name__}.step returned shape {z.shape}; the law's state "
                         f"has {law.ns} entries (nstate), so allowed ({law.ns}, 1)")
    return z


def _initial(law):
    """The state the march starts from: 0."""
    return 0 if _scalar(law) else ca.SX.zeros(law.ns)


def aft_function(law: ContactLaw, layout: HarmonicLayout, periods: int = 2) -> ca.Function:
    """The per-contact AFT function ``F = <name>(r, *law.params)``: ``r`` and ``F`` the 2Nh+1
    harmonic coefficients of the relative displacement and of the force, for each of the law's
    d coordinates (coordinate-major: coordinate i at ``i (2Nh+1) ...``).  Built once as a small
    SX graph (the time loop unrolled ``periods`` periods); map it over the contacts, never unroll
    the whole model."""
    _check_periods(periods)
    nt, d = layout.nt, law.ncoord
    r = ca.SX.sym("r", d * layout.ncoef)
    q, _ = _symbols(law)
    Rc = ca.reshape(r, layout.ncoef, d)                   # column i: coordinate i
    rt = ca.mtimes(ca.DM(layout.idft), Rc)                # r(theta_n), (Nt, d)
    th = layout.theta
    w = [law.load(q, th[n]) for n in range(nt)]
    # R_0 (0 if the set has no h = 0)
    r_mean = Rc[0, :].T if layout.has_mean else ca.SX.zeros(d)
    at = [rt[n, :].T for n in range(nt)]
    f = _step(law, _initial(law), at[0], at[0] - r_mean, w[0], q)      # from the mean R_0
    out = [None] * nt
    for k in range(1, periods * nt + 1):
        n = k % nt
        f = _step(law, f, at[n], at[n] - at[n - 1], w[n], q)
        if k > (periods - 1) * nt:
            out[n] = f[:d]
    F = ca.vec(ca.mtimes(ca.DM(layout.dft), ca.horzcat(*out).T))
    name = law.name if law.eps is None else f"{law.name}_smooth"
    return ca.Function(name, [r, *(q[n] for n in law.params)], [F], ["r", *law.params], ["F"])


MARCH_BLOCK = 4
"""Samples per call of the march's step block (:func:`march_function`): the block is unrolled
(its code grows with ``MARCH_BLOCK * (2Nh+1)``), the blocks are iterated by ``mapaccum`` (a
chain of calls whose length grows with log Nt).  4 measured best on a 2-core machine at Nh = 7
and 31 (benchmarks/march.py): 1 pays a call per sample, 8 and more compile slower for the same
speed."""


SERIAL_MIN = 8400
"""Coefficients x samples (``ncoef * nt``) above which the residual's engine marches a law's
contacts one by one instead of the march mapped over them (residual._ContactEngine.forces_r):
the tangent G of each is then projected while it is in cache."""

MARCH_BASE = 10
"""``mapaccum``'s "base" for the march: the chain of block calls is a tower of unrolled loops
of at most this many calls."""


class March:
    """The time march of one law with its tangent, for one layout (:func:`march_function`).

    ``function(dr, w, q[, r], *data) -> (f, G)``: ``dr`` (nsteps) the increments r_n - r_{n-1}
    in march order (the first from the mean), ``w`` (nsteps) the per-sample loads in march
    order, ``q`` the parameters, ``r`` (nsteps) the displacements in march order (an input only
    if the step depends on r itself, :attr:`uses_r`), ``data`` the constant matrices
    :attr:`data` (the tangent's rows, passed as data so that the code does not hold them);
    outputs the force ``f`` (Nt) and ``G`` ((2Nh+1) x Nt: column k is ``df_k/dr``, the
    transpose of the Jacobian) over the last period in march order.  ``function`` is an MX
    graph whose step block is iterated by ``mapaccum``: its generated C is a short chain of
    calls whatever Nh and Nt (compile it); :attr:`vm` is the same graph expanded to SX, the
    faster one on CasADi's virtual machine (the same operations in the same order: the same
    numbers to the bit).

    The constant matrices: ``Dm`` (nsteps x 2Nh+1, ``dr = Dm @ r``), ``Em`` (``r_march = Em
    @ r``), ``Pp`` (the DFT of the last period in march order: ``F = Pp @ f``, ``dF/dr = Pp @
    G.T``), and ``n`` the sample of each step."""

    def __init__(self, function, Dm, Em, Pp, n, uses_r, loads, data=(), ncoord=1):
        self.function, self.Dm, self.Em, self.Pp, self.n = function, Dm, Em, Pp, n
        self.ncoord = ncoord
        """d, the law's coordinates."""
        self.uses_r = uses_r
        self.loads = loads
        """``loads(q) -> w`` (Nt) of one contact on the AFT grid (a casadi.Function)."""
        self.data = tuple(data)
        """The data inputs of :attr:`function` (each (2Nh+1) x Nt: the increments' and the
        displacements' rows ``E_n - E_{n-1}`` and ``E_n`` of one period in march order, the
        ones the law's tangent uses)."""
        self._vm = None

    @property
    def vm(self) -> ca.Function:
        """:attr:`function` expanded to one SX graph (built on first use)."""
        if self._vm is None:
            self._vm = self.function.expand()
        return self._vm

    @property
    def n_args(self) -> int:
        """The inputs of :attr:`function` before the data (3, or 4 with ``r``)."""
        return 3 + int(self.uses_r)

    def evaluate(self, dr, w, q, r=None):
        """``(f, G)`` as numpy on :attr:`vm` (``dr``, ``r``: (nsteps,) or (nsteps, d)): for
        one coordinate f (Nt,) and ``G = df/dr`` (Nt, 2Nh+1); for d coordinates f (Nt, d) and
        G (Nt, d, d (2Nh+1)), ``G[k, i]`` the derivative of force i at sample k by the
        coefficients of the d coordinates (coordinate-major)."""
        args = [dr, w, q] + ([r] if self.uses_r else []) + list(self.data)
        f, GT = self.vm(*args)
        f, GT = np.asarray(f), np.asarray(GT)
        if self.ncoord == 1:
            return f.ravel(), GT.T
        nt, d = f.shape
        return f, GT.T.reshape(nt, d, -1)

    def project(self, GT, ng: int = 1) -> np.ndarray:
        """``dF/dr`` ((ng,) d (2Nh+1) x d (2Nh+1)) from the flat tangent buffer of ``ng``
        contacts (the march's G output, column-major, contact after contact): ``Pp`` applied
        over the samples, by one BLAS product."""
        nt, m, d = self.Pp.shape[1], self.Pp.shape[0], self.ncoord
        if d == 1:
            return np.matmul(self.Pp, GT.reshape(ng, nt, m))
        P = np.matmul(self.Pp, GT.reshape(ng, nt, d * d * m))          # (ng, m, d * d m)
        return P.reshape(ng, m, d, d * m).transpose(0, 2, 1, 3).reshape(ng, d * m, d * m)


def _step_block(step, live, nc, nq, K, d=1, s=1) -> ca.Function:
    """``K`` samples of the march with the tangent, unrolled: ``(z, g, r, dr, w, q[, D][, E])
    -> (z, g, f_k (d x K), g_k (d nc x K d))``: the state z (s), its tangent g ((d nc) x s,
    column i = dz_i/dr, r the d coordinates' coefficients), the samples' displacements and
    increments r, dr (d x K), loads w (1 x K) and rows ``D`` and ``E`` (nc x K; only those the
    tangent uses).  With ``a``, ``b``, ``c`` the step's partial derivatives by the state, the
    increment and the displacement, ``g_k = g_{k-1} a^T + kron(b^T, D_k) + kron(c^T, E_k)``
    (for one coordinate and one state: ``a g + b D_k + c E_k``)."""
    f0, g0 = ca.SX.sym("f", s), ca.SX.sym("g", d * nc, s)
    r, dr, w = ca.SX.sym("r", d, K), ca.SX.sym("dr", d, K), ca.SX.sym("w", 1, K)
    q = ca.SX.sym("q", nq)
    D, E = ca.SX.sym("D", nc, K), ca.SX.sym("E", nc, K)
    f, g, fo, go = f0, g0, [], []
    for j in range(K):
        f, a, b, c = step(f, r[:, j], dr[:, j], w[j], q)
        gk = ca.SX.zeros(d * nc, s)
        if live[0]:
            gk = ca.mtimes(g, a.T)
        if live[1]:
            gk = gk + ca.kron(b.T, D[:, j])
        if live[2]:
            gk = gk + ca.kron(c.T, E[:, j])
        g = gk
        fo.append(f[:d])
        go.append(g[:, :d])
    ins = [f0, g0, r, dr, w, q] + [x for x, on in ((D, live[1]), (E, live[2])) if on]
    return ca.Function(f"block{K}", ins, [f, g, ca.horzcat(*fo), ca.horzcat(*go)])


def march_function(law: ContactLaw, layout: HarmonicLayout, periods: int = 2) -> March:
    """The march of ``law`` with its exact tangent (:class:`March`).

    The tangent is carried forward: with the step's partial derivatives (CasADi's, of
    :meth:`ContactLaw.step`) ``a = dz/dz_prev`` (s x s), ``b = dz/d(dr)``, ``c = dz/dr`` (s x
    d), the tangent ``g_k = dz_k/dr`` of the state by the coefficients of the d coordinates is
    ``g_{k-1} a^T + kron(b^T, Dm_k) + kron(c^T, Em_k)`` (a term whose derivative is
    structurally zero is left out; for one coordinate and one state ``a g + b Dm_k + c Em_k``).
    For the Jenkins law that is ``m (g + kx dE)`` (m = 1 in stick, 0 in slip and separation):
    ~2(2Nh+1) operations per sample, where differentiating the unrolled :func:`aft_function`
    costs ~10x more; the two agree to rounding (tested).

    Structure: a block of :data:`MARCH_BLOCK` samples (the step and the tangent update,
    unrolled) iterated over each period by ``mapaccum``, the rows ``Dm_k`` and ``Em_k`` of one
    period passed as data inputs (the same for every period).  The generated C therefore does
    not grow with Nt (2Nh+1): it compiles in about a second at any layout, where the former
    fully unrolled march with the rows as literals (~Nt (2Nh+1) statements) took minutes to
    hours at Nh = 31, Nt = 1024 (benchmarks/march.py)."""
    _check_periods(periods)
    nt, nc = layout.nt, layout.ncoef
    d, ns = law.ncoord, law.ns
    nsteps = periods * nt + 1
    E = layout.idft
    n = np.arange(nsteps) % nt
    Em = E[n]
    Dm = np.empty((nsteps, nc))
    Dm[0] = E[0] - layout.mean_row       # step 0 starts from the mean R_0
    Dm[1:] = E[n[1:]] - E[(n[1:] - 1) % nt]
    Pp = layout.dft[:, n[-nt:]]
    # the step and its partial derivatives, as one SX function
    fs, rs, drs, ws = ca.SX.sym("f", ns), ca.SX.sym("r", d), ca.SX.sym("dr", d), ca.SX.sym("w")
    q, qv = _symbols(law)
    fn = _step(law, fs, rs, drs, ws, q)
    parts = [ca.jacobian(fn, v) for v in (fs, drs, rs)]
    live = [not p.is_zero() for p in parts]
    uses_r = bool(ca.depends_on(fn, rs))
    step = ca.Function("step", [fs, rs, drs, ws, qv], [fn, *parts])
    nq = len(law.params)
    # one period of rows in march order (steps 1 + p Nt ... (p + 1) Nt: samples 1..Nt-1, 0)
    data = [np.ascontiguousarray(Dm[1:nt + 1].T), np.ascontiguousarray(Em[1:nt + 1].T)]
    data = [x for x, on in zip(data, live[1:]) if on]
    K = min(MARCH_BLOCK, nt)
    nb, rest = divmod(nt, K)
    opts = {"base": MARCH_BASE}
    blocks = [(_step_block(step, live, nc, nq, K, d, ns).mapaccum(f"acc{K}", nb, [0, 1], [0, 1],
                                                                  opts), 0, nb * K, nb)]
    if rest:
        blocks.append((_step_block(step, live, nc, nq, 1, d, ns).mapaccum(
            "acc1", rest, [0, 1], [0, 1], opts), nb * K, nt, rest))
    dr = ca.MX.sym("dr", nsteps, d)
    w = ca.MX.sym("w", nsteps)
    qm = ca.MX.sym("q", nq)
    rm = ca.MX.sym("r", nsteps, d) if uses_r else ca.MX.zeros(nsteps, d)
    dsym = [ca.MX.sym(nm, nc, nt) for nm, on in zip(("D", "E"), live[1:]) if on]
    f, a, b, c = step(ca.MX.zeros(ns), rm[0, :].T, dr[0, :].T, w[0], qm)   # step 0: from 0
    g = ca.MX.zeros(d * nc, ns)
    if live[1]:
        g = g + ca.kron(b.T, ca.DM(Dm[0]))
    if live[2]:
        g = g + ca.kron(c.T, ca.DM(Em[0]))
    for p in range(periods):
        fh, gh = [], []
        for acc, lo, hi, m in blocks:
            sl = slice(1 + p * nt + lo, 1 + p * nt + hi)
            zk, tk, fk, gk = acc(f, g, rm[sl, :].T, dr[sl, :].T, w[sl].T, ca.repmat(qm, 1, m),
                                 *[x[:, lo:hi] for x in dsym])
            f, g = zk[:, -1], tk[:, -ns:]             # the state after the block's last call
            fh.append(fk)
            gh.append(gk)
    name = f"{law.name}_march" if law.eps is None else f"{law.name}_smooth_march"
    ins, names = [dr, w, qm], ["dr", "w", "q"]
    if uses_r:
        ins.append(rm)
        names.append("r")
    ins += dsym
    names += [nm for nm, on in zip(("D", "E"), live[1:]) if on]
    # f and G dense: the engine reads them as flat buffers of Nt d and (d nc) x (Nt d) numbers
    # (a law whose force i does not depend on coordinate j, e.g. a normal force of v only, has
    # structural zeros in G, a step returning a literal 0 in f: their nonzeros alone would not
    # fill the buffers)
    function = ca.Function(name, ins, [ca.densify(ca.horzcat(*fh).T), ca.densify(ca.horzcat(*gh))], names,
                           ["f", "G"])
    return March(function, Dm, Em, Pp, n, uses_r, load_function(law, layout), data, d)


def load_function(law: ContactLaw, layout: HarmonicLayout) -> ca.Function:
    """``w = <name>_loads(q)``: the law's per-sample loads of one contact on the AFT grid."""
    q, qv = _symbols(law)
    w = ca.vertcat(*[law.load(q, th) for th in layout.theta])
    return ca.Function(f"{law.name}_loads", [qv], [ca.SX(w)], ["q"], ["w"])


def kernel_function(law: ContactLaw, layout: HarmonicLayout, periods: int = 2) -> ca.Function:
    """Per-contact ``(F, dF_dr) = <name>_fj(r, q)``, q the parameters in ``law.params`` order:
    the march of :func:`march_function` between the transforms (MX products with constant
    matrices around the SX march).  The same map as :func:`aft_function` with its exact
    derivative; the two agree to rounding (tested)."""
    m = march_function(law, layout, periods)
    d, nc = law.ncoord, layout.ncoef
    r = ca.MX.sym("r", d * nc)
    Rc = ca.reshape(r, nc, d)
    q = ca.MX.sym("q", len(law.params))
    w = m.loads(q)[m.n.tolist()]
    args = [ca.mtimes(ca.DM(m.Dm), Rc), w, q]
    if m.uses_r:
        args.append(ca.mtimes(ca.DM(m.Em), Rc))
    fs, GT = m.function(*args, *[ca.DM(x) for x in m.data])
    name = f"{law.name}_fj" if law.eps is None else f"{law.name}_smooth_fj"
    Pp = ca.DM(m.Pp)
    # force i at sample k is column k d + i of G
    dF = ca.vertcat(*[ca.mtimes(Pp, GT[:, i::d].T) for i in range(d)])
    return ca.Function(name, [r, q], [ca.vec(ca.mtimes(Pp, fs)), dF], ["r", "q"],
                       ["F", "dF_dr"])


@lru_cache(maxsize=64)
def _load_at(law: ContactLaw) -> ca.Function:
    q, qv = _symbols(law)
    th = ca.SX.sym("theta")
    return ca.Function(f"{law.name}_load", [qv, th], [ca.SX(law.load(q, th))])


def sample_loads(law: ContactLaw, q, theta) -> np.ndarray:
    """The law's per-sample loads w (numpy, the shape of ``theta``) at the phases ``theta`` for
    the numeric parameters ``q`` (``law.params`` order): :meth:`ContactLaw.load` evaluated by
    CasADi, so any law's load works and the numbers are the residual's."""
    th = np.asarray(theta, dtype=float)
    f = _load_at(law).map(max(th.size, 1))
    w = np.asarray(f(np.asarray(q, dtype=float).reshape(-1, 1), th.reshape(1, -1)))
    return w.reshape(th.shape)


@lru_cache(maxsize=64)
def _accumulated(law: ContactLaw, nsteps: int) -> ca.Function:
    """The step accumulated over ``nsteps`` samples: ``z (s x nsteps) = acc(z0, r, dr, w, q)``
    (r, dr: d x nsteps)."""
    d, ns = law.ncoord, law.ns
    fs, rs, drs, ws = ca.SX.sym("f", ns), ca.SX.sym("r", d), ca.SX.sym("dr", d), ca.SX.sym("w")
    q, qv = _symbols(law)
    step = ca.Function("step", [fs, rs, drs, ws, qv], [_step(law, fs, rs, drs, ws, q)])
    return step.mapaccum(f"{law.name}_reference", nsteps)


@lru_cache(maxsize=64)
def _status_map(law: ContactLaw, n: int) -> ca.Function:
    """:meth:`ContactLaw.status` mapped over ``n`` samples (an error if the law has none)."""
    d, ns = law.ncoord, law.ns
    fs, rs, drs, ws = ca.SX.sym("f", ns), ca.SX.sym("r", d), ca.SX.sym("dr", d), ca.SX.sym("w")
    q, qv = _symbols(law)
    st = law.status(fs, rs, drs, ws, q)
    if st is None:
        raise ValueError(f"law {law.name!r} reports no contact status ({type(law).__name__} "
                         "defines no status method)")
    return ca.Function("status", [fs, rs, drs, ws, qv], [ca.SX(st)]).map(n)


def reports_status(law: ContactLaw) -> bool:
    """True if the law defines :meth:`ContactLaw.status`."""
    try:
        _status_map(law, 1)
    except ValueError:
        return False
    return True


def reference_march(law: ContactLaw, r_t, q, w_t, periods: int = 2, r_mean=None, f0=None,
                    states: bool = False, status: bool = False):
    """Steady force samples of ``law`` for prescribed relative-displacement samples ``r_t``
    over one period: the law's CasADi step evaluated sample by sample (``mapaccum``, the same
    arithmetic as the residual's march) for ``periods`` periods.

    ``r_t``: a law with one coordinate (Ns,) for one contact or (Ns, nc) for several; with d
    coordinates (Ns, d) or (Ns, nc, d).  ``q``: the parameters in ``law.params`` order (each a
    number or an (nc,) array); ``w_t``: the per-sample loads ((Ns,) or (Ns, nc),
    broadcastable; e.g. the slip limits).  The march starts from the state 0 with the previous
    displacement at ``r_mean`` (default the mean of ``r_t``), or, with ``f0``, from the state
    ``f0`` (a force for a one-state law; else (s,) or (nc, s)) at ``r_t[0]``.  Returns the
    forces of the last period (the shape of ``r_t``), or with ``states=True`` the whole state
    (a last axis of s), or with ``status=True`` the law's status code of each sample
    (:meth:`ContactLaw.status`: 0 stick, 1 slip, 2 open; int, (Ns,) or (Ns, nc))."""
    _check_periods(periods)
    if states and status:
        raise ValueError("reference_march: states=True and status=True are exclusive (one "
                         "returns the states, the other the status codes)")
    d, s_ = law.ncoord, law.ns
    r_t = np.asarray(r_t, dtype=float)
    one = r_t.ndim == (1 if d == 1 else 2)
    if r_t.ndim not in (1, 2, 3) or (d > 1 and r_t.shape[-1] != d) or (d == 1 and r_t.ndim > 2):
        raise ValueError(f"r_t has shape {r_t.shape}; allowed (Ns,) or (Ns, nc) for a law with "
                         f"one coordinate, (Ns, {d}) or (Ns, nc, {d}) for {d}")
    R = r_t.reshape(r_t.shape[0], 1, d) if one else r_t.reshape(r_t.shape[0], -1, d)
    ns, nc = R.shape[:2]
    w_t = np.asarray(w_t, dtype=float)
    W = np.broadcast_to(w_t.reshape(ns, -1) if w_t.ndim else w_t, (ns, nc))
    Q = np.array([np.broadcast_to(np.asarray(v, dtype=float), (nc,)) for v in q]).reshape(
        len(law.params), nc)
    if f0 is None:
        prev = R.mean(axis=0) if r_mean is None else np.broadcast_to(
            np.asarray(r_mean, dtype=float).reshape(-1, d), (nc, d))
        start = np.zeros((nc, s_))
    else:
        prev = R[0]
        start = np.broadcast_to(np.asarray(f0, dtype=float).reshape(-1, s_), (nc, s_))
    nsteps = periods * ns + 1
    idx = np.arange(nsteps) % ns
    Rm = R[idx]                                           # (nsteps, nc, d) in march order
    DR = np.empty_like(Rm)
    DR[0] = Rm[0] - prev
    DR[1:] = Rm[1:] - Rm[:-1]
    acc = _accumulated(law, nsteps)
    out = np.empty((ns, nc, s_))
    code = np.empty((ns, nc), dtype=int) if status else None
    for j in range(nc):
        Qj = np.repeat(Q[:, j:j + 1], nsteps, axis=1)
        z = np.asarray(acc(start[j], Rm[:, j].T, DR[:, j].T, W[idx, j], Qj))   # (s, nsteps)
        out[idx[-ns:], j] = z[:, -ns:].T
        if status:         # each step of the last period from the state before it
            k = np.arange(nsteps - ns, nsteps)
            c = np.asarray(_status_map(law, ns)(z[:, k - 1], Rm[k, j].T, DR[k, j].T,
                                                W[idx[k], j], Qj[:, k]))
            code[idx[k], j] = np.rint(c).astype(int).ravel()
    if status:
        return code[:, 0] if one else code
    if not states:
        out = out[:, :, :d]
        if d == 1:
            out = out[:, :, 0]
    return out[:, 0] if one else out
